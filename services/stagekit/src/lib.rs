//! `ins-stagekit`: what the stage processes share above the runtime (`ins-runtime`).
//!
//! The attitude and navigation stages (`ins-attitude`, `ins-navigation`) share:
//!
//! - [`NavigateStart`]: the start set by the Navigate command (and [`quat`] for its wire
//!   quaternion); it is part of both stages' checkpoints;
//! - [`state`]: the navigation-state codec of [`NavSolution::state`](ins_messages::NavSolution)
//!   that navigation writes and the attitude stage reads for its frame-rate feedback;
//! - [`StageError`] and [`ProcessError`]: the stage-logic and process errors;
//! - [`start_up`]: restore from the predecessor's checkpoint, connect the inputs, report
//!   Ready and wait for the consumers of a restarted stage; [`is_cut`] and
//!   [`publish_checkpoint`] for the checkpoints at the cut samples;
//! - [`exit_code`]: the exit status of `main`;
//! - [`MechanizationArg`]: the `--mechanization` option, which both must agree on.

pub mod aiding;
pub mod state;

use std::process::ExitCode;
use std::time::Duration;

use clap::ValueEnum;
use ins_messages::{
    CMD_HAS_INITIAL_STATE, HEADER_CUT, Header, Mode, ModeCommand, StageState, Topic,
};
use ins_navmath::{InitError, InitialState, Mechanization};
use ins_runtime::{CheckpointError, Input, Published, ReceiveError, Restored, RunEnd, Stage};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Where and from what a stage starts: the first Navigate command with an initial state.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NavigateStart {
    /// The first sample (the command's `header.imu_seq`).
    pub imu_seq: u64,
    /// The command.
    pub command_id: u64,
    /// The command's position, velocity and attitude at time 0 (initial wander angle 0).
    pub init: InitialState,
    /// The command's sensor bias estimates (gyro [rad/s], accelerometer [m/s²]), compensated
    /// from the first sample (an aided run; zero otherwise).
    pub sensor_bias: [f64; 6],
}

impl NavigateStart {
    /// The start a mode command sets: `Some` only for `Mode::Navigate` with
    /// `CMD_HAS_INITIAL_STATE`.
    pub fn from_command(cmd: &ModeCommand) -> Option<Self> {
        if Mode::from_wire(cmd.mode) != Some(Mode::Navigate)
            || cmd.flags & CMD_HAS_INITIAL_STATE == 0
        {
            return None;
        }
        Some(NavigateStart {
            imu_seq: cmd.header.imu_seq,
            command_id: cmd.command_id,
            init: InitialState {
                t: 0.0,
                lat: cmd.position[0],
                lon: cmd.position[1],
                h: cmd.position[2],
                v_enu: Vector3::from(cmd.vel_enu),
                q_bn: quat(&cmd.q_bn),
                wander_angle: 0.0,
            },
            sensor_bias: cmd.sensor_bias,
        })
    }
}

/// A wire quaternion `[w, x, y, z]`, normalised.
pub fn quat(a: &[f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::new_normalize(Quaternion::new(a[0], a[1], a[2], a[3]))
}

/// Whether a sample is a checkpoint cut (`HEADER_CUT`): the stage checkpoints right after it.
pub fn is_cut(header: &Header) -> bool {
    header.flags & HEADER_CUT != 0
}

/// Errors of the stage logic that stop the stage.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// The Navigate command's initial state cannot start the mechanization.
    #[error(
        "the Navigate command {command_id} (first sample {imu_seq}) has an unusable initial state: {source}"
    )]
    BadInitialState {
        /// The command.
        command_id: u64,
        /// Its first sample.
        imu_seq: u64,
        /// Why.
        source: InitError,
    },
    /// The predecessor's checkpoint was taken with other options than this stage's.
    #[error(
        "the checkpoint was taken with {option} = {found}, this stage runs with {expected}: \
         restart it with the predecessor's options"
    )]
    CheckpointMismatch {
        /// The option.
        option: &'static str,
        /// Its value in the checkpoint.
        found: String,
        /// This stage's value.
        expected: String,
    },
}

