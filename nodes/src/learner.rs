//! Online imitation in the planner process (`planner --learn`). Labelled queries (a teacher's
//! expert chunk for a state the robot visited, with the goal-aware context the query was
//! asked in) go into a replay buffer owned by a background thread, which runs training steps
//! (Eq. 6, `models::imitation`) in a thread pool of its own at a bounded share of a core and
//! hands complete weights back; the planner takes them only between queries
//! ([`Learner::take_update`]). Checkpoints (weights, optimizer, buffer) are written to a new
//! directory and then named in `CURRENT`, so a crash leaves the previous one whole.

use models::burn::module::Module;
use models::burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use models::imitation::{step_loss, HostBatch};
use models::planner::{query_features, VntPa};
use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Clone, Debug, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct LearnConfig {
    /// AdamW's learning rate after the warm-up.
    pub lr: f64,
    pub warmup_steps: usize,
    pub weight_decay: f64,
    /// Labelled queries the buffer keeps; the oldest go first.
    pub buffer: usize,
    /// Goals per training step, and queries of each goal.
    pub contexts: usize,
    pub queries: usize,
    /// Steps in all (0: no limit).
    pub max_steps: usize,
    /// The share of one core the learner may use: after a step of t seconds it sleeps
    /// t (1 - share) / share.
    pub cpu_share: f64,
    /// Threads of the learner's own pool (Burn's kernels run there, not in the planner's).
    pub threads: usize,
    /// Their nice value: above the planner's, so a query preempts a training step.
    pub nice: i32,
    /// Steps between weight hand-overs to the planner.
    pub publish_every: usize,
    /// Steps between checkpoints (with a checkpoint directory).
    pub checkpoint_every: usize,
    /// Labels needed before the first step.
    pub min_labels: usize,
    /// Every `holdout_every`-th label is held out of training and scores the weights
    /// (0: none held out, no rollback).
    pub holdout_every: usize,
    /// Roll back to the starting weights when their cross-entropy on the held-out labels is
    /// lower than the learned weights' by more than this (checked every `publish_every` steps).
    pub rollback_margin: f64,
    /// A context with more keyframes trains on an ordered random subset of this many.
    pub max_keyframes: usize,
    pub pose_noise_m: f64,
    pub heading_noise_rad: f64,
    pub seed: u64,
}

impl Default for LearnConfig {
    fn default() -> Self {
        Self {
            lr: 1e-4,
            warmup_steps: 20,
            weight_decay: 0.0,
            buffer: 20_000,
            contexts: 4,
            queries: 16,
            max_steps: 0,
            cpu_share: 0.5,
            threads: 1,
            nice: 10,
            publish_every: 10,
            checkpoint_every: 50,
            min_labels: 32,
            holdout_every: 10,
            rollback_margin: 0.05,
            max_keyframes: 256,
            pose_noise_m: 0.0,
            heading_noise_rad: 0.0,
            seed: 0,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    #[error("learner config: {0}")]
    Config(String),
    #[error("learner checkpoint {path}: {msg}")]
    Checkpoint { path: String, msg: String },
    #[error("learner thread: {0}")]
    Thread(String),
}

fn ckpt_err(path: &Path) -> impl Fn(String) -> LearnError + '_ {
    move |msg| LearnError::Checkpoint { path: path.display().to_string(), msg }
}

/// The keyframes of a planner context as a query saw them: shared, not copied, while the
/// context does not change (`PlannerCore` keeps its context in these `Arc`s).
#[derive(Clone, Debug)]
pub struct ContextSnapshot {
    pub poses: Arc<Vec<[f32; 3]>>,
    pub features: Arc<Vec<f32>>,
}

impl ContextSnapshot {
    /// A content hash: the name of the context in a checkpoint (FNV-1a over every float).
    pub fn id(&self) -> u64 {
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        for v in self.poses.iter().flatten().chain(self.features.iter()) {
            h = (h ^ v.to_bits() as u64).wrapping_mul(0x0000_0100_0000_01b3);
        }
        h ^ self.poses.len() as u64
    }

    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }
}

/// One labelled query: the expert's chunk from `robot` toward `goal` in `context`.
#[derive(Clone, Debug)]
pub struct LabelledQuery {
    pub context: ContextSnapshot,
    pub goal: [f32; 2],
    pub robot: [f32; 3],
    pub actions: Vec<u8>,
}

/// What the learner has done, for logs and the adaptation report.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct LearnStats {
    pub step: usize,
    pub labels_seen: usize,
    pub labels_held_out: usize,
    pub buffer: usize,
    pub updates_published: usize,
    /// Steps whose loss or update was not finite: the weights were kept.
    pub rejected_steps: usize,
    pub rollbacks: usize,
    pub train_s: f64,
    /// Mean cross-entropy of the last `publish_every` steps.
    pub loss: f64,
    /// Held-out cross-entropy of the learned and of the starting weights, last checked.
    pub holdout_loss: Option<f64>,
    pub holdout_loss_start: Option<f64>,
}

