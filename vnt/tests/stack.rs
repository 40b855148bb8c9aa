//! Multi-process tests of the stack: real `vnt launch` supervisors and real node processes,
//! observed from this (separate) process over iceoryx2 and zenoh.

use messages::{topics, DepthFrameHeader};
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{channel, Receiver};
use std::time::{Duration, Instant};

const VNT: &str = env!("CARGO_BIN_EXE_vnt");

mod support;
use support::stack_with_camera;

fn repo() -> PathBuf {
    PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").to_string())).join("..")
}

fn unique(tag: &str) -> String {
    format!("it{}{}", tag, std::process::id() % 100_000)
}

/// A plain zenoh client (none of our transport's framing), for sending what a hostile peer
/// would.
fn raw_zenoh_client(endpoint: &str) -> zenoh::Session {
    use zenoh::Wait;
    let mut cfg = zenoh::Config::default();
    cfg.insert_json5("mode", "\"client\"").expect("cfg");
    cfg.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]")).expect("cfg");
    zenoh::open(cfg).wait().expect("raw session")
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map(|a| a.port()).expect("port")
}

struct Launched {
    child: Child,
    lines: Receiver<String>,
    seen: Vec<String>,
}

impl Launched {
    fn start(manifest: &str, dir: &std::path::Path) -> Self {
        let path = dir.join("stack.toml");
        std::fs::write(&path, manifest).expect("manifest");
        let mut child =
            Command::new(VNT).arg("launch").arg(&path).current_dir(repo()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("vnt launch");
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
                    let _ = tx.send(l);
                }
            });
        }
        Self { child, lines: rx, seen: vec![] }
    }

    /// Waits for a launcher line containing `needle`; returns it.
    fn expect_line(&mut self, needle: &str, timeout: Duration) -> String {
        let t0 = Instant::now();
        if let Some(l) = self.seen.iter().find(|l| l.contains(needle)) {
            return l.clone();
        }
        while t0.elapsed() < timeout {
            if let Ok(l) = self.lines.recv_timeout(Duration::from_millis(100)) {
                self.seen.push(l.clone());
                if l.contains(needle) {
                    return l;
                }
            }
        }
        panic!("no line with {needle:?} within {timeout:?}; output so far:\n{}", self.seen.join("\n"));
    }

    /// Waits until `n` launcher lines contain `needle`.
    fn expect_count(&mut self, needle: &str, n: usize, timeout: Duration) {
        let t0 = Instant::now();
        while self.seen.iter().filter(|l| l.contains(needle)).count() < n {
            assert!(t0.elapsed() < timeout, "fewer than {n} lines with {needle:?} within {timeout:?}:\n{}", self.seen.join("\n"));
            if let Ok(l) = self.lines.recv_timeout(Duration::from_millis(100)) {
                self.seen.push(l);
            }
        }
    }

    fn pid_of(&mut self, verb: &str, node: &str) -> i32 {
        let l = self.expect_line(&format!("{verb} {node} (pid "), Duration::from_secs(30));
        let p = l.split("(pid ").nth(1).and_then(|s| s.split(|c: char| !c.is_ascii_digit()).next()).expect("pid");
        p.parse().expect("pid number")
    }

    fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on a child we spawned.
        unsafe {
            libc::kill(self.child.id() as i32, sig);
        }
    }

    fn wait(mut self, timeout: Duration) -> (i32, Vec<String>) {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().expect("wait") {
                while let Ok(l) = self.lines.recv_timeout(Duration::from_millis(200)) {
                    self.seen.push(l);
                }
                return (s.code().unwrap_or(-1), std::mem::take(&mut self.seen));
            }
            while let Ok(l) = self.lines.try_recv() {
                self.seen.push(l);
            }
            if t0.elapsed() > timeout {
                let _ = self.child.kill();
                panic!("launcher still running after {timeout:?}:\n{}", self.seen.join("\n"));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Launched {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.signal(libc::SIGTERM);
            std::thread::sleep(Duration::from_secs(2));
            let _ = self.child.kill();
        }
    }
}

fn receive_frames(sub: &transport::Subscriber<DepthFrameHeader>, n: usize, timeout: Duration) -> Vec<u64> {
    let t0 = Instant::now();
    let mut seqs = vec![];
    while seqs.len() < n && t0.elapsed() < timeout {
        if let Some(m) = sub.recv_timeout(Duration::from_millis(200)).expect("recv") {
            m.header().validate(m.payload()).expect("valid frame");
            assert_eq!(m.payload().len(), 160 * 272);
            assert!(m.is_zero_copy());
            seqs.push(m.header().header.seq);
        }
    }
    assert!(seqs.len() >= n, "received {} of {n} frames within {timeout:?}", seqs.len());
    seqs
}

#[test]
fn launched_stack_streams_restarts_a_killed_node_and_stops_with_a_valid_log() {
    let stack = unique("s");
    let dir = std::env::temp_dir().join(&stack);
    std::fs::create_dir_all(&dir).expect("tmp");
    let mcap = dir.join("log.mcap");
    let manifest = stack_with_camera(&stack, "procgen:val:0", 20, "grace_period_s = 5.0")
        + &format!(
            r#"after = ["log"]
restart = "on-failure"
backoff_s = 0.2

[[node]]
name = "log"
cmd = "{VNT}"
args = ["node", "logger", "--out", "{}", "--topic", "camera/depth", "--topic", "robot/pose"]
subscribes = ["camera/depth", "robot/pose"]
"#,
            mcap.display()
        );
    let mut l = Launched::start(&manifest, &dir);
    let ctx = transport::Context::new(&transport::Backend::Iceoryx2, &stack, "test_subscriber").expect("ctx");
    let sub = ctx.subscriber(topics::DEPTH).expect("sub");
    let pid = l.pid_of("started", "cam");
    let before = receive_frames(&sub, 5, Duration::from_secs(30));
    assert!(before.windows(2).all(|w| w[1] > w[0]), "sequence numbers increase: {before:?}");
    // The terminal tools see the same stack from other processes.
    let tool = |args: &[&str]| {
        let out = Command::new(VNT).args(args).args(["--stack", &stack]).output().expect("vnt tool");
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        assert!(out.status.success(), "vnt {args:?}: {text}\n{}", String::from_utf8_lossy(&out.stderr));
        text
    };
    let list = tool(&["topic", "list"]);
    assert!(list.lines().any(|l| l.starts_with("camera/depth ") && l.contains("DepthFrame") && l.contains("Stream")), "{list}");
    assert!(list.lines().any(|l| l.starts_with("robot/reset ") && l.contains("RobotPose") && l.contains("Command")), "{list}");
    let echo = tool(&["topic", "echo", "camera/depth", "--count", "1"]);
    let frame: serde_json::Value = serde_json::from_str(echo.trim()).expect("one JSON frame");
    assert_eq!(frame["intrinsics"]["width"], 272, "{frame}");
    assert_eq!(frame["header"]["frame_id"], "camera_optical", "{frame}");
    assert_eq!(frame["payload"]["len"], 272 * 160, "{frame}");
    assert!(frame["world_from_camera"]["position_m"][2].as_f64().is_some_and(|z| z > 0.0), "{frame}");
    let hz = tool(&["topic", "hz", "robot/pose", "--seconds", "2.5"]);
    let rate: f64 = hz.lines().filter_map(|l| l.split("average rate ").nth(1)?.split(' ').next()?.parse().ok()).next_back().expect(&hz);
    // The camera idles at 20 Hz.
    assert!((10.0..40.0).contains(&rate), "{hz}");
    let nodes = tool(&["node", "list"]);
    assert!(nodes.lines().any(|l| l == "cam") && nodes.lines().any(|l| l == "log") && nodes.lines().any(|l| l == "test_subscriber"), "{nodes}");
    assert!(!nodes.contains("node_list"), "the tool does not list itself: {nodes}");
    // Kill the camera: the supervisor restarts it and the same subscriber hears it again.
    unsafe {
        libc::kill(pid, libc::SIGKILL);
    }
    let new_pid = l.pid_of("restarted", "cam");
    assert_ne!(new_pid, pid);
    while sub.try_recv().expect("drain").is_some() {}
    let after = receive_frames(&sub, 5, Duration::from_secs(30));
    // A new process counts from 1 again.
    assert!(after.iter().any(|&s| s < *before.last().expect("frames")), "frames after restart: {after:?}");
    // SIGINT: orderly shutdown, exit code 130, and a finished MCAP file.
    let t = Instant::now();
    l.signal(libc::SIGINT);
    let (code, lines) = l.wait(Duration::from_secs(30));
    let stop_s = t.elapsed().as_secs_f64();
    assert_eq!(code, 130, "{}", lines.join("\n"));
    // Every node down and the log finalized within 2 s of the signal.
    assert!(stop_s < 2.0, "SIGINT took {stop_s:.2} s:\n{}", lines.join("\n"));
    eprintln!("SIGINT to launcher exit: {stop_s:.2} s");
    let info = nodes::logger::info(&mcap).expect("mcap info");
    assert!(info.finished, "summary written");
    let depth = info.channels.iter().find(|c| c.0 == "camera/depth").expect("depth channel");
    assert_eq!(depth.1, "foxglove.RawImage");
    assert!(depth.2 >= 5, "{info:?}");
    assert!(info.channels.iter().any(|c| c.0 == "robot/pose" && c.1 == "foxglove.PoseInFrame" && c.2 > 0));
    // Keep the file for the CI's check with the official mcap reader.
    if let Ok(keep) = std::env::var("VNT_KEEP_MCAP") {
        std::fs::copy(&mcap, keep).expect("copy mcap");
    }
}

