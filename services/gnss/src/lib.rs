//! `ins-gnss`: GNSS fixes for aiding the INS, read from recorded files or a byte stream.
//!
//! - [`fix`]: the [`GnssFix`] every reader yields (GPS time in ns, WGS-84 latitude,
//!   longitude, ellipsoidal height, σ ENU, optional ENU velocity, [`Quality`], satellites,
//!   source line).
//! - [`time`]: GPS week/time of week, calendar GPST (`2025/07/08 19:34:18.499`) and UTC with
//!   leap seconds, all as integer nanoseconds since the GPS epoch 1980-01-06.
//! - [`pos`]: the streaming RTKLIB `.pos` reader [`PosReader`].
//! - [`nmea`]: the incremental NMEA 0183 parser [`NmeaParser`] (`push(&[u8])`) and the file
//!   reader [`NmeaReader`] (GGA, RMC, VTG, GST, any talker).
//! - [`GnssFormat`] and [`GnssReader`]: format detection (content, then extension) and one
//!   iterator over either format.
//! - [`error`]: [`GnssError`], `file:line: field: problem`, exit statuses 21–27.
//!
//! No IPC and no process: an aiding stage reads fixes with these and matches
//! [`GnssFix::t_gps_ns`] against IMU samples timed in GPS nanoseconds.
//!
//! ```no_run
//! use ins_gnss::{GnssConfig, GnssReader, Quality};
//!
//! let fixes = GnssReader::open("gnss.pos", None, GnssConfig::default())?;
//! for fix in fixes {
//!     let fix = fix?; // names file, line and field
//!     if fix.quality == Quality::Fixed {
//!         println!("{} {:.7} {:.7}", fix.gpst_calendar(), fix.latitude_deg(), fix.longitude_deg());
//!     }
//! }
//! # Ok::<(), ins_gnss::GnssError>(())
//! ```

pub mod config;
mod detect;
pub mod error;
pub mod fix;
mod lines;
pub mod nmea;
pub mod pos;
pub mod time;

pub use config::{CalendarDate, GnssConfig};
pub use detect::{GnssFormat, GnssReader};
pub use error::{GnssError, GnssErrorKind};
pub use fix::{GnssFix, GnssVelocity, Quality};
pub use lines::MAX_LINE_BYTES;
pub use nmea::{NmeaParser, NmeaReader, NmeaStats};
pub use pos::PosReader;
