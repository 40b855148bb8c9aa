//! End-to-end checks of the benchmark: the expert solves episodes, exploration covers
//! worlds, and the shared real maps load and are solvable.

use sim::episodes::{sample_episode, EpisodeResult, MAX_EPISODE_STEPS};
use sim::expert::rollout;
use sim::explore::{explore, ExploreConfig};
use sim::procgen::{generate, ProcgenConfig, Split};
use sim::rng::Rng;
use sim::{CameraConfig, DepthRenderer, Episode, Pose2, ROBOT_RADIUS_M};
use std::path::PathBuf;

fn shared_maps() -> PathBuf {
    PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string())).join("../../shared/maps")
}

#[test]
fn expert_reaches_every_sampled_goal_with_near_optimal_spl() {
    let cfg = ProcgenConfig::default();
    let mut results = vec![];
    let mut lattice = vec![];
    for k in 0..8 {
        let world = generate(Split::Val, k, &cfg);
        let nav = world.nav_grid(ROBOT_RADIUS_M);
        let comp = nav.largest_component().expect("navigable");
        let mut rng = Rng::new(100 + k as u64);
        for e in 0..5 {
            let (start, goal, geo, euc, field) = sample_episode(&nav, comp, &mut rng, 1.0, 30.0).expect("episode");
            let ep = Episode { id: format!("{k}-{e}"), world: world.name.clone(), bag: 0, start, goal, geodesic_m: geo, euclidean_m: euc };
            let r = rollout(&nav, &field, start, MAX_EPISODE_STEPS);
            let res = EpisodeResult::new(&ep, r.stopped, r.final_distance_m, r.path_length_m, r.actions.len() - 1);
            assert!(res.success, "episode {}: stopped={} final={:.3} geo={geo:.2}", ep.id, r.stopped, r.final_distance_m);
            let greedy_spl = res.spl;
            results.push(res);
            let best = sim::expert::lattice_shortest(&nav, &field, start, MAX_EPISODE_STEPS, 3_000_000).expect("lattice path");
            let bres = EpisodeResult::new(&ep, best.stopped, best.final_distance_m, best.path_length_m, best.actions.len() - 1);
            assert!(bres.success, "episode {}: the lattice planner missed", ep.id);
            // Its actions replay to the same end with the simulator's own step rule.
            let end = best.actions.iter().fold(start, |p, &a| sim::robot::step(&nav, p, a).pose);
            assert!(end.dist(best.poses.last().expect("poses")) < 1e-9);
            assert!(bres.spl + 1e-9 >= greedy_spl, "episode {}: greedy {greedy_spl} beat the lattice optimum {}", ep.id, bres.spl);
            lattice.push(bres.spl);
        }
    }
    let spl = results.iter().map(|r| r.spl).sum::<f64>() / results.len() as f64;
    let best = lattice.iter().sum::<f64>() / lattice.len() as f64;
    // The greedy follower (Habitat's, which labels the training data) is myopic with
    // 30-degree turns; the lattice planner shows what the same actions allow.
    eprintln!("SPL over {} episodes: greedy expert {spl:.4}, lattice-optimal expert {best:.4}", results.len());
    assert!(best >= 0.99, "lattice expert SPL {best}");
    assert!(spl >= 0.975, "expert SPL {spl}");
}

#[test]
fn exploration_covers_most_of_a_world() {
    let world = generate(Split::Val, 1, &ProcgenConfig::default());
    let nav = world.nav_grid(ROBOT_RADIUS_M);
    let comp = nav.largest_component().expect("navigable");
    let mut rng = Rng::new(5);
    let s = sim::episodes::random_free_point(&nav, comp, &mut rng).expect("start");
    let renderer = DepthRenderer::new(CameraConfig::default());
    let run = explore(&world, &nav, &renderer, Pose2::new(s.0, s.1, 0.3), &ExploreConfig::default());
    assert!(run.coverage > 0.8, "coverage {}", run.coverage);
    assert!(run.path_length_m > 10.0);
    assert!(run.poses.iter().all(|p| nav.is_free(p.x, p.y)), "the robot never leaves free space");
}

