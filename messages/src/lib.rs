//! `messages`: the wire types of the stack. Plain data only: `#[repr(C)]`, `Copy`, no
//! pointers or heap, so that a header can live in shared memory in front of its slice
//! payload (iceoryx2 user header + slice) and be copied byte for byte onto the network.
//!
//! Conventions: REP 103 frames (x forward, y left, z up; optical frames z forward, x right,
//! y down), SI units with the unit in the field name, depth as REP 118 (`f32` metres along
//! the optical axis; 0 or NaN = invalid).

pub mod codec;
mod types;
#[cfg(feature = "zero-copy")]
mod zero_copy;

pub use codec::{decode, encode, WireError, WireMessage};
pub use types::*;

use std::marker::PhantomData;

/// How a topic treats a slow subscriber.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Qos {
    /// Sensor streams: the newest sample wins, old ones are dropped (depth, pose).
    Stream,
    /// Commands and events: a deep queue, nothing dropped while the subscriber keeps up
    /// within it (goals, action chunks, episode events).
    Command,
}

/// A typed topic: publisher and subscriber of `Topic<T>` cannot disagree on `T`.
pub struct Topic<T: ?Sized> {
    pub name: &'static str,
    pub qos: Qos,
    _t: PhantomData<fn() -> T>,
}

impl<T: ?Sized> Topic<T> {
    pub const fn stream(name: &'static str) -> Self {
        Self { name, qos: Qos::Stream, _t: PhantomData }
    }
    pub const fn command(name: &'static str) -> Self {
        Self { name, qos: Qos::Command, _t: PhantomData }
    }
    /// The same type and QoS under another name (a remapped or namespaced topic).
    pub fn renamed(self, name: &'static str) -> Self {
        Self { name, ..self }
    }
}

impl<T: ?Sized> Clone for Topic<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T: ?Sized> Copy for Topic<T> {}

impl<T: ?Sized> std::fmt::Debug for Topic<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Topic({}, {:?})", self.name, self.qos)
    }
}

/// Message type names, as `WireMessage::NAME`.
pub const TYPE_NAMES: &[&str] = &["DepthFrame", "RobotPose", "Goal", "ActionChunk", "KeyframeEmbedding", "EpisodeEvent", "LogLine", "ActionLabel"];

/// The message type of topic `name`: a standard topic's own (a `declared` type must agree),
/// or `declared` for any other topic. The error says what is wrong, for manifests and
/// command lines alike.
pub fn topic_type(name: &str, declared: Option<&str>) -> Result<&'static str, String> {
    let known = topics::ALL.iter().find(|(n, _, _)| *n == name).map(|(_, t, _)| *t);
    match (declared, known) {
        (Some(d), Some(k)) if d != k => Err(format!("topic {name} carries {k}, not {d}")),
        (_, Some(k)) => Ok(k),
        (Some(d), None) => {
            TYPE_NAMES.iter().find(|k| **k == d).copied().ok_or_else(|| format!("topic {name}: unknown message type {d} (known: {})", TYPE_NAMES.join(", ")))
        }
        (None, None) => Err(format!("topic {name} is not a standard topic: declare its type as \"{name}:TYPE\"")),
    }
}

/// The stack's topics.
pub mod topics {
    use super::*;
    pub const DEPTH: Topic<DepthFrameHeader> = Topic::stream("camera/depth");
    /// Keyframes are a set the planner accumulates: none may be dropped.
    pub const KEYFRAMES: Topic<DepthFrameHeader> = Topic::command("perception/keyframes");
    pub const EMBEDDINGS: Topic<KeyframeEmbeddingHeader> = Topic::command("perception/embeddings");
    /// Keyframe embeddings of other robots (imported by the bridge), in the same world frame.
    pub const SHARED_EMBEDDINGS: Topic<KeyframeEmbeddingHeader> = Topic::command("perception/shared_embeddings");
    pub const ROBOT_POSE: Topic<RobotPose> = Topic::stream("robot/pose");
    pub const GOAL: Topic<Goal> = Topic::command("planner/goal");
    /// Goals an operator asks for (RViz's or Foxglove's goal tool, through `ros2_bridge`): a
    /// live controller runs an episode for each.
    pub const GOAL_REQUEST: Topic<Goal> = Topic::command("operator/goal");
    pub const ACTIONS: Topic<ActionChunk> = Topic::command("planner/actions");
    pub const EPISODE_EVENTS: Topic<EpisodeEvent> = Topic::command("controller/episodes");
    /// Discrete actions for the robot base, executed in order (`len` >= 1).
    pub const ROBOT_ACTION: Topic<ActionChunk> = Topic::command("robot/action");
    /// Simulation only: teleport the robot (start of an episode).
    pub const ROBOT_RESET: Topic<RobotPose> = Topic::command("robot/reset");
    /// A teacher's expert chunks for the states the robot visited (see [`ActionLabel`]).
    pub const LABELS: Topic<ActionLabel> = Topic::command("planner/labels");
    /// Every line the stack's nodes write to their output, published by the launcher.
    pub const LOG: Topic<LogLine> = Topic::command("log");

    /// Every topic of the stack: name, message type name and QoS (for manifests and tools).
    pub const ALL: &[(&str, &str, Qos)] = &[
        (DEPTH.name, "DepthFrame", Qos::Stream),
        (KEYFRAMES.name, "DepthFrame", Qos::Command),
        (EMBEDDINGS.name, "KeyframeEmbedding", Qos::Command),
        (SHARED_EMBEDDINGS.name, "KeyframeEmbedding", Qos::Command),
        (ROBOT_POSE.name, "RobotPose", Qos::Stream),
        (GOAL.name, "Goal", Qos::Command),
        (GOAL_REQUEST.name, "Goal", Qos::Command),
        (ACTIONS.name, "ActionChunk", Qos::Command),
        (EPISODE_EVENTS.name, "EpisodeEvent", Qos::Command),
        (ROBOT_ACTION.name, "ActionChunk", Qos::Command),
        (ROBOT_RESET.name, "RobotPose", Qos::Command),
        (LOG.name, "LogLine", Qos::Command),
        (LABELS.name, "ActionLabel", Qos::Command),
    ];
}
