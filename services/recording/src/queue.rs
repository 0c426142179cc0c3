//! The queue between the threads that take a run's messages and the thread that writes them
//! ([`crate::RecordingSink`]): bounded in bytes ([`QueueLimit`]). Past the bound a sender
//! either waits for room ([`Overflow::Hold`], a lossless recording) or the entry is dropped and
//! counted per topic ([`Overflow::Drop`]).
//!
//! A held sender never waits for a writer that cannot make room: once the writing thread has
//! ended (finished, or panicked) or the recording is abandoned (a run that failed), a sender
//! that finds the queue full drops the entry and counts it instead of waiting. An entry is
//! always taken into an empty queue, however large, so a bound below one entry still passes
//! one entry at a time.

use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::Duration;

use ins_messages::{AlignmentState, HealthStatus, NavSolution};

use crate::writer::Entry;

/// The default bound of the queue: 64 MiB (about 460 000 raw IMU samples of 112 bytes with
/// their topic).
pub const DEFAULT_QUEUE_BYTES: u64 = 64 << 20;

/// What a sender does when the queue is at its bound.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Overflow {
    /// Wait for room: nothing is lost; the recorder holds its producers back (a lossless
    /// driver through iceoryx2's back-pressure).
    #[default]
    Hold,
    /// Drop the entry and count it: the recording cannot replay the run exactly.
    Drop,
}

impl Overflow {
    /// The name as in the launch file (`hold`, `drop`).
    pub fn name(self) -> &'static str {
        match self {
            Overflow::Hold => "hold",
            Overflow::Drop => "drop",
        }
    }
}

/// The bound of the queue and what happens at it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct QueueLimit {
    /// Bytes queued at most (see [`Entry::queued_bytes`]); at least 1.
    pub bytes: u64,
    /// At the bound: wait or drop.
    pub overflow: Overflow,
}

impl Default for QueueLimit {
    fn default() -> Self {
        QueueLimit {
            bytes: DEFAULT_QUEUE_BYTES,
            overflow: Overflow::Hold,
        }
    }
}

impl Entry {
    /// What the entry takes in the queue [bytes]: the value and what it owns on the heap.
    pub fn queued_bytes(&self) -> u64 {
        let heap = match self {
            Entry::Raw { topic, bytes, .. } => topic.len() + bytes.len(),
            Entry::Missed { topic, .. } => topic.len(),
            Entry::AlignmentRow(_) => size_of::<AlignmentState>(),
            Entry::NavigationRow(_) => size_of::<NavSolution>(),
            Entry::Health(_) => size_of::<HealthStatus>(),
        };
        (size_of::<Entry>() + heap) as u64
    }

    /// The topic the entry is counted under when dropped.
    fn topic(&self) -> &str {
        match self {
            Entry::Raw { topic, .. } | Entry::Missed { topic, .. } => topic,
            Entry::AlignmentRow(_) => crate::channels::ALIGNMENT_TOPIC,
            Entry::NavigationRow(_) => crate::channels::SOLUTION_TOPIC,
            Entry::Health(_) => crate::channels::HEALTH_TOPIC,
        }
    }
}

/// What the queue counted, for the recording's figures.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct QueueCounts {
    /// Entries dropped at the bound (or after the writer ended), per topic.
    pub dropped: BTreeMap<String, u64>,
    /// Inputs that never reached the recorder, per topic ([`Entry::Missed`]).
    pub missed: BTreeMap<String, u64>,
    /// The most bytes queued at once.
    pub bytes_max: u64,
}

#[derive(Default)]
struct State {
    entries: VecDeque<(Entry, u64)>,
    bytes: u64,
    counts: QueueCounts,
    /// Live senders; the writer ends once there are none and the queue is empty.
    senders: usize,
    /// The writing thread has ended: nothing is taken any more.
    closed: bool,
    /// No sender waits any more (a run that failed).
    abandoned: bool,
    /// Why the writer stopped writing (it still takes entries, so no sender waits on it).
    failure: Option<String>,
}

/// The shared queue.
pub(crate) struct Queue {
    state: Mutex<State>,
    not_empty: Condvar,
    not_full: Condvar,
    limit: QueueLimit,
    failed: AtomicBool,
}

