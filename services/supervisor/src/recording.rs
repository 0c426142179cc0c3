//! `ins run --record FILE.mcap`: the supervisor's recorder.
//!
//! Two threads besides the supervisor's own:
//!
//! - the **receiver**, with a node of its own (instance `recorder`), subscribes to the raw
//!   inputs (`imu/raw`, `aiding/height`). It is connected before the
//!   supervisor reports ready, and the driver publishes nothing before the supervisor is ready,
//!   so it sees every sample from the first; it only copies each payload into a queue bounded
//!   in bytes (`[output] record_queue_bytes`). Past the bound it waits for room
//!   (`record_overflow = "hold"`: the lossless driver is held back through iceoryx2's
//!   back-pressure, nothing is lost) or the entry is dropped and counted (`"drop"`). What it
//!   missed anyway (a jump of `imu_seq` or of the aiding's `stream_seq`) or dropped is
//!   counted and reported: such a recording cannot replay its run exactly, and the run exits
//!   with status 3.
//! - the **writer** ([`RecordingSink`]) compresses and writes the queue to the MCAP file,
//!   flushing about every second. A write error (a full disk) stops the recording; the event
//!   loop sees it through its [`Tap`] and ends the run (exit status 5).
//!
//! The supervisor's event loop adds the derived messages through a [`Tap`]: the alignment
//! report or navigation solution of every row of `solution.csv` (the very rows, by the
//! writer's own rule) and every health status; and the mode commands (`supervisor/mode`), each
//! new one as its commander issues it. They are the supervisor's own, and it never waits on a
//! consumer of them: a recorder held by its queue would miss them on the wire.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ins_messages::layout::{Layout, to_bytes};
use ins_messages::topics::{HeightAidingTopic, ModeCommandTopic, RawImuTopic};
use ins_messages::{
    AlignmentState, HealthStatus, ModeCommand, NavSolution, StageId, StageState, Topic,
};
use ins_recording::{Entry, EntrySender, Recorder, RecordingSink, RecordingStats, channels};
use ins_runtime::{Domain, Input, ReceiveError, Stage, StageOptions, Wakeable};

use crate::launch::LaunchPlan;
use crate::run::{RunFailure, StoredRun};

/// Instance name of the receiver's node.
pub const RECORDER_INSTANCE: &str = "recorder";
/// Longest wait for the driver's publishers.
const CONNECT_LIMIT: Duration = Duration::from_secs(30);
/// Longest wait of the receiver without a sample: how soon it sees a stop request.
const WAKE_DEADLINE: Duration = Duration::from_millis(50);

/// A recording in progress.
pub struct Session {
    sink: Option<RecordingSink>,
    tx: Option<EntrySender>,
    stop: Arc<AtomicBool>,
    receiver: Option<JoinHandle<()>>,
    ready: Receiver<Result<(), String>>,
    file: String,
}

