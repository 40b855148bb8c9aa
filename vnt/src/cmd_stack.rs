//! The stack verbs: `vnt launch`, `vnt node`, `vnt log`, `vnt monitor`, and the demo stack.

use crate::bench_ipc::percentile;
use anyhow::Context as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The demo manifest, embedded so that `vnt demo` needs nothing but the repository data.
pub const DEMO_MANIFEST: &str = include_str!("../../launch/sim_nav.toml");

/// The demo stack as a checked plan, to adjust with [`launch::Plan::set_arg`].
pub(crate) fn demo_plan() -> anyhow::Result<launch::Plan> {
    Ok(launch::parse(DEMO_MANIFEST, "launch/sim_nav.toml (embedded)", std::path::Path::new("."), &launch::manifest::resolve_program)?)
}

#[derive(clap::Args)]
pub struct LaunchArgs {
    /// The stack manifest (TOML).
    pub manifest: PathBuf,
    /// Check the manifest and print the plan without starting anything.
    #[arg(long)]
    pub check: bool,
    /// Write this run's files (`${run_dir}` in the manifest) into DIR, which must not exist
    /// or be empty, instead of a new directory under the manifest's `stack.run_dir`.
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
}

pub(crate) fn run_plan(plan: &launch::Plan) -> anyhow::Result<i32> {
    let stop = launch::termination_flag().context("installing the SIGINT/SIGTERM handler")?;
    let t0 = Instant::now();
    let outcome = launch::supervise(plan, &stop, &mut |m| eprintln!("launch [{:7.2}s]: {m}", t0.elapsed().as_secs_f64()))?;
    eprintln!("launch: {outcome:?} after {:.1} s", t0.elapsed().as_secs_f64());
    Ok(outcome.exit_code())
}

pub fn launch(a: LaunchArgs) -> anyhow::Result<()> {
    let mut plan = launch::load(&a.manifest)?;
    if let Some(d) = a.run_dir {
        plan.run_dir = Some(launch::RunDir::Exactly(d));
    }
    if a.check {
        for n in &plan.nodes {
            println!("{:16} {} {}", n.name, n.program.display(), n.args.join(" "));
        }
        return Ok(());
    }
    std::process::exit(run_plan(&plan)?);
}

/// The demo stack from the embedded manifest, on the chosen validation bag, then the
/// top-down pictures of the paths.
pub fn demo_stack(a: crate::cmd_demo::DemoArgs) -> anyhow::Result<()> {
    let bags = pipeline::bags::BagSet::load(&a.bags)?;
    let bag = bags.bags.get(a.bag).with_context(|| format!("--bag {}: {} has {} bags", a.bag, a.bags.display(), bags.bags.len()))?;
    let mut plan = demo_plan()?;
    let (world, bags_file) = (format!("procgen:val:{}", bag.world_index), a.bags.display().to_string());
    let (weights, encoder) = (a.weights.display().to_string(), a.encoder.display().to_string());
    for (node, flag, value) in [
        ("sim_camera", "--world", &world),
        ("sim_camera", "--bags", &bags_file),
        ("sim_camera", "--bag", &a.bag.to_string()),
        ("encoder", "--weights", &encoder),
        ("planner", "--weights", &weights),
        ("controller", "--bags", &bags_file),
        ("controller", "--episodes", &a.episode_set.display().to_string()),
        ("controller", "--bag", &a.bag.to_string()),
        ("logger", "--map", &world),
    ] {
        plan.set_arg(node, flag, value.as_str())?;
    }
    for (key, value) in [("planner", &weights), ("encoder", &encoder), ("bags", &bags_file)] {
        plan.set_keyed_arg("logger", "--digest", key, value.as_str())?;
    }
    if let Some(n) = a.episodes {
        plan.set_arg("controller", "--limit", n.to_string())?;
    }
    // Made here rather than by the launcher, so that the files can be read back after it.
    let run = launch::rundir::fresh_under(std::path::Path::new("runs/demo"))?;
    plan.run_dir = Some(launch::RunDir::Exactly(run.clone()));
    let code = run_plan(&plan)?;
    if code == 0 {
        let log = run.join("log.mcap");
        if let Ok(i) = nodes::logger::info(&log) {
            eprintln!("demo: {} holds {} messages on {} topics (finished: {})", log.display(), i.messages, i.channels.len(), i.finished);
        }
        draw_paths(&bags, &a.episode_set, a.bag, &run.join("results.json"), a.out.as_deref().unwrap_or(&run))?;
    }
    std::process::exit(code);
}

