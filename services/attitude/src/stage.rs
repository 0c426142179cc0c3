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
//! - On a restart (the mode in force is Navigate but the first sample is later than s) it
//!   resumes from its own last `AttitudeSample`, or else from the attitude of the last
//!   `NavSolution`, skipping the samples already covered.

use std::collections::VecDeque;

use ins_messages::{
    AttitudeSample, CorrectedImu, HEADER_END_OF_STREAM, HEADER_STREAM_ERROR, Header, IMU_INVALID,
    Mode, ModeCommand, NavSolution,
};
use ins_navmath::{AttitudeUpdate, FrameRatePredictor, NavigationUpdate, StrapdownConfig};
pub use ins_stagekit::StageError;
use ins_stagekit::{NavigateStart as Start, quat};
use nalgebra::Vector3;

/// Options of the stage logic.
#[derive(Debug, Clone, Copy)]
pub struct AttitudeOptions {
    /// Mechanization frame and coning order (the rest is used for the frame rate).
    pub config: StrapdownConfig,
    /// Frame-rate feedback lag L [samples], at least 1.
    pub feedback_lag: usize,
    /// Corrected samples kept before the Navigate command and while waiting for feedback.
    pub buffer_capacity: usize,
}

impl Default for AttitudeOptions {
    fn default() -> Self {
        AttitudeOptions {
            config: StrapdownConfig {
                coning: ins_navmath::ConingOrder::ThreeSample,
                ..StrapdownConfig::default()
            },
            feedback_lag: 16,
            buffer_capacity: 16384,
        }
    }
}

/// What the stage waits for after [`AttitudeStage::process`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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
    /// The first sample is later than the commanded start: a restarted stage waiting for a
    /// previous attitude or navigation solution to resume from. The process gives up after a
    /// bound with [`AttitudeStage::start_without_restore`].
    NeedRestore {
        /// The first sample available.
        imu_seq: u64,
    },
    /// The end of the IMU stream was handled; the end-of-stream sample was handed out.
    Finished,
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
    restored: bool,
    /// The supervisor said (Idle or Fault before Navigate) that no navigation will come.
    no_navigation: bool,
    restore_att: Option<AttitudeSample>,
    restore_nav: Option<NavSolution>,
    errors: u64,
    logged_bad_sample: bool,
    logged_bad_feedback: bool,
}

fn seconds(ns: i64) -> f64 {
    ns as f64 * 1e-9
}

impl AttitudeStage {
    /// A stage that has seen nothing yet.
    pub fn new(opts: AttitudeOptions) -> Self {
        let lag = opts.feedback_lag.max(1);
        let feedback_capacity = 2 * lag + 64;
        AttitudeStage {
            opts: AttitudeOptions {
                feedback_lag: lag,
                ..opts
            },
            imu: VecDeque::with_capacity(opts.buffer_capacity),
            start: None,
            att: None,
            initial_nav: None,
            feedback: VecDeque::with_capacity(feedback_capacity + 1),
            feedback_capacity,
            predictor: FrameRatePredictor::new(lag),
            last_published: None,
            restored: false,
            no_navigation: false,
            restore_att: None,
            restore_nav: None,
            errors: 0,
            logged_bad_sample: false,
            logged_bad_feedback: false,
        }
    }

