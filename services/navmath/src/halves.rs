//! The strapdown mechanization split into its two halves, so that they can run in two
//! processes (`ins-attitude` and `ins-navigation`):
//!
//! - [`AttitudeUpdate`] (the notes' "left part"): q_b^n and the coning/sculling history;
//!   [`AttitudeUpdate::step`] takes Δθ, Δv and the frame rate ω_in^n *from outside* and returns
//!   the rotation- and sculling-compensated specific-force increment Δv_sf^n;
//! - [`NavigationUpdate`]: the position q_e^n (with the wander angle), v^n, h, the vertical
//!   loop and the aiding state; [`NavigationUpdate::step`] adds gravity and Coriolis to Δv_sf^n
//!   and integrates velocity and position (trapezoid); [`NavigationUpdate::frame_rate`] gives
//!   ω_in^n for the attitude half.
//!
//! [`crate::Strapdown`] is exactly their composition with zero lag (it feeds the attitude half
//! with [`NavigationUpdate::frame_rate_mid`], the mid-interval extrapolation). In the
//! multi-process arrangement the attitude half uses the frame rate of the navigation state a
//! fixed number of samples earlier (README "Frame-rate feedback").
//!
//! Both states are `#[repr(C)]` plain `f64` data, so a stage can copy them into a shared-memory
//! sample and a restarted stage resumes bit-exactly with `from_state`.
//! Equations: ALGORITHMS.md "Attitude update", "Navigation equations", "Vertical channel".

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::earth::{EARTH_RATE, c_ne};
use crate::rotation::{Euler, rotation_vector_to_quat, skew};
use crate::strapdown::{
    AidingError, ConingOrder, HeightMode, InitError, InitialState, LOCAL_LEVEL_MIN_COS_LAT,
    Mechanization, StepError, StrapdownConfig, quat_from_array, quat_to_array, rz,
};

/// Checks the IMU increments Δθ, Δv and the interval `dt` of a step at solution time `t`.
pub(crate) fn check_increments(
    t: f64,
    dtheta: &Vector3<f64>,
    dv: &Vector3<f64>,
    dt: f64,
) -> Result<(), StepError> {
    if !(dtheta.iter().chain(dv.iter()).all(|x| x.is_finite())) {
        return Err(StepError::NonFiniteIncrement {
            t,
            dtheta: (*dtheta).into(),
            dv: (*dv).into(),
        });
    }
    if !(dt.is_finite() && dt > 0.0) {
        return Err(StepError::InvalidInterval { t, dt });
    }
    Ok(())
}

/// State of the attitude half, plain `f64` data. Quaternions are `[w, x, y, z]`; `n` is the
/// mechanization frame (ENU or wander).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[repr(C)]
pub struct AttitudeState {
    /// Time of the attitude [s].
    pub t: f64,
    /// q_b^n: body to mechanization frame.
    pub q_bn: [f64; 4],
    /// Previous Δθ [rad].
    pub prev_dtheta: [f64; 3],
    /// Previous Δv [m/s].
    pub prev_dv: [f64; 3],
    /// Δθ two samples back [rad].
    pub prev2_dtheta: [f64; 3],
    /// Δv two samples back [m/s].
    pub prev2_dv: [f64; 3],
    /// Number of previous samples held (0, 1 or 2).
    pub n_prev: f64,
}

impl AttitudeState {
    /// Number of `f64` words of the state.
    pub const WORDS: usize = size_of::<AttitudeState>() / 8;
}

/// The attitude half of the mechanization.
#[derive(Debug, Clone)]
pub struct AttitudeUpdate {
    coning: ConingOrder,
    state: AttitudeState,
}

impl AttitudeUpdate {
    /// Starts at time `t` from the attitude `q_bn` relative to the mechanization frame (see
    /// [`NavigationUpdate::attitude_to_nav_frame`]), without increment history.
    pub fn new(coning: ConingOrder, t: f64, q_bn: &UnitQuaternion<f64>) -> Self {
        AttitudeUpdate {
            coning,
            state: AttitudeState {
                t,
                q_bn: quat_to_array(q_bn),
                ..AttitudeState::default()
            },
        }
    }

    /// Resumes from a saved state.
    pub fn from_state(coning: ConingOrder, state: AttitudeState) -> Self {
        AttitudeUpdate { coning, state }
    }

    /// The complete state.
    pub fn state(&self) -> &AttitudeState {
        &self.state
    }

