//! Level flight at 250 m/s straight across a pole for 30 min in the wander-azimuth
//! mechanization: the solution is continuous and the horizontal error < 10 m at the end
//! (issue #3). North and South Pole, different meridians.

mod common;

use common::{SensorErrors, increments, run};
use ins_navmath::reference::PolarFlight;
use ins_navmath::{Ellipsoid, StrapdownConfig};

const DT: f64 = 0.005;
const N: usize = 360_000;

fn fly(lon_deg: f64, north: bool, baro: bool) {
    let ell = Ellipsoid::WGS84;
    let traj = PolarFlight {
        ellipsoid: ell,
        lon0: lon_deg.to_radians(),
        h: 10_000.0,
        speed_at_pole: 250.0,
        t_pole: 900.0,
        north,
    };
    let incs = increments(&traj, &ell, 0.0, DT, N);
    let r = run(
        &traj,
        StrapdownConfig::default(),
        DT,
        N,
        Some(&incs),
        baro,
        SensorErrors::default(),
        200,
    );
    let e = r.last();
    println!(
        "polar lon {lon_deg}° north={north}: final horizontal {:.3} m (max {:.3}), heading {:.2e}°, jump ratio {:.6}",
        e.horizontal(),
        r.max_horizontal(),
        e.heading.to_degrees(),
        r.max_jump_ratio
    );
    assert!(e.horizontal() < 10.0, "{}", e.horizontal());
    // Continuity: every 1 s of solution moves like the truth (no jump at the pole).
    assert!(
        (r.max_jump_ratio - 1.0).abs() < 1e-3,
        "{}",
        r.max_jump_ratio
    );
    // The flight crossed the pole: 900 s after it the latitude is 90° − k·900 s again.
    let lat_deg = r.nav.lat().to_degrees().abs();
    let want_lat = 90.0 - (traj.rate() * 900.0).to_degrees();
    assert!((lat_deg - want_lat).abs() < 1e-4, "{lat_deg} vs {want_lat}");
    // True heading is 180° (North) / 0° (South) after the crossing.
    let want = if north { 180.0 } else { 0.0 };
    let d = ins_navmath::rotation::wrap_pi((r.nav.heading().to_degrees() - want).to_radians());
    assert!(d.abs() < 1e-3, "{}", d.to_degrees());
}

#[test]
fn across_north_pole() {
    fly(30.0, true, true);
}

#[test]
fn across_south_pole_height_held() {
    fly(-123.0, false, false);
}
