//! The error-state Kalman filter: propagation with the exact discrete transition, gated
//! Joseph-form updates, and per-kind counters.
//!
//! Update (z = H δx + v, R diagonal): ν = z − H δx̂, S = H P Hᵀ + R (Cholesky),
//! NIS = νᵀ S⁻¹ ν. If NIS exceeds the χ² quantile of dim z at the gate probability the
//! measurement is rejected and nothing changes; otherwise K = P Hᵀ S⁻¹, δx̂ += K ν and
//! P = (I − K H) P (I − K H)ᵀ + K R Kᵀ (Joseph form: symmetric and positive definite for any K,
//! so rounding cannot make P indefinite), then P is symmetrized. The Joseph form is evaluated
//! through the rank of H: A = (I − KH) P = P − K (P Hᵀ)ᵀ, then A (I − KH)ᵀ = A − (A Hᵀ) Kᵀ,
//! four N × M × N products instead of two N³ ones (the same expression, associated
//! differently); with the scale factors off only the 15 active states are touched.
//! Propagation: δx̂ = Φ δx̂, P = Φ P Φᵀ + Q_k, symmetrized, in the blocks of F
//! ([`crate::blocks`]; [`crate::dynamics::discretize`] is the dense reference).

use nalgebra::{Cholesky, Const, SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::blocks::{self, Transition};
use crate::chi2::chi2_quantile;
use crate::config::{ConfigError, FilterConfig};
use crate::correction::NavPoint;
use crate::dynamics::{
    ErrorModel, Linearization, process_noise_density, symmetrize, system_matrix,
};
use crate::measurement::{self, Measurement, MeasurementKind, Observation};
use crate::state::{
    ACCEL_BIAS, ACCEL_SCALE, ATT, Correction, Covariance, GYRO_BIAS, GYRO_SCALE, N, POS,
    StateVector, VEL,
};

/// Largest measurement dimension the gate has a bound for.
pub const MAX_DIM: usize = 6;

/// What an update did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum UpdateOutcome {
    /// Used; its normalized innovation squared.
    Accepted {
        /// NIS = νᵀ S⁻¹ ν.
        nis: f64,
    },
    /// Rejected by the χ² gate; the state is untouched.
    Rejected {
        /// NIS = νᵀ S⁻¹ ν.
        nis: f64,
        /// The gate's bound (χ² quantile).
        bound: f64,
    },
    /// Not usable: a non-finite value or a σ ≤ 0 in the measurement, or an innovation
    /// covariance that is not positive definite; the state is untouched.
    Invalid,
}

impl UpdateOutcome {
    /// Whether the measurement was used.
    pub fn accepted(&self) -> bool {
        matches!(self, UpdateOutcome::Accepted { .. })
    }
}

/// Counters of one measurement kind.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct KindCounters {
    /// Updates used.
    pub used: u64,
    /// Rejected by the innovation gate (an outlier, or a filter that has lost its way).
    pub rejected_gate: u64,
    /// Refused as invalid: non-finite input or σ ≤ 0.
    pub rejected_invalid: u64,
    /// Refused because S was not positive definite (numerical trouble).
    pub rejected_numerical: u64,
    /// NIS of the last gated measurement (accepted or rejected), 0 before any.
    pub last_nis: f64,
    /// Sum of the NIS of the accepted updates (mean NIS ≈ dim z for a consistent filter).
    pub nis_sum: f64,
}

/// Counters per measurement kind.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Counters {
    /// Per kind, in the order of [`MeasurementKind::ALL`].
    pub kinds: [KindCounters; 6],
}

impl Counters {
    fn index(kind: MeasurementKind) -> usize {
        MeasurementKind::ALL
            .iter()
            .position(|k| *k == kind)
            .unwrap_or(0)
    }

    /// The counters of one kind.
    pub fn get(&self, kind: MeasurementKind) -> &KindCounters {
        &self.kinds[Self::index(kind)]
    }

    fn get_mut(&mut self, kind: MeasurementKind) -> &mut KindCounters {
        &mut self.kinds[Self::index(kind)]
    }
}

