//! Aided navigation on the simulator (issue "Aided navigation"): the road drive with simulated
//! GNSS fixes (`--gnss sim`: the truth's antenna with seeded noise, σ 1 m and 0.05 m/s) at
//! 1 Hz and 10 Hz, through the whole system. The filter is consistent when the position error
//! against the simulator's truth (`truth.csv`) is inside its own 3σ (the solution's σ columns)
//! at least 99 % of the time; a 60 s outage of a tactical unit stays inside it too.

mod common;

use std::path::Path;

use common::*;
use ins_system_tests::{DomainGuard, unique_domain};

/// The road drive at 100 Hz with the short alignment of the other system tests, aided by the
/// simulated receiver of `receiver` (a TOML inline table).
fn aided_road(out: &Path, grade: &str, receiver: &str, outages: Option<&str>) {
    let domain = unique_domain(&format!("simgnss{grade}"));
    let _g = DomainGuard(domain.clone());
    let out_s = out.display().to_string();
    let grade_arg = format!("source.grade=\"{grade}\"");
    let receiver_arg = format!("aiding.gnss_sim={receiver}");
    let mut args = vec![
        "run",
        "--out",
        &out_s,
        "--gnss",
        "sim",
        "--set",
        "source.scenario=\"road\"",
        "--set",
        "source.duration_s=220",
        "--set",
        &grade_arg,
        "--set",
        &receiver_arg,
    ];
    args.extend(FAST.iter().skip(2));
    if let Some(o) = outages {
        args.extend(["--gnss-outages", o]);
    }
    run_ok(&domain, &args);
    assert_clean(&domain);
}

/// Share of the navigated rows whose East, North and Up errors are all inside 3σ, and the
/// largest horizontal error [m].
fn inside_three_sigma(out: &Path) -> (f64, f64) {
    let truth: std::collections::HashMap<String, Vec<String>> = read_csv(&out.join("truth.csv"))
        .into_iter()
        .map(|r| (r[0].clone(), r))
        .collect();
    let (mut n, mut inside, mut worst) = (0usize, 0usize, 0.0f64);
    for r in read_csv(&out.join("solution.csv")) {
        let Some(t) = truth.get(&r[0]).filter(|_| r[10] == "navigate") else {
            continue;
        };
        let f = |v: &[String], i: usize| v[i].parse::<f64>().unwrap();
        let lat = f(t, 1).to_radians();
        let (r_m, r_n) = ins_navmath::Ellipsoid::WGS84.radii(lat);
        let h = f(t, 3);
        let de = (f(&r, 2) - f(t, 2)).to_radians() * (r_n + h) * lat.cos();
        let dn = (f(&r, 1) - f(t, 1)).to_radians() * (r_m + h);
        let du = f(&r, 3) - h;
        let sigma = [f(&r, 11), f(&r, 12), f(&r, 13)];
        if sigma.iter().all(|s| *s == 0.0) {
            // The first rows of a gyrocompassed start (at the known site: no error either),
            // before the first correction.
            assert!(de.hypot(dn) < 0.01, "{r:?}");
            continue;
        }
        n += 1;
        if [de, dn, du]
            .iter()
            .zip(sigma)
            .all(|(e, s)| e.abs() <= 3.0 * s)
        {
            inside += 1;
        }
        worst = worst.max(de.hypot(dn));
    }
    assert!(n > 1000, "{n} navigated rows");
    (inside as f64 / n as f64, worst)
}

#[test]
fn the_simulated_road_is_inside_the_filters_three_sigma_at_1_and_10_hz() {
    for (grade, rate) in [
        ("navigation", 1),
        ("navigation", 10),
        ("tactical", 1),
        ("tactical", 10),
    ] {
        let dir = tempfile::tempdir().unwrap();
        aided_road(dir.path(), grade, &format!("{{rate_hz={rate}}}"), None);
        let (share, worst) = inside_three_sigma(dir.path());
        eprintln!(
            "{grade} at {rate} Hz: {:.2} % inside 3σ, worst {worst:.2} m",
            share * 100.0
        );
        assert!(share >= 0.99, "{grade} at {rate} Hz: {share}");
        // σ 1 m fixes: the solution stays within a few metres of the truth.
        assert!(worst < 3.0, "{grade} at {rate} Hz: {worst} m");
        let summary = read_summary(dir.path());
        let used = summary["aiding"]["updates"]["GnssPosition"]["used"]
            .as_u64()
            .unwrap();
        assert!(
            used as f64 >= 0.9 * 150.0 * rate as f64,
            "{used} fixes used"
        );
    }
}

#[test]
fn a_60_s_outage_of_a_tactical_unit_stays_inside_its_covariance() {
    // Fixes from 1 s; the outage covers 110–170 s, the acceleration, the turn and the climb.
    let dir = tempfile::tempdir().unwrap();
    aided_road(dir.path(), "tactical", "{rate_hz=1}", Some("109:60"));
    let (share, worst) = inside_three_sigma(dir.path());
    eprintln!(
        "tactical, 60 s outage: {:.2} % inside 3σ, worst {worst:.2} m",
        share * 100.0
    );
    assert!(share >= 0.99, "{share}");
    let summary = read_summary(dir.path());
    let longest = summary["aiding"]["longest_outage_s"].as_f64().unwrap();
    assert!(
        (60.0..62.0).contains(&longest),
        "longest outage {longest} s"
    );
}
