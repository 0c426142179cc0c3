//! Replay readers checked through physics on static fixtures and the real lasergyro file,
//! and the bad-input fixtures against their documented errors and exit statuses.

use ins_imu::{ErrorKind, ErrorPolicy, Format, ImuRecord, Replay, ReplayConfig, status};

const EARTH_RATE: f64 = 7.292115e-5;

fn fixture(name: &str) -> String {
    format!("{}/tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR"))
}

/// WGS-84 normal gravity written out from ALGORITHMS.md (independent of the code under test).
fn normal_gravity(lat_deg: f64, h: f64) -> f64 {
    let (a, f, gm) = (6378137.0, 1.0 / 298.257223563, 3.986004418e14);
    let e2 = f * (2.0 - f);
    let s2 = lat_deg.to_radians().sin().powi(2);
    let g0 = 9.7803253359 * (1.0 + 0.00193185265241 * s2) / (1.0 - e2 * s2).sqrt();
    let b = a * (1.0 - f);
    let m = EARTH_RATE * EARTH_RATE * a * a * b / gm;
    g0 * (1.0 - 2.0 * h / a * (1.0 + f + m - 2.0 * f * s2) + 3.0 * h * h / (a * a))
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

struct Stats {
    n: u64,
    mean_f: [f64; 3],
    mean_w: [f64; 3],
}

fn read_all(path: &str, format: Format) -> (Vec<ImuRecord>, Stats) {
    let replay = Replay::open(path, format, ReplayConfig::default()).unwrap();
    let records: Vec<ImuRecord> = replay.map(|r| r.unwrap()).collect();
    let (mut f, mut w) = ([0.0; 3], [0.0; 3]);
    for r in &records {
        for i in 0..3 {
            f[i] += r.specific_force()[i];
            w[i] += r.rate()[i];
        }
    }
    let n = records.len() as u64;
    let stats = Stats {
        n,
        mean_f: f.map(|x| x / n as f64),
        mean_w: w.map(|x| x / n as f64),
    };
    (records, stats)
}

/// The static fixtures: lat 45°, h 100 m, roll 2°, pitch −1°, heading 30°, 100 Hz, 300 samples
/// (see examples/gen_fixtures.rs). Body z is nearly up, so it sees nearly all of gravity.
fn check_static(path: &str, format: Format) -> Vec<ImuRecord> {
    let (records, s) = read_all(path, format);
    assert_eq!(s.n, 300);
    let g = normal_gravity(45.0, 100.0);
    assert!(
        (norm(s.mean_f) - g).abs() < 1e-6 * g,
        "|f| = {} vs g = {g}",
        norm(s.mean_f)
    );
    assert!(
        (norm(s.mean_w) - EARTH_RATE).abs() < 1e-3 * EARTH_RATE,
        "|w| = {}",
        norm(s.mean_w)
    );
    // Axis mapping: z up sees gravity as f_z = g cos(roll) cos(pitch).
    let fz = g * 2f64.to_radians().cos() * 1f64.to_radians().cos();
    assert!((s.mean_f[2] - fz).abs() < 1e-6 * g, "f_z = {}", s.mean_f[2]);
    // Pitch −1° (nose down) puts −g sin θ... f_y = g sin(pitch) = −0.171 m/s².
    let fy = g * (-1f64).to_radians().sin();
    assert!((s.mean_f[1] - fy).abs() < 1e-3, "f_y = {}", s.mean_f[1]);
    // Earth rate vertical component: ω·up = U sin φ; up in body is the third row of C_b^n.
    for (k, r) in records.iter().enumerate() {
        assert_eq!(r.seq, k as u64);
        assert_eq!(r.status, 0);
        assert!((r.dt - 0.01).abs() < 1e-9);
    }
    records
}

#[test]
fn project_csv_static() {
    let r = check_static(&fixture("static.csv"), Format::Csv);
    assert_eq!(r[0].t_ns, 1_000_010_000_000);
    assert_eq!(r[299].t_ns, 1_003_000_000_000);
}

#[test]
fn psins_static() {
    let r = check_static(&fixture("static.imu"), Format::Psins);
    // t0 = 0, 10 ms: sample k ends at k·10 ms.
    assert_eq!(r[0].t_ns, 10_000_000);
    assert_eq!(r[299].t_ns, 3_000_000_000);
}

#[test]
fn kfgins_static_frd_mapped_to_rfu() {
    let r = check_static(&fixture("static_kfgins.txt"), Format::KfGins);
    assert_eq!(r[0].t_ns, 456_000_010_000_000);
}

#[test]
fn lasergyro_real_recording() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/psins-lasergyro/lasergyro.imu"
    );
    let replay = Replay::open(path, Format::Psins, ReplayConfig::default()).unwrap();
    let h = replay.psins_header().unwrap().clone();
    assert_eq!(h.latitude_deg, 34.246048);
    assert_eq!(h.height_m, 380.0);
    assert!((h.heading_deg() - 90.6).abs() < 1e-9);
    let (records, s) = read_all(path, Format::Psins);
    assert_eq!(s.n, 184_718);
    assert_eq!(records.last().unwrap().t_ns, 1_847_180_000_000);
    let g = normal_gravity(34.246048, 380.0);
    // A real accelerometer triad: biases of order 100 µg, so 0.05 % of g.
    assert!(
        (norm(s.mean_f) - g).abs() < 5e-4 * g,
        "|f| = {} vs g = {g}",
        norm(s.mean_f)
    );
    // z (up) sees gravity; the vehicle is within a degree of level.
    assert!(s.mean_f[2] > (1f64.to_radians()).cos() * g * 0.9995);
    // Real ring-laser gyros on a disturbed vehicle: |ω| within 2 % (0.3 °/h) of Earth rate.
    assert!(
        (norm(s.mean_w) - EARTH_RATE).abs() < 0.02 * EARTH_RATE,
        "|w| = {}",
        norm(s.mean_w)
    );
    // The vertical component is U sin φ (the body is nearly level), within the same 0.3 °/h.
    let up = EARTH_RATE * 34.246048f64.to_radians().sin();
    assert!(
        (s.mean_w[2] - up).abs() < 0.02 * EARTH_RATE,
        "w_z = {} vs {up}",
        s.mean_w[2]
    );
    // Heading ≈ 90° (east): the north component U cos φ appears on −x (x right points south).
    assert!(s.mean_w[0] < -0.95 * EARTH_RATE * 34.246048f64.to_radians().cos());
}

