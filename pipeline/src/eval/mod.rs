//! Closed-loop evaluation of a planner on a fixed episode set.
//!
//! [`run`] is the one entry point that `vnt eval`, `vnt report` and `vnt compare` share: an
//! [`EvalPlan`] (planner, episodes, pose noise, decoding) in, an [`Evaluation`] out, whose
//! [`Report`] is what a run's `results.json` holds and what the tables are read from.
//! [`closed_loop`] runs the episodes themselves.

pub mod closed_loop;
pub use closed_loop::*;

use crate::bags::{BagSet, Budget, EpisodeSet};
use crate::cache::FeatureCache;
use crate::{io_err, PipelineError};
use models::burn::prelude::Device;
use models::decode::beam::Decoding;
use serde::{Deserialize, Serialize};
use sim::episodes::{EpisodeResult, GroupScore};
use std::path::{Path, PathBuf};

/// The committed validation set and the shipped networks: what `vnt eval` runs by default.
pub const VAL_BAGS: &str = "data/val_bags_v1.json";
pub const VAL_EPISODES: &str = "data/val_episodes_v1.json";
pub const VAL_FEATURES: &str = "data/cache/features-val";
/// The room-plan test split: generator 1 like validation, worlds from its own seed stream,
/// only ever evaluated (selection happens on validation).
pub const TEST_BAGS: &str = "data/test_bags_v1.json";
pub const TEST_EPISODES: &str = "data/test_episodes_v1.json";
pub const TEST_FEATURES: &str = "data/cache/features-test-v1";
pub const SHIPPED_PLANNER: &str = "models/weights/vnt-pa-cpu.bpk";
pub const SHIPPED_ENCODER: &str = "models/weights/encoder-patch-cnn-v1.bpk";

/// `vnt eval --maps`' defaults: explorations per map, their step budget, episodes each.
pub const MAP_BAGS: usize = 2;
pub const MAP_EXPLORE_STEPS: usize = 3000;
pub const MAP_EPISODES: usize = 25;

/// The paper's localization noise (Sec. IV-E): uniform, per axis and on the heading.
pub const PAPER_POSE_NOISE_M: f64 = 0.1;
pub const PAPER_HEADING_NOISE_RAD: f64 = 0.2;

/// Which planner drives the robot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum PlannerSpec {
    /// The learned planner in `weights` (its config beside them).
    VntPa {
        weights: PathBuf,
        /// Every keyframe feature zeroed at inference (does the planner use what keyframes saw?).
        zero_features: bool,
        /// The robot's current view, encoded with the plan's encoder, added to the context at
        /// every query (the paper's Table II).
        current_views: bool,
    },
    /// OctoMap + A* (paper Sec. IV-E), which needs no weights or features.
    OctomapAstar {
        /// Fuse every frame of the bag, not only its keyframes.
        all_frames: bool,
        /// Every Nth pixel in each image direction casts a ray (1 = all, the paper's).
        pixel_stride: usize,
        /// With pose noise: independently perturbed maps per bag, one drawn at every query.
        noise_maps: usize,
    },
}

impl PlannerSpec {
    pub fn vnt_pa(weights: impl Into<PathBuf>) -> Self {
        Self::VntPa { weights: weights.into(), zero_features: false, current_views: false }
    }

    pub fn octomap_astar(pixel_stride: usize) -> Self {
        Self::OctomapAstar { all_frames: false, pixel_stride, noise_maps: crate::mapplan::DEFAULT_NOISE_MAPS }
    }
}

/// The episodes and the explorations they run in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum EpisodeSource {
    /// Bag and episode files, with the keyframes' feature cache (read by VNT-PA only).
    Files { bags: PathBuf, episodes: PathBuf, features: PathBuf },
    /// Every map_server map (`*.yaml`) in `dir`: explored here by frontier exploration
    /// (`explore_steps` at most, 0 = a budget scaled with the map's area), keyframes
    /// selected and encoded, then episodes drawn per exploration.
    Maps { dir: PathBuf, bags_per_map: usize, explore_steps: usize, episodes_per_bag: usize },
}

impl EpisodeSource {
    /// The committed validation set.
    pub fn validation() -> Self {
        Self::Files { bags: VAL_BAGS.into(), episodes: VAL_EPISODES.into(), features: VAL_FEATURES.into() }
    }

    /// The maps in `dir` with `vnt eval --maps`' defaults.
    pub fn maps(dir: impl Into<PathBuf>) -> Self {
        Self::Maps { dir: dir.into(), bags_per_map: MAP_BAGS, explore_steps: MAP_EXPLORE_STEPS, episodes_per_bag: MAP_EPISODES }
    }
}

