//! The configuration tuned for the consumer MEMS unit of the shared car drive
//! (`shared/data/gnss-drive`), and why. Every figure is a property of the unit, the car or the
//! receiver, measured on the drive's data (with the GNSS as the only reference) or taken from
//! the unit's class; none is fitted to the outage score, and the score is checked with each
//! main figure doubled and halved (`examples/gnss_drive_sweep.rs`, the table in the tests'
//! docs, `tests/gnss_drive.rs`).
//!
//! # Process noise: the unit as it is in the car
//!
//! The datasheet's 0.0038 °/s/√Hz and 70 µg/√Hz are the sensor at rest. In the car its
//! samples carry the engine's and the road's vibration. The white-noise density from the first
//! differences of the samples, σ(x_k − x_{k−1}) √(Δt/2), sensor axes (x back, y right, z up):
//!
//! | segment (s after the first fix) | gyro x, y, z [°/s/√Hz] | accelerometer x, y, z [m/s²/√Hz] |
//! |---|---|---|
//! | parked, engine idling (5–35) | 0.070 0.269 0.009 | 0.007 0.009 0.015 |
//! | streets (60–100) | 0.21 0.70 0.040 | 0.069 0.028 0.049 |
//! | fastest (280–310) | 0.31 1.13 0.056 | 0.075 0.043 0.068 |
//! | parking lot (340–440) | 0.13 0.40 0.034 | 0.051 0.025 0.033 |
//!
//! Hence the filter's white noise: tilt ARW 0.5 °/s/√Hz (the RMS of the two horizontal gyros on
//! the streets), heading ARW 0.05 °/s/√Hz (the z gyro's,
//! [`ImuNoise::vertical_angle_random_walk`]: the horizontal gyros are 10–20 times noisier, and
//! one figure for both would either drown the heading or starve the tilt), VRW 0.06 m/s²/√Hz
//! (the horizontal accelerometers at speed). With them the filter is consistent: the positions'
//! mean NIS while aided is 1.35 (3 expected: the receiver's 1 cm is a little pessimistic) and
//! each outage's error ends within its filter σ (the test). With the datasheet's figures the
//! filter believes its solution to a few cm after a 15 s outage and rejects every fix after it.
//!
//! Bias instabilities (random walks of density 2σ²/τ, [`BiasProcess::RandomWalk`], τ = 300 s):
//! 10 °/h for the gyros (the z gyro's Allan floor at rest, 0.0026 °/s at 8 s), 200 µg for the
//! accelerometers (their floor, 0.002 m/s²); ×2 and ÷2 change no outage by more than 0.1 m:
//! 15 s is too short for the biases to wander, what matters is how well the turn-on biases were
//! estimated before. Turn-on: the gyro biases come from the rest mean of the alignment (σ from
//! it); the accelerometers' horizontal σ is 10 mg (a consumer unit's; halving it makes
//! outage 2 better and others worse, so it is not tuned), the vertical one is measured at the
//! alignment (|f̄| = 9.93 m/s² against a normal gravity of 9.796: 13.7 mg). The scale-factor
//! states stay off (the 15-state path): on, the result is no better (sweep).
//!
//! # GNSS
//!
//! Fixed solutions with their reported σ (≈ 1 cm; factor 1), float ×3 (8 epochs), floors 1 cm
//! and 1 cm/s. The `.pos` velocities are the backward differences of the positions (at 50 s:
//! reported (v_N, v_E) = (1.037, −1.528), backward difference (0.980, −1.533), central
//! (1.091, −1.618)), so they are valid half an epoch, 0.125 s, before their fix
//! ([`DriveConfig::gnss_velocity_delay_s`]); taken as instantaneous, 171 fixes are gated and
//! the aided RMS is 0.14 m. The IMU's clock drifts against GPS from 0 (the first 200 s) to
//! about +0.1 s (from 400 s on: the gyros' yaw rate matches the GNSS course rate only with the
//! IMU's times moved back by that much, [`crate::drive::clock`]). Tracking it
//! ([`crate::drive::clock::ClockOffset`], on by `clock.enabled`) moves the aided RMS from 1.8 to
//! 1.6 cm and the outages of the second half by a few decimetres, but its estimate wanders by
//! ±25 ms in the first minutes (few turns above 3 m/s), which is worth a metre on outage 2
//! (5.3 m untracked, 5.5–6.5 m tracked): it stays off, the fixes are matched at their GPS
//! times on the IMU's clock as the file gives it (with the README's −0.125 s). After 8 rejected
//! positions in a row (2 s) the filter is reset ([`DriveConfig::gnss_reset_after`]); in the
//! tuned run it never is.
//!
//! # Non-holonomic constraint
//!
//! It holds at the rear axle, on the ground, not at the roof-mounted IMU. The lateral velocity
//! of the IMU in a GNSS-aided run with a weak constraint (σ 1 m/s), regressed on the yaw and roll
//! rates, v_right = −d ω_z + h ω_y (+ a side slip K a_lat), gives d = 0.24–0.47 m (the IMU ahead
//! of the axle) and h = 0.46–0.66 m (above the roll axis) over the drive's segments, residual
//! 3–9 cm/s: the lever arm [0, −0.3, −0.6] m ([`FilterConfig::nhc_lever_arm_b`]; at the IMU
//! instead, the mean is 2.5 m). The mounting matrix leaves no yaw to correct (the same fit:
//! −0.2…+0.1°). σ lateral 0.3 m/s: those residuals are correlated over a turn (the slip follows
//! the lateral acceleration, K = 0.01–0.05 s, over 1–2 s), so at ~8 Hz each update is worth
//! 0.08 √(1.5 s/0.12 s) ≈ 0.3 m/s. σ vertical 1 m/s: the body pitches against its velocity on its
//! suspension (about 1° per m/s² braking or accelerating, 0.17 m/s at 10 m/s, for seconds); a
//! tight vertical constraint turns that pitch into gravity along the track (g·1° = 0.17 m/s²),
//! a loose one still bounds the vertical velocity. Above 1 m/s only (turning on the spot,
//! rolling back and ZUPT below).
//!
//! # ZUPT/ZARU and the rest detectors
//!
//! Navigation's detector (0.5 s window): σ|f| < 0.1 m/s², mean |ω| < 1.2 °/s; the drive's stops
//! have 0.02–0.06 m/s² and 0.35–0.9 °/s. Creeping at 0.2–0.6 m/s after a stop looks the same
//! (0.05 m/s², 0.75 °/s): a fix faster than 0.1 m/s vetoes it while fixes come, and in an
//! outage the solution's own speed must be below 1 m/s (the largest velocity error of a 15 s
//! outage here is 0.8 m/s). ZUPT σ 2 cm/s, ZARU 1e-4 rad/s plus ARW²/T. The alignment's rest
//! detector is sized for the idling engine (0.12–0.2 m/s², 1.6–2.8 °/s: σ|f| < 0.25 m/s²,
//! |ω| < 4 °/s), with the GNSS speed below 0.1 m/s and a 0.5 s guard; on the drive a jolt at
//! 23.3 s (σ|f| 0.33) ends the first rest and the leveling takes the 13.7 s after it.
//!
//! # Heading from motion
//!
//! The first fix faster than 0.4 m/s (38.50 s after the first fix, 0.47 m/s): σ = 0.06/0.47 ⊕
//! 1° (the slip and mounting yaw at walking speed) = 7.5°. The filter refines it in the 1.5 s
//! before the first outage through the 1 cm positions: a heading error φ drifts the solution
//! across the track by ½ a t² φ (the car accelerates at 0.5 m/s²).
//!
//! # Mechanization and feedback
//!
//! Local level (40° N; [`crate::drive::stages`] says why not wander azimuth), three-sample
//! coning, frame-rate lag L = 64, feedback lag D = 64, decimation 10 (0.1 s), at most one
//! correction per 25 samples, the vertical channel free (pure inertial, damped by the GNSS
//! height), 99.9 % gate.
//!
//! # What it gives, and how fragile that is
//!
//! The README's test (11 outages of 15 s): per-outage maxima 1.0 5.3 1.3 1.0 1.9 1.2 1.7 0.6
//! 1.0 2.7 1.0 m, mean 1.71 m, worst 5.29 m (targets 3 and 6; the public filter of the README
//! 4.8 and 10.3); aided, the filter's prediction of each fix 1.8 cm RMS (0.9 cm after it, the
//! stages' own output, D samples behind, 4.7 cm). With each figure above ×2 and ÷2 in turn
//! (the ARWs together, VRW, both bias instabilities, the horizontal accelerometer turn-on σ,
//! both NHC σ's, the NHC lever arm, the NHC speed, the GNSS σ, the ZUPT σ and thresholds, the
//! heading speed) the mean stays within 1.5–2.7 m and the aided RMS within 1.7–3.2 cm; the
//! worst outage exceeds 6 m in five of those 26 variants (6.0–6.8 m: tilt ARW ÷2, turn-on
//! accelerometer σ ×2, NHC vertical σ ÷2, NHC lever arm ×2, and 6.5 m with the clock tracked),
//! always outage 2. Outage 2 (85–100 s, 11 m/s, over the crest of the hill) is the limit of
//! this unit without an odometer or a barometer: its error is along the track, from a 0.3–0.4°
//! difference between the gyro-integrated pitch and the aided pitch that builds up in the 3 s
//! at the crest (0.06 m/s² of gravity along the track); nothing the filter sees during the
//! outage measures the speed along the track or the pitch against gravity. Without the NHC the
//! mean is 7.8 m, with it at the IMU instead of the rear axle 2.8 m.

