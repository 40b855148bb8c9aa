//! Frozen depth encoder node. See `crate::encoder_node`.

use crate::Common;
use crate::Permanently as _;
use anyhow::Context as _;
use clap::Parser;
use messages::{topics, DepthFrameHeader};
use std::time::Duration;
use transport::PublisherOptions;

#[derive(Parser)]
#[command(about = "Encodes keyframes into patch tokens with the frozen depth encoder")]
struct Args {
    #[command(flatten)]
    common: Common,
    /// A `.bpk` for `patch-cnn-v1`, a PyTorch `.pth` for the ViTs.
    #[arg(long, default_value = "models/weights/encoder-patch-cnn-v1.bpk")]
    weights: std::path::PathBuf,
    /// Which encoder: `patch-cnn-v1`, `defm-vit-s14` or `dinov2-vit-s14`.
    #[arg(long, default_value = "patch-cnn-v1")]
    encoder: String,
    /// Most keyframes encoded in one forward pass.
    #[arg(long, default_value_t = 16)]
    batch: usize,
}

/// Runs the node with command-line `args` (the first is the program name).
pub fn main_from<I: IntoIterator<Item = std::ffi::OsString>>(args: I) -> anyhow::Result<()> {
    let a = Args::parse_from(args);
    crate::run_until_terminated(|| run(a))
}

fn run(a: Args) -> anyhow::Result<()> {
    let enc = models::encoder::load_by_name(&a.encoder, &a.weights, models::cpu_device()).permanent()?;
    let ctx = a.common.context("encoder")?;
    let frames = ctx.subscriber::<DepthFrameHeader>(a.common.topic(topics::KEYFRAMES)?)?;
    let per = enc.tokens_per_frame() * enc.token_dim();
    let mut out = ctx.publisher(a.common.topic(topics::EMBEDDINGS)?, PublisherOptions { max_payload: per })?;
    let mut seq = 0u64;
    loop {
        ctx.wait(Duration::from_secs(1))?;
        loop {
            let mut batch = vec![];
            while batch.len() < a.batch.max(1) {
                let Some(m) = frames.try_recv()? else { break };
                let h = *m.header();
                h.validate(m.payload()).with_context(|| format!("topic {}: keyframe {}", frames.topic(), h.header.seq))?;
                batch.push((h, m.payload().to_vec()));
            }
            if batch.is_empty() {
                break;
            }
            for (h, tokens) in crate::encoder_node::embed(enc.as_ref(), &batch, seq)? {
                seq += 1;
                out.publish(&h, &tokens)?;
            }
        }
    }
}
