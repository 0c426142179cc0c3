//! The alignment stage's logic without IPC: the aligner, the checkpoint / command protocol
//! ([`Sequencer`]) and the wire reports, as one value that is the stage's whole state between
//! two input samples. The process ([`crate::process`]) feeds it the samples and commands it
//! receives, publishes what it returns and checkpoints it; tests drive it the same way without
//! shared memory.
//!
//! Recovery (README "Recovery"). After taking an input sample flagged [`HEADER_CUT`] the stage
//! checkpoints this value (serde, bincode in the runtime: every `f64` bit-exact). Held samples
//! (the process's ring buffer) are not part of it: they come again from upstream. A restored value computes exactly what the original
//! would have from the samples after the cut, so the reports are identical bit for bit.
//!
//! The report of a cut sample is published *after* its checkpoint, and the checkpoint carries
//! it ([`AlignmentLogic::take_unpublished`]); a successor publishes it first (a duplicate its
//! consumers drop if the predecessor had sent it). A checkpoint report is a request to the
//! supervisor, so every answer the supervisor gives is to a report made after the latest
//! checkpoint: with the cut interval at most the checkpoint interval there is at most one, and
//! the mode in force (history of one) that a successor finds is that answer, or an older one
//! (the answer then comes live). A command for a checkpoint not yet reached is kept until it is
//! (see [`Sequencer`]).

use ins_imu::ImuRecord;
use ins_messages::{
    ALIGN_CHECKPOINT, ALIGN_CONVERGED, ALIGN_DEGRADED, ALIGN_MOTION_DETECTED, ALIGN_REFUSED,
    AlignmentState, CorrectedImu, HEADER_CUT, HEADER_END_OF_STREAM, HEADER_STREAM_ERROR, Header,
    IMU_INVALID, Mode,
};
use serde::{Deserialize, Serialize};

use crate::sequencer::{CommandOutcome, Directive, SampleAction, Sequencer};
use crate::{AlignmentReport, AnyAligner, FineAligner, HeadingLimitation, Phase, PhaseError};

/// Version of the stage state in the alignment's checkpoints (`Stage::checkpoint` format).
pub const STATE_FORMAT: u32 = 1;

/// The wire phase of an alignment phase.
pub fn phase_mode(phase: Phase) -> Mode {
    match phase {
        Phase::CoarseLeveling => Mode::CoarseLeveling,
        Phase::FineLeveling => Mode::FineLeveling,
        Phase::Gyrocompassing => Mode::Gyrocompassing,
        Phase::GnssHeading => Mode::GnssHeading,
    }
}

/// What a wire mode asks of the alignment; `None` for a value this version does not know.
pub fn mode_directive(mode: u32) -> Option<Directive> {
    Some(match Mode::from_wire(mode)? {
        Mode::CoarseLeveling => Directive::Phase(Phase::CoarseLeveling),
        Mode::FineLeveling => Directive::Phase(Phase::FineLeveling),
        Mode::Gyrocompassing => Directive::Phase(Phase::Gyrocompassing),
        Mode::GnssHeading => Directive::Phase(Phase::GnssHeading),
        Mode::Navigate | Mode::Idle | Mode::Fault => Directive::Finish,
    })
}

/// The wire report of `report` for the input sample `header`, with extra `ALIGN_*` flags.
/// `reason` is the motion reason's code if motion was detected, else the heading
/// limitation's code, else 0.
pub fn alignment_state(report: &AlignmentReport, header: Header, extra: u32) -> AlignmentState {
    let mut flags = extra;
    if report.nav.is_some() {
        flags |= ins_messages::ALIGN_HAS_STATE;
    }
    if report.converged {
        flags |= ALIGN_CONVERGED;
    }
    if report.motion.is_some() {
        flags |= ALIGN_MOTION_DETECTED;
    }
    match report.heading_limitation {
        Some(HeadingLimitation::HighLatitude(_)) => flags |= ALIGN_DEGRADED,
        Some(HeadingLimitation::NearPole(_)) => flags |= ALIGN_REFUSED,
        None => {}
    }
    let reason = report
        .motion
        .map(|m| m.code())
        .or(report.heading_limitation.map(|l| l.code()))
        .unwrap_or(0);
    let q = report.attitude;
    AlignmentState {
        header,
        phase: phase_mode(report.phase) as u32,
        flags,
        q_bn: [q.w, q.i, q.j, q.k],
        euler: [report.euler.roll, report.euler.pitch, report.euler.heading],
        sigma: report.sigma,
        residual_accel: report.residual_accel,
        heading_rate: report.heading_rate,
        time_in_phase: report.time_in_phase,
        reason,
        reserved: 0,
        position: report.nav.map_or([0.0; 3], |n| n.position),
        vel_enu: report.nav.map_or([0.0; 3], |n| n.vel_enu),
        sensor_bias: report.sensor_bias,
        sigma_position: report.nav.map_or([0.0; 3], |n| n.sigma_position),
        sigma_velocity: report.nav.map_or([0.0; 3], |n| n.sigma_velocity),
        sigma_sensor: report.nav.map_or([0.0; 2], |n| n.sigma_sensor),
        rest: report.nav.map_or([0.0; 6], |n| n.rest),
    }
}

