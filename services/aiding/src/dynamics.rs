//! Error dynamics: the system matrix F of δẋ = F δx + G w, the process noise, and their
//! discretization Φ = exp(F Δt), Q_k = ∫₀^Δt Φ(s) G Q Gᵀ Φ(s)ᵀ ds.
//!
//! F (local-level ENU, φ-angle form, crate docs for the conventions), with
//! R_m = R_M + h, R_n = R_N + h, and the frame-rate errors
//! δω_ie = [0, −U sin φ, U cos φ] δr_N/R_m,
//! δω_en = [−δv_N/R_m + v_N δr_U/R_m², δv_E/R_n − v_E δr_U/R_n²,
//!          δv_E tan φ/R_n + v_E sec²φ δr_N/(R_n R_m) − v_E tan φ δr_U/R_n²]:
//!
//! - δṙ_E = δv_E + (v_U/R_n − v_N tan φ/R_m) δr_E + v_E tan φ/R_m δr_N − v_E/R_n δr_U,
//!   δṙ_N = δv_N + v_U/R_m δr_N − v_N/R_m δr_U, δṙ_U = δv_U (the curvilinear position
//!   equations φ̇ = v_N/R_m, λ̇ = v_E/(R_n cos φ), ḣ = v_U perturbed, in metres);
//! - δv̇ = f^n × φ + C_b^n (b_a + diag(f^b) s_a) − (2ω_ie + ω_en) × δv
//!   + v × (2δω_ie + δω_en) + [0, 0, 2g/(√(R_M R_N) + h) δr_U];
//! - φ̇ = −ω_in × φ + δω_ie + δω_en − C_b^n (b_g + diag(ω^b) s_g);
//! - ḃ = −b/τ (τ = ∞: 0) for each sensor state.
//!
//! Derivatives of the radii with latitude (relative size e² of terms that are already v/R) are
//! neglected. Noise: φ is driven by the gyro white noise through −C_b^n and δv by the
//! accelerometer's through C_b^n; both are isotropic, so G Q Gᵀ is diagonal: ARW² on φ, VRW² on
//! δv, the Gauss–Markov densities 2σ²/τ (+ random walks) on the sensor states. A different
//! ARW about Up ([`ImuNoise::vertical_angle_random_walk`]) keeps it diagonal in ENU (exact for
//! a level body).
//!
//! Discretization ([`discretize`]): Φ of a sub-step h ≤ [`MAX_SUBSTEP`] by its Taylor series
//! to fourth order. The couplings b_g → φ → δv → δr are a chain of three, so the third order
//! already holds them exactly; the fourth adds the chains with one rate in them (the bias decay
//! 1/τ, Ω, ω_in), e.g. F_rv F_vφ F_φb (1/τ) h⁴/24, which at τ = 100 s and h = 0.05 s is 1e-8
//! and the third order would drop; what remains is a product of two such rates, below 1e-12.
//! Q_k by Simpson's rule on
//! Van Loan's integral, Q_h = h/6 (Q + 4 Φ_{h/2} Q Φ_{h/2}ᵀ + Φ_h Q Φ_hᵀ), which is positive
//! semi-definite by construction (a sum of congruences of Q ⪰ 0; the third-order Taylor
//! expansion of the integral is not) and accurate to O(h⁵); longer intervals are doubled up,
//! Φ_{2h} = Φ_h², Q_{2h} = Q_h + Φ_h Q_h Φ_hᵀ. [`van_loan`] is the exact reference
//! (exponential of the 42 × 42 block matrix) the tests compare with.

use ins_navmath::{EARTH_RATE, Ellipsoid, GravityModel, skew};
use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3};

use crate::config::{BiasProcess, FilterConfig};
use crate::noise::ImuNoise;
use crate::state::{
    ACCEL_BIAS, ACCEL_SCALE, ATT, Covariance, GYRO_BIAS, GYRO_SCALE, N, POS, StateVector, VEL,
};

