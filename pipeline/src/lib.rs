//! `pipeline`: the benchmark built from `sim`, `perception` and `models`.
//!
//! Exploration bags, the fixed validation episode set, keyframe selection and the feature
//! cache, training samples, the imitation training loop and closed-loop evaluation. Every
//! stage is deterministic from its seed and writes plain files under a data directory.

/// The bag and episode files live in `sim` (the stack reads them too).
pub use sim::bags;
pub mod cache;
pub mod dagger;
pub mod eval;
pub mod mapplan;
pub mod plot;

pub mod samples;
pub mod train;

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: {msg}")]
    Format { path: String, msg: String },
    #[error("{path}: not the JSON expected")]
    Json { path: String, source: serde_json::Error },
    #[error(transparent)]
    Image(#[from] sim::png::PngError),
    /// A model's weights or an optimizer's state.
    #[error("{path}")]
    Record { path: String, source: models::burn::store::RecordError },
    /// A feature cache that was never made: a fresh clone has none (`data/cache` is not committed).
    #[error("{index}: no feature cache here; make it with `vnt data features --bags <the bags it encodes> --out {stem}`")]
    NoFeatureCache { index: String, stem: String },
    #[error(transparent)]
    Bags(#[from] sim::bags::BagsError),
    #[error(transparent)]
    Planner(#[from] models::planner::LoadError),
    #[error("planner config")]
    Config(#[from] models::config::ConfigError),
    #[error("encoder")]
    Encoder(#[from] models::encoder::EncoderError),
    #[error(transparent)]
    Train(#[from] train::TrainError),
    #[error("{path}: a {w} x {h} chart has no room for its plot area")]
    ChartTooSmall { path: String, w: u32, h: u32 },
    #[error("merging sample sets needs at least one")]
    NothingToMerge,
    /// An evaluation plan that cannot run.
    #[error("evaluation plan: {field} {reason}")]
    Plan { field: &'static str, reason: &'static str },
    #[error("{encoder}: its tokens do not match the feature cache's ({tokens} x {dim})")]
    EncoderMismatch { encoder: String, tokens: usize, dim: usize },
}

pub type Result<T> = std::result::Result<T, PipelineError>;

pub(crate) fn io_err(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> PipelineError + '_ {
    move |source| PipelineError::Io { path: path.display().to_string(), source }
}

pub(crate) fn write_json<T: serde::Serialize>(path: &std::path::Path, v: &T) -> Result<()> {
    if let Some(p) = path.parent() {
        std::fs::create_dir_all(p).map_err(io_err(p))?;
    }
    let tmp = path.with_extension("tmp");
    let s = serde_json::to_string(v).map_err(|source| PipelineError::Json { path: path.display().to_string(), source })?;
    std::fs::write(&tmp, s).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err(path))
}

pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> Result<T> {
    let s = std::fs::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&s).map_err(|source| PipelineError::Json { path: path.display().to_string(), source })
}
