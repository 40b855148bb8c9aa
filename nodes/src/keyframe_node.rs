//! The keyframe filter as a stream stage: depth frames in, the frames that observe enough new
//! space out (paper Sec. III-A, `perception::keyframe`).

use messages::DepthFrameHeader;
use perception::keyframe::{KeyframeConfig, KeyframeError, KeyframeFilter};

pub struct KeyframeStage {
    filter: KeyframeFilter,
    pub offered: u64,
    /// Frame numbers of the kept frames, in order.
    kept_seqs: Vec<u64>,
    /// Every frame `1..=in_order` was offered, in order (the camera numbers its frames from 1).
    in_order: u64,
    /// The highest frame number offered.
    last_seq: u64,
    /// The first frame number offered.
    first_seq: Option<u64>,
}

/// What the filter can say about an exploration of frames `1..=last_frame` (the camera's
/// `ContextReady`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Exploration {
    /// Its last frame has not been offered yet.
    Pending,
    /// Every frame of it was offered, and this many were kept.
    Complete { keyframes: u32 },
    /// Frames of it were missed (dropped before the filter saw them, or played before this
    /// filter started): frames after `in_order` are not all accounted for.
    Incomplete { in_order: u64, keyframes: u32 },
    /// This filter started after the exploration (a restart): it has nothing to say about it.
    Before,
}

impl KeyframeStage {
    pub fn new(config: KeyframeConfig) -> Self {
        Self { filter: KeyframeFilter::new(config), offered: 0, kept_seqs: vec![], in_order: 0, last_seq: 0, first_seq: None }
    }

    /// Frames kept so far.
    pub fn kept(&self) -> u64 {
        self.kept_seqs.len() as u64
    }

    /// Whether the keyframe set of frames `1..=last_frame` is final, and how large it is.
    pub fn exploration(&self, last_frame: u64) -> Exploration {
        let keyframes = self.kept_seqs.iter().filter(|&&s| s <= last_frame).count() as u32;
        if self.first_seq.is_some_and(|f| f > last_frame) {
            Exploration::Before
        } else if self.in_order >= last_frame {
            Exploration::Complete { keyframes }
        } else if self.in_order == self.last_seq {
            // No gap yet and the last frame still to come. Once the sequence is broken it
            // stays broken.
            Exploration::Pending
        } else {
            Exploration::Incomplete { in_order: self.in_order, keyframes }
        }
    }

    /// Whether the frame is a keyframe (it is then part of the filter's set).
    pub fn offer(&mut self, h: &DepthFrameHeader, depth_m: &[f32]) -> Result<bool, KeyframeError> {
        let k = sim::Intrinsics {
            width: h.intrinsics.width,
            height: h.intrinsics.height,
            fx: h.intrinsics.fx,
            fy: h.intrinsics.fy,
            cx: h.intrinsics.cx,
            cy: h.intrinsics.cy,
        };
        let p = &h.world_from_camera;
        let seq = h.header.seq;
        let d = self.filter.offer(seq, &k, depth_m, [p.position_m[0], p.position_m[1], p.position_m[2], p.yaw()])?;
        self.offered += 1;
        if d.keep {
            self.kept_seqs.push(seq);
        }
        if seq == self.in_order + 1 && self.in_order == self.last_seq {
            self.in_order = seq;
        }
        self.last_seq = self.last_seq.max(seq);
        self.first_seq.get_or_insert(seq);
        Ok(d.keep)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim_camera::SimCamera;

    fn val_bags() -> sim::bags::BagSet {
        sim::bags::BagSet::load(
            &std::path::Path::new(&std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string()))
                .join("../data/val_bags_v1.json"),
        )
        .expect("val bags")
    }

    /// Streaming the frames of a recorded exploration through the node's stage keeps exactly
    /// the keyframes the offline pipeline stored with the validation bags.
    #[test]
    fn the_stream_stage_keeps_the_offline_keyframes_of_a_validation_bag() {
        let bags = val_bags();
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
        assert_eq!((stage.offered as usize, stage.kept() as usize), (bag.poses.len(), bag.keyframes.len()));
        let n = bag.poses.len() as u64;
        assert_eq!(stage.exploration(n), Exploration::Complete { keyframes: bag.keyframes.len() as u32 });
        assert_eq!(stage.exploration(n + 1), Exploration::Pending);
        // Offering the last view again adds nothing.
        let o = cam.observe(&clock);
        assert!(!stage.offer(&o.depth, &o.pixels_m).expect("offer"));
        // Views taken after the exploration do not count towards it.
        assert_eq!(stage.exploration(n), Exploration::Complete { keyframes: bag.keyframes.len() as u32 });
    }

    /// A frame lost on the way (a starved subscriber's queue overflowed), or an exploration
    /// played before the filter started, is reported, never taken for a complete context.
    #[test]
    fn a_missed_exploration_frame_makes_the_exploration_incomplete() {
        let bags = val_bags();
        let bag = &bags.bags[0];
        let clock = transport::Clock::sim(0);
        let run = |skip: Option<usize>, from: usize| {
            let mut cam = SimCamera::new(bags.world(bag.world_index), bag.pose(0), sim::CameraConfig::default(), 0, false);
            let mut stage = KeyframeStage::new(KeyframeConfig::default());
            let mut states = vec![];
            for i in 0..12 {
                cam.teleport(bag.pose(i));
                let o = cam.observe(&clock);
                if Some(i) != skip && i >= from {
                    stage.offer(&o.depth, &o.pixels_m).expect("offer");
                }
                states.push(stage.exploration(10));
            }
            states
        };
        let whole = run(None, 0);
        assert!(whole[..9].iter().all(|s| *s == Exploration::Pending), "{whole:?}");
        assert!(matches!(whole[9], Exploration::Complete { keyframes } if keyframes >= 1), "{whole:?}");
        assert_eq!(whole[9], whole[11]);
        // Frame 5 (index 4) lost: incomplete as soon as frame 6 arrives, and for good.
        let lost = run(Some(4), 0);
        assert!(lost[..4].iter().all(|s| *s == Exploration::Pending), "{lost:?}");
        assert!(lost[5..].iter().all(|s| matches!(s, Exploration::Incomplete { in_order: 4, .. })), "{lost:?}");
        // A filter that joined at frame 3.
        let late = run(None, 2);
        assert!(late[2..].iter().all(|s| matches!(s, Exploration::Incomplete { in_order: 0, .. })), "{late:?}");
        // One that joined after the exploration (restarted during the episodes).
        let after = run(None, 10);
        assert_eq!(after[10..], [Exploration::Before, Exploration::Before]);
    }
}
