//! Liveness that back-pressure cannot fake: a stage's counters and progress marks, shared
//! with a heartbeat thread of its own.
//!
//! The main thread of a stage may wait a long time in a lossless send on a full subscriber,
//! or drain a long backlog in one handler call. Heartbeats sent from that thread would stop
//! meanwhile and the stage would look dead (`IOX2-NOTES.md`, 13). So the heartbeat comes from
//! a thread with a node of its own, and says what the main thread does:
//!
//! - `unresponsive_ms`: how long the main thread has made no progress (no sample taken or
//!   published, no pass of its wait loop) *without* waiting on a full subscriber: a hung stage;
//! - `blocked_ms`, `blocked_topic`, `blocked_receiver`: how long and on which subscriber it
//!   waits: back-pressure, which is the consumer's matter, not this stage's.
//!
//! A stage stopped as a whole (SIGSTOP, a crash) sends nothing at all.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Mutex, Weak};
use std::thread::JoinHandle;
use std::time::Duration;

use iceoryx2::prelude::*;
use ins_messages::topics::HeartbeatTopic;
use ins_messages::{Delivery, Header, Heartbeat, StageId};

use crate::clock::mono_ns;
use crate::domain::Domain;
use crate::ports::{Output, Svc};

/// The inputs' poll marks a heartbeat reports, and their port ids.
#[derive(Debug)]
pub(crate) struct InputMark {
    /// Low 64 bits of the subscriber's port id.
    pub port: u64,
    /// Its service ([`ins_messages::topics::topic_number`]).
    pub topic: u32,
    /// CLOCK_MONOTONIC [ns] before the last receive that found the queue empty (every
    /// publisher existing then is connected).
    pub polled_ns: AtomicU64,
}

/// Counters and marks of one stage, written by its main thread, read by its heartbeat
/// thread.
#[derive(Debug, Default)]
pub(crate) struct Shared {
    pub received: AtomicU64,
    pub published: AtomicU64,
    /// IMU samples published upstream that never arrived (per-publisher sequence gaps).
    pub lost_hop: AtomicU64,
    /// IMU samples received but not reflected in the output.
    pub lost_excluded: AtomicU64,
    pub errors: AtomicU64,
    /// Deliveries given up by this stage's lossless publishers.
    pub undelivered: AtomicU64,
    /// Duplicates dropped on ordered inputs (a restarted producer repeating itself).
    pub duplicates: AtomicU64,
    pub last_imu_seq: AtomicU64,
    pub last_sensor_time_ns: AtomicU64,
    pub last_origin_ns: AtomicU64,
    pub state: AtomicU32,
    /// Bumped by the main thread whenever it makes progress.
    pub progress: AtomicU64,
    /// CLOCK_MONOTONIC [ns] since which a lossless send waits on a full subscriber; 0: none.
    pub blocked_since_ns: AtomicU64,
    pub blocked_topic: AtomicU32,
    pub blocked_receiver: AtomicU64,
    pub proc_sum_ns: AtomicU64,
    pub proc_count: AtomicU64,
    pub proc_max_ns: AtomicU64,
    pub checkpoint_next: AtomicU64,
    pub restored_next: AtomicU64,
    pub inputs: Mutex<Vec<Weak<InputMark>>>,
    pub imu_gaps: AtomicU64,
    pub imu_bad_status: AtomicU64,
    /// The latest latencies of the samples taken [µs].
    pub latencies: Mutex<LatencyRing>,
    /// A heartbeat is wanted now (state change).
    pub beat_now: AtomicBool,
    pub stop: AtomicBool,
}

impl Shared {
    /// Marks progress of the main thread.
    #[inline]
    pub fn tick(&self) {
        self.progress.fetch_add(1, Relaxed);
    }

