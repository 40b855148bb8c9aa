//! A real network under faults: two hosts in network namespaces joined by a veth pair. The
//! robot's stack (camera and bridge) runs on one; a `vnt monitor` and a peer sending goals
//! run on the other. Each side drops 10% of the packets it receives (iptables' `statistic`
//! match: this machine's kernel has no netem), and the peer's connections pass a relay on
//! its host that delays every byte by 200 ms each way. A third test puts a ROS 2 camera and
//! base (DDS, publishing `/tf`) and `ros2_bridge` in a namespace of their own, where DDS
//! discovery's multicast stays. Needs root, `ip` and `iptables`: `.ci/run` runs it with
//! `cargo test -p vnt --test netns -- --ignored`.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{channel, Receiver};
use std::time::{Duration, Instant};

const VNT: &str = env!("CARGO_BIN_EXE_vnt");

mod support;
use support::stack_with_camera;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn run(args: &[&str]) {
    let out = Command::new(args[0]).args(&args[1..]).output().unwrap_or_else(|e| panic!("{args:?}: {e}"));
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// Two namespaces, `a` at 10.77.0.1 and `b` at 10.77.0.2, deleted on drop.
struct Hosts {
    a: String,
    b: String,
    dev_a: String,
    children: Vec<Child>,
}

impl Hosts {
    /// `tag`: one character, so that the tests of one run make distinct hosts; `loss_pct`:
    /// the share of packets host `a` and host `b` drop as they receive them.
    fn new(tag: char, loss_pct: [u32; 2]) -> Self {
        let id = std::process::id() % 100_000;
        let (a, b, dev_a, dev_b) = (format!("vnt{tag}a{id}"), format!("vnt{tag}b{id}"), format!("v{tag}a{id}"), format!("v{tag}b{id}"));
        let h = Hosts { a: a.clone(), b: b.clone(), dev_a: dev_a.clone(), children: vec![] };
        run(&["ip", "netns", "add", &a]);
        run(&["ip", "netns", "add", &b]);
        run(&["ip", "link", "add", &dev_a, "type", "veth", "peer", "name", &dev_b]);
        run(&["ip", "link", "set", &dev_a, "netns", &a]);
        run(&["ip", "link", "set", &dev_b, "netns", &b]);
        for (ns, dev, addr, loss) in [(&a, &dev_a, "10.77.0.1/24", loss_pct[0]), (&b, &dev_b, "10.77.0.2/24", loss_pct[1])] {
            run(&["ip", "-n", ns, "addr", "add", addr, "dev", dev]);
            run(&["ip", "-n", ns, "link", "set", dev, "up"]);
            run(&["ip", "-n", ns, "link", "set", "lo", "up"]);
            let p = format!("{:.2}", f64::from(loss) / 100.0);
            run(&["ip", "netns", "exec", ns, "iptables", "-A", "INPUT", "-i", dev, "-m", "statistic", "--mode", "random", "--probability", &p, "-j", "DROP"]);
        }
        h
    }

    /// `vnt ARGS` on host `ns`, its output lines sent with their arrival time.
    fn vnt(&mut self, ns: &str, args: &[&str]) -> Receiver<(Instant, String)> {
        let mut child = Command::new("ip")
            .args(["netns", "exec", ns, VNT])
            .args(args)
            .current_dir(repo())
            // zenoh's transport events, so that a failure shows how the links came and went.
            .env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "info,zenoh=warn,zenoh_transport::unicast=debug".into()))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("ip netns exec vnt");
        let (tx, rx) = channel();
        for pipe in [
            child.stdout.take().map(|p| Box::new(p) as Box<dyn std::io::Read + Send>),
            child.stderr.take().map(|p| Box::new(p) as Box<dyn std::io::Read + Send>),
        ]
        .into_iter()
        .flatten()
        {
            let tx = tx.clone();
            std::thread::spawn(move || {
                for l in BufReader::new(pipe).lines().map_while(Result::ok) {
                    let _ = tx.send((Instant::now(), l));
                }
            });
        }
        self.children.push(child);
        rx
    }

    /// The link down (both directions) or up again.
    fn link(&self, up: bool) {
        run(&["ip", "-n", &self.a, "link", "set", &self.dev_a, if up { "up" } else { "down" }]);
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for c in &mut self.children {
            // SAFETY: kill(2) on a child this test spawned.
            unsafe { libc::kill(c.id() as i32, libc::SIGINT) };
        }
        std::thread::sleep(Duration::from_secs(2));
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = Command::new("ip").args(["netns", "del", &self.a]).status();
        let _ = Command::new("ip").args(["netns", "del", &self.b]).status();
    }
}

