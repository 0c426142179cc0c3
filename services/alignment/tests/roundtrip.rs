//! Calibration round trip: simulate navigation-grade sensor errors in a 12-position plan,
//! calibrate, compensate, re-align.

use ins_alignment::{Site, run_default_alignment};
use ins_calibration::{DEG_PER_H, MICRO_G, PositionMeasurement, TriadErrors, estimate};
use ins_driver::ImuRecord;
use ins_driver::sensor::{Grade, arw_to_density, vrw_to_density};
use ins_navmath::earth::{EARTH_RATE, Ellipsoid, earth_rate_n};
use ins_navmath::rotation::{Euler, wrap_pi};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

fn c_bn(up: Vector3<f64>, north: Vector3<f64>) -> Matrix3<f64> {
    Matrix3::from_columns(&[north.cross(&up), north, up]).transpose()
}

#[test]
fn calibrate_compensate_realign() {
    let spec = Grade::Navigation.spec();
    let accel = TriadErrors {
        bias: Vector3::new(50.0, -40.0, 30.0) * MICRO_G,
        scale: Vector3::new(100e-6, -80e-6, 60e-6),
        misalignment: Matrix3::new(0.0, 20e-6, -30e-6, 10e-6, 0.0, 40e-6, -25e-6, 15e-6, 0.0),
    };
    let gyro = TriadErrors {
        bias: Vector3::new(0.01, -0.008, 0.012) * DEG_PER_H,
        ..TriadErrors::zero()
    };
    let cal_site = ins_calibration::Site {
        latitude: 45f64.to_radians(),
        height: 0.0,
    };
    let g = Ellipsoid::WGS84.normal_gravity(cal_site.latitude, 0.0);
    // Two hours per position: the mean of white noise over T has σ = density/√T exactly, so
    // the means are drawn directly with the navigation-grade ARW and VRW.
    let t: f64 = 7200.0;
    let sg = arw_to_density(spec.arw_deg_per_sqrt_h) / t.sqrt();
    let sa = vrw_to_density(spec.vrw_ug_per_sqrt_hz) / t.sqrt();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let ng = Normal::new(0.0, sg).unwrap();
    let na = Normal::new(0.0, sa).unwrap();
    let (x, y, z) = (Vector3::x(), Vector3::y(), Vector3::z());
    let pairs = [
        (z, y),
        (z, -y),
        (-z, y),
        (-z, -y),
        (x, y),
        (x, -y),
        (-x, z),
        (-x, -z),
        (y, z),
        (y, -z),
        (-y, x),
        (-y, -x),
    ];
    let positions: Vec<PositionMeasurement> = pairs
        .iter()
        .enumerate()
        .map(|(i, (u, n))| {
            let c = c_bn(*u, *n);
            let w = c.transpose() * earth_rate_n(cal_site.latitude);
            let f = c.transpose() * Vector3::new(0.0, 0.0, g);
            let noise = |d: &Normal<f64>, r: &mut ChaCha8Rng| Vector3::from_fn(|_, _| d.sample(r));
            PositionMeasurement {
                name: format!("p{i}"),
                c_bn: c,
                mean_rate: gyro.corrupt(&w, 1.0) + noise(&ng, &mut rng),
                mean_specific_force: accel.corrupt(&f, 1.0) + noise(&na, &mut rng),
                duration_s: t,
            }
        })
        .collect();
    let est = estimate(&positions, cal_site).unwrap();
    println!("{est}");
    let c = &est.calibration;
    for j in 0..3 {
        assert!(
            (c.accel().bias[j] - accel.bias[j]).abs() <= 0.05 * accel.bias[j].abs(),
            "accel bias {j}"
        );
        assert!(
            (c.gyro().bias[j] - gyro.bias[j]).abs() <= 0.05 * gyro.bias[j].abs(),
            "gyro bias {j}"
        );
        assert!(
            (c.accel().scale[j] - accel.scale[j]).abs() <= 10e-6,
            "accel scale {j}"
        );
    }

    // Re-align at another site and attitude, raw and compensated.
    let site = Site::from_degrees(40.0, 0.0, 0.0);
    let truth = Euler::from_degrees(3.0, -2.0, 37.0);
    let cn = truth.to_dcm();
    let gs = Ellipsoid::WGS84.normal_gravity(site.latitude, 0.0);
    let w = cn.transpose() * earth_rate_n(site.latitude);
    let f = cn.transpose() * Vector3::new(0.0, 0.0, gs);
    let dt = 0.05;
    let raw: Vec<ImuRecord> = (1..=12000u64)
        .map(|k| ImuRecord {
            seq: k - 1,
            t_ns: (k as f64 * dt * 1e9).round() as i64,
            dt,
            dtheta: gyro.corrupt(&(w * dt), dt).into(),
            dv: accel.corrupt(&(f * dt), dt).into(),
            status: 0,
        })
        .collect();
    let comp: Vec<ImuRecord> = raw
        .iter()
        .map(|r| {
            let (th, dv) = c.compensate_arrays(r.dtheta, r.dv, r.dt);
            ImuRecord {
                dtheta: th,
                dv,
                ..*r
            }
        })
        .collect();
    let err = |data: Vec<ImuRecord>| {
        wrap_pi(
            run_default_alignment(data, site)
                .unwrap()
                .last
                .euler
                .heading
                - truth.heading,
        )
        .abs()
    };
    let before = err(raw);
    let after = err(comp.clone());
    // Residual errors left by the calibration, from compensating the exact inputs.
    let (cth, cdv) = c.compensate(&(gyro.corrupt(&w, 1.0)), &(accel.corrupt(&f, 1.0)), 1.0);
    let dw_n = cn * (cth - w);
    let da_n = cn * (cdv - f);
    let limit = 1.2
        * (dw_n.x.abs() / (EARTH_RATE * site.latitude.cos())
            + site.latitude.tan() * da_n.x.abs() / gs);
    println!(
        "heading error raw {:.4}°, calibrated {:.5}° (limit {:.5}°)",
        before.to_degrees(),
        after.to_degrees(),
        limit.to_degrees()
    );
    assert!(after <= limit, "after {after} limit {limit}");
    assert!(after < 0.2 * before);
}
