//! `ins-health`: the health monitor stage (see `ins-health --help` and
//! `ins_health::process`).

use clap::Parser;
use ins_health::process::{HealthCli, main as run_stage};

fn main() {
    std::process::exit(run_stage(HealthCli::parse()));
}
