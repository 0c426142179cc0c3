//! Closed-loop GNSS/INS on the road drive, for every grade: filter consistency, bias
//! convergence, a GNSS outage, the innovation gate, delayed feedback and a bit-exact resume.

use std::sync::OnceLock;

use ins_aiding::{AidedFilter, AidedFilterState, MeasurementKind, UpdateOutcome, state};

use crate::harness::{Record, RunResult, Scenario, Sim};
use crate::sim::{Grade, road};

/// GNSS off for the last minute of the 600 s drive.
const OUTAGE: (f64, f64) = (540.0, 600.0);
/// The sample whose position fix is a 50 σ outlier (t = 300 s).
const OUTLIER_AT: u64 = 30_000;

fn scenario(grade: Grade) -> Scenario {
    let mut s = Scenario::gnss(grade, 600.0, 11 + grade as u64);
    s.outage = Some(OUTAGE);
    s.outlier_at = Some(OUTLIER_AT);
    // A consumer unit cannot gyrocompass: its heading comes from the course over ground.
    s.heading_from_motion = grade == Grade::Mems;
    s
}

/// The 600 s run of a grade (computed once per test binary).
pub fn run(grade: Grade) -> &'static RunResult {
    static R: [OnceLock<RunResult>; 3] = [OnceLock::new(), OnceLock::new(), OnceLock::new()];
    R[grade as usize].get_or_init(|| Sim::new(scenario(grade), road()).run())
}

const GRADES: [Grade; 3] = [Grade::Navigation, Grade::Tactical, Grade::Mems];

/// Fraction of (record, axis) pairs with |error| ≤ 3σ for the state block at `first`.
fn inside_3sigma(records: &[Record], first: usize, pick: impl Fn(&Record) -> [f64; 3]) -> f64 {
    let mut inside = 0usize;
    let mut total = 0usize;
    for r in records.iter().filter(|r| r.t >= 1.0) {
        let e = pick(r);
        for (i, e) in e.iter().enumerate() {
            total += 1;
            inside += usize::from(e.abs() <= 3.0 * r.sigma[first + i]);
        }
    }
    inside as f64 / total as f64
}

#[test]
fn position_error_is_inside_three_sigma_for_every_grade() {
    for grade in GRADES {
        let r = run(grade);
        let pos = inside_3sigma(&r.records, state::POS, |r| r.err.dr_enu.into());
        let vel = inside_3sigma(&r.records, state::VEL, |r| r.err.dv_enu.into());
        let att = inside_3sigma(&r.records, state::ATT, |r| r.err.phi.into());
        let c = r.counters.get(MeasurementKind::GnssPosition);
        let mean_nis = c.nis_sum / c.used as f64;
        let rms: f64 = (r
            .records
            .iter()
            .filter(|x| !x.in_outage && x.t > 60.0)
            .map(|x| x.err.dr_enu.norm_squared())
            .sum::<f64>()
            / r.records.len() as f64)
            .sqrt();
        eprintln!(
            "{grade:?}: inside 3σ: position {:.4}, velocity {:.4}, attitude {:.4}; mean NIS {mean_nis:.2} (3 expected); 3D position RMS with GNSS {rms:.3} m; {} records",
            pos,
            vel,
            att,
            r.records.len()
        );
        assert!(pos >= 0.99, "{grade:?}: position inside 3σ only {pos}");
        // A consistent filter's NIS has mean dim z = 3; the χ² (3·n dof) mean of n ≈ 540
        // updates is within ±0.4 of it with 99.9 % probability.
        assert!(
            (mean_nis - 3.0).abs() < 0.6,
            "{grade:?}: mean NIS {mean_nis}"
        );
    }
}

#[test]
fn position_error_is_inside_three_sigma_with_10_hz_gnss() {
    let run10 = |grade: Grade| {
        let mut s = Scenario::gnss(grade, 300.0, 41 + grade as u64);
        s.gnss_period = 10;
        s.heading_from_motion = grade == Grade::Mems;
        Sim::new(s, road()).run()
    };
    let (tactical, mems) = std::thread::scope(|sc| {
        let h = sc.spawn(|| run10(Grade::Mems));
        (run10(Grade::Tactical), h.join().unwrap())
    });
    for (grade, r) in [(Grade::Tactical, tactical), (Grade::Mems, mems)] {
        let pos = inside_3sigma(&r.records, state::POS, |r| r.err.dr_enu.into());
        let c = r.counters.get(MeasurementKind::GnssPosition);
        let mean_nis = c.nis_sum / c.used as f64;
        eprintln!(
            "{grade:?}, GNSS 10 Hz: position inside 3σ {pos:.4}, mean NIS {mean_nis:.2} over {} fixes, final σ_E {:.3} m",
            c.used,
            r.final_sigma[state::POS]
        );
        assert!(pos >= 0.99, "{grade:?}: {pos}");
        // n ≈ 3000 updates of 3 dof: the mean is within ±0.15 of 3 at 99.9 %.
        assert!(
            (mean_nis - 3.0).abs() < 0.3,
            "{grade:?}: mean NIS {mean_nis}"
        );
    }
}

