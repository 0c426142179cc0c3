//! Alignment of a unit that cannot gyrocompass: level at rest, heading from GNSS motion.
//!
//! [`MotionAlignment`] sees the raw IMU samples and the GNSS fixes in sample order (the
//! alignment stage's inputs) and, once it can, hands out an [`AlignedStart`]: the sample at
//! which navigation takes over, its attitude, position, velocity and IMU compensation, and the
//! σ's of all of them (the filter's P0, [`crate::drive::aiding::initial_filter_state`]).
//!
//! 1. **Rest.** While the stationary detector holds (its thresholds sized for an idling
//!    engine) *and* the last fix (if any came in the last second) moves slower than
//!    [`AlignmentConfig::rest_speed`] plus three σ of its velocity, samples are accumulated, [`AlignmentConfig::guard_s`]
//!    late: a norm-based detector cannot see a gentle start (0.5 m/s² changes |f| by
//!    a²/2g ≈ 0.01 m/s², under the vibration), nor can a 0.06 m/s σ GNSS speed in its first
//!    0.1 s, so the last guard seconds of a rest never enter the means.
//! 2. **Coarse leveling** from the mean specific force f̄: the body up axis is u = f̄/|f̄|,
//!    pitch θ = atan2(u_y, √(u_x² + u_z²)), roll γ = −atan2(u_x, u_z) (ALGORITHMS.md
//!    conventions), heading 0 for now. The mean rate ω̄ over the same samples is the gyro
//!    bias *plus the Earth rate in body axes* (15 °/h, far below this unit's bias, but known
//!    once the heading is: it is removed at the end). Optionally the accelerometer bias along
//!    the vertical, (|f̄| − g) u, from the normal gravity at the fix's position: the drive's
//!    unit reads 9.93 m/s² for 9.796.
//! 3. **Through motion** the attitude relative to the rest attitude is integrated from the
//!    last accumulated sample with ω − ω̄ (the Earth rate and the frame rate over these few
//!    seconds, 7e-5 rad/s and v/R, are below the noise).
//! 4. **Heading.** With [`HeadingSource::FromMotion`], the first fix faster than `min_speed`
//!    gives the course over ground ψ = atan2(v_E, v_N) (the body is the vehicle frame once the
//!    mounting is applied), σ_ψ = σ_v/speed ⊕ [`AlignmentConfig::heading_sigma_floor`] (side
//!    slip, mounting yaw). The integrated attitude is turned about Up so that its heading at
//!    the fix's time is ψ (advanced by the yaw rate over the ≤ 10 ms to the sample). With
//!    [`HeadingSource::Given`], the heading of the rest attitude is the user's and navigation
//!    starts at the first fix after [`AlignmentConfig::min_rest_s`] of rest.
//! 5. **Start** at the sample m at or after that fix (navigation's first sample is m + 1):
//!    position = the fix moved by v_fix (t_m − t_fix), antenna lever arm removed
//!    (r = r_ant − C_b^n l_b); velocity = v_fix − C_b^n (ω × l_b); gyro bias ω̄ − C_n^b ω_ie^n.

use std::collections::VecDeque;

use ins_navmath::rotation::{rotation_vector_to_quat, wrap_pi};
use ins_navmath::{EARTH_RATE, Ellipsoid, Euler, GravityModel, earth_rate_n};
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::correction::ImuCompensation;
use crate::drive::{GnssEpoch, ImuSample, enu_offset};
use crate::noise::ImuNoise;
use crate::stationary::{StationaryConfig, StationaryDetector};

/// Where the heading comes from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum HeadingSource {
    /// The course over ground of the first fix faster than `min_speed` [m/s].
    FromMotion {
        /// Horizontal speed above which the course is taken [m/s].
        min_speed: f64,
    },
    /// The heading of the vehicle at rest, given by the user.
    Given {
        /// Heading, clockwise from North \[rad\].
        heading: f64,
        /// Its 1σ \[rad\].
        sigma: f64,
    },
}

