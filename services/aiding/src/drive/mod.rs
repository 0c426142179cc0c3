//! The whole GNSS/INS run of a car, offline and in IMU-sample order, exactly as the stages
//! will run it: the reference the multi-process arrangement reproduces number for number.
//!
//! [`DriveRun::step`] takes one raw IMU sample and the GNSS fixes valid in its interval and
//! runs, in this order, what each process does with them:
//!
//! | stage (process) | state it keeps | per sample k |
//! |---|---|---|
//! | alignment (`ins-alignment`) | [`align::MotionAlignment`] | until the start: rest, leveling, attitude through motion, heading from the course over ground |
//! | compensation (`ins-calibration`) | [`stages::CompensationStage`]: [`crate::ImuCompensation`], corrections received | raw Δθ, Δv → compensated, with every sensor correction due before k |
//! | attitude (`ins-attitude`) | [`stages::AttitudeStage`]: `AttitudeUpdate`, `FrameRatePredictor`, navigation states since k − L, corrections received | ω_in^n from the state of k − L (L = [`DriveConfig::frame_rate_lag`]), q_b^n, Δv_sf^n; then φ of a correction due at k |
//! | navigation (`ins-navigation`) | [`stages::NavigationStage`]: `NavigationUpdate`, corrections received | v, position, height from Δv_sf^n; then δr, δv of a correction due at k |
//! | aiding (`ins-aiding`) | [`aiding::AidingStage`]: [`crate::AidedFilter`], the fixes not yet due, the stationary detector, the last Δv^n (velocity timing), the clock tracker ([`clock`]), the reset counter | the solution of k (`NavSolution`: position, velocity, q_b^n, the navigation state) with the compensated rates; the fixes due at k; GNSS, ZUPT/ZARU, NHC; a [`crate::Feedback`] for k + D |
//!
//! What crosses at sample k: compensated Δθ, Δv (compensation → attitude, and → aiding as
//! f^b, ω^b); q_b^n and Δv_sf^n (attitude → navigation); the navigation solution and state of
//! k (navigation → aiding, and → attitude, used there at k + L); at most one `Feedback`
//! computed at k with `apply_at_seq` = k + D (aiding → compensation, attitude, navigation).
//! The filter's delayed-feedback bookkeeping ([`crate::aided`]) makes the result independent
//! of when the stages apply, as long as they apply at `apply_at_seq`.
//!
//! At the start, the alignment hands over an [`align::AlignedStart`] (the `Navigate`
//! command): the first sample to navigate (`seq + 1`), the initial state of all three halves,
//! the initial IMU compensation (gyro bias, vertical accelerometer bias) for the compensation
//! stage, and the σ's from which the aiding stage builds P0
//! ([`aiding::initial_filter_state`]). GNSS fixes go to the alignment until then and to the
//! aiding stage after; an outage (for the test, [`outage`]) withholds fixes from both. The
//! stages allocate nothing per sample once running (the scoring keeps one record per fix).
//! Checkpoints: the halves' states and the filter's ([`crate::AidedFilterState`]) are serde
//! plain data; the stage wrappers here (queues, detectors, the clock tracker) are not yet.
//!
//! Scoring against the fixes is [`score`]; the outage schedule [`outage`]; the tuned
//! configuration for the consumer unit of the shared drive and its reasoning [`preset`].

pub mod aiding;
pub mod align;
pub mod clock;
pub mod outage;
pub mod preset;
mod run;
pub mod score;
pub mod stages;

use ins_navmath::{Ellipsoid, StrapdownConfig};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::config::FilterConfig;
use crate::measurement::GnssQuality;

pub use run::{DriveRun, Phase, StepReport};

/// One raw IMU sample (increments over the interval ending at `t_ns`, body right-forward-up
/// after the mounting).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImuSample {
    /// Consecutive sequence number.
    pub seq: u64,
    /// End of the interval, GPS time \[ns\] (the fixes' time base).
    pub t_ns: i64,
    /// Length of the interval \[s\].
    pub dt: f64,
    /// Δθ \[rad\].
    pub dtheta: [f64; 3],
    /// Δv [m/s].
    pub dv: [f64; 3],
}

impl ImuSample {
    /// Δθ as a vector.
    pub fn dtheta(&self) -> Vector3<f64> {
        Vector3::from(self.dtheta)
    }

    /// Δv as a vector.
    pub fn dv(&self) -> Vector3<f64> {
        Vector3::from(self.dv)
    }
}

