//! Records topics into an MCAP file that Foxglove opens: depth frames as
//! `foxglove.RawImage` (`32FC1`, metres) with a `foxglove.CameraCalibration` beside each,
//! robot poses as `foxglove.PoseInFrame`, the camera's and the robot's poses as
//! `foxglove.FrameTransforms` on `tf` (map -> base_link, map -> camera_optical), everything
//! else as JSON with a JSON schema. Messages go into compressed chunks as they fill, so a
//! crash loses at most the chunk being written; a clean stop writes the summary and footer.
//!
//! The log is lossless: every body carries `vnt_wire`, the base64 of the message's header in
//! the `messages::codec` wire format, and its payload (depth pixels, embedding floats) in
//! `data`; the wire header followed by the decoded `data` is the message's wire frame, bit
//! for bit (`vnt play` publishes it again). The MCAP `sequence` is the message's own.

mod error;
mod read;
mod schemas;
#[cfg(test)]
mod tests;
mod write;

pub use error::LogError;
pub use read::{for_each_recorded, info, recover, LogInfo, Recorded, Salvage};
pub use schemas::*;
pub use write::{GapCounter, McapLog, TopicGaps};
