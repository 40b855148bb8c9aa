//! MCAP logger node. See `crate::logger`.

use crate::logger::{Loggable, McapLog};
use crate::Common;
use crate::Permanently as _;
use anyhow::Context as _;
use clap::Parser;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;
use transport::{Clock, Context, Message};

#[derive(Parser)]
#[command(about = "Records topics into an MCAP file (Foxglove schemas)")]
struct Args {
    #[command(flatten)]
    common: Common,
    #[arg(long, default_value = "runs/stack.mcap")]
    out: std::path::PathBuf,
    /// Replace `--out` if it exists (by default an existing log is never written over).
    #[arg(long)]
    overwrite: bool,
    /// Topics to record: NAME or NAME:TYPE (repeatable; default: every standard topic).
    #[arg(long)]
    topic: Vec<String>,
    /// The known map (a world spec: `procgen:val:0`, `map:PATH.yaml`), logged once as a
    /// `foxglove.Grid` on `map`.
    #[arg(long)]
    map: Option<String>,
    /// `KEY=VALUE` recorded in the log's `run` metadata (repeatable).
    #[arg(long)]
    metadata: Vec<String>,
    /// `NAME=PATH`: the SHA-256 of the file recorded in the log's `digests` metadata
    /// (repeatable; weights, bag files).
    #[arg(long)]
    digest: Vec<String>,
    /// Megabytes of received messages that may wait for the writer thread before new ones
    /// are dropped (and counted): 64 MB holds over 10 s of the demo's depth stream.
    #[arg(long, default_value_t = 64)]
    queue_mb: usize,
}

type Log = McapLog<std::io::BufWriter<std::fs::File>>;
/// One received message, rendered and written by the writer thread.
type Job = Box<dyn FnOnce(&mut Log) -> Result<(), crate::logger::LogError> + Send>;

/// Per-topic accounting: missing by sequence number (never reached this logger) and dropped
/// here because the writer fell behind (overload: the robot is never blocked by the disk).
#[derive(Clone, Copy, Default)]
struct Counts {
    missing: u64,
    dropped: u64,
}

/// The writer's queue, bounded in bytes rather than messages: when the disk falls behind,
/// depth frames overflow long before a pose or a command would.
#[derive(Clone)]
struct Queue {
    tx: std::sync::mpsc::Sender<(usize, Job)>,
    bytes: Arc<AtomicUsize>,
    budget: usize,
}

/// Drains one topic into the writer's queue; returns the topic's counts so far.
/// Drains a topic's samples into the writer's queue, each logged at `Clock::stamp_after` its
/// own stamp (when it arrived on the wall clock; its stamp on simulation time).
type Drain = Box<dyn FnMut(&Queue, &Clock) -> anyhow::Result<Counts>>;

fn recorder<T: Message + Loggable>(ctx: &Context, name: &'static str, ty: &str) -> anyhow::Result<Drain> {
    // A deep queue: samples wait here while the receive loop serves other topics.
    let sub = ctx.subscriber_with_queue::<T>(crate::topic_of(name, ty), Some(256))?;
    let mut gaps = crate::logger::TopicGaps::default();
    let mut dropped = 0;
    Ok(Box::new(move |q, clock| {
        while let Some(m) = sub.try_recv()? {
            gaps.see(m.header());
            let now = clock.stamp_after(m.header().stamp_ns());
            // Copy out of shared memory at once so that the sample goes back to the publisher.
            let size = std::mem::size_of::<T>() + m.payload().len() * 4;
            if q.bytes.load(Ordering::Acquire) + size > q.budget {
                dropped += 1;
                continue;
            }
            let (header, payload) = (*m.header(), m.payload().to_vec());
            let job: Job = Box::new(move |log| log.log(name, &header, &payload, now));
            q.bytes.fetch_add(size, Ordering::AcqRel);
            if q.tx.send((size, job)).is_err() {
                anyhow::bail!("logger: the writer thread stopped");
            }
        }
        Ok(Counts { missing: gaps.missing(), dropped })
    }))
}

/// What the run was, as MCAP metadata: the stack, the manifest the launcher ran (its
/// `VNT_MANIFEST`, and `VNT_PLAN_EDITS`, what was changed in it before the launch), the commit, `--metadata` and `--digest` entries; and the known map.
fn record_run(log: &mut Log, a: &Args, out: &std::path::Path) -> anyhow::Result<()> {
    use std::collections::BTreeMap;
    let mut run = BTreeMap::new();
    run.insert("stack".to_string(), a.common.stack.clone());
    if let Ok(m) = std::env::var("VNT_MANIFEST") {
        run.insert("manifest".into(), m);
    }
    if let Ok(e) = std::env::var("VNT_PLAN_EDITS") {
        run.insert("plan_edits".into(), e);
    }
    // Best effort: a stack run outside a git checkout has no commit to record.
    if let Ok(o) = std::process::Command::new("git").args(["rev-parse", "HEAD"]).stderr(std::process::Stdio::null()).output() {
        if o.status.success() {
            run.insert("commit".into(), String::from_utf8_lossy(&o.stdout).trim().to_string());
        }
    }
    for kv in &a.metadata {
        let (k, v) = kv.split_once('=').with_context(|| format!("--metadata {kv}: expected KEY=VALUE"))?;
        run.insert(k.to_string(), v.to_string());
    }
    log.metadata("run", run).with_context(|| format!("writing {}", out.display()))?;
    let mut digests = BTreeMap::new();
    for nv in &a.digest {
        let (name, path) = nv.split_once('=').with_context(|| format!("--digest {nv}: expected NAME=PATH"))?;
        let bytes = std::fs::read(path).with_context(|| format!("--digest {nv}: reading {path}"))?;
        let hex: String = <sha2::Sha256 as sha2::Digest>::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect();
        digests.insert(name.to_string(), format!("sha256:{hex} {path}"));
    }
    if !digests.is_empty() {
        log.metadata("digests", digests).with_context(|| format!("writing {}", out.display()))?;
    }
    if let Some(spec) = &a.map {
        let world = crate::load_world(spec).with_context(|| format!("--map {spec}")).permanent()?;
        log.log_map(&world, a.common.clock()?.now_ns()).with_context(|| format!("writing {}", out.display()))?;
    }
    Ok(())
}