#[test]
fn the_bridge_serves_a_remote_monitor_process_over_zenoh() {
    let stack = unique("b");
    let dir = std::env::temp_dir().join(&stack);
    std::fs::create_dir_all(&dir).expect("tmp");
    let port = free_port();
    let manifest = stack_with_camera(&stack, "procgen:val:1", 10, "")
        + &format!(
            r#"
[[node]]
name = "bridge"
cmd = "{VNT}"
args = ["node", "bridge", "--listen", "tcp/127.0.0.1:{port}", "--preview-hz", "5"]
subscribes = ["robot/pose", "camera/depth", "controller/episodes"]
"#
        );
    let mut l = Launched::start(&manifest, &dir);
    l.expect_line("bridge: stack", Duration::from_secs(30));
    // A separate process, a zenoh client, watches the robot through the bridge.
    let out =
        Command::new(VNT).args(["monitor", "--connect", &format!("tcp/127.0.0.1:{port}"), "--stack", &stack, "--seconds", "6"]).output().expect("vnt monitor");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    let live: Vec<&str> = text.lines().filter(|l| l.contains("pose") && !l.contains("pose   0.0 Hz")).collect();
    assert!(!live.is_empty(), "the monitor saw no pose:\n{text}");
    assert!(text.contains("x="), "{text}");
    assert!(text.lines().any(|l| l.contains("preview") && l.contains("68x40")), "no 68x40 depth preview:\n{text}");
    // The terminal tools reach the robot through the same bridge, and find its stack alone.
    let remote = |args: &[&str]| {
        let out = Command::new(VNT).args(args).args(["--connect", &format!("tcp/127.0.0.1:{port}")]).output().expect("vnt tool");
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        assert!(out.status.success(), "vnt {args:?}: {text}\n{}", String::from_utf8_lossy(&out.stderr));
        text
    };
    let pose: serde_json::Value = serde_json::from_str(remote(&["topic", "echo", "robot/pose", "--count", "1"]).trim()).expect("one JSON pose");
    assert_eq!(pose["header"]["frame_id"], "base_link", "{pose}");
    let list = remote(&["topic", "list", "--seconds", "1.5"]);
    assert!(list.lines().any(|l| l.starts_with("robot/pose ") && l.contains("RobotPose")), "{list}");
    assert!(list.lines().any(|l| l.starts_with("camera/depth/preview ") && l.contains("DepthFrame")), "{list}");
    let nodes = remote(&["node", "list"]);
    assert!(nodes.lines().any(|l| l == "cam") && nodes.lines().any(|l| l == "bridge"), "{nodes}");
    // The camera (an iceoryx2 node) is visible remotely through the bridge's liveliness tokens.
    assert!(text.lines().any(|l| l.contains("nodes:") && l.contains("cam") && l.contains("bridge")), "nodes not listed:\n{text}");
    // Watching a stack name that is not there says so, and names the one that is.
    let wrong = Command::new(VNT)
        .args(["monitor", "--connect", &format!("tcp/127.0.0.1:{port}"), "--stack", "nosuchstack", "--seconds", "4"])
        .output()
        .expect("vnt monitor");
    let err = String::from_utf8_lossy(&wrong.stderr);
    assert!(wrong.status.success(), "{err}");
    assert!(err.contains("nothing from stack `nosuchstack`") && err.contains(&stack) && err.contains("--stack"), "{err}");
    let t = Instant::now();
    l.signal(libc::SIGTERM);
    let (code, lines) = l.wait(Duration::from_secs(30));
    let stop_s = t.elapsed().as_secs_f64();
    assert_eq!(code, 130, "{}", lines.join("\n"));
    assert!(stop_s < 2.0, "SIGTERM took {stop_s:.2} s:\n{}", lines.join("\n"));
    eprintln!("SIGTERM to launcher exit: {stop_s:.2} s");
}

