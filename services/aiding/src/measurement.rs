//! Measurement models: each builds z = predicted − measured, its Jacobian H with respect to
//! the error state (z = H δx + noise, crate docs) and the noise variances R (diagonal).
//!
//! | kind | z | nonzero blocks of H |
//! |---|---|---|
//! | GNSS position | r̂ + Ĉ l_b − r_GNSS (metres ENU via the radii) | δr: I; φ: [(Ĉ l_b)×] |
//! | GNSS velocity | v̂ + Ĉ (ω̂ × l_b) − v_GNSS | δv: I; φ: [(Ĉ(ω̂ × l_b))×]; b_g: −Ĉ[l_b×]; s_g: −Ĉ[l_b×] diag ω̂ |
//! | ZUPT | v̂ | δv: I |
//! | ZARU | ω̂ − Ĉᵀ ω_ie^n | b_g: I; s_g: diag ω̂; φ: Ĉᵀ [ω_ie^n ×] |
//! | NHC | rows x, z of C_vb (Ĉᵀ v̂ + ω̂ × l_c) | δv: rows of C_vb Ĉᵀ; φ: rows of −C_vb Ĉᵀ [v̂×]; b_g: rows of −C_vb [l_c×]; s_g: rows of −C_vb [l_c×] diag ω̂ |
//! | height | ĥ − h_baro | δr_U: 1 |
//!
//! Derivations, with Ĉ = (I − [φ×]) C: (Ĉ − C) a = (C a) × φ for any body vector a;
//! Ĉᵀ = Cᵀ (I + [φ×]); δω = b_g + diag(ω) s_g. The Earth rate is neglected in the lever-arm
//! velocity (ALGORITHMS.md "Aiding").

use ins_navmath::rotation::wrap_pi;
use ins_navmath::{Ellipsoid, earth_rate_n, skew};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};

use crate::config::{FilterConfig, QualityFactors};
use crate::correction::NavPoint;
use crate::state::{ATT, GYRO_BIAS, GYRO_SCALE, N, POS, VEL};

/// The solution type of a GNSS fix, which scales its reported σ ([`QualityFactors`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum GnssQuality {
    /// RTK with fixed ambiguities.
    Fixed,
    /// RTK with float ambiguities.
    Float,
    /// Differential (DGPS, SBAS).
    Dgps,
    /// Single-point (autonomous) solution.
    Single,
}

/// A GNSS position fix of the antenna, valid at the IMU sample it comes with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GnssPosition {
    /// Geodetic latitude \[rad\].
    pub lat: f64,
    /// Longitude \[rad\].
    pub lon: f64,
    /// Ellipsoidal height \[m\].
    pub h: f64,
    /// Reported 1σ, ENU \[m\].
    pub sigma_enu: [f64; 3],
    /// Solution type.
    pub quality: GnssQuality,
}

/// A GNSS velocity of the antenna, valid at the IMU sample it comes with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GnssVelocity {
    /// Velocity relative to the earth, ENU [m/s].
    pub v_enu: [f64; 3],
    /// Reported 1σ, ENU [m/s].
    pub sigma_enu: [f64; 3],
    /// Solution type.
    pub quality: GnssQuality,
}

/// An external (barometric) ellipsoidal height of the IMU.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HeightFix {
    /// Height \[m\].
    pub h: f64,
    /// 1σ \[m\].
    pub sigma: f64,
}

/// A zero-angular-rate observation: the compensated rate of a body at rest relative to the
/// earth, averaged over an interval ending at the sample (consecutive ones should not overlap,
/// or their noise is correlated).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ZeroRate {
    /// Mean compensated rate ω^b [rad/s].
    pub omega_b: [f64; 3],
    /// Averaging interval \[s\] (> 0).
    pub interval: f64,
}

/// A measurement valid at one IMU sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Measurement {
    /// GNSS position of the antenna.
    GnssPosition(GnssPosition),
    /// GNSS velocity of the antenna.
    GnssVelocity(GnssVelocity),
    /// Zero velocity (ZUPT): the vehicle is at rest (σ [`FilterConfig::zupt_sigma`]).
    ZeroVelocity,
    /// Zero angular rate (ZARU): the body does not turn relative to the earth, so its mean
    /// compensated rate is the Earth rate (σ² = [`FilterConfig::zaru_sigma`]² + ARW²/interval).
    ZeroRate(ZeroRate),
    /// Non-holonomic constraint: no vehicle-frame right or up velocity
    /// (σ [`FilterConfig::nhc_sigma`]); only while moving on the ground and not skidding.
    NonHolonomic,
    /// External height.
    Height(HeightFix),
}

