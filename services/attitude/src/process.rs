//! The `ins-attitude` process: command line and wiring of [`AttitudeStage`] to the
//! shared-memory services.

use std::time::{Duration, Instant};

use clap::{Parser, ValueEnum};
use ins_messages::topics::{AttitudeTopic, CorrectedImuTopic, ModeCommandTopic, NavigationTopic};
use ins_messages::{StageId, StageState};
use ins_navmath::{ConingOrder, StrapdownConfig};
use ins_runtime::{Flow, RunEnd, Stage, StageArgs};
use ins_stagekit::{MechanizationArg, offer_own_history};

pub use ins_stagekit::ProcessError;

use crate::stage::{AttitudeOptions, AttitudeStage, Progress};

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
increments; the stage waits for it, so the result does not depend on timing.\n\nExample:\n  \
ins-attitude --domain lab --feedback-lag 16 --mechanization wander\n\n\
Exit status: 0 end of stream or SIGINT/SIGTERM, 1 set-up or runtime error, 2 bad arguments."
)]
pub struct Cli {
    /// Options common to all stages.
    #[command(flatten)]
    pub stage: StageArgs,
    /// Frame-rate feedback lag L [samples] (≥ 1): sample k uses the solution of k − L.
    #[arg(long, default_value_t = 16, value_parser = clap::value_parser!(u64).range(1..=4096))]
    pub feedback_lag: u64,
    /// Mechanization frame (must match ins-navigation).
    #[arg(long, value_enum, default_value_t = MechanizationArg::Wander)]
    pub mechanization: MechanizationArg,
    /// Coning/sculling order.
    #[arg(long, value_enum, default_value_t = ConingArg::ThreeSample)]
    pub coning: ConingArg,
    /// Longest wait for each input's publisher at start-up [ms].
    #[arg(long, default_value_t = 30_000)]
    pub connect_timeout_ms: u64,
    /// Longest wait for a needed navigation solution before the stage fails [ms].
    #[arg(long, default_value_t = 10_000)]
    pub feedback_timeout_ms: u64,
    /// After a restart, longest wait for a previous output to resume from before starting
    /// from the command's state at the first available sample [ms].
    #[arg(long, default_value_t = 2_000)]
    pub restore_timeout_ms: u64,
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

/// Runs the stage until the end of its IMU input or a termination signal.
pub fn run(cli: &Cli) -> Result<RunEnd, ProcessError> {
    let config = StrapdownConfig {
        mechanization: cli.mechanization.into(),
        coning: cli.coning.into(),
        ..StrapdownConfig::default()
    };
    let stage = Stage::new(cli.stage.init(StageId::Attitude))?;
    let output = stage.publisher::<AttitudeTopic>()?;
    let imu = stage.subscriber::<CorrectedImuTopic>()?;
    let commands = stage.subscriber::<ModeCommandTopic>()?;
    let navigation = stage.subscriber::<NavigationTopic>()?;
    let connect = Duration::from_millis(cli.connect_timeout_ms);
    imu.connect(connect)?;
    commands.connect(connect)?;
    navigation.connect(connect)?;
    let mut logic = AttitudeStage::new(AttitudeOptions {
        config,
        feedback_lag: cli.feedback_lag as usize,
        ..AttitudeOptions::default()
    });
    offer_own_history::<AttitudeTopic>(&stage, |s| logic.offer_restore(s))?;
    stage.set_state(StageState::Ready);

    let feedback_timeout = Duration::from_millis(cli.feedback_timeout_ms);
    let restore_timeout = Duration::from_millis(cli.restore_timeout_ms);
    let mut waiting_since: Option<Instant> = None;
    let end = stage.run(&[&imu, &commands, &navigation], |wake| {
        while let Some(cmd) = commands.receive()? {
            logic.on_command(&cmd);
        }
        let mut publish_error = None;
        let mut published = 0u64;
        let progress = loop {
            while let Some(sol) = navigation.receive()? {
                logic.on_navigation(&sol);
            }
            let mut input_empty = false;
            while logic.can_accept_imu() {
                match imu.receive()? {
                    Some(s) => logic.push_imu(s),
                    None => {
                        input_empty = true;
                        break;
                    }
                }
            }
            let before = published;
            let p = logic.process(&mut |a| {
                if publish_error.is_none() {
                    match output.publish_without_wake(*a) {
                        Ok(()) => published += 1,
                        Err(e) => publish_error = Some(e),
                    }
                }
            })?;
            // Go on while the buffer was the limit and processing made room.
            if input_empty || p == Progress::Finished || published == before {
                break p;
            }
        };
        for _ in 0..logic.take_errors() {
            stage.count_error();
        }
        if published > 0 {
            output.wake()?;
            waiting_since = None;
        }
        if let Some(e) = publish_error {
            return Err(e.into());
        }
        if wake.deadline {
            // Hands the history to a late (restarted) navigation stage while no data flows.
            output.update_connections();
        }
        match progress {
            Progress::Finished => return Ok(Flow::Finish),
            Progress::NeedFeedback { imu_seq, needs } => {
                let since = *waiting_since.get_or_insert_with(Instant::now);
                if since.elapsed() >= feedback_timeout {
                    return Err(Box::new(FeedbackTimeout {
                        imu_seq,
                        needs,
                        timeout_ms: cli.feedback_timeout_ms,
                    }));
                }
            }
            Progress::NeedRestore { imu_seq } => {
                let since = *waiting_since.get_or_insert_with(Instant::now);
                if since.elapsed() >= restore_timeout {
                    tracing::warn!(
                        imu_seq,
                        "nothing to resume from within {restore_timeout:?}: starting from the \
                         Navigate command's state at sample {imu_seq}"
                    );
                    logic.start_without_restore();
                    waiting_since = None;
                }
            }
            Progress::Waiting => waiting_since = None,
        }
        Ok(Flow::Continue)
    })?;
    Ok(end)
}
