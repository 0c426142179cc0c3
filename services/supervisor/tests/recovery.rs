//! Recovery (README "Recovery"): any stage killed at any moment is restarted and resumes
//! exactly where its predecessor stopped, so the run's `solution.csv` is byte for byte the
//! uninterrupted run's; losses are counted and said; a killed supervisor's run is resumed;
//! nothing is left behind.

mod common;

use std::path::Path;
use std::sync::OnceLock;
use std::time::Duration;

use common::*;
use ins_system_tests::{DomainGuard, Proc, unique_domain};

/// The road run uninterrupted, as fast as possible, computed once.
fn road_reference() -> &'static [u8] {
    static REF: OnceLock<Vec<u8>> = OnceLock::new();
    REF.get_or_init(|| {
        let domain = unique_domain("roadref");
        let _g = DomainGuard(domain.clone());
        let out = tempfile::tempdir().unwrap();
        let out_s = out.path().display().to_string();
        let args = road_args(&out_s, None);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        run_ok(&domain, &args);
        assert_clean(&domain);
        std::fs::read(out.path().join("solution.csv")).unwrap()
    })
}

/// Starts the road run at `speed` times real time.
fn road_run(domain: &ins_runtime::Domain, out: &Path, speed: Option<&str>) -> Proc {
    let out_s = out.display().to_string();
    let args = road_args(&out_s, speed);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    Proc::spawn("ins", ins(domain, &args))
}

/// The run ended well, lost nothing, restarted `stage` `kills` times, and gave the reference.
fn assert_identical(domain: &ins_runtime::Domain, out: &Path, mut p: Proc, stages: &[(&str, u64)]) {
    let (status, lines) = p.wait_exit(LONG);
    assert!(status.success(), "ins failed ({status}): {lines:?}");
    let summary = read_summary(out);
    for (stage, kills) in stages {
        let restarts = summary["stages"][stage]["restarts"].as_u64().unwrap();
        assert!(
            restarts >= *kills,
            "{stage}: {restarts} restarts for {kills} kills"
        );
        // Each death while navigating has its pause of the output measured (deaths before the
        // output resumed count as one; those during the alignment are not timed).
        let pauses = summary["stages"][stage]["recovery_ms"].as_array().unwrap();
        assert!(
            !pauses.is_empty() && pauses.len() as u64 <= restarts,
            "{stage}: recovery_ms {pauses:?} for {restarts} restarts"
        );
        assert!(pauses.iter().all(|v| v.as_f64().is_some_and(|x| x > 0.0)));
    }
    assert_eq!(summary["samples"]["lost"], 0, "{summary}");
    assert_eq!(summary["samples"]["read"], 22_000);
    let solution = std::fs::read(out.join("solution.csv")).unwrap();
    assert!(
        solution == road_reference(),
        "solution.csv differs from the uninterrupted run's (kept in {})",
        out.display()
    );
    assert_clean(domain);
}

/// Kills `stage` in coarse leveling, fine leveling, gyrocompassing and twice while navigating
/// (sample times 2, 14, 40, 130 and 180 s), at 10× real time.
fn killed_in_every_phase(stage: &str) {
    let domain = unique_domain(stage);
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let p = road_run(&domain, out.path(), Some("10"));
    let times = [2.0, 14.0, 40.0, 130.0, 180.0];
    for t in times {
        signal_at(&domain, stage, t, libc::SIGKILL, Duration::from_secs(120));
    }
    assert_identical(&domain, out.path(), p, &[(stage, times.len() as u64)]);
}

#[test]
fn the_driver_killed_in_every_phase_resumes_exactly() {
    killed_in_every_phase("driver");
}

#[test]
fn calibration_killed_in_every_phase_resumes_exactly() {
    killed_in_every_phase("calibration");
}

#[test]
fn the_alignment_killed_in_every_phase_resumes_exactly() {
    killed_in_every_phase("alignment");
}

#[test]
fn the_attitude_stage_killed_in_every_phase_resumes_exactly() {
    killed_in_every_phase("attitude");
}

#[test]
fn the_navigation_stage_killed_in_every_phase_resumes_exactly() {
    killed_in_every_phase("navigation");
}

#[test]
fn the_health_stage_killed_in_every_phase_resumes_exactly() {
    killed_in_every_phase("health");
}

#[test]
fn two_stages_killed_a_second_apart_and_a_kill_at_full_speed() {
    // Calibration, then navigation one second later, at 10× real time.
    let domain = unique_domain("twokills");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let p = road_run(&domain, out.path(), Some("10"));
    signal_at(
        &domain,
        "calibration",
        100.0,
        libc::SIGKILL,
        Duration::from_secs(120),
    );
    signal_at(
        &domain,
        "navigation",
        110.0,
        libc::SIGKILL,
        Duration::from_secs(120),
    );
    assert_identical(
        &domain,
        out.path(),
        p,
        &[("calibration", 1), ("navigation", 1)],
    );

    // As fast as possible: the attitude stage when it is past the start of the drive.
    let domain = unique_domain("fastkill");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let p = road_run(&domain, out.path(), None);
    signal_at(
        &domain,
        "attitude",
        125.0,
        libc::SIGKILL,
        Duration::from_secs(120),
    );
    assert_identical(&domain, out.path(), p, &[("attitude", 1)]);
}

