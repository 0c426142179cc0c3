//! [`AidedFilter`]: the filter driven sample by sample in IMU order, with closed-loop feedback
//! applied by the stages a fixed lag later.
//!
//! # Delayed feedback
//!
//! A correction computed at IMU sample k is published for `apply_at_seq` = k + D
//! ([`FilterConfig::feedback_lag`]): the stages remove it from their solution of sample k + D
//! and compensate the increments after k + D with its sensor part (timing contract in
//! [`crate::correction`]). It is fixed in samples, so the result does not depend on the replay
//! speed. What is published is the error predicted at k + D, Φ(D Δt) δx̂ with F at k
//! ([`propagate_correction`]).
//!
//! Bookkeeping: the filter resets δx̂ to zero when it publishes, as if the correction were
//! applied at once; its estimate then describes the *virtual* solution: the solution it
//! receives with every correction still in flight removed. Each in-flight correction is kept
//! twice: as published, and as the filter keeps predicting it (propagated with the Φ of
//! every step, with the F of each step, like the error it removes). For every sample:
//!
//! 1. the block's mean rates are corrected by the in-flight sensor errors, the solution by the
//!    in-flight corrections not yet due, and the filter and the in-flight predictions are
//!    propagated with the same Φ;
//! 2. a correction due at this sample is now contained in the received solution: it leaves
//!    the list and only the part its prediction missed, predicted − published, is added to
//!    δx̂ (so it is never applied twice);
//! 3. measurements are predicted from the virtual solution (the received one with the
//!    remaining in-flight corrections removed, in order, by [`apply_correction`]);
//! 4. after an accepted update δx̂ is published (at most every
//!    [`FilterConfig::feedback_interval`] samples) and reset.
//!
//! With D = 0 a correction applies to the solution of the sample it was computed at: the
//! caller must remove it before the next sample (an in-process loop).
//!
//! # Use
//!
//! ```
//! use ins_aiding::{AidedFilter, FilterConfig, GnssPosition, GnssQuality, Measurement, NavPoint};
//! use nalgebra::{UnitQuaternion, Vector3};
//!
//! let mut filter = AidedFilter::new(FilterConfig::default())?; // D = 64
//! let nav = NavPoint {
//!     t: 0.0,
//!     imu_seq: 1000,
//!     dt: 0.01,
//!     lat: 0.9,
//!     lon: 0.2,
//!     h: 100.0,
//!     v_enu: Vector3::zeros(),
//!     q_bn: UnitQuaternion::identity(),
//!     f_b: Vector3::new(0.0, 0.0, 9.81),
//!     omega_b: Vector3::zeros(),
//! };
//! // A fix 2 m south of the solution: the solution's north error is about +2 m.
//! let (r_m, _) = ins_navmath::Ellipsoid::WGS84.radii(nav.lat);
//! let fix = GnssPosition {
//!     lat: nav.lat - 2.0 / (r_m + nav.h),
//!     lon: nav.lon,
//!     h: nav.h,
//!     sigma_enu: [1.0; 3],
//!     quality: GnssQuality::Fixed,
//! };
//! let feedback = filter.step(&nav, &[Measurement::GnssPosition(fix)])?.expect("a correction");
//! assert_eq!(feedback.apply_at_seq, 1064);
//! // P0 has σ = 5 m, R σ = 1 m: the filter takes 25/26 of the 2 m.
//! assert!((feedback.correction.dr_enu.y - 2.0 * 25.0 / 26.0).abs() < 1e-6);
//! assert_eq!(filter.in_flight().count(), 1);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # Decimation
//!
//! The filter propagates once per [`FilterConfig::decimation`] samples with the mean specific
//! force and rate over them, and at once at a sample with measurements or a due correction
//! (so that they are processed at their own sample). After a gap in `imu_seq` the interval is
//! taken from the times; corrections that came due inside the gap are settled at the next
//! sample as if due there (a second-order approximation).

