//! Simulated GNSS fixes (`--gnss-sim JSON`): the antenna of the simulator's own truth
//! trajectory at a fixed rate, with seeded white noise of the configured σ's, optional
//! outliers, and the same outages and interleaving as the fixes of a file (they go through
//! [`super::gnss::GnssFeed`]).
//!
//! A fix at time t = n / `rate_hz` (a multiple of the IMU interval: the IMU rate must be a
//! multiple of the GNSS rate) is the truth of the IMU sample ending at t: the antenna at
//! r + C_b^n l (the lever arm l in the body frame, right-forward-up), its velocity
//! v + d(C_b^n l)/dt (a central difference over the neighbouring samples), plus noise. The
//! fixes carry the σ's they were drawn with, so a filter that uses them is consistent.

use ins_gnss::{GnssError, GnssFix, GnssVelocity, Quality};
use ins_navmath::earth::Ellipsoid;
use ins_navmath::rotation::Euler;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::sim::Simulator;

/// What the simulated receiver gives (the JSON of `--gnss-sim`; every key has a default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GnssSimConfig {
    /// Fixes per second (the IMU rate must be a multiple of it).
    pub rate_hz: f64,
    /// Horizontal position 1σ per axis \[m\].
    pub sigma_h_m: f64,
    /// Vertical position 1σ \[m\].
    pub sigma_v_m: f64,
    /// Velocity 1σ per axis [m/s] (0: no velocity).
    pub sigma_vel_mps: f64,
    /// The antenna from the IMU, body right, forward, up \[m\].
    pub lever_arm_m: [f64; 3],
    /// Probability of an outlier per fix (its position off by `outlier_m` horizontally).
    pub outlier_probability: f64,
    /// Size of an outlier \[m\].
    pub outlier_m: f64,
    /// Seed of the noise (independent of the IMU's).
    pub seed: u64,
}

impl Default for GnssSimConfig {
    fn default() -> Self {
        GnssSimConfig {
            rate_hz: 1.0,
            sigma_h_m: 1.0,
            sigma_v_m: 1.0,
            sigma_vel_mps: 0.05,
            lever_arm_m: [0.0; 3],
            outlier_probability: 0.0,
            outlier_m: 30.0,
            seed: 1,
        }
    }
}

impl GnssSimConfig {
    /// Checks the values against the IMU rate; the message names the key.
    pub fn validate(&self, imu_rate_hz: f64) -> Result<(), String> {
        let ratio = imu_rate_hz / self.rate_hz;
        if !(self.rate_hz > 0.0 && self.rate_hz <= imu_rate_hz) {
            return Err(format!(
                "rate_hz = {}: give a rate above 0 and at most the IMU's {imu_rate_hz} Hz",
                self.rate_hz
            ));
        }
        if (ratio - ratio.round()).abs() > 1e-9 {
            return Err(format!(
                "rate_hz = {}: the IMU rate ({imu_rate_hz} Hz) must be a multiple of it",
                self.rate_hz
            ));
        }
        for (key, v) in [
            ("sigma_h_m", self.sigma_h_m),
            ("sigma_v_m", self.sigma_v_m),
            ("sigma_vel_mps", self.sigma_vel_mps),
            ("outlier_m", self.outlier_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{key} = {v}: give a finite value ≥ 0"));
            }
        }
        if self.sigma_h_m <= 0.0 || self.sigma_v_m <= 0.0 {
            return Err("sigma_h_m and sigma_v_m must be above 0".into());
        }
        if !(0.0..=1.0).contains(&self.outlier_probability) {
            return Err(format!(
                "outlier_probability = {}: give a probability in 0..1",
                self.outlier_probability
            ));
        }
        if !self.lever_arm_m.iter().all(|x| x.is_finite()) {
            return Err("lever_arm_m must be finite".into());
        }
        Ok(())
    }
}

/// The fixes of the simulated receiver, in time order, as a reader of a file yields them.
pub struct SimGnss {
    sim: Simulator,
    config: GnssSimConfig,
    /// IMU samples per fix.
    every: u64,
    /// The next fix's IMU sample number (from 1: the sample ending at its time).
    next_k: u64,
    last_k: u64,
    rng: ChaCha8Rng,
    ellipsoid: Ellipsoid,
}

impl SimGnss {
    /// Fixes of `sim`'s truth (a simulator built like the IMU source, not advanced).
    pub fn new(sim: Simulator, config: GnssSimConfig) -> Result<SimGnss, String> {
        let imu_rate = 1.0 / sim.dt();
        config.validate(imu_rate)?;
        let every = (imu_rate / config.rate_hz).round() as u64;
        Ok(SimGnss {
            last_k: sim.len(),
            sim,
            config,
            every,
            next_k: every,
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            ellipsoid: Ellipsoid::WGS84,
        })
    }

    fn normal(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }

    /// The antenna's offset from the IMU in ENU at sample `k`.
    fn lever_enu(&self, k: u64) -> Vector3<f64> {
        let (_, _, t) = self.sim.exact_sample(k);
        Euler::new(t.roll, t.pitch, t.heading).to_dcm() * Vector3::from(self.config.lever_arm_m)
    }

