//! `launch`: starts a stack from a manifest and supervises it.
//!
//! Every node is its own process (in its own process group, so a terminal's Ctrl-C reaches
//! only the launcher, which then shuts the stack down in order). Children are always reaped;
//! before a restart the shared-memory resources of dead iceoryx2 nodes are removed so the
//! new process can reconnect. Shutdown: SIGTERM in reverse start order, wait up to the grace
//! period, then SIGKILL.
//!
//! Health checks: a node with a watchdog (`watchdog_s` in the manifest) gets a file to
//! touch (`transport::watchdog`, done by its main loop); one whose file does not change for
//! longer than its period, timed on the launcher's monotonic clock, is hung, and is killed
//! with SIGKILL and handled as a failed exit.
//!
//! Restarts: `max_restarts` within `restart_window_s`, with a doubling backoff; exit codes in
//! `permanent_exit_codes` are never retried. A critical node given up on stops the stack; a
//! non-critical one is left down and the rest keeps running.
//!
//! No orphans: a stack holds a lock (`lock`), so a second launch of it is refused; the
//! sentinel (`sentinel`) stops the nodes if the launcher dies, and nodes also get SIGTERM
//! from the kernel when it does (`PR_SET_PDEATHSIG`). Each launch writes into its own
//! directory (`rundir`).
//!
//! Node output: every line a node writes is forwarded to the launcher's own stdout or
//! stderr, prefixed with the node's name, and on an iceoryx2 stack also published on `log`
//! (`messages::LogLine`, from the launcher's own iceoryx2 node `launcher`), where a logger
//! records it as `foxglove.Log`.
//!
//! Exit codes of `vnt launch`: 0 when a `on_exit = "shutdown"` node finished cleanly, 130
//! when stopped by SIGINT/SIGTERM, 1 when a critical node failed beyond its restart budget
//! or permanently.

pub mod lock;
pub mod manifest;
pub mod rundir;
mod sentinel;

pub use manifest::{load, parse, ManifestError, OnExit, Plan, PlanEditError, PlannedNode, Restart, Scheduling, EXIT_PERMANENT};
pub use rundir::RunDir;
use sentinel::Sentinel;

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
    /// Restarts since launch (the node's `VNT_RESTART`).
    restarts: u32,
    /// When the recent ones happened, for the budget over `restart_window_s`.
    recent: std::collections::VecDeque<Instant>,
    restart_at: Option<Instant>,
    watchdog: Option<Watch>,
}

/// A node's watchdog file, seen from the launcher. Liveness is timed on the launcher's
/// monotonic clock: the file only says *that* the node did something (its contents, size or
/// times changed since the last look), never *when*, so a step of the wall clock cannot make
/// a healthy node look hung or a hung one alive.
struct Watch {
    /// Open from creation: a file deleted under the stack (a /tmp cleaner) is still read.
    file: std::fs::File,
    started: Instant,
    last: Option<Signature>,
    alive_at: Option<Instant>,
}

/// What changes when a node kicks its watchdog: `transport::watchdog` writes a counter, a
/// shell script's `touch` sets the times.
type Signature = (i64, i64, i64, i64, u64, [u8; 8]);

impl Watch {
    fn new(path: &Path) -> std::io::Result<Self> {
        // Created before the spawn; its state now is "not yet alive".
        let file = std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(true).open(path)?;
        let mut w = Self { file, started: Instant::now(), last: None, alive_at: None };
        w.last = w.signature();
        Ok(w)
    }

    fn signature(&self) -> Option<Signature> {
        use std::os::unix::fs::{FileExt, MetadataExt};
        let m = self.file.metadata().ok()?;
        let mut head = [0u8; 8];
        let _ = self.file.read_at(&mut head, 0);
        Some((m.mtime(), m.mtime_nsec(), m.ctime(), m.ctime_nsec(), m.len(), head))
    }

