//! The RTKLIB `.pos` reader on the shared car drive (`/work/shared/data/gnss-drive`) and on
//! small hand-written files: every layout it supports and every kind of bad line.

use ins_gnss::time::{NS_PER_S, NS_PER_WEEK};
use ins_gnss::{
    GnssConfig, GnssError, GnssErrorKind, GnssFix, GnssFormat, GnssReader, PosReader, Quality,
};

const DRIVE: &str = "/work/shared/data/gnss-drive";

fn drive(name: &str) -> String {
    format!("{DRIVE}/{name}")
}

/// Days from 1980-01-06 to `y-m-d`, counted day by day through the calendar (independent of
/// the crate's `days_from_civil`).
fn days_since_gps_epoch(y: i64, m: u32, d: u32) -> i64 {
    let leap = |y: i64| (y % 4 == 0 && y % 100 != 0) || y % 400 == 0;
    let month_len = |y: i64, m: u32| match m {
        2 if leap(y) => 29,
        2 => 28,
        4 | 6 | 9 | 11 => 30,
        _ => 31,
    };
    let (mut yy, mut mm, mut dd, mut n) = (1980, 1, 6, 0);
    while (yy, mm, dd) != (y, m, d) {
        n += 1;
        dd += 1;
        if dd > month_len(yy, mm) {
            dd = 1;
            mm += 1;
            if mm > 12 {
                mm = 1;
                yy += 1;
            }
        }
    }
    n
}

/// The fields of the first and last data lines of a file, split by whitespace.
fn first_and_last_data_lines(path: &str) -> (Vec<String>, Vec<String>) {
    let text = std::fs::read_to_string(path).unwrap();
    let data: Vec<&str> = text
        .lines()
        .filter(|l| !l.starts_with('%') && !l.trim().is_empty())
        .collect();
    let split = |l: &str| l.split_whitespace().map(String::from).collect();
    (split(data[0]), split(data[data.len() - 1]))
}

fn num(s: &str) -> f64 {
    s.parse().unwrap()
}

/// A fix against the fields of its line: `date time lat lon h Q ns sdn sde sdu sdne sdeu
/// sdun age ratio vn ve vu sdvn sdve sdvu …`.
fn check_against_text(fix: &GnssFix, f: &[String]) {
    assert_eq!(fix.gpst_calendar(), format!("{} {}", f[0], f[1]));
    assert!((fix.latitude_deg() - num(&f[2])).abs() < 1e-12);
    assert!((fix.longitude_deg() - num(&f[3])).abs() < 1e-12);
    assert_eq!(fix.height_m, num(&f[4]));
    assert_eq!(fix.quality, Quality::from_rtklib(num(&f[5]) as u8));
    assert_eq!(fix.satellites, Some(num(&f[6]) as u16));
    assert_eq!(fix.sigma_enu_m, Some([num(&f[8]), num(&f[7]), num(&f[9])]));
    assert_eq!(fix.age_s, Some(num(&f[13])));
    assert_eq!(fix.ratio, Some(num(&f[14])));
    let v = fix.velocity.unwrap();
    // The file's columns are vn, ve, vu; the fix is east, north, up.
    assert_eq!(v.enu_mps, [num(&f[16]), num(&f[15]), num(&f[17])]);
    assert!(v.has_up);
    assert_eq!(
        v.sigma_enu_mps,
        Some([num(&f[19]), num(&f[18]), num(&f[20])])
    );
}

#[test]
fn shared_drive_pos_as_written() {
    let path = drive("gnss.pos");
    assert_eq!(GnssFormat::detect(&path).unwrap(), GnssFormat::RtklibPos);
    let fixes: Vec<GnssFix> = GnssReader::open(&path, None, GnssConfig::default())
        .unwrap()
        .map(|f| f.unwrap())
        .collect();
    assert_eq!(fixes.len(), 2197);
    let count = |q: Quality| fixes.iter().filter(|f| f.quality == q).count();
    assert_eq!((count(Quality::Fixed), count(Quality::Float)), (2189, 8));
    let (first, last) = first_and_last_data_lines(&path);
    check_against_text(&fixes[0], &first);
    check_against_text(&fixes[2196], &last);
    assert_eq!((fixes[0].line, fixes[2196].line), (2, 2198));
    // 4 Hz, strictly increasing.
    for w in fixes.windows(2) {
        let dt = w[1].t_gps_ns - w[0].t_gps_ns;
        assert!(
            dt > 0 && dt % 250_000_000 == 0,
            "{dt} ns at line {}",
            w[1].line
        );
    }
    // 2025-07-08 is GPS week 2374; the time of week from the calendar, day by day.
    let days = days_since_gps_epoch(2025, 7, 8);
    assert_eq!(days / 7, 2374);
    let tow_ns =
        (days % 7) * 86_400 * NS_PER_S + ((19 * 60 + 34) * 60 + 18) * NS_PER_S + 499_000_000;
    assert_eq!(tow_ns, 243_258_499_000_000);
    assert_eq!(fixes[0].t_gps_ns, 2374 * NS_PER_WEEK + tow_ns);
    // On the IMU file's scale (gps_week, gps_tow_s): its first row, week 2374 tow 243261.854,
    // is 3.355 s after the first fix.
    let imu_first = 2374 * NS_PER_WEEK + 243_261_854_000_000;
    assert_eq!(imu_first - fixes[0].t_gps_ns, 3_355_000_000);
}

