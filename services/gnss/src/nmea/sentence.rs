//! NMEA 0183 framing (`$`, address, checksum) and the fields of GGA, RMC, VTG and GST.

use crate::config::CalendarDate;
use crate::error::{At, GnssError, clip};
use crate::fix::Quality;
use crate::time::{NS_PER_DAY, NS_PER_S, parse_decimal_ns};

/// Metres per second in one knot.
const KNOT_MPS: f64 = 1852.0 / 3600.0;

/// The sentence types read; others are counted and ignored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kind {
    Gga,
    Rmc,
    Vtg,
    Gst,
    Other,
}

/// What a line is.
pub(crate) enum Framing<'a> {
    /// Not an NMEA sentence (no `$`, not printable ASCII, no valid address); the reason.
    NotNmea(&'static str),
    /// The checksum does not match.
    BadChecksum { given: &'a str, computed: u8 },
    /// A sentence: its type and the fields after the address.
    Sentence { kind: Kind, fields: Vec<&'a str> },
}

/// XOR of the bytes (the NMEA checksum of the text between `$` and `*`).
pub fn checksum(body: &[u8]) -> u8 {
    body.iter().fold(0, |c, b| c ^ b)
}

/// Split a line (already trimmed) into a sentence.
pub(crate) fn frame(line: &[u8]) -> Framing<'_> {
    let Some(rest) = line.strip_prefix(b"$") else {
        return Framing::NotNmea("does not start with `$`");
    };
    if !rest.iter().all(|b| (0x20..0x7f).contains(b)) {
        return Framing::NotNmea("not printable ASCII");
    }
    // Printable ASCII: valid UTF-8.
    let rest = std::str::from_utf8(rest).unwrap_or("");
    let (body, given) = match rest.split_once('*') {
        Some((body, given)) => (body, Some(given)),
        None => (rest, None),
    };
    if body.contains('$') {
        return Framing::NotNmea("a second `$` inside the sentence");
    }
    if let Some(given) = given {
        let computed = checksum(body.as_bytes());
        let ok = given.len() == 2 && u8::from_str_radix(given, 16).is_ok_and(|c| c == computed);
        if !ok {
            return Framing::BadChecksum { given, computed };
        }
    }
    let mut fields = body.split(',');
    let address = fields.next().unwrap_or("");
    let valid_address = address.len() >= 3
        && address.len() <= 6
        && address
            .bytes()
            .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit());
    if !valid_address {
        return Framing::NotNmea("no valid address field (talker and sentence type)");
    }
    let kind = if address.len() != 5 || address.starts_with('P') {
        Kind::Other
    } else {
        match &address[2..] {
            "GGA" => Kind::Gga,
            "RMC" => Kind::Rmc,
            "VTG" => Kind::Vtg,
            "GST" => Kind::Gst,
            _ => Kind::Other,
        }
    };
    Framing::Sentence {
        kind,
        fields: fields.collect(),
    }
}

/// A GGA sentence.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Gga {
    pub(crate) tod_ns: i64,
    /// `None`: quality 0, no fix (the position fields are not read).
    pub(crate) fix: Option<GgaFix>,
}

/// The position of a GGA with a fix.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct GgaFix {
    pub(crate) lat_rad: f64,
    pub(crate) lon_rad: f64,
    /// MSL altitude + geoid separation (0 when the separation is empty).
    pub(crate) height_m: f64,
    pub(crate) separation_given: bool,
    pub(crate) quality: Quality,
    pub(crate) satellites: Option<u16>,
    pub(crate) age_s: Option<f64>,
}

/// An RMC sentence.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Rmc {
    pub(crate) tod_ns: i64,
    pub(crate) date: Option<CalendarDate>,
    /// East, north [m/s], when the status is `A` and speed and course are given.
    pub(crate) velocity: Option<[f64; 2]>,
}

/// A GST sentence: σ east, north, up \[m\] when given.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Gst {
    pub(crate) tod_ns: i64,
    pub(crate) sigma_enu: Option<[f64; 3]>,
}

/// Field `i`, or empty when the sentence is shorter.
fn field<'a>(f: &[&'a str], i: usize) -> &'a str {
    f.get(i).copied().unwrap_or("")
}

