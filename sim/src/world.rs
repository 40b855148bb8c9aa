//! The 2.5-D world: a height map of obstacles over a flat floor under a flat ceiling.
//!
//! Every cell holds the height of what stands on it: `0.0` is open floor, a value at or above
//! the ceiling is a wall, anything between is furniture of that height (a bed at 0.45 m is
//! below the 0.6 m camera, a wardrobe at 1.9 m above it). All obstacles block the robot,
//! whatever their height: the robot is a cylinder that cannot climb.

use crate::grid::Grid;
use serde::{Deserialize, Serialize};

/// Robot radius of the paper (m).
pub const ROBOT_RADIUS_M: f64 = 0.2;

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct World {
    pub name: String,
    /// Obstacle height per cell in metres (0 = floor).
    pub height_m: Grid<f32>,
    pub ceiling_m: f32,
}

/// Which cells the robot centre may occupy, obstacles inflated by the robot radius.
#[derive(Clone, Debug)]
pub struct NavGrid {
    pub free: Grid<bool>,
    /// Distance from each cell centre to the nearest obstacle cell centre (m).
    pub clearance_m: Grid<f32>,
    /// Connected component id of each navigable cell (`u32::MAX` for blocked cells).
    pub component: Grid<u32>,
    pub component_sizes: Vec<usize>,
    pub radius_m: f64,
}

impl World {
    pub fn resolution_m(&self) -> f64 {
        self.height_m.resolution_m
    }

    /// Obstacle height at a world point; outside the map counts as wall.
    #[inline]
    pub fn height_at(&self, x: f64, y: f64) -> f32 {
        let (i, j) = self.height_m.cell_of(x, y);
        self.height_m.get(i, j).copied().unwrap_or(f32::INFINITY)
    }

    pub fn is_obstacle_cell(&self, i: i64, j: i64) -> bool {
        self.height_m.get(i, j).is_none_or(|&h| h > 0.0)
    }

    /// The navigability grid for a robot of `radius_m`.
    pub fn nav_grid(&self, radius_m: f64) -> NavGrid {
        let g = &self.height_m;
        let clearance = distance_transform(g.width, g.height, |i, j| *g.at(i, j) > 0.0);
        let res = g.resolution_m;
        let mut clearance_m = g.like(0.0f32);
        let mut free = g.like(false);
        // A cell is free when the robot disc centred on it misses every obstacle cell: the
        // nearest obstacle cell centre must be further than r plus half a cell.
        let thresh = radius_m / res + 0.5;
        for j in 0..g.height {
            for i in 0..g.width {
                let d = clearance[j * g.width + i];
                *clearance_m.at_mut(i, j) = (d * res) as f32;
                let border = i == 0 || j == 0 || i + 1 == g.width || j + 1 == g.height;
                *free.at_mut(i, j) = !border && d > thresh;
            }
        }
        let (component, component_sizes) = components(&free);
        NavGrid { free, clearance_m, component, component_sizes, radius_m }
    }

    /// Cells of open floor (the area an exploration could observe).
    pub fn floor_cells(&self) -> usize {
        self.height_m.data.iter().filter(|&&h| h == 0.0).count()
    }
}

impl NavGrid {
    #[inline]
    pub fn is_free(&self, x: f64, y: f64) -> bool {
        let (i, j) = self.free.cell_of(x, y);
        self.free.get(i, j).copied().unwrap_or(false)
    }

    /// How far the robot's centre can travel from (x, y) along `theta` before leaving free
    /// space, marched in steps of a quarter cell, up to `max_m`.
    pub fn free_distance_m(&self, x: f64, y: f64, theta: f64, max_m: f64) -> f64 {
        let step = self.free.resolution_m * 0.25;
        let (c, s) = (theta.cos(), theta.sin());
        let mut t = 0.0;
        while t < max_m {
            let next = t + step;
            if !self.is_free(x + c * next, y + s * next) {
                return t;
            }
            t = next;
        }
        max_m
    }

    pub fn component_at(&self, x: f64, y: f64) -> Option<u32> {
        let (i, j) = self.free.cell_of(x, y);
        match self.component.get(i, j) {
            Some(&c) if c != u32::MAX => Some(c),
            _ => None,
        }
    }

    pub fn largest_component(&self) -> Option<u32> {
        self.component_sizes.iter().enumerate().max_by_key(|(_, &s)| s).map(|(i, _)| i as u32)
    }

    /// Navigable area in m².
    pub fn free_area_m2(&self) -> f64 {
        let r = self.free.resolution_m;
        self.free.data.iter().filter(|&&f| f).count() as f64 * r * r
    }

