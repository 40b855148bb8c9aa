use crate::bar;
use anyhow::Context;
use pipeline::bags::{BagSet, EpisodeSet};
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

#[derive(clap::Args)]
pub struct EvalArgs {
    /// Weights; their config is read from `NAME.json` beside them or `state.json` of a run.
    #[arg(long, default_value = "models/weights/vnt-pa-cpu.bpk")]
    pub weights: PathBuf,
    #[arg(long, default_value = "data/val_bags_v1.json")]
    pub bags: PathBuf,
    #[arg(long, default_value = "data/val_episodes_v1.json")]
    pub episodes: PathBuf,
    #[arg(long, default_value = "data/cache/features-val")]
    pub features: PathBuf,
    /// Evaluate only the first N episodes.
    #[arg(long)]
    pub limit: Option<usize>,
    #[arg(long, default_value_t = 0.0)]
    pub pose_noise: f64,
    #[arg(long, default_value_t = 0.0)]
    pub heading_noise: f64,
    #[arg(long, default_value = "runs/eval")]
    pub out: PathBuf,
    /// The table's row label (default: the planner the weights hold, e.g. VNT-PA, LSTM).
    #[arg(long)]
    pub method: Option<String>,
    /// Zero every keyframe feature at inference (does the planner use what keyframes saw?).
    #[arg(long)]
    pub zero_features: bool,
    /// Draw the first N episodes' paths as top-down PNGs into --out.
    #[arg(long, default_value_t = 12)]
    pub png: usize,
    /// Evaluate on the real building maps (map_server YAML) in this directory instead: the
    /// bags are built there by frontier exploration, then keyframes, features, episodes.
    #[arg(long)]
    pub maps: Option<PathBuf>,
    /// With --maps: explorations per map, their step budget (0: scaled with the map's area,
    /// about 8 steps per square metre), and episodes per exploration.
    #[arg(long, default_value_t = 2)]
    pub map_bags: usize,
    #[arg(long, default_value_t = 3000)]
    pub map_explore_steps: usize,
    #[arg(long, default_value_t = 25)]
    pub map_episodes: usize,
    #[arg(long, default_value = "models/weights/encoder-patch-cnn-v1.bpk")]
    pub encoder: PathBuf,
    /// `vnt-pa` (the learned planner of --weights) or `octomap-astar` (the map-and-plan
    /// baseline of paper Sec. IV-E, which needs no weights or features).
    #[arg(long, default_value = "vnt-pa")]
    pub planner: String,
    /// octomap-astar: fuse every frame of the bag, not only its keyframes. (For VNT-PA,
    /// pass a feature cache made with `vnt data features --all-frames`.)
    #[arg(long)]
    pub all_frames: bool,
    /// VNT-PA: add the robot's current view at every query to the context (encoded with
    /// --encoder), as the paper's Table II does.
    #[arg(long)]
    pub current_views: bool,
    /// VNT-PA: decode greedily with nothing on top of the network. By default the planner
    /// decodes as the planner node does (`models::decode::DecodeGuard`): a query from a pose
    /// already queried from takes another first action, and STOP is masked where the goal
    /// is still out of reach.
    #[arg(long)]
    pub no_guard: bool,
    /// VNT-PA: plan in this many world frames rotated about the origin and decode from the
    /// mean of their action log-probabilities (`models::ensemble`); 1: no ensemble.
    #[arg(long, default_value_t = models::ensemble::DEFAULT_COPIES)]
    pub rotations: usize,
    /// VNT-PA: decode each chunk by beam search with this many hypotheses, ranked by the
    /// log-probability of the h actions executed (`models::beam`), under the same guard; 1:
    /// greedy decoding (the default: a beam measured worse).
    #[arg(long, default_value_t = models::beam::DEFAULT_WIDTH)]
    pub beam: usize,
    /// octomap-astar: every Nth pixel in each direction casts a ray (1 = all, the paper's).
    #[arg(long, default_value_t = 1)]
    pub pixel_stride: usize,
    /// octomap-astar with pose noise: independently perturbed maps per bag, one drawn at
    /// every query (`pipeline::mapplan`); 1: one perturbation per bag for all its queries.
    #[arg(long, default_value_t = pipeline::mapplan::DEFAULT_NOISE_MAPS)]
    pub noise_maps: usize,
}

