//! The described CSV reader: the shared car drive's `imu.csv` read as it is, unit
//! conversions and mounting against hand computation, every kind of bad description and bad
//! line, and property tests under random and mutated input.

use ins_imu::replay::{CsvDescription, STANDARD_GRAVITY};
use ins_imu::{ErrorKind, ErrorPolicy, ImuRecord, Replay, ReplayConfig, ReplayError, status};
use proptest::prelude::*;
use proptest::sample::Index;

const IMU_CSV: &str = "/work/shared/data/gnss-drive/imu.csv";
const NS_PER_WEEK: i64 = 604_800 * 1_000_000_000;

/// The launch-file table for the drive, as its README gives it.
const DRIVE_TABLE: &str = r#"
gps_week = "gps_week"
gps_tow = "gps_tow_s"
gyro = ["gyro_x_dps", "gyro_y_dps", "gyro_z_dps"]
accel = ["acc_x_g", "acc_y_g", "acc_z_g"]
kind = "rates"
units = { gyro = "deg/s", accel = "g" }
time_offset_s = -0.125
mounting = [[-0.093239, 0.995644, 0.000000], [-0.988660, -0.092586, 0.118231], [0.117716, 0.011024, 0.992986]]
"#;

fn description(toml_text: &str) -> CsvDescription {
    toml::from_str(toml_text).unwrap()
}

fn read(
    text: &str,
    d: &CsvDescription,
    config: ReplayConfig,
) -> Result<Vec<Result<ImuRecord, ReplayError>>, ReplayError> {
    Ok(Replay::described_from_reader(text.as_bytes(), "a.csv", d, config)?.collect())
}

#[test]
fn shared_drive_imu_csv_as_written() {
    let d = description(DRIVE_TABLE);
    let replay = Replay::open_described(IMU_CSV, &d, ReplayConfig::default()).unwrap();
    let nominal = replay.nominal_dt();
    assert!((nominal - 0.010).abs() < 1e-9, "{nominal}");
    let records: Vec<ImuRecord> = replay.map(|r| r.unwrap()).collect();
    assert_eq!(records.len(), 54_858);
    // Week 2374, tow 243261.854 − 0.125 s: GPS ns, exactly.
    let first = &records[0];
    assert_eq!(first.t_ns, 2374 * NS_PER_WEEK + 243_261_729_000_000);
    assert_eq!((first.dt, first.seq, first.status), (nominal, 0, 0));
    assert_eq!(records[1].t_ns - first.t_ns, 10_000_000);
    assert!((records[1].dt - 0.010).abs() < 1e-15);
    // Last row: 2374,243810.5850.
    assert_eq!(
        records[54_857].t_ns,
        2374 * NS_PER_WEEK + 243_810_460_000_000
    );
    assert!(
        records
            .windows(2)
            .all(|w| w[1].t_ns > w[0].t_ns && w[1].status == 0)
    );
    // Parked at the start (the first 3 s): the mean specific force after the mounting is
    // gravity on body z, up.
    let parked: Vec<&ImuRecord> = records
        .iter()
        .filter(|r| r.t_ns < first.t_ns + 3_000_000_000)
        .collect();
    let n = parked.len() as f64;
    let mean = |i: usize| parked.iter().map(|r| r.specific_force()[i]).sum::<f64>() / n;
    let f = [mean(0), mean(1), mean(2)];
    assert!((f[2] - 9.8).abs() < 0.2, "{f:?}"); // 9.93 m/s² in this file
    assert!(f[0].abs() < 0.3 && f[1].abs() < 0.3, "{f:?}");
    // Without the mounting the sensor's x (backward, pitched) sees about 0.11 g.
    let mut raw = d.clone();
    raw.mounting = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let r0 = Replay::open_described(IMU_CSV, &raw, ReplayConfig::default())
        .unwrap()
        .next()
        .unwrap()
        .unwrap();
    assert!((r0.specific_force()[0] - 0.116 * STANDARD_GRAVITY).abs() < 1e-9);
}

