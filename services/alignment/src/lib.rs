//! ins-alignment: alignment on a stationary base (`ALGORITHMS.md`, lectures 18–20).
//!
//! Phases: coarse leveling (roll and pitch from the mean specific force, with an analytic
//! first heading), fine leveling (third-order feedback loops on the computed frame), and
//! gyrocompassing (the azimuth loop, started from the analytic heading). The algorithm reports
//! after every sample whether its current phase has converged, but never changes phase by
//! itself: the supervisor calls [`FineAligner::command_phase`] from those reports.
//!
//! Two implementations sit behind [`FineAligner`], chosen by name ([`aligner_by_name`]):
//! `"loop"` ([`LoopAligner`], the feedback loops above) and `"kalman"` ([`KalmanAligner`], an
//! error-state Kalman filter with zero-velocity updates in the same phases).
//!
//! A process drives it like this:
//!
//! ```no_run
//! use ins_alignment::{AlignmentConfig, Phase, Site, aligner_by_name};
//! # fn samples() -> Vec<ins_imu::ImuRecord> { Vec::new() }
//! let site = Site::from_degrees(34.246048, 108.909664, 380.0);
//! let mut aligner = aligner_by_name("loop", site, AlignmentConfig::default()).unwrap();
//! for sample in samples() {
//!     let report = aligner.step(&sample);
//!     if report.converged && report.phase == Phase::CoarseLeveling {
//!         aligner.command_phase(Phase::FineLeveling).unwrap();
//!     }
//!     // ... publish `report` ...
//! }
//! ```
//!
//! [`run_default_alignment`] sequences the phases on sample time with the default schedule;
//! tests use it and the supervisor can use it as its reference.
//!
//! The `ins-alignment` process wraps this library: [`process`] (CLI, wiring, checkpoints and
//! restore) over [`logic`] (the stage's whole state as one serializable value, without IPC)
//! over [`sequencer`] (the checkpoint / command protocol as a plain state machine).

mod common;
mod detector;

pub mod gnss_heading;
mod kalman;
pub mod logic;
mod loops;
pub mod process;
pub mod sequencer;

use std::fmt;

use ins_imu::ImuRecord;
use ins_navmath::rotation::Euler;
use nalgebra::UnitQuaternion;

pub use common::{coarse_attitude, naive_average_attitude};
pub use detector::MotionThresholds;
pub use gnss_heading::{GnssHeadingAligner, HeadingFix};
pub use kalman::KalmanAligner;
pub use loops::{LoopAligner, loop_gains};

/// Latitude beyond which gyrocompassing is flagged degraded [rad] (80°).
pub const DEGRADED_LATITUDE: f64 = 80.0 * std::f64::consts::PI / 180.0;
/// Latitude beyond which gyrocompassing is refused [rad] (88°).
pub const REFUSED_LATITUDE: f64 = 88.0 * std::f64::consts::PI / 180.0;

/// The alignment site (known position, zero velocity).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Site {
    /// Geodetic latitude [rad].
    pub latitude: f64,
    /// Longitude [rad] (not used by the stationary alignment; carried for the navigator).
    pub longitude: f64,
    /// Height above the ellipsoid [m].
    pub height: f64,
}

impl Site {
    /// Site from degrees and metres.
    pub fn from_degrees(latitude_deg: f64, longitude_deg: f64, height_m: f64) -> Self {
        Self {
            latitude: latitude_deg.to_radians(),
            longitude: longitude_deg.to_radians(),
            height: height_m,
        }
    }
}

/// Alignment phase (names as in `ALGORITHMS.md` and the `messages` `Mode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Phase {
    /// Roll and pitch from the mean specific force.
    CoarseLeveling,
    /// Leveling loops on the computed frame.
    FineLeveling,
    /// Azimuth loop.
    Gyrocompassing,
    /// Heading from GNSS motion ([`GnssHeadingAligner`]).
    GnssHeading,
}

impl Phase {
    /// Snake-case name as used in logs and the launch file.
    pub fn name(self) -> &'static str {
        match self {
            Phase::CoarseLeveling => "coarse_leveling",
            Phase::FineLeveling => "fine_leveling",
            Phase::Gyrocompassing => "gyrocompassing",
            Phase::GnssHeading => "gnss_heading",
        }
    }
}

