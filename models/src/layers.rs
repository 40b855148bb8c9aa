//! Building blocks: attention with optional rotary embeddings, pre-norm transformer
//! blocks, and a GRU cell with fused gates (two matmuls a step instead of six).

use crate::rope::Rotation;
use burn::nn::{Dropout, DropoutConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{gelu, sigmoid, softmax};

/// What a padded key's score becomes: far below any real score, so its weight is exactly 0
/// after the softmax (f32 `exp` underflows long before).
pub const MASKED_SCORE: f64 = -1.0e9;

/// Multi-head attention whose queries and keys can be rotated (Burn's built-in
/// `MultiHeadAttention` has no hook between projection and scores).
#[derive(Module, Debug)]
pub struct RopeAttention {
    pub q: Linear,
    pub kv: Linear,
    pub o: Linear,
    pub dropout: Dropout,
    pub n_heads: usize,
}

impl RopeAttention {
    pub fn new(d: usize, n_heads: usize, dropout: f64, dev: &Device) -> Self {
        Self {
            q: LinearConfig::new(d, d).init(dev),
            kv: LinearConfig::new(d, 2 * d).init(dev),
            o: LinearConfig::new(d, d).init(dev),
            dropout: DropoutConfig::new(dropout).init(),
            n_heads,
        }
    }

    fn heads(&self, x: Tensor<3>) -> Tensor<4> {
        let [b, l, d] = x.dims();
        x.reshape([b, l, self.n_heads, d / self.n_heads]).swap_dims(1, 2)
    }

    /// `xq` `[B, Lq, D]` attends to `xkv` `[B, Lk, D]`. `key_mask` `[B, Lk]` is true where a
    /// key is padding. Returns `[B, Lq, D]` and, if asked, the attention weights.
    pub fn forward(&self, xq: Tensor<3>, xkv: Tensor<3>, rq: Option<&Rotation>, rk: Option<&Rotation>, key_mask: Option<&Tensor<2, Bool>>) -> Tensor<3> {
        self.forward_masked(xq, xkv, rq, rk, key_mask, false)
    }

    /// [`RopeAttention::forward`]; with `causal`, query `i` sees keys `0..=i` only (a
    /// decoder-only transformer's mask; `xq` and `xkv` are then the same sequence).
    pub fn forward_masked(
        &self,
        xq: Tensor<3>,
        xkv: Tensor<3>,
        rq: Option<&Rotation>,
        rk: Option<&Rotation>,
        key_mask: Option<&Tensor<2, Bool>>,
        causal: bool,
    ) -> Tensor<3> {
        // The query projection first: Burn draws a weight's initial values at its first use,
        // and runs trained from scratch drew `q` before `kv`.
        let q = self.heads(self.q.forward(xq));
        let (k, v) = self.keys_values(xkv, rk);
        self.attend(q, &k, &v, rq, key_mask, causal)
    }

    /// The rotated keys and values `[B, H, Lk, dh]` of `xkv`: all that attention reads of
    /// its memory, so a memory read by many queries can keep them ([`RopeAttention::forward_kv`]).
    pub fn keys_values(&self, xkv: Tensor<3>, rk: Option<&Rotation>) -> (Tensor<4>, Tensor<4>) {
        let d = xkv.dims()[2];
        let kv = self.kv.forward(xkv);
        let mut k = self.heads(kv.clone().narrow(2, 0, d));
        let mut v = self.heads(kv.narrow(2, d, d));
        if let Some(r) = rk {
            k = r.apply(k);
            v = r.apply_values(v);
        }
        (k, v)
    }

    /// [`RopeAttention::forward`] against keys and values from [`RopeAttention::keys_values`].
    pub fn forward_kv(&self, xq: Tensor<3>, k: &Tensor<4>, v: &Tensor<4>, rq: Option<&Rotation>, key_mask: Option<&Tensor<2, Bool>>) -> Tensor<3> {
        let q = self.heads(self.q.forward(xq));
        self.attend(q, k, v, rq, key_mask, false)
    }

    fn attend(&self, q: Tensor<4>, k: &Tensor<4>, v: &Tensor<4>, rq: Option<&Rotation>, key_mask: Option<&Tensor<2, Bool>>, causal: bool) -> Tensor<3> {
        let [b, _, lq, dh] = q.dims();
        let lk = k.dims()[2];
        let d = dh * self.n_heads;
        if !causal && !q.is_autodiff() {
            return self.attend_fused(q, k, v, rq, key_mask);
        }
        // The scale goes on the queries and padding enters as an additive bias broadcast over
        // heads and queries: the score matrix, the step's largest tensor, then takes one
        // product and one add, and the bias, untracked, costs the backward nothing.
        let q = q.mul_scalar(1.0 / (dh as f64).sqrt());
        let q = match rq {
            Some(r) => r.apply(q),
            None => q,
        };
        let mut s = q.matmul(k.clone().swap_dims(2, 3));
        if let Some(m) = key_mask {
            s = s + m.clone().float().mul_scalar(MASKED_SCORE).reshape([b, 1, 1, lk]);
        }
        if causal {
            // `tril_mask` is true above the diagonal: the future keys.
            let future = Tensor::<2, Bool>::tril_mask([lq, lk], 0, &s.device()).reshape([1, 1, lq, lk]).expand([b, self.n_heads, lq, lk]);
            s = s.mask_fill(future, -1.0e9);
        }
        let a = self.dropout.forward(softmax(s, 3));
        let mut ctx = a.matmul(v.clone());
        if let Some(r) = rq {
            ctx = r.unapply_values(ctx);
        }
        let ctx = ctx.swap_dims(1, 2).reshape([b, lq, d]);
        self.o.forward(ctx)
    }

    /// [`RopeAttention::attend`] without a gradient to keep (planning, evaluation): the
    /// backend's fused kernel, which never materializes the score matrix as separate ops
    /// (Burn's autodiff runs the same op as its decomposition, so training keeps the other).
    fn attend_fused(&self, q: Tensor<4>, k: &Tensor<4>, v: &Tensor<4>, rq: Option<&Rotation>, key_mask: Option<&Tensor<2, Bool>>) -> Tensor<3> {
        let [b, _, lq, dh] = q.dims();
        let lk = k.dims()[2];
        let q = match rq {
            Some(r) => r.apply(q),
            None => q,
        };
        // Expanded to the scores' shape: backends without a fused kernel mask_fill with it.
        let mask = key_mask.map(|m| m.clone().reshape([b, 1, 1, lk]).expand([b, self.n_heads, lq, lk]));
        let options = burn::tensor::ops::AttentionModuleOptions { scale: Some(1.0 / (dh as f64).sqrt()), softcap: None, is_causal: false };
        let mut ctx = burn::tensor::module::attention(q, k.clone(), v.clone(), mask, None, options);
        if let Some(r) = rq {
            ctx = r.unapply_values(ctx);
        }
        self.o.forward(ctx.swap_dims(1, 2).reshape([b, lq, dh * self.n_heads]))
    }

    /// Queries `xq` `[B, Q, D]` that each attend to a shared prefix `xkv` `[B, L, D]` and to
    /// themselves, never to each other: Q independent sequences `prefix + query_i`, the query
    /// last under a causal mask, computed with the prefix once. The query's own key sits at
    /// the query's position, so its rotation cancels in the score and in the value.
    pub fn forward_with_self(
        &self,
        xq: Tensor<3>,
        xkv: Tensor<3>,
        rq: Option<&Rotation>,
        rk: Option<&Rotation>,
        key_mask: Option<&Tensor<2, Bool>>,
    ) -> Tensor<3> {
        let [b, lq, d] = xq.dims();
        let lk = xkv.dims()[1];
        let dh = d / self.n_heads;
        let scale = 1.0 / (dh as f64).sqrt();
        let q0 = self.heads(self.q.forward(xq.clone()));
        let own = self.kv.forward(xq);
        let k_own = self.heads(own.clone().narrow(2, 0, d));
        let v_own = self.heads(own.narrow(2, d, d));
        let s_own = (q0.clone() * k_own).sum_dim(3).mul_scalar(scale); // [B, H, Q, 1]
        let kv = self.kv.forward(xkv);
        let mut k = self.heads(kv.clone().narrow(2, 0, d));
        let mut v = self.heads(kv.narrow(2, d, d));
        let q = match rq {
            Some(r) => r.apply(q0),
            None => q0,
        };
        if let Some(r) = rk {
            k = r.apply(k);
            v = r.apply_values(v);
        }
        let mut s = q.matmul(k.swap_dims(2, 3)).mul_scalar(scale);
        if let Some(m) = key_mask {
            let m4 = m.clone().reshape([b, 1, 1, lk]).expand([b, self.n_heads, lq, lk]);
            s = s.mask_fill(m4, -1.0e9);
        }
        let a = self.dropout.forward(softmax(Tensor::cat(vec![s, s_own], 3), 3));
        let mut ctx = a.clone().narrow(3, 0, lk).matmul(v);
        if let Some(r) = rq {
            ctx = r.unapply_values(ctx);
        }
        let ctx = ctx + a.narrow(3, lk, 1) * v_own;
        self.o.forward(ctx.swap_dims(1, 2).reshape([b, lq, d]))
    }
}

#[derive(Module, Debug)]
pub struct FeedForward {
    pub fc1: Linear,
    pub fc2: Linear,
    pub dropout: Dropout,
}

impl FeedForward {
    pub fn new(d: usize, hidden: usize, dropout: f64, dev: &Device) -> Self {
        Self { fc1: LinearConfig::new(d, hidden).init(dev), fc2: LinearConfig::new(hidden, d).init(dev), dropout: DropoutConfig::new(dropout).init() }
    }

    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        self.fc2.forward(self.dropout.forward(gelu(self.fc1.forward(x))))
    }
}

