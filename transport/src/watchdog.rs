//! Liveness for supervised nodes, in the manner of systemd's `WATCHDOG_USEC`.
//!
//! A launcher that wants to detect hung nodes sets `VNT_WATCHDOG_FILE` (a path it created)
//! and `VNT_WATCHDOG_S` (the period) in the node's environment. The node shows it is alive
//! by changing that file (a counter written at its start), which happens inside [`crate::Context::wait`],
//! [`crate::Context::sleep`] and [`crate::Subscriber::recv_timeout`]: the calls every node's
//! main loop makes. A deadlocked or stopped main loop stops touching it, while a background
//! thread would not. A file rather than a pipe keeps the protocol open to any program (a
//! shell script: `touch "$VNT_WATCHDOG_FILE"`). The launcher times the changes on its own
//! monotonic clock; what the file's times say is never read as a time.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;
use std::time::Instant;

pub const ENV_FILE: &str = "VNT_WATCHDOG_FILE";
pub const ENV_PERIOD: &str = "VNT_WATCHDOG_S";
/// The exit code with which a node says its error is permanent (bad arguments, a missing
/// weights file; EX_CONFIG): a launcher does not restart it.
pub const EXIT_PERMANENT: i32 = 78;

struct Watchdog {
    file: std::fs::File,
    /// Touch at most this often (a quarter of the period).
    every_ms: u64,
    t0: Instant,
    last_ms: AtomicU64,
    kicks: AtomicU64,
}

static WATCHDOG: OnceLock<Option<Watchdog>> = OnceLock::new();

fn get() -> Option<&'static Watchdog> {
    WATCHDOG
        .get_or_init(|| {
            let path = std::env::var_os(ENV_FILE)?;
            let period: f64 = std::env::var(ENV_PERIOD).ok()?.parse().ok()?;
            let file = std::fs::OpenOptions::new().write(true).open(path).ok()?;
            Some(Watchdog { file, every_ms: ((period * 250.0) as u64).max(1), t0: Instant::now(), last_ms: AtomicU64::new(u64::MAX), kicks: AtomicU64::new(0) })
        })
        .as_ref()
}

/// Tells the supervisor this process is alive; cheap to call often (rate-limited), a no-op
/// when not supervised with a watchdog.
pub fn kick() {
    let Some(w) = get() else { return };
    let now = w.t0.elapsed().as_millis() as u64;
    let last = w.last_ms.load(Ordering::Relaxed);
    if last != u64::MAX && now.saturating_sub(last) < w.every_ms {
        return;
    }
    w.last_ms.store(now, Ordering::Relaxed);
    // A failed write shows up as a missed watchdog: the supervisor restarts the node,
    // which is the right answer to a file system gone read-only under it.
    let n = w.kicks.fetch_add(1, Ordering::Relaxed) + 1;
    let _ = std::os::unix::fs::FileExt::write_at(&w.file, &n.to_le_bytes(), 0);
}
