//! Typed publisher and subscriber ports over the services of `ins-messages`.
//!
//! Every data service has a companion event service: a publisher notifies it after sending,
//! and a subscriber's listener is what the stage's wait loop sleeps on. Samples are copied out
//! of shared memory on receive (they are small, plain data), so a stage never holds a loan.
//!
//! On a service ordered by `imu_seq` (or `stream_seq`, see [`ins_messages::Order`]) an input
//! takes every sample once: a sample at or below the last one taken is a duplicate (a
//! restarted producer repeating what its predecessor already sent) and is dropped, and a jump
//! of one publisher's `stream_seq` between two samples taken is counted as lost on the way.

use std::cell::{Cell, RefCell};
use std::collections::{HashMap, VecDeque};
use std::rc::Rc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError as OpenErr;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError as OoCErr;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use ins_messages::layout::Layout;
use ins_messages::topics::topic_number;
use ins_messages::{
    Delivery, HEADER_CUT, HEADER_END_OF_STREAM, Header, Order, StageId, Stamped, Topic,
};

use crate::clock::mono_ns;
use crate::error::{PublishError, ReceiveError, SetupError};
use crate::liveness::{InputMark, Shared};

pub(crate) type Svc = ipc::Service;

/// Service attribute holding the payload's layout fingerprint.
pub const LAYOUT_ATTRIBUTE: &str = "ins.layout";

/// Port-name prefix of a tool's subscriber (`ins topics/echo/hz/status`): publishers never
/// wait for such a subscriber, they drop what does not fit its queue, uncounted, so a tool
/// watching a run never slows it nor changes its figures.
pub const TOOL_PORT_PREFIX: &str = "ins.tool";

/// Whether the subscriber with port id `receiver` on `service` is a tool's (named with
/// [`TOOL_PORT_PREFIX`]).
fn is_tool_subscriber<P>(service: &PubSubFactory<Svc, [P], ()>, receiver: u128) -> bool
where
    P: iceoryx2::prelude::ZeroCopySend + core::fmt::Debug,
{
    let mut tool = false;
    service.dynamic_config().list_subscribers(|d| {
        if d.subscriber_id.value() == receiver {
            tool = d.subscriber_name.as_str().starts_with(TOOL_PORT_PREFIX);
            CallbackProgression::Stop
        } else {
            CallbackProgression::Continue
        }
    });
    tool
}

/// The data service of a topic and its wake-up event service.
pub(crate) type TopicServices<T> = (
    PubSubFactory<Svc, [<T as Topic>::Payload], ()>,
    iceoryx2::service::port_factory::event::PortFactory<Svc>,
);

/// Opens (or creates) the data service and its wake-up event service of a topic, with the
/// limits of its spec and the layout fingerprint as a required attribute.
pub(crate) fn open_topic<T: Topic>(
    node: &Node<Svc>,
    domain: &str,
) -> Result<TopicServices<T>, SetupError> {
    let spec = T::SPEC;
    let name = spec.service_name();
    let service_err = |reason: String| SetupError::Service {
        service: name.clone(),
        domain: domain.to_string(),
        reason,
    };
    let service_name =
        ServiceName::new(&name).map_err(|e| service_err(format!("bad name: {e:?}")))?;
    let fingerprint = format!("{:016x}", T::Payload::FINGERPRINT);
    let key = AttributeKey::new(LAYOUT_ATTRIBUTE.as_bytes())
        .map_err(|e| service_err(format!("attribute key: {e:?}")))?;
    let value = AttributeValue::new(fingerprint.as_bytes())
        .map_err(|e| service_err(format!("attribute value: {e:?}")))?;
    let verifier = AttributeVerifier::new()
        .require(&key, &value)
        .map_err(|e| service_err(format!("attribute: {e:?}")))?;
    let data = node
        .service_builder(&service_name)
        .publish_subscribe::<[T::Payload]>()
        .enable_safe_overflow(false)
        .history_size(spec.history)
        .subscriber_max_buffer_size(spec.max_subscriber_buffer)
        .subscriber_max_borrowed_samples(2)
        .max_publishers(spec.max_publishers)
        .max_subscribers(spec.max_subscribers)
        .max_nodes(spec.max_nodes)
        .open_or_create_with_attributes(&verifier)
        .map_err(|e| service_err(explain_open_error(e, &fingerprint)))?;

    let event_name = ServiceName::new(&spec.event_name())
        .map_err(|e| service_err(format!("bad event name: {e:?}")))?;
    let event = node
        .service_builder(&event_name)
        .event()
        .max_notifiers(spec.max_publishers + 2)
        .max_listeners(spec.max_subscribers + 2)
        .max_nodes(spec.max_nodes + 4)
        // A new publisher's notifier wakes the subscribers, so a subscriber waiting for its
        // publisher to appear sleeps on an event instead of polling.
        .notifier_created_event(EventId::new(1))
        .open_or_create()
        .map_err(|e| service_err(format!("wake-up event service: {e:?}")))?;
    Ok((data, event))
}

