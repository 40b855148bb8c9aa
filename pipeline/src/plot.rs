//! Line charts as PNGs, drawn pixel by pixel (training curves, the report's Fig. 3): the
//! project needs lines on a white canvas, not a plotting stack.

use crate::{PipelineError, Result};
use std::path::Path;

/// One polyline: points (x, y) with y in [0, 1] (clamped), and its colour.
pub struct Series<'a> {
    pub points: &'a [(f64, f64)],
    pub rgb: [u8; 3],
}

/// Margins around the plot area, in pixels: room for the y labels on the left and the x
/// labels below.
const LEFT: u32 = 36;
const RIGHT: u32 = 24;
const TOP: u32 = 10;
const BOTTOM: u32 = 24;
/// Label glyphs are 3 x 5 bitmaps drawn at this scale, one glyph every `4 * SCALE` pixels.
const SCALE: u32 = 2;
const AXIS: [u8; 3] = [60, 60, 60];
const GRID: [u8; 3] = [228, 228, 228];

/// Draws `series` over x in [`x_min`, `x_max`] and y in [0, 1] on a `w` x `h` canvas, with
/// axes, light grid lines and labels at y = 0, 0.2, ..., 1 and at round x values, plus dashed
/// horizontal guides at the `levels` (y in [0, 1]); each point of a sparse series also gets
/// a dot, so that it stays readable.
pub fn line_chart(w: u32, h: u32, x_min: f64, x_max: f64, series: &[Series<'_>], levels: &[(f64, [u8; 3])], out: &Path) -> Result<()> {
    if w < LEFT + RIGHT + 10 || h < TOP + BOTTOM + 10 {
        return Err(PipelineError::ChartTooSmall { path: out.display().to_string(), w, h });
    }
    let mut img = sim::png::RgbImage::from_pixel(w, h, [255, 255, 255]);
    let span = (x_max - x_min).max(1e-9);
    let (pw, ph) = (w - LEFT - RIGHT, h - TOP - BOTTOM);
    let px = |x: f64, y: f64| -> (u32, u32) {
        let u = (((x - x_min) / span).clamp(0.0, 1.0) * pw as f64).round() as u32 + LEFT;
        let v = h - BOTTOM - (y.clamp(0.0, 1.0) * ph as f64).round() as u32;
        (u.min(w - 1), v.min(h - 1))
    };
    for k in 0..=5 {
        let y = k as f64 / 5.0;
        let (_, v) = px(x_min, y);
        for u in LEFT..=LEFT + pw {
            img.put_pixel(u, v, if k == 0 { AXIS } else { GRID });
        }
        let label = if k == 5 { "1".to_string() } else { format!("{y:.1}") };
        let lw = text_width(&label);
        draw_text(&mut img, LEFT - 4 - lw, v.saturating_sub(5 * SCALE / 2), &label);
    }
    let step = nice_step(span / 8.0);
    let decimals = (-step.log10().floor()).max(0.0) as usize;
    let mut x = (x_min / step).ceil() * step;
    while x <= x_max + step * 1e-6 {
        let (u, v) = px(x, 0.0);
        for dv in 1..=4 {
            img.put_pixel(u, (v + dv).min(h - 1), AXIS);
        }
        let label = format!("{x:.decimals$}");
        let lw = text_width(&label);
        draw_text(&mut img, u.saturating_sub(lw / 2).min(w.saturating_sub(lw)), v + 7, &label);
        x += step;
    }
    for v in TOP..=TOP + ph {
        img.put_pixel(LEFT, v, AXIS);
    }
    for &(y, rgb) in levels {
        let (_, v) = px(x_min, y);
        for u in (LEFT..=LEFT + pw).filter(|u| (u / 6) % 2 == 0) {
            img.put_pixel(u, v, rgb);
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
                    img.put_pixel((ui.round() as u32).min(w - 1), (vi.round() as u32).min(h - 1), s.rgb);
                }
            }
            if s.points.len() < 100 {
                for (du, dv) in [(0i64, 0i64), (1, 0), (0, 1), (1, 1), (-1, 0), (0, -1), (-1, -1), (1, -1), (-1, 1)] {
                    let (a, b) = (u as i64 + du, v as i64 + dv);
                    if a >= 0 && b >= 0 && (a as u32) < w && (b as u32) < h {
                        img.put_pixel(a as u32, b as u32, s.rgb);
                    }
                }
            }
            prev = Some((u, v));
        }
    }
    Ok(img.save(out)?)
}

