//! Presets measured back from long simulated stationary runs: biases, noise densities,
//! Gauss–Markov bias instability, quantization and saturation.

use ins_driver::sensor::{Grade, ImuErrors, TriadErrors};
use ins_driver::sim::{SimConfig, Simulator};
use ins_driver::status;
use ins_navmath::rotation::Euler;

const DEG_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;
const G0: f64 = 9.80665;

/// Stated magnitudes (°/h, µg, °/√h, µg/√Hz) from the issue and the preset table.
fn stated(grade: Grade) -> (f64, f64, f64, f64) {
    match grade {
        Grade::Navigation => (0.01, 50.0, 0.001, 10.0),
        Grade::Tactical => (1.0, 300.0, 0.1, 50.0),
        Grade::ConsumerMems => (360.0, 5000.0, 0.5, 150.0),
    }
}

fn site() -> (f64, f64, f64) {
    (45f64.to_radians(), 10f64.to_radians(), 100.0)
}

fn attitude() -> Euler {
    Euler::from_degrees(1.0, -2.0, 30.0)
}

fn sim(errors: ImuErrors, rate_hz: f64, duration_s: f64, seed: u64) -> Simulator {
    let config = SimConfig {
        rate_hz,
        duration_s,
        errors,
        seed,
    };
    Simulator::stationary(site(), attitude(), config).unwrap()
}

fn mul(m: &[[f64; 3]; 3], x: &[f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| m[i][0] * x[0] + m[i][1] * x[1] + m[i][2] * x[2])
}

#[test]
fn preset_biases_have_the_stated_magnitudes() {
    for grade in [Grade::Navigation, Grade::Tactical, Grade::ConsumerMems] {
        let (bg, ba, _, _) = stated(grade);
        let e = ImuErrors::preset(grade, 11);
        for i in 0..3 {
            assert!((e.gyro.bias[i].abs() - bg * DEG_H).abs() < 1e-12 * bg * DEG_H);
            assert!((e.accel.bias[i].abs() - ba * 1e-6 * G0).abs() < 1e-12 * ba * 1e-6 * G0);
        }
        // Deterministic from the seed, and the seed matters.
        assert_eq!(ImuErrors::preset(grade, 11), e);
        let signs = |e: &ImuErrors| {
            e.gyro
                .bias
                .iter()
                .chain(&e.accel.bias)
                .map(|b| b > &0.0)
                .collect::<Vec<_>>()
        };
        assert!((0..20).any(|s| signs(&ImuErrors::preset(grade, s)) != signs(&e)));
    }
}

/// Mean measured rate and specific force minus what the sensor model maps the truth to
/// (M·x), over a long run: the bias. The mean of white noise over T is σ_w/√T, so the run is
/// long enough that 3σ of that is within 5 % of the bias.
#[test]
fn preset_biases_measured_back() {
    for grade in [Grade::Navigation, Grade::Tactical, Grade::ConsumerMems] {
        let (bg, ba, arw, vrw) = stated(grade);
        let mut errors = ImuErrors::preset(grade, 3);
        // The Gauss–Markov part is tested on its own below.
        errors.gyro.bias_instability = 0.0;
        errors.accel.bias_instability = 0.0;
        let sigma_w = arw.to_radians() / 60.0;
        let t_gyro = (3.0 * sigma_w / (0.05 * bg * DEG_H)).powi(2);
        let duration = t_gyro.max(600.0);
        let rate = 50.0;
        let mut s = sim(errors.clone(), rate, duration, 5);
        let (w_true, f_true, _) = s.exact_sample(1);
        let n = s.len() as f64;
        let (mut sw, mut sf) = ([0.0; 3], [0.0; 3]);
        for (imu, _) in s.by_ref() {
            for i in 0..3 {
                sw[i] += imu.dtheta[i];
                sf[i] += imu.dv[i];
            }
        }
        let dt = 1.0 / rate;
        let mw = mul(&errors.gyro.sensor_matrix(), &w_true);
        let mf = mul(&errors.accel.sensor_matrix(), &f_true);
        let t = n * dt;
        let sigma_v = vrw * 1e-6 * G0;
        for i in 0..3 {
            let gyro_bias = (sw[i] - mw[i] * n) / t;
            let accel_bias = (sf[i] - mf[i] * n) / t;
            let bg_i = errors.gyro.bias[i];
            let ba_i = errors.accel.bias[i];
            println!(
                "{grade:?} axis {i}: gyro bias {:.5} °/h (set {:.5}), accel bias {:.3} µg (set {:.3}), run {:.1} h",
                gyro_bias / DEG_H,
                bg_i / DEG_H,
                accel_bias / G0 * 1e6,
                ba_i / G0 * 1e6,
                t / 3600.0
            );
            assert!(
                (gyro_bias - bg_i).abs() < 0.05 * bg_i.abs(),
                "{grade:?} gyro {i}: {} °/h vs {} °/h",
                gyro_bias / DEG_H,
                bg_i / DEG_H
            );
            // Accelerometer: 4σ of the white-noise mean, far below 1 %.
            assert!(4.0 * sigma_v / t.sqrt() < 0.01 * ba * 1e-6 * G0);
            assert!(
                (accel_bias - ba_i).abs() < 0.01 * ba_i.abs(),
                "{grade:?} accel {i}: {} µg vs {} µg",
                accel_bias / G0 * 1e6,
                ba_i / G0 * 1e6
            );
        }
    }
}

/// Allan deviation at τ from per-sample values y (non-overlapping clusters of m samples).
fn allan(y: &[f64], m: usize) -> f64 {
    let means: Vec<f64> = y
        .chunks_exact(m)
        .map(|c| c.iter().sum::<f64>() / m as f64)
        .collect();
    let d: f64 = means.windows(2).map(|w| (w[1] - w[0]).powi(2)).sum();
    (0.5 * d / (means.len() - 1) as f64).sqrt()
}