    /// The coning/sculling order.
    pub fn coning(&self) -> ConingOrder {
        self.coning
    }

    /// Attitude relative to the mechanization frame.
    pub fn q_bn(&self) -> UnitQuaternion<f64> {
        quat_from_array(&self.state.q_bn)
    }

    /// Time [s].
    pub fn time(&self) -> f64 {
        self.state.t
    }

    /// One attitude update with the increments Δθ [rad], Δv [m/s] over `dt` [s] and the
    /// absolute rate ω_in^n [rad/s] of the mechanization frame over the interval. Returns
    /// Δv_sf^n, the rotation- and sculling-compensated specific-force velocity increment in the
    /// mechanization frame. On error the state is unchanged.
    pub fn step(
        &mut self,
        dtheta: Vector3<f64>,
        dv: Vector3<f64>,
        dt: f64,
        omega_in_n: Vector3<f64>,
    ) -> Result<Vector3<f64>, StepError> {
        let st = self.state;
        check_increments(st.t, &dtheta, &dv, dt)?;
        if !omega_in_n.iter().all(|x| x.is_finite()) {
            return Err(StepError::NonFiniteFrameRate {
                t: st.t,
                omega: omega_in_n.into(),
            });
        }
        let (prev_dtheta, prev_dv) = if st.n_prev >= 1.0 {
            (Vector3::from(st.prev_dtheta), Vector3::from(st.prev_dv))
        } else {
            // No history: treat the previous sample as equal to this one (zero correction).
            (dtheta, dv)
        };
        let mut coning = self.coning;
        if coning == ConingOrder::ThreeSample && st.n_prev < 2.0 {
            // Not enough history yet for the three-sample form.
            coning = ConingOrder::TwoSample;
        }
        let zeta = omega_in_n * dt;
        let q_bn = quat_from_array(&st.q_bn);
        let (phi, dv_sf_b) = match coning {
            ConingOrder::ThreeSample => {
                let (p2t, p2v) = (Vector3::from(st.prev2_dtheta), Vector3::from(st.prev2_dv));
                let (c1, c2) = (7.0 / 60.0, -1.0 / 60.0);
                let hist = c1 * prev_dtheta + c2 * p2t;
                let hist_v = c1 * prev_dv + c2 * p2v;
                (
                    dtheta + hist.cross(&dtheta),
                    dv + 0.5 * dtheta.cross(&dv) + hist.cross(&dv) + hist_v.cross(&dtheta),
                )
            }
            ConingOrder::TwoSample => (
                dtheta + prev_dtheta.cross(&dtheta) / 12.0,
                dv + 0.5 * dtheta.cross(&dv)
                    + (prev_dtheta.cross(&dv) + prev_dv.cross(&dtheta)) / 12.0,
            ),
            ConingOrder::FirstOrder => (dtheta, dv + 0.5 * dtheta.cross(&dv)),
        };
        let q_bn_new = UnitQuaternion::new_normalize(
            (rotation_vector_to_quat(&-zeta) * q_bn * rotation_vector_to_quat(&phi)).into_inner(),
        );
        let dv_sf_n = (Matrix3::identity() - 0.5 * skew(&zeta)) * (q_bn * dv_sf_b);
        let s = &mut self.state;
        s.t = st.t + dt;
        s.q_bn = quat_to_array(&q_bn_new);
        s.prev2_dtheta = st.prev_dtheta;
        s.prev2_dv = st.prev_dv;
        s.prev_dtheta = dtheta.into();
        s.prev_dv = dv.into();
        s.n_prev = (st.n_prev + 1.0).min(2.0);
        Ok(dv_sf_n)
    }
}

/// State of the navigation half, plain `f64` data. Quaternions are `[w, x, y, z]`; `n` is the
/// mechanization frame (ENU or wander).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[repr(C)]
pub struct NavigationState {
    /// Time of the solution [s].
    pub t: f64,
    /// q_e^n: earth to mechanization frame (the position and wander angle).
    pub q_en: [f64; 4],
    /// Velocity relative to the earth in the mechanization frame [m/s].
    pub v_n: [f64; 3],
    /// Height above the ellipsoid [m].
    pub h: f64,
    /// Previous step's change of v_n [m/s] (extrapolates the mid-interval velocity).
    pub prev_dv_n: [f64; 3],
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

impl NavigationState {
    /// Number of `f64` words of the state.
    pub const WORDS: usize = size_of::<NavigationState>() / 8;

