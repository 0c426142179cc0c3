//! Shared by the simulator tests: simulated stationary data with the driver's sensor models,
//! the effective biases it carries, and the limits of `ALGORITHMS.md` with a noise term.
//!
//! Noise term. From the loop equations in `loops.rs` (stationary error model, Ω = U cos φ),
//! the gyrocompass channel gives, with P(s) = s³ + g₁s² + g₂s + g₃ (gains of ω_g, ζ):
//!
//! φ_U = −(g₃/Ω) ε_E / P(s) + (g₃/(gΩ)) s n_a / P(s),
//!
//! and a leveling channel (gains k of ω_l) φ = −(k₂s + k₃)/P_l · n_a/g − s(s + k₁)/P_l · ε.
//! For white noise of density N through H(s) = (b₀s² + b₁s + b₂)/(s³ + a₁s² + a₂s + a₃) the
//! stationary variance is N² (b₀²a₂a₃ + (b₁² − 2b₀b₂)a₃ + b₂²a₁) / (2a₃(a₁a₂ − a₃)) (the
//! standard table of ∫|H|²dω/2π). The noise term of a limit is 3σ of that, plus (when the
//! azimuth loop ran only a few time constants) 3σ of the analytic starting heading's noise,
//! N_g/(Ω√T_fine), times the loop's decay e^{−ωt}(1 + ωt + (ωt)²/2).
#![allow(dead_code)]

use ins_alignment::{AlignmentConfig, AlignmentOutcome, Phase, Site, loop_gains};
use ins_driver::sensor::{Grade, ImuErrors, arw_to_density, vrw_to_density};
use ins_driver::{Format, ImuRecord, Replay, ReplayConfig, SimConfig, Simulator};
use ins_navmath::earth::{EARTH_RATE, Ellipsoid, earth_rate_n};
use ins_navmath::rotation::{Euler, wrap_pi};
use nalgebra::{Matrix3, Vector3};

/// Stationary variance per unit noise density of (b₀s² + b₁s + b₂)/(s³ + a₁s² + a₂s + a₃).
pub fn white_variance(b: [f64; 3], a: [f64; 3]) -> f64 {
    let ([b0, b1, b2], [a1, a2, a3]) = (b, a);
    (b0 * b0 * a2 * a3 + (b1 * b1 - 2.0 * b0 * b2) * a3 + b2 * b2 * a1)
        / (2.0 * a3 * (a1 * a2 - a3))
}

/// Angle between the estimated and the true up axis, in the body frame [rad].
pub fn tilt_error(est: &Euler, truth: &Euler) -> f64 {
    let up_e = est.to_dcm().transpose() * Vector3::z();
    let up_t = truth.to_dcm().transpose() * Vector3::z();
    up_e.cross(&up_t).norm().atan2(up_e.dot(&up_t))
}