fn explain_open_error(e: OoCErr, fingerprint: &str) -> String {
    match e {
        OoCErr::PublishSubscribeOpenError(OpenErr::IncompatibleTypes) => {
            "the service exists with another payload type (name, size or alignment differ): \
             a stage built from another version of ins-messages is using this domain; stop it \
             or use another domain"
                .to_string()
        }
        OoCErr::PublishSubscribeOpenError(OpenErr::IncompatibleAttributes) => format!(
            "the service exists with another payload layout (this build's fingerprint is \
             {fingerprint}): a stage built from another version of ins-messages is using this \
             domain; stop it or use another domain"
        ),
        OoCErr::PublishSubscribeOpenError(OpenErr::IncompatibleOverflowBehavior)
        | OoCErr::PublishSubscribeOpenError(OpenErr::DoesNotSupportRequestedMinBufferSize)
        | OoCErr::PublishSubscribeOpenError(OpenErr::DoesNotSupportRequestedMinHistorySize)
        | OoCErr::PublishSubscribeOpenError(
            OpenErr::DoesNotSupportRequestedAmountOfPublishers
            | OpenErr::DoesNotSupportRequestedAmountOfSubscribers
            | OpenErr::DoesNotSupportRequestedAmountOfNodes,
        ) => format!(
            "the service exists with other limits ({e:?}): it was created by another version; \
             stop the processes of this domain and run the clean-up"
        ),
        OoCErr::PublishSubscribeOpenError(OpenErr::ExceedsMaxNumberOfNodes) => {
            "too many processes have the service open (dead ones may not be cleaned up yet)"
                .to_string()
        }
        other => format!("{other:?}"),
    }
}

/// Retries of a full subscriber spent yielding before the retries sleep.
const SPIN_RETRIES: u64 = 2;
/// First sleep between retries of a full subscriber; it doubles with every retry up to
/// [`BACKPRESSURE_NAP_MAX`]. A full queue of 512 samples takes far longer to drain than the
/// longest nap, so the consumer never waits for this publisher.
const BACKPRESSURE_NAP: Duration = Duration::from_micros(50);
/// Longest sleep between retries of a full subscriber.
const BACKPRESSURE_NAP_MAX: Duration = Duration::from_millis(1);

/// The sleep before retry `retries` of a full subscriber (none while spinning).
fn backpressure_nap(retries: u64) -> Option<Duration> {
    let naps = retries.checked_sub(SPIN_RETRIES)?;
    Some(
        BACKPRESSURE_NAP
            .saturating_mul(1u32 << naps.min(16))
            .min(BACKPRESSURE_NAP_MAX),
    )
}

/// Sends of one sample again after an interrupted wait, at most.
const SEND_RETRIES: u32 = 100;

/// Time after which a subscriber given up on is waited for again: the handler is called only
/// while its queue is full, so this long without a call means it took samples meanwhile.
const RECOVERED_AFTER: Duration = Duration::from_millis(100);

