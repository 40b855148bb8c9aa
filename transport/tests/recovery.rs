//! zenoh command topics get back what a broken link lost: a TCP proxy between two sessions
//! is cut in the middle of a stream of goals, the subscriber's session reconnects through
//! it, and every goal arrives once and in order, whether later goals reveal the gap or
//! nothing is published after it (the publisher's heartbeat does).

use messages::{topics, Goal, Header};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use transport::{Backend, Context, PublisherOptions, ZenohConfig};

#[path = "common/proxy.rs"]
mod proxy;
use proxy::{Flip, Proxy};

mod common;
use common::{embedding, free_port};

/// An embeddings publisher listening on `port` and a subscriber reaching it through `proxy`.
/// Both ends on this host would share memory and bypass the proxy standing in for the network.
fn link_only(cfg: ZenohConfig) -> ZenohConfig {
    ZenohConfig { shared_memory: false, ..cfg }
}

fn embeddings_through(
    stack: &str,
    port: u16,
    proxy: &Proxy,
) -> (Context, Context, transport::Publisher<messages::KeyframeEmbeddingHeader>, transport::Subscriber<messages::KeyframeEmbeddingHeader>) {
    let a = Context::new(&Backend::Zenoh(link_only(ZenohConfig::peer(&[&format!("tcp/127.0.0.1:{port}")], &[]))), stack, "pub").expect("pub ctx");
    let b = Context::new(&Backend::Zenoh(link_only(ZenohConfig::peer(&[], &[&format!("tcp/127.0.0.1:{}", proxy.port)]))), stack, "sub").expect("sub ctx");
    let p = a.publisher(topics::EMBEDDINGS, PublisherOptions { max_payload: 1 << 22 }).expect("publisher");
    let s = b.subscriber(topics::EMBEDDINGS).expect("subscriber");
    (a, b, p, s)
}

fn goal(id: u64) -> Goal {
    Goal { header: Header { seq: id, ..Default::default() }, goal_id: id, position_m: [id as f64, 0.5] }
}

/// A publisher session and a subscriber session that reaches it through a proxy.
struct Link {
    // Fields drop in order: the endpoints before their sessions.
    p: transport::Publisher<Goal>,
    s: transport::Subscriber<Goal>,
    _b: Context,
    _a: Context,
    proxy: Proxy,
}

impl Link {
    fn new(name: &str) -> Self {
        Self::with_acl(name, false)
    }

    /// With `acl`, both sessions run the access control a bridge configures: the publisher
    /// accepts no puts from the network, the subscriber only the goal topic's.
    fn with_acl(name: &str, acl: bool) -> Self {
        let stack = format!("t{}-{name}", std::process::id() % 100_000);
        let port = free_port();
        let proxy = Proxy::start(port);
        let listen = format!("tcp/127.0.0.1:{port}");
        let via_proxy = format!("tcp/127.0.0.1:{}", proxy.port);
        let (mut pub_cfg, mut sub_cfg) = (link_only(ZenohConfig::peer(&[&listen], &[])), link_only(ZenohConfig::peer(&[], &[&via_proxy])));
        if acl {
            pub_cfg.accept_puts = Some(vec![]);
            sub_cfg.accept_puts = Some(transport::acl_put_keys(&stack, &[topics::GOAL.name]));
        }
        let a = Context::new(&Backend::Zenoh(pub_cfg), &stack, "pub").expect("pub ctx");
        let b = Context::new(&Backend::Zenoh(sub_cfg), &stack, "sub").expect("sub ctx");
        let p = a.publisher(topics::GOAL, PublisherOptions::default()).expect("publisher");
        let s = b.subscriber(topics::GOAL).expect("subscriber");
        let mut link = Self { p, s, _b: b, _a: a, proxy };
        // Connected once goal 0 (sent until one arrives) is through.
        let t0 = Instant::now();
        loop {
            link.send(0);
            if link.recv(Duration::from_millis(50)).is_some() {
                break;
            }
            assert!(t0.elapsed() < Duration::from_secs(10), "never connected");
        }
        while link.s.try_recv().expect("drain").is_some() {}
        link
    }

    fn send(&mut self, id: u64) {
        self.p.publish(&goal(id), &[]).expect("publish");
    }

    fn recv(&self, within: Duration) -> Option<u64> {
        self.s.recv_timeout(within).expect("recv").map(|m| m.header().goal_id)
    }

    /// Goals 1-20 over the intact link, then 21-40 while it is cut: zenoh has no route for
    /// those.
    fn send_then_cut(&mut self) {
        for id in 1..=20 {
            self.send(id);
        }
        let mut before = vec![];
        while before.len() < 20 {
            before.push(self.recv(Duration::from_secs(5)).expect("goals 1-20 over the intact link"));
        }
        assert_eq!(before, (1..=20).collect::<Vec<_>>());
        assert!(self.proxy.cut() >= 2, "the proxy carried no connection");
        for id in 21..=40 {
            self.send(id);
        }
    }
}

