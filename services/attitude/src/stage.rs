//! The attitude stage's logic, without IPC: the process feeds it what its inputs deliver and
//! publishes what [`AttitudeStage::process`] hands back.
//!
//! - It ring-buffers corrected IMU samples until the Navigate command (`Mode::Navigate` with
//!   `CMD_HAS_INITIAL_STATE`, `header.imu_seq` = first sample s) and starts exactly at s from
//!   the command's attitude, position and velocity (initial wander angle 0).
//! - Frame-rate feedback (README): sample k uses the navigation state of the latest
//!   `NavSolution` with `imu_seq ≤ k − L`, waiting while the newest one is older, and the
//!   initial state for the first L samples. The fixed lag keeps the result deterministic; it is
//!   compensated with the stage's own Δv_sf^n since that state
//!   ([`ins_navmath::FrameRatePredictor`]), which the lagged-feedback test of `ins-navmath`
//!   shows is needed for the road vehicle to stay within 1 m.
//! - Checkpoints: [`AttitudeStage::process`] stops right after a sample flagged `HEADER_CUT`
//!   (which it passes on in its output) with [`Progress::Cut`]; the process then publishes
//!   [`AttitudeStage::checkpoint`], the whole state: the attitude half, the frame-rate
//!   predictor, the feedback entries still needed (the latest one ≤ k + 1 − L and all newer
//!   ones), the initial navigation state, the start. A successor resumes exactly there with
//!   [`AttitudeStage::from_checkpoint`] and the samples after k.
//! - Aided (`AttitudeOptions::aiding_lag`): sample k waits until the aiding stage's
//!   corrections are known up to k ([`ins_stagekit::aiding::CorrectionQueue`]); the increments
//!   are compensated with the accumulated sensor estimates, and a correction due at k turns the
//!   attitude by its φ after the step, before the sample is published (the local-level
//!   mechanization only: the filter's frame).
//! - A fresh successor (no checkpoint) starts again at s and recomputes exactly; only if the
//!   samples from s are gone (the first one is later) does the process, after a bound, start
//!   from the command's state at the first available sample
//!   ([`AttitudeStage::start_at_first_sample`]).

use std::collections::VecDeque;

use ins_aiding::ImuCompensation;
use ins_messages::{
    AttitudeSample, CorrectedImu, HEADER_CUT, HEADER_END_OF_STREAM, HEADER_GAP_BRIDGED,
    HEADER_STREAM_ERROR, Header, IMU_GAP_BEFORE, IMU_INVALID, Mode, ModeCommand, NavSolution,
};
use ins_navmath::{
    AttitudeState, AttitudeUpdate, FrameRatePredictor, NavigationState, NavigationUpdate,
    StrapdownConfig,
};
pub use ins_stagekit::StageError;
use ins_stagekit::aiding::CorrectionQueue;
use ins_stagekit::{NavigateStart as Start, is_cut};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Version of the state format of [`AttitudeCheckpoint`].
pub const CHECKPOINT_FORMAT: u32 = 1;

/// The largest feedback lag: the checkpoint holds up to L feedback entries and L increments,
/// and must fit into `ins_messages::CHECKPOINT_BYTES` (about 11 KiB at this lag).
pub const MAX_FEEDBACK_LAG: usize = 64;

/// Options of the stage logic.
#[derive(Debug, Clone, Copy)]
pub struct AttitudeOptions {
    /// Mechanization frame and coning order (the rest is used for the frame rate).
    pub config: StrapdownConfig,
    /// Frame-rate feedback lag L [samples], 1 ..= [`MAX_FEEDBACK_LAG`].
    pub feedback_lag: usize,
    /// Corrected samples kept before the Navigate command (a window over the newest).
    pub buffer_capacity: usize,
    /// Corrected samples kept once the Navigate command is known (while waiting for
    /// feedback). Samples buffered but not processed are not part of a checkpoint: they must
    /// still be in upstream's resend history (4096 samples) when a successor resumes, so this
    /// stays well below it.
    pub running_capacity: usize,
    /// Aided by the aiding stage of this lag D [samples] (`None`: free inertial).
    pub aiding_lag: Option<u64>,
}

