//! Stationary for 1 h on error-free 200 Hz increments from the exact initial state:
//! horizontal error < 0.05 m and heading error < 1e-4° (issue #3), at several sites/headings
//! and in both mechanizations.

mod common;

use common::{SensorErrors, run};
use ins_navmath::reference::Stationary;
use ins_navmath::{Ellipsoid, Euler, HeightMode, Mechanization, StrapdownConfig};

const DT: f64 = 0.005;
const N: usize = 720_000; // 1 h at 200 Hz

fn check(lat_deg: f64, lon_deg: f64, euler: Euler, mech: Mechanization, ell: Ellipsoid) {
    let traj = Stationary {
        ellipsoid: ell,
        lat: lat_deg.to_radians(),
        lon: lon_deg.to_radians(),
        h: 150.0,
        euler,
    };
    let cfg = StrapdownConfig {
        ellipsoid: ell,
        mechanization: mech,
        ..Default::default()
    };
    let r = run(
        &traj,
        cfg,
        DT,
        N,
        None,
        false,
        SensorErrors::default(),
        20_000,
    );
    let max_h = r.max_horizontal();
    let max_psi = r
        .samples
        .iter()
        .map(|s| s.heading.abs().to_degrees())
        .fold(0.0, f64::max);
    println!(
        "stationary {lat_deg}° {mech:?}: max horizontal {max_h:.3e} m, max heading {max_psi:.3e}°"
    );
    assert!(max_h < 0.05, "horizontal error {max_h} m");
    assert!(max_psi < 1e-4, "heading error {max_psi}°");
    // No aiding was given: the height is held and flagged, never integrated open-loop.
    assert_eq!(r.nav.height_mode(), HeightMode::Held);
    assert!((r.nav.h() - 150.0).abs() < 1e-6);
}

#[test]
fn stationary_mid_latitude_wander() {
    check(
        55.75,
        37.6,
        Euler::from_degrees(0.5, -1.0, 30.0),
        Mechanization::WanderAzimuth,
        Ellipsoid::WGS84,
    );
}

#[test]
fn stationary_southern_heading_237_local_level() {
    check(
        -33.9,
        151.2,
        Euler::from_degrees(-3.0, 8.0, 237.0),
        Mechanization::LocalLevel,
        Ellipsoid::WGS84,
    );
}

#[test]
fn stationary_high_latitude_krasovsky() {
    check(
        88.5,
        -100.0,
        Euler::from_degrees(10.0, 20.0, 301.0),
        Mechanization::WanderAzimuth,
        Ellipsoid::KRASOVSKY,
    );
}