/// Options of the alignment (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AlignmentConfig {
    /// The rest detector (sized for the vibration of an idling engine).
    pub detector: StationaryConfig,
    /// A fix faster than this [m/s] means motion (0: GNSS is not consulted).
    pub rest_speed: f64,
    /// Shortest accumulated rest for a leveling \[s\].
    pub min_rest_s: f64,
    /// The last seconds of a rest left out of the means \[s\].
    pub guard_s: f64,
    /// Heading source.
    pub heading: HeadingSource,
    /// Added in quadrature to the course's σ_v/speed \[rad\].
    pub heading_sigma_floor: f64,
    /// Added in quadrature to the leveling's tilt σ \[rad\].
    pub tilt_sigma_floor: f64,
    /// Estimate the accelerometer bias along the vertical from |f̄| − g.
    pub vertical_accel_bias: bool,
}

/// The σ's of an [`AlignedStart`] (the filter's P0 besides the sensor figures).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StartSigmas {
    /// Position, ENU \[m\].
    pub position_enu: [f64; 3],
    /// Velocity, ENU [m/s].
    pub velocity_enu: [f64; 3],
    /// Tilt about East and North, the part not due to the accelerometer bias \[rad\].
    pub tilt: f64,
    /// Heading \[rad\].
    pub heading: f64,
    /// Gyro bias per axis after the rest mean [rad/s].
    pub gyro_bias: f64,
    /// Accelerometer bias along the vertical after the leveling [m/s²] (the configured
    /// initial σ when not estimated).
    pub accel_bias_vertical: f64,
}

/// The leveling the start was made from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Leveling {
    /// Roll \[rad\].
    pub roll: f64,
    /// Pitch \[rad\].
    pub pitch: f64,
    /// Heading of the rest attitude once aligned \[rad\].
    pub heading: f64,
    /// Accumulated rest \[s\].
    pub rest_s: f64,
    /// Time of the last accumulated sample \[ns\].
    pub t_ns: i64,
    /// Mean specific force, body [m/s²].
    pub f_mean: [f64; 3],
    /// Mean rate, body [rad/s].
    pub omega_mean: [f64; 3],
}

/// What the alignment hands to navigation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AlignedStart {
    /// The last sample of the alignment: navigation's first sample is `seq + 1`.
    pub seq: u64,
    /// Its time \[ns\].
    pub t_ns: i64,
    /// IMU latitude \[rad\] at `t_ns`.
    pub lat: f64,
    /// IMU longitude \[rad\].
    pub lon: f64,
    /// IMU height \[m\].
    pub h: f64,
    /// IMU velocity, ENU [m/s].
    pub v_enu: Vector3<f64>,
    /// Attitude q_b^n (ENU).
    pub q_bn: UnitQuaternion<f64>,
    /// The IMU compensation to start with (gyro bias, vertical accelerometer bias).
    pub compensation: ImuCompensation,
    /// The σ's.
    pub sigma: StartSigmas,
    /// The leveling.
    pub leveling: Leveling,
    /// Time of validity of the fix the heading and position came from \[ns\].
    pub fix_t_ns: i64,
    /// Horizontal speed of that fix [m/s].
    pub fix_speed: f64,
}

#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
struct Sums {
    f: Vector3<f64>,
    w: Vector3<f64>,
    n: u32,
    t: f64,
    last_t_ns: i64,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
struct Level {
    q: UnitQuaternion<f64>,
    sums: Sums,
}

/// The alignment (module docs): a plain struct fed sample by sample.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MotionAlignment {
    config: AlignmentConfig,
    noise: ImuNoise,
    ellipsoid: Ellipsoid,
    gravity: GravityModel,
    lever_arm_b: Vector3<f64>,
    detector: StationaryDetector,
    guard: VecDeque<ImuSample>,
    guard_len: usize,
    sums: Sums,
    level: Option<Level>,
    /// Body now relative to the level's body, once integrated past the guard.
    q_rel: Option<UnitQuaternion<f64>>,
    /// Time and horizontal speed of the last fix with a velocity.
    last_fix: Option<(i64, f64)>,
    /// Time and velocity of the fix before the current one (the acceleration).
    prev_velocity: Option<(i64, Vector3<f64>)>,
    /// Time and velocity of the last fix.
    last_velocity: Option<(i64, Vector3<f64>)>,
    /// How long before its fix the GNSS velocity is valid \[s\].
    velocity_delay: f64,
    /// The last sample's rate, the level's mean rate removed [rad/s].
    last_omega: Vector3<f64>,
}

