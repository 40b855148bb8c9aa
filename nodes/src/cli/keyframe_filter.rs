//! Keyframe filter node. See `crate::keyframe_node`.

use anyhow::Context as _;
use clap::Parser;
use messages::{topics, DepthFrameHeader};
use crate::keyframe_node::KeyframeStage;
use crate::Common;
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
}

/// Runs the node with command-line `args` (the first is the program name).
pub fn main_from<I: IntoIterator<Item = std::ffi::OsString>>(args: I) -> anyhow::Result<()> {
    let a = Args::parse_from(args);
    crate::run_until_terminated(|| run(a))
}

fn run(a: Args) -> anyhow::Result<()> {
    let ctx = a.common.context("keyframe_filter")?;
    let frames = ctx.subscriber::<DepthFrameHeader>(a.common.topic(topics::DEPTH)?)?;
    let mut out = ctx.publisher(a.common.topic(topics::KEYFRAMES)?, PublisherOptions { max_payload: a.max_pixels })?;
    let mut stage = KeyframeStage::new(perception::keyframe::KeyframeConfig { eta: a.eta, ..Default::default() });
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
    }
}
