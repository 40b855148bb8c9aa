//! The zenoh backend: the same typed API over a zenoh session, with messages in the
//! `messages::codec` wire format under `vnt/<stack>/<topic>`.

use crate::history::{fetch_history, Ask};
use crate::integrity::{seal_of, Seal};
use crate::recovery::{History, Reorder, Step, Tag};
use crate::{port_err, zenoh_err, Message, Received, RecvInner, Result, TransportError};
use messages::{Qos, Topic};
use std::collections::VecDeque;
use std::marker::PhantomData;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};
use zenoh::bytes::ZBytes;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

/// The largest message any zenoh session of the stack reassembles: a depth frame of
/// `messages::codec::MAX_DEPTH_PIXELS`.
pub const MAX_MESSAGE_BYTES: usize = <messages::DepthFrameHeader as messages::WireMessage>::MAX_WIRE_BYTES;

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
    /// zenoh access control: when set, this session takes puts from the network only on
    /// these key expressions (see [`acl_put_keys`]); every other kind of message is
    /// allowed. `None`: no access control.
    pub accept_puts: Option<Vec<String>>,
    /// Between two sessions on one host, payloads of 3 KB and more go through a shared-memory
    /// pool instead of the socket (zenoh's implicit SHM; it falls back to the link on its own
    /// when the peers share no memory). `false`: everything goes through the link.
    pub shared_memory: bool,
}

/// The pool each session puts large payloads into: room for a few 16 MB frames in flight. A
/// payload that finds no room goes through the link.
const SHM_POOL_BYTES: usize = 64 << 20;

