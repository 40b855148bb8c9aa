//! `vnt soak`: the demo stack running episodes for a long time, sampled for resource growth
//! (RSS and open file descriptors of every node, the stack's shared-memory files).
//!
//! The stack is the embedded demo manifest's plan with the controller repeating its episodes, no
//! results file, and the logger recording everything but the depth stream: at the stack's
//! full speed depth alone is ~20 MB/s of log, which would measure the disk, not the stack.

use anyhow::Context as _;
use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct SoakArgs {
    #[arg(long, default_value_t = 30.0)]
    pub minutes: f64,
    /// Seconds between samples.
    #[arg(long, default_value_t = 30.0)]
    pub interval_s: f64,
    /// Samples as CSV (one row per node per sample).
    #[arg(long, default_value = "runs/soak.csv")]
    pub out: std::path::PathBuf,
    /// Run the soak stack's launcher (what `vnt soak` starts as its child and watches).
    #[arg(long, hide = true)]
    pub launcher: bool,
}

struct Sample {
    t_s: f64,
    node: String,
    pid: i32,
    rss_kb: u64,
    fds: usize,
}

/// The node processes the launcher started: its children, named by `vnt node NAME`.
fn nodes_of(launcher: u32) -> Vec<(i32, String)> {
    let mut out = vec![];
    let Ok(rd) = std::fs::read_dir("/proc") else { return out };
    for e in rd.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
        // The parent pid is the second field after the parenthesised command name.
        let ppid = stat.rsplit_once(") ").and_then(|(_, r)| r.split_whitespace().nth(1)).and_then(|p| p.parse::<u32>().ok());
        if ppid != Some(launcher) {
            continue;
        }
        let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        let args: Vec<String> = cmd.split(|&b| b == 0).map(|a| String::from_utf8_lossy(a).into_owned()).collect();
        let name = args.iter().position(|a| a == "node").and_then(|i| args.get(i + 1)).cloned().unwrap_or_else(|| args.first().cloned().unwrap_or_default());
        out.push((pid, name));
    }
    out.sort_by(|a, b| a.1.cmp(&b.1));
    out
}

fn rss_kb(pid: i32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("VmRSS:")).and_then(|l| l.split_whitespace().nth(1)).and_then(|v| v.parse().ok()))
        .unwrap_or(0)
}

fn fds(pid: i32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd")).map(|d| d.count()).unwrap_or(0)
}

/// Files in /dev/shm that belong to the stack (iceoryx2 names them after its prefix).
fn shm(stack: &str) -> (usize, u64) {
    let prefix = format!("vnt_{stack}_");
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
                .fold((0, 0), |(n, b), e| (n + 1, b + e.metadata().map(|m| m.len()).unwrap_or(0)))
        })
        .unwrap_or((0, 0))
}

/// The demo stack adjusted for hours: its own stack name, run directory and port, episodes
/// repeated without end, no results file (a restarted controller starts over rather than
/// resuming), and a log of the small topics only.
fn soak_plan(stack: &str) -> anyhow::Result<launch::Plan> {
    let mut plan = crate::cmd_stack::demo_plan()?;
    plan.rename_stack(stack)?;
    plan.run_dir = Some(launch::RunDir::Under("runs/soak".into()));
    plan.set_arg("controller", "--limit", "4")?;
    plan.push_args("controller", &["--repeat", "1000000"])?;
    plan.remove_arg("controller", "--results")?;
    let topics = ["robot/pose", "planner/goal", "planner/actions", "robot/action", "controller/episodes", "perception/embeddings"];
    plan.push_args("logger", &topics.iter().flat_map(|t| ["--topic", t]).collect::<Vec<_>>())?;
    plan.set_arg("bridge", "--listen", "tcp/127.0.0.1:7457")?;
    Ok(plan)
}