impl Session {
    /// Creates the file (with the run's plan in its metadata) and starts the threads.
    pub fn start(
        path: &std::path::Path,
        plan: &LaunchPlan,
        domain: &Domain,
        stored: &StoredRun,
    ) -> Result<Session, RunFailure> {
        let setup = |e: &dyn std::fmt::Display| RunFailure::Setup(format!("--record: {e}"));
        let plan_json = serde_json::to_string(stored).map_err(|e| setup(&e))?;
        let meta = ins_recording::run_metadata(&plan_json, plan.site);
        let recorder = Recorder::create(path, meta, &channels::input_channels(), plan.site)
            .map_err(|e| setup(&e))?;
        let sink = RecordingSink::spawn_with(recorder, plan.record_queue).map_err(|e| setup(&e))?;
        let tx = sink.sender();
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready) = sync_channel(1);
        let options = receiver_options(plan, domain);
        let (thread_tx, thread_stop) = (tx.clone(), stop.clone());
        let receiver = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || receive(options, &thread_tx, &ready_tx, &thread_stop))
            .map_err(|e| setup(&e))?;
        Ok(Session {
            sink: Some(sink),
            tx: Some(tx),
            stop,
            receiver: Some(receiver),
            ready,
            file: path.display().to_string(),
        })
    }

    /// Waits until the receiver is connected to the driver's publishers (before the
    /// supervisor reports ready, so the driver starts only then).
    pub fn wait_ready(&self) -> Result<(), RunFailure> {
        match self
            .ready
            .recv_timeout(CONNECT_LIMIT + Duration::from_secs(5))
        {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => Err(RunFailure::Setup(format!("recording {}: {e}", self.file))),
            Err(_) => Err(RunFailure::Setup(format!(
                "recording {}: the recorder did not connect",
                self.file
            ))),
        }
    }

    /// The event loop's tap for the derived channels.
    pub fn tap(&self) -> Option<Tap> {
        Some(Tap {
            tx: self.tx.as_ref()?.clone(),
            pending: None,
            last_seq: None,
            mode_topic: ModeCommandTopic::SPEC.service_name(),
        })
    }

    /// Stops the receiver once it has taken what is queued, writes the rest and finishes the
    /// file. `tap` (the event loop's) goes with it.
    pub fn finish(mut self, tap: Option<Tap>) -> Result<RecordingStats, String> {
        drop(tap);
        self.stop_receiver();
        self.tx.take();
        match self.sink.take() {
            Some(sink) => sink.finish().map_err(|e| e.to_string()),
            None => Err(format!("recording {}: finished twice", self.file)),
        }
    }

    fn stop_receiver(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(r) = self.receiver.take()
            && r.join().is_err()
        {
            tracing::error!("the recorder's receiver panicked");
        }
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        // A run that failed: the file ends where the run did, without waiting for room in the
        // queue (what is queued is still written).
        if let Some(sink) = &self.sink {
            sink.abandon();
        }
        self.stop_receiver();
        self.tx.take();
        if let Some(sink) = self.sink.take()
            && let Err(e) = sink.finish()
        {
            tracing::warn!("{e}");
        }
    }
}

fn receiver_options(plan: &LaunchPlan, domain: &Domain) -> StageOptions {
    let mut o = StageOptions::new(StageId::Tool, RECORDER_INSTANCE, domain.clone());
    o.cleans_up = false;
    o.heartbeat_period = Duration::from_millis(plan.runtime.heartbeat_ms);
    o.lossless_give_up = Duration::from_millis(plan.runtime.lossless_give_up_ms);
    o
}

/// Continuity of one recorded input: what came, what is missing.
struct Follow {
    topic: String,
    next: Option<u64>,
}

impl Follow {
    fn new<T: Topic>() -> Follow {
        Follow {
            topic: T::SPEC.service_name(),
            next: None,
        }
    }

    /// Whether `key` is new (not a repeat); sends what was skipped as missed.
    fn take(&mut self, key: u64, first: u64, tx: &EntrySender) -> bool {
        let expected = self.next.unwrap_or(first);
        if key < expected {
            return false;
        }
        if key > expected {
            let count = key - expected;
            tracing::warn!(
                topic = %self.topic,
                "the recorder missed {count} sample(s) before {key}: the recording cannot \
                 replay the run exactly"
            );
            tx.send(Entry::Missed {
                topic: self.topic.clone(),
                count,
            });
        }
        self.next = Some(key + 1);
        true
    }
}

fn raw_entry<T: Layout + Copy>(topic: &str, t_ns: i64, v: &T) -> Entry {
    Entry::Raw {
        topic: topic.to_string(),
        t_ns,
        bytes: to_bytes(v),
    }
}

/// The receiver thread: its node, the three inputs, then drain until stopped.
fn receive(
    options: StageOptions,
    tx: &EntrySender,
    ready: &SyncSender<Result<(), String>>,
    stop: &AtomicBool,
) {
    // SIGINT/SIGTERM are the event loop's: iceoryx2 keeps the last signal in one flag that the
    // first thread to look takes, and a recorder that took it would stop recording while the
    // run goes on. They are not delivered here (nor to the node's heartbeat thread, which
    // inherits the mask), and this thread's waits do not look at them.
    block_termination_signals();
    let stage = match Stage::new(options) {
        Ok(s) => s,
        Err(e) => {
            let _ = ready.send(Err(e.to_string()));
            return;
        }
    };
    let inputs = (|| {
        Ok::<_, ins_runtime::SetupError>((
            stage.subscriber::<RawImuTopic>()?,
            stage.subscriber::<HeightAidingTopic>()?,
        ))
    })();
    let (imu, aiding) = match inputs {
        Ok(i) => i,
        Err(e) => {
            let _ = ready.send(Err(e.to_string()));
            return;
        }
    };
    let connected = connect(&imu, stop).and_then(|()| connect(&aiding, stop));
    if let Err(e) = connected {
        let _ = ready.send(Err(e));
        return;
    }
    stage.set_state(StageState::Ready);
    let _ = ready.send(Ok(()));
    let mut follow = [
        Follow::new::<RawImuTopic>(),
        Follow::new::<HeightAidingTopic>(),
    ];
    let mut drain = || -> Result<(), ReceiveError> {
        let [f_imu, f_aid] = &mut follow;
        while let Some(s) = imu.receive()? {
            if !s.header.is_end_of_stream() && f_imu.take(s.header.imu_seq, 0, tx) {
                let _ = tx.send(raw_entry(&f_imu.topic, s.header.sensor_time_ns, &s));
            }
        }
        while let Some(s) = aiding.receive()? {
            if !s.header.is_end_of_stream() && f_aid.take(s.header.stream_seq, 0, tx) {
                let _ = tx.send(raw_entry(&f_aid.topic, s.header.sensor_time_ns, &s));
            }
        }
        Ok(())
    };
    if let Err(e) = until_stopped(&stage, &[&imu, &aiding], stop, &mut drain) {
        tracing::error!("recorder: {e}");
    }
}

