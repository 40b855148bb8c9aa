//! Exploration bags for a split, and the fixed validation episode set.

use crate::{read_json, write_json, PipelineError, Result};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sim::episodes::{random_free_point, sample_episode};
use sim::explore::{explore, ExploreConfig};
use sim::procgen::{generate, ProcgenConfig, Split};
use sim::rng::Rng;
use sim::{CameraConfig, DepthRenderer, Episode, Pose2, World, ROBOT_RADIUS_M};
use std::path::Path;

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
    /// map_server YAML files, when the worlds are real maps (world index = position here)
    /// rather than procedural ones.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub maps: Vec<String>,
    #[serde(skip)]
    pub map_worlds: std::sync::Arc<Vec<World>>,
}

/// Ceiling height given to map_server maps (2-D maps carry none).
pub const MAP_CEILING_M: f32 = 2.6;

fn load_maps(maps: &[String]) -> Result<Vec<World>> {
    maps.iter().map(|m| sim::mapserver::load_world(Path::new(m), MAP_CEILING_M).map_err(|e| PipelineError::Other(e.to_string()))).collect()
}

impl BagSet {
    pub fn load(path: &Path) -> Result<Self> {
        let mut set: Self = read_json(path)?;
        set.map_worlds = std::sync::Arc::new(load_maps(&set.maps)?);
        Ok(set)
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        write_json(path, self)
    }

    pub fn world(&self, world_index: u32) -> World {
        match self.map_worlds.get(world_index as usize) {
            Some(w) => w.clone(),
            None => generate(self.split, world_index, &ProcgenConfig::default()),
        }
    }

    /// Runs `f(world, nav, rng, bag indices)` for every world that has bags, in parallel, and
    /// concatenates the results in world order. Each world gets its own RNG stream.
    pub fn par_map_worlds<T: Send>(&self, seed: u64, f: impl Fn(&World, &sim::NavGrid, &mut Rng, &[usize]) -> Vec<T> + Sync) -> Vec<T> {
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
        let run = explore(world, &nav, &renderer, start, cfg);
        if run.path_length_m < min_path_m {
            continue;
        }
        out.push(Bag {
            world: world.name.clone(),
            world_index: wi,
            bag: b,
            path_length_m: run.path_length_m,
            coverage: run.coverage,
            poses: run.poses.iter().map(|p| [p.x as f32, p.y as f32, p.heading as f32]).collect(),
            keyframes: vec![],
        });
    }
    out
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
pub fn generate_map_bags(maps: &[String], bags_per_world: usize, seed: u64, max_steps: usize) -> Result<BagSet> {
    let worlds = load_maps(maps)?;
    let cfg = ExploreConfig { max_steps, ..ExploreConfig::default() };
    let mut bags: Vec<Bag> = worlds.par_iter().enumerate().flat_map_iter(|(wi, w)| explore_world(w, wi as u32, bags_per_world, seed, &cfg, 0.0)).collect();
    bags.sort_by_key(|b| (b.world_index, b.bag));
    Ok(BagSet { version: 1, split: Split::Val, worlds: maps.len() as u32, bags_per_world, seed, bags, maps: maps.to_vec(), map_worlds: std::sync::Arc::new(worlds) })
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
                        out.push(Episode { id: format!("{}-b{}-e{e}", world.name, bag.bag), world: world.name.clone(), bag: k, start, goal, geodesic_m: geo, euclidean_m: euc });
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
        for (name, lo, hi) in sim::episodes::KAPPA_GROUPS {
            groups.push((name.to_string(), e.episodes.iter().filter(|x| x.kappa() >= lo && x.kappa() < hi).count()));
        }
        for (name, lo, hi) in sim::episodes::DIST_GROUPS {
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