/// Longest sub-step \[s\] of the series for Φ; longer intervals are doubled up from it.
pub const MAX_SUBSTEP: f64 = 0.05;

/// The parameters of the error model (derived from a [`FilterConfig`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ErrorModel {
    /// Reference ellipsoid.
    pub ellipsoid: Ellipsoid,
    /// Normal-gravity model.
    pub gravity: GravityModel,
    /// Gyro bias correlation time \[s\] (∞: no decay).
    pub gyro_bias_tau: f64,
    /// Accelerometer bias correlation time \[s\].
    pub accel_bias_tau: f64,
    /// Whether the scale-factor states are active.
    pub scale_factors: bool,
}

impl ErrorModel {
    /// The model of a configuration (random-walk biases have τ = ∞).
    pub fn from_config(c: &FilterConfig) -> Self {
        let (tg, ta) = match c.bias_process {
            BiasProcess::GaussMarkov => (
                c.noise.gyro_bias_correlation_time,
                c.noise.accel_bias_correlation_time,
            ),
            BiasProcess::RandomWalk => (f64::INFINITY, f64::INFINITY),
        };
        ErrorModel {
            ellipsoid: c.ellipsoid,
            gravity: c.gravity,
            gyro_bias_tau: tg,
            accel_bias_tau: ta,
            scale_factors: c.scale_factors,
        }
    }
}

/// The point the error dynamics are linearized about.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Linearization {
    /// Latitude \[rad\].
    pub lat: f64,
    /// Height \[m\].
    pub h: f64,
    /// ENU velocity [m/s].
    pub v_enu: Vector3<f64>,
    /// Attitude q_b^n (ENU).
    pub q_bn: UnitQuaternion<f64>,
    /// Specific force f^b [m/s²] (compensated).
    pub f_b: Vector3<f64>,
    /// Angular rate ω_ib^b [rad/s] (compensated).
    pub omega_b: Vector3<f64>,
}

fn set(f: &mut Covariance, r: usize, c: usize, m: &Matrix3<f64>) {
    f.fixed_view_mut::<3, 3>(r, c).copy_from(m);
}

/// The system matrix F at `at` (module docs).
pub fn system_matrix(model: &ErrorModel, at: &Linearization) -> Covariance {
    let (r_m, r_n) = model.ellipsoid.radii(at.lat);
    let (rm, rn) = (r_m + at.h, r_n + at.h);
    let (s, c) = at.lat.sin_cos();
    let tan = s / c;
    let (ve, vn, vu) = (at.v_enu.x, at.v_enu.y, at.v_enu.z);
    let u = EARTH_RATE;
    let w_ie = Vector3::new(0.0, u * c, u * s);
    let w_en = Vector3::new(-vn / rm, ve / rn, ve * tan / rn);
    let c_bn = at.q_bn.to_rotation_matrix().into_inner();
    let f_n = c_bn * at.f_b;
    let g = model.ellipsoid.gravity(model.gravity, at.lat, at.h);
    // δω_en = a_v δv + a_r δr, δω_ie = b_r δr.
    let a_v = Matrix3::new(0.0, -1.0 / rm, 0.0, 1.0 / rn, 0.0, 0.0, tan / rn, 0.0, 0.0);
    let a_r = Matrix3::new(
        0.0,
        0.0,
        vn / (rm * rm),
        0.0,
        0.0,
        -ve / (rn * rn),
        0.0,
        ve / (c * c * rn * rm),
        -ve * tan / (rn * rn),
    );
    let b_r = Matrix3::new(0.0, 0.0, 0.0, 0.0, -u * s / rm, 0.0, 0.0, u * c / rm, 0.0);
    let f_rr = Matrix3::new(
        vu / rn - vn * tan / rm,
        ve * tan / rm,
        -ve / rn,
        0.0,
        vu / rm,
        -vn / rm,
        0.0,
        0.0,
        0.0,
    );
    let v_x = skew(&at.v_enu);
    let mut f_vr = v_x * (2.0 * b_r + a_r);
    f_vr[(2, 2)] += 2.0 * g / ((r_m * r_n).sqrt() + at.h);

    let mut f = Covariance::zeros();
    set(&mut f, POS, POS, &f_rr);
    set(&mut f, POS, VEL, &Matrix3::identity());
    set(&mut f, VEL, POS, &f_vr);
    set(&mut f, VEL, VEL, &(v_x * a_v - skew(&(2.0 * w_ie + w_en))));
    set(&mut f, VEL, ATT, &skew(&f_n));
    set(&mut f, VEL, ACCEL_BIAS, &c_bn);
    set(&mut f, ATT, POS, &(b_r + a_r));
    set(&mut f, ATT, VEL, &a_v);
    set(&mut f, ATT, ATT, &(-skew(&(w_ie + w_en))));
    set(&mut f, ATT, GYRO_BIAS, &(-c_bn));
    let decay = |tau: f64| if tau.is_finite() { -1.0 / tau } else { 0.0 };
    for i in 0..3 {
        f[(GYRO_BIAS + i, GYRO_BIAS + i)] = decay(model.gyro_bias_tau);
        f[(ACCEL_BIAS + i, ACCEL_BIAS + i)] = decay(model.accel_bias_tau);
    }
    if model.scale_factors {
        set(
            &mut f,
            VEL,
            ACCEL_SCALE,
            &(c_bn * Matrix3::from_diagonal(&at.f_b)),
        );
        set(
            &mut f,
            ATT,
            GYRO_SCALE,
            &(-c_bn * Matrix3::from_diagonal(&at.omega_b)),
        );
    }
    f
}

