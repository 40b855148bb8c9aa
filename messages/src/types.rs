use thiserror::Error;

/// Why a message is rejected.
#[derive(Debug, Error, PartialEq)]
pub enum MessageError {
    #[error("{field}: not finite ({value})")]
    NotFinite { field: &'static str, value: f64 },
    #[error("orientation_xyzw: quaternion norm {norm} is not 1 (tolerance 1e-3)")]
    NotNormalized { norm: f64 },
    #[error("intrinsics: {0}")]
    Intrinsics(String),
    #[error("depth_m: payload has {got} pixels, header says {width} x {height}")]
    PayloadSize { got: usize, width: u32, height: u32 },
    #[error("depth_m: pixel {index} is negative ({value} m)")]
    NegativeDepth { index: usize, value: f32 },
    #[error("embedding: payload has {got} floats, header says {tokens} x {dim}")]
    EmbeddingSize { got: usize, tokens: u32, dim: u32 },
    #[error("action chunk: {0}")]
    Actions(String),
    #[error("log line: {0}")]
    Text(String),
}

/// A fixed-size, NUL-padded UTF-8 name (frame ids, encoder names).
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Name32(pub [u8; 32]);

impl Name32 {
    /// Truncates to 32 bytes at a character boundary.
    pub fn new(s: &str) -> Self {
        let mut b = [0u8; 32];
        let mut end = s.len().min(32);
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        b[..end].copy_from_slice(&s.as_bytes()[..end]);
        Self(b)
    }

    pub fn as_str(&self) -> &str {
        let end = self.0.iter().position(|&c| c == 0).unwrap_or(32);
        std::str::from_utf8(&self.0[..end]).unwrap_or("")
    }
}

/// As its string: a frame id reads `"map"`, not 32 bytes.
impl serde::Serialize for Name32 {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl<'de> serde::Deserialize<'de> for Name32 {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        if s.len() > 32 || s.contains('\0') {
            return Err(serde::de::Error::custom(format!("name {s:?}: at most 32 bytes, no NUL")));
        }
        Ok(Self::new(&s))
    }
}

impl std::fmt::Debug for Name32 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

/// Sequence number, acquisition time and frame of every message.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Header {
    pub seq: u64,
    pub stamp_ns: u64,
    pub frame_id: Name32,
}

/// A rigid transform `parent_from_child`: position (m) and unit quaternion (x, y, z, w).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose3 {
    pub position_m: [f64; 3],
    pub orientation_xyzw: [f64; 4],
}

impl Default for Pose3 {
    fn default() -> Self {
        Self { position_m: [0.0; 3], orientation_xyzw: [0.0, 0.0, 0.0, 1.0] }
    }
}

impl Pose3 {
    /// A level pose at height `z` with heading `yaw` (rad, CCW about z).
    pub fn planar(x: f64, y: f64, z: f64, yaw: f64) -> Self {
        Self { position_m: [x, y, z], orientation_xyzw: [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()] }
    }

    /// Heading about z (rad).
    pub fn yaw(&self) -> f64 {
        let [x, y, z, w] = self.orientation_xyzw;
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }

    pub fn validate(&self) -> Result<(), MessageError> {
        for v in self.position_m {
            if !v.is_finite() {
                return Err(MessageError::NotFinite { field: "position_m", value: v });
            }
        }
        for v in self.orientation_xyzw {
            if !v.is_finite() {
                return Err(MessageError::NotFinite { field: "orientation_xyzw", value: v });
            }
        }
        let norm = self.orientation_xyzw.iter().map(|v| v * v).sum::<f64>().sqrt();
        if (norm - 1.0).abs() > 1e-3 {
            return Err(MessageError::NotNormalized { norm });
        }
        Ok(())
    }
}

/// Pinhole intrinsics (pixels); pixel (u, v) has its centre at (u + 0.5, v + 0.5).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraIntrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl CameraIntrinsics {
    pub fn validate(&self) -> Result<(), MessageError> {
        if self.width == 0 || self.height == 0 {
            return Err(MessageError::Intrinsics(format!("empty image {} x {}", self.width, self.height)));
        }
        for (name, v) in [("fx", self.fx), ("fy", self.fy), ("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() || (name.starts_with('f') && v <= 0.0) {
                return Err(MessageError::Intrinsics(format!("{name} = {v}")));
            }
        }
        Ok(())
    }
}

/// Header of a depth frame; the payload is `width * height` `f32` metres, row-major.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthFrameHeader {
    pub header: Header,
    pub intrinsics: CameraIntrinsics,
    /// Pose of the camera's optical centre in the world frame (heading = its forward axis).
    pub world_from_camera: Pose3,
}

