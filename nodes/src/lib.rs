//! `nodes`: the processes of the stack. Each binary in `src/bin/` parses its arguments,
//! joins the stack and runs the loop of a core from this library; the cores hold the logic
//! and are tested without processes.
//!
//! | binary            | subscribes                                   | publishes                          |
//! |-------------------|----------------------------------------------|------------------------------------|
//! | `sim_camera`      | `robot/action`, `robot/reset`                | `camera/depth`, `robot/pose`, `controller/episodes` (context ready) |
//! | `keyframe_filter` | `camera/depth`, `controller/episodes`        | `perception/keyframes`, `controller/episodes` (keyframes selected) |
//! | `encoder`         | `perception/keyframes`                       | `perception/embeddings`            |
//! | `planner`         | `perception/embeddings`, `robot/pose`, `planner/goal`, `controller/episodes`; with `--learn` `planner/labels` | `planner/actions`, `controller/episodes` (context complete, unreachable goals) |
//! | `teacher`         | `planner/actions`, `planner/goal`, `controller/episodes`, `perception/keyframes` | `planner/labels` |
//! | `controller`      | `planner/actions`, `robot/pose`, `controller/episodes` | `planner/goal`, `robot/action`, `robot/reset`, `controller/episodes` |
//! | `logger`          | any                                          | an MCAP file                       |
//! | `bridge`          | any (iceoryx2 side)                          | the same topics on zenoh           |
//! | `ros2_bridge`     | `robot/action`, `planner/actions`, `controller/episodes`; ROS 2 image, camera info, `/tf` or pose, `/goal_pose` | `camera/depth`, `robot/pose`, `operator/goal`; ROS 2 `/cmd_vel`, plan and path, episode |

pub mod bridge;
pub mod cli;
pub mod controller;
pub mod encoder_node;
pub mod frames;
pub mod introspect;
pub mod keyframe_node;
pub mod learner;
pub mod logger;
pub mod planner_node;
pub mod ros2;
pub mod sim_camera;
pub mod teacher;
pub mod tum;

use anyhow::Context as _;
use messages::Topic;
use transport::{Backend, Context, ZenohConfig};

/// TLS for zenoh `tls/HOST:PORT` endpoints (PEM files): see `transport::TlsConfig`.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct TlsArgs {
    /// The certificate authority that signs the peers' certificates.
    #[arg(long)]
    pub tls_ca: Option<std::path::PathBuf>,
    /// This side's certificate (required to listen, and for mutual TLS).
    #[arg(long, requires = "tls_ca")]
    pub tls_cert: Option<std::path::PathBuf>,
    /// The private key of --tls-cert.
    #[arg(long, requires = "tls_cert")]
    pub tls_key: Option<std::path::PathBuf>,
    /// Demand a certificate from every peer (mutual TLS).
    #[arg(long, requires = "tls_ca")]
    pub tls_mutual: bool,
}

impl TlsArgs {
    pub fn config(&self) -> Option<transport::TlsConfig> {
        self.tls_ca.as_ref().map(|ca| transport::TlsConfig {
            root_ca: ca.clone(),
            certificate: self.tls_cert.clone(),
            private_key: self.tls_key.clone(),
            mutual: self.tls_mutual,
        })
    }
}

/// Arguments every node takes.
#[derive(clap::Args, Clone, Debug)]
pub struct Common {
    /// Stack name: nodes of one stack see each other and nothing else.
    #[arg(long, env = "VNT_STACK", default_value = "vnt")]
    pub stack: String,
    /// Node name (defaults to the binary's role).
    #[arg(long, env = "VNT_NODE")]
    pub name: Option<String>,
    /// `iceoryx2` (shared memory, this host) or `zenoh`.
    #[arg(long, env = "VNT_TRANSPORT", default_value = "iceoryx2")]
    pub transport: String,
    /// zenoh endpoints to listen on (with `--transport zenoh`).
    #[arg(long)]
    pub zenoh_listen: Vec<String>,
    /// zenoh endpoints to connect to (with `--transport zenoh`).
    #[arg(long)]
    pub zenoh_connect: Vec<String>,
    /// Topic remapping `FROM=TO` (repeatable), e.g. `camera/depth=front/depth`.
    #[arg(long, env = "VNT_REMAP", value_delimiter = ',')]
    pub remap: Vec<String>,
    #[command(flatten)]
    pub tls: TlsArgs,
    /// Stamp with the wall clock, or follow the stack's simulation time (`sim`): the
    /// simulator's clock, carried by the stamps of every message (a manifest's
    /// `[stack] clock`).
    #[arg(long, env = "VNT_CLOCK", default_value = "wall", value_parser = ["wall", "sim"])]
    pub clock: String,
    /// iceoryx2: busy-poll the inputs instead of sleeping until notified, for a node whose
    /// latency is worth a core (a hop of about a microsecond instead of a kernel wake-up).
    #[arg(long, env = "VNT_SPIN")]
    pub spin: bool,
    /// zenoh: send everything through the link, even to a peer on this host, instead of
    /// putting large payloads in shared memory (for a network emulated on one machine).
    #[arg(long, env = "VNT_NO_ZENOH_SHM")]
    pub no_zenoh_shm: bool,
}

