//! The core of `vnt node ros2_bridge`: ROS 2 messages (`msgs`), their conversions to and
//! from the stack's (`convert`: REP 103 frames, REP 118 depth, stamps), a transform buffer
//! fed by `/tf` or a pose topic (`tf`), the discrete actions as timed velocity segments
//! (`drive`) and the counted, rate-limited rejection of bad input (`Rejections`). The DDS I/O
//! lives in `cli::ros2_bridge`.

pub mod convert;
pub mod drive;
pub mod msgs;
pub mod tf;

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Why a ROS 2 message was not bridged. Each names what is wrong; the topic is added by
/// [`Rejections`].
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum Rejected {
    #[error("encoding {0:?} is not a depth encoding (expected 32FC1 metres or 16UC1 millimetres, REP 118)")]
    Encoding(String),
    #[error("{width} x {height} image with step {step} needs {need} bytes of data, has {got}")]
    DataSize { width: u32, height: u32, step: u32, need: usize, got: usize },
    #[error("image is {width} x {height}, its CameraInfo says {info_width} x {info_height}")]
    InfoSize { width: u32, height: u32, info_width: u32, info_height: u32 },
    #[error("no CameraInfo received yet for frame {0:?}")]
    NoCameraInfo(String),
    #[error("CameraInfo: {0}")]
    Intrinsics(String),
    #[error("pixel {index} is {value} m: a depth cannot be negative")]
    NegativeDepth { index: usize, value: f32 },
    #[error("stamp {sec} s {nanosec} ns is out of range")]
    Stamp { sec: i32, nanosec: u32 },
    #[error("{0}")]
    Transform(#[from] tf::TfError),
    #[error("pose: {0}")]
    Pose(String),
    #[error("sample does not decode as this topic's type: {0}")]
    Undecodable(String),
}

/// Counts rejected messages per topic and reason, and says when a rejection is worth a log
/// line: the first of a kind at once, then at most one line per `every` with the count since.
pub struct Rejections {
    every: Duration,
    kinds: BTreeMap<(String, String), Kind>,
}

struct Kind {
    total: u64,
    since_line: u64,
    last_line: Option<Instant>,
}

impl Rejections {
    pub fn new(every: Duration) -> Self {
        Self { every, kinds: BTreeMap::new() }
    }

    /// Counts one rejection; returns the line to log, if one is due now.
    pub fn reject(&mut self, topic: &str, why: &Rejected, now: Instant) -> Option<String> {
        let reason = why.to_string();
        // The kind is the reason without its numbers, so that a stream of frames with different
        // sizes counts as one kind.
        let kind_key: String = reason.chars().filter(|c| !c.is_ascii_digit()).collect();
        let k = self.kinds.entry((topic.to_string(), kind_key)).or_insert(Kind { total: 0, since_line: 0, last_line: None });
        k.total += 1;
        k.since_line += 1;
        if k.last_line.is_some_and(|t| now.duration_since(t) < self.every) {
            return None;
        }
        let line = if k.since_line == 1 {
            format!("topic {topic}: rejected: {reason} ({} so far)", k.total)
        } else {
            format!("topic {topic}: rejected {} messages since the last report: {reason} ({} so far)", k.since_line, k.total)
        };
        k.since_line = 0;
        k.last_line = Some(now);
        Some(line)
    }

    /// Rejections so far on `topic`.
    pub fn count(&self, topic: &str) -> u64 {
        self.kinds.iter().filter(|((t, _), _)| t == topic).map(|(_, k)| k.total).sum()
    }

    /// Every topic's count, for the node's summary at exit.
    pub fn totals(&self) -> BTreeMap<String, u64> {
        let mut m = BTreeMap::new();
        for ((t, _), k) in &self.kinds {
            *m.entry(t.clone()).or_insert(0) += k.total;
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejections_are_counted_and_logged_at_most_once_per_period() {
        let mut r = Rejections::new(Duration::from_secs(5));
        let t0 = Instant::now();
        let bad = Rejected::Encoding("rgb8".into());
        let first = r.reject("/camera/depth", &bad, t0).expect("the first is logged");
        assert!(first.contains("/camera/depth") && first.contains("rgb8"), "{first}");
        for i in 1..100 {
            assert_eq!(r.reject("/camera/depth", &bad, t0 + Duration::from_millis(i * 10)), None);
        }
        let later = r.reject("/camera/depth", &bad, t0 + Duration::from_secs(6)).expect("a report after the period");
        assert!(later.contains("rejected 100 messages") && later.contains("101 so far"), "{later}");
        // Another kind on the same topic has its own period; counts add up per topic.
        assert!(r.reject("/camera/depth", &Rejected::NoCameraInfo("cam".into()), t0).is_some());
        assert_eq!(r.count("/camera/depth"), 102);
        assert_eq!(r.count("/goal_pose"), 0);
        // Sizes that differ are one kind.
        let size = |w| Rejected::InfoSize { width: w, height: 2, info_width: 3, info_height: 2 };
        assert!(r.reject("/x", &size(1), t0).is_some());
        assert!(r.reject("/x", &size(7), t0).is_none());
    }
}
