//! The paper's depth camera, rendered by ray casting against the 2.5-D world.
//!
//! The camera is level (no pitch or roll), so all pixels of one image column share a
//! horizontal direction. Each column is one 2-D grid traversal (Amanatides & Woo) and the
//! pixels of the column are resolved from the bottom (floor, faces and tops of obstacles)
//! and from the top (ceiling) as the ray advances. The unresolved pixels of a column always
//! form one contiguous band, which makes a frame O(width x (cells crossed + height)).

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
}

impl DepthRenderer {
    pub fn new(config: CameraConfig) -> Self {
        let k = config.intrinsics;
        let col_x = (0..k.width).map(|u| k.ray(u as f64 + 0.5, 0.0).0).collect();
        let row_y = (0..k.height).map(|v| k.ray(0.0, v as f64 + 0.5).1).collect();
        Self { config, col_x, row_y }
    }

    /// Renders the view from planar pose (x, y, heading). `rng` adds sensor noise when the
    /// config asks for it.
    pub fn render(&self, world: &World, x: f64, y: f64, heading: f64, rng: Option<&mut Rng>) -> DepthImage {
        let k = self.config.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let mut depth = vec![0.0f32; w * h];
        let mut col = vec![0.0f32; h];
        for u in 0..w {
            self.render_column(world, x, y, heading, self.col_x[u], &mut col);
            for v in 0..h {
                depth[v * w + u] = col[v];
            }
        }
        let cfg = &self.config;
        if cfg.noise_sigma_per_m2 > 0.0 {
            if let Some(rng) = rng {
                for d in depth.iter_mut().filter(|d| **d > 0.0) {
                    let z = *d as f64;
                    *d = (z + cfg.noise_sigma_per_m2 * z * z * rng.normal()).max(0.0) as f32;
                }
            }
        }
        for d in depth.iter_mut() {
            let z = *d as f64;
            if z > cfg.max_range_m || z < cfg.min_range_m {
                *d = 0.0;
            }
        }
        DepthImage { width: k.width, height: k.height, depth_m: depth }
    }

    fn render_column(&self, world: &World, x: f64, y: f64, heading: f64, xc: f64, out: &mut [f32]) {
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
        let rows = &self.row_y;
        let (mut top, mut bot) = (0i64, out.len() as i64 - 1);
        let mut z_in = 0.0f64;
        let z_limit = self.config.max_range_m + 1.0;
        let hz = |v: usize, z: f64| cam_h - rows[v] * z;
        while top <= bot {
            let z_out = t_max_i.min(t_max_j);
            let hcell = match g.get(i, j) {
                Some(&hc) => hc as f64,
                None => f64::INFINITY,
            };
            let surface = hcell.min(ceil);
            // Bottom of the band: floor, obstacle tops and faces.
            while top <= bot {
                let v = bot as usize;
                let lo = hz(v, z_in).min(hz(v, z_out));
                if lo > surface {
                    break;
                }
                let z = if hz(v, z_in) <= surface { z_in } else { (cam_h - surface) / rows[v] };
                out[v] = z as f32;
                bot -= 1;
            }
            // Top of the band: the ceiling.
            while top <= bot {
                let v = top as usize;
                let hi = hz(v, z_in).max(hz(v, z_out));
                if hi < ceil {
                    break;
                }
                let z = if hz(v, z_in) >= ceil { z_in } else { (ceil - cam_h) / -rows[v] };
                out[v] = z as f32;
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
        for v in top.max(0)..=bot {
            out[v as usize] = 0.0;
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
        let mut cfg = CameraConfig::default();
        cfg.max_range_m = 2.0;
        let img = DepthRenderer::new(cfg.clone()).render(&world, 0.0, 0.0, 0.0, None);
        assert_eq!(img.at(136, 80), 0.0, "beyond max range is invalid");
        cfg.max_range_m = 10.0;
        cfg.noise_sigma_per_m2 = 0.01;
        let mut rng = Rng::new(3);
        let noisy = DepthRenderer::new(cfg).render(&world, 0.0, 0.0, 0.0, Some(&mut rng));
        let err = (noisy.at(136, 80) - 3.0).abs();
        assert!(err > 0.0 && err < 0.5);
    }
}