    /// Looks at the file; why the node is hung, if it is.
    fn check(&mut self, period: f64, startup: f64) -> Option<String> {
        let now = self.signature();
        if now != self.last {
            self.last = now;
            self.alive_at = Some(Instant::now());
        }
        match self.alive_at {
            None => {
                let since_start = self.started.elapsed().as_secs_f64();
                (since_start > startup).then(|| format!("no sign of life {since_start:.1} s after start (startup allowance {startup} s)"))
            }
            Some(t) => (t.elapsed().as_secs_f64() > period).then(|| format!("no sign of life for {:.1} s (watchdog {period} s)", t.elapsed().as_secs_f64())),
        }
    }
}

/// Why a running node is considered hung, if it is.
fn hung(n: &mut Running) -> Option<String> {
    n.child.as_ref()?;
    let (period, startup) = n.spec.watchdog?;
    n.watchdog.as_mut()?.check(period, startup)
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
fn spawn(
    spec: &PlannedNode,
    watchdog_file: Option<&Path>,
    restarts: u32,
    lines: &std::sync::mpsc::Sender<Line>,
) -> Result<(Child, Option<Watch>), LaunchError> {
    let failed = |source| LaunchError::Spawn { node: spec.name.clone(), program: spec.program.display().to_string(), source };
    use std::os::unix::process::CommandExt;
    let mut cmd = Command::new(&spec.program);
    cmd.args(&spec.args)
        .envs(spec.env.iter().cloned())
        .env("VNT_RESTART", restarts.to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0);
    let launcher = std::process::id() as libc::pid_t;
    let (nice, idle) = (spec.nice, spec.scheduling == manifest::Scheduling::Idle);
    // SAFETY: prctl, getppid, setpriority and sched_setscheduler are async-signal-safe; nothing else runs in the child.
    unsafe {
        cmd.pre_exec(move || {
            // Before exec, so every thread the node starts inherits it.
            if nice != 0 && libc::setpriority(libc::PRIO_PROCESS, 0, nice) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            let p = libc::sched_param { sched_priority: 0 };
            if idle && libc::sched_setscheduler(0, libc::SCHED_IDLE, &p) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The node gets SIGTERM when the launcher's thread that started it dies, even
            // if the sentinel is killed with it; if the launcher is already gone, stop here.
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong, 0, 0, 0);
            if libc::getppid() != launcher {
                libc::_exit(1);
            }
            Ok(())
        });
    }
    let mut watch = None;
    if let (Some(f), Some((period, _))) = (watchdog_file, spec.watchdog) {
        watch = Some(Watch::new(f).map_err(failed)?);
        cmd.env(transport::watchdog::ENV_FILE, f).env(transport::watchdog::ENV_PERIOD, period.to_string());
    }
    let mut child = cmd.spawn().map_err(failed)?;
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
    Ok((child, watch))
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

/// Why a launch could not run.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error(transparent)]
    Locked(#[from] lock::LockError),
    #[error(transparent)]
    RunDir(#[from] rundir::RunDirError),
    #[error("node {node}: starting {program}: {source}")]
    Spawn { node: String, program: String, source: std::io::Error },
    #[error("{what}: {source}")]
    Io { what: String, source: std::io::Error },
}

fn io_err(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> LaunchError {
    let what = what.into();
    move |source| LaunchError::Io { what, source }
}

/// The running nodes. Dropped without [`Stack::shutdown`] (a panic in the launcher), it
/// still stops every node.
struct Stack {
    nodes: Vec<Running>,
    grace: Duration,
    sentinel: Sentinel,
}

impl Drop for Stack {
    fn drop(&mut self) {
        let _ = self.shutdown(&mut |_| {});
    }
}

impl Stack {
    fn reaped(&self, c: &Child) {
        self.sentinel.forget(c.id());
    }

    /// SIGTERM in reverse start order, then SIGKILL to what is left after the grace period.
    fn shutdown(&mut self, log: &mut dyn FnMut(&str)) -> std::io::Result<()> {
        for n in self.nodes.iter().rev() {
            if let Some(c) = &n.child {
                signal(c, libc::SIGTERM);
            }
        }
        let t0 = Instant::now();
        loop {
            let mut alive = 0;
            for i in 0..self.nodes.len() {
                let Some(c) = self.nodes[i].child.as_mut() else { continue };
                match c.try_wait()? {
                    Some(s) => {
                        log(&format!("{} stopped: {}", self.nodes[i].spec.name, describe(&s)));
                        if let Some(c) = self.nodes[i].child.take() {
                            self.reaped(&c);
                        }
                    }
                    None => alive += 1,
                }
            }
            if alive == 0 {
                return Ok(());
            }
            if t0.elapsed() >= self.grace {
                for i in 0..self.nodes.len() {
                    if let Some(mut c) = self.nodes[i].child.take() {
                        log(&format!("{} ignored SIGTERM for {:.1} s: killing it", self.nodes[i].spec.name, self.grace.as_secs_f64()));
                        signal(&c, libc::SIGKILL);
                        c.wait()?;
                        self.reaped(&c);
                    }
                }
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// Runs the plan until it completes, fails, or `stop` turns true. Takes the stack's lock
/// first (a second launch of a running stack is refused, naming the holder), makes the
/// run's directory, and on every way out (an error, a panic, a SIGKILL of the launcher
/// through the sentinel) stops the nodes it started.
pub fn supervise(plan: &Plan, stop: &AtomicBool, log: &mut dyn FnMut(&str)) -> Result<Outcome, LaunchError> {
    let names: Vec<&str> = plan.nodes.iter().map(|n| n.name.as_str()).collect();
    let lock = lock::StackLock::acquire(&plan.stack, &names, &format!("manifest {}", plan.source))?;
    // A run that crashed as a whole leaves its nodes' shared memory behind.
    if let Ok(n @ 1..) = transport::cleanup_dead_nodes(&plan.stack) {
        log(&format!("cleaned {n} dead iceoryx2 nodes left by an earlier run of stack {}", plan.stack));
    }
    let specs: Vec<PlannedNode> = match &plan.run_dir {
        Some(r) => {
            let dir = r.create()?;
            log(&format!("run directory {}", dir.display()));
            plan.nodes.iter().map(|n| n.in_run_dir(&dir)).collect()
        }
        None => plan.nodes.clone(),
    };
    let wd_dir = std::env::temp_dir().join(format!("vnt-watchdog-{}-{}", plan.stack, std::process::id()));
    if specs.iter().any(|n| n.watchdog.is_some()) {
        std::fs::create_dir_all(&wd_dir).map_err(io_err(format!("watchdog directory {}", wd_dir.display())))?;
    }
    let wd_file = |spec: &PlannedNode| spec.watchdog.map(|_| wd_dir.join(&spec.name));
    let grace = Duration::from_secs_f64(plan.grace_period_s.clamp(0.0, 3600.0));
    let sentinel = Sentinel::start(grace, &lock.raw_fds()).map_err(io_err("starting the sentinel process"))?;
    let lines = LogPublisher::start(plan);
    let mut stack = Stack { nodes: vec![], grace, sentinel };
    let outcome = start_all(&specs, &mut stack, log, &wd_file, &lines.tx).and_then(|()| run_loop(plan, &mut stack, stop, log, &wd_file, &lines.tx));
    let down = stack.shutdown(log);
    drop(stack);
    lines.stop();
    down.map_err(io_err("stopping the stack"))?;
    let _ = transport::cleanup_dead_nodes(&plan.stack);
    let _ = transport::remove_stack_leftovers(&plan.stack);
    let _ = std::fs::remove_dir_all(&wd_dir);
    drop(lock);
    outcome
}

fn start_all(
    specs: &[PlannedNode],
    stack: &mut Stack,
    log: &mut dyn FnMut(&str),
    wd_file: &dyn Fn(&PlannedNode) -> Option<PathBuf>,
    lines: &std::sync::mpsc::Sender<Line>,
) -> Result<(), LaunchError> {
    for spec in specs {
        let f = wd_file(spec);
        let (child, watchdog) = spawn(spec, f.as_deref(), 0, lines).inspect_err(|e| log(&format!("{e}; stopping the stack")))?;
        stack.sentinel.register(child.id());
        log(&format!("started {} (pid {})", spec.name, child.id()));
        stack.nodes.push(Running { spec: spec.clone(), child: Some(child), restarts: 0, recent: Default::default(), restart_at: None, watchdog });
    }
    Ok(())
}

/// What to do with a node that exited and is due a restart by its policy.
enum Verdict {
    Restart(f64),
    GiveUp(String),
}

fn verdict(n: &mut Running, status: &ExitStatus) -> Verdict {
    if let Some(c) = status.code().filter(|c| n.spec.permanent_exit_codes.contains(c)) {
        return Verdict::GiveUp(format!("{} failed permanently (exit code {c}: a restart would fail the same way)", n.spec.name));
    }
    let window = Duration::from_secs_f64(n.spec.restart_window_s);
    while n.recent.front().is_some_and(|t| t.elapsed() > window) {
        n.recent.pop_front();
    }
    if n.recent.len() as u32 >= n.spec.max_restarts {
        return Verdict::GiveUp(format!("{} exceeded {} restarts within {} s", n.spec.name, n.spec.max_restarts, n.spec.restart_window_s));
    }
    Verdict::Restart((n.spec.backoff_s * 2f64.powi(n.recent.len() as i32)).min(10.0))
}

fn run_loop(
    plan: &Plan,
    stack: &mut Stack,
    stop: &AtomicBool,
    log: &mut dyn FnMut(&str),
    wd_file: &dyn Fn(&PlannedNode) -> Option<PathBuf>,
    lines: &std::sync::mpsc::Sender<Line>,
) -> Result<Outcome, LaunchError> {
    let io = |what: &str| io_err(what.to_string());
    let outcome = loop {
        if stop.load(Ordering::SeqCst) {
            break Outcome::Stopped;
        }
        let mut decided = None;
        for i in 0..stack.nodes.len() {
            let n = &mut stack.nodes[i];
            if let Some(why) = hung(n) {
                if let Some(c) = n.child.as_mut() {
                    log(&format!("{} is hung: {why}; killing it", n.spec.name));
                    signal(c, libc::SIGKILL);
                    c.wait().map_err(io("reaping a hung node"))?;
                }
            }
            let n = &mut stack.nodes[i];
            if let Some(c) = n.child.as_mut() {
                let Some(status) = c.try_wait().map_err(io("waiting for a node"))? else { continue };
                if let Some(c) = n.child.take() {
                    stack.sentinel.forget(c.id());
                }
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
                if !again {
                    continue;
                }
                match verdict(n, &status) {
                    Verdict::Restart(delay) => {
                        n.restart_at = Some(Instant::now() + Duration::from_secs_f64(delay));
                        log(&format!(
                            "restarting {} in {delay:.1} s ({}/{} within {} s)",
                            n.spec.name,
                            n.recent.len() + 1,
                            n.spec.max_restarts,
                            n.spec.restart_window_s
                        ));
                    }
                    Verdict::GiveUp(why) if n.spec.critical => {
                        log(&why);
                        decided = Some(Outcome::Failed(n.spec.name.clone()));
                        break;
                    }
                    Verdict::GiveUp(why) => {
                        log(&format!("{why}; {} is not critical: left down, the stack keeps running", n.spec.name));
                    }
                }
            } else if n.restart_at.is_some_and(|t| Instant::now() >= t) {
                // The dead process's shared memory would block the new one's services.
                let cleaned = transport::cleanup_dead_nodes(&plan.stack).unwrap_or(0);
                let f = wd_file(&n.spec);
                let (child, watchdog) = spawn(&n.spec, f.as_deref(), n.restarts + 1, lines)?;
                stack.sentinel.register(child.id());
                let n = &mut stack.nodes[i];
                n.watchdog = watchdog;
                n.restarts += 1;
                n.recent.push_back(Instant::now());
                n.restart_at = None;
                log(&format!("restarted {} (pid {}, cleaned {cleaned} dead iceoryx2 nodes)", n.spec.name, child.id()));
                n.child = Some(child);
            }
        }
        if let Some(o) = decided {
            break o;
        }
        let up = |n: &Running| n.child.is_some() || n.restart_at.is_some();
        if !stack.nodes.iter().any(up) {
            break Outcome::AllExited;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    Ok(outcome)
}