    /// The state as `f64` words (for a fixed-size shared-memory sample).
    pub fn to_words(&self) -> [f64; Self::WORDS] {
        let s = self;
        let mut w = [0.0; Self::WORDS];
        let parts: [&[f64]; 10] = [
            &[s.t],
            &s.q_en,
            &s.v_n,
            &[s.h],
            &s.prev_dv_n,
            &[s.vert_accel_corr],
            &[s.h_aid],
            &[s.t_aid],
            &[s.h_hold],
            &[s.height_held],
        ];
        let mut i = 0;
        for p in parts {
            w[i..i + p.len()].copy_from_slice(p);
            i += p.len();
        }
        w
    }

    /// The state from the words of [`NavigationState::to_words`].
    pub fn from_words(w: &[f64; Self::WORDS]) -> Self {
        NavigationState {
            t: w[0],
            q_en: [w[1], w[2], w[3], w[4]],
            v_n: [w[5], w[6], w[7]],
            h: w[8],
            prev_dv_n: [w[9], w[10], w[11]],
            vert_accel_corr: w[12],
            h_aid: w[13],
            t_aid: w[14],
            h_hold: w[15],
            height_held: w[16],
        }
    }
}

/// The navigation half of the mechanization.
#[derive(Debug, Clone)]
pub struct NavigationUpdate {
    config: StrapdownConfig,
    state: NavigationState,
}

impl NavigationUpdate {
    /// Starts from an initial solution (its attitude is for the attitude half: see
    /// [`NavigationUpdate::attitude_to_nav_frame`]).
    pub fn new(config: StrapdownConfig, init: &InitialState) -> Result<Self, InitError> {
        for (field, v) in [
            ("t", init.t),
            ("lat", init.lat),
            ("lon", init.lon),
            ("h", init.h),
            ("v_enu", init.v_enu.norm()),
            ("q_bn", init.q_bn.w),
            ("wander_angle", init.wander_angle),
        ] {
            if !v.is_finite() {
                return Err(InitError::NonFinite { field });
            }
        }
        for (field, value) in [
            ("baro_time_constant_s", config.baro_time_constant_s),
            ("aiding_timeout_s", config.aiding_timeout_s),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(InitError::BadConfig { field, value });
            }
        }
        let eps = match config.mechanization {
            Mechanization::LocalLevel => {
                if init.lat.cos() < LOCAL_LEVEL_MIN_COS_LAT {
                    return Err(InitError::PoleInLocalLevel {
                        lat_deg: init.lat.to_degrees(),
                    });
                }
                0.0
            }
            Mechanization::WanderAzimuth => init.wander_angle,
        };
        // C_e^w = Rz(ε)ᵀ C_e^n: the wander axes are ENU turned counterclockwise by ε.
        let c_en = c_ne(init.lat, init.lon).transpose();
        let q_en_enu = UnitQuaternion::from_matrix(&c_en);
        let r = rz(-eps);
        let q_en = r * q_en_enu;
        let v_n = r * init.v_enu;
        let state = NavigationState {
            t: init.t,
            q_en: quat_to_array(&q_en),
            v_n: v_n.into(),
            h: init.h,
            prev_dv_n: [0.0; 3],
            vert_accel_corr: 0.0,
            h_aid: init.h,
            t_aid: f64::NEG_INFINITY,
            h_hold: init.h,
            height_held: 1.0,
        };
        Ok(NavigationUpdate { config, state })
    }

    /// Resumes from a saved state (bit-exact continuation with the same config).
    pub fn from_state(config: StrapdownConfig, state: NavigationState) -> Self {
        NavigationUpdate { config, state }
    }

    /// The complete state.
    pub fn state(&self) -> &NavigationState {
        &self.state
    }

    /// The configuration.
    pub fn config(&self) -> &StrapdownConfig {
        &self.config
    }

    /// C_e^n: earth to mechanization frame.
    pub fn c_en(&self) -> Matrix3<f64> {
        quat_from_array(&self.state.q_en)
            .to_rotation_matrix()
            .into_inner()
    }

