//! Episode controller node. See `crate::controller`.

use crate::controller::EpisodeTracker;
use crate::Permanently as _;
use crate::{pose2, pose3, Common};
use anyhow::Context as _;
use clap::Parser;
use messages::{topics, ActionChunk, EpisodeEvent, EpisodeEventKind, Goal, Header, RobotPose};
use std::time::{Duration, Instant};
use transport::{Publisher, PublisherOptions, Subscriber};

#[derive(Parser)]
#[command(about = "Runs PointNav episodes through the stack and scores them")]
struct Args {
    #[command(flatten)]
    common: Common,
    #[arg(long, default_value = "data/val_bags_v1.json")]
    bags: std::path::PathBuf,
    #[arg(long, default_value = "data/val_episodes_v1.json")]
    episodes: std::path::PathBuf,
    /// The bag (index in --bags) whose exploration forms the context; its episodes are run.
    #[arg(long, default_value_t = 0)]
    bag: usize,
    /// Run at most this many episodes.
    #[arg(long, default_value_t = 4)]
    limit: usize,
    /// Run the episodes this many times over (soak and fault drills).
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    /// Actions executed per planner query (paper: h = 4).
    #[arg(long, default_value_t = 4)]
    execute: usize,
    /// Wait until the planner holds the whole exploration context (its `ContextComplete`
    /// event) before the first episode.
    #[arg(long)]
    wait_context: bool,
    /// Without --wait-context: quiet time on the embeddings topic that counts as "context
    /// complete" (s).
    #[arg(long, default_value_t = 1.0)]
    settle_s: f64,
    /// Write the results (JSON) here, after every episode. A restarted controller
    /// (`VNT_RESTART` > 0) reads them back and goes on with the first unfinished episode.
    #[arg(long)]
    results: Option<std::path::PathBuf>,
    /// Re-send the goal when no plan came back within this many seconds (a planner that
    /// restarted lost it); the episode is aborted after 20 s without a plan.
    #[arg(long, default_value_t = 2.0)]
    goal_retry_s: f64,
    /// Take goals from `operator/goal` (an operator, through `ros2_bridge`) instead of an
    /// episode file: no resets, success judged from the robot's own pose.
    #[arg(long)]
    live: bool,
    /// With --live: exit after this many goals (0: run until stopped).
    #[arg(long, default_value_t = 0)]
    limit_live: usize,
    /// `FIRST..=LAST:SECONDS`: the episodes whose goal ids (their positions in the run, from 1)
    /// lie in the range are started only within SECONDS of the first of them, the rest of
    /// the range skipped (an adaptation run's time budget for its training episodes).
    #[arg(long, value_parser = parse_time_box)]
    time_box: Option<((u64, u64), f64)>,
}

fn parse_time_box(s: &str) -> Result<((u64, u64), f64), String> {
    let (range, secs) = s.rsplit_once(':').ok_or_else(|| format!("{s:?}: expected FIRST..=LAST:SECONDS"))?;
    let secs: f64 = secs.parse().map_err(|e| format!("{secs:?}: {e}"))?;
    if !(secs.is_finite() && secs >= 0.0) {
        return Err(format!("{s:?}: seconds must be >= 0"));
    }
    Ok((crate::goal_range(range)?, secs))
}

/// Writes the results file; a failed write is reported and retried at the next episode.
fn save_results(file: &mut crate::StateFile, results: &[sim::EpisodeResult], paths: &[Vec<[f64; 3]>], bag: usize) -> anyhow::Result<()> {
    let table = sim::episodes::table(results);
    file.write(serde_json::to_string_pretty(&serde_json::json!({"table": table, "episodes": results, "paths": paths, "bag": bag}))?.as_bytes());
    Ok(())
}

/// Runs the node with command-line `args` (the first is the program name).
pub fn main_from<I: IntoIterator<Item = std::ffi::OsString>>(args: I) -> anyhow::Result<()> {
    let a = Args::parse_from(args);
    crate::run_until_terminated(|| run(a))
}

fn wait_pose(sub: &Subscriber<RobotPose>, after_seq: u64, timeout: Duration) -> anyhow::Result<RobotPose> {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        if let Some(m) = sub.recv_timeout(Duration::from_millis(200))? {
            if m.header().header.seq > after_seq {
                return Ok(*m.header());
            }
        }
    }
    anyhow::bail!("no robot pose newer than #{after_seq} on {} within {:?}", sub.topic(), timeout)
}