    /// True when the straight segment between two points stays on navigable cells.
    pub fn segment_free(&self, a: (f64, f64), b: (f64, f64)) -> bool {
        let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        let step = self.free.resolution_m * 0.5;
        let n = (len / step).ceil().max(1.0) as usize;
        (0..=n).all(|k| {
            let t = k as f64 / n as f64;
            self.is_free(a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1))
        })
    }
}

/// Euclidean distance (in cells) from each cell centre to the nearest cell where `is_obstacle`
/// holds (Felzenszwalb & Huttenlocher's exact separable transform). Infinite without obstacles.
pub fn distance_transform(w: usize, h: usize, is_obstacle: impl Fn(usize, usize) -> bool) -> Vec<f64> {
    const INF: f64 = 1e20;
    let mut f = vec![0.0f64; w * h];
    for j in 0..h {
        for i in 0..w {
            f[j * w + i] = if is_obstacle(i, j) { 0.0 } else { INF };
        }
    }
    let n = w.max(h);
    let mut buf = vec![0.0; n];
    let mut out = vec![0.0; n];
    let mut v = vec![0usize; n];
    let mut z = vec![0.0f64; n + 1];
    // Columns then rows.
    for i in 0..w {
        for j in 0..h {
            buf[j] = f[j * w + i];
        }
        dt1d(&buf[..h], &mut out[..h], &mut v, &mut z);
        for j in 0..h {
            f[j * w + i] = out[j];
        }
    }
    for j in 0..h {
        buf[..w].copy_from_slice(&f[j * w..(j + 1) * w]);
        dt1d(&buf[..w], &mut out[..w], &mut v, &mut z);
        f[j * w..(j + 1) * w].copy_from_slice(&out[..w]);
    }
    f.iter().map(|&d| if d >= INF * 0.5 { f64::INFINITY } else { d.sqrt() }).collect()
}

// Felzenszwalb and Huttenlocher's lower envelope reads clearest by index.
#[allow(clippy::needless_range_loop)]
fn dt1d(f: &[f64], d: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    if n == 0 {
        return;
    }
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        loop {
            let p = v[k];
            let s = ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64)) / (2.0 * q as f64 - 2.0 * p as f64);
            if s <= z[k] && k > 0 {
                k -= 1;
                continue;
            }
            if s <= z[k] {
                // k == 0: replace the only parabola.
                v[0] = q;
                z[0] = f64::NEG_INFINITY;
                z[1] = f64::INFINITY;
                break;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f64::INFINITY;
            break;
        }
    }
    k = 0;
    for q in 0..n {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        d[q] = (q as f64 - p as f64).powi(2) + f[p];
    }
}

/// 8-connected components of the free cells.
fn components(free: &Grid<bool>) -> (Grid<u32>, Vec<usize>) {
    let mut comp = free.like(u32::MAX);
    let mut sizes = Vec::new();
    let mut stack = Vec::new();
    for start in 0..free.data.len() {
        if !free.data[start] || comp.data[start] != u32::MAX {
            continue;
        }
        let id = sizes.len() as u32;
        let mut size = 0usize;
        comp.data[start] = id;
        stack.push(start);
        while let Some(c) = stack.pop() {
            size += 1;
            let (i, j) = ((c % free.width) as i64, (c / free.width) as i64);
            for dj in -1..=1 {
                for di in -1..=1 {
                    let (ni, nj) = (i + di, j + dj);
                    if !free.in_bounds(ni, nj) {
                        continue;
                    }
                    let n = free.idx(ni as usize, nj as usize);
                    // Diagonal moves only when both side cells are free, so components never
                    // leak through a corner the robot cannot pass.
                    if di != 0 && dj != 0 {
                        let a = free.idx((i + di) as usize, j as usize);
                        let b = free.idx(i as usize, (j + dj) as usize);
                        if !free.data[a] || !free.data[b] {
                            continue;
                        }
                    }
                    if free.data[n] && comp.data[n] == u32::MAX {
                        comp.data[n] = id;
                        stack.push(n);
                    }
                }
            }
        }
        sizes.push(size);
    }
    (comp, sizes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_transform_matches_brute_force() {
        let (w, h) = (23, 17);
        let obst = |i: usize, j: usize| (i * 7 + j * 3).is_multiple_of(29) || (i == 11 && j > 4);
        let d = distance_transform(w, h, obst);
        for j in 0..h {
            for i in 0..w {
                let mut best = f64::INFINITY;
                for jj in 0..h {
                    for ii in 0..w {
                        if obst(ii, jj) {
                            let e = ((ii as f64 - i as f64).powi(2) + (jj as f64 - j as f64).powi(2)).sqrt();
                            best = best.min(e);
                        }
                    }
                }
                assert!((d[j * w + i] - best).abs() < 1e-9, "({i},{j}): {} vs {best}", d[j * w + i]);
            }
        }
    }
}