impl Common {
    pub fn clock(&self) -> anyhow::Result<transport::Clock> {
        transport::Clock::from_name(&self.clock).with_context(|| format!("--clock {}: expected wall or sim", self.clock))
    }

    pub fn backend(&self) -> anyhow::Result<Backend> {
        match self.transport.as_str() {
            "iceoryx2" => Ok(Backend::Iceoryx2),
            "zenoh" => Ok(Backend::Zenoh(ZenohConfig {
                mode: "peer".into(),
                listen: self.zenoh_listen.clone(),
                connect: self.zenoh_connect.clone(),
                tls: self.tls.config(),
                accept_puts: None,
                shared_memory: !self.no_zenoh_shm,
            })),
            other => anyhow::bail!("--transport {other}: expected iceoryx2 or zenoh"),
        }
    }

    pub fn context(&self, role: &str) -> anyhow::Result<Context> {
        let name = self.name.clone().unwrap_or_else(|| role.to_string());
        let ctx = Context::new(&self.backend()?, &self.stack, &name).with_context(|| format!("node {name} joining stack {}", self.stack))?;
        ctx.set_spin(self.spin);
        Ok(ctx)
    }

    /// `topic`, renamed when a `--remap` names it.
    pub fn topic<T: ?Sized>(&self, topic: Topic<T>) -> anyhow::Result<Topic<T>> {
        for r in &self.remap {
            let (from, to) = r.split_once('=').with_context(|| format!("--remap {r}: expected FROM=TO"))?;
            if from == topic.name {
                // Names live for the whole process; leaking one per remap is intended.
                return Ok(topic.renamed(Box::leak(to.to_string().into_boxed_str())));
            }
        }
        Ok(topic)
    }
}

/// Runs `f` until it returns, treating a termination request as a clean exit.
pub fn run_until_terminated(f: impl FnOnce() -> anyhow::Result<()>) -> anyhow::Result<()> {
    match f() {
        Err(e) if matches!(e.downcast_ref::<transport::TransportError>(), Some(transport::TransportError::Terminated)) => Ok(()),
        other => other,
    }
}

/// An error a restart cannot fix (a missing or invalid weights, world or bag file): the
/// process exits with `transport::watchdog::EXIT_PERMANENT` and the launcher does not
/// retry it. Bad arguments already exit with 2, which launchers treat the same way.
#[derive(Debug)]
pub struct Permanent(pub anyhow::Error);

impl std::fmt::Display for Permanent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:#} (permanent: a restart would fail the same way)", self.0)
    }
}

impl std::error::Error for Permanent {}

pub trait Permanently<T> {
    /// Marks the error [`Permanent`].
    fn permanent(self) -> anyhow::Result<T>;
}

impl<T, E: Into<anyhow::Error>> Permanently<T> for Result<T, E> {
    fn permanent(self) -> anyhow::Result<T> {
        self.map_err(|e| anyhow::Error::new(Permanent(e.into())))
    }
}

/// A node process's exit: the error printed, and the permanent exit code for a
/// [`Permanent`] one.
pub fn exit_code(r: anyhow::Result<()>) -> std::process::ExitCode {
    match r {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {e:?}");
            let permanent = e.is::<Permanent>();
            std::process::ExitCode::from(if permanent { transport::watchdog::EXIT_PERMANENT as u8 } else { 1 })
        }
    }
}