/// Publishes `cmd` and returns the pose that echoes it (`RobotPose::command_stamp_ns`):
/// the camera's other frames, published while the controller waited for a plan, predate
/// it. Re-sent every second without an answer (a camera restarted before executing it never
/// saw it; the camera runs a command once).
fn command(publisher: &mut Publisher<ActionChunk>, cmd: &ActionChunk, sub: &Subscriber<RobotPose>, timeout: Duration) -> anyhow::Result<RobotPose> {
    let t0 = Instant::now();
    let mut sent: Option<Instant> = None;
    while t0.elapsed() < timeout {
        if sent.is_none_or(|s| s.elapsed() >= Duration::from_secs(1)) {
            publisher.publish(cmd, &[])?;
            sent = Some(Instant::now());
        }
        if let Some(m) = sub.recv_timeout(Duration::from_millis(200))? {
            if m.header().command_stamp_ns == cmd.header.stamp_ns {
                return Ok(*m.header());
            }
        }
    }
    anyhow::bail!("no robot pose answering command {} (stamp {}) on {} within {:?}", cmd.header.seq, cmd.header.stamp_ns, sub.topic(), timeout)
}

/// The topics an episode runs on, and the last command's stamp.
struct Ports {
    goal_pub: Publisher<Goal>,
    act_pub: Publisher<ActionChunk>,
    ev_pub: Publisher<EpisodeEvent>,
    chunks: Subscriber<ActionChunk>,
    poses: Subscriber<RobotPose>,
    events: Subscriber<EpisodeEvent>,
    embeddings: Subscriber<messages::KeyframeEmbeddingHeader>,
    cmd_stamp: u64,
}

/// How the actions of one planner query ended.
enum Turn {
    Continue,
    Stopped,
    OutOfSteps,
}

impl Ports {
    fn open(ctx: &transport::Context, c: &Common) -> anyhow::Result<Self> {
        Ok(Self {
            goal_pub: ctx.publisher(c.topic(topics::GOAL)?, PublisherOptions::default())?,
            act_pub: ctx.publisher(c.topic(topics::ROBOT_ACTION)?, PublisherOptions::default())?,
            ev_pub: ctx.publisher(c.topic(topics::EPISODE_EVENTS)?, PublisherOptions::default())?,
            chunks: ctx.subscriber(c.topic(topics::ACTIONS)?)?,
            poses: ctx.subscriber(c.topic(topics::ROBOT_POSE)?)?,
            events: ctx.subscriber(c.topic(topics::EPISODE_EVENTS)?)?,
            embeddings: ctx.subscriber(c.topic(topics::EMBEDDINGS)?)?,
            cmd_stamp: 0,
        })
    }

    /// One planner query: the plan for `g`, then its first `--execute` actions from `pose`, one
    /// at a time, each answered by the pose that echoes it. `steps`: the episode's actions
    /// before it (the commands are numbered on from it); `moved` hears each new pose and says
    /// whether the episode is out of steps. `Ok(Err(why))`: no plan.
    fn query(
        &mut self,
        g: &Goal,
        pose: &mut RobotPose,
        a: &Args,
        clock: &transport::Clock,
        steps: usize,
        mut moved: impl FnMut(&RobotPose) -> bool,
    ) -> anyhow::Result<Result<Turn, String>> {
        let chunk = match ask_plan(&mut self.goal_pub, g, &self.chunks, &self.events, a.goal_retry_s)? {
            Ok(ch) => ch,
            Err(why) => return Ok(Err(why)),
        };
        for (i, &act) in chunk.actions().iter().take(a.execute).enumerate() {
            if act == messages::ACTION_STOP {
                return Ok(Ok(Turn::Stopped));
            }
            // Stamps are the commands' identity: one nanosecond apart at least.
            self.cmd_stamp = clock.stamp_after(pose.header.stamp_ns).max(self.cmd_stamp + 1);
            let cmd = ActionChunk::new(Header { seq: (steps + i) as u64, stamp_ns: self.cmd_stamp, ..g.header }, g.goal_id, pose.world_from_base, &[act])?;
            *pose = command(&mut self.act_pub, &cmd, &self.poses, Duration::from_secs(10))?;
            if moved(pose) {
                return Ok(Ok(Turn::OutOfSteps));
            }
        }
        Ok(Ok(Turn::Continue))
    }
}

