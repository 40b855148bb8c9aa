//! The robot: a 0.2 m disc with the paper's discrete actions.
//!
//! Collisions follow Habitat's `allow_sliding = True`: a FORWARD step is integrated in
//! small increments; an increment that would enter blocked space is retried along the x and
//! y components separately, so the robot slides along a wall it meets at an angle and
//! stops dead only when it meets it head-on. The step reports whether it collided.

use crate::world::NavGrid;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

pub const FORWARD_STEP_M: f64 = 0.25;
pub const TURN_ANGLE_RAD: f64 = PI / 6.0;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum Action {
    Stop = 0,
    Forward = 1,
    TurnLeft = 2,
    TurnRight = 3,
}

impl Action {
    pub const ALL: [Action; 4] = [Action::Stop, Action::Forward, Action::TurnLeft, Action::TurnRight];

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn from_index(i: usize) -> Option<Action> {
        Self::ALL.get(i).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            Action::Stop => "STOP",
            Action::Forward => "FORWARD",
            Action::TurnLeft => "TURN_LEFT",
            Action::TurnRight => "TURN_RIGHT",
        }
    }
}

/// Planar pose in the world frame: position (m) and heading (rad, CCW from +x).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub heading: f64,
}

impl Pose2 {
    pub fn new(x: f64, y: f64, heading: f64) -> Self {
        Self { x, y, heading: wrap_angle(heading) }
    }

    pub fn dist(&self, o: &Pose2) -> f64 {
        ((self.x - o.x).powi(2) + (self.y - o.y).powi(2)).sqrt()
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let mut a = a % (2.0 * PI);
    if a <= -PI {
        a += 2.0 * PI;
    } else if a > PI {
        a -= 2.0 * PI;
    }
    a
}

/// Result of one action.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    pub pose: Pose2,
    pub collided: bool,
    /// Distance actually travelled (m).
    pub moved_m: f64,
}

/// Applies an action with collision handling (STOP leaves the pose unchanged).
pub fn step(nav: &NavGrid, pose: Pose2, action: Action) -> StepOutcome {
    match action {
        Action::Stop => StepOutcome { pose, collided: false, moved_m: 0.0 },
        Action::TurnLeft => StepOutcome { pose: Pose2::new(pose.x, pose.y, pose.heading + TURN_ANGLE_RAD), collided: false, moved_m: 0.0 },
        Action::TurnRight => StepOutcome { pose: Pose2::new(pose.x, pose.y, pose.heading - TURN_ANGLE_RAD), collided: false, moved_m: 0.0 },
        Action::Forward => forward(nav, pose, FORWARD_STEP_M),
    }
}

fn forward(nav: &NavGrid, pose: Pose2, dist: f64) -> StepOutcome {
    const SUBSTEPS: usize = 10;
    let (dx, dy) = (pose.heading.cos() * dist / SUBSTEPS as f64, pose.heading.sin() * dist / SUBSTEPS as f64);
    let (mut x, mut y) = (pose.x, pose.y);
    let mut collided = false;
    let mut moved = 0.0;
    for _ in 0..SUBSTEPS {
        if nav.is_free(x + dx, y + dy) {
            x += dx;
            y += dy;
            moved += (dx * dx + dy * dy).sqrt();
            continue;
        }
        collided = true;
        // Slide along whichever axis is still open (the larger component first).
        let tries = if dx.abs() >= dy.abs() { [(dx, 0.0), (0.0, dy)] } else { [(0.0, dy), (dx, 0.0)] };
        let mut slid = false;
        for (sx, sy) in tries {
            if (sx != 0.0 || sy != 0.0) && nav.is_free(x + sx, y + sy) {
                x += sx;
                y += sy;
                moved += (sx * sx + sy * sy).sqrt();
                slid = true;
                break;
            }
        }
        if !slid {
            break;
        }
    }
    StepOutcome { pose: Pose2::new(x, y, pose.heading), collided, moved_m: moved }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;
    use crate::world::{World, ROBOT_RADIUS_M};

    fn box_world() -> NavGrid {
        let mut g = Grid::new(100, 100, 0.05, [0.0, 0.0], 0.0f32);
        for j in 0..100 {
            for i in 0..100 {
                if i < 2 || j < 2 || i >= 98 || j >= 98 {
                    *g.at_mut(i, j) = 2.5;
                }
            }
        }
        World { name: "box".into(), height_m: g, ceiling_m: 2.5 }.nav_grid(ROBOT_RADIUS_M)
    }

    #[test]
    fn forward_and_turns() {
        let nav = box_world();
        let p = Pose2::new(2.5, 2.5, 0.0);
        let s = step(&nav, p, Action::Forward);
        assert!(!s.collided);
        assert!((s.pose.x - 2.75).abs() < 1e-9 && (s.pose.y - 2.5).abs() < 1e-9);
        let l = step(&nav, p, Action::TurnLeft);
        assert!((l.pose.heading - PI / 6.0).abs() < 1e-12);
        let r = step(&nav, l.pose, Action::TurnRight);
        assert!(r.pose.heading.abs() < 1e-12);
        assert_eq!(step(&nav, p, Action::Stop).pose, p);
    }

    #[test]
    fn walls_stop_the_robot_and_it_slides() {
        let nav = box_world();
        // Head-on into the east wall (inner face at x = 4.9, robot radius 0.2).
        let mut p = Pose2::new(4.3, 2.5, 0.0);
        for _ in 0..10 {
            p = step(&nav, p, Action::Forward).pose;
        }
        assert!(p.x < 4.9 - ROBOT_RADIUS_M + 0.01 && p.x > 4.5, "x = {}", p.x);
        let s = step(&nav, p, Action::Forward);
        assert!(s.collided && s.moved_m < 1e-9);
        // At 30 deg into the wall it slides north.
        let s = step(&nav, Pose2::new(p.x, p.y, PI / 6.0), Action::Forward);
        assert!(s.collided && s.pose.y > p.y + 0.1);
        assert!(nav.is_free(s.pose.x, s.pose.y));
    }

    #[test]
    fn wrap() {
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI / 2.0 - 2.0 * PI) + PI / 2.0).abs() < 1e-12);
    }
}
