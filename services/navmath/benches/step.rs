//! Cost of one mechanization step: a plain `Instant` loop over 2·10⁶ steps of 200 Hz
//! road-vehicle-like increments (precomputed, so only `Strapdown::step` is timed).
//! Run: `cargo bench -p ins-navmath --bench step`.

use ins_navmath::reference::{RoadVehicle, exact_increments, true_state};
use ins_navmath::{
    ConingOrder, Ellipsoid, InitialState, Mechanization, Strapdown, StrapdownConfig,
};
use std::hint::black_box;
use std::time::Instant;

fn main() {
    let ell = Ellipsoid::WGS84;
    let traj = RoadVehicle::standard(ell, 0.97, 0.6, 200.0, 0.3);
    let dt = 0.005;
    let distinct = 4000;
    let incs: Vec<_> = (0..distinct)
        .map(|k| exact_increments(&traj, k as f64 * dt, (k + 1) as f64 * dt, &ell))
        .collect();
    let st = true_state(&traj, 0.0, &ell);
    let init = InitialState {
        t: 0.0,
        lat: st.lat,
        lon: st.lon,
        h: st.h,
        v_enu: st.v_enu,
        q_bn: st.q_bn,
        wander_angle: 0.0,
    };
    let steps = 2_000_000;
    for (mech, coning) in [
        (Mechanization::WanderAzimuth, ConingOrder::ThreeSample),
        (Mechanization::WanderAzimuth, ConingOrder::TwoSample),
        (Mechanization::LocalLevel, ConingOrder::ThreeSample),
    ] {
        let cfg = StrapdownConfig {
            mechanization: mech,
            coning,
            ..Default::default()
        };
        let mut nav = Strapdown::new(cfg, &init).expect("valid initial state");
        let t0 = Instant::now();
        for k in 0..steps {
            let inc = &incs[k % distinct];
            if k % 4 == 0 {
                // Baro at 50 Hz, as a stage would feed it.
                nav.aid_height(200.0).expect("finite");
            }
            nav.step(black_box(inc.dtheta), black_box(inc.dv), dt)
                .expect("finite increments");
        }
        let ns = t0.elapsed().as_nanos() as f64 / steps as f64;
        black_box(nav.state());
        println!("{mech:?} {coning:?}: {ns:.0} ns/step over {steps} steps");
    }
}
