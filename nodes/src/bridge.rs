//! The zenoh bridge: forwards named topics from the local iceoryx2 stack to zenoh keys
//! `vnt/<stack>/<topic>` and, only for topics the manifest allows, from zenoh back in. It
//! can also publish a down-sampled depth preview for slow links.

use messages::{CameraIntrinsics, DepthFrameHeader};

/// Down-samples a depth frame by an integer factor (the minimum of each block, so that thin
/// obstacles survive) and rate-limits it.
pub struct Preview {
    pub factor: usize,
    pub min_period_ns: u64,
    last_ns: Option<u64>,
}

impl Preview {
    pub fn new(factor: usize, max_hz: f64) -> Self {
        Self { factor: factor.max(1), min_period_ns: if max_hz > 0.0 { (1e9 / max_hz) as u64 } else { 0 }, last_ns: None }
    }

    /// The preview of this frame, or `None` when the rate limit skips it.
    pub fn offer(&mut self, h: &DepthFrameHeader, depth_m: &[f32], now_ns: u64) -> Option<(DepthFrameHeader, Vec<f32>)> {
        if let Some(t) = self.last_ns {
            if now_ns.saturating_sub(t) < self.min_period_ns {
                return None;
            }
        }
        self.last_ns = Some(now_ns);
        let (w, hh) = (h.intrinsics.width as usize, h.intrinsics.height as usize);
        let f = self.factor;
        let (pw, ph) = (w / f, hh / f);
        let mut out = vec![0.0f32; pw * ph];
        for v in 0..ph {
            for u in 0..pw {
                let mut m = f32::INFINITY;
                for dv in 0..f {
                    for du in 0..f {
                        let d = depth_m[(v * f + dv) * w + u * f + du];
                        if d.is_finite() && d > 0.0 {
                            m = m.min(d);
                        }
                    }
                }
                out[v * pw + u] = if m.is_finite() { m } else { 0.0 };
            }
        }
        let k = h.intrinsics;
        let s = f as f64;
        let intrinsics = CameraIntrinsics { width: pw as u32, height: ph as u32, fx: k.fx / s, fy: k.fy / s, cx: k.cx / s, cy: k.cy / s };
        Some((DepthFrameHeader { intrinsics, ..*h }, out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn previews_keep_the_nearest_depth_and_respect_the_rate() {
        let mut p = Preview::new(2, 10.0);
        let h = DepthFrameHeader { intrinsics: CameraIntrinsics { width: 4, height: 2, fx: 2.0, fy: 2.0, cx: 2.0, cy: 1.0 }, ..Default::default() };
        let d = [5.0, 1.0, 0.0, 0.0, 3.0, 4.0, 0.0, f32::NAN];
        let (ph, pd) = p.offer(&h, &d, 0).expect("first frame");
        assert_eq!((ph.intrinsics.width, ph.intrinsics.height, ph.intrinsics.fx), (2, 1, 1.0));
        assert_eq!(pd, vec![1.0, 0.0]);
        ph.validate(&pd).expect("valid preview");
        assert!(p.offer(&h, &d, 50_000_000).is_none(), "10 Hz: 50 ms later is too early");
        assert!(p.offer(&h, &d, 100_000_000).is_some());
    }
}
