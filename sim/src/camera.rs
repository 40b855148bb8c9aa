//! The paper's depth camera, rendered by ray casting against the 2.5-D world.
//!
//! The camera is level (no pitch or roll), so all pixels of one image column share a
//! horizontal direction. Each column is one 2-D grid traversal (Amanatides & Woo) and the
//! pixels of the column are resolved from the bottom (floor, faces and tops of obstacles)
//! and from the top (ceiling) as the ray advances. The unresolved pixels of a column always
//! form one contiguous band, which makes a frame O(width x (cells crossed + height)).
//! Open-floor and wall cells take shortcuts that give the exact per-row test's values bit
//! for bit (a test holds them to a reference that tests every row in every cell).

use crate::rng::Rng;
use crate::world::World;
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels; the ray of pixel (u, v) passes through its centre
/// `(u + 0.5, v + 0.5)`. Optical frame: z forward, x right, y down (REP 103 `_optical`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Square pixels, principal point at the image centre, given horizontal field of view.
    pub fn from_hfov(width: u32, height: u32, hfov_rad: f64) -> Self {
        let fx = width as f64 / 2.0 / (hfov_rad / 2.0).tan();
        Self { width, height, fx, fy: fx, cx: width as f64 / 2.0, cy: height as f64 / 2.0 }
    }

    pub fn hfov_rad(&self) -> f64 {
        2.0 * (self.width as f64 / 2.0 / self.fx).atan()
    }

    pub fn vfov_rad(&self) -> f64 {
        2.0 * (self.height as f64 / 2.0 / self.fy).atan()
    }

    /// Camera-frame ray (x right, y down, z = 1) of a pixel position.
    #[inline]
    pub fn ray(&self, u: f64, v: f64) -> (f64, f64) {
        ((u - self.cx) / self.fx, (v - self.cy) / self.fy)
    }
}

/// A depth camera's configuration.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CameraConfig {
    pub intrinsics: Intrinsics,
    /// Height of the optical centre above the floor (m).
    pub mount_height_m: f64,
    /// Depths beyond this are reported as 0 (invalid, REP 118).
    pub max_range_m: f64,
    /// Depths below this are reported as 0.
    pub min_range_m: f64,
    /// Axial noise `sigma = k * z^2` (structured-light style); 0 disables it.
    pub noise_sigma_per_m2: f64,
}

impl Default for CameraConfig {
    /// The paper's camera: 160 x 272 (h x w), 110 deg horizontal FOV, 0.6 m above the floor.
    fn default() -> Self {
        Self {
            intrinsics: Intrinsics::from_hfov(272, 160, 110f64.to_radians()),
            mount_height_m: 0.6,
            max_range_m: 10.0,
            min_range_m: 0.0,
            noise_sigma_per_m2: 0.0,
        }
    }
}

/// A metric depth image, row-major, `depth_m[v * width + u]` along the optical axis.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub depth_m: Vec<f32>,
}

impl DepthImage {
    #[inline]
    pub fn at(&self, u: u32, v: u32) -> f32 {
        self.depth_m[(v * self.width + u) as usize]
    }
}

/// Renders depth frames of one world; holds per-row and per-column ray tables.
pub struct DepthRenderer {
    pub config: CameraConfig,
    col_x: Vec<f64>,
    row_y: Vec<f64>,
    /// Depth at which each row's ray meets the floor (infinite for rows at or above the
    /// horizon): lets a column skip the exact test in open-floor cells it cannot pass.
    floor_z: Vec<f64>,
}

/// Margin of the conservative skip tests: a cell is skipped only when the exact test would
/// fail by far more than rounding, so the output is bit-identical to testing every cell.
const SKIP_MARGIN: f64 = 1.0 + 1e-9;

impl DepthRenderer {
    pub fn new(config: CameraConfig) -> Self {
        let k = config.intrinsics;
        let col_x = (0..k.width).map(|u| k.ray(u as f64 + 0.5, 0.0).0).collect();
        let row_y: Vec<f64> = (0..k.height).map(|v| k.ray(0.0, v as f64 + 0.5).1).collect();
        let floor_z = row_y.iter().map(|&r| if r > 0.0 { config.mount_height_m / r } else { f64::INFINITY }).collect();
        Self { config, col_x, row_y, floor_z }
    }

