//! Exploration bags and episode sets: the files a benchmark run and a stack both read, and
//! the frontier explorations and episode sampling that make them.

use crate::episodes::{random_free_point, sample_episode};
use crate::explore::{explore, ExploreConfig};
use crate::procgen::{generate, ProcgenConfig, Split};
use crate::rng::Rng;
use crate::spec::{ProceduralSpec, SpecError, WorldSpec};
use crate::{CameraConfig, DepthRenderer, Episode, Pose2, World, ROBOT_RADIUS_M};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum BagsError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: {source}")]
    Json { path: String, source: serde_json::Error },
    #[error("{path}: {msg}")]
    Format { path: String, msg: String },
    #[error(transparent)]
    World(#[from] SpecError),
    #[error("{path}: {source}")]
    WorldIn { path: String, source: SpecError },
}

pub type Result<T> = std::result::Result<T, BagsError>;

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> BagsError + '_ {
    move |source| BagsError::Io { path: path.display().to_string(), source }
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let s = std::fs::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&s).map_err(|source| BagsError::Json { path: path.display().to_string(), source })
}

/// Writes through a temporary file and a rename, so a crash never leaves half a file.
fn write_json<T: Serialize>(path: &Path, v: &T) -> Result<()> {
    if let Some(p) = path.parent() {
        std::fs::create_dir_all(p).map_err(io_err(p))?;
    }
    let tmp = path.with_extension("tmp");
    let s = serde_json::to_string(v).map_err(|source| BagsError::Json { path: path.display().to_string(), source })?;
    std::fs::write(&tmp, s).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err(path))
}

/// One exploration run, stored as its camera poses (frames re-render deterministically).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Bag {
    pub world: String,
    pub world_index: u32,
    pub bag: usize,
    pub path_length_m: f64,
    pub coverage: f64,
    /// `[x, y, heading]` of every frame.
    pub poses: Vec<[f32; 3]>,
    /// Indices into `poses` of the keyframes (filled by the keyframe stage).
    #[serde(default)]
    pub keyframes: Vec<usize>,
}

