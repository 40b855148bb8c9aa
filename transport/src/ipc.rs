//! The iceoryx2 backend: shared-memory publish-subscribe plus a paired event service per
//! topic for blocking waits, whose listeners' sockets a context waits on in one epoll set.

use crate::{ipc_err, port_err, Message, Received, RecvInner, Result, TransportError};
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2_bb_system_types::file_name::FileName;
use messages::{Qos, Topic};
use std::cell::{Cell, RefCell};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::rc::{Rc, Weak};
use std::time::{Duration, Instant};

pub(crate) type IpcSample<T> = Sample<ipc::Service, [f32], T>;

/// Per-QoS service attributes. Every opener must agree with the creator, so these are fixed
/// per QoS rather than per caller.
fn buffer_of(qos: Qos) -> usize {
    match qos {
        Qos::Stream => 2,
        Qos::Command => 256,
    }
}

/// The deepest queue a subscriber may ask for (a recorder on a stream).
const MAX_QUEUE: usize = 256;

const MAX_PUBLISHERS: usize = 4;
const MAX_SUBSCRIBERS: usize = 16;
const MAX_NODES: usize = 32;

pub(crate) fn config_for(stack: &str) -> Result<Config> {
    // iceoryx2 warns on every start that no config file exists; the defaults are intended.
    set_log_level_from_env_or(LogLevel::Error);
    let mut cfg = Config::global_config().clone();
    // One prefix per stack: two stacks (or two test runs) share no resource.
    let prefix = format!("vnt_{stack}_");
    cfg.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| TransportError::StackName(format!("{stack} ({e:?})")))?;
    Ok(cfg)
}

pub(crate) struct IpcContext {
    node: Node<ipc::Service>,
    waits: RefCell<Waits>,
    spin: Cell<bool>,
    terminate: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

/// A subscriber as the context's wait sees it: whether samples are queued.
trait Queued {
    fn has_samples(&self) -> bool;
}

impl<T: Message> Queued for Subscriber<ipc::Service, [f32], T> {
    fn has_samples(&self) -> bool {
        // A broken connection counts as data: the caller's `try_recv` then reports it.
        Subscriber::has_samples(self).unwrap_or(true)
    }
}

/// The subscribers of a context and one epoll set over their listeners' sockets, made once,
/// so a wait is one `epoll_wait` and the wake-up reaches the caller without further calls.
struct Waits {
    epoll: OwnedFd,
    entries: Vec<WaitEntry>,
    next_id: u64,
}

struct WaitEntry {
    id: u64,
    listener: Weak<Listener<ipc::Service>>,
    queue: Weak<dyn Queued>,
    /// Its socket was readable when the last wait returned: the notifications are consumed
    /// at the start of the next wait, off the path from the publisher to the caller.
    seen: bool,
}

impl Waits {
    fn new() -> Result<Self> {
        // SAFETY: epoll_create1 takes no pointers; a non-negative result is a new descriptor we own.
        let fd = unsafe { libc::epoll_create1(libc::EPOLL_CLOEXEC) };
        if fd < 0 {
            return Err(TransportError::Ipc { what: "epoll_create1", source: std::io::Error::last_os_error().into() });
        }
        // SAFETY: `fd` is a fresh descriptor nothing else owns.
        Ok(Self { epoll: unsafe { OwnedFd::from_raw_fd(fd) }, entries: Vec::new(), next_id: 0 })
    }

    fn add(&mut self, listener: &Rc<Listener<ipc::Service>>, queue: Weak<dyn Queued>) -> Result<()> {
        let id = self.next_id;
        self.next_id += 1;
        let mut ev = libc::epoll_event { events: libc::EPOLLIN as u32, u64: id };
        // SAFETY: the listener's descriptor stays open while the listener lives, and closing it
        // removes it from the set; `ev` outlives the call.
        let rc = unsafe { libc::epoll_ctl(self.epoll.as_raw_fd(), libc::EPOLL_CTL_ADD, listener.file_descriptor().native_handle(), &mut ev) };
        if rc < 0 {
            return Err(TransportError::Ipc { what: "epoll_ctl", source: std::io::Error::last_os_error().into() });
        }
        self.entries.push(WaitEntry { id, listener: Rc::downgrade(listener), queue, seen: false });
        Ok(())
    }

