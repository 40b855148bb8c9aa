//! `perception`: what turns a stream of depth frames into spatial-context entries.
//!
//! The keyframe filter of the paper (Sec. III-C, Eq. 5), and the OctoMap-style occupancy
//! map of the classical baseline (Sec. IV-E), with its projection, A* and path follower (`mapplan`). Encoders live in `models`; this crate has no
//! tensor code so that the filter node and data generation stay light.

pub mod keyframe;
pub mod mapplan;
pub mod octomap;

pub use keyframe::{FrameVoxels, KeyframeConfig, KeyframeDecision, KeyframeFilter, VoxelKey};