/// Blocks SIGINT and SIGTERM in the calling thread (and the threads it starts).
fn block_termination_signals() {
    // SAFETY: a signal set initialised by sigemptyset, then the calling thread's own mask.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGINT);
        libc::sigaddset(&mut set, libc::SIGTERM);
        libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
    }
}

/// Wakes on the inputs (or every [`WAKE_DEADLINE`]) and drains them until `stop` is set,
/// then takes what came last. A wait set of its own that ignores termination requests (see
/// [`receive`]): the recorder ends when the supervisor stops it, also in a live run that
/// flushes its pipeline after SIGTERM.
fn until_stopped(
    stage: &Stage,
    inputs: &[&dyn Wakeable],
    stop: &AtomicBool,
    drain: &mut dyn FnMut() -> Result<(), ReceiveError>,
) -> Result<(), String> {
    use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSetBuilder, ipc};
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| format!("creating the wait set: {e:?}"))?;
    let guards = inputs
        .iter()
        .map(|i| waitset.attach_deadline(i.listener(), WAKE_DEADLINE))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| format!("attaching an input: {e:?}"))?;
    stage.set_state(StageState::Running);
    loop {
        stage.tick();
        let stopping = stop.load(Ordering::Relaxed);
        if !stopping {
            waitset
                .wait_and_process_once(|id| {
                    for (guard, input) in guards.iter().zip(inputs) {
                        if id.has_event_from(guard) {
                            // The notifications; `drain` takes the samples.
                            let _ = input.listener().try_wait(|_| {});
                        }
                    }
                    CallbackProgression::Continue
                })
                .map_err(|e| format!("waiting: {e:?}"))?;
        }
        drain().map_err(|e| e.to_string())?;
        if stopping {
            stage.set_state(StageState::Finished);
            return Ok(());
        }
    }
}

/// Waits for `input`'s publisher, in slices so that a stop request is seen.
fn connect<T: Topic>(input: &Input<T>, stop: &AtomicBool) -> Result<(), String> {
    let deadline = Instant::now() + CONNECT_LIMIT;
    loop {
        match input.connect(Duration::from_millis(100)) {
            Ok(()) => return Ok(()),
            Err(ReceiveError::NoPublisher { .. })
                if Instant::now() < deadline && !stop.load(Ordering::Relaxed) => {}
            Err(e) => return Err(format!("connecting to {}: {e}", input.service_name())),
        }
    }
}

/// A row's source, kept until it is known whether it becomes a row (one value, overwritten for
/// every sample: no allocation per sample).
#[derive(Clone, Copy)]
#[allow(clippy::large_enum_variant)]
enum Pending {
    Alignment(AlignmentState),
    Navigation(NavSolution),
}

impl Pending {
    fn entry(self) -> Entry {
        match self {
            Pending::Alignment(a) => Entry::AlignmentRow(Box::new(a)),
            Pending::Navigation(n) => Entry::NavigationRow(Box::new(n)),
        }
    }
}

/// The event loop's side of a recording: the samples behind the rows of `solution.csv`, and
/// the health. Follows the solution writer's rule: a sample at or below the last one offered
/// is a repeat; a row is written when the writer's row count grew.
pub struct Tap {
    tx: EntrySender,
    pending: Option<Pending>,
    last_seq: Option<u64>,
    mode_topic: String,
}