/// The kinds of measurement (for counters).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum MeasurementKind {
    /// [`Measurement::GnssPosition`].
    GnssPosition,
    /// [`Measurement::GnssVelocity`].
    GnssVelocity,
    /// [`Measurement::ZeroVelocity`].
    ZeroVelocity,
    /// [`Measurement::ZeroRate`].
    ZeroRate,
    /// [`Measurement::NonHolonomic`].
    NonHolonomic,
    /// [`Measurement::Height`].
    Height,
}

impl MeasurementKind {
    /// All kinds, in counter order.
    pub const ALL: [MeasurementKind; 6] = [
        MeasurementKind::GnssPosition,
        MeasurementKind::GnssVelocity,
        MeasurementKind::ZeroVelocity,
        MeasurementKind::ZeroRate,
        MeasurementKind::NonHolonomic,
        MeasurementKind::Height,
    ];
}

impl Measurement {
    /// Its kind.
    pub fn kind(&self) -> MeasurementKind {
        match self {
            Measurement::GnssPosition(_) => MeasurementKind::GnssPosition,
            Measurement::GnssVelocity(_) => MeasurementKind::GnssVelocity,
            Measurement::ZeroVelocity => MeasurementKind::ZeroVelocity,
            Measurement::ZeroRate(_) => MeasurementKind::ZeroRate,
            Measurement::NonHolonomic => MeasurementKind::NonHolonomic,
            Measurement::Height(_) => MeasurementKind::Height,
        }
    }
}

/// A linearized measurement: z = H δx + v, v ~ N(0, diag r).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation<const M: usize> {
    /// Jacobian H.
    pub h: SMatrix<f64, M, N>,
    /// z = predicted − measured.
    pub z: SVector<f64, M>,
    /// Noise variances (the diagonal of R).
    pub r: SVector<f64, M>,
}

impl<const M: usize> Observation<M> {
    fn zeros() -> Self {
        Observation {
            h: SMatrix::zeros(),
            z: SVector::zeros(),
            r: SVector::zeros(),
        }
    }

    /// Whether H and z are finite and every variance is finite and > 0.
    pub fn is_valid(&self) -> bool {
        self.h.iter().chain(self.z.iter()).all(|x| x.is_finite())
            && self.r.iter().all(|r| r.is_finite() && *r > 0.0)
    }
}

fn set3<const M: usize>(o: &mut Observation<M>, col: usize, m: &Matrix3<f64>) {
    o.h.fixed_view_mut::<3, 3>(0, col).copy_from(m);
}

/// The σ used for a reported σ: NaN (an invalid measurement) unless the reported one is
/// finite and > 0, else `max(σ · factor, floor)`.
fn quality_sigma(sigma: f64, q: &QualityFactors, quality: GnssQuality, floor: f64) -> f64 {
    if !(sigma.is_finite() && sigma > 0.0) {
        return f64::NAN;
    }
    (sigma * q.factor(quality)).max(floor)
}

/// GNSS position with the lever arm (module table).
pub fn gnss_position(nav: &NavPoint, fix: &GnssPosition, cfg: &FilterConfig) -> Observation<3> {
    let ell: &Ellipsoid = &cfg.ellipsoid;
    let l_n = nav.c_bn() * cfg.lever_arm();
    let (r_m, r_n) = ell.radii(nav.lat);
    let mut o = Observation::<3>::zeros();
    o.z = Vector3::new(
        wrap_pi(nav.lon - fix.lon) * (r_n + nav.h) * nav.lat.cos(),
        (nav.lat - fix.lat) * (r_m + nav.h),
        nav.h - fix.h,
    ) + l_n;
    set3(&mut o, POS, &Matrix3::identity());
    set3(&mut o, ATT, &skew(&l_n));
    for i in 0..3 {
        let s = quality_sigma(
            fix.sigma_enu[i],
            &cfg.quality,
            fix.quality,
            cfg.quality.position_floor,
        );
        o.r[i] = s * s;
    }
    o
}

