//! What the system tests share: the binaries, the `ins` command with a test's domain, runs
//! and their outputs, and the check that nothing is left behind.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use ins_system_tests::{Proc, processes_in_domain};

pub const INS: &str = env!("CARGO_BIN_EXE_ins");
pub const LONG: Duration = Duration::from_secs(300);
pub const STAGE_BINARIES: [&str; 6] = [
    "ins-driver",
    "ins-calibration",
    "ins-alignment",
    "ins-attitude",
    "ins-navigation",
    "ins-health",
];

pub fn bin_dir() -> PathBuf {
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

pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../imu/tests/fixtures")
        .join(name)
}

/// Fast mode plan and a short simulated run for tests.
pub const FAST: &[&str] = &[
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
pub fn ins(domain: &ins_runtime::Domain, args: &[&str]) -> Command {
    let _ = bin_dir();
    let mut cmd = Command::new(INS);
    // The runtime's own limits: a starved stage under back-pressure must not be taken for
    // dead (README "Recovery"). The tests' own --set options come later and win.
    cmd.arg(args[0])
        .arg("--set")
        .arg(format!("runtime.domain=\"{}\"", domain.as_str()))
        .args(&args[1..]);
    cmd
}

/// Stage processes still running in the domain.
pub fn orphans(domain: &ins_runtime::Domain) -> Vec<String> {
    processes_in_domain(domain)
        .into_iter()
        .filter(|(_, args)| !args[0].ends_with("/ins"))
        .map(|(_, args)| args.join(" "))
        .collect()
}

/// Waits (bounded) until the stages of a killed supervisor have followed it (PDEATHSIG).
pub fn wait_stages_gone(domain: &ins_runtime::Domain, timeout: std::time::Duration) {
    let deadline = std::time::Instant::now() + timeout;
    while !orphans(domain).is_empty() {
        assert!(
            std::time::Instant::now() < deadline,
            "stages outlived the supervisor: {:?}",
            orphans(domain)
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// No process, no shared memory and no iceoryx2 folder of the domain is left.
pub fn assert_clean(domain: &ins_runtime::Domain) {
    let left = orphans(domain);
    assert!(left.is_empty(), "orphan processes: {left:?}");
    let files = ins_runtime::cleanup::leftover_files(domain);
    assert!(files.is_empty(), "left behind: {files:?}");
    assert!(
        !domain.root_dir().exists(),
        "the domain folder {} is left",
        domain.root_dir().display()
    );
}

pub fn run_ok(domain: &ins_runtime::Domain, args: &[&str]) -> Vec<String> {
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
pub fn paced_run(
    domain: &ins_runtime::Domain,
    out: &Path,
    duration_s: u32,
    extra: &[&str],
) -> Proc {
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
    ];
    args.extend_from_slice(extra);
    Proc::spawn("ins", ins(domain, &args))
}

pub fn read_summary(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

/// `ins run` replaying the error-free `static.csv` fixture at its true site (45°, 10°, 100 m;
/// roll 2°, pitch −1°, heading 30°; 100 Hz, 300 samples), before the test's own options.
pub fn static_fixture_run(imu: &str) -> Vec<&str> {
    vec![
        "run", "--imu", imu, "--lat", "45", "--lon", "10", "--height", "100",
    ]
}

pub fn read_csv(path: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

/// Watches the domain's navigation solutions until one reaches `t_s` of sample time.
pub fn wait_for_navigation(domain: &ins_runtime::Domain, t_s: f64, timeout: Duration) {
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

pub fn wait_for_stage(domain: &ins_runtime::Domain, stage: &str, timeout: Duration) -> u32 {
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

/// Waits until the run has reached `t_s` of sample time (as far as the calibration stage, or
/// for a fault of the calibration the attitude stage, has taken its IMU samples; both follow
/// the driver closely), then sends `sig` to the current process of stage `instance`; returns
/// its pid.
pub fn signal_at(
    domain: &ins_runtime::Domain,
    instance: &str,
    t_s: f64,
    sig: i32,
    timeout: Duration,
) -> u32 {
    use ins_messages::topics::HeartbeatTopic;
    let clock = if instance == "calibration" {
        "attitude"
    } else {
        "calibration"
    };
    let opts =
        ins_runtime::StageOptions::new(ins_messages::StageId::Tool, "test-beats", domain.clone());
    let watcher = ins_runtime::Stage::new(opts).unwrap();
    let beats = watcher.subscriber::<HeartbeatTopic>().unwrap();
    let deadline = std::time::Instant::now() + timeout;
    while std::time::Instant::now() < deadline {
        let Some(hb) = beats.receive_timeout(Duration::from_millis(100)).unwrap() else {
            continue;
        };
        if hb.instance_name() != clock || (hb.header.sensor_time_ns as f64) * 1e-9 < t_s {
            continue;
        }
        let pid = stage_pid(domain, instance).unwrap_or_else(|| panic!("no {instance} running"));
        // SAFETY: kill(2) on a stage process of this test's domain.
        unsafe {
            libc::kill(pid as i32, sig);
        }
        return pid;
    }
    panic!("the run never reached {t_s} s of sample time");
}

/// The pid of the process of stage `instance` in the domain.
pub fn stage_pid(domain: &ins_runtime::Domain, instance: &str) -> Option<u32> {
    processes_in_domain(domain)
        .into_iter()
        .find(|(_, args)| {
            args.windows(2)
                .any(|w| w[0] == "--instance" && w[1] == instance)
        })
        .map(|(pid, _)| pid)
}

/// The arguments of the road scenario: 220 s at 100 Hz (120 s at rest, then a drive), with a
/// short alignment (about 70 s), at `speed` times real time (`None`: as fast as possible).
pub fn road_args<'a>(out: &'a str, speed: Option<&'a str>) -> Vec<String> {
    let mut a: Vec<String> = [
        "run",
        "--out",
        out,
        "--set",
        "source.scenario=\"road\"",
        "--set",
        "source.duration_s=220",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    a.extend(FAST.iter().skip(2).map(|s| s.to_string()));
    if let Some(sp) = speed {
        a.extend(["--set".to_string(), format!("source.speed={sp}")]);
    }
    a
}
