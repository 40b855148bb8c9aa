//! Planner configurations: the architecture, its sizes and pose RoPE, as saved beside
//! every set of weights (`NAME.json`), and the named configs `vnt train --config` offers.

use crate::rope::PoseRopeConfig;
use serde::{Deserialize, Serialize};

pub const N_ACTIONS: usize = 4;
pub(crate) const START_TOKEN: i64 = N_ACTIONS as i64;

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

/// How the baselines' poses become input features (VNT-PA has none: its poses are rotary).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseEncoding {
    /// A linear map of (0.1 x, 0.1 y, cos psi, sin psi): the first baselines' encoding, and
    /// the value of every named config (VNT-PA's is unused, and its saved configs stay as
    /// they were; a config without the field reads as this). Attention between two such tokens
    /// cannot express their distance, only products of absolute coordinates.
    #[default]
    Linear,
    /// A linear map of sinusoids at pose RoPE's own frequencies: cos and sin of omega_m x and
    /// omega_m y, and of m psi (m = 1..n). The same information RoPE gives VNT-PA, stamped
    /// absolutely: a dot product of two such features is a sum of cos(omega_m (x_i - x_j)),
    /// as with sinusoidal position embeddings, so relative pose is within one layer's reach.
    /// `vnt train`'s default for every baseline.
    Fourier,
}

/// What sits between the summarizer and the action decoder.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Arch {
    /// The goal-aware context (`l_map` bidirectional blocks) read by a query token
    /// (`l_read` cross-attention blocks): VNT-PA, VNT-TA and VNT-PF.
    #[default]
    Vnt,
    /// A decoder-only transformer of `l_map + l_read` blocks with temporal RoPE and a causal
    /// mask over goal, keyframes in exploration order, and the query appended last.
    Causal,
    /// Two stacked LSTM layers of `2 d` units integrate goal and keyframes into a fixed-size
    /// state that the query reads through `l_read` MLP blocks.
    Lstm,
    /// [`Arch::Lstm`] with SRU cells ([`crate::layers::LstmCell`]).
    Sru,
}

impl Arch {
    pub const NAMES: [&'static str; 4] = ["vnt", "causal", "lstm", "sru"];

    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "vnt" => Self::Vnt,
            "causal" => Self::Causal,
            "lstm" => Self::Lstm,
            "sru" => Self::Sru,
            _ => return None,
        })
    }

    pub(crate) fn recurrent(self) -> bool {
        matches!(self, Self::Lstm | Self::Sru)
    }
}