impl Bag {
    pub fn pose(&self, i: usize) -> Pose2 {
        let p = self.poses[i];
        Pose2::new(p[0] as f64, p[1] as f64, p[2] as f64)
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BagSet {
    pub version: u32,
    pub split: Split,
    pub worlds: u32,
    pub bags_per_world: usize,
    pub seed: u64,
    pub bags: Vec<Bag>,
    /// World specs (`sim::spec`: map_server YAML files, `buildings:train:N`, ...), world
    /// index = position here; empty for the room plans of `split` (generator 1).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub maps: Vec<String>,
    #[serde(skip)]
    pub map_worlds: std::sync::Arc<Vec<WorldSource>>,
}

/// The bag half of `n` bags after `bag` (wrapping): where a context ablation takes its
/// stand-in exploration. In a bag set listed world by world (as `vnt sim explore` writes
/// them) with more than two worlds' explorations, another world's; [`BagSet::foreign_bag`]
/// checks the world where it is known.
pub fn half_away(bag: usize, n: usize) -> usize {
    (bag + n / 2) % n.max(1)
}

/// A world of a spec list: map files are read once, procedural worlds made when asked for.
#[derive(Clone, Debug)]
pub enum WorldSource {
    Loaded(World),
    Procedural(ProceduralSpec),
}

/// Parses every spec and reads the map files among them.
pub fn load_worlds(specs: &[String]) -> Result<Vec<WorldSource>> {
    specs
        .par_iter()
        .map(|s| {
            let spec = WorldSpec::parse(s)?;
            Ok(match spec {
                WorldSpec::Procedural(p) => WorldSource::Procedural(p),
                map => WorldSource::Loaded(map.world()?),
            })
        })
        .collect()
}

impl BagSet {
    pub fn load(path: &Path) -> Result<Self> {
        let mut set: Self = read_json(path)?;
        set.map_worlds = std::sync::Arc::new(load_worlds(&set.maps).map_err(|e| match e {
            BagsError::World(source) => BagsError::WorldIn { path: path.display().to_string(), source },
            other => other,
        })?);
        Ok(set)
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        write_json(path, self)
    }

    /// The exploration that stands in for `bag`'s in a context ablation: the first bag of
    /// another world, searching forward from [`half_away`] (`None` with one world).
    pub fn foreign_bag(&self, bag: usize) -> Option<usize> {
        let n = self.bags.len();
        let own = self.bags.get(bag)?.world_index;
        let start = half_away(bag, n);
        (0..n).map(|k| (start + k) % n).find(|&b| self.bags[b].world_index != own)
    }

    pub fn world(&self, world_index: u32) -> World {
        match self.map_worlds.get(world_index as usize) {
            Some(WorldSource::Loaded(w)) => w.clone(),
            Some(WorldSource::Procedural(spec)) => spec.world(),
            None => generate(self.split, world_index, &ProcgenConfig::default()),
        }
    }

    /// Runs `f(world, nav, rng, bag indices)` for every world that has bags, in parallel, and
    /// concatenates the results in world order. Each world gets its own RNG stream.
    pub fn par_map_worlds<T: Send>(&self, seed: u64, f: impl Fn(&World, &crate::NavGrid, &mut Rng, &[usize]) -> Vec<T> + Sync) -> Vec<T> {
        self.by_world()
            .par_iter()
            .enumerate()
            .flat_map_iter(|(wi, ks)| {
                if ks.is_empty() {
                    return vec![];
                }
                let world = self.world(wi as u32);
                let nav = world.nav_grid(ROBOT_RADIUS_M);
                let mut rng = Rng::derive(seed, wi as u64);
                f(&world, &nav, &mut rng, ks)
            })
            .collect()
    }

    /// Bag indices grouped by world index.
    pub fn by_world(&self) -> Vec<Vec<usize>> {
        let mut by_world: Vec<Vec<usize>> = vec![vec![]; self.worlds as usize];
        for (k, b) in self.bags.iter().enumerate() {
            by_world[b.world_index as usize].push(k);
        }
        by_world
    }
}

/// Minimum exploration path (m): shorter runs come from trivial layouts and are dropped.
pub const MIN_BAG_PATH_M: f64 = 10.0;

/// `n` frontier explorations of one world from random starts on its largest component;
/// runs shorter than `min_path_m` are dropped.
fn explore_world(world: &World, wi: u32, n: usize, seed: u64, cfg: &ExploreConfig, min_path_m: f64) -> Vec<Bag> {
    let renderer = DepthRenderer::new(CameraConfig::default());
    let nav = world.nav_grid(ROBOT_RADIUS_M);
    let mut out = vec![];
    let Some(comp) = nav.largest_component() else { return out };
    let mut rng = Rng::derive(seed, wi as u64);
    for b in 0..n {
        let Some(s) = random_free_point(&nav, comp, &mut rng) else { break };
        let start = Pose2::new(s.0, s.1, rng.range(-std::f64::consts::PI, std::f64::consts::PI));
        out.extend(run_bag(world, &nav, &renderer, wi, b, start, cfg, min_path_m));
    }
    out
}

/// Bag `b` of a spec world, from a start drawn on its own stream (`seed`, world, bag).
fn explore_one(world: &World, nav: &crate::NavGrid, wi: u32, b: usize, seed: u64, cfg: &ExploreConfig, min_path_m: f64) -> Option<Bag> {
    let renderer = DepthRenderer::new(CameraConfig::default());
    let comp = nav.largest_component()?;
    let mut rng = Rng::derive(Rng::derive(seed, wi as u64).next_u64(), b as u64);
    let s = random_free_point(nav, comp, &mut rng)?;
    let start = Pose2::new(s.0, s.1, rng.range(-std::f64::consts::PI, std::f64::consts::PI));
    run_bag(world, nav, &renderer, wi, b, start, cfg, min_path_m)
}

#[allow(clippy::too_many_arguments)]
fn run_bag(
    world: &World,
    nav: &crate::NavGrid,
    renderer: &DepthRenderer,
    wi: u32,
    b: usize,
    start: Pose2,
    cfg: &ExploreConfig,
    min_path_m: f64,
) -> Option<Bag> {
    let run = explore(world, nav, renderer, start, cfg);
    (run.path_length_m >= min_path_m).then(|| Bag {
        world: world.name.clone(),
        world_index: wi,
        bag: b,
        path_length_m: run.path_length_m,
        coverage: run.coverage,
        poses: run.poses.iter().map(|p| [p.x as f32, p.y as f32, p.heading as f32]).collect(),
        keyframes: vec![],
    })
}

/// Explores `bags_per_world` random starts in each of `worlds` worlds, in parallel.
pub fn generate_bags(split: Split, worlds: u32, bags_per_world: usize, seed: u64, progress: &(dyn Fn(usize) + Sync)) -> BagSet {
    let cfg = ExploreConfig::default();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let mut bags: Vec<Bag> = (0..worlds)
        .into_par_iter()
        .flat_map_iter(|wi| {
            let out = explore_world(&generate(split, wi, &ProcgenConfig::default()), wi, bags_per_world, seed, &cfg, MIN_BAG_PATH_M);
            progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
            out
        })
        .collect();
    bags.sort_by_key(|b| (b.world_index, b.bag));
    BagSet { version: 1, split, worlds, bags_per_world, seed, bags, maps: vec![], map_worlds: Default::default() }
}

/// Frontier explorations of real map_server maps (world index = position in `maps`).
pub fn generate_map_bags(maps: &[String], bags_per_world: usize, seed: u64, budget: Budget) -> Result<BagSet> {
    let worlds: Vec<World> = maps.iter().map(|m| crate::spec::world(m)).collect::<std::result::Result<_, _>>()?;
    let mut bags: Vec<Bag> = worlds
        .par_iter()
        .enumerate()
        .flat_map_iter(|(wi, w)| {
            let cfg = budget.config(&w.nav_grid(ROBOT_RADIUS_M));
            explore_world(w, wi as u32, bags_per_world, seed, &cfg, 0.0)
        })
        .collect();
    bags.sort_by_key(|b| (b.world_index, b.bag));
    let map_worlds = worlds.into_iter().map(WorldSource::Loaded).collect();
    Ok(BagSet {
        version: 1,
        split: Split::Val,
        worlds: maps.len() as u32,
        bags_per_world,
        seed,
        bags,
        maps: maps.to_vec(),
        map_worlds: std::sync::Arc::new(map_worlds),
    })
}

/// The specs of every map_server map in `dir` (sorted), each also at `rotations` angles
/// evenly spaced from an offset drawn from the map's name (`map.yaml@DEG`).
pub fn map_specs(dir: &Path, rotations: usize) -> Result<Vec<String>> {
    let mut maps: Vec<String> = std::fs::read_dir(dir)
        .map_err(io_err(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "yaml"))
        .map(|p| p.display().to_string())
        .collect();
    maps.sort();
    if maps.is_empty() {
        return Err(BagsError::Format { path: dir.display().to_string(), msg: "no map_server .yaml here".into() });
    }
    let mut out = Vec::new();
    for m in maps {
        let offset = m.bytes().fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(b as u64)) % 360;
        for r in 0..rotations {
            let deg = (offset as f64 + r as f64 * 360.0 / rotations as f64) % 360.0;
            out.push(format!("{m}@{deg}"));
        }
        out.insert(out.len() - rotations, m);
    }
    Ok(out)
}

/// How many steps an exploration may take.
#[derive(Clone, Copy, Debug)]
pub enum Budget {
    Fixed(usize),
    /// Scaled with the world's navigable area (`explore_budget`).
    ByArea,
}

impl Budget {
    /// The exploration settings of this budget in a world.
    pub fn config(self, nav: &crate::NavGrid) -> ExploreConfig {
        match self {
            Budget::Fixed(max_steps) => ExploreConfig { max_steps, ..ExploreConfig::default() },
            Budget::ByArea => ExploreConfig { max_steps: explore_budget(nav), goal_field_margin_m: Some(GOAL_FIELD_MARGIN_M), ..ExploreConfig::default() },
        }
    }
}

/// How far past the robot an exploration on an area budget plans (`ExploreConfig`).
pub const GOAL_FIELD_MARGIN_M: f64 = 3.0;

/// Exploration steps for a world: the default 1,200, or more in buildings whose navigable area
/// needs them (about 8 steps per square metre).
pub fn explore_budget(nav: &crate::NavGrid) -> usize {
    (nav.free_area_m2() * 8.0).round().max(ExploreConfig::default().max_steps as f64) as usize
}

/// Explores `bags_per_world` random starts in every world of a spec list, in parallel (world
/// index = position in `specs`); runs shorter than `min_path_m` are dropped.
pub fn generate_spec_bags(
    split: Split,
    specs: &[(String, usize)],
    seed: u64,
    budget: Budget,
    min_path_m: f64,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<BagSet> {
    let names: Vec<String> = specs.iter().map(|s| s.0.clone()).collect();
    let worlds = load_worlds(&names)?;
    let done = std::sync::atomic::AtomicUsize::new(0);
    // One task per bag: a few large buildings would otherwise keep one core busy alone.
    let tasks: Vec<(usize, usize)> = specs.iter().enumerate().flat_map(|(w, s)| (0..s.1).map(move |b| (w, b))).collect();
    let mut bags: Vec<Bag> = tasks
        .par_iter()
        .flat_map_iter(|&(wi, b)| {
            let world = match &worlds[wi] {
                WorldSource::Loaded(w) => w.clone(),
                WorldSource::Procedural(s) => s.world(),
            };
            let nav = world.nav_grid(ROBOT_RADIUS_M);
            let cfg = budget.config(&nav);
            let out = explore_one(&world, &nav, wi as u32, b, seed, &cfg, min_path_m);
            progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
            out
        })
        .collect();
    bags.sort_by_key(|b| (b.world_index, b.bag));
    let bags_per_world = specs.iter().map(|s| s.1).max().unwrap_or(0);
    Ok(BagSet { version: 1, split, worlds: specs.len() as u32, bags_per_world, seed, bags, maps: names, map_worlds: std::sync::Arc::new(worlds) })
}

/// The fixed episode set: `per_bag` episodes per bag, on the bag's navigable component.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpisodeSet {
    pub version: u32,
    pub split: Split,
    pub seed: u64,
    pub episodes: Vec<Episode>,
}

impl EpisodeSet {
    pub fn load(path: &Path) -> Result<Self> {
        read_json(path)
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        write_json(path, self)
    }
}

pub fn generate_episodes(bags: &BagSet, per_bag: usize, seed: u64) -> EpisodeSet {
    let mut episodes: Vec<Episode> = bags.par_map_worlds(seed, |world, nav, rng, ks| {
        let mut out = vec![];
        for &k in ks {
            let bag = &bags.bags[k];
            let p0 = bag.pose(0);
            let Some(comp) = nav.component_at(p0.x, p0.y) else { continue };
            for e in 0..per_bag {
                if let Some((start, goal, geo, euc, _)) = sample_episode(nav, comp, rng, 1.0, 30.0) {
                    out.push(Episode {
                        id: format!("{}-b{}-e{e}", world.name, bag.bag),
                        world: world.name.clone(),
                        bag: k,
                        start,
                        goal,
                        geodesic_m: geo,
                        euclidean_m: euc,
                    });
                }
            }
        }
        out
    });
    episodes.sort_by(|a, b| a.id.cmp(&b.id));
    EpisodeSet { version: 1, split: bags.split, seed, episodes }
}

/// Statistics quoted in the notes: episodes per group, frames, path length and coverage.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SetStats {
    pub worlds: usize,
    pub bags: usize,
    pub episodes: usize,
    pub frames_per_bag_mean: f64,
    pub path_length_m_mean: f64,
    pub coverage_mean: f64,
    pub keyframes_per_bag_mean: f64,
    pub keyframes_per_bag_max: usize,
    pub keyframe_fraction: f64,
    pub episodes_by_group: Vec<(String, usize)>,
}

