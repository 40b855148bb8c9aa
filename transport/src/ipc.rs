//! The iceoryx2 backend: shared-memory publish-subscribe, and a doorbell per topic
//! (`bell`) that publishers ring and contexts sleep on.

use crate::bell::{sleep_on, spin_on, Bell};
use crate::{ipc_err, port_err, Message, Received, RecvInner, Result, TransportError};
use iceoryx2::node::NodeView;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2_bb_system_types::file_name::FileName;
use messages::{Qos, Topic};
use std::cell::{Cell, RefCell};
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
    stack: String,
    waits: RefCell<Vec<WaitEntry>>,
    /// Shared with the subscribers, whose own waits (`recv_timeout`) spin with the context's.
    spin: Rc<Cell<bool>>,
    terminate: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

/// A subscriber as its context's wait sees it: its topic's doorbell, and the ring count the
/// last wait left it at. A count that moved since means samples may be queued, so a sample
/// sent after the caller drained its subscribers still ends the next wait at once.
struct WaitEntry {
    bell: Weak<Bell>,
    seen: u32,
}

/// Waits are cut into slices this long so that a termination request is seen promptly.
const SLICE: Duration = Duration::from_millis(100);
/// A spinning wait looks up from its bells this often, to see a termination request at once.
const SPIN_SLICE: Duration = Duration::from_millis(1);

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
        Ok(Self { node, stack: stack.to_string(), waits: RefCell::new(Vec::new()), spin: Rc::new(Cell::new(false)), terminate })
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
        Ok(IpcPublisher { publisher, bell: Bell::open(&self.stack, topic.name)?, topic: topic.name })
    }

    pub fn subscriber<T: Message>(&self, topic: Topic<T>, queue: Option<usize>) -> Result<IpcSubscriber<T>> {
        let svc = self.pubsub(topic)?;
        let subscriber = svc
            .subscriber_builder()
            .buffer_size(queue.unwrap_or(buffer_of(topic.qos)).clamp(1, MAX_QUEUE))
            .create()
            .map_err(port_err(topic.name, "iceoryx2 subscriber"))?;
        let bell = Rc::new(Bell::open(&self.stack, topic.name)?);
        let seen = bell.rings();
        self.waits.borrow_mut().push(WaitEntry { bell: Rc::downgrade(&bell), seen });
        Ok(IpcSubscriber { subscriber, bell, seen: Cell::new(seen), spin: self.spin.clone(), topic: topic.name })
    }

    fn check_terminate(&self) -> Result<()> {
        if self.terminate.load(std::sync::atomic::Ordering::Acquire) {
            Err(TransportError::Terminated)
        } else {
            Ok(())
        }
    }

    /// Busy-polls the doorbells instead of sleeping on them (`Context::set_spin`).
    pub fn set_spin(&self, on: bool) {
        self.spin.set(on);
    }

    pub fn wait(&self, timeout: Duration) -> Result<bool> {
        self.check_terminate()?;
        let mut entries = self.waits.borrow_mut();
        entries.retain(|e| e.bell.strong_count() > 0);
        if entries.is_empty() {
            drop(entries);
            self.sleep(timeout)?;
            return Ok(false);
        }
        let bells: Vec<Rc<Bell>> = entries.iter().filter_map(|e| e.bell.upgrade()).collect();
        let deadline = Instant::now() + timeout;
        loop {
            if entries.iter().zip(&bells).any(|(e, b)| e.seen != b.rings()) {
                // Counts read now or later are covered: the caller drains after this returns.
                for (e, b) in entries.iter_mut().zip(&bells) {
                    e.seen = b.rings();
                }
                return Ok(true);
            }
            self.check_terminate()?;
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(false);
            }
            // Every count equals `seen` just above; one that moved since ends the slice.
            let pairs: Vec<(&Bell, u32)> = bells.iter().map(|b| b.as_ref()).zip(entries.iter().map(|e| e.seen)).collect();
            if self.spin.get() {
                spin_on(&pairs, left.min(SPIN_SLICE));
            } else {
                sleep_on(&pairs, left.min(SLICE))?;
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
    bell: Bell,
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
        // After the send, so a waiter that sees the new count finds the sample queued.
        self.bell.ring();
        Ok(n)
    }
}

pub(crate) struct IpcSubscriber<T: Message> {
    subscriber: Subscriber<ipc::Service, [f32], T>,
    bell: Rc<Bell>,
    /// The ring count this subscriber's own waits left it at (`recv_timeout`).
    seen: Cell<u32>,
    spin: Rc<Cell<bool>>,
    topic: &'static str,
}

impl<T: Message> IpcSubscriber<T> {
    pub fn try_recv(&self) -> Result<Option<Received<T>>> {
        let s = self.subscriber.receive().map_err(port_err(self.topic, "receive"))?;
        Ok(s.map(|s| Received { inner: RecvInner::Ipc(s) }))
    }

    pub fn wait(&self, timeout: Duration) -> Result<()> {
        let now = self.bell.rings();
        if now == self.seen.get() {
            if self.spin.get() {
                spin_on(&[(&self.bell, now)], timeout);
            } else {
                sleep_on(&[(&self.bell, now)], timeout)?;
            }
        }
        self.seen.set(self.bell.rings());
        Ok(())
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
    let types: [(&str, TypeName); 8] = [
        ("DepthFrame", type_name::<messages::DepthFrameHeader>),
        ("RobotPose", type_name::<messages::RobotPose>),
        ("Goal", type_name::<messages::Goal>),
        ("ActionChunk", type_name::<messages::ActionChunk>),
        ("KeyframeEmbedding", type_name::<messages::KeyframeEmbeddingHeader>),
        ("EpisodeEvent", type_name::<messages::EpisodeEvent>),
        ("LogLine", type_name::<messages::LogLine>),
        ("ActionLabel", type_name::<messages::ActionLabel>),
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
