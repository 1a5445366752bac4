//! Thin wrappers over iceoryx2 publish-subscribe ports, of haptop's service
//! type [`RtIpc`] (`ipc::Service` with allocation-free sample loans).
//!
//! - [`open_node`]: one node per process, named after the service, in the
//!   domain given by its config prefix (`ipc_types::domain_config`).
//!   iceoryx2's own signal handling is disabled on the node: the runtime's
//!   [`crate::shutdown`] owns SIGINT/SIGTERM.
//! - [`Pub<T>`] / [`Sub<T>`]: open-or-create the topic of `T` with exactly the
//!   QoS of `T::TOPIC` (history, subscriber buffer, max publishers, max
//!   subscribers) and [`SUB_MAX_BORROWED`], so every process agrees on it; a
//!   `Sub` holds the newest sample in place (zero-copy); a service that exists with
//!   different QoS or another type version fails to open with an error that
//!   says so. Transient races (two processes creating the same service at
//!   once, a service being torn down while opened) are retried for up to 1 s.
//! - In steady state `publish` and `poll` allocate nothing (proved by the
//!   counting-allocator test `tests/alloc_free.rs`). Connecting to a NEW
//!   peer does allocate inside iceoryx2 (it maps the peer's segments): that
//!   happens on the first publish/poll after a peer appeared.
//! - [`cleanup_dead_nodes`], [`remove_all_resources`], [`census`],
//!   [`leftover_files`]: the launcher's and supervisor's resource hygiene.

use crate::clock::now_ns;
use crate::rt_service::RtIpc;
use core::fmt;
use iceoryx2::node::{NodeCreationFailure, NodeListFailure, NodeView};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PsFactory;
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern as StaticPattern;
use iceoryx2::service::{ServiceListError, ServiceRemoveError};
use ipc_types::TopicOf;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

/// The iceoryx2 node type every haptop process uses.
pub type IpcNode = Node<RtIpc>;

/// See [`ipc_types::input::FUTURE_TOLERANCE_NS`] (one definition).
pub use ipc_types::input::FUTURE_TOLERANCE_NS;

/// How long `Pub::new` / `Sub::new` retry a transient open/create race.
pub(crate) const OPEN_RETRY_TOTAL_MS: u64 = 1_000;
pub(crate) const OPEN_RETRY_STEP_MS: u64 = 10;
/// How long the cleanup of one dead node may wait for a concurrent cleaner.
const CLEANUP_TIMEOUT_MS: u64 = 500;

/// Everything that can go wrong in this module. The variants of the
/// steady-state calls (`Loan`, `Send`, `Receive`) are `Copy` data: building
/// them allocates nothing.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Error {
    /// Invalid domain prefix, node or service name.
    Config(String),
    /// The iceoryx2 node could not be created.
    Node(NodeCreationFailure),
    /// The topic's service could not be opened or created.
    Service {
        topic: &'static str,
        cause: PublishSubscribeOpenOrCreateError,
    },
    /// The publisher port could not be created (e.g. max publishers reached).
    Publisher {
        topic: &'static str,
        cause: PublisherCreateError,
    },
    /// The subscriber port could not be created (e.g. max subscribers reached).
    Subscriber {
        topic: &'static str,
        cause: SubscriberCreateError,
    },
    /// No sample could be loaned (steady state).
    Loan {
        topic: &'static str,
        cause: LoanError,
    },
    /// The sample could not be delivered (steady state).
    Send {
        topic: &'static str,
        cause: SendError,
    },
    /// Receiving failed (steady state).
    Receive {
        topic: &'static str,
        cause: ReceiveError,
    },
    /// Listing the domain's nodes failed.
    ListNodes(NodeListFailure),
    /// Listing the domain's services failed.
    ListServices(ServiceListError),
    /// A service could not be removed.
    RemoveService {
        service: String,
        cause: ServiceRemoveError,
    },
}

