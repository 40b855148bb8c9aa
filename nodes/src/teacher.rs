//! Experts that label the states a robot visits (`vnt node teacher`): for a query pose and a
//! goal, the action chunk the expert would execute. Two of them:
//!
//! - [`GeodesicExpert`]: the simulator's greedy geodesic follower on the true map (what the
//!   training data is labelled with; for simulation and tests);
//! - [`MapExpert`]: OctoMap + A* over the robot's own exploration frames (what a real robot
//!   has: no ground-truth map, exact poses at mapping time). Its chunk is the follower's
//!   actions dead-reckoned on its own map.

use perception::mapplan::{follow, plan, plan_within, project, Follower, MapAndNavs};
use perception::octomap::{OccupancyConfig, VoxelMap};
use sim::robot::Action;
use sim::{DistanceField, NavGrid, Pose2, World};

/// An expert's chunk of `h` actions (indices of `sim::Action`, STOP-padded after a STOP).
fn padded(actions: &[Action], h: usize) -> Vec<u8> {
    (0..h).map(|i| actions.get(i).copied().unwrap_or(Action::Stop) as u8).collect()
}

pub struct GeodesicExpert {
    nav: NavGrid,
    /// The last goal's distance field (a teacher labels one episode's queries in a row).
    field: Option<([f64; 2], DistanceField)>,
}

impl GeodesicExpert {
    pub fn new(world: &World) -> Self {
        Self { nav: world.nav_grid(sim::ROBOT_RADIUS_M), field: None }
    }

    /// `None` where the goal cannot be reached from `from`.
    pub fn chunk(&mut self, from: Pose2, goal: [f64; 2], h: usize) -> Option<Vec<u8>> {
        if !matches!(&self.field, Some((g, _)) if *g == goal) {
            self.field = Some((goal, DistanceField::compute(&self.nav, (goal[0], goal[1]))));
        }
        let (_, field) = self.field.as_ref()?;
        if !field.at(from.x, from.y).is_finite() {
            return None;
        }
        Some(padded(&sim::expert::rollout(&self.nav, field, from, h).actions, h))
    }
}

/// Pinhole intrinsics of a depth image, ROS-free: pixel (u, v) has its centre at (u + 0.5, v + 0.5).
#[derive(Clone, Copy, Debug)]
pub struct Pinhole {
    pub width: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

pub struct MapExpert {
    voxels: VoxelMap,
    /// The box the fused frames cover (x, y), for the projected grid.
    lo: [f64; 2],
    hi: [f64; 2],
    pub frames: usize,
    /// The projection and its two navigability grids, made again when frames were added.
    projected: Option<(usize, MapAndNavs)>,
    pub follower: Follower,
    pub band_m: (f64, f64),
    pub pixel_stride: usize,
    grid_m: f64,
    points: Vec<[f64; 3]>,
}

impl Default for MapExpert {
    fn default() -> Self {
        Self::new(10.0, 2)
    }
}

impl MapExpert {
    /// OctoMap's sensor model with rays up to `max_range_m`, every `pixel_stride`-th pixel.
    pub fn new(max_range_m: f64, pixel_stride: usize) -> Self {
        let occ = OccupancyConfig { max_range_m: Some(max_range_m), ..Default::default() };
        Self {
            grid_m: occ.resolution_m,
            voxels: VoxelMap::new(occ),
            lo: [f64::INFINITY; 2],
            hi: [f64::NEG_INFINITY; 2],
            frames: 0,
            projected: None,
            // The benchmark's follower (`pipeline::mapplan::MapPlanConfig::default`).
            follower: Follower { stop_radius_m: 0.15, turn_threshold_rad: 15f64.to_radians(), lookahead_m: 0.35 },
            band_m: (0.1, 1.2),
            pixel_stride,
            points: vec![],
        }
    }

    /// Fuses one depth image (metres, row-major) taken from `origin` looking along `heading`.
    pub fn add_frame(&mut self, depth_m: &[f32], k: Pinhole, origin: [f64; 3], heading: f64) {
        let mut points = std::mem::take(&mut self.points);
        perception::mapplan::scan_points(depth_m, k.width, self.pixel_stride, |u, v| ((u - k.cx) / k.fx, (v - k.cy) / k.fy), origin, heading, &mut points);
        for p in points.iter().chain(std::iter::once(&origin)) {
            self.lo = [self.lo[0].min(p[0]), self.lo[1].min(p[1])];
            self.hi = [self.hi[0].max(p[0]), self.hi[1].max(p[1])];
        }
        self.voxels.insert_scan(origin, &points);
        self.points = points;
        self.frames += 1;
    }

