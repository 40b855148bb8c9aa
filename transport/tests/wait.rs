//! How an iceoryx2 context waits: on its topics' doorbells, a ring after the caller's last
//! look ending the next wait at once, and the busy-polling mode (`set_spin`).

use messages::{topics, Goal, Header};
use std::time::{Duration, Instant};
use transport::{Backend, Context, PublisherOptions};

static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

fn unique_stack(tag: &str) -> String {
    format!("w{}-{}-{}", std::process::id() % 100_000, tag, NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed))
}

fn contexts(tag: &str) -> (Context, Context) {
    let stack = unique_stack(tag);
    (Context::new(&Backend::Iceoryx2, &stack, "pub").expect("pub ctx"), Context::new(&Backend::Iceoryx2, &stack, "sub").expect("sub ctx"))
}

fn goal(id: u64) -> Goal {
    Goal { header: Header { seq: id, ..Default::default() }, goal_id: id, position_m: [id as f64, 0.0] }
}

#[test]
fn a_sample_sent_after_the_callers_drain_wakes_the_next_wait() {
    let (a, b) = contexts("late");
    let mut p = a.publisher(topics::GOAL, PublisherOptions::default()).expect("publisher");
    let s = b.subscriber(topics::GOAL).expect("subscriber");
    p.publish(&goal(1), &[]).expect("publish");
    assert!(b.wait(Duration::from_secs(2)).expect("wait"));
    assert_eq!(s.try_recv().expect("recv").expect("goal 1").header().goal_id, 1);
    assert!(s.try_recv().expect("recv").is_none());
    // Goal 2 lands after the drain and before the next wait, which must report it at once
    // instead of sleeping to the timeout.
    p.publish(&goal(2), &[]).expect("publish");
    let t0 = Instant::now();
    assert!(b.wait(Duration::from_secs(5)).expect("wait"), "the wait slept through a queued sample");
    assert!(t0.elapsed() < Duration::from_secs(4));
    assert_eq!(s.try_recv().expect("recv").expect("goal 2").header().goal_id, 2);
}

#[test]
fn an_undrained_subscriber_does_not_wake_later_waits() {
    let (a, b) = contexts("undrained");
    let mut p = a.publisher(topics::GOAL, PublisherOptions::default()).expect("publisher");
    let s = b.subscriber(topics::GOAL).expect("subscriber");
    p.publish(&goal(1), &[]).expect("publish");
    assert!(b.wait(Duration::from_secs(2)).expect("wait"));
    // Not drained: later waits sleep until there is news, so a node that reads a topic only
    // now and then does not spin.
    assert!(!b.wait(Duration::from_millis(100)).expect("wait"));
    p.publish(&goal(2), &[]).expect("publish");
    assert!(b.wait(Duration::from_secs(2)).expect("wait"));
    let ids: Vec<u64> = std::iter::from_fn(|| s.try_recv().expect("recv").map(|m| m.header().goal_id)).collect();
    assert_eq!(ids, vec![1, 2]);
}

#[test]
fn a_wait_over_several_topics_wakes_on_each() {
    let (a, b) = contexts("several");
    let mut goals = a.publisher(topics::GOAL, PublisherOptions::default()).expect("publisher");
    let mut poses = a.publisher(topics::ROBOT_POSE, PublisherOptions::default()).expect("publisher");
    let sg = b.subscriber(topics::GOAL).expect("subscriber");
    let sp = b.subscriber(topics::ROBOT_POSE).expect("subscriber");
    for round in 1..=3u64 {
        poses.publish(&messages::RobotPose { header: Header { seq: round, ..Default::default() }, ..Default::default() }, &[]).expect("pose");
        assert!(b.wait(Duration::from_secs(2)).expect("wait"), "round {round}: no wake-up for the pose");
        assert_eq!(sp.try_recv().expect("recv").expect("pose").header().header.seq, round);
        assert!(sg.try_recv().expect("recv").is_none());
        goals.publish(&goal(round), &[]).expect("goal");
        assert!(b.wait(Duration::from_secs(2)).expect("wait"), "round {round}: no wake-up for the goal");
        assert_eq!(sg.try_recv().expect("recv").expect("goal").header().goal_id, round);
    }
}

