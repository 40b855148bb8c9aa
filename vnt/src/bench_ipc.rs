//! `vnt bench ipc`: one-way latency of depth frames over iceoryx2, zenoh on loopback and a
//! Unix-domain-socket copy, in one run. The publisher fills the frame (in place in shared
//! memory for iceoryx2), then stamps it: pixel 0 holds the microseconds since the run's
//! epoch (exact in an f32 for 16 s). The subscriber (another thread with its own node or
//! session) waits event-driven, reads every pixel (so in-place and copied payloads pay the
//! same access cost) and records receive time minus stamp: delivery + wake-up + read.

use messages::{CameraIntrinsics, DepthFrameHeader, Header, Pose3, Topic};
use std::io::{Read, Write};
use std::time::{Duration, Instant};
use transport::{Backend, Clock, Context, PublisherOptions, ZenohConfig};

/// (label, width, height): 174 KB, 614 KB and 4.2 MB frames.
const SIZES: &[(&str, u32, u32)] = &[("174KB", 272, 160), ("600KB", 480, 320), ("4MB", 1024, 1024)];

/// The `p` quantile (nearest rank) of `v`, sorting it in place.
pub fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn header(w: u32, h: u32, seq: u64, stamp_ns: u64) -> DepthFrameHeader {
    DepthFrameHeader {
        header: Header { seq, stamp_ns, frame_id: messages::Name32::new("bench") },
        intrinsics: CameraIntrinsics { width: w, height: h, fx: 100.0, fy: 100.0, cx: w as f64 / 2.0, cy: h as f64 / 2.0 },
        world_from_camera: Pose3::default(),
    }
}

fn pubsub(backend_pub: Backend, backend_sub: Backend, stack: &str, w: u32, h: u32, n: usize, period: Duration) -> anyhow::Result<Vec<f64>> {
    let topic: Topic<DepthFrameHeader> = Topic::command("bench/depth");
    let len = (w * h) as usize;
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let stack_s = stack.to_string();
    let epoch = Instant::now();
    let sub_thread = std::thread::spawn(move || -> anyhow::Result<Vec<f64>> {
        let ctx = Context::new(&backend_sub, &stack_s, "bench_sub")?;
        let sub = ctx.subscriber(topic)?;
        ready_tx.send(()).ok();
        let mut lat = vec![];
        let t0 = Instant::now();
        while lat.len() < n && t0.elapsed() < Duration::from_secs(60) {
            ctx.wait(Duration::from_millis(100))?;
            while let Some(m) = sub.try_recv()? {
                let s: f32 = m.payload().iter().sum();
                std::hint::black_box(s);
                if m.header().header.seq > 0 {
                    lat.push(epoch.elapsed().as_micros() as f64 - m.payload()[0] as f64);
                }
            }
        }
        Ok(lat)
    });
    let ctx = Context::new(&backend_pub, stack, "bench_pub")?;
    let mut publ = ctx.publisher(topic, PublisherOptions { max_payload: len })?;
    ready_rx.recv_timeout(Duration::from_secs(10)).ok();
    let clock = Clock::Wall;
    // seq 0 frames warm the connection up (zenoh routes the subscription first).
    for _ in 0..20 {
        publ.publish_with(&header(w, h, 0, clock.now_ns()), len, |d| d.fill(1.0))?;
        std::thread::sleep(Duration::from_millis(20));
    }
    for seq in 1..=n as u64 {
        publ.publish_with(&header(w, h, seq, clock.now_ns()), len, |d| {
            d.fill(seq as f32);
            d[0] = epoch.elapsed().as_micros() as f32;
        })?;
        std::thread::sleep(period);
    }
    let lat = sub_thread.join().map_err(|_| anyhow::anyhow!("subscriber thread panicked"))??;
    Ok(lat)
}

fn uds(w: u32, h: u32, n: usize, period: Duration) -> anyhow::Result<Vec<f64>> {
    let (mut a, mut b) = std::os::unix::net::UnixStream::pair()?;
    let len = (w * h) as usize * 4;
    let reader = std::thread::spawn(move || -> anyhow::Result<Vec<f64>> {
        let clock = Clock::Wall;
        let mut hdr = [0u8; 8];
        let mut buf = vec![0u8; len];
        let mut lat = vec![];
        for _ in 0..n {
            b.read_exact(&mut hdr)?;
            b.read_exact(&mut buf)?;
            let stamp = u64::from_le_bytes(hdr);
            let px: f32 = buf.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).sum();
            std::hint::black_box(px);
            lat.push(clock.now_ns().saturating_sub(stamp) as f64 / 1e3);
        }
        Ok(lat)
    });
    let clock = Clock::Wall;
    let mut frame = vec![0u8; len];
    for seq in 1..=n {
        // The sender fills its own buffer (as a driver would); the kernel then copies it twice.
        for c in frame.chunks_exact_mut(4) {
            c.copy_from_slice(&(seq as f32).to_le_bytes());
        }
        let stamp = clock.now_ns();
        a.write_all(&stamp.to_le_bytes())?;
        a.write_all(&frame)?;
        std::thread::sleep(period);
    }
    reader.join().map_err(|_| anyhow::anyhow!("reader thread panicked"))?
}

pub fn bench_ipc(n: usize, rate_hz: f64) -> anyhow::Result<()> {
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let mut rows = vec![];
    for &(label, w, h) in SIZES {
        let stack = format!("bench{}", std::process::id());
        let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
        let ep = format!("tcp/127.0.0.1:{port}");
        let zp = Backend::Zenoh(ZenohConfig::peer(&[&ep], &[]));
        let zs = Backend::Zenoh(ZenohConfig::peer(&[], &[&ep]));
        for (name, mut lat) in [
            ("iceoryx2", pubsub(Backend::Iceoryx2, Backend::Iceoryx2, &stack, w, h, n, period)?),
            ("zenoh_tcp_loopback", pubsub(zp, zs, &stack, w, h, n, period)?),
            ("uds_copy", uds(w, h, n, period)?),
        ] {
            let got = lat.len();
            anyhow::ensure!(got > 0, "{name} {label}: nothing received");
            let p50 = percentile(&mut lat, 0.5);
            let p99 = percentile(&mut lat, 0.99);
            eprintln!("{label:>6} {name:>20}: p50 {p50:9.1} us  p99 {p99:9.1} us  ({got}/{n})");
            rows.push(serde_json::json!({"transport": name, "frame": label, "bytes": w * h * 4, "received": got, "sent": n, "p50_us": p50, "p99_us": p99}));
        }
    }
    println!("{}", serde_json::to_string_pretty(&serde_json::json!({"bench": "ipc", "rate_hz": rate_hz, "results": rows}))?);
    Ok(())
}
