//! Replay of recorded IMU files, one sample at a time (streaming: the file is never held in
//! memory).
//!
//! Formats ([`Format`]):
//! - [`Format::Csv`], the project CSV: `#` comment lines, a header naming the columns
//!   `t,dthx,dthy,dthz,dvx,dvy,dvz` (any order; further columns are ignored), then one line per
//!   sample: `t` the end of the interval \[s\], strictly increasing, increments in rad and m/s,
//!   body RFU.
//! - [`Format::Psins`], PSINS SIMU `.imu` text: `%` comments, three header lines
//!   ([`PsinsHeader`]), then six integer counts per line (gyro x y z, accelerometer x y z).
//!   Sample k (from 1) ends at `t0 + k·ts`; Δθ = count·gf·π/(180·3600), Δv = count·af·1e-6·g.
//! - [`Format::KfGins`], KF-GINS IMU text: whitespace-separated `time dθx dθy dθz dvx dvy dvz`
//!   (exactly seven columns; `#`/`%` lines are comments) in a front-right-down body frame, mapped
//!   to RFU as x = y_frd, y = x_frd, z = −z_frd. `time` is the end of the interval.
//! - A described CSV, opened with [`Replay::open_described`]: another logger's columns, units,
//!   time base (seconds, or GPS week and time of week) and mounting, given by a [`CsvDescription`].
//!
//! Interval and time rules:
//! - The nominal interval is the header's for PSINS; for CSV and KF-GINS it is
//!   [`ReplayConfig::nominal_dt`], or else the median of the first 20 intervals of the file.
//! - The first sample of a CSV/KF-GINS file has no previous time: it is published with
//!   `dt` = the nominal interval (so no line is dropped). Later samples have
//!   `dt = t − t_previous`, except after a gap (interval > [`ReplayConfig::gap_factor`] × nominal),
//!   where `dt` is the nominal interval and [`crate::status::GAP_BEFORE`] is set.
//! - Sensor range: each axis of Δθ/dt and Δv/dt is checked against [`RangeLimits`].
//!
//! Bad input follows [`ReplayConfig::policy`] (see [`crate::ErrorPolicy`]); what was skipped is
//! in [`Replay::report`]. A line longer than [`MAX_LINE_BYTES`] (1 MiB) ends the reading with a
//! read error naming its line (it is not text of these formats).
//!
//! ```no_run
//! use ins_imu::{Format, Replay, ReplayConfig};
//!
//! let path = "lasergyro.imu";
//! let mut replay = Replay::open(path, Format::detect(path).unwrap(), ReplayConfig::default())?;
//! if let Some(h) = replay.psins_header() {
//!     println!("site {}°, {}°, {} m", h.latitude_deg, h.longitude_deg, h.height_m);
//! }
//! for sample in replay.by_ref() {
//!     let sample = sample?; // stops at the first bad line, naming file and line
//!     let _ = sample.dtheta;
//! }
//! eprintln!("{}", replay.report());
//! # Ok::<(), ins_imu::ReplayError>(())
//! ```

mod described;
pub(crate) mod lines;
mod psins;

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::Path;

pub use described::{
    AccelUnit, CsvDescription, Delimiter, GyroUnit, STANDARD_GRAVITY, SampleKind, Units,
};
pub use lines::MAX_LINE_BYTES;
pub use psins::PsinsHeader;

use crate::error::{ErrorPolicy, ReplayError, ReplayReport};
use crate::record::{ImuRecord, seconds_to_ns, status};
use lines::Lines;

/// A replay file format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// The project CSV.
    Csv,
    /// PSINS SIMU `.imu` text.
    Psins,
    /// KF-GINS IMU text (front-right-down).
    KfGins,
}

impl Format {
    /// Guess from the file extension: `.csv` → CSV, `.imu` → PSINS, `.txt` → KF-GINS.
    pub fn detect(path: impl AsRef<Path>) -> Option<Format> {
        let ext = path.as_ref().extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "csv" => Some(Format::Csv),
            "imu" => Some(Format::Psins),
            "txt" => Some(Format::KfGins),
            _ => None,
        }
    }
}

/// Sensor range used to flag samples "beyond the sensor range" (per axis).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RangeLimits {
    /// Largest |Δθ/dt| on any axis [rad/s].
    pub max_rate: f64,
    /// Largest |Δv/dt| on any axis [m/s²].
    pub max_specific_force: f64,
}

