//! Simulated depth camera and base. See `crate::sim_camera`.

use crate::sim_camera::{RobotState, SimCamera};
use crate::Permanently as _;
use crate::{pose2, Common};
use anyhow::Context as _;
use clap::Parser;
use messages::{topics, ActionChunk, EpisodeEvent, EpisodeEventKind};
use std::time::Duration;
use transport::PublisherOptions;

#[derive(Parser)]
#[command(about = "Simulated depth camera on a discrete-action base")]
struct Args {
    #[command(flatten)]
    common: Common,
    /// World: procgen:val:IDX, procgen:train:IDX or map:PATH.yaml.
    #[arg(long, default_value = "procgen:val:0")]
    world: String,
    /// A recorded exploration to play out first: a bag set file and the bag's index in it.
    #[arg(long)]
    bags: Option<std::path::PathBuf>,
    #[arg(long, default_value_t = 0)]
    bag: usize,
    /// Frames per second of the exploration playback.
    #[arg(long, default_value_t = 50.0)]
    playback_hz: f64,
    /// Start pose `x,y,heading` (default: the bag's first pose, or the world's first free cell).
    #[arg(long, value_delimiter = ',')]
    start: Vec<f64>,
    /// Depth noise (the camera's z^2 model).
    #[arg(long)]
    noise: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Real-time factor of the playback on `--clock sim`: 5 plays the exploration five times
    /// as fast, in the same simulation time (each step still one frame period).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Re-publish the current frame at this rate while idle (0: only after actions).
    #[arg(long, default_value_t = 2.0)]
    idle_hz: f64,
    /// Keep the simulated robot's state (pose, frame number) in this file, rewritten after
    /// every frame once the exploration is played out; a restarted camera (`VNT_RESTART` > 0)
    /// resumes from it
    /// instead of replaying the exploration: the robot does not teleport because its driver
    /// crashed.
    #[arg(long)]
    state_file: Option<std::path::PathBuf>,
}

/// Runs the node with command-line `args` (the first is the program name).
pub fn main_from<I: IntoIterator<Item = std::ffi::OsString>>(args: I) -> anyhow::Result<()> {
    let a = Args::parse_from(args);
    crate::run_until_terminated(|| run(a))
}