/// Per receiver: when the handler last saw its queue full, and whether it was given up on.
#[derive(Debug, Clone, Copy)]
struct Receiver {
    last_full: Instant,
    given_up: bool,
    /// A tool's subscriber (see [`TOOL_PORT_PREFIX`]): never waited for, drops not counted.
    tool: bool,
}

/// Items one sample of topic `T` carries at most for a stage that asks for `batch`: the
/// topic's own limit ([`TopicSpec::batch`], 1 on control services) caps it.
///
/// [`TopicSpec::batch`]: ins_messages::topics::TopicSpec::batch
fn max_batch<T: Topic>(batch: usize) -> usize {
    T::SPEC.batch.min(batch).max(1)
}

/// What [`Stage`](crate::Stage) flushes before it publishes a checkpoint: every sample a
/// checkpoint counts as published is in shared memory before the checkpoint is.
pub(crate) trait Flush {
    /// Sends what is batched.
    fn flush(&self) -> Result<(), PublishError>;
    /// Delivers the history to subscribers that joined since the last send (a finished,
    /// lingering stage sends nothing more, and a restarted consumer's catch-up subscriber gets
    /// the history only so, pitfall 4).
    fn deliver_history(&self);
}

/// The sending half of an output: the publisher and the items not yet sent.
struct Sender<T: Topic> {
    publisher: Publisher<Svc, [T::Payload], ()>,
    name: String,
    shared: Arc<Shared>,
    /// Items taken by [`Output::publish_without_wake`] and not yet sent: at most
    /// [`max_batch`], sent as one sample when full, at a wake-up, before a checkpoint, with a
    /// sample that ends a stream or is flagged `HEADER_CUT`, and when the output is dropped.
    batch: RefCell<Vec<T::Payload>>,
    /// Items in the sample being sent, for the back-pressure handler's counts.
    sending: Arc<AtomicU64>,
    /// Items one sample carries at most ([`max_batch`]).
    max_batch: usize,
}

impl<T: Topic> Flush for Sender<T> {
    fn flush(&self) -> Result<(), PublishError> {
        let mut batch = self.batch.borrow_mut();
        if batch.is_empty() {
            return Ok(());
        }
        self.sending.store(batch.len() as u64, Ordering::Relaxed);
        let mut attempts = 0;
        loop {
            let sample = self.publisher.loan_slice_uninit(batch.len()).map_err(|e| {
                Shared::add(&self.shared.errors, 1);
                PublishError::Loan {
                    service: self.name.clone(),
                    reason: format!("{e:?}"),
                }
            })?;
            let sent = sample.write_from_slice(&batch).send();
            // A wait on a full subscriber, if any, is over.
            self.shared.blocked_since_ns.store(0, Ordering::Relaxed);
            match sent {
                Ok(_) => break,
                // A signal (SIGSTOP/SIGCONT of this process) interrupted the wait on a full
                // subscriber: the others may have it already. Sent again with the same
                // numbers: a subscriber that has it drops the repeat (ordered services).
                Err(iceoryx2::port::SendError::InternalError)
                    if attempts < SEND_RETRIES && T::SPEC.order != Order::None =>
                {
                    attempts += 1;
                }
                Err(e) => {
                    Shared::add(&self.shared.errors, 1);
                    batch.clear();
                    return Err(PublishError::Send {
                        service: self.name.clone(),
                        reason: format!("{e:?}"),
                    });
                }
            }
        }
        Shared::add(&self.shared.published, batch.len() as u64);
        batch.clear();
        self.shared.tick();
        Ok(())
    }

    fn deliver_history(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        if let Err(e) = self.publisher.update_connections() {
            tracing::warn!(service = %self.name, "updating connections failed: {e:?}");
        }
    }
}

impl<T: Topic> Drop for Sender<T> {
    fn drop(&mut self) {
        // Nothing taken is left behind: a stage that ends without a last wake-up still sends.
        if !self.batch.get_mut().is_empty()
            && !std::thread::panicking()
            && let Err(e) = self.flush()
        {
            tracing::error!(service = %self.name, "the last samples were not sent: {e}");
        }
    }
}

