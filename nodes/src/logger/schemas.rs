//! How each message looks in the log: Foxglove schemas, JSON bodies with the wire frame
//! in base64, and the transforms and calibrations written beside them.

use messages::{ActionChunk, DepthFrameHeader, EpisodeEvent, Goal, KeyframeEmbeddingHeader, RobotPose};
use serde_json::{json, Value};

/// Standard base64 (RFC 4648) with padding, as Foxglove expects for JSON `bytes` fields.
pub fn base64(bytes: &[u8]) -> String {
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    base64_into(bytes, &mut out);
    out
}

/// Appends the base64 of `bytes` to `out` (standard alphabet, padded).
pub fn base64_into(bytes: &[u8], out: &mut String) {
    use base64::Engine as _;
    base64::engine::general_purpose::STANDARD.encode_string(bytes, out);
}

/// Decodes standard base64 with padding; the error says where it is malformed.
pub fn base64_decode(text: &str) -> Result<Vec<u8>, String> {
    let b = text.as_bytes();
    if !b.len().is_multiple_of(4) {
        return Err(format!("base64 of {} characters is not a whole number of 4-character groups", b.len()));
    }
    let val = |c: u8, at: usize| -> Result<u32, String> {
        Ok(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return Err(format!("base64: character {:?} at {at}", c as char)),
        } as u32)
    };
    let mut out = Vec::with_capacity(b.len() / 4 * 3);
    for (g, q) in b.chunks(4).enumerate() {
        let last = g == b.len() / 4 - 1;
        let pad = q.iter().rev().take_while(|&&c| c == b'=').count();
        if pad > 2 || (pad > 0 && !last) {
            return Err(format!("base64: padding inside the text at group {g}"));
        }
        let mut n = 0u32;
        for (i, &c) in q.iter().enumerate() {
            n = n << 6 | if i >= 4 - pad { 0 } else { val(c, g * 4 + i)? };
        }
        let bytes = [(n >> 16) as u8, (n >> 8) as u8, n as u8];
        out.extend_from_slice(&bytes[..3 - pad]);
    }
    Ok(out)
}

pub(super) fn time(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

pub(super) fn pose_json(p: &messages::Pose3) -> Value {
    let [x, y, z] = p.position_m;
    let [qx, qy, qz, qw] = p.orientation_xyzw;
    json!({"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}})
}

/// A message rendered for the log: schema name, schema, JSON body.
pub trait Loggable {
    const SCHEMA: &'static str;
    fn schema() -> Value;
    fn to_json(&self, payload: &[f32]) -> Value;
    /// The JSON body as text; types with large payloads write it directly.
    fn write_json(&self, payload: &[f32], out: &mut String) {
        out.push_str(&self.to_json(payload).to_string());
    }
    fn header(&self) -> &messages::Header;
    fn stamp_ns(&self) -> u64 {
        self.header().stamp_ns
    }
    /// The publisher's sequence number (gaps = messages this logger did not get).
    fn seq(&self) -> u64 {
        self.header().seq
    }
    /// Messages derived from this one for Foxglove's panels (calibration, transforms), each
    /// on its own topic.
    fn derived(&self, _topic: &str) -> Vec<Derived> {
        vec![]
    }
    /// The pose this message adds to its topic's path (`TOPIC/path`), for robot poses.
    fn path_pose(&self) -> Option<messages::Pose3> {
        None
    }
    /// Which numbering `seq` belongs to, where several publishers share one topic and number
    /// their messages independently: gaps are counted within a stream, never across.
    fn seq_stream(&self) -> u8 {
        0
    }
}

/// A message the logger writes beside a logged one.
pub struct Derived {
    pub topic: String,
    pub schema_name: &'static str,
    pub schema: fn() -> Value,
    pub body: Value,
}

/// The orientation of a camera's optical frame in the world, from the camera's pose
/// (`world_from_camera`, x forward): what Foxglove needs to place its depth.
pub fn world_from_optical(world_from_camera: &messages::Pose3) -> [f64; 4] {
    crate::frames::world_from_optical(world_from_camera.orientation_xyzw)
}

/// The camera matrix K and projection P of `k` in ROS's pixel convention (a pixel's centre
/// at integer coordinates; `messages` puts it at +0.5), row-major.
pub fn ros_camera_matrices(k: &messages::CameraIntrinsics) -> ([f64; 9], [f64; 12]) {
    let (cx, cy) = (k.cx - 0.5, k.cy - 0.5);
    ([k.fx, 0.0, cx, 0.0, k.fy, cy, 0.0, 0.0, 1.0], [k.fx, 0.0, cx, 0.0, 0.0, k.fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])
}

pub(super) fn transform_json(stamp_ns: u64, parent: &str, child: &str, t: [f64; 3], q: [f64; 4]) -> Value {
    json!({"timestamp": time(stamp_ns), "parent_frame_id": parent, "child_frame_id": child,
           "translation": {"x": t[0], "y": t[1], "z": t[2]}, "rotation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}})
}

pub(super) fn frame_transforms_schema() -> Value {
    let xyz = json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}});
    let q = json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}, "w": {"type": "number"}}});
    let tf = json!({"type": "object", "properties": {"timestamp": time_schema(), "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"}, "translation": xyz, "rotation": q}});
    json!({"title": "foxglove.FrameTransforms", "type": "object", "properties": {"transforms": {"type": "array", "items": tf}}})
}

