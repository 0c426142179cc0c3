//! The aiding stage: the [`AidedFilter`] and the measurements it is given at each sample.
//!
//! **GNSS timing.** A fix is valid at its own GPS time t_f, which the IMU's clock calls
//! t_f + δ̂ (δ̂ tracked by [`ClockOffset`], [`crate::drive::clock`]). It is applied at the first
//! sample k with t_k ≥ t_f + δ̂ (fixes wait in a queue until then), moved to that sample's
//! time (below, t_k − t_f stands for t_k − t_f − δ̂): the position by the fix's own
//! velocity, r_f + v_f (t_k − t_f) (a fix without a velocity: by the solution's); with
//! t_k − t_f < 11 ms, v_f's σ (6 cm/s) adds 0.7 mm, far below the fix's 1 cm, where not moving
//! it would cost v·Δt, up to 17 cm at 16 m/s. The velocity is valid τ =
//! [`DriveConfig::gnss_velocity_delay_s`] before t_f and is moved to t_k by the
//! mechanization's own velocity change over the last t_k − t_f + τ (the sum of the navigation
//! half's Δv^n of those samples, which carries no correction jumps). The drive's `.pos`
//! velocities are the backward differences of the positions (valid half an epoch, 0.125 s,
//! before the fix: braking at 1.3 m/s² they lag by 0.16 m/s, three times their σ), so
//! τ = 0.125 s there.
//!
//! **ZUPT/ZARU** while the detector (on the compensated samples) holds, the solution is slower
//! than [`ZuptConfig::max_speed`] and, if a fix came in the last second, it is slower than
//! [`ZuptConfig::rest_speed`]: one of each every
//! [`ZuptConfig::every`] samples, the ZARU on the mean rate since the last one (disjoint
//! windows, so their noises are independent). Both constraints, once their interval has
//! passed, wait up to half an interval more for a sample the filter propagates at anyway (its
//! decimation, a fix, a due correction), so that they cost no propagation of their own.
//!
//! **Reset.** A filter that has become too sure of a wrong solution rejects every fix and
//! never recovers (its position σ grows only through the velocity, which the accepted GNSS
//! velocities keep small). After [`DriveConfig::gnss_reset_after`] consecutive rejected
//! positions, P_rr grows by 2ν² per axis and P_vv by 2(|ν|/T)² (ν the last innovation, T the
//! time since the last accepted one), so the next fix is taken; counted in
//! [`AidingStage::resets`].
//!
//! **NHC** while not stationary and faster than [`NhcConfig::min_speed`], every
//! [`NhcConfig::every`] samples, at the point [`crate::FilterConfig::nhc_lever_arm_b`].

use nalgebra::{Matrix3, Vector3};

use crate::aided::{AidedFilter, AidedFilterState, Block, Feedback, StepError};
use crate::config::{ConfigError, FilterConfig};
use crate::correction::NavPoint;
use crate::drive::align::AlignedStart;
use crate::drive::clock::ClockOffset;
use crate::drive::{DriveConfig, GnssEpoch, NhcConfig, ZuptConfig, enu_offset};
use crate::filter::{Counters, FilterState, UpdateOutcome};
use crate::measurement::{GnssPosition, GnssVelocity, Measurement, ZeroRate};
use crate::state::{ACCEL_BIAS, ACCEL_SCALE, ATT, Covariance, GYRO_BIAS, GYRO_SCALE, POS, VEL};
use crate::stationary::StationaryDetector;

/// A fix this recent \[ns\] says whether the vehicle moves.
const FIX_RECENT_NS: i64 = 1_000_000_000;

/// The mechanization's velocity increments of the last samples (for moving a GNSS velocity).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct DvRing {
    dv: Vec<Vector3<f64>>,
    head: usize,
    len: usize,
}

impl DvRing {
    fn new(n: usize) -> Self {
        DvRing {
            dv: vec![Vector3::zeros(); n.max(1)],
            head: 0,
            len: 0,
        }
    }

    fn push(&mut self, dv: Vector3<f64>) {
        self.dv[self.head] = dv;
        self.head = (self.head + 1) % self.dv.len();
        self.len = (self.len + 1).min(self.dv.len());
    }

    /// The sum of the newest `n` increments (at most those held).
    fn newest(&self, n: usize) -> Vector3<f64> {
        let cap = self.dv.len();
        (0..n.min(self.len))
            .map(|i| self.dv[(self.head + cap - 1 - i) % cap])
            .sum()
    }
}

