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

use messages::{ActionChunk, DepthFrameHeader, EpisodeEvent, Goal, KeyframeEmbeddingHeader, RobotPose, WireMessage};
use serde_json::{json, Value};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::sync::Arc;

#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("{path}: {msg}")]
    File { path: String, msg: String },
    #[error("mcap: {0}")]
    Mcap(#[from] mcap::McapError),
}

/// Standard base64 (RFC 4648) with padding, as Foxglove expects for JSON `bytes` fields.
pub fn base64(bytes: &[u8]) -> String {
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    base64_into(bytes, &mut out);
    out
}

/// Appends the base64 of `bytes` to `out`.
pub fn base64_into(bytes: &[u8], out: &mut String) {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    out.reserve(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let n = (c[0] as u32) << 16 | (*c.get(1).unwrap_or(&0) as u32) << 8 | *c.get(2).unwrap_or(&0) as u32;
        out.push(T[(n >> 18) as usize & 63] as char);
        out.push(T[(n >> 12) as usize & 63] as char);
        out.push(if c.len() > 1 { T[(n >> 6) as usize & 63] as char } else { '=' });
        out.push(if c.len() > 2 { T[n as usize & 63] as char } else { '=' });
    }
}

/// Decodes standard base64 with padding; the error says where it is malformed.
pub fn base64_decode(text: &str) -> Result<Vec<u8>, String> {
    let b = text.as_bytes();
    if b.len() % 4 != 0 {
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

fn time(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn pose_json(p: &messages::Pose3) -> Value {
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

/// The optical frame (z forward, x right, y down) in the camera's body frame (x forward, y
/// left, z up), as a quaternion (x, y, z, w).
const BODY_FROM_OPTICAL: [f64; 4] = [-0.5, 0.5, -0.5, 0.5];

/// The orientation of a camera's optical frame in the world, from the camera's pose
/// (`world_from_camera`, x forward): what Foxglove needs to place its depth.
pub fn world_from_optical(world_from_camera: &messages::Pose3) -> [f64; 4] {
    quat_mul(world_from_camera.orientation_xyzw, BODY_FROM_OPTICAL)
}

/// The camera matrix K and projection P of `k` in ROS's pixel convention (a pixel's centre
/// at integer coordinates; `messages` puts it at +0.5), row-major.
pub fn ros_camera_matrices(k: &messages::CameraIntrinsics) -> ([f64; 9], [f64; 12]) {
    let (cx, cy) = (k.cx - 0.5, k.cy - 0.5);
    ([k.fx, 0.0, cx, 0.0, k.fy, cy, 0.0, 0.0, 1.0], [k.fx, 0.0, cx, 0.0, 0.0, k.fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])
}

/// Hamilton product `a * b` of (x, y, z, w) quaternions.
fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz]
}

fn transform_json(stamp_ns: u64, parent: &str, child: &str, t: [f64; 3], q: [f64; 4]) -> Value {
    json!({"timestamp": time(stamp_ns), "parent_frame_id": parent, "child_frame_id": child,
           "translation": {"x": t[0], "y": t[1], "z": t[2]}, "rotation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}})
}

fn frame_transforms_schema() -> Value {
    let xyz = json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}});
    let q = json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}, "w": {"type": "number"}}});
    let tf = json!({"type": "object", "properties": {"timestamp": time_schema(), "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"}, "translation": xyz, "rotation": q}});
    json!({"title": "foxglove.FrameTransforms", "type": "object", "properties": {"transforms": {"type": "array", "items": tf}}})
}

fn camera_calibration_schema() -> Value {
    let nums = json!({"type": "array", "items": {"type": "number"}});
    json!({"title": "foxglove.CameraCalibration", "type": "object", "properties": {"timestamp": time_schema(), "frame_id": {"type": "string"},
        "width": {"type": "integer"}, "height": {"type": "integer"}, "distortion_model": {"type": "string"}, "D": nums, "K": nums, "R": nums, "P": nums}})
}

fn grid_schema() -> Value {
    let field = json!({"type": "object", "properties": {"name": {"type": "string"}, "offset": {"type": "integer"}, "type": {"type": "integer"}}});
    json!({"title": "foxglove.Grid", "type": "object", "properties": {"timestamp": time_schema(), "frame_id": {"type": "string"}, "pose": pose_schema(),
        "column_count": {"type": "integer"}, "cell_size": {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}}},
        "row_stride": {"type": "integer"}, "cell_stride": {"type": "integer"}, "fields": {"type": "array", "items": field},
        "data": {"type": "string", "contentEncoding": "base64"}}})
}

/// The transforms topic (`/tf` in ROS).
pub const TF_TOPIC: &str = "tf";

/// Counts messages missing from a topic's sequence numbers. A number that goes back means
/// the publisher restarted; counting starts again from there.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GapCounter {
    last: Option<u64>,
    pub missing: u64,
}

impl GapCounter {
    pub fn see(&mut self, seq: u64) {
        if let Some(l) = self.last {
            if seq > l + 1 {
                self.missing += seq - l - 1;
            }
        }
        self.last = Some(seq);
    }
}

