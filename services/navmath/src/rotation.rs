//! Rotations under the project conventions (ALGORITHMS.md, "Frames, axes, angles").
//!
//! - Navigation frame ENU, body frame x right / y forward / z up.
//! - Attitude is C_b^n (columns: body axes in ENU) or the unit quaternion q_b^n with
//!   v^n = q_b^n ∘ v^b ∘ (q_b^n)*; nalgebra's `Rotation3`/`UnitQuaternion` act the same way
//!   (`q * v` rotates a body vector into the navigation frame).
//! - Euler angles: heading ψ clockwise from North in [0, 2π), pitch θ nose-up positive in
//!   [−π/2, π/2], roll γ right-wing-down positive in (−π, π], with
//!   C_b^n = Rz(−ψ) · Rx(θ) · Ry(γ) (active rotations about the named axes).
//! - Rotation vector φ: the rotation by |φ| about φ/|φ|; conversions use series expansions
//!   near zero and keep |φ| ≤ π (the shorter of the two equivalent rotations).

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};
use std::f64::consts::{PI, TAU};

/// Below this cos θ the heading/roll split is ill-conditioned (gimbal lock): the roll is set
/// to zero and the heading carries the whole rotation about the vertical.
const GIMBAL_LOCK_COS: f64 = 1e-9;

/// Euler angles of the attitude C_b^n [rad] (see the module docs for the convention).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Euler {
    /// Roll γ, right wing down positive [rad].
    pub roll: f64,
    /// Pitch θ, nose up positive [rad].
    pub pitch: f64,
    /// True heading ψ, clockwise from North, in [0, 2π) [rad].
    pub heading: f64,
}

impl Euler {
    /// Angles from roll, pitch and heading [rad] (heading is wrapped into [0, 2π)).
    pub fn new(roll: f64, pitch: f64, heading: f64) -> Self {
        Self {
            roll,
            pitch,
            heading: wrap_two_pi(heading),
        }
    }

    /// Angles from degrees (for the edges of the system: configs, CLIs, tests).
    pub fn from_degrees(roll_deg: f64, pitch_deg: f64, heading_deg: f64) -> Self {
        Self::new(
            roll_deg.to_radians(),
            pitch_deg.to_radians(),
            heading_deg.to_radians(),
        )
    }

    /// C_b^n = Rz(−ψ) · Rx(θ) · Ry(γ).
    pub fn to_dcm(&self) -> Matrix3<f64> {
        let (sp, cp) = self.heading.sin_cos();
        let (st, ct) = self.pitch.sin_cos();
        let (sr, cr) = self.roll.sin_cos();
        // Product written out: Rx(θ)Ry(γ) = [[cγ,0,sγ],[sθsγ,cθ,−sθcγ],[−cθsγ,sθ,cθcγ]],
        // then Rz(−ψ) = [[cψ,sψ,0],[−sψ,cψ,0],[0,0,1]] on the left.
        Matrix3::new(
            cp * cr + sp * st * sr,
            sp * ct,
            cp * sr - sp * st * cr,
            -sp * cr + cp * st * sr,
            cp * ct,
            -sp * sr - cp * st * cr,
            -ct * sr,
            st,
            ct * cr,
        )
    }

    /// Euler angles of a direction-cosine matrix C_b^n:
    /// ψ = atan2(C12, C22), θ = atan2(C32, √(C31² + C33²)), γ = −atan2(C31, C33).
    /// At pitch ±90° (gimbal lock) roll is set to 0 and heading takes the vertical rotation.
    pub fn from_dcm(c: &Matrix3<f64>) -> Self {
        let horiz = c[(2, 0)].hypot(c[(2, 2)]);
        let pitch = c[(2, 1)].atan2(horiz);
        if horiz < GIMBAL_LOCK_COS {
            // θ = ±90°: C11 = cos(ψ ∓ γ), C21 = −sin(ψ ∓ γ); with γ = 0 both signs agree.
            let heading = (-c[(1, 0)]).atan2(c[(0, 0)]);
            return Self::new(0.0, pitch, heading);
        }
        let heading = c[(0, 1)].atan2(c[(1, 1)]);
        let roll = -c[(2, 0)].atan2(c[(2, 2)]);
        Self::new(roll, pitch, heading)
    }