/// The velocity of a fix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochVelocity {
    /// ENU [m/s].
    pub v_enu: [f64; 3],
    /// 1σ ENU [m/s].
    pub sigma_enu: [f64; 3],
}

/// One GNSS fix of the antenna.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GnssEpoch {
    /// Time of validity, GPS time \[ns\].
    pub t_ns: i64,
    /// Latitude \[rad\].
    pub lat: f64,
    /// Longitude \[rad\].
    pub lon: f64,
    /// Ellipsoidal height \[m\].
    pub h: f64,
    /// Reported 1σ ENU \[m\].
    pub sigma_enu: [f64; 3],
    /// Velocity, when given.
    pub velocity: Option<EpochVelocity>,
    /// Solution type.
    pub quality: GnssQuality,
}

impl GnssEpoch {
    /// Horizontal speed [m/s], when the fix has a velocity.
    pub fn speed(&self) -> Option<f64> {
        self.velocity.map(|v| v.v_enu[0].hypot(v.v_enu[1]))
    }
}

/// How the navigation half treats the height.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum VerticalChannel {
    /// Pure inertial height (the half is given its own height as the aiding, so its loop
    /// sees no difference); the filter damps it through the GNSS height.
    Free,
    /// Held at the last value with zero vertical velocity (the half's own hold); the filter's
    /// height and vertical velocity corrections still move it.
    Held,
}

/// Zero-velocity and zero-angular-rate updates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZuptConfig {
    /// Use them.
    pub enabled: bool,
    /// The detector on the compensated samples.
    pub detector: crate::StationaryConfig,
    /// While a fix is recent (1 s), it must be slower than this [m/s] too (0: not
    /// consulted).
    pub rest_speed: f64,
    /// One ZUPT and one ZARU (on the mean rate since the last) every this many samples.
    pub every: u32,
    /// Only while the solution's own horizontal speed is below this [m/s]: a detector that
    /// cannot tell slow smooth motion from an idling engine's vibration must not stop a car
    /// the INS knows is moving (above the velocity error an outage can build).
    pub max_speed: f64,
}

/// The non-holonomic constraint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NhcConfig {
    /// Use it.
    pub enabled: bool,
    /// Only above this horizontal speed of the solution [m/s] (below, a car turning on the
    /// spot or rolling back breaks it, and ZUPT takes over at rest).
    pub min_speed: f64,
    /// Once every this many samples.
    pub every: u32,
}

/// Everything a run needs besides its data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveConfig {
    /// The filter (noise, P0 floors, gates, lever arms, D, decimation, quality factors).
    pub filter: FilterConfig,
    /// The mechanization (must be local level: [`stages`]).
    pub strapdown: StrapdownConfig,
    /// Frame-rate feedback lag L of the attitude half \[samples\].
    pub frame_rate_lag: usize,
    /// The alignment.
    pub alignment: align::AlignmentConfig,
    /// ZUPT/ZARU.
    pub zupt: ZuptConfig,
    /// NHC.
    pub nhc: NhcConfig,
    /// The vertical channel.
    pub vertical: VerticalChannel,
    /// Use the GNSS velocity (besides the position).
    pub gnss_velocity: bool,
    /// How long before its fix's time of validity the GNSS velocity is valid \[s\]: 0 for an
    /// instantaneous (Doppler) velocity; half the epoch interval for a velocity that is the
    /// difference of the last two positions, as in the drive's `.pos` file (its velocities
    /// equal the backward difference of the positions, not the central one:
    /// [`crate::drive::aiding`]).
    pub gnss_velocity_delay_s: f64,
    /// After this many consecutive GNSS positions rejected by the gate (0: never), the
    /// filter is reset: its position and velocity variances grow by what the last innovation
    /// says ([`crate::drive::aiding`]). A safety net: the tuned drive never needs it.
    pub gnss_reset_after: u32,
    /// The IMU clock's offset against GPS time.
    pub clock: clock::ClockOffsetConfig,
    /// GNSS outages (fixes withheld), from the first fix.
    pub outages: Vec<outage::Outage>,
    /// Nominal IMU sample interval \[s\].
    pub imu_dt: f64,
}

