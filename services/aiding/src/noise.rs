//! IMU noise figures for the filter's process model, with presets per sensor grade.
//!
//! Everything in [`ImuNoise`] is SI: white-noise densities in rad/√s and (m/s)/√s, biases in
//! rad/s and m/s², scale factors dimensionless. [`Datasheet`] holds the same figures in
//! datasheet units (°/√h, µg/√Hz or m/s/√h, °/h, µg, ppm, s) and converts them with the
//! simulator's conventions (`services/driver/src/sensor.rs`, module docs): ARW N [°/√h] is
//! N·(π/180)/60 rad/√s, VRW [µg/√Hz] is VRW·10⁻⁶·g₀ (m/s)/√s, 1 m/s/√h is 1/60 (m/s)/√s,
//! µg is 10⁻⁶·g₀ with the standard gravity g₀ = [`STANDARD_GRAVITY`].
//!
//! Process model of a bias: first-order Gauss–Markov ḃ = −b/τ + w with the driving noise
//! density 2σ²/τ (σ the steady-state "bias instability"), plus an optional explicit random walk;
//! τ = ∞ makes it a pure random walk (or a random constant without one). The initial σ of a
//! bias is the grade's turn-on bias magnitude, which the filter must estimate; how one state
//! carries both is [`crate::BiasProcess`].

use serde::{Deserialize, Serialize};

/// Standard gravity g₀ [m/s²], the unit of µg in specifications.
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// °/h in rad/s.
pub const DEG_PER_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;

/// The noise and error figures of an IMU, SI units (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuNoise {
    /// Angle random walk: gyro white-noise density [rad/√s].
    pub angle_random_walk: f64,
    /// Angle random walk about Up [rad/√s] when it differs from the tilt axes' (the z gyro
    /// of a land vehicle sees much less vibration than its horizontal ones); 0 (the default):
    /// [`ImuNoise::angle_random_walk`]. The process noise is diagonal in ENU, so this is the
    /// z gyro's for a level body (an approximation of the order of the tilt otherwise).
    #[serde(default)]
    pub vertical_angle_random_walk: f64,
    /// Velocity random walk: accelerometer white-noise density [(m/s)/√s].
    pub velocity_random_walk: f64,
    /// Gyro bias instability: Gauss–Markov steady-state σ [rad/s].
    pub gyro_bias_instability: f64,
    /// Gyro bias correlation time τ \[s\] (`f64::INFINITY`: no decay).
    pub gyro_bias_correlation_time: f64,
    /// Extra gyro bias random walk [(rad/s)/√s] (0: none).
    pub gyro_bias_random_walk: f64,
    /// Accelerometer bias instability: Gauss–Markov steady-state σ [m/s²].
    pub accel_bias_instability: f64,
    /// Accelerometer bias correlation time τ \[s\] (`f64::INFINITY`: no decay).
    pub accel_bias_correlation_time: f64,
    /// Extra accelerometer bias random walk [(m/s²)/√s] (0: none).
    pub accel_bias_random_walk: f64,
    /// Initial (turn-on) gyro bias σ [rad/s]: the grade's bias magnitude.
    pub gyro_bias_initial: f64,
    /// Initial (turn-on) accelerometer bias σ [m/s²]: the grade's bias magnitude.
    pub accel_bias_initial: f64,
    /// Initial gyro scale-factor error σ (dimensionless; 1e-6 = 1 ppm).
    pub gyro_scale_initial: f64,
    /// Initial accelerometer scale-factor error σ (dimensionless).
    pub accel_scale_initial: f64,
    /// Gyro scale-factor random walk [1/√s] (0: a random constant).
    pub gyro_scale_random_walk: f64,
    /// Accelerometer scale-factor random walk [1/√s] (0: a random constant).
    pub accel_scale_random_walk: f64,
}

/// A velocity random walk in one of the two usual datasheet units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum VelocityRandomWalk {
    /// µg/√Hz (the accelerometer noise density, as in the simulator's table).
    MicroGPerSqrtHz(f64),
    /// m/s/√h.
    MetresPerSecondPerSqrtHour(f64),
}

