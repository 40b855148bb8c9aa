//! Keyframe selection per bag and the feature cache.
//!
//! The cache is two files: `<stem>.json` (encoder name, token layout, per-bag offsets,
//! keyframe poses) and `<stem>.f32` (little-endian patch tokens, keyframe after keyframe).
//! Training and evaluation only ever read it: the frozen encoder runs once per keyframe.

use crate::bags::BagSet;
use crate::{io_err, read_json, write_json, PipelineError, Result};
use models::encoder::FrameEncoder;
use perception::{KeyframeConfig, KeyframeFilter};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sim::{CameraConfig, DepthRenderer};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Runs the keyframe filter over every bag (frames re-rendered from their poses).
pub fn select_keyframes(bags: &mut BagSet, cfg: &KeyframeConfig) {
    let renderer = DepthRenderer::new(CameraConfig::default());
    let k = renderer.config.intrinsics;
    let h = renderer.config.mount_height_m;
    let results: Vec<Vec<usize>> = bags
        .bags
        .par_iter()
        .map(|bag| {
            let world = bags.world(bag.world_index);
            let mut filt = KeyframeFilter::new(cfg.clone());
            let mut kept = vec![];
            for (i, p) in bag.poses.iter().enumerate() {
                let f = renderer.render(&world, p[0] as f64, p[1] as f64, p[2] as f64, None);
                if let Ok(d) = filt.offer(i as u64, &k, &f.depth_m, [p[0] as f64, p[1] as f64, h, p[2] as f64]) {
                    if d.keep {
                        kept.push(i);
                    }
                }
            }
            kept
        })
        .collect();
    for (b, kf) in bags.bags.iter_mut().zip(results) {
        b.keyframes = kf;
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CacheIndex {
    pub version: u32,
    pub encoder: String,
    pub tokens: usize,
    pub dim: usize,
    /// For each bag: first entry and entry count.
    pub bags: Vec<(usize, usize)>,
    /// Pose `[x, y, heading]` and exploration-order index of every entry.
    pub poses: Vec<[f32; 3]>,
    pub order: Vec<u32>,
}

/// Cached patch tokens of every keyframe of a bag set, in memory.
pub struct FeatureCache {
    pub index: CacheIndex,
    pub data: Vec<f32>,
}

impl FeatureCache {
    pub fn entry(&self, i: usize) -> &[f32] {
        let per = self.index.tokens * self.index.dim;
        &self.data[i * per..(i + 1) * per]
    }

    pub fn stem_paths(stem: &Path) -> (PathBuf, PathBuf) {
        (stem.with_extension("json"), stem.with_extension("f32"))
    }

    pub fn load(stem: &Path) -> Result<Self> {
        let (ij, fd) = Self::stem_paths(stem);
        if !ij.exists() {
            return Err(PipelineError::NoFeatureCache { index: ij.display().to_string(), stem: stem.display().to_string() });
        }
        let index: CacheIndex = read_json(&ij)?;
        let bytes = std::fs::read(&fd).map_err(io_err(&fd))?;
        let per = index.tokens * index.dim;
        let n = index.poses.len();
        if bytes.len() != n * per * 4 {
            return Err(PipelineError::Format {
                path: fd.display().to_string(),
                msg: format!("{} bytes, index {} promises {} entries of {per} floats", bytes.len(), ij.display(), n),
            });
        }
        let data = bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        Ok(Self { index, data })
    }

    pub fn save(&self, stem: &Path) -> Result<()> {
        let (ij, fd) = Self::stem_paths(stem);
        if let Some(p) = fd.parent() {
            std::fs::create_dir_all(p).map_err(io_err(p))?;
        }
        let tmp = fd.with_extension("f32.tmp");
        let mut f = std::io::BufWriter::new(std::fs::File::create(&tmp).map_err(io_err(&tmp))?);
        for v in &self.data {
            f.write_all(&v.to_le_bytes()).map_err(io_err(&tmp))?;
        }
        f.flush().map_err(io_err(&tmp))?;
        drop(f);
        std::fs::rename(&tmp, &fd).map_err(io_err(&fd))?;
        write_json(&ij, &self.index)
    }
}

/// Encodes the keyframes of every bag with a frozen encoder.
pub fn build_cache(bags: &BagSet, encoder: &dyn FrameEncoder, all_frames: bool, progress: &dyn Fn(usize)) -> Result<FeatureCache> {
    let renderer = DepthRenderer::new(CameraConfig::default());
    let mut index = CacheIndex {
        version: 1,
        encoder: encoder.name().to_string(),
        tokens: encoder.tokens_per_frame(),
        dim: encoder.token_dim(),
        bags: vec![],
        poses: vec![],
        order: vec![],
    };
    let mut data = Vec::new();
    let mut world_cache: Option<(u32, sim::World)> = None;
    for (bi, bag) in bags.bags.iter().enumerate() {
        if world_cache.as_ref().map(|w| w.0) != Some(bag.world_index) {
            world_cache = Some((bag.world_index, bags.world(bag.world_index)));
        }
        let Some((_, world)) = world_cache.as_ref() else { continue };
        let ids: Vec<usize> = if all_frames { (0..bag.poses.len()).collect() } else { bag.keyframes.clone() };
        let first = index.poses.len();
        for chunk in ids.chunks(32) {
            let frames: Vec<Vec<f32>> = chunk
                .par_iter()
                .map(|&i| {
                    let p = bag.poses[i];
                    renderer.render(world, p[0] as f64, p[1] as f64, p[2] as f64, None).depth_m
                })
                .collect();
            let refs: Vec<&[f32]> = frames.iter().map(|f| f.as_slice()).collect();
            let toks = encoder.encode(&refs)?;
            for (t, &i) in toks.into_iter().zip(chunk) {
                data.extend_from_slice(&t);
                index.poses.push(bag.poses[i]);
                index.order.push(i as u32);
            }
        }
        index.bags.push((first, index.poses.len() - first));
        progress(bi + 1);
    }
    Ok(FeatureCache { index, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_cache_names_its_index_and_the_command_that_makes_it() {
        let stem = std::env::temp_dir().join(format!("vnt-absent-cache-{}", std::process::id()));
        let err = FeatureCache::load(&stem).err().expect("no cache there").to_string();
        assert!(err.contains(&format!("{}.json: no feature cache here", stem.display())), "{err}");
        assert!(err.contains(&format!("vnt data features --bags <the bags it encodes> --out {}", stem.display())), "{err}");
        // A cache whose index exists but is broken is a format error, not a missing one.
        std::fs::write(stem.with_extension("json"), "{").expect("write");
        let err = FeatureCache::load(&stem).err().expect("broken index").to_string();
        std::fs::remove_file(stem.with_extension("json")).expect("clean up");
        assert!(!err.contains("no feature cache here") && err.contains(&format!("{}.json", stem.display())), "{err}");
    }
}
