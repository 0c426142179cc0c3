//! The run's traces next to `solution.csv`, for `ins report`: the alignment state and the
//! simulator's truth on the 0.1 s grid of sample time, and the health over wall time.
//!
//! - `alignment.csv`: `t,phase,roll_deg,pitch_deg,heading_deg,sigma_roll_deg,
//!   sigma_pitch_deg,sigma_heading_deg,residual_accel,heading_rate_deg_s`
//! - `truth.csv` (simulated runs): `t,lat_deg,lon_deg,h_m,ve,vn,vu,roll_deg,pitch_deg,
//!   heading_deg`
//! - `health.csv`: `wall_s,t,imu_samples,imu_rate_hz,latency_p50_us,latency_p99_us,dropped,
//!   lost,imu_gaps,level` (a row per health status, about every heartbeat period)
//!
//! They are written beside the solution and never change it; a failure to write them is
//! reported once and the run goes on. A resumed run appends to them.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use ins_messages::{AlignmentState, HealthStatus, Mode, TruthSample};

use crate::output::ROW_SPACING_NS;

/// Header of `alignment.csv`.
pub const ALIGNMENT_HEADER: &str = "t,phase,roll_deg,pitch_deg,heading_deg,sigma_roll_deg,\
sigma_pitch_deg,sigma_heading_deg,residual_accel,heading_rate_deg_s";
/// Header of `truth.csv`.
pub const TRUTH_HEADER: &str = "t,lat_deg,lon_deg,h_m,ve,vn,vu,roll_deg,pitch_deg,heading_deg";
/// Header of `health.csv`.
pub const HEALTH_HEADER: &str =
    "wall_s,t,imu_samples,imu_rate_hz,latency_p50_us,latency_p99_us,dropped,lost,imu_gaps,level";

/// One CSV trace, opened at its first row, decimated on the grid of sample time.
struct Trace {
    path: PathBuf,
    header: &'static str,
    out: Option<BufWriter<File>>,
    next_ns: Option<i64>,
}

impl Trace {
    fn new(dir: &Path, name: &str, header: &'static str) -> Trace {
        Trace {
            path: dir.join(name),
            header,
            out: None,
            next_ns: None,
        }
    }

    /// Whether a row at sample time `t_ns` is due: the grid of the solution's rows (the first
    /// sample, then the first at or after each row spacing from it), so that the truth's rows
    /// fall on the very samples of the solution's.
    fn due(&mut self, t_ns: i64) -> bool {
        if self.next_ns.is_some_and(|n| t_ns < n) {
            return false;
        }
        let mut next = self.next_ns.unwrap_or(t_ns);
        while next <= t_ns {
            next += ROW_SPACING_NS;
        }
        self.next_ns = Some(next);
        true
    }

    fn write(&mut self, line: &str, append: bool) -> std::io::Result<()> {
        if self.out.is_none() {
            let exists = append && self.path.metadata().is_ok_and(|m| m.len() > 0);
            let file = OpenOptions::new()
                .create(true)
                .write(true)
                .append(exists)
                .truncate(!exists)
                .open(&self.path)?;
            let mut w = BufWriter::new(file);
            if !exists {
                writeln!(w, "{}", self.header)?;
            }
            self.out = Some(w);
        }
        match self.out.as_mut() {
            Some(w) => writeln!(w, "{line}"),
            None => Ok(()),
        }
    }
}

/// The traces of a run with an output folder.
pub struct Traces {
    alignment: Trace,
    truth: Trace,
    health: Trace,
    started: Instant,
    append: bool,
    failed: bool,
}

impl Traces {
    /// The traces in `dir` (nothing is written without an output folder).
    pub fn new(dir: Option<&Path>) -> Option<Traces> {
        let dir = dir?;
        Some(Traces {
            alignment: Trace::new(dir, "alignment.csv", ALIGNMENT_HEADER),
            truth: Trace::new(dir, "truth.csv", TRUTH_HEADER),
            health: Trace::new(dir, "health.csv", HEALTH_HEADER),
            started: Instant::now(),
            append: false,
            failed: false,
        })
    }

    /// A resumed run: the rows go on after those of the run it continues.
    pub fn resumed(&mut self) {
        self.append = true;
    }