/// Runs the node with command-line `args` (the first is the program name).
pub fn main_from<I: IntoIterator<Item = std::ffi::OsString>>(args: I) -> anyhow::Result<()> {
    let a = Args::parse_from(args);
    let ctx = a.common.context("logger")?;
    let specs: Vec<String> = if a.topic.is_empty() { messages::topics::ALL.iter().map(|(n, _, _)| n.to_string()).collect() } else { a.topic.clone() };
    let mut drains = vec![];
    for s in &specs {
        let (name, ty) = crate::parse_topic(s)?;
        let name = a.common.topic(messages::Topic::<()>::command(name))?.name;
        drains.push(crate::dispatch!(ty, recorder(&ctx, name, ty))?);
    }
    if let Some(dir) = a.out.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    // A restarted logger must not overwrite what its predecessor recorded: it writes
    // `NAME.restartN.mcap` beside it (the old file reads back to its last complete chunk).
    let out = match crate::restart_count() {
        0 => a.out.clone(),
        n => a.out.with_extension(format!("restart{n}.mcap")),
    };
    if out.exists() && !a.overwrite {
        return Err(anyhow::anyhow!("{} exists (an earlier run's log): a logger never writes over one; pass another --out, or --overwrite", out.display()))
            .permanent();
    }
    let clock = a.common.clock()?;
    let mut log = McapLog::create(&out)?;
    record_run(&mut log, &a, &out)?;
    // Rendering (JSON, base64 depth) and compression run on their own thread, so receiving
    // keeps pace with the publishers; the bounded queue caps memory when the disk cannot
    // keep up, and what overflows is counted instead of blocking anyone.
    let (tx, rx) = std::sync::mpsc::channel::<(usize, Job)>();
    let queue = Queue { tx, bytes: Arc::new(AtomicUsize::new(0)), budget: a.queue_mb << 20 };
    let in_flight = queue.bytes.clone();
    let writer = std::thread::Builder::new().name("mcap-writer".into()).spawn(move || -> Result<u64, crate::logger::LogError> {
        let mut log = log;
        for (size, job) in rx {
            job(&mut log)?;
            in_flight.fetch_sub(size, Ordering::AcqRel);
        }
        let n = log.messages;
        // Finalise on every exit path: a clean stop and an error both leave a complete file.
        log.finish()?;
        Ok(n)
    })?;
    eprintln!("logger: recording {} topics into {}", specs.len(), out.display());
    let mut counts = vec![Counts::default(); drains.len()];
    let result = (|| -> anyhow::Result<()> {
        loop {
            ctx.wait(Duration::from_millis(500))?;
            for (d, c) in drains.iter_mut().zip(counts.iter_mut()) {
                *c = d(&queue, &clock)?;
            }
        }
    })();
    // What is still queued when the stop arrives is part of the run: record it too.
    for (d, c) in drains.iter_mut().zip(counts.iter_mut()) {
        if let Ok(x) = d(&queue, &clock) {
            *c = x;
        }
    }
    drop(queue);
    let n = writer.join().map_err(|_| anyhow::anyhow!("logger: the writer thread panicked"))??;
    // Keyframes keep their camera frame's sequence number, so their gaps are the frames the
    // filter did not keep: reported apart, not as losses.
    let numbered_upstream = |topic: &str| topic == messages::topics::KEYFRAMES.name;
    let report = |f: fn(&Counts) -> u64, upstream: bool| {
        let v: Vec<String> =
            specs.iter().zip(&counts).filter(|(s, c)| f(c) > 0 && numbered_upstream(s) == upstream).map(|(s, c)| format!("{s}: {}", f(c))).collect();
        if v.is_empty() {
            "none".to_string()
        } else {
            v.join(", ")
        }
    };
    eprintln!(
        "logger: {n} messages in {}; missed by sequence number: {}; dropped under overload: {}; not kept upstream (camera frames the keyframe filter passed over): {}",
        out.display(),
        report(|c| c.missing, false),
        report(|c| c.dropped, false),
        report(|c| c.missing, true)
    );
    match result {
        Err(e) if matches!(e.downcast_ref::<transport::TransportError>(), Some(transport::TransportError::Terminated)) => Ok(()),
        other => other,
    }
}
