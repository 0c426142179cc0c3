//! The sensor error model, the calibration file and the compensation applied to every sample.
//!
//! Sensor model per triad (`ALGORITHMS.md`, calibration): z = (I + diag(δk) + β) x + δ,
//! with bias δ, scale-factor error δk and misalignment β (off-diagonal: row i is the
//! sensitivity of axis i to the true input on axis j). For increments over dt the bias enters
//! as δ·dt. Compensation inverts the model and then maps the sensor frame to the body frame
//! with the mounting matrix C_s^b.
//!
//! # File format
//!
//! ```toml
//! # Every section and key is optional; what is missing is zero (identity mounting).
//! [accelerometer]
//! bias_ug = [50.0, -30.0, 20.0]        # µg, 1 µg = 9.80665e-6 m/s²
//! scale_ppm = [100.0, -50.0, 80.0]     # parts per million
//! misalignment_urad = [[0.0, 20.0, -10.0], [5.0, 0.0, 15.0], [-8.0, 12.0, 0.0]] # diagonal 0
//!
//! [gyroscope]
//! bias_deg_per_h = [0.01, -0.01, 0.005]
//! scale_ppm = [0.0, 0.0, 0.0]
//! misalignment_urad = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
//!
//! [mounting]                           # sensor frame relative to body (x right, y fwd, z up)
//! roll_deg = 0.0                       # C_s^b = Rz(-yaw)·Rx(pitch)·Ry(roll), or instead:
//! pitch_deg = 0.0                      # matrix = [[1,0,0],[0,1,0],[0,0,1]] (rows of C_s^b)
//! yaw_deg = 0.0
//! ```

use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Standard gravity used to convert µg to m/s² [m/s²].
pub const G_STANDARD: f64 = 9.80665;
/// One micro-g in m/s².
pub const MICRO_G: f64 = 1e-6 * G_STANDARD;
/// One degree per hour in rad/s.
pub const DEG_PER_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;

/// Error terms of one sensor triad, in SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriadErrors {
    /// Bias δ [m/s² for accelerometers, rad/s for gyroscopes].
    pub bias: Vector3<f64>,
    /// Scale-factor error δk [fraction, 1e-6 = 1 ppm].
    pub scale: Vector3<f64>,
    /// Misalignment β [rad]; only the off-diagonal elements are used, row i holds the
    /// sensitivity of axis i to the input on axis j.
    pub misalignment: Matrix3<f64>,
}

impl TriadErrors {
    /// No errors.
    pub fn zero() -> Self {
        Self {
            bias: Vector3::zeros(),
            scale: Vector3::zeros(),
            misalignment: Matrix3::zeros(),
        }
    }

    /// The model matrix M = I + diag(δk) + β (off-diagonal part of β), so z = M x + δ.
    pub fn model_matrix(&self) -> Matrix3<f64> {
        let mut m = self.misalignment;
        for i in 0..3 {
            m[(i, i)] = 1.0 + self.scale[i];
        }
        m
    }

    /// Applies the error model to a true increment: z = M x + δ dt (used by simulations).
    pub fn corrupt(&self, x: &Vector3<f64>, dt: f64) -> Vector3<f64> {
        self.model_matrix() * x + self.bias * dt
    }
}

impl Default for TriadErrors {
    fn default() -> Self {
        Self::zero()
    }
}

/// A complete calibration: both triads and the IMU mounting matrix, with the inverse models
/// precomputed so that [`Calibration::compensate`] cannot fail.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    accel: TriadErrors,
    gyro: TriadErrors,
    mounting: Matrix3<f64>,
    accel_inv: Matrix3<f64>,
    gyro_inv: Matrix3<f64>,
}

/// Why a calibration cannot be built, read or written.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// The file cannot be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// The TOML is malformed, has an unknown key, or a value of the wrong type.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's message, with line, column and key.
        message: String,
    },
    /// A value is syntactically right but unusable.
    #[error("{path}: key `{key}`: {reason}")]
    Invalid {
        /// The file (or `<memory>`).
        path: String,
        /// The offending key, e.g. `mounting.matrix`.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
}

impl Calibration {
    /// The identity calibration: no sensor errors, body frame = sensor frame.
    pub fn identity() -> Self {
        Self {
            accel: TriadErrors::zero(),
            gyro: TriadErrors::zero(),
            mounting: Matrix3::identity(),
            accel_inv: Matrix3::identity(),
            gyro_inv: Matrix3::identity(),
        }
    }

