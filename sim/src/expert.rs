//! The shortest-path expert: Habitat-Sim's greedy geodesic follower (`GreedyFollower.cpp`)
//! on our distance fields.
//!
//! Each decision simulates the primitives `[LEFT]*n + [FORWARD]` and `[RIGHT]*n + [FORWARD]`
//! for `n * 30deg < 180deg`, scores each by the geodesic progress of its forward move minus
//! small costs for turning, collisions and brushing obstacles, and returns the best
//! primitive's first action. It calls STOP once the geodesic distance is below the goal
//! radius (0.19 m, just inside the 0.2 m success radius). The
//! thrashing fix (committing to a whole primitive after alternating turns) is kept.

use crate::geodesic::DistanceField;
use crate::robot::{step, Action, Pose2, FORWARD_STEP_M, TURN_ANGLE_RAD};
use crate::world::NavGrid;

/// Just inside the 0.2 m success radius. Habitat uses 0.75 forward steps (0.1875 m); stopping
/// at the edge of the radius saves path length, which SPL rewards.
pub const EXPERT_GOAL_RADIUS_M: f64 = 0.19;

pub struct Expert<'a> {
    nav: &'a NavGrid,
    field: &'a DistanceField,
    pub goal_radius_m: f64,
    history: Vec<Action>,
    committed: Vec<Action>,
}

impl<'a> Expert<'a> {
    pub fn new(nav: &'a NavGrid, field: &'a DistanceField) -> Self {
        Self { nav, field, goal_radius_m: EXPERT_GOAL_RADIUS_M, history: Vec::new(), committed: Vec::new() }
    }

    /// The next action from `pose`; `None` when the goal is unreachable from here.
    pub fn next_action(&mut self, pose: Pose2) -> Option<Action> {
        let d0 = self.field.at(pose.x, pose.y);
        if !d0.is_finite() {
            return None;
        }
        if d0 < self.goal_radius_m {
            self.history.push(Action::Stop);
            return Some(Action::Stop);
        }
        if let Some(a) = self.committed.pop() {
            self.history.push(a);
            return Some(a);
        }
        let max_turns = ((std::f64::consts::PI / TURN_ANGLE_RAD).ceil() as usize).saturating_sub(1);
        let mut best: (f64, Action, usize) = (-0.25, Action::Forward, 0);
        let mut found = false;
        'search: for n in 0..=max_turns {
            for turn in [Action::TurnLeft, Action::TurnRight] {
                if n == 0 && turn == Action::TurnRight {
                    continue;
                }
                let mut p = pose;
                for _ in 0..n {
                    p = step(self.nav, p, turn).pose;
                }
                let s = step(self.nav, p, Action::Forward);
                let d1 = self.field.at(s.pose.x, s.pose.y);
                if !d1.is_finite() {
                    continue;
                }
                let near = self.nav.clearance_m.get(
                    self.nav.free.cell_of(s.pose.x, s.pose.y).0,
                    self.nav.free.cell_of(s.pose.x, s.pose.y).1,
                );
                let brushing = near.map_or(false, |&c| (c as f64) < self.nav.radius_m + 0.02);
                let reward = (d0 - d1) / FORWARD_STEP_M
                    - 0.0125 * n as f64
                    - if s.collided { 0.25 } else { 0.0 }
                    - if brushing { 0.05 } else { 0.0 };
                if reward > best.0 {
                    best = (reward, if n == 0 { Action::Forward } else { turn }, n);
                    found = true;
                    if reward > 0.99 {
                        break 'search;
                    }
                }
            }
        }
        if !found {
            // Nothing makes progress: we are as close as the action lattice allows.
            self.history.push(Action::Stop);
            return Some(Action::Stop);
        }
        let (_, action, n) = best;
        if self.is_thrashing() && n > 0 {
            // Commit to the rest of the primitive (turns then forward), executed in order.
            self.committed = std::iter::repeat(action).take(n - 1).chain([Action::Forward]).collect();
            self.committed.reverse();
        }
        self.history.push(action);
        Some(action)
    }

    fn is_thrashing(&self) -> bool {
        const THRESH: usize = 16;
        if self.history.len() < THRESH {
            return false;
        }
        let tail = &self.history[self.history.len() - THRESH..];
        tail.windows(2).all(|w| {
            matches!((w[0], w[1]), (Action::TurnLeft, Action::TurnRight) | (Action::TurnRight, Action::TurnLeft))
        })
    }
}

/// A rolled-out expert trajectory.
#[derive(Clone, Debug)]
pub struct Rollout {
    pub actions: Vec<Action>,
    pub poses: Vec<Pose2>,
    pub path_length_m: f64,
    pub final_distance_m: f64,
    pub stopped: bool,
}

/// Runs the expert from `start` until STOP or `max_steps` actions.
pub fn rollout(nav: &NavGrid, field: &DistanceField, start: Pose2, max_steps: usize) -> Rollout {
    let mut expert = Expert::new(nav, field);
    let mut pose = start;
    let mut actions = Vec::new();
    let mut poses = vec![start];
    let mut len = 0.0;
    let mut stopped = false;
    for _ in 0..max_steps {
        let Some(a) = expert.next_action(pose) else { break };
        actions.push(a);
        if a == Action::Stop {
            stopped = true;
            break;
        }
        let s = step(nav, pose, a);
        len += s.moved_m;
        pose = s.pose;
        poses.push(pose);
    }
    Rollout { actions, poses, path_length_m: len, final_distance_m: field.at(pose.x, pose.y), stopped }
}
