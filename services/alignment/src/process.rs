//! The `ins-alignment` stage process: corrected IMU in, alignment reports out, sequenced by the
//! supervisor's mode commands through the checkpoint protocol ([`crate::sequencer`]).
//!
//! Inputs `imu/corrected` (main input) and `supervisor/mode`; output `alignment/state`. The
//! stage takes at most a small number of samples ahead of the aligner into a bounded ring
//! buffer; while it waits (for the first command, or for the answer to a checkpoint) the rest
//! stays upstream. An overflow of the buffer drops the oldest sample, counted as an error and
//! as excluded, and logged once.
//!
//! Recovery (README "Recovery"): after every input sample flagged `HEADER_CUT` it checkpoints
//! its [`AlignmentLogic`] (the ring buffer is not part of it); started with `--restore` it
//! resumes from that state, waits for its consumers, republishes the cut sample's report and
//! goes on with the samples after the cut, which the upstream resends.

use std::collections::VecDeque;
use std::time::Duration;

use clap::{Parser, ValueEnum};
use ins_messages::topics::{AlignmentTopic, CorrectedImuTopic, GnssTopic, ModeCommandTopic};
use ins_messages::{CorrectedImu, GnssFix, Header, ModeCommand, StageId, StageState};
use ins_runtime::{Flow, Input, InputPosition, Output, RunEnd, Stage, StageArgs, Wakeable};

use crate::logic::{AlignmentLogic, CommandEvent, STATE_FORMAT, Taken};
use crate::sequencer::Sequencer;
use crate::{ALIGNER_NAMES, AlignmentConfig, AnyAligner, FineAligner, Phase, Site};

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

