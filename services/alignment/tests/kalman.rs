//! The Kalman-filter aligner against the same physics limits as the loop aligner: constant
//! biases on a grid of sites and attitudes, the driver's full sensor models, the real
//! laser-gyro recording, the phase protocol and motion detection.

mod common;

use common::{
    DEG_PER_H, UG, assert_drive_off_reported_and_kept, bias_limits, limits, print_phase_ends,
    read_lasergyro, simulate, stationary, tilt_error,
};
use ins_alignment::{
    ALIGNER_NAMES, AlignmentConfig, AlignmentOutcome, HeadingLimitation, KalmanAligner, Phase,
    PhaseError, Site, aligner_by_name, run_default_alignment_with,
};
use ins_driver::ImuRecord;
use ins_driver::sensor::Grade;
use ins_navmath::earth::EARTH_RATE;
use ins_navmath::rotation::{Euler, wrap_pi};
use nalgebra::Vector3;

fn align<I: IntoIterator<Item = ImuRecord>>(
    samples: I,
    site: Site,
    cfg: AlignmentConfig,
) -> AlignmentOutcome {
    let mut a = KalmanAligner::new(site, cfg);
    run_default_alignment_with(&mut a, samples).unwrap()
}

#[test]
fn constant_bias_grid_meets_the_limits() {
    let dt = 0.05;
    let gyro_b = Vector3::new(0.01, -0.008, 0.01) * DEG_PER_H;
    let accel_b = Vector3::new(50.0, -40.0, 50.0) * UG;
    let cases = [
        (-75.0, 0.0, 10.0, -10.0),
        (-75.0, 181.0, -10.0, 10.0),
        (-40.0, 93.0, 0.0, 0.0),
        (-40.0, 270.0, 10.0, -10.0),
        (0.0, 0.0, -10.0, 10.0),
        (0.0, 359.0, 0.0, 0.0),
        (30.0, 181.0, 10.0, -10.0),
        (30.0, 270.0, -10.0, 10.0),
        (55.0, 93.0, 10.0, -10.0),
        (55.0, 359.0, 0.0, 0.0),
        (75.0, 270.0, 0.0, 0.0),
        (75.0, 93.0, -10.0, 10.0),
    ];
    let (mut worst_tilt, mut worst_head): (f64, f64) = (0.0, 0.0);
    for (lat, heading, roll, pitch) in cases {
        let site = Site::from_degrees(lat, 10.0, 100.0);
        let truth = Euler::from_degrees(roll, pitch, heading);
        let data = stationary(&site, &truth, gyro_b, accel_b, 600.0, dt, None);
        let out = align(data, site, AlignmentConfig::default());
        assert!(out.motion_at.is_none(), "lat {lat} hdg {heading}: motion");
        assert_eq!(out.last.phase, Phase::Gyrocompassing);
        let est = out.last.euler;
        // Physics limits: biases projected on the navigation frame (as the loop's grid test).
        let (tilt_limit, head_limit) = bias_limits(&site, &truth, &gyro_b, &accel_b);
        let tilt = tilt_error(&est, &truth);
        let head = wrap_pi(est.heading - truth.heading).abs();
        worst_tilt = worst_tilt.max(tilt / tilt_limit);
        worst_head = worst_head.max(head / head_limit);
        println!(
            "lat {lat:6.1} hdg {heading:5.1} r {roll:5.1} p {pitch:5.1}: tilt {:.2}\" (limit {:.2}\", 1σ {:.2}\"), heading {:.4}° (limit {:.4}°, 1σ {:.4}°)",
            tilt.to_degrees() * 3600.0,
            tilt_limit.to_degrees() * 3600.0,
            out.last.sigma[0].hypot(out.last.sigma[1]).to_degrees() * 3600.0,
            head.to_degrees(),
            head_limit.to_degrees(),
            out.last.sigma[2].to_degrees()
        );
    }
    println!("worst tilt/limit {worst_tilt:.3}, worst heading/limit {worst_head:.3}");
    assert!(worst_tilt <= 1.0, "tilt beyond limit: {worst_tilt}");
    assert!(worst_head <= 1.0, "heading beyond limit: {worst_head}");
}