/// A fix this recent \[ns\] says whether the vehicle moves.
const FIX_RECENT_NS: i64 = 1_000_000_000;

impl MotionAlignment {
    /// An alignment that has seen nothing, for a unit of `noise` (the σ's of the start), the
    /// antenna lever arm `lever_arm_b` (body, from the IMU) and samples of nominal interval
    /// `dt` \[s\] (the guard's length).
    pub fn new(
        config: AlignmentConfig,
        noise: ImuNoise,
        ellipsoid: Ellipsoid,
        gravity: GravityModel,
        lever_arm_b: Vector3<f64>,
        dt: f64,
    ) -> Self {
        let guard_len = (config.guard_s / dt).round().max(0.0) as usize;
        MotionAlignment {
            detector: StationaryDetector::new(config.detector),
            guard: VecDeque::with_capacity(guard_len + 1),
            guard_len,
            sums: Sums::default(),
            level: None,
            q_rel: None,
            last_fix: None,
            prev_velocity: None,
            last_velocity: None,
            velocity_delay: 0.0,
            last_omega: Vector3::zeros(),
            config,
            noise,
            ellipsoid,
            gravity,
            lever_arm_b,
        }
    }

    /// With GNSS velocities valid `delay` seconds before their fixes (see
    /// [`crate::drive::DriveConfig::gnss_velocity_delay_s`]): the start velocity is then
    /// extrapolated from the last two fixes over `delay` and the ≤ 10 ms to the sample.
    pub fn with_velocity_delay(mut self, delay: f64) -> Self {
        self.velocity_delay = delay;
        self
    }

    /// The configuration.
    pub fn config(&self) -> &AlignmentConfig {
        &self.config
    }

    /// The attitude of the level in use (heading arbitrary), once there is one, and its rest
    /// time [s].
    pub fn level(&self) -> Option<(UnitQuaternion<f64>, f64)> {
        self.level.map(|l| (l.q, l.sums.t))
    }

    /// Whether a sample the detector calls still counts as rest at `t_ns`.
    fn at_rest(&self, t_ns: i64, still: bool) -> bool {
        let gnss_quiet = match self.last_fix {
            Some((t, speed)) if self.config.rest_speed > 0.0 && t_ns - t <= FIX_RECENT_NS => {
                speed < self.config.rest_speed
            }
            _ => true,
        };
        still && gnss_quiet
    }

    /// Takes one raw sample and the fixes valid in its interval (time order); returns the
    /// start once aligned (module docs). It is not to be fed after that.
    pub fn push(&mut self, s: &ImuSample, fixes: &[GnssEpoch]) -> Option<AlignedStart> {
        for f in fixes {
            if let Some(v) = f.velocity {
                // The speed less three of its σ: a noisy receiver at rest is not moving.
                let sigma = v.sigma_enu[0].max(v.sigma_enu[1]);
                self.last_fix = Some((f.t_ns, v.v_enu[0].hypot(v.v_enu[1]) - 3.0 * sigma));
                self.prev_velocity = self.last_velocity;
                self.last_velocity = Some((f.t_ns, Vector3::from(v.v_enu)));
            }
        }
        let (f_b, w_b) = (s.dv() / s.dt, s.dtheta() / s.dt);
        let still = self.detector.push(&f_b, &w_b);
        if self.at_rest(s.t_ns, still) {
            self.rest_sample(s);
        } else {
            self.motion_sample(s);
        }
        let level = self.level?;
        self.last_omega = w_b - level.sums.w / level.sums.t;
        let f = fixes.iter().rev().find(|f| self.can_start(f))?;
        Some(self.start(s, f, &level))
    }

