//! `vnt eval`: closed-loop evaluation of a planner (or OctoMap + A*) on a fixed episode set.

use crate::bar;
use anyhow::Context;
use pipeline::bags::{BagSet, EpisodeSet};
use pipeline::cache::FeatureCache;
use std::path::PathBuf;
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
    /// mean of their action log-probabilities (`models::decode::ensemble`); 1: no ensemble.
    #[arg(long, default_value_t = models::decode::ensemble::DEFAULT_COPIES)]
    pub rotations: usize,
    /// VNT-PA: decode each chunk by beam search with this many hypotheses, ranked by the
    /// log-probability of the h actions executed (`models::decode::beam`), under the same guard; 1:
    /// greedy decoding (the default: a beam measured worse).
    #[arg(long, default_value_t = models::decode::beam::DEFAULT_WIDTH)]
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
    let decoding = models::decode::beam::Decoding::new(a.rotations, a.beam)?;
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
