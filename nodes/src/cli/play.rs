//! Replays an MCAP log written by the logger onto a stack's topics: every message as it was
//! on the wire (the log's `vnt_wire` frames), in the order of the messages' own stamps
//! (the logger writes topic by topic as it drains them, so file order is not causal
//! order), at the recorded pace or faster. `--lockstep` waits for the stack's planner to
//! answer each recorded goal request before going on, so that the replayed planner plans
//! from the pose the live one planned from, however slow this machine is.

use crate::Common;
use anyhow::Context as _;
use clap::Parser;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};
use transport::{Context, Message, PublisherOptions};

#[derive(Parser)]
#[command(about = "Publishes a logger's MCAP file back onto a stack's topics")]
struct Args {
    #[command(flatten)]
    common: Common,
    /// The log (written by `vnt record` / the logger node).
    log: std::path::PathBuf,
    /// Topics to publish (repeatable; default: every topic recorded with its wire frames).
    #[arg(long)]
    topic: Vec<String>,
    /// Pace relative to the recording: 2 plays twice as fast, 0 as fast as possible.
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Wait this long before the first message, so that subscribers can join.
    #[arg(long, default_value_t = 1.0)]
    wait_s: f64,
    /// After each goal request on planner/goal, wait (up to 10 s) for the stack's answer on
    /// planner/actions before publishing anything later.
    #[arg(long)]
    lockstep: bool,
}

/// How long `--lockstep` waits for an answer before it warns and goes on.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(10);

/// Publishes wire frames of one message type on one topic.
trait Republisher {
    fn publish(&mut self, wire: &[u8]) -> anyhow::Result<()>;
}

struct Typed<T: Message>(transport::Publisher<T>);

impl<T: Message> Republisher for Typed<T> {
    fn publish(&mut self, wire: &[u8]) -> anyhow::Result<()> {
        let (header, payload) = messages::decode::<T>(wire).with_context(|| format!("topic {}: recorded frame does not decode", self.0.topic()))?;
        self.0.publish(&header, &payload)?;
        Ok(())
    }
}

