//! Replay of an MCAP recording (`ins run --record`): the raw IMU samples and the height aiding
//! exactly as the recorded run's driver published them, so the pipeline computes the same
//! solution again.
//!
//! The recording's raw channels are checked against this build's layout first (type name,
//! size, fingerprint): a recording of another layout is refused by name. A recording whose run
//! was killed is replayed up to its last flush, with a warning.

use std::path::Path;

use ins_messages::topics::{HeightAidingTopic, RawImuTopic};
use ins_messages::{HeightAiding, IMU_GAP_BEFORE, IMU_INVALID, IMU_SATURATED, RawImu};
use ins_recording::{RawReader, RecordingError, RecordingInfo};

use crate::baro::{BaroReader, BaroSample};
use crate::error::ReplayError;
use crate::record::{ImuRecord, status};

fn replay_error(e: RecordingError, path: &Path) -> ReplayError {
    ReplayError::Header {
        file: path.display().to_string(),
        line: 0,
        problem: e.to_string(),
    }
}

/// The record of a recorded wire sample (the inverse of [`crate::process::raw_imu`]).
pub fn record_of(raw: &RawImu) -> ImuRecord {
    let mut bits = 0;
    for (wire, bit) in [
        (IMU_SATURATED, status::SATURATED),
        (IMU_INVALID, status::INVALID),
        (IMU_GAP_BEFORE, status::GAP_BEFORE),
    ] {
        if raw.status & wire != 0 {
            bits |= bit;
        }
    }
    ImuRecord {
        seq: raw.header.imu_seq,
        t_ns: raw.header.sensor_time_ns,
        dt: raw.dt,
        dtheta: raw.dtheta,
        dv: raw.dv,
        status: bits,
    }
}

/// Opens a recording and checks its raw input channels against this build.
pub fn open_info(path: &Path) -> Result<RecordingInfo, ReplayError> {
    let info = RecordingInfo::open(path).map_err(|e| replay_error(e, path))?;
    info.check_inputs().map_err(|e| replay_error(e, path))?;
    Ok(info)
}

/// The recorded raw IMU samples, as records.
pub struct RecordedImu {
    reader: RawReader<RawImuTopic>,
    path: std::path::PathBuf,
    next_seq: u64,
    dt: Option<f64>,
}

impl RecordedImu {
    /// Opens the IMU channel of the recording at `path`.
    pub fn open(path: &Path) -> Result<RecordedImu, ReplayError> {
        let info = open_info(path)?;
        let reader = RawReader::open(&info).map_err(|e| replay_error(e, path))?;
        Ok(RecordedImu {
            reader,
            path: path.to_path_buf(),
            next_seq: 0,
            dt: None,
        })
    }

    /// The first sample's interval [s] (0 before the first sample).
    pub fn nominal_dt(&self) -> f64 {
        self.dt.unwrap_or(0.0)
    }
}

impl Iterator for RecordedImu {
    type Item = Result<ImuRecord, ReplayError>;

    fn next(&mut self) -> Option<Self::Item> {
        let raw = match self.reader.next() {
            Some(Ok(raw)) => raw,
            Some(Err(e)) => return Some(Err(replay_error(e, &self.path))),
            None => {
                if self.reader.truncated() {
                    tracing::warn!(
                        "{}: the recording ends in the middle (its run was killed); replayed \
                         its {} samples up to the last flush",
                        self.path.display(),
                        self.reader.read_count()
                    );
                }
                return None;
            }
        };
        if raw.header.imu_seq != self.next_seq {
            // The recorder counts what it missed; a recording with holes is not this run.
            return Some(Err(ReplayError::Header {
                file: self.path.display().to_string(),
                line: 0,
                problem: format!(
                    "recorded IMU sample {} follows {}: the recording misses samples and \
                     cannot replay its run exactly",
                    raw.header.imu_seq,
                    self.next_seq as i64 - 1
                ),
            }));
        }
        self.next_seq += 1;
        self.dt.get_or_insert(raw.dt);
        Some(Ok(record_of(&raw)))
    }
}

/// A height measurement to publish: time, height and, from a recording, its 1σ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AidingSample {
    /// Measurement time [ns].
    pub t_ns: i64,
    /// Height [m].
    pub height_m: f64,
    /// The recorded 1σ [m] (`None`: the driver's `--baro-sigma-m`).
    pub sigma: Option<f64>,
}

/// Where the height aiding comes from: a `t,h_m` file or a recording.
pub enum AidingInput {
    /// `--baro FILE`.
    File(BaroReader<std::io::BufReader<std::fs::File>>),
    /// The recording's `aiding/height` channel.
    Recorded(Box<RawReader<HeightAidingTopic>>, std::path::PathBuf),
}

impl AidingInput {
    /// The recording's height aiding.
    pub fn recorded(path: &Path) -> Result<AidingInput, ReplayError> {
        let info = open_info(path)?;
        let reader = RawReader::open(&info).map_err(|e| replay_error(e, path))?;
        Ok(AidingInput::Recorded(Box::new(reader), path.to_path_buf()))
    }

    /// The next measurement, `None` at the end.
    pub fn next_sample(&mut self) -> Option<Result<AidingSample, ReplayError>> {
        match self {
            AidingInput::File(r) => r.next_sample().map(|x| {
                x.map(|b: BaroSample| AidingSample {
                    t_ns: b.t_ns,
                    height_m: b.height_m,
                    sigma: None,
                })
            }),
            AidingInput::Recorded(r, path) => r.next().map(|x| {
                x.map(|h: HeightAiding| AidingSample {
                    t_ns: h.header.sensor_time_ns,
                    height_m: h.height,
                    sigma: Some(h.sigma),
                })
                .map_err(|e| replay_error(e, path))
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn record_of_inverts_raw_imu() {
        let r = ImuRecord {
            seq: 9,
            t_ns: 45_000_000,
            dt: 0.005,
            dtheta: [1e-6, -2e-6, 3e-6],
            dv: [0.01, -0.02, 0.049],
            status: status::SATURATED | status::GAP_BEFORE,
        };
        let raw = crate::process::raw_imu(&r, 123);
        assert_eq!(record_of(&raw), r);
    }
}