/// The filter's complete state (serde), for a bit-exact resume with
/// [`ErrorStateFilter::from_state`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FilterState {
    /// Error-state estimate δx̂ (zero right after a feedback).
    pub x: StateVector,
    /// Its covariance P.
    pub p: Covariance,
    /// Update counters.
    pub counters: Counters,
}

/// The closed-loop error-state Kalman filter (module docs).
#[derive(Debug, Clone)]
pub struct ErrorStateFilter {
    config: FilterConfig,
    model: ErrorModel,
    qc: StateVector,
    gate: [f64; MAX_DIM],
    state: FilterState,
}

impl ErrorStateFilter {
    /// A filter with δx̂ = 0 and P = diag of the initial σ's.
    pub fn new(config: FilterConfig) -> Result<Self, ConfigError> {
        let mut p0 = StateVector::zeros();
        let n = &config.noise;
        for i in 0..3 {
            p0[POS + i] = config.initial.position_enu[i].powi(2);
            p0[VEL + i] = config.initial.velocity_enu[i].powi(2);
            p0[ATT + i] = config.initial.attitude_enu[i].powi(2);
            p0[GYRO_BIAS + i] = n.gyro_bias_initial.powi(2);
            p0[ACCEL_BIAS + i] = n.accel_bias_initial.powi(2);
            if config.scale_factors {
                p0[GYRO_SCALE + i] = n.gyro_scale_initial.powi(2);
                p0[ACCEL_SCALE + i] = n.accel_scale_initial.powi(2);
            }
        }
        let state = FilterState {
            x: StateVector::zeros(),
            p: Covariance::from_diagonal(&p0),
            counters: Counters::default(),
        };
        Self::from_state(config, state)
    }

    /// Resumes from a saved state with the same configuration.
    pub fn from_state(config: FilterConfig, state: FilterState) -> Result<Self, ConfigError> {
        config.validate()?;
        let gate = std::array::from_fn(|k| chi2_quantile(config.gate_probability, k + 1));
        Ok(ErrorStateFilter {
            model: ErrorModel::from_config(&config),
            qc: process_noise_density(&config.noise, config.scale_factors),
            config,
            gate,
            state,
        })
    }

    /// The complete state.
    pub fn state(&self) -> &FilterState {
        &self.state
    }

    /// The configuration.
    pub fn config(&self) -> &FilterConfig {
        &self.config
    }

    /// The error model.
    pub fn model(&self) -> &ErrorModel {
        &self.model
    }

    /// The covariance P.
    pub fn covariance(&self) -> &Covariance {
        &self.state.p
    }

    /// The error-state estimate δx̂.
    pub fn error_state(&self) -> &StateVector {
        &self.state.x
    }

    /// The counters.
    pub fn counters(&self) -> &Counters {
        &self.state.counters
    }

    /// The χ² bound for a measurement of dimension `dim` (1…[`MAX_DIM`]).
    pub fn gate_bound(&self, dim: usize) -> f64 {
        self.gate[dim.clamp(1, MAX_DIM) - 1]
    }