/// What the aiding stage receives for sample k besides the fixes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavSample {
    /// The solution of sample k with the compensated rates of k.
    pub nav: NavPoint,
    /// Time of sample k, GPS \[ns\].
    pub t_ns: i64,
    /// The mechanization's velocity change over sample k, Δv^n (the navigation half's
    /// `prev_dv_n`), ENU [m/s].
    pub dv_enu: Vector3<f64>,
}

/// The aiding stage (module docs).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct AidingStage {
    filter: AidedFilter,
    zupt: ZuptConfig,
    nhc: NhcConfig,
    gnss_velocity: bool,
    velocity_delay: f64,
    dv: DvRing,
    detector: StationaryDetector,
    zaru: (Vector3<f64>, u32),
    since_zupt: u32,
    since_nhc: u32,
    last_fix: Option<(i64, f64)>,
    stationary: bool,
    measurements: Vec<Measurement>,
    clock: ClockOffset,
    pending: std::collections::VecDeque<(GnssEpoch, bool)>,
    matched: Vec<MatchedFix>,
    reset_after: u32,
    rejected_streak: u32,
    last_accepted_ns: Option<i64>,
    resets: u64,
}

/// A fix matched to a sample.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MatchedFix {
    /// The fix.
    pub fix: GnssEpoch,
    /// Whether it was used (not withheld).
    pub used: bool,
    /// The sample's time minus the fix's time of validity on the IMU's clock,
    /// t_k − (t_f + δ̂) ≥ 0 \[s\].
    pub dt: f64,
}

/// The filter's state at a start: δx̂ = 0 and P0 from the alignment's σ's (module docs of
/// [`crate::drive::align`]), with the correlation the leveling leaves between the tilt and the
/// horizontal accelerometer bias: at rest the filter's f^n × φ + C b_a vanishes, so
/// φ = S C_b^n b_a with S = [[0, −1, 0], [1, 0, 0], [0, 0, 0]]/g (C_b^n of the rest attitude).
pub fn initial_filter_state(start: &AlignedStart, cfg: &FilterConfig) -> AidedFilterState {
    let s = &start.sigma;
    let q = &cfg.quality;
    let n = &cfg.noise;
    let mut p = Covariance::zeros();
    for i in 0..3 {
        let pos = (s.position_enu[i] * q.fixed).max(q.position_floor);
        let vel = (s.velocity_enu[i] * q.fixed).max(q.velocity_floor);
        p[(POS + i, POS + i)] = pos * pos;
        p[(VEL + i, VEL + i)] = vel * vel;
        p[(GYRO_BIAS + i, GYRO_BIAS + i)] = s.gyro_bias.powi(2);
        if cfg.scale_factors {
            p[(GYRO_SCALE + i, GYRO_SCALE + i)] = n.gyro_scale_initial.powi(2);
            p[(ACCEL_SCALE + i, ACCEL_SCALE + i)] = n.accel_scale_initial.powi(2);
        }
    }
    p[(ATT, ATT)] = s.tilt.powi(2);
    p[(ATT + 1, ATT + 1)] = s.tilt.powi(2);
    p[(ATT + 2, ATT + 2)] = s.heading.powi(2);
    // The accelerometer bias: horizontal σ from the grade, along the measured vertical the
    // alignment's.
    let u = Vector3::from(start.leveling.f_mean).normalize();
    let uu = u * u.transpose();
    let p_ba = (Matrix3::identity() - uu) * n.accel_bias_initial.powi(2)
        + uu * s.accel_bias_vertical.powi(2);
    let rest = ins_navmath::Euler::new(
        start.leveling.roll,
        start.leveling.pitch,
        start.leveling.heading,
    )
    .to_dcm();
    let g = Vector3::from(start.leveling.f_mean).norm();
    let sm = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0) / g;
    let m = sm * rest;
    let p_phi_ba = m * p_ba;
    let p_phi = p.fixed_view::<3, 3>(ATT, ATT) + m * p_ba * m.transpose();
    p.fixed_view_mut::<3, 3>(ATT, ATT).copy_from(&p_phi);
    p.fixed_view_mut::<3, 3>(ACCEL_BIAS, ACCEL_BIAS)
        .copy_from(&p_ba);
    p.fixed_view_mut::<3, 3>(ATT, ACCEL_BIAS)
        .copy_from(&p_phi_ba);
    p.fixed_view_mut::<3, 3>(ACCEL_BIAS, ATT)
        .copy_from(&p_phi_ba.transpose());
    AidedFilterState {
        filter: FilterState {
            x: crate::StateVector::zeros(),
            p,
            counters: Counters::default(),
        },
        in_flight: Vec::new(),
        block: Block::default(),
        last: None,
        last_published_seq: None,
        unpublished_update: false,
        published_sensor: Default::default(),
        solution: None,
        samples: 0,
        published: 0,
        prev_rate: None,
    }
}