/// Why the process stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    /// Creating the node or a port failed.
    #[error(transparent)]
    Setup(#[from] ins_runtime::SetupError),
    /// An input did not connect.
    #[error("connecting the inputs: {0}")]
    Connect(#[from] ins_runtime::ReceiveError),
    /// The event loop or the stage logic failed.
    #[error(transparent)]
    Run(#[from] ins_runtime::RunError),
    /// The predecessor's checkpoint could not be restored.
    #[error("restoring: {0}")]
    Restore(#[from] CheckpointError),
    /// The restored state does not fit this stage.
    #[error("restoring: {0}")]
    Logic(#[from] StageError),
    /// Publishing failed before the event loop.
    #[error(transparent)]
    Publish(#[from] ins_runtime::PublishError),
    /// A bad option value.
    #[error("{0}")]
    Option(String),
}

/// An input a stage connects at start-up.
pub trait Connect {
    /// Waits for the input's publisher (see [`Input::connect`]).
    fn connect_within(&self, timeout: Duration) -> Result<(), ReceiveError>;
}

impl<T: Topic> Connect for Input<T> {
    fn connect_within(&self, timeout: Duration) -> Result<(), ReceiveError> {
        self.connect(timeout)
    }
}

/// The start-up of a stage once all its ports exist: restores the predecessor's checkpoint
/// of state format `format` (none: a fresh start, or a fresh successor of a predecessor that
/// died before its first checkpoint), hands it to `build` (which rebuilds the stage logic and
/// may move an input's position, before anything is received), connects `inputs`, reports
/// Ready, and for a restarted stage waits (up to `timeout`) until its predecessor's
/// publishers are gone and its consumers are connected to `outputs`, so nothing it publishes
/// is lost.
pub fn start_up<S, L>(
    stage: &Stage,
    format: u32,
    build: impl FnOnce(Option<Restored<S>>) -> Result<L, ProcessError>,
    inputs: &[&dyn Connect],
    outputs: &[&dyn Published],
    timeout: Duration,
) -> Result<L, ProcessError>
where
    S: serde::de::DeserializeOwned,
{
    let restored = stage.restore::<S>(format)?;
    let logic = build(restored)?;
    for input in inputs {
        input.connect_within(timeout)?;
    }
    stage.set_state(StageState::Ready);
    stage.wait_for_consumers(outputs, timeout)?;
    Ok(logic)
}

/// Publishes the checkpoint after the cut sample `input` of the main input `main`. A state
/// too large for the payload (possible only with a lag or a feedback backlog far beyond the
/// defaults) is not fatal: it is logged once (`logged_too_large`) and the previous checkpoint
/// stays the latest.
pub fn publish_checkpoint<T: Topic, S: serde::Serialize>(
    stage: &Stage,
    main: &Input<T>,
    input: &Header,
    format: u32,
    state: &S,
    logged_too_large: &mut bool,
) -> Result<(), CheckpointError> {
    match stage.checkpoint(main, input, format, state) {
        Err(e @ CheckpointError::TooLarge { .. }) => {
            if !std::mem::replace(logged_too_large, true) {
                tracing::warn!(
                    imu_seq = input.imu_seq,
                    "checkpoint skipped: {e} (logged once)"
                );
            }
            Ok(())
        }
        other => other,
    }
}

/// The exit status of a stage process `name` for the result of its `run`: success at the end
/// of the stream or on a termination signal (also while connecting), else 1 with a one-line
/// message on stderr.
pub fn exit_code(name: &str, result: Result<RunEnd, ProcessError>) -> ExitCode {
    match result {
        Ok(_) | Err(ProcessError::Connect(ins_runtime::ReceiveError::Interrupted)) => {
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("{name}: {e}");
            ExitCode::from(1)
        }
    }
}

/// Mechanization frame on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MechanizationArg {
    /// Wander azimuth ("all-world"), valid at the poles.
    Wander,
    /// Local-level ENU (not usable at the poles).
    LocalLevel,
}

impl From<MechanizationArg> for Mechanization {
    fn from(m: MechanizationArg) -> Self {
        match m {
            MechanizationArg::Wander => Mechanization::WanderAzimuth,
            MechanizationArg::LocalLevel => Mechanization::LocalLevel,
        }
    }
}
