//! Building-scale procedural floor plans (generator 2), shaped after real maps: 10-90 m
//! buildings of corridors (1.2-3 m wide) with rooms off them, open halls with racks and desk
//! clusters, doors of 0.8-1.2 m, rounded room corners, clutter of every height, the whole
//! plan at any angle, and the artefacts of a SLAM map (wall gaps, ragged wall edges, unknown
//! pockets) at resolutions of 0.025-0.1 m.
//!
//! Like `procgen`, a world is a pure function of `(split, index)`; the streams are salted so
//! that `buildings` world `train:3` shares nothing with `procgen`'s `train:3`.

use crate::grid::Grid;
use crate::procgen::{find, one_component, union, Rect, Split};
use crate::rng::Rng;
use crate::world::World;

/// Salt of the building generator's seed streams.
const STREAM_SALT: u64 = 0x6275_696c_6432;

/// Largest side in cells: keeps a 90 m building at 0.05 m and caps finer resolutions there.
const MAX_SIDE_CELLS: f64 = 1900.0;

/// Generates building `index` of a split.
pub fn generate(split: Split, index: u32) -> World {
    let seed = Rng::derive(split.stream() ^ STREAM_SALT, index as u64).next_u64();
    let mut world = generate_seeded(seed);
    world.name = format!("building-{}-{index:04}", split.name());
    world
}

struct Plan<'a> {
    grid: &'a mut Grid<f32>,
    wall_h: f32,
    res: f64,
}

impl Plan<'_> {
    fn cells(&self, m: f64) -> usize {
        (m / self.res).round().max(1.0) as usize
    }
    fn fill(&mut self, r: Rect, h: f32) {
        for j in r.y0..r.y1.min(self.grid.height) {
            for i in r.x0..r.x1.min(self.grid.width) {
                *self.grid.at_mut(i, j) = h;
            }
        }
    }
    fn disc(&mut self, cx: f64, cy: f64, r: f64, h: f32) {
        let (x0, x1) = ((cx - r).floor().max(0.0) as usize, (cx + r).ceil() as usize);
        let (y0, y1) = ((cy - r).floor().max(0.0) as usize, (cy + r).ceil() as usize);
        for j in y0..y1.min(self.grid.height) {
            for i in x0..x1.min(self.grid.width) {
                let (dx, dy) = (i as f64 + 0.5 - cx, j as f64 + 0.5 - cy);
                if dx * dx + dy * dy <= r * r {
                    *self.grid.at_mut(i, j) = h;
                }
            }
        }
    }
}