/// How many times the launcher restarted this node before (`VNT_RESTART`; 0 when started
/// by hand or for the first time). Nodes with state on disk resume from it when > 0.
pub fn restart_count() -> u32 {
    std::env::var("VNT_RESTART").ok().and_then(|v| v.parse().ok()).unwrap_or(0)
}

/// Writes `bytes` to `path` through a temporary file and a rename, so that a crash, of the
/// process or of the machine, leaves either the old or the new file, never a torn or empty
/// one: the data and the rename are synced to disk. Errors name the file.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<()> {
    replace_file(path, bytes, true)
}

/// [`write_atomic`] without the syncs: atomic against a crash of the process (what the
/// launcher restarts), not of the machine. For state rewritten at every frame, where two
/// syncs per frame would sit on the sensor-to-action path.
pub fn write_atomic_unsynced(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<()> {
    replace_file(path, bytes, false)
}

fn replace_file(path: &std::path::Path, bytes: &[u8], sync: bool) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    let named = |what: String| move |e: std::io::Error| std::io::Error::new(e.kind(), format!("{what}: {e}"));
    {
        use std::io::Write;
        let mut f = std::fs::File::create(&tmp).map_err(named(format!("creating {}", tmp.display())))?;
        f.write_all(bytes).map_err(named(format!("writing {}", tmp.display())))?;
        // On disk before the rename, which can otherwise reach the disk before its data.
        if sync {
            f.sync_all().map_err(named(format!("syncing {}", tmp.display())))?;
        }
    }
    if let Err(e) = std::fs::rename(&tmp, path) {
        let _ = std::fs::remove_file(&tmp);
        return Err(named(format!("renaming {} to {}", tmp.display(), path.display()))(e));
    }
    if !sync {
        return Ok(());
    }
    // The rename itself is durable once the directory is synced.
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
    std::fs::File::open(dir).and_then(|d| d.sync_all()).map_err(named(format!("syncing directory {}", dir.display())))
}

/// A state file a node rewrites as it runs (the point it resumes from after a restart). A
/// failed write is reported, the first at once and then at most every 10 s with a count, and
/// the node keeps running; the next save tries again. A full disk costs the resume point,
/// never the robot.
pub struct StateFile {
    pub path: std::path::PathBuf,
    synced: bool,
    failed: u64,
    reported: Option<std::time::Instant>,
}

impl StateFile {
    /// `synced`: [`write_atomic`] (survives a machine crash) or [`write_atomic_unsynced`].
    pub fn new(path: std::path::PathBuf, synced: bool) -> Self {
        Self { path, synced, failed: 0, reported: None }
    }

    /// Writes `bytes`; whether it worked.
    pub fn write(&mut self, bytes: &[u8]) -> bool {
        let r = if self.synced { write_atomic(&self.path, bytes) } else { write_atomic_unsynced(&self.path, bytes) };
        match r {
            Ok(()) => {
                if self.failed > 0 {
                    eprintln!("state file {}: written again after {} failed writes", self.path.display(), self.failed);
                    (self.failed, self.reported) = (0, None);
                }
                true
            }
            Err(e) => {
                self.failed += 1;
                if self.reported.is_none_or(|t| t.elapsed() >= std::time::Duration::from_secs(10)) {
                    eprintln!("warning: {e} ({} failed writes so far; running on, a restart would resume from the last good state)", self.failed);
                    self.reported = Some(std::time::Instant::now());
                }
                false
            }
        }
    }

    /// Failed writes since the last good one.
    pub fn failures(&self) -> u64 {
        self.failed
    }
}

/// Reports of a recurring event (a rejected message): at most `burst` lines per window, then
/// one line with how many more there were. A flood of bad input costs a few lines of log,
/// never the disk.
pub struct Throttle {
    what: String,
    burst: u32,
    every: std::time::Duration,
    window: std::time::Instant,
    shown: u32,
    suppressed: u64,
    pub total: u64,
}

impl Throttle {
    pub fn new(what: impl Into<String>, burst: u32, every: std::time::Duration) -> Self {
        Self { what: what.into(), burst, every, window: std::time::Instant::now(), shown: 0, suppressed: 0, total: 0 }
    }

    /// Counts one event; returns the lines to print (the event's own, rendered only when
    /// shown, and a summary of the window before).
    pub fn hit(&mut self, line: impl FnOnce() -> String) -> Vec<String> {
        self.total += 1;
        let mut out = self.flush();
        if self.shown < self.burst {
            self.shown += 1;
            out.push(line());
        } else {
            self.suppressed += 1;
        }
        out
    }

