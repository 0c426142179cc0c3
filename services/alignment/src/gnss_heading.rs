//! Alignment of a unit that cannot gyrocompass (launch-file name `"gnss"`): heading from GNSS
//! motion (ALGORITHMS.md "Aiding", the last item), by `ins_aiding::drive::align`'s
//! [`MotionAlignment`]: leveling over the last rest (its detector sized for an idling engine,
//! a guard before the motion), the gyro bias and the accelerometer bias along the vertical
//! from the same samples, the attitude integrated through the first motion, and the heading
//! from the course over ground of the first fix faster than the threshold, with 1σ = σ_v /
//! speed and a floor.
//!
//! In the mode sequence: [`Phase::CoarseLeveling`] reports the level in use (converged after
//! the configured time), [`Phase::GnssHeading`] until the start. From the start on, a
//! strapdown navigation (local level) runs on to the checkpoint where the supervisor switches
//! to Navigate, whose command carries the state then ([`AlignmentReport::nav`]), the sensor
//! bias estimates and the σ's. A fix is handed over with the IMU sample it precedes (the
//! driver interleaves them so): the fixes valid in that sample's interval.

use ins_aiding::drive::align::{AlignedStart, MotionAlignment};
use ins_aiding::drive::{DriveConfig, EpochVelocity, GnssEpoch, ImuSample};
use ins_aiding::{GnssQuality, ImuCompensation};
use ins_imu::ImuRecord;
use ins_navmath::rotation::Euler;
use ins_navmath::{InitialState, NavState, Strapdown, StrapdownConfig};
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::{AlignedNav, AlignmentConfig, AlignmentReport, FineAligner, Phase, PhaseError, Site};

/// A GNSS fix as the aligner takes it (time of validity on the IMU's scale).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeadingFix {
    /// Time of validity [ns].
    pub t_ns: i64,
    /// Latitude, longitude [rad], height [m] of the antenna.
    pub position: [f64; 3],
    /// Position 1σ East, North, Up [m].
    pub sigma_enu: [f64; 3],
    /// Velocity East, North, Up [m/s], if measured.
    pub vel_enu: Option<[f64; 3]>,
    /// Velocity 1σ East, North, Up [m/s].
    pub sigma_vel_enu: [f64; 3],
    /// The solution's quality.
    pub quality: GnssQuality,
}

/// The aligner (see the module docs).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GnssHeadingAligner {
    site: Site,
    cfg: AlignmentConfig,
    drive: DriveConfig,
    phase: Phase,
    motion: MotionAlignment,
    t: f64,
    t_phase: f64,
    /// Fixes taken and not yet handed over (they precede a sample still to come).
    pending: Vec<HeadingFix>,
    /// The start and the navigation since.
    nav: Option<(AlignedStart, NavState, AlignedNav)>,
}

fn strapdown_config(d: &DriveConfig) -> StrapdownConfig {
    d.strapdown
}

impl GnssHeadingAligner {
    /// A fresh aligner with the aiding stage's configuration `drive` (its alignment, noise,
    /// lever arm and GNSS velocity timing).
    pub fn new(site: Site, cfg: AlignmentConfig, drive: DriveConfig) -> Self {
        let motion = MotionAlignment::new(
            drive.alignment,
            drive.filter.noise,
            drive.filter.ellipsoid,
            drive.filter.gravity,
            Vector3::from(drive.filter.lever_arm_b),
            drive.imu_dt,
        )
        .with_velocity_delay(drive.gnss_velocity_delay_s);
        GnssHeadingAligner {
            site,
            cfg,
            drive,
            phase: Phase::CoarseLeveling,
            motion,
            t: 0.0,
            t_phase: 0.0,
            pending: Vec::new(),
            nav: None,
        }
    }

    /// The site.
    pub fn site(&self) -> &Site {
        &self.site
    }

    /// The configuration.
    pub fn config(&self) -> &AlignmentConfig {
        &self.cfg
    }

    /// Takes a fix; it is handed over with the sample it precedes.
    pub fn on_fix(&mut self, fix: HeadingFix) {
        if self.nav.is_none() {
            self.pending.push(fix);
        }
    }

