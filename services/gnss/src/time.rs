//! GPS time: integer nanoseconds since the GPS epoch (1980-01-06 00:00:00 GPST), the time
//! base of [`crate::GnssFix::t_gps_ns`] and of IMU files that carry GPS week and time of week.
//!
//! - [`week_tow_to_ns`] / [`ns_to_week_tow`]: GPS week and time of week.
//! - [`calendar_to_ns`]: a calendar date and time on the same continuous scale (as RTKLIB
//!   writes GPST, `2025/07/08 19:34:18.499`); [`parse_calendar`] reads that text exactly
//!   (decimal fraction to the nanosecond, no floating point).
//! - [`utc_to_gps_ns`]: UTC (a calendar time read on the UTC scale, e.g. NMEA) to GPS time by
//!   adding the leap seconds GPS − UTC, [`DEFAULT_LEAP_SECONDS`] = 18 unless configured.
//!
//! ```
//! use ins_gnss::time::{calendar_to_ns, week_tow_to_ns, ns_to_week_tow, NS_PER_S};
//!
//! // 2025-07-08 is a Tuesday: day 2 of GPS week 2374.
//! let t = calendar_to_ns(2025, 7, 8, 19, 34, 18 * NS_PER_S + 499_000_000).unwrap();
//! assert_eq!(ns_to_week_tow(t), (2374, 243_258_499_000_000));
//! assert_eq!(week_tow_to_ns(2374, 243_258.499).unwrap(), t);
//! ```

/// Nanoseconds per second.
pub const NS_PER_S: i64 = 1_000_000_000;
/// Nanoseconds per day.
pub const NS_PER_DAY: i64 = 86_400 * NS_PER_S;
/// Nanoseconds per GPS week.
pub const NS_PER_WEEK: i64 = 7 * NS_PER_DAY;

/// GPS − UTC in seconds since 2017-01-01 (the last leap second was inserted at the end of
/// 2016-12-31). It changes only when the IERS announces a leap second (Bulletin C); give the
/// current value through the readers' configuration if one has been added since.
pub const DEFAULT_LEAP_SECONDS: i32 = 18;

/// Days from 1970-01-01 to the GPS epoch 1980-01-06.
const GPS_EPOCH_DAYS_FROM_1970: i64 = 3657;

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's `days_from_civil`).
fn days_from_civil(year: i64, month: u32, day: u32) -> i64 {
    let y = if month <= 2 { year - 1 } else { year };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let m = i64::from(month);
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + i64::from(day) - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// The date of a day count since 1970-01-01 (inverse of `days_from_civil`).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let year = yoe + era * 400 + i64::from(month <= 2);
    (year, month, day)
}

/// Number of days in `month` of `year` (Gregorian), 0 for a month outside 1..=12.
pub fn days_in_month(year: i64, month: u32) -> u32 {
    match month {
        1 | 3 | 5 | 7 | 8 | 10 | 12 => 31,
        4 | 6 | 9 | 11 => 30,
        2 if (year % 4 == 0 && year % 100 != 0) || year % 400 == 0 => 29,
        2 => 28,
        _ => 0,
    }
}

/// A calendar date and time of day on a continuous scale (GPST, or UTC before
/// [`utc_to_gps_ns`]) to nanoseconds since 1980-01-06 00:00:00 of that scale.
///
/// `second_ns` is the seconds of the minute in nanoseconds (0 ≤ `second_ns` < 61 s: a leap
/// second 60 is accepted and simply counts on). `None` when a field is out of its range (the
/// year must be in 1900..=2200, well inside the ±292 years of nanoseconds in an `i64`).
pub fn calendar_to_ns(
    year: i64,
    month: u32,
    day: u32,
    hour: u32,
    minute: u32,
    second_ns: i64,
) -> Option<i64> {
    if !(1900..=2200).contains(&year)
        || !(1..=12).contains(&month)
        || day == 0
        || day > days_in_month(year, month)
        || hour > 23
        || minute > 59
        || !(0..61 * NS_PER_S).contains(&second_ns)
    {
        return None;
    }
    let days = days_from_civil(year, month, day) - GPS_EPOCH_DAYS_FROM_1970;
    let in_day = (i64::from(hour) * 3600 + i64::from(minute) * 60) * NS_PER_S + second_ns;
    days.checked_mul(NS_PER_DAY)?.checked_add(in_day)
}