/// Why a run stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DriveError {
    /// The configuration is refused.
    #[error("drive config: {0}")]
    Config(String),
    /// The filter configuration is refused.
    #[error("drive config: {0}")]
    Filter(#[from] crate::ConfigError),
    /// The start state is refused by the mechanization.
    #[error("navigation start at sample {seq}: {source}")]
    Start {
        /// The sample.
        seq: u64,
        /// Why.
        source: ins_navmath::InitError,
    },
    /// A mechanization step failed.
    #[error("sample {seq}: {source}")]
    Mechanization {
        /// The sample.
        seq: u64,
        /// Why.
        source: ins_navmath::StepError,
    },
    /// The inertial height is not finite.
    #[error("sample {seq}: height {h} m is not finite: the vertical channel diverged")]
    Height {
        /// The sample.
        seq: u64,
        /// The height.
        h: f64,
    },
    /// The filter refused a sample.
    #[error("{0}")]
    Aiding(#[from] crate::StepError),
}

/// Latitude, longitude and height of the point `d` (ENU metres) away from (`lat`, `lon`,
/// `h`), by the radii of curvature (first order: d ≪ R).
pub fn enu_offset(
    ell: &Ellipsoid,
    lat: f64,
    lon: f64,
    h: f64,
    d: &Vector3<f64>,
) -> (f64, f64, f64) {
    let (r_m, r_n) = ell.radii(lat);
    (
        lat + d.y / (r_m + h),
        lon + d.x / ((r_n + h) * lat.cos()),
        h + d.z,
    )
}

/// ENU metres from (`lat0`, `lon0`, `h0`) to (`lat`, `lon`, `h`), by the radii at the first
/// point (first order).
pub fn enu_difference(
    ell: &Ellipsoid,
    (lat0, lon0, h0): (f64, f64, f64),
    (lat, lon, h): (f64, f64, f64),
) -> Vector3<f64> {
    let (r_m, r_n) = ell.radii(lat0);
    Vector3::new(
        ins_navmath::rotation::wrap_pi(lon - lon0) * (r_n + h0) * lat0.cos(),
        (lat - lat0) * (r_m + h0),
        h - h0,
    )
}

/// Hands out the fixes of each IMU interval from a time-ordered list: those with a time of
/// validity in (t_{k−1}, t_k] (at the first sample: all up to t_0).
#[derive(Debug, Clone)]
pub struct GnssFeed<'a> {
    fixes: &'a [GnssEpoch],
    next: usize,
}

impl<'a> GnssFeed<'a> {
    /// A feed over `fixes` (sorted by time).
    pub fn new(fixes: &'a [GnssEpoch]) -> Self {
        GnssFeed { fixes, next: 0 }
    }

    /// The fixes valid at or before `t_ns` not handed out yet.
    pub fn up_to(&mut self, t_ns: i64) -> &'a [GnssEpoch] {
        let start = self.next;
        while self.next < self.fixes.len() && self.fixes[self.next].t_ns <= t_ns {
            self.next += 1;
        }
        &self.fixes[start..self.next]
    }
}

impl DriveConfig {
    /// Checks what the parts do not check themselves.
    pub fn validate(&self) -> Result<(), DriveError> {
        self.filter.validate()?;
        if self.strapdown.mechanization != ins_navmath::Mechanization::LocalLevel {
            return Err(DriveError::Config(
                "strapdown.mechanization must be LocalLevel: the attitude half applies φ \
                 without the wander angle of the navigation half"
                    .into(),
            ));
        }
        if self.frame_rate_lag == 0 || self.frame_rate_lag > 64 {
            return Err(DriveError::Config(format!(
                "frame_rate_lag = {} must be 1..=64 (the attitude stage's limit)",
                self.frame_rate_lag
            )));
        }
        if !(self.imu_dt.is_finite() && self.imu_dt > 0.0) {
            return Err(DriveError::Config(format!(
                "imu_dt = {} must be > 0",
                self.imu_dt
            )));
        }
        if !(self.gnss_velocity_delay_s.is_finite()
            && (0.0..=1.0).contains(&self.gnss_velocity_delay_s))
        {
            return Err(DriveError::Config(format!(
                "gnss_velocity_delay_s = {} must be within [0, 1] s",
                self.gnss_velocity_delay_s
            )));
        }
        if self.zupt.every == 0 || self.nhc.every == 0 {
            return Err(DriveError::Config(
                "zupt.every and nhc.every must be ≥ 1".into(),
            ));
        }
        for o in &self.outages {
            if !(o.start_s.is_finite() && o.length_s.is_finite() && o.length_s >= 0.0) {
                return Err(DriveError::Config(format!(
                    "outage {o:?} is not a finite interval"
                )));
            }
        }
        Ok(())
    }
}
