//! The `ins-attitude` process: command line and wiring of [`AttitudeStage`] to the
//! shared-memory services.

use std::time::{Duration, Instant};

use clap::{Parser, ValueEnum};
use ins_messages::StageId;
use ins_messages::topics::{
    AidingCorrectionTopic, AttitudeTopic, CorrectedImuTopic, ModeCommandTopic, NavigationTopic,
};
use ins_navmath::{ConingOrder, StrapdownConfig};
use ins_runtime::{Flow, Input, Output, Restored, RunEnd, Stage, StageArgs, Wake, Wakeable};
use ins_stagekit::{MechanizationArg, publish_checkpoint, start_up};

pub use ins_stagekit::ProcessError;

use crate::stage::{
    AttitudeCheckpoint, AttitudeOptions, AttitudeStage, CHECKPOINT_FORMAT, MAX_FEEDBACK_LAG,
    Progress,
};

/// Coning/sculling order on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ConingArg {
    /// No coning/sculling terms (only to show what they buy).
    FirstOrder,
    /// Two-sample corrections.
    TwoSample,
    /// Three-sample corrections.
    ThreeSample,
}

impl From<ConingArg> for ConingOrder {
    fn from(c: ConingArg) -> Self {
        match c {
            ConingArg::FirstOrder => ConingOrder::FirstOrder,
            ConingArg::TwoSample => ConingOrder::TwoSample,
            ConingArg::ThreeSample => ConingOrder::ThreeSample,
        }
    }
}

/// Command line of `ins-attitude`.
#[derive(Debug, Parser)]
#[command(
    name = "ins-attitude",
    about = "INS attitude stage: strapdown attitude update from corrected IMU increments",
    long_about = "INS attitude stage: updates the attitude q_b^n from the corrected IMU \
increments (ins/v1/imu/corrected) with coning and sculling corrections and the frame-rate \
compensation, and publishes q_b^n and the specific-force velocity increment in the \
mechanization frame (ins/v1/attitude/state) for ins-navigation. It keeps its input until the \
supervisor's Navigate command (ins/v1/supervisor/mode) and starts exactly at its first sample. \
The frame rate ω_in^n of sample k comes from the navigation solution of sample k − L \
(ins/v1/navigation/solution, --feedback-lag L), carried forward with the stage's own \
increments; the stage waits for it, so the result does not depend on timing. After every \
checkpoint cut it publishes its whole state (ins/v1/supervisor/checkpoint); started with \
--restore it resumes exactly there.\n\nExample:\n  \
ins-attitude --domain lab --feedback-lag 64 --mechanization wander\n\n\
Exit status: 0 end of stream or SIGINT/SIGTERM, 1 set-up or runtime error, 2 bad arguments."
)]
pub struct Cli {
    /// Options common to all stages.
    #[command(flatten)]
    pub stage: StageArgs,
    /// Frame-rate feedback lag L [samples] (1 ..= 64, bounded by the checkpoint's size):
    /// sample k uses the solution of k − L. ins-navigation's --republish must be ≥ L. The
    /// default is the largest: a replay at full speed waits for navigation once per L samples.
    #[arg(long, default_value_t = MAX_FEEDBACK_LAG as u64,
          value_parser = clap::value_parser!(u64).range(1..=MAX_FEEDBACK_LAG as u64))]
    pub feedback_lag: u64,
    /// Mechanization frame (must match ins-navigation).
    #[arg(long, value_enum, default_value_t = MechanizationArg::Wander)]
    pub mechanization: MechanizationArg,
    /// Coning/sculling order.
    #[arg(long, value_enum, default_value_t = ConingArg::ThreeSample)]
    pub coning: ConingArg,
    /// Longest wait for each input's publisher at start-up, and of a restarted stage for its
    /// consumers [ms].
    #[arg(long, default_value_t = 30_000)]
    pub connect_timeout_ms: u64,
    /// Longest wait for a needed navigation solution before the stage fails [ms].
    #[arg(long, default_value_t = 10_000)]
    pub feedback_timeout_ms: u64,
    /// Aided run: take the corrections of ins-aiding (ins/v1/aiding/correction), whose lag D
    /// [samples] this is (must match its --lag); sample k waits until they are known up to k.
    /// Needs the local-level mechanization.
    #[arg(long, value_name = "D")]
    pub aiding_lag: Option<u64>,
    /// When the first sample available is later than the commanded start (a restarted stage
    /// without a checkpoint whose upstream no longer has the samples from the start): longest
    /// wait before starting from the command's state at that sample [ms].
    #[arg(long, alias = "restore-timeout-ms", default_value_t = 2_000)]
    pub start_timeout_ms: u64,
}

