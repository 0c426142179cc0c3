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

/// Found by the 100-run soak: attitude and navigation killed within milliseconds of each
/// other. Each successor waited for the other to poll its outputs before publishing, and
/// neither polled before its own wait ended: the pipeline stood still.
#[test]
fn attitude_and_navigation_killed_together_resume_exactly() {
    let domain = unique_domain("pairkill");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let p = road_run(&domain, out.path(), Some("10"));
    signal_at(
        &domain,
        "attitude",
        130.0,
        libc::SIGKILL,
        Duration::from_secs(120),
    );
    let pid = stage_pid(&domain, "navigation").expect("navigation running");
    // SAFETY: kill(2) on a stage process of this test's domain.
    unsafe {
        libc::kill(pid as i32, libc::SIGKILL);
    }
    assert_identical(
        &domain,
        out.path(),
        p,
        &[("attitude", 1), ("navigation", 1)],
    );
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

/// Waits (bounded) for the supervisor's Navigate command; returns its first sample's time [s].
fn wait_for_navigate(domain: &ins_runtime::Domain, timeout: Duration) -> f64 {
    use ins_messages::topics::ModeCommandTopic;
    let opts =
        ins_runtime::StageOptions::new(ins_messages::StageId::Tool, "test-mode", domain.clone());
    let watcher = ins_runtime::Stage::new(opts).unwrap();
    let mode = watcher.subscriber::<ModeCommandTopic>().unwrap();
    let deadline = std::time::Instant::now() + timeout;
    while std::time::Instant::now() < deadline {
        if let Some(c) = mode.receive_timeout(Duration::from_millis(100)).unwrap()
            && c.mode == ins_messages::Mode::Navigate as u32
        {
            // 100 Hz (`FAST`).
            return c.header.imu_seq as f64 / 100.0;
        }
    }
    panic!("no Navigate command within {timeout:?}");
}

/// The soak's stall (issue 19): navigation stopped during the alignment, so that the answers
/// it sleeps through fill its queue of commands and the Navigate published then is dropped
/// for it; the attitude stage killed while navigation is still stopped; navigation continued.
/// The Navigate is published again until a solution comes, so the run ends as the
/// uninterrupted one.
#[test]
fn navigation_stopped_through_the_navigate_command_and_attitude_killed_meanwhile() {
    // Checkpoints every 0.25 s: 64 answers (a queue of commands) in 16 s of data, 0.4 s at
    // 40× real time; a stop of about a second is not yet taken for a death (3 s).
    let extra = [
        "--set",
        "mode_plan.checkpoint_s=0.25",
        "--set",
        "runtime.stale_after_ms=3000",
    ];
    let reference = {
        let domain = unique_domain("stopkillref");
        let _g = DomainGuard(domain.clone());
        let out = tempfile::tempdir().unwrap();
        let out_s = out.path().display().to_string();
        let mut args = road_args(&out_s, None);
        args.extend(extra.iter().map(|s| s.to_string()));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        run_ok(&domain, &args);
        assert_clean(&domain);
        std::fs::read(out.path().join("solution.csv")).unwrap()
    };
    let domain = unique_domain("stopkill");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let out_s = out.path().display().to_string();
    let mut args = road_args(&out_s, Some("40"));
    args.extend(extra.iter().map(|s| s.to_string()));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut p = Proc::spawn("ins", ins(&domain, &args));
    // In the gyrocompassing, 20 s of data (80 answers) before its end at 70 s.
    let nav = signal_at(
        &domain,
        "navigation",
        50.0,
        libc::SIGSTOP,
        Duration::from_secs(120),
    );
    let start_s = wait_for_navigate(&domain, Duration::from_secs(60));
    let attitude = signal_at(
        &domain,
        "attitude",
        start_s + 0.5,
        libc::SIGKILL,
        Duration::from_secs(60),
    );
    // Its successor is up (bounded wait on /proc), then navigation goes on.
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while stage_pid(&domain, "attitude").is_none_or(|pid| pid == attitude) {
        assert!(std::time::Instant::now() < deadline, "no successor");
        std::thread::sleep(Duration::from_millis(20));
    }
    // SAFETY: kill(2) on the stopped navigation stage of this test.
    unsafe {
        libc::kill(nav as i32, libc::SIGCONT);
    }
    let (status, lines) = p.wait_exit(LONG);
    assert!(status.success(), "ins failed ({status}): {lines:?}");
    let summary = read_summary(out.path());
    assert_eq!(summary["samples"]["lost"], 0, "{summary}");
    assert!(summary["stages"]["attitude"]["restarts"].as_u64().unwrap() >= 1);
    let solution = std::fs::read(out.path().join("solution.csv")).unwrap();
    assert!(
        solution == reference,
        "solution.csv differs from the uninterrupted run's (kept in {})",
        out.path().display()
    );
    assert_clean(&domain);
}

/// A successor stopped before it is ready (soak: "kill attitude, stop attitude"): it is killed
/// as stale and restarted again; its own dead node is removed at once (its predecessor's stays
/// until a successor is ready), so the next successor finds a free publisher slot.
#[test]
fn a_successor_stopped_before_it_is_ready_is_replaced() {
    let domain = unique_domain("stopsucc");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let p = road_run(&domain, out.path(), Some("10"));
    let first = signal_at(
        &domain,
        "attitude",
        130.0,
        libc::SIGKILL,
        Duration::from_secs(120),
    );
    // Its successor, stopped as soon as it exists (bounded poll of /proc).
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    let successor = loop {
        if let Some(pid) = stage_pid(&domain, "attitude").filter(|p| *p != first) {
            break pid;
        }
        assert!(std::time::Instant::now() < deadline, "no successor");
        std::thread::sleep(Duration::from_millis(2));
    };
    // SAFETY: kill(2) on a stage process of this test's domain.
    unsafe {
        libc::kill(successor as i32, libc::SIGSTOP);
    }
    assert_identical(&domain, out.path(), p, &[("attitude", 2)]);
}