/// One evaluation, as a value: what `vnt eval`'s flags say.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvalPlan {
    pub planner: PlannerSpec,
    pub source: EpisodeSource,
    /// The frame encoder of the maps' keyframes and of current views.
    pub encoder: PathBuf,
    /// The first `limit` episodes only.
    pub limit: Option<usize>,
    pub options: EvalOptions,
    /// The table's row label; by default the planner's own (VNT-PA, LSTM, OctoMap + A*).
    pub method: Option<String>,
}

impl EvalPlan {
    /// `planner` on the validation set, exact poses, decoded as deployed.
    pub fn new(planner: PlannerSpec) -> Self {
        Self { planner, source: EpisodeSource::validation(), encoder: SHIPPED_ENCODER.into(), limit: None, options: EvalOptions::default(), method: None }
    }

    /// With the paper's localization noise on every context pose and query.
    pub fn noisy(mut self) -> Self {
        self.options.pose_noise_m = PAPER_POSE_NOISE_M;
        self.options.heading_noise_rad = PAPER_HEADING_NOISE_RAD;
        self
    }

    /// VNT-PA reads this feature cache of the episode files' bags (e.g. one of every
    /// exploration frame); the plan is unchanged for OctoMap + A* or real maps.
    pub fn with_features(mut self, cache: &Path) -> Self {
        if let (EpisodeSource::Files { features, .. }, PlannerSpec::VntPa { .. }) = (&mut self.source, &self.planner) {
            *features = cache.to_path_buf();
        }
        self
    }

    /// VNT-PA adds the robot's current view to its context at every query.
    pub fn with_current_views(mut self) -> Self {
        if let PlannerSpec::VntPa { current_views, .. } = &mut self.planner {
            *current_views = true;
        }
        self
    }

    /// OctoMap + A* fuses every frame of a bag, not only its keyframes.
    pub fn with_all_frames(mut self) -> Self {
        if let PlannerSpec::OctomapAstar { all_frames, .. } = &mut self.planner {
            *all_frames = true;
        }
        self
    }

    /// VNT-PA's network alone: greedy decoding without the guard.
    pub fn without_guard(mut self) -> Self {
        self.options.guard = false;
        self
    }

    /// The `vnt eval` flags that run this plan (defaults left out), for the commands a
    /// report lists.
    pub fn flags(&self) -> Vec<String> {
        let mut f: Vec<String> = vec![];
        let mut push = |k: &str, v: String| {
            f.push(k.to_string());
            if !v.is_empty() {
                f.push(v);
            }
        };
        let vnt = matches!(self.planner, PlannerSpec::VntPa { .. });
        match &self.planner {
            PlannerSpec::VntPa { weights, zero_features, current_views } => {
                push("--weights", weights.display().to_string());
                if *zero_features {
                    push("--zero-features", String::new());
                }
                if *current_views {
                    push("--current-views", String::new());
                }
            }
            PlannerSpec::OctomapAstar { all_frames, pixel_stride, noise_maps } => {
                push("--planner", "octomap-astar".into());
                push("--pixel-stride", pixel_stride.to_string());
                if *all_frames {
                    push("--all-frames", String::new());
                }
                if *noise_maps != crate::mapplan::DEFAULT_NOISE_MAPS {
                    push("--noise-maps", noise_maps.to_string());
                }
            }
        }
        match &self.source {
            EpisodeSource::Files { bags, episodes, features } => {
                if bags != Path::new(VAL_BAGS) || episodes != Path::new(VAL_EPISODES) {
                    push("--bags", bags.display().to_string());
                    push("--episodes", episodes.display().to_string());
                }
                if vnt && features != Path::new(VAL_FEATURES) {
                    push("--features", features.display().to_string());
                }
            }
            EpisodeSource::Maps { dir, bags_per_map, explore_steps, episodes_per_bag } => {
                push("--maps", dir.display().to_string());
                if *bags_per_map != MAP_BAGS {
                    push("--map-bags", bags_per_map.to_string());
                }
                if *episodes_per_bag != MAP_EPISODES {
                    push("--map-episodes", episodes_per_bag.to_string());
                }
                if *explore_steps != MAP_EXPLORE_STEPS {
                    push("--map-explore-steps", explore_steps.to_string());
                }
            }
        }
        if self.encoder != Path::new(SHIPPED_ENCODER) {
            push("--encoder", self.encoder.display().to_string());
        }
        if let Some(n) = self.limit {
            push("--limit", n.to_string());
        }
        let o = &self.options;
        if o.pose_noise_m != 0.0 || o.heading_noise_rad != 0.0 {
            push("--pose-noise", o.pose_noise_m.to_string());
            push("--heading-noise", o.heading_noise_rad.to_string());
        }
        if vnt && !o.guard {
            push("--no-guard", String::new());
        }
        if vnt && o.foreign_context {
            push("--foreign-context", String::new());
        }
        if vnt && o.decoding != Decoding::default() {
            let (rotations, beam) = rotations_and_beam(o.decoding);
            push("--rotations", rotations.to_string());
            push("--beam", beam.to_string());
        }
        f
    }