fn qos_hint(cause: &PublishSubscribeOpenOrCreateError) -> &'static str {
    use PublishSubscribeOpenError as O;
    match cause {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            O::IncompatibleTypes
            | O::DoesNotSupportRequestedMinBufferSize
            | O::DoesNotSupportRequestedMinHistorySize
            | O::DoesNotSupportRequestedMinSubscriberBorrowedSamples
            | O::DoesNotSupportRequestedAmountOfPublishers
            | O::DoesNotSupportRequestedAmountOfSubscribers
            | O::DoesNotSupportRequestedAmountOfNodes
            | O::IncompatibleOverflowBehavior
            | O::IncompatibleAttributes
            | O::VersionMismatch,
        ) => {
            ": the existing service was created with another type version or QoS than \
             ipc-types defines (a stale service from another build?); stop every haptop \
             process of this domain and remove its resources"
        }
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            O::ExceedsMaxNumberOfNodes,
        ) => ": too many nodes attached (dead nodes not yet cleaned up?)",
        _ => "",
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Config(s) => write!(f, "iceoryx2 configuration: {s}"),
            Error::Node(e) => write!(f, "cannot create the iceoryx2 node: {e:?}"),
            Error::Service { topic, cause } => {
                write!(
                    f,
                    "topic {topic}: cannot open or create the service: {cause:?}{}",
                    qos_hint(cause)
                )
            }
            Error::Publisher { topic, cause } => {
                write!(f, "topic {topic}: cannot create a publisher: {cause:?}")
            }
            Error::Subscriber { topic, cause } => {
                write!(f, "topic {topic}: cannot create a subscriber: {cause:?}")
            }
            Error::Loan { topic, cause } => write!(f, "topic {topic}: loan failed: {cause:?}"),
            Error::Send { topic, cause } => write!(f, "topic {topic}: send failed: {cause:?}"),
            Error::Receive { topic, cause } => {
                write!(f, "topic {topic}: receive failed: {cause:?}")
            }
            Error::ListNodes(e) => write!(f, "cannot list iceoryx2 nodes: {e:?}"),
            Error::ListServices(e) => write!(f, "cannot list iceoryx2 services: {e:?}"),
            Error::RemoveService { service, cause } => {
                write!(f, "cannot remove iceoryx2 service {service}: {cause:?}")
            }
        }
    }
}

impl std::error::Error for Error {}

/// The domain's iceoryx2 config (`ipc_types::domain_config`).
pub fn config_for(domain_prefix: &str) -> Result<iceoryx2::config::Config, Error> {
    ipc_types::domain_config(domain_prefix).map_err(Error::Config)
}

/// Creates this process's node: named `name` (the service name), in the
/// domain `domain_prefix`, with iceoryx2's signal handling disabled (the
/// runtime's `shutdown` module owns SIGINT/SIGTERM). Creating a node also
/// removes the stale resources of dead nodes of the domain (iceoryx2
/// default `cleanup_dead_nodes_on_creation`).
pub fn open_node(name: &str, domain_prefix: &str) -> Result<IpcNode, Error> {
    let config = config_for(domain_prefix)?;
    let node_name = NodeName::new(name)
        .map_err(|e| Error::Config(format!("invalid node name {name:?}: {e:?}")))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<RtIpc>()
        .map_err(Error::Node)
}

fn is_transient(e: &PublishSubscribeOpenOrCreateError) -> bool {
    use PublishSubscribeCreateError as C;
    use PublishSubscribeOpenError as O;
    use PublishSubscribeOpenOrCreateError as E;
    matches!(
        e,
        E::SystemInFlux
            | E::PublishSubscribeOpenError(
                O::DoesNotExist | O::IsMarkedForDestruction | O::HangsInCreation | O::Interrupt
            )
            | E::PublishSubscribeCreateError(
                C::AlreadyExists
                    | C::IsBeingCreatedByAnotherInstance
                    | C::HangsInCreation
                    | C::Interrupt
            )
    )
}

/// Samples a [`Sub`] borrows at once: the newest it holds, and the next
/// one for the instant of a `receive` (iceoryx2's default, made explicit:
/// the publisher's pool is sized for it).
pub const SUB_MAX_BORROWED: usize = 2;

