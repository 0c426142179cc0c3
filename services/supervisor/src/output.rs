//! `solution.csv`: one row every 0.1 s of sample time, plus the last sample.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use ins_messages::{AlignmentState, Mode, NavSolution};

/// Header line of `solution.csv` (a contract users and tests depend on).
pub const SOLUTION_HEADER: &str =
    "t,lat_deg,lon_deg,h_m,ve,vn,vu,roll_deg,pitch_deg,heading_deg,mode";

/// The extra column of a live run's `solution.csv`: what affected the solutions since the
/// previous row (`ok`, or `gap_bridged`, `input_degraded`, `restored` joined by `|`).
pub const STATUS_COLUMN: &str = "status";

/// The extra columns of an aided run's `solution.csv`: the filter's position and heading 1σ
/// and its status (`aided`, `coasting`, `stationary` joined by `|`; `aligning` before
/// navigation).
pub const AIDING_COLUMNS: &str = "sigma_e_m,sigma_n_m,sigma_u_m,sigma_heading_deg,aiding";

/// The aiding column's text of `AIDING_*` bits.
pub fn aiding_text(bits: u32) -> String {
    let names: Vec<&str> = [
        (ins_messages::AIDING_AIDED, "aided"),
        (ins_messages::AIDING_COASTING, "coasting"),
        (ins_messages::AIDING_STATIONARY, "stationary"),
    ]
    .iter()
    .filter(|(b, _)| bits & b != 0)
    .map(|(_, n)| *n)
    .collect();
    match (names.is_empty(), bits & ins_messages::AIDING_ON != 0) {
        (true, false) => "aligning".into(),
        (true, true) => "unaided".into(),
        (false, _) => names.join("|"),
    }
}

/// The status column's text of `NAV_*` flags.
pub fn status_text(flags: u32) -> String {
    let names: Vec<&str> = [
        (ins_messages::NAV_GAP_BRIDGED, "gap_bridged"),
        (ins_messages::NAV_INPUT_DEGRADED, "input_degraded"),
        (ins_messages::NAV_RESTORED, "restored"),
    ]
    .iter()
    .filter(|(f, _)| flags & f != 0)
    .map(|(_, n)| *n)
    .collect();
    if names.is_empty() {
        "ok".into()
    } else {
        names.join("|")
    }
}

/// Row spacing in sample time [ns].
pub const ROW_SPACING_NS: i64 = 100_000_000;

/// One row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// IMU sample sequence number.
    pub imu_seq: u64,
    /// IMU sample time [ns].
    pub t_ns: i64,
    /// Latitude, longitude [deg].
    pub lat_deg: f64,
    /// Longitude [deg].
    pub lon_deg: f64,
    /// Height [m].
    pub h_m: f64,
    /// Velocity East, North, Up [m/s].
    pub vel: [f64; 3],
    /// Roll, pitch, heading [deg] (heading 0..360).
    pub rpy_deg: [f64; 3],
    /// Mode name.
    pub mode: &'static str,
    /// `NAV_*` flags of the solution (0 for an alignment row).
    pub flags: u32,
    /// The aiding filter's σ East, North, Up [m], heading σ [deg] and `AIDING_*` status.
    pub aid: ([f64; 4], u32),
}

impl Row {
    fn format(&self) -> String {
        let mut heading = self.rpy_deg[2].rem_euclid(360.0);
        if heading >= 360.0 - 5e-7 {
            heading = 0.0;
        }
        format!(
            "{:.6},{:.9},{:.9},{:.4},{:.4},{:.4},{:.4},{:.6},{:.6},{:.6},{}",
            self.t_ns as f64 * 1e-9,
            self.lat_deg,
            self.lon_deg,
            self.h_m,
            self.vel[0],
            self.vel[1],
            self.vel[2],
            self.rpy_deg[0],
            self.rpy_deg[1],
            heading,
            self.mode
        )
    }
}

