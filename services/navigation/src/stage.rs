//! The navigation stage's logic, without IPC: the process feeds it what its inputs deliver and
//! publishes what [`NavigationStage::process`] hands back, so the same code runs in the process
//! and in tests.
//!
//! - It keeps (ring-buffers) attitude samples until the Navigate command (`Mode::Navigate` with
//!   `CMD_HAS_INITIAL_STATE`, `header.imu_seq` = first sample s) and starts exactly at s from the
//!   command's position and velocity (initial wander angle 0).
//! - With height aiding it processes attitude sample k (sensor time t_k) only once it holds an
//!   aiding sample later than t_k or the aiding stream's end, and applies every aiding sample
//!   with time ≤ t_k first (README "Height aiding"): the aiding falls on the same samples at any
//!   replay speed.
//! - Checkpoints: [`NavigationStage::process`] stops right after an attitude sample flagged
//!   `HEADER_CUT` (passed on in its solution) with [`Progress::Cut`]; the process then
//!   publishes [`NavigationStage::checkpoint`]: the navigation half, the start, the aiding
//!   consumed so far (a successor takes the aiding after it again from the resend history,
//!   [`NavigationStage::aiding_resume_position`], so buffered aiding costs no space) and the
//!   last `republish` solutions published, compactly. A successor
//!   ([`NavigationStage::from_checkpoint`]) first re-publishes those
//!   ([`NavigationStage::republished`]): after a global restart the attitude stage, restored
//!   at the same cut, needs the solutions up to it for its lagged feedback.
//! - A fresh successor (no checkpoint) starts again at s and recomputes exactly; only if the
//!   samples from s are gone does the process, after a bound, start from the command's state
//!   at the first available sample ([`NavigationStage::start_at_first_sample`]), flagged
//!   `NAV_INPUT_DEGRADED`; a gap in the attitude sequence is flagged the same way, and a gap the
//!   attitude stage bridged (`HEADER_GAP_BRIDGED`) also `NAV_GAP_BRIDGED`.

use std::collections::VecDeque;

use ins_messages::{
    AttitudeSample, HEADER_CUT, HEADER_END_OF_STREAM, HEADER_GAP_BRIDGED, HEADER_STREAM_ERROR,
    Header, HeightAiding, Mode, ModeCommand, NAV_GAP_BRIDGED, NAV_HEIGHT_AIDED, NAV_HEIGHT_HELD,
    NAV_INPUT_DEGRADED, NavSolution,
};
use ins_navmath::{HeightMode, NavigationState, NavigationUpdate, StrapdownConfig};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

pub use ins_stagekit::StageError;
use ins_stagekit::aiding::{AidingStatus, CorrectionQueue};
use ins_stagekit::{NavigateStart as Start, is_cut, quat, state};

/// Version of the state format of [`NavigationCheckpoint`].
pub const CHECKPOINT_FORMAT: u32 = 1;

/// The most solutions a checkpoint keeps for re-publication (about 200 bytes each; the
/// checkpoint must fit into `ins_messages::CHECKPOINT_BYTES`).
pub const MAX_REPUBLISH: usize = 64;

/// Options of the stage logic.
#[derive(Debug, Clone, Copy)]
pub struct NavigationOptions {
    /// Mechanization (frame, ellipsoid, gravity, baro loop); `coning` is unused here.
    pub config: StrapdownConfig,
    /// Whether height aiding is used (and waited for).
    pub baro: bool,
    /// Attitude samples kept before the Navigate command (and while waiting for aiding).
    pub buffer_capacity: usize,
    /// Aiding samples kept.
    pub aiding_capacity: usize,
    /// Solutions kept in the checkpoint and re-published by a successor, at most
    /// [`MAX_REPUBLISH`]; at least the attitude stage's feedback lag for a global restart to
    /// resume exactly.
    pub republish: usize,
    /// Aided by the aiding stage of this lag D [samples] (`None`: free inertial): sample k
    /// waits until the corrections are known up to k; a correction due at k is removed from
    /// the state after the step of k, before its solution is published.
    pub aiding_lag: Option<u64>,
}