    pub fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Relaxed);
    }

    pub fn register_input(&self, mark: &Arc<InputMark>) {
        let mut inputs = self.inputs.lock().unwrap_or_else(|p| p.into_inner());
        inputs.retain(|w| w.strong_count() > 0);
        inputs.push(Arc::downgrade(mark));
    }

    /// The live inputs: port ids, services and poll marks.
    fn inputs_view(&self) -> ([u64; 8], [u32; 8], [u64; 8]) {
        let inputs = self.inputs.lock().unwrap_or_else(|p| p.into_inner());
        let (mut ports, mut topics, mut polled) = ([0u64; 8], [0u32; 8], [0u64; 8]);
        for (i, m) in inputs.iter().filter_map(Weak::upgrade).take(8).enumerate() {
            ports[i] = m.port;
            topics[i] = m.topic;
            polled[i] = m.polled_ns.load(Relaxed);
        }
        (ports, topics, polled)
    }

    /// The processing statistics since the last heartbeat: (mean, max) [ns].
    fn take_processing(&self) -> (u64, u64) {
        let n = self.proc_count.swap(0, Relaxed);
        let sum = self.proc_sum_ns.swap(0, Relaxed);
        let max = self.proc_max_ns.swap(0, Relaxed);
        (sum.checked_div(n).unwrap_or(0), max)
    }

    pub fn record_processing(&self, ns: u64) {
        self.proc_sum_ns.fetch_add(ns, Relaxed);
        self.proc_count.fetch_add(1, Relaxed);
        self.proc_max_ns.fetch_max(ns, Relaxed);
    }

    pub fn note_input(&self, h: &Header) {
        self.received.fetch_add(1, Relaxed);
        self.last_imu_seq.store(h.imu_seq, Relaxed);
        self.last_sensor_time_ns
            .store(h.sensor_time_ns as u64, Relaxed);
        self.last_origin_ns.store(h.origin_mono_ns, Relaxed);
        self.tick();
    }

    /// The dropped count the heartbeat reports (deliveries given up).
    pub fn dropped(&self) -> u64 {
        self.undelivered.load(Relaxed)
    }
}

/// The last [`LATENCY_WINDOW`] latencies of the samples a stage took [µs].
#[derive(Debug)]
pub(crate) struct LatencyRing {
    values: Vec<u32>,
    next: usize,
}

/// Latencies kept for the heartbeat's percentiles.
const LATENCY_WINDOW: usize = 1024;

impl Default for LatencyRing {
    fn default() -> Self {
        LatencyRing {
            values: Vec::with_capacity(LATENCY_WINDOW),
            next: 0,
        }
    }
}

impl LatencyRing {
    pub fn push(&mut self, us: u32) {
        if self.values.len() < LATENCY_WINDOW {
            self.values.push(us);
        } else {
            self.values[self.next] = us;
        }
        self.next = (self.next + 1) % LATENCY_WINDOW;
    }

    /// Nearest-rank p50 and p99 [ns]; zeros when empty.
    fn percentiles(&self) -> (u64, u64) {
        let n = self.values.len();
        if n == 0 {
            return (0, 0);
        }
        let mut v = self.values.clone();
        let rank = |p: f64| ((p * n as f64).ceil() as usize).clamp(1, n) - 1;
        let p50 = *v.select_nth_unstable(rank(0.50)).1;
        let p99 = *v.select_nth_unstable(rank(0.99)).1;
        (u64::from(p50) * 1000, u64::from(p99) * 1000)
    }
}

/// What the heartbeat thread tracks between beats.
struct Watch {
    last_progress: u64,
    changed_at_ns: u64,
}

