//! Runs that must not end with exit 0 (issue "No exit 0 on a bad run"): a replayed file with a
//! malformed line, a NaN, a time going backwards. Each ends the run at once (the driver is not
//! restarted: the same input would stop it again), keeps the rows before the bad line, writes
//! the summary with the error in fields, and exits 4 with one line naming the file, the line,
//! the problem and how much of the file was not read. The in-process composition says the
//! same.

mod common;

use std::path::Path;

use common::*;
use ins_system_tests::{DomainGuard, Proc, unique_domain};

/// The error-free fixture with its data line `n` (1-based among the data lines) replaced.
fn damaged(dir: &Path, name: &str, n: usize, replace: impl Fn(&str) -> String) -> String {
    let text = std::fs::read_to_string(fixture("static.csv")).unwrap();
    let mut data = 0;
    let out: Vec<String> = text
        .lines()
        .map(|l| {
            let is_data = !l.starts_with('#') && !l.starts_with('t');
            if is_data {
                data += 1;
                if data == n {
                    return replace(l);
                }
            }
            l.to_string()
        })
        .collect();
    let path = dir.join(name);
    std::fs::write(&path, out.join("\n") + "\n").unwrap();
    path.display().to_string()
}

/// The physical line number of data line `n` in the fixture (3 lines before the first).
const HEADER_LINES: usize = 3;

struct Case {
    name: &'static str,
    kind: &'static str,
    status: u64,
    replace: fn(&str) -> String,
    message: &'static str,
}

const CASES: [Case; 3] = [
    Case {
        name: "malformed.csv",
        kind: "malformed line",
        status: 12,
        replace: |_| "12,34,56".to_string(),
        message: "malformed line",
    },
    Case {
        name: "nan.csv",
        kind: "NaN or infinity",
        status: 13,
        replace: |l| {
            let mut f: Vec<&str> = l.split(',').collect();
            f[3] = "NaN";
            f.join(",")
        },
        message: "is not finite",
    },
    Case {
        name: "backwards.csv",
        kind: "time not increasing",
        status: 14,
        // 1000.010 + 0.01·(n−1) becomes earlier than the line before it.
        replace: |l| {
            let mut f: Vec<String> = l.split(',').map(str::to_string).collect();
            let t: f64 = f[0].parse().unwrap();
            f[0] = format!("{:.3}", t - 0.05);
            f.join(",")
        },
        message: "time not increasing",
    },
];

/// The bad data line: 2 s into the 3 s fixture.
const BAD: usize = 201;

fn check_run(case: &Case, in_process: bool) {
    let dir = tempfile::tempdir().unwrap();
    let imu = damaged(dir.path(), case.name, BAD, case.replace);
    let out = dir.path().join("out");
    let out_s = out.display().to_string();
    let domain = unique_domain("inputerror");
    let _g = DomainGuard(domain.clone());
    let mut args = static_fixture_run(&imu);
    args.extend(["--initial-attitude", "2,-1,30", "--out", &out_s]);
    if in_process {
        args.push("--in-process");
    }
    let mut p = Proc::spawn("ins", ins(&domain, &args));
    let (status, lines) = p.wait_exit(LONG);
    let what = format!("{} (in process: {in_process})", case.name);
    assert_eq!(status.code(), Some(4), "{what}: {status}; {lines:?}");
    let line_no = BAD + HEADER_LINES;
    let total_lines = std::fs::read_to_string(&imu).unwrap().lines().count();
    let unread = total_lines - line_no + 1;
    let input = lines
        .iter()
        .find(|l| l.starts_with("input: stopped at "))
        .unwrap_or_else(|| panic!("{what}: no input line in {lines:?}"));
    assert!(
        input.contains(&format!("{imu}:{line_no}: ")) && input.contains(case.message),
        "{what}: {input}"
    );
    assert!(
        input.contains(&format!("{unread} lines from there on")),
        "{what}: {input}"
    );
    let summary = read_summary(&out);
    let e = &summary["input_error"];
    assert_eq!(e["status"], case.status, "{what}: {e}");
    assert_eq!(e["kind"], case.kind, "{what}: {e}");
    assert_eq!(e["file"], imu.as_str(), "{what}: {e}");
    assert_eq!(e["line"], line_no as u64, "{what}: {e}");
    assert_eq!(e["unread"]["lines"], unread as u64, "{what}: {e}");
    assert_eq!(e["samples_published"], (BAD - 1) as u64, "{what}: {e}");
    if !in_process {
        assert_eq!(summary["stages"]["driver"]["restarts"], 0, "{what}");
        assert_eq!(summary["health"]["level"], 2, "{what}: a fault");
    }
    // The rows before the bad line are kept: 200 samples, a row each 0.1 s plus the last.
    let rows = read_csv(&out.join("solution.csv"));
    assert_eq!(rows.len(), 21, "{what}");
    let last_t: f64 = rows.last().unwrap()[0].parse().unwrap();
    assert!(
        (last_t - 1002.0).abs() < 1e-9,
        "{what}: last row at {last_t}"
    );
    assert_clean(&domain);
}

#[test]
fn a_malformed_line_ends_the_run_with_its_place_and_exit_4() {
    check_run(&CASES[0], false);
}

#[test]
fn a_nan_ends_the_run_with_its_place_and_exit_4() {
    check_run(&CASES[1], false);
}

#[test]
fn a_time_going_backwards_ends_the_run_with_its_place_and_exit_4() {
    check_run(&CASES[2], false);
}

#[test]
fn the_in_process_composition_reports_input_errors_alike() {
    for case in &CASES {
        check_run(case, true);
    }
}