fn time_schema() -> Value {
    json!({"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}})
}

fn pose_schema() -> Value {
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

fn pose_in_frame_schema() -> Value {
    json!({"title": "foxglove.PoseInFrame", "type": "object", "properties": {"timestamp": time_schema(), "frame_id": {"type": "string"}, "pose": pose_schema()}})
}

fn poses_in_frame_schema() -> Value {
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

/// [`GapCounter`]s of one topic, one per [`Loggable::seq_stream`].
#[derive(Clone, Debug, Default)]
pub struct TopicGaps {
    streams: BTreeMap<u8, GapCounter>,
}

impl TopicGaps {
    pub fn see<T: Loggable>(&mut self, m: &T) {
        self.streams.entry(m.seq_stream()).or_default().see(m.seq());
    }
    pub fn missing(&self) -> u64 {
        self.streams.values().map(|g| g.missing).sum()
    }
}

/// An MCAP file being written.
pub struct McapLog<W: Write + Seek> {
    writer: mcap::Writer<'static, W>,
    channels: BTreeMap<String, u16>,
    /// Per pose topic: the path of the current episode (a jump of over 1 m starts a new one).
    paths: BTreeMap<String, Vec<messages::Pose3>>,
    pub messages: u64,
}

impl McapLog<BufWriter<std::fs::File>> {
    pub fn create(path: &std::path::Path) -> Result<Self, LogError> {
        let f = std::fs::File::create(path).map_err(|e| LogError::File { path: path.display().to_string(), msg: e.to_string() })?;
        Self::new(BufWriter::new(f))
    }
}

impl<W: Write + Seek> McapLog<W> {
    pub fn new(w: W) -> Result<Self, LogError> {
        let writer = mcap::WriteOptions::new().profile("").compression(Some(mcap::Compression::Lz4)).chunk_size(Some(1 << 20)).create(w)?;
        Ok(Self { writer, channels: BTreeMap::new(), paths: BTreeMap::new(), messages: 0 })
    }

    /// Logs one message on `topic`, and what it derives; `log_time_ns` is when the logger
    /// received it.
    pub fn log<T: Loggable + WireMessage>(&mut self, topic: &str, m: &T, payload: &[f32], log_time_ns: u64) -> Result<(), LogError> {
        let id = self.channel(topic, T::SCHEMA, T::schema)?;
        let mut body = String::new();
        m.write_json(payload, &mut body);
        // The wire header goes in before the body's closing brace.
        if body.ends_with('}') {
            body.pop();
            body.push_str(if body.len() > 1 { ",\"vnt_wire\":\"" } else { "\"vnt_wire\":\"" });
            let mut wire = vec![];
            m.write(&[], &mut wire);
            base64_into(&wire, &mut body);
            body.push_str("\"}");
        }
        let sequence = m.seq() as u32;
        self.write(id, sequence, log_time_ns, m.stamp_ns(), body.as_bytes())?;
        let mut derived = m.derived(topic);
        // A path is a pose stream's (robot/pose), not a command's (robot/reset).
        if let (Some(p), messages::Qos::Stream) = (m.path_pose(), crate::qos_of(topic, "RobotPose")) {
            derived.extend(self.extend_path(topic, p, m.stamp_ns()));
        }
        for d in derived {
            let id = self.channel(&d.topic, d.schema_name, d.schema)?;
            self.write(id, sequence, log_time_ns, m.stamp_ns(), d.body.to_string().as_bytes())?;
        }
        Ok(())
    }

    fn write(&mut self, channel_id: u16, sequence: u32, log_time: u64, publish_time: u64, body: &[u8]) -> Result<(), LogError> {
        let header = mcap::records::MessageHeader { channel_id, sequence, log_time, publish_time };
        self.writer.write_to_known_channel(&header, body)?;
        self.messages += 1;
        Ok(())
    }

    /// Adds `p` to `topic`'s path; every `PATH_EVERY` poses (and at each new episode) the
    /// path so far as a `PosesInFrame` on `TOPIC/path`.
    fn extend_path(&mut self, topic: &str, p: messages::Pose3, stamp_ns: u64) -> Option<Derived> {
        const PATH_EVERY: usize = 10;
        let path = self.paths.entry(topic.to_string()).or_default();
        let jump = path.last().is_some_and(|q| (q.position_m[0] - p.position_m[0]).hypot(q.position_m[1] - p.position_m[1]) > 1.0);
        if jump {
            path.clear();
        }
        // Standing still (a camera repeating its view) adds nothing.
        if path.last() == Some(&p) {
            return None;
        }
        path.push(p);
        if path.len() % PATH_EVERY != 1 {
            return None;
        }
        let poses: Vec<Value> = path.iter().map(pose_json).collect();
        let body = json!({"timestamp": time(stamp_ns), "frame_id": "map", "poses": poses});
        Some(Derived { topic: format!("{topic}/path"), schema_name: "foxglove.PosesInFrame", schema: poses_in_frame_schema, body })
    }

    /// Logs the known map as a `foxglove.Grid` on `map` (one `uint8` field `occupied`: 100
    /// where the robot's disc cannot stand, 0 where it can), in the world frame `map`.
    pub fn log_map(&mut self, world: &sim::World, stamp_ns: u64) -> Result<(), LogError> {
        let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
        let g = &nav.free;
        let w = g.width;
        // Row-major from cell (0, 0) at the lower-left corner, as Grid's rows run along +y.
        let cells: Vec<u8> = g.data.iter().map(|&free| if free { 0 } else { 100 }).collect();
        let origin = messages::Pose3::planar(g.origin_m[0], g.origin_m[1], 0.0, 0.0);
        let body = json!({"timestamp": time(stamp_ns), "frame_id": "map", "pose": pose_json(&origin), "column_count": w,
            "cell_size": {"x": g.resolution_m, "y": g.resolution_m}, "row_stride": w, "cell_stride": 1,
            "fields": [{"name": "occupied", "offset": 0, "type": 1}], "data": base64(&cells)});
        let id = self.channel("map", "foxglove.Grid", grid_schema)?;
        self.write(id, 0, stamp_ns, stamp_ns, body.to_string().as_bytes())
    }

    /// Records `name` as MCAP metadata (what the run was: manifest, weights, commit).
    pub fn metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<(), LogError> {
        self.writer.write_metadata(&mcap::records::Metadata { name: name.into(), metadata: entries })?;
        Ok(())
    }

    fn channel(&mut self, topic: &str, schema_name: &str, schema: fn() -> Value) -> Result<u16, LogError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema = mcap::Schema { name: schema_name.into(), encoding: "jsonschema".into(), data: Cow::Owned(schema().to_string().into_bytes()) };
        let ch = mcap::Channel { topic: topic.into(), schema: Some(Arc::new(schema)), message_encoding: "json".into(), metadata: BTreeMap::new() };
        let id = self.writer.add_channel(&ch)?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Writes the summary and footer.
    pub fn finish(mut self) -> Result<(), LogError> {
        self.writer.finish()?;
        Ok(())
    }
}

/// One message of a log as it was on the wire: its topic, type and wire frame.
pub struct Recorded {
    pub topic: String,
    pub log_time_ns: u64,
    /// The message's own stamp (the MCAP publish time).
    pub publish_time_ns: u64,
    /// `WireMessage::NAME` of the frame.
    pub type_name: &'static str,
    /// The frame in the `messages::codec` format, payload included.
    pub wire: Vec<u8>,
}

/// Whether the log has a summary (was finished). mcap 0.9's `Summary::read` slices the
/// file at the footer's summary offset unchecked, so the offset is checked first.
fn has_summary(bytes: &[u8]) -> bool {
    // Footer: opcode, length 20, summary start, summary offset start, CRC; then the magic.
    let Some(footer) = bytes.len().checked_sub(MCAP_MAGIC.len() + 29).map(|at| &bytes[at..]) else { return false };
    let word = |r: std::ops::Range<usize>| footer.get(r).and_then(|b| <[u8; 8]>::try_from(b).ok()).map(u64::from_le_bytes).unwrap_or(u64::MAX);
    // The summary runs from its start to the summary offsets (or the footer): both are
    // sliced unchecked by the reader.
    let (start, offsets, footer_at) = (word(9..17), word(17..25), (bytes.len() - MCAP_MAGIC.len() - 29) as u64);
    if footer[0] != 0x02 || start == 0 || start > footer_at || offsets == 0 || offsets < start || offsets > footer_at {
        return false;
    }
    guarded("the summary", || Ok(mcap::read::Summary::read(bytes).ok().flatten().is_some())).unwrap_or(false)
}

/// Runs a third-party parser on outside input: a panic in it becomes an error (what it
/// does on malformed files is not ours to vouch for).
fn guarded<T>(what: &str, f: impl FnOnce() -> Result<T, LogError>) -> Result<T, LogError> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|p| {
        let msg = p.downcast_ref::<String>().cloned().or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default();
        Err(LogError::File { path: String::new(), msg: format!("the mcap reader failed on {what}: {msg}") })
    })
}

/// The largest chunk a log may declare (uncompressed); the logger writes 1 MiB chunks.
const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// Refuses what would make the mcap reader allocate without bound: it sizes a buffer from
/// each record length inside a compressed chunk, so a forged length aborts the process.
/// Every such length must fit in its chunk's declared size, itself at most
/// `MAX_CHUNK_BYTES`. Top-level records are walked as far as they parse.
fn check_chunks(bytes: &[u8]) -> Result<(), String> {
    let Ok(reader) = mcap::read::LinearReader::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into()) else { return Ok(()) };
    for (i, r) in reader.enumerate() {
        match r {
            Ok(mcap::records::Record::Chunk { header, data }) => check_chunk(&header, &data).map_err(|e| format!("chunk {i}: {e}"))?,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    Ok(())
}

fn check_chunk(h: &mcap::records::ChunkHeader, data: &[u8]) -> Result<(), String> {
    if h.compression.is_empty() {
        return Ok(());
    }
    if h.uncompressed_size > MAX_CHUNK_BYTES {
        return Err(format!("declares {} bytes uncompressed, more than the {MAX_CHUNK_BYTES} a log may hold in a chunk", h.uncompressed_size));
    }
    // The reader decompresses the whole stream whatever the chunk declares, so this does too.
    let mut out = Vec::new();
    if h.compression == "lz4" {
        use std::io::Read;
        // A damaged stream yields what it can; its records are checked as far as they go.
        let _ = lz4_flex::frame::FrameDecoder::new(data).take(MAX_CHUNK_BYTES + 1).read_to_end(&mut out);
    }
    if out.len() as u64 > MAX_CHUNK_BYTES {
        return Err(format!("decompresses to more than {MAX_CHUNK_BYTES} bytes"));
    }
    let mut at = 0usize;
    while out.len().saturating_sub(at) >= 9 {
        let len = u64::from_le_bytes(out[at + 1..at + 9].try_into().map_err(|_| "record header")?);
        // What the reader will size a buffer for: what is there, or (a stream cut short)
        // what the chunk says it holds.
        let room = ((out.len() - at - 9) as u64).max(h.uncompressed_size);
        if len > room {
            return Err(format!("a record of {len} bytes in a chunk of {} ({} decompressed): a forged length", h.uncompressed_size, out.len()));
        }
        // The reader takes a message's 22-byte header off its length unchecked.
        if out[at] == 0x05 && len < 22 {
            return Err(format!("a message record of {len} bytes, shorter than a message header"));
        }
        at = at.saturating_add(9).saturating_add(len as usize);
    }
    Ok(())
}

/// Calls `f` with every recorded message of the log at `path` that carries its wire frame,
/// in file order, until `f` returns false; returns how many bodies had none (derived
/// messages, logs written before the wire frame was kept). A malformed body is an error
/// naming the file, the topic and the message's log time; a file cut short by a crash
/// reads to its last complete chunk.
pub fn for_each_recorded(path: &std::path::Path, f: impl FnMut(Recorded) -> Result<bool, LogError>) -> Result<u64, LogError> {
    guarded(&path.display().to_string(), || for_each_recorded_unguarded(path, f))
}

fn for_each_recorded_unguarded(path: &std::path::Path, mut f: impl FnMut(Recorded) -> Result<bool, LogError>) -> Result<u64, LogError> {
    let name = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| LogError::File { path: name.clone(), msg: e.to_string() })?;
    check_chunks(&bytes).map_err(|msg| LogError::File { path: name.clone(), msg })?;
    let finished = has_summary(&bytes);
    let mut without = 0;
    for m in mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| LogError::File { path: name.clone(), msg: e.to_string() })?
    {
        let m = match m {
            Ok(m) => m,
            Err(_) if !finished => break,
            Err(e) => return Err(LogError::File { path: name, msg: e.to_string() }),
        };
        let bad = |msg: String| LogError::File { path: name.clone(), msg: format!("topic {} at log time {} ns: {msg}", m.channel.topic, m.log_time) };
        if m.channel.message_encoding != "json" {
            without += 1;
            continue;
        }
        let v: Value = serde_json::from_slice(&m.data).map_err(|e| bad(format!("body is not JSON: {e}")))?;
        let Some(wire) = v.get("vnt_wire") else {
            without += 1;
            continue;
        };
        let mut frame = base64_decode(wire.as_str().ok_or_else(|| bad("vnt_wire is not a string".into()))?).map_err(|e| bad(format!("vnt_wire: {e}")))?;
        if let Some(data) = v.get("data") {
            frame.extend(base64_decode(data.as_str().ok_or_else(|| bad("data is not a string".into()))?).map_err(|e| bad(format!("data: {e}")))?);
        }
        let type_name = messages::codec::type_name_of(&frame).ok_or_else(|| bad("vnt_wire is not a VNT wire frame".into()))?;
        if !f(Recorded { topic: m.channel.topic.clone(), log_time_ns: m.log_time, publish_time_ns: m.publish_time, type_name, wire: frame })? {
            break;
        }
    }
    Ok(without)
}

/// Per-topic message counts and time range of a log.
#[derive(Debug, serde::Serialize)]
pub struct LogInfo {
    pub messages: u64,
    pub start_ns: u64,
    pub end_ns: u64,
    /// (topic, schema, count)
    pub channels: Vec<(String, String, u64)>,
    /// Whether the file has its summary (cleanly finished).
    pub finished: bool,
}

/// What `recover` salvaged from a damaged log.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Salvage {
    /// Chunks that decoded with a good checksum, and their messages.
    pub chunks: u64,
    pub messages: u64,
    pub metadata: u64,
    /// Byte ranges that held no intact record (damaged or cut chunks), as `[start, end)`.
    pub damaged: Vec<(u64, u64)>,
}

