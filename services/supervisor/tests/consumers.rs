//! Readers in other languages: `tests/consumers/solution.py` (iceoryx2's Python package)
//! subscribes to `ins/v1/navigation/solution` of a live run and reads what `solution.csv` says.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::*;
use ins_system_tests::{DomainGuard, Proc, unique_domain};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The version of the Rust iceoryx2 crate the stages are built with (Cargo.lock).
fn iceoryx2_version() -> String {
    let lock = std::fs::read_to_string(repo().join("Cargo.lock")).unwrap();
    let mut lines = lock.lines();
    while let Some(l) = lines.next() {
        if l == "name = \"iceoryx2\"" {
            let v = lines.next().unwrap();
            return v
                .trim_start_matches("version = \"")
                .trim_end_matches('"')
                .to_string();
        }
    }
    panic!("iceoryx2 is not in Cargo.lock");
}

/// The version of the Python package `iceoryx2` importable by python3, if any.
fn python_iceoryx2() -> Result<String, String> {
    let out = Command::new("python3")
        .args([
            "-c",
            "import importlib.metadata as m, iceoryx2; print(m.version('iceoryx2'))",
        ])
        .output()
        .map_err(|e| format!("python3 cannot be started: {e}"))?;
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr).trim().to_string());
    }
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// python3 with the iceoryx2 package of the Rust crate's version, installed with pip if it is
/// missing; the reason when that is not possible.
fn python_ready() -> Result<(), String> {
    let want = iceoryx2_version();
    if python_iceoryx2().as_deref() == Ok(want.as_str()) {
        return Ok(());
    }
    let pip = Command::new("python3")
        .args(["-m", "pip", "install", "--quiet"])
        .arg(format!("iceoryx2=={want}"))
        .output()
        .map_err(|e| format!("python3 cannot be started: {e}"))?;
    if !pip.status.success() {
        return Err(format!(
            "pip install iceoryx2=={want} failed: {}",
            String::from_utf8_lossy(&pip.stderr).trim()
        ));
    }
    match python_iceoryx2() {
        Ok(v) if v == want => Ok(()),
        Ok(v) => Err(format!("python3 has iceoryx2 {v}, the stages {want}")),
        Err(e) => Err(e),
    }
}

#[test]
fn the_python_reader_reads_the_solutions_of_solution_csv() {
    if let Err(why) = python_ready() {
        eprintln!("skipped: the Python reader needs python3 with iceoryx2: {why}");
        return;
    }
    let domain = unique_domain("pyreader");
    let _g = DomainGuard(domain.clone());
    let dir = tempfile::tempdir().unwrap();
    let read_csv_path = dir.path().join("read.csv");
    let out = dir.path().join("out");
    let out_s = out.display().to_string();
    // The reader first: it waits for the navigation stage's service and subscribes.
    let mut reader = Command::new("python3");
    reader
        .arg(repo().join("tests/consumers/solution.py"))
        .args(["--domain", domain.as_str(), "--timeout", "120", "--out"])
        .arg(&read_csv_path);
    let mut reader = Proc::spawn("solution.py", reader);
    // The road scenario at full speed: alignment to 70 s, then 150 s of navigation with a drive.
    let args = road_args(&out_s, None);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    run_ok(&domain, &args);
    let (status, _) = reader.wait_exit(LONG);
    assert!(status.success(), "solution.py failed: {status}");

    let read = std::fs::read_to_string(&read_csv_path).unwrap();
    let mut lines = read.lines();
    let csv = std::fs::read_to_string(out.join("solution.csv")).unwrap();
    assert_eq!(lines.next(), csv.lines().next(), "the same header");
    let got: Vec<&str> = lines.collect();
    // Every solution from the first navigated sample to the last, in order, 0.01 s apart.
    let summary = read_summary(&out);
    let navigated_s = summary["navigation_vs_truth"]["navigated_s"]
        .as_f64()
        .unwrap();
    assert_eq!(got.len(), (navigated_s * 100.0).round() as usize + 1);
    let t: Vec<f64> = got
        .iter()
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert!(t.windows(2).all(|w| (w[1] - w[0] - 0.01).abs() < 1e-9));
    assert_eq!(t.last().copied(), Some(220.0));
    // Each navigation row of solution.csv is, character for character, what the reader read
    // at that sample.
    let nav_rows: Vec<&str> = csv.lines().filter(|l| l.ends_with(",navigate")).collect();
    assert_eq!(nav_rows.len(), 1500);
    let read_set: std::collections::HashSet<&str> = got.iter().copied().collect();
    for r in &nav_rows {
        assert!(read_set.contains(r), "not read: {r}");
    }
    // The vehicle moved: the rows compared are not all alike.
    let first_lat = nav_rows[0].split(',').nth(1).unwrap();
    let last_lat = nav_rows.last().unwrap().split(',').nth(1).unwrap();
    assert_ne!(first_lat, last_lat);
    // The Python reader is not one of the run's processes: what its node leaves when it exits
    // (iceoryx2's global management segment of the domain) goes with the next `ins` command
    // once the domain is idle. Bounded: `ins clean` until nothing is left, at most 10 s.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while !ins_runtime::cleanup::leftover_files(&domain).is_empty()
        && std::time::Instant::now() < deadline
    {
        let o = Command::new(INS).arg("clean").output().unwrap();
        assert!(o.status.success(), "ins clean failed");
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    assert_clean(&domain);
}
