//! Aided navigation through the whole system (issue "Aided navigation"): the real car drive of
//! `shared/data/gnss-drive` (consumer MEMS, RTK fixes) run as `launch/gnss-drive.toml` has it,
//! scored against its own RTK fixes, which are the reference: while aided, and over the
//! outage schedule of its README (15 s outages from 40 s after the first fix, every 45 s, until
//! 30 s before the end), evaluated causally (the solution as it was computed, nothing smoothed
//! back). And the run is the same bytes at full speed, paced, in the in-process composition
//! and with the aiding stage killed on the way.

mod common;

use std::path::{Path, PathBuf};

use common::*;
use ins_system_tests::{DomainGuard, Proc, unique_domain};

fn drive_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/gnss-drive")
}

fn launch_file() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../launch/gnss-drive.toml")
        .display()
        .to_string()
}

/// The README's outage schedule, seconds from the first fix.
fn outages() -> Vec<(f64, f64)> {
    (0..11).map(|k| (40.0 + 45.0 * k as f64, 15.0)).collect()
}

fn outage_arg() -> String {
    outages()
        .iter()
        .map(|(s, l)| format!("{s}:{l}"))
        .collect::<Vec<_>>()
        .join(",")
}

/// A navigated row: time [s], latitude, longitude [rad], heading [rad].
struct Row {
    t: f64,
    lat: f64,
    lon: f64,
    heading: f64,
}

fn navigated_rows(path: &Path) -> Vec<Row> {
    read_csv(path)
        .into_iter()
        .filter(|r| r[10] == "navigate")
        .map(|r| Row {
            t: r[0].parse().unwrap(),
            lat: r[1].parse::<f64>().unwrap().to_radians(),
            lon: r[2].parse::<f64>().unwrap().to_radians(),
            heading: r[9].parse::<f64>().unwrap().to_radians(),
        })
        .collect()
}

/// Horizontal distance [m] between the antenna of the solution (the IMU's position plus the
/// lever arm turned by the heading), interpolated to the fix's time, and the fix.
fn horizontal_error(rows: &[Row], fix: &ins_gnss::GnssFix, lever_rfu: [f64; 2]) -> Option<f64> {
    let t = fix.t_gps_s();
    let i = rows.partition_point(|r| r.t < t);
    if i == 0 || i >= rows.len() {
        return None;
    }
    let (a, b) = (&rows[i - 1], &rows[i]);
    let w = (t - a.t) / (b.t - a.t);
    let lat = a.lat + w * (b.lat - a.lat);
    let lon = a.lon + w * (b.lon - a.lon);
    let psi = a.heading;
    // Body right, forward to East, North with the heading ψ (clockwise from North).
    let (r, f) = (lever_rfu[0], lever_rfu[1]);
    let de_lever = r * psi.cos() + f * psi.sin();
    let dn_lever = -r * psi.sin() + f * psi.cos();
    let (r_m, r_n) = ins_navmath::Ellipsoid::WGS84.radii(fix.latitude_rad);
    let dn = (lat - fix.latitude_rad) * (r_m + fix.height_m) + dn_lever;
    let de = (lon - fix.longitude_rad) * (r_n + fix.height_m) * fix.latitude_rad.cos() + de_lever;
    Some(dn.hypot(de))
}

struct Score {
    aided_rms: f64,
    aided_n: usize,
    per_outage: Vec<f64>,
}

/// Scores `solution` against every fix: the outages' maxima, and the RMS of the fixes used
/// at least 1 s after the navigation started and after each outage (the correction of a fix
/// reaches the solution `lag` = 16 samples, 0.16 s, later).
fn score(solution: &Path, outages: &[(f64, f64)]) -> Score {
    let rows = navigated_rows(solution);
    let fixes: Vec<ins_gnss::GnssFix> = ins_gnss::PosReader::open(
        drive_dir().join("gnss.pos"),
        ins_gnss::GnssConfig::default(),
    )
    .unwrap()
    .map(|f| f.unwrap())
    .collect();
    let first = fixes[0].t_gps_s();
    let nav_start = rows[0].t;
    let lever = [-0.05, 0.0];
    let mut per = vec![0.0f64; outages.len()];
    let (mut sum, mut n) = (0.0, 0usize);
    for fix in &fixes {
        let Some(e) = horizontal_error(&rows, fix, lever) else {
            continue;
        };
        let since = fix.t_gps_s() - first;
        match outages
            .iter()
            .position(|(s, l)| since >= *s && since < s + l)
        {
            Some(k) => per[k] = per[k].max(e),
            None => {
                let settled = fix.t_gps_s() >= nav_start + 1.0
                    && outages
                        .iter()
                        .all(|(s, l)| !(since >= s + l && since < s + l + 1.0));
                if settled {
                    sum += e * e;
                    n += 1;
                }
            }
        }
    }
    Score {
        aided_rms: (sum / n as f64).sqrt(),
        aided_n: n,
        per_outage: per,
    }
}

fn run_drive(domain: &ins_runtime::Domain, out: &Path, extra: &[&str]) -> Vec<String> {
    let out_s = out.display().to_string();
    let launch = launch_file();
    let mut args = vec!["run", launch.as_str(), "--out", &out_s];
    args.extend_from_slice(extra);
    run_ok(domain, &args)
}