/// First error of a replay under the Stop policy; samples before it must be intact.
fn first_error(name: &str, format: Format) -> (usize, ins_imu::ReplayError) {
    let mut published = 0;
    let replay = Replay::open(fixture(name), format, ReplayConfig::default());
    let replay = match replay {
        Ok(r) => r,
        Err(e) => return (0, e),
    };
    for item in replay {
        match item {
            Ok(_) => published += 1,
            Err(e) => return (published, e),
        }
    }
    panic!("{name}: no error");
}

#[test]
fn bad_inputs_stop_with_documented_error() {
    // (fixture, format, kind, exit status, line, samples published before, text in message)
    let cases = [
        (
            "bad_malformed.csv",
            Format::Csv,
            ErrorKind::Malformed,
            12,
            20,
            16,
            "dthz is not a number",
        ),
        (
            "bad_nan.csv",
            Format::Csv,
            ErrorKind::NonFinite,
            13,
            20,
            16,
            "dvy is not finite",
        ),
        (
            "bad_inf.csv",
            Format::Csv,
            ErrorKind::NonFinite,
            13,
            20,
            16,
            "dvz is not finite",
        ),
        (
            "bad_time.csv",
            Format::Csv,
            ErrorKind::TimeNotIncreasing,
            14,
            20,
            16,
            "1000.150000 s after 1000.160000 s",
        ),
        (
            "bad_gap.csv",
            Format::Csv,
            ErrorKind::Gap,
            15,
            20,
            16,
            "gap of 0.030000 s",
        ),
        (
            "bad_range.csv",
            Format::Csv,
            ErrorKind::OutOfRange,
            16,
            20,
            16,
            "angular rate x beyond the sensor range",
        ),
        (
            "bad_header.csv",
            Format::Csv,
            ErrorKind::Header,
            11,
            3,
            0,
            "column `t` missing",
        ),
        (
            "bad_malformed.imu",
            Format::Psins,
            ErrorKind::Malformed,
            12,
            20,
            14,
            "gyro z count is not a number",
        ),
        (
            "bad_fields.imu",
            Format::Psins,
            ErrorKind::Malformed,
            12,
            20,
            14,
            "7 fields, expected 6",
        ),
        (
            "bad_range.imu",
            Format::Psins,
            ErrorKind::OutOfRange,
            16,
            20,
            14,
            "specific force y beyond",
        ),
        (
            "bad_time_kfgins.txt",
            Format::KfGins,
            ErrorKind::TimeNotIncreasing,
            14,
            20,
            19,
            "not increasing",
        ),
        (
            "bad_nan_kfgins.txt",
            Format::KfGins,
            ErrorKind::NonFinite,
            13,
            20,
            19,
            "is not finite (nan)",
        ),
    ];
    for (name, format, kind, code, line, before, text) in cases {
        let (published, e) = first_error(name, format);
        let msg = e.to_string();
        assert_eq!(e.kind(), kind, "{name}: {msg}");
        assert_eq!(e.exit_code(), code, "{name}");
        assert_eq!(e.line(), Some(line), "{name}: {msg}");
        assert_eq!(
            published, before,
            "{name}: samples published before the error"
        );
        assert!(msg.contains(&format!("{name}:{line}: ")), "{name}: {msg}");
        assert!(msg.contains(text), "{name}: `{msg}` lacks `{text}`");
    }
}

