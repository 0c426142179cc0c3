//! The filter's configuration, read with serde (TOML in a stage) and validated once.

use ins_navmath::{Ellipsoid, GravityModel};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::measurement::GnssQuality;
use crate::noise::ImuNoise;

/// Initial 1σ uncertainties of the navigation states (the sensor states take theirs from
/// [`ImuNoise`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InitialSigmas {
    /// Position σ, ENU \[m\].
    pub position_enu: [f64; 3],
    /// Velocity σ, ENU [m/s].
    pub velocity_enu: [f64; 3],
    /// Attitude σ about East, North, Up \[rad\] (tilts, then heading).
    pub attitude_enu: [f64; 3],
}

impl Default for InitialSigmas {
    /// 5 m, 0.5 m/s, 0.1° tilt and 2° heading.
    fn default() -> Self {
        let d = 1f64.to_radians();
        InitialSigmas {
            position_enu: [5.0; 3],
            velocity_enu: [0.5; 3],
            attitude_enu: [0.1 * d, 0.1 * d, 2.0 * d],
        }
    }
}

/// How a GNSS fix's reported σ is scaled by its quality, and the floors.
///
/// Receivers report their own σ optimistically for the weaker solutions; the σ used is
/// `max(reported · factor(quality), floor)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QualityFactors {
    /// Factor for an RTK fixed solution.
    pub fixed: f64,
    /// Factor for an RTK float solution.
    pub float: f64,
    /// Factor for a differential (DGPS/SBAS) solution.
    pub dgps: f64,
    /// Factor for a single-point solution.
    pub single: f64,
    /// Floor of a position σ \[m\].
    pub position_floor: f64,
    /// Floor of a velocity σ [m/s].
    pub velocity_floor: f64,
}

impl Default for QualityFactors {
    /// Fixed 1, float 3, DGPS 5, single 10; floors 1 cm and 5 mm/s.
    fn default() -> Self {
        QualityFactors {
            fixed: 1.0,
            float: 3.0,
            dgps: 5.0,
            single: 10.0,
            position_floor: 0.01,
            velocity_floor: 0.005,
        }
    }
}

impl QualityFactors {
    /// The factor of a quality.
    pub fn factor(&self, q: GnssQuality) -> f64 {
        match q {
            GnssQuality::Fixed => self.fixed,
            GnssQuality::Float => self.float,
            GnssQuality::Dgps => self.dgps,
            GnssQuality::Single => self.single,
        }
    }
}

/// How the filter models the bias states over time.
///
/// A unit's bias is a random turn-on constant (σ [`ImuNoise::gyro_bias_initial`]) plus a slow
/// Gauss–Markov wander (σ, τ: the "bias instability"). One state per axis cannot hold both
/// exactly:
/// - [`BiasProcess::GaussMarkov`] uses ḃ = −b/τ + w: its variance relaxes to the instability
///   σ² within a few τ *whether or not the bias was observed*, so an unobserved turn-on bias
///   (a horizontal accelerometer bias on a straight road, separable from the tilt only by
///   turns) ends up many σ off: right only for a unit whose turn-on bias is calibrated out;
/// - [`BiasProcess::RandomWalk`] (the default) keeps the random constant and adds the
///   wander's short-term growth, density 2σ²/τ, with no decay: the same as Gauss–Markov for
///   times below τ, pessimistic beyond (the variance grows like 2σ² t/τ instead of saturating
///   at σ²), never over-confident.
///
/// Scale factors are random constants plus their optional random walks in both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum BiasProcess {
    /// First-order Gauss–Markov with the noise figures' correlation times.
    GaussMarkov,
    /// Random constant plus random walk of the Gauss–Markov's short-term density.
    #[default]
    RandomWalk,
}