/// Opens, or creates, the service of `T::TOPIC` with its QoS.
fn open_service<T: TopicOf>(node: &IpcNode) -> Result<PsFactory<RtIpc, T, ()>, Error> {
    let q = T::TOPIC;
    let name = ServiceName::new(q.name)
        .map_err(|e| Error::Config(format!("invalid service name {:?}: {e:?}", q.name)))?;
    let mut waited_ms = 0;
    loop {
        let r = node
            .service_builder(&name)
            .publish_subscribe::<T>()
            .history_size(q.history)
            .subscriber_max_buffer_size(q.buffer)
            .max_publishers(q.max_publishers)
            .max_subscribers(q.max_subscribers)
            .subscriber_max_borrowed_samples(SUB_MAX_BORROWED)
            .open_or_create();
        match r {
            Ok(f) => return Ok(f),
            Err(e) if is_transient(&e) && waited_ms < OPEN_RETRY_TOTAL_MS => {
                std::thread::sleep(std::time::Duration::from_millis(OPEN_RETRY_STEP_MS));
                waited_ms += OPEN_RETRY_STEP_MS;
            }
            Err(cause) => {
                return Err(Error::Service {
                    topic: q.name,
                    cause,
                })
            }
        }
    }
}

/// A publisher of `T` on `T::TOPIC`. Stamps `t_ns` and `seq` (+1 per
/// sample, starting at 1).
pub struct Pub<T: TopicOf> {
    // field order = drop order: the port before its service
    publisher: Publisher<RtIpc, T, ()>,
    _service: PsFactory<RtIpc, T, ()>,
    seq: u64,
    sent: u64,
    errors: u64,
}

impl<T: TopicOf> fmt::Debug for Pub<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Pub")
            .field("topic", &T::TOPIC.name)
            .field("seq", &self.seq)
            .field("errors", &self.errors)
            .finish()
    }
}

impl<T: TopicOf> Pub<T> {
    /// Opens or creates the topic's service and a publisher on it. Fails if
    /// the topic already has `max_publishers` live (or not yet cleaned-up)
    /// publishers.
    pub fn new(node: &IpcNode) -> Result<Self, Error> {
        let service = open_service::<T>(node)?;
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(|cause| Error::Publisher {
                topic: T::TOPIC.name,
                cause,
            })?;
        Ok(Self {
            publisher,
            _service: service,
            seq: 0,
            sent: 0,
            errors: 0,
        })
    }

    /// Stamps `t_ns = now_ns()` and the next `seq` into `sample`, then
    /// loans, writes and sends it. No allocation in steady state.
    #[inline]
    pub fn publish(&mut self, sample: &mut T) -> Result<(), Error> {
        self.send(sample, now_ns())
    }

    /// Like [`publish`](Self::publish) but keeps a non-zero `t_ns` the caller
    /// set (e.g. the acquisition time of a laser scan); a zero `t_ns` is
    /// stamped with `now_ns()`.
    #[inline]
    pub fn publish_stamped(&mut self, sample: &mut T) -> Result<(), Error> {
        let t = if sample.t_ns() != 0 {
            sample.t_ns()
        } else {
            now_ns()
        };
        self.send(sample, t)
    }

    fn send(&mut self, sample: &mut T, t_ns: u64) -> Result<(), Error> {
        let seq = self.seq + 1;
        sample.stamp(t_ns, seq);
        let loaned = match self.publisher.loan_uninit() {
            Ok(l) => l,
            Err(cause) => {
                self.errors += 1;
                return Err(Error::Loan {
                    topic: T::TOPIC.name,
                    cause,
                });
            }
        };
        match loaned.write_payload(*sample).send() {
            Ok(_) => {
                self.seq = seq;
                self.sent += 1;
                Ok(())
            }
            Err(cause) => {
                self.errors += 1;
                Err(Error::Send {
                    topic: T::TOPIC.name,
                    cause,
                })
            }
        }
    }

    /// Connects to subscribers that appeared since the last send and hands
    /// them the topic's history, without sending a new sample (iceoryx2 does
    /// this implicitly on every send; a slow or event-driven publisher calls
    /// it periodically so a late subscriber gets the last sample promptly).
    /// May allocate when a new subscriber connects.
    pub fn update_connections(&self) -> Result<(), Error> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.publisher
            .update_connections()
            .map_err(|e| Error::Send {
                topic: T::TOPIC.name,
                cause: SendError::ConnectionError(e),
            })
    }

    /// `seq` of the last sample sent (0 = none yet).
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Continues numbering after `seq` (a restarted producer that restored
    /// its state from the topic's history).
    pub fn continue_after(&mut self, seq: u64) {
        self.seq = seq;
    }

    /// Samples sent.
    pub fn sent(&self) -> u64 {
        self.sent
    }

    /// Failed publish calls.
    pub fn errors(&self) -> u64 {
        self.errors
    }
}

