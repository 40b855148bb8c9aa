//! `launch`: starts a stack from a manifest and supervises it.
//!
//! Every node is its own process (in its own process group, so a terminal's Ctrl-C reaches
//! only the launcher, which then shuts the stack down in order). Children are always reaped;
//! before a restart the shared-memory resources of dead iceoryx2 nodes are removed so the
//! new process can reconnect. Shutdown: SIGTERM in reverse start order, wait up to the grace
//! period, then SIGKILL.
//!
//! Health checks: a node with a watchdog (`watchdog_s` in the manifest) gets a file to
//! touch (`transport::watchdog`, done by its main loop); one that stops touching it for
//! longer than its period is hung, and is killed with SIGKILL and handled as a failed exit.
//!
//! Node output: every line a node writes is forwarded to the launcher's own stdout or
//! stderr, prefixed with the node's name, and on an iceoryx2 stack also published on `log`
//! (`messages::LogLine`, from the launcher's own iceoryx2 node `launcher`), where a logger
//! records it as `foxglove.Log`.
//!
//! Exit codes of `vnt launch`: 0 when a `on_exit = "shutdown"` node finished cleanly, 130
//! when stopped by SIGINT/SIGTERM, 1 when a node failed beyond its restart budget.

pub mod manifest;

pub use manifest::{load, parse, ManifestError, OnExit, Plan, PlannedNode, Restart};

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// A shutdown node finished cleanly.
    Completed(String),
    /// SIGINT / SIGTERM.
    Stopped,
    /// A node failed beyond its restart budget.
    Failed(String),
    /// Every node exited and none is to be restarted.
    AllExited,
}

impl Outcome {
    pub fn exit_code(&self) -> i32 {
        match self {
            Outcome::Completed(_) | Outcome::AllExited => 0,
            Outcome::Stopped => 130,
            Outcome::Failed(_) => 1,
        }
    }
}

struct Running {
    spec: PlannedNode,
    child: Option<Child>,
    restarts: u32,
    restart_at: Option<Instant>,
    /// The watchdog file and when the current process was started.
    watchdog: Option<(PathBuf, Instant)>,
}

/// Why a running node is considered hung, if it is.
fn hung(n: &Running) -> Option<String> {
    n.child.as_ref()?;
    let ((period, startup), (file, started)) = (n.spec.watchdog?, n.watchdog.as_ref()?);
    let age = std::fs::metadata(file).and_then(|m| m.modified()).ok().and_then(|t| t.elapsed().ok());
    let since_start = started.elapsed().as_secs_f64();
    match age {
        // Not touched yet since the spawn (its mtime predates it): still starting.
        Some(a) if a.as_secs_f64() >= since_start => {
            (since_start > startup).then(|| format!("no sign of life {since_start:.1} s after start (startup allowance {startup} s)"))
        }
        Some(a) => (a.as_secs_f64() > period).then(|| format!("no sign of life for {:.1} s (watchdog {period} s)", a.as_secs_f64())),
        None => Some(format!("its watchdog file {} is gone", file.display())),
    }
}

/// A line of node output on its way to the `log` topic: node, from stderr, text.
type Line = (String, bool, String);