impl DepthFrameHeader {
    /// Checks the header against its payload. NaN, 0 and +-Inf pixels are "no reading" (REP
    /// 117/118) and pass; negative depths are an error. Returns the number of valid pixels.
    pub fn validate(&self, depth_m: &[f32]) -> Result<usize, MessageError> {
        self.intrinsics.validate()?;
        self.world_from_camera.validate()?;
        let (w, h) = (self.intrinsics.width, self.intrinsics.height);
        if depth_m.len() != w as usize * h as usize {
            return Err(MessageError::PayloadSize { got: depth_m.len(), width: w, height: h });
        }
        let mut valid = 0;
        for (index, &value) in depth_m.iter().enumerate() {
            if value.is_finite() {
                if value < 0.0 {
                    return Err(MessageError::NegativeDepth { index, value });
                }
                valid += (value > 0.0) as usize;
            }
        }
        Ok(valid)
    }
}

/// Planar robot pose from odometry or localization.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotPose {
    pub header: Header,
    pub world_from_base: Pose3,
    /// Stamp of the last action command the robot executed (0: none yet). A camera also
    /// publishes poses of its own while the robot waits, so a controller takes the pose that
    /// echoes its command for the one its command produced.
    pub command_stamp_ns: u64,
}

/// A point goal in the world frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Goal {
    pub header: Header,
    pub goal_id: u64,
    pub position_m: [f64; 2],
}

impl Goal {
    pub fn validate(&self) -> Result<(), MessageError> {
        for v in self.position_m {
            if !v.is_finite() {
                return Err(MessageError::NotFinite { field: "position_m", value: v });
            }
        }
        Ok(())
    }
}

/// Discrete actions, as in the paper.
pub const ACTION_STOP: u8 = 0;
pub const ACTION_FORWARD: u8 = 1;
pub const ACTION_TURN_LEFT: u8 = 2;
pub const ACTION_TURN_RIGHT: u8 = 3;
pub const MAX_CHUNK: usize = 16;

/// A chunk of planned actions for one goal.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionChunk {
    pub header: Header,
    pub goal_id: u64,
    /// Pose the plan was made from.
    pub world_from_base: Pose3,
    pub len: u32,
    pub actions: [u8; MAX_CHUNK],
}

impl ActionChunk {
    pub fn new(header: Header, goal_id: u64, world_from_base: Pose3, actions: &[u8]) -> Result<Self, MessageError> {
        if actions.len() > MAX_CHUNK {
            return Err(MessageError::Actions(format!("{} actions, at most {MAX_CHUNK}", actions.len())));
        }
        let mut a = [0u8; MAX_CHUNK];
        a[..actions.len()].copy_from_slice(actions);
        let c = Self { header, goal_id, world_from_base, len: actions.len() as u32, actions: a };
        c.validate()?;
        Ok(c)
    }

    pub fn actions(&self) -> &[u8] {
        &self.actions[..(self.len as usize).min(MAX_CHUNK)]
    }

    pub fn validate(&self) -> Result<(), MessageError> {
        if self.len as usize > MAX_CHUNK {
            return Err(MessageError::Actions(format!("len {} > {MAX_CHUNK}", self.len)));
        }
        if let Some(bad) = self.actions().iter().find(|&&a| a > ACTION_TURN_RIGHT) {
            return Err(MessageError::Actions(format!("unknown action {bad}")));
        }
        self.world_from_base.validate()
    }
}

/// A teacher's action chunk for a state the robot visited: what an expert would have done
/// from `world_from_base` toward `goal_m`, labelling the planner's answer to the goal request
/// `request_seq` of goal `goal_id`. A learning planner trains on these (`planner --learn`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionLabel {
    pub header: Header,
    pub goal_id: u64,
    pub request_seq: u64,
    pub goal_m: [f64; 2],
    /// The query pose the chunk was planned from.
    pub world_from_base: Pose3,
    pub len: u32,
    pub actions: [u8; MAX_CHUNK],
    /// Which expert labelled it (`geodesic`, `octomap-astar`).
    pub teacher: Name32,
}

impl ActionLabel {
    pub fn actions(&self) -> &[u8] {
        &self.actions[..(self.len as usize).min(MAX_CHUNK)]
    }

    pub fn validate(&self) -> Result<(), MessageError> {
        if self.len == 0 || self.len as usize > MAX_CHUNK {
            return Err(MessageError::Actions(format!("label of {} actions, 1 to {MAX_CHUNK}", self.len)));
        }
        if let Some(bad) = self.actions().iter().find(|&&a| a > ACTION_TURN_RIGHT) {
            return Err(MessageError::Actions(format!("unknown action {bad}")));
        }
        for v in self.goal_m {
            if !v.is_finite() {
                return Err(MessageError::NotFinite { field: "goal_m", value: v });
            }
        }
        self.world_from_base.validate()
    }
}