/// What the writer gets from [`Queue::next`].
pub(crate) enum Next {
    /// An entry to write.
    Entry(Entry),
    /// Nothing within the wait.
    Idle,
    /// Every sender is gone and the queue is empty.
    Done,
}

impl Queue {
    /// An empty queue with one sender (the sink's own).
    pub(crate) fn new(limit: QueueLimit) -> Arc<Queue> {
        Arc::new(Queue {
            state: Mutex::new(State {
                senders: 1,
                ..State::default()
            }),
            not_empty: Condvar::new(),
            not_full: Condvar::new(),
            limit: QueueLimit {
                bytes: limit.bytes.max(1),
                ..limit
            },
            failed: AtomicBool::new(false),
        })
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // A thread that panicked holding the lock left consistent counters (every update is a
        // single step): go on with them.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The bound.
    pub(crate) fn limit(&self) -> QueueLimit {
        self.limit
    }

    /// The next entry, waiting up to `wait` for one.
    pub(crate) fn next(&self, wait: Duration) -> Next {
        let mut st = self.lock();
        loop {
            if let Some((entry, size)) = st.entries.pop_front() {
                st.bytes -= size;
                drop(st);
                self.not_full.notify_all();
                return Next::Entry(entry);
            }
            if st.senders == 0 {
                return Next::Done;
            }
            let (guard, timeout) = self
                .not_empty
                .wait_timeout(st, wait)
                .unwrap_or_else(|p| p.into_inner());
            st = guard;
            if timeout.timed_out() && st.entries.is_empty() {
                return if st.senders == 0 {
                    Next::Done
                } else {
                    Next::Idle
                };
            }
        }
    }

    /// The writer stopped writing: `why`. It goes on taking entries (and dropping them).
    pub(crate) fn fail(&self, why: String) {
        let mut st = self.lock();
        st.failure.get_or_insert(why);
        self.failed.store(true, Ordering::Release);
    }

    /// No sender waits any more: a full queue drops and counts.
    pub(crate) fn abandon(&self) {
        self.lock().abandoned = true;
        self.not_full.notify_all();
    }

    /// The writing thread has ended.
    pub(crate) fn close(&self) {
        self.lock().closed = true;
        self.not_full.notify_all();
    }

    /// The counts so far.
    pub(crate) fn counts(&self) -> QueueCounts {
        self.lock().counts.clone()
    }

    /// Why the writer stopped writing, if it did.
    pub(crate) fn failure(&self) -> Option<String> {
        if !self.failed.load(Ordering::Acquire) {
            return None;
        }
        self.lock().failure.clone()
    }

    fn send(&self, entry: Entry) -> bool {
        let size = entry.queued_bytes();
        let mut st = self.lock();
        if let Entry::Missed { topic, count } = entry {
            // A count, not a message: it never waits and is never dropped.
            *st.counts.missed.entry(topic).or_default() += count;
            return true;
        }
        loop {
            let fits = st.entries.is_empty() || st.bytes + size <= self.limit.bytes;
            if fits && !st.closed {
                st.entries.push_back((entry, size));
                st.bytes += size;
                st.counts.bytes_max = st.counts.bytes_max.max(st.bytes);
                drop(st);
                self.not_empty.notify_one();
                return true;
            }
            let wait = !st.closed && !st.abandoned && self.limit.overflow == Overflow::Hold;
            if !wait {
                *st.counts
                    .dropped
                    .entry(entry.topic().to_string())
                    .or_default() += 1;
                return false;
            }
            st = self.not_full.wait(st).unwrap_or_else(|p| p.into_inner());
        }
    }
}

/// A sender of entries to the recording thread; clone it for another thread. The thread ends
/// once every sender is dropped and the queue is written.
pub struct EntrySender {
    queue: Arc<Queue>,
}

impl EntrySender {
    pub(crate) fn new(queue: Arc<Queue>) -> EntrySender {
        EntrySender { queue }
    }