impl Default for AttitudeOptions {
    fn default() -> Self {
        AttitudeOptions {
            config: StrapdownConfig {
                coning: ins_navmath::ConingOrder::ThreeSample,
                ..StrapdownConfig::default()
            },
            feedback_lag: MAX_FEEDBACK_LAG,
            buffer_capacity: 16384,
            running_capacity: 1024,
            aiding_lag: None,
        }
    }
}

/// What the stage waits for after [`AttitudeStage::process`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Progress {
    /// Nothing to do until more input (or the Navigate command) arrives.
    Waiting,
    /// Sample `imu_seq` waits for the navigation solution of sample `needs` (or later).
    NeedFeedback {
        /// The held sample.
        imu_seq: u64,
        /// The solution it needs.
        needs: u64,
    },
    /// Sample `imu_seq` waits until the aiding stage's corrections are known up to it.
    NeedCorrection {
        /// The held sample.
        imu_seq: u64,
    },
    /// The first sample is later than the commanded start: the samples from the start are no
    /// longer available (a restarted stage without a checkpoint). The process gives up after
    /// a bound with [`AttitudeStage::start_at_first_sample`].
    NeedStart {
        /// The first sample available.
        imu_seq: u64,
    },
    /// The cut sample with this header (of the corrected IMU input) was just handled (and its
    /// output handed out): publish [`AttitudeStage::checkpoint`] now, then call `process`
    /// again.
    Cut {
        /// The header of the input sample.
        input: Header,
    },
    /// The end of the IMU stream was handled; the end-of-stream sample was handed out.
    Finished,
}

/// The whole state of an [`AttitudeStage`] after a sample, for its checkpoint (bincode, f64
/// bit-exact). Buffered, not yet processed IMU samples are not part of it: they come again
/// from upstream's history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AttitudeCheckpoint {
    /// The options that change the result, checked on restore.
    feedback_lag: u32,
    /// Mechanization and coning order (their `Debug` names), checked on restore.
    config: String,
    /// The Navigate start.
    start: Option<Start>,
    /// The attitude half, once started.
    attitude: Option<AttitudeState>,
    /// The initial navigation state (the feedback of the first L samples).
    initial_nav: Option<NavigationState>,
    /// Feedback entries still needed: the latest one ≤ k + 1 − L and all newer ones.
    feedback: Vec<(u64, NavigationState)>,
    /// The frame-rate predictor's increments, oldest first.
    predictor: Vec<[f64; 3]>,
    /// The last sample published.
    last_published: Option<u64>,
    /// The supervisor said no navigation will come.
    no_navigation: bool,
    /// A bad IMU sample was logged.
    logged_bad_sample: bool,
    /// A bad feedback solution was logged.
    logged_bad_feedback: bool,
    /// Aided: the corrections not yet applied.
    aiding: Option<CorrectionQueue>,
    /// Aided: the sensor compensation in force.
    compensation: ImuCompensation,
}

/// The attitude stage: a plain struct fed with the inputs' samples.
#[derive(Debug)]
pub struct AttitudeStage {
    opts: AttitudeOptions,
    imu: VecDeque<CorrectedImu>,
    start: Option<Start>,
    att: Option<AttitudeUpdate>,
    initial_nav: Option<NavigationUpdate>,
    feedback: VecDeque<(u64, NavigationUpdate)>,
    feedback_capacity: usize,
    predictor: FrameRatePredictor,
    last_published: Option<u64>,
    /// The supervisor said (Idle or Fault before Navigate) that no navigation will come.
    no_navigation: bool,
    errors: u64,
    excluded: u64,
    logged_bad_sample: bool,
    logged_bad_feedback: bool,
    aiding: Option<CorrectionQueue>,
    compensation: ImuCompensation,
}

fn seconds(ns: i64) -> f64 {
    ns as f64 * 1e-9
}

fn config_tag(c: &StrapdownConfig) -> String {
    format!("{:?} {:?}", c.mechanization, c.coning)
}

