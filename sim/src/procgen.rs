//! Procedural indoor floor plans: binary space partitioning into rooms and corridors,
//! a random spanning tree of doors (dead ends) plus extra doors (loops), optional missing
//! rooms (L- and U-shaped buildings), and furniture of two kinds: tall pieces above the
//! camera (wardrobes, shelves, pillars) and low ones below it (beds, tables, sofas).
//!
//! Worlds are a pure function of `(split, index)`: the train and validation splits draw
//! from disjoint seed streams, so no validation layout is ever trained on.

use crate::grid::Grid;
use crate::rng::Rng;
use crate::world::World;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    /// Only ever evaluated: nothing is selected or tuned on it.
    Test,
}

impl Split {
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }

    pub fn parse(s: &str) -> Option<Split> {
        match s {
            "train" => Some(Split::Train),
            "val" => Some(Split::Val),
            "test" => Some(Split::Test),
            _ => None,
        }
    }

    pub(crate) fn stream(self) -> u64 {
        match self {
            Split::Train => 0x7472_6169_6e00,
            Split::Val => 0x7661_6c00,
            Split::Test => 0x74_6573_7400,
        }
    }
}

/// Generator parameters; the defaults give buildings of 10-20 m per side.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ProcgenConfig {
    pub resolution_m: f64,
    pub min_side_m: f64,
    pub max_side_m: f64,
    pub min_room_m: f64,
    pub max_room_m: f64,
    pub wall_cells: usize,
    pub corridor_prob: f64,
    pub extra_door_prob: f64,
    pub furniture_per_room: usize,
}

impl Default for ProcgenConfig {
    fn default() -> Self {
        Self {
            resolution_m: 0.05,
            min_side_m: 10.0,
            max_side_m: 20.0,
            min_room_m: 2.6,
            max_room_m: 6.5,
            wall_cells: 2,
            corridor_prob: 0.3,
            extra_door_prob: 0.2,
            furniture_per_room: 3,
        }
    }
}

/// A cell rectangle `[x0, x1) x [y0, y1)`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Rect {
    pub(crate) x0: usize,
    pub(crate) y0: usize,
    pub(crate) x1: usize,
    pub(crate) y1: usize,
}

impl Rect {
    pub(crate) fn w(&self) -> usize {
        self.x1.saturating_sub(self.x0)
    }
    pub(crate) fn h(&self) -> usize {
        self.y1.saturating_sub(self.y0)
    }
}

/// Generates world `index` of a split.
pub fn generate(split: Split, index: u32, cfg: &ProcgenConfig) -> World {
    let seed = Rng::derive(split.stream(), index as u64).next_u64();
    let mut world = generate_seeded(seed, cfg);
    world.name = format!("procgen-{}-{index:04}", split.name());
    world
}