/// Why motion beyond disturbance was declared.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum MotionReason {
    /// The 1-s mean specific force turned away from the reference direction [rad].
    SpecificForceDirection(f64),
    /// The 1-s mean specific-force magnitude differs from gravity [m/s²].
    SpecificForceMagnitude(f64),
    /// The 1-s mean angular rate exceeds the disturbance threshold [rad/s].
    Rotation(f64),
    /// The loop velocity (integrated horizontal specific force) grew beyond disturbance [m/s].
    Velocity(f64),
}

impl MotionReason {
    /// Numeric code for the wire sample's `reason` field (1..=4).
    pub fn code(&self) -> u32 {
        match self {
            MotionReason::SpecificForceDirection(_) => 1,
            MotionReason::SpecificForceMagnitude(_) => 2,
            MotionReason::Rotation(_) => 3,
            MotionReason::Velocity(_) => 4,
        }
    }
}

impl fmt::Display for MotionReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MotionReason::SpecificForceDirection(a) => {
                write!(
                    f,
                    "specific force turned by {:.2}° from the parked direction",
                    a.to_degrees()
                )
            }
            MotionReason::SpecificForceMagnitude(d) => {
                write!(
                    f,
                    "specific force magnitude differs from gravity by {d:.3} m/s²"
                )
            }
            MotionReason::Rotation(w) => write!(f, "body rotates at {:.2}°/s", w.to_degrees()),
            MotionReason::Velocity(v) => write!(f, "integrated velocity reached {v:.2} m/s"),
        }
    }
}

/// Why the heading is degraded or refused.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum HeadingLimitation {
    /// |latitude| beyond [`DEGRADED_LATITUDE`]: the horizontal Earth rate U cos φ is small and
    /// the heading error δω_E/(U cos φ) large.
    HighLatitude(f64),
    /// |latitude| beyond [`REFUSED_LATITUDE`]: autonomous gyrocompassing is impossible; the
    /// azimuth loop is not run.
    NearPole(f64),
}

impl HeadingLimitation {
    /// Numeric code for the wire sample's `reason` field (16, 17).
    pub fn code(&self) -> u32 {
        match self {
            HeadingLimitation::HighLatitude(_) => 16,
            HeadingLimitation::NearPole(_) => 17,
        }
    }
}

impl fmt::Display for HeadingLimitation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HeadingLimitation::HighLatitude(l) => write!(
                f,
                "latitude {:.2}° is beyond ±80°: horizontal Earth rate only {:.2} °/h, heading degraded",
                l.to_degrees(),
                ins_navmath::earth::EARTH_RATE * l.cos() * 180.0 / std::f64::consts::PI * 3600.0
            ),
            HeadingLimitation::NearPole(l) => write!(
                f,
                "latitude {:.2}° is beyond ±88°: autonomous gyrocompassing is impossible, heading not estimated",
                l.to_degrees()
            ),
        }
    }
}

/// The alignment state after one input sample.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AlignmentReport {
    /// Sensor time at the end of the sample [s].
    pub t: f64,
    /// Current phase.
    pub phase: Phase,
    /// Attitude estimate q_b^n.
    pub attitude: UnitQuaternion<f64>,
    /// The same as roll, pitch, heading [rad].
    pub euler: Euler,
    /// 1σ of roll, pitch, heading [rad].
    pub sigma: [f64; 3],
    /// Residual horizontal specific force in the computed frame, 1-s mean [m/s²].
    pub residual_accel: f64,
    /// Heading rate of change over the last minute [rad/s] (convergence of the azimuth loop).
    pub heading_rate: f64,
    /// Sample time spent in the current phase [s].
    pub time_in_phase: f64,
    /// The current phase has converged by its own measures.
    pub converged: bool,
    /// Motion beyond disturbance, latched since it was detected; the attitude is then only
    /// propagated by the gyros and no loop correction is applied.
    pub motion: Option<MotionReason>,
    /// The heading is degraded (high latitude) or refused (near the pole).
    pub heading_limitation: Option<HeadingLimitation>,
    /// The navigation state at this sample when the alignment gives one (the heading from
    /// GNSS motion navigates from the fix that gave the heading).
    pub nav: Option<AlignedNav>,
    /// Sensor bias estimates (gyro [rad/s], accelerometer [m/s²]; zero when none).
    pub sensor_bias: [f64; 6],
}