impl Default for NavigationOptions {
    fn default() -> Self {
        NavigationOptions {
            config: StrapdownConfig::default(),
            baro: false,
            buffer_capacity: 16384,
            aiding_capacity: 4096,
            republish: MAX_REPUBLISH,
            aiding_lag: None,
        }
    }
}

/// What the stage waits for after [`NavigationStage::process`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Progress {
    /// Nothing to do until more input (or the Navigate command) arrives.
    Waiting,
    /// Attitude sample `imu_seq` waits until the aiding stage's corrections are known up to it.
    NeedCorrection {
        /// The held sample.
        imu_seq: u64,
    },
    /// Attitude sample `imu_seq` waits for an aiding sample later than it (or the aiding end).
    NeedAiding {
        /// The held sample.
        imu_seq: u64,
    },
    /// The first sample is later than the commanded start: the samples from the start are no
    /// longer available (a restarted stage without a checkpoint). The process gives up after
    /// a bound with [`NavigationStage::start_at_first_sample`].
    NeedStart {
        /// The first sample available.
        imu_seq: u64,
    },
    /// The cut sample with this header (of the attitude input) was just handled (and its
    /// solution handed out): publish [`NavigationStage::checkpoint`] now, then call `process`
    /// again.
    Cut {
        /// The header of the input sample.
        input: Header,
    },
    /// The end of the attitude stream was handled; the end-of-stream sample was handed out.
    Finished,
}

/// A published solution, compactly: what it was computed from, so that it can be computed
/// again bit-identically ([`NavigationStage::republished`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct Published {
    imu_seq: u64,
    sensor_time_ns: i64,
    origin_mono_ns: u64,
    /// `HEADER_*` flags passed on (the cut).
    header_flags: u32,
    /// `NAV_*` flags.
    flags: u32,
    /// q_b^n of the attitude sample (mechanization frame).
    q_bn: [f64; 4],
    /// The navigation state after the sample.
    state: NavigationState,
    /// The aiding filter's status for the sample.
    aiding: AidingStatus,
}

/// The whole state of a [`NavigationStage`] after a sample, for its checkpoint (bincode, f64
/// bit-exact). Buffered, not yet processed attitude and aiding samples are not part of it:
/// they come again from upstream's history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NavigationCheckpoint {
    /// The options that change the result (their `Debug` form), checked on restore.
    config: String,
    /// The Navigate start.
    start: Option<Start>,
    /// The navigation half, once started.
    nav: Option<NavigationState>,
    /// The last sample handled.
    last_seq: Option<u64>,
    /// The next solution is flagged degraded.
    flag_degraded: bool,
    /// `stream_seq` of the last aiding sample consumed (applied or dropped).
    aiding_consumed: Option<u64>,
    /// The aiding stream ended and every aiding sample was consumed.
    aiding_done: bool,
    /// Aiding samples dropped because the buffer was full.
    dropped_aiding: u64,
    /// A bad attitude sample was logged.
    logged_bad_sample: bool,
    /// A bad aiding sample was logged.
    logged_bad_aiding: bool,
    /// The last solutions published, oldest first.
    published: Vec<Published>,
    /// Aided: the corrections not yet applied.
    corrections: Option<CorrectionQueue>,
}

/// The navigation stage: a plain struct fed with the inputs' samples.
#[derive(Debug)]
pub struct NavigationStage {
    opts: NavigationOptions,
    attitude: VecDeque<AttitudeSample>,
    aiding: VecDeque<HeightAiding>,
    aiding_ended: bool,
    aiding_consumed: Option<u64>,
    start: Option<Start>,
    nav: Option<NavigationUpdate>,
    last_seq: Option<u64>,
    flag_degraded: bool,
    published: VecDeque<Published>,
    errors: u64,
    excluded: u64,
    logged_bad_sample: bool,
    logged_bad_aiding: bool,
    dropped_aiding: u64,
    corrections: Option<CorrectionQueue>,
}

