//! A stage process: its node, ports, heartbeat thread, checkpoints and event-driven wait loop.

use std::cell::{Cell, RefCell};
use std::path::PathBuf;
use std::rc::{Rc, Weak};
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use ins_messages::topics::{CheckpointTopic, HeartbeatTopic};
use ins_messages::{Delivery, Header, StageId, StageState, Topic};

use crate::clock::mono_ns;
use crate::domain::Domain;
use crate::error::{PublishError, ReceiveError, RunError, SetupError};
use crate::liveness::{HeartbeatThread, Shared};
use crate::ports::{Input, InputPosition, Output, Svc, Wakeable};
/// Default heartbeat period [ms].
pub const DEFAULT_HEARTBEAT_MS: u64 = 100;
/// Default lossless give-up [ms]: far longer than a supervisor needs to find a stopped
/// consumer (its stale limit) and restart it, so a restart never costs samples.
pub const DEFAULT_GIVE_UP_MS: u64 = 10_000;

/// How often a lingering stage looks for a termination request.
const LINGER_CHECK: Duration = Duration::from_millis(20);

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
    /// The state file of a predecessor to resume from (a restarted stage).
    pub restore: Option<PathBuf>,
    /// Started again after a predecessor died (with or without a state to resume from).
    pub successor: bool,
    /// Instances that consume this stage's outputs: a restarted stage waits until each of them
    /// has connected to its new publishers before it publishes (README "Recovery").
    pub consumers: Vec<String>,
    /// Once finished, wait for a termination request before returning from [`Stage::run`]
    /// (see [`Stage::linger`]).
    pub linger: bool,
    /// Items one shared-memory sample of a data service carries at most (1 ..=
    /// [`ins_messages::topics::DATA_BATCH`]): the supervisor asks for 1 when the data is paced
    /// or live (nothing to gather, and segments an eighth of the size, which `mlock` locks).
    pub batch: usize,
}