/// The demo stack (seven processes, three episodes, live rendering, filtering and encoding) gives the same
/// episodes, to the step, as the in-process evaluation on the cached pipeline.
/// A monitor fed a malformed message among good ones (a misbehaving peer) skips and counts
/// it, and keeps watching.
#[test]
fn a_monitor_skips_a_malformed_message_and_keeps_watching() {
    use zenoh::Wait;
    let (stack, port) = (unique("m"), free_port());
    let mut cfg = zenoh::Config::default();
    cfg.insert_json5("mode", "\"peer\"").expect("cfg");
    cfg.insert_json5("scouting/multicast/enabled", "false").expect("cfg");
    cfg.insert_json5("listen/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]")).expect("cfg");
    let peer = zenoh::open(cfg).wait().expect("a peer the monitor connects to");
    let monitor = Command::new(VNT)
        .args(["monitor", "--connect", &format!("tcp/127.0.0.1:{port}"), "--stack", &stack, "--seconds", "5"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("vnt monitor");
    let t0 = Instant::now();
    let mut k = 0u64;
    while t0.elapsed() < Duration::from_secs(4) {
        k += 1;
        let pose = messages::RobotPose { header: messages::Header { seq: k, ..Default::default() }, ..Default::default() };
        let mut wire = vec![];
        messages::WireMessage::write(&pose, &[], &mut wire);
        // A pose where a chunk belongs, then the pose where it belongs.
        peer.put(format!("vnt/{stack}/planner/actions"), wire.clone()).wait().expect("put");
        peer.put(format!("vnt/{stack}/robot/pose"), wire).wait().expect("put");
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = monitor.wait_with_output().expect("monitor output");
    let (text, err) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}\n{err}");
    assert!(err.contains("topic planner/actions: malformed message") && err.contains("skipped"), "{err}");
    assert!(text.lines().filter(|l| l.contains("pose") && !l.contains("pose   0.0 Hz")).count() >= 2, "the monitor stopped watching:\n{text}\n{err}");
}

/// The demo manifest as stack `stack`, writing under `dir`, its bridge on a free port.
fn demo_manifest(stack: &str, dir: &std::path::Path) -> String {
    std::fs::read_to_string(repo().join("launch/sim_nav.toml"))
        .expect("demo manifest")
        .replace("name = \"demo\"", &format!("name = \"{stack}\""))
        .replace("\"runs/", &format!("\"{}/", dir.display()))
        .replace("tcp/127.0.0.1:7447", &format!("tcp/127.0.0.1:{}", free_port()))
}

/// A teacher on the bus labels the planner's queries, and a learning planner trains on the
/// labels in its own process and plans with the new weights; without `--learn` (every other
/// stack test) the planner is the one `vnt eval` reproduces to the step.
#[test]
fn labels_flow_from_a_teacher_into_a_planner_that_learns_from_them() {
    let stack = unique("l");
    let dir = std::env::temp_dir().join(&stack);
    std::fs::create_dir_all(&dir).expect("tmp");
    let run = dir.join("demo").join("latest");
    let manifest = demo_manifest(&stack, &dir)
        .replace(
            "\"--context-file\", \"${run_dir}/context.bin\"]",
            "\"--context-file\", \"${run_dir}/context.bin\", \"--learn\", \"--learn-dir\", \"${run_dir}/learn\", \"--learn-cpu-share\", \"1.0\", \"--learn-publish-every\", \"1\", \"--learn-nice\", \"0\", \"--learn-min-labels\", \"8\", \"--learn-checkpoint-every\", \"1\", \"--learn-lr\", \"1e-5\", \"--stats\", \"${run_dir}/planner-stats.json\"]",
        )
        .replace(
            "subscribes = [\"perception/embeddings\", \"robot/pose\", \"planner/goal\", \"controller/episodes\"]",
            "subscribes = [\"perception/embeddings\", \"robot/pose\", \"planner/goal\", \"controller/episodes\", \"planner/labels\"]",
        )
        .replace("\"robot/action\", \"robot/reset\"]\n\n[[node]]\nname = \"bridge\"", "\"robot/action\", \"robot/reset\", \"planner/labels\"]\n\n[[node]]\nname = \"bridge\"")
        .replace("\"--limit\", \"3\"", "\"--limit\", \"4\", \"--repeat\", \"2\"")
        + "\n[[node]]\nname = \"teacher\"\ncmd = \"vnt\"\nargs = [\"node\", \"teacher\", \"--expert\", \"geodesic\", \"--world\", \"procgen:val:0\"]\npublishes = [\"planner/labels\"]\nsubscribes = [\"planner/actions\", \"planner/goal\", \"controller/episodes\"]\n";
    assert!(manifest.contains("--learn-dir") && manifest.matches("\"planner/labels\"]").count() == 3, "the manifest edits did not apply:\n{manifest}");
    let mut l = Launched::start(&manifest, &dir);
    // Killed once it plans with learned weights (its learner checkpoints every step), the
    // planner comes back with its learner's weights, labels and step.
    l.expect_line("planner: weights of learner step", Duration::from_secs(240));
    let t0 = Instant::now();
    while !run.join("learn").join("CURRENT").exists() {
        assert!(t0.elapsed() < Duration::from_secs(60), "no learner checkpoint in {}", run.display());
        std::thread::sleep(Duration::from_millis(20));
    }
    let pid = l.pid_of("started", "planner");
    // SAFETY: kill(2) on a node process of the stack this test launched.
    unsafe {
        libc::kill(pid, libc::SIGKILL);
    }
    let resumed = l.expect_line("planner: learner resumed at step ", Duration::from_secs(30));
    let step: usize = resumed.split("at step ").nth(1).and_then(|s| s.split(' ').next()).and_then(|n| n.parse().ok()).expect("a step");
    assert!(step >= 1, "{resumed}");
    let (code, lines) = l.wait(Duration::from_secs(300));
    assert_eq!(code, 0, "{}", lines.join("\n"));
    assert!(lines.iter().any(|l| l.contains("teacher: 32 labels published")), "{}", lines.join("\n"));
    let stats: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("planner-stats.json")).expect("planner stats")).expect("json");
    eprintln!("planner stats: {stats}");
    let learner = &stats["learner"];
    assert!(learner["labels_seen"].as_u64().unwrap_or(0) >= 32, "{stats}");
    // Labels of the killed planner's last queries cannot be matched by the next one; all others are.
    let unmatched = stats["labels_unmatched"].as_u64().unwrap_or(u64::MAX);
    assert!(unmatched * 4 <= learner["labels_seen"].as_u64().unwrap_or(0), "{stats}");
    assert!(learner["step"].as_u64().unwrap_or(0) >= 2, "{stats}");
    assert!(stats["weight_updates"].as_u64().unwrap_or(0) >= 1, "{stats}");
    assert!(learner["step"].as_u64().unwrap_or(0) as usize >= step, "the restarted learner went on from its checkpoint: {stats}");
    assert!(stats["query_latency_learning"]["queries"].as_u64().unwrap_or(0) > 0, "{stats}");
    assert_eq!(learner["rejected_steps"].as_u64(), Some(0), "{stats}");
    // The checkpoint names a complete step directory.
    let current = std::fs::read_to_string(run.join("learn").join("CURRENT")).expect("a checkpoint");
    assert!(run.join("learn").join(current.trim()).join("model.bpk").exists(), "{current}");
    // Every label on the bus is the geodesic expert's chunk from the pose the chunk was planned from.
    let world = sim::spec::world("val:0").expect("world");
    let nav = world.nav_grid(sim::ROBOT_RADIUS_M);
    let mut checked = 0;
    nodes::logger::for_each_recorded(&run.join("log.mcap"), |r| {
        if r.topic == topics::LABELS.name {
            let (lb, _) = messages::decode::<messages::ActionLabel>(&r.wire).expect("a recorded label decodes");
            let field = sim::DistanceField::compute(&nav, (lb.goal_m[0], lb.goal_m[1]));
            let p = &lb.world_from_base;
            let want: Vec<u8> =
                sim::expert::rollout(&nav, &field, sim::Pose2::new(p.position_m[0], p.position_m[1], p.yaw()), 8).actions.iter().map(|&a| a as u8).collect();
            assert_eq!(&lb.actions()[..want.len()], &want[..], "label {lb:?}");
            checked += 1;
        }
        Ok(checked < 20)
    })
    .expect("the log reads");
    assert!(checked >= 20, "{checked} labels in the log");
}

