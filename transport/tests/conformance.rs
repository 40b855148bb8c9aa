//! The same transport tests on every backend: iceoryx2 (shared memory) and zenoh (TCP on
//! loopback, two sessions).

use messages::{topics, CameraIntrinsics, DepthFrameHeader, Goal, Header, Name32, Pose3, Topic};
use std::time::{Duration, Instant};
use transport::{Backend, Context, PublisherOptions, TransportError, ZenohConfig};

static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// A stack name no other test (or test run) uses.
fn unique_stack(tag: &str) -> String {
    format!("t{}-{}-{}", std::process::id() % 100_000, tag, NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed))
}

mod common;
use common::free_port;

#[derive(Clone, Copy, Debug)]
enum Kind {
    Ipc,
    Zenoh,
}

/// A publishing and a subscribing context on the same stack.
fn pair(kind: Kind, stack: &str) -> (Context, Context) {
    match kind {
        Kind::Ipc => (Context::new(&Backend::Iceoryx2, stack, "pub").expect("pub ctx"), Context::new(&Backend::Iceoryx2, stack, "sub").expect("sub ctx")),
        Kind::Zenoh => {
            let port = free_port();
            let ep = format!("tcp/127.0.0.1:{port}");
            let a = Context::new(&Backend::Zenoh(ZenohConfig::peer(&[&ep], &[])), stack, "pub").expect("pub ctx");
            let b = Context::new(&Backend::Zenoh(ZenohConfig::peer(&[], &[&ep])), stack, "sub").expect("sub ctx");
            (a, b)
        }
    }
}

fn sized_header(seq: u64, width: u32, height: u32) -> DepthFrameHeader {
    DepthFrameHeader {
        header: Header { seq, stamp_ns: 1_000 + seq, frame_id: Name32::new("camera_optical") },
        intrinsics: CameraIntrinsics { width, height, fx: 95.2, fy: 95.2, cx: width as f64 / 2.0, cy: height as f64 / 2.0 },
        world_from_camera: Pose3::planar(1.0, 2.0, 0.6, 0.5),
    }
}

fn frame_header(seq: u64) -> DepthFrameHeader {
    sized_header(seq, 272, 160)
}

const N: usize = 160 * 272;

/// Publishes `make(i)` until the subscriber has something (zenoh needs a moment to route a
/// new subscription; iceoryx2 connects at once), then returns how many were sent.
fn publish_until_received<T: transport::Message>(
    pubr: &mut transport::Publisher<T>,
    sub: &transport::Subscriber<T>,
    header: &T,
    payload: &[f32],
) -> transport::Received<T> {
    let t0 = Instant::now();
    loop {
        pubr.publish(header, payload).expect("publish");
        if let Some(m) = sub.recv_timeout(Duration::from_millis(50)).expect("recv") {
            return m;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "nothing received on {} within 10 s", sub.topic());
    }
}

fn depth_roundtrip(kind: Kind) {
    let stack = unique_stack("rt");
    let (a, b) = pair(kind, &stack);
    let mut p = a.publisher(topics::DEPTH, PublisherOptions { max_payload: N }).expect("publisher");
    let s = b.subscriber(topics::DEPTH).expect("subscriber");
    let payload: Vec<f32> = (0..N).map(|i| (i % 1000) as f32 * 0.01).collect();
    let m = publish_until_received(&mut p, &s, &frame_header(7), &payload);
    assert_eq!(m.header(), &frame_header(7));
    assert_eq!(m.payload(), &payload[..]);
    assert_eq!(m.is_zero_copy(), matches!(kind, Kind::Ipc));
    // In-place writing gives the same bytes as copying.
    drop(m);
    std::thread::sleep(Duration::from_millis(50));
    while s.try_recv().expect("drain").is_some() {}
    p.publish_with(&frame_header(8), N, |dst| {
        for (i, x) in dst.iter_mut().enumerate() {
            *x = (i % 1000) as f32 * 0.01;
        }
    })
    .expect("publish_with");
    let m = s.recv_timeout(Duration::from_secs(5)).expect("recv").expect("frame 8");
    assert_eq!(m.header().header.seq, 8);
    assert_eq!(m.payload(), &payload[..]);
}

fn commands_arrive_in_order(kind: Kind) {
    let stack = unique_stack("cmd");
    let (a, b) = pair(kind, &stack);
    let mut p = a.publisher(topics::GOAL, PublisherOptions::default()).expect("publisher");
    let s = b.subscriber(topics::GOAL).expect("subscriber");
    let goal = |id: u64| Goal { header: Header { seq: id, ..Default::default() }, goal_id: id, position_m: [id as f64, 0.5] };
    // Wait until connected, then a burst of 100: all must arrive, in order.
    let first = publish_until_received(&mut p, &s, &goal(0), &[]);
    assert_eq!(first.header().goal_id, 0);
    while s.try_recv().expect("drain").is_some() {}
    for id in 1..=100 {
        p.publish(&goal(id), &[]).expect("publish");
    }
    let mut got = vec![];
    let t0 = Instant::now();
    while got.len() < 100 && t0.elapsed() < Duration::from_secs(10) {
        if let Some(m) = s.recv_timeout(Duration::from_millis(200)).expect("recv") {
            got.push(m.header().goal_id);
        }
    }
    assert_eq!(got, (1..=100).collect::<Vec<_>>());
}

