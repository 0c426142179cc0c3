//! The checkpoint / command protocol of the alignment stage (README "Modes" and "Alignment
//! checkpoints"), as a plain state machine without IPC.
//!
//! - Nothing is processed before the first command. Samples before the command's `imu_seq`
//!   (the first sample it applies to) are skipped.
//! - Checkpoints fall on sample time: with t₀ the sensor time of the first processed sample,
//!   the first sample with t − t₀ ≥ k·`checkpoint` is checkpoint k (k = 1, 2, …; after a gap
//!   the next k is the first multiple beyond that sample). Integer nanoseconds, so the spacing
//!   never drifts.
//! - After a checkpoint on sample `s` nothing is processed until a command for `s + 1` arrives;
//!   commands for earlier samples are stale and ignored.
//! - A command for a later sample than any answer awaited now is kept (deferred) and applied
//!   when the checkpoint it answers is reached. The supervisor answers only reported
//!   checkpoints, so this happens only to a stage restored from a checkpoint: the mode in force
//!   it finds may answer a checkpoint its predecessor reported after that checkpoint, which the
//!   restored stage reaches again (README "Recovery").
//! - A `Navigate`, `Idle` or `Fault` command ends the alignment: everything after is skipped.
//!
//! ```
//! use ins_alignment::Phase;
//! use ins_alignment::sequencer::{CommandOutcome, Directive, SampleAction, Sequencer};
//!
//! let mut seq = Sequencer::new(1.0).unwrap();
//! assert!(!seq.can_process());
//! let first = seq.on_command(0, Directive::Phase(Phase::CoarseLeveling));
//! assert_eq!(first, CommandOutcome::Start { phase: Phase::CoarseLeveling, first_seq: 0 });
//! // 100 Hz: samples end at 0.01, 0.02, … s; sample 100 (t = 1.01 s) is the first checkpoint.
//! for k in 0..100u64 {
//!     assert_eq!(seq.on_sample(k, (k as i64 + 1) * 10_000_000), SampleAction::Process);
//! }
//! assert_eq!(seq.on_sample(100, 1_010_000_000), SampleAction::Checkpoint);
//! assert!(!seq.can_process());
//! assert_eq!(seq.on_command(101, Directive::Phase(Phase::CoarseLeveling)), CommandOutcome::Continue);
//! assert!(seq.can_process());
//! ```

use crate::Phase;

/// What a mode command asks of the alignment.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Directive {
    /// Run (or continue) this alignment phase.
    Phase(Phase),
    /// The alignment is over (`Navigate`, `Idle`, `Fault`): process nothing more.
    Finish,
}

/// Where the protocol stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum SequencerState {
    /// No command yet: samples are held.
    AwaitingFirstCommand,
    /// Processing samples until the next checkpoint.
    Running,
    /// A checkpoint was reported; samples are held until a command for `imu_seq` arrives.
    AwaitingAnswer {
        /// The `header.imu_seq` the answer must carry (checkpoint sample + 1).
        imu_seq: u64,
    },
    /// The alignment ended by command: samples are skipped until the end of the stream.
    Done,
}

/// What the stage does with a command.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CommandOutcome {
    /// First command: start processing at `first_seq` in `phase`.
    Start {
        /// The commanded phase.
        phase: Phase,
        /// First sample to process (earlier ones are skipped).
        first_seq: u64,
    },
    /// The answer names the current phase: go on.
    Continue,
    /// The answer names another phase: switch (the aligner decides whether it can).
    Switch(Phase),
    /// The alignment is over.
    Finish,
    /// A command for a later checkpoint than the one awaited (or for a checkpoint not yet
    /// reached): kept, and applied when that checkpoint is reached.
    Deferred {
        /// The `imu_seq` the command carried.
        got: u64,
        /// The `imu_seq` an answer would need now (`None`: no answer is awaited).
        awaited: Option<u64>,
    },
    /// Not the awaited answer (stale `imu_seq`, or after the end): ignored.
    Ignored {
        /// The `imu_seq` the command carried.
        got: u64,
        /// The `imu_seq` an answer would need now (`None`: no answer is awaited).
        expected: Option<u64>,
    },
}