#[test]
fn navigation_grade_with_noise_meets_the_limits_within_3_sigma() {
    let cfg = AlignmentConfig::default();
    let cases = [
        (
            1,
            Site::from_degrees(30.0, 10.0, 100.0),
            Euler::from_degrees(1.0, -2.0, 45.0),
        ),
        (
            2,
            Site::from_degrees(-45.0, 150.0, 0.0),
            Euler::from_degrees(-5.0, 3.0, 200.0),
        ),
        (
            6,
            Site::from_degrees(-70.0, 0.0, 0.0),
            Euler::from_degrees(-3.0, -4.0, 10.0),
        ),
    ];
    for (seed, site, truth) in cases {
        let r = simulate(Grade::Navigation, seed, site, truth, 600.0);
        let out = align(r.samples.clone(), site, cfg);
        assert!(out.motion_at.is_none(), "seed {seed}: motion reported");
        // The same limits as the loop aligner's noise test (bias physics plus a noise term).
        let lim = limits(&r, &site, &cfg, 60.0, 530.0);
        let est = out.last.euler;
        let tilt = tilt_error(&est, &truth);
        let head = wrap_pi(est.heading - truth.heading).abs();
        let s = out.last.sigma;
        let asec = |x: f64| x.to_degrees() * 3600.0;
        println!(
            "seed {seed} lat {:.1}: tilt {:.2}\" (limit {:.2}\", 1σ {:.2}\"), heading {:.4}° (limit {:.4}°, 1σ {:.4}°)",
            site.latitude.to_degrees(),
            asec(tilt),
            asec(lim.tilt()),
            asec(s[0].hypot(s[1])),
            head.to_degrees(),
            lim.heading().to_degrees(),
            s[2].to_degrees()
        );
        assert!(tilt <= lim.tilt(), "seed {seed}: tilt {}\"", asec(tilt));
        assert!(
            head <= lim.heading(),
            "seed {seed}: heading {}°",
            head.to_degrees()
        );
        assert!(head <= 3.0 * s[2], "seed {seed}: heading beyond 3σ");
        assert!(
            tilt <= 3.0 * s[0].hypot(s[1]),
            "seed {seed}: tilt beyond 3σ"
        );
    }
}

#[test]
fn tactical_grade_has_an_honest_larger_sigma() {
    let site = Site::from_degrees(45.0, 10.0, 100.0);
    let truth = Euler::from_degrees(2.0, -1.0, 70.0);
    for seed in [11u64, 12] {
        let tac = simulate(Grade::Tactical, seed, site, truth, 600.0);
        let out = align(tac.samples, site, AlignmentConfig::tactical());
        assert!(out.motion_at.is_none(), "seed {seed}: motion reported");
        let e = out.last.euler;
        let head = wrap_pi(e.heading - truth.heading).abs();
        let tilt = tilt_error(&e, &truth);
        let s = out.last.sigma;
        // δω_E/(U cos φ): 1 °/h per axis gives degrees at 45°; the 1σ floor is σ_ω/(U cos φ).
        let floor =
            AlignmentConfig::tactical().gyro_bias_sigma / (EARTH_RATE * site.latitude.cos());
        println!(
            "seed {seed}: heading error {:.3}° (δω_E/Ω {:.3}°) 1σ {:.3}° (floor {:.3}°), tilt {:.1}\" 1σ {:.1}\"",
            head.to_degrees(),
            (tac.dw_n.x / (EARTH_RATE * site.latitude.cos()))
                .abs()
                .to_degrees(),
            s[2].to_degrees(),
            floor.to_degrees(),
            tilt.to_degrees() * 3600.0,
            s[0].hypot(s[1]).to_degrees() * 3600.0
        );
        assert!(head <= 3.0 * s[2], "seed {seed}: heading beyond 3σ");
        assert!(
            tilt <= 3.0 * s[0].hypot(s[1]),
            "seed {seed}: tilt beyond 3σ"
        );
        assert!(
            s[2] >= 0.9 * floor,
            "seed {seed}: heading 1σ below the bias floor"
        );
    }
}

