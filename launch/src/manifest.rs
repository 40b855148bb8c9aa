//! The stack manifest (TOML), parsed strictly and checked as a graph before anything starts.

use serde::Deserialize;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use toml::Spanned;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub stack: StackSection,
    #[serde(rename = "node", default)]
    pub nodes: Vec<NodeSpec>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StackSection {
    /// Scopes iceoryx2 resources and zenoh keys: two stacks never see each other.
    pub name: Spanned<String>,
    #[serde(default = "default_transport")]
    pub transport: Spanned<String>,
    /// Seconds between SIGTERM and SIGKILL at shutdown.
    #[serde(default = "default_grace")]
    pub grace_period_s: f64,
    /// Topics fed from outside the manifest (a bridge, a user's tool): subscriptions to them
    /// are not dangling.
    #[serde(default)]
    pub external: Vec<Spanned<String>>,
    /// Default watchdog period for every node (see `NodeSpec::watchdog_s`); 0 = none.
    #[serde(default)]
    pub watchdog_s: f64,
    /// Each launch makes a new directory under this one (`launch::rundir`), named
    /// `${run_dir}` in the nodes' arguments and environment.
    pub run_dir: Option<Spanned<String>>,
    /// `wall` or `sim`: every node's clock (`VNT_CLOCK`); on `sim` the simulator's stamps are
    /// the stack's time.
    pub clock: Option<Spanned<String>>,
}

