//! The simulated robot: a depth camera on a differential base in a `sim` world. It renders a
//! frame after every executed action (and when reset), optionally first plays out a recorded
//! exploration (the trajectory that builds the planner's spatial context), and executes the
//! discrete actions it receives.

use crate::{header, pose3};
use messages::{CameraIntrinsics, DepthFrameHeader, RobotPose};
use sim::rng::Rng;
use sim::{Action, CameraConfig, DepthRenderer, NavGrid, Pose2, World};
use transport::Clock;

pub struct SimCamera {
    pub world: World,
    pub nav: NavGrid,
    renderer: DepthRenderer,
    pub pose: Pose2,
    seq: u64,
    rng: Rng,
    noise: bool,
    command_stamp_ns: u64,
}

/// What a camera keeps across its own restarts (`--state-file`): where the robot is, the
/// last frame number and the last command executed.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RobotState {
    pub world: String,
    pub pose: [f64; 3],
    pub seq: u64,
    pub playback_frames: usize,
    /// The last command executed, so that a re-sent one is answered, not run twice.
    #[serde(default)]
    pub command_stamp_ns: u64,
    /// Simulation time (on `--clock sim`), so that a restarted camera's time goes on.
    #[serde(default)]
    pub sim_time_ns: u64,
}

/// Frame numbers a resumed camera may continue from: far beyond any run's, and far from the
/// end of `u64`, which the next frame's number would overflow.
const MAX_RESUMED_SEQ: u64 = 1 << 62;

impl RobotState {
    /// The state `cam` is in now.
    pub fn of(cam: &SimCamera, playback_frames: usize) -> Self {
        Self {
            world: cam.world.name.clone(),
            pose: [cam.pose.x, cam.pose.y, cam.pose.heading],
            seq: cam.seq,
            playback_frames,
            command_stamp_ns: cam.command_stamp_ns,
            sim_time_ns: 0,
        }
    }

    /// Reads a state file written for `cam`'s world and an exploration of `playback_frames`.
    /// The file outlives the process that wrote it (another run's file, a damaged disk, a
    /// hand edit), so every field is checked before the robot is put anywhere.
    pub fn parse(bytes: &[u8], cam: &SimCamera, playback_frames: usize) -> Result<Self, String> {
        let s: RobotState = serde_json::from_slice(bytes).map_err(|e| format!("not a sim_camera state: {e}"))?;
        if s.world != cam.world.name || s.playback_frames != playback_frames {
            return Err(format!(
                "state of world {} with {} exploration frames, this camera runs {} with {playback_frames}",
                s.world, s.playback_frames, cam.world.name
            ));
        }
        if !s.pose.iter().all(|v| v.is_finite()) {
            return Err("field `pose` is not finite".into());
        }
        let (i, j) = cam.world.height_m.cell_of(s.pose[0], s.pose[1]);
        if cam.world.height_m.get(i, j).is_none() {
            return Err(format!("field `pose`: ({}, {}) is outside world {}", s.pose[0], s.pose[1], cam.world.name));
        }
        if s.seq >= MAX_RESUMED_SEQ {
            return Err(format!("field `seq`: {} is past any frame number a camera reaches", s.seq));
        }
        Ok(s)
    }

    /// Puts `cam` back where this state left it.
    pub fn apply(&self, cam: &mut SimCamera) {
        cam.teleport(Pose2::new(self.pose[0], self.pose[1], self.pose[2]));
        cam.resume_after(self.seq);
        cam.resume_command(self.command_stamp_ns);
    }
}

/// One rendered observation.
pub struct Observation {
    pub depth: DepthFrameHeader,
    pub pixels_m: Vec<f32>,
    pub pose: RobotPose,
}

impl SimCamera {
    pub fn new(world: World, start: Pose2, camera: CameraConfig, seed: u64, noise: bool) -> Self {
        let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
        Self { world, nav, renderer: DepthRenderer::new(camera), pose: start, seq: 0, rng: Rng::new(seed), noise, command_stamp_ns: 0 }
    }

    pub fn pixels(&self) -> usize {
        let k = self.renderer.config.intrinsics;
        (k.width * k.height) as usize
    }

    /// Moves the robot without simulating the motion (episode start, bag replay).
    pub fn teleport(&mut self, pose: Pose2) {
        self.pose = pose;
    }

    /// Executes one action with the simulator's collision handling; returns whether it
    /// collided.
    pub fn execute(&mut self, a: Action) -> bool {
        let s = sim::robot::step(&self.nav, self.pose, a);
        self.pose = s.pose;
        s.collided
    }

    /// Takes an action command stamped `stamp_ns`: whether it is new, and so to be executed,
    /// rather than the last one again (a controller re-sends a command whose pose it did not
    /// get). The poses rendered from now on echo the stamp.
    pub fn command(&mut self, stamp_ns: u64) -> bool {
        if stamp_ns != 0 && stamp_ns == self.command_stamp_ns {
            return false;
        }
        self.command_stamp_ns = stamp_ns;
        true
    }

    /// The stamp of the last command executed (see [`SimCamera::command`]).
    pub fn command_stamp_ns(&self) -> u64 {
        self.command_stamp_ns
    }