#[test]
fn shared_real_maps_load_and_the_expert_solves_them() {
    for name in ["turtlebot3_office_raw.yaml", "willow_garage_full_0.05.yaml"] {
        let world = sim::mapserver::load_world(&shared_maps().join(name), 2.5).expect(name);
        let nav = world.nav_grid(ROBOT_RADIUS_M);
        let comp = nav.largest_component().expect("navigable");
        assert!(nav.component_sizes[comp as usize] as f64 * 0.0025 > 20.0, "{name}: tiny free area");
        let mut rng = Rng::new(9);
        for _ in 0..3 {
            let (start, _goal, _geo, _euc, field) = sample_episode(&nav, comp, &mut rng, 1.0, 30.0).expect("episode");
            let r = rollout(&nav, &field, start, MAX_EPISODE_STEPS);
            assert!(r.stopped && r.final_distance_m < 0.2, "{name}: final {}", r.final_distance_m);
            let best = sim::expert::lattice_shortest(&nav, &field, start, MAX_EPISODE_STEPS, 3_000_000).expect("lattice path");
            assert!(
                best.stopped && best.final_distance_m < 0.2 && best.path_length_m <= r.path_length_m + 1e-9,
                "{name}: lattice {} m vs greedy {} m",
                best.path_length_m,
                r.path_length_m
            );
        }
    }
}

#[test]
fn bad_map_files_give_errors_that_name_the_file() {
    let dir = std::env::temp_dir().join(format!("vnt-badmap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let yaml = dir.join("m.yaml");
    std::fs::write(&yaml, "image: missing.pgm\nresolution: 0.05\norigin: [0,0,0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n").expect("write");
    let e = sim::mapserver::load_world(&yaml, 2.5).expect_err("missing image").to_string();
    assert!(e.contains("missing.pgm"), "{e}");
    std::fs::write(dir.join("missing.pgm"), b"P5\n10 10\n255\n\x00\x00").expect("write");
    let e = sim::mapserver::load_world(&yaml, 2.5).expect_err("truncated").to_string();
    assert!(e.contains("missing.pgm") && e.contains("truncated"), "{e}");
}

#[test]
fn every_training_map_loads_explores_and_rotates() {
    let dir = shared_maps().join("train");
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .expect("../shared/maps/train")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "yaml"))
        .map(|p| p.display().to_string())
        .collect();
    names.sort();
    assert_eq!(names.len(), 10, "SOURCES.md lists ten maps: {names:?}");
    let renderer = DepthRenderer::new(CameraConfig::default());
    let cfg = ExploreConfig { max_steps: 120, ..ExploreConfig::default() };
    for name in &names {
        for spec in [name.clone(), format!("{name}@37")] {
            let world = sim::spec::world(&spec).expect(&spec);
            let nav = world.nav_grid(ROBOT_RADIUS_M);
            let comp = nav.largest_component().unwrap_or_else(|| panic!("{spec}: no navigable space"));
            assert!(nav.component_sizes[comp as usize] as f64 * world.resolution_m().powi(2) > 50.0, "{spec}: tiny free area");
            let s = sim::episodes::random_free_point(&nav, comp, &mut Rng::new(3)).expect("start");
            let run = explore(&world, &nav, &renderer, Pose2::new(s.0, s.1, 0.0), &cfg);
            assert!(run.path_length_m > 3.0, "{spec}: explored {} m", run.path_length_m);
            assert!(run.coverage > 0.0 && run.poses.iter().all(|p| nav.is_free(p.x, p.y)), "{spec}: left free space");
        }
    }
}