    /// Consumes the notifications the last wait reported, drops the entries of dropped
    /// subscribers, and says whether one of the drained subscribers still holds samples (its
    /// notification is gone, so only this check can report them).
    fn settle(&mut self) -> bool {
        self.entries.retain(|e| e.listener.strong_count() > 0 && e.queue.strong_count() > 0);
        let mut queued = false;
        for e in self.entries.iter_mut().filter(|e| e.seen) {
            e.seen = false;
            if let Some(l) = e.listener.upgrade() {
                let _ = l.try_wait(|_| {});
            }
            queued |= e.queue.upgrade().is_some_and(|q| q.has_samples());
        }
        queued
    }

    /// Blocks in epoll for at most `timeout`; true when a listener's socket became readable.
    fn poll(&mut self, timeout: Duration) -> Result<bool> {
        let mut evs = [libc::epoll_event { events: 0, u64: 0 }; 8];
        let ms = timeout.as_micros().div_ceil(1000).min(i32::MAX as u128) as i32;
        // SAFETY: `evs` is valid for `evs.len()` events for the duration of the call.
        let n = unsafe { libc::epoll_wait(self.epoll.as_raw_fd(), evs.as_mut_ptr(), evs.len() as i32, ms) };
        if n < 0 {
            let e = std::io::Error::last_os_error();
            return if e.kind() == std::io::ErrorKind::Interrupted { Ok(false) } else { Err(TransportError::Ipc { what: "epoll_wait", source: e.into() }) };
        }
        for ev in &evs[..n as usize] {
            let id = ev.u64;
            if let Some(e) = self.entries.iter_mut().find(|e| e.id == id) {
                e.seen = true;
            }
        }
        Ok(n > 0)
    }

    /// Busy-polls the queues (shared memory, no system call) for at most `timeout`.
    fn spin(&mut self, timeout: Duration, terminate: &std::sync::atomic::AtomicBool) -> bool {
        let queues: Vec<(usize, Rc<dyn Queued>)> = self.entries.iter().enumerate().filter_map(|(i, e)| e.queue.upgrade().map(|q| (i, q))).collect();
        let t0 = Instant::now();
        let mut turns = 0u32;
        loop {
            for (i, q) in &queues {
                if q.has_samples() {
                    // Its notifications are consumed by the next wait, so the socket never fills.
                    self.entries[*i].seen = true;
                    return true;
                }
            }
            turns = turns.wrapping_add(1);
            if turns.is_multiple_of(1024) && (t0.elapsed() >= timeout || terminate.load(std::sync::atomic::Ordering::Acquire)) {
                return false;
            }
            std::hint::spin_loop();
        }
    }
}

/// Waits are cut into slices this long so that a termination request is seen promptly.
const SLICE: Duration = Duration::from_millis(100);

fn service_name(topic: &str) -> Result<ServiceName> {
    ServiceName::new(topic).map_err(|e| TransportError::Topic { topic: topic.to_string(), msg: format!("not a valid service name: {e:?}") })
}

impl IpcContext {
    pub fn new(stack: &str, node: &str) -> Result<Self> {
        let cfg = config_for(stack)?;
        let name = NodeName::new(node).map_err(|e| TransportError::NodeName(node.to_string(), format!("{e:?}")))?;
        // One SIGINT/SIGTERM handler per process, shared with the zenoh backend (two handlers
        // would replace each other).
        let terminate = crate::termination_flag();
        let node =
            NodeBuilder::new().name(&name).config(&cfg).signal_handling_mode(SignalHandlingMode::Disabled).create::<ipc::Service>().map_err(ipc_err("node"))?;
        Ok(Self { node, waits: RefCell::new(Waits::new()?), spin: Cell::new(false), terminate })
    }

    fn pubsub<T: Message>(&self, topic: Topic<T>) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [f32], T>> {
        let name = service_name(topic.name)?;
        let buffer = buffer_of(topic.qos);
        self.node
            .service_builder(&name)
            .publish_subscribe::<[f32]>()
            .user_header::<T>()
            .history_size(match topic.qos {
                // Late joiners get the latest sensor sample; commands are never replayed.
                Qos::Stream => 1,
                Qos::Command => 0,
            })
            .subscriber_max_buffer_size(MAX_QUEUE)
            .subscriber_max_borrowed_samples(buffer.min(16))
            .enable_safe_overflow(true)
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(port_err(topic.name, "iceoryx2 service"))
    }