    /// Counts `n` events at once (a counter read from elsewhere); the lines as [`Throttle::hit`]
    /// gives them, the events beyond the window's burst counted as suppressed.
    pub fn hits(&mut self, n: u64, line: impl Fn() -> String) -> Vec<String> {
        if n == 0 {
            return vec![];
        }
        self.total += n;
        let mut out = self.flush();
        let shown = n.min(u64::from(self.burst - self.shown.min(self.burst)));
        out.extend((0..shown).map(|_| line()));
        self.shown += shown as u32;
        self.suppressed += n - shown;
        out
    }

    /// The summary line of a window that is over, if it suppressed anything.
    pub fn flush(&mut self) -> Vec<String> {
        if self.window.elapsed() < self.every {
            return vec![];
        }
        let out = (self.suppressed > 0)
            .then(|| {
                format!("{}: {} more in the last {:.0} s, not shown ({} in all)", self.what, self.suppressed, self.window.elapsed().as_secs_f64(), self.total)
            })
            .into_iter()
            .collect();
        (self.window, self.shown, self.suppressed) = (std::time::Instant::now(), 0, 0);
        out
    }
}

/// A world named on the command line: a `sim::spec` world spec (`val:3`,
/// `buildings:test:7`, `PATH.yaml`), also written `procgen:val:IDX` or `map:PATH.yaml`.
pub fn load_world(spec: &str) -> anyhow::Result<sim::World> {
    let bare = spec.strip_prefix("procgen:").or_else(|| spec.strip_prefix("map:")).unwrap_or(spec);
    Ok(sim::spec::world(bare)?)
}

pub fn pose3(p: sim::Pose2, z: f64) -> messages::Pose3 {
    messages::Pose3::planar(p.x, p.y, z, p.heading)
}

pub fn pose2(p: &messages::Pose3) -> sim::Pose2 {
    sim::Pose2::new(p.position_m[0], p.position_m[1], p.yaw())
}

/// `FIRST..=LAST` (or `FIRST-LAST`), for goal id ranges.
pub fn goal_range(s: &str) -> Result<(u64, u64), String> {
    let (a, b) = s.split_once("..=").or_else(|| s.split_once('-')).ok_or_else(|| format!("{s:?}: expected FIRST..=LAST"))?;
    let (a, b) = (a.trim().parse::<u64>().map_err(|e| format!("{a:?}: {e}"))?, b.trim().parse::<u64>().map_err(|e| format!("{b:?}: {e}"))?);
    if a > b {
        return Err(format!("{s:?}: first goal after the last"));
    }
    Ok((a, b))
}

/// The `q` quantile of ascending `sorted` by nearest rank (`None` when empty), for the nodes'
/// `--stats` files.
pub fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    (!sorted.is_empty()).then(|| sorted[((sorted.len() - 1) as f64 * q).round() as usize])
}

/// A message header stamped by `clock`.
pub fn header(seq: u64, clock: &transport::Clock, frame: &str) -> messages::Header {
    messages::Header { seq, stamp_ns: clock.now_ns(), frame_id: messages::Name32::new(frame) }
}

/// The header of a message caused by one stamped `cause_ns` ([`transport::Clock::stamp_after`]).
pub fn header_after(seq: u64, clock: &transport::Clock, cause_ns: u64, frame: &str) -> messages::Header {
    messages::Header { seq, stamp_ns: clock.stamp_after(cause_ns), frame_id: messages::Name32::new(frame) }
}

/// A topic named at run time: `NAME` (a standard topic) or `NAME:TYPE`.
pub fn parse_topic(spec: &str) -> anyhow::Result<(&'static str, &'static str)> {
    let (name, declared) = match spec.split_once(':') {
        Some((n, t)) => (n, Some(t)),
        None => (spec, None),
    };
    let ty = messages::topic_type(name, declared).map_err(anyhow::Error::msg)?;
    Ok((Box::leak(name.to_string().into_boxed_str()), ty))
}

/// The QoS of a topic: the standard one, or by type for custom topics (sensor streams for
/// depth and pose, commands for the rest).
pub fn qos_of(name: &str, ty: &str) -> messages::Qos {
    messages::topics::ALL.iter().find(|(n, _, _)| *n == name).map(|(_, _, q)| *q).unwrap_or(if matches!(ty, "DepthFrame" | "RobotPose") {
        messages::Qos::Stream
    } else {
        messages::Qos::Command
    })
}

