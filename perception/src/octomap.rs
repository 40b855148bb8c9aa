//! A probabilistic occupancy map with OctoMap's sensor model and update rules, for the
//! "OctoMap + A*" baseline (paper Sec. IV-E).
//!
//! OctoMap stores log-odds in an octree; only its leaves matter for planning, so this is a
//! hash map of voxel keys with the same semantics (`octomap/src/OccupancyOcTreeBase.hxx`):
//!
//! - `insert_scan` is `insertPointCloud(scan, origin, maxrange, lazy_eval = false,
//!   discretize = false)`: every endpoint within `max_range_m` casts a ray whose voxels
//!   (Amanatides & Woo, the origin's voxel included, the endpoint's excluded) are free and
//!   whose endpoint voxel is occupied; beyond the range the ray is cut there and marks only
//!   free space. Each voxel is updated at most once per scan, and a voxel both free and
//!   occupied in one scan counts as occupied.
//! - Updates add `logit(prob_hit)` or `logit(prob_miss)` and clamp to
//!   `[logit(clamp_min), logit(clamp_max)]`; a voxel is occupied at `>= logit(occupancy)`;
//!   a voxel never updated is unknown.
//!
//! The defaults are the library's: hit 0.7, miss 0.4, clamping 0.1192 / 0.971, threshold 0.5,
//! 0.05 m voxels.
//!
//! A map whose extent is known (a building) can be `bounded`: a dense array instead of the
//! hash map, with per-scan marks instead of hash sets, about ten times faster and with the
//! same results inside the box; voxels outside it are not stored.

use std::collections::{HashMap, HashSet};

pub type Key = [i32; 3];

#[derive(Clone, Debug, PartialEq)]
pub struct OccupancyConfig {
    pub resolution_m: f64,
    pub prob_hit: f64,
    pub prob_miss: f64,
    pub clamp_min: f64,
    pub clamp_max: f64,
    pub occupancy: f64,
    /// Rays are cut at this length (OctoMap's `maxrange`; `None` = unlimited).
    pub max_range_m: Option<f64>,
}

impl Default for OccupancyConfig {
    fn default() -> Self {
        Self { resolution_m: 0.05, prob_hit: 0.7, prob_miss: 0.4, clamp_min: 0.1192, clamp_max: 0.971, occupancy: 0.5, max_range_m: None }
    }
}

/// `log(p / (1 - p))`, OctoMap's `logodds`.
pub fn logit(p: f64) -> f64 {
    (p / (1.0 - p)).ln()
}

/// OctoMap's `probability`: `1 - 1 / (1 + exp(l))`.
pub fn probability(l: f64) -> f64 {
    1.0 - 1.0 / (1.0 + l.exp())
}

#[derive(Clone, Debug)]
enum Store {
    Sparse(HashMap<Key, f32>),
    /// `data` is NaN where unknown; `mark` holds this scan's FREE / OCCUPIED flags.
    Dense {
        min: Key,
        dims: [usize; 3],
        data: Vec<f32>,
        mark: Vec<u8>,
    },
}

const FREE: u8 = 1;
const OCCUPIED: u8 = 2;

#[derive(Clone, Debug)]
pub struct VoxelMap {
    pub config: OccupancyConfig,
    store: Store,
    hit: f32,
    miss: f32,
    lo: f32,
    hi: f32,
    threshold: f32,
}

impl VoxelMap {
    pub fn new(config: OccupancyConfig) -> Self {
        let f = |p: f64| logit(p) as f32;
        Self {
            hit: f(config.prob_hit),
            miss: f(config.prob_miss),
            lo: f(config.clamp_min),
            hi: f(config.clamp_max),
            threshold: f(config.occupancy),
            config,
            store: Store::Sparse(HashMap::new()),
        }
    }

    /// A dense map of the box `[min_m, max_m]` (world metres).
    pub fn bounded(config: OccupancyConfig, min_m: [f64; 3], max_m: [f64; 3]) -> Self {
        let mut m = Self::new(config);
        let (lo, hi) = (m.key(min_m), m.key(max_m));
        let dims = [0, 1, 2].map(|a| (hi[a] - lo[a] + 1).max(1) as usize);
        let n = dims[0] * dims[1] * dims[2];
        m.store = Store::Dense { min: lo, dims, data: vec![f32::NAN; n], mark: vec![0; n] };
        m
    }

    #[inline]
    fn index(min: &Key, dims: &[usize; 3], k: Key) -> Option<usize> {
        let (i, j, l) = (k[0] - min[0], k[1] - min[1], k[2] - min[2]);
        if i < 0 || j < 0 || l < 0 || i as usize >= dims[0] || j as usize >= dims[1] || l as usize >= dims[2] {
            return None;
        }
        Some((l as usize * dims[1] + j as usize) * dims[0] + i as usize)
    }

