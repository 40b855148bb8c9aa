//! DAgger (Ross et al., 2011): the states the planner itself reaches, labelled by the expert.
//!
//! Imitation from expert states alone leaves the planner blind where its own mistakes take
//! it. On the validation set four failures in five are time-outs: the robot turns in place
//! or pushes along a wall, states the expert never visits, so the planner never learnt what
//! to do there. This runs the current planner closed loop on training goals, keeps some of
//! the poses at which it was queried, and appends them with the expert's next H actions to
//! that goal's queries, so the next training leg sees them beside the expert's states.

use crate::bags::BagSet;
use crate::cache::FeatureCache;
use crate::eval::closed_loop::{policy_rollout, EvalOptions};
use crate::samples::{expert_actions, scan, Query, SampleSet};
use models::burn::prelude::Device;
use models::planner::VntPa;
use rayon::prelude::*;
use serde::Serialize;
use sim::rng::Rng;
use sim::{DistanceField, Pose2, ROBOT_RADIUS_M};

#[derive(Clone, Debug)]
pub struct DaggerConfig {
    /// Training goals to roll out from (drawn without replacement).
    pub goals: usize,
    /// Closed-loop runs per goal, each from one of the goal's query poses.
    pub starts_per_goal: usize,
    /// Query poses kept per run (drawn without replacement from the distinct ones).
    pub keep_per_rollout: usize,
    /// Starts nearer than this to the goal (geodesic, m) are skipped.
    pub min_start_geodesic_m: f64,
    pub seed: u64,
    /// Roll out under `models::decode::DecodeGuard`, as the planner is deployed, so the
    /// states kept are the ones the deployed planner reaches. Off by default: rounds 1-3
    /// were rolled out with plain greedy decoding (before the guard existed), and the
    /// README's commands rebuild the shipped sets.
    pub guard: bool,
}

impl Default for DaggerConfig {
    fn default() -> Self {
        Self { goals: 2000, starts_per_goal: 1, keep_per_rollout: 16, min_start_geodesic_m: 2.0, seed: 0, guard: false }
    }
}

/// What the rollouts found: the planner's closed-loop success on training goals is also the
/// train-side twin of the validation score (a gap between them is over-fitting).
#[derive(Clone, Debug, Default, Serialize)]
pub struct DaggerStats {
    pub rollouts: usize,
    pub successes: usize,
    pub timeouts: usize,
    pub added_queries: usize,
    pub goals_extended: usize,
}

/// Rolls the planner out on `cfg.goals` training goals and returns `samples` with the
/// relabelled poses appended to their goals' queries.
pub fn collect(
    model: &VntPa,
    samples: &SampleSet,
    bags: &BagSet,
    cache: &FeatureCache,
    cfg: &DaggerConfig,
    dev: &Device,
    progress: &(dyn Fn(usize) + Sync),
) -> (SampleSet, DaggerStats) {
    let mut rng = Rng::derive(cfg.seed, 0xDA66E5);
    let mut picks: Vec<usize> = (0..samples.goals.len()).collect();
    rng.shuffle(&mut picks);
    picks.truncate(cfg.goals);
    // Group by world so each world and its navigability grid are built once.
    let mut by_world: Vec<Vec<usize>> = vec![vec![]; bags.worlds as usize];
    for &g in &picks {
        by_world[bags.bags[samples.goals[g].bag].world_index as usize].push(g);
    }
    let done = std::sync::atomic::AtomicUsize::new(0);
    let h = samples.horizon;
    let opts = EvalOptions { guard: cfg.guard, ..Default::default() };
    let found: Vec<(usize, Vec<Query>, DaggerStats)> = by_world
        .par_iter()
        .enumerate()
        .filter(|(_, gs)| !gs.is_empty())
        .flat_map_iter(|(wi, gs)| {
            let world = bags.world(wi as u32);
            let nav = world.nav_grid(ROBOT_RADIUS_M);
            let mut out = vec![];
            for &g in gs {
                let gsample = &samples.goals[g];
                let goal = [gsample.goal[0] as f64, gsample.goal[1] as f64];
                let field = DistanceField::compute(&nav, (goal[0], goal[1]));
                let mut rng = Rng::derive(cfg.seed, g as u64 + 1);
                let mut stats = DaggerStats::default();
                let mut added = vec![];
                let starts: Vec<Pose2> = gsample
                    .queries
                    .iter()
                    .filter(|q| q.geodesic_m as f64 >= cfg.min_start_geodesic_m)
                    .map(|q| Pose2::new(q.pose[0] as f64, q.pose[1] as f64, q.pose[2] as f64))
                    .collect();
                for _ in 0..cfg.starts_per_goal.min(starts.len()) {
                    let start = starts[rng.below(starts.len())];
                    let r = policy_rollout(model, cache, gsample.bag, goal, &nav, start, &opts, None, &mut rng, dev);
                    let end = r.final_pose();
                    let success = r.called_stop && field.at(end.x, end.y) < sim::episodes::SUCCESS_RADIUS_M;
                    stats.rollouts += 1;
                    stats.successes += success as usize;
                    stats.timeouts += !r.called_stop as usize;
                    let mut poses = distinct(&r.queries);
                    rng.shuffle(&mut poses);
                    for p in poses.into_iter().take(cfg.keep_per_rollout) {
                        if let Some(q) = label(&nav, &field, p, h) {
                            added.push(q);
                        }
                    }
                }
                stats.added_queries = added.len();
                stats.goals_extended = !added.is_empty() as usize;
                out.push((g, added, stats));
                progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
            }
            out
        })
        .collect();
    let mut merged = samples.clone();
    let mut total = DaggerStats::default();
    for (g, queries, s) in found {
        merged.goals[g].queries.extend(queries);
        total.rollouts += s.rollouts;
        total.successes += s.successes;
        total.timeouts += s.timeouts;
        total.added_queries += s.added_queries;
        total.goals_extended += s.goals_extended;
    }
    (merged, total)
}

/// Poses that differ from every earlier one: a planner stuck in a loop revisits the same
/// few poses, and one copy of each teaches as much.
fn distinct(poses: &[Pose2]) -> Vec<Pose2> {
    let mut out: Vec<Pose2> = vec![];
    for &p in poses {
        if !out.iter().any(|o| o.dist(&p) < 0.05 && sim::robot::wrap_angle(o.heading - p.heading).abs() < 0.1) {
            out.push(p);
        }
    }
    out
}

/// The expert's next `h` actions from `p`, as a training query; `None` where the goal is
/// unreachable from `p`.
fn label(nav: &sim::NavGrid, field: &DistanceField, p: Pose2, h: usize) -> Option<Query> {
    let geo = field.at(p.x, p.y);
    if !geo.is_finite() {
        return None;
    }
    Some(Query { pose: [p.x as f32, p.y as f32, p.heading as f32], actions: expert_actions(nav, field, p, h), geodesic_m: geo as f32, scan_m: scan(nav, p) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distinct_drops_revisits_of_a_loop() {
        let a = Pose2::new(1.0, 1.0, 0.0);
        let b = Pose2::new(1.0, 1.0, 0.5);
        let c = Pose2::new(1.25, 1.0, 0.0);
        let loop_ = [a, b, a, b, a, c, a];
        let d = distinct(&loop_);
        assert_eq!(d.len(), 3);
        assert_eq!((d[0].heading, d[1].heading, d[2].x), (0.0, 0.5, 1.25));
    }
}