/// Header of a keyframe embedding; the payload is `tokens * dim` `f32`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyframeEmbeddingHeader {
    pub header: Header,
    /// Sequence number of the depth frame it encodes.
    pub frame_seq: u64,
    pub world_from_camera: Pose3,
    pub tokens: u32,
    pub dim: u32,
    /// Encoder name and version (`patch-cnn-v1`, `defm-vit-s14`).
    pub encoder: Name32,
}

impl KeyframeEmbeddingHeader {
    pub fn validate(&self, payload: &[f32]) -> Result<(), MessageError> {
        self.world_from_camera.validate()?;
        if payload.len() != self.tokens as usize * self.dim as usize {
            return Err(MessageError::EmbeddingSize { got: payload.len(), tokens: self.tokens, dim: self.dim });
        }
        if let Some(v) = payload.iter().find(|v| !v.is_finite()) {
            return Err(MessageError::NotFinite { field: "embedding", value: *v as f64 });
        }
        Ok(())
    }
}

#[repr(u8)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum EpisodeEventKind {
    #[default]
    Started = 0,
    Finished = 1,
    GoalUnreachable = 2,
    /// The exploration that builds the spatial context has been played out.
    ContextReady = 3,
    /// The episode ran out of steps or its controller gave up.
    Aborted = 4,
    /// The keyframe filter has offered every frame of the exploration that `ContextReady`
    /// announced: `steps` is the number of keyframes it kept among them; `success` is false
    /// when it missed some of the exploration's frames (the context would not be the one
    /// the exploration defines). Published by the filter, repeated with `ContextReady`.
    KeyframesSelected = 5,
    /// The planner holds every keyframe that `KeyframesSelected` counted: a goal sent now is
    /// planned with the whole exploration context. `steps`: the keyframes in its context;
    /// `success` false carries on the filter's "incomplete". Published by the planner.
    ContextComplete = 6,
}

/// Start and end of an episode, with its score when it ends (from the simulator's ground truth).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeEvent {
    pub header: Header,
    pub goal_id: u64,
    pub kind: EpisodeEventKind,
    pub success: bool,
    pub steps: u32,
    pub spl: f64,
    pub path_length_m: f64,
    pub geodesic_m: f64,
}

/// Bytes of text a [`LogLine`] carries; a longer line is cut at a character boundary.
pub const LOG_TEXT: usize = 240;

/// Severity, as Foxglove's `Log` numbers it.
pub const LOG_INFO: u8 = 2;
pub const LOG_WARNING: u8 = 3;
pub const LOG_ERROR: u8 = 4;

/// One line a node wrote to its output, as the launcher publishes it on `log`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LogLine {
    pub header: Header,
    /// The node that wrote it (its manifest name).
    pub node: Name32,
    /// `LOG_INFO`, `LOG_WARNING` or `LOG_ERROR`.
    pub level: u8,
    pub len: u16,
    pub text: [u8; LOG_TEXT],
}

impl Default for LogLine {
    fn default() -> Self {
        Self { header: Header::default(), node: Name32::default(), level: LOG_INFO, len: 0, text: [0; LOG_TEXT] }
    }
}

impl LogLine {
    pub fn new(header: Header, node: &str, level: u8, line: &str) -> Self {
        let mut end = line.len().min(LOG_TEXT);
        while !line.is_char_boundary(end) {
            end -= 1;
        }
        let mut text = [0u8; LOG_TEXT];
        text[..end].copy_from_slice(&line.as_bytes()[..end]);
        Self { header, node: Name32::new(node), level, len: end as u16, text }
    }

    pub fn text(&self) -> &str {
        std::str::from_utf8(&self.text[..(self.len as usize).min(LOG_TEXT)]).unwrap_or("")
    }

    pub fn validate(&self) -> Result<(), MessageError> {
        if self.len as usize > LOG_TEXT || std::str::from_utf8(&self.text[..(self.len as usize).min(LOG_TEXT)]).is_err() {
            return Err(MessageError::Text(format!("{} bytes, at most {LOG_TEXT} of UTF-8", self.len)));
        }
        if !(LOG_INFO..=LOG_ERROR).contains(&self.level) {
            return Err(MessageError::Text(format!("level {}", self.level)));
        }
        Ok(())
    }
}

impl serde::Serialize for LogLine {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let mut st = s.serialize_struct("LogLine", 4)?;
        st.serialize_field("header", &self.header)?;
        st.serialize_field("node", &self.node)?;
        st.serialize_field("level", &self.level)?;
        st.serialize_field("text", self.text())?;
        st.end()
    }
}

/// The form [`LogLine`] serializes to: the text as a string (cut at `LOG_TEXT` bytes).
impl<'de> serde::Deserialize<'de> for LogLine {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(serde::Deserialize)]
        struct Form {
            header: Header,
            node: Name32,
            level: u8,
            text: String,
        }
        let f = Form::deserialize(d)?;
        Ok(LogLine::new(f.header, f.node.as_str(), f.level, &f.text))
    }
}
