//! The `ins-navigation` process: command line and wiring of [`NavigationStage`] to the
//! shared-memory services.

use std::time::{Duration, Instant};

use clap::Parser;
use ins_messages::StageId;
use ins_messages::topics::{
    AidingCorrectionTopic, AttitudeTopic, HeightAidingTopic, ModeCommandTopic, NavigationTopic,
};
use ins_navmath::StrapdownConfig;
use ins_runtime::{
    Flow, Input, InputPosition, Output, Restored, RunEnd, Stage, StageArgs, Wake, Wakeable,
};
use ins_stagekit::{Connect, MechanizationArg, publish_checkpoint, start_up};

pub use ins_stagekit::ProcessError;

use crate::stage::{
    CHECKPOINT_FORMAT, MAX_REPUBLISH, NavigationCheckpoint, NavigationOptions, NavigationStage,
    Progress,
};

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
without it the height is held and flagged. After every checkpoint cut it publishes its whole \
state (ins/v1/supervisor/checkpoint) with its last --republish solutions; started with \
--restore it re-publishes those first and resumes exactly there.\n\nExample:\n  ins-navigation --domain lab --baro\n\n\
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
    /// Aided run: take the corrections of ins-aiding (ins/v1/aiding/correction), whose lag D
    /// [samples] this is (must match its --lag); sample k waits until they are known up to k.
    /// Needs the local-level mechanization.
    #[arg(long, value_name = "D")]
    pub aiding_lag: Option<u64>,
    /// Time constant of the third-order baro loop [s].
    #[arg(long, default_value_t = 20.0)]
    pub baro_time_constant_s: f64,
    /// Aiding older than this [s] no longer counts: the height is held.
    #[arg(long, default_value_t = 1.0)]
    pub aiding_timeout_s: f64,
    /// Solutions kept in the checkpoint and re-published first by a restored stage (0 ..= 64):
    /// after a restart of all stages the attitude stage needs the last L of them again, so it
    /// must be ≥ ins-attitude's --feedback-lag L (default 64).
    #[arg(long, default_value_t = MAX_REPUBLISH as u64,
          value_parser = clap::value_parser!(u64).range(0..=MAX_REPUBLISH as u64))]
    pub republish: u64,
    /// Longest wait for each input's publisher at start-up, and of a restarted stage for its
    /// consumers [ms].
    #[arg(long, default_value_t = 30_000)]
    pub connect_timeout_ms: u64,
    /// When the first sample available is later than the commanded start (a restarted stage
    /// without a checkpoint whose upstream no longer has the samples from the start): longest
    /// wait before starting from the command's state at that sample, flagged degraded [ms].
    #[arg(long, alias = "restore-timeout-ms", default_value_t = 2_000)]
    pub start_timeout_ms: u64,
}

type HandlerError = Box<dyn std::error::Error + Send + Sync>;

/// The stage logic's options from the command line (also for the in-process composition).
pub fn options(cli: &Cli) -> Result<NavigationOptions, ProcessError> {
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
    Ok(NavigationOptions {
        config: StrapdownConfig {
            mechanization: cli.mechanization.into(),
            baro_time_constant_s: cli.baro_time_constant_s,
            aiding_timeout_s: cli.aiding_timeout_s,
            ..StrapdownConfig::default()
        },
        baro: cli.baro,
        republish: cli.republish as usize,
        aiding_lag: cli.aiding_lag,
        ..NavigationOptions::default()
    })
}

/// Runs the stage until the end of its attitude input or a termination signal.
pub fn run(cli: &Cli) -> Result<RunEnd, ProcessError> {
    let opts = options(cli)?;
    let stage = Stage::new(cli.stage.init(StageId::Navigation))?;
    let output = stage.publisher::<NavigationTopic>()?;
    let attitude = stage.subscriber::<AttitudeTopic>()?;
    let commands = stage.subscriber::<ModeCommandTopic>()?;
    let aiding = if cli.baro {
        Some(stage.subscriber::<HeightAidingTopic>()?)
    } else {
        None
    };
    let corrections = match cli.aiding_lag {
        Some(_) => Some(stage.subscriber::<AidingCorrectionTopic>()?),
        None => None,
    };
    let mut inputs: Vec<&dyn Connect> = vec![&attitude, &commands];
    if let Some(a) = &aiding {
        inputs.push(a);
    }
    if let Some(c) = &corrections {
        inputs.push(c);
    }
    let logic = start_up(
        &stage,
        CHECKPOINT_FORMAT,
        |restored: Option<Restored<NavigationCheckpoint>>| {
            let Some(r) = restored else {
                return Ok(NavigationStage::new(opts));
            };
            let logic = NavigationStage::from_checkpoint(opts, &r.state)?;
            if let Some(a) = &aiding {
                // The aiding buffered but not consumed comes again from the history.
                a.set_position(logic.aiding_resume_position().map(|seq| InputPosition {
                    key: seq,
                    stream_seq: seq,
                }));
            }
            Ok(logic)
        },
        &inputs,
        &[&output],
        Duration::from_millis(cli.connect_timeout_ms),
    )?;
    republish(&output, &logic)?;
    let mut runner = Runner {
        cli,
        stage: &stage,
        output: &output,
        attitude: &attitude,
        commands: &commands,
        aiding: aiding.as_ref(),
        corrections: corrections.as_ref(),
        logic,
        start_wait: None,
        logged_too_large: false,
    };
    let mut wakeables: Vec<&dyn Wakeable> = vec![&attitude, &commands];
    if let Some(a) = &aiding {
        wakeables.push(a);
    }
    if let Some(c) = &corrections {
        wakeables.push(c);
    }
    let end = stage.run(&wakeables, |wake| runner.on_wake(wake))?;
    Ok(end)
}

