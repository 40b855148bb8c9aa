//! `vnt train`: a planner trained by imitation (and DAgger legs) on a feature cache.

use crate::bar;
use anyhow::Context;
use pipeline::cache::FeatureCache;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Planner config: `cpu` (scaled, the shipped one), `cpu-wide`, `cpu-aux` or `paper`.
    #[arg(long, default_value = "cpu")]
    pub config: String,
    #[arg(long, default_value = "data/cache/features-train")]
    pub features: PathBuf,
    #[arg(long, default_value = "data/cache/samples-train.json")]
    pub samples: PathBuf,
    #[arg(long, default_value = "runs/vnt-pa-cpu")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 6000)]
    pub steps: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value_t = 8)]
    pub contexts: usize,
    /// Query poses per goal-aware context (they share its computation).
    #[arg(long, default_value_t = 64)]
    pub queries: usize,
    #[arg(long, default_value_t = 8e-4)]
    pub lr: f64,
    /// Positional scheme: pose (VNT-PA), temporal (VNT-TA) or feature (VNT-PF).
    #[arg(long, default_value = "pose")]
    pub positional: String,
    /// What reads the keyframes: vnt (VNT-PA/TA/PF), causal (decoder-only transformer,
    /// implies --positional temporal), lstm or sru (recurrent baselines).
    #[arg(long, default_value = "vnt")]
    pub arch: String,
    /// Uniform pose noise on context and robot poses, metres per axis (paper: 0.1).
    #[arg(long, default_value_t = 0.1)]
    pub pose_noise: f64,
    /// Uniform heading noise, radians (paper: 0.2).
    #[arg(long, default_value_t = 0.2)]
    pub heading_noise: f64,
    /// Disable the random rotation of the world frame.
    #[arg(long)]
    pub no_rotate: bool,
    /// Zero the keyframe features (the "poses only" ablation).
    #[arg(long)]
    pub poses_only: bool,
    /// Train with Eq. 6 alone even if the config has auxiliary heads (`cpu-aux`, `cpu-scan`).
    #[arg(long)]
    pub no_aux: bool,
    /// Weight of the auxiliary losses (geodesic, scan).
    #[arg(long, default_value_t = 1.0)]
    pub aux_weight: f64,
    /// Compute backend: flex (default), or ndarray / cuda when built with that feature.
    #[arg(long, default_value = "flex")]
    pub backend: String,
    /// Start from these trained weights (a run's model.bpk or shipped weights) instead of a
    /// random init: the run continues their step count, with fresh AdamW moments and a
    /// warm-up of their own. Ignored when --out already holds a run (that one resumes).
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Keep the weights of every Nth step as model-STEP.bpk, for Fig. 3 (`vnt report
    /// --checkpoint STEP=runs/X/model-STEP.bpk`); a multiple of 250, 0 keeps none.
    #[arg(long, default_value_t = 0)]
    pub keep_every: usize,
    /// The baselines' pose features: fourier (sinusoids at pose RoPE's frequencies, the
    /// default) or linear (raw coordinates, what the first baselines were trained with;
    /// pass it to resume one of those). VNT-PA has none.
    #[arg(long, default_value = "fourier")]
    pub pose_encoding: String,
    /// Data-parallel workers of each step: the batch's contexts cut by length into up to this
    /// many groups, run side by side on replicas of the model, their gradients summed (the
    /// same step as one graph, up to float summation order). 0: one per rayon thread (the
    /// cores, or RAYON_NUM_THREADS); 1 runs the batch as one graph, as the first
    /// lineage's runs did.
    #[arg(long, default_value_t = 0)]
    pub workers: usize,
    /// Train a context with more keyframes on a random subset of this many (0: all of them).
    #[arg(long, default_value_t = 0)]
    pub max_keyframes: usize,
    /// Batch contexts of similar length together (within a factor of two), so a batch of
    /// room plans does not pad to a building's exploration.
    #[arg(long)]
    pub length_buckets: bool,
    /// A diagnostic: train every goal on another world's exploration, so the context says
    /// nothing about the labels; the loss reached is the floor of a planner blind to it.
    #[arg(long)]
    pub foreign_context: bool,
}