/// Sends goal `g` and waits for the chunk that answers it, re-sending it every `retry_s` (a
/// planner that restarted lost it) for 20 s. `Ok(Err(why))`: no plan, and why.
fn ask_plan(
    goal_pub: &mut Publisher<Goal>,
    g: &Goal,
    chunks: &Subscriber<ActionChunk>,
    events: &Subscriber<EpisodeEvent>,
    retry_s: f64,
) -> anyhow::Result<Result<ActionChunk, String>> {
    goal_pub.publish(g, &[])?;
    let t0 = Instant::now();
    let mut sent = Instant::now();
    loop {
        if sent.elapsed() > Duration::from_secs_f64(retry_s.max(0.1)) {
            goal_pub.publish(g, &[])?;
            sent = Instant::now();
        }
        if t0.elapsed() > Duration::from_secs(20) {
            return Ok(Err(format!("no plan on {} within 20 s", chunks.topic())));
        }
        while let Some(m) = events.try_recv()? {
            let e = *m.header();
            if e.kind == EpisodeEventKind::GoalUnreachable && e.goal_id == g.goal_id {
                return Ok(Err(format!("the planner reports goal {} unreachable", g.goal_id)));
            }
        }
        if let Some(m) = chunks.recv_timeout(Duration::from_millis(200))? {
            let ch = *m.header();
            if ch.goal_id == g.goal_id && ch.header.seq == g.header.seq {
                return Ok(Ok(ch));
            }
        }
    }
}

/// Waits until `embeddings` has been quiet for `settle_s` (or `at_most` has passed): the
/// context a live sensor has built so far is in the planner. Returns the embeddings seen.
fn settle(embeddings: &Subscriber<messages::KeyframeEmbeddingHeader>, settle_s: f64, at_most: Option<Duration>) -> anyhow::Result<usize> {
    let (t0, mut quiet, mut n) = (Instant::now(), Instant::now(), 0usize);
    while quiet.elapsed() < Duration::from_secs_f64(settle_s) && at_most.is_none_or(|m| t0.elapsed() < m) {
        if embeddings.recv_timeout(Duration::from_millis(100))?.is_some() {
            n += 1;
            quiet = Instant::now();
        }
    }
    Ok(n)
}

/// What a live controller knows of the planner's context: the exploration its sensor
/// announced (`ContextReady` frames), and whether the planner said it holds it all.
#[derive(Default)]
struct LiveContext {
    announced: Option<u32>,
    complete: Option<(u32, bool)>,
}

impl LiveContext {
    fn observe(&mut self, e: &EpisodeEvent) {
        match e.kind {
            // A repeat of the same announcement (latched, once a second) changes nothing.
            EpisodeEventKind::ContextReady if self.announced != Some(e.steps) => {
                self.announced = Some(e.steps);
                self.complete = None;
            }
            EpisodeEventKind::ContextComplete if self.announced.is_some() => self.complete = Some((e.steps, e.success)),
            _ => {}
        }
    }

    /// Before a goal: an announced exploration is waited for until the planner holds all of
    /// it (600 s at most); a live sensor's context, until the embeddings are quiet for
    /// `settle_s` (30 s at most). Says what the goal is planned with.
    fn wait(&mut self, events: &Subscriber<EpisodeEvent>, embeddings: &Subscriber<messages::KeyframeEmbeddingHeader>, settle_s: f64) -> anyhow::Result<String> {
        while let Some(m) = events.try_recv()? {
            self.observe(m.header());
        }
        let Some(frames) = self.announced else {
            let n = settle(embeddings, settle_s, Some(Duration::from_secs(30)))?;
            return Ok(format!("a live context; {n} new embeddings before it"));
        };
        let t0 = Instant::now();
        while self.complete.is_none() {
            anyhow::ensure!(
                t0.elapsed() < Duration::from_secs(600),
                "no context-complete event on {} within 600 s of the exploration's announcement",
                events.topic()
            );
            if let Some(m) = events.recv_timeout(Duration::from_millis(200))? {
                self.observe(m.header());
            }
        }
        let (keyframes, whole) = self.complete.unwrap_or_default();
        if !whole {
            eprintln!(
                "controller: topic {}: the keyframe filter missed frames of the exploration; planning with the {keyframes} keyframes held",
                events.topic()
            );
        }
        Ok(format!("the explored context: {keyframes} keyframes of {frames} frames"))
    }
}

