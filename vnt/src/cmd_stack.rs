//! The stack verbs: `vnt launch`, `vnt node`, `vnt log`, `vnt monitor`, and the demo stack.

use anyhow::Context as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The demo manifest, embedded so that `vnt demo` needs nothing but the repository data.
pub const DEMO_MANIFEST: &str = include_str!("../../launch/sim_nav.toml");

#[derive(clap::Args)]
pub struct LaunchArgs {
    /// The stack manifest (TOML).
    pub manifest: PathBuf,
    /// Check the manifest and print the plan without starting anything.
    #[arg(long)]
    pub check: bool,
}

fn run_plan(plan: &launch::Plan) -> anyhow::Result<i32> {
    let stop = launch::termination_flag().context("installing the SIGINT/SIGTERM handler")?;
    let t0 = Instant::now();
    let outcome = launch::supervise(plan, &stop, &mut |m| eprintln!("launch [{:7.2}s]: {m}", t0.elapsed().as_secs_f64()))?;
    eprintln!("launch: {outcome:?} after {:.1} s", t0.elapsed().as_secs_f64());
    Ok(outcome.exit_code())
}

pub fn launch(a: LaunchArgs) -> anyhow::Result<()> {
    let plan = launch::load(&a.manifest)?;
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
pub fn demo_stack(a: crate::cmd_train::DemoArgs) -> anyhow::Result<()> {
    let bags = pipeline::bags::BagSet::load(&a.bags)?;
    let bag = bags.bags.get(a.bag).with_context(|| format!("--bag {}: {} has {} bags", a.bag, a.bags.display(), bags.bags.len()))?;
    let mut text = DEMO_MANIFEST
        .replace("\"--bag\", \"0\"", &format!("\"--bag\", \"{}\"", a.bag))
        .replace("procgen:val:0", &format!("procgen:val:{}", bag.world_index))
        .replace("models/weights/vnt-pa-cpu.bpk", &a.weights.display().to_string())
        .replace("models/weights/encoder-patch-cnn-v1.bpk", &a.encoder.display().to_string())
        .replace("data/val_bags_v1.json", &a.bags.display().to_string())
        .replace("data/val_episodes_v1.json", &a.episode_set.display().to_string());
    if let Some(n) = a.episodes {
        text = text.replace("\"--limit\", \"3\"", &format!("\"--limit\", \"{n}\""));
    }
    let plan = launch::parse(&text, "launch/sim_nav.toml (embedded)", std::path::Path::new("."), &launch::manifest::resolve_program)?;
    std::fs::create_dir_all("runs").context("creating runs/")?;
    let code = run_plan(&plan)?;
    if code == 0 {
        if let Ok(i) = nodes::logger::info(std::path::Path::new("runs/demo.mcap")) {
            eprintln!("demo: runs/demo.mcap holds {} messages on {} topics (finished: {})", i.messages, i.channels.len(), i.finished);
        }
        draw_paths(&bags, &a.episode_set, a.bag, std::path::Path::new("runs/demo-stack.json"), &a.out)?;
    }
    std::process::exit(code);
}

/// Draws every episode of a controller results file: keyframes (blue), expert (orange),
/// planner (magenta).
fn draw_paths(bags: &pipeline::bags::BagSet, episode_set: &std::path::Path, bag_index: usize, results: &std::path::Path, out: &std::path::Path) -> anyhow::Result<()> {
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(results).with_context(|| format!("reading {}", results.display()))?)?;
    let bag = &bags.bags[bag_index];
    let world = bags.world(bag.world_index);
    let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
    let kfs: Vec<sim::Pose2> = bag.keyframes.iter().map(|&i| bag.pose(i)).collect();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let eps = v["episodes"].as_array().cloned().unwrap_or_default();
    let paths = v["paths"].as_array().cloned().unwrap_or_default();
    let set = pipeline::bags::EpisodeSet::load(episode_set).ok();
    for (e, p) in eps.iter().zip(paths) {
        let id = e["id"].as_str().unwrap_or("episode");
        let Some(ep) = set.as_ref().and_then(|s| s.episodes.iter().find(|x| x.id == id)) else { continue };
        let path: Vec<sim::Pose2> = p.as_array().into_iter().flatten().filter_map(|q| Some(sim::Pose2::new(q[0].as_f64()?, q[1].as_f64()?, q[2].as_f64()?))).collect();
        let field = sim::DistanceField::compute(&nav, (ep.goal[0], ep.goal[1]));
        let expert = sim::expert::rollout(&nav, &field, ep.start, 500).poses;
        let ov = sim::render::Overlay { exploration: None, keyframes: Some(&kfs), paths: vec![(expert.as_slice(), [230, 150, 40]), (path.as_slice(), [200, 30, 160])], start: Some(ep.start), goal: Some(ep.goal) };
        let png = out.join(format!("{id}.png"));
        sim::render::top_down(&world, &nav, &ov, 2).save(&png).with_context(|| format!("writing {}", png.display()))?;
    }
    eprintln!("demo: paths drawn in {}/<episode>.png (orange: expert, magenta: VNT-PA, blue: keyframes)", out.display());
    Ok(())
}

