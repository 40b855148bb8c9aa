//! A transform buffer like tf2's: the frame tree from `/tf`, `/tf_static` (or a pose topic
//! entered as one of its edges), a short stamped history per dynamic edge, and lookups of
//! `target_from_frame` at a stamp, interpolated between the samples that bracket it.

use crate::frames::{rotation, xyzw};
use messages::Pose3;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use std::collections::{HashMap, VecDeque};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TfError {
    #[error("no transform from {target:?} to {frame:?}: frame {missing:?} has no parent (frames known: {known})")]
    NoChain { target: String, frame: String, missing: String, known: String },
    #[error("transform {parent:?} -> {child:?} has no sample within {tolerance_s} s of stamp {stamp_s:.3} s (nearest {gap_s:.3} s away)")]
    Stale { parent: String, child: String, stamp_s: f64, gap_s: f64, tolerance_s: f64 },
    #[error("transform {parent:?} -> {child:?}: {why}")]
    Invalid { parent: String, child: String, why: String },
    #[error("the frames form a loop at {0:?}")]
    Loop(String),
}

struct Edge {
    parent: String,
    is_static: bool,
    /// Sorted by stamp.
    samples: VecDeque<(u64, Isometry3<f64>)>,
}

pub struct TfBuffer {
    edges: HashMap<String, Edge>,
    history: usize,
}

pub fn isometry(p: &Pose3) -> Isometry3<f64> {
    let [x, y, z] = p.position_m;
    Isometry3::from_parts(Translation3::new(x, y, z), rotation(p.orientation_xyzw))
}

pub fn pose(iso: &Isometry3<f64>) -> Pose3 {
    let t = iso.translation.vector;
    Pose3 { position_m: [t.x, t.y, t.z], orientation_xyzw: xyzw(&iso.rotation) }
}

impl TfBuffer {
    /// Keeps `history` samples per dynamic edge (at 100 Hz, 200 are two seconds).
    pub fn new(history: usize) -> Self {
        Self { edges: HashMap::new(), history: history.max(2) }
    }

    /// Adds `parent_from_child` at `stamp_ns`. The quaternion must be unit (within 1e-3; it
    /// is renormalised); a child given a new parent leaves its old one.
    pub fn insert(&mut self, parent: &str, child: &str, stamp_ns: u64, parent_from_child: &Pose3, is_static: bool) -> Result<(), TfError> {
        let invalid = |why: String| TfError::Invalid { parent: parent.into(), child: child.into(), why };
        if parent.is_empty() || child.is_empty() || parent == child {
            return Err(invalid("a transform needs two different, non-empty frame ids".into()));
        }
        parent_from_child.validate().map_err(|e| invalid(e.to_string()))?;
        let mut iso = isometry(parent_from_child);
        iso.rotation = UnitQuaternion::new_normalize(iso.rotation.into_inner());
        let history = if is_static { 1 } else { self.history };
        let e = self.edges.entry(child.to_string()).or_insert_with(|| Edge { parent: parent.into(), is_static, samples: VecDeque::new() });
        if e.parent != parent || e.is_static != is_static {
            *e = Edge { parent: parent.into(), is_static, samples: VecDeque::new() };
        }
        if is_static {
            e.samples.clear();
        }
        let at = e.samples.partition_point(|(s, _)| *s <= stamp_ns);
        if at > 0 && e.samples[at - 1].0 == stamp_ns {
            e.samples[at - 1].1 = iso;
        } else {
            e.samples.insert(at, (stamp_ns, iso));
        }
        while e.samples.len() > history {
            e.samples.pop_front();
        }
        Ok(())
    }