/// White noise density N gives an Allan deviation N/√τ. Quantization is switched off here
/// (its Allan deviation √3·q/τ dominates at 1 s for the navigation-grade gyro, as on a real
/// ring-laser gyro); everything else of the preset stays on.
#[test]
fn preset_noise_densities_measured_back() {
    for grade in [Grade::Navigation, Grade::Tactical, Grade::ConsumerMems] {
        let (_, _, arw, vrw) = stated(grade);
        let mut errors = ImuErrors::preset(grade, 8);
        errors.gyro.quantum = 0.0;
        errors.accel.quantum = 0.0;
        let rate = 100.0;
        let s = sim(errors, rate, 3600.0, 9);
        let mut w: [Vec<f64>; 3] = Default::default();
        let mut f: [Vec<f64>; 3] = Default::default();
        for (imu, _) in s {
            for i in 0..3 {
                w[i].push(imu.dtheta[i] * rate);
                f[i].push(imu.dv[i] * rate);
            }
        }
        let n_gyro = arw.to_radians() / 60.0; // rad/√s
        let n_accel = vrw * 1e-6 * G0; // (m/s)/√s
        for i in 0..3 {
            // τ = 1 s: ADEV = N / √1.
            let ag = allan(&w[i], 100);
            let aa = allan(&f[i], 100);
            println!(
                "{grade:?} axis {i}: ARW {:.5} °/√h (spec {arw}), VRW {:.3} µg/√Hz (spec {vrw})",
                ag.to_degrees() * 60.0,
                aa / G0 * 1e6
            );
            assert!(
                (ag / n_gyro - 1.0).abs() < 0.1,
                "{grade:?} gyro {i}: ADEV(1 s) {ag} vs {n_gyro}"
            );
            assert!(
                (aa / n_accel - 1.0).abs() < 0.1,
                "{grade:?} accel {i}: ADEV(1 s) {aa} vs {n_accel}"
            );
        }
    }
}

/// The Gauss–Markov bias has the stated steady-state σ and an autocorrelation e^{−1} at the
/// correlation time (read from the truth's total bias minus the constant bias).
#[test]
fn gauss_markov_bias_instability() {
    let mut errors = ImuErrors::ideal();
    let sigma = 10.0 * DEG_H;
    let tau = 100.0;
    errors.gyro = TriadErrors {
        bias_instability: sigma,
        correlation_time: tau,
        ..TriadErrors::ideal()
    };
    let s = sim(errors, 50.0, 40_000.0, 4);
    let mut b: [Vec<f64>; 3] = Default::default();
    for (imu, truth) in s {
        if imu.seq % 50 == 0 {
            for (axis, bias) in b.iter_mut().zip(truth.gyro_bias) {
                axis.push(bias);
            }
        }
    }
    let lag = tau as usize; // 1 s spacing
    let (mut var, mut cov) = (0.0, 0.0);
    let mut n = 0.0;
    for x in &b {
        let m = x.iter().sum::<f64>() / x.len() as f64;
        var += x.iter().map(|v| (v - m).powi(2)).sum::<f64>();
        cov += x
            .windows(lag + 1)
            .map(|w| (w[0] - m) * (w[lag] - m))
            .sum::<f64>();
        n += x.len() as f64;
    }
    let std = (var / n).sqrt();
    let rho = cov / var;
    println!(
        "Gauss–Markov: σ {:.3} °/h (set 10), ρ(τ) {rho:.3} (e⁻¹ = 0.368)",
        std / DEG_H
    );
    // 3 axes × 400 correlation times: σ within ~5 %, ρ within ~0.05 (1σ); allow 3σ.
    assert!(
        (std / sigma - 1.0).abs() < 0.15,
        "σ {} vs {}",
        std / DEG_H,
        sigma / DEG_H
    );
    assert!((rho - (-1f64).exp()).abs() < 0.15, "ρ(τ) = {rho}");
}

#[test]
fn quantization_keeps_the_residual() {
    let mut errors = ImuErrors::ideal();
    errors.gyro.quantum = 1e-6;
    errors.accel.quantum = 1e-3;
    let mut s = sim(errors, 100.0, 10.0, 1);
    let (w, f, _) = s.exact_sample(1);
    let (mut sw, mut sf, mut n) = ([0.0; 3], [0.0; 3], 0.0);
    for (imu, _) in s.by_ref() {
        n += 1.0;
        for i in 0..3 {
            let c = imu.dtheta[i] / 1e-6;
            assert!((c - c.round()).abs() < 1e-6);
            sw[i] += imu.dtheta[i];
            sf[i] += imu.dv[i];
            // The accumulated output is within half a quantum of the accumulated truth.
            assert!((sw[i] - w[i] * n).abs() <= 0.5e-6 * (1.0 + 1e-6));
            assert!((sf[i] - f[i] * n).abs() <= 0.5e-3 * (1.0 + 1e-6));
        }
    }
}

#[test]
fn saturation_clamps_and_flags() {
    let mut errors = ImuErrors::ideal();
    errors.accel.range = 5.0; // below gravity: the up axis saturates
    let mut s = sim(errors, 200.0, 1.0, 1);
    let (imu, _) = s.next_sample().unwrap();
    assert!(imu.has(status::SATURATED));
    assert!((imu.dv[2] - 5.0 / 200.0).abs() < 1e-15);
    let (imu, _) = sim(ImuErrors::ideal(), 200.0, 1.0, 1)
        .next_sample()
        .unwrap();
    assert_eq!(imu.status, 0);
}