impl Tap {
    fn offer(&mut self, seq: u64, p: Pending, wrote: bool) {
        if self.last_seq.is_some_and(|l| seq <= l) {
            return;
        }
        self.last_seq = Some(seq);
        if wrote {
            self.tx.send(p.entry());
            self.pending = None;
        } else {
            self.pending = Some(p);
        }
    }

    /// An alignment report offered to the solution writer; `wrote`: it became a row.
    pub fn alignment(&mut self, r: &AlignmentState, wrote: bool) {
        self.offer(r.header.imu_seq, Pending::Alignment(*r), wrote);
    }

    /// A navigation solution offered to the solution writer; `wrote`: it became a row.
    pub fn navigation(&mut self, n: &NavSolution, wrote: bool) {
        self.offer(n.header.imu_seq, Pending::Navigation(*n), wrote);
    }

    /// The writer finished; `wrote`: it wrote the last sample's row.
    pub fn finished(&mut self, wrote: bool) {
        if let (true, Some(p)) = (wrote, self.pending.take()) {
            self.tx.send(p.entry());
        }
    }

    /// A new mode command, as the supervisor published it.
    pub fn command(&self, c: &ModeCommand) {
        self.tx
            .send(raw_entry(&self.mode_topic, c.header.sensor_time_ns, c));
    }

    /// A health status.
    pub fn health(&self, h: &HealthStatus) {
        self.tx.send(Entry::Health(Box::new(*h)));
    }

    /// Why the recording stopped writing (a full disk, a write error), naming the file and
    /// the error, if it did: the run ends.
    pub fn failure(&self) -> Option<String> {
        self.tx.failure()
    }
}

/// The summary's `recording` object.
pub fn stats_json(stats: &RecordingStats) -> serde_json::Value {
    serde_json::json!({
        "file": stats.file.display().to_string(),
        "messages": stats.messages,
        "missed": stats.missed.values().sum::<u64>(),
        "missed_by_topic": stats.missed,
        "bytes": stats.bytes,
        "flushes": stats.flushes,
        "dropped": stats.dropped.values().sum::<u64>(),
        "dropped_by_topic": stats.dropped,
        "queue_bytes_max": stats.queue_bytes_max,
        "queue_bytes_limit": stats.queue_bytes_limit,
        "overflow": stats.overflow.name(),
    })
}

/// Starts the recording a plan asks for (`[output] record`), if any. A resumed run does not
/// record: its recording would hold only the rest of the run.
pub fn start(
    plan: &LaunchPlan,
    domain: &Domain,
    opts: &crate::run::RunOptions,
) -> Result<Option<Session>, RunFailure> {
    let Some(path) = &plan.record else {
        return Ok(None);
    };
    match &opts.stored {
        Some(stored) if opts.resume.is_none() => {
            Session::start(path, plan, domain, stored).map(Some)
        }
        _ => {
            eprintln!(
                "ins: warning: a resumed run is not recorded ({} keeps what the first part of \
                 the run recorded)",
                path.display()
            );
            Ok(None)
        }
    }
}

/// Puts the recording's figures into the summary (`recording`) and says what it holds; an
/// error writing it is returned.
pub fn report(
    summary: &mut serde_json::Value,
    result: Result<RecordingStats, String>,
) -> Result<(), String> {
    let stats = result.map_err(|e| format!("the recording failed: {e}"))?;
    let total: u64 = stats.messages.values().sum();
    let missed: u64 = stats.missed.values().sum();
    eprintln!(
        "ins: recorded {} messages to {} ({} bytes)",
        total,
        stats.file.display(),
        stats.bytes
    );
    if missed > 0 {
        eprintln!(
            "ins: warning: the recording misses {missed} input sample(s) ({:?}): it cannot \
             replay this run exactly",
            stats.missed
        );
    }
    let dropped: u64 = stats.dropped.values().sum();
    if dropped > 0 {
        eprintln!(
            "ins: warning: the recording dropped {dropped} message(s) at its queue's bound \
             (output.record_queue_bytes = {}, record_overflow = \"drop\"; {:?}): it cannot \
             replay this run exactly",
            stats.queue_bytes_limit, stats.dropped
        );
    }
    if let Some(obj) = summary.as_object_mut() {
        obj.insert("recording".into(), stats_json(&stats));
    }
    Ok(())
}
