//! Stationary detection on the IMU (for ZUPT/ZARU) and the heading from motion.
//!
//! [`StationaryDetector`] keeps a sliding window of |f| and |ω| of the compensated samples and
//! declares the body stationary when the window is full, the standard deviation of |f| is
//! below [`StationaryConfig::max_force_std`] and the mean of |ω| below
//! [`StationaryConfig::max_rate`] (ALGORITHMS.md "Aiding").
//!
//! Defaults from the noise figures ([`StationaryConfig::for_noise`]), for samples of interval
//! dt: the per-sample white noise is σ_f = VRW/√dt and σ_ω = ARW/√dt per axis.
//! - At rest |f| = |g + n| ≈ g + n_∥, so its standard deviation is σ_f; over a window of n ≥ 25
//!   samples the sample σ stays within ±(1/√(2n)) ≈ 14 % of it, so 1.5 σ_f misses a rest with
//!   a probability below 1e-6, while the road vibration of a moving car (≳ 0.1 m/s²) is far
//!   above. A floor of 5 mm/s² keeps a navigation-grade unit (σ_f ≈ 1 mm/s² at 100 Hz) from
//!   needing a perfectly still mount.
//! - At rest |ω| is the norm of the Earth rate, the residual bias and the noise: its mean is
//!   at most √(U² + 3 b² + 3 σ_ω²) (the RMS), so the bound is U + √3 b + 2.5 σ_ω with b the
//!   grade's initial bias σ (the compensation may not have estimated it yet). For consumer
//!   MEMS at 100 Hz that is 0.4 °/s; a turning car (≳ 2 °/s) is far above.
//!
//! The window length (default 0.5 s) trades latency against the two spreads above.
//! A detector cannot tell uniform straight motion from rest (both are |f| = g, ω = Ω);
//! real vehicles vibrate while moving, which is what the variance test sees.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::noise::ImuNoise;

/// Thresholds and window of a [`StationaryDetector`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationaryConfig {
    /// Window length \[samples\] (≥ 2).
    pub window: usize,
    /// Largest standard deviation of |f| over the window at rest [m/s²].
    pub max_force_std: f64,
    /// Largest mean of |ω| over the window at rest [rad/s].
    pub max_rate: f64,
}

impl StationaryConfig {
    /// Floor of the |f| standard-deviation threshold [m/s²] (module docs).
    pub const FORCE_STD_FLOOR: f64 = 5e-3;

    /// The defaults for `noise` at the sample interval `dt` \[s\] over a window of
    /// `window_s` seconds (module docs).
    pub fn for_noise(noise: &ImuNoise, dt: f64, window_s: f64) -> Self {
        let sigma_f = noise.velocity_random_walk / dt.sqrt();
        let sigma_w = noise.angle_random_walk / dt.sqrt();
        let b = noise.gyro_bias_initial;
        StationaryConfig {
            window: ((window_s / dt).round() as usize).max(2),
            max_force_std: (1.5 * sigma_f).max(Self::FORCE_STD_FLOOR),
            max_rate: ins_navmath::EARTH_RATE + 3f64.sqrt() * b + 2.5 * sigma_w,
        }
    }
}

/// Sliding-window stationary detector (module docs). Its buffers are allocated once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StationaryDetector {
    config: StationaryConfig,
    force: Vec<f64>,
    rate: Vec<f64>,
    omega: Vec<Vector3<f64>>,
    head: usize,
    len: usize,
}

impl StationaryDetector {
    /// An empty detector.
    pub fn new(config: StationaryConfig) -> Self {
        let n = config.window.max(2);
        StationaryDetector {
            config,
            force: vec![0.0; n],
            rate: vec![0.0; n],
            omega: vec![Vector3::zeros(); n],
            head: 0,
            len: 0,
        }
    }

    /// Adds one compensated sample (specific force [m/s²], rate [rad/s]); returns whether the
    /// body is stationary over the window ending with it. A non-finite sample empties the
    /// window.
    pub fn push(&mut self, f_b: &Vector3<f64>, omega_b: &Vector3<f64>) -> bool {
        let (f, w) = (f_b.norm(), omega_b.norm());
        if !(f.is_finite() && w.is_finite()) {
            self.len = 0;
            return false;
        }
        let n = self.force.len();
        self.force[self.head] = f;
        self.rate[self.head] = w;
        self.omega[self.head] = *omega_b;
        self.head = (self.head + 1) % n;
        self.len = (self.len + 1).min(n);
        self.is_stationary()
    }

