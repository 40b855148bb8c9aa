//! The "OctoMap + A*" baseline of paper Sec. IV-E: a conventional map-and-plan pipeline
//! run on the same episodes, bags and discrete actions as the learned planner.
//!
//! 1. The bag's depth frames (keyframes or all frames) are re-rendered at their true poses
//!    and fused at their *logged* poses (noisy in the noise experiment) into an occupancy
//!    map with OctoMap's sensor model (`perception::octomap`), 0.05 m voxels.
//! 2. The voxels between `band_m` above the floor (what the robot's body can hit) are
//!    projected onto a 2-D grid: occupied if any is occupied, free if any is free, else
//!    unknown; obstacles (and unknown space) are inflated by the robot radius.
//! 3. A* (8-connected, no corner cutting, octile heuristic) plans from the robot's believed
//!    pose to the goal; if unknown space must be crossed, it plans again treating unknown
//!    as free. A follower turns the path into FORWARD / TURN actions and calls STOP within
//!    `stop_radius_m` of the goal.
//! 4. As the learned planner, it replans every h = 4 actions from the pose it believes.
//!
//! In the noise experiment the paper perturbs the frame poses and the robot's pose afresh at
//! every query, as `pipeline::eval` does for VNT-PA. A full fusion per query would cost
//! minutes per episode, so each bag gets a pool of [`MapPlanConfig::noise_maps`] maps, each
//! fused at its own independent perturbation of every frame pose, and every query plans on
//! one drawn at random: consecutive queries see different errors, as with a fresh
//! perturbation. `noise_maps = 1` is the older protocol (one perturbation per bag, kept by
//! all its queries), which lets a false obstacle stand for a whole episode.

use crate::bags::{Bag, BagSet, EpisodeSet};
use crate::eval::closed_loop::{by_world, EpisodeTrace, EvalOptions, PolicyRollout};
pub use perception::mapplan::{astar, plan, project, Cell, MapAndNavs, Plan, ProjectedMap};
use perception::octomap::{OccupancyConfig, VoxelMap};
use serde::{Deserialize, Serialize};
use sim::episodes::{EpisodeResult, MAX_EPISODE_STEPS};
use sim::rng::Rng;
use sim::robot::Action;
use sim::{CameraConfig, DepthRenderer, DistanceField, Pose2, World};

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MapPlanConfig {
    /// Fuse every frame of the bag, not only its keyframes.
    pub all_frames: bool,
    /// Every `pixel_stride`-th pixel in each image direction casts a ray (1 = every pixel,
    /// as the paper does).
    pub pixel_stride: usize,
    /// Heights above the floor (m) whose voxels are projected onto the 2-D grid.
    pub band_m: (f64, f64),
    /// Actions executed per plan (the learned planner's h).
    pub replan_every: usize,
    pub stop_radius_m: f64,
    /// The follower turns when the path's heading is more than this off (rad).
    pub turn_threshold_rad: f64,
    /// How far ahead along the path the follower aims (m).
    pub lookahead_m: f64,
    /// With pose noise: independently perturbed maps per bag, one drawn per query (see the
    /// module docs). Unused with exact poses.
    #[serde(default = "default_noise_maps")]
    pub noise_maps: usize,
}

/// Enough for consecutive queries to rarely share a perturbation; each costs one fusion.
pub const DEFAULT_NOISE_MAPS: usize = 8;

/// Configs written before the pool existed used one perturbation per bag.
fn default_noise_maps() -> usize {
    1
}

impl MapPlanConfig {
    pub fn follower(&self) -> perception::mapplan::Follower {
        perception::mapplan::Follower { stop_radius_m: self.stop_radius_m, turn_threshold_rad: self.turn_threshold_rad, lookahead_m: self.lookahead_m }
    }
}

impl Default for MapPlanConfig {
    fn default() -> Self {
        Self {
            all_frames: false,
            pixel_stride: 1,
            band_m: (0.1, 1.2),
            replan_every: 4,
            stop_radius_m: 0.15,
            turn_threshold_rad: 15f64.to_radians(),
            lookahead_m: 0.35,
            noise_maps: DEFAULT_NOISE_MAPS,
        }
    }
}

