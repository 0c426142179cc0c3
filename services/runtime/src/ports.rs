//! Typed publisher and subscriber ports over the services of `ins-messages`.
//!
//! Every data service has a companion event service: a publisher notifies it after sending,
//! and a subscriber's listener is what the stage's wait loop sleeps on. Samples are copied out
//! of shared memory on receive (they are small, plain data), so a stage never holds a loan.

use std::cell::{Cell, RefCell};
use std::collections::{HashSet, VecDeque};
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
use ins_messages::{Delivery, Header, StageId, Stamped, Topic};

use crate::clock::mono_ns;
use crate::error::{PublishError, ReceiveError, SetupError};

pub(crate) type Svc = ipc::Service;

/// Service attribute holding the payload's layout fingerprint.
pub const LAYOUT_ATTRIBUTE: &str = "ins.layout";

/// Counters shared by all ports of one stage, reported in its heartbeat.
#[derive(Debug, Default)]
pub(crate) struct Counters {
    pub received: Cell<u64>,
    pub published: Cell<u64>,
    /// Sequence gaps seen on inputs.
    pub gaps: Cell<u64>,
    pub errors: Cell<u64>,
    /// Deliveries given up by publishers (written from iceoryx2's backpressure callback).
    pub undelivered: Arc<AtomicU64>,
    pub last_input: Cell<Header>,
}

impl Counters {
    pub fn dropped(&self) -> u64 {
        self.gaps.get() + self.undelivered.load(Ordering::Relaxed)
    }
}

/// The data service of a topic and its wake-up event service.
pub(crate) type TopicServices<T> = (
    PubSubFactory<Svc, <T as Topic>::Payload, ()>,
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
        .publish_subscribe::<T::Payload>()
        .enable_safe_overflow(false)
        .history_size(spec.history)
        .subscriber_max_buffer_size(spec.subscriber_buffer)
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

/// The sending end of a topic.
pub struct Output<T: Topic> {
    publisher: Publisher<Svc, T::Payload, ()>,
    notifier: Notifier<Svc>,
    service: PubSubFactory<Svc, T::Payload, ()>,
    name: String,
    stage: StageId,
    seq: Cell<u64>,
    counters: Rc<Counters>,
}

impl<T: Topic> Output<T> {
    pub(crate) fn new(
        node: &Node<Svc>,
        domain: &str,
        stage: StageId,
        delivery: Delivery,
        give_up: Duration,
        counters: Rc<Counters>,
    ) -> Result<Self, SetupError> {
        let (service, event) = open_topic::<T>(node, domain)?;
        let name = T::SPEC.service_name();
        let port_err = |port: &'static str, reason: String| SetupError::Port {
            port,
            service: name.clone(),
            reason,
        };
        let undelivered = counters.undelivered.clone();
        let builder = service.publisher_builder().max_loaned_samples(4);
        let builder = match delivery {
            Delivery::Lossless => {
                // Wait for a full subscriber, but not forever: a dead subscriber's queue never
                // drains (pitfall 3). Past the bound the delivery to that subscriber is dropped
                // and counted, and later full queues of the same subscriber are not waited on.
                let stuck = Mutex::new(HashSet::<u128>::new());
                builder
                    .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                    .set_backpressure_handler(move |info: &BackpressureInfo| {
                        let mut stuck = stuck.lock().unwrap_or_else(|p| p.into_inner());
                        if stuck.contains(&info.receiver_port_id) || info.elapsed_time >= give_up {
                            if stuck.insert(info.receiver_port_id) {
                                tracing::warn!(
                                    receiver = info.receiver_port_id,
                                    "subscriber did not take a sample within {give_up:?}; \
                                     dropping deliveries to it while its queue is full"
                                );
                            }
                            undelivered.fetch_add(1, Ordering::Relaxed);
                            BackpressureAction::DiscardData
                        } else {
                            BackpressureAction::Retry
                        }
                    })
            }
            Delivery::DropAndCount => builder
                .backpressure_strategy(BackpressureStrategy::DiscardData)
                .set_backpressure_handler(move |_: &BackpressureInfo| {
                    undelivered.fetch_add(1, Ordering::Relaxed);
                    BackpressureAction::DiscardData
                }),
        };
        let publisher = builder
            .create()
            .map_err(|e| port_err("publisher", format!("{e:?}")))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(|e| port_err("notifier", format!("{e:?}")))?;
        Ok(Output {
            publisher,
            notifier,
            service,
            name,
            stage,
            seq: Cell::new(0),
            counters,
        })
    }

    /// Publishes a sample and wakes the subscribers. The header's `stage`, `stream_seq` and
    /// `publish_mono_ns` are filled in; the rest of the header is the caller's.
    pub fn publish(&self, value: T::Payload) -> Result<(), PublishError> {
        self.publish_without_wake(value)?;
        self.wake()
    }

    /// Publishes without waking the subscribers; call [`Output::wake`] after a batch.
    pub fn publish_without_wake(&self, mut value: T::Payload) -> Result<(), PublishError> {
        let seq = self.seq.get();
        let header = value.header_mut();
        header.stage = self.stage as u16;
        header.stream_seq = seq;
        header.publish_mono_ns = mono_ns();
        let sample = self.publisher.loan_uninit().map_err(|e| {
            self.counters.errors.set(self.counters.errors.get() + 1);
            PublishError::Loan {
                service: self.name.clone(),
                reason: format!("{e:?}"),
            }
        })?;
        sample.write_payload(value).send().map_err(|e| {
            self.counters.errors.set(self.counters.errors.get() + 1);
            PublishError::Send {
                service: self.name.clone(),
                reason: format!("{e:?}"),
            }
        })?;
        self.seq.set(seq + 1);
        self.counters
            .published
            .set(self.counters.published.get() + 1);
        Ok(())
    }

    /// Wakes the subscribers.
    pub fn wake(&self) -> Result<(), PublishError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| PublishError::Send {
                service: format!("{} (wake-up)", self.name),
                reason: format!("{e:?}"),
            })
    }

    /// Delivers history to subscribers that joined since the last send.
    pub fn update_connections(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        if let Err(e) = self.publisher.update_connections() {
            tracing::warn!(service = %self.name, "updating connections failed: {e:?}");
        }
    }

    /// Subscribers currently registered on the service.
    pub fn subscriber_count(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Number of samples published so far.
    pub fn published(&self) -> u64 {
        self.seq.get()
    }

    /// The service name.
    pub fn service_name(&self) -> &str {
        &self.name
    }
}