/// The sending end of a topic.
///
/// On a data service one shared-memory sample carries up to [`TopicSpec::batch`] items
/// (`[T::Payload]`): [`Output::publish_without_wake`] gathers them and sends a full batch,
/// [`Output::wake`] sends the rest and wakes the subscribers. A stage that wakes after every
/// item (a live sensor, real time) sends one item per sample, with no added latency; a replay
/// at full speed sends full batches, one shared-memory operation for many items.
///
/// [`TopicSpec::batch`]: ins_messages::topics::TopicSpec::batch
pub struct Output<T: Topic> {
    sender: Rc<Sender<T>>,
    notifier: Notifier<Svc>,
    service: Arc<PubSubFactory<Svc, [T::Payload], ()>>,
    name: String,
    stage: StageId,
    seq: Rc<Cell<u64>>,
}

impl<T: Topic> Output<T> {
    pub(crate) fn new(
        node: &Node<Svc>,
        domain: &str,
        stage: StageId,
        delivery: Delivery,
        give_up: Duration,
        shared: Arc<Shared>,
        batch: usize,
    ) -> Result<Self, SetupError> {
        let (service, event) = open_topic::<T>(node, domain)?;
        let max_batch = max_batch::<T>(batch);
        // Shared with the back-pressure handler, which tells a tool's subscriber by its name.
        let service = Arc::new(service);
        let handler_service = service.clone();
        let name = T::SPEC.service_name();
        let port_err = |port: &'static str, reason: String| SetupError::Port {
            port,
            service: name.clone(),
            reason,
        };
        let builder = service
            .publisher_builder()
            .max_loaned_samples(4)
            .initial_max_slice_len(max_batch)
            .allocation_strategy(AllocationStrategy::Static);
        let sending = Arc::new(AtomicU64::new(1));
        let handler_shared = shared.clone();
        let handler_sending = sending.clone();
        let topic = topic_number(&name);
        let builder = match delivery {
            Delivery::Lossless => {
                // Wait for a full subscriber, but not forever: a dead subscriber's queue never
                // drains (pitfall 3). Past the bound the delivery to that subscriber is dropped
                // and counted, and it is not waited for again while its queue stays full; once
                // it takes samples again it is waited for as before. While waiting, the
                // heartbeat says so, and on whom.
                let receivers = Mutex::new(HashMap::<u128, Receiver>::new());
                builder
                    .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                    .set_backpressure_handler(move |info: &BackpressureInfo| {
                        let now = Instant::now();
                        let mut receivers = receivers.lock().unwrap_or_else(|p| p.into_inner());
                        let r =
                            receivers
                                .entry(info.receiver_port_id)
                                .or_insert_with(|| Receiver {
                                    last_full: now,
                                    given_up: false,
                                    tool: is_tool_subscriber(
                                        &handler_service,
                                        info.receiver_port_id,
                                    ),
                                });
                        if r.tool {
                            return BackpressureAction::DiscardData;
                        }
                        if r.given_up && now.duration_since(r.last_full) > RECOVERED_AFTER {
                            r.given_up = false;
                        }
                        r.last_full = now;
                        if r.given_up || info.elapsed_time >= give_up {
                            if !r.given_up {
                                r.given_up = true;
                                tracing::warn!(
                                    receiver = info.receiver_port_id,
                                    "subscriber did not take a sample within {give_up:?}; \
                                     dropping deliveries to it while its queue is full"
                                );
                            }
                            handler_shared.undelivered.fetch_add(
                                handler_sending.load(Ordering::Relaxed),
                                Ordering::Relaxed,
                            );
                            handler_shared.blocked_since_ns.store(0, Ordering::Relaxed);
                            BackpressureAction::DiscardData
                        } else {
                            if let Some(nap) = backpressure_nap(info.retries) {
                                // iceoryx2 would yield ten thousand times before it sleeps:
                                // on two cores that steals the time of the very consumer
                                // this publisher waits for. A sleep lets it run.
                                std::thread::sleep(nap);
                            }
                            if info.retries == 0
                                || handler_shared.blocked_since_ns.load(Ordering::Relaxed) == 0
                            {
                                handler_shared.blocked_topic.store(topic, Ordering::Relaxed);
                                handler_shared
                                    .blocked_receiver
                                    .store(info.receiver_port_id as u64, Ordering::Relaxed);
                                let since = mono_ns().saturating_sub(
                                    info.elapsed_time.as_nanos().min(u64::MAX as u128) as u64,
                                );
                                handler_shared
                                    .blocked_since_ns
                                    .store(since.max(1), Ordering::Relaxed);
                            }
                            BackpressureAction::Retry
                        }
                    })
            }
            Delivery::DropAndCount => {
                let tools = Mutex::new(HashMap::<u128, bool>::new());
                builder
                    .backpressure_strategy(BackpressureStrategy::DiscardData)
                    .set_backpressure_handler(move |info: &BackpressureInfo| {
                        let mut tools = tools.lock().unwrap_or_else(|p| p.into_inner());
                        let tool = *tools.entry(info.receiver_port_id).or_insert_with(|| {
                            is_tool_subscriber(&handler_service, info.receiver_port_id)
                        });
                        if !tool {
                            handler_shared.undelivered.fetch_add(
                                handler_sending.load(Ordering::Relaxed),
                                Ordering::Relaxed,
                            );
                        }
                        BackpressureAction::DiscardData
                    })
            }
        };
        let publisher = builder
            .create()
            .map_err(|e| port_err("publisher", format!("{e:?}")))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(|e| port_err("notifier", format!("{e:?}")))?;
        Ok(Output {
            sender: Rc::new(Sender {
                publisher,
                name: name.clone(),
                shared,
                batch: RefCell::new(Vec::with_capacity(max_batch)),
                sending,
                max_batch,
            }),
            notifier,
            service,
            name,
            stage,
            seq: Rc::new(Cell::new(0)),
        })
    }

    /// Publishes a sample and wakes the subscribers. The header's `stage`, `stream_seq` and
    /// `publish_mono_ns` are filled in; the rest of the header is the caller's.
    pub fn publish(&self, value: T::Payload) -> Result<(), PublishError> {
        self.publish_without_wake(value)?;
        self.wake()
    }

    /// Publishes without waking the subscribers; call [`Output::wake`] after a batch (it also
    /// sends what is gathered, see the type's docs).
    pub fn publish_without_wake(&self, mut value: T::Payload) -> Result<(), PublishError> {
        let seq = self.seq.get();
        let header = value.header_mut();
        header.stage = self.stage as u16;
        header.stream_seq = seq;
        header.publish_mono_ns = mono_ns();
        let flush_now = header.flags & (HEADER_CUT | HEADER_END_OF_STREAM) != 0;
        self.seq.set(seq + 1);
        let full = {
            let mut batch = self.sender.batch.borrow_mut();
            batch.push(value);
            batch.len() >= self.sender.max_batch
        };
        if full || flush_now {
            self.sender.flush()?;
        }
        Ok(())
    }

    /// Sends what is gathered and wakes the subscribers.
    pub fn wake(&self) -> Result<(), PublishError> {
        self.sender.flush()?;
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| PublishError::Send {
                service: format!("{} (wake-up)", self.name),
                reason: format!("{e:?}"),
            })
    }

    pub(crate) fn flusher(&self) -> std::rc::Weak<dyn Flush> {
        let weak: std::rc::Weak<Sender<T>> = Rc::downgrade(&self.sender);
        weak
    }

    /// Delivers history to subscribers that joined since the last send.
    pub fn update_connections(&self) {
        self.sender.deliver_history();
    }

    /// Subscribers currently registered on the service.
    pub fn subscriber_count(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Publishers currently registered on the service (this one included): more than one
    /// while a dead predecessor's publisher is not yet cleaned up.
    pub fn publisher_count(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// Number of samples published so far (the next `stream_seq`).
    pub fn published(&self) -> u64 {
        self.seq.get()
    }

    /// Continues the numbering of a predecessor: the next sample gets `stream_seq` `next`.
    pub fn set_next_seq(&self, next: u64) {
        self.seq.set(next);
    }

    /// The service name.
    pub fn service_name(&self) -> &str {
        &self.name
    }

    pub(crate) fn seq_cell(&self) -> Rc<Cell<u64>> {
        self.seq.clone()
    }
}

/// A publisher, as a restarted stage sees it while it waits for its predecessor's to go.
pub trait Published {
    /// Publishers registered on the service (this one included).
    fn publisher_count(&self) -> usize;
    /// The service name.
    fn service_name(&self) -> &str;
}

impl<T: Topic> Published for Output<T> {
    fn publisher_count(&self) -> usize {
        Output::publisher_count(self)
    }
    fn service_name(&self) -> &str {
        &self.name
    }
}

/// Something the stage's wait loop can sleep on.
pub trait Wakeable {
    /// The listener of the wake-up event service.
    fn listener(&self) -> &Listener<Svc>;
}

/// Where an ordered input stands: the key (`imu_seq` or `stream_seq`) and `stream_seq` of the
/// last sample taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct InputPosition {
    /// Key of the last sample taken (its `imu_seq`, or `stream_seq` for a topic ordered so).
    pub key: u64,
    /// Its `stream_seq`.
    pub stream_seq: u64,
}

