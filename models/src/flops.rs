//! Matmul FLOP counts of VNT-PA's stages, for the benchmarks' "achieved against the machine's
//! floor" figures. Only matrix products are counted (2 m n k each): norms, softmax, RoPE and
//! the other element-wise ops are memory-bound and add no multiply-accumulates worth
//! counting, so the counts are the floor any implementation pays.

use crate::config::{Arch, PlannerConfig, N_ACTIONS, SCAN_RAYS};

/// Forward FLOPs of each stage.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct StageFlops {
    /// Attention pooling of every real keyframe's patch tokens.
    pub summarize: f64,
    /// The `L_map` self-attention blocks over goal + keyframes (padded length).
    pub map: f64,
    /// Query embedding and the `L_read` cross-attention blocks.
    pub read: f64,
    /// The GRU decoder over the chunk and its action head.
    pub decode: f64,
    /// The training-only heads.
    pub aux: f64,
}

impl StageFlops {
    pub fn total(&self) -> f64 {
        self.summarize + self.map + self.read + self.decode + self.aux
    }

    /// A training step's FLOPs: the backward of a matmul costs two matmuls of its size
    /// (the gradients of both operands), so a step is three forward passes.
    pub fn training_step(&self) -> f64 {
        3.0 * self.total()
    }
}

fn mm(m: usize, k: usize, n: usize) -> f64 {
    2.0 * m as f64 * k as f64 * n as f64
}

/// The shapes a batch (or one decision) runs at.
#[derive(Clone, Debug)]
pub struct Shapes {
    /// Real keyframes of each context (what the summarizer reads).
    pub real_keyframes: Vec<usize>,
    /// The keyframes each context is padded to in the map and read blocks.
    pub padded_keyframes: Vec<usize>,
    /// Queries per context.
    pub queries: usize,
    /// Patch tokens per keyframe.
    pub tokens_per_keyframe: usize,
}

/// Forward matmul FLOPs of VNT-PA (`Arch::Vnt`; the baselines' recurrent and causal stacks
/// are not counted and give `map = read = 0` for their own parts).
pub fn forward(cfg: &PlannerConfig, s: &Shapes) -> StageFlops {
    let d = cfg.d_model;
    let f = d * cfg.ffn_mult;
    let de = cfg.d_token;
    let hs = cfg.summarizer_heads;
    let t = s.tokens_per_keyframe;
    let q = s.queries;
    let mut out = StageFlops::default();
    if !cfg.poses_only {
        // Folded key projection (one vector per head), pooling, value and output projections.
        let per_frame = mm(t, de, hs) + mm(hs, t, de) + mm(hs, de, d / hs) + mm(1, d, d);
        out.summarize = per_frame * s.real_keyframes.iter().sum::<usize>() as f64;
    }
    let (n_map, n_read) = match cfg.arch {
        Arch::Vnt => (cfg.l_map, cfg.l_read),
        _ => (0, 0),
    };
    for &n in &s.padded_keyframes {
        let l = n + 1; // the goal token
        let self_block = mm(l, d, 3 * d) + 2.0 * mm(l, d, l) + mm(l, d, d) + mm(l, d, f) + mm(l, f, d);
        let cross_block = mm(q, d, d) + mm(l, d, 2 * d) + 2.0 * mm(q, d, l) + mm(q, d, d) + mm(q, d, f) + mm(q, f, d);
        out.map += n_map as f64 * self_block;
        out.read += mm(q, 3, d) + mm(q, d, d) + n_read as f64 * cross_block;
        let gru_step = mm(q, cfg.d_action, 3 * d) + mm(q, d, 3 * d) + mm(q, d, N_ACTIONS);
        out.decode += cfg.horizon as f64 * gru_step;
        if cfg.aux_scan {
            out.aux += mm(q, d, SCAN_RAYS);
        }
        if cfg.aux_geodesic {
            out.aux += mm(l, d, 1) + mm(q, d, 1);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_self_block_matches_a_hand_count() {
        let cfg = PlannerConfig { l_map: 1, l_read: 0, ..PlannerConfig::cpu_rv() };
        let s = Shapes { real_keyframes: vec![0], padded_keyframes: vec![9], queries: 0, tokens_per_keyframe: 256 };
        let fl = forward(&cfg, &s);
        // L = 10, d = 144, ffn 576: qkv 2*10*144*432, scores + AV 2 * 2*10*144*10, out
        // 2*10*144*144, ffn 2 * 2*10*144*576.
        let hand = 2.0 * 10.0 * 144.0 * 432.0 + 2.0 * 2.0 * 10.0 * 144.0 * 10.0 + 2.0 * 10.0 * 144.0 * 144.0 + 2.0 * 2.0 * 10.0 * 144.0 * 576.0;
        assert_eq!(fl.map, hand);
        assert_eq!(fl.summarize, 0.0);
        assert_eq!(fl.read, 0.0);
    }

    #[test]
    fn counts_scale_with_what_each_stage_reads() {
        let cfg = PlannerConfig::cpu_rv();
        let base = Shapes { real_keyframes: vec![100], padded_keyframes: vec![100], queries: 10, tokens_per_keyframe: 256 };
        let a = forward(&cfg, &base);
        // Padding costs the map and read blocks, never the summarizer.
        let b = forward(&cfg, &Shapes { padded_keyframes: vec![160], ..base.clone() });
        assert_eq!(a.summarize, b.summarize);
        assert!(b.map > a.map && b.read > a.read);
        assert_eq!(a.decode, b.decode);
        // The decoder is per query only.
        let c = forward(&cfg, &Shapes { queries: 20, ..base.clone() });
        assert_eq!(c.decode, 2.0 * a.decode);
        assert_eq!(a.training_step(), 3.0 * a.total());
        // Poses only skips the summarizer.
        let po = forward(&PlannerConfig { poses_only: true, ..cfg }, &base);
        assert_eq!(po.summarize, 0.0);
    }
}
