//! The keyframe filter (paper Eq. 5).
//!
//! A frame is split into G x G patches; each patch's median valid depth is unprojected along
//! the patch's central ray and quantized to a voxel tagged with the ray's horizontal viewing
//! direction, so a surface seen from substantially different directions counts as distinct.
//! A frame joins the keyframes iff at least eta of its voxels were observed by no keyframe
//! so far. The union is reference-counted per voxel, so removing a keyframe releases only
//! what no other keyframe still observes: entries never disturb each other.

use sim::Intrinsics;
use std::collections::HashMap;

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct KeyframeConfig {
    /// Patches per side (paper: 16).
    pub grid: usize,
    /// Minimum number of newly observed voxels (paper: 10).
    pub eta: usize,
    /// Voxel edge (m). The paper does not give it; 1 m with 4 direction bins keeps 20% of
    /// the frames of our validation explorations, the paper's 21% (0.25 m / 8 bins kept 94%,
    /// 0.5 m / 4 bins 51%).
    pub voxel_m: f64,
    /// Viewing-direction bins over 360 degrees (4: 90-degree sectors).
    pub direction_bins: usize,
    /// A patch needs at least this fraction of valid pixels to count.
    pub min_valid_fraction: f64,
}

impl Default for KeyframeConfig {
    fn default() -> Self {
        Self { grid: 16, eta: 10, voxel_m: 1.0, direction_bins: 4, min_valid_fraction: 0.5 }
    }
}

/// A direction-tagged voxel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct VoxelKey {
    pub ix: i32,
    pub iy: i32,
    pub iz: i32,
    pub dir: u16,
}

