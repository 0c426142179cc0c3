//! [`CsvDescription`]: what the columns of a foreign IMU CSV mean, as a launch file gives it.

use serde::Deserialize;

/// Standard gravity [m/s²], the value of the unit `g` (ISO 80000-3; what IMU data sheets mean
/// by "g").
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// The columns, units and mounting of an IMU CSV file in a layout of its own (a described
/// CSV), e.g. the `[source.columns]` table of a launch file. Unknown keys are refused.
///
/// The file: `#` comment lines and blank lines are skipped; the first other line is a header
/// naming the columns (names matched exactly, after trimming); then one line per sample.
///
/// ```toml
/// [source.columns]
/// gps_week = "gps_week"
/// gps_tow = "gps_tow_s"
/// gyro = ["gyro_x_dps", "gyro_y_dps", "gyro_z_dps"]
/// accel = ["acc_x_g", "acc_y_g", "acc_z_g"]
/// kind = "rates"
/// units = { gyro = "deg/s", accel = "g" }
/// time_offset_s = -0.125
/// mounting = [[-0.093239, 0.995644, 0.0], [-0.988660, -0.092586, 0.118231], [0.117716, 0.011024, 0.992986]]
/// ```
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CsvDescription {
    /// The column of the sample time in seconds, when the file has one (then
    /// [`ImuRecord::t_ns`](crate::ImuRecord::t_ns) is this time). Give either `time` or both
    /// `gps_week` and `gps_tow`. Example: `time = "t_s"`.
    #[serde(default)]
    pub time: Option<String>,
    /// The column of the GPS week (a whole number). With `gps_tow`, the sample time is GPS
    /// time in ns since the GPS epoch 1980-01-06 (the time base of `ins_gnss::GnssFix`).
    /// Example: `gps_week = "gps_week"`.
    #[serde(default)]
    pub gps_week: Option<String>,
    /// The column of the GPS time of week \[s\], 0 ≤ tow < 604800. Example:
    /// `gps_tow = "gps_tow_s"`.
    #[serde(default)]
    pub gps_tow: Option<String>,
    /// The columns of the sensor's x, y, z angular rates (or increments). Example:
    /// `gyro = ["gyro_x_dps", "gyro_y_dps", "gyro_z_dps"]`.
    pub gyro: [String; 3],
    /// The columns of the sensor's x, y, z specific force (or velocity increments).
    /// Example: `accel = ["acc_x_g", "acc_y_g", "acc_z_g"]`.
    pub accel: [String; 3],
    /// What the columns hold: `"rates"` (angular rate and specific force at the sample) or
    /// `"increments"` (Δθ \[rad\] and Δv \[m/s\] over the interval ending at the sample).
    /// Example: `kind = "rates"`.
    pub kind: SampleKind,
    /// Units of the columns; required for `kind = "rates"`, for increments only
    /// `{ gyro = "rad", accel = "m/s" }` (the default). Example:
    /// `units = { gyro = "deg/s", accel = "g" }`.
    #[serde(default)]
    pub units: Option<Units>,
    /// Seconds added to every time of the file (a logging delay; the GNSS drive's author
    /// uses −0.125). Default 0. Example: `time_offset_s = -0.125`.
    #[serde(default)]
    pub time_offset_s: f64,
    /// Field separator: `","` (the default), `";"`, `"\t"` or `"whitespace"` (any run of
    /// spaces and tabs). Example: `delimiter = "whitespace"`.
    #[serde(default)]
    pub delimiter: Delimiter,
    /// Sensor-to-body mounting, row-major: the rotation that turns a sensor-frame vector into
    /// the body frame right-forward-up (`v_body = M · v_sensor`), applied to both triads. It
    /// must be orthonormal with determinant +1 (to 1e-3). Default identity (the sensor axes
    /// are already right-forward-up). Example:
    /// `mounting = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]` (sensor x forward, y left, z up).
    #[serde(default = "identity")]
    pub mounting: [[f64; 3]; 3],
}

fn identity() -> [[f64; 3]; 3] {
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
}

/// What the sensor columns hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SampleKind {
    /// Angular rate and specific force at the sample time. Each becomes an increment over
    /// the interval ending at the sample: Δθ_k = ω_k · dt_k, Δv_k = f_k · dt_k (dt_k the
    /// record's interval: the time since the previous sample, or the nominal interval for
    /// the first sample and after a gap).
    Rates,
    /// Δθ \[rad\] and Δv \[m/s\] over the interval ending at the sample, used as they are.
    Increments,
}

/// Units of the sensor columns.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Units {
    /// Angular rate `"deg/s"` or `"rad/s"`; for increments `"rad"`.
    pub gyro: GyroUnit,
    /// Specific force `"g"` (× [`STANDARD_GRAVITY`]) or `"m/s2"`; for increments `"m/s"`.
    pub accel: AccelUnit,
}

/// Unit of the gyro columns.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
pub enum GyroUnit {
    /// Degrees per second (a rate).
    #[serde(rename = "deg/s")]
    DegPerS,
    /// Radians per second (a rate).
    #[serde(rename = "rad/s")]
    RadPerS,
    /// Radians (an increment).
    #[serde(rename = "rad")]
    Rad,
}

/// Unit of the accelerometer columns.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
pub enum AccelUnit {
    /// Standard gravities (a specific force).
    #[serde(rename = "g")]
    G,
    /// Metres per second squared (a specific force).
    #[serde(rename = "m/s2")]
    MPerS2,
    /// Metres per second (an increment).
    #[serde(rename = "m/s")]
    MPerS,
}