/// Fuses depth frames into the occupancy map and projects it. `true_poses` are where the
/// frames are rendered, `logged` where they are put.
pub fn build_map(world: &World, renderer: &DepthRenderer, true_poses: &[Pose2], logged: &[Pose2], cfg: &MapPlanConfig) -> ProjectedMap {
    let cam = &renderer.config;
    let k = cam.intrinsics;
    let ext = world.height_m.extent_m();
    let o = world.height_m.origin_m;
    let occ = OccupancyConfig { max_range_m: Some(cam.max_range_m), ..Default::default() };
    let mut map = VoxelMap::bounded(occ, [o[0] - 1.0, o[1] - 1.0, -0.2], [o[0] + ext[0] + 1.0, o[1] + ext[1] + 1.0, world.ceiling_m as f64 + 0.2]);
    let stride = cfg.pixel_stride.max(1);
    let mut points = Vec::with_capacity((k.width * k.height) as usize);
    for (t, l) in true_poses.iter().zip(logged) {
        let img = renderer.render(world, t.x, t.y, t.heading, None);
        perception::mapplan::scan_points(&img.depth_m, k.width, stride, |u, v| k.ray(u, v), [l.x, l.y, cam.mount_height_m], l.heading, &mut points);
        map.insert_scan([l.x, l.y, cam.mount_height_m], &points);
    }
    project(&map, &world.height_m, cfg.band_m)
}

/// The next action toward `plan` from the believed pose `at`.
pub fn follow(plan: &Plan, at: Pose2, goal: [f64; 2], cfg: &MapPlanConfig) -> Action {
    perception::mapplan::follow(plan, at, goal, &cfg.follower())
}

fn frames_of(bag: &Bag, cfg: &MapPlanConfig) -> Vec<usize> {
    if cfg.all_frames {
        (0..bag.poses.len()).collect()
    } else {
        bag.keyframes.clone()
    }
}

/// The maps one bag's queries plan on: one at the true poses, or with pose noise
/// `cfg.noise_maps` maps, each fused at its own perturbation of every frame pose. The first
/// perturbation is the one-per-bag protocol's, so that `noise_maps = 1` reproduces it.
pub fn bag_maps(world: &World, renderer: &DepthRenderer, true_poses: &[Pose2], cfg: &MapPlanConfig, opts: &EvalOptions, bag: usize) -> Vec<MapAndNavs> {
    let noisy = opts.pose_noise_m > 0.0 || opts.heading_noise_rad > 0.0;
    let pool = if noisy { cfg.noise_maps.max(1) } else { 1 };
    (0..pool as u64)
        .map(|k| {
            let mut map_rng = Rng::derive(opts.seed ^ 0x0C70 ^ (k << 32), bag as u64);
            let logged: Vec<Pose2> = if noisy { true_poses.iter().map(|&p| opts.jitter(&mut map_rng, p)).collect() } else { true_poses.to_vec() };
            let map = build_map(world, renderer, true_poses, &logged, cfg);
            let navs = (map.nav(world.ceiling_m, false), map.nav(world.ceiling_m, true));
            (map, navs)
        })
        .collect()
}

