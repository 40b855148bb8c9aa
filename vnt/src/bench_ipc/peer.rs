//! The subscribing process of `vnt bench ipc` (`vnt bench ipc-peer`, started by the
//! benchmark itself). It prints `up` once its endpoint exists, `ready` at the first warm-up
//! message, and at the end (its stdin closed, then a quiet spell) one JSON line with every
//! measured message's hop and read time.

use super::floor::{mono_ns, Shared};
use super::protocol::{stamp_of, Transport, STAMP_FLOATS, TOPIC};
use std::io::{BufRead, Read, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use transport::{Backend, Context};

#[derive(clap::Args)]
pub struct PeerArgs {
    #[arg(long, value_enum)]
    pub transport: Transport,
    /// Payload floats per message.
    #[arg(long)]
    pub floats: usize,
    /// iceoryx2 stack name, zenoh endpoint to connect to, or the path of the shared page or
    /// Unix socket.
    #[arg(long)]
    pub stack: String,
    #[arg(long, default_value = "")]
    pub endpoint: String,
    #[arg(long, default_value = "")]
    pub path: PathBuf,
    /// A shared page on which the publisher also hands over bare stamps (the paired floor),
    /// received by a thread of its own asleep on the futex.
    #[arg(long)]
    pub pair_path: Option<PathBuf>,
    /// The CPU to run on (none: wherever the kernel puts it).
    #[arg(long)]
    pub cpu: Option<usize>,
}

/// One message as the subscriber saw it.
struct Seen {
    /// 0 for warm-up messages.
    seq: u64,
    hop_ns: u64,
    read_ns: u64,
    intact: bool,
}

const WAIT: Duration = Duration::from_millis(100);
/// After the publisher is done, this long without a message ends the run.
const QUIET_NS: u64 = 300_000_000;

/// Reads every float (the read a consumer pays), and checks the publisher's fill value.
fn read_all(p: &[f32], seq: u64) -> (u64, bool) {
    let t = mono_ns();
    let sum: f32 = p[STAMP_FLOATS..].iter().sum();
    std::hint::black_box(sum);
    let intact = p.len() <= STAMP_FLOATS || p[p.len() - 1] == seq as f32;
    (mono_ns() - t, intact)
}

// One per run, never moved: boxing the large variant would only add a hop.
#[allow(clippy::large_enum_variant)]
enum Receiver {
    Floor { page: Shared, spin: bool, last: u32 },
    Bus { ctx: Context, sub: transport::Subscriber<messages::DepthFrameHeader> },
    Uds { stream: std::os::unix::net::UnixStream, buf: Vec<u8> },
}

impl Receiver {
    /// The messages that arrived within about one `WAIT`; `None` when the stream ended.
    fn next(&mut self, out: &mut Vec<Seen>) -> anyhow::Result<Option<()>> {
        match self {
            Receiver::Floor { page, spin, last } => {
                if let Some((s, stamp, seen)) = page.recv(*last, *spin, WAIT) {
                    *last = s;
                    let seq = if stamp == 0 { 0 } else { s as u64 };
                    out.push(Seen { seq, hop_ns: seen.saturating_sub(stamp), read_ns: 0, intact: true });
                }
            }
            Receiver::Bus { ctx, sub } => {
                ctx.wait(WAIT)?;
                while let Some(m) = sub.try_recv()? {
                    let hand = mono_ns();
                    let seq = m.header().header.seq;
                    let p = m.payload();
                    let (read_ns, intact) = read_all(p, seq);
                    out.push(Seen { seq, hop_ns: hand.saturating_sub(stamp_of(p)), read_ns, intact });
                }
            }
            Receiver::Uds { stream, buf } => {
                match stream.read_exact(buf) {
                    Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
                    r => r?,
                }
                let hand = mono_ns();
                let stamp = u64::from_le_bytes(buf[0..8].try_into()?);
                let seq = u64::from_le_bytes(buf[8..16].try_into()?);
                let t = mono_ns();
                let mut sum = 0.0f32;
                let mut last = 0.0f32;
                for c in buf[16..].chunks_exact(4) {
                    last = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                    sum += last;
                }
                std::hint::black_box(sum);
                let intact = buf.len() <= 16 || last == seq as f32;
                out.push(Seen { seq, hop_ns: hand.saturating_sub(stamp), read_ns: mono_ns() - t, intact });
            }
        }
        Ok(Some(()))
    }
}

pub fn peer_main(a: PeerArgs) -> anyhow::Result<()> {
    if let Some(cpu) = a.cpu {
        anyhow::ensure!(super::floor::pin_to_cpu(cpu), "cannot run on CPU {cpu}");
    }
    let done = Arc::new(AtomicBool::new(false));
    let d2 = done.clone();
    std::thread::spawn(move || {
        let mut sink = String::new();
        let _ = std::io::stdin().lock().read_line(&mut sink);
        d2.store(true, Ordering::Release);
    });
    let pair = match &a.pair_path {
        Some(path) => {
            let (path, done) = (path.clone(), done.clone());
            Some(std::thread::spawn(move || paired_floor(&path, &done)))
        }
        None => None,
    };
    let mut rx = match a.transport {
        Transport::FloorFutex | Transport::FloorSpin => Receiver::Floor { page: Shared::open(&a.path)?, spin: a.transport == Transport::FloorSpin, last: 0 },
        Transport::Iceoryx2Event | Transport::Iceoryx2Polling => {
            let ctx = Context::new(&Backend::Iceoryx2, &a.stack, "bench_sub")?;
            ctx.set_spin(a.transport == Transport::Iceoryx2Polling);
            let sub = ctx.subscriber(TOPIC)?;
            Receiver::Bus { ctx, sub }
        }
        Transport::ZenohTcp | Transport::ZenohShm => {
            let cfg = a.transport.zenoh(&[], &[&a.endpoint]).ok_or_else(|| anyhow::anyhow!("not zenoh"))?;
            let ctx = Context::new(&Backend::Zenoh(cfg), &a.stack, "bench_sub")?;
            let sub = ctx.subscriber(TOPIC)?;
            Receiver::Bus { ctx, sub }
        }
        Transport::UdsCopy => {
            let listener = std::os::unix::net::UnixListener::bind(&a.path)?;
            say("up")?;
            let (stream, _) = listener.accept()?;
            Receiver::Uds { stream, buf: vec![0u8; 16 + a.floats * 4] }
        }
    };
    if a.transport != Transport::UdsCopy {
        say("up")?;
    }
    let (mut ready, mut got) = (false, Vec::<Seen>::new());
    let mut last_msg = mono_ns();
    let mut batch = vec![];
    loop {
        batch.clear();
        if rx.next(&mut batch)?.is_none() {
            break;
        }
        for s in batch.drain(..) {
            last_msg = mono_ns();
            if s.seq == 0 {
                if !ready {
                    ready = true;
                    say("ready")?;
                }
            } else {
                got.push(s);
            }
        }
        if done.load(Ordering::Acquire) && mono_ns() - last_msg > QUIET_NS {
            break;
        }
    }
    let hop: Vec<u64> = got.iter().map(|s| s.hop_ns).collect();
    let read: Vec<u64> = got.iter().map(|s| s.read_ns).collect();
    let corrupt = got.iter().filter(|s| !s.intact).count();
    let pair_hop = match pair {
        Some(t) => t.join().map_err(|_| anyhow::anyhow!("paired floor thread panicked"))??,
        None => vec![],
    };
    say(&serde_json::json!({"hop_ns": hop, "read_ns": read, "corrupt": corrupt, "pair_hop_ns": pair_hop}).to_string())
}

/// The paired floor's receiving side: every measured stamp's hop, until the publisher is done
/// and the page has been quiet for a while.
fn paired_floor(path: &std::path::Path, done: &AtomicBool) -> anyhow::Result<Vec<u64>> {
    let page = Shared::open(path)?;
    let (mut last, mut hops, mut last_msg) = (0, vec![], mono_ns());
    loop {
        if let Some((s, stamp, seen)) = page.recv(last, false, WAIT) {
            last = s;
            last_msg = mono_ns();
            if stamp != 0 {
                hops.push(seen.saturating_sub(stamp));
            }
        }
        if done.load(Ordering::Acquire) && mono_ns() - last_msg > QUIET_NS {
            return Ok(hops);
        }
    }
}

fn say(line: &str) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{line}")?;
    out.flush()?;
    Ok(())
}