    /// Restores the last command's stamp (a restarted camera resuming its state).
    pub fn resume_command(&mut self, stamp_ns: u64) {
        self.command_stamp_ns = stamp_ns;
    }

    /// The number of the last frame rendered.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Continues the frame numbering after `seq` (a restarted camera resuming its state).
    pub fn resume_after(&mut self, seq: u64) {
        self.seq = seq;
    }

    /// Renders the current view, stamped by `clock`.
    pub fn observe(&mut self, clock: &Clock) -> Observation {
        self.seq += 1;
        let img = self.renderer.render(&self.world, self.pose.x, self.pose.y, self.pose.heading, if self.noise { Some(&mut self.rng) } else { None });
        let k = self.renderer.config.intrinsics;
        let h = header(self.seq, clock, "camera_optical");
        let world_from_camera = pose3(self.pose, self.renderer.config.mount_height_m);
        Observation {
            depth: DepthFrameHeader {
                header: h,
                intrinsics: CameraIntrinsics { width: k.width, height: k.height, fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy },
                world_from_camera,
            },
            pixels_m: img.depth_m,
            pose: RobotPose {
                header: messages::Header { frame_id: messages::Name32::new("base_link"), ..h },
                world_from_base: pose3(self.pose, 0.0),
                command_stamp_ns: self.command_stamp_ns,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera at a free point of validation world 0, heading 0.3 rad, and that start pose.
    fn camera_in_val0() -> (SimCamera, Pose2) {
        let world = sim::procgen::generate(sim::procgen::Split::Val, 0, &Default::default());
        let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
        let comp = nav.largest_component().expect("a component");
        let start = sim::episodes::random_free_point(&nav, comp, &mut Rng::new(1)).map(|(x, y)| Pose2::new(x, y, 0.3)).expect("free point");
        (SimCamera::new(world, start, CameraConfig::default(), 0, false), start)
    }

    #[test]
    fn frames_carry_the_pose_and_pass_validation() {
        let (mut cam, _) = camera_in_val0();
        let o = cam.observe(&Clock::sim(5));
        assert_eq!(o.pixels_m.len(), cam.pixels());
        assert!(o.depth.validate(&o.pixels_m).expect("valid") > 0);
        assert_eq!(o.depth.header.stamp_ns, 5);
        assert!((o.pose.world_from_base.yaw() - 0.3).abs() < 1e-9);
        assert!((o.depth.world_from_camera.position_m[2] - 0.6).abs() < 1e-12);
        // A turn changes the heading by 30 degrees and the next frame's sequence number.
        cam.execute(Action::TurnLeft);
        let o2 = cam.observe(&Clock::sim(6));
        assert_eq!(o2.depth.header.seq, o.depth.header.seq + 1);
        assert!((o2.pose.world_from_base.yaw() - (0.3 + 30f64.to_radians())).abs() < 1e-9);
        assert_eq!(o2.pose.command_stamp_ns, 0, "no command yet");
        // A command's poses echo its stamp; the same command again is not executed twice.
        assert!(cam.command(77));
        assert!(!cam.command(77), "a re-sent command is not new");
        assert_eq!(cam.observe(&Clock::sim(7)).pose.command_stamp_ns, 77);
        assert!(cam.command(78) && cam.command(0) && cam.command(0), "unstamped commands are always new");
    }

    #[test]
    fn a_state_file_resumes_the_camera_and_a_bad_one_names_its_field() {
        let (mut cam, start) = camera_in_val0();
        cam.observe(&Clock::sim(1));
        cam.command(41);
        let saved = RobotState::of(&cam, 12);
        let bytes = serde_json::to_vec(&saved).expect("json");
        let mut other = SimCamera::new(cam.world.clone(), Pose2::new(start.x + 0.5, start.y, 0.0), CameraConfig::default(), 0, false);
        let s = RobotState::parse(&bytes, &other, 12).expect("its own state");
        s.apply(&mut other);
        // serde_json may round a float's last bit on reading.
        assert!((other.pose.x - start.x).abs() < 1e-9 && (other.pose.y - start.y).abs() < 1e-9);
        assert_eq!((other.seq(), other.command_stamp_ns()), (1, 41));
        assert_eq!(other.observe(&Clock::sim(2)).depth.header.seq, 2, "numbering goes on");
        let edit = |f: &dyn Fn(&mut serde_json::Value)| {
            let mut v: serde_json::Value = serde_json::from_slice(&bytes).expect("json");
            f(&mut v);
            RobotState::parse(&serde_json::to_vec(&v).expect("json"), &cam, 12).expect_err("refused")
        };
        assert!(edit(&|v| v["seq"] = serde_json::json!(u64::MAX)).contains("field `seq`"));
        assert!(edit(&|v| v["pose"][0] = serde_json::json!(1e9)).contains("field `pose`"));
        assert!(edit(&|v| v["world"] = serde_json::json!("another")).contains("state of world another"));
        assert!(RobotState::parse(&bytes, &cam, 13).expect_err("other playback").contains("13"));
        assert!(RobotState::parse(b"{\"world\": 3", &cam, 12).expect_err("torn").contains("not a sim_camera state"));
    }
}
