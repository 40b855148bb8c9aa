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
    let e = parse(bad, "bad.toml", Path::new("."), &resolve_program).err().expect("negative watchdog");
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
