//! `ins-attitude`: see `ins-attitude --help` and the library docs.

use std::process::ExitCode;

use clap::Parser;
use ins_attitude::process::{Cli, run};

fn main() -> ExitCode {
    let cli = Cli::parse();
    ins_stagekit::exit_code("ins-attitude", run(&cli))
}
