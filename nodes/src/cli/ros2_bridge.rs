//! ROS 2 drivers in place of `sim_camera`: a depth camera (`sensor_msgs/Image` with its
//! `CameraInfo`) and a base (`/tf` or a `PoseStamped` topic in, `/cmd_vel` out) become
//! `camera/depth`, `robot/pose` and the executed `robot/action`; goals from RViz's or
//! Foxglove's goal tool (`/goal_pose`) become `operator/goal`; the planner's chunks, the
//! robot's path and each episode's outcome go back to ROS 2. DDS (RTPS) is spoken directly
//! (`ros2-client` on RustDDS): no ROS installation is needed. See `crate::ros2`.

use crate::ros2::convert;
use crate::ros2::drive::{Accepted, Drive, Rates, Step};
use crate::ros2::msgs::{self, CameraInfo, Empty, Image, PoseStamped, RosMessage, StringMsg, TfMessage, Twist};
use crate::ros2::tf::TfBuffer;
use crate::ros2::{Rejected, Rejections};
use crate::Common;
use anyhow::Context as _;
use clap::Parser;
use messages::{topics, ActionChunk, EpisodeEvent, EpisodeEventKind, Goal, Header, Name32, Pose3, RobotPose};
use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token};
use ros2_client::dds::{Context as RosContext, ContextOptions, Node, Publisher, Subscription};
use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::{MessageTypeName, Name, NodeName, NodeOptions, QosProfile};
use std::collections::VecDeque;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use transport::PublisherOptions;

#[derive(Parser)]
#[command(about = "Bridges a ROS 2 depth camera and base (DDS) into the stack, and the plan and commands back")]
struct Args {
    #[command(flatten)]
    common: Common,
    /// ROS domain id (DDS domain).
    #[arg(long, env = "ROS_DOMAIN_ID", default_value_t = 0)]
    ros_domain_id: u16,
    /// This node's ROS 2 name.
    #[arg(long, default_value = "vnt_bridge")]
    ros_node: String,
    /// Depth image topic (`sensor_msgs/Image`, 32FC1 metres or 16UC1 millimetres).
    #[arg(long, default_value = "/camera/depth/image_raw")]
    depth_topic: String,
    /// Its `sensor_msgs/CameraInfo`.
    #[arg(long, default_value = "/camera/depth/camera_info")]
    camera_info_topic: String,
    /// Where poses come from: `tf` (`/tf` and `/tf_static`) or `topic` (`--pose-topic`).
    #[arg(long, default_value = "tf", value_parser = ["tf", "topic"])]
    pose_source: String,
    /// `geometry_msgs/PoseStamped` of the base in the map frame (with `--pose-source topic`).
    #[arg(long, default_value = "/robot_pose")]
    pose_topic: String,
    /// The world frame the stack plans in.
    #[arg(long, default_value = "map")]
    map_frame: String,
    #[arg(long, default_value = "base_link")]
    base_frame: String,
    /// The camera's optical frame (default: each image's `frame_id`).
    #[arg(long)]
    camera_frame: Option<String>,
    /// The camera's body frame on the base, `x,y,z,yaw` (m, rad), entered as a static
    /// transform base -> camera optical frame. Needed when no `/tf_static` gives it (always
    /// with `--pose-source topic`, where it defaults to the simulator's mount, 0,0,0.6,0).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    camera_mount: Option<Vec<f64>>,
    /// How far a transform sample may be from an image's stamp (s).
    #[arg(long, default_value_t = 0.1)]
    tf_tolerance_s: f64,
    /// How long an image waits for its transform before it is rejected (s).
    #[arg(long, default_value_t = 0.5)]
    tf_wait_s: f64,
    #[arg(long, default_value = "/goal_pose")]
    goal_topic: String,
    #[arg(long, default_value = "/cmd_vel")]
    cmd_vel_topic: String,
    /// The planner's chunk as `nav_msgs/Path`.
    #[arg(long, default_value = "/vnt/plan")]
    plan_topic: String,
    /// The robot's path in the current episode (`nav_msgs/Path`).
    #[arg(long, default_value = "/vnt/robot_path")]
    path_topic: String,
    /// `std_msgs/Empty`: the exploration is over. The frames bridged so far, numbered from
    /// one, are announced as the planner's context (`ContextReady`), and the first goal waits
    /// until the planner holds all of their keyframes. Without it the sensor is live: a goal
    /// is planned with what the planner holds.
    #[arg(long, default_value = "/vnt/exploration_done")]
    exploration_done_topic: String,
    /// Episode start and outcome, and the context's completion (`std_msgs/String`, one JSON
    /// object).
    #[arg(long, default_value = "/vnt/episode")]
    episode_topic: String,
    /// Linear speed of a forward step (m/s).
    #[arg(long, default_value_t = 0.25)]
    linear_m_s: f64,
    /// Angular speed of a turn (rad/s).
    #[arg(long, default_value_t = 0.5)]
    angular_rad_s: f64,
    /// Time the base is given to stop and report its pose after a command (s).
    #[arg(long, default_value_t = 0.2)]
    settle_s: f64,
    /// Rate at which `/cmd_vel` is repeated while a segment runs (Hz).
    #[arg(long, default_value_t = 20.0)]
    cmd_hz: f64,
    /// Rate of `robot/pose` while the base is idle (Hz).
    #[arg(long, default_value_t = 10.0)]
    pose_hz: f64,
    /// QoS of the camera and pose subscriptions: best-effort matches every publisher.
    #[arg(long, default_value = "best-effort", value_parser = ["best-effort", "reliable"])]
    sensor_qos: String,
    /// The largest depth image bridged (pixels): the shared-memory samples are this size.
    #[arg(long, default_value_t = 1280 * 720)]
    max_pixels: usize,
    /// Write the bridge's counts and added latency (JSON) here at exit.
    #[arg(long)]
    stats: Option<std::path::PathBuf>,
}

