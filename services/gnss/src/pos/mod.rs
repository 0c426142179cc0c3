//! Streaming reader of RTKLIB `.pos` solution files.
//!
//! Layout: header lines start with `%`; the one whose first word is the time label (`GPST`,
//! `UTC` or `JST`) names the columns and so tells the layout:
//!
//! ```text
//! %  GPST          latitude(deg) longitude(deg)  height(m)   Q  ns   sdn(m)   sde(m)   sdu(m)  sdne(m)  sdeu(m)  sdun(m) age(s)  ratio  vn(m/s)  ve(m/s)  vu(m/s)  sdvn  sdve  sdvu  sdvne  sdveu  sdvun
//! 2025/07/08 19:34:18.499   40.0966268 -105.1474483  1601.4740   1  21   0.0099   0.0099   0.0100 ...
//! ```
//!
//! - Time: two fields, either the calendar form `yyyy/mm/dd hh:mm:ss.sss` or GPS `week tow`
//!   (told apart by the first data line: a `/` in the first field is the calendar form).
//!   `UTC` times become GPS time with [`GnssConfig::leap_seconds`]; `JST` is UTC + 9 h.
//! - Position: `latitude(deg) longitude(deg) height(m)` with `sdn sde sdu`, or
//!   `x-ecef(m) y-ecef(m) z-ecef(m)` with `sdx sdy sdz sdxy sdyz sdzx`, converted to WGS-84
//!   geodetic and its covariance rotated to ENU. The degrees-minutes-seconds form
//!   `latitude(d'")` and the ENU baseline form `e-baseline(m)` are refused by name.
//! - Columns are found by name, in any order (unknown columns are skipped); `Q` and `ns` may
//!   be written as `1.0000000`. Velocity `vn ve vu` (or `vx-ecef …`) and its σ `sdvn sdve
//!   sdvu` are optional, all three or none. Every data line must have as many fields as
//!   the header names (plus the two time fields).
//! - Epochs must be strictly increasing. `%` lines after the first data line are skipped.
//!
//! ```
//! use ins_gnss::{GnssConfig, PosReader, Quality};
//!
//! let text = "% GPST latitude(deg) longitude(deg) height(m) Q ns sdn(m) sde(m) sdu(m)\n\
//!             2374 243258.499 40.0966268 -105.1474483 1601.474 1 21 0.0099 0.0099 0.01\n";
//! let mut pos = PosReader::from_reader(text.as_bytes(), "drive.pos", GnssConfig::default())?;
//! let fix = pos.next().unwrap()?;
//! assert_eq!(fix.gpst_calendar(), "2025/07/08 19:34:18.499");
//! assert_eq!((fix.quality, fix.satellites, fix.line), (Quality::Fixed, Some(21), 2));
//! assert!(pos.next().is_none());
//! # Ok::<(), ins_gnss::GnssError>(())
//! ```

mod ecef;
mod layout;

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::Path;

use crate::config::GnssConfig;
use crate::error::{At, GnssError};
use crate::fix::{GnssFix, GnssVelocity, Quality};
use crate::lines::{BoundedLines, Line, too_long};
use crate::time::{NS_PER_S, parse_calendar, parse_decimal_ns, utc_to_gps_ns, week_tow_ns_to_ns};
use layout::{Layout, PositionForm, TimeScale};

/// How the first two fields give the time (from the first data line).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum TimeForm {
    Calendar,
    WeekTow,
}

/// A line read ahead while looking for the header.
enum Pending {
    None,
    Data(u64),
    TooLong(u64, u64),
}

/// Streaming reader of an RTKLIB `.pos` file: an iterator of `Result<GnssFix, GnssError>`
/// (see the module docs). After an error it goes on with the next line, except after a read
/// error, which ends it.
pub struct PosReader<R> {
    lines: BoundedLines<R>,
    layout: Layout,
    config: GnssConfig,
    time_form: Option<TimeForm>,
    pending: Pending,
    previous_ns: Option<i64>,
    epochs: u64,
    /// Data lines seen (parsed or not).
    data_lines: u64,
    done: bool,
}

impl PosReader<BufReader<File>> {
    /// Open `path` and read its header.
    pub fn open(path: impl AsRef<Path>, config: GnssConfig) -> Result<Self, GnssError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let file = File::open(path).map_err(|source| GnssError::Io {
            file: name.clone(),
            line: None,
            source,
        })?;
        Self::from_reader(BufReader::with_capacity(1 << 16, file), name, config)
    }
}