/// Generates a building from a raw seed.
pub fn generate_seeded(seed: u64) -> World {
    let mut rng = Rng::new(seed);
    // Sizes log-uniform in 10-90 m, so small houses and large floors are both common.
    let side = |rng: &mut Rng| (10f64.ln() + rng.f64() * (90f64 / 10.0).ln()).exp();
    let (sx, sy) = (side(&mut rng), side(&mut rng));
    let sy = sy.clamp(sx / 3.0, sx * 3.0).max(10.0);
    let res_choice: f64 = [0.025, 0.03, 0.05, 0.05, 0.05, 0.075, 0.1][rng.below(7)];
    let res = res_choice.max(sx.max(sy) / MAX_SIDE_CELLS);
    let ceiling = rng.range(2.4, 3.2) as f32;
    let wall = ((rng.range(0.1, 0.25) / res).round() as usize).max(2);
    let w = (sx / res).round() as usize + 2 * wall;
    let h = (sy / res).round() as usize + 2 * wall;
    let mut grid = Grid::new(w, h, res, [0.0, 0.0], ceiling);
    let mut plan = Plan { grid: &mut grid, wall_h: ceiling, res };
    let hall_style = rng.bool(0.25);

    // 1. Corridors: full-span lines spaced by blocks deep enough for rooms on both sides.
    let interior = Rect { x0: wall, y0: wall, x1: w - wall, y1: h - wall };
    let mut corridors: Vec<(Rect, bool)> = Vec::new();
    for vertical in [true, false] {
        let span = if vertical { interior.w() } else { interior.h() };
        let (lo_block, hi_block) = if hall_style { (12.0, 30.0) } else { (6.0, 16.0) };
        let mut pos = plan.cells(rng.range(lo_block * 0.6, hi_block));
        while pos + plan.cells(lo_block * 0.6) < span {
            let width = plan.cells(rng.range(1.2, if hall_style { 3.5 } else { 3.0 }));
            if pos + width + plan.cells(3.0) >= span {
                break;
            }
            let r = if vertical {
                Rect { x0: interior.x0 + pos, y0: interior.y0, x1: interior.x0 + pos + width, y1: interior.y1 }
            } else {
                Rect { x0: interior.x0, y0: interior.y0 + pos, x1: interior.x1, y1: interior.y0 + pos + width }
            };
            corridors.push((r, vertical));
            pos += width + 2 * wall + plan.cells(rng.range(lo_block, hi_block));
        }
    }
    let xs = cuts(corridors.iter().filter(|c| c.1).map(|c| (c.0.x0, c.0.x1)).collect(), interior.x0, interior.x1, wall);
    let ys = cuts(corridors.iter().filter(|c| !c.1).map(|c| (c.0.y0, c.0.y1)).collect(), interior.y0, interior.y1, wall);
    let mut blocks = Vec::new();
    for &(x0, x1) in &xs {
        for &(y0, y1) in &ys {
            blocks.push(Rect { x0, y0, x1, y1 });
        }
    }

    // 2. Rooms: each block is split into offices, or left open as a hall.
    let mut spaces: Vec<(Rect, bool)> = corridors.iter().map(|&(c, _)| (c, true)).collect();
    let mut open = Vec::new();
    for b in &blocks {
        if b.w() < plan.cells(2.0) || b.h() < plan.cells(2.0) {
            continue;
        }
        if rng.bool(if hall_style { 0.7 } else { 0.2 }) {
            open.push(spaces.len());
            spaces.push((*b, false));
        } else {
            let mut rooms = Vec::new();
            split(*b, &plan, &mut rng, &mut rooms, 0);
            spaces.extend(rooms.into_iter().map(|r| (r, false)));
        }
    }
    // Some border spaces are missing: L-, U- and courtyard outlines.
    let mut alive = vec![true; spaces.len()];
    let edges = adjacency(&spaces, wall, plan.cells(0.8) + 2 * plan.cells(0.2));
    for _ in 0..rng.below(spaces.len() / 6 + 1) {
        let k = rng.below(spaces.len());
        if spaces[k].1 || !alive[k] {
            continue;
        }
        alive[k] = false;
        if !connected(&alive, &edges, &spaces) {
            alive[k] = true;
        }
    }
    for (k, (r, _)) in spaces.iter().enumerate() {
        if alive[k] {
            plan.fill(*r, 0.0);
        }
    }
    // Rounded corners on some rooms (curved walls; two on one side make an apse).
    for (k, (r, corr)) in spaces.iter().enumerate() {
        if !alive[k] || *corr || !rng.bool(0.15) {
            continue;
        }
        let rad = (r.w().min(r.h()) as f64 / 2.0) * rng.range(0.4, 1.0);
        let corners = rng.below(4);
        for c in [corners, (corners + 1) % 4] {
            round_corner(&mut plan, *r, c, rad);
        }
    }

    // 3. Doors: a spanning tree that prefers corridors, then extra doors (loops).
    let margin = plan.cells(0.2);
    let mut order: Vec<usize> = (0..edges.len()).collect();
    rng.shuffle(&mut order);
    order.sort_by_key(|&e| !(spaces[edges[e].0].1 || spaces[edges[e].1].1));
    let mut uf: Vec<usize> = (0..spaces.len()).collect();
    for (a, b) in edges.iter().map(|e| (e.0, e.1)) {
        if spaces[a].1 && spaces[b].1 {
            union(&mut uf, a, b);
        }
    }
    let mut doors: Vec<Rect> = Vec::new();
    for &e in &order {
        let (a, b, vertical, lo, hi, gap) = edges[e];
        if !alive[a] || !alive[b] || (spaces[a].1 && spaces[b].1) {
            continue;
        }
        let (fa, fb) = (find(&mut uf, a), find(&mut uf, b));
        let tree = fa != fb;
        let hall = open.contains(&a) || open.contains(&b);
        if !tree && !rng.bool(if hall { 0.6 } else { 0.12 }) {
            continue;
        }
        if tree {
            uf[fa] = fb;
        }
        let wide = hall && rng.bool(0.5);
        let width = plan.cells(if wide { rng.range(1.5, 4.0) } else { rng.range(0.8, 1.2) }).min(hi - lo - 2 * margin);
        let start = lo + margin + rng.below(hi - lo - 2 * margin - width + 1);
        let ra = spaces[a].0;
        let d = if vertical {
            Rect { x0: ra.x1, y0: start, x1: ra.x1 + gap, y1: start + width }
        } else {
            Rect { x0: start, y0: ra.y1, x1: start + width, y1: ra.y1 + gap }
        };
        plan.fill(d, 0.0);
        doors.push(d);
    }

    // 4. Furniture and clutter, a little away from doorways.
    let clear = plan.cells(0.5);
    let near_door = |r: Rect| doors.iter().any(|d| r.x1 + clear > d.x0 && r.x0 < d.x1 + clear && r.y1 + clear > d.y0 && r.y0 < d.y1 + clear);
    for (k, (r, corr)) in spaces.iter().enumerate() {
        if !alive[k] {
            continue;
        }
        let area = r.w() as f64 * r.h() as f64 * res * res;
        let items = if *corr { (area / 40.0 * rng.f64()) as usize } else { (area / rng.range(4.0, 12.0)) as usize };
        let racks = open.contains(&k) && rng.bool(0.6);
        if racks {
            place_racks(&mut plan, *r, &mut rng, &near_door);
        }
        for _ in 0..items {
            place_item(&mut plan, *r, *corr, &mut rng, &near_door);
        }
    }

    let mut world = World { name: format!("building-{seed:016x}"), height_m: grid, ceiling_m: ceiling };
    // 5. The whole plan at an angle: any angle, a few degrees of SLAM drift, or square.
    let angle = match rng.below(10) {
        0..=3 => rng.range(0.0, std::f64::consts::FRAC_PI_2),
        4..=5 => rng.range(-0.06, 0.06),
        _ => 0.0,
    };
    if angle != 0.0 {
        world = rotated(&world, angle);
    }
    // 6. SLAM artefacts on most maps.
    if rng.bool(0.7) {
        slam_artefacts(&mut world, &mut rng);
    }
    world
}