/// A navigation state an aligner gives with its attitude.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AlignedNav {
    /// Latitude, longitude [rad], height [m].
    pub position: [f64; 3],
    /// Velocity East, North, Up [m/s].
    pub vel_enu: [f64; 3],
    /// Position 1σ East, North, Up [m].
    pub sigma_position: [f64; 3],
    /// Velocity 1σ East, North, Up [m/s].
    pub sigma_velocity: [f64; 3],
    /// 1σ of the gyro bias [rad/s] and of the vertical accelerometer bias [m/s²].
    pub sigma_sensor: [f64; 2],
    /// The rest of the leveling: roll, pitch, heading [rad], mean specific force [m/s²].
    pub rest: [f64; 6],
}

impl AlignmentReport {
    /// Whether gyrocompassing is refused (see [`HeadingLimitation::NearPole`]).
    pub fn refused(&self) -> bool {
        matches!(
            self.heading_limitation,
            Some(HeadingLimitation::NearPole(_))
        )
    }
}

/// A phase command the aligner cannot follow.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PhaseError {
    /// The transition is not one of coarse → fine → gyrocompass, or back to coarse.
    #[error("cannot go from {from} to {to}: the phases run coarse_leveling → fine_leveling → gyrocompassing (any phase may restart at coarse_leveling)", from = .from.name(), to = .to.name())]
    Order {
        /// Current phase.
        from: Phase,
        /// Requested phase.
        to: Phase,
    },
    /// Coarse leveling has not seen enough samples to give an attitude.
    #[error("coarse leveling has no samples yet (needs at least {needed_s} s of data)")]
    NoCoarseData {
        /// Minimum coarse time [s].
        needed_s: f64,
    },
}

/// Tunables of the aligners, with defaults for a navigation-grade IMU on a parked vehicle.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AlignmentConfig {
    /// Expected residual accelerometer bias, 1σ [m/s²] (sets the tilt 1σ floor δa/g).
    pub accel_bias_sigma: f64,
    /// Expected residual gyro drift, 1σ [rad/s] (sets the heading 1σ floor δω/(U cos φ)).
    pub gyro_bias_sigma: f64,
    /// Gyro white noise (angle random walk), 1σ density [rad/√s]: process noise of the
    /// Kalman aligner's attitude (the data's own increments include rocking and quantization,
    /// which are not attitude errors).
    pub gyro_noise_density: f64,
    /// Accelerometer white noise (velocity random walk), 1σ density [m/s/√s]: the floor of
    /// the Kalman aligner's velocity process noise.
    pub accel_noise_density: f64,
    /// Natural frequency of the fine-leveling loops [rad/s].
    pub leveling_bandwidth: f64,
    /// Natural frequency of the gyrocompass loop [rad/s] (low: filters the rocking).
    pub gyrocompass_bandwidth: f64,
    /// Damping ratio of the complex pole pair of every loop.
    pub damping: f64,
    /// Coarse leveling has converged after this much sample time [s].
    pub coarse_time_s: f64,
    /// Fine leveling has converged after this much sample time (at least) [s].
    pub fine_time_s: f64,
    /// Motion-detection thresholds.
    pub motion: MotionThresholds,
}

impl AlignmentConfig {
    /// Defaults for a tactical-grade IMU (1 mg, 1 °/h; 0.1 °/√h, 50 µg/√Hz): same loops,
    /// larger 1σ floors.
    pub fn tactical() -> Self {
        Self {
            accel_bias_sigma: 1e-3 * 9.80665,
            gyro_bias_sigma: 1.0_f64.to_radians() / 3600.0,
            gyro_noise_density: 0.1_f64.to_radians() / 60.0,
            accel_noise_density: 50e-6 * 9.80665,
            ..Self::default()
        }
    }
}