fn config_tag(opts: &NavigationOptions) -> String {
    let c = &opts.config;
    format!(
        "{:?} {:?} {:?} baro {} tau {} timeout {}",
        c.mechanization,
        c.ellipsoid,
        c.gravity,
        opts.baro,
        c.baro_time_constant_s,
        c.aiding_timeout_s
    )
}

/// The solution of a sample from the navigation state after it (`nav`) and what
/// [`Published`] keeps besides.
fn solution(nav: &NavigationUpdate, p: &Published) -> NavSolution {
    let q_nav = quat(&p.q_bn);
    let q_enu = nav.attitude_to_enu(&q_nav);
    let e = nav.euler_of(&q_nav);
    let mut sol = NavSolution {
        header: Header {
            imu_seq: p.imu_seq,
            sensor_time_ns: p.sensor_time_ns,
            origin_mono_ns: p.origin_mono_ns,
            flags: p.header_flags,
            ..Header::default()
        },
        lat: nav.lat(),
        lon: nav.lon(),
        height: nav.h(),
        vel_enu: nav.v_enu().into(),
        q_bn: [q_enu.w, q_enu.i, q_enu.j, q_enu.k],
        euler: [e.roll, e.pitch, e.heading],
        frame_rate: nav.frame_rate().into(),
        mode: Mode::Navigate as u32,
        flags: p.flags,
        sigma_enu: p.aiding.sigma_enu,
        sigma_heading: p.aiding.sigma_heading,
        aiding: p.aiding.flags,
        coasting_s: p.aiding.coasting_s,
        ..NavSolution::default()
    };
    state::encode(nav.state(), &mut sol);
    sol
}

impl NavigationStage {
    /// A stage that has seen nothing yet.
    pub fn new(opts: NavigationOptions) -> Self {
        let opts = NavigationOptions {
            republish: opts.republish.min(MAX_REPUBLISH),
            ..opts
        };
        NavigationStage {
            opts,
            attitude: VecDeque::with_capacity(opts.buffer_capacity),
            aiding: VecDeque::with_capacity(opts.aiding_capacity),
            aiding_ended: false,
            aiding_consumed: None,
            start: None,
            nav: None,
            last_seq: None,
            flag_degraded: false,
            published: VecDeque::with_capacity(opts.republish + 1),
            errors: 0,
            excluded: 0,
            logged_bad_sample: false,
            logged_bad_aiding: false,
            dropped_aiding: 0,
            corrections: opts.aiding_lag.map(CorrectionQueue::new),
        }
    }

    /// Takes an item of the aiding stage's corrections (ignored when not aided).
    pub fn on_correction(&mut self, c: &ins_messages::AidingCorrection) {
        if let Some(q) = self.corrections.as_mut() {
            q.push(c);
        }
    }

    /// A stage resuming from its predecessor's checkpoint (taken with the same options). Its
    /// aiding input must resume at [`NavigationStage::aiding_resume_position`], and the
    /// process publishes [`NavigationStage::republished`] before anything else.
    pub fn from_checkpoint(
        opts: NavigationOptions,
        cp: &NavigationCheckpoint,
    ) -> Result<Self, StageError> {
        let mut st = NavigationStage::new(opts);
        if cp.config != config_tag(&st.opts) {
            return Err(StageError::CheckpointMismatch {
                option: "the mechanization and height-aiding options",
                found: cp.config.clone(),
                expected: config_tag(&st.opts),
            });
        }
        let config = st.opts.config;
        st.start = cp.start;
        st.nav = cp.nav.map(|n| NavigationUpdate::from_state(config, n));
        st.last_seq = cp.last_seq;
        st.flag_degraded = cp.flag_degraded;
        st.aiding_consumed = cp.aiding_consumed;
        st.aiding_ended = cp.aiding_done;
        st.dropped_aiding = cp.dropped_aiding;
        st.logged_bad_sample = cp.logged_bad_sample;
        st.logged_bad_aiding = cp.logged_bad_aiding;
        let keep = cp.published.len().saturating_sub(st.opts.republish);
        st.published = cp.published[keep..].iter().copied().collect();
        if st.corrections.is_some() != cp.corrections.is_some() {
            return Err(StageError::CheckpointMismatch {
                option: "--aiding-lag",
                found: format!("{:?}", cp.corrections.is_some()),
                expected: format!("{:?}", st.corrections.is_some()),
            });
        }
        st.corrections = cp.corrections.clone();
        Ok(st)
    }