/// A corrected sample as the aligner's input; `None` if it must not be used (flagged invalid,
/// or a non-finite or non-positive interval or increment).
pub fn usable_record(s: &CorrectedImu) -> Option<ImuRecord> {
    let finite = s.dtheta.iter().chain(&s.dv).all(|x| x.is_finite());
    if s.status & IMU_INVALID != 0 || !finite || !(s.dt.is_finite() && s.dt > 0.0) {
        return None;
    }
    Some(ImuRecord {
        seq: s.header.imu_seq,
        t_ns: s.header.sensor_time_ns,
        dt: s.dt,
        dtheta: s.dtheta,
        dv: s.dv,
        status: u64::from(s.status),
    })
}

/// The trace fields of an input sample's header, which a derived sample copies (the runtime
/// fills in the rest when it publishes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
struct Trace {
    imu_seq: u64,
    sensor_time_ns: i64,
    origin_mono_ns: u64,
    flags: u32,
}

impl Trace {
    fn of(h: &Header) -> Trace {
        Trace {
            imu_seq: h.imu_seq,
            sensor_time_ns: h.sensor_time_ns,
            origin_mono_ns: h.origin_mono_ns,
            flags: h.flags,
        }
    }

    fn header(&self) -> Header {
        Header {
            imu_seq: self.imu_seq,
            sensor_time_ns: self.sensor_time_ns,
            origin_mono_ns: self.origin_mono_ns,
            flags: self.flags,
            ..Header::default()
        }
    }
}

/// The report of the cut sample just taken, published after its checkpoint.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
struct Unpublished {
    report: AlignmentReport,
    trace: Trace,
    extra: u32,
}

/// What the stage does with a command (for its log and error count).
#[derive(Clone, Debug, PartialEq)]
pub enum CommandEvent {
    /// A mode this version does not know: ignored (an error).
    UnknownMode(u32),
    /// The first command: processing starts at `first_seq`. A `commanded` phase past coarse
    /// leveling cannot be followed by a stage without state: it starts at coarse leveling.
    Started {
        /// The commanded phase.
        commanded: Phase,
        /// First sample processed.
        first_seq: u64,
    },
    /// The answer names the current phase.
    Continued,
    /// The phase was switched.
    Switched(Phase),
    /// The aligner refused the commanded phase (an error): it stays in `stays`.
    Refused {
        /// The aligner's answer.
        error: PhaseError,
        /// The phase it keeps.
        stays: Phase,
    },
    /// The alignment is over; the rest of the input is drained.
    Finished,
    /// For a checkpoint not yet reached: kept until it is.
    Deferred {
        /// The answer awaited now, if any.
        awaited: Option<u64>,
    },
    /// Stale: ignored.
    Ignored {
        /// The answer awaited now, if any.
        expected: Option<u64>,
    },
}

/// What became of an input sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Taken {
    /// Not taken: an answer is awaited (or no command came yet). Keep it.
    Hold,
    /// Stepped: publish this report.
    Report(AlignmentState),
    /// Not for the aligner (before the first commanded sample, or the alignment is over).
    Skipped,
    /// Unusable (flagged invalid, non-finite): not reflected in the output. `first` for the
    /// first one (to log it).
    Excluded {
        /// The first unusable sample.
        first: bool,
    },
    /// The end of the stream: publish this final report and stop.
    End(AlignmentState),
}

/// The outcome of [`AlignmentLogic::take`].
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    /// What became of the sample.
    pub taken: Taken,
    /// The sample was a cut ([`HEADER_CUT`]) and is taken: checkpoint the logic now, before
    /// publishing the report.
    pub checkpoint: bool,
    /// A deferred answer that the sample's checkpoint made due and that was applied:
    /// (`imu_seq`, what it did).
    pub answer: Option<(u64, CommandEvent)>,
}

impl Outcome {
    fn of(taken: Taken) -> Outcome {
        Outcome {
            taken,
            checkpoint: false,
            answer: None,
        }
    }
}

/// A restored state that does not belong to this stage's configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("the checkpoint does not match this stage's options: {0}")]
pub struct Mismatch(pub String);