use std::collections::VecDeque;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::config::{ConfigError, FilterConfig};
use crate::correction::{
    ImuCompensation, NavPoint, apply_correction, correct_imu, propagate_correction,
};
use crate::filter::{Counters, ErrorStateFilter, FilterState, UpdateOutcome};
use crate::measurement::{Measurement, ZeroRate};
use crate::state::{Correction, StateVector};

/// The serialized form of an [`AidedFilter`]: its configuration and state (a stage's
/// checkpoint), restored with [`AidedFilter::from_state`].
#[derive(Serialize, Deserialize)]
struct StoredFilter {
    config: FilterConfig,
    state: AidedFilterState,
}

impl Serialize for AidedFilter {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        StoredFilter {
            config: *self.filter().config(),
            state: self.state(),
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for AidedFilter {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let stored = StoredFilter::deserialize(d)?;
        AidedFilter::from_state(stored.config, stored.state).map_err(serde::de::Error::custom)
    }
}

/// A correction to publish.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Feedback {
    /// IMU sample whose solution the stages remove it from (module docs).
    pub apply_at_seq: u64,
    /// IMU sample it was computed at.
    pub computed_at_seq: u64,
    /// The error predicted at `apply_at_seq`.
    pub correction: Correction,
}

/// A published correction not yet contained in the received solution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InFlight {
    /// IMU sample it applies at.
    pub apply_at_seq: u64,
    /// The correction as the filter keeps predicting it (propagated every step).
    pub predicted: StateVector,
    /// The correction as published.
    pub published: StateVector,
}

/// The samples accumulated since the last propagation.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Block {
    /// Σ f^b [m/s²].
    pub f_sum: Vector3<f64>,
    /// Σ ω^b [rad/s].
    pub omega_sum: Vector3<f64>,
    /// Number of samples.
    pub samples: u32,
    /// Total interval \[s\].
    pub dt: f64,
}

/// The complete state of an [`AidedFilter`] (serde), for a bit-exact resume with
/// [`AidedFilter::from_state`] under the same configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AidedFilterState {
    /// The Kalman filter: δx̂, P, update counters.
    pub filter: FilterState,
    /// Corrections in flight, oldest first.
    pub in_flight: Vec<InFlight>,
    /// Samples since the last propagation.
    pub block: Block,
    /// Last sample processed (`imu_seq`, t).
    pub last: Option<(u64, f64)>,
    /// Sample of the last published correction.
    pub last_published_seq: Option<u64>,
    /// An accepted update not yet published (held back by the feedback interval).
    pub unpublished_update: bool,
    /// Sum of the published sensor corrections (what the compensation stage will hold).
    pub published_sensor: ImuCompensation,
    /// The virtual solution (received minus in flight) at the last propagation.
    pub solution: Option<NavPoint>,
    /// Samples processed.
    pub samples: u64,
    /// Corrections published.
    pub published: u64,
    /// The previous sample's `imu_seq` and compensated rate (for the rate at the sample's
    /// time, see [`AidedFilter::step`]).
    pub prev_rate: Option<(u64, Vector3<f64>)>,
}

/// Why [`AidedFilter::step`] refused a sample (the state is unchanged).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StepError {
    /// A field of the sample is not finite, `dt` ≤ 0, or the latitude is at a pole.
    #[error(
        "navigation sample imu_seq {imu_seq} (t = {t} s) has a non-finite field, dt ≤ 0 or |lat| ≥ 90°; skipped, check the navigation stage"
    )]
    InvalidSample {
        /// The sample.
        imu_seq: u64,
        /// Its time \[s\].
        t: f64,
    },
    /// The sample is not after the last one.
    #[error(
        "navigation sample imu_seq {imu_seq} (t = {t} s) is not after the last one ({last_seq}, t = {last_t} s); skipped"
    )]
    OutOfOrder {
        /// The sample.
        imu_seq: u64,
        /// Its time \[s\].
        t: f64,
        /// Last processed sample.
        last_seq: u64,
        /// Its time \[s\].
        last_t: f64,
    },
}