/// Free intervals of `[lo, hi)` between corridor spans, each shrunk by a wall on both sides.
fn cuts(mut spans: Vec<(usize, usize)>, lo: usize, hi: usize, wall: usize) -> Vec<(usize, usize)> {
    spans.sort();
    let mut out = Vec::new();
    let mut at = lo;
    for (a, b) in spans {
        if a > at + wall {
            out.push((at, a - wall));
        }
        at = b + wall;
    }
    if hi > at {
        out.push((at, hi));
    }
    out
}

fn split(r: Rect, plan: &Plan, rng: &mut Rng, out: &mut Vec<Rect>, depth: usize) {
    let min_room = plan.cells(2.6);
    let max_room = plan.cells(rng.range(5.0, 9.0));
    let wall = ((0.12 / plan.res).round() as usize).max(2);
    let vertical = if r.w() * 4 > r.h() * 5 {
        true
    } else if r.h() * 4 > r.w() * 5 {
        false
    } else {
        rng.bool(0.5)
    };
    let side = if vertical { r.w() } else { r.h() };
    let may = side >= 2 * min_room + wall && (side > max_room || rng.bool(if depth < 2 { 0.8 } else { 0.3 }));
    if !may {
        out.push(r);
        return;
    }
    let s = min_room + rng.below(side - 2 * min_room - wall + 1);
    let (a, b) = if vertical {
        (Rect { x1: r.x0 + s, ..r }, Rect { x0: r.x0 + s + wall, ..r })
    } else {
        (Rect { y1: r.y0 + s, ..r }, Rect { y0: r.y0 + s + wall, ..r })
    };
    split(a, plan, rng, out, depth + 1);
    split(b, plan, rng, out, depth + 1);
}

/// Two spaces separated by one wall: `(a, b, a left of b (else below), overlap lo, overlap hi,
/// wall thickness)`, all in cells.
type Edge = (usize, usize, bool, usize, usize, usize);

/// Pairs of spaces separated by one wall over at least `min_len` cells.
fn adjacency(spaces: &[(Rect, bool)], wall: usize, min_len: usize) -> Vec<Edge> {
    let mut edges = Vec::new();
    for a in 0..spaces.len() {
        for b in 0..spaces.len() {
            let (ra, rb) = (spaces[a].0, spaces[b].0);
            if a == b {
                continue;
            }
            let gap_x = rb.x0 as i64 - ra.x1 as i64;
            if gap_x >= 2 && gap_x <= wall.max(6) as i64 {
                let (lo, hi) = (ra.y0.max(rb.y0), ra.y1.min(rb.y1));
                if hi > lo + min_len {
                    edges.push((a, b, true, lo, hi, gap_x as usize));
                }
            }
            let gap_y = rb.y0 as i64 - ra.y1 as i64;
            if gap_y >= 2 && gap_y <= wall.max(6) as i64 {
                let (lo, hi) = (ra.x0.max(rb.x0), ra.x1.min(rb.x1));
                if hi > lo + min_len {
                    edges.push((a, b, false, lo, hi, gap_y as usize));
                }
            }
        }
    }
    edges
}