    /// `target_from_frame` at `stamp_ns` (None: the latest samples). A dynamic edge is
    /// interpolated between the samples around the stamp; outside them, its nearest sample is
    /// used when it is within `tolerance_ns`.
    pub fn lookup(&self, target: &str, frame: &str, stamp_ns: Option<u64>, tolerance_ns: u64) -> Result<Pose3, TfError> {
        if target == frame {
            return Ok(Pose3::default());
        }
        // root_from_frame and root_from_target, both up to their roots; the same root joins them.
        let (fc, root_from_frame) = self.to_root(frame, stamp_ns, tolerance_ns)?;
        let (tc, root_from_target) = self.to_root(target, stamp_ns, tolerance_ns)?;
        if fc.last() != tc.last() {
            let known: Vec<&str> = {
                let mut k: Vec<&str> = self.edges.keys().map(|s| s.as_str()).chain(self.edges.values().map(|e| e.parent.as_str())).collect();
                k.sort_unstable();
                k.dedup();
                k
            };
            let missing = if tc.len() == 1 { target } else { fc.last().copied().unwrap_or(frame) };
            return Err(TfError::NoChain { target: target.into(), frame: frame.into(), missing: missing.into(), known: known.join(", ") });
        }
        Ok(pose(&(root_from_target.inverse() * root_from_frame)))
    }