fn default_transport() -> Spanned<String> {
    Spanned::new(0..0, "iceoryx2".to_string())
}
fn default_grace() -> f64 {
    5.0
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    Never,
    OnFailure,
    Always,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum OnExit {
    /// Apply the restart policy.
    Restart,
    /// A clean exit of this node stops the whole stack (a controller that finished its
    /// episodes); a failed exit still follows the restart policy.
    Shutdown,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeSpec {
    pub name: Spanned<String>,
    /// A binary name (looked up next to `vnt`, then on PATH) or a path relative to the
    /// manifest's directory.
    pub cmd: Spanned<String>,
    #[serde(default)]
    pub args: Vec<String>,
    #[serde(default)]
    pub env: BTreeMap<String, String>,
    /// Topics as `NAME` (a standard topic) or `NAME:TYPE`.
    #[serde(default)]
    pub publishes: Vec<Spanned<String>>,
    #[serde(default)]
    pub subscribes: Vec<Spanned<String>>,
    /// `FROM = "TO"`: the node's topic FROM is called TO in this stack.
    #[serde(default)]
    pub remap: BTreeMap<String, String>,
    /// Nodes started before this one.
    #[serde(default)]
    pub after: Vec<Spanned<String>>,
    #[serde(default = "default_restart")]
    pub restart: Restart,
    #[serde(default = "default_max_restarts")]
    pub max_restarts: u32,
    /// First restart delay; it doubles with every restart (at most 10 s).
    #[serde(default = "default_backoff")]
    pub backoff_s: f64,
    #[serde(default = "default_on_exit")]
    pub on_exit: OnExit,
    /// Transport for this node (default: the stack's).
    pub transport: Option<Spanned<String>>,
    /// Health check: a node that shows no sign of life (`transport::watchdog`) for this many
    /// seconds is hung; it is killed and the restart policy applies. 0 = no watchdog.
    /// Default: the stack's `watchdog_s`.
    pub watchdog_s: Option<f64>,
    /// Time allowed before the first sign of life (loading weights, replaying a bag).
    #[serde(default = "default_startup")]
    pub startup_s: f64,
    /// A critical node that fails beyond its restart budget stops the stack; any other is
    /// reported and left down while the rest keeps running (a logger, a bridge).
    #[serde(default = "default_critical")]
    pub critical: bool,
    /// `max_restarts` counts the restarts within this many seconds; older ones are forgiven.
    #[serde(default = "default_restart_window")]
    pub restart_window_s: f64,
    /// Exit codes that mean a restart would fail the same way (bad arguments, a missing
    /// weights file): the node is not restarted. Default: 2 (usage) and 78 (configuration).
    #[serde(default = "default_permanent")]
    pub permanent_exit_codes: Vec<i32>,
    /// CPU priority, as `nice(1)` takes it: 0 (the default) to 19 (yields to every other
    /// node). For nodes off the sensor-to-action path (a logger, a bridge), so that on a
    /// busy machine they wait for a core instead of the control loop.
    #[serde(default)]
    pub nice: i32,
    /// `idle`: the node runs only on a core nothing else wants (Linux `SCHED_IDLE`), and any
    /// other node that wakes takes the core from it at once; `nice` cannot promise that.
    #[serde(default)]
    pub scheduling: Scheduling,
}

/// A node's CPU scheduling policy; neither needs privileges.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scheduling {
    /// The kernel's default (`SCHED_OTHER`), weighted by `nice`.
    #[default]
    Normal,
    /// `SCHED_IDLE`.
    Idle,
}

fn default_critical() -> bool {
    true
}
fn default_restart_window() -> f64 {
    60.0
}
fn default_permanent() -> Vec<i32> {
    vec![2, EXIT_PERMANENT]
}

pub use transport::watchdog::EXIT_PERMANENT;

fn default_restart() -> Restart {
    Restart::OnFailure
}
fn default_max_restarts() -> u32 {
    5
}
fn default_backoff() -> f64 {
    0.5
}
fn default_startup() -> f64 {
    30.0
}
fn default_on_exit() -> OnExit {
    OnExit::Restart
}

#[derive(Debug, thiserror::Error, PartialEq)]
#[error("{file}:{line}: {msg}")]
pub struct ManifestError {
    pub file: String,
    pub line: usize,
    pub msg: String,
}

/// A node ready to start.
#[derive(Debug, Clone)]
pub struct PlannedNode {
    pub name: String,
    pub program: PathBuf,
    pub args: Vec<String>,
    pub env: Vec<(String, String)>,
    pub restart: Restart,
    pub max_restarts: u32,
    pub backoff_s: f64,
    pub on_exit: OnExit,
    /// `Some((period_s, startup_s))` when the node has a watchdog.
    pub watchdog: Option<(f64, f64)>,
    pub critical: bool,
    pub restart_window_s: f64,
    pub permanent_exit_codes: Vec<i32>,
    pub nice: i32,
    pub scheduling: Scheduling,
}

impl PlannedNode {
    /// The node with `${run_dir}` expanded in its arguments and environment, and
    /// `VNT_RUN_DIR` set.
    pub fn in_run_dir(&self, dir: &Path) -> PlannedNode {
        let mut n = self.clone();
        n.args = n.args.iter().map(|a| crate::rundir::expand(a, dir)).collect();
        n.env = n.env.into_iter().map(|(k, v)| if k == "VNT_MANIFEST" { (k, v) } else { (k, crate::rundir::expand(&v, dir)) }).collect();
        n.env.push(("VNT_RUN_DIR".into(), dir.display().to_string()));
        n
    }
}

/// A checked manifest: nodes in start order.
#[derive(Debug)]
pub struct Plan {
    pub stack: String,
    pub grace_period_s: f64,
    pub nodes: Vec<PlannedNode>,
    /// Where this launch writes (`stack.run_dir`, or `vnt launch --run-dir`).
    pub run_dir: Option<crate::rundir::RunDir>,
    /// The manifest's name, for the stack lock's "who holds it".
    pub source: String,
    /// Edits made to the plan after its manifest was read ([`Plan::set_arg`]), one per line;
    /// every node gets them as `VNT_PLAN_EDITS`, so a log records the stack that ran.
    pub edits: Vec<String>,
}

/// An edit of a checked plan that does not fit it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PlanEditError {
    #[error("{source_name}: no node {node:?}")]
    NoNode { source_name: String, node: String },
    #[error("{source_name}: node {node} has no argument {flag}{}", key.as_ref().map(|k| format!(" {k}=...")).unwrap_or_default())]
    NoArg { source_name: String, node: String, flag: String, key: Option<String> },
    #[error("stack name {name:?}: use 1-32 characters from [A-Za-z0-9_-]")]
    StackName { name: String },
}