/// The keys a session must accept puts on to receive `topics` of `stack` from the
/// network: the topics themselves and their recovery heartbeats.
pub fn acl_put_keys(stack: &str, topics: &[&str]) -> Vec<String> {
    topics.iter().flat_map(|t| [key_of(stack, t), heartbeat_key_any(stack, t)]).collect()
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
        Self {
            mode: "peer".into(),
            listen: listen.iter().map(|s| s.to_string()).collect(),
            connect: connect.iter().map(|s| s.to_string()).collect(),
            tls: None,
            accept_puts: None,
            shared_memory: true,
        }
    }
    pub fn client(connect: &[&str]) -> Self {
        Self {
            mode: "client".into(),
            listen: vec![],
            connect: connect.iter().map(|s| s.to_string()).collect(),
            tls: None,
            accept_puts: None,
            shared_memory: true,
        }
    }

    pub fn to_zenoh(&self) -> Result<zenoh::Config> {
        let mut cfg = zenoh::Config::default();
        let mode = if self.mode.is_empty() { "peer" } else { self.mode.as_str() };
        if mode != "peer" && mode != "client" {
            return Err(TransportError::ZenohConfig { what: "config", msg: format!("mode {mode:?}: use peer or client") });
        }
        cfg.insert_json5("mode", &format!("{mode:?}")).map_err(zenoh_err("config"))?;
        cfg.insert_json5("scouting/multicast/enabled", "false").map_err(zenoh_err("config"))?;
        // zenoh reassembles fragmented messages up to 1 GiB by default: a peer could make
        // every session hold that much. No message of the stack is larger than this.
        cfg.insert_json5("transport/link/rx/max_message_size", &MAX_MESSAGE_BYTES.to_string()).map_err(zenoh_err("config"))?;
        // A closing link flushes its queue for up to one keep-alive interval (lease over
        // `keep_alive`, 2.5 s by default). A peer that reconnects meanwhile can get a transport
        // that the old one's teardown leaves dead: up, keep-alives flowing, no data, never
        // reconnected (zenoh 1.10, a congested link cut and back). 200 ms closes first.
        cfg.insert_json5("transport/link/tx/keep_alive", &KEEP_ALIVES_PER_LEASE.to_string()).map_err(zenoh_err("config"))?;
        cfg.insert_json5("transport/shared_memory/enabled", &self.shared_memory.to_string()).map_err(zenoh_err("config"))?;
        cfg.insert_json5("transport/shared_memory/transport_optimization/pool_size", &SHM_POOL_BYTES.to_string()).map_err(zenoh_err("config"))?;
        if let Some(keys) = &self.accept_puts {
            // Deny by default, and deny wins over allow in zenoh: so the rules allow
            // everything but puts and deletes from the network, puts on `keys`, and all egress.
            // `**` matches no verbatim chunk (`@history`, `@heartbeat`): those are named, or a
            // bridge's own heartbeats would never leave it and a lost tail never come back.
            // A peer, TLS-authenticated or not, can then publish nothing else through this
            // session, neither to it nor, routed, to its other peers.
            let quoted = |v: &[String]| v.iter().map(|k| format!("{k:?}")).collect::<Vec<_>>().join(",");
            let acl = format!(
                r#"{{
                  enabled: true,
                  default_permission: "deny",
                  rules: [
                    {{ id: "control", permission: "allow", flows: ["ingress", "egress"], key_exprs: ["**", "vnt/*/@nodes/**", "vnt/*/@history/**", "vnt/*/@heartbeat/**"],
                       messages: ["declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"] }},
                    {{ id: "egress", permission: "allow", flows: ["egress"], key_exprs: ["**", "vnt/*/@heartbeat/**"], messages: ["put", "delete"] }}{}
                  ],
                  subjects: [{{ id: "anyone" }}],
                  policies: [{{ rules: ["control", "egress"{}], subjects: ["anyone"] }}]
                }}"#,
                if keys.is_empty() {
                    String::new()
                } else {
                    format!(r#", {{ id: "puts_in", permission: "allow", flows: ["ingress"], key_exprs: [{}], messages: ["put"] }}"#, quoted(keys))
                },
                if keys.is_empty() { "" } else { ", \"puts_in\"" }
            );
            cfg.insert_json5("access_control", &acl).map_err(zenoh_err("config"))?;
        }
        let list = |v: &[String]| format!("[{}]", v.iter().map(|s| format!("{s:?}")).collect::<Vec<_>>().join(","));
        // A node that names no listen endpoint listens nowhere. zenoh's peer default is a
        // random port on every interface, which gossip then advertises: the other side
        // autoconnects back and, for a moment, two links carry the session. A command
        // published while the redundant link is torn down can be lost (seen once as the
        // first goal of a burst missing in the conformance suite), and an open port no one
        // asked for is a door in from the network.
        cfg.insert_json5("listen/endpoints", &list(&self.listen)).map_err(zenoh_err("config"))?;
        if !self.connect.is_empty() {
            cfg.insert_json5("connect/endpoints", &list(&self.connect)).map_err(zenoh_err("config"))?;
            // Keep retrying peers that start later (launch order is not connection order).
            cfg.insert_json5("connect/timeout_ms", "-1").map_err(zenoh_err("config"))?;
            cfg.insert_json5("connect/exit_on_failure", "false").map_err(zenoh_err("config"))?;
        }
        let uses_tls = self.listen.iter().chain(&self.connect).any(|e| e.starts_with("tls/"));
        match &self.tls {
            Some(t) => {
                let file = |p: &std::path::Path, what: &'static str| -> Result<String> {
                    if !p.is_file() {
                        return Err(TransportError::ZenohConfig { what: "tls", msg: format!("{what} {}: no such file", p.display()) });
                    }
                    Ok(format!("{:?}", p.display().to_string()))
                };
                let set =
                    |cfg: &mut zenoh::Config, key: &str, v: String| cfg.insert_json5(&format!("transport/link/tls/{key}"), &v).map_err(zenoh_err("config"));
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
                    (None, None) if !self.listen.is_empty() => {
                        return Err(TransportError::ZenohConfig { what: "tls", msg: "a TLS listener needs a certificate and its private key".into() })
                    }
                    (None, None) if t.mutual => {
                        return Err(TransportError::ZenohConfig { what: "tls", msg: "mutual TLS needs this side's certificate and private key".into() })
                    }
                    (None, None) => {}
                    _ => return Err(TransportError::ZenohConfig { what: "tls", msg: "give both the certificate and its private key".into() }),
                }
            }
            None if uses_tls => {
                return Err(TransportError::ZenohConfig {
                    what: "tls",
                    msg: "tls/ endpoints need certificates (--tls-ca, and --tls-cert/--tls-key to listen)".into(),
                })
            }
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
        let session = zenoh::open(cfg.to_zenoh()?).wait().map_err(zenoh_err("open"))?;
        // Remote monitors see which nodes are up through liveliness tokens.
        let token = session.liveliness().declare_token(format!("vnt/{stack}/@nodes/{node}")).wait().ok();
        Ok(Self { session, stack: stack.to_string(), doorbell: Arc::new(Doorbell::default()), terminate: crate::termination_flag(), _token: token })
    }

    /// Announces `name` as a live node of this stack until the token is dropped.
    pub fn declare_presence(&self, name: &str) -> Result<zenoh::liveliness::LivelinessToken> {
        self.session.liveliness().declare_token(format!("vnt/{}/@nodes/{name}", self.stack)).wait().map_err(zenoh_err("liveliness"))
    }

    /// The nodes of this stack that zenoh sees alive (their liveliness tokens).
    pub fn live_nodes(&self, timeout: Duration) -> Result<Vec<String>> {
        let prefix = format!("vnt/{}/@nodes/", self.stack);
        self.live_tokens(&format!("{prefix}**"), timeout, |key| Some(key.trim_start_matches(&prefix).to_string()))
    }

    /// The stacks whose nodes zenoh sees alive through this session, any stack name.
    pub fn live_stacks(&self, timeout: Duration) -> Result<Vec<String>> {
        self.live_tokens("vnt/*/@nodes/**", timeout, |key| key.split('/').nth(1).map(str::to_string))
    }

    /// The topics of this stack that carried a sample within `window`, with the type their
    /// wire frames name and how many were heard. zenoh keeps no registry of publishers, so a
    /// topic silent for the whole window is not listed.
    pub fn heard_topics(&self, window: Duration) -> Result<Vec<crate::TopicInfo>> {
        let prefix = format!("vnt/{}/", self.stack);
        let heard: Arc<Mutex<Heard>> = Default::default();
        let (h, p) = (heard.clone(), prefix.clone());
        let sub = self
            .session
            .declare_subscriber(format!("{prefix}**"))
            .callback(move |sample| {
                let Some(topic) = sample.key_expr().as_str().strip_prefix(&p) else { return };
                let ty = messages::codec::type_name_of(&sample.payload().to_bytes());
                let mut h = h.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                let e = h.entry(topic.to_string()).or_insert((ty, 0));
                e.0 = e.0.or(ty);
                e.1 += 1;
            })
            .wait()
            .map_err(zenoh_err("subscriber"))?;
        self.sleep(window)?;
        drop(sub);
        let heard = heard.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        Ok(heard
            .iter()
            .map(|(name, (ty, n))| crate::TopicInfo {
                name: name.clone(),
                type_name: *ty,
                qos: messages::topics::ALL.iter().find(|t| t.0 == name).map(|t| t.2),
                nodes: 0,
                heard: Some(*n),
            })
            .collect())
    }

    /// The liveliness tokens matching `selector`, each named by `name` from its key, sorted
    /// and without repeats.
    fn live_tokens(&self, selector: &str, timeout: Duration, name: impl Fn(&str) -> Option<String>) -> Result<Vec<String>> {
        let replies = self.session.liveliness().get(selector).timeout(timeout).wait().map_err(zenoh_err("liveliness"))?;
        let mut names = vec![];
        while let Ok(r) = replies.recv() {
            if let Some(n) = r.result().ok().and_then(|s| name(s.key_expr().as_str())) {
                names.push(n);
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
            .map_err(port_err(topic.name, "zenoh publisher"))?;
        let recovery = match topic.qos {
            Qos::Stream => None,
            Qos::Command => Some(self.command_recovery(topic.name)?),
        };
        Ok(ZenohPublisher { publisher, last_len: 0, scratch: Vec::new(), recovery, _t: PhantomData })
    }

    /// What a new command publisher needs to be recovered from (see [`crate::recovery`]): its
    /// recent-samples cache, answering `from`/`to` queries on its own key, and its heartbeat.
    fn command_recovery(&self, topic: &str) -> Result<PublisherRecovery> {
        let source = new_source_id();
        let history = Arc::new(Mutex::new(History::new(HISTORY_SAMPLES, HISTORY_BYTES)));
        let key = history_key(&self.stack, source, topic);
        let h = history.clone();
        // Answers go out from one thread of the publisher's own: over a slow link megabytes of
        // replies wait for room in the queue, and zenoh's callback threads must not. Asks
        // beyond a few waiting are dropped (the asker asks again), so a peer flooding the
        // history with queries costs a bounded queue, not a thread each.
        let (asks, answer) = std::sync::mpsc::sync_channel::<(zenoh::query::Query, Tag, Vec<(u64, (ZBytes, Seal))>)>(REPLY_QUEUE);
        std::thread::Builder::new()
            .name("vnt-history".into())
            .spawn(move || {
                // Until the queryable, and with it the sending end, is dropped.
                for (query, held, kept) in answer {
                    let _ = query.reply(key.as_str(), ZBytes::new()).attachment(held.encode_kept().to_vec()).wait();
                    for (_, (bytes, seal)) in kept {
                        // A reply that cannot be sent is asked for again while the asker hears
                        // anything, and then counted lost.
                        let _ = query.reply(key.as_str(), bytes).attachment(seal.encode()).wait();
                    }
                }
            })
            .map_err(port_err(topic, "history thread"))?;
        let queryable = self
            .session
            .declare_queryable(history_key(&self.stack, source, topic))
            .callback(move |query| {
                let p = query.parameters();
                let bound = |name: &str| p.get(name).and_then(|v| v.parse::<u64>().ok());
                let (Some(from), Some(to)) = (bound("from"), bound("to")) else { return };
                let (oldest, kept) = match h.lock() {
                    Ok(g) => (g.oldest(), g.range(from, to)),
                    Err(_) => return,
                };
                // First what is held at all, so the asker knows what is gone for good and what
                // was lost on the way (and is worth asking for again).
                let held = Tag { source, seq: oldest.unwrap_or(u64::MAX) };
                let _ = asks.try_send((query, held, kept));
            })
            .wait()
            .map_err(port_err(topic, "zenoh history queryable"))?;
        let beat = self
            .session
            .declare_publisher(heartbeat_key(&self.stack, source, topic))
            .congestion_control(CongestionControl::Drop)
            // The commands' own priority: one queue, so a heartbeat cannot overtake the sample
            // it announces.
            .priority(Priority::InteractiveHigh)
            .express(true)
            .wait()
            .map_err(port_err(topic, "zenoh heartbeat publisher"))?;
        let last_sent = Arc::new(AtomicU64::new(0));
        let (stop, stopped) = std::sync::mpsc::channel::<()>();
        let last = last_sent.clone();
        let thread = std::thread::Builder::new()
            .name("vnt-heartbeat".into())
            .spawn(move || {
                // Until the publisher is dropped (its end of the channel with it).
                while let Err(std::sync::mpsc::RecvTimeoutError::Timeout) = stopped.recv_timeout(HEARTBEAT_PERIOD) {
                    let seq = last.load(Ordering::Acquire);
                    if seq > 0 {
                        // A lost heartbeat is followed by the next one.
                        let _ = beat.put(Tag { source, seq }.encode().to_vec()).wait();
                    }
                }
            })
            .map_err(port_err(topic, "heartbeat thread"))?;
        Ok(PublisherRecovery { source, next_seq: 1, history, last_sent, heartbeat: Some((stop, thread)), _queryable: queryable })
    }

    pub fn subscriber<T: Message>(&self, topic: Topic<T>, queue_len: Option<usize>) -> Result<ZenohSubscriber<T>> {
        let queue = (Mutex::new(VecDeque::new()), Condvar::new());
        let cap = queue_len.unwrap_or(match topic.qos {
            Qos::Stream => 2,
            Qos::Command => 4096,
        });
        let inbox = Arc::new(Inbox {
            queue,
            cap,
            bell: self.doorbell.clone(),
            reorder: Mutex::new(Reorder::default()),
            max_bytes: T::MAX_WIRE_BYTES,
            oversized: AtomicU64::new(0),
            corrupt: AtomicU64::new(0),
            key: key_of(&self.stack, topic.name),
            queued_bytes: Default::default(),
            held: AtomicU64::new(0),
        });
        let (session, stack, name) = (self.session.clone(), self.stack.clone(), topic.name);
        let ib = inbox.clone();
        let (session2, stack2, ib2) = (session.clone(), stack.clone(), inbox.clone());
        let subscriber = self
            .session
            .declare_subscriber(key_of(&self.stack, topic.name))
            .callback(move |sample| {
                // Checked before the copy: a peer's huge message costs nothing but a count.
                if sample.payload().len() > ib.max_bytes {
                    ib.oversized.fetch_add(1, Ordering::Relaxed);
                    return;
                }
                let payload = sample.payload().to_bytes();
                let seal = seal_of(&sample);
                // Dropped: on a command topic the gap it leaves is recovered like a loss.
                if !seal.intact(&ib.key, &payload) {
                    ib.corrupt.fetch_add(1, Ordering::Relaxed);
                    return;
                }
                let bytes = payload.into_owned();
                let Some(tag) = seal.tag else {
                    ib.deliver(vec![bytes]);
                    return;
                };
                let mut r = ib.reorder.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                match r.on_sample(tag, bytes) {
                    Step::Deliver(v) => ib.deliver(v),
                    Step::Hold => {
                        ib.held.fetch_add(1, Ordering::Relaxed);
                    }
                    Step::Recover { from, to } => {
                        drop(r);
                        spawn_recovery(&session, &stack, name, &ib, tag.source, from, to);
                    }
                }
            })
            .wait()
            .map_err(port_err(topic.name, "zenoh subscriber"))?;
        let heartbeats = match topic.qos {
            Qos::Stream => None,
            Qos::Command => Some(
                self.session
                    .declare_subscriber(heartbeat_key_any(&self.stack, topic.name))
                    .callback(move |sample| {
                        let Some(last) = Tag::decode(&sample.payload().to_bytes()) else { return };
                        let mut r = ib2.reorder.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                        if let Some((from, to)) = r.on_heartbeat(last) {
                            drop(r);
                            spawn_recovery(&session2, &stack2, name, &ib2, last.source, from, to);
                        }
                    })
                    .wait()
                    .map_err(port_err(topic.name, "zenoh heartbeat subscriber"))?,
            ),
        };
        Ok(ZenohSubscriber { _subscriber: subscriber, _heartbeats: heartbeats, inbox, topic: topic.name, _t: PhantomData })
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
    /// The last encoded message's length: the next buffer's capacity.
    last_len: usize,
    scratch: Vec<f32>,
    /// Command topics only.
    recovery: Option<PublisherRecovery>,
    _t: PhantomData<T>,
}

struct PublisherRecovery {
    source: u64,
    next_seq: u64,
    history: Arc<Mutex<History<(ZBytes, Seal)>>>,
    /// The last sequence number put, which the heartbeat announces.
    last_sent: Arc<AtomicU64>,
    /// Dropping the sender stops the thread.
    heartbeat: Option<(std::sync::mpsc::Sender<()>, std::thread::JoinHandle<()>)>,
    _queryable: zenoh::query::Queryable<()>,
}

impl Drop for PublisherRecovery {
    fn drop(&mut self) {
        if let Some((stop, thread)) = self.heartbeat.take() {
            drop(stop);
            let _ = thread.join();
        }
    }
}

/// Keep-alives per 10 s lease: one every 200 ms on an idle link (see `ZenohConfig::to_zenoh`).
const KEEP_ALIVES_PER_LEASE: u32 = 50;

/// How often a command publisher announces its last sequence number: the longest a loss at
/// the end of a burst waits, once the link is back, before it is asked for.
const HEARTBEAT_PERIOD: Duration = Duration::from_millis(200);

/// Per command publisher: enough for several seconds of every command topic of the demo
/// stack, and at most 16 MB however large its samples (keyframes carry depth images).
const HISTORY_SAMPLES: usize = 1024;
const HISTORY_BYTES: usize = 16 << 20;

/// History asks a publisher queues for its answering thread before it drops more.
const REPLY_QUEUE: usize = 16;

/// The key a command publisher's history answers on. `@` makes it a verbatim chunk, so no
/// wildcard subscription on the stack's topics matches it.
fn history_key(stack: &str, source: u64, topic: &str) -> String {
    format!("vnt/{stack}/@history/{source:016x}/{topic}")
}

/// The key a command publisher's heartbeat is put on, and the expression that matches every
/// publisher's heartbeat for `topic`.
fn heartbeat_key(stack: &str, source: u64, topic: &str) -> String {
    format!("vnt/{stack}/@heartbeat/{source:016x}/{topic}")
}

fn heartbeat_key_any(stack: &str, topic: &str) -> String {
    format!("vnt/{stack}/@heartbeat/*/{topic}")
}

/// Asks `source` for `from..=to` and hands the outcome to the subscriber's ordering, from a
/// thread of its own: never query from a zenoh callback thread, the replies need it.
fn spawn_recovery(session: &zenoh::Session, stack: &str, topic: &'static str, ib: &Arc<Inbox>, source: u64, from: u64, to: u64) {
    let (session, stack, key, ib) = (session.clone(), stack.to_string(), history_key(stack, source, topic), ib.clone());
    std::thread::spawn(move || {
        let beats = || ib.reorder.lock().unwrap_or_else(std::sync::PoisonError::into_inner).beats(source);
        let ask = Ask { key: &key, topic_key: &ib.key, from, to, max_bytes: ib.max_bytes };
        let replies = fetch_history(&session, &ask, &ib.held, &beats);
        let mut r = ib.reorder.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let (v, next) = r.recovered(source, replies);
        // Delivered under the lock, as the subscriber's callback does, so a sample that
        // arrives meanwhile cannot go ahead of these.
        ib.deliver(v);
        drop(r);
        if let Some((from, to)) = next {
            spawn_recovery(&session, &stack, topic, &ib, source, from, to);
        }
    });
}

/// Unique enough across processes and restarts: a clock reading, the process and a counter.
fn new_source_id() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0));
    h.write_u32(std::process::id());
    h.write_u64(NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed));
    h.finish()
}

