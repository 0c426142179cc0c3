//! The simulator: exact increments of a closed-form trajectory, corrupted by an
//! [`ImuErrors`] model, with the truth of every sample.
//!
//! Sample k (from 1) covers [(k−1)·dt, k·dt] after the start time; its exact increments come
//! from `ins_navmath::reference::exact_increments` (Gauss–Legendre quadrature, WGS-84 normal
//! gravity), split at the script's segment boundaries. A stationary trajectory has constant
//! body rate and specific force, so its increments are those times dt (the same exact values,
//! without the quadrature cost). The truth ([`TruthRecord`]) is the state at the end of the
//! interval plus the total biases applied to the sample.
//!
//! ```
//! use ins_driver::sensor::{Grade, ImuErrors};
//! use ins_driver::sim::{SimConfig, Simulator};
//! use ins_navmath::rotation::Euler;
//!
//! let config = SimConfig {
//!     rate_hz: 100.0,
//!     duration_s: 1.0,
//!     errors: ImuErrors::preset(Grade::Navigation, 7),
//!     seed: 7,
//! };
//! let site = (34f64.to_radians(), 108f64.to_radians(), 380.0);
//! let sim = Simulator::stationary(site, Euler::from_degrees(0.3, 0.8, 90.6), config).unwrap();
//! let samples: Vec<_> = sim.collect();
//! assert_eq!(samples.len(), 100);
//! let (imu, truth) = samples[99];
//! assert_eq!(imu.seq, truth.seq);
//! ```

use ins_navmath::earth::Ellipsoid;
use ins_navmath::reference::{Stationary, Trajectory, exact_increments, true_state};
use ins_navmath::rotation::Euler;

use crate::record::{ImuRecord, seconds_to_ns};
use crate::sensor::{ImuCorruptor, ImuErrors};
use crate::trajectory::{RateTable, Script};
use crate::truth::TruthRecord;

/// Lowest and highest supported sample rates \[Hz\].
pub const RATE_RANGE_HZ: (f64, f64) = (50.0, 2000.0);

/// Simulation options.
#[derive(Clone, Debug)]
pub struct SimConfig {
    /// Sample rate \[Hz\], 50–2000.
    pub rate_hz: f64,
    /// Length of the run \[s\]; the number of samples is round(duration · rate).
    pub duration_s: f64,
    /// Sensor errors ([`ImuErrors::ideal`] for exact increments).
    pub errors: ImuErrors,
    /// Seed of the noise (ChaCha8); the same seed gives the same samples.
    pub seed: u64,
}

/// A simulation that cannot start.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SimError {
    /// Rate outside 50–2000 Hz.
    #[error("sample rate {0} Hz is outside 50–2000 Hz")]
    Rate(f64),
    /// Duration not positive or too long.
    #[error("duration {0} s is not a positive number")]
    Duration(f64),
    /// Sensor error parameters unusable.
    #[error("sensor errors: {0}")]
    Errors(String),
    /// Trajectory inconsistent.
    #[error("trajectory: {0}")]
    Trajectory(String),
}

impl SimError {
    /// Process exit status for a simulator configuration error: 20.
    pub fn exit_code(&self) -> i32 {
        20
    }
}

enum Motion {
    /// Constant body rate, specific force and truth.
    Constant {
        rate: [f64; 3],
        force: [f64; 3],
        truth: TruthRecord,
    },
    General {
        trajectory: Box<dyn Trajectory + Send>,
        ellipsoid: Ellipsoid,
        boundaries: Vec<f64>,
    },
}

/// Yields `(ImuRecord, TruthRecord)` per sample (see the module docs).
pub struct Simulator {
    motion: Motion,
    corruptor: ImuCorruptor,
    dt: f64,
    samples: u64,
    k: u64,
}

impl Simulator {
    /// At rest at `site` = (latitude \[rad\], longitude \[rad\], height \[m\]) on WGS-84 with
    /// attitude `euler`.
    pub fn stationary(
        site: (f64, f64, f64),
        euler: Euler,
        config: SimConfig,
    ) -> Result<Self, SimError> {
        let (lat, lon, h) = site;
        if !(lat.is_finite()
            && lat.abs() <= std::f64::consts::FRAC_PI_2
            && lon.is_finite()
            && h.is_finite())
        {
            return Err(SimError::Trajectory(format!(
                "site ({lat}, {lon}, {h}) is not a valid position"
            )));
        }
        let ellipsoid = Ellipsoid::WGS84;
        let trajectory = Stationary {
            ellipsoid,
            lat,
            lon,
            h,
            euler,
        };
        let s = true_state(&trajectory, 0.0, &ellipsoid);
        let truth = TruthRecord {
            latitude: s.lat,
            longitude: s.lon,
            height: s.h,
            velocity: [0.0; 3],
            roll: s.euler.roll,
            pitch: s.euler.pitch,
            heading: s.euler.heading,
            ..TruthRecord::default()
        };
        let motion = Motion::Constant {
            rate: s.omega_ib_b.into(),
            force: s.f_b.into(),
            truth,
        };
        Self::build(motion, config)
    }

    /// Follow a segment [`Script`].
    pub fn scripted(script: Script, config: SimConfig) -> Result<Self, SimError> {
        script.validate().map_err(SimError::Trajectory)?;
        let ellipsoid = script.ellipsoid();
        let boundaries = script.boundaries();
        let motion = Motion::General {
            trajectory: Box::new(script),
            ellipsoid,
            boundaries,
        };
        Self::build(motion, config)
    }

