//! The rules a deployed planner decodes under, on top of the network's chunk: the loop
//! guard (a query from a pose already queried from takes another first action) and the STOP
//! check (STOP is masked where the goal is still out of reach). `vnt eval` and the planner
//! node build them the same way; greedy, ensemble and beam decoding all take a
//! [`DecodeGuard`].

/// Only the pose at a query is known for sure (a blocked step moves the robot less than
/// dead reckoning says), so a STOP after a chunk's first action ends the chunk instead: the
/// robot executes what comes before it and the next query decides.
pub(crate) fn cut_at_later_stop(chunks: &mut [Vec<usize>]) {
    for chunk in chunks.iter_mut() {
        if let Some(l) = chunk.iter().skip(1).position(|&a| a == 0) {
            chunk.truncate(l + 1);
        }
    }
}

/// The first action at the `revisits`-th revisit of a query pose: the non-STOP actions
/// (index 0 is STOP) ranked by logit, skipping the best, alternating between the 2nd and
/// the 3rd.
pub(crate) fn alternative_action(logits: &[f32], revisits: usize) -> usize {
    let mut moves: Vec<usize> = (1..logits.len()).collect();
    moves.sort_by(|&a, &b| logits[b].total_cmp(&logits[a]));
    moves[(1 + (revisits - 1) % 2).min(moves.len() - 1)]
}

/// Two rules a deployed planner applies on top of the network, from what it knows at a
/// query (its believed pose, the goal position, its earlier queries, the action model).
/// Both only remove choices that lead nowhere; `vnt eval` reports the network with and
/// without them.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DecodeGuard {
    /// How many earlier queries for this goal were made from this pose (`LoopGuard`). With
    /// the same context a deterministic planner would repeat its chunk forever, so from the
    /// first revisit on the first action is the best non-STOP action after the one taken
    /// before: the 2nd, then the 3rd, alternating.
    pub revisits: usize,
    /// Where STOP is allowed in the chunk; `None`: everywhere.
    pub stop: Option<StopCheck>,
}

/// STOP is allowed at a chunk position only where the pose dead-reckoned from the query
/// pose through the chunk's earlier actions is inside the success radius. Without
/// collisions that is the pose the robot reaches, so a masked STOP would have failed; a
/// STOP the network calls a step early or late becomes the move it ranks next. An allowed
/// STOP after the first position cuts the chunk before it (see `VntPa::decode_guarded`):
/// the robot may have been blocked on the way, so the STOP is decided again at the next
/// query, from the pose the robot really reached.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StopCheck {
    /// Believed pose at the query: x, y (m), heading (rad).
    pub robot: [f64; 3],
    pub goal: [f64; 2],
    pub success_radius_m: f64,
    pub forward_step_m: f64,
    pub turn_rad: f64,
}

impl StopCheck {
    /// The pose after `actions` (indices: STOP, FORWARD, TURN_LEFT, TURN_RIGHT) from `robot`.
    pub fn dead_reckon(&self, actions: &[usize]) -> [f64; 3] {
        let [mut x, mut y, mut th] = self.robot;
        for &a in actions {
            match a {
                1 => {
                    x += self.forward_step_m * th.cos();
                    y += self.forward_step_m * th.sin();
                }
                2 => th += self.turn_rad,
                3 => th -= self.turn_rad,
                _ => {}
            }
        }
        [x, y, th]
    }

    /// Whether a STOP after `actions` would be inside the success radius.
    pub fn allows_stop(&self, actions: &[usize]) -> bool {
        let [x, y, _] = self.dead_reckon(actions);
        (x - self.goal[0]).hypot(y - self.goal[1]) <= self.success_radius_m
    }
}

/// The query poses a robot has planned from towards one goal, to tell how often it is back
/// at the same one: within 0.2 m and 0.4 rad, under one forward step (0.25 m) and one turn
/// (30 degrees), so the poses one action apart stay apart, and wide enough that a return
/// seen through noisy localisation (paper Sec. IV-E: up to 0.1 m per axis, 0.2 rad) mostly
/// still counts. With exact poses 5 cm / 0.05 rad gave 91.1 / 84.0 SR / SPL on the
/// validation set, these 91.8 / 84.3.
#[derive(Clone, Debug, Default)]
pub struct LoopGuard {
    poses: Vec<[f64; 3]>,
}

