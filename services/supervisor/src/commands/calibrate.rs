//! `ins calibrate PLAN.toml --out calibration.toml`.

use std::path::Path;

use ins_calibration::{PlanError, calibrate_plan};

/// Help text shown after the options.
pub const EXAMPLE: &str = "\
Example plan (recordings relative to the plan's directory; each axis up and down, and
opposite headings so the Earth rate cancels on every gyro axis):

    latitude_deg = 34.25
    height_m = 380.0
    [[position]]
    recording = \"z_up.csv\"
    up = \"+z\"
    north = \"+y\"
    [[position]]
    recording = \"z_down.csv\"
    up = \"-z\"
    north = \"-y\"
    # ... +x/-x and +y/-y likewise, or roll_deg/pitch_deg/heading_deg

Run:  ins calibrate plan.toml --out calibration.toml";

/// Why `ins calibrate` failed.
#[derive(Debug)]
pub enum CalibrateFailure {
    /// The plan, a recording, or the estimate failed.
    Plan(PlanError),
    /// The output file cannot be written.
    Write(ins_calibration::CalibrationError),
}

impl std::fmt::Display for CalibrateFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CalibrateFailure::Plan(e) => write!(f, "calibration failed: {e}"),
            CalibrateFailure::Write(e) => write!(f, "cannot write the calibration: {e}"),
        }
    }
}

/// Runs the calibration and writes `out`; prints progress and residuals to stdout.
pub fn run(plan: &Path, out: &Path) -> Result<(), CalibrateFailure> {
    println!("plan {}", plan.display());
    let estimate = calibrate_plan(plan, |m| {
        println!(
            "  {:<24} {:8.1} s  mean f [{:+.5}, {:+.5}, {:+.5}] m/s²",
            m.name,
            m.duration_s,
            m.mean_specific_force[0],
            m.mean_specific_force[1],
            m.mean_specific_force[2]
        );
    })
    .map_err(CalibrateFailure::Plan)?;
    print!("{estimate}");
    estimate
        .calibration
        .save(out)
        .map_err(CalibrateFailure::Write)?;
    println!("wrote {}", out.display());
    Ok(())
}
