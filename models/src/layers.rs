//! Building blocks: attention with optional rotary embeddings, pre-norm transformer
//! blocks, and a GRU cell with fused gates (two matmuls a step instead of six).

use crate::rope::Rotation;
use burn::nn::{Dropout, DropoutConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{gelu, sigmoid, softmax};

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
        let [b, lq, d] = xq.dims();
        let lk = xkv.dims()[1];
        let dh = d / self.n_heads;
        let mut q = self.heads(self.q.forward(xq));
        let kv = self.kv.forward(xkv);
        let mut k = self.heads(kv.clone().narrow(2, 0, d));
        let mut v = self.heads(kv.narrow(2, d, d));
        if let Some(r) = rq {
            q = r.apply(q);
        }
        if let Some(r) = rk {
            k = r.apply(k);
            v = r.apply_values(v);
        }
        let mut s = q.matmul(k.swap_dims(2, 3)).mul_scalar(1.0 / (dh as f64).sqrt());
        if let Some(m) = key_mask {
            let m4 = m.clone().reshape([b, 1, 1, lk]).expand([b, self.n_heads, lq, lk]);
            s = s.mask_fill(m4, -1.0e9);
        }
        let a = self.dropout.forward(softmax(s, 3));
        let mut ctx = a.matmul(v);
        if let Some(r) = rq {
            ctx = r.unapply_values(ctx);
        }
        let ctx = ctx.swap_dims(1, 2).reshape([b, lq, d]);
        self.o.forward(ctx)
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
        let h = self.norm1.forward(x.clone());
        let x = x + self.attn.forward(h.clone(), h, rot, rot, key_mask);
        let h = self.norm2.forward(x.clone());
        x + self.ffn.forward(h)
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
