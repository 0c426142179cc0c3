//! The simulated world of the tests: exact IMU increments of closed-form trajectories
//! (`ins_navmath::reference`, independent of the mechanization and of the filter), our own
//! sensor corruption (constant bias, scale factor, white noise; seeded), GNSS fixes from the
//! truth with seeded noise, and the error of a solution against the truth in the crate's
//! convention.

use std::sync::OnceLock;

use ins_aiding::{Correction, GnssPosition, GnssQuality, GnssVelocity, ImuNoise, NavPoint};
use ins_navmath::reference::{
    Increments, RoadVehicle, Stationary, Trajectory, exact_increments, true_state,
};
use ins_navmath::rotation::{quat_to_rotation_vector, rotation_vector_to_quat, wrap_pi};
use ins_navmath::{Ellipsoid, Euler};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// IMU sample interval [s] (100 Hz).
pub const DT: f64 = 0.01;
/// The ellipsoid of everything.
pub const ELL: Ellipsoid = Ellipsoid::WGS84;
/// Length of the cached road drive [s].
pub const ROAD_S: f64 = 620.0;

/// The true state at one sample.
#[derive(Debug, Clone, Copy)]
pub struct TruthSample {
    pub t: f64,
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
    pub v_enu: Vector3<f64>,
    pub q_bn: UnitQuaternion<f64>,
    /// Body rate relative to the earth (for the antenna's lever-arm velocity).
    pub omega_eb_b: Vector3<f64>,
}

/// A sampled trajectory: `samples[k]` at t = k·DT, `incs[k]` the exact increments over
/// [k·DT, (k+1)·DT].
#[derive(Debug)]
pub struct Truth {
    pub samples: Vec<TruthSample>,
    pub incs: Vec<Increments>,
}

fn sample<T: Trajectory>(traj: &T, t: f64) -> TruthSample {
    let s = true_state(traj, t, &ELL);
    TruthSample {
        t,
        lat: s.lat,
        lon: s.lon,
        h: s.h,
        v_enu: s.v_enu,
        q_bn: s.q_bn,
        omega_eb_b: s.omega_eb_b,
    }
}

fn generate<T: Trajectory + Sync>(traj: &T, seconds: f64) -> Truth {
    let n = (seconds / DT).round() as usize;
    // Two threads: the machine has two cores and the other tests wait for this anyway.
    let half = n / 2;
    let part = |a: usize, b: usize| {
        let incs: Vec<_> = (a..b)
            .map(|k| exact_increments(traj, k as f64 * DT, (k + 1) as f64 * DT, &ELL))
            .collect();
        let samples: Vec<_> = (a..b).map(|k| sample(traj, k as f64 * DT)).collect();
        (incs, samples)
    };
    let ((mut incs, mut samples), (incs2, samples2)) = std::thread::scope(|s| {
        let h = s.spawn(|| part(half, n + 1));
        (part(0, half), h.join().expect("truth thread"))
    });
    incs.extend(incs2);
    samples.extend(samples2);
    Truth { samples, incs }
}

/// Start of the road drive: 52° N, heading 30°.
pub fn road_vehicle() -> RoadVehicle {
    RoadVehicle::standard(ELL, 52f64.to_radians(), 0.2, 150.0, 30f64.to_radians())
}

/// The standard road drive (ins_navmath's `RoadVehicle`: 7–33 m/s, loops, hills, vibration),
/// computed once per test binary.
pub fn road() -> &'static Truth {
    static T: OnceLock<Truth> = OnceLock::new();
    T.get_or_init(|| generate(&road_vehicle(), ROAD_S))
}

/// At rest, tilted, at 47° N: every increment is the same.
pub fn stationary(seconds: f64) -> Truth {
    let traj = Stationary {
        ellipsoid: ELL,
        lat: 47f64.to_radians(),
        lon: 0.3,
        h: 400.0,
        euler: Euler::from_degrees(2.0, -3.0, 75.0),
    };
    let n = (seconds / DT).round() as usize;
    let inc = exact_increments(&traj, 0.0, DT, &ELL);
    let s0 = sample(&traj, 0.0);
    Truth {
        samples: (0..=n)
            .map(|k| TruthSample {
                t: k as f64 * DT,
                ..s0
            })
            .collect(),
        incs: vec![inc; n + 1],
    }
}

/// The simulator's grades.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Grade {
    Navigation,
    Tactical,
    Mems,
}

impl Grade {
    pub fn noise(self) -> ImuNoise {
        match self {
            Grade::Navigation => ImuNoise::navigation(),
            Grade::Tactical => ImuNoise::tactical(),
            Grade::Mems => ImuNoise::consumer_mems(),
        }
    }
}

/// The constant sensor errors of a simulated unit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorErrors {
    pub gyro_bias: Vector3<f64>,
    pub accel_bias: Vector3<f64>,
    pub gyro_scale: Vector3<f64>,
    pub accel_scale: Vector3<f64>,
}

