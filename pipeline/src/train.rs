//! Imitation training of VNT-PA (paper Sec. III-E, IV-A), on cached features only.
//!
//! Each step draws B (context, goal) samples and Q query poses per goal: the goal-aware
//! context is computed once and read by all Q queries. Context and robot poses get uniform
//! noise (+-0.1 m per axis, +-0.2 rad) and the whole world frame a random rotation. AdamW
//! (0.9, 0.95, weight decay 0.05), linear warm-up, linear decay to 5% over the last 15% of
//! steps. The batch of step t is a pure function of (seed, t), so a resumed run continues
//! exactly where it stopped.

use crate::cache::FeatureCache;
use crate::samples::SampleSet;
use crate::{io_err, read_json, write_json, PipelineError, Result};
use models::burn::module::Module;
use models::burn::optim::{AdamWConfig, GradientsParams};
use models::burn::prelude::*;
use models::config::{PlannerConfig, SCAN_RANGE_M, SCAN_RAYS};
pub use models::imitation::{step_loss, HostBatch, PartShare, StepLoss};
use models::planner::{query_features, VntPa};
use serde::{Deserialize, Serialize};
use sim::rng::Rng;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainConfig {
    pub steps: usize,
    pub contexts_per_batch: usize,
    pub queries_per_context: usize,
    pub peak_lr: f64,
    pub warmup_steps: usize,
    pub weight_decay: f64,
    pub pose_noise_m: f64,
    pub heading_noise_rad: f64,
    pub rotate_world: bool,
    pub seed: u64,
    pub checkpoint_every: usize,
    /// Weight of the auxiliary geodesic loss (when the planner has the heads).
    #[serde(default = "default_aux_weight")]
    pub aux_weight: f64,
    /// Start from these weights instead of a random init (see [`train`]): the run continues
    /// their step count and wall time, with fresh AdamW moments.
    #[serde(default)]
    pub init: Option<PathBuf>,
    /// Also keep the weights of every `keep_every`-th step as `model-STEP.bpk` (Fig. 3's
    /// checkpoints; 0 keeps none). A multiple of `checkpoint_every`.
    #[serde(default)]
    pub keep_every: usize,
    /// Data-parallel workers of one step: the batch's contexts are cut into up to this many
    /// groups by length ([`HostBatch::split_by_length`]), each group padded only to its own longest context and run forward and
    /// backward on its own model replica, concurrently; the gradients are summed, each group's
    /// loss weighted by its share of the batch. 1 runs the whole batch as one graph.
    #[serde(default = "default_workers")]
    pub workers: usize,
    /// A context with more keyframes than this trains on a random subset of this many (in
    /// exploration order), which bounds a step's cost on building-scale explorations; 0 keeps
    /// them all.
    #[serde(default)]
    pub max_keyframes: usize,
    /// Draw each batch's contexts from one length bucket (keyframe counts within a factor of
    /// two, after `max_keyframes`): a batch pads to its longest context, so mixing room plans
    /// (about 100 keyframes) with buildings (up to 1,000) would pay the longest for all of
    /// them. Every goal keeps its probability of being drawn ([`pick_goals`]).
    #[serde(default)]
    pub length_buckets: bool,
    /// A diagnostic: every goal's context is the exploration half the bag list away
    /// ([`crate::bags::half_away`]; training knows bags, not their worlds), so nothing in it
    /// bears on the labels, and the loss a run reaches is the best a planner blind to its
    /// context can do.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub foreign_context: bool,
}

fn default_aux_weight() -> f64 {
    1.0
}

fn default_workers() -> usize {
    1
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            steps: 6000,
            contexts_per_batch: 8,
            queries_per_context: 64,
            peak_lr: 8e-4,
            warmup_steps: 300,
            weight_decay: 0.05,
            pose_noise_m: 0.1,
            heading_noise_rad: 0.2,
            rotate_world: true,
            seed: 0,
            checkpoint_every: 250,
            aux_weight: 1.0,
            init: None,
            keep_every: 0,
            workers: 1,
            max_keyframes: 0,
            length_buckets: false,
            foreign_context: false,
        }
    }
}

