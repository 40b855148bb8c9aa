//! The keyframe filter as a stream stage: depth frames in, the frames that observe enough new
//! space out (paper Sec. III-A, `perception::keyframe`).

use messages::DepthFrameHeader;
use perception::keyframe::{KeyframeConfig, KeyframeError, KeyframeFilter};

pub struct KeyframeStage {
    filter: KeyframeFilter,
    pub offered: u64,
    pub kept: u64,
}

impl KeyframeStage {
    pub fn new(config: KeyframeConfig) -> Self {
        Self { filter: KeyframeFilter::new(config), offered: 0, kept: 0 }
    }

    /// Whether the frame is a keyframe (it is then part of the filter's set).
    pub fn offer(&mut self, h: &DepthFrameHeader, depth_m: &[f32]) -> Result<bool, KeyframeError> {
        let k = sim::Intrinsics { width: h.intrinsics.width, height: h.intrinsics.height, fx: h.intrinsics.fx, fy: h.intrinsics.fy, cx: h.intrinsics.cx, cy: h.intrinsics.cy };
        let p = &h.world_from_camera;
        let d = self.filter.offer(h.header.seq, &k, depth_m, [p.position_m[0], p.position_m[1], p.position_m[2], p.yaw()])?;
        self.offered += 1;
        self.kept += d.keep as u64;
        Ok(d.keep)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim_camera::SimCamera;

    #[test]
    fn a_repeated_view_is_kept_once_and_a_new_one_again() {
        let world = sim::procgen::generate(sim::procgen::Split::Val, 1, &Default::default());
        let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
        let comp = nav.largest_component().expect("component");
        let (x, y) = sim::episodes::random_free_point(&nav, comp, &mut sim::rng::Rng::new(3)).expect("free");
        let mut cam = SimCamera::new(world, sim::Pose2::new(x, y, 0.0), sim::CameraConfig::default(), 0, false);
        let mut stage = KeyframeStage::new(KeyframeConfig::default());
        let clock = transport::Clock::sim(0);
        let o = cam.observe(&clock);
        assert!(stage.offer(&o.depth, &o.pixels_m).expect("offer"), "the first frame is always new");
        let o = cam.observe(&clock);
        assert!(!stage.offer(&o.depth, &o.pixels_m).expect("offer"), "the same view adds nothing");
        // Turning around sees other space.
        for _ in 0..6 {
            cam.execute(sim::Action::TurnLeft);
        }
        let o = cam.observe(&clock);
        assert!(stage.offer(&o.depth, &o.pixels_m).expect("offer"));
        assert_eq!((stage.offered, stage.kept), (3, 2));
    }
}
