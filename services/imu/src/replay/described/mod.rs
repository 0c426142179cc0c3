//! Described CSV: an IMU CSV in a layout of its own (another logger's columns, units, time
//! base and sensor axes), read through a [`CsvDescription`] with
//! [`Replay::open_described`].
//!
//! Per sample line: the time (seconds, or GPS week + time of week → GPS ns since
//! 1980-01-06), plus [`CsvDescription::time_offset_s`]; the six sensor values scaled to SI,
//! turned into increments for `kind = "rates"` (Δθ = ω·dt, Δv = f·dt over the interval ending
//! at the sample), then rotated into body right-forward-up by the mounting matrix. The rules
//! of the other formats hold: time strictly increasing, the first sample's `dt` is the
//! nominal interval, gaps flagged, NaN/infinity refused, sensor range checked, and every
//! error names the file, the line and the column.
//!
//! ```
//! use ins_imu::replay::{CsvDescription, SampleKind};
//! use ins_imu::{Replay, ReplayConfig};
//!
//! let description: CsvDescription = toml::from_str(r#"
//!     time = "t"
//!     gyro = ["wx", "wy", "wz"]
//!     accel = ["ax", "ay", "az"]
//!     kind = "rates"
//!     units = { gyro = "deg/s", accel = "g" }
//! "#).unwrap();
//! let text = "t,ax,ay,az,wx,wy,wz\n0.01,0,0,1,0,0,10\n0.02,0,0,1,0,0,10\n";
//! let replay =
//!     Replay::described_from_reader(text.as_bytes(), "a.csv", &description, ReplayConfig::default())?;
//! let records: Vec<_> = replay.collect::<Result<_, _>>()?;
//! assert!((records[1].dv[2] - 9.80665 * 0.01).abs() < 1e-12);
//! assert!((records[1].dtheta[2] - 10f64.to_radians() * 0.01).abs() < 1e-12);
//! # Ok::<(), ins_imu::ReplayError>(())
//! ```

mod description;

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::Path;

pub use description::{
    AccelUnit, CsvDescription, Delimiter, GyroUnit, STANDARD_GRAVITY, SampleKind, Units,
};

use super::lines::Lines;
use super::{MEDIAN_LINES, Parser, Replay, ReplayConfig};
use crate::error::{ErrorPolicy, ReplayError, ReplayReport};
use crate::record::status;
use description::{Checked, TimeColumns};

/// Nanoseconds per GPS week.
const NS_PER_WEEK: i64 = 604_800 * 1_000_000_000;
/// Largest |time| of a seconds column \[s\] (integer ns in an `i64`, with room for offsets).
const MAX_SECONDS: f64 = 9.0e9;
/// Names of the values in messages, in [`Described::columns`] order after the time.
const VALUE_NAMES: [&str; 6] = [
    "gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z",
];

/// The resolved description of a described CSV replay.
pub(crate) struct Described {
    checked: Checked,
    delimiter: Delimiter,
    mounting: [[f64; 3]; 3],
    /// Column names: time (one or two), then gyro x y z, accel x y z.
    names: Vec<String>,
    /// Index in a line of each of `names`.
    columns: Vec<usize>,
    /// Fields a line needs.
    min_fields: usize,
    previous_ns: Option<i64>,
}

impl Replay<BufReader<File>> {
    /// Open a described CSV `path` (see [`CsvDescription`]). Reads the header (and, without
    /// [`ReplayConfig::nominal_dt`], the first lines to estimate the interval).
    pub fn open_described(
        path: impl AsRef<Path>,
        description: &CsvDescription,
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
        let mut replay = Replay::described_from_reader(reader, name, description, config)?;
        replay.total_bytes = total_bytes;
        Ok(replay)
    }
}