impl LoopGuard {
    pub const POSITION_TOLERANCE_M: f64 = 0.2;
    pub const HEADING_TOLERANCE_RAD: f64 = 0.4;

    /// How many earlier queries were made from `pose`; records it.
    pub fn visit(&mut self, pose: [f64; 3]) -> usize {
        let same = |p: &[f64; 3]| {
            let dh = (p[2] - pose[2]).sin().atan2((p[2] - pose[2]).cos()).abs();
            (p[0] - pose[0]).hypot(p[1] - pose[1]) < Self::POSITION_TOLERANCE_M && dh < Self::HEADING_TOLERANCE_RAD
        };
        let n = self.poses.iter().filter(|p| same(p)).count();
        self.poses.push(pose);
        n
    }

    pub fn clear(&mut self) {
        self.poses.clear();
    }

    /// Records a query from `robot` (x, y, heading) towards `goal` and returns the guard
    /// to decode it under: the eval loop and the planner node both build it here.
    pub fn decode_guard(&mut self, robot: [f64; 3], goal: [f64; 2], success_radius_m: f64, forward_step_m: f64, turn_rad: f64) -> DecodeGuard {
        DecodeGuard { revisits: self.visit(robot), stop: Some(StopCheck { robot, goal, success_radius_m, forward_step_m, turn_rad }) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stop_check_dead_reckons_the_chunk() {
        let c = StopCheck { robot: [0.0, 0.0, 0.0], goal: [0.5, 0.0], success_radius_m: 0.2, forward_step_m: 0.25, turn_rad: std::f64::consts::FRAC_PI_6 };
        assert!(!c.allows_stop(&[]));
        assert!(!c.allows_stop(&[1]), "0.25 m short");
        assert!(c.allows_stop(&[1, 1]));
        assert!(!c.allows_stop(&[1, 1, 1]), "0.25 m past the goal");
        // Turning away and back leaves the robot where it was.
        assert!(c.allows_stop(&[2, 3, 1, 1]));
        // Three left turns face +y: two steps end at (0, 0.5), 0.71 m away.
        let p = c.dead_reckon(&[2, 2, 2, 1, 1]);
        assert!((p[0]).abs() < 1e-12 && (p[1] - 0.5).abs() < 1e-12, "{p:?}");
        assert!(!c.allows_stop(&[2, 2, 2, 1, 1]));
        // STOP and unknown indices do not move the robot.
        assert_eq!(c.dead_reckon(&[0, 7]), [0.0, 0.0, 0.0]);
    }

    #[test]
    fn alternative_actions_skip_the_best_move_and_never_stop() {
        // STOP is the best logit, then LEFT, FORWARD, RIGHT.
        let logits = [5.0, 1.0, 2.0, 0.5];
        assert_eq!(alternative_action(&logits, 1), 1);
        assert_eq!(alternative_action(&logits, 2), 3);
        assert_eq!(alternative_action(&logits, 3), 1);
    }

    #[test]
    fn loop_guard_counts_revisits_within_tolerance_and_across_the_heading_wrap() {
        let mut g = LoopGuard::default();
        assert_eq!(g.visit([1.0, 2.0, 3.1]), 0);
        assert_eq!(g.visit([1.0, 2.0, 0.0]), 0);
        assert_eq!(g.visit([1.1, 2.05, 3.1 - 2.0 * std::f64::consts::PI]), 1);
        assert_eq!(g.visit([1.0, 2.0, 3.1]), 2);
        // One forward step or one turn away is another pose.
        assert_eq!(g.visit([0.75, 2.0, 3.1]), 0);
        assert_eq!(g.visit([1.0, 2.0, 3.1 + std::f64::consts::FRAC_PI_6]), 0);
        g.clear();
        assert_eq!(g.visit([1.0, 2.0, 3.1]), 0);
    }
}