impl Default for RangeLimits {
    /// 2000 °/s and 50 g: beyond any common IMU, so only nonsense trips it.
    fn default() -> Self {
        Self {
            max_rate: 2000f64.to_radians(),
            max_specific_force: 50.0 * 9.80665,
        }
    }
}

/// Options of a replay.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplayConfig {
    /// Nominal sample interval \[s\] for CSV and KF-GINS; `None`: the median of the first 20
    /// intervals. Ignored for PSINS (the header gives it).
    pub nominal_dt: Option<f64>,
    /// An interval longer than `gap_factor` × nominal is a gap (default 1.5).
    pub gap_factor: f64,
    /// Sensor range.
    pub limits: RangeLimits,
    /// Stop at the first problem, or skip and count.
    pub policy: ErrorPolicy,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            nominal_dt: None,
            gap_factor: 1.5,
            limits: RangeLimits::default(),
            policy: ErrorPolicy::Stop,
        }
    }
}

/// The largest |time| [s] of a sample: integer nanoseconds in an `i64` span ±292 years. A time
/// beyond it is refused instead of being saturated (every later sample would get the same time).
pub(crate) const MAX_TIME_S: f64 = i64::MAX as f64 * 1e-9;

/// Data lines examined to estimate the nominal interval.
const MEDIAN_LINES: usize = 21;

/// CSV column order in `ImuRecord` terms: t, dθ xyz, dv xyz.
const CSV_COLUMNS: [&str; 7] = ["t", "dthx", "dthy", "dthz", "dvx", "dvy", "dvz"];
const KF_COLUMNS: [&str; 7] = [
    "time",
    "dtheta_x(front)",
    "dtheta_y(right)",
    "dtheta_z(down)",
    "dv_x(front)",
    "dv_y(right)",
    "dv_z(down)",
];

enum Parser {
    Csv {
        /// Index of each of `CSV_COLUMNS` in a line.
        columns: [usize; 7],
        min_fields: usize,
    },
    Psins {
        header: PsinsHeader,
        t0_ns: i64,
        ts_ns: i64,
        to_rad: [f64; 3],
        to_mps: [f64; 3],
    },
    KfGins,
    /// A described CSV ([`Replay::open_described`]).
    Described(Box<described::Described>),
}

/// A replay of one file: an iterator of `Result<ImuRecord, ReplayError>`.
///
/// Under [`ErrorPolicy::Stop`] the iterator yields the first error and then ends.
pub struct Replay<R> {
    lines: Lines<R>,
    parser: Parser,
    config: ReplayConfig,
    nominal_dt: f64,
    report: ReplayReport,
    /// Data lines seen (each is one sample interval).
    slots: u64,
    previous_t: Option<f64>,
    /// A line was skipped since the last published record.
    skipped_since_last: bool,
    done: bool,
    total_bytes: Option<u64>,
}

impl Replay<BufReader<File>> {
    /// Open `path` in `format`. Reads the header (and, for CSV/KF-GINS without
    /// `nominal_dt`, the first lines to estimate the interval) before returning.
    pub fn open(
        path: impl AsRef<Path>,
        format: Format,
        config: ReplayConfig,
    ) -> Result<Self, ReplayError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let file = File::open(path).map_err(|source| ReplayError::Io {
            file: name.clone(),
            line: None,
            source,
        })?;
        let total_bytes = file.metadata().ok().map(|m| m.len());
        let reader = BufReader::with_capacity(1 << 16, file);
        let mut replay = Replay::from_reader(reader, name, format, config)?;
        replay.total_bytes = total_bytes;
        Ok(replay)
    }
}

