//! On the vehicle: systemd notifications, real-time settings per stage and `ins doctor`, with
//! the real `ins` and stage binaries over real shared memory.

mod common;

use std::os::unix::net::UnixDatagram;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::*;
use ins_system_tests::{DomainGuard, Proc, unique_domain};

/// Receives the datagrams of `sock` on a thread until the returned flag is set (then what is
/// still queued), and returns them from the thread's join.
fn collect_datagrams(
    sock: UnixDatagram,
) -> (Arc<AtomicBool>, std::thread::JoinHandle<Vec<String>>) {
    let done = Arc::new(AtomicBool::new(false));
    let flag = done.clone();
    let handle = std::thread::spawn(move || {
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let mut got = Vec::new();
        let mut buf = [0u8; 4096];
        loop {
            match sock.recv(&mut buf) {
                Ok(n) => got.push(String::from_utf8_lossy(&buf[..n]).trim_end().to_string()),
                Err(_) if flag.load(Ordering::SeqCst) => return got,
                Err(_) => {}
            }
        }
    });
    (done, handle)
}

#[test]
fn systemd_gets_ready_status_watchdog_and_stopping_in_order() {
    let domain = unique_domain("notify");
    let _g = DomainGuard(domain.clone());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&path).unwrap();
    let out_s = dir.path().join("out").display().to_string();
    let mut args = FAST.to_vec();
    // 75 s of data at 25 times real time: 3 s of run.
    args.splice(0..0, ["run", "--out", &out_s, "--set", "source.speed=25"]);
    let mut cmd = ins(&domain, &args);
    // WatchdogSec=0.4 s: petted every 0.2 s.
    cmd.env("NOTIFY_SOCKET", &path)
        .env("WATCHDOG_USEC", "400000")
        .env_remove("WATCHDOG_PID");
    let (done, collector) = collect_datagrams(sock);
    let t0 = Instant::now();
    let mut p = Proc::spawn("ins", cmd);
    let (status, _) = p.wait_exit(LONG);
    let wall = t0.elapsed();
    done.store(true, Ordering::SeqCst);
    let got = collector.join().unwrap();
    assert!(status.success(), "ins failed ({status}): {got:?}");
    let first = |m: &str| got.iter().position(|g| g.starts_with(m));
    let ready = first("READY=1").expect("READY=1");
    let status_at = first("STATUS=").expect("STATUS=");
    let watchdog = first("WATCHDOG=1").expect("WATCHDOG=1");
    let stopping = first("STOPPING=1").expect("STOPPING=1");
    assert_eq!(ready, 0, "READY=1 comes first: {got:?}");
    assert!(
        ready < status_at && status_at < watchdog && watchdog < stopping,
        "{got:?}"
    );
    assert_eq!(stopping, got.len() - 1, "STOPPING=1 comes last: {got:?}");
    assert_eq!(got.iter().filter(|g| *g == "READY=1").count(), 1);
    // Every mode change is told, in the order of the sequence, each once.
    let modes: Vec<&str> = got
        .iter()
        .filter_map(|g| g.strip_prefix("STATUS=mode "))
        .map(|s| s.split(';').next().unwrap())
        .collect();
    assert_eq!(
        modes,
        [
            "coarse_leveling",
            "fine_leveling",
            "gyrocompassing",
            "navigate"
        ],
        "{got:?}"
    );
    // Petted every 0.2 s of the run (from READY=1 to the end of the data), never faster.
    let pets = got.iter().filter(|g| *g == "WATCHDOG=1").count() as f64;
    let most = wall.as_secs_f64() / 0.2 + 1.0;
    assert!(pets <= most, "{pets} pets in {wall:?}");
    assert!(
        pets >= 0.5 * (3.0 / 0.2),
        "{pets} pets in {wall:?}: {got:?}"
    );
    assert_clean(&domain);
}

#[test]
fn the_unit_file_passes_systemd_analyze_verify() {
    let Ok(v) = std::process::Command::new("systemd-analyze")
        .arg("--version")
        .output()
    else {
        eprintln!("skipped: systemd-analyze is not installed on this machine");
        return;
    };
    assert!(v.status.success());
    let unit = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch/systemd/ins.service"),
    )
    .unwrap();
    for key in [
        "Type=notify",
        "WatchdogSec=",
        "KillMode=mixed",
        "RemoveIPC=no",
        "User=ins",
        "LimitRTPRIO=",
        "LimitMEMLOCK=",
        "ExecStart=/usr/local/bin/ins run /etc/ins/",
    ] {
        assert!(unit.lines().any(|l| l.starts_with(key)), "{key} missing");
    }
    // The installed paths replaced by the built binary, which verify checks is executable.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ins.service");
    std::fs::write(&path, unit.replace("/usr/local/bin/ins", INS)).unwrap();
    let out = std::process::Command::new("systemd-analyze")
        .arg("verify")
        .arg(&path)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && err.trim().is_empty(), "{err}");
}

