//! The running system: the real `ins` and stage binaries over real shared memory.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use ins_system_tests::{DomainGuard, Proc, processes_in_domain, unique_domain};

const INS: &str = env!("CARGO_BIN_EXE_ins");
const LONG: Duration = Duration::from_secs(300);
const STAGE_BINARIES: [&str; 6] = [
    "ins-driver",
    "ins-calibration",
    "ins-alignment",
    "ins-attitude",
    "ins-navigation",
    "ins-health",
];

fn bin_dir() -> PathBuf {
    let dir = Path::new(INS).parent().unwrap().to_path_buf();
    for b in STAGE_BINARIES {
        assert!(
            dir.join(b).is_file(),
            "{b} is not built in {}: run the tests with `cargo test --release --workspace`",
            dir.display()
        );
    }
    dir
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../imu/tests/fixtures")
        .join(name)
}

/// Fast mode plan and a short simulated run for tests.
const FAST: &[&str] = &[
    "--set",
    "source.duration_s=75",
    "--set",
    "source.rate_hz=100",
    "--set",
    "mode_plan.coarse_leveling.min_s=2",
    "--set",
    "mode_plan.coarse_leveling.max_s=5",
    "--set",
    "mode_plan.fine_leveling.min_s=10",
    "--set",
    "mode_plan.fine_leveling.max_s=20",
    "--set",
    "mode_plan.gyrocompassing.min_s=30",
    "--set",
    "mode_plan.gyrocompassing.max_s=45",
];

/// `ins` with the domain set; the process is killed and reaped on drop.
fn ins(domain: &ins_runtime::Domain, args: &[&str]) -> Command {
    let _ = bin_dir();
    let mut cmd = Command::new(INS);
    // A generous give-up bound: on a loaded 2-core CI machine a stage may be starved for a
    // while, and these tests check that nothing is lost.
    // The same for the heartbeat: a starved stage is not hung. The tests' own --set options
    // come later and win.
    cmd.arg(args[0])
        .arg("--set")
        .arg(format!("runtime.domain=\"{}\"", domain.as_str()))
        .args(["--set", "runtime.lossless_give_up_ms=10000"])
        .args(["--set", "runtime.stale_after_ms=10000"])
        .args(&args[1..]);
    cmd
}

/// Stage processes still running in the domain.
fn orphans(domain: &ins_runtime::Domain) -> Vec<String> {
    processes_in_domain(domain)
        .into_iter()
        .filter(|(_, args)| !args[0].ends_with("/ins"))
        .map(|(_, args)| args.join(" "))
        .collect()
}

fn assert_clean(domain: &ins_runtime::Domain) {
    let left = orphans(domain);
    assert!(left.is_empty(), "orphan processes: {left:?}");
    let shm: Vec<_> = ins_runtime::cleanup::leftover_files(domain)
        .into_iter()
        .filter(|p| p.starts_with("/dev/shm"))
        .filter(|p| !p.to_string_lossy().ends_with(".global_mgmt"))
        .collect();
    assert!(shm.is_empty(), "stale shared memory: {shm:?}");
}

fn run_ok(domain: &ins_runtime::Domain, args: &[&str]) -> Vec<String> {
    let mut p = Proc::spawn("ins", ins(domain, args));
    let (status, lines) = p.wait_exit(LONG);
    assert!(
        status.success(),
        "ins {args:?} failed ({status}); stdout: {lines:?}"
    );
    lines
}

/// `ins run` navigating from a known attitude, paced at 100 Hz real time for `duration_s`, so
/// that a test can act in the middle of the run.
fn paced_run(domain: &ins_runtime::Domain, out: &Path, duration_s: u32, extra: &[&str]) -> Proc {
    let out_s = out.display().to_string();
    let duration = format!("source.duration_s={duration_s}");
    let mut args = vec![
        "run",
        "--out",
        &out_s,
        "--initial-attitude",
        "1.5,-2,37",
        "--set",
        &duration,
        "--set",
        "source.rate_hz=100",
        "--set",
        "source.realtime=true",
        // A starved driver on a loaded machine is not a stopped IMU.
        "--set",
        "mode_plan.imu_stopped_ms=5000",
    ];
    args.extend_from_slice(extra);
    Proc::spawn("ins", ins(domain, &args))
}

