//! A stage process: its node, ports, heartbeat, and event-driven wait loop.

use std::cell::Cell;
use std::rc::Rc;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use ins_messages::topics::HeartbeatTopic;
use ins_messages::{Delivery, Header, Heartbeat, StageId, StageState, Topic};

use crate::clock::mono_ns;
use crate::domain::Domain;
use crate::error::{ReceiveError, RunError, SetupError};
use crate::ports::{Counters, Input, Output, Svc, Wakeable};

/// How a stage is set up.
#[derive(Debug, Clone)]
pub struct StageOptions {
    /// Which stage this is (in every header it publishes).
    pub stage: StageId,
    /// Instance name (node name, heartbeat); unique within the domain.
    pub instance: String,
    /// Domain.
    pub domain: Domain,
    /// Period of the heartbeat.
    pub heartbeat_period: Duration,
    /// Longest time a lossless publisher waits for a full subscriber before it drops the
    /// delivery to it and counts it.
    pub lossless_give_up: Duration,
    /// Longest sleep of the wait loop without an event: a guard against lost wake-ups
    /// (pitfall 1), not a polling period.
    pub wake_deadline: Duration,
    /// Whether this process cleans up dead nodes (only the supervisor or a test harness).
    pub cleans_up: bool,
}

impl StageOptions {
    /// Defaults for a stage: 200 ms heartbeat, 2 s lossless give-up, 50 ms wake deadline.
    pub fn new(stage: StageId, instance: &str, domain: Domain) -> Self {
        StageOptions {
            stage,
            instance: instance.to_string(),
            domain,
            heartbeat_period: Duration::from_millis(200),
            lossless_give_up: Duration::from_secs(2),
            wake_deadline: Duration::from_millis(50),
            cleans_up: false,
        }
    }
}

/// Why a wait loop returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunEnd {
    /// The handler said it is done (e.g. end of stream).
    Finished,
    /// SIGINT or SIGTERM.
    Terminated,
}

/// What the handler tells the wait loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Keep waiting.
    Continue,
    /// Stop the loop: the stage is done.
    Finish,
}

/// Why the handler was called.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Wake {
    /// An input signalled new data.
    pub data: bool,
    /// The wake deadline passed without an event (inputs may still hold data).
    pub deadline: bool,
}

/// A stage process's handle on the shared-memory system.
pub struct Stage {
    node: Node<Svc>,
    options: StageOptions,
    counters: Rc<Counters>,
    heartbeat: Output<HeartbeatTopic>,
    state: Cell<StageState>,
    beat: Cell<u64>,
    last_beat: Cell<Instant>,
    proc_sum_ns: Cell<u64>,
    proc_count: Cell<u64>,
    proc_max_ns: Cell<u64>,
}

impl Stage {
    /// Creates the node and the heartbeat publisher.
    pub fn new(options: StageOptions) -> Result<Stage, SetupError> {
        let config = options.domain.iceoryx_config(options.cleans_up);
        let node_err = |reason: String| SetupError::Node {
            node: options.instance.clone(),
            domain: options.domain.to_string(),
            reason,
        };
        let node_name = NodeName::new(&options.instance)
            .map_err(|e| node_err(format!("bad node name: {e:?}")))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .create::<Svc>()
            .map_err(|e| node_err(format!("{e:?}")))?;
        let heartbeat = Output::<HeartbeatTopic>::new(
            &node,
            options.domain.as_str(),
            options.stage,
            Delivery::DropAndCount,
            Duration::ZERO,
            Rc::new(Counters::default()),
        )?;
        let stage = Stage {
            node,
            options,
            counters: Rc::new(Counters::default()),
            heartbeat,
            state: Cell::new(StageState::Starting),
            beat: Cell::new(0),
            last_beat: Cell::new(Instant::now()),
            proc_sum_ns: Cell::new(0),
            proc_count: Cell::new(0),
            proc_max_ns: Cell::new(0),
        };
        stage.publish_heartbeat();
        Ok(stage)
    }

