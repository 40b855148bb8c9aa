//! `sim`: the project's own indoor navigation simulator and benchmark.
//!
//! Sans-IO and deterministic: no threads, no transport, every random choice drawn from an
//! explicit seed. It provides the worlds (procedural floor plans and ROS map_server maps),
//! the paper's depth camera, the robot and its discrete actions, geodesic distances and the
//! shortest-path expert, frontier exploration runs (the spatial-context bags), and the
//! navigation episodes with their metrics.

pub mod bags;
pub mod buildings;
pub mod camera;
pub mod episodes;
pub mod expert;
pub mod explore;
pub mod geodesic;
pub mod grid;
pub mod mapserver;
pub mod mapstats;
pub mod png;
pub mod procgen;
pub mod render;
pub mod rng;
pub mod robot;
pub mod spec;
pub mod world;

pub use camera::{CameraConfig, DepthImage, DepthRenderer, Intrinsics};
pub use episodes::{Episode, EpisodeResult};
pub use geodesic::DistanceField;
pub use robot::{Action, Pose2};
pub use world::{NavGrid, World, ROBOT_RADIUS_M};