/// Complete weights for the planner, made at a step boundary of the learner.
pub struct Update {
    pub step: usize,
    pub model: VntPa,
}

enum Msg {
    Label(Box<LabelledQuery>),
    Pause(bool),
}

/// The handle the planner holds; the training runs on its thread.
pub struct Learner {
    /// The step and the labelled queries of the checkpoint it resumed from.
    pub resumed: Option<(usize, usize)>,
    tx: Option<Sender<Msg>>,
    slot: Arc<Mutex<Option<Update>>>,
    stats: Arc<Mutex<LearnStats>>,
    thread: Option<std::thread::JoinHandle<Result<(), LearnError>>>,
}

impl Learner {
    /// Starts learning from `model` (the planner's weights). With `dir`, checkpoints go there
    /// and, if one is there and `resume` is set, training resumes from it (weights, optimizer,
    /// buffer, step); the planner should then plan with [`Learner::take_update`]'s first update.
    pub fn start(model: &VntPa, cfg: LearnConfig, dir: Option<PathBuf>, resume: bool, tokens: usize) -> Result<Self, LearnError> {
        if !(cfg.cpu_share > 0.0 && cfg.cpu_share <= 1.0) {
            return Err(LearnError::Config(format!("cpu share {} is not in (0, 1]", cfg.cpu_share)));
        }
        if cfg.contexts == 0 || cfg.queries == 0 || cfg.buffer == 0 || cfg.threads == 0 || cfg.publish_every == 0 || cfg.lr.is_nan() || cfg.lr <= 0.0 {
            return Err(LearnError::Config(format!("contexts, queries, buffer, threads and publish_every must be > 0 and lr > 0: {cfg:?}")));
        }
        let (tx, rx) = std::sync::mpsc::channel();
        let slot = Arc::new(Mutex::new(None));
        let stats = Arc::new(Mutex::new(LearnStats::default()));
        let start = model.clone();
        let dim = model.config.d_token;
        let restored = match (&dir, resume) {
            (Some(d), true) => Checkpoint::read(d, &start, tokens, dim)?,
            _ => None,
        };
        let nice = cfg.nice;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(cfg.threads)
            .thread_name(|i| format!("learner-{i}"))
            .start_handler(move |_| lower_priority(nice))
            .build()
            .map_err(|e| LearnError::Thread(e.to_string()))?;
        let resumed = restored.as_ref().map(|c| (c.stats.step, c.buffer.len() + c.holdout.len()));
        let (slot2, stats2) = (slot.clone(), stats.clone());
        let thread = std::thread::Builder::new()
            .name("learner".into())
            .spawn(move || {
                lower_priority(nice);
                pool.install(|| Trainer::new(start, cfg, dir, restored, tokens, dim, slot2, stats2).run(rx))
            })
            .map_err(|e| LearnError::Thread(e.to_string()))?;
        Ok(Self { resumed, tx: Some(tx), slot, stats, thread: Some(thread) })
    }

    /// Adds a labelled query to the buffer (or the held-out set).
    pub fn add(&self, q: LabelledQuery) {
        if let Some(tx) = &self.tx {
            let _ = tx.send(Msg::Label(Box::new(q)));
        }
    }

    /// Stops or resumes training steps (labels are still taken).
    pub fn pause(&self, paused: bool) {
        if let Some(tx) = &self.tx {
            let _ = tx.send(Msg::Pause(paused));
        }
    }

    /// The newest complete weights the learner has handed over since the last call, if any.
    /// Never blocks: a hand-over in progress is taken at the next query.
    pub fn take_update(&self) -> Option<Update> {
        self.slot.try_lock().ok().and_then(|mut s| s.take())
    }

    pub fn stats(&self) -> LearnStats {
        self.stats.lock().map(|s| s.clone()).unwrap_or_default()
    }

    /// Ends the thread after its current step (and a last checkpoint).
    pub fn stop(mut self) -> Result<LearnStats, LearnError> {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            t.join().map_err(|_| LearnError::Thread("panicked".into()))??;
        }
        Ok(self.stats())
    }
}

