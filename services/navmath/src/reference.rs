//! Independent reference data: closed-form trajectories and their exact IMU increments.
//!
//! A [`Trajectory`] gives the ECEF position r^e(t) and the body attitude C_b^e(t) as closed-form
//! functions of time. It is evaluated on [`Jet`]s (third-order dual numbers), so velocity,
//! acceleration and angular rate are exact analytic derivatives, not finite differences.
//! Nothing here uses the mechanization's equations: the specific force is formed in the
//! earth frame,
//!
//!   f^e = r̈^e + 2 ω_ie^e × ṙ^e − g^e,   ω_ib^b = ω_eb^b + C_e^b ω_ie^e,   [ω_eb^b ×] = C_e^b Ċ_b^e,
//!
//! (equivalent to ALGORITHMS.md's f^n = v̇^n + (2ω_ie^n + ω_en^n) × v^n − g^n, but singularity
//! free at the poles), with g^e the normal gravity of [`Ellipsoid::normal_gravity`] along the
//! ellipsoid normal. [`exact_increments`] integrates ω_ib^b and f^b over a sample interval by
//! Gauss–Legendre quadrature, which is what an error-free IMU delivers.
//!
//! Writing a trajectory: compute the position from `t` with jet arithmetic (`num_dual`'s
//! [`DualNum`] methods: `sin`, `cos`, `sqrt`, `atan2`, …). Position must be correct to the
//! second derivative and attitude to the first. An attitude derived from the velocity
//! (e.g. heading along the track) can use [`jet_derivative`] to turn a position jet into a
//! velocity jet. [`Pose::from_geodetic`] builds a pose from geodetic coordinates and Euler
//! angles; latitude may pass beyond ±90° (continuing over the pole onto the opposite meridian),
//! which gives smooth polar crossings.

use crate::earth::{EARTH_RATE, Ellipsoid, c_ne, earth_rate_e};
use crate::rotation::{Euler, unskew};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use num_dual::Dual3;
pub use num_dual::DualNum;
use std::f64::consts::{FRAC_PI_2, PI, TAU};
use std::sync::OnceLock;

/// Third-order dual number in time: value and its first three time derivatives.
pub type Jet = Dual3<f64>;

/// The time jet of `t`: value `t`, derivative 1.
pub fn jet_time(t: f64) -> Jet {
    Jet::new(t, 1.0, 0.0, 0.0)
}

/// A constant jet.
pub fn jet_const(c: f64) -> Jet {
    Jet::new(c, 0.0, 0.0, 0.0)
}

/// The time derivative of a jet, shifted down one order (the top order becomes 0, so the
/// result is valid to one order less than the input).
pub fn jet_derivative(x: Jet) -> Jet {
    Jet::new(x.v1, x.v2, x.v3, 0.0)
}

/// Position and attitude at one instant, as jets in time.
#[derive(Debug, Clone, Copy)]
pub struct Pose {
    /// ECEF position r^e [m] (valid to the second derivative).
    pub r_e: [Jet; 3],
    /// Attitude C_b^e, row-major: `c_be[i][j]` is ECEF axis i, body axis j
    /// (valid to the first derivative).
    pub c_be: [[Jet; 3]; 3],
}

/// Jet form of [`Ellipsoid::geodetic_to_ecef`].
pub fn geodetic_to_ecef_jet(ell: &Ellipsoid, lat: Jet, lon: Jet, h: Jet) -> [Jet; 3] {
    let (_, r_n) = radii_jet(ell, lat);
    let (sl, cl) = lat.sin_cos();
    let (so, co) = lon.sin_cos();
    [
        (r_n + h) * cl * co,
        (r_n + h) * cl * so,
        (r_n * (1.0 - ell.e2()) + h) * sl,
    ]
}

/// Jet form of [`Ellipsoid::radii`]: `(R_M, R_N)`.
pub fn radii_jet(ell: &Ellipsoid, lat: Jet) -> (Jet, Jet) {
    let s = lat.sin();
    let w2 = -(s * s * ell.e2()) + 1.0;
    let w = w2.sqrt();
    let r_n = w.recip() * ell.a;
    let r_m = (w2 * w).recip() * (ell.a * (1.0 - ell.e2()));
    (r_m, r_n)
}

