//! The supervisor with real processes (POSIX shell scripts as nodes): restart limits, the
//! watchdog health check, and no false alarms for a healthy node.

use launch::{manifest::resolve_program, parse, supervise, Outcome};
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

struct Run {
    outcome: Outcome,
    log: Vec<(f64, String)>,
    elapsed: Duration,
}

fn run(manifest: &str) -> Run {
    let plan = parse(manifest, "test.toml", Path::new("."), &resolve_program).expect("valid manifest");
    let stop = AtomicBool::new(false);
    let t0 = Instant::now();
    let mut log = vec![];
    let outcome = supervise(&plan, &stop, &mut |l| log.push((t0.elapsed().as_secs_f64(), l.to_string()))).expect("supervise");
    Run { outcome, log, elapsed: t0.elapsed() }
}

impl Run {
    fn count(&self, pat: &str) -> usize {
        self.log.iter().filter(|(_, l)| l.contains(pat)).count()
    }
    fn at(&self, pat: &str) -> Vec<f64> {
        self.log.iter().filter(|(_, l)| l.contains(pat)).map(|(t, _)| *t).collect()
    }
}

#[test]
fn a_node_that_crashes_in_a_loop_hits_its_restart_limit_and_the_stack_stops_cleanly() {
    let r = run(r#"
[stack]
name = "sup-crash"
grace_period_s = 2.0

[[node]]
name = "steady"
cmd = "sh"
args = ["-c", "exec sleep 30"]

[[node]]
name = "crasher"
cmd = "sh"
args = ["-c", "exit 3"]
max_restarts = 2
backoff_s = 0.05
"#);
    assert_eq!(r.outcome, Outcome::Failed("crasher".into()), "{:?}", r.log);
    assert_eq!(r.outcome.exit_code(), 1);
    assert_eq!(r.count("restarted crasher"), 2, "{:?}", r.log);
    assert_eq!(r.count("crasher exited: exit code 3"), 3);
    assert_eq!(r.count("crasher exceeded 2 restarts"), 1);
    // The healthy node is stopped by SIGTERM, not left behind or killed after the grace.
    assert_eq!(r.count("steady stopped: signal 15"), 1, "{:?}", r.log);
    assert!(r.elapsed < Duration::from_secs(5), "{:?}", r.elapsed);
}

#[test]
fn a_hung_node_is_detected_by_its_watchdog_killed_and_restarted() {
    // Alive for ~0.5 s, then hung (a sleep that never touches the watchdog file).
    let r = run(r#"
[stack]
name = "sup-hang"
grace_period_s = 1.0

[[node]]
name = "worker"
cmd = "sh"
args = ["-c", "for i in 1 2 3 4 5; do touch \"$VNT_WATCHDOG_FILE\"; sleep 0.1; done; exec sleep 100"]
watchdog_s = 0.5
max_restarts = 1
backoff_s = 0.05
"#);
    assert_eq!(r.outcome, Outcome::Failed("worker".into()), "{:?}", r.log);
    let hung = r.at("worker is hung: no sign of life for");
    assert_eq!(hung.len(), 2, "{:?}", r.log);
    assert_eq!(r.count("restarted worker"), 1);
    assert_eq!(r.count("worker exited: signal 9"), 2);
    // Each run touches for ~0.5 s, then the 0.5 s watchdog expires: detection ~1.0 s after
    // each start (0.05 s poll), allow scheduling slack.
    let starts: Vec<f64> = std::iter::once(0.0).chain(r.at("restarted worker")).collect();
    for (s, h) in starts.iter().zip(&hung) {
        let dt = h - s;
        assert!((0.9..2.0).contains(&dt), "hang detected {dt:.2} s after start: {:?}", r.log);
    }
}

#[test]
fn a_node_that_never_shows_life_fails_its_startup_allowance() {
    let r = run(r#"
[stack]
name = "sup-mute"
watchdog_s = 0.2

[[node]]
name = "mute"
cmd = "sh"
args = ["-c", "exec sleep 100"]
startup_s = 0.6
restart = "never"
"#);
    assert_eq!(r.outcome, Outcome::AllExited, "{:?}", r.log);
    let t = r.at("mute is hung: no sign of life");
    assert_eq!(t.len(), 1, "{:?}", r.log);
    assert!(r.log.iter().any(|(_, l)| l.contains("after start (startup allowance 0.6 s)")), "{:?}", r.log);
    assert!((0.6..1.5).contains(&t[0]), "{:?}", r.log);
}

#[test]
fn a_healthy_node_is_never_taken_for_hung() {
    let r = run(r#"
[stack]
name = "sup-ok"
watchdog_s = 0.3
grace_period_s = 1.0

[[node]]
name = "ticker"
cmd = "sh"
args = ["-c", "while true; do touch \"$VNT_WATCHDOG_FILE\"; sleep 0.05; done"]

[[node]]
name = "finisher"
cmd = "sh"
args = ["-c", "touch \"$VNT_WATCHDOG_FILE\"; sleep 1.5"]
startup_s = 3.0
watchdog_s = 0
on_exit = "shutdown"
"#);
    assert_eq!(r.outcome, Outcome::Completed("finisher".into()), "{:?}", r.log);
    assert_eq!(r.count("hung"), 0, "{:?}", r.log);
    assert_eq!(r.count("ticker stopped"), 1, "{:?}", r.log);
}

#[test]
fn watchdog_fields_are_checked() {
    let bad = "[stack]\nname = \"s\"\n\n[[node]]\nname = \"n\"\ncmd = \"sh\"\nwatchdog_s = -1.0\n";
    let e = parse(bad, "bad.toml", Path::new("."), &resolve_program).expect_err("negative watchdog");
    assert!(e.to_string().contains("bad.toml") && e.to_string().contains("watchdog_s"), "{e}");
}

#[test]
fn a_node_that_writes_invalid_utf8_keeps_running() {
    // Before: the forwarding thread stopped at the first invalid byte and the node died of
    // SIGPIPE at its next write (exit "signal 13").
    let r = run(r#"
[stack]
name = "sup-bytes"
grace_period_s = 1.0

[[node]]
name = "binary"
cmd = "sh"
args = ["-c", "printf 'bad \\377 byte\\n'; printf 'no newline \\376'; echo; sleep 0.3; echo after; echo more >&2; sleep 0.3; exit 7"]
max_restarts = 0
"#);
    assert_eq!(r.count("binary exited: exit code 7"), 1, "{:?}", r.log);
    assert_eq!(r.count("signal 13"), 0, "{:?}", r.log);
}

#[test]
fn the_watchdog_times_changes_on_its_own_clock_not_the_files_times() {
    // The node's touches set its file's time an hour back, then a day ahead: what a step of
    // the wall clock does to file times. Read as times, the first looks 3,600 s stale and
    // the second lies in the future; as changes, the node is alive.
    let r = run(r#"
[stack]
name = "sup-clock"
watchdog_s = 0.5
grace_period_s = 1.0

[[node]]
name = "stepped"
cmd = "sh"
args = ["-c", "i=0; while [ $i -lt 25 ]; do touch -d '1 hour ago' \"$VNT_WATCHDOG_FILE\"; sleep 0.05; touch -d 'tomorrow' \"$VNT_WATCHDOG_FILE\"; sleep 0.05; i=$((i+1)); done"]
on_exit = "shutdown"
max_restarts = 0
"#);
    assert_eq!(r.outcome, Outcome::Completed("stepped".into()), "{:?}", r.log);
    assert_eq!(r.count("hung"), 0, "{:?}", r.log);
    assert!(r.elapsed >= Duration::from_secs(2), "the node ran its 2.5 s: {:?}", r.elapsed);
}

#[test]
fn a_non_critical_node_beyond_its_budget_is_left_down_and_the_stack_runs_on() {
    let r = run(r#"
[stack]
name = "sup-noncrit"
grace_period_s = 1.0

[[node]]
name = "flaky"
cmd = "sh"
args = ["-c", "exit 1"]
critical = false
max_restarts = 2
backoff_s = 0.05

[[node]]
name = "robot"
cmd = "sh"
args = ["-c", "sleep 1.5"]
on_exit = "shutdown"
"#);
    assert_eq!(r.outcome, Outcome::Completed("robot".into()), "{:?}", r.log);
    assert_eq!(r.count("flaky exited: exit code 1"), 3, "{:?}", r.log);
    assert_eq!(r.count("flaky exceeded 2 restarts within 60 s; flaky is not critical: left down, the stack keeps running"), 1, "{:?}", r.log);
    let left_down = r.at("left down")[0];
    assert!(left_down < 1.0, "the budget ran out while the robot was still running: {:?}", r.log);
}

#[test]
fn a_permanent_exit_code_is_not_retried() {
    let r = run(r#"
[stack]
name = "sup-perm"
grace_period_s = 1.0

[[node]]
name = "steady"
cmd = "sh"
args = ["-c", "exec sleep 30"]

[[node]]
name = "misconfigured"
cmd = "sh"
args = ["-c", "echo 'weights file not found' >&2; exit 78"]
max_restarts = 5
backoff_s = 0.05
"#);
    assert_eq!(r.outcome, Outcome::Failed("misconfigured".into()), "{:?}", r.log);
    assert_eq!(r.count("restarted misconfigured"), 0, "{:?}", r.log);
    assert_eq!(r.count("misconfigured failed permanently (exit code 78"), 1, "{:?}", r.log);
    assert!(r.elapsed < Duration::from_secs(3), "{:?}", r.elapsed);
}

#[test]
fn the_restart_budget_forgives_restarts_older_than_its_window() {
    // A crash every ~0.35 s, 2 restarts allowed per 0.3 s: never more than one recent.
    let r = run(r#"
[stack]
name = "sup-window"
grace_period_s = 1.0

[[node]]
name = "occasional"
cmd = "sh"
args = ["-c", "sleep 0.3; exit 3"]
max_restarts = 2
restart_window_s = 0.3
backoff_s = 0.05

[[node]]
name = "robot"
cmd = "sh"
args = ["-c", "sleep 2.5"]
on_exit = "shutdown"
"#);
    assert_eq!(r.outcome, Outcome::Completed("robot".into()), "{:?}", r.log);
    assert!(r.count("restarted occasional") >= 4, "{:?}", r.log);
    assert_eq!(r.count("exceeded"), 0, "{:?}", r.log);
}

#[test]
fn a_second_launch_of_a_running_stack_is_refused_and_names_the_holder() {
    let plan = parse(
        "[stack]\nname = \"sup-lock\"\ngrace_period_s = 1.0\n\n[[node]]\nname = \"steady\"\ncmd = \"sh\"\nargs = [\"-c\", \"exec sleep 30\"]\n",
        "lock.toml",
        Path::new("."),
        &resolve_program,
    )
    .expect("plan");
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let (p1, s1) = (plan.nodes.clone(), stop.clone());
    let first = std::thread::spawn(move || {
        let plan = launch::Plan { stack: "sup-lock".into(), grace_period_s: 1.0, nodes: p1, run_dir: None, source: "lock.toml".into(), edits: vec![] };
        supervise(&plan, &s1, &mut |_| {}).map_err(|e| e.to_string())
    });
    let t0 = Instant::now();
    let refused = loop {
        std::thread::sleep(Duration::from_millis(50));
        match supervise(&plan, &AtomicBool::new(true), &mut |_| {}) {
            Err(e) => break e.to_string(),
            Ok(_) => assert!(t0.elapsed() < Duration::from_secs(10), "the first launch never took the lock"),
        }
    };
    assert!(
        refused.contains("node \"steady\" of stack \"sup-lock\" is already running") && refused.contains(&format!("launcher pid {}", std::process::id())),
        "{refused}"
    );
    assert!(refused.contains("lock.toml"), "the holder's manifest is named: {refused}");
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    assert_eq!(first.join().expect("first launch").expect("first launch ran"), Outcome::Stopped);
    // Released with the first launch: the stack can be launched again.
    assert_eq!(supervise(&plan, &AtomicBool::new(true), &mut |_| {}).expect("relaunch"), Outcome::Stopped);
    // and a stopped stack leaves no lock file behind.
    assert!(!launch::lock::path_of("sup-lock", "steady").exists());
}

fn alive(pid: i32) -> bool {
    // A zombie (exited, not yet reaped by whoever adopted it) is not alive.
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| s.rsplit(')').next().is_some_and(|r| !r.trim_start().starts_with('Z')))
}

#[test]
fn a_node_that_fails_to_start_stops_those_started_before_it() {
    let dir = std::env::temp_dir().join(format!("vnt-spawnfail-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let not_executable = dir.join("node.sh");
    std::fs::write(&not_executable, "#!/bin/sh\nexit 0\n").expect("script");
    let pid_file = dir.join("first.pid");
    let manifest = format!(
        "[stack]\nname = \"sup-spawnfail\"\ngrace_period_s = 1.0\n\n[[node]]\nname = \"first\"\ncmd = \"sh\"\nargs = [\"-c\", \"echo $$ > {}; exec sleep 30\"]\n\n[[node]]\nname = \"broken\"\ncmd = \"{}\"\nafter = [\"first\"]\n",
        pid_file.display(),
        not_executable.display()
    );
    let plan = parse(&manifest, "spawnfail.toml", &dir, &resolve_program).expect("plan");
    let mut log = vec![];
    let e = supervise(&plan, &AtomicBool::new(false), &mut |l| log.push(l.to_string())).expect_err("the second node cannot start");
    assert!(e.to_string().contains("node broken") && e.to_string().contains("node.sh"), "{e}");
    assert!(log.iter().any(|l| l.starts_with("first stopped")), "{log:?}");
    // The first node wrote its pid before the second failed (it was started first and the
    // shell writes at once), or it never ran at all.
    if let Some(pid) = std::fs::read_to_string(&pid_file).ok().and_then(|s| s.trim().parse::<i32>().ok()) {
        assert!(!alive(pid), "the first node (pid {pid}) outlived the failed launch");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_panic_in_the_launcher_stops_every_node_it_started() {
    // A panic anywhere in the supervisor's loop (here in its log sink, at the first restart)
    // unwinds through the running stack, which stops its nodes on the way out: the one that
    // ignores SIGTERM after the grace period. The lock goes with it.
    let dir = std::env::temp_dir().join(format!("vnt-panic-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let d = dir.display();
    let manifest = format!(
        "[stack]\nname = \"sup-panic\"\ngrace_period_s = 0.5\n\n[[node]]\nname = \"plain\"\ncmd = \"sh\"\nargs = [\"-c\", \"echo $$ > {d}/plain.pid; exec sleep 60\"]\n\n\
         [[node]]\nname = \"stubborn\"\ncmd = \"sh\"\nargs = [\"-c\", \"trap '' TERM; echo $$ > {d}/stubborn.pid; while :; do sleep 0.1; done\"]\n\n\
         [[node]]\nname = \"blip\"\ncmd = \"sh\"\nargs = [\"-c\", \"sleep 0.5; exit 3\"]\nafter = [\"plain\", \"stubborn\"]\n"
    );
    let plan = parse(&manifest, "panic.toml", &dir, &resolve_program).expect("plan");
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        supervise(&plan, &AtomicBool::new(false), &mut |l| {
            if l.starts_with("blip exited") {
                panic!("a launcher bug");
            }
        })
    }));
    assert!(r.is_err(), "the log sink panicked");
    let pids: Vec<i32> =
        ["plain", "stubborn"].iter().map(|n| std::fs::read_to_string(dir.join(format!("{n}.pid"))).expect("pid").trim().parse().expect("pid")).collect();
    assert!(pids.iter().all(|&p| !alive(p)), "nodes outlived the launcher's panic: {pids:?}");
    assert!(!launch::lock::path_of("sup-panic", "plain").exists(), "the lock went with the stack");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn nodes_run_at_their_manifests_priority_and_bad_values_are_refused() {
    let dir = std::env::temp_dir().join(format!("vnt-prio-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    // Fields 19 and 41 of /proc/self/stat: the nice value and the policy (5: SCHED_IDLE).
    let node = |name: &str, extra: &str| {
        let out = dir.join(name);
        format!(
            "[[node]]\nname = \"{name}\"\ncmd = \"sh\"\nargs = [\"-c\", \"cut -d' ' -f19,41 /proc/self/stat > {}\"]\nrestart = \"never\"\n{extra}\n",
            out.display()
        )
    };
    let r =
        run(&format!("[stack]\nname = \"sup-prio\"\ngrace_period_s = 1.0\n\n{}{}", node("plain", ""), node("background", "nice = 7\nscheduling = \"idle\"")));
    let read = |name: &str| std::fs::read_to_string(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e} ({:?})", r.log));
    assert_eq!(read("plain").trim(), "0 0");
    assert_eq!(read("background").trim(), "7 5");
    let _ = std::fs::remove_dir_all(&dir);
    for (field, why) in
        [("nice = -5", "nice"), ("nice = 20", "nice"), ("scheduling = \"realtime\"", "bad.toml:7: unknown variant `realtime`, expected `normal` or `idle`")]
    {
        let bad = format!("[stack]\nname = \"s\"\n\n[[node]]\nname = \"n\"\ncmd = \"sh\"\n{field}\n");
        let e = parse(&bad, "bad.toml", Path::new("."), &resolve_program).expect_err(field);
        assert!(e.to_string().contains("bad.toml") && e.to_string().contains(why), "{field}: {e}");
    }
}
