//! What a run wrote to its folder, read back: `solution.csv`, and when present
//! `alignment.csv`, `truth.csv`, `health.csv` and `summary.json`.

use std::path::{Path, PathBuf};

use crate::ReportError;

/// A CSV file by column name.
#[derive(Debug, Clone, Default)]
pub struct Table {
    path: PathBuf,
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Table {
    /// Reads `path`; `Ok(None)` when it does not exist.
    pub fn read(path: &Path) -> Result<Option<Table>, ReportError> {
        if !path.exists() {
            return Ok(None);
        }
        let mut reader = csv::ReaderBuilder::new()
            .comment(Some(b'#'))
            .from_path(path)
            .map_err(|e| ReportError::Read {
                path: path.to_path_buf(),
                reason: e.to_string(),
            })?;
        let header = reader
            .headers()
            .map_err(|e| ReportError::Read {
                path: path.to_path_buf(),
                reason: e.to_string(),
            })?
            .iter()
            .map(str::to_string)
            .collect();
        let mut rows = Vec::new();
        for (i, rec) in reader.records().enumerate() {
            let rec = rec.map_err(|e| ReportError::Bad {
                path: path.to_path_buf(),
                line: i + 2,
                reason: e.to_string(),
            })?;
            rows.push(rec.iter().map(str::to_string).collect());
        }
        Ok(Some(Table {
            path: path.to_path_buf(),
            header,
            rows,
        }))
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether it has no rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    fn column(&self, name: &str) -> Result<usize, ReportError> {
        self.header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| ReportError::Bad {
                path: self.path.clone(),
                line: 1,
                reason: format!("no column {name:?} in the header"),
            })
    }

    /// A column as numbers.
    pub fn numbers(&self, name: &str) -> Result<Vec<f64>, ReportError> {
        let c = self.column(name)?;
        self.rows
            .iter()
            .enumerate()
            .map(|(i, r)| {
                r.get(c)
                    .and_then(|v| v.trim().parse::<f64>().ok())
                    .ok_or_else(|| ReportError::Bad {
                        path: self.path.clone(),
                        line: i + 2,
                        reason: format!("column {name}: {:?} is not a number", r.get(c)),
                    })
            })
            .collect()
    }

    /// A column as text.
    pub fn texts(&self, name: &str) -> Result<Vec<String>, ReportError> {
        let c = self.column(name)?;
        Ok(self
            .rows
            .iter()
            .map(|r| r.get(c).cloned().unwrap_or_default())
            .collect())
    }
}

/// Position, velocity and attitude rows (`solution.csv`, `truth.csv`).
#[derive(Debug, Clone, Default)]
pub struct Track {
    /// Sample time [s].
    pub t: Vec<f64>,
    /// Latitude, longitude [deg], height [m].
    pub llh: Vec<[f64; 3]>,
    /// Velocity East, North, Up [m/s].
    pub vel: Vec<[f64; 3]>,
    /// Roll, pitch, heading [deg].
    pub rpy: Vec<[f64; 3]>,
    /// Mode of each row (`solution.csv` only).
    pub mode: Vec<String>,
}

impl Track {
    /// From a table with the columns of `solution.csv` (`mode` optional).
    pub fn from_table(t: &Table) -> Result<Track, ReportError> {
        let col = |n: &str| t.numbers(n);
        let zip3 = |a: Vec<f64>, b: Vec<f64>, c: Vec<f64>| -> Vec<[f64; 3]> {
            a.into_iter()
                .zip(b)
                .zip(c)
                .map(|((a, b), c)| [a, b, c])
                .collect()
        };
        Ok(Track {
            t: col("t")?,
            llh: zip3(col("lat_deg")?, col("lon_deg")?, col("h_m")?),
            vel: zip3(col("ve")?, col("vn")?, col("vu")?),
            rpy: zip3(col("roll_deg")?, col("pitch_deg")?, col("heading_deg")?),
            mode: t.texts("mode").unwrap_or_default(),
        })
    }
}

/// The alignment's state over time (`alignment.csv`).
#[derive(Debug, Clone, Default)]
pub struct AlignmentTrace {
    /// Sample time [s].
    pub t: Vec<f64>,
    /// Phase name of each row.
    pub phase: Vec<String>,
    /// Roll, pitch, heading [deg].
    pub rpy: Vec<[f64; 3]>,
    /// Their 1σ [deg].
    pub sigma: Vec<[f64; 3]>,
}

impl AlignmentTrace {
    /// From `alignment.csv`.
    pub fn from_table(t: &Table) -> Result<AlignmentTrace, ReportError> {
        let n = |c: &str| t.numbers(c);
        let (r, p, h) = (n("roll_deg")?, n("pitch_deg")?, n("heading_deg")?);
        let (sr, sp, sh) = (
            n("sigma_roll_deg")?,
            n("sigma_pitch_deg")?,
            n("sigma_heading_deg")?,
        );
        Ok(AlignmentTrace {
            t: n("t")?,
            phase: t.texts("phase")?,
            rpy: (0..r.len()).map(|i| [r[i], p[i], h[i]]).collect(),
            sigma: (0..sr.len()).map(|i| [sr[i], sp[i], sh[i]]).collect(),
        })
    }
}

/// The health over wall time (`health.csv`).
#[derive(Debug, Clone, Default)]
pub struct HealthTrace {
    /// Wall time since the run's start [s].
    pub wall_s: Vec<f64>,
    /// IMU samples the health stage had seen.
    pub imu_samples: Vec<f64>,
    /// IMU rate in sample time [Hz].
    pub imu_rate_hz: Vec<f64>,
    /// Latency driver → navigation, p50 and p99 [µs].
    pub latency_us: Vec<[f64; 2]>,
    /// Dropped deliveries and lost samples (sums over the stages).
    pub dropped: Vec<f64>,
    /// Lost samples.
    pub lost: Vec<f64>,
}

impl HealthTrace {
    /// From `health.csv`.
    pub fn from_table(t: &Table) -> Result<HealthTrace, ReportError> {
        let n = |c: &str| t.numbers(c);
        let (p50, p99) = (n("latency_p50_us")?, n("latency_p99_us")?);
        Ok(HealthTrace {
            wall_s: n("wall_s")?,
            imu_samples: n("imu_samples")?,
            imu_rate_hz: n("imu_rate_hz")?,
            latency_us: p50.into_iter().zip(p99).map(|(a, b)| [a, b]).collect(),
            dropped: n("dropped")?,
            lost: n("lost")?,
        })
    }
}

/// Everything read from a run's folder.
#[derive(Debug, Clone, Default)]
pub struct RunData {
    /// `solution.csv`.
    pub solution: Track,
    /// `truth.csv`, for a simulated run.
    pub truth: Option<Track>,
    /// `alignment.csv`.
    pub alignment: Option<AlignmentTrace>,
    /// `health.csv`.
    pub health: Option<HealthTrace>,
    /// `summary.json`.
    pub summary: Option<serde_json::Value>,
}

impl RunData {
    /// Reads the run in `dir`; `solution.csv` is required.
    pub fn read(dir: &Path) -> Result<RunData, ReportError> {
        let path = dir.join("solution.csv");
        let solution = Table::read(&path)?.ok_or(ReportError::Missing(path))?;
        let truth = Table::read(&dir.join("truth.csv"))?
            .filter(|t| !t.is_empty())
            .map(|t| Track::from_table(&t))
            .transpose()?;
        let alignment = Table::read(&dir.join("alignment.csv"))?
            .filter(|t| !t.is_empty())
            .map(|t| AlignmentTrace::from_table(&t))
            .transpose()?;
        let health = Table::read(&dir.join("health.csv"))?
            .filter(|t| !t.is_empty())
            .map(|t| HealthTrace::from_table(&t))
            .transpose()?;
        let summary_path = dir.join("summary.json");
        let summary = match std::fs::read_to_string(&summary_path) {
            Ok(text) => Some(serde_json::from_str(&text).map_err(|e| ReportError::Read {
                path: summary_path.clone(),
                reason: e.to_string(),
            })?),
            Err(_) => None,
        };
        Ok(RunData {
            solution: Track::from_table(&solution)?,
            truth,
            alignment,
            health,
            summary,
        })
    }
}