/// Generates a world from a raw seed.
pub fn generate_seeded(seed: u64, cfg: &ProcgenConfig) -> World {
    let mut rng = Rng::new(seed);
    let res = cfg.resolution_m;
    let cells = |m: f64| (m / res).round() as usize;
    let wall = cfg.wall_cells;
    let w = cells(rng.range(cfg.min_side_m, cfg.max_side_m)) + 2 * wall;
    let h = cells(rng.range(cfg.min_side_m, cfg.max_side_m)) + 2 * wall;
    let ceiling = rng.range(2.4, 3.0) as f32;
    let mut grid = Grid::new(w, h, res, [0.0, 0.0], ceiling);

    // 1. Partition the interior into rooms and corridors.
    let mut rooms = Vec::new();
    let interior = Rect { x0: wall, y0: wall, x1: w - wall, y1: h - wall };
    split_rect(interior, cfg, &mut rng, &mut rooms, 0);

    // 2. Adjacency through shared walls long enough for a door.
    let door_min = cells(0.9);
    let margin = cells(0.25);
    let mut edges = Vec::new();
    for a in 0..rooms.len() {
        for b in 0..rooms.len() {
            if a == b {
                continue;
            }
            let (ra, rb) = (rooms[a], rooms[b]);
            if ra.x1 + wall == rb.x0 {
                let lo = ra.y0.max(rb.y0);
                let hi = ra.y1.min(rb.y1);
                if hi > lo + door_min + 2 * margin {
                    edges.push((a, b, true, lo, hi));
                }
            }
            if ra.y1 + wall == rb.y0 {
                let lo = ra.x0.max(rb.x0);
                let hi = ra.x1.min(rb.x1);
                if hi > lo + door_min + 2 * margin {
                    edges.push((a, b, false, lo, hi));
                }
            }
        }
    }

    // 3. Some buildings miss a room or two at the border (non-rectangular outlines).
    let mut alive = vec![true; rooms.len()];
    if rooms.len() > 5 {
        for _ in 0..rng.below(3) {
            let r = rng.below(rooms.len());
            let rr = rooms[r];
            let on_border = rr.x0 == wall || rr.y0 == wall || rr.x1 == w - wall || rr.y1 == h - wall;
            if !on_border || !alive[r] {
                continue;
            }
            alive[r] = false;
            if !connected(&alive, &edges) {
                alive[r] = true;
            }
        }
    }

    // 4. Carve the rooms.
    for (k, r) in rooms.iter().enumerate() {
        if alive[k] {
            for j in r.y0..r.y1 {
                for i in r.x0..r.x1 {
                    *grid.at_mut(i, j) = 0.0;
                }
            }
        }
    }

    // 5. Doors: a random spanning tree, then extra doors for loops.
    let mut order: Vec<usize> = (0..edges.len()).collect();
    rng.shuffle(&mut order);
    let mut uf: Vec<usize> = (0..rooms.len()).collect();
    let mut doors: Vec<(usize, usize, usize, usize)> = Vec::new(); // cell rect of each door opening
    for &e in &order {
        let (a, b, vertical, lo, hi) = edges[e];
        if !alive[a] || !alive[b] {
            continue;
        }
        let (fa, fb) = (find(&mut uf, a), find(&mut uf, b));
        let tree_edge = fa != fb;
        if !tree_edge && !rng.bool(cfg.extra_door_prob) {
            continue;
        }
        if tree_edge {
            uf[fa] = fb;
        }
        let width = cells(rng.range(0.9, 1.3)).min(hi - lo - 2 * margin);
        let start = lo + margin + rng.below(hi - lo - 2 * margin - width + 1);
        let ra = rooms[a];
        let rect = if vertical { (ra.x1, start, ra.x1 + wall, start + width) } else { (start, ra.y1, start + width, ra.y1 + wall) };
        for j in rect.1..rect.3 {
            for i in rect.0..rect.2 {
                *grid.at_mut(i, j) = 0.0;
            }
        }
        doors.push(rect);
    }

    // 6. Furniture, kept clear of doorways.
    let keep_clear = cells(1.0);
    let near_door =
        |i: usize, j: usize| doors.iter().any(|&(x0, y0, x1, y1)| i + keep_clear >= x0 && i < x1 + keep_clear && j + keep_clear >= y0 && j < y1 + keep_clear);
    for (k, r) in rooms.iter().enumerate() {
        if !alive[k] || r.w() < cells(2.0) || r.h() < cells(2.0) {
            continue;
        }
        let n = rng.below(cfg.furniture_per_room + 1);
        for _ in 0..n {
            let tall = rng.bool(0.4);
            let (fw, fh) =
                if tall { (cells(rng.range(0.4, 1.6)), cells(rng.range(0.4, 0.7))) } else { (cells(rng.range(0.6, 2.0)), cells(rng.range(0.5, 1.6))) };
            let (fw, fh) = if rng.bool(0.5) { (fw, fh) } else { (fh, fw) };
            if fw + cells(1.0) >= r.w() || fh + cells(1.0) >= r.h() {
                continue;
            }
            let height = if tall { rng.range(1.2, 2.0) } else { rng.range(0.3, 0.55) } as f32;
            // Against a wall most of the time, free-standing otherwise.
            let (x0, y0) = match rng.below(5) {
                0 => (r.x0, r.y0 + rng.below(r.h() - fh)),
                1 => (r.x1 - fw, r.y0 + rng.below(r.h() - fh)),
                2 => (r.x0 + rng.below(r.w() - fw), r.y0),
                3 => (r.x0 + rng.below(r.w() - fw), r.y1 - fh),
                _ => (r.x0 + cells(0.5) + rng.below(r.w() - fw - cells(1.0)), r.y0 + cells(0.5) + rng.below(r.h() - fh - cells(1.0))),
            };
            let blocked = (y0..y0 + fh).any(|j| (x0..x0 + fw).any(|i| near_door(i, j)));
            if blocked {
                continue;
            }
            for j in y0..y0 + fh {
                for i in x0..x0 + fw {
                    *grid.at_mut(i, j) = height;
                }
            }
        }
    }
    World { name: format!("procgen-{seed:016x}"), height_m: grid, ceiling_m: ceiling }
}

