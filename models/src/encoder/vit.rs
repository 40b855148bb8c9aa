//! DeFM's frozen depth encoder, `defm_vit_s14`: a DINOv2-style ViT-S/14, with DeFM's
//! metric-aware input normalisation and a loader for official PyTorch checkpoints.
//!
//! Field names are the contract with the checkpoints' `state_dict` keys (`cls_token`,
//! `blocks.N.attn.qkv.weight`, `blocks.N.ls1.gamma`, ...): burn-store matches them by path,
//! transposes `Linear` weights and renames LayerNorm `weight/bias` to `gamma/beta`.
//! DeFM saves its blocks in chunks (`blocks.C.N.`) and sometimes under a `"model"` key;
//! the loader undoes both. DINOv2's own ViT-S/14 differs only in its feed-forward (a GELU
//! MLP where DeFM has SwiGLU) and its position grid (37 x 37 for 518 px, interpolated here
//! once at load time), so both load.
//!
//! On these 2 CPU cores a ViT-S/14 forward is about half a second per frame: it is the
//! option for users who have DeFM's weights (and ideally a GPU). The default encoder is
//! [`crate::encoder::PatchEncoder`].

use super::frame::{EncoderError, FrameEncoder, FRAME_H, FRAME_W};
use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::store::{ModuleSnapshot, PytorchStore};
use burn::tensor::activation::{gelu, silu, softmax};
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// DeFM's per-channel normalisation after the metric-aware conversion.
pub const DEFM_MEAN: [f32; 3] = [0.248_880, 0.495_620, 0.492_858];
pub const DEFM_STD: [f32; 3] = [0.139_357, 0.271_314, 0.297_177];

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FfnKind {
    /// DINOv2's `SwiGLUFFNFused` (DeFM): `w3(silu(a) * b)` with `a, b = w12(x).chunk(2)`.
    SwiGlu,
    /// A plain `fc1 -> GELU -> fc2` MLP (DINOv2 ViT-S/B/L).
    Mlp,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VitConfig {
    pub name: String,
    pub patch: usize,
    /// Input side in pixels at run time (a multiple of `patch`).
    pub image: usize,
    /// Input side the checkpoint's position grid was trained for; interpolated to `image`.
    pub pretrain_image: usize,
    pub width: usize,
    pub depth: usize,
    pub heads: usize,
    pub mlp_ratio: f64,
    pub ffn: FfnKind,
}

impl VitConfig {
    /// DeFM `defm_vit_s14` (`arch: vit_small`, `ffn_layer: swiglufused`, 224 px crops).
    pub fn defm_vit_s14() -> Self {
        Self { name: "defm-vit-s14".into(), patch: 14, image: 224, pretrain_image: 224, width: 384, depth: 12, heads: 6, mlp_ratio: 4.0, ffn: FfnKind::SwiGlu }
    }

    /// DINOv2 `dinov2_vits14` (GELU MLP, 518 px position grid), run at 224 px.
    pub fn dinov2_vit_s14() -> Self {
        Self { name: "dinov2-vit-s14".into(), pretrain_image: 518, ffn: FfnKind::Mlp, ..Self::defm_vit_s14() }
    }

    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "defm-vit-s14" => Some(Self::defm_vit_s14()),
            "dinov2-vit-s14" => Some(Self::dinov2_vit_s14()),
            _ => None,
        }
    }

    pub fn grid(&self) -> usize {
        self.image / self.patch
    }

    pub fn ffn_hidden(&self) -> usize {
        let h = (self.width as f64 * self.mlp_ratio) as usize;
        match self.ffn {
            // DINOv2 keeps SwiGLU's parameter count near the MLP's, rounded to a multiple of 8.
            FfnKind::SwiGlu => (h * 2 / 3).div_ceil(8) * 8,
            FfnKind::Mlp => h,
        }
    }

    fn validate(&self) -> Result<(), String> {
        if self.patch == 0 || !self.image.is_multiple_of(self.patch) || !self.pretrain_image.is_multiple_of(self.patch) {
            return Err(format!("image sizes {} and {} must be multiples of the patch {}", self.image, self.pretrain_image, self.patch));
        }
        if self.heads == 0 || !self.width.is_multiple_of(self.heads) {
            return Err(format!("width {} is not divisible by {} heads", self.width, self.heads));
        }
        Ok(())
    }
}

