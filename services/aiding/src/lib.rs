//! `ins-aiding`: loosely coupled GNSS/INS aiding of the strapdown solution by a closed-loop
//! error-state (indirect) extended Kalman filter (ALGORITHMS.md "Aiding"; Groves, *Principles
//! of GNSS, Inertial, and Multisensor Integrated Navigation Systems*, 2nd ed., ch. 14;
//! Titterton & Weston, ch. 12–13). Pure computation: no IPC, no allocation per step.
//!
//! # Sign conventions (used everywhere in this crate)
//!
//! - Frames as in ALGORITHMS.md: navigation frame ENU, body x right / y forward / z up.
//! - **Errors are computed minus true**: δr = r̂ − r (metres East, North, Up:
//!   δr_E = (λ̂ − λ)(R_N + h) cos φ, δr_N = (φ̂ − φ)(R_M + h), δr_U = ĥ − h), δv = v̂ − v (ENU).
//! - **Attitude error** φ (rad, ENU): Ĉ_b^n = (I − [φ×]) C_b^n, so the true attitude is
//!   C_b^n = (I + [φ×]) Ĉ_b^n: the computed quaternion rotated on the left by the rotation vector
//!   φ. For a level attitude the heading error is ψ̂ − ψ = φ_U.
//! - **Sensor model** per axis: measured = (1 + s)·true + b + noise. The compensated output is
//!   (measured − b̂)/(1 + ŝ); the filter's sensor states b_g, b_a, s_g, s_a are the *residual*
//!   errors of the compensated output (computed minus true again):
//!   δω = ω̂ − ω = b_g + diag(ω^b) s_g, δf = f̂ − f = b_a + diag(f^b) s_a.
//! - **Measurements** are formed as z = predicted − measured = H δx + noise, so H is the
//!   Jacobian of the predicted measurement with respect to the error state.
//! - A [`Correction`] is an estimated error: the navigation solution is corrected by
//!   *removing* it ([`apply_correction`]).
//!
//! # States (21, in this order)
//!
//! δr, δv, φ, b_g (rad/s, body), b_a (m/s², body), s_g, s_a (dimensionless, body axes); see
//! [`state`]. With [`FilterConfig::scale_factors`] off the scale-factor rows and columns of P
//! and Q stay exactly zero.
//!
//! # Error dynamics (local-level ENU, φ-angle form; [`dynamics`])
//!
//! δṙ = δv + curvature terms; δv̇ = f^n × φ + C_b^n δf − (2ω_ie + ω_en) × δv
//! − (2δω_ie + δω_en) × v + δg; φ̇ = −ω_in × φ + δω_in − C_b^n δω; biases first-order
//! Gauss–Markov or (the default, [`BiasProcess`]) random constant plus random walk; scale
//! factors random constants plus optional random walks. All the Earth-rate and transport-rate
//! cross terms from δv and δr are kept (δω_ie from δr_N; δω_en from δv_E, δv_N, δr_N, δr_U)
//! and the vertical gravity gradient δg_U = 2g/R δr_U (the vertical channel's instability,
//! ALGORITHMS.md "Vertical channel"). A test checks them against the nonlinear mechanization
//! of `ins-navmath`.
//!
//! The filter is local-level: it refuses solutions at |φ| ≥ 90° (tan φ in ω_en), though the
//! corrections can be applied to a wander-azimuth mechanization ([`apply_to_nav_state`]).
//!
//! # Modules
//!
//! - [`noise`]: IMU noise figures ([`ImuNoise`]) with the simulator's grade presets;
//! - [`config`]: [`FilterConfig`] and its validation;
//! - [`dynamics`]: the system matrix F, its discretization (Φ, Q_k) and Van Loan's reference;
//! - [`blocks`]: the propagation the filter runs, in the blocks of F (Φ to third order, Q_k by
//!   Simpson, Φ P Φᵀ on the non-zero blocks; the 15-state path without scale factors);
//! - [`filter`]: [`ErrorStateFilter`]: propagation, gated Joseph-form updates, counters;
//! - [`measurement`]: the measurement models (GNSS position/velocity with lever arm, ZUPT, ZARU,
//!   non-holonomic constraint, height);
//! - [`correction`]: [`NavPoint`], [`Correction`] application, delayed-feedback prediction,
//!   accumulated sensor compensation;
//! - [`aided`]: [`AidedFilter`], the driver a stage runs sample by sample, with the
//!   in-flight-correction bookkeeping of a fixed feedback lag;
//! - [`stationary`]: [`StationaryDetector`] and the course over ground;
//! - [`chi2`]: χ² quantiles for the innovation gate;
//! - [`drive`]: the whole aided run of a car (alignment from GNSS motion, the stages' halves,
//!   delayed feedback, outages, scoring against RTK), offline in sample order: the reference
//!   the multi-process stages reproduce, with the configuration tuned for the shared drive.

pub mod aided;
pub mod blocks;
pub mod chi2;
pub mod config;
pub mod correction;
pub mod drive;
pub mod dynamics;
pub mod filter;
pub mod measurement;
pub mod noise;
pub mod process;
pub mod stage;
pub mod state;
pub mod stationary;

pub use aided::{AidedFilter, AidedFilterState, Feedback, StepError};
pub use config::{BiasProcess, ConfigError, FilterConfig, InitialSigmas, QualityFactors};
pub use correction::{
    ImuCompensation, NavPoint, apply_correction, apply_to_attitude_state, apply_to_nav_state,
    apply_to_navigation_state, correct_imu, propagate_correction,
};
pub use dynamics::ErrorModel;
pub use filter::{Counters, ErrorStateFilter, FilterState, KindCounters, UpdateOutcome};
pub use measurement::{
    GnssPosition, GnssQuality, GnssVelocity, HeightFix, Measurement, MeasurementKind, ZeroRate,
};
pub use noise::{Datasheet, ImuNoise, VelocityRandomWalk};
pub use state::{Correction, Covariance, StateVector};
pub use stationary::{CourseOverGround, StationaryConfig, StationaryDetector, course_over_ground};
