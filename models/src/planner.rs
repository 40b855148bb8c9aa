//! VNT-PA (paper Sec. III-B, III-D): a transformer planner over a pose-indexed set of
//! keyframe features.
//!
//! 1. A learned attention-pooling summarizer turns each keyframe's G x G patch tokens into
//!    one feature `e_i`.
//! 2. The context `{(e_i, p_i)}` plus a learned goal token stamped at the goal position goes
//!    through `L_map` bidirectional self-attention blocks with pose RoPE: the goal-aware
//!    context, computed once per (context, goal).
//! 3. A query token `f(|dp|, cos a, sin a)` stamped at the robot pose reads it through
//!    `L_read` cross-attention blocks. It carries no current or past observation.
//! 4. A GRU decodes the query's output into a chunk of H actions, teacher-forced in training
//!    and fed its own choices at run time.
//!
//! The same network with another positional scheme gives the paper's baselines:
//! VNT-TA (temporal RoPE over the exploration order) and VNT-PF (pose as an input feature).

use crate::layers::{CrossBlock, GruCell, SelfBlock};
use crate::rope::{PoseRopeConfig, Rotation};
use burn::module::Param;
use burn::nn::{Embedding, EmbeddingConfig, Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{gelu, log_softmax, softmax};
use serde::{Deserialize, Serialize};

pub const N_ACTIONS: usize = 4;
const START_TOKEN: i64 = N_ACTIONS as i64;

/// How positions enter attention.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Positional {
    /// VNT-PA: camera poses as rotary embeddings.
    Pose,
    /// VNT-TA: temporal RoPE over the keyframes' order in the exploration run.
    Temporal,
    /// VNT-PF: no positional embedding; pose added as an input feature.
    Feature,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannerConfig {
    pub name: String,
    /// Dimension of the encoder's patch tokens.
    pub d_token: usize,
    pub d_model: usize,
    pub heads: usize,
    pub l_map: usize,
    pub l_read: usize,
    pub ffn_mult: usize,
    pub summarizer_heads: usize,
    pub d_action: usize,
    /// Actions per chunk (H) and actions executed per query (h).
    pub horizon: usize,
    pub execute: usize,
    pub rope: PoseRopeConfig,
    pub positional: Positional,
    pub dropout: f64,
    /// Zero every keyframe feature (the paper's "poses only" ablation).
    #[serde(default)]
    pub poses_only: bool,
    /// Learned positional embeddings for the patch tokens before pooling (CLIP's attention
    /// pool does the same). DeFM's ViT tokens already carry their image position; the small
    /// CNN tokens of `patch-cnn-v1` carry little, so without this the pooled summary cannot
    /// say on which side of the frame an obstacle is.
    #[serde(default)]
    pub summarizer_pos: bool,
    /// Training-only heads that regress the geodesic distance to the goal from every
    /// goal-aware context token and from the query's read-out (our addition for CPU-scale
    /// training, see the model card). Inference never uses them.
    #[serde(default)]
    pub aux_geodesic: bool,
    /// A training-only head that predicts, from the query's read-out, the free distance
    /// along [`SCAN_RAYS`] rays around the robot (a virtual laser scan of the true map):
    /// the walls the query must learn to see in its context. Inference never uses it.
    #[serde(default)]
    pub aux_scan: bool,
    /// Pose RoPE on values too (our addition, see [`crate::rope::Rotation::values`]); the
    /// paper rotates queries and keys only.
    #[serde(default)]
    pub rope_values: bool,
}

/// Rays of the auxiliary scan: every 30 degrees from the robot's heading, counter-clockwise.
pub const SCAN_RAYS: usize = 12;
/// Range at which scan distances are clipped (m); targets are divided by it.
pub const SCAN_RANGE_M: f32 = 3.0;

impl PlannerConfig {
    /// The paper's sizes: d = 768, 6 + 4 blocks, 8 heads of 96 (n = 16), DeFM tokens of 384.
    pub fn paper() -> Self {
        Self {
            name: "paper".into(),
            d_token: 384,
            d_model: 768,
            heads: 8,
            l_map: 6,
            l_read: 4,
            ffn_mult: 4,
            summarizer_heads: 8,
            d_action: 64,
            horizon: 8,
            execute: 4,
            rope: PoseRopeConfig::paper(16),
            positional: Positional::Pose,
            dropout: 0.0,
            poses_only: false,
            summarizer_pos: false,
            aux_geodesic: false,
            aux_scan: false,
            rope_values: false,
        }
    }

    /// The same architecture scaled for two CPU cores: d = 144, 4 + 2 blocks, 3 heads of 48
    /// (n = 8), the project's 32-dimensional encoder tokens.
    pub fn cpu() -> Self {
        Self {
            name: "cpu".into(),
            d_token: 32,
            d_model: 144,
            heads: 3,
            l_map: 4,
            l_read: 2,
            ffn_mult: 4,
            summarizer_heads: 3,
            d_action: 32,
            horizon: 8,
            execute: 4,
            rope: PoseRopeConfig::paper(8),
            positional: Positional::Pose,
            dropout: 0.0,
            poses_only: false,
            summarizer_pos: false,
            aux_geodesic: false,
            aux_scan: false,
            rope_values: false,
        }
    }

    /// `cpu` plus positional embeddings and 6 heads in the summarizer's pooling and the
    /// training-only geodesic heads (session 2's experiment: 7.2% SR against `cpu`'s 10.2%,
    /// see the model card).
    pub fn cpu_aux() -> Self {
        Self { name: "cpu-aux".into(), summarizer_heads: 6, summarizer_pos: true, aux_geodesic: true, ..Self::cpu() }
    }

    /// `cpu` with the paper's head structure restored as far as d = 144 allows: 6 heads of 24
    /// (n = 4 planes per pose component) instead of 3 of 48, 3 read-out blocks instead of 2,
    /// and positional embeddings in a 6-head summarizer. Pose RoPE carries relative pose only
    /// through attention weights, never through values, so each head is one spatial filter
    /// (for example "keyframes to my left facing like me"); three were too few to read
    /// directions from the context.
    pub fn cpu_wide() -> Self {
        Self {
            name: "cpu-wide".into(),
            heads: 6,
            l_read: 3,
            summarizer_heads: 6,
            summarizer_pos: true,
            rope: PoseRopeConfig::paper(4),
            ..Self::cpu()
        }
    }

    /// `cpu-wide` plus the training-only scan head (see [`PlannerConfig::aux_scan`]).
    pub fn cpu_scan() -> Self {
        Self { name: "cpu-scan".into(), aux_scan: true, ..Self::cpu_wide() }
    }

    /// `cpu-scan` with pose RoPE applied to values as well: a token's read-out arrives
    /// expressed relative to the reader's pose, so a query can tell where, in its own frame,
    /// what a keyframe saw lies (see the model card for why and what it measured).
    pub fn cpu_rv() -> Self {
        Self { name: "cpu-rv".into(), rope_values: true, ..Self::cpu_scan() }
    }

    pub const NAMES: [&'static str; 6] = ["paper", "cpu", "cpu-aux", "cpu-wide", "cpu-scan", "cpu-rv"];

    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "cpu" => Some(Self::cpu()),
            "cpu-aux" => Some(Self::cpu_aux()),
            "cpu-wide" => Some(Self::cpu_wide()),
            "cpu-scan" => Some(Self::cpu_scan()),
            "cpu-rv" => Some(Self::cpu_rv()),
            _ => None,
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.d_model % self.heads != 0 {
            return Err(format!("d_model {} is not a multiple of heads {}", self.d_model, self.heads));
        }
        if self.d_model / self.heads != self.rope.head_dim() {
            return Err(format!("head dim {} must equal 6n = {}", self.d_model / self.heads, self.rope.head_dim()));
        }
        if self.d_model % self.summarizer_heads != 0 {
            return Err("d_model must be a multiple of summarizer_heads".into());
        }
        if self.execute == 0 || self.execute > self.horizon {
            return Err(format!("execute h = {} must be in 1..=H = {}", self.execute, self.horizon));
        }
        Ok(())
    }
}

/// A batch of spatial contexts, B contexts of up to N keyframes (padded).
#[derive(Clone, Debug)]
pub struct ContextInput {
    /// Patch tokens `[B * N, T, d_token]`; padded keyframes are zeros.
    pub tokens: Tensor<3>,
    /// Keyframe camera poses `[B, N, 3]` (x, y, psi).
    pub poses: Tensor<3>,
    /// Exploration-order index of each keyframe `[B, N]` (VNT-TA only).
    pub order: Tensor<2>,
    /// `[B, N]`, true for padding.
    pub pad: Tensor<2, Bool>,
    /// Goal positions `[B, 2]`.
    pub goal: Tensor<2>,
}

/// Targets of [`VntPa::aux_loss`], already divided by 10 m.
#[derive(Clone, Debug)]
pub struct AuxTargets {
    pub map: Tensor<2>,
    pub map_weight: Tensor<2>,
    pub query: Tensor<2>,
    pub query_weight: Tensor<2>,
    /// Scan distances / [`SCAN_RANGE_M`], `[B, Q, SCAN_RAYS]`, and their weights `[B, Q]`.
    pub scan: Tensor<3>,
    pub scan_weight: Tensor<2>,
}

/// The goal-aware context, reusable for every query of the same (context, goal).
#[derive(Clone, Debug)]
pub struct GoalContext {
    pub memory: Tensor<3>,
    pub rotation: Option<Rotation>,
    pub pad: Tensor<2, Bool>,
}

/// Queries against B goal-aware contexts, Q per context.
#[derive(Clone, Debug)]
pub struct QueryInput {
    /// Robot poses `[B, Q, 3]`.
    pub robot: Tensor<3>,
    /// `(|dp| / 5 m, cos a, sin a)` of the goal in the robot frame, `[B, Q, 3]`.
    pub features: Tensor<3>,
}

/// Query features of a goal seen from a robot pose.
pub fn query_features(robot: [f64; 3], goal: [f64; 2]) -> [f32; 3] {
    let (dx, dy) = (goal[0] - robot[0], goal[1] - robot[1]);
    let (c, s) = (robot[2].cos(), robot[2].sin());
    let (lx, ly) = (c * dx + s * dy, -s * dx + c * dy);
    let d = (lx * lx + ly * ly).sqrt();
    let a = ly.atan2(lx);
    [(d / 5.0) as f32, a.cos() as f32, a.sin() as f32]
}

#[derive(Module, Debug)]
pub struct VntPa {
    // Summarizer.
    pub pool_query: Param<Tensor<2>>,
    pub pool_wk: Param<Tensor<2>>,
    pub pool_wv: Param<Tensor<2>>,
    pub pool_bv: Param<Tensor<1>>,
    pub pool_out: Linear,
    /// `[T, d_token]`, present when `summarizer_pos`.
    pub pool_pos: Option<Param<Tensor<2>>>,
    // Goal-aware context.
    pub goal_token: Param<Tensor<1>>,
    pub map_blocks: Vec<SelfBlock>,
    // Read-out.
    pub query_in: Linear,
    pub query_hidden: Linear,
    pub read_blocks: Vec<CrossBlock>,
    /// Final norm of the pre-norm residual stream before the decoder.
    pub read_norm: LayerNorm,
    // Pose as a feature (VNT-PF only).
    pub pose_feature: Option<Linear>,
    // Decoder.
    pub action_embed: Embedding,
    pub gru: GruCell,
    pub head: Linear,
    // Auxiliary geodesic heads (training only).
    pub aux_map: Option<Linear>,
    pub aux_query: Option<Linear>,
    pub aux_scan: Option<Linear>,
    #[module(skip)]
    pub config: PlannerConfig,
}

impl VntPa {
    pub fn new(config: &PlannerConfig, dev: &Device) -> Self {
        let d = config.d_model;
        let hs = config.summarizer_heads;
        let std_tok = 1.0 / (config.d_token as f64).sqrt();
        let ffn = d * config.ffn_mult;
        Self {
            pool_query: Initializer::Normal { mean: 0.0, std: 1.0 }.init([hs, d / hs], dev),
            pool_wk: Initializer::Normal { mean: 0.0, std: std_tok }.init([config.d_token, d], dev),
            pool_wv: Initializer::Normal { mean: 0.0, std: std_tok }.init([config.d_token, d], dev),
            pool_bv: Initializer::Zeros.init([d], dev),
            pool_out: LinearConfig::new(d, d).init(dev),
            pool_pos: config
                .summarizer_pos
                .then(|| Initializer::Normal { mean: 0.0, std: 0.02 }.init([crate::encoder::GRID * crate::encoder::GRID, config.d_token], dev)),
            goal_token: Initializer::Normal { mean: 0.0, std: 1.0 }.init([d], dev),
            map_blocks: (0..config.l_map).map(|_| SelfBlock::new(d, config.heads, ffn, config.dropout, dev)).collect(),
            query_in: LinearConfig::new(3, d).init(dev),
            query_hidden: LinearConfig::new(d, d).init(dev),
            read_blocks: (0..config.l_read).map(|_| CrossBlock::new(d, config.heads, ffn, config.dropout, dev)).collect(),
            read_norm: LayerNormConfig::new(d).init(dev),
            pose_feature: (config.positional == Positional::Feature).then(|| LinearConfig::new(4, d).init(dev)),
            action_embed: EmbeddingConfig::new(N_ACTIONS + 1, config.d_action).init(dev),
            gru: GruCell::new(config.d_action, d, dev),
            head: LinearConfig::new(d, N_ACTIONS).init(dev),
            aux_map: config.aux_geodesic.then(|| LinearConfig::new(d, 1).init(dev)),
            aux_query: config.aux_geodesic.then(|| LinearConfig::new(d, 1).init(dev)),
            aux_scan: config.aux_scan.then(|| LinearConfig::new(d, SCAN_RAYS).init(dev)),
            config: config.clone(),
        }
    }

    /// Attention pooling with a learned query. Because the query is a constant, the key
    /// projection folds into one vector per head and the value projection can be applied
    /// after pooling: the same result as projecting every token, at a fraction of the cost
    /// (the encoder tokens are most of the planner's input).
    pub fn summarize(&self, tokens: Tensor<3>) -> Tensor<2> {
        self.summarize_with_attention(tokens).0
    }

    /// The summary and the pooling weights `[B * N, T, heads]` (Sec. IV-F's visualization).
    pub fn summarize_with_attention(&self, tokens: Tensor<3>) -> (Tensor<2>, Tensor<3>) {
        let [bn, t, de] = tokens.dims();
        let d = self.config.d_model;
        let hs = self.config.summarizer_heads;
        let dhs = d / hs;
        let tokens = match &self.pool_pos {
            Some(pos) => tokens + pos.val().unsqueeze_dim::<3>(0),
            None => tokens,
        };
        let u = (self.pool_wk.val().reshape([de, hs, dhs]) * self.pool_query.val().reshape([1, hs, dhs]))
            .sum_dim(2)
            .reshape([de, hs])
            .mul_scalar(1.0 / (dhs as f64).sqrt());
        let logits = tokens.clone().reshape([bn * t, de]).matmul(u).reshape([bn, t, hs]);
        let attn = softmax(logits, 1);
        let pooled = attn.clone().swap_dims(1, 2).matmul(tokens); // [bn, hs, de]
        let wv = self.pool_wv.val().reshape([de, hs, dhs]).permute([1, 0, 2]); // [hs, de, dhs]
        let vals = pooled.swap_dims(0, 1).matmul(wv).swap_dims(0, 1).reshape([bn, d]) + self.pool_bv.val().unsqueeze_dim::<2>(0);
        (self.pool_out.forward(gelu(vals)), attn)
    }

    fn pose_feat(&self, x: Tensor<3>, y: Tensor<3>, heading: Option<Tensor<3>>) -> Option<Tensor<3>> {
        let lin = self.pose_feature.as_ref()?;
        let dev = x.device();
        let [b, l, _] = x.dims();
        let (c, s) = match heading {
            Some(h) => (h.clone().cos(), h.sin()),
            None => (Tensor::zeros([b, l, 1], &dev), Tensor::zeros([b, l, 1], &dev)),
        };
        Some(lin.forward(Tensor::cat(vec![x.mul_scalar(0.1), y.mul_scalar(0.1), c, s], 2)))
    }

    fn value_mode(&self, r: Rotation) -> Rotation {
        if self.config.rope_values { r } else { r.keys_only() }
    }

    /// Steps 1-2: the goal-aware context.
    pub fn goal_context(&self, ctx: &ContextInput) -> GoalContext {
        let [b, n, _] = ctx.poses.dims();
        let d = self.config.d_model;
        let dev = ctx.poses.device();
        let mut e = self.summarize(ctx.tokens.clone()).reshape([b, n, d]);
        if self.config.poses_only {
            e = e.zeros_like();
        }
        let mut goal_tok = self.goal_token.val().reshape([1, 1, d]).expand([b, 1, d]);
        if self.pose_feature.is_some() {
            let p = &ctx.poses;
            if let Some(f) = self.pose_feat(p.clone().narrow(2, 0, 1), p.clone().narrow(2, 1, 1), Some(p.clone().narrow(2, 2, 1))) {
                e = e + f;
            }
            let g = ctx.goal.clone().reshape([b, 1, 2]);
            if let Some(f) = self.pose_feat(g.clone().narrow(2, 0, 1), g.narrow(2, 1, 1), None) {
                goal_tok = goal_tok + f;
            }
        }
        let x = Tensor::cat(vec![goal_tok, e], 1);
        let pad = Tensor::cat(vec![Tensor::<2, Bool>::from_data(TensorData::new(vec![false; b], [b, 1]), &dev), ctx.pad.clone()], 1);
        let rotation = match self.config.positional {
            Positional::Pose => {
                let goal3 = Tensor::cat(vec![ctx.goal.clone(), Tensor::zeros([b, 1], &dev)], 1).reshape([b, 1, 3]);
                let poses = Tensor::cat(vec![goal3, ctx.poses.clone()], 1);
                let has_heading = Tensor::cat(vec![Tensor::zeros([b, 1], &dev), Tensor::ones([b, n], &dev)], 1);
                Some(self.value_mode(Rotation::pose(&self.config.rope, poses, has_heading)))
            }
            Positional::Temporal => {
                // The goal sits before the first keyframe.
                let order = Tensor::cat(vec![Tensor::zeros([b, 1], &dev).sub_scalar(1.0), ctx.order.clone()], 1);
                Some(self.value_mode(Rotation::temporal(3 * self.config.rope.n, 100.0, order)))
            }
            Positional::Feature => None,
        };
        let mut memory = x;
        for blk in &self.map_blocks {
            memory = blk.forward(memory, rotation.as_ref(), Some(&pad));
        }
        GoalContext { memory, rotation, pad }
    }

    /// Step 3: the query read-out, `[B, Q, d]`.
    pub fn read(&self, gc: &GoalContext, q: &QueryInput) -> Tensor<3> {
        let [b, nq, _] = q.robot.dims();
        let dev = q.robot.device();
        let mut z = self.query_hidden.forward(gelu(self.query_in.forward(q.features.clone())));
        let rq = match self.config.positional {
            Positional::Pose => Some(self.value_mode(Rotation::pose(&self.config.rope, q.robot.clone(), Tensor::ones([b, nq], &dev)))),
            // The query comes after the whole exploration in time.
            Positional::Temporal => {
                let n = gc.memory.dims()[1] as f64;
                Some(self.value_mode(Rotation::temporal(3 * self.config.rope.n, 100.0, Tensor::ones([b, nq], &dev).mul_scalar(n))))
            }
            Positional::Feature => {
                let r = &q.robot;
                if let Some(f) = self.pose_feat(r.clone().narrow(2, 0, 1), r.clone().narrow(2, 1, 1), Some(r.clone().narrow(2, 2, 1))) {
                    z = z + f;
                }
                None
            }
        };
        for blk in &self.read_blocks {
            z = blk.forward(z, gc.memory.clone(), rq.as_ref(), gc.rotation.as_ref(), Some(&gc.pad));
        }
        self.read_norm.forward(z)
    }

    /// Step 4, teacher-forced: logits `[N, H, 4]` for expert actions `[N, H]`.
    pub fn decode_teacher(&self, z: Tensor<2>, actions: Tensor<2, Int>) -> Tensor<3> {
        let [nz, h] = actions.dims();
        let dev = z.device();
        let start = Tensor::<2, Int>::full([nz, 1], START_TOKEN, &dev);
        let prev = Tensor::cat(vec![start, actions.narrow(1, 0, h - 1)], 1);
        let emb = self.action_embed.forward(prev); // [N, H, da]
        let mut state = z;
        let mut logits = Vec::with_capacity(h);
        for l in 0..h {
            let x = emb.clone().narrow(1, l, 1).squeeze_dim::<2>(1);
            state = self.gru.forward(x, state);
            logits.push(self.head.forward(state.clone()).unsqueeze_dim::<3>(1));
        }
        Tensor::cat(logits, 1)
    }

    /// Step 4 at run time: greedy decoding, each step conditioned on the chosen actions.
    /// Returns `[N, H]` action indices.
    pub fn decode_greedy(&self, z: Tensor<2>) -> Vec<Vec<usize>> {
        let nz = z.dims()[0];
        let dev = z.device();
        let mut prev = Tensor::<2, Int>::full([nz, 1], START_TOKEN, &dev);
        let mut state = z;
        let mut out = vec![Vec::with_capacity(self.config.horizon); nz];
        for _ in 0..self.config.horizon {
            let x = self.action_embed.forward(prev).squeeze_dim::<2>(1);
            state = self.gru.forward(x, state);
            let a = self.head.forward(state.clone()).argmax(1); // [N, 1]
            let vals: Vec<i64> = a.clone().into_data().convert::<i64>().try_to_vec::<i64>().unwrap_or_default();
            for (o, v) in out.iter_mut().zip(vals) {
                o.push(v as usize);
            }
            prev = a;
        }
        out
    }

    /// Eq. 6: mean cross-entropy over the H expert actions. `actions` is `[B * Q, H]`.
    pub fn loss(&self, ctx: &ContextInput, q: &QueryInput, actions: Tensor<2, Int>) -> Tensor<1> {
        let gc = self.goal_context(ctx);
        let z = self.read(&gc, q);
        let [b, nq, d] = z.dims();
        let logits = self.decode_teacher(z.reshape([b * nq, d]), actions.clone());
        let [n, h, _] = logits.dims();
        let logp = log_softmax(logits, 2);
        let picked = logp.gather(2, actions.reshape([n, h, 1]));
        picked.mean().neg()
    }

    /// The auxiliary losses (training only), summed; `None` without aux heads. Geodesic:
    /// mean squared error of `geodesic / 10 m` predicted from every context token (weights 0
    /// for padding and unreachable keyframes) and from every query read-out. Scan: mean
    /// squared error of the query's free distances / 3 m along the scan rays.
    pub fn aux_loss(&self, gc: &GoalContext, z: &Tensor<3>, aux: &AuxTargets) -> Option<Tensor<1>> {
        let mut terms = vec![];
        if let (Some(am), Some(aq)) = (self.aux_map.as_ref(), self.aux_query.as_ref()) {
            let [b, n1, _] = gc.memory.dims();
            let pm = am.forward(gc.memory.clone()).reshape([b, n1]).narrow(1, 1, n1 - 1);
            terms.push(((pm - aux.map.clone()).square() * aux.map_weight.clone()).sum() / aux.map_weight.clone().sum().clamp_min(1.0));
            let [bq, nq, _] = z.dims();
            let pq = aq.forward(z.clone()).reshape([bq, nq]);
            terms.push(((pq - aux.query.clone()).square() * aux.query_weight.clone()).sum() / aux.query_weight.clone().sum().clamp_min(1.0));
        }
        if let Some(sc) = self.aux_scan.as_ref() {
            let [bq, nq, _] = z.dims();
            let ps = sc.forward(z.clone());
            let w = aux.scan_weight.clone().reshape([bq, nq, 1]);
            let se = ((ps - aux.scan.clone()).square() * w).sum();
            terms.push(se / aux.scan_weight.clone().sum().mul_scalar(SCAN_RAYS as f64).clamp_min(1.0));
        }
        terms.into_iter().reduce(|a, b| a + b)
    }

    /// Per-action accuracy of the teacher-forced predictions (for logging).
    pub fn accuracy(&self, logits: Tensor<3>, actions: Tensor<2, Int>) -> f32 {
        let [n, h, _] = logits.dims();
        let pred = logits.argmax(2).reshape([n, h]);
        pred.equal(actions).float().mean().into_scalar::<f32>()
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{path}: {msg}")]
    Config { path: String, msg: String },
    #[error("weights {path}: {msg}")]
    Weights { path: String, msg: String },
}

/// The config a weights file was trained with: `NAME.json` next to `NAME.bpk` (shipped
/// weights) or `state.json` in a training run directory (`model.bpk`); its `planner` field.
pub fn config_for_weights(weights: &std::path::Path) -> Result<PlannerConfig, LoadError> {
    let sidecar = weights.with_extension("json");
    let path = if sidecar.exists() { sidecar } else { weights.with_file_name("state.json") };
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(&path).map_err(|e| LoadError::Config { path: shown.clone(), msg: format!("cannot read the config of {}: {e}", weights.display()) })?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| LoadError::Config { path: shown.clone(), msg: e.to_string() })?;
    let planner = v.get("planner").ok_or_else(|| LoadError::Config { path: shown.clone(), msg: "no `planner` field".into() })?;
    let cfg: PlannerConfig = serde_json::from_value(planner.clone()).map_err(|e| LoadError::Config { path: shown.clone(), msg: format!("field `planner`: {e}") })?;
    cfg.validate().map_err(|msg| LoadError::Config { path: shown, msg: format!("field `planner`: {msg}") })?;
    Ok(cfg)
}

impl VntPa {
    /// Loads weights with the config they were trained with (see [`config_for_weights`]).
    pub fn load(weights: &std::path::Path, dev: &Device) -> Result<Self, LoadError> {
        use burn::module::Module;
        let cfg = config_for_weights(weights)?;
        VntPa::new(&cfg, dev)
            .try_load_file(weights)
            .map_err(|e| LoadError::Weights { path: weights.display().to_string(), msg: format!("{e:?}") })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Module;

    #[test]
    fn configs_validate_and_paper_parameter_count_is_close_to_74m() {
        for name in PlannerConfig::NAMES {
            PlannerConfig::by_name(name).expect(name).validate().expect(name);
        }
        PlannerConfig::paper().validate().expect("paper");
        let dev = crate::cpu_device();
        let m = VntPa::new(&PlannerConfig::paper(), &dev);
        let n = m.num_params();
        // The paper reports 74.3 M trainable parameters; the model card explains ours.
        eprintln!("paper config: {n} parameters");
        assert!((70_000_000..80_000_000).contains(&n), "paper config has {n} parameters");
    }
}