    fn event<T: Message>(&self, topic: Topic<T>) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>> {
        let name = service_name(topic.name)?;
        self.node
            .service_builder(&name)
            .event()
            .max_notifiers(MAX_PUBLISHERS)
            .max_listeners(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(port_err(topic.name, "iceoryx2 event service"))
    }

    pub fn publisher<T: Message>(&self, topic: Topic<T>, opts: crate::PublisherOptions) -> Result<IpcPublisher<T>> {
        let svc = self.pubsub(topic)?;
        let publisher = svc
            .publisher_builder()
            .initial_max_slice_len(opts.max_payload.max(1))
            // Sized once: a reallocating publisher can lose samples (iceoryx2 #655).
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(2)
            .create()
            .map_err(port_err(topic.name, "iceoryx2 publisher"))?;
        let notifier = self.event(topic)?.notifier_builder().create().map_err(port_err(topic.name, "iceoryx2 notifier"))?;
        Ok(IpcPublisher { publisher, notifier, topic: topic.name })
    }

    pub fn subscriber<T: Message>(&self, topic: Topic<T>, queue: Option<usize>) -> Result<IpcSubscriber<T>> {
        let svc = self.pubsub(topic)?;
        let subscriber = svc
            .subscriber_builder()
            .buffer_size(queue.unwrap_or(buffer_of(topic.qos)).clamp(1, MAX_QUEUE))
            .create()
            .map_err(port_err(topic.name, "iceoryx2 subscriber"))?;
        let subscriber = Rc::new(subscriber);
        let listener = Rc::new(self.event(topic)?.listener_builder().create().map_err(port_err(topic.name, "iceoryx2 listener"))?);
        let queue: Rc<dyn Queued> = subscriber.clone();
        self.waits.borrow_mut().add(&listener, Rc::downgrade(&queue))?;
        Ok(IpcSubscriber { subscriber, listener, topic: topic.name })
    }

    fn check_terminate(&self) -> Result<()> {
        if self.terminate.load(std::sync::atomic::Ordering::Acquire) {
            Err(TransportError::Terminated)
        } else {
            Ok(())
        }
    }

    /// Busy-polls instead of sleeping in epoll (`Context::set_spin`).
    pub fn set_spin(&self, on: bool) {
        self.spin.set(on);
    }

    pub fn wait(&self, timeout: Duration) -> Result<bool> {
        self.check_terminate()?;
        let mut waits = self.waits.borrow_mut();
        if waits.settle() {
            return Ok(true);
        }
        if waits.entries.is_empty() {
            drop(waits);
            self.sleep(timeout)?;
            return Ok(false);
        }
        let deadline = Instant::now() + timeout;
        loop {
            self.check_terminate()?;
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(false);
            }
            let woke = if self.spin.get() { waits.spin(left.min(SLICE), &self.terminate) } else { waits.poll(left.min(SLICE))? };
            if woke {
                return Ok(true);
            }
        }
    }

    pub fn sleep(&self, d: Duration) -> Result<()> {
        let deadline = std::time::Instant::now() + d;
        loop {
            self.check_terminate()?;
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return Ok(());
            }
            let _ = self.node.wait(left.min(SLICE));
        }
    }
}

pub(crate) struct IpcPublisher<T: Message> {
    publisher: Publisher<ipc::Service, [f32], T>,
    notifier: Notifier<ipc::Service>,
    topic: &'static str,
}

impl<T: Message> IpcPublisher<T> {
    pub fn publish_with(&mut self, header: &T, len: usize, fill: impl FnOnce(&mut [f32])) -> Result<usize> {
        let topic = self.topic;
        let mut sample = self.publisher.loan_slice_uninit(len).map_err(port_err(topic, "loan"))?;
        *sample.user_header_mut() = *header;
        // SAFETY: the chunk is POSIX shared memory, which the kernel zero-fills when the
        // segment is made and which afterwards only holds floats written through this type,
        // so its bytes are initialised, and every bit pattern is a valid f32. Not zeroing it
        // again spares a write of the whole frame per message.
        let mut sample = unsafe { sample.assume_init() };
        fill(sample.payload_mut());
        let n = sample.send().map_err(port_err(topic, "send"))?;
        self.notifier.notify().map_err(port_err(topic, "notify"))?;
        Ok(n)
    }
}