pub(super) fn camera_calibration_schema() -> Value {
    let nums = json!({"type": "array", "items": {"type": "number"}});
    json!({"title": "foxglove.CameraCalibration", "type": "object", "properties": {"timestamp": time_schema(), "frame_id": {"type": "string"},
        "width": {"type": "integer"}, "height": {"type": "integer"}, "distortion_model": {"type": "string"}, "D": nums, "K": nums, "R": nums, "P": nums}})
}

pub(super) fn grid_schema() -> Value {
    let field = json!({"type": "object", "properties": {"name": {"type": "string"}, "offset": {"type": "integer"}, "type": {"type": "integer"}}});
    json!({"title": "foxglove.Grid", "type": "object", "properties": {"timestamp": time_schema(), "frame_id": {"type": "string"}, "pose": pose_schema(),
        "column_count": {"type": "integer"}, "cell_size": {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}}},
        "row_stride": {"type": "integer"}, "cell_stride": {"type": "integer"}, "fields": {"type": "array", "items": field},
        "data": {"type": "string", "contentEncoding": "base64"}}})
}

/// The transforms topic (`/tf` in ROS).
pub const TF_TOPIC: &str = "tf";
pub(super) fn time_schema() -> Value {
    json!({"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}})
}

pub(super) fn pose_schema() -> Value {
    let xyz = json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}});
    let q = json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}, "w": {"type": "number"}}});
    json!({"type": "object", "properties": {"position": xyz, "orientation": q}})
}