/// A subscriber's queue with the ordering state in front of it.
struct Inbox {
    queue: (Mutex<VecDeque<Vec<u8>>>, Condvar),
    cap: usize,
    bell: Arc<Doorbell>,
    reorder: Mutex<Reorder<Vec<u8>>>,
    /// The type's `MAX_WIRE_BYTES`: larger samples are dropped uncopied and counted.
    max_bytes: usize,
    oversized: AtomicU64,
    /// Samples whose key and payload did not match their CRC.
    corrupt: AtomicU64,
    /// The key subscribed to, which every sample's CRC must match.
    key: String,
    /// Bytes in `queue`, kept under `MAX_QUEUED_BYTES` (changed only with its lock held).
    queued_bytes: std::sync::atomic::AtomicUsize,
    /// Samples held behind a recovery so far: newer samples still arriving mean the link
    /// is up and busy, and the answer may be queued behind them.
    held: AtomicU64,
}

/// What one subscriber may hold from the network, whatever its queue length: 4,096 queued
/// keyframes of the largest size would otherwise be 64 GiB.
const MAX_QUEUED_BYTES: usize = 64 << 20;

impl Inbox {
    fn deliver(&self, samples: Vec<Vec<u8>>) {
        if samples.is_empty() {
            return;
        }
        if let Ok(mut g) = self.queue.0.lock() {
            let mut queued = self.queued_bytes.load(Ordering::Relaxed);
            for bytes in samples {
                // The oldest go first, as with a full queue.
                while !g.is_empty() && (g.len() >= self.cap || queued + bytes.len() > MAX_QUEUED_BYTES) {
                    queued -= g.pop_front().map_or(0, |b| b.len());
                }
                queued += bytes.len();
                g.push_back(bytes);
            }
            self.queued_bytes.store(queued, Ordering::Relaxed);
            self.queue.1.notify_all();
        }
        self.bell.ring();
    }
}