    /// The whole state for a checkpoint after the last sample handled.
    pub fn checkpoint(&self) -> NavigationCheckpoint {
        NavigationCheckpoint {
            config: config_tag(&self.opts),
            start: self.start,
            nav: self.nav.as_ref().map(|n| *n.state()),
            last_seq: self.last_seq,
            flag_degraded: self.flag_degraded,
            aiding_consumed: self.aiding_consumed,
            aiding_done: self.aiding_ended && self.aiding.is_empty(),
            dropped_aiding: self.dropped_aiding,
            logged_bad_sample: self.logged_bad_sample,
            logged_bad_aiding: self.logged_bad_aiding,
            published: self.published.iter().copied().collect(),
            corrections: self.corrections.clone(),
        }
    }

    /// The position (`stream_seq`) the aiding input of a successor resumes at: the last
    /// aiding sample consumed; the ones after it, buffered by the predecessor, come again
    /// from the resend history. `None`: every aiding sample is still to come.
    pub fn aiding_resume_position(&self) -> Option<u64> {
        self.aiding_consumed
    }

    /// The last solutions published (at most `republish`), oldest first, computed again
    /// bit-identically: what a successor publishes right after its restore, before anything
    /// else (consumers drop those they have).
    pub fn republished(&self) -> Vec<NavSolution> {
        self.published
            .iter()
            .map(|p| solution(&NavigationUpdate::from_state(self.opts.config, p.state), p))
            .collect()
    }

    /// Whether another attitude sample can be buffered (else leave it in the input queue).
    pub fn can_accept_attitude(&self) -> bool {
        self.attitude.len() < self.opts.buffer_capacity
    }

    /// Buffers an attitude sample.
    pub fn push_attitude(&mut self, s: AttitudeSample) {
        self.attitude.push_back(s);
    }

    /// Buffers a height-aiding sample (its end of stream releases held samples). When the
    /// buffer is full the oldest sample goes (only the newest one ≤ t_k has an effect).
    pub fn push_aiding(&mut self, a: HeightAiding) {
        if a.header.is_end_of_stream() {
            self.aiding_ended = true;
            return;
        }
        if self.aiding.len() >= self.opts.aiding_capacity {
            self.pop_aiding();
            self.dropped_aiding += 1;
        }
        self.aiding.push_back(a);
    }

    fn pop_aiding(&mut self) {
        if let Some(a) = self.aiding.pop_front() {
            self.aiding_consumed = Some(a.header.stream_seq);
        }
    }

    /// Takes a mode command: the first Navigate command with an initial state starts the
    /// stage at its `header.imu_seq`; others are ignored (the stage navigates until its input
    /// ends).
    pub fn on_command(&mut self, cmd: &ModeCommand) {
        if self.start.is_none() {
            self.start = Start::from_command(cmd);
            // Until the first correction, an aided solution carries the start's own σ.
            if let (Some(_), Some(q)) = (&self.start, self.corrections.as_mut()) {
                q.set_initial(ins_stagekit::aiding::AidingStatus {
                    flags: ins_messages::AIDING_ON,
                    sigma_enu: cmd.sigma_position,
                    sigma_heading: cmd.sigma_attitude[2],
                    coasting_s: 0.0,
                });
            }
        }
    }

    /// Starts from the command's state at the first available sample although it is later than
    /// the commanded start (the samples from the start are gone); the solutions are flagged
    /// `NAV_INPUT_DEGRADED`.
    pub fn start_at_first_sample(&mut self) {
        if let (Some(start), Some(first)) = (self.start.as_mut(), self.attitude.front()) {
            start.imu_seq = first.header.imu_seq;
            self.flag_degraded = true;
        }
    }

