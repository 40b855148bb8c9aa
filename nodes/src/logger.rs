//! Records topics into an MCAP file that Foxglove opens: depth frames as
//! `foxglove.RawImage` (`32FC1`, metres), robot poses as `foxglove.PoseInFrame`, everything
//! else as JSON with a JSON schema. Messages go into compressed chunks as they fill, so a
//! crash loses at most the chunk being written; a clean stop writes the summary and footer.

use messages::{ActionChunk, DepthFrameHeader, EpisodeEvent, Goal, KeyframeEmbeddingHeader, RobotPose};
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
    /// Which numbering `seq` belongs to, where several publishers share one topic and number
    /// their messages independently: gaps are counted within a stream, never across.
    fn seq_stream(&self) -> u8 {
        0
    }
}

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
}

impl Loggable for RobotPose {
    const SCHEMA: &'static str = "foxglove.PoseInFrame";
    fn schema() -> Value {
        json!({"title": "foxglove.PoseInFrame", "type": "object", "properties": {"timestamp": time_schema(), "frame_id": {"type": "string"}, "pose": pose_schema()}})
    }
    fn to_json(&self, _: &[f32]) -> Value {
        json!({"timestamp": time(self.header.stamp_ns), "frame_id": "map", "pose": pose_json(&self.world_from_base)})
    }
    fn header(&self) -> &messages::Header {
        &self.header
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
}

impl Loggable for KeyframeEmbeddingHeader {
    const SCHEMA: &'static str = "vnt.KeyframeEmbedding";
    fn schema() -> Value {
        json!({"title": "vnt.KeyframeEmbedding", "type": "object", "properties": {"seq": {"type": "integer"}, "timestamp": time_schema(), "frame_seq": {"type": "integer"},
               "world_from_camera": pose_schema(), "tokens": {"type": "integer"}, "dim": {"type": "integer"}, "encoder": {"type": "string"}}})
    }
    /// The pose and shape only: the tokens are large and reproducible from the keyframe.
    fn to_json(&self, _: &[f32]) -> Value {
        json!({"seq": self.header.seq, "timestamp": time(self.header.stamp_ns), "frame_seq": self.frame_seq, "world_from_camera": pose_json(&self.world_from_camera),
               "tokens": self.tokens, "dim": self.dim, "encoder": self.encoder.as_str()})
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
    sequence: u32,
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
        Ok(Self { writer, channels: BTreeMap::new(), sequence: 0, messages: 0 })
    }

    /// Logs one message on `topic`; `log_time_ns` is when the logger received it.
    pub fn log<T: Loggable>(&mut self, topic: &str, m: &T, payload: &[f32], log_time_ns: u64) -> Result<(), LogError> {
        let id = match self.channels.get(topic) {
            Some(&id) => id,
            None => {
                let schema = mcap::Schema { name: T::SCHEMA.into(), encoding: "jsonschema".into(), data: Cow::Owned(T::schema().to_string().into_bytes()) };
                let ch = mcap::Channel { topic: topic.into(), schema: Some(Arc::new(schema)), message_encoding: "json".into(), metadata: BTreeMap::new() };
                let id = self.writer.add_channel(&ch)?;
                self.channels.insert(topic.to_string(), id);
                id
            }
        };
        self.sequence = self.sequence.wrapping_add(1);
        let mut body = String::new();
        m.write_json(payload, &mut body);
        let header = mcap::records::MessageHeader { channel_id: id, sequence: self.sequence, log_time: log_time_ns, publish_time: m.stamp_ns() };
        self.writer.write_to_known_channel(&header, body.as_bytes())?;
        self.messages += 1;
        Ok(())
    }

    /// Writes the summary and footer.
    pub fn finish(mut self) -> Result<(), LogError> {
        self.writer.finish()?;
        Ok(())
    }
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

pub fn info(path: &std::path::Path) -> Result<LogInfo, LogError> {
    let bytes = std::fs::read(path).map_err(|e| LogError::File { path: path.display().to_string(), msg: e.to_string() })?;
    let finished = mcap::read::Summary::read(&bytes).ok().flatten().is_some();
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
        assert!(i.messages >= 30 && i.messages < 40, "{} of 40 messages readable", i.messages);
        let _ = std::fs::remove_file(&path);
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
    fn base64_matches_rfc4648_vectors() {
        for (i, o) in [("", ""), ("f", "Zg=="), ("fo", "Zm8="), ("foo", "Zm9v"), ("foob", "Zm9vYg=="), ("fooba", "Zm9vYmE="), ("foobar", "Zm9vYmFy")] {
            assert_eq!(base64(i.as_bytes()), o);
        }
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
        assert_eq!(i.messages, 4);
        assert_eq!((i.start_ns, i.end_ns), (10, 20));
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
