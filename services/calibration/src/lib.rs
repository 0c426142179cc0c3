//! ins-calibration: compensation of the raw IMU samples (bias, scale factor, misalignment of
//! both triads and the mounting matrix, read from a TOML calibration file) and the
//! multi-position calibration of lecture 22 that produces that file.
//!
//! A process drives it as: `let cal = Calibration::load(path)?` (or
//! [`Calibration::identity`] when no file is given), then for every raw sample
//! `let (dtheta, dv) = cal.compensate(&dtheta, &dv, dt)`.
//!
//! The `ins-calibration` stage process is in [`process`].

pub mod model;
pub mod multiposition;
pub mod process;

pub use model::{Calibration, CalibrationError, DEG_PER_H, G_STANDARD, MICRO_G, TriadErrors};
pub use multiposition::{
    CalibrationEstimate, Plan, PlanError, PlannedPosition, PositionMeasurement, PositionResidual,
    Site, calibrate_plan, estimate,
};