impl Drop for Learner {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The learner's threads yield to the planner's: `nice` for the calling thread (Linux
/// applies `setpriority` to a thread id).
fn lower_priority(nice: i32) {
    // SAFETY: plain syscalls on the calling thread's own id.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, nice);
    }
}

struct Trainer {
    start: VntPa,
    cfg: LearnConfig,
    dir: Option<PathBuf>,
    tokens: usize,
    dim: usize,
    slot: Arc<Mutex<Option<Update>>>,
    stats: Arc<Mutex<LearnStats>>,
    buffer: VecDeque<LabelledQuery>,
    holdout: VecDeque<LabelledQuery>,
    restored: Option<Checkpoint>,
    st: LearnStats,
}

impl Trainer {
    #[allow(clippy::too_many_arguments)]
    fn new(
        start: VntPa,
        cfg: LearnConfig,
        dir: Option<PathBuf>,
        restored: Option<Checkpoint>,
        tokens: usize,
        dim: usize,
        slot: Arc<Mutex<Option<Update>>>,
        stats: Arc<Mutex<LearnStats>>,
    ) -> Self {
        Self { start, cfg, dir, tokens, dim, slot, stats, buffer: VecDeque::new(), holdout: VecDeque::new(), restored, st: LearnStats::default() }
    }

    fn take(&mut self, q: LabelledQuery) {
        self.st.labels_seen += 1;
        let held = self.cfg.holdout_every > 0 && self.st.labels_seen.is_multiple_of(self.cfg.holdout_every);
        let (list, cap) = if held { (&mut self.holdout, (self.cfg.buffer / self.cfg.holdout_every).max(16)) } else { (&mut self.buffer, self.cfg.buffer) };
        list.push_back(q);
        while list.len() > cap {
            list.pop_front();
        }
        self.st.labels_held_out = self.holdout.len();
        self.st.buffer = self.buffer.len();
    }

    fn run(mut self, rx: Receiver<Msg>) -> Result<(), LearnError> {
        let ad = self.start.devices().into_iter().next().unwrap_or_else(models::cpu_device).autodiff();
        // `train` turns the tracking a plain device drops back on.
        let to_ad = |m: VntPa| m.fork(&ad).train();
        let mut model = to_ad(self.start.clone());
        let adamw = AdamWConfig::new().with_beta_1(0.9).with_beta_2(0.95).with_epsilon(1e-8).with_weight_decay(self.cfg.weight_decay as f32);
        let mut optim = adamw.init();
        if let Some(c) = self.restored.take() {
            model = to_ad(c.model);
            if let Some(o) = c.optim_path.as_ref().filter(|p| p.exists()) {
                optim = optim.load(o).map_err(|e| ckpt_err(o)(e.to_string()))?;
            }
            self.st = c.stats;
            self.buffer = c.buffer.into();
            self.holdout = c.holdout.into();
            self.st.buffer = self.buffer.len();
            self.put(self.st.step, &model);
        }
        let mut rng = sim::rng::Rng::derive(self.cfg.seed, 0x1ea7);
        let (mut paused, mut losses) = (false, vec![]);
        'outer: loop {
            let budget_left = self.cfg.max_steps == 0 || self.st.step < self.cfg.max_steps;
            let ready = !paused && budget_left && self.buffer.len() >= self.cfg.min_labels.max(1);
            // Drain what arrived; wait for more when there is nothing to train on.
            loop {
                let msg = match ready {
                    true => match rx.try_recv() {
                        Ok(m) => m,
                        Err(std::sync::mpsc::TryRecvError::Empty) => break,
                        Err(std::sync::mpsc::TryRecvError::Disconnected) => break 'outer,
                    },
                    false => match rx.recv_timeout(Duration::from_millis(100)) {
                        Ok(m) => m,
                        Err(RecvTimeoutError::Timeout) => continue 'outer,
                        Err(RecvTimeoutError::Disconnected) => break 'outer,
                    },
                };
                match msg {
                    Msg::Label(q) => self.take(*q),
                    Msg::Pause(p) => paused = p,
                }
                if !ready {
                    // Labels may now suffice: look again.
                    self.share_stats();
                    continue 'outer;
                }
            }
            self.share_stats();
            if !ready {
                continue;
            }
            let t0 = Instant::now();
            let hb = batch(&self.cfg, &self.buffer, &mut rng, self.tokens, self.dim, model.config.horizon);
            let (ctx, q, actions, aux) = hb.tensors(&ad, self.tokens, self.dim);
            let sl = step_loss(&model, &ctx, &q, actions, &aux, 0.0, None);
            self.st.step += 1;
            let lr = self.cfg.lr * (self.st.step as f64 / self.cfg.warmup_steps.max(1) as f64).min(1.0);
            if sl.cross_entropy.is_finite() {
                let grads = GradientsParams::from_grads(sl.loss.backward(), &model);
                let before = model.clone();
                model = optim.step(lr, model, grads);
                if models::params::non_finite_elements(&model) > 0 {
                    // An update that broke the weights is undone and its moments dropped.
                    model = before;
                    optim = adamw.init();
                    self.st.rejected_steps += 1;
                } else {
                    losses.push(sl.cross_entropy as f64);
                }
            } else {
                self.st.rejected_steps += 1;
            }
            let took = t0.elapsed();
            self.st.train_s += took.as_secs_f64();
            if self.st.step.is_multiple_of(self.cfg.publish_every) {
                self.st.loss = losses.iter().sum::<f64>() / losses.len().max(1) as f64;
                losses.clear();
                if self.rolled_back(&model) {
                    model = to_ad(self.start.clone());
                    optim = adamw.init();
                    self.st.rollbacks += 1;
                }
                self.put(self.st.step, &model);
            }
            if self.st.step.is_multiple_of(self.cfg.checkpoint_every.max(1)) {
                self.checkpoint(&model, &optim)?;
            }
            self.share_stats();
            let rest = took.as_secs_f64() * (1.0 - self.cfg.cpu_share) / self.cfg.cpu_share;
            if rest > 0.0 {
                std::thread::sleep(Duration::from_secs_f64(rest.min(10.0)));
            }
        }
        if self.st.step > 0 {
            self.checkpoint(&model, &optim)?;
        }
        self.share_stats();
        Ok(())
    }