#[test]
fn a_map_with_a_bad_field_is_named_in_the_error() {
    let dir = std::env::temp_dir().join(format!("vnt-badspec-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let yaml = dir.join("bad.yaml");
    std::fs::write(&yaml, "image: m.pgm\nresolution: zero\norigin: [0,0,0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n").expect("write");
    let e = sim::spec::world(&format!("{}@10", yaml.display())).expect_err("bad resolution").to_string();
    assert!(e.contains("bad.yaml") && e.contains("resolution"), "{e}");
}

/// A committed test split of at least 50 worlds (named by `prefix` where it lists specs; room
/// plans list none), whose first worlds regenerate as they were explored: every start, goal
/// and pose is free, every geodesic the same. Returns the bag set.
fn check_test_split(bags_file: &str, episodes_file: &str, prefix: Option<&str>) -> sim::bags::BagSet {
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data");
    let bags = sim::bags::BagSet::load(&data.join(bags_file)).expect("test bags");
    let eps = sim::bags::EpisodeSet::load(&data.join(episodes_file)).expect("test episodes");
    assert_eq!(bags.split, Split::Test);
    match prefix {
        Some(p) => assert!(bags.maps.len() >= 50 && bags.maps.iter().all(|m| m.starts_with(p)), "{:?}", &bags.maps[..3]),
        None => assert!(bags.maps.is_empty() && bags.worlds >= 50, "{} worlds, specs {:?}", bags.worlds, bags.maps),
    }
    assert!(eps.episodes.len() >= 1000, "{} episodes", eps.episodes.len());
    for wi in 0..3u32 {
        let world = bags.world(wi);
        let nav = world.nav_grid(ROBOT_RADIUS_M);
        let bag = bags.bags.iter().position(|b| b.world_index == wi).expect("a bag per world");
        assert!(bags.bags[bag].poses.iter().all(|p| nav.is_free(p[0] as f64, p[1] as f64)), "world {wi}: a pose off the floor");
        for e in eps.episodes.iter().filter(|e| e.bag == bag) {
            assert!(nav.is_free(e.start.x, e.start.y) && nav.is_free(e.goal[0], e.goal[1]), "{}", e.id);
            let field = sim::DistanceField::compute(&nav, (e.goal[0], e.goal[1]));
            assert!((field.at(e.start.x, e.start.y) - e.geodesic_m).abs() < 1e-6, "{}: geodesic changed", e.id);
        }
    }
    bags
}

#[test]
fn the_test_split_is_generator_2_and_regenerates() {
    check_test_split("test_bags_v2.json", "test_episodes_v2.json", Some("buildings:test:"));
}

#[test]
fn the_room_plan_test_split_shares_no_world_with_validation_and_regenerates() {
    let test = check_test_split("test_bags_v1.json", "test_episodes_v1.json", None);
    // Same generator, other seed stream: no test world is a validation world.
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data");
    let val = sim::bags::BagSet::load(&data.join("val_bags_v1.json")).expect("validation bags");
    let val_plans: Vec<Vec<f32>> = (0..5).map(|i| val.world(i).height_m.data).collect();
    for i in 0..5 {
        let plan = test.world(i).height_m.data;
        assert!(val_plans.iter().all(|v| *v != plan), "test world {i} is a validation world");
    }
}

#[test]
fn every_validation_episode_has_a_foreign_exploration_to_ablate_with() {
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data");
    let mut bags = sim::bags::BagSet::load(&data.join("val_bags_v1.json")).expect("validation bags");
    for b in 0..bags.bags.len() {
        let f = bags.foreign_bag(b).expect("many worlds");
        assert_ne!(bags.bags[f].world_index, bags.bags[b].world_index, "bag {b} got its own world's exploration {f}");
    }
    // Contexts come from across the set, not from one neighbour.
    let distinct: std::collections::BTreeSet<usize> = (0..bags.bags.len()).filter_map(|b| bags.foreign_bag(b)).collect();
    assert!(distinct.len() * 2 > bags.bags.len(), "{} distinct stand-ins for {} bags", distinct.len(), bags.bags.len());
    let w = bags.bags[0].world_index;
    bags.bags.retain(|b| b.world_index == w);
    assert_eq!(bags.foreign_bag(0), None, "one world has nothing foreign");
    assert_eq!(bags.foreign_bag(bags.bags.len()), None, "no such bag");
}