impl Plan {
    /// Sets the value after `flag` in node `node`'s arguments (every occurrence): a plan
    /// adjusted as a value, with the manifest's checks already passed.
    pub fn set_arg(&mut self, node: &str, flag: &str, value: impl Into<String>) -> Result<(), PlanEditError> {
        self.edit_arg(node, flag, None, value.into())
    }

    /// Sets `KEY=VALUE` after the `flag` whose value starts with `key=` (a repeated flag
    /// such as `--digest planner=FILE`).
    pub fn set_keyed_arg(&mut self, node: &str, flag: &str, key: &str, value: impl Into<String>) -> Result<(), PlanEditError> {
        self.edit_arg(node, flag, Some(key), value.into())
    }

    fn edit_arg(&mut self, node: &str, flag: &str, key: Option<&str>, value: String) -> Result<(), PlanEditError> {
        let source_name = self.source.clone();
        let n = self.nodes.iter_mut().find(|n| n.name == node).ok_or_else(|| PlanEditError::NoNode { source_name: source_name.clone(), node: node.into() })?;
        let mut found = false;
        for i in 1..n.args.len() {
            if n.args[i - 1] != flag {
                continue;
            }
            match key {
                None => n.args[i] = value.clone(),
                Some(k) if n.args[i].split_once('=').is_some_and(|(have, _)| have == k) => n.args[i] = format!("{k}={value}"),
                Some(_) => continue,
            }
            found = true;
        }
        if !found {
            return Err(PlanEditError::NoArg { source_name, node: node.into(), flag: flag.into(), key: key.map(String::from) });
        }
        let shown = key.map_or(value.clone(), |k| format!("{k}={value}"));
        self.record_edit(format!("{node}: {flag} {shown}"));
        Ok(())
    }

    /// Removes `flag` and the value after it from node `node`'s arguments (every occurrence).
    pub fn remove_arg(&mut self, node: &str, flag: &str) -> Result<(), PlanEditError> {
        let source_name = self.source.clone();
        let n = self.nodes.iter_mut().find(|n| n.name == node).ok_or_else(|| PlanEditError::NoNode { source_name: source_name.clone(), node: node.into() })?;
        let before = n.args.len();
        let mut kept = Vec::with_capacity(before);
        let mut args = std::mem::take(&mut n.args).into_iter();
        while let Some(a) = args.next() {
            if a == flag {
                args.next();
            } else {
                kept.push(a);
            }
        }
        n.args = kept;
        if n.args.len() == before {
            return Err(PlanEditError::NoArg { source_name, node: node.into(), flag: flag.into(), key: None });
        }
        self.record_edit(format!("{node}: without {flag}"));
        Ok(())
    }

    /// Appends `args` to node `node`'s arguments.
    pub fn push_args(&mut self, node: &str, args: &[&str]) -> Result<(), PlanEditError> {
        let source_name = self.source.clone();
        let n = self.nodes.iter_mut().find(|n| n.name == node).ok_or_else(|| PlanEditError::NoNode { source_name, node: node.into() })?;
        n.args.extend(args.iter().map(|a| a.to_string()));
        self.record_edit(format!("{node}: + {}", args.join(" ")));
        Ok(())
    }

    /// Runs the plan as stack `name` (every node's `VNT_STACK`).
    pub fn rename_stack(&mut self, name: &str) -> Result<(), PlanEditError> {
        transport::validate_stack_name(name).map_err(|_| PlanEditError::StackName { name: name.into() })?;
        self.stack = name.to_string();
        for n in &mut self.nodes {
            set_env(&mut n.env, "VNT_STACK", name);
        }
        self.record_edit(format!("stack.name = {name}"));
        Ok(())
    }

    fn record_edit(&mut self, edit: String) {
        self.edits.push(edit);
        let all = self.edits.join("\n");
        for n in &mut self.nodes {
            set_env(&mut n.env, "VNT_PLAN_EDITS", &all);
        }
    }
}

