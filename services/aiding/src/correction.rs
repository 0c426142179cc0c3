//! Applying a [`Correction`] to a navigation solution and to the IMU compensation, and
//! predicting a correction forward for delayed feedback.
//!
//! A correction is an estimated error (computed minus true), so it is *removed*:
//! lat −= δr_N/(R_M + h), lon −= δr_E/((R_N + h) cos φ), h −= δr_U, v −= δv,
//! q_b^n ← q(φ) ∘ q_b^n (C_b^n = (I + [φ×]) Ĉ_b^n, the quaternion rotated on the left by the
//! rotation vector φ in ENU), and the residual sensor errors are folded into the accumulated
//! compensation ([`ImuCompensation::accumulate`]).
//!
//! Timing contract of the delayed feedback (`Feedback::apply_at_seq` = a, see [`crate::aided`]):
//! the attitude and navigation stages apply δr, δv, φ to their solution *after* the
//! mechanization step of IMU sample a (so the solution published for sample a contains it);
//! the compensation stage applies δb, δs to the increments of the samples *after* a.

use ins_navmath::rotation::{rotation_vector_to_quat, wrap_pi};
use ins_navmath::{
    AttitudeState, Ellipsoid, Mechanization, NavState, NavigationState, StrapdownConfig,
};
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::dynamics::{ErrorModel, Linearization, system_matrix};
use crate::state::Correction;

/// One IMU sample's navigation solution, as the filter receives it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NavPoint {
    /// Time of the solution \[s\].
    pub t: f64,
    /// Sequence number of the IMU sample this solution is the result of.
    pub imu_seq: u64,
    /// The sample's interval \[s\].
    pub dt: f64,
    /// Geodetic latitude \[rad\].
    pub lat: f64,
    /// Longitude \[rad\].
    pub lon: f64,
    /// Height above the ellipsoid \[m\].
    pub h: f64,
    /// Velocity relative to the earth, ENU [m/s].
    pub v_enu: Vector3<f64>,
    /// Attitude q_b^n (body → ENU).
    pub q_bn: UnitQuaternion<f64>,
    /// Specific force f^b of the compensated sample (Δv/dt) [m/s²].
    pub f_b: Vector3<f64>,
    /// Angular rate ω_ib^b of the compensated sample (Δθ/dt) [rad/s].
    pub omega_b: Vector3<f64>,
}

impl NavPoint {
    /// C_b^n.
    pub fn c_bn(&self) -> Matrix3<f64> {
        self.q_bn.to_rotation_matrix().into_inner()
    }

    /// Whether every field is finite and `dt` > 0.
    pub fn is_valid(&self) -> bool {
        let q = self.q_bn.quaternion();
        [
            self.t, self.dt, self.lat, self.lon, self.h, q.w, q.i, q.j, q.k,
        ]
        .iter()
        .chain(self.v_enu.iter())
        .chain(self.f_b.iter())
        .chain(self.omega_b.iter())
        .all(|x| x.is_finite())
            && self.dt > 0.0
            && self.lat.abs() < std::f64::consts::FRAC_PI_2
    }

    /// The linearization point of the error dynamics at this solution.
    pub fn linearization(&self) -> Linearization {
        Linearization {
            lat: self.lat,
            h: self.h,
            v_enu: self.v_enu,
            q_bn: self.q_bn,
            f_b: self.f_b,
            omega_b: self.omega_b,
        }
    }
}

/// The solution `nav` with the error `c` removed (module docs); the IMU fields are unchanged
/// (see [`correct_imu`]).
pub fn apply_correction(nav: &NavPoint, c: &Correction, ellipsoid: &Ellipsoid) -> NavPoint {
    let (r_m, r_n) = ellipsoid.radii(nav.lat);
    let lat = nav.lat - c.dr_enu.y / (r_m + nav.h);
    let lon = wrap_pi(nav.lon - c.dr_enu.x / ((r_n + nav.h) * nav.lat.cos()));
    NavPoint {
        lat,
        lon,
        h: nav.h - c.dr_enu.z,
        v_enu: nav.v_enu - c.dv_enu,
        q_bn: rotation_vector_to_quat(&c.phi) * nav.q_bn,
        ..*nav
    }
}