    /// C_b^n as an nalgebra rotation.
    pub fn to_rotation(&self) -> Rotation3<f64> {
        Rotation3::from_matrix_unchecked(self.to_dcm())
    }

    /// Euler angles of an nalgebra rotation C_b^n.
    pub fn from_rotation(r: &Rotation3<f64>) -> Self {
        Self::from_dcm(r.matrix())
    }

    /// The unit quaternion q_b^n.
    pub fn to_quat(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_rotation_matrix(&self.to_rotation())
    }

    /// Euler angles of a unit quaternion q_b^n.
    pub fn from_quat(q: &UnitQuaternion<f64>) -> Self {
        Self::from_rotation(&q.to_rotation_matrix())
    }

    /// Heading in degrees, [0, 360).
    pub fn heading_deg(&self) -> f64 {
        self.heading.to_degrees()
    }
}

/// Wraps an angle into [0, 2π).
pub fn wrap_two_pi(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    // rem_euclid can round up to exactly 2π for tiny negative inputs.
    if w >= TAU { 0.0 } else { w }
}

/// Wraps an angle into (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    let w = wrap_two_pi(a);
    if w > PI { w - TAU } else { w }
}

/// Skew-symmetric (cross-product) matrix: `skew(a) * b == a × b`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The vector of a skew-symmetric matrix (inverse of [`skew`]; uses the antisymmetric part).
pub fn unskew(m: &Matrix3<f64>) -> Vector3<f64> {
    0.5 * Vector3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    )
}

/// Quaternion of the rotation vector `phi`: [cos(|φ|/2), sin(|φ|/2) φ/|φ|].
/// Uses the Taylor series of sin(x/2)/x below |φ| = 1e-4, so it is exact to rounding at 0.
pub fn rotation_vector_to_quat(phi: &Vector3<f64>) -> UnitQuaternion<f64> {
    let x2 = phi.norm_squared();
    let (w, k) = if x2 < 1e-8 {
        // cos(x/2) = 1 − x²/8 + x⁴/384; sin(x/2)/x = 1/2 − x²/48 + x⁴/3840.
        (
            1.0 - x2 / 8.0 + x2 * x2 / 384.0,
            0.5 - x2 / 48.0 + x2 * x2 / 3840.0,
        )
    } else {
        let x = x2.sqrt();
        let (s, c) = (0.5 * x).sin_cos();
        (c, s / x)
    };
    // Already unit to rounding; new_normalize removes the last ulp of drift.
    UnitQuaternion::new_normalize(Quaternion::new(w, k * phi.x, k * phi.y, k * phi.z))
}

/// Rotation vector of a unit quaternion, with |φ| ≤ π (q and −q give the same result,
/// except exactly at π where either sign of the axis is valid).
pub fn quat_to_rotation_vector(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = q.quaternion();
    // Take the representative with w ≥ 0 so the angle is in [0, π].
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let s = v.norm();
    if s < 1e-8 {
        // 2 atan2(s, w)/s = (2/w)(1 − s²/(3w²) + …) for small s (w ≈ 1 here).
        v * (2.0 / w) * (1.0 - s * s / (3.0 * w * w))
    } else {
        v * (2.0 * s.atan2(w) / s)
    }
}

/// Direction-cosine matrix of a rotation vector.
pub fn rotation_vector_to_dcm(phi: &Vector3<f64>) -> Matrix3<f64> {
    rotation_vector_to_quat(phi)
        .to_rotation_matrix()
        .into_inner()
}

/// Rotation vector of a direction-cosine matrix (|φ| ≤ π; robust near 0 and π).
pub fn dcm_to_rotation_vector(c: &Matrix3<f64>) -> Vector3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*c));
    quat_to_rotation_vector(&q)
}

