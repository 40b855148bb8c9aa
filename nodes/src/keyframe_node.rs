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

    /// Streaming the frames of a recorded exploration through the node's stage keeps exactly
    /// the keyframes the offline pipeline stored with the validation bags.
    #[test]
    fn the_stream_stage_keeps_the_offline_keyframes_of_a_validation_bag() {
        let bags = pipeline::bags::BagSet::load(&std::path::Path::new(&std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string())).join("../data/val_bags_v1.json")).expect("val bags");
        let bag = &bags.bags[0];
        let mut cam = SimCamera::new(bags.world(bag.world_index), bag.pose(0), sim::CameraConfig::default(), 0, false);
        let mut stage = KeyframeStage::new(KeyframeConfig::default());
        let clock = transport::Clock::sim(0);
        let mut kept = vec![];
        for i in 0..bag.poses.len() {
            cam.teleport(bag.pose(i));
            let o = cam.observe(&clock);
            if stage.offer(&o.depth, &o.pixels_m).expect("offer") {
                kept.push(i);
            }
        }
        assert_eq!(kept, bag.keyframes);
        assert_eq!((stage.offered as usize, stage.kept as usize), (bag.poses.len(), bag.keyframes.len()));
        // Offering the last view again adds nothing.
        let o = cam.observe(&clock);
        assert!(!stage.offer(&o.depth, &o.pixels_m).expect("offer"));
    }
}