impl AidingStage {
    /// The stage at a start.
    pub fn new(config: &DriveConfig, start: &AlignedStart) -> Result<Self, ConfigError> {
        let state = initial_filter_state(start, &config.filter);
        Ok(AidingStage {
            filter: AidedFilter::from_state(config.filter, state)?,
            zupt: config.zupt,
            nhc: config.nhc,
            gnss_velocity: config.gnss_velocity,
            velocity_delay: config.gnss_velocity_delay_s,
            // Up to 1 s of delay and the sample interval, at the nominal interval.
            dv: DvRing::new((1.1 / config.imu_dt).ceil() as usize + 2),
            detector: StationaryDetector::new(config.zupt.detector),
            zaru: (Vector3::zeros(), 0),
            since_zupt: 0,
            since_nhc: 0,
            last_fix: None,
            stationary: false,
            measurements: Vec::with_capacity(8),
            clock: ClockOffset::new(config.clock, config.imu_dt, config.gnss_velocity_delay_s),
            pending: std::collections::VecDeque::with_capacity(16),
            matched: Vec::with_capacity(4),
            reset_after: config.gnss_reset_after,
            rejected_streak: 0,
            last_accepted_ns: None,
            resets: 0,
        })
    }

    /// The filter.
    pub fn filter(&self) -> &AidedFilter {
        &self.filter
    }

    /// Resets so far (module docs).
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// Whether the last sample counted as stationary (ZUPT/ZARU).
    pub fn is_stationary(&self) -> bool {
        self.stationary
    }

    /// The clock offset tracker.
    pub fn clock(&self) -> &ClockOffset {
        &self.clock
    }

    /// Receives a fix; `used` false: withheld (matched for scoring only, never a
    /// measurement, and not seen by the clock tracker).
    pub fn push_fix(&mut self, f: &GnssEpoch, used: bool) {
        if used && let Some(v) = f.velocity {
            self.clock.push_velocity(f.t_ns, v.v_enu);
        }
        self.pending.push_back((*f, used));
    }

    /// Whether a received fix falls due at a sample at `t_ns` (before [`AidingStage::step`]).
    pub fn fix_due(&self, t_ns: i64) -> bool {
        let d = (self.clock.offset() * 1e9).round() as i64;
        self.pending
            .front()
            .is_some_and(|(f, _)| f.t_ns + d <= t_ns)
    }

    /// The fixes matched at the last sample.
    pub fn matched(&self) -> &[MatchedFix] {
        &self.matched
    }

    /// Processes sample k with the fixes due at it (module docs); returns the correction to
    /// publish.
    pub fn step(&mut self, s: &NavSample) -> Result<Option<Feedback>, StepError> {
        self.measurements.clear();
        self.matched.clear();
        self.dv.push(s.dv_enu);
        self.clock
            .push_imu(s.t_ns, s.nav.dt, (s.nav.q_bn * s.nav.omega_b).z);
        let ell = self.filter.filter().config().ellipsoid;
        let d = (self.clock.offset() * 1e9).round() as i64;
        while let Some(&(f, used)) = self.pending.front() {
            if f.t_ns + d > s.t_ns {
                break;
            }
            self.pending.pop_front();
            let dt = (s.t_ns - f.t_ns - d) as f64 * 1e-9;
            self.matched.push(MatchedFix { fix: f, used, dt });
            if !used {
                continue;
            }
            let v_fix = f.velocity.map(|v| Vector3::from(v.v_enu));
            let dr = v_fix.unwrap_or(s.nav.v_enu) * dt;
            let (lat, lon, h) = enu_offset(&ell, f.lat, f.lon, f.h, &dr);
            self.measurements
                .push(Measurement::GnssPosition(GnssPosition {
                    lat,
                    lon,
                    h,
                    sigma_enu: f.sigma_enu,
                    quality: f.quality,
                }));
            if let (Some(v), true) = (f.velocity, self.gnss_velocity) {
                let n = ((dt + self.velocity_delay) / s.nav.dt).round() as usize;
                let v_now = Vector3::from(v.v_enu) + self.dv.newest(n);
                self.measurements
                    .push(Measurement::GnssVelocity(GnssVelocity {
                        v_enu: v_now.into(),
                        sigma_enu: v.sigma_enu,
                        quality: f.quality,
                    }));
            }
            if let Some(speed) = f.speed() {
                self.last_fix = Some((f.t_ns, speed));
            }
        }
        self.constraints(s);
        let feedback = self.filter.step(&s.nav, &self.measurements)?;
        self.watch_gate(s);
        Ok(feedback)
    }