    fn navs(&mut self) -> Option<&MapAndNavs> {
        if self.frames == 0 {
            return None;
        }
        if !matches!(&self.projected, Some((n, _)) if *n == self.frames) {
            // Cells on the voxel grid (origin a multiple of the voxel size) over what was seen:
            // no unknown margin beyond the outermost hits, which a plan through unknown space
            // would take as a way around the building.
            let r = self.grid_m;
            let o = [(self.lo[0] / r).floor() * r, (self.lo[1] / r).floor() * r];
            let (w, h) = (((self.hi[0] - o[0]) / r).ceil() as usize + 1, ((self.hi[1] - o[1]) / r).ceil() as usize + 1);
            let like = sim::grid::Grid::new(w.max(1), h.max(1), r, o, ());
            let map = project(&self.voxels, &like, self.band_m);
            let ceiling_m = 2.5;
            let navs = (map.nav(ceiling_m, false), map.nav(ceiling_m, true));
            self.projected = Some((self.frames, (map, navs)));
        }
        self.projected.as_ref().map(|(_, m)| m)
    }

    /// A* on the map from `from` to `goal` (from a free cell within 1.5 m when the benchmark's
    /// 0.5 m finds none), then `h` actions of the follower along it,
    /// dead-reckoned on the map (unknown space free); `None` where no path exists.
    pub fn chunk(&mut self, from: Pose2, goal: [f64; 2], h: usize) -> Option<Vec<u8>> {
        let follower = self.follower;
        let (map, navs) = self.navs()?;
        // The benchmark's search radius first, then a wider one for a robot stuck at a wall.
        let path = plan(map, navs, from, goal).or_else(|| plan_within(map, navs, from, goal, 30))?;
        let (mut pose, mut actions) = (from, vec![]);
        for _ in 0..h {
            let a = follow(&path, pose, goal, &follower);
            actions.push(a);
            if a == Action::Stop {
                break;
            }
            pose = sim::robot::step(&navs.1, pose, a).pose;
        }
        Some(padded(&actions, h))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_geodesic_expert_labels_the_way_the_training_data_does() {
        let world = sim::procgen::generate(sim::procgen::Split::Val, 0, &Default::default());
        let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
        let mut e = GeodesicExpert::new(&world);
        let free = (0..nav.free.data.len()).find(|&i| nav.free.data[i]).expect("a free cell");
        let c = nav.free.center_of((free % nav.free.width) as i64, (free / nav.free.width) as i64);
        let far = (0..nav.free.data.len()).rev().find(|&i| nav.free.data[i]).expect("another free cell");
        let goal = nav.free.center_of((far % nav.free.width) as i64, (far / nav.free.width) as i64);
        let from = Pose2::new(c.0, c.1, 0.3);
        let got = e.chunk(from, [goal.0, goal.1], 8).expect("a reachable goal");
        let field = DistanceField::compute(&nav, goal);
        let want = padded(&sim::expert::rollout(&nav, &field, from, 8).actions, 8);
        assert_eq!((got.len(), &got), (8, &want));
        // Outside the map: no label.
        assert!(e.chunk(Pose2::new(-50.0, -50.0, 0.0), [goal.0, goal.1], 8).is_none());
    }

    #[test]
    fn the_map_expert_plans_around_the_wall_it_saw_and_stops_at_the_goal() {
        // A 4 x 3 m room with a wall across x = 2 m, open for y > 1.8 m.
        let (w, h) = (80, 60);
        let mut g = sim::grid::Grid::new(w, h, 0.05, [0.0, 0.0], 0.0f32);
        for j in 0..h {
            for i in 0..w {
                if i == 0 || j == 0 || i == w - 1 || j == h - 1 || (i == 40 && j < 36) {
                    *g.at_mut(i, j) = 2.0;
                }
            }
        }
        let world = World { name: "room".into(), height_m: g, ceiling_m: 2.5 };
        let r = sim::DepthRenderer::new(sim::CameraConfig::default());
        let k = r.config.intrinsics;
        let mut e = MapExpert::new(r.config.max_range_m, 2);
        assert!(e.chunk(Pose2::new(1.0, 1.0, 0.0), [3.0, 1.0], 8).is_none(), "no frames, no map");
        for p in (0..12).flat_map(|s| [Pose2::new(1.0, 1.5, s as f64 * 0.52), Pose2::new(3.0, 1.5, s as f64 * 0.52), Pose2::new(2.0, 2.6, s as f64 * 0.52)]) {
            let img = r.render(&world, p.x, p.y, p.heading, None);
            e.add_frame(&img.depth_m, Pinhole { width: k.width, fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy }, [p.x, p.y, r.config.mount_height_m], p.heading);
        }
        // Driving the expert's chunks on the true map reaches the goal behind the wall.
        let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
        let (goal, mut pose, mut stopped) = ([3.0, 1.0], Pose2::new(1.0, 1.0, std::f64::consts::PI), false);
        'drive: for _ in 0..60 {
            for &a in e.chunk(pose, goal, 4).expect("a path").iter() {
                let a = Action::from_index(a as usize).expect("an action");
                if a == Action::Stop {
                    stopped = true;
                    break 'drive;
                }
                pose = sim::robot::step(&nav, pose, a).pose;
            }
        }
        assert!(stopped && pose.dist(&Pose2::new(goal[0], goal[1], 0.0)) < 0.2, "stopped {stopped} at {pose:?}");
    }
}
