//! zenoh command topics get back what a broken link lost: a TCP proxy between two sessions
//! is cut in the middle of a stream of goals, the subscriber's session reconnects through
//! it, and every goal arrives once and in order.

use messages::{topics, Goal, Header};
use std::io::Read;
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use transport::{Backend, Context, PublisherOptions, ZenohConfig};

/// Forwards every connection made to `port` to `upstream` until [`Proxy::cut`].
struct Proxy {
    port: u16,
    open: Arc<Mutex<Vec<TcpStream>>>,
}

impl Proxy {
    fn start(upstream: u16) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").expect("proxy listener");
        let port = listener.local_addr().expect("proxy port").port();
        let open: Arc<Mutex<Vec<TcpStream>>> = Arc::default();
        let keep = open.clone();
        std::thread::spawn(move || {
            for down in listener.incoming() {
                let Ok(down) = down else { continue };
                let Ok(up) = TcpStream::connect(("127.0.0.1", upstream)) else { continue };
                let (Ok(d2), Ok(u2), Ok(d3), Ok(u3)) = (down.try_clone(), up.try_clone(), down.try_clone(), up.try_clone()) else { continue };
                keep.lock().expect("proxy list").extend([d3, u3]);
                pipe(down, up);
                pipe(u2, d2);
            }
        });
        Self { port, open }
    }

    /// Breaks every connection made so far (both directions); later ones are forwarded again.
    fn cut(&self) -> usize {
        let mut open = self.open.lock().expect("proxy list");
        for s in open.iter() {
            let _ = s.shutdown(Shutdown::Both);
        }
        let n = open.len();
        open.clear();
        n
    }
}

fn pipe(mut from: TcpStream, mut to: TcpStream) {
    std::thread::spawn(move || {
        let mut buf = [0u8; 16 * 1024];
        while let Ok(n) = from.read(&mut buf) {
            if n == 0 || std::io::Write::write_all(&mut to, &buf[..n]).is_err() {
                break;
            }
        }
        let _ = to.shutdown(Shutdown::Both);
    });
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map(|a| a.port()).expect("free port")
}

fn goal(id: u64) -> Goal {
    Goal { header: Header { seq: id, ..Default::default() }, goal_id: id, position_m: [id as f64, 0.5] }
}

#[test]
fn commands_published_while_a_link_is_down_arrive_once_in_order_after_it_is_back() {
    let stack = format!("t{}-recover", std::process::id() % 100_000);
    let port = free_port();
    let proxy = Proxy::start(port);
    let listen = format!("tcp/127.0.0.1:{port}");
    let via_proxy = format!("tcp/127.0.0.1:{}", proxy.port);
    let a = Context::new(&Backend::Zenoh(ZenohConfig::peer(&[&listen], &[])), &stack, "pub").expect("pub ctx");
    let b = Context::new(&Backend::Zenoh(ZenohConfig::peer(&[], &[&via_proxy])), &stack, "sub").expect("sub ctx");
    let mut p = a.publisher(topics::GOAL, PublisherOptions::default()).expect("publisher");
    let s = b.subscriber(topics::GOAL).expect("subscriber");
    let recv = |within: Duration| s.recv_timeout(within).expect("recv").map(|m| m.header().goal_id);

    // Connected once goal 0 (sent until one arrives) is through.
    let t0 = Instant::now();
    loop {
        p.publish(&goal(0), &[]).expect("publish");
        if recv(Duration::from_millis(50)).is_some() {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "never connected");
    }
    while s.try_recv().expect("drain").is_some() {}
    for id in 1..=20 {
        p.publish(&goal(id), &[]).expect("publish");
    }
    let mut before = vec![];
    while before.len() < 20 {
        before.push(recv(Duration::from_secs(5)).expect("goals 1-20 over the intact link"));
    }
    assert_eq!(before, (1..=20).collect::<Vec<_>>());

    // Goals 21-40 go out while the link is broken: zenoh has no route for them.
    assert!(proxy.cut() >= 2, "the proxy carried no connection");
    for id in 21..=40 {
        p.publish(&goal(id), &[]).expect("publish");
    }
    // Then one goal every 50 ms until the session has reconnected and anything arrives.
    let (mut last, mut got) = (40, vec![]);
    let t1 = Instant::now();
    while got.is_empty() {
        assert!(t1.elapsed() < Duration::from_secs(20), "the link never came back");
        last += 1;
        p.publish(&goal(last), &[]).expect("publish");
        got.extend(recv(Duration::from_millis(50)));
    }
    while got.last() != Some(&last) {
        match recv(Duration::from_secs(5)) {
            Some(id) => got.push(id),
            None => break,
        }
    }
    assert_eq!(got, (21..=last).collect::<Vec<_>>(), "after the cut");
    assert_eq!(s.unrecovered(), 0);
}