use ins_navmath::{ConingOrder, Mechanization, StrapdownConfig};

use crate::config::{BiasProcess, FilterConfig, InitialSigmas, QualityFactors};
use crate::drive::align::{AlignmentConfig, HeadingSource};
use crate::drive::{DriveConfig, NhcConfig, VerticalChannel, ZuptConfig, outage};
use crate::noise::{DEG_PER_H, ImuNoise, STANDARD_GRAVITY};
use crate::stationary::StationaryConfig;

const DEG: f64 = std::f64::consts::PI / 180.0;
const UG: f64 = 1e-6 * STANDARD_GRAVITY;

/// The gyro white noise in the car [°/s/√Hz] (module docs; datasheet 0.0038).
pub const ARW_DEG_PER_S_SQRT_HZ: f64 = 0.5;

/// The z gyro's white noise in the car [°/s/√Hz] (module docs).
pub const ARW_UP_DEG_PER_S_SQRT_HZ: f64 = 0.05;

/// The accelerometer white noise in the car [m/s²/√Hz] (module docs; datasheet 70 µg/√Hz,
/// 6.9e-4).
pub const VRW_M_PER_S2_SQRT_HZ: f64 = 0.06;

/// The unit's noise figures as the filter uses them (module docs).
pub fn drive_noise() -> ImuNoise {
    ImuNoise {
        angle_random_walk: ARW_DEG_PER_S_SQRT_HZ * DEG,
        vertical_angle_random_walk: ARW_UP_DEG_PER_S_SQRT_HZ * DEG,
        velocity_random_walk: VRW_M_PER_S2_SQRT_HZ,
        gyro_bias_instability: 10.0 * DEG_PER_H,
        gyro_bias_correlation_time: 300.0,
        gyro_bias_random_walk: 0.0,
        accel_bias_instability: 200.0 * UG,
        accel_bias_correlation_time: 300.0,
        accel_bias_random_walk: 0.0,
        gyro_bias_initial: 0.1 * DEG,
        accel_bias_initial: 10_000.0 * UG,
        gyro_scale_initial: 0.005,
        accel_scale_initial: 0.005,
        gyro_scale_random_walk: 0.0,
        accel_scale_random_walk: 0.0,
    }
}