#[test]
fn missing_file_is_an_io_error() {
    let e = Replay::open(
        fixture("no_such_file.csv"),
        Format::Csv,
        ReplayConfig::default(),
    )
    .err()
    .unwrap();
    assert_eq!(e.kind(), ErrorKind::Io);
    assert_eq!(e.exit_code(), 10);
    assert!(e.to_string().contains("no_such_file.csv"));
}

#[test]
fn skip_and_count_reports_every_problem() {
    let config = ReplayConfig {
        policy: ErrorPolicy::SkipAndCount,
        ..ReplayConfig::default()
    };
    // One bad line in 27 data lines: 26 published, the one after it flagged.
    for (name, format, kind, data_lines) in [
        ("bad_nan.csv", Format::Csv, ErrorKind::NonFinite, 27),
        (
            "bad_time.csv",
            Format::Csv,
            ErrorKind::TimeNotIncreasing,
            27,
        ),
        ("bad_range.csv", Format::Csv, ErrorKind::OutOfRange, 27),
        ("bad_malformed.imu", Format::Psins, ErrorKind::Malformed, 25),
        (
            "bad_nan_kfgins.txt",
            Format::KfGins,
            ErrorKind::NonFinite,
            30,
        ),
    ] {
        let mut replay = Replay::open(fixture(name), format, config).unwrap();
        let records: Vec<ImuRecord> = replay.by_ref().map(|r| r.unwrap()).collect();
        let report = replay.report();
        assert_eq!(records.len(), data_lines - 1, "{name}");
        assert_eq!(report.published, data_lines as u64 - 1);
        assert_eq!(report.count(kind), 1, "{name}: {report}");
        assert_eq!(report.total_problems(), 1, "{name}: {report}");
        assert!(
            report.first(kind).unwrap().contains(":20: "),
            "{name}: {report}"
        );
        let flagged: Vec<u64> = records
            .iter()
            .filter(|r| r.has(status::GAP_BEFORE))
            .map(|r| r.seq)
            .collect();
        assert_eq!(flagged.len(), 1, "{name}: {flagged:?}");
        // Sequence numbers stay consecutive; time and dt stay consistent with the file.
        for (k, r) in records.iter().enumerate() {
            assert_eq!(r.seq, k as u64);
            assert!((r.dt - 0.01).abs() < 1e-9, "{name}: dt {}", r.dt);
        }
    }
    // A gap is counted and its sample published with the flag.
    let mut replay = Replay::open(fixture("bad_gap.csv"), Format::Csv, config).unwrap();
    let records: Vec<ImuRecord> = replay.by_ref().map(|r| r.unwrap()).collect();
    assert_eq!(records.len(), 25);
    assert_eq!(replay.report().count(ErrorKind::Gap), 1);
    assert!(records[16].has(status::GAP_BEFORE));
    assert_eq!(records[16].t_ns - records[15].t_ns, 30_000_000);
    assert!((records[16].dt - 0.01).abs() < 1e-12);
}