#[test]
fn the_real_drive_is_within_its_targets_aided_and_over_the_outages() {
    let domain = unique_domain("drive");
    let _g = DomainGuard(domain.clone());
    let dir = tempfile::tempdir().unwrap();
    let aided = dir.path().join("aided");
    run_drive(&domain, &aided, &[]);
    let s = score(&aided.join("solution.csv"), &[]);
    eprintln!("aided: {} fixes, RMS {:.4} m", s.aided_n, s.aided_rms);
    assert!(s.aided_n > 2000, "{} fixes scored", s.aided_n);
    assert!(s.aided_rms <= 0.05, "aided RMS {:.4} m", s.aided_rms);
    let summary = read_summary(&aided);
    assert!(
        summary["aiding"]["updates"]["GnssPosition"]["used"]
            .as_u64()
            .unwrap()
            > 2000
    );
    assert_clean(&domain);

    let with = dir.path().join("outages");
    let arg = outage_arg();
    run_drive(&domain, &with, &["--gnss-outages", &arg]);
    let s = score(&with.join("solution.csv"), &outages());
    let mean = s.per_outage.iter().sum::<f64>() / s.per_outage.len() as f64;
    let worst = s.per_outage.iter().cloned().fold(0.0, f64::max);
    eprintln!(
        "outages: {:?}, mean {mean:.2} m, worst {worst:.2} m",
        s.per_outage
            .iter()
            .map(|e| (e * 100.0).round() / 100.0)
            .collect::<Vec<_>>()
    );
    assert!(mean <= 3.0, "mean of the per-outage maxima {mean:.2} m");
    assert!(worst <= 6.0, "worst outage {worst:.2} m");
    let summary = read_summary(&with);
    // The longest time without GNSS is an outage's 15 s (plus the fix interval).
    let longest = summary["aiding"]["longest_outage_s"].as_f64().unwrap();
    assert!(
        (15.0..16.0).contains(&longest),
        "longest outage {longest} s"
    );
    assert_clean(&domain);
}

#[test]
fn an_aided_run_gives_the_same_bytes_in_process_paced_and_with_the_aiding_stage_killed() {
    let dir = tempfile::tempdir().unwrap();
    let arg = outage_arg();
    let reference = dir.path().join("reference");
    {
        let domain = unique_domain("driveref");
        let _g = DomainGuard(domain.clone());
        run_drive(&domain, &reference, &["--gnss-outages", &arg]);
        assert_clean(&domain);
    }
    let want = std::fs::read(reference.join("solution.csv")).unwrap();
    // In one process.
    let inproc = dir.path().join("inproc");
    {
        let domain = unique_domain("driveinp");
        let _g = DomainGuard(domain.clone());
        run_drive(&domain, &inproc, &["--gnss-outages", &arg, "--in-process"]);
    }
    assert!(
        std::fs::read(inproc.join("solution.csv")).unwrap() == want,
        "the in-process composition differs (kept in {})",
        dir.path().display()
    );
    // Paced at 20× real time, with the aiding stage killed while navigating, and attitude.
    let killed = dir.path().join("killed");
    let domain = unique_domain("drivekill");
    let _g = DomainGuard(domain.clone());
    let out_s = killed.display().to_string();
    let launch = launch_file();
    let p = Proc::spawn(
        "ins",
        ins(
            &domain,
            &[
                "run",
                &launch,
                "--out",
                &out_s,
                "--gnss-outages",
                &arg,
                "--set",
                "source.speed=20",
            ],
        ),
    );
    // Sample times are GPS seconds: the drive starts at 1436038461.7 s.
    let t0 = 1_436_038_461.7;
    signal_at(&domain, "aiding", t0 + 120.0, libc::SIGKILL, LONG);
    signal_at(&domain, "attitude", t0 + 200.0, libc::SIGKILL, LONG);
    let mut p = p;
    let (status, lines) = p.wait_exit(LONG);
    assert!(status.success(), "ins failed ({status}): {lines:?}");
    let summary = read_summary(&killed);
    assert_eq!(summary["samples"]["lost"], 0, "{summary}");
    assert!(summary["stages"]["aiding"]["restarts"].as_u64().unwrap() >= 1);
    assert!(
        std::fs::read(killed.join("solution.csv")).unwrap() == want,
        "the killed run differs (kept in {})",
        dir.path().display()
    );
    assert_clean(&domain);
}

#[test]
fn an_aided_recording_replays_to_the_same_bytes_and_simulated_gnss_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (first, again) = (dir.path().join("first"), dir.path().join("again"));
    let mcap = dir.path().join("drive.mcap");
    let mcap_s = mcap.display().to_string();
    {
        let domain = unique_domain("driverec");
        let _g = DomainGuard(domain.clone());
        run_drive(&domain, &first, &["--record", &mcap_s]);
        assert_clean(&domain);
    }
    let domain = unique_domain("driverep");
    let _g = DomainGuard(domain.clone());
    let again_s = again.display().to_string();
    run_ok(&domain, &["replay", &mcap_s, "--out", &again_s]);
    assert!(
        std::fs::read(first.join("solution.csv")).unwrap()
            == std::fs::read(again.join("solution.csv")).unwrap(),
        "the replay differs (kept in {})",
        dir.path().display()
    );
    assert_clean(&domain);

    // A run with simulated GNSS: its recording is refused by name.
    let sim_mcap = dir.path().join("sim.mcap");
    let sim_s = sim_mcap.display().to_string();
    let sim_out = dir.path().join("sim").display().to_string();
    let domain = unique_domain("simrec");
    let _g2 = DomainGuard(domain.clone());
    let mut args = vec![
        "run", "--out", &sim_out, "--record", &sim_s, "--gnss", "sim",
    ];
    args.extend(FAST);
    run_ok(&domain, &args);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_ins"))
        .args(["replay", &sim_s])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("simulated GNSS"), "{err}");
    assert_clean(&domain);
}
