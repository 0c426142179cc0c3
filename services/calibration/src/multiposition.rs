//! Multi-position calibration (lecture 22): the plan file, the static recordings, and the
//! least-squares estimate of the accelerometer bias, scale factor and misalignment and of the
//! gyroscope biases.
//!
//! Reference inputs per position i with nominal attitude C_b^n(i): f_i = C_n^b(i) [0, 0, g] and
//! ω_i = C_n^b(i) ω_ie^n. Accelerometers, per axis j: z_ij = Σ_k M_jk f_ik + δ_j, four unknowns
//! per axis solved by least squares over all positions (the sums and differences of the notes
//! are the special case of two opposite positions). Gyroscopes: δ_j = mean_i (z_ij − ω_ij); the
//! positions must cancel the Earth rate on every axis (axis up and down, headings 0° and 180°),
//! otherwise the nominal heading's error (1° ≈ 0.2 °/h) would pass for bias.
//!
//! # Plan file
//!
//! ```toml
//! latitude_deg = 34.25          # site (geodetic)
//! height_m = 380.0              # optional, default 0
//! # skip_s = 5.0               # optional: seconds dropped at the start of every recording
//!
//! [[position]]
//! name = "z up, y north"        # optional, for the report
//! recording = "z_up_north.csv"  # relative to the plan file's directory
//! format = "csv"                # optional: csv | psins | kf-gins (default: from the extension)
//! up = "+z"                     # body axis pointing up: +x -x +y -y +z -z
//! north = "+y"                  # body axis pointing north
//!
//! [[position]]
//! recording = "tilted.imu"
//! roll_deg = 0.0                # or the attitude as Euler angles (ALGORITHMS.md convention)
//! pitch_deg = 90.0
//! heading_deg = 180.0
//! ```

use std::fmt;
use std::path::{Path, PathBuf};

use ins_imu::{Format, Replay, ReplayConfig};
use ins_navmath::earth::{EARTH_RATE, Ellipsoid, earth_rate_n};
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use serde::Deserialize;

use crate::model::{Calibration, DEG_PER_H, MICRO_G, TriadErrors, euler_to_dcm, format_toml_error};

/// A static position, reduced to its mean inputs.
#[derive(Clone, Debug, PartialEq)]
pub struct PositionMeasurement {
    /// Name for the report.
    pub name: String,
    /// Nominal attitude C_b^n of the unit in this position.
    pub c_bn: Matrix3<f64>,
    /// Mean measured angular rate Σ Δθ / Σ dt [rad/s].
    pub mean_rate: Vector3<f64>,
    /// Mean measured specific force Σ Δv / Σ dt [m/s²].
    pub mean_specific_force: Vector3<f64>,
    /// Sample time averaged [s].
    pub duration_s: f64,
}

impl PositionMeasurement {
    /// Averages the raw increments `(dtheta, dv, dt)` of one static recording.
    pub fn from_increments<I>(name: impl Into<String>, c_bn: Matrix3<f64>, samples: I) -> Self
    where
        I: IntoIterator<Item = ([f64; 3], [f64; 3], f64)>,
    {
        let (mut th, mut v, mut t) = (Vector3::zeros(), Vector3::zeros(), 0.0);
        for (dth, dv, dt) in samples {
            th += Vector3::from(dth);
            v += Vector3::from(dv);
            t += dt;
        }
        let inv = if t > 0.0 { 1.0 / t } else { 0.0 };
        Self {
            name: name.into(),
            c_bn,
            mean_rate: th * inv,
            mean_specific_force: v * inv,
            duration_s: t,
        }
    }
}

/// The site of the calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Site {
    /// Geodetic latitude [rad].
    pub latitude: f64,
    /// Height above the ellipsoid [m].
    pub height: f64,
}

/// Residual of the fit in one position.
#[derive(Clone, Debug, PartialEq)]
pub struct PositionResidual {
    /// Position name.
    pub name: String,
    /// Accelerometer residual z − (M̂ f + δ̂) per axis [µg].
    pub accel_ug: [f64; 3],
    /// Gyroscope residual z − (ω + δ̂) per axis [°/h].
    pub gyro_deg_per_h: [f64; 3],
}

