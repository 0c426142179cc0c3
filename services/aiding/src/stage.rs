//! The aiding stage's logic without IPC: what the `ins-aiding` process does with what its
//! inputs deliver, as a plain value that is its whole state (and checkpoint) between samples.
//!
//! Inputs, per IMU sample k from the Navigate command's start s on: the navigation solution
//! of k (`ins/v1/navigation/solution`, corrected up to k), the calibration's corrected
//! increments of k (`ins/v1/imu/corrected`: compensated here with the sensor estimates the
//! attitude stage has applied by k), and the GNSS fixes published before k
//! (`ins/v1/aiding/gnss`; sample k is processed only once the fixes are known past it).
//! Output (`ins/v1/aiding/correction`): after sample k, the filter's correction for k + D if
//! it has one, and every [`PROMISE_EVERY`] samples the promise that nothing else applies up
//! to k + D, with the status (σ, aided/coasting/stationary).
//!
//! Measurements at sample k: each fix published before k, at the end of k's interval, its
//! position moved forward by its own velocity over the time since its time of validity
//! (the lever arm is the filter's); its velocity; ZUPT and ZARU while the stationary
//! detector holds (every [`StageConfig::zupt_every`] samples); the non-holonomic constraint
//! while the solution moves faster than [`StageConfig::nhc_min_speed_mps`].

use std::collections::VecDeque;

use ins_messages::{
    AIDING_AIDED, AIDING_COASTING, AIDING_ON, AIDING_STATIONARY, AidingCorrection,
    CORRECTION_APPLY, CorrectedImu, GNSS_HAS_SIGMA, GNSS_HAS_VELOCITY, GNSS_HAS_VELOCITY_SIGMA,
    GNSS_QUALITY_DGPS, GNSS_QUALITY_FIXED, GNSS_QUALITY_FLOAT, GnssFix, HEADER_CUT,
    HEADER_END_OF_STREAM, Header, ModeCommand, NavSolution,
};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::correction::{ImuCompensation, NavPoint};
use crate::measurement::GnssQuality;
use crate::state::Correction;
use crate::{AidedFilter, ConfigError};

/// Samples between two promises (`valid_through`) when there is no correction to publish.
pub const PROMISE_EVERY: u64 = 8;

/// How long without a GNSS measurement counts as coasting [s].
pub const COASTING_AFTER_S: f64 = 1.5;

/// The whole configuration of the stage (the `--config` JSON): the drive configuration of
/// [`crate::drive`] (filter, ZUPT/ZARU, NHC, GNSS velocity timing, clock tracking); its
/// `strapdown`, `frame_rate_lag`, `alignment`, `vertical`, `outages` belong to the other
/// stages and the driver and are not used here.
pub type AidingConfig = crate::drive::DriveConfig;

/// What the stage waits for after [`AidingLogic::process`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Progress {
    /// More input is needed.
    Waiting,
    /// Sample `imu_seq` waits until the GNSS fixes are known past it.
    NeedGnss {
        /// The held sample.
        imu_seq: u64,
    },
    /// The cut sample with this header (of the navigation input) was handled: checkpoint
    /// now, then call `process` again.
    Cut {
        /// The header of the solution.
        input: Header,
    },
    /// The navigation stream ended; the end of the corrections was handed out.
    Finished,
}

/// Counts for the run's summary.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StageCounts {
    /// Fixes received.
    pub fixes: u64,
    /// Corrections published.
    pub corrections: u64,
    /// Longest time without a GNSS measurement used [s], and where it started [s].
    pub longest_outage_s: f64,
    /// Start of the longest outage (sample time) [s].
    pub longest_outage_from_s: f64,
    /// Samples that failed the filter (counted, not reflected).
    pub failed: u64,
}

/// The running part, from the Navigate command on.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Running {
    start: u64,
    core: crate::drive::aiding::AidingStage,
    /// The compensation the attitude stage applies: initial estimates plus every correction
    /// due before the sample.
    compensation: ImuCompensation,
    /// Corrections published and not yet folded into `compensation`.
    published: VecDeque<(u64, Correction)>,
    last_gnss_t: Option<f64>,
    last_promise: Option<u64>,
}

/// The stage's logic and whole state.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AidingLogic {
    config: AidingConfig,
    running: Option<Running>,
    #[serde(skip)]
    nav: VecDeque<NavSolution>,
    #[serde(skip)]
    imu: VecDeque<CorrectedImu>,
    #[serde(skip)]
    fixes: VecDeque<GnssFix>,
    /// Stream positions of the last items consumed, for a successor's inputs.
    imu_consumed: Option<(u64, u64)>,
    gnss_consumed: Option<u64>,
    gnss_ended: bool,
    counts: StageCounts,
}

