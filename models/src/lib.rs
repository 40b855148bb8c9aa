//! `models`: the learned parts of the stack, in Burn 0.22.
//!
//! - [`rope`]: pose RoPE (paper Eq. 2-4) and temporal RoPE;
//! - [`layers`]: attention with rotary embeddings, pre-norm blocks, a fused GRU cell;
//! - [`config`]: planner configurations (architecture, sizes, pose RoPE) and the named ones;
//! - [`planner`]: VNT-PA itself (summarizer, goal-aware context, query read-out, action decoder)
//!   and its loading;
//! - [`decode`]: the loop guard and STOP check a deployed planner decodes under;
//! - [`encoder`]: the project's small frozen depth encoder and its masked-patch pretraining.
//! - [`ensemble`]: the test-time rotation ensemble;
//! - [`beam`]: beam search over the action chunk;
//! - [`flops`]: matmul FLOP counts of the planner's stages (the benchmarks' floor);
//! - [`average`]: weight averaging of a run's checkpoints;
//! - [`vit`]: DeFM's ViT-S/14 (DINOv2-style) encoder and its PyTorch checkpoint loader.
//!
//! Models never see transport messages: inputs are plain slices and tensors.

pub mod average;
pub mod beam;
pub mod config;
pub mod decode;
pub mod device;
pub mod encoder;
pub mod ensemble;
pub mod flops;
pub mod layers;
pub mod params;
pub mod planner;
pub mod rope;
pub mod vit;

pub use burn;
pub use device::{cpu_device, BackendChoice};