#[test]
fn estimated_biases_converge_within_three_sigma() {
    for grade in GRADES {
        let r = run(grade);
        let e = &r.sensor_estimate;
        let t = &r.truth_errors;
        for (name, first, est, truth) in [
            ("gyro bias", state::GYRO_BIAS, e.gyro_bias, t.gyro_bias),
            ("accel bias", state::ACCEL_BIAS, e.accel_bias, t.accel_bias),
        ] {
            for i in 0..3 {
                let (s0, s1) = (r.initial_sigma[first + i], r.final_sigma[first + i]);
                let err = est[i] - truth[i];
                eprintln!(
                    "{grade:?} {name} {i}: true {:+.3e} est {:+.3e} err {:+.2e} = {:+.2} σ; σ {s0:.2e} → {s1:.2e}",
                    truth[i],
                    est[i],
                    err,
                    err / s1
                );
                assert!(err.abs() <= 3.0 * s1, "{grade:?} {name} {i}");
            }
        }
    }
    // The observable ones must have been observed, not only be inside a wide σ. Tactical and
    // consumer units: every accelerometer bias (the vertical one through the height, the
    // horizontal ones once the drive has turned, separating them from the tilt) and the
    // horizontal gyro biases (through the tilt's velocity error); the consumer unit also its
    // vertical gyro bias (its heading drift of 0.1 °/s is seen through the accelerations).
    // The navigation unit's biases (0.01 °/h, 50 µg) are below what 1 m GNSS resolves in
    // ten minutes, except the vertical accelerometer's.
    let shrink = |grade: Grade, idx: &[usize]| {
        let r = run(grade);
        for &i in idx {
            let ratio = r.final_sigma[i] / r.initial_sigma[i];
            assert!(ratio < 0.5, "{grade:?} state {i}: σ ratio {ratio}");
        }
    };
    let (g, a) = (state::GYRO_BIAS, state::ACCEL_BIAS);
    shrink(Grade::Tactical, &[g, g + 1, a, a + 1, a + 2]);
    shrink(Grade::Mems, &[g, g + 1, g + 2, a, a + 1, a + 2]);
    shrink(Grade::Navigation, &[a + 2]);
}

#[test]
fn gnss_outage_error_is_within_the_predicted_three_sigma() {
    let r = run(Grade::Tactical);
    let before = r
        .records
        .iter()
        .rev()
        .find(|x| x.t < OUTAGE.0)
        .expect("records before the outage");
    let end = r
        .records
        .iter()
        .rev()
        .find(|x| x.in_outage)
        .expect("records");
    assert!(end.t > OUTAGE.1 - 0.2, "{}", end.t);
    for i in 0..3 {
        let (e, s) = (end.err.dr_enu[i], end.sigma[state::POS + i]);
        eprintln!(
            "outage axis {i}: error {e:+.3} m, σ {:.3} → {s:.3} m ({:+.2} σ)",
            before.sigma[state::POS + i],
            e / s
        );
        assert!(e.abs() <= 3.0 * s, "axis {i}: {e} vs 3σ {}", 3.0 * s);
    }
    // The outage matters: the horizontal σ has grown well beyond its aided value.
    let growth = end.sigma[state::POS] / before.sigma[state::POS];
    assert!(growth > 2.0, "σ growth {growth}");
}

#[test]
fn gate_rejects_a_fifty_sigma_outlier_and_counts_it() {
    for grade in GRADES {
        let r = run(grade);
        let Some(UpdateOutcome::Rejected { nis, bound }) = r.outlier else {
            panic!("{grade:?}: outlier outcome {:?}", r.outlier)
        };
        let c = r.counters.get(MeasurementKind::GnssPosition);
        eprintln!(
            "{grade:?}: outlier NIS {nis:.0} > {bound:.2}; position fixes used {}, gated {}",
            c.used, c.rejected_gate
        );
        // 50 σ on one axis: NIS ≈ 50² (± the 1 σ noise of that axis: 2·50·3 at 3 σ).
        assert!((nis - 2500.0).abs() < 400.0, "{nis}");
        assert!(c.rejected_gate >= 1);
        // The 99.9 % gate rejects about 1 ‰ of the ~540 good fixes: a handful at most.
        assert!(c.rejected_gate <= 4, "{}", c.rejected_gate);
    }
}

/// Tactical, 300 s, GNSS 1 Hz, NHC at 10 Hz, every sample propagated.
fn lag_scenario(lag: u64) -> Scenario {
    let mut s = Scenario::gnss(Grade::Tactical, 300.0, 5);
    s.filter.decimation = 1;
    s.filter.feedback_lag = lag;
    s.nhc_period = Some(10);
    s
}

