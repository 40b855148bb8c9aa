//! Hop tracing. With `VNT_HOP_TRACE=DIR` in its environment, a context records when each
//! message it publishes is handed to its backend and when each message it receives is in
//! its hand, on CLOCK_MONOTONIC (one clock for every process of a host), and writes the
//! records to `DIR/<node>-<pid>-<n>.hops.csv` once the context and all its ports are gone.
//! `vnt bench stack` joins the files of a stack's nodes into its hops. Without the variable
//! nothing is recorded and no clock is read.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// The environment variable naming the directory traces go to.
pub const ENV: &str = "VNT_HOP_TRACE";

/// Records a context keeps at most (48 MB); later ones are counted, not kept.
const MAX_RECORDS: usize = 1 << 20;

/// CLOCK_MONOTONIC in nanoseconds. Unlike `Instant`, its values mean the same in every
/// process of the host.
pub fn mono_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid timespec for the call to write.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Event {
    /// `at_ns`: the payload is written and the message goes to the backend; `start_ns`: the
    /// publish call began (before the loan and the payload's write).
    Publish,
    /// `at_ns`: the message is in the subscriber's hand, its payload untouched.
    Receive,
}

/// One traced message, identified across processes by topic, sequence number and stamp.
#[derive(Clone, Debug, PartialEq)]
pub struct HopRecord {
    pub event: Event,
    pub topic: String,
    pub seq: u64,
    pub stamp_ns: u64,
    pub at_ns: u64,
    /// Publish only: when the call began; 0 for a receive.
    pub start_ns: u64,
}

struct Raw {
    publish: bool,
    topic: &'static str,
    seq: u64,
    stamp_ns: u64,
    at_ns: u64,
    start_ns: u64,
}

struct Sink {
    path: PathBuf,
    node: String,
    records: Mutex<Vec<Raw>>,
    dropped: AtomicUsize,
}

impl Drop for Sink {
    fn drop(&mut self) {
        let records = self.records.get_mut().map(std::mem::take).unwrap_or_default();
        if let Err(e) = write(&self.path, &self.node, &records, self.dropped.load(Ordering::Relaxed)) {
            eprintln!("hop trace {}: {e}", self.path.display());
        }
    }
}

fn write(path: &Path, node: &str, records: &[Raw], dropped: usize) -> std::io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = path.with_extension("tmp");
    let mut w = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
    writeln!(w, "# vnt hop trace v1 node={node} dropped={dropped}")?;
    for r in records {
        let e = if r.publish { 'P' } else { 'R' };
        writeln!(w, "{e},{},{},{},{},{}", r.topic, r.seq, r.stamp_ns, r.at_ns, r.start_ns)?;
    }
    w.into_inner().map_err(|e| e.into_error())?.sync_all()?;
    std::fs::rename(&tmp, path)
}

/// A context's trace, shared with its publishers and subscribers; `None` when tracing is off.
#[derive(Clone, Default)]
pub(crate) struct Tracer(Option<Arc<Sink>>);

impl Tracer {
    /// The tracer of a new context of `node`, from `VNT_HOP_TRACE`.
    pub(crate) fn from_env(node: &str) -> Self {
        static CONTEXTS: AtomicUsize = AtomicUsize::new(0);
        let Some(dir) = std::env::var_os(ENV).filter(|d| !d.is_empty()) else { return Self(None) };
        let n = CONTEXTS.fetch_add(1, Ordering::Relaxed);
        let path = Path::new(&dir).join(format!("{node}-{}-{n}.hops.csv", std::process::id()));
        Self(Some(Arc::new(Sink { path, node: node.to_string(), records: Mutex::new(Vec::with_capacity(4096)), dropped: AtomicUsize::new(0) })))
    }

    pub(crate) fn on(&self) -> bool {
        self.0.is_some()
    }

    pub(crate) fn record(&self, publish: bool, topic: &'static str, h: &messages::Header, at_ns: u64, start_ns: u64) {
        let Some(s) = &self.0 else { return };
        let Ok(mut v) = s.records.lock() else { return };
        if v.len() < MAX_RECORDS {
            v.push(Raw { publish, topic, seq: h.seq, stamp_ns: h.stamp_ns, at_ns, start_ns });
        } else {
            s.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// A trace file as [`Tracer`] writes it: the node's name and its records.
pub fn read_trace(path: &Path) -> Result<(String, Vec<HopRecord>), String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut lines = text.lines();
    let first = lines.next().unwrap_or_default();
    let node = first
        .strip_prefix("# vnt hop trace v1 node=")
        .and_then(|r| r.split(' ').next())
        .ok_or_else(|| format!("{}: line 1: not a vnt hop trace (v1)", path.display()))?;
    let mut out = vec![];
    for (i, line) in lines.enumerate() {
        let bad = |what: &str| format!("{}: line {}: {what}", path.display(), i + 2);
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 6 {
            return Err(bad("expected 6 fields"));
        }
        let event = match f[0] {
            "P" => Event::Publish,
            "R" => Event::Receive,
            _ => return Err(bad("event is neither P nor R")),
        };
        let num = |k: usize, name: &str| f[k].parse::<u64>().map_err(|_| bad(name));
        out.push(HopRecord {
            event,
            topic: f[1].to_string(),
            seq: num(2, "seq")?,
            stamp_ns: num(3, "stamp_ns")?,
            at_ns: num(4, "at_ns")?,
            start_ns: num(5, "start_ns")?,
        });
    }
    Ok((node.to_string(), out))
}