#[test]
fn a_stage_stopped_beyond_the_heartbeat_limit_is_restarted_with_the_same_result() {
    let domain = unique_domain("stopped");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let p = road_run(&domain, out.path(), Some("10"));
    // Stopped for longer than the stale limit (1.5 s): killed and restarted.
    let pid = signal_at(
        &domain,
        "calibration",
        100.0,
        libc::SIGSTOP,
        Duration::from_secs(120),
    );
    std::thread::sleep(Duration::from_secs(3));
    // SAFETY: kill(2) on the (by now killed) stopped stage of this test.
    unsafe {
        libc::kill(pid as i32, libc::SIGCONT);
    }
    assert_identical(&domain, out.path(), p, &[("calibration", 1)]);
}

#[test]
fn a_killed_supervisor_is_resumed_and_the_file_ends_identical() {
    let domain = unique_domain("resume");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let out_s = out.path().display().to_string();
    let mut p = road_run(&domain, out.path(), Some("10"));
    // Well into the navigation (a persisted cut is at most about a second old).
    signal_at(&domain, "navigation", 150.0, 0, Duration::from_secs(120));
    std::thread::sleep(Duration::from_millis(1500));
    p.kill();
    // The stages follow their supervisor (PDEATHSIG).
    wait_stages_gone(&domain, Duration::from_secs(30));
    let state = out.path().join("state/resume.state");
    assert!(state.is_file(), "no persisted cut");

    // A corrupted state file is refused by name.
    let good = std::fs::read(&state).unwrap();
    let mut bad = good.clone();
    let last = bad.len() - 1;
    bad[last] ^= 0x55;
    std::fs::write(&state, &bad).unwrap();
    let o = std::process::Command::new(INS)
        .args(["run", "--resume", &out_s])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("resume.state") && stderr.contains("checksum"),
        "{stderr}"
    );
    std::fs::write(&state, &good).unwrap();

    // Resumed: the file ends as the uninterrupted run's.
    let mut r = Proc::spawn("ins --resume", {
        let mut c = std::process::Command::new(INS);
        c.args(["run", "--resume", &out_s]);
        c
    });
    let (status, lines) = r.wait_exit(LONG);
    assert!(status.success(), "resume failed ({status}): {lines:?}");
    let solution = std::fs::read(out.path().join("solution.csv")).unwrap();
    assert!(
        solution == road_reference(),
        "the resumed solution.csv differs (kept in {})",
        out.path().display()
    );
    let summary = read_summary(out.path());
    assert_eq!(summary["samples"]["lost"], 0, "{summary}");
    // Resuming a completed run is refused.
    let o = std::process::Command::new(INS)
        .args(["run", "--resume", &out_s])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("completed"));
    assert_clean(&domain);
}

#[test]
fn an_hour_at_full_speed_with_a_busy_core_is_not_taken_for_dead() {
    let domain = unique_domain("hour");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let out_s = out.path().display().to_string();
    // Another process keeps one of the two cores busy.
    let mut busy = Proc::spawn("busy", {
        let mut c = std::process::Command::new("sh");
        c.args(["-c", "while :; do :; done"]);
        c
    });
    run_ok(
        &domain,
        &["run", "--out", &out_s, "--set", "source.duration_s=3600"],
    );
    busy.kill();
    let summary = read_summary(out.path());
    for (stage, s) in summary["stages"].as_object().unwrap() {
        assert_eq!(s["restarts"], 0, "{stage} was restarted: {summary}");
    }
    assert_eq!(summary["samples"]["read"], 720_000);
    assert_eq!(summary["samples"]["lost"], 0);
    // A row each 0.1 s of the 3600 s, plus the last sample.
    assert_eq!(read_csv(&out.path().join("solution.csv")).len(), 36_001);
    assert_clean(&domain);
}

#[test]
fn ins_soak_passes_three_faulted_runs() {
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("soak.json");
    let o = std::process::Command::new(INS)
        .args(["soak", "--runs", "3", "--seed", "5", "--report"])
        .arg(&report)
        .args(["--set", "source.duration_s=600"])
        .output()
        .unwrap();
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap())
        .unwrap_or_else(|e| panic!("report: {e}; {}", String::from_utf8_lossy(&o.stderr)));
    assert!(o.status.success(), "{r}");
    assert_eq!(r["passed"], true);
    assert_eq!(r["runs"], 3);
    assert_eq!(r["identical_runs"], 3);
    assert_eq!(r["samples_lost"], 0);
    assert_eq!(r["shm_residue_files"], 0);
    assert!(r["faults_injected"].as_u64().unwrap() >= 3, "{r}");
}