/// The aiding filter a stage runs (module docs).
#[derive(Debug, Clone)]
pub struct AidedFilter {
    filter: ErrorStateFilter,
    in_flight: VecDeque<InFlight>,
    s: AidedFilterState,
    /// Outcomes of the last step's measurements (output only, not state).
    outcomes: Vec<UpdateOutcome>,
}

/// Measurements per sample the outcome buffer holds without allocating.
const OUTCOMES_CAPACITY: usize = 16;

impl AidedFilter {
    /// A filter at its initial covariance; the first sample is the solution P refers to.
    pub fn new(config: FilterConfig) -> Result<Self, ConfigError> {
        let filter = ErrorStateFilter::new(config)?;
        let s = AidedFilterState {
            filter: filter.state().clone(),
            in_flight: Vec::new(),
            block: Block::default(),
            last: None,
            last_published_seq: None,
            unpublished_update: false,
            published_sensor: ImuCompensation::default(),
            solution: None,
            samples: 0,
            published: 0,
            prev_rate: None,
        };
        Self::from_state(config, s)
    }

    /// Resumes from a saved state with the same configuration.
    pub fn from_state(config: FilterConfig, mut s: AidedFilterState) -> Result<Self, ConfigError> {
        let filter = ErrorStateFilter::from_state(config, s.filter.clone())?;
        // At most one correction per sample is in flight for D samples.
        let mut in_flight = VecDeque::with_capacity(config.feedback_lag as usize + 1);
        in_flight.extend(s.in_flight.drain(..));
        Ok(AidedFilter {
            filter,
            in_flight,
            s,
            outcomes: Vec::with_capacity(OUTCOMES_CAPACITY),
        })
    }

    /// The complete state (allocates: for checkpoints, not per sample).
    pub fn state(&self) -> AidedFilterState {
        let mut s = self.s.clone();
        s.filter = self.filter.state().clone();
        s.in_flight = self.in_flight.iter().cloned().collect();
        s
    }

    /// The Kalman filter (covariance, σ's, counters).
    pub fn filter(&self) -> &ErrorStateFilter {
        &self.filter
    }

    /// The update counters per measurement kind.
    pub fn counters(&self) -> &Counters {
        self.filter.counters()
    }

    /// The outcomes of the measurements given to the last [`AidedFilter::step`], in order
    /// (also in [`AidedFilter::counters`]).
    pub fn outcomes(&self) -> &[UpdateOutcome] {
        &self.outcomes
    }

    /// Corrections in flight, oldest first.
    pub fn in_flight(&self) -> impl Iterator<Item = &InFlight> {
        self.in_flight.iter()
    }

    /// Samples processed and corrections published.
    pub fn totals(&self) -> (u64, u64) {
        (self.s.samples, self.s.published)
    }

    /// The filter's best solution at the last propagation: the received solution with the
    /// in-flight corrections and the unpublished estimate removed. Its errors have the
    /// covariance [`ErrorStateFilter::covariance`].
    pub fn solution(&self) -> Option<NavPoint> {
        let v = self.s.solution?;
        let x = Correction::from_vector(self.filter.error_state());
        Some(apply_correction(&v, &x, &self.filter.config().ellipsoid))
    }

    /// Adds the variances `q` to the diagonal of P now ([`ErrorStateFilter::add_variance`]):
    /// the reset of a filter that has lost its way.
    pub fn add_variance(&mut self, q: &StateVector) {
        self.filter.add_variance(q);
    }

    /// The filter's prediction of the received solution `nav` before it processes it: `nav`
    /// with the in-flight corrections not yet due at `nav.imu_seq` (as last predicted) and
    /// the current estimate removed. This is what a measurement at `nav` is compared with, up
    /// to the propagation of the in-flight corrections over the samples since the last one
    /// (read only: for scoring a solution before an update).
    pub fn prior_solution(&self, nav: &NavPoint) -> NavPoint {
        let v = self.virtual_solution(nav, nav.imu_seq);
        let x = Correction::from_vector(self.filter.error_state());
        apply_correction(&v, &x, &self.filter.config().ellipsoid)
    }