fn need(at: At<'_>, what: &str, f: &[&str], n: usize) -> Result<(), GnssError> {
    if f.len() < n {
        return Err(at.malformed(
            what,
            // Counted with the address, as a reader counts them.
            format!("{} fields, expected at least {}", f.len() + 1, n + 1),
        ));
    }
    Ok(())
}

/// UTC time of day `hhmmss[.sss]` \[ns\].
pub(crate) fn time_of_day(at: At<'_>, name: &str, text: &str) -> Result<i64, GnssError> {
    let bad = || at.malformed(name, format!("not a time hhmmss.sss (\"{}\")", clip(text)));
    let digits = text.as_bytes();
    if digits.len() < 6 || !digits[..6].iter().all(u8::is_ascii_digit) {
        return Err(bad());
    }
    let two = |i: usize| i64::from(digits[i] - b'0') * 10 + i64::from(digits[i + 1] - b'0');
    let (h, m, s) = (two(0), two(2), two(4));
    let frac = match &text[6..] {
        "" => 0,
        f if f.starts_with('.') => parse_decimal_ns(f).ok_or_else(bad)?,
        _ => return Err(bad()),
    };
    if h > 23 || m > 59 || s > 60 {
        return Err(at.out_of_range(name, format!("{text} is not a time of day")));
    }
    let t = (h * 3600 + m * 60 + s) * NS_PER_S + frac;
    debug_assert!(t < NS_PER_DAY + NS_PER_S);
    Ok(t)
}

/// `ddmm.mmm` / `dddmm.mmm` with its hemisphere letter, to radians.
fn angle(at: At<'_>, name: &str, text: &str, hemi: &str, max_deg: f64) -> Result<f64, GnssError> {
    let v = at.number(name, text)?;
    if v < 0.0 {
        return Err(at.out_of_range(
            name,
            format!("{v} is negative (the sign is the hemisphere letter)"),
        ));
    }
    let deg = (v / 100.0).floor();
    let min = v - deg * 100.0;
    if min >= 60.0 {
        return Err(at.out_of_range(
            name,
            format!("{min} minutes is not below 60 (\"{}\")", clip(text)),
        ));
    }
    let value = deg + min / 60.0;
    if value > max_deg {
        return Err(at.out_of_range(name, format!("{value}° is beyond ±{max_deg}°")));
    }
    let (plus, minus) = if max_deg == 90.0 {
        ("N", "S")
    } else {
        ("E", "W")
    };
    let sign = match hemi {
        h if h == plus => 1.0,
        h if h == minus => -1.0,
        _ => {
            return Err(at.malformed(
                &format!("{name} hemisphere"),
                format!("\"{}\" is not {plus} or {minus}", clip(hemi)),
            ));
        }
    };
    Ok((sign * value).to_radians())
}

/// GGA: time, lat, N/S, lon, E/W, quality, satellites, HDOP, altitude, M, separation, M, age, station.
pub(crate) fn gga(at: At<'_>, f: &[&str]) -> Result<Gga, GnssError> {
    need(at, "GGA", f, 6)?;
    let tod_ns = time_of_day(at, "GGA time", f[0])?;
    let q = at.count("GGA quality", f[5], 9)?;
    let Some(quality) = Quality::from_nmea_gga(q as u8) else {
        return Ok(Gga { tod_ns, fix: None });
    };
    need(at, "GGA", f, 9)?;
    let lat_rad = angle(at, "GGA latitude", f[1], f[2], 90.0)?;
    let lon_rad = angle(at, "GGA longitude", f[3], f[4], 180.0)?;
    let satellites = match f[6] {
        "" => None,
        s => Some(at.count("GGA satellites", s, u32::from(u16::MAX))? as u16),
    };
    let altitude = at.number("GGA altitude", f[8])?;
    let separation = match field(f, 10) {
        "" => None,
        s => Some(at.number("GGA geoid separation", s)?),
    };
    let age_s = match field(f, 12) {
        "" => None,
        s => Some(at.non_negative("GGA age", s)?),
    };
    Ok(Gga {
        tod_ns,
        fix: Some(GgaFix {
            lat_rad,
            lon_rad,
            height_m: altitude + separation.unwrap_or(0.0),
            separation_given: separation.is_some(),
            quality,
            satellites,
            age_s,
        }),
    })
}

