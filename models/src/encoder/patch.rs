//! The default encoder, `patch-cnn-v1`, is the project's own: each of the G x G = 16 x 16 patches
//! of a 160 x 272 frame (10 x 17 pixels) is embedded from its log-depth pixels, two
//! residual 3x3 convolutions over the patch grid let neighbouring patches share context,
//! and a LayerNorm + projection gives 32-dimensional tokens. It is pretrained here with a
//! masked-patch objective (half the patches replaced by a mask token; reconstruct every
//! patch's subsampled log-depth, masked ones weighted double) and then frozen: the planner
//! only ever reads its cached outputs.

use burn::module::Param;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig, PaddingConfig2d};
use burn::optim::{AdamWConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::activation::gelu;
use serde::{Deserialize, Serialize};

use super::frame::{EncoderError, FrameEncoder, FRAME_H, FRAME_W, GRID};

const PATCH_H: usize = FRAME_H / GRID; // 10
const PATCH_W: usize = FRAME_W / GRID; // 17
const PATCH_PIXELS: usize = PATCH_H * PATCH_W;
/// Reconstruction target: every other row and column of a patch (5 x 9).
const TARGET_PIXELS: usize = PATCH_H.div_ceil(2) * PATCH_W.div_ceil(2);
/// Depth normalisation: ln(1 + d) / ln(1 + 10 m).
const LOG_NORM: f32 = 2.397_895_3; // ln(11)

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PatchEncoderConfig {
    pub width: usize,
    pub token_dim: usize,
}

impl Default for PatchEncoderConfig {
    fn default() -> Self {
        Self { width: 64, token_dim: 32 }
    }
}

#[derive(Module, Debug)]
pub struct PatchCnn {
    pub embed: Linear,
    pub pos: Param<Tensor<2>>,
    pub mask_token: Param<Tensor<1>>,
    pub conv1: Conv2d,
    pub conv2: Conv2d,
    pub norm: LayerNorm,
    pub proj: Linear,
    /// Pretraining head (unused once frozen).
    pub dec1: Linear,
    pub dec2: Linear,
    pub width: usize,
}

impl PatchCnn {
    pub fn new(cfg: &PatchEncoderConfig, dev: &Device) -> Self {
        let w = cfg.width;
        let conv = || Conv2dConfig::new([w, w], [3, 3]).with_padding(PaddingConfig2d::Same).init(dev);
        Self {
            embed: LinearConfig::new(PATCH_PIXELS, w).init(dev),
            pos: Initializer::Normal { mean: 0.0, std: 0.02 }.init([GRID * GRID, w], dev),
            mask_token: Initializer::Normal { mean: 0.0, std: 0.02 }.init([w], dev),
            conv1: conv(),
            conv2: conv(),
            norm: LayerNormConfig::new(w).init(dev),
            proj: LinearConfig::new(w, cfg.token_dim).init(dev),
            dec1: LinearConfig::new(cfg.token_dim, w).init(dev),
            dec2: LinearConfig::new(w, TARGET_PIXELS).init(dev),
            width: w,
        }
    }

    /// Patch tokens `[B, 256, token_dim]` from patchified log-depth `[B, 256, 170]`;
    /// `mask` `[B, 256, 1]` (1 = hide the patch) is for pretraining.
    pub fn forward(&self, patches: Tensor<3>, mask: Option<Tensor<3>>) -> Tensor<3> {
        let [b, n, _] = patches.dims();
        let w = self.width;
        let mut x = self.embed.forward(patches);
        if let Some(m) = mask {
            let tok = self.mask_token.val().reshape([1, 1, w]).expand([b, n, w]);
            let keep = m.clone().neg().add_scalar(1.0);
            x = x * keep + tok * m;
        }
        x = x + self.pos.val().unsqueeze_dim::<3>(0);
        // [B, N, C] -> [B, C, G, G]
        let mut g = x.swap_dims(1, 2).reshape([b, w, GRID, GRID]);
        g = g.clone() + gelu(self.conv1.forward(g));
        g = g.clone() + gelu(self.conv2.forward(g));
        let x = g.reshape([b, w, n]).swap_dims(1, 2);
        self.proj.forward(self.norm.forward(x))
    }

    fn reconstruct(&self, tokens: Tensor<3>) -> Tensor<3> {
        self.dec2.forward(gelu(self.dec1.forward(tokens)))
    }
}

/// Normalised log-depth, patch by patch: `[256 * 170]` per frame (row-major patches).
pub fn patchify(depth_m: &[f32], out: &mut Vec<f32>) {
    for gy in 0..GRID {
        for gx in 0..GRID {
            for py in 0..PATCH_H {
                let row = (gy * PATCH_H + py) * FRAME_W + gx * PATCH_W;
                for &d in &depth_m[row..row + PATCH_W] {
                    out.push(if d.is_finite() && d > 0.0 { (1.0 + d).ln() / LOG_NORM } else { 0.0 });
                }
            }
        }
    }
}

fn targets(patches: &[f32], out: &mut Vec<f32>) {
    for p in patches.chunks(PATCH_PIXELS) {
        for py in (0..PATCH_H).step_by(2) {
            for px in (0..PATCH_W).step_by(2) {
                out.push(p[py * PATCH_W + px]);
            }
        }
    }
}

/// The frozen default encoder on a plain (non-autodiff) device.
pub struct PatchEncoder {
    pub model: PatchCnn,
    pub config: PatchEncoderConfig,
    device: Device,
    name: String,
}

impl PatchEncoder {
    pub const NAME: &'static str = super::frame::ENCODER_NAMES[0];

    pub fn from_model(model: PatchCnn, config: PatchEncoderConfig, device: Device) -> Self {
        Self { model: model.valid(), config, device, name: Self::NAME.into() }
    }

    pub fn load(path: &std::path::Path, device: Device) -> Result<Self, EncoderError> {
        let cfg = PatchEncoderConfig::default();
        let m = PatchCnn::new(&cfg, &device).try_load_file(path).map_err(|source| EncoderError::Record { path: path.into(), source })?;
        Ok(Self::from_model(m, cfg, device))
    }

    pub fn save(&self, path: &std::path::Path) -> Result<(), EncoderError> {
        self.model.clone().save_file(path).map_err(|source| EncoderError::Record { path: path.into(), source })
    }
}

impl FrameEncoder for PatchEncoder {
    fn name(&self) -> &str {
        &self.name
    }

    fn tokens_per_frame(&self) -> usize {
        GRID * GRID
    }

    fn token_dim(&self) -> usize {
        self.config.token_dim
    }

    fn encode(&self, frames: &[&[f32]]) -> Result<Vec<Vec<f32>>, EncoderError> {
        let mut buf = Vec::with_capacity(frames.len() * GRID * GRID * PATCH_PIXELS);
        for (index, f) in frames.iter().enumerate() {
            if f.len() != FRAME_W * FRAME_H {
                return Err(EncoderError::FrameSize { index, got: f.len() });
            }
            patchify(f, &mut buf);
        }
        let b = frames.len();
        let x = Tensor::<3>::from_data(TensorData::new(buf, [b, GRID * GRID, PATCH_PIXELS]), &self.device);
        let y = self.model.forward(x, None);
        let flat: Vec<f32> = y.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default();
        let per = GRID * GRID * self.config.token_dim;
        Ok(flat.chunks(per).map(|c| c.to_vec()).collect())
    }
}

/// Masked-patch pretraining. `frames(step)` returns a batch of depth frames. Calls
/// `log(step, loss)` every step. Returns the trained model on `dev` (an autodiff device).
pub fn pretrain(
    cfg: &PatchEncoderConfig,
    dev: &Device,
    steps: usize,
    peak_lr: f64,
    seed: u64,
    mut frames: impl FnMut(usize) -> Vec<Vec<f32>>,
    mut log: impl FnMut(usize, f32),
) -> PatchCnn {
    dev.seed(seed);
    let mut model = PatchCnn::new(cfg, dev);
    let mut optim = AdamWConfig::new().with_beta_2(0.95).with_weight_decay(0.05).with_epsilon(1e-8).init();
    let mut rng = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let warmup = (steps / 20).max(1);
    for step in 0..steps {
        let batch = frames(step);
        let b = batch.len();
        let mut pbuf = Vec::with_capacity(b * GRID * GRID * PATCH_PIXELS);
        for f in &batch {
            patchify(f, &mut pbuf);
        }
        let mut tbuf = Vec::with_capacity(b * GRID * GRID * TARGET_PIXELS);
        targets(&pbuf, &mut tbuf);
        let mut mbuf = Vec::with_capacity(b * GRID * GRID);
        for _ in 0..b * GRID * GRID {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            mbuf.push(if rng.is_multiple_of(2) { 1.0f32 } else { 0.0 });
        }
        let n = GRID * GRID;
        let x = Tensor::<3>::from_data(TensorData::new(pbuf, [b, n, PATCH_PIXELS]), dev);
        let t = Tensor::<3>::from_data(TensorData::new(tbuf, [b, n, TARGET_PIXELS]), dev);
        let m = Tensor::<3>::from_data(TensorData::new(mbuf, [b, n, 1]), dev);
        let tokens = model.forward(x, Some(m.clone()));
        let rec = model.reconstruct(tokens);
        let err = (rec - t).square().mean_dim(2); // [b, n, 1]
        let weight = m.mul_scalar(1.0).add_scalar(1.0); // masked 2, visible 1
        let loss = (err * weight.clone()).sum() / weight.sum();
        let lv = loss.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        let lr = if step < warmup {
            peak_lr * (step + 1) as f64 / warmup as f64
        } else {
            peak_lr * (0.05 + 0.95 * (1.0 - (step - warmup) as f64 / (steps - warmup).max(1) as f64))
        };
        model = optim.step(lr, model, grads);
        log(step, lv);
    }
    model
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patchify_layout() {
        let mut d = vec![1.0f32; FRAME_W * FRAME_H];
        // Mark the top-left pixel of patch (gy=1, gx=2).
        d[(PATCH_H) * FRAME_W + 2 * PATCH_W] = 10.0;
        let mut out = vec![];
        patchify(&d, &mut out);
        assert_eq!(out.len(), GRID * GRID * PATCH_PIXELS);
        let k = (GRID + 2) * PATCH_PIXELS;
        assert!((out[k] - 1.0).abs() < 1e-6, "ln(11)/ln(11)");
        assert!((out[k + 1] - 2f32.ln() / LOG_NORM).abs() < 1e-6);
    }

    #[test]
    fn encoder_is_deterministic_and_rejects_bad_frames() {
        let dev = crate::cpu_device();
        dev.seed(1);
        let enc = PatchEncoder::from_model(PatchCnn::new(&PatchEncoderConfig::default(), &dev), PatchEncoderConfig::default(), dev);
        let f: Vec<f32> = (0..FRAME_W * FRAME_H).map(|i| 0.5 + (i % 97) as f32 * 0.05).collect();
        let a = enc.encode(&[&f]).expect("ok");
        let b = enc.encode(&[&f, &f]).expect("ok");
        assert_eq!(a[0].len(), 256 * 32);
        for (x, y) in a[0].iter().zip(&b[1]) {
            assert!((x - y).abs() < 1e-5);
        }
        assert!(matches!(enc.encode(&[&f[..100]]), Err(EncoderError::FrameSize { index: 0, got: 100 })));
    }
}