/// Runs every episode with the map-and-plan pipeline; results in episode order.
pub fn evaluate(episodes: &EpisodeSet, bags: &BagSet, cfg: &MapPlanConfig, opts: &EvalOptions, progress: &(dyn Fn(usize) + Sync)) -> Vec<EpisodeTrace> {
    let renderer = DepthRenderer::new(CameraConfig::default());
    let noisy = opts.pose_noise_m > 0.0 || opts.heading_noise_rad > 0.0;
    // Per world: the last bag's maps, each with its two navigability grids.
    by_world(
        episodes,
        bags,
        progress,
        |_| None::<(usize, Vec<MapAndNavs>)>,
        |cached, world, nav, i| {
            let ep = &episodes.episodes[i];
            let bag = &bags.bags[ep.bag];
            let mut rng = Rng::derive(opts.seed, i as u64);
            let entry = match cached.take() {
                Some(c) if c.0 == ep.bag => c,
                _ => {
                    let true_poses: Vec<Pose2> = frames_of(bag, cfg).iter().map(|&f| bag.pose(f)).collect();
                    (ep.bag, bag_maps(world, &renderer, &true_poses, cfg, opts, ep.bag))
                }
            };
            let field = DistanceField::compute(nav, (ep.goal[0], ep.goal[1]));
            let mut run = PolicyRollout::new(ep.start);
            'episode: while run.steps < MAX_EPISODE_STEPS {
                // This query's map error (drawn only from a pool, so that exact poses and
                // the one-map protocol keep their random streams).
                let pool = entry.1.len();
                let (map, navs) = &entry.1[if pool > 1 { rng.below(pool) } else { 0 }];
                // The believed pose: the true one with this query's error, carried by
                // odometry (exact) until the next query.
                let pose = run.final_pose();
                let believed = if noisy { opts.jitter(&mut rng, pose) } else { pose };
                let (dx, dy, dh) = (believed.x - pose.x, believed.y - pose.y, believed.heading - pose.heading);
                let Some(p) = plan(map, navs, believed, ep.goal) else {
                    run.act(nav, Action::Stop);
                    break;
                };
                for _ in 0..cfg.replan_every {
                    let pose = run.final_pose();
                    let at = Pose2::new(pose.x + dx, pose.y + dy, pose.heading + dh);
                    if !run.act(nav, follow(&p, at, ep.goal, cfg)) {
                        break 'episode;
                    }
                }
            }
            let end = run.final_pose();
            let trace = EpisodeTrace { result: EpisodeResult::new(ep, run.called_stop, field.at(end.x, end.y), run.length_m, run.steps), path: run.path };
            *cached = Some(entry);
            trace
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim::grid::Grid;
    use sim::robot::step;
    use sim::ROBOT_RADIUS_M;

    /// A 4 x 3 m room (0.05 m cells) with a wall across x = 2 m, open for y > 2.2 m.
    fn room() -> World {
        let (w, h) = (80, 60);
        let mut g = Grid::new(w, h, 0.05, [0.0, 0.0], 0.0f32);
        for j in 0..h {
            for i in 0..w {
                let border = i == 0 || j == 0 || i == w - 1 || j == h - 1;
                let wall = i == 40 && j < 44;
                if border || wall {
                    *g.at_mut(i, j) = 2.0;
                }
            }
        }
        World { name: "room".into(), height_m: g, ceiling_m: 2.5 }
    }

    #[test]
    fn astar_finds_the_octile_shortest_path_around_a_wall() {
        let w = room();
        let nav = w.nav_grid(ROBOT_RADIUS_M);
        let (s, g) = ((20, 20), (60, 20));
        let p = astar(&nav, s, g).expect("path around the wall");
        assert_eq!((p[0], p[p.len() - 1]), (s, g));
        assert!(p.windows(2).all(|c| (c[0].0 - c[1].0).abs() <= 1 && (c[0].1 - c[1].1).abs() <= 1));
        assert!(p.iter().all(|&(i, j)| *nav.free.at(i as usize, j as usize)));
        // Length against the grid's own geodesic (fast marching, a shade shorter than octile).
        let len: f64 = p.windows(2).map(|c| if c[0].0 != c[1].0 && c[0].1 != c[1].1 { 0.05 * std::f64::consts::SQRT_2 } else { 0.05 }).sum();
        let fm = DistanceField::compute(&nav, nav.free.center_of(g.0, g.1)).at(nav.free.center_of(s.0, s.1).0, nav.free.center_of(s.0, s.1).1);
        assert!(len >= fm - 1e-6 && len < fm * 1.09, "A* {len} vs geodesic {fm}");
        // Closing the gap leaves no path.
        let mut closed = room();
        for j in 0..60 {
            *closed.height_m.at_mut(40, j) = 2.0;
        }
        assert!(astar(&closed.nav_grid(ROBOT_RADIUS_M), s, g).is_none());
    }

    #[test]
    fn the_fused_map_sees_the_wall_and_the_floor_in_front_of_it() {
        let w = room();
        let r = DepthRenderer::new(CameraConfig::default());
        // Facing the wall (+x) from 1 m in front of it.
        let at = [Pose2::new(1.0, 1.0, 0.0)];
        let m = build_map(&w, &r, &at, &at, &MapPlanConfig { pixel_stride: 2, ..Default::default() });
        let c = |x: f64, y: f64| {
            let (i, j) = m.cells.cell_of(x, y);
            *m.cells.at(i as usize, j as usize)
        };
        assert_eq!(c(2.02, 1.0), Cell::Occupied, "the wall ahead");
        assert_eq!(c(1.5, 1.0), Cell::Free, "the floor between");
        assert_eq!(c(3.0, 1.0), Cell::Unknown, "behind the wall");
        assert_eq!(c(0.5, 1.0), Cell::Unknown, "behind the camera");
        // A pose error shifts the wall in the map by the same amount.
        let logged = [Pose2::new(1.3, 1.0, 0.0)];
        let m2 = build_map(&w, &r, &at, &logged, &MapPlanConfig { pixel_stride: 2, ..Default::default() });
        let at2 = |x: f64| {
            let (i, j) = m2.cells.cell_of(x, 1.0);
            *m2.cells.at(i as usize, j as usize)
        };
        assert!([2.27, 2.32, 2.37].iter().any(|&x| at2(x) == Cell::Occupied), "the wall, 0.3 m further");
        assert_eq!(at2(2.02), Cell::Free, "where the wall really is, the shifted map sees floor");
    }

    #[test]
    fn with_pose_noise_each_map_of_the_pool_has_its_own_perturbation() {
        let w = room();
        let r = DepthRenderer::new(CameraConfig::default());
        let views: Vec<Pose2> = (0..6).map(|k| Pose2::new(1.0, 1.5, k as f64 * 1.05)).collect();
        let cfg = MapPlanConfig { pixel_stride: 2, noise_maps: 3, ..Default::default() };
        let exact = bag_maps(&w, &r, &views, &cfg, &EvalOptions::default(), 0);
        assert_eq!(exact.len(), 1, "exact poses need one map");
        let noisy = EvalOptions { pose_noise_m: 0.1, heading_noise_rad: 0.2, seed: 5, ..Default::default() };
        let pool = bag_maps(&w, &r, &views, &cfg, &noisy, 0);
        assert_eq!(pool.len(), 3);
        let cells = |m: &MapAndNavs| m.0.cells.data.clone();
        assert!(cells(&pool[0]) != cells(&pool[1]) && cells(&pool[1]) != cells(&pool[2]) && cells(&pool[0]) != cells(&exact[0]));
        // The one-map protocol's map is the pool's first, and the pool is reproducible.
        let one = bag_maps(&w, &r, &views, &MapPlanConfig { noise_maps: 1, ..cfg.clone() }, &noisy, 0);
        assert_eq!((one.len(), cells(&one[0])), (1, cells(&pool[0])));
        assert!(bag_maps(&w, &r, &views, &cfg, &noisy, 0).iter().zip(&pool).all(|(a, b)| cells(a) == cells(b)));
        // Another bag draws other perturbations.
        assert!(cells(&bag_maps(&w, &r, &views, &cfg, &noisy, 1)[0]) != cells(&pool[0]));
    }

    #[test]
    fn the_follower_reaches_a_goal_behind_the_wall_with_the_discrete_actions() {
        let w = room();
        let nav = w.nav_grid(ROBOT_RADIUS_M);
        let r = DepthRenderer::new(CameraConfig::default());
        // A map made from views all around the room.
        let views: Vec<Pose2> = (0..12)
            .flat_map(|k| [Pose2::new(1.0, 1.5, k as f64 * 0.52), Pose2::new(3.0, 1.5, k as f64 * 0.52), Pose2::new(2.0, 2.6, k as f64 * 0.52)])
            .collect();
        let cfg = MapPlanConfig { pixel_stride: 2, ..Default::default() };
        let map = build_map(&w, &r, &views, &views, &cfg);
        let navs = (map.nav(w.ceiling_m, false), map.nav(w.ceiling_m, true));
        let goal = [3.0, 1.0];
        let mut pose = Pose2::new(1.0, 1.0, std::f64::consts::PI);
        let mut stopped = false;
        for _ in 0..200 {
            let p = plan(&map, &navs, pose, goal).expect("a plan");
            let a = follow(&p, pose, goal, &cfg);
            if a == Action::Stop {
                stopped = true;
                break;
            }
            pose = step(&nav, pose, a).pose;
        }
        assert!(stopped, "never stopped; at {pose:?}");
        assert!(((pose.x - goal[0]).powi(2) + (pose.y - goal[1]).powi(2)).sqrt() < 0.2, "stopped at {pose:?}");
    }
}
