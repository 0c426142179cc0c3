//! A parked vehicle that drives off during alignment is reported, not absorbed.

mod common;

use common::{assert_drive_off_reported_and_kept, stationary};
use ins_alignment::{Site, run_default_alignment};
use ins_navmath::rotation::Euler;
use nalgebra::Vector3;

#[test]
fn driving_off_is_reported_and_the_heading_is_kept() {
    let site = Site::from_degrees(48.0, 11.0, 500.0);
    let truth = Euler::from_degrees(1.0, 2.0, 135.0);
    let dt = 0.01;
    let start = 300.0;
    // After `start` the vehicle accelerates forward at 0.5 m/s² (a gentle drive-off).
    let zero = Vector3::zeros();
    let data = stationary(&site, &truth, zero, zero, 400.0, dt, Some(start));
    let parked =
        run_default_alignment(data[..(start / dt) as usize].iter().copied(), site).unwrap();
    let out = run_default_alignment(data, site).unwrap();
    // Nothing of the acceleration went into the attitude: the heading is the parked one to
    // well within its 1σ.
    assert_drive_off_reported_and_kept(&out, &parked, start);
}