impl AttitudeStage {
    /// A stage that has seen nothing yet.
    pub fn new(opts: AttitudeOptions) -> Self {
        let lag = opts.feedback_lag.max(1);
        AttitudeStage {
            opts: AttitudeOptions {
                feedback_lag: lag,
                ..opts
            },
            imu: VecDeque::with_capacity(opts.buffer_capacity),
            start: None,
            att: None,
            initial_nav: None,
            feedback: VecDeque::with_capacity(2 * lag + 64),
            // Never reached in practice (the entries newer than needed are those the
            // navigation computed ahead of this stage); large enough that a successor's
            // backlog from navigation's history never pushes out an entry still needed.
            feedback_capacity: ins_messages::topics::RESEND_HISTORY + 2 * lag + 64,
            predictor: FrameRatePredictor::new(lag),
            last_published: None,
            no_navigation: false,
            errors: 0,
            excluded: 0,
            logged_bad_sample: false,
            logged_bad_feedback: false,
            aiding: opts.aiding_lag.map(CorrectionQueue::new),
            compensation: ImuCompensation::default(),
        }
    }

    /// Takes an item of the aiding stage's corrections (ignored when not aided).
    pub fn on_correction(&mut self, c: &ins_messages::AidingCorrection) {
        if let Some(q) = self.aiding.as_mut() {
            q.push(c);
        }
    }

    /// A stage resuming from its predecessor's checkpoint (taken with the same options).
    pub fn from_checkpoint(
        opts: AttitudeOptions,
        cp: &AttitudeCheckpoint,
    ) -> Result<Self, StageError> {
        let mut st = AttitudeStage::new(opts);
        let lag = st.opts.feedback_lag;
        if cp.feedback_lag as usize != lag {
            return Err(StageError::CheckpointMismatch {
                option: "--feedback-lag",
                found: cp.feedback_lag.to_string(),
                expected: lag.to_string(),
            });
        }
        let config = st.opts.config;
        if cp.config != config_tag(&config) {
            return Err(StageError::CheckpointMismatch {
                option: "the mechanization and coning order",
                found: cp.config.clone(),
                expected: config_tag(&config),
            });
        }
        st.start = cp.start;
        st.att = cp
            .attitude
            .map(|a| AttitudeUpdate::from_state(config.coning, a));
        st.initial_nav = cp
            .initial_nav
            .map(|n| NavigationUpdate::from_state(config, n));
        st.feedback = cp
            .feedback
            .iter()
            .map(|(j, n)| (*j, NavigationUpdate::from_state(config, *n)))
            .collect();
        st.predictor = FrameRatePredictor::from_recorded(lag, &cp.predictor);
        st.last_published = cp.last_published;
        st.no_navigation = cp.no_navigation;
        st.logged_bad_sample = cp.logged_bad_sample;
        st.logged_bad_feedback = cp.logged_bad_feedback;
        if st.aiding.is_some() != cp.aiding.is_some() {
            return Err(StageError::CheckpointMismatch {
                option: "--aiding-lag",
                found: format!("{:?}", cp.aiding.is_some()),
                expected: format!("{:?}", st.aiding.is_some()),
            });
        }
        st.aiding = cp.aiding.clone();
        st.compensation = cp.compensation;
        Ok(st)
    }

    /// The whole state for a checkpoint after the last sample handled.
    pub fn checkpoint(&self) -> AttitudeCheckpoint {
        // The next sample k ≥ last + 1 drops every entry followed by one ≤ k − L: keep the
        // latest one ≤ last + 1 − L and the newer ones.
        let mut first = 0;
        if let Some(l) = self.last_published {
            let target = (l + 1).saturating_sub(self.opts.feedback_lag as u64);
            while first + 1 < self.feedback.len() && self.feedback[first + 1].0 <= target {
                first += 1;
            }
        }
        AttitudeCheckpoint {
            feedback_lag: self.opts.feedback_lag as u32,
            config: config_tag(&self.opts.config),
            start: self.start,
            attitude: self.att.as_ref().map(|a| *a.state()),
            initial_nav: self.initial_nav.as_ref().map(|n| *n.state()),
            feedback: self
                .feedback
                .iter()
                .skip(first)
                .map(|(j, n)| (*j, *n.state()))
                .collect(),
            predictor: self.predictor.recorded(),
            last_published: self.last_published,
            no_navigation: self.no_navigation,
            logged_bad_sample: self.logged_bad_sample,
            logged_bad_feedback: self.logged_bad_feedback,
            aiding: self.aiding.clone(),
            compensation: self.compensation,
        }
    }

