//! Sensor error models for both triads, named grade presets, and the stateful
//! [`ImuCorruptor`] that turns exact increments into measured ones.
//!
//! Per axis i of a triad (the calibration model of `ALGORITHMS.md`, lecture 22), for the true
//! increment x over an interval dt:
//!
//! ```text
//! y_i = (1 + δk_i) x_i + Σ_{j≠i} β_ij x_j + (δ_i + b_gm,i) dt + σ_w √dt · w
//! ```
//!
//! with bias δ, scale error δk, misalignment / non-orthogonality β, a first-order
//! Gauss–Markov bias b_gm (steady-state σ `bias_instability`, correlation time τ,
//! `b ← b e^{−dt/τ} + σ √(1 − e^{−2dt/τ}) w`, started from its stationary distribution) and
//! white noise of density σ_w (ARW in rad/√s, VRW in (m/s)/√s). Then saturation (each axis
//! of y/dt clamped to `range`, setting [`crate::status::SATURATED`]) and quantization to
//! multiples of `quantum` with the residual carried to the next sample, so quantization error
//! never accumulates.
//!
//! Unit conventions of the presets: µg and g mean multiples of the standard gravity
//! [`STANDARD_GRAVITY`]; ARW N [°/√h] gives σ_w = N·(π/180)/60 rad/√s; VRW [µg/√Hz] gives
//! σ_w = VRW·1e-6·g (m/s)/√s.
//!
//! Preset biases, scale errors and misalignments have exactly the magnitude of the grade's
//! [`GradeSpec`]; their signs are drawn per axis from the seed (deterministic).
//!
//! ```
//! use ins_driver::sensor::{Grade, ImuCorruptor, ImuErrors};
//!
//! let errors = ImuErrors::preset(Grade::Tactical, 42);
//! // errors.gyro.bias[i] is ±1 °/h in rad/s, errors.accel.bias[i] ±300 µg in m/s².
//! let mut imu = ImuCorruptor::new(errors, 42);
//! let m = imu.apply(0.01, [0.0; 3], [0.0, 0.0, 0.0981]);
//! assert_eq!(m.status, 0);
//! ```

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::record::status;

/// Standard gravity g₀ [m/s²], the unit of µg and g in specifications.
pub const STANDARD_GRAVITY: f64 = 9.80665;

const DEG_PER_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;

/// Error parameters of one triad (gyros: rad, rad/s; accelerometers: m/s, m/s²).
#[derive(Clone, Debug, PartialEq)]
pub struct TriadErrors {
    /// Constant bias δ per axis [rad/s or m/s²].
    pub bias: [f64; 3],
    /// Scale factor error δk per axis (dimensionless; 1e-6 = 1 ppm).
    pub scale_factor: [f64; 3],
    /// Misalignment / non-orthogonality β\[i\]\[j\]: sensitivity of axis i to input axis j
    /// (rad; the diagonal is ignored).
    pub misalignment: [[f64; 3]; 3],
    /// White noise density σ_w [rad/√s or (m/s)/√s]; per-sample σ = σ_w √dt.
    pub white_noise: f64,
    /// Gauss–Markov bias instability: steady-state σ [rad/s or m/s²]; 0 = none.
    pub bias_instability: f64,
    /// Gauss–Markov correlation time τ \[s\].
    pub correlation_time: f64,
    /// Increment quantum [rad or m/s]; 0 = no quantization.
    pub quantum: f64,
    /// Sensor range per axis [rad/s or m/s²]; `f64::INFINITY` = none.
    pub range: f64,
}

impl TriadErrors {
    /// A perfect triad: no error at all, infinite range.
    pub fn ideal() -> Self {
        Self {
            bias: [0.0; 3],
            scale_factor: [0.0; 3],
            misalignment: [[0.0; 3]; 3],
            white_noise: 0.0,
            bias_instability: 0.0,
            correlation_time: 1.0,
            quantum: 0.0,
            range: f64::INFINITY,
        }
    }