fn read(text: &str) -> Result<Vec<Result<GnssFix, GnssError>>, GnssError> {
    read_with(text, GnssConfig::default())
}

fn read_with(text: &str, config: GnssConfig) -> Result<Vec<Result<GnssFix, GnssError>>, GnssError> {
    Ok(PosReader::from_reader(text.as_bytes(), "x.pos", config)?.collect())
}

const HEAD: &str = "% program : RTKLIB\n%  GPST latitude(deg) longitude(deg) height(m) Q ns sdn(m) sde(m) sdu(m) sdne(m) sdeu(m) sdun(m) age(s) ratio\n";

fn line(time: &str, lat: &str) -> String {
    format!("{time} {lat} -105.1 1600.0 2 9 0.1 0.2 0.3 0 0 0 1.5 3.2\n")
}

#[test]
fn week_tow_utc_and_no_velocity() {
    let head = HEAD.replace("GPST", "UTC");
    let text = format!("{head}{}", line("2374 243240.499", "40.0"));
    let fixes = read(&text).unwrap();
    let fix = fixes[0].as_ref().unwrap();
    // UTC + 18 s = GPST.
    assert_eq!(fix.gpst_calendar(), "2025/07/08 19:34:18.499");
    assert_eq!(fix.quality, Quality::Float);
    assert_eq!(fix.velocity, None);
    assert_eq!(fix.sigma_enu_m, Some([0.2, 0.1, 0.3]));
    assert_eq!((fix.age_s, fix.ratio), (Some(1.5), Some(3.2)));
    let config = GnssConfig {
        leap_seconds: 17,
        ..GnssConfig::default()
    };
    let fix = read_with(&text, config).unwrap().remove(0).unwrap();
    assert_eq!(fix.gpst_calendar(), "2025/07/08 19:34:17.499");
}

#[test]
fn ecef_form() {
    // The first epoch of the drive, converted to ECEF by the forward formula.
    let (lat, lon, h) = (
        40.0966268f64.to_radians(),
        (-105.1474483f64).to_radians(),
        1601.474,
    );
    let (a, f) = (6378137.0, 1.0 / 298.257223563);
    let e2 = f * (2.0 - f);
    let n = a / (1.0 - e2 * lat.sin().powi(2)).sqrt();
    let r = [
        (n + h) * lat.cos() * lon.cos(),
        (n + h) * lat.cos() * lon.sin(),
        (n * (1.0 - e2) + h) * lat.sin(),
    ];
    let text = format!(
        "%  GPST x-ecef(m) y-ecef(m) z-ecef(m) Q ns sdx(m) sdy(m) sdz(m) sdxy(m) sdyz(m) sdzx(m) age(s) ratio vx-ecef(m/s) vy-ecef(m/s) vz-ecef(m/s) sdvx sdvy sdvz sdvxy sdvyz sdvzx\n\
         2025/07/08 19:34:18.499 {:.4} {:.4} {:.4} 1 21 0.01 0.01 0.01 0 0 0 0 0 0 0 0 0.05 0.05 0.05 0 0 0\n",
        r[0], r[1], r[2]
    );
    let fix = read(&text).unwrap().remove(0).unwrap();
    assert!((fix.latitude_rad - lat).abs() < 1e-10);
    assert!((fix.longitude_rad - lon).abs() < 1e-10);
    assert!((fix.height_m - h).abs() < 1e-3);
    let s = fix.sigma_enu_m.unwrap();
    assert!(s.iter().all(|x| (x - 0.01).abs() < 1e-9), "{s:?}");
    let v = fix.velocity.unwrap();
    assert!(v.enu_mps.iter().all(|x| x.abs() < 1e-12));
}

/// The error of the one data line `bad` after `HEAD` and a good line.
fn error_of(bad: &str) -> GnssError {
    let text = format!(
        "{HEAD}{}{bad}\n{}",
        line("2025/07/08 19:34:18.499", "40.0"),
        line("2025/07/08 19:34:19.499", "40.0")
    );
    let items = read(&text).unwrap();
    assert_eq!(items.len(), 3, "{items:?}");
    assert!(
        items[0].is_ok() && items[2].is_ok(),
        "reading goes on after the error: {items:?}"
    );
    let e = items.into_iter().nth(1).unwrap().unwrap_err();
    assert_eq!(e.line(), Some(4), "{e}");
    e
}

