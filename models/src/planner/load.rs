//! Loading a planner with the config it was trained with.

use super::VntPa;
use crate::config::{ConfigError, PlannerConfig};
use burn::module::Module;
use burn::prelude::*;
use burn::store::RecordError;
use std::path::{Path, PathBuf};

/// Why a planner did not load; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("cannot read {}, the config of {}", path.display(), weights.display())]
    Read { path: PathBuf, weights: PathBuf, source: std::io::Error },
    #[error("{}: not a JSON training record", path.display())]
    Json { path: PathBuf, source: serde_json::Error },
    #[error("{}: no `planner` field", path.display())]
    NoPlanner { path: PathBuf },
    #[error("{}: field `planner`", path.display())]
    Field { path: PathBuf, source: serde_json::Error },
    #[error("{}: field `planner`", path.display())]
    Invalid { path: PathBuf, source: ConfigError },
    #[error("weights {}", path.display())]
    Weights { path: PathBuf, source: RecordError },
}

/// The config a weights file was trained with: `NAME.json` next to `NAME.bpk` (shipped
/// weights) or `state.json` in a training run directory (`model.bpk`); its `planner` field.
pub fn config_for_weights(weights: &Path) -> Result<PlannerConfig, LoadError> {
    let path = sidecar_of(weights);
    let text = std::fs::read_to_string(&path).map_err(|source| LoadError::Read { path: path.clone(), weights: weights.into(), source })?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|source| LoadError::Json { path: path.clone(), source })?;
    let planner = v.get("planner").ok_or_else(|| LoadError::NoPlanner { path: path.clone() })?;
    let cfg: PlannerConfig = serde_json::from_value(planner.clone()).map_err(|source| LoadError::Field { path: path.clone(), source })?;
    cfg.validate().map_err(|source| LoadError::Invalid { path, source })?;
    Ok(cfg)
}

/// Where the training record of `weights` lives (see [`config_for_weights`]).
pub fn sidecar_of(weights: &Path) -> PathBuf {
    let sidecar = weights.with_extension("json");
    if sidecar.exists() {
        sidecar
    } else {
        weights.with_file_name("state.json")
    }
}

impl VntPa {
    /// Loads weights with the config they were trained with (see [`config_for_weights`]).
    pub fn load(weights: &Path, dev: &Device) -> Result<Self, LoadError> {
        let cfg = config_for_weights(weights)?;
        VntPa::new(&cfg, dev).try_load_file(weights).map_err(|source| LoadError::Weights { path: weights.into(), source })
    }
}