    /// The sensor matrix I + diag(δk) + β mapping true to measured increments.
    pub fn sensor_matrix(&self) -> [[f64; 3]; 3] {
        let mut m = [[0.0; 3]; 3];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, value) in row.iter_mut().enumerate() {
                *value = if i == j {
                    1.0 + self.scale_factor[i]
                } else {
                    self.misalignment[i][j]
                };
            }
        }
        m
    }
}

/// Error parameters of both triads.
#[derive(Clone, Debug, PartialEq)]
pub struct ImuErrors {
    /// Gyro triad (rad/s, rad).
    pub gyro: TriadErrors,
    /// Accelerometer triad (m/s², m/s).
    pub accel: TriadErrors,
}

/// Named sensor grades.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Grade {
    /// Navigation grade: 0.01 °/h, 50 µg.
    Navigation,
    /// Tactical grade: 1 °/h, 300 µg.
    Tactical,
    /// Consumer MEMS: 360 °/h (0.1 °/s), 5 mg.
    ConsumerMems,
}

/// A grade's specification, in datasheet units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GradeSpec {
    /// Gyro bias magnitude [°/h].
    pub gyro_bias_deg_per_h: f64,
    /// Angle random walk [°/√h].
    pub arw_deg_per_sqrt_h: f64,
    /// Gyro Gauss–Markov bias instability σ [°/h].
    pub gyro_bias_instability_deg_per_h: f64,
    /// Gyro bias correlation time \[s\].
    pub gyro_correlation_time_s: f64,
    /// Gyro scale factor error magnitude \[ppm\].
    pub gyro_scale_ppm: f64,
    /// Gyro misalignment magnitude \[µrad\].
    pub gyro_misalignment_urad: f64,
    /// Gyro increment quantum \[rad\].
    pub gyro_quantum_rad: f64,
    /// Gyro range [°/s].
    pub gyro_range_deg_per_s: f64,
    /// Accelerometer bias magnitude \[µg\].
    pub accel_bias_ug: f64,
    /// Velocity random walk [µg/√Hz].
    pub vrw_ug_per_sqrt_hz: f64,
    /// Accelerometer Gauss–Markov bias instability σ \[µg\].
    pub accel_bias_instability_ug: f64,
    /// Accelerometer bias correlation time \[s\].
    pub accel_correlation_time_s: f64,
    /// Accelerometer scale factor error magnitude \[ppm\].
    pub accel_scale_ppm: f64,
    /// Accelerometer misalignment magnitude \[µrad\].
    pub accel_misalignment_urad: f64,
    /// Accelerometer increment quantum [m/s].
    pub accel_quantum_mps: f64,
    /// Accelerometer range \[g\].
    pub accel_range_g: f64,
}