/// The diagonal of the continuous process-noise matrix G Q Gᵀ (module docs); the scale-factor
/// entries are zero when `scale_factors` is off, the position entries always. The bias
/// densities are 2σ²/τ + rw² for either [`BiasProcess`].
pub fn process_noise_density(noise: &ImuNoise, scale_factors: bool) -> StateVector {
    let mut q = StateVector::zeros();
    let qg = ImuNoise::markov_density(
        noise.gyro_bias_instability,
        noise.gyro_bias_correlation_time,
        noise.gyro_bias_random_walk,
    );
    let qa = ImuNoise::markov_density(
        noise.accel_bias_instability,
        noise.accel_bias_correlation_time,
        noise.accel_bias_random_walk,
    );
    for i in 0..3 {
        q[VEL + i] = noise.velocity_random_walk.powi(2);
        q[ATT + i] = if i == 2 {
            noise.vertical_arw().powi(2)
        } else {
            noise.angle_random_walk.powi(2)
        };
        q[GYRO_BIAS + i] = qg;
        q[ACCEL_BIAS + i] = qa;
        if scale_factors {
            q[GYRO_SCALE + i] = noise.gyro_scale_random_walk.powi(2);
            q[ACCEL_SCALE + i] = noise.accel_scale_random_walk.powi(2);
        }
    }
    q
}

/// Fourth-order Taylor series of exp(F h).
fn series(f: &Covariance, h: f64) -> Covariance {
    let a = f * h;
    let a2 = a * a;
    let a3 = a2 * a;
    let a4 = a2 * a2;
    Covariance::identity() + a + a2 * 0.5 + a3 * (1.0 / 6.0) + a4 * (1.0 / 24.0)
}

/// Φ Q Φᵀ for a diagonal Q ⪰ 0 given by its diagonal.
fn congruence_diag(phi: &Covariance, q: &StateVector) -> Covariance {
    let mut l = *phi;
    for (j, qj) in q.iter().enumerate() {
        let s = qj.sqrt();
        l.column_mut(j).scale_mut(s);
    }
    l * l.transpose()
}

/// Number of doublings so that `dt / 2^m` ≤ [`MAX_SUBSTEP`].
fn doublings(dt: f64) -> u32 {
    let mut m = 0;
    while dt / f64::from(1u32 << m) > MAX_SUBSTEP && m < 30 {
        m += 1;
    }
    m
}