/// The paper's schedule: warm-up, plateau, then linear decay to 5% over the last 15%.
pub fn learning_rate(cfg: &TrainConfig, step: usize) -> f64 {
    learning_rate_from(cfg, step, 0)
}

/// [`learning_rate`] for a run that began at step `first` (from [`TrainConfig::init`]): its
/// fresh AdamW moments get a warm-up of their own, `warmup_steps` long from `first`.
pub fn learning_rate_from(cfg: &TrainConfig, step: usize, first: usize) -> f64 {
    let peak = cfg.peak_lr;
    let since = step.saturating_sub(first);
    if since < cfg.warmup_steps {
        let ramp = (since + 1) as f64 / cfg.warmup_steps as f64;
        return if first == 0 { peak * ramp } else { learning_rate_from(cfg, step, 0) * ramp };
    }
    let decay_start = (cfg.steps as f64 * 0.85) as usize;
    if step < decay_start {
        return peak;
    }
    let t = (step - decay_start) as f64 / (cfg.steps - decay_start).max(1) as f64;
    peak * (1.0 - 0.95 * t.min(1.0))
}

/// The goals of one batch, `b` indices into `lens` (each goal's context length). Without
/// buckets, uniform draws. With them, the first goal is drawn uniformly and the rest
/// uniformly among the goals whose length is in the same power-of-two bucket: a goal's
/// bucket is drawn with the probability of its goals' share, so every goal stays equally
/// likely in every slot.
pub fn pick_goals(rng: &mut Rng, lens: &[usize], b: usize, buckets: bool) -> Vec<usize> {
    let first = rng.below(lens.len());
    if !buckets {
        return std::iter::once(first).chain((1..b).map(|_| rng.below(lens.len()))).collect();
    }
    let bucket = |n: usize| usize::BITS - n.max(1).leading_zeros();
    let same: Vec<usize> = (0..lens.len()).filter(|&g| bucket(lens[g]) == bucket(lens[first])).collect();
    std::iter::once(first).chain((1..b).map(|_| same[rng.below(same.len())])).collect()
}