    /// Whether another IMU sample can be buffered (else leave it in the input queue).
    ///
    /// Before the Navigate command the buffer is a window over the newest samples: the oldest
    /// is discarded when it is full. That loses nothing, since navigation starts after the
    /// sample the alignment has reached, and the alignment is never further behind this stage
    /// than the queues between them (about a thousand samples). Holding the samples instead
    /// would stop the lossless chain before the alignment could reach its end. Once the
    /// command is known the buffer holds at most `running_capacity` samples.
    pub fn can_accept_imu(&mut self) -> bool {
        if self.start.is_none() {
            if self.imu.len() >= self.opts.buffer_capacity {
                self.imu.pop_front();
            }
            return self.imu.len() < self.opts.buffer_capacity;
        }
        self.imu.len() < self.opts.running_capacity
    }

    /// Buffers a corrected IMU sample.
    pub fn push_imu(&mut self, s: CorrectedImu) {
        self.imu.push_back(s);
    }

    /// Takes a mode command: the first Navigate command with an initial state starts the
    /// stage at its `header.imu_seq`; others are ignored.
    pub fn on_command(&mut self, cmd: &ModeCommand) {
        if self.start.is_none()
            && matches!(Mode::from_wire(cmd.mode), Some(Mode::Idle | Mode::Fault))
        {
            // The alignment ended (or failed) without navigation.
            self.no_navigation = true;
        }
        if self.start.is_none() {
            self.start = Start::from_command(cmd);
        }
    }

    /// Takes a navigation solution (the feedback). One at or below the newest kept (a
    /// restarted navigation stage repeating itself) is dropped.
    pub fn on_navigation(&mut self, sol: &NavSolution) {
        if sol.header.is_end_of_stream() {
            return;
        }
        if self
            .feedback
            .back()
            .is_some_and(|(s, _)| *s >= sol.header.imu_seq)
        {
            return;
        }
        let Some(st) = ins_stagekit::state::decode(sol) else {
            self.errors += 1;
            if !self.logged_bad_feedback {
                self.logged_bad_feedback = true;
                tracing::warn!(
                    imu_seq = sol.header.imu_seq,
                    state_version = sol.state_version,
                    "navigation solution without a usable state ignored (logged once)"
                );
            }
            return;
        };
        if self.feedback.len() >= self.feedback_capacity {
            self.feedback.pop_front();
        }
        self.feedback.push_back((
            sol.header.imu_seq,
            NavigationUpdate::from_state(self.opts.config, st),
        ));
    }

    /// Starts from the command's state at the first available sample although it is later
    /// than the commanded start (the samples from the start are gone).
    pub fn start_at_first_sample(&mut self) {
        if let (Some(start), Some(first)) = (self.start.as_mut(), self.imu.front()) {
            start.imu_seq = first.header.imu_seq;
        }
    }

    /// Errors counted since the last call (invalid samples, unusable feedback).
    pub fn take_errors(&mut self) -> u64 {
        std::mem::take(&mut self.errors)
    }

    /// IMU samples received but not reflected in the output (invalid, or the step failed)
    /// since the last call.
    pub fn take_excluded(&mut self) -> u64 {
        std::mem::take(&mut self.excluded)
    }

    /// The attitude half, once started.
    pub fn attitude(&self) -> Option<&AttitudeUpdate> {
        self.att.as_ref()
    }

    /// The last sample published.
    pub fn last_published(&self) -> Option<u64> {
        self.last_published
    }

    fn begin(&mut self, s: &CorrectedImu, start: Start) -> Result<(), StageError> {
        let t0 = seconds(s.header.sensor_time_ns) - s.dt;
        let mut init = start.init;
        init.t = t0;
        let nav = NavigationUpdate::new(self.opts.config, &init).map_err(|source| {
            StageError::BadInitialState {
                command_id: start.command_id,
                imu_seq: start.imu_seq,
                source,
            }
        })?;
        let q = NavigationUpdate::initial_attitude(&self.opts.config, &init);
        self.att = Some(AttitudeUpdate::new(self.opts.config.coning, t0, &q));
        self.initial_nav = Some(nav);
        if self.aiding.is_some() {
            let b = start.sensor_bias;
            self.compensation = ImuCompensation {
                gyro_bias: Vector3::new(b[0], b[1], b[2]),
                accel_bias: Vector3::new(b[3], b[4], b[5]),
                ..ImuCompensation::default()
            };
        }
        Ok(())
    }