#[test]
fn rates_units_mounting_and_intervals_by_hand() {
    let d = description(
        r#"
        time = "t"
        gyro = ["wx", "wy", "wz"]
        accel = ["ax", "ay", "az"]
        kind = "rates"
        units = { gyro = "deg/s", accel = "g" }
        delimiter = "whitespace"
        time_offset_s = 1.5
        # sensor x forward, y left, z up
        mounting = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
        "#,
    );
    let text = "# a comment\n t  wx wy wz ax ay az extra\n0.010 10 20 30 0.5 0.25 1 x\n0.022 -10 0 0 0 0 1 y\n";
    let config = ReplayConfig {
        nominal_dt: Some(0.01),
        ..ReplayConfig::default()
    };
    let r: Vec<ImuRecord> = read(text, &d, config)
        .unwrap()
        .into_iter()
        .map(|r| r.unwrap())
        .collect();
    let rad = std::f64::consts::PI / 180.0;
    // First sample: dt = nominal; body = (−y, x, z) of the sensor.
    assert_eq!((r[0].t_ns, r[0].dt), (1_510_000_000, 0.01));
    let want = [-20.0 * rad * 0.01, 10.0 * rad * 0.01, 30.0 * rad * 0.01];
    for (got, want) in r[0].dtheta.iter().zip(want) {
        assert!((got - want).abs() < 1e-15, "{:?}", r[0].dtheta);
    }
    let g = 9.80665;
    let want = [-0.25 * g * 0.01, 0.5 * g * 0.01, g * 0.01];
    for (got, want) in r[0].dv.iter().zip(want) {
        assert!((got - want).abs() < 1e-15, "{:?}", r[0].dv);
    }
    // Second: the interval ending at it, 12 ms.
    assert_eq!(r[1].t_ns, 1_522_000_000);
    assert!((r[1].dt - 0.012).abs() < 1e-15);
    assert!((r[1].dtheta[1] + 10.0 * rad * 0.012).abs() < 1e-15);
    assert!((r[1].dv[2] - g * 0.012).abs() < 1e-15);
}

#[test]
fn increments_and_si_rates() {
    let d = description(
        r#"
        time = "time"
        gyro = ["a", "b", "c"]
        accel = ["d", "e", "f"]
        kind = "increments"
        delimiter = ";"
        "#,
    );
    let text = "time;a;b;c;d;e;f\n1.00;0.001;0.002;0.003;0.01;0.02;0.098\n1.01;0.001;0.002;0.003;0.01;0.02;0.098\n";
    let r = read(text, &d, ReplayConfig::default()).unwrap();
    let r1 = r[1].as_ref().unwrap();
    assert_eq!(
        (r1.dtheta, r1.dv),
        ([0.001, 0.002, 0.003], [0.01, 0.02, 0.098])
    );
    let si = description(
        r#"
        time = "time"
        gyro = ["a", "b", "c"]
        accel = ["d", "e", "f"]
        kind = "rates"
        units = { gyro = "rad/s", accel = "m/s2" }
        delimiter = ";"
        "#,
    );
    let r = read(text, &si, ReplayConfig::default()).unwrap();
    let r1 = r[1].as_ref().unwrap();
    assert!((r1.dtheta[2] - 0.003 * 0.01).abs() < 1e-15 && (r1.dv[2] - 0.098 * 0.01).abs() < 1e-15);
}

#[test]
fn bad_descriptions_are_refused() {
    let base = "gyro = [\"a\", \"b\", \"c\"]\naccel = [\"d\", \"e\", \"f\"]\n";
    let cases = [
        (
            "time = \"t\"\ngps_week = \"w\"\ngps_tow = \"s\"\nkind = \"increments\"",
            "give either `time`",
        ),
        (
            "gps_week = \"w\"\nkind = \"increments\"",
            "give either `time`",
        ),
        (
            "time = \"t\"\nkind = \"rates\"",
            "kind = \"rates\" needs `units",
        ),
        (
            "time = \"t\"\nkind = \"rates\"\nunits = { gyro = \"rad\", accel = \"g\" }",
            "gyro unit \"rad\" is for increments",
        ),
        (
            "time = \"t\"\nkind = \"increments\"\nunits = { gyro = \"deg/s\", accel = \"g\" }",
            "increments are read in rad and m/s",
        ),
        (
            "time = \"t\"\nkind = \"increments\"\nmounting = [[1, 0, 0], [0, 1, 0], [0, 0.5, 1]]",
            "mounting is not a rotation",
        ),
        (
            "time = \"t\"\nkind = \"increments\"\nmounting = [[1, 0, 0], [0, 1, 0], [0, 0, -1]]",
            "reflection",
        ),
        (
            "time = \"t\"\nkind = \"increments\"\ntime_offset_s = nan",
            "time_offset_s = NaN",
        ),
    ];
    for (extra, message) in cases {
        let d = description(&format!("{base}{extra}"));
        let e = read("t,a,b,c,d,e,f\n", &d, ReplayConfig::default()).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Header, "{e}");
        assert!(
            e.to_string()
                .starts_with("a.csv:0: bad header: column description: "),
            "{e}"
        );
        assert!(e.to_string().contains(message), "{e}\nexpected: {message}");
    }
    // A typo in the launch table is an error, not a default.
    for bad in [
        format!("{base}time = \"t\"\nkind = \"increments\"\ntime_ofset_s = 1"),
        format!("{base}time = \"t\"\nkind = \"rate\""),
        format!(
            "{base}time = \"t\"\nkind = \"rates\"\nunits = {{ gyro = \"dps\", accel = \"g\" }}"
        ),
        format!("{base}time = \"t\"\nkind = \"increments\"\ndelimiter = \"|\""),
        "time = \"t\"\nkind = \"increments\"\ngyro = [\"a\", \"b\"]\naccel = [\"d\", \"e\", \"f\"]"
            .to_string(),
    ] {
        assert!(toml::from_str::<CsvDescription>(&bad).is_err(), "{bad}");
    }
    // A column the header lacks.
    let d = description(DRIVE_TABLE);
    let e = read(
        "# x\ngps_week,gps_tow_s,acc_x_g,acc_y_g,acc_z,gyro_x_dps,gyro_y_dps,gyro_z_dps\n",
        &d,
        ReplayConfig::default(),
    )
    .unwrap_err();
    assert!(e.to_string().starts_with("a.csv:2: bad header: column `acc_z_g` missing (the header has: gps_week, gps_tow_s, acc_x_g"), "{e}");
}

