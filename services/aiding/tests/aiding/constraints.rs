//! Constraints without GNSS: ZUPT/ZARU on a stationary unit, the non-holonomic constraint in a
//! GNSS outage of a car, and the stationary detector on both kinds of motion.

use std::sync::OnceLock;

use ins_aiding::{MeasurementKind, state};

use crate::closed_loop;
use crate::harness::{RunResult, Scenario, Sim};
use crate::sim::{self, Grade, Truth, road};

const STILL_S: f64 = 300.0;

fn still() -> &'static Truth {
    static T: OnceLock<Truth> = OnceLock::new();
    T.get_or_init(|| sim::stationary(STILL_S))
}

fn still_run(zupt: bool) -> RunResult {
    let mut s = Scenario::gnss(Grade::Mems, STILL_S, 21);
    s.gnss_period = 0;
    s.zupt = zupt;
    Sim::new(s, still()).run()
}

#[test]
fn zupt_bounds_the_velocity_of_a_stationary_unit_and_zaru_finds_the_gyro_bias() {
    let (with, without) = std::thread::scope(|sc| {
        let h = sc.spawn(|| still_run(false));
        (still_run(true), h.join().unwrap())
    });
    // Without aiding a consumer unit's velocity error grows with the tilt its horizontal gyro
    // biases build up: δv ≈ g b_h t²/2 (ALGORITHMS.md "Error behaviour", well inside the
    // Schuler period; the tilt reaches 0.5 rad, so take half of it as the bound).
    let end = without.records.last().unwrap();
    let v_free = end.err.dv_enu.xy().norm();
    let b_h = without.truth_errors.gyro_bias.xy().norm();
    let v_physics = 9.81 * b_h * STILL_S * STILL_S / 2.0;
    // With ZUPT (σ 2 cm/s at 10 Hz) it stays at the centimetre level, inside its 3σ.
    let mut worst = 0.0f64;
    let mut outside = 0usize;
    let late: Vec<_> = with.records.iter().filter(|r| r.t > 10.0).collect();
    for r in &late {
        worst = worst.max(r.err.dv_enu.norm());
        for i in 0..3 {
            outside += usize::from(r.err.dv_enu[i].abs() > 3.0 * r.sigma[state::VEL + i]);
        }
    }
    let frac_out = outside as f64 / (3 * late.len()) as f64;
    let detected = with.stationary_samples as f64 / (STILL_S / sim::DT - 50.0);
    eprintln!(
        "stationary MEMS: |δv| after {STILL_S} s {v_free:.0} m/s free (g b t²/2 = {v_physics:.0}), max {worst:.4} m/s with ZUPT ({:.2} % outside 3σ); detector stationary {:.2} % of full windows; ZUPT used {}",
        100.0 * frac_out,
        100.0 * detected,
        with.counters.get(MeasurementKind::ZeroVelocity).used
    );
    assert!(v_free > 0.5 * v_physics, "{v_free} vs {v_physics}");
    assert!(worst < 0.05, "{worst}");
    assert!(frac_out < 0.01, "{frac_out}");
    assert!(detected > 0.99, "{detected}");
    // ZARU: the gyro biases (360 °/h) are estimated to within their 3σ, and the σ has come
    // down to the Kalman–Bucy steady state of a random walk (density q = 2σ_b²/τ) observed
    // with white noise of density R_c = (σ_zaru² + ARW²/T) T at interval T = 0.1 s:
    // P = √(q R_c), σ = (q R_c)^¼, 1/50 of the initial σ.
    let n = ins_aiding::ImuNoise::consumer_mems();
    let q = 2.0 * n.gyro_bias_instability.powi(2) / n.gyro_bias_correlation_time;
    let t = 10.0 * sim::DT;
    let r_c = (1e-4f64.powi(2) + n.angle_random_walk.powi(2) / t) * t;
    let steady = (q * r_c).powf(0.25);
    let est = with.sensor_estimate.gyro_bias;
    let truth = with.truth_errors.gyro_bias;
    for i in 0..3 {
        let s = with.final_sigma[state::GYRO_BIAS + i];
        let e = est[i] - truth[i];
        eprintln!(
            "ZARU gyro bias {i}: true {:+.3e} est {:+.3e} rad/s, err {:+.2} σ, σ {s:.2e} (steady state {steady:.2e})",
            truth[i],
            est[i],
            e / s
        );
        assert!(e.abs() <= 3.0 * s, "axis {i}");
        // The horizontal axes are also seen through the ZUPT's tilt, so at most the steady
        // state (and 10 % for the 300 s not being quite infinite).
        assert!(s < 1.1 * steady, "axis {i}: σ {s} vs {steady}");
    }
}

const NHC_OUTAGE: (f64, f64) = (300.0, 360.0);

fn car_run(nhc: bool) -> RunResult {
    let mut s = Scenario::gnss(Grade::Mems, NHC_OUTAGE.1, 31);
    s.outage = Some(NHC_OUTAGE);
    s.heading_from_motion = true;
    s.nhc_period = nhc.then_some(10);
    Sim::new(s, road()).run()
}

#[test]
fn nhc_reduces_the_outage_error_of_a_car() {
    let (with, without) = std::thread::scope(|sc| {
        let h = sc.spawn(|| car_run(false));
        (car_run(true), h.join().unwrap())
    });
    let horiz = |r: &RunResult| {
        let e = r.records.iter().rev().find(|x| x.in_outage).unwrap();
        assert!(e.t > NHC_OUTAGE.1 - 0.2);
        let sigma = e.sigma[state::POS].hypot(e.sigma[state::POS + 1]);
        (e.err.dr_enu.xy().norm(), sigma)
    };
    let (e_nhc, s_nhc) = horiz(&with);
    let (e_free, s_free) = horiz(&without);
    eprintln!(
        "MEMS car, 60 s outage: horizontal error {e_free:.2} m (σ {s_free:.2}) without NHC, {e_nhc:.2} m (σ {s_nhc:.2}) with NHC; NHC used {}",
        with.counters.get(MeasurementKind::NonHolonomic).used
    );
    assert!(e_nhc < 0.5 * e_free, "{e_nhc} vs {e_free}");
    // Both filters know it: the horizontal error is inside its 3σ (2D: 3σ per axis bounds
    // |e| by 3·hypot(σ_E, σ_N)).
    assert!(e_nhc <= 3.0 * s_nhc && e_free <= 3.0 * s_free);
    assert!(s_nhc < s_free);
}

#[test]
fn the_detector_never_calls_a_driving_car_stationary() {
    // The road drive vibrates (1 mm bumps at 7 Hz: |f| varies by ~1.4 m/s²) and turns.
    for grade in [Grade::Navigation, Grade::Tactical, Grade::Mems] {
        assert_eq!(closed_loop::run(grade).stationary_samples, 0, "{grade:?}");
    }
}