/// The stage's logic and whole state (see the module docs).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct AlignmentLogic {
    aligner: AnyAligner,
    seq: Sequencer,
    /// The report of the last stepped sample (the end-of-stream report repeats it).
    last: Option<AlignmentReport>,
    unpublished: Option<Unpublished>,
    /// Unusable samples so far.
    invalid: u64,
    /// Samples the process dropped from its full ring buffer so far.
    overflowed: u64,
    /// Stale commands so far.
    ignored_commands: u64,
    /// `stream_seq` of the last GNSS fix handed to the aligner (a successor's GNSS input
    /// resumes after it: the fixes held but not handed over come again from the history).
    gnss_consumed: Option<u64>,
    /// The GNSS stream ended (and its end was taken).
    gnss_ended: bool,
}

impl AlignmentLogic {
    /// A fresh stage: nothing processed before the first command.
    pub fn new(aligner: AnyAligner, seq: Sequencer) -> Self {
        AlignmentLogic {
            aligner,
            seq,
            last: None,
            unpublished: None,
            invalid: 0,
            overflowed: 0,
            ignored_commands: 0,
            gnss_consumed: None,
            gnss_ended: false,
        }
    }

    /// Hands a GNSS fix (or the end of their stream) to the aligner.
    pub fn on_fix(&mut self, fix: &ins_messages::GnssFix) {
        self.gnss_consumed = Some(fix.header.stream_seq);
        if fix.header.is_end_of_stream() {
            self.gnss_ended = true;
            return;
        }
        if fix.flags & ins_messages::GNSS_MARK != 0 {
            return;
        }
        let has = |flag: u32| fix.flags & flag != 0;
        let quality = match fix.quality {
            ins_messages::GNSS_QUALITY_FIXED => ins_aiding::GnssQuality::Fixed,
            ins_messages::GNSS_QUALITY_FLOAT => ins_aiding::GnssQuality::Float,
            ins_messages::GNSS_QUALITY_DGPS => ins_aiding::GnssQuality::Dgps,
            _ => ins_aiding::GnssQuality::Single,
        };
        self.aligner.on_fix(crate::HeadingFix {
            t_ns: fix.header.sensor_time_ns,
            position: [fix.lat, fix.lon, fix.height],
            sigma_enu: if has(ins_messages::GNSS_HAS_SIGMA) {
                fix.sigma_enu
            } else {
                [10.0; 3]
            },
            vel_enu: has(ins_messages::GNSS_HAS_VELOCITY).then_some(fix.vel_enu),
            sigma_vel_enu: if has(ins_messages::GNSS_HAS_VELOCITY_SIGMA) {
                fix.sigma_vel_enu
            } else {
                [0.1; 3]
            },
            quality,
        });
    }

    /// Where a successor's GNSS input resumes (`stream_seq` of the last fix handed over).
    pub fn gnss_consumed(&self) -> Option<u64> {
        self.gnss_consumed
    }

    /// Whether the GNSS stream's end was taken.
    pub fn gnss_ended(&self) -> bool {
        self.gnss_ended
    }

    /// The aligner.
    pub fn aligner(&self) -> &AnyAligner {
        &self.aligner
    }

    /// The protocol state.
    pub fn sequencer(&self) -> &Sequencer {
        &self.seq
    }

    /// The report of the last stepped sample.
    pub fn last(&self) -> Option<&AlignmentReport> {
        self.last.as_ref()
    }

    /// Unusable samples so far.
    pub fn invalid(&self) -> u64 {
        self.invalid
    }

    /// Samples dropped from the process's full ring buffer so far.
    pub fn overflowed(&self) -> u64 {
        self.overflowed
    }

    /// Stale commands so far.
    pub fn ignored_commands(&self) -> u64 {
        self.ignored_commands
    }

    /// Counts a sample the process dropped from its full buffer; true for the first.
    pub fn note_overflow(&mut self) -> bool {
        self.overflowed += 1;
        self.overflowed == 1
    }

    /// Whether the next sample may be taken now (false while a command is awaited).
    pub fn can_take(&self) -> bool {
        self.seq.can_process()
    }