impl Grade {
    /// The grade's specification.
    ///
    /// | | navigation | tactical | consumer MEMS |
    /// |---|---|---|---|
    /// | gyro bias | 0.01 °/h | 1 °/h | 360 °/h |
    /// | ARW | 0.001 °/√h | 0.1 °/√h | 0.5 °/√h |
    /// | gyro bias instability (τ) | 0.003 °/h (3600 s) | 0.1 °/h (600 s) | 10 °/h (100 s) |
    /// | gyro scale / misalignment | 5 ppm / 5 µrad | 100 ppm / 100 µrad | 5000 ppm / 1000 µrad |
    /// | gyro quantum / range | 0.1″ (4.848e-7 rad) / 400 °/s | 1e-6 rad / 1000 °/s | 1e-5 rad / 2000 °/s |
    /// | accel bias | 50 µg | 300 µg | 5000 µg |
    /// | VRW | 10 µg/√Hz | 50 µg/√Hz | 150 µg/√Hz |
    /// | accel bias instability (τ) | 5 µg (3600 s) | 30 µg (600 s) | 100 µg (100 s) |
    /// | accel scale / misalignment | 20 ppm / 10 µrad | 300 ppm / 100 µrad | 3000 ppm / 1000 µrad |
    /// | accel quantum / range | 5e-5 m/s / 20 g | 1e-4 m/s / 30 g | 5e-5 m/s / 16 g |
    pub fn spec(self) -> GradeSpec {
        match self {
            Grade::Navigation => GradeSpec {
                gyro_bias_deg_per_h: 0.01,
                arw_deg_per_sqrt_h: 0.001,
                gyro_bias_instability_deg_per_h: 0.003,
                gyro_correlation_time_s: 3600.0,
                gyro_scale_ppm: 5.0,
                gyro_misalignment_urad: 5.0,
                gyro_quantum_rad: 0.1 / 3600.0 * std::f64::consts::PI / 180.0,
                gyro_range_deg_per_s: 400.0,
                accel_bias_ug: 50.0,
                vrw_ug_per_sqrt_hz: 10.0,
                accel_bias_instability_ug: 5.0,
                accel_correlation_time_s: 3600.0,
                accel_scale_ppm: 20.0,
                accel_misalignment_urad: 10.0,
                accel_quantum_mps: 5e-5,
                accel_range_g: 20.0,
            },
            Grade::Tactical => GradeSpec {
                gyro_bias_deg_per_h: 1.0,
                arw_deg_per_sqrt_h: 0.1,
                gyro_bias_instability_deg_per_h: 0.1,
                gyro_correlation_time_s: 600.0,
                gyro_scale_ppm: 100.0,
                gyro_misalignment_urad: 100.0,
                gyro_quantum_rad: 1e-6,
                gyro_range_deg_per_s: 1000.0,
                accel_bias_ug: 300.0,
                vrw_ug_per_sqrt_hz: 50.0,
                accel_bias_instability_ug: 30.0,
                accel_correlation_time_s: 600.0,
                accel_scale_ppm: 300.0,
                accel_misalignment_urad: 100.0,
                accel_quantum_mps: 1e-4,
                accel_range_g: 30.0,
            },
            Grade::ConsumerMems => GradeSpec {
                gyro_bias_deg_per_h: 360.0,
                arw_deg_per_sqrt_h: 0.5,
                gyro_bias_instability_deg_per_h: 10.0,
                gyro_correlation_time_s: 100.0,
                gyro_scale_ppm: 5000.0,
                gyro_misalignment_urad: 1000.0,
                gyro_quantum_rad: 1e-5,
                gyro_range_deg_per_s: 2000.0,
                accel_bias_ug: 5000.0,
                vrw_ug_per_sqrt_hz: 150.0,
                accel_bias_instability_ug: 100.0,
                accel_correlation_time_s: 100.0,
                accel_scale_ppm: 3000.0,
                accel_misalignment_urad: 1000.0,
                accel_quantum_mps: 5e-5,
                accel_range_g: 16.0,
            },
        }
    }
}

/// ARW [°/√h] to a white noise density [rad/√s].
pub fn arw_to_density(arw_deg_per_sqrt_h: f64) -> f64 {
    arw_deg_per_sqrt_h.to_radians() / 60.0
}

/// VRW [µg/√Hz] to a white noise density [(m/s)/√s].
pub fn vrw_to_density(vrw_ug_per_sqrt_hz: f64) -> f64 {
    vrw_ug_per_sqrt_hz * 1e-6 * STANDARD_GRAVITY
}

/// °/h to rad/s.
pub fn deg_per_h_to_rad_per_s(x: f64) -> f64 {
    x * DEG_PER_H
}

/// µg to m/s².
pub fn ug_to_mps2(x: f64) -> f64 {
    x * 1e-6 * STANDARD_GRAVITY
}

impl ImuErrors {
    /// No errors at all.
    pub fn ideal() -> Self {
        Self {
            gyro: TriadErrors::ideal(),
            accel: TriadErrors::ideal(),
        }
    }

