//! A TCP proxy standing in for the network between two zenoh sessions: it can be cut,
//! throttled, and made to flip a bit in what it carries.

// Shared by two test binaries, each using part of it.
#![allow(dead_code)]

use std::io::Read;
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Bytes to look for in what the publisher sends; the first chunk read that holds them has
/// one bit flipped, once.
pub type Flip = Arc<Mutex<Option<Vec<u8>>>>;

/// Forwards every connection made to `port` to `upstream` until [`Proxy::cut`].
pub struct Proxy {
    pub port: u16,
    open: Arc<Mutex<Vec<TcpStream>>>,
}

impl Proxy {
    pub fn start(upstream: u16) -> Self {
        Self::throttled(upstream, None)
    }

    /// A proxy carrying at most `bytes_per_s` each way, where given.
    pub fn throttled(upstream: u16, bytes_per_s: Option<f64>) -> Self {
        Self::with(upstream, bytes_per_s, Flip::default())
    }

    pub fn with(upstream: u16, bytes_per_s: Option<f64>, flip: Flip) -> Self {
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
                pipe(down, up, bytes_per_s, Flip::default());
                pipe(u2, d2, bytes_per_s, flip.clone());
            }
        });
        Self { port, open }
    }

    /// Breaks every connection made so far (both directions); later ones are forwarded again.
    pub fn cut(&self) -> usize {
        let mut open = self.open.lock().expect("proxy list");
        for s in open.iter() {
            let _ = s.shutdown(Shutdown::Both);
        }
        let n = open.len();
        open.clear();
        n
    }
}

fn pipe(mut from: TcpStream, mut to: TcpStream, bytes_per_s: Option<f64>, flip: Flip) {
    std::thread::spawn(move || {
        let mut buf = [0u8; 4 * 1024];
        let (t0, mut sent) = (Instant::now(), 0usize);
        while let Ok(n) = from.read(&mut buf) {
            if let Ok(mut f) = flip.lock() {
                if let Some(at) = f.as_ref().and_then(|pat| buf[..n].windows(pat.len()).position(|w| w == pat.as_slice())) {
                    buf[at + 1] ^= 0x01;
                    *f = None;
                }
            }
            if n == 0 || std::io::Write::write_all(&mut to, &buf[..n]).is_err() {
                break;
            }
            sent += n;
            if let Some(rate) = bytes_per_s {
                let due = Duration::from_secs_f64(sent as f64 / rate);
                if let Some(wait) = due.checked_sub(t0.elapsed()) {
                    std::thread::sleep(wait);
                }
            }
        }
        let _ = to.shutdown(Shutdown::Both);
    });
}
