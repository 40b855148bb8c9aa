//! Teacher node: labels every chunk the planner answers with an expert's chunk from the same
//! pose to the same goal (`planner/labels`), for a planner that learns (`planner --learn`).
//! See `crate::teacher`.

use crate::teacher::{GeodesicExpert, MapExpert, Pinhole};
use crate::Common;
use crate::Permanently as _;
use clap::Parser;
use messages::{topics, ActionChunk, ActionLabel, DepthFrameHeader, EpisodeEvent, EpisodeEventKind, Goal, Name32, MAX_CHUNK};
use std::collections::BTreeMap;
use std::time::Duration;
use transport::PublisherOptions;

#[derive(Parser)]
#[command(about = "Teacher: expert action chunks for the states the robot visits (planner/labels)")]
struct Args {
    #[command(flatten)]
    common: Common,
    /// `octomap`: OctoMap + A* over the exploration's keyframes (no ground truth);
    /// `geodesic`: the simulator's expert on the true map of `--world`.
    #[arg(long, default_value = "octomap")]
    expert: String,
    /// The world of the geodesic expert (a world spec, as `sim_camera --world`).
    #[arg(long)]
    world: Option<String>,
    /// Actions per label (the planner's H).
    #[arg(long, default_value_t = 8)]
    horizon: usize,
    /// Only label the goals whose ids lie in `FIRST..=LAST` (the others, e.g. the episodes an
    /// adaptation run scores before and after, are never trained on).
    #[arg(long, value_parser = crate::goal_range)]
    label_goals: Option<(u64, u64)>,
    /// The map expert casts a ray from every `N`-th pixel each way (4: about 40 ms a
    /// keyframe here, so the map keeps up with an exploration played at 100 Hz).
    #[arg(long, default_value_t = 4)]
    pixel_stride: usize,
}

// Boxed: both hold grids and maps on the heap, one of them per node.
enum Expert {
    Geodesic(Box<GeodesicExpert>),
    Map(Box<MapExpert>),
}

impl Expert {
    fn name(&self) -> &'static str {
        match self {
            Expert::Geodesic(_) => "geodesic",
            Expert::Map(_) => "octomap-astar",
        }
    }
}

/// Runs the node with command-line `args` (the first is the program name).
pub fn main_from<I: IntoIterator<Item = std::ffi::OsString>>(args: I) -> anyhow::Result<()> {
    let a = Args::parse_from(args);
    crate::run_until_terminated(|| run(a))
}

fn run(a: Args) -> anyhow::Result<()> {
    anyhow::ensure!((1..=MAX_CHUNK).contains(&a.horizon), "--horizon must be 1 to {MAX_CHUNK}, got {}", a.horizon);
    let mut expert = match (a.expert.as_str(), &a.world) {
        ("geodesic", Some(w)) => Expert::Geodesic(Box::new(GeodesicExpert::new(&crate::load_world(w).permanent()?))),
        ("geodesic", None) => anyhow::bail!("--expert geodesic needs --world (the map it plans on)"),
        ("octomap", _) => Expert::Map(Box::new(MapExpert::new(sim::CameraConfig::default().max_range_m, a.pixel_stride.max(1)))),
        (other, _) => anyhow::bail!("--expert {other:?}: expected octomap or geodesic"),
    };
    let ctx = a.common.context("teacher")?;
    let c = &a.common;
    let chunks = ctx.subscriber::<ActionChunk>(c.topic(topics::ACTIONS)?)?;
    let goals = ctx.subscriber::<Goal>(c.topic(topics::GOAL)?)?;
    let events = ctx.subscriber::<EpisodeEvent>(c.topic(topics::EPISODE_EVENTS)?)?;
    let keyframes = match &expert {
        Expert::Map(_) => Some(ctx.subscriber::<DepthFrameHeader>(c.topic(topics::KEYFRAMES)?)?),
        Expert::Geodesic(_) => None,
    };
    let mut out = ctx.publisher(c.topic(topics::LABELS)?, PublisherOptions::default())?;
    let clock = a.common.clock()?;
    let mut goal_of: BTreeMap<u64, [f64; 2]> = BTreeMap::new();
    let mut exploration_end: Option<u64> = None;
    let (mut labelled, mut unlabelled, mut seq) = (0u64, 0u64, 0u64);
    let (t0, mut fused_reported) = (std::time::Instant::now(), false);
    loop {
        ctx.wait(Duration::from_secs(1))?;
        while let Some(m) = events.try_recv()? {
            let e = *m.header();
            if e.kind == EpisodeEventKind::ContextReady && exploration_end != Some(e.steps as u64) {
                exploration_end = Some(e.steps as u64);
                if let Expert::Map(x) = &expert {
                    eprintln!("teacher: exploration of {} frames announced; {} keyframes in the map", e.steps, x.frames);
                }
            }
        }
        if let (Some(sub), Expert::Map(x)) = (&keyframes, &mut expert) {
            while let Some(m) = sub.try_recv()? {
                let h = *m.header();
                if let Err(e) = h.validate(m.payload()) {
                    eprintln!("teacher: topic {}: keyframe {} rejected: {e}", sub.topic(), h.header.seq);
                    continue;
                }
                // The map is the exploration's, as a robot maps a building before it is sent
                // on errands; later views are not fused.
                if exploration_end.is_some_and(|end| h.header.seq > end) {
                    continue;
                }
                let k = h.intrinsics;
                let p = &h.world_from_camera;
                x.add_frame(m.payload(), Pinhole { width: k.width, fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy }, p.position_m, p.yaw());
            }
            if exploration_end.is_some() && !fused_reported {
                eprintln!("teacher: map of {} exploration keyframes fused after {:.1} s", x.frames, t0.elapsed().as_secs_f64());
                fused_reported = true;
            }
        }
        while let Some(m) = goals.try_recv()? {
            let g = *m.header();
            if g.validate().is_ok() {
                goal_of.insert(g.goal_id, g.position_m);
                // Goals of long ago are not asked about again.
                while goal_of.len() > 1024 {
                    goal_of.pop_first();
                }
            }
        }
        while let Some(m) = chunks.try_recv()? {
            let ch = *m.header();
            if a.label_goals.is_some_and(|(lo, hi)| !(lo..=hi).contains(&ch.goal_id)) {
                continue;
            }
            let Some(&goal) = goal_of.get(&ch.goal_id) else {
                unlabelled += 1;
                continue;
            };
            let p = &ch.world_from_base;
            let from = sim::Pose2::new(p.position_m[0], p.position_m[1], p.yaw());
            let actions = match &mut expert {
                Expert::Geodesic(x) => x.chunk(from, goal, a.horizon),
                Expert::Map(x) => x.chunk(from, goal, a.horizon),
            };
            let Some(actions) = actions else {
                unlabelled += 1;
                continue;
            };
            seq += 1;
            let mut label = ActionLabel {
                header: crate::header_after(seq, &clock, ch.header.stamp_ns, "map"),
                goal_id: ch.goal_id,
                request_seq: ch.header.seq,
                goal_m: goal,
                world_from_base: ch.world_from_base,
                len: actions.len() as u32,
                teacher: Name32::new(expert.name()),
                ..Default::default()
            };
            label.actions[..actions.len()].copy_from_slice(&actions);
            out.publish(&label, &[])?;
            labelled += 1;
            if labelled.is_power_of_two() {
                eprintln!("teacher: {labelled} labels published ({unlabelled} queries had no label)");
            }
        }
    }
}