    fn rest_sample(&mut self, s: &ImuSample) {
        self.guard.push_back(*s);
        if let (Some(q), Some(level)) = (self.q_rel.as_mut(), self.level.as_ref()) {
            // The level in use is an older rest's: keep integrating on it.
            *q = integrate(q, s, &level.sums);
        }
        if self.guard.len() > self.guard_len {
            let old = self.guard.pop_front().expect("non-empty");
            self.sums.f += old.dv();
            self.sums.w += old.dtheta();
            self.sums.n += 1;
            self.sums.t += old.dt;
            self.sums.last_t_ns = old.t_ns;
            if self.sums.t >= self.config.min_rest_s {
                self.level = Some(Level {
                    q: leveled(&self.sums),
                    sums: self.sums,
                });
                // Relative to the new level: from its last sample through the guard, lazily.
                self.q_rel = None;
            }
        }
    }

    fn motion_sample(&mut self, s: &ImuSample) {
        self.sums = Sums::default();
        if let Some(level) = self.level {
            let q = self.relative(&level);
            self.q_rel = Some(integrate(&q, s, &level.sums));
        }
        self.guard.clear();
    }

    /// Body now relative to the level's body (integrating the guard if needed).
    fn relative(&self, level: &Level) -> UnitQuaternion<f64> {
        self.q_rel.unwrap_or_else(|| {
            self.guard.iter().fold(UnitQuaternion::identity(), |q, g| {
                integrate(&q, g, &level.sums)
            })
        })
    }

    /// Whether fix `f` can give the start.
    fn can_start(&self, f: &GnssEpoch) -> bool {
        let Some(v) = f.velocity else {
            return false;
        };
        match self.config.heading {
            HeadingSource::FromMotion { min_speed } => v.v_enu[0].hypot(v.v_enu[1]) > min_speed,
            HeadingSource::Given { .. } => {
                self.sums.t >= self.config.min_rest_s && self.detector.is_stationary()
            }
        }
    }