/// What the stage does with a sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SampleAction {
    /// Feed it to the aligner and report.
    Process,
    /// Feed it, report with `ALIGN_CHECKPOINT` and wait for the answer.
    Checkpoint,
    /// Do not feed it (before the first commanded sample, or the alignment is over).
    Skip,
    /// Not ready: keep it (only when [`Sequencer::can_process`] is false; callers should ask
    /// that first and keep the sample buffered).
    Hold,
}

/// A checkpoint interval that is not a positive number of seconds.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("checkpoint interval {0} s is not a positive number (at least 1 µs)")]
pub struct BadInterval(pub f64);

/// Deferred commands kept at most (the farthest ones are dropped beyond).
const MAX_DEFERRED: usize = 8;

/// The protocol state machine (see the module docs).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Sequencer {
    interval_ns: i64,
    first_seq: u64,
    origin_ns: Option<i64>,
    next_k: i64,
    phase: Phase,
    state: SequencerState,
    /// The last sample taken (skipped or processed).
    last_seq: Option<u64>,
    /// Commands for later checkpoints, by increasing `imu_seq`.
    deferred: Vec<(u64, Directive)>,
}

impl Sequencer {
    /// A sequencer with checkpoints every `checkpoint_s` seconds of sample time.
    pub fn new(checkpoint_s: f64) -> Result<Self, BadInterval> {
        if !(1e-6..1e9).contains(&checkpoint_s) {
            return Err(BadInterval(checkpoint_s));
        }
        Ok(Self {
            interval_ns: (checkpoint_s * 1e9).round() as i64,
            first_seq: 0,
            origin_ns: None,
            next_k: 1,
            phase: Phase::CoarseLeveling,
            state: SequencerState::AwaitingFirstCommand,
            last_seq: None,
            deferred: Vec::new(),
        })
    }

    /// Current state.
    pub fn state(&self) -> SequencerState {
        self.state
    }

