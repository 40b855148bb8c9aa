//! The injected clock: every node stamps messages through one, so a simulated stack runs on
//! simulation time and a real one on wall time without code changes.
//!
//! On simulation time the simulator is the only source of time: it advances its clock by one
//! frame period per simulated step, and every other node follows it through the stamps of
//! what it receives. A message another one caused carries its cause's stamp
//! ([`Clock::stamp_after`]), so a simulated stack's stamps are a function of what it
//! simulated, not of how fast its processes ran.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};

#[derive(Clone, Debug)]
pub enum Clock {
    /// Nanoseconds since the Unix epoch.
    Wall,
    /// A clock advanced explicitly (by the simulator, or by a test).
    Sim(Arc<AtomicU64>),
}

impl Clock {
    pub fn sim(start_ns: u64) -> Self {
        Clock::Sim(Arc::new(AtomicU64::new(start_ns)))
    }

    pub fn now_ns(&self) -> u64 {
        match self {
            Clock::Wall => SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0),
            Clock::Sim(t) => t.load(Ordering::Acquire),
        }
    }

    /// Advances a simulated clock (no effect on the wall clock).
    pub fn advance_ns(&self, dt_ns: u64) {
        if let Clock::Sim(t) = self {
            t.fetch_add(dt_ns, Ordering::AcqRel);
        }
    }

    /// `wall` or `sim` (simulation time from 0), as nodes take it on `--clock`.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "wall" => Some(Clock::Wall),
            "sim" => Some(Clock::sim(0)),
            _ => None,
        }
    }

    pub fn is_sim(&self) -> bool {
        matches!(self, Clock::Sim(_))
    }

    /// Moves simulation time up to a stamp received, if it is behind; no effect on the wall
    /// clock.
    pub fn observe(&self, stamp_ns: u64) {
        if let Clock::Sim(t) = self {
            t.fetch_max(stamp_ns, Ordering::AcqRel);
        }
    }

    /// The stamp of a message caused by one stamped `cause_ns`: now on the wall clock; on
    /// simulation time the cause's own (which it also observes).
    pub fn stamp_after(&self, cause_ns: u64) -> u64 {
        match self {
            Clock::Wall => self.now_ns(),
            Clock::Sim(_) => {
                self.observe(cause_ns);
                cause_ns
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simulation_time_follows_stamps_and_derived_stamps_are_their_causes() {
        let sim = Clock::from_name("sim").expect("sim");
        assert_eq!(sim.now_ns(), 0);
        sim.observe(50);
        sim.observe(20);
        assert_eq!(sim.now_ns(), 50, "time never goes back");
        assert_eq!(sim.stamp_after(30), 30, "a reply carries its request's stamp");
        assert_eq!(sim.stamp_after(70), 70);
        assert_eq!(sim.now_ns(), 70);
        let wall = Clock::from_name("wall").expect("wall");
        wall.observe(5);
        assert!(wall.stamp_after(5) > 1_000_000_000_000_000_000, "wall time since 1970, not the cause's");
        assert!(Clock::from_name("gps").is_none());
    }
}
