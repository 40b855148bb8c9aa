//! VNT-PA planner node. See `crate::planner_node`.

use crate::planner_node::{PlanError, PlannerCore};
use crate::Common;
use crate::Permanently as _;
use clap::Parser;
use messages::{topics, ActionChunk, Goal, KeyframeEmbeddingHeader, RobotPose};
use std::time::Duration;
use transport::PublisherOptions;

#[derive(Parser)]
#[command(about = "VNT-PA: plans action chunks from the pose-indexed keyframe context")]
struct Args {
    #[command(flatten)]
    common: Common,
    /// Weights; the config is read from NAME.json beside them.
    #[arg(long, default_value = "models/weights/vnt-pa-cpu.bpk")]
    weights: std::path::PathBuf,
    /// Keep adding the robot's own keyframes after the exploration (the paper's "robot views"
    /// context extension, Table II). By default the context is the exploration's keyframes:
    /// those of camera frames up to the "context ready" event.
    #[arg(long)]
    robot_views: bool,
    /// Also add other robots' keyframes from `perception/shared_embeddings` (imported by the
    /// bridge with `--import`) to the spatial context.
    #[arg(long)]
    shared: bool,
    /// Persist the spatial context here after every change and restore it when restarted
    /// by the launcher (`VNT_RESTART` > 0), so that a crash does not lose the robot's memory
    /// of the building.
    #[arg(long)]
    context_file: Option<std::path::PathBuf>,
    /// Restore `--context-file` on a first start too (memory across launches of the same
    /// building).
    #[arg(long)]
    restore: bool,
    /// Goals farther than this from every keyframe are reported unreachable.
    #[arg(long, default_value_t = 10.0)]
    max_goal_distance_m: f64,
    /// Decode greedily with no rules on top of the network (no loop breaking, STOP allowed
    /// anywhere): the planner as trained, for ablations.
    #[arg(long)]
    no_guard: bool,
    /// Plan in this many world frames rotated about the origin and decode from the mean of
    /// their action log-probabilities (`models::decode::ensemble`), as `vnt eval --rotations` does.
    #[arg(long, default_value_t = models::decode::ensemble::DEFAULT_COPIES)]
    rotations: usize,
    /// Decode each chunk by beam search with this many hypotheses (`models::decode::beam`), as
    /// `vnt eval --beam` does; 1: greedy decoding.
    #[arg(long, default_value_t = models::decode::beam::DEFAULT_WIDTH)]
    beam: usize,
    #[command(flatten)]
    learn: LearnArgs,
    /// Write query latencies (and the learner's progress) here as JSON, every few seconds.
    #[arg(long)]
    stats: Option<std::path::PathBuf>,
}

/// Online learning from a teacher's labels (`planner/labels`); off unless `--learn`.
#[derive(clap::Args)]
struct LearnArgs {
    /// Train on the labels in a background thread and plan with the new weights from the
    /// next query on.
    #[arg(long)]
    learn: bool,
    /// Checkpoints of the learner (weights, optimizer, labelled queries); resumed when the
    /// node is restarted (`VNT_RESTART` > 0) or with `--restore`.
    #[arg(long)]
    learn_dir: Option<std::path::PathBuf>,
    #[arg(long, default_value_t = 1e-4)]
    learn_lr: f64,
    /// Labelled queries kept (the oldest go first).
    #[arg(long, default_value_t = 20_000)]
    learn_buffer: usize,
    /// Training steps in all (0: no limit).
    #[arg(long, default_value_t = 0)]
    learn_steps: usize,
    /// The share of a core the learner may use (it sleeps between steps for the rest).
    #[arg(long, default_value_t = 0.5)]
    learn_cpu_share: f64,
    #[arg(long, default_value_t = 1)]
    learn_threads: usize,
    /// The learner threads' nice value (the planner's is the node's own).
    #[arg(long, default_value_t = 10)]
    learn_nice: i32,
    /// Goals per step and queries per goal.
    #[arg(long, default_value_t = 4)]
    learn_contexts: usize,
    #[arg(long, default_value_t = 16)]
    learn_queries: usize,
    /// Steps between weight hand-overs.
    #[arg(long, default_value_t = 10)]
    learn_publish_every: usize,
    /// Steps between checkpoints (with --learn-dir).
    #[arg(long, default_value_t = 50)]
    learn_checkpoint_every: usize,
    /// Labels needed before the first step.
    #[arg(long, default_value_t = 32)]
    learn_min_labels: usize,
    /// A longer context trains on an ordered random subset of this many keyframes.
    #[arg(long, default_value_t = 256)]
    learn_max_keyframes: usize,
    /// Train only while the goal being planned for has an id in `FIRST..=LAST` (the
    /// teacher's `--label-goals`): episodes outside it are scored with frozen weights.
    #[arg(long, value_parser = crate::goal_range)]
    learn_goals: Option<(u64, u64)>,
}