/// Pre-norm self-attention block.
#[derive(Module, Debug)]
pub struct SelfBlock {
    pub norm1: LayerNorm,
    pub attn: RopeAttention,
    pub norm2: LayerNorm,
    pub ffn: FeedForward,
}

impl SelfBlock {
    pub fn new(d: usize, heads: usize, ffn: usize, dropout: f64, dev: &Device) -> Self {
        Self {
            norm1: LayerNormConfig::new(d).init(dev),
            attn: RopeAttention::new(d, heads, dropout, dev),
            norm2: LayerNormConfig::new(d).init(dev),
            ffn: FeedForward::new(d, ffn, dropout, dev),
        }
    }

    pub fn forward(&self, x: Tensor<3>, rot: Option<&Rotation>, key_mask: Option<&Tensor<2, Bool>>) -> Tensor<3> {
        self.forward_causal(x, rot, key_mask, false).0
    }

    /// [`SelfBlock::forward`], causal if asked; also returns the normalized input, which is
    /// what a later query token reads this layer through ([`SelfBlock::forward_query`]).
    pub fn forward_causal(&self, x: Tensor<3>, rot: Option<&Rotation>, key_mask: Option<&Tensor<2, Bool>>, causal: bool) -> (Tensor<3>, Tensor<3>) {
        let h = self.norm1.forward(x.clone());
        let x = x + self.attn.forward_masked(h.clone(), h.clone(), rot, rot, key_mask, causal);
        let h2 = self.norm2.forward(x.clone());
        (x + self.ffn.forward(h2), h)
    }