impl Default for AlignmentConfig {
    /// Navigation grade: 50 µg, 0.01 °/h, 0.001 °/√h, 10 µg/√Hz; loops at 0.1 rad/s (leveling) and 0.02 rad/s
    /// (gyrocompass), damping 0.707; coarse 10 s, fine leveling 60 s.
    fn default() -> Self {
        Self {
            accel_bias_sigma: 50e-6 * 9.80665,
            gyro_bias_sigma: 0.01_f64.to_radians() / 3600.0,
            gyro_noise_density: 0.001_f64.to_radians() / 60.0,
            accel_noise_density: 10e-6 * 9.80665,
            leveling_bandwidth: 0.1,
            gyrocompass_bandwidth: 0.02,
            damping: std::f64::consts::FRAC_1_SQRT_2,
            coarse_time_s: 10.0,
            fine_time_s: 60.0,
            motion: MotionThresholds::default(),
        }
    }
}

/// The interface of a fine aligner, so that the launch file can choose one by name
/// ([`aligner_by_name`]). Every implementation runs all three phases.
pub trait FineAligner: Send {
    /// Implementation name as used in the launch file (`"loop"`, `"kalman"`).
    fn name(&self) -> &'static str;
    /// Processes one IMU sample (compensated increments, body frame) and reports.
    fn step(&mut self, sample: &ImuRecord) -> AlignmentReport;
    /// Switches phase (supervisor decision). Coarse → fine → gyrocompass, or back to coarse
    /// (a restart: everything is forgotten).
    fn command_phase(&mut self, phase: Phase) -> Result<(), PhaseError>;
    /// Current phase.
    fn phase(&self) -> Phase;
}

/// The names [`aligner_by_name`] knows (and `"gnss"`, [`AnyAligner::gnss`]).
pub const ALIGNER_NAMES: &[&str] = &["loop", "kalman", "gnss"];

/// Unknown aligner name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown aligner `{0}`: expected `loop` or `kalman`")]
pub struct UnknownAligner(pub String);

/// The aligner implementation named `name`: `"loop"` ([`LoopAligner`]) or `"kalman"`
/// ([`KalmanAligner`]).
pub fn aligner_by_name(
    name: &str,
    site: Site,
    config: AlignmentConfig,
) -> Result<Box<dyn FineAligner>, UnknownAligner> {
    match name {
        "loop" => Ok(Box::new(LoopAligner::new(site, config))),
        "kalman" => Ok(Box::new(KalmanAligner::new(site, config))),
        other => Err(UnknownAligner(other.to_string())),
    }
}

/// One of the aligners by value, for a stage that keeps its aligner in its checkpoints: the
/// implementation is part of the serialized state (`"loop"` or `"kalman"`), so a restored
/// stage continues with the one its predecessor ran.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub enum AnyAligner {
    /// [`LoopAligner`].
    Loop(Box<LoopAligner>),
    /// [`KalmanAligner`].
    Kalman(Box<KalmanAligner>),
    /// [`GnssHeadingAligner`].
    Gnss(Box<GnssHeadingAligner>),
}

impl AnyAligner {
    /// The aligner named `name` (see [`aligner_by_name`]).
    pub fn by_name(
        name: &str,
        site: Site,
        config: AlignmentConfig,
    ) -> Result<AnyAligner, UnknownAligner> {
        match name {
            "loop" => Ok(AnyAligner::Loop(Box::new(LoopAligner::new(site, config)))),
            "kalman" => Ok(AnyAligner::Kalman(Box::new(KalmanAligner::new(
                site, config,
            )))),
            other => Err(UnknownAligner(other.to_string())),
        }
    }

    /// The heading-from-GNSS aligner.
    pub fn gnss(
        site: Site,
        config: AlignmentConfig,
        heading: ins_aiding::drive::DriveConfig,
    ) -> AnyAligner {
        AnyAligner::Gnss(Box::new(GnssHeadingAligner::new(site, config, heading)))
    }

    /// Takes a GNSS fix (only the heading-from-GNSS aligner uses them).
    pub fn on_fix(&mut self, fix: HeadingFix) {
        if let AnyAligner::Gnss(a) = self {
            a.on_fix(fix);
        }
    }

