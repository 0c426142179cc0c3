//! `ins-attitude`: the attitude stage of the INS, the attitude half of the strapdown
//! mechanization ([`ins_navmath::AttitudeUpdate`]) as a process.
//!
//! It takes corrected IMU increments, updates q_b^n with coning and frame-rate compensation
//! (ω_in^n fed back from the navigation stage with a fixed lag, README "Frame-rate feedback")
//! and publishes, per sample, an [`AttitudeSample`](ins_messages::AttitudeSample) with q_b^n in
//! the mechanization frame and the rotation- and sculling-compensated Δv_sf^n for the
//! navigation stage. After every checkpoint cut it publishes its whole state
//! ([`AttitudeCheckpoint`]); a restarted stage resumes exactly there.
//!
//! - [`stage`]: the logic without IPC ([`AttitudeStage`]);
//! - [`process`]: the process wiring over `ins-runtime` and its command line.

pub mod process;
pub mod stage;

pub use stage::{
    AttitudeCheckpoint, AttitudeOptions, AttitudeStage, CHECKPOINT_FORMAT, MAX_FEEDBACK_LAG,
    Progress, StageError,
};
