//! Geodesic distances by fast marching on the navigability grid.
//!
//! A first-order fast marching method with both the axis-aligned and the 45-degree rotated
//! stencil (the smaller arrival time wins), seeded with exact Euclidean distances around the
//! source point. On open floor this stays within about 1% of the straight-line distance in
//! every direction, unlike 4- or 8-connected graph distances (up to 41% and 8% too long).

use crate::world::NavGrid;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Distance (m) from every navigable cell centre to one source point; blocked or unreachable
/// cells are `f32::INFINITY`.
#[derive(Clone, Debug)]
pub struct DistanceField {
    pub width: usize,
    pub height: usize,
    pub resolution_m: f64,
    pub origin_m: [f64; 2],
    pub source: (f64, f64),
    pub dist_m: Vec<f32>,
    /// Navigability of each cell, to tell blocked cells from unreachable ones.
    pub free: Vec<bool>,
}

#[derive(PartialEq)]
struct Item(f64, usize);
impl Eq for Item {}
impl PartialOrd for Item {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Item {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.partial_cmp(&self.0).unwrap_or(Ordering::Equal)
    }
}

impl DistanceField {
    /// Fast marching from `source` (world m). The source is snapped to its cell if it lies on
    /// a navigable cell; otherwise every cell is unreachable.
    pub fn compute(nav: &NavGrid, source: (f64, f64)) -> Self {
        Self::compute_until(nav, source, |_, _| false)
    }