#[test]
fn bad_lines_name_line_and_field() {
    let t = "2025/07/08 19:34:18.999";
    let cases: Vec<(String, GnssErrorKind, &str)> = vec![
        (
            line(t, "4O.09"),
            GnssErrorKind::Malformed,
            "x.pos:4: latitude: not a number (\"4O.09\")",
        ),
        (
            line(t, "nan"),
            GnssErrorKind::NonFinite,
            "x.pos:4: latitude: not finite (\"nan\")",
        ),
        (
            line(t, "inf"),
            GnssErrorKind::NonFinite,
            "x.pos:4: latitude: not finite",
        ),
        (
            line(t, "95.1"),
            GnssErrorKind::OutOfRange,
            "x.pos:4: latitude: 95.1° is beyond ±90°",
        ),
        (
            line("2025/07/08 19:34:18.499", "40"),
            GnssErrorKind::TimeNotIncreasing,
            "x.pos:4: time not increasing (2025/07/08 19:34:18.499 GPST after 2025/07/08 19:34:18.499 GPST)",
        ),
        (
            line("2025/07/08 19:34:61.0", "40"),
            GnssErrorKind::Malformed,
            "x.pos:4: time: date or time out of range",
        ),
        (
            line("2025/13/08 19:34:18.9", "40"),
            GnssErrorKind::Malformed,
            "x.pos:4: time: date or time out of range",
        ),
        (
            line("2025-07-08 19:34:18.9", "40"),
            GnssErrorKind::Malformed,
            "x.pos:4: time: not a date",
        ),
        (
            format!("{t} 40 -105 1600 1 9 0.1 0.2"),
            GnssErrorKind::Malformed,
            "x.pos:4: line: 9 fields, expected 15",
        ),
        (
            format!("{t} 40 -105 1600 1 9 0.1 0.2 0.3 0 0 0 1.5 3.2 7"),
            GnssErrorKind::Malformed,
            "x.pos:4: line: 16 fields, expected 15",
        ),
        (
            format!("{t} 40 -105 1600 1.5 9 0.1 0.2 0.3 0 0 0 1.5 3.2"),
            GnssErrorKind::OutOfRange,
            "x.pos:4: Q: 1.5 is not a whole number",
        ),
        (
            format!("{t} 40 -105 1600 1 9 -0.1 0.2 0.3 0 0 0 1.5 3.2"),
            GnssErrorKind::OutOfRange,
            "x.pos:4: sdn: -0.1 is negative",
        ),
        (
            format!("{t} 40 -105 1600 1 9 0.1 0.2 0.3 0 0 0 1.5 x"),
            GnssErrorKind::Malformed,
            "x.pos:4: ratio: not a number (\"x\")",
        ),
        (
            format!("{t} 40 -181 1600 1 9 0.1 0.2 0.3 0 0 0 1.5 3"),
            GnssErrorKind::OutOfRange,
            "x.pos:4: longitude: -181° is beyond ±180°",
        ),
        (
            "x".repeat(100_000),
            GnssErrorKind::Malformed,
            "x.pos:4: line: 100001 bytes, longer than the limit of 4096",
        ),
    ];
    for (bad, kind, message) in cases {
        let e = error_of(bad.trim_end());
        assert_eq!(e.kind(), kind, "{e}");
        assert!(
            e.to_string().starts_with(message),
            "{e}\nexpected: {message}"
        );
        assert_eq!(e.exit_code(), 21 + kind as i32);
    }
}

#[test]
fn header_problems() {
    let no_header = read("2025/07/08 19:34:18.499 40 -105 1600 1 9 0.1 0.2 0.3\n").unwrap_err();
    assert_eq!(no_header.kind(), GnssErrorKind::Header);
    assert!(
        no_header
            .to_string()
            .starts_with("x.pos:1: no column header line"),
        "{no_header}"
    );
    let dms = read("%  GPST latitude(d'\") longitude(d'\") height(m) Q ns sdn(m) sde(m) sdu(m)\n")
        .unwrap_err();
    assert!(
        dms.to_string()
            .starts_with("x.pos:1: column header: the latitude form `latitude(d'\")`"),
        "{dms}"
    );
    let missing = read("%  GPST latitude(deg) longitude(deg) height(m) Q sdn(m) sde(m) sdu(m)\n")
        .unwrap_err();
    assert!(
        missing.to_string().contains("column `ns` missing"),
        "{missing}"
    );
    // A header and no data: one error, then the end.
    let empty = read(HEAD).unwrap();
    assert_eq!(empty.len(), 1);
    let e = empty[0].as_ref().unwrap_err();
    assert_eq!((e.kind(), e.line()), (GnssErrorKind::Header, Some(2)));
    assert_eq!(e.exit_code(), 22);
    let io = PosReader::open("/nonexistent/x.pos", GnssConfig::default())
        .err()
        .unwrap();
    assert_eq!((io.kind(), io.exit_code()), (GnssErrorKind::Io, 21));
    assert!(
        io.to_string()
            .starts_with("/nonexistent/x.pos: cannot read"),
        "{io}"
    );
}

#[test]
fn exit_statuses_are_distinct_and_clear_of_the_imu_readers() {
    let codes: Vec<i32> = GnssErrorKind::ALL.iter().map(|k| k.exit_code()).collect();
    assert_eq!(codes, (21..=27).collect::<Vec<_>>());
}