const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";
const OP_CHUNK: u8 = 0x06;
const OP_METADATA: u8 = 0x0C;

/// Salvages every intact chunk of a damaged or cut MCAP file `input` into a new, finished
/// file `output`: records are walked in order, and past a damaged one the reader
/// resynchronises on the next chunk whose checksum holds. Messages keep their channel,
/// sequence and times; metadata records are kept. `output` must not exist.
pub fn recover(input: &std::path::Path, output: &std::path::Path) -> Result<Salvage, LogError> {
    guarded(&input.display().to_string(), || recover_unguarded(input, output))
}

fn recover_unguarded(input: &std::path::Path, output: &std::path::Path) -> Result<Salvage, LogError> {
    let file_err = |p: &std::path::Path, msg: String| LogError::File { path: p.display().to_string(), msg };
    let bytes = std::fs::read(input).map_err(|e| file_err(input, e.to_string()))?;
    if output.exists() {
        return Err(file_err(output, "exists: recover never writes over a file".into()));
    }
    let out = std::fs::File::create_new(output).map_err(|e| file_err(output, e.to_string()))?;
    let mut w = mcap::WriteOptions::new().profile("").compression(Some(mcap::Compression::Lz4)).create(BufWriter::new(out))?;
    let mut salvage = Salvage { chunks: 0, messages: 0, metadata: 0, damaged: vec![] };
    // Per input channel: the output channel, once its chunk showed it.
    let mut schemas: BTreeMap<u16, Arc<mcap::Schema<'static>>> = BTreeMap::new();
    let mut channels: BTreeMap<u16, u16> = BTreeMap::new();
    let mut pos = if bytes.starts_with(MCAP_MAGIC) { MCAP_MAGIC.len() } else { 0 };
    let mut bad_from: Option<usize> = None;
    let record_at = |at: usize| -> Option<(u8, usize)> {
        let op = *bytes.get(at)?;
        let len = u64::from_le_bytes(bytes.get(at + 1..at + 9)?.try_into().ok()?);
        let end = (at as u64).checked_add(9)?.checked_add(len)?;
        (end <= bytes.len() as u64).then_some((op, end as usize))
    };
    while pos < bytes.len() {
        let good = match record_at(pos) {
            Some((OP_CHUNK, end)) => salvage_chunk(&bytes[pos..end], &mut w, &mut schemas, &mut channels).ok().map(|n| (end, Some(n))),
            Some((OP_METADATA, end)) => match mcap::read::LinearReader::sans_magic(&bytes[pos..end]).next() {
                Some(Ok(mcap::records::Record::Metadata(m))) => {
                    w.write_metadata(&mcap::records::Metadata { name: m.name, metadata: m.metadata }).ok().map(|()| {
                        salvage.metadata += 1;
                        (end, None)
                    })
                }
                _ => None,
            },
            // Other records (indexes, statistics, the footer) are rebuilt by the writer;
            // they are stepped over only where the walk is in step, never resynchronised on.
            Some((op, end)) if bad_from.is_none() && (0x01..=0x0F).contains(&op) => Some((end, None)),
            _ => None,
        };
        match good {
            Some((end, n)) => {
                if let Some(b) = bad_from.take() {
                    salvage.damaged.push((b as u64, pos as u64));
                }
                if let Some(n) = n {
                    salvage.chunks += 1;
                    salvage.messages += n;
                }
                pos = end;
            }
            None => {
                bad_from.get_or_insert(pos);
                pos += 1;
            }
        }
    }
    // A trailing magic is not damage.
    if let Some(b) = bad_from {
        if !(bytes.len() - b == MCAP_MAGIC.len() && bytes[b..] == *MCAP_MAGIC) {
            salvage.damaged.push((b as u64, bytes.len() as u64));
        }
    }
    w.finish()?;
    Ok(salvage)
}