    fn fix_at(&mut self, k: u64) -> GnssFix {
        let (_, _, truth) = self.sim.exact_sample(k);
        let dt = self.sim.dt();
        let lever = self.lever_enu(k);
        let lever_rate = if k > 1 && k < self.last_k {
            (self.lever_enu(k + 1) - self.lever_enu(k - 1)) / (2.0 * dt)
        } else {
            Vector3::zeros()
        };
        let c = self.config;
        let (sh, sv, svel) = (c.sigma_h_m, c.sigma_v_m, c.sigma_vel_mps);
        let mut d_enu =
            lever + Vector3::new(sh * self.normal(), sh * self.normal(), sv * self.normal());
        let outlier = self.rng.random::<f64>() < c.outlier_probability;
        if outlier {
            let a = self.rng.random::<f64>() * std::f64::consts::TAU;
            d_enu += Vector3::new(a.cos(), a.sin(), 0.0) * c.outlier_m;
        }
        let (r_m, r_n) = self.ellipsoid.radii(truth.latitude);
        let h = truth.height;
        let velocity = (svel > 0.0).then(|| {
            let v = Vector3::from(truth.velocity)
                + lever_rate
                + Vector3::new(
                    svel * self.normal(),
                    svel * self.normal(),
                    svel * self.normal(),
                );
            GnssVelocity {
                enu_mps: v.into(),
                has_up: true,
                sigma_enu_mps: Some([svel; 3]),
            }
        });
        GnssFix {
            t_gps_ns: crate::record::seconds_to_ns(k as f64 * dt),
            latitude_rad: truth.latitude + d_enu.y / (r_m + h),
            longitude_rad: truth.longitude + d_enu.x / ((r_n + h) * truth.latitude.cos()),
            height_m: h + d_enu.z,
            sigma_enu_m: Some([sh, sh, sv]),
            velocity,
            quality: Quality::Single,
            satellites: Some(9),
            age_s: None,
            ratio: None,
            line: k / self.every,
        }
    }
}

impl Iterator for SimGnss {
    type Item = Result<GnssFix, GnssError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.next_k > self.last_k {
            return None;
        }
        let k = self.next_k;
        self.next_k += self.every;
        Some(Ok(self.fix_at(k)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::SimConfig;

    fn stationary(seconds: f64, rate_hz: f64) -> Simulator {
        let config = SimConfig {
            rate_hz,
            duration_s: seconds,
            errors: crate::sensor::ImuErrors::ideal(),
            seed: 1,
        };
        let euler = Euler::new(0.0, 0.0, 90f64.to_radians());
        Simulator::stationary((0.8, 0.2, 100.0), euler, config).unwrap()
    }

    #[test]
    fn fixes_come_at_the_rate_with_the_noise_they_claim() {
        let config = GnssSimConfig {
            rate_hz: 10.0,
            sigma_h_m: 2.0,
            sigma_v_m: 3.0,
            ..GnssSimConfig::default()
        };
        let fixes: Vec<GnssFix> = SimGnss::new(stationary(200.0, 100.0), config)
            .unwrap()
            .map(|f| f.unwrap())
            .collect();
        assert_eq!(fixes.len(), 2000);
        assert_eq!(fixes[0].t_gps_ns, 100_000_000);
        assert_eq!(fixes[1].t_gps_ns - fixes[0].t_gps_ns, 100_000_000);
        let (r_m, _) = Ellipsoid::WGS84.radii(0.8);
        let n: Vec<f64> = fixes
            .iter()
            .map(|f| (f.latitude_rad - 0.8) * (r_m + 100.0))
            .collect();
        let u: Vec<f64> = fixes.iter().map(|f| f.height_m - 100.0).collect();
        let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        // 2000 draws: the sample σ is within 5 % of the true one (its own σ is 1.6 %).
        assert!((rms(&n) / 2.0 - 1.0).abs() < 0.05, "{}", rms(&n));
        assert!((rms(&u) / 3.0 - 1.0).abs() < 0.05, "{}", rms(&u));
    }

    #[test]
    fn the_lever_arm_turns_with_the_heading_and_outliers_are_drawn() {
        // Heading east: an antenna 2 m forward is 2 m east of the IMU.
        let config = GnssSimConfig {
            rate_hz: 1.0,
            sigma_h_m: 1e-6,
            sigma_v_m: 1e-6,
            lever_arm_m: [0.0, 2.0, 0.0],
            ..GnssSimConfig::default()
        };
        let f = SimGnss::new(stationary(10.0, 100.0), config)
            .unwrap()
            .next()
            .unwrap()
            .unwrap();
        let (_, r_n) = Ellipsoid::WGS84.radii(0.8);
        let east = (f.longitude_rad - 0.2) * (r_n + 100.0) * 0.8f64.cos();
        assert!((east - 2.0).abs() < 1e-4, "{east}");
        let with_outliers = GnssSimConfig {
            outlier_probability: 1.0,
            outlier_m: 50.0,
            ..config
        };
        let f = SimGnss::new(stationary(10.0, 100.0), with_outliers)
            .unwrap()
            .next()
            .unwrap()
            .unwrap();
        let (r_m, _) = Ellipsoid::WGS84.radii(0.8);
        let north = (f.latitude_rad - 0.8) * (r_m + 100.0);
        let east = (f.longitude_rad - 0.2) * (r_n + 100.0) * 0.8f64.cos() - 2.0;
        assert!((north.hypot(east) - 50.0).abs() < 1e-3);
    }

    #[test]
    fn bad_settings_are_named() {
        let sim = || stationary(10.0, 100.0);
        let bad = |c: GnssSimConfig| SimGnss::new(sim(), c).err().unwrap();
        assert!(
            bad(GnssSimConfig {
                rate_hz: 3.0,
                ..GnssSimConfig::default()
            })
            .contains("multiple")
        );
        assert!(
            bad(GnssSimConfig {
                sigma_h_m: -1.0,
                ..GnssSimConfig::default()
            })
            .contains("sigma_h_m")
        );
        assert!(
            bad(GnssSimConfig {
                outlier_probability: 2.0,
                ..GnssSimConfig::default()
            })
            .contains("outlier_probability")
        );
    }
}
