//! Alignment on simulated stationary data with constant biases (exact closed-form increments).

use ins_alignment::{
    AlignmentConfig, HeadingLimitation, LoopAligner, Phase, PhaseError, Site, aligner_by_name,
    run_default_alignment, run_default_alignment_with,
};
use ins_driver::ImuRecord;
use ins_navmath::earth::{EARTH_RATE, Ellipsoid, earth_rate_n};
use ins_navmath::rotation::{Euler, wrap_pi};
use nalgebra::Vector3;

const DEG_PER_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;
const UG: f64 = 9.80665e-6;

/// Stationary increments: ω_ib^b = C_n^b ω_ie^n, f^b = C_n^b [0, 0, g], plus constant biases.
fn stationary(
    site: &Site,
    att: &Euler,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    seconds: f64,
    dt: f64,
) -> Vec<ImuRecord> {
    let c_nb = att.to_dcm().transpose();
    let g = Ellipsoid::WGS84.normal_gravity(site.latitude, site.height);
    let w = c_nb * earth_rate_n(site.latitude) + gyro_bias;
    let f = c_nb * Vector3::new(0.0, 0.0, g) + accel_bias;
    let n = (seconds / dt).round() as u64;
    (1..=n)
        .map(|k| ImuRecord {
            seq: k - 1,
            t_ns: (k as f64 * dt * 1e9).round() as i64,
            dt,
            dtheta: (w * dt).into(),
            dv: (f * dt).into(),
            status: 0,
        })
        .collect()
}

/// Tilt error: angle between the estimated and true up axis expressed in the body frame.
fn tilt_error(est: &Euler, truth: &Euler) -> f64 {
    let up_e = est.to_dcm().transpose() * Vector3::z();
    let up_t = truth.to_dcm().transpose() * Vector3::z();
    up_e.cross(&up_t).norm().atan2(up_e.dot(&up_t))
}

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
                let data = stationary(&site, &truth, gyro_b, accel_b, 600.0, dt);
                let out = run_default_alignment(data, site).unwrap();
                let est = out.last.euler;
                assert_eq!(out.last.phase, Phase::Gyrocompassing);
                // Physics limits: biases projected on the navigation frame.
                let c = truth.to_dcm();
                let g = Ellipsoid::WGS84.normal_gravity(site.latitude, site.height);
                let da_n = c * accel_b;
                let dw_n = c * gyro_b;
                let tilt_limit = 1.2 * da_n.xy().norm() / g;
                let u_cos = EARTH_RATE * site.latitude.cos();
                // Heading: δω_E/(U cos φ), plus the tan φ·δa_E/g coupling of the tilt on the
                // leveled Earth rate (same analysis; ≤ 7 % of the gyro term here).
                let head_limit =
                    1.2 * (dw_n.x.abs() / u_cos + site.latitude.tan().abs() * da_n.x.abs() / g);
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
    let out = run_default_alignment(stationary(&site, &att, zero, zero, 300.0, dt), site).unwrap();
    assert!(matches!(
        out.last.heading_limitation,
        Some(HeadingLimitation::HighLatitude(_))
    ));
    assert!(!out.last.refused());
    let site = Site::from_degrees(-89.5, 0.0, 0.0);
    let mut a = LoopAligner::new(site, AlignmentConfig::default());
    let out =
        run_default_alignment_with(&mut a, stationary(&site, &att, zero, zero, 300.0, dt)).unwrap();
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
    let data = stationary(&site, &att, Vector3::zeros(), Vector3::zeros(), 20.0, 0.1);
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
