//! Alignment on simulated stationary data with constant biases (exact closed-form increments).

mod common;

use common::{DEG_PER_H, UG, bias_limits, stationary, tilt_error};
use ins_alignment::{
    AlignmentConfig, HeadingLimitation, LoopAligner, Phase, PhaseError, Site, aligner_by_name,
    run_default_alignment, run_default_alignment_with,
};
use ins_navmath::rotation::{Euler, wrap_pi};
use nalgebra::Vector3;

#[test]
fn grid_of_sites_headings_and_attitudes_meets_the_limits() {
    let dt = 0.05;
    let gyro_b = Vector3::new(0.01, -0.008, 0.01) * DEG_PER_H;
    let accel_b = Vector3::new(50.0, -40.0, 50.0) * UG;
    let mut worst_tilt: f64 = 0.0;
    let mut worst_head: f64 = 0.0;
    for lat in [-75.0, -40.0, 0.0, 30.0, 55.0, 75.0] {
        for heading in [0.0, 93.0, 181.0, 270.0, 359.0] {
            for (roll, pitch) in [(10.0, -10.0), (-10.0, 10.0), (0.0, 0.0)] {
                let site = Site::from_degrees(lat, 10.0, 100.0);
                let truth = Euler::from_degrees(roll, pitch, heading);
                let data = stationary(&site, &truth, gyro_b, accel_b, 600.0, dt, None);
                let out = run_default_alignment(data, site).unwrap();
                let est = out.last.euler;
                assert_eq!(out.last.phase, Phase::Gyrocompassing);
                // Physics limits: biases projected on the navigation frame.
                // Heading: δω_E/(U cos φ) plus the tilt coupling (≤ 7 % of the gyro term here).
                let (tilt_limit, head_limit) = bias_limits(&site, &truth, &gyro_b, &accel_b);
                let tilt = tilt_error(&est, &truth);
                let head = wrap_pi(est.heading - truth.heading).abs();
                worst_tilt = worst_tilt.max(tilt / tilt_limit);
                worst_head = worst_head.max(head / head_limit);
                println!(
                    "lat {lat:6.1} hdg {heading:5.1} r {roll:5.1} p {pitch:5.1}: tilt {:.2}\" (limit {:.2}\"), heading {:.4}° (limit {:.4}°) 1σ {:.4}°",
                    tilt.to_degrees() * 3600.0,
                    tilt_limit.to_degrees() * 3600.0,
                    head.to_degrees(),
                    head_limit.to_degrees(),
                    out.last.sigma[2].to_degrees()
                );
            }
        }
    }
    println!("worst tilt/limit {worst_tilt:.3}, worst heading/limit {worst_head:.3}");
    assert!(worst_tilt <= 1.0, "tilt beyond limit: {worst_tilt}");
    assert!(worst_head <= 1.0, "heading beyond limit: {worst_head}");
}

#[test]
fn high_latitude_is_flagged_and_the_pole_refused() {
    let dt = 0.1;
    let att = Euler::from_degrees(1.0, -2.0, 45.0);
    let zero = Vector3::zeros();
    let site = Site::from_degrees(84.0, 0.0, 0.0);
    let out =
        run_default_alignment(stationary(&site, &att, zero, zero, 300.0, dt, None), site).unwrap();
    assert!(matches!(
        out.last.heading_limitation,
        Some(HeadingLimitation::HighLatitude(_))
    ));
    assert!(!out.last.refused());
    let site = Site::from_degrees(-89.5, 0.0, 0.0);
    let mut a = LoopAligner::new(site, AlignmentConfig::default());
    let out =
        run_default_alignment_with(&mut a, stationary(&site, &att, zero, zero, 300.0, dt, None))
            .unwrap();
    assert!(out.last.refused(), "{:?}", out.last.heading_limitation);
    assert!(out.last.to_owned().sigma[2] >= std::f64::consts::PI - 1e-9);
    assert!(
        out.last
            .heading_limitation
            .unwrap()
            .to_string()
            .contains("impossible")
    );
    // Leveling still works there.
    assert_ne!(out.last.phase, Phase::CoarseLeveling);
}

#[test]
fn phases_are_commanded_in_order() {
    let site = Site::from_degrees(45.0, 0.0, 0.0);
    let mut a = aligner_by_name("loop", site, AlignmentConfig::default()).unwrap();
    assert!(aligner_by_name("nonsense", site, AlignmentConfig::default()).is_err());
    assert!(matches!(
        a.command_phase(Phase::FineLeveling),
        Err(PhaseError::NoCoarseData { .. })
    ));
    assert!(matches!(
        a.command_phase(Phase::Gyrocompassing),
        Err(PhaseError::Order { .. })
    ));
    let att = Euler::from_degrees(0.0, 0.0, 10.0);
    let data = stationary(
        &site,
        &att,
        Vector3::zeros(),
        Vector3::zeros(),
        20.0,
        0.1,
        None,
    );
    let mut last = None;
    for s in &data {
        let r = a.step(s);
        // The aligner never changes phase by itself.
        assert_eq!(r.phase, Phase::CoarseLeveling);
        last = Some(r);
    }
    assert!(last.unwrap().converged);
    a.command_phase(Phase::FineLeveling).unwrap();
    assert_eq!(a.phase(), Phase::FineLeveling);
    a.command_phase(Phase::CoarseLeveling).unwrap();
    assert_eq!(a.phase(), Phase::CoarseLeveling);
}