/// Builds the batch of `step`.
pub fn make_batch(cfg: &TrainConfig, samples: &SampleSet, cache: &FeatureCache, step: usize) -> HostBatch {
    let mut rng = Rng::derive(cfg.seed, step as u64 + 1);
    let b = cfg.contexts_per_batch;
    let q = cfg.queries_per_context;
    let h = samples.horizon;
    let cap = |count: usize| if cfg.max_keyframes > 0 { count.min(cfg.max_keyframes) } else { count };
    let n_bags = cache.index.bags.len();
    let context_bag = |g: &crate::samples::GoalSample| if cfg.foreign_context { crate::bags::half_away(g.bag, n_bags) } else { g.bag };
    let lens: Vec<usize> = match cfg.length_buckets {
        true => samples.goals.iter().map(|g| cap(cache.index.bags[context_bag(g)].1)).collect(),
        // Only the count matters without buckets.
        false => vec![0; samples.goals.len()],
    };
    let picks = pick_goals(&mut rng, &lens, b, cfg.length_buckets);
    let n = picks.iter().map(|&g| cap(cache.index.bags[context_bag(&samples.goals[g])].1)).max().unwrap_or(1).max(1);
    let per = cache.index.tokens * cache.index.dim;
    let mut hb = HostBatch::zeros(b, n, q, h, per);
    let noise = |rng: &mut Rng, a: f64| rng.range(-a, a);
    for (bi, &gi) in picks.iter().enumerate() {
        let gs = &samples.goals[gi];
        let (first, count) = cache.index.bags[context_bag(gs)];
        let gamma = if cfg.rotate_world { rng.range(0.0, std::f64::consts::TAU) } else { 0.0 };
        let (cg, sg) = (gamma.cos(), gamma.sin());
        let rot = |x: f64, y: f64| (cg * x - sg * y, sg * x + cg * y);
        let kept = rng.ordered_subset(count, cap(count));
        for (slot, &j) in kept.iter().enumerate() {
            let e = first + j;
            let k = bi * n + slot;
            hb.tokens[k * per..(k + 1) * per].copy_from_slice(cache.entry(e));
            let p = cache.index.poses[e];
            let (x, y) = (p[0] as f64 + noise(&mut rng, cfg.pose_noise_m), p[1] as f64 + noise(&mut rng, cfg.pose_noise_m));
            let (rx, ry) = rot(x, y);
            hb.poses[k * 3..k * 3 + 3].copy_from_slice(&[rx as f32, ry as f32, (p[2] as f64 + gamma + noise(&mut rng, cfg.heading_noise_rad)) as f32]);
            hb.order[k] = j as f32;
            hb.pad[k] = false;
            // Only when the sample's keyframes are the cache's keyframes of this bag.
            if gs.keyframe_geodesic_m.len() == count && !cfg.foreign_context {
                let g = gs.keyframe_geodesic_m[j];
                if g >= 0.0 {
                    hb.kf_geo[k] = g / 10.0;
                    hb.kf_w[k] = 1.0;
                }
            }
        }
        let (gx, gy) = rot(gs.goal[0] as f64, gs.goal[1] as f64);
        hb.goal[bi * 2] = gx as f32;
        hb.goal[bi * 2 + 1] = gy as f32;
        // Distinct queries of this goal (cycling only if the goal has fewer than q).
        let mut order: Vec<usize> = (0..gs.queries.len()).collect();
        rng.shuffle(&mut order);
        for qi in 0..q {
            let query = &gs.queries[order[qi % order.len()]];
            let p = query.pose;
            let (x, y) = (p[0] as f64 + noise(&mut rng, cfg.pose_noise_m), p[1] as f64 + noise(&mut rng, cfg.pose_noise_m));
            let (rx, ry) = rot(x, y);
            let heading = p[2] as f64 + gamma + noise(&mut rng, cfg.heading_noise_rad);
            let k = bi * q + qi;
            hb.robot[k * 3..k * 3 + 3].copy_from_slice(&[rx as f32, ry as f32, heading as f32]);
            hb.features[k * 3..k * 3 + 3].copy_from_slice(&query_features([rx, ry, heading], [gx, gy]));
            for (l, &a) in query.actions.iter().take(h).enumerate() {
                hb.actions[k * h + l] = a as i64;
            }
            if query.geodesic_m >= 0.0 {
                hb.q_geo[k] = query.geodesic_m / 10.0;
                hb.q_w[k] = 1.0;
            }
            // The scan is of the true pose, like the expert's actions: the noise is what the
            // planner must see through.
            if query.scan_m.len() == SCAN_RAYS {
                for (r, &m) in query.scan_m.iter().enumerate() {
                    hb.q_scan[k * SCAN_RAYS + r] = m / SCAN_RANGE_M;
                }
                hb.q_scan_w[k] = 1.0;
            }
        }
    }
    hb
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainState {
    pub step: usize,
    pub planner: PlannerConfig,
    pub train: TrainConfig,
    pub elapsed_s: f64,
    /// The step this run started from (non-zero for a run from [`TrainConfig::init`]).
    #[serde(default)]
    pub first_step: usize,
}

pub struct Paths {
    pub dir: PathBuf,
}

impl Paths {
    pub fn model(&self) -> PathBuf {
        self.dir.join("model.bpk")
    }
    pub fn optim(&self) -> PathBuf {
        self.dir.join("optim.bpk")
    }
    pub fn state(&self) -> PathBuf {
        self.dir.join("state.json")
    }
    pub fn metrics(&self) -> PathBuf {
        self.dir.join("metrics.csv")
    }
    /// The kept weights of `step` (see [`TrainConfig::keep_every`]); their config is the
    /// run's `state.json`.
    pub fn kept(&self, step: usize) -> PathBuf {
        self.dir.join(format!("model-{step}.bpk"))
    }
}

/// Trains (or resumes) into `out_dir` up to `cfg.steps`, or only up to `until` in this call
/// (an interruption, for tests). `progress(step, loss, acc, lr)` is called each step.
#[allow(clippy::too_many_arguments)]
pub fn train(
    planner: &PlannerConfig,
    cfg: &TrainConfig,
    samples: &SampleSet,
    cache: &FeatureCache,
    out_dir: &Path,
    dev: &Device,
    until: Option<usize>,
    progress: &mut dyn FnMut(usize, f32, f32, f64),
) -> Result<VntPa> {
    planner.validate()?;
    if cfg.keep_every > 0 && !cfg.keep_every.is_multiple_of(cfg.checkpoint_every) {
        return Err(TrainError::KeepEvery { keep_every: cfg.keep_every, checkpoint_every: cfg.checkpoint_every }.into());
    }
    if cache.index.dim != planner.d_token {
        return Err(TrainError::TokenDim {
            dim: cache.index.dim,
            encoder: cache.index.encoder.clone(),
            config: planner.name.clone(),
            expects: planner.d_token,
        }
        .into());
    }
    std::fs::create_dir_all(out_dir).map_err(io_err(out_dir))?;
    let paths = Paths { dir: out_dir.to_path_buf() };
    dev.seed(cfg.seed);
    let mut model = VntPa::new(planner, dev);
    let mut optim = AdamWConfig::new().with_beta_1(0.9).with_beta_2(0.95).with_epsilon(1e-8).with_weight_decay(cfg.weight_decay as f32).init();
    let mut start = 0;
    let mut elapsed0 = 0.0;
    let mut first = 0;
    if paths.state().exists() {
        let st: TrainState = read_json(&paths.state())?;
        if st.planner != *planner {
            // The one field a baseline's resume most often trips on.
            let only_encoding = PlannerConfig { pose_encoding: planner.pose_encoding, ..st.planner.clone() } == *planner;
            let hint = match only_encoding {
                true => format!(
                    " (its pose_encoding is {:?}: pass --pose-encoding {})",
                    st.planner.pose_encoding,
                    format!("{:?}", st.planner.pose_encoding).to_lowercase()
                ),
                false => String::new(),
            };
            return Err(TrainError::OtherConfig { dir: out_dir.to_path_buf(), hint }.into());
        }
        model = model.try_load_file(paths.model()).map_err(record_err(&paths.model()))?;
        optim = optim.load(paths.optim()).map_err(record_err(&paths.optim()))?;
        start = st.step;
        elapsed0 = st.elapsed_s;
        first = st.first_step;
    } else if let Some(init) = &cfg.init {
        let (m, st) = init_from(planner, init, dev)?;
        model = m;
        start = st.step;
        elapsed0 = st.elapsed_s;
        first = st.step;
        if start >= cfg.steps {
            return Err(TrainError::InitDone { init: init.clone(), step: start }.into());
        }
    }
    if start > 0 && paths.metrics().exists() {
        keep_metrics_through(&paths.metrics(), start)?;
    }
    let mut csv = std::fs::OpenOptions::new().create(true).append(true).open(paths.metrics()).map_err(io_err(&paths.metrics()))?;
    if csv.metadata().map_err(io_err(&paths.metrics()))?.len() == 0 {
        writeln!(csv, "{METRICS_HEADER}").map_err(io_err(&paths.metrics()))?;
    }
    let t0 = std::time::Instant::now();
    let (tokens, dim) = (cache.index.tokens, cache.index.dim);
    let end = until.map_or(cfg.steps, |u| u.min(cfg.steps));
    if cfg.workers > 1 && start == 0 && start < end {
        // Burn initialises parameters lazily, at first use, from the device's RNG; forking
        // the replicas would initialise them in module order instead. One forward pass of the
        // first batch initialises them in the order of a one-worker run, so both start from
        // the same weights.
        let (ctx, q, actions, aux) = make_batch(cfg, samples, cache, start).tensors(dev, tokens, dim);
        drop(step_loss(&model, &ctx, &q, actions, &aux, cfg.aux_weight, None));
    }
    let mut saved = start;
    for step in start..end {
        let hb = make_batch(cfg, samples, cache, step);
        let StepGrads { grads, cross_entropy: lv, aux: av, accuracy: acc } = step_grads(&model, hb, cfg.workers, cfg.aux_weight, dev, tokens, dim);
        let lr = learning_rate_from(cfg, step, first);
        let log_row = |csv: &mut std::fs::File, elapsed: f64| {
            writeln!(csv, "{},{lv:.5},{acc:.4},{lr:.3e},{elapsed:.1},{av:.5}", step + 1).map_err(io_err(&paths.metrics()))
        };
        // Logs the step that went non-finite and ends the run, naming what is still intact.
        let stop = |csv: &mut std::fs::File, what: String| -> Result<VntPa> {
            log_row(csv, elapsed0 + t0.elapsed().as_secs_f64())?;
            csv.flush().map_err(io_err(&paths.metrics()))?;
            let kept = match saved {
                0 => "no checkpoint was written yet: start again with a lower --lr".to_string(),
                s => format!("the run's checkpoint of step {s} is intact: resume it with a lower --lr"),
            };
            Err(TrainError::NonFinite { dir: out_dir.to_path_buf(), what, kept }.into())
        };
        if !(lv.is_finite() && av.is_finite()) {
            // One NaN update makes every later weight NaN, and the next checkpoint would
            // overwrite the last good one: stop before the update instead.
            return stop(
                &mut csv,
                format!(
                    "non-finite training loss at step {} (cross-entropy {lv}, auxiliary {av}, learning rate {lr:.3e}); the weights were not updated",
                    step + 1
                ),
            );
        }
        model = optim.step(lr, model, grads);
        // A finite loss can still give a non-finite update (an overflowing gradient or step
        // size); the weights are checked too, before this step could be saved.
        let bad = models::params::non_finite_elements(&model);
        if bad > 0 {
            return stop(&mut csv, format!("the update of step {} made {bad} weights non-finite (its loss was finite: cross-entropy {lv}, learning rate {lr:.3e}); they were not saved", step + 1));
        }
        let elapsed = elapsed0 + t0.elapsed().as_secs_f64();
        log_row(&mut csv, elapsed)?;
        progress(step + 1, lv, acc, lr);
        if (step + 1) % cfg.checkpoint_every == 0 || step + 1 == end {
            model.clone().save_file(paths.model()).map_err(record_err(&paths.model()))?;
            optim.save(paths.optim()).map_err(record_err(&paths.optim()))?;
            write_json(&paths.state(), &TrainState { step: step + 1, planner: planner.clone(), train: cfg.clone(), elapsed_s: elapsed, first_step: first })?;
            saved = step + 1;
            csv.flush().map_err(io_err(&paths.metrics()))?;
            if cfg.keep_every > 0 && (step + 1) % cfg.keep_every == 0 {
                let kept = paths.kept(step + 1);
                std::fs::copy(paths.model(), &kept).map_err(io_err(&kept))?;
            }
        }
    }
    Ok(model)
}

/// A training step's gradients and what is logged of it.
pub struct StepGrads {
    pub grads: GradientsParams,
    pub cross_entropy: f32,
    pub aux: f32,
    pub accuracy: f32,
}

/// The gradients of one batch: as one graph (`workers` <= 1), or data-parallel, from up to
/// `workers` groups of the batch, each run on its own replica of `model` (its own autodiff
/// graph) in the rayon pool, so that with one thread per worker the groups run side by side.
/// The parts' losses are rescaled to their shares ([`HostBatch::share`]): the summed
/// gradients and the logged values are the whole batch's.
pub fn step_grads(model: &VntPa, hb: HostBatch, workers: usize, aux_weight: f64, dev: &Device, tokens: usize, dim: usize) -> StepGrads {
    if workers <= 1 {
        let (ctx, q, actions, aux) = hb.tensors(dev, tokens, dim);
        let StepLoss { loss, cross_entropy, aux, accuracy } = step_loss(model, &ctx, &q, actions, &aux, aux_weight, None);
        return StepGrads { grads: GradientsParams::from_grads(loss.backward(), model), cross_entropy, aux, accuracy };
    }
    use rayon::prelude::*;
    let groups: Vec<(HostBatch, PartShare)> = hb
        .split_by_length(workers)
        .into_iter()
        .map(|g| {
            let s = g.share(&hb);
            (g, s)
        })
        .collect();
    drop(hb);
    let parts: Vec<(GradientsParams, StepLoss)> = groups
        .into_par_iter()
        .map(|(g, share)| {
            let replica = model.clone().fork(dev);
            let (ctx, q, actions, aux) = g.tensors(dev, tokens, dim);
            let sl = step_loss(&replica, &ctx, &q, actions, &aux, aux_weight, Some(share));
            let grads = GradientsParams::from_grads(sl.loss.backward(), &replica);
            (grads, sl)
        })
        .collect();
    let mut acc = models::burn::optim::GradientsAccumulator::<VntPa>::new();
    let (mut cross_entropy, mut aux, mut accuracy) = (0.0, 0.0, 0.0);
    for (grads, sl) in parts {
        acc.accumulate(model, grads);
        cross_entropy += sl.cross_entropy;
        aux += sl.aux;
        accuracy += sl.accuracy;
    }
    StepGrads { grads: acc.grads(), cross_entropy, aux, accuracy }
}

/// The columns of `metrics.csv`, one row per training step.
const METRICS_HEADER: &str = "step,loss,accuracy,lr,elapsed_s,aux_loss";

/// Rewrites `metrics.csv` to one row per step up to the resumed checkpoint `step`: a run
/// killed between checkpoints leaves rows for steps it will train again, and where an earlier
/// resume already duplicated steps, the later row is the one the checkpoint descends from.
/// The file is replaced by a rename, so an interruption here loses no rows.
fn keep_metrics_through(path: &Path, step: usize) -> Result<()> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let mut lines = text.lines();
    let header = lines.next().unwrap_or(METRICS_HEADER);
    let mut rows = std::collections::BTreeMap::new();
    for (i, line) in lines.enumerate() {
        let field = line.split(',').next().unwrap_or("");
        let s: usize = field
            .parse()
            .map_err(|_| PipelineError::Format { path: path.display().to_string(), msg: format!("line {}: step {field:?} is not a step number", i + 2) })?;
        if s <= step {
            rows.insert(s, line);
        }
    }
    let mut out = String::with_capacity(text.len());
    out.push_str(header);
    out.push('\n');
    for line in rows.values() {
        out.push_str(line);
        out.push('\n');
    }
    let tmp = path.with_extension("csv.tmp");
    std::fs::write(&tmp, out).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err(path))
}