    /// The preset of `grade`, with per-axis signs of bias, scale and misalignment drawn from
    /// `seed` (magnitudes exactly as in [`Grade::spec`]).
    pub fn preset(grade: Grade, seed: u64) -> Self {
        Self::from_spec(&grade.spec(), seed)
    }

    /// Realise a specification (see [`ImuErrors::preset`]).
    pub fn from_spec(spec: &GradeSpec, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Stream 0 draws the signs; the corruptor's noise uses stream 1 of the same seed.
        rng.set_stream(0);
        let mut sign = move || if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let mut triad = |bias: f64,
                         scale: f64,
                         mis: f64,
                         noise: f64,
                         instability: f64,
                         tau: f64,
                         quantum: f64,
                         range: f64| {
            let bias = [bias * sign(), bias * sign(), bias * sign()];
            let scale_factor = [scale * sign(), scale * sign(), scale * sign()];
            let mut misalignment = [[0.0; 3]; 3];
            for (i, row) in misalignment.iter_mut().enumerate() {
                for (j, value) in row.iter_mut().enumerate() {
                    if i != j {
                        *value = mis * sign();
                    }
                }
            }
            TriadErrors {
                bias,
                scale_factor,
                misalignment,
                white_noise: noise,
                bias_instability: instability,
                correlation_time: tau,
                quantum,
                range,
            }
        };
        let gyro = triad(
            deg_per_h_to_rad_per_s(spec.gyro_bias_deg_per_h),
            spec.gyro_scale_ppm * 1e-6,
            spec.gyro_misalignment_urad * 1e-6,
            arw_to_density(spec.arw_deg_per_sqrt_h),
            deg_per_h_to_rad_per_s(spec.gyro_bias_instability_deg_per_h),
            spec.gyro_correlation_time_s,
            spec.gyro_quantum_rad,
            spec.gyro_range_deg_per_s.to_radians(),
        );
        let accel = triad(
            ug_to_mps2(spec.accel_bias_ug),
            spec.accel_scale_ppm * 1e-6,
            spec.accel_misalignment_urad * 1e-6,
            vrw_to_density(spec.vrw_ug_per_sqrt_hz),
            ug_to_mps2(spec.accel_bias_instability_ug),
            spec.accel_correlation_time_s,
            spec.accel_quantum_mps,
            spec.accel_range_g * STANDARD_GRAVITY,
        );
        Self { gyro, accel }
    }

    /// Check the parameters are usable (finite, positive where needed); the message names the
    /// field.
    pub fn validate(&self) -> Result<(), String> {
        for (name, t) in [("gyro", &self.gyro), ("accel", &self.accel)] {
            let finite = t
                .bias
                .iter()
                .chain(&t.scale_factor)
                .chain(t.misalignment.iter().flatten());
            if finite.into_iter().any(|x| !x.is_finite()) {
                return Err(format!(
                    "{name}: bias, scale factor and misalignment must be finite"
                ));
            }
            let checks = [
                (
                    "white_noise",
                    t.white_noise,
                    t.white_noise >= 0.0 && t.white_noise.is_finite(),
                ),
                (
                    "bias_instability",
                    t.bias_instability,
                    t.bias_instability >= 0.0 && t.bias_instability.is_finite(),
                ),
                (
                    "correlation_time",
                    t.correlation_time,
                    t.correlation_time > 0.0 && !t.correlation_time.is_nan(),
                ),
                (
                    "quantum",
                    t.quantum,
                    t.quantum >= 0.0 && t.quantum.is_finite(),
                ),
                ("range", t.range, t.range > 0.0),
            ];
            for (field, value, ok) in checks {
                if !ok {
                    return Err(format!("{name}.{field} = {value} is out of its domain"));
                }
            }
        }
        Ok(())
    }
}