/// Result of [`estimate`].
#[derive(Clone, Debug)]
pub struct CalibrationEstimate {
    /// The estimated calibration (gyro scale and misalignment are zero: Earth rate is too
    /// small to observe them; mounting is identity).
    pub calibration: Calibration,
    /// Fit residuals per position, in plan order.
    pub residuals: Vec<PositionResidual>,
}

impl fmt::Display for CalibrationEstimate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let a = self.calibration.accel();
        let g = self.calibration.gyro();
        let v3 = |v: &Vector3<f64>, s: f64| {
            format!("[{:+.3}, {:+.3}, {:+.3}]", v[0] * s, v[1] * s, v[2] * s)
        };
        writeln!(
            f,
            "accelerometer bias        {} µg",
            v3(&a.bias, 1.0 / MICRO_G)
        )?;
        writeln!(f, "accelerometer scale       {} ppm", v3(&a.scale, 1e6))?;
        let m = &a.misalignment * 1e6;
        writeln!(
            f,
            "accelerometer misalign.   xy {:+.2} xz {:+.2} yx {:+.2} yz {:+.2} zx {:+.2} zy {:+.2} µrad",
            m[(0, 1)],
            m[(0, 2)],
            m[(1, 0)],
            m[(1, 2)],
            m[(2, 0)],
            m[(2, 1)]
        )?;
        writeln!(
            f,
            "gyroscope bias            [{:+.5}, {:+.5}, {:+.5}] °/h",
            g.bias[0] / DEG_PER_H,
            g.bias[1] / DEG_PER_H,
            g.bias[2] / DEG_PER_H
        )?;
        writeln!(
            f,
            "residuals per position (accelerometer µg | gyroscope °/h):"
        )?;
        for r in &self.residuals {
            writeln!(
                f,
                "  {:<24} {:+9.3} {:+9.3} {:+9.3} | {:+8.4} {:+8.4} {:+8.4}",
                r.name,
                r.accel_ug[0],
                r.accel_ug[1],
                r.accel_ug[2],
                r.gyro_deg_per_h[0],
                r.gyro_deg_per_h[1],
                r.gyro_deg_per_h[2]
            )?;
        }
        Ok(())
    }
}