/// Jet form of [`c_ne`] (row-major; columns East, North, Up in ECEF).
pub fn c_ne_jet(lat: Jet, lon: Jet) -> [[Jet; 3]; 3] {
    let (sl, cl) = lat.sin_cos();
    let (so, co) = lon.sin_cos();
    let z = jet_const(0.0);
    [
        [-so, -sl * co, cl * co],
        [co, -sl * so, cl * so],
        [z, cl, sl],
    ]
}

/// Jet form of [`Euler::to_dcm`] (C_b^n, row-major).
pub fn euler_dcm_jet(roll: Jet, pitch: Jet, heading: Jet) -> [[Jet; 3]; 3] {
    let (sp, cp) = heading.sin_cos();
    let (st, ct) = pitch.sin_cos();
    let (sr, cr) = roll.sin_cos();
    [
        [cp * cr + sp * st * sr, sp * ct, cp * sr - sp * st * cr],
        [
            -(sp * cr) + cp * st * sr,
            cp * ct,
            -(sp * sr) - cp * st * cr,
        ],
        [-(ct * sr), st, ct * cr],
    ]
}

/// Product of two row-major 3×3 jet matrices.
pub fn mat_mul_jet(a: &[[Jet; 3]; 3], b: &[[Jet; 3]; 3]) -> [[Jet; 3]; 3] {
    let mut c = [[jet_const(0.0); 3]; 3];
    for (i, row) in c.iter_mut().enumerate() {
        for (j, cij) in row.iter_mut().enumerate() {
            *cij = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    c
}

impl Pose {
    /// Pose from geodetic latitude, longitude, height and Euler angles (all jets):
    /// r^e = geodetic_to_ecef(φ, λ, h), C_b^e = C_n^e(φ, λ) · C_b^n(γ, θ, ψ).
    pub fn from_geodetic(
        ell: &Ellipsoid,
        lat: Jet,
        lon: Jet,
        h: Jet,
        roll: Jet,
        pitch: Jet,
        heading: Jet,
    ) -> Self {
        Self {
            r_e: geodetic_to_ecef_jet(ell, lat, lon, h),
            c_be: mat_mul_jet(&c_ne_jet(lat, lon), &euler_dcm_jet(roll, pitch, heading)),
        }
    }
}

/// A closed-form motion: position and attitude as smooth functions of time.
pub trait Trajectory {
    /// Pose at time `t` (a [`Jet`] from [`jet_time`]; implementations may assume `t.v1 = 1`).
    fn pose(&self, t: Jet) -> Pose;
}

impl<T: Trajectory + ?Sized> Trajectory for &T {
    fn pose(&self, t: Jet) -> Pose {
        (**self).pose(t)
    }
}

impl<T: Trajectory + ?Sized> Trajectory for Box<T> {
    fn pose(&self, t: Jet) -> Pose {
        (**self).pose(t)
    }
}

/// Everything about the true motion at one instant (all SI, radians).
#[derive(Debug, Clone, Copy)]
pub struct TrueState {
    /// Time [s].
    pub t: f64,
    /// Geodetic latitude [rad].
    pub lat: f64,
    /// Longitude [rad] (undefined, returned as computed, exactly at a pole).
    pub lon: f64,
    /// Height above the ellipsoid [m].
    pub h: f64,
    /// ECEF position [m].
    pub r_e: Vector3<f64>,
    /// ECEF velocity ṙ^e [m/s].
    pub v_e: Vector3<f64>,
    /// ECEF acceleration r̈^e [m/s²].
    pub a_e: Vector3<f64>,
    /// Velocity relative to the earth in ENU [m/s].
    pub v_enu: Vector3<f64>,
    /// Time derivative of the ENU velocity components v̇^n [m/s²].
    pub a_enu: Vector3<f64>,
    /// Attitude C_b^e.
    pub c_be: Matrix3<f64>,
    /// Attitude C_b^n (ENU).
    pub c_bn: Matrix3<f64>,
    /// Attitude q_b^n.
    pub q_bn: UnitQuaternion<f64>,
    /// Euler angles of C_b^n.
    pub euler: Euler,
    /// Body rate relative to the earth ω_eb^b [rad/s].
    pub omega_eb_b: Vector3<f64>,
    /// Body inertial rate ω_ib^b [rad/s]: what an ideal gyro triad measures.
    pub omega_ib_b: Vector3<f64>,
    /// Specific force f^b [m/s²]: what an ideal accelerometer triad measures.
    pub f_b: Vector3<f64>,
}

fn re3(v: &[Jet; 3]) -> Vector3<f64> {
    Vector3::new(v[0].re, v[1].re, v[2].re)
}
fn d1(v: &[Jet; 3]) -> Vector3<f64> {
    Vector3::new(v[0].v1, v[1].v1, v[2].v1)
}
fn d2(v: &[Jet; 3]) -> Vector3<f64> {
    // num-dual's Dual3 holds derivatives (not Taylor coefficients): v2 is d²/dt².
    Vector3::new(v[0].v2, v[1].v2, v[2].v2)
}
fn mat_re(m: &[[Jet; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[i][j].re)
}
fn mat_d1(m: &[[Jet; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[i][j].v1)
}

/// Angular rate and specific force in body axes (the gyro and accelerometer truth) at `t`.
pub fn body_rate_and_force<T: Trajectory + ?Sized>(
    traj: &T,
    t: f64,
    ell: &Ellipsoid,
) -> (Vector3<f64>, Vector3<f64>) {
    let s = true_state(traj, t, ell);
    (s.omega_ib_b, s.f_b)
}

/// The true state at time `t`.
pub fn true_state<T: Trajectory + ?Sized>(traj: &T, t: f64, ell: &Ellipsoid) -> TrueState {
    let pose = traj.pose(jet_time(t));
    let r_e = re3(&pose.r_e);
    let v_e = d1(&pose.r_e);
    let a_e = d2(&pose.r_e);
    let c_be = mat_re(&pose.c_be);
    let c_be_dot = mat_d1(&pose.c_be);
    // Ċ_b^e = C_b^e [ω_eb^b ×]; unskew takes the antisymmetric part, which removes the
    // (tiny) non-orthogonality of a user-written attitude from the rate.
    let omega_eb_b = unskew(&(c_be.transpose() * c_be_dot));
    let (lat, lon, h) = ell.ecef_to_geodetic(&r_e);
    let c_ne_m = c_ne(lat, lon);
    let up = c_ne_m.column(2).into_owned();
    let w = earth_rate_e();
    let g_e = -up * ell.normal_gravity(lat, h);
    let f_e = a_e + 2.0 * w.cross(&v_e) - g_e;
    let omega_ib_b = omega_eb_b + c_be.transpose() * w;
    let f_b = c_be.transpose() * f_e;
    let c_en = c_ne_m.transpose();
    let v_enu = c_en * v_e;
    // d/dt (C_e^n v^e) = C_e^n a^e − [ω_en^n ×] C_e^n v^e with ω_en^n from the ENU frame rate
    // (λ̇ and φ̇ of this motion): ω_en^n = [−φ̇, λ̇ cos φ, λ̇ sin φ].
    let (r_m, r_n) = ell.radii(lat);
    let lat_dot = v_enu.y / (r_m + h);
    let lon_dot = v_enu.x / ((r_n + h) * lat.cos());
    let w_en = Vector3::new(-lat_dot, lon_dot * lat.cos(), lon_dot * lat.sin());
    let a_enu = c_en * a_e - w_en.cross(&v_enu);
    let c_bn = c_en * c_be;
    let rot = Rotation3::from_matrix_eps(&c_bn, 1e-15, 10, Rotation3::from_matrix_unchecked(c_bn));
    TrueState {
        t,
        lat,
        lon,
        h,
        r_e,
        v_e,
        a_e,
        v_enu,
        a_enu,
        c_be,
        c_bn,
        q_bn: UnitQuaternion::from_rotation_matrix(&rot),
        euler: Euler::from_dcm(&c_bn),
        omega_eb_b,
        omega_ib_b,
        f_b,
    }
}

/// An n-point Gauss–Legendre rule on [−1, 1].
#[derive(Debug, Clone)]
pub struct GaussLegendre {
    nodes: Vec<f64>,
    weights: Vec<f64>,
}

impl GaussLegendre {
    /// The rule with `n` points (exact for polynomials of degree 2n − 1); `n` ≥ 1.
    /// Nodes by Newton's method on the Legendre polynomial from the Chebyshev guesses.
    pub fn new(n: usize) -> Self {
        let n = n.max(1);
        let mut nodes = Vec::with_capacity(n);
        let mut weights = Vec::with_capacity(n);
        for i in 0..n {
            let mut x = (PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
            let mut dp = 1.0;
            for _ in 0..100 {
                // Three-term recurrence for P_n(x) and its derivative.
                let (mut p0, mut p1) = (1.0, x);
                for k in 2..=n {
                    let p2 = ((2 * k - 1) as f64 * x * p1 - (k - 1) as f64 * p0) / k as f64;
                    p0 = p1;
                    p1 = p2;
                }
                let pn = if n == 1 { x } else { p1 };
                let pn1 = if n == 1 { 1.0 } else { p0 };
                dp = n as f64 * (x * pn - pn1) / (x * x - 1.0);
                let dx = pn / dp;
                x -= dx;
                if dx.abs() < 1e-16 {
                    break;
                }
            }
            nodes.push(x);
            weights.push(2.0 / ((1.0 - x * x) * dp * dp));
        }
        Self { nodes, weights }
    }

    /// ∫_{t0}^{t1} f(t) dt for a vector-valued `f`.
    pub fn integrate<F: FnMut(f64) -> (Vector3<f64>, Vector3<f64>)>(
        &self,
        t0: f64,
        t1: f64,
        mut f: F,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let half = 0.5 * (t1 - t0);
        let mid = 0.5 * (t1 + t0);
        let (mut a, mut b) = (Vector3::zeros(), Vector3::zeros());
        for (x, w) in self.nodes.iter().zip(&self.weights) {
            let (fa, fb) = f(mid + half * x);
            a += fa * *w;
            b += fb * *w;
        }
        (a * half, b * half)
    }
}

/// Exact IMU increments over one sample interval.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Increments {
    /// Δθ = ∫ ω_ib^b dt [rad].
    pub dtheta: Vector3<f64>,
    /// Δv = ∫ f^b dt [m/s].
    pub dv: Vector3<f64>,
}

/// Number of Gauss–Legendre points used by [`exact_increments`]: exact to rounding for the
/// smooth motions here (the 8-point error term scales as (ωΔt)^16/16!, ≈ 1e-24 relative for
/// 10 Hz vibration at 200 Hz sampling).
pub const QUADRATURE_POINTS: usize = 8;

/// The increments an error-free IMU on `traj` delivers over [`t0`, `t1`]:
/// Δθ = ∫ ω_ib^b dt and Δv = ∫ f^b dt by Gauss–Legendre quadrature.
pub fn exact_increments<T: Trajectory + ?Sized>(
    traj: &T,
    t0: f64,
    t1: f64,
    ell: &Ellipsoid,
) -> Increments {
    static RULE: OnceLock<GaussLegendre> = OnceLock::new();
    let rule = RULE.get_or_init(|| GaussLegendre::new(QUADRATURE_POINTS));
    let (dtheta, dv) = rule.integrate(t0, t1, |t| body_rate_and_force(traj, t, ell));
    Increments { dtheta, dv }
}

/// At rest on the earth at a fixed site and attitude.
#[derive(Debug, Clone, Copy)]
pub struct Stationary {
    /// Ellipsoid of the site coordinates.
    pub ellipsoid: Ellipsoid,
    /// Latitude [rad].
    pub lat: f64,
    /// Longitude [rad].
    pub lon: f64,
    /// Height [m].
    pub h: f64,
    /// Attitude.
    pub euler: Euler,
}

impl Trajectory for Stationary {
    fn pose(&self, _t: Jet) -> Pose {
        Pose::from_geodetic(
            &self.ellipsoid,
            jet_const(self.lat),
            jet_const(self.lon),
            jet_const(self.h),
            jet_const(self.euler.roll),
            jet_const(self.euler.pitch),
            jet_const(self.euler.heading),
        )
    }
}

/// One sinusoidal component A sin(2π f t + p).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sine {
    /// Amplitude (in the unit of the quantity it perturbs).
    pub amplitude: f64,
    /// Frequency [Hz].
    pub freq_hz: f64,
    /// Phase [rad].
    pub phase: f64,
}

impl Sine {
    /// A sin(2π f t + p) as a jet.
    pub fn eval(&self, t: Jet) -> Jet {
        (t * (TAU * self.freq_hz) + self.phase).sin() * self.amplitude
    }
}

fn sum_sines(s: &[Sine], t: Jet) -> Jet {
    s.iter().fold(jet_const(0.0), |acc, c| acc + c.eval(t))
}

/// A road vehicle: meandering loops with speed varying between roughly 7 and 33 m/s, hills,
/// heading along the track, pitch along the road gradient, a slow body roll, and small
/// angular (coning) and vertical (sculling) vibration at several hertz.
///
/// Horizontal path in a local tangent plane at the start site (E(t), N(t), closed form):
/// velocity = V0 (sin(ψ0 + Ωt), cos(ψ0 + Ωt)) + (a1 cos ω1 t, a2 cos(ω2 t + p2)), so the
/// speed stays within V0 ± √(a1² + a2²); mapped to latitude/longitude with the start-site radii.
#[derive(Debug, Clone)]
pub struct RoadVehicle {
    /// Ellipsoid of the coordinates.
    pub ellipsoid: Ellipsoid,
    /// Start latitude [rad].
    pub lat0: f64,
    /// Start longitude [rad].
    pub lon0: f64,
    /// Mean height [m].
    pub h0: f64,
    /// Initial direction of the mean velocity, clockwise from North [rad].
    pub heading0: f64,
    /// Mean speed V0 [m/s].
    pub mean_speed: f64,
    /// Turn rate Ω of the mean velocity [rad/s].
    pub loop_rate: f64,
    /// East speed perturbation amplitude a1 [m/s] and angular frequency ω1 [rad/s].
    pub east_wiggle: (f64, f64),
    /// North speed perturbation amplitude a2 [m/s], angular frequency ω2 [rad/s], phase p2.
    pub north_wiggle: (f64, f64, f64),
    /// Hills: height profile components [m].
    pub hills: Vec<Sine>,
    /// Slow roll components [rad].
    pub roll_profile: Vec<Sine>,
    /// Angular vibration added to roll, pitch, heading [rad].
    pub vibration: [Vec<Sine>; 3],
    /// Vertical position vibration [m] (the bumps that with angular vibration make sculling).
    pub bumps: Vec<Sine>,
}

impl RoadVehicle {
    /// The standard test drive starting at (`lat0`, `lon0`, `h0`) heading `heading0`:
    /// 20 m/s mean with ±12.7 m/s variation (7.3–32.7 m/s), a full loop every 15 min,
    /// ±35 m hills, 7 and 9.3 Hz angular vibration of 0.02–0.03° on all axes, 1 mm bumps.
    pub fn standard(ellipsoid: Ellipsoid, lat0: f64, lon0: f64, h0: f64, heading0: f64) -> Self {
        let d = 1f64.to_radians();
        let s = |amplitude, freq_hz, phase| Sine {
            amplitude,
            freq_hz,
            phase,
        };
        Self {
            ellipsoid,
            lat0,
            lon0,
            h0,
            heading0,
            mean_speed: 20.0,
            loop_rate: TAU / 900.0,
            east_wiggle: (9.0, TAU / 61.0),
            north_wiggle: (9.0, TAU / 83.0, 0.7),
            hills: vec![s(25.0, 1.0 / 300.0, 0.0), s(10.0, 1.0 / 77.0, 1.0)],
            roll_profile: vec![s(0.02, 1.0 / 47.0, 0.3)],
            vibration: [
                vec![s(0.03 * d, 7.0, 0.0), s(0.01 * d, 9.3, 0.4)],
                vec![s(0.03 * d, 7.0, FRAC_PI_2), s(0.01 * d, 9.3, 2.0)],
                vec![s(0.02 * d, 7.0, PI / 4.0), s(0.02 * d, 9.3, 1.1)],
            ],
            bumps: vec![s(1e-3, 7.0, 0.5), s(0.5e-3, 5.3, 0.0)],
        }
    }

    /// Smooth (vibration-free) geodetic position (lat, lon, h) jets.
    fn smooth_position(&self, t: Jet) -> (Jet, Jet, Jet) {
        let (v0, om) = (self.mean_speed, self.loop_rate);
        let (a1, w1) = self.east_wiggle;
        let (a2, w2, p2) = self.north_wiggle;
        let arg = t * om + self.heading0;
        let e = -(arg.cos() - self.heading0.cos()) * (v0 / om) + (t * w1).sin() * (a1 / w1);
        let n = (arg.sin() - self.heading0.sin()) * (v0 / om)
            + ((t * w2 + p2).sin() - p2.sin()) * (a2 / w2);
        let h = sum_sines(&self.hills, t) + self.h0;
        let (r_m, r_n) = self.ellipsoid.radii(self.lat0);
        let lat = n / (r_m + self.h0) + self.lat0;
        let lon = e / ((r_n + self.h0) * self.lat0.cos()) + self.lon0;
        (lat, lon, h)
    }
}

impl Trajectory for RoadVehicle {
    fn pose(&self, t: Jet) -> Pose {
        let ell = &self.ellipsoid;
        let (lat, lon, h) = self.smooth_position(t);
        // ENU velocity of the smooth path: v_E = (R_N + h) cos φ λ̇, v_N = (R_M + h) φ̇.
        let (r_m, r_n) = radii_jet(ell, lat);
        let ve = (r_n + h) * lat.cos() * jet_derivative(lon);
        let vn = (r_m + h) * jet_derivative(lat);
        let vu = jet_derivative(h);
        let heading = ve.atan2(vn);
        let pitch = vu.atan2((ve * ve + vn * vn).sqrt());
        let roll = sum_sines(&self.roll_profile, t);
        let [vr, vp, vh] = &self.vibration;
        Pose::from_geodetic(
            ell,
            lat,
            lon,
            h + sum_sines(&self.bumps, t),
            roll + sum_sines(vr, t),
            pitch + sum_sines(vp, t),
            heading + sum_sines(vh, t),
        )
    }
}

/// Level flight along a meridian straight across the North (or South) Pole.
///
/// The point moves on the meridian ellipse of longitude `lon0` with the geodetic-latitude
/// parameter χ(t) = χ0 + k t running through 90°; beyond 90° the same formulas continue on the
/// opposite meridian (λ0 + 180°), so position and attitude are smooth through the pole. Body
/// forward is along the track, level, wings level. Ground speed is `speed_at_pole` at the pole
/// and (R_M(φ) + h)/(R_M(90°) + h) of it elsewhere (within 0.1 % over a few degrees).
#[derive(Debug, Clone, Copy)]
pub struct PolarFlight {
    /// Ellipsoid.
    pub ellipsoid: Ellipsoid,
    /// Longitude of the approach meridian [rad].
    pub lon0: f64,
    /// Flight height [m].
    pub h: f64,
    /// Ground speed at the pole [m/s].
    pub speed_at_pole: f64,
    /// Time at which the pole is crossed [s].
    pub t_pole: f64,
    /// `true` for the North Pole, `false` for the South Pole.
    pub north: bool,
}

impl PolarFlight {
    /// Rate k of the latitude parameter [rad/s].
    pub fn rate(&self) -> f64 {
        let (r_m, _) = self.ellipsoid.radii(FRAC_PI_2);
        self.speed_at_pole / (r_m + self.h)
    }
}

impl Trajectory for PolarFlight {
    fn pose(&self, t: Jet) -> Pose {
        let k = self.rate();
        let (chi, heading) = if self.north {
            ((t - self.t_pole) * k + FRAC_PI_2, 0.0)
        } else {
            // Flying south over the South Pole: χ decreases through −90°.
            (-((t - self.t_pole) * k) - FRAC_PI_2, PI)
        };
        Pose::from_geodetic(
            &self.ellipsoid,
            chi,
            jet_const(self.lon0),
            jet_const(self.h),
            jet_const(0.0),
            jet_const(0.0),
            jet_const(heading),
        )
    }
}

/// Earth rate magnitude re-exported for trajectory writers who build rates by hand.
pub const U: f64 = EARTH_RATE;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauss_legendre_exact_for_polynomials() {
        let rule = GaussLegendre::new(8);
        // ∫_0^2 t^15 dt = 2^16/16.
        let (a, _) = rule.integrate(0.0, 2.0, |t| {
            (Vector3::repeat(t.powi(15)), Vector3::zeros())
        });
        assert!((a.x - 65536.0 / 16.0).abs() < 1e-9);
        let w: f64 = rule.weights.iter().sum();
        assert!((w - 2.0).abs() < 1e-14);
    }

    #[test]
    fn stationary_truth_is_earth_rate_and_gravity() {
        let ell = Ellipsoid::WGS84;
        let lat = 0.9;
        let s = Stationary {
            ellipsoid: ell,
            lat,
            lon: 0.3,
            h: 120.0,
            euler: Euler::from_degrees(3.0, -5.0, 237.0),
        };
        let st = true_state(&s, 10.0, &ell);
        let c = st.c_bn;
        let w_n = c * st.omega_ib_b;
        assert!((w_n - crate::earth::earth_rate_n(lat)).norm() < 1e-18);
        let f_n = c * st.f_b;
        assert!((f_n - Vector3::new(0.0, 0.0, ell.normal_gravity(lat, 120.0))).norm() < 1e-12);
        assert!((st.euler.heading.to_degrees() - 237.0).abs() < 1e-10);
    }

    #[test]
    fn road_vehicle_speed_and_heading_along_track() {
        let ell = Ellipsoid::WGS84;
        let rv = RoadVehicle::standard(ell, 0.9, 0.5, 200.0, 0.4);
        for i in 0..200 {
            let st = true_state(&rv, i as f64 * 9.0 + 0.013, &ell);
            let sp = st.v_enu.xy().norm();
            assert!((5.0..=35.0).contains(&sp), "{sp}");
            // Heading follows the track within the vibration amplitude.
            let track = st.v_enu.x.atan2(st.v_enu.y);
            let d = crate::rotation::wrap_pi(st.euler.heading - track);
            assert!(d.abs() < 0.05f64.to_radians(), "{d}");
        }
    }

    #[test]
    fn polar_flight_is_continuous_over_the_pole() {
        let ell = Ellipsoid::WGS84;
        let pf = PolarFlight {
            ellipsoid: ell,
            lon0: 0.2,
            h: 10_000.0,
            speed_at_pole: 250.0,
            t_pole: 900.0,
            north: true,
        };
        let a = true_state(&pf, 899.0, &ell);
        let b = true_state(&pf, 901.0, &ell);
        assert!(((a.r_e - b.r_e).norm() - 500.0).abs() < 0.01);
        assert!((a.v_e.norm() - 250.0).abs() < 1e-6);
        assert!(a.euler.heading.to_degrees().abs() < 1e-6);
        assert!((b.euler.heading.to_degrees() - 180.0).abs() < 1e-6);
        // Level flight at constant height: the body vertical is the local vertical.
        let up = c_ne(b.lat, b.lon).column(2).into_owned();
        assert!((b.c_be.column(2) - up).norm() < 1e-12);
    }

    #[test]
    fn increments_match_rates_for_slow_motion() {
        let ell = Ellipsoid::WGS84;
        let rv = RoadVehicle::standard(ell, -0.6, 2.0, 50.0, 4.1);
        let inc = exact_increments(&rv, 100.0, 100.005, &ell);
        let mid = true_state(&rv, 100.0025, &ell);
        // The midpoint rule is within (Δt³/24)·max|second derivative| of the integral:
        // 7 Hz vibration of 0.03° gives |ω̈| ≈ 5.2e-4·44³ ≈ 45 rad/s³ → 2.3e-7 rad; 1 mm bumps
        // give |f̈| ≈ 1e-3·44⁴ ≈ 3.7e3 m/s⁴ → 2e-5 m/s.
        assert!((inc.dtheta - mid.omega_ib_b * 0.005).norm() < 5e-7);
        assert!((inc.dv - mid.f_b * 0.005).norm() < 5e-5);
        assert!((inc.dtheta - mid.omega_ib_b * 0.005).norm() > 0.0);
    }
}