/// Draws every episode of a controller results file: keyframes (blue), expert (orange),
/// planner (magenta).
fn draw_paths(
    bags: &pipeline::bags::BagSet,
    episode_set: &std::path::Path,
    bag_index: usize,
    results: &std::path::Path,
    out: &std::path::Path,
) -> anyhow::Result<()> {
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(results).with_context(|| format!("reading {}", results.display()))?)?;
    let bag = &bags.bags[bag_index];
    let world = bags.world(bag.world_index);
    let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let eps = v["episodes"].as_array().cloned().unwrap_or_default();
    let paths = v["paths"].as_array().cloned().unwrap_or_default();
    let set = pipeline::bags::EpisodeSet::load(episode_set).ok();
    for (e, p) in eps.iter().zip(paths) {
        let id = e["id"].as_str().unwrap_or("episode");
        let Some(ep) = set.as_ref().and_then(|s| s.episodes.iter().find(|x| x.id == id)) else { continue };
        let path: Vec<sim::Pose2> =
            p.as_array().into_iter().flatten().filter_map(|q| Some(sim::Pose2::new(q[0].as_f64()?, q[1].as_f64()?, q[2].as_f64()?))).collect();
        pipeline::eval::draw_episode(&world, &nav, bag, ep, &path, &out.join(format!("{id}.png")))?;
    }
    eprintln!("demo: paths drawn in {}/<episode>.png (orange: expert, magenta: VNT-PA, blue: keyframes)", out.display());
    Ok(())
}

#[derive(clap::Subcommand)]
pub enum LogCmd {
    /// Summarises an MCAP log: topics, schemas, counts, time range.
    Info { file: PathBuf },
    /// Salvages every intact chunk of a damaged or cut MCAP log into a new, finished file.
    Recover { file: PathBuf, out: PathBuf },
}

pub fn log(c: LogCmd) -> anyhow::Result<()> {
    match c {
        LogCmd::Info { file } => {
            let i = nodes::logger::info(&file)?;
            println!("{}", serde_json::to_string_pretty(&i)?);
            Ok(())
        }
        LogCmd::Recover { file, out } => {
            let s = nodes::logger::recover(&file, &out)?;
            eprintln!(
                "recovered {} messages in {} chunks and {} metadata records from {} into {}; {} damaged ranges skipped",
                s.messages,
                s.chunks,
                s.metadata,
                file.display(),
                out.display(),
                s.damaged.len()
            );
            println!("{}", serde_json::to_string_pretty(&s)?);
            Ok(())
        }
    }
}

#[derive(clap::Args)]
pub struct MonitorArgs {
    /// The stack: on this host by default, or through the robot's bridge with
    /// `--connect tcp/192.168.1.20:7447`.
    #[command(flatten)]
    pub at: crate::stack_args::StackArgs,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Also show the rate of these topics (NAME or NAME:TYPE, repeatable).
    #[arg(long)]
    pub topic: Vec<String>,
}

/// The next message of `sub`; a malformed one (a bad peer on the network) is skipped and
/// reported through `rejects`: a read-only monitor never goes down for what another sent.
fn next_message<T: transport::Message>(sub: &transport::Subscriber<T>, rejects: &mut nodes::Throttle) -> anyhow::Result<Option<transport::Received<T>>> {
    loop {
        match sub.try_recv() {
            Err(e @ transport::TransportError::Decode { .. }) => {
                let k = rejects.total + 1;
                rejects.hit(|| format!("monitor: {e}; skipped (#{k})")).iter().for_each(|l| eprintln!("{l}"));
            }
            r => return Ok(r?),
        }
    }
}

/// The monitor's reports of malformed messages: a few lines every few seconds at most.
fn monitor_rejects() -> nodes::Throttle {
    nodes::Throttle::new("monitor: malformed messages", 10, Duration::from_secs(2))
}

/// Counts the messages of one topic that arrived since the last call.
type Counter = Box<dyn FnMut() -> anyhow::Result<u64>>;