/// The feedback did not come in time.
#[derive(Debug, thiserror::Error)]
#[error(
    "no navigation solution for sample {needs} (needed by sample {imu_seq}) within {timeout_ms} ms: is ins-navigation running in this domain?"
)]
pub struct FeedbackTimeout {
    /// The held sample.
    pub imu_seq: u64,
    /// The solution it needs.
    pub needs: u64,
    /// The bound.
    pub timeout_ms: u64,
}

/// The aiding stage's corrections did not come in time.
#[derive(Debug, thiserror::Error)]
#[error(
    "no aiding correction covers sample {imu_seq} within {timeout_ms} ms: is ins-aiding running in this domain?"
)]
pub struct CorrectionTimeout {
    /// The held sample.
    pub imu_seq: u64,
    /// The bound.
    pub timeout_ms: u64,
}

type HandlerError = Box<dyn std::error::Error + Send + Sync>;

/// The stage logic's options from the command line (also for the in-process composition).
pub fn options(cli: &Cli) -> AttitudeOptions {
    AttitudeOptions {
        config: StrapdownConfig {
            mechanization: cli.mechanization.into(),
            coning: cli.coning.into(),
            ..StrapdownConfig::default()
        },
        feedback_lag: cli.feedback_lag as usize,
        aiding_lag: cli.aiding_lag,
        ..AttitudeOptions::default()
    }
}

/// Runs the stage until the end of its IMU input or a termination signal.
pub fn run(cli: &Cli) -> Result<RunEnd, ProcessError> {
    let opts = options(cli);
    let stage = Stage::new(cli.stage.init(StageId::Attitude))?;
    let output = stage.publisher::<AttitudeTopic>()?;
    let imu = stage.subscriber::<CorrectedImuTopic>()?;
    let commands = stage.subscriber::<ModeCommandTopic>()?;
    let navigation = stage.subscriber::<NavigationTopic>()?;
    let corrections = match cli.aiding_lag {
        Some(_) => Some(stage.subscriber::<AidingCorrectionTopic>()?),
        None => None,
    };
    let mut inputs: Vec<&dyn Wakeable> = vec![&imu, &commands, &navigation];
    let mut connect: Vec<&dyn ins_stagekit::Connect> = vec![&imu, &commands, &navigation];
    if let Some(c) = &corrections {
        inputs.push(c);
        connect.push(c);
    }
    let logic = start_up(
        &stage,
        CHECKPOINT_FORMAT,
        |restored: Option<Restored<AttitudeCheckpoint>>| match restored {
            Some(r) => Ok(AttitudeStage::from_checkpoint(opts, &r.state)?),
            None => Ok(AttitudeStage::new(opts)),
        },
        &connect,
        &[&output],
        Duration::from_millis(cli.connect_timeout_ms),
    )?;
    let mut runner = Runner {
        cli,
        stage: &stage,
        output: &output,
        imu: &imu,
        commands: &commands,
        navigation: &navigation,
        corrections: corrections.as_ref(),
        logic,
        waiting_since: None,
        logged_too_large: false,
    };
    let end = stage.run(&inputs, |wake| runner.on_wake(wake))?;
    Ok(end)
}

/// The event loop's state.
struct Runner<'a> {
    cli: &'a Cli,
    stage: &'a Stage,
    output: &'a Output<AttitudeTopic>,
    imu: &'a Input<CorrectedImuTopic>,
    commands: &'a Input<ModeCommandTopic>,
    navigation: &'a Input<NavigationTopic>,
    corrections: Option<&'a Input<AidingCorrectionTopic>>,
    logic: AttitudeStage,
    waiting_since: Option<Instant>,
    logged_too_large: bool,
}

