//! Line charts as PNGs, drawn pixel by pixel (training curves, the report's Fig. 3): the
//! project needs lines on a white canvas, not a plotting stack.

use crate::{PipelineError, Result};
use std::path::Path;

/// One polyline: points (x, y) with y in [0, 1] (clamped), and its colour.
pub struct Series<'a> {
    pub points: &'a [(f64, f64)],
    pub rgb: [u8; 3],
}

/// Draws `series` over x in [`x_min`, `x_max`] and y in [0, 1] on a `w` x `h` canvas with a
/// 10-pixel margin, plus dashed horizontal guides at the `levels` (y in [0, 1]); each point
/// also gets a 2-pixel dot, so that a sparse series stays readable.
pub fn line_chart(w: u32, h: u32, x_min: f64, x_max: f64, series: &[Series<'_>], levels: &[(f64, [u8; 3])], out: &Path) -> Result<()> {
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let span = (x_max - x_min).max(1e-9);
    let px = |x: f64, y: f64| -> (u32, u32) {
        let u = (((x - x_min) / span).clamp(0.0, 1.0) * (w - 20) as f64) as u32 + 10;
        let v = h - 10 - (y.clamp(0.0, 1.0) * (h - 20) as f64) as u32;
        (u.min(w - 1), v.min(h - 1))
    };
    for &(y, rgb) in levels {
        let (_, v) = px(x_min, y);
        for u in (10..w - 10).filter(|u| (u / 6) % 2 == 0) {
            img.put_pixel(u, v, image::Rgb(rgb));
        }
    }
    for s in series {
        let mut prev: Option<(u32, u32)> = None;
        for &(x, y) in s.points {
            let (u, v) = px(x, y);
            if let Some((pu, pv)) = prev {
                let n = pu.abs_diff(u).max(pv.abs_diff(v)).max(1);
                for t in 0..=n {
                    let ui = pu as f64 + (u as f64 - pu as f64) * t as f64 / n as f64;
                    let vi = pv as f64 + (v as f64 - pv as f64) * t as f64 / n as f64;
                    img.put_pixel((ui as u32).min(w - 1), (vi as u32).min(h - 1), image::Rgb(s.rgb));
                }
            }
            if s.points.len() < 100 {
                for (du, dv) in [(0i64, 0i64), (1, 0), (0, 1), (1, 1), (-1, 0), (0, -1), (-1, -1), (1, -1), (-1, 1)] {
                    let (a, b) = (u as i64 + du, v as i64 + dv);
                    if a >= 0 && b >= 0 && (a as u32) < w && (b as u32) < h {
                        img.put_pixel(a as u32, b as u32, image::Rgb(s.rgb));
                    }
                }
            }
            prev = Some((u, v));
        }
    }
    img.save(out).map_err(|e| PipelineError::Format { path: out.display().to_string(), msg: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chart_puts_its_points_and_guides_where_they_belong() {
        let dir = std::env::temp_dir().join(format!("vnt-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let png = dir.join("c.png");
        let pts = [(0.0, 0.0), (10.0, 1.0)];
        line_chart(120, 60, 0.0, 10.0, &[Series { points: &pts, rgb: [200, 0, 0] }], &[(0.5, [0, 0, 200])], &png).expect("drawn");
        let img = image::open(&png).expect("png").to_rgb8();
        assert_eq!(img.dimensions(), (120, 60));
        // The diagonal runs from the bottom-left corner of the plot area to its top-right.
        assert_eq!(img.get_pixel(10, 50).0, [200, 0, 0]);
        assert_eq!(img.get_pixel(110, 10).0, [200, 0, 0]);
        assert_eq!(img.get_pixel(60, 30).0, [200, 0, 0], "the line passes the centre");
        // The guide at y = 0.5 is dashed, away from the line; nothing is drawn elsewhere.
        assert_eq!(img.get_pixel(84, 30).0, [0, 0, 200]);
        assert_eq!(img.get_pixel(90, 15).0, [255, 255, 255]);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
