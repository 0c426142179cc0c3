//! The `ins-driver` process: a thin loop over [`Source`] that publishes
//!
//! - `ins/v1/imu/raw` ([`RawImu`]) for every sample, lossless by default (a full consumer
//!   blocks the driver, which is what a replay wants);
//! - `ins/v1/truth/state` ([`TruthSample`]) for every simulated sample, with the header of its
//!   IMU sample;
//! - `ins/v1/aiding/height` ([`HeightAiding`]) from `--baro`, each measurement published just
//!   before the first IMU sample whose time exceeds it.
//!
//! Start-up follows the protocol of the README: publishers first, then `--wait-ready` (every
//! listed instance must report Ready), then data. A stream with nothing to carry (no truth in
//! a replay, no `--baro`, a height file read to its end) is ended at once, so consumers never
//! wait on it. At the end, on an input error or on SIGINT/SIGTERM every stream still open gets
//! its end-of-stream sample (with [`HEADER_STREAM_ERROR`] after an input error), so
//! downstream stages flush and finish.
//!
//! [`main`] maps the outcome to the exit status (see [`EXIT_STATUS_HELP`]).
//!
//! [`Source`]: crate::source::Source
//! [`RawImu`]: ins_messages::RawImu
//! [`TruthSample`]: ins_messages::TruthSample
//! [`HeightAiding`]: ins_messages::HeightAiding
//! [`HEADER_STREAM_ERROR`]: ins_messages::HEADER_STREAM_ERROR

mod cli;
mod error_report;
mod gnss;
pub mod gnss_sim;
mod link;
mod live;
mod open;
mod outputs;
mod recovery;
mod stream;
mod summary;
mod wire;

use std::time::Duration;

use ins_messages::{StageId, StageState};
use ins_runtime::Stage;

use crate::baro::BaroReader;
use crate::error::ReplayError;
use crate::pacer::Pacer;
use crate::recorded::AidingInput;
use crate::sim::SimError;
use crate::truth::TruthCsvWriter;
use outputs::Outputs;
use stream::Driver;

pub use cli::{
    DriverCli, EXIT_STATUS_HELP, FormatArg, GnssFormatArg, GradeArg, OnError, Outages, Protocol,
    SimKind,
};
pub use error_report::{Unread, report_json as error_report_json, unread_after};
pub use gnss::{GnssCounts, GnssFeed, Outage, parse_outages};
pub use link::{REOPEN_FIRST, REOPEN_MAX};
pub use live::input_report_json;
pub use open::{open_source, road_script};
pub use recovery::Cutter;
pub use summary::Summary;
pub use wire::{raw_imu, truth_sample, wire_status};