impl StageOptions {
    /// Defaults for a stage: the heartbeat every [`DEFAULT_HEARTBEAT_MS`], the lossless
    /// give-up after [`DEFAULT_GIVE_UP_MS`], a 50 ms wake deadline.
    pub fn new(stage: StageId, instance: &str, domain: Domain) -> Self {
        StageOptions {
            stage,
            instance: instance.to_string(),
            domain,
            heartbeat_period: Duration::from_millis(DEFAULT_HEARTBEAT_MS),
            lossless_give_up: Duration::from_millis(DEFAULT_GIVE_UP_MS),
            wake_deadline: Duration::from_millis(50),
            cleans_up: false,
            restore: None,
            successor: false,
            consumers: Vec::new(),
            linger: false,
            batch: ins_messages::topics::DATA_BATCH,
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
    shared: Arc<Shared>,
    heartbeat: HeartbeatThread,
    checkpoints: Option<Output<CheckpointTopic>>,
    state: Cell<StageState>,
    outputs: RefCell<Vec<(String, Weak<Cell<u64>>)>>,
    /// Every output's batch, sent before a checkpoint and before the wait loop sleeps.
    flushers: RefCell<Vec<Weak<dyn crate::ports::Flush>>>,
    inputs: RefCell<Vec<(String, PositionCell)>>,
}

/// Where the stage finds an input's position for its checkpoints.
type PositionCell = Weak<Cell<Option<InputPosition>>>;

impl Stage {
    /// Creates the node, the heartbeat thread and (for a stage of the pipeline) the checkpoint
    /// publisher.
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
        let shared = Arc::new(Shared::default());
        shared.state.store(StageState::Starting as u32, Relaxed);
        let checkpoints = match options.stage {
            StageId::Supervisor | StageId::Tool | StageId::Unknown => None,
            _ => Some(Output::new(
                &node,
                options.domain.as_str(),
                options.stage,
                Delivery::Lossless,
                options.lossless_give_up,
                Arc::new(Shared::default()),
                1,
            )?),
        };
        let heartbeat = HeartbeatThread::start(
            shared.clone(),
            options.stage,
            &options.instance,
            &options.domain,
            options.heartbeat_period,
        )?;
        Ok(Stage {
            node,
            options,
            shared,
            heartbeat,
            checkpoints,
            state: Cell::new(StageState::Starting),
            outputs: RefCell::new(Vec::new()),
            flushers: RefCell::new(Vec::new()),
            inputs: RefCell::new(Vec::new()),
        })
    }

    /// The options the stage was created with.
    pub fn options(&self) -> &StageOptions {
        &self.options
    }

    /// The iceoryx2 node.
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    /// Whether this stage was started after a predecessor died (see [`StageOptions::successor`]).
    pub fn is_successor(&self) -> bool {
        self.options.successor || self.options.restore.is_some()
    }

    /// A publisher with the topic's default delivery.
    pub fn publisher<T: Topic>(&self) -> Result<Output<T>, SetupError> {
        self.publisher_with::<T>(T::SPEC.default_delivery)
    }

    /// A publisher with the given delivery.
    pub fn publisher_with<T: Topic>(&self, delivery: Delivery) -> Result<Output<T>, SetupError> {
        let out = Output::new(
            &self.node,
            self.options.domain.as_str(),
            self.options.stage,
            delivery,
            self.options.lossless_give_up,
            self.shared.clone(),
            self.options.batch,
        )?;
        self.outputs.borrow_mut().push((
            out.service_name().to_string(),
            Rc::downgrade(&out.seq_cell()),
        ));
        self.flushers.borrow_mut().push(out.flusher());
        Ok(out)
    }

    /// A subscriber. A restarted stage's subscribers take the whole resend history of their
    /// service first (README "Recovery").
    pub fn subscriber<T: Topic>(&self) -> Result<Input<T>, SetupError> {
        let input = Input::new(
            &self.node,
            self.options.domain.as_str(),
            self.shared.clone(),
            self.is_successor(),
            true,
        )?;
        self.inputs.borrow_mut().push((
            input.service_name().to_string(),
            Rc::downgrade(&input.position_cell()),
        ));
        Ok(input)
    }

    /// Sets the lifecycle state and announces it at once in a heartbeat.
    pub fn set_state(&self, state: StageState) {
        if self.state.get() != state {
            self.state.set(state);
            self.shared.state.store(state as u32, Relaxed);
            self.heartbeat.beat_now();
        }
    }

    /// The lifecycle state.
    pub fn state(&self) -> StageState {
        self.state.get()
    }

    /// Counts an error of the stage's own processing (reported in the heartbeat).
    pub fn count_error(&self) {
        Shared::add(&self.shared.errors, 1);
    }

    /// Counts `n` IMU samples received but not reflected in the output (unusable samples, a
    /// buffer overflow): lost at this stage.
    pub fn count_excluded(&self, n: u64) {
        Shared::add(&self.shared.lost_excluded, n);
    }

    /// Counts the status of one raw IMU sample taken (for the stage that takes the raw
    /// stream): flagged as following a gap, saturated or invalid.
    pub fn note_imu_status(&self, gap: bool, bad: bool) {
        if gap {
            Shared::add(&self.shared.imu_gaps, 1);
        }
        if bad {
            Shared::add(&self.shared.imu_bad_status, 1);
        }
    }

    /// Header of the last sample received on any input.
    pub fn last_input(&self) -> Header {
        Header {
            imu_seq: self.shared.last_imu_seq.load(Relaxed),
            sensor_time_ns: self.shared.last_sensor_time_ns.load(Relaxed) as i64,
            origin_mono_ns: self.shared.last_origin_ns.load(Relaxed),
            ..Header::default()
        }
    }

    /// Deliveries this stage's publishers gave up.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped()
    }

    /// IMU samples lost at this stage: not delivered to it, or excluded by it.
    pub fn lost(&self) -> u64 {
        self.shared.lost_hop.load(Relaxed) + self.shared.lost_excluded.load(Relaxed)
    }

    /// Whether SIGINT or SIGTERM has been received.
    pub fn termination_requested(&self) -> bool {
        crate::clock::termination_requested()
    }

    /// Marks progress of the main thread, for a loop that neither takes nor publishes samples
    /// for a while (pacing, a fast-forward).
    pub fn tick(&self) {
        self.shared.tick();
    }

    /// Asks the heartbeat thread for a heartbeat now.
    pub fn publish_heartbeat(&self) {
        self.shared.tick();
        self.heartbeat.beat_now();
    }