/// How late the current loop cycle of this process runs \[ns\] (wake-up
/// minus the deadline it serves), set by the service loop before each body
/// run; 0 outside a loop.
static CYCLE_LATENESS_NS: AtomicU64 = AtomicU64::new(0);

/// Tells [`is_fresh`] how late the current cycle runs (the service loop calls
/// this; a hand-written loop may too).
#[inline]
pub fn set_cycle_lateness_ns(ns: u64) {
    CYCLE_LATENESS_NS.store(ns, Ordering::Relaxed);
}

/// The current cycle's lateness \[ns\].
#[inline]
pub fn cycle_lateness_ns() -> u64 {
    CYCLE_LATENESS_NS.load(Ordering::Relaxed)
}

/// True when a sample stamped `t_ns` may be used as fresh at `now_ns` with
/// the age limit `max_age_ns`: it was ever stamped (`t_ns != 0`), it is not
/// from the future by more than [`FUTURE_TOLERANCE_NS`], and it is at most
/// `max_age_ns` plus the current cycle's lateness old.
///
/// The lateness term: an age is judged against the time the cycle was *due*.
/// When the whole machine stalls (a virtual machine's vCPU descheduled, an
/// SMI), the producer stalled as well, and its last sample is as fresh as it
/// would have been without the stall; judging it against the late wake-up
/// would declare a healthy producer dead. A producer that really died stops
/// stamping, so its sample's age keeps growing and still trips the limit (one
/// cycle's lateness later at most). On a real-time host the lateness is
/// microseconds and this changes nothing.
#[inline]
pub fn is_fresh(t_ns: u64, now_ns: u64, max_age_ns: u64) -> bool {
    t_ns != 0
        && t_ns <= now_ns.saturating_add(FUTURE_TOLERANCE_NS)
        && now_ns.saturating_sub(t_ns) <= max_age_ns.saturating_add(cycle_lateness_ns())
}

/// The clock a step judges its inputs' ages against: the time this cycle
/// was due, `now_ns` minus the current cycle's lateness (see [`is_fresh`]
/// for why a late wake-up must not age the inputs).
#[inline]
pub fn step_clock_ns(now_ns: u64) -> u64 {
    now_ns.saturating_sub(cycle_lateness_ns())
}

/// A subscriber of `T` that holds the newest sample in place, in the
/// publisher's shared memory: zero-copy on the receiving side too. Every
/// older sample is returned to its publisher as soon as a newer one arrives,
/// so a `Sub` borrows at most one chunk between polls (two for the instant
/// of a `receive`: [`SUB_MAX_BORROWED`], which the publisher's pool is
/// sized for).
///
/// A held sample stays valid when its publisher dies: iceoryx2 keeps the
/// connection (and its data-segment mapping) of a departed publisher while
/// a sample of it is borrowed. It removes that connection on a `receive`
/// after the sample was replaced, or when the `Sub` is dropped; until then
/// the departed publisher's segment (one pool, e.g. 35 chunks) stays mapped
/// and its connection file stays in /dev/shm. Chunks are mapped read-only
/// on the receiving side and never reused while borrowed, so a check of a
/// held sample and its later use see the same bytes.
/// `T: Default` is the all-zero sample (`seq` 0 = never published) for every
/// ipc-types sample.
pub struct Sub<T: TopicOf + Default> {
    // Declared first, so it is dropped (and the chunk returned) before the
    // subscriber port it came from.
    latest: Option<Sample<RtIpc, T, ()>>,
    subscriber: Subscriber<RtIpc, T, ()>,
    _service: PsFactory<RtIpc, T, ()>,
    received: u64,
    errors: u64,
}

impl<T: TopicOf + Default> fmt::Debug for Sub<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Sub")
            .field("topic", &T::TOPIC.name)
            .field("have", &self.latest.is_some())
            .field("received", &self.received)
            .finish()
    }
}

impl<T: TopicOf + Default> Sub<T> {
    /// Opens or creates the topic's service and a subscriber on it. Live
    /// publishers deliver their history (the last `T::TOPIC.history`
    /// samples) to the new subscriber on their next send; see
    /// [`wait_for_sample`](Self::wait_for_sample).
    pub fn new(node: &IpcNode) -> Result<Self, Error> {
        let service = open_service::<T>(node)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(T::TOPIC.buffer)
            .create()
            .map_err(|cause| Error::Subscriber {
                topic: T::TOPIC.name,
                cause,
            })?;
        Ok(Self {
            latest: None,
            subscriber,
            _service: service,
            received: 0,
            errors: 0,
        })
    }