/// Decimates rows onto the 0.1 s grid of sample time and keeps the last one for the end.
pub struct SolutionWriter {
    /// Whether rows end with the [`STATUS_COLUMN`], and the flags since the last row.
    status: Option<u32>,
    /// Whether rows end with the [`AIDING_COLUMNS`] (an aided run).
    aided: bool,
    out: Option<BufWriter<File>>,
    next_row_ns: Option<i64>,
    last: Option<Row>,
    last_written: Option<u64>,
    rows: u64,
    bytes: u64,
}

/// A row as the supervisor's state file keeps it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RowState {
    imu_seq: u64,
    t_ns: i64,
    lat_deg: f64,
    lon_deg: f64,
    h_m: f64,
    vel: [f64; 3],
    rpy_deg: [f64; 3],
    mode: String,
    #[serde(default)]
    flags: u32,
    #[serde(default)]
    aid: ([f64; 4], u32),
}

/// Where the writer stands: what a resumed run continues from.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WriterState {
    next_row_ns: Option<i64>,
    last: Option<RowState>,
    last_written: Option<u64>,
    rows: u64,
    /// Bytes of `solution.csv` written (header included).
    pub bytes: u64,
    /// The status column's flags since the last row, if the file has the column.
    #[serde(default)]
    status: Option<u32>,
    /// Whether the file has the aiding columns.
    #[serde(default)]
    aided: bool,
}

impl WriterState {
    /// Rows written.
    pub fn rows(&self) -> u64 {
        self.rows
    }
}

/// The `&'static` name of a mode name read back.
fn mode_name(name: &str) -> &'static str {
    [
        Mode::Idle,
        Mode::CoarseLeveling,
        Mode::FineLeveling,
        Mode::Gyrocompassing,
        Mode::Navigate,
        Mode::Fault,
    ]
    .into_iter()
    .map(Mode::name)
    .find(|n| *n == name)
    .unwrap_or("idle")
}

impl SolutionWriter {
    /// Writes to `path` (None: counts rows only), the plain columns.
    #[cfg(test)]
    pub fn create(path: Option<&Path>) -> std::io::Result<Self> {
        Self::create_columns(path, false, false)
    }

    /// Writes to `path`, with the [`STATUS_COLUMN`] if `status` (a live run) and the
    /// [`AIDING_COLUMNS`] if `aided`.
    pub fn create_columns(path: Option<&Path>, status: bool, aided: bool) -> std::io::Result<Self> {
        let mut header = SOLUTION_HEADER.to_string();
        if status {
            header = format!("{header},{STATUS_COLUMN}");
        }
        if aided {
            header = format!("{header},{AIDING_COLUMNS}");
        }
        let out = match path {
            Some(p) => {
                let mut w = BufWriter::new(File::create(p)?);
                writeln!(w, "{header}")?;
                Some(w)
            }
            None => None,
        };
        Ok(SolutionWriter {
            status: status.then_some(0),
            aided,
            out,
            next_row_ns: None,
            last: None,
            last_written: None,
            rows: 0,
            bytes: header.len() as u64 + 1,
        })
    }

    /// Continues a file from a saved state: the file is cut to the bytes the state covers
    /// (a killed run may have written more) and appended to.
    pub fn resume(path: Option<&Path>, state: &WriterState) -> std::io::Result<Self> {
        let out = match path {
            Some(p) => {
                let f = std::fs::OpenOptions::new().write(true).open(p)?;
                let len = f.metadata()?.len();
                if len < state.bytes {
                    return Err(std::io::Error::other(format!(
                        "{} has {len} bytes, fewer than the {} the saved state covers",
                        p.display(),
                        state.bytes
                    )));
                }
                f.set_len(state.bytes)?;
                let mut w = BufWriter::new(f);
                use std::io::Seek;
                w.seek(std::io::SeekFrom::End(0))?;
                Some(w)
            }
            None => None,
        };
        Ok(SolutionWriter {
            status: state.status,
            aided: state.aided,
            out,
            next_row_ns: state.next_row_ns,
            last: state.last.as_ref().map(|r| Row {
                imu_seq: r.imu_seq,
                t_ns: r.t_ns,
                lat_deg: r.lat_deg,
                lon_deg: r.lon_deg,
                h_m: r.h_m,
                vel: r.vel,
                rpy_deg: r.rpy_deg,
                mode: mode_name(&r.mode),
                flags: r.flags,
                aid: r.aid,
            }),
            last_written: state.last_written,
            rows: state.rows,
            bytes: state.bytes,
        })
    }