    /// Position σ, ENU \[m\].
    pub fn sigma_enu(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.state.p[(POS + i, POS + i)].sqrt())
    }

    /// Heading σ \[rad\]: the σ of φ_U (exact for a level attitude).
    pub fn heading_sigma(&self) -> f64 {
        self.state.p[(ATT + 2, ATT + 2)].sqrt()
    }

    /// The σ of state `i` (see [`crate::state`] for the indices).
    pub fn sigma(&self, i: usize) -> f64 {
        self.state.p[(i, i)].sqrt()
    }

    /// Propagates δx̂ and P over `dt` seconds linearized at `at`; returns the transition Φ
    /// (for quantities that propagate with the error, such as in-flight corrections).
    pub fn propagate(&mut self, at: &Linearization, dt: f64) -> Transition {
        let f = system_matrix(&self.model, at);
        let s = &mut self.state;
        blocks::propagate(
            &f,
            &self.qc,
            dt,
            self.config.scale_factors,
            &mut s.x,
            &mut s.p,
        )
    }

    /// Removes the estimate from the filter (δx̂ ← 0) and returns it: the feedback.
    pub fn take_correction(&mut self) -> Correction {
        let c = Correction::from_vector(&self.state.x);
        self.state.x = StateVector::zeros();
        c
    }

    /// Adds `dx` to the estimate (a known change of the solution's error, e.g. the part of a
    /// delayed correction its prediction missed).
    pub fn add_to_state(&mut self, dx: &StateVector) {
        self.state.x += dx;
    }

    /// Adds the variances `q` to the diagonal of P: a process-noise impulse, for a filter
    /// whose measurements have been rejected so long that it no longer believes the truth
    /// (the caller decides when: [`crate::drive::aiding`]). Entries ≤ 0 or not finite are
    /// ignored.
    pub fn add_variance(&mut self, q: &StateVector) {
        for (i, v) in q.iter().enumerate() {
            if v.is_finite() && *v > 0.0 {
                self.state.p[(i, i)] += v;
            }
        }
    }

    /// GNSS position update (lever arm from the config).
    pub fn update_gnss_position(
        &mut self,
        nav: &NavPoint,
        fix: &measurement::GnssPosition,
    ) -> UpdateOutcome {
        let o = measurement::gnss_position(nav, fix, &self.config);
        self.update_with(MeasurementKind::GnssPosition, &o)
    }

    /// GNSS velocity update (lever arm from the config, ω̂ = `nav.omega_b`).
    pub fn update_gnss_velocity(
        &mut self,
        nav: &NavPoint,
        fix: &measurement::GnssVelocity,
    ) -> UpdateOutcome {
        let o = measurement::gnss_velocity(nav, fix, &self.config);
        self.update_with(MeasurementKind::GnssVelocity, &o)
    }

    /// Zero-velocity update.
    pub fn update_zero_velocity(&mut self, nav: &NavPoint) -> UpdateOutcome {
        let o = measurement::zero_velocity(nav, &self.config);
        self.update_with(MeasurementKind::ZeroVelocity, &o)
    }

    /// Zero-angular-rate update.
    pub fn update_zero_rate(
        &mut self,
        nav: &NavPoint,
        fix: &measurement::ZeroRate,
    ) -> UpdateOutcome {
        let o = measurement::zero_rate(nav, fix, &self.config);
        self.update_with(MeasurementKind::ZeroRate, &o)
    }

    /// Non-holonomic constraint update.
    pub fn update_non_holonomic(&mut self, nav: &NavPoint) -> UpdateOutcome {
        let o = measurement::non_holonomic(nav, &self.config);
        self.update_with(MeasurementKind::NonHolonomic, &o)
    }

    /// Height update.
    pub fn update_height(&mut self, nav: &NavPoint, fix: &measurement::HeightFix) -> UpdateOutcome {
        let o = measurement::height(nav, fix);
        self.update_with(MeasurementKind::Height, &o)
    }

    /// Any measurement at the solution `nav` (its `omega_b`: the rate at the solution's time,
    /// for the lever arm).
    pub fn update(&mut self, nav: &NavPoint, m: &Measurement) -> UpdateOutcome {
        match m {
            Measurement::GnssPosition(f) => self.update_gnss_position(nav, f),
            Measurement::GnssVelocity(f) => self.update_gnss_velocity(nav, f),
            Measurement::ZeroVelocity => self.update_zero_velocity(nav),
            Measurement::ZeroRate(f) => self.update_zero_rate(nav, f),
            Measurement::NonHolonomic => self.update_non_holonomic(nav),
            Measurement::Height(f) => self.update_height(nav, f),
        }
    }

    /// The gated Joseph-form update with a linearized measurement (module docs).
    pub fn update_with<const M: usize>(
        &mut self,
        kind: MeasurementKind,
        o: &Observation<M>,
    ) -> UpdateOutcome {
        let outcome = self.gated_update(o);
        let c = self.state.counters.get_mut(kind);
        match outcome {
            UpdateOutcome::Accepted { nis } => {
                c.used += 1;
                c.last_nis = nis;
                c.nis_sum += nis;
            }
            UpdateOutcome::Rejected { nis, .. } => {
                c.rejected_gate += 1;
                c.last_nis = nis;
            }
            UpdateOutcome::Invalid => {
                if o.is_valid() {
                    c.rejected_numerical += 1;
                } else {
                    c.rejected_invalid += 1;
                }
            }
        }
        outcome
    }

    fn gated_update<const M: usize>(&mut self, o: &Observation<M>) -> UpdateOutcome {
        if !o.is_valid() {
            return UpdateOutcome::Invalid;
        }
        let s = &mut self.state;
        let pht: SMatrix<f64, N, M> = s.p * o.h.transpose();
        let innov_cov = o.h * pht + SMatrix::<f64, M, M>::from_diagonal(&o.r);
        let Some(chol) = Cholesky::<f64, Const<M>>::new(innov_cov) else {
            return UpdateOutcome::Invalid;
        };
        let nu: SVector<f64, M> = o.z - o.h * s.x;
        let nis = nu.dot(&chol.solve(&nu));
        if !nis.is_finite() {
            return UpdateOutcome::Invalid;
        }
        let bound = self.gate[M.clamp(1, MAX_DIM) - 1];
        if nis > bound {
            return UpdateOutcome::Rejected { nis, bound };
        }
        // K = P Hᵀ S⁻¹ = (S⁻¹ H P)ᵀ.
        let k: SMatrix<f64, N, M> = chol.solve(&pht.transpose()).transpose();
        s.x += k * nu;
        if self.config.scale_factors {
            joseph::<N, M>(&mut s.p, &k, &pht, &o.h, &o.r);
        } else {
            joseph_active::<M>(&mut s.p, &k, &pht, &o.h, &o.r);
        }
        symmetrize(&mut s.p);
        UpdateOutcome::Accepted { nis }
    }
}

