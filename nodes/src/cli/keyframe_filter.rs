//! Keyframe filter node. See `crate::keyframe_node`.

use crate::keyframe_node::{Exploration, KeyframeStage};
use crate::Common;
use anyhow::Context as _;
use clap::Parser;
use messages::{topics, DepthFrameHeader, EpisodeEvent, EpisodeEventKind};
use std::time::Duration;
use transport::PublisherOptions;

#[derive(Parser)]
#[command(about = "Keeps the depth frames that observe enough new space (paper Sec. III-A)")]
struct Args {
    #[command(flatten)]
    common: Common,
    /// Minimum number of newly observed voxels (paper: 10).
    #[arg(long, default_value_t = 10)]
    eta: usize,
    /// Largest frame in pixels.
    #[arg(long, default_value_t = 640 * 480)]
    max_pixels: usize,
    /// Depth frames queued for this filter (at most 256). Every frame of an exploration must
    /// reach it for the context to be the exploration's, so the default is deep: 4 s of a
    /// 60 Hz playback while the filter is starved of CPU.
    #[arg(long, default_value_t = 256)]
    queue: usize,
}

/// Runs the node with command-line `args` (the first is the program name).
pub fn main_from<I: IntoIterator<Item = std::ffi::OsString>>(args: I) -> anyhow::Result<()> {
    let a = Args::parse_from(args);
    crate::run_until_terminated(|| run(a))
}

fn run(a: Args) -> anyhow::Result<()> {
    let ctx = a.common.context("keyframe_filter")?;
    let frames = ctx.subscriber_with_queue::<DepthFrameHeader>(a.common.topic(topics::DEPTH)?, Some(a.queue))?;
    let events = ctx.subscriber::<EpisodeEvent>(a.common.topic(topics::EPISODE_EVENTS)?)?;
    let mut out = ctx.publisher(a.common.topic(topics::KEYFRAMES)?, PublisherOptions { max_payload: a.max_pixels })?;
    let mut markers = ctx.publisher(a.common.topic(topics::EPISODE_EVENTS)?, PublisherOptions::default())?;
    let mut stage = KeyframeStage::new(perception::keyframe::KeyframeConfig { eta: a.eta, ..Default::default() });
    // The exploration the camera announced, its frames `1..=n`, until the filter has answered it.
    let mut announced: Option<(u64, u64)> = None;
    let clock = a.common.clock()?;
    let mut reported: Option<Exploration> = None;
    loop {
        ctx.wait(Duration::from_secs(1))?;
        while let Some(m) = frames.try_recv()? {
            let h = *m.header();
            h.validate(m.payload()).with_context(|| format!("topic {}: frame {}", frames.topic(), h.header.seq))?;
            match stage.offer(&h, m.payload()) {
                Ok(true) => {
                    out.publish(&h, m.payload())?;
                }
                Ok(false) => {}
                Err(e) => eprintln!("keyframe_filter: topic {}: frame {} skipped: {e}", frames.topic(), h.header.seq),
            }
        }
        // Every keyframe of the exploration is published before the marker that counts them.
        while let Some(m) = events.try_recv()? {
            if m.header().kind == EpisodeEventKind::ContextReady {
                announced = Some((m.header().steps as u64, m.header().header.stamp_ns));
            }
        }
        let Some((n, announced_ns)) = announced else { continue };
        let state = stage.exploration(n);
        let (keyframes, complete) = match state {
            Exploration::Pending => continue,
            // A filter restarted after the exploration: the planner kept its context.
            Exploration::Before => {
                announced = None;
                continue;
            }
            Exploration::Complete { keyframes } => (keyframes, true),
            Exploration::Incomplete { keyframes, .. } => (keyframes, false),
        };
        if reported != Some(state) {
            match state {
                Exploration::Incomplete { in_order, .. } => eprintln!(
                    "keyframe_filter: exploration of {n} frames INCOMPLETE: frames after {in_order} were missed (topic {}); {keyframes} keyframes",
                    frames.topic()
                ),
                _ => eprintln!("keyframe_filter: exploration of {n} frames complete: {keyframes} keyframes"),
            }
            reported = Some(state);
        }
        // Answered once per `ContextReady` heard: the camera repeats it while idle, so the
        // marker is latched the same way for nodes that start later.
        let ev = EpisodeEvent {
            header: crate::header_after(0, &clock, announced_ns, "map"),
            kind: EpisodeEventKind::KeyframesSelected,
            steps: keyframes,
            success: complete,
            ..Default::default()
        };
        markers.publish(&ev, &[])?;
        announced = None;
    }
}