/// One measured sample from [`ImuCorruptor::apply`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measured {
    /// Measured Δθ \[rad\].
    pub dtheta: [f64; 3],
    /// Measured Δv [m/s].
    pub dv: [f64; 3],
    /// [`crate::status::SATURATED`] if any axis was clamped.
    pub status: u64,
}

/// Applies [`ImuErrors`] sample by sample; deterministic from its seed.
#[derive(Clone, Debug)]
pub struct ImuCorruptor {
    errors: ImuErrors,
    matrices: [[[f64; 3]; 3]; 2],
    rng: ChaCha8Rng,
    /// Gauss–Markov bias states, gyro then accel.
    markov: [[f64; 3]; 2],
    /// Quantization residuals, gyro then accel.
    residual: [[f64; 3]; 2],
}

impl ImuCorruptor {
    /// A corruptor with noise from `seed` (ChaCha8, stream 1; the preset signs use stream 0).
    pub fn new(errors: ImuErrors, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(1);
        let mut markov = [[0.0; 3]; 2];
        for (state, triad) in markov.iter_mut().zip([&errors.gyro, &errors.accel]) {
            for x in state.iter_mut() {
                let w: f64 = rng.sample(StandardNormal);
                *x = triad.bias_instability * w;
            }
        }
        Self {
            matrices: [errors.gyro.sensor_matrix(), errors.accel.sensor_matrix()],
            errors,
            rng,
            markov,
            residual: [[0.0; 3]; 2],
        }
    }

    /// The error parameters.
    pub fn errors(&self) -> &ImuErrors {
        &self.errors
    }

    /// Current total bias (constant + Gauss–Markov) of the gyros [rad/s] and accelerometers
    /// [m/s²], as applied to the last sample.
    pub fn current_bias(&self) -> ([f64; 3], [f64; 3]) {
        let total = |k: usize, t: &TriadErrors| [0, 1, 2].map(|i| t.bias[i] + self.markov[k][i]);
        (total(0, &self.errors.gyro), total(1, &self.errors.accel))
    }

    /// Measure the exact increments `dtheta` \[rad\], `dv` [m/s] over `dt` \[s\].
    pub fn apply(&mut self, dt: f64, dtheta: [f64; 3], dv: [f64; 3]) -> Measured {
        let mut flags = 0;
        let gyro = self.triad(0, dt, &dtheta, &mut flags);
        let accel = self.triad(1, dt, &dv, &mut flags);
        Measured {
            dtheta: gyro,
            dv: accel,
            status: flags,
        }
    }

    fn triad(&mut self, k: usize, dt: f64, x: &[f64; 3], flags: &mut u64) -> [f64; 3] {
        let t = if k == 0 {
            &self.errors.gyro
        } else {
            &self.errors.accel
        };
        let m = &self.matrices[k];
        let white = t.white_noise * dt.sqrt();
        let phi = (-dt / t.correlation_time).exp();
        let drive = t.bias_instability * (1.0 - phi * phi).max(0.0).sqrt();
        let limit = t.range * dt;
        let mut y = [0.0; 3];
        for i in 0..3 {
            if t.bias_instability > 0.0 {
                let w: f64 = self.rng.sample(StandardNormal);
                self.markov[k][i] = phi * self.markov[k][i] + drive * w;
            }
            let mut v = m[i][0] * x[0]
                + m[i][1] * x[1]
                + m[i][2] * x[2]
                + (t.bias[i] + self.markov[k][i]) * dt;
            if white > 0.0 {
                let w: f64 = self.rng.sample(StandardNormal);
                v += white * w;
            }
            if v.abs() > limit {
                v = limit.copysign(v);
                *flags |= status::SATURATED;
            }
            if t.quantum > 0.0 {
                let acc = self.residual[k][i] + v;
                let out = (acc / t.quantum).round() * t.quantum;
                self.residual[k][i] = acc - out;
                v = out;
            }
            y[i] = v;
        }
        y
    }
}
