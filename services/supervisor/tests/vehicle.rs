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
    assert!(pets >= 0.5 * (3.0 / 0.2), "{pets} pets in {wall:?}: {got:?}");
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