    /// Transport rate ρ^n of the mechanization frame for velocity `v` at height `h` with the
    /// position `b` = C_e^n (see the `strapdown` module docs for the wander-frame curvature
    /// matrix).
    pub(crate) fn transport_rate(
        &self,
        b: &Matrix3<f64>,
        h: f64,
        v: &Vector3<f64>,
    ) -> Vector3<f64> {
        let ell = &self.config.ellipsoid;
        let (b13, b23, s) = (b[(0, 2)], b[(1, 2)], b[(2, 2)]);
        let e2 = ell.e2();
        let w2 = 1.0 - e2 * s * s;
        let w = w2.sqrt();
        let r_n = ell.a / w + h;
        let r_m = ell.a * (1.0 - e2) / (w2 * w) + h;
        let k = ell.a * e2 / (w2 * w * r_m * r_n);
        // u × v with u = Up.
        let (cx, cy) = (-v.y, v.x);
        let rx = cx / r_n + k * (b23 * b23 * cx - b13 * b23 * cy);
        let ry = cy / r_n + k * (-b13 * b23 * cx + b13 * b13 * cy);
        let rzv = match self.config.mechanization {
            Mechanization::WanderAzimuth => 0.0,
            // ENU: ρ_U = v_E tan φ/(R_N + h) = ρ_N tan φ.
            Mechanization::LocalLevel => ry * s / b13.hypot(b23),
        };
        Vector3::new(rx, ry, rzv)
    }

    fn earth_rate_n(b: &Matrix3<f64>) -> Vector3<f64> {
        EARTH_RATE * Vector3::new(b[(0, 2)], b[(1, 2)], b[(2, 2)])
    }

    fn check_pole(&self, b: &Matrix3<f64>) -> Result<(), StepError> {
        if self.config.mechanization == Mechanization::LocalLevel
            && b[(0, 2)].hypot(b[(1, 2)]) < LOCAL_LEVEL_MIN_COS_LAT
        {
            return Err(StepError::PoleInLocalLevel {
                t: self.state.t,
                lat_deg: b[(2, 2)].clamp(-1.0, 1.0).asin().to_degrees(),
            });
        }
        Ok(())
    }

    /// Mid-interval extrapolation of velocity and height for the step of length `dt`.
    fn mid(&self, held: bool, dt: f64) -> (Vector3<f64>, f64) {
        let st = &self.state;
        let v_mid = Vector3::from(st.v_n) + 0.5 * Vector3::from(st.prev_dv_n);
        let h_mid = if held {
            st.h
        } else {
            st.h + 0.5 * v_mid.z * dt
        };
        (v_mid, h_mid)
    }

    /// ω_in^n = ω_ie^n + ρ^n of the mechanization frame at the current state [rad/s], in
    /// that frame: what the attitude half needs (the `frame_rate` of a `NavSolution`).
    pub fn frame_rate(&self) -> Vector3<f64> {
        let b = self.c_en();
        Self::earth_rate_n(&b) + self.transport_rate(&b, self.state.h, &self.v_n())
    }

    /// ω_in^n predicted from this (older) state for a time `tau` [s] later, given the
    /// specific-force velocity increments `dv_sf_n` [m/s] summed over that time: Coriolis and
    /// gravity of this state are added over `tau`, the position is carried forward along the
    /// transport rate of the mean velocity, then ω_ie^n + ρ^n is evaluated there. This is how
    /// the attitude half compensates a fixed feedback lag with its own increments (see
    /// [`FrameRatePredictor`]).
    pub fn frame_rate_predicted(&self, dv_sf_n: &Vector3<f64>, tau: f64) -> Vector3<f64> {
        let st = &self.state;
        let q_en = quat_from_array(&st.q_en);
        let b = q_en.to_rotation_matrix().into_inner();
        let v = self.v_n();
        let w_ie = Self::earth_rate_n(&b);
        let rho = self.transport_rate(&b, st.h, &v);
        let g = self.gravity(b[(2, 2)], st.h);
        let accel = Vector3::new(0.0, 0.0, -g) - (2.0 * w_ie + rho).cross(&v);
        let v_new = v + dv_sf_n + accel * tau;
        let rho_avg = self.transport_rate(&b, st.h, &(0.5 * (v + v_new)));
        let b_new = (rotation_vector_to_quat(&(-rho_avg * tau)) * q_en)
            .to_rotation_matrix()
            .into_inner();
        Self::earth_rate_n(&b_new) + self.transport_rate(&b_new, st.h, &v_new)
    }