/// The training record of the run in `dir` (its `state.json`).
pub fn read_state(dir: &Path) -> Result<TrainState> {
    read_json(&Paths { dir: dir.to_path_buf() }.state())
}

/// Weights to start a run from, with the step and wall time they were trained for: from
/// their config sidecar (a run's `state.json` or shipped weights' `NAME.json`), or step 0
/// where the sidecar has no training record. Their planner config must have `planner`'s
/// parameters ([`PlannerConfig::same_parameters`]): a run may re-scale the pose RoPE.
fn init_from(planner: &PlannerConfig, init: &Path, dev: &Device) -> Result<(VntPa, TrainState)> {
    let trained = models::planner::config_for_weights(init)?;
    if !trained.same_parameters(planner) {
        return Err(TrainError::InitConfig { init: init.to_path_buf(), trained: trained.name, asked: planner.name.clone() }.into());
    }
    let v: serde_json::Value = read_json(&models::planner::sidecar_of(init))?;
    let step = v.get("step").and_then(|s| s.as_u64()).unwrap_or(0) as usize;
    let elapsed_s = v.get("elapsed_s").and_then(|s| s.as_f64()).unwrap_or(0.0);
    let model = VntPa::new(planner, dev).try_load_file(init).map_err(record_err(init))?;
    Ok((model, TrainState { step, planner: planner.clone(), train: TrainConfig::default(), elapsed_s, first_step: step }))
}

