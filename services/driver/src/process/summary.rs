//! What the driver reports on stderr: the final [`Summary`] line and the progress display
//! while streaming.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

use crate::error::ReplayReport;

/// Progress display period on a terminal.
const PROGRESS_PERIOD: Duration = Duration::from_millis(250);

/// What a finished run did (for the final report line).
#[derive(Debug, Clone, Default)]
pub struct Summary {
    /// IMU samples published.
    pub imu: u64,
    /// Truth samples published.
    pub truth: u64,
    /// Height aiding samples published.
    pub aiding: u64,
    /// Deliveries dropped (a lossless consumer gave up on, or drop-and-count).
    pub dropped: u64,
    /// Stopped by SIGINT/SIGTERM.
    pub terminated: bool,
    /// Seconds from the first sample to the end.
    pub elapsed_s: f64,
    /// The replay report (problems by kind), for a replay.
    pub replay: Option<ReplayReport>,
    /// The height file's report, with `--baro`.
    pub baro: Option<ReplayReport>,
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.replay {
            Some(r) => write!(f, "{r}")?,
            None => write!(f, "{} samples published, no problems", self.imu)?,
        }
        write!(
            f,
            "; {:.3} s, {:.0} samples/s",
            self.elapsed_s,
            self.imu as f64 / self.elapsed_s.max(1e-9)
        )?;
        if self.truth > 0 {
            write!(f, "; {} truth samples", self.truth)?;
        }
        if let Some(b) = &self.baro {
            write!(f, "; height aiding: {b}")?;
        }
        if self.dropped > 0 {
            write!(f, "; {} deliveries dropped", self.dropped)?;
        }
        if self.terminated {
            write!(f, "; terminated")?;
        }
        Ok(())
    }
}

/// Progress on stderr, only when it is a terminal, at most every [`PROGRESS_PERIOD`].
pub(super) struct Progress {
    enabled: bool,
    last: Instant,
    last_count: u64,
    shown: bool,
}

impl Progress {
    /// A display that is shown only when stderr is a terminal.
    pub(super) fn new() -> Self {
        Progress {
            enabled: std::io::stderr().is_terminal(),
            last: Instant::now(),
            last_count: 0,
            shown: false,
        }
    }

    /// Shows `count` samples (and `fraction` of the input, if known), if due.
    pub(super) fn update(&mut self, fraction: Option<f64>, count: u64) {
        if !self.enabled || self.last.elapsed() < PROGRESS_PERIOD {
            return;
        }
        let dt = self.last.elapsed().as_secs_f64();
        let rate = (count - self.last_count) as f64 / dt;
        let pct = fraction.map_or(String::new(), |f| format!("{:5.1} % ", f * 100.0));
        let mut err = std::io::stderr().lock();
        let _ = write!(err, "\r{pct}{count} samples, {rate:.0} samples/s   ");
        let _ = err.flush();
        self.last = Instant::now();
        self.last_count = count;
        self.shown = true;
    }

    /// Ends the display's line, if anything was shown.
    pub(super) fn done(&mut self, _count: u64) {
        if self.shown {
            eprintln!();
        }
    }
}