    /// ω_in^n at the middle of the next interval of length `dt`, from the velocity
    /// extrapolated with the last step's change: what the zero-lag composition
    /// ([`crate::Strapdown`]) feeds the attitude half.
    pub fn frame_rate_mid(&self, dt: f64) -> Result<Vector3<f64>, StepError> {
        let b = self.c_en();
        self.check_pole(&b)?;
        let held = self.height_held_next(self.state.t + dt);
        let (v_mid, h_mid) = self.mid(held, dt);
        Ok(Self::earth_rate_n(&b) + self.transport_rate(&b, h_mid, &v_mid))
    }

    fn gravity(&self, sin_lat: f64, h: f64) -> f64 {
        self.config
            .ellipsoid
            .gravity(self.config.gravity, sin_lat.clamp(-1.0, 1.0).asin(), h)
    }

    /// Whether the height will be held for the step ending at `t_next`.
    fn height_held_next(&self, t_next: f64) -> bool {
        let age = t_next - self.state.t_aid;
        // t_aid is −∞ before any aiding, so age is +∞ (never NaN: t is always finite).
        age > self.config.aiding_timeout_s + 1e-9
    }

    /// Third-order loop gains for the triple pole at −1/τ (`strapdown` module docs).
    fn loop_gains(&self, g: f64, sin_lat: f64) -> (f64, f64, f64) {
        let s0 = 1.0 / self.config.baro_time_constant_s;
        let (r_m, r_n) = self.config.ellipsoid.radii(sin_lat.clamp(-1.0, 1.0).asin());
        let nu2 = g / (r_m * r_n).sqrt();
        (3.0 * s0, 3.0 * s0 * s0 + 2.0 * nu2, s0 * s0 * s0)
    }

    /// Feeds an external (barometric) height [m] valid at the current solution time; it damps
    /// the vertical channel for the next steps until it is older than the aiding timeout.
    pub fn aid_height(&mut self, h: f64) -> Result<(), AidingError> {
        if !h.is_finite() {
            return Err(AidingError::NonFiniteHeight { t: self.state.t, h });
        }
        self.state.h_aid = h;
        self.state.t_aid = self.state.t;
        Ok(())
    }

    /// One navigation step with the specific-force increment Δv_sf^n [m/s] (from
    /// [`AttitudeUpdate::step`]) over `dt` [s]: gravity and Coriolis at the extrapolated
    /// mid-interval, velocity, then position and height by the trapezoid of the velocity.
    /// On error the state is unchanged.
    pub fn step(&mut self, dv_sf_n: Vector3<f64>, dt: f64) -> Result<(), StepError> {
        let st = self.state;
        if !dv_sf_n.iter().all(|x| x.is_finite()) {
            return Err(StepError::NonFiniteIncrement {
                t: st.t,
                dtheta: [0.0; 3],
                dv: dv_sf_n.into(),
            });
        }
        if !(dt.is_finite() && dt > 0.0) {
            return Err(StepError::InvalidInterval { t: st.t, dt });
        }
        let q_en = quat_from_array(&st.q_en);
        let b = q_en.to_rotation_matrix().into_inner();
        self.check_pole(&b)?;
        let v = Vector3::from(st.v_n);
        let held = self.height_held_next(st.t + dt);
        let (v_mid, h_mid) = self.mid(held, dt);
        let w_ie = Self::earth_rate_n(&b);
        let rho_mid = self.transport_rate(&b, h_mid, &v_mid);

        let g = self.gravity(b[(2, 2)], h_mid);
        let coriolis = (2.0 * w_ie + rho_mid).cross(&v_mid);
        let mut dv_n = dv_sf_n + (Vector3::new(0.0, 0.0, -g) - coriolis) * dt;
        let mut s = st;
        let dh_err = st.h - st.h_aid;
        let (k1, k2, k3) = self.loop_gains(g, b[(2, 2)]);
        if held {
            // Height hold: the unstable channel is not integrated at all.
            dv_n.z = -v.z;
        } else {
            dv_n.z -= (k2 * dh_err + st.vert_accel_corr) * dt;
            s.vert_accel_corr += k3 * dh_err * dt;
        }
        let v_new = v + dv_n;

        // Position by the trapezoid of the velocity.
        let v_avg = 0.5 * (v + v_new);
        let rho_avg = self.transport_rate(&b, h_mid, &v_avg);
        let q_en_new = UnitQuaternion::new_normalize(
            (rotation_vector_to_quat(&(-rho_avg * dt)) * q_en).into_inner(),
        );
        if held {
            if st.height_held == 0.0 {
                // Aiding just lapsed: hold the last aided height.
                s.h_hold = st.h_aid;
            }
            s.h = s.h_hold;
            s.height_held = 1.0;
        } else {
            s.h = st.h + (v_avg.z - k1 * dh_err) * dt;
            s.height_held = 0.0;
        }
        s.t = st.t + dt;
        s.q_en = quat_to_array(&q_en_new);
        s.v_n = v_new.into();
        s.prev_dv_n = dv_n.into();
        self.state = s;
        Ok(())
    }

