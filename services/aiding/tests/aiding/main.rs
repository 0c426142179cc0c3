//! Physics tests of `ins-aiding`: a full closed loop of `ins_navmath::Strapdown` and the filter
//! on exact IMU increments of closed-form trajectories, corrupted by our own seeded sensor
//! model, with GNSS from the truth. Every assertion compares against the truth or against an
//! independent computation (the nonlinear mechanization, published constants).
//!
//! Run in release: `cargo test --release -p ins-aiding`.

mod closed_loop;
mod constraints;
mod harness;
mod linearization;
mod sim;
mod stability;
