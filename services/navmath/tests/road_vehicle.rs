//! A road vehicle for 30 min at 200 Hz (7–33 m/s, loops and turns, hills, 7 and 9.3 Hz angular
//! vibration of 0.01–0.03° on every axis, i.e. coning, and 1 mm bumps, i.e. sculling), with
//! baro height aiding from the true height: horizontal error < 1 m (issue #3). The first-order
//! algorithm must fail the same limit, which shows the run is sensitive to coning.

mod common;

use common::{SensorErrors, increments, run};
use ins_navmath::reference::RoadVehicle;
use ins_navmath::{ConingOrder, Ellipsoid, HeightMode, Mechanization, StrapdownConfig};

const DT: f64 = 0.005;
const N: usize = 360_000; // 30 min at 200 Hz

/// What a run must show: pass the 1 m limit, fail it, or stay under a looser bound.
#[derive(Clone, Copy)]
enum Expect {
    Pass,
    Fail,
    Below(f64),
}

fn drive(lat_deg: f64, lon_deg: f64, heading_deg: f64, configs: &[(StrapdownConfig, Expect)]) {
    let ell = configs[0].0.ellipsoid;
    let traj = RoadVehicle::standard(
        ell,
        lat_deg.to_radians(),
        lon_deg.to_radians(),
        250.0,
        heading_deg.to_radians(),
    );
    let incs = increments(&traj, &ell, 0.0, DT, N);
    for (cfg, must_pass) in configs {
        let r = run(
            &traj,
            *cfg,
            DT,
            N,
            Some(&incs),
            true,
            SensorErrors::default(),
            2000,
        );
        let e = r.last();
        println!(
            "road {lat_deg}° ψ0 {heading_deg}° {:?} {:?}: final horizontal {:.3} m, max {:.3} m, vertical {:.3e} m, heading {:.2e}°",
            cfg.mechanization,
            cfg.coning,
            e.horizontal(),
            r.max_horizontal(),
            e.pos_enu.z,
            e.heading.to_degrees()
        );
        assert_eq!(r.nav.height_mode(), HeightMode::Aided);
        match must_pass {
            Expect::Pass => {
                assert!(r.max_horizontal() < 1.0, "{}", r.max_horizontal());
                assert!(e.pos_enu.z.abs() < 1.0);
            }
            Expect::Fail => {
                assert!(
                    e.horizontal() > 1.0,
                    "unexpectedly passed: {}",
                    e.horizontal()
                );
            }
            Expect::Below(b) => assert!(r.max_horizontal() < *b, "{}", r.max_horizontal()),
        }
    }
}

fn cfg(mech: Mechanization, coning: ConingOrder) -> StrapdownConfig {
    StrapdownConfig {
        mechanization: mech,
        coning,
        ..Default::default()
    }
}

#[test]
fn road_vehicle_northern_site() {
    drive(
        55.75,
        37.6,
        20.0,
        &[
            (
                cfg(Mechanization::WanderAzimuth, ConingOrder::ThreeSample),
                Expect::Pass,
            ),
            (
                cfg(Mechanization::LocalLevel, ConingOrder::ThreeSample),
                Expect::Pass,
            ),
            // This vibration (three axes, 7 and 9.3 Hz, up to 90° phase) is harsh coning:
            // the two-sample residual θ₁θ₂x⁵/(60Δt) ≈ 4e-10 rad/s gives about 1 m in 30 min
            // (R δω (t − sin νt/ν) ≈ 6.4e6 · 4e-10 · 1150 s ≈ 3 m upper estimate).
            (
                cfg(Mechanization::WanderAzimuth, ConingOrder::TwoSample),
                Expect::Below(3.0),
            ),
            (
                cfg(Mechanization::WanderAzimuth, ConingOrder::FirstOrder),
                Expect::Fail,
            ),
        ],
    );
}

#[test]
fn road_vehicle_southern_site_heading_237_krasovsky() {
    let c = StrapdownConfig {
        ellipsoid: Ellipsoid::KRASOVSKY,
        ..cfg(Mechanization::WanderAzimuth, ConingOrder::ThreeSample)
    };
    drive(-33.9, 151.2, 237.0, &[(c, Expect::Pass)]);
}