    /// Renders the view from planar pose (x, y, heading). `rng` adds sensor noise when the
    /// config asks for it.
    pub fn render(&self, world: &World, x: f64, y: f64, heading: f64, rng: Option<&mut Rng>) -> DepthImage {
        let k = self.config.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let cfg = &self.config;
        let noisy = cfg.noise_sigma_per_m2 > 0.0 && rng.is_some();
        // Without noise the range limits apply as pixels are written; with noise they apply
        // after it, to the noisy depth.
        let limits = if noisy { Limits { max: f64::INFINITY, min: f64::NEG_INFINITY } } else { Limits { max: cfg.max_range_m, min: cfg.min_range_m } };
        let (cam_h, ceil) = (cfg.mount_height_m, world.ceiling_m as f64);
        // Depth at which each row's ray meets the ceiling (0 = never skip the exact test).
        let ceil_z: Vec<f64> = self
            .row_y
            .iter()
            .map(|&r| {
                if ceil <= cam_h {
                    0.0
                } else if r < 0.0 {
                    (ceil - cam_h) / -r
                } else {
                    f64::INFINITY
                }
            })
            .collect();
        let floor_px: Vec<f32> = self.floor_z.iter().map(|&z| limits.keep(z as f32)).collect();
        let rows = Rows { y: &self.row_y, floor_z: &self.floor_z, floor_px: &floor_px, ceil_z: &ceil_z };
        let mut depth = vec![0.0f32; w * h];
        let mut col = vec![0.0f32; h];
        for u in 0..w {
            self.render_column(world, x, y, heading, self.col_x[u], &rows, &limits, &mut col);
            for (v, &z) in col.iter().enumerate() {
                depth[v * w + u] = z;
            }
        }
        if let (true, Some(rng)) = (noisy, rng) {
            for d in depth.iter_mut().filter(|d| **d > 0.0) {
                let z = *d as f64;
                *d = (z + cfg.noise_sigma_per_m2 * z * z * rng.normal()).max(0.0) as f32;
            }
            let limits = Limits { max: cfg.max_range_m, min: cfg.min_range_m };
            for d in depth.iter_mut() {
                *d = limits.keep(*d);
            }
        }
        DepthImage { width: k.width, height: k.height, depth_m: depth }
    }