/// Whether every alive space can still be reached (corridors that cross count as joined).
fn connected(alive: &[bool], edges: &[Edge], spaces: &[(Rect, bool)]) -> bool {
    let mut uf: Vec<usize> = (0..alive.len()).collect();
    for a in 0..spaces.len() {
        for b in 0..spaces.len() {
            let (ra, rb) = (spaces[a].0, spaces[b].0);
            if spaces[a].1 && spaces[b].1 && ra.x0 < rb.x1 && rb.x0 < ra.x1 && ra.y0 < rb.y1 && rb.y0 < ra.y1 {
                union(&mut uf, a, b);
            }
        }
    }
    one_component(alive, uf, edges.iter().map(|e| (e.0, e.1)))
}

/// Walls in the corner `c` (0..4, counter-clockwise from lower-left) of `r` outside a quarter
/// circle of radius `rad` cells.
fn round_corner(plan: &mut Plan, r: Rect, c: usize, rad: f64) {
    let n = rad.ceil() as usize;
    if n < 2 || n * 2 > r.w().min(r.h()) {
        return;
    }
    let (cx, cy) = match c {
        0 => (r.x0 as f64 + rad, r.y0 as f64 + rad),
        1 => (r.x1 as f64 - rad, r.y0 as f64 + rad),
        2 => (r.x1 as f64 - rad, r.y1 as f64 - rad),
        _ => (r.x0 as f64 + rad, r.y1 as f64 - rad),
    };
    let (x0, y0) = match c {
        0 => (r.x0, r.y0),
        1 => (r.x1 - n, r.y0),
        2 => (r.x1 - n, r.y1 - n),
        _ => (r.x0, r.y1 - n),
    };
    for j in y0..y0 + n {
        for i in x0..x0 + n {
            let (dx, dy) = (i as f64 + 0.5 - cx, j as f64 + 0.5 - cy);
            let outside_x = if c == 0 || c == 3 { dx < 0.0 } else { dx > 0.0 };
            let outside_y = if c < 2 { dy < 0.0 } else { dy > 0.0 };
            if outside_x && outside_y && dx * dx + dy * dy > rad * rad {
                *plan.grid.at_mut(i, j) = plan.wall_h;
            }
        }
    }
}

/// Rows of racks or shelving across an open hall, aisles between them.
fn place_racks(plan: &mut Plan, r: Rect, rng: &mut Rng, near_door: &dyn Fn(Rect) -> bool) {
    let along_x = r.w() >= r.h();
    let depth = plan.cells(rng.range(0.5, 1.2));
    let aisle = plan.cells(rng.range(1.5, 3.5));
    let end_gap = plan.cells(rng.range(1.2, 3.0));
    let height = if rng.bool(0.8) { rng.range(1.5, 2.4) } else { rng.range(0.4, 1.0) } as f32;
    let (len, across) = if along_x { (r.w(), r.h()) } else { (r.h(), r.w()) };
    if len <= 2 * end_gap + plan.cells(2.0) {
        return;
    }
    let seg = plan.cells(rng.range(3.0, 15.0));
    let mut t = aisle;
    while t + depth + aisle <= across {
        let mut s = end_gap;
        while s + plan.cells(1.0) < len - end_gap {
            let e = (s + seg).min(len - end_gap);
            let rect = if along_x {
                Rect { x0: r.x0 + s, y0: r.y0 + t, x1: r.x0 + e, y1: r.y0 + t + depth }
            } else {
                Rect { x0: r.x0 + t, y0: r.y0 + s, x1: r.x0 + t + depth, y1: r.y0 + e }
            };
            if !near_door(rect) {
                plan.fill(rect, height);
            }
            s = e + plan.cells(rng.range(1.0, 2.5));
        }
        t += depth + aisle;
    }
}

