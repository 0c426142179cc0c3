//! The IMU sample every source yields: [`ImuRecord`], and its status bits [`status`].
//!
//! All fields are plain `u64`/`i64`/`f64` so the process can copy a record field by field into
//! the `#[repr(C)]` wire sample of the `messages` crate.

/// Status bits of [`ImuRecord::status`].
///
/// A record with `status == 0` is an ordinary, complete sample.
pub mod status {
    /// At least one axis of either triad hit the sensor range and was clamped (simulator),
    /// so the increments under-report the true motion.
    pub const SATURATED: u64 = 1 << 0;
    /// The sample is known to be invalid (reserved for sources that report it, e.g. a device
    /// status word); consumers must not integrate it. The replay readers never publish an
    /// invalid sample: they stop or skip it (see [`crate::ErrorPolicy`]).
    pub const INVALID: u64 = 1 << 1;
    /// Data are missing before this sample: the interval since the previous published record
    /// is longer than this record's `dt` (a gap in the file, or a skipped bad line).
    pub const GAP_BEFORE: u64 = 1 << 2;
}

/// One IMU sample: increments over one sample interval in the body frame
/// (x right, y forward, z up), as defined in `ALGORITHMS.md`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct ImuRecord {
    /// Consecutive number of the published record in this source, from 0. Skipped input
    /// does not consume a number; it is signalled by [`status::GAP_BEFORE`] instead.
    pub seq: u64,
    /// Sensor time at the end of the sample interval \[ns\].
    pub t_ns: i64,
    /// Length of the interval the increments cover \[s\].
    pub dt: f64,
    /// Angular increment Δθ = ∫ω_ib^b dt \[rad\], body RFU.
    pub dtheta: [f64; 3],
    /// Velocity increment Δv = ∫f^b dt [m/s], body RFU.
    pub dv: [f64; 3],
    /// Bit set of [`status`] flags.
    pub status: u64,
}

impl ImuRecord {
    /// End-of-interval time in seconds.
    pub fn t(&self) -> f64 {
        self.t_ns as f64 * 1e-9
    }

    /// Mean angular rate over the interval, Δθ/dt [rad/s].
    pub fn rate(&self) -> [f64; 3] {
        self.dtheta.map(|x| x / self.dt)
    }

    /// Mean specific force over the interval, Δv/dt [m/s²].
    pub fn specific_force(&self) -> [f64; 3] {
        self.dv.map(|x| x / self.dt)
    }

    /// Whether all bits of `flag` (one of [`status`]) are set.
    pub fn has(&self, flag: u64) -> bool {
        self.status & flag == flag
    }
}

/// Seconds to integer nanoseconds, rounded to the nearest (the time base of
/// [`ImuRecord::t_ns`]; the simulator uses it too).
pub fn seconds_to_ns(t: f64) -> i64 {
    (t * 1e9).round() as i64
}

/// Writes [`ImuRecord`]s in the project CSV replay format (`t,dthx,dthy,dthz,dvx,dvy,dvz`,
/// with the status as a further, ignored column), e.g. to save a simulated run.
pub struct ImuCsvWriter<W: std::io::Write> {
    out: W,
}

impl ImuCsvWriter<std::io::BufWriter<std::fs::File>> {
    /// Create (or truncate) `path` and write the header.
    pub fn create(path: impl AsRef<std::path::Path>) -> std::io::Result<Self> {
        Self::new(std::io::BufWriter::new(std::fs::File::create(path)?))
    }
}

impl<W: std::io::Write> ImuCsvWriter<W> {
    /// Write a comment and the header line to `out`.
    pub fn new(mut out: W) -> std::io::Result<Self> {
        writeln!(
            out,
            "# ins-driver IMU increments, body x right y forward z up, rad and m/s"
        )?;
        writeln!(out, "t,dthx,dthy,dthz,dvx,dvy,dvz,status")?;
        Ok(Self { out })
    }

    /// Append one record (17 significant digits: the replay reads back the same numbers).
    pub fn write(&mut self, r: &ImuRecord) -> std::io::Result<()> {
        writeln!(
            self.out,
            "{:.9},{:e},{:e},{:e},{:e},{:e},{:e},{}",
            r.t_ns as f64 * 1e-9,
            r.dtheta[0],
            r.dtheta[1],
            r.dtheta[2],
            r.dv[0],
            r.dv[1],
            r.dv[2],
            r.status
        )
    }

    /// Flush and return the inner writer.
    pub fn finish(mut self) -> std::io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}
