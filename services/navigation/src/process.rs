//! The `ins-navigation` process: command line and wiring of [`NavigationStage`] to the
//! shared-memory services.

use std::time::{Duration, Instant};

use clap::Parser;
use ins_messages::StageId;
use ins_messages::topics::{AttitudeTopic, HeightAidingTopic, ModeCommandTopic, NavigationTopic};
use ins_navmath::StrapdownConfig;
use ins_runtime::{Flow, Input, RunEnd, Stage, StageArgs, Wakeable};
use ins_stagekit::{MechanizationArg, offer_own_history};

pub use ins_stagekit::ProcessError;

use crate::stage::{NavigationOptions, NavigationStage, Progress};

/// Command line of `ins-navigation`.
#[derive(Debug, Parser)]
#[command(
    name = "ins-navigation",
    about = "INS navigation stage: velocity and position from the attitude stage's increments",
    long_about = "INS navigation stage: integrates velocity and position from the attitude \
stage's specific-force increments (ins/v1/attitude/state), adding gravity and Coriolis, and \
publishes a navigation solution (ins/v1/navigation/solution) for every attitude sample, with the \
frame rate the attitude stage feeds back. It starts at the supervisor's Navigate command \
(ins/v1/supervisor/mode). With --baro the vertical channel is damped by ins/v1/aiding/height; \
without it the height is held and flagged.\n\nExample:\n  ins-navigation --domain lab --baro\n\n\
Exit status: 0 end of stream or SIGINT/SIGTERM, 1 set-up or runtime error, 2 bad arguments."
)]
pub struct Cli {
    /// Options common to all stages.
    #[command(flatten)]
    pub stage: StageArgs,
    /// Mechanization frame the attitude stage integrates in (must match ins-attitude).
    #[arg(long, value_enum, default_value_t = MechanizationArg::Wander)]
    pub mechanization: MechanizationArg,
    /// Damp the vertical channel with height aiding (and wait for it, so that it applies to
    /// the same samples at any replay speed).
    #[arg(long)]
    pub baro: bool,
    /// Time constant of the third-order baro loop [s].
    #[arg(long, default_value_t = 20.0)]
    pub baro_time_constant_s: f64,
    /// Aiding older than this [s] no longer counts: the height is held.
    #[arg(long, default_value_t = 1.0)]
    pub aiding_timeout_s: f64,
    /// Longest wait for each input's publisher at start-up [ms].
    #[arg(long, default_value_t = 30_000)]
    pub connect_timeout_ms: u64,
    /// After a restart, longest wait for the previous solution to resume from before starting
    /// from the command's state, flagged degraded [ms].
    #[arg(long, default_value_t = 2_000)]
    pub restore_timeout_ms: u64,
}

fn receive_into<T: ins_messages::Topic>(
    input: &Input<T>,
    mut accept: impl FnMut() -> bool,
    mut f: impl FnMut(T::Payload),
) -> Result<(), ins_runtime::ReceiveError> {
    while accept() {
        match input.receive()? {
            Some(v) => f(v),
            None => break,
        }
    }
    Ok(())
}

/// Runs the stage until the end of its attitude input or a termination signal.
pub fn run(cli: &Cli) -> Result<RunEnd, ProcessError> {
    for (name, v) in [
        ("--baro-time-constant-s", cli.baro_time_constant_s),
        ("--aiding-timeout-s", cli.aiding_timeout_s),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(ProcessError::Option(format!(
                "{name} = {v} is invalid: give a finite value > 0"
            )));
        }
    }
    let config = StrapdownConfig {
        mechanization: cli.mechanization.into(),
        baro_time_constant_s: cli.baro_time_constant_s,
        aiding_timeout_s: cli.aiding_timeout_s,
        ..StrapdownConfig::default()
    };
    let stage = Stage::new(cli.stage.init(StageId::Navigation))?;
    let output = stage.publisher::<NavigationTopic>()?;
    let attitude = stage.subscriber::<AttitudeTopic>()?;
    let commands = stage.subscriber::<ModeCommandTopic>()?;
    let aiding = if cli.baro {
        Some(stage.subscriber::<HeightAidingTopic>()?)
    } else {
        None
    };
    let connect = Duration::from_millis(cli.connect_timeout_ms);
    attitude.connect(connect)?;
    commands.connect(connect)?;
    if let Some(a) = &aiding {
        a.connect(connect)?;
    }
    let mut logic = NavigationStage::new(NavigationOptions {
        config,
        baro: cli.baro,
        ..NavigationOptions::default()
    });
    offer_own_history::<NavigationTopic>(&stage, |sol| logic.offer_restore(sol))?;
    stage.set_state(ins_messages::StageState::Ready);

    let mut inputs: Vec<&dyn Wakeable> = vec![&attitude, &commands];
    if let Some(a) = &aiding {
        inputs.push(a);
    }
    let restore_timeout = Duration::from_millis(cli.restore_timeout_ms);
    let mut restore_wait: Option<Instant> = None;
    let end = stage.run(&inputs, |wake| {
        while let Some(cmd) = commands.receive()? {
            logic.on_command(&cmd);
        }
        if let Some(a) = &aiding {
            receive_into(a, || true, |s| logic.push_aiding(s))?;
        }
        let mut publish_error = None;
        let mut published = 0u64;
        let progress = loop {
            let mut room = true;
            while room {
                if !logic.can_accept_attitude() {
                    room = false;
                    break;
                }
                match attitude.receive()? {
                    Some(s) => logic.push_attitude(s),
                    None => break,
                }
            }
            let p = logic.process(&mut |sol| {
                if publish_error.is_none() {
                    match output.publish_without_wake(*sol) {
                        Ok(()) => published += 1,
                        Err(e) => publish_error = Some(e),
                    }
                }
            })?;
            // Keep going while the buffer was the limit and it made room.
            if room || p == Progress::Finished || !logic.can_accept_attitude() {
                break p;
            }
        };
        for _ in 0..logic.take_errors() {
            stage.count_error();
        }
        if published > 0 {
            output.wake()?;
        }
        if let Some(e) = publish_error {
            return Err(e.into());
        }
        if wake.deadline {
            // Hands the history to a late (restarted) attitude stage while no data flows.
            output.update_connections();
        }
        match progress {
            Progress::Finished => return Ok(Flow::Finish),
            Progress::NeedRestore { imu_seq } => {
                let since = *restore_wait.get_or_insert_with(Instant::now);
                if since.elapsed() >= restore_timeout {
                    tracing::warn!(
                        imu_seq,
                        "no previous solution to resume from within {restore_timeout:?}: \
                         starting from the Navigate command's state at sample {imu_seq}, \
                         flagged degraded"
                    );
                    logic.start_without_restore();
                    restore_wait = None;
                }
            }
            Progress::Waiting | Progress::NeedAiding { .. } => {}
        }
        Ok(Flow::Continue)
    })?;
    Ok(end)
}