    /// Drains every pending sample, keeping the newest (in place, not
    /// copied). Returns whether a new sample arrived. No allocation in
    /// steady state; each superseded sample is returned to its publisher at
    /// once.
    #[inline]
    pub fn poll(&mut self) -> Result<bool, Error> {
        let mut got = false;
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    self.latest = Some(sample);
                    self.received += 1;
                    got = true;
                }
                Ok(None) => return Ok(got),
                Err(cause) => {
                    self.errors += 1;
                    return Err(Error::Receive {
                        topic: T::TOPIC.name,
                        cause,
                    });
                }
            }
        }
    }

    /// Drains every pending sample, calling `f` on each in arrival order and
    /// caching the newest (for a topic with many publishers, such as
    /// `ServiceHealth`, where the newest alone would hide the others).
    /// Returns how many arrived. No allocation.
    pub fn poll_each<F: FnMut(&T)>(&mut self, mut f: F) -> Result<usize, Error> {
        let mut n = 0;
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    f(sample.payload());
                    self.latest = Some(sample);
                    self.received += 1;
                    n += 1;
                }
                Ok(None) => return Ok(n),
                Err(cause) => {
                    self.errors += 1;
                    return Err(Error::Receive {
                        topic: T::TOPIC.name,
                        cause,
                    });
                }
            }
        }
    }

    /// The newest sample ever received, however old.
    #[inline]
    pub fn latest(&self) -> Option<&T> {
        self.latest.as_ref().map(|s| s.payload())
    }

    /// The newest sample if it is fresh at `now_ns` under `max_age_ns` (see
    /// [`is_fresh`]). A stale sample is never returned.
    #[inline]
    pub fn fresh(&self, now_ns: u64, max_age_ns: u64) -> Option<&T> {
        match self.latest() {
            Some(s) if is_fresh(s.t_ns(), now_ns, max_age_ns) => Some(s),
            _ => None,
        }
    }

    /// The newest sample with its age at the step clock of a cycle woken at
    /// `now_ns` ([`step_clock_ns`]): what a step's inputs are made of.
    #[inline]
    pub fn aged(&self, now_ns: u64) -> Option<ipc_types::Aged<'_, T>> {
        ipc_types::Aged::at(self.latest(), step_clock_ns(now_ns))
    }

    /// Age of the newest sample at `now_ns` \[ns\] (negative: from the future).
    pub fn age_ns(&self, now_ns: u64) -> Option<i64> {
        self.latest().map(|s| now_ns as i64 - s.t_ns() as i64)
    }

    /// Samples received since creation.
    pub fn received(&self) -> u64 {
        self.received
    }

    /// Failed polls.
    pub fn errors(&self) -> u64 {
        self.errors
    }

    /// Setup helper (NOT for the RT loop: it sleeps): polls every 1 ms until
    /// a sample is cached or `timeout_ms` passed; returns whether one is.
    /// A restarted service uses it to pick up a live publisher's history.
    pub fn wait_for_sample(&mut self, timeout_ms: u64) -> bool {
        let end = now_ns() + timeout_ms * 1_000_000;
        loop {
            let _ = self.poll();
            let have = self.latest.is_some();
            if have || now_ns() >= end {
                return have;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
}

/// One node of a domain, as [`census`] sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    /// Node name (= service name for haptop processes).
    pub name: String,
    /// Owning process id (0 if unknown).
    pub pid: i32,
    /// `true` alive, `false` dead (its process is gone, resources remain).
    pub alive: bool,
}

/// What lives in a domain.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Census {
    /// Alive and dead nodes with a readable state.
    pub nodes: Vec<NodeInfo>,
    /// Nodes whose state could not be read (permissions, corrupted).
    pub unreadable_nodes: usize,
    /// Names of the services of the domain.
    pub services: Vec<String>,
}

impl Census {
    /// Alive nodes.
    pub fn alive_nodes(&self) -> usize {
        self.nodes.iter().filter(|n| n.alive).count()
    }
    /// Dead nodes not yet cleaned up.
    pub fn dead_nodes(&self) -> usize {
        self.nodes.iter().filter(|n| !n.alive).count()
    }
    /// True when nothing of the domain is left.
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty() && self.unreadable_nodes == 0 && self.services.is_empty()
    }
}

