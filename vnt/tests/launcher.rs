//! `vnt launch` as a process that dies: its stack must not outlive it, and a node's
//! permanent errors must say so in their exit code.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const VNT: &str = env!("CARGO_BIN_EXE_vnt");

mod support;
use support::stack_with_camera;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn alive(pid: i32) -> bool {
    // A zombie (exited, not yet reaped by whoever adopted it) is not alive.
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| s.rsplit(')').next().is_some_and(|r| !r.trim_start().starts_with('Z')))
}

fn read_pid(p: &Path, timeout: Duration) -> i32 {
    let t0 = Instant::now();
    loop {
        if let Some(pid) = std::fs::read_to_string(p).ok().and_then(|s| s.trim().parse().ok()) {
            return pid;
        }
        assert!(t0.elapsed() < timeout, "{} never written", p.display());
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// SIGKILL of the launcher: every node goes, the one that ignores SIGTERM and the helper a
/// node started included, and the stack can be launched again at once.
#[test]
fn a_sigkilled_launcher_leaves_no_process_of_its_stack_behind() {
    let stack = format!("orphan{}", std::process::id());
    let dir = support::fresh_dir(&stack);
    let d = dir.display();
    let manifest = format!(
        r#"
[stack]
name = "{stack}"
grace_period_s = 1.0

[[node]]
name = "plain"
cmd = "sh"
args = ["-c", "echo $$ > {d}/plain.pid; exec sleep 60"]

[[node]]
name = "stubborn"
cmd = "sh"
args = ["-c", "trap '' TERM; echo $$ > {d}/stubborn.pid; while :; do sleep 0.1; done"]

[[node]]
name = "parent"
cmd = "sh"
args = ["-c", "sleep 60 & echo $! > {d}/helper.pid; echo $$ > {d}/parent.pid; wait"]
"#
    );
    let path = dir.join("stack.toml");
    std::fs::write(&path, manifest).expect("manifest");
    let mut launcher = Command::new(VNT).arg("launch").arg(&path).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().expect("vnt launch");
    let pids: Vec<(&str, i32)> =
        ["plain", "stubborn", "parent", "helper"].iter().map(|n| (*n, read_pid(&dir.join(format!("{n}.pid")), Duration::from_secs(20)))).collect();
    assert!(pids.iter().all(|(_, p)| alive(*p)), "{pids:?}");
    launcher.kill().expect("SIGKILL the launcher");
    let _ = launcher.wait();
    let t0 = Instant::now();
    while pids.iter().any(|(_, p)| alive(*p)) && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let left: Vec<_> = pids.iter().filter(|(_, p)| alive(*p)).collect();
    assert!(left.is_empty(), "still running {:.1} s after the launcher's SIGKILL: {left:?}", t0.elapsed().as_secs_f64());
    eprintln!("all 4 processes gone {:.2} s after SIGKILL of the launcher (grace 1 s, one node ignores SIGTERM)", t0.elapsed().as_secs_f64());
    // The lock went with the last holder: the same stack starts again.
    for f in ["plain", "stubborn", "parent", "helper"] {
        let _ = std::fs::remove_file(dir.join(format!("{f}.pid")));
    }
    let again = Command::new(VNT).arg("launch").arg(&path).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().expect("vnt launch");
    let pid = read_pid(&dir.join("plain.pid"), Duration::from_secs(20));
    assert!(alive(pid));
    // SAFETY: kill(2) on the launcher this test started.
    unsafe { libc::kill(again.id() as i32, libc::SIGINT) };
    let out = again.wait_with_output().expect("wait");
    assert_eq!(out.status.code(), Some(130), "{}", String::from_utf8_lossy(&out.stderr));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A second launch beside a running one is refused with the holder's pid and manifest, and
/// leaves the first run's files alone.
#[test]
fn a_second_launch_beside_a_running_stack_is_refused() {
    let stack = format!("twice{}", std::process::id());
    let dir = support::fresh_dir(&stack);
    let manifest = format!(
        "[stack]\nname = \"{stack}\"\ngrace_period_s = 1.0\nrun_dir = \"{}/runs\"\n\n[[node]]\nname = \"writer\"\ncmd = \"sh\"\nargs = [\"-c\", \"echo first > ${{run_dir}}/out.txt; exec sleep 60\"]\n",
        dir.display()
    );
    let path = dir.join("stack.toml");
    std::fs::write(&path, manifest).expect("manifest");
    let mut first = Command::new(VNT).arg("launch").arg(&path).stdout(Stdio::null()).stderr(Stdio::null()).spawn().expect("vnt launch");
    let latest = dir.join("runs/latest/out.txt");
    let t0 = Instant::now();
    while !latest.exists() {
        assert!(t0.elapsed() < Duration::from_secs(20), "the first run never wrote");
        std::thread::sleep(Duration::from_millis(50));
    }
    let second = Command::new(VNT).arg("launch").arg(&path).output().expect("vnt launch");
    let err = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(1), "{err}");
    assert!(err.contains("is already running") && err.contains(&format!("launcher pid {}", first.id())) && err.contains("stack.toml"), "{err}");
    assert_eq!(std::fs::read_dir(dir.join("runs")).expect("runs").count(), 2, "the refused launch made no run directory (one run + latest)");
    let shm = || -> Vec<String> {
        std::fs::read_dir("/dev/shm")
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(&format!("vnt_{stack}_")) && n.ends_with(".global_mgmt"))
            .collect()
    };
    assert!(!shm().is_empty(), "the running stack has its iceoryx2 management file");
    // SAFETY: kill(2) on the launcher this test started.
    unsafe { libc::kill(first.id() as i32, libc::SIGINT) };
    let _ = first.wait();
    assert_eq!(std::fs::read_to_string(&latest).expect("first run's file"), "first\n");
    assert_eq!(shm(), Vec::<String>::new(), "a stopped stack leaves nothing in /dev/shm");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A node whose weights file is missing exits with the permanent code (78), which the
/// launcher does not retry; bad arguments exit with 2 (clap).
#[test]
fn a_node_that_cannot_ever_start_says_so_in_its_exit_code() {
    let out = Command::new(VNT)
        .current_dir(repo())
        .args(["node", "planner", "--stack", &format!("perm{}", std::process::id()), "--weights", "/nonexistent/weights.bpk"])
        .output()
        .expect("vnt node planner");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(78), "{err}");
    assert!(err.contains("/nonexistent/weights") && err.contains("permanent"), "{err}");
    let out = Command::new(VNT).args(["node", "planner", "--no-such-flag"]).output().expect("vnt node planner");
    assert_eq!(out.status.code(), Some(2));
}

/// The wall clock stepped 6 s forward and then an hour back, as every process of the stack
/// sees it: `tests/support/clockstep.c`, preloaded into the launcher and so into its nodes,
/// offsets their CLOCK_REALTIME and leaves the monotonic clock and sleeps alone, as a real
/// step does. The watchdog times its nodes on the monotonic clock, so no healthy node is
/// taken for hung, and the camera publishes throughout (its stamps show the step).
#[test]
fn a_stepped_wall_clock_takes_no_healthy_node_for_hung() {
    let stack = format!("clockstep{}", std::process::id());
    let dir = support::fresh_dir(&stack);
    let manifest = stack_with_camera(&stack, "procgen:val:0", 20, "watchdog_s = 1.0\ngrace_period_s = 1.0")
        + &format!(
            r#"
[[node]]
name = "kf"
cmd = "{VNT}"
args = ["node", "keyframe_filter"]
publishes = ["perception/keyframes", "controller/episodes"]
subscribes = ["camera/depth", "controller/episodes"]
"#
        );
    let path = dir.join("stack.toml");
    std::fs::write(&path, manifest).expect("manifest");
    let shim = dir.join("clockstep.so");
    let cc = Command::new("cc")
        .args(["-shared", "-fPIC", "-O2", "-o"])
        .arg(&shim)
        .arg(repo().join("vnt/tests/support/clockstep.c"))
        .arg("-ldl")
        .output()
        .expect("cc (the C compiler Rust links with)");
    assert!(cc.status.success(), "building the clock-step shim: {}", String::from_utf8_lossy(&cc.stderr));
    let offset = dir.join("offset_s");
    std::fs::write(&offset, "0\n").expect("offset");
    let mut launcher = Command::new(VNT)
        .arg("launch")
        .arg(&path)
        .current_dir(repo())
        .env("LD_PRELOAD", &shim)
        .env("VNT_CLOCK_OFFSET_FILE", &offset)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("vnt launch");
    let err = launcher.stderr.take().expect("stderr");
    let log = std::thread::spawn(move || std::io::read_to_string(err).unwrap_or_default());
    // How far the camera's wall clock is from this process's, from one pose it stamps.
    let skew_s = || {
        let out =
            Command::new(VNT).args(["topic", "echo", "robot/pose", "--stack", &stack, "--count", "1", "--timeout", "30"]).output().expect("vnt topic echo");
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).expect("clock").as_secs_f64();
        let text = String::from_utf8_lossy(&out.stdout);
        let v: serde_json::Value =
            text.lines().find_map(|l| serde_json::from_str(l).ok()).unwrap_or_else(|| panic!("no pose: {text} {}", String::from_utf8_lossy(&out.stderr)));
        v["header"]["stamp_ns"].as_u64().expect("stamp") as f64 * 1e-9 - now
    };
    let before = skew_s();
    std::fs::write(&offset, "6\n").expect("step forward");
    std::thread::sleep(Duration::from_secs(4));
    let ahead = skew_s();
    std::fs::write(&offset, "-3600\n").expect("step back");
    std::thread::sleep(Duration::from_secs(4));
    let back = skew_s();
    std::thread::sleep(Duration::from_secs(3));
    // SAFETY: kill(2) on the launcher this test spawned.
    unsafe { libc::kill(launcher.id() as i32, libc::SIGINT) };
    let _ = launcher.wait();
    let log = log.join().unwrap_or_default();
    assert!(
        before.abs() < 1.0 && (ahead - 6.0).abs() < 1.0 && (back + 3600.0).abs() < 1.0,
        "the stack's clock did not step as set: {before:.2} / {ahead:.2} / {back:.2} s\n{log}"
    );
    for bad in ["hung", "restarting", "exited"] {
        assert!(!log.lines().any(|l| l.contains(bad) && !l.contains("stopped")), "a healthy node {bad} after a clock step:\n{log}");
    }
    eprintln!("wall clock stepped +6 s then -3,600 s under a 1 s watchdog (camera stamps {before:+.2} / {ahead:+.2} / {back:+.2} s from the real clock): no node taken for hung");
    let _ = std::fs::remove_dir_all(&dir);
}