    /// The frames from `from` up to its root, and `root_from_from`.
    fn to_root<'a>(&'a self, from: &'a str, stamp_ns: Option<u64>, tolerance_ns: u64) -> Result<(Vec<&'a str>, Isometry3<f64>), TfError> {
        let mut chain = vec![];
        let mut cur = from;
        let mut acc = Isometry3::identity();
        while let Some(e) = self.edges.get(cur) {
            if chain.len() > self.edges.len() {
                return Err(TfError::Loop(cur.into()));
            }
            chain.push(cur);
            acc = self.sample(e, cur, stamp_ns, tolerance_ns)? * acc;
            cur = &e.parent;
        }
        chain.push(cur);
        Ok((chain, acc))
    }

    /// The newest stamp at which the whole chain `target` -> `frame` is known (the oldest of
    /// its dynamic edges' newest samples; None: no dynamic edge, or no chain).
    pub fn latest_stamp(&self, target: &str, frame: &str) -> Option<u64> {
        let mut newest: Option<u64> = None;
        for start in [frame, target] {
            let mut cur = start;
            let mut n = 0;
            while let Some(e) = self.edges.get(cur) {
                n += 1;
                if n > self.edges.len() {
                    return None;
                }
                if !e.is_static {
                    let s = e.samples.back()?.0;
                    newest = Some(newest.map_or(s, |m| m.min(s)));
                }
                cur = &e.parent;
            }
        }
        newest
    }

    fn sample(&self, e: &Edge, child: &str, stamp_ns: Option<u64>, tolerance_ns: u64) -> Result<Isometry3<f64>, TfError> {
        let first = e.samples.front().ok_or_else(|| TfError::Invalid { parent: e.parent.clone(), child: child.into(), why: "no sample".into() })?;
        let last = e.samples.back().unwrap_or(first);
        let t = match stamp_ns {
            Some(t) if !e.is_static => t,
            _ => return Ok(last.1),
        };
        let stale = |gap: u64| TfError::Stale {
            parent: e.parent.clone(),
            child: child.into(),
            stamp_s: t as f64 * 1e-9,
            gap_s: gap as f64 * 1e-9,
            tolerance_s: tolerance_ns as f64 * 1e-9,
        };
        if t <= first.0 {
            return if first.0 - t <= tolerance_ns { Ok(first.1) } else { Err(stale(first.0 - t)) };
        }
        if t >= last.0 {
            return if t - last.0 <= tolerance_ns { Ok(last.1) } else { Err(stale(t - last.0)) };
        }
        let at = e.samples.partition_point(|(s, _)| *s <= t);
        let (t0, a) = e.samples[at - 1];
        let (t1, b) = e.samples[at];
        let f = (t - t0) as f64 / (t1 - t0) as f64;
        Ok(a.lerp_slerp(&b, f))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Pose3, b: &Pose3) -> bool {
        let d: f64 = a.position_m.iter().zip(b.position_m).map(|(x, y)| (x - y).abs()).sum();
        d < 1e-9 && rotation(a.orientation_xyzw).angle_to(&rotation(b.orientation_xyzw)) < 1e-9
    }

    #[test]
    fn chains_compose_and_dynamic_edges_interpolate_at_the_stamp() {
        let mut tf = TfBuffer::new(10);
        tf.insert("map", "odom", 0, &Pose3::planar(1.0, 0.0, 0.0, 0.0), true).expect("static");
        tf.insert("odom", "base_link", 1_000, &Pose3::planar(0.0, 0.0, 0.0, 0.0), false).expect("t0");
        tf.insert("odom", "base_link", 3_000, &Pose3::planar(2.0, 0.0, 0.0, 1.0), false).expect("t1");
        tf.insert("base_link", "camera", 0, &Pose3::planar(0.0, 0.0, 0.6, 0.0), true).expect("mount");
        let mid = tf.lookup("map", "camera", Some(2_000), 0).expect("halfway");
        assert!(close(&mid, &Pose3::planar(2.0, 0.0, 0.6, 0.5)), "{mid:?}");
        // Out of order samples land in order.
        tf.insert("odom", "base_link", 2_000, &Pose3::planar(5.0, 0.0, 0.0, 0.0), false).expect("late");
        assert!(close(&tf.lookup("map", "base_link", Some(2_000), 0).expect("exact"), &Pose3::planar(6.0, 0.0, 0.0, 0.0)));
        assert_eq!(tf.latest_stamp("map", "camera"), Some(3_000));
        // Inverse chains: the camera's view of the map.
        let cam_from_map = tf.lookup("camera", "map", None, 0).expect("inverse");
        assert!(close(&cam_from_map, &pose(&isometry(&tf.lookup("map", "camera", None, 0).expect("latest")).inverse())));
        // Beyond the history by more than the tolerance: refused, with the gap.
        let e = tf.lookup("map", "camera", Some(10_000), 5_000).expect_err("stale");
        assert!(matches!(e, TfError::Stale { .. }) && e.to_string().contains("\"odom\" -> \"base_link\""), "{e}");
        assert!(tf.lookup("map", "camera", Some(7_000), 5_000).is_ok());
    }

    #[test]
    fn frames_without_a_chain_and_bad_transforms_are_named() {
        let mut tf = TfBuffer::new(4);
        tf.insert("map", "base_link", 0, &Pose3::default(), false).expect("ok");
        let e = tf.lookup("map", "camera_optical", None, 0).expect_err("no chain").to_string();
        assert!(e.contains("camera_optical") && e.contains("base_link, map"), "{e}");
        let bad = Pose3 { orientation_xyzw: [0.0, 0.0, 0.0, 2.0], ..Pose3::default() };
        let e = tf.insert("map", "x", 0, &bad, false).expect_err("not unit").to_string();
        assert!(e.contains("\"map\" -> \"x\"") && e.contains("norm"), "{e}");
        assert!(tf.insert("map", "map", 0, &Pose3::default(), false).is_err());
        // History is bounded.
        for i in 0..10 {
            tf.insert("map", "base_link", i, &Pose3::planar(i as f64, 0.0, 0.0, 0.0), false).expect("ok");
        }
        assert!(tf.lookup("map", "base_link", Some(0), 0).is_err(), "the oldest samples are gone");
        // A loop is reported, not followed for ever.
        tf.insert("base_link", "a", 0, &Pose3::default(), true).expect("ok");
        tf.insert("a", "map", 0, &Pose3::default(), true).expect("ok");
        assert!(matches!(tf.lookup("a", "zzz", None, 0), Err(TfError::Loop(_)) | Err(TfError::NoChain { .. })));
        assert!(matches!(tf.lookup("map", "base_link", None, 0), Err(TfError::Loop(_))));
    }
}