/// Number of states active without the scale factors.
const ACTIVE: usize = 15;

/// P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ on the first `A` states (module docs): with
/// pht = P Hᵀ, (I − K H) P = P − K phtᵀ, and X (I − K H)ᵀ = X − (X Hᵀ) Kᵀ.
fn joseph<const A: usize, const M: usize>(
    p: &mut Covariance,
    k: &SMatrix<f64, N, M>,
    pht: &SMatrix<f64, N, M>,
    h: &SMatrix<f64, M, N>,
    r: &SVector<f64, M>,
) {
    let k: SMatrix<f64, A, M> = k.fixed_view::<A, M>(0, 0).into_owned();
    let pht: SMatrix<f64, A, M> = pht.fixed_view::<A, M>(0, 0).into_owned();
    let h: SMatrix<f64, M, A> = h.fixed_view::<M, A>(0, 0).into_owned();
    let pa: SMatrix<f64, A, A> = p.fixed_view::<A, A>(0, 0).into_owned();
    let x = pa - k * pht.transpose();
    let mut kr = k;
    for (j, rj) in r.iter().enumerate() {
        kr.column_mut(j).scale_mut(rj.sqrt());
    }
    let out = x - (x * h.transpose()) * k.transpose() + kr * kr.transpose();
    p.fixed_view_mut::<A, A>(0, 0).copy_from(&out);
}

