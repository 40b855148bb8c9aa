//! The stack's discrete actions on a velocity-controlled base: each action a timed
//! `Twist` segment (forward `FORWARD_STEP_M` at the linear rate, a turn of `TURN_ANGLE_RAD`
//! at the angular rate), a zero twist after the chunk, and the command's completion once the
//! base has had `settle` to come to rest and report its pose.

use super::msgs::{Twist, Vector3};
use messages::ActionChunk;
use std::collections::VecDeque;
use std::time::{Duration, Instant};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rates {
    pub linear_m_s: f64,
    pub angular_rad_s: f64,
}

/// The twist and duration of one action (STOP: none).
pub fn segment(action: u8, r: &Rates) -> Option<(Twist, Duration)> {
    let (lin, ang, secs) = match action {
        messages::ACTION_FORWARD => (r.linear_m_s, 0.0, sim::robot::FORWARD_STEP_M / r.linear_m_s),
        messages::ACTION_TURN_LEFT => (0.0, r.angular_rad_s, sim::robot::TURN_ANGLE_RAD / r.angular_rad_s),
        messages::ACTION_TURN_RIGHT => (0.0, -r.angular_rad_s, sim::robot::TURN_ANGLE_RAD / r.angular_rad_s),
        _ => return None,
    };
    Some((Twist { linear: Vector3 { x: lin, ..Default::default() }, angular: Vector3 { z: ang, ..Default::default() } }, Duration::from_secs_f64(secs)))
}

/// What a command does on arrival.
#[derive(Debug, PartialEq, Eq)]
pub enum Accepted {
    /// A new command: its segments start now (any other command in progress is dropped).
    Started,
    /// The command being executed, re-sent: nothing changes.
    InProgress,
    /// The last command completed, re-sent: its answer is due again, not a second execution.
    Repeated,
}

/// What the base is to do now.
#[derive(Debug, PartialEq)]
pub enum Step {
    /// Drive with this twist (a change of segment is to be sent at once).
    Drive(Twist),
    /// Nothing to send.
    Idle,
    /// The command with this stamp is complete: its pose is to be published.
    Done(u64),
}

pub struct Drive {
    rates: Rates,
    settle: Duration,
    queue: VecDeque<(Twist, Duration)>,
    current: Option<(Twist, Instant)>,
    executing: Option<u64>,
    settle_until: Option<Instant>,
    done: Option<u64>,
}

impl Drive {
    pub fn new(rates: Rates, settle: Duration) -> Self {
        Self { rates, settle, queue: VecDeque::new(), current: None, executing: None, settle_until: None, done: None }
    }

    pub fn command(&mut self, chunk: &ActionChunk) -> Accepted {
        let stamp = chunk.header.stamp_ns;
        if self.executing == Some(stamp) {
            return Accepted::InProgress;
        }
        if self.done == Some(stamp) {
            return Accepted::Repeated;
        }
        self.queue = chunk.actions().iter().map_while(|&a| segment(a, &self.rates)).collect();
        self.current = None;
        self.executing = Some(stamp);
        self.settle_until = None;
        Accepted::Started
    }

    /// The stamp of the last completed command (what the base's poses answer).
    pub fn last_done(&self) -> Option<u64> {
        self.done
    }

    pub fn busy(&self) -> bool {
        self.executing.is_some()
    }

    pub fn tick(&mut self, now: Instant) -> Step {
        let Some(stamp) = self.executing else { return Step::Idle };
        if let Some((twist, end)) = self.current {
            if now < end {
                return Step::Drive(twist);
            }
        }
        if self.settle_until.is_none() {
            if let Some((twist, d)) = self.queue.pop_front() {
                // The next segment starts where the last one should have ended, so that late
                // ticks do not add up over a chunk.
                let start = self.current.map_or(now, |(_, end)| end.max(now - Duration::from_millis(20)));
                self.current = Some((twist, start + d));
                return Step::Drive(twist);
            }
            self.current = None;
            self.settle_until = Some(now + self.settle);
            return Step::Drive(Twist::default());
        }
        if self.settle_until.is_some_and(|t| now >= t) {
            self.settle_until = None;
            self.executing = None;
            self.done = Some(stamp);
            return Step::Done(stamp);
        }
        Step::Idle
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use messages::{Header, Pose3, ACTION_FORWARD as F, ACTION_TURN_RIGHT as R};

    fn chunk(stamp_ns: u64, actions: &[u8]) -> ActionChunk {
        ActionChunk::new(Header { stamp_ns, ..Default::default() }, 1, Pose3::default(), actions).expect("chunk")
    }

    #[test]
    fn each_action_is_a_timed_segment_that_covers_its_step() {
        let r = Rates { linear_m_s: 0.5, angular_rad_s: 1.0 };
        let (t, d) = segment(F, &r).expect("forward");
        assert!((t.linear.x * d.as_secs_f64() - sim::robot::FORWARD_STEP_M).abs() < 1e-9);
        let (t, d) = segment(R, &r).expect("right");
        assert!((t.angular.z * d.as_secs_f64() + sim::robot::TURN_ANGLE_RAD).abs() < 1e-9, "right is clockwise (negative z, REP 103)");
        assert_eq!(segment(messages::ACTION_STOP, &r), None);
    }

    #[test]
    fn a_chunk_drives_its_segments_stops_and_completes_once() {
        let r = Rates { linear_m_s: 0.25, angular_rad_s: 1.0 };
        let mut d = Drive::new(r, Duration::from_millis(100));
        let t0 = Instant::now();
        assert_eq!(d.command(&chunk(7, &[F, R])), Accepted::Started);
        let fwd = segment(F, &r).expect("f").0;
        assert_eq!(d.tick(t0), Step::Drive(fwd));
        assert_eq!(d.tick(t0 + Duration::from_millis(900)), Step::Drive(fwd));
        assert_eq!(d.command(&chunk(7, &[F, R])), Accepted::InProgress, "a re-sent command does not restart");
        assert_eq!(d.tick(t0 + Duration::from_millis(1001)), Step::Drive(segment(R, &r).expect("r").0));
        let after = t0 + Duration::from_millis(1001 + 524);
        assert_eq!(d.tick(after), Step::Drive(Twist::default()), "a zero twist after the chunk");
        assert_eq!(d.tick(after + Duration::from_millis(50)), Step::Idle);
        assert_eq!(d.tick(after + Duration::from_millis(100)), Step::Done(7));
        assert_eq!(d.tick(after + Duration::from_millis(200)), Step::Idle);
        assert_eq!(d.command(&chunk(7, &[F])), Accepted::Repeated);
        assert_eq!(d.last_done(), Some(7));
        // STOP alone: nothing to drive, the answer after the settle time.
        assert_eq!(d.command(&chunk(8, &[messages::ACTION_STOP])), Accepted::Started);
        assert_eq!(d.tick(after), Step::Drive(Twist::default()));
        assert_eq!(d.tick(after + Duration::from_millis(100)), Step::Done(8));
    }
}