impl<R: BufRead> Replay<R> {
    /// Replay from any buffered reader; `name` is used in error messages.
    pub fn from_reader(
        reader: R,
        name: impl Into<String>,
        format: Format,
        config: ReplayConfig,
    ) -> Result<Self, ReplayError> {
        let comment: &'static [char] = match format {
            Format::Csv => &['#'],
            Format::Psins => &['%'],
            Format::KfGins => &['#', '%'],
        };
        let mut lines = Lines::new(reader, name.into(), comment);
        let limits = config.limits;
        let bad_config = if !(config.gap_factor.is_finite() && config.gap_factor > 1.0) {
            Some(format!(
                "gap factor {} is not a number above 1",
                config.gap_factor
            ))
        } else if !(limits.max_rate > 0.0 && limits.max_specific_force > 0.0) {
            Some("sensor range limits must be positive".to_string())
        } else {
            None
        };
        if let Some(problem) = bad_config {
            return Err(ReplayError::Header {
                file: lines.file().to_string(),
                line: 0,
                problem,
            });
        }
        let header_error = |lines: &Lines<R>, line: u64, problem: String| ReplayError::Header {
            file: lines.file().to_string(),
            line,
            problem,
        };
        let parser = match format {
            Format::Psins => {
                let header = psins::read_header(&mut lines)?;
                psins_parser(header)
            }
            Format::Csv => {
                // Column names are matched case-insensitively.
                let (columns, min_fields) = lines.csv_header(CSV_COLUMNS, true)?;
                Parser::Csv {
                    columns,
                    min_fields,
                }
            }
            Format::KfGins => Parser::KfGins,
        };
        let nominal_dt = match (&parser, config.nominal_dt) {
            (Parser::Psins { header, .. }, _) => header.interval_s(),
            (_, Some(dt)) if dt.is_finite() && dt > 0.0 => dt,
            (_, Some(dt)) => {
                return Err(header_error(
                    &lines,
                    0,
                    format!("nominal interval {dt} s is not a positive number"),
                ));
            }
            (_, None) => median_interval(&mut lines, &parser)?,
        };
        Ok(Self {
            lines,
            parser,
            config,
            nominal_dt,
            report: ReplayReport::default(),
            slots: 0,
            previous_t: None,
            skipped_since_last: false,
            done: false,
            total_bytes: None,
        })
    }

    /// The PSINS header, for a PSINS replay (site, initial attitude, scales).
    pub fn psins_header(&self) -> Option<&PsinsHeader> {
        match &self.parser {
            Parser::Psins { header, .. } => Some(header),
            _ => None,
        }
    }

    /// Nominal sample interval \[s\] in use.
    pub fn nominal_dt(&self) -> f64 {
        self.nominal_dt
    }

    /// What was published and skipped so far.
    pub fn report(&self) -> &ReplayReport {
        &self.report
    }

    /// Fraction of the file read so far, 0..=1, for a progress display (`None` when the size
    /// is unknown, e.g. from a pipe or [`Replay::from_reader`]).
    pub fn progress(&self) -> Option<f64> {
        let total = self.total_bytes.filter(|&t| t > 0)?;
        Some((self.lines.bytes_read as f64 / total as f64).min(1.0))
    }

    /// Size of the file in bytes, when known.
    pub fn total_bytes(&self) -> Option<u64> {
        self.total_bytes
    }

    /// File name used in messages.
    pub fn file_name(&self) -> &str {
        self.lines.file()
    }

    fn next_record(&mut self) -> Option<Result<ImuRecord, ReplayError>> {
        loop {
            if self.done {
                return None;
            }
            let line = match self.lines.next_data() {
                Ok(Some(line)) => line,
                Ok(None) => {
                    self.done = true;
                    if self.slots == 0 {
                        return Some(Err(ReplayError::Header {
                            file: self.lines.file().to_string(),
                            line: self.lines.last_line(),
                            problem: "no samples in the file".into(),
                        }));
                    }
                    return None;
                }
                Err(e) => {
                    self.done = true;
                    return Some(Err(e));
                }
            };
            self.slots += 1;
            match self.process(line) {
                Ok(record) => {
                    self.report.published += 1;
                    self.skipped_since_last = false;
                    return Some(Ok(record));
                }
                Err(e)
                    if self.config.policy == ErrorPolicy::SkipAndCount && e.kind().skippable() =>
                {
                    self.report.record(&e);
                    self.skipped_since_last = true;
                }
                Err(e) => {
                    self.done = true;
                    return Some(Err(e));
                }
            }
        }
    }

    fn process(&mut self, line: u64) -> Result<ImuRecord, ReplayError> {
        let file = self.lines.file();
        let mut flags = if self.skipped_since_last {
            status::GAP_BEFORE
        } else {
            0
        };
        let (t_ns, dt, dtheta, dv) = match &self.parser {
            Parser::Psins {
                t0_ns,
                ts_ns,
                to_rad,
                to_mps,
                ..
            } => {
                let v = parse_fields::<6>(file, line, &self.lines.text, psins::COLUMNS, 6, None)?;
                // Checked: from a t0 near the end of the time base the samples run out of it
                // (an overflow would panic in a debug build and wrap around in release).
                let t_ns = i64::try_from(self.slots)
                    .ok()
                    .and_then(|k| k.checked_mul(*ts_ns))
                    .and_then(|d| t0_ns.checked_add(d))
                    .ok_or_else(|| ReplayError::Header {
                        file: file.to_string(),
                        line,
                        problem: format!(
                            "sample {} is beyond ±292 years (the nanosecond time base) from t0",
                            self.slots
                        ),
                    })?;
                let dtheta = [v[0] * to_rad[0], v[1] * to_rad[1], v[2] * to_rad[2]];
                let dv = [v[3] * to_mps[0], v[4] * to_mps[1], v[5] * to_mps[2]];
                (t_ns, self.nominal_dt, dtheta, dv)
            }
            Parser::Csv {
                columns,
                min_fields,
            } => {
                let v = parse_fields::<7>(
                    file,
                    line,
                    &self.lines.text,
                    CSV_COLUMNS,
                    *min_fields,
                    Some(columns),
                )?;
                let (t_ns, dt) = self.check_time(line, v[0], &mut flags)?;
                (t_ns, dt, [v[1], v[2], v[3]], [v[4], v[5], v[6]])
            }
            Parser::KfGins => {
                let v = parse_fields::<7>(file, line, &self.lines.text, KF_COLUMNS, 7, None)?;
                let (t_ns, dt) = self.check_time(line, v[0], &mut flags)?;
                // Front-right-down to right-forward-up.
                (t_ns, dt, [v[2], v[1], -v[3]], [v[5], v[4], -v[6]])
            }
            Parser::Described(_) => self.described_sample(line, &mut flags)?,
        };
        self.check_range(line, dt, &dtheta, &dv)?;
        Ok(ImuRecord {
            seq: self.report.published,
            t_ns,
            dt,
            dtheta,
            dv,
            status: flags,
        })
    }

    /// Time checks for formats with a time column; returns (t_ns, dt).
    fn check_time(
        &mut self,
        line: u64,
        t: f64,
        flags: &mut u64,
    ) -> Result<(i64, f64), ReplayError> {
        let nominal = self.nominal_dt;
        if t.is_nan() || t.abs() >= MAX_TIME_S {
            return Err(ReplayError::Malformed {
                file: self.lines.file().to_string(),
                line,
                problem: format!("time {t} s is beyond ±292 years (the nanosecond time base)"),
            });
        }
        let dt = match self.previous_t {
            None => nominal,
            Some(previous) if t <= previous => {
                return Err(ReplayError::TimeNotIncreasing {
                    file: self.lines.file().to_string(),
                    line,
                    t,
                    previous,
                });
            }
            Some(previous) => {
                let interval = t - previous;
                if interval <= self.config.gap_factor * nominal {
                    interval
                } else {
                    if !self.skipped_since_last {
                        // A gap in the file itself (a skipped line is already counted).
                        let gap = ReplayError::Gap {
                            file: self.lines.file().to_string(),
                            line,
                            interval,
                            nominal,
                            factor: self.config.gap_factor,
                        };
                        if self.config.policy == ErrorPolicy::Stop {
                            return Err(gap);
                        }
                        self.report.record(&gap);
                    }
                    *flags |= status::GAP_BEFORE;
                    nominal
                }
            }
        };
        // The time is valid: later intervals count from it even if a range check rejects
        // this sample.
        self.previous_t = Some(t);
        Ok((seconds_to_ns(t), dt))
    }

    fn check_range(
        &self,
        line: u64,
        dt: f64,
        dtheta: &[f64; 3],
        dv: &[f64; 3],
    ) -> Result<(), ReplayError> {
        let limits = &self.config.limits;
        let checks = [
            ("angular rate", dtheta, limits.max_rate, "rad/s"),
            ("specific force", dv, limits.max_specific_force, "m/s²"),
        ];
        for (quantity, values, limit, unit) in checks {
            for (axis, x) in ["x", "y", "z"].iter().zip(values) {
                let value = x / dt;
                if value.abs() > limit {
                    return Err(ReplayError::OutOfRange {
                        file: self.lines.file().to_string(),
                        line,
                        quantity: format!("{quantity} {axis}"),
                        value,
                        limit,
                        unit,
                    });
                }
            }
        }
        Ok(())
    }
}

