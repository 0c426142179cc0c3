//! Strapdown mechanization: attitude, velocity and position from IMU increments.
//!
//! Follows ALGORITHMS.md "Attitude update", "Navigation equations" and "Vertical channel":
//!
//! - attitude q_b^n(k) = q(−ζ_k) ∘ q_b^n(k−1) ∘ q(φ_k), φ_k = Δθ_k + (1/12) Δθ_{k−1} × Δθ_k
//!   (two-sample coning; by default the three-sample extension of [`ConingOrder::ThreeSample`]),
//!   ζ_k = ω_in^n Δt at mid-interval, normalised every step;
//! - velocity v(k) = v(k−1) + Δv_sf^n + (g^n − (2ω_ie^n + ω_en^n) × v) Δt with
//!   Δv_sf^n = (I − ½[ζ×]) C_b^n(k−1) (Δv + ½ Δθ × Δv + (1/12)(Δθ_{k−1} × Δv + Δv_{k−1} × Δθ))
//!   (rotation and sculling compensation); Coriolis and gravity at the extrapolated mid-interval;
//! - position as the direction-cosine matrix B = C_e^n (kept as a quaternion) integrated with the
//!   frame rate of the *average* of the old and new velocity (trapezoid), height likewise.
//!
//! The navigation frame is either ENU ([`Mechanization::LocalLevel`], singular at the poles
//! through tan φ) or the wander-azimuth frame ([`Mechanization::WanderAzimuth`], the notes'
//! "all-world" algorithm: no frame rotation about Up relative to the earth). In the wander frame
//! the transport rate is ρ = F (u × v) with the curvature matrix written without the wander
//! angle: F = I/(R_N + h) + k [[b23², −b13 b23], [−b13 b23, b13²]],
//! k = a e² / ((1 − e² sin²φ)^{3/2} (R_M + h)(R_N + h)), which is regular at the poles
//! (k b13² = (1/(R_M+h) − 1/(R_N+h)) sin²ε etc.). Latitude, longitude and wander angle are read
//! from B: λ = atan2(b32, b31), φ = atan2(b33, √(b13² + b23²)), ε = atan2(b13, b23); the true
//! heading is the wander-frame heading minus ε.
//!
//! Vertical channel: a third-order loop on the difference to an external (barometric) height,
//! with gains placing a triple pole at −1/τ: k1 = 3/τ, k2 = 3/τ² + 2ν², k3 = 1/τ³ (ν² = g/R
//! cancels the channel's instability). Without fresh aiding the height is *held* at the last
//! aided (or initial) value with zero vertical velocity and [`HeightMode::Held`] is reported.

use crate::earth::{Ellipsoid, GravityModel};
use crate::halves::{
    AttitudeState, AttitudeUpdate, NavigationState, NavigationUpdate, check_increments,
};
use crate::rotation::{Euler, wrap_pi};
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// Which navigation frame the mechanization integrates in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Mechanization {
    /// Local-level ENU (transport rate with the v_E tan φ/(R_N + h) vertical term); not usable
    /// within ~0.06 mm·(1/cos φ) of the poles: [`StepError::PoleInLocalLevel`].
    LocalLevel,
    /// Wander azimuth ("all-world"): valid everywhere including the poles (the default).
    #[default]
    WanderAzimuth,
}

/// Order of the coning and sculling corrections.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum ConingOrder {
    /// No coning/sculling terms (φ = Δθ); kept to show what the corrections buy.
    FirstOrder,
    /// Two-sample (previous and current increment) coning and sculling, ALGORITHMS.md:
    /// φ = Δθ_k + (1/12) Δθ_{k−1} × Δθ_k. Its residual drift under pure coning of half-angle
    /// product θ₁θ₂ at frequency ω is θ₁θ₂ x⁵/(60 Δt) with x = ωΔt.
    TwoSample,
    /// Three-sample (two previous increments) coning and sculling (the default):
    /// φ = Δθ_k + ((7/60) Δθ_{k−1} − (1/60) Δθ_{k−2}) × Δθ_k, the coefficients that also null
    /// the x⁵ term of the pure-coning error (residual O(x⁷)); for slowly varying rates it
    /// reduces to the two-sample form (7/60 − 2/60 = 1/12). Sculling uses the same weights.
    #[default]
    ThreeSample,
}

/// How the height is currently obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum HeightMode {
    /// Damped by external height aiding (the loop is running).
    Aided,
    /// No fresh aiding: height held at the last aided or initial value, vertical velocity 0.
    Held,
}