#[derive(Module, Debug)]
pub struct PatchEmbed {
    pub proj: Conv2d,
}

#[derive(Module, Debug)]
pub struct VitAttention {
    pub qkv: Linear,
    pub proj: Linear,
    pub n_heads: usize,
}

impl VitAttention {
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [b, l, d] = x.dims();
        let h = self.n_heads;
        let dh = d / h;
        let qkv = self.qkv.forward(x).reshape([b, l, 3, h, dh]).permute([2, 0, 3, 1, 4]);
        let part = |i: usize| qkv.clone().narrow(0, i, 1).reshape([b, h, l, dh]);
        let (q, k, v) = (part(0), part(1), part(2));
        let a = softmax(q.matmul(k.swap_dims(2, 3)).mul_scalar(1.0 / (dh as f64).sqrt()), 3);
        self.proj.forward(a.matmul(v).swap_dims(1, 2).reshape([b, l, d]))
    }
}

/// Per-channel residual scale (`ls1`, `ls2`). Named `gamma` as in PyTorch: burn-store renames
/// only norms' parameters, so this one must match the checkpoint verbatim.
#[derive(Module, Debug)]
pub struct LayerScale {
    pub gamma: Param<Tensor<1>>,
}

#[derive(Module, Debug)]
pub struct Mlp {
    pub fc1: Linear,
    pub fc2: Linear,
}

#[derive(Module, Debug)]
pub struct SwiGlu {
    pub w12: Linear,
    pub w3: Linear,
}

/// The enum variant is skipped in burn-store paths, so both load from `blocks.N.mlp.*`.
#[derive(Module, Debug)]
pub enum Ffn {
    Mlp(Mlp),
    SwiGlu(SwiGlu),
}

impl Ffn {
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        match self {
            Ffn::Mlp(m) => m.fc2.forward(gelu(m.fc1.forward(x))),
            Ffn::SwiGlu(s) => {
                let u = s.w12.forward(x);
                let h = u.dims()[2] / 2;
                s.w3.forward(silu(u.clone().narrow(2, 0, h)) * u.narrow(2, h, h))
            }
        }
    }
}

#[derive(Module, Debug)]
pub struct VitBlock {
    pub norm1: LayerNorm,
    pub attn: VitAttention,
    pub ls1: LayerScale,
    pub norm2: LayerNorm,
    pub mlp: Ffn,
    pub ls2: LayerScale,
}

impl VitBlock {
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let x = x.clone() + self.attn.forward(self.norm1.forward(x)) * self.ls1.gamma.val().reshape([1, 1, -1]);
        x.clone() + self.mlp.forward(self.norm2.forward(x)) * self.ls2.gamma.val().reshape([1, 1, -1])
    }
}

#[derive(Module, Debug)]
pub struct Vit {
    pub cls_token: Param<Tensor<3>>,
    pub pos_embed: Param<Tensor<3>>,
    /// Used by DINOv2's masked pretraining only; kept so that checkpoints load completely.
    pub mask_token: Param<Tensor<2>>,
    pub patch_embed: PatchEmbed,
    pub blocks: Vec<VitBlock>,
    pub norm: LayerNorm,
}