    /// Builds a calibration from the error terms and the mounting matrix C_s^b.
    ///
    /// Fails when a term is not finite, a model matrix is singular, or the mounting matrix is
    /// not a rotation.
    pub fn new(
        accel: TriadErrors,
        gyro: TriadErrors,
        mounting: Matrix3<f64>,
    ) -> Result<Self, CalibrationError> {
        let invalid = |key: &str, reason: String| CalibrationError::Invalid {
            path: "<memory>".into(),
            key: key.into(),
            reason,
        };
        let finite = |t: &TriadErrors| {
            t.bias
                .iter()
                .chain(t.scale.iter())
                .chain(t.misalignment.iter())
                .all(|v| v.is_finite())
        };
        if !finite(&accel) {
            return Err(invalid(
                "accelerometer",
                "a value is NaN or infinite".into(),
            ));
        }
        if !finite(&gyro) {
            return Err(invalid("gyroscope", "a value is NaN or infinite".into()));
        }
        let accel_inv = accel.model_matrix().try_inverse().ok_or_else(|| {
            invalid(
                "accelerometer",
                "scale factor and misalignment give a singular model".into(),
            )
        })?;
        let gyro_inv = gyro.model_matrix().try_inverse().ok_or_else(|| {
            invalid(
                "gyroscope",
                "scale factor and misalignment give a singular model".into(),
            )
        })?;
        check_rotation(&mounting).map_err(|r| invalid("mounting", r))?;
        Ok(Self {
            accel,
            gyro,
            mounting,
            accel_inv,
            gyro_inv,
        })
    }

    /// Accelerometer error terms.
    pub fn accel(&self) -> &TriadErrors {
        &self.accel
    }

    /// Gyroscope error terms.
    pub fn gyro(&self) -> &TriadErrors {
        &self.gyro
    }

    /// Mounting matrix C_s^b (sensor frame to body frame).
    pub fn mounting(&self) -> &Matrix3<f64> {
        &self.mounting
    }

    /// Compensates one raw sample: x = C_s^b M⁻¹ (z − δ dt) for both triads.
    ///
    /// `dtheta` [rad] and `dv` [m/s] are the raw increments over `dt` [s]; returns the
    /// compensated increments in the body frame.
    pub fn compensate(
        &self,
        dtheta: &Vector3<f64>,
        dv: &Vector3<f64>,
        dt: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let th = self.mounting * (self.gyro_inv * (dtheta - self.gyro.bias * dt));
        let v = self.mounting * (self.accel_inv * (dv - self.accel.bias * dt));
        (th, v)
    }

    /// Array form of [`Calibration::compensate`], for plain sample structs.
    pub fn compensate_arrays(
        &self,
        dtheta: [f64; 3],
        dv: [f64; 3],
        dt: f64,
    ) -> ([f64; 3], [f64; 3]) {
        let (th, v) = self.compensate(&Vector3::from(dtheta), &Vector3::from(dv), dt);
        (th.into(), v.into())
    }

    /// Reads a calibration file (format in the module docs).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, CalibrationError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| CalibrationError::Io {
            path: name.clone(),
            source,
        })?;
        Self::from_toml_str(&text, &name)
    }

    /// Parses a calibration from TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, CalibrationError> {
        let file: CalibrationFile = toml::from_str(text).map_err(|e| CalibrationError::Parse {
            path: origin.into(),
            message: format_toml_error(&e, text),
        })?;
        file.into_calibration(origin)
    }

    /// The calibration as TOML text (the file format in the module docs).
    pub fn to_toml_string(&self) -> String {
        let file = CalibrationFile::from_calibration(self);
        let body = toml::to_string(&file).unwrap_or_default();
        format!(
            "# INS calibration: sensor model z = (I + diag(scale) + misalignment) x + bias,\n\
             # compensation x = mounting · model⁻¹ · (z − bias·dt).\n{body}"
        )
    }

    /// Writes the calibration file.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), CalibrationError> {
        let path = path.as_ref();
        std::fs::write(path, self.to_toml_string()).map_err(|source| CalibrationError::Io {
            path: path.display().to_string(),
            source,
        })
    }
}

impl Default for Calibration {
    fn default() -> Self {
        Self::identity()
    }
}

/// The toml crate's message already names line, column and key; keep it on one paragraph.
pub(crate) fn format_toml_error(e: &toml::de::Error, text: &str) -> String {
    let msg = e.message().trim().to_string();
    match e.span() {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let col = before.len() - before.rfind('\n').map(|i| i + 1).unwrap_or(0) + 1;
            format!("line {line}, column {col}: {msg}")
        }
        None => msg,
    }
}