/// Configuration of [`Strapdown`] (not part of [`NavState`]: a resumed stage reads it again
/// from its config file).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StrapdownConfig {
    /// Reference ellipsoid.
    pub ellipsoid: Ellipsoid,
    /// Normal-gravity model.
    pub gravity: GravityModel,
    /// Navigation frame.
    pub mechanization: Mechanization,
    /// Coning/sculling order.
    pub coning: ConingOrder,
    /// Time constant τ [s] of the third-order baro loop (triple pole at −1/τ).
    pub baro_time_constant_s: f64,
    /// Aiding older than this [s] no longer counts: the height is held.
    pub aiding_timeout_s: f64,
}

impl Default for StrapdownConfig {
    fn default() -> Self {
        Self {
            ellipsoid: Ellipsoid::WGS84,
            gravity: GravityModel::Somigliana,
            mechanization: Mechanization::WanderAzimuth,
            coning: ConingOrder::TwoSample,
            baro_time_constant_s: 20.0,
            aiding_timeout_s: 1.0,
        }
    }
}

/// Initial navigation solution.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct InitialState {
    /// Time [s].
    pub t: f64,
    /// Geodetic latitude [rad].
    pub lat: f64,
    /// Longitude [rad].
    pub lon: f64,
    /// Height above the ellipsoid [m].
    pub h: f64,
    /// Velocity relative to the earth, ENU [m/s].
    pub v_enu: Vector3<f64>,
    /// Attitude q_b^n (ENU).
    pub q_bn: UnitQuaternion<f64>,
    /// Initial wander angle ε [rad] (0: the wander frame starts as ENU; ignored for
    /// [`Mechanization::LocalLevel`]).
    pub wander_angle: f64,
}

/// The complete internal state of a [`Strapdown`], as plain `f64` data (`#[repr(C)]`), so a
/// stage can copy it into a fixed-size sample and a restarted stage resumes bit-exactly with
/// [`Strapdown::from_state`]. Quaternions are `[w, x, y, z]`. The navigation frame `n` here is
/// ENU or the wander frame, per [`StrapdownConfig::mechanization`].
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[repr(C)]
pub struct NavState {
    /// Time of the solution [s].
    pub t: f64,
    /// q_e^n: earth to navigation frame (the position and wander angle).
    pub q_en: [f64; 4],
    /// q_b^n: body to navigation frame (the attitude).
    pub q_bn: [f64; 4],
    /// Velocity relative to the earth in the navigation frame [m/s].
    pub v_n: [f64; 3],
    /// Height above the ellipsoid [m].
    pub h: f64,
    /// Previous Δθ [rad] (for the two-sample corrections).
    pub prev_dtheta: [f64; 3],
    /// Previous Δv [m/s].
    pub prev_dv: [f64; 3],
    /// Previous step's change of v_n [m/s] (extrapolates the mid-interval velocity).
    pub prev_dv_n: [f64; 3],
    /// Δθ two samples back [rad] (three-sample corrections).
    pub prev2_dtheta: [f64; 3],
    /// Δv two samples back [m/s].
    pub prev2_dv: [f64; 3],
    /// Number of previous samples held (0, 1 or 2).
    pub n_prev: f64,
    /// Vertical-loop acceleration correction [m/s²] (third-order state).
    pub vert_accel_corr: f64,
    /// Last aiding height [m].
    pub h_aid: f64,
    /// Time of the last aiding height [s] (−∞ when none has come).
    pub t_aid: f64,
    /// Height held while unaided [m].
    pub h_hold: f64,
    /// 1.0 while the height is held ([`HeightMode::Held`]), 0.0 while aided.
    pub height_held: f64,
}

/// Why [`Strapdown::new`] refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InitError {
    /// An initial value is NaN or infinite.
    #[error("initial state field `{field}` is not finite; give a finite value")]
    NonFinite {
        /// The offending field.
        field: &'static str,
    },
    /// A configuration value is out of range.
    #[error("config field `{field}` = {value} is invalid: it must be finite and > 0")]
    BadConfig {
        /// The offending field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// Local-level mechanization cannot start at a pole.
    #[error(
        "local-level (ENU) mechanization cannot start at latitude {lat_deg}°; use WanderAzimuth"
    )]
    PoleInLocalLevel {
        /// The latitude [deg].
        lat_deg: f64,
    },
}