const HEADER: &str =
    "gps_week,gps_tow_s,acc_x_g,acc_y_g,acc_z_g,gyro_x_dps,gyro_y_dps,gyro_z_dps\n";

fn row(tow: &str, ax: &str) -> String {
    format!("2374,{tow},{ax},0.031,0.985,-0.359,0.946,0.168\n")
}

#[test]
fn bad_lines_name_line_and_column() {
    let d = description(DRIVE_TABLE);
    let config = ReplayConfig {
        nominal_dt: Some(0.01),
        ..ReplayConfig::default()
    };
    let cases = [
        (
            row("243261.874", "0.1x6"),
            ErrorKind::Malformed,
            "a.csv:4: malformed line: column `acc_x_g` (accel x): not a number: `0.1x6`",
        ),
        (
            row("243261.874", "NaN"),
            ErrorKind::NonFinite,
            "a.csv:4: accel x is not finite (column `acc_x_g`: NaN)",
        ),
        (
            row("243261.874", "-inf"),
            ErrorKind::NonFinite,
            "a.csv:4: accel x is not finite (column `acc_x_g`: -inf)",
        ),
        (
            row("243261.864", "0.1"),
            ErrorKind::TimeNotIncreasing,
            "a.csv:4: time not increasing",
        ),
        (
            row("243261.914", "0.1"),
            ErrorKind::Gap,
            "a.csv:4: gap of 0.050000 s",
        ),
        (
            row("243261.874", "80"),
            ErrorKind::OutOfRange,
            "a.csv:4: specific force y beyond the sensor range",
        ),
        (
            row("604800.5", "0.1"),
            ErrorKind::Malformed,
            "a.csv:4: malformed line: column `gps_tow_s`: time of week 604800.5 s is outside",
        ),
        (
            "2374.5,243261.874,0,0,1,0,0,0\n".into(),
            ErrorKind::Malformed,
            "a.csv:4: malformed line: column `gps_week`: GPS week 2374.5 is not a whole number",
        ),
        (
            "20000,243261.874,0,0,1,0,0,0\n".into(),
            ErrorKind::Malformed,
            "a.csv:4: malformed line: column `gps_week`: GPS week 20000 is not a whole number in 0..=10000",
        ),
        (
            "2374,243261.874,0,0,1\n".into(),
            ErrorKind::Malformed,
            "a.csv:4: malformed line: 5 fields, expected at least 8",
        ),
    ];
    for (bad, kind, message) in cases {
        let text = format!(
            "{HEADER}{}{}{bad}",
            row("243261.854", "0.1"),
            row("243261.864", "0.1")
        );
        let items = read(&text, &d, config).unwrap();
        let e = items.last().unwrap().as_ref().unwrap_err();
        assert_eq!(e.kind(), kind, "{e}");
        assert!(
            e.to_string().starts_with(message),
            "{e}\nexpected: {message}"
        );
        assert_eq!(e.line(), Some(4));
    }
    // Skip and count: the bad line is skipped, the next sample flagged.
    let text = format!(
        "{HEADER}{}{}{}",
        row("243261.854", "0.1"),
        row("243261.864", "x"),
        row("243261.874", "0.1")
    );
    let skip = ReplayConfig {
        policy: ErrorPolicy::SkipAndCount,
        ..config
    };
    let mut replay = Replay::described_from_reader(text.as_bytes(), "a.csv", &d, skip).unwrap();
    let records: Vec<ImuRecord> = replay.by_ref().map(|r| r.unwrap()).collect();
    assert_eq!(records.len(), 2);
    assert!(records[1].has(status::GAP_BEFORE));
    assert_eq!(records[1].seq, 1);
    assert_eq!(replay.report().count(ErrorKind::Malformed), 1);
}