    fn share_stats(&self) {
        if let Ok(mut s) = self.stats.lock() {
            *s = self.st.clone();
        }
    }

    /// Hands complete inference weights to the planner (replacing any it has not taken).
    fn put(&mut self, step: usize, model: &VntPa) {
        let update = Update { step, model: model.valid() };
        if let Ok(mut s) = self.slot.lock() {
            *s = Some(update);
            self.st.updates_published += 1;
        }
    }

    /// Scores the learned and the starting weights on the held-out labels; true when the
    /// starting ones are better by more than the margin.
    fn rolled_back(&mut self, model: &VntPa) -> bool {
        if self.holdout.len() < 8 {
            return false;
        }
        let infer = model.valid();
        let mut rng = sim::rng::Rng::derive(self.cfg.seed, 0x401d);
        let cfg = LearnConfig { contexts: self.holdout.len().min(8), queries: 8, pose_noise_m: 0.0, heading_noise_rad: 0.0, ..self.cfg.clone() };
        let hb = batch(&cfg, &self.holdout, &mut rng, self.tokens, self.dim, infer.config.horizon);
        let dev = infer.devices().into_iter().next().unwrap_or_else(models::cpu_device);
        let loss = |m: &VntPa| {
            let (ctx, q, actions, aux) = hb.clone().tensors(&dev, self.tokens, self.dim);
            step_loss(m, &ctx, &q, actions, &aux, 0.0, None).cross_entropy as f64
        };
        let (now, start) = (loss(&infer), loss(&self.start));
        self.st.holdout_loss = Some(now);
        self.st.holdout_loss_start = Some(start);
        now.is_finite() && start.is_finite() && now > start + self.cfg.rollback_margin
    }

    fn checkpoint(&self, model: &VntPa, optim: &ModuleOptimizer) -> Result<(), LearnError> {
        let Some(dir) = &self.dir else { return Ok(()) };
        Checkpoint::write(dir, model, optim, &self.st, &self.buffer, &self.holdout, self.tokens * self.dim)
    }
}