/// Why the driver stopped early.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    /// Bad input (IMU or height file): `file:line: problem`.
    #[error("{0}")]
    Input(#[from] ReplayError),
    /// The simulation cannot run with these parameters.
    #[error("simulation: {0}")]
    Sim(#[from] SimError),
    /// Shared memory, consumers not ready, the truth file, a failed send.
    #[error("{0}")]
    Setup(String),
    /// A live sensor sends what the decoder cannot use (no DeltaQ/DeltaV, fixed point, no
    /// time): its configuration must change.
    #[error("{0}")]
    Sensor(#[from] ins_imu::xsens::XsensError),
    /// Bad GNSS input (`--gnss`): `file:line: field: problem`.
    #[error("{0}")]
    Gnss(#[from] ins_gnss::GnssError),
}

impl DriverError {
    /// Process exit status (see [`EXIT_STATUS_HELP`]).
    pub fn exit_code(&self) -> i32 {
        match self {
            DriverError::Input(e) => e.exit_code(),
            DriverError::Sim(e) => e.exit_code(),
            DriverError::Setup(_) => 1,
            DriverError::Sensor(_) => 17,
            DriverError::Gnss(e) => e.exit_code(),
        }
    }
}

fn setup(context: &str) -> impl Fn(&dyn std::fmt::Display) -> DriverError + '_ {
    move |e| DriverError::Setup(format!("{context}: {e}"))
}

/// Runs the driver and returns its exit status, printing the final report (and any error)
/// on stderr. This is the whole of `main`.
pub fn main(cli: DriverCli) -> i32 {
    let (summary, result) = run(&cli);
    if let Some(s) = &summary {
        eprintln!("ins-driver: {s}");
    }
    match result {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("ins-driver: error: {e}");
            if let Some(path) = &cli.error_report {
                error_report::write(path, &e, summary.as_ref().map_or(0, |s| s.imu));
            }
            e.exit_code()
        }
    }
}

/// The live driver (`--serial`, `--udp`): the port is opened before the stage, so the sensor's
/// bytes wait in the kernel's buffer while the pipeline gets ready. A restarted driver whose
/// device is away (gone while it was restarted) starts reopening it.
fn run_live(cli: &DriverCli) -> (Option<Summary>, Result<(), DriverError>) {
    let port = link::Link::open(cli, cli.stage.successor || cli.stage.restore.is_some());
    let stage = match Stage::new(cli.stage.init(StageId::Driver)) {
        Ok(s) => s,
        Err(e) => {
            return (
                None,
                Err(port.err().unwrap_or(DriverError::Setup(e.to_string()))),
            );
        }
    };
    let mut outputs =
        match Outputs::with_imu_delivery(&stage, ins_messages::topics::Delivery::DropAndCount) {
            Ok(o) => o,
            Err(e) => return (None, Err(e)),
        };
    stage.set_state(StageState::Ready);
    match port {
        Ok(port) => live::run(&stage, &mut outputs, port, cli),
        Err(e) => {
            let names: Vec<&str> = cli.wait_ready.iter().map(String::as_str).collect();
            let timeout = Duration::from_secs_f64(cli.ready_timeout_s.max(0.0));
            let _ = stage.wait_for_ready(&names, timeout);
            if let Err(end) = outputs.end_all(0, 0, true) {
                tracing::error!("ending the streams: {end}");
            }
            stage.set_state(StageState::Failed);
            (Some(Summary::default()), Err(e))
        }
    }
}

/// Opens `--gnss` or `--gnss-sim`, if given.
pub fn open_gnss(cli: &DriverCli) -> Result<Option<gnss::GnssFeed>, DriverError> {
    if let Some(config) = cli.gnss_sim {
        let sim = open::simulator(cli)?;
        let receiver = gnss_sim::SimGnss::new(sim, config)
            .map_err(|e| DriverError::Setup(format!("--gnss-sim: {e}")))?;
        let outages = cli.gnss_outages.clone().map(|o| o.0).unwrap_or_default();
        return Ok(Some(gnss::GnssFeed::simulated(receiver, outages)?));
    }
    let Some(path) = &cli.gnss else {
        return Ok(None);
    };
    gnss::GnssFeed::open(
        path,
        cli.gnss_format.map(Into::into),
        cli.gnss_outages.clone().map(|o| o.0).unwrap_or_default(),
        cli.gnss_time_offset_s,
        cli.on_error == OnError::Skip,
    )
    .map(Some)
    .map_err(DriverError::from)
}

/// Runs the driver: returns what was published (once the stage is up) and the outcome.
pub fn run(cli: &DriverCli) -> (Option<Summary>, Result<(), DriverError>) {
    if let Err(e) = Pacer::new(cli.pace()) {
        return (None, Err(DriverError::Setup(e.to_string())));
    }
    if cli.is_live() {
        return run_live(cli);
    }
    // Open the inputs first: an input error is reported even if the shared memory is broken,
    // but the streams are still ended below so that consumers finish.
    let source = open_source(cli);
    let baro = match &cli.recording {
        Some(path) => AidingInput::recorded(path).map(Some),
        None => cli
            .baro
            .as_ref()
            .map(|p| BaroReader::open(p).map(AidingInput::File))
            .transpose(),
    };
    let gnss = open_gnss(cli);
    let truth_csv = match cli
        .truth_csv
        .as_ref()
        .map(TruthCsvWriter::create)
        .transpose()
    {
        Ok(w) => w,
        Err(e) => {
            let path = cli.truth_csv.as_ref().map(|p| p.display().to_string());
            return (
                None,
                Err(DriverError::Setup(format!(
                    "cannot create the truth file {}: {e}",
                    path.unwrap_or_default()
                ))),
            );
        }
    };
    let stage = match Stage::new(cli.stage.init(StageId::Driver)) {
        Ok(s) => s,
        Err(e) => {
            let err = source.err().or(baro.err().map(DriverError::from));
            return (None, Err(err.unwrap_or(DriverError::Setup(e.to_string()))));
        }
    };
    let mut outputs = match Outputs::new(&stage) {
        Ok(o) => o,
        Err(e) => return (None, Err(e)),
    };
    stage.set_state(StageState::Ready);

    let names: Vec<&str> = cli.wait_ready.iter().map(String::as_str).collect();
    let timeout = Duration::from_secs_f64(cli.ready_timeout_s.max(0.0));
    let input_error = match (source, baro, gnss) {
        (Err(e), _, _) => Some(e),
        (_, Err(e), _) => Some(e.into()),
        (_, _, Err(e)) => Some(e),
        (Ok(source), Ok(baro), Ok(gnss)) => {
            let restored = match stage.restore::<recovery::DriverState>(recovery::STATE_FORMAT) {
                Ok(r) => r,
                Err(e) => return (None, Err(DriverError::Setup(e.to_string()))),
            };
            let ready = if stage.is_successor() {
                stage.wait_for_consumers(
                    &[&outputs.imu, &outputs.truth, &outputs.aiding, &outputs.gnss],
                    timeout,
                )
            } else {
                stage.wait_for_ready(&names, timeout)
            };
            let mut driver = Driver::new(&stage, &mut outputs, source, baro, truth_csv, cli);
            driver.set_gnss(gnss);
            if let Some(r) = restored {
                driver.resume_from(r.state);
            }
            return driver.finish(ready);
        }
    };
    // An input could not be opened: let the consumers come (so they see the end), then end
    // every stream as failed.
    let _ = stage.wait_for_ready(&names, timeout);
    let e = input_error.expect("an input error");
    if let Err(end) = outputs.end_all(0, 0, true) {
        tracing::error!("ending the streams: {end}");
    }
    stage.set_state(StageState::Failed);
    let summary = Summary {
        dropped: stage.dropped(),
        ..Summary::default()
    };
    (Some(summary), Err(e))
}