/// Composes one heartbeat.
fn compose(shared: &Shared, instance: &str, beat: u64, watch: &mut Watch, now: u64) -> Heartbeat {
    let progress = shared.progress.load(Relaxed);
    if progress != watch.last_progress {
        watch.last_progress = progress;
        watch.changed_at_ns = now;
    }
    let blocked_since = shared.blocked_since_ns.load(Relaxed);
    let (blocked_ms, unresponsive_ms) = if blocked_since != 0 {
        (now.saturating_sub(blocked_since) / 1_000_000, 0)
    } else {
        (0, now.saturating_sub(watch.changed_at_ns) / 1_000_000)
    };
    let (ports, topics, polled) = shared.inputs_view();
    let (proc_mean_ns, proc_max_ns) = shared.take_processing();
    let (latency_p50_ns, latency_p99_ns) = shared
        .latencies
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .percentiles();
    let mut hb = Heartbeat {
        header: Header {
            imu_seq: shared.last_imu_seq.load(Relaxed),
            sensor_time_ns: shared.last_sensor_time_ns.load(Relaxed) as i64,
            origin_mono_ns: shared.last_origin_ns.load(Relaxed),
            ..Header::default()
        },
        pid: std::process::id(),
        state: shared.state.load(Relaxed),
        beat,
        received: shared.received.load(Relaxed),
        published: shared.published.load(Relaxed),
        dropped: shared.dropped(),
        errors: shared.errors.load(Relaxed),
        proc_mean_ns,
        proc_max_ns,
        lost_hop: shared.lost_hop.load(Relaxed),
        lost_excluded: shared.lost_excluded.load(Relaxed),
        unresponsive_ms,
        blocked_ms,
        blocked_topic: if blocked_since != 0 {
            shared.blocked_topic.load(Relaxed)
        } else {
            0
        },
        blocked_receiver: if blocked_since != 0 {
            shared.blocked_receiver.load(Relaxed)
        } else {
            0
        },
        input_ports: ports,
        input_topics: topics,
        input_polled_ns: polled,
        checkpoint_next: shared.checkpoint_next.load(Relaxed),
        restored_next: shared.restored_next.load(Relaxed),
        imu_gaps: shared.imu_gaps.load(Relaxed),
        imu_bad_status: shared.imu_bad_status.load(Relaxed),
        latency_p50_ns,
        latency_p99_ns,
        ..Heartbeat::default()
    };
    hb.set_instance(instance);
    hb
}

/// The heartbeat thread of a stage; stopped and joined on drop, after a last heartbeat.
pub(crate) struct HeartbeatThread {
    shared: Arc<Shared>,
    handle: Option<JoinHandle<()>>,
}

