//! `ins-calibration`: the IMU error compensation stage (see `ins-calibration --help` and
//! `ins_calibration::process`).

use clap::Parser;
use ins_calibration::process::{CalibrationCli, main as run_stage};

fn main() {
    std::process::exit(run_stage(CalibrationCli::parse()));
}
