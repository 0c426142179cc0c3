//! Height aiding input: a CSV file of barometric (or other) height measurements, read one
//! sample at a time so the driver can interleave them in time with the IMU samples.
//!
//! Format: `#` comment lines and blank lines are skipped; the first other line is the header
//! naming the columns `t` (measurement time \[s\], on the IMU sample time base) and `h_m`
//! (height above the ellipsoid \[m\]), in any order, further columns ignored; then one line
//! per measurement with strictly increasing `t`.
//!
//! ```
//! use ins_imu::baro::BaroReader;
//!
//! let text = "# baro\nt,h_m\n0.5,100.2\n1.0,100.1\n";
//! let mut baro = BaroReader::from_reader(text.as_bytes(), "baro.csv".into()).unwrap();
//! let first = baro.next_sample().unwrap().unwrap();
//! assert_eq!(first.t_ns, 500_000_000);
//! assert_eq!(first.height_m, 100.2);
//! assert!(baro.next_sample().unwrap().is_ok());
//! assert!(baro.next_sample().is_none());
//! ```
//!
//! Errors are [`ReplayError`]s naming file and line (`baro.csv:7: malformed line: …`), with
//! the same exit statuses as IMU replay errors.

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::Path;

use crate::error::ReplayError;
use crate::replay::lines::Lines;
use crate::replay::parse_fields;

/// Column names of the height aiding CSV, in [`BaroSample`] order.
pub const BARO_COLUMNS: [&str; 2] = ["t", "h_m"];

/// One height measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BaroSample {
    /// Measurement time \[ns\] (IMU sample time base).
    pub t_ns: i64,
    /// Height above the ellipsoid \[m\].
    pub height_m: f64,
    /// 1-based line of the file it was read from.
    pub line: u64,
}

/// Streaming reader of a height aiding CSV (see the module docs).
pub struct BaroReader<R> {
    lines: Lines<R>,
    columns: [usize; 2],
    min_fields: usize,
    previous_t: Option<f64>,
    done: bool,
}

impl BaroReader<BufReader<File>> {
    /// Opens `path` and reads its header.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, ReplayError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let file = File::open(path).map_err(|source| ReplayError::Io {
            file: name.clone(),
            line: None,
            source,
        })?;
        Self::from_reader(BufReader::new(file), name)
    }
}

impl<R: BufRead> BaroReader<R> {
    /// Reads the header from `reader`; `name` is used in error messages.
    pub fn from_reader(reader: R, name: String) -> Result<Self, ReplayError> {
        let mut lines = Lines::new(reader, name, &['#']);
        // Column names are matched exactly (case-sensitive).
        let (columns, min_fields) = lines.csv_header(BARO_COLUMNS, false)?;
        Ok(Self {
            lines,
            columns,
            min_fields,
            previous_t: None,
            done: false,
        })
    }

    /// The file name used in messages.
    pub fn file_name(&self) -> &str {
        self.lines.file()
    }

    /// The next measurement; `None` at the end of the file. After an error the reader can
    /// go on with the next line (skip policy), except after a read error, which ends it.
    pub fn next_sample(&mut self) -> Option<Result<BaroSample, ReplayError>> {
        if self.done {
            return None;
        }
        let line = match self.lines.next_data() {
            Ok(Some(line)) => line,
            Ok(None) => {
                self.done = true;
                return None;
            }
            Err(e) => {
                self.done = true;
                return Some(Err(e));
            }
        };
        let file = self.lines.file();
        let parsed = parse_fields::<2>(
            file,
            line,
            &self.lines.text,
            BARO_COLUMNS,
            self.min_fields,
            Some(&self.columns),
        );
        let [t, h] = match parsed {
            Ok(v) => v,
            Err(e) => return Some(Err(e)),
        };
        if t.is_nan() || t.abs() >= crate::replay::MAX_TIME_S {
            // Saturated nanoseconds would give every later sample the same time.
            return Some(Err(ReplayError::Malformed {
                file: file.to_string(),
                line,
                problem: format!("t = {t} s is beyond ±292 years (the nanosecond time base)"),
            }));
        }
        if let Some(previous) = self.previous_t
            && t <= previous
        {
            return Some(Err(ReplayError::TimeNotIncreasing {
                file: file.to_string(),
                line,
                t,
                previous,
            }));
        }
        self.previous_t = Some(t);
        Some(Ok(BaroSample {
            t_ns: (t * 1e9).round() as i64,
            height_m: h,
            line,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ErrorKind;

    fn reader(text: &str) -> Result<BaroReader<&[u8]>, ReplayError> {
        BaroReader::from_reader(text.as_bytes(), "baro.csv".into())
    }

    #[test]
    fn columns_in_any_order_with_extra_columns() {
        let mut r = reader("# c\n\nh_m,note,t\n101.5,x,2.25\n").unwrap();
        let s = r.next_sample().unwrap().unwrap();
        assert_eq!((s.t_ns, s.height_m, s.line), (2_250_000_000, 101.5, 4));
        assert!(r.next_sample().is_none());
    }

    #[test]
    fn errors_name_file_and_line_and_reading_goes_on() {
        let mut r = reader("t,h_m\n1.0,10\n1.5,abc\n0.9,11\n2.0,nan\n3.0,12\n").unwrap();
        assert!(r.next_sample().unwrap().is_ok());
        let e = r.next_sample().unwrap().unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Malformed);
        assert!(e.to_string().starts_with("baro.csv:3: "), "{e}");
        let e = r.next_sample().unwrap().unwrap_err();
        assert_eq!(e.kind(), ErrorKind::TimeNotIncreasing);
        assert_eq!(e.line(), Some(4));
        let e = r.next_sample().unwrap().unwrap_err();
        assert_eq!(e.kind(), ErrorKind::NonFinite);
        assert_eq!(r.next_sample().unwrap().unwrap().height_m, 12.0);
    }

    #[test]
    fn missing_header_column_is_a_header_error() {
        let e = reader("# only\nt,height\n1,2\n").err().unwrap();
        assert_eq!(e.kind(), ErrorKind::Header);
        assert!(e.to_string().starts_with("baro.csv:2: "), "{e}");
        assert_eq!(reader("").err().unwrap().kind(), ErrorKind::Header);
    }
}