    /// The phase last commanded (coarse leveling before any command).
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Whether the next buffered sample may be taken now (running, or done: then it is
    /// skipped). False while a command is awaited.
    pub fn can_process(&self) -> bool {
        matches!(self.state, SequencerState::Running | SequencerState::Done)
    }

    /// Whether the alignment has ended by command.
    pub fn is_done(&self) -> bool {
        self.state == SequencerState::Done
    }

    /// The checkpoint interval (ns).
    pub fn interval_ns(&self) -> i64 {
        self.interval_ns
    }

    /// The deferred commands (`imu_seq`, directive), by increasing `imu_seq`.
    pub fn deferred(&self) -> &[(u64, Directive)] {
        &self.deferred
    }

    /// Sensor time of the next checkpoint [ns] (`None` before the first processed sample).
    pub fn next_checkpoint_ns(&self) -> Option<i64> {
        self.origin_ns.map(|o| o + self.next_k * self.interval_ns)
    }

    /// A command whose `header.imu_seq` is `imu_seq` arrived.
    pub fn on_command(&mut self, imu_seq: u64, directive: Directive) -> CommandOutcome {
        match self.state {
            SequencerState::AwaitingFirstCommand => match directive {
                Directive::Phase(phase) => {
                    self.first_seq = imu_seq;
                    self.phase = phase;
                    self.state = SequencerState::Running;
                    CommandOutcome::Start {
                        phase,
                        first_seq: imu_seq,
                    }
                }
                Directive::Finish => {
                    self.state = SequencerState::Done;
                    CommandOutcome::Finish
                }
            },
            SequencerState::AwaitingAnswer { imu_seq: expected } if expected == imu_seq => {
                self.deferred.retain(|(s, _)| *s > expected);
                match directive {
                    Directive::Phase(p) if p == self.phase => {
                        self.state = SequencerState::Running;
                        CommandOutcome::Continue
                    }
                    Directive::Phase(p) => {
                        self.phase = p;
                        self.state = SequencerState::Running;
                        CommandOutcome::Switch(p)
                    }
                    Directive::Finish => {
                        self.state = SequencerState::Done;
                        self.deferred.clear();
                        CommandOutcome::Finish
                    }
                }
            }
            SequencerState::AwaitingAnswer { imu_seq: expected } if imu_seq > expected => {
                self.defer(imu_seq, directive);
                CommandOutcome::Deferred {
                    got: imu_seq,
                    awaited: Some(expected),
                }
            }
            SequencerState::AwaitingAnswer { imu_seq: expected } => CommandOutcome::Ignored {
                got: imu_seq,
                expected: Some(expected),
            },
            // The next checkpoint is at the next sample at the earliest, its answer one later.
            SequencerState::Running if imu_seq > self.next_seq() => {
                self.defer(imu_seq, directive);
                CommandOutcome::Deferred {
                    got: imu_seq,
                    awaited: None,
                }
            }
            SequencerState::Running | SequencerState::Done => CommandOutcome::Ignored {
                got: imu_seq,
                expected: None,
            },
        }
    }

    /// The first sample not taken yet (while running).
    fn next_seq(&self) -> u64 {
        self.last_seq
            .map_or(self.first_seq, |l| (l + 1).max(self.first_seq))
    }

    fn defer(&mut self, imu_seq: u64, directive: Directive) {
        // A later command for the same sample replaces an earlier one.
        match self.deferred.binary_search_by_key(&imu_seq, |(s, _)| *s) {
            Ok(i) => self.deferred[i].1 = directive,
            Err(i) => self.deferred.insert(i, (imu_seq, directive)),
        }
        self.deferred.truncate(MAX_DEFERRED);
    }

    /// After a checkpoint: the deferred command that answers it, if one arrived before it
    /// was reached (drops the deferred commands it makes stale). Apply it with
    /// [`Sequencer::on_command`].
    pub fn take_due(&mut self) -> Option<(u64, Directive)> {
        let SequencerState::AwaitingAnswer { imu_seq: expected } = self.state else {
            return None;
        };
        self.deferred.retain(|(s, _)| *s >= expected);
        match self.deferred.first() {
            Some(&(s, d)) if s == expected => {
                self.deferred.remove(0);
                Some((s, d))
            }
            _ => None,
        }
    }

    /// Lets the phase follow the aligner when a commanded switch was refused, so the next
    /// answer naming the aligner's phase counts as "continue".
    pub fn set_phase(&mut self, phase: Phase) {
        self.phase = phase;
    }

    /// A (valid) sample `imu_seq` ending at `sensor_time_ns` is taken from the buffer.
    pub fn on_sample(&mut self, imu_seq: u64, sensor_time_ns: i64) -> SampleAction {
        match self.state {
            SequencerState::AwaitingFirstCommand | SequencerState::AwaitingAnswer { .. } => {
                SampleAction::Hold
            }
            SequencerState::Done => SampleAction::Skip,
            SequencerState::Running if imu_seq < self.first_seq => {
                self.last_seq = Some(imu_seq);
                SampleAction::Skip
            }
            SequencerState::Running => {
                self.last_seq = Some(imu_seq);
                let origin = *self.origin_ns.get_or_insert(sensor_time_ns);
                let since = sensor_time_ns - origin;
                if since >= self.next_k * self.interval_ns {
                    self.next_k = since / self.interval_ns + 1;
                    self.state = SequencerState::AwaitingAnswer {
                        imu_seq: imu_seq + 1,
                    };
                    SampleAction::Checkpoint
                } else {
                    SampleAction::Process
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const COARSE: Directive = Directive::Phase(Phase::CoarseLeveling);

    /// Runs `n` samples at `rate_hz` (times k/rate, k from 1), answering every checkpoint with
    /// "continue"; returns the indices of the checkpoint samples.
    fn checkpoints(rate_hz: u64, n: u64, interval_s: f64) -> Vec<u64> {
        let mut s = Sequencer::new(interval_s).unwrap();
        s.on_command(0, COARSE);
        let dt_ns = 1_000_000_000 / rate_hz as i64;
        let mut out = Vec::new();
        for k in 0..n {
            match s.on_sample(k, (k as i64 + 1) * dt_ns) {
                SampleAction::Checkpoint => {
                    out.push(k);
                    assert_eq!(s.state(), SequencerState::AwaitingAnswer { imu_seq: k + 1 });
                    assert_eq!(s.on_command(k + 1, COARSE), CommandOutcome::Continue);
                }
                SampleAction::Process => {}
                other => panic!("sample {k}: {other:?}"),
            }
        }
        out
    }

    #[test]
    fn checkpoints_fall_every_interval_of_sample_time() {
        // Sample k ends at (k+1)/rate; the first sample (t0) is sample 0, so checkpoint j is
        // the sample with (k+1)/rate − 1/rate = j·interval, i.e. k = j·interval·rate.
        let c100 = checkpoints(100, 1001, 1.0);
        assert_eq!(c100, (1..=10).map(|j| j * 100).collect::<Vec<_>>());
        let c200 = checkpoints(200, 2001, 1.0);
        assert_eq!(c200, (1..=10).map(|j| j * 200).collect::<Vec<_>>());
        let c200h = checkpoints(200, 1001, 0.5);
        assert_eq!(c200h, (1..=10).map(|j| j * 100).collect::<Vec<_>>());
    }

    #[test]
    fn a_gap_moves_to_the_next_multiple() {
        let mut s = Sequencer::new(1.0).unwrap();
        s.on_command(0, COARSE);
        let ms = 1_000_000;
        assert_eq!(s.on_sample(0, 10 * ms), SampleAction::Process);
        // A 3.5 s gap: this sample is checkpoint 3; the next one is due at t0 + 4 s.
        assert_eq!(s.on_sample(1, 3_510 * ms), SampleAction::Checkpoint);
        assert_eq!(s.on_command(2, COARSE), CommandOutcome::Continue);
        assert_eq!(s.next_checkpoint_ns(), Some(4_010 * ms));
        assert_eq!(s.on_sample(2, 4_000 * ms), SampleAction::Process);
        assert_eq!(s.on_sample(3, 4_010 * ms), SampleAction::Checkpoint);
    }

    #[test]
    fn nothing_is_processed_before_the_first_command_or_before_its_sample() {
        let mut s = Sequencer::new(1.0).unwrap();
        assert!(!s.can_process());
        assert_eq!(s.on_sample(0, 10), SampleAction::Hold);
        assert_eq!(
            s.on_command(5, Directive::Phase(Phase::CoarseLeveling)),
            CommandOutcome::Start {
                phase: Phase::CoarseLeveling,
                first_seq: 5
            }
        );
        assert!(s.can_process());
        assert_eq!(s.on_sample(3, 40), SampleAction::Skip);
        assert_eq!(s.on_sample(5, 60), SampleAction::Process);
        // The origin is the first processed sample, not the first one seen.
        assert_eq!(s.next_checkpoint_ns(), Some(60 + 1_000_000_000));
    }

    #[test]
    fn the_answer_must_be_for_the_next_sample() {
        let mut s = Sequencer::new(1.0).unwrap();
        s.on_command(0, COARSE);
        let ms = 1_000_000;
        for k in 0..100u64 {
            assert_eq!(
                s.on_sample(k, (k as i64 + 1) * 10 * ms),
                SampleAction::Process
            );
        }
        assert_eq!(s.on_sample(100, 1_010 * ms), SampleAction::Checkpoint);
        assert!(!s.can_process());
        assert_eq!(s.on_sample(101, 1_020 * ms), SampleAction::Hold);
        // A stale command (the one in force before, or for the checkpoint sample itself) is
        // ignored; the wait goes on.
        for stale in [0, 100] {
            assert_eq!(
                s.on_command(stale, Directive::Phase(Phase::FineLeveling)),
                CommandOutcome::Ignored {
                    got: stale,
                    expected: Some(101)
                }
            );
            assert!(!s.can_process());
        }
        // One for a later sample is kept for later, the wait goes on.
        assert_eq!(
            s.on_command(102, Directive::Phase(Phase::FineLeveling)),
            CommandOutcome::Deferred {
                got: 102,
                awaited: Some(101)
            }
        );
        assert!(!s.can_process());
        assert_eq!(s.phase(), Phase::CoarseLeveling);
        assert_eq!(
            s.on_command(101, Directive::Phase(Phase::FineLeveling)),
            CommandOutcome::Switch(Phase::FineLeveling)
        );
        assert_eq!(s.phase(), Phase::FineLeveling);
        assert!(s.can_process());
        // A command while running for a sample already taken is ignored; one for a later
        // sample is deferred, and dropped when the next checkpoint does not match it.
        assert_eq!(s.on_sample(101, 1_020 * ms), SampleAction::Process);
        assert_eq!(
            s.on_command(101, Directive::Phase(Phase::FineLeveling)),
            CommandOutcome::Ignored {
                got: 101,
                expected: None
            }
        );
        assert!(matches!(
            s.on_command(150, Directive::Phase(Phase::Gyrocompassing)),
            CommandOutcome::Deferred {
                got: 150,
                awaited: None
            }
        ));
        assert_eq!(s.phase(), Phase::FineLeveling);
        for k in 102..200u64 {
            assert_eq!(
                s.on_sample(k, (k as i64 + 1) * 10 * ms),
                SampleAction::Process
            );
        }
        assert_eq!(s.on_sample(200, 2_010 * ms), SampleAction::Checkpoint);
        assert_eq!(s.take_due(), None);
        assert!(s.deferred().is_empty(), "{:?}", s.deferred());
        assert!(!s.can_process());
    }

    #[test]
    fn a_deferred_answer_is_applied_at_its_checkpoint() {
        let mut s = Sequencer::new(1.0).unwrap();
        s.on_command(0, COARSE);
        let ms = 1_000_000;
        let fine = Directive::Phase(Phase::FineLeveling);
        // Answers for checkpoints 1 (sample 100) and 2 (sample 200) arrive early.
        assert!(matches!(
            s.on_command(201, fine),
            CommandOutcome::Deferred { .. }
        ));
        assert!(matches!(
            s.on_command(101, COARSE),
            CommandOutcome::Deferred { .. }
        ));
        assert_eq!(s.deferred(), &[(101, COARSE), (201, fine)]);
        for k in 0..100u64 {
            assert_eq!(s.take_due(), None);
            s.on_sample(k, (k as i64 + 1) * 10 * ms);
        }
        assert_eq!(s.on_sample(100, 1_010 * ms), SampleAction::Checkpoint);
        assert_eq!(s.take_due(), Some((101, COARSE)));
        assert_eq!(s.on_command(101, COARSE), CommandOutcome::Continue);
        for k in 101..200u64 {
            assert_eq!(
                s.on_sample(k, (k as i64 + 1) * 10 * ms),
                SampleAction::Process
            );
        }
        assert_eq!(s.on_sample(200, 2_010 * ms), SampleAction::Checkpoint);
        let (seq, d) = s.take_due().unwrap();
        assert_eq!(
            s.on_command(seq, d),
            CommandOutcome::Switch(Phase::FineLeveling)
        );
        assert!(s.deferred().is_empty());
        // At most MAX_DEFERRED are kept: the nearest ones.
        for j in (1..=20u64).rev() {
            s.on_command(1000 * j + 1, fine);
        }
        let kept: Vec<u64> = s.deferred().iter().map(|(q, _)| *q).collect();
        assert_eq!(kept, (1..=8).map(|j| 1000 * j + 1).collect::<Vec<_>>());
    }

    #[test]
    fn finish_ends_the_alignment() {
        let mut s = Sequencer::new(1.0).unwrap();
        s.on_command(0, COARSE);
        let ms = 1_000_000;
        for k in 0..100u64 {
            s.on_sample(k, (k as i64 + 1) * 10 * ms);
        }
        assert_eq!(s.on_sample(100, 1_010 * ms), SampleAction::Checkpoint);
        assert_eq!(s.on_command(101, Directive::Finish), CommandOutcome::Finish);
        assert!(s.is_done() && s.can_process());
        assert_eq!(s.on_sample(101, 1_020 * ms), SampleAction::Skip);
        assert_eq!(s.on_sample(300, 3_010 * ms), SampleAction::Skip);
        assert!(matches!(
            s.on_command(301, COARSE),
            CommandOutcome::Ignored { .. }
        ));
        // A first command that already says "navigate" ends it at once.
        let mut s = Sequencer::new(1.0).unwrap();
        assert_eq!(s.on_command(0, Directive::Finish), CommandOutcome::Finish);
        assert_eq!(s.on_sample(0, 10), SampleAction::Skip);
    }

    #[test]
    fn bad_intervals_are_refused() {
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(Sequencer::new(bad).is_err(), "{bad}");
        }
    }
}
