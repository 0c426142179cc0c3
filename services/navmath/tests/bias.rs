//! Stationary with a constant accelerometer bias or gyro drift: the horizontal position error
//! follows the analytic Schuler solutions of ALGORITHMS.md ("Error behaviour") within 5 %:
//! bias δa → (δa/ν²)(1 − cos νt), period 2π/ν; drift δω → R δω (t − sin νt/ν); ν² = g/R.
//! Magnitudes of the horizontal error vector are compared. The formula leaves out the Foucault
//! modulation at U sin φ: with it the error is (δa/ν²)|1 − cos νt · e^{−iUt sin φ}|, which
//! differs from the formula by up to (δa/ν²)·U t sin φ near t = 0 and t = T, so the bias case
//! is compared where 1 − cos νt ≥ 1 (the formula is then within 0.5 % at 34°), and the period
//! through the times of the peak (T/2) and of the return (T).

mod common;

use common::{SensorErrors, run};
use ins_navmath::reference::{Stationary, true_state};
use ins_navmath::{Ellipsoid, Euler, StrapdownConfig};
use nalgebra::Vector3;
use std::f64::consts::TAU;

const DT: f64 = 0.01;

struct Site {
    lat_deg: f64,
    euler: Euler,
}

fn setup(site: &Site) -> (Stationary, f64, f64, nalgebra::Matrix3<f64>) {
    let ell = Ellipsoid::WGS84;
    let traj = Stationary {
        ellipsoid: ell,
        lat: site.lat_deg.to_radians(),
        lon: 1.0,
        h: 0.0,
        euler: site.euler,
    };
    let g = ell.normal_gravity(traj.lat, 0.0);
    let (rm, rn) = ell.radii(traj.lat);
    let r = (rm * rn).sqrt();
    let c_bn = true_state(&traj, 0.0, &ell).c_bn;
    (traj, g, r, c_bn)
}

fn accel_bias(site: Site) {
    let (traj, g, r, c_bn) = setup(&site);
    let nu = (g / r).sqrt();
    let period = TAU / nu;
    // 50 µg bias along a horizontal nav direction (NE-ish), expressed in body axes.
    let da_n = Vector3::new(3.0e-4, 4.0e-4, 0.0);
    let errs = SensorErrors {
        accel_bias: c_bn.transpose() * da_n,
        ..Default::default()
    };
    let n = (1.15 * period / DT) as usize;
    let run = run(
        &traj,
        StrapdownConfig::default(),
        DT,
        n,
        None,
        false,
        errs,
        100,
    );
    let amp = da_n.norm() / (nu * nu);
    let mut worst: f64 = 0.0;
    for s in &run.samples {
        let want = amp * (1.0 - (nu * s.t).cos());
        if want >= amp {
            worst = worst.max((s.horizontal() - want).abs() / want);
        }
    }
    // Peak (half period) and return (full period) times.
    let peak = run
        .samples
        .iter()
        .max_by(|a, b| a.horizontal().total_cmp(&b.horizontal()))
        .unwrap();
    let ret = run
        .samples
        .iter()
        .filter(|s| s.t > peak.t)
        .min_by(|a, b| a.horizontal().total_cmp(&b.horizontal()))
        .unwrap();
    println!(
        "accel bias at {}°: worst rel. error {worst:.4}, peak {:.2} m (analytic {:.2}) at {:.0} s (T/2 = {:.0}), return at {:.0} s (T = {:.0})",
        site.lat_deg,
        peak.horizontal(),
        2.0 * amp,
        peak.t,
        period / 2.0,
        ret.t,
        period
    );
    assert!(worst < 0.05, "{worst}");
    assert!((peak.horizontal() / (2.0 * amp) - 1.0).abs() < 0.05);
    assert!((peak.t / (period / 2.0) - 1.0).abs() < 0.05);
    assert!((ret.t / period - 1.0).abs() < 0.05);
    // The error points along the bias (the frame tilts by δa/g and is pulled that way).
    let dir = peak.pos_enu.xy().normalize().dot(&da_n.xy().normalize());
    assert!(dir > 0.95, "{dir}");
}

fn gyro_drift(site: Site) {
    let (traj, g, r, c_bn) = setup(&site);
    let nu = (g / r).sqrt();
    let period = TAU / nu;
    // 0.01 °/h horizontal drift (along nav East/North mix), in body axes.
    let dw = (0.01f64).to_radians() / 3600.0;
    let dw_n = Vector3::new(0.6 * dw, -0.8 * dw, 0.0);
    let errs = SensorErrors {
        gyro_drift: c_bn.transpose() * dw_n,
        ..Default::default()
    };
    let n = (1.0 * period / DT) as usize;
    let run = run(
        &traj,
        StrapdownConfig::default(),
        DT,
        n,
        None,
        false,
        errs,
        100,
    );
    let mut worst: f64 = 0.0;
    for s in &run.samples {
        let want = r * dw * (s.t - (nu * s.t).sin() / nu);
        if s.t > 0.3 * period {
            worst = worst.max((s.horizontal() - want).abs() / want);
        }
    }
    let e = run.last();
    println!(
        "gyro drift at {}°: worst rel. error {worst:.4}, final {:.1} m (analytic {:.1})",
        site.lat_deg,
        e.horizontal(),
        r * dw * (e.t - (nu * e.t).sin() / nu)
    );
    assert!(worst < 0.05, "{worst}");
}

#[test]
fn accel_bias_equator() {
    accel_bias(Site {
        lat_deg: 0.0,
        euler: Euler::from_degrees(0.0, 0.0, 0.0),
    });
}

#[test]
fn accel_bias_southern_heading_237() {
    accel_bias(Site {
        lat_deg: -34.0,
        euler: Euler::from_degrees(2.0, -1.5, 237.0),
    });
}

#[test]
fn gyro_drift_equator() {
    gyro_drift(Site {
        lat_deg: 0.0,
        euler: Euler::from_degrees(0.0, 0.0, 90.0),
    });
}

#[test]
fn gyro_drift_southern_heading_237() {
    gyro_drift(Site {
        lat_deg: -34.0,
        euler: Euler::from_degrees(2.0, -1.5, 237.0),
    });
}