    /// Fast marching that ends once `stop(cell, distance)` holds for a cell just accepted.
    /// Cells are accepted in order of distance, so every cell nearer than the last one has its
    /// final value; the rest keep a tentative value or infinity.
    pub fn compute_until(nav: &NavGrid, source: (f64, f64), mut stop: impl FnMut(usize, f64) -> bool) -> Self {
        let g = &nav.free;
        let (w, h) = (g.width, g.height);
        let res = g.resolution_m;
        let mut dist = vec![f64::INFINITY; w * h];
        let mut done = vec![false; w * h];
        let mut heap = BinaryHeap::new();
        let (mut si, mut sj) = g.cell_of(source.0, source.1);
        if !g.get(si, sj).copied().unwrap_or(false) {
            // Snap a source just off the navigable cells to the nearest free cell nearby.
            let mut best: Option<(i64, i64, i64)> = None;
            for dj in -2i64..=2 {
                for di in -2i64..=2 {
                    if g.get(si + di, sj + dj).copied().unwrap_or(false) && best.is_none_or(|b| di * di + dj * dj < b.2) {
                        best = Some((si + di, sj + dj, di * di + dj * dj));
                    }
                }
            }
            if let Some((bi, bj, _)) = best {
                si = bi;
                sj = bj;
            }
        }
        if g.get(si, sj).copied().unwrap_or(false) {
            // Exact Euclidean distances in a small disc around the source.
            const SEED: i64 = 2;
            for dj in -SEED..=SEED {
                for di in -SEED..=SEED {
                    let (i, j) = (si + di, sj + dj);
                    if g.get(i, j).copied().unwrap_or(false) {
                        let (cx, cy) = g.center_of(i, j);
                        let d = ((cx - source.0).powi(2) + (cy - source.1).powi(2)).sqrt();
                        let k = g.idx(i as usize, j as usize);
                        if d < dist[k] {
                            dist[k] = d;
                            heap.push(Item(d, k));
                        }
                    }
                }
            }
        }
        let diag = res * std::f64::consts::SQRT_2;
        while let Some(Item(d, k)) = heap.pop() {
            if done[k] || d > dist[k] {
                continue;
            }
            done[k] = true;
            if stop(k, d) {
                break;
            }
            let (i, j) = ((k % w) as i64, (k / w) as i64);
            for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)] {
                let (ni, nj) = (i + di, j + dj);
                if ni < 0 || nj < 0 || ni >= w as i64 || nj >= h as i64 {
                    continue;
                }
                let n = nj as usize * w + ni as usize;
                if done[n] || !g.data[n] {
                    continue;
                }
                let t = update(&dist, &done, w, h, ni, nj, res, diag);
                if t < dist[n] {
                    dist[n] = t;
                    heap.push(Item(t, n));
                }
            }
        }
        Self { width: w, height: h, resolution_m: res, origin_m: g.origin_m, source, dist_m: dist.iter().map(|&d| d as f32).collect(), free: g.data.clone() }
    }

    #[inline]
    pub fn at_cell(&self, i: i64, j: i64) -> f32 {
        if i < 0 || j < 0 || i >= self.width as i64 || j >= self.height as i64 {
            return f32::INFINITY;
        }
        self.dist_m[j as usize * self.width + i as usize]
    }

    /// Geodesic distance at a continuous point: bilinear interpolation between the finite
    /// neighbouring cell centres, exact Euclidean distance inside the source's cell.
    pub fn at(&self, x: f64, y: f64) -> f64 {
        let res = self.resolution_m;
        let fx = (x - self.origin_m[0]) / res - 0.5;
        let fy = (y - self.origin_m[1]) / res - 0.5;
        let (i0, j0) = (fx.floor() as i64, fy.floor() as i64);
        let (tx, ty) = (fx - i0 as f64, fy - j0 as f64);
        let own = self.at_cell(((x - self.origin_m[0]) / res).floor() as i64, ((y - self.origin_m[1]) / res).floor() as i64);
        if !own.is_finite() {
            let (ci, cj) = (((x - self.origin_m[0]) / res).floor() as i64, ((y - self.origin_m[1]) / res).floor() as i64);
            let inside = ci >= 0 && cj >= 0 && (ci as usize) < self.width && (cj as usize) < self.height;
            // Navigable but unreachable stays unreachable; only a blocked cell borrows from
            // its neighbours.
            if inside && self.free[cj as usize * self.width + ci as usize] {
                return f64::INFINITY;
            }
            return self.nearby(x, y);
        }
        let e = ((x - self.source.0).powi(2) + (y - self.source.1).powi(2)).sqrt();
        if e < res * 1.5 {
            return e;
        }
        let mut acc = 0.0;
        let mut wsum = 0.0;
        for (di, dj, wt) in [(0, 0, (1.0 - tx) * (1.0 - ty)), (1, 0, tx * (1.0 - ty)), (0, 1, (1.0 - tx) * ty), (1, 1, tx * ty)] {
            let d = self.at_cell(i0 + di, j0 + dj);
            if d.is_finite() {
                acc += wt * d as f64;
                wsum += wt;
            }
        }
        if wsum < 1e-9 {
            own as f64
        } else {
            (acc / wsum).max(e)
        }
    }

    /// For a point just off the navigable cells (a robot that a coarser or noisier map
    /// places inside an inflated obstacle): the best finite cell within two cells, plus the
    /// distance to it.
    fn nearby(&self, x: f64, y: f64) -> f64 {
        let res = self.resolution_m;
        let (ci, cj) = (((x - self.origin_m[0]) / res).floor() as i64, ((y - self.origin_m[1]) / res).floor() as i64);
        let mut best = f64::INFINITY;
        for dj in -2..=2 {
            for di in -2..=2 {
                let d = self.at_cell(ci + di, cj + dj) as f64;
                if d.is_finite() {
                    let cx = self.origin_m[0] + ((ci + di) as f64 + 0.5) * res;
                    let cy = self.origin_m[1] + ((cj + dj) as f64 + 0.5) * res;
                    best = best.min(d + ((cx - x).powi(2) + (cy - y).powi(2)).sqrt());
                }
            }
        }
        best
    }

    /// A path of cell centres from a point down the distance field to the source, up to
    /// `max_len_m` long; empty when the point is unreachable.
    pub fn descent_path(&self, x: f64, y: f64, max_len_m: f64) -> Vec<(f64, f64)> {
        let res = self.resolution_m;
        let (mut i, mut j) = (((x - self.origin_m[0]) / res).floor() as i64, ((y - self.origin_m[1]) / res).floor() as i64);
        let mut out = Vec::new();
        if !self.at_cell(i, j).is_finite() {
            return out;
        }
        let mut len = 0.0;
        while len < max_len_m {
            let cur = self.at_cell(i, j);
            let mut best = (cur, i, j);
            for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)] {
                let d = self.at_cell(i + di, j + dj);
                if d < best.0 {
                    best = (d, i + di, j + dj);
                }
            }
            if best.1 == i && best.2 == j {
                break;
            }
            len += res * (((best.1 - i).abs() + (best.2 - j).abs()) as f64).sqrt();
            i = best.1;
            j = best.2;
            out.push((self.origin_m[0] + (i as f64 + 0.5) * res, self.origin_m[1] + (j as f64 + 0.5) * res));
        }
        out
    }
}