/// An iceoryx2 subscriber of a topic's data service (batches of its payload).
type TopicSubscriber<T> = Subscriber<Svc, [<T as Topic>::Payload], ()>;

/// The receiving end of a topic.
pub struct Input<T: Topic> {
    subscriber: TopicSubscriber<T>,
    /// A restarted stage's second subscriber, with room for the whole resend history: read
    /// first, and dropped once drained, so that the lasting subscriber's usual buffer again
    /// bounds how far upstream runs ahead (README "Recovery").
    catch_up: RefCell<Option<TopicSubscriber<T>>>,
    /// Whether the catch-up subscriber has received anything: the history arrives in one go
    /// on the publisher's first send after the subscriber appeared (pitfall 4).
    caught_up_any: Cell<bool>,
    receives: Cell<u64>,
    listener: Listener<Svc>,
    service: PubSubFactory<Svc, [T::Payload], ()>,
    name: String,
    /// Items taken and not yet handed out: the rest of a sample's batch, and what arrived
    /// while connecting.
    pending: RefCell<VecDeque<T::Payload>>,
    order: Order,
    position: Rc<Cell<Option<InputPosition>>>,
    deliver_duplicates: Cell<bool>,
    shared: Arc<Shared>,
    mark: Arc<InputMark>,
}