    /// Solution time [s].
    pub fn time(&self) -> f64 {
        self.state.t
    }

    /// Geodetic latitude [rad].
    pub fn lat(&self) -> f64 {
        let b = self.c_en();
        b[(2, 2)].atan2(b[(0, 2)].hypot(b[(1, 2)]))
    }

    /// Longitude [rad] in (−π, π] (arbitrary exactly at a pole).
    pub fn lon(&self) -> f64 {
        let b = self.c_en();
        b[(2, 1)].atan2(b[(2, 0)])
    }

    /// Height above the ellipsoid [m].
    pub fn h(&self) -> f64 {
        self.state.h
    }

    /// Wander angle ε [rad] (≈ 0 for local level; undefined exactly at a pole).
    pub fn wander_angle(&self) -> f64 {
        let b = self.c_en();
        b[(0, 2)].atan2(b[(1, 2)])
    }

    /// ECEF position [m].
    pub fn position_ecef(&self) -> Vector3<f64> {
        let b = self.c_en();
        let up = Vector3::new(b[(2, 0)], b[(2, 1)], b[(2, 2)]);
        let ell = &self.config.ellipsoid;
        let s = up.z;
        let (_, r_n) = ell.radii(s.clamp(-1.0, 1.0).asin());
        // geodetic_to_ecef written with the up vector, so no longitude is needed at the poles.
        Vector3::new(
            (r_n + self.state.h) * up.x,
            (r_n + self.state.h) * up.y,
            (r_n * (1.0 - ell.e2()) + self.state.h) * up.z,
        )
    }

    /// Velocity in the mechanization frame [m/s].
    pub fn v_n(&self) -> Vector3<f64> {
        Vector3::from(self.state.v_n)
    }

    /// Velocity relative to the earth in ENU [m/s].
    pub fn v_enu(&self) -> Vector3<f64> {
        rz(self.wander_angle()) * self.v_n()
    }

    /// The initial attitude of the attitude half: `init.q_bn` (ENU) relative to the
    /// mechanization frame at the initial wander angle (C_b^w = Rz(ε)ᵀ C_b^ENU).
    pub fn initial_attitude(config: &StrapdownConfig, init: &InitialState) -> UnitQuaternion<f64> {
        let eps = match config.mechanization {
            Mechanization::LocalLevel => 0.0,
            Mechanization::WanderAzimuth => init.wander_angle,
        };
        rz(-eps) * init.q_bn
    }

    /// An ENU attitude expressed relative to the mechanization frame (C_b^w = Rz(ε)ᵀ C_b^ENU):
    /// the initial attitude of the attitude half.
    pub fn attitude_to_nav_frame(&self, q_bn_enu: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        rz(-self.wander_angle()) * q_bn_enu
    }

    /// An attitude relative to the mechanization frame expressed relative to ENU
    /// (C_b^ENU = Rz(ε) C_b^w).
    pub fn attitude_to_enu(&self, q_bn_nav: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        rz(self.wander_angle()) * q_bn_nav
    }

    /// Roll, pitch and true heading of an attitude relative to the mechanization frame.
    pub fn euler_of(&self, q_bn_nav: &UnitQuaternion<f64>) -> Euler {
        Euler::from_quat(&self.attitude_to_enu(q_bn_nav))
    }

    /// How the height is currently obtained.
    pub fn height_mode(&self) -> HeightMode {
        if self.state.height_held != 0.0 {
            HeightMode::Held
        } else {
            HeightMode::Aided
        }
    }
}

/// Compensates a fixed frame-rate feedback lag: the attitude half of sample k gets the
/// navigation state of sample k − L (or the initial state), and this predicts ω_in^n at the
/// middle of sample k from it and the attitude half's own Δv_sf^n of the samples in between
/// ([`NavigationUpdate::frame_rate_predicted`]). Without it, a lag of L = 16 at 200 Hz leaves
/// the frame rotating with the transport rate of 80 ms ago: a tilt of LΔt·Δρ that the road
/// vehicle turns into metres. It keeps the newest `lag` increments in a ring allocated once.
#[derive(Debug, Clone)]
pub struct FrameRatePredictor {
    ring: Vec<Vector3<f64>>,
    head: usize,
    len: usize,
}

