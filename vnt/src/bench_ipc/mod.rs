//! `vnt bench ipc`: a frame's trip between two processes, in parts. The publisher (this
//! process) times the payload write, stamps the frame with CLOCK_MONOTONIC as it hands it to
//! the transport, and times the publish call; the subscriber (a `vnt bench ipc-peer` child)
//! takes the time when the sample is in its hand, before touching the payload (the hop), and
//! then times a read of every float. Each transport runs at every size and rate in one run,
//! beside the floor: a futex and a spinning hand-over of one stamp through a shared page, and
//! an event-driven transport also beside a futex floor between its own two processes.

mod floor;
mod peer;
mod protocol;

pub use peer::{peer_main, PeerArgs};
pub use protocol::Transport;

use floor::{mono_ns, Shared};
use messages::{CameraIntrinsics, DepthFrameHeader, Header, Pose3};
use protocol::{put_stamp, TOPIC};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};
use transport::{Backend, Context, PublisherOptions};

/// (label, width, height) of the frames: 24 B to 16.8 MB.
const SIZES: &[(&str, u32, u32)] = &[("24B", 6, 1), ("174KB", 272, 160), ("600KB", 480, 320), ("4MB", 1024, 1024), ("16MB", 2048, 2048)];

#[derive(clap::Args)]
pub struct IpcArgs {
    /// Messages per run at 100 Hz and as fast as possible; a third as many at 30 Hz.
    #[arg(long, default_value_t = 300)]
    pub messages: usize,
    /// Publish rates in Hz; 0 publishes as fast as the publisher can.
    #[arg(long, value_delimiter = ',', default_values_t = [30.0, 100.0, 0.0])]
    pub rates: Vec<f64>,
    /// Frame sizes: 24B, 174KB, 600KB, 4MB, 16MB.
    #[arg(long, value_delimiter = ',', default_values_t = SIZES.iter().map(|s| s.0.to_string()))]
    pub sizes: Vec<String>,
    /// Pin the publisher to the first CPU and the subscriber to the second, so every hop
    /// crosses cores and wakes a sleeping one; by default the kernel places both (as it does
    /// the stack's nodes, and as the floor in NOTES.md was measured).
    #[arg(long)]
    pub pin: bool,
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [Transport::FloorFutex, Transport::FloorSpin, Transport::Iceoryx2Event, Transport::Iceoryx2Polling, Transport::ZenohTcp, Transport::ZenohShm, Transport::UdsCopy])]
    pub transports: Vec<Transport>,
}

/// The `p` quantile (nearest rank) of `v`, sorting it in place.
pub fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn stats_us(ns: &[u64]) -> serde_json::Value {
    if ns.is_empty() {
        return serde_json::Value::Null;
    }
    let mut v: Vec<f64> = ns.iter().map(|&x| x as f64 / 1e3).collect();
    serde_json::json!({"p50": percentile(&mut v, 0.5), "p99": percentile(&mut v, 0.99), "max": percentile(&mut v, 1.0)})
}

fn frame_header(w: u32, h: u32, seq: u64) -> DepthFrameHeader {
    DepthFrameHeader {
        header: Header { seq, stamp_ns: 0, frame_id: messages::Name32::new("bench") },
        intrinsics: CameraIntrinsics { width: w, height: h, fx: 100.0, fy: 100.0, cx: w as f64 / 2.0, cy: h as f64 / 2.0 },
        world_from_camera: Pose3::default(),
    }
}

/// The publishing side of one run.
// One per run, never moved: boxing the large variant would only add a hop.
#[allow(clippy::large_enum_variant)]
enum Sender {
    Floor { page: Shared, wake: bool },
    Bus { _ctx: Context, publ: transport::Publisher<DepthFrameHeader>, w: u32, h: u32 },
    Uds { stream: std::os::unix::net::UnixStream, buf: Vec<u8> },
}

/// What the publisher measured of one message.
struct Sent {
    write_ns: u64,
    publish_ns: u64,
}