fn split_rect(r: Rect, cfg: &ProcgenConfig, rng: &mut Rng, out: &mut Vec<Rect>, depth: usize) {
    let res = cfg.resolution_m;
    let cells = |m: f64| (m / res).round() as usize;
    let wall = cfg.wall_cells;
    let min_room = cells(cfg.min_room_m);
    let max_room = cells(cfg.max_room_m);
    let vertical = if r.w() as f64 > r.h() as f64 * 1.25 {
        true
    } else if r.h() as f64 > r.w() as f64 * 1.25 {
        false
    } else {
        rng.bool(0.5)
    };
    let side = if vertical { r.w() } else { r.h() };
    let other = if vertical { r.h() } else { r.w() };
    let big_enough = side >= 2 * min_room + wall;
    let must_split = side > max_room;
    let may_split = big_enough && (must_split || rng.bool(if depth < 2 { 0.9 } else { 0.35 }));
    if !may_split {
        out.push(r);
        return;
    }
    // Corridor between the two halves of large regions.
    let corridor = if depth < 3 && other >= cells(6.0) && side >= 2 * min_room + cells(1.4) + 2 * wall && rng.bool(cfg.corridor_prob) {
        cells(rng.range(1.1, 1.7))
    } else {
        0
    };
    let used = if corridor > 0 { 2 * wall + corridor } else { wall };
    let lo = min_room;
    let hi = side - min_room - used;
    if hi < lo {
        out.push(r);
        return;
    }
    let s = lo + rng.below(hi - lo + 1);
    let (a, b, c) = if vertical {
        let a = Rect { x0: r.x0, y0: r.y0, x1: r.x0 + s, y1: r.y1 };
        let b = Rect { x0: r.x0 + s + used, y0: r.y0, x1: r.x1, y1: r.y1 };
        let c = Rect { x0: r.x0 + s + wall, y0: r.y0, x1: r.x0 + s + wall + corridor, y1: r.y1 };
        (a, b, c)
    } else {
        let a = Rect { x0: r.x0, y0: r.y0, x1: r.x1, y1: r.y0 + s };
        let b = Rect { x0: r.x0, y0: r.y0 + s + used, x1: r.x1, y1: r.y1 };
        let c = Rect { x0: r.x0, y0: r.y0 + s + wall, x1: r.x1, y1: r.y0 + s + wall + corridor };
        (a, b, c)
    };
    if corridor > 0 {
        out.push(c);
    }
    split_rect(a, cfg, rng, out, depth + 1);
    split_rect(b, cfg, rng, out, depth + 1);
}

/// Union-find root of `x`, with path compression.
pub(crate) fn find(uf: &mut [usize], x: usize) -> usize {
    let mut r = x;
    while uf[r] != r {
        r = uf[r];
    }
    let mut c = x;
    while uf[c] != r {
        let n = uf[c];
        uf[c] = r;
        c = n;
    }
    r
}

/// Joins the components of `a` and `b`.
pub(crate) fn union(uf: &mut [usize], a: usize, b: usize) {
    let (fa, fb) = (find(uf, a), find(uf, b));
    uf[fa] = fb;
}

/// Whether the alive spaces are one component once every pair in `links` whose ends are both
/// alive is joined (`uf` may hold joins made before).
pub(crate) fn one_component(alive: &[bool], mut uf: Vec<usize>, links: impl Iterator<Item = (usize, usize)>) -> bool {
    for (a, b) in links {
        if alive[a] && alive[b] {
            union(&mut uf, a, b);
        }
    }
    let mut root = None;
    alive.iter().enumerate().filter(|(_, &al)| al).all(|(k, _)| {
        let f = find(&mut uf, k);
        *root.get_or_insert(f) == f
    })
}

fn connected(alive: &[bool], edges: &[(usize, usize, bool, usize, usize)]) -> bool {
    one_component(alive, (0..alive.len()).collect(), edges.iter().map(|e| (e.0, e.1)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::ROBOT_RADIUS_M;

    #[test]
    fn deterministic_and_splits_differ() {
        let cfg = ProcgenConfig::default();
        let a = generate(Split::Train, 3, &cfg);
        let b = generate(Split::Train, 3, &cfg);
        assert_eq!(a.height_m, b.height_m);
        let v = generate(Split::Val, 3, &cfg);
        assert_ne!(a.height_m.data, v.height_m.data);
        assert_eq!(v.name, "procgen-val-0003");
    }

    #[test]
    fn worlds_are_mostly_one_navigable_component_with_low_and_tall_furniture() {
        let cfg = ProcgenConfig::default();
        let mut low = 0;
        let mut tall = 0;
        for k in 0..6 {
            let w = generate(Split::Train, k, &cfg);
            let nav = w.nav_grid(ROBOT_RADIUS_M);
            let total: usize = nav.component_sizes.iter().sum();
            let big = nav.component_sizes.iter().max().copied().unwrap_or(0);
            assert!(big as f64 > 0.85 * total as f64, "world {k}: largest component {big} of {total}");
            assert!(nav.free_area_m2() > 40.0, "world {k}: {} m2", nav.free_area_m2());
            low += w.height_m.data.iter().filter(|&&h| h > 0.0 && h < 0.6).count();
            tall += w.height_m.data.iter().filter(|&&h| h > 0.6 && h < w.ceiling_m).count();
        }
        assert!(low > 0 && tall > 0);
    }
}