/// Runs `cmd` with its stderr captured in `dir` (bounded by [`LONG`]; killed on timeout);
/// returns the status and the stderr text.
fn run_capturing_stderr(
    mut cmd: std::process::Command,
    dir: &std::path::Path,
) -> (std::process::ExitStatus, String) {
    let path = dir.join("stderr.txt");
    let file = std::fs::File::create(&path).unwrap();
    cmd.stdout(std::process::Stdio::null()).stderr(file);
    let mut child = cmd.spawn().unwrap();
    let deadline = Instant::now() + LONG;
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the run did not end within {LONG:?}");
        }
        // Bounded poll of the exit status.
        std::thread::sleep(Duration::from_millis(10));
    };
    (status, std::fs::read_to_string(&path).unwrap())
}

/// The CPUs this process may run on (`Cpus_allowed_list`, e.g. `0-1` or `0,2`).
fn allowed_cpus_of(pid: u32) -> Vec<usize> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let list = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .unwrap()
        .trim()
        .to_string();
    let mut cpus = Vec::new();
    for part in list.split(',') {
        match part.split_once('-') {
            Some((a, b)) => cpus.extend(a.parse::<usize>().unwrap()..=b.parse().unwrap()),
            None => cpus.push(part.parse().unwrap()),
        }
    }
    cpus
}

fn status_field(pid: u32, field: &str) -> Option<String> {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()?
        .lines()
        .find_map(|l| l.strip_prefix(field))
        .map(|v| v.trim().to_string())
}

#[test]
fn cpu_affinity_and_memory_locking_are_applied_to_the_running_stage() {
    let domain = unique_domain("affinity");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    // The last CPU this test may use: a real restriction whenever there are two or more.
    let cpu = *allowed_cpus_of(std::process::id()).last().unwrap();
    let cpus = format!("stages.navigation.cpus=[{cpu}]");
    let mut p = paced_run(
        &domain,
        out.path(),
        4,
        &["--set", &cpus, "--set", "runtime.mlock=true"],
    );
    let pid = wait_for_stage(&domain, "navigation", Duration::from_secs(30));
    wait_for_navigation(&domain, 1.0, Duration::from_secs(30));
    assert_eq!(
        allowed_cpus_of(pid),
        vec![cpu],
        "affinity of ins-navigation"
    );
    // Locked where the system allows all memory to be locked (unlimited RLIMIT_MEMLOCK or
    // CAP_IPC_LOCK); else the stage runs unlocked after a warning.
    let limit = ins_runtime::memlock::soft_limit(libc::RLIMIT_MEMLOCK);
    let may = ins_runtime::memlock::may_lock_all(
        limit,
        ins_runtime::memlock::has_capability(ins_runtime::memlock::CAP_IPC_LOCK),
    );
    let locked_kb: u64 = status_field(pid, "VmLck:")
        .unwrap()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .unwrap();
    if may.is_ok() {
        assert!(locked_kb > 1000, "VmLck {locked_kb} kB");
    } else {
        assert_eq!(locked_kb, 0);
    }
    // Another stage is not restricted.
    let driver = stage_pid(&domain, "driver").unwrap();
    assert_eq!(allowed_cpus_of(driver), allowed_cpus_of(std::process::id()));
    let (status, _) = p.wait_exit(LONG);
    assert!(status.success(), "{status}");
    assert_clean(&domain);
}