impl<T: Message> ZenohPublisher<T> {
    pub fn publish_with(&mut self, header: &T, len: usize, fill: impl FnOnce(&mut [f32])) -> Result<usize> {
        self.scratch.clear();
        self.scratch.resize(len, 0.0);
        fill(&mut self.scratch);
        // The encoded message moves into zenoh; the next one is written into a new buffer.
        let mut buf = Vec::with_capacity(self.last_len);
        header.write(&self.scratch, &mut buf);
        let tag = self.recovery.as_ref().map(|r| Tag { source: r.source, seq: r.next_seq });
        let seal = Seal::of(tag, self.publisher.key_expr().as_str(), &buf);
        let len = buf.len();
        self.last_len = len;
        let bytes = ZBytes::from(buf);
        let put = match &mut self.recovery {
            None => self.publisher.put(bytes).attachment(seal.encode()),
            Some(r) => {
                r.next_seq += 1;
                // Kept before it is sent, so a subscriber that sees the next one can always ask.
                if let Ok(mut h) = r.history.lock() {
                    h.push(r.next_seq - 1, (bytes.clone(), seal), len);
                }
                self.publisher.put(bytes).attachment(seal.encode())
            }
        };
        put.wait().map_err(zenoh_err("put"))?;
        if let Some(r) = &self.recovery {
            r.last_sent.store(r.next_seq - 1, Ordering::Release);
        }
        Ok(1)
    }
}