impl DriveConfig {
    /// The tuned configuration for the shared drive (module docs), outages none: add
    /// [`outage::standard`] for the test.
    pub fn consumer_car() -> Self {
        let noise = drive_noise();
        let filter = FilterConfig {
            noise,
            initial: InitialSigmas::default(),
            scale_factors: false,
            bias_process: BiasProcess::RandomWalk,
            gate_probability: 0.999,
            quality: QualityFactors {
                fixed: 1.0,
                float: 3.0,
                dgps: 5.0,
                single: 10.0,
                position_floor: 0.01,
                velocity_floor: 0.01,
            },
            zupt_sigma: 0.02,
            zaru_sigma: 1e-4,
            nhc_sigma: [0.3, 1.0],
            lever_arm_b: [-0.05, 0.0, 0.0],
            nhc_lever_arm_b: [0.0, -0.3, -0.6],
            c_vb: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            decimation: 10,
            feedback_lag: 64,
            feedback_interval: 25,
            ..FilterConfig::default()
        };
        let dt = 0.01;
        DriveConfig {
            filter,
            strapdown: StrapdownConfig {
                mechanization: Mechanization::LocalLevel,
                coning: ConingOrder::ThreeSample,
                ..StrapdownConfig::default()
            },
            frame_rate_lag: 64,
            alignment: AlignmentConfig {
                detector: StationaryConfig {
                    window: 50,
                    max_force_std: 0.25,
                    max_rate: 4.0 * DEG,
                },
                rest_speed: 0.1,
                min_rest_s: 5.0,
                guard_s: 0.5,
                heading: HeadingSource::FromMotion { min_speed: 0.4 },
                heading_sigma_floor: 1.0 * DEG,
                tilt_sigma_floor: 0.02 * DEG,
                vertical_accel_bias: true,
            },
            zupt: ZuptConfig {
                enabled: true,
                detector: StationaryConfig {
                    window: 50,
                    max_force_std: 0.1,
                    max_rate: 1.2 * DEG,
                },
                rest_speed: 0.1,
                every: 10,
                max_speed: 1.0,
            },
            nhc: NhcConfig {
                enabled: true,
                min_speed: 1.0,
                every: 10,
            },
            vertical: VerticalChannel::Free,
            gnss_velocity: true,
            gnss_velocity_delay_s: 0.125,
            gnss_reset_after: 8,
            // Measured, not tracked: see the module docs.
            clock: crate::drive::clock::ClockOffsetConfig {
                enabled: false,
                ..Default::default()
            },
            outages: Vec::new(),
            imu_dt: dt,
        }
    }

    /// [`DriveConfig::consumer_car`] with the README's outage test for data spanning
    /// `span_s` seconds after the first fix.
    pub fn consumer_car_outage_test(span_s: f64) -> Self {
        DriveConfig {
            outages: outage::standard(span_s),
            ..Self::consumer_car()
        }
    }
}