    /// One query token per sequence appended after a causal prefix whose normalized input
    /// to this layer is `prefix_h` (from [`SelfBlock::forward_causal`]).
    pub fn forward_query(
        &self,
        z: Tensor<3>,
        prefix_h: Tensor<3>,
        rq: Option<&Rotation>,
        rk: Option<&Rotation>,
        key_mask: Option<&Tensor<2, Bool>>,
    ) -> Tensor<3> {
        let hq = self.norm1.forward(z.clone());
        let z = z + self.attn.forward_with_self(hq, prefix_h, rq, rk, key_mask);
        let h = self.norm2.forward(z.clone());
        z + self.ffn.forward(h)
    }
}

/// A pre-norm feed-forward residual block (the recurrent baselines' read-out).
#[derive(Module, Debug)]
pub struct MlpBlock {
    pub norm: LayerNorm,
    pub ffn: FeedForward,
}

impl MlpBlock {
    pub fn new(d: usize, hidden: usize, dropout: f64, dev: &Device) -> Self {
        Self { norm: LayerNormConfig::new(d).init(dev), ffn: FeedForward::new(d, hidden, dropout, dev) }
    }

    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        x.clone() + self.ffn.forward(self.norm.forward(x))
    }
}

/// The bound on an SRU cell's state (see [`LstmCell::forward_seq`]): tanh(50) is 1 to f32
/// precision, so the clip changes the output only of a cell that has already saturated.
pub const SRU_CELL_CLIP: f64 = 50.0;