/// A training batch of `cfg.contexts` goals drawn from `labels`, each with up to
/// `cfg.queries` of its labelled queries (a goal's labels share one context).
pub fn batch(cfg: &LearnConfig, labels: &VecDeque<LabelledQuery>, rng: &mut sim::rng::Rng, tokens: usize, dim: usize, horizon: usize) -> HostBatch {
    // Goals are (context, goal) pairs; each label belongs to one.
    let mut goals: BTreeMap<(u64, [u32; 2]), Vec<usize>> = BTreeMap::new();
    let mut ids: BTreeMap<*const Vec<f32>, u64> = BTreeMap::new();
    for (i, l) in labels.iter().enumerate() {
        let id = *ids.entry(Arc::as_ptr(&l.context.features)).or_insert_with(|| l.context.id());
        goals.entry((id, [l.goal[0].to_bits(), l.goal[1].to_bits()])).or_default().push(i);
    }
    let goals: Vec<Vec<usize>> = goals.into_values().collect();
    let picks: Vec<&Vec<usize>> = (0..cfg.contexts).map(|_| &goals[rng.below(goals.len())]).collect();
    let cap = |n: usize| if cfg.max_keyframes > 0 { n.min(cfg.max_keyframes) } else { n };
    let n = picks.iter().map(|g| cap(labels[g[0]].context.len())).max().unwrap_or(1).max(1);
    let (b, q, per, h) = (picks.len(), cfg.queries, tokens * dim, horizon);
    let mut hb = HostBatch::zeros(b, n, q, h, per);
    let noise = |rng: &mut sim::rng::Rng, a: f64| if a > 0.0 { rng.range(-a, a) } else { 0.0 };
    for (bi, g) in picks.iter().enumerate() {
        let ctx = &labels[g[0]].context;
        let count = ctx.len();
        let kept = rng.ordered_subset(count, cap(count));
        for (slot, &j) in kept.iter().enumerate() {
            let k = bi * n + slot;
            hb.tokens[k * per..(k + 1) * per].copy_from_slice(&ctx.features[j * per..(j + 1) * per]);
            let p = ctx.poses[j];
            let (x, y, t) =
                (p[0] as f64 + noise(rng, cfg.pose_noise_m), p[1] as f64 + noise(rng, cfg.pose_noise_m), p[2] as f64 + noise(rng, cfg.heading_noise_rad));
            hb.poses[k * 3..k * 3 + 3].copy_from_slice(&[x as f32, y as f32, t as f32]);
            hb.order[k] = j as f32;
            hb.pad[k] = false;
        }
        let goal = labels[g[0]].goal;
        hb.goal[bi * 2..bi * 2 + 2].copy_from_slice(&goal);
        let mut order: Vec<usize> = g.to_vec();
        rng.shuffle(&mut order);
        for qi in 0..q {
            let l = &labels[order[qi % order.len()]];
            let r = l.robot;
            let (x, y, t) =
                (r[0] as f64 + noise(rng, cfg.pose_noise_m), r[1] as f64 + noise(rng, cfg.pose_noise_m), r[2] as f64 + noise(rng, cfg.heading_noise_rad));
            let k = bi * q + qi;
            hb.robot[k * 3..k * 3 + 3].copy_from_slice(&[x as f32, y as f32, t as f32]);
            hb.features[k * 3..k * 3 + 3].copy_from_slice(&query_features([x, y, t], [goal[0] as f64, goal[1] as f64]));
            // A chunk shorter than H (a STOP cut it) is padded with STOP, as the expert's are.
            for s in 0..h {
                hb.actions[k * h + s] = l.actions.get(s).copied().unwrap_or(0) as i64;
            }
        }
    }
    hb
}

const BUFFER_MAGIC: &[u8; 8] = b"VNTLRN\x00\x01";

/// A checkpoint directory `DIR/step-N/`: `model.bpk`, `optim.bpk`, `stats.json`,
/// `labels.bin`; the contexts the labels refer to are `DIR/contexts/ID.bin`, written once.
struct Checkpoint {
    model: VntPa,
    optim_path: Option<PathBuf>,
    stats: LearnStats,
    buffer: Vec<LabelledQuery>,
    holdout: Vec<LabelledQuery>,
}

impl Checkpoint {
    fn write(
        dir: &Path,
        model: &VntPa,
        optim: &ModuleOptimizer,
        st: &LearnStats,
        buffer: &VecDeque<LabelledQuery>,
        holdout: &VecDeque<LabelledQuery>,
        per: usize,
    ) -> Result<(), LearnError> {
        let io = |p: &Path| {
            let p = p.to_path_buf();
            move |e: std::io::Error| LearnError::Checkpoint { path: p.display().to_string(), msg: e.to_string() }
        };
        let ctx_dir = dir.join("contexts");
        std::fs::create_dir_all(&ctx_dir).map_err(io(&ctx_dir))?;
        let step_dir = dir.join(format!("step-{}", st.step));
        std::fs::create_dir_all(&step_dir).map_err(io(&step_dir))?;
        let mut labels = BUFFER_MAGIC.to_vec();
        let mut written: BTreeMap<*const Vec<f32>, u64> = BTreeMap::new();
        for list in [buffer, holdout] {
            labels.extend_from_slice(&(list.len() as u64).to_le_bytes());
            for l in list {
                let id = match written.get(&Arc::as_ptr(&l.context.features)) {
                    Some(id) => *id,
                    None => {
                        let id = l.context.id();
                        let path = ctx_dir.join(format!("{id:016x}.bin"));
                        if !path.exists() {
                            crate::write_atomic(&path, &context_bytes(&l.context, per)).map_err(io(&path))?;
                        }
                        written.insert(Arc::as_ptr(&l.context.features), id);
                        id
                    }
                };
                labels.extend_from_slice(&id.to_le_bytes());
                l.goal.iter().chain(&l.robot).for_each(|v| labels.extend_from_slice(&v.to_le_bytes()));
                labels.push(l.actions.len().min(255) as u8);
                labels.extend_from_slice(&l.actions[..l.actions.len().min(255)]);
            }
        }
        let lpath = step_dir.join("labels.bin");
        crate::write_atomic(&lpath, &labels).map_err(io(&lpath))?;
        let mpath = step_dir.join("model.bpk");
        model.valid().save_file(&mpath).map_err(|e| ckpt_err(&mpath)(e.to_string()))?;
        let opath = step_dir.join("optim.bpk");
        optim.save(&opath).map_err(|e| ckpt_err(&opath)(e.to_string()))?;
        let spath = step_dir.join("stats.json");
        let json = serde_json::to_vec_pretty(st).map_err(|e| ckpt_err(&spath)(e.to_string()))?;
        crate::write_atomic(&spath, &json).map_err(io(&spath))?;
        let current = dir.join("CURRENT");
        crate::write_atomic(&current, format!("step-{}\n", st.step).as_bytes()).map_err(io(&current))?;
        // Older step directories are no longer named by CURRENT.
        if let Ok(rd) = std::fs::read_dir(dir) {
            for e in rd.flatten() {
                let name = e.file_name().to_string_lossy().to_string();
                if name.starts_with("step-") && name != format!("step-{}", st.step) {
                    let _ = std::fs::remove_dir_all(e.path());
                }
            }
        }
        Ok(())
    }