/// The calendar date and time of `ns` since the GPS epoch:
/// (year, month, day, hour, minute, nanoseconds of the minute).
pub fn ns_to_calendar(ns: i64) -> (i64, u32, u32, u32, u32, i64) {
    let days = ns.div_euclid(NS_PER_DAY);
    let in_day = ns.rem_euclid(NS_PER_DAY);
    let (y, m, d) = civil_from_days(days + GPS_EPOCH_DAYS_FROM_1970);
    let minutes = in_day / (60 * NS_PER_S);
    (
        y,
        m,
        d,
        (minutes / 60) as u32,
        (minutes % 60) as u32,
        in_day % (60 * NS_PER_S),
    )
}

/// `ns` as RTKLIB writes a calendar time, `2025/07/08 19:34:18.499` (milliseconds; finer
/// digits are added when the time has them), for messages.
pub fn format_calendar(ns: i64) -> String {
    let (y, mo, d, h, mi, s_ns) = ns_to_calendar(ns);
    let (s, frac) = (s_ns / NS_PER_S, s_ns % NS_PER_S);
    if frac % 1_000_000 == 0 {
        format!(
            "{y:04}/{mo:02}/{d:02} {h:02}:{mi:02}:{s:02}.{:03}",
            frac / 1_000_000
        )
    } else {
        format!("{y:04}/{mo:02}/{d:02} {h:02}:{mi:02}:{s:02}.{frac:09}")
    }
}

/// GPS week and time of week \[s\] to nanoseconds since the GPS epoch (the time of week
/// rounded to the nearest nanosecond). `None` for a negative week, a time of week outside
/// `0 ≤ tow < 604800` or not finite.
pub fn week_tow_to_ns(week: i64, tow_s: f64) -> Option<i64> {
    if !(tow_s.is_finite() && (0.0..604_800.0).contains(&tow_s)) {
        return None;
    }
    week_tow_ns_to_ns(week, (tow_s * 1e9).round() as i64)
}

/// GPS week and time of week \[ns\] to nanoseconds since the GPS epoch; `None` when out of
/// range (as [`week_tow_to_ns`]).
pub fn week_tow_ns_to_ns(week: i64, tow_ns: i64) -> Option<i64> {
    if week < 0 || !(0..NS_PER_WEEK).contains(&tow_ns) {
        return None;
    }
    week.checked_mul(NS_PER_WEEK)?.checked_add(tow_ns)
}

/// Nanoseconds since the GPS epoch to (GPS week, time of week \[ns\]).
pub fn ns_to_week_tow(ns: i64) -> (i64, i64) {
    (ns.div_euclid(NS_PER_WEEK), ns.rem_euclid(NS_PER_WEEK))
}

/// A UTC time, as nanoseconds since 1980-01-06 00:00:00 counted on the UTC calendar (what
/// [`calendar_to_ns`] gives for a UTC date and time), to GPS time: GPS = UTC + leap seconds.
/// `leap_seconds` is GPS − UTC at that time ([`DEFAULT_LEAP_SECONDS`] since 2017).
pub fn utc_to_gps_ns(utc_ns: i64, leap_seconds: i32) -> i64 {
    utc_ns.saturating_add(i64::from(leap_seconds) * NS_PER_S)
}

