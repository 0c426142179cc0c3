//! Replay errors, the policy that decides whether they stop the replay, and the report of
//! what was skipped.
//!
//! Every [`ReplayError`] names the file, the line and the problem, e.g.
//! `lasergyro.imu:1234: time not increasing (1.230000 s after 1.240000 s)`, and maps to a
//! distinct process exit status through [`ReplayError::exit_code`]:
//!
//! | kind | exit status | stops even when skipping |
//! |---|---|---|
//! | [`ErrorKind::Io`] (cannot open or read the file) | 10 | yes |
//! | [`ErrorKind::Header`] (missing or bad header, unknown interval) | 11 | yes |
//! | [`ErrorKind::Malformed`] (wrong field count, not a number) | 12 | no |
//! | [`ErrorKind::NonFinite`] (NaN or infinity) | 13 | no |
//! | [`ErrorKind::TimeNotIncreasing`] | 14 | no |
//! | [`ErrorKind::Gap`] (interval > 1.5 × nominal) | 15 | no (sample published, flagged) |
//! | [`ErrorKind::OutOfRange`] (beyond the sensor range) | 16 | no |
//!
//! Exit status 0 is a clean end; the process should keep 1 for other failures and 2 for
//! command-line usage errors (clap's convention).

use std::fmt;

/// The kind of a [`ReplayError`], for counting and exit statuses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ErrorKind {
    /// The file cannot be opened or read.
    Io,
    /// The header is missing or invalid, or the nominal interval cannot be determined.
    Header,
    /// A data line has the wrong number of fields or a field that is not a number.
    Malformed,
    /// A field is NaN or infinite.
    NonFinite,
    /// A sample time is not strictly after the previous one.
    TimeNotIncreasing,
    /// The interval before a sample is longer than 1.5 nominal intervals.
    Gap,
    /// A rate or specific force is beyond the configured sensor range.
    OutOfRange,
}

impl ErrorKind {
    /// All kinds, in exit-status order.
    pub const ALL: [ErrorKind; 7] = [
        ErrorKind::Io,
        ErrorKind::Header,
        ErrorKind::Malformed,
        ErrorKind::NonFinite,
        ErrorKind::TimeNotIncreasing,
        ErrorKind::Gap,
        ErrorKind::OutOfRange,
    ];

    /// Process exit status for this kind (10–16, see the module docs).
    pub fn exit_code(self) -> i32 {
        10 + self.index() as i32
    }

    /// Whether the replay can go on after this kind under [`ErrorPolicy::SkipAndCount`].
    pub fn skippable(self) -> bool {
        !matches!(self, ErrorKind::Io | ErrorKind::Header)
    }

    /// Short human name, as used in the report.
    pub fn name(self) -> &'static str {
        match self {
            ErrorKind::Io => "read error",
            ErrorKind::Header => "bad header",
            ErrorKind::Malformed => "malformed line",
            ErrorKind::NonFinite => "NaN or infinity",
            ErrorKind::TimeNotIncreasing => "time not increasing",
            ErrorKind::Gap => "gap",
            ErrorKind::OutOfRange => "beyond the sensor range",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// A replay failure. `Display` gives `file:line: problem`.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file cannot be opened or read.
    #[error("{file}{}: cannot read: {source}", line_suffix(*.line))]
    Io {
        /// File name as given.
        file: String,
        /// Line being read when it failed, if any.
        line: Option<u64>,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// The header is missing or invalid.
    #[error("{file}:{line}: bad header: {problem}")]
    Header {
        /// File name as given.
        file: String,
        /// Line of the problem (the last line read when the header is missing).
        line: u64,
        /// What is wrong.
        problem: String,
    },
    /// A data line cannot be parsed.
    #[error("{file}:{line}: malformed line: {problem}")]
    Malformed {
        /// File name as given.
        file: String,
        /// 1-based line number.
        line: u64,
        /// What is wrong.
        problem: String,
    },
    /// A field is NaN or infinite.
    #[error("{file}:{line}: {field} is not finite ({text})")]
    NonFinite {
        /// File name as given.
        file: String,
        /// 1-based line number.
        line: u64,
        /// Column name.
        field: &'static str,
        /// The text found.
        text: String,
    },
    /// Time does not increase.
    #[error("{file}:{line}: time not increasing ({t:.6} s after {previous:.6} s)")]
    TimeNotIncreasing {
        /// File name as given.
        file: String,
        /// 1-based line number.
        line: u64,
        /// Time on this line \[s\].
        t: f64,
        /// Time of the previous sample \[s\].
        previous: f64,
    },
    /// Missing data before a sample.
    #[error(
        "{file}:{line}: gap of {interval:.6} s before this sample (more than {factor} × the nominal {nominal:.6} s)"
    )]
    Gap {
        /// File name as given.
        file: String,
        /// 1-based line number.
        line: u64,
        /// Interval since the previous sample \[s\].
        interval: f64,
        /// Nominal interval \[s\].
        nominal: f64,
        /// Gap threshold in nominal intervals.
        factor: f64,
    },
    /// A value beyond the sensor range.
    #[error(
        "{file}:{line}: {quantity} beyond the sensor range ({value:.6} {unit}, limit {limit:.6} {unit})"
    )]
    OutOfRange {
        /// File name as given.
        file: String,
        /// 1-based line number.
        line: u64,
        /// Which quantity and axis, e.g. `angular rate y`.
        quantity: String,
        /// Its value, in `unit`.
        value: f64,
        /// The configured limit, in `unit`.
        limit: f64,
        /// `rad/s` or `m/s²`.
        unit: &'static str,
    },
}