impl Runner<'_> {
    fn on_wake(&mut self, wake: Wake) -> Result<Flow, HandlerError> {
        while let Some(cmd) = self.commands.receive()? {
            self.logic.on_command(&cmd);
        }
        let (progress, published) = self.process_available()?;
        if published > 0 {
            self.output.wake()?;
            self.waiting_since = None;
        }
        if wake.deadline {
            // Hands the history to a late (restarted) navigation stage while no data flows.
            self.output.update_connections();
        }
        match progress {
            Progress::Finished => return Ok(Flow::Finish),
            Progress::NeedFeedback { imu_seq, needs } => {
                let since = *self.waiting_since.get_or_insert_with(Instant::now);
                if since.elapsed() >= Duration::from_millis(self.cli.feedback_timeout_ms) {
                    return Err(Box::new(FeedbackTimeout {
                        imu_seq,
                        needs,
                        timeout_ms: self.cli.feedback_timeout_ms,
                    }));
                }
            }
            Progress::NeedStart { imu_seq } => {
                let since = *self.waiting_since.get_or_insert_with(Instant::now);
                let bound = Duration::from_millis(self.cli.start_timeout_ms);
                if since.elapsed() >= bound {
                    tracing::warn!(
                        imu_seq,
                        "the samples from the commanded start are gone (none came within \
                         {bound:?}): starting from the Navigate command's state at sample \
                         {imu_seq}"
                    );
                    self.logic.start_at_first_sample();
                    self.waiting_since = None;
                }
            }
            Progress::NeedCorrection { imu_seq } => {
                let since = *self.waiting_since.get_or_insert_with(Instant::now);
                if since.elapsed() >= Duration::from_millis(self.cli.feedback_timeout_ms) {
                    return Err(Box::new(CorrectionTimeout {
                        imu_seq,
                        timeout_ms: self.cli.feedback_timeout_ms,
                    }));
                }
            }
            Progress::Waiting | Progress::Cut { .. } => self.waiting_since = None,
        }
        Ok(Flow::Continue)
    }

    /// Takes the inputs and processes until the IMU input is empty (or the buffer full and
    /// stuck), publishing the checkpoint at every cut; returns the progress and the samples
    /// published (not yet woken).
    fn process_available(&mut self) -> Result<(Progress, u64), HandlerError> {
        let mut published = 0u64;
        loop {
            while let Some(sol) = self.navigation.receive()? {
                self.logic.on_navigation(&sol);
            }
            if let Some(c) = self.corrections {
                while let Some(item) = c.receive()? {
                    self.logic.on_correction(&item);
                }
            }
            let mut input_empty = false;
            while self.logic.can_accept_imu() {
                match self.imu.receive()? {
                    Some(s) => self.logic.push_imu(s),
                    None => {
                        input_empty = true;
                        break;
                    }
                }
            }
            let mut publish_error = None;
            let output = self.output;
            let p = self.logic.process(&mut |a| {
                if publish_error.is_none() {
                    match output.publish_without_wake(*a) {
                        Ok(()) => published += 1,
                        Err(e) => publish_error = Some(e),
                    }
                }
            })?;
            for _ in 0..self.logic.take_errors() {
                self.stage.count_error();
            }
            let excluded = self.logic.take_excluded();
            if excluded > 0 {
                self.stage.count_excluded(excluded);
            }
            if let Some(e) = publish_error {
                return Err(e.into());
            }
            if let Progress::Cut { input } = p {
                // Before anything more is taken from the inputs.
                publish_checkpoint(
                    self.stage,
                    self.imu,
                    &input,
                    CHECKPOINT_FORMAT,
                    &self.logic.checkpoint(),
                    &mut self.logged_too_large,
                )?;
                continue;
            }
            // Go on while the buffer was the limit and processing made room.
            if input_empty || p == Progress::Finished || !self.logic.can_accept_imu() {
                return Ok((p, published));
            }
        }
    }
}
