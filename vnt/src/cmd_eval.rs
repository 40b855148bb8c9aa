//! `vnt eval`: closed-loop evaluation of a planner (or OctoMap + A*) on a fixed episode set.

use crate::bar;
use pipeline::eval::{EpisodeSource, EvalOptions, EvalPlan, PlannerSpec};
use std::path::PathBuf;
#[derive(clap::Args)]
pub struct EvalArgs {
    /// Weights; their config is read from `NAME.json` beside them or `state.json` of a run.
    #[arg(long, default_value = pipeline::eval::SHIPPED_PLANNER)]
    pub weights: PathBuf,
    #[arg(long, default_value = pipeline::eval::VAL_BAGS)]
    pub bags: PathBuf,
    #[arg(long, default_value = pipeline::eval::VAL_EPISODES)]
    pub episodes: PathBuf,
    #[arg(long, default_value = pipeline::eval::VAL_FEATURES)]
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
    #[arg(long, default_value_t = pipeline::eval::MAP_BAGS)]
    pub map_bags: usize,
    #[arg(long, default_value_t = pipeline::eval::MAP_EXPLORE_STEPS)]
    pub map_explore_steps: usize,
    #[arg(long, default_value_t = pipeline::eval::MAP_EPISODES)]
    pub map_episodes: usize,
    #[arg(long, default_value = pipeline::eval::SHIPPED_ENCODER)]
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
    /// VNT-PA, an ablation: plan every episode over another world's exploration. A planner
    /// that reads its context fails; one that scores as before never used it.
    #[arg(long)]
    pub foreign_context: bool,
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

impl EvalArgs {
    /// The evaluation these flags ask for.
    pub fn plan(&self) -> anyhow::Result<EvalPlan> {
        let planner = match self.planner.as_str() {
            "vnt-pa" => PlannerSpec::VntPa { weights: self.weights.clone(), zero_features: self.zero_features, current_views: self.current_views },
            "octomap-astar" => PlannerSpec::OctomapAstar { all_frames: self.all_frames, pixel_stride: self.pixel_stride, noise_maps: self.noise_maps },
            other => anyhow::bail!("--planner {other}: expected vnt-pa or octomap-astar"),
        };
        let source = match &self.maps {
            Some(dir) => EpisodeSource::Maps {
                dir: dir.clone(),
                bags_per_map: self.map_bags,
                explore_steps: self.map_explore_steps,
                episodes_per_bag: self.map_episodes,
            },
            None => EpisodeSource::Files { bags: self.bags.clone(), episodes: self.episodes.clone(), features: self.features.clone() },
        };
        let decoding = models::decode::beam::Decoding::new(self.rotations, self.beam)?;
        let options = EvalOptions {
            pose_noise_m: self.pose_noise,
            heading_noise_rad: self.heading_noise,
            seed: 0,
            guard: !self.no_guard,
            decoding,
            foreign_context: self.foreign_context,
        };
        Ok(EvalPlan { planner, source, encoder: self.encoder.clone(), limit: self.limit, options, method: self.method.clone() })
    }
}

pub fn eval(a: EvalArgs) -> anyhow::Result<()> {
    let plan = a.plan()?;
    let ev = run(&plan)?;
    ev.save(&a.out, a.png)?;
    println!("{}", ev.report.markdown());
    Ok(())
}

/// Runs `plan` with a progress bar, saying what a real-map benchmark explored.
pub fn run(plan: &EvalPlan) -> anyhow::Result<pipeline::eval::Evaluation> {
    if let EpisodeSource::Maps { dir, bags_per_map, explore_steps, .. } = &plan.source {
        eprintln!("exploring the maps in {} ({bags_per_map} runs each, {explore_steps} steps at most, 0 = by area)", dir.display());
    }
    let pb = bar(0, "eval");
    let ev = pipeline::eval::run(plan, &models::cpu_device(), &|done, total| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
    });
    pb.finish();
    let ev = match (ev, &plan.source) {
        // A fresh clone has no feature caches (`data/cache` is not committed); here the bags
        // they encode are known, so the command that makes one can be named whole.
        (Err(pipeline::PipelineError::NoFeatureCache { index, stem }), EpisodeSource::Files { bags, .. }) => {
            anyhow::bail!("{index}: no feature cache here; make it with `vnt data features --bags {} --out {stem}` (under a minute)", bags.display())
        }
        (ev, _) => ev?,
    };
    if let EpisodeSource::Maps { .. } = &plan.source {
        for b in &ev.bags.bags {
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
    }
    Ok(ev)
}
