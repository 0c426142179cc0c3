//! The propagation the filter runs: Φ, Q_k and Φ P Φᵀ + Q_k in the blocks F actually has.
//!
//! With the navigation states n = (δr, δv, φ) (9) and the sensor states s (S = 6 biases, or
//! 12 with the scale factors), F = [[A, B], [0, D]]: A (9 × 9) the navigation error dynamics,
//! B (9 × S) how the sensor errors drive them (C_b^n, −C_b^n, and their diag(f), diag(ω)
//! products), D diagonal (−1/τ, or 0). So is Φ = exp(F h), and its blocks are, to third order,
//!
//! - Φ_nn = I + A h + A² h²/2 + A³ h³/6,
//! - Φ_ns = B h + (A B + B D) h²/2 + (A² B + A B D + B D²) h³/6,
//! - Φ_ss = exp(D h) (exact, diagonal).
//!
//! Third order is all the large terms there are: A's large entries (I from δv to δr, [f^n ×]
//! from φ to δv) and B's form the chain b_g → φ → δv → δr, nilpotent after three steps; every
//! other product carries a rate (Ω, ω_in, v/R ≤ 1e-4 /s, 1/τ ≤ 1e-2 /s), and the first dropped
//! terms are the three-link chains extended by one rate, (rate · h)/4 of the term they extend:
//! 5e-4 for τ = 100 s and 4e-6 for the Earth rate at h = 0.2 s, the longest step taken
//! ([`MAX_STEP`]; longer intervals are sub-stepped with the same F). On P and on a correction
//! that is below 1e-6 of their σ's against Van Loan's exact discretization (the test).
//! Q_k is Simpson's rule on Van Loan's integral as in [`crate::dynamics::discretize`],
//! h/6 (Q + 4 Φ_{h/2} Q Φ_{h/2}ᵀ + Φ_h Q Φ_hᵀ), each congruence in blocks with Q diagonal;
//! Φ_{h/2} reuses the powers of Φ_h. Then Φ P Φᵀ in blocks:
//! T_n = Φ_nn P_nn + Φ_ns P_sn, T_s = Φ_nn P_ns + Φ_ns P_ss, P'_nn = T_n Φ_nnᵀ + T_s Φ_nsᵀ,
//! P'_ns = T_s Φ_ss, P'_ss = Φ_ss P_ss Φ_ss. With the scale factors off only the 15 × 15 that
//! is not zero is touched, so their rows and columns stay exactly zero. The dense path
//! ([`crate::dynamics::discretize`], [`crate::dynamics::van_loan`]) stays as the reference
//! the tests compare with.

use nalgebra::{SMatrix, SVector};

use crate::dynamics::symmetrize;
use crate::state::{Covariance, StateVector};

/// The longest step of one series \[s\]; longer intervals take equal sub-steps.
pub const MAX_STEP: f64 = 0.2;

type Nn = SMatrix<f64, 9, 9>;

/// Φ of one interval in blocks, for S sensor states.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockTransition<const S: usize> {
    /// Φ_nn (9 × 9).
    pub nn: Nn,
    /// Φ_ns (9 × S).
    pub ns: SMatrix<f64, 9, S>,
    /// The diagonal of Φ_ss.
    pub ss: SVector<f64, S>,
}

/// Φ of one interval: biases only (15 states) or with the scale factors (21).
// Returned by value once per propagation and used at once: boxing the larger variant would
// allocate every time.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Transition {
    /// The scale-factor states are off.
    Biases(BlockTransition<6>),
    /// All 21 states.
    Full(BlockTransition<12>),
}

impl Transition {
    /// Φ x.
    pub fn apply(&self, x: &StateVector) -> StateVector {
        match self {
            Transition::Biases(t) => t.apply(x),
            Transition::Full(t) => t.apply(x),
        }
    }

    /// Φ as a dense 21 × 21 matrix (for tests and callers that want it).
    pub fn dense(&self) -> Covariance {
        match self {
            Transition::Biases(t) => t.dense(),
            Transition::Full(t) => t.dense(),
        }
    }
}

/// The blocks of F: A, B and the diagonal of D.
fn split<const S: usize>(f: &Covariance) -> (Nn, SMatrix<f64, 9, S>, SVector<f64, S>) {
    let a: Nn = f.fixed_view::<9, 9>(0, 0).into_owned();
    let b: SMatrix<f64, 9, S> = f.fixed_view::<9, S>(0, 9).into_owned();
    let d = SVector::<f64, S>::from_fn(|i, _| f[(9 + i, 9 + i)]);
    (a, b, d)
}