pub fn stats(bags: &BagSet, eps: Option<&EpisodeSet>) -> SetStats {
    let n = bags.bags.len().max(1) as f64;
    let frames: usize = bags.bags.iter().map(|b| b.poses.len()).sum();
    let kf: usize = bags.bags.iter().map(|b| b.keyframes.len()).sum();
    let mut groups = vec![];
    if let Some(e) = eps {
        for (name, lo, hi) in crate::episodes::KAPPA_GROUPS {
            groups.push((name.to_string(), e.episodes.iter().filter(|x| x.kappa() >= lo && x.kappa() < hi).count()));
        }
        for (name, lo, hi) in crate::episodes::DIST_GROUPS {
            groups.push((name.to_string(), e.episodes.iter().filter(|x| x.geodesic_m >= lo && x.geodesic_m < hi).count()));
        }
    }
    let mut worlds: Vec<u32> = bags.bags.iter().map(|b| b.world_index).collect();
    worlds.dedup();
    SetStats {
        worlds: worlds.len(),
        bags: bags.bags.len(),
        episodes: eps.map_or(0, |e| e.episodes.len()),
        frames_per_bag_mean: frames as f64 / n,
        path_length_m_mean: bags.bags.iter().map(|b| b.path_length_m).sum::<f64>() / n,
        coverage_mean: bags.bags.iter().map(|b| b.coverage).sum::<f64>() / n,
        keyframes_per_bag_mean: kf as f64 / n,
        keyframes_per_bag_max: bags.bags.iter().map(|b| b.keyframes.len()).max().unwrap_or(0),
        keyframe_fraction: kf as f64 / frames.max(1) as f64,
        episodes_by_group: groups,
    }
}