fn seed() -> String {
    match std::fs::read_to_string(IMU_CSV) {
        Ok(text) => text.lines().take(200).map(|l| format!("{l}\n")).collect(),
        Err(_) => {
            let mut s = HEADER.to_string();
            for k in 0..200 {
                s += &row(&format!("{:.3}", 243261.854 + 0.01 * k as f64), "0.116");
            }
            s
        }
    }
}

#[derive(Clone, Debug)]
enum Mutation {
    FlipBit(Index, u8),
    Truncate(Index),
    DuplicateLine(Index),
    RemoveLine(Index),
    InsertGarbage(Index, Vec<u8>),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<Index>(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        any::<Index>().prop_map(Mutation::Truncate),
        any::<Index>().prop_map(Mutation::DuplicateLine),
        any::<Index>().prop_map(Mutation::RemoveLine),
        (
            any::<Index>(),
            proptest::collection::vec(any::<u8>(), 1..40)
        )
            .prop_map(|(i, g)| Mutation::InsertGarbage(i, g)),
    ]
}

fn mutate(seed: &str, mutations: &[Mutation]) -> Vec<u8> {
    let mut bytes = seed.as_bytes().to_vec();
    for m in mutations {
        let mut lines: Vec<Vec<u8>> = bytes
            .split_inclusive(|&b| b == b'\n')
            .map(<[u8]>::to_vec)
            .collect();
        match m {
            Mutation::FlipBit(i, bit) if !bytes.is_empty() => {
                let k = i.index(bytes.len());
                bytes[k] ^= 1 << bit;
            }
            Mutation::Truncate(i) if !bytes.is_empty() => bytes.truncate(i.index(bytes.len())),
            Mutation::InsertGarbage(i, g) => {
                let k = i.index(bytes.len() + 1);
                bytes.splice(k..k, g.iter().copied());
            }
            Mutation::DuplicateLine(i) if !lines.is_empty() => {
                let k = i.index(lines.len());
                lines.insert(k, lines[k].clone());
                bytes = lines.concat();
            }
            Mutation::RemoveLine(i) if !lines.is_empty() => {
                lines.remove(i.index(lines.len()));
                bytes = lines.concat();
            }
            _ => {}
        }
    }
    bytes
}

/// Errors name `a.csv:line` with a line of the input; records are consistent.
fn check(bytes: &[u8], policy: ErrorPolicy) -> Result<(), TestCaseError> {
    let d = description(DRIVE_TABLE);
    let lines = bytes.split_inclusive(|&b| b == b'\n').count() as u64;
    let config = ReplayConfig {
        policy,
        ..ReplayConfig::default()
    };
    let items: Vec<Result<ImuRecord, ReplayError>> =
        match Replay::described_from_reader(bytes, "a.csv", &d, config) {
            Ok(r) => r.collect(),
            Err(e) => vec![Err(e)],
        };
    let mut previous: Option<i64> = None;
    for item in &items {
        match item {
            Ok(r) => {
                prop_assert!(r.dt.is_finite() && r.dt > 0.0, "{r:?}");
                prop_assert!(r.dtheta.iter().chain(&r.dv).all(|x| x.is_finite()), "{r:?}");
                if let Some(t) = previous {
                    prop_assert!(r.t_ns > t, "{r:?}");
                }
                previous = Some(r.t_ns);
            }
            Err(e) => {
                let line = e.line().unwrap_or(0);
                prop_assert!(line <= lines, "{e}");
                prop_assert!(e.to_string().starts_with(&format!("a.csv:{line}: ")), "{e}");
            }
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..2000)) {
        check(&bytes, ErrorPolicy::Stop)?;
        check(&bytes, ErrorPolicy::SkipAndCount)?;
        let mut text = HEADER.as_bytes().to_vec();
        text.extend(&bytes);
        check(&text, ErrorPolicy::SkipAndCount)?;
    }

    #[test]
    fn mutated_drive(mutations in proptest::collection::vec(mutation(), 1..5)) {
        let bytes = mutate(&seed(), &mutations);
        check(&bytes, ErrorPolicy::Stop)?;
        check(&bytes, ErrorPolicy::SkipAndCount)?;
    }
}

#[test]
fn ten_megabyte_line_is_refused_naming_its_line() {
    let mut text = HEADER.as_bytes().to_vec();
    text.extend(row("243261.854", "0.1").as_bytes());
    text.extend(std::iter::repeat_n(b'1', 10 << 20));
    let d = description(DRIVE_TABLE);
    let config = ReplayConfig {
        nominal_dt: Some(0.01),
        ..ReplayConfig::default()
    };
    let items: Vec<_> = Replay::described_from_reader(&text[..], "a.csv", &d, config)
        .unwrap()
        .collect();
    let e = items.last().unwrap().as_ref().unwrap_err();
    assert_eq!(e.line(), Some(3), "{e}");
    assert!(e.to_string().starts_with("a.csv:3: "), "{e}");
}