    /// The options the stage was created with.
    pub fn options(&self) -> &StageOptions {
        &self.options
    }

    /// The iceoryx2 node.
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    /// A publisher with the topic's default delivery.
    pub fn publisher<T: Topic>(&self) -> Result<Output<T>, SetupError> {
        self.publisher_with::<T>(T::SPEC.default_delivery)
    }

    /// A publisher with the given delivery.
    pub fn publisher_with<T: Topic>(&self, delivery: Delivery) -> Result<Output<T>, SetupError> {
        Output::new(
            &self.node,
            self.options.domain.as_str(),
            self.options.stage,
            delivery,
            self.options.lossless_give_up,
            self.counters.clone(),
        )
    }

    /// A subscriber.
    pub fn subscriber<T: Topic>(&self) -> Result<Input<T>, SetupError> {
        Input::new(
            &self.node,
            self.options.domain.as_str(),
            self.counters.clone(),
        )
    }

    /// Sets the lifecycle state and announces it at once in a heartbeat.
    pub fn set_state(&self, state: StageState) {
        if self.state.get() != state {
            self.state.set(state);
            self.publish_heartbeat();
        }
    }

    /// The lifecycle state.
    pub fn state(&self) -> StageState {
        self.state.get()
    }

    /// Counts an error of the stage's own processing (reported in the heartbeat).
    pub fn count_error(&self) {
        self.counters.errors.set(self.counters.errors.get() + 1);
    }

    /// Header of the last sample received on any input.
    pub fn last_input(&self) -> Header {
        self.counters.last_input.get()
    }

    /// Samples dropped so far (sequence gaps on inputs and deliveries given up).
    pub fn dropped(&self) -> u64 {
        self.counters.dropped()
    }

    /// Whether SIGINT or SIGTERM has been received.
    pub fn termination_requested(&self) -> bool {
        self.node.wait(Duration::ZERO).is_err()
    }

    /// Publishes a heartbeat now with the current counters and processing statistics.
    pub fn publish_heartbeat(&self) {
        let mut hb = Heartbeat::default();
        let last = self.counters.last_input.get();
        hb.header = Header {
            imu_seq: last.imu_seq,
            sensor_time_ns: last.sensor_time_ns,
            origin_mono_ns: last.origin_mono_ns,
            ..Header::default()
        };
        hb.set_instance(&self.options.instance);
        hb.pid = std::process::id();
        hb.state = self.state.get() as u32;
        hb.beat = self.beat.get();
        hb.received = self.counters.received.get();
        hb.published = self.counters.published.get();
        hb.dropped = self.counters.dropped();
        hb.errors = self.counters.errors.get();
        let n = self.proc_count.replace(0);
        let sum = self.proc_sum_ns.replace(0);
        hb.proc_mean_ns = sum.checked_div(n).unwrap_or(0);
        hb.proc_max_ns = self.proc_max_ns.replace(0);
        if let Err(e) = self.heartbeat.publish(hb) {
            tracing::warn!("heartbeat not published: {e}");
        }
        self.beat.set(self.beat.get() + 1);
        self.last_beat.set(Instant::now());
    }

    /// Publishes a heartbeat if one is due. For producer loops that do not use [`Stage::run`].
    pub fn heartbeat_if_due(&self) {
        if self.last_beat.get().elapsed() >= self.options.heartbeat_period {
            self.publish_heartbeat();
        }
    }

    /// Records the processing time of one unit of work for the heartbeat statistics.
    pub fn record_processing(&self, ns: u64) {
        self.proc_sum_ns.set(self.proc_sum_ns.get() + ns);
        self.proc_count.set(self.proc_count.get() + 1);
        self.proc_max_ns.set(self.proc_max_ns.get().max(ns));
    }

