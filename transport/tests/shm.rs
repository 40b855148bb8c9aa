//! zenoh's shared memory between two sessions of one host: a large payload goes into a
//! shared pool and only its handle over the link. A binary of its own: zenoh's shared-memory
//! state is per process, and a session with it on changes what the other sessions of the
//! process send (their payloads then bypass a proxy standing in for a network).

mod common;
#[path = "common/proxy.rs"]
mod proxy;

use common::{embedding, free_port};
use messages::topics;
use proxy::Proxy;
use std::time::{Duration, Instant};
use transport::{Backend, Context, PublisherOptions, ZenohConfig};

/// How many of 40 keyframes of 32 KB cross a 48 KB/s link within 8 s (through the link
/// alone they need 27 s); each arrives intact.
fn keyframes_across_a_slow_link(shared_memory: bool) -> (usize, f64) {
    static TRY: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let stack = format!("shm{}-{shared_memory}-{}", std::process::id() % 100_000, TRY.fetch_add(1, std::sync::atomic::Ordering::Relaxed));
    let port = free_port();
    let proxy = Proxy::throttled(port, Some(48.0 * 1024.0));
    let cfg = |listen: &[&str], connect: &[&str]| ZenohConfig { shared_memory, ..ZenohConfig::peer(listen, connect) };
    let a = Context::new(&Backend::Zenoh(cfg(&[&format!("tcp/127.0.0.1:{port}")], &[])), &stack, "pub").expect("pub ctx");
    let b = Context::new(&Backend::Zenoh(cfg(&[], &[&format!("tcp/127.0.0.1:{}", proxy.port)])), &stack, "sub").expect("sub ctx");
    let mut p = a.publisher(topics::EMBEDDINGS, PublisherOptions { max_payload: 1 << 16 }).expect("publisher");
    let s = b.subscriber(topics::EMBEDDINGS).expect("subscriber");
    let payload: Vec<f32> = (0..256 * 32).map(|i| i as f32 * 0.5).collect();
    let t0 = Instant::now();
    loop {
        p.publish(&embedding(0), &payload).expect("publish");
        if s.recv_timeout(Duration::from_millis(500)).expect("recv").is_some() {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "never connected");
    }
    while s.try_recv().expect("drain").is_some() {}
    let t1 = Instant::now();
    for seq in 1..=40 {
        p.publish(&embedding(seq), &payload).expect("publish");
    }
    let mut got = 0;
    while got < 40 && t1.elapsed() < Duration::from_secs(8) {
        if let Some(m) = s.recv_timeout(Duration::from_millis(200)).expect("recv") {
            assert_eq!(m.payload(), payload.as_slice(), "keyframe {} changed", m.header().header.seq);
            got += 1;
        }
    }
    (got, t1.elapsed().as_secs_f64())
}

#[test]
fn between_sessions_of_one_host_large_payloads_go_through_shared_memory() {
    // The link alone first: once shared memory is on in a process, it stays on.
    let (got, took) = keyframes_across_a_slow_link(false);
    assert!(got < 40, "all 40 crossed the 48 KB/s link alone in {took:.1} s: the test shows nothing");
    // zenoh agrees on shared memory when a session opens; on a loaded machine that
    // occasionally falls back to the link (1 run in 4 beside a CI run here), so up to three
    // pairs of sessions are tried.
    let mut tries = vec![];
    while tries.len() < 3 && tries.last().is_none_or(|&(got, _)| got < 40) {
        tries.push(keyframes_across_a_slow_link(true));
    }
    let &(got, took) = tries.last().expect("a try");
    assert_eq!(got, 40, "with shared memory, never all 40 within 8 s: {tries:?} (keyframes, seconds)");
    eprintln!("40 keyframes of 32 KB over a 48 KB/s link: in {took:.1} s with shared memory (try {})", tries.len());
}