    /// The voxel containing `p` (OctoMap's key without its 2^15 offset).
    pub fn key(&self, p: [f64; 3]) -> Key {
        let r = self.config.resolution_m;
        [(p[0] / r).floor() as i32, (p[1] / r).floor() as i32, (p[2] / r).floor() as i32]
    }

    /// The centre of voxel `k`.
    pub fn center(&self, k: Key) -> [f64; 3] {
        let r = self.config.resolution_m;
        [(k[0] as f64 + 0.5) * r, (k[1] as f64 + 0.5) * r, (k[2] as f64 + 0.5) * r]
    }

    pub fn log_odds(&self, k: Key) -> Option<f32> {
        match &self.store {
            Store::Sparse(m) => m.get(&k).copied(),
            Store::Dense { min, dims, data, .. } => Self::index(min, dims, k).map(|i| data[i]).filter(|v| !v.is_nan()),
        }
    }

    /// `Some(true)` occupied, `Some(false)` free, `None` unknown.
    pub fn occupied(&self, k: Key) -> Option<bool> {
        self.log_odds(k).map(|l| l >= self.threshold)
    }

    /// Known voxels.
    pub fn len(&self) -> usize {
        match &self.store {
            Store::Sparse(m) => m.len(),
            Store::Dense { data, .. } => data.iter().filter(|v| !v.is_nan()).count(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Known voxels and their log-odds.
    pub fn voxels(&self) -> Box<dyn Iterator<Item = (Key, f32)> + '_> {
        match &self.store {
            Store::Sparse(m) => Box::new(m.iter().map(|(k, v)| (*k, *v))),
            Store::Dense { min, dims, data, .. } => {
                let (min, dims) = (*min, *dims);
                Box::new(data.iter().enumerate().filter(|(_, v)| !v.is_nan()).map(move |(i, v)| {
                    let k = [(i % dims[0]) as i32 + min[0], ((i / dims[0]) % dims[1]) as i32 + min[1], (i / (dims[0] * dims[1])) as i32 + min[2]];
                    (k, *v)
                }))
            }
        }
    }

    /// The voxels a ray from `origin` to `end` traverses before the end's voxel
    /// (`computeRayKeys`): empty when both lie in one voxel.
    pub fn ray_keys(&self, origin: [f64; 3], end: [f64; 3], out: &mut Vec<Key>) {
        out.clear();
        let r = self.config.resolution_m;
        let (mut k, end_k) = (self.key(origin), self.key(end));
        if k == end_k {
            return;
        }
        out.push(k);
        let d = [end[0] - origin[0], end[1] - origin[1], end[2] - origin[2]];
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let dir = [d[0] / len, d[1] / len, d[2] / len];
        let mut step = [0i32; 3];
        let mut t_max = [f64::INFINITY; 3];
        let mut t_delta = [f64::INFINITY; 3];
        for a in 0..3 {
            if dir[a] > 0.0 {
                step[a] = 1;
            } else if dir[a] < 0.0 {
                step[a] = -1;
            }
            if step[a] != 0 {
                let border = (k[a] as f64 + 0.5) * r + step[a] as f64 * r / 2.0;
                t_max[a] = (border - origin[a]) / dir[a];
                t_delta[a] = r / dir[a].abs();
            }
        }
        loop {
            let a = if t_max[0] < t_max[1] {
                if t_max[0] < t_max[2] {
                    0
                } else {
                    2
                }
            } else if t_max[1] < t_max[2] {
                1
            } else {
                2
            };
            k[a] += step[a];
            t_max[a] += t_delta[a];
            if k == end_k {
                break;
            }
            // Float drift can step past the end voxel; OctoMap stops at the ray's length.
            if t_max[0].min(t_max[1]).min(t_max[2]) > len {
                break;
            }
            out.push(k);
        }
    }

    /// Integrates one scan: endpoints in the world frame, seen from `origin`. Returns the
    /// numbers of voxels updated as free and as occupied.
    pub fn insert_scan(&mut self, origin: [f64; 3], points: &[[f64; 3]]) -> (usize, usize) {
        let mut free: HashSet<Key> = HashSet::new();
        let mut occupied: HashSet<Key> = HashSet::new();
        let mut touched: Vec<usize> = vec![];
        let mut ray = Vec::with_capacity(256);
        for p in points {
            if !p.iter().all(|v| v.is_finite()) {
                continue;
            }
            let d = [p[0] - origin[0], p[1] - origin[1], p[2] - origin[2]];
            let dist = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let end = match self.config.max_range_m {
                Some(m) if dist > m => {
                    let s = m / dist;
                    self.ray_keys(origin, [origin[0] + d[0] * s, origin[1] + d[1] * s, origin[2] + d[2] * s], &mut ray);
                    None
                }
                _ => {
                    self.ray_keys(origin, *p, &mut ray);
                    Some(self.key(*p))
                }
            };
            if let Store::Dense { min, dims, mark, .. } = &mut self.store {
                for k in ray.iter().copied().chain(end) {
                    if let Some(i) = Self::index(min, dims, k) {
                        if mark[i] == 0 {
                            touched.push(i);
                        }
                        mark[i] |= if Some(k) == end { OCCUPIED } else { FREE };
                    }
                }
            } else {
                free.extend(ray.iter().copied());
                occupied.extend(end);
            }
        }
        if let Store::Dense { data, mark, .. } = &mut self.store {
            let (mut nf, mut no) = (0, 0);
            for i in touched {
                // Prefer occupied cells over free ones.
                let delta = if mark[i] & OCCUPIED != 0 {
                    no += 1;
                    self.hit
                } else {
                    nf += 1;
                    self.miss
                };
                let v = if data[i].is_nan() { 0.0 } else { data[i] };
                data[i] = (v + delta).clamp(self.lo, self.hi);
                mark[i] = 0;
            }
            return (nf, no);
        }
        // Prefer occupied cells over free ones.
        free.retain(|k| !occupied.contains(k));
        for k in &free {
            self.update(*k, self.miss);
        }
        for k in &occupied {
            self.update(*k, self.hit);
        }
        (free.len(), occupied.len())
    }

    fn update(&mut self, k: Key, delta: f32) {
        let (lo, hi) = (self.lo, self.hi);
        match &mut self.store {
            Store::Sparse(m) => {
                let v = m.entry(k).or_insert(0.0);
                *v = (*v + delta).clamp(lo, hi);
            }
            Store::Dense { min, dims, data, .. } => {
                if let Some(i) = Self::index(min, dims, k) {
                    let v = if data[i].is_nan() { 0.0 } else { data[i] };
                    data[i] = (v + delta).clamp(lo, hi);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HIT: f32 = 0.847_297_9; // ln(0.7 / 0.3)
    const MISS: f32 = -0.405_465_1; // ln(0.4 / 0.6)
    const MIN: f32 = -2.000_028; // ln(0.1192 / 0.8808)
    const MAX: f32 = 3.511_030_6; // ln(0.971 / 0.029)

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-5
    }

    #[test]
    fn the_sensor_model_constants_are_octomaps() {
        let m = VoxelMap::new(OccupancyConfig::default());
        assert!(close(m.hit, HIT) && close(m.miss, MISS) && close(m.lo, MIN) && close(m.hi, MAX));
        assert!((probability(logit(0.7)) - 0.7).abs() < 1e-12);
    }

    #[test]
    fn a_ray_frees_its_voxels_and_occupies_its_end() {
        let mut m = VoxelMap::new(OccupancyConfig::default());
        // Along +x through voxel centres: origin in voxel 0, end in voxel 10.
        let o = [0.025, 0.025, 0.025];
        let (nf, no) = m.insert_scan(o, &[[0.525, 0.025, 0.025]]);
        assert_eq!((nf, no), (10, 1));
        for i in 0..10 {
            assert!(close(m.log_odds([i, 0, 0]).expect("free"), MISS), "voxel {i}");
            assert_eq!(m.occupied([i, 0, 0]), Some(false));
        }
        assert!(close(m.log_odds([10, 0, 0]).expect("end"), HIT));
        assert_eq!(m.occupied([10, 0, 0]), Some(true));
        assert_eq!(m.occupied([11, 0, 0]), None, "beyond the end: unknown");
        // The same scan again: twice the evidence.
        m.insert_scan(o, &[[0.525, 0.025, 0.025]]);
        assert!(close(m.log_odds([3, 0, 0]).unwrap(), 2.0 * MISS));
        assert!(close(m.log_odds([10, 0, 0]).unwrap(), 2.0 * HIT));
    }

    #[test]
    fn log_odds_clamp_and_the_counts_to_flip_follow() {
        let mut m = VoxelMap::new(OccupancyConfig::default());
        let o = [0.025, 0.025, 0.025];
        let end = [0.125, 0.025, 0.025]; // voxel 2; voxels 0 and 1 free
        for _ in 0..10 {
            m.insert_scan(o, &[end]);
        }
        assert!(close(m.log_odds([2, 0, 0]).unwrap(), MAX));
        assert!(close(m.log_odds([1, 0, 0]).unwrap(), MIN));
        // From clamped free, three hits make a voxel occupied (-2.0 + 2 x 0.847 < 0 <= + 3 x).
        let short = [0.075, 0.025, 0.025]; // ends in voxel 1
        m.insert_scan(o, &[short]);
        m.insert_scan(o, &[short]);
        assert_eq!(m.occupied([1, 0, 0]), Some(false));
        m.insert_scan(o, &[short]);
        assert_eq!(m.occupied([1, 0, 0]), Some(true));
        assert!(close(m.log_odds([1, 0, 0]).unwrap(), MIN + 3.0 * HIT));
        // From clamped occupied, nine misses make it free (3.511 - 8 x 0.405 > 0 > - 9 x).
        let through = [0.325, 0.025, 0.025];
        for n in 1..=9 {
            m.insert_scan(o, &[through]);
            assert_eq!(m.occupied([2, 0, 0]), Some(n < 9), "after {n} misses");
        }
    }

    #[test]
    fn one_scan_updates_a_voxel_once_and_occupied_wins() {
        let mut m = VoxelMap::new(OccupancyConfig::default());
        let o = [0.025, 0.025, 0.025];
        // Two rays through voxels 0..4 in one scan: one miss each, not two. The second ray
        // ends in voxel 3, which the first passes through: a hit only.
        m.insert_scan(o, &[[0.275, 0.025, 0.025], [0.175, 0.026, 0.024]]);
        assert!(close(m.log_odds([1, 0, 0]).unwrap(), MISS));
        assert!(close(m.log_odds([3, 0, 0]).unwrap(), HIT));
        assert!(close(m.log_odds([4, 0, 0]).unwrap(), MISS));
        assert!(close(m.log_odds([5, 0, 0]).unwrap(), HIT));
    }

    #[test]
    fn range_limit_cuts_rays_without_an_endpoint_and_same_voxel_rays_are_empty() {
        let mut m = VoxelMap::new(OccupancyConfig { max_range_m: Some(0.2), ..Default::default() });
        let o = [0.025, 0.025, 0.025];
        let (nf, no) = m.insert_scan(o, &[[1.025, 0.025, 0.025]]);
        assert_eq!(no, 0, "beyond max range: no hit");
        assert_eq!(nf, 4, "free up to 0.2 m: voxels 0-3 (the cut point's voxel 4 is the ray's end)");
        assert_eq!(m.occupied([4, 0, 0]), None);
        let mut m = VoxelMap::new(OccupancyConfig::default());
        let (nf, no) = m.insert_scan(o, &[[0.03, 0.03, 0.03]]);
        assert_eq!((nf, no), (0, 1), "origin and end share a voxel: an empty ray, an occupied end");
        // A diagonal ray visits face-adjacent voxels only (6-connected DDA).
        let mut ray = vec![];
        m.ray_keys([0.01, 0.02, 0.025], [0.24, 0.17, 0.025], &mut ray);
        assert!(ray.windows(2).all(|w| (0..3).map(|a| (w[0][a] - w[1][a]).abs()).sum::<i32>() == 1), "{ray:?}");
        assert_eq!(ray[0], [0, 0, 0]);
        assert!(!ray.contains(&m.key([0.24, 0.17, 0.025])));
    }

    #[test]
    fn a_bounded_map_equals_the_sparse_one_inside_its_box() {
        let cfg = OccupancyConfig { max_range_m: Some(2.0), ..Default::default() };
        let mut sparse = VoxelMap::new(cfg.clone());
        let mut dense = VoxelMap::bounded(cfg, [-3.0, -3.0, -1.0], [3.0, 3.0, 1.0]);
        // Deterministic pseudo-random scans from a few origins, rays crossing each other.
        let mut s = 12345u64;
        let mut r = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..6 {
            let o = [r() - 0.5, r() - 0.5, r() * 0.5];
            let pts: Vec<[f64; 3]> = (0..300).map(|_| [r() * 5.0 - 2.5, r() * 5.0 - 2.5, r() - 0.5]).collect();
            assert_eq!(sparse.insert_scan(o, &pts), dense.insert_scan(o, &pts));
        }
        assert!(sparse.len() > 1000);
        assert_eq!(sparse.len(), dense.len());
        for (k, v) in sparse.voxels() {
            assert_eq!(dense.log_odds(k), Some(v), "voxel {k:?}");
        }
        assert_eq!(dense.voxels().count(), sparse.len());
    }
}
