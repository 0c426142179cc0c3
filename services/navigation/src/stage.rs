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
//! - On a restart it resumes bit-exactly from the last `NavSolution` (history 1) when the
//!   mode in force is Navigate, flags `NAV_RESTORED` and skips samples already covered; a gap
//!   in the attitude sequence is flagged `NAV_INPUT_DEGRADED`.

use std::collections::VecDeque;

use ins_messages::{
    AttitudeSample, HEADER_END_OF_STREAM, HEADER_STREAM_ERROR, Header, HeightAiding, Mode,
    ModeCommand, NAV_HEIGHT_AIDED, NAV_HEIGHT_HELD, NAV_INPUT_DEGRADED, NAV_RESTORED, NavSolution,
};
use ins_navmath::{HeightMode, NavigationUpdate, StrapdownConfig};
use nalgebra::Vector3;

pub use ins_stagekit::StageError;
use ins_stagekit::{NavigateStart as Start, quat, state};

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
}

impl Default for NavigationOptions {
    fn default() -> Self {
        NavigationOptions {
            config: StrapdownConfig::default(),
            baro: false,
            buffer_capacity: 16384,
            aiding_capacity: 4096,
        }
    }
}

/// What the stage waits for after [`NavigationStage::process`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    /// Nothing to do until more input (or the Navigate command) arrives.
    Waiting,
    /// Attitude sample `imu_seq` waits for an aiding sample later than it (or the aiding end).
    NeedAiding {
        /// The held sample.
        imu_seq: u64,
    },
    /// The first sample after the start is later than the commanded start: this is a
    /// restarted stage, and it waits for its last solution to resume from. The process gives
    /// up after a bound with [`NavigationStage::start_without_restore`].
    NeedRestore {
        /// The first sample available.
        imu_seq: u64,
    },
    /// The end of the attitude stream was handled; the end-of-stream sample was handed out.
    Finished,
}

/// The navigation stage: a plain struct fed with the inputs' samples.
#[derive(Debug)]
pub struct NavigationStage {
    opts: NavigationOptions,
    attitude: VecDeque<AttitudeSample>,
    aiding: VecDeque<HeightAiding>,
    aiding_ended: bool,
    start: Option<Start>,
    nav: Option<NavigationUpdate>,
    last_seq: Option<u64>,
    restore: Option<NavSolution>,
    flag_restored: bool,
    flag_degraded: bool,
    errors: u64,
    logged_bad_sample: bool,
    logged_bad_aiding: bool,
    dropped_aiding: u64,
}