    /// The checkpoint `DIR/CURRENT` names, or `None` when there is none yet.
    fn read(dir: &Path, like: &VntPa, tokens: usize, dim: usize) -> Result<Option<Self>, LearnError> {
        let current = dir.join("CURRENT");
        if !current.exists() {
            return Ok(None);
        }
        let name = std::fs::read_to_string(&current).map_err(|e| ckpt_err(&current)(e.to_string()))?;
        let step_dir = dir.join(name.trim());
        let mpath = step_dir.join("model.bpk");
        let model = like.clone().try_load_file(&mpath).map_err(|e| ckpt_err(&mpath)(e.to_string()))?;
        let spath = step_dir.join("stats.json");
        let stats: LearnStats =
            std::fs::read(&spath).map_err(|e| e.to_string()).and_then(|b| serde_json::from_slice(&b).map_err(|e| e.to_string())).map_err(ckpt_err(&spath))?;
        let lpath = step_dir.join("labels.bin");
        let bytes = std::fs::read(&lpath).map_err(|e| ckpt_err(&lpath)(e.to_string()))?;
        let mut contexts: BTreeMap<u64, ContextSnapshot> = BTreeMap::new();
        let mut lists = parse_labels(&bytes, |id| {
            if let Some(c) = contexts.get(&id) {
                return Ok(c.clone());
            }
            let p = dir.join("contexts").join(format!("{id:016x}.bin"));
            let b = std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))?;
            let c = parse_context_snapshot(&b, tokens * dim).map_err(|e| format!("{}: {e}", p.display()))?;
            contexts.insert(id, c.clone());
            Ok(c)
        })
        .map_err(ckpt_err(&lpath))?;
        let holdout = lists.pop().unwrap_or_default();
        let buffer = lists.pop().unwrap_or_default();
        Ok(Some(Self { model, optim_path: Some(step_dir.join("optim.bpk")), stats, buffer, holdout }))
    }
}

fn context_bytes(c: &ContextSnapshot, per: usize) -> Vec<u8> {
    let mut b = Vec::with_capacity(16 + c.features.len() * 4 + c.len() * 12);
    b.extend_from_slice(&(c.len() as u64).to_le_bytes());
    b.extend_from_slice(&(per as u64).to_le_bytes());
    c.poses.iter().flatten().chain(c.features.iter()).for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
    b
}

fn parse_context_snapshot(b: &[u8], per: usize) -> Result<ContextSnapshot, String> {
    let u64_at = |o: usize| b.get(o..o + 8).and_then(|s| s.try_into().ok()).map(u64::from_le_bytes);
    let (n, p) = (u64_at(0).ok_or("truncated")?, u64_at(8).ok_or("truncated")?);
    if p != per as u64 {
        return Err(format!("{p} floats a keyframe, the planner takes {per}"));
    }
    let want = (n as usize).checked_mul(3 + per).and_then(|f| f.checked_mul(4)).and_then(|x| x.checked_add(16));
    if want != Some(b.len()) {
        return Err(format!("{} bytes, which {n} keyframes do not fill", b.len()));
    }
    let f: Vec<f32> = b[16..].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    if f.iter().any(|v| !v.is_finite()) {
        return Err("non-finite values".into());
    }
    let n = n as usize;
    let poses = f[..n * 3].chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    Ok(ContextSnapshot { poses: Arc::new(poses), features: Arc::new(f[n * 3..].to_vec()) })
}

