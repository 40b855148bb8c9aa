//! The injected clock: every node stamps messages through one, so a simulated stack runs on
//! simulation time and a real one on wall time without code changes.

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
}
