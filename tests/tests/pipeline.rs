//! Data generation, training and closed-loop evaluation, end to end on a small set.

use models::burn::module::Module;
use models::config::PlannerConfig;
use models::encoder::{PatchCnn, PatchEncoder, PatchEncoderConfig};
use models::planner::VntPa;
use pipeline::bags::generate_episodes;
use pipeline::cache::build_cache;
use pipeline::samples::{generate_samples, SampleConfig};
use pipeline::train::{train, TrainConfig};

/// Burn's device RNG is one per process: tests that seed it and then initialise or train a
/// model must not interleave their draws, or a run's weights depend on what ran beside it
/// (a second training test once made the resume and data-parallel checks
/// fail that way whenever the harness overlapped them).
static DEVICE_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn device_rng() -> std::sync::MutexGuard<'static, ()> {
    // A test that failed while holding it leaves it poisoned; the RNG itself is fine.
    DEVICE_RNG.lock().unwrap_or_else(|e| e.into_inner())
}

fn encoder() -> PatchEncoder {
    let shipped = tests::weights_dir().join("encoder-patch-cnn-v1.bpk");
    if shipped.exists() {
        return PatchEncoder::load(&shipped, models::cpu_device()).expect("shipped encoder loads");
    }
    let dev = models::cpu_device();
    dev.seed(5);
    PatchEncoder::from_model(PatchCnn::new(&PatchEncoderConfig::default(), &dev), PatchEncoderConfig::default(), dev)
}

