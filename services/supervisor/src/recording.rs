//! `ins run --record FILE.mcap`: the supervisor's recorder.
//!
//! Two threads besides the supervisor's own:
//!
//! - the **receiver**, with a node of its own (instance `recorder`), subscribes to the raw
//!   inputs (`imu/raw`, `aiding/height`, `supervisor/mode`). It is connected before the
//!   supervisor reports ready, and the driver publishes nothing before the supervisor is ready,
//!   so it sees every sample from the first; it only copies each payload into an unbounded
//!   queue, so it never holds a lossless producer back for longer than a copy. What it missed
//!   anyway (a jump of `imu_seq`, of the aiding's `stream_seq` or of the command number) is
//!   counted and reported: such a recording cannot replay its run exactly.
//! - the **writer** ([`RecordingSink`]) compresses and writes the queue to the MCAP file,
//!   flushing about every second.
//!
//! The supervisor's event loop adds the derived messages through a [`Tap`]: the alignment
//! report or navigation solution of every row of `solution.csv` (the very rows, by the
//! writer's own rule) and every health status.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ins_messages::layout::{Layout, to_bytes};
use ins_messages::topics::{HeightAidingTopic, ModeCommandTopic, RawImuTopic};
use ins_messages::{AlignmentState, HealthStatus, NavSolution, StageId, StageState, Topic};
use ins_recording::{Entry, Recorder, RecordingSink, RecordingStats, channels};
use ins_runtime::{Domain, Input, ReceiveError, Stage, StageOptions};

use crate::launch::LaunchPlan;
use crate::run::{RunFailure, StoredRun};

/// Instance name of the receiver's node.
pub const RECORDER_INSTANCE: &str = "recorder";
/// Longest wait for the driver's publishers.
const CONNECT_LIMIT: Duration = Duration::from_secs(30);

/// A recording in progress.
pub struct Session {
    sink: Option<RecordingSink>,
    tx: Sender<Entry>,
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
        let sink = RecordingSink::spawn(recorder).map_err(|e| setup(&e))?;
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
            tx,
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
    pub fn tap(&self) -> Tap {
        Tap {
            tx: self.tx.clone(),
            pending: None,
            last_seq: None,
        }
    }

    /// Stops the receiver once it has taken what is queued, writes the rest and finishes the
    /// file. `tap` (the event loop's) goes with it.
    pub fn finish(mut self, tap: Option<Tap>) -> Result<RecordingStats, String> {
        drop(tap);
        self.stop_receiver();
        let sink = self.sink.take().expect("finished once");
        let (tx, _) = std::sync::mpsc::channel();
        drop(std::mem::replace(&mut self.tx, tx));
        sink.finish().map_err(|e| e.to_string())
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
        // A run that failed: the file ends where the run did.
        self.stop_receiver();
        if let Some(sink) = self.sink.take() {
            let (tx, _) = std::sync::mpsc::channel();
            drop(std::mem::replace(&mut self.tx, tx));
            if let Err(e) = sink.finish() {
                tracing::warn!("{e}");
            }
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
    fn take(&mut self, key: u64, first: u64, tx: &Sender<Entry>) -> bool {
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
            let _ = tx.send(Entry::Missed {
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
    tx: &Sender<Entry>,
    ready: &SyncSender<Result<(), String>>,
    stop: &AtomicBool,
) {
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
            stage.subscriber::<ModeCommandTopic>()?,
        ))
    })();
    let (imu, aiding, mode) = match inputs {
        Ok(i) => i,
        Err(e) => {
            let _ = ready.send(Err(e.to_string()));
            return;
        }
    };
    let connected = connect(&imu, stop)
        .and_then(|()| connect(&aiding, stop))
        .and_then(|()| connect(&mode, stop));
    if let Err(e) = connected {
        let _ = ready.send(Err(e));
        return;
    }
    stage.set_state(StageState::Ready);
    let _ = ready.send(Ok(()));
    let mut follow = [
        Follow::new::<RawImuTopic>(),
        Follow::new::<HeightAidingTopic>(),
        Follow::new::<ModeCommandTopic>(),
    ];
    let mut drain = || -> Result<(), ReceiveError> {
        let [f_imu, f_aid, f_mode] = &mut follow;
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
        while let Some(c) = mode.receive()? {
            if f_mode.take(c.command_id, 1, tx) {
                let _ = tx.send(raw_entry(&f_mode.topic, c.header.sensor_time_ns, &c));
            }
        }
        Ok(())
    };
    let end = stage.run(&[&imu, &aiding, &mode], |_wake| {
        drain()?;
        Ok(if stop.load(Ordering::Relaxed) {
            ins_runtime::Flow::Finish
        } else {
            ins_runtime::Flow::Continue
        })
    });
    // What came after the last wake-up (or the termination request).
    if let Err(e) = end
        .map(|_| ())
        .map_err(|e| e.to_string())
        .and_then(|()| drain().map_err(|e| e.to_string()))
    {
        tracing::error!("recorder: {e}");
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
    tx: Sender<Entry>,
    pending: Option<Pending>,
    last_seq: Option<u64>,
}

impl Tap {
    fn offer(&mut self, seq: u64, p: Pending, wrote: bool) {
        if self.last_seq.is_some_and(|l| seq <= l) {
            return;
        }
        self.last_seq = Some(seq);
        if wrote {
            let _ = self.tx.send(p.entry());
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
            let _ = self.tx.send(p.entry());
        }
    }

    /// A health status.
    pub fn health(&self, h: &HealthStatus) {
        let _ = self.tx.send(Entry::Health(Box::new(*h)));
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
    if let Some(obj) = summary.as_object_mut() {
        obj.insert("recording".into(), stats_json(&stats));
    }
    Ok(())
}