    /// Standard deviation of |f| and mean of |ω| over the window (None until it is full).
    pub fn statistics(&self) -> Option<(f64, f64)> {
        let n = self.force.len();
        if self.len < n {
            return None;
        }
        let nf = n as f64;
        let mean_f = self.force.iter().sum::<f64>() / nf;
        let var_f = self.force.iter().map(|x| (x - mean_f).powi(2)).sum::<f64>() / (nf - 1.0);
        let mean_w = self.rate.iter().sum::<f64>() / nf;
        Some((var_f.sqrt(), mean_w))
    }

    /// The mean rate vector over the full window and its length \[s\] for samples of interval
    /// `dt`: a ZARU observation ([`crate::ZeroRate`]); take one per window, so that their
    /// noises do not overlap.
    pub fn mean_rate(&self, dt: f64) -> Option<crate::ZeroRate> {
        let n = self.omega.len();
        if self.len < n {
            return None;
        }
        let mean = self.omega.iter().sum::<Vector3<f64>>() / n as f64;
        Some(crate::ZeroRate {
            omega_b: mean.into(),
            interval: n as f64 * dt,
        })
    }

    /// Whether the last full window was stationary.
    pub fn is_stationary(&self) -> bool {
        self.statistics()
            .is_some_and(|(sf, w)| sf < self.config.max_force_std && w < self.config.max_rate)
    }

    /// The configuration.
    pub fn config(&self) -> &StationaryConfig {
        &self.config
    }
}

/// Course over ground from a GNSS velocity ([`course_over_ground`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CourseOverGround {
    /// atan2(v_E, v_N), clockwise from North in [0, 2π) \[rad\].
    pub heading: f64,
    /// Its 1σ from the velocity σ: σ_v / horizontal speed \[rad\].
    pub sigma: f64,
}

/// The heading from motion: the course over ground atan2(v_E, v_N) when the horizontal speed
/// exceeds `min_speed` [m/s] (for a car, the body heading up to the mounting yaw and side slip;
/// for a unit that cannot gyrocompass, ALGORITHMS.md "Aiding"). `sigma_v` is the horizontal
/// velocity σ per axis [m/s].
pub fn course_over_ground(
    v_enu: &Vector3<f64>,
    sigma_v: f64,
    min_speed: f64,
) -> Option<CourseOverGround> {
    let speed = v_enu.x.hypot(v_enu.y);
    if !(speed.is_finite() && speed > min_speed && speed > 0.0) {
        return None;
    }
    Some(CourseOverGround {
        heading: ins_navmath::rotation::wrap_two_pi(v_enu.x.atan2(v_enu.y)),
        sigma: sigma_v / speed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn course_is_clockwise_from_north() {
        let c = course_over_ground(&Vector3::new(-5.0, 0.0, 0.3), 0.1, 2.0).unwrap();
        assert!((c.heading - 1.5 * std::f64::consts::PI).abs() < 1e-12);
        assert!((c.sigma - 0.02).abs() < 1e-15);
        assert!(course_over_ground(&Vector3::new(1.0, 1.0, 0.0), 0.1, 2.0).is_none());
    }

    #[test]
    fn detector_needs_a_full_window_and_resets_on_nan() {
        let cfg = StationaryConfig {
            window: 4,
            max_force_std: 0.01,
            max_rate: 0.01,
        };
        let mut d = StationaryDetector::new(cfg);
        let g = Vector3::new(0.0, 0.0, 9.8);
        for _ in 0..3 {
            assert!(!d.push(&g, &Vector3::zeros()));
        }
        assert!(d.push(&g, &Vector3::zeros()));
        let z = d.mean_rate(0.01).unwrap();
        assert_eq!((z.omega_b, z.interval), ([0.0; 3], 0.04));
        assert!(!d.push(&Vector3::new(f64::NAN, 0.0, 0.0), &Vector3::zeros()));
        assert!(!d.push(&g, &Vector3::zeros()));
        // A turn of 1 °/s is motion.
        let mut d = StationaryDetector::new(cfg);
        for _ in 0..4 {
            d.push(&g, &Vector3::new(0.0, 0.0, 1f64.to_radians()));
        }
        assert!(!d.is_stationary());
    }
}
