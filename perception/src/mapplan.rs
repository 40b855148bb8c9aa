//! The map-and-plan core of the OctoMap + A* pipeline (paper Sec. IV-E), shared by the
//! benchmark (`pipeline::mapplan`) and the stack's map teacher (`nodes::teacher`): the voxel
//! map projected to a 2-D grid, A* on it, and a follower that turns the path into the
//! discrete actions.

use crate::octomap::VoxelMap;
use sim::grid::Grid;
use sim::robot::{wrap_angle, Action};
use sim::{NavGrid, Pose2, World, ROBOT_RADIUS_M};
use std::collections::BinaryHeap;

/// The projected 2-D map.
#[derive(Clone, Debug, PartialEq, Eq, Copy)]
pub enum Cell {
    Unknown,
    Free,
    Occupied,
}

pub struct ProjectedMap {
    pub cells: Grid<Cell>,
}

impl ProjectedMap {
    /// The navigability grid: obstacles (and unknown space unless `unknown_free`) inflated
    /// by the robot radius.
    pub fn nav(&self, ceiling_m: f32, unknown_free: bool) -> NavGrid {
        let height_m = Grid {
            width: self.cells.width,
            height: self.cells.height,
            resolution_m: self.cells.resolution_m,
            origin_m: self.cells.origin_m,
            data: self.cells.data.iter().map(|c| if *c == Cell::Occupied || (*c == Cell::Unknown && !unknown_free) { 1.0 } else { 0.0 }).collect(),
        };
        World { name: "octomap".into(), height_m, ceiling_m }.nav_grid(ROBOT_RADIUS_M)
    }
}

/// Projects the voxels between `band_m` above the floor onto a grid shaped like `like`:
/// occupied if any is occupied, free if any is free, else unknown.
pub fn project<T: Clone>(map: &VoxelMap, like: &Grid<T>, band_m: (f64, f64)) -> ProjectedMap {
    let res = map.config.resolution_m;
    let mut cells = like.like(Cell::Unknown);
    let (z0, z1) = ((band_m.0 / res).floor() as i32, (band_m.1 / res).floor() as i32);
    for (key, _) in map.voxels() {
        if key[2] < z0 || key[2] > z1 {
            continue;
        }
        let c = map.center(key);
        let (i, j) = cells.cell_of(c[0], c[1]);
        if !cells.in_bounds(i, j) {
            continue;
        }
        let cell = cells.at_mut(i as usize, j as usize);
        match (map.occupied(key), *cell) {
            (Some(true), _) => *cell = Cell::Occupied,
            (Some(false), Cell::Unknown) => *cell = Cell::Free,
            _ => {}
        }
    }
    ProjectedMap { cells }
}

/// The world points of a level depth camera's image (`depth_m` row-major, `width` wide),
/// every `stride`-th pixel each way, into `points`: `ray(u, v)` is the pixel centre's ray
/// `(x / z, y / z)` in the optical frame (x right, y down, z forward), `origin` the optical
/// centre and `heading` its forward axis. Pixels with no return (<= 0 or not finite) give
/// no point.
pub fn scan_points(
    depth_m: &[f32],
    width: u32,
    stride: usize,
    ray: impl Fn(f64, f64) -> (f64, f64),
    origin: [f64; 3],
    heading: f64,
    points: &mut Vec<[f64; 3]>,
) {
    points.clear();
    let (c, s) = (heading.cos(), heading.sin());
    let height = depth_m.len() as u32 / width.max(1);
    for v in (0..height).step_by(stride.max(1)) {
        for u in (0..width).step_by(stride.max(1)) {
            let d = depth_m[(v * width + u) as usize] as f64;
            if d.is_nan() || d <= 0.0 || d.is_infinite() {
                continue; // no return (REP 118): OctoMap gets no point
            }
            let (rx, ry) = ray(u as f64 + 0.5, v as f64 + 0.5);
            // Forward is the heading, right is heading - 90 deg.
            let (f, r) = (d, rx * d);
            points.push([origin[0] + f * c + r * s, origin[1] + f * s - r * c, origin[2] - ry * d]);
        }
    }
}

pub type MapAndNavs = (ProjectedMap, (NavGrid, NavGrid));

#[derive(PartialEq)]
struct Open(f64, usize);
impl Eq for Open {}
impl PartialOrd for Open {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Open {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
    }
}