/// Re-orthonormalises a nearly orthonormal matrix (nearest rotation, via the quaternion).
pub fn orthonormalize(c: &Matrix3<f64>) -> Matrix3<f64> {
    let r = Rotation3::from_matrix_eps(c, 1e-15, 20, Rotation3::identity());
    r.into_inner()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rx(a: f64) -> Matrix3<f64> {
        let (s, c) = a.sin_cos();
        Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
    }
    fn ry(a: f64) -> Matrix3<f64> {
        let (s, c) = a.sin_cos();
        Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
    }
    fn rz(a: f64) -> Matrix3<f64> {
        let (s, c) = a.sin_cos();
        Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
    }

    #[test]
    fn dcm_matches_definition_and_axes() {
        let e = Euler::from_degrees(10.0, -20.0, 237.0);
        let c = rz(-e.heading) * rx(e.pitch) * ry(e.roll);
        assert!((e.to_dcm() - c).norm() < 1e-15);
        // Heading 90°, level: body forward (y) points East.
        let c = Euler::from_degrees(0.0, 0.0, 90.0).to_dcm();
        assert!((c * Vector3::y() - Vector3::x()).norm() < 1e-15);
        // Pitch up 30°: forward axis has a positive Up component sin 30°.
        let c = Euler::from_degrees(0.0, 30.0, 0.0).to_dcm();
        assert!(((c * Vector3::y()).z - 0.5).abs() < 1e-15);
        // Roll 30° right wing down: right axis (x) has Up component −sin 30°.
        let c = Euler::from_degrees(30.0, 0.0, 0.0).to_dcm();
        assert!(((c * Vector3::x()).z + 0.5).abs() < 1e-15);
    }

    #[test]
    fn euler_round_trips() {
        for &h in &[0.0, 1e-12, 45.0, 179.999, 237.0, 359.999_999] {
            for &p in &[-89.0, -30.0, 0.0, 1e-9, 60.0, 89.99] {
                for &r in &[-179.0, -45.0, 0.0, 20.0, 180.0] {
                    let e = Euler::from_degrees(r, p, h);
                    let back = Euler::from_quat(&e.to_quat());
                    assert!(
                        (wrap_pi(back.heading - e.heading)).abs() < 1e-9,
                        "{h} {p} {r}"
                    );
                    assert!((back.pitch - e.pitch).abs() < 1e-9);
                    assert!((wrap_pi(back.roll - e.roll)).abs() < 1e-9);
                    assert!((0.0..TAU).contains(&back.heading));
                }
            }
        }
    }

    #[test]
    fn gimbal_lock_keeps_the_matrix() {
        for &p in &[90.0, -90.0, 89.999_999_999_99, -89.999_999_999_99] {
            let e = Euler::from_degrees(25.0, p, 100.0);
            let c = e.to_dcm();
            let back = Euler::from_dcm(&c);
            assert!(back.heading.is_finite() && back.roll.is_finite());
            assert!((back.to_dcm() - c).norm() < 1e-9, "{p}: {back:?}");
        }
    }

    #[test]
    fn rotation_vector_round_trips_near_zero_and_pi() {
        let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
        for &a in &[
            0.0,
            1e-300,
            1e-12,
            1e-5,
            1e-4,
            0.3,
            3.0,
            PI - 1e-9,
            PI - 1e-13,
        ] {
            let phi = axis * a;
            let q = rotation_vector_to_quat(&phi);
            let back = quat_to_rotation_vector(&q);
            assert!((back - phi).norm() <= 1e-15 + 1e-14 * a, "{a}: {back:?}");
            // Against the textbook Rodrigues formula (independent of the series).
            if a > 1e-6 {
                let k = skew(&axis);
                let r = Matrix3::identity() + a.sin() * k + (1.0 - a.cos()) * k * k;
                assert!((rotation_vector_to_dcm(&phi) - r).norm() < 1e-14);
            }
        }
        // −q is the same rotation.
        let q = rotation_vector_to_quat(&(axis * 2.0));
        let neg = UnitQuaternion::new_unchecked(-q.into_inner());
        assert!((quat_to_rotation_vector(&neg) - axis * 2.0).norm() < 1e-14);
        // Exactly π: either sign of the axis, same rotation.
        let c = rotation_vector_to_dcm(&(axis * PI));
        let back = dcm_to_rotation_vector(&c);
        assert!((back.norm() - PI).abs() < 1e-7);
        assert!((rotation_vector_to_dcm(&back) - c).norm() < 1e-7);
    }

    #[test]
    fn skew_is_cross_product() {
        let a = Vector3::new(1.0, -2.0, 0.5);
        let b = Vector3::new(0.3, 0.1, -4.0);
        assert!((skew(&a) * b - a.cross(&b)).norm() < 1e-15);
        assert!((unskew(&skew(&a)) - a).norm() < 1e-15);
    }
}