/// The powers of F's blocks one series needs.
struct Powers<const S: usize> {
    a: Nn,
    a2: Nn,
    a3: Nn,
    b: SMatrix<f64, 9, S>,
    ab: SMatrix<f64, 9, S>,
    a2b: SMatrix<f64, 9, S>,
    d: SVector<f64, S>,
}

impl<const S: usize> Powers<S> {
    fn new(f: &Covariance) -> Self {
        let (a, b, d) = split::<S>(f);
        let a2 = a * a;
        let ab = a * b;
        Powers {
            a3: a2 * a,
            a2b: a * ab,
            a,
            a2,
            b,
            ab,
            d,
        }
    }

    /// Φ over `h` (module docs).
    fn transition(&self, h: f64) -> BlockTransition<S> {
        let (h2, h3) = (h * h / 2.0, h * h * h / 6.0);
        let nn = Nn::identity() + self.a * h + self.a2 * h2 + self.a3 * h3;
        let mut ns = self.b * h + self.ab * h2 + self.a2b * h3;
        for j in 0..S {
            let dj = self.d[j];
            if dj != 0.0 {
                let col =
                    self.b.column(j) * (dj * h2 + dj * dj * h3) + self.ab.column(j) * (dj * h3);
                let mut c = ns.column_mut(j);
                c += col;
            }
        }
        let ss = self.d.map(|dj| (dj * h).exp());
        BlockTransition { nn, ns, ss }
    }
}

impl<const S: usize> BlockTransition<S> {
    /// Φ x.
    pub fn apply(&self, x: &StateVector) -> StateVector {
        let xn = x.fixed_rows::<9>(0);
        let xs = x.fixed_rows::<S>(9);
        let mut out = *x;
        out.fixed_rows_mut::<9>(0)
            .copy_from(&(self.nn * xn + self.ns * xs));
        out.fixed_rows_mut::<S>(9)
            .copy_from(&xs.component_mul(&self.ss));
        out
    }

    /// Φ dense (the states beyond 9 + S: identity).
    pub fn dense(&self) -> Covariance {
        let mut phi = Covariance::identity();
        phi.fixed_view_mut::<9, 9>(0, 0).copy_from(&self.nn);
        phi.fixed_view_mut::<9, S>(0, 9).copy_from(&self.ns);
        for i in 0..S {
            phi[(9 + i, 9 + i)] = self.ss[i];
        }
        phi
    }

    /// `second` after `self`: the transition over both intervals.
    fn then(&self, second: &Self) -> Self {
        BlockTransition {
            nn: second.nn * self.nn,
            ns: second.nn * self.ns + second.ns * SMatrix::<f64, S, S>::from_diagonal(&self.ss),
            ss: second.ss.component_mul(&self.ss),
        }
    }

    /// Adds w Φ Q Φᵀ (Q diagonal: `qn`, `qs`) to the blocks of `p`.
    fn add_congruence(
        &self,
        qn: &SVector<f64, 9>,
        qs: &SVector<f64, S>,
        w: f64,
        p: &mut Covariance,
    ) {
        let mut ln = self.nn;
        for j in 0..9 {
            ln.column_mut(j).scale_mut(qn[j].sqrt());
        }
        let mut ls = self.ns;
        for j in 0..S {
            ls.column_mut(j).scale_mut(qs[j].sqrt());
        }
        let nn = (ln * ln.transpose() + ls * ls.transpose()) * w;
        let mut ns = self.ns;
        for j in 0..S {
            ns.column_mut(j).scale_mut(qs[j] * self.ss[j] * w);
        }
        let mut v = p.fixed_view_mut::<9, 9>(0, 0);
        v += nn;
        let mut v = p.fixed_view_mut::<9, S>(0, 9);
        v += ns;
        let mut v = p.fixed_view_mut::<S, 9>(9, 0);
        v += ns.transpose();
        for j in 0..S {
            p[(9 + j, 9 + j)] += qs[j] * self.ss[j] * self.ss[j] * w;
        }
    }