impl HeartbeatThread {
    /// Starts the thread: a node of its own in `domain` and a heartbeat every `period`, or at
    /// once when asked ([`HeartbeatThread::beat_now`]). Waits until the first heartbeat is
    /// out, so a failure to set up is an error of the stage's start.
    pub fn start(
        shared: Arc<Shared>,
        stage: StageId,
        instance: &str,
        domain: &Domain,
        period: Duration,
    ) -> Result<HeartbeatThread, crate::SetupError> {
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread_shared = shared.clone();
        let instance = instance.to_string();
        let domain = domain.clone();
        let handle = std::thread::Builder::new()
            .name("heartbeat".into())
            .spawn(move || {
                let setup = || -> Result<(Node<Svc>, Output<HeartbeatTopic>), crate::SetupError> {
                    let config = domain.iceoryx_config(false);
                    let node_name =
                        NodeName::new(&instance).map_err(|e| crate::SetupError::Node {
                            node: instance.clone(),
                            domain: domain.to_string(),
                            reason: format!("bad node name: {e:?}"),
                        })?;
                    let node = NodeBuilder::new()
                        .name(&node_name)
                        .config(&config)
                        .create::<Svc>()
                        .map_err(|e| crate::SetupError::Node {
                            node: instance.clone(),
                            domain: domain.to_string(),
                            reason: format!("heartbeat node: {e:?}"),
                        })?;
                    let out = Output::<HeartbeatTopic>::new(
                        &node,
                        domain.as_str(),
                        stage,
                        Delivery::DropAndCount,
                        Duration::ZERO,
                        Arc::new(Shared::default()),
                        1,
                    )?;
                    Ok((node, out))
                };
                let (_node, out) = match setup() {
                    Ok(x) => {
                        let _ = ready_tx.send(Ok(()));
                        x
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                let mut watch = Watch {
                    last_progress: u64::MAX,
                    changed_at_ns: mono_ns(),
                };
                let mut beat = 0u64;
                loop {
                    let stopping = thread_shared.stop.load(Relaxed);
                    thread_shared.beat_now.store(false, Relaxed);
                    let hb = compose(&thread_shared, &instance, beat, &mut watch, mono_ns());
                    if let Err(e) = out.publish(hb) {
                        tracing::warn!("heartbeat not published: {e}");
                    }
                    beat += 1;
                    if stopping {
                        break;
                    }
                    if !thread_shared.beat_now.load(Relaxed) {
                        std::thread::park_timeout(period);
                    }
                }
            })
            .map_err(|e| crate::SetupError::Node {
                node: "heartbeat thread".into(),
                domain: String::new(),
                reason: e.to_string(),
            })?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(HeartbeatThread {
                shared,
                handle: Some(handle),
            }),
            Ok(Err(e)) => {
                let _ = handle.join();
                Err(e)
            }
            Err(_) => Err(crate::SetupError::Node {
                node: "heartbeat thread".into(),
                domain: String::new(),
                reason: "the thread ended during set-up".into(),
            }),
        }
    }

    /// Asks for a heartbeat now (a state change).
    pub fn beat_now(&self) {
        self.shared.beat_now.store(true, Relaxed);
        if let Some(h) = &self.handle {
            h.thread().unpark();
        }
    }
}

impl Drop for HeartbeatThread {
    fn drop(&mut self) {
        self.shared.stop.store(true, Relaxed);
        if let Some(h) = self.handle.take() {
            h.thread().unpark();
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unresponsive_only_without_progress_and_not_while_blocked() {
        let shared = Shared::default();
        let mut watch = Watch {
            last_progress: 0,
            changed_at_ns: 0,
        };
        let ms = 1_000_000;
        // No progress for 300 ms: unresponsive.
        let hb = compose(&shared, "calibration", 0, &mut watch, 300 * ms);
        assert_eq!((hb.unresponsive_ms, hb.blocked_ms), (300, 0));
        // Progress: fresh again.
        shared.tick();
        let hb = compose(&shared, "calibration", 1, &mut watch, 400 * ms);
        assert_eq!(hb.unresponsive_ms, 0);
        // Waiting on a full subscriber since 450 ms: blocked, not unresponsive.
        shared.blocked_since_ns.store(450 * ms, Relaxed);
        shared.blocked_topic.store(2, Relaxed);
        shared.blocked_receiver.store(77, Relaxed);
        let hb = compose(&shared, "calibration", 2, &mut watch, 2450 * ms);
        assert_eq!((hb.unresponsive_ms, hb.blocked_ms), (0, 2000));
        assert_eq!((hb.blocked_topic, hb.blocked_receiver), (2, 77));
        assert_eq!(hb.instance_name(), "calibration");
        // The send went through.
        shared.blocked_since_ns.store(0, Relaxed);
        let hb = compose(&shared, "calibration", 3, &mut watch, 2500 * ms);
        assert_eq!((hb.blocked_ms, hb.blocked_topic), (0, 0));
    }

    #[test]
    fn inputs_are_listed_with_their_poll_marks() {
        let shared = Shared::default();
        let a = Arc::new(InputMark {
            port: 1,
            topic: 3,
            polled_ns: AtomicU64::new(500),
        });
        let b = Arc::new(InputMark {
            port: 2,
            topic: 4,
            polled_ns: AtomicU64::new(300),
        });
        shared.register_input(&a);
        shared.register_input(&b);
        let (ports, topics, polled) = shared.inputs_view();
        assert_eq!(
            (ports[..3].to_vec(), topics[..3].to_vec()),
            (vec![1, 2, 0], vec![3, 4, 0])
        );
        assert_eq!(polled[..2], [500, 300]);
        drop(b);
        assert_eq!(shared.inputs_view().0[..2], [1, 0]);
    }
}