    /// Processes every buffered sample it can, handing each attitude sample (and finally the
    /// end-of-stream sample) to `out`; stops right after a cut sample ([`Progress::Cut`]).
    pub fn process(
        &mut self,
        out: &mut dyn FnMut(&AttitudeSample),
    ) -> Result<Progress, StageError> {
        if self.start.is_none()
            && self.no_navigation
            && self.imu.back().is_some_and(|s| s.header.is_end_of_stream())
        {
            // The stream ended and the supervisor said no navigation will come.
            let keep = self.imu.len() - 1;
            self.imu.drain(..keep);
        }
        while let Some(&s) = self.imu.front() {
            let k = s.header.imu_seq;
            if s.header.is_end_of_stream() {
                self.imu.pop_front();
                out(&self.end_of_stream(&s));
                return Ok(Progress::Finished);
            }
            let Some(start) = self.start else {
                return Ok(Progress::Waiting);
            };
            if k < start.imu_seq || self.last_published.is_some_and(|l| k <= l) {
                self.imu.pop_front();
                if k < start.imu_seq && is_cut(&s.header) {
                    // Nothing to navigate yet, but a checkpoint on the common cut.
                    return Ok(Progress::Cut { input: s.header });
                }
                continue;
            }
            if self.att.is_none() {
                if k > start.imu_seq {
                    return Ok(Progress::NeedStart { imu_seq: k });
                }
                self.begin(&s, start)?;
            }
            if self
                .aiding
                .as_ref()
                .is_some_and(|q| !q.ready_for(k, start.imu_seq))
            {
                return Ok(Progress::NeedCorrection { imu_seq: k });
            }
            let gap = self.gap_before(&s);
            let omega = match self.frame_rate(&s, start, gap) {
                Ok(omega) => omega,
                Err(wait) => return Ok(wait),
            };
            self.imu.pop_front();
            if let Some(a) = self.step(&s, omega, gap) {
                out(&a);
            }
            if is_cut(&s.header) {
                return Ok(Progress::Cut { input: s.header });
            }
        }
        Ok(Progress::Waiting)
    }

    /// The time missing before sample `s` [s] when samples are missing (flagged
    /// `IMU_GAP_BEFORE`, or a jump of `imu_seq`) and its interval starts more than half an
    /// interval after the attitude's time; `None` otherwise.
    fn gap_before(&self, s: &CorrectedImu) -> Option<f64> {
        let att = self.att.as_ref()?;
        let jump = self
            .last_published
            .is_some_and(|l| s.header.imu_seq > l + 1);
        if s.status & IMU_GAP_BEFORE == 0 && !jump {
            return None;
        }
        let gap = seconds(s.header.sensor_time_ns) - s.dt - att.time();
        (gap > 0.5 * s.dt).then_some(gap)
    }

    /// ω_in^n for sample `s` (after `gap` seconds missing): from the initial state for the
    /// first L samples, else from the latest feedback ≤ k − L (or what to wait for).
    fn frame_rate(
        &mut self,
        s: &CorrectedImu,
        start: Start,
        gap: Option<f64>,
    ) -> Result<Vector3<f64>, Progress> {
        let k = s.header.imu_seq;
        let lag = self.opts.feedback_lag as u64;
        let (src, since) = if k < start.imu_seq + lag {
            (
                self.initial_nav.as_ref().expect("set at the start"),
                (k - start.imu_seq) as usize,
            )
        } else {
            let target = k.saturating_sub(lag);
            // A gap of L samples or more: the solution of k − L can never come.
            let needed = self.last_published.map_or(target, |l| target.min(l));
            if self.feedback.back().is_none_or(|(n, _)| *n < needed) {
                return Err(Progress::NeedFeedback {
                    imu_seq: k,
                    needs: needed,
                });
            }
            while self.feedback.len() >= 2 && self.feedback[1].0 <= target {
                self.feedback.pop_front();
            }
            let (j, nav) = &self.feedback[0];
            (nav, (k - 1).saturating_sub(*j) as usize)
        };
        if self.last_published.is_some_and(|l| k > l + 1) || gap.is_some() {
            // A gap: the recorded increments no longer line up with sample counts.
            self.predictor.clear();
        }
        Ok(self
            .predictor
            .predict(src, since, s.dt + gap.unwrap_or(0.0)))
    }