/// Speed [m/s] and course [deg true] to east, north; `None` when the course is empty and
/// the speed is not zero.
fn over_ground(
    at: At<'_>,
    what: &str,
    speed: f64,
    course: &str,
) -> Result<Option<[f64; 2]>, GnssError> {
    if course.is_empty() {
        return Ok((speed == 0.0).then_some([0.0, 0.0]));
    }
    let c = at.number(&format!("{what} course"), course)?;
    if !(0.0..=360.0).contains(&c) {
        return Err(at.out_of_range(&format!("{what} course"), format!("{c}° is not in 0..360°")));
    }
    let (s, co) = c.to_radians().sin_cos();
    Ok(Some([speed * s, speed * co]))
}

/// RMC: time, status, lat, N/S, lon, E/W, speed \[kn\], course, date `ddmmyy`, ….
pub(crate) fn rmc(at: At<'_>, f: &[&str]) -> Result<Rmc, GnssError> {
    need(at, "RMC", f, 9)?;
    let tod_ns = time_of_day(at, "RMC time", f[0])?;
    let date = match f[8] {
        "" => None,
        d => Some(ddmmyy(at, d)?),
    };
    let velocity = match (f[1], f[6]) {
        ("A", speed) if !speed.is_empty() => {
            let speed = at.non_negative("RMC speed", speed)? * KNOT_MPS;
            over_ground(at, "RMC", speed, f[7])?
        }
        ("A" | "V" | "", _) => None,
        (other, _) => {
            return Err(at.malformed("RMC status", format!("\"{}\" is not A or V", clip(other))));
        }
    };
    Ok(Rmc {
        tod_ns,
        date,
        velocity,
    })
}

fn ddmmyy(at: At<'_>, d: &str) -> Result<CalendarDate, GnssError> {
    let b = d.as_bytes();
    if b.len() != 6 || !b.iter().all(u8::is_ascii_digit) {
        return Err(at.malformed("RMC date", format!("not a date ddmmyy (\"{}\")", clip(d))));
    }
    let two = |i: usize| u32::from(b[i] - b'0') * 10 + u32::from(b[i + 1] - b'0');
    let yy = i64::from(two(4));
    let year = if yy >= 80 { 1900 + yy } else { 2000 + yy };
    CalendarDate::new(year, two(2), two(0))
        .ok_or_else(|| at.out_of_range("RMC date", format!("{d} is not a date")))
}

/// VTG: course true, T, course magnetic, M, speed \[kn\], N, speed \[km/h\], K, mode.
/// East, north [m/s], or `None` (mode `N`, or no speed).
pub(crate) fn vtg(at: At<'_>, f: &[&str]) -> Result<Option<[f64; 2]>, GnssError> {
    need(at, "VTG", f, 7)?;
    if field(f, 8) == "N" {
        return Ok(None);
    }
    let speed = match (f[6], f[4]) {
        ("", "") => return Ok(None),
        ("", kn) => at.non_negative("VTG speed", kn)? * KNOT_MPS,
        (kmh, _) => at.non_negative("VTG speed", kmh)? / 3.6,
    };
    over_ground(at, "VTG", speed, f[0])
}

/// GST: time, RMS, σ major, σ minor, orientation, σ latitude, σ longitude, σ altitude \[m\].
pub(crate) fn gst(at: At<'_>, f: &[&str]) -> Result<Gst, GnssError> {
    need(at, "GST", f, 8)?;
    let tod_ns = time_of_day(at, "GST time", f[0])?;
    let sigma_enu = match (f[5], f[6], f[7]) {
        ("", _, _) | (_, "", _) | (_, _, "") => None,
        (n, e, u) => Some([
            at.non_negative("GST longitude sigma", e)?,
            at.non_negative("GST latitude sigma", n)?,
            at.non_negative("GST altitude sigma", u)?,
        ]),
    };
    Ok(Gst { tod_ns, sigma_enu })
}