/// Lists the nodes and services of a domain (setup/diagnostics; allocates).
pub fn census(domain_prefix: &str) -> Result<Census, Error> {
    let config = config_for(domain_prefix)?;
    let mut c = Census::default();
    Node::<RtIpc>::list(&config, |state| {
        let (view_name, pid, alive) = match &state {
            NodeState::Alive(v) => (
                v.details().as_ref().map(|d| d.name().to_string()),
                v.details()
                    .as_ref()
                    .map(|d| d.process_id().value())
                    .unwrap_or(0),
                true,
            ),
            NodeState::Dead(v) => (
                v.details().as_ref().map(|d| d.name().to_string()),
                v.details()
                    .as_ref()
                    .map(|d| d.process_id().value())
                    .unwrap_or(0),
                false,
            ),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {
                c.unreadable_nodes += 1;
                return CallbackProgression::Continue;
            }
        };
        c.nodes.push(NodeInfo {
            name: view_name.unwrap_or_default(),
            pid,
            alive,
        });
        CallbackProgression::Continue
    })
    .map_err(Error::ListNodes)?;
    RtIpc::list(&config, |s| {
        c.services.push(s.static_details.name().to_string());
        CallbackProgression::Continue
    })
    .map_err(Error::ListServices)?;
    Ok(c)
}

/// Removes the stale resources of every dead node of the domain (a node is
/// dead when its process is gone; reap children with `waitpid` first).
/// Returns how many dead nodes were cleaned up.
pub fn cleanup_dead_nodes(domain_prefix: &str) -> Result<usize, Error> {
    let config = config_for(domain_prefix)?;
    let mut n = 0;
    Node::<RtIpc>::list(&config, |state| {
        if let NodeState::Dead(view) = state {
            // blocking: iceoryx2 serialises dead-node cleanup process-wide
            // (a try_ fails while another thread cleans any dead node)
            if view
                .blocking_remove_stale_resources(std::time::Duration::from_millis(
                    CLEANUP_TIMEOUT_MS,
                ))
                .is_ok()
            {
                n += 1;
            }
        }
        CallbackProgression::Continue
    })
    .map_err(Error::ListNodes)?;
    Ok(n)
}

/// What [`remove_all_resources`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Dead nodes whose stale resources were removed.
    pub dead_nodes_removed: usize,
    /// Services removed by force (no alive node used them).
    pub services_removed: usize,
    /// Services kept because an alive node still uses them.
    pub services_in_use: usize,
    /// The domain's persistent node-counter segment, removed once nothing
    /// else is left (0 or 1).
    pub global_segments_removed: usize,
    /// What is left of the domain afterwards.
    pub left: Census,
}

fn simple_pattern(p: &StaticPattern) -> Option<MessagingPattern> {
    match p {
        StaticPattern::PublishSubscribe(_) => Some(MessagingPattern::PublishSubscribe),
        StaticPattern::Event(_) => Some(MessagingPattern::Event),
        StaticPattern::RequestResponse(_) => Some(MessagingPattern::RequestResponse),
        StaticPattern::Blackboard(_) => Some(MessagingPattern::Blackboard),
        #[allow(unreachable_patterns)]
        _ => None,
    }
}

