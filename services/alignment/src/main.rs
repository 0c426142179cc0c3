//! `ins-alignment`: the alignment stage process (see [`ins_alignment::process`]).

use std::process::ExitCode;

use clap::Parser;
use ins_alignment::process::{Cli, run};

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ins-alignment: error: {e}");
            ExitCode::FAILURE
        }
    }
}