    fn check(&mut self, r: std::io::Result<()>, what: &str) {
        if let Err(e) = r
            && !self.failed
        {
            self.failed = true;
            eprintln!("ins: warning: cannot write {what} ({e}); the solution is not affected");
        }
    }

    /// An alignment report (before the navigation starts).
    pub fn on_alignment(&mut self, r: &AlignmentState) {
        if !self.alignment.due(r.header.sensor_time_ns) {
            return;
        }
        let line = format!(
            "{:.6},{},{:.6},{:.6},{:.6},{:.6e},{:.6e},{:.6e},{:.6e},{:.6e}",
            r.header.sensor_time_ns as f64 * 1e-9,
            Mode::from_wire(r.phase).map(Mode::name).unwrap_or("idle"),
            r.euler[0].to_degrees(),
            r.euler[1].to_degrees(),
            r.euler[2].to_degrees().rem_euclid(360.0),
            r.sigma[0].to_degrees(),
            r.sigma[1].to_degrees(),
            r.sigma[2].to_degrees(),
            r.residual_accel,
            r.heading_rate.to_degrees(),
        );
        let res = self.alignment.write(&line, self.append);
        self.check(res, "alignment.csv");
    }

    /// A truth sample of the simulator.
    pub fn on_truth(&mut self, t: &TruthSample) {
        if t.header.is_end_of_stream() || !self.truth.due(t.header.sensor_time_ns) {
            return;
        }
        let line = format!(
            "{:.6},{:.9},{:.9},{:.4},{:.4},{:.4},{:.4},{:.6},{:.6},{:.6}",
            t.header.sensor_time_ns as f64 * 1e-9,
            t.lat.to_degrees(),
            t.lon.to_degrees(),
            t.height,
            t.vel_enu[0],
            t.vel_enu[1],
            t.vel_enu[2],
            t.euler[0].to_degrees(),
            t.euler[1].to_degrees(),
            t.euler[2].to_degrees().rem_euclid(360.0),
        );
        let res = self.truth.write(&line, self.append);
        self.check(res, "truth.csv");
    }

    /// A health status, with the stages' dropped and lost counts summed from their heartbeats.
    pub fn on_health(&mut self, h: &HealthStatus, dropped: u64, lost: u64) {
        let line = format!(
            "{:.3},{:.6},{},{:.3},{:.1},{:.1},{},{},{},{}",
            self.started.elapsed().as_secs_f64(),
            h.header.sensor_time_ns as f64 * 1e-9,
            h.imu_samples,
            h.imu_rate_hz,
            h.latency_p50_ns as f64 * 1e-3,
            h.latency_p99_ns as f64 * 1e-3,
            dropped,
            lost,
            h.imu_gaps,
            match h.level {
                ins_messages::HEALTH_OK => "ok",
                ins_messages::HEALTH_DEGRADED => "degraded",
                _ => "fault",
            }
        );
        let res = self.health.write(&line, self.append);
        self.check(res, "health.csv");
    }

    /// Flushes the files.
    pub fn finish(&mut self) {
        for (t, name) in [
            (&mut self.alignment, "alignment.csv"),
            (&mut self.truth, "truth.csv"),
            (&mut self.health, "health.csv"),
        ] {
            if let Some(w) = t.out.as_mut()
                && let Err(e) = w.flush()
            {
                eprintln!("ins: warning: cannot write {name} ({e})");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_fall_on_the_grid_of_sample_time() {
        let dir = tempfile::tempdir().unwrap();
        let mut t = Traces::new(Some(dir.path())).unwrap();
        // 100 Hz for 0.35 s: rows at the first sample, then every 0.1 s from it.
        for k in 1..=35i64 {
            let mut r = AlignmentState::default();
            r.header.sensor_time_ns = k * 10_000_000;
            r.phase = Mode::FineLeveling as u32;
            r.sigma = [1e-3, 2e-3, 3e-2];
            t.on_alignment(&r);
        }
        t.finish();
        let text = std::fs::read_to_string(dir.path().join("alignment.csv")).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], ALIGNMENT_HEADER);
        let times: Vec<&str> = lines[1..]
            .iter()
            .map(|l| l.split(',').next().unwrap())
            .collect();
        assert_eq!(times, ["0.010000", "0.110000", "0.210000", "0.310000"]);
        assert!(lines[1].contains(",fine_leveling,"));
        assert!(!dir.path().join("truth.csv").exists());
    }
}