/// Runs the node with command-line `args` (the first is the program name).
pub fn main_from<I: IntoIterator<Item = std::ffi::OsString>>(args: I) -> anyhow::Result<()> {
    let a = Args::parse_from(args);
    crate::run_until_terminated(|| run(a))
}

struct Ros {
    _context: RosContext,
    node: Node,
}

impl Ros {
    fn topic<M: RosMessage>(&self, name: &str, qos: &QosProfile) -> anyhow::Result<ros2_client::dds::rustdds::Topic> {
        let n = Name::parse(name).map_err(|e| anyhow::anyhow!("ROS 2 topic {name:?}: {e}"))?;
        self.node.create_topic(&n, MessageTypeName::new(M::PACKAGE, M::NAME), qos).with_context(|| format!("ROS 2 topic {name}"))
    }

    fn subscribe<M: RosMessage>(&mut self, name: &str, qos: &QosProfile) -> anyhow::Result<Subscription<M>> {
        let t = self.topic::<M>(name, qos)?;
        self.node.create_subscription(&t, None).with_context(|| format!("subscribing {name} ({}/{})", M::PACKAGE, M::NAME))
    }

    fn publish_on<M: RosMessage>(&mut self, name: &str, qos: &QosProfile) -> anyhow::Result<Publisher<M>> {
        let t = self.topic::<M>(name, qos)?;
        self.node.create_publisher(&t, None).with_context(|| format!("publishing {name} ({}/{})", M::PACKAGE, M::NAME))
    }
}

/// An image waiting for the transform at its stamp.
struct Pending {
    image: Image,
    arrived: Instant,
    /// The DDS source timestamp (wall ns), for the added latency.
    source_ns: Option<i64>,
}

fn now_wall_ns() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64)
}

/// Counts a rejection and logs it when a line is due.
fn report(rej: &mut Rejections, topic: &str, why: &Rejected, now: Instant) {
    if let Some(line) = rej.reject(topic, why, now) {
        eprintln!("ros2_bridge: {line}");
    }
}

/// Takes everything a subscription holds; a sample that does not decode is counted.
fn drain<M: RosMessage>(sub: &Subscription<M>, topic: &str, rej: &mut Rejections, mut f: impl FnMut(M, Option<i64>, &mut Rejections)) {
    loop {
        match sub.take() {
            Ok(Some((m, info))) => f(m, info.source_timestamp().map(|t| t.to_nanos()), rej),
            Ok(None) => break,
            Err(e) => report(rej, topic, &Rejected::Undecodable(format!("{e:?}")), Instant::now()),
        }
    }
}