fn counter<T: transport::Message>(ctx: &transport::Context, name: &'static str, ty: &str) -> anyhow::Result<Counter> {
    let sub = ctx.subscriber::<T>(nodes::topic_of(name, ty))?;
    let mut rejects = monitor_rejects();
    Ok(Box::new(move || {
        let mut n = 0;
        while next_message(&sub, &mut rejects)?.is_some() {
            n += 1;
        }
        Ok(n)
    }))
}

/// Watches a stack (read-only: it only subscribes), on this host or from another machine
/// through the stack's bridge.
pub fn monitor(a: MonitorArgs) -> anyhow::Result<()> {
    use messages::topics;
    let (ctx, stack) = a.at.join("monitor")?;
    let endpoint = a.at.connect.clone().unwrap_or_else(|| "this host".into());
    let mut extra = vec![];
    for spec in &a.topic {
        let (name, ty) = nodes::parse_topic(spec)?;
        extra.push((name, nodes::dispatch!(ty, counter(&ctx, name, ty))?, 0u64));
    }
    let pose = ctx.subscriber(topics::ROBOT_POSE)?;
    let events = ctx.subscriber(topics::EPISODE_EVENTS)?;
    let chunks = ctx.subscriber(topics::ACTIONS)?;
    let goals = ctx.subscriber(topics::GOAL)?;
    // Planner latency: a chunk carries its goal request's sequence number, and both are
    // stamped by the robot's clock.
    let mut goal_stamps: std::collections::VecDeque<(u64, u64)> = Default::default();
    let mut latencies_ms: Vec<f64> = vec![];
    let mut path_m = 0.0f64;
    let mut prev_xy: Option<[f64; 2]> = None;
    let preview = ctx.subscriber(messages::Topic::<messages::DepthFrameHeader>::stream("camera/depth/preview"))?;
    let t0 = Instant::now();
    let mut counts = [0u64; 4];
    let mut last_tick = Instant::now();
    let (mut last_pose, mut last_event, mut last_preview) = (None, None, None);
    let mut latched: Vec<(messages::EpisodeEventKind, u32, bool)> = vec![];
    let mut heard_anything = false;
    let mut hinted = false;
    let mut rejects = monitor_rejects();
    loop {
        if a.seconds.is_some_and(|s| t0.elapsed().as_secs_f64() >= s) {
            break;
        }
        match ctx.wait(Duration::from_millis(200)) {
            Err(transport::TransportError::Terminated) => break,
            r => {
                r?;
            }
        }
        while let Some(m) = next_message(&pose, &mut rejects)? {
            counts[0] += 1;
            let p = *m.header();
            let xy = [p.world_from_base.position_m[0], p.world_from_base.position_m[1]];
            if let Some(q) = prev_xy {
                let step = (xy[0] - q[0]).hypot(xy[1] - q[1]);
                // A jump is a reset (a new episode's start), not travel.
                if step < 1.0 {
                    path_m += step;
                }
            }
            prev_xy = Some(xy);
            last_pose = Some(p);
        }
        while let Some(m) = next_message(&goals, &mut rejects)? {
            let g = *m.header();
            goal_stamps.push_back((g.header.seq, g.header.stamp_ns));
            if goal_stamps.len() > 256 {
                goal_stamps.pop_front();
            }
        }
        while let Some(m) = next_message(&events, &mut rejects)? {
            counts[1] += 1;
            let e = *m.header();
            if e.kind == messages::EpisodeEventKind::Started {
                path_m = 0.0;
            }
            // The context markers are repeated for late joiners: say each once.
            use messages::EpisodeEventKind::{ContextComplete, ContextReady, KeyframesSelected};
            if matches!(e.kind, ContextReady | KeyframesSelected | ContextComplete) {
                if latched.contains(&(e.kind, e.steps, e.success)) {
                    continue;
                }
                latched.push((e.kind, e.steps, e.success));
            }
            println!("episode {}: {:?} success={} steps={} spl={:.3} path={:.2} m", e.goal_id, e.kind, e.success, e.steps, e.spl, path_m);
            last_event = Some(e);
        }
        while let Some(m) = next_message(&chunks, &mut rejects)? {
            counts[2] += 1;
            let c = *m.header();
            if let Some(&(_, t)) = goal_stamps.iter().find(|(seq, _)| *seq == c.header.seq) {
                latencies_ms.push(c.header.stamp_ns.saturating_sub(t) as f64 / 1e6);
            }
        }
        while let Some(m) = next_message(&preview, &mut rejects)? {
            counts[3] += 1;
            let valid = m.payload().iter().filter(|d| **d > 0.0).count();
            let mean = m.payload().iter().filter(|d| **d > 0.0).sum::<f32>() / valid.max(1) as f32;
            last_preview = Some((m.header().intrinsics.width, m.header().intrinsics.height, mean));
        }
        rejects.flush().iter().for_each(|l| eprintln!("{l}"));
        for (_, count, n) in extra.iter_mut() {
            *n += count()?;
        }
        heard_anything |= counts.iter().any(|&c| c > 0) || extra.iter().any(|e| e.2 > 0);
        if !heard_anything && !hinted && t0.elapsed() >= Duration::from_secs(3) {
            hinted = true;
            // This monitor is itself a live node of the stack: count that stack only if some
            // other node of it is alive.
            let others = ctx.live_nodes(Duration::from_millis(500)).unwrap_or_default().iter().any(|n| n != ctx.node());
            let stacks: Vec<String> = ctx.live_stacks(Duration::from_millis(500)).unwrap_or_default().into_iter().filter(|s| *s != stack || others).collect();
            if a.at.connect.is_some() {
                eprintln!("{}", silent_stack_hint(&stack, &endpoint, &stacks));
            } else if others {
                eprintln!("monitor: stack `{stack}` is up on this host but has published nothing monitored in 3 s");
            } else {
                eprintln!("monitor: no live node of stack `{stack}` on this host (pass --stack NAME, or --connect a robot's bridge)");
            }
        }
        if last_tick.elapsed() >= Duration::from_secs(1) {
            let dt = last_tick.elapsed().as_secs_f64();
            let p = last_pose
                .map(|p| format!("x={:.2} y={:.2} yaw={:.2}", p.world_from_base.position_m[0], p.world_from_base.position_m[1], p.world_from_base.yaw()))
                .unwrap_or_else(|| "-".into());
            let pv = last_preview.map(|(w, h, m)| format!("{w}x{h} mean {m:.2} m")).unwrap_or_else(|| "-".into());
            let live = ctx
                .live_nodes(Duration::from_millis(300))
                .map(|v| v.into_iter().filter(|n| n != ctx.node()).collect::<Vec<_>>().join(","))
                .unwrap_or_else(|e| format!("? ({e})"));
            println!("[{:6.1}s] nodes: {live}", t0.elapsed().as_secs_f64());
            println!(
                "[{:6.1}s] pose {:5.1} Hz ({p}, path {path_m:.1} m) | plans {:4.1} Hz, latency {} | preview {:4.1} Hz ({pv}) | last episode {}",
                t0.elapsed().as_secs_f64(),
                counts[0] as f64 / dt,
                counts[2] as f64 / dt,
                if latencies_ms.is_empty() {
                    "-".to_string()
                } else {
                    format!("p50 {:.1} ms max {:.1} ms", percentile(&mut latencies_ms, 0.5), percentile(&mut latencies_ms, 1.0))
                },
                counts[3] as f64 / dt,
                last_event.map(|e| format!("{} {:?}", e.goal_id, e.kind)).unwrap_or_else(|| "-".into())
            );
            if !extra.is_empty() {
                let rates: Vec<String> = extra.iter().map(|(name, _, n)| format!("{name} {:.1} Hz", *n as f64 / dt)).collect();
                println!("[{:6.1}s] {}", t0.elapsed().as_secs_f64(), rates.join(" | "));
            }
            extra.iter_mut().for_each(|e| e.2 = 0);
            counts = [0; 4];
            latencies_ms.clear();
            last_tick = Instant::now();
        }
    }
    Ok(())
}

/// What to tell a user who hears nothing from `stack`, given the stacks seen alive.
fn silent_stack_hint(stack: &str, endpoint: &str, live: &[String]) -> String {
    match live {
        [] => format!("monitor: nothing heard from stack `{stack}` at {endpoint} in 3 s, and no stack has live nodes there"),
        s if s.iter().any(|x| x == stack) => format!("monitor: stack `{stack}` is up at {endpoint} but has published nothing monitored in 3 s"),
        s => format!("monitor: nothing from stack `{stack}` at {endpoint}; stacks alive there: {} (pass --stack NAME)", s.join(", ")),
    }
}