/// Something the stage's wait loop can sleep on.
pub trait Wakeable {
    /// The listener of the wake-up event service.
    fn listener(&self) -> &Listener<Svc>;
}

/// The receiving end of a topic.
pub struct Input<T: Topic> {
    subscriber: Subscriber<Svc, T::Payload, ()>,
    listener: Listener<Svc>,
    service: PubSubFactory<Svc, T::Payload, ()>,
    name: String,
    pending: RefCell<VecDeque<T::Payload>>,
    next_seq: [Cell<Option<u64>>; SEQ_SLOTS],
    counters: Rc<Counters>,
}

/// Publishers whose sequence numbers an input follows apart: one per stage id.
const SEQ_SLOTS: usize = 16;

impl<T: Topic> Input<T> {
    pub(crate) fn new(
        node: &Node<Svc>,
        domain: &str,
        counters: Rc<Counters>,
    ) -> Result<Self, SetupError> {
        let (service, event) = open_topic::<T>(node, domain)?;
        let name = T::SPEC.service_name();
        let subscriber = service
            .subscriber_builder()
            .buffer_size(T::SPEC.subscriber_buffer)
            .create()
            .map_err(|e| SetupError::Port {
                port: "subscriber",
                service: name.clone(),
                reason: format!("{e:?}"),
            })?;
        let listener = event
            .listener_builder()
            .create()
            .map_err(|e| SetupError::Port {
                port: "listener",
                service: name.clone(),
                reason: format!("{e:?}"),
            })?;
        Ok(Input {
            subscriber,
            listener,
            service,
            name,
            pending: RefCell::new(VecDeque::new()),
            next_seq: Default::default(),
            counters,
        })
    }

    /// Takes the next sample, if any, without blocking. Sequence gaps are counted as dropped.
    pub fn receive(&self) -> Result<Option<T::Payload>, ReceiveError> {
        if let Some(v) = self.pending.borrow_mut().pop_front() {
            return Ok(Some(v));
        }
        self.receive_from_shm()
    }

    fn receive_from_shm(&self) -> Result<Option<T::Payload>, ReceiveError> {
        match self.subscriber.receive() {
            Ok(Some(sample)) => {
                let value = *sample.payload();
                drop(sample);
                self.track(value.header());
                Ok(Some(value))
            }
            Ok(None) => Ok(None),
            Err(e) => {
                self.counters.errors.set(self.counters.errors.get() + 1);
                Err(ReceiveError::Receive {
                    service: self.name.clone(),
                    reason: format!("{e:?}"),
                })
            }
        }
    }

    fn track(&self, header: &Header) {
        let c = &self.counters;
        c.received.set(c.received.get() + 1);
        c.last_input.set(*header);
        // Sequence numbers are per publisher; a topic with several (heartbeats) has one
        // publisher per stage.
        let slot = (header.stage as usize).min(SEQ_SLOTS - 1);
        let seq = header.stream_seq;
        if let Some(expected) = self.next_seq[slot].get()
            && seq > expected
        {
            c.gaps.set(c.gaps.get() + (seq - expected));
        }
        // A lower number is a new publisher instance (a restarted stage): start again.
        self.next_seq[slot].set(Some(seq + 1));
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
            if self.service.dynamic_config().number_of_publishers() > 0 {
                while let Some(v) = self.receive_from_shm()? {
                    self.pending.borrow_mut().push_back(v);
                }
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
            if self.listener.timed_wait(|_| {}, slice).is_err() {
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
            let elapsed = start.elapsed();
            if elapsed >= timeout {
                return Ok(None);
            }
            let slice = (timeout - elapsed).min(Duration::from_millis(50));
            if self.listener.timed_wait(|_| {}, slice).is_err() {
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