/// The encoder's features of the evaluation bags. A fresh clone has none (`data/cache` is not
/// committed); the loader names the command that makes them, and here the bags are known too.
fn validation_features(features: &std::path::Path, bags: &std::path::Path) -> anyhow::Result<FeatureCache> {
    match FeatureCache::load(features) {
        Err(pipeline::PipelineError::NoFeatureCache { index, stem }) => {
            anyhow::bail!("{index}: no feature cache here; make it with `vnt data features --bags {} --out {stem}` (under a minute)", bags.display())
        }
        loaded => Ok(loaded?),
    }
}

pub fn eval(a: EvalArgs) -> anyhow::Result<()> {
    let dev = models::cpu_device();
    let octomap = match a.planner.as_str() {
        "vnt-pa" => false,
        "octomap-astar" => true,
        other => anyhow::bail!("--planner {other}: expected vnt-pa or octomap-astar"),
    };
    if a.pixel_stride == 0 {
        anyhow::bail!("--pixel-stride must be at least 1");
    }
    if a.noise_maps == 0 {
        anyhow::bail!("--noise-maps must be at least 1");
    }
    let decoding = models::beam::Decoding::new(a.rotations, a.beam)?;
    let (bags, mut eps, cache) = match (&a.maps, octomap) {
        (Some(dir), _) => map_benchmark(&a, dir, !octomap, &dev)?,
        (None, false) => (BagSet::load(&a.bags)?, EpisodeSet::load(&a.episodes)?, Some(validation_features(&a.features, &a.bags)?)),
        (None, true) => (BagSet::load(&a.bags)?, EpisodeSet::load(&a.episodes)?, None),
    };
    if let Some(n) = a.limit {
        eps.episodes.truncate(n);
    }
    let opts = pipeline::eval::EvalOptions { pose_noise_m: a.pose_noise, heading_noise_rad: a.heading_noise, seed: 0, guard: !a.no_guard, decoding };
    let pb = bar(eps.episodes.len() as u64, "eval");
    let t = std::time::Instant::now();
    let mut method = a.method.clone().unwrap_or_else(|| "OctoMap + A*".into());
    let traces = match cache {
        Some(cache) if !octomap => {
            let mut model = models::planner::VntPa::load(&a.weights, &dev)?;
            model.config.poses_only |= a.zero_features;
            if a.method.is_none() {
                method = model.config.method_label();
                if a.no_guard {
                    method.push_str(" (plain greedy)");
                }
                if a.beam > 1 {
                    method.push_str(&format!(", beam {}", a.beam));
                }
            }
            let enc = match a.current_views {
                true => Some(models::encoder::PatchEncoder::load(&a.encoder, dev.clone())?),
                false => None,
            };
            if let Some(e) = &enc {
                use models::encoder::FrameEncoder;
                anyhow::ensure!(
                    e.tokens_per_frame() == cache.index.tokens && e.token_dim() == cache.index.dim,
                    "--encoder {}: its tokens do not match the feature cache's ({} x {})",
                    a.encoder.display(),
                    cache.index.tokens,
                    cache.index.dim
                );
            }
            let enc_ref = enc.as_ref().map(|e| e as &(dyn models::encoder::FrameEncoder + Sync));
            pipeline::eval::evaluate_with_views(&model, &eps, &bags, &cache, &opts, enc_ref, &dev, &|n| pb.set_position(n as u64))
        }
        _ => {
            let cfg =
                pipeline::mapplan::MapPlanConfig { all_frames: a.all_frames, pixel_stride: a.pixel_stride, noise_maps: a.noise_maps, ..Default::default() };
            pipeline::mapplan::evaluate(&eps, &bags, &cfg, &opts, &|n| pb.set_position(n as u64))
        }
    };
    pb.finish();
    let results: Vec<_> = traces.iter().map(|t| t.result.clone()).collect();
    let table = sim::episodes::table(&results);
    std::fs::create_dir_all(&a.out)?;
    let drawn: Vec<_> = eps.episodes.iter().take(a.png).collect();
    let paths: Vec<&[sim::Pose2]> = traces.iter().take(a.png).map(|t| t.path.as_slice()).collect();
    pipeline::eval::draw_episodes(&bags, &drawn, &paths, &a.out)?;
    let mut md = sim::episodes::table_markdown(&method, &table);
    let mut per_world = vec![];
    if a.maps.is_some() {
        // One row per real map as well.
        let mut worlds: Vec<&str> = eps.episodes.iter().map(|e| e.world.as_str()).collect();
        worlds.dedup();
        for w in worlds {
            let rs: Vec<_> = eps.episodes.iter().zip(&results).filter(|(e, _)| e.world == w).map(|(_, r)| r.clone()).collect();
            let wt = sim::episodes::table(&rs);
            let t = sim::episodes::table_markdown(&format!("{method} on {w} ({} episodes)", rs.len()), &wt);
            md.push_str(t.lines().nth(2).unwrap_or(""));
            md.push('\n');
            per_world.push(serde_json::json!({"world": w, "table": wt}));
        }
    }
    std::fs::write(a.out.join("table.md"), &md)?;
    std::fs::write(
        a.out.join("results.json"),
        serde_json::to_string_pretty(
            &serde_json::json!({"method": method, "table": table, "worlds": per_world, "episodes": results, "wall_s": t.elapsed().as_secs_f64()}),
        )?,
    )?;
    println!("{md}");
    Ok(())
}

