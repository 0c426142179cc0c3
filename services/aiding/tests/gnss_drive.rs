//! The shared car drive (`shared/data/gnss-drive`, a consumer MEMS IMU and u-blox RTK) through
//! the whole aided run of `ins_aiding::drive`, with the README's outage test: 11 outages of
//! 15 s from 40 s after the first fix, every 45 s, evaluated causally at the withheld fixes.
//!
//! Targets: mean of the per-outage maximum horizontal error ≤ 3 m, worst ≤ 6 m, the aided
//! horizontal error ≤ 0.05 m RMS (the public filter of the README: 4.8 m, 10.3 m, 0.05 m).
//!
//! Run in release: `cargo test --release -p ins-aiding --test gnss_drive`.

mod common;

use std::sync::OnceLock;

use common::drive_data::Drive;
use ins_aiding::MeasurementKind;
use ins_aiding::drive::score::{Summary, summarize};
use ins_aiding::drive::{DriveConfig, DriveRun, enu_difference};

fn drive() -> &'static Drive {
    static D: OnceLock<Drive> = OnceLock::new();
    D.get_or_init(Drive::load)
}

/// The tuned configuration with the outage test, run once per test binary.
fn tuned() -> &'static (DriveRun, Summary, f64) {
    static R: OnceLock<(DriveRun, Summary, f64)> = OnceLock::new();
    R.get_or_init(|| {
        let d = drive();
        let config = DriveConfig::consumer_car_outage_test(d.span_s());
        let outages = config.outages.clone();
        let (run, wall) = d.run(config);
        let s = summarize(run.fix_errors(), &outages, 1.0);
        (run, s, wall.as_secs_f64())
    })
}

#[test]
fn outage_test_meets_the_targets() {
    let (run, s, wall) = tuned();
    for o in &s.outages {
        eprintln!(
            "outage {:>2} at {:>5.1} s: {} fixes, max {:.2} m at {:.2} s, end {:.2} m",
            o.index + 1,
            o.start_s,
            o.fixes,
            o.max_error,
            o.at_s,
            o.end_error
        );
    }
    eprintln!(
        "mean of the maxima {:.2} m, worst {:.2} m; aided RMS over {} fixes: prediction {:.3} m, stage output {:.3} m, after the update {:.3} m; run {:.3} s, aiding {:.3} s",
        s.mean_max,
        s.worst,
        s.aided_fixes,
        s.aided_rms_prior,
        s.aided_rms_stage,
        s.aided_rms_posterior,
        wall,
        run.aiding_time().as_secs_f64()
    );
    assert_eq!(s.outages.len(), 11);
    assert!(s.outages.iter().all(|o| o.fixes == 60), "15 s at 4 Hz each");
    assert!(
        s.mean_max <= 3.0,
        "mean of the per-outage maxima {}",
        s.mean_max
    );
    assert!(s.worst <= 6.0, "worst outage {}", s.worst);
    assert!(s.aided_rms_prior <= 0.05, "aided RMS {}", s.aided_rms_prior);
    // The stages' own output lags the filter by D = 64 samples (a prediction over 0.9 s).
    assert!(s.aided_rms_stage <= 0.06, "stage RMS {}", s.aided_rms_stage);
    assert!(s.aided_rms_posterior <= 0.02, "{}", s.aided_rms_posterior);
    assert!(s.aided_fixes > 1300, "{}", s.aided_fixes);
}