#[test]
fn the_demo_stack_reproduces_the_in_process_evaluation() {
    let stack = unique("d");
    let dir = std::env::temp_dir().join(&stack);
    std::fs::create_dir_all(&dir).expect("tmp");
    let run = dir.join("demo").join("latest");
    let results = run.join("results.json");
    let manifest = demo_manifest(&stack, &dir)
        // Goal requests re-sent after 0.1 s: slower plans (every new goal's context) are
        // retried, as a lost or late chunk would be, and must not change the episodes.
        .replace("\"--results\"", "\"--goal-retry-s\", \"0.1\", \"--results\"")
        // The camera repeats its frame whenever 20 ms pass without a message: repeats land
        // while the controller waits for a plan, and must not be taken for an action's frame.
        .replace("\"--playback-hz\", \"60\"", "\"--playback-hz\", \"60\", \"--idle-hz\", \"50\"");
    let l = Launched::start(&manifest, &dir);
    let (code, lines) = l.wait(Duration::from_secs(300));
    assert_eq!(code, 0, "{}", lines.join("\n"));
    // The context markers: the filter kept exactly the offline pipeline's keyframes of the
    // exploration, and the planner held all of them before the first goal.
    let bags = pipeline::bags::BagSet::load(&repo().join("data/val_bags_v1.json")).expect("bags");
    let (offline, n_frames) = (bags.bags[0].keyframes.len(), bags.bags[0].poses.len());
    let want = format!("keyframe_filter: exploration of {n_frames} frames complete: {offline} keyframes");
    assert!(lines.iter().any(|l| l.contains(&want)), "no \"{want}\":\n{}", lines.join("\n"));
    assert!(lines.iter().any(|l| l.contains(&format!("controller: context complete ({offline} keyframes"))), "{}", lines.join("\n"));
    let retried = lines.iter().filter(|l| l.contains("repeated; its chunk sent again")).count();
    eprintln!("goal requests answered again: {retried}");
    // The logger records every message it was asked for at the demo's rates.
    let report = lines.iter().find(|l| l.contains("missed by sequence number")).unwrap_or_else(|| panic!("no logger report:\n{}", lines.join("\n")));
    let field = |name: &str| report.split(name).nth(1).and_then(|r| r.split(';').next()).map(str::trim).unwrap_or_else(|| panic!("{name} missing: {report}"));
    // perception/keyframes reuse their camera frame's number: their gaps are the frames the
    // filter passed over, reported apart.
    assert_eq!(field("missed by sequence number:"), "none", "{report}");
    assert!(field("not kept upstream (camera frames the keyframe filter passed over):").starts_with("perception/keyframes: "), "{report}");
    assert_eq!(field("dropped under overload:"), "none", "{report}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&results).expect("results")).expect("json");
    let stack_eps = v["episodes"].as_array().expect("episodes").clone();
    assert_eq!(stack_eps.len(), 3);

    // The same three episodes in process, from a feature cache of the same bag.
    let eps = pipeline::bags::EpisodeSet::load(&repo().join("data/val_episodes_v1.json")).expect("episodes");
    let sub = pipeline::bags::BagSet { bags: vec![bags.bags[0].clone()], ..bags.clone() };
    let chosen: Vec<sim::Episode> = eps.episodes.iter().filter(|e| e.bag == 0).take(3).map(|e| sim::Episode { bag: 0, ..e.clone() }).collect();
    let one = pipeline::bags::EpisodeSet { episodes: chosen, ..eps.clone() };
    let dev = models::cpu_device();
    let enc = models::encoder::PatchEncoder::load(&repo().join("models/weights/encoder-patch-cnn-v1.bpk"), dev.clone()).expect("encoder");
    let cache = pipeline::cache::build_cache(&sub, &enc, false, &|_| {}).expect("cache");
    let model = models::planner::VntPa::load(&repo().join("models/weights/vnt-pa-cpu.bpk"), &dev).expect("planner");
    let traces = pipeline::eval::evaluate(&model, &one, &sub, &cache, &Default::default(), &dev, &|_| {});
    for (s, t) in stack_eps.iter().zip(&traces) {
        let r = &t.result;
        assert_eq!(s["id"].as_str(), Some(r.id.as_str()));
        assert_eq!(s["success"].as_bool(), Some(r.success), "{s} vs {r:?}");
        assert_eq!(s["steps"].as_u64(), Some(r.steps as u64), "{s} vs {r:?}");
        let d = s["final_geodesic_m"].as_f64().expect("final distance");
        assert!((d - r.final_geodesic_m).abs() < 1e-3, "{s} vs {r:?}");
    }

    // Keep the log for the CI's check of its schemas with the official mcap reader.
    if let Ok(keep) = std::env::var("VNT_KEEP_DEMO_MCAP") {
        std::fs::copy(run.join("log.mcap"), keep).expect("copy the demo log");
    }
    // The demo's log, played back into a planner alone (its inputs: keyframe embeddings,
    // poses, goal requests, episode events), gives every chunk the live planner sent.
    let log = run.join("log.mcap");
    let mut logged = std::collections::BTreeMap::new();
    nodes::logger::for_each_recorded(&log, |r| {
        if r.topic == topics::ACTIONS.name {
            let (c, _) = messages::decode::<messages::ActionChunk>(&r.wire).expect("a recorded chunk decodes");
            logged.entry(c.header.seq).or_insert((c.goal_id, c.actions().to_vec(), c.world_from_base));
        }
        Ok(true)
    })
    .expect("the demo log reads");
    assert!(logged.len() >= 20, "{} chunks logged", logged.len());
    let replay = format!("{stack}p");
    let planner_log = std::fs::File::create(dir.join("replay-planner.log")).expect("log file");
    let mut planner = Command::new(VNT)
        .args(["node", "planner", "--stack", &replay, "--weights", "models/weights/vnt-pa-cpu.bpk"])
        .current_dir(repo())
        .stderr(planner_log)
        .spawn()
        .expect("planner");
    let ctx = transport::Context::new(&transport::Backend::Iceoryx2, &replay, "test_answers").expect("ctx");
    let answers = ctx.subscriber(topics::ACTIONS).expect("sub");
    let mut play = Command::new(VNT)
        .arg("play")
        .arg(&log)
        .args(["--stack", &replay, "--lockstep", "--wait-s", "3"])
        .args(["--topic", "perception/embeddings", "--topic", "robot/pose", "--topic", "planner/goal", "--topic", "controller/episodes"])
        .current_dir(repo())
        .stderr(Stdio::piped())
        .spawn()
        .expect("vnt play");
    let mut replayed = std::collections::BTreeMap::new();
    let t0 = Instant::now();
    let status = loop {
        while let Some(m) = answers.try_recv().expect("recv") {
            let c = *m.header();
            replayed.entry(c.header.seq).or_insert((c.goal_id, c.actions().to_vec(), c.world_from_base));
        }
        if let Some(s) = play.try_wait().expect("wait") {
            break s;
        }
        assert!(t0.elapsed() < Duration::from_secs(180), "vnt play still running after 180 s");
        std::thread::sleep(Duration::from_millis(5));
    };
    std::thread::sleep(Duration::from_millis(300));
    while let Some(m) = answers.try_recv().expect("recv") {
        let c = *m.header();
        replayed.entry(c.header.seq).or_insert((c.goal_id, c.actions().to_vec(), c.world_from_base));
    }
    let _ = planner.kill();
    let _ = planner.wait();
    let mut err = String::new();
    if let Some(mut e) = play.stderr.take() {
        let _ = std::io::Read::read_to_string(&mut e, &mut err);
    }
    assert!(status.success(), "vnt play failed:\n{err}");
    assert!(!err.contains("unanswered"), "{err}");
    let differ: Vec<_> = logged.iter().filter(|(seq, c)| replayed.get(*seq) != Some(*c)).map(|(seq, _)| *seq).collect();
    assert!(differ.is_empty(), "{} of {} chunks differ from the live run's (requests {differ:?})", differ.len(), logged.len());
    assert_eq!(replayed.len(), logged.len());
}

/// The demo stack on simulation time (`[stack] clock = "sim"`), once at real time and once
/// with the exploration played five times as fast.
fn run_on_simulation_time(speed: f64) -> (Vec<serde_json::Value>, std::collections::BTreeMap<String, std::collections::BTreeSet<u64>>, Duration) {
    let stack = unique("clk");
    let dir = support::fresh_dir(&stack);
    let manifest = demo_manifest(&stack, &dir)
        .replace("[stack]\n", "[stack]\nclock = \"sim\"\n")
        .replace("\"--limit\", \"3\"", "\"--limit\", \"2\"")
        .replace("\"--playback-hz\", \"60\"", &format!("\"--playback-hz\", \"60\", \"--speed\", \"{speed}\", \"--idle-hz\", \"50\""));
    let t0 = Instant::now();
    let mut l = Launched::start(&manifest, &dir);
    l.expect_line("sim_camera: played", Duration::from_secs(120));
    let playback = t0.elapsed();
    let (code, lines) = l.wait(Duration::from_secs(300));
    assert_eq!(code, 0, "{}", lines.join("\n"));
    let run = dir.join("demo").join("latest");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join("results.json")).expect("results")).expect("json");
    let mut stamps: std::collections::BTreeMap<String, std::collections::BTreeSet<u64>> = Default::default();
    nodes::logger::for_each_recorded(&run.join("log.mcap"), |r| {
        stamps.entry(r.topic).or_default().insert(r.publish_time_ns);
        Ok(true)
    })
    .expect("the log reads");
    (v["episodes"].as_array().expect("episodes").clone(), stamps, playback)
}

#[test]
fn a_stack_on_simulation_time_at_5x_gives_the_same_episodes_and_stamps_as_at_1x() {
    let (eps1, stamps1, t1) = run_on_simulation_time(1.0);
    let (eps5, stamps5, t5) = run_on_simulation_time(5.0);
    eprintln!("exploration played in {t1:?} at 1x, {t5:?} at 5x");
    assert!(t5 < t1, "the 5x playback took {t5:?}, the 1x one {t1:?}");
    assert_eq!(eps1.len(), 2);
    assert_eq!(eps1, eps5, "the episodes differ with the playback speed");
    let topics = [
        "camera/depth",
        "robot/pose",
        "perception/keyframes",
        "perception/embeddings",
        "planner/goal",
        "planner/actions",
        "robot/action",
        "robot/reset",
        "controller/episodes",
    ];
    for t in topics {
        let (a, b) = (&stamps1[t], &stamps5[t]);
        assert!(!a.is_empty(), "{t}: nothing logged");
        assert_eq!(a, b, "{t}: the stamps differ with the playback speed");
    }
    // What a node sends in answer carries the stamp of what it answers: a chunk its goal
    // request's, a request the robot pose it was made from.
    let (poses, goals) = (&stamps1["robot/pose"], &stamps1["planner/goal"]);
    assert!(stamps1["planner/actions"].is_subset(goals), "chunks stamped apart from their requests");
    assert!(goals.is_subset(poses), "goal requests stamped apart from the robot's poses");
    // Simulation time: frame periods from 0, not nanoseconds since 1970.
    let last = stamps1["robot/pose"].last().copied().unwrap_or_default();
    assert!(last > 0 && last < 3_600_000_000_000, "robot/pose ends at {last} ns");
}