#[test]
fn commands_published_while_a_link_is_down_arrive_once_in_order_after_it_is_back() {
    let mut link = Link::new("recover");
    link.send_then_cut();
    // Then one goal every 50 ms until the session has reconnected and anything arrives.
    let (mut last, mut got) = (40, vec![]);
    let t1 = Instant::now();
    while got.is_empty() {
        assert!(t1.elapsed() < Duration::from_secs(20), "the link never came back");
        last += 1;
        link.send(last);
        got.extend(link.recv(Duration::from_millis(50)));
    }
    while got.last() != Some(&last) {
        match link.recv(Duration::from_secs(5)) {
            Some(id) => got.push(id),
            None => break,
        }
    }
    assert_eq!(got, (21..=last).collect::<Vec<_>>(), "after the cut");
    assert_eq!(link.s.unrecovered(), 0);
}

#[test]
fn commands_lost_at_the_end_of_a_burst_arrive_without_a_later_one() {
    tail_comes_back(Link::new("tail"));
}

/// The same between sessions with a bridge's access control: the publisher's heartbeat, on
/// a verbatim `@heartbeat` key, must be let out and in (`**` alone matches no verbatim chunk,
/// and a lost tail would never come back through a bridge).
#[test]
fn commands_lost_at_the_end_of_a_burst_come_back_through_access_controlled_sessions() {
    tail_comes_back(Link::with_acl("tail-acl", true));
}

fn tail_comes_back(mut link: Link) {
    link.send_then_cut();
    // Nothing more is published: only the heartbeat tells the subscriber it is behind.
    let mut got = vec![];
    let t1 = Instant::now();
    while got.last() != Some(&40) && t1.elapsed() < Duration::from_secs(20) {
        got.extend(link.recv(Duration::from_millis(100)));
    }
    assert_eq!(got, (21..=40).collect::<Vec<_>>(), "after the cut, with nothing published after it");
    assert_eq!(link.s.unrecovered(), 0);
}

/// Keyframe embeddings (32 KB each, as the patch encoder makes them) lost while the link was
/// cut come back over a link so slow that their replies take longer than a recovery waits
/// for silence (10 s): the ask runs while replies keep coming, and the subscriber gets every
/// keyframe once and in order. A recovery that gave up after 10 s in all, or took its first
/// answer as complete, would count part of them lost.
#[test]
fn keyframes_lost_in_a_cut_come_back_over_a_link_slower_than_the_recovery_waits() {
    let stack = format!("t{}-slow", std::process::id() % 100_000);
    let port = free_port();
    let proxy = Proxy::throttled(port, Some(96.0 * 1024.0));
    let (_a, _b, mut p, s) = embeddings_through(&stack, port, &proxy);
    let payload = vec![0.25f32; 256 * 32];
    let mut send = |seq: u64| p.publish(&embedding(seq), &payload).expect("publish");
    let recv = |within: Duration| s.recv_timeout(within).expect("recv").map(|m| m.header().header.seq);
    let t0 = Instant::now();
    loop {
        send(0);
        if recv(Duration::from_millis(500)).is_some() {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "never connected");
    }
    while s.try_recv().expect("drain").is_some() {}
    assert!(proxy.cut() >= 2, "the proxy carried no connection");
    let n = 40;
    for seq in 1..=n {
        send(seq);
    }
    // The next keyframe, once the session is back, reveals the gap.
    let (mut got, t1) = (vec![], Instant::now());
    let mut last = n;
    while got.is_empty() {
        assert!(t1.elapsed() < Duration::from_secs(30), "the link never came back");
        last += 1;
        send(last);
        got.extend(recv(Duration::from_millis(500)));
    }
    while got.last() != Some(&last) {
        match recv(Duration::from_secs(30)) {
            Some(seq) => got.push(seq),
            None => break,
        }
    }
    let took = t1.elapsed();
    assert_eq!(got, (1..=last).collect::<Vec<_>>(), "every keyframe of the cut, once and in order ({:.1} s)", took.as_secs_f64());
    assert_eq!(s.unrecovered(), 0);
    eprintln!("{n} keyframes of 32 KB lost in a cut came back over a 96 KB/s link in {:.1} s", took.as_secs_f64());
}