pub fn device(name: &str) -> anyhow::Result<models::burn::tensor::Device> {
    let choice = models::BackendChoice::parse(name).with_context(|| {
        format!("--backend {name}: this build has {} (ndarray and cuda are cargo features of vnt)", models::BackendChoice::available().join(", "))
    })?;
    Ok(choice.device())
}

fn positional(s: &str) -> anyhow::Result<models::config::Positional> {
    Ok(match s {
        "pose" => models::config::Positional::Pose,
        "temporal" => models::config::Positional::Temporal,
        "feature" => models::config::Positional::Feature,
        other => anyhow::bail!("--positional {other}: expected pose, temporal or feature"),
    })
}

/// The planner config named by `--config`, `--positional`, `--arch` and `--pose-encoding`, as
/// `vnt train` and `vnt bench train` build it: the Causal Transformer always takes temporal
/// RoPE, and the encoding only applies to models that take poses as features.
pub(crate) fn planner_config(config: &str, positional_name: &str, arch: &str, pose_encoding: &str) -> anyhow::Result<models::config::PlannerConfig> {
    let mut planner = models::config::PlannerConfig::by_name(config)
        .with_context(|| format!("--config {config}: expected one of {}", models::config::PlannerConfig::NAMES.join(", ")))?;
    planner.positional = positional(positional_name)?;
    planner.arch = models::config::Arch::parse(arch).with_context(|| format!("--arch {arch}: expected one of {}", models::config::Arch::NAMES.join(", ")))?;
    if planner.arch == models::config::Arch::Causal {
        planner.positional = models::config::Positional::Temporal;
    }
    if planner.pose_as_feature() {
        planner.pose_encoding = match pose_encoding {
            "fourier" => models::config::PoseEncoding::Fourier,
            "linear" => models::config::PoseEncoding::Linear,
            other => anyhow::bail!("--pose-encoding {other}: expected fourier or linear"),
        };
    }
    Ok(planner)
}

pub fn train(a: TrainArgs) -> anyhow::Result<()> {
    let mut planner = planner_config(&a.config, &a.positional, &a.arch, &a.pose_encoding)?;
    planner.poses_only = a.poses_only;
    planner.aux_geodesic &= !a.no_aux;
    planner.aux_scan &= !a.no_aux;
    let cache = FeatureCache::load(&a.features)?;
    let samples = pipeline::samples::SampleSet::load(&a.samples)?;
    let cfg = pipeline::train::TrainConfig {
        steps: a.steps,
        seed: a.seed,
        contexts_per_batch: a.contexts,
        queries_per_context: a.queries,
        peak_lr: a.lr,
        pose_noise_m: a.pose_noise,
        heading_noise_rad: a.heading_noise,
        rotate_world: !a.no_rotate,
        aux_weight: a.aux_weight,
        init: a.init.clone(),
        keep_every: a.keep_every,
        workers: if a.workers == 0 { rayon::current_num_threads() } else { a.workers },
        max_keyframes: a.max_keyframes,
        length_buckets: a.length_buckets,
        foreign_context: a.foreign_context,
        ..Default::default()
    };
    let dev = device(&a.backend)?.autodiff();
    let pb = bar(a.steps as u64, "train");
    let mut ema = None::<f32>;
    pipeline::train::train(&planner, &cfg, &samples, &cache, &a.out, &dev, None, &mut |step, loss, acc, lr| {
        let e = ema.map_or(loss, |e| 0.98 * e + 0.02 * loss);
        ema = Some(e);
        pb.set_position(step as u64);
        pb.set_message(format!("loss {e:.3} acc {acc:.2} lr {lr:.1e}"));
    })?;
    pb.finish();
    pipeline::train::plot_curve(&a.out.join("metrics.csv"), &a.out.join("curve.png"))?;
    println!("{}", serde_json::json!({"out": a.out, "steps": a.steps}));
    Ok(())
}