fn read_summary(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

/// `ins run` replaying the error-free `static.csv` fixture at its true site (45°, 10°, 100 m;
/// roll 2°, pitch −1°, heading 30°; 100 Hz, 300 samples), before the test's own options.
fn static_fixture_run(imu: &str) -> Vec<&str> {
    vec![
        "run", "--imu", imu, "--lat", "45", "--lon", "10", "--height", "100",
    ]
}

fn read_csv(path: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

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
fn a_stage_killed_during_navigation_is_restarted_and_the_run_completes() {
    let domain = unique_domain("restart");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    // Real-time pace so the run lasts long enough to kill a stage in the middle.
    let mut p = paced_run(
        &domain,
        out.path(),
        8,
        &["--set", "runtime.stale_after_ms=5000"],
    );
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
    let rows = read_csv(&out.path().join("solution.csv"));
    let last_t: f64 = rows.last().unwrap()[0].parse().unwrap();
    assert!(last_t > 7.9, "run did not complete: last row at {last_t} s");
    assert_clean(&domain);
}

/// Watches the domain's navigation solutions until one reaches `t_s` of sample time.
fn wait_for_navigation(domain: &ins_runtime::Domain, t_s: f64, timeout: Duration) {
    use ins_messages::topics::NavigationTopic;
    let opts =
        ins_runtime::StageOptions::new(ins_messages::StageId::Tool, "test-watch", domain.clone());
    let watcher = ins_runtime::Stage::new(opts).unwrap();
    let nav = watcher.subscriber::<NavigationTopic>().unwrap();
    nav.connect(timeout).unwrap();
    let deadline = std::time::Instant::now() + timeout;
    while std::time::Instant::now() < deadline {
        if let Some(n) = nav.receive_timeout(Duration::from_millis(100)).unwrap()
            && n.header.sensor_time_ns as f64 * 1e-9 >= t_s
        {
            return;
        }
    }
    panic!("navigation never reached {t_s} s");
}

fn wait_for_stage(domain: &ins_runtime::Domain, stage: &str, timeout: Duration) -> u32 {
    let deadline = std::time::Instant::now() + timeout;
    let exe = format!("ins-{stage}");
    loop {
        if let Some((pid, _)) = processes_in_domain(domain)
            .into_iter()
            .find(|(_, args)| args[0].ends_with(&exe))
        {
            return pid;
        }
        assert!(std::time::Instant::now() < deadline, "{exe} never started");
        // Bounded poll of /proc for the stage to appear.
        std::thread::sleep(Duration::from_millis(20));
    }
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
fn a_stopped_imu_stream_ends_the_run_in_a_fault_and_everything_is_reaped() {
    let domain = unique_domain("imustop");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let mut p = paced_run(
        &domain,
        out.path(),
        60,
        &["--set", "mode_plan.imu_stopped_ms=1000"],
    );
    let driver = wait_for_stage(&domain, "driver", Duration::from_secs(30));
    wait_for_navigation(&domain, 1.0, Duration::from_secs(60));
    // The sensor hangs: the driver process stops (SIGSTOP) without exiting.
    // SAFETY: kill(2) on the pid of this test's driver.
    unsafe {
        libc::kill(driver as i32, libc::SIGSTOP);
    }
    let (status, _) = p.wait_exit(LONG);
    assert_eq!(status.code(), Some(1));
    let summary = read_summary(out.path());
    let fault = summary["fault"].as_str().unwrap_or_default();
    assert!(fault.contains("IMU stream stopped"), "{summary}");
    // What was computed before the stop is kept.
    assert!(read_csv(&out.path().join("solution.csv")).len() >= 10);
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
        assert_eq!(summary["samples"]["dropped"], 0);
        assert_clean(&domain);
    }
}