/// A restored stage's first publication: its predecessor's last solutions again, with their
/// original `stream_seq` (they were the last ones published), so consumers that have them
/// drop them as duplicates and the others take them without a gap.
fn republish(
    output: &Output<NavigationTopic>,
    logic: &NavigationStage,
) -> Result<(), ProcessError> {
    let again = logic.republished();
    if again.is_empty() {
        return Ok(());
    }
    let next = output.published();
    let Some(first) = next.checked_sub(again.len() as u64) else {
        tracing::warn!(
            next,
            kept = again.len(),
            "the checkpoint keeps more solutions than were published: not re-publishing"
        );
        return Ok(());
    };
    output.set_next_seq(first);
    for sol in again {
        output.publish_without_wake(sol)?;
    }
    output.wake()?;
    tracing::info!(
        from = first,
        to = next,
        "re-published the predecessor's last solutions"
    );
    Ok(())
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

/// The event loop's state.
struct Runner<'a> {
    cli: &'a Cli,
    stage: &'a Stage,
    output: &'a Output<NavigationTopic>,
    attitude: &'a Input<AttitudeTopic>,
    commands: &'a Input<ModeCommandTopic>,
    aiding: Option<&'a Input<HeightAidingTopic>>,
    corrections: Option<&'a Input<AidingCorrectionTopic>>,
    logic: NavigationStage,
    start_wait: Option<Instant>,
    logged_too_large: bool,
}

impl Runner<'_> {
    fn on_wake(&mut self, wake: Wake) -> Result<Flow, HandlerError> {
        while let Some(cmd) = self.commands.receive()? {
            self.logic.on_command(&cmd);
        }
        if let Some(a) = self.aiding {
            let logic = &mut self.logic;
            receive_into(a, || true, |s| logic.push_aiding(s))?;
        }
        if let Some(c) = self.corrections {
            let logic = &mut self.logic;
            receive_into(c, || true, |s| logic.on_correction(&s))?;
        }
        let (progress, published) = self.process_available()?;
        if published > 0 {
            self.output.wake()?;
        }
        if wake.deadline {
            // Hands the history to a late (restarted) attitude stage while no data flows.
            self.output.update_connections();
        }
        match progress {
            Progress::Finished => return Ok(Flow::Finish),
            Progress::NeedStart { imu_seq } => {
                let since = *self.start_wait.get_or_insert_with(Instant::now);
                let bound = Duration::from_millis(self.cli.start_timeout_ms);
                if since.elapsed() >= bound {
                    tracing::warn!(
                        imu_seq,
                        "the samples from the commanded start are gone (none came within \
                         {bound:?}): starting from the Navigate command's state at sample \
                         {imu_seq}, flagged degraded"
                    );
                    self.logic.start_at_first_sample();
                    self.start_wait = None;
                }
            }
            Progress::Waiting
            | Progress::NeedAiding { .. }
            | Progress::NeedCorrection { .. }
            | Progress::Cut { .. } => {}
        }
        Ok(Flow::Continue)
    }

    /// Takes the attitude input and processes until it is empty (or the buffer full and
    /// stuck), publishing the checkpoint at every cut; returns the progress and the solutions
    /// published (not yet woken).
    fn process_available(&mut self) -> Result<(Progress, u64), HandlerError> {
        let mut published = 0u64;
        loop {
            let mut room = true;
            while room {
                if !self.logic.can_accept_attitude() {
                    room = false;
                    break;
                }
                match self.attitude.receive()? {
                    Some(s) => self.logic.push_attitude(s),
                    None => break,
                }
            }
            let mut publish_error = None;
            let output = self.output;
            let p = self.logic.process(&mut |sol| {
                if publish_error.is_none() {
                    match output.publish_without_wake(*sol) {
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
                publish_checkpoint(
                    self.stage,
                    self.attitude,
                    &input,
                    CHECKPOINT_FORMAT,
                    &self.logic.checkpoint(),
                    &mut self.logged_too_large,
                )?;
                continue;
            }
            // Keep going while the buffer was the limit and it made room.
            if room || p == Progress::Finished || !self.logic.can_accept_attitude() {
                return Ok((p, published));
            }
        }
    }
}