    /// Counts the rejected GNSS positions of this sample; resets after a streak (module docs).
    fn watch_gate(&mut self, s: &NavSample) {
        let outcomes = self.filter.outcomes();
        let mut rejected = None;
        for (m, o) in self.measurements.iter().zip(outcomes) {
            let Measurement::GnssPosition(fix) = m else {
                continue;
            };
            match o {
                UpdateOutcome::Accepted { .. } => {
                    self.rejected_streak = 0;
                    self.last_accepted_ns = Some(s.t_ns);
                }
                UpdateOutcome::Rejected { .. } => {
                    self.rejected_streak += 1;
                    rejected = Some(*fix);
                }
                UpdateOutcome::Invalid => {}
            }
        }
        let Some(fix) = rejected else {
            return;
        };
        if self.reset_after == 0 || self.rejected_streak < self.reset_after {
            return;
        }
        let cfg = *self.filter.filter().config();
        let prior = self.filter.prior_solution(&s.nav);
        let nu = crate::measurement::gnss_position(&prior, &fix, &cfg).z;
        let t = self
            .last_accepted_ns
            .map_or(1.0, |t| ((s.t_ns - t) as f64 * 1e-9).max(0.25));
        let mut q = crate::StateVector::zeros();
        for i in 0..3 {
            q[POS + i] = 2.0 * nu[i] * nu[i];
            q[VEL + i] = 2.0 * (nu.norm() / t).powi(2);
        }
        self.filter.add_variance(&q);
        self.rejected_streak = 0;
        self.resets += 1;
    }

    /// ZUPT/ZARU and NHC (module docs).
    fn constraints(&mut self, s: &NavSample) {
        let still = self.detector.push(&s.nav.f_b, &s.nav.omega_b);
        let gnss_quiet = match self.last_fix {
            Some((t, speed)) if self.zupt.rest_speed > 0.0 && s.t_ns - t <= FIX_RECENT_NS => {
                speed < self.zupt.rest_speed
            }
            _ => true,
        };
        let slow = s.nav.v_enu.xy().norm() < self.zupt.max_speed;
        self.stationary = self.zupt.enabled && still && gnss_quiet && slow;
        // At the filter's own propagations when it can: a measurement elsewhere costs one.
        let cheap = !self.measurements.is_empty() || self.filter.propagates_at(s.nav.imu_seq);
        let due = |since: u32, every: u32| (since >= every && cheap) || 2 * since >= 3 * every;
        if self.stationary {
            self.zaru.0 += s.nav.omega_b;
            self.zaru.1 += 1;
            self.since_zupt += 1;
            if due(self.since_zupt, self.zupt.every) {
                let n = f64::from(self.zaru.1);
                self.measurements.push(Measurement::ZeroVelocity);
                self.measurements.push(Measurement::ZeroRate(ZeroRate {
                    omega_b: (self.zaru.0 / n).into(),
                    interval: n * s.nav.dt,
                }));
                self.zaru = (Vector3::zeros(), 0);
                self.since_zupt = 0;
            }
        } else {
            self.zaru = (Vector3::zeros(), 0);
            self.since_zupt = 0;
        }
        let moving = !self.stationary && s.nav.v_enu.xy().norm() > self.nhc.min_speed;
        if self.nhc.enabled && moving {
            self.since_nhc += 1;
            if due(self.since_nhc, self.nhc.every) {
                self.measurements.push(Measurement::NonHolonomic);
                self.since_nhc = 0;
            }
        } else {
            self.since_nhc = 0;
        }
    }
}