/// A keyframe whose bytes are changed on the way (one bit, inside its payload, where TCP's
/// checksum cannot see it: the sender wrote it so) is dropped by its CRC and comes back from
/// the publisher's history: the subscriber gets every keyframe once, in order and intact.
#[test]
fn a_keyframe_changed_on_the_way_is_dropped_and_sent_again_intact() {
    let stack = format!("t{}-crc", std::process::id() % 100_000);
    let port = free_port();
    // Keyframe 5's payload is 1234.5 throughout; the others 0.25.
    let marked = 1234.5f32;
    let pattern: Vec<u8> = std::iter::repeat_n(marked.to_le_bytes(), 16).flatten().collect();
    let flip: Flip = Arc::new(Mutex::new(None));
    let proxy = Proxy::with(port, None, flip.clone());
    let (_a, _b, mut p, s) = embeddings_through(&stack, port, &proxy);
    let value = |seq: u64| if seq == 5 { marked } else { 0.25 };
    let mut send = |seq: u64| p.publish(&embedding(seq), &vec![value(seq); 256 * 32]).expect("publish");
    let t0 = Instant::now();
    loop {
        send(0);
        if s.recv_timeout(Duration::from_millis(200)).expect("recv").is_some() {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "never connected");
    }
    while s.try_recv().expect("drain").is_some() {}
    *flip.lock().expect("flip") = Some(pattern);
    let n = 10;
    for seq in 1..=n {
        send(seq);
    }
    let mut got = vec![];
    while let Some(m) = s.recv_timeout(Duration::from_secs(10)).expect("recv") {
        let seq = m.header().header.seq;
        assert!(m.payload().iter().all(|&v| v == value(seq)), "keyframe {seq} arrived changed");
        got.push(seq);
        if seq == n {
            break;
        }
    }
    assert!(flip.lock().expect("flip").is_none(), "the proxy never saw keyframe 5's payload");
    assert_eq!(got, (1..=n).collect::<Vec<_>>(), "every keyframe once and in order");
    assert_eq!(s.rejected(), 1, "the changed copy was dropped");
    assert_eq!(s.unrecovered(), 0);
}

/// A sample sealed for one topic that arrives under another topic's key (as a pose once
/// reached a monitor on `planner/actions` after a link came back) is dropped and counted,
/// never delivered; the same bytes from a foreign publisher, with no seal, are delivered.
#[test]
fn a_sample_under_another_topics_key_is_dropped() {
    use zenoh::Wait;
    let stack = format!("t{}-key", std::process::id() % 100_000);
    let port = free_port();
    let listen = format!("tcp/127.0.0.1:{port}");
    let a = Context::new(&Backend::Zenoh(ZenohConfig::peer(&[&listen], &[])), &stack, "pub").expect("pub ctx");
    let b = Context::new(&Backend::Zenoh(ZenohConfig::peer(&[], &[&listen])), &stack, "sub").expect("sub ctx");
    let mut p = a.publisher(topics::GOAL, PublisherOptions::default()).expect("publisher");
    let other = messages::Topic::<Goal>::command("test/other_goals");
    let s = b.subscriber(other).expect("subscriber");
    let mut cfg = zenoh::Config::default();
    cfg.insert_json5("mode", "\"client\"").expect("cfg");
    cfg.insert_json5("connect/endpoints", &format!("[\"{listen}\"]")).expect("cfg");
    let raw = zenoh::open(cfg).wait().expect("raw session");
    let sent = raw.declare_subscriber(format!("vnt/{stack}/{}", topics::GOAL.name)).wait().expect("raw subscriber");
    // What the publisher puts on the goal topic, payload and attachment as they travel.
    let t0 = Instant::now();
    let sample = loop {
        p.publish(&goal(1), &[]).expect("publish");
        if let Ok(Some(sample)) = sent.recv_timeout(Duration::from_millis(100)) {
            break sample;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "never connected");
    };
    let (payload, attachment) = (sample.payload().to_bytes().into_owned(), sample.attachment().map(|a| a.to_bytes().into_owned()));
    assert!(attachment.is_some(), "the publisher seals its samples");
    let key = format!("vnt/{stack}/{}", other.name);
    // Bare copies until one arrives: the subscriber is routed.
    let t1 = Instant::now();
    loop {
        raw.put(&key, payload.clone()).wait().expect("put");
        if s.recv_timeout(Duration::from_millis(100)).expect("recv").is_some() {
            break;
        }
        assert!(t1.elapsed() < Duration::from_secs(10), "a bare copy never arrived");
    }
    while s.try_recv().expect("drain").is_some() {}
    // The sealed copy under the wrong key, then a bare one: the second arriving says the
    // first did too (one publisher, one key, in order).
    raw.put(&key, payload.clone()).attachment(attachment.unwrap_or_default()).wait().expect("put");
    raw.put(&key, payload).wait().expect("put");
    let m = s.recv_timeout(Duration::from_secs(5)).expect("recv").expect("the bare copy after the sealed one");
    assert_eq!(m.header().goal_id, 1);
    assert!(s.try_recv().expect("recv").is_none(), "a goal sealed for {} was delivered on {}", topics::GOAL.name, other.name);
    assert_eq!(s.rejected(), 1, "the mis-keyed copy is counted");
}