/// Why [`Strapdown::step`] refused a sample (the state is left unchanged).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StepError {
    /// An increment is NaN or infinite.
    #[error(
        "non-finite IMU increment at t = {t} s (dtheta = {dtheta:?} rad, dv = {dv:?} m/s); sample skipped, check the IMU stage"
    )]
    NonFiniteIncrement {
        /// Solution time [s].
        t: f64,
        /// The Δθ given.
        dtheta: [f64; 3],
        /// The Δv given.
        dv: [f64; 3],
    },
    /// The sample interval is not finite and positive.
    #[error("sample interval dt = {dt} s at t = {t} s is invalid: it must be finite and > 0")]
    InvalidInterval {
        /// Solution time [s].
        t: f64,
        /// The interval given.
        dt: f64,
    },
    /// The frame rate ω_in^n given to the attitude half is NaN or infinite.
    #[error(
        "non-finite frame rate {omega:?} rad/s at t = {t} s; sample skipped, check the navigation feedback"
    )]
    NonFiniteFrameRate {
        /// Solution time [s].
        t: f64,
        /// The rate given.
        omega: [f64; 3],
    },
    /// The local-level frame reached a pole (tan φ singularity).
    #[error(
        "local-level (ENU) mechanization reached latitude {lat_deg}° at t = {t} s; use WanderAzimuth"
    )]
    PoleInLocalLevel {
        /// Solution time [s].
        t: f64,
        /// Latitude [deg].
        lat_deg: f64,
    },
}

/// Why [`Strapdown::aid_height`] refused an aiding value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AidingError {
    /// The height is NaN or infinite.
    #[error("aiding height {h} m at t = {t} s is not finite; ignored")]
    NonFiniteHeight {
        /// Solution time [s].
        t: f64,
        /// The height given.
        h: f64,
    },
}

/// The strapdown mechanization: a plain struct stepped with IMU increments.
///
/// It is the zero-lag composition of the two halves ([`AttitudeUpdate`], [`NavigationUpdate`]);
/// `state` is their joined state, kept up to date for [`Strapdown::state`].
#[derive(Debug, Clone)]
pub struct Strapdown {
    att: AttitudeUpdate,
    nav: NavigationUpdate,
    state: NavState,
}

/// Below this cos φ the local-level frame is refused (tan φ > 1e9).
pub(crate) const LOCAL_LEVEL_MIN_COS_LAT: f64 = 1e-9;

pub(crate) fn quat_to_array(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

pub(crate) fn quat_from_array(a: &[f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(a[0], a[1], a[2], a[3]))
}

pub(crate) fn rz(a: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a)
}

impl NavState {
    /// The state of the two halves joined.
    fn join(a: &AttitudeState, n: &NavigationState) -> NavState {
        NavState {
            t: n.t,
            q_en: n.q_en,
            q_bn: a.q_bn,
            v_n: n.v_n,
            h: n.h,
            prev_dtheta: a.prev_dtheta,
            prev_dv: a.prev_dv,
            prev_dv_n: n.prev_dv_n,
            prev2_dtheta: a.prev2_dtheta,
            prev2_dv: a.prev2_dv,
            n_prev: a.n_prev,
            vert_accel_corr: n.vert_accel_corr,
            h_aid: n.h_aid,
            t_aid: n.t_aid,
            h_hold: n.h_hold,
            height_held: n.height_held,
        }
    }

    /// The attitude half of the state.
    fn attitude(&self) -> AttitudeState {
        AttitudeState {
            t: self.t,
            q_bn: self.q_bn,
            prev_dtheta: self.prev_dtheta,
            prev_dv: self.prev_dv,
            prev2_dtheta: self.prev2_dtheta,
            prev2_dv: self.prev2_dv,
            n_prev: self.n_prev,
        }
    }

    /// The navigation half of the state.
    fn navigation(&self) -> NavigationState {
        NavigationState {
            t: self.t,
            q_en: self.q_en,
            v_n: self.v_n,
            h: self.h,
            prev_dv_n: self.prev_dv_n,
            vert_accel_corr: self.vert_accel_corr,
            h_aid: self.h_aid,
            t_aid: self.t_aid,
            h_hold: self.h_hold,
            height_held: self.height_held,
        }
    }
}

impl Strapdown {
    /// Starts the mechanization from an initial solution.
    pub fn new(config: StrapdownConfig, init: &InitialState) -> Result<Self, InitError> {
        let nav = NavigationUpdate::new(config, init)?;
        let q_bn = NavigationUpdate::initial_attitude(&config, init);
        let att = AttitudeUpdate::new(config.coning, init.t, &q_bn);
        Ok(Self::from_halves(att, nav))
    }

    fn from_halves(att: AttitudeUpdate, nav: NavigationUpdate) -> Self {
        let state = NavState::join(att.state(), nav.state());
        Self { att, nav, state }
    }

    /// The attitude half of the state.
    pub fn attitude_state(&self) -> AttitudeState {
        *self.att.state()
    }