/// Builds the benchmark on real maps: explorations, keyframes, episodes, and the keyframes'
/// features when `encode` (OctoMap + A* reads depth, not features).
fn map_benchmark(
    a: &EvalArgs,
    dir: &std::path::Path,
    encode: bool,
    dev: &models::burn::prelude::Device,
) -> anyhow::Result<(BagSet, EpisodeSet, Option<FeatureCache>)> {
    let mut maps: Vec<String> = std::fs::read_dir(dir)
        .with_context(|| format!("--maps {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "yaml"))
        .map(|p| p.display().to_string())
        .collect();
    maps.sort();
    anyhow::ensure!(!maps.is_empty(), "--maps {}: no .yaml map there", dir.display());
    eprintln!("exploring {} maps ({} runs each, {} steps at most)", maps.len(), a.map_bags, a.map_explore_steps);
    let budget = if a.map_explore_steps == 0 { pipeline::bags::Budget::ByArea } else { pipeline::bags::Budget::Fixed(a.map_explore_steps) };
    let mut bags = pipeline::bags::generate_map_bags(&maps, a.map_bags, 7, budget)?;
    pipeline::cache::select_keyframes(&mut bags, &perception::KeyframeConfig::default());
    let cache = match encode {
        true => Some(pipeline::cache::build_cache(&bags, &models::encoder::PatchEncoder::load(&a.encoder, dev.clone())?, false, &|_| {})?),
        false => None,
    };
    let eps = pipeline::bags::generate_episodes(&bags, a.map_episodes, 8);
    std::fs::create_dir_all(&a.out)?;
    bags.save(&a.out.join("map_bags.json"))?;
    eps.save(&a.out.join("map_episodes.json"))?;
    for b in &bags.bags {
        eprintln!(
            "{} run {}: {} frames, {:.1} m, coverage {:.0}%, {} keyframes",
            b.world,
            b.bag,
            b.poses.len(),
            b.path_length_m,
            100.0 * b.coverage,
            b.keyframes.len()
        );
    }
    Ok((bags, eps, cache))
}

#[derive(clap::Args)]
pub struct DemoArgs {
    /// Run the episodes in this process instead of as the multi-process stack (and draw them).
    #[arg(long)]
    pub in_process: bool,
    /// Number of validation episodes (in process: 20; the stack: the manifest's 3).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// The stack: which validation bag (and so which world) to replay and navigate.
    #[arg(long, default_value_t = 0)]
    pub bag: usize,
    /// Skip this many episodes of the fixed set first.
    #[arg(long, default_value_t = 0)]
    pub offset: usize,
    #[arg(long, default_value = "models/weights/vnt-pa-cpu.bpk")]
    pub weights: PathBuf,
    #[arg(long, default_value = "models/weights/encoder-patch-cnn-v1.bpk")]
    pub encoder: PathBuf,
    #[arg(long, default_value = "data/val_bags_v1.json")]
    pub bags: PathBuf,
    #[arg(long, default_value = "data/val_episodes_v1.json")]
    pub episode_set: PathBuf,
    /// Where the pictures (and, in-process, the table) go. Default: the stack run's own
    /// directory, or runs/demo with --in-process.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Encodes only the bags the chosen episodes use, runs them closed loop, prints each result
/// and the summary, and draws every path.
pub fn demo(a: DemoArgs) -> anyhow::Result<()> {
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("runs/demo"));
    let dev = models::cpu_device();
    let model = models::planner::VntPa::load(&a.weights, &dev)?;
    let bags = BagSet::load(&a.bags)?;
    let all = EpisodeSet::load(&a.episode_set)?;
    let chosen: Vec<_> = all.episodes.iter().skip(a.offset).take(a.episodes.unwrap_or(20)).cloned().collect();
    anyhow::ensure!(!chosen.is_empty(), "no episodes selected from {}", a.episode_set.display());
    // Only the bags these episodes use.
    let mut used: Vec<usize> = chosen.iter().map(|e| e.bag).collect();
    used.sort_unstable();
    used.dedup();
    let sub = BagSet { bags: used.iter().map(|&k| bags.bags[k].clone()).collect(), ..bags.clone() };
    let eps = EpisodeSet {
        episodes: chosen
            .iter()
            .map(|e| {
                let mut e = e.clone();
                e.bag = used.iter().position(|&k| k == e.bag).unwrap_or(0);
                e
            })
            .collect(),
        ..all.clone()
    };
    let enc = models::encoder::PatchEncoder::load(&a.encoder, dev.clone())?;
    eprintln!("encoding {} keyframes of {} bags with {}", sub.bags.iter().map(|b| b.keyframes.len()).sum::<usize>(), sub.bags.len(), a.encoder.display());
    let cache = pipeline::cache::build_cache(&sub, &enc, false, &|_| {})?;
    let pb = bar(eps.episodes.len() as u64, "episodes");
    let traces = pipeline::eval::evaluate(&model, &eps, &sub, &cache, &Default::default(), &dev, &|n| pb.set_position(n as u64));
    pb.finish_and_clear();
    std::fs::create_dir_all(&out)?;
    for (ep, t) in eps.episodes.iter().zip(&traces) {
        let r = &t.result;
        println!(
            "{:<28} geodesic {:5.1} m  kappa {:4.2}  {}  SPL {:.2}  steps {:3}  final {:.2} m",
            ep.id,
            r.geodesic_m,
            r.kappa,
            if r.success { "SUCCESS" } else { "failure" },
            r.spl,
            r.steps,
            r.final_geodesic_m
        );
    }
    let drawn: Vec<_> = eps.episodes.iter().collect();
    let paths: Vec<&[sim::Pose2]> = traces.iter().map(|t| t.path.as_slice()).collect();
    pipeline::eval::draw_episodes(&sub, &drawn, &paths, &out)?;
    let results: Vec<_> = traces.iter().map(|t| t.result.clone()).collect();
    let table = sim::episodes::table(&results);
    let md = sim::episodes::table_markdown("VNT-PA (cpu, shipped)", &table);
    std::fs::write(out.join("table.md"), &md)?;
    println!("\n{md}\npaths: {}/<episode>.png (orange: expert, magenta: VNT-PA, blue: keyframes)", out.display());
    Ok(())
}