/// The buffer and held-out lists of `labels.bin`; `context(id)` supplies each label's context.
fn parse_labels(b: &[u8], mut context: impl FnMut(u64) -> Result<ContextSnapshot, String>) -> Result<Vec<Vec<LabelledQuery>>, String> {
    if b.len() < 8 || &b[..8] != BUFFER_MAGIC {
        return Err("not a learner label file (bad magic)".into());
    }
    let mut at = 8;
    let mut take = |n: usize| -> Result<&[u8], String> {
        let s = b.get(at..at + n).ok_or_else(|| format!("truncated at byte {at}"))?;
        at += n;
        Ok(s)
    };
    let mut lists = vec![];
    for _ in 0..2 {
        let count = u64::from_le_bytes(take(8)?.try_into().map_err(|_| "count")?);
        let mut list = Vec::with_capacity((count as usize).min(1 << 20));
        for _ in 0..count {
            let id = u64::from_le_bytes(take(8)?.try_into().map_err(|_| "id")?);
            let f: Vec<f32> = take(20)?.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
            let len = take(1)?[0] as usize;
            let actions = take(len)?.to_vec();
            if f.iter().any(|v| !v.is_finite()) || actions.iter().any(|&a| a > 3) || len == 0 {
                return Err(format!("label of context {id:016x}: values no label has"));
            }
            list.push(LabelledQuery { context: context(id)?, goal: [f[0], f[1]], robot: [f[2], f[3], f[4]], actions });
        }
        lists.push(list);
    }
    if at != b.len() {
        return Err(format!("{} trailing bytes", b.len() - at));
    }
    Ok(lists)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> VntPa {
        let cfg = models::config::PlannerConfig { l_map: 1, l_read: 1, ..models::config::PlannerConfig::cpu() };
        VntPa::new(&cfg, &models::cpu_device())
    }

    fn context() -> ContextSnapshot {
        let poses = vec![[0.0, 0.0, 0.0], [1.0, 0.5, 1.0], [2.0, -0.5, 2.0]];
        let features = (0..3 * 256 * 32).map(|i| ((i * 7) % 23) as f32 * 0.01).collect();
        ContextSnapshot { poses: Arc::new(poses), features: Arc::new(features) }
    }

    /// Labels that always take `action`, from poses around the context, for one goal.
    fn labels_of(ctx: &ContextSnapshot, n: usize, action: u8) -> Vec<LabelledQuery> {
        (0..n)
            .map(|i| LabelledQuery {
                context: ctx.clone(),
                goal: [3.0, 1.0],
                robot: [0.1 * i as f32, 0.05 * i as f32, 0.3 * i as f32],
                actions: vec![action; 8],
            })
            .collect()
    }

    /// Labels that always turn left.
    fn labels(ctx: &ContextSnapshot, n: usize) -> Vec<LabelledQuery> {
        labels_of(ctx, n, 2)
    }

    /// The network's chunk (greedy, no guard) for one labelled query.
    fn chunk(m: &VntPa, q: &LabelledQuery) -> Vec<usize> {
        let dev = models::cpu_device();
        let mut rng = sim::rng::Rng::new(1);
        let cfg = LearnConfig { contexts: 1, queries: 1, ..Default::default() };
        let hb = batch(&cfg, &VecDeque::from(vec![q.clone()]), &mut rng, 256, 32, m.config.horizon);
        let (ctx, qi, _, _) = hb.tensors(&dev, 256, 32);
        let z = m.read(&m.goal_context(&ctx), &qi).squeeze_dim::<2>(1);
        m.decode_chunks(z, Default::default(), Default::default()).remove(0)
    }

    fn wait_for(l: &Learner, step: usize) -> LearnStats {
        let t0 = Instant::now();
        loop {
            let s = l.stats();
            if s.step >= step || t0.elapsed() > Duration::from_secs(120) {
                return s;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    #[test]
    fn learning_on_labels_moves_the_network_to_them_and_hands_over_complete_weights() {
        let m = model();
        let ctx = context();
        // A turn the untrained network does not start with (its weights are drawn afresh).
        let before = chunk(&m, &labels(&ctx, 1)[0]);
        let turn = if before[0] == 2 { 3 } else { 2 };
        let qs = labels_of(&ctx, 40, turn);
        let cfg =
            LearnConfig { lr: 3e-3, warmup_steps: 1, min_labels: 8, publish_every: 10, max_steps: 60, cpu_share: 1.0, holdout_every: 0, ..Default::default() };
        let l = Learner::start(&m, cfg, None, false, 256).expect("start");
        assert!(l.take_update().is_none(), "nothing before the first step");
        qs.iter().for_each(|q| l.add(q.clone()));
        let st = wait_for(&l, 60);
        assert_eq!((st.step, st.labels_seen, st.buffer, st.rejected_steps), (60, 40, 40, 0), "{st:?}");
        let u = l.take_update().expect("an update");
        assert_eq!(u.step, 60);
        assert!(l.take_update().is_none(), "an update is taken once");
        assert_eq!(models::params::non_finite_elements(&u.model), 0);
        let after = chunk(&u.model, &qs[0]);
        assert!(after.iter().all(|&a| a == turn as usize), "learned chunk {after:?} (before {before:?})");
        assert!(st.loss < 0.2, "{st:?}");
        let st = l.stop().expect("stop");
        assert_eq!(st.step, 60, "the budget holds");
    }

    #[test]
    fn a_learner_killed_mid_training_resumes_its_weights_buffer_and_step() {
        let dir = std::env::temp_dir().join(format!("vnt-learn-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let m = model();
        let ctx = context();
        let qs = labels(&ctx, 30);
        let cfg = LearnConfig {
            lr: 1e-3,
            min_labels: 8,
            publish_every: 5,
            checkpoint_every: 10,
            max_steps: 20,
            cpu_share: 1.0,
            holdout_every: 5,
            ..Default::default()
        };
        let l = Learner::start(&m, cfg.clone(), Some(dir.clone()), false, 256).expect("start");
        qs.iter().for_each(|q| l.add(q.clone()));
        wait_for(&l, 20);
        let first = l.stop().expect("stop");
        assert_eq!((first.step, first.buffer, first.labels_held_out), (20, 24, 6));
        assert_eq!(std::fs::read_to_string(dir.join("CURRENT")).expect("CURRENT").trim(), "step-20");
        // A crash while a new checkpoint was half written leaves CURRENT on the old one.
        std::fs::create_dir_all(dir.join("step-30")).expect("mkdir");
        std::fs::write(dir.join("step-30").join("model.bpk"), b"torn").expect("torn");
        let saved = m.clone().try_load_file(dir.join("step-20").join("model.bpk")).expect("saved weights");
        // Resumed with its budget spent, it hands over the restored weights and trains no more.
        let r = Learner::start(&m, cfg.clone(), Some(dir.clone()), true, 256).expect("resume");
        std::thread::sleep(Duration::from_millis(300));
        let u = r.take_update().expect("the restored weights are handed over first");
        assert_eq!(u.step, 20);
        assert_eq!(chunk(&u.model, &qs[1]), chunk(&saved, &qs[1]));
        assert_eq!(r.stop().expect("stop").step, 20);
        let r = Learner::start(&m, LearnConfig { max_steps: 25, ..cfg }, Some(dir.clone()), true, 256).expect("resume");
        let st = wait_for(&r, 25);
        assert_eq!((st.step, st.buffer, st.labels_held_out, st.labels_seen), (25, 24, 6, 30), "{st:?}");
        drop(r);
        // A damaged label file is named.
        std::fs::write(dir.join("step-25").join("labels.bin"), b"VNTLRN\x00\x01\x05").expect("damage");
        let e = Learner::start(&m, LearnConfig::default(), Some(dir.clone()), true, 256).err().expect("damaged").to_string();
        assert!(e.contains("labels.bin") && e.contains("truncated"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_paused_learner_takes_labels_but_trains_only_when_resumed() {
        let m = model();
        let ctx = context();
        let cfg = LearnConfig { min_labels: 4, publish_every: 1, max_steps: 3, cpu_share: 1.0, holdout_every: 0, ..Default::default() };
        let l = Learner::start(&m, cfg, None, false, 256).expect("start");
        l.pause(true);
        labels(&ctx, 8).into_iter().for_each(|q| l.add(q));
        std::thread::sleep(Duration::from_millis(500));
        let st = l.stats();
        assert_eq!((st.labels_seen, st.step), (8, 0), "{st:?}");
        l.pause(false);
        assert_eq!(wait_for(&l, 3).step, 3);
    }

    #[test]
    fn a_step_that_breaks_the_weights_is_undone() {
        let m = model();
        let ctx = context();
        let cfg =
            LearnConfig { lr: 1e12, warmup_steps: 1, min_labels: 4, publish_every: 2, max_steps: 6, cpu_share: 1.0, holdout_every: 0, ..Default::default() };
        let l = Learner::start(&m, cfg, None, false, 256).expect("start");
        labels(&ctx, 8).into_iter().for_each(|q| l.add(q));
        let st = wait_for(&l, 6);
        let u = l.take_update().expect("an update");
        assert_eq!(models::params::non_finite_elements(&u.model), 0, "{st:?}");
        assert!(st.rejected_steps > 0, "an update of size 1e12 must break something: {st:?}");
        assert!(Learner::start(&m, LearnConfig { cpu_share: 0.0, ..Default::default() }, None, false, 256).is_err());
    }
}