impl<R: BufRead> Replay<R> {
    /// A described CSV replay from any buffered reader; `name` is used in messages.
    pub fn described_from_reader(
        reader: R,
        name: impl Into<String>,
        description: &CsvDescription,
        config: ReplayConfig,
    ) -> Result<Self, ReplayError> {
        let mut lines = Lines::new(reader, name.into(), &['#']);
        let header_error = |lines: &Lines<R>, line: u64, problem: String| ReplayError::Header {
            file: lines.file().to_string(),
            line,
            problem,
        };
        let checked = description
            .check()
            .map_err(|p| header_error(&lines, 0, format!("column description: {p}")))?;
        if !(config.gap_factor.is_finite() && config.gap_factor > 1.0) {
            let p = format!("gap factor {} is not a number above 1", config.gap_factor);
            return Err(header_error(&lines, 0, p));
        }
        if !(config.limits.max_rate > 0.0 && config.limits.max_specific_force > 0.0) {
            let p = "sensor range limits must be positive".to_string();
            return Err(header_error(&lines, 0, p));
        }
        let mut names: Vec<String> = match &checked.time {
            TimeColumns::Seconds(t) => vec![t.clone()],
            TimeColumns::GpsWeekTow(w, tow) => vec![w.clone(), tow.clone()],
        };
        names.extend(description.gyro.iter().chain(&description.accel).cloned());
        let columns = find_columns(&mut lines, description.delimiter, &names)?;
        let mut described = Described {
            min_fields: columns.iter().max().map_or(0, |m| m + 1),
            columns,
            names,
            checked,
            delimiter: description.delimiter,
            mounting: description.mounting,
            previous_ns: None,
        };
        let nominal_dt = match config.nominal_dt {
            Some(dt) if dt.is_finite() && dt > 0.0 => dt,
            Some(dt) => {
                let p = format!("nominal interval {dt} s is not a positive number");
                return Err(header_error(&lines, 0, p));
            }
            None => described.median_interval(&mut lines)?,
        };
        described.previous_ns = None;
        Ok(Self {
            lines,
            parser: Parser::Described(Box::new(described)),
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

    /// The time, Δθ and Δv (body RFU) of a described CSV line, with its interval:
    /// (t_ns, dt, Δθ, Δv).
    pub(crate) fn described_sample(
        &mut self,
        line: u64,
        flags: &mut u64,
    ) -> Result<(i64, f64, [f64; 3], [f64; 3]), ReplayError> {
        let Parser::Described(d) = &self.parser else {
            unreachable!("described_sample on another format");
        };
        let (t_ns, v) = d.parse(self.lines.file(), line, &self.lines.text)?;
        let (kind, gyro_scale, accel_scale, m) = (
            d.checked.kind,
            d.checked.gyro_scale,
            d.checked.accel_scale,
            d.mounting,
        );
        let dt = self.check_time_ns(line, t_ns, flags)?;
        let per = if kind == SampleKind::Rates { dt } else { 1.0 };
        let gyro = [v[0], v[1], v[2]].map(|x| x * gyro_scale * per);
        let accel = [v[3], v[4], v[5]].map(|x| x * accel_scale * per);
        Ok((t_ns, dt, rotate(&m, gyro), rotate(&m, accel)))
    }

    /// The interval rules of [`Replay`] on integer nanoseconds (GPS time in seconds as `f64`
    /// would lose a fraction of a microsecond): returns `dt`.
    fn check_time_ns(&mut self, line: u64, t_ns: i64, flags: &mut u64) -> Result<f64, ReplayError> {
        let nominal = self.nominal_dt;
        let Parser::Described(d) = &mut self.parser else {
            unreachable!("check_time_ns on another format");
        };
        let dt = match d.previous_ns {
            None => nominal,
            Some(previous) if t_ns <= previous => {
                return Err(ReplayError::TimeNotIncreasing {
                    file: self.lines.file().to_string(),
                    line,
                    t: t_ns as f64 * 1e-9,
                    previous: previous as f64 * 1e-9,
                });
            }
            Some(previous) => {
                let interval = (t_ns - previous) as f64 * 1e-9;
                if interval <= self.config.gap_factor * nominal {
                    interval
                } else {
                    if !self.skipped_since_last {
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
        // Valid time: later intervals count from it even if the range check rejects it.
        d.previous_ns = Some(t_ns);
        Ok(dt)
    }
}

fn rotate(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    m.map(|row| row[0] * v[0] + row[1] * v[1] + row[2] * v[2])
}

/// Reads the header line and finds each of `names` in it.
fn find_columns<R: BufRead>(
    lines: &mut Lines<R>,
    delimiter: Delimiter,
    names: &[String],
) -> Result<Vec<usize>, ReplayError> {
    let header_error = |lines: &Lines<R>, line: u64, problem: String| ReplayError::Header {
        file: lines.file().to_string(),
        line,
        problem,
    };
    let Some(line) = lines.next_data()? else {
        let p = format!("no header line naming the columns {}", names.join(", "));
        return Err(header_error(lines, lines.last_line(), p));
    };
    let text = lines.text.trim_start_matches('\u{feff}');
    let found: Vec<&str> = delimiter.split(text).collect();
    let mut columns = Vec::with_capacity(names.len());
    for name in names {
        match found.iter().position(|f| f == name) {
            Some(i) => columns.push(i),
            None => {
                let mut have = found.join(", ");
                if have.len() > 200 {
                    let cut = (0..=200)
                        .rev()
                        .find(|&i| have.is_char_boundary(i))
                        .unwrap_or(0);
                    have.truncate(cut);
                    have.push('…');
                }
                let p = format!("column `{name}` missing (the header has: {have})");
                return Err(header_error(lines, line, p));
            }
        }
    }
    Ok(columns)
}

impl Described {
    /// The raw fields of `names`, in order.
    fn fields<'a>(
        &self,
        file: &str,
        line: u64,
        text: &'a str,
    ) -> Result<Vec<&'a str>, ReplayError> {
        let mut raw = vec![""; self.columns.len()];
        let mut count = 0;
        for (i, field) in self.delimiter.split(text).enumerate() {
            count += 1;
            for (k, &c) in self.columns.iter().enumerate() {
                if c == i {
                    raw[k] = field;
                }
            }
        }
        if count < self.min_fields {
            return Err(ReplayError::Malformed {
                file: file.to_string(),
                line,
                problem: format!("{count} fields, expected at least {}", self.min_fields),
            });
        }
        Ok(raw)
    }

    /// A finite number from column `k` of `names`; `what` names the quantity.
    fn number(
        &self,
        file: &str,
        line: u64,
        k: usize,
        what: &'static str,
        text: &str,
    ) -> Result<f64, ReplayError> {
        let shown: String = text.chars().take(40).collect();
        let value: f64 = text.parse().map_err(|_| ReplayError::Malformed {
            file: file.to_string(),
            line,
            problem: format!(
                "column `{}` ({what}): not a number: `{shown}`",
                self.names[k]
            ),
        })?;
        if !value.is_finite() {
            return Err(ReplayError::NonFinite {
                file: file.to_string(),
                line,
                field: what,
                text: format!("column `{}`: {shown}", self.names[k]),
            });
        }
        Ok(value)
    }

    /// Time [ns] (with the offset) and the six raw sensor values of a line.
    fn parse(&self, file: &str, line: u64, text: &str) -> Result<(i64, [f64; 6]), ReplayError> {
        let raw = self.fields(file, line, text)?;
        let bad_time = |k: usize, problem: String| ReplayError::Malformed {
            file: file.to_string(),
            line,
            problem: format!("column `{}`: {problem}", self.names[k]),
        };
        let (t_ns, first) = match &self.checked.time {
            TimeColumns::Seconds(_) => {
                let t = self.number(file, line, 0, "time", raw[0])?;
                if t.abs() >= MAX_SECONDS {
                    return Err(bad_time(
                        0,
                        format!("time {t} s is beyond the nanosecond time base"),
                    ));
                }
                ((t * 1e9).round() as i64, 1)
            }
            TimeColumns::GpsWeekTow(..) => {
                let week = self.number(file, line, 0, "GPS week", raw[0])?;
                // Week 10000 is in 2171: far enough, and the ns time base holds it.
                if !(week.fract() == 0.0 && (0.0..=10_000.0).contains(&week)) {
                    return Err(bad_time(
                        0,
                        format!("GPS week {week} is not a whole number in 0..=10000"),
                    ));
                }
                let tow = self.number(file, line, 1, "GPS time of week", raw[1])?;
                if !(0.0..604_800.0).contains(&tow) {
                    return Err(bad_time(
                        1,
                        format!("time of week {tow} s is outside 0..604800 s"),
                    ));
                }
                (week as i64 * NS_PER_WEEK + (tow * 1e9).round() as i64, 2)
            }
        };
        let mut v = [0.0; 6];
        for (i, slot) in v.iter_mut().enumerate() {
            *slot = self.number(file, line, first + i, VALUE_NAMES[i], raw[first + i])?;
        }
        Ok((t_ns + self.checked.offset_ns, v))
    }

    /// Median of the positive intervals between the first parseable times; lines are put back.
    fn median_interval<R: BufRead>(&self, lines: &mut Lines<R>) -> Result<f64, ReplayError> {
        let mut buffered = Vec::with_capacity(MEDIAN_LINES);
        while buffered.len() < MEDIAN_LINES {
            match lines.next_data()? {
                Some(no) => buffered.push((no, lines.text.clone())),
                None => break,
            }
        }
        let times: Vec<i64> = buffered
            .iter()
            .filter_map(|(no, text)| self.parse(lines.file(), *no, text).ok().map(|p| p.0))
            .collect();
        let mut intervals: Vec<i64> = times
            .windows(2)
            .map(|w| w[1].saturating_sub(w[0]))
            .filter(|d| *d > 0)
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
                    "cannot estimate the sample interval: {} valid lines in the first {MEDIAN_LINES}; give the nominal interval",
                    times.len()
                ),
            });
        }
        intervals.sort_unstable();
        Ok(intervals[intervals.len() / 2] as f64 * 1e-9)
    }
}