/// An LSTM cell with fused gates, or, with `spatial`, the SRU of Yang et al. (2025): the
/// previous cell state is multiplied element-wise by a learned linear transformation of the
/// input, `c' = f * ((1 + W_s x) * c) + i * g`, so that an input (a keyframe and its pose)
/// can transform the memory rather than only add to it. The `1 +` makes the cell an LSTM
/// at initialization. The SRU's cell is clipped to ±[`SRU_CELL_CLIP`].
#[derive(Module, Debug)]
pub struct LstmCell {
    pub ih: Linear,
    pub hh: Linear,
    pub spatial: Option<Linear>,
    pub hidden: usize,
}

impl LstmCell {
    pub fn new(d_in: usize, hidden: usize, spatial: bool, dev: &Device) -> Self {
        Self {
            ih: LinearConfig::new(d_in, 4 * hidden).init(dev),
            hh: LinearConfig::new(hidden, 4 * hidden).init(dev),
            spatial: spatial.then(|| LinearConfig::new(d_in, hidden).with_initializer(burn::nn::Initializer::Normal { mean: 0.0, std: 0.01 }).init(dev)),
            hidden,
        }
    }

    /// Runs the cell over `x` `[B, L, d_in]`; `valid` `[B, L]` is 1 for real steps and 0
    /// for padding, which leaves the state as it was. Returns every step's `h` `[B, L, H]`.
    pub fn forward_seq(&self, x: Tensor<3>, valid: Tensor<2>) -> Tensor<3> {
        let [b, l, _] = x.dims();
        let n = self.hidden;
        let dev = x.device();
        let gi = self.ih.forward(x.clone()); // [B, L, 4H]
        let si = self.spatial.as_ref().map(|s| s.forward(x).add_scalar(1.0));
        let mut h = Tensor::<2>::zeros([b, n], &dev);
        let mut c = Tensor::<2>::zeros([b, n], &dev);
        let mut out = Vec::with_capacity(l);
        for t in 0..l {
            let g = gi.clone().narrow(1, t, 1).reshape([b, 4 * n]) + self.hh.forward(h.clone());
            let i = sigmoid(g.clone().narrow(1, 0, n));
            let f = sigmoid(g.clone().narrow(1, n, n));
            let cand = g.clone().narrow(1, 2 * n, n).tanh();
            let o = sigmoid(g.narrow(1, 3 * n, n));
            let prev = match &si {
                Some(s) => s.clone().narrow(1, t, 1).reshape([b, n]) * c.clone(),
                None => c.clone(),
            };
            let mut c_new = f * prev + i * cand;
            if si.is_some() {
                // The SRU's modulation 1 + W x is unbounded: where it exceeds 1 for the many
                // keyframes of a long context the cell grows geometrically until it overflows to
                // NaN (the model card has the run). Clipping the cell (as
                // LSTMs with a `cell_clip` do) keeps it finite; tanh is flat long before.
                c_new = c_new.clamp(-SRU_CELL_CLIP, SRU_CELL_CLIP);
            }
            let h_new = o * c_new.clone().tanh();
            let m = valid.clone().narrow(1, t, 1); // [B, 1]
            let keep = m.clone().neg().add_scalar(1.0);
            c = c_new * m.clone() + c * keep.clone();
            h = h_new * m + h * keep;
            out.push(h.clone().unsqueeze_dim::<3>(1));
        }
        Tensor::cat(out, 1)
    }
}

/// Pre-norm cross-attention block (queries read a fixed memory).
#[derive(Module, Debug)]
pub struct CrossBlock {
    pub norm_q: LayerNorm,
    pub norm_kv: LayerNorm,
    pub attn: RopeAttention,
    pub norm2: LayerNorm,
    pub ffn: FeedForward,
}

