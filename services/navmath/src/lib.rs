//! `ins-navmath`: the navigation mathematics of the strapdown INS (pure computation, no IPC).
//!
//! - [`earth`]: WGS-84 / Krasovsky ellipsoids, radii of curvature, earth and transport rate,
//!   normal gravity, geodetic ↔ ECEF;
//! - [`rotation`]: Euler angles, DCM, quaternion and rotation vector under the project
//!   conventions (ENU navigation frame, body x right / y forward / z up,
//!   C_b^n = Rz(−ψ)·Rx(θ)·Ry(γ));
//! - [`reference`]: closed-form trajectories and exact IMU increments by quadrature
//!   (independent of the mechanization; also the simulator's truth);
//! - [`strapdown`]: the mechanization (local-level ENU or wander azimuth), two-sample coning
//!   and sculling, baro-damped or held vertical channel;
//! - [`halves`]: the same mechanization as two halves (attitude; velocity and position) with
//!   plain-data states, for the attitude and navigation stage processes.
//!
//! All conventions and equations follow `shared/ALGORITHMS.md`; quantities are SI and radians.

pub mod earth;
pub mod halves;
pub mod reference;
pub mod rotation;
pub mod strapdown;

pub use earth::{
    EARTH_RATE, Ellipsoid, GM, GravityModel, c_ne, earth_rate_e, earth_rate_n, transport_rate,
};
pub use halves::{
    AttitudeState, AttitudeUpdate, FrameRatePredictor, NavigationState, NavigationUpdate,
};
pub use rotation::{
    Euler, dcm_to_rotation_vector, quat_to_rotation_vector, rotation_vector_to_dcm,
    rotation_vector_to_quat, skew,
};
pub use strapdown::{
    AidingError, ConingOrder, HeightMode, InitError, InitialState, Mechanization, NavState,
    Solution, StepError, Strapdown, StrapdownConfig,
};
