//! `models`: the learned parts of the stack, in Burn 0.22.
//!
//! - [`rope`]: pose RoPE (paper Eq. 2-4) and temporal RoPE;
//! - [`layers`]: attention with rotary embeddings, pre-norm blocks, a fused GRU cell;
//! - [`config`]: planner configurations (architecture, sizes, pose RoPE) and the named ones;
//! - [`planner`]: VNT-PA itself (summarizer, goal-aware context, query read-out, action decoder)
//!   and its loading;
//! - [`decode`]: greedy, ensemble and beam decoding under the loop guard and STOP check a
//!   deployed planner decodes under;
//! - [`encoder`]: the frozen depth encoders: the project's own (and its masked-patch
//!   pretraining) and DeFM's ViT-S/14 with its PyTorch checkpoint loader;
//! - [`flops`]: matmul FLOP counts of the planner's stages (the benchmarks' floor);
//! - [`average`]: weight averaging of a run's checkpoints;
//! - [`imitation`]: a training batch on the host and its loss (Eq. 6), offline and online;
//!
//! Models never see transport messages: inputs are plain slices and tensors.

pub mod average;
pub mod config;
pub mod decode;
pub mod device;
pub mod encoder;
pub mod flops;
pub mod imitation;
pub mod layers;
pub mod params;
pub mod planner;
pub mod rope;

pub use burn;
pub use device::{cpu_device, BackendChoice};