pub(crate) struct ZenohSubscriber<T: Message> {
    _subscriber: zenoh::pubsub::Subscriber<()>,
    /// Command topics only.
    _heartbeats: Option<zenoh::pubsub::Subscriber<()>>,
    inbox: Arc<Inbox>,
    topic: &'static str,
    _t: PhantomData<T>,
}

impl<T: Message> ZenohSubscriber<T> {
    pub fn try_recv(&self) -> Result<Option<Received<T>>> {
        let bytes = match self.inbox.queue.0.lock() {
            Ok(mut g) => {
                let b = g.pop_front();
                if let Some(b) = &b {
                    self.inbox.queued_bytes.fetch_sub(b.len(), Ordering::Relaxed);
                }
                b
            }
            Err(_) => None,
        };
        let Some(bytes) = bytes else { return Ok(None) };
        let (h, p) = T::read(&bytes).map_err(|source| TransportError::Decode { topic: self.topic.to_string(), source })?;
        Ok(Some(Received { inner: RecvInner::Owned(h, p) }))
    }

    /// Command samples seen missing that their publisher could not send again.
    pub fn unrecovered(&self) -> u64 {
        self.inbox.reorder.lock().unwrap_or_else(std::sync::PoisonError::into_inner).lost()
    }

    /// Tagged samples and heartbeats dropped for an implausible sequence number (forged or
    /// corrupt; see `recovery::MAX_GAP`), samples over the type's size limit, and samples
    /// whose payload failed its CRC.
    pub fn rejected(&self) -> u64 {
        let inbox = &self.inbox;
        inbox.reorder.lock().unwrap_or_else(std::sync::PoisonError::into_inner).rejected()
            + inbox.oversized.load(Ordering::Relaxed)
            + inbox.corrupt.load(Ordering::Relaxed)
    }

    pub fn wait(&self, timeout: Duration) -> Result<()> {
        let Ok(g) = self.inbox.queue.0.lock() else { return Ok(()) };
        let _ = self.inbox.queue.1.wait_timeout_while(g, timeout, |q| q.is_empty());
        Ok(())
    }
}

/// Per key heard: the message type its samples decode as (if any) and how many came.
type Heard = std::collections::BTreeMap<String, (Option<&'static str>, u64)>;