/// Runs the node with command-line `args` (the first is the program name).
pub fn main_from<I: IntoIterator<Item = std::ffi::OsString>>(args: I) -> anyhow::Result<()> {
    let a = Args::parse_from(args);
    anyhow::ensure!(a.rate >= 0.0 && a.rate.is_finite(), "--rate {}: expected a pace >= 0", a.rate);
    // With --lockstep the answers are the stack's own: the recorded ones are not replayed.
    let answer_topic = a.common.topic(messages::topics::ACTIONS)?;
    let wanted = |t: &str| if a.topic.is_empty() { !(a.lockstep && t == answer_topic.name) } else { a.topic.iter().any(|x| x == t) };
    // First pass: each topic's type and largest payload, so that every publisher is sized
    // once (iceoryx2 never reallocates a publisher's chunks).
    let mut frames: Vec<crate::logger::Recorded> = vec![];
    nodes_log::for_each_recorded(&a.log, |r| {
        frames.push(r);
        Ok(true)
    })?;
    let recorded: std::collections::BTreeSet<String> = frames.iter().map(|f| f.topic.clone()).collect();
    frames.retain(|f| wanted(&f.topic));
    // Stable: messages of one stamp keep their file order.
    frames.sort_by_key(|f| f.publish_time_ns);
    let mut topics: BTreeMap<String, (&'static str, usize, u64)> = BTreeMap::new();
    for f in &frames {
        let e = topics.entry(f.topic.clone()).or_insert((f.type_name, 0, 0));
        anyhow::ensure!(e.0 == f.type_name, "{}: topic {} carries both {} and {}", a.log.display(), f.topic, e.0, f.type_name);
        // Every frame is decoded once here, so a damaged log is refused before anything is sent.
        let floats: usize = crate::dispatch!(f.type_name, payload_len(&f.wire))
            .with_context(|| format!("{}: topic {} at log time {} ns", a.log.display(), f.topic, f.log_time_ns))?;
        e.1 = e.1.max(floats);
        e.2 += 1;
    }
    for t in &a.topic {
        anyhow::ensure!(
            topics.contains_key(t),
            "{}: no message on topic {t} (recorded: {})",
            a.log.display(),
            recorded.iter().cloned().collect::<Vec<_>>().join(", ")
        );
    }
    anyhow::ensure!(!topics.is_empty(), "{}: no message with its wire frame to play (a log from an older logger?)", a.log.display());
    let ctx = a.common.context("play")?;
    let mut pubs: BTreeMap<String, Box<dyn Republisher>> = BTreeMap::new();
    for (name, (ty, max, _)) in &topics {
        let leaked: &'static str = Box::leak(name.clone().into_boxed_str());
        let topic = a.common.topic(crate::topic_of::<()>(leaked, ty))?;
        let p = crate::dispatch!(*ty, republish_on(&ctx, topic.name, ty, *max))?;
        pubs.insert(name.clone(), p);
    }
    let summary: Vec<String> = topics.iter().map(|(t, (ty, _, n))| format!("{t} [{ty}] x{n}")).collect();
    eprintln!("play: {} to stack {}: {}", a.log.display(), a.common.stack, summary.join(", "));
    ctx.sleep(Duration::from_secs_f64(a.wait_s.max(0.0)))?;
    let t0 = frames.first().map_or(0, |f| f.publish_time_ns);
    let goal_topic = a.common.topic(messages::topics::GOAL)?.name;
    let answers = if a.lockstep { Some(ctx.subscriber(answer_topic)?) } else { None };
    let start = Instant::now();
    let mut sent = 0u64;
    let mut unanswered = 0u64;
    // With --lockstep the clock stops while the stack answers.
    let mut paused = Duration::ZERO;
    for f in &frames {
        let Some(p) = pubs.get_mut(&f.topic) else { continue };
        if a.rate > 0.0 {
            let due = Duration::from_secs_f64(f.publish_time_ns.saturating_sub(t0) as f64 / 1e9 / a.rate) + paused;
            let now = start.elapsed();
            if due > now && ctx.sleep(due - now).is_err() {
                break;
            }
        }
        p.publish(&f.wire).with_context(|| format!("{}: topic {} at stamp {} ns", a.log.display(), f.topic, f.publish_time_ns))?;
        sent += 1;
        if let (Some(sub), true) = (&answers, f.topic == goal_topic) {
            let seq = messages::decode::<messages::Goal>(&f.wire)
                .map(|(g, _)| g.header.seq)
                .with_context(|| format!("{}: a goal on {}", a.log.display(), f.topic))?;
            let t = Instant::now();
            let mut answered = false;
            while !answered && t.elapsed() < ANSWER_TIMEOUT {
                match sub.recv_timeout(Duration::from_millis(100)) {
                    Ok(Some(m)) => answered = m.header().header.seq == seq,
                    Ok(None) => {}
                    Err(transport::TransportError::Terminated) => break,
                    Err(e) => return Err(e.into()),
                }
            }
            if !answered {
                unanswered += 1;
                eprintln!("play: goal request {seq} unanswered on {} within {} s", sub.topic(), ANSWER_TIMEOUT.as_secs());
            }
            paused += t.elapsed();
        }
    }
    if unanswered > 0 {
        eprintln!("play: {unanswered} goal requests went unanswered");
    }
    eprintln!("play: {sent} messages published in {:.1} s", start.elapsed().as_secs_f64());
    Ok(())
}

fn republish_on<T: Message>(ctx: &Context, name: &'static str, ty: &str, max_payload: usize) -> anyhow::Result<Box<dyn Republisher>> {
    Ok(Box::new(Typed(ctx.publisher::<T>(crate::topic_of(name, ty), PublisherOptions { max_payload })?)))
}

/// The payload length of a wire frame that decodes as a `T`.
fn payload_len<T: Message>(wire: &[u8]) -> anyhow::Result<usize> {
    Ok(messages::decode::<T>(wire)?.1.len())
}

use crate::logger as nodes_log;