/// A TUM-layout recording of a validation bag, replayed by `depth_replay` in place of the
/// sim camera, builds the same spatial context as the offline pipeline (up to the 0.2 mm
/// depth quantisation of the PNGs).
#[test]
fn a_replayed_tum_sequence_builds_the_planners_context() {
    let stack = unique("r");
    let dir = std::env::temp_dir().join(&stack);
    std::fs::create_dir_all(&dir).expect("tmp");
    let seq = dir.join("tum");
    let out = Command::new(VNT).args(["sim", "tum", "--bag", "0", "--out"]).arg(&seq).current_dir(repo()).output().expect("vnt sim tum");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let manifest = std::fs::read_to_string(repo().join("launch/replay.toml"))
        .expect("replay manifest")
        .replace("name = \"replay\"\nrun_dir", &format!("name = \"{stack}\"\nrun_dir"))
        .replace("runs/tum-val0", &seq.display().to_string())
        .replace("\"runs/replay\"", &format!("{:?}", dir.join("replay").display().to_string()));
    let mut l = Launched::start(&manifest, &dir);
    let line = l.expect_line("planner: context complete: ", Duration::from_secs(120));
    let n: usize = line.split("complete: ").nth(1).and_then(|s| s.split(' ').next()).and_then(|s| s.parse().ok()).expect("keyframe count");
    let bags = pipeline::bags::BagSet::load(&repo().join("data/val_bags_v1.json")).expect("bags");
    let offline = bags.bags[0].keyframes.len();
    assert!(n.abs_diff(offline) <= 2, "replayed context has {n} keyframes, the offline pipeline {offline}");
    l.signal(libc::SIGINT);
    let (code, lines) = l.wait(Duration::from_secs(30));
    assert_eq!(code, 130, "{}", lines.join("\n"));
}

/// A remote zenoh peer (this test process) can publish into the stack only where the bridge
/// allows it, and a malformed message is rejected without stopping the bridge.
#[test]
fn remote_peers_publish_only_where_the_bridge_allows_and_garbage_is_rejected() {
    use zenoh::Wait;
    for allow in [false, true] {
        let stack = unique(if allow { "aa" } else { "ad" });
        let dir = std::env::temp_dir().join(&stack);
        std::fs::create_dir_all(&dir).expect("tmp");
        let port = free_port();
        let allow_arg = if allow { ", \"--allow-in\", \"planner/goal\"" } else { "" };
        let manifest = stack_with_camera(&stack, "procgen:val:3", 5, "")
            + &format!(
                r#"
[[node]]
name = "bridge"
cmd = "{VNT}"
args = ["node", "bridge", "--listen", "tcp/127.0.0.1:{port}", "--out", "robot/pose"{allow_arg}]
subscribes = ["robot/pose"]
"#
            );
        let mut l = Launched::start(&manifest, &dir);
        l.expect_line("bridge: stack", Duration::from_secs(30));
        let local = transport::Context::new(&transport::Backend::Iceoryx2, &stack, "inside").expect("ctx");
        let goals = local.subscriber(topics::GOAL).expect("sub");
        let ep = format!("tcp/127.0.0.1:{port}");
        let remote = transport::Context::new(&transport::Backend::Zenoh(transport::ZenohConfig::client(&[&ep])), &stack, "outsider").expect("zenoh");
        let mut p = remote.publisher(topics::GOAL, transport::PublisherOptions::default()).expect("pub");
        // A raw session sends bytes that are not a message.
        let raw = raw_zenoh_client(&ep);
        let mut got = 0;
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            raw.put(format!("vnt/{stack}/planner/goal"), b"not a goal".to_vec()).wait().expect("put");
            p.publish(&messages::Goal { goal_id: 77, position_m: [1.0, 2.0], ..Default::default() }, &[]).expect("publish");
            while let Some(m) = goals.recv_timeout(Duration::from_millis(100)).expect("recv") {
                assert_eq!(m.header().goal_id, 77, "only the well-formed goal gets in");
                got += 1;
            }
            if allow && got >= 3 {
                break;
            }
        }
        if allow {
            assert!(got >= 3, "allowed goals did not arrive");
            l.expect_line("bridge: rejected message", Duration::from_secs(5));
        } else {
            assert_eq!(got, 0, "a remote peer published into a read-only stack");
        }
        l.signal(libc::SIGTERM);
        let (code, lines) = l.wait(Duration::from_secs(30));
        assert_eq!(code, 130, "{}", lines.join("\n"));
        assert!(!lines.iter().any(|l| l.contains("bridge exited")), "the bridge survived garbage: {}", lines.join("\n"));
    }
}

/// Hostile input from a network peer: a 1 MB blob on a goal topic, a well-formed depth frame
/// one row larger than the stack takes (2049 x 2048), and a flood of 20,000 malformed goals.
/// Each is dropped and counted, the bridge's log stays a few lines long, and a well-formed
/// goal still gets in afterwards.
#[test]
fn oversized_messages_and_floods_from_the_network_are_dropped_counted_and_briefly_logged() {
    use zenoh::Wait;
    let stack = unique("hf");
    let dir = std::env::temp_dir().join(&stack);
    std::fs::create_dir_all(&dir).expect("tmp");
    let port = free_port();
    let manifest = stack_with_camera(&stack, "procgen:val:3", 5, "")
        + &format!(
            r#"
[[node]]
name = "bridge"
cmd = "{VNT}"
args = ["node", "bridge", "--listen", "tcp/127.0.0.1:{port}", "--out", "robot/pose", "--allow-in", "planner/goal", "--allow-in", "perception/keyframes"]
subscribes = ["robot/pose"]
publishes = ["planner/goal", "perception/keyframes"]
"#
        );
    let mut l = Launched::start(&manifest, &dir);
    l.expect_line("bridge: stack", Duration::from_secs(30));
    let local = transport::Context::new(&transport::Backend::Iceoryx2, &stack, "inside").expect("ctx");
    let goals = local.subscriber(topics::GOAL).expect("sub");
    let ep = format!("tcp/127.0.0.1:{port}");
    let remote = transport::Context::new(&transport::Backend::Zenoh(transport::ZenohConfig::client(&[&ep])), &stack, "outsider").expect("zenoh");
    let mut p = remote.publisher(topics::GOAL, transport::PublisherOptions::default()).expect("pub");
    let raw = raw_zenoh_client(&ep);
    // The link is up once a goal gets through.
    let t0 = Instant::now();
    'linked: while t0.elapsed() < Duration::from_secs(20) {
        p.publish(&messages::Goal { goal_id: 1, ..Default::default() }, &[]).expect("publish");
        if goals.recv_timeout(Duration::from_millis(100)).expect("recv").is_some() {
            break 'linked;
        }
    }
    raw.put(format!("vnt/{stack}/planner/goal"), vec![7u8; 1 << 20]).wait().expect("put blob");
    let k = messages::CameraIntrinsics { width: 2049, height: 2048, fx: 1000.0, fy: 1000.0, cx: 1024.5, cy: 1024.0 };
    let big = messages::DepthFrameHeader { intrinsics: k, ..Default::default() };
    let mut frame = vec![];
    messages::WireMessage::write(&big, &vec![1.0f32; 2049 * 2048], &mut frame);
    raw.put(format!("vnt/{stack}/perception/keyframes"), frame).wait().expect("put frame");
    for i in 0..20_000u32 {
        raw.put(format!("vnt/{stack}/planner/goal"), format!("garbage {i}").into_bytes()).wait().expect("put");
    }
    let mut got = 0;
    let t0 = Instant::now();
    while got == 0 && t0.elapsed() < Duration::from_secs(20) {
        p.publish(&messages::Goal { goal_id: 77, ..Default::default() }, &[]).expect("publish");
        while let Some(m) = goals.recv_timeout(Duration::from_millis(100)).expect("recv") {
            got += usize::from(m.header().goal_id == 77);
        }
    }
    assert!(got > 0, "a well-formed goal after the flood did not get in");
    // The bridge summarises what it did not show once its 2 s window is over.
    std::thread::sleep(Duration::from_millis(2500));
    l.signal(libc::SIGTERM);
    let (code, lines) = l.wait(Duration::from_secs(30));
    let all = lines.join("\n");
    assert_eq!(code, 130, "{all}");
    assert!(!all.contains("bridge exited"), "the bridge survived: {all}");
    let bridge_lines = lines.iter().filter(|x| x.contains("[bridge]")).count();
    eprintln!("{bridge_lines} bridge log lines for 20,002 rejected messages");
    assert!(bridge_lines < 60, "{bridge_lines} lines of bridge log for 20,002 bad messages:\n{all}");
    assert!(all.contains("oversized"), "the oversized messages are counted:\n{all}");
    assert!(all.contains("not shown"), "the flood is summarised:\n{all}");
}