/// The compensated specific force and rate with the residual sensor errors of `c` removed:
/// f = (f̂ − b_a)/(1 + s_a), ω = (ω̂ − b_g)/(1 + s_g) per axis.
pub fn correct_imu(
    f_b: &Vector3<f64>,
    omega_b: &Vector3<f64>,
    c: &Correction,
) -> (Vector3<f64>, Vector3<f64>) {
    let f = (f_b - c.accel_bias).component_div(&c.accel_scale.add_scalar(1.0));
    let w = (omega_b - c.gyro_bias).component_div(&c.gyro_scale.add_scalar(1.0));
    (f, w)
}

/// The correction `c`, estimated at the solution `nav`, predicted `tau` seconds later:
/// Φ(τ) δx̂ with Φ(τ) = exp(F τ) and F at `nav` (the error the solution will have then if no
/// measurement intervenes). This is what a stage applies D samples after the filter computed
/// it.
pub fn propagate_correction(
    c: &Correction,
    nav: &NavPoint,
    tau: f64,
    model: &ErrorModel,
) -> Correction {
    if tau <= 0.0 {
        return *c;
    }
    let f = system_matrix(model, &nav.linearization());
    Correction::from_vector(&crate::blocks::expm_apply(&f, &c.to_vector(), tau))
}

/// The accumulated IMU compensation: the compensated output is (measured − b̂)/(1 + ŝ)
/// per axis (crate docs, sensor model).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ImuCompensation {
    /// Gyro bias estimate b̂_g [rad/s].
    pub gyro_bias: Vector3<f64>,
    /// Accelerometer bias estimate b̂_a [m/s²].
    pub accel_bias: Vector3<f64>,
    /// Gyro scale-factor estimate ŝ_g.
    pub gyro_scale: Vector3<f64>,
    /// Accelerometer scale-factor estimate ŝ_a.
    pub accel_scale: Vector3<f64>,
}

impl ImuCompensation {
    /// Folds in the residual errors of `c`, exactly: with measured = (1 + s) x + b and the
    /// residuals δs, δb of the output compensated by (b̂, ŝ), the new estimates are
    /// ŝ' = ŝ + (1 + ŝ) δs and b̂' = b̂ + (1 + ŝ) δb.
    pub fn accumulate(&mut self, c: &Correction) {
        let one_g = self.gyro_scale.add_scalar(1.0);
        let one_a = self.accel_scale.add_scalar(1.0);
        self.gyro_bias += one_g.component_mul(&c.gyro_bias);
        self.accel_bias += one_a.component_mul(&c.accel_bias);
        self.gyro_scale += one_g.component_mul(&c.gyro_scale);
        self.accel_scale += one_a.component_mul(&c.accel_scale);
    }

    /// Compensates the measured increments Δθ \[rad\], Δv [m/s] of an interval `dt` \[s\]:
    /// (Δθ − b̂_g dt)/(1 + ŝ_g), (Δv − b̂_a dt)/(1 + ŝ_a).
    pub fn compensate(
        &self,
        dtheta: &Vector3<f64>,
        dv: &Vector3<f64>,
        dt: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        (
            (dtheta - self.gyro_bias * dt).component_div(&self.gyro_scale.add_scalar(1.0)),
            (dv - self.accel_bias * dt).component_div(&self.accel_scale.add_scalar(1.0)),
        )
    }
}