impl LearnArgs {
    fn config(&self) -> crate::learner::LearnConfig {
        crate::learner::LearnConfig {
            lr: self.learn_lr,
            buffer: self.learn_buffer,
            max_steps: self.learn_steps,
            cpu_share: self.learn_cpu_share,
            threads: self.learn_threads,
            nice: self.learn_nice,
            contexts: self.learn_contexts,
            queries: self.learn_queries,
            publish_every: self.learn_publish_every,
            min_labels: self.learn_min_labels,
            checkpoint_every: self.learn_checkpoint_every,
            max_keyframes: self.learn_max_keyframes,
            ..Default::default()
        }
    }
}

/// Query latencies (us), for `--stats`.
#[derive(Default)]
struct Latency {
    us: Vec<f64>,
}

impl Latency {
    fn summary(&self) -> serde_json::Value {
        let mut v = self.us.clone();
        v.sort_by(f64::total_cmp);
        serde_json::json!({"queries": v.len(), "p50_us": crate::percentile(&v, 0.5), "p99_us": crate::percentile(&v, 0.99), "max_us": v.last()})
    }
}

/// `latency[0]`: queries answered while the learner was paused or absent; `[1]`: while it trained.
fn write_stats(path: &std::path::Path, latency: &[Latency; 2], core: &PlannerCore, learner: Option<&crate::learner::Learner>, unmatched: usize) {
    let json = serde_json::json!({
        "query_latency": latency[0].summary(), "query_latency_learning": latency[1].summary(),
        "weight_updates": core.weight_updates, "labels_unmatched": unmatched, "learner": learner.map(|l| l.stats()),
    });
    if let Err(e) = crate::write_atomic_unsynced(path, json.to_string().as_bytes()) {
        eprintln!("planner: --stats {}: {e}", path.display());
    }
}

/// A keyframe's planar pose `[x, y, heading]` as the planner stores it.
fn planar(h: &KeyframeEmbeddingHeader) -> [f32; 3] {
    let p = &h.world_from_camera;
    [p.position_m[0] as f32, p.position_m[1] as f32, p.yaw() as f32]
}

/// Runs the node with command-line `args` (the first is the program name).
pub fn main_from<I: IntoIterator<Item = std::ffi::OsString>>(args: I) -> anyhow::Result<()> {
    let a = Args::parse_from(args);
    crate::run_until_terminated(|| run(a))
}