impl CrossBlock {
    pub fn new(d: usize, heads: usize, ffn: usize, dropout: f64, dev: &Device) -> Self {
        Self {
            norm_q: LayerNormConfig::new(d).init(dev),
            norm_kv: LayerNormConfig::new(d).init(dev),
            attn: RopeAttention::new(d, heads, dropout, dev),
            norm2: LayerNormConfig::new(d).init(dev),
            ffn: FeedForward::new(d, ffn, dropout, dev),
        }
    }

    pub fn forward(&self, q: Tensor<3>, mem: Tensor<3>, rq: Option<&Rotation>, rk: Option<&Rotation>, key_mask: Option<&Tensor<2, Bool>>) -> Tensor<3> {
        let hq = self.norm_q.forward(q.clone());
        let hk = self.norm_kv.forward(mem);
        let q = q + self.attn.forward(hq, hk, rq, rk, key_mask);
        let h = self.norm2.forward(q.clone());
        q + self.ffn.forward(h)
    }

    /// The memory's rotated keys and values for this block: what [`CrossBlock::forward_kv`]
    /// reads instead of the memory, computed once for every query of a goal-aware context.
    pub fn memory_kv(&self, mem: Tensor<3>, rk: Option<&Rotation>) -> (Tensor<4>, Tensor<4>) {
        self.attn.keys_values(self.norm_kv.forward(mem), rk)
    }

    /// [`CrossBlock::forward`] against [`CrossBlock::memory_kv`] of its memory: the same values.
    pub fn forward_kv(&self, q: Tensor<3>, kv: &(Tensor<4>, Tensor<4>), rq: Option<&Rotation>, key_mask: Option<&Tensor<2, Bool>>) -> Tensor<3> {
        let hq = self.norm_q.forward(q.clone());
        let q = q + self.attn.forward_kv(hq, &kv.0, &kv.1, rq, key_mask);
        let h = self.norm2.forward(q.clone());
        q + self.ffn.forward(h)
    }
}

/// GRU cell (PyTorch's formulation with the reset gate applied after the hidden matmul).
#[derive(Module, Debug)]
pub struct GruCell {
    pub ih: Linear,
    pub hh: Linear,
    pub hidden: usize,
}

impl GruCell {
    pub fn new(d_in: usize, hidden: usize, dev: &Device) -> Self {
        Self { ih: LinearConfig::new(d_in, 3 * hidden).init(dev), hh: LinearConfig::new(hidden, 3 * hidden).init(dev), hidden }
    }

