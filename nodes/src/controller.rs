//! The episode controller: runs PointNav episodes against the stack. It resets the robot to
//! the start, asks the planner for a chunk at the goal, executes the first h actions one by
//! one (each confirmed by a new robot pose), and repeats until STOP or T = 500 steps, exactly
//! as `vnt eval` does in process. Scoring uses the simulator's geodesic distance (the
//! controller is the benchmark harness, not part of a real robot).

use sim::{DistanceField, Episode, EpisodeResult, NavGrid, Pose2};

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
}