    /// One attitude update; `None` (counted) when the sample is invalid or the step fails.
    ///
    /// After a gap of `gap` seconds the step covers the gap too: the increments over the
    /// missing interval are estimated from the sample's own rate (Δθ/dt, Δv/dt held over the
    /// gap), so the attitude turns and the navigation integrates gravity and the vehicle's
    /// motion over the whole time, not as if no time had passed. The output is flagged
    /// `HEADER_GAP_BRIDGED`.
    fn step(
        &mut self,
        s: &CorrectedImu,
        omega: Vector3<f64>,
        gap: Option<f64>,
    ) -> Option<AttitudeSample> {
        let k = s.header.imu_seq;
        let att = self.att.as_mut().expect("started");
        let scale = 1.0 + gap.unwrap_or(0.0) / s.dt;
        let dt = s.dt + gap.unwrap_or(0.0);
        let (mut dtheta, mut dv) = match gap {
            None => (Vector3::from(s.dtheta), Vector3::from(s.dv)),
            Some(_) => (Vector3::from(s.dtheta) * scale, Vector3::from(s.dv) * scale),
        };
        if self.aiding.is_some() {
            (dtheta, dv) = self.compensation.compensate(&dtheta, &dv, dt);
        }
        let result = if s.status & IMU_INVALID != 0 {
            Err("the IMU flagged the sample invalid".to_string())
        } else {
            att.step(dtheta, dv, dt, omega).map_err(|e| e.to_string())
        };
        let dv_sf_n = match result {
            Ok(dv) => dv,
            Err(why) => {
                self.errors += 1;
                self.excluded += 1;
                if !self.logged_bad_sample {
                    self.logged_bad_sample = true;
                    tracing::warn!(imu_seq = k, "IMU sample skipped: {why} (logged once)");
                }
                return None;
            }
        };
        self.predictor.push(dv_sf_n);
        self.last_published = Some(k);
        if let Some(queue) = self.aiding.as_mut() {
            for c in queue.take_due(k) {
                let c = ins_aiding::Correction::from_arrays(&c.values);
                let mut state = *att.state();
                // Local-level: no wander angle before or after.
                ins_aiding::apply_to_attitude_state(&mut state, &c, 0.0, 0.0);
                *att = AttitudeUpdate::from_state(self.opts.config.coning, state);
                self.compensation.accumulate(&c);
            }
        }
        let q = att.q_bn();
        Some(AttitudeSample {
            header: Header {
                imu_seq: k,
                sensor_time_ns: s.header.sensor_time_ns,
                origin_mono_ns: s.header.origin_mono_ns,
                flags: (s.header.flags & HEADER_CUT)
                    | if gap.is_some() { HEADER_GAP_BRIDGED } else { 0 },
                ..Header::default()
            },
            q_bn: [q.w, q.i, q.j, q.k],
            dv_n: dv_sf_n.into(),
            dt,
            mode: Mode::Navigate as u32,
            reserved: 0,
        })
    }

    fn end_of_stream(&self, s: &CorrectedImu) -> AttitudeSample {
        AttitudeSample {
            header: Header {
                imu_seq: s.header.imu_seq,
                sensor_time_ns: s.header.sensor_time_ns,
                origin_mono_ns: s.header.origin_mono_ns,
                flags: HEADER_END_OF_STREAM | (s.header.flags & HEADER_STREAM_ERROR),
                ..Header::default()
            },
            mode: if self.att.is_some() {
                Mode::Navigate as u32
            } else {
                Mode::Idle as u32
            },
            ..AttitudeSample::default()
        }
    }
}
