//! Floor-plan statistics that can be computed on a procedural world and on a real map alike,
//! to measure how far a generator is from real buildings.
//!
//! All of them are taken over the largest navigable component (the part of a map a robot
//! explores): its extent and area, the share of its bounding box it fills, the width of free
//! space along its medial ridge (corridors are ridges 1.2-3 m wide), the detour of sampled
//! shortest paths over straight lines, and how wall directions spread around the map's
//! dominant axis.

use crate::geodesic::DistanceField;
use crate::rng::Rng;
use crate::world::{World, ROBOT_RADIUS_M};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct MapStats {
    pub name: String,
    pub resolution_m: f64,
    /// Longer side of the component's bounding box (m).
    pub extent_m: f64,
    pub nav_area_m2: f64,
    /// Navigable area over the bounding box's area.
    pub free_fraction: f64,
    /// Free width (m, wall to wall) at the medial ridge: 10th, 50th and 90th percentile.
    pub width_p10_m: f64,
    pub width_p50_m: f64,
    pub width_p90_m: f64,
    /// Share of the ridge whose width is corridor-like (1.2-3 m).
    pub corridor_share: f64,
    /// Geodesic over Euclidean distance of random pairs at least 2 m apart: mean and 90th
    /// percentile.
    pub detour_mean: f64,
    pub detour_p90: f64,
    /// Wall directions relative to the dominant axis, folded to 0-45 degrees: the share in
    /// 0-5, 5-20 and 20-45 degrees.
    pub wall_angle_share: [f64; 3],
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// The statistics of one world (`pairs` path samples, drawn from `seed`).
pub fn map_stats(world: &World, pairs: usize, seed: u64) -> Option<MapStats> {
    let nav = world.nav_grid(ROBOT_RADIUS_M);
    let comp = nav.largest_component()?;
    let g = &nav.free;
    let (w, h) = (g.width, g.height);
    let res = g.resolution_m;
    let in_comp = |i: usize, j: usize| nav.component.data[j * w + i] == comp;
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    let mut cells = 0usize;
    let mut widths = Vec::new();
    for j in 1..h - 1 {
        for i in 1..w - 1 {
            if !in_comp(i, j) {
                continue;
            }
            cells += 1;
            (x0, y0, x1, y1) = (x0.min(i), y0.min(j), x1.max(i + 1), y1.max(j + 1));
            let c = *nav.clearance_m.at(i, j);
            let ridge = (-1i64..=1).all(|dj| (-1i64..=1).all(|di| *nav.clearance_m.at((i as i64 + di) as usize, (j as i64 + dj) as usize) <= c));
            if ridge {
                widths.push(2.0 * c as f64 + res);
            }
        }
    }
    let box_area = ((x1 - x0) * (y1 - y0)) as f64 * res * res;
    let nav_area = cells as f64 * res * res;
    let corridor = widths.iter().filter(|&&x| (1.2..=3.0).contains(&x)).count() as f64 / widths.len().max(1) as f64;

    // Detours: a few goals, many starts each.
    let mut rng = Rng::new(seed);
    let mut detours = Vec::new();
    let goals = pairs.div_ceil(20).max(1);
    for _ in 0..goals {
        let Some(goal) = crate::episodes::random_free_point(&nav, comp, &mut rng) else { break };
        let field = DistanceField::compute(&nav, goal);
        let (mut got, mut tries) = (0, 0);
        while got < 20 && tries < 200 {
            tries += 1;
            let Some(s) = crate::episodes::random_free_point(&nav, comp, &mut rng) else { break };
            let euc = ((s.0 - goal.0).powi(2) + (s.1 - goal.1).powi(2)).sqrt();
            let geo = field.at(s.0, s.1);
            if euc >= 2.0 && geo.is_finite() {
                detours.push(geo / euc);
                got += 1;
            }
        }
    }
    let detour_mean = detours.iter().sum::<f64>() / detours.len().max(1) as f64;
    let detour_p90 = percentile(&mut detours.clone(), 0.9);

    Some(MapStats {
        name: world.name.clone(),
        resolution_m: res,
        extent_m: ((x1 - x0).max(y1 - y0)) as f64 * res,
        nav_area_m2: nav_area,
        free_fraction: nav_area / box_area.max(1e-9),
        width_p10_m: percentile(&mut widths, 0.1),
        width_p50_m: percentile(&mut widths, 0.5),
        width_p90_m: percentile(&mut widths, 0.9),
        corridor_share: corridor,
        detour_mean,
        detour_p90,
        wall_angle_share: wall_angles(world),
    })
}

/// Shares of wall directions in 0-5, 5-20 and 20-45 degrees from the dominant axis: the
/// gradient of the obstacle indicator, box-blurred over 7 x 7 cells, at every wall cell that
/// touches floor.
fn wall_angles(world: &World) -> [f64; 3] {
    let g = &world.height_m;
    let (w, h) = (g.width, g.height);
    // Integral image of the obstacle indicator.
    let mut sum = vec![0u32; (w + 1) * (h + 1)];
    for j in 0..h {
        for i in 0..w {
            let o = (*g.at(i, j) > 0.0) as u32;
            sum[(j + 1) * (w + 1) + i + 1] = o + sum[j * (w + 1) + i + 1] + sum[(j + 1) * (w + 1) + i] - sum[j * (w + 1) + i];
        }
    }
    let r = 3usize;
    let boxed = |i: usize, j: usize| -> f64 {
        let (a, b, c, d) = (i.saturating_sub(r), j.saturating_sub(r), (i + r + 1).min(w), (j + r + 1).min(h));
        (sum[d * (w + 1) + c] + sum[b * (w + 1) + a] - sum[b * (w + 1) + c] - sum[d * (w + 1) + a]) as f64
    };
    let mut angles = Vec::new();
    let mut hist = [0f64; 90];
    for j in r + 1..h.saturating_sub(r + 1) {
        for i in r + 1..w.saturating_sub(r + 1) {
            if *g.at(i, j) <= 0.0 {
                continue;
            }
            let touches_floor = [(i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)].iter().any(|&(a, b)| *g.at(a, b) == 0.0);
            if !touches_floor {
                continue;
            }
            let gx = boxed(i + 1, j) - boxed(i - 1, j);
            let gy = boxed(i, j + 1) - boxed(i, j - 1);
            if gx * gx + gy * gy < 4.0 {
                continue;
            }
            let a = gy.atan2(gx).to_degrees().rem_euclid(90.0);
            hist[(a as usize).min(89)] += 1.0;
            angles.push(a);
        }
    }
    // Dominant axis: the 90-degree-periodic histogram's peak after a 5-degree smoothing.
    let smooth = |k: usize| (0..5).map(|t| hist[(k + 90 + t - 2) % 90]).sum::<f64>();
    let dom = (0..90).max_by(|&a, &b| smooth(a).total_cmp(&smooth(b))).unwrap_or(0) as f64 + 0.5;
    let mut share = [0f64; 3];
    for a in &angles {
        let d = (a - dom).rem_euclid(90.0);
        let d = d.min(90.0 - d);
        share[if d < 5.0 {
            0
        } else if d < 20.0 {
            1
        } else {
            2
        }] += 1.0;
    }
    let n = angles.len().max(1) as f64;
    share.map(|s| s / n)
}

/// Markdown table of a list of rows (a label and its statistics).
pub fn table_markdown(rows: &[(String, MapStats)]) -> String {
    let mut s = String::from(
        "| map | res (m) | extent (m) | nav area (m²) | free fraction | width p10 / p50 / p90 (m) | corridor share | detour mean / p90 | walls 0-5° / 5-20° / 20-45° |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for (label, m) in rows {
        s += &format!(
            "| {label} | {:.3} | {:.1} | {:.0} | {:.2} | {:.2} / {:.2} / {:.2} | {:.2} | {:.2} / {:.2} | {:.2} / {:.2} / {:.2} |\n",
            m.resolution_m,
            m.extent_m,
            m.nav_area_m2,
            m.free_fraction,
            m.width_p10_m,
            m.width_p50_m,
            m.width_p90_m,
            m.corridor_share,
            m.detour_mean,
            m.detour_p90,
            m.wall_angle_share[0],
            m.wall_angle_share[1],
            m.wall_angle_share[2]
        );
    }
    s
}

/// The mean of each statistic over several worlds (a generator's row).
pub fn mean(name: &str, all: &[MapStats]) -> Option<MapStats> {
    let n = all.len() as f64;
    if all.is_empty() {
        return None;
    }
    let m = |f: &dyn Fn(&MapStats) -> f64| all.iter().map(f).sum::<f64>() / n;
    Some(MapStats {
        name: name.to_string(),
        resolution_m: m(&|s| s.resolution_m),
        extent_m: m(&|s| s.extent_m),
        nav_area_m2: m(&|s| s.nav_area_m2),
        free_fraction: m(&|s| s.free_fraction),
        width_p10_m: m(&|s| s.width_p10_m),
        width_p50_m: m(&|s| s.width_p50_m),
        width_p90_m: m(&|s| s.width_p90_m),
        corridor_share: m(&|s| s.corridor_share),
        detour_mean: m(&|s| s.detour_mean),
        detour_p90: m(&|s| s.detour_p90),
        wall_angle_share: [0, 1, 2].map(|k| m(&|s| s.wall_angle_share[k])),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;

    /// A 2 m corridor 20 m long, ending in a 6 m square room.
    fn corridor_and_room(angle: f64) -> World {
        let res = 0.05;
        let mut g = Grid::new(600, 200, res, [0.0, 0.0], 2.5f32);
        for j in 90..130 {
            for i in 10..410 {
                *g.at_mut(i, j) = 0.0;
            }
        }
        for j in 50..170 {
            for i in 410..530 {
                *g.at_mut(i, j) = 0.0;
            }
        }
        let w = World { name: "t".into(), height_m: g, ceiling_m: 2.5 };
        if angle == 0.0 {
            w
        } else {
            crate::buildings::rotated(&w, angle)
        }
    }

    #[test]
    fn a_corridor_measures_as_one_and_rotation_moves_no_wall_off_axis() {
        let s = map_stats(&corridor_and_room(0.0), 100, 1).expect("stats");
        assert!((s.extent_m - 26.0).abs() < 1.0, "extent {}", s.extent_m);
        assert!((1.8..=2.2).contains(&s.width_p10_m), "corridor width {}", s.width_p10_m);
        assert!(s.corridor_share > 0.5, "corridor share {}", s.corridor_share);
        assert!(s.wall_angle_share[0] > 0.9, "walls {:?}", s.wall_angle_share);
        assert!(s.detour_mean >= 1.0 && s.detour_mean < 1.3, "detour {}", s.detour_mean);
        // Rotated by 30 degrees, the walls are still all on one axis (the dominant one).
        let r = map_stats(&corridor_and_room(30f64.to_radians()), 100, 1).expect("stats");
        assert!(r.wall_angle_share[0] > 0.7, "rotated walls {:?}", r.wall_angle_share);
        assert!((r.nav_area_m2 - s.nav_area_m2).abs() < 0.05 * s.nav_area_m2);
    }
}