/// Calls the generic function `$f::<T>($args)` with the message type named `$ty`.
#[macro_export]
macro_rules! dispatch {
    ($ty:expr, $f:ident ( $($args:expr),* )) => {
        match $ty {
            "DepthFrame" => $f::<messages::DepthFrameHeader>($($args),*),
            "RobotPose" => $f::<messages::RobotPose>($($args),*),
            "Goal" => $f::<messages::Goal>($($args),*),
            "ActionChunk" => $f::<messages::ActionChunk>($($args),*),
            "KeyframeEmbedding" => $f::<messages::KeyframeEmbeddingHeader>($($args),*),
            "EpisodeEvent" => $f::<messages::EpisodeEvent>($($args),*),
            "LogLine" => $f::<messages::LogLine>($($args),*),
            "ActionLabel" => $f::<messages::ActionLabel>($($args),*),
            other => anyhow::bail!("unknown message type {other}"),
        }
    };
}

/// A typed topic for a run-time name and type.
pub fn topic_of<T: ?Sized>(name: &'static str, ty: &str) -> messages::Topic<T> {
    match qos_of(name, ty) {
        messages::Qos::Stream => messages::Topic::stream(name),
        messages::Qos::Command => messages::Topic::command(name),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn write_atomic_replaces_the_file_leaves_no_temporary_and_names_the_file_it_cannot_write() {
        let dir = std::env::temp_dir().join(format!("vnt-atomic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp");
        let p = dir.join("state.json");
        super::write_atomic_unsynced(&p, b"first").expect("write");
        super::write_atomic(&p, b"second").expect("overwrite");
        assert_eq!(std::fs::read(&p).expect("read"), b"second");
        assert!(!dir.join("state.json.tmp").exists());
        let missing = dir.join("no-such-dir").join("state.json");
        let e = super::write_atomic(&missing, b"x").expect_err("a missing directory");
        assert!(e.to_string().contains(&missing.display().to_string()), "{e}");
        assert_eq!(std::fs::read(&p).expect("read"), b"second", "the old file is intact");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_flood_is_reported_in_a_few_lines_with_its_count() {
        let mut t = super::Throttle::new("bridge: rejected on planner/goal", 3, std::time::Duration::from_millis(50));
        let mut lines: Vec<String> = (0..10_000).flat_map(|i| t.hit(|| format!("#{i}"))).collect();
        assert_eq!(lines, ["#0", "#1", "#2"], "only the burst within the window");
        std::thread::sleep(std::time::Duration::from_millis(60));
        lines = t.hit(|| "next".into());
        assert_eq!(lines.len(), 2, "{lines:?}");
        assert!(lines[0].contains("9997 more") && lines[0].contains("10001 in all"), "{lines:?}");
        assert_eq!(lines[1], "next");
        assert_eq!(t.total, 10_001);
        // A counter's jump is counted at once, as as many single hits would be.
        let mut many = super::Throttle::new("x", 3, std::time::Duration::from_millis(50));
        assert_eq!(many.hits(2, || "a".into()), ["a", "a"]);
        assert_eq!(many.hits(9_998, || "b".into()), ["b"]);
        assert!(many.hits(0, || "c".into()).is_empty());
        std::thread::sleep(std::time::Duration::from_millis(60));
        let l = many.flush();
        assert!(l.len() == 1 && l[0].contains("9997 more") && l[0].contains("10000 in all"), "{l:?}");
    }

    #[test]
    fn a_state_file_that_cannot_be_written_is_reported_and_retried() {
        let dir = std::env::temp_dir().join(format!("vnt-state-{}", std::process::id()));
        let mut f = super::StateFile::new(dir.join("robot.json"), true);
        assert!(!f.write(b"one"), "the directory does not exist yet");
        assert!(!f.write(b"two"));
        assert_eq!(f.failures(), 2);
        std::fs::create_dir_all(&dir).expect("tmp");
        assert!(f.write(b"three"), "the next write after the cause is gone works");
        assert_eq!(f.failures(), 0);
        assert_eq!(std::fs::read(dir.join("robot.json")).expect("read"), b"three");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