fn check_rotation(m: &Matrix3<f64>) -> Result<(), String> {
    if !m.iter().all(|v| v.is_finite()) {
        return Err("a value is NaN or infinite".into());
    }
    let err = (m * m.transpose() - Matrix3::identity()).abs().max();
    if err > 1e-6 {
        return Err(format!("not orthonormal (|C·Cᵀ − I| = {err:.2e})"));
    }
    if m.determinant() < 0.0 {
        return Err("is a reflection (determinant −1), not a rotation".into());
    }
    Ok(())
}

/// C = Rz(−yaw)·Rx(pitch)·Ry(roll), the project's Euler convention (`ALGORITHMS.md`).
pub(crate) fn euler_to_dcm(roll: f64, pitch: f64, yaw: f64) -> Matrix3<f64> {
    ins_navmath::rotation::Euler {
        roll,
        pitch,
        heading: yaw,
    }
    .to_dcm()
}

#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CalibrationFile {
    #[serde(default)]
    accelerometer: AccelSection,
    #[serde(default)]
    gyroscope: GyroSection,
    #[serde(default)]
    mounting: MountingSection,
}

#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct AccelSection {
    #[serde(default)]
    bias_ug: [f64; 3],
    #[serde(default)]
    scale_ppm: [f64; 3],
    #[serde(default)]
    misalignment_urad: [[f64; 3]; 3],
}

#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct GyroSection {
    #[serde(default)]
    bias_deg_per_h: [f64; 3],
    #[serde(default)]
    scale_ppm: [f64; 3],
    #[serde(default)]
    misalignment_urad: [[f64; 3]; 3],
}

#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct MountingSection {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    roll_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pitch_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    yaw_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    matrix: Option<[[f64; 3]; 3]>,
}

fn misalignment_from(
    rows: &[[f64; 3]; 3],
    unit: f64,
    key: &str,
    origin: &str,
) -> Result<Matrix3<f64>, CalibrationError> {
    let mut m = Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            if i == j {
                if rows[i][j] != 0.0 {
                    return Err(CalibrationError::Invalid {
                        path: origin.into(),
                        key: key.into(),
                        reason: format!(
                            "diagonal element [{i}][{j}] is {} but must be 0 (scale factors go \
                             in `scale_ppm`)",
                            rows[i][j]
                        ),
                    });
                }
            } else {
                m[(i, j)] = rows[i][j] * unit;
            }
        }
    }
    Ok(m)
}

impl CalibrationFile {
    fn into_calibration(self, origin: &str) -> Result<Calibration, CalibrationError> {
        let accel = TriadErrors {
            bias: Vector3::from(self.accelerometer.bias_ug) * MICRO_G,
            scale: Vector3::from(self.accelerometer.scale_ppm) * 1e-6,
            misalignment: misalignment_from(
                &self.accelerometer.misalignment_urad,
                1e-6,
                "accelerometer.misalignment_urad",
                origin,
            )?,
        };
        let gyro = TriadErrors {
            bias: Vector3::from(self.gyroscope.bias_deg_per_h) * DEG_PER_H,
            scale: Vector3::from(self.gyroscope.scale_ppm) * 1e-6,
            misalignment: misalignment_from(
                &self.gyroscope.misalignment_urad,
                1e-6,
                "gyroscope.misalignment_urad",
                origin,
            )?,
        };
        let m = &self.mounting;
        let euler_given = m.roll_deg.is_some() || m.pitch_deg.is_some() || m.yaw_deg.is_some();
        let mounting = match (m.matrix, euler_given) {
            (Some(_), true) => {
                return Err(CalibrationError::Invalid {
                    path: origin.into(),
                    key: "mounting".into(),
                    reason: "give either `matrix` or `roll_deg`/`pitch_deg`/`yaw_deg`, not both"
                        .into(),
                });
            }
            (Some(rows), false) => Matrix3::from_fn(|i, j| rows[i][j]),
            (None, _) => euler_to_dcm(
                m.roll_deg.unwrap_or(0.0).to_radians(),
                m.pitch_deg.unwrap_or(0.0).to_radians(),
                m.yaw_deg.unwrap_or(0.0).to_radians(),
            ),
        };
        Calibration::new(accel, gyro, mounting).map_err(|e| match e {
            CalibrationError::Invalid { key, reason, .. } => {
                let key = match key.as_str() {
                    "mounting" if m.matrix.is_some() => "mounting.matrix".to_string(),
                    _ => key,
                };
                CalibrationError::Invalid {
                    path: origin.into(),
                    key,
                    reason,
                }
            }
            other => other,
        })
    }