fn quat(a: &[f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::new_normalize(Quaternion::new(a[0], a[1], a[2], a[3]))
}

fn array(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

fn rz(a: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a)
}

/// Removes the navigation part of `c` from the navigation half's state (position, velocity,
/// held height) of the `ins-navigation` stage, for either mechanization frame; returns the
/// wander angles (ε before, ε after) for [`apply_to_attitude_state`].
///
/// The position is corrected as a rotation of C_e^n, so it stays valid in the wander frame at
/// the poles: moving the solution by −δr turns the ENU frame by
/// θ = [δr_N/(R_M + h), −δr_E/(R_N + h), −δr_E tan φ/(R_N + h)] (the transport rate's form);
/// the wander frame takes its horizontal part in its own axes and no vertical part (its
/// wander angle changes instead). The velocity is corrected in ENU and expressed in the new
/// frame. A held height is moved with the solution; the external aiding height is not.
pub fn apply_to_navigation_state(
    config: &StrapdownConfig,
    state: &mut NavigationState,
    c: &Correction,
) -> (f64, f64) {
    let q_en = quat(&state.q_en);
    let b = q_en.to_rotation_matrix().into_inner();
    let lat = b[(2, 2)].atan2(b[(0, 2)].hypot(b[(1, 2)]));
    let eps = b[(0, 2)].atan2(b[(1, 2)]);
    let (r_m, r_n) = config.ellipsoid.radii(lat);
    let (rm, rn) = (r_m + state.h, r_n + state.h);
    let theta_enu = Vector3::new(c.dr_enu.y / rm, -c.dr_enu.x / rn, 0.0);
    let theta = match config.mechanization {
        Mechanization::LocalLevel => {
            theta_enu + Vector3::new(0.0, 0.0, -c.dr_enu.x * lat.tan() / rn)
        }
        Mechanization::WanderAzimuth => rz(-eps) * theta_enu,
    };
    let q_en_new = rotation_vector_to_quat(&-theta) * q_en;
    let b_new = q_en_new.to_rotation_matrix().into_inner();
    let eps_new = b_new[(0, 2)].atan2(b_new[(1, 2)]);
    let v_enu = rz(eps) * Vector3::from(state.v_n) - c.dv_enu;
    state.q_en = array(&q_en_new);
    state.v_n = (rz(-eps_new) * v_enu).into();
    state.h -= c.dr_enu.z;
    state.h_hold -= c.dr_enu.z;
    (eps, eps_new)
}

/// Removes the attitude error φ of `c` from the attitude half's state (the `ins-attitude`
/// stage): C_b^ENU ← q(φ) C_b^ENU, with C_b^ENU = Rz(ε) C_b^w before and the new mechanization
/// frame's ε after the position correction (from [`apply_to_navigation_state`]; both 0 for
/// the local-level frame).
pub fn apply_to_attitude_state(
    state: &mut AttitudeState,
    c: &Correction,
    eps_before: f64,
    eps_after: f64,
) {
    let q_bn_enu = rotation_vector_to_quat(&c.phi) * rz(eps_before) * quat(&state.q_bn);
    state.q_bn = array(&(rz(-eps_after) * q_bn_enu));
}

/// Removes the navigation part of `c` from a [`Strapdown`](ins_navmath::Strapdown) state
/// (resume it with `Strapdown::from_state`): [`apply_to_navigation_state`] and
/// [`apply_to_attitude_state`] on its two halves.
pub fn apply_to_nav_state(config: &StrapdownConfig, state: &mut NavState, c: &Correction) {
    let mut nav = NavigationState {
        t: state.t,
        q_en: state.q_en,
        v_n: state.v_n,
        h: state.h,
        prev_dv_n: state.prev_dv_n,
        vert_accel_corr: state.vert_accel_corr,
        h_aid: state.h_aid,
        t_aid: state.t_aid,
        h_hold: state.h_hold,
        height_held: state.height_held,
    };
    let (eps, eps_new) = apply_to_navigation_state(config, &mut nav, c);
    let mut att = AttitudeState {
        t: state.t,
        q_bn: state.q_bn,
        prev_dtheta: state.prev_dtheta,
        prev_dv: state.prev_dv,
        prev2_dtheta: state.prev2_dtheta,
        prev2_dv: state.prev2_dv,
        n_prev: state.n_prev,
    };
    apply_to_attitude_state(&mut att, c, eps, eps_new);
    state.q_en = nav.q_en;
    state.v_n = nav.v_n;
    state.h = nav.h;
    state.h_hold = nav.h_hold;
    state.q_bn = att.q_bn;
}

#[cfg(test)]
mod tests {
    use super::*;
    use ins_navmath::{Euler, InitialState, Strapdown};

    fn nav() -> NavPoint {
        NavPoint {
            t: 10.0,
            imu_seq: 1000,
            dt: 0.01,
            lat: 0.95,
            lon: -0.3,
            h: 120.0,
            v_enu: Vector3::new(12.0, -5.0, 0.3),
            q_bn: Euler::from_degrees(3.0, -2.0, 250.0).to_quat(),
            f_b: Vector3::new(0.1, 0.2, 9.8),
            omega_b: Vector3::new(0.0, 0.0, 0.1),
        }
    }

    fn correction() -> Correction {
        Correction {
            dr_enu: Vector3::new(4.0, -7.0, 2.0),
            dv_enu: Vector3::new(0.2, -0.1, 0.05),
            phi: Vector3::new(1e-3, -2e-3, 0.03),
            ..Default::default()
        }
    }

    #[test]
    fn nav_state_and_nav_point_corrections_agree() {
        // Two independent routes: lat/lon by the radii, and C_e^n rotated in either frame.
        let n = nav();
        let c = correction();
        let want = apply_correction(&n, &c, &Ellipsoid::WGS84);
        for mech in [Mechanization::LocalLevel, Mechanization::WanderAzimuth] {
            let cfg = StrapdownConfig {
                mechanization: mech,
                ..Default::default()
            };
            let init = InitialState {
                t: n.t,
                lat: n.lat,
                lon: n.lon,
                h: n.h,
                v_enu: n.v_enu,
                q_bn: n.q_bn,
                wander_angle: 0.8,
            };
            let sd = Strapdown::new(cfg, &init).unwrap();
            let mut st = *sd.state();
            apply_to_nav_state(&cfg, &mut st, &c);
            let got = Strapdown::from_state(cfg, st);
            let (r_m, _) = Ellipsoid::WGS84.radii(n.lat);
            // Second-order differences of the two routes: δr²/R ≈ 1e-5 m.
            assert!((got.lat() - want.lat).abs() * r_m < 1e-4, "{mech:?}");
            assert!((got.lon() - want.lon).abs() * r_m * n.lat.cos() < 1e-4);
            assert!((got.h() - want.h).abs() < 1e-12);
            assert!((got.v_enu() - want.v_enu).norm() < 1e-9);
            assert!(got.q_bn().angle_to(&want.q_bn) < 1e-9, "{mech:?}");
        }
    }

    #[test]
    fn attitude_correction_is_the_left_rotation_of_the_convention() {
        // C_true = (I + [φ×]) Ĉ to first order.
        let n = nav();
        let c = correction();
        let got = apply_correction(&n, &c, &Ellipsoid::WGS84).c_bn();
        let want = (Matrix3::identity() + ins_navmath::skew(&c.phi)) * n.c_bn();
        assert!((got - want).amax() < c.phi.norm_squared());
        // Heading error of a level attitude is φ_U: removing φ_U = 0.03 lowers the heading.
        let h0 = Euler::from_quat(&n.q_bn).heading;
        let h1 = Euler::from_quat(&apply_correction(&n, &c, &Ellipsoid::WGS84).q_bn).heading;
        assert!(((h0 - h1) - 0.03).abs() < 2e-3, "{}", h0 - h1);
    }

    #[test]
    fn compensation_accumulates_exactly() {
        // True rate x; sensor (1 + s) x + b. Two corrections of the residuals must leave the
        // output exact.
        let (s, b) = (
            Vector3::new(0.01, -0.02, 0.005),
            Vector3::new(1e-3, 2e-3, -5e-4),
        );
        let x = Vector3::new(0.3, -0.2, 0.1);
        let meas = (x.component_mul(&s.add_scalar(1.0)) + b) * 0.01;
        let mut comp = ImuCompensation::default();
        for frac in [0.6, 1.0] {
            let (w, _) = comp.compensate(&meas, &Vector3::zeros(), 0.01);
            let w = w / 0.01;
            // Residuals of the current output: ŵ = x (1 + δs) + δb.
            let one = comp.gyro_scale.add_scalar(1.0);
            let ds = (s.add_scalar(1.0)).component_div(&one).add_scalar(-1.0) * frac;
            let db = (b - comp.gyro_bias).component_div(&one) * frac;
            if frac == 1.0 {
                assert!((w - (x.component_mul(&ds.add_scalar(1.0)) + db)).norm() < 1e-12);
            }
            comp.accumulate(&Correction {
                gyro_scale: ds,
                gyro_bias: db,
                ..Default::default()
            });
        }
        let (w, _) = comp.compensate(&meas, &Vector3::zeros(), 0.01);
        assert!((w / 0.01 - x).norm() < 1e-12);
        let (f, w2) = correct_imu(
            &Vector3::new(1.0, 1.0, 1.0),
            &Vector3::zeros(),
            &Correction {
                accel_bias: Vector3::new(0.5, 0.0, 0.0),
                accel_scale: Vector3::new(0.0, 1.0, 0.0),
                ..Default::default()
            },
        );
        assert_eq!(f, Vector3::new(0.5, 0.5, 1.0));
        assert_eq!(w2, Vector3::zeros());
    }
}
