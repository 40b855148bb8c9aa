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
//! The same network with another positional scheme gives the paper's baselines VNT-TA
//! (temporal RoPE over the exploration order) and VNT-PF (no positional embedding); with
//! another [`Arch`] between the shared summarizer and decoder it gives the Causal
//! Transformer, the LSTM and the SRU. Every baseline takes the keyframe poses and the goal
//! position as input features, as the paper's do.

use crate::config::{Arch, PlannerConfig, PoseEncoding, Positional, N_ACTIONS, RNN_LAYERS, SCAN_RAYS, START_TOKEN};
use crate::layers::{CrossBlock, GruCell, LstmCell, MlpBlock, SelfBlock};
use crate::rope::{PoseRopeConfig, Rotation};
use burn::module::Param;
use burn::nn::{Embedding, EmbeddingConfig, Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{gelu, log_softmax, softmax};
use burn::tensor::IndexingUpdateOp;

/// [`PoseEncoding::Fourier`]'s inputs, `[B, L, 6n]`, for positions `x`, `y` and headings
/// `[B, L, 1]`: cos and sin of omega_m x, of omega_m y and of m psi (zero without a heading).
pub fn fourier_pose_features(rope: &PoseRopeConfig, x: Tensor<3>, y: Tensor<3>, heading: Option<Tensor<3>>) -> Tensor<3> {
    let dev = x.device();
    let [b, l, _] = x.dims();
    let n = rope.n;
    let at =
        |v: Tensor<3>, freqs: Vec<f32>| v.expand([b, l, n]) * Tensor::<1>::from_data(TensorData::new(freqs, [n]), &dev).reshape([1, 1, n]).expand([b, l, n]);
    let omega: Vec<f32> = rope.position_freqs().iter().map(|&w| w as f32).collect();
    let (ax, ay) = (at(x, omega.clone()), at(y, omega));
    // The goal has no heading: its heading features are zero, as its RoPE heading planes are.
    let (hc, hs) = match heading {
        Some(h) => {
            let ah = at(h, (1..=n).map(|m| m as f32).collect());
            (ah.clone().cos(), ah.sin())
        }
        None => (Tensor::zeros([b, l, n], &dev), Tensor::zeros([b, l, n], &dev)),
    };
    Tensor::cat(vec![ax.clone().cos(), ax.sin(), ay.clone().cos(), ay.sin(), hc, hs], 2)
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

/// The auxiliary losses of [`VntPa::aux_terms`]; `None` where the planner lacks the head.
#[derive(Clone, Debug)]
pub struct AuxTerms {
    pub map: Option<Tensor<1>>,
    pub query: Option<Tensor<1>>,
    pub scan: Option<Tensor<1>>,
}

/// The goal-aware context, reusable for every query of the same (context, goal).
#[derive(Clone, Debug)]
pub struct GoalContext {
    pub memory: Tensor<3>,
    pub rotation: Option<Rotation>,
    pub pad: Tensor<2, Bool>,
    /// [`Arch::Causal`]: every block's normalized input over the prefix, which the query
    /// reads layer by layer, and the query's temporal position `[B, 1]`.
    pub layers: Vec<Tensor<3>>,
    pub query_pos: Option<Tensor<2>>,
    /// Each read-out block's rotated keys and values of `memory` ([`VntPa::with_read_cache`]);
    /// empty until cached. They depend on the context only, so a planner that reads one goal
    /// context from many robot poses computes them once.
    pub read_kv: Vec<(Tensor<4>, Tensor<4>)>,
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
    // Pose as a feature (every baseline).
    pub pose_feature: Option<Linear>,
    // The recurrent baselines: the cells, their state's projection to d, the read-out.
    pub rnn: Vec<LstmCell>,
    pub rnn_out: Option<Linear>,
    pub rnn_read: Vec<MlpBlock>,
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
        let recurrent = config.arch.recurrent();
        let (n_map, n_read) = match config.arch {
            Arch::Vnt => (config.l_map, config.l_read),
            Arch::Causal => (config.l_map + config.l_read, 0),
            Arch::Lstm | Arch::Sru => (0, 0),
        };
        let hr = config.rnn_hidden();
        let mut m = Self {
            pool_query: Initializer::Normal { mean: 0.0, std: 1.0 }.init([hs, d / hs], dev),
            pool_wk: Initializer::Normal { mean: 0.0, std: std_tok }.init([config.d_token, d], dev),
            pool_wv: Initializer::Normal { mean: 0.0, std: std_tok }.init([config.d_token, d], dev),
            pool_bv: Initializer::Zeros.init([d], dev),
            pool_out: LinearConfig::new(d, d).init(dev),
            pool_pos: config
                .summarizer_pos
                .then(|| Initializer::Normal { mean: 0.0, std: 0.02 }.init([crate::encoder::GRID * crate::encoder::GRID, config.d_token], dev)),
            goal_token: Initializer::Normal { mean: 0.0, std: 1.0 }.init([d], dev),
            map_blocks: (0..n_map).map(|_| SelfBlock::new(d, config.heads, ffn, config.dropout, dev)).collect(),
            query_in: LinearConfig::new(3, d).init(dev),
            query_hidden: LinearConfig::new(d, d).init(dev),
            read_blocks: (0..n_read).map(|_| CrossBlock::new(d, config.heads, ffn, config.dropout, dev)).collect(),
            read_norm: LayerNormConfig::new(d).init(dev),
            pose_feature: config.pose_as_feature().then(|| LinearConfig::new(config.pose_feature_inputs(), d).init(dev)),
            rnn: if recurrent {
                (0..RNN_LAYERS).map(|l| LstmCell::new(if l == 0 { d } else { hr }, hr, config.arch == Arch::Sru, dev)).collect()
            } else {
                vec![]
            },
            rnn_out: recurrent.then(|| LinearConfig::new(hr, d).init(dev)),
            rnn_read: if recurrent { (0..config.l_read).map(|_| MlpBlock::new(d, ffn, config.dropout, dev)).collect() } else { vec![] },
            action_embed: EmbeddingConfig::new(N_ACTIONS + 1, config.d_action).init(dev),
            gru: GruCell::new(config.d_action, d, dev),
            head: LinearConfig::new(d, N_ACTIONS).init(dev),
            aux_map: config.aux_geodesic.then(|| LinearConfig::new(d, 1).init(dev)),
            aux_query: config.aux_geodesic.then(|| LinearConfig::new(d, 1).init(dev)),
            aux_scan: config.aux_scan.then(|| LinearConfig::new(d, SCAN_RAYS).init(dev)),
            config: config.clone(),
        };
        if config.poses_only {
            m.init_summarizer();
            m = m.freeze_summarizer();
        }
        m
    }

    /// Poses only trains everything but the summarizer, which no backward reaches. A tracked
    /// weight that no backward reaches leaks: every fork of a training replica moves it to the
    /// device through a tracked op, recorded in a graph autodiff keeps while the weight lives
    /// (the optimizer never replaces it), and Burn walks every recorded node after each
    /// backward, so steps slow as training goes (the model card has the figures). Untracked,
    /// the weights are read as plain values; the optimizer never updated them anyway, so
    /// training is unchanged.
    fn freeze_summarizer(mut self) -> Self {
        self.pool_query = self.pool_query.set_require_grad(false);
        self.pool_wk = self.pool_wk.set_require_grad(false);
        self.pool_wv = self.pool_wv.set_require_grad(false);
        self.pool_bv = self.pool_bv.set_require_grad(false);
        self.pool_out = self.pool_out.no_grad();
        self.pool_pos = self.pool_pos.map(|p| p.set_require_grad(false));
        self
    }

    /// Burn draws a parameter's initial values when it is first used. Poses only never runs
    /// the summarizer, so its weights would be drawn last and every other weight's draw would
    /// move: drawing them first, in the order the summarizer uses them, keeps the
    /// initialization that earlier poses-only runs trained with.
    fn init_summarizer(&self) {
        if let Some(p) = &self.pool_pos {
            let _ = p.val();
        }
        let _ = (self.pool_wk.val(), self.pool_query.val(), self.pool_wv.val(), self.pool_bv.val(), self.pool_out.weight.val());
        if let Some(b) = &self.pool_out.bias {
            let _ = b.val();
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
        // Read first: Burn draws a weight at its first use, and runs drew the positions first.
        let pos = self.pool_pos.as_ref().map(|p| p.val());
        let u = (self.pool_wk.val().reshape([de, hs, dhs]) * self.pool_query.val().reshape([1, hs, dhs]))
            .sum_dim(2)
            .reshape([de, hs])
            .mul_scalar(1.0 / (dhs as f64).sqrt());
        let mut logits = tokens.clone().reshape([bn * t, de]).matmul(u.clone()).reshape([bn, t, hs]);
        // The positional embeddings are shared by every frame, so they enter the logits and
        // the pooled tokens through two products of their own: the tokens, most of the
        // planner's input, are never added to (nor is a gradient of their size kept).
        if let Some(p) = &pos {
            logits = logits + p.clone().matmul(u).unsqueeze_dim::<3>(0);
        }
        let attn = softmax(logits, 1);
        let attn_t = attn.clone().swap_dims(1, 2); // [bn, hs, t]
        let mut pooled = attn_t.clone().matmul(tokens); // [bn, hs, de]
        if let Some(p) = pos {
            pooled = pooled + attn_t.reshape([bn * hs, t]).matmul(p).reshape([bn, hs, de]);
        }
        let wv = self.pool_wv.val().reshape([de, hs, dhs]).permute([1, 0, 2]); // [hs, de, dhs]
        let vals = pooled.swap_dims(0, 1).matmul(wv).swap_dims(0, 1).reshape([bn, d]) + self.pool_bv.val().unsqueeze_dim::<2>(0);
        (self.pool_out.forward(gelu(vals)), attn)
    }

    fn pose_feat(&self, x: Tensor<3>, y: Tensor<3>, heading: Option<Tensor<3>>) -> Option<Tensor<3>> {
        let lin = self.pose_feature.as_ref()?;
        let dev = x.device();
        let [b, l, _] = x.dims();
        if self.config.pose_encoding == PoseEncoding::Linear {
            let (c, s) = match heading {
                Some(h) => (h.clone().cos(), h.sin()),
                None => (Tensor::zeros([b, l, 1], &dev), Tensor::zeros([b, l, 1], &dev)),
            };
            return Some(lin.forward(Tensor::cat(vec![x.mul_scalar(0.1), y.mul_scalar(0.1), c, s], 2)));
        }
        Some(lin.forward(fourier_pose_features(&self.config.rope, x, y, heading)))
    }

    /// [`VntPa::pose_feat`] of `[B, L, 3]` poses (x, y, heading).
    fn pose_feat3(&self, p: &Tensor<3>) -> Option<Tensor<3>> {
        self.pose_feat(p.clone().narrow(2, 0, 1), p.clone().narrow(2, 1, 1), Some(p.clone().narrow(2, 2, 1)))
    }

    fn value_mode(&self, r: Rotation) -> Rotation {
        if self.config.rope_values {
            r
        } else {
            r.keys_only()
        }
    }

    /// Steps 1-2: the goal-aware context.
    pub fn goal_context(&self, ctx: &ContextInput) -> GoalContext {
        let e = self.summarize_context(ctx);
        self.goal_context_from(e, ctx)
    }

    /// The keyframe summaries `[B, N, d]` of a context. Only the real keyframes are
    /// summarized: a training batch pads every context to its longest, and the summarizer
    /// reads all 256 tokens of every frame, so padding would cost as much as a keyframe.
    /// Padded rows come out zero; every later stage masks them.
    pub fn summarize_context(&self, ctx: &ContextInput) -> Tensor<3> {
        let [b, n, _] = ctx.poses.dims();
        let d = self.config.d_model;
        if self.config.poses_only {
            // Every e_i is zero, so the summarizer is not run. Run and thrown away, it left
            // autodiff a graph per step that no backward ever reached, and Burn sweeps every
            // graph it holds after each backward, so poses-only steps slowed as training went.
            return Tensor::zeros([b, n, d], &ctx.poses.device());
        }
        let pad: Vec<bool> = ctx.pad.clone().into_data().try_into_vec::<bool>().unwrap_or_default();
        let real: Vec<i64> = pad.iter().enumerate().filter(|(_, &p)| !p).map(|(k, _)| k as i64).collect();
        if pad.len() != b * n || real.len() == b * n || real.is_empty() {
            return self.summarize(ctx.tokens.clone()).reshape([b, n, d]);
        }
        let dev = ctx.poses.device();
        let count = real.len();
        let idx = Tensor::<1, Int>::from_data(TensorData::new(real, [count]), &dev);
        let summaries = self.summarize(ctx.tokens.clone().select(0, idx.clone()));
        Tensor::<2>::zeros([b * n, d], &dev).select_assign(0, idx, summaries, IndexingUpdateOp::Add).reshape([b, n, d])
    }

    /// [`VntPa::goal_context`] from the keyframe summaries `e` `[B, N, d]`; of `ctx` only
    /// the poses, order, padding and goal are read (the tokens are already summarized).
    pub(crate) fn goal_context_from(&self, e: Tensor<3>, ctx: &ContextInput) -> GoalContext {
        let [b, n, _] = ctx.poses.dims();
        let d = self.config.d_model;
        let dev = ctx.poses.device();
        // Poses only: `e` is zero already (`summarize_context`).
        let mut e = e;
        let mut goal_tok = self.goal_token.val().reshape([1, 1, d]).expand([b, 1, d]);
        if self.pose_feature.is_some() {
            if let Some(f) = self.pose_feat3(&ctx.poses) {
                e = e + f;
            }
            let g = ctx.goal.clone().reshape([b, 1, 2]);
            if let Some(f) = self.pose_feat(g.clone().narrow(2, 0, 1), g.narrow(2, 1, 1), None) {
                goal_tok = goal_tok + f;
            }
        }
        let x = Tensor::cat(vec![goal_tok, e], 1);
        let pad = Tensor::cat(vec![Tensor::<2, Bool>::from_data(TensorData::new(vec![false; b], [b, 1]), &dev), ctx.pad.clone()], 1);
        match self.config.arch {
            Arch::Vnt => {}
            Arch::Causal => return self.causal_context(x, pad, &ctx.order),
            Arch::Lstm | Arch::Sru => return self.recurrent_context(x, pad),
        }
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
        GoalContext { memory, rotation, pad, layers: vec![], query_pos: None, read_kv: vec![] }
    }

    /// The Causal Transformer's prefix: goal at time 0, keyframe `j` of the exploration at
    /// time `j + 1`, each attending to itself and what came before.
    fn causal_context(&self, x: Tensor<3>, pad: Tensor<2, Bool>, order: &Tensor<2>) -> GoalContext {
        let [b, _, _] = x.dims();
        let dev = x.device();
        let t = Tensor::cat(vec![Tensor::zeros([b, 1], &dev), order.clone().add_scalar(1.0)], 1);
        let rotation = Some(self.value_mode(Rotation::temporal(3 * self.config.rope.n, 100.0, t)));
        let mut memory = x;
        let mut layers = Vec::with_capacity(self.map_blocks.len());
        for blk in &self.map_blocks {
            let (next, h) = blk.forward_causal(memory, rotation.as_ref(), Some(&pad), true);
            memory = next;
            layers.push(h);
        }
        // The query comes right after the last real token.
        let query_pos = pad.clone().bool_not().float().sum_dim(1);
        GoalContext { memory, rotation, pad, layers, query_pos: Some(query_pos), read_kv: vec![] }
    }

    /// The recurrent baselines' state after goal and keyframes, as one `[B, 1, d]` token.
    fn recurrent_context(&self, x: Tensor<3>, pad: Tensor<2, Bool>) -> GoalContext {
        let [b, l, _] = x.dims();
        let dev = x.device();
        let valid = pad.bool_not().float();
        let mut seq = x;
        for cell in &self.rnn {
            seq = cell.forward_seq(seq, valid.clone());
        }
        let hr = seq.dims()[2];
        let last = seq.narrow(1, l - 1, 1); // padding steps carried the last real state
        let memory = match &self.rnn_out {
            Some(out) => out.forward(last),
            None => last.reshape([b, 1, hr]),
        };
        let pad = Tensor::<2, Bool>::from_data(TensorData::new(vec![false; b], [b, 1]), &dev);
        GoalContext { memory, rotation: None, pad, layers: vec![], query_pos: None, read_kv: vec![] }
    }

    /// Step 3: the query read-out, `[B, Q, d]`.
    pub fn read(&self, gc: &GoalContext, q: &QueryInput) -> Tensor<3> {
        let [b, nq, _] = q.robot.dims();
        let dev = q.robot.device();
        let mut z = self.query_hidden.forward(gelu(self.query_in.forward(q.features.clone())));
        // Every baseline takes the robot pose as a feature (`pose_feature` is theirs only).
        if let Some(f) = self.pose_feat3(&q.robot) {
            z = z + f;
        }
        match self.config.arch {
            Arch::Vnt => {}
            Arch::Causal => {
                let pos = gc.query_pos.clone().unwrap_or_else(|| Tensor::zeros([b, 1], &dev)).expand([b, nq]);
                let rq = self.value_mode(Rotation::temporal(3 * self.config.rope.n, 100.0, pos));
                for (blk, h) in self.map_blocks.iter().zip(&gc.layers) {
                    z = blk.forward_query(z, h.clone(), Some(&rq), gc.rotation.as_ref(), Some(&gc.pad));
                }
                return self.read_norm.forward(z);
            }
            Arch::Lstm | Arch::Sru => {
                let d = z.dims()[2];
                z = z + gc.memory.clone().expand([b, nq, d]);
                for blk in &self.rnn_read {
                    z = blk.forward(z);
                }
                return self.read_norm.forward(z);
            }
        }
        let rq = match self.config.positional {
            Positional::Pose => Some(self.value_mode(Rotation::pose(&self.config.rope, q.robot.clone(), Tensor::ones([b, nq], &dev)))),
            // The query comes after the whole exploration in time.
            Positional::Temporal => {
                let n = gc.memory.dims()[1] as f64;
                Some(self.value_mode(Rotation::temporal(3 * self.config.rope.n, 100.0, Tensor::ones([b, nq], &dev).mul_scalar(n))))
            }
            Positional::Feature => None,
        };
        if gc.read_kv.len() == self.read_blocks.len() {
            for (blk, kv) in self.read_blocks.iter().zip(&gc.read_kv) {
                z = blk.forward_kv(z, kv, rq.as_ref(), Some(&gc.pad));
            }
        } else {
            // Training reads each memory once; `forward` also keeps the q-before-kv order in
            // which a fresh model draws its weights.
            for blk in &self.read_blocks {
                z = blk.forward(z, gc.memory.clone(), rq.as_ref(), gc.rotation.as_ref(), Some(&gc.pad));
            }
        }
        self.read_norm.forward(z)
    }

    /// `gc` with every read-out block's keys and values of its memory computed
    /// ([`GoalContext::read_kv`]): [`VntPa::read`] then costs a query's own projections and
    /// attention only, the same values as without. A no-op for the baselines without
    /// read-out blocks.
    pub fn with_read_cache(&self, mut gc: GoalContext) -> GoalContext {
        if self.config.arch == Arch::Vnt && gc.read_kv.is_empty() {
            gc.read_kv = self.read_blocks.iter().map(|blk| blk.memory_kv(gc.memory.clone(), gc.rotation.as_ref())).collect();
        }
        gc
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
        let t = self.aux_terms(gc, z, aux);
        [t.map, t.query, t.scan].into_iter().flatten().reduce(|a, b| a + b)
    }

    /// The terms of [`VntPa::aux_loss`] apart, each a weighted mean over its own targets
    /// (divided by its weights' sum, at least 1): a data-parallel step rescales each term of a
    /// part of the batch by that part's share of the weights.
    pub fn aux_terms(&self, gc: &GoalContext, z: &Tensor<3>, aux: &AuxTargets) -> AuxTerms {
        let mut terms = AuxTerms { map: None, query: None, scan: None };
        // A recurrent state is one token: no per-keyframe tokens to regress from.
        if let (Some(am), Some(aq), false) = (self.aux_map.as_ref(), self.aux_query.as_ref(), self.config.arch.recurrent()) {
            let [b, n1, _] = gc.memory.dims();
            let pm = am.forward(gc.memory.clone()).reshape([b, n1]).narrow(1, 1, n1 - 1);
            terms.map = Some(((pm - aux.map.clone()).square() * aux.map_weight.clone()).sum() / aux.map_weight.clone().sum().clamp_min(1.0));
            let [bq, nq, _] = z.dims();
            let pq = aq.forward(z.clone()).reshape([bq, nq]);
            terms.query = Some(((pq - aux.query.clone()).square() * aux.query_weight.clone()).sum() / aux.query_weight.clone().sum().clamp_min(1.0));
        }
        if let Some(sc) = self.aux_scan.as_ref() {
            let [bq, nq, _] = z.dims();
            let ps = sc.forward(z.clone());
            let w = aux.scan_weight.clone().reshape([bq, nq, 1]);
            let se = ((ps - aux.scan.clone()).square() * w).sum();
            terms.scan = Some(se / aux.scan_weight.clone().sum().mul_scalar(SCAN_RAYS as f64).clamp_min(1.0));
        }
        terms
    }

    /// Per-action accuracy of the teacher-forced predictions (for logging).
    pub fn accuracy(&self, logits: Tensor<3>, actions: Tensor<2, Int>) -> f32 {
        let [n, h, _] = logits.dims();
        let pred = logits.argmax(2).reshape([n, h]);
        pred.equal(actions).float().mean().into_scalar::<f32>()
    }
}

mod load;
#[cfg(test)]
mod tests;

pub use load::{config_for_weights, sidecar_of, LoadError};
