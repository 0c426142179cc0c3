//! `ins`: the supervisor binary. Subcommands live in `commands/`; the launch file, the mode
//! sequence, the process management and the outputs in their own modules.

mod accounting;
mod checkpoints;
mod commander;
mod commands;
#[cfg(test)]
mod fuzz;
mod inprocess;
mod introspect;
mod janitor;
mod launch;
mod launch_aiding;
mod live;
mod notify;
mod output;
mod process;
mod progress;
mod reactions;
mod realtime;
mod recording;
mod recovery_time;
mod run;
mod sequencer;
mod summary;
mod traces;
mod truth;
mod watch;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Strapdown INS supervisor: runs the stage processes over shared memory, sequences coarse
/// leveling → fine leveling → gyrocompassing → navigate, and writes the solution.
#[derive(Debug, Parser)]
#[command(name = "ins", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the system from a launch file (default: the built-in launch/default.toml, a
    /// simulated navigation-grade IMU on a stationary base: alignment, then navigation).
    #[command(after_help = commands::run::EXAMPLES)]
    Run(commands::run::RunCommand),
    /// Replay a recording (`ins run --record FILE.mcap`): its raw inputs through the pipeline
    /// with the recorded plan; the same solution.csv, byte for byte.
    #[command(after_help = commands::replay::EXAMPLES)]
    Replay(commands::replay::ReplayArgs),
    /// Validate a launch file: names the key and the problem of every error.
    Check {
        /// The launch file.
        launch: PathBuf,
        /// Override a value, as with `ins run --set`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
    /// Soak test: the scenario once cleanly, then again and again with faults (SIGKILL, SIGSTOP
    /// of random stages at seeded random moments); every faulted run must give the identical
    /// solution.csv, lose nothing and leave nothing behind.
    #[command(after_help = commands::soak::EXAMPLES)]
    Soak(commands::soak::SoakArgs),
    /// Measure the pipeline on this machine: replay throughput (and the in-process
    /// composition's), latency at 200 Hz against a bare iceoryx2 chain, CPU at 200 Hz, and
    /// the cost of longer data.
    Bench(commands::bench::BenchArgs),
    /// List the services of a running system: payload types, publishers, subscribers.
    Topics(introspect::TopicsArgs),
    /// Print the samples of a topic of a running system, decoded (e.g. `ins echo
    /// navigation/solution --count 5 --json`).
    Echo(introspect::EchoArgs),
    /// A line a second about a topic of a running system: rate_hz, jitter, gaps.
    Hz(introspect::HzArgs),
    /// The mode, the stages, heartbeat ages, drops and losses of a running system.
    Status(introspect::StatusArgs),
    /// Write DIR/report.html (one self-contained page with the plots of the run in DIR:
    /// alignment, position and velocity errors, track, health) and the plots as PNG files.
    Report {
        /// The --out folder of a run.
        dir: PathBuf,
    },
    /// One hop of the bench's bare chain (internal).
    #[command(hide = true)]
    BenchHop(commands::bench::HopArgs),
    /// Remove what dead runs left behind: the shared memory and iceoryx2 folders of every
    /// domain without a live process (a live run's are never touched).
    Clean {
        /// Only list what would be removed.
        #[arg(long)]
        dry_run: bool,
    },
    /// Check this machine for a run on the vehicle: /dev/shm space, shared memory left by dead
    /// runs, the RTPRIO and MEMLOCK limits the launch file needs, the iceoryx2 root folder and
    /// the serial device; each finding with what to do. Exit status 0 when all is well.
    Doctor(commands::doctor::DoctorArgs),
    /// Multi-position calibration (lecture 22): estimate accelerometer bias, scale factor and
    /// misalignment and the gyro biases from static recordings, and write the calibration file.
    #[command(after_help = commands::calibrate::EXAMPLE)]
    Calibrate {
        /// The plan: site latitude and the static positions (recording, format, orientation).
        plan: PathBuf,
        /// Where to write the calibration TOML.
        #[arg(long, short)]
        out: PathBuf,
    },
}

/// A command's failure: its message and exit status.
#[derive(Debug)]
pub struct Failure {
    /// Exit status (see `ins run --help`).
    pub status: u8,
    /// What went wrong.
    pub message: String,
}

impl From<String> for Failure {
    fn from(message: String) -> Self {
        Failure { status: 1, message }
    }
}

/// Exit status of a run that completed but lost something on the way: IMU samples (the
/// solution has gaps), or messages of its recording (missed by the recorder, or dropped at its
/// queue's bound with `record_overflow = "drop"`), so that the recording cannot replay the run
/// exactly. Either way the outputs are whole and final (nothing to resume or re-run) but not
/// exact, and the summary says what is missing and where.
pub const EXIT_LOST: u8 = 3;
/// Exit status of a run whose input stopped on an error (bad line, NaN, time backwards): the
/// rows before it are written, the rest of the input was not read.
pub const EXIT_INPUT: u8 = 4;
/// Exit status of a run stopped because an output could not be written (a full disk, a write
/// error on `solution.csv`, `summary.json`, the recording or the state files): the message
/// names the file and the operating system's error; the stages were stopped and the shared
/// memory removed; `ins run --resume DIR` continues the run once there is space again.
pub const EXIT_OUTPUT: u8 = 5;

fn main() -> ExitCode {
    let cli = Cli::parse();
    // The introspection tools never clean up anything: they only look; `ins doctor` reports
    // what dead runs left instead of removing it.
    let looks_only = matches!(
        cli.command,
        Command::Topics(_) | Command::Echo(_) | Command::Hz(_) | Command::Status(_)
    );
    if !looks_only
        && !matches!(
            cli.command,
            Command::Clean { .. } | Command::BenchHop(_) | Command::Doctor(_)
        )
    {
        // What killed runs left behind goes with the next command (a domain idle for 2 s
        // without a live process: one just being created is left alone).
        for (domain, files) in
            ins_runtime::cleanup::sweep_dead_domains(std::time::Duration::from_secs(2), false)
        {
            tracing::info!("removed {files} file(s) of the dead domain {domain}");
        }
    }
    let result: Result<(), Failure> = match cli.command {
        Command::Soak(args) => commands::soak::soak(args),
        Command::Bench(args) => commands::bench::bench(args),
        Command::BenchHop(args) => commands::bench::hop(args),
        Command::Clean { dry_run } => {
            commands::clean(dry_run);
            Ok(())
        }
        Command::Run(args) => commands::run::run(args),
        Command::Doctor(args) => commands::doctor::doctor(args),
        Command::Replay(args) => commands::replay::replay(args),
        Command::Report { dir } => commands::report::report(&dir),
        Command::Topics(args) => introspect::topics(args),
        Command::Echo(args) => introspect::echo(args),
        Command::Hz(args) => introspect::hz(args),
        Command::Status(args) => introspect::status(args),
        Command::Check { launch, set } => {
            commands::run::check(&launch, &set).map_err(Failure::from)
        }
        Command::Calibrate { plan, out } => {
            commands::calibrate::run(&plan, &out).map_err(|e| Failure::from(e.to_string()))
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ins: error: {}", e.message);
            ExitCode::from(e.status)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Cli;
    use clap::CommandFactory;

    /// Every subcommand's options are consistent: no long name used twice (the options of
    /// `ins run` are flattened into `ins soak`, which has a `--report` of its own), every
    /// `requires`/`conflicts_with` names an existing option.
    #[test]
    fn the_command_line_is_consistent() {
        Cli::command().debug_assert();
    }
}