impl<R: BufRead> Iterator for Replay<R> {
    type Item = Result<ImuRecord, ReplayError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_record()
    }
}

impl<R: BufRead> std::iter::FusedIterator for Replay<R> {}

fn psins_parser(header: PsinsHeader) -> Parser {
    let arcsec = std::f64::consts::PI / (180.0 * 3600.0);
    let to_rad = header.gyro_scale_arcsec.map(|s| s * arcsec);
    let to_mps = header.accel_scale_ug_s.map(|s| s * 1e-6 * header.gravity);
    Parser::Psins {
        t0_ns: seconds_to_ns(header.t0_s),
        ts_ns: seconds_to_ns(header.interval_s()),
        header,
        to_rad,
        to_mps,
    }
}

/// Parse `N` numbers from a line (comma-separated when `columns` is given, else whitespace).
/// `columns` maps each output to its index in the line; at least `min_fields` must be present
/// (exactly `min_fields` for whitespace formats).
pub(crate) fn parse_fields<const N: usize>(
    file: &str,
    line: u64,
    text: &str,
    names: [&'static str; N],
    min_fields: usize,
    columns: Option<&[usize; N]>,
) -> Result<[f64; N], ReplayError> {
    let malformed = |problem: String| ReplayError::Malformed {
        file: file.to_string(),
        line,
        problem,
    };
    let mut raw: [&str; N] = [""; N];
    let count = match columns {
        Some(columns) => {
            let mut count = 0;
            for (i, field) in text.split(',').enumerate() {
                count += 1;
                for (k, &c) in columns.iter().enumerate() {
                    if c == i {
                        raw[k] = field.trim();
                    }
                }
            }
            if count < min_fields {
                return Err(malformed(format!(
                    "{count} fields, expected at least {min_fields}"
                )));
            }
            count
        }
        None => {
            let mut count = 0;
            for field in text.split_ascii_whitespace() {
                if count < N {
                    raw[count] = field;
                }
                count += 1;
            }
            if count != min_fields {
                return Err(malformed(format!("{count} fields, expected {min_fields}")));
            }
            count
        }
    };
    debug_assert!(count >= N);
    let mut out = [0.0; N];
    for k in 0..N {
        let value: f64 = raw[k]
            .parse()
            .map_err(|_| malformed(format!("{} is not a number: `{}`", names[k], raw[k])))?;
        if !value.is_finite() {
            return Err(ReplayError::NonFinite {
                file: file.to_string(),
                line,
                field: names[k],
                text: raw[k].to_string(),
            });
        }
        out[k] = value;
    }
    Ok(out)
}

/// Median of the positive intervals between the first parseable times; lines are put back.
fn median_interval<R: BufRead>(lines: &mut Lines<R>, parser: &Parser) -> Result<f64, ReplayError> {
    let mut buffered = Vec::with_capacity(MEDIAN_LINES);
    while buffered.len() < MEDIAN_LINES {
        match lines.next_data()? {
            Some(no) => buffered.push((no, lines.text.clone())),
            None => break,
        }
    }
    let time_of = |text: &str| -> Option<f64> {
        let field = match parser {
            Parser::Csv { columns, .. } => text.split(',').nth(columns[0])?,
            _ => text.split_ascii_whitespace().next()?,
        };
        // Times check_time accepts (finite intervals between them).
        field
            .trim()
            .parse::<f64>()
            .ok()
            .filter(|t| t.abs() < MAX_TIME_S)
    };
    let times: Vec<f64> = buffered.iter().filter_map(|(_, t)| time_of(t)).collect();
    let mut intervals: Vec<f64> = times
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0.0)
        .collect();
    let last_line = buffered.last().map_or(lines.last_line(), |b| b.0);
    for (no, text) in buffered {
        lines.push_back(no, text);
    }
    if intervals.is_empty() {
        return Err(ReplayError::Header {
            file: lines.file().to_string(),
            line: last_line,
            problem: format!(
                "cannot estimate the sample interval: {} valid times in the first {MEDIAN_LINES} lines; give the nominal interval",
                times.len()
            ),
        });
    }
    intervals.sort_by(f64::total_cmp);
    Ok(intervals[intervals.len() / 2])
}