#[test]
fn a_refused_rt_priority_warns_with_the_limit_and_the_solution_is_identical() {
    let privileged = ins_runtime::memlock::has_capability(ins_runtime::memlock::CAP_SYS_NICE);
    let have_setpriv = std::process::Command::new("setpriv")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if privileged && !have_setpriv {
        eprintln!("skipped: this process may use SCHED_FIFO and setpriv is missing to drop that");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, extra: &[&str], refuse: bool| {
        let domain = unique_domain(name);
        let _g = DomainGuard(domain.clone());
        let out = dir.path().join(name);
        let out_s = out.display().to_string();
        let mut args = vec![
            "run",
            "--out",
            &out_s,
            "--initial-attitude",
            "1.5,-2,37",
            "--set",
            "source.duration_s=30",
            "--set",
            "source.rate_hz=100",
        ];
        args.extend_from_slice(extra);
        let plain = ins(&domain, &args);
        let cmd = if refuse {
            // No CAP_SYS_NICE and RLIMIT_RTPRIO 0: SCHED_FIFO is refused, as for a user
            // without a LimitRTPRIO.
            let mut c = std::process::Command::new("prlimit");
            c.arg("--rtprio=0:0").arg("--");
            if privileged {
                c.args([
                    "setpriv",
                    "--inh-caps",
                    "-sys_nice",
                    "--bounding-set",
                    "-sys_nice",
                    "--",
                ]);
            }
            c.arg(plain.get_program()).args(plain.get_args());
            c
        } else {
            plain
        };
        let (status, stderr) = run_capturing_stderr(cmd, dir.path());
        assert!(status.success(), "{name}: {status}: {stderr}");
        assert_clean(&domain);
        (std::fs::read(out.join("solution.csv")).unwrap(), stderr)
    };
    let (plain, _) = run("rt-plain", &[], false);
    let (refused, stderr) = run(
        "rt-refused",
        &["--set", "stages.navigation.rt_priority=80"],
        true,
    );
    let warning = stderr
        .lines()
        .find(|l| l.contains("stages.navigation.rt_priority = 80"))
        .unwrap_or_else(|| panic!("no warning: {stderr}"));
    assert!(warning.starts_with("ins: warning:"), "{warning}");
    assert!(warning.contains("RLIMIT_RTPRIO is 0"), "{warning}");
    assert!(warning.contains("LimitRTPRIO=80"), "{warning}");
    assert_eq!(plain.len(), refused.len());
    assert!(plain == refused, "the solution differs");
    assert_eq!(plain.iter().filter(|b| **b == b'\n').count(), 302);
}

#[test]
fn bad_real_time_values_are_errors_naming_the_key() {
    let launch = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch/default.toml");
    for (set, key, says) in [
        (
            "stages.navigation.rt_priority=0",
            "stages.navigation.rt_priority",
            "outside 1..=99",
        ),
        (
            "stages.driver.rt_priority=100",
            "stages.driver.rt_priority",
            "outside 1..=99",
        ),
        ("stages.driver.cpus=[]", "stages.driver.cpus", "empty"),
        (
            "stages.health.cpus=[0,0]",
            "stages.health.cpus[1]",
            "named twice",
        ),
        (
            "stages.health.cpus=[4096]",
            "stages.health.cpus[0]",
            "outside 0..=1023",
        ),
        (
            "runtime.mlock=\"yes\"",
            "runtime.mlock",
            "expected a boolean",
        ),
    ] {
        let out = std::process::Command::new(INS)
            .arg("check")
            .arg(&launch)
            .args(["--set", set])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{set}: {err}");
        assert!(
            err.contains(&format!("key `{key}`")) && err.contains(says),
            "{set}: {err}"
        );
    }
    let ok = std::process::Command::new(INS)
        .arg("check")
        .arg(&launch)
        .args([
            "--set",
            "stages.driver.cpus=[0]",
            "--set",
            "stages.driver.rt_priority=99",
        ])
        .args(["--set", "runtime.mlock=true"])
        .output()
        .unwrap();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    // The vehicle's example launch file, with its real-time settings, is valid.
    let vehicle =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch/systemd/vehicle.toml");
    let out = std::process::Command::new(INS)
        .arg("check")
        .arg(&vehicle)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `ins doctor --json` with `args` (through `wrap`, a command line run before `ins`, if any):
/// the exit status and the checks by name.
fn doctor(
    wrap: &[&str],
    args: &[&str],
) -> (
    Option<i32>,
    std::collections::BTreeMap<String, serde_json::Value>,
) {
    let mut cmd = match wrap.split_first() {
        Some((first, rest)) => {
            let mut c = std::process::Command::new(first);
            c.args(rest).arg(INS);
            c
        }
        None => std::process::Command::new(INS),
    };
    let out = cmd.arg("doctor").arg("--json").args(args).output().unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}; stderr: {}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    });
    let checks = v["checks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c["name"].as_str().unwrap().to_string(), c.clone()))
        .collect::<std::collections::BTreeMap<_, _>>();
    // Exit status 0 exactly when every check is ok.
    let all_ok = checks.values().all(|c| c["level"] == "ok");
    assert_eq!(v["ok"], all_ok);
    assert_eq!(out.status.code() == Some(0), all_ok, "{v}");
    (out.status.code(), checks)
}

/// A pseudo-terminal: the master (kept open) and the slave's path, a real character device.
fn pty() -> (std::fs::File, std::path::PathBuf) {
    use std::os::fd::FromRawFd;
    // SAFETY: posix_openpt/grantpt/unlockpt/ptsname_r on the descriptor opened here.
    unsafe {
        let fd = libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY);
        assert!(fd >= 0);
        assert_eq!(libc::grantpt(fd), 0);
        assert_eq!(libc::unlockpt(fd), 0);
        let mut buf = [0 as libc::c_char; 128];
        assert_eq!(libc::ptsname_r(fd, buf.as_mut_ptr(), buf.len()), 0);
        let name = std::ffi::CStr::from_ptr(buf.as_ptr())
            .to_string_lossy()
            .into_owned();
        (std::fs::File::from_raw_fd(fd), name.into())
    }
}