impl SensorErrors {
    /// The grade's magnitudes (as the simulator's presets) with seeded signs; scale factors
    /// only if `scale`.
    pub fn draw(noise: &ImuNoise, scale: bool, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut signed =
            |m: f64| Vector3::from_fn(|_, _| if rng.random_bool(0.5) { m } else { -m });
        let k = if scale { 1.0 } else { 0.0 };
        SensorErrors {
            gyro_bias: signed(noise.gyro_bias_initial),
            accel_bias: signed(noise.accel_bias_initial),
            gyro_scale: signed(noise.gyro_scale_initial * k),
            accel_scale: signed(noise.accel_scale_initial * k),
        }
    }
}

/// measured = (1 + s)·true + b·dt + white noise of the grade's ARW/VRW (per sample σ√dt).
#[derive(Debug, Clone)]
pub struct Corruptor {
    pub errors: SensorErrors,
    arw: f64,
    vrw: f64,
    rng: ChaCha8Rng,
}

impl Corruptor {
    pub fn new(errors: SensorErrors, noise: &ImuNoise, seed: u64) -> Self {
        Corruptor {
            errors,
            arw: noise.angle_random_walk,
            vrw: noise.velocity_random_walk,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    pub fn apply(&mut self, inc: &Increments) -> (Vector3<f64>, Vector3<f64>) {
        let e = &self.errors;
        let mut white = |s: f64| {
            Vector3::from_fn(|_, _| s * DT.sqrt() * self.rng.sample::<f64, _>(StandardNormal))
        };
        let nw = white(self.arw);
        let na = white(self.vrw);
        (
            inc.dtheta.component_mul(&e.gyro_scale.add_scalar(1.0)) + e.gyro_bias * DT + nw,
            inc.dv.component_mul(&e.accel_scale.add_scalar(1.0)) + e.accel_bias * DT + na,
        )
    }
}

/// Seeded normal draws.
pub fn normal3(rng: &mut ChaCha8Rng, sigma: [f64; 3]) -> Vector3<f64> {
    Vector3::from_fn(|i, _| sigma[i] * rng.sample::<f64, _>(StandardNormal))
}

/// A GNSS fix of the antenna at lever arm `lever` (body) from the truth, with white noise of
/// σ_p per axis (m) and σ_v (m/s).
pub fn gnss_fix(
    s: &TruthSample,
    lever: &Vector3<f64>,
    sigma_p: f64,
    sigma_v: f64,
    rng: &mut ChaCha8Rng,
) -> (GnssPosition, GnssVelocity) {
    let c = s.q_bn.to_rotation_matrix();
    let d = c * lever + normal3(rng, [sigma_p; 3]);
    let (r_m, r_n) = ELL.radii(s.lat);
    let pos = GnssPosition {
        lat: s.lat + d.y / (r_m + s.h),
        lon: s.lon + d.x / ((r_n + s.h) * s.lat.cos()),
        h: s.h + d.z,
        sigma_enu: [sigma_p; 3],
        quality: GnssQuality::Fixed,
    };
    let v = s.v_enu + c * s.omega_eb_b.cross(lever) + normal3(rng, [sigma_v; 3]);
    let vel = GnssVelocity {
        v_enu: v.into(),
        sigma_enu: [sigma_v; 3],
        quality: GnssQuality::Fixed,
    };
    (pos, vel)
}

/// The error of a solution against the truth: computed minus true, δr in metres ENU, δv,
/// and φ with Ĉ = (I − [φ×]) C, i.e. C Ĉᵀ = I + [φ×].
pub fn nav_error(nav: &NavPoint, s: &TruthSample) -> Correction {
    let (r_m, r_n) = ELL.radii(s.lat);
    Correction {
        dr_enu: Vector3::new(
            wrap_pi(nav.lon - s.lon) * (r_n + s.h) * s.lat.cos(),
            (nav.lat - s.lat) * (r_m + s.h),
            nav.h - s.h,
        ),
        dv_enu: nav.v_enu - s.v_enu,
        phi: quat_to_rotation_vector(&(s.q_bn * nav.q_bn.inverse())),
        ..Default::default()
    }
}

/// The computed solution that has the error `c` against the truth (inverse of [`nav_error`]).
pub fn with_error(
    s: &TruthSample,
    c: &Correction,
) -> (f64, f64, f64, Vector3<f64>, UnitQuaternion<f64>) {
    let (r_m, r_n) = ELL.radii(s.lat);
    (
        s.lat + c.dr_enu.y / (r_m + s.h),
        s.lon + c.dr_enu.x / ((r_n + s.h) * s.lat.cos()),
        s.h + c.dr_enu.z,
        s.v_enu + c.dv_enu,
        rotation_vector_to_quat(&-c.phi) * s.q_bn,
    )
}
