//! Frontier-based exploration (Yamauchi 1997, nearest-frontier variant as in explore_lite).
//!
//! The robot builds its own occupancy grid from its depth frames, picks the nearest
//! reachable frontier (free cells next to unknown ones, in clusters of at least 0.5 m),
//! drives there with the greedy geodesic follower planned on *its own* map, and repeats
//! until no reachable frontier remains. Unreachable or stale goals are blacklisted.
//!
//! A run records every camera pose along the way. Rendering is deterministic, so a bag is
//! stored as its poses and re-rendered on demand: 313 frames are 7.5 kB, not 54 MB.

use crate::camera::{DepthImage, DepthRenderer};
use crate::expert::Expert;
use crate::geodesic::DistanceField;
use crate::grid::Grid;
use crate::robot::{step, Action, Pose2};
use crate::world::{distance_transform, NavGrid, World};
use serde::{Deserialize, Serialize};

pub const UNKNOWN: u8 = 0;
pub const FREE: u8 = 1;
pub const OCCUPIED: u8 = 2;

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ExploreConfig {
    pub max_steps: usize,
    pub min_frontier_m: f64,
    /// Replan when the current goal has not been reached after this many steps.
    pub goal_timeout_steps: usize,
    /// Heights (m) above the floor that count as obstacles in the robot's map.
    pub obstacle_min_m: f64,
    pub obstacle_max_m: f64,
    /// Plan to a frontier only over cells up to this much further from it than the robot
    /// (building-scale maps); `None` plans over the whole known map.
    #[serde(default)]
    pub goal_field_margin_m: Option<f64>,
}

impl Default for ExploreConfig {
    fn default() -> Self {
        Self { max_steps: 1200, min_frontier_m: 0.75, goal_timeout_steps: 60, obstacle_min_m: 0.08, obstacle_max_m: 2.0, goal_field_margin_m: None }
    }
}

/// One exploration run (a "bag" of camera poses, one frame per pose).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ExplorationRun {
    pub world: String,
    pub start: Pose2,
    /// Camera pose of every depth frame, in order.
    pub poses: Vec<Pose2>,
    pub path_length_m: f64,
    /// Fraction of the navigable area (start component) that the robot's map marks free.
    pub coverage: f64,
    pub collisions: usize,
}

/// The robot's occupancy map.
pub struct KnownMap {
    pub cells: Grid<u8>,
    /// Box `[x0, y0, x1, y1)` of the cells `integrate` changed since the last `update_nav`.
    dirty: Option<[usize; 4]>,
    /// Navigability as of the last `update_nav`.
    free: Option<Grid<bool>>,
}

impl KnownMap {
    pub fn new(world: &World) -> Self {
        Self { cells: world.height_m.like(UNKNOWN), dirty: None, free: None }
    }

    fn set(&mut self, i: usize, j: usize, v: u8) {
        let c = self.cells.at_mut(i, j);
        if *c != v {
            *c = v;
            self.dirty = Some(match self.dirty {
                None => [i, j, i + 1, j + 1],
                Some([x0, y0, x1, y1]) => [x0.min(i), y0.min(j), x1.max(i + 1), y1.max(j + 1)],
            });
        }
    }

    /// The navigability belief of `nav_grid` (without clearances), brought up to date where
    /// `integrate` changed cells: a cell's navigability depends only on the cells within the
    /// robot's radius of it, so only those near a change are recomputed, each from a distance
    /// transform over a window that holds every obstacle that close.
    pub fn update_nav(&mut self, radius_m: f64) -> NavGrid {
        let g = &self.cells;
        let thresh = radius_m / g.resolution_m + 0.5;
        let reach = thresh.ceil() as usize + 1;
        let mut free = self.free.take().unwrap_or_else(|| g.like(false));
        if let Some([x0, y0, x1, y1]) = self.dirty.take() {
            let grow = |a: usize, b: usize, n: usize, by: usize| (a.saturating_sub(by), (b + by).min(n));
            let ((ux0, ux1), (uy0, uy1)) = (grow(x0, x1, g.width, reach), grow(y0, y1, g.height, reach));
            let ((wx0, wx1), (wy0, wy1)) = (grow(ux0, ux1, g.width, reach), grow(uy0, uy1, g.height, reach));
            let ww = wx1 - wx0;
            let d = distance_transform(ww, wy1 - wy0, |i, j| *g.at(wx0 + i, wy0 + j) == OCCUPIED);
            for j in uy0..uy1 {
                for i in ux0..ux1 {
                    let k = g.idx(i, j);
                    free.data[k] = g.data[k] == FREE && d[(j - wy0) * ww + (i - wx0)] > thresh;
                }
            }
        }
        let nav = NavGrid { free: free.clone(), clearance_m: g.like(0.0f32), component: g.like(0u32), component_sizes: vec![], radius_m };
        self.free = Some(free);
        nav
    }