    /// Checks that a restored state belongs to a stage started with the options `fresh` was
    /// made from (aligner, site, configuration, checkpoint interval).
    pub fn check_resumes(&self, fresh: &AlignmentLogic) -> Result<(), Mismatch> {
        let (a, b) = (&self.aligner, &fresh.aligner);
        if a.name() != b.name() {
            return Err(Mismatch(format!(
                "it holds the `{}` aligner, this stage runs `{}`",
                a.name(),
                b.name()
            )));
        }
        if a.site() != b.site() {
            return Err(Mismatch(format!(
                "it was made at the site {:?}, this stage aligns at {:?}",
                a.site(),
                b.site()
            )));
        }
        if a.config() != b.config() {
            return Err(Mismatch(
                "it was made with another aligner configuration (--grade)".into(),
            ));
        }
        if self.seq.interval_ns() != fresh.seq.interval_ns() {
            return Err(Mismatch(format!(
                "it was made with checkpoints every {} ns, this stage has {} ns",
                self.seq.interval_ns(),
                fresh.seq.interval_ns()
            )));
        }
        Ok(())
    }

    /// A mode command whose `header.imu_seq` is `imu_seq` and mode `mode` arrived.
    pub fn command(&mut self, imu_seq: u64, mode: u32) -> CommandEvent {
        match mode_directive(mode) {
            Some(d) => self.apply(imu_seq, d),
            None => CommandEvent::UnknownMode(mode),
        }
    }

    fn apply(&mut self, imu_seq: u64, directive: Directive) -> CommandEvent {
        match self.seq.on_command(imu_seq, directive) {
            CommandOutcome::Start { phase, first_seq } => {
                if phase != Phase::CoarseLeveling {
                    self.seq.set_phase(self.aligner.phase());
                }
                CommandEvent::Started {
                    commanded: phase,
                    first_seq,
                }
            }
            CommandOutcome::Continue => CommandEvent::Continued,
            CommandOutcome::Switch(phase) => match self.aligner.command_phase(phase) {
                Ok(()) => CommandEvent::Switched(phase),
                Err(error) => {
                    let stays = self.aligner.phase();
                    self.seq.set_phase(stays);
                    CommandEvent::Refused { error, stays }
                }
            },
            CommandOutcome::Finish => CommandEvent::Finished,
            CommandOutcome::Deferred { awaited, .. } => CommandEvent::Deferred { awaited },
            CommandOutcome::Ignored { expected, .. } => {
                self.ignored_commands += 1;
                CommandEvent::Ignored { expected }
            }
        }
    }

    /// Takes the next input sample (in `imu_seq` order, the end of the stream included).
    pub fn take(&mut self, s: &CorrectedImu) -> Outcome {
        self.unpublished = None;
        if !self.seq.can_process() {
            return Outcome::of(Taken::Hold);
        }
        if s.header.is_end_of_stream() {
            return Outcome::of(Taken::End(self.end_of_stream(&s.header)));
        }
        let mut out = Outcome {
            taken: Taken::Skipped,
            checkpoint: s.header.flags & HEADER_CUT != 0,
            answer: None,
        };
        if self.seq.is_done() {
            return out;
        }
        let Some(record) = usable_record(s) else {
            self.invalid += 1;
            out.taken = Taken::Excluded {
                first: self.invalid == 1,
            };
            return out;
        };
        let extra = match self
            .seq
            .on_sample(s.header.imu_seq, s.header.sensor_time_ns)
        {
            SampleAction::Skip => return out,
            // Not reached: can_process() was checked.
            SampleAction::Hold => return Outcome::of(Taken::Hold),
            SampleAction::Process => 0,
            SampleAction::Checkpoint => ALIGN_CHECKPOINT,
        };
        let report = self.aligner.step(&record);
        self.last = Some(report);
        let trace = Trace::of(&s.header);
        if out.checkpoint {
            self.unpublished = Some(Unpublished {
                report,
                trace,
                extra,
            });
        }
        out.taken = Taken::Report(alignment_state(&report, trace.header(), extra));
        if let Some((imu_seq, d)) = self.seq.take_due() {
            out.answer = Some((imu_seq, self.apply(imu_seq, d)));
        }
        out
    }

    /// The final report for the end-of-stream sample `eos`: the last report (or the phase
    /// alone if nothing was stepped), flagged as the end.
    pub fn end_of_stream(&self, eos: &Header) -> AlignmentState {
        let mut header = Trace::of(eos).header();
        header.flags = HEADER_END_OF_STREAM | (eos.flags & HEADER_STREAM_ERROR);
        match &self.last {
            Some(r) => alignment_state(r, header, 0),
            None => AlignmentState {
                header,
                phase: phase_mode(self.aligner.phase()) as u32,
                ..AlignmentState::default()
            },
        }
    }

    /// For a restored stage: the report its predecessor checkpointed but may not have
    /// published, to publish before anything else (once).
    pub fn take_unpublished(&mut self) -> Option<AlignmentState> {
        self.unpublished
            .take()
            .map(|u| alignment_state(&u.report, u.trace.header(), u.extra))
    }
}

#[cfg(test)]
mod tests;
