//! Navigation episodes, their sampling, and the paper's metrics.
//!
//! Sampling follows habitat-lab's PointNav generator and the paper: start and goal on the
//! same navigable component, geodesic distance in [1, 30] m, and near-straight episodes
//! (kappa < 1.1) kept only with probability 20 (kappa - 0.98)^2.

use crate::geodesic::DistanceField;
use crate::rng::Rng;
use crate::robot::Pose2;
use crate::world::NavGrid;
use serde::{Deserialize, Serialize};

/// The paper's success radius (m) and step limit.
pub const SUCCESS_RADIUS_M: f64 = 0.2;
/// The most by which the geodesic field that judges success overestimates the straight-line
/// distance within [`SUCCESS_RADIUS_M`] of the goal on open floor (bilinear interpolation of
/// fast-marching values; `geodesic` tests measure it). A planner that wants its STOP to count
/// stops this far inside the radius.
pub const SUCCESS_MARGIN_BOUND_M: f64 = 0.008;
/// Where a planner that knows its pose may STOP and count on success: the success radius less
/// the field's overestimate. A STOP from 0.193-0.2 m straight-line can be judged 0.200-0.207 m
/// away, a miss.
pub const STOP_RADIUS_M: f64 = SUCCESS_RADIUS_M - SUCCESS_MARGIN_BOUND_M;
pub const MAX_EPISODE_STEPS: usize = 500;

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Episode {
    pub id: String,
    pub world: String,
    /// Index of the exploration bag (of this world) that forms the spatial context.
    pub bag: usize,
    pub start: Pose2,
    pub goal: [f64; 2],
    pub geodesic_m: f64,
    pub euclidean_m: f64,
}

impl Episode {
    /// Detour ratio kappa = geodesic / straight-line distance.
    pub fn kappa(&self) -> f64 {
        self.geodesic_m / self.euclidean_m.max(1e-9)
    }
}

/// Keep-probability of the near-straight rejection.
pub fn keep_probability(kappa: f64) -> f64 {
    if kappa < 1.1 {
        (20.0 * (kappa - 0.98).powi(2)).clamp(0.0, 1.0)
    } else {
        1.0
    }
}

/// A random navigable point of component `comp`.
pub fn random_free_point(nav: &NavGrid, comp: u32, rng: &mut Rng) -> Option<(f64, f64)> {
    let cells: usize = nav.component_sizes.get(comp as usize).copied()?;
    if cells == 0 {
        return None;
    }
    for _ in 0..10_000 {
        let k = rng.below(nav.free.data.len());
        if nav.component.data[k] == comp {
            let (i, j) = ((k % nav.free.width) as i64, (k / nav.free.width) as i64);
            let (cx, cy) = nav.free.center_of(i, j);
            let r = nav.free.resolution_m;
            let p = (cx + rng.range(-0.5, 0.5) * r, cy + rng.range(-0.5, 0.5) * r);
            if nav.is_free(p.0, p.1) {
                return Some(p);
            }
        }
    }
    None
}

/// Samples a goal and a start on component `comp`; returns the episode and the goal's field.
pub fn sample_episode(nav: &NavGrid, comp: u32, rng: &mut Rng, min_geo: f64, max_geo: f64) -> Option<(Pose2, [f64; 2], f64, f64, DistanceField)> {
    for _ in 0..50 {
        let goal = random_free_point(nav, comp, rng)?;
        let field = DistanceField::compute(nav, goal);
        for _ in 0..40 {
            let s = random_free_point(nav, comp, rng)?;
            let geo = field.at(s.0, s.1);
            let euc = ((s.0 - goal.0).powi(2) + (s.1 - goal.1).powi(2)).sqrt();
            if !geo.is_finite() || geo < min_geo || geo > max_geo || euc < 1e-6 {
                continue;
            }
            if !rng.bool(keep_probability(geo / euc)) {
                continue;
            }
            let start = Pose2::new(s.0, s.1, rng.range(-std::f64::consts::PI, std::f64::consts::PI));
            return Some((start, [goal.0, goal.1], geo, euc, field));
        }
    }
    None
}

/// Outcome of one closed-loop episode.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct EpisodeResult {
    pub id: String,
    pub success: bool,
    pub spl: f64,
    pub path_length_m: f64,
    pub steps: usize,
    pub final_geodesic_m: f64,
    pub called_stop: bool,
    pub geodesic_m: f64,
    pub kappa: f64,
}