    fn check(&self) -> crate::Result<()> {
        if let PlannerSpec::OctomapAstar { pixel_stride, noise_maps, .. } = self.planner {
            if pixel_stride == 0 {
                return Err(PipelineError::Plan { field: "pixel_stride", reason: "must be at least 1" });
            }
            if noise_maps == 0 {
                return Err(PipelineError::Plan { field: "noise_maps", reason: "must be at least 1" });
            }
        }
        if self.options.foreign_context && !matches!(self.planner, PlannerSpec::VntPa { .. }) {
            return Err(PipelineError::Plan { field: "foreign_context", reason: "is an ablation of VNT-PA's context only" });
        }
        if let EpisodeSource::Maps { bags_per_map: 0, .. } = self.source {
            return Err(PipelineError::Plan { field: "bags_per_map", reason: "must be at least 1" });
        }
        Ok(())
    }
}

fn rotations_and_beam(d: Decoding) -> (usize, usize) {
    match d {
        Decoding::Ensemble { copies } => (copies, 1),
        Decoding::Beam { width } => (1, width),
    }
}

/// One map's own table, when the episodes ran on real maps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldTable {
    pub world: String,
    pub table: Vec<GroupScore>,
}

/// What a run's `results.json` holds.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Report {
    /// The row label.
    pub method: String,
    /// Overall and per group (`sim::episodes::table`).
    pub table: Vec<GroupScore>,
    /// With real maps: each map's own table.
    #[serde(default)]
    pub worlds: Vec<WorldTable>,
    pub episodes: Vec<EpisodeResult>,
    pub wall_s: f64,
    /// The plan that ran (absent in results written before plans existed).
    #[serde(default)]
    pub plan: Option<EvalPlan>,
}

impl Report {
    pub fn load(path: &Path) -> crate::Result<Self> {
        crate::read_json(path)
    }

    /// The overall group (SR, SPL and episodes).
    pub fn overall(&self) -> Option<&GroupScore> {
        self.table.iter().find(|g| g.group == "overall")
    }

    /// Table I's Markdown, with one row per map after the overall row.
    pub fn markdown(&self) -> String {
        let mut md = sim::episodes::table_markdown(&self.method, &self.table);
        for w in &self.worlds {
            let n = w.table.first().map_or(0, |g| g.episodes);
            let t = sim::episodes::table_markdown(&format!("{} on {} ({n} episodes)", self.method, w.world), &w.table);
            md.push_str(t.lines().nth(2).unwrap_or(""));
            md.push('\n');
        }
        md
    }
}

/// A finished evaluation: its report, every episode's path, and the bags and episodes it
/// ran on (explored here when the plan named real maps).
pub struct Evaluation {
    pub report: Report,
    pub traces: Vec<EpisodeTrace>,
    pub bags: BagSet,
    pub episodes: EpisodeSet,
}

impl Evaluation {
    /// Writes `table.md`, `results.json`, the first `pngs` episodes' paths as top-down PNGs,
    /// and, for real maps, the explorations and episodes made for them (`map_bags.json`,
    /// `map_episodes.json`).
    pub fn save(&self, out: &Path, pngs: usize) -> crate::Result<()> {
        std::fs::create_dir_all(out).map_err(io_err(out))?;
        if let Some(EvalPlan { source: EpisodeSource::Maps { .. }, .. }) = &self.report.plan {
            self.bags.save(&out.join("map_bags.json"))?;
            self.episodes.save(&out.join("map_episodes.json"))?;
        }
        let drawn: Vec<_> = self.episodes.episodes.iter().take(pngs).collect();
        let paths: Vec<&[sim::Pose2]> = self.traces.iter().take(pngs).map(|t| t.path.as_slice()).collect();
        draw_episodes(&self.bags, &drawn, &paths, out)?;
        let table = out.join("table.md");
        std::fs::write(&table, self.report.markdown()).map_err(io_err(&table))?;
        let results = out.join("results.json");
        let s = serde_json::to_string_pretty(&self.report).map_err(|source| PipelineError::Json { path: results.display().to_string(), source })?;
        std::fs::write(&results, s).map_err(io_err(&results))
    }
}

