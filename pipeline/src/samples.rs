//! Training samples: for each bag, goals with several query poses each, labelled with the
//! expert's next H actions. One goal-aware context then serves all queries of its goal.
//!
//! Query poses are the starts of expert episodes (kappa-rejected as in the paper) and poses
//! along those episodes, so the planner sees the states the expert passes through. A share of
//! the along-path poses is perturbed off the path (position and a fresh random heading) and
//! relabelled by the expert from there (DART-style noise injection): closed loop, the planner
//! drifts off the expert's states, often facing a wall, and must know how to recover.

use crate::bags::BagSet;
use crate::{read_json, write_json, PipelineError, Result};
use serde::{Deserialize, Serialize};
use sim::episodes::{keep_probability, random_free_point};
use sim::expert::rollout;
use sim::{Action, DistanceField, Pose2};
use std::path::Path;

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Query {
    pub pose: [f32; 3],
    pub actions: Vec<u8>,
    /// Geodesic distance from `pose` to the goal (m); negative when unknown.
    #[serde(default = "unknown")]
    pub geodesic_m: f32,
    /// Free distance (m, clipped at `models::config::SCAN_RANGE_M`) along the scan rays
    /// around `pose`, from the true map: the target of the auxiliary scan loss. Empty in
    /// sample sets made before it existed.
    #[serde(default)]
    pub scan_m: Vec<f32>,
}

/// The virtual laser scan of `pose` on the navigation grid (robot-centre free space).
pub fn scan(nav: &sim::NavGrid, pose: Pose2) -> Vec<f32> {
    (0..models::config::SCAN_RAYS)
        .map(|k| {
            let theta = pose.heading + k as f64 * std::f64::consts::TAU / models::config::SCAN_RAYS as f64;
            nav.free_distance_m(pose.x, pose.y, theta, models::config::SCAN_RANGE_M as f64) as f32
        })
        .collect()
}