#[test]
fn delayed_feedback_gives_the_same_navigation_as_immediate() {
    let (a, b) = std::thread::scope(|sc| {
        let h = sc.spawn(|| Sim::new(lag_scenario(64), road()).run());
        (Sim::new(lag_scenario(0), road()).run(), h.join().unwrap())
    });
    assert_eq!(a.records.len(), b.records.len());
    let mut worst = 0.0f64;
    let mut worst_att = 0.0f64;
    let mut sigma_min = f64::MAX;
    for (x, y) in a.records.iter().zip(&b.records) {
        assert_eq!(x.t, y.t);
        worst = worst.max((x.err.dr_enu - y.err.dr_enu).norm());
        worst_att = worst_att.max((x.err.phi - y.err.phi).norm());
        if x.t > 10.0 {
            sigma_min = sigma_min.min(x.sigma[state::POS]);
        }
    }
    let n64 = b.feedback.len();
    eprintln!(
        "D = 64 vs D = 0: max position difference {worst:.2e} m, attitude {worst_att:.2e} rad over {} records ({n64} corrections); smallest position σ {sigma_min:.3} m",
        a.records.len()
    );
    // "The same" against what the filter can resolve: a thousandth of its smallest σ.
    assert!(worst < 1e-3 * sigma_min, "{worst}");
    assert_eq!(a.feedback.len(), n64);
}

#[test]
fn a_restored_filter_continues_bit_exactly() {
    let mut s = lag_scenario(64);
    s.duration_s = 120.0;
    let mut sim = Sim::new(s, road());
    for _ in 0..6_000 {
        sim.step();
    }
    // Checkpoint: serialize the filter's state (bincode), restore it into a copy of the loop.
    let cfg = bincode::config::standard();
    let bytes = bincode::serde::encode_to_vec(sim.af.state(), cfg).expect("encode");
    let (state, _): (AidedFilterState, usize) =
        bincode::serde::decode_from_slice(&bytes, cfg).expect("decode");
    let mut restored = sim.clone();
    restored.af = AidedFilter::from_state(sim.scenario.filter, state).expect("config");
    let n0 = sim.result.feedback.len();
    let (a, b) = (sim.run(), restored.run());
    assert!(a.feedback.len() > n0 + 50, "{} {n0}", a.feedback.len());
    let words = |r: &RunResult| -> Vec<u64> {
        r.feedback
            .iter()
            .flat_map(|f| {
                f.correction
                    .to_vector()
                    .iter()
                    .map(|x| x.to_bits())
                    .collect::<Vec<_>>()
            })
            .chain(r.final_sigma.iter().map(|x| x.to_bits()))
            .collect()
    };
    assert_eq!(words(&a), words(&b));
    eprintln!(
        "resume: {} bytes of state, {} corrections after the checkpoint identical",
        bytes.len(),
        a.feedback.len() - n0
    );
}

#[test]
fn scale_factor_states_estimate_the_simulated_scale_errors() {
    // Consumer MEMS with its scale errors (5000 ppm gyro, 3000 ppm accelerometer) and the
    // scale-factor states on. The z-gyro scale error shows in every heading change (0.5 % of
    // it); the accelerometer's z scale error only in sum with the z bias (f_z ≈ g), so that
    // one must stay inside its σ without shrinking much.
    let mut s = scenario(Grade::Mems);
    s.outage = None;
    s.outlier_at = None;
    s.scale_errors = true;
    s.filter.scale_factors = true;
    s.seed = 77;
    let r = Sim::new(s, road()).run();
    let pos = inside_3sigma(&r.records, state::POS, |r| r.err.dr_enu.into());
    eprintln!("MEMS with scale factors: position inside 3σ {pos:.4}");
    assert!(pos >= 0.99, "{pos}");
    let e = &r.sensor_estimate;
    let t = &r.truth_errors;
    for (name, first, est, truth) in [
        ("gyro scale", state::GYRO_SCALE, e.gyro_scale, t.gyro_scale),
        (
            "accel scale",
            state::ACCEL_SCALE,
            e.accel_scale,
            t.accel_scale,
        ),
        ("gyro bias", state::GYRO_BIAS, e.gyro_bias, t.gyro_bias),
        ("accel bias", state::ACCEL_BIAS, e.accel_bias, t.accel_bias),
    ] {
        for i in 0..3 {
            let (s0, s1) = (r.initial_sigma[first + i], r.final_sigma[first + i]);
            let err = est[i] - truth[i];
            eprintln!(
                "{name} {i}: true {:+.3e} est {:+.3e} err {:+.2} σ; σ {s0:.2e} → {s1:.2e}",
                truth[i],
                est[i],
                err / s1
            );
            assert!(err.abs() <= 3.0 * s1, "{name} {i}");
        }
    }
    // Observed, not only inside a wide σ: the z-gyro scale through the turns (partly
    // confounded with the wandering z-gyro bias, as the turn rate changes slowly), the
    // horizontal accelerometer scales through the accelerations of the speed changes.
    for i in [
        state::GYRO_SCALE + 2,
        state::ACCEL_SCALE,
        state::ACCEL_SCALE + 1,
    ] {
        let ratio = r.final_sigma[i] / r.initial_sigma[i];
        assert!(ratio < 0.6, "state {i}: σ ratio {ratio}");
    }
}