fn set_env(env: &mut Vec<(String, String)>, key: &str, value: &str) {
    match env.iter_mut().find(|(k, _)| k == key) {
        Some(kv) => kv.1 = value.to_string(),
        None => env.push((key.to_string(), value.to_string())),
    }
}

/// Where `key = ` first appears in `text` (for a line number on a value serde read).
fn find_key(text: &str, key: &str) -> std::ops::Range<usize> {
    let at = text.find(&format!("{key} =")).or_else(|| text.find(key)).unwrap_or(0);
    at..at
}

struct Ctx<'a> {
    file: String,
    text: &'a str,
}

impl Ctx<'_> {
    fn line_of(&self, span: std::ops::Range<usize>) -> usize {
        self.text[..span.start.min(self.text.len())].matches('\n').count() + 1
    }
    fn err<T>(&self, s: &Spanned<T>, msg: String) -> ManifestError {
        ManifestError { file: self.file.clone(), line: self.line_of(s.span()), msg }
    }
}

fn valid_stack_name(s: &str) -> bool {
    transport::validate_stack_name(s).is_ok()
}

/// Looks a binary up: a path relative to the manifest directory, or next to the running
/// executable, or on PATH.
pub fn resolve_program(cmd: &str, manifest_dir: &Path) -> Option<PathBuf> {
    if cmd.contains('/') {
        let p = manifest_dir.join(cmd);
        return p.is_file().then_some(p);
    }
    let mut dirs = vec![];
    if let Some(d) = std::env::current_exe().ok().and_then(|e| e.parent().map(|p| p.to_path_buf())) {
        dirs.push(d);
    }
    if let Some(path) = std::env::var_os("PATH") {
        dirs.extend(std::env::split_paths(&path));
    }
    dirs.into_iter().map(|d| d.join(cmd)).find(|p| p.is_file())
}

/// Parses and checks a manifest.
pub fn load(path: &Path) -> Result<Plan, ManifestError> {
    let text = std::fs::read_to_string(path).map_err(|e| ManifestError { file: path.display().to_string(), line: 0, msg: format!("cannot read: {e}") })?;
    parse(&text, &path.display().to_string(), path.parent().unwrap_or(Path::new(".")), &resolve_program)
}