/// A robot driven by an operator: an episode for every goal on `operator/goal` (RViz's or
/// Foxglove's goal tool, through `ros2_bridge`), planned from the pose the robot reports.
/// With no map, success is judged from that pose: STOP within `SUCCESS_RADIUS_M` of the goal;
/// SPL is against the straight line. A new goal during an episode ends it (aborted) and starts.
fn run_live(a: Args) -> anyhow::Result<()> {
    let ctx = a.common.context("controller")?;
    let c = &a.common;
    let mut ports = Ports::open(&ctx, c)?;
    let requests = ctx.subscriber::<Goal>(c.topic(topics::GOAL_REQUEST)?)?;
    // Its own reader of the events: `ask_plan` takes what it reads from the other.
    let context_events = ctx.subscriber::<EpisodeEvent>(c.topic(topics::EPISODE_EVENTS)?)?;
    let clock = a.common.clock()?;
    eprintln!("controller: live: an episode for each goal on {}", requests.topic());
    let mut context = LiveContext::default();
    let (mut goal_id, mut goal_seq) = (0u64, 0u64);
    let mut next: Option<Goal> = None;
    let mut results = vec![];
    loop {
        let req = match next.take() {
            Some(g) => g,
            None => match requests.recv_timeout(Duration::from_millis(500))? {
                Some(m) => *m.header(),
                None => continue,
            },
        };
        if let Err(e) = req.validate() {
            eprintln!("controller: topic {}: goal refused: {e}", requests.topic());
            continue;
        }
        let held = context.wait(&context_events, &ports.embeddings, a.settle_s)?;
        // The newest pose: the queue may still hold the exploration's.
        let mut pose = match ports.poses.latest()? {
            Some(m) => *m.header(),
            None => wait_pose(&ports.poses, 0, Duration::from_secs(10))?,
        };
        goal_id += 1;
        let start = pose2(&pose.world_from_base);
        let straight_m = (start.x - req.position_m[0]).hypot(start.y - req.position_m[1]);
        eprintln!("controller: goal {goal_id} at ({:.2}, {:.2}), {straight_m:.2} m away ({held})", req.position_m[0], req.position_m[1]);
        let h = crate::header_after(goal_id, &clock, pose.header.stamp_ns, "map");
        ports.ev_pub.publish(&EpisodeEvent { header: h, goal_id, kind: EpisodeEventKind::Started, geodesic_m: straight_m, ..Default::default() }, &[])?;
        let (mut steps, mut path_m, mut called_stop, mut aborted) = (0usize, 0.0f64, false, false);
        while steps < sim::episodes::MAX_EPISODE_STEPS {
            if let Some(m) = requests.try_recv()? {
                eprintln!("controller: goal {goal_id}: a new goal replaces it");
                next = Some(*m.header());
                aborted = true;
                break;
            }
            goal_seq += 1;
            let g = Goal { header: crate::header_after(goal_seq, &clock, pose.header.stamp_ns, "map"), goal_id, position_m: req.position_m };
            let s0 = steps;
            let mut last = pose2(&pose.world_from_base);
            let turn = ports.query(&g, &mut pose, &a, &clock, s0, |p| {
                let now = pose2(&p.world_from_base);
                path_m += (now.x - last.x).hypot(now.y - last.y);
                last = now;
                steps += 1;
                steps >= sim::episodes::MAX_EPISODE_STEPS
            })?;
            match turn {
                Ok(Turn::Continue) => {}
                Ok(Turn::Stopped) => {
                    called_stop = true;
                    break;
                }
                Ok(Turn::OutOfSteps) => break,
                Err(why) => {
                    eprintln!("controller: goal {goal_id}: {why}");
                    aborted = true;
                    break;
                }
            }
        }
        steps += called_stop as usize;
        let end = pose2(&pose.world_from_base);
        let final_m = (end.x - req.position_m[0]).hypot(end.y - req.position_m[1]);
        let success = called_stop && final_m <= sim::episodes::SUCCESS_RADIUS_M;
        let spl = if success { straight_m / path_m.max(straight_m).max(1e-9) } else { 0.0 };
        ports.ev_pub.publish(
            &EpisodeEvent {
                header: crate::header_after(goal_id, &clock, pose.header.stamp_ns, "map"),
                goal_id,
                kind: if aborted { EpisodeEventKind::Aborted } else { EpisodeEventKind::Finished },
                success,
                steps: steps as u32,
                spl,
                path_length_m: path_m,
                geodesic_m: straight_m,
            },
            &[],
        )?;
        eprintln!(
            "controller: goal {goal_id} {} in {steps} steps, {path_m:.2} m driven, {final_m:.2} m from the goal",
            if success {
                "SUCCESS"
            } else if aborted {
                "aborted"
            } else {
                "failure"
            }
        );
        results.push(success);
        if a.limit_live > 0 && results.len() >= a.limit_live {
            eprintln!("controller: {} of {} goals reached", results.iter().filter(|s| **s).count(), results.len());
            return Ok(());
        }
    }
}

