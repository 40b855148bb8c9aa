//! What every frame encoder shares: the frame and token grid, the trait, the error.

use std::path::PathBuf;

pub const GRID: usize = 16;
pub const FRAME_H: usize = 160;
pub const FRAME_W: usize = 272;

/// The encoders [`super::load_by_name`] knows; the first is the project's own.
pub const ENCODER_NAMES: [&str; 3] = ["patch-cnn-v1", "defm-vit-s14", "dinov2-vit-s14"];

/// What every depth encoder offers the rest of the stack.
pub trait FrameEncoder {
    /// Name and version, recorded in every feature cache.
    fn name(&self) -> &str;
    fn tokens_per_frame(&self) -> usize;
    fn token_dim(&self) -> usize;
    /// Encodes frames of `FRAME_H x FRAME_W` metric depth (0 / NaN = invalid) into
    /// `tokens_per_frame * token_dim` floats each.
    fn encode(&self, frames: &[&[f32]]) -> Result<Vec<Vec<f32>>, EncoderError>;
}

/// Why an encoder did not load or encode; the weights errors name the file.
#[derive(Debug, thiserror::Error)]
pub enum EncoderError {
    #[error("frame {index} has {got} pixels, the encoder takes {FRAME_W} x {FRAME_H} = {}", FRAME_W * FRAME_H)]
    FrameSize { index: usize, got: usize },
    #[error("weights {}", path.display())]
    Record { path: PathBuf, source: burn::store::RecordError },
    #[error("checkpoint {}", path.display())]
    Checkpoint { path: PathBuf, source: burn::store::PytorchStoreError },
    #[error("checkpoint {}: {msg}", path.display())]
    Tensors { path: PathBuf, msg: String },
    #[error("encoder {name}: {msg}")]
    Config { name: String, msg: String },
    #[error("unknown encoder {0:?}: expected one of {ENCODER_NAMES:?}")]
    UnknownName(String),
}
