//! The `ins-alignment` stage process: corrected IMU in, alignment reports out, sequenced by the
//! supervisor's mode commands through the checkpoint protocol ([`crate::sequencer`]).
//!
//! Inputs `imu/corrected` (main input) and `supervisor/mode`; output `alignment/state`. While
//! the stage waits (for the first command, or for the answer to a checkpoint) it keeps draining
//! the corrected input into a bounded ring buffer, so the lossless chain upstream is never
//! held up by it; an overflow drops the oldest sample, counted as an error and logged once.

use std::collections::VecDeque;
use std::time::Duration;

use clap::{Parser, ValueEnum};
use ins_imu::ImuRecord;
use ins_messages::topics::{AlignmentTopic, CorrectedImuTopic, ModeCommandTopic};
use ins_messages::{
    ALIGN_CHECKPOINT, ALIGN_CONVERGED, ALIGN_DEGRADED, ALIGN_MOTION_DETECTED, ALIGN_REFUSED,
    AlignmentState, CorrectedImu, HEADER_END_OF_STREAM, HEADER_STREAM_ERROR, Header, IMU_INVALID,
    Mode, ModeCommand, StageId, StageState,
};
use ins_runtime::{Flow, Input, Output, RunEnd, Stage, StageArgs};

use crate::sequencer::{CommandOutcome, Directive, SampleAction, Sequencer};
use crate::{
    ALIGNER_NAMES, AlignmentConfig, AlignmentReport, FineAligner, HeadingLimitation, Phase, Site,
    aligner_by_name,
};

/// Sensor grade whose default 1σ floors the aligner uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum GradeArg {
    /// 0.01 °/h, 50 µg (the default configuration).
    Navigation,
    /// 1 °/h, 1 mg (the tactical configuration).
    Tactical,
}

impl GradeArg {
    /// The aligner configuration of this grade.
    pub fn config(self) -> AlignmentConfig {
        match self {
            GradeArg::Navigation => AlignmentConfig::default(),
            GradeArg::Tactical => AlignmentConfig::tactical(),
        }
    }
}

const AFTER_HELP: &str = "\
Protocol (README \"Modes\", \"Alignment checkpoints\"): nothing is processed before the first
supervisor/mode command; every processed sample is reported on alignment/state; every
--checkpoint-s of sample time the report is flagged ALIGN_CHECKPOINT and the stage waits for the
command for imu_seq + 1 (same phase: continue; next phase: switch; navigate/idle: done).

Example:
  ins-alignment --domain run1 --lat 34.246048 --lon 108.909664 --height 380 --aligner loop";

/// Stationary alignment stage: coarse leveling, fine leveling, gyrocompassing.
#[derive(Debug, Parser)]
#[command(name = "ins-alignment", version, about, after_help = AFTER_HELP)]
pub struct Cli {
    /// Site latitude [deg], geodetic.
    #[arg(long, allow_hyphen_values = true, value_parser = latitude)]
    pub lat: f64,
    /// Site longitude [deg].
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.0, value_parser = finite)]
    pub lon: f64,
    /// Site height above the WGS-84 ellipsoid [m].
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.0, value_parser = finite)]
    pub height: f64,
    /// Fine aligner implementation.
    #[arg(long, default_value = "loop", value_parser = clap::builder::PossibleValuesParser::new(ALIGNER_NAMES))]
    pub aligner: String,
    /// Sensor grade: sets the expected residual biases behind the reported 1σ.
    #[arg(long, value_enum, default_value_t = GradeArg::Navigation)]
    pub grade: GradeArg,
    /// Checkpoint interval [s] of sample time.
    #[arg(long, default_value_t = 1.0, value_parser = positive)]
    pub checkpoint_s: f64,
    /// Capacity of the input ring buffer held while waiting for commands [samples].
    #[arg(long, default_value_t = 65536, value_parser = clap::value_parser!(u32).range(16..))]
    pub buffer_samples: u32,
    /// How long to wait for the upstream publishers at start-up [s].
    #[arg(long, default_value_t = 30.0, value_parser = positive)]
    pub connect_timeout_s: f64,
    /// Options common to every stage.
    #[command(flatten)]
    pub stage: StageArgs,
}

/// Samples taken from shared memory ahead of the alignment at most.
const INPUT_HIGH_WATER: usize = 256;

fn finite(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{e}"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("{v} is not a finite number"))
    }
}

fn latitude(s: &str) -> Result<f64, String> {
    let v = finite(s)?;
    if v.abs() <= 90.0 {
        Ok(v)
    } else {
        Err(format!("latitude {v}° is outside ±90°"))
    }
}

fn positive(s: &str) -> Result<f64, String> {
    let v = finite(s)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!("{v} is not positive"))
    }
}

