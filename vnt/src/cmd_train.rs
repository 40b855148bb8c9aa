use crate::bar;
use anyhow::Context;
use pipeline::bags::{BagSet, EpisodeSet};
use pipeline::cache::FeatureCache;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Planner config: `cpu` (scaled) or `paper`.
    #[arg(long, default_value = "cpu")]
    pub config: String,
    #[arg(long, default_value = "data/cache/train_bags.json")]
    pub bags: PathBuf,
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
    #[arg(long, default_value_t = 16)]
    pub contexts: usize,
    #[arg(long, default_value_t = 8)]
    pub queries: usize,
    #[arg(long, default_value_t = 6e-4)]
    pub lr: f64,
    /// Positional scheme: pose (VNT-PA), temporal (VNT-TA) or feature (VNT-PF).
    #[arg(long, default_value = "pose")]
    pub positional: String,
}

pub fn train(a: TrainArgs) -> anyhow::Result<()> {
    let mut planner = models::planner::PlannerConfig::by_name(&a.config).with_context(|| format!("--config {}: expected cpu or paper", a.config))?;
    planner.positional = match a.positional.as_str() {
        "pose" => models::planner::Positional::Pose,
        "temporal" => models::planner::Positional::Temporal,
        "feature" => models::planner::Positional::Feature,
        other => anyhow::bail!("--positional {other}: expected pose, temporal or feature"),
    };
    let bags = BagSet::load(&a.bags)?;
    let cache = FeatureCache::load(&a.features)?;
    let samples = pipeline::samples::SampleSet::load(&a.samples)?;
    let cfg = pipeline::train::TrainConfig { steps: a.steps, seed: a.seed, contexts_per_batch: a.contexts, queries_per_context: a.queries, peak_lr: a.lr, ..Default::default() };
    let dev = models::cpu_device().autodiff();
    let pb = bar(a.steps as u64, "train");
    let mut ema = None::<f32>;
    pipeline::train::train(&planner, &cfg, &samples, &cache, &bags, &a.out, &dev, &mut |step, loss, acc, lr| {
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
    #[arg(long, default_value = "models/weights/vnt-pa-cpu.bpk")]
    pub weights: PathBuf,
    #[arg(long, default_value = "cpu")]
    pub config: String,
    #[arg(long, default_value = "pose")]
    pub positional: String,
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
    #[arg(long, default_value = "VNT-PA")]
    pub method: String,
}

pub fn eval(a: EvalArgs) -> anyhow::Result<()> {
    use models::burn::module::Module;
    let mut planner = models::planner::PlannerConfig::by_name(&a.config).with_context(|| format!("--config {}", a.config))?;
    planner.positional = match a.positional.as_str() {
        "pose" => models::planner::Positional::Pose,
        "temporal" => models::planner::Positional::Temporal,
        "feature" => models::planner::Positional::Feature,
        other => anyhow::bail!("--positional {other}: expected pose, temporal or feature"),
    };
    let dev = models::cpu_device();
    let model = models::planner::VntPa::new(&planner, &dev)
        .try_load_file(&a.weights)
        .map_err(|e| anyhow::anyhow!("weights {}: {e:?}", a.weights.display()))?;
    let bags = BagSet::load(&a.bags)?;
    let mut eps = EpisodeSet::load(&a.episodes)?;
    if let Some(n) = a.limit {
        eps.episodes.truncate(n);
    }
    let cache = FeatureCache::load(&a.features)?;
    let opts = pipeline::eval::EvalOptions { pose_noise_m: a.pose_noise, heading_noise_rad: a.heading_noise, seed: 0 };
    let pb = bar(eps.episodes.len() as u64, "eval");
    let t = std::time::Instant::now();
    let traces = pipeline::eval::evaluate(&model, &eps, &bags, &cache, &opts, &dev, &|n| pb.set_position(n as u64));
    pb.finish();
    let results: Vec<_> = traces.iter().map(|t| t.result.clone()).collect();
    let table = sim::episodes::table(&results);
    std::fs::create_dir_all(&a.out)?;
    let md = sim::episodes::table_markdown(&a.method, &table);
    std::fs::write(a.out.join("table.md"), &md)?;
    std::fs::write(a.out.join("results.json"), serde_json::to_string_pretty(&serde_json::json!({"method": a.method, "table": table, "episodes": results, "wall_s": t.elapsed().as_secs_f64()}))?)?;
    println!("{md}");
    Ok(())
}