    /// Errors counted since the last call (bad samples, refused aiding).
    pub fn take_errors(&mut self) -> u64 {
        std::mem::take(&mut self.errors)
    }

    /// Attitude samples received but not reflected in the output (the step failed) since the
    /// last call.
    pub fn take_excluded(&mut self) -> u64 {
        std::mem::take(&mut self.excluded)
    }

    /// Aiding samples dropped because the aiding buffer was full.
    pub fn dropped_aiding(&self) -> u64 {
        self.dropped_aiding
    }

    /// The navigation half, once started.
    pub fn navigation(&self) -> Option<&NavigationUpdate> {
        self.nav.as_ref()
    }

    /// Processes every buffered attitude sample it can, handing each solution (and finally the
    /// end-of-stream sample) to `out`; stops right after a cut sample ([`Progress::Cut`]).
    pub fn process(&mut self, out: &mut dyn FnMut(&NavSolution)) -> Result<Progress, StageError> {
        while let Some(&s) = self.attitude.front() {
            let seq = s.header.imu_seq;
            if s.header.is_end_of_stream() {
                self.attitude.pop_front();
                out(&end_of_stream(&s));
                return Ok(Progress::Finished);
            }
            let Some(start) = self.start else {
                return Ok(Progress::Waiting);
            };
            if seq < start.imu_seq || self.last_seq.is_some_and(|l| seq <= l) {
                self.attitude.pop_front();
                if seq < start.imu_seq && is_cut(&s.header) {
                    return Ok(Progress::Cut { input: s.header });
                }
                continue;
            }
            if self.nav.is_none() {
                if seq > start.imu_seq {
                    return Ok(Progress::NeedStart { imu_seq: seq });
                }
                self.begin(&s, start)?;
            }
            if self
                .corrections
                .as_ref()
                .is_some_and(|q| !q.ready_for(seq, start.imu_seq))
            {
                return Ok(Progress::NeedCorrection { imu_seq: seq });
            }
            let t_k = s.header.sensor_time_ns;
            if self.opts.baro {
                let released = self.aiding_ended
                    || self
                        .aiding
                        .back()
                        .is_some_and(|a| a.header.sensor_time_ns > t_k);
                if !released {
                    return Ok(Progress::NeedAiding { imu_seq: seq });
                }
            }
            self.attitude.pop_front();
            self.apply_aiding(t_k);
            if let Some(sol) = self.step(&s) {
                out(&sol);
            }
            if is_cut(&s.header) {
                return Ok(Progress::Cut { input: s.header });
            }
        }
        Ok(Progress::Waiting)
    }

    fn begin(&mut self, s: &AttitudeSample, start: Start) -> Result<(), StageError> {
        let mut init = start.init;
        init.t = s.header.sensor_time_ns as f64 * 1e-9 - s.dt;
        let nav = NavigationUpdate::new(self.opts.config, &init).map_err(|source| {
            StageError::BadInitialState {
                command_id: start.command_id,
                imu_seq: start.imu_seq,
                source,
            }
        })?;
        self.nav = Some(nav);
        Ok(())
    }

    /// Applies (with `--baro`) and consumes every aiding sample with time ≤ `t_k`.
    fn apply_aiding(&mut self, t_k: i64) {
        while let Some(a) = self.aiding.front().copied() {
            if a.header.sensor_time_ns > t_k {
                break;
            }
            let nav = self.nav.as_mut().expect("started");
            if self.opts.baro && nav.aid_height(a.height).is_err() {
                self.errors += 1;
                if !self.logged_bad_aiding {
                    self.logged_bad_aiding = true;
                    tracing::warn!(
                        imu_seq = a.header.imu_seq,
                        height = a.height,
                        "non-finite aiding height ignored (logged once)"
                    );
                }
            }
            self.pop_aiding();
        }
    }

