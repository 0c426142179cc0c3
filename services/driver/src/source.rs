//! [`Source`]: one type for the process to drive, whatever the samples come from.
//!
//! ```no_run
//! use std::time::Instant;
//! use ins_driver::{Pace, Pacer, ReplayConfig, Source, TruthCsvWriter};
//!
//! let mut source = Source::open_replay("run.imu", None, ReplayConfig::default())?;
//! let mut pacer = Pacer::new(Pace::RealTime).unwrap();
//! // For a simulation with a truth file: Some(TruthCsvWriter::create("truth.csv")?).
//! let mut truth_file: Option<TruthCsvWriter<std::io::BufWriter<std::fs::File>>> = None;
//! while let Some(item) = source.next_sample() {
//!     let (sample, truth) = match item {
//!         Ok(x) => x,
//!         Err(e) => {
//!             eprintln!("{e}");
//!             std::process::exit(e.exit_code());
//!         }
//!     };
//!     std::thread::sleep(pacer.wait(sample.t_ns, Instant::now()));
//!     // publish `sample` (blocking on the slowest consumer), and `truth` if any
//!     if let (Some(w), Some(t)) = (truth_file.as_mut(), truth) {
//!         w.write(&t)?;
//!     }
//! }
//! if let Some(report) = source.report() {
//!     eprintln!("{report}");
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use crate::error::{ReplayError, ReplayReport};
use crate::record::ImuRecord;
use crate::replay::{Format, Replay, ReplayConfig};
use crate::sim::Simulator;
use crate::truth::TruthRecord;

/// A replayed file or a simulation.
pub enum Source {
    /// Replay of a file.
    Replay(Box<Replay<BufReader<File>>>),
    /// Simulation (each sample has a truth record).
    Sim(Box<Simulator>),
    /// The raw IMU samples of an MCAP recording.
    Recorded(Box<crate::recorded::RecordedImu>),
}

impl Source {
    /// Open a replay; `format` `None` guesses from the extension
    /// (`.csv`, `.imu`, `.txt`), failing with a [`ReplayError::Header`] if it cannot.
    pub fn open_replay(
        path: impl AsRef<Path>,
        format: Option<Format>,
        config: ReplayConfig,
    ) -> Result<Self, ReplayError> {
        let path = path.as_ref();
        let format = match format.or_else(|| Format::detect(path)) {
            Some(f) => f,
            None => {
                return Err(ReplayError::Header {
                    file: path.display().to_string(),
                    line: 0,
                    problem: "unknown format: give it explicitly (csv, psins or kfgins)".into(),
                });
            }
        };
        Ok(Source::Replay(Box::new(Replay::open(
            path, format, config,
        )?)))
    }

    /// The next sample, with its truth for a simulation; `None` at the end.
    pub fn next_sample(&mut self) -> Option<Result<(ImuRecord, Option<TruthRecord>), ReplayError>> {
        match self {
            Source::Replay(r) => r.next().map(|x| x.map(|s| (s, None))),
            Source::Sim(s) => s.next_sample().map(|(i, t)| Ok((i, Some(t)))),
            Source::Recorded(r) => r.next().map(|x| x.map(|s| (s, None))),
        }
    }

    /// The replay report (`None` for a simulation).
    pub fn report(&self) -> Option<&ReplayReport> {
        match self {
            Source::Replay(r) => Some(r.report()),
            Source::Sim(_) | Source::Recorded(_) => None,
        }
    }

    /// Fraction done, 0..=1, for a progress display (`None` if unknown).
    pub fn progress(&self) -> Option<f64> {
        match self {
            Source::Replay(r) => r.progress(),
            Source::Sim(s) => Some(1.0 - s.remaining() as f64 / s.len() as f64),
            Source::Recorded(_) => None,
        }
    }

    /// Nominal sample interval \[s\].
    pub fn nominal_dt(&self) -> f64 {
        match self {
            Source::Replay(r) => r.nominal_dt(),
            Source::Sim(s) => s.dt(),
            Source::Recorded(r) => r.nominal_dt(),
        }
    }
}

impl From<Simulator> for Source {
    fn from(sim: Simulator) -> Self {
        Source::Sim(Box::new(sim))
    }
}

impl Iterator for Source {
    type Item = Result<ImuRecord, ReplayError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_sample().map(|x| x.map(|(s, _)| s))
    }
}