impl<R: BufRead> PosReader<R> {
    /// Read the header from `reader`; `name` is used in messages.
    pub fn from_reader(
        reader: R,
        name: impl Into<String>,
        config: GnssConfig,
    ) -> Result<Self, GnssError> {
        let mut lines = BoundedLines::new(reader, name.into());
        let mut layout = None;
        let pending = loop {
            match lines.next_line()? {
                None => break Pending::None,
                Some(Line::TooLong(no, n)) => break Pending::TooLong(no, n),
                Some(Line::Text(no)) => {
                    if lines.text.is_empty() {
                        continue;
                    }
                    let Some(rest) = lines.text.strip_prefix('%') else {
                        break Pending::Data(no);
                    };
                    if layout::is_column_header(rest) {
                        let at = At {
                            file: lines.file(),
                            line: no,
                        };
                        layout = Some(layout::parse_header(at, rest)?);
                    }
                }
            }
        };
        let Some(layout) = layout else {
            return Err(GnssError::Header {
                file: lines.file().to_string(),
                line: lines.last_line(),
                problem: "no column header line (`%  GPST latitude(deg) longitude(deg) \
                          height(m) Q ns sdn(m) sde(m) sdu(m) …`) before the data"
                    .into(),
            });
        };
        Ok(Self {
            lines,
            layout,
            config,
            time_form: None,
            pending,
            previous_ns: None,
            epochs: 0,
            data_lines: 0,
            done: false,
        })
    }

    /// The input name used in messages.
    pub fn file_name(&self) -> &str {
        self.lines.file()
    }

    /// Epochs yielded so far.
    pub fn epochs(&self) -> u64 {
        self.epochs
    }

    /// Whether the file gives velocities.
    pub fn has_velocity(&self) -> bool {
        self.layout.velocity.is_some()
    }

    /// The next data line (number, or a too-long line's error); `None` at the end.
    fn next_data(&mut self) -> Option<Result<u64, GnssError>> {
        match std::mem::replace(&mut self.pending, Pending::None) {
            Pending::Data(no) => return Some(Ok(no)),
            Pending::TooLong(no, n) => return Some(Err(too_long(self.lines.file(), no, n))),
            Pending::None => {}
        }
        loop {
            match self.lines.next_line() {
                Err(e) => {
                    self.done = true;
                    return Some(Err(e));
                }
                Ok(None) => return None,
                Ok(Some(Line::TooLong(no, n))) => {
                    return Some(Err(too_long(self.lines.file(), no, n)));
                }
                Ok(Some(Line::Text(no))) => {
                    if !(self.lines.text.is_empty() || self.lines.text.starts_with('%')) {
                        return Some(Ok(no));
                    }
                }
            }
        }
    }

    fn parse_line(&mut self, no: u64) -> Result<GnssFix, GnssError> {
        let at = At {
            file: self.lines.file(),
            line: no,
        };
        let layout = &self.layout;
        let fields: Vec<&str> = self.lines.text.split_whitespace().collect();
        if fields.len() != layout.columns + 2 {
            return Err(at.malformed(
                "line",
                format!(
                    "{} fields, expected {} (time, then {})",
                    fields.len(),
                    layout.columns + 2,
                    layout.names.join(" ")
                ),
            ));
        }
        let form = *self.time_form.get_or_insert(if fields[0].contains('/') {
            TimeForm::Calendar
        } else {
            TimeForm::WeekTow
        });
        let t_gps_ns = parse_time(at, form, layout.scale, &self.config, fields[0], fields[1])?;
        let v = &fields[2..];
        let q = at.count("Q", v[layout.q], 255)?;
        let ns = at.count("ns", v[layout.ns], u32::from(u16::MAX))?;
        let optional =
            |i: Option<usize>, name: &str| i.map(|i| at.non_negative(name, v[i])).transpose();
        let (latitude_rad, longitude_rad, height_m, sigma_enu_m, velocity) = match layout.form {
            PositionForm::Llh => llh_fields(at, layout, v)?,
            PositionForm::Ecef => ecef_fields(at, layout, v)?,
        };
        let fix = GnssFix {
            t_gps_ns,
            latitude_rad,
            longitude_rad,
            height_m,
            sigma_enu_m: Some(sigma_enu_m),
            velocity,
            quality: Quality::from_rtklib(q as u8),
            satellites: Some(ns as u16),
            age_s: optional(layout.age, "age")?,
            ratio: optional(layout.ratio, "ratio")?,
            line: no,
        };
        if let Some(previous) = self.previous_ns
            && t_gps_ns <= previous
        {
            return Err(GnssError::TimeNotIncreasing {
                file: at.file.to_string(),
                line: no,
                t_gps_ns,
                previous_gps_ns: previous,
            });
        }
        self.previous_ns = Some(t_gps_ns);
        Ok(fix)
    }
}

impl<R: BufRead> Iterator for PosReader<R> {
    type Item = Result<GnssFix, GnssError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let next = self.next_data();
        if matches!(next, Some(Ok(_)) | Some(Err(GnssError::Malformed { .. }))) {
            self.data_lines += 1;
        }
        let no = match next {
            Some(Ok(no)) => no,
            Some(Err(e)) => return Some(Err(e)),
            None => {
                self.done = true;
                if self.data_lines == 0 {
                    return Some(Err(GnssError::Header {
                        file: self.lines.file().to_string(),
                        line: self.lines.last_line(),
                        problem: "no epochs in the file".into(),
                    }));
                }
                return None;
            }
        };
        let fix = self.parse_line(no);
        if fix.is_ok() {
            self.epochs += 1;
        }
        Some(fix)
    }
}

impl<R: BufRead> std::iter::FusedIterator for PosReader<R> {}