#[test]
fn csv_round_trip_through_writer() {
    let (records, _) = read_all(&fixture("static.csv"), Format::Csv);
    let mut w = ins_imu::ImuCsvWriter::new(Vec::new()).unwrap();
    for r in &records {
        w.write(r).unwrap();
    }
    let bytes = w.finish().unwrap();
    let back: Vec<ImuRecord> =
        Replay::from_reader(&bytes[..], "mem.csv", Format::Csv, ReplayConfig::default())
            .unwrap()
            .map(|r| r.unwrap())
            .collect();
    assert_eq!(back, records);
}

#[test]
fn nominal_interval_from_option_and_median() {
    let text = "t,dthx,dthy,dthz,dvx,dvy,dvz\n0.02,0,0,0,0,0,0.1\n0.04,0,0,0,0,0,0.1\n0.06,0,0,0,0,0,0.1\n";
    let r = Replay::from_reader(
        text.as_bytes(),
        "m.csv",
        Format::Csv,
        ReplayConfig::default(),
    )
    .unwrap();
    assert!((r.nominal_dt() - 0.02).abs() < 1e-12);
    let config = ReplayConfig {
        nominal_dt: Some(0.01),
        ..ReplayConfig::default()
    };
    // With a 10 ms nominal interval, 20 ms steps are gaps.
    let mut r = Replay::from_reader(text.as_bytes(), "m.csv", Format::Csv, config).unwrap();
    assert!(r.next().unwrap().is_ok());
    assert_eq!(r.next().unwrap().unwrap_err().kind(), ErrorKind::Gap);
    assert!(r.next().is_none());
    // An empty file is an error, not a silent end.
    let e = Replay::from_reader(
        "t,dthx,dthy,dthz,dvx,dvy,dvz\n".as_bytes(),
        "e.csv",
        Format::Csv,
        config,
    )
    .unwrap()
    .next()
    .unwrap()
    .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Header);
}

#[test]
fn bad_configuration_is_refused() {
    for config in [
        ReplayConfig {
            gap_factor: 1.0,
            ..ReplayConfig::default()
        },
        ReplayConfig {
            gap_factor: f64::NAN,
            ..ReplayConfig::default()
        },
        ReplayConfig {
            nominal_dt: Some(-0.01),
            ..ReplayConfig::default()
        },
        ReplayConfig {
            limits: ins_imu::RangeLimits {
                max_rate: f64::NAN,
                max_specific_force: 100.0,
            },
            ..ReplayConfig::default()
        },
    ] {
        let e = Replay::open(fixture("static.csv"), Format::Csv, config)
            .err()
            .unwrap();
        assert_eq!(e.kind(), ErrorKind::Header, "{e}");
    }
}
