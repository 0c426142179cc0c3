//! `ins-imu`: the IMU increment record and the recorded-file formats.
//!
//! - [`record`]: the [`ImuRecord`] every IMU source yields (increments Δθ, Δv in body RFU), its
//!   [`status`] bits, and [`ImuCsvWriter`] for the project CSV.
//! - [`replay`]: streaming readers of recorded files (project CSV, PSINS `.imu`, KF-GINS text,
//!   and a described CSV of another logger's columns, units and mounting through a
//!   [`CsvDescription`]) with a stop or skip-and-count [`ErrorPolicy`] and a [`ReplayReport`].
//! - [`error`]: [`ReplayError`] with `file:line: problem` messages and exit statuses.
//! - [`baro`]: the height aiding CSV reader.
//! - [`xsens`]: live input from an Xsens MTi (MTData2 frames: framing, resynchronization,
//!   DeltaQ/DeltaV, sensor time and gaps, mounting) and an encoder of such frames for tests.
//!
//! No IPC and no process: the driver (`ins-driver`) publishes what these readers yield, and
//! the calibration and alignment libraries read recordings with them directly.
//!
//! Reading a recording (e.g. the PSINS lasergyro file) for alignment:
//!
//! ```no_run
//! use ins_imu::{Format, Replay, ReplayConfig};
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
//! # Ok::<(), ins_imu::ReplayError>(())
//! ```

pub mod baro;
pub mod error;
pub mod record;
pub mod replay;
pub mod xsens;

pub use error::{ErrorKind, ErrorPolicy, ReplayError, ReplayReport};
pub use record::{ImuCsvWriter, ImuRecord, status};
pub use replay::{CsvDescription, Format, PsinsHeader, RangeLimits, Replay, ReplayConfig};