    /// Marks progress; the heartbeat itself comes from the heartbeat thread on its period.
    pub fn heartbeat_if_due(&self) {
        self.shared.tick();
    }

    /// Records the processing time of one unit of work for the heartbeat statistics.
    pub fn record_processing(&self, ns: u64) {
        self.shared.record_processing(ns);
    }

    /// Publishes the checkpoint of the stage's state after the last sample of `main` it
    /// processed, `last` (its header): the resume point is `last.imu_seq + 1`. The runtime
    /// adds its own part: the counters, every output's next `stream_seq`, and every input's
    /// position (the main input's at `last`, the others' at what they took).
    pub fn checkpoint<T: Topic, S: serde::Serialize>(
        &self,
        main: &Input<T>,
        last: &Header,
        format: u32,
        state: &S,
    ) -> Result<(), crate::CheckpointError> {
        let key = match T::SPEC.order {
            ins_messages::Order::StreamSeq => last.stream_seq,
            _ => last.imu_seq,
        };
        let at = InputPosition {
            key,
            stream_seq: last.stream_seq,
        };
        self.publish_checkpoint(
            Some((main.service_name(), at)),
            last.imu_seq + 1,
            last.sensor_time_ns,
            format,
            state,
        )
    }

    /// Publishes the checkpoint of a stage without a main input (the driver): `next_seq` is the
    /// next sample it will produce, `time_ns` the time of the last one.
    pub fn checkpoint_source<S: serde::Serialize>(
        &self,
        next_seq: u64,
        time_ns: i64,
        format: u32,
        state: &S,
    ) -> Result<(), crate::CheckpointError> {
        self.publish_checkpoint(None, next_seq, time_ns, format, state)
    }

    fn publish_checkpoint<S: serde::Serialize>(
        &self,
        main: Option<(&str, InputPosition)>,
        next_seq: u64,
        time_ns: i64,
        format: u32,
        state: &S,
    ) -> Result<(), crate::CheckpointError> {
        let Some(out) = &self.checkpoints else {
            return Ok(());
        };
        // What the checkpoint counts as published is in shared memory before it.
        self.flush_outputs()
            .map_err(|e| crate::CheckpointError::Publish(e.to_string()))?;
        let runtime = crate::checkpoint::RuntimePart {
            counts: crate::checkpoint::Counts::read(&self.shared),
            outputs: self
                .outputs
                .borrow()
                .iter()
                .filter_map(|(n, w)| w.upgrade().map(|c| (n.clone(), c.get())))
                .collect(),
            inputs: self
                .inputs
                .borrow()
                .iter()
                .filter_map(|(n, w)| {
                    let pos = match main {
                        Some((m, at)) if m == n => Some(at),
                        _ => w.upgrade()?.get(),
                    };
                    Some((n.clone(), pos))
                })
                .collect(),
        };
        let sample = crate::checkpoint::encode(
            self.options.stage,
            &self.options.instance,
            format,
            next_seq,
            time_ns,
            &runtime,
            state,
        )?;
        // In shared memory at once (one item per sample on this service), but the supervisor
        // is not woken for it: it takes checkpoints first at its next wake-up, which the data
        // that follows brings (a wake-up per checkpoint of every stage cost more than the rest
        // of its work in a replay at full speed).
        out.publish_without_wake(sample)
            .map_err(|e| crate::CheckpointError::Publish(e.to_string()))?;
        self.shared.checkpoint_next.store(next_seq, Relaxed);
        Ok(())
    }

    /// Sends what every output of the stage has gathered (without waking the subscribers).
    pub fn flush_outputs(&self) -> Result<(), PublishError> {
        let mut flushers = self.flushers.borrow_mut();
        flushers.retain(|w| w.strong_count() > 0);
        for f in flushers.iter().filter_map(Weak::upgrade) {
            f.flush()?;
        }
        Ok(())
    }

