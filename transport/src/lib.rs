//! `transport`: typed publishers and subscribers over two backends.
//!
//! * **iceoryx2** (one host): every topic is a publish-subscribe service whose user header
//!   is the message header and whose payload is an `f32` slice (depth pixels, embedding
//!   floats, empty for small messages). Publishers loan the slice in shared memory and write
//!   it in place, so a frame is never copied between processes. Each topic has a doorbell in
//!   shared memory: publishers ring it after sending, and a context sleeps on the bells of all
//!   its topics with one `futex_waitv` (or busy-polls them, `set_spin`).
//! * **zenoh** (across hosts): the same API over a zenoh session; messages travel in the
//!   `messages::codec` wire format under the key `vnt/<stack>/<topic>`.
//!
//! Both backends are scoped by a stack name: iceoryx2 uses it as the resource prefix and
//! zenoh as a key prefix, so two stacks (or two test runs) on one machine never see each
//! other. A conformance suite in `tests/` runs the same tests on both.

mod bell;
mod clock;
mod history;
mod integrity;
mod ipc;
mod recovery;
/// Entry points for `fuzz`: the recovery layer's state machine over a script of samples,
/// heartbeats and replies a peer could send.
#[doc(hidden)]
pub mod fuzzing {
    pub use crate::recovery::fuzz_script as recovery_script;
}
mod remote;
pub mod trace;
pub mod watchdog;

pub use clock::Clock;
pub use messages::{Qos, Topic};
pub use remote::{acl_put_keys, TlsConfig, ZenohConfig};

use messages::WireMessage;
use std::time::Duration;