    /// One navigation step; `None` (counted) when it fails.
    fn step(&mut self, s: &AttitudeSample) -> Option<NavSolution> {
        let seq = s.header.imu_seq;
        if self.last_seq.is_some_and(|l| seq > l + 1) {
            self.flag_degraded = true;
        }
        let nav = self.nav.as_mut().expect("started");
        if self.corrections.is_some() && !self.opts.baro {
            // Aided: a free vertical channel (pure inertial height, damped by the filter
            // through the GNSS height): the loop is given its own height, so it sees no
            // difference.
            let h = nav.h();
            let _ = nav.aid_height(h);
        }
        if let Err(e) = nav.step(Vector3::from(s.dv_n), s.dt) {
            self.errors += 1;
            self.excluded += 1;
            self.flag_degraded = true;
            if !self.logged_bad_sample {
                self.logged_bad_sample = true;
                tracing::warn!(imu_seq = seq, "attitude sample skipped: {e} (logged once)");
            }
            return None;
        }
        self.last_seq = Some(seq);
        let mut aiding = AidingStatus::default();
        if let Some(queue) = self.corrections.as_mut() {
            let config = self.opts.config;
            for c in queue.take_due(seq) {
                let mut state = *nav.state();
                let c = ins_aiding::Correction::from_arrays(&c.values);
                ins_aiding::apply_to_navigation_state(&config, &mut state, &c);
                *nav = NavigationUpdate::from_state(config, state);
            }
            aiding = queue.status();
        }
        let mut flags = match nav.height_mode() {
            HeightMode::Held => NAV_HEIGHT_HELD,
            HeightMode::Aided => NAV_HEIGHT_AIDED,
        };
        if std::mem::take(&mut self.flag_degraded) {
            flags |= NAV_INPUT_DEGRADED;
        }
        if s.header.flags & HEADER_GAP_BRIDGED != 0 {
            // The attitude stage estimated the increments over missing samples.
            flags |= NAV_GAP_BRIDGED | NAV_INPUT_DEGRADED;
        }
        let p = Published {
            imu_seq: seq,
            sensor_time_ns: s.header.sensor_time_ns,
            origin_mono_ns: s.header.origin_mono_ns,
            header_flags: s.header.flags & HEADER_CUT,
            flags,
            q_bn: s.q_bn,
            state: *nav.state(),
            aiding,
        };
        let sol = solution(nav, &p);
        if self.opts.republish > 0 {
            if self.published.len() >= self.opts.republish {
                self.published.pop_front();
            }
            self.published.push_back(p);
        }
        Some(sol)
    }
}