/// The wire phase of an alignment phase.
pub fn phase_mode(phase: Phase) -> Mode {
    match phase {
        Phase::CoarseLeveling => Mode::CoarseLeveling,
        Phase::FineLeveling => Mode::FineLeveling,
        Phase::Gyrocompassing => Mode::Gyrocompassing,
    }
}

/// What a wire mode asks of the alignment; `None` for a value this version does not know.
pub fn mode_directive(mode: u32) -> Option<Directive> {
    Some(match Mode::from_wire(mode)? {
        Mode::CoarseLeveling => Directive::Phase(Phase::CoarseLeveling),
        Mode::FineLeveling => Directive::Phase(Phase::FineLeveling),
        Mode::Gyrocompassing => Directive::Phase(Phase::Gyrocompassing),
        Mode::Navigate | Mode::Idle | Mode::Fault => Directive::Finish,
    })
}

/// The wire report of `report` for the input sample `header`, with extra `ALIGN_*` flags.
/// `reason` is the motion reason's code if motion was detected, else the heading
/// limitation's code, else 0.
pub fn alignment_state(report: &AlignmentReport, header: Header, extra: u32) -> AlignmentState {
    let mut flags = extra;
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
    }
}

/// The header of a derived sample: the input's trace fields and flags.
fn trace(h: &Header) -> Header {
    Header {
        imu_seq: h.imu_seq,
        sensor_time_ns: h.sensor_time_ns,
        origin_mono_ns: h.origin_mono_ns,
        flags: h.flags,
        ..Header::default()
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

/// The stage's state between wake-ups.
struct Worker {
    aligner: Box<dyn FineAligner>,
    seq: Sequencer,
    ring: VecDeque<CorrectedImu>,
    capacity: usize,
    last: Option<AlignmentReport>,
    invalid: u64,
    overflowed: u64,
    ignored_commands: u64,
    /// The end-of-stream header, once it has been taken from the ring.
    finished: Option<Header>,
    supervisor_gone_logged: bool,
}

impl Worker {
    fn buffer(&mut self, stage: &Stage, s: CorrectedImu) {
        if self.ring.len() >= self.capacity {
            self.ring.pop_front();
            stage.count_error();
            if self.overflowed == 0 {
                tracing::error!(
                    capacity = self.capacity,
                    imu_seq = s.header.imu_seq,
                    "input ring buffer full while waiting for the supervisor: dropping the oldest \
                     samples (raise --buffer-samples or check the supervisor)"
                );
            }
            self.overflowed += 1;
        }
        self.ring.push_back(s);
    }

    fn command(&mut self, stage: &Stage, c: &ModeCommand) {
        let Some(directive) = mode_directive(c.mode) else {
            stage.count_error();
            tracing::warn!(
                mode = c.mode,
                imu_seq = c.header.imu_seq,
                "unknown mode in command, ignored"
            );
            return;
        };
        match self.seq.on_command(c.header.imu_seq, directive) {
            CommandOutcome::Start { phase, first_seq } => {
                tracing::info!(
                    phase = phase.name(),
                    first_seq,
                    "first command: alignment starts"
                );
                if phase != Phase::CoarseLeveling {
                    tracing::warn!(
                        commanded = phase.name(),
                        "the mode in force is past coarse leveling, but this stage has no state \
                         to resume from: starting at coarse leveling"
                    );
                    self.seq.set_phase(self.aligner.phase());
                }
            }
            CommandOutcome::Continue => {}
            CommandOutcome::Switch(phase) => match self.aligner.command_phase(phase) {
                Ok(()) => tracing::info!(
                    phase = phase.name(),
                    imu_seq = c.header.imu_seq,
                    "phase switched"
                ),
                Err(e) => {
                    stage.count_error();
                    tracing::warn!(imu_seq = c.header.imu_seq, "phase command refused: {e}");
                    self.seq.set_phase(self.aligner.phase());
                }
            },
            CommandOutcome::Finish => {
                tracing::info!(
                    imu_seq = c.header.imu_seq,
                    mode = c.mode,
                    "alignment done; draining the input to its end"
                );
            }
            CommandOutcome::Ignored { got, expected } => {
                self.ignored_commands += 1;
                tracing::debug!(
                    got,
                    ?expected,
                    "command not for the awaited sample, ignored"
                );
            }
        }
    }

    /// Takes buffered samples while the protocol allows. Returns whether the stream ended.
    fn process(&mut self, stage: &Stage, out: &Output<AlignmentTopic>) -> Result<bool, BoxError> {
        while self.finished.is_none() && self.seq.can_process() {
            let Some(s) = self.ring.pop_front() else {
                break;
            };
            if s.header.is_end_of_stream() {
                self.finished = Some(s.header);
                break;
            }
            if self.seq.is_done() {
                continue;
            }
            let Some(record) = usable_record(&s) else {
                stage.count_error();
                if self.invalid == 0 {
                    tracing::warn!(
                        imu_seq = s.header.imu_seq,
                        status = s.status,
                        "invalid sample not used by the aligner (further ones counted only)"
                    );
                }
                self.invalid += 1;
                continue;
            };
            let action = self
                .seq
                .on_sample(s.header.imu_seq, s.header.sensor_time_ns);
            let extra = match action {
                SampleAction::Skip => continue,
                SampleAction::Hold => {
                    // Not reached: can_process() was checked. Keep the sample anyway.
                    self.ring.push_front(s);
                    break;
                }
                SampleAction::Process => 0,
                SampleAction::Checkpoint => ALIGN_CHECKPOINT,
            };
            let report = self.aligner.step(&record);
            self.last = Some(report);
            out.publish(alignment_state(&report, trace(&s.header), extra))?;
        }
        Ok(self.finished.is_some())
    }

    fn end_of_stream(&self, out: &Output<AlignmentTopic>, eos: &Header) -> Result<(), BoxError> {
        let mut header = trace(eos);
        header.flags = HEADER_END_OF_STREAM | (eos.flags & HEADER_STREAM_ERROR);
        let state = match &self.last {
            Some(r) => alignment_state(r, header, 0),
            None => AlignmentState {
                header,
                phase: phase_mode(self.aligner.phase()) as u32,
                ..AlignmentState::default()
            },
        };
        out.publish(state)?;
        Ok(())
    }
}

type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// Runs the stage until the end of its input or a termination signal.
pub fn run(cli: &Cli) -> Result<RunEnd, Box<dyn std::error::Error>> {
    let options = cli.stage.init(StageId::Alignment);
    let site = Site::from_degrees(cli.lat, cli.lon, cli.height);
    let aligner = aligner_by_name(&cli.aligner, site, cli.grade.config())?;
    let seq = Sequencer::new(cli.checkpoint_s)?;
    let stage = Stage::new(options)?;
    let output = stage.publisher::<AlignmentTopic>()?;
    let corrected: Input<CorrectedImuTopic> = stage.subscriber()?;
    let modes: Input<ModeCommandTopic> = stage.subscriber()?;
    let timeout = Duration::from_secs_f64(cli.connect_timeout_s);
    corrected.connect(timeout)?;
    modes.connect(timeout)?;
    stage.set_state(StageState::Ready);
    tracing::info!(
        aligner = aligner.name(),
        lat = cli.lat,
        grade = ?cli.grade,
        checkpoint_s = cli.checkpoint_s,
        "connected; waiting for the first mode command"
    );
    let capacity = cli.buffer_samples as usize;
    let mut w = Worker {
        aligner,
        seq,
        ring: VecDeque::with_capacity(capacity),
        capacity,
        last: None,
        invalid: 0,
        overflowed: 0,
        ignored_commands: 0,
        finished: None,
        supervisor_gone_logged: false,
    };
    let end = stage.run(&[&corrected, &modes], |wake| {
        loop {
            // Take input only up to a small high-water mark: while a checkpoint waits for
            // its answer the rest stays in shared memory, so the lossless chain upstream is
            // held back instead of running ahead of the alignment (the attitude stage, which
            // holds the samples until navigation starts, would otherwise overflow).
            let mut progressed = false;
            while w.ring.len() < INPUT_HIGH_WATER {
                let Some(s) = corrected.receive()? else { break };
                w.buffer(&stage, s);
                progressed = true;
            }
            while let Some(c) = modes.receive()? {
                w.command(&stage, &c);
                progressed = true;
            }
            let before = w.ring.len();
            if w.process(&stage, &output)? {
                break;
            }
            progressed |= w.ring.len() != before;
            if !progressed {
                break;
            }
        }
        if w.finished.is_none()
            && !w.seq.can_process()
            && wake.deadline
            && w.ring.back().is_some_and(|s| s.header.is_end_of_stream())
            && modes.publisher_count() == 0
        {
            // The input has ended and nobody is left to answer: end with what we have.
            if !w.supervisor_gone_logged {
                tracing::warn!(
                    state = ?w.seq.state(),
                    held = w.ring.len() - 1,
                    "input ended while waiting for a command, and no supervisor publishes \
                     commands: ending without the held samples"
                );
                w.supervisor_gone_logged = true;
            }
            w.finished = w.ring.pop_back().map(|s| s.header);
        }
        if let Some(eos) = w.finished {
            w.end_of_stream(&output, &eos)?;
            stage.set_state(StageState::Finished);
            tracing::info!(
                imu_seq = eos.imu_seq,
                invalid = w.invalid,
                overflowed = w.overflowed,
                ignored_commands = w.ignored_commands,
                "end of stream"
            );
            return Ok(Flow::Finish);
        }
        Ok(Flow::Continue)
    })?;
    Ok(end)
}