fn run(a: Args) -> anyhow::Result<()> {
    anyhow::ensure!(a.linear_m_s > 0.0 && a.angular_rad_s > 0.0, "--linear-m-s and --angular-rad-s must be positive");
    anyhow::ensure!(a.cmd_hz > 0.0 && a.pose_hz > 0.0, "--cmd-hz and --pose-hz must be positive");
    let ctx = a.common.context("ros2_bridge")?;
    let c = &a.common;
    let mut depth_pub = ctx.publisher(c.topic(topics::DEPTH)?, PublisherOptions { max_payload: a.max_pixels })?;
    let mut pose_pub = ctx.publisher(c.topic(topics::ROBOT_POSE)?, PublisherOptions::default())?;
    let mut goal_pub = ctx.publisher(c.topic(topics::GOAL_REQUEST)?, PublisherOptions::default())?;
    let mut ev_pub = ctx.publisher(c.topic(topics::EPISODE_EVENTS)?, PublisherOptions::default())?;
    let actions = ctx.subscriber::<ActionChunk>(c.topic(topics::ROBOT_ACTION)?)?;
    let chunks = ctx.subscriber::<ActionChunk>(c.topic(topics::ACTIONS)?)?;
    let events = ctx.subscriber::<EpisodeEvent>(c.topic(topics::EPISODE_EVENTS)?)?;

    let context = RosContext::with_options(ContextOptions::new().domain_id(a.ros_domain_id)).context("starting DDS (ROS 2) participant")?;
    let node_name = NodeName::new("/", &a.ros_node).map_err(|e| anyhow::anyhow!("--ros-node {}: {e}", a.ros_node))?;
    let node = context.new_node(node_name, NodeOptions::new().enable_rosout(false)).context("creating the ROS 2 node")?;
    let mut ros = Ros { _context: context, node };
    let sensor_qos = if a.sensor_qos == "reliable" {
        QosProfile::subscription_default().reliability_reliable(WhenFull::DEFAULT).history(History::KeepLast { depth: 10 })
    } else {
        QosProfile::subscription_default().reliability_best_effort().history(History::KeepLast { depth: 10 })
    };
    let reliable =
        QosProfile::subscription_default().reliability_reliable(WhenFull::DEFAULT).durability(Durability::Volatile).history(History::KeepLast { depth: 10 });
    let latched = reliable.clone().durability(Durability::TransientLocal).history(History::KeepLast { depth: 100 });
    let mut image_sub = ros.subscribe::<Image>(&a.depth_topic, &sensor_qos)?;
    let mut info_sub = ros.subscribe::<CameraInfo>(&a.camera_info_topic, &sensor_qos)?;
    let mut goal_sub = ros.subscribe::<PoseStamped>(&a.goal_topic, &reliable)?;
    let mut done_sub = ros.subscribe::<Empty>(&a.exploration_done_topic, &reliable)?;
    let mut pose_sub = if a.pose_source == "topic" { Some(ros.subscribe::<PoseStamped>(&a.pose_topic, &sensor_qos)?) } else { None };
    let (mut tf_sub, mut tf_static_sub) = if a.pose_source == "tf" {
        (
            Some(ros.subscribe::<TfMessage>("/tf", &reliable.clone().history(History::KeepLast { depth: 100 }))?),
            Some(ros.subscribe::<TfMessage>("/tf_static", &latched)?),
        )
    } else {
        (None, None)
    };
    let cmd_pub = ros.publish_on::<Twist>(&a.cmd_vel_topic, &reliable)?;
    let plan_pub = ros.publish_on::<msgs::Path>(&a.plan_topic, &reliable)?;
    let path_pub = ros.publish_on::<msgs::Path>(&a.path_topic, &reliable)?;
    let episode_pub = ros.publish_on::<StringMsg>(&a.episode_topic, &reliable.clone().durability(Durability::TransientLocal))?;

    let mut poll = Poll::new()?;
    poll.registry().register(&mut image_sub, Token(0), Interest::READABLE)?;
    poll.registry().register(&mut info_sub, Token(1), Interest::READABLE)?;
    poll.registry().register(&mut goal_sub, Token(2), Interest::READABLE)?;
    poll.registry().register(&mut done_sub, Token(6), Interest::READABLE)?;
    if let Some(s) = pose_sub.as_mut() {
        poll.registry().register(s, Token(3), Interest::READABLE)?;
    }
    if let (Some(t), Some(s)) = (tf_sub.as_mut(), tf_static_sub.as_mut()) {
        poll.registry().register(t, Token(4), Interest::READABLE)?;
        poll.registry().register(s, Token(5), Interest::READABLE)?;
    }
    let mut ev = Events::with_capacity(16);

    let mut tf = TfBuffer::new(400);
    let mount = match (&a.camera_mount, a.pose_source.as_str()) {
        (Some(m), _) => Some(m.clone()),
        (None, "topic") => Some(vec![0.0, 0.0, sim::CameraConfig::default().mount_height_m, 0.0]),
        _ => None,
    };
    // base_from_optical of the mount: entered for each camera frame the images name.
    let mount = match &mount {
        Some(m) => {
            let [x, y, z, yaw] = m.as_slice() else { anyhow::bail!("--camera-mount: expected x,y,z,yaw") };
            anyhow::ensure!(m.iter().all(|v| v.is_finite()), "--camera-mount {m:?}: not finite");
            Some(crate::frames::optical_from_body_pose(&Pose3::planar(*x, *y, *z, *yaw)))
        }
        None => None,
    };
    let mut mounted: std::collections::HashSet<String> = Default::default();
    let tolerance_ns = (a.tf_tolerance_s * 1e9) as u64;
    let mut rej = Rejections::new(Duration::from_secs(5));
    let mut drive = Drive::new(Rates { linear_m_s: a.linear_m_s, angular_rad_s: a.angular_rad_s }, Duration::from_secs_f64(a.settle_s));
    let clock = a.common.clock()?;
    let term = transport::termination_flag();

    let mut info: Option<(CameraInfo, messages::CameraIntrinsics)> = None;
    let mut pending: VecDeque<Pending> = VecDeque::new();
    let (mut depth_seq, mut pose_seq, mut goal_seq) = (0u64, 0u64, 0u64);
    let mut latency_us: Vec<f64> = Vec::new();
    let mut in_bridge_us: Vec<f64> = Vec::new();
    let mut last_twist: Option<(Twist, Instant)> = None;
    // None: a pose is due now.
    let mut last_pose_pub: Option<Instant> = None;
    let mut robot_path: Vec<Pose3> = Vec::new();
    let mut in_episode = false;
    // The exploration's end: asked for (the frames still pending go first), then announced
    // and repeated once a second, latched for nodes that (re)start later.
    let mut done_asked = false;
    let mut context_complete_sent = false;
    let mut announced: Option<(EpisodeEvent, Instant)> = None;
    let mut n_goals = 0u64;
    let mut n_commands = 0u64;
    eprintln!(
        "ros2_bridge: domain {}, {} + {} -> camera/depth, {} -> robot/pose, {} -> operator/goal; robot/action -> {}",
        a.ros_domain_id,
        a.depth_topic,
        a.camera_info_topic,
        if a.pose_source == "tf" { "/tf" } else { &a.pose_topic },
        a.goal_topic,
        a.cmd_vel_topic
    );
    let result: anyhow::Result<()> = (|| loop {
        if term.load(Ordering::Relaxed) {
            return Err(transport::TransportError::Terminated.into());
        }
        transport::watchdog::kick();
        let timeout = if drive.busy() { Duration::from_millis(2) } else { Duration::from_millis(5) };
        match poll.poll(&mut ev, Some(timeout)) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e.into()),
        }
        let now = Instant::now();
        // Transforms and poses first: an image that arrived with them finds them.
        if let (Some(t), Some(s)) = (&tf_sub, &tf_static_sub) {
            for (sub, is_static, name) in [(s, true, "/tf_static"), (t, false, "/tf")] {
                drain(sub, name, &mut rej, |m: TfMessage, _, rej| {
                    for tr in m.transforms {
                        let r = convert::stamp_ns(&tr.header).and_then(|stamp| {
                            let parent = tr.header.frame_id.trim_start_matches('/');
                            let child = tr.child_frame_id.trim_start_matches('/');
                            tf.insert(parent, child, stamp, &convert::pose3(&tr.transform), is_static).map_err(Rejected::from)
                        });
                        if let Err(e) = r {
                            report(rej, name, &e, now);
                        }
                    }
                });
            }
        }
        if let Some(sub) = &pose_sub {
            drain(sub, &a.pose_topic, &mut rej, |m: PoseStamped, _, rej| {
                let frame = m.header.frame_id.trim_start_matches('/');
                let r = if !frame.is_empty() && frame != a.map_frame {
                    Err(Rejected::Pose(format!("frame {frame:?}: a base pose is expected in {:?}", a.map_frame)))
                } else {
                    convert::stamp_ns(&m.header)
                        .and_then(|s| tf.insert(&a.map_frame, &a.base_frame, s, &convert::pose3(&m.pose), false).map_err(Rejected::from))
                };
                if let Err(e) = r {
                    report(rej, &a.pose_topic, &e, now);
                }
            });
        }
        drain(&info_sub, &a.camera_info_topic, &mut rej, |m: CameraInfo, _, rej| match convert::intrinsics(&m) {
            Ok(k) => info = Some((m, k)),
            Err(e) => report(rej, &a.camera_info_topic, &e, now),
        });
        drain(&image_sub, &a.depth_topic, &mut rej, |m: Image, source_ns, _| {
            pending.push_back(Pending { image: m, arrived: now, source_ns });
        });
        // Images in arrival order; one that waits for its transform holds the ones behind it.
        while let Some(p) = pending.front() {
            let frame = a.camera_frame.clone().unwrap_or_else(|| p.image.header.frame_id.trim_start_matches('/').to_string());
            if let Some(m) = mount.as_ref().filter(|_| !frame.is_empty() && !mounted.contains(&frame)) {
                if let Err(e) = tf.insert(&a.base_frame, &frame, 0, m, true) {
                    eprintln!("ros2_bridge: --camera-mount on frame {frame:?}: {e}");
                }
                mounted.insert(frame.clone());
            }
            let converted = (|| {
                let (_, k) = info.as_ref().ok_or_else(|| Rejected::NoCameraInfo(frame.clone()))?;
                if k.width as usize * k.height as usize > a.max_pixels {
                    return Err(Rejected::Intrinsics(format!("{} x {} pixels is more than --max-pixels {}", k.width, k.height, a.max_pixels)));
                }
                let stamp = convert::stamp_ns(&p.image.header)?;
                let world_from_optical = tf.lookup(&a.map_frame, &frame, Some(stamp), tolerance_ns)?;
                convert::depth_frame(&p.image, k, &world_from_optical, depth_seq + 1, &frame)
            })();
            match converted {
                Ok((header, depth)) => {
                    depth_seq += 1;
                    depth_pub.publish(&header, &depth)?;
                    let out_ns = now_wall_ns();
                    if let Some(s) = p.source_ns {
                        latency_us.push((out_ns - s) as f64 * 1e-3);
                    }
                    in_bridge_us.push(p.arrived.elapsed().as_secs_f64() * 1e6);
                    pending.pop_front();
                }
                // The transform or the CameraInfo may still come: wait, up to --tf-wait-s.
                Err(Rejected::Transform(_) | Rejected::NoCameraInfo(_)) if now.duration_since(p.arrived).as_secs_f64() < a.tf_wait_s => break,
                Err(e) => {
                    report(&mut rej, &a.depth_topic, &e, now);
                    pending.pop_front();
                }
            }
        }
        drain(&goal_sub, &a.goal_topic, &mut rej, |m: PoseStamped, _, rej| match convert::goal_position(&m, &a.map_frame, &tf) {
            Ok(position_m) => {
                goal_seq += 1;
                n_goals += 1;
                let g = Goal { header: crate::header(goal_seq, &clock, &a.map_frame), goal_id: goal_seq, position_m };
                match goal_pub.publish(&g, &[]) {
                    Ok(_) => eprintln!("ros2_bridge: goal {goal_seq} at ({:.2}, {:.2}) in {}", position_m[0], position_m[1], a.map_frame),
                    Err(e) => eprintln!("ros2_bridge: goal {goal_seq} not published on operator/goal: {e}"),
                }
            }
            Err(e) => report(rej, &a.goal_topic, &e, now),
        });

        drain(&done_sub, &a.exploration_done_topic, &mut rej, |_: Empty, _, _| done_asked = true);
        if done_asked && pending.is_empty() {
            done_asked = false;
            let ev = EpisodeEvent {
                header: crate::header(0, &clock, &a.map_frame),
                kind: EpisodeEventKind::ContextReady,
                steps: depth_seq as u32,
                ..Default::default()
            };
            eprintln!("ros2_bridge: exploration over: frames 1..={depth_seq} announced as the context");
            ev_pub.publish(&ev, &[])?;
            announced = Some((ev, now));
        }
        if let Some((ev, at)) = announced.as_mut().filter(|(_, at)| now.duration_since(*at) >= Duration::from_secs(1)) {
            ev_pub.publish(ev, &[])?;
            *at = now;
        }

        // The stack's side.
        while let Some(m) = actions.try_recv()? {
            let chunk = *m.header();
            if let Err(e) = chunk.validate() {
                eprintln!("ros2_bridge: topic {}: invalid action chunk: {e}", actions.topic());
                continue;
            }
            match drive.command(&chunk) {
                Accepted::Started => n_commands += 1,
                Accepted::InProgress => {}
                // Answered again with the pose after it.
                Accepted::Repeated => last_pose_pub = None,
            }
        }
        while let Some(m) = chunks.try_recv()? {
            let chunk = *m.header();
            let _ = plan_pub.publish(convert::path(&a.map_frame, chunk.header.stamp_ns, &convert::plan_poses(&chunk)));
        }
        while let Some(m) = events.try_recv()? {
            let e = *m.header();
            match e.kind {
                EpisodeEventKind::Started => {
                    in_episode = true;
                    robot_path.clear();
                }
                EpisodeEventKind::Finished | EpisodeEventKind::Aborted | EpisodeEventKind::GoalUnreachable => in_episode = false,
                // The planner's answer to an announced exploration, repeated once a second:
                // passed on once.
                EpisodeEventKind::ContextComplete if !context_complete_sent => {
                    context_complete_sent = true;
                    if let Ok(json) = serde_json::to_string(&e) {
                        let _ = episode_pub.publish(StringMsg { data: json });
                    }
                    continue;
                }
                _ => continue,
            }
            if let Ok(json) = serde_json::to_string(&e) {
                let _ = episode_pub.publish(StringMsg { data: json });
            }
            let _ = path_pub.publish(convert::path(&a.map_frame, e.header.stamp_ns, &robot_path));
        }
        let mut done = None;
        match drive.tick(now) {
            Step::Drive(t) => {
                let due = last_twist.as_ref().is_none_or(|(l, at)| *l != t || now.duration_since(*at).as_secs_f64() >= 1.0 / a.cmd_hz);
                if due {
                    let _ = cmd_pub.publish(t);
                    last_twist = Some((t, now));
                }
            }
            Step::Done(stamp) => done = Some(stamp),
            Step::Idle => {}
        }
        // The base's pose: after each command (its answer), else at --pose-hz while idle.
        let idle_due = !drive.busy() && last_pose_pub.is_none_or(|t| now.duration_since(t).as_secs_f64() >= 1.0 / a.pose_hz);
        if done.is_some() || idle_due {
            if let Ok(base) = tf.lookup(&a.map_frame, &a.base_frame, None, 0) {
                pose_seq += 1;
                let stamp = tf.latest_stamp(&a.map_frame, &a.base_frame).unwrap_or_else(|| clock.now_ns());
                let p = RobotPose {
                    header: Header { seq: pose_seq, stamp_ns: stamp, frame_id: Name32::new(&a.base_frame) },
                    world_from_base: base,
                    command_stamp_ns: drive.last_done().unwrap_or(0),
                };
                pose_pub.publish(&p, &[])?;
                last_pose_pub = Some(now);
                if in_episode && done.is_some() && robot_path.len() < 100_000 {
                    robot_path.push(base);
                    let _ = path_pub.publish(convert::path(&a.map_frame, stamp, &robot_path));
                }
            }
        }
    })();
    // Whatever ended the loop, the base is left standing.
    let _ = cmd_pub.publish(Twist::default());
    latency_us.sort_by(f64::total_cmp);
    in_bridge_us.sort_by(f64::total_cmp);
    let q = |v: &[f64]| serde_json::json!({"p50": crate::percentile(v, 0.5), "p99": crate::percentile(v, 0.99), "max": v.last(), "n": v.len()});
    let stats = serde_json::json!({
        "frames": depth_seq,
        // From the publisher's DDS source timestamp (same host, same clock) to `camera/depth`
        // published; and the part spent here, from the sample taken to published.
        "image_to_depth_us": q(&latency_us),
        "in_bridge_us": q(&in_bridge_us),
        "goals": n_goals,
        "commands": n_commands,
        "rejected": rej.totals(),
    });
    eprintln!("ros2_bridge: {stats}");
    if let Some(p) = &a.stats {
        std::fs::write(p, serde_json::to_vec_pretty(&stats)?).with_context(|| format!("writing {}", p.display()))?;
    }
    result
}