impl VelocityRandomWalk {
    /// The density in (m/s)/√s.
    pub fn to_si(self) -> f64 {
        match self {
            VelocityRandomWalk::MicroGPerSqrtHz(x) => x * 1e-6 * STANDARD_GRAVITY,
            VelocityRandomWalk::MetresPerSecondPerSqrtHour(x) => x / 60.0,
        }
    }
}

/// IMU figures in datasheet units, for [`ImuNoise::from_datasheet`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Datasheet {
    /// Angle random walk [°/√h].
    pub arw_deg_per_sqrt_h: f64,
    /// Velocity random walk.
    pub vrw: VelocityRandomWalk,
    /// Gyro bias instability σ [°/h].
    pub gyro_bias_instability_deg_per_h: f64,
    /// Gyro bias correlation time \[s\].
    pub gyro_correlation_time_s: f64,
    /// Accelerometer bias instability σ \[µg\].
    pub accel_bias_instability_ug: f64,
    /// Accelerometer bias correlation time \[s\].
    pub accel_correlation_time_s: f64,
    /// Gyro turn-on bias magnitude [°/h].
    pub gyro_bias_deg_per_h: f64,
    /// Accelerometer turn-on bias magnitude \[µg\].
    pub accel_bias_ug: f64,
    /// Gyro scale-factor error magnitude \[ppm\].
    pub gyro_scale_ppm: f64,
    /// Accelerometer scale-factor error magnitude \[ppm\].
    pub accel_scale_ppm: f64,
}

impl Datasheet {
    /// Navigation grade, the simulator's table (`services/driver/src/sensor.rs`,
    /// `Grade::spec`, column "navigation"): 0.01 °/h, 0.001 °/√h, 0.003 °/h (3600 s), 5 ppm;
    /// 50 µg, 10 µg/√Hz, 5 µg (3600 s), 20 ppm.
    pub fn navigation() -> Self {
        Datasheet {
            arw_deg_per_sqrt_h: 0.001,
            vrw: VelocityRandomWalk::MicroGPerSqrtHz(10.0),
            gyro_bias_instability_deg_per_h: 0.003,
            gyro_correlation_time_s: 3600.0,
            accel_bias_instability_ug: 5.0,
            accel_correlation_time_s: 3600.0,
            gyro_bias_deg_per_h: 0.01,
            accel_bias_ug: 50.0,
            gyro_scale_ppm: 5.0,
            accel_scale_ppm: 20.0,
        }
    }

    /// Tactical grade, the simulator's table (column "tactical"): 1 °/h, 0.1 °/√h,
    /// 0.1 °/h (600 s), 100 ppm; 300 µg, 50 µg/√Hz, 30 µg (600 s), 300 ppm.
    pub fn tactical() -> Self {
        Datasheet {
            arw_deg_per_sqrt_h: 0.1,
            vrw: VelocityRandomWalk::MicroGPerSqrtHz(50.0),
            gyro_bias_instability_deg_per_h: 0.1,
            gyro_correlation_time_s: 600.0,
            accel_bias_instability_ug: 30.0,
            accel_correlation_time_s: 600.0,
            gyro_bias_deg_per_h: 1.0,
            accel_bias_ug: 300.0,
            gyro_scale_ppm: 100.0,
            accel_scale_ppm: 300.0,
        }
    }

    /// Consumer MEMS, the simulator's table (column "consumer MEMS"): 360 °/h, 0.5 °/√h,
    /// 10 °/h (100 s), 5000 ppm; 5000 µg, 150 µg/√Hz, 100 µg (100 s), 3000 ppm.
    pub fn consumer_mems() -> Self {
        Datasheet {
            arw_deg_per_sqrt_h: 0.5,
            vrw: VelocityRandomWalk::MicroGPerSqrtHz(150.0),
            gyro_bias_instability_deg_per_h: 10.0,
            gyro_correlation_time_s: 100.0,
            accel_bias_instability_ug: 100.0,
            accel_correlation_time_s: 100.0,
            gyro_bias_deg_per_h: 360.0,
            accel_bias_ug: 5000.0,
            gyro_scale_ppm: 5000.0,
            accel_scale_ppm: 3000.0,
        }
    }
}