fn matrix(m: [[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| m[i][j])
}

/// Simulated stationary data and what it carries.
pub struct SimRun {
    /// The measured samples.
    pub samples: Vec<ImuRecord>,
    /// Effective gyro error in the navigation frame [rad/s]: scale factor and misalignment
    /// acting on the true rate, plus the constant and Gauss–Markov bias averaged after 200 s.
    pub dw_n: Vector3<f64>,
    /// Effective accelerometer error in the navigation frame [m/s²], the same way.
    pub df_n: Vector3<f64>,
    /// Normal gravity at the site.
    pub g: f64,
    /// White-noise densities (ARW rad/√s, VRW (m/s)/√s) of the grade.
    pub arw: f64,
    /// See `arw`.
    pub vrw: f64,
}

/// `Simulator::stationary` with the grade's preset (signs from `seed`) at 100 Hz.
pub fn simulate(grade: Grade, seed: u64, site: Site, truth: Euler, duration_s: f64) -> SimRun {
    let config = SimConfig {
        rate_hz: 100.0,
        duration_s,
        errors: ImuErrors::preset(grade, seed),
        seed,
    };
    let sim =
        Simulator::stationary((site.latitude, site.longitude, site.height), truth, config).unwrap();
    let (th, dv, _) = sim.exact_sample(1);
    let dt = sim.dt();
    let errors = sim.errors().clone();
    let w_b = Vector3::from(th) / dt;
    let f_b = Vector3::from(dv) / dt;
    let (mut gb, mut ab, mut n) = (Vector3::zeros(), Vector3::zeros(), 0.0);
    let mut samples = Vec::with_capacity((duration_s * 100.0) as usize);
    for (imu, t) in sim {
        if imu.t() > 200.0 {
            gb += Vector3::from(t.gyro_bias);
            ab += Vector3::from(t.accel_bias);
            n += 1.0;
        }
        samples.push(imu);
    }
    let id = Matrix3::identity();
    let dw_b = (matrix(errors.gyro.sensor_matrix()) - id) * w_b + gb / n;
    let df_b = (matrix(errors.accel.sensor_matrix()) - id) * f_b + ab / n;
    let c = truth.to_dcm();
    let spec = grade.spec();
    SimRun {
        samples,
        dw_n: c * dw_b,
        df_n: c * df_b,
        g: Ellipsoid::WGS84.normal_gravity(site.latitude, site.height),
        arw: arw_to_density(spec.arw_deg_per_sqrt_h),
        vrw: vrw_to_density(spec.vrw_ug_per_sqrt_hz),
    }
}

/// Limits of one run, each split into its bias part (1.2 × the physics) and its noise part.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// 1.2·|δf_h|/g [rad].
    pub tilt_bias: f64,
    /// 3σ tilt noise [rad].
    pub tilt_noise: f64,
    /// 1.2·(|δω_E|/Ω + |tan φ|·|δf_E|/g + g₂/g₃·|δω_U|) [rad].
    pub heading_bias: f64,
    /// 3σ heading noise, including the analytic start not yet forgotten [rad].
    pub heading_noise: f64,
}

impl Limits {
    /// Tilt limit [rad].
    pub fn tilt(&self) -> f64 {
        self.tilt_bias + self.tilt_noise
    }
    /// Heading limit [rad].
    pub fn heading(&self) -> f64 {
        self.heading_bias + self.heading_noise
    }
}

/// The limits for `run` aligned at `site` with `cfg`, after `t_fine` s of fine leveling and
/// `t_gyro` s of gyrocompassing.
pub fn limits(
    run: &SimRun,
    site: &Site,
    cfg: &AlignmentConfig,
    t_fine: f64,
    t_gyro: f64,
) -> Limits {
    let lat = site.latitude;
    let g = run.g;
    let omega = EARTH_RATE * lat.cos();
    let (g1, g2, g3) = loop_gains(cfg.gyrocompass_bandwidth, cfg.damping);
    let pg = [g1, g2, g3];
    let heading_var = (run.arw / omega).powi(2) * white_variance([0.0, 0.0, g3], pg)
        + (run.vrw / (g * omega)).powi(2) * white_variance([0.0, g3, 0.0], pg);
    let x = cfg.gyrocompass_bandwidth * t_gyro;
    let decay = (-x).exp() * (1.0 + x + 0.5 * x * x);
    let start = run.arw / (omega * t_fine.sqrt()) * decay;
    let (k1, k2, k3) = loop_gains(cfg.leveling_bandwidth, cfg.damping);
    let pl = [k1, k2, k3];
    let tilt_var = (run.vrw / g).powi(2) * white_variance([0.0, k2, k3], pl)
        + run.arw.powi(2) * white_variance([1.0, k1, 0.0], pl);
    Limits {
        tilt_bias: 1.2 * run.df_n.xy().norm() / g,
        tilt_noise: 3.0 * tilt_var.sqrt(),
        heading_bias: 1.2
            * (run.dw_n.x.abs() / omega
                + lat.tan().abs() * run.df_n.x.abs() / g
                + g2 / g3 * run.dw_n.z.abs()),
        heading_noise: 3.0 * heading_var.sqrt() + 3.0 * start,
    }
}

/// 1°/h [rad/s].
pub const DEG_PER_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;
/// 1 µg [m/s²].
pub const UG: f64 = 9.80665e-6;

/// The PSINS laser-gyro recording of a rocking parked vehicle.
pub const LASERGYRO_FILE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/data/psins-lasergyro/lasergyro.imu"
);