    /// The filter's best estimate of the total sensor errors relative to the compensation in
    /// force when it started: the published corrections, the parts of the in-flight ones their
    /// predictions changed, and the unpublished estimate.
    pub fn sensor_estimate(&self) -> ImuCompensation {
        let mut e = self.s.published_sensor;
        for c in &self.in_flight {
            e.accumulate(&Correction::from_vector(&(c.predicted - c.published)));
        }
        e.accumulate(&Correction::from_vector(self.filter.error_state()));
        e
    }

    /// Whether [`AidedFilter::step`] at the next sample `seq` would propagate even without
    /// measurements (its block is full, or a correction falls due), so that a caller can put
    /// its optional measurements (constraints) there at no extra cost.
    pub fn propagates_at(&self, seq: u64) -> bool {
        let next = self.s.last.is_some_and(|(l, _)| seq == l + 1);
        let full = self.s.block.samples + 1 >= self.filter.config().decimation;
        let due = self
            .in_flight
            .front()
            .is_some_and(|c| c.apply_at_seq <= seq);
        !next || full || due
    }

    /// Processes the solution of one IMU sample and the measurements valid at it; returns the
    /// correction to publish, if any (module docs).
    ///
    /// The sample's `omega_b` is the mean rate over its interval, centred dt/2 before the
    /// solution's time; the lever-arm velocity of a GNSS velocity fix needs the rate at that
    /// time, so it is extrapolated from the previous sample, ω_k + (ω_k − ω_{k−1})/2
    /// (error ω̈ dt²/8 instead of ω̇ dt/2: a 7 Hz vibration of 0.03° with a 1.6 m lever arm
    /// leaves 0.5 mm/s instead of 8 mm/s, which a 1 Hz fix samples at a constant phase).
    pub fn step(
        &mut self,
        nav: &NavPoint,
        measurements: &[Measurement],
    ) -> Result<Option<Feedback>, StepError> {
        let seq = nav.imu_seq;
        self.outcomes.clear();
        if !nav.is_valid() {
            return Err(StepError::InvalidSample {
                imu_seq: seq,
                t: nav.t,
            });
        }
        if let Some((last_seq, last_t)) = self.s.last {
            if seq <= last_seq || nav.t <= last_t {
                return Err(StepError::OutOfOrder {
                    imu_seq: seq,
                    t: nav.t,
                    last_seq,
                    last_t,
                });
            }
            let dt = if seq == last_seq + 1 {
                nav.dt
            } else {
                nav.t - last_t
            };
            let b = &mut self.s.block;
            b.f_sum += nav.f_b;
            b.omega_sum += nav.omega_b;
            b.samples += 1;
            b.dt += dt;
        }
        let first = self.s.last.is_none();
        self.s.last = Some((seq, nav.t));
        let rate_now = match self.s.prev_rate {
            Some((p, w)) if p + 1 == seq => nav.omega_b + 0.5 * (nav.omega_b - w),
            _ => nav.omega_b,
        };
        self.s.prev_rate = Some((seq, nav.omega_b));
        self.s.samples += 1;
        let due = self
            .in_flight
            .front()
            .is_some_and(|c| c.apply_at_seq <= seq);
        let full = self.s.block.samples >= self.filter.config().decimation;
        if !(first || due || full || !measurements.is_empty()) {
            return Ok(None);
        }
        Ok(self.flush(nav, &rate_now, measurements))
    }