/// Issue 8's fault drill on the demo stack: during the episodes, every node in turn is
/// killed with SIGKILL (the launcher restarts it after its backoff, having cleaned the
/// dead process's iceoryx2 resources), then the planner is frozen with SIGSTOP (its watchdog
/// finds it hung and it is restarted). The robot's state, the planner's spatial context and
/// the controller's finished episodes survive on disk, so every episode still finishes,
/// none for want of a plan, and the killed logger's file reads back to its last chunk.
#[test]
fn every_node_killed_or_hung_mid_episode_is_restarted_and_the_episodes_finish() {
    let stack = unique("f");
    let dir = std::env::temp_dir().join(&stack);
    std::fs::create_dir_all(&dir).expect("tmp");
    // Bag 0 has 4 episodes of a few seconds each; run them over for a long enough drill.
    let episodes = 4 * 12;
    let manifest = demo_manifest(&stack, &dir).replace("\"--limit\", \"3\"", "\"--limit\", \"4\", \"--repeat\", \"12\"");
    assert!(
        manifest.contains("watchdog_s = 5.0") && manifest.contains("--state-file") && manifest.contains("--context-file"),
        "the demo manifest is set up for recovery"
    );
    let mut l = Launched::start(&manifest, &dir);
    l.expect_line("controller: context complete", Duration::from_secs(180));
    std::thread::sleep(Duration::from_millis(500));
    let mut restart_s = vec![];
    for node in ["keyframe_filter", "encoder", "logger", "bridge", "sim_camera", "planner", "controller"] {
        let pid = l.pid_of("started", node);
        let t = Instant::now();
        // SAFETY: kill(2) on a node process of the stack this test launched.
        unsafe {
            libc::kill(pid, libc::SIGKILL);
        }
        let line = l.expect_line(&format!("restarted {node} (pid "), Duration::from_secs(10));
        restart_s.push((node, t.elapsed().as_secs_f64()));
        let cleaned: usize = line.split("cleaned ").nth(1).and_then(|s| s.split(' ').next()).and_then(|n| n.parse().ok()).expect("cleaned count");
        assert!(cleaned >= 1, "the dead {node}'s iceoryx2 node was not cleaned: {line}");
        std::thread::sleep(Duration::from_millis(700));
    }
    // Freeze the (restarted) planner: no crash, just no sign of life.
    // The planner's one restart so far (killed above).
    let pid = l.pid_of("restarted", "planner");
    let t = Instant::now();
    // SAFETY: as above.
    unsafe {
        libc::kill(pid, libc::SIGSTOP);
    }
    l.expect_line("planner is hung: no sign of life", Duration::from_secs(15));
    let hang_detect_s = t.elapsed().as_secs_f64();
    l.expect_count("restarted planner (pid ", 2, Duration::from_secs(10));
    eprintln!("kill -9 to restart (s): {restart_s:?}; SIGSTOP to hang detected: {hang_detect_s:.2} s");
    let (code, lines) = l.wait(Duration::from_secs(400));
    let all = lines.join("\n");
    assert_eq!(code, 0, "{all}");
    // The first restart waits out the manifest's backoff (0.5 s by default), never less. How
    // soon after it the node is back depends on the machine's load; RELIABILITY.md records
    // the measured latency (the 10 s bound of `expect_line` above is only a liveness bound).
    for (node, s) in &restart_s {
        assert!(*s >= 0.5, "{node} restarted {s:.2} s after SIGKILL, before its 0.5 s backoff:\n{all}");
    }
    // The last touch precedes the signal by up to a quarter period plus one loop (1 s).
    assert!((2.0..9.0).contains(&hang_detect_s), "hang detected after {hang_detect_s:.2} s (watchdog 5 s)");
    assert!(!all.contains("no plan on"), "an episode was aborted for want of a plan:\n{all}");
    assert!(lines.iter().any(|x| x.contains("sim_camera: restarted; resuming at frame")), "{all}");
    assert!(lines.iter().any(|x| x.contains("controller: restarted;")), "{all}");
    let restored: Vec<usize> = lines.iter().filter_map(|x| x.split("planner: restored ").nth(1)).filter_map(|s| s.split(' ').next()?.parse().ok()).collect();
    assert!(restored.len() >= 2 && restored.iter().all(|&n| n > 0), "the planner restores its context on every restart: {restored:?}\n{all}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("demo/latest/results.json")).expect("results")).expect("json");
    let eps = v["episodes"].as_array().expect("episodes");
    assert_eq!(eps.len(), episodes, "{v}");
    assert!(eps.iter().all(|e| e["steps"].as_u64().unwrap_or(0) > 0), "{v}");
    // The killed logger's file reads back; its successor wrote beside it and finished.
    let cut = nodes::logger::info(&dir.join("demo/latest/log.mcap")).expect("the killed logger's file reads back");
    assert!(!cut.finished && cut.messages > 0, "{cut:?}");
    let next = nodes::logger::info(&dir.join("demo/latest/log.restart1.mcap")).expect("the restarted logger's file");
    assert!(next.finished && next.messages > 0, "{next:?}");
}

/// A logger that cannot write (its files capped at 128-256 KB, so its writes fail with
/// EFBIG as on a full disk) is not critical: it is restarted, runs out of restarts and is
/// left down, while the camera keeps streaming and the stack stops cleanly on SIGINT.
#[test]
fn a_logger_on_a_full_disk_is_left_down_and_the_robot_keeps_driving() {
    let stack = unique("full");
    let dir = support::fresh_dir(&stack);
    let manifest = stack_with_camera(&stack, "procgen:val:0", 20, "grace_period_s = 2.0")
        + &format!(
            r#"
[[node]]
name = "log"
cmd = "sh"
args = ["-c", "trap '' XFSZ; ulimit -f 256; exec \"$0\" node logger --out {}/log.mcap --topic camera/depth --topic robot/pose", "{VNT}"]
subscribes = ["camera/depth", "robot/pose"]
critical = false
max_restarts = 2
backoff_s = 0.1
"#,
            dir.display()
        );
    let mut l = Launched::start(&manifest, &dir);
    let ctx = transport::Context::new(&transport::Backend::Iceoryx2, &stack, "test_subscriber").expect("ctx");
    let sub = ctx.subscriber(topics::DEPTH).expect("sub");
    l.expect_line("log is not critical: left down, the stack keeps running", Duration::from_secs(90));
    let all = l.seen.join("\n");
    assert!(all.contains("File too large") || all.contains("file too large"), "the logger names its write error:\n{all}");
    while sub.try_recv().expect("drain").is_some() {}
    let frames = receive_frames(&sub, 10, Duration::from_secs(20));
    assert!(frames.len() >= 10, "the camera streams on after the logger is down: {frames:?}");
    l.signal(libc::SIGINT);
    let (code, lines) = l.wait(Duration::from_secs(30));
    assert_eq!(code, 130, "{}", lines.join("\n"));
    assert!(lines.iter().any(|x| x.contains("cam stopped")), "{}", lines.join("\n"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run that crashed as a whole (launcher and nodes killed with SIGKILL, nothing cleaned
/// up) leaves stale iceoryx2 nodes and services behind; a new launch of the same stack must
/// clean them and run.
#[test]
fn a_stale_stack_left_by_a_crashed_run_does_not_stop_a_new_launch() {
    let stack = unique("z");
    let dir = std::env::temp_dir().join(&stack);
    std::fs::create_dir_all(&dir).expect("tmp");
    let manifest = stack_with_camera(&stack, "procgen:val:0", 20, "grace_period_s = 2.0");
    let ctx = transport::Context::new(&transport::Backend::Iceoryx2, &stack, "test_subscriber").expect("ctx");
    let sub = ctx.subscriber(topics::DEPTH).expect("sub");
    let mut first = Launched::start(&manifest, &dir);
    let cam = first.pid_of("started", "cam");
    assert!(!receive_frames(&sub, 3, Duration::from_secs(30)).is_empty(), "first run streams");
    // The whole run dies at once: no SIGTERM, no cleanup.
    // SAFETY: kill(2) on processes this test started (the launcher and its node).
    unsafe {
        libc::kill(first.child.id() as i32, libc::SIGKILL);
        libc::kill(cam, libc::SIGKILL);
    }
    let _ = first.child.wait();
    std::thread::sleep(Duration::from_millis(200));
    let mut second = Launched::start(&manifest, &dir);
    second.expect_line("dead iceoryx2 nodes left by an earlier run", Duration::from_secs(30));
    let started = second.expect_line("started cam (pid ", Duration::from_secs(30));
    assert!(!started.contains(&format!("(pid {cam})")));
    while sub.try_recv().expect("drain").is_some() {}
    let frames = receive_frames(&sub, 5, Duration::from_secs(30));
    assert!(frames.len() >= 5, "the new launch streams: {frames:?}\n{}", second.seen.join("\n"));
    second.signal(libc::SIGINT);
    let (code, lines) = second.wait(Duration::from_secs(30));
    assert_eq!(code, 130, "{}", lines.join("\n"));
}

/// Bad requests reach the planner process over shared memory (no bridge to filter them):
/// a NaN goal is rejected and logged, a goal far outside the explored area is answered
/// with a "goal unreachable" event, and the same process goes on planning valid goals.
#[test]
fn the_planner_process_reports_bad_and_unreachable_goals_and_keeps_serving() {
    use messages::{ActionChunk, EpisodeEvent, EpisodeEventKind, Goal, Header, Name32, RobotPose};
    let stack = unique("g");
    let dir = std::env::temp_dir().join(&stack);
    std::fs::create_dir_all(&dir).expect("tmp");
    // A small spatial context around the origin, as a restarted planner would find it.
    let dev = models::cpu_device();
    let model = models::planner::VntPa::load(&repo().join("models/weights/vnt-pa-cpu.bpk"), &dev).expect("planner");
    let dim = model.config.d_token;
    let mut core = nodes::planner_node::PlannerCore::new(model, dev, 256);
    for (i, x) in [0.0f32, 1.0, 2.0].iter().enumerate() {
        core.add_keyframe(i as u64 + 1, [*x, 0.0, 0.0], &vec![0.05 * i as f32; 256 * dim]).expect("keyframe");
    }
    let ctx_file = dir.join("context.bin");
    core.save(&ctx_file, Some(3)).expect("save context");
    let manifest = format!(
        r#"
[stack]
name = "{stack}"
external = ["perception/embeddings", "robot/pose", "planner/goal", "controller/episodes"]

[[node]]
name = "planner"
cmd = "{VNT}"
args = ["node", "planner", "--context-file", "{}", "--restore"]
publishes = ["planner/actions", "controller/episodes"]
subscribes = ["perception/embeddings", "robot/pose", "planner/goal", "controller/episodes"]
"#,
        ctx_file.display()
    );
    let mut l = Launched::start(&manifest, &dir);
    l.expect_line("planner: restored 3 keyframes", Duration::from_secs(60));
    let ctx = transport::Context::new(&transport::Backend::Iceoryx2, &stack, "test_client").expect("ctx");
    let mut pose_pub = ctx.publisher(topics::ROBOT_POSE, Default::default()).expect("pose pub");
    let mut goal_pub = ctx.publisher(topics::GOAL, Default::default()).expect("goal pub");
    let chunks = ctx.subscriber(topics::ACTIONS).expect("chunks");
    let events = ctx.subscriber(topics::EPISODE_EVENTS).expect("events");
    std::thread::sleep(Duration::from_millis(1500)); // let the planner's subscriptions see us
    let h = |seq| Header { seq, stamp_ns: 0, frame_id: Name32::new("map") };
    pose_pub.publish(&RobotPose { header: h(1), world_from_base: messages::Pose3::planar(0.5, 0.0, 0.0, 0.0), ..Default::default() }, &[]).expect("pose");
    let send = |p: &mut transport::Publisher<Goal>, seq: u64, id: u64, xy: [f64; 2]| {
        p.publish(&Goal { header: h(seq), goal_id: id, position_m: xy }, &[]).expect("goal")
    };
    send(&mut goal_pub, 1, 1, [f64::NAN, 0.0]);
    send(&mut goal_pub, 2, 2, [30.0, 0.0]);
    send(&mut goal_pub, 3, 3, [1.5, 0.0]);
    let t0 = Instant::now();
    let (mut unreachable, mut planned) = (vec![], vec![]);
    while (unreachable.is_empty() || planned.is_empty()) && t0.elapsed() < Duration::from_secs(30) {
        while let Some(m) = events.try_recv().expect("events") {
            let e: EpisodeEvent = *m.header();
            if e.kind == EpisodeEventKind::GoalUnreachable {
                unreachable.push(e.goal_id);
            }
        }
        if let Some(m) = chunks.recv_timeout(Duration::from_millis(100)).expect("chunks") {
            let c: ActionChunk = *m.header();
            planned.push(c.goal_id);
        }
    }
    assert_eq!(unreachable, [2], "only the far goal is unreachable\n{}", l.seen.join("\n"));
    assert_eq!(planned, [3], "the NaN goal gets no plan, the valid one does\n{}", l.seen.join("\n"));
    l.signal(libc::SIGTERM);
    let (code, lines) = l.wait(Duration::from_secs(30));
    let all = lines.join("\n");
    assert_eq!(code, 130, "{all}");
    assert!(all.contains("planner/goal: goal 1 rejected"), "{all}");
    assert!(all.contains("outside the explored area"), "{all}");
    assert!(!all.contains("restarted planner") && !all.contains("planner exited"), "one planner process served it all:\n{all}");
}

/// Shared experience (paper Sec. IV-C, across robots): robot A has explored only the
/// surroundings of its start; robot B, another stack with its own iceoryx2 prefix, explores
/// the building. B's bridge forwards its keyframe embeddings over zenoh, A's bridge imports
/// them, and A's planner adds them to its context: a goal that A's planner first reported as
/// outside its explored area gets a plan.
#[test]
fn a_goal_only_another_robot_explored_becomes_reachable_through_its_shared_keyframes() {
    use messages::{ActionChunk, EpisodeEvent, EpisodeEventKind, Goal, Header, Name32, RobotPose};
    let (sa, sb) = (unique("sa"), unique("sb"));
    let dir = std::env::temp_dir().join(&sa);
    std::fs::create_dir_all(&dir).expect("tmp");
    let bags = pipeline::bags::BagSet::load(&repo().join("data/val_bags_v1.json")).expect("bags");
    let (b0, b1) = (&bags.bags[0], &bags.bags[1]);
    assert_eq!((b0.world_index, b1.world_index), (0, 0), "two explorations of one world");
    // Robot A's own context: bag 0's keyframes within 3 m of where it started.
    let dev = models::cpu_device();
    let enc = models::encoder::PatchEncoder::load(&repo().join("models/weights/encoder-patch-cnn-v1.bpk"), dev.clone()).expect("encoder");
    let cache = pipeline::cache::build_cache(&pipeline::bags::BagSet { bags: vec![b0.clone()], ..bags.clone() }, &enc, false, &|_| {}).expect("cache");
    let start = cache.index.poses[0];
    let near: Vec<usize> =
        (0..cache.index.poses.len()).filter(|&i| (cache.index.poses[i][0] - start[0]).hypot(cache.index.poses[i][1] - start[1]) < 3.0).collect();
    let model = models::planner::VntPa::load(&repo().join("models/weights/vnt-pa-cpu.bpk"), &dev).expect("planner");
    let mut core = nodes::planner_node::PlannerCore::new(model, dev, 256);
    for &i in &near {
        core.add_keyframe(i as u64 + 1, cache.index.poses[i], cache.entry(i)).expect("keyframe");
    }
    let ctx_file = dir.join("context.bin");
    core.save(&ctx_file, Some(u64::MAX - 1)).expect("save");
    // The goal: B's keyframe farthest from everything A has seen.
    let own: Vec<[f32; 3]> = near.iter().map(|&i| cache.index.poses[i]).collect();
    let dist = |q: &sim::Pose2| own.iter().map(|p| (q.x - p[0] as f64).hypot(q.y - p[1] as f64)).fold(f64::INFINITY, f64::min);
    let goal = b1.keyframes.iter().map(|&i| b1.pose(i)).max_by(|a, b| dist(a).total_cmp(&dist(b))).expect("keyframes");
    let limit = 5.0;
    assert!(dist(&goal) > limit + 1.0, "the goal must lie outside A's explored area: {:.1} m", dist(&goal));
    let (pa, pb) = (free_port(), free_port());
    // Robot B in two launches of one stack: its perception and bridge first, so that A's
    // bridge links to B's before B's exploration starts (zenoh keeps nothing for late
    // subscribers), then its camera.
    let robot_b_cam = format!(
        r#"
[stack]
name = "{sb}"
external = ["robot/action", "robot/reset"]

[[node]]
name = "cam"
cmd = "{VNT}"
args = ["node", "sim_camera", "--world", "procgen:val:0", "--bags", "data/val_bags_v1.json", "--bag", "1", "--playback-hz", "120"]
publishes = ["camera/depth", "robot/pose", "controller/episodes"]
subscribes = ["robot/action", "robot/reset"]
"#
    );
    let robot_b = format!(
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
args = ["node", "bridge", "--listen", "tcp/127.0.0.1:{pb}", "--out", "perception/embeddings", "--preview-hz", "0"]
subscribes = ["perception/embeddings"]
"#
    );
    let robot_a = format!(
        r#"
[stack]
name = "{sa}"
external = ["robot/pose", "planner/goal", "perception/embeddings", "controller/episodes"]

[[node]]
name = "planner"
cmd = "{VNT}"
args = ["node", "planner", "--context-file", "{}", "--restore", "--shared", "--max-goal-distance-m", "{limit}"]
publishes = ["planner/actions", "controller/episodes"]
subscribes = ["perception/embeddings", "perception/shared_embeddings", "robot/pose", "planner/goal", "controller/episodes"]

[[node]]
name = "bridge"
cmd = "{VNT}"
args = ["node", "bridge", "--listen", "tcp/127.0.0.1:{pa}", "--connect", "tcp/127.0.0.1:{pb}", "--import", "{sb}:perception/embeddings=perception/shared_embeddings", "--preview-hz", "0"]
publishes = ["perception/shared_embeddings"]
subscribes = ["robot/pose", "controller/episodes", "planner/actions", "planner/goal"]
"#,
        ctx_file.display()
    );
    let da = dir.join("a");
    let db = dir.join("b");
    std::fs::create_dir_all(&da).expect("tmp");
    std::fs::create_dir_all(&db).expect("tmp");
    let dbc = dir.join("bcam");
    std::fs::create_dir_all(&dbc).expect("tmp");
    let mut b = Launched::start(&robot_b, &db);
    b.expect_line("bridge: stack", Duration::from_secs(60));
    let mut a = Launched::start(&robot_a, &da);
    a.expect_line(&format!("planner: restored {} keyframes", near.len()), Duration::from_secs(60));
    a.expect_line("bridge: stack", Duration::from_secs(60));
    let ctx = transport::Context::new(&transport::Backend::Iceoryx2, &sa, "test_client").expect("ctx");
    let mut pose_pub = ctx.publisher(topics::ROBOT_POSE, Default::default()).expect("pose pub");
    let mut goal_pub = ctx.publisher(topics::GOAL, Default::default()).expect("goal pub");
    let chunks = ctx.subscriber(topics::ACTIONS).expect("chunks");
    let events = ctx.subscriber(topics::EPISODE_EVENTS).expect("events");
    std::thread::sleep(Duration::from_millis(1500));
    let h = |seq| Header { seq, stamp_ns: 0, frame_id: Name32::new("map") };
    let p0 = b0.pose(0);
    let mut ask = |seq: u64| {
        pose_pub
            .publish(&RobotPose { header: h(seq), world_from_base: messages::Pose3::planar(p0.x, p0.y, 0.0, p0.heading), ..Default::default() }, &[])
            .expect("pose");
        goal_pub.publish(&Goal { header: h(seq), goal_id: 1, position_m: [goal.x, goal.y] }, &[]).expect("goal");
    };
    // Before robot B shares anything: outside A's explored area.
    ask(1);
    let t0 = Instant::now();
    let mut unreachable = false;
    while !unreachable && t0.elapsed() < Duration::from_secs(20) {
        if let Some(m) = events.recv_timeout(Duration::from_millis(100)).expect("events") {
            let e: EpisodeEvent = *m.header();
            unreachable = e.kind == EpisodeEventKind::GoalUnreachable && e.goal_id == 1;
        }
    }
    assert!(unreachable, "A alone reports the goal unreachable\n{}", a.seen.join("\n"));
    assert!(chunks.try_recv().expect("chunks").is_none(), "and plans nothing");
    // Robot B explores; its keyframes reach A's planner over zenoh.
    let b_cam = Launched::start(&robot_b_cam, &dbc);
    let t0 = Instant::now();
    let mut seq = 1;
    let plan = loop {
        assert!(t0.elapsed() < Duration::from_secs(120), "no plan after B's exploration\nA:\n{}", a.seen.join("\n"));
        seq += 1;
        ask(seq);
        if let Some(m) = chunks.recv_timeout(Duration::from_secs(1)).expect("chunks") {
            let c: ActionChunk = *m.header();
            if c.goal_id == 1 {
                break c;
            }
        }
    };
    assert!(!plan.actions().is_empty());
    let line = a.expect_line("shared keyframes from other robots", Duration::from_secs(5));
    let n: usize = line.split("planner: ").nth(1).and_then(|s| s.split(' ').next()).and_then(|s| s.parse().ok()).expect("count");
    assert!(n >= 1, "{line}");
    drop(b_cam);
    drop(b);
    a.signal(libc::SIGTERM);
    let (code, lines) = a.wait(Duration::from_secs(30));
    assert_eq!(code, 130, "{}", lines.join("\n"));
    let last = lines.iter().rev().find(|l| l.contains("shared keyframes from other robots")).cloned().unwrap_or_default();
    eprintln!("robot A: {} own keyframes; {last}", near.len());
}

/// Overload: a publisher far faster than the logger can write (depth frames in a tight loop,
/// a 1 MB write queue) is never blocked; the logger records what it can and accounts for
/// every other message as dropped under overload or missed by sequence number.
#[test]
fn under_overload_the_logger_counts_what_it_drops_and_never_blocks_the_publisher() {
    let stack = unique("o");
    let dir = std::env::temp_dir().join(&stack);
    std::fs::create_dir_all(&dir).expect("tmp");
    let mcap = dir.join("overload.mcap");
    let manifest = format!(
        r#"
[stack]
name = "{stack}"
external = ["camera/depth"]

[[node]]
name = "log"
cmd = "{VNT}"
args = ["node", "logger", "--out", "{}", "--topic", "camera/depth", "--queue-mb", "1"]
subscribes = ["camera/depth"]
"#,
        mcap.display()
    );
    let mut l = Launched::start(&manifest, &dir);
    l.expect_line("logger: recording 1 topics", Duration::from_secs(30));
    let ctx = transport::Context::new(&transport::Backend::Iceoryx2, &stack, "flood").expect("ctx");
    let (w, h) = (272u32, 160u32);
    let mut p = ctx.publisher(topics::DEPTH, transport::PublisherOptions { max_payload: (w * h) as usize }).expect("publisher");
    std::thread::sleep(Duration::from_millis(500));
    let px = vec![2.5f32; (w * h) as usize];
    let n = 3000u64;
    let t0 = Instant::now();
    for seq in 1..=n {
        let hd = DepthFrameHeader {
            header: messages::Header { seq, stamp_ns: seq, frame_id: messages::Name32::new("camera_optical") },
            intrinsics: messages::CameraIntrinsics { width: w, height: h, fx: 95.2, fy: 95.2, cx: 136.0, cy: 80.0 },
            world_from_camera: messages::Pose3::planar(0.0, 0.0, 0.6, 0.0),
        };
        p.publish(&hd, &px).expect("publish");
    }
    let publish_s = t0.elapsed().as_secs_f64();
    std::thread::sleep(Duration::from_secs(2));
    l.signal(libc::SIGINT);
    let (code, lines) = l.wait(Duration::from_secs(60));
    assert_eq!(code, 130, "{}", lines.join("\n"));
    let report = lines.iter().find(|x| x.contains("missed by sequence number")).cloned().unwrap_or_else(|| panic!("no report:\n{}", lines.join("\n")));
    let count = |field: &str| -> u64 {
        report
            .split(field)
            .nth(1)
            .and_then(|r| r.split(';').next())
            .and_then(|r| r.split("camera/depth: ").nth(1))
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or(0)
    };
    let (missed, dropped) = (count("missed by sequence number:"), count("dropped under overload:"));
    let info = nodes::logger::info(&mcap).expect("log reads back");
    let recorded = info.channels.iter().find(|c| c.0 == "camera/depth").map_or(0, |c| c.2);
    eprintln!("published {n} depth frames in {publish_s:.2} s ({:.0}/s); recorded {recorded}, dropped {dropped}, missed {missed}", n as f64 / publish_s);
    assert!(info.finished, "the log is finalized");
    assert!(dropped + missed > 0, "a 1 MB queue cannot hold a 3,000-frame burst: {report}");
    assert!(recorded > 0, "{report}");
    // Every message is accounted for. The first frames may come before the logger's
    // subscription is connected: at most the sequence numbers before its first message.
    let first_seen = n - recorded - dropped - missed;
    assert!(first_seen < 50, "{first_seen} frames unaccounted for: {report}");
    // The publisher was not held back by the writer: it outran it by far.
    assert!(n as f64 / publish_s > 5.0 * recorded as f64 / (publish_s + 2.0), "publisher throttled: {publish_s:.2} s for {n} frames");
}
