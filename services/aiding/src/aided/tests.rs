//! Bookkeeping of the delayed feedback on a unit at rest, and refused samples.
use super::*;
use crate::measurement::{GnssPosition, GnssQuality};
use ins_navmath::{Ellipsoid, earth_rate_n};
use nalgebra::UnitQuaternion;

const LAT: f64 = 0.9;
const H: f64 = 100.0;

/// The stage's (uncorrected) solution of a unit at rest, sample `k`.
fn nav(k: u64) -> NavPoint {
    let g = Ellipsoid::WGS84.normal_gravity(LAT, H);
    NavPoint {
        t: k as f64 * 0.01,
        imu_seq: k,
        dt: 0.01,
        lat: LAT,
        lon: 0.2,
        h: H,
        v_enu: Vector3::zeros(),
        q_bn: UnitQuaternion::identity(),
        f_b: Vector3::new(0.0, 0.0, g),
        omega_b: earth_rate_n(LAT),
    }
}

fn north_of_start(p: &NavPoint) -> f64 {
    let (r_m, _) = Ellipsoid::WGS84.radii(LAT);
    (p.lat - LAT) * (r_m + H)
}

fn fix_south(m: f64) -> Measurement {
    let (r_m, _) = Ellipsoid::WGS84.radii(LAT);
    Measurement::GnssPosition(GnssPosition {
        lat: LAT - m / (r_m + H),
        lon: 0.2,
        h: H,
        sigma_enu: [1.0; 3],
        quality: GnssQuality::Fixed,
    })
}

/// A nearly perfect IMU and a well-known velocity: at rest the errors do not move, so the
/// stage's solution can stand still in this test and the gains are the scalar ones.
fn static_config() -> FilterConfig {
    let mut c = FilterConfig::default();
    let n = &mut c.noise;
    n.angle_random_walk = 1e-12;
    n.velocity_random_walk = 1e-12;
    n.gyro_bias_initial = 1e-12;
    n.accel_bias_initial = 1e-12;
    n.gyro_bias_instability = 1e-12;
    n.accel_bias_instability = 1e-12;
    c.initial.velocity_enu = [1e-9; 3];
    c
}

#[test]
fn in_flight_corrections_are_neither_ignored_nor_applied_twice() {
    let ell = Ellipsoid::WGS84;
    let mut af = AidedFilter::new(static_config()).unwrap();
    let first = af.step(&nav(0), &[fix_south(2.0)]).unwrap().unwrap();
    let dn = first.correction.dr_enu.y;
    assert_eq!(first.apply_at_seq, 64);
    // P0 σ 5 m, R σ 1 m: K = 25/26.
    let k1 = 25.0 / 26.0;
    assert!((dn - 2.0 * k1).abs() < 1e-6, "{dn}");
    for k in 1..30 {
        assert!(af.step(&nav(k), &[]).unwrap().is_none());
    }
    // The stage has not applied it; the filter's solution has it removed.
    assert!((north_of_start(&af.solution().unwrap()) + dn).abs() < 1e-6);
    // A second fix at the same place, inside the window: predicted from the corrected
    // solution it sees only the 2 m − dn left, and takes K = P/(P + R), P = 25/26 m², of it.
    let second = af.step(&nav(30), &[fix_south(2.0)]).unwrap().unwrap();
    let dn2 = second.correction.dr_enu.y;
    let k2 = k1 / (k1 + 1.0);
    assert!((dn2 - k2 * (2.0 - dn)).abs() < 1e-6, "{dn2}");
    for k in 31..64 {
        af.step(&nav(k), &[]).unwrap();
    }
    assert_eq!(af.in_flight().count(), 2);
    // At 64 the stage applies the first one: the filter must not remove it again.
    let applied = apply_correction(&nav(64), &first.correction, &ell);
    af.step(&applied, &[]).unwrap();
    assert_eq!(af.in_flight().count(), 1);
    assert!((north_of_start(&af.solution().unwrap()) + dn + dn2).abs() < 1e-6);
    // …and at 94 the second.
    for k in 65..=94 {
        let mut n = NavPoint {
            t: k as f64 * 0.01,
            imu_seq: k,
            ..applied
        };
        if k == 94 {
            n = apply_correction(&n, &second.correction, &ell);
        }
        af.step(&n, &[]).unwrap();
        let s = af.solution().unwrap();
        assert!((north_of_start(&s) + dn + dn2).abs() < 1e-6, "sample {k}");
    }
    assert_eq!(af.in_flight().count(), 0);
    assert!(af.filter().error_state().norm() < 1e-6);
    // Two measurements of the same spot, σ 1 m each, and the 5 m prior: the solution is
    // at their weighted mean, 2 m · (1 + 1)/(1 + 1 + 1/25) south.
    assert!((dn + dn2 - 2.0 * 2.0 / (2.0 + 1.0 / 25.0)).abs() < 1e-6);
}

#[test]
fn bad_samples_are_refused_without_changing_the_state() {
    let mut af = AidedFilter::new(FilterConfig::default()).unwrap();
    af.step(&nav(5), &[]).unwrap();
    let before = af.state();
    assert!(matches!(
        af.step(&nav(5), &[]),
        Err(StepError::OutOfOrder { last_seq: 5, .. })
    ));
    let mut bad = nav(6);
    bad.h = f64::NAN;
    assert!(matches!(
        af.step(&bad, &[]),
        Err(StepError::InvalidSample { imu_seq: 6, .. })
    ));
    assert_eq!(af.state(), before);
}