    /// On a [`RateTable`] (WGS-84 coordinates).
    pub fn rate_table(table: RateTable, config: SimConfig) -> Result<Self, SimError> {
        let norm = table.axis.iter().map(|a| a * a).sum::<f64>().sqrt();
        let finite = [table.lat, table.lon, table.h, table.rate]
            .iter()
            .all(|x| x.is_finite());
        if !(finite
            && table.lat.abs() <= std::f64::consts::FRAC_PI_2
            && norm > 0.0
            && norm.is_finite())
        {
            return Err(SimError::Trajectory(
                "rate table: site, rate and a non-zero axis must be finite".into(),
            ));
        }
        Self::with_trajectory(Box::new(table), Ellipsoid::WGS84, Vec::new(), config)
    }

    /// Follow any closed-form trajectory (coordinates on `ellipsoid`); `boundaries` are
    /// times where its derivatives may jump (the quadrature is split there).
    pub fn with_trajectory(
        trajectory: Box<dyn Trajectory + Send>,
        ellipsoid: Ellipsoid,
        mut boundaries: Vec<f64>,
        config: SimConfig,
    ) -> Result<Self, SimError> {
        boundaries.sort_by(f64::total_cmp);
        let motion = Motion::General {
            trajectory,
            ellipsoid,
            boundaries,
        };
        Self::build(motion, config)
    }

    fn build(motion: Motion, config: SimConfig) -> Result<Self, SimError> {
        let (lo, hi) = RATE_RANGE_HZ;
        if !(config.rate_hz >= lo && config.rate_hz <= hi) {
            return Err(SimError::Rate(config.rate_hz));
        }
        let samples = (config.duration_s * config.rate_hz).round();
        if !(config.duration_s > 0.0 && (1.0..1e15).contains(&samples)) {
            return Err(SimError::Duration(config.duration_s));
        }
        config.errors.validate().map_err(SimError::Errors)?;
        Ok(Self {
            motion,
            corruptor: ImuCorruptor::new(config.errors, config.seed),
            dt: 1.0 / config.rate_hz,
            samples: samples as u64,
            k: 0,
        })
    }

    /// Sample interval \[s\].
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Total number of samples of the run.
    pub fn len(&self) -> u64 {
        self.samples
    }

    /// Whether the run has no samples (never true for a built simulator).
    pub fn is_empty(&self) -> bool {
        self.samples == 0
    }

    /// Samples still to come.
    pub fn remaining(&self) -> u64 {
        self.samples - self.k
    }

    /// The error parameters in use (to score calibration against).
    pub fn errors(&self) -> &ImuErrors {
        self.corruptor.errors()
    }

    /// The exact (error-free) increments of sample `k` (from 1) and its truth state.
    pub fn exact_sample(&self, k: u64) -> ([f64; 3], [f64; 3], TruthRecord) {
        let t1 = k as f64 * self.dt;
        let t0 = (k - 1) as f64 * self.dt;
        match &self.motion {
            Motion::Constant { rate, force, truth } => (
                rate.map(|x| x * self.dt),
                force.map(|x| x * self.dt),
                *truth,
            ),
            Motion::General {
                trajectory,
                ellipsoid,
                boundaries,
            } => {
                let (mut dtheta, mut dv) = ([0.0; 3], [0.0; 3]);
                let mut a = t0;
                let inner = boundaries.iter().copied().filter(|&b| b > t0 && b < t1);
                for b in inner.chain(std::iter::once(t1)) {
                    let inc = exact_increments(trajectory.as_ref(), a, b, ellipsoid);
                    for i in 0..3 {
                        dtheta[i] += inc.dtheta[i];
                        dv[i] += inc.dv[i];
                    }
                    a = b;
                }
                let s = true_state(trajectory.as_ref(), t1, ellipsoid);
                let truth = TruthRecord {
                    latitude: s.lat,
                    longitude: s.lon,
                    height: s.h,
                    velocity: s.v_enu.into(),
                    roll: s.euler.roll,
                    pitch: s.euler.pitch,
                    heading: s.euler.heading,
                    ..TruthRecord::default()
                };
                (dtheta, dv, truth)
            }
        }
    }

    /// The next sample and its truth, or `None` at the end of the run.
    pub fn next_sample(&mut self) -> Option<(ImuRecord, TruthRecord)> {
        if self.k >= self.samples {
            return None;
        }
        let k = self.k + 1;
        let (dtheta, dv, mut truth) = self.exact_sample(k);
        let m = self.corruptor.apply(self.dt, dtheta, dv);
        let (gyro_bias, accel_bias) = self.corruptor.current_bias();
        let seq = self.k;
        let t_ns = seconds_to_ns(k as f64 * self.dt);
        truth.seq = seq;
        truth.t_ns = t_ns;
        truth.gyro_bias = gyro_bias;
        truth.accel_bias = accel_bias;
        self.k = k;
        let record = ImuRecord {
            seq,
            t_ns,
            dt: self.dt,
            dtheta: m.dtheta,
            dv: m.dv,
            status: m.status,
        };
        Some((record, truth))
    }
}

impl Iterator for Simulator {
    type Item = (ImuRecord, TruthRecord);

    fn next(&mut self) -> Option<Self::Item> {
        self.next_sample()
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = usize::try_from(self.remaining()).unwrap_or(usize::MAX);
        (n, Some(n))
    }
}