#[test]
fn heading_is_aligned_from_motion_before_the_first_outage() {
    let (run, _, _) = tuned();
    let start = run.start().expect("aligned");
    let first = run.first_fix_ns().expect("fixes");
    let t = (start.fix_t_ns - first) as f64 * 1e-9;
    let heading = ins_navmath::Euler::from_quat(&start.q_bn)
        .heading
        .to_degrees();
    eprintln!(
        "heading from the course at {t:.2} s (speed {:.2} m/s): {heading:.2}°, σ {:.2}°; leveling over {:.1} s: roll {:.3}°, pitch {:.3}°; gyro bias {:?} rad/s; vertical accelerometer bias {:.4} m/s²",
        start.fix_speed,
        start.sigma.heading.to_degrees(),
        start.leveling.rest_s,
        start.leveling.roll.to_degrees(),
        start.leveling.pitch.to_degrees(),
        start.compensation.gyro_bias,
        start.compensation.accel_bias.norm()
    );
    // The car starts at 37.75 s, reaches 1.16 m/s at 39.75 s; the first outage is at 40 s.
    assert!((37.75..40.0).contains(&t), "{t}");
    assert!(start.fix_speed > 0.4 && start.fix_speed < 1.2);
    // σ_v / speed with σ_v ≈ 0.06 m/s, and the 1° floor.
    let want = (0.06 / start.fix_speed).to_degrees().hypot(1.0);
    assert!(
        (start.sigma.heading.to_degrees() - want).abs() < 1.5,
        "{want}"
    );
    assert!(start.leveling.rest_s > 10.0);
    // |f̄| = 9.93 m/s² against 9.796: 0.13 m/s² along the vertical.
    let b = start.compensation.accel_bias.norm();
    assert!((b - 0.13).abs() < 0.02, "{b}");
    // The heading at the start is the course the fixes take after it: one second later (the
    // car drives straight), the course of the fix against the solution's heading.
    let d = drive();
    let later = d
        .gnss
        .iter()
        .find(|f| f.t_ns >= start.fix_t_ns + 1_500_000_000)
        .expect("fix");
    let v = later.velocity.expect("velocity");
    let course = v.v_enu[0].atan2(v.v_enu[1]).to_degrees();
    let diff = ins_navmath::rotation::wrap_pi((course - heading).to_radians()).to_degrees();
    eprintln!("course 1.5 s later {course:.2}°: {diff:+.2}° from the start heading");
    assert!(diff.abs() < 3.0 * start.sigma.heading.to_degrees());
}

#[test]
fn outage_errors_end_within_the_filters_three_sigma() {
    let (run, _, _) = tuned();
    let errors = run.fix_errors();
    for o in 0..11 {
        let last = errors
            .iter()
            .rev()
            .find(|e| e.outage == Some(o))
            .expect("scored");
        eprintln!(
            "outage {:>2}: error {:.2} m, σ_h {:.2} m ({:.2} σ)",
            o + 1,
            last.posterior,
            last.sigma_h,
            last.posterior / last.sigma_h
        );
        assert!(last.posterior <= 3.0 * last.sigma_h, "outage {}", o + 1);
    }
    let c = run.aiding().expect("navigating").filter().counters();
    let p = c.get(MeasurementKind::GnssPosition);
    let nis = p.nis_sum / p.used as f64;
    eprintln!(
        "positions: used {}, gated {}, mean NIS {nis:.2}; resets {}",
        p.used,
        p.rejected_gate,
        run.aiding().expect("navigating").resets()
    );
    // Consistent or a little conservative (the receiver's 1 cm is pessimistic), never
    // over-confident; the gate lets nearly everything in and the filter never has to be reset.
    assert!((0.7..3.6).contains(&nis), "{nis}");
    assert!(p.rejected_gate < 20, "{}", p.rejected_gate);
    assert_eq!(run.aiding().expect("navigating").resets(), 0);
}

#[test]
fn gnss_velocities_are_the_backward_difference_of_the_positions() {
    // Why `gnss_velocity_delay_s` is half the epoch: the reported velocity is the difference
    // of the last two positions over their interval, not the velocity at the fix.
    let d = drive();
    let ell = ins_navmath::Ellipsoid::WGS84;
    let (mut back, mut central, mut n) = (0.0, 0.0, 0);
    for w in d.gnss.windows(3) {
        let (a, b, c) = (&w[0], &w[1], &w[2]);
        let Some(v) = b.velocity else { continue };
        let dt = |x: i64, y: i64| (y - x) as f64 * 1e-9;
        let diff = |p: &ins_aiding::drive::GnssEpoch, q: &ins_aiding::drive::GnssEpoch| {
            enu_difference(&ell, (p.lat, p.lon, p.h), (q.lat, q.lon, q.h))
        };
        let vb = diff(a, b) / dt(a.t_ns, b.t_ns);
        let vc = diff(a, c) / dt(a.t_ns, c.t_ns);
        let vr = nalgebra::Vector3::from(v.v_enu);
        back += (vr - vb).xy().norm_squared();
        central += (vr - vc).xy().norm_squared();
        n += 1;
    }
    let (back, central) = ((back / n as f64).sqrt(), (central / n as f64).sqrt());
    eprintln!(
        "reported velocity against the backward difference {back:.4} m/s RMS, against the central {central:.4} m/s RMS"
    );
    assert!(back < 0.5 * central, "{back} {central}");
}