impl ImuNoise {
    /// From datasheet figures (units converted as in the module docs); no extra random walks.
    pub fn from_datasheet(d: &Datasheet) -> Self {
        let ug = 1e-6 * STANDARD_GRAVITY;
        ImuNoise {
            angle_random_walk: d.arw_deg_per_sqrt_h.to_radians() / 60.0,
            vertical_angle_random_walk: 0.0,
            velocity_random_walk: d.vrw.to_si(),
            gyro_bias_instability: d.gyro_bias_instability_deg_per_h * DEG_PER_H,
            gyro_bias_correlation_time: d.gyro_correlation_time_s,
            gyro_bias_random_walk: 0.0,
            accel_bias_instability: d.accel_bias_instability_ug * ug,
            accel_bias_correlation_time: d.accel_correlation_time_s,
            accel_bias_random_walk: 0.0,
            gyro_bias_initial: d.gyro_bias_deg_per_h * DEG_PER_H,
            accel_bias_initial: d.accel_bias_ug * ug,
            gyro_scale_initial: d.gyro_scale_ppm * 1e-6,
            accel_scale_initial: d.accel_scale_ppm * 1e-6,
            gyro_scale_random_walk: 0.0,
            accel_scale_random_walk: 0.0,
        }
    }

    /// The simulator's navigation grade ([`Datasheet::navigation`]).
    pub fn navigation() -> Self {
        Self::from_datasheet(&Datasheet::navigation())
    }

    /// The simulator's tactical grade ([`Datasheet::tactical`]).
    pub fn tactical() -> Self {
        Self::from_datasheet(&Datasheet::tactical())
    }

    /// The simulator's consumer MEMS grade ([`Datasheet::consumer_mems`]).
    pub fn consumer_mems() -> Self {
        Self::from_datasheet(&Datasheet::consumer_mems())
    }

    /// Driving-noise density of a Gauss–Markov process of steady-state σ and correlation
    /// time τ plus a random walk of density `rw`: 2σ²/τ + rw² (2σ²/τ → 0 for τ = ∞).
    pub fn markov_density(sigma: f64, tau: f64, rw: f64) -> f64 {
        let gm = if tau.is_finite() {
            2.0 * sigma * sigma / tau
        } else {
            0.0
        };
        gm + rw * rw
    }

    /// The angle random walk about Up in effect [rad/√s].
    pub fn vertical_arw(&self) -> f64 {
        if self.vertical_angle_random_walk > 0.0 {
            self.vertical_angle_random_walk
        } else {
            self.angle_random_walk
        }
    }