impl Sender {
    /// Sends message `seq` (0: warm-up, unmeasured).
    fn send(&mut self, seq: u64) -> anyhow::Result<Sent> {
        let call = mono_ns();
        let mut write_ns = 0;
        match self {
            Sender::Floor { page, wake } => page.send(if seq == 0 { 0 } else { mono_ns() }, *wake),
            Sender::Bus { publ, w, h, .. } => {
                publ.publish_with(&frame_header(*w, *h, seq), (*w * *h) as usize, |d| {
                    let t = mono_ns();
                    d.fill(seq as f32);
                    let stamp = mono_ns();
                    write_ns = stamp - t;
                    put_stamp(d, stamp);
                })?;
            }
            Sender::Uds { stream, buf } => {
                use std::io::Write as _;
                let t = mono_ns();
                let v = (seq as f32).to_le_bytes();
                for c in buf[16..].chunks_exact_mut(4) {
                    c.copy_from_slice(&v);
                }
                let stamp = mono_ns();
                write_ns = stamp - t;
                buf[0..8].copy_from_slice(&stamp.to_le_bytes());
                buf[8..16].copy_from_slice(&seq.to_le_bytes());
                stream.write_all(buf)?;
            }
        }
        Ok(Sent { write_ns, publish_ns: (mono_ns() - call).saturating_sub(write_ns) })
    }
}

struct Peer {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: Receiver<String>,
}