impl Loggable for DepthFrameHeader {
    const SCHEMA: &'static str = "foxglove.RawImage";
    fn schema() -> Value {
        json!({"title": "foxglove.RawImage", "type": "object", "properties": {
            "timestamp": time_schema(), "frame_id": {"type": "string"}, "width": {"type": "integer"}, "height": {"type": "integer"},
            "encoding": {"type": "string"}, "step": {"type": "integer"}, "data": {"type": "string", "contentEncoding": "base64"}}})
    }
    fn to_json(&self, payload: &[f32]) -> Value {
        let bytes: Vec<u8> = payload.iter().flat_map(|v| v.to_le_bytes()).collect();
        json!({"timestamp": time(self.header.stamp_ns), "frame_id": self.header.frame_id.as_str(), "width": self.intrinsics.width,
               "height": self.intrinsics.height, "encoding": "32FC1", "step": self.intrinsics.width * 4, "data": base64(&bytes)})
    }
    /// The same body as `to_json`, without building a 232 kB `Value` and copying it twice:
    /// depth is most of the logger's work.
    fn write_json(&self, payload: &[f32], out: &mut String) {
        use std::fmt::Write as _;
        let t = self.header.stamp_ns;
        let frame = serde_json::to_string(self.header.frame_id.as_str()).unwrap_or_else(|_| "\"\"".into());
        let _ = write!(
            out,
            r#"{{"timestamp":{{"sec":{},"nsec":{}}},"frame_id":{frame},"width":{},"height":{},"encoding":"32FC1","step":{},"data":""#,
            t / 1_000_000_000,
            t % 1_000_000_000,
            self.intrinsics.width,
            self.intrinsics.height,
            self.intrinsics.width * 4
        );
        let mut bytes = Vec::with_capacity(payload.len() * 4);
        for v in payload {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        base64_into(&bytes, out);
        out.push_str("\"}");
    }
    fn header(&self) -> &messages::Header {
        &self.header
    }
    /// The calibration on `TOPIC/calibration`, with the principal point in ROS's convention
    /// (a pixel's centre at integer coordinates; `messages` puts it at +0.5), and the optical
    /// frame's pose in the map on `tf`.
    fn derived(&self, topic: &str) -> Vec<Derived> {
        let k = &self.intrinsics;
        let frame = self.header.frame_id.as_str();
        let stamp = self.header.stamp_ns;
        let (km, p) = ros_camera_matrices(k);
        let calibration = json!({"timestamp": time(stamp), "frame_id": frame, "width": k.width, "height": k.height, "distortion_model": "plumb_bob",
            "D": [0.0, 0.0, 0.0, 0.0, 0.0], "K": km, "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], "P": p});
        let q = world_from_optical(&self.world_from_camera);
        let tf = json!({"transforms": [transform_json(stamp, "map", frame, self.world_from_camera.position_m, q)]});
        vec![
            Derived { topic: format!("{topic}/calibration"), schema_name: "foxglove.CameraCalibration", schema: camera_calibration_schema, body: calibration },
            Derived { topic: TF_TOPIC.into(), schema_name: "foxglove.FrameTransforms", schema: frame_transforms_schema, body: tf },
        ]
    }
}

pub(super) fn pose_in_frame_schema() -> Value {
    json!({"title": "foxglove.PoseInFrame", "type": "object", "properties": {"timestamp": time_schema(), "frame_id": {"type": "string"}, "pose": pose_schema()}})
}

pub(super) fn poses_in_frame_schema() -> Value {
    json!({"title": "foxglove.PosesInFrame", "type": "object", "properties": {"timestamp": time_schema(), "frame_id": {"type": "string"}, "poses": {"type": "array", "items": pose_schema()}}})
}

/// The poses a chunk of discrete actions visits from `start`, without collisions: the plan
/// as the planner meant it.
pub fn dead_reckon(start: &messages::Pose3, actions: &[u8]) -> Vec<messages::Pose3> {
    let [mut x, mut y, z] = start.position_m;
    let mut yaw = start.yaw();
    let mut poses = vec![*start];
    for &a in actions {
        match a {
            messages::ACTION_FORWARD => {
                x += sim::robot::FORWARD_STEP_M * yaw.cos();
                y += sim::robot::FORWARD_STEP_M * yaw.sin();
            }
            messages::ACTION_TURN_LEFT => yaw += sim::robot::TURN_ANGLE_RAD,
            messages::ACTION_TURN_RIGHT => yaw -= sim::robot::TURN_ANGLE_RAD,
            _ => break,
        }
        poses.push(messages::Pose3::planar(x, y, z, yaw));
    }
    poses
}

impl Loggable for RobotPose {
    const SCHEMA: &'static str = "foxglove.PoseInFrame";
    fn schema() -> Value {
        pose_in_frame_schema()
    }
    fn to_json(&self, _: &[f32]) -> Value {
        json!({"timestamp": time(self.header.stamp_ns), "frame_id": "map", "pose": pose_json(&self.world_from_base)})
    }
    fn header(&self) -> &messages::Header {
        &self.header
    }
    fn path_pose(&self) -> Option<messages::Pose3> {
        Some(self.world_from_base)
    }
    fn derived(&self, _topic: &str) -> Vec<Derived> {
        let child = self.header.frame_id.as_str();
        let child = if child.is_empty() { "base_link" } else { child };
        let tf = transform_json(self.header.stamp_ns, "map", child, self.world_from_base.position_m, self.world_from_base.orientation_xyzw);
        vec![Derived { topic: TF_TOPIC.into(), schema_name: "foxglove.FrameTransforms", schema: frame_transforms_schema, body: json!({"transforms": [tf]}) }]
    }
}

impl Loggable for Goal {
    const SCHEMA: &'static str = "vnt.Goal";
    fn schema() -> Value {
        json!({"title": "vnt.Goal", "type": "object", "properties": {"seq": {"type": "integer"}, "timestamp": time_schema(), "goal_id": {"type": "integer"}, "position_m": {"type": "array", "items": {"type": "number"}}}})
    }
    fn to_json(&self, _: &[f32]) -> Value {
        json!({"seq": self.header.seq, "timestamp": time(self.header.stamp_ns), "goal_id": self.goal_id, "position_m": self.position_m})
    }
    fn header(&self) -> &messages::Header {
        &self.header
    }
    /// The goal as a pose in the map on `TOPIC/pose`, for the 3-D panel.
    fn derived(&self, topic: &str) -> Vec<Derived> {
        let p = messages::Pose3::planar(self.position_m[0], self.position_m[1], 0.0, 0.0);
        let body = json!({"timestamp": time(self.header.stamp_ns), "frame_id": "map", "pose": pose_json(&p)});
        vec![Derived { topic: format!("{topic}/pose"), schema_name: "foxglove.PoseInFrame", schema: pose_in_frame_schema, body }]
    }
}

impl Loggable for ActionChunk {
    const SCHEMA: &'static str = "vnt.ActionChunk";
    fn schema() -> Value {
        json!({"title": "vnt.ActionChunk", "type": "object", "properties": {"seq": {"type": "integer"}, "timestamp": time_schema(), "goal_id": {"type": "integer"},
               "world_from_base": pose_schema(), "actions": {"type": "array", "items": {"type": "string", "enum": ["STOP", "FORWARD", "TURN_LEFT", "TURN_RIGHT"]}}}})
    }
    fn to_json(&self, _: &[f32]) -> Value {
        let names: Vec<&str> = self.actions().iter().map(|&a| ["STOP", "FORWARD", "TURN_LEFT", "TURN_RIGHT"].get(a as usize).copied().unwrap_or("?")).collect();
        json!({"seq": self.header.seq, "timestamp": time(self.header.stamp_ns), "goal_id": self.goal_id, "world_from_base": pose_json(&self.world_from_base), "actions": names})
    }
    fn header(&self) -> &messages::Header {
        &self.header
    }
    /// The chunk as the poses it visits (dead-reckoned from the pose it was planned from) on
    /// `TOPIC/plan`.
    fn derived(&self, topic: &str) -> Vec<Derived> {
        let poses: Vec<Value> = dead_reckon(&self.world_from_base, self.actions()).iter().map(pose_json).collect();
        let body = json!({"timestamp": time(self.header.stamp_ns), "frame_id": "map", "poses": poses});
        vec![Derived { topic: format!("{topic}/plan"), schema_name: "foxglove.PosesInFrame", schema: poses_in_frame_schema, body }]
    }
}

impl Loggable for KeyframeEmbeddingHeader {
    const SCHEMA: &'static str = "vnt.KeyframeEmbedding";
    fn schema() -> Value {
        json!({"title": "vnt.KeyframeEmbedding", "type": "object", "properties": {"seq": {"type": "integer"}, "timestamp": time_schema(), "frame_seq": {"type": "integer"},
               "world_from_camera": pose_schema(), "tokens": {"type": "integer"}, "dim": {"type": "integer"}, "encoder": {"type": "string"}, "data": {"type": "string", "contentEncoding": "base64"}}})
    }
    /// The tokens go in `data` (little-endian `f32`, base64), so a replay needs no encoder.
    fn to_json(&self, payload: &[f32]) -> Value {
        let bytes: Vec<u8> = payload.iter().flat_map(|v| v.to_le_bytes()).collect();
        json!({"seq": self.header.seq, "timestamp": time(self.header.stamp_ns), "frame_seq": self.frame_seq, "world_from_camera": pose_json(&self.world_from_camera),
               "tokens": self.tokens, "dim": self.dim, "encoder": self.encoder.as_str(), "data": base64(&bytes)})
    }
    fn header(&self) -> &messages::Header {
        &self.header
    }
}

impl Loggable for EpisodeEvent {
    const SCHEMA: &'static str = "vnt.EpisodeEvent";
    fn schema() -> Value {
        json!({"title": "vnt.EpisodeEvent", "type": "object", "properties": {"timestamp": time_schema(), "goal_id": {"type": "integer"}, "kind": {"type": "string"},
               "success": {"type": "boolean"}, "steps": {"type": "integer"}, "spl": {"type": "number"}, "path_length_m": {"type": "number"}, "geodesic_m": {"type": "number"}}})
    }
    fn to_json(&self, _: &[f32]) -> Value {
        json!({"timestamp": time(self.header.stamp_ns), "goal_id": self.goal_id, "kind": format!("{:?}", self.kind), "success": self.success,
               "steps": self.steps, "spl": self.spl, "path_length_m": self.path_length_m, "geodesic_m": self.geodesic_m})
    }
    fn header(&self) -> &messages::Header {
        &self.header
    }
    /// The controller numbers its episode events by goal, the camera or replay repeats a
    /// latched `ContextReady` at 0 (the filter's and the planner's context markers follow it,
    /// each at 0), and the planner numbers its verdicts by goal request.
    fn seq_stream(&self) -> u8 {
        match self.kind {
            messages::EpisodeEventKind::ContextReady => 1,
            messages::EpisodeEventKind::GoalUnreachable => 2,
            messages::EpisodeEventKind::KeyframesSelected => 3,
            messages::EpisodeEventKind::ContextComplete => 4,
            _ => 0,
        }
    }
}

impl Loggable for messages::ActionLabel {
    const SCHEMA: &'static str = "vnt.ActionLabel";
    fn schema() -> Value {
        json!({"title": "vnt.ActionLabel", "type": "object", "properties": {"seq": {"type": "integer"}, "timestamp": time_schema(), "goal_id": {"type": "integer"},
               "request_seq": {"type": "integer"}, "goal_m": {"type": "array", "items": {"type": "number"}}, "world_from_base": pose_schema(),
               "actions": {"type": "array", "items": {"type": "string", "enum": ["STOP", "FORWARD", "TURN_LEFT", "TURN_RIGHT"]}}, "teacher": {"type": "string"}}})
    }
    fn to_json(&self, _: &[f32]) -> Value {
        let names: Vec<&str> = self.actions().iter().map(|&a| ["STOP", "FORWARD", "TURN_LEFT", "TURN_RIGHT"].get(a as usize).copied().unwrap_or("?")).collect();
        json!({"seq": self.header.seq, "timestamp": time(self.header.stamp_ns), "goal_id": self.goal_id, "request_seq": self.request_seq, "goal_m": self.goal_m,
               "world_from_base": pose_json(&self.world_from_base), "actions": names, "teacher": self.teacher.as_str()})
    }
    fn header(&self) -> &messages::Header {
        &self.header
    }
}

impl Loggable for messages::LogLine {
    const SCHEMA: &'static str = "foxglove.Log";
    fn schema() -> Value {
        json!({"title": "foxglove.Log", "type": "object", "properties": {"timestamp": time_schema(), "level": {"type": "integer"}, "message": {"type": "string"},
               "name": {"type": "string"}, "file": {"type": "string"}, "line": {"type": "integer"}}})
    }
    fn to_json(&self, _: &[f32]) -> Value {
        json!({"timestamp": time(self.header.stamp_ns), "level": self.level, "message": self.text(), "name": self.node.as_str(), "file": "", "line": 0})
    }
    fn header(&self) -> &messages::Header {
        &self.header
    }
}