    /// Whether another IMU sample can be buffered (else leave it in the input queue).
    ///
    /// Before the Navigate command the buffer is a window over the newest samples: the oldest
    /// is discarded when it is full. That loses nothing, since navigation starts after the
    /// sample the alignment has reached, and the alignment is never further behind this stage
    /// than the queues between them (about a thousand samples). Holding the samples instead
    /// would stop the lossless chain before the alignment could reach its end.
    pub fn can_accept_imu(&mut self) -> bool {
        if self.start.is_none() && self.imu.len() >= self.opts.buffer_capacity {
            self.imu.pop_front();
        }
        self.imu.len() < self.opts.buffer_capacity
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

    /// Takes a navigation solution (the feedback; also what a restarted stage resumes from
    /// when its own last sample is gone).
    pub fn on_navigation(&mut self, sol: &NavSolution) {
        if sol.header.is_end_of_stream() {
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
        if self.att.is_none() {
            self.restore_nav = Some(*sol);
        }
        if self
            .feedback
            .back()
            .is_some_and(|(s, _)| *s >= sol.header.imu_seq)
        {
            // A restarted navigation stage repeating itself: keep the order.
            self.feedback.clear();
        }
        if self.feedback.len() >= self.feedback_capacity {
            self.feedback.pop_front();
        }
        self.feedback.push_back((
            sol.header.imu_seq,
            NavigationUpdate::from_state(self.opts.config, st),
        ));
    }

    /// Offers this stage's own last output from a previous instance (history of its topic).
    pub fn offer_restore(&mut self, s: AttitudeSample) {
        if !s.header.is_end_of_stream() {
            self.restore_att = Some(s);
        }
    }

    /// Starts from the command's state at the first available sample although it is later
    /// than the commanded start (nothing to resume from came).
    pub fn start_without_restore(&mut self) {
        if let (Some(start), Some(first)) = (self.start.as_mut(), self.imu.front()) {
            start.imu_seq = first.header.imu_seq;
        }
    }

    /// Errors counted since the last call (invalid samples, unusable feedback).
    pub fn take_errors(&mut self) -> u64 {
        std::mem::take(&mut self.errors)
    }

    /// The attitude half, once started.
    pub fn attitude(&self) -> Option<&AttitudeUpdate> {
        self.att.as_ref()
    }

    /// The last sample published.
    pub fn last_published(&self) -> Option<u64> {
        self.last_published
    }

    fn begin(&mut self, s: &CorrectedImu, start: Start) -> Result<Option<Progress>, StageError> {
        let k = s.header.imu_seq;
        let t0 = seconds(s.header.sensor_time_ns) - s.dt;
        if k == start.imu_seq {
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
            return Ok(None);
        }
        // Restarted: resume from our own last sample, else from the navigation solution.
        let coning = self.opts.config.coning;
        if let Some(a) = self
            .restore_att
            .filter(|a| a.header.imu_seq >= start.imu_seq)
        {
            self.att = Some(AttitudeUpdate::new(
                coning,
                seconds(a.header.sensor_time_ns),
                &quat(&a.q_bn),
            ));
            self.last_published = Some(a.header.imu_seq);
        } else if let Some(sol) = self
            .restore_nav
            .filter(|n| n.header.imu_seq >= start.imu_seq)
        {
            let st = ins_stagekit::state::decode(&sol).expect("checked when received");
            let nav = NavigationUpdate::from_state(self.opts.config, st);
            let q = nav.attitude_to_nav_frame(&quat(&sol.q_bn));
            self.att = Some(AttitudeUpdate::new(
                coning,
                seconds(sol.header.sensor_time_ns),
                &q,
            ));
            self.last_published = Some(sol.header.imu_seq);
        } else {
            return Ok(Some(Progress::NeedRestore { imu_seq: k }));
        }
        self.restored = true;
        tracing::info!(
            resumed_after = self.last_published,
            "attitude resumed from the previous instance's last output"
        );
        Ok(None)
    }

    /// Processes every buffered sample it can, handing each attitude sample (and finally the
    /// end-of-stream sample) to `out`.
    pub fn process(
        &mut self,
        out: &mut dyn FnMut(&AttitudeSample),
    ) -> Result<Progress, StageError> {
        let lag = self.opts.feedback_lag as u64;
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
                let eos = AttitudeSample {
                    header: Header {
                        imu_seq: k,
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
                };
                out(&eos);
                return Ok(Progress::Finished);
            }
            let Some(start) = self.start else {
                return Ok(Progress::Waiting);
            };
            if k < start.imu_seq || self.last_published.is_some_and(|l| k <= l) {
                self.imu.pop_front();
                continue;
            }
            if self.att.is_none() {
                if let Some(p) = self.begin(&s, start)? {
                    return Ok(p);
                }
                continue;
            }
            // The navigation state to take ω_in^n from, and the samples since it.
            let initial_phase = !self.restored && k < start.imu_seq + lag;
            let (src, since) = if initial_phase {
                (
                    self.initial_nav.as_ref().expect("set at the start"),
                    (k - start.imu_seq) as usize,
                )
            } else {
                let target = k.saturating_sub(lag);
                // A gap of L samples or more: the solution of k − L can never come.
                let needed = self.last_published.map_or(target, |l| target.min(l));
                match self.feedback.back() {
                    Some((newest, _)) if *newest >= needed => {}
                    _ => {
                        return Ok(Progress::NeedFeedback {
                            imu_seq: k,
                            needs: needed,
                        });
                    }
                }
                while self.feedback.len() >= 2 && self.feedback[1].0 <= target {
                    self.feedback.pop_front();
                }
                let (j, nav) = &self.feedback[0];
                (nav, (k - 1).saturating_sub(*j) as usize)
            };
            if self.last_published.is_some_and(|l| k > l + 1) {
                // A gap: the recorded increments no longer line up with sample counts.
                self.predictor.clear();
            }
            let omega = self.predictor.predict(src, since, s.dt);
            self.imu.pop_front();
            let att = self.att.as_mut().expect("started above");
            let result = if s.status & IMU_INVALID != 0 {
                Err("the IMU flagged the sample invalid".to_string())
            } else {
                att.step(Vector3::from(s.dtheta), Vector3::from(s.dv), s.dt, omega)
                    .map_err(|e| e.to_string())
            };
            let dv_sf_n = match result {
                Ok(dv) => dv,
                Err(why) => {
                    self.errors += 1;
                    if !self.logged_bad_sample {
                        self.logged_bad_sample = true;
                        tracing::warn!(imu_seq = k, "IMU sample skipped: {why} (logged once)");
                    }
                    continue;
                }
            };
            self.predictor.push(dv_sf_n);
            self.last_published = Some(k);
            let q = att.q_bn();
            out(&AttitudeSample {
                header: Header {
                    imu_seq: k,
                    sensor_time_ns: s.header.sensor_time_ns,
                    origin_mono_ns: s.header.origin_mono_ns,
                    ..Header::default()
                },
                q_bn: [q.w, q.i, q.j, q.k],
                dv_n: dv_sf_n.into(),
                dt: s.dt,
                mode: Mode::Navigate as u32,
                reserved: 0,
            });
        }
        Ok(Progress::Waiting)
    }
}