/// Copies one chunk record's messages; fails, writing nothing, unless the whole chunk
/// decodes (checksum included).
fn salvage_chunk<W: Write + Seek>(
    record: &[u8],
    w: &mut mcap::Writer<'static, W>,
    schemas: &mut BTreeMap<u16, Arc<mcap::Schema<'static>>>,
    channels: &mut BTreeMap<u16, u16>,
) -> Result<u64, LogError> {
    use mcap::records::Record;
    let Some(Ok(Record::Chunk { header, data })) = mcap::read::LinearReader::sans_magic(record).next() else {
        return Err(LogError::File { path: String::new(), msg: "not a chunk".into() });
    };
    check_chunk(&header, &data).map_err(|msg| LogError::File { path: String::new(), msg })?;
    let records: Vec<Record> = mcap::read::ChunkReader::new(header, &data)?.collect::<Result<_, _>>()?;
    let mut n = 0;
    for r in records {
        match r {
            Record::Schema { header, data } => {
                schemas.insert(
                    header.id,
                    Arc::new(mcap::Schema { name: header.name, encoding: header.encoding, data: std::borrow::Cow::Owned(data.into_owned()) }),
                );
            }
            Record::Channel(c) => {
                let schema = schemas.get(&c.schema_id).cloned();
                let id = w.add_channel(&mcap::Channel { topic: c.topic, schema, message_encoding: c.message_encoding, metadata: c.metadata })?;
                channels.insert(c.id, id);
            }
            Record::Message { header, data } => {
                // A message whose channel was declared in a lost chunk cannot be named.
                let Some(&channel_id) = channels.get(&header.channel_id) else { continue };
                w.write_to_known_channel(&mcap::records::MessageHeader { channel_id, ..header }, &data)?;
                n += 1;
            }
            _ => {}
        }
    }
    Ok(n)
}