    /// P ← Φ P Φᵀ (module docs).
    fn congruence(&self, p: &mut Covariance) {
        let pnn: Nn = p.fixed_view::<9, 9>(0, 0).into_owned();
        let pns: SMatrix<f64, 9, S> = p.fixed_view::<9, S>(0, 9).into_owned();
        let pss: SMatrix<f64, S, S> = p.fixed_view::<S, S>(9, 9).into_owned();
        let tn = self.nn * pnn + self.ns * pns.transpose();
        let mut ts = self.nn * pns + self.ns * pss;
        let nn = tn * self.nn.transpose() + ts * self.ns.transpose();
        for j in 0..S {
            ts.column_mut(j).scale_mut(self.ss[j]);
        }
        let ss = SMatrix::<f64, S, S>::from_fn(|i, j| pss[(i, j)] * self.ss[i] * self.ss[j]);
        p.fixed_view_mut::<9, 9>(0, 0).copy_from(&nn);
        p.fixed_view_mut::<9, S>(0, 9).copy_from(&ts);
        p.fixed_view_mut::<S, 9>(9, 0).copy_from(&ts.transpose());
        p.fixed_view_mut::<S, S>(9, 9).copy_from(&ss);
    }
}

/// One interval `dt` with the system matrix `f` and the diagonal continuous noise `qc`:
/// x ← Φ x, P ← Φ P Φᵀ + Q_k (symmetrized); returns Φ (module docs).
fn propagate_sized<const S: usize>(
    f: &Covariance,
    qc: &StateVector,
    dt: f64,
    x: &mut StateVector,
    p: &mut Covariance,
) -> BlockTransition<S> {
    let steps = (dt / MAX_STEP).ceil().max(1.0);
    let h = dt / steps;
    let powers = Powers::<S>::new(f);
    let half = powers.transition(0.5 * h);
    let full = powers.transition(h);
    let qn: SVector<f64, 9> = qc.fixed_rows::<9>(0).into_owned();
    let qs: SVector<f64, S> = qc.fixed_rows::<S>(9).into_owned();
    let mut total = full;
    for k in 0..steps as usize {
        full.congruence(p);
        // Simpson: h/6 (Q + 4 Φ_{h/2} Q Φ_{h/2}ᵀ + Φ_h Q Φ_hᵀ).
        for i in 0..9 {
            p[(i, i)] += qn[i] * h / 6.0;
        }
        for j in 0..S {
            p[(9 + j, 9 + j)] += qs[j] * h / 6.0;
        }
        half.add_congruence(&qn, &qs, 4.0 * h / 6.0, p);
        full.add_congruence(&qn, &qs, h / 6.0, p);
        if k > 0 {
            total = total.then(&full);
        }
    }
    *x = total.apply(x);
    symmetrize(p);
    total
}

/// The filter's propagation over `dt` (module docs): x ← Φ x, P ← Φ P Φᵀ + Q_k with F = `f`
/// and the diagonal continuous noise `qc`; `scale_factors` says whether the scale-factor
/// states are active (otherwise their rows and columns of `f`, `qc` and `p` must be zero, and
/// stay so). Returns Φ.
pub fn propagate(
    f: &Covariance,
    qc: &StateVector,
    dt: f64,
    scale_factors: bool,
    x: &mut StateVector,
    p: &mut Covariance,
) -> Transition {
    if scale_factors {
        Transition::Full(propagate_sized::<12>(f, qc, dt, x, p))
    } else {
        Transition::Biases(propagate_sized::<6>(f, qc, dt, x, p))
    }
}