fn end_of_stream(s: &AttitudeSample) -> NavSolution {
    NavSolution {
        header: Header {
            imu_seq: s.header.imu_seq,
            sensor_time_ns: s.header.sensor_time_ns,
            origin_mono_ns: s.header.origin_mono_ns,
            flags: HEADER_END_OF_STREAM | (s.header.flags & HEADER_STREAM_ERROR),
            ..Header::default()
        },
        mode: s.mode,
        ..NavSolution::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ins_messages::CMD_HAS_INITIAL_STATE;

    fn command(start: u64) -> ModeCommand {
        ModeCommand {
            header: Header {
                imu_seq: start,
                ..Header::default()
            },
            command_id: 7,
            mode: Mode::Navigate as u32,
            flags: CMD_HAS_INITIAL_STATE,
            q_bn: [1.0, 0.0, 0.0, 0.0],
            position: [0.8, 0.2, 100.0],
            vel_enu: [0.0; 3],
            ..ModeCommand::default()
        }
    }

    /// A stationary attitude sample: Δv_sf^n exactly cancels gravity (level, ENU frame).
    fn sample(seq: u64, g: f64) -> AttitudeSample {
        AttitudeSample {
            header: Header {
                imu_seq: seq,
                sensor_time_ns: (seq as i64 + 1) * 5_000_000,
                ..Header::default()
            },
            q_bn: [1.0, 0.0, 0.0, 0.0],
            dv_n: [0.0, 0.0, g * 0.005],
            dt: 0.005,
            mode: Mode::Navigate as u32,
            reserved: 0,
        }
    }

    fn aiding(t_ns: i64, h: f64) -> HeightAiding {
        HeightAiding {
            header: Header {
                sensor_time_ns: t_ns,
                ..Header::default()
            },
            height: h,
            sigma: 1.0,
        }
    }

    fn collect(st: &mut NavigationStage) -> (Vec<NavSolution>, Progress) {
        let mut v = Vec::new();
        let p = st.process(&mut |s| v.push(*s)).unwrap();
        (v, p)
    }

    #[test]
    fn buffers_until_the_command_and_starts_exactly_there() {
        let mut st = NavigationStage::new(NavigationOptions::default());
        for k in 0..10 {
            st.push_attitude(sample(k, 9.8));
        }
        let (out, p) = collect(&mut st);
        assert!(out.is_empty());
        assert_eq!(p, Progress::Waiting);
        st.on_command(&command(4));
        let (out, _) = collect(&mut st);
        let seqs: Vec<u64> = out.iter().map(|s| s.header.imu_seq).collect();
        assert_eq!(seqs, (4..10).collect::<Vec<_>>());
        assert!(out.iter().all(|s| s.flags & NAV_HEIGHT_HELD != 0));
        // Held height: exactly the commanded one.
        assert_eq!(out[5].height, 100.0);
        assert!((out[0].lat - 0.8).abs() < 1e-9);
        // End of stream: passed on one past the last.
        let mut eos = sample(10, 0.0);
        eos.header.flags = HEADER_END_OF_STREAM;
        st.push_attitude(eos);
        let (out, p) = collect(&mut st);
        assert_eq!(p, Progress::Finished);
        assert_eq!(out.len(), 1);
        assert!(out[0].header.is_end_of_stream());
        assert_eq!(out[0].header.imu_seq, 10);
    }

    #[test]
    fn baro_watermark_holds_samples_until_later_aiding() {
        let mut st = NavigationStage::new(NavigationOptions {
            baro: true,
            ..Default::default()
        });
        st.on_command(&command(0));
        for k in 0..4 {
            st.push_attitude(sample(k, 9.8));
        }
        // No aiding yet: sample 0 is held.
        let (out, p) = collect(&mut st);
        assert!(out.is_empty());
        assert_eq!(p, Progress::NeedAiding { imu_seq: 0 });
        // Aiding at the time of sample 1 (t = 10 ms): releases sample 0 only.
        st.push_aiding(aiding(10_000_000, 100.0));
        let (out, p) = collect(&mut st);
        assert_eq!(out.len(), 1);
        assert_eq!(p, Progress::NeedAiding { imu_seq: 1 });
        // Not yet applied to sample 0 (its time 5 ms < 10 ms): height held.
        assert!(out[0].flags & NAV_HEIGHT_HELD != 0);
        // Aiding end: everything released; sample 1 applies the 10 ms aiding first.
        st.push_aiding(HeightAiding {
            header: Header {
                flags: HEADER_END_OF_STREAM,
                ..Header::default()
            },
            ..Default::default()
        });
        let (out, p) = collect(&mut st);
        assert_eq!(p, Progress::Waiting);
        assert_eq!(out.len(), 3);
        assert!(out[0].flags & NAV_HEIGHT_AIDED != 0);
    }

    fn cut(mut s: AttitudeSample) -> AttitudeSample {
        s.header.flags |= HEADER_CUT;
        s
    }

    fn aiding_seq(k: u64, h: f64) -> HeightAiding {
        let mut a = aiding((k as i64 + 1) * 5_000_000, h);
        a.header.stream_seq = k / 10;
        a.header.imu_seq = k;
        a
    }

    #[test]
    fn a_checkpoint_resumes_bit_exactly_and_republishes_the_last_solutions() {
        let opts = NavigationOptions {
            baro: true,
            republish: 8,
            ..Default::default()
        };
        // Samples 0 … 59, cuts at 20 and 40; aiding every 10 samples, 0.5 m high, at the
        // samples' times (so the one at a cut's time is consumed with it).
        let samples: Vec<AttitudeSample> = (0..60)
            .map(|k| {
                let s = sample(k, 9.81);
                if k % 20 == 0 { cut(s) } else { s }
            })
            .collect();
        let aids: Vec<HeightAiding> = (0..70).step_by(10).map(|k| aiding_seq(k, 100.5)).collect();
        let mut a = NavigationStage::new(opts);
        a.on_command(&command(0));
        for s in &samples {
            a.push_attitude(*s);
        }
        for x in &aids {
            a.push_aiding(*x);
        }
        let mut full = Vec::new();
        let mut cps = Vec::new();
        loop {
            let (out, p) = collect(&mut a);
            full.extend(out);
            match p {
                Progress::Cut { input } => {
                    let bytes = ins_runtime::checkpoint::to_bytes(&a.checkpoint()).unwrap();
                    cps.push((input.imu_seq, bytes, a.aiding_resume_position()));
                }
                _ => break,
            }
        }
        assert_eq!(full.len(), 60);
        assert_eq!(cps.iter().map(|c| c.0).collect::<Vec<_>>(), [0, 20, 40]);
        assert!(full.iter().all(|s| s.flags & NAV_HEIGHT_AIDED != 0));
        assert_eq!(full[20].header.flags & HEADER_CUT, HEADER_CUT);
        assert_eq!(full[21].header.flags & HEADER_CUT, 0);
        for (k, bytes, aiding_at) in &cps[1..] {
            let cp: NavigationCheckpoint =
                ins_runtime::checkpoint::from_bytes(bytes, "test").unwrap();
            let mut b = NavigationStage::from_checkpoint(opts, &cp).unwrap();
            // The aiding consumed is the one at the cut's time; the rest comes again.
            assert_eq!(*aiding_at, Some(k / 10));
            let again = b.republished();
            let k = *k as usize;
            assert_eq!(again.len(), 8);
            for (x, y) in again.iter().zip(&full[k - 7..=k]) {
                assert_eq!(format!("{x:?}"), format!("{y:?}"));
            }
            for s in &samples[k + 1..] {
                b.push_attitude(*s);
            }
            for x in aids
                .iter()
                .filter(|x| Some(x.header.stream_seq) > *aiding_at)
            {
                b.push_aiding(*x);
            }
            let mut out = Vec::new();
            while let Progress::Cut { .. } = b.process(&mut |s| out.push(*s)).unwrap() {}
            assert_eq!(out.len(), 59 - k);
            for (x, y) in out.iter().zip(&full[k + 1..]) {
                assert_eq!(format!("{x:?}"), format!("{y:?}"));
            }
        }
        // Other options than the predecessor's are refused.
        let cp: NavigationCheckpoint =
            ins_runtime::checkpoint::from_bytes(&cps[1].1, "test").unwrap();
        assert!(NavigationStage::from_checkpoint(NavigationOptions::default(), &cp).is_err());
    }

    #[test]
    fn without_the_samples_from_the_start_it_starts_later_flagged_degraded() {
        let mut b = NavigationStage::new(NavigationOptions::default());
        b.on_command(&command(0));
        for k in 12..20 {
            b.push_attitude(sample(k, 9.81));
        }
        let (out, p) = collect(&mut b);
        assert!(out.is_empty());
        assert_eq!(p, Progress::NeedStart { imu_seq: 12 });
        b.start_at_first_sample();
        let (out, _) = collect(&mut b);
        assert_eq!(out.len(), 8);
        assert_eq!(out[0].header.imu_seq, 12);
        assert_ne!(out[0].flags & NAV_INPUT_DEGRADED, 0);
        assert_eq!(out[1].flags & NAV_INPUT_DEGRADED, 0);
        assert!((out[0].lat - 0.8).abs() < 1e-9);
        // A gap is flagged too, and a failed step is counted as excluded.
        b.push_attitude(sample(22, 9.81));
        let mut bad = sample(23, 9.81);
        bad.dt = 0.0;
        b.push_attitude(bad);
        let (out, _) = collect(&mut b);
        assert_eq!(out.len(), 1);
        assert_ne!(out[0].flags & NAV_INPUT_DEGRADED, 0);
        assert_eq!(b.take_excluded(), 1);
        assert_eq!(b.take_errors(), 1);
    }
}