    /// Checks every figure is finite and ≥ 0 and the correlation times are > 0 (∞ allowed).
    pub fn validate(&self) -> Result<(), (&'static str, f64)> {
        let nonneg = [
            ("angle_random_walk", self.angle_random_walk),
            (
                "vertical_angle_random_walk",
                self.vertical_angle_random_walk,
            ),
            ("velocity_random_walk", self.velocity_random_walk),
            ("gyro_bias_instability", self.gyro_bias_instability),
            ("gyro_bias_random_walk", self.gyro_bias_random_walk),
            ("accel_bias_instability", self.accel_bias_instability),
            ("accel_bias_random_walk", self.accel_bias_random_walk),
            ("gyro_bias_initial", self.gyro_bias_initial),
            ("accel_bias_initial", self.accel_bias_initial),
            ("gyro_scale_initial", self.gyro_scale_initial),
            ("accel_scale_initial", self.accel_scale_initial),
            ("gyro_scale_random_walk", self.gyro_scale_random_walk),
            ("accel_scale_random_walk", self.accel_scale_random_walk),
        ];
        for (name, v) in nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return Err((name, v));
            }
        }
        for (name, v) in [
            (
                "gyro_bias_correlation_time",
                self.gyro_bias_correlation_time,
            ),
            (
                "accel_bias_correlation_time",
                self.accel_bias_correlation_time,
            ),
        ] {
            if v.is_nan() || v <= 0.0 {
                return Err((name, v));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The numbers of one grade in the simulator's `Grade::spec` (services/driver/src/sensor.rs),
    /// read from its source text, so that a change there fails this test.
    fn driver_spec(grade: &str) -> std::collections::HashMap<String, f64> {
        let src = include_str!("../../driver/src/sensor.rs");
        let start = src
            .find(&format!("Grade::{grade} => GradeSpec {{"))
            .expect("grade block in sensor.rs");
        let body = &src[start..];
        let body = &body[body.find('{').unwrap() + 1..body.find('}').unwrap()];
        body.lines()
            .filter_map(|l| {
                let (k, v) = l.trim().trim_end_matches(',').split_once(':')?;
                // Only plain numbers (the quanta are expressions we do not need).
                v.trim()
                    .parse::<f64>()
                    .ok()
                    .map(|v| (k.trim().to_string(), v))
            })
            .collect()
    }

    #[test]
    fn presets_match_the_simulator_table() {
        for (grade, d) in [
            ("Navigation", Datasheet::navigation()),
            ("Tactical", Datasheet::tactical()),
            ("ConsumerMems", Datasheet::consumer_mems()),
        ] {
            let s = driver_spec(grade);
            let VelocityRandomWalk::MicroGPerSqrtHz(vrw) = d.vrw else {
                panic!("the simulator gives VRW in µg/√Hz")
            };
            for (field, ours) in [
                ("gyro_bias_deg_per_h", d.gyro_bias_deg_per_h),
                ("arw_deg_per_sqrt_h", d.arw_deg_per_sqrt_h),
                (
                    "gyro_bias_instability_deg_per_h",
                    d.gyro_bias_instability_deg_per_h,
                ),
                ("gyro_correlation_time_s", d.gyro_correlation_time_s),
                ("gyro_scale_ppm", d.gyro_scale_ppm),
                ("accel_bias_ug", d.accel_bias_ug),
                ("vrw_ug_per_sqrt_hz", vrw),
                ("accel_bias_instability_ug", d.accel_bias_instability_ug),
                ("accel_correlation_time_s", d.accel_correlation_time_s),
                ("accel_scale_ppm", d.accel_scale_ppm),
            ] {
                assert_eq!(s.get(field), Some(&ours), "{grade}.{field}");
            }
        }
    }

    #[test]
    fn datasheet_units_convert_as_the_simulator_does() {
        let t = ImuNoise::tactical();
        // sensor.rs: arw_to_density = N.to_radians()/60, vrw_to_density = x·1e-6·g0.
        assert_eq!(t.angle_random_walk, 0.1f64.to_radians() / 60.0);
        assert_eq!(t.velocity_random_walk, 50.0 * 1e-6 * 9.80665);
        // 1 °/h = 4.848e-6 rad/s; 300 µg = 2.942e-3 m/s².
        assert!((t.gyro_bias_initial - 4.848_136_8e-6).abs() < 1e-12);
        assert!((t.accel_bias_initial - 2.941_995e-3).abs() < 1e-9);
        // 0.6 m/s/√h is 0.01 (m/s)/√s.
        let v = VelocityRandomWalk::MetresPerSecondPerSqrtHour(0.6).to_si();
        assert!((v - 0.01).abs() < 1e-15);
        assert!(t.validate().is_ok());
        let mut bad = t;
        bad.gyro_bias_correlation_time = 0.0;
        assert_eq!(bad.validate(), Err(("gyro_bias_correlation_time", 0.0)));
    }

    #[test]
    fn markov_density_gives_the_steady_state_variance() {
        // Stationary variance of ḃ = −b/τ + w is q τ / 2 = σ².
        let q = ImuNoise::markov_density(3.0, 50.0, 0.0);
        assert!((q * 50.0 / 2.0 - 9.0).abs() < 1e-12);
        assert_eq!(ImuNoise::markov_density(3.0, f64::INFINITY, 0.5), 0.25);
    }
}