/// Configuration of the filter (not part of its serialized state: a resumed stage reads it
/// again from its config file, as `ins_navmath::StrapdownConfig`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FilterConfig {
    /// IMU noise figures (process model and initial sensor σ's).
    pub noise: ImuNoise,
    /// Initial σ's of position, velocity and attitude.
    pub initial: InitialSigmas,
    /// Estimate the scale-factor errors s_g, s_a (otherwise their P and Q stay exactly zero).
    pub scale_factors: bool,
    /// Time model of the bias states.
    pub bias_process: BiasProcess,
    /// Probability of the χ² innovation gate (default 0.999: a consistent measurement is
    /// rejected once in a thousand).
    pub gate_probability: f64,
    /// GNSS σ scaling by fix quality.
    pub quality: QualityFactors,
    /// ZUPT σ [m/s] per axis (default 0.02: a parked vehicle rocks by about that much).
    pub zupt_sigma: f64,
    /// ZARU σ [rad/s] per axis for unmodelled motion of a stationary body, added to the gyro
    /// white noise averaged over the observation's interval (default 1e-4 rad/s ≈ 20 °/h).
    pub zaru_sigma: f64,
    /// Non-holonomic σ [m/s] of the vehicle-frame right and up velocity (default 0.2, 0.2:
    /// side slip and suspension travel of a car on a road are ~0.1–0.3 m/s).
    pub nhc_sigma: [f64; 2],
    /// GNSS antenna lever arm l_b, body right-forward-up from the IMU \[m\].
    pub lever_arm_b: [f64; 3],
    /// Where the non-holonomic constraint holds, body right-forward-up from the IMU \[m\]
    /// (default 0: at the IMU). A car's constraint holds at the rear (unsteered) axle: a point
    /// ahead of or behind it slides sideways at ω_z times its distance in a turn, so give the
    /// rear axle's centre on the ground.
    pub nhc_lever_arm_b: [f64; 3],
    /// Body → vehicle mounting matrix C_vb, row-major (`c_vb[i][j]`: vehicle axis i, body axis
    /// j); identity when the IMU axes are the vehicle's.
    pub c_vb: [[f64; 3]; 3],
    /// Propagate at most every this many IMU samples with the mean specific force and rate
    /// (a measurement or a due correction propagates at once); 1 = every sample.
    pub decimation: u32,
    /// Feedback lag D [IMU samples]: a correction computed at sample k is applied by the
    /// stages to their solution of sample k + D (0 = at once, in-process).
    pub feedback_lag: u64,
    /// Publish a correction at most every this many samples (updates in between accumulate).
    pub feedback_interval: u64,
    /// Reference ellipsoid of the coordinates.
    pub ellipsoid: Ellipsoid,
    /// Normal-gravity model (for the vertical error dynamics).
    pub gravity: GravityModel,
}

impl Default for FilterConfig {
    /// Tactical grade, no scale factors, random-walk biases, 99.9 % gate, no lever arm, no
    /// decimation, D = 64.
    fn default() -> Self {
        FilterConfig {
            noise: ImuNoise::tactical(),
            initial: InitialSigmas::default(),
            scale_factors: false,
            bias_process: BiasProcess::RandomWalk,
            gate_probability: 0.999,
            quality: QualityFactors::default(),
            zupt_sigma: 0.02,
            zaru_sigma: 1e-4,
            nhc_sigma: [0.2, 0.2],
            lever_arm_b: [0.0; 3],
            nhc_lever_arm_b: [0.0; 3],
            c_vb: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            decimation: 1,
            feedback_lag: 64,
            feedback_interval: 1,
            ellipsoid: Ellipsoid::WGS84,
            gravity: GravityModel::Somigliana,
        }
    }
}

/// Why a [`FilterConfig`] was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// A value is out of its domain.
    #[error("filter config field `{field}` = {value} is invalid: {expected}")]
    OutOfRange {
        /// The field (dotted path).
        field: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        expected: &'static str,
    },
    /// The mounting matrix is not a rotation.
    #[error(
        "filter config field `c_vb` is not a rotation matrix (|CᵀC − I| = {deviation:e}, det = {det}); give an orthonormal right-handed matrix"
    )]
    MountingNotRotation {
        /// Largest deviation of CᵀC from I.
        deviation: f64,
        /// Its determinant.
        det: f64,
    },
}