impl NavigationStage {
    /// A stage that has seen nothing yet.
    pub fn new(opts: NavigationOptions) -> Self {
        NavigationStage {
            opts,
            attitude: VecDeque::with_capacity(opts.buffer_capacity),
            aiding: VecDeque::with_capacity(opts.aiding_capacity),
            aiding_ended: false,
            start: None,
            nav: None,
            last_seq: None,
            restore: None,
            flag_restored: false,
            flag_degraded: false,
            errors: 0,
            logged_bad_sample: false,
            logged_bad_aiding: false,
            dropped_aiding: 0,
        }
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
            self.aiding.pop_front();
            self.dropped_aiding += 1;
        }
        self.aiding.push_back(a);
    }

    /// Takes a mode command: the first Navigate command with an initial state starts the
    /// stage at its `header.imu_seq`; others are ignored (the stage navigates until its input
    /// ends).
    pub fn on_command(&mut self, cmd: &ModeCommand) {
        if self.start.is_none() {
            self.start = Start::from_command(cmd);
        }
    }

    /// Offers the last solution of a previous instance (history of the own topic) to resume
    /// from.
    pub fn offer_restore(&mut self, sol: NavSolution) {
        if !sol.header.is_end_of_stream() && state::decode(&sol).is_some() {
            self.restore = Some(sol);
        }
    }

    /// Starts from the command's state at the first available sample although it is later than
    /// the commanded start (no solution to resume from came); the solutions are flagged
    /// `NAV_INPUT_DEGRADED`.
    pub fn start_without_restore(&mut self) {
        if let (Some(start), Some(first)) = (self.start.as_mut(), self.attitude.front()) {
            start.imu_seq = first.header.imu_seq;
            self.flag_degraded = true;
        }
    }

    /// Errors counted since the last call (bad samples, refused aiding).
    pub fn take_errors(&mut self) -> u64 {
        std::mem::take(&mut self.errors)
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
    /// end-of-stream sample) to `out`.
    pub fn process(&mut self, out: &mut dyn FnMut(&NavSolution)) -> Result<Progress, StageError> {
        while let Some(&s) = self.attitude.front() {
            let seq = s.header.imu_seq;
            if s.header.is_end_of_stream() {
                self.attitude.pop_front();
                let eos = NavSolution {
                    header: Header {
                        imu_seq: seq,
                        sensor_time_ns: s.header.sensor_time_ns,
                        origin_mono_ns: s.header.origin_mono_ns,
                        flags: HEADER_END_OF_STREAM | (s.header.flags & HEADER_STREAM_ERROR),
                        ..Header::default()
                    },
                    mode: s.mode,
                    ..NavSolution::default()
                };
                out(&eos);
                return Ok(Progress::Finished);
            }
            let Some(start) = self.start else {
                return Ok(Progress::Waiting);
            };
            if seq < start.imu_seq || self.last_seq.is_some_and(|l| seq <= l) {
                self.attitude.pop_front();
                continue;
            }
            if self.nav.is_none() {
                if seq > start.imu_seq {
                    // Restarted: resume from the last solution if it covers the start.
                    match self.restore.take() {
                        Some(sol) if sol.header.imu_seq >= start.imu_seq => {
                            let st = state::decode(&sol).expect("checked when offered");
                            self.nav = Some(NavigationUpdate::from_state(self.opts.config, st));
                            self.last_seq = Some(sol.header.imu_seq);
                            self.flag_restored = true;
                            tracing::info!(
                                imu_seq = sol.header.imu_seq,
                                "resumed from the last navigation solution"
                            );
                            continue;
                        }
                        _ => return Ok(Progress::NeedRestore { imu_seq: seq }),
                    }
                }
                let mut init = start.init;
                init.t = s.header.sensor_time_ns as f64 * 1e-9 - s.dt;
                match NavigationUpdate::new(self.opts.config, &init) {
                    Ok(n) => self.nav = Some(n),
                    Err(source) => {
                        return Err(StageError::BadInitialState {
                            command_id: start.command_id,
                            imu_seq: start.imu_seq,
                            source,
                        });
                    }
                }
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
            let nav = self.nav.as_mut().expect("started above");
            while let Some(a) = self.aiding.front() {
                if a.header.sensor_time_ns > t_k {
                    break;
                }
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
                self.aiding.pop_front();
            }
            if self.last_seq.is_some_and(|l| seq > l + 1) {
                self.flag_degraded = true;
            }
            if let Err(e) = nav.step(Vector3::from(s.dv_n), s.dt) {
                self.errors += 1;
                self.flag_degraded = true;
                if !self.logged_bad_sample {
                    self.logged_bad_sample = true;
                    tracing::warn!(imu_seq = seq, "attitude sample skipped: {e} (logged once)");
                }
                continue;
            }
            self.last_seq = Some(seq);
            let q_nav = quat(&s.q_bn);
            let q_enu = nav.attitude_to_enu(&q_nav);
            let e = nav.euler_of(&q_nav);
            let mut flags = match nav.height_mode() {
                HeightMode::Held => NAV_HEIGHT_HELD,
                HeightMode::Aided => NAV_HEIGHT_AIDED,
            };
            if std::mem::take(&mut self.flag_restored) {
                flags |= NAV_RESTORED;
            }
            if std::mem::take(&mut self.flag_degraded) {
                flags |= NAV_INPUT_DEGRADED;
            }
            let mut sol = NavSolution {
                header: Header {
                    imu_seq: seq,
                    sensor_time_ns: t_k,
                    origin_mono_ns: s.header.origin_mono_ns,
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
                flags,
                ..NavSolution::default()
            };
            state::encode(nav.state(), &mut sol);
            out(&sol);
        }
        Ok(Progress::Waiting)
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

    #[test]
    fn restart_resumes_bit_exactly_and_flags_gaps() {
        let mut a = NavigationStage::new(NavigationOptions::default());
        a.on_command(&command(0));
        for k in 0..20 {
            a.push_attitude(sample(k, 9.81));
        }
        let (full, _) = collect(&mut a);
        // A restarted stage that sees samples 12.. and the solution of sample 9.
        let mut b = NavigationStage::new(NavigationOptions::default());
        b.on_command(&command(0));
        for k in 12..20 {
            b.push_attitude(sample(k, 9.81));
        }
        let (out, p) = collect(&mut b);
        assert!(out.is_empty());
        assert_eq!(p, Progress::NeedRestore { imu_seq: 12 });
        b.offer_restore(full[9]);
        let (out, _) = collect(&mut b);
        assert_eq!(out[0].header.imu_seq, 12);
        assert_ne!(out[0].flags & NAV_RESTORED, 0);
        assert_ne!(out[0].flags & NAV_INPUT_DEGRADED, 0);
        assert_eq!(out[1].flags & (NAV_RESTORED | NAV_INPUT_DEGRADED), 0);
        // Same state afterwards as an uninterrupted run fed the same samples from 10 on.
        let mut c = NavigationStage::new(NavigationOptions::default());
        c.on_command(&command(0));
        c.offer_restore(full[9]);
        for k in 12..20 {
            c.push_attitude(sample(k, 9.81));
        }
        let (out_c, _) = collect(&mut c);
        assert_eq!(out.last().unwrap().state, out_c.last().unwrap().state);
        // And a restart covering everything: samples ≤ the restored one are skipped.
        let mut d = NavigationStage::new(NavigationOptions::default());
        d.on_command(&command(0));
        d.offer_restore(full[15]);
        for k in 14..20 {
            d.push_attitude(sample(k, 9.81));
        }
        let (out_d, _) = collect(&mut d);
        assert_eq!(out_d[0].header.imu_seq, 16);
        assert_eq!(out_d.last().unwrap().state, full[19].state);
    }
}
