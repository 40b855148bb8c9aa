//! Writing a log: chunked, compressed MCAP with a channel per topic, and the gaps counted.

use super::error::LogError;
use super::schemas::*;
use messages::WireMessage;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};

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
    pub(super) writer: mcap::Writer<W>,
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

    pub(super) fn channel(&mut self, topic: &str, schema_name: &str, schema: fn() -> Value) -> Result<u16, LogError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema_id = self.writer.add_schema(schema_name, "jsonschema", schema().to_string().as_bytes())?;
        let id = self.writer.add_channel(schema_id, topic, "json", &BTreeMap::new())?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Writes the summary and footer.
    pub fn finish(mut self) -> Result<(), LogError> {
        self.writer.finish()?;
        Ok(())
    }
}