Recovery (README \"Recovery\"): after every input sample flagged HEADER_CUT the stage publishes a
checkpoint of its whole state; started with --restore FILE (written by the supervisor) it resumes
from it exactly, with the samples after the cut resent by the upstream.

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
    /// With `--aligner gnss`: the aiding stage's configuration (JSON of
    /// `ins_aiding::drive::DriveConfig`, as `ins-aiding --config`): its alignment, noise,
    /// antenna lever arm and GNSS velocity timing.
    #[arg(long, value_name = "JSON")]
    pub gnss_config: Option<String>,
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

/// Reports published between wake-ups of the subscribers within one pass over the ring: far
/// fewer than a subscriber buffer (512), so a consumer is always woken before its queue fills.
const WAKE_EVERY: u32 = 64;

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

pub use crate::logic::{alignment_state, mode_directive, phase_mode, usable_record};

/// The stage's state between wake-ups: the logic (checkpointed) and the samples it holds
/// (not checkpointed: they come again from upstream after a restart).
struct Worker {
    logic: AlignmentLogic,
    ring: VecDeque<CorrectedImu>,
    capacity: usize,
    supervisor_gone_logged: bool,
    checkpoint_failures: u64,
    /// GNSS fixes received and not yet handed to the aligner (`--aligner gnss`).
    fixes: VecDeque<GnssFix>,
    /// Whether the aligner takes GNSS fixes: a sample waits until the fixes are known past it.
    uses_gnss: bool,
}

impl Worker {
    fn buffer(&mut self, stage: &Stage, s: CorrectedImu) {
        if self.ring.len() >= self.capacity {
            self.ring.pop_front();
            stage.count_error();
            stage.count_excluded(1);
            if self.logic.note_overflow() {
                tracing::error!(
                    capacity = self.capacity,
                    imu_seq = s.header.imu_seq,
                    "input ring buffer full while waiting for the supervisor: dropping the oldest \
                     samples (raise --buffer-samples or check the supervisor)"
                );
            }
        }
        self.ring.push_back(s);
    }

    fn command(&mut self, stage: &Stage, c: &ModeCommand) {
        let event = self.logic.command(c.header.imu_seq, c.mode);
        log_command(stage, c.header.imu_seq, &event);
    }

    /// Checkpoints the logic after the cut sample `header` (failures are counted and logged:
    /// they cost only the recovery point).
    fn checkpoint(&mut self, stage: &Stage, main: &Input<CorrectedImuTopic>, header: &Header) {
        if let Err(e) = stage.checkpoint(main, header, STATE_FORMAT, &self.logic) {
            stage.count_error();
            self.checkpoint_failures += 1;
            if self.checkpoint_failures == 1 || self.checkpoint_failures.is_power_of_two() {
                tracing::error!(
                    imu_seq = header.imu_seq,
                    failures = self.checkpoint_failures,
                    "checkpoint not published: {e}"
                );
            }
        }
    }

    /// Takes buffered samples while the protocol allows. Returns the end-of-stream header
    /// once the final report is out.
    fn process(
        &mut self,
        stage: &Stage,
        main: &Input<CorrectedImuTopic>,
        out: &Output<AlignmentTopic>,
    ) -> Result<Option<Header>, BoxError> {
        let mut unwoken = 0u32;
        while let Some(&s) = self.ring.front() {
            if self.uses_gnss && !self.hand_over_fixes(s.header.imu_seq) {
                break;
            }
            let o = self.logic.take(&s);
            if o.taken == Taken::Hold {
                break;
            }
            self.ring.pop_front();
            if let Some((imu_seq, event)) = &o.answer {
                log_command(stage, *imu_seq, event);
            }
            // The checkpoint goes out before the cut sample's report, which it carries: a
            // successor republishes it, so no answer of the supervisor can be to a report
            // after the checkpoint a successor resumes from but one.
            if o.checkpoint {
                self.checkpoint(stage, main, &s.header);
            }
            match o.taken {
                Taken::Report(r) => {
                    out.publish_without_wake(r)?;
                    unwoken += 1;
                    if unwoken >= WAKE_EVERY {
                        out.wake()?;
                        unwoken = 0;
                    }
                }
                Taken::Skipped => {}
                Taken::Excluded { first } => {
                    stage.count_error();
                    stage.count_excluded(1);
                    if first {
                        tracing::warn!(
                            imu_seq = s.header.imu_seq,
                            status = s.status,
                            "invalid sample not used by the aligner (further ones counted only)"
                        );
                    }
                }
                Taken::End(r) => {
                    out.publish(r)?;
                    return Ok(Some(s.header));
                }
                Taken::Hold => unreachable!("held samples stay in the ring"),
            }
        }
        if unwoken > 0 {
            out.wake()?;
        }
        Ok(None)
    }
}

impl Worker {
    /// Hands the fixes published before sample `k` to the aligner; false while it is not yet
    /// known whether more come before it (the fixes' stream has not passed `k`).
    fn hand_over_fixes(&mut self, k: u64) -> bool {
        while let Some(f) = self.fixes.front() {
            if f.header.is_end_of_stream() || f.header.imu_seq <= k {
                let f = self.fixes.pop_front().expect("front");
                self.logic.on_fix(&f);
            } else {
                return true;
            }
        }
        self.logic.gnss_ended()
    }
}

/// Logs a command's effect; refused and unknown ones count as errors.
fn log_command(stage: &Stage, imu_seq: u64, event: &CommandEvent) {
    match event {
        CommandEvent::UnknownMode(mode) => {
            stage.count_error();
            tracing::warn!(mode, imu_seq, "unknown mode in command, ignored");
        }
        CommandEvent::Started {
            commanded,
            first_seq,
        } => {
            tracing::info!(
                phase = commanded.name(),
                first_seq,
                "first command: alignment starts"
            );
            if *commanded != Phase::CoarseLeveling {
                tracing::warn!(
                    commanded = commanded.name(),
                    "the mode in force is past coarse leveling, but this stage has no state \
                     to resume from: starting at coarse leveling"
                );
            }
        }
        CommandEvent::Continued => {}
        CommandEvent::Switched(phase) => {
            tracing::info!(phase = phase.name(), imu_seq, "phase switched")
        }
        CommandEvent::Refused { error, stays } => {
            stage.count_error();
            tracing::warn!(
                imu_seq,
                stays = stays.name(),
                "phase command refused: {error}"
            );
        }
        CommandEvent::Finished => {
            tracing::info!(imu_seq, "alignment done; draining the input to its end")
        }
        CommandEvent::Deferred {
            awaited: Some(awaited),
        } => tracing::info!(
            imu_seq,
            awaited,
            "command for a later checkpoint than the one awaited: kept until it is reached"
        ),
        CommandEvent::Deferred { awaited: None } => tracing::debug!(
            imu_seq,
            "command for a checkpoint not reached yet: kept until it is"
        ),
        CommandEvent::Ignored { expected } => tracing::debug!(
            imu_seq,
            ?expected,
            "command not for the awaited sample, ignored"
        ),
    }
}

type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// The stage logic, fresh, from the command line (also for the in-process composition).
pub fn fresh_logic(cli: &Cli) -> Result<AlignmentLogic, Box<dyn std::error::Error>> {
    let site = Site::from_degrees(cli.lat, cli.lon, cli.height);
    let aligner = match cli.aligner.as_str() {
        "gnss" => {
            let drive: ins_aiding::drive::DriveConfig = match &cli.gnss_config {
                Some(j) => serde_json::from_str(j).map_err(|e| format!("--gnss-config: {e}"))?,
                None => ins_aiding::drive::DriveConfig::consumer_car(),
            };
            AnyAligner::gnss(site, cli.grade.config(), drive)
        }
        name => AnyAligner::by_name(name, site, cli.grade.config())?,
    };
    Ok(AlignmentLogic::new(
        aligner,
        Sequencer::new(cli.checkpoint_s)?,
    ))
}

/// Runs the stage until the end of its input or a termination signal. Started with
/// `--restore`, it resumes from its predecessor's checkpoint (README "Recovery").
pub fn run(cli: &Cli) -> Result<RunEnd, Box<dyn std::error::Error>> {
    let options = cli.stage.init(StageId::Alignment);
    let fresh = fresh_logic(cli)?;
    let stage = Stage::new(options)?;
    let output = stage.publisher::<AlignmentTopic>()?;
    let corrected: Input<CorrectedImuTopic> = stage.subscriber()?;
    let modes: Input<ModeCommandTopic> = stage.subscriber()?;
    let gnss: Option<Input<GnssTopic>> = match fresh.aligner().uses_gnss() {
        true => Some(stage.subscriber()?),
        false => None,
    };
    let mut logic = match stage.restore::<AlignmentLogic>(STATE_FORMAT)? {
        Some(restored) => {
            restored.state.check_resumes(&fresh)?;
            let l = restored.state;
            tracing::info!(
                next_seq = restored.next_seq,
                phase = l.aligner().phase().name(),
                state = ?l.sequencer().state(),
                "restored from the predecessor's checkpoint"
            );
            l
        }
        None => fresh,
    };
    let timeout = Duration::from_secs_f64(cli.connect_timeout_s);
    corrected.connect(timeout)?;
    modes.connect(timeout)?;
    if let Some(g) = &gnss {
        // The fixes held but not handed over come again from the history.
        g.set_position(logic.gnss_consumed().map(|seq| InputPosition {
            key: seq,
            stream_seq: seq,
        }));
        g.connect(timeout)?;
    }
    stage.set_state(StageState::Ready);
    stage.wait_for_consumers(&[&output], timeout)?;
    if let Some(r) = logic.take_unpublished() {
        output.publish(r)?;
    }
    tracing::info!(
        aligner = logic.aligner().name(),
        lat = cli.lat,
        grade = ?cli.grade,
        checkpoint_s = cli.checkpoint_s,
        restored = stage.is_successor(),
        "connected; waiting for the mode command"
    );
    let capacity = cli.buffer_samples as usize;
    let mut w = Worker {
        logic,
        ring: VecDeque::with_capacity(capacity.min(INPUT_HIGH_WATER)),
        capacity,
        supervisor_gone_logged: false,
        checkpoint_failures: 0,
        fixes: VecDeque::new(),
        uses_gnss: gnss.is_some(),
    };
    let mut wakeables: Vec<&dyn Wakeable> = vec![&corrected, &modes];
    if let Some(g) = &gnss {
        wakeables.push(g);
    }
    let end = stage.run(&wakeables, |wake| {
        let mut finished;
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
            if let Some(g) = &gnss {
                while let Some(f) = g.receive()? {
                    w.fixes.push_back(f);
                    progressed = true;
                }
            }
            let before = w.ring.len();
            finished = w.process(&stage, &corrected, &output)?;
            if finished.is_some() {
                break;
            }
            progressed |= w.ring.len() != before;
            if !progressed {
                break;
            }
        }
        if finished.is_none()
            && !w.logic.can_take()
            && wake.deadline
            && w.ring.back().is_some_and(|s| s.header.is_end_of_stream())
            && modes.publisher_count() == 0
        {
            // The input has ended and nobody is left to answer: end with what we have.
            let held = w.ring.len() as u64 - 1;
            if !w.supervisor_gone_logged {
                tracing::warn!(
                    state = ?w.logic.sequencer().state(),
                    held,
                    "input ended while waiting for a command, and no supervisor publishes \
                     commands: ending without the held samples"
                );
                w.supervisor_gone_logged = true;
            }
            if let Some(eos) = w.ring.pop_back() {
                stage.count_excluded(held);
                w.ring.clear();
                output.publish(w.logic.end_of_stream(&eos.header))?;
                finished = Some(eos.header);
            }
        }
        if let Some(eos) = finished {
            stage.set_state(StageState::Finished);
            tracing::info!(
                imu_seq = eos.imu_seq,
                invalid = w.logic.invalid(),
                overflowed = w.logic.overflowed(),
                ignored_commands = w.logic.ignored_commands(),
                "end of stream"
            );
            return Ok(Flow::Finish);
        }
        Ok(Flow::Continue)
    })?;
    Ok(end)
}
