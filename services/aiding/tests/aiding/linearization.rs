//! The filter's error dynamics against the nonlinear mechanization: the difference of two
//! `ins_navmath::Strapdown` runs on the same exact road increments, one started with an error
//! or fed biased increments, must be what Φ predicts. This checks every block of F (including
//! the Earth-rate and transport-rate cross terms and the vertical gravity gradient) and its
//! signs, independently of how F was derived.

use ins_aiding::dynamics::{ErrorModel, system_matrix, transition};
use ins_aiding::{Correction, NavPoint};
use ins_navmath::reference::Increments;
use ins_navmath::{GravityModel, InitialState, Strapdown, StrapdownConfig};
use nalgebra::Vector3;

use crate::sim::{DT, ELL, TruthSample, nav_error, road, with_error};

const SECONDS: f64 = 100.0;

fn start(s: &TruthSample, e: &Correction) -> Strapdown {
    let (lat, lon, h, v_enu, q_bn) = with_error(s, e);
    let init = InitialState {
        t: 0.0,
        lat,
        lon,
        h,
        v_enu,
        q_bn,
        wander_angle: 0.0,
    };
    Strapdown::new(StrapdownConfig::default(), &init).expect("valid")
}

fn step(sd: &mut Strapdown, dth: Vector3<f64>, dv: Vector3<f64>) {
    let h = sd.h();
    sd.aid_height(h).expect("finite");
    sd.step(dth, dv, DT).expect("finite");
}

fn nav_point(sd: &Strapdown, seq: u64, inc: &Increments) -> NavPoint {
    let s = sd.solution();
    NavPoint {
        t: s.t,
        imu_seq: seq,
        dt: DT,
        lat: s.lat,
        lon: s.lon,
        h: s.h,
        v_enu: s.v_enu,
        q_bn: s.q_bn,
        f_b: inc.dv / DT,
        omega_b: inc.dtheta / DT,
    }
}

fn truth_of(n: &NavPoint) -> TruthSample {
    TruthSample {
        t: n.t,
        lat: n.lat,
        lon: n.lon,
        h: n.h,
        v_enu: n.v_enu,
        q_bn: n.q_bn,
        omega_eb_b: Vector3::zeros(),
    }
}

/// Runs the reference and the perturbed mechanization for [`SECONDS`] and propagates the
/// initial error with Φ (every sample, F at the reference); returns (actual, predicted).
fn propagate(e0: &Correction) -> (Correction, Correction) {
    let truth = road();
    let model = ErrorModel {
        ellipsoid: ELL,
        gravity: GravityModel::Somigliana,
        // The simulated sensor errors are constants.
        gyro_bias_tau: f64::INFINITY,
        accel_bias_tau: f64::INFINITY,
        scale_factors: true,
    };
    let s0 = truth.samples[0];
    let mut base = start(&s0, &Correction::default());
    let mut pert = start(&s0, e0);
    let mut x = e0.to_vector();
    let n = (SECONDS / DT).round() as usize;
    for k in 0..n {
        let inc = truth.incs[k];
        step(&mut base, inc.dtheta, inc.dv);
        // measured = (1 + s)·true + b·dt: the output's residual error is exactly e0's.
        let dth = inc.dtheta.component_mul(&e0.gyro_scale.add_scalar(1.0)) + e0.gyro_bias * DT;
        let dv = inc.dv.component_mul(&e0.accel_scale.add_scalar(1.0)) + e0.accel_bias * DT;
        step(&mut pert, dth, dv);
        // Every sample, F at the reference with the sample's own rates (the decimated
        // filter's block means are its own approximation, not the model's).
        let at = nav_point(&base, k as u64 + 1, &inc).linearization();
        x = transition(&system_matrix(&model, &at), DT) * x;
    }
    let b = nav_point(&base, n as u64, &truth.incs[n - 1]);
    let p = nav_point(&pert, n as u64, &truth.incs[n - 1]);
    (nav_error(&p, &truth_of(&b)), Correction::from_vector(&x))
}

#[test]
fn error_dynamics_match_the_nonlinear_mechanization() {
    let v = Vector3::new;
    let cases = [
        (
            "position",
            Correction {
                dr_enu: v(5.0, -3.0, 2.0),
                ..Default::default()
            },
        ),
        (
            "velocity",
            Correction {
                dv_enu: v(0.3, -0.2, 0.1),
                ..Default::default()
            },
        ),
        (
            "attitude",
            Correction {
                phi: v(1e-4, -2e-4, 1e-3),
                ..Default::default()
            },
        ),
        (
            "gyro bias",
            Correction {
                gyro_bias: v(1e-5, -2e-5, 3e-5),
                ..Default::default()
            },
        ),
        (
            "accel bias",
            Correction {
                accel_bias: v(1e-3, -2e-3, 1.5e-3),
                ..Default::default()
            },
        ),
        (
            "gyro scale",
            Correction {
                gyro_scale: v(1e-3, -2e-3, 1e-3),
                ..Default::default()
            },
        ),
        (
            "accel scale",
            Correction {
                accel_scale: v(1e-3, -1e-3, 2e-3),
                ..Default::default()
            },
        ),
    ];
    let results: Vec<_> = std::thread::scope(|s| {
        let hs: Vec<_> = cases
            .iter()
            .map(|(name, e)| s.spawn(move || (*name, propagate(e))))
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (name, (actual, pred)) in results {
        for (block, a, p) in [
            ("δr", actual.dr_enu, pred.dr_enu),
            ("δv", actual.dv_enu, pred.dv_enu),
            ("φ", actual.phi, pred.phi),
        ] {
            let rel = (a - p).norm() / a.norm();
            eprintln!(
                "{name:>11} after {SECONDS} s: {block} actual {:.4e}, linear model off by {rel:.2e}",
                a.norm()
            );
            assert!(rel < 0.01, "{name} {block}: actual {a:?} predicted {p:?}");
        }
    }
}