    fn report(&self) -> AlignmentReport {
        let (attitude, sigma, nav, bias) = match &self.nav {
            Some((start, state, n)) => {
                let s = &start.sigma;
                let c = &start.compensation;
                (
                    Strapdown::from_state(strapdown_config(&self.drive), *state).q_bn(),
                    [s.tilt, s.tilt, s.heading],
                    Some(*n),
                    [
                        c.gyro_bias.x,
                        c.gyro_bias.y,
                        c.gyro_bias.z,
                        c.accel_bias.x,
                        c.accel_bias.y,
                        c.accel_bias.z,
                    ],
                )
            }
            None => {
                let q = self
                    .motion
                    .level()
                    .map_or(UnitQuaternion::identity(), |l| l.0);
                let tilt = self.drive.alignment.tilt_sigma_floor.max(1e-3);
                (q, [tilt, tilt, std::f64::consts::PI], None, [0.0; 6])
            }
        };
        AlignmentReport {
            t: self.t,
            phase: self.phase,
            attitude,
            euler: Euler::from_quat(&attitude),
            sigma,
            residual_accel: 0.0,
            heading_rate: 0.0,
            time_in_phase: self.t_phase,
            converged: match self.phase {
                Phase::CoarseLeveling => {
                    self.t_phase >= self.cfg.coarse_time_s && self.motion.level().is_some()
                }
                Phase::GnssHeading => self.nav.is_some(),
                _ => false,
            },
            motion: None,
            heading_limitation: None,
            nav,
            sensor_bias: bias,
        }
    }

    fn epoch(f: &HeadingFix) -> GnssEpoch {
        GnssEpoch {
            t_ns: f.t_ns,
            lat: f.position[0],
            lon: f.position[1],
            h: f.position[2],
            sigma_enu: f.sigma_enu,
            velocity: f.vel_enu.map(|v| EpochVelocity {
                v_enu: v,
                sigma_enu: f.sigma_vel_enu,
            }),
            quality: f.quality,
        }
    }

    fn start_navigation(&mut self, start: AlignedStart) {
        let init = InitialState {
            t: start.t_ns as f64 * 1e-9,
            lat: start.lat,
            lon: start.lon,
            h: start.h,
            v_enu: start.v_enu,
            q_bn: start.q_bn,
            wander_angle: 0.0,
        };
        let Ok(strapdown) = Strapdown::new(strapdown_config(&self.drive), &init) else {
            return;
        };
        let aligned = AlignedNav {
            position: [start.lat, start.lon, start.h],
            vel_enu: start.v_enu.into(),
            sigma_position: start.sigma.position_enu,
            sigma_velocity: start.sigma.velocity_enu,
            sigma_sensor: [start.sigma.gyro_bias, start.sigma.accel_bias_vertical],
            rest: {
                let l = &start.leveling;
                [
                    l.roll,
                    l.pitch,
                    l.heading,
                    l.f_mean[0],
                    l.f_mean[1],
                    l.f_mean[2],
                ]
            },
        };
        self.nav = Some((start, *strapdown.state(), aligned));
    }
}

fn compensated(c: &ImuCompensation, s: &ImuRecord) -> (Vector3<f64>, Vector3<f64>) {
    c.compensate(&Vector3::from(s.dtheta), &Vector3::from(s.dv), s.dt)
}

impl FineAligner for GnssHeadingAligner {
    fn name(&self) -> &'static str {
        "gnss"
    }

    fn step(&mut self, s: &ImuRecord) -> AlignmentReport {
        if !(s.dt.is_finite() && s.dt > 0.0) {
            return self.report();
        }
        self.t = s.t();
        self.t_phase += s.dt;
        let config = strapdown_config(&self.drive);
        match self.nav.as_mut() {
            Some((start, state, aligned)) => {
                let (dtheta, dv) = compensated(&start.compensation, s);
                let mut strapdown = Strapdown::from_state(config, *state);
                if strapdown.step(dtheta, dv, s.dt).is_ok() {
                    *state = *strapdown.state();
                    let v = strapdown.v_enu();
                    aligned.position = [strapdown.lat(), strapdown.lon(), strapdown.h()];
                    aligned.vel_enu = [v.x, v.y, v.z];
                }
            }
            None => {
                let fixes: Vec<GnssEpoch> =
                    self.pending.drain(..).map(|f| Self::epoch(&f)).collect();
                let sample = ImuSample {
                    seq: s.seq,
                    t_ns: s.t_ns,
                    dt: s.dt,
                    dtheta: s.dtheta,
                    dv: s.dv,
                };
                let start = self.motion.push(&sample, &fixes);
                // A start counts only once the supervisor asked for the heading.
                if let (Some(start), Phase::GnssHeading) = (start, self.phase) {
                    self.start_navigation(start);
                }
            }
        }
        self.report()
    }

    fn command_phase(&mut self, phase: Phase) -> Result<(), PhaseError> {
        match (self.phase, phase) {
            (_, Phase::CoarseLeveling) => {
                *self = GnssHeadingAligner::new(self.site, self.cfg, self.drive.clone());
                Ok(())
            }
            (Phase::CoarseLeveling, Phase::GnssHeading) => {
                self.phase = Phase::GnssHeading;
                self.t_phase = 0.0;
                Ok(())
            }
            (from, to) if from == to => Ok(()),
            (from, to) => Err(PhaseError::Order { from, to }),
        }
    }

    fn phase(&self) -> Phase {
        self.phase
    }
}