/// Reads `metrics.csv` and draws the loss and accuracy curves as a PNG.
pub fn plot_curve(metrics: &Path, out: &Path) -> Result<()> {
    let text = std::fs::read_to_string(metrics).map_err(io_err(metrics))?;
    let rows: Vec<(f64, f64, f64)> = text
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((f.first()?.parse().ok()?, f.get(1)?.parse().ok()?, f.get(2)?.parse().ok()?))
        })
        .collect();
    if rows.is_empty() {
        return Err(PipelineError::Format { path: metrics.display().to_string(), msg: "no rows".into() });
    }
    let max_step = rows.last().map(|r| r.0).unwrap_or(1.0).max(1.0);
    let max_loss = rows.iter().map(|r| r.1).fold(0.0, f64::max).max(1e-6);
    // Smooth over a window so that the trend is visible.
    let win = (rows.len() / 100).max(1);
    let smooth = |f: &dyn Fn(&(f64, f64, f64)) -> f64| -> Vec<(f64, f64)> {
        (0..rows.len())
            .step_by(win)
            .map(|k| {
                let end = (k + win).min(rows.len());
                (rows[k].0, rows[k..end].iter().map(f).sum::<f64>() / (end - k) as f64)
            })
            .collect()
    };
    let loss = smooth(&|r| r.1 / max_loss);
    let acc = smooth(&|r| r.2);
    crate::plot::line_chart(
        800,
        400,
        0.0,
        max_step,
        &[crate::plot::Series { points: &loss, rgb: [200, 40, 40] }, crate::plot::Series { points: &acc, rgb: [40, 90, 200] }],
        &[],
        out,
    )
}