/// Stacked recurrent layers of the recurrent baselines.
pub const RNN_LAYERS: usize = 2;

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
    #[serde(default)]
    pub arch: Arch,
    /// The baselines' pose features ([`PoseEncoding`]); unused by VNT-PA.
    #[serde(default)]
    pub pose_encoding: PoseEncoding,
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
            arch: Arch::Vnt,
            // VNT-PA has no pose features; `vnt train` picks Fourier for the baselines.
            pose_encoding: PoseEncoding::Linear,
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
            rope: PoseRopeConfig::paper(8),
            ..Self::paper()
        }
    }

    /// `cpu` plus positional embeddings and 6 heads in the summarizer's pooling and the
    /// training-only geodesic heads (an experiment that did worse than `cpu`; see the model
    /// card).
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
        Self { name: "cpu-wide".into(), heads: 6, l_read: 3, summarizer_heads: 6, summarizer_pos: true, rope: PoseRopeConfig::paper(4), ..Self::cpu() }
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

    /// `cpu-rv` with pose RoPE stretched to buildings: base 600 puts the longest wavelength at
    /// 190 m, twice the largest building of the generator, so relative poses across a whole
    /// building no longer alias (`cpu-rv` wraps at half of 49.7 m). The highest frequency is
    /// kept, as NTK-aware RoPE scaling does, so `cpu-rv` weights can start it
    /// ([`PlannerConfig::same_parameters`]).
    pub fn cpu_rv_bld() -> Self {
        Self { name: "cpu-rv-bld".into(), rope: PoseRopeConfig { base: 600.0, ..PoseRopeConfig::paper(4) }, ..Self::cpu_rv() }
    }

    /// Whether weights of `other` fit this config: the same architecture and sizes, with at
    /// most the name and the RoPE frequencies (not their number) different, since RoPE has no
    /// parameters.
    pub fn same_parameters(&self, other: &Self) -> bool {
        let strip = |c: &Self| Self { name: String::new(), rope: PoseRopeConfig { scale_m: 0.0, base: 0.0, ..c.rope }, ..c.clone() };
        strip(self) == strip(other)
    }

    pub const NAMES: [&'static str; 7] = ["paper", "cpu", "cpu-aux", "cpu-wide", "cpu-scan", "cpu-rv", "cpu-rv-bld"];

    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "cpu" => Some(Self::cpu()),
            "cpu-aux" => Some(Self::cpu_aux()),
            "cpu-wide" => Some(Self::cpu_wide()),
            "cpu-scan" => Some(Self::cpu_scan()),
            "cpu-rv" => Some(Self::cpu_rv()),
            "cpu-rv-bld" => Some(Self::cpu_rv_bld()),
            _ => None,
        }
    }

    /// Hidden units of each recurrent layer (sized so that the recurrent baselines have
    /// about as many trainable parameters as the transformers).
    pub fn rnn_hidden(&self) -> usize {
        2 * self.d_model
    }

    /// Whether keyframe, goal and robot poses enter as input features: every baseline's,
    /// never VNT-PA's.
    pub fn pose_as_feature(&self) -> bool {
        self.arch != Arch::Vnt || self.positional != Positional::Pose
    }

    /// Inputs of the pose feature's linear map.
    pub fn pose_feature_inputs(&self) -> usize {
        match self.pose_encoding {
            PoseEncoding::Linear => 4,
            PoseEncoding::Fourier => 6 * self.rope.n,
        }
    }

    /// The paper's name for the planner this config describes (Table I's row label).
    pub fn method_label(&self) -> String {
        let base = match (self.arch, self.positional) {
            (Arch::Vnt, Positional::Pose) => "VNT-PA",
            (Arch::Vnt, Positional::Temporal) => "VNT-TA",
            (Arch::Vnt, Positional::Feature) => "VNT-PF",
            (Arch::Causal, _) => "Causal Transformer",
            (Arch::Lstm, _) => "LSTM",
            (Arch::Sru, _) => "SRU",
        };
        if self.poses_only {
            format!("{base} (poses only)")
        } else {
            base.to_string()
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let d_model = self.d_model;
        if !d_model.is_multiple_of(self.heads) {
            return Err(ConfigError::Heads { d_model, heads: self.heads });
        }
        if d_model / self.heads != self.rope.head_dim() {
            return Err(ConfigError::HeadDim { head_dim: d_model / self.heads, rope: self.rope.head_dim() });
        }
        if !d_model.is_multiple_of(self.summarizer_heads) {
            return Err(ConfigError::SummarizerHeads { d_model, heads: self.summarizer_heads });
        }
        if self.execute == 0 || self.execute > self.horizon {
            return Err(ConfigError::Execute { execute: self.execute, horizon: self.horizon });
        }
        Ok(())
    }
}

/// A planner config whose sizes do not fit together.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    #[error("d_model {d_model} is not a multiple of heads {heads}")]
    Heads { d_model: usize, heads: usize },
    #[error("head dim {head_dim} must equal pose RoPE's 6n = {rope}")]
    HeadDim { head_dim: usize, rope: usize },
    #[error("d_model {d_model} is not a multiple of summarizer_heads {heads}")]
    SummarizerHeads { d_model: usize, heads: usize },
    #[error("execute h = {execute} must be in 1..=H = {horizon}")]
    Execute { execute: usize, horizon: usize },
}