/// Publishes node output on the stack's `log` topic from a thread of its own (iceoryx2
/// ports stay on the thread that made them); lines are dropped when the topic cannot be
/// joined, never held back from the terminal.
struct LogPublisher {
    tx: std::sync::mpsc::Sender<Line>,
    done: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl LogPublisher {
    fn start(plan: &Plan) -> Self {
        let (tx, rx) = std::sync::mpsc::channel::<Line>();
        let done = Arc::new(AtomicBool::new(false));
        let iceoryx2 = plan.nodes.iter().any(|n| n.env.iter().any(|(k, v)| k == "VNT_TRANSPORT" && v == "iceoryx2"));
        let (stack, d) = (plan.stack.clone(), done.clone());
        let thread = std::thread::Builder::new()
            .name("log-publisher".into())
            .spawn(move || {
                let mut publisher = iceoryx2
                    .then(|| transport::Context::new(&transport::Backend::Iceoryx2, &stack, "launcher").ok())
                    .flatten()
                    .and_then(|ctx| Some((ctx.publisher(messages::topics::LOG, transport::PublisherOptions::default()).ok()?, ctx)));
                let mut seq = 0u64;
                while !d.load(Ordering::Acquire) {
                    let Ok((node, is_err, line)) = rx.recv_timeout(Duration::from_millis(100)) else { continue };
                    let Some((p, _ctx)) = publisher.as_mut() else { continue };
                    seq += 1;
                    let stamp_ns = transport::Clock::Wall.now_ns();
                    let header = messages::Header { seq, stamp_ns, frame_id: messages::Name32::default() };
                    let _ = p.publish(&messages::LogLine::new(header, &node, level_of(is_err, &line), &line), &[]);
                }
            })
            .ok();
        Self { tx, done, thread }
    }

    fn stop(mut self) {
        self.done.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A line's severity from its words: nodes print errors and warnings as plain text.
fn level_of(is_err: bool, line: &str) -> u8 {
    let l = line.to_ascii_lowercase();
    if is_err && (l.starts_with("error") || l.contains("panicked") || l.contains(" error")) {
        messages::LOG_ERROR
    } else if l.contains("warn") {
        messages::LOG_WARNING
    } else {
        messages::LOG_INFO
    }
}

/// `restarts`: how many times this node was restarted before (0 on the first start); the
/// node sees it as `VNT_RESTART` and can resume instead of starting over.
fn spawn(spec: &PlannedNode, watchdog_file: Option<&Path>, restarts: u32, lines: &std::sync::mpsc::Sender<Line>) -> std::io::Result<Child> {
    use std::os::unix::process::CommandExt;
    let mut cmd = Command::new(&spec.program);
    cmd.args(&spec.args)
        .envs(spec.env.iter().cloned())
        .env("VNT_RESTART", restarts.to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0);
    if let (Some(f), Some((period, _))) = (watchdog_file, spec.watchdog) {
        // Created before the spawn, so its mtime marks "not yet alive".
        std::fs::write(f, b"")?;
        cmd.env(transport::watchdog::ENV_FILE, f).env(transport::watchdog::ENV_PERIOD, period.to_string());
    }
    let mut child = cmd.spawn()?;
    // Prefix every line with the node's name.
    for (pipe, is_err) in [
        (child.stdout.take().map(|p| Box::new(p) as Box<dyn std::io::Read + Send>), false),
        (child.stderr.take().map(|p| Box::new(p) as Box<dyn std::io::Read + Send>), true),
    ] {
        if let Some(p) = pipe {
            let name = spec.name.clone();
            let lines = lines.clone();
            std::thread::spawn(move || {
                // Bytes, not UTF-8 lines, and write errors ignored: the pipe must be drained
                // whatever the node writes or wherever our output goes, or the node dies of
                // SIGPIPE at its next write.
                use std::io::Write;
                let mut r = BufReader::new(p);
                let mut buf = Vec::new();
                while matches!(r.read_until(b'\n', &mut buf), Ok(n) if n > 0) {
                    let text = String::from_utf8_lossy(&buf);
                    let line = text.trim_end_matches(['\n', '\r']);
                    let _ = match is_err {
                        true => writeln!(std::io::stderr().lock(), "[{name}] {line}"),
                        false => writeln!(std::io::stdout().lock(), "[{name}] {line}"),
                    };
                    let _ = lines.send((name.clone(), is_err, line.to_string()));
                    buf.clear();
                }
            });
        }
    }
    Ok(child)
}

/// Signals the node's whole process group (each node leads its own), so that helpers a
/// node started (a shell's children) do not outlive it.
fn signal(child: &Child, sig: i32) {
    // SAFETY: kill(2) on the process group our own child leads; no memory is touched.
    unsafe {
        libc::kill(-(child.id() as i32), sig);
    }
}

fn describe(s: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (s.code(), s.signal()) {
        (Some(c), _) => format!("exit code {c}"),
        (None, Some(sig)) => format!("signal {sig}"),
        _ => "unknown status".into(),
    }
}

/// Installs the SIGINT/SIGTERM handler; the flag turns true on the first signal.
pub fn termination_flag() -> Result<Arc<AtomicBool>, ctrlc::Error> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    ctrlc::set_handler(move || f.store(true, Ordering::SeqCst))?;
    Ok(flag)
}

/// Runs the plan until it completes, fails, or `stop` turns true.
pub fn supervise(plan: &Plan, stop: &AtomicBool, log: &mut dyn FnMut(&str)) -> std::io::Result<Outcome> {
    // A run that crashed as a whole leaves its nodes' shared memory behind.
    if let Ok(n @ 1..) = transport::cleanup_dead_nodes(&plan.stack) {
        log(&format!("cleaned {n} dead iceoryx2 nodes left by an earlier run of stack {}", plan.stack));
    }
    let wd_dir = std::env::temp_dir().join(format!("vnt-watchdog-{}-{}", plan.stack, std::process::id()));
    if plan.nodes.iter().any(|n| n.watchdog.is_some()) {
        std::fs::create_dir_all(&wd_dir).map_err(|e| std::io::Error::new(e.kind(), format!("watchdog directory {}: {e}", wd_dir.display())))?;
    }
    let wd_file = |spec: &PlannedNode| spec.watchdog.map(|_| wd_dir.join(&spec.name));
    let lines = LogPublisher::start(plan);
    let mut nodes: Vec<Running> = vec![];
    for spec in &plan.nodes {
        let f = wd_file(spec);
        let child = spawn(spec, f.as_deref(), 0, &lines.tx)
            .map_err(|e| std::io::Error::new(e.kind(), format!("node {}: starting {}: {e}", spec.name, spec.program.display())))?;
        log(&format!("started {} (pid {})", spec.name, child.id()));
        nodes.push(Running { spec: spec.clone(), child: Some(child), restarts: 0, restart_at: None, watchdog: f.map(|f| (f, Instant::now())) });
    }
    let outcome = run_loop(plan, &mut nodes, stop, log, &wd_file, &lines.tx);
    let down = shutdown(&mut nodes, Duration::from_secs_f64(plan.grace_period_s.max(0.0)), log);
    lines.stop();
    down?;
    let _ = transport::cleanup_dead_nodes(&plan.stack);
    let _ = std::fs::remove_dir_all(&wd_dir);
    outcome
}

fn run_loop(
    plan: &Plan,
    nodes: &mut [Running],
    stop: &AtomicBool,
    log: &mut dyn FnMut(&str),
    wd_file: &dyn Fn(&PlannedNode) -> Option<PathBuf>,
    lines: &std::sync::mpsc::Sender<Line>,
) -> std::io::Result<Outcome> {
    let outcome = loop {
        if stop.load(Ordering::SeqCst) {
            break Outcome::Stopped;
        }
        let mut decided = None;
        for n in nodes.iter_mut() {
            if let (Some(why), Some(c)) = (hung(n), n.child.as_mut()) {
                log(&format!("{} is hung: {why}; killing it", n.spec.name));
                signal(c, libc::SIGKILL);
                c.wait()?;
            }
            if let Some(c) = n.child.as_mut() {
                if let Some(status) = c.try_wait()? {
                    n.child = None;
                    log(&format!("{} exited: {}", n.spec.name, describe(&status)));
                    if status.success() && n.spec.on_exit == OnExit::Shutdown {
                        decided = Some(Outcome::Completed(n.spec.name.clone()));
                        break;
                    }
                    let again = match n.spec.restart {
                        Restart::Never => false,
                        Restart::OnFailure => !status.success(),
                        Restart::Always => true,
                    };
                    if again {
                        if n.restarts >= n.spec.max_restarts {
                            log(&format!("{} exceeded {} restarts", n.spec.name, n.spec.max_restarts));
                            decided = Some(Outcome::Failed(n.spec.name.clone()));
                            break;
                        }
                        let delay = (n.spec.backoff_s * 2f64.powi(n.restarts as i32)).min(10.0);
                        n.restart_at = Some(Instant::now() + Duration::from_secs_f64(delay));
                        log(&format!("restarting {} in {delay:.1} s ({}/{})", n.spec.name, n.restarts + 1, n.spec.max_restarts));
                    }
                }
            } else if let Some(t) = n.restart_at {
                if Instant::now() >= t {
                    // The dead process's shared memory would block the new one's services.
                    let cleaned = transport::cleanup_dead_nodes(&plan.stack).unwrap_or(0);
                    let f = wd_file(&n.spec);
                    let child = spawn(&n.spec, f.as_deref(), n.restarts + 1, lines)?;
                    n.watchdog = f.map(|f| (f, Instant::now()));
                    n.restarts += 1;
                    n.restart_at = None;
                    log(&format!("restarted {} (pid {}, cleaned {cleaned} dead iceoryx2 nodes)", n.spec.name, child.id()));
                    n.child = Some(child);
                }
            }
        }
        if let Some(o) = decided {
            break o;
        }
        if nodes.iter().all(|n| n.child.is_none() && n.restart_at.is_none()) {
            break Outcome::AllExited;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    Ok(outcome)
}

fn shutdown(nodes: &mut [Running], grace: Duration, log: &mut dyn FnMut(&str)) -> std::io::Result<()> {
    for n in nodes.iter().rev() {
        if let Some(c) = &n.child {
            signal(c, libc::SIGTERM);
        }
    }
    let t0 = Instant::now();
    loop {
        let mut alive = 0;
        for n in nodes.iter_mut() {
            if let Some(c) = n.child.as_mut() {
                match c.try_wait()? {
                    Some(s) => {
                        log(&format!("{} stopped: {}", n.spec.name, describe(&s)));
                        n.child = None;
                    }
                    None => alive += 1,
                }
            }
        }
        if alive == 0 {
            return Ok(());
        }
        if t0.elapsed() >= grace {
            for n in nodes.iter_mut() {
                if let Some(mut c) = n.child.take() {
                    log(&format!("{} ignored SIGTERM for {:.1} s: killing it", n.spec.name, grace.as_secs_f64()));
                    signal(&c, libc::SIGKILL);
                    c.wait()?;
                }
            }
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}
