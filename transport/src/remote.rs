//! The zenoh backend: the same typed API over a zenoh session, with messages in the
//! `messages::codec` wire format under `vnt/<stack>/<topic>`.

use crate::{Message, Received, RecvInner, Result, TransportError};
use messages::{Qos, Topic};
use std::collections::VecDeque;
use std::marker::PhantomData;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

/// Explicit endpoints; multicast scouting is always off (robot networks rarely allow it,
/// and it makes tests see each other).
#[derive(Clone, Debug, Default)]
pub struct ZenohConfig {
    /// `peer` or `client`.
    pub mode: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// Certificates for `tls/HOST:PORT` endpoints (PEM files).
    pub tls: Option<TlsConfig>,
}

/// TLS on the remote link. The listening side presents `certificate` (its key in
/// `private_key`); the connecting side checks it against `root_ca`, including the name it
/// connected to. With `mutual`, the listener also demands a certificate signed by
/// `root_ca` from every peer, which then needs its own `certificate` and `private_key`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TlsConfig {
    pub root_ca: std::path::PathBuf,
    pub certificate: Option<std::path::PathBuf>,
    pub private_key: Option<std::path::PathBuf>,
    pub mutual: bool,
}

impl ZenohConfig {
    pub fn peer(listen: &[&str], connect: &[&str]) -> Self {
        Self { mode: "peer".into(), listen: listen.iter().map(|s| s.to_string()).collect(), connect: connect.iter().map(|s| s.to_string()).collect(), tls: None }
    }
    pub fn client(connect: &[&str]) -> Self {
        Self { mode: "client".into(), listen: vec![], connect: connect.iter().map(|s| s.to_string()).collect(), tls: None }
    }

    pub fn to_zenoh(&self) -> Result<zenoh::Config> {
        let zerr = |e: &dyn std::fmt::Display| TransportError::Zenoh { what: "config", msg: e.to_string() };
        let mut cfg = zenoh::Config::default();
        let mode = if self.mode.is_empty() { "peer" } else { self.mode.as_str() };
        if mode != "peer" && mode != "client" {
            return Err(TransportError::Zenoh { what: "config", msg: format!("mode {mode:?}: use peer or client") });
        }
        cfg.insert_json5("mode", &format!("{mode:?}")).map_err(|e| zerr(&e))?;
        cfg.insert_json5("scouting/multicast/enabled", "false").map_err(|e| zerr(&e))?;
        let list = |v: &[String]| format!("[{}]", v.iter().map(|s| format!("{s:?}")).collect::<Vec<_>>().join(","));
        // A node that names no listen endpoint listens nowhere. zenoh's peer default is a
        // random port on every interface, which gossip then advertises: the other side
        // autoconnects back and, for a moment, two links carry the session. A command
        // published while the redundant link is torn down can be lost (seen once as the
        // first goal of a burst missing in the conformance suite), and an open port no one
        // asked for is a door in from the network.
        cfg.insert_json5("listen/endpoints", &list(&self.listen)).map_err(|e| zerr(&e))?;
        if !self.connect.is_empty() {
            cfg.insert_json5("connect/endpoints", &list(&self.connect)).map_err(|e| zerr(&e))?;
            // Keep retrying peers that start later (launch order is not connection order).
            cfg.insert_json5("connect/timeout_ms", "-1").map_err(|e| zerr(&e))?;
            cfg.insert_json5("connect/exit_on_failure", "false").map_err(|e| zerr(&e))?;
        }
        let uses_tls = self.listen.iter().chain(&self.connect).any(|e| e.starts_with("tls/"));
        match &self.tls {
            Some(t) => {
                let file = |p: &std::path::Path, what: &'static str| -> Result<String> {
                    if !p.is_file() {
                        return Err(TransportError::Zenoh { what: "tls", msg: format!("{what} {}: no such file", p.display()) });
                    }
                    Ok(format!("{:?}", p.display().to_string()))
                };
                let set = |cfg: &mut zenoh::Config, key: &str, v: String| cfg.insert_json5(&format!("transport/link/tls/{key}"), &v).map_err(|e| zerr(&e));
                set(&mut cfg, "root_ca_certificate", file(&t.root_ca, "root CA")?)?;
                set(&mut cfg, "verify_name_on_connect", "true".into())?;
                set(&mut cfg, "enable_mtls", t.mutual.to_string())?;
                match (&t.certificate, &t.private_key) {
                    (Some(c), Some(k)) => {
                        let (c, k) = (file(c, "certificate")?, file(k, "private key")?);
                        if !self.listen.is_empty() {
                            set(&mut cfg, "listen_certificate", c.clone())?;
                            set(&mut cfg, "listen_private_key", k.clone())?;
                        }
                        if t.mutual {
                            set(&mut cfg, "connect_certificate", c)?;
                            set(&mut cfg, "connect_private_key", k)?;
                        }
                    }
                    (None, None) if !self.listen.is_empty() => return Err(TransportError::Zenoh { what: "tls", msg: "a TLS listener needs a certificate and its private key".into() }),
                    (None, None) if t.mutual => return Err(TransportError::Zenoh { what: "tls", msg: "mutual TLS needs this side's certificate and private key".into() }),
                    (None, None) => {}
                    _ => return Err(TransportError::Zenoh { what: "tls", msg: "give both the certificate and its private key".into() }),
                }
            }
            None if uses_tls => return Err(TransportError::Zenoh { what: "tls", msg: "tls/ endpoints need certificates (--tls-ca, and --tls-cert/--tls-key to listen)".into() }),
            None => {}
        }
        Ok(cfg)
    }
}

