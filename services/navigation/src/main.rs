//! `ins-navigation`: see `ins-navigation --help` and the library docs.

use std::process::ExitCode;

use clap::Parser;
use ins_navigation::process::{Cli, run};

fn main() -> ExitCode {
    let cli = Cli::parse();
    ins_stagekit::exit_code("ins-navigation", run(&cli))
}