/// A TCP relay listening on `listen` inside network namespace `ns` that forwards every
/// connection to `target`, each byte `delay` late in both directions (order kept).
fn delay_relay(ns: &str, listen: &str, target: &str, delay: Duration) {
    use std::io::{Read, Write};
    use std::net::{Shutdown, TcpListener, TcpStream};
    let (ns, listen, target) = (format!("/var/run/netns/{ns}"), listen.to_string(), target.to_string());
    let (ready_tx, ready_rx) = channel();
    std::thread::spawn(move || {
        let f = std::fs::File::open(&ns).expect("netns file");
        // SAFETY: setns(2) moves this thread (and the threads it spawns) into the namespace.
        assert_eq!(unsafe { libc::setns(std::os::fd::AsRawFd::as_raw_fd(&f), libc::CLONE_NEWNET) }, 0, "setns {ns}");
        let l = TcpListener::bind(&listen).expect("relay listen");
        let _ = ready_tx.send(());
        for client in l.incoming().flatten() {
            let Ok(server) = TcpStream::connect(&target) else { continue };
            for (mut from, mut to) in [(client.try_clone().expect("clone"), server.try_clone().expect("clone")), (server, client)] {
                let (tx, rx) = channel::<(Instant, Vec<u8>)>();
                std::thread::spawn(move || {
                    let mut buf = vec![0u8; 1 << 16];
                    while let Ok(n @ 1..) = from.read(&mut buf) {
                        if tx.send((Instant::now() + delay, buf[..n].to_vec())).is_err() {
                            break;
                        }
                    }
                    let _ = from.shutdown(Shutdown::Read);
                });
                std::thread::spawn(move || {
                    for (due, bytes) in rx {
                        if let Some(d) = due.checked_duration_since(Instant::now()) {
                            std::thread::sleep(d);
                        }
                        if to.write_all(&bytes).is_err() {
                            break;
                        }
                    }
                    let _ = to.shutdown(Shutdown::Write);
                });
            }
        }
    });
    ready_rx.recv_timeout(Duration::from_secs(5)).expect("relay up");
}

/// Collects `rx` into `lines` until one contains `needle`; fails after `secs` seconds.
fn wait_line(rx: &Receiver<(Instant, String)>, lines: &mut Vec<(Instant, String)>, needle: &str, secs: u64) {
    let t0 = Instant::now();
    while !lines.iter().any(|(_, l)| l.contains(needle)) {
        assert!(t0.elapsed() < Duration::from_secs(secs), "no {needle:?} within {secs} s: {:?}", lines.iter().map(|l| &l.1).collect::<Vec<_>>());
        std::thread::sleep(Duration::from_millis(100));
        drain(rx, lines);
    }
}

fn drain(rx: &Receiver<(Instant, String)>, into: &mut Vec<(Instant, String)>) {
    while let Ok(l) = rx.try_recv() {
        into.push(l);
    }
}