    #[allow(clippy::too_many_arguments)]
    fn render_column(&self, world: &World, x: f64, y: f64, heading: f64, xc: f64, rows: &Rows, limits: &Limits, out: &mut [f32]) {
        let g = &world.height_m;
        let cam_h = self.config.mount_height_m;
        let ceil = world.ceiling_m as f64;
        let (c, s) = (heading.cos(), heading.sin());
        // Horizontal displacement per metre of depth: forward + xc * right, right = (s, -c).
        let dx = c + xc * s;
        let dy = s - xc * c;
        let res = g.resolution_m;
        let gx = (x - g.origin_m[0]) / res;
        let gy = (y - g.origin_m[1]) / res;
        let (mut i, mut j) = (gx.floor() as i64, gy.floor() as i64);
        let step_i: i64 = if dx > 0.0 { 1 } else { -1 };
        let step_j: i64 = if dy > 0.0 { 1 } else { -1 };
        // Depth z at which the ray crosses the next vertical / horizontal cell boundary.
        let t_delta_i = if dx.abs() < 1e-12 { f64::INFINITY } else { res / dx.abs() };
        let t_delta_j = if dy.abs() < 1e-12 { f64::INFINITY } else { res / dy.abs() };
        let mut t_max_i = if dx.abs() < 1e-12 {
            f64::INFINITY
        } else if dx > 0.0 {
            ((i + 1) as f64 - gx) * res / dx
        } else {
            (gx - i as f64) * res / -dx
        };
        let mut t_max_j = if dy.abs() < 1e-12 {
            f64::INFINITY
        } else if dy > 0.0 {
            ((j + 1) as f64 - gy) * res / dy
        } else {
            (gy - j as f64) * res / -dy
        };
        let n = out.len();
        let (ry, floor_z, floor_px, ceil_z) = (&rows.y[..n], &rows.floor_z[..n], &rows.floor_px[..n], &rows.ceil_z[..n]);
        // The band of unresolved rows is `top..bot`. Each cell resolves rows from the bottom
        // (floor, obstacle tops and faces) and from the top (ceiling). A row's ray height
        // `cam_h - r z` is monotone in z, so its lowest (highest) point in a cell is at the
        // exit or the entry depending on the sign of r. Rows still unresolved at a cell's
        // entry pass it above the floor and below the ceiling (else the cell before would
        // have resolved them), which gives the open-floor and wall cases their shortcuts;
        // every shortcut yields the exact test's value, bit for bit.
        let (mut top, mut bot) = (0usize, n);
        let mut z_in = 0.0f64;
        let z_limit = self.config.max_range_m + 1.0;
        while top < bot {
            let z_out = t_max_i.min(t_max_j);
            let hcell = match g.get(i, j) {
                Some(&hc) => hc as f64,
                None => f64::INFINITY,
            };
            if hcell == 0.0 {
                // Open floor: a row that reaches it here hits it at its floor depth.
                if z_out * SKIP_MARGIN >= floor_z[bot - 1] {
                    while top < bot {
                        let v = bot - 1;
                        if cam_h - ry[v] * z_out > 0.0 {
                            break;
                        }
                        out[v] = floor_px[v];
                        bot = v;
                    }
                }
            } else if hcell >= ceil {
                // A wall: every remaining row ends on its face, at the cell's entry.
                out[top..bot].fill(limits.keep(z_in as f32));
                bot = top;
                break;
            } else {
                // Furniture below the ceiling: its top and its faces.
                while top < bot {
                    let v = bot - 1;
                    let r = ry[v];
                    let h_in = cam_h - r * z_in;
                    let lo = if r > 0.0 { cam_h - r * z_out } else { h_in };
                    if lo > hcell {
                        break;
                    }
                    out[v] = limits.keep((if h_in <= hcell { z_in } else { (cam_h - hcell) / r }) as f32);
                    bot = v;
                }
            }
            // The ceiling, from the top row down.
            while top < bot && z_out * SKIP_MARGIN >= ceil_z[top] {
                let r = ry[top];
                let h_in = cam_h - r * z_in;
                let hi = if r < 0.0 { cam_h - r * z_out } else { h_in };
                if hi < ceil {
                    break;
                }
                out[top] = limits.keep((if h_in >= ceil { z_in } else { (ceil - cam_h) / -r }) as f32);
                top += 1;
            }
            if z_out > z_limit {
                break;
            }
            z_in = z_out;
            if t_max_i < t_max_j {
                i += step_i;
                t_max_i += t_delta_i;
            } else {
                j += step_j;
                t_max_j += t_delta_j;
            }
        }
        // Rows that met nothing within range.
        for d in &mut out[top..bot] {
            *d = 0.0;
        }
    }
}

/// Per-frame row tables of [`DepthRenderer::render_column`].
struct Rows<'a> {
    y: &'a [f64],
    floor_z: &'a [f64],
    /// `floor_z` as written pixels (range limits applied).
    floor_px: &'a [f32],
    ceil_z: &'a [f64],
}

/// The camera's valid depth range; depths outside it are written as 0 (invalid).
struct Limits {
    max: f64,
    min: f64,
}