    /// Resumes from the predecessor's state file given with `--restore` (none: `Ok(None)`, a
    /// fresh start). Call it once every port exists: the counters, the outputs' numbering and
    /// the inputs' positions are restored, and the stage's own state of format `format` is
    /// returned with the sample to resume at.
    pub fn restore<S: serde::de::DeserializeOwned>(
        &self,
        format: u32,
    ) -> Result<Option<crate::checkpoint::Restored<S>>, crate::CheckpointError> {
        let Some(path) = &self.options.restore else {
            return Ok(None);
        };
        let cp = crate::state_file::read_checkpoint(path)?;
        let (runtime, restored) = crate::checkpoint::decode::<S>(
            &cp,
            self.options.stage,
            format,
            &path.display().to_string(),
        )?;
        runtime.counts.write(&self.shared);
        for (name, w) in self.outputs.borrow().iter() {
            if let (Some(c), Some((_, next))) =
                (w.upgrade(), runtime.outputs.iter().find(|(n, _)| n == name))
            {
                c.set(*next);
            }
        }
        for (name, w) in self.inputs.borrow().iter() {
            if let (Some(c), Some((_, pos))) =
                (w.upgrade(), runtime.inputs.iter().find(|(n, _)| n == name))
            {
                c.set(*pos);
            }
        }
        self.shared.restored_next.store(restored.next_seq, Relaxed);
        tracing::info!(
            next_seq = restored.next_seq,
            "resumed from the checkpoint in {}",
            path.display()
        );
        Ok(Some(restored))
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
        if self.state.get() == StageState::Starting || self.state.get() == StageState::Ready {
            self.set_state(StageState::Running);
        }
        loop {
            self.shared.tick();
            let mut wake = Wake::default();
            let result = waitset
                .wait_and_process_once(|id| {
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
                WaitSetRunResult::TerminationRequest => {
                    self.set_state(StageState::Stopping);
                    return Ok(RunEnd::Terminated);
                }
                // Another signal (SIGSTOP/SIGCONT) cut the wait short: go on.
                WaitSetRunResult::Interrupt if !crate::clock::termination_requested() => {}
                WaitSetRunResult::Interrupt => {
                    self.set_state(StageState::Stopping);
                    return Ok(RunEnd::Terminated);
                }
                WaitSetRunResult::StopRequest | WaitSetRunResult::AllEventsHandled => {}
            }
            if wake.deadline && !wake.data {
                // Idle for a whole deadline: a consumer restarted meanwhile gets its outputs'
                // history now. It comes only with a send or this call (pitfall 4), and a stage
                // with nothing to send may wait on that very consumer: a successor that needs
                // this stage's older samples before it can produce the ones this stage waits
                // for (seen: navigation stopped while attitude was killed, then resumed with
                // nothing queued).
                for f in self.flushers.borrow().iter().filter_map(Weak::upgrade) {
                    f.deliver_history();
                }
            }
            let start = mono_ns();
            let flow = handler(wake).inspect_err(|_| self.set_state(StageState::Failed))?;
            // Nothing gathered waits for the next wake-up: a handler that published without
            // waking left it for the subscribers' next wake-up, as before batching.
            self.flush_outputs()
                .inspect_err(|_| self.set_state(StageState::Failed))
                .map_err(|e| RunError::Handler(Box::new(e)))?;
            if wake.data {
                self.record_processing(mono_ns() - start);
            }
            if flow == Flow::Finish {
                self.set_state(StageState::Finished);
                self.linger();
                return Ok(RunEnd::Finished);
            }
        }
    }

    /// For a stage started with [`StageOptions::linger`], once it has finished: keeps the
    /// process, and with it the outputs and their resend history, until a termination request
    /// (the supervisor's, once the run is done). A consumer restarted near the end of a run
    /// resumes from its checkpoint with the samples after it, which only a live publisher can
    /// give it: a producer that had exited would have taken them along. Returns at once
    /// without the option.
    pub fn linger(&self) {
        if !self.options.linger {
            return;
        }
        tracing::debug!("finished; keeping the outputs until the run is stopped");
        while !self.termination_requested() {
            // Progress for the heartbeat: a lingering stage is not unresponsive.
            self.shared.tick();
            // A consumer restarted now subscribes after the last send: it gets the history
            // when the publisher connects to it.
            for f in self.flushers.borrow().iter().filter_map(Weak::upgrade) {
                f.deliver_history();
            }
            std::thread::sleep(LINGER_CHECK);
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
        self.wait_for_peers(instances, timeout, "not ready", |hb| {
            matches!(
                StageState::from_wire(hb.state),
                Some(StageState::Ready | StageState::Running)
            )
        })
    }

    /// For a restarted stage: waits until its predecessor's publishers are gone from every
    /// service it publishes on (cleaned up by the supervisor), then until every consumer in
    /// [`StageOptions::consumers`] has polled its inputs since, so that each of them has taken
    /// what the predecessor left in its queue and is connected to the new publishers before
    /// anything is published (README "Recovery"), or has not begun its loop (a consumer
    /// restarted at the same time). A fresh stage returns at once.
    pub fn wait_for_consumers(
        &self,
        outputs: &[&dyn crate::ports::Published],
        timeout: Duration,
    ) -> Result<(), ReceiveError> {
        if !self.is_successor() {
            return Ok(());
        }
        let start = Instant::now();
        // (The checkpoint service has a publisher per stage: the supervisor, which keeps the
        // newest checkpoint of each, is among the consumers waited for below.)
        while let Some(o) = outputs.iter().find(|o| o.publisher_count() > 1) {
            if start.elapsed() >= timeout {
                tracing::warn!(
                    service = o.service_name(),
                    "the predecessor's publisher was not cleaned up within {timeout:?}; going on"
                );
                break;
            }
            if self.termination_requested() {
                return Err(ReceiveError::Interrupted);
            }
            self.shared.tick();
            std::thread::sleep(Duration::from_millis(2));
        }
        let since = mono_ns();
        let consumers: Vec<&str> = self.options.consumers.iter().map(String::as_str).collect();
        let left = timeout.saturating_sub(start.elapsed());
        let mut topics: Vec<u32> = outputs
            .iter()
            .map(|o| ins_messages::topics::topic_number(o.service_name()))
            .collect();
        if let Some(c) = &self.checkpoints {
            topics.push(ins_messages::topics::topic_number(c.service_name()));
        }
        // Each consumer's inputs on this stage's services have received since.
        self.wait_for_peers(&consumers, left, "not connected", |hb| {
            let mut relevant = hb
                .input_topics
                .iter()
                .zip(&hb.input_polled_ns)
                .filter(|(t, _)| topics.contains(t))
                .peekable();
            // (A heartbeat from before the consumer subscribed lists no such input.)
            let polled = relevant.peek().is_some() && relevant.all(|(_, polled)| *polled > since);
            // A consumer restarted at the same time that has not begun its loop (it may be
            // waiting for this stage to poll its own outputs: two successors in a chain) takes
            // nothing before its first receive, which connects it to this stage's publishers,
            // and its catch-up subscriber takes their history then.
            let not_begun = hb.header.publish_mono_ns > since
                && matches!(
                    StageState::from_wire(hb.state),
                    Some(StageState::Starting | StageState::Ready)
                );
            let ok = polled || not_begun;
            tracing::debug!(
                consumer = hb.instance_name(),
                ok,
                since,
                topics = ?hb.input_topics,
                polled = ?hb.input_polled_ns,
                "consumer's inputs"
            );
            ok
        })
    }

    /// Waits until the heartbeat of every instance in `instances` satisfies `ok`.
    fn wait_for_peers(
        &self,
        instances: &[&str],
        timeout: Duration,
        what: &str,
        ok: impl Fn(&ins_messages::Heartbeat) -> bool,
    ) -> Result<(), ReceiveError> {
        let heartbeats = Input::<HeartbeatTopic>::new(
            &self.node,
            self.options.domain.as_str(),
            Arc::new(Shared::default()),
            false,
            false,
        )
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
                        "{what} within {} ms: {}",
                        timeout.as_millis(),
                        missing.join(", ")
                    ),
                });
            }
            if self.termination_requested() {
                return Err(ReceiveError::Interrupted);
            }
            self.shared.tick();
            if let Some(hb) = heartbeats.receive_timeout(left.min(Duration::from_millis(100)))?
                && ok(&hb)
            {
                let name = hb.instance_name().to_string();
                missing.retain(|m| *m != name);
            }
        }
        Ok(())
    }
}

use iceoryx2::waitset::WaitSetRunResult;
