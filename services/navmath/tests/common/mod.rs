//! Shared test harness: runs the mechanization on exact increments of a reference trajectory.
#![allow(dead_code)]

use ins_navmath::reference::{Increments, Trajectory, exact_increments, true_state};
use ins_navmath::rotation::wrap_pi;
use ins_navmath::{Ellipsoid, InitialState, Strapdown, StrapdownConfig, c_ne};
use nalgebra::Vector3;

/// Sensor errors added to the exact increments.
#[derive(Clone, Copy, Default)]
pub struct SensorErrors {
    /// Accelerometer bias in body axes [m/s²].
    pub accel_bias: Vector3<f64>,
    /// Gyro drift in body axes [rad/s].
    pub gyro_drift: Vector3<f64>,
}

/// One recorded error sample.
#[derive(Clone, Copy, Debug)]
pub struct ErrSample {
    /// Time [s].
    pub t: f64,
    /// Position error in the true ENU frame [m].
    pub pos_enu: Vector3<f64>,
    /// Heading error [rad].
    pub heading: f64,
}

impl ErrSample {
    pub fn horizontal(&self) -> f64 {
        self.pos_enu.xy().norm()
    }
}

pub struct Run {
    pub samples: Vec<ErrSample>,
    pub nav: Strapdown,
    /// Largest ECEF jump between consecutive steps divided by the true one (continuity).
    pub max_jump_ratio: f64,
}

impl Run {
    pub fn last(&self) -> ErrSample {
        *self.samples.last().unwrap()
    }
    pub fn max_horizontal(&self) -> f64 {
        self.samples
            .iter()
            .map(|s| s.horizontal())
            .fold(0.0, f64::max)
    }
}

/// Error of the solution against the truth at the solution time.
pub fn error_of<T: Trajectory>(traj: &T, ell: &Ellipsoid, nav: &Strapdown) -> ErrSample {
    let st = true_state(traj, nav.time(), ell);
    let d = nav.position_ecef() - st.r_e;
    let pos_enu = c_ne(st.lat, st.lon).transpose() * d;
    ErrSample {
        t: nav.time(),
        pos_enu,
        heading: wrap_pi(nav.heading() - st.euler.heading),
    }
}

/// The exact initial solution of `traj` at `t0`.
pub fn initial<T: Trajectory>(traj: &T, ell: &Ellipsoid, t0: f64) -> InitialState {
    let st = true_state(traj, t0, ell);
    InitialState {
        t: t0,
        lat: st.lat,
        lon: st.lon,
        h: st.h,
        v_enu: st.v_enu,
        q_bn: st.q_bn,
        wander_angle: 0.0,
    }
}

/// Exact increments for `n` samples of `dt` from `t0`.
pub fn increments<T: Trajectory>(
    traj: &T,
    ell: &Ellipsoid,
    t0: f64,
    dt: f64,
    n: usize,
) -> Vec<Increments> {
    (0..n)
        .map(|k| {
            let a = t0 + k as f64 * dt;
            exact_increments(traj, a, a + dt, ell)
        })
        .collect()
}

/// Runs `cfg` on `traj` over `n` samples of `dt`, with `incs` (or, when `None`, the constant
/// increments of the first interval: for stationary trajectories), baro aiding from the true
/// height when `baro`, recording errors every `record_every` samples.
#[allow(clippy::too_many_arguments)]
pub fn run<T: Trajectory>(
    traj: &T,
    cfg: StrapdownConfig,
    dt: f64,
    n: usize,
    incs: Option<&[Increments]>,
    baro: bool,
    errs: SensorErrors,
    record_every: usize,
) -> Run {
    let ell = cfg.ellipsoid;
    let mut nav = Strapdown::new(cfg, &initial(traj, &ell, 0.0)).unwrap();
    let constant = exact_increments(traj, 0.0, dt, &ell);
    let mut samples = vec![error_of(traj, &ell, &nav)];
    let mut max_jump_ratio: f64 = 0.0;
    let mut prev_pos = nav.position_ecef();
    let mut prev_true = true_state(traj, 0.0, &ell).r_e;
    for k in 0..n {
        let inc = incs.map_or(constant, |v| v[k]);
        if baro {
            let h = true_state(traj, nav.time(), &ell).h;
            nav.aid_height(h).unwrap();
        }
        nav.step(
            inc.dtheta + errs.gyro_drift * dt,
            inc.dv + errs.accel_bias * dt,
            dt,
        )
        .unwrap();
        if (k + 1) % record_every == 0 || k + 1 == n {
            let pos = nav.position_ecef();
            let tr = true_state(traj, nav.time(), &ell).r_e;
            let tj = (tr - prev_true).norm();
            if tj > 0.0 {
                max_jump_ratio = max_jump_ratio.max((pos - prev_pos).norm() / tj);
            }
            prev_pos = pos;
            prev_true = tr;
            samples.push(error_of(traj, &ell, &nav));
        }
    }
    Run {
        samples,
        nav,
        max_jump_ratio,
    }
}
