//! `messages`: the wire types of the stack. Plain data only: `#[repr(C)]`, `Copy`, no
//! pointers or heap, so that a header can live in shared memory in front of its slice
//! payload (iceoryx2 user header + slice) and be copied byte for byte onto the network.
//!
//! Conventions: REP 103 frames (x forward, y left, z up; optical frames z forward, x right,
//! y down), SI units with the unit in the field name, depth as REP 118 (`f32` metres along
//! the optical axis; 0 or NaN = invalid).

pub mod codec;
mod types;

pub use codec::{decode, encode, WireError, WireMessage};
pub use types::*;

use std::marker::PhantomData;

/// A typed topic: publisher and subscriber of `Topic<T>` cannot disagree on `T`.
pub struct Topic<T: ?Sized> {
    pub name: &'static str,
    _t: PhantomData<fn() -> T>,
}

impl<T: ?Sized> Topic<T> {
    pub const fn new(name: &'static str) -> Self {
        Self { name, _t: PhantomData }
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
        write!(f, "Topic({})", self.name)
    }
}

/// The stack's topics.
pub mod topics {
    use super::*;
    pub const DEPTH: Topic<DepthFrameHeader> = Topic::new("camera/depth");
    pub const KEYFRAMES: Topic<DepthFrameHeader> = Topic::new("perception/keyframes");
    pub const EMBEDDINGS: Topic<KeyframeEmbeddingHeader> = Topic::new("perception/embeddings");
    pub const ROBOT_POSE: Topic<RobotPose> = Topic::new("robot/pose");
    pub const GOAL: Topic<Goal> = Topic::new("planner/goal");
    pub const ACTIONS: Topic<ActionChunk> = Topic::new("planner/actions");
    pub const EPISODE_EVENTS: Topic<EpisodeEvent> = Topic::new("controller/episodes");
}