/// [`joseph`] on the 15 states active without the scale factors (their H, K rows and P rows
/// are zero, and stay so).
fn joseph_active<const M: usize>(
    p: &mut Covariance,
    k: &SMatrix<f64, N, M>,
    pht: &SMatrix<f64, N, M>,
    h: &SMatrix<f64, M, N>,
    r: &SVector<f64, M>,
) {
    joseph::<ACTIVE, M>(p, k, pht, h, r);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measurement::{GnssPosition, GnssQuality};
    use ins_navmath::Euler;
    use nalgebra::Vector3;

    fn nav() -> NavPoint {
        NavPoint {
            t: 0.0,
            imu_seq: 0,
            dt: 0.01,
            lat: 0.8,
            lon: 0.1,
            h: 10.0,
            v_enu: Vector3::zeros(),
            q_bn: Euler::from_degrees(0.0, 0.0, 45.0).to_quat(),
            f_b: Vector3::new(0.0, 0.0, 9.81),
            omega_b: Vector3::zeros(),
        }
    }

    fn fix_at(n: &NavPoint, north_m: f64, sigma: f64) -> GnssPosition {
        let (r_m, _) = Ellipsoid::WGS84.radii(n.lat);
        GnssPosition {
            lat: n.lat + north_m / (r_m + n.h),
            lon: n.lon,
            h: n.h,
            sigma_enu: [sigma; 3],
            quality: GnssQuality::Fixed,
        }
    }

    use ins_navmath::Ellipsoid;

    #[test]
    fn scalar_update_is_the_textbook_one() {
        // One position axis: P = σ0², R = σ²: K = σ0²/(σ0² + σ²), P⁺ = σ0² σ²/(σ0² + σ²).
        let mut f = ErrorStateFilter::new(FilterConfig::default()).unwrap();
        let n = nav();
        let sigma0 = f.sigma_enu()[1];
        // The solution is 3 m north of the fix: z = +3 m.
        let out = f.update_gnss_position(&n, &fix_at(&n, -3.0, 2.0));
        // z is 3 m to the rounding of the latitude (≈ 1e-9 m).
        let k = sigma0.powi(2) / (sigma0.powi(2) + 4.0);
        assert!((f.error_state()[POS + 1] - k * 3.0).abs() < 1e-8);
        let p = sigma0.powi(2) * 4.0 / (sigma0.powi(2) + 4.0);
        assert!((f.sigma_enu()[1].powi(2) - p).abs() < 1e-12);
        let UpdateOutcome::Accepted { nis } = out else {
            panic!("{out:?}")
        };
        assert!((nis - 9.0 / (sigma0.powi(2) + 4.0)).abs() < 1e-8);
        // The other axes had zero innovation and no correlation: untouched.
        assert_eq!(f.error_state()[POS], 0.0);
        assert!((f.sigma_enu()[0].powi(2) - p).abs() < 1e-12);
    }

    #[test]
    fn gate_rejects_a_fifty_sigma_outlier_and_leaves_the_state() {
        let mut f = ErrorStateFilter::new(FilterConfig::default()).unwrap();
        let n = nav();
        // Shrink P first with good fixes.
        for _ in 0..20 {
            f.update_gnss_position(&n, &fix_at(&n, 0.0, 1.0));
        }
        f.take_correction();
        let before = f.state().clone();
        let sigma = (f.sigma_enu()[1].powi(2) + 1.0).sqrt();
        let out = f.update_gnss_position(&n, &fix_at(&n, 50.0 * sigma, 1.0));
        let UpdateOutcome::Rejected { nis, bound } = out else {
            panic!("{out:?}")
        };
        // 50 σ on one axis: NIS ≈ 2500 against χ²₃(0.999) = 16.27.
        assert!((nis - 2500.0).abs() < 1.0, "{nis}");
        assert!((bound - 16.266).abs() < 1e-3);
        assert_eq!(f.state().x, before.x);
        assert_eq!(f.state().p, before.p);
        let c = f.counters().get(MeasurementKind::GnssPosition);
        assert_eq!((c.used, c.rejected_gate), (20, 1));
        // A NaN fix is invalid, counted as such.
        let mut bad = fix_at(&n, 0.0, 1.0);
        bad.h = f64::NAN;
        assert_eq!(f.update_gnss_position(&n, &bad), UpdateOutcome::Invalid);
        bad = fix_at(&n, 0.0, 1.0);
        bad.sigma_enu[0] = -1.0;
        assert_eq!(f.update_gnss_position(&n, &bad), UpdateOutcome::Invalid);
        let c = f.counters().get(MeasurementKind::GnssPosition);
        assert_eq!(c.rejected_invalid, 2);
    }
}
