//! iceoryx2 shared-memory marking for the wire types.
//!
//! Every type here is `#[repr(C)]`, `Copy` and holds no pointer or heap data, which is what
//! `ZeroCopySend` asks for. The type names are stable and versioned so that two builds that
//! disagree on a layout refuse to connect instead of misreading each other.

use crate::*;
use iceoryx2::prelude::ZeroCopySend;

macro_rules! zero_copy {
    ($($t:ty => $name:literal),* $(,)?) => {
        $(
            // SAFETY: repr(C), Copy, no pointers (see module docs).
            unsafe impl ZeroCopySend for $t {
                unsafe fn type_name() -> &'static str {
                    $name
                }
            }
        )*
    };
}

zero_copy! {
    DepthFrameHeader => "vnt.DepthFrameHeader.v1",
    RobotPose => "vnt.RobotPose.v2",
    Goal => "vnt.Goal.v1",
    ActionChunk => "vnt.ActionChunk.v1",
    KeyframeEmbeddingHeader => "vnt.KeyframeEmbeddingHeader.v1",
    EpisodeEvent => "vnt.EpisodeEvent.v2",
    LogLine => "vnt.LogLine.v1",
    ActionLabel => "vnt.ActionLabel.v1",
}