/// Parses and checks manifest `text` (named `file` in errors); `resolve` finds binaries.
pub fn parse(text: &str, file: &str, dir: &Path, resolve: &dyn Fn(&str, &Path) -> Option<PathBuf>) -> Result<Plan, ManifestError> {
    let cx = Ctx { file: file.to_string(), text };
    let m: Manifest = toml::from_str(text).map_err(|e| {
        let line = e.span().map(|s| cx.line_of(s)).unwrap_or(0);
        ManifestError { file: file.to_string(), line, msg: e.message().to_string() }
    })?;
    let stack = m.stack.name.get_ref().clone();
    if !valid_stack_name(&stack) {
        return Err(cx.err(&m.stack.name, format!("field `stack.name`: {stack:?}: use 1-32 characters from [A-Za-z0-9_-]")));
    }
    let check_transport = |t: &Spanned<String>, field: &str| -> Result<(), ManifestError> {
        match t.get_ref().as_str() {
            "iceoryx2" | "zenoh" => Ok(()),
            other => Err(cx.err(t, format!("field `{field}`: transport {other:?}: expected iceoryx2 or zenoh"))),
        }
    };
    check_transport(&m.stack.transport, "stack.transport")?;
    if let Some(c) = &m.stack.clock {
        if transport::Clock::from_name(c.get_ref()).is_none() {
            return Err(cx.err(c, format!("field `stack.clock`: {:?}: expected wall or sim", c.get_ref())));
        }
    }
    // Finite and bounded: it becomes a Duration, and a stack must stop in reasonable time.
    if !(m.stack.grace_period_s.is_finite() && (0.0..=3600.0).contains(&m.stack.grace_period_s)) {
        return Err(ManifestError {
            file: file.to_string(),
            line: cx.line_of(find_key(text, "grace_period_s")),
            msg: format!("field `stack.grace_period_s`: {} is not a number of seconds in [0, 3600]", m.stack.grace_period_s),
        });
    }
    if m.nodes.is_empty() {
        return Err(ManifestError { file: file.to_string(), line: 0, msg: "no [[node]]".into() });
    }
    let mut seen: HashMap<String, usize> = HashMap::new();
    for (i, n) in m.nodes.iter().enumerate() {
        if let Some(&j) = seen.get(n.name.get_ref()) {
            return Err(cx.err(&n.name, format!("node {:?} is defined twice (first on line {})", n.name.get_ref(), cx.line_of(m.nodes[j].name.span()))));
        }
        if n.name.get_ref().is_empty() || !n.name.get_ref().chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
            return Err(cx.err(&n.name, format!("field `name`: {:?}: use [A-Za-z0-9_-]", n.name.get_ref())));
        }
        seen.insert(n.name.get_ref().clone(), i);
        if let Some(t) = &n.transport {
            check_transport(t, "transport")?;
        }
        if !(n.backoff_s.is_finite() && n.backoff_s >= 0.0) {
            return Err(cx.err(&n.name, format!("node {:?}: field `backoff_s` must be >= 0", n.name.get_ref())));
        }
        if !(n.restart_window_s.is_finite() && n.restart_window_s > 0.0) {
            return Err(cx.err(&n.name, format!("node {:?}: field `restart_window_s` must be a number of seconds > 0", n.name.get_ref())));
        }
        if !(0..=19).contains(&n.nice) {
            return Err(
                cx.err(&n.name, format!("node {:?}: field `nice` is 0-19 (a node can only be given a lower priority), got {}", n.name.get_ref(), n.nice))
            );
        }
        if n.permanent_exit_codes.iter().any(|&c| !(1..=255).contains(&c)) {
            return Err(cx.err(&n.name, format!("node {:?}: field `permanent_exit_codes`: exit codes are 1-255", n.name.get_ref())));
        }
        let uses_run_dir = n.args.iter().chain(n.env.values()).any(|a| a.contains(crate::rundir::PLACEHOLDER));
        if uses_run_dir && m.stack.run_dir.is_none() {
            return Err(cx.err(&n.name, format!("node {:?} uses {} but `stack.run_dir` is not set", n.name.get_ref(), crate::rundir::PLACEHOLDER)));
        }
        for (v, field) in [(n.watchdog_s.unwrap_or(m.stack.watchdog_s), "watchdog_s"), (n.startup_s, "startup_s")] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(cx.err(&n.name, format!("node {:?}: field `{field}` must be a number of seconds >= 0, got {v}", n.name.get_ref())));
            }
        }
    }
    // The topic graph: every topic has one type; every subscription has a publisher.
    let mut types: HashMap<String, (String, usize)> = HashMap::new();
    let mut published: HashSet<String> = HashSet::new();
    let external: HashSet<String> = m.stack.external.iter().map(|t| t.get_ref().split(':').next().unwrap_or_default().to_string()).collect();
    for n in &m.nodes {
        for (list, field) in [(&n.publishes, "publishes"), (&n.subscribes, "subscribes")] {
            for t in list {
                let (name, decl) = match t.get_ref().split_once(':') {
                    Some((a, b)) => (a, Some(b)),
                    None => (t.get_ref().as_str(), None),
                };
                let ty = messages::topic_type(name, decl)
                    .map(str::to_string)
                    .map_err(|msg| cx.err(t, format!("node {:?}: field `{field}`: {msg}", n.name.get_ref())))?;
                let stack_name = n.remap.get(name).cloned().unwrap_or_else(|| name.to_string());
                if let Some((other, line)) = types.get(&stack_name) {
                    if *other != ty {
                        return Err(cx.err(t, format!("node {:?}: topic {stack_name} is {ty} here but {other} on line {line}", n.name.get_ref())));
                    }
                } else {
                    types.insert(stack_name.clone(), (ty, cx.line_of(t.span())));
                }
                if field == "publishes" {
                    published.insert(stack_name);
                }
            }
        }
    }
    for n in &m.nodes {
        for t in &n.subscribes {
            let name = t.get_ref().split(':').next().unwrap_or_default();
            let stack_name = n.remap.get(name).cloned().unwrap_or_else(|| name.to_string());
            if !published.contains(&stack_name) && !external.contains(&stack_name) {
                return Err(cx.err(
                    t,
                    format!(
                        "node {:?}: subscribes to {stack_name}, which no node publishes (list it in stack.external if it comes from outside)",
                        n.name.get_ref()
                    ),
                ));
            }
        }
    }
    // Start order: `after` edges, then manifest order.
    let mut order: Vec<usize> = vec![];
    let mut state = vec![0u8; m.nodes.len()]; // 0 new, 1 visiting, 2 done
    fn visit(i: usize, m: &Manifest, seen: &HashMap<String, usize>, state: &mut [u8], order: &mut Vec<usize>, cx: &Ctx) -> Result<(), ManifestError> {
        match state[i] {
            2 => return Ok(()),
            1 => return Err(cx.err(&m.nodes[i].name, format!("node {:?}: its `after` dependencies form a cycle", m.nodes[i].name.get_ref()))),
            _ => {}
        }
        state[i] = 1;
        for a in &m.nodes[i].after {
            let j = *seen
                .get(a.get_ref())
                .ok_or_else(|| cx.err(a, format!("node {:?}: field `after`: no node named {:?}", m.nodes[i].name.get_ref(), a.get_ref())))?;
            visit(j, m, seen, state, order, cx)?;
        }
        state[i] = 2;
        order.push(i);
        Ok(())
    }
    for i in 0..m.nodes.len() {
        visit(i, &m, &seen, &mut state, &mut order, &cx)?;
    }
    let mut nodes = vec![];
    for i in order {
        let n = &m.nodes[i];
        let program = resolve(n.cmd.get_ref(), dir).ok_or_else(|| {
            cx.err(
                &n.cmd,
                format!(
                    "node {:?}: field `cmd`: binary {:?} not found (next to vnt, on PATH, or relative to {})",
                    n.name.get_ref(),
                    n.cmd.get_ref(),
                    dir.display()
                ),
            )
        })?;
        let transport = n.transport.as_ref().unwrap_or(&m.stack.transport).get_ref().clone();
        let mut env: Vec<(String, String)> = vec![
            ("VNT_STACK".into(), stack.clone()),
            ("VNT_NODE".into(), n.name.get_ref().clone()),
            ("VNT_TRANSPORT".into(), transport),
            ("VNT_MANIFEST".into(), text.to_string()),
        ];
        if let Some(c) = &m.stack.clock {
            env.push(("VNT_CLOCK".into(), c.get_ref().clone()));
        }
        if !n.remap.is_empty() {
            env.push(("VNT_REMAP".into(), n.remap.iter().map(|(a, b)| format!("{a}={b}")).collect::<Vec<_>>().join(",")));
        }
        env.extend(n.env.iter().map(|(k, v)| (k.clone(), v.clone())));
        nodes.push(PlannedNode {
            name: n.name.get_ref().clone(),
            program,
            args: n.args.clone(),
            env,
            restart: n.restart,
            max_restarts: n.max_restarts,
            backoff_s: n.backoff_s,
            on_exit: n.on_exit,
            watchdog: Some(n.watchdog_s.unwrap_or(m.stack.watchdog_s)).filter(|&w| w > 0.0).map(|w| (w, n.startup_s.max(w))),
            critical: n.critical,
            restart_window_s: n.restart_window_s,
            permanent_exit_codes: n.permanent_exit_codes.clone(),
            nice: n.nice,
            scheduling: n.scheduling,
        });
    }
    let run_dir = m.stack.run_dir.as_ref().map(|d| crate::rundir::RunDir::Under(PathBuf::from(d.get_ref())));
    Ok(Plan { stack, grace_period_s: m.stack.grace_period_s, nodes, run_dir, source: file.to_string(), edits: vec![] })
}
