//! Frozen depth encoders: one trait ([`FrameEncoder`]), chosen by name.
//!
//! - [`patch`]: `patch-cnn-v1`, the project's own, and its masked-patch pretraining;
//! - [`vit`]: DeFM's ViT-S/14 (DINOv2-style) and its PyTorch checkpoint loader.

mod frame;
pub mod patch;
pub mod vit;

pub use frame::{EncoderError, FrameEncoder, ENCODER_NAMES, FRAME_H, FRAME_W, GRID};
pub use patch::{patchify, pretrain, PatchCnn, PatchEncoder, PatchEncoderConfig};

use burn::prelude::Device;

/// Loads an encoder chosen by name: `patch-cnn-v1` from a `.bpk` of the project's own, or a
/// ViT (`defm-vit-s14`, `dinov2-vit-s14`) from an official PyTorch checkpoint.
pub fn load_by_name(name: &str, weights: &std::path::Path, device: Device) -> Result<Box<dyn FrameEncoder + Send>, EncoderError> {
    if name == PatchEncoder::NAME {
        return Ok(Box::new(PatchEncoder::load(weights, device)?));
    }
    let cfg = vit::VitConfig::by_name(name).ok_or_else(|| EncoderError::UnknownName(name.into()))?;
    Ok(Box::new(vit::VitEncoder::load_pth(&cfg, weights, device)?))
}