    /// One step: `x` `[N, d_in]`, `h` `[N, hidden]` -> new `h`.
    pub fn forward(&self, x: Tensor<2>, h: Tensor<2>) -> Tensor<2> {
        let n = self.hidden;
        let gi = self.ih.forward(x);
        let gh = self.hh.forward(h.clone());
        let r = sigmoid(gi.clone().narrow(1, 0, n) + gh.clone().narrow(1, 0, n));
        let z = sigmoid(gi.clone().narrow(1, n, n) + gh.clone().narrow(1, n, n));
        let c = (gi.narrow(1, 2 * n, n) + r * gh.narrow(1, 2 * n, n)).tanh();
        let one_minus_z = z.clone().neg().add_scalar(1.0);
        one_minus_z * c + z * h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The attention as written before its scale moved onto the queries and its mask became
    /// a bias: project, rotate, score, scale, mask, softmax, read, rotate back, project.
    fn attention_written_out(att: &RopeAttention, x: Tensor<3>, r: &Rotation, mask: &Tensor<2, Bool>) -> Tensor<3> {
        let [b, l, d] = x.dims();
        let h = att.n_heads;
        let dh = d / h;
        let heads = |t: Tensor<3>| t.reshape([b, l, h, dh]).swap_dims(1, 2);
        let q = r.apply(heads(att.q.forward(x.clone())));
        let kv = att.kv.forward(x);
        let k = r.apply(heads(kv.clone().narrow(2, 0, d)));
        let v = r.apply_values(heads(kv.narrow(2, d, d)));
        let s = q.matmul(k.swap_dims(2, 3)).mul_scalar(1.0 / (dh as f64).sqrt());
        let s = s.mask_fill(mask.clone().reshape([b, 1, 1, l]).expand([b, h, l, l]), -1.0e9);
        let ctx = r.unapply_values(softmax(s, 3).matmul(v));
        att.o.forward(ctx.swap_dims(1, 2).reshape([b, l, d]))
    }

    #[test]
    fn attention_equals_its_written_out_form_with_rotations_and_padding() {
        let dev = crate::cpu_device();
        dev.seed(41);
        let cfg = crate::rope::PoseRopeConfig::paper(2);
        let (b, l, h) = (2, 7, 3);
        let d = h * cfg.head_dim();
        let att = RopeAttention::new(d, h, 0.0, &dev);
        let x = Tensor::<3>::random([b, l, d], burn::tensor::Distribution::Normal(0.0, 1.0), &dev);
        let poses = Tensor::<3>::random([b, l, 3], burn::tensor::Distribution::Uniform(-5.0, 5.0), &dev);
        let r = Rotation::pose(&cfg, poses.clone(), Tensor::ones([b, l], &dev));
        let pad: Vec<bool> = (0..b * l).map(|k| k % l >= l - 1 - k / l).collect();
        let mask = Tensor::<2, Bool>::from_data(TensorData::new(pad, [b, l]), &dev);
        let want: Vec<f32> = attention_written_out(&att, x.clone(), &r, &mask).into_data().try_to_vec::<f32>().expect("f32");
        // Without autodiff the fused kernel runs; with it, the decomposition training uses.
        let ad = dev.clone().autodiff();
        let (att_ad, x_ad) = (att.clone().fork(&ad), Tensor::<3>::from_data(x.to_data(), &ad));
        let r_ad = Rotation::pose(&cfg, Tensor::from_data(poses.to_data(), &ad), Tensor::ones([b, l], &ad));
        let mask_ad = Tensor::<2, Bool>::from_data(mask.to_data(), &ad);
        assert!(x_ad.is_autodiff() && !x.is_autodiff());
        let fused: Vec<f32> = att.forward(x.clone(), x, Some(&r), Some(&r), Some(&mask)).into_data().try_to_vec::<f32>().expect("f32");
        let tracked: Vec<f32> = att_ad.forward(x_ad.clone(), x_ad, Some(&r_ad), Some(&r_ad), Some(&mask_ad)).into_data().try_to_vec::<f32>().expect("f32");
        for got in [fused, tracked] {
            assert_eq!(want.len(), got.len());
            for (a, w) in got.iter().zip(&want) {
                assert!((a - w).abs() < 1e-4 * (1.0 + w.abs()), "{a} vs {w}");
            }
        }
    }

    #[test]
    fn an_sru_cell_stays_finite_where_its_modulation_exceeds_one_for_hundreds_of_steps() {
        let dev = crate::cpu_device();
        dev.seed(3);
        let (d, hidden, steps) = (8, 16, 300);
        let cell = LstmCell::new(d, hidden, true, &dev);
        // Inputs this large saturate the gates and push |1 + W_s x| far past 1 on some
        // channels: unclipped, those cells grow geometrically and overflow within a few
        // dozen steps, and the padding mask's `c * 0` then turns them into NaN.
        let x = Tensor::<3>::from_data(TensorData::new(vec![1000.0f32; steps * d], [1, steps, d]), &dev);
        let valid = Tensor::<2>::ones([1, steps], &dev);
        let h: Vec<f32> = cell.forward_seq(x.clone(), valid.clone()).into_data().try_to_vec::<f32>().expect("f32");
        assert_eq!(h.len(), steps * hidden);
        assert!(h.iter().all(|v| v.is_finite() && v.abs() <= 1.0), "an SRU output left [-1, 1]");
        // The plain LSTM cell is not clipped (its runs predate the clip) and has no
        // modulation to grow by: the same inputs keep it finite too.
        let lstm = LstmCell::new(d, hidden, false, &dev);
        let h: Vec<f32> = lstm.forward_seq(x, valid).into_data().try_to_vec::<f32>().expect("f32");
        assert!(h.iter().all(|v| v.is_finite()));
    }
}