    /// Where the writer stands now.
    pub fn state(&self) -> WriterState {
        WriterState {
            next_row_ns: self.next_row_ns,
            last: self.last.map(|r| RowState {
                imu_seq: r.imu_seq,
                t_ns: r.t_ns,
                lat_deg: r.lat_deg,
                lon_deg: r.lon_deg,
                h_m: r.h_m,
                vel: r.vel,
                rpy_deg: r.rpy_deg,
                mode: r.mode.to_string(),
                flags: r.flags,
                aid: r.aid,
            }),
            last_written: self.last_written,
            rows: self.rows,
            bytes: self.bytes,
            status: self.status,
            aided: self.aided,
        }
    }

    /// Writes what is buffered and makes it durable (before a state that counts on it).
    pub fn sync(&mut self) -> std::io::Result<()> {
        if let Some(w) = &mut self.out {
            w.flush()?;
            w.get_ref().sync_data()?;
        }
        Ok(())
    }

    /// Offers the row of one sample; it is written when its time reaches the next grid point.
    pub fn push(&mut self, row: Row) -> std::io::Result<()> {
        if self.last.is_some_and(|l| row.imu_seq <= l.imu_seq) {
            // A restarted stage may repeat samples; rows stay strictly increasing.
            return Ok(());
        }
        self.last = Some(row);
        if let Some(s) = self.status.as_mut() {
            *s |= row.flags;
        }
        let due = match self.next_row_ns {
            None => true,
            Some(n) => row.t_ns >= n,
        };
        if due {
            self.write(&row)?;
            let base = self.next_row_ns.unwrap_or(row.t_ns);
            let mut next = base;
            while next <= row.t_ns {
                next += ROW_SPACING_NS;
            }
            self.next_row_ns = Some(next);
        }
        Ok(())
    }

