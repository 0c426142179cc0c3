//! The three stages the corrections go back to, each with the state its process keeps: the
//! IMU compensation, the attitude half with its lagged frame-rate feedback, the navigation
//! half. Each holds the [`Feedback`]s it has received and applies its part at
//! `apply_at_seq` (timing contract in [`crate::correction`]):
//!
//! - [`CompensationStage`]: the sensor part (b_g, b_a, s_g, s_a) folded into its
//!   [`ImuCompensation`] for the samples *after* `apply_at_seq`;
//! - [`AttitudeStage`]: φ removed from q_b^n right after its step of sample `apply_at_seq`;
//! - [`NavigationStage`]: δr, δv removed right after its step of sample `apply_at_seq`.
//!
//! The drive runs the local-level mechanization: the attitude half would otherwise need the
//! wander angle of sample `apply_at_seq` ([`crate::apply_to_attitude_state`]), which only the
//! navigation half has, one sample later than the attitude half needs it.

use std::collections::VecDeque;

use ins_navmath::{
    AttitudeUpdate, FrameRatePredictor, InitialState, NavigationState, NavigationUpdate,
    StrapdownConfig,
};
use nalgebra::{UnitQuaternion, Vector3};

use crate::aided::Feedback;
use crate::correction::{ImuCompensation, apply_to_attitude_state, apply_to_navigation_state};
use crate::drive::{DriveError, VerticalChannel};
use crate::state::Correction;

/// Takes the next correction due at `seq` (or before: left over after a gap) off the front.
fn pop_due(queue: &mut VecDeque<Feedback>, seq: u64) -> Option<Correction> {
    if queue.front().is_some_and(|f| f.apply_at_seq <= seq) {
        queue.pop_front().map(|f| f.correction)
    } else {
        None
    }
}

/// The IMU compensation stage: raw increments in, compensated increments out.
#[derive(Debug, Clone)]
pub struct CompensationStage {
    comp: ImuCompensation,
    queue: VecDeque<Feedback>,
}

impl CompensationStage {
    /// A stage starting with the compensation of the alignment.
    pub fn new(comp: ImuCompensation) -> Self {
        CompensationStage {
            comp,
            queue: VecDeque::with_capacity(128),
        }
    }

    /// Receives a correction.
    pub fn on_feedback(&mut self, f: &Feedback) {
        self.queue.push_back(*f);
    }

    /// The compensated Δθ, Δv of sample `seq`: every correction due before it is in.
    pub fn compensate(
        &mut self,
        seq: u64,
        dtheta: &Vector3<f64>,
        dv: &Vector3<f64>,
        dt: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        while self.queue.front().is_some_and(|f| f.apply_at_seq < seq) {
            let f = self.queue.pop_front().expect("non-empty");
            self.comp.accumulate(&f.correction);
        }
        self.comp.compensate(dtheta, dv, dt)
    }

    /// The compensation in force.
    pub fn compensation(&self) -> &ImuCompensation {
        &self.comp
    }
}

/// The attitude stage: q_b^n with the frame rate of the navigation state L samples back,
/// predicted forward with its own Δv_sf^n (as `ins-attitude` does, README "Frame-rate
/// feedback").
#[derive(Debug, Clone)]
pub struct AttitudeStage {
    att: AttitudeUpdate,
    predictor: FrameRatePredictor,
    lag: u64,
    start_seq: u64,
    initial_nav: NavigationUpdate,
    /// Navigation states by sample, oldest first: the latest ≤ k − L and newer.
    nav: VecDeque<(u64, NavigationUpdate)>,
    queue: VecDeque<Feedback>,
}

impl AttitudeStage {
    /// Starts at sample `start_seq` (the first one it processes) from `init` (time: the start
    /// of that sample's interval) with a feedback lag of `lag` ≥ 1 samples.
    pub fn new(
        config: StrapdownConfig,
        init: &InitialState,
        start_seq: u64,
        lag: usize,
    ) -> Result<Self, ins_navmath::InitError> {
        let lag = lag.max(1);
        let nav = NavigationUpdate::new(config, init)?;
        let q = NavigationUpdate::initial_attitude(&config, init);
        Ok(AttitudeStage {
            att: AttitudeUpdate::new(config.coning, init.t, &q),
            predictor: FrameRatePredictor::new(lag),
            lag: lag as u64,
            start_seq,
            initial_nav: nav,
            nav: VecDeque::with_capacity(lag + 2),
            queue: VecDeque::with_capacity(128),
        })
    }

    /// Receives a correction.
    pub fn on_feedback(&mut self, f: &Feedback) {
        self.queue.push_back(*f);
    }

