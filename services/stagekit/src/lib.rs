//! `ins-stagekit`: what the stage processes share above the runtime (`ins-runtime`).
//!
//! The attitude and navigation stages (`ins-attitude`, `ins-navigation`) share:
//!
//! - [`NavigateStart`]: the start set by the Navigate command (and [`quat`] for its wire
//!   quaternion);
//! - [`state`]: the navigation-state codec of [`NavSolution::state`](ins_messages::NavSolution)
//!   that navigation writes and the attitude stage reads for its frame-rate feedback;
//! - [`StageError`] and [`ProcessError`]: the stage-logic and process errors;
//! - [`offer_own_history`]: resuming from the own topic's history after a restart;
//! - [`exit_code`]: the exit status of `main`;
//! - [`MechanizationArg`]: the `--mechanization` option, which both must agree on.

pub mod state;

use std::process::ExitCode;

use clap::ValueEnum;
use ins_messages::{CMD_HAS_INITIAL_STATE, Mode, ModeCommand, Topic};
use ins_navmath::{InitError, InitialState, Mechanization};
use ins_runtime::{RunEnd, Stage};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// Where and from what a stage starts: the first Navigate command with an initial state.
#[derive(Debug, Clone, Copy)]
pub struct NavigateStart {
    /// The first sample (the command's `header.imu_seq`).
    pub imu_seq: u64,
    /// The command.
    pub command_id: u64,
    /// The command's position, velocity and attitude at time 0 (initial wander angle 0).
    pub init: InitialState,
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
        })
    }
}

/// A wire quaternion `[w, x, y, z]`, normalised.
pub fn quat(a: &[f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::new_normalize(Quaternion::new(a[0], a[1], a[2], a[3]))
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
    /// A bad option value.
    #[error("{0}")]
    Option(String),
}

/// Hands the previous instance's last sample of the stage's own output topic `T` (history 1),
/// if it is still there, to `offer`. Call it before the own publisher sends anything, so that
/// whatever arrives is the predecessor's.
pub fn offer_own_history<T: Topic>(
    stage: &Stage,
    mut offer: impl FnMut(T::Payload),
) -> Result<(), ProcessError> {
    let own = stage.subscriber::<T>()?;
    while let Some(s) = own.receive()? {
        offer(s);
    }
    Ok(())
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