pub(crate) struct IpcSubscriber<T: Message> {
    subscriber: Rc<Subscriber<ipc::Service, [f32], T>>,
    listener: Rc<Listener<ipc::Service>>,
    topic: &'static str,
}

impl<T: Message> IpcSubscriber<T> {
    pub fn try_recv(&self) -> Result<Option<Received<T>>> {
        let s = self.subscriber.receive().map_err(port_err(self.topic, "receive"))?;
        Ok(s.map(|s| Received { inner: RecvInner::Ipc(s) }))
    }

    pub fn wait(&self, timeout: Duration) -> Result<()> {
        self.listener.timed_wait(|_| {}, timeout).map(|_| ()).map_err(port_err(self.topic, "wait"))
    }
}

pub(crate) fn cleanup_dead_nodes(stack: &str) -> Result<usize> {
    let cfg = config_for(stack)?;
    let mut cleaned = 0;
    Node::<ipc::Service>::list(&cfg, |state| {
        if let NodeState::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                cleaned += 1;
            }
        }
        CallbackProgression::Continue
    })
    .map_err(ipc_err("node list"))?;
    Ok(cleaned)
}

pub(crate) fn alive_nodes(stack: &str) -> Result<Vec<String>> {
    let cfg = config_for(stack)?;
    let mut names = vec![];
    Node::<ipc::Service>::list(&cfg, |state| {
        if let NodeState::Alive(view) = state {
            if let Some(d) = view.details() {
                names.push(d.name().as_str().to_string());
            }
        }
        CallbackProgression::Continue
    })
    .map_err(ipc_err("node list"))?;
    names.sort();
    Ok(names)
}

/// A message type's iceoryx2 type name.
type TypeName = fn() -> &'static str;

/// The publish-subscribe services of `stack` (its topics), with the message type their user
/// header declares and the number of nodes attached.
pub(crate) fn list_topics(stack: &str) -> Result<Vec<crate::TopicInfo>> {
    use iceoryx2::service::static_config::messaging_pattern::MessagingPattern;
    let cfg = config_for(stack)?;
    let types: [(&str, TypeName); 7] = [
        ("DepthFrame", type_name::<messages::DepthFrameHeader>),
        ("RobotPose", type_name::<messages::RobotPose>),
        ("Goal", type_name::<messages::Goal>),
        ("ActionChunk", type_name::<messages::ActionChunk>),
        ("KeyframeEmbedding", type_name::<messages::KeyframeEmbeddingHeader>),
        ("EpisodeEvent", type_name::<messages::EpisodeEvent>),
        ("LogLine", type_name::<messages::LogLine>),
    ];
    let mut topics = vec![];
    ipc::Service::list(&cfg, |s| {
        if let MessagingPattern::PublishSubscribe(ps) = s.static_details.messaging_pattern() {
            let header = ps.message_type_details().user_header.type_name().as_bytes_const();
            let nodes = s.dynamic_details.as_ref().map(|d| d.nodes.iter().filter(|n| matches!(n, NodeState::Alive(_))).count()).unwrap_or(0);
            topics.push(crate::TopicInfo {
                name: s.static_details.name().as_str().to_string(),
                type_name: types.iter().find(|t| t.1().as_bytes() == header).map(|t| t.0),
                // The QoS is what the service was created with (see `pubsub`).
                qos: Some(if ps.history_size() > 0 { Qos::Stream } else { Qos::Command }),
                nodes,
                heard: None,
            });
        }
        CallbackProgression::Continue
    })
    .map_err(ipc_err("service list"))?;
    topics.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(topics)
}

fn type_name<T: ZeroCopySend>() -> &'static str {
    // SAFETY: `type_name` only returns the type's constant name.
    unsafe { <T as ZeroCopySend>::type_name() }
}