impl<T: Topic> Input<T> {
    pub(crate) fn new(
        node: &Node<Svc>,
        domain: &str,
        shared: Arc<Shared>,
        catch_up: bool,
        register: bool,
    ) -> Result<Self, SetupError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        let (service, event) = open_topic::<T>(node, domain)?;
        let name = T::SPEC.service_name();
        let create = |buffer: usize| {
            let s = service
                .subscriber_builder()
                .buffer_size(buffer.clamp(1, T::SPEC.max_subscriber_buffer))
                .create()
                .map_err(|e| SetupError::Port {
                    port: "subscriber",
                    service: name.clone(),
                    reason: format!("{e:?}"),
                })?;
            // Connected at once: a full queue then holds a lossless publisher back instead of
            // dropping (pitfall 2).
            let _ = s.update_connections();
            Ok::<_, SetupError>(s)
        };
        let catch_up = if catch_up && T::SPEC.history > 0 {
            Some(create(T::SPEC.max_subscriber_buffer)?)
        } else {
            None
        };
        let subscriber = create(T::SPEC.subscriber_buffer)?;
        let listener = event
            .listener_builder()
            .create()
            .map_err(|e| SetupError::Port {
                port: "listener",
                service: name.clone(),
                reason: format!("{e:?}"),
            })?;
        let mark = Arc::new(InputMark {
            port: subscriber.id().value() as u64,
            topic: topic_number(&name),
            polled_ns: AtomicU64::new(0),
        });
        if register {
            shared.register_input(&mark);
        }
        Ok(Input {
            subscriber,
            catch_up: RefCell::new(catch_up),
            caught_up_any: Cell::new(false),
            receives: Cell::new(0),
            listener,
            service,
            name,
            pending: RefCell::new(VecDeque::new()),
            order: T::SPEC.order,
            position: Rc::new(Cell::new(None)),
            deliver_duplicates: Cell::new(false),
            shared,
            mark,
        })
    }

    /// Takes the next sample, if any, without blocking. On an ordered service duplicates are
    /// dropped and sequence gaps counted as lost (see the module docs).
    pub fn receive(&self) -> Result<Option<T::Payload>, ReceiveError> {
        loop {
            if let Some(v) = self.pending.borrow_mut().pop_front() {
                return Ok(Some(v));
            }
            if !self.receive_from_shm()? {
                return Ok(None);
            }
        }
    }

    /// Takes one sample from shared memory, moving the items it hands out into `pending`;
    /// `false` when there is none.
    fn receive_from_shm(&self) -> Result<bool, ReceiveError> {
        loop {
            let before = mono_ns();
            let from_catch_up = {
                let c = self.catch_up.borrow();
                c.as_ref().map(|s| s.receive())
            };
            let received = match from_catch_up {
                Some(Ok(None)) if self.caught_up_any.get() => {
                    // The history is taken: everything newer is in the lasting subscriber too.
                    self.catch_up.borrow_mut().take();
                    continue;
                }
                Some(Ok(None)) => {
                    // Nothing yet: the history comes with the publisher's next send, and the
                    // lasting subscriber has no more than the catch-up one.
                    self.mark.polled_ns.store(before, Ordering::Relaxed);
                    return Ok(false);
                }
                Some(r) => {
                    self.caught_up_any.set(true);
                    r
                }
                None => self.subscriber.receive(),
            };
            // Every receive connects to the publishers that exist (a dead one's samples are
            // still taken first); marked now and then, and whenever the queue is empty.
            let n = self.receives.get().wrapping_add(1);
            self.receives.set(n);
            if n.is_multiple_of(64) {
                self.mark.polled_ns.store(before, Ordering::Relaxed);
            }
            match received {
                Ok(Some(sample)) => {
                    let mut pending = self.pending.borrow_mut();
                    let mut any = false;
                    for value in sample.payload() {
                        if self.take(value.header(), before) {
                            pending.push_back(*value);
                            any = true;
                        }
                    }
                    drop(sample);
                    if any {
                        return Ok(true);
                    }
                }
                Ok(None) => {
                    // Every publisher that existed before this call is connected now.
                    self.mark.polled_ns.store(before, Ordering::Relaxed);
                    return Ok(false);
                }
                Err(e) => {
                    Shared::add(&self.shared.errors, 1);
                    return Err(ReceiveError::Receive {
                        service: self.name.clone(),
                        reason: format!("{e:?}"),
                    });
                }
            }
        }
    }

    /// Whether to hand the sample out; tracks the order and counts.
    fn take(&self, header: &Header, now_ns: u64) -> bool {
        let key = match self.order {
            Order::None => {
                // Control samples (commands, heartbeats) count, but the heartbeat's header
                // follows the data.
                Shared::add(&self.shared.received, 1);
                self.shared.tick();
                return true;
            }
            Order::ImuSeq => header.imu_seq,
            Order::StreamSeq => header.stream_seq,
        };
        if let Some(p) = self.position.get()
            && key <= p.key
        {
            Shared::add(&self.shared.duplicates, 1);
            self.shared.tick();
            return self.deliver_duplicates.get();
        }
        if let Some(p) = self.position.get()
            && header.stream_seq > p.stream_seq + 1
        {
            // The same numbering (a restored producer continues it), with samples missing in
            // between: lost on the way here.
            tracing::warn!(
                service = %self.name,
                imu_seq = header.imu_seq,
                stream_seq = header.stream_seq,
                after_imu_seq = p.key,
                after_stream_seq = p.stream_seq,
                "samples lost on the way"
            );
            Shared::add(&self.shared.lost_hop, header.stream_seq - p.stream_seq - 1);
        }
        self.position.set(Some(InputPosition {
            key,
            stream_seq: header.stream_seq,
        }));
        self.shared.note_input(header);
        if header.origin_mono_ns > 0 && !header.is_end_of_stream() {
            let us = now_ns.saturating_sub(header.origin_mono_ns) / 1000;
            self.shared
                .latencies
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .push(us.min(u64::from(u32::MAX)) as u32);
        }
        true
    }

    /// Also hands out duplicates (samples at or below the last one taken) instead of dropping
    /// them; for a consumer that answers a repeated request (the supervisor's alignment input).
    pub fn deliver_duplicates(&self, yes: bool) {
        self.deliver_duplicates.set(yes);
    }

    /// Where the input stands (`None`: nothing taken yet).
    pub fn position(&self) -> Option<InputPosition> {
        self.position.get()
    }

    /// Resumes at a position: samples at or below it are duplicates.
    pub fn set_position(&self, position: Option<InputPosition>) {
        self.position.set(position);
    }

    pub(crate) fn position_cell(&self) -> Rc<Cell<Option<InputPosition>>> {
        self.position.clone()
    }

    /// Takes every sample available now, calling `f` for each; returns how many.
    pub fn drain(&self, mut f: impl FnMut(T::Payload)) -> Result<usize, ReceiveError> {
        let mut n = 0;
        while let Some(v) = self.receive()? {
            f(v);
            n += 1;
        }
        Ok(n)
    }

    /// Waits until a publisher exists and connects to it (a subscriber connects only on a
    /// receive after the publisher exists: pitfall 2). Samples that arrive meanwhile are kept.
    /// Event-driven: sleeps on the wake-up listener, which a new publisher's notifier signals.
    pub fn connect(&self, timeout: Duration) -> Result<(), ReceiveError> {
        let start = Instant::now();
        loop {
            self.shared.tick();
            if self.service.dynamic_config().number_of_publishers() > 0 {
                while self.receive_from_shm()? {}
                return Ok(());
            }
            let elapsed = start.elapsed();
            if elapsed >= timeout {
                return Err(ReceiveError::NoPublisher {
                    service: self.name.clone(),
                    timeout_ms: timeout.as_millis() as u64,
                });
            }
            // Bounded slices so a termination request is noticed.
            let slice = (timeout - elapsed).min(Duration::from_millis(100));
            if self.listener.timed_wait(|_| {}, slice).is_err()
                && crate::clock::termination_requested()
            {
                return Err(ReceiveError::Interrupted);
            }
        }
    }

    /// Publishers currently registered on the service.
    pub fn publisher_count(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// The service name.
    pub fn service_name(&self) -> &str {
        &self.name
    }

    /// Blocks up to `timeout` for the next sample; `None` on timeout.
    pub fn receive_timeout(&self, timeout: Duration) -> Result<Option<T::Payload>, ReceiveError> {
        let start = Instant::now();
        loop {
            if let Some(v) = self.receive()? {
                return Ok(Some(v));
            }
            self.shared.tick();
            let elapsed = start.elapsed();
            if elapsed >= timeout {
                return Ok(None);
            }
            let slice = (timeout - elapsed).min(Duration::from_millis(50));
            if self.listener.timed_wait(|_| {}, slice).is_err()
                && crate::clock::termination_requested()
            {
                return Err(ReceiveError::Interrupted);
            }
        }
    }
}

impl<T: Topic> Wakeable for Input<T> {
    fn listener(&self) -> &Listener<Svc> {
        &self.listener
    }
}