/// End-of-flight cleanup of a whole domain, for the launcher: removes the
/// stale resources of dead nodes, then force-removes every service of the
/// domain that no ALIVE node uses (a service whose nodes all died is left
/// behind by iceoryx2 until someone removes it). Services still used by an
/// alive node are kept and counted. When nothing is left, also removes the
/// domain's persistent global segment. Returns what is left.
pub fn remove_all_resources(domain_prefix: &str) -> Result<CleanupReport, Error> {
    let config = config_for(domain_prefix)?;
    let mut report = CleanupReport {
        dead_nodes_removed: cleanup_dead_nodes(domain_prefix)?,
        ..Default::default()
    };

    let mut to_remove: Vec<(ServiceName, MessagingPattern)> = Vec::new();
    RtIpc::list(&config, |s| {
        let in_use = s
            .dynamic_details
            .as_ref()
            .map(|d| d.nodes.iter().any(|n| matches!(n, NodeState::Alive(_))))
            .unwrap_or(false);
        if in_use {
            report.services_in_use += 1;
        } else if let Some(p) = simple_pattern(s.static_details.messaging_pattern()) {
            to_remove.push((*s.static_details.name(), p));
        }
        CallbackProgression::Continue
    })
    .map_err(Error::ListServices)?;

    if !to_remove.is_empty() {
        // A short-lived node of the domain to issue the removals from.
        let node = NodeBuilder::new()
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<RtIpc>()
            .map_err(Error::Node)?;
        for (name, pattern) in &to_remove {
            // SAFETY: no alive node uses this service (checked above), which
            // is force_remove_service's precondition.
            match unsafe { node.force_remove_service(name, *pattern) } {
                Ok(true) => report.services_removed += 1,
                Ok(false) => {}
                Err(cause) => {
                    return Err(Error::RemoveService {
                        service: name.to_string(),
                        cause,
                    })
                }
            }
        }
    }
    report.left = census(domain_prefix)?;
    if report.left.is_empty() {
        report.global_segments_removed = remove_global_segments(domain_prefix);
    }
    Ok(report)
}

/// iceoryx2 keeps one PERSISTENT shared-memory segment per domain (the
/// global node counter, `/dev/shm/<prefix>…_node.<version>.global_mgmt`);
/// nothing in its public API removes it. Once the domain has no node and no
/// service left, it is unused and removed here (`shm_unlink`).
fn remove_global_segments(domain_prefix: &str) -> usize {
    let Ok(rd) = std::fs::read_dir("/dev/shm") else {
        return 0;
    };
    let mut n = 0;
    for e in rd.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with(domain_prefix) && name.ends_with(".global_mgmt") {
            let Ok(c) = std::ffi::CString::new(format!("/{name}")) else {
                continue;
            };
            // SAFETY: `c` is a valid NUL-terminated name.
            if unsafe { libc::shm_unlink(c.as_ptr()) } == 0 {
                n += 1;
            }
        }
    }
    n
}

/// Files of the domain still present on disk: entries under the iceoryx2
/// root path (recursively) and in `/dev/shm` whose name starts with the
/// prefix. Empty after a clean shutdown. For tests and `haptop` diagnostics.
pub fn leftover_files(domain_prefix: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut roots: Vec<PathBuf> = vec![PathBuf::from("/dev/shm")];
    if let Ok(c) = config_for(domain_prefix) {
        let root = c.global.root_path().to_string();
        roots.push(PathBuf::from(root));
    }
    fn walk(dir: &std::path::Path, prefix: &str, depth: usize, out: &mut Vec<PathBuf>) {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return;
        };
        for e in rd.flatten() {
            let p = e.path();
            let name_matches = e.file_name().to_string_lossy().starts_with(prefix);
            if name_matches {
                out.push(p.clone());
            }
            if depth > 0 && e.file_type().map(|t| t.is_dir()).unwrap_or(false) {
                walk(&p, prefix, depth - 1, out);
            }
        }
    }
    for r in &roots {
        walk(r, domain_prefix, 3, &mut out);
    }
    out.sort();
    out.dedup();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn freshness_rule() {
        let now = 10_000_000_000;
        // never stamped
        assert!(!is_fresh(0, now, u64::MAX));
        // exactly at the limit: fresh; 1 ns beyond: stale
        assert!(is_fresh(now - 50_000_000, now, 50_000_000));
        assert!(!is_fresh(now - 50_000_001, now, 50_000_000));
        // from the future within tolerance: fresh; beyond: never
        assert!(is_fresh(now + FUTURE_TOLERANCE_NS, now, 1));
        assert!(!is_fresh(now + FUTURE_TOLERANCE_NS + 1, now, u64::MAX));
        // saturation near 0 and u64::MAX does not wrap
        assert!(!is_fresh(u64::MAX, 5, u64::MAX));
        assert!(is_fresh(1, 0, 0));
    }

    #[test]
    fn bad_prefix_and_names_are_errors_not_panics() {
        assert!(matches!(
            open_node("x", "bad/prefix"),
            Err(Error::Config(_))
        ));
        assert!(matches!(
            open_node("bad/name\0", "haptop_unit_badname_"),
            Err(Error::Config(_))
        ));
    }
}
