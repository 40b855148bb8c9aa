//! The nodes' command lines. Each binary in `src/bin/` and `vnt node NAME` run these.

pub mod bridge;
pub mod controller;
pub mod depth_replay;
pub mod encoder;
pub mod foxglove;
pub mod keyframe_filter;
pub mod logger;
pub mod planner;
pub mod play;
pub mod ros2_bridge;
pub mod sim_camera;
pub mod teacher;

/// Runs node `name` with `args` (the first is the program name).
pub fn run(name: &str, args: Vec<std::ffi::OsString>) -> anyhow::Result<()> {
    match name {
        "bridge" => bridge::main_from(args),
        "controller" => controller::main_from(args),
        "depth_replay" => depth_replay::main_from(args),
        "encoder" => encoder::main_from(args),
        "foxglove" => foxglove::main_from(args),
        "keyframe_filter" => keyframe_filter::main_from(args),
        "logger" => logger::main_from(args),
        "planner" => planner::main_from(args),
        "play" => play::main_from(args),
        "ros2_bridge" => ros2_bridge::main_from(args),
        "sim_camera" => sim_camera::main_from(args),
        "teacher" => teacher::main_from(args),
        other => anyhow::bail!("no node {other:?} (nodes: {})", NAMES.join(", ")),
    }
}

pub const NAMES: &[&str] =
    &["bridge", "controller", "depth_replay", "encoder", "foxglove", "keyframe_filter", "logger", "planner", "play", "ros2_bridge", "sim_camera", "teacher"];
