//! `ins-attitude`: see `ins-attitude --help` and the library docs.

use std::process::ExitCode;

use clap::Parser;
use ins_attitude::process::{Cli, ProcessError, run};

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(_) | Err(ProcessError::Connect(ins_runtime::ReceiveError::Interrupted)) => {
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("ins-attitude: {e}");
            ExitCode::from(1)
        }
    }
}