fn run(a: Args) -> anyhow::Result<()> {
    if a.live {
        return run_live(a);
    }
    let bags = sim::bags::BagSet::load(&a.bags).permanent()?;
    let eps = sim::bags::EpisodeSet::load(&a.episodes).permanent()?;
    let bag = bags.bags.get(a.bag).with_context(|| format!("{}: no bag {}", a.bags.display(), a.bag))?;
    let once: Vec<&sim::Episode> = eps.episodes.iter().filter(|e| e.bag == a.bag).take(a.limit).collect();
    let episodes: Vec<&sim::Episode> = (0..a.repeat.max(1)).flat_map(|_| once.iter().copied()).collect();
    if episodes.is_empty() {
        anyhow::bail!("{}: no episode uses bag {}", a.episodes.display(), a.bag);
    }
    let world = bags.world(bag.world_index);
    let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
    let ctx = a.common.context("controller")?;
    let c = &a.common;
    let mut ports = Ports::open(&ctx, c)?;
    let mut reset_pub = ctx.publisher(c.topic(topics::ROBOT_RESET)?, PublisherOptions::default())?;
    let clock = a.common.clock()?;
    // The last robot pose's stamp: what the controller's requests and commands answer.
    let mut pose_ns = 0u64;
    // A results file at first start is an earlier launch's: never written over, and this
    // run's restarts must not resume from it.
    if let Some(p) = a.results.as_ref().filter(|p| crate::restart_count() == 0 && p.exists()) {
        return Err(anyhow::anyhow!("--results {} exists (an earlier run's results): choose another path, or launch into a fresh run directory", p.display()))
            .permanent();
    }
    // A restarted controller whose predecessor saw the context complete (it wrote its results
    // file then) goes on with the episodes.
    let resumed = crate::restart_count() > 0 && a.results.as_ref().is_some_and(|p| p.exists());
    let mut results_file = a.results.clone().map(|p| crate::StateFile::new(p, true));
    if a.wait_context && !resumed {
        // The camera announces the exploration (`ContextReady`), the keyframe filter counts
        // its keyframes once it has seen all of its frames (`KeyframesSelected`) and the
        // planner says when it holds every one of them (`ContextComplete`): no timing rule
        // decides what context the first goal is planned with.
        let t0 = Instant::now();
        let held = loop {
            anyhow::ensure!(t0.elapsed() < Duration::from_secs(600), "no context-complete event on {} within 600 s: the camera announces the exploration, the keyframe filter counts its keyframes, the planner says when it holds them all", ports.events.topic());
            if let Some(m) = ports.events.recv_timeout(Duration::from_millis(500))? {
                let e = *m.header();
                if e.kind == EpisodeEventKind::ContextComplete {
                    anyhow::ensure!(e.success, "topic {}: the keyframe filter missed frames of the exploration, so the planner's context ({} keyframes) is not the exploration's (see the filter's log)", ports.events.topic(), e.steps);
                    break e.steps;
                }
            }
        };
        eprintln!("controller: context complete ({held} keyframes in the planner's context); running {} episodes of bag {}", episodes.len(), a.bag);
        if let Some(f) = results_file.as_mut() {
            save_results(f, &[], &[], a.bag)?;
        }
    } else if !resumed {
        // No exploration to wait for (a live sensor): the context is taken as complete once
        // the embeddings stop arriving.
        let n_emb = settle(&ports.embeddings, a.settle_s, None)?;
        eprintln!("controller: context settled ({n_emb} embeddings seen here); running {} episodes of bag {}", episodes.len(), a.bag);
    }
    let mut last_pose_seq = 0u64;
    let mut goal_seq = 0u64;
    let (finished, next) = match &a.results {
        Some(p) if resumed => {
            let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
            let ids: Vec<&str> = episodes.iter().map(|e| e.id.as_str()).collect();
            crate::controller::parse_results(&bytes, &ids).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?
        }
        _ => ((vec![], vec![]), 0),
    };
    let (mut results, mut paths) = finished;
    if !results.is_empty() {
        eprintln!("controller: restarted; {} of {} episodes were finished before", results.len(), episodes.len());
    }
    let mut boxed_since: Option<Instant> = None;
    let mut skipped = 0usize;
    for (k, ep) in episodes.iter().enumerate().skip(next) {
        let goal_id = k as u64 + 1;
        if let Some(((lo, hi), secs)) = a.time_box.filter(|((lo, hi), _)| (*lo..=*hi).contains(&goal_id)) {
            let since = *boxed_since.get_or_insert_with(Instant::now);
            if since.elapsed().as_secs_f64() >= secs {
                skipped += 1;
                if goal_id == hi {
                    eprintln!("controller: time box of {secs} s for goals {lo}..={hi} spent: {skipped} of its episodes skipped");
                }
                continue;
            }
        }
        let h = crate::header_after(goal_id, &clock, pose_ns, "map");
        // The scoring's geodesic field, made before the robot is placed: the first pose of the
        // episode is then answered at once, as every later one is.
        let mut tracker = EpisodeTracker::new(&nav, ep);
        reset_pub.publish(&RobotPose { header: h, world_from_base: pose3(ep.start, 0.0), ..Default::default() }, &[])?;
        // The first pose after the reset is the start.
        let mut pose = loop {
            let p = wait_pose(&ports.poses, last_pose_seq, Duration::from_secs(10))?;
            last_pose_seq = p.header.seq;
            pose_ns = p.header.stamp_ns;
            let q = pose2(&p.world_from_base);
            if (q.x - ep.start.x).abs() < 1e-6 && (q.y - ep.start.y).abs() < 1e-6 {
                break p;
            }
        };
        ports.ev_pub.publish(&EpisodeEvent { header: h, goal_id, kind: EpisodeEventKind::Started, geodesic_m: ep.geodesic_m, ..Default::default() }, &[])?;
        let mut called_stop = false;
        let mut aborted = false;
        while !tracker.out_of_steps() {
            goal_seq += 1;
            let g = Goal { header: crate::header_after(goal_seq, &clock, pose_ns, "map"), goal_id, position_m: ep.goal };
            let turn = ports.query(&g, &mut pose, &a, &clock, tracker.steps, |p| {
                last_pose_seq = p.header.seq;
                pose_ns = p.header.stamp_ns;
                tracker.moved_to(pose2(&p.world_from_base));
                tracker.out_of_steps()
            })?;
            match turn {
                Ok(Turn::Continue) => {}
                Ok(Turn::Stopped) => {
                    called_stop = true;
                    break;
                }
                Ok(Turn::OutOfSteps) => break,
                Err(why) => {
                    eprintln!("controller: episode {}: {why}", ep.id);
                    aborted = true;
                    break;
                }
            }
        }
        let r = tracker.finish(called_stop);
        let kind = if aborted { EpisodeEventKind::Aborted } else { EpisodeEventKind::Finished };
        ports.ev_pub.publish(
            &EpisodeEvent {
                header: h,
                goal_id,
                kind,
                success: r.success,
                steps: r.steps as u32,
                spl: r.spl,
                path_length_m: r.path_length_m,
                geodesic_m: r.geodesic_m,
            },
            &[],
        )?;
        eprintln!(
            "controller: {} {} in {} steps, SPL {:.3}, {:.2} m from the goal",
            ep.id,
            if r.success { "SUCCESS" } else { "failure" },
            r.steps,
            r.spl,
            r.final_geodesic_m
        );
        results.push(r);
        // Paths are kept only to be written: a long run without a results file must not grow.
        if let Some(f) = results_file.as_mut() {
            paths.push(tracker.path.iter().map(|p| [p.x, p.y, p.heading]).collect());
            save_results(f, &results, &paths, a.bag)?;
        }
    }
    let table = sim::episodes::table(&results);
    println!("{}", sim::episodes::table_markdown("VNT-PA (stack)", &table));
    Ok(())
}