/// Runs `plan`: loads (or, for real maps, builds) the bags, episodes and features, runs
/// every episode closed-loop, and scores them. `progress(done, total)` is called as
/// episodes finish.
pub fn run(plan: &EvalPlan, dev: &Device, progress: &(dyn Fn(usize, usize) + Sync)) -> crate::Result<Evaluation> {
    plan.check()?;
    let t = std::time::Instant::now();
    let vnt = matches!(plan.planner, PlannerSpec::VntPa { .. });
    let (bags, mut episodes, cache) = match &plan.source {
        EpisodeSource::Files { bags, episodes, features } => {
            let cache = if vnt { Some(FeatureCache::load(features)?) } else { None };
            (BagSet::load(bags)?, EpisodeSet::load(episodes)?, cache)
        }
        EpisodeSource::Maps { dir, bags_per_map, explore_steps, episodes_per_bag } => {
            map_benchmark(dir, *bags_per_map, *explore_steps, *episodes_per_bag, vnt.then_some(plan.encoder.as_path()), dev)?
        }
    };
    if let Some(n) = plan.limit {
        episodes.episodes.truncate(n);
    }
    if plan.options.foreign_context && episodes.episodes.iter().any(|e| bags.foreign_bag(e.bag).is_none()) {
        return Err(PipelineError::Plan { field: "foreign_context", reason: "needs explorations of two worlds or more" });
    }
    let total = episodes.episodes.len();
    let tick = |n: usize| progress(n, total);
    let opts = &plan.options;
    let (traces, label) = match &plan.planner {
        PlannerSpec::VntPa { weights, zero_features, current_views } => {
            let Some(cache) = &cache else {
                return Err(PipelineError::Plan { field: "source", reason: "VNT-PA needs the keyframes' feature cache" });
            };
            let mut model = models::planner::VntPa::load(weights, dev)?;
            model.config.poses_only |= zero_features;
            let mut label = model.config.method_label();
            if !opts.guard {
                label.push_str(" (plain greedy)");
            }
            if opts.foreign_context {
                label.push_str(", another world's context");
            }
            if let Decoding::Beam { width } = opts.decoding {
                label.push_str(&format!(", beam {width}"));
            }
            let enc = match current_views {
                true => Some(models::encoder::PatchEncoder::load(&plan.encoder, dev.clone())?),
                false => None,
            };
            if let Some(e) = &enc {
                use models::encoder::FrameEncoder;
                if e.tokens_per_frame() != cache.index.tokens || e.token_dim() != cache.index.dim {
                    return Err(PipelineError::EncoderMismatch {
                        encoder: plan.encoder.display().to_string(),
                        tokens: cache.index.tokens,
                        dim: cache.index.dim,
                    });
                }
            }
            let enc_ref = enc.as_ref().map(|e| e as &(dyn models::encoder::FrameEncoder + Sync));
            (evaluate_with_views(&model, &episodes, &bags, cache, opts, enc_ref, dev, &tick), label)
        }
        PlannerSpec::OctomapAstar { all_frames, pixel_stride, noise_maps } => {
            let cfg = crate::mapplan::MapPlanConfig { all_frames: *all_frames, pixel_stride: *pixel_stride, noise_maps: *noise_maps, ..Default::default() };
            (crate::mapplan::evaluate(&episodes, &bags, &cfg, opts, &tick), "OctoMap + A*".to_string())
        }
    };
    let results: Vec<EpisodeResult> = traces.iter().map(|t| t.result.clone()).collect();
    let mut worlds = vec![];
    if let EpisodeSource::Maps { .. } = plan.source {
        let mut names: Vec<&str> = episodes.episodes.iter().map(|e| e.world.as_str()).collect();
        names.dedup();
        for w in names {
            let rs: Vec<EpisodeResult> = episodes.episodes.iter().zip(&results).filter(|(e, _)| e.world == w).map(|(_, r)| r.clone()).collect();
            worlds.push(WorldTable { world: w.to_string(), table: sim::episodes::table(&rs) });
        }
    }
    let report = Report {
        method: plan.method.clone().unwrap_or(label),
        table: sim::episodes::table(&results),
        worlds,
        episodes: results,
        wall_s: t.elapsed().as_secs_f64(),
        plan: Some(plan.clone()),
    };
    Ok(Evaluation { report, traces, bags, episodes })
}