    /// The navigation half of the state.
    pub fn navigation_state(&self) -> NavigationState {
        *self.nav.state()
    }

    /// Resumes from a saved state (bit-exact continuation with the same config).
    pub fn from_state(config: StrapdownConfig, state: NavState) -> Self {
        Self {
            att: AttitudeUpdate::from_state(config.coning, state.attitude()),
            nav: NavigationUpdate::from_state(config, state.navigation()),
            state,
        }
    }

    /// The complete internal state.
    pub fn state(&self) -> &NavState {
        &self.state
    }

    /// The configuration.
    pub fn config(&self) -> &StrapdownConfig {
        self.nav.config()
    }

    /// Feeds an external (barometric) height [m] valid at the current solution time; it damps
    /// the vertical channel for the next steps until it is older than the aiding timeout.
    pub fn aid_height(&mut self, h: f64) -> Result<(), AidingError> {
        self.nav.aid_height(h)?;
        self.state = NavState::join(self.att.state(), self.nav.state());
        Ok(())
    }

    /// Transport rate ρ^n of the navigation frame for velocity `v` at height `h`
    /// (see the module docs for the wander-frame curvature matrix).
    #[cfg(test)]
    fn frame_rate(&self, b: &Matrix3<f64>, h: f64, v: &Vector3<f64>) -> Vector3<f64> {
        self.nav.transport_rate(b, h, v)
    }

    /// One mechanization step with the increments Δθ [rad] and Δv [m/s] over `dt` [s]
    /// (equal intervals assumed by the two-sample corrections). On error the state is unchanged.
    ///
    /// This is the composition of the two halves with zero lag: the attitude half gets the
    /// navigation half's mid-interval frame rate ([`NavigationUpdate::frame_rate_mid`]).
    pub fn step(
        &mut self,
        dtheta: Vector3<f64>,
        dv: Vector3<f64>,
        dt: f64,
    ) -> Result<(), StepError> {
        check_increments(self.state.t, &dtheta, &dv, dt)?;
        let mut nav = self.nav.clone();
        let omega_in_n = nav.frame_rate_mid(dt)?;
        let mut att = self.att.clone();
        let dv_sf_n = att.step(dtheta, dv, dt, omega_in_n)?;
        nav.step(dv_sf_n, dt)?;
        *self = Self::from_halves(att, nav);
        Ok(())
    }

    #[cfg(test)]
    fn b(&self) -> Matrix3<f64> {
        self.nav.c_en()
    }

    /// Solution time [s].
    pub fn time(&self) -> f64 {
        self.state.t
    }

    /// Geodetic latitude [rad].
    pub fn lat(&self) -> f64 {
        self.nav.lat()
    }

    /// Longitude [rad] in (−π, π] (arbitrary exactly at a pole).
    pub fn lon(&self) -> f64 {
        self.nav.lon()
    }

    /// Height above the ellipsoid [m].
    pub fn h(&self) -> f64 {
        self.nav.h()
    }

    /// Wander angle ε [rad] (≈ 0 for local level; undefined exactly at a pole).
    pub fn wander_angle(&self) -> f64 {
        self.nav.wander_angle()
    }

    /// C_e^n: earth to navigation (ENU or wander) frame.
    pub fn c_en(&self) -> Matrix3<f64> {
        self.nav.c_en()
    }

    /// ECEF position [m].
    pub fn position_ecef(&self) -> Vector3<f64> {
        self.nav.position_ecef()
    }

    /// Velocity in the navigation frame (ENU or wander) [m/s].
    pub fn v_n(&self) -> Vector3<f64> {
        self.nav.v_n()
    }

    /// Velocity relative to the earth in ENU [m/s].
    pub fn v_enu(&self) -> Vector3<f64> {
        self.nav.v_enu()
    }

    /// Attitude relative to the navigation frame (ENU or wander).
    pub fn q_bn_nav(&self) -> UnitQuaternion<f64> {
        self.att.q_bn()
    }

    /// Attitude q_b^n relative to ENU (C_b^ENU = Rz(ε) C_b^w).
    pub fn q_bn(&self) -> UnitQuaternion<f64> {
        self.nav.attitude_to_enu(&self.q_bn_nav())
    }

    /// Roll, pitch and true heading.
    pub fn euler(&self) -> Euler {
        Euler::from_quat(&self.q_bn())
    }

    /// Roll [rad].
    pub fn roll(&self) -> f64 {
        self.euler().roll
    }

    /// Pitch [rad].
    pub fn pitch(&self) -> f64 {
        self.euler().pitch
    }

    /// True heading [rad], [0, 2π).
    pub fn heading(&self) -> f64 {
        self.euler().heading
    }