#[test]
#[ignore = "needs root, ip and iptables: .ci/run runs it with --ignored"]
fn over_a_lossy_delayed_link_commands_arrive_complete_in_order_and_a_cut_recovers() {
    // SAFETY: geteuid(2) reads the caller's id.
    assert_eq!(unsafe { libc::geteuid() }, 0, "network namespaces need root: run through .ci/run");
    let (loss_pct, delay_ms) = (10, 200);
    let mut hosts = Hosts::new('c', [loss_pct; 2]);
    let stack = format!("net{}", std::process::id() % 100_000);
    let dir = support::fresh_dir(&stack);
    let manifest = stack_with_camera(&stack, "procgen:val:0", 10, "")
        + &format!(
            r#"
[[node]]
name = "bridge"
cmd = "{VNT}"
args = ["node", "bridge", "--no-zenoh-shm", "--listen", "tcp/10.77.0.1:7447", "--out", "robot/pose", "--allow-in", "planner/goal"]
subscribes = ["robot/pose"]
"#
        );
    let path = dir.join("stack.toml");
    std::fs::write(&path, manifest).expect("manifest");
    let (a, b) = (hosts.a.clone(), hosts.b.clone());
    let launcher = hosts.vnt(&a, &["launch", path.to_str().expect("path")]);
    let mut launch_log = vec![];
    wait_line(&launcher, &mut launch_log, "bridge: stack", 60);
    let n = 160u64;
    let receiver = hosts.vnt(&a, &["topic", "echo", "planner/goal", "--stack", &stack, "--count", &n.to_string(), "--timeout", "120"]);
    delay_relay(&b, "10.77.0.2:7000", "10.77.0.1:7447", Duration::from_millis(delay_ms));
    let endpoint = "tcp/10.77.0.2:7000";
    let monitor = hosts.vnt(&b, &["monitor", "--connect", endpoint, "--stack", &stack, "--seconds", "90"]);
    // 160 goals at 4 Hz: 40 s, the link cut for 10 s from the 12th second on.
    let sender = hosts.vnt(
        &b,
        &[
            "topic",
            "pub",
            "planner/goal",
            r#"{"goal_id": 7, "position_m": [1.0, 2.0]}"#,
            "--connect",
            endpoint,
            "--stack",
            &stack,
            "--count",
            &n.to_string(),
            "--rate",
            "4",
            "--wait-s",
            "3",
        ],
    );
    let start = Instant::now();
    std::thread::sleep(Duration::from_secs(3 + 12));
    let cut_at = Instant::now();
    hosts.link(false);
    std::thread::sleep(Duration::from_secs(10));
    hosts.link(true);
    let restored_at = Instant::now();
    let (mut goals, mut mon, mut sent) = (vec![], vec![], vec![]);
    let t0 = Instant::now();
    loop {
        drain(&receiver, &mut goals);
        drain(&monitor, &mut mon);
        drain(&sender, &mut sent);
        drain(&launcher, &mut launch_log);
        let seqs = goals.iter().filter(|(_, l)| l.starts_with('{')).count() as u64;
        if seqs >= n || t0.elapsed() > Duration::from_secs(120) {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_secs(3));
    drain(&monitor, &mut mon);
    drain(&sender, &mut sent);
    let got: Vec<(Instant, u64)> = goals
        .iter()
        .filter_map(|(t, l)| serde_json::from_str::<serde_json::Value>(l).ok().and_then(|v| v["header"]["seq"].as_u64()).map(|s| (*t, s)))
        .collect();
    let seqs: Vec<u64> = got.iter().map(|g| g.1).collect();
    drain(&launcher, &mut launch_log);
    let all = || {
        let bridge: Vec<&String> = launch_log.iter().map(|l| &l.1).filter(|l| l.contains("bridge") || l.contains("launch")).collect();
        format!("goals: {seqs:?}\nsender: {sent:?}\nmonitor: {:?}\nstack: {bridge:#?}", mon.iter().map(|m| &m.1).collect::<Vec<_>>())
    };
    assert_eq!(seqs, (1..=n).collect::<Vec<_>>(), "every goal, once, in order\n{}", all());
    // The monitor kept updating under loss and delay, and again after the cut by itself.
    let pose_rate = |l: &str| l.split(" pose ").nth(1).and_then(|s| s.split_whitespace().next()).and_then(|r| r.parse::<f64>().ok());
    let updating = |from: Instant, to: Instant| mon.iter().filter(|(t, l)| *t >= from && *t < to && pose_rate(l).is_some_and(|r| r > 0.0)).count();
    let before = updating(start, cut_at);
    assert!(before >= 5, "the monitor showed the pose in {before} of ~12 seconds before the cut\n{}", all());
    let first_after = mon.iter().find(|(t, l)| *t >= restored_at && pose_rate(l).is_some_and(|r| r > 0.0)).map(|(t, _)| t.duration_since(restored_at));
    let monitor_back = first_after.unwrap_or_else(|| panic!("the monitor never saw the pose again after the link came back\n{}", all()));
    let goals_back = got.iter().find(|(t, _)| *t >= restored_at).map(|(t, _)| t.duration_since(restored_at));
    let last_before = got.iter().filter(|(t, _)| *t < cut_at).map(|g| g.1).max().unwrap_or(0);
    eprintln!(
        "{loss_pct}% packet loss and {delay_ms} ms delay each way; link cut 10 s: {n} of {n} goals in order (last before the cut #{last_before}), \
         goals again {:.2} s and monitor pose again {:.2} s after the link came back; monitor updates before the cut: {before}",
        goals_back.map_or(f64::NAN, |d| d.as_secs_f64()),
        monitor_back.as_secs_f64()
    );
    drop(hosts);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A second robot shares its experience across a worse link: robot B explores (camera,
/// keyframe filter, encoder) and its bridge forwards its keyframe embeddings (32 KB each,
/// more than the link carries in real time); robot A's bridge imports them through a relay
/// that delays every byte 200 ms each way. Loss is asymmetric (A drops 10% of what it
/// receives, B 3%), and the link is cut twice: for 10 s during the exploration, and for 5 s
/// while what the first cut held back is still crossing. A receives every one of B's keyframes,
/// once and in order.
#[test]
#[ignore = "needs root, ip and iptables: .ci/run runs it with --ignored"]
fn a_second_robots_keyframes_cross_a_lossy_cut_link_complete_and_in_order() {
    // SAFETY: geteuid(2) reads the caller's id.
    assert_eq!(unsafe { libc::geteuid() }, 0, "network namespaces need root: run through .ci/run");
    let mut hosts = Hosts::new('s', [10, 3]);
    // 128 keyframes, 4.2 MB, in a 20 s exploration.
    const BAG: usize = 1;
    let id = std::process::id() % 100_000;
    let (sa, sb) = (format!("sha{id}"), format!("shb{id}"));
    let dir = support::fresh_dir(&sb);
    let bags = pipeline::bags::BagSet::load(&repo().join("data/val_bags_v1.json")).expect("bags");
    let keyframes = bags.bags[BAG].keyframes.len();
    // `procgen-val-0006` is the world spec `procgen:val:6`.
    let world = format!("procgen:val:{}", bags.bags[BAG].world.rsplit('-').next().and_then(|i| i.parse::<u32>().ok()).expect("a procedural world"));
    let perception = format!(
        r#"
[stack]
name = "{sb}"
external = ["camera/depth"]

[[node]]
name = "kf"
cmd = "{VNT}"
args = ["node", "keyframe_filter"]
publishes = ["perception/keyframes", "controller/episodes"]
subscribes = ["camera/depth", "controller/episodes"]
after = ["enc"]

[[node]]
name = "enc"
cmd = "{VNT}"
args = ["node", "encoder"]
publishes = ["perception/embeddings"]
subscribes = ["perception/keyframes"]
after = ["bridge"]

[[node]]
name = "bridge"
cmd = "{VNT}"
args = ["node", "bridge", "--no-zenoh-shm", "--listen", "tcp/10.77.0.2:7447", "--out", "perception/embeddings", "--preview-hz", "0"]
subscribes = ["perception/embeddings"]
"#
    );
    let camera = format!(
        r#"
[stack]
name = "{sb}"
external = ["robot/action", "robot/reset"]

[[node]]
name = "cam"
cmd = "{VNT}"
args = ["node", "sim_camera", "--world", "{world}", "--bags", "data/val_bags_v1.json", "--bag", "{BAG}", "--playback-hz", "30"]
publishes = ["camera/depth", "robot/pose", "controller/episodes"]
subscribes = ["robot/action", "robot/reset"]
"#
    );
    let importer = format!(
        r#"
[stack]
name = "{sa}"

[[node]]
name = "bridge"
cmd = "{VNT}"
args = ["node", "bridge", "--no-zenoh-shm", "--connect", "tcp/10.77.0.1:7001", "--import", "{sb}:perception/embeddings=perception/shared_embeddings", "--preview-hz", "0"]
publishes = ["perception/shared_embeddings"]
"#
    );
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).expect("manifest");
        p.display().to_string()
    };
    let (pp, cp, ip) = (write("b.toml", &perception), write("bcam.toml", &camera), write("a.toml", &importer));
    let (a, b) = (hosts.a.clone(), hosts.b.clone());
    let b_log = hosts.vnt(&b, &["launch", &pp]);
    let mut b_lines = vec![];
    wait_line(&b_log, &mut b_lines, "bridge: stack", 60);
    // A reaches B through a relay on A's host.
    delay_relay(&a, "10.77.0.1:7001", "10.77.0.2:7447", Duration::from_millis(200));
    let a_log = hosts.vnt(&a, &["launch", &ip]);
    let mut a_lines = vec![];
    wait_line(&a_log, &mut a_lines, "bridge: stack", 60);
    let received = hosts.vnt(&a, &["topic", "echo", "perception/shared_embeddings", "--stack", &sa, "--count", &keyframes.to_string(), "--timeout", "120"]);
    // zenoh keeps nothing for a subscriber that joins late: let A's import link come up.
    std::thread::sleep(Duration::from_secs(5));
    let _cam = hosts.vnt(&b, &["launch", &cp]);
    let started = Instant::now();
    let mut got = vec![];
    let count = |got: &Vec<(Instant, String)>| got.iter().filter(|(_, l)| l.starts_with('{')).count();
    let mut cuts = vec![];
    for (after_s, for_s) in [(6, 10), (17, 5)] {
        std::thread::sleep(Duration::from_secs(after_s).saturating_sub(started.elapsed()));
        drain(&received, &mut got);
        let before = count(&got);
        hosts.link(false);
        std::thread::sleep(Duration::from_secs(for_s));
        hosts.link(true);
        cuts.push((after_s, for_s, before));
    }
    while count(&got) < keyframes && started.elapsed() < Duration::from_secs(240) {
        std::thread::sleep(Duration::from_millis(200));
        drain(&received, &mut got);
    }
    let last_at = got.iter().filter(|(_, l)| l.starts_with('{')).map(|(t, _)| t.duration_since(started)).max().unwrap_or_default();
    drain(&b_log, &mut b_lines);
    drain(&a_log, &mut a_lines);
    let seqs: Vec<u64> = got.iter().filter_map(|(_, l)| serde_json::from_str::<serde_json::Value>(l).ok()?["header"]["seq"].as_u64()).collect();
    let context = || {
        format!(
            "A got {} of {keyframes}: {seqs:?}\narrived at (s after the camera started): {:?}\ncuts (at s, for s, keyframes in): {cuts:?}\nB: {:#?}\nA: {:#?}",
            seqs.len(),
            got.iter().filter(|(_, l)| l.starts_with('{')).map(|(t, _)| (t.duration_since(started).as_secs_f64() * 10.0).round() / 10.0).collect::<Vec<_>>(),
            b_lines.iter().map(|l| &l.1).collect::<Vec<_>>(),
            a_lines.iter().map(|l| &l.1).collect::<Vec<_>>()
        )
    };
    assert_eq!(seqs.len(), keyframes, "every keyframe B selected reached A\n{}", context());
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "in order, each once\n{}", context());
    eprintln!(
        "10% / 3% loss and 200 ms delay each way, link cut twice (at s, for s, keyframes in by then: {cuts:?}): {} of {keyframes} keyframes from robot B reached robot A in order, the last {:.1} s after the camera started",
        seqs.len(),
        last_at.as_secs_f64()
    );
    drop(hosts);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A network namespace whose loopback carries multicast: DDS discovery stays inside it.
struct RosNet {
    ns: String,
    bridge: Option<Child>,
}

impl RosNet {
    fn new() -> Self {
        let ns = format!("vntrt{}", std::process::id() % 100_000);
        run(&["ip", "netns", "add", &ns]);
        let n = RosNet { ns, bridge: None };
        run(&["ip", "-n", &n.ns, "link", "set", "lo", "up"]);
        run(&["ip", "-n", &n.ns, "link", "set", "lo", "multicast", "on"]);
        run(&["ip", "-n", &n.ns, "route", "add", "224.0.0.0/4", "dev", "lo"]);
        n
    }
}

impl Drop for RosNet {
    fn drop(&mut self) {
        if let Some(c) = self.bridge.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = Command::new("ip").args(["netns", "del", &self.ns]).status();
    }
}

#[test]
#[ignore = "needs root and ip: .ci/run runs it with --ignored"]
fn a_ros2_camera_and_base_on_tf_come_out_as_camera_depth_and_robot_pose() {
    use messages::{topics, Pose3};
    use nodes::ros2::{convert, msgs};
    use ros2_client::dds::{Context as RosContext, ContextOptions};
    use ros2_client::qos::{Durability, History, WhenFull};
    use ros2_client::{MessageTypeName, Name, NodeName, NodeOptions, QosProfile};
    // SAFETY: geteuid(2) reads the caller's id.
    assert_eq!(unsafe { libc::geteuid() }, 0, "network namespaces need root: run through .ci/run");
    let mut net = RosNet::new();
    let stack = format!("rtf{}", std::process::id() % 100_000);
    let dir = support::fresh_dir(&stack);
    let stats = dir.join("bridge.json");
    let ctx = transport::Context::new(&transport::Backend::Iceoryx2, &stack, "test_subscriber").expect("ctx");
    let depth = ctx.subscriber(topics::DEPTH).expect("depth");
    let poses = ctx.subscriber(topics::ROBOT_POSE).expect("pose");
    net.bridge = Some(
        Command::new("ip")
            .args(["netns", "exec", &net.ns, VNT, "node", "ros2_bridge", "--stack", &stack, "--ros-domain-id", "42"])
            .arg("--stats")
            .arg(&stats)
            .stdout(Stdio::null())
            .spawn()
            .expect("bridge"),
    );

    // The robot: map -> odom (static), odom -> base_link (moving along x), base_link -> the
    // camera's optical frame (static: 0.6 m up, looking forward), a 4 x 3 depth image.
    let (done_tx, done_rx) = channel::<()>();
    // The bad frame waits for the first good one to reach the stack: sent earlier, it can go out
    // before discovery has matched the bridge's reader and never arrive.
    let (matched_tx, matched_rx) = channel::<()>();
    let ns = format!("/var/run/netns/{}", net.ns);
    let robot = std::thread::spawn(move || {
        let f = std::fs::File::open(&ns).expect("netns file");
        // SAFETY: setns(2) moves this thread (and the threads it spawns) into the namespace.
        assert_eq!(unsafe { libc::setns(std::os::fd::AsRawFd::as_raw_fd(&f), libc::CLONE_NEWNET) }, 0, "setns {ns}");
        let context = RosContext::with_options(ContextOptions::new().domain_id(42)).expect("DDS participant");
        let mut node = context.new_node(NodeName::new("/", "test_robot").expect("name"), NodeOptions::new().enable_rosout(false)).expect("node");
        let reliable = QosProfile::publisher_default().reliability_reliable(WhenFull::DEFAULT).history(History::KeepLast { depth: 10 });
        let latched = reliable.clone().durability(Durability::TransientLocal);
        let topic = |name: &str, pkg: &str, ty: &str, qos: &QosProfile| {
            node.create_topic(&Name::parse(name).expect("topic"), MessageTypeName::new(pkg, ty), qos).expect("topic")
        };
        let (t_tf, t_static, t_image, t_info) = (
            topic("/tf", "tf2_msgs", "TFMessage", &reliable),
            topic("/tf_static", "tf2_msgs", "TFMessage", &latched),
            topic("/camera/depth/image_raw", "sensor_msgs", "Image", &reliable),
            topic("/camera/depth/camera_info", "sensor_msgs", "CameraInfo", &reliable),
        );
        let tf = node.create_publisher::<msgs::TfMessage>(&t_tf, None).expect("tf");
        let tf_static = node.create_publisher::<msgs::TfMessage>(&t_static, None).expect("tf_static");
        let image = node.create_publisher::<msgs::Image>(&t_image, None).expect("image");
        let info = node.create_publisher::<msgs::CameraInfo>(&t_info, None).expect("info");
        let edge = |parent: &str, child: &str, stamp_ns: u64, p: &Pose3| msgs::TransformStamped {
            header: msgs::Header { stamp: msgs::Time::from_ns(stamp_ns), frame_id: parent.into() },
            child_frame_id: child.into(),
            transform: convert::ros_pose(p),
        };
        let mount = nodes::frames::optical_from_body_pose(&Pose3::planar(0.0, 0.0, 0.6, 0.0));
        let k = messages::CameraIntrinsics { width: 4, height: 3, fx: 2.0, fy: 2.0, cx: 2.0, cy: 1.5 };
        let t0 = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).expect("clock").as_nanos() as u64;
        for i in 0u64.. {
            if done_rx.try_recv().is_ok() || i > 600 {
                break;
            }
            let stamp = t0 + i * 50_000_000;
            let _ = tf_static.publish(msgs::TfMessage {
                transforms: vec![
                    edge("map", "odom", 0, &Pose3::planar(10.0, 0.0, 0.0, std::f64::consts::FRAC_PI_2)),
                    edge("base_link", "camera_depth_optical_frame", 0, &mount),
                ],
            });
            let _ = tf.publish(msgs::TfMessage { transforms: vec![edge("odom", "base_link", stamp, &Pose3::planar(0.01 * i as f64, 0.0, 0.0, 0.0))] });
            let header = msgs::Header { stamp: msgs::Time::from_ns(stamp), frame_id: "camera_depth_optical_frame".into() };
            let _ = info.publish(convert::camera_info(header.clone(), &k));
            let mut img = convert::image(header, &k, &[1.5; 12], "32FC1").expect("image");
            // One bgr8 frame: the test sends a single `matched`.
            if matched_rx.try_recv().is_ok() {
                img.encoding = "bgr8".into();
            }
            let _ = image.publish(img);
            std::thread::sleep(Duration::from_millis(50));
        }
    });

    // Frames at the optical frame's pose through map -> odom -> base_link -> camera, whose
    // body frame the stack carries: odom turned 90 degrees at (10, 0), the base x m along
    // odom's x, so the camera stands at (10, x, 0.6) facing +y.
    let t0 = Instant::now();
    let mut frames = 0;
    while frames < 20 {
        assert!(t0.elapsed() < Duration::from_secs(60), "{frames} frames on camera/depth within 60 s");
        if let Some(m) = depth.recv_timeout(Duration::from_millis(200)).expect("recv") {
            let h = *m.header();
            let p = h.world_from_camera;
            let x = p.position_m[1];
            assert!((p.position_m[0] - 10.0).abs() < 1e-6 && (p.position_m[2] - 0.6).abs() < 1e-6 && x >= 0.0, "{p:?}");
            assert!((p.yaw() - std::f64::consts::FRAC_PI_2).abs() < 1e-6, "{p:?}");
            assert_eq!((h.intrinsics.width, h.intrinsics.height, h.intrinsics.cx, h.intrinsics.cy), (4, 3, 2.0, 1.5));
            assert!(m.payload().iter().all(|d| *d == 1.5));
            assert_eq!(h.header.frame_id.as_str(), "camera_depth_optical_frame");
            frames += 1;
            if frames == 1 {
                let _ = matched_tx.send(());
            }
        }
    }
    let pose = loop {
        assert!(t0.elapsed() < Duration::from_secs(60), "no robot/pose");
        if let Some(m) = poses.recv_timeout(Duration::from_millis(200)).expect("recv") {
            break *m.header();
        }
    };
    let b = pose.world_from_base;
    assert!((b.position_m[0] - 10.0).abs() < 1e-6 && (b.yaw() - std::f64::consts::FRAC_PI_2).abs() < 1e-6 && b.position_m[2].abs() < 1e-6, "{b:?}");
    let _ = done_tx.send(());
    robot.join().expect("robot thread");
    if let Some(c) = net.bridge.as_mut() {
        // SAFETY: kill(2) on a child this test spawned.
        unsafe { libc::kill(c.id() as i32, libc::SIGINT) };
        let _ = c.wait();
    }
    let s: serde_json::Value = serde_json::from_slice(&std::fs::read(&stats).expect("bridge stats")).expect("json");
    assert_eq!(s["rejected"]["/camera/depth/image_raw"], 1, "the bgr8 frame is counted: {s}");
}