impl Peer {
    fn spawn(t: Transport, floats: usize, stack: &str, endpoint: &str, path: &Path, pair: Option<&Path>, cpu: Option<usize>) -> anyhow::Result<Self> {
        let exe = std::env::current_exe()?;
        let mut cmd = Command::new(exe);
        cmd.args(["bench", "ipc-peer", "--transport", t.name(), "--floats", &floats.to_string(), "--stack", stack, "--endpoint", endpoint])
            .arg("--path")
            .arg(path);
        if let Some(c) = cpu {
            cmd.args(["--cpu", &c.to_string()]);
        }
        if let Some(p) = pair {
            cmd.arg("--pair-path").arg(p);
        }
        let mut child = cmd.stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::inherit()).spawn()?;
        let stdin = child.stdin.take();
        let stdout = child.stdout.take().ok_or_else(|| anyhow::anyhow!("peer has no stdout"))?;
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for l in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        Ok(Self { child, stdin, lines })
    }

    fn expect(&self, what: &str, timeout: Duration) -> anyhow::Result<String> {
        match self.lines.recv_timeout(timeout) {
            Ok(l) => Ok(l),
            Err(RecvTimeoutError::Timeout) => anyhow::bail!("peer: no {what} within {timeout:?}"),
            Err(RecvTimeoutError::Disconnected) => anyhow::bail!("peer exited before {what}"),
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        // A peer that has reported exits on its own and takes its iceoryx2 node with it; one
        // killed leaves the node's files behind in /dev/shm.
        drop(self.stdin.take());
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(2) {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One transport at one size and rate.
struct Run {
    transport: Transport,
    label: &'static str,
    w: u32,
    h: u32,
    rate_hz: f64,
    messages: usize,
}

fn run_one(r: &Run, k: usize, sub_cpu: Option<usize>) -> anyhow::Result<serde_json::Value> {
    let floats = (r.w * r.h) as usize;
    let stack = format!("ipcb{}_{k}", std::process::id());
    let path = PathBuf::from(match r.transport {
        Transport::UdsCopy => format!("/tmp/vnt-bench-{stack}.sock"),
        _ => format!("/dev/shm/vnt-bench-{stack}"),
    });
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let page = match r.transport {
        Transport::FloorFutex | Transport::FloorSpin => Some(Shared::create(&path)?),
        _ => None,
    };
    let pair_path = PathBuf::from(format!("/dev/shm/vnt-bench-{stack}-pair"));
    let pair = if r.transport.paired_floor() && r.rate_hz > 0.0 { Some(Shared::create(&pair_path)?) } else { None };
    let peer = Peer::spawn(r.transport, floats, &stack, &endpoint, &path, pair.as_ref().map(|_| pair_path.as_path()), sub_cpu)?;
    let result = measure(r, floats, &stack, &endpoint, &path, page, pair, peer);
    let _ = std::fs::remove_file(&path);
    let _ = std::fs::remove_file(&pair_path);
    // What a peer killed after a failure left, then what every stack leaves.
    let _ = transport::cleanup_dead_nodes(&stack);
    let _ = transport::remove_stack_leftovers(&stack);
    result
}

// The run's whole setting, passed once.
#[allow(clippy::too_many_arguments)]
fn measure(
    r: &Run,
    floats: usize,
    stack: &str,
    endpoint: &str,
    path: &Path,
    page: Option<Shared>,
    pair: Option<Shared>,
    mut peer: Peer,
) -> anyhow::Result<serde_json::Value> {
    anyhow::ensure!(peer.expect("up", Duration::from_secs(20))? == "up", "peer: expected `up`");
    let mut tx = match (r.transport, page) {
        (Transport::FloorFutex | Transport::FloorSpin, Some(page)) => Sender::Floor { page, wake: r.transport == Transport::FloorFutex },
        (Transport::Iceoryx2Event | Transport::Iceoryx2Polling, _) => {
            let ctx = Context::new(&Backend::Iceoryx2, stack, "bench_pub")?;
            let publ = ctx.publisher(TOPIC, PublisherOptions { max_payload: floats })?;
            Sender::Bus { _ctx: ctx, publ, w: r.w, h: r.h }
        }
        (Transport::ZenohTcp | Transport::ZenohShm, _) => {
            let cfg = r.transport.zenoh(&[endpoint], &[]).ok_or_else(|| anyhow::anyhow!("not zenoh"))?;
            let ctx = Context::new(&Backend::Zenoh(cfg), stack, "bench_pub")?;
            let publ = ctx.publisher(TOPIC, PublisherOptions { max_payload: floats })?;
            Sender::Bus { _ctx: ctx, publ, w: r.w, h: r.h }
        }
        (Transport::UdsCopy, _) => Sender::Uds { stream: std::os::unix::net::UnixStream::connect(path)?, buf: vec![0u8; 16 + floats * 4] },
        (t, None) => anyhow::bail!("{}: no shared page", t.name()),
    };
    // Warm up until the subscriber has one message (zenoh routes the subscription first).
    let t0 = Instant::now();
    loop {
        tx.send(0)?;
        if let Some(p) = &pair {
            p.send(0, true);
        }
        match peer.lines.recv_timeout(Duration::from_millis(20)) {
            Ok(l) if l == "ready" => break,
            Ok(l) => anyhow::bail!("peer: expected `ready`, got {l:?}"),
            Err(RecvTimeoutError::Timeout) if t0.elapsed() < Duration::from_secs(20) => {}
            Err(e) => anyhow::bail!("peer never received a warm-up message ({e})"),
        }
    }
    std::thread::sleep(Duration::from_millis(50));
    let (mut write, mut publish) = (vec![], vec![]);
    let period = (r.rate_hz > 0.0).then(|| Duration::from_secs_f64(1.0 / r.rate_hz));
    let mut next = Instant::now();
    let sleep_until = |t: Instant| {
        if let Some(d) = t.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
    };
    for seq in 1..=r.messages as u64 {
        if let (Some(pg), Some(p)) = (&pair, period) {
            pg.send(mono_ns(), true);
            sleep_until(next + p / 2);
        }
        let s = tx.send(seq)?;
        write.push(s.write_ns);
        publish.push(s.publish_ns);
        if let Some(p) = period {
            next += p;
            sleep_until(next);
        }
    }
    drop(peer.stdin.take());
    // A closed stream ends the socket's subscriber; the others go quiet and stop.
    drop(tx);
    let line = peer.expect("result", Duration::from_secs(30))?;
    let v: serde_json::Value = serde_json::from_str(&line).map_err(|e| anyhow::anyhow!("peer result {line:?}: {e}"))?;
    let ns = |k: &str| -> Vec<u64> { v[k].as_array().map(|a| a.iter().filter_map(|x| x.as_u64()).collect()).unwrap_or_default() };
    let (hop, read, pair_hop) = (ns("hop_ns"), ns("read_ns"), ns("pair_hop_ns"));
    let corrupt = v["corrupt"].as_u64().unwrap_or(0);
    anyhow::ensure!(!hop.is_empty(), "{} {}: nothing received", r.transport.name(), r.label);
    anyhow::ensure!(corrupt == 0, "{} {}: {corrupt} frames arrived with other contents than were sent", r.transport.name(), r.label);
    let has = r.transport.has_payload();
    Ok(serde_json::json!({
        "transport": r.transport.name(),
        "frame": if has { r.label } else { "stamp" },
        "bytes": if has { floats * 4 } else { 8 },
        "rate_hz": r.rate_hz,
        "sent": r.messages,
        "received": hop.len(),
        "hop_us": stats_us(&hop),
        "write_us": if has { stats_us(&write) } else { serde_json::Value::Null },
        "publish_call_us": stats_us(&publish),
        "read_us": if has { stats_us(&read) } else { serde_json::Value::Null },
        "paired_floor_hop_us": stats_us(&pair_hop),
    }))
}

fn p50(row: &serde_json::Value) -> Option<f64> {
    row["hop_us"]["p50"].as_f64()
}

/// The ratios the targets are stated in, from one run's rows.
fn ratios(rows: &[serde_json::Value]) -> serde_json::Value {
    let find =
        |t: &str, frame: &str, rate: f64| rows.iter().find(|r| r["transport"] == t && r["frame"] == frame && r["rate_hz"].as_f64() == Some(rate)).and_then(p50);
    let mut out = vec![];
    // Flat out, a hop includes the queue behind the publisher, and the floor sees only the
    // last of a burst: no ratio there.
    for r in rows.iter().filter(|r| r["transport"] == "iceoryx2-event" && r["rate_hz"].as_f64().is_some_and(|x| x > 0.0)) {
        let (frame, rate) = (r["frame"].as_str().unwrap_or(""), r["rate_hz"].as_f64().unwrap_or(-1.0));
        let hop = p50(r);
        let floor = find("floor-futex", "stamp", rate);
        let uds = find("uds-copy", frame, rate);
        let poll = find("iceoryx2-polling", frame, rate);
        out.push(serde_json::json!({
            "frame": frame, "rate_hz": rate,
            "event_hop_over_paired_floor": hop.zip(r["paired_floor_hop_us"]["p50"].as_f64()).map(|(a, b)| a / b),
            "event_hop_over_futex_floor": hop.zip(floor).map(|(a, b)| a / b),
            "uds_hop_over_event_hop": uds.zip(hop).map(|(a, b)| a / b),
            "polling_hop_p50_us": poll,
        }));
    }
    serde_json::Value::Array(out)
}

pub fn bench_ipc(a: IpcArgs) -> anyhow::Result<()> {
    let mut runs = vec![];
    for &t in &a.transports {
        for &rate in &a.rates {
            let messages = if rate > 0.0 && rate < 50.0 { (a.messages / 3).max(10) } else { a.messages };
            let sizes: Vec<(&'static str, u32, u32)> = if t.has_payload() {
                a.sizes
                    .iter()
                    .map(|l| {
                        SIZES
                            .iter()
                            .find(|s| s.0 == l)
                            .copied()
                            .ok_or_else(|| anyhow::anyhow!("--sizes: unknown size {l:?} (use {:?})", SIZES.iter().map(|s| s.0).collect::<Vec<_>>()))
                    })
                    .collect::<anyhow::Result<_>>()?
            } else {
                vec![("stamp", 1, 3)]
            };
            for (label, w, h) in sizes {
                runs.push(Run { transport: t, label, w, h, rate_hz: rate, messages });
            }
        }
    }
    // zenoh's shared memory, once on in a process, stays on for its later sessions: the
    // runs that use it come last, so that no link-only run follows one.
    runs.sort_by_key(|r| r.transport == Transport::ZenohShm);
    let cpus = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let sub_cpu = (a.pin && cpus >= 2 && floor::pin_to_cpu(0)).then_some(1);
    let mut rows = vec![];
    eprintln!(
        "{:>17} {:>6} {:>5} {:>9} | hop p50 / p99 / max (us) | write p50 | read p50 | publish call p50 | paired floor p50",
        "transport", "frame", "Hz", "received"
    );
    for (k, r) in runs.iter().enumerate() {
        let row = run_one(r, k, sub_cpu).map_err(|e| e.context(format!("{} {} at {} Hz", r.transport.name(), r.label, r.rate_hz)))?;
        let f = |k: &str, q: &str| row[k][q].as_f64().map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
        eprintln!(
            "{:>17} {:>6} {:>5} {:>4}/{:<4} | {:>8} / {:>8} / {:>8} | {:>9} | {:>8} | {:>8} | {:>8}",
            r.transport.name(),
            row["frame"].as_str().unwrap_or(""),
            r.rate_hz,
            row["received"],
            r.messages,
            f("hop_us", "p50"),
            f("hop_us", "p99"),
            f("hop_us", "max"),
            f("write_us", "p50"),
            f("read_us", "p50"),
            f("publish_call_us", "p50"),
            f("paired_floor_hop_us", "p50")
        );
        rows.push(row);
    }
    let ratios = ratios(&rows);
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "{}",
        serde_json::to_string_pretty(
            &serde_json::json!({"bench": "ipc", "clock": "CLOCK_MONOTONIC", "cpus": {"publisher": sub_cpu.map(|_| 0), "subscriber": sub_cpu}, "results": rows, "ratios": ratios})
        )?
    )?;
    Ok(())
}

/// One futex hand-over run between two processes (the floor of any event-driven hop) at
/// `rate_hz`, as `vnt bench ipc` reports its row; `tag` keeps runs of one process apart.
pub fn futex_floor(messages: usize, rate_hz: f64, tag: usize) -> anyhow::Result<serde_json::Value> {
    run_one(&Run { transport: Transport::FloorFutex, label: "stamp", w: 1, h: 3, rate_hz, messages }, tag, None)
}