/// GNSS velocity with the lever arm (module table); ω̂ is `nav.omega_b`.
pub fn gnss_velocity(nav: &NavPoint, fix: &GnssVelocity, cfg: &FilterConfig) -> Observation<3> {
    let c = nav.c_bn();
    let l = cfg.lever_arm();
    let l_v = c * nav.omega_b.cross(&l);
    let mut o = Observation::<3>::zeros();
    o.z = nav.v_enu + l_v - Vector3::from(fix.v_enu);
    set3(&mut o, VEL, &Matrix3::identity());
    set3(&mut o, ATT, &skew(&l_v));
    let c_l = -c * skew(&l);
    set3(&mut o, GYRO_BIAS, &c_l);
    if cfg.scale_factors {
        set3(
            &mut o,
            GYRO_SCALE,
            &(c_l * Matrix3::from_diagonal(&nav.omega_b)),
        );
    }
    for i in 0..3 {
        let s = quality_sigma(
            fix.sigma_enu[i],
            &cfg.quality,
            fix.quality,
            cfg.quality.velocity_floor,
        );
        o.r[i] = s * s;
    }
    o
}

/// Zero velocity (module table).
pub fn zero_velocity(nav: &NavPoint, cfg: &FilterConfig) -> Observation<3> {
    let mut o = Observation::<3>::zeros();
    o.z = nav.v_enu;
    set3(&mut o, VEL, &Matrix3::identity());
    o.r = Vector3::repeat(cfg.zupt_sigma.powi(2));
    o
}

/// Zero angular rate (module table).
pub fn zero_rate(nav: &NavPoint, fix: &ZeroRate, cfg: &FilterConfig) -> Observation<3> {
    let omega_b = &Vector3::from(fix.omega_b);
    let interval = if fix.interval > 0.0 {
        fix.interval
    } else {
        f64::NAN
    };
    let c_nb = nav.c_bn().transpose();
    let w_ie = earth_rate_n(nav.lat);
    let mut o = Observation::<3>::zeros();
    o.z = omega_b - c_nb * w_ie;
    set3(&mut o, GYRO_BIAS, &Matrix3::identity());
    set3(&mut o, ATT, &(c_nb * skew(&w_ie)));
    if cfg.scale_factors {
        set3(&mut o, GYRO_SCALE, &Matrix3::from_diagonal(omega_b));
    }
    let white = cfg.noise.angle_random_walk.powi(2) / interval;
    o.r = Vector3::repeat(cfg.zaru_sigma.powi(2) + white);
    o
}

/// Non-holonomic constraint at the point l_c = [`FilterConfig::nhc_lever_arm_b`] (module
/// table): the vehicle-frame right and up velocity of that point, v_c = Ĉᵀ v̂ + ω̂ × l_c in
/// body axes (the Earth rate neglected, as for the GNSS lever arm).
pub fn non_holonomic(nav: &NavPoint, cfg: &FilterConfig) -> Observation<2> {
    let c_vb = cfg.mounting();
    let m = c_vb * nav.c_bn().transpose();
    let l = cfg.nhc_lever_arm();
    let v_v = m * nav.v_enu + c_vb * nav.omega_b.cross(&l);
    let h_phi = -m * skew(&nav.v_enu);
    let h_bg = -c_vb * skew(&l);
    let h_sg = h_bg * Matrix3::from_diagonal(&nav.omega_b);
    let mut o = Observation::<2>::zeros();
    for (row, axis) in [0usize, 2].into_iter().enumerate() {
        o.z[row] = v_v[axis];
        for j in 0..3 {
            o.h[(row, VEL + j)] = m[(axis, j)];
            o.h[(row, ATT + j)] = h_phi[(axis, j)];
            o.h[(row, GYRO_BIAS + j)] = h_bg[(axis, j)];
            if cfg.scale_factors {
                o.h[(row, GYRO_SCALE + j)] = h_sg[(axis, j)];
            }
        }
        o.r[row] = cfg.nhc_sigma[row].powi(2);
    }
    o
}

