//! MCAP logger node. See `crate::logger`.

use anyhow::Context as _;
use clap::Parser;
use crate::logger::{Loggable, McapLog};
use crate::Common;
use std::time::Duration;
use transport::{Clock, Context, Message};

#[derive(Parser)]
#[command(about = "Records topics into an MCAP file (Foxglove schemas)")]
struct Args {
    #[command(flatten)]
    common: Common,
    #[arg(long, default_value = "runs/stack.mcap")]
    out: std::path::PathBuf,
    /// Topics to record: NAME or NAME:TYPE (repeatable; default: every standard topic).
    #[arg(long)]
    topic: Vec<String>,
}

/// Drains one topic into the log; returns (recorded now, missing so far by sequence number).
type Drain = Box<dyn FnMut(&mut McapLog<std::io::BufWriter<std::fs::File>>, u64) -> anyhow::Result<(usize, u64)>>;

fn recorder<T: Message + Loggable>(ctx: &Context, name: &'static str, ty: &str) -> anyhow::Result<Drain> {
    // A deep queue: the logger must not lose stream samples while it writes a chunk.
    let sub = ctx.subscriber_with_queue::<T>(crate::topic_of(name, ty), Some(256))?;
    let mut gaps = crate::logger::GapCounter::default();
    Ok(Box::new(move |log, now| {
        let mut n = 0;
        while let Some(m) = sub.try_recv()? {
            gaps.see(m.header().seq());
            log.log(name, m.header(), m.payload(), now)?;
            n += 1;
        }
        Ok((n, gaps.missing))
    }))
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
    let mut log = McapLog::create(&a.out)?;
    let clock = Clock::Wall;
    eprintln!("logger: recording {} topics into {}", specs.len(), a.out.display());
    let mut missing = vec![0u64; drains.len()];
    let result = (|| -> anyhow::Result<()> {
        loop {
            ctx.wait(Duration::from_millis(500))?;
            let now = clock.now_ns();
            for (d, m) in drains.iter_mut().zip(missing.iter_mut()) {
                *m = d(&mut log, now)?.1;
            }
        }
    })();
    // What is still queued when the stop arrives is part of the run: record it too.
    let now = clock.now_ns();
    for (d, m) in drains.iter_mut().zip(missing.iter_mut()) {
        if let Ok((_, gaps)) = d(&mut log, now) {
            *m = gaps;
        }
    }
    let n = log.messages;
    // Finalise on every exit path: a clean stop and an error both leave a complete file.
    log.finish()?;
    let gaps: Vec<String> = specs.iter().zip(&missing).filter(|(_, m)| **m > 0).map(|(s, m)| format!("{s}: {m}")).collect();
    eprintln!(
        "logger: {n} messages in {}; missed by sequence number: {}",
        a.out.display(),
        if gaps.is_empty() { "none".to_string() } else { gaps.join(", ") }
    );
    match result {
        Err(e) if matches!(e.downcast_ref::<transport::TransportError>(), Some(transport::TransportError::Terminated)) => Ok(()),
        other => other,
    }
}