#[test]
fn training_learns_resumes_exactly_and_evaluation_is_deterministic() {
    let _rng = device_rng();
    let bags = tests::small_bags(2);
    assert!(bags.bags.iter().all(|b| !b.keyframes.is_empty()));
    let cache = build_cache(&bags, &encoder(), false, &|_| {}).expect("cache");
    assert_eq!(cache.index.bags.len(), bags.bags.len());
    let samples = generate_samples(&bags, &SampleConfig { goals_per_bag: 6, ..Default::default() }, 1, &|_| {});
    assert!(samples.queries() > 20);
    let planner = PlannerConfig { l_map: 2, l_read: 1, ..PlannerConfig::cpu_aux() };
    let cfg =
        TrainConfig { steps: 40, contexts_per_batch: 4, queries_per_context: 4, warmup_steps: 5, peak_lr: 2e-3, checkpoint_every: 20, ..Default::default() };
    let dev = models::cpu_device().autodiff();
    let tmp = std::env::temp_dir().join(format!("vnt-train-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let mut losses = vec![];
    train(&planner, &cfg, &samples, &cache, &tmp.join("full"), &dev, None, &mut |_, l, _, _| losses.push(l)).expect("train");
    let first: f32 = losses[..5].iter().sum::<f32>() / 5.0;
    let last: f32 = losses[losses.len() - 5..].iter().sum::<f32>() / 5.0;
    assert!(last < first - 0.2, "loss did not drop: {first} -> {last}");

    // Stop at step 20, resume to 40: the same losses as the uninterrupted run.
    let mut l1 = vec![];
    train(&planner, &cfg, &samples, &cache, &tmp.join("resumed"), &dev, Some(20), &mut |_, l, _, _| l1.push(l)).expect("first half");
    // As if killed after steps 21-22 were logged but before their checkpoint: the resumed
    // run logs them again, and the CSV keeps one row per step.
    let metrics = tmp.join("resumed").join("metrics.csv");
    let mut logged = std::fs::read_to_string(&metrics).expect("metrics");
    logged.push_str("21,9.99999,0.0000,1.000e-3,1.0,0.00000\n22,9.99999,0.0000,1.000e-3,1.0,0.00000\n");
    std::fs::write(&metrics, logged).expect("write metrics");
    let mut l2 = vec![];
    let model = train(&planner, &cfg, &samples, &cache, &tmp.join("resumed"), &dev, None, &mut |_, l, _, _| l2.push(l)).expect("resume");
    assert_eq!(l1.len() + l2.len(), losses.len());
    for (a, b) in l1.iter().chain(&l2).zip(&losses) {
        assert!((a - b).abs() < 1e-4, "resumed {a} vs uninterrupted {b}");
    }
    let csv = std::fs::read_to_string(&metrics).expect("metrics");
    let steps: Vec<usize> = csv.lines().skip(1).map(|l| l.split(',').next().and_then(|s| s.parse().ok()).expect("step")).collect();
    assert_eq!(steps, (1..=40).collect::<Vec<_>>(), "one row per step after a resume");
    assert!(!csv.contains("9.99999"), "the killed run's rows past the checkpoint are dropped");

    // A run from trained weights continues their step count with a warm-up of its own.
    let init_cfg = TrainConfig { steps: 50, init: Some(tmp.join("full").join("model.bpk")), keep_every: 10, checkpoint_every: 5, ..cfg.clone() };
    let mut seen = vec![];
    train(&planner, &init_cfg, &samples, &cache, &tmp.join("from-init"), &dev, None, &mut |step, l, _, lr| seen.push((step, l, lr))).expect("run from --init");
    assert_eq!(seen.iter().map(|s| s.0).collect::<Vec<_>>(), (41..=50).collect::<Vec<_>>());
    assert!(seen[0].2 < 0.5 * cfg.peak_lr, "a fresh optimizer starts warming up: lr {}", seen[0].2);
    let tail: f32 = losses[losses.len() - 5..].iter().sum::<f32>() / 5.0;
    assert!(seen[0].1 < first - 0.2, "the run starts from the trained weights: loss {} vs {first} at random init (trained {tail})", seen[0].1);
    let st = pipeline::train::read_state(&tmp.join("from-init")).expect("state.json");
    assert_eq!((st.step, st.first_step), (50, 40));
    // Fig. 3's checkpoints: every 10th step kept, loadable with the run's config.
    let kept = pipeline::train::Paths { dir: tmp.join("from-init") }.kept(50);
    assert!(kept.exists() && !tmp.join("from-init").join("model-45.bpk").exists());
    VntPa::load(&kept, &models::cpu_device()).expect("a kept checkpoint loads with the run's state.json");
    let csv = std::fs::read_to_string(tmp.join("from-init").join("metrics.csv")).expect("metrics");
    assert!(csv.starts_with("step,loss"), "metrics.csv has its header");
    assert_eq!(csv.lines().count(), 11);
    let other = PlannerConfig { l_read: 2, ..planner.clone() };
    let err = train(&other, &init_cfg, &samples, &cache, &tmp.join("mismatch"), &dev, None, &mut |_, _, _, _| {}).expect_err("another config is refused");
    assert!(err.to_string().contains("--init"), "{err}");

    // Closed loop: the same seed gives the same outcomes.
    let eps = generate_episodes(&bags, 2, 9);
    let plain = models::cpu_device();
    let m: VntPa = model.valid();
    let a = pipeline::eval::evaluate(&m, &eps, &bags, &cache, &Default::default(), &plain, &|_| {});
    let b = pipeline::eval::evaluate(&m, &eps, &bags, &cache, &Default::default(), &plain, &|_| {});
    assert_eq!(a.len(), eps.episodes.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.result, y.result);
        assert!(x.result.steps <= 500);
    }

    // DAgger: the planner's own states, each labelled with the expert's next H actions.
    let cfg = pipeline::dagger::DaggerConfig { goals: 4, starts_per_goal: 1, keep_per_rollout: 4, min_start_geodesic_m: 1.0, seed: 3, guard: true };
    let (merged, stats) = pipeline::dagger::collect(&m, &samples, &bags, &cache, &cfg, &plain, &|_| {});
    assert_eq!(stats.rollouts, 4);
    assert!(stats.added_queries > 0 && stats.added_queries <= 16, "{stats:?}");
    assert_eq!(merged.queries(), samples.queries() + stats.added_queries);
    let mut checked = 0;
    for (g, (before, after)) in samples.goals.iter().zip(&merged.goals).enumerate() {
        assert_eq!(&after.queries[..before.queries.len()], &before.queries[..], "goal {g}: existing queries kept");
        let world = bags.world(bags.bags[after.bag].world_index);
        let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
        let field = sim::DistanceField::compute(&nav, (after.goal[0] as f64, after.goal[1] as f64));
        for q in &after.queries[before.queries.len()..] {
            let p = sim::Pose2::new(q.pose[0] as f64, q.pose[1] as f64, q.pose[2] as f64);
            let r = sim::expert::rollout(&nav, &field, p, samples.horizon);
            let expert: Vec<u8> = (0..samples.horizon).map(|l| r.actions.get(l).copied().unwrap_or(sim::Action::Stop) as u8).collect();
            assert_eq!(q.actions, expert, "goal {g}: label of {p:?}");
            assert!((q.geodesic_m as f64 - field.at(p.x, p.y)).abs() < 1e-3);
            checked += 1;
        }
    }
    assert_eq!(checked, stats.added_queries);
    let _ = std::fs::remove_dir_all(&tmp);
}

#[test]
fn data_parallel_workers_train_the_one_worker_run() {
    let _rng = device_rng();
    // Groups padded to their own longest context, on replicas, gradients summed: the same
    // run as one graph over the whole batch, up to float summation order.
    let bags = tests::small_bags(3);
    let cache = build_cache(&bags, &encoder(), false, &|_| {}).expect("cache");
    let lens: std::collections::BTreeSet<usize> = cache.index.bags.iter().map(|b| b.1).collect();
    assert!(lens.len() > 1, "bags of different lengths, so groups pad differently: {lens:?}");
    let samples = generate_samples(&bags, &SampleConfig { goals_per_bag: 6, ..Default::default() }, 1, &|_| {});
    let planner = PlannerConfig { l_map: 2, l_read: 1, ..PlannerConfig::cpu_aux() };
    let cfg =
        TrainConfig { steps: 12, contexts_per_batch: 5, queries_per_context: 4, warmup_steps: 3, peak_lr: 2e-3, checkpoint_every: 12, ..Default::default() };
    let dev = models::cpu_device().autodiff();
    let tmp = std::env::temp_dir().join(format!("vnt-dp-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let run = |workers: usize| {
        let mut log = vec![];
        let c = TrainConfig { workers, ..cfg.clone() };
        train(&planner, &c, &samples, &cache, &tmp.join(format!("w{workers}")), &dev, None, &mut |_, l, a, _| log.push((l, a))).expect("train");
        log
    };
    let one = run(1);
    assert!(one.last().expect("steps").0 < one[0].0, "the run learns: {one:?}");
    // 2 and 3 workers cut the 5 contexts into groups by length.
    for workers in [2, 3] {
        let many = run(workers);
        assert_eq!(many.len(), one.len());
        for (step, (a, b)) in many.iter().zip(&one).enumerate() {
            assert!((a.0 - b.0).abs() < 2e-4, "{workers} workers, step {}: loss {} vs {}", step + 1, a.0, b.0);
            assert!((a.1 - b.1).abs() < 0.02, "{workers} workers, step {}: accuracy {} vs {}", step + 1, a.1, b.1);
        }
    }
    let _ = std::fs::remove_dir_all(&tmp);
}

#[test]
fn octomap_astar_solves_episodes_from_the_explorations_it_fuses() {
    let bags = tests::small_bags(2);
    let eps = generate_episodes(&bags, 3, 9);
    let cfg = pipeline::mapplan::MapPlanConfig { pixel_stride: 2, ..Default::default() };
    let t = pipeline::mapplan::evaluate(&eps, &bags, &cfg, &Default::default(), &|_| {});
    assert_eq!(t.len(), eps.episodes.len());
    let ok = t.iter().filter(|x| x.result.success).count();
    // The map is built from the same exploration the episodes are drawn in: with exact
    // poses the classical pipeline solves most of them (95% of the first 300 validation
    // episodes; here 4 of 6: one STOP 0.3 m out beside unknown space, one stuck), and it
    // never moves through a wall (every pose is on the simulator's navigable grid).
    let failed: Vec<_> = t.iter().filter(|x| !x.result.success).map(|x| (x.result.called_stop, x.result.final_geodesic_m, x.result.steps)).collect();
    assert!(ok * 3 >= t.len() * 2, "{ok} of {} solved; failures (stop, final geodesic, steps): {failed:?}", t.len());
    for (x, ep) in t.iter().zip(&eps.episodes) {
        let nav = bags.world(bags.bags[ep.bag].world_index).nav_grid(sim::ROBOT_RADIUS_M);
        assert!(x.path.iter().all(|p| nav.is_free(p.x, p.y)));
        assert!(x.result.steps <= 500);
    }
    // Deterministic from the seed, noise included (a pool of two maps per bag, each fused
    // at its own perturbation).
    let noisy = pipeline::eval::EvalOptions { pose_noise_m: 0.1, heading_noise_rad: 0.2, seed: 4, ..Default::default() };
    let cfg = pipeline::mapplan::MapPlanConfig { noise_maps: 2, ..cfg };
    let a = pipeline::mapplan::evaluate(&eps, &bags, &cfg, &noisy, &|_| {});
    let b = pipeline::mapplan::evaluate(&eps, &bags, &cfg, &noisy, &|_| {});
    assert!(a.iter().zip(&b).all(|(x, y)| x.result == y.result));
}

/// Two small worlds' feature cache and 4 goals a bag: enough for a few training steps.
fn tiny_training_set() -> (pipeline::cache::FeatureCache, pipeline::samples::SampleSet) {
    let bags = tests::small_bags(2);
    let cache = build_cache(&bags, &encoder(), false, &|_| {}).expect("cache");
    let samples = generate_samples(&bags, &SampleConfig { goals_per_bag: 4, ..Default::default() }, 1, &|_| {});
    (cache, samples)
}

/// Four steps of two contexts, checkpointed at the end.
fn tiny_train_config() -> TrainConfig {
    TrainConfig { steps: 4, contexts_per_batch: 2, queries_per_context: 4, warmup_steps: 1, checkpoint_every: 4, ..Default::default() }
}

#[test]
fn a_fourier_baseline_trains_and_its_run_resumes_only_with_its_own_pose_encoding() {
    let _rng = device_rng();
    use models::config::{PoseEncoding, Positional};
    let (cache, samples) = tiny_training_set();
    let planner = PlannerConfig { l_map: 1, l_read: 1, positional: Positional::Feature, pose_encoding: PoseEncoding::Fourier, ..PlannerConfig::cpu_rv() };
    let cfg = tiny_train_config();
    let dev = models::cpu_device().autodiff();
    let dir = std::env::temp_dir().join(format!("vnt-fourier-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut losses = vec![];
    train(&planner, &cfg, &samples, &cache, &dir, &dev, None, &mut |_, l, _, _| losses.push(l)).expect("train");
    assert!(losses.len() == 4 && losses.iter().all(|l| l.is_finite()), "{losses:?}");
    let state = std::fs::read_to_string(dir.join("state.json")).expect("state");
    assert!(state.contains("\"pose_encoding\":\"fourier\""), "{state}");
    // The same run asked for with the old linear features: refused, and told how to resume.
    let linear = PlannerConfig { pose_encoding: PoseEncoding::Linear, ..planner.clone() };
    let cfg8 = TrainConfig { steps: 8, ..cfg };
    let err = train(&linear, &cfg8, &samples, &cache, &dir, &dev, None, &mut |_, _, _, _| {}).expect_err("refused").to_string();
    assert!(err.contains("another planner config") && err.contains("--pose-encoding fourier"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_diverging_run_stops_before_its_nan_update_and_keeps_its_last_checkpoint() {
    let _rng = device_rng();
    let (cache, samples) = tiny_training_set();
    let planner = PlannerConfig { l_map: 1, l_read: 1, ..PlannerConfig::cpu_rv() };
    let cfg = tiny_train_config();
    let dev = models::cpu_device().autodiff();
    let dir = std::env::temp_dir().join(format!("vnt-diverge-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    train(&planner, &cfg, &samples, &cache, &dir, &dev, None, &mut |_, _, _, _| {}).expect("train");
    let good = std::fs::read(dir.join("model.bpk")).expect("model");
    // A learning rate no run would survive: AdamW's first update moves every weight by about
    // 1e30, so the next forward pass overflows.
    let wild = TrainConfig { steps: 12, peak_lr: 1e30, ..cfg.clone() };
    let mut losses = vec![];
    let err = train(&planner, &wild, &samples, &cache, &dir, &dev, None, &mut |_, l, _, _| losses.push(l)).expect_err("a NaN run must stop").to_string();
    assert!(err.contains("non-finite training loss at step") && err.contains("checkpoint of step 4 is intact"), "{err}");
    assert!(losses.iter().all(|l| l.is_finite()), "a non-finite step was reported as trained: {losses:?}");
    assert!(losses.len() < 8, "it trained on past the blow-up: {losses:?}");
    let state = std::fs::read_to_string(dir.join("state.json")).expect("state");
    assert!(state.starts_with("{\"step\":4,"), "{state}");
    assert_eq!(std::fs::read(dir.join("model.bpk")).expect("model"), good, "the last good checkpoint was overwritten");
    // The intact checkpoint resumes at a sane learning rate.
    let mut resumed = vec![];
    train(&planner, &TrainConfig { steps: 6, ..cfg.clone() }, &samples, &cache, &dir, &dev, None, &mut |_, l, _, _| resumed.push(l)).expect("resume");
    assert!(resumed.len() == 2 && resumed.iter().all(|l| l.is_finite()), "{resumed:?}");
    // A step size past f32's range: the loss of that step is finite, its update is not. The
    // weight check stops the run there, before step 8's checkpoint could save it.
    let good = std::fs::read(dir.join("model.bpk")).expect("model");
    let mut reported = vec![];
    let err = train(&planner, &TrainConfig { steps: 12, peak_lr: 1e40, ..cfg }, &samples, &cache, &dir, &dev, None, &mut |s, _, _, _| reported.push(s))
        .expect_err("an infinite update must stop")
        .to_string();
    assert!(err.contains("weights non-finite") && err.contains("its loss was finite") && err.contains("checkpoint of step 6 is intact"), "{err}");
    assert!(reported.is_empty(), "a step with non-finite weights was reported as trained: {reported:?}");
    assert!(std::fs::read_to_string(dir.join("state.json")).expect("state").starts_with("{\"step\":6,"));
    assert_eq!(std::fs::read(dir.join("model.bpk")).expect("model"), good, "the last good checkpoint was overwritten");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn long_contexts_train_on_an_ordered_subset_of_their_own_keyframes() {
    let bags = tests::small_bags(2);
    let cache = build_cache(&bags, &encoder(), false, &|_| {}).expect("cache");
    let samples = generate_samples(&bags, &SampleConfig { goals_per_bag: 3, ..Default::default() }, 1, &|_| {});
    let shortest = cache.index.bags.iter().map(|b| b.1).min().expect("bags");
    let cap = shortest / 2;
    assert!(cap >= 2, "bags too short for the check: {shortest} keyframes");
    let cfg = TrainConfig { contexts_per_batch: 4, queries_per_context: 4, max_keyframes: cap, ..Default::default() };
    let hb = pipeline::train::make_batch(&cfg, &samples, &cache, 3);
    assert_eq!(hb.n, cap, "every context is longer than the cap");
    let per = cache.index.tokens * cache.index.dim;
    for bi in 0..hb.b {
        let slots: Vec<usize> = (0..hb.n).map(|j| bi * hb.n + j).filter(|&k| !hb.pad[k]).collect();
        assert_eq!(slots.len(), cap);
        let order: Vec<usize> = slots.iter().map(|&k| hb.order[k] as usize).collect();
        assert!(order.windows(2).all(|w| w[0] < w[1]), "kept in exploration order: {order:?}");
        // Each slot holds its keyframe's own features, from one bag for the whole context.
        let owner = (0..cache.index.bags.len()).find(|&b| {
            let (first, count) = cache.index.bags[b];
            order.iter().zip(&slots).all(|(&j, &k)| j < count && cache.entry(first + j) == &hb.tokens[k * per..(k + 1) * per])
        });
        assert!(owner.is_some(), "context {bi}: slots are not one bag's keyframes {order:?}");
    }
    let full = pipeline::train::make_batch(&TrainConfig { max_keyframes: 0, ..cfg }, &samples, &cache, 3);
    assert!(full.n > cap);
}

#[test]
fn a_foreign_context_holds_another_worlds_keyframes_and_no_map_targets() {
    let bags = tests::small_bags(3);
    let cache = build_cache(&bags, &encoder(), false, &|_| {}).expect("cache");
    let samples = generate_samples(&bags, &SampleConfig { goals_per_bag: 3, ..Default::default() }, 1, &|_| {});
    let cfg = TrainConfig { contexts_per_batch: 4, queries_per_context: 4, rotate_world: false, foreign_context: true, ..Default::default() };
    let hb = pipeline::train::make_batch(&cfg, &samples, &cache, 5);
    let per = cache.index.tokens * cache.index.dim;
    let n_bags = cache.index.bags.len();
    for bi in 0..hb.b {
        let goal = [hb.goal[bi * 2], hb.goal[bi * 2 + 1]];
        let own = samples.goals.iter().find(|g| g.goal == goal).expect("without world rotation the goal is the sample's").bag;
        let foreign = pipeline::bags::half_away(own, n_bags);
        assert_ne!(bags.bags[own].world_index, bags.bags[foreign].world_index, "context {bi} is of its own world");
        let (first, count) = cache.index.bags[foreign];
        let slots: Vec<usize> = (0..hb.n).map(|j| bi * hb.n + j).filter(|&k| !hb.pad[k]).collect();
        assert_eq!(slots.len(), count, "context {bi}: all of the foreign exploration's keyframes");
        for (j, &k) in slots.iter().enumerate() {
            assert_eq!(cache.entry(first + j), &hb.tokens[k * per..(k + 1) * per], "context {bi}, keyframe {j}");
            assert_eq!(hb.kf_w[k], 0.0, "a keyframe of another world has no geodesic to this goal");
        }
    }
    // The same step without the ablation reads each goal's own exploration.
    let own = pipeline::train::make_batch(&TrainConfig { foreign_context: false, ..cfg }, &samples, &cache, 5);
    assert_eq!(own.goal, hb.goal, "the ablation changes the contexts, not the goals drawn");
    assert_ne!(own.tokens, hb.tokens);
}