/// One piece of furniture or clutter: desks, chairs, shelves, tables, pillars, bins.
fn place_item(plan: &mut Plan, r: Rect, corridor: bool, rng: &mut Rng, near_door: &dyn Fn(Rect) -> bool) {
    let kind = if corridor { 5 + rng.below(2) } else { rng.below(7) };
    let (wm, hm, height, round) = match kind {
        0 => (rng.range(1.2, 1.8), rng.range(0.6, 0.8), rng.range(0.7, 0.78), false), // desk
        1 => (rng.range(0.4, 0.55), rng.range(0.4, 0.55), rng.range(0.45, 1.0), rng.bool(0.5)), // chair
        2 => (rng.range(0.8, 3.0), rng.range(0.3, 0.5), rng.range(1.5, 2.2), false),  // shelf
        3 => (rng.range(0.8, 1.6), rng.range(0.8, 1.6), rng.range(0.7, 0.76), rng.bool(0.5)), // table
        4 => (rng.range(0.6, 2.0), rng.range(0.5, 1.6), rng.range(0.3, 0.55), false), // bed, sofa
        5 => (rng.range(0.3, 0.6), rng.range(0.3, 0.6), plan.wall_h as f64, rng.bool(0.5)), // pillar
        _ => (rng.range(0.3, 0.5), rng.range(0.3, 0.5), rng.range(0.4, 1.2), rng.bool(0.5)), // bin, plant
    };
    let (wm, hm) = if rng.bool(0.5) { (wm, hm) } else { (hm, wm) };
    let (fw, fh) = (plan.cells(wm), plan.cells(hm));
    let margin = plan.cells(if corridor { 0.0 } else { 0.6 });
    if fw + 2 * margin + 2 >= r.w() || fh + 2 * margin + 2 >= r.h() {
        return;
    }
    // Against a wall (shelves nearly always), free-standing otherwise.
    let wall_side = if kind == 2 || corridor || rng.bool(0.4) { rng.below(4) } else { 4 };
    let (x0, y0) = match wall_side {
        0 => (r.x0, r.y0 + rng.below(r.h() - fh)),
        1 => (r.x1 - fw, r.y0 + rng.below(r.h() - fh)),
        2 => (r.x0 + rng.below(r.w() - fw), r.y0),
        3 => (r.x0 + rng.below(r.w() - fw), r.y1 - fh),
        _ => (r.x0 + margin + rng.below(r.w() - fw - 2 * margin), r.y0 + margin + rng.below(r.h() - fh - 2 * margin)),
    };
    let rect = Rect { x0, y0, x1: x0 + fw, y1: y0 + fh };
    if near_door(rect) {
        return;
    }
    if round {
        plan.disc((x0 + x0 + fw) as f64 / 2.0, (y0 + y0 + fh) as f64 / 2.0, fw.min(fh) as f64 / 2.0, height as f32);
    } else {
        plan.fill(rect, height as f32);
    }
}

/// The world rotated by `angle` about its centre onto a canvas that holds it (nearest cell;
/// outside the old map is wall).
pub fn rotated(world: &World, angle: f64) -> World {
    let g = &world.height_m;
    let (c, s) = (angle.cos(), angle.sin());
    let (w, h) = (g.width as f64, g.height as f64);
    let nw = (w * c.abs() + h * s.abs()).ceil() as usize + 2;
    let nh = (w * s.abs() + h * c.abs()).ceil() as usize + 2;
    let mut out = Grid::new(nw, nh, g.resolution_m, g.origin_m, world.ceiling_m);
    let (ocx, ocy) = (w / 2.0, h / 2.0);
    let (ncx, ncy) = (nw as f64 / 2.0, nh as f64 / 2.0);
    for j in 0..nh {
        for i in 0..nw {
            let (dx, dy) = (i as f64 + 0.5 - ncx, j as f64 + 0.5 - ncy);
            let (sx, sy) = (c * dx + s * dy + ocx, -s * dx + c * dy + ocy);
            if let Some(&v) = g.get(sx.floor() as i64, sy.floor() as i64) {
                *out.at_mut(i, j) = v;
            }
        }
    }
    World { name: world.name.clone(), height_m: out, ceiling_m: world.ceiling_m }
}