/// The voxels a frame observes (sorted, unique).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct FrameVoxels(pub Vec<VoxelKey>);

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KeyframeDecision {
    pub keep: bool,
    pub new_voxels: usize,
    pub observed_voxels: usize,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum KeyframeError {
    #[error("depth frame has {got} pixels, intrinsics say {width} x {height}")]
    SizeMismatch { got: usize, width: u32, height: u32 },
    #[error("camera pose is not finite: {0:?}")]
    BadPose([f64; 4]),
    #[error("grid {grid} does not fit a {width} x {height} image")]
    BadGrid { grid: usize, width: u32, height: u32 },
}

/// Streaming keyframe filter.
#[derive(Clone, Debug, Default)]
pub struct KeyframeFilter {
    pub config: KeyframeConfig,
    counts: HashMap<VoxelKey, u32>,
    members: HashMap<u64, FrameVoxels>,
}

/// The voxels observed by one frame. `world_from_camera` is (x, y, z, yaw) of a level camera
/// (REP 103 body frame: x forward, y left, z up).
pub fn frame_voxels(cfg: &KeyframeConfig, k: &Intrinsics, depth_m: &[f32], world_from_camera: [f64; 4]) -> Result<FrameVoxels, KeyframeError> {
    let (w, h) = (k.width as usize, k.height as usize);
    if depth_m.len() != w * h {
        return Err(KeyframeError::SizeMismatch { got: depth_m.len(), width: k.width, height: k.height });
    }
    if world_from_camera.iter().any(|v| !v.is_finite()) {
        return Err(KeyframeError::BadPose(world_from_camera));
    }
    let g = cfg.grid;
    if g == 0 || g > w || g > h {
        return Err(KeyframeError::BadGrid { grid: g, width: k.width, height: k.height });
    }
    let [px, py, pz, yaw] = world_from_camera;
    let (c, s) = (yaw.cos(), yaw.sin());
    let mut buf = Vec::with_capacity((w / g + 1) * (h / g + 1));
    let mut out = Vec::with_capacity(g * g);
    for gy in 0..g {
        let (v0, v1) = (gy * h / g, (gy + 1) * h / g);
        for gx in 0..g {
            let (u0, u1) = (gx * w / g, (gx + 1) * w / g);
            buf.clear();
            for v in v0..v1 {
                for &d in &depth_m[v * w + u0..v * w + u1] {
                    if d.is_finite() && d > 0.0 {
                        buf.push(d);
                    }
                }
            }
            let n = (v1 - v0) * (u1 - u0);
            if (buf.len() as f64) < cfg.min_valid_fraction * n as f64 || buf.is_empty() {
                continue;
            }
            let mid = buf.len() / 2;
            let (_, &mut z, _) = buf.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
            let z = z as f64;
            let (xc, yc) = k.ray((u0 + u1) as f64 / 2.0, (v0 + v1) as f64 / 2.0);
            // Optical (x right, y down, z forward) to world.
            let fwd = z;
            let right = xc * z;
            let wx = px + fwd * c + right * s;
            let wy = py + fwd * s - right * c;
            let wz = pz - yc * z;
            let az = (s - xc * c).atan2(c + xc * s);
            let bins = cfg.direction_bins.max(1);
            let dir = (((az + std::f64::consts::PI) / std::f64::consts::TAU * bins as f64).floor() as i64).rem_euclid(bins as i64) as u16;
            let q = |v: f64| (v / cfg.voxel_m).floor() as i32;
            out.push(VoxelKey { ix: q(wx), iy: q(wy), iz: q(wz), dir });
        }
    }
    out.sort_unstable();
    out.dedup();
    Ok(FrameVoxels(out))
}

impl KeyframeFilter {
    pub fn new(config: KeyframeConfig) -> Self {
        Self { config, counts: HashMap::new(), members: HashMap::new() }
    }

    /// Voxels of `v` that no keyframe observes yet.
    pub fn novelty(&self, v: &FrameVoxels) -> usize {
        v.0.iter().filter(|k| !self.counts.contains_key(k)).count()
    }

    /// Offers a frame; it becomes keyframe `id` iff it passes the gate.
    pub fn offer(&mut self, id: u64, k: &Intrinsics, depth_m: &[f32], world_from_camera: [f64; 4]) -> Result<KeyframeDecision, KeyframeError> {
        let v = frame_voxels(&self.config, k, depth_m, world_from_camera)?;
        Ok(self.offer_voxels(id, v))
    }

    pub fn offer_voxels(&mut self, id: u64, v: FrameVoxels) -> KeyframeDecision {
        let new_voxels = self.novelty(&v);
        let keep = new_voxels >= self.config.eta;
        let observed_voxels = v.0.len();
        if keep {
            self.insert(id, v);
        }
        KeyframeDecision { keep, new_voxels, observed_voxels }
    }

    /// Adds an entry unconditionally (context extension).
    pub fn insert(&mut self, id: u64, v: FrameVoxels) {
        self.remove(id);
        for key in &v.0 {
            *self.counts.entry(*key).or_insert(0) += 1;
        }
        self.members.insert(id, v);
    }

    /// Removes a keyframe; voxels other keyframes observe stay observed.
    pub fn remove(&mut self, id: u64) -> bool {
        let Some(v) = self.members.remove(&id) else { return false };
        for key in &v.0 {
            if let Some(c) = self.counts.get_mut(key) {
                *c -= 1;
                if *c == 0 {
                    self.counts.remove(key);
                }
            }
        }
        true
    }

    pub fn len(&self) -> usize {
        self.members.len()
    }

    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    pub fn observed_voxels(&self) -> usize {
        self.counts.len()
    }

    pub fn contains(&self, id: u64) -> bool {
        self.members.contains_key(&id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim::procgen::{generate, ProcgenConfig, Split};
    use sim::{CameraConfig, DepthRenderer, Pose2, ROBOT_RADIUS_M};

    fn setup() -> (sim::World, DepthRenderer) {
        (generate(Split::Val, 2, &ProcgenConfig::default()), DepthRenderer::new(CameraConfig::default()))
    }

    fn pose4(p: Pose2) -> [f64; 4] {
        [p.x, p.y, 0.6, p.heading]
    }

    /// A free pose whose view observes at least 25 voxels (not facing a wall up close).
    fn free_pose(world: &sim::World, seed: u64) -> Pose2 {
        let nav = world.nav_grid(ROBOT_RADIUS_M);
        let comp = nav.largest_component().expect("free");
        let mut rng = sim::rng::Rng::new(seed);
        let r = DepthRenderer::new(CameraConfig::default());
        for _ in 0..100 {
            let p = sim::episodes::random_free_point(&nav, comp, &mut rng).expect("point");
            let pose = Pose2::new(p.0, p.1, rng.range(-3.0, 3.0));
            let f = r.render(world, pose.x, pose.y, pose.heading, None);
            let v = frame_voxels(&KeyframeConfig::default(), &r.config.intrinsics, &f.depth_m, pose4(pose)).expect("ok");
            if v.0.len() >= 25 {
                return pose;
            }
        }
        panic!("no open view found");
    }

    #[test]
    fn keeps_first_rejects_duplicate_keeps_new_view() {
        let (world, r) = setup();
        let k = r.config.intrinsics;
        let p = free_pose(&world, 1);
        let f = r.render(&world, p.x, p.y, p.heading, None);
        let mut filt = KeyframeFilter::new(KeyframeConfig::default());
        let d1 = filt.offer(0, &k, &f.depth_m, pose4(p)).expect("ok");
        assert!(d1.keep && d1.new_voxels == d1.observed_voxels && d1.observed_voxels > 10);
        let d2 = filt.offer(1, &k, &f.depth_m, pose4(p)).expect("ok");
        assert!(!d2.keep && d2.new_voxels == 0, "identical frame");
        // Turning around shows another part of the world.
        let back = Pose2::new(p.x, p.y, p.heading + std::f64::consts::PI);
        let f3 = r.render(&world, back.x, back.y, back.heading, None);
        let d3 = filt.offer(2, &k, &f3.depth_m, pose4(back)).expect("ok");
        assert!(d3.keep, "{d3:?}");
        // A frame from another room.
        let q = free_pose(&world, 77);
        let f4 = r.render(&world, q.x, q.y, q.heading, None);
        assert!(filt.offer(3, &k, &f4.depth_m, pose4(q)).expect("ok").keep || q.dist(&p) < 1.0);
    }

    #[test]
    fn respects_eta_and_grid() {
        let (world, r) = setup();
        let k = r.config.intrinsics;
        let p = free_pose(&world, 3);
        let f = r.render(&world, p.x, p.y, p.heading, None);
        let n16 = frame_voxels(&KeyframeConfig::default(), &k, &f.depth_m, pose4(p)).expect("ok").0.len();
        let cfg4 = KeyframeConfig { grid: 4, ..Default::default() };
        let n4 = frame_voxels(&cfg4, &k, &f.depth_m, pose4(p)).expect("ok").0.len();
        assert!(n4 <= 16 && n16 > n4, "{n4} {n16}");
        let mut strict = KeyframeFilter::new(KeyframeConfig { eta: n16 + 1, ..Default::default() });
        assert!(!strict.offer(0, &k, &f.depth_m, pose4(p)).expect("ok").keep, "eta above what one frame sees");
        let mut lax = KeyframeFilter::new(KeyframeConfig { eta: n16, ..Default::default() });
        assert!(lax.offer(0, &k, &f.depth_m, pose4(p)).expect("ok").keep);
    }

    #[test]
    fn removal_never_disturbs_other_entries() {
        let (world, r) = setup();
        let k = r.config.intrinsics;
        let p = free_pose(&world, 4);
        let f = r.render(&world, p.x, p.y, p.heading, None);
        let v = frame_voxels(&KeyframeConfig::default(), &k, &f.depth_m, pose4(p)).expect("ok");
        let mut filt = KeyframeFilter::new(KeyframeConfig::default());
        filt.insert(1, v.clone());
        filt.insert(2, v.clone());
        let before = filt.observed_voxels();
        assert!(filt.remove(1));
        assert_eq!(filt.observed_voxels(), before, "entry 2 still observes them");
        assert!(filt.contains(2) && !filt.contains(1));
        assert_eq!(filt.novelty(&v), 0);
        filt.remove(2);
        assert_eq!(filt.observed_voxels(), 0);
    }

    #[test]
    fn bad_input_is_rejected() {
        let k = CameraConfig::default().intrinsics;
        let cfg = KeyframeConfig::default();
        assert!(matches!(frame_voxels(&cfg, &k, &[1.0; 10], [0.0; 4]), Err(KeyframeError::SizeMismatch { .. })));
        let d = vec![1.0f32; 272 * 160];
        assert!(matches!(frame_voxels(&cfg, &k, &d, [f64::NAN, 0.0, 0.6, 0.0]), Err(KeyframeError::BadPose(_))));
        // NaN, Inf, zero and negative pixels are invalid and simply ignored.
        let mut junk = d.clone();
        for (i, x) in junk.iter_mut().enumerate() {
            *x = [f32::NAN, f32::INFINITY, 0.0, -1.0][i % 4];
        }
        assert_eq!(frame_voxels(&cfg, &k, &junk, [0.0, 0.0, 0.6, 0.0]).expect("ok").0.len(), 0);
    }
}