    /// Queues `entry`: at once if it fits, else by the queue's [`Overflow`] (waiting for room,
    /// or dropping and counting it). Whether it was queued. [`Entry::Missed`] is counted at
    /// once.
    pub fn send(&self, entry: Entry) -> bool {
        self.queue.send(entry)
    }

    /// Why the recording stopped writing (a full disk, a write error), if it did; the message
    /// names the file and the error.
    pub fn failure(&self) -> Option<String> {
        self.queue.failure()
    }
}

impl Clone for EntrySender {
    fn clone(&self) -> Self {
        self.queue.lock().senders += 1;
        EntrySender {
            queue: self.queue.clone(),
        }
    }
}

impl Drop for EntrySender {
    fn drop(&mut self) {
        let mut st = self.queue.lock();
        st.senders = st.senders.saturating_sub(1);
        drop(st);
        self.queue.not_empty.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(n: usize) -> Entry {
        Entry::Raw {
            topic: "ins/v1/imu/raw".into(),
            t_ns: 0,
            bytes: vec![0; n],
        }
    }

    #[test]
    fn a_full_queue_drops_and_counts_by_topic() {
        let one = raw(100).queued_bytes();
        let q = Queue::new(QueueLimit {
            bytes: 2 * one,
            overflow: Overflow::Drop,
        });
        let tx = EntrySender::new(q.clone());
        assert!(tx.send(raw(100)) && tx.send(raw(100)));
        assert!(!tx.send(raw(100)));
        assert!(!tx.send(Entry::Health(Box::default())));
        // A count is never dropped.
        assert!(tx.send(Entry::Missed {
            topic: "ins/v1/imu/raw".into(),
            count: 3
        }));
        let c = q.counts();
        assert_eq!(c.dropped["ins/v1/imu/raw"], 1);
        assert_eq!(c.dropped[crate::channels::HEALTH_TOPIC], 1);
        assert_eq!(c.missed["ins/v1/imu/raw"], 3);
        assert_eq!(c.bytes_max, 2 * one);
        // Room again once the writer took one.
        assert!(matches!(q.next(Duration::ZERO), Next::Entry(_)));
        assert!(tx.send(raw(100)));
    }

    #[test]
    fn an_entry_larger_than_the_bound_passes_an_empty_queue() {
        let q = Queue::new(QueueLimit {
            bytes: 1,
            overflow: Overflow::Drop,
        });
        let tx = EntrySender::new(q.clone());
        assert!(tx.send(raw(1000)));
        assert!(!tx.send(raw(1)));
    }

    #[test]
    fn a_held_sender_waits_for_room_and_loses_nothing() {
        let q = Queue::new(QueueLimit {
            bytes: 1,
            overflow: Overflow::Hold,
        });
        let tx = EntrySender::new(q.clone());
        let producer = {
            let tx = tx.clone();
            std::thread::spawn(move || (0..200).all(|k| tx.send(raw(k))))
        };
        drop(tx);
        let mut sizes = Vec::new();
        loop {
            match q.next(Duration::from_secs(5)) {
                Next::Entry(Entry::Raw { bytes, .. }) => sizes.push(bytes.len()),
                Next::Entry(_) => unreachable!("only raw entries were sent"),
                Next::Idle => panic!("the producer stalled"),
                Next::Done => break,
            }
        }
        assert!(producer.join().unwrap());
        assert_eq!(sizes, (0..200).collect::<Vec<_>>());
        assert!(q.counts().dropped.is_empty());
    }

    #[test]
    fn a_held_sender_stops_waiting_when_the_writer_is_gone_or_the_run_failed() {
        for end in [Queue::close as fn(&Queue), Queue::abandon] {
            let q = Queue::new(QueueLimit {
                bytes: 1,
                overflow: Overflow::Hold,
            });
            let tx = EntrySender::new(q.clone());
            assert!(tx.send(raw(10)));
            let blocked = {
                let tx = tx.clone();
                std::thread::spawn(move || tx.send(raw(10)))
            };
            // Whether or not it is waiting yet, it returns once the queue is closed.
            end(&q);
            assert!(!blocked.join().unwrap());
            assert_eq!(q.counts().dropped["ins/v1/imu/raw"], 1);
        }
    }
}