/// What a SLAM map does to walls: gaps of a few cells, ragged edges, unknown pockets (which a
/// map_server world reads as wall).
fn slam_artefacts(world: &mut World, rng: &mut Rng) {
    let ceiling = world.ceiling_m;
    let g = &mut world.height_m;
    let (w, h) = (g.width, g.height);
    let res = g.resolution_m;
    let is_wall = |g: &Grid<f32>, i: usize, j: usize| *g.at(i, j) >= ceiling;
    let edge_p = rng.range(0.0, 0.25);
    let gap_p = rng.range(0.0, 0.01);
    let gap_max = ((0.2 / res).floor() as usize).max(1);
    let snapshot = g.clone();
    for j in 1..h - 1 {
        for i in 1..w - 1 {
            let wall_here = is_wall(&snapshot, i, j);
            let n4 = [(i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)];
            if wall_here {
                if !n4.iter().any(|&(a, b)| *snapshot.at(a, b) == 0.0) {
                    continue;
                }
                // A gap: a short run of floor into the wall (never through a 0.4 m robot).
                if rng.bool(gap_p) {
                    let len = 1 + rng.below(gap_max);
                    let (di, dj) = if *snapshot.at(i - 1, j) == 0.0 || *snapshot.at(i + 1, j) == 0.0 { (0i64, 1i64) } else { (1, 0) };
                    for t in 0..len as i64 {
                        let (a, b) = (i as i64 + di * t, j as i64 + dj * t);
                        if a > 0 && b > 0 && (a as usize) < w - 1 && (b as usize) < h - 1 && is_wall(&snapshot, a as usize, b as usize) {
                            *g.at_mut(a as usize, b as usize) = 0.0;
                        }
                    }
                }
            } else if *snapshot.at(i, j) == 0.0 && n4.iter().any(|&(a, b)| is_wall(&snapshot, a, b)) && rng.bool(edge_p) {
                *g.at_mut(i, j) = ceiling;
            }
        }
    }
    // Unknown pockets against walls and in the open.
    let pockets = (w * h) as f64 * res * res / rng.range(15.0, 80.0);
    for _ in 0..pockets as usize {
        let (i, j) = (rng.below(w), rng.below(h));
        if *g.at(i, j) != 0.0 {
            continue;
        }
        let r = rng.range(0.1, 0.5) / res;
        let (x0, x1) = ((i as f64 - r).max(0.0) as usize, ((i as f64 + r) as usize).min(w - 1));
        let (y0, y1) = ((j as f64 - r).max(0.0) as usize, ((j as f64 + r) as usize).min(h - 1));
        for b in y0..=y1 {
            for a in x0..=x1 {
                let (dx, dy) = (a as f64 - i as f64, b as f64 - j as f64);
                if dx * dx + dy * dy <= r * r * rng.range(0.5, 1.0) {
                    *g.at_mut(a, b) = ceiling;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::ROBOT_RADIUS_M;

    #[test]
    fn deterministic_salted_and_building_sized() {
        let a = generate(Split::Train, 5);
        let b = generate(Split::Train, 5);
        assert_eq!(a.height_m, b.height_m);
        assert_eq!(a.name, "building-train-0005");
        let v1 = crate::procgen::generate(Split::Train, 5, &crate::procgen::ProcgenConfig::default());
        assert_ne!(a.height_m.data.len(), v1.height_m.data.len());
        let mut largest_side: f64 = 0.0;
        for k in 0..12 {
            let w = generate(Split::Train, k);
            let nav = w.nav_grid(ROBOT_RADIUS_M);
            let total: usize = nav.component_sizes.iter().sum();
            let big = nav.component_sizes.iter().max().copied().unwrap_or(0);
            assert!(big as f64 > 0.6 * total as f64, "world {k}: largest component {big} of {total}");
            assert!(nav.free_area_m2() > 30.0, "world {k}: {} m2", nav.free_area_m2());
            let [ex, ey] = w.height_m.extent_m();
            largest_side = largest_side.max(ex.max(ey));
            let res = w.resolution_m();
            assert!((0.025..=0.1).contains(&res), "world {k}: resolution {res}");
        }
        assert!(largest_side > 30.0, "12 buildings, none above 30 m ({largest_side})");
    }

    #[test]
    fn rotation_keeps_walls_closed() {
        let w = crate::procgen::generate(Split::Val, 2, &crate::procgen::ProcgenConfig::default());
        let r = rotated(&w, 0.5);
        let (n0, n1) = (w.nav_grid(ROBOT_RADIUS_M), r.nav_grid(ROBOT_RADIUS_M));
        let (a0, a1) = (n0.free_area_m2(), n1.free_area_m2());
        assert!((a1 - a0).abs() < 0.1 * a0, "free area {a0} -> {a1}");
        // Rooms stay rooms: as many large components as before.
        let big = |n: &crate::NavGrid| n.component_sizes.iter().filter(|&&s| s as f64 * 0.0025 > 2.0).count();
        assert_eq!(big(&n0), big(&n1));
    }
}
