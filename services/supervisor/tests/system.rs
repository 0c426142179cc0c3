//! The running system: the real `ins` and stage binaries over real shared memory.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::*;
use ins_system_tests::{DomainGuard, unique_domain};

#[test]
fn full_mode_sequence_on_simulated_data() {
    let domain = unique_domain("sequence");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let out_s = out.path().display().to_string();
    let mut args = FAST.to_vec();
    args.splice(0..0, ["run", "--out", &out_s]);
    run_ok(&domain, &args);
    let rows = read_csv(&out.path().join("solution.csv"));
    let modes: Vec<&str> = rows.iter().map(|r| r[10].as_str()).collect();
    // The modes appear in order, each at least once, never going back.
    let order = [
        "coarse_leveling",
        "fine_leveling",
        "gyrocompassing",
        "navigate",
    ];
    let mut at = 0;
    for m in &modes {
        let i = order.iter().position(|o| o == m).expect("known mode");
        assert!(i >= at, "mode went back: {modes:?}");
        at = i;
    }
    assert_eq!(at, 3, "never reached navigate");
    for o in order {
        assert!(modes.contains(&o), "{o} missing");
    }
    // One row per 0.1 s of sample time plus the last sample: 75 s at 100 Hz.
    assert!((rows.len() as i64 - 751).abs() <= 1, "{} rows", rows.len());
    let summary = read_summary(out.path());
    assert_eq!(summary["transitions"].as_array().unwrap().len(), 3);
    assert_eq!(summary["samples"]["read"], 7500);
    assert_eq!(summary["samples"]["dropped"], 0);
    // Stationary: the navigation drifts at most metres in 30 s with navigation-grade sensors
    // (Schuler: δa/g tilt gives ≤ ½ δa t² ≈ 0.2 m; the heading error adds less).
    let drift = summary["navigation_vs_truth"]["horizontal_m"]
        .as_f64()
        .unwrap();
    assert!(drift < 5.0, "drift {drift} m");
    assert_clean(&domain);
}