    /// Heading relative to the wander frame's y axis [rad], (−π, π]; continuous at the poles.
    pub fn wander_heading(&self) -> f64 {
        wrap_pi(Euler::from_quat(&self.q_bn_nav()).heading)
    }

    /// How the height is currently obtained.
    pub fn height_mode(&self) -> HeightMode {
        self.nav.height_mode()
    }

    /// A snapshot of the solution.
    pub fn solution(&self) -> Solution {
        Solution {
            t: self.state.t,
            lat: self.lat(),
            lon: self.lon(),
            h: self.state.h,
            v_enu: self.v_enu(),
            q_bn: self.q_bn(),
            euler: self.euler(),
            wander_angle: self.wander_angle(),
            height_mode: self.height_mode(),
        }
    }
}

/// The navigation solution at one time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solution {
    /// Time [s].
    pub t: f64,
    /// Latitude [rad].
    pub lat: f64,
    /// Longitude [rad].
    pub lon: f64,
    /// Height [m].
    pub h: f64,
    /// ENU velocity [m/s].
    pub v_enu: Vector3<f64>,
    /// Attitude q_b^n (ENU).
    pub q_bn: UnitQuaternion<f64>,
    /// Roll, pitch, true heading.
    pub euler: Euler,
    /// Wander angle [rad].
    pub wander_angle: f64,
    /// Whether the height is aided or held (flagged when unaided).
    pub height_mode: HeightMode,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn init(lat: f64) -> InitialState {
        InitialState {
            t: 0.0,
            lat,
            lon: 0.4,
            h: 100.0,
            v_enu: Vector3::new(3.0, -4.0, 0.5),
            q_bn: Euler::from_degrees(1.0, 2.0, 237.0).to_quat(),
            wander_angle: 0.7,
        }
    }

    #[test]
    fn initial_solution_reads_back() {
        for mech in [Mechanization::LocalLevel, Mechanization::WanderAzimuth] {
            let cfg = StrapdownConfig {
                mechanization: mech,
                ..Default::default()
            };
            let s = Strapdown::new(cfg, &init(-0.6)).unwrap();
            assert!((s.lat() + 0.6).abs() < 1e-15);
            assert!((s.lon() - 0.4).abs() < 1e-15);
            assert!((s.v_enu() - Vector3::new(3.0, -4.0, 0.5)).norm() < 1e-14);
            assert!((s.heading().to_degrees() - 237.0).abs() < 1e-10);
            let eps = if mech == Mechanization::LocalLevel {
                0.0
            } else {
                0.7
            };
            assert!((s.wander_angle() - eps).abs() < 1e-14);
            assert_eq!(s.height_mode(), HeightMode::Held);
        }
    }

    #[test]
    fn bad_input_is_an_error_and_leaves_state() {
        let mut s = Strapdown::new(StrapdownConfig::default(), &init(0.3)).unwrap();
        let before = *s.state();
        let e = s.step(Vector3::new(f64::NAN, 0.0, 0.0), Vector3::zeros(), 0.005);
        assert!(matches!(e, Err(StepError::NonFiniteIncrement { .. })));
        let e = s.step(Vector3::zeros(), Vector3::zeros(), 0.0);
        assert!(matches!(e, Err(StepError::InvalidInterval { .. })));
        assert!(s.aid_height(f64::INFINITY).is_err());
        assert_eq!(*s.state(), before);
        let mut i = init(0.3);
        i.lat = f64::NAN;
        assert!(Strapdown::new(StrapdownConfig::default(), &i).is_err());
        let cfg = StrapdownConfig {
            mechanization: Mechanization::LocalLevel,
            ..Default::default()
        };
        assert!(Strapdown::new(cfg, &init(std::f64::consts::FRAC_PI_2)).is_err());
    }

    #[test]
    fn wander_transport_rate_equals_enu_formula() {
        // The curvature-matrix form must equal ALGORITHMS.md's ENU ρ rotated into the wander
        // frame, for any wander angle.
        let cfg = StrapdownConfig::default();
        let mut i = init(0.9);
        for eps in [0.0, 0.7, -2.5] {
            i.wander_angle = eps;
            let s = Strapdown::new(cfg, &i).unwrap();
            let rho_w = s.frame_rate(&s.b(), i.h, &s.v_n());
            let rho_enu = cfg.ellipsoid.transport_rate(i.lat, i.h, &i.v_enu);
            let expect = rz(-eps) * Vector3::new(rho_enu.x, rho_enu.y, 0.0);
            assert!((rho_w - expect).norm() < 1e-20, "{eps}");
        }
    }
}