    fn from_calibration(c: &Calibration) -> Self {
        let mis = |m: &Matrix3<f64>| {
            let mut r = [[0.0; 3]; 3];
            for (i, row) in r.iter_mut().enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    if i != j {
                        *v = m[(i, j)] * 1e6;
                    }
                }
            }
            r
        };
        let mounting = if c.mounting == Matrix3::identity() {
            MountingSection::default()
        } else {
            MountingSection {
                matrix: Some(std::array::from_fn(|i| {
                    std::array::from_fn(|j| c.mounting[(i, j)])
                })),
                ..Default::default()
            }
        };
        Self {
            accelerometer: AccelSection {
                bias_ug: (c.accel.bias / MICRO_G).into(),
                scale_ppm: (c.accel.scale * 1e6).into(),
                misalignment_urad: mis(&c.accel.misalignment),
            },
            gyroscope: GyroSection {
                bias_deg_per_h: (c.gyro.bias / DEG_PER_H).into(),
                scale_ppm: (c.gyro.scale * 1e6).into(),
                misalignment_urad: mis(&c.gyro.misalignment),
            },
            mounting,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_is_a_no_op() {
        let c = Calibration::identity();
        let th = Vector3::new(1e-3, -2e-3, 3e-3);
        let v = Vector3::new(0.01, 0.02, 0.098);
        let (a, b) = c.compensate(&th, &v, 0.01);
        assert_eq!(a, th);
        assert_eq!(b, v);
    }

    #[test]
    fn compensation_inverts_the_model() {
        let accel = TriadErrors {
            bias: Vector3::new(50.0, -30.0, 20.0) * MICRO_G,
            scale: Vector3::new(100e-6, -50e-6, 80e-6),
            misalignment: Matrix3::new(0.0, 2e-5, -1e-5, 5e-6, 0.0, 1.5e-5, -8e-6, 1.2e-5, 0.0),
        };
        let gyro = TriadErrors {
            bias: Vector3::new(0.01, -0.02, 0.005) * DEG_PER_H,
            scale: Vector3::new(10e-6, 20e-6, -30e-6),
            misalignment: Matrix3::zeros(),
        };
        let c = Calibration::new(accel, gyro, Matrix3::identity()).unwrap();
        let dt = 0.01;
        let x_th = Vector3::new(1e-4, -3e-4, 7e-7);
        let x_v = Vector3::new(0.001, -0.002, 0.0981);
        let (th, v) = c.compensate(&gyro.corrupt(&x_th, dt), &accel.corrupt(&x_v, dt), dt);
        assert!((th - x_th).norm() < 1e-15);
        assert!((v - x_v).norm() < 1e-15);
    }

    #[test]
    fn toml_round_trip() {
        let text = r#"
[accelerometer]
bias_ug = [50.0, -30.0, 20.0]
scale_ppm = [100.0, -50.0, 80.0]
misalignment_urad = [[0.0, 20.0, -10.0], [5.0, 0.0, 15.0], [-8.0, 12.0, 0.0]]
[gyroscope]
bias_deg_per_h = [0.01, -0.01, 0.005]
[mounting]
yaw_deg = 90.0
"#;
        let c = Calibration::from_toml_str(text, "test.toml").unwrap();
        assert!((c.accel().bias[0] - 50.0 * 9.80665e-6).abs() < 1e-15);
        assert!((c.gyro().bias[2] - 0.005 * std::f64::consts::PI / 180.0 / 3600.0).abs() < 1e-18);
        // yaw 90°: sensor y (forward) maps to body -x? C = Rz(-90°): x_s -> (0,-1,0)... check a
        // column: the sensor x axis in body is the first column of C_s^b.
        let col = c.mounting().column(0).into_owned();
        assert!((col - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12, "{col}");
        let back = Calibration::from_toml_str(&c.to_toml_string(), "back.toml").unwrap();
        assert!((back.accel().scale - c.accel().scale).norm() < 1e-15);
        assert!((back.mounting() - c.mounting()).norm() < 1e-12);
    }

    #[test]
    fn errors_name_file_key_and_reason() {
        let e = Calibration::from_toml_str("[accelerometer]\nbias = [1,2,3]\n", "cal.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("cal.toml") && e.contains("bias") && e.contains("line 2"),
            "{e}"
        );
        let e = Calibration::from_toml_str(
            "[gyroscope]\nmisalignment_urad = [[1,0,0],[0,0,0],[0,0,0]]\n",
            "cal.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("gyroscope.misalignment_urad") && e.contains("diagonal"),
            "{e}"
        );
        let e = Calibration::from_toml_str(
            "[mounting]\nmatrix = [[1,0,0],[0,1,0],[0,0,2]]\n",
            "cal.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("mounting.matrix") && e.contains("orthonormal"),
            "{e}"
        );
        let e = Calibration::load("/nonexistent/cal.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/cal.toml"), "{e}");
    }
}
