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
                let near = self.nav.clearance_m.get(self.nav.free.cell_of(s.pose.x, s.pose.y).0, self.nav.free.cell_of(s.pose.x, s.pose.y).1);
                let brushing = near.is_some_and(|&c| (c as f64) < self.nav.radius_m + 0.02);
                let reward = (d0 - d1) / FORWARD_STEP_M - 0.0125 * n as f64 - if s.collided { 0.25 } else { 0.0 } - if brushing { 0.05 } else { 0.0 };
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
            self.committed = std::iter::repeat_n(action, n - 1).chain([Action::Forward]).collect();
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
        tail.windows(2).all(|w| matches!((w[0], w[1]), (Action::TurnLeft, Action::TurnRight) | (Action::TurnRight, Action::TurnLeft)))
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

/// The shortest path any agent with these actions can take: A* over the poses reachable from
/// `start` with FORWARD / TURN_LEFT / TURN_RIGHT (each node keeps the exact pose its action
/// sequence reaches, so the result replays exactly with `step`), merged in 2 cm x 30 degree
/// bins, path length as the cost (a turn costs 1e-4 m, to prefer fewer), the geodesic
/// distance beyond the goal radius as the heuristic, STOP once inside `EXPERT_GOAL_RADIUS_M`.
/// It measures how far the greedy expert is from the best the action lattice allows (SPL's
/// ceiling here); it is too slow to label training queries (~10^5 expansions per episode).
/// `None` when no path is found within `max_steps` actions and `max_expansions` expansions.
pub fn lattice_shortest(nav: &NavGrid, field: &DistanceField, start: Pose2, max_steps: usize, max_expansions: usize) -> Option<Rollout> {
    use std::cmp::Ordering;
    use std::collections::{BinaryHeap, HashMap};
    struct Node {
        pose: Pose2,
        parent: usize,
        action: Action,
        cost: f64,
        steps: usize,
    }
    #[derive(PartialEq)]
    struct Open(f64, usize);
    impl Eq for Open {}
    impl PartialOrd for Open {
        fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
            Some(self.cmp(o))
        }
    }
    impl Ord for Open {
        fn cmp(&self, o: &Self) -> Ordering {
            o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
        }
    }
    const BIN_M: f64 = 0.02;
    const TURN_COST_M: f64 = 1e-4;
    let turns = (2.0 * std::f64::consts::PI / TURN_ANGLE_RAD).round() as i64;
    let key = |p: &Pose2| {
        let k = ((p.heading - start.heading) / TURN_ANGLE_RAD).round() as i64;
        ((p.x / BIN_M).round() as i64, (p.y / BIN_M).round() as i64, k.rem_euclid(turns))
    };
    let h = |p: &Pose2| (field.at(p.x, p.y) - EXPERT_GOAL_RADIUS_M).max(0.0);
    if !field.at(start.x, start.y).is_finite() {
        return None;
    }
    let mut nodes = vec![Node { pose: start, parent: usize::MAX, action: Action::Stop, cost: 0.0, steps: 0 }];
    let mut best: HashMap<(i64, i64, i64), f64> = HashMap::from([(key(&start), 0.0)]);
    let mut open = BinaryHeap::from([Open(h(&start), 0)]);
    let mut expansions = 0;
    while let Some(Open(_, i)) = open.pop() {
        let (pose, cost, steps) = (nodes[i].pose, nodes[i].cost, nodes[i].steps);
        if best.get(&key(&pose)).is_some_and(|&c| c < cost) {
            continue; // a cheaper copy of this state was expanded
        }
        if field.at(pose.x, pose.y) < EXPERT_GOAL_RADIUS_M {
            let mut actions = vec![Action::Stop];
            let mut poses = vec![];
            let mut j = i;
            while j != 0 {
                actions.push(nodes[j].action);
                poses.push(nodes[j].pose);
                j = nodes[j].parent;
            }
            poses.push(start);
            actions.reverse();
            poses.reverse();
            let len = poses.windows(2).map(|w| w[0].dist(&w[1])).sum();
            return Some(Rollout { actions, poses, path_length_m: len, final_distance_m: field.at(pose.x, pose.y), stopped: true });
        }
        expansions += 1;
        if expansions > max_expansions {
            return None;
        }
        if steps + 1 >= max_steps {
            continue;
        }
        for a in [Action::Forward, Action::TurnLeft, Action::TurnRight] {
            let s = step(nav, pose, a);
            let c = cost + if a == Action::Forward { s.moved_m } else { TURN_COST_M };
            if a == Action::Forward && s.moved_m < 1e-6 {
                continue;
            }
            let k = key(&s.pose);
            if best.get(&k).is_some_and(|&b| b <= c) || !field.at(s.pose.x, s.pose.y).is_finite() {
                continue;
            }
            best.insert(k, c);
            nodes.push(Node { pose: s.pose, parent: i, action: a, cost: c, steps: steps + 1 });
            open.push(Open(c + h(&s.pose), nodes.len() - 1));
        }
    }
    None
}