#[derive(clap::Subcommand)]
pub enum LogCmd {
    /// Summarises an MCAP log: topics, schemas, counts, time range.
    Info { file: PathBuf },
}

pub fn log(c: LogCmd) -> anyhow::Result<()> {
    match c {
        LogCmd::Info { file } => {
            let i = nodes::logger::info(&file)?;
            println!("{}", serde_json::to_string_pretty(&i)?);
            Ok(())
        }
    }
}

#[derive(clap::Args)]
pub struct MonitorArgs {
    /// The robot's bridge, e.g. tcp/192.168.1.20:7447.
    #[arg(long)]
    pub connect: String,
    #[arg(long, default_value = "vnt")]
    pub stack: String,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
}

/// Watches a stack from another machine through its bridge (read-only: it only subscribes).
pub fn monitor(a: MonitorArgs) -> anyhow::Result<()> {
    use messages::topics;
    let cfg = transport::ZenohConfig::client(&[&a.connect]);
    let ctx = transport::Context::new(&transport::Backend::Zenoh(cfg), &a.stack, "monitor")?;
    let pose = ctx.subscriber(topics::ROBOT_POSE)?;
    let events = ctx.subscriber(topics::EPISODE_EVENTS)?;
    let chunks = ctx.subscriber(topics::ACTIONS)?;
    let preview = ctx.subscriber(messages::Topic::<messages::DepthFrameHeader>::stream("camera/depth/preview"))?;
    let t0 = Instant::now();
    let mut counts = [0u64; 4];
    let mut last_tick = Instant::now();
    let (mut last_pose, mut last_event, mut last_preview) = (None, None, None);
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
        while let Some(m) = pose.try_recv()? {
            counts[0] += 1;
            last_pose = Some(*m.header());
        }
        while let Some(m) = events.try_recv()? {
            counts[1] += 1;
            let e = *m.header();
            println!("episode {}: {:?} success={} steps={} spl={:.3}", e.goal_id, e.kind, e.success, e.steps, e.spl);
            last_event = Some(e);
        }
        while chunks.try_recv()?.is_some() {
            counts[2] += 1;
        }
        while let Some(m) = preview.try_recv()? {
            counts[3] += 1;
            let valid = m.payload().iter().filter(|d| **d > 0.0).count();
            let mean = m.payload().iter().filter(|d| **d > 0.0).sum::<f32>() / valid.max(1) as f32;
            last_preview = Some((m.header().intrinsics.width, m.header().intrinsics.height, mean));
        }
        if last_tick.elapsed() >= Duration::from_secs(1) {
            let dt = last_tick.elapsed().as_secs_f64();
            let p = last_pose.map(|p| format!("x={:.2} y={:.2} yaw={:.2}", p.world_from_base.position_m[0], p.world_from_base.position_m[1], p.world_from_base.yaw())).unwrap_or_else(|| "-".into());
            let pv = last_preview.map(|(w, h, m)| format!("{w}x{h} mean {m:.2} m")).unwrap_or_else(|| "-".into());
            println!(
                "[{:6.1}s] pose {:5.1} Hz ({p}) | plans {:4.1} Hz | preview {:4.1} Hz ({pv}) | last episode {}",
                t0.elapsed().as_secs_f64(),
                counts[0] as f64 / dt,
                counts[2] as f64 / dt,
                counts[3] as f64 / dt,
                last_event.map(|e| format!("{} {:?}", e.goal_id, e.kind)).unwrap_or_else(|| "-".into())
            );
            counts = [0; 4];
            last_tick = Instant::now();
        }
    }
    Ok(())
}