impl EpisodeResult {
    /// Success iff STOP was called within the success radius (geodesic) and the step limit;
    /// SPL = success * D / max(P, D).
    pub fn new(ep: &Episode, called_stop: bool, final_geodesic_m: f64, path_length_m: f64, steps: usize) -> Self {
        let success = called_stop && final_geodesic_m < SUCCESS_RADIUS_M && steps <= MAX_EPISODE_STEPS;
        let spl = if success { ep.geodesic_m / path_length_m.max(ep.geodesic_m) } else { 0.0 };
        Self { id: ep.id.clone(), success, spl, path_length_m, steps, final_geodesic_m, called_stop, geodesic_m: ep.geodesic_m, kappa: ep.kappa() }
    }
}

/// The groups of the paper's Table I.
pub const KAPPA_GROUPS: [(&str, f64, f64); 3] = [("kappa<1.2", 0.0, 1.2), ("kappa[1.2,1.5)", 1.2, 1.5), ("kappa>=1.5", 1.5, f64::INFINITY)];
pub const DIST_GROUPS: [(&str, f64, f64); 3] = [("d<10", 0.0, 10.0), ("d[10,15)", 10.0, 15.0), ("d>=15", 15.0, f64::INFINITY)];

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct GroupScore {
    pub group: String,
    pub episodes: usize,
    /// NaN for a group without episodes, which JSON writes as null.
    #[serde(deserialize_with = "null_as_nan")]
    pub sr: f64,
    #[serde(deserialize_with = "null_as_nan")]
    pub spl: f64,
}

fn null_as_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// SR and SPL (in %) overall and per group, in the paper's Table I order.
pub fn table(results: &[EpisodeResult]) -> Vec<GroupScore> {
    let mut out = vec![score("overall", results.iter().collect())];
    for (name, lo, hi) in KAPPA_GROUPS {
        out.push(score(name, results.iter().filter(|r| r.kappa >= lo && r.kappa < hi).collect()));
    }
    for (name, lo, hi) in DIST_GROUPS {
        out.push(score(name, results.iter().filter(|r| r.geodesic_m >= lo && r.geodesic_m < hi).collect()));
    }
    out
}

fn score(name: &str, rs: Vec<&EpisodeResult>) -> GroupScore {
    let n = rs.len();
    let (sr, spl) = if n == 0 {
        (f64::NAN, f64::NAN)
    } else {
        (100.0 * rs.iter().filter(|r| r.success).count() as f64 / n as f64, 100.0 * rs.iter().map(|r| r.spl).sum::<f64>() / n as f64)
    };
    GroupScore { group: name.into(), episodes: n, sr, spl }
}

/// The table as Markdown, columns as in the paper.
pub fn table_markdown(method: &str, t: &[GroupScore]) -> String {
    let mut s = String::from("| Method |");
    for g in t {
        s.push_str(&format!(" {} SR | {} SPL |", g.group, g.group));
    }
    s.push_str("\n|---|");
    for _ in t {
        s.push_str("---|---|");
    }
    s.push_str(&format!("\n| {method} |"));
    // A group with no episodes has no score: "-", not NaN.
    let cell = |v: f64| if v.is_finite() { format!("{v:.1}") } else { "-".into() };
    for g in t {
        s.push_str(&format!(" {} | {} |", cell(g.sr), cell(g.spl)));
    }
    s.push('\n');
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ep(geo: f64, euc: f64) -> Episode {
        Episode { id: "e".into(), world: "w".into(), bag: 0, start: Pose2::default(), goal: [0.0, 0.0], geodesic_m: geo, euclidean_m: euc }
    }

    #[test]
    fn success_and_spl_follow_the_paper() {
        let e = ep(10.0, 8.0);
        let r = EpisodeResult::new(&e, true, 0.1, 12.5, 100);
        assert!(r.success && (r.spl - 0.8).abs() < 1e-12);
        assert!(!EpisodeResult::new(&e, false, 0.1, 12.5, 100).success, "no STOP, no success");
        assert!(!EpisodeResult::new(&e, true, 0.25, 12.5, 100).success, "outside the radius");
        assert!(!EpisodeResult::new(&e, true, 0.1, 12.5, 501).success, "beyond T");
        assert_eq!(EpisodeResult::new(&e, true, 0.1, 9.0, 50).spl, 1.0, "P < D gives SPL 1");
        assert!((keep_probability(1.0) - 20.0 * 0.02f64.powi(2)).abs() < 1e-12);
        assert_eq!(keep_probability(1.3), 1.0);
        let t = table(&[r.clone(), EpisodeResult::new(&ep(16.0, 8.0), false, 3.0, 20.0, 500)]);
        assert_eq!(t[0].episodes, 2);
        assert_eq!(t[0].sr, 50.0);
        assert_eq!(t.iter().find(|g| g.group == "kappa>=1.5").map(|g| g.episodes), Some(1));
        assert_eq!(t.iter().find(|g| g.group == "d>=15").map(|g| g.sr), Some(0.0));
    }
}
