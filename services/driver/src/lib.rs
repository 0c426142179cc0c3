//! `ins-driver`: the only source of IMU samples for the rest of the system.
//!
//! Its own modules:
//!
//! - [`sensor`]: sensor error models (bias, scale, misalignment, white noise, Gauss–Markov,
//!   quantization, saturation) and the navigation / tactical / consumer-MEMS presets.
//! - [`trajectory`]: scripted segment motion (hold, accelerate, turn, climb, vibration) on
//!   the navmath `Trajectory` trait.
//! - [`sim`]: [`Simulator`] yielding an [`ImuRecord`] and a [`TruthRecord`] per sample;
//!   [`truth`]: the truth CSV writer.
//! - [`source`]: [`Source`], replay or simulation behind one `next_sample()`.
//! - [`pacer`]: [`Pacer`], real-time or speed-factor pacing on sample time.
//! - [`recorded`]: replay of an MCAP recording of a run (`ins run --record`).
//! - [`process`]: the `ins-driver` process (command line, publishing, end of stream).
//!
//! Re-exported from `ins-imu` (the record and the recorded-file formats) under the paths they
//! had here before:
//!
//! - [`replay`]: streaming readers of recorded files (project CSV, PSINS `.imu`, KF-GINS text)
//!   with a stop or skip-and-count [`ErrorPolicy`] and a [`ReplayReport`].
//! - [`record`]: the [`ImuRecord`] every source yields (increments Δθ, Δv in body RFU), its
//!   [`status`] bits, and [`ImuCsvWriter`] for the project CSV.
//! - [`error`]: [`ReplayError`] with `file:line: problem` messages and exit statuses.
//! - [`baro`]: the height aiding CSV reader.
//!
//! The process (IPC, back-pressure, progress display) is a thin loop over [`Source`]: see the
//! example in [`source`].
//!
//! Reading a recording (e.g. the PSINS lasergyro file) for alignment:
//!
//! ```no_run
//! use ins_driver::{Format, Replay, ReplayConfig};
//!
//! let mut replay = Replay::open("lasergyro.imu", Format::Psins, ReplayConfig::default())?;
//! let site = replay.psins_header().cloned().unwrap(); // latitude_deg, height_m, heading_deg()
//! let mut f_sum = [0.0; 3];
//! for sample in replay.by_ref() {
//!     let s = sample?;
//!     for i in 0..3 {
//!         f_sum[i] += s.dv[i];
//!     }
//! }
//! # let _ = (site, f_sum);
//! # Ok::<(), ins_driver::ReplayError>(())
//! ```
//!
//! Simulating a stationary tactical-grade IMU with known errors:
//!
//! ```
//! use ins_driver::sensor::{Grade, ImuErrors};
//! use ins_driver::{SimConfig, Simulator};
//! use ins_navmath::rotation::Euler;
//!
//! let errors = ImuErrors::preset(Grade::Tactical, 1);
//! let true_gyro_bias = errors.gyro.bias; // rad/s, to score an estimate against
//! let config = SimConfig { rate_hz: 100.0, duration_s: 10.0, errors, seed: 1 };
//! let site = (45f64.to_radians(), 10f64.to_radians(), 100.0);
//! let sim = Simulator::stationary(site, Euler::from_degrees(0.5, -0.3, 30.0), config).unwrap();
//! for (imu, truth) in sim {
//!     // imu: ImuRecord (measured); truth: position, velocity, attitude, applied biases
//!     # let _ = (imu, truth, true_gyro_bias);
//! }
//! ```

pub mod pacer;
pub mod process;
pub mod recorded;
pub mod sensor;
pub mod sim;
pub mod source;
pub mod trajectory;
pub mod truth;

pub use ins_imu::{baro, error, record, replay, xsens};

pub use error::{ErrorKind, ErrorPolicy, ReplayError, ReplayReport};
pub use pacer::{InvalidSpeed, Pace, Pacer};
pub use record::{ImuCsvWriter, ImuRecord, status};
pub use replay::{Format, PsinsHeader, RangeLimits, Replay, ReplayConfig};
pub use sim::{SimConfig, SimError, Simulator};
pub use source::Source;
pub use truth::{TruthCsvWriter, TruthRecord};
