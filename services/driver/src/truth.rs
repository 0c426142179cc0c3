//! Truth of a simulated sample ([`TruthRecord`]) and its CSV file ([`TruthCsvWriter`]).
//!
//! The truth file has `#` comment lines, then the header
//! `seq,t,lat_deg,lon_deg,h_m,ve,vn,vu,roll_deg,pitch_deg,heading_deg,bgx,bgy,bgz,bax,bay,baz`
//! and one line per sample: sequence number, end-of-interval time \[s\], geodetic position,
//! ENU velocity [m/s], Euler angles (`ALGORITHMS.md` conventions) \[deg\] at the end of the
//! interval, and the total gyro [rad/s] and accelerometer [m/s²] biases applied to that
//! sample (constant + Gauss–Markov), so calibration and alignment can be scored.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

/// True state at the end of a simulated sample interval (SI units, radians).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct TruthRecord {
    /// Sequence number of the [`crate::ImuRecord`] it belongs to.
    pub seq: u64,
    /// End-of-interval time \[ns\].
    pub t_ns: i64,
    /// Geodetic latitude \[rad\].
    pub latitude: f64,
    /// Longitude \[rad\].
    pub longitude: f64,
    /// Height above the ellipsoid \[m\].
    pub height: f64,
    /// Velocity east, north, up [m/s].
    pub velocity: [f64; 3],
    /// Roll γ, right wing down positive \[rad\].
    pub roll: f64,
    /// Pitch θ, nose up positive \[rad\].
    pub pitch: f64,
    /// Heading ψ, clockwise from north, 0..2π \[rad\].
    pub heading: f64,
    /// Total gyro bias applied to this sample [rad/s].
    pub gyro_bias: [f64; 3],
    /// Total accelerometer bias applied to this sample [m/s²].
    pub accel_bias: [f64; 3],
}

/// The truth CSV header line.
pub const TRUTH_CSV_HEADER: &str =
    "seq,t,lat_deg,lon_deg,h_m,ve,vn,vu,roll_deg,pitch_deg,heading_deg,bgx,bgy,bgz,bax,bay,baz";

/// Writes [`TruthRecord`]s as CSV (see the module docs).
pub struct TruthCsvWriter<W: Write> {
    out: W,
}

impl TruthCsvWriter<BufWriter<File>> {
    /// Create (or truncate) `path` and write the header.
    pub fn create(path: impl AsRef<Path>) -> io::Result<Self> {
        Self::new(BufWriter::new(File::create(path)?))
    }
}

impl<W: Write> TruthCsvWriter<W> {
    /// Write the comment and header lines to `out`.
    pub fn new(mut out: W) -> io::Result<Self> {
        writeln!(
            out,
            "# ins-driver simulation truth; angles in degrees, biases in rad/s and m/s^2"
        )?;
        writeln!(out, "{TRUTH_CSV_HEADER}")?;
        Ok(Self { out })
    }

    /// Append one record.
    pub fn write(&mut self, r: &TruthRecord) -> io::Result<()> {
        writeln!(
            self.out,
            "{},{:.9},{:.11},{:.11},{:.6},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:e},{:e},{:e},{:e},{:e},{:e}",
            r.seq,
            r.t_ns as f64 * 1e-9,
            r.latitude.to_degrees(),
            r.longitude.to_degrees(),
            r.height,
            r.velocity[0],
            r.velocity[1],
            r.velocity[2],
            // `+ 0.0` turns −0 into 0 so files do not show "-0.000000000".
            r.roll.to_degrees() + 0.0,
            r.pitch.to_degrees() + 0.0,
            r.heading.to_degrees() + 0.0,
            r.gyro_bias[0],
            r.gyro_bias[1],
            r.gyro_bias[2],
            r.accel_bias[0],
            r.accel_bias[1],
            r.accel_bias[2],
        )
    }

    /// Flush and return the inner writer.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}