#[test]
fn lasergyro_recording_gives_the_reference_heading() {
    let data = read_lasergyro();
    let site = Site::from_degrees(34.246048, 108.909664, 380.0);
    let out = align(data, site, AlignmentConfig::default());
    assert!(
        out.motion_at.is_none(),
        "rocking reported as motion: {:?}",
        out.last.motion
    );
    print_phase_ends(&out);
    let h = out.last.euler.heading.to_degrees();
    // Reference 90.6° ± 0.3° (README of the data: three tools give 90.56°–90.79°).
    assert!((h - 90.6).abs() <= 0.3, "heading {h}°");
    assert!(out.last.sigma[2].to_degrees() < 0.3);
}

#[test]
fn kalman_is_chosen_by_name_and_follows_the_phase_protocol() {
    assert!(ALIGNER_NAMES.contains(&"kalman"));
    let site = Site::from_degrees(45.0, 0.0, 0.0);
    let mut a = aligner_by_name("kalman", site, AlignmentConfig::default()).unwrap();
    assert_eq!(a.name(), "kalman");
    assert!(matches!(
        a.command_phase(Phase::FineLeveling),
        Err(PhaseError::NoCoarseData { .. })
    ));
    assert!(matches!(
        a.command_phase(Phase::Gyrocompassing),
        Err(PhaseError::Order { .. })
    ));
    let att = Euler::from_degrees(0.0, 0.0, 10.0);
    let zero = Vector3::zeros();
    let data = stationary(&site, &att, zero, zero, 200.0, 0.1, None);
    let mut phase_converged = Vec::new();
    for s in &data {
        let r = a.step(s);
        // The aligner never changes phase by itself.
        assert_eq!(r.phase, a.phase());
        if r.converged && !phase_converged.contains(&r.phase) {
            phase_converged.push(r.phase);
            match r.phase {
                Phase::CoarseLeveling => a.command_phase(Phase::FineLeveling).unwrap(),
                Phase::FineLeveling => a.command_phase(Phase::Gyrocompassing).unwrap(),
                Phase::Gyrocompassing | Phase::GnssHeading => {}
            }
        }
    }
    assert_eq!(
        phase_converged,
        [
            Phase::CoarseLeveling,
            Phase::FineLeveling,
            Phase::Gyrocompassing
        ]
    );
    a.command_phase(Phase::CoarseLeveling).unwrap();
    assert_eq!(a.phase(), Phase::CoarseLeveling);
}

#[test]
fn drive_off_is_reported_and_not_absorbed() {
    let site = Site::from_degrees(48.0, 11.0, 500.0);
    let truth = Euler::from_degrees(1.0, 2.0, 135.0);
    let zero = Vector3::zeros();
    let start = 300.0;
    let data = stationary(&site, &truth, zero, zero, 400.0, 0.01, Some(start));
    let cfg = AlignmentConfig::default();
    let parked = align(data[..(start / 0.01) as usize].iter().copied(), site, cfg);
    let out = align(data, site, cfg);
    assert_drive_off_reported_and_kept(&out, &parked, start);
}

#[test]
fn high_latitude_is_flagged_and_the_pole_refused() {
    let att = Euler::from_degrees(1.0, -2.0, 45.0);
    let zero = Vector3::zeros();
    let site = Site::from_degrees(84.0, 0.0, 0.0);
    let out = align(
        stationary(&site, &att, zero, zero, 300.0, 0.1, None),
        site,
        AlignmentConfig::default(),
    );
    assert!(matches!(
        out.last.heading_limitation,
        Some(HeadingLimitation::HighLatitude(_))
    ));
    assert!(!out.last.refused());
    let site = Site::from_degrees(-89.5, 0.0, 0.0);
    let out = align(
        stationary(&site, &att, zero, zero, 300.0, 0.1, None),
        site,
        AlignmentConfig::default(),
    );
    assert!(out.last.refused());
    assert!(out.last.sigma[2] >= std::f64::consts::PI - 1e-9);
    assert_eq!(out.last.phase, Phase::FineLeveling);
    // Leveling still works there.
    assert!(tilt_error(&out.last.euler, &att) < 1e-4);
}