/// Field separator of a described CSV.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Deserialize)]
#[serde(try_from = "String")]
pub enum Delimiter {
    /// `","` (the default).
    #[default]
    Comma,
    /// `";"`.
    Semicolon,
    /// `"\t"` (or `"tab"`).
    Tab,
    /// `"whitespace"`: any run of ASCII spaces and tabs.
    Whitespace,
}

impl TryFrom<String> for Delimiter {
    type Error = String;

    fn try_from(s: String) -> Result<Self, String> {
        match s.as_str() {
            "," => Ok(Delimiter::Comma),
            ";" => Ok(Delimiter::Semicolon),
            "\t" | "tab" => Ok(Delimiter::Tab),
            "whitespace" => Ok(Delimiter::Whitespace),
            other => Err(format!(
                "delimiter `{other}` is not one of \",\", \";\", \"\\t\", \"whitespace\""
            )),
        }
    }
}

impl Delimiter {
    /// The fields of a line, trimmed.
    pub(crate) fn split(self, text: &str) -> impl Iterator<Item = &str> {
        let c = match self {
            Delimiter::Comma => Some(','),
            Delimiter::Semicolon => Some(';'),
            Delimiter::Tab => Some('\t'),
            Delimiter::Whitespace => None,
        };
        let (by_char, by_space) = match c {
            Some(c) => (Some(text.split(c).map(str::trim)), None),
            None => (None, Some(text.split_ascii_whitespace())),
        };
        by_char
            .into_iter()
            .flatten()
            .chain(by_space.into_iter().flatten())
    }
}

/// The time columns, resolved.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum TimeColumns {
    Seconds(String),
    GpsWeekTow(String, String),
}

/// A checked description: unit scales resolved.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Checked {
    pub(crate) time: TimeColumns,
    pub(crate) kind: SampleKind,
    /// Multiplies a gyro value into rad/s (rates) or rad (increments).
    pub(crate) gyro_scale: f64,
    /// Multiplies an accelerometer value into m/s² (rates) or m/s (increments).
    pub(crate) accel_scale: f64,
    pub(crate) offset_ns: i64,
}

impl CsvDescription {
    /// Check the description (time columns, units against the kind, offset, mounting);
    /// `Err` says what is wrong.
    pub(crate) fn check(&self) -> Result<Checked, String> {
        let time = match (&self.time, &self.gps_week, &self.gps_tow) {
            (Some(t), None, None) => TimeColumns::Seconds(t.clone()),
            (None, Some(w), Some(tow)) => TimeColumns::GpsWeekTow(w.clone(), tow.clone()),
            _ => {
                return Err("give either `time` (seconds) or both `gps_week` and `gps_tow`".into());
            }
        };
        let (gyro_scale, accel_scale) = match (self.kind, self.units) {
            (SampleKind::Rates, None) => {
                return Err(
                    "kind = \"rates\" needs `units = { gyro = \"deg/s\" | \"rad/s\", accel = \"g\" | \"m/s2\" }`"
                        .into(),
                );
            }
            (SampleKind::Rates, Some(u)) => {
                let gyro = match u.gyro {
                    GyroUnit::DegPerS => std::f64::consts::PI / 180.0,
                    GyroUnit::RadPerS => 1.0,
                    GyroUnit::Rad => {
                        return Err("gyro unit \"rad\" is for increments, not rates".into());
                    }
                };
                let accel = match u.accel {
                    AccelUnit::G => STANDARD_GRAVITY,
                    AccelUnit::MPerS2 => 1.0,
                    AccelUnit::MPerS => {
                        return Err("accel unit \"m/s\" is for increments, not rates".into());
                    }
                };
                (gyro, accel)
            }
            (SampleKind::Increments, None) => (1.0, 1.0),
            (SampleKind::Increments, Some(u)) => {
                if (u.gyro, u.accel) != (GyroUnit::Rad, AccelUnit::MPerS) {
                    return Err("increments are read in rad and m/s: `units = { gyro = \"rad\", accel = \"m/s\" }`".into());
                }
                (1.0, 1.0)
            }
        };
        if !(self.time_offset_s.is_finite() && self.time_offset_s.abs() < 1e6) {
            return Err(format!(
                "time_offset_s = {} is not a number of seconds below 1e6",
                self.time_offset_s
            ));
        }
        check_rotation(&self.mounting)?;
        Ok(Checked {
            time,
            kind: self.kind,
            gyro_scale,
            accel_scale,
            offset_ns: (self.time_offset_s * 1e9).round() as i64,
        })
    }
}

/// The mounting must be a rotation: M Mᵀ = I and det M = +1, to 1e-3.
fn check_rotation(m: &[[f64; 3]; 3]) -> Result<(), String> {
    if !m.iter().flatten().all(|x| x.is_finite()) {
        return Err("mounting has a value that is not finite".into());
    }
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| m[i][k] * m[j][k]).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            if (dot - want).abs() > 1e-3 {
                return Err(format!(
                    "mounting is not a rotation: rows {} and {} have a dot product of {dot:.6}, not {want}",
                    i + 1,
                    j + 1
                ));
            }
        }
    }
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if det < 0.0 {
        return Err(
            "mounting is a reflection (determinant −1), not a rotation: a sign is wrong".into(),
        );
    }
    Ok(())
}