/// The zenoh key of a topic.
pub fn key_of(stack: &str, topic: &str) -> String {
    format!("vnt/{stack}/{topic}")
}

/// Wakes `wait` when any subscriber of the context receives something.
#[derive(Default)]
struct Doorbell {
    rung: Mutex<bool>,
    cv: Condvar,
}

impl Doorbell {
    fn ring(&self) {
        if let Ok(mut r) = self.rung.lock() {
            *r = true;
            self.cv.notify_all();
        }
    }
    fn wait(&self, timeout: Duration) -> bool {
        let Ok(guard) = self.rung.lock() else { return false };
        let Ok((mut guard, _)) = self.cv.wait_timeout_while(guard, timeout, |r| !*r) else { return false };
        let woke = *guard;
        *guard = false;
        woke
    }
}

pub(crate) struct ZenohContext {
    session: zenoh::Session,
    stack: String,
    doorbell: Arc<Doorbell>,
    terminate: Arc<std::sync::atomic::AtomicBool>,
    _token: Option<zenoh::liveliness::LivelinessToken>,
}

impl ZenohContext {
    pub fn new(cfg: &ZenohConfig, stack: &str, node: &str) -> Result<Self> {
        let session = zenoh::open(cfg.to_zenoh()?).wait().map_err(|e| TransportError::Zenoh { what: "open", msg: e.to_string() })?;
        // Remote monitors see which nodes are up through liveliness tokens.
        let token = session.liveliness().declare_token(format!("vnt/{stack}/@nodes/{node}")).wait().ok();
        Ok(Self { session, stack: stack.to_string(), doorbell: Arc::new(Doorbell::default()), terminate: crate::termination_flag(), _token: token })
    }

    /// Announces `name` as a live node of this stack until the token is dropped.
    pub fn declare_presence(&self, name: &str) -> Result<zenoh::liveliness::LivelinessToken> {
        self.session
            .liveliness()
            .declare_token(format!("vnt/{}/@nodes/{name}", self.stack))
            .wait()
            .map_err(|e| TransportError::Zenoh { what: "liveliness", msg: e.to_string() })
    }

    /// The nodes of this stack that zenoh sees alive (their liveliness tokens).
    pub fn live_nodes(&self, timeout: Duration) -> Result<Vec<String>> {
        let prefix = format!("vnt/{}/@nodes/", self.stack);
        let replies = self
            .session
            .liveliness()
            .get(format!("{prefix}**"))
            .timeout(timeout)
            .wait()
            .map_err(|e| TransportError::Zenoh { what: "liveliness", msg: e.to_string() })?;
        let mut names = vec![];
        while let Ok(r) = replies.recv() {
            if let Ok(s) = r.result() {
                names.push(s.key_expr().as_str().trim_start_matches(&prefix).to_string());
            }
        }
        names.sort();
        names.dedup();
        Ok(names)
    }

