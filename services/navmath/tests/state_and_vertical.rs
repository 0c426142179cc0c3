//! Resume from the plain state, height hold and flag without aiding, baro-damped vertical
//! channel (convergence and removal of a vertical accelerometer bias).

mod common;

use common::{SensorErrors, increments, initial, run};
use ins_navmath::reference::{RoadVehicle, Stationary, exact_increments};
use ins_navmath::{Ellipsoid, Euler, HeightMode, NavState, Strapdown, StrapdownConfig};
use nalgebra::Vector3;

#[test]
fn resume_from_state_is_bit_exact() {
    let ell = Ellipsoid::WGS84;
    let traj = RoadVehicle::standard(ell, 0.5, 0.1, 10.0, 1.0);
    let incs = increments(&traj, &ell, 0.0, 0.005, 2000);
    let cfg = StrapdownConfig::default();
    let mut a = Strapdown::new(cfg, &initial(&traj, &ell, 0.0)).unwrap();
    let mut saved: Option<NavState> = None;
    for (k, inc) in incs.iter().enumerate() {
        if k == 1000 {
            saved = Some(*a.state());
        }
        a.aid_height(12.0).unwrap();
        a.step(inc.dtheta, inc.dv, 0.005).unwrap();
    }
    // A "restarted stage": a copy of the plain f64 state only.
    let mut b = Strapdown::from_state(cfg, saved.unwrap());
    for inc in &incs[1000..] {
        b.aid_height(12.0).unwrap();
        b.step(inc.dtheta, inc.dv, 0.005).unwrap();
    }
    assert_eq!(a.state(), b.state());
    // The state is plain f64 data, suitable for a fixed-size shared-memory sample.
    assert_eq!(std::mem::size_of::<NavState>() % 8, 0);
    assert_eq!(std::mem::align_of::<NavState>(), 8);
}

fn stationary() -> Stationary {
    Stationary {
        ellipsoid: Ellipsoid::WGS84,
        lat: 0.8,
        lon: 0.2,
        h: 300.0,
        euler: Euler::from_degrees(1.0, 2.0, 237.0),
    }
}

#[test]
fn unaided_height_is_held_and_flagged_even_with_vertical_bias() {
    let traj = stationary();
    let errs = SensorErrors {
        accel_bias: Vector3::new(0.0, 0.0, 1e-3),
        ..Default::default()
    };
    // 1 mg open-loop would give ½·1e-3·cosh-growth ≫ 1 km in 2 h; held, the height stays put.
    let r = run(
        &traj,
        StrapdownConfig::default(),
        0.01,
        720_000,
        None,
        false,
        errs,
        10_000,
    );
    assert_eq!(r.nav.height_mode(), HeightMode::Held);
    assert!((r.nav.h() - 300.0).abs() < 1e-9);
    assert_eq!(r.nav.v_enu().z, 0.0);
}

#[test]
fn baro_loop_converges_removes_bias_and_hold_takes_over() {
    let traj = stationary();
    let ell = traj.ellipsoid;
    let cfg = StrapdownConfig::default();
    let mut init = initial(&traj, &ell, 0.0);
    init.h += 20.0; // 20 m initial height error
    let mut nav = Strapdown::new(cfg, &init).unwrap();
    let inc = exact_increments(&traj, 0.0, 0.01, &ell);
    let bias = Vector3::new(0.0, 0.0, 2e-3) * 0.01;
    let c_nb = Euler::from_degrees(1.0, 2.0, 237.0).to_dcm().transpose();
    let mut max_after: f64 = 0.0;
    for k in 0..60_000 {
        nav.aid_height(300.0).unwrap();
        nav.step(inc.dtheta, inc.dv + c_nb * bias, 0.01).unwrap();
        assert_eq!(nav.height_mode(), HeightMode::Aided);
        // After 15 time constants (τ = 20 s) the triple pole has decayed below 1e-3.
        if k as f64 * 0.01 > 15.0 * cfg.baro_time_constant_s {
            max_after = max_after.max((nav.h() - 300.0).abs());
        }
    }
    // Third order: a constant vertical accelerometer bias leaves no steady height error.
    assert!(max_after < 0.05, "{max_after}");
    assert!(nav.v_enu().z.abs() < 1e-3);
    // Aiding stops: after the timeout the height is held at the last aided value and flagged.
    for _ in 0..500 {
        nav.step(inc.dtheta, inc.dv + c_nb * bias, 0.01).unwrap();
    }
    assert_eq!(nav.height_mode(), HeightMode::Held);
    assert_eq!(nav.h(), 300.0);
}
