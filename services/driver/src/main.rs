//! `ins-driver`: the IMU sample source process (see `ins-driver --help` and
//! `ins_driver::process`).

use clap::Parser;
use ins_driver::process::{DriverCli, main as run_driver};

fn main() {
    std::process::exit(run_driver(DriverCli::parse()));
}