impl Vit {
    /// A randomly initialised ViT with the position grid of `pretrain_image` (what a
    /// checkpoint holds); [`Vit::resize_positions`] adapts it to the run-time input.
    pub fn new(cfg: &VitConfig, dev: &Device) -> Self {
        let d = cfg.width;
        let g = cfg.pretrain_image / cfg.patch;
        let norm = || LayerNormConfig::new(d).with_epsilon(1e-6).init(dev);
        let scale = || LayerScale { gamma: Initializer::Constant { value: 1e-5 }.init([d], dev) };
        let blocks = (0..cfg.depth)
            .map(|_| VitBlock {
                norm1: norm(),
                attn: VitAttention { qkv: LinearConfig::new(d, 3 * d).init(dev), proj: LinearConfig::new(d, d).init(dev), n_heads: cfg.heads },
                ls1: scale(),
                norm2: norm(),
                mlp: match cfg.ffn {
                    FfnKind::Mlp => {
                        Ffn::Mlp(Mlp { fc1: LinearConfig::new(d, cfg.ffn_hidden()).init(dev), fc2: LinearConfig::new(cfg.ffn_hidden(), d).init(dev) })
                    }
                    FfnKind::SwiGlu => {
                        Ffn::SwiGlu(SwiGlu { w12: LinearConfig::new(d, 2 * cfg.ffn_hidden()).init(dev), w3: LinearConfig::new(cfg.ffn_hidden(), d).init(dev) })
                    }
                },
                ls2: scale(),
            })
            .collect();
        let tok = Initializer::Normal { mean: 0.0, std: 0.02 };
        Self {
            cls_token: tok.init([1, 1, d], dev),
            pos_embed: tok.init([1, 1 + g * g, d], dev),
            mask_token: tok.init([1, d], dev),
            patch_embed: PatchEmbed { proj: Conv2dConfig::new([3, d], [cfg.patch, cfg.patch]).with_stride([cfg.patch, cfg.patch]).init(dev) },
            blocks,
            norm: norm(),
        }
    }

    /// Interpolates the patch-position grid bicubically to `grid x grid` (as DINOv2 does
    /// on the fly for other input sizes, but once). The CLS position is kept.
    pub fn resize_positions(self, grid: usize) -> Self {
        let [_, n, d] = self.pos_embed.dims();
        let g0 = ((n - 1) as f64).sqrt().round() as usize;
        if g0 == grid {
            return self;
        }
        let pos = self.pos_embed.val();
        let cls = pos.clone().narrow(1, 0, 1);
        let grid0 = pos.narrow(1, 1, n - 1).reshape([1, g0, g0, d]).permute([0, 3, 1, 2]);
        let opts = InterpolateOptions::new(InterpolateMode::Bicubic).with_align_corners(false).with_output_size([grid, grid]);
        let resized = interpolate(grid0, opts).permute([0, 2, 3, 1]).reshape([1, grid * grid, d]);
        let pos_embed = Param::from_tensor(Tensor::cat(vec![cls, resized], 1));
        Self { pos_embed, ..self }
    }

    /// Patch tokens `[B, grid^2, width]` (after the final norm) of normalised 3-channel
    /// input `[B, 3, image, image]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<3> {
        let p = self.patch_embed.proj.forward(x);
        let [b, d, gh, gw] = p.dims();
        let tokens = p.reshape([b, d, gh * gw]).swap_dims(1, 2);
        let cls = self.cls_token.val().expand([b, 1, d]);
        let mut x = Tensor::cat(vec![cls, tokens], 1) + self.pos_embed.val();
        for blk in &self.blocks {
            x = blk.forward(x);
        }
        self.norm.forward(x).narrow(1, 1, gh * gw)
    }
}

