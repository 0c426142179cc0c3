//! The recorder's queue, bounded in bytes (`[output] record_queue_bytes`, `record_overflow`):
//! held, it loses nothing and the recording replays exactly; dropping, the run says so and
//! exits 3 with a whole solution; a held recorder does not hold up the run's shutdown.

#[path = "common/captured.rs"]
mod captured;
mod common;

use std::time::Duration;

use captured::Captured;
use common::*;
use ins_system_tests::{DomainGuard, unique_domain};

/// The FAST stationary run at full speed, recorded with a queue of one byte (one entry at a
/// time: every entry waits until the writer has taken the one before), then `extra`. Four
/// checkpoints a second of data: as many mode commands, which the supervisor drops for a
/// recorder that does not take them in time.
fn tiny_queue_args(out: &str, rec: &str, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = ["run", "--out", out, "--record", rec]
        .iter()
        .map(|s| s.to_string())
        .collect();
    a.extend(FAST.iter().map(|s| s.to_string()));
    a.extend(["--set".into(), "output.record_queue_bytes=1".into()]);
    a.extend(["--set".into(), "mode_plan.checkpoint_s=0.25".into()]);
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

fn run_captured(domain: &ins_runtime::Domain, args: &[String]) -> (Option<i32>, String) {
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut p = Captured::spawn("ins", ins(domain, &a));
    let (status, stderr) = p.wait(LONG);
    (status.code(), stderr)
}

#[test]
fn a_held_recorder_at_a_one_byte_bound_loses_nothing_and_replays_identically_while_dropping_says_so()
 {
    let dir = tempfile::tempdir().unwrap();
    let (held, dropped) = (dir.path().join("held"), dir.path().join("dropped"));
    let rec_held = dir.path().join("held.mcap");
    let rec_dropped = dir.path().join("dropped.mcap");

    // Held: the receiver waits for the writer, and the driver for the receiver.
    let domain = unique_domain("qhold");
    let _g = DomainGuard(domain.clone());
    let args = tiny_queue_args(
        &held.display().to_string(),
        &rec_held.display().to_string(),
        &[],
    );
    let (code, stderr) = run_captured(&domain, &args);
    assert_eq!(code, Some(0), "{stderr}");
    assert_clean(&domain);
    let s = read_summary(&held);
    let r = &s["recording"];
    assert_eq!(r["overflow"], "hold", "{r}");
    assert_eq!(r["queue_bytes_limit"], 1);
    assert_eq!(r["dropped"], 0, "{r}");
    assert_eq!(r["missed"], 0, "{r}");
    assert_eq!(r["messages"]["ins/v1/imu/raw"], 7500);
    // Never more than one entry queued (the largest, a navigation row, is under 1 KiB).
    let max = r["queue_bytes_max"].as_u64().unwrap();
    assert!(max > 1 && max < 1024, "queue_bytes_max {max}");
    let again = dir.path().join("again");
    run_ok(
        &domain,
        &[
            "replay",
            &rec_held.display().to_string(),
            "--out",
            &again.display().to_string(),
        ],
    );
    assert_clean(&domain);
    let solution = std::fs::read(held.join("solution.csv")).unwrap();
    assert!(
        solution == std::fs::read(again.join("solution.csv")).unwrap(),
        "the replay of the held recording differs (kept in {})",
        dir.keep().display()
    );

    // Dropping at the same bound: the receiver copies a batch of samples far faster than the
    // writer compresses them, so most entries find the queue occupied.
    let domain = unique_domain("qdrop");
    let _g = DomainGuard(domain.clone());
    let args = tiny_queue_args(
        &dropped.display().to_string(),
        &rec_dropped.display().to_string(),
        &["--set", "output.record_overflow=\"drop\""],
    );
    let (code, stderr) = run_captured(&domain, &args);
    assert_eq!(code, Some(3), "{stderr}");
    assert!(
        stderr.contains(&rec_dropped.display().to_string())
            && stderr.contains("dropped")
            && stderr.contains("cannot replay this run exactly"),
        "{stderr}"
    );
    assert_clean(&domain);
    let s = read_summary(&dropped);
    let r = &s["recording"];
    assert_eq!(r["overflow"], "drop");
    let n = r["dropped"].as_u64().unwrap();
    assert!(n > 0, "nothing dropped at a one-byte bound: {r}");
    let by_topic: u64 = r["dropped_by_topic"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(by_topic, n);
    let raw_dropped = r["dropped_by_topic"]["ins/v1/imu/raw"]
        .as_u64()
        .unwrap_or(0);
    assert_eq!(
        r["messages"]["ins/v1/imu/raw"].as_u64().unwrap() + raw_dropped,
        7500
    );
    // The solution itself is whole: the same as the held run's.
    assert_eq!(s["samples"]["lost"], 0);
    assert!(std::fs::read(dropped.join("solution.csv")).unwrap() == solution);
}

#[test]
fn a_held_recorder_does_not_hold_up_the_shutdown_of_an_interrupted_run() {
    let domain = unique_domain("qterm");
    let _g = DomainGuard(domain.clone());
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("run.mcap");
    let out = dir.path().join("out");
    let (out_s, rec_s) = (out.display().to_string(), rec.display().to_string());
    // An hour at full speed, far longer than the test waits.
    let args = [
        "run",
        "--out",
        &out_s,
        "--record",
        &rec_s,
        "--initial-attitude",
        "1.5,-2,37",
        "--set",
        "source.duration_s=3600",
        "--set",
        "output.record_queue_bytes=1",
    ];
    let mut p = Captured::spawn("ins", ins(&domain, &args));
    wait_for_navigation(&domain, 5.0, Duration::from_secs(60));
    // SAFETY: kill(2) on the supervisor this test started.
    unsafe {
        libc::kill(p.pid() as i32, libc::SIGTERM);
    }
    let (status, stderr) = p.wait(Duration::from_secs(60));
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("interrupted"), "{stderr}");
    assert_clean(&domain);
    // The recording was finished: it has its summary.
    let bytes = std::fs::read(&rec).unwrap();
    assert!(
        mcap::Summary::read(&bytes).is_ok_and(|s| s.is_some()),
        "the interrupted recording was not finished"
    );
    let s = read_summary(&out);
    assert_eq!(s["recording"]["dropped"], 0, "{}", s["recording"]);
}

#[test]
fn the_queue_keys_are_checked_by_name() {
    let launch = concat!(env!("CARGO_MANIFEST_DIR"), "/../../launch/default.toml");
    for (set, key) in [
        ("output.record_queue_bytes=0", "output.record_queue_bytes"),
        ("output.record_queue_bytes=-5", "output.record_queue_bytes"),
        (
            "output.record_overflow=\"sometimes\"",
            "output.record_overflow",
        ),
    ] {
        let _ = bin_dir();
        let o = std::process::Command::new(INS)
            .args(["check", launch, "--set", set])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{set}: {stderr}");
        assert!(stderr.contains(key), "{set}: {stderr}");
    }
    let o = std::process::Command::new(INS)
        .args([
            "check",
            launch,
            "--set",
            "output.record_queue_bytes=1048576",
            "--set",
            "output.record_overflow=\"drop\"",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}