/// Φ = exp(F Δt) (module docs: fourth-order series on sub-steps ≤ [`MAX_SUBSTEP`], squared
/// up).
pub fn transition(f: &Covariance, dt: f64) -> Covariance {
    let m = doublings(dt);
    let mut phi = series(f, dt / f64::from(1u32 << m));
    for _ in 0..m {
        phi = phi * phi;
    }
    phi
}

/// Φ and Q_k over `dt` for the system matrix `f` and the diagonal continuous noise `q`
/// (module docs: Simpson's rule on Van Loan's integral, doubled up).
pub fn discretize(f: &Covariance, q: &StateVector, dt: f64) -> (Covariance, Covariance) {
    let m = doublings(dt);
    let h = dt / f64::from(1u32 << m);
    let phi_half = series(f, 0.5 * h);
    let mut phi = phi_half * phi_half;
    let mut qk = (Covariance::from_diagonal(q)
        + congruence_diag(&phi_half, q) * 4.0
        + congruence_diag(&phi, q))
        * (h / 6.0);
    for _ in 0..m {
        qk += phi * qk * phi.transpose();
        phi = phi * phi;
    }
    symmetrize(&mut qk);
    (phi, qk)
}

/// Replaces `p` by (p + pᵀ)/2.
pub fn symmetrize(p: &mut Covariance) {
    for i in 0..N {
        for j in (i + 1)..N {
            let m = 0.5 * (p[(i, j)] + p[(j, i)]);
            p[(i, j)] = m;
            p[(j, i)] = m;
        }
    }
}

type Block = SMatrix<f64, 42, 42>;

/// exp(A) by scaling and squaring with an 18-term Taylor series (‖A/2^s‖₁ ≤ 1/2, so the
/// truncation is below 1e-22 relative): the reference only, ~50× the cost of [`discretize`].
fn expm_block(a: &Block) -> Block {
    let norm = (0..42)
        .map(|j| a.column(j).iter().map(|x| x.abs()).sum::<f64>())
        .fold(0.0, f64::max);
    let mut s = 0;
    while norm / f64::from(1u32 << s) > 0.5 && s < 40 {
        s += 1;
    }
    let a = a / f64::from(1u32 << s);
    let mut term = Block::identity();
    let mut e = Block::identity();
    for k in 1..=18 {
        term = term * a / k as f64;
        e += term;
    }
    for _ in 0..s {
        e = e * e;
    }
    e
}