/// Parse an unsigned decimal `digits[.fraction]` exactly into units of 10⁻⁹ (so `"18.499"`
/// gives 18 499 000 000). At most 9 fraction digits are used; further digits must be given
/// but are truncated. `None` for anything else (sign, exponent, empty, too large).
pub fn parse_decimal_ns(text: &str) -> Option<i64> {
    let (int, frac) = match text.split_once('.') {
        Some((i, f)) => (i, f),
        None => (text, ""),
    };
    if int.is_empty() && frac.is_empty() {
        return None;
    }
    if !int.bytes().chain(frac.bytes()).all(|b| b.is_ascii_digit()) || int.len() > 18 {
        return None;
    }
    let whole: i64 = if int.is_empty() { 0 } else { int.parse().ok()? };
    let mut f: i64 = 0;
    for k in 0..9 {
        let digit = frac.as_bytes().get(k).map_or(0, |b| i64::from(b - b'0'));
        f = f * 10 + digit;
    }
    whole.checked_mul(NS_PER_S)?.checked_add(f)
}

/// Parse RTKLIB's calendar time `yyyy/mm/dd` `hh:mm:ss.sss` (two fields) exactly into
/// nanoseconds since 1980-01-06 on the same scale. `Err` says what is wrong.
pub fn parse_calendar(date: &str, time: &str) -> Result<i64, String> {
    let bad = || format!("not a date and time yyyy/mm/dd hh:mm:ss.sss (\"{date} {time}\")");
    let mut d = date.split('/');
    let mut t = time.split(':');
    let (Some(y), Some(mo), Some(da), None) = (d.next(), d.next(), d.next(), d.next()) else {
        return Err(bad());
    };
    let (Some(h), Some(mi), Some(s), None) = (t.next(), t.next(), t.next(), t.next()) else {
        return Err(bad());
    };
    let int = |s: &str| -> Option<u32> {
        if s.is_empty() || s.len() > 4 || !s.bytes().all(|b| b.is_ascii_digit()) {
            None
        } else {
            s.parse().ok()
        }
    };
    let (Some(y), Some(mo), Some(da), Some(h), Some(mi), Some(s)) = (
        int(y),
        int(mo),
        int(da),
        int(h),
        int(mi),
        parse_decimal_ns(s),
    ) else {
        return Err(bad());
    };
    calendar_to_ns(i64::from(y), mo, da, h, mi, s)
        .ok_or_else(|| format!("date or time out of range (\"{date} {time}\")"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epoch_and_round_trips() {
        assert_eq!(calendar_to_ns(1980, 1, 6, 0, 0, 0), Some(0));
        assert_eq!(ns_to_calendar(0), (1980, 1, 6, 0, 0, 0));
        for ns in [
            -NS_PER_DAY,
            1,
            1_435_353_261_729_000_000,
            4_000_000_000_000_000_000,
        ] {
            let (y, mo, d, h, mi, s) = ns_to_calendar(ns);
            assert_eq!(calendar_to_ns(y, mo, d, h, mi, s), Some(ns));
        }
        assert_eq!(ns_to_week_tow(-1), (-1, NS_PER_WEEK - 1));
    }

    #[test]
    fn decimal_and_calendar_parsing() {
        assert_eq!(parse_decimal_ns("18.499"), Some(18_499_000_000));
        assert_eq!(parse_decimal_ns(".5"), Some(500_000_000));
        assert_eq!(parse_decimal_ns("1.0000000019"), Some(1_000_000_001));
        for bad in ["", ".", "-1", "1e3", "1.2.3", "+1", "99999999999999999999"] {
            assert_eq!(parse_decimal_ns(bad), None, "{bad}");
        }
        let t = parse_calendar("2025/07/08", "19:34:18.499").unwrap();
        assert_eq!(format_calendar(t), "2025/07/08 19:34:18.499");
        assert!(parse_calendar("2025/02/29", "00:00:00").is_err());
        assert!(parse_calendar("2024/02/29", "00:00:00").is_ok());
        assert!(parse_calendar("2025/07/08", "24:00:00").is_err());
        assert!(parse_calendar("2025-07-08", "19:34:18").is_err());
    }
}