#[test]
fn the_imu_clock_drifts_against_gps_and_can_be_tracked() {
    // Off in the tuned configuration (its module docs say why); on, it follows the drift.
    let d = drive();
    let mut config = DriveConfig::consumer_car_outage_test(d.span_s());
    config.clock.enabled = true;
    let outages = config.outages.clone();
    let (run, _) = d.run(config);
    let clock = run.aiding().expect("navigating").clock();
    let s = summarize(run.fix_errors(), &outages, 1.0);
    eprintln!(
        "IMU clock offset at the end {:.1} ms after {} estimates; tracked: mean {:.2} m, worst {:.2} m, aided RMS {:.3} m",
        clock.offset() * 1e3,
        clock.estimates(),
        s.mean_max,
        s.worst,
        s.aided_rms_prior
    );
    // 0 for the first 200 s, about 0.1 s from 400 s on (yaw rate against the course rate).
    assert!(clock.estimates() > 50);
    assert!((0.03..0.15).contains(&clock.offset()), "{}", clock.offset());
    assert!(s.mean_max <= 3.0 && s.aided_rms_prior <= 0.05);
}

#[test]
fn the_run_is_deterministic_and_cheap() {
    let d = drive();
    let config = DriveConfig::consumer_car_outage_test(d.span_s());
    let (a, wall) = d.run(config.clone());
    let (b, _) = d.run(config);
    let words = |r: &DriveRun| -> Vec<u64> {
        r.fix_errors()
            .iter()
            .flat_map(|e| [e.stage.to_bits(), e.prior.to_bits(), e.posterior.to_bits()])
            .collect()
    };
    assert_eq!(words(&a), words(&b));
    let per_sample = a.aiding_time().as_secs_f64() * 1e6 / d.imu.len() as f64;
    eprintln!(
        "whole drive {:.3} s ({:.2} µs per sample), aiding stage {per_sample:.2} µs per sample",
        wall.as_secs_f64(),
        wall.as_secs_f64() * 1e6 / d.imu.len() as f64
    );
    // The budget is 5 µs of filter work per sample (about 2 µs on an idle core); this guards
    // against a return of the dense path (35 µs) with room for a loaded, shared machine.
    assert!(per_sample < 25.0, "{per_sample} µs per sample");
}

/// The aiding stage's whole state (what its checkpoint carries) stays well inside one
/// checkpoint payload over the whole drive: every buffer in it is bounded.
#[test]
fn the_aiding_state_fits_a_checkpoint_over_the_whole_drive() {
    let d = drive();
    let mut run = DriveRun::new(DriveConfig::consumer_car()).expect("config");
    let mut feed = ins_aiding::drive::GnssFeed::new(&d.gnss);
    let bincode_config = bincode::config::standard();
    let mut largest = 0usize;
    for (i, s) in d.imu.iter().enumerate() {
        let fixes = feed.up_to(s.t_ns);
        run.step(s, fixes).expect("step");
        if let Some(stage) = run.aiding().filter(|_| i % 500 == 0) {
            let bytes = bincode::serde::encode_to_vec(stage, bincode_config).expect("encode");
            largest = largest.max(bytes.len());
        }
    }
    eprintln!("largest aiding state {largest} B");
    assert!(largest > 0);
    assert!(
        largest + 4096 < ins_messages::CHECKPOINT_BYTES,
        "the aiding state takes {largest} B of a {} B checkpoint",
        ins_messages::CHECKPOINT_BYTES
    );
}