    /// Propagation, settling of due corrections, updates and feedback at sample `nav`.
    fn flush(
        &mut self,
        nav: &NavPoint,
        rate_now: &Vector3<f64>,
        measurements: &[Measurement],
    ) -> Option<Feedback> {
        let seq = nav.imu_seq;
        let block = std::mem::take(&mut self.s.block);
        let (mut f_b, mut omega_b) = if block.samples > 0 {
            let n = f64::from(block.samples);
            (block.f_sum / n, block.omega_sum / n)
        } else {
            (nav.f_b, nav.omega_b)
        };
        let (mut f_now, mut w_now) = (nav.f_b, *rate_now);
        // Every in-flight correction applies to increments after its sample ≥ this one, so
        // none is in the block's compensation yet.
        for c in &self.in_flight {
            let c = Correction::from_vector(&c.predicted);
            (f_b, omega_b) = correct_imu(&f_b, &omega_b, &c);
            (f_now, w_now) = correct_imu(&f_now, &w_now, &c);
        }
        let received = NavPoint {
            f_b,
            omega_b,
            ..*nav
        };
        if block.samples > 0 {
            let at = self.virtual_solution(&received, seq);
            let phi = self.filter.propagate(&at.linearization(), block.dt);
            for c in self.in_flight.iter_mut() {
                c.predicted = phi.apply(&c.predicted);
            }
        }
        while let Some(c) = self.in_flight.front() {
            if c.apply_at_seq > seq {
                break;
            }
            // Contained in the received solution from now on: keep only what the prediction
            // missed.
            self.filter.add_to_state(&(c.predicted - c.published));
            self.in_flight.pop_front();
        }
        let virt = NavPoint {
            f_b: f_now,
            omega_b: w_now,
            ..self.virtual_solution(&received, seq)
        };
        for m in measurements {
            let m = self.virtual_measurement(m);
            let outcome = self.filter.update(&virt, &m);
            self.s.unpublished_update |= outcome.accepted();
            self.outcomes.push(outcome);
        }
        self.s.solution = Some(virt);
        let interval_ok = self
            .s
            .last_published_seq
            .is_none_or(|p| seq - p >= self.filter.config().feedback_interval);
        if !(self.s.unpublished_update && interval_ok) {
            return None;
        }
        let (feedback, computed) = self.publish(&virt);
        // The stored solution is the virtual one: the new correction is in flight now.
        let ell = self.filter.config().ellipsoid;
        self.s.solution = Some(apply_correction(&virt, &computed, &ell));
        Some(feedback)
    }

    /// A measurement as the virtual solution sees it: a ZARU rate with the in-flight sensor
    /// errors removed, like the solution's own rates.
    fn virtual_measurement(&self, m: &Measurement) -> Measurement {
        let Measurement::ZeroRate(z) = m else {
            return *m;
        };
        let w = self
            .in_flight
            .iter()
            .fold(Vector3::from(z.omega_b), |w, c| {
                correct_imu(
                    &Vector3::zeros(),
                    &w,
                    &Correction::from_vector(&c.predicted),
                )
                .1
            });
        Measurement::ZeroRate(ZeroRate {
            omega_b: w.into(),
            ..*z
        })
    }

    /// The received solution with the in-flight corrections not yet due at `seq` removed,
    /// oldest first (the navigation part; the IMU fields are taken as given).
    fn virtual_solution(&self, received: &NavPoint, seq: u64) -> NavPoint {
        let ell = self.filter.config().ellipsoid;
        self.in_flight
            .iter()
            .filter(|c| c.apply_at_seq > seq)
            .fold(*received, |v, c| {
                apply_correction(&v, &Correction::from_vector(&c.predicted), &ell)
            })
    }

    /// Publishes δx̂ (returns the feedback and the correction as computed at this sample).
    fn publish(&mut self, virt: &NavPoint) -> (Feedback, Correction) {
        let seq = virt.imu_seq;
        let lag = self.filter.config().feedback_lag;
        let c = self.filter.take_correction();
        let published = if lag == 0 {
            c
        } else {
            let tau = lag as f64 * virt.dt;
            let p = propagate_correction(&c, virt, tau, self.filter.model());
            self.in_flight.push_back(InFlight {
                apply_at_seq: seq + lag,
                predicted: c.to_vector(),
                published: p.to_vector(),
            });
            p
        };
        self.s.published_sensor.accumulate(&published);
        self.s.last_published_seq = Some(seq);
        self.s.unpublished_update = false;
        self.s.published += 1;
        let feedback = Feedback {
            apply_at_seq: seq + lag,
            computed_at_seq: seq,
            correction: published,
        };
        (feedback, c)
    }
}

#[cfg(test)]
mod tests;
