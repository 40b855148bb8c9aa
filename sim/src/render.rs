//! Pictures people look at before they trust numbers: top-down maps and depth frames.

use crate::camera::DepthImage;
use crate::png::RgbImage;
use crate::robot::Pose2;
use crate::world::{NavGrid, World};

/// What to draw on a top-down view.
#[derive(Default)]
pub struct Overlay<'a> {
    pub exploration: Option<&'a [Pose2]>,
    pub keyframes: Option<&'a [Pose2]>,
    /// (path, colour) pairs: expert path, planner path...
    pub paths: Vec<(&'a [Pose2], [u8; 3])>,
    pub start: Option<Pose2>,
    pub goal: Option<[f64; 2]>,
}

/// Top-down view: walls dark, furniture by height, navigable space white.
pub fn top_down(world: &World, nav: &NavGrid, ov: &Overlay, scale: u32) -> RgbImage {
    let g = &world.height_m;
    let (w, h) = (g.width as u32 * scale, g.height as u32 * scale);
    let mut img = RgbImage::new(w, h);
    for j in 0..g.height {
        for i in 0..g.width {
            let hh = *g.at(i, j);
            let c = if hh >= world.ceiling_m {
                [40, 40, 48]
            } else if hh > 0.6 {
                [120, 90, 70]
            } else if hh > 0.0 {
                [200, 170, 120]
            } else if *nav.free.at(i, j) {
                [250, 250, 250]
            } else {
                [190, 190, 195]
            };
            for dy in 0..scale {
                for dx in 0..scale {
                    img.put_pixel(i as u32 * scale + dx, h - 1 - (j as u32 * scale + dy), c);
                }
            }
        }
    }
    let to_px = |x: f64, y: f64| -> (f64, f64) {
        let px = (x - g.origin_m[0]) / g.resolution_m * scale as f64;
        let py = h as f64 - (y - g.origin_m[1]) / g.resolution_m * scale as f64;
        (px, py)
    };
    let dot = |img: &mut RgbImage, x: f64, y: f64, r: f64, c: [u8; 3]| {
        let (px, py) = to_px(x, y);
        let ri = r.ceil() as i64;
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                if (dx * dx + dy * dy) as f64 <= r * r {
                    let (qx, qy) = (px as i64 + dx, py as i64 + dy);
                    if qx >= 0 && qy >= 0 && (qx as u32) < w && (qy as u32) < h {
                        img.put_pixel(qx as u32, qy as u32, c);
                    }
                }
            }
        }
    };
    let line = |img: &mut RgbImage, a: &Pose2, b: &Pose2, c: [u8; 3]| {
        let (ax, ay) = to_px(a.x, a.y);
        let (bx, by) = to_px(b.x, b.y);
        let n = ((bx - ax).abs().max((by - ay).abs()).ceil() as usize).max(1);
        for t in 0..=n {
            let f = t as f64 / n as f64;
            let (qx, qy) = (ax + f * (bx - ax), ay + f * (by - ay));
            if qx >= 0.0 && qy >= 0.0 && (qx as u32) < w && (qy as u32) < h {
                img.put_pixel(qx as u32, qy as u32, c);
            }
        }
    };
    if let Some(ex) = ov.exploration {
        for p in ex.windows(2) {
            line(&mut img, &p[0], &p[1], [150, 200, 150]);
        }
    }
    if let Some(kf) = ov.keyframes {
        for p in kf {
            dot(&mut img, p.x, p.y, 1.5 * scale as f64, [40, 90, 220]);
        }
    }
    for (path, c) in &ov.paths {
        for p in path.windows(2) {
            line(&mut img, &p[0], &p[1], *c);
        }
    }
    if let Some(s) = ov.start {
        dot(&mut img, s.x, s.y, 3.0 * scale as f64, [20, 160, 60]);
    }
    if let Some(gl) = ov.goal {
        dot(&mut img, gl[0], gl[1], 3.0 * scale as f64, [220, 40, 40]);
    }
    img
}

/// A depth frame as a false-colour image (near = bright, invalid = black).
pub fn depth_png(depth: &DepthImage, max_m: f32) -> RgbImage {
    let mut img = RgbImage::new(depth.width, depth.height);
    for v in 0..depth.height {
        for u in 0..depth.width {
            let d = depth.at(u, v);
            let c = if d <= 0.0 || !d.is_finite() {
                [0, 0, 0]
            } else {
                let t = (1.0 - (d / max_m).clamp(0.0, 1.0)).powf(1.5);
                [(255.0 * t) as u8, (200.0 * t + 30.0 * (1.0 - t)) as u8, (80.0 + 120.0 * (1.0 - t)) as u8]
            };
            img.put_pixel(u, v, c);
        }
    }
    img
}