/// The smallest of 1, 2 and 5 times a power of ten that is at least `raw`.
fn nice_step(raw: f64) -> f64 {
    let mag = 10f64.powf(raw.max(1e-12).log10().floor());
    [1.0, 2.0, 5.0, 10.0].into_iter().map(|m| m * mag).find(|&s| s >= raw * (1.0 - 1e-9)).unwrap_or(10.0 * mag)
}

/// Rows of the 3 x 5 glyphs (bit 2 is the left column) of the characters labels use.
fn glyph(c: char) -> Option<[u8; 5]> {
    Some(match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 2, 2, 2],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        _ => return None,
    })
}

fn text_width(s: &str) -> u32 {
    (s.chars().count() as u32 * 4).saturating_sub(1) * SCALE
}

/// Draws `s` with its top-left corner at (`x`, `y`); pixels off the canvas are skipped.
fn draw_text(img: &mut sim::png::RgbImage, x: u32, y: u32, s: &str) {
    let (w, h) = img.dimensions();
    for (i, c) in s.chars().enumerate() {
        let Some(rows) = glyph(c) else { continue };
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..3u32 {
                if bits & (4 >> col) == 0 {
                    continue;
                }
                for (du, dv) in (0..SCALE).flat_map(|a| (0..SCALE).map(move |b| (a, b))) {
                    let (u, v) = (x + (i as u32 * 4 + col) * SCALE + du, y + r as u32 * SCALE + dv);
                    if u < w && v < h {
                        img.put_pixel(u, v, AXIS);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chart_puts_its_points_axes_labels_and_guides_where_they_belong() {
        let dir = std::env::temp_dir().join(format!("vnt-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let png = dir.join("c.png");
        let pts = [(0.0, 0.0), (10.0, 1.0)];
        line_chart(200, 100, 0.0, 10.0, &[Series { points: &pts, rgb: [200, 0, 0] }], &[(0.5, [0, 0, 200])], &png).expect("drawn");
        let img = sim::png::RgbImage::open(&png).expect("png");
        assert_eq!(img.dimensions(), (200, 100));
        // The plot area spans u 36..=176 and v 76 (y = 0) ..= 10 (y = 1): the diagonal runs
        // from its bottom-left corner to its top-right and through its centre.
        assert_eq!(img.get_pixel(36, 76), [200, 0, 0]);
        assert_eq!(img.get_pixel(176, 10), [200, 0, 0]);
        assert_eq!(img.get_pixel(106, 43), [200, 0, 0], "the line passes the centre");
        // The guide at y = 0.5 is dashed, away from the line; the grid line at y = 0.8 is light.
        assert_eq!(img.get_pixel(84, 43), [0, 0, 200]);
        assert_eq!(img.get_pixel(150, 23), GRID);
        assert_eq!(img.get_pixel(90, 15), [255, 255, 255], "nothing between the grid lines");
        // Axes: the left one, the bottom one, and a tick under x = 4 (ticks every 2) with its
        // label "4" below it (the glyph's top-left pixel).
        assert_eq!(img.get_pixel(36, 60), AXIS);
        assert_eq!(img.get_pixel(150, 76), AXIS);
        assert_eq!(img.get_pixel(92, 79), AXIS);
        assert_eq!(img.get_pixel(93, 79), [255, 255, 255], "a tick is one pixel wide");
        assert_eq!(img.get_pixel(89, 83), AXIS);
        // The y label "0.6" left of its grid line at v = 36, starting with a "0".
        assert_eq!(img.get_pixel(10, 31), AXIS);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn ticks_fall_on_round_numbers() {
        assert_eq!(nice_step(1.25), 2.0);
        assert_eq!(nice_step(375.0), 500.0);
        assert_eq!(nice_step(1.0), 1.0);
        assert!((nice_step(0.3) - 0.5).abs() < 1e-12);
        assert_eq!(nice_step(1125.0), 2000.0);
    }

    #[test]
    fn a_canvas_too_small_for_the_plot_area_is_an_error_naming_the_file() {
        let err = line_chart(40, 30, 0.0, 1.0, &[], &[], Path::new("tiny.png")).expect_err("too small");
        assert!(err.to_string().contains("tiny.png"), "{err}");
    }
}
