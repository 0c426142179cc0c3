//! Motion beyond disturbance: a parked vehicle rocks, a vehicle that drives off accelerates
//! and turns. Checked on 1-s block means so single bumps (a door, a step) do not trip it.

use nalgebra::Vector3;

use crate::MotionReason;

/// Thresholds of the "drives off" detector.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MotionThresholds {
    /// Angle between the 1-s mean specific force and the parked direction [rad] (default 1.5°:
    /// a horizontal acceleration of about 0.26 m/s²; rocking is a few hundredths of a degree).
    pub specific_force_direction: f64,
    /// |1-s mean |f| − g| [m/s²] (default 0.3).
    pub specific_force_magnitude: f64,
    /// |1-s mean angular rate| [rad/s] (default 1 °/s).
    pub rotation_rate: f64,
    /// |loop velocity| [m/s] (default 0.5: the integral of a disturbance stays far below).
    pub velocity: f64,
}

impl Default for MotionThresholds {
    fn default() -> Self {
        Self {
            specific_force_direction: 1.5_f64.to_radians(),
            specific_force_magnitude: 0.3,
            rotation_rate: 1.0_f64.to_radians(),
            velocity: 0.5,
        }
    }
}

/// 1-s block sums.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub(crate) struct Block {
    pub dv: Vector3<f64>,
    pub dtheta: Vector3<f64>,
    pub f_n: Vector3<f64>,
    pub t: f64,
}

/// Length of a detection block [s].
pub(crate) const BLOCK_S: f64 = 1.0;

impl Block {
    pub fn full(&self) -> bool {
        self.t >= BLOCK_S - 1e-9
    }
}

/// Compares each block with the parked reference.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub(crate) struct Detector {
    /// Parked specific-force direction (unit, body) and magnitude, slowly following the
    /// vehicle's settling.
    reference: Option<(Vector3<f64>, f64)>,
}

/// Time constant of the reference's slow follow [s].
const REFERENCE_TAU_S: f64 = 60.0;

impl Detector {
    /// Checks one full block; `None` when it looks parked.
    pub fn check(&mut self, b: &Block, g: f64, th: &MotionThresholds) -> Option<MotionReason> {
        let f = b.dv / b.t;
        let rate = (b.dtheta / b.t).norm();
        if rate > th.rotation_rate {
            return Some(MotionReason::Rotation(rate));
        }
        let dm = f.norm() - g;
        if dm.abs() > th.specific_force_magnitude {
            return Some(MotionReason::SpecificForceMagnitude(dm));
        }
        let dir = f.normalize();
        match &mut self.reference {
            None => self.reference = Some((dir, f.norm())),
            Some((r, m)) => {
                let angle = r.cross(&dir).norm().atan2(r.dot(&dir));
                if angle > th.specific_force_direction {
                    return Some(MotionReason::SpecificForceDirection(angle));
                }
                let k = (b.t / REFERENCE_TAU_S).min(1.0);
                *r = (*r * (1.0 - k) + dir * k).normalize();
                *m = *m * (1.0 - k) + f.norm() * k;
            }
        }
        None
    }
}
