//! `ins-aiding`: see `ins-aiding --help` and the library docs.

use std::process::ExitCode;

use clap::Parser;
use ins_aiding::process::{Cli, run};

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ins-aiding: error: {e}");
            ExitCode::from(1)
        }
    }
}