/// Why a plan cannot be read or calibrated.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// The plan file cannot be read.
    #[error("{path}: {source}")]
    Io {
        /// The plan file.
        path: String,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// The plan is not valid TOML or has unknown/mistyped keys.
    #[error("{path}: {message}")]
    Parse {
        /// The plan file.
        path: String,
        /// Parser message with line and column.
        message: String,
    },
    /// A value of the plan is unusable.
    #[error("{path}: {key}: {reason}")]
    Invalid {
        /// The plan file.
        path: String,
        /// Which key, e.g. `position[3].up`.
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// A recording cannot be read.
    #[error("position `{position}`: {source}")]
    Recording {
        /// The position's name.
        position: String,
        /// The replay error (names file and line).
        source: ins_imu::ReplayError,
    },
    /// The positions cannot separate some terms.
    #[error("the positions cannot separate: {}", terms.join("; "))]
    Unidentifiable {
        /// One entry per inseparable group of terms, with what to add.
        terms: Vec<String>,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PlanFile {
    latitude_deg: f64,
    #[serde(default)]
    height_m: f64,
    #[serde(default)]
    skip_s: f64,
    #[serde(default)]
    position: Vec<PositionEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PositionEntry {
    name: Option<String>,
    recording: PathBuf,
    format: Option<String>,
    up: Option<String>,
    north: Option<String>,
    roll_deg: Option<f64>,
    pitch_deg: Option<f64>,
    heading_deg: Option<f64>,
}

/// A validated plan: the site and every position with its resolved recording path.
#[derive(Clone, Debug)]
pub struct Plan {
    /// Site of the test.
    pub site: Site,
    /// Seconds dropped at the start of every recording.
    pub skip_s: f64,
    /// The positions.
    pub positions: Vec<PlannedPosition>,
}

/// One position of a [`Plan`].
#[derive(Clone, Debug)]
pub struct PlannedPosition {
    /// Name for the report.
    pub name: String,
    /// Recording path (resolved against the plan's directory).
    pub recording: PathBuf,
    /// Recording format.
    pub format: Format,
    /// Nominal attitude C_b^n.
    pub c_bn: Matrix3<f64>,
}

fn axis_vector(s: &str) -> Option<Vector3<f64>> {
    let v = match s.trim().to_ascii_lowercase().as_str() {
        "+x" | "x" => Vector3::x(),
        "-x" => -Vector3::x(),
        "+y" | "y" => Vector3::y(),
        "-y" => -Vector3::y(),
        "+z" | "z" => Vector3::z(),
        "-z" => -Vector3::z(),
        _ => return None,
    };
    Some(v)
}

impl Plan {
    /// Reads and validates a plan file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, PlanError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| PlanError::Io {
            path: name.clone(),
            source,
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        Self::from_toml_str(&text, &name, base)
    }

    /// Parses a plan; `origin` names it in errors, `base` resolves relative recordings.
    pub fn from_toml_str(text: &str, origin: &str, base: &Path) -> Result<Self, PlanError> {
        let file: PlanFile = toml::from_str(text).map_err(|e| PlanError::Parse {
            path: origin.into(),
            message: format_toml_error(&e, text),
        })?;
        let invalid = |key: String, reason: String| PlanError::Invalid {
            path: origin.into(),
            key,
            reason,
        };
        if !(file.latitude_deg.is_finite() && file.latitude_deg.abs() <= 90.0) {
            return Err(invalid(
                "latitude_deg".into(),
                format!("{} is not a latitude in [-90, 90]", file.latitude_deg),
            ));
        }
        if !file.height_m.is_finite() {
            return Err(invalid("height_m".into(), "not a finite number".into()));
        }
        if !(file.skip_s.is_finite() && file.skip_s >= 0.0) {
            return Err(invalid(
                "skip_s".into(),
                "must be a non-negative number of seconds".into(),
            ));
        }
        if file.position.is_empty() {
            return Err(invalid("position".into(), "no [[position]] entries".into()));
        }
        let mut positions = Vec::new();
        for (i, p) in file.position.into_iter().enumerate() {
            let key = |k: &str| format!("position[{i}].{k}");
            let recording = if p.recording.is_absolute() {
                p.recording.clone()
            } else {
                base.join(&p.recording)
            };
            let format = match p.format.as_deref() {
                Some("csv") => Format::Csv,
                Some("psins") => Format::Psins,
                Some("kf-gins") | Some("kfgins") => Format::KfGins,
                Some(other) => {
                    return Err(invalid(
                        key("format"),
                        format!("unknown format `{other}` (csv, psins, kf-gins)"),
                    ));
                }
                None => Format::detect(&recording).ok_or_else(|| {
                    invalid(
                        key("format"),
                        format!(
                            "cannot tell the format of `{}` from its extension; give `format`",
                            recording.display()
                        ),
                    )
                })?,
            };
            let euler = p.roll_deg.is_some() || p.pitch_deg.is_some() || p.heading_deg.is_some();
            let axes = p.up.is_some() || p.north.is_some();
            let c_bn = match (axes, euler) {
                (true, true) => {
                    return Err(invalid(key("up"), "give either `up` and `north` or `roll_deg`/`pitch_deg`/`heading_deg`, not both".into()));
                }
                (false, false) => {
                    return Err(invalid(key("up"), "no orientation: give `up` and `north`, or `roll_deg`/`pitch_deg`/`heading_deg`".into()));
                }
                (true, false) => {
                    let parse = |k: &str, v: &Option<String>| -> Result<Vector3<f64>, PlanError> {
                        let s = v.as_deref().ok_or_else(|| {
                            invalid(key(k), "missing (both `up` and `north` are needed)".into())
                        })?;
                        axis_vector(s).ok_or_else(|| {
                            invalid(key(k), format!("`{s}` is not one of +x -x +y -y +z -z"))
                        })
                    };
                    let up = parse("up", &p.up)?;
                    let north = parse("north", &p.north)?;
                    if up.dot(&north).abs() > 0.5 {
                        return Err(invalid(
                            key("north"),
                            "must be perpendicular to `up`".into(),
                        ));
                    }
                    // Columns of C_n^b are E, N, U expressed in body axes; E = N × U.
                    let east = north.cross(&up);
                    Matrix3::from_columns(&[east, north, up]).transpose()
                }
                (false, true) => euler_to_dcm(
                    p.roll_deg.unwrap_or(0.0).to_radians(),
                    p.pitch_deg.unwrap_or(0.0).to_radians(),
                    p.heading_deg.unwrap_or(0.0).to_radians(),
                ),
            };
            positions.push(PlannedPosition {
                name: p.name.unwrap_or_else(|| format!("position {}", i + 1)),
                recording,
                format,
                c_bn,
            });
        }
        Ok(Plan {
            site: Site {
                latitude: file.latitude_deg.to_radians(),
                height: file.height_m,
            },
            skip_s: file.skip_s,
            positions,
        })
    }

    /// Reads every recording and reduces it to its means; `progress` is told each position.
    pub fn measure(
        &self,
        mut progress: impl FnMut(&PositionMeasurement),
    ) -> Result<Vec<PositionMeasurement>, PlanError> {
        let mut out = Vec::new();
        for p in &self.positions {
            let err = |source| PlanError::Recording {
                position: p.name.clone(),
                source,
            };
            let replay =
                Replay::open(&p.recording, p.format, ReplayConfig::default()).map_err(err)?;
            let mut t = 0.0;
            let mut samples = Vec::new();
            for r in replay {
                let r = r.map_err(err)?;
                t += r.dt;
                if t > self.skip_s {
                    samples.push((r.dtheta, r.dv, r.dt));
                }
            }
            let m = PositionMeasurement::from_increments(p.name.clone(), p.c_bn, samples);
            if m.duration_s <= 0.0 {
                return Err(PlanError::Invalid {
                    path: p.recording.display().to_string(),
                    key: "recording".into(),
                    reason: format!("no samples after skipping {} s", self.skip_s),
                });
            }
            progress(&m);
            out.push(m);
        }
        Ok(out)
    }
}

const AXES: [&str; 3] = ["x", "y", "z"];

fn term_name(k: usize) -> String {
    match k {
        0..=2 => format!("input on {}", AXES[k]),
        _ => "bias".to_string(),
    }
}

/// Estimates the calibration from the position means (see the module docs).
///
/// Fails with [`PlanError::Unidentifiable`] naming the terms the positions cannot separate.
pub fn estimate(
    positions: &[PositionMeasurement],
    site: Site,
) -> Result<CalibrationEstimate, PlanError> {
    let g = Ellipsoid::WGS84.normal_gravity(site.latitude, site.height);
    let w_ie = earth_rate_n(site.latitude);
    let n = positions.len();
    // Design matrix rows [f_i / g, 1]: unit-scaled so the singular values compare fairly.
    let f: Vec<Vector3<f64>> = positions
        .iter()
        .map(|p| p.c_bn.transpose() * Vector3::new(0.0, 0.0, g))
        .collect();
    let a = DMatrix::from_fn(n, 4, |i, k| if k < 3 { f[i][k] / g } else { 1.0 });
    let svd = a.clone().svd(true, true);
    let smax = svd.singular_values.max();
    let mut problems = Vec::new();
    if let Some(v_t) = &svd.v_t {
        // Singular values of a thin SVD: min(n, 4) of them; missing ones are zero.
        let mut null: Vec<DVector<f64>> = Vec::new();
        for (i, s) in svd.singular_values.iter().enumerate() {
            if *s <= 1e-6 * smax {
                null.push(v_t.row(i).transpose());
            }
        }
        if n < 4 {
            // The thin SVD gives only n right vectors; the complement is the null space.
            let full = (a.transpose() * &a).symmetric_eigen();
            null.clear();
            for (i, ev) in full.eigenvalues.iter().enumerate() {
                if *ev <= 1e-12 * smax * smax {
                    null.push(full.eigenvectors.column(i).into_owned());
                }
            }
        }
        for v in &null {
            let terms: Vec<String> = (0..4)
                .filter(|&k| v[k].abs() > 0.05)
                .map(term_name)
                .collect();
            problems.push(format!(
                "accelerometer model terms for {} (on every axis): add positions with the axis up and down",
                terms.join(" / ")
            ));
        }
    }
    // Gyro bias: the Earth-rate inputs must cancel on every axis.
    let w: Vec<Vector3<f64>> = positions
        .iter()
        .map(|p| p.c_bn.transpose() * w_ie)
        .collect();
    let mean_w = w.iter().fold(Vector3::zeros(), |s, x| s + x) / n.max(1) as f64;
    for j in 0..3 {
        if mean_w[j].abs() > 0.02 * EARTH_RATE {
            problems.push(format!(
                "gyroscope {} bias from the Earth rate (mean input {:+.3} °/h on that axis): add the \
                 opposite orientation (axis down, or heading + 180°)",
                AXES[j],
                mean_w[j] / DEG_PER_H
            ));
        }
    }
    if !problems.is_empty() {
        return Err(PlanError::Unidentifiable { terms: problems });
    }

    let mut m = Matrix3::zeros();
    let mut bias = Vector3::zeros();
    for j in 0..3 {
        let z = DVector::from_fn(n, |i, _| positions[i].mean_specific_force[j]);
        let x = svd
            .solve(&z, 1e-9 * smax)
            .map_err(|e| PlanError::Unidentifiable {
                terms: vec![e.to_string()],
            })?;
        for k in 0..3 {
            m[(j, k)] = x[k] / g;
        }
        bias[j] = x[3];
    }
    let mut accel = TriadErrors::zero();
    accel.bias = bias;
    for j in 0..3 {
        accel.scale[j] = m[(j, j)] - 1.0;
        for k in 0..3 {
            if j != k {
                accel.misalignment[(j, k)] = m[(j, k)];
            }
        }
    }
    let gyro_bias = positions
        .iter()
        .zip(&w)
        .fold(Vector3::zeros(), |s, (p, wi)| s + (p.mean_rate - wi))
        / n as f64;
    let mut gyro = TriadErrors::zero();
    gyro.bias = gyro_bias;
    let calibration =
        Calibration::new(accel, gyro, Matrix3::identity()).map_err(|e| PlanError::Invalid {
            path: "<estimate>".into(),
            key: "accelerometer".into(),
            reason: e.to_string(),
        })?;
    let model = accel.model_matrix();
    let residuals = positions
        .iter()
        .zip(f.iter().zip(&w))
        .map(|(p, (fi, wi))| {
            let ra = p.mean_specific_force - (model * fi + bias);
            let rg = p.mean_rate - (wi + gyro_bias);
            PositionResidual {
                name: p.name.clone(),
                accel_ug: (ra / MICRO_G).into(),
                gyro_deg_per_h: (rg / DEG_PER_H).into(),
            }
        })
        .collect();
    Ok(CalibrationEstimate {
        calibration,
        residuals,
    })
}

/// Reads the plan, its recordings, and estimates: the whole `ins calibrate` computation.
pub fn calibrate_plan(
    plan_path: impl AsRef<Path>,
    progress: impl FnMut(&PositionMeasurement),
) -> Result<CalibrationEstimate, PlanError> {
    let plan = Plan::load(plan_path)?;
    let measured = plan.measure(progress)?;
    estimate(&measured, plan.site)
}
