//! The error-state layout and the [`Correction`] fed back to the strapdown solution.
//!
//! Index ranges of the 21 states (see the crate docs for the sign conventions):
//!
//! | states | index | unit |
//! |---|---|---|
//! | δr (E, N, U) | [`POS`] .. +3 | m |
//! | δv (E, N, U) | [`VEL`] .. +3 | m/s |
//! | φ (E, N, U) | [`ATT`] .. +3 | rad |
//! | b_g (body x, y, z) | [`GYRO_BIAS`] .. +3 | rad/s |
//! | b_a (body x, y, z) | [`ACCEL_BIAS`] .. +3 | m/s² |
//! | s_g (body x, y, z) | [`GYRO_SCALE`] .. +3 | 1 |
//! | s_a (body x, y, z) | [`ACCEL_SCALE`] .. +3 | 1 |

use nalgebra::{SMatrix, SVector, Vector3};

/// Number of error states.
pub const N: usize = 21;
/// First index of the position error δr.
pub const POS: usize = 0;
/// First index of the velocity error δv.
pub const VEL: usize = 3;
/// First index of the attitude error φ.
pub const ATT: usize = 6;
/// First index of the gyro bias b_g.
pub const GYRO_BIAS: usize = 9;
/// First index of the accelerometer bias b_a.
pub const ACCEL_BIAS: usize = 12;
/// First index of the gyro scale-factor error s_g.
pub const GYRO_SCALE: usize = 15;
/// First index of the accelerometer scale-factor error s_a.
pub const ACCEL_SCALE: usize = 18;

/// The error-state vector δx.
pub type StateVector = SVector<f64, N>;
/// A 21 × 21 matrix (covariance P, system matrix F, transition Φ, process noise Q_k).
pub type Covariance = SMatrix<f64, N, N>;

/// An estimated error of the navigation solution and of the IMU compensation, to be removed
/// from them (computed minus true, crate docs). All vectors as in the state table above.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Correction {
    /// Position error δr, ENU \[m\].
    pub dr_enu: Vector3<f64>,
    /// Velocity error δv, ENU [m/s].
    pub dv_enu: Vector3<f64>,
    /// Attitude error φ, ENU \[rad\] (Ĉ_b^n = (I − [φ×]) C_b^n).
    pub phi: Vector3<f64>,
    /// Residual gyro bias b_g, body [rad/s].
    pub gyro_bias: Vector3<f64>,
    /// Residual accelerometer bias b_a, body [m/s²].
    pub accel_bias: Vector3<f64>,
    /// Residual gyro scale-factor error s_g, body axes.
    pub gyro_scale: Vector3<f64>,
    /// Residual accelerometer scale-factor error s_a, body axes.
    pub accel_scale: Vector3<f64>,
}

fn block(x: &StateVector, i: usize) -> Vector3<f64> {
    Vector3::new(x[i], x[i + 1], x[i + 2])
}

impl Correction {
    /// From δr, δv, φ, b_g, b_a, s_g, s_a as plain arrays (the wire form).
    pub fn from_arrays(v: &[[f64; 3]; 7]) -> Self {
        let x = |i: usize| Vector3::from(v[i]);
        Correction {
            dr_enu: x(0),
            dv_enu: x(1),
            phi: x(2),
            gyro_bias: x(3),
            accel_bias: x(4),
            gyro_scale: x(5),
            accel_scale: x(6),
        }
    }

    /// The correction held in an error-state vector.
    pub fn from_vector(x: &StateVector) -> Self {
        Correction {
            dr_enu: block(x, POS),
            dv_enu: block(x, VEL),
            phi: block(x, ATT),
            gyro_bias: block(x, GYRO_BIAS),
            accel_bias: block(x, ACCEL_BIAS),
            gyro_scale: block(x, GYRO_SCALE),
            accel_scale: block(x, ACCEL_SCALE),
        }
    }

    /// The correction as an error-state vector.
    pub fn to_vector(&self) -> StateVector {
        let mut x = StateVector::zeros();
        for (i, v) in [
            (POS, &self.dr_enu),
            (VEL, &self.dv_enu),
            (ATT, &self.phi),
            (GYRO_BIAS, &self.gyro_bias),
            (ACCEL_BIAS, &self.accel_bias),
            (GYRO_SCALE, &self.gyro_scale),
            (ACCEL_SCALE, &self.accel_scale),
        ] {
            x.fixed_rows_mut::<3>(i).copy_from(v);
        }
        x
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.to_vector().iter().all(|v| v.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_round_trip_keeps_every_component_in_its_slot() {
        let x = StateVector::from_fn(|i, _| i as f64 + 0.5);
        let c = Correction::from_vector(&x);
        assert_eq!(c.dr_enu, Vector3::new(0.5, 1.5, 2.5));
        assert_eq!(c.phi.x, 6.5);
        assert_eq!(c.accel_scale.z, 20.5);
        assert_eq!(c.to_vector(), x);
    }
}