/// External height (module table).
pub fn height(nav: &NavPoint, fix: &HeightFix) -> Observation<1> {
    let mut o = Observation::<1>::zeros();
    o.z[0] = nav.h - fix.h;
    o.h[(0, POS + 2)] = 1.0;
    o.r[0] = if fix.sigma > 0.0 {
        fix.sigma * fix.sigma
    } else {
        f64::NAN
    };
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::correction::{apply_correction, correct_imu};
    use crate::state::{Correction, StateVector};
    use ins_navmath::Euler;

    fn nav() -> NavPoint {
        NavPoint {
            t: 0.0,
            imu_seq: 0,
            dt: 0.01,
            lat: 0.7,
            lon: 2.0,
            h: 80.0,
            v_enu: Vector3::new(9.0, 15.0, -0.4),
            q_bn: Euler::from_degrees(4.0, 2.0, 31.0).to_quat(),
            f_b: Vector3::new(0.3, 1.0, 9.7),
            omega_b: Vector3::new(0.05, -0.02, 0.3),
        }
    }

    fn cfg() -> FilterConfig {
        let m = Euler::from_degrees(0.5, -1.0, 2.0).to_dcm().transpose();
        FilterConfig {
            lever_arm_b: [0.4, 1.3, 0.9],
            nhc_lever_arm_b: [-0.2, -1.4, -1.1],
            scale_factors: true,
            c_vb: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)])),
            ..Default::default()
        }
    }

    /// For a small error dx of each state in turn, the solution the computed one stands for is
    /// `truth` = computed with the error removed (position, velocity, attitude by
    /// [`apply_correction`], the sensor output by [`correct_imu`]). The model evaluated on both
    /// must differ by H dx: this checks H against the nonlinear prediction, independently of
    /// how H was derived. (For the "zero" measurements the model on the truth is the true value
    /// of the quantity, zero when the constraint holds.)
    fn check_jacobian<const M: usize>(name: &str, model: impl Fn(&NavPoint) -> Observation<M>) {
        let computed = nav();
        let steps = [0.1, 0.01, 1e-4, 1e-5, 1e-4, 1e-4, 1e-4];
        for k in 0..N {
            let mut dx = StateVector::zeros();
            dx[k] = steps[k / 3];
            let c = Correction::from_vector(&dx);
            let mut truth = apply_correction(&computed, &c, &Ellipsoid::WGS84);
            (truth.f_b, truth.omega_b) = correct_imu(&computed.f_b, &computed.omega_b, &c);
            let o = model(&computed);
            let dz = o.z - model(&truth).z;
            let pred = o.h * dx;
            let tol = 2e-3 * pred.amax() + 1e-10;
            assert!(
                (dz - pred).amax() < tol,
                "{name} state {k}: dz {dz:?} H dx {pred:?}"
            );
        }
    }

    #[test]
    fn jacobians_match_the_nonlinear_models() {
        let cfg = cfg();
        let n = nav();
        // A fix at the computed solution (it cancels in the difference; near, so that the
        // metric conversion by the radii stays linear).
        let pos = GnssPosition {
            lat: n.lat,
            lon: n.lon,
            h: n.h,
            sigma_enu: [1.0; 3],
            quality: GnssQuality::Fixed,
        };
        let vel = GnssVelocity {
            v_enu: n.v_enu.into(),
            sigma_enu: [0.1; 3],
            quality: GnssQuality::Fixed,
        };
        let baro = HeightFix {
            h: 70.0,
            sigma: 1.0,
        };
        check_jacobian("position", |s| gnss_position(s, &pos, &cfg));
        check_jacobian("velocity", |s| gnss_velocity(s, &vel, &cfg));
        check_jacobian("zupt", |s| zero_velocity(s, &cfg));
        check_jacobian("zaru", |s| {
            let fix = ZeroRate {
                omega_b: s.omega_b.into(),
                interval: 1.0,
            };
            zero_rate(s, &fix, &cfg)
        });
        check_jacobian("nhc", |s| non_holonomic(s, &cfg));
        check_jacobian("height", |s| height(s, &baro));
    }

    #[test]
    fn quality_scales_and_floors_the_sigma() {
        let mut cfg = cfg();
        cfg.quality.position_floor = 0.5;
        let n = nav();
        let mut fix = GnssPosition {
            lat: n.lat,
            lon: n.lon,
            h: n.h,
            sigma_enu: [0.01, 1.0, 2.0],
            quality: GnssQuality::Single,
        };
        let o = gnss_position(&n, &fix, &cfg);
        assert_eq!(o.r, Vector3::new(0.25, 100.0, 400.0));
        fix.quality = GnssQuality::Float;
        assert_eq!(
            gnss_position(&n, &fix, &cfg).r,
            Vector3::new(0.25, 9.0, 36.0)
        );
        // With the lever arm, the antenna of a solution exactly at the fix is off by Ĉ l.
        let l_n = n.c_bn() * cfg.lever_arm();
        assert!((o.z - l_n).norm() < 1e-9);
    }
}
