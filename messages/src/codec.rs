//! The network encoding (zenoh side): explicit little-endian fields, never a memory dump,
//! so padding and endianness cannot leak. A frame is
//! `b"VNT" | type tag u8 | version u8 | fields | f32 payload`. Decoding checks everything
//! and names what is wrong; it never panics on any input.

use crate::types::*;
use thiserror::Error;

const MAGIC: &[u8; 3] = b"VNT";
/// 2: `RobotPose` carries `command_stamp_ns`.
const VERSION: u8 = 2;

#[derive(Debug, Error, PartialEq)]
pub enum WireError {
    #[error("truncated: needed {needed} more bytes at offset {at} of {len}")]
    Truncated { needed: usize, at: usize, len: usize },
    #[error("not a VNT message (magic {0:?})")]
    Magic([u8; 3]),
    #[error("type tag {got}, expected {expected} ({name})")]
    Tag { got: u8, expected: u8, name: &'static str },
    #[error("wire version {0}, this build reads {VERSION}")]
    Version(u8),
    #[error("{0} trailing bytes")]
    Trailing(usize),
    #[error("payload of {0} bytes is not a whole number of f32")]
    Payload(usize),
    #[error("invalid field: {0}")]
    Invalid(#[from] MessageError),
    #[error("unknown episode event kind {0}")]
    Kind(u8),
}

struct W(Vec<u8>);
impl W {
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn header(&mut self, h: &Header) {
        self.u64(h.seq);
        self.u64(h.stamp_ns);
        self.0.extend_from_slice(&h.frame_id.0);
    }
    fn pose(&mut self, p: &Pose3) {
        p.position_m.iter().for_each(|&v| self.f64(v));
        p.orientation_xyzw.iter().for_each(|&v| self.f64(v));
    }
    fn payload(&mut self, p: &[f32]) {
        for v in p {
            self.0.extend_from_slice(&v.to_le_bytes());
        }
    }
}

struct R<'a> {
    b: &'a [u8],
    at: usize,
}
impl<'a> R<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], WireError> {
        if self.b.len() - self.at < n {
            return Err(WireError::Truncated { needed: n - (self.b.len() - self.at), at: self.at, len: self.b.len() });
        }
        let s = &self.b[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, WireError> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32, WireError> {
        let s = self.take(4)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }
    fn u64(&mut self) -> Result<u64, WireError> {
        let s = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(s);
        Ok(u64::from_le_bytes(a))
    }
    fn f64(&mut self) -> Result<f64, WireError> {
        Ok(f64::from_bits(self.u64()?))
    }
    fn header(&mut self) -> Result<Header, WireError> {
        let seq = self.u64()?;
        let stamp_ns = self.u64()?;
        let mut id = [0u8; 32];
        id.copy_from_slice(self.take(32)?);
        Ok(Header { seq, stamp_ns, frame_id: Name32(id) })
    }
    fn pose(&mut self) -> Result<Pose3, WireError> {
        let mut p = Pose3::default();
        for v in p.position_m.iter_mut() {
            *v = self.f64()?;
        }
        for v in p.orientation_xyzw.iter_mut() {
            *v = self.f64()?;
        }
        Ok(p)
    }
    fn rest_f32(&mut self) -> Result<Vec<f32>, WireError> {
        let rest = &self.b[self.at..];
        if !rest.len().is_multiple_of(4) {
            return Err(WireError::Payload(rest.len()));
        }
        self.at = self.b.len();
        Ok(rest.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    }
    fn end(&self) -> Result<(), WireError> {
        match self.b.len() - self.at {
            0 => Ok(()),
            n => Err(WireError::Trailing(n)),
        }
    }
}

/// A message that crosses machines: a header and an optional `f32` payload.
pub trait WireMessage: Sized {
    const TAG: u8;
    const NAME: &'static str;
    /// The largest wire frame of this type a receiver accepts from a network: anything
    /// larger is dropped before it is copied or decoded. Header-only types fit in 4 KiB.
    const MAX_WIRE_BYTES: usize = 4096;
    /// The header every message type starts with (its sequence number and stamp).
    fn header(&self) -> &Header;
    fn write(&self, payload: &[f32], w: &mut Vec<u8>);
    fn read(bytes: &[u8]) -> Result<(Self, Vec<f32>), WireError>;
}

/// The message type a wire frame says it carries (`WireMessage::NAME`), from its magic and
/// tag alone: for tools that list what is on the wire before they know what to decode.
pub fn type_name_of(bytes: &[u8]) -> Option<&'static str> {
    if bytes.len() < 5 || &bytes[..3] != MAGIC {
        return None;
    }
    let tags = [
        (DepthFrameHeader::TAG, DepthFrameHeader::NAME),
        (RobotPose::TAG, RobotPose::NAME),
        (Goal::TAG, Goal::NAME),
        (ActionChunk::TAG, ActionChunk::NAME),
        (KeyframeEmbeddingHeader::TAG, KeyframeEmbeddingHeader::NAME),
        (EpisodeEvent::TAG, EpisodeEvent::NAME),
        (LogLine::TAG, LogLine::NAME),
        (ActionLabel::TAG, ActionLabel::NAME),
    ];
    tags.iter().find(|(t, _)| *t == bytes[3]).map(|(_, n)| *n)
}

fn begin(tag: u8) -> W {
    let mut w = W(Vec::with_capacity(256));
    w.0.extend_from_slice(MAGIC);
    w.u8(tag);
    w.u8(VERSION);
    w
}

fn open<'a>(bytes: &'a [u8], tag: u8, name: &'static str) -> Result<R<'a>, WireError> {
    let mut r = R { b: bytes, at: 0 };
    let m = r.take(3)?;
    if m != MAGIC {
        return Err(WireError::Magic([m[0], m[1], m[2]]));
    }
    let t = r.u8()?;
    if t != tag {
        return Err(WireError::Tag { got: t, expected: tag, name });
    }
    let v = r.u8()?;
    if v != VERSION {
        return Err(WireError::Version(v));
    }
    Ok(r)
}

/// Pixels of the largest depth frame the stack takes from a network (2048 x 2048).
pub const MAX_DEPTH_PIXELS: usize = 1 << 22;
/// Floats of the largest embedding payload the stack takes from a network.
pub const MAX_EMBEDDING_FLOATS: usize = 1 << 20;

impl WireMessage for DepthFrameHeader {
    const MAX_WIRE_BYTES: usize = 4096 + MAX_DEPTH_PIXELS * 4;
    const TAG: u8 = 1;
    const NAME: &'static str = "DepthFrame";
    fn header(&self) -> &Header {
        &self.header
    }
    fn write(&self, payload: &[f32], out: &mut Vec<u8>) {
        let mut w = begin(Self::TAG);
        w.header(&self.header);
        let k = &self.intrinsics;
        w.u32(k.width);
        w.u32(k.height);
        [k.fx, k.fy, k.cx, k.cy].iter().for_each(|&v| w.f64(v));
        w.pose(&self.world_from_camera);
        w.payload(payload);
        out.extend_from_slice(&w.0);
    }
    fn read(bytes: &[u8]) -> Result<(Self, Vec<f32>), WireError> {
        let mut r = open(bytes, Self::TAG, Self::NAME)?;
        let header = r.header()?;
        let intrinsics = CameraIntrinsics { width: r.u32()?, height: r.u32()?, fx: r.f64()?, fy: r.f64()?, cx: r.f64()?, cy: r.f64()? };
        let world_from_camera = r.pose()?;
        let payload = r.rest_f32()?;
        let m = Self { header, intrinsics, world_from_camera };
        m.validate(&payload)?;
        Ok((m, payload))
    }
}

impl WireMessage for RobotPose {
    const TAG: u8 = 2;
    const NAME: &'static str = "RobotPose";
    fn header(&self) -> &Header {
        &self.header
    }
    fn write(&self, _: &[f32], out: &mut Vec<u8>) {
        let mut w = begin(Self::TAG);
        w.header(&self.header);
        w.pose(&self.world_from_base);
        w.u64(self.command_stamp_ns);
        out.extend_from_slice(&w.0);
    }
    fn read(bytes: &[u8]) -> Result<(Self, Vec<f32>), WireError> {
        let mut r = open(bytes, Self::TAG, Self::NAME)?;
        let m = Self { header: r.header()?, world_from_base: r.pose()?, command_stamp_ns: r.u64()? };
        r.end()?;
        m.world_from_base.validate()?;
        Ok((m, vec![]))
    }
}

impl WireMessage for Goal {
    const TAG: u8 = 3;
    const NAME: &'static str = "Goal";
    fn header(&self) -> &Header {
        &self.header
    }
    fn write(&self, _: &[f32], out: &mut Vec<u8>) {
        let mut w = begin(Self::TAG);
        w.header(&self.header);
        w.u64(self.goal_id);
        w.f64(self.position_m[0]);
        w.f64(self.position_m[1]);
        out.extend_from_slice(&w.0);
    }
    fn read(bytes: &[u8]) -> Result<(Self, Vec<f32>), WireError> {
        let mut r = open(bytes, Self::TAG, Self::NAME)?;
        let m = Self { header: r.header()?, goal_id: r.u64()?, position_m: [r.f64()?, r.f64()?] };
        r.end()?;
        m.validate()?;
        Ok((m, vec![]))
    }
}

impl WireMessage for ActionChunk {
    const TAG: u8 = 4;
    const NAME: &'static str = "ActionChunk";
    fn header(&self) -> &Header {
        &self.header
    }
    fn write(&self, _: &[f32], out: &mut Vec<u8>) {
        let mut w = begin(Self::TAG);
        w.header(&self.header);
        w.u64(self.goal_id);
        w.pose(&self.world_from_base);
        w.u32(self.len);
        w.0.extend_from_slice(&self.actions);
        out.extend_from_slice(&w.0);
    }
    fn read(bytes: &[u8]) -> Result<(Self, Vec<f32>), WireError> {
        let mut r = open(bytes, Self::TAG, Self::NAME)?;
        let header = r.header()?;
        let goal_id = r.u64()?;
        let world_from_base = r.pose()?;
        let len = r.u32()?;
        let mut actions = [0u8; MAX_CHUNK];
        actions.copy_from_slice(r.take(MAX_CHUNK)?);
        r.end()?;
        let m = Self { header, goal_id, world_from_base, len, actions };
        m.validate()?;
        Ok((m, vec![]))
    }
}

impl WireMessage for KeyframeEmbeddingHeader {
    const MAX_WIRE_BYTES: usize = 4096 + MAX_EMBEDDING_FLOATS * 4;
    const TAG: u8 = 5;
    const NAME: &'static str = "KeyframeEmbedding";
    fn header(&self) -> &Header {
        &self.header
    }
    fn write(&self, payload: &[f32], out: &mut Vec<u8>) {
        let mut w = begin(Self::TAG);
        w.header(&self.header);
        w.u64(self.frame_seq);
        w.pose(&self.world_from_camera);
        w.u32(self.tokens);
        w.u32(self.dim);
        w.0.extend_from_slice(&self.encoder.0);
        w.payload(payload);
        out.extend_from_slice(&w.0);
    }
    fn read(bytes: &[u8]) -> Result<(Self, Vec<f32>), WireError> {
        let mut r = open(bytes, Self::TAG, Self::NAME)?;
        let header = r.header()?;
        let frame_seq = r.u64()?;
        let world_from_camera = r.pose()?;
        let tokens = r.u32()?;
        let dim = r.u32()?;
        let mut enc = [0u8; 32];
        enc.copy_from_slice(r.take(32)?);
        let payload = r.rest_f32()?;
        let m = Self { header, frame_seq, world_from_camera, tokens, dim, encoder: Name32(enc) };
        m.validate(&payload)?;
        Ok((m, payload))
    }
}

impl WireMessage for LogLine {
    const TAG: u8 = 7;
    const NAME: &'static str = "LogLine";
    fn header(&self) -> &Header {
        &self.header
    }
    fn write(&self, _: &[f32], out: &mut Vec<u8>) {
        let mut w = begin(Self::TAG);
        w.header(&self.header);
        w.0.extend_from_slice(&self.node.0);
        w.u8(self.level);
        let text = self.text().as_bytes();
        w.u32(text.len() as u32);
        w.0.extend_from_slice(text);
        out.extend_from_slice(&w.0);
    }
    fn read(bytes: &[u8]) -> Result<(Self, Vec<f32>), WireError> {
        let mut r = open(bytes, Self::TAG, Self::NAME)?;
        let header = r.header()?;
        let mut node = [0u8; 32];
        node.copy_from_slice(r.take(32)?);
        let level = r.u8()?;
        let len = r.u32()? as usize;
        if len > LOG_TEXT {
            return Err(WireError::Invalid(MessageError::Text(format!("{len} bytes, at most {LOG_TEXT}"))));
        }
        let mut text = [0u8; LOG_TEXT];
        text[..len].copy_from_slice(r.take(len)?);
        r.end()?;
        let m = Self { header, node: Name32(node), level, len: len as u16, text };
        m.validate()?;
        Ok((m, vec![]))
    }
}

impl WireMessage for EpisodeEvent {
    const TAG: u8 = 6;
    const NAME: &'static str = "EpisodeEvent";
    fn header(&self) -> &Header {
        &self.header
    }
    fn write(&self, _: &[f32], out: &mut Vec<u8>) {
        let mut w = begin(Self::TAG);
        w.header(&self.header);
        w.u64(self.goal_id);
        w.u8(self.kind as u8);
        w.u8(self.success as u8);
        w.u32(self.steps);
        w.f64(self.spl);
        w.f64(self.path_length_m);
        w.f64(self.geodesic_m);
        out.extend_from_slice(&w.0);
    }
    fn read(bytes: &[u8]) -> Result<(Self, Vec<f32>), WireError> {
        let mut r = open(bytes, Self::TAG, Self::NAME)?;
        let header = r.header()?;
        let goal_id = r.u64()?;
        let kind = match r.u8()? {
            0 => EpisodeEventKind::Started,
            1 => EpisodeEventKind::Finished,
            2 => EpisodeEventKind::GoalUnreachable,
            3 => EpisodeEventKind::ContextReady,
            4 => EpisodeEventKind::Aborted,
            5 => EpisodeEventKind::KeyframesSelected,
            6 => EpisodeEventKind::ContextComplete,
            k => return Err(WireError::Kind(k)),
        };
        let success = r.u8()? != 0;
        let m = Self { header, goal_id, kind, success, steps: r.u32()?, spl: r.f64()?, path_length_m: r.f64()?, geodesic_m: r.f64()? };
        r.end()?;
        Ok((m, vec![]))
    }
}

impl WireMessage for ActionLabel {
    const TAG: u8 = 8;
    const NAME: &'static str = "ActionLabel";
    fn header(&self) -> &Header {
        &self.header
    }
    fn write(&self, _: &[f32], out: &mut Vec<u8>) {
        let mut w = begin(Self::TAG);
        w.header(&self.header);
        w.u64(self.goal_id);
        w.u64(self.request_seq);
        w.f64(self.goal_m[0]);
        w.f64(self.goal_m[1]);
        w.pose(&self.world_from_base);
        w.u32(self.len);
        w.0.extend_from_slice(&self.actions);
        w.0.extend_from_slice(&self.teacher.0);
        out.extend_from_slice(&w.0);
    }
    fn read(bytes: &[u8]) -> Result<(Self, Vec<f32>), WireError> {
        let mut r = open(bytes, Self::TAG, Self::NAME)?;
        let header = r.header()?;
        let (goal_id, request_seq) = (r.u64()?, r.u64()?);
        let goal_m = [r.f64()?, r.f64()?];
        let world_from_base = r.pose()?;
        let len = r.u32()?;
        let mut actions = [0u8; MAX_CHUNK];
        actions.copy_from_slice(r.take(MAX_CHUNK)?);
        let mut teacher = [0u8; 32];
        teacher.copy_from_slice(r.take(32)?);
        r.end()?;
        let m = Self { header, goal_id, request_seq, goal_m, world_from_base, len, actions, teacher: Name32(teacher) };
        m.validate()?;
        Ok((m, vec![]))
    }
}

/// Encodes a message and its payload.
pub fn encode<M: WireMessage>(m: &M, payload: &[f32]) -> Vec<u8> {
    let mut out = Vec::new();
    m.write(payload, &mut out);
    out
}

/// Decodes and validates a message.
pub fn decode<M: WireMessage>(bytes: &[u8]) -> Result<(M, Vec<f32>), WireError> {
    M::read(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn depth() -> (DepthFrameHeader, Vec<f32>) {
        let h = DepthFrameHeader {
            header: Header { seq: 7, stamp_ns: 123, frame_id: Name32::new("camera_optical") },
            intrinsics: CameraIntrinsics { width: 4, height: 2, fx: 2.0, fy: 2.0, cx: 2.0, cy: 1.0 },
            world_from_camera: Pose3::planar(1.0, 2.0, 0.6, 0.5),
        };
        (h, vec![1.0, 2.0, 0.0, f32::NAN, 3.0, f32::INFINITY, 4.0, 5.0])
    }

    #[test]
    fn a_log_line_round_trips_cut_at_a_character_boundary() {
        let long = "é".repeat(200);
        let l = LogLine::new(Header { seq: 3, ..Default::default() }, "planner", LOG_WARNING, &long);
        assert_eq!(l.text().len(), 240);
        assert_eq!(l.text(), "é".repeat(120));
        let (back, _) = decode::<LogLine>(&encode(&l, &[])).expect("log line");
        assert_eq!(back, l);
        assert_eq!(type_name_of(&encode(&l, &[])), Some("LogLine"));
        let mut bad = encode(&LogLine::new(Header::default(), "n", LOG_INFO, "ab"), &[]);
        let at = bad.len() - 2;
        bad[at] = 0xff;
        assert!(decode::<LogLine>(&bad).expect_err("not UTF-8").to_string().contains("UTF-8"));
        let json = serde_json::to_value(l).expect("json");
        assert_eq!(json["node"], "planner");
        assert_eq!(json["level"], 3);
    }

    #[test]
    fn a_frame_names_its_type_before_it_is_decoded() {
        let (h, p) = depth();
        assert_eq!(type_name_of(&encode(&h, &p)), Some("DepthFrame"));
        let e = EpisodeEvent::default();
        assert_eq!(type_name_of(&encode(&e, &[])), Some("EpisodeEvent"));
        let mut bad = encode(&e, &[]);
        bad[3] = 99;
        assert_eq!(type_name_of(&bad), None);
        assert_eq!(type_name_of(b"VNX\x01\x02"), None);
        assert_eq!(type_name_of(b"VN"), None);
    }

    /// JSON is for people (`vnt topic echo`): serde_json's parser may round a float's last
    /// bit, so the lossless record of a message is its wire frame, not this.
    #[test]
    fn every_field_reaches_json_and_bad_json_names_the_field() {
        let (mut h, _) = depth();
        h.world_from_camera = Pose3::planar(1.0, 2.0, 0.5, 0.0);
        let text = serde_json::to_string(&h).expect("json");
        assert!(text.contains(r#""frame_id":"camera_optical""#), "{text}");
        assert_eq!(serde_json::from_str::<DepthFrameHeader>(&text).expect("back"), h);
        let r = RobotPose { header: h.header, world_from_base: Pose3::planar(1.0, 2.0, 0.0, 0.0), command_stamp_ns: 42 };
        assert_eq!(serde_json::from_str::<RobotPose>(&serde_json::to_string(&r).expect("json")).expect("back"), r);
        let e = EpisodeEvent { kind: EpisodeEventKind::ContextComplete, success: true, steps: 3, ..Default::default() };
        let text = serde_json::to_string(&e).expect("json");
        assert!(text.contains(r#""kind":"ContextComplete""#), "{text}");
        assert_eq!(serde_json::from_str::<EpisodeEvent>(&text).expect("back"), e);
        let err = serde_json::from_str::<RobotPose>(&text).expect_err("an event is not a pose").to_string();
        assert!(err.contains("goal_id") || err.contains("unknown field"), "{err}");
        let long = format!(r#"{{"seq":1,"stamp_ns":2,"frame_id":"{}"}}"#, "x".repeat(33));
        assert!(serde_json::from_str::<Header>(&long).expect_err("too long").to_string().contains("at most 32 bytes"));
    }

    #[test]
    fn round_trips() {
        let (h, p) = depth();
        let (h2, p2) = decode::<DepthFrameHeader>(&encode(&h, &p)).expect("depth");
        assert_eq!(h2, h);
        assert_eq!(p2.len(), p.len());
        assert!(p2[3].is_nan() && p2[0] == 1.0);
        assert!((h2.world_from_camera.yaw() - 0.5).abs() < 1e-12);
        let c = ActionChunk::new(h.header, 3, Pose3::planar(0.0, 0.0, 0.0, 1.0), &[1, 1, 2, 0]).expect("chunk");
        assert_eq!(decode::<ActionChunk>(&encode(&c, &[])).expect("chunk").0.actions(), &[1, 1, 2, 0]);
        let g = Goal { header: h.header, goal_id: 9, position_m: [3.0, -4.0] };
        assert_eq!(decode::<Goal>(&encode(&g, &[])).expect("goal").0, g);
        let r = RobotPose { header: h.header, world_from_base: Pose3::planar(1.0, 2.0, 0.0, 0.5), command_stamp_ns: 1_765_000_000_123_456_789 };
        assert_eq!(decode::<RobotPose>(&encode(&r, &[])).expect("pose").0, r);
        let e = EpisodeEvent { kind: EpisodeEventKind::Finished, success: true, spl: 0.9, ..Default::default() };
        assert_eq!(decode::<EpisodeEvent>(&encode(&e, &[])).expect("event").0, e);
        for kind in [EpisodeEventKind::KeyframesSelected, EpisodeEventKind::ContextComplete] {
            let m = EpisodeEvent { kind, success: true, steps: 107, ..Default::default() };
            assert_eq!(decode::<EpisodeEvent>(&encode(&m, &[])).expect("marker").0, m);
        }
        // The first kind after the last is an error naming it, not a default.
        let mut bad = encode(&EpisodeEvent { kind: EpisodeEventKind::ContextComplete, ..Default::default() }, &[]);
        let at = 5 + 48 + 8;
        assert_eq!(bad[at], 6);
        bad[at] = 7;
        assert!(matches!(decode::<EpisodeEvent>(&bad), Err(WireError::Kind(7))));
        let k = KeyframeEmbeddingHeader { tokens: 2, dim: 3, encoder: Name32::new("patch-cnn-v1"), ..Default::default() };
        let (k2, kp) = decode::<KeyframeEmbeddingHeader>(&encode(&k, &[1.0; 6])).expect("emb");
        assert_eq!((k2.encoder.as_str(), kp.len()), ("patch-cnn-v1", 6));
    }

    #[test]
    fn an_action_label_round_trips_and_bad_labels_name_their_field() {
        let mut l = ActionLabel {
            header: Header { seq: 4, stamp_ns: 99, frame_id: Name32::new("map") },
            goal_id: 3,
            request_seq: 17,
            goal_m: [2.5, -1.0],
            world_from_base: Pose3::planar(1.0, 2.0, 0.0, 0.7),
            len: 3,
            teacher: Name32::new("octomap-astar"),
            ..Default::default()
        };
        l.actions[..3].copy_from_slice(&[2, 1, 1]);
        let bytes = encode(&l, &[]);
        assert_eq!(type_name_of(&bytes), Some("ActionLabel"));
        let back = decode::<ActionLabel>(&bytes).expect("label").0;
        assert_eq!((back, back.actions(), back.teacher.as_str()), (l, &[2u8, 1, 1][..], "octomap-astar"));
        let bad = |f: fn(&mut ActionLabel)| {
            let mut m = l;
            f(&mut m);
            decode::<ActionLabel>(&encode(&m, &[])).expect_err("bad label").to_string()
        };
        assert!(bad(|m| m.len = 0).contains("label of 0 actions"));
        assert!(bad(|m| m.actions[1] = 7).contains("unknown action 7"));
        assert!(bad(|m| m.goal_m[1] = f64::NAN).contains("goal_m: not finite"));
        assert!(bad(|m| m.world_from_base.orientation_xyzw = [0.0; 4]).contains("quaternion norm"));
        assert!(decode::<ActionLabel>(&bytes[..bytes.len() - 1]).expect_err("short").to_string().contains("truncated"));
    }

    /// Each bad input and the error it must give.
    #[test]
    fn bad_input_table() {
        let (h, p) = depth();
        let good = encode(&h, &p);
        let mut neg = p.clone();
        neg[1] = -1.0;
        let mut bad_q = h;
        bad_q.world_from_camera.orientation_xyzw = [0.0, 0.0, 0.0, 2.0];
        let mut nan_pose = h;
        nan_pose.world_from_camera.position_m[0] = f64::NAN;
        let mut bad_k = h;
        bad_k.intrinsics.fx = 0.0;
        let cases: Vec<(&str, Vec<u8>, &str)> = vec![
            ("empty", vec![], "truncated"),
            ("wrong magic", b"XYZ\x01\x01".to_vec(), "not a VNT message"),
            ("wrong type", encode(&Goal::default(), &[]), "type tag"),
            ("truncated header", good[..20].to_vec(), "truncated"),
            ("payload size", encode(&h, &p[..5]), "payload has 5 pixels"),
            ("ragged payload", [good.clone(), vec![0u8]].concat(), "whole number of f32"),
            ("negative depth", encode(&h, &neg), "negative"),
            ("unnormalized quaternion", encode(&bad_q, &p), "quaternion norm"),
            ("NaN position", encode(&nan_pose, &p), "position_m: not finite"),
            ("zero focal length", encode(&bad_k, &p), "intrinsics: fx"),
            (
                "future version",
                {
                    let mut v = good.clone();
                    v[4] = 9;
                    v
                },
                "wire version 9",
            ),
        ];
        for (name, bytes, want) in cases {
            let e = decode::<DepthFrameHeader>(&bytes).expect_err(name).to_string();
            assert!(e.contains(want), "{name}: got `{e}`, want `{want}`");
        }
        let mut chunk = encode(&ActionChunk::new(Header::default(), 1, Pose3::default(), &[1]).expect("ok"), &[]);
        let n = chunk.len();
        chunk[n - MAX_CHUNK] = 9;
        assert!(decode::<ActionChunk>(&chunk).expect_err("action 9").to_string().contains("unknown action 9"));
        let g = encode(&Goal { position_m: [f64::INFINITY, 0.0], ..Default::default() }, &[]);
        assert!(decode::<Goal>(&g).is_err());
        assert!(decode::<Goal>(&[encode(&Goal::default(), &[]), vec![1]].concat()).expect_err("trailing").to_string().contains("trailing"));
    }

    #[test]
    fn decoding_never_panics_on_garbage() {
        let mut x: u64 = 0x1234_5678;
        for len in 0..300 {
            let bytes: Vec<u8> = (0..len)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    x as u8
                })
                .collect();
            let mut framed = vec![b'V', b'N', b'T', 1, VERSION];
            framed.extend_from_slice(&bytes);
            let _ = decode::<DepthFrameHeader>(&bytes);
            let _ = decode::<DepthFrameHeader>(&framed);
            let _ = decode::<ActionChunk>(&framed);
            let _ = decode::<KeyframeEmbeddingHeader>(&framed);
            let _ = decode::<ActionLabel>(&framed);
        }
    }
}