/// A training run whose arguments do not fit together or with what is on disk.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("keep_every {keep_every} must be a multiple of checkpoint_every {checkpoint_every}")]
    KeepEvery { keep_every: usize, checkpoint_every: usize },
    #[error("feature cache has {dim}-dim tokens ({encoder}), config {config} expects {expects}")]
    TokenDim { dim: usize, encoder: String, config: String, expects: usize },
    #[error("{} holds a run of another planner config{hint}; use a fresh --out", dir.display())]
    OtherConfig { dir: PathBuf, hint: String },
    #[error("--init {} is already at step {step}; ask for more --steps", init.display())]
    InitDone { init: PathBuf, step: usize },
    #[error("--init {}: trained with planner config {trained}, not the {asked} asked for", init.display())]
    InitConfig { init: PathBuf, trained: String, asked: String },
    #[error("{}: {what}, and {kept}", dir.display())]
    NonFinite { dir: PathBuf, what: String, kept: String },
}

fn record_err(path: &Path) -> impl FnOnce(models::burn::store::RecordError) -> PipelineError + '_ {
    move |source| PipelineError::Record { path: path.display().to_string(), source }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn length_buckets_keep_a_batch_homogeneous_and_every_goal_equally_likely() {
        // 90 goals on room-plan contexts, 10 on building explorations.
        let lens: Vec<usize> = (0..100).map(|g| if g < 90 { 90 + g % 30 } else { 600 + g }).collect();
        let mut rng = Rng::new(3);
        let mut count = vec![0usize; lens.len()];
        let batches = 20_000;
        for _ in 0..batches {
            let picks = pick_goals(&mut rng, &lens, 4, true);
            assert_eq!(picks.len(), 4);
            let long = picks.iter().filter(|&&g| g >= 90).count();
            assert!(long == 0 || long == 4, "a mixed batch: {picks:?}");
            for g in picks {
                count[g] += 1;
            }
        }
        let want = (batches * 4 / lens.len()) as f64;
        for (g, &c) in count.iter().enumerate() {
            assert!((c as f64 - want).abs() < 0.15 * want, "goal {g} drawn {c} times, {want} expected");
        }
        // Without buckets: the draws of the old sampler, in the same order.
        let (mut a, mut b) = (Rng::new(5), Rng::new(5));
        assert_eq!(pick_goals(&mut a, &lens, 6, false), (0..6).map(|_| b.below(lens.len())).collect::<Vec<_>>());
    }
}