    fn write(&mut self, row: &Row) -> std::io::Result<()> {
        let mut line = row.format();
        if let Some(s) = self.status.as_mut() {
            line.push(',');
            line.push_str(&status_text(std::mem::take(s) | row.flags));
        }
        if self.aided {
            let (s, bits) = row.aid;
            line.push_str(&format!(
                ",{:.3},{:.3},{:.3},{:.3},{}",
                s[0],
                s[1],
                s[2],
                s[3],
                aiding_text(bits)
            ));
        }
        if let Some(w) = &mut self.out {
            writeln!(w, "{line}")?;
        }
        self.bytes += line.len() as u64 + 1;
        self.last_written = Some(row.imu_seq);
        self.rows += 1;
        Ok(())
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Writes the last sample's row if it is not on the grid, and flushes.
    pub fn finish(&mut self) -> std::io::Result<()> {
        if let Some(last) = self.last
            && self.last_written != Some(last.imu_seq)
        {
            self.write(&last)?;
        }
        if let Some(w) = &mut self.out {
            w.flush()?;
        }
        Ok(())
    }
}

/// The row of an alignment report: the site, zero velocity and the current attitude estimate.
pub fn alignment_row(r: &AlignmentState, site: (f64, f64, f64)) -> Row {
    Row {
        imu_seq: r.header.imu_seq,
        t_ns: r.header.sensor_time_ns,
        lat_deg: site.0,
        lon_deg: site.1,
        h_m: site.2,
        vel: [0.0; 3],
        rpy_deg: [
            r.euler[0].to_degrees(),
            r.euler[1].to_degrees(),
            r.euler[2].to_degrees(),
        ],
        mode: Mode::from_wire(r.phase).map(Mode::name).unwrap_or("idle"),
        flags: 0,
        aid: ([0.0; 4], 0),
    }
}

/// The row of a navigation solution.
pub fn nav_row(n: &NavSolution) -> Row {
    Row {
        imu_seq: n.header.imu_seq,
        t_ns: n.header.sensor_time_ns,
        lat_deg: n.lat.to_degrees(),
        lon_deg: n.lon.to_degrees(),
        h_m: n.height,
        vel: n.vel_enu,
        rpy_deg: [
            n.euler[0].to_degrees(),
            n.euler[1].to_degrees(),
            n.euler[2].to_degrees(),
        ],
        mode: Mode::Navigate.name(),
        flags: n.flags,
        aid: (
            [
                n.sigma_enu[0],
                n.sigma_enu[1],
                n.sigma_enu[2],
                n.sigma_heading.to_degrees(),
            ],
            n.aiding,
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(seq: u64, t_ns: i64) -> Row {
        Row {
            imu_seq: seq,
            t_ns,
            lat_deg: 1.0,
            lon_deg: 2.0,
            h_m: 3.0,
            vel: [0.0; 3],
            rpy_deg: [0.0, 0.0, 359.99999999],
            mode: "navigate",
            flags: 0,
            aid: ([0.0; 4], 0),
        }
    }

    #[test]
    fn one_row_per_tenth_of_a_second_plus_the_last() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.csv");
        let mut w = SolutionWriter::create(Some(&path)).unwrap();
        // 200 Hz for 1.005 s starting at t = 0.005 s: 201 samples.
        for k in 1..=201u64 {
            w.push(row(k, k as i64 * 5_000_000)).unwrap();
        }
        w.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], SOLUTION_HEADER);
        // Grid 0.005, 0.105, …, 0.905 s (10 rows) + last sample at 1.005 s.
        assert_eq!(lines.len(), 1 + 10 + 1);
        assert!(lines[1].starts_with("0.005000,1.000000000,2.000000000,3.0000,"));
        assert!(lines[2].starts_with("0.105000,"));
        assert!(lines.last().unwrap().starts_with("1.005000,"));
        assert!(lines[1].ends_with(",0.000000,navigate"), "{}", lines[1]);
    }

    #[test]
    fn a_live_file_says_what_affected_the_solutions_since_the_last_row() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.csv");
        let mut w = SolutionWriter::create_columns(Some(&path), true, false).unwrap();
        for k in 1..=40u64 {
            let mut r = row(k, k as i64 * 10_000_000);
            // A bridged gap between two rows of the grid.
            if k == 15 {
                r.flags = ins_messages::NAV_GAP_BRIDGED | ins_messages::NAV_INPUT_DEGRADED;
            }
            w.push(r).unwrap();
        }
        w.finish().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], format!("{SOLUTION_HEADER},status"));
        // Rows at 0.01, 0.11, 0.21, 0.31 s and the last at 0.40 s.
        let status: Vec<&str> = lines[1..]
            .iter()
            .map(|l| l.rsplit(',').next().unwrap())
            .collect();
        assert_eq!(
            status,
            ["ok", "ok", "gap_bridged|input_degraded", "ok", "ok"]
        );
    }

    #[test]
    fn repeated_samples_are_not_written_twice() {
        let mut w = SolutionWriter::create(None).unwrap();
        w.push(row(1, 0)).unwrap();
        w.push(row(1, 0)).unwrap();
        w.push(row(2, 200_000_000)).unwrap();
        w.finish().unwrap();
        assert_eq!(w.rows(), 2);
    }
}