impl Limits {
    #[inline]
    fn keep(&self, z: f32) -> f32 {
        let zf = z as f64;
        if zf > self.max || zf < self.min {
            0.0
        } else {
            z
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;

    /// A 10 m x 10 m room with a wall at x = 3 m.
    fn wall_world() -> World {
        let mut g = Grid::new(200, 200, 0.05, [-5.0, -5.0], 0.0f32);
        for j in 0..200 {
            for i in 0..200 {
                let (x, _) = g.center_of(i as i64, j as i64);
                if x >= 3.0 || i == 0 || j == 0 || i == 199 || j == 199 {
                    *g.at_mut(i, j) = 3.0;
                }
            }
        }
        World { name: "wall".into(), height_m: g, ceiling_m: 2.5 }
    }

    #[test]
    fn intrinsics_match_the_paper_camera() {
        let k = CameraConfig::default().intrinsics;
        assert_eq!((k.width, k.height), (272, 160));
        assert!((k.hfov_rad().to_degrees() - 110.0).abs() < 1e-9);
        assert!((k.fx - 136.0 / 55f64.to_radians().tan()).abs() < 1e-9);
        assert!((k.vfov_rad().to_degrees() - 2.0 * (80.0 / k.fy).atan().to_degrees()).abs() < 1e-9);
    }

    #[test]
    fn depth_of_a_known_wall_is_its_axial_distance() {
        let world = wall_world();
        let r = DepthRenderer::new(CameraConfig::default());
        let img = r.render(&world, 0.0, 0.0, 0.0, None);
        // Row 79/80 straddle the horizon: they hit the wall 3 m ahead at every column.
        for u in [0u32, 50, 135, 136, 200, 271] {
            for v in [70u32, 79, 80, 90] {
                assert!((img.at(u, v) - 3.0).abs() < 1e-4, "u={u} v={v}: {}", img.at(u, v));
            }
        }
        // The bottom row looks down at the floor: depth = h / tan(angle below horizon).
        let k = r.config.intrinsics;
        let yb = (159.5 - k.cy) / k.fy;
        assert!((img.at(136, 159) as f64 - 0.6 / yb).abs() < 1e-4);
        // The top row sees the ceiling 1.9 m above the camera.
        let yt = (0.5 - k.cy) / k.fy;
        assert!((img.at(136, 0) as f64 - 1.9 / -yt).abs() < 1e-4);
        // Facing away from the wall at 45 deg the axial depth is still bounded.
        let img2 = r.render(&world, 0.0, 0.0, std::f64::consts::FRAC_PI_4, None);
        // Central column at the horizon: horizontal range 3 / cos(45) along the axis.
        assert!((img2.at(136, 80) as f64 - 3.0 / 45f64.to_radians().cos()).abs() < 0.08);
    }

    #[test]
    fn low_obstacle_shows_its_top_below_the_camera() {
        let mut world = wall_world();
        // A 0.4 m high bed from x = 1 m to 2 m.
        for j in 0..200 {
            for i in 0..200 {
                let (x, y) = world.height_m.center_of(i, j);
                if (1.0..2.0).contains(&x) && y.abs() < 1.0 {
                    *world.height_m.at_mut(i as usize, j as usize) = 0.4;
                }
            }
        }
        let r = DepthRenderer::new(CameraConfig::default());
        let img = r.render(&world, 0.0, 0.0, 0.0, None);
        let k = r.config.intrinsics;
        // At the horizon the ray passes over the bed and hits the wall.
        assert!((img.at(136, 79) - 3.0).abs() < 1e-4);
        // A row looking slightly down meets the bed's front face at exactly 1 m...
        let v_face = (0..160).find(|&v| {
            let yc = (v as f64 + 0.5 - k.cy) / k.fy;
            yc > 0.0 && 0.6 - yc * 1.0 < 0.4 && 0.6 - yc * 1.0 > 0.0
        });
        let v_face = v_face.expect("a row sees the bed face");
        assert!((img.at(136, v_face as u32) - 1.0).abs() < 1e-4);
        // ...and a row whose ray drops to 0.4 m between 1 m and 2 m sees the top.
        let v_top = (0..160)
            .find(|&v| {
                let yc = (v as f64 + 0.5 - k.cy) / k.fy;
                yc > 0.0 && 0.2 / yc > 1.05 && 0.2 / yc < 1.95
            })
            .expect("a row sees the bed top");
        let yc = (v_top as f64 + 0.5 - k.cy) / k.fy;
        assert!((img.at(136, v_top as u32) as f64 - 0.2 / yc).abs() < 1e-4);
    }

    #[test]
    fn range_limits_and_noise() {
        let world = wall_world();
        let mut cfg = CameraConfig { max_range_m: 2.0, ..Default::default() };
        let img = DepthRenderer::new(cfg.clone()).render(&world, 0.0, 0.0, 0.0, None);
        assert_eq!(img.at(136, 80), 0.0, "beyond max range is invalid");
        cfg.max_range_m = 10.0;
        cfg.noise_sigma_per_m2 = 0.01;
        let mut rng = Rng::new(3);
        let noisy = DepthRenderer::new(cfg).render(&world, 0.0, 0.0, 0.0, Some(&mut rng));
        let err = (noisy.at(136, 80) - 3.0).abs();
        assert!(err > 0.0 && err < 0.5);
    }

    /// The renderer before its shortcuts: every row tested in every cell, range limits in a
    /// second pass. The shortcuts claim bit-identical output; this holds them to it.
    fn reference_render(r: &DepthRenderer, world: &World, x: f64, y: f64, heading: f64) -> Vec<f32> {
        let k = r.config.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let g = &world.height_m;
        let (cam_h, ceil) = (r.config.mount_height_m, world.ceiling_m as f64);
        let mut depth = vec![0.0f32; w * h];
        for u in 0..w {
            let (c, s) = (heading.cos(), heading.sin());
            let (dx, dy) = (c + r.col_x[u] * s, s - r.col_x[u] * c);
            let res = g.resolution_m;
            let (gx, gy) = ((x - g.origin_m[0]) / res, (y - g.origin_m[1]) / res);
            let (mut i, mut j) = (gx.floor() as i64, gy.floor() as i64);
            let (si, sj): (i64, i64) = (if dx > 0.0 { 1 } else { -1 }, if dy > 0.0 { 1 } else { -1 });
            let tdi = if dx.abs() < 1e-12 { f64::INFINITY } else { res / dx.abs() };
            let tdj = if dy.abs() < 1e-12 { f64::INFINITY } else { res / dy.abs() };
            let mut tmi = if dx.abs() < 1e-12 {
                f64::INFINITY
            } else if dx > 0.0 {
                ((i + 1) as f64 - gx) * res / dx
            } else {
                (gx - i as f64) * res / -dx
            };
            let mut tmj = if dy.abs() < 1e-12 {
                f64::INFINITY
            } else if dy > 0.0 {
                ((j + 1) as f64 - gy) * res / dy
            } else {
                (gy - j as f64) * res / -dy
            };
            let hz = |v: usize, z: f64| cam_h - r.row_y[v] * z;
            let mut col = vec![0.0f32; h];
            let (mut top, mut bot) = (0i64, h as i64 - 1);
            let mut z_in = 0.0;
            while top <= bot {
                let z_out = tmi.min(tmj);
                let surface = g.get(i, j).map_or(f64::INFINITY, |&hc| hc as f64).min(ceil);
                while top <= bot {
                    let v = bot as usize;
                    if hz(v, z_in).min(hz(v, z_out)) > surface {
                        break;
                    }
                    col[v] = (if hz(v, z_in) <= surface { z_in } else { (cam_h - surface) / r.row_y[v] }) as f32;
                    bot -= 1;
                }
                while top <= bot {
                    let v = top as usize;
                    if hz(v, z_in).max(hz(v, z_out)) < ceil {
                        break;
                    }
                    col[v] = (if hz(v, z_in) >= ceil { z_in } else { (ceil - cam_h) / -r.row_y[v] }) as f32;
                    top += 1;
                }
                if z_out > r.config.max_range_m + 1.0 {
                    break;
                }
                z_in = z_out;
                if tmi < tmj {
                    i += si;
                    tmi += tdi;
                } else {
                    j += sj;
                    tmj += tdj;
                }
            }
            for v in 0..h {
                depth[v * w + u] = col[v];
            }
        }
        for d in depth.iter_mut() {
            if (*d as f64) > r.config.max_range_m || (*d as f64) < r.config.min_range_m {
                *d = 0.0;
            }
        }
        depth
    }

    #[test]
    fn shortcuts_render_the_same_bits_as_testing_every_cell() {
        let mut worlds = vec![wall_world()];
        for k in 0..3 {
            worlds.push(crate::procgen::generate(crate::procgen::Split::Val, k, &Default::default()));
        }
        let mut rng = Rng::new(4);
        for (wi, world) in worlds.iter().enumerate() {
            for cfg in [CameraConfig::default(), CameraConfig { max_range_m: 3.5, min_range_m: 0.3, ..CameraConfig::default() }] {
                let r = DepthRenderer::new(cfg);
                let (w, h) = (world.height_m.width as f64 * world.height_m.resolution_m, world.height_m.height as f64 * world.height_m.resolution_m);
                let mut compared = 0;
                for _ in 0..40 {
                    let (x, y) = (world.height_m.origin_m[0] + rng.range(0.0, w), world.height_m.origin_m[1] + rng.range(0.0, h));
                    let heading = rng.range(-3.2, 3.2);
                    let fast = r.render(world, x, y, heading, None).depth_m;
                    let slow = reference_render(&r, world, x, y, heading);
                    for (p, (a, b)) in fast.iter().zip(&slow).enumerate() {
                        assert_eq!(a.to_bits(), b.to_bits(), "world {wi} pose ({x:.3}, {y:.3}, {heading:.3}) pixel {p}: {a} vs {b}");
                    }
                    compared += fast.iter().filter(|d| **d > 0.0).count();
                }
                assert!(compared > 100_000, "world {wi}: too few valid pixels compared ({compared})");
            }
        }
    }
}