fn line_suffix(line: Option<u64>) -> String {
    line.map(|l| format!(":{l}")).unwrap_or_default()
}

impl ReplayError {
    /// The kind of this error.
    pub fn kind(&self) -> ErrorKind {
        match self {
            ReplayError::Io { .. } => ErrorKind::Io,
            ReplayError::Header { .. } => ErrorKind::Header,
            ReplayError::Malformed { .. } => ErrorKind::Malformed,
            ReplayError::NonFinite { .. } => ErrorKind::NonFinite,
            ReplayError::TimeNotIncreasing { .. } => ErrorKind::TimeNotIncreasing,
            ReplayError::Gap { .. } => ErrorKind::Gap,
            ReplayError::OutOfRange { .. } => ErrorKind::OutOfRange,
        }
    }

    /// Process exit status for this error (see the module docs).
    pub fn exit_code(&self) -> i32 {
        self.kind().exit_code()
    }

    /// The file the error refers to, as given.
    pub fn file(&self) -> &str {
        match self {
            ReplayError::Io { file, .. }
            | ReplayError::Header { file, .. }
            | ReplayError::Malformed { file, .. }
            | ReplayError::NonFinite { file, .. }
            | ReplayError::TimeNotIncreasing { file, .. }
            | ReplayError::Gap { file, .. }
            | ReplayError::OutOfRange { file, .. } => file,
        }
    }

    /// The 1-based line number the error refers to, if any.
    pub fn line(&self) -> Option<u64> {
        match self {
            ReplayError::Io { line, .. } => *line,
            ReplayError::Header { line, .. }
            | ReplayError::Malformed { line, .. }
            | ReplayError::NonFinite { line, .. }
            | ReplayError::TimeNotIncreasing { line, .. }
            | ReplayError::Gap { line, .. }
            | ReplayError::OutOfRange { line, .. } => Some(*line),
        }
    }
}

/// What a replay does with bad input.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ErrorPolicy {
    /// Yield the first error and end (the default). Samples already yielded stay valid.
    #[default]
    Stop,
    /// Skip bad lines, count them per kind in the [`ReplayReport`] and flag the next published
    /// sample with [`crate::status::GAP_BEFORE`]. A gap is counted and its sample published
    /// with the flag. [`ErrorKind::Io`] and [`ErrorKind::Header`] still stop.
    SkipAndCount,
}

/// Counts of what a replay published and skipped, per [`ErrorKind`].
#[derive(Clone, Debug, Default)]
pub struct ReplayReport {
    /// Records yielded.
    pub published: u64,
    counts: [u64; 7],
    first: [Option<String>; 7],
}

impl ReplayReport {
    /// Number of problems of `kind` skipped (or, for gaps, flagged).
    pub fn count(&self, kind: ErrorKind) -> u64 {
        self.counts[kind.index()]
    }

    /// Message of the first problem of `kind`, if any.
    pub fn first(&self, kind: ErrorKind) -> Option<&str> {
        self.first[kind.index()].as_deref()
    }

    /// Total problems skipped or flagged.
    pub fn total_problems(&self) -> u64 {
        self.counts.iter().sum()
    }

    /// Counts `error` under its kind and keeps its message if it is the first of that kind
    /// (for readers outside this crate that skip and count the same way, e.g. the driver's
    /// height aiding).
    pub fn record(&mut self, error: &ReplayError) {
        let i = error.kind().index();
        self.counts[i] += 1;
        if self.first[i].is_none() {
            self.first[i] = Some(error.to_string());
        }
    }
}

impl fmt::Display for ReplayReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} samples published", self.published)?;
        if self.total_problems() == 0 {
            return write!(f, ", no problems");
        }
        for kind in ErrorKind::ALL {
            let n = self.count(kind);
            if n > 0 {
                write!(f, "; {n} × {}", kind.name())?;
                if let Some(first) = self.first(kind) {
                    write!(f, " (first: {first})")?;
                }
            }
        }
        Ok(())
    }
}