/// exp(F τ) x without forming a matrix: sub-steps of at most [`MAX_STEP`] with the series to
/// sixth order on the vector (the nilpotent chain is exact after the third, the rest is of the
/// size of the rates). For a correction predicted over the feedback lag.
pub fn expm_apply(f: &Covariance, x: &StateVector, tau: f64) -> StateVector {
    let steps = (tau / MAX_STEP).ceil().max(1.0);
    let h = tau / steps;
    let (a, b, d) = split::<12>(f);
    // F x in blocks: [A x_n + B x_s; D x_s].
    let f_x = |v: &StateVector| {
        let (vn, vs) = (v.fixed_rows::<9>(0), v.fixed_rows::<12>(9));
        let mut out = StateVector::zeros();
        out.fixed_rows_mut::<9>(0).copy_from(&(a * vn + b * vs));
        out.fixed_rows_mut::<12>(9).copy_from(&vs.component_mul(&d));
        out
    };
    let mut y = *x;
    for _ in 0..steps as usize {
        let mut term = y;
        for k in 1..=6 {
            term = f_x(&term) * (h / k as f64);
            y += term;
        }
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::{
        ErrorModel, Linearization, process_noise_density, system_matrix, van_loan,
    };
    use crate::noise::ImuNoise;
    use ins_navmath::{Ellipsoid, Euler, GravityModel};
    use nalgebra::Vector3;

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

    fn model(scale: bool, tau: f64) -> ErrorModel {
        ErrorModel {
            ellipsoid: Ellipsoid::WGS84,
            gravity: GravityModel::Somigliana,
            gyro_bias_tau: tau,
            accel_bias_tau: f64::INFINITY,
            scale_factors: scale,
        }
    }

    /// A covariance of the size a running filter has (σ ~ 1 m, 0.1 m/s, 1 mrad, the grade's
    /// sensor σ's) with correlations.
    fn a_covariance(scale: bool) -> Covariance {
        let n = ImuNoise::consumer_mems();
        let mut s = StateVector::zeros();
        for i in 0..3 {
            s[i] = 1.0;
            s[3 + i] = 0.1;
            s[6 + i] = 1e-3;
            s[9 + i] = n.gyro_bias_initial;
            s[12 + i] = n.accel_bias_initial;
            if scale {
                s[15 + i] = n.gyro_scale_initial;
                s[18 + i] = n.accel_scale_initial;
            }
        }
        let corr = Covariance::from_fn(|i, j| {
            if i == j {
                1.0
            } else {
                0.3 * (-(i as f64 - j as f64).abs() / 3.0).exp()
            }
        });
        Covariance::from_diagonal(&s) * corr * Covariance::from_diagonal(&s)
    }

    #[test]
    fn blocks_match_van_loan_on_the_covariance() {
        for (scale, tau) in [(false, f64::INFINITY), (true, 100.0), (false, 50.0)] {
            let f = system_matrix(&model(scale, tau), &point());
            let mut noise = ImuNoise::consumer_mems();
            noise.accel_bias_random_walk = 1e-5;
            if scale {
                noise.gyro_scale_random_walk = 1e-5;
            }
            let q = process_noise_density(&noise, scale);
            for dt in [0.01, 0.1, 0.2, 0.64] {
                let (phi_ref, q_ref) = van_loan(&f, &q, dt);
                let p0 = a_covariance(scale);
                let want = phi_ref * p0 * phi_ref.transpose() + q_ref;
                let mut p = p0;
                let mut x =
                    StateVector::from_fn(|i, _| (i as f64 * 0.37).sin() * p0[(i, i)].sqrt());
                let x0 = x;
                let phi = propagate(&f, &q, dt, scale, &mut x, &mut p);
                // Each entry against its diagonal's scale (the geometric mean).
                let mut worst = 0.0f64;
                for i in 0..21 {
                    for j in 0..21 {
                        let s = (want[(i, i)] * want[(j, j)]).sqrt();
                        if s > 0.0 {
                            worst = worst.max((p[(i, j)] - want[(i, j)]).abs() / s);
                        }
                    }
                }
                let dx = phi_ref * x0 - x;
                let e_x = (0..21)
                    .filter(|&i| want[(i, i)] > 0.0)
                    .map(|i| dx[i].abs() / want[(i, i)].sqrt())
                    .fold(0.0, f64::max);
                eprintln!(
                    "scale {scale} τ {tau} dt {dt}: P error {worst:.1e}, x error {e_x:.1e} σ"
                );
                assert!(worst < 1e-6, "P relative error {worst:e}");
                assert!(e_x < 1e-6, "x error {e_x:e} σ");
                let e_phi = (phi.dense() - phi_ref).amax() / phi_ref.amax();
                eprintln!("  Φ error {e_phi:.1e}");
                // The largest dropped term: F_rv F_vφ F_φb (1/τ) h⁴/24 ≈ 7e-6 at τ = 100 s.
                assert!(e_phi < 1e-5, "Φ relative error {e_phi:e}");
                if !scale {
                    for i in 15..21 {
                        for j in 0..21 {
                            assert_eq!(p[(i, j)], 0.0);
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn expm_apply_matches_the_exponential() {
        let f = system_matrix(&model(true, 100.0), &point());
        let x = StateVector::from_fn(|i, _| 1e-3 * (i as f64 + 1.0).cos());
        for tau in [0.01, 0.64, 3.0] {
            let (phi, _) = van_loan(&f, &StateVector::zeros(), tau);
            let want = phi * x;
            let got = expm_apply(&f, &x, tau);
            assert!((got - want).amax() < 1e-9 * want.amax(), "τ {tau}");
        }
    }
}