/// DeFM's `convert_to_3channel_metric` on one frame (NaN/Inf -> 0, clip to [0, 100] m,
/// `l = ln(1 + d)`; channels `l / ln 101`, `clip(l / ln 10, 0, 1)` and per-image min-max of
/// `l`), then a bilinear resize to `image x image` (`align_corners = false`, no antialias)
/// and DeFM's mean/std. Appends `3 * image * image` values to `out`.
pub fn defm_input(depth_m: &[f32], image: usize, out: &mut Vec<f32>) {
    let l: Vec<f32> = depth_m.iter().map(|&d| if d.is_finite() { d.clamp(0.0, 100.0).ln_1p() } else { 0.0 }).collect();
    let (lo, hi) = l.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    let (ln101, ln10) = (100f32.ln_1p(), 9f32.ln_1p());
    let ty = bilinear_taps(FRAME_H, image);
    let tx = bilinear_taps(FRAME_W, image);
    for c in 0..3 {
        let chan = |v: f32| match c {
            0 => v / ln101,
            1 => (v / ln10).clamp(0.0, 1.0),
            _ if hi > lo => (v - lo) / (hi - lo),
            _ => 0.0,
        };
        let at = |y: usize, x: usize| chan(l[y * FRAME_W + x]);
        for &(y0, y1, wy) in &ty {
            for &(x0, x1, wx) in &tx {
                let top = (1.0 - wx) * at(y0, x0) + wx * at(y0, x1);
                let bot = (1.0 - wx) * at(y1, x0) + wx * at(y1, x1);
                out.push(((1.0 - wy) * top + wy * bot - DEFM_MEAN[c]) / DEFM_STD[c]);
            }
        }
    }
}

/// PyTorch's bilinear source taps for `align_corners = false`: `(i0, i1, weight of i1)`.
fn bilinear_taps(n_in: usize, n_out: usize) -> Vec<(usize, usize, f32)> {
    (0..n_out)
        .map(|i| {
            let s = (((i as f64 + 0.5) * n_in as f64 / n_out as f64) - 0.5).max(0.0);
            let i0 = (s.floor() as usize).min(n_in - 1);
            (i0, (i0 + 1).min(n_in - 1), (s - i0 as f64) as f32)
        })
        .collect()
}

/// A ViT checkpoint in use as the frozen encoder.
pub struct VitEncoder {
    pub model: Vit,
    pub config: VitConfig,
    device: Device,
    name: String,
}

impl VitEncoder {
    /// Loads a `torch.save` checkpoint (`defm_vit_s14.pth`, `dinov2_vits14_pretrain.pth`).
    /// Every parameter of the model must be found with the right shape (`mask_token` may
    /// be absent); the error names the file and the keys that did not match.
    pub fn load_pth(cfg: &VitConfig, path: &Path, device: Device) -> Result<Self, EncoderError> {
        let err = |msg: String| EncoderError::Tensors { path: path.into(), msg };
        cfg.validate().map_err(|msg| EncoderError::Config { name: cfg.name.clone(), msg })?;
        if !path.is_file() {
            return Err(err("no such file".into()));
        }
        // DeFM's hub file may wrap the state dict in {"model": ...}; DINOv2's is bare.
        for top in [None, Some("model"), Some("state_dict"), Some("teacher")] {
            let mut store = PytorchStore::from_file(path)
                .allow_partial(true)
                // Shape mismatches come back in the result, to be reported with the file name.
                .validate(false)
                // DeFM's `block_chunks: 4` stores block N as `blocks.C.N.`.
                .with_key_remapping(r"^blocks\.\d+\.(\d+)\.", "blocks.$1.")
                .with_key_remapping(r"^(module\.|backbone\.)+", "");
            if let Some(k) = top {
                store = store.with_top_level_key(k);
            }
            let mut model = Vit::new(cfg, &device);
            let res = match model.load_from(&mut store) {
                Ok(r) => r,
                // An unreadable file fails on the first try; later tries fail when the
                // top-level key is absent.
                Err(source) if top.is_none() => return Err(EncoderError::Checkpoint { path: path.into(), source }),
                Err(_) => continue,
            };
            if res.applied.is_empty() {
                continue;
            }
            let missing: Vec<&str> = res.missing.iter().map(|(p, _)| p.as_str()).filter(|p| *p != "mask_token").collect();
            if !missing.is_empty() || !res.errors.is_empty() {
                return Err(err(format!(
                    "{} tensors loaded; missing: {missing:?}; mismatched: {}",
                    res.applied.len(),
                    res.errors.iter().map(|e| format!("{e:?}")).collect::<Vec<_>>().join("; ")
                )));
            }
            return Ok(Self { model: model.resize_positions(cfg.grid()), config: cfg.clone(), device, name: cfg.name.clone() });
        }
        Err(err("no tensor matched the ViT's names, at the top level or under \"model\", \"state_dict\" or \"teacher\"".into()))
    }