#[allow(clippy::too_many_arguments)]
fn update(dist: &[f64], done: &[bool], w: usize, h: usize, i: i64, j: i64, res: f64, diag: f64) -> f64 {
    let get = |a: i64, b: i64| -> f64 {
        if a < 0 || b < 0 || a >= w as i64 || b >= h as i64 {
            return f64::INFINITY;
        }
        let k = b as usize * w + a as usize;
        if done[k] {
            dist[k]
        } else {
            f64::INFINITY
        }
    };
    // Axis stencil.
    let a = get(i - 1, j).min(get(i + 1, j));
    let b = get(i, j - 1).min(get(i, j + 1));
    let t1 = solve(a, b, res);
    // Diagonal stencil (the grid rotated by 45 degrees, spacing res * sqrt 2).
    let c = get(i - 1, j - 1).min(get(i + 1, j + 1));
    let d = get(i - 1, j + 1).min(get(i + 1, j - 1));
    let t2 = solve(c, d, diag);
    t1.min(t2)
}

/// Upwind solution of |grad T| = 1 from two orthogonal neighbour values at spacing `hh`.
#[inline]
fn solve(a: f64, b: f64, hh: f64) -> f64 {
    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
    if !lo.is_finite() {
        return f64::INFINITY;
    }
    if hi - lo >= hh {
        return lo + hh;
    }
    let s = lo + hi;
    (s + (2.0 * hh * hh - (hi - lo).powi(2)).sqrt()) / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;
    use crate::world::World;

    fn world_from(rows: &[&str], res: f64) -> World {
        // rows[0] is the top (max y), '#' = wall.
        let h = rows.len();
        let w = rows[0].len();
        let mut g = Grid::new(w, h, res, [0.0, 0.0], 0.0f32);
        for (r, line) in rows.iter().enumerate() {
            for (i, ch) in line.chars().enumerate() {
                if ch == '#' {
                    *g.at_mut(i, h - 1 - r) = 2.5;
                }
            }
        }
        World { name: "t".into(), height_m: g, ceiling_m: 2.5 }
    }

    fn open(n: usize) -> World {
        let mut rows = vec![];
        for r in 0..n {
            let mut s = String::new();
            for c in 0..n {
                s.push(if r == 0 || c == 0 || r == n - 1 || c == n - 1 { '#' } else { '.' });
            }
            rows.push(s);
        }
        let refs: Vec<&str> = rows.iter().map(|s| s.as_str()).collect();
        world_from(&refs, 0.05)
    }

    #[test]
    fn open_floor_is_close_to_euclidean_in_all_directions() {
        let w = open(300); // 15 m
        let nav = w.nav_grid(0.0);
        let src = (7.5, 7.5);
        let f = DistanceField::compute(&nav, src);
        for k in 0..32 {
            let a = k as f64 * std::f64::consts::TAU / 32.0;
            let p = (src.0 + 6.0 * a.cos(), src.1 + 6.0 * a.sin());
            let d = f.at(p.0, p.1);
            assert!((d - 6.0).abs() / 6.0 < 0.012, "angle {a}: {d}");
        }
    }

    /// Where success is judged (0.2 m from the goal) the field is interpolated, not exact,
    /// and bilinear interpolation of a cone overestimates it. The planner's STOP guard
    /// keeps [`SUCCESS_MARGIN_BOUND_M`] inside the radius on account of this bound.
    #[test]
    fn near_the_source_the_field_overestimates_the_straight_line_by_under_eight_millimetres() {
        let w = open(60); // 3 m
        let nav = w.nav_grid(0.0);
        let mut worst: f64 = 0.0;
        let mut by_r = [0.0f64; 4];
        for s in 0..25 {
            // Sources anywhere within a cell, points at every bearing, 0.15-0.2 m out.
            let src = (1.5 + 0.01 * (s % 5) as f64, 1.5 + 0.01 * (s / 5) as f64);
            let f = DistanceField::compute(&nav, src);
            for k in 0..72 {
                let a = k as f64 * std::f64::consts::TAU / 72.0;
                for (n, r) in [0.15, 0.175, 0.19, 0.2].into_iter().enumerate() {
                    let d = f.at(src.0 + r * a.cos(), src.1 + r * a.sin());
                    assert!(d >= r - 1e-9, "below the straight line: {d} < {r}");
                    worst = worst.max(d - r);
                    by_r[n] = by_r[n].max(d - r);
                }
            }
        }
        eprintln!(
            "largest overestimate within 0.2 m of the source: {:.2} mm (at 0.15 / 0.175 / 0.19 / 0.2 m: {:?})",
            worst * 1e3,
            by_r.map(|e| (e * 1e4).round() / 10.0)
        );
        assert!(worst < crate::episodes::SUCCESS_MARGIN_BOUND_M, "{worst}");
        // It is not zero: a stop 0.2 m from the goal in a straight line can be judged a miss.
        assert!(worst > 1e-3, "{worst}");
    }

    #[test]
    fn known_maze_distance_matches_the_exact_value() {
        // 10 m x 10 m room split by a wall at y = 5 m from x = 0 to 8 m (a 2 m gap on the east).
        let n = 200;
        let mut rows: Vec<String> = vec![];
        for r in 0..n {
            let y_cell = n - 1 - r;
            let mut s = String::new();
            for c in 0..n {
                let border = r == 0 || c == 0 || r == n - 1 || c == n - 1;
                let wall = (y_cell == 100 || y_cell == 101) && c < 160;
                s.push(if border || wall { '#' } else { '.' });
            }
            rows.push(s);
        }
        let refs: Vec<&str> = rows.iter().map(|s| s.as_str()).collect();
        let w = world_from(&refs, 0.05);
        let nav = w.nav_grid(0.0);
        // From (2, 2.5) below the wall to (2, 7.5) above it: around the wall end at (8, 5.05).
        let a: (f64, f64) = (2.0, 2.5);
        let b: (f64, f64) = (2.0, 7.5);
        // Wall cells x in [0, 8), y in [5.0, 5.1); the shortest path bends around the cell
        // corners at (8.0, 5.0) and (8.0, 5.1) (the nav grid with r = 0 frees cell centres).
        let c1: (f64, f64) = (8.025, 5.0 - 0.025);
        let c2: (f64, f64) = (8.025, 5.1 + 0.025);
        let exact = ((c1.0 - a.0).powi(2) + (c1.1 - a.1).powi(2)).sqrt()
            + ((c2.0 - c1.0).powi(2) + (c2.1 - c1.1).powi(2)).sqrt()
            + ((b.0 - c2.0).powi(2) + (b.1 - c2.1).powi(2)).sqrt();
        let f = DistanceField::compute(&nav, a);
        let d = f.at(b.0, b.1);
        assert!((d - exact).abs() / exact < 0.015, "fmm {d} vs exact {exact}");
        // Far more than the straight line through the wall.
        assert!(d > 2.5 * 5.0);
    }

    #[test]
    fn unreachable_is_infinite() {
        let w = world_from(&["#######", "#..#..#", "#..#..#", "#######"], 1.0);
        let nav = w.nav_grid(0.0);
        let f = DistanceField::compute(&nav, (1.5, 1.5));
        assert!(f.at(1.5, 2.5).is_finite());
        assert!(f.at(4.5, 1.5).is_infinite());
        assert!(f.at(-3.0, 1.5).is_infinite());
    }
}
