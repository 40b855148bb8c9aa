//! Plays a recorded depth sequence in the TUM RGB-D layout (see `nodes::tum`) onto the depth
//! and pose topics, in place of `sim_camera`: the template for a real depth camera plus
//! odometry.

use crate::Permanently as _;
use anyhow::Context as _;
use clap::Parser;
use messages::{topics, CameraIntrinsics, DepthFrameHeader, EpisodeEvent, EpisodeEventKind, Header, Name32, RobotPose};
use std::time::Duration;
use transport::PublisherOptions;

#[derive(Parser)]
#[command(about = "Replays a TUM RGB-D layout depth sequence (16-bit PNG / 5000, groundtruth.txt)")]
struct Args {
    #[command(flatten)]
    common: crate::Common,
    /// The sequence directory (depth.txt, groundtruth.txt, depth/*.png).
    #[arg(long)]
    sequence: std::path::PathBuf,
    /// Playback rate (frames per second; 0: the recorded timing).
    #[arg(long, default_value_t = 30.0)]
    rate_hz: f64,
    /// Pinhole intrinsics of the recorded camera (default: the simulator's 110-degree camera).
    #[arg(long, value_delimiter = ',')]
    fx_fy_cx_cy: Option<Vec<f64>>,
    /// Robot base height below the camera (m): the published robot pose is the camera pose
    /// lowered by this much.
    #[arg(long, default_value_t = 0.6)]
    camera_height_m: f64,
}

/// Runs the node with command-line `args` (the first is the program name).
pub fn main_from<I: IntoIterator<Item = std::ffi::OsString>>(args: I) -> anyhow::Result<()> {
    let a = Args::parse_from(args);
    crate::run_until_terminated(|| run(a))
}

fn run(a: Args) -> anyhow::Result<()> {
    let frames = crate::tum::read_sequence(&a.sequence).permanent()?;
    anyhow::ensure!(!frames.is_empty(), "{}: no depth frame has a ground-truth pose within 20 ms", a.sequence.display());
    let k = sim::CameraConfig::default().intrinsics;
    let intr = a.fx_fy_cx_cy.clone().unwrap_or_else(|| vec![k.fx, k.fy, k.cx, k.cy]);
    let [fx, fy, cx, cy] = intr.as_slice() else { anyhow::bail!("--fx-fy-cx-cy: expected four numbers") };
    let (w0, h0, _) = crate::tum::read_depth_png(&frames[0].depth)?;
    let ctx = a.common.context("depth_replay")?;
    let c = &a.common;
    let mut depth_pub = ctx.publisher(c.topic(topics::DEPTH)?, PublisherOptions { max_payload: (w0 * h0) as usize })?;
    let mut pose_pub = ctx.publisher(c.topic(topics::ROBOT_POSE)?, PublisherOptions::default())?;
    let mut events = ctx.publisher(c.topic(topics::EPISODE_EVENTS)?, PublisherOptions::default())?;
    let clock = a.common.clock()?;
    ctx.sleep(Duration::from_millis(500))?;
    for (i, f) in frames.iter().enumerate() {
        let (w, h, d) = crate::tum::read_depth_png(&f.depth)?;
        let seq = i as u64 + 1;
        let stamp_ns = (f.stamp_s * 1e9) as u64;
        let header = DepthFrameHeader {
            header: Header { seq, stamp_ns, frame_id: Name32::new("camera_optical") },
            intrinsics: CameraIntrinsics { width: w, height: h, fx: *fx, fy: *fy, cx: *cx, cy: *cy },
            world_from_camera: f.world_from_camera,
        };
        header.validate(&d).with_context(|| format!("{}", f.depth.display()))?;
        depth_pub.publish(&header, &d)?;
        let mut base = f.world_from_camera;
        base.position_m[2] -= a.camera_height_m;
        pose_pub
            .publish(&RobotPose { header: Header { frame_id: Name32::new("base_link"), ..header.header }, world_from_base: base, ..Default::default() }, &[])?;
        let dt = if a.rate_hz > 0.0 { 1.0 / a.rate_hz } else { frames.get(i + 1).map_or(0.0, |n| (n.stamp_s - f.stamp_s).max(0.0)) };
        ctx.sleep(Duration::from_secs_f64(dt))?;
    }
    eprintln!("depth_replay: played {} frames of {}", frames.len(), a.sequence.display());
    let last_ns = frames.last().map_or(0, |f| (f.stamp_s * 1e9) as u64);
    let ev = EpisodeEvent {
        header: crate::header_after(0, &clock, last_ns, "map"),
        kind: EpisodeEventKind::ContextReady,
        steps: frames.len() as u32,
        ..Default::default()
    };
    // Stay up (a driver would keep streaming) until the stack stops, repeating the event
    // once a second (latched: a node that starts or restarts later hears it).
    loop {
        events.publish(&ev, &[])?;
        ctx.sleep(Duration::from_secs(1))?;
    }
}