/// Van Loan's method, exact to rounding: with B = exp([[−F, GQGᵀ], [0, Fᵀ]] Δt),
/// Φ = B₂₂ᵀ and Q_k = Φ B₁₂. The reference for [`discretize`] (tests and bench).
pub fn van_loan(f: &Covariance, q: &StateVector, dt: f64) -> (Covariance, Covariance) {
    let mut a = Block::zeros();
    a.fixed_view_mut::<21, 21>(0, 0).copy_from(&(-f * dt));
    a.fixed_view_mut::<21, 21>(0, 21)
        .copy_from(&(Covariance::from_diagonal(q) * dt));
    a.fixed_view_mut::<21, 21>(21, 21)
        .copy_from(&(f.transpose() * dt));
    let b = expm_block(&a);
    let phi: Covariance = b.fixed_view::<21, 21>(21, 21).transpose();
    let mut qk = phi * b.fixed_view::<21, 21>(0, 21);
    symmetrize(&mut qk);
    (phi, qk)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ins_navmath::Euler;

    fn point() -> Linearization {
        Linearization {
            lat: 0.9,
            h: 250.0,
            v_enu: Vector3::new(14.0, -11.0, 0.4),
            q_bn: Euler::from_degrees(2.0, -3.0, 128.0).to_quat(),
            f_b: Vector3::new(0.8, -1.3, 9.9),
            omega_b: Vector3::new(0.02, -0.01, 0.15),
        }
    }

    fn model(scale: bool) -> ErrorModel {
        ErrorModel {
            ellipsoid: Ellipsoid::WGS84,
            gravity: GravityModel::Somigliana,
            gyro_bias_tau: 100.0,
            accel_bias_tau: f64::INFINITY,
            scale_factors: scale,
        }
    }

    #[test]
    fn discretization_matches_van_loan() {
        let f = system_matrix(&model(true), &point());
        let mut noise = ImuNoise::consumer_mems();
        noise.gyro_scale_random_walk = 1e-5;
        noise.accel_scale_random_walk = 2e-5;
        noise.accel_bias_random_walk = 1e-5;
        let q = process_noise_density(&noise, true);
        for dt in [0.01, 0.1, 0.64, 3.0] {
            let (phi, qk) = discretize(&f, &q, dt);
            let (phi_ref, q_ref) = van_loan(&f, &q, dt);
            let e_phi = (phi - phi_ref).amax() / phi_ref.amax();
            assert!(e_phi < 1e-9, "dt {dt}: Φ relative error {e_phi:e}");
            // Each entry relative to the geometric mean of its diagonal entries (the scale of
            // a covariance entry), so the tiny position entries are checked too. Simpson's rule
            // is exact for the integrand's terms up to s³; the s⁴ term (ARW through φ → δv → δr)
            // is 4 % off, but it is ~1e-6 of Q_rr at these Δt.
            let mut worst = 0.0f64;
            for i in 0..N {
                for j in 0..N {
                    let scale = (q_ref[(i, i)] * q_ref[(j, j)]).sqrt();
                    if scale > 0.0 {
                        worst = worst.max((qk[(i, j)] - q_ref[(i, j)]).abs() / scale);
                    }
                }
            }
            eprintln!("dt {dt}: Φ error {e_phi:.1e}, Q error {worst:.1e}");
            assert!(worst < 1e-4, "dt {dt}: Q relative error {worst:e}");
            assert!(qk.symmetric_eigenvalues().min() > -1e-25);
        }
    }

    #[test]
    fn scale_factor_columns_vanish_when_off() {
        let f = system_matrix(&model(false), &point());
        for r in 0..N {
            for c in GYRO_SCALE..N {
                assert_eq!(f[(r, c)], 0.0);
            }
        }
        let q = process_noise_density(&ImuNoise::tactical(), false);
        assert!(q.rows(GYRO_SCALE, 6).iter().all(|&x| x == 0.0));
        assert!(q.rows(POS, 3).iter().all(|&x| x == 0.0));
    }

    #[test]
    fn schuler_and_vertical_eigenvalues() {
        // At rest the horizontal (δv, φ) loop oscillates at the Schuler frequency √(g/R) and
        // the vertical channel diverges at √(2g/R) (ALGORITHMS.md "Error behaviour",
        // "Vertical channel"): read both off F's eigenvalues.
        let mut at = point();
        at.v_enu = Vector3::zeros();
        let g = Ellipsoid::WGS84.normal_gravity(at.lat, at.h);
        at.f_b = at.q_bn.inverse() * Vector3::new(0.0, 0.0, g);
        let f = system_matrix(&model(false), &at);
        let f9 = f.fixed_view::<9, 9>(0, 0).into_owned();
        let eig = f9.complex_eigenvalues();
        let (r_m, r_n) = Ellipsoid::WGS84.radii(at.lat);
        let r = (r_m * r_n).sqrt() + at.h;
        let schuler = (g / r).sqrt();
        let max_imag = eig.iter().map(|e| e.im.abs()).fold(0.0, f64::max);
        let max_real = eig.iter().map(|e| e.re).fold(f64::MIN, f64::max);
        // The Earth rate splits the Schuler pair by ±Ω sin φ (Foucault).
        let foucault = EARTH_RATE * at.lat.sin();
        assert!(
            (max_imag - (schuler + foucault)).abs() < 0.02 * schuler,
            "{max_imag}"
        );
        assert!(
            (max_real - (2.0 * g / r).sqrt()).abs() < 1e-2 * max_real,
            "{max_real}"
        );
    }
}