fn check(
    field: &'static str,
    value: f64,
    ok: bool,
    expected: &'static str,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            field,
            value,
            expected,
        })
    }
}

fn positive(field: &'static str, v: f64) -> Result<(), ConfigError> {
    check(field, v, v.is_finite() && v > 0.0, "finite and > 0")
}

impl FilterConfig {
    /// The lever arm as a vector.
    pub fn lever_arm(&self) -> Vector3<f64> {
        Vector3::from(self.lever_arm_b)
    }

    /// The non-holonomic constraint's lever arm as a vector.
    pub fn nhc_lever_arm(&self) -> Vector3<f64> {
        Vector3::from(self.nhc_lever_arm_b)
    }

    /// The mounting matrix C_vb.
    pub fn mounting(&self) -> Matrix3<f64> {
        Matrix3::from_fn(|i, j| self.c_vb[i][j])
    }

    /// Checks every field; the error names the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if let Err((field, value)) = self.noise.validate() {
            return Err(ConfigError::OutOfRange {
                field,
                value,
                expected: "finite and ≥ 0 (correlation times > 0, ∞ allowed)",
            });
        }
        let i = &self.initial;
        for v in i.position_enu {
            positive("initial.position_enu", v)?;
        }
        for v in i.velocity_enu {
            positive("initial.velocity_enu", v)?;
        }
        for v in i.attitude_enu {
            positive("initial.attitude_enu", v)?;
        }
        let p = self.gate_probability;
        check("gate_probability", p, p > 0.0 && p < 1.0, "within (0, 1)")?;
        let q = &self.quality;
        for (f, v) in [
            ("quality.fixed", q.fixed),
            ("quality.float", q.float),
            ("quality.dgps", q.dgps),
            ("quality.single", q.single),
        ] {
            positive(f, v)?;
        }
        for (f, v) in [
            ("quality.position_floor", q.position_floor),
            ("quality.velocity_floor", q.velocity_floor),
        ] {
            check(f, v, v.is_finite() && v >= 0.0, "finite and ≥ 0")?;
        }
        positive("zupt_sigma", self.zupt_sigma)?;
        positive("zaru_sigma", self.zaru_sigma)?;
        positive("nhc_sigma", self.nhc_sigma[0])?;
        positive("nhc_sigma", self.nhc_sigma[1])?;
        for v in self.lever_arm_b {
            check("lever_arm_b", v, v.is_finite(), "finite")?;
        }
        for v in self.nhc_lever_arm_b {
            check("nhc_lever_arm_b", v, v.is_finite(), "finite")?;
        }
        let c = self.mounting();
        let deviation = (c.transpose() * c - Matrix3::identity()).amax();
        let det = c.determinant();
        if !(deviation < 1e-6 && (det - 1.0).abs() < 1e-6) {
            return Err(ConfigError::MountingNotRotation { deviation, det });
        }
        let d = self.decimation as f64;
        check("decimation", d, self.decimation >= 1, "≥ 1")?;
        let fi = self.feedback_interval as f64;
        check("feedback_interval", fi, self.feedback_interval >= 1, "≥ 1")?;
        positive("ellipsoid.a", self.ellipsoid.a)?;
        let f = self.ellipsoid.f;
        check("ellipsoid.f", f, (0.0..0.1).contains(&f), "within [0, 0.1)")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_errors_name_the_field() {
        assert!(FilterConfig::default().validate().is_ok());
        let mut c = FilterConfig {
            gate_probability: 1.0,
            ..Default::default()
        };
        let e = c.validate().unwrap_err();
        assert!(e.to_string().contains("gate_probability"), "{e}");
        c.gate_probability = 0.99;
        c.c_vb[0][0] = 2.0;
        assert!(matches!(
            c.validate(),
            Err(ConfigError::MountingNotRotation { .. })
        ));
        c.c_vb[0][0] = 1.0;
        c.noise.velocity_random_walk = f64::NAN;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("velocity_random_walk")
        );
    }
}
