//! PSINS SIMU `.imu` header.

use std::io::BufRead;

use super::lines::Lines;
use crate::error::ReplayError;

pub(super) const COLUMNS: [&str; 6] = [
    "gyro x count",
    "gyro y count",
    "gyro z count",
    "accelerometer x count",
    "accelerometer y count",
    "accelerometer z count",
];

/// The three header lines of a PSINS SIMU file (units as in the file).
#[derive(Clone, Debug, PartialEq)]
pub struct PsinsHeader {
    /// Initial pitch \[deg\] ("maybe inaccurate").
    pub pitch0_deg: f64,
    /// Initial roll \[deg\].
    pub roll0_deg: f64,
    /// Initial yaw in PSINS's convention: counter-clockwise from north \[deg\].
    pub yaw0_deg: f64,
    /// Initial velocity east, north, up [m/s].
    pub velocity0: [f64; 3],
    /// Latitude \[deg\].
    pub latitude_deg: f64,
    /// Longitude \[deg\].
    pub longitude_deg: f64,
    /// Height \[m\].
    pub height_m: f64,
    /// Time of the start of the first sample \[s\].
    pub t0_s: f64,
    /// Sampling interval \[ms\].
    pub interval_ms: f64,
    /// Gravity used for the accelerometer scale [m/s²].
    pub gravity: f64,
    /// Gyro scale per count \[arcsec\], x y z.
    pub gyro_scale_arcsec: [f64; 3],
    /// Accelerometer scale per count [µg·s], x y z.
    pub accel_scale_ug_s: [f64; 3],
}

impl PsinsHeader {
    /// Sampling interval \[s\].
    pub fn interval_s(&self) -> f64 {
        self.interval_ms * 1e-3
    }

    /// Heading in the project's convention (clockwise from north, 0..360°): `−yaw0`.
    pub fn heading_deg(&self) -> f64 {
        (-self.yaw0_deg).rem_euclid(360.0)
    }
}

pub(super) fn read_header<R: BufRead>(lines: &mut Lines<R>) -> Result<PsinsHeader, ReplayError> {
    const WHAT: [&str; 3] = [
        "pitch0 roll0 yaw0 VE0 VN0 VU0",
        "latitude0 longitude0 height0 t0 interval_ms g",
        "gf_x gf_y gf_z af_x af_y af_z",
    ];
    let mut rows = [[0.0; 6]; 3];
    for (k, row) in rows.iter_mut().enumerate() {
        let file = lines.file().to_string();
        let error = |line: u64, problem: String| ReplayError::Header {
            file: file.clone(),
            line,
            problem,
        };
        let next = lines.next_data()?;
        let Some(no) = next else {
            return Err(error(
                lines.last_line(),
                format!("file ends before header line {} ({})", k + 1, WHAT[k]),
            ));
        };
        let fields: Vec<&str> = lines.text.split_ascii_whitespace().collect();
        if fields.len() != 6 {
            return Err(error(
                no,
                format!(
                    "header line {} ({}) has {} fields, expected 6",
                    k + 1,
                    WHAT[k],
                    fields.len()
                ),
            ));
        }
        for (value, text) in row.iter_mut().zip(&fields) {
            *value = text
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    error(
                        no,
                        format!(
                            "header line {} ({}): `{text}` is not a finite number",
                            k + 1,
                            WHAT[k]
                        ),
                    )
                })?;
        }
        let bad = match k {
            1 if row[4] <= 0.0 => Some(format!("sampling interval {} ms is not positive", row[4])),
            // The sample times are integer nanoseconds from t0: both must fit that time base
            // (an interval under 1 ns would give every sample the same time).
            1 if row[4] * 1e6 < 1.0 || row[4] * 1e-3 >= super::MAX_TIME_S => Some(format!(
                "sampling interval {} ms is outside 1 ns..292 years (the nanosecond time base)",
                row[4]
            )),
            1 if row[3].abs() >= super::MAX_TIME_S => Some(format!(
                "t0 = {} s is beyond ±292 years (the nanosecond time base)",
                row[3]
            )),
            1 if !(9.0..=10.5).contains(&row[5]) => {
                Some(format!("g = {} m/s² is not plausible", row[5]))
            }
            1 if row[0].abs() > 90.0 => Some(format!("latitude {}° is beyond ±90°", row[0])),
            2 if row.contains(&0.0) => Some("a scale factor is zero".into()),
            _ => None,
        };
        if let Some(problem) = bad {
            return Err(error(no, problem));
        }
    }
    let [a, b, c] = rows;
    Ok(PsinsHeader {
        pitch0_deg: a[0],
        roll0_deg: a[1],
        yaw0_deg: a[2],
        velocity0: [a[3], a[4], a[5]],
        latitude_deg: b[0],
        longitude_deg: b[1],
        height_m: b[2],
        t0_s: b[3],
        interval_ms: b[4],
        gravity: b[5],
        gyro_scale_arcsec: [c[0], c[1], c[2]],
        accel_scale_ug_s: [c[3], c[4], c[5]],
    })
}
