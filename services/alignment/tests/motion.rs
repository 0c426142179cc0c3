//! A parked vehicle that drives off during alignment is reported, not absorbed.

use ins_alignment::{Phase, Site, run_default_alignment};
use ins_driver::ImuRecord;
use ins_navmath::earth::{Ellipsoid, earth_rate_n};
use ins_navmath::rotation::{Euler, wrap_pi};
use nalgebra::Vector3;

#[test]
fn driving_off_is_reported_and_the_heading_is_kept() {
    let site = Site::from_degrees(48.0, 11.0, 500.0);
    let truth = Euler::from_degrees(1.0, 2.0, 135.0);
    let c_nb = truth.to_dcm().transpose();
    let g = Ellipsoid::WGS84.normal_gravity(site.latitude, site.height);
    let w = c_nb * earth_rate_n(site.latitude);
    let dt = 0.01;
    let start = 300.0;
    let data: Vec<ImuRecord> = (1..=40000u64)
        .map(|k| {
            let t = k as f64 * dt;
            // After `start` the vehicle accelerates forward at 0.5 m/s² (a gentle drive-off).
            let a_fwd = if t > start { 0.5 } else { 0.0 };
            let f = c_nb * Vector3::new(0.0, 0.0, g) + Vector3::new(0.0, a_fwd, 0.0);
            ImuRecord {
                seq: k - 1,
                t_ns: (t * 1e9).round() as i64,
                dt,
                dtheta: (w * dt).into(),
                dv: (f * dt).into(),
                status: 0,
            }
        })
        .collect();
    let parked =
        run_default_alignment(data[..(start / dt) as usize].iter().copied(), site).unwrap();
    let out = run_default_alignment(data, site).unwrap();
    let t = out.motion_at.expect("drive-off not reported");
    println!("motion at {t:.2} s: {}", out.last.motion.unwrap());
    assert!(t > start && t <= start + 2.0, "reported at {t}");
    assert_eq!(out.last.phase, Phase::Gyrocompassing);
    // Nothing of the acceleration went into the attitude: the heading is the parked one to
    // well within its 1σ.
    let dh = wrap_pi(out.last.euler.heading - parked.last.euler.heading).abs();
    assert!(
        dh < 0.1 * parked.last.sigma[2],
        "heading moved by {}°",
        dh.to_degrees()
    );
    let dp = (out.last.euler.pitch - parked.last.euler.pitch).abs();
    assert!(
        dp < 0.1 * parked.last.sigma[1],
        "pitch moved by {}\"",
        dp.to_degrees() * 3600.0
    );
}