    /// Receives the navigation state after sample `seq` (its `NavSolution`).
    pub fn on_navigation(&mut self, seq: u64, state: &NavigationState) {
        let config = *self.initial_nav.config();
        if self.nav.back().is_some_and(|(s, _)| *s == seq) {
            // The same sample again, corrected (a zero-lag feedback): the newer wins.
            self.nav.pop_back();
        }
        self.nav
            .push_back((seq, NavigationUpdate::from_state(config, *state)));
    }

    /// ω_in^n for sample `k` of interval `dt` (as `AttitudeStage::frame_rate` of
    /// `ins-attitude`, without gaps).
    fn frame_rate(&mut self, k: u64, dt: f64) -> Vector3<f64> {
        let (src, since) = if k < self.start_seq + self.lag {
            (&self.initial_nav, (k - self.start_seq) as usize)
        } else {
            let target = k - self.lag;
            while self.nav.len() >= 2 && self.nav[1].0 <= target {
                self.nav.pop_front();
            }
            match self.nav.front() {
                Some((j, nav)) if *j <= target => (nav, (k - 1).saturating_sub(*j) as usize),
                // Not reached in sample order (the state of k − L is always there).
                _ => (&self.initial_nav, (k - self.start_seq) as usize),
            }
        };
        self.predictor.predict(src, since, dt)
    }

    /// The attitude update of sample `k`; returns Δv_sf^n. A correction due at `k` is
    /// removed from q_b^n afterwards.
    pub fn step(
        &mut self,
        k: u64,
        dtheta: Vector3<f64>,
        dv: Vector3<f64>,
        dt: f64,
    ) -> Result<Vector3<f64>, DriveError> {
        let omega = self.frame_rate(k, dt);
        let dv_sf_n = self
            .att
            .step(dtheta, dv, dt, omega)
            .map_err(|source| DriveError::Mechanization { seq: k, source })?;
        self.predictor.push(dv_sf_n);
        while let Some(c) = pop_due(&mut self.queue, k) {
            self.apply(&c);
        }
        Ok(dv_sf_n)
    }

    /// Removes φ of `c` now (local level: no wander angle).
    pub fn apply(&mut self, c: &Correction) {
        let mut st = *self.att.state();
        apply_to_attitude_state(&mut st, c, 0.0, 0.0);
        self.att = AttitudeUpdate::from_state(self.att.coning(), st);
    }

    /// The attitude q_b^n (ENU, local level).
    pub fn q_bn(&self) -> UnitQuaternion<f64> {
        self.att.q_bn()
    }
}

/// The navigation stage: velocity, position and the vertical channel.
#[derive(Debug, Clone)]
pub struct NavigationStage {
    nav: NavigationUpdate,
    vertical: VerticalChannel,
    queue: VecDeque<Feedback>,
}

impl NavigationStage {
    /// Starts from `init`.
    pub fn new(
        config: StrapdownConfig,
        init: &InitialState,
        vertical: VerticalChannel,
    ) -> Result<Self, ins_navmath::InitError> {
        Ok(NavigationStage {
            nav: NavigationUpdate::new(config, init)?,
            vertical,
            queue: VecDeque::with_capacity(128),
        })
    }

    /// Receives a correction.
    pub fn on_feedback(&mut self, f: &Feedback) {
        self.queue.push_back(*f);
    }

    /// The navigation step of sample `k` with Δv_sf^n; a correction due at `k` is removed
    /// afterwards. The free vertical channel is given its own height as the aiding, so its
    /// damping loop sees no difference: pure inertial height, damped by the filter through
    /// the GNSS height.
    pub fn step(&mut self, k: u64, dv_sf_n: Vector3<f64>, dt: f64) -> Result<(), DriveError> {
        if self.vertical == VerticalChannel::Free {
            let h = self.nav.h();
            if self.nav.aid_height(h).is_err() {
                return Err(DriveError::Height { seq: k, h });
            }
        }
        self.nav
            .step(dv_sf_n, dt)
            .map_err(|source| DriveError::Mechanization { seq: k, source })?;
        while let Some(c) = pop_due(&mut self.queue, k) {
            self.apply(&c);
        }
        Ok(())
    }

    /// Removes δr, δv of `c` now.
    pub fn apply(&mut self, c: &Correction) {
        let mut st = *self.nav.state();
        apply_to_navigation_state(self.nav.config(), &mut st, c);
        self.nav = NavigationUpdate::from_state(*self.nav.config(), st);
    }

    /// The navigation half.
    pub fn navigation(&self) -> &NavigationUpdate {
        &self.nav
    }
}
