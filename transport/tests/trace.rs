//! Hop tracing (`VNT_HOP_TRACE`): every publication and receipt of a context is written to
//! its trace once the context and its ports are gone, on one clock for all processes, so a
//! message's hop is its receipt minus its publication. The only test of this binary: it sets
//! the variable for the whole process.

use messages::{topics, DepthFrameHeader, Header, RobotPose};
use std::time::Duration;
use transport::trace::{read_trace, Event};
use transport::{Backend, Context, PublisherOptions};

#[test]
fn publications_and_receipts_are_traced_and_match_across_contexts() {
    let dir = std::env::temp_dir().join(format!("vnt-trace-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::env::set_var(transport::trace::ENV, &dir);
    let stack = format!("trace{}", std::process::id());
    {
        let a = Context::new(&Backend::Iceoryx2, &stack, "cam").expect("ctx");
        let b = Context::new(&Backend::Iceoryx2, &stack, "ctl").expect("ctx");
        let mut poses = a.publisher(topics::ROBOT_POSE, PublisherOptions::default()).expect("publisher");
        let mut depth = a.publisher(topics::DEPTH, PublisherOptions { max_payload: 64 }).expect("publisher");
        let sp = b.subscriber(topics::ROBOT_POSE).expect("subscriber");
        let sd = b.subscriber(topics::DEPTH).expect("subscriber");
        for seq in 1..=3u64 {
            poses.publish(&RobotPose { header: Header { seq, stamp_ns: 100 + seq, ..Default::default() }, ..Default::default() }, &[]).expect("pose");
            let got = sp.recv_timeout(Duration::from_secs(2)).expect("recv").expect("pose");
            assert_eq!(got.header().header.seq, seq);
        }
        let frame = DepthFrameHeader { header: Header { seq: 9, stamp_ns: 900, ..Default::default() }, ..Default::default() };
        // A slow payload write is the publisher's, not the hop's.
        depth
            .publish_with(&frame, 64, |d| {
                std::thread::sleep(Duration::from_millis(20));
                d.fill(1.0);
            })
            .expect("depth");
        assert!(sd.recv_timeout(Duration::from_secs(2)).expect("recv").is_some());
        // Gone before the traces are written: the ports hold the trace open.
        drop((a, b));
    }
    let mut files: Vec<_> = std::fs::read_dir(&dir).expect("trace dir").flatten().map(|e| e.path()).collect();
    files.sort();
    assert_eq!(files.len(), 2, "{files:?}");
    let traces: Vec<_> = files.iter().map(|f| read_trace(f).expect("trace")).collect();
    let (cam, ctl) = (&traces[0], &traces[1]);
    assert_eq!((cam.0.as_str(), ctl.0.as_str()), ("cam", "ctl"));
    let sent: Vec<_> = cam.1.iter().filter(|r| r.event == Event::Publish).collect();
    let got: Vec<_> = ctl.1.iter().filter(|r| r.event == Event::Receive).collect();
    assert_eq!(
        sent.iter().map(|r| (r.topic.as_str(), r.seq, r.stamp_ns)).collect::<Vec<_>>(),
        got.iter().map(|r| (r.topic.as_str(), r.seq, r.stamp_ns)).collect::<Vec<_>>()
    );
    assert_eq!(sent.iter().map(|r| r.seq).collect::<Vec<_>>(), vec![1, 2, 3, 9]);
    for (s, g) in sent.iter().zip(&got) {
        assert!(s.start_ns <= s.at_ns && s.at_ns <= g.at_ns, "{s:?} then {g:?}");
        assert!(g.at_ns - s.at_ns < 1_000_000_000, "a hop of {} ns", g.at_ns - s.at_ns);
    }
    let d = sent[3];
    assert!(d.at_ns - d.start_ns >= 20_000_000, "the write is timed apart: {d:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