    /// A randomly initialised ViT of the same shape: for timing only (`vnt bench perception`).
    pub fn random(cfg: &VitConfig, device: Device) -> Self {
        let model = Vit::new(cfg, &device).resize_positions(cfg.grid());
        Self { model, config: cfg.clone(), device, name: format!("{}-random", cfg.name) }
    }
}

impl FrameEncoder for VitEncoder {
    fn name(&self) -> &str {
        &self.name
    }

    fn tokens_per_frame(&self) -> usize {
        self.config.grid() * self.config.grid()
    }

    fn token_dim(&self) -> usize {
        self.config.width
    }

    fn encode(&self, frames: &[&[f32]]) -> Result<Vec<Vec<f32>>, EncoderError> {
        let s = self.config.image;
        let mut buf = Vec::with_capacity(frames.len() * 3 * s * s);
        for (index, f) in frames.iter().enumerate() {
            if f.len() != FRAME_W * FRAME_H {
                return Err(EncoderError::FrameSize { index, got: f.len() });
            }
            defm_input(f, s, &mut buf);
        }
        let x = Tensor::<4>::from_data(TensorData::new(buf, [frames.len(), 3, s, s]), &self.device);
        let flat: Vec<f32> = self.model.forward(x).into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default();
        let per = self.tokens_per_frame() * self.token_dim();
        Ok(flat.chunks(per).map(|c| c.to_vec()).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_sizes() {
        let c = VitConfig::defm_vit_s14();
        assert_eq!((c.grid(), c.ffn_hidden()), (16, 1024));
        assert_eq!(VitConfig::dinov2_vit_s14().ffn_hidden(), 1536);
        let dev = crate::cpu_device();
        let n = Vit::new(&c, &dev).num_params();
        // Patch embedding 226,176 + positions 98,688 + cls/mask 768 + 12 blocks of 1,775,744
        // + final norm 768 (by hand from the layer shapes).
        assert_eq!(n, 21_635_328);
    }

    #[test]
    fn position_grid_interpolation_keeps_a_constant_field_and_the_cls_slot() {
        let cfg = VitConfig { image: 56, pretrain_image: 98, width: 8, depth: 1, heads: 2, ..VitConfig::dinov2_vit_s14() };
        let dev = crate::cpu_device();
        let mut m = Vit::new(&cfg, &dev);
        let mut v = vec![0.7f32; 50 * 8];
        v[..8].copy_from_slice(&[9.0; 8]);
        m.pos_embed = Param::from_tensor(Tensor::from_data(TensorData::new(v, [1, 50, 8]), &dev));
        let m = m.resize_positions(4);
        let p: Vec<f32> = m.pos_embed.val().into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
        assert_eq!(p.len(), 17 * 8);
        assert!(p[..8].iter().all(|&x| x == 9.0));
        assert!(p[8..].iter().all(|&x| (x - 0.7).abs() < 1e-5), "{p:?}");
    }

    #[test]
    fn defm_input_matches_the_formula_on_a_constant_frame() {
        let frame = vec![3.0f32; FRAME_W * FRAME_H];
        let mut out = vec![];
        defm_input(&frame, 28, &mut out);
        let l = 4f32.ln();
        let want = [(l / 101f32.ln() - DEFM_MEAN[0]) / DEFM_STD[0], (l / 10f32.ln() - DEFM_MEAN[1]) / DEFM_STD[1], (0.0 - DEFM_MEAN[2]) / DEFM_STD[2]];
        for c in 0..3 {
            assert!(out[c * 784..(c + 1) * 784].iter().all(|&x| (x - want[c]).abs() < 1e-5), "channel {c}");
        }
    }
}