/// The benchmark on real maps: explorations, keyframes, episodes, and the keyframes'
/// features when `encoder` is given (OctoMap + A* reads depth, not features).
fn map_benchmark(
    dir: &Path,
    bags_per_map: usize,
    explore_steps: usize,
    episodes_per_bag: usize,
    encoder: Option<&Path>,
    dev: &Device,
) -> crate::Result<(BagSet, EpisodeSet, Option<FeatureCache>)> {
    let maps = crate::bags::map_specs(dir, 0)?;
    let budget = if explore_steps == 0 { Budget::ByArea } else { Budget::Fixed(explore_steps) };
    let mut bags = crate::bags::generate_map_bags(&maps, bags_per_map, 7, budget)?;
    crate::cache::select_keyframes(&mut bags, &perception::KeyframeConfig::default());
    let cache = match encoder {
        Some(path) => Some(crate::cache::build_cache(&bags, &models::encoder::PatchEncoder::load(path, dev.clone())?, false, &|_| {})?),
        None => None,
    };
    let episodes = crate::bags::generate_episodes(&bags, episodes_per_bag, 8);
    Ok((bags, episodes, cache))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_lists_only_the_flags_that_differ_from_vnt_evals_defaults() {
        assert_eq!(EvalPlan::new(PlannerSpec::vnt_pa(SHIPPED_PLANNER)).flags(), ["--weights", SHIPPED_PLANNER]);
        let mut p = EvalPlan::new(PlannerSpec::octomap_astar(2)).noisy();
        p.limit = Some(200);
        p.options.guard = false; // not a flag of OctoMap + A*
        assert_eq!(p.flags(), ["--planner", "octomap-astar", "--pixel-stride", "2", "--limit", "200", "--pose-noise", "0.1", "--heading-noise", "0.2"]);
        let mut p = EvalPlan::new(PlannerSpec::VntPa { weights: "w.bpk".into(), zero_features: true, current_views: false });
        p.source = EpisodeSource::Maps { dir: "../shared/maps".into(), bags_per_map: 2, explore_steps: 0, episodes_per_bag: 25 };
        p.options.guard = false;
        p.options.decoding = Decoding::Beam { width: 4 };
        assert_eq!(p.flags().join(" "), "--weights w.bpk --zero-features --maps ../shared/maps --map-explore-steps 0 --no-guard --rotations 1 --beam 4");
        let mut p = EvalPlan::new(PlannerSpec::vnt_pa("w.bpk"));
        p.options.foreign_context = true;
        assert_eq!(p.flags().join(" "), "--weights w.bpk --foreign-context");
        // Results of plans without the ablation keep their bytes.
        assert!(!serde_json::to_string(&EvalOptions::default()).unwrap().contains("foreign"));
        let mut p = EvalPlan::new(PlannerSpec::octomap_astar(1));
        p.options.foreign_context = true;
        let err = p.check().expect_err("OctoMap + A* has no learned context").to_string();
        assert!(err.contains("foreign_context"), "{err}");
    }

    #[test]
    fn a_report_round_trips_through_its_json_and_a_group_without_episodes_reads_as_nan() {
        let r = Report {
            method: "VNT-PA".into(),
            table: sim::episodes::table(&[]),
            worlds: vec![],
            episodes: vec![],
            wall_s: 1.5,
            plan: Some(EvalPlan::new(PlannerSpec::octomap_astar(1))),
        };
        let s = serde_json::to_string(&r).unwrap();
        assert!(s.contains("\"sr\":null"), "{s}");
        let back: Report = serde_json::from_str(&s).unwrap();
        assert!(back.overall().unwrap().sr.is_nan());
        assert_eq!(back.plan.unwrap().planner, PlannerSpec::octomap_astar(1));
        // Results written before plans existed still read.
        let old: Report = serde_json::from_str(r#"{"method":"m","table":[],"episodes":[],"wall_s":2.0}"#).unwrap();
        assert!(old.plan.is_none() && old.worlds.is_empty());
    }

    #[test]
    fn a_plan_that_cannot_run_names_its_field() {
        let mut p = EvalPlan::new(PlannerSpec::octomap_astar(0));
        let e = run(&p, &models::cpu_device(), &|_, _| {}).err().unwrap();
        assert!(e.to_string().contains("pixel_stride"), "{e}");
        p.planner = PlannerSpec::octomap_astar(1);
        p.source = EpisodeSource::Files { bags: "/nonexistent/bags.json".into(), episodes: "e.json".into(), features: "f".into() };
        let e = run(&p, &models::cpu_device(), &|_, _| {}).err().unwrap();
        assert!(e.to_string().contains("/nonexistent/bags.json"), "{e}");
    }
}