#[test]
fn a_spinning_wait_returns_on_a_sample_and_times_out_without_one() {
    let stack = unique_stack("spin");
    let b = Context::new(&Backend::Iceoryx2, &stack, "sub").expect("sub ctx");
    b.set_spin(true);
    let s = b.subscriber(topics::GOAL).expect("subscriber");
    let t0 = Instant::now();
    assert!(!b.wait(Duration::from_millis(50)).expect("wait"));
    assert!(t0.elapsed() >= Duration::from_millis(50));
    // The publisher lives until everything is read: iceoryx2 drops the queued samples of a
    // publisher that is gone.
    let (done, read) = std::sync::mpsc::channel::<()>();
    let publisher = std::thread::spawn(move || {
        let a = Context::new(&Backend::Iceoryx2, &stack, "pub").expect("pub ctx");
        let mut p = a.publisher(topics::GOAL, PublisherOptions::default()).expect("publisher");
        std::thread::sleep(Duration::from_millis(30));
        for id in 1..=200 {
            p.publish(&goal(id), &[]).expect("publish");
        }
        let _ = read.recv_timeout(Duration::from_secs(10));
    });
    let mut got = vec![];
    let t0 = Instant::now();
    while got.len() < 200 && t0.elapsed() < Duration::from_secs(10) {
        if b.wait(Duration::from_secs(1)).expect("wait") {
            got.extend(std::iter::from_fn(|| s.try_recv().expect("recv").map(|m| m.header().goal_id)));
        }
    }
    let _ = done.send(());
    publisher.join().expect("publisher thread");
    assert_eq!(got, (1..=200).collect::<Vec<_>>());
}

#[test]
fn a_dropped_subscriber_leaves_the_wait_working() {
    let (a, b) = contexts("dropped");
    let mut p = a.publisher(topics::GOAL, PublisherOptions::default()).expect("publisher");
    let gone = b.subscriber(topics::GOAL).expect("subscriber");
    p.publish(&goal(1), &[]).expect("publish");
    assert!(b.wait(Duration::from_secs(2)).expect("wait"));
    drop(gone);
    assert!(!b.wait(Duration::from_millis(50)).expect("wait with no subscriber left"));
    let s = b.subscriber(topics::GOAL).expect("subscriber");
    p.publish(&goal(2), &[]).expect("publish");
    assert!(b.wait(Duration::from_secs(2)).expect("wait"));
    assert_eq!(s.latest().expect("recv").expect("goal").header().goal_id, 2);
}

fn thread_cpu() -> Duration {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid timespec for the call to write.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

#[test]
fn a_subscribers_own_wait_spins_with_its_context() {
    let (a, b) = contexts("subspin");
    let mut p = a.publisher(topics::GOAL, PublisherOptions::default()).expect("publisher");
    let s = b.subscriber(topics::GOAL).expect("subscriber");
    let idle = |ctx: &Context, spin: bool| {
        ctx.set_spin(spin);
        let (cpu, t0) = (thread_cpu(), Instant::now());
        assert!(s.recv_timeout(Duration::from_millis(200)).expect("recv").is_none());
        (thread_cpu() - cpu, t0.elapsed())
    };
    let (cpu, wall) = idle(&b, false);
    assert!(wall >= Duration::from_millis(200) && cpu < Duration::from_millis(20), "a sleeping wait used {cpu:?} of CPU in {wall:?}");
    let (cpu, wall) = idle(&b, true);
    assert!(wall >= Duration::from_millis(200) && cpu >= wall / 4, "a spinning wait used only {cpu:?} of CPU in {wall:?}");
    // And it still hands over what arrives.
    p.publish(&goal(3), &[]).expect("publish");
    assert_eq!(s.recv_timeout(Duration::from_secs(2)).expect("recv").expect("goal 3").header().goal_id, 3);
}