    /// Integrates one depth frame taken at `pose`.
    pub fn integrate(&mut self, renderer: &DepthRenderer, frame: &DepthImage, pose: Pose2, cfg: &ExploreConfig) {
        let k = renderer.config.intrinsics;
        let cam_h = renderer.config.mount_height_m;
        let (c, s) = (pose.heading.cos(), pose.heading.sin());
        let res = self.cells.resolution_m;
        for u in 0..k.width {
            let xc = (u as f64 + 0.5 - k.cx) / k.fx;
            let (dx, dy) = (c + xc * s, s - xc * c);
            let norm = (dx * dx + dy * dy).sqrt();
            let mut floor_reach = 0.0f64; // horizontal distance of the furthest floor point
            let mut obstacle_at = f64::INFINITY;
            for v in (0..k.height).step_by(2) {
                let z = frame.at(u, v) as f64;
                if z <= 0.0 {
                    continue;
                }
                let yc = (v as f64 + 0.5 - k.cy) / k.fy;
                let hgt = cam_h - yc * z;
                let r = z * norm;
                if hgt < cfg.obstacle_min_m {
                    floor_reach = floor_reach.max(r);
                } else if hgt < cfg.obstacle_max_m {
                    obstacle_at = obstacle_at.min(r);
                    // Half a cell beyond the surface: the hit lies on the obstacle's face, and
                    // the cell in front of it is floor.
                    let beyond = 0.5 * res / norm;
                    let (px, py) = (pose.x + (z + beyond) * dx, pose.y + (z + beyond) * dy);
                    let (i, j) = self.cells.cell_of(px, py);
                    if self.cells.in_bounds(i, j) {
                        self.set(i as usize, j as usize, OCCUPIED);
                    }
                }
            }
            let reach = floor_reach.min(obstacle_at - res);
            let n = (reach / (res * 0.5)).floor() as usize;
            for t in 0..=n {
                let r = t as f64 * res * 0.5;
                let (px, py) = (pose.x + r * dx / norm, pose.y + r * dy / norm);
                let (i, j) = self.cells.cell_of(px, py);
                if self.cells.in_bounds(i, j) && *self.cells.at(i as usize, j as usize) == UNKNOWN {
                    self.set(i as usize, j as usize, FREE);
                }
            }
        }
    }

    /// The robot's navigability belief: known-free cells clear of known obstacles.
    /// Clearance is computed over the bounding box of the known cells (every known obstacle
    /// lies in it, so the values there are exact); outside it, where all is unknown, it is 0.
    pub fn nav_grid(&self, radius_m: f64) -> NavGrid {
        let g = &self.cells;
        let thresh = radius_m / g.resolution_m + 0.5;
        let mut free = g.like(false);
        let mut clearance_m = g.like(0.0f32);
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        for j in 0..g.height {
            let row = &g.data[j * g.width..(j + 1) * g.width];
            if let (Some(a), Some(b)) = (row.iter().position(|&c| c != UNKNOWN), row.iter().rposition(|&c| c != UNKNOWN)) {
                (x0, x1, y0, y1) = (x0.min(a), x1.max(b + 1), y0.min(j), j + 1);
            }
        }
        if x0 < x1 {
            let cw = x1 - x0;
            let d = distance_transform(cw, y1 - y0, |i, j| *g.at(x0 + i, y0 + j) == OCCUPIED);
            for j in y0..y1 {
                for i in x0..x1 {
                    let (k, dk) = (g.idx(i, j), d[(j - y0) * cw + (i - x0)]);
                    free.data[k] = g.data[k] == FREE && dk > thresh;
                    clearance_m.data[k] = (dk * g.resolution_m) as f32;
                }
            }
        }
        let component = g.like(0u32);
        NavGrid { free, clearance_m, component, component_sizes: vec![], radius_m }
    }