#[test]
fn doctor_checks_shm_stale_memory_limits_and_the_serial_device() {
    // /dev/shm: the figures statvfs gives (an independent reading of the same file system).
    let (code, checks) = doctor(&[], &[]);
    assert!(code.is_some());
    let shm = checks["shm_space"]["detail"].as_str().unwrap();
    let c = std::ffi::CString::new("/dev/shm").unwrap();
    // SAFETY: statvfs(3) into a zeroed struct we own.
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    assert_eq!(unsafe { libc::statvfs(c.as_ptr(), &mut s) }, 0);
    let total_mib = (s.f_blocks as u64 * s.f_frsize as u64) >> 20;
    assert!(shm.contains(&format!("/dev/shm: {total_mib} MiB")), "{shm}");
    assert_eq!(checks["serial"]["level"], "ok");

    // The serial device: a pty's slave is a character device this user may use; a missing
    // path and a regular file are failures, with what to do.
    let (_master, slave) = pty();
    let slave_s = slave.display().to_string();
    let (_, checks) = doctor(&[], &["--serial", &slave_s]);
    assert_eq!(checks["serial"]["level"], "ok", "{}", checks["serial"]);
    let (code, checks) = doctor(&[], &["--serial", "/dev/no-such-tty"]);
    assert_eq!(code, Some(1));
    assert_eq!(checks["serial"]["level"], "fail");
    assert!(
        checks["serial"]["fix"]
            .as_str()
            .unwrap()
            .contains("/dev/serial/by-id")
    );
    let file = tempfile::NamedTempFile::new().unwrap();
    let file_s = file.path().display().to_string();
    let (code, checks) = doctor(&[], &["--serial", &file_s]);
    assert_eq!(code, Some(1));
    assert!(
        checks["serial"]["detail"]
            .as_str()
            .unwrap()
            .contains("not a character device")
    );

    // Shared memory of a dead run: a file of the project's naming, unchanged for an hour.
    let name = format!(
        "ins_doctorstale{}_{}_node.x",
        std::process::id(),
        "ab".repeat(20)
    );
    let stale = std::path::Path::new("/dev/shm").join(&name);
    let f = std::fs::File::create(&stale).unwrap();
    f.set_modified(std::time::SystemTime::now() - Duration::from_secs(3600))
        .unwrap();
    let (code, checks) = doctor(&[], &[]);
    let _ = std::fs::remove_file(&stale);
    assert_eq!(code, Some(1));
    let c = &checks["stale_shm"];
    assert_eq!(c["level"], "warn");
    let domain = format!("doctorstale{} (1 files)", std::process::id());
    assert!(c["detail"].as_str().unwrap().contains(&domain), "{c}");
    assert!(c["fix"].as_str().unwrap().contains("ins clean"));
}

#[test]
fn doctor_compares_the_limits_with_what_the_launch_file_needs() {
    let needs = [
        "--set",
        "stages.navigation.rt_priority=80",
        "--set",
        "runtime.mlock=true",
    ];
    let privileged = ins_runtime::memlock::has_capability(ins_runtime::memlock::CAP_SYS_NICE)
        || ins_runtime::memlock::has_capability(ins_runtime::memlock::CAP_IPC_LOCK);
    // Without the capabilities and with low limits, as for an ordinary user.
    let mut wrap = vec!["prlimit", "--rtprio=0:0", "--memlock=65536:65536", "--"];
    if privileged {
        wrap.extend([
            "setpriv",
            "--inh-caps",
            "-sys_nice,-ipc_lock",
            "--bounding-set",
            "-sys_nice,-ipc_lock",
            "--",
        ]);
    }
    let (code, checks) = doctor(&wrap, &needs);
    assert_eq!(code, Some(1));
    let rt = &checks["rtprio"];
    assert_eq!(rt["level"], "warn", "{rt}");
    assert!(
        rt["detail"].as_str().unwrap().contains("RLIMIT_RTPRIO 0"),
        "{rt}"
    );
    assert!(
        rt["fix"].as_str().unwrap().contains("LimitRTPRIO=80"),
        "{rt}"
    );
    let ml = &checks["memlock"];
    assert_eq!(ml["level"], "warn", "{ml}");
    assert!(
        ml["detail"]
            .as_str()
            .unwrap()
            .contains("RLIMIT_MEMLOCK 64 KiB"),
        "{ml}"
    );
    // With the capabilities (where this test has them): ok whatever the limits.
    if privileged {
        let (_, checks) = doctor(&[], &needs);
        assert_eq!(checks["rtprio"]["level"], "ok", "{}", checks["rtprio"]);
        assert_eq!(checks["memlock"]["level"], "ok", "{}", checks["memlock"]);
    }
}