/// All samples of [`LASERGYRO_FILE`].
pub fn read_lasergyro() -> Vec<ImuRecord> {
    let replay = Replay::open(LASERGYRO_FILE, Format::Psins, ReplayConfig::default())
        .expect("open lasergyro.imu");
    replay.map(|r| r.expect("valid sample")).collect()
}

/// Stationary increments: ω_ib^b = C_n^b ω_ie^n, f^b = C_n^b [0, 0, g], plus constant biases
/// (exact closed form); after `move_at` s (if any) the vehicle accelerates forward at 0.5 m/s².
pub fn stationary(
    site: &Site,
    att: &Euler,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    seconds: f64,
    dt: f64,
    move_at: Option<f64>,
) -> Vec<ImuRecord> {
    let c_nb = att.to_dcm().transpose();
    let g = Ellipsoid::WGS84.normal_gravity(site.latitude, site.height);
    let w = c_nb * earth_rate_n(site.latitude) + gyro_bias;
    let f = c_nb * Vector3::new(0.0, 0.0, g) + accel_bias;
    let n = (seconds / dt).round() as u64;
    (1..=n)
        .map(|k| {
            let t = k as f64 * dt;
            let a = match move_at {
                Some(t0) if t > t0 => Vector3::new(0.0, 0.5, 0.0),
                _ => Vector3::zeros(),
            };
            ImuRecord {
                seq: k - 1,
                t_ns: (t * 1e9).round() as i64,
                dt,
                dtheta: (w * dt).into(),
                dv: ((f + a) * dt).into(),
                status: 0,
            }
        })
        .collect()
}

/// Physics limits (`ALGORITHMS.md`) for constant biases, projected on the navigation frame and
/// with a 20 % margin: (tilt [rad], heading [rad]). Heading: δω_E/(U cos φ), plus the
/// tan φ·δa_E/g coupling of the tilt on the leveled Earth rate.
pub fn bias_limits(
    site: &Site,
    truth: &Euler,
    gyro_bias: &Vector3<f64>,
    accel_bias: &Vector3<f64>,
) -> (f64, f64) {
    let c = truth.to_dcm();
    let g = Ellipsoid::WGS84.normal_gravity(site.latitude, site.height);
    let da_n = c * accel_bias;
    let dw_n = c * gyro_bias;
    let tilt_limit = 1.2 * da_n.xy().norm() / g;
    let u_cos = EARTH_RATE * site.latitude.cos();
    let head_limit = 1.2 * (dw_n.x.abs() / u_cos + site.latitude.tan().abs() * da_n.x.abs() / g);
    (tilt_limit, head_limit)
}

/// A drive-off at `start` s is reported within 2 s and nothing of the acceleration went into
/// the attitude: heading and pitch are the `parked` ones to well within their 1σ.
pub fn assert_drive_off_reported_and_kept(
    out: &AlignmentOutcome,
    parked: &AlignmentOutcome,
    start: f64,
) {
    let t = out.motion_at.expect("drive-off not reported");
    println!("motion at {t:.2} s: {}", out.last.motion.unwrap());
    assert!(t > start && t <= start + 2.0, "reported at {t}");
    assert_eq!(out.last.phase, Phase::Gyrocompassing);
    let dh = wrap_pi(out.last.euler.heading - parked.last.euler.heading).abs();
    assert!(
        dh < 0.1 * parked.last.sigma[2],
        "heading moved by {}°",
        dh.to_degrees()
    );
    let dp = (out.last.euler.pitch - parked.last.euler.pitch).abs();
    assert!(
        dp < 0.1 * parked.last.sigma[1],
        "pitch moved by {}\"",
        dp.to_degrees() * 3600.0
    );
}

/// Prints the report at the end of each phase.
pub fn print_phase_ends(out: &AlignmentOutcome) {
    for r in &out.phase_ends {
        println!(
            "{:?} t={:.1} r={:.3} p={:.3} h={:.3} 1σ={:.3}° conv={}",
            r.phase,
            r.t,
            r.euler.roll.to_degrees(),
            r.euler.pitch.to_degrees(),
            r.euler.heading.to_degrees(),
            r.sigma[2].to_degrees(),
            r.converged
        );
    }
}