fn run(a: Args) -> anyhow::Result<()> {
    let dev = models::cpu_device();
    let model = models::planner::VntPa::load(&a.weights, &dev).permanent()?;
    let mut core = PlannerCore::new(model, dev, models::encoder::GRID * models::encoder::GRID);
    anyhow::ensure!(a.max_goal_distance_m > 0.0, "--max-goal-distance-m must be > 0, got {}", a.max_goal_distance_m);
    core.max_goal_distance_m = a.max_goal_distance_m;
    core.decode_guard = !a.no_guard;
    core.decoding = models::decode::beam::Decoding::new(a.rotations, a.beam)?;
    let ctx = a.common.context("planner")?;
    let c = &a.common;
    let embeddings = ctx.subscriber::<KeyframeEmbeddingHeader>(c.topic(topics::EMBEDDINGS)?)?;
    let poses = ctx.subscriber::<RobotPose>(c.topic(topics::ROBOT_POSE)?)?;
    let goals = ctx.subscriber::<Goal>(c.topic(topics::GOAL)?)?;
    let events = ctx.subscriber::<messages::EpisodeEvent>(c.topic(topics::EPISODE_EVENTS)?)?;
    let shared = if a.shared { Some(ctx.subscriber::<KeyframeEmbeddingHeader>(c.topic(topics::SHARED_EMBEDDINGS)?)?) } else { None };
    let mut exploration_end: Option<u64> = None;
    // Restored on a restart, or asked for: the context and the learner's checkpoint.
    let restored = a.restore || crate::restart_count() > 0;
    if let Some(path) = a.context_file.as_ref().filter(|p| p.exists() && restored) {
        exploration_end = core.load(path)?;
        eprintln!("planner: restored {} keyframes from {}", core.context_len(), path.display());
    }
    let mut out = ctx.publisher(c.topic(topics::ACTIONS)?, PublisherOptions::default())?;
    // Verdicts on goals (unreachable) go where the controller hears episode events.
    let mut verdicts = ctx.publisher(c.topic(topics::EPISODE_EVENTS)?, PublisherOptions::default())?;
    let clock = a.common.clock()?;
    let mut robot: Option<RobotPose> = None;
    // The whole context is rewritten on save: do it at most once a second while keyframes
    // stream in (the 1 s wait bounds what a crash can lose), and at once when it is complete.
    let mut dirty = false;
    let mut saved_at = std::time::Instant::now();
    let mut context_file = a.context_file.clone().map(|p| crate::StateFile::new(p, true));
    let mut selected: Option<messages::EpisodeEvent> = None;
    // The exploration's frames `1..=n` (known also with --robot-views, which keeps later ones).
    let mut exploration_frames: Option<u64> = exploration_end;
    let mut announced_complete = false;
    let learner = match a.learn.learn {
        true => Some(crate::learner::Learner::start(core.model(), a.learn.config(), a.learn.learn_dir.clone(), restored, core.tokens()).permanent()?),
        false => None,
    };
    if let (Some((step, labelled)), Some(dir)) = (learner.as_ref().and_then(|l| l.resumed), &a.learn.learn_dir) {
        eprintln!("planner: learner resumed at step {step} with {labelled} labelled queries from {}", dir.display());
    }
    let labels = match a.learn.learn {
        true => Some(ctx.subscriber::<messages::ActionLabel>(c.topic(topics::LABELS)?)?),
        false => None,
    };
    // Query latencies while the learner trains, and while it does not (or there is none).
    let (mut latency, mut unmatched, mut stats_at) = ([Latency::default(), Latency::default()], 0usize, std::time::Instant::now());
    let (mut training, mut received) = (false, 0usize);
    if let Some(l) = &learner {
        l.pause(a.learn.learn_goals.is_some());
        training = a.learn.learn_goals.is_none();
    }
    loop {
        if let Err(e) = ctx.wait(Duration::from_secs(1)) {
            // Terminated: the last figures, then the learner's last checkpoint (its drop).
            if let Some(path) = &a.stats {
                write_stats(path, &latency, &core, learner.as_ref(), unmatched);
            }
            return Err(e.into());
        }
        // Context first, so a goal is planned with every keyframe that arrived before it.
        let before = core.context_len();
        let mut complete = false;
        while let Some(m) = embeddings.try_recv()? {
            let h = *m.header();
            // A bad message is reported and skipped: one faulty publisher must not take
            // the planner (and the robot's memory) down.
            if let Err(e) = h.validate(m.payload()) {
                eprintln!("planner: topic {}: embedding {} rejected: {e}", embeddings.topic(), h.header.seq);
                continue;
            }
            if exploration_end.is_some_and(|end| h.frame_seq > end) {
                continue;
            }
            if let Err(e) = core.add_keyframe(h.frame_seq, planar(&h), m.payload()) {
                eprintln!("planner: topic {}: embedding {} rejected: {e}", embeddings.topic(), h.header.seq);
            }
        }
        if let Some(sub) = &shared {
            let before = core.shared_len();
            while let Some(m) = sub.try_recv()? {
                let h = *m.header();
                let added = h
                    .validate(m.payload())
                    .map_err(|e| e.to_string())
                    .and_then(|_| core.add_shared_keyframe(h.frame_seq, planar(&h), m.payload()).map_err(|e| e.to_string()));
                if let Err(e) = added {
                    eprintln!("planner: topic {}: shared embedding {} rejected: {e}", sub.topic(), h.header.seq);
                }
            }
            if core.shared_len() != before {
                eprintln!("planner: {} shared keyframes from other robots in the context ({} in all)", core.shared_len(), core.context_len());
            }
        }
        while let Some(m) = events.try_recv()? {
            let e = *m.header();
            match e.kind {
                messages::EpisodeEventKind::KeyframesSelected => selected = Some(e),
                messages::EpisodeEventKind::ContextReady => {
                    // The camera numbers its frames from 1; the exploration was frames 1..=steps.
                    let n = e.steps as u64;
                    exploration_frames = Some(n);
                    // The camera repeats the event (a restarted controller must hear it too).
                    if !a.robot_views && exploration_end != Some(n) {
                        exploration_end = Some(n);
                        let dropped = core.keep_frames_up_to(n);
                        eprintln!("planner: exploration of {n} frames announced: {} keyframes so far ({dropped} later views dropped)", core.context_len());
                        complete = true;
                        dirty = true;
                    }
                }
                _ => {}
            }
        }
        // The filter counted the exploration's keyframes; once all of them are here (the
        // encoder's lag), say so: the controller sends no goal before.
        if let (Some(sel), Some(end)) = (selected, exploration_frames) {
            let held = core.exploration_len(end);
            if held >= sel.steps as usize || !sel.success {
                let ev = messages::EpisodeEvent {
                    header: crate::header_after(0, &clock, sel.header.stamp_ns, "map"),
                    kind: messages::EpisodeEventKind::ContextComplete,
                    steps: held as u32,
                    success: sel.success,
                    ..Default::default()
                };
                verdicts.publish(&ev, &[])?;
                if !announced_complete {
                    match sel.success {
                        true => eprintln!("planner: context complete: {held} keyframes of the exploration's {} (the filter's count)", sel.steps),
                        false => eprintln!("planner: context INCOMPLETE: the keyframe filter missed frames of the exploration; {held} keyframes held"),
                    }
                    announced_complete = true;
                }
                selected = None;
            }
        }
        dirty |= core.context_len() != before;
        if let Some(file) = context_file.as_mut() {
            if dirty && (complete || saved_at.elapsed() >= Duration::from_secs(1)) {
                // A failed write leaves `dirty` set, so the next pass tries again.
                dirty = !file.write(&core.context_bytes(exploration_end));
                saved_at = std::time::Instant::now();
            }
        }
        if let (Some(sub), Some(l)) = (&labels, &learner) {
            while let Some(m) = sub.try_recv()? {
                let h = *m.header();
                if let Err(e) = h.validate() {
                    eprintln!("planner: topic {}: label {} rejected: {e}", sub.topic(), h.header.seq);
                    continue;
                }
                // The label trains with the context its query was planned in.
                let Some(context) = core.asked_in(h.goal_id, h.request_seq) else {
                    unmatched += 1;
                    continue;
                };
                let p = &h.world_from_base;
                let robot = [p.position_m[0] as f32, p.position_m[1] as f32, p.yaw() as f32];
                l.add(crate::learner::LabelledQuery { context, goal: [h.goal_m[0] as f32, h.goal_m[1] as f32], robot, actions: h.actions().to_vec() });
                received += 1;
                if received.is_power_of_two() {
                    eprintln!("planner: {received} labels received from {}", h.teacher.as_str());
                }
            }
        }
        if let Some(path) = a.stats.as_ref().filter(|_| stats_at.elapsed() >= Duration::from_secs(2)) {
            stats_at = std::time::Instant::now();
            write_stats(path, &latency, &core, learner.as_ref(), unmatched);
        }
        while let Some(m) = goals.try_recv()? {
            let g = *m.header();
            if let Err(e) = g.validate() {
                eprintln!("planner: topic {}: goal {} rejected: {e}", goals.topic(), g.goal_id);
                continue;
            }
            // Plan from the newest pose; before any pose has arrived, wait briefly for one.
            let newest = poses.latest()?.map(|m| *m.header()).or(robot);
            let pose = match newest {
                Some(r) => r,
                None => match poses.recv_timeout(Duration::from_secs(2))? {
                    Some(m) => *m.header(),
                    None => {
                        eprintln!("planner: goal {}: no robot pose on {} yet, request dropped", g.goal_id, poses.topic());
                        continue;
                    }
                },
            };
            robot = Some(pose);
            let p = &pose.world_from_base;
            let r = [p.position_m[0], p.position_m[1], p.yaw()];
            let repeated = core.repeated_requests;
            // A query boundary: the only place new weights come in.
            if let Some(u) = learner.as_ref().and_then(|l| l.take_update()) {
                core.swap_model(u.model);
                if core.weight_updates.is_power_of_two() {
                    eprintln!("planner: weights of learner step {} in use ({} updates)", u.step, core.weight_updates);
                }
            }
            if let (Some(l), Some((lo, hi))) = (&learner, a.learn.learn_goals) {
                let train = (lo..=hi).contains(&g.goal_id);
                if train != training {
                    l.pause(!train);
                    training = train;
                    eprintln!("planner: goal {}: learning {}", g.goal_id, if train { "on" } else { "paused" });
                }
            }
            let t0 = std::time::Instant::now();
            let answer = core.answer(g.header.seq, g.goal_id, g.position_m, r);
            latency[training as usize].us.push(t0.elapsed().as_secs_f64() * 1e6);
            if core.repeated_requests > repeated {
                eprintln!("planner: goal {}: request {} repeated; its chunk sent again", g.goal_id, g.header.seq);
            }
            match answer {
                Ok(actions) => {
                    let chunk =
                        ActionChunk::new(crate::header_after(g.header.seq, &clock, g.header.stamp_ns, "map"), g.goal_id, pose.world_from_base, &actions)?;
                    out.publish(&chunk, &[])?;
                }
                Err(e @ PlanError::GoalOutsideContext { .. }) => {
                    eprintln!("planner: goal {}: {e}", g.goal_id);
                    let ev = messages::EpisodeEvent {
                        header: crate::header_after(g.header.seq, &clock, g.header.stamp_ns, "map"),
                        goal_id: g.goal_id,
                        kind: messages::EpisodeEventKind::GoalUnreachable,
                        ..Default::default()
                    };
                    verdicts.publish(&ev, &[])?;
                }
                Err(e) => eprintln!("planner: goal {}: {e}", g.goal_id),
            }
        }
    }
}