#[test]
fn csv_fixture_replays_to_solution_csv() {
    let domain = unique_domain("csvreplay");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let out_s = out.path().display().to_string();
    let imu = fixture("static.csv").display().to_string();
    let mut args = static_fixture_run(&imu);
    args.extend(["--initial-attitude", "2,-1,30", "--out", &out_s]);
    run_ok(&domain, &args);
    let text = std::fs::read_to_string(out.path().join("solution.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "t,lat_deg,lon_deg,h_m,ve,vn,vu,roll_deg,pitch_deg,heading_deg,mode"
    );
    let rows = read_csv(&out.path().join("solution.csv"));
    // 3 s of samples: a row each 0.1 s (30) plus the last sample.
    assert_eq!(rows.len(), 31);
    for r in &rows {
        assert_eq!(r[10], "navigate");
        let lat: f64 = r[1].parse().unwrap();
        let lon: f64 = r[2].parse().unwrap();
        // Error-free stationary data: within a millimetre of the site (1e-8° ≈ 1 mm).
        assert!(
            (lat - 45.0).abs() < 1e-8 && (lon - 10.0).abs() < 1e-8,
            "{r:?}"
        );
        let heading: f64 = r[9].parse().unwrap();
        assert!((heading - 30.0).abs() < 1e-5, "{r:?}");
        assert_eq!(r[1].split('.').nth(1).unwrap().len(), 9);
        assert_eq!(r[9].split('.').nth(1).unwrap().len(), 6);
        assert_eq!(r[3].split('.').nth(1).unwrap().len(), 4);
    }
    assert_clean(&domain);
}

#[test]
fn replay_speed_does_not_change_the_solution() {
    let imu = fixture("static.csv").display().to_string();
    let mut outputs = Vec::new();
    // As fast as possible, at 4× real time, and as fast as possible again.
    for speed in [None, Some("4"), None] {
        let domain = unique_domain("speed");
        let _g = DomainGuard(domain.clone());
        let out = tempfile::tempdir().unwrap();
        let out_s = out.path().display().to_string();
        let mut args = static_fixture_run(&imu);
        args.extend([
            "--out",
            &out_s,
            "--set",
            "mode_plan.coarse_leveling.min_s=0.5",
            "--set",
            "mode_plan.coarse_leveling.max_s=1",
            "--set",
            "mode_plan.fine_leveling.min_s=1",
            "--set",
            "mode_plan.fine_leveling.max_s=1",
            "--set",
            "mode_plan.gyrocompassing.min_s=0.5",
            "--set",
            "mode_plan.gyrocompassing.max_s=0.5",
            "--set",
            "mode_plan.checkpoint_s=0.5",
        ]);
        let s;
        if let Some(sp) = speed {
            s = format!("source.speed={sp}");
            args.extend(["--set", &s]);
        }
        run_ok(&domain, &args);
        outputs.push(std::fs::read(out.path().join("solution.csv")).unwrap());
        assert_clean(&domain);
    }
    assert!(outputs[0].len() > 100);
    assert!(
        outputs[0] == outputs[1],
        "solution.csv differs between replay speeds"
    );
    assert!(
        outputs[0] == outputs[2],
        "solution.csv differs from run to run"
    );
}

#[test]
fn a_stage_is_swapped_through_the_launch_file() {
    let domain = unique_domain("swap");
    let _g = DomainGuard(domain.clone());
    let dir = tempfile::tempdir().unwrap();
    // Another implementation of the calibration stage: a wrapper that leaves a mark, then
    // runs the real one with the same contract.
    let marker = dir.path().join("swapped-calibration-ran");
    let wrapper = dir.path().join("my-calibration");
    std::fs::write(
        &wrapper,
        format!(
            "#!/bin/sh\necho \"$@\" > '{}'\nexec '{}' \"$@\"\n",
            marker.display(),
            bin_dir().join("ins-calibration").display()
        ),
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&wrapper, std::fs::Permissions::from_mode(0o755)).unwrap();
    let imu = fixture("static.csv").display().to_string();
    let exe = format!("stages.calibration.exe=\"{}\"", wrapper.display());
    let mut args = static_fixture_run(&imu);
    args.extend(["--initial-attitude", "2,-1,30", "--set", &exe]);
    run_ok(&domain, &args);
    let args = std::fs::read_to_string(&marker).expect("the swapped executable ran");
    assert!(args.contains("--instance calibration"), "{args}");
    assert_clean(&domain);
}

#[test]
fn a_stage_killed_during_navigation_resumes_and_the_solution_is_unchanged() {
    // The same run uninterrupted, as fast as possible: the reference.
    let reference = {
        let domain = unique_domain("restartref");
        let _g = DomainGuard(domain.clone());
        let out = tempfile::tempdir().unwrap();
        let out_s = out.path().display().to_string();
        run_ok(
            &domain,
            &[
                "run",
                "--out",
                &out_s,
                "--initial-attitude",
                "1.5,-2,37",
                "--set",
                "source.duration_s=8",
                "--set",
                "source.rate_hz=100",
            ],
        );
        assert_clean(&domain);
        std::fs::read(out.path().join("solution.csv")).unwrap()
    };
    let domain = unique_domain("restart");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    // Real-time pace so the run lasts long enough to kill a stage in the middle.
    let mut p = paced_run(&domain, out.path(), 8, &[]);
    // Wait until the navigation stage has navigated 2 s of sample time, then SIGKILL it.
    let nav_pid = wait_for_stage(&domain, "navigation", Duration::from_secs(30));
    wait_for_navigation(&domain, 2.0, Duration::from_secs(60));
    // SAFETY: kill(2) on a pid we just read from /proc for this test's domain.
    unsafe {
        libc::kill(nav_pid as i32, libc::SIGKILL);
    }
    let (status, lines) = p.wait_exit(LONG);
    assert!(
        status.success(),
        "ins failed after the kill ({status}): {lines:?}"
    );
    let summary = read_summary(out.path());
    assert!(
        summary["stages"]["navigation"]["restarts"]
            .as_u64()
            .unwrap()
            >= 1,
        "{summary}"
    );
    assert_eq!(summary["samples"]["lost"], 0, "{summary}");
    // The whole file, not just its end: a reset to the start would look right at a
    // stationary site.
    let solution = std::fs::read(out.path().join("solution.csv")).unwrap();
    assert!(
        solution == reference,
        "the solution differs after the restart"
    );
    assert_clean(&domain);
}

#[test]
fn bad_launch_files_are_rejected_with_the_key_named() {
    let _ = bin_dir();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/launch");
    let mut checked = 0;
    for e in std::fs::read_dir(&dir).unwrap().flatten() {
        let path = e.path();
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        let out = Command::new(INS).arg("check").arg(&path).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        if name.starts_with("valid-") {
            assert!(out.status.success(), "{name}: {stderr}");
        } else if name.starts_with("invalid-") {
            let text = std::fs::read_to_string(&path).unwrap();
            let expected = text
                .lines()
                .next()
                .and_then(|l| l.strip_prefix("# error: "))
                .expect("invalid fixtures start with '# error: <expected text>'");
            assert_eq!(out.status.code(), Some(1), "{name} was accepted");
            assert!(
                stderr.contains(expected),
                "{name}: expected {expected:?} in {stderr:?}"
            );
            assert!(
                stderr.contains(&name),
                "{name}: the file is not named: {stderr}"
            );
        }
        checked += 1;
    }
    assert!(checked >= 10);
}

#[test]
fn a_stopped_driver_is_restarted_and_the_solution_is_unchanged() {
    let run = |domain: &ins_runtime::Domain, out: &Path| paced_run(domain, out, 6, &[]);
    let reference = {
        let domain = unique_domain("stopref");
        let _g = DomainGuard(domain.clone());
        let out = tempfile::tempdir().unwrap();
        let (status, lines) = run(&domain, out.path()).wait_exit(LONG);
        assert!(status.success(), "{lines:?}");
        assert_clean(&domain);
        std::fs::read(out.path().join("solution.csv")).unwrap()
    };
    let domain = unique_domain("imustop");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let mut p = run(&domain, out.path());
    let driver = wait_for_stage(&domain, "driver", Duration::from_secs(30));
    wait_for_navigation(&domain, 1.0, Duration::from_secs(60));
    // The driver hangs (SIGSTOP) beyond the stale limit: the supervisor kills it, and its
    // successor resumes where it stopped.
    // SAFETY: kill(2) on the pid of this test's driver.
    unsafe {
        libc::kill(driver as i32, libc::SIGSTOP);
    }
    let (status, lines) = p.wait_exit(LONG);
    assert!(status.success(), "{status}: {lines:?}");
    let summary = read_summary(out.path());
    assert!(
        summary["stages"]["driver"]["restarts"].as_u64().unwrap() >= 1,
        "{summary}"
    );
    assert_eq!(summary["samples"]["lost"], 0, "{summary}");
    let solution = std::fs::read(out.path().join("solution.csv")).unwrap();
    assert!(
        solution == reference,
        "the solution differs after the driver's restart"
    );
    assert_clean(&domain);
}

#[test]
fn the_laser_gyro_recording_aligns_through_the_whole_system() {
    let imu = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/psins-lasergyro/lasergyro.imu")
        .display()
        .to_string();
    for aligner in ["loop", "kalman"] {
        let domain = unique_domain("lasergyro");
        let _g = DomainGuard(domain.clone());
        let out = tempfile::tempdir().unwrap();
        let out_s = out.path().display().to_string();
        let args = format!("stages.alignment.args=[\"--aligner\",\"{aligner}\"]");
        // The site comes from the file's header; the default mode plan.
        run_ok(
            &domain,
            &["run", "--imu", &imu, "--out", &out_s, "--set", &args],
        );
        let summary = read_summary(out.path());
        let heading = summary["alignment"]["heading_deg"].as_f64().unwrap();
        assert!(
            (heading - 90.6).abs() <= 0.3,
            "{aligner}: heading {heading}"
        );
        assert_eq!(summary["alignment"]["completed"], true);
        // Every sample of the recording went through, none lost.
        assert_eq!(summary["samples"]["read"], 184_718);
        assert_eq!(summary["samples"]["processed"], 184_718);
        assert_eq!(summary["samples"]["lost"], 0);
        assert_eq!(summary["samples"]["dropped"], 0);
        assert_clean(&domain);
    }
}

#[test]
fn the_in_process_composition_gives_the_same_solution() {
    let imu = fixture("static.csv").display().to_string();
    let lasergyro = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/psins-lasergyro/lasergyro.imu")
        .display()
        .to_string();
    let mut sim = FAST.to_vec();
    sim.insert(0, "run");
    let mut fixture_run = static_fixture_run(&imu);
    fixture_run.extend(["--initial-attitude", "2,-1,30"]);
    let cases: Vec<(&str, Vec<&str>)> = vec![
        ("simulation", sim),
        ("fixture", fixture_run),
        ("lasergyro", vec!["run", "--imu", &lasergyro]),
    ];
    for (name, args) in cases {
        let mut outputs = Vec::new();
        for in_process in [false, true] {
            let domain = unique_domain("inproc");
            let _g = DomainGuard(domain.clone());
            let out = tempfile::tempdir().unwrap();
            let out_s = out.path().display().to_string();
            let mut a = args.clone();
            a.extend(["--out", &out_s]);
            if in_process {
                a.push("--in-process");
            }
            run_ok(&domain, &a);
            outputs.push(std::fs::read(out.path().join("solution.csv")).unwrap());
            assert_clean(&domain);
        }
        assert!(outputs[0].len() > 1000, "{name}");
        assert!(
            outputs[0] == outputs[1],
            "{name}: the in-process solution.csv differs from the pipeline's"
        );
    }
}