fn unknown() -> f32 {
    -1.0
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GoalSample {
    pub bag: usize,
    pub goal: [f32; 2],
    pub queries: Vec<Query>,
    /// Geodesic distance from each keyframe of the bag (in keyframe order) to the goal (m),
    /// negative where unreachable: the target of the auxiliary map loss.
    #[serde(default)]
    pub keyframe_geodesic_m: Vec<f32>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SampleSet {
    pub version: u32,
    pub horizon: usize,
    pub seed: u64,
    pub goals: Vec<GoalSample>,
}

impl SampleSet {
    pub fn load(path: &Path) -> Result<Self> {
        read_json(path)
    }
    pub fn save(&self, path: &Path) -> Result<()> {
        write_json(path, self)
    }
    pub fn queries(&self) -> usize {
        self.goals.iter().map(|g| g.queries.len()).sum()
    }

    /// Joins sample sets made over the same bag file (so `bag` indices agree). A goal that
    /// appears in more than one set (same bag, same goal point) is kept once, from the first
    /// set that has it: a DAgger set carries the plain samples of its goals plus the states it
    /// relabelled, and regenerating samples over a larger bag file from the same seed repeats
    /// the goals of the worlds it already had. Each set comes with the name errors give it
    /// (its file).
    pub fn merge(sets: Vec<(String, SampleSet)>) -> Result<(SampleSet, usize)> {
        let mut it = sets.into_iter();
        let Some((first_name, mut out)) = it.next() else {
            return Err(PipelineError::NothingToMerge);
        };
        let key = |g: &GoalSample| (g.bag, g.goal[0].to_bits(), g.goal[1].to_bits());
        let mut seen: std::collections::HashSet<_> = out.goals.iter().map(key).collect();
        let mut dropped = 0;
        for (name, set) in it {
            if set.horizon != out.horizon {
                return Err(PipelineError::Format { path: name, msg: format!("horizon {} differs from {}'s {}", set.horizon, first_name, out.horizon) });
            }
            for g in set.goals {
                if seen.insert(key(&g)) {
                    out.goals.push(g);
                } else {
                    dropped += 1;
                }
            }
        }
        Ok((out, dropped))
    }
}

pub struct SampleConfig {
    pub goals_per_bag: usize,
    pub starts_per_goal: usize,
    pub poses_per_start: usize,
    pub horizon: usize,
    /// Fraction of the along-path query poses moved off the path and relabelled.
    pub perturb_fraction: f64,
    /// Largest position offset of a perturbed pose, per axis (m).
    pub perturb_m: f64,
}

impl Default for SampleConfig {
    fn default() -> Self {
        Self { goals_per_bag: 12, starts_per_goal: 16, poses_per_start: 4, horizon: 8, perturb_fraction: 0.0, perturb_m: 0.5 }
    }
}

pub fn generate_samples(bags: &BagSet, cfg: &SampleConfig, seed: u64, progress: &(dyn Fn(usize) + Sync)) -> SampleSet {
    let done = std::sync::atomic::AtomicUsize::new(0);
    let goals: Vec<GoalSample> = bags.par_map_worlds(seed, |_world, nav, rng, ks| {
        let mut out = vec![];
        for &k in ks {
            let p0 = bags.bags[k].pose(0);
            let Some(comp) = nav.component_at(p0.x, p0.y) else { continue };
            for _ in 0..cfg.goals_per_bag {
                let Some(g) = random_free_point(nav, comp, rng) else { continue };
                let field = DistanceField::compute(nav, g);
                let mut queries = vec![];
                let mut tries = 0;
                while queries.len() < cfg.starts_per_goal * cfg.poses_per_start && tries < 40 * cfg.starts_per_goal {
                    tries += 1;
                    let Some(s) = random_free_point(nav, comp, rng) else { break };
                    let geo = field.at(s.0, s.1);
                    let euc = ((s.0 - g.0).powi(2) + (s.1 - g.1).powi(2)).sqrt();
                    if !geo.is_finite() || !(1.0..=30.0).contains(&geo) || !rng.bool(keep_probability(geo / euc)) {
                        continue;
                    }
                    let start = Pose2::new(s.0, s.1, rng.range(-std::f64::consts::PI, std::f64::consts::PI));
                    let r = rollout(nav, &field, start, 500);
                    if !r.stopped {
                        continue;
                    }
                    for j in 0..cfg.poses_per_start {
                        // The start itself, then random points along the expert's path.
                        let t = if j == 0 { 0 } else { rng.below(r.actions.len()) };
                        let p = r.poses[t.min(r.poses.len() - 1)];
                        let perturbed = (j > 0 && rng.bool(cfg.perturb_fraction)).then(|| perturb(nav, &field, comp, p, cfg, rng)).flatten();
                        let (p, actions) = match perturbed {
                            Some(x) => x,
                            None => (p, chunk(&r.actions, t, cfg.horizon)),
                        };
                        let geo = field.at(p.x, p.y);
                        let geodesic_m = if geo.is_finite() { geo as f32 } else { -1.0 };
                        let scan_m = scan(nav, p);
                        queries.push(Query { pose: [p.x as f32, p.y as f32, p.heading as f32], actions, geodesic_m, scan_m });
                    }
                }
                if !queries.is_empty() {
                    let bag = &bags.bags[k];
                    let keyframe_geodesic_m = bag
                        .keyframes
                        .iter()
                        .map(|&i| {
                            let p = bag.pose(i);
                            let d = field.at(p.x, p.y);
                            if d.is_finite() {
                                d as f32
                            } else {
                                -1.0
                            }
                        })
                        .collect();
                    out.push(GoalSample { bag: k, goal: [g.0 as f32, g.1 as f32], queries, keyframe_geodesic_m });
                }
            }
        }
        progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
        out
    });
    SampleSet { version: 2, horizon: cfg.horizon, seed, goals }
}

/// The `h` actions of `actions` from index `from`, padded with STOP after its end: a
/// training label.
fn chunk(actions: &[Action], from: usize, h: usize) -> Vec<u8> {
    (0..h).map(|l| actions.get(from + l).copied().unwrap_or(Action::Stop) as u8).collect()
}

/// The expert's next `h` actions from `p` (STOP-padded).
pub(crate) fn expert_actions(nav: &sim::NavGrid, field: &DistanceField, p: Pose2, h: usize) -> Vec<u8> {
    chunk(&rollout(nav, field, p, h).actions, 0, h)
}

/// A pose near `p` (same navigable component, random heading) and the expert's next H
/// actions from it; `None` when no such pose was found in a few tries.
fn perturb(nav: &sim::NavGrid, field: &DistanceField, comp: u32, p: Pose2, cfg: &SampleConfig, rng: &mut sim::rng::Rng) -> Option<(Pose2, Vec<u8>)> {
    for _ in 0..8 {
        let (x, y) = (p.x + rng.range(-cfg.perturb_m, cfg.perturb_m), p.y + rng.range(-cfg.perturb_m, cfg.perturb_m));
        if !nav.is_free(x, y) || nav.component_at(x, y) != Some(comp) || !field.at(x, y).is_finite() {
            continue;
        }
        let q = Pose2::new(x, y, rng.range(-std::f64::consts::PI, std::f64::consts::PI));
        return Some((q, expert_actions(nav, field, q, cfg.horizon)));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn goal(bag: usize, x: f32, n: usize) -> GoalSample {
        let q = Query { pose: [0.0, 0.0, 0.0], actions: vec![1; 8], geodesic_m: 1.0, scan_m: vec![] };
        GoalSample { bag, goal: [x, 1.0], queries: vec![q; n], keyframe_geodesic_m: vec![] }
    }

    fn set(horizon: usize, goals: Vec<GoalSample>) -> SampleSet {
        SampleSet { version: 2, horizon, seed: 0, goals }
    }

    #[test]
    fn merge_keeps_the_first_copy_of_a_repeated_goal_and_every_new_one() {
        let dagger = set(8, vec![goal(0, 1.0, 5), goal(1, 2.0, 7)]);
        let bigger = set(8, vec![goal(0, 1.0, 3), goal(1, 2.0, 3), goal(2, 3.0, 3), goal(0, 4.0, 3)]);
        let (m, dropped) = SampleSet::merge(vec![("a".into(), dagger), ("b".into(), bigger)]).unwrap();
        assert_eq!(dropped, 2);
        let got: Vec<(usize, f32, usize)> = m.goals.iter().map(|g| (g.bag, g.goal[0], g.queries.len())).collect();
        assert_eq!(got, vec![(0, 1.0, 5), (1, 2.0, 7), (2, 3.0, 3), (0, 4.0, 3)]);
    }

    #[test]
    fn merge_refuses_sets_with_different_horizons_and_names_the_file() {
        let err = SampleSet::merge(vec![("a.json".into(), set(8, vec![])), ("b.json".into(), set(4, vec![goal(0, 1.0, 1)]))]).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("b.json") && msg.contains("horizon 4"), "{msg}");
        assert!(SampleSet::merge(vec![]).is_err());
    }
}