fn quat(a: &[f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::new_normalize(Quaternion::new(a[0], a[1], a[2], a[3]))
}

fn quality(q: u32) -> GnssQuality {
    if q == GNSS_QUALITY_FIXED {
        GnssQuality::Fixed
    } else if q == GNSS_QUALITY_FLOAT {
        GnssQuality::Float
    } else if q == GNSS_QUALITY_DGPS {
        GnssQuality::Dgps
    } else {
        GnssQuality::Single
    }
}

impl AidingLogic {
    /// A stage that has seen nothing yet.
    pub fn new(config: AidingConfig) -> Result<Self, ConfigError> {
        config.filter.validate()?;
        Ok(AidingLogic {
            config,
            running: None,
            nav: VecDeque::new(),
            imu: VecDeque::new(),
            fixes: VecDeque::new(),
            imu_consumed: None,
            gnss_consumed: None,
            gnss_ended: false,
            counts: StageCounts::default(),
        })
    }

    /// Checks that a restored state belongs to this configuration.
    pub fn check_resumes(&self, fresh: &AidingLogic) -> Result<(), String> {
        if self.config != fresh.config {
            return Err("it was made with another aiding configuration".into());
        }
        Ok(())
    }

    /// The configuration.
    pub fn config(&self) -> &AidingConfig {
        &self.config
    }

    /// Counts so far.
    pub fn counts(&self) -> &StageCounts {
        &self.counts
    }

    /// The filter, once navigating.
    pub fn filter(&self) -> Option<&AidedFilter> {
        self.running.as_ref().map(|r| r.core.filter())
    }

    /// Where a successor's corrected-IMU input resumes: (imu_seq, stream_seq) of the last
    /// sample consumed.
    pub fn imu_resume_position(&self) -> Option<(u64, u64)> {
        self.imu_consumed
    }

    /// Where a successor's GNSS input resumes (`stream_seq` of the last fix consumed).
    pub fn gnss_resume_position(&self) -> Option<u64> {
        self.gnss_consumed
    }

    /// A mode command: the first Navigate with an initial state starts the filter there.
    pub fn on_command(&mut self, cmd: &ModeCommand) -> Result<(), ConfigError> {
        if self.running.is_some() {
            return Ok(());
        }
        let Some(start) = ins_navigate_start(cmd) else {
            return Ok(());
        };
        let start_state = aligned_start(cmd, start, &self.config);
        let core = crate::drive::aiding::AidingStage::new(&self.config, &start_state)?;
        self.running = Some(Running {
            start,
            core,
            compensation: start_state.compensation,
            published: VecDeque::new(),
            last_gnss_t: None,
            last_promise: None,
        });
        Ok(())
    }

    /// Buffers a navigation solution.
    pub fn push_navigation(&mut self, s: NavSolution) {
        self.nav.push_back(s);
    }

    /// Corrected samples buffered.
    pub fn imu_buffered(&self) -> usize {
        self.imu.len()
    }

    /// Buffers a corrected IMU sample.
    pub fn push_imu(&mut self, s: CorrectedImu) {
        self.imu.push_back(s);
    }

    /// Buffers a GNSS fix (or their end).
    pub fn push_fix(&mut self, f: GnssFix) {
        self.fixes.push_back(f);
    }

    /// Processes every buffered solution it can, handing out what to publish.
    pub fn process(
        &mut self,
        out: &mut dyn FnMut(&AidingCorrection),
    ) -> Result<Progress, crate::StepError> {
        while let Some(&sol) = self.nav.front() {
            let k = sol.header.imu_seq;
            if sol.header.is_end_of_stream() {
                self.nav.pop_front();
                out(&AidingCorrection {
                    header: Header {
                        imu_seq: k,
                        sensor_time_ns: sol.header.sensor_time_ns,
                        flags: HEADER_END_OF_STREAM,
                        ..Header::default()
                    },
                    ..AidingCorrection::default()
                });
                return Ok(Progress::Finished);
            }
            let Some(start) = self.running.as_ref().map(|r| r.start) else {
                return Ok(Progress::Waiting);
            };
            if k < start {
                self.nav.pop_front();
                continue;
            }
            // The corrected sample of k.
            while self.imu.front().is_some_and(|s| s.header.imu_seq < k) {
                self.imu.pop_front();
            }
            let Some(&imu) = self.imu.front() else {
                return Ok(Progress::Waiting);
            };
            if imu.header.imu_seq != k {
                // A sample the navigation skipped: none to pair with it.
                self.nav.pop_front();
                continue;
            }
            if !self.fixes_known_past(k) {
                return Ok(Progress::NeedGnss { imu_seq: k });
            }
            self.nav.pop_front();
            self.imu.pop_front();
            self.imu_consumed = Some((imu.header.imu_seq, imu.header.stream_seq));
            self.step(&sol, &imu, out);
            if sol.header.flags & HEADER_CUT != 0 {
                return Ok(Progress::Cut { input: sol.header });
            }
        }
        Ok(Progress::Waiting)
    }

    /// Whether the fixes of sample `k` are all there: a fix (or the end) published after it.
    fn fixes_known_past(&self, k: u64) -> bool {
        self.gnss_ended
            || self
                .fixes
                .iter()
                .any(|f| f.header.is_end_of_stream() || f.header.imu_seq > k)
    }

    /// Hands the fixes published before sample `k` to the filter's stage; whether any.
    fn take_fixes(&mut self, k: u64) -> bool {
        let mut any = false;
        while let Some(f) = self.fixes.front().copied() {
            if f.header.is_end_of_stream() {
                self.fixes.pop_front();
                self.gnss_consumed = Some(f.header.stream_seq);
                self.gnss_ended = true;
                continue;
            }
            if f.header.imu_seq > k {
                break;
            }
            self.fixes.pop_front();
            self.gnss_consumed = Some(f.header.stream_seq);
            if f.flags & ins_messages::GNSS_MARK != 0 {
                continue;
            }
            self.counts.fixes += 1;
            if let Some(run) = self.running.as_mut() {
                run.core.push_fix(&epoch(&f), true);
                any = true;
            }
        }
        any
    }

    fn step(
        &mut self,
        sol: &NavSolution,
        imu: &CorrectedImu,
        out: &mut dyn FnMut(&AidingCorrection),
    ) {
        let k = sol.header.imu_seq;
        self.take_fixes(k);
        let t_k = sol.header.sensor_time_ns as f64 * 1e-9;
        let lag = self.config.filter.feedback_lag;
        let run = self.running.as_mut().expect("running");
        // The compensation in force for sample k: every correction due before it.
        while run.published.front().is_some_and(|(a, _)| *a < k) {
            let (_, c) = run.published.pop_front().expect("front");
            run.compensation.accumulate(&c);
        }
        let (dtheta, dv) =
            run.compensation
                .compensate(&Vector3::from(imu.dtheta), &Vector3::from(imu.dv), imu.dt);
        let nav = NavPoint {
            t: t_k,
            imu_seq: k,
            dt: imu.dt,
            lat: sol.lat,
            lon: sol.lon,
            h: sol.height,
            v_enu: Vector3::from(sol.vel_enu),
            q_bn: quat(&sol.q_bn),
            f_b: dv / imu.dt,
            omega_b: dtheta / imu.dt,
        };
        // The mechanization's velocity change over the sample (local level: ENU).
        let dv_enu = ins_stagekit::state::decode(sol)
            .map_or(Vector3::zeros(), |s| Vector3::from(s.prev_dv_n));
        let sample = crate::drive::aiding::NavSample {
            nav,
            t_ns: sol.header.sensor_time_ns,
            dv_enu,
        };
        let feedback = match run.core.step(&sample) {
            Ok(f) => f,
            Err(e) => {
                self.counts.failed += 1;
                tracing::warn!(imu_seq = k, "aiding step failed: {e}");
                None
            }
        };
        let filter = run.core.filter();
        let used_gnss = filter
            .outcomes()
            .iter()
            .any(|o| matches!(o, crate::UpdateOutcome::Accepted { .. }))
            && !run.core.matched().is_empty();
        if used_gnss {
            if let Some(last) = run.last_gnss_t {
                let gap = t_k - last;
                if gap > self.counts.longest_outage_s {
                    self.counts.longest_outage_s = gap;
                    self.counts.longest_outage_from_s = last;
                }
            }
            run.last_gnss_t = Some(t_k);
        }
        let coasting = run.last_gnss_t.map_or(f64::INFINITY, |t| t_k - t);
        let mut status = AIDING_ON;
        status |= if coasting <= COASTING_AFTER_S {
            AIDING_AIDED
        } else {
            AIDING_COASTING
        };
        if run.core.is_stationary() {
            status |= AIDING_STATIONARY;
        }
        let promise = k + lag;
        let mut item = AidingCorrection {
            header: Header {
                imu_seq: promise,
                sensor_time_ns: sol.header.sensor_time_ns,
                origin_mono_ns: sol.header.origin_mono_ns,
                ..Header::default()
            },
            computed_at: k,
            valid_through: promise,
            status,
            sigma_enu: filter.filter().sigma_enu(),
            sigma_heading: filter.filter().heading_sigma(),
            coasting_s: if coasting.is_finite() { coasting } else { 0.0 },
            ..AidingCorrection::default()
        };
        if let Some(fb) = feedback {
            let c = fb.correction;
            item.header.imu_seq = fb.apply_at_seq;
            item.flags = CORRECTION_APPLY;
            item.dr_enu = c.dr_enu.into();
            item.dv_enu = c.dv_enu.into();
            item.phi = c.phi.into();
            item.gyro_bias = c.gyro_bias.into();
            item.accel_bias = c.accel_bias.into();
            item.gyro_scale = c.gyro_scale.into();
            item.accel_scale = c.accel_scale.into();
            run.published.push_back((fb.apply_at_seq, c));
            self.counts.corrections += 1;
        } else if run
            .last_promise
            .is_some_and(|p| promise < p + PROMISE_EVERY)
        {
            return;
        }
        run.last_promise = Some(promise);
        out(&item);
    }
}

/// A wire fix as the filter's stage takes it.
fn epoch(f: &GnssFix) -> crate::drive::GnssEpoch {
    let has = |flag| f.flags & flag != 0;
    crate::drive::GnssEpoch {
        t_ns: f.header.sensor_time_ns,
        lat: f.lat,
        lon: f.lon,
        h: f.height,
        sigma_enu: if has(GNSS_HAS_SIGMA) {
            f.sigma_enu
        } else {
            [10.0; 3]
        },
        velocity: has(GNSS_HAS_VELOCITY).then(|| crate::drive::EpochVelocity {
            v_enu: f.vel_enu,
            sigma_enu: if has(GNSS_HAS_VELOCITY_SIGMA) {
                f.sigma_vel_enu
            } else {
                [0.1; 3]
            },
        }),
        quality: quality(f.quality),
    }
}

/// The alignment's hand-over as the Navigate command carries it: the state, the initial
/// compensation and the σ's (zero: the configuration's).
fn aligned_start(
    cmd: &ModeCommand,
    start: u64,
    config: &AidingConfig,
) -> crate::drive::align::AlignedStart {
    let q = quat(&cmd.q_bn);
    let b = cmd.sensor_bias;
    let or = |v: f64, d: f64| if v > 0.0 { v } else { d };
    let init = config.filter.initial;
    let pick = |given: [f64; 3], default: [f64; 3]| {
        [
            or(given[0], default[0]),
            or(given[1], default[1]),
            or(given[2], default[2]),
        ]
    };
    let e = ins_navmath::Euler::from_quat(&q);
    let g = config
        .filter
        .ellipsoid
        .normal_gravity(cmd.position[0], cmd.position[2]);
    let f_mean = q.inverse() * Vector3::new(0.0, 0.0, g);
    let noise = config.filter.noise;
    crate::drive::align::AlignedStart {
        seq: start.saturating_sub(1),
        t_ns: cmd.header.sensor_time_ns,
        lat: cmd.position[0],
        lon: cmd.position[1],
        h: cmd.position[2],
        v_enu: Vector3::from(cmd.vel_enu),
        q_bn: q,
        compensation: ImuCompensation {
            gyro_bias: Vector3::new(b[0], b[1], b[2]),
            accel_bias: Vector3::new(b[3], b[4], b[5]),
            ..ImuCompensation::default()
        },
        sigma: crate::drive::align::StartSigmas {
            position_enu: pick(cmd.sigma_position, init.position_enu),
            velocity_enu: pick(cmd.sigma_velocity, init.velocity_enu),
            tilt: or(
                cmd.sigma_attitude[0].max(cmd.sigma_attitude[1]),
                init.attitude_enu[0],
            ),
            heading: or(cmd.sigma_attitude[2], init.attitude_enu[2]),
            gyro_bias: or(cmd.sigma_sensor[0], noise.gyro_bias_initial),
            accel_bias_vertical: or(cmd.sigma_sensor[1], noise.accel_bias_initial),
        },
        leveling: if cmd.rest[3..].iter().any(|x| *x != 0.0) {
            let r = cmd.rest;
            crate::drive::align::Leveling {
                roll: r[0],
                pitch: r[1],
                heading: r[2],
                rest_s: 0.0,
                t_ns: cmd.header.sensor_time_ns,
                f_mean: [r[3], r[4], r[5]],
                omega_mean: [0.0; 3],
            }
        } else {
            crate::drive::align::Leveling {
                roll: e.roll,
                pitch: e.pitch,
                heading: e.heading,
                rest_s: 0.0,
                t_ns: cmd.header.sensor_time_ns,
                f_mean: f_mean.into(),
                omega_mean: [0.0; 3],
            }
        },
        fix_t_ns: cmd.header.sensor_time_ns,
        fix_speed: Vector3::from(cmd.vel_enu).xy().norm(),
    }
}

/// The start of a Navigate command with an initial state.
fn ins_navigate_start(cmd: &ModeCommand) -> Option<u64> {
    (ins_messages::Mode::from_wire(cmd.mode) == Some(ins_messages::Mode::Navigate)
        && cmd.flags & ins_messages::CMD_HAS_INITIAL_STATE != 0)
        .then_some(cmd.header.imu_seq)
}