    fn is_frontier(&self, i: usize, j: usize) -> bool {
        let g = &self.cells;
        if *g.at(i, j) != FREE {
            return false;
        }
        [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)].iter().any(|&(di, dj)| g.get(i as i64 + di, j as i64 + dj).is_some_and(|&c| c == UNKNOWN))
    }

    fn frontier_near(&self, i: i64, j: i64, r: i64) -> bool {
        (-r..=r).any(|dj| {
            (-r..=r).any(|di| {
                let (a, b) = (i + di, j + dj);
                self.cells.in_bounds(a, b) && self.is_frontier(a as usize, b as usize)
            })
        })
    }

    /// Frontier clusters (8-connected) of at least `min_cells` cells.
    pub fn frontiers(&self, min_cells: usize) -> Vec<Vec<usize>> {
        let g = &self.cells;
        let mut seen = vec![false; g.data.len()];
        let mut out = Vec::new();
        for j in 0..g.height {
            for i in 0..g.width {
                let k = g.idx(i, j);
                if seen[k] || !self.is_frontier(i, j) {
                    continue;
                }
                let mut cluster = vec![];
                let mut stack = vec![k];
                seen[k] = true;
                while let Some(c) = stack.pop() {
                    cluster.push(c);
                    let (ci, cj) = ((c % g.width) as i64, (c / g.width) as i64);
                    for dj in -1..=1 {
                        for di in -1..=1 {
                            let (ni, nj) = (ci + di, cj + dj);
                            if !g.in_bounds(ni, nj) {
                                continue;
                            }
                            let n = g.idx(ni as usize, nj as usize);
                            if !seen[n] && self.is_frontier(ni as usize, nj as usize) {
                                seen[n] = true;
                                stack.push(n);
                            }
                        }
                    }
                }
                if cluster.len() >= min_cells {
                    out.push(cluster);
                }
            }
        }
        out
    }
}

/// Runs one exploration from `start` in `world` (ground-truth navigability `nav` moves the
/// robot; the robot plans only on what it has seen).
pub fn explore(world: &World, nav: &NavGrid, renderer: &DepthRenderer, start: Pose2, cfg: &ExploreConfig) -> ExplorationRun {
    let mut map = KnownMap::new(world);
    let mut pose = start;
    let mut poses = vec![pose];
    let mut path = 0.0;
    let mut collisions = 0;
    let frame = renderer.render(world, pose.x, pose.y, pose.heading, None);
    map.integrate(renderer, &frame, pose, cfg);
    let mut steps = 0usize;
    let mut do_action = |pose: &mut Pose2, a: Action, map: &mut KnownMap, poses: &mut Vec<Pose2>| {
        let s = step(nav, *pose, a);
        path += s.moved_m;
        collisions += s.collided as usize;
        *pose = s.pose;
        poses.push(*pose);
        let f = renderer.render(world, pose.x, pose.y, pose.heading, None);
        map.integrate(renderer, &f, *pose, cfg);
    };
    // Initial sweep: a full turn in place.
    for _ in 0..11 {
        do_action(&mut pose, Action::TurnLeft, &mut map, &mut poses);
        steps += 1;
    }
    let res = world.resolution_m();
    let min_cells = (cfg.min_frontier_m / res).ceil() as usize;
    let mut blacklist: Vec<(f64, f64)> = Vec::new();
    'outer: while steps < cfg.max_steps {
        let known = map.update_nav(nav.radius_m);
        let clusters = map.frontiers(min_cells);
        let width = map.cells.width;
        // Compared as stored (f32), so the choice below is the one a full field would give.
        let candidate = |c: usize, d: f32| {
            let (cx, cy) = map.cells.center_of((c % width) as i64, (c / width) as i64);
            d as f64 >= 0.5 && !blacklist.iter().any(|b| (b.0 - cx).abs() < 0.5 && (b.1 - cy).abs() < 0.5)
        };
        let mut in_cluster = vec![false; map.cells.data.len()];
        for &c in clusters.iter().flatten() {
            in_cluster[c] = true;
        }
        // Cells are accepted nearest first: past the first candidate frontier cell, every
        // cell that could beat it has its final distance.
        let mut first: Option<f32> = None;
        let from_robot = DistanceField::compute_until(&known, (pose.x, pose.y), |c, d| {
            let d = d as f32;
            if first.is_some_and(|f| d > f) {
                return true;
            }
            if first.is_none() && in_cluster[c] && candidate(c, d) {
                first = Some(d);
            }
            false
        });
        // Nearest reachable frontier point over all clusters.
        let mut best: Option<(f64, usize)> = None;
        for cluster in clusters {
            for &c in &cluster {
                let d = from_robot.dist_m[c] as f64;
                if !d.is_finite() || d < 0.5 {
                    continue;
                }
                let (cx, cy) = map.cells.center_of((c % map.cells.width) as i64, (c / map.cells.width) as i64);
                if blacklist.iter().any(|b| (b.0 - cx).abs() < 0.5 && (b.1 - cy).abs() < 0.5) {
                    continue;
                }
                if best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, c));
                }
            }
        }
        let Some((_, target)) = best else {
            if std::env::var_os("VNT_EXPLORE_DEBUG").is_some() {
                eprintln!("explore: no frontier at step {steps}, {} blacklisted, robot free in map: {}", blacklist.len(), known.is_free(pose.x, pose.y));
            }
            break;
        };
        let (ti, tj) = ((target % map.cells.width) as i64, (target / map.cells.width) as i64);
        let goal = map.cells.center_of(ti, tj);
        let field = match cfg.goal_field_margin_m {
            None => DistanceField::compute(&known, goal),
            Some(margin) => {
                let robot = known.free.cell_of(pose.x, pose.y);
                let robot = known.free.in_bounds(robot.0, robot.1).then(|| known.free.idx(robot.0 as usize, robot.1 as usize));
                let mut limit = f64::INFINITY;
                DistanceField::compute_until(&known, goal, |c, d| {
                    if Some(c) == robot {
                        limit = d + margin;
                    }
                    d > limit
                })
            }
        };
        // Plan on the robot's own map, but predict moves with the real collision model (a
        // local obstacle sensor): with the belief alone a robot whose cell the map has
        // inflated shut would see no move that helps and give up.
        let mut expert = Expert::new(nav, &field);
        let mut goal_steps = 0;
        loop {
            if steps >= cfg.max_steps {
                break 'outer;
            }
            // Every few steps: once no frontier is left near the goal, replan from here.
            if goal_steps > 0 && goal_steps % 8 == 0 && !map.frontier_near(ti, tj, 6) {
                break;
            }
            if goal_steps >= cfg.goal_timeout_steps {
                blacklist.push(goal);
                break;
            }
            match expert.next_action(pose) {
                r @ (Some(Action::Stop) | None) => {
                    if std::env::var_os("VNT_EXPLORE_DEBUG").is_some() {
                        eprintln!("explore: expert {r:?} after {goal_steps} steps, d={:.2}", field.at(pose.x, pose.y));
                    }
                    if goal_steps == 0 {
                        blacklist.push(goal);
                    }
                    break;
                }
                Some(a) => {
                    do_action(&mut pose, a, &mut map, &mut poses);
                    steps += 1;
                    goal_steps += 1;
                }
            }
        }
    }
    let coverage = coverage(nav, &map, start);
    ExplorationRun { world: world.name.clone(), start, poses, path_length_m: path, coverage, collisions }
}