/// The two time fields to GPS ns.
fn parse_time(
    at: At<'_>,
    form: TimeForm,
    scale: TimeScale,
    config: &GnssConfig,
    a: &str,
    b: &str,
) -> Result<i64, GnssError> {
    let t = match form {
        TimeForm::Calendar => parse_calendar(a, b).map_err(|p| at.malformed("time", p))?,
        TimeForm::WeekTow => {
            let week: i64 = a
                .parse()
                .ok()
                .filter(|w| (0..=10_000).contains(w))
                .ok_or_else(|| {
                    at.malformed(
                        "week",
                        format!(
                            "not a GPS week in 0..=10000 (\"{}\")",
                            crate::error::clip(a)
                        ),
                    )
                })?;
            let tow = parse_decimal_ns(b).ok_or_else(|| {
                at.malformed(
                    "tow",
                    format!("not a time of week (\"{}\")", crate::error::clip(b)),
                )
            })?;
            week_tow_ns_to_ns(week, tow)
                .ok_or_else(|| at.out_of_range("tow", format!("{b} s is beyond one week")))?
        }
    };
    Ok(match scale {
        TimeScale::Gpst => t,
        TimeScale::Utc => utc_to_gps_ns(t, config.leap_seconds),
        TimeScale::Jst => utc_to_gps_ns(t - 9 * 3600 * NS_PER_S, config.leap_seconds),
    })
}

type Position = (f64, f64, f64, [f64; 3], Option<GnssVelocity>);

/// Three non-negative σ at `idx`.
fn sigmas(at: At<'_>, layout: &Layout, v: &[&str], idx: [usize; 3]) -> Result<[f64; 3], GnssError> {
    let name = |i: usize| layout.names[idx[i]].as_str();
    Ok([
        at.non_negative(name(0), v[idx[0]])?,
        at.non_negative(name(1), v[idx[1]])?,
        at.non_negative(name(2), v[idx[2]])?,
    ])
}

/// Three numbers at `idx`.
fn triple(at: At<'_>, layout: &Layout, v: &[&str], idx: [usize; 3]) -> Result<[f64; 3], GnssError> {
    let name = |i: usize| layout.names[idx[i]].as_str();
    Ok([
        at.number(name(0), v[idx[0]])?,
        at.number(name(1), v[idx[1]])?,
        at.number(name(2), v[idx[2]])?,
    ])
}

fn llh_fields(at: At<'_>, layout: &Layout, v: &[&str]) -> Result<Position, GnssError> {
    let [lat, lon, h] = triple(at, layout, v, layout.position)?;
    if lat.abs() > 90.0 {
        return Err(at.out_of_range("latitude", format!("{lat}° is beyond ±90°")));
    }
    if lon.abs() > 180.0 {
        return Err(at.out_of_range("longitude", format!("{lon}° is beyond ±180°")));
    }
    let [sdn, sde, sdu] = sigmas(at, layout, v, layout.sigma)?;
    let velocity = match layout.velocity {
        None => None,
        Some(idx) => {
            let [vn, ve, vu] = triple(at, layout, v, idx)?;
            let sigma = match layout.velocity_sigma {
                Some(idx) => {
                    let [n, e, u] = sigmas(at, layout, v, idx)?;
                    Some([e, n, u])
                }
                None => None,
            };
            Some(GnssVelocity {
                enu_mps: [ve, vn, vu],
                has_up: true,
                sigma_enu_mps: sigma,
            })
        }
    };
    Ok((
        lat.to_radians(),
        lon.to_radians(),
        h,
        [sde, sdn, sdu],
        velocity,
    ))
}

fn ecef_fields(at: At<'_>, layout: &Layout, v: &[&str]) -> Result<Position, GnssError> {
    let r = triple(at, layout, v, layout.position)?;
    let radius = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    if !(6.0e6..=1.0e8).contains(&radius) {
        return Err(at.out_of_range(
            "x-ecef",
            format!("the point is {radius:.0} m from the Earth's centre, not near its surface"),
        ));
    }
    let (lat, lon, h) = ecef::ecef_to_geodetic(r);
    let rows = ecef::enu_rows(lat, lon);
    let signed = |idx: Option<[usize; 3]>| -> Result<[f64; 3], GnssError> {
        idx.map_or(Ok([0.0; 3]), |idx| triple(at, layout, v, idx))
    };
    let sd = sigmas(at, layout, v, layout.sigma)?;
    let sigma = ecef::enu_sigma(&rows, sd, signed(layout.sigma_cross)?);
    let velocity = match layout.velocity {
        None => None,
        Some(idx) => {
            let vel = ecef::rotate(&rows, triple(at, layout, v, idx)?);
            let sigma = match layout.velocity_sigma {
                Some(idx) => {
                    let sd = sigmas(at, layout, v, idx)?;
                    Some(ecef::enu_sigma(
                        &rows,
                        sd,
                        signed(layout.velocity_sigma_cross)?,
                    ))
                }
                None => None,
            };
            Some(GnssVelocity {
                enu_mps: vel,
                has_up: true,
                sigma_enu_mps: sigma,
            })
        }
    };
    Ok((lat, lon, h, sigma, velocity))
}