pub fn info(path: &std::path::Path) -> Result<LogInfo, LogError> {
    guarded(&path.display().to_string(), || info_unguarded(path))
}

fn info_unguarded(path: &std::path::Path) -> Result<LogInfo, LogError> {
    let bytes = std::fs::read(path).map_err(|e| LogError::File { path: path.display().to_string(), msg: e.to_string() })?;
    check_chunks(&bytes).map_err(|msg| LogError::File { path: path.display().to_string(), msg })?;
    let finished = has_summary(&bytes);
    let mut counts: BTreeMap<(String, String), u64> = BTreeMap::new();
    let (mut start, mut end, mut n) = (u64::MAX, 0, 0);
    // Reading message by message also works on a file cut short by a crash.
    for m in mcap::MessageStream::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| LogError::File { path: path.display().to_string(), msg: e.to_string() })?
    {
        let m = match m {
            Ok(m) => m,
            Err(_) if !finished => break,
            Err(e) => return Err(LogError::File { path: path.display().to_string(), msg: e.to_string() }),
        };
        let schema = m.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default();
        *counts.entry((m.channel.topic.clone(), schema)).or_default() += 1;
        start = start.min(m.log_time);
        end = end.max(m.log_time);
        n += 1;
    }
    Ok(LogInfo {
        messages: n,
        start_ns: if n == 0 { 0 } else { start },
        end_ns: end,
        channels: counts.into_iter().map(|((t, s), c)| (t, s, c)).collect(),
        finished,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A logger that dies mid-run (no summary, no footer) leaves every complete chunk readable.
    #[test]
    fn a_log_cut_short_reads_back_to_its_last_complete_chunk() {
        let path = std::env::temp_dir().join(format!("vnt-log-cut-{}.mcap", std::process::id()));
        let mut log = McapLog::create(&path).expect("create");
        let mut d = DepthFrameHeader::default();
        d.intrinsics.width = 272;
        d.intrinsics.height = 160;
        let px = vec![1.5f32; 272 * 160];
        for t in 0..40 {
            d.header.seq = t;
            log.log("camera/depth", &d, &px, t).expect("log");
        }
        // What a SIGKILL does: nothing more is written, no Drop runs.
        std::mem::forget(log);
        let i = info(&path).expect("a cut file still reads");
        assert!(!i.finished);
        // 1 MiB chunks of ~232 kB messages: all but the open chunk survive.
        let frames = i.channels.iter().find(|c| c.0 == "camera/depth").map_or(0, |c| c.2);
        // Each frame comes with its calibration and transform: what the open chunk held is lost.
        assert!((30..=40).contains(&frames) && i.messages >= 90 && i.messages < 120, "{frames} of 40 frames, {} of 120 messages readable", i.messages);
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_damaged_log_is_salvaged_chunk_by_chunk() {
        let dir = std::env::temp_dir().join(format!("vnt-log-salvage-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("tmp");
        let path = dir.join("run.mcap");
        let mut log = McapLog::create(&path).expect("create");
        let mut d = DepthFrameHeader::default();
        (d.intrinsics.width, d.intrinsics.height) = (272, 160);
        let px: Vec<f32> = (0..272 * 160).map(|i| (i % 977) as f32 * 0.01).collect();
        for t in 0..60 {
            d.header.seq = t;
            log.log("camera/depth", &d, &px, t).expect("log");
        }
        log.metadata("run", BTreeMap::from([("stack".to_string(), "demo".to_string())])).expect("metadata");
        log.finish().expect("finish");
        let whole = info(&path).expect("intact");
        let mut bytes = std::fs::read(&path).expect("read");
        // One flipped byte in the middle of the data (inside a chunk), and the file cut short.
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0xFF;
        bytes.truncate(bytes.len() - 300);
        let damaged = dir.join("damaged.mcap");
        std::fs::write(&damaged, &bytes).expect("write");
        let out = dir.join("recovered.mcap");
        let s = recover(&damaged, &out).expect("recover");
        let got = info(&out).expect("the salvaged log reads");
        assert!(got.finished, "the salvaged log is a finished MCAP");
        assert_eq!(got.messages, s.messages, "{s:?}");
        assert!(s.chunks >= 3 && !s.damaged.is_empty(), "{s:?}");
        // Exactly one chunk is lost to the flipped byte: ~1 MiB chunks of ~3 messages a frame.
        let lost = whole.messages - got.messages;
        assert!(lost > 0 && lost <= 20, "{lost} of {} messages lost: {s:?}", whole.messages);
        assert_eq!(s.metadata, 1, "the run metadata (written before the summary) is kept: {s:?}");
        // Every salvaged message is bit for bit the original.
        let orig = std::fs::read(&path).expect("read");
        let want: BTreeMap<(String, u32), Vec<u8>> = mcap::MessageStream::new(&orig)
            .expect("stream")
            .map(|m| m.expect("msg"))
            .map(|m| ((m.channel.topic.clone(), m.sequence), m.data.to_vec()))
            .collect();
        let rec = std::fs::read(&out).expect("read");
        for m in mcap::MessageStream::new(&rec).expect("stream") {
            let m = m.expect("msg");
            assert_eq!(want.get(&(m.channel.topic.clone(), m.sequence)), Some(&m.data.to_vec()), "{} #{}", m.channel.topic, m.sequence);
        }
        assert!(recover(&damaged, &out).is_err(), "never writes over a file");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn gaps_in_sequence_numbers_are_counted_and_restarts_are_not() {
        let mut g = GapCounter::default();
        for s in [1, 2, 3, 6, 7, 10, 1, 2, 4] {
            g.see(s);
        }
        assert_eq!(g.missing, 2 + 2 + 1);
    }

    #[test]
    fn episode_events_of_several_publishers_are_not_gaps_but_a_lost_episode_is() {
        use messages::EpisodeEventKind::*;
        let ev = |seq, kind| EpisodeEvent { header: messages::Header { seq, ..Default::default() }, kind, ..Default::default() };
        // The camera's latched ContextReady (seq 0) and a planner verdict (its own numbering)
        // interleave with the controller's events, numbered by goal.
        let mut t = TopicGaps::default();
        for e in [
            ev(0, ContextReady),
            ev(1, Started),
            ev(0, ContextReady),
            ev(1, Finished),
            ev(7, GoalUnreachable),
            ev(2, Started),
            ev(0, ContextReady),
            ev(0, KeyframesSelected),
            ev(0, ContextComplete),
            ev(2, Aborted),
            ev(0, KeyframesSelected),
        ] {
            t.see(&e);
        }
        assert_eq!(t.missing(), 0);
        // Goal 3's two events never arrived.
        t.see(&ev(4, Started));
        assert_eq!(t.missing(), 1);
    }

    #[test]
    fn depth_bodies_written_directly_equal_the_json_values() {
        let mut d = DepthFrameHeader::default();
        d.header.stamp_ns = 12_345_678_901;
        d.header.frame_id = messages::Name32::new("camera_optical");
        d.intrinsics.width = 3;
        d.intrinsics.height = 2;
        let px = [0.5f32, 1.0, 2.25, 0.0, 9.75, 3.0];
        let mut text = String::new();
        d.write_json(&px, &mut text);
        let parsed: Value = serde_json::from_str(&text).expect("valid JSON");
        assert_eq!(parsed, d.to_json(&px));
    }

    #[test]
    fn plans_paths_goals_and_the_map_are_logged_for_foxglove() {
        use messages::*;
        let start = Pose3::planar(1.0, 2.0, 0.0, 0.0);
        let plan = dead_reckon(&start, &[ACTION_FORWARD, ACTION_TURN_LEFT, ACTION_FORWARD, ACTION_STOP, ACTION_FORWARD]);
        assert_eq!(plan.len(), 4, "the plan ends at STOP");
        assert!((plan[3].position_m[0] - (1.25 + 0.25 * (std::f64::consts::PI / 6.0).cos())).abs() < 1e-12);
        assert!((plan[3].yaw() - std::f64::consts::PI / 6.0).abs() < 1e-12);
        let path = std::env::temp_dir().join(format!("vnt-log-fox-{}.mcap", std::process::id()));
        let mut log = McapLog::create(&path).expect("create");
        let world = sim::procgen::generate(sim::procgen::Split::Val, 0, &Default::default());
        log.log_map(&world, 1).expect("map");
        let c = ActionChunk::new(Header::default(), 1, start, &[1, 1, 2, 1]).expect("chunk");
        log.log("planner/actions", &c, &[], 2).expect("log");
        log.log("planner/goal", &Goal { goal_id: 1, position_m: [3.0, 4.0], ..Default::default() }, &[], 3).expect("log");
        // 25 poses along a line, then a jump (a new episode).
        for k in 0..25 {
            let r = RobotPose { world_from_base: Pose3::planar(k as f64 * 0.25, 0.0, 0.0, 0.0), ..Default::default() };
            log.log("robot/pose", &r, &[], 10 + k).expect("log");
        }
        let r = RobotPose { world_from_base: Pose3::planar(40.0, 0.0, 0.0, 0.0), ..Default::default() };
        log.log("robot/pose", &r, &[], 40).expect("log");
        log.metadata("run", [("stack".to_string(), "s".to_string())].into()).expect("metadata");
        log.finish().expect("finish");
        let bytes = std::fs::read(&path).expect("read");
        let bodies = |topic: &str| -> Vec<Value> {
            mcap::MessageStream::new(&bytes)
                .expect("stream")
                .filter_map(|m| m.ok())
                .filter(|m| m.channel.topic == topic)
                .map(|m| serde_json::from_slice(&m.data).expect("json"))
                .collect()
        };
        let grid = &bodies("map")[0];
        let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
        let cells = base64_decode(grid["data"].as_str().expect("data")).expect("base64");
        assert_eq!(cells.len(), nav.free.data.len());
        assert_eq!(grid["column_count"], nav.free.width);
        let (i, j) = (nav.free.width / 2, nav.free.height / 3);
        assert_eq!(cells[j * nav.free.width + i] == 0, *nav.free.at(i, j));
        assert_eq!(bodies("planner/actions/plan")[0]["poses"].as_array().expect("poses").len(), 5);
        assert_eq!(bodies("planner/goal/pose")[0]["pose"]["position"]["y"], 4.0);
        // Paths after poses 1, 11, 21, then the new episode's first.
        let paths: Vec<usize> = bodies("robot/pose/path").iter().map(|b| b["poses"].as_array().expect("poses").len()).collect();
        assert_eq!(paths, [1, 11, 21, 1]);
        let summary = mcap::read::Summary::read(&bytes).expect("summary").expect("finished");
        assert_eq!(summary.metadata_indexes.len(), 1);
        let _ = std::fs::remove_file(&path);
    }

    /// A log whose wire frames were damaged is refused with the file, topic and time named.
    #[test]
    fn a_damaged_wire_frame_names_the_file_topic_and_time() {
        let path = std::env::temp_dir().join(format!("vnt-log-bad-{}.mcap", std::process::id()));
        let mut log = McapLog::create(&path).expect("create");
        let id = log.channel("robot/pose", "foxglove.PoseInFrame", pose_in_frame_schema).expect("channel");
        for (t, body) in [(5u64, r#"{"vnt_wire":"Zm9v!"}"#), (6, r#"{"vnt_wire":"Zm9vYmFy"}"#)] {
            let header = mcap::records::MessageHeader { channel_id: id, sequence: 0, log_time: t, publish_time: t };
            log.writer.write_to_known_channel(&header, body.as_bytes()).expect("write");
        }
        log.finish().expect("finish");
        let e = for_each_recorded(&path, |_| Ok(true)).expect_err("bad base64").to_string();
        assert!(e.contains(&path.display().to_string()) && e.contains("topic robot/pose at log time 5 ns") && e.contains("vnt_wire"), "{e}");
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (i, o) in [("", ""), ("f", "Zg=="), ("fo", "Zm8="), ("foo", "Zm9v"), ("foob", "Zm9vYg=="), ("fooba", "Zm9vYmE="), ("foobar", "Zm9vYmFy")] {
            assert_eq!(base64(i.as_bytes()), o);
            assert_eq!(base64_decode(o).expect("decodes"), i.as_bytes());
        }
        let all: Vec<u8> = (0..=255).collect();
        assert_eq!(base64_decode(&base64(&all)).expect("decodes"), all);
        assert!(base64_decode("Zm9").expect_err("short").contains("4-character"));
        assert!(base64_decode("Zm9v!A==").expect_err("bad char").contains("'!' at 4"));
        assert!(base64_decode("Zg==Zm9v").expect_err("padding").contains("padding"));
    }

    /// Every field of every message type comes back from the log bit for bit.
    #[test]
    fn every_message_type_reads_back_from_the_log_bit_for_bit() {
        use messages::*;
        let path = std::env::temp_dir().join(format!("vnt-log-lossless-{}.mcap", std::process::id()));
        let mut log = McapLog::create(&path).expect("create");
        let h = |seq| Header { seq, stamp_ns: 1_797_000_000_123_456_789 + seq, frame_id: Name32::new("camera_optical") };
        let pose = Pose3::planar(12.311923027038574, -10.996313095092773, 0.6, 2.813_171_f64.sqrt());
        let d = DepthFrameHeader {
            header: h(3),
            intrinsics: CameraIntrinsics { width: 3, height: 1, fx: 95.228225196, fy: 95.2282, cx: 1.5, cy: 0.5 },
            world_from_camera: pose,
        };
        let px = [0.1f32, f32::NAN, 7.3];
        log.log("camera/depth", &d, &px, 1).expect("log");
        let r = RobotPose { header: h(4), world_from_base: pose, command_stamp_ns: 987_654_321_987 };
        log.log("robot/pose", &r, &[], 2).expect("log");
        let g = Goal { header: h(5), goal_id: 77, position_m: [1.0 / 3.0, -2.0f64.sqrt()] };
        log.log("planner/goal", &g, &[], 3).expect("log");
        let c = ActionChunk::new(h(6), 77, pose, &[1, 1, 2, 3, 0]).expect("chunk");
        log.log("planner/actions", &c, &[], 4).expect("log");
        let e = KeyframeEmbeddingHeader { header: h(7), frame_seq: 41, world_from_camera: pose, tokens: 2, dim: 2, encoder: Name32::new("patch-cnn-v1") };
        log.log("perception/embeddings", &e, &[0.25, -1e-30, 3.5, 1.0 / 7.0], 5).expect("log");
        let ev = EpisodeEvent {
            header: h(8),
            goal_id: 77,
            kind: EpisodeEventKind::Finished,
            success: true,
            steps: 88,
            spl: 0.912345678901,
            path_length_m: 9.87,
            geodesic_m: 8.1,
        };
        log.log("controller/episodes", &ev, &[], 6).expect("log");
        log.finish().expect("finish");
        let mut back = vec![];
        let derived = for_each_recorded(&path, |r| {
            back.push(r);
            Ok(true)
        })
        .expect("read");
        assert_eq!(derived, 6, "calibration, two transforms, a path, a goal pose and a plan carry no wire frame");
        assert_eq!(
            back.iter().map(|r| r.type_name).collect::<Vec<_>>(),
            ["DepthFrame", "RobotPose", "Goal", "ActionChunk", "KeyframeEmbedding", "EpisodeEvent"]
        );
        let (d2, px2) = decode::<DepthFrameHeader>(&back[0].wire).expect("depth");
        assert_eq!(d2, d);
        assert_eq!(px2.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), px.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
        assert_eq!(decode::<RobotPose>(&back[1].wire).expect("pose").0, r);
        assert_eq!(decode::<Goal>(&back[2].wire).expect("goal").0, g);
        assert_eq!(decode::<ActionChunk>(&back[3].wire).expect("chunk").0, c);
        let (e2, tokens) = decode::<KeyframeEmbeddingHeader>(&back[4].wire).expect("embedding");
        assert_eq!((e2, tokens), (e, vec![0.25, -1e-30, 3.5, 1.0 / 7.0]));
        assert_eq!(decode::<EpisodeEvent>(&back[5].wire).expect("event").0, ev);
        assert_eq!(back[4].topic, "perception/embeddings");
        // The MCAP sequence is the message's own.
        let bytes = std::fs::read(&path).expect("read");
        let seqs: Vec<u32> = mcap::MessageStream::new(&bytes)
            .expect("stream")
            .filter_map(|m| m.ok())
            .filter(|m| serde_json::from_slice::<Value>(&m.data).is_ok_and(|v| v.get("vnt_wire").is_some()))
            .map(|m| m.sequence)
            .collect();
        assert_eq!(seqs, [3, 4, 5, 6, 7, 8]);
        let _ = std::fs::remove_file(&path);
    }

    /// A depth pixel, projected with the logged calibration (ROS's pixel convention) and the
    /// logged transform, lands on the point the simulator's camera saw.
    #[test]
    fn a_logged_depth_pixel_projects_to_the_point_the_simulator_saw() {
        let world = sim::procgen::generate(sim::procgen::Split::Val, 0, &Default::default());
        let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
        let comp = nav.largest_component().expect("a component");
        let (x, y) = sim::episodes::random_free_point(&nav, comp, &mut sim::rng::Rng::new(3)).expect("free point");
        let start = sim::Pose2::new(x, y, 2.1);
        let mut cam = crate::sim_camera::SimCamera::new(world.clone(), start, sim::camera::CameraConfig::default(), 0, false);
        let o = cam.observe(&transport::Clock::sim(5));
        let path = std::env::temp_dir().join(format!("vnt-log-proj-{}.mcap", std::process::id()));
        let mut log = McapLog::create(&path).expect("create");
        log.log("camera/depth", &o.depth, &o.pixels_m, 5).expect("log");
        log.finish().expect("finish");
        let bytes = std::fs::read(&path).expect("read");
        let body = |topic: &str| -> Value {
            let m = mcap::MessageStream::new(&bytes).expect("stream").filter_map(|m| m.ok()).find(|m| m.channel.topic == topic).expect(topic);
            serde_json::from_slice(&m.data).expect("json")
        };
        let (img, cal, tf) = (body("camera/depth"), body("camera/depth/calibration"), body("tf"));
        assert_eq!(cal["frame_id"], img["frame_id"]);
        assert_eq!(tf["transforms"][0]["child_frame_id"], img["frame_id"]);
        assert_eq!(tf["transforms"][0]["parent_frame_id"], "map");
        let depth = base64_decode(img["data"].as_str().expect("data")).expect("base64");
        let (w, h) = (img["width"].as_u64().expect("w") as usize, img["height"].as_u64().expect("h") as usize);
        let k: Vec<f64> = cal["K"].as_array().expect("K").iter().map(|v| v.as_f64().expect("num")).collect();
        let t = &tf["transforms"][0];
        let tr = [t["translation"]["x"].as_f64().expect("x"), t["translation"]["y"].as_f64().expect("y"), t["translation"]["z"].as_f64().expect("z")];
        let q = [
            t["rotation"]["x"].as_f64().expect("x"),
            t["rotation"]["y"].as_f64().expect("y"),
            t["rotation"]["z"].as_f64().expect("z"),
            t["rotation"]["w"].as_f64().expect("w"),
        ];
        let rotate = |v: [f64; 3]| {
            // v' = q v q*
            let p = quat_mul(quat_mul(q, [v[0], v[1], v[2], 0.0]), [-q[0], -q[1], -q[2], q[3]]);
            [p[0], p[1], p[2]]
        };
        let intr = sim::camera::CameraConfig::default().intrinsics;
        let mut checked = 0;
        for (u, v) in [(w / 2, h - 1), (w / 2, h / 2), (10, h / 2), (w - 10, h / 3), (w / 3, h - 5)] {
            let i = (v * w + u) * 4;
            let d = f32::from_le_bytes([depth[i], depth[i + 1], depth[i + 2], depth[i + 3]]) as f64;
            if d <= 0.0 {
                continue;
            }
            // The consumer's projection: ROS pinhole, pixel centres at integers.
            let p_opt = [(u as f64 - k[2]) / k[0] * d, (v as f64 - k[5]) / k[4] * d, d];
            let r = rotate(p_opt);
            let got = [tr[0] + r[0], tr[1] + r[1], tr[2] + r[2]];
            // The simulator's geometry: the ray of pixel centre (u + 0.5, v + 0.5) from the
            // camera at (x, y, mount height), heading 2.1.
            let (xc, yc) = intr.ray(u as f64 + 0.5, v as f64 + 0.5);
            let (c, s) = (start.heading.cos(), start.heading.sin());
            let want = [x + d * (c + xc * s), y + d * (s - xc * c), 0.6 - d * yc];
            for a in 0..3 {
                assert!((got[a] - want[a]).abs() < 1e-6, "pixel ({u}, {v}) at {d} m: projected {got:?}, simulator {want:?}");
            }
            assert!(got[2] > -1e-6, "pixel ({u}, {v}) projects under the floor: {got:?}");
            checked += 1;
        }
        assert!(checked >= 3, "too few valid pixels");
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_log_reads_back_with_its_schemas_and_counts() {
        let path = std::env::temp_dir().join(format!("vnt-log-{}.mcap", std::process::id()));
        let mut log = McapLog::create(&path).expect("create");
        let pose = RobotPose { world_from_base: messages::Pose3::planar(1.0, 2.0, 0.0, 0.5), ..Default::default() };
        for t in 0..3 {
            log.log("robot/pose", &pose, &[], 10 + t).expect("log");
        }
        let mut d = DepthFrameHeader::default();
        d.intrinsics.width = 2;
        d.intrinsics.height = 1;
        log.log("camera/depth", &d, &[1.0, 2.0], 20).expect("log");
        log.finish().expect("finish");
        let i = info(&path).expect("info");
        assert!(i.finished);
        // Each pose with its transform (and the path, once: the robot stood still), the frame
        // with its calibration and transform.
        assert_eq!(i.messages, 10);
        assert!(i.channels.contains(&("robot/pose/path".into(), "foxglove.PosesInFrame".into(), 1)));
        assert_eq!((i.start_ns, i.end_ns), (10, 20));
        assert!(i.channels.contains(&("tf".into(), "foxglove.FrameTransforms".into(), 4)));
        assert!(i.channels.contains(&("camera/depth/calibration".into(), "foxglove.CameraCalibration".into(), 1)));
        assert!(i.channels.contains(&("robot/pose".into(), "foxglove.PoseInFrame".into(), 3)));
        assert!(i.channels.contains(&("camera/depth".into(), "foxglove.RawImage".into(), 1)));
        // The depth body decodes to the metres written.
        let bytes = std::fs::read(&path).expect("read");
        let m = mcap::MessageStream::new(&bytes).expect("stream").filter_map(|m| m.ok()).find(|m| m.channel.topic == "camera/depth").expect("depth");
        let v: Value = serde_json::from_slice(&m.data).expect("json");
        assert_eq!(v["encoding"], "32FC1");
        assert_eq!(v["data"], base64(&[1.0f32.to_le_bytes(), 2.0f32.to_le_bytes()].concat()));
        let _ = std::fs::remove_file(&path);
    }
}