/// Fraction of the start's navigable component that the map marks free.
pub fn coverage(nav: &NavGrid, map: &KnownMap, start: Pose2) -> f64 {
    let Some(comp) = nav.component_at(start.x, start.y) else { return 0.0 };
    let mut total = 0usize;
    let mut seen = 0usize;
    for k in 0..nav.free.data.len() {
        if nav.component.data[k] == comp {
            total += 1;
            seen += (map.cells.data[k] == FREE) as usize;
        }
    }
    if total == 0 {
        0.0
    } else {
        seen as f64 / total as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::procgen::{generate, ProcgenConfig, Split};
    use crate::{CameraConfig, ROBOT_RADIUS_M};

    #[test]
    fn the_incremental_belief_matches_a_full_recompute_frame_by_frame() {
        let world = generate(Split::Val, 4, &ProcgenConfig::default());
        let nav = world.nav_grid(ROBOT_RADIUS_M);
        let renderer = DepthRenderer::new(CameraConfig::default());
        let comp = nav.largest_component().expect("navigable");
        let mut rng = crate::rng::Rng::new(2);
        let mut map = KnownMap::new(&world);
        let cfg = ExploreConfig::default();
        for k in 0..25 {
            let p = crate::episodes::random_free_point(&nav, comp, &mut rng).expect("point");
            let pose = Pose2::new(p.0, p.1, rng.range(-3.1, 3.1));
            map.integrate(&renderer, &renderer.render(&world, pose.x, pose.y, pose.heading, None), pose, &cfg);
            if k % 3 == 0 {
                assert_eq!(map.update_nav(ROBOT_RADIUS_M).free, map.nav_grid(ROBOT_RADIUS_M).free, "after frame {k}");
            }
        }
        let free = map.update_nav(ROBOT_RADIUS_M).free;
        assert!(free.data.iter().filter(|&&f| f).count() > 1000);
        assert_eq!(free, map.nav_grid(ROBOT_RADIUS_M).free);
    }
}