fn streams_keep_the_latest(kind: Kind) {
    let stack = unique_stack("stream");
    let (a, b) = pair(kind, &stack);
    let mut p = a.publisher(topics::DEPTH, PublisherOptions { max_payload: 4 }).expect("publisher");
    let s = b.subscriber(topics::DEPTH).expect("subscriber");
    publish_until_received(&mut p, &s, &sized_header(0, 2, 2), &[1.0; 4]);
    for seq in 1..=50 {
        p.publish(&sized_header(seq, 2, 2), &[seq as f32; 4]).expect("publish");
    }
    // A stream may drop under congestion (zenoh drops at the sender), so the newest message
    // comes after a pause; the subscriber must then hold only a short queue ending in it.
    std::thread::sleep(Duration::from_millis(200));
    p.publish(&sized_header(51, 2, 2), &[51.0; 4]).expect("publish");
    std::thread::sleep(Duration::from_millis(300));
    let mut seqs = vec![];
    while let Some(m) = s.try_recv().expect("recv") {
        seqs.push(m.header().header.seq);
    }
    assert!(seqs.len() <= 2, "a stream queued {} samples: {seqs:?}", seqs.len());
    assert_eq!(seqs.last(), Some(&51));
}

fn stacks_are_isolated(kind: Kind) {
    let (s1, s2) = (unique_stack("iso"), unique_stack("iso"));
    let (a, _) = pair(kind, &s1);
    let (_, b) = pair(kind, &s2);
    let mut p = a.publisher(topics::GOAL, PublisherOptions::default()).expect("publisher");
    let s = b.subscriber(topics::GOAL).expect("subscriber");
    for _ in 0..10 {
        p.publish(&Goal::default(), &[]).expect("publish");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(s.recv_timeout(Duration::from_millis(300)).expect("recv").is_none(), "a message crossed stacks");
}

fn oversized_payload_is_an_error_naming_the_topic(kind: Kind) {
    let stack = unique_stack("big");
    let (a, _b) = pair(kind, &stack);
    let mut p = a.publisher(topics::DEPTH, PublisherOptions { max_payload: 16 }).expect("publisher");
    let err = p.publish(&frame_header(0), &[0.0; 17]).expect_err("17 > 16");
    assert!(matches!(err, TransportError::PayloadTooLarge { len: 17, max: 16, .. }), "{err}");
    assert!(err.to_string().contains("camera/depth"), "{err}");
}

fn wait_wakes_on_data(kind: Kind) {
    let stack = unique_stack("wait");
    let (a, b) = pair(kind, &stack);
    let mut p = a.publisher(topics::GOAL, PublisherOptions::default()).expect("publisher");
    let s = b.subscriber(topics::GOAL).expect("subscriber");
    publish_until_received(&mut p, &s, &Goal::default(), &[]);
    while s.try_recv().expect("drain").is_some() {}
    // Wake-ups left over from the connection phase are allowed (spurious); after them,
    // with nothing pending, the wait times out.
    let _ = b.wait(Duration::from_millis(10)).expect("wait");
    assert!(!b.wait(Duration::from_millis(100)).expect("wait"));
    p.publish(&Goal { goal_id: 9, ..Default::default() }, &[]).expect("publish");
    let t0 = Instant::now();
    let mut woke = false;
    while !woke && t0.elapsed() < Duration::from_secs(5) {
        woke = b.wait(Duration::from_secs(1)).expect("wait");
    }
    assert!(woke, "wait did not wake on a published goal");
    assert_eq!(s.try_recv().expect("recv").expect("goal").header().goal_id, 9);
}

fn renamed_topics_are_separate(kind: Kind) {
    let stack = unique_stack("remap");
    let (a, b) = pair(kind, &stack);
    let other: Topic<Goal> = topics::GOAL.renamed("robot2/planner/goal");
    let mut p = a.publisher(other, PublisherOptions::default()).expect("publisher");
    let s_other = b.subscriber(other).expect("subscriber");
    let s_default = b.subscriber(topics::GOAL).expect("subscriber");
    publish_until_received(&mut p, &s_other, &Goal { goal_id: 3, ..Default::default() }, &[]);
    assert!(s_default.recv_timeout(Duration::from_millis(200)).expect("recv").is_none());
}

macro_rules! conformance {
    ($($name:ident),*) => {
        mod iceoryx2 { $( #[test] fn $name() { super::$name(super::Kind::Ipc) } )* }
        mod zenoh { $( #[test] fn $name() { super::$name(super::Kind::Zenoh) } )* }
    };
}

conformance!(
    depth_roundtrip,
    commands_arrive_in_order,
    streams_keep_the_latest,
    stacks_are_isolated,
    oversized_payload_is_an_error_naming_the_topic,
    wait_wakes_on_data,
    renamed_topics_are_separate
);

#[test]
fn bad_stack_names_are_rejected() {
    for bad in ["", "has space", "a/b", &"x".repeat(33)] {
        let err = Context::new(&Backend::Iceoryx2, bad, "n").err().expect("rejected");
        assert!(matches!(err, TransportError::StackName(_)), "{bad:?}: {err}");
    }
}