impl FrameRatePredictor {
    /// A predictor for lags up to `lag` samples (at least 1).
    pub fn new(lag: usize) -> Self {
        FrameRatePredictor {
            ring: vec![Vector3::zeros(); lag.max(1)],
            head: 0,
            len: 0,
        }
    }

    /// Records the Δv_sf^n of the sample just processed.
    pub fn push(&mut self, dv_sf_n: Vector3<f64>) {
        self.ring[self.head] = dv_sf_n;
        self.head = (self.head + 1) % self.ring.len();
        self.len = (self.len + 1).min(self.ring.len());
    }

    /// Forgets the recorded increments (after a restart or a gap).
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// The longest lag it records increments for (the ring's size).
    pub fn capacity(&self) -> usize {
        self.ring.len()
    }

    /// The recorded increments, oldest first: the whole state besides the capacity, for a
    /// checkpoint ([`FrameRatePredictor::from_recorded`] restores it bit-exactly).
    pub fn recorded(&self) -> Vec<[f64; 3]> {
        let cap = self.ring.len();
        (0..self.len)
            .map(|i| self.ring[(self.head + cap - self.len + i) % cap].into())
            .collect()
    }

    /// A predictor for lags up to `lag` samples that has recorded `increments` (oldest first;
    /// only the newest `lag` are kept): predicts exactly as the one they were taken from by
    /// [`FrameRatePredictor::recorded`].
    pub fn from_recorded(lag: usize, increments: &[[f64; 3]]) -> Self {
        let mut p = FrameRatePredictor::new(lag);
        for dv in increments {
            p.push(Vector3::from(*dv));
        }
        p
    }

    /// Increments recorded (at most the lag).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is recorded.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// ω_in^n for the middle of the next sample (of length `dt`), from `nav`, the navigation
    /// state `since` samples before the previous one (`since` = k − 1 − j for the state of
    /// sample j; 0 means `nav` is the state of sample k − 1, where this reduces to the
    /// mid-interval extrapolation of [`NavigationUpdate::frame_rate_mid`] up to the height).
    /// Uses at most the increments recorded.
    pub fn predict(&self, nav: &NavigationUpdate, since: usize, dt: f64) -> Vector3<f64> {
        let m = since.min(self.len);
        if m == 0 {
            // `nav` is the state just before: the plain mid-interval extrapolation.
            return nav.frame_rate_mid(dt).unwrap_or_else(|_| nav.frame_rate());
        }
        let cap = self.ring.len();
        let mut dv = Vector3::zeros();
        for i in 0..m {
            dv += self.ring[(self.head + cap - 1 - i) % cap];
        }
        // Mid-interval: half the last step's increment, as Strapdown extrapolates.
        dv += 0.5 * self.ring[(self.head + cap - 1) % cap];
        nav.frame_rate_predicted(&dv, (m as f64 + 0.5) * dt)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn predictor_restored_from_its_recorded_increments_predicts_bit_identically() {
        let cfg = StrapdownConfig::default();
        let init = InitialState {
            t: 0.0,
            lat: 0.8,
            lon: 0.2,
            h: 300.0,
            v_enu: Vector3::new(12.0, -7.0, 0.3),
            q_bn: UnitQuaternion::identity(),
            wander_angle: 0.0,
        };
        let nav = NavigationUpdate::new(cfg, &init).unwrap();
        let mut p = FrameRatePredictor::new(4);
        for n in 0..7 {
            let x = n as f64;
            p.push(Vector3::new(0.01 * x, -0.02 / (x + 1.0), 0.049 + 1e-7 * x));
            let back = FrameRatePredictor::from_recorded(4, &p.recorded());
            assert_eq!(back.len(), p.len());
            assert_eq!(back.capacity(), 4);
            for since in 0..6 {
                let (a, b) = (
                    p.predict(&nav, since, 0.005),
                    back.predict(&nav, since, 0.005),
                );
                for i in 0..3 {
                    assert_eq!(a[i].to_bits(), b[i].to_bits(), "n {n} since {since}");
                }
            }
        }
        assert_eq!(p.recorded().len(), 4);
        assert!(FrameRatePredictor::new(3).recorded().is_empty());
    }
}
