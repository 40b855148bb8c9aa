//! The episode controller: runs PointNav episodes against the stack. It resets the robot to
//! the start, asks the planner for a chunk at the goal, executes the first h actions one by
//! one (each confirmed by a new robot pose), and repeats until STOP or T = 500 steps, exactly
//! as `vnt eval` does in process. Scoring uses the simulator's geodesic distance (the
//! controller is the benchmark harness, not part of a real robot).

use sim::{DistanceField, Episode, EpisodeResult, NavGrid, Pose2};

/// What a controller finished before it restarted: each episode's result and path, in
/// episode order.
pub type Finished = (Vec<EpisodeResult>, Vec<Vec<[f64; 3]>>);

/// Reads a results file (`--results`) back for a run of the episodes `ids`, whose results are
/// in episode order with none repeated but some possibly skipped (a time box). Returns them
/// and the index in `ids` after the last one. The file outlives the process that wrote it, so
/// every value that goes into the reported table is checked: a result of another run, or one
/// no episode can have, is refused.
pub fn parse_results(bytes: &[u8], ids: &[&str]) -> Result<(Finished, usize), String> {
    let v: serde_json::Value = serde_json::from_slice(bytes).map_err(|e| format!("not JSON: {e}"))?;
    let results: Vec<EpisodeResult> = serde_json::from_value(v["episodes"].clone()).map_err(|e| format!("field `episodes`: {e}"))?;
    let paths: Vec<Vec<[f64; 3]>> = serde_json::from_value(v["paths"].clone()).map_err(|e| format!("field `paths`: {e}"))?;
    if results.len() != paths.len() || results.len() > ids.len() {
        return Err(format!("{} results and {} paths for {} episodes", results.len(), paths.len(), ids.len()));
    }
    let mut next = 0;
    for (k, r) in results.iter().enumerate() {
        match ids[next..].iter().position(|id| *id == r.id) {
            Some(i) => next += i + 1,
            None => return Err(format!("episode {} where this run expects {}: results of another run", r.id, ids.get(next).copied().unwrap_or("no more"))),
        }
        let id = &r.id;
        let lengths = [r.path_length_m, r.final_geodesic_m, r.geodesic_m, r.kappa];
        if !(0.0..=1.0).contains(&r.spl)
            || (r.spl > 0.0 && !r.success)
            || lengths.iter().any(|x| !x.is_finite() || *x < 0.0)
            || r.steps > sim::episodes::MAX_EPISODE_STEPS
        {
            return Err(format!("field `episodes[{k}]` ({id}): values no episode can have"));
        }
        if paths[k].iter().flatten().any(|x| !x.is_finite()) {
            return Err(format!("field `paths[{k}]`: not finite"));
        }
    }
    Ok(((results, paths), next))
}

pub struct EpisodeTracker<'a> {
    pub episode: &'a Episode,
    field: DistanceField,
    pub steps: usize,
    pub path_length_m: f64,
    pub pose: Pose2,
    /// Every pose of the episode, from the start.
    pub path: Vec<Pose2>,
}

impl<'a> EpisodeTracker<'a> {
    pub fn new(nav: &NavGrid, episode: &'a Episode) -> Self {
        Self {
            episode,
            field: DistanceField::compute(nav, (episode.goal[0], episode.goal[1])),
            steps: 0,
            path_length_m: 0.0,
            pose: episode.start,
            path: vec![episode.start],
        }
    }

    /// Records the pose that followed one executed action.
    pub fn moved_to(&mut self, p: Pose2) {
        self.steps += 1;
        self.path_length_m += ((p.x - self.pose.x).powi(2) + (p.y - self.pose.y).powi(2)).sqrt();
        self.pose = p;
        self.path.push(p);
    }

    /// STOP counts as a step, as in Habitat.
    pub fn finish(&mut self, called_stop: bool) -> EpisodeResult {
        if called_stop {
            self.steps += 1;
        }
        EpisodeResult::new(self.episode, called_stop, self.field.at(self.pose.x, self.pose.y), self.path_length_m, self.steps)
    }

    pub fn out_of_steps(&self) -> bool {
        self.steps >= sim::episodes::MAX_EPISODE_STEPS
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_expert_path_scores_as_success_with_full_spl_bound() {
        let world = sim::procgen::generate(sim::procgen::Split::Val, 0, &Default::default());
        let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
        let eps = sim::bags::EpisodeSet::load(
            &std::path::Path::new(&std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string()))
                .join("../data/val_episodes_v1.json"),
        )
        .expect("episodes");
        let ep = eps.episodes.iter().find(|e| e.world == world.name).expect("an episode").clone();
        let mut t = EpisodeTracker::new(&nav, &ep);
        let field = DistanceField::compute(&nav, (ep.goal[0], ep.goal[1]));
        let r = sim::expert::rollout(&nav, &field, ep.start, 500);
        for p in &r.poses[1..] {
            t.moved_to(*p);
        }
        let res = t.finish(true);
        assert!(res.success, "{res:?}");
        assert_eq!(res.steps, r.actions.len());
        assert!(res.spl > 0.9 && res.spl <= 1.0, "{res:?}");
        // Not calling STOP is a failure wherever the robot is.
        let mut t2 = EpisodeTracker::new(&nav, &ep);
        for p in &r.poses[1..] {
            t2.moved_to(*p);
        }
        assert!(!t2.finish(false).success);
    }

    #[test]
    fn a_results_file_reads_back_and_values_no_episode_has_are_refused() {
        let r = |id: &str, spl: f64| EpisodeResult {
            id: id.into(),
            success: spl > 0.0,
            spl,
            path_length_m: 4.0,
            steps: 30,
            final_geodesic_m: 0.1,
            called_stop: true,
            geodesic_m: 3.5,
            kappa: 1.2,
        };
        let file = |results: Vec<EpisodeResult>| {
            let paths: Vec<Vec<[f64; 3]>> = results.iter().map(|_| vec![[0.0, 0.0, 0.0]]).collect();
            serde_json::to_vec(&serde_json::json!({"table": [], "episodes": results, "paths": paths, "bag": 0})).expect("json")
        };
        let ids = ["e0", "e1", "e2"];
        let ((back, paths), next) = parse_results(&file(vec![r("e0", 0.8), r("e1", 0.0)]), &ids).expect("reads back");
        assert_eq!((back.len(), paths.len(), back[0].spl, next), (2, 2, 0.8, 2));
        // Skipped episodes (a time box): the run goes on after the last result.
        assert_eq!(parse_results(&file(vec![r("e0", 0.8), r("e2", 0.0)]), &ids).expect("skipped e1").1, 3);
        assert!(parse_results(&file(vec![r("e2", 0.8), r("e0", 0.0)]), &ids).expect_err("out of order").contains("results of another run"));
        assert!(parse_results(&file(vec![r("x9", 0.8)]), &ids).expect_err("another run").contains("results of another run"));
        assert!(parse_results(&file(vec![r("e0", 1.5)]), &ids).expect_err("spl").contains("episodes[0]"));
        let mut long = r("e0", 0.5);
        long.steps = 10_000;
        assert!(parse_results(&file(vec![long]), &ids).expect_err("steps").contains("episodes[0]"));
        assert!(parse_results(&file(vec![r("e0", 0.1); 4]), &ids).expect_err("too many").contains("for 3 episodes"));
        assert!(parse_results(b"{\"episodes\": [", &ids).expect_err("torn").contains("not JSON"));
    }
}