/// A* over the free cells of `nav`, 8-connected without cutting corners; the path runs
/// from `start` to `goal` as cell centres, or `None` when no path exists.
pub fn astar(nav: &NavGrid, start: (i64, i64), goal: (i64, i64)) -> Option<Vec<(i64, i64)>> {
    let g = &nav.free;
    let free = |i: i64, j: i64| g.get(i, j).copied().unwrap_or(false);
    if !free(start.0, start.1) || !free(goal.0, goal.1) {
        return None;
    }
    let (w, h) = (g.width, g.height);
    let id = |i: i64, j: i64| j as usize * w + i as usize;
    let heur = |i: i64, j: i64| {
        let (dx, dy) = ((i - goal.0).abs() as f64, (j - goal.1).abs() as f64);
        dx.max(dy) + (std::f64::consts::SQRT_2 - 1.0) * dx.min(dy)
    };
    let mut cost = vec![f64::INFINITY; w * h];
    let mut parent = vec![usize::MAX; w * h];
    let mut closed = vec![false; w * h];
    let mut open = BinaryHeap::new();
    cost[id(start.0, start.1)] = 0.0;
    open.push(Open(heur(start.0, start.1), id(start.0, start.1)));
    while let Some(Open(_, c)) = open.pop() {
        if closed[c] {
            continue;
        }
        closed[c] = true;
        let (i, j) = ((c % w) as i64, (c / w) as i64);
        if (i, j) == goal {
            let mut path = vec![(i, j)];
            let mut p = c;
            while parent[p] != usize::MAX {
                p = parent[p];
                path.push(((p % w) as i64, (p / w) as i64));
            }
            path.reverse();
            return Some(path);
        }
        for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)] {
            let (ni, nj) = (i + di, j + dj);
            if !free(ni, nj) || (di != 0 && dj != 0 && (!free(i + di, j) || !free(i, j + dj))) {
                continue;
            }
            let n = id(ni, nj);
            let step = if di != 0 && dj != 0 { std::f64::consts::SQRT_2 } else { 1.0 };
            let nc = cost[c] + step;
            if nc < cost[n] {
                cost[n] = nc;
                parent[n] = c;
                open.push(Open(nc + heur(ni, nj), n));
            }
        }
    }
    None
}

/// The free cell of `nav` nearest to `(x, y)` within `max_cells`, by ring search.
fn nearest_free(nav: &NavGrid, x: f64, y: f64, max_cells: i64) -> Option<(i64, i64)> {
    let (ci, cj) = nav.free.cell_of(x, y);
    let mut best: Option<((i64, i64), i64)> = None;
    for r in 0..=max_cells {
        for dj in -r..=r {
            for di in -r..=r {
                if di.abs().max(dj.abs()) != r || !nav.free.get(ci + di, cj + dj).copied().unwrap_or(false) {
                    continue;
                }
                let d2 = di * di + dj * dj;
                if best.is_none_or(|(_, b)| d2 < b) {
                    best = Some(((ci + di, cj + dj), d2));
                }
            }
        }
        if best.is_some() {
            break;
        }
    }
    best.map(|b| b.0)
}

/// A plan in world coordinates: the path's points, ending at the goal or, when the goal
/// itself is blocked in the map, at the free cell nearest to it.
pub struct Plan {
    pub points: Vec<(f64, f64)>,
}

/// Plans on the map from `from` to `goal`, through unknown space only if it must.
pub fn plan(map: &ProjectedMap, navs: &(NavGrid, NavGrid), from: Pose2, goal: [f64; 2]) -> Option<Plan> {
    plan_within(map, navs, from, goal, 10)
}

/// [`plan`], with start and goal moved to the nearest free cell within `max_cells` (a robot
/// pressed against an obstacle stands in its inflation).
pub fn plan_within(map: &ProjectedMap, navs: &(NavGrid, NavGrid), from: Pose2, goal: [f64; 2], max_cells: i64) -> Option<Plan> {
    for nav in [&navs.0, &navs.1] {
        let (Some(s), Some(g)) = (nearest_free(nav, from.x, from.y, max_cells), nearest_free(nav, goal[0], goal[1], max_cells)) else { continue };
        if let Some(cells) = astar(nav, s, g) {
            let points = cells.iter().map(|&(i, j)| map.cells.center_of(i, j)).collect();
            return Some(Plan { points });
        }
    }
    None
}

/// How the follower turns a path into actions.
#[derive(Clone, Copy, Debug)]
pub struct Follower {
    pub stop_radius_m: f64,
    /// It turns when the path's heading is more than this off (rad).
    pub turn_threshold_rad: f64,
    /// How far ahead along the path it aims (m).
    pub lookahead_m: f64,
}

/// The next action toward `plan` from the believed pose `at`.
pub fn follow(plan: &Plan, at: Pose2, goal: [f64; 2], cfg: &Follower) -> Action {
    let end = plan.points[plan.points.len() - 1];
    let near = |p: (f64, f64)| ((p.0 - at.x).powi(2) + (p.1 - at.y).powi(2)).sqrt();
    if near((goal[0], goal[1])) < cfg.stop_radius_m || near(end) < cfg.stop_radius_m {
        return Action::Stop;
    }
    // The path point nearest to the robot, then the first one beyond the look-ahead.
    let closest = (0..plan.points.len()).min_by(|&a, &b| near(plan.points[a]).total_cmp(&near(plan.points[b]))).unwrap_or(0);
    let target = plan.points[closest..].iter().copied().find(|&p| near(p) >= cfg.lookahead_m).unwrap_or(end);
    let e = wrap_angle((target.1 - at.y).atan2(target.0 - at.x) - at.heading);
    if e > cfg.turn_threshold_rad {
        Action::TurnLeft
    } else if e < -cfg.turn_threshold_rad {
        Action::TurnRight
    } else {
        Action::Forward
    }
}
