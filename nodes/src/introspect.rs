//! What `vnt topic echo|hz` compute from the messages they receive: a message as JSON, and
//! the arrival rate over a sliding window (what `ros2 topic hz` prints).

use serde_json::{json, Value};
use std::collections::VecDeque;

/// A message as one JSON object: every header field, and its payload summarised (length,
/// finite values, their range) unless `full`, which lists every value (non-finite as null).
pub fn message_json<T: serde::Serialize>(header: &T, payload: &[f32], full: bool) -> Value {
    let mut v = serde_json::to_value(header).unwrap_or_else(|e| json!({"error": e.to_string()}));
    if payload.is_empty() {
        return v;
    }
    let body = if full {
        json!(payload.iter().map(|x| if x.is_finite() { json!(x) } else { Value::Null }).collect::<Vec<_>>())
    } else {
        let finite: Vec<f32> = payload.iter().copied().filter(|x| x.is_finite()).collect();
        let (lo, hi) = finite.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
        let mean = finite.iter().map(|&x| x as f64).sum::<f64>() / finite.len().max(1) as f64;
        if finite.is_empty() {
            json!({"len": payload.len(), "finite": 0})
        } else {
            json!({"len": payload.len(), "finite": finite.len(), "min": lo, "max": hi, "mean": mean})
        }
    };
    if let Value::Object(m) = &mut v {
        m.insert("payload".into(), body);
    }
    v
}

/// Arrival times of the last `window` messages of a topic.
#[derive(Clone, Debug)]
pub struct RateMeter {
    window: usize,
    arrivals_s: VecDeque<f64>,
    /// Messages seen in all.
    pub count: u64,
}

/// The rate over a meter's window, and the spread of the periods between messages.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Rate {
    pub hz: f64,
    pub min_period_s: f64,
    pub max_period_s: f64,
    pub std_period_s: f64,
    /// Periods the statistics are over.
    pub periods: usize,
}

impl RateMeter {
    pub fn new(window: usize) -> Self {
        Self { window: window.max(2), arrivals_s: VecDeque::new(), count: 0 }
    }

    /// A message arrived at `t_s` (seconds on a monotonic clock).
    pub fn see(&mut self, t_s: f64) {
        self.count += 1;
        self.arrivals_s.push_back(t_s);
        while self.arrivals_s.len() > self.window {
            self.arrivals_s.pop_front();
        }
    }

    /// `None` until two messages have arrived.
    pub fn rate(&self) -> Option<Rate> {
        let periods: Vec<f64> = self.arrivals_s.iter().zip(self.arrivals_s.iter().skip(1)).map(|(a, b)| b - a).collect();
        if periods.is_empty() {
            return None;
        }
        let mean = periods.iter().sum::<f64>() / periods.len() as f64;
        let var = periods.iter().map(|p| (p - mean) * (p - mean)).sum::<f64>() / periods.len() as f64;
        Some(Rate {
            hz: if mean > 0.0 { 1.0 / mean } else { f64::INFINITY },
            min_period_s: periods.iter().copied().fold(f64::INFINITY, f64::min),
            max_period_s: periods.iter().copied().fold(0.0, f64::max),
            std_period_s: var.sqrt(),
            periods: periods.len(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rate_is_over_the_window_and_its_spread_is_the_periods() {
        let mut m = RateMeter::new(5);
        assert!(m.rate().is_none());
        m.see(0.0);
        assert!(m.rate().is_none());
        // 10 Hz, then the window forgets it: 4 Hz with periods 0.25 s.
        for i in 1..=4 {
            m.see(i as f64 * 0.1);
        }
        let r = m.rate().expect("rate");
        assert!((r.hz - 10.0).abs() < 1e-9 && r.periods == 4 && r.std_period_s < 1e-9, "{r:?}");
        for i in 1..=4 {
            m.see(0.4 + i as f64 * 0.25);
        }
        let r = m.rate().expect("rate");
        assert!((r.hz - 4.0).abs() < 1e-9, "{r:?}");
        assert_eq!(m.count, 9);
        // One long gap shows in the spread and the maximum.
        m.see(1.4 + 1.0);
        let r = m.rate().expect("rate");
        assert!((r.max_period_s - 1.0).abs() < 1e-9 && (r.min_period_s - 0.25).abs() < 1e-9 && r.std_period_s > 0.3, "{r:?}");
    }

    #[test]
    fn a_message_prints_every_header_field_and_a_summary_of_its_payload() {
        let h = messages::DepthFrameHeader {
            header: messages::Header { seq: 7, stamp_ns: 11, frame_id: messages::Name32::new("camera_optical") },
            intrinsics: messages::CameraIntrinsics { width: 2, height: 2, fx: 1.0, fy: 1.0, cx: 1.0, cy: 1.0 },
            world_from_camera: messages::Pose3::planar(1.0, 2.0, 0.5, 0.0),
        };
        let v = message_json(&h, &[1.0, f32::NAN, 3.0, 0.5], false);
        assert_eq!(v["header"]["seq"], 7);
        assert_eq!(v["header"]["frame_id"], "camera_optical");
        assert_eq!(v["world_from_camera"]["position_m"][1], 2.0);
        assert_eq!(v["payload"], json!({"len": 4, "finite": 3, "min": 0.5, "max": 3.0, "mean": 1.5}));
        let full = message_json(&h, &[1.0, f32::NAN], true);
        assert_eq!(full["payload"], json!([1.0, null]));
        let pose = messages::RobotPose { command_stamp_ns: 5, ..Default::default() };
        let v = message_json(&pose, &[], false);
        assert_eq!(v["command_stamp_ns"], 5);
        assert!(v.get("payload").is_none());
    }
}