pub fn soak(a: SoakArgs) -> anyhow::Result<()> {
    let stack = "soak";
    if a.launcher {
        std::process::exit(crate::cmd_stack::run_plan(&soak_plan(stack)?)?);
    }
    std::fs::create_dir_all("runs").context("creating runs/")?;
    let exe = std::env::current_exe()?;
    let mut child = Command::new(&exe).args(["soak", "--launcher"]).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().context("starting vnt launch")?;
    let episodes = Arc::new(AtomicU64::new(0));
    let log = std::sync::Arc::new(std::sync::Mutex::new(std::fs::File::create("runs/soak.log")?));
    for pipe in
        [child.stdout.take().map(|p| Box::new(p) as Box<dyn std::io::Read + Send>), child.stderr.take().map(|p| Box::new(p) as Box<dyn std::io::Read + Send>)]
            .into_iter()
            .flatten()
    {
        let (episodes, log) = (episodes.clone(), log.clone());
        std::thread::spawn(move || {
            for l in BufReader::new(pipe).lines().map_while(Result::ok) {
                if l.contains("controller: procgen") && l.contains(" in ") {
                    episodes.fetch_add(1, Ordering::Relaxed);
                } else if let Ok(mut f) = log.lock() {
                    let _ = writeln!(f, "{l}");
                }
            }
        });
    }
    let mut csv = std::fs::File::create(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    writeln!(csv, "t_s,node,pid,rss_kb,fds,shm_files,shm_bytes,episodes")?;
    let t0 = Instant::now();
    let total = Duration::from_secs_f64(a.minutes * 60.0);
    let mut samples: Vec<Sample> = vec![];
    let mut shm_series = vec![];
    // Let the exploration replay finish and the context settle before the first sample.
    std::thread::sleep(Duration::from_secs(30).min(total));
    loop {
        if let Some(s) = child.try_wait()? {
            anyhow::bail!("the soak stack exited early ({s}); see runs/soak.log");
        }
        let t_s = t0.elapsed().as_secs_f64();
        let (nf, nb) = shm(stack);
        shm_series.push((nf, nb));
        let n_ep = episodes.load(Ordering::Relaxed);
        for (pid, node) in nodes_of(child.id()) {
            let s = Sample { t_s, node, pid, rss_kb: rss_kb(pid), fds: fds(pid) };
            writeln!(csv, "{:.1},{},{},{},{},{nf},{nb},{n_ep}", s.t_s, s.node, s.pid, s.rss_kb, s.fds)?;
            samples.push(s);
        }
        csv.flush()?;
        eprintln!("soak: {:.1} min, {n_ep} episodes, shm {nf} files", t_s / 60.0);
        if t0.elapsed() >= total {
            break;
        }
        std::thread::sleep(Duration::from_secs_f64(a.interval_s.max(1.0)).min(total.saturating_sub(t0.elapsed()) + Duration::from_millis(10)));
    }
    // SAFETY: SIGINT to the launcher we started; it stops the stack in order.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGINT);
    }
    let status = child.wait()?;
    let mut nodes: Vec<String> = samples.iter().map(|s| s.node.clone()).collect();
    nodes.sort();
    nodes.dedup();
    let per_node: Vec<serde_json::Value> = nodes
        .iter()
        .map(|n| {
            let s: Vec<&Sample> = samples.iter().filter(|s| &s.node == n).collect();
            let (first, last) = (s[0], s[s.len() - 1]);
            serde_json::json!({"node": n, "pids": s.iter().map(|x| x.pid).collect::<std::collections::BTreeSet<_>>().len(),
                "rss_kb_first": first.rss_kb, "rss_kb_last": last.rss_kb, "rss_kb_max": s.iter().map(|x| x.rss_kb).max(),
                "fds_first": first.fds, "fds_last": last.fds, "fds_max": s.iter().map(|x| x.fds).max()})
        })
        .collect();
    println!(
        "{}",
        serde_json::json!({"soak_minutes": t0.elapsed().as_secs_f64() / 60.0, "episodes": episodes.load(Ordering::Relaxed), "samples": shm_series.len(),
            "shm_files_first": shm_series.first().map(|x| x.0), "shm_files_last": shm_series.last().map(|x| x.0),
            "shm_bytes_first": shm_series.first().map(|x| x.1), "shm_bytes_last": shm_series.last().map(|x| x.1),
            "launcher_exit": status.code(), "nodes": per_node})
    );
    Ok(())
}