    /// The start at sample `s` from fix `f` (module docs, steps 4 and 5).
    fn start(&self, s: &ImuSample, f: &GnssEpoch, level: &Level) -> AlignedStart {
        let vel = f.velocity.expect("checked by can_start");
        let v_fix = Vector3::from(vel.v_enu);
        let speed = v_fix.x.hypot(v_fix.y);
        let q_rel = self.relative(level);
        let dt_fix = (s.t_ns - f.t_ns) as f64 * 1e-9;
        let (turn, heading_sigma) = match self.config.heading {
            HeadingSource::FromMotion { .. } => {
                let q_now0 = level.q * q_rel;
                let sigma_v = vel.sigma_enu[0].max(vel.sigma_enu[1]);
                let yaw_rate = (q_now0 * self.last_omega).z;
                // Heading clockwise, yaw rate counterclockwise about Up.
                let want = v_fix.x.atan2(v_fix.y) - yaw_rate * dt_fix;
                let have = Euler::from_quat(&q_now0).heading;
                (wrap_pi(want - have), sigma_v / speed)
            }
            HeadingSource::Given { heading, sigma } => (wrap_pi(heading), sigma),
        };
        // A heading ψ is a rotation by −ψ about Up.
        let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -turn);
        let q_rest = rz * level.q;
        let q_bn = q_rest * q_rel;
        let c_bn = q_bn.to_rotation_matrix().into_inner();
        // The antenna at the sample's time, then the IMU.
        let d = v_fix * dt_fix - c_bn * self.lever_arm_b;
        let (lat, lon, h) = enu_offset(&self.ellipsoid, f.lat, f.lon, f.h, &d);
        // The velocity at the sample: extrapolated with the fixes' acceleration.
        let accel = match (self.prev_velocity, self.last_velocity) {
            (Some((t0, v0)), Some((t1, v1))) if t1 == f.t_ns && t1 > t0 => {
                (v1 - v0) / ((t1 - t0) as f64 * 1e-9)
            }
            _ => Vector3::zeros(),
        };
        let v_now = v_fix + accel * (self.velocity_delay + dt_fix);
        let v_enu = v_now - c_bn * self.last_omega.cross(&self.lever_arm_b);
        let n = &level.sums;
        let (f_mean, w_mean) = (n.f / n.t, n.w / n.t);
        let g = self.ellipsoid.gravity(self.gravity, lat, h);
        let mut compensation = ImuCompensation {
            gyro_bias: w_mean - q_rest.inverse() * earth_rate_n(lat),
            ..Default::default()
        };
        if self.config.vertical_accel_bias {
            compensation.accel_bias = f_mean.normalize() * (f_mean.norm() - g);
        }
        let e = Euler::from_quat(&level.q);
        let since_level = ((s.t_ns - n.last_t_ns) as f64 * 1e-9).max(0.0);
        AlignedStart {
            seq: s.seq,
            t_ns: s.t_ns,
            lat,
            lon,
            h,
            v_enu,
            q_bn,
            compensation,
            sigma: self.sigmas(f, n.t, g, since_level, heading_sigma),
            leveling: Leveling {
                roll: e.roll,
                pitch: e.pitch,
                heading: Euler::from_quat(&q_rest).heading,
                rest_s: n.t,
                t_ns: n.last_t_ns,
                f_mean: f_mean.into(),
                omega_mean: w_mean.into(),
            },
            fix_t_ns: f.t_ns,
            fix_speed: speed,
        }
    }

    /// The σ's of a start after a rest of `rest_s` seconds, `since_level` seconds after it:
    /// the leveling's white-noise average VRW/(g √T), the gyro bias σ √(ARW²/T + instability²)
    /// and the tilt it builds up since the leveling, the Earth rate's rotation with the body
    /// over that time, the vertical accelerometer bias √(VRW²/T + instability²) when estimated.
    fn sigmas(
        &self,
        f: &GnssEpoch,
        rest_s: f64,
        g: f64,
        since_level: f64,
        heading_sigma: f64,
    ) -> StartSigmas {
        let (n, c) = (&self.noise, &self.config);
        let t = rest_s.max(1e-3);
        let bg = (n.angle_random_walk.powi(2) / t + n.gyro_bias_instability.powi(2)).sqrt();
        let tilt = (n.velocity_random_walk / (g * t.sqrt()))
            .hypot(bg * since_level)
            .hypot(EARTH_RATE * since_level)
            .hypot(c.tilt_sigma_floor);
        let accel_bias_vertical = if c.vertical_accel_bias {
            (n.velocity_random_walk.powi(2) / t + n.accel_bias_instability.powi(2)).sqrt()
        } else {
            n.accel_bias_initial
        };
        let vel = f.velocity.expect("checked by can_start");
        StartSigmas {
            position_enu: f.sigma_enu,
            velocity_enu: vel.sigma_enu,
            tilt,
            heading: heading_sigma.hypot(c.heading_sigma_floor),
            gyro_bias: bg,
            accel_bias_vertical,
        }
    }
}

/// The level attitude (heading 0) of the mean specific force of `n`.
fn leveled(n: &Sums) -> UnitQuaternion<f64> {
    let u = n.f.normalize();
    let pitch = u.y.atan2(u.x.hypot(u.z));
    let roll = -u.x.atan2(u.z);
    Euler::new(roll, pitch, 0.0).to_quat()
}

/// `q` advanced by sample `s` with the mean rate of `n` removed (first order: the few seconds
/// of motion before the heading need no coning correction).
fn integrate(q: &UnitQuaternion<f64>, s: &ImuSample, n: &Sums) -> UnitQuaternion<f64> {
    let phi = s.dtheta() - n.w / n.t * s.dt;
    q * rotation_vector_to_quat(&phi)
}