    /// Whether the aligner takes GNSS fixes (and must wait for them).
    pub fn uses_gnss(&self) -> bool {
        matches!(self, AnyAligner::Gnss(_))
    }

    /// The site the aligner was built for.
    pub fn site(&self) -> &Site {
        match self {
            AnyAligner::Loop(a) => a.site(),
            AnyAligner::Kalman(a) => a.site(),
            AnyAligner::Gnss(a) => a.site(),
        }
    }

    /// The configuration the aligner was built with.
    pub fn config(&self) -> &AlignmentConfig {
        match self {
            AnyAligner::Loop(a) => a.config(),
            AnyAligner::Kalman(a) => a.config(),
            AnyAligner::Gnss(a) => a.config(),
        }
    }

    fn inner(&self) -> &dyn FineAligner {
        match self {
            AnyAligner::Loop(a) => a.as_ref(),
            AnyAligner::Kalman(a) => a.as_ref(),
            AnyAligner::Gnss(a) => a.as_ref(),
        }
    }

    fn inner_mut(&mut self) -> &mut dyn FineAligner {
        match self {
            AnyAligner::Loop(a) => a.as_mut(),
            AnyAligner::Kalman(a) => a.as_mut(),
            AnyAligner::Gnss(a) => a.as_mut(),
        }
    }
}

impl FineAligner for AnyAligner {
    fn name(&self) -> &'static str {
        self.inner().name()
    }

    fn step(&mut self, sample: &ImuRecord) -> AlignmentReport {
        self.inner_mut().step(sample)
    }

    fn command_phase(&mut self, phase: Phase) -> Result<(), PhaseError> {
        self.inner_mut().command_phase(phase)
    }

    fn phase(&self) -> Phase {
        self.inner().phase()
    }
}

/// Outcome of [`run_default_alignment`].
#[derive(Clone, Debug, PartialEq)]
pub struct AlignmentOutcome {
    /// The last report (end of the data or the moment motion was detected).
    pub last: AlignmentReport,
    /// The last report of every phase that ran, in order.
    pub phase_ends: Vec<AlignmentReport>,
    /// Sample time at which motion was first reported, if it was.
    pub motion_at: Option<f64>,
}

/// Runs an aligner over `samples` with the default schedule on sample time: coarse leveling
/// until it reports converged (config `coarse_time_s`), fine leveling until converged
/// (`fine_time_s` and settled residual), then gyrocompassing to the end of the data (ten
/// minutes of data is the design case). Stops at the first motion report.
pub fn run_default_alignment_with<I>(
    aligner: &mut dyn FineAligner,
    samples: I,
) -> Option<AlignmentOutcome>
where
    I: IntoIterator<Item = ImuRecord>,
{
    let mut last: Option<AlignmentReport> = None;
    let mut phase_ends = Vec::new();
    for s in samples {
        let r = aligner.step(&s);
        if r.motion.is_some() {
            phase_ends.push(r);
            return Some(AlignmentOutcome {
                last: r,
                phase_ends,
                motion_at: Some(r.t),
            });
        }
        let next = match (r.phase, r.converged) {
            (Phase::CoarseLeveling, true) => Some(Phase::FineLeveling),
            (Phase::FineLeveling, true) if !r.refused() => Some(Phase::Gyrocompassing),
            _ => None,
        };
        if let Some(p) = next {
            phase_ends.push(r);
            // The transitions above are always valid for a converged phase.
            let _ = aligner.command_phase(p);
        }
        last = Some(r);
    }
    let last = last?;
    phase_ends.push(last);
    Some(AlignmentOutcome {
        last,
        phase_ends,
        motion_at: None,
    })
}

/// [`run_default_alignment_with`] using the loop aligner with the default configuration.
/// `None` when there are no samples.
pub fn run_default_alignment<I>(samples: I, site: Site) -> Option<AlignmentOutcome>
where
    I: IntoIterator<Item = ImuRecord>,
{
    let mut a = LoopAligner::new(site, AlignmentConfig::default());
    run_default_alignment_with(&mut a, samples)
}