    pub fn publisher<T: Message>(&self, topic: Topic<T>) -> Result<ZenohPublisher<T>> {
        let (cc, prio) = match topic.qos {
            Qos::Stream => (CongestionControl::Drop, Priority::DataHigh),
            Qos::Command => (CongestionControl::Block, Priority::InteractiveHigh),
        };
        let publisher = self
            .session
            .declare_publisher(key_of(&self.stack, topic.name))
            .congestion_control(cc)
            .priority(prio)
            .express(true)
            .wait()
            .map_err(|e| TransportError::Topic { topic: topic.name.to_string(), msg: format!("zenoh publisher: {e}") })?;
        Ok(ZenohPublisher { publisher, buf: Vec::new(), scratch: Vec::new(), _t: PhantomData })
    }

    pub fn subscriber<T: Message>(&self, topic: Topic<T>, queue_len: Option<usize>) -> Result<ZenohSubscriber<T>> {
        let queue: Arc<(Mutex<VecDeque<Vec<u8>>>, Condvar)> = Arc::new((Mutex::new(VecDeque::new()), Condvar::new()));
        let cap = queue_len.unwrap_or(match topic.qos {
            Qos::Stream => 2,
            Qos::Command => 4096,
        });
        let (q, bell) = (queue.clone(), self.doorbell.clone());
        let subscriber = self
            .session
            .declare_subscriber(key_of(&self.stack, topic.name))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes().into_owned();
                if let Ok(mut g) = q.0.lock() {
                    if g.len() >= cap {
                        g.pop_front();
                    }
                    g.push_back(bytes);
                    q.1.notify_all();
                }
                bell.ring();
            })
            .wait()
            .map_err(|e| TransportError::Topic { topic: topic.name.to_string(), msg: format!("zenoh subscriber: {e}") })?;
        Ok(ZenohSubscriber { _subscriber: subscriber, queue, topic: topic.name, _t: PhantomData })
    }

    pub fn wait(&self, timeout: Duration) -> Result<bool> {
        let deadline = Instant::now() + timeout;
        loop {
            self.check_terminate()?;
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(false);
            }
            // Wake at least every 100 ms to notice termination requests.
            if self.doorbell.wait(left.min(Duration::from_millis(100))) {
                return Ok(true);
            }
        }
    }

    pub fn sleep(&self, d: Duration) -> Result<()> {
        let deadline = Instant::now() + d;
        loop {
            self.check_terminate()?;
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(());
            }
            std::thread::sleep(left.min(Duration::from_millis(50)));
        }
    }

    fn check_terminate(&self) -> Result<()> {
        if self.terminate.load(std::sync::atomic::Ordering::Acquire) {
            Err(TransportError::Terminated)
        } else {
            Ok(())
        }
    }
}

pub(crate) struct ZenohPublisher<T: Message> {
    publisher: zenoh::pubsub::Publisher<'static>,
    buf: Vec<u8>,
    scratch: Vec<f32>,
    _t: PhantomData<T>,
}

impl<T: Message> ZenohPublisher<T> {
    pub fn publish_with(&mut self, header: &T, len: usize, fill: impl FnOnce(&mut [f32])) -> Result<usize> {
        self.scratch.clear();
        self.scratch.resize(len, 0.0);
        fill(&mut self.scratch);
        self.buf.clear();
        header.write(&self.scratch, &mut self.buf);
        self.publisher
            .put(self.buf.clone())
            .wait()
            .map_err(|e| TransportError::Zenoh { what: "put", msg: e.to_string() })?;
        Ok(1)
    }
}

pub(crate) struct ZenohSubscriber<T: Message> {
    _subscriber: zenoh::pubsub::Subscriber<()>,
    queue: Arc<(Mutex<VecDeque<Vec<u8>>>, Condvar)>,
    topic: &'static str,
    _t: PhantomData<T>,
}

impl<T: Message> ZenohSubscriber<T> {
    pub fn try_recv(&self) -> Result<Option<Received<T>>> {
        let bytes = match self.queue.0.lock() {
            Ok(mut g) => g.pop_front(),
            Err(_) => None,
        };
        let Some(bytes) = bytes else { return Ok(None) };
        let (h, p) = T::read(&bytes).map_err(|source| TransportError::Decode { topic: self.topic.to_string(), source })?;
        Ok(Some(Received { inner: RecvInner::Owned(h, p) }))
    }

    pub fn wait(&self, timeout: Duration) -> Result<()> {
        let Ok(g) = self.queue.0.lock() else { return Ok(()) };
        let _ = self.queue.1.wait_timeout_while(g, timeout, |q| q.is_empty());
        Ok(())
    }
}