    /// Runs the event loop: sleeps on the inputs' wake-up listeners (with a deadline, so a lost
    /// wake-up costs at most one deadline), publishes the heartbeat on its period, and calls
    /// `handler` after every wake-up. The handler must drain *all* pending samples of its
    /// inputs: one notification may stand for many samples. Returns on SIGINT/SIGTERM or when
    /// the handler returns [`Flow::Finish`].
    pub fn run<F>(&self, inputs: &[&dyn Wakeable], mut handler: F) -> Result<RunEnd, RunError>
    where
        F: FnMut(Wake) -> Result<Flow, Box<dyn std::error::Error + Send + Sync>>,
    {
        let waitset = WaitSetBuilder::new()
            .create::<Svc>()
            .map_err(|e| RunError::Wait(format!("creating the wait set: {e:?}")))?;
        let mut guards = Vec::with_capacity(inputs.len());
        for input in inputs {
            guards.push(
                waitset
                    .attach_deadline(input.listener(), self.options.wake_deadline)
                    .map_err(|e| RunError::Wait(format!("attaching an input: {e:?}")))?,
            );
        }
        let tick = waitset
            .attach_interval(self.options.heartbeat_period)
            .map_err(|e| RunError::Wait(format!("attaching the heartbeat interval: {e:?}")))?;
        if self.state.get() == StageState::Starting || self.state.get() == StageState::Ready {
            self.set_state(StageState::Running);
        }
        loop {
            let mut wake = Wake::default();
            let mut beat = false;
            let result = waitset
                .wait_and_process_once(|id| {
                    if id.has_event_from(&tick) {
                        beat = true;
                    }
                    for (guard, input) in guards.iter().zip(inputs) {
                        if id.has_event_from(guard) {
                            wake.data = true;
                            // Drain the notifications; the handler drains the samples.
                            let _ = input.listener().try_wait(|_| {});
                        } else if id.has_missed_deadline(guard) {
                            wake.deadline = true;
                        }
                    }
                    CallbackProgression::Continue
                })
                .map_err(|e| RunError::Wait(format!("{e:?}")))?;
            match result {
                WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt => {
                    self.set_state(StageState::Stopping);
                    return Ok(RunEnd::Terminated);
                }
                WaitSetRunResult::StopRequest | WaitSetRunResult::AllEventsHandled => {}
            }
            let start = mono_ns();
            let flow = handler(wake).inspect_err(|_| self.set_state(StageState::Failed))?;
            if wake.data {
                self.record_processing(mono_ns() - start);
            }
            if beat || self.last_beat.get().elapsed() >= self.options.heartbeat_period {
                self.publish_heartbeat();
            }
            if flow == Flow::Finish {
                self.set_state(StageState::Finished);
                return Ok(RunEnd::Finished);
            }
        }
    }

    /// Waits until every instance in `instances` has reported [`StageState::Ready`] (or a later
    /// running state) in its heartbeat. A lossless producer calls this before it starts, so no
    /// consumer misses the first samples (pitfall 2). Event-driven, bounded by `timeout`.
    pub fn wait_for_ready(
        &self,
        instances: &[&str],
        timeout: Duration,
    ) -> Result<(), ReceiveError> {
        let heartbeats =
            self.subscriber::<HeartbeatTopic>()
                .map_err(|e| ReceiveError::Receive {
                    service: HeartbeatTopic::SPEC.service_name(),
                    reason: e.to_string(),
                })?;
        let mut missing: Vec<&str> = instances.to_vec();
        let start = Instant::now();
        while !missing.is_empty() {
            let left = timeout.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Err(ReceiveError::Receive {
                    service: HeartbeatTopic::SPEC.service_name(),
                    reason: format!(
                        "not ready within {} ms: {}",
                        timeout.as_millis(),
                        missing.join(", ")
                    ),
                });
            }
            if self.termination_requested() {
                return Err(ReceiveError::Interrupted);
            }
            if let Some(hb) = heartbeats.receive_timeout(left.min(Duration::from_millis(100)))? {
                let ready = matches!(
                    StageState::from_wire(hb.state),
                    Some(StageState::Ready | StageState::Running)
                );
                if ready {
                    let name = hb.instance_name().to_string();
                    missing.retain(|m| *m != name);
                }
            }
            self.heartbeat_if_due();
        }
        Ok(())
    }
}

use iceoryx2::waitset::WaitSetRunResult;