/// What a message type needs to travel on either backend.
pub trait Message: WireMessage + iceoryx2::prelude::ZeroCopySend + Copy + Default + std::fmt::Debug + Send + 'static {}
impl<T> Message for T where T: WireMessage + iceoryx2::prelude::ZeroCopySend + Copy + Default + std::fmt::Debug + Send + 'static {}

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("stack name {0:?}: use 1-32 characters from [A-Za-z0-9_-]")]
    StackName(String),
    #[error("node name {0:?}: {1}")]
    NodeName(String, String),
    #[error("topic {topic}: {msg}")]
    Topic { topic: String, msg: String },
    #[error("topic {topic}: payload of {len} floats exceeds the publisher's maximum of {max}")]
    PayloadTooLarge { topic: String, len: usize, max: usize },
    #[error("topic {topic}: malformed message: {source}")]
    Decode { topic: String, source: messages::WireError },
    /// A port of a topic (publisher, subscriber, their services) failed on its backend.
    #[error("topic {topic}: {what}: {source}")]
    Port { topic: String, what: &'static str, source: BoxError },
    #[error("iceoryx2 {what}: {source}")]
    Ipc { what: &'static str, source: BoxError },
    #[error("zenoh {what}: {source}")]
    Zenoh { what: &'static str, source: BoxError },
    /// A zenoh configuration that cannot work (TLS files, modes), found before zenoh runs.
    #[error("zenoh {what}: {msg}")]
    ZenohConfig { what: &'static str, msg: String },
    #[error("termination requested")]
    Terminated,
}

pub type Result<T, E = TransportError> = std::result::Result<T, E>;

/// A backend's own error, kept as the source.
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

pub(crate) fn ipc_err<E: Into<BoxError>>(what: &'static str) -> impl FnOnce(E) -> TransportError {
    move |e| TransportError::Ipc { what, source: e.into() }
}

pub(crate) fn zenoh_err<E: Into<BoxError>>(what: &'static str) -> impl FnOnce(E) -> TransportError {
    move |e| TransportError::Zenoh { what, source: e.into() }
}

pub(crate) fn port_err<'a, E: Into<BoxError>>(topic: &'a str, what: &'static str) -> impl FnOnce(E) -> TransportError + 'a {
    move |e| TransportError::Port { topic: topic.to_string(), what, source: e.into() }
}

/// Checks a stack name (it becomes a file-name prefix and a key-expression chunk).
pub fn validate_stack_name(stack: &str) -> Result<()> {
    let ok = !stack.is_empty() && stack.len() <= 32 && stack.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if ok {
        Ok(())
    } else {
        Err(TransportError::StackName(stack.to_string()))
    }
}

/// Which backend a [`Context`] talks to.
#[derive(Clone, Debug)]
pub enum Backend {
    /// Shared memory on this host.
    Iceoryx2,
    /// A zenoh session (peer or client) with explicit endpoints.
    Zenoh(ZenohConfig),
}

/// Per-topic publisher options.
#[derive(Clone, Copy, Debug, Default)]
pub struct PublisherOptions {
    /// Largest payload in floats (a depth frame is width x height). iceoryx2 sizes its
    /// shared-memory chunks from this once; a larger payload is an error, never a silent
    /// reallocation.
    pub max_payload: usize,
}

/// One process's (or one thread's) connection to a stack.
pub struct Context {
    stack: String,
    node: String,
    inner: Inner,
    tracer: trace::Tracer,
}

enum Inner {
    Ipc(ipc::IpcContext),
    Zenoh(remote::ZenohContext),
}

impl Context {
    /// Joins stack `stack` as node `node` over `backend`.
    pub fn new(backend: &Backend, stack: &str, node: &str) -> Result<Self> {
        validate_stack_name(stack)?;
        let inner = match backend {
            Backend::Iceoryx2 => Inner::Ipc(ipc::IpcContext::new(stack, node)?),
            Backend::Zenoh(cfg) => Inner::Zenoh(remote::ZenohContext::new(cfg, stack, node)?),
        };
        Ok(Self { stack: stack.to_string(), node: node.to_string(), inner, tracer: trace::Tracer::from_env(node) })
    }

    pub fn stack(&self) -> &str {
        &self.stack
    }
    pub fn node(&self) -> &str {
        &self.node
    }

    pub fn publisher<T: Message>(&self, topic: Topic<T>, opts: PublisherOptions) -> Result<Publisher<T>> {
        Ok(Publisher {
            topic: topic.name.to_string(),
            name: topic.name,
            tracer: self.tracer.clone(),
            max_payload: opts.max_payload,
            inner: match &self.inner {
                Inner::Ipc(c) => PubInner::Ipc(c.publisher(topic, opts)?),
                Inner::Zenoh(c) => PubInner::Zenoh(c.publisher(topic)?),
            },
        })
    }

    pub fn subscriber<T: Message>(&self, topic: Topic<T>) -> Result<Subscriber<T>> {
        self.subscriber_with_queue(topic, None)
    }

    /// A subscriber with its own queue length (at most 256 on iceoryx2) instead of the QoS
    /// default: a recorder on a stream keeps up to `queue` samples while it writes.
    pub fn subscriber_with_queue<T: Message>(&self, topic: Topic<T>, queue: Option<usize>) -> Result<Subscriber<T>> {
        Ok(Subscriber {
            topic: topic.name.to_string(),
            name: topic.name,
            tracer: self.tracer.clone(),
            inner: match &self.inner {
                Inner::Ipc(c) => SubInner::Ipc(c.subscriber(topic, queue)?),
                Inner::Zenoh(c) => SubInner::Zenoh(c.subscriber(topic, queue)?),
            },
        })
    }

    /// iceoryx2 only: `wait` busy-polls the topics' doorbells in shared memory instead of
    /// sleeping, for a node whose latency matters more than a core (the hop drops from a
    /// kernel wake-up to a cache miss). No effect on zenoh, whose samples arrive on its threads.
    pub fn set_spin(&self, on: bool) {
        if let Inner::Ipc(c) = &self.inner {
            c.set_spin(on);
        }
    }

    /// Blocks until any subscriber of this context may have data, `timeout` passes, or the
    /// process is asked to terminate (SIGINT / SIGTERM): `Err(Terminated)`. Returns `true`
    /// when woken by data. Spurious wake-ups are possible; drain with `try_recv`.
    pub fn wait(&self, timeout: Duration) -> Result<bool> {
        watchdog::kick();
        match &self.inner {
            Inner::Ipc(c) => c.wait(timeout),
            Inner::Zenoh(c) => c.wait(timeout),
        }
    }

    /// zenoh only: announces `name` as a live node of the stack while the returned value
    /// lives (the bridge announces the local iceoryx2 nodes this way). `None` on iceoryx2,
    /// where presence is the node registry itself (`alive_nodes`).
    pub fn declare_presence(&self, name: &str) -> Result<Option<Presence>> {
        match &self.inner {
            Inner::Ipc(_) => Ok(None),
            Inner::Zenoh(c) => Ok(Some(Presence(c.declare_presence(name)?))),
        }
    }

    /// The live nodes of the stack: the iceoryx2 registry, or zenoh liveliness tokens.
    pub fn live_nodes(&self, timeout: Duration) -> Result<Vec<String>> {
        match &self.inner {
            Inner::Ipc(_) => alive_nodes(&self.stack),
            Inner::Zenoh(c) => c.live_nodes(timeout),
        }
    }

    /// zenoh only: every stack with live nodes this session can see (empty on iceoryx2).
    pub fn live_stacks(&self, timeout: Duration) -> Result<Vec<String>> {
        match &self.inner {
            Inner::Ipc(_) => Ok(vec![]),
            Inner::Zenoh(c) => c.live_stacks(timeout),
        }
    }

    /// The stack's topics: iceoryx2's registry of services, or over zenoh the topics that
    /// carried a sample within `window` (zenoh keeps no registry of publishers).
    pub fn topics(&self, window: Duration) -> Result<Vec<TopicInfo>> {
        match &self.inner {
            Inner::Ipc(_) => ipc::list_topics(&self.stack),
            Inner::Zenoh(c) => c.heard_topics(window),
        }
    }

    /// Sleeps for `d`, returning `Err(Terminated)` once termination was requested.
    pub fn sleep(&self, d: Duration) -> Result<()> {
        watchdog::kick();
        match &self.inner {
            Inner::Ipc(c) => c.sleep(d),
            Inner::Zenoh(c) => c.sleep(d),
        }
    }
}

/// A topic as `Context::topics` finds it.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct TopicInfo {
    pub name: String,
    /// `WireMessage::NAME` of what it carries (`None`: not a type of this build).
    pub type_name: Option<&'static str>,
    pub qos: Option<Qos>,
    /// iceoryx2: live nodes attached to the topic (publishers and subscribers alike).
    pub nodes: usize,
    /// zenoh: samples heard during the listing window.
    pub heard: Option<u64>,
}

/// A zenoh liveliness token: the node counts as alive until this is dropped.
pub struct Presence(#[allow(dead_code)] zenoh::liveliness::LivelinessToken);

pub struct Publisher<T: Message> {
    topic: String,
    name: &'static str,
    tracer: trace::Tracer,
    max_payload: usize,
    inner: PubInner<T>,
}

// Publishers are few and long-lived: boxing the larger one would add a hop to every publish.
#[allow(clippy::large_enum_variant)]
enum PubInner<T: Message> {
    Ipc(ipc::IpcPublisher<T>),
    Zenoh(remote::ZenohPublisher<T>),
}

impl<T: Message> Publisher<T> {
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Loans `len` floats (in shared memory on iceoryx2), lets `fill` write them in place, and
    /// sends them behind `header`. The slice is not cleared first: on iceoryx2 it holds an
    /// earlier message's floats (zeros on zenoh), so `fill` writes every element it sends. Returns the number of local subscribers
    /// reached (iceoryx2) or 1 (zenoh, which does not count).
    pub fn publish_with(&mut self, header: &T, len: usize, fill: impl FnOnce(&mut [f32])) -> Result<usize> {
        if len > self.max_payload {
            return Err(TransportError::PayloadTooLarge { topic: self.topic.clone(), len, max: self.max_payload });
        }
        if !self.tracer.on() {
            return match &mut self.inner {
                PubInner::Ipc(p) => p.publish_with(header, len, fill),
                PubInner::Zenoh(p) => p.publish_with(header, len, fill),
            };
        }
        let start = trace::mono_ns();
        let mut sent = 0;
        let fill = |d: &mut [f32]| {
            fill(d);
            sent = trace::mono_ns();
        };
        let n = match &mut self.inner {
            PubInner::Ipc(p) => p.publish_with(header, len, fill),
            PubInner::Zenoh(p) => p.publish_with(header, len, fill),
        }?;
        self.tracer.record(true, self.name, header.header(), sent, start);
        Ok(n)
    }

    /// Sends `header` and a copy of `payload`.
    pub fn publish(&mut self, header: &T, payload: &[f32]) -> Result<usize> {
        self.publish_with(header, payload.len(), |dst| dst.copy_from_slice(payload))
    }
}

pub struct Subscriber<T: Message> {
    topic: String,
    name: &'static str,
    tracer: trace::Tracer,
    inner: SubInner<T>,
}

enum SubInner<T: Message> {
    Ipc(ipc::IpcSubscriber<T>),
    Zenoh(remote::ZenohSubscriber<T>),
}

/// A received message. On iceoryx2 the payload is a view into shared memory, held until this
/// value is dropped.
pub struct Received<T: Message> {
    inner: RecvInner<T>,
}

enum RecvInner<T: Message> {
    Ipc(ipc::IpcSample<T>),
    Owned(T, Vec<f32>),
}

impl<T: Message> Received<T> {
    pub fn header(&self) -> &T {
        match &self.inner {
            RecvInner::Ipc(s) => s.user_header(),
            RecvInner::Owned(h, _) => h,
        }
    }
    pub fn payload(&self) -> &[f32] {
        match &self.inner {
            RecvInner::Ipc(s) => s.payload(),
            RecvInner::Owned(_, p) => p,
        }
    }
    /// Whether the payload is read in place from shared memory.
    pub fn is_zero_copy(&self) -> bool {
        matches!(self.inner, RecvInner::Ipc(_))
    }
}

impl<T: Message> Subscriber<T> {
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// The next queued message, if any; never blocks.
    pub fn try_recv(&self) -> Result<Option<Received<T>>> {
        let m = match &self.inner {
            SubInner::Ipc(s) => s.try_recv(),
            SubInner::Zenoh(s) => s.try_recv(),
        }?;
        if let (true, Some(m)) = (self.tracer.on(), &m) {
            self.tracer.record(false, self.name, m.header().header(), trace::mono_ns(), 0);
        }
        Ok(m)
    }

    /// The next message, waiting up to `timeout` for one; `Err(Terminated)` once the process
    /// is asked to terminate and nothing is waiting, as `Context::wait`.
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Option<Received<T>>> {
        let deadline = std::time::Instant::now() + timeout;
        watchdog::kick();
        let terminate = termination_flag();
        loop {
            if let Some(m) = self.try_recv()? {
                return Ok(Some(m));
            }
            if terminate.load(std::sync::atomic::Ordering::Acquire) {
                return Err(TransportError::Terminated);
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            match &self.inner {
                SubInner::Ipc(s) => s.wait(left)?,
                SubInner::Zenoh(s) => s.wait(left)?,
            }
        }
    }

    /// Command messages this subscriber saw missing (a jump in their publisher's sequence
    /// numbers) and could not get again from the publisher's history: 0 on iceoryx2, where
    /// a command queue is never bypassed, and for streams, which are not recovered.
    pub fn unrecovered(&self) -> u64 {
        match &self.inner {
            SubInner::Ipc(_) => 0,
            SubInner::Zenoh(s) => s.unrecovered(),
        }
    }

    /// Command messages and heartbeats dropped for a sequence number no publisher of ours
    /// sends (forged or corrupt): 0 on iceoryx2.
    pub fn rejected(&self) -> u64 {
        match &self.inner {
            SubInner::Ipc(_) => 0,
            SubInner::Zenoh(s) => s.rejected(),
        }
    }

    /// Drains the queue and returns only the newest message (for streams).
    pub fn latest(&self) -> Result<Option<Received<T>>> {
        let mut last = None;
        while let Some(m) = self.try_recv()? {
            last = Some(m);
        }
        Ok(last)
    }
}

/// The process-wide SIGINT/SIGTERM flag every context checks: the first context installs
/// the handler (with `ctrlc`). A binary that installed its own handler before keeps it, and
/// then owns its shutdown.
pub fn termination_flag() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, OnceLock};
    static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
    FLAG.get_or_init(|| {
        let f = Arc::new(AtomicBool::new(false));
        let g = f.clone();
        let _ = ctrlc::set_handler(move || g.store(true, Ordering::Release));
        f
    })
    .clone()
}

/// Removes the shared-memory resources of dead iceoryx2 nodes of `stack` (crashed or killed
/// processes), so that a restarted node can reconnect. Returns how many were cleaned.
pub fn cleanup_dead_nodes(stack: &str) -> Result<usize> {
    validate_stack_name(stack)?;
    ipc::cleanup_dead_nodes(stack)
}

/// Removes what iceoryx2 leaves of a stack in `/dev/shm` once none of its nodes is alive (a
/// small, world-writable management file per stack name otherwise accumulates), and the
/// topics' doorbells. Does
/// nothing while any node of the stack lives. Returns how many files went.
pub fn remove_stack_leftovers(stack: &str) -> Result<usize> {
    validate_stack_name(stack)?;
    if !ipc::alive_nodes(stack)?.is_empty() {
        return Ok(0);
    }
    let prefix = format!("vnt_{stack}_");
    let bells = bell::bell_prefix(stack);
    let mut n = 0;
    for e in std::fs::read_dir("/dev/shm").into_iter().flatten().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with(&bells) && std::fs::remove_file(e.path()).is_ok() {
            n += 1;
            continue;
        }
        // `vnt_<stack>_<40 hex>_node...global_mgmt`: the hash right after the prefix keeps
        // stack `a` from matching stack `a_b`.
        let Some(rest) = name.strip_prefix(&prefix) else { continue };
        let hashed = rest.len() > 41 && rest.as_bytes()[40] == b'_' && rest[..40].bytes().all(|b| b.is_ascii_hexdigit());
        if hashed && name.ends_with(".global_mgmt") && std::fs::remove_file(e.path()).is_ok() {
            n += 1;
        }
    }
    Ok(n)
}

/// Names of the iceoryx2 nodes of `stack` that are alive.
pub fn alive_nodes(stack: &str) -> Result<Vec<String>> {
    validate_stack_name(stack)?;
    ipc::alive_nodes(stack)
}