fn run(a: Args) -> anyhow::Result<()> {
    let world = crate::load_world(&a.world).permanent()?;
    let playback: Vec<sim::Pose2> = match &a.bags {
        Some(path) => {
            let set = sim::bags::BagSet::load(path).permanent()?;
            let bag = set.bags.get(a.bag).with_context(|| format!("{}: no bag {} (it has {})", path.display(), a.bag, set.bags.len()))?;
            if bag.world != world.name {
                anyhow::bail!("{}: bag {} was recorded in world {}, not {} (--world {})", path.display(), a.bag, bag.world, world.name, a.world);
            }
            (0..bag.poses.len()).map(|i| bag.pose(i)).collect()
        }
        None => vec![],
    };
    let start = match a.start.as_slice() {
        [x, y, h] => sim::Pose2::new(*x, *y, *h),
        [] => playback.first().copied().unwrap_or_else(|| first_free(&world)),
        other => anyhow::bail!("--start {other:?}: expected x,y,heading"),
    };
    let mut cam = SimCamera::new(world, start, sim::CameraConfig::default(), a.seed, a.noise);
    let restored = match &a.state_file {
        Some(p) if crate::restart_count() > 0 && p.exists() => {
            let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
            Some(RobotState::parse(&bytes, &cam, playback.len()).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?)
        }
        // A first start owns no state yet: an earlier launch's file must not be taken for
        // this run's if the camera dies before its playback is over.
        Some(p) if crate::restart_count() == 0 && p.exists() => {
            std::fs::remove_file(p).with_context(|| format!("removing the earlier run's {}", p.display()))?;
            None
        }
        _ => None,
    };
    if let Some(s) = &restored {
        s.apply(&mut cam);
        eprintln!("sim_camera: restarted; resuming at frame {} from {}", s.seq, a.state_file.as_ref().map(|p| p.display().to_string()).unwrap_or_default());
    }
    let ctx = a.common.context("sim_camera")?;
    let c = &a.common;
    let mut depth_pub = ctx.publisher(c.topic(topics::DEPTH)?, PublisherOptions { max_payload: cam.pixels() })?;
    let mut pose_pub = ctx.publisher(c.topic(topics::ROBOT_POSE)?, PublisherOptions::default())?;
    let mut events = ctx.publisher(c.topic(topics::EPISODE_EVENTS)?, PublisherOptions::default())?;
    let actions = ctx.subscriber::<ActionChunk>(c.topic(topics::ROBOT_ACTION)?)?;
    let resets = ctx.subscriber(c.topic(topics::ROBOT_RESET)?)?;
    // On simulation time this camera is the stack's clock: one frame period per simulated
    // step (an exploration frame, an action, a reset), none for a frame only repeated.
    let clock = a.common.clock()?;
    anyhow::ensure!(a.speed > 0.0 && a.speed.is_finite(), "--speed {}: expected a positive real-time factor", a.speed);
    anyhow::ensure!(a.speed == 1.0 || clock.is_sim(), "--speed {} needs --clock sim: on the wall clock the playback is real time", a.speed);
    if let Some(s) = &restored {
        clock.observe(s.sim_time_ns);
    }
    let frame_ns = (1e9 / a.playback_hz.max(1e-3)) as u64;
    let n_playback = playback.len();
    let mut state_file = a.state_file.clone().map(|p| crate::StateFile::new(p, false));
    // `save`: the state is written only once the exploration has been played out, so that a
    // camera restarted during the playback plays it again instead of skipping the rest.
    let mut publish = |cam: &mut SimCamera, save: bool, step: bool| -> anyhow::Result<()> {
        if step {
            clock.advance_ns(frame_ns);
        }
        let o = cam.observe(&clock);
        // On disk before anyone sees the pose: a controller may act on it at once, and a
        // camera restarted then must not run the command that produced it a second time.
        if let Some(f) = state_file.as_mut().filter(|_| save) {
            let state = RobotState { sim_time_ns: if clock.is_sim() { clock.now_ns() } else { 0 }, ..RobotState::of(cam, n_playback) };
            f.write(&serde_json::to_vec(&state)?);
        }
        // The pose first: the controller waits for it, and the frame wakes three subscribers.
        pose_pub.publish(&o.pose, &[])?;
        depth_pub.publish(&o.depth, &o.pixels_m)?;
        Ok(())
    };
    // Give subscribers a moment to connect before the playback starts.
    ctx.sleep(Duration::from_millis(500))?;
    let period = Duration::from_secs_f64(1.0 / a.playback_hz.max(1e-3) / a.speed);
    if restored.is_none() {
        for p in &playback {
            cam.teleport(*p);
            publish(&mut cam, false, true)?;
            ctx.sleep(period)?;
        }
    }
    let ready =
        EpisodeEvent { header: crate::header(0, &clock, "map"), kind: EpisodeEventKind::ContextReady, steps: playback.len() as u32, ..Default::default() };
    if !playback.is_empty() {
        if restored.is_none() {
            eprintln!("sim_camera: played {} exploration frames", playback.len());
        }
        events.publish(&ready, &[])?;
    }
    publish(&mut cam, true, true)?;
    let idle = if a.idle_hz > 0.0 { Duration::from_secs_f64(1.0 / a.idle_hz) } else { Duration::from_secs(3600) };
    loop {
        let woke = ctx.wait(idle)?;
        // A reset is answered with a frame from the new pose; every action with its own frame.
        let mut reset = false;
        while let Some(r) = resets.try_recv()? {
            let to = pose2(&r.header().world_from_base);
            // A reset re-sent to where the robot already is repeats the frame, not a step.
            reset |= cam.pose != to;
            cam.teleport(to);
        }
        while let Some(m) = actions.try_recv()? {
            let chunk = *m.header();
            chunk.validate().with_context(|| format!("topic {}: invalid action chunk", actions.topic()))?;
            let acts = chunk
                .actions()
                .iter()
                .map(|&i| sim::Action::from_index(i as usize).with_context(|| format!("topic {}: unknown action {i}", actions.topic())))
                .collect::<anyhow::Result<Vec<_>>>()?;
            if cam.command(chunk.header.stamp_ns) {
                // One frame per action, as the simulator steps.
                for &act in &acts {
                    cam.execute(act);
                    publish(&mut cam, true, true)?;
                }
            } else {
                // The last command re-sent: its pose again, not a second execution.
                publish(&mut cam, true, false)?;
            }
        }
        if reset || !woke {
            publish(&mut cam, true, reset)?;
        }
        // Latched: repeated while idle, so that a node that (re)starts later hears it.
        if !woke && !playback.is_empty() {
            events.publish(&ready, &[])?;
        }
    }
}

fn first_free(world: &sim::World) -> sim::Pose2 {
    let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
    let comp = nav.largest_component().unwrap_or(0);
    sim::episodes::random_free_point(&nav, comp, &mut sim::rng::Rng::new(0)).map(|(x, y)| sim::Pose2::new(x, y, 0.0)).unwrap_or(sim::Pose2::new(0.0, 0.0, 0.0))
}
