//! The `ins-calibration` process: `ins/v1/imu/raw` ([`RawImu`]) in, compensated
//! `ins/v1/imu/corrected` ([`CorrectedImu`]) out, one output per input sample with the input's
//! header, so gaps and latency trace end to end.
//!
//! The work per sample is [`Compensator::step`], a plain function of the sample, so it is
//! tested without shared memory. A sample whose increments are (or compensate to) NaN or
//! infinity is not passed on as numbers: it is published with zero increments and
//! [`IMU_INVALID`], and counted as an error (logged once, with its `imu_seq`).
//!
//! On the input's end of stream the stage publishes an end-of-stream sample (with the input's
//! flags, so [`ins_messages::HEADER_STREAM_ERROR`] propagates), reports Finished and exits 0.
//! On SIGINT/SIGTERM it stops without ending its output: a restarted instance continues the
//! stream.

use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;
use ins_messages::topics::{CorrectedImuTopic, RawImuTopic};
use ins_messages::{CorrectedImu, HEADER_CUT, IMU_INVALID, RawImu, StageId, StageState};
use ins_runtime::{Flow, ReceiveError, RunEnd, Stage, StageArgs};

use crate::model::Calibration;

/// Samples published between wake-ups of the subscribers within one batch: far fewer than a
/// subscriber buffer, so a consumer is woken before its queue fills.
const WAKE_EVERY: u32 = 64;

/// Command line of `ins-calibration`.
#[derive(Debug, Clone, Parser)]
#[command(
    name = "ins-calibration",
    about = "Compensates the raw IMU samples (bias, scale factor, misalignment, mounting) and \
             publishes the corrected samples",
    after_help = "Exit status: 0 end of stream or terminated by SIGINT/SIGTERM; 1 set-up or \
                  runtime error (calibration file, shared memory, no upstream publisher); \
                  2 bad arguments.\n\nExample:\n  ins-calibration --calibration imu.toml \
                  --domain run1"
)]
pub struct CalibrationCli {
    /// Stage options.
    #[command(flatten)]
    pub stage: StageArgs,
    /// Calibration file (TOML, see `ins_calibration::model`) [default: identity].
    #[arg(long, value_name = "PATH")]
    pub calibration: Option<PathBuf>,
    /// Longest wait for the raw IMU publisher [s].
    #[arg(long, default_value_t = 30.0)]
    pub connect_timeout_s: f64,
}

/// Fingerprint of a calibration for [`CorrectedImu::calibration_id`]: FNV-1a (64 bit) of its
/// canonical TOML text, never 0 (0 means the identity, no file).
pub fn fingerprint(calibration: &Calibration) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in calibration.to_toml_string().bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h.max(1)
}

/// Version of the checkpoint state ([`Compensator::checkpoint`]).
pub const STATE_FORMAT: u32 = 1;

/// The per-sample work of the stage.
#[derive(Debug, Clone)]
pub struct Compensator {
    calibration: Calibration,
    id: u64,
    invalid: u64,
}

impl Compensator {
    /// With a calibration and its id (see [`fingerprint`]).
    pub fn new(calibration: Calibration, id: u64) -> Self {
        Compensator {
            calibration,
            id,
            invalid: 0,
        }
    }

    /// The identity calibration, id 0.
    pub fn identity() -> Self {
        Self::new(Calibration::identity(), 0)
    }

    /// The calibration id put into every output.
    pub fn calibration_id(&self) -> u64 {
        self.id
    }

    /// Samples found non-finite so far.
    pub fn invalid_count(&self) -> u64 {
        self.invalid
    }

    /// The state a checkpoint holds: the compensation is a pure function of the sample, so
    /// only the count of non-finite samples (the calibration comes from the same file).
    pub fn checkpoint(&self) -> u64 {
        self.invalid
    }

    /// Resumes from [`Compensator::checkpoint`].
    pub fn restore(&mut self, invalid: u64) {
        self.invalid = invalid;
    }

    /// Compensates one sample. Returns the output and whether the sample was non-finite
    /// (then its increments are zero and it is flagged [`IMU_INVALID`]).
    pub fn step(&mut self, raw: &RawImu) -> (CorrectedImu, bool) {
        let mut out = CorrectedImu {
            header: raw.header,
            dt: raw.dt,
            status: raw.status,
            calibration_id: self.id,
            ..CorrectedImu::default()
        };
        let finite_in =
            raw.dt.is_finite() && raw.dtheta.iter().chain(&raw.dv).all(|x| x.is_finite());
        if finite_in {
            let (dtheta, dv) = self
                .calibration
                .compensate_arrays(raw.dtheta, raw.dv, raw.dt);
            if dtheta.iter().chain(&dv).all(|x| x.is_finite()) {
                out.dtheta = dtheta;
                out.dv = dv;
                return (out, false);
            }
        }
        self.invalid += 1;
        out.status |= IMU_INVALID;
        (out, true)
    }

    /// The end-of-stream output for the input's end-of-stream sample (same header and flags).
    pub fn end_of_stream(&self, raw: &RawImu) -> CorrectedImu {
        CorrectedImu {
            header: raw.header,
            calibration_id: self.id,
            ..CorrectedImu::default()
        }
    }
}

/// Why the stage stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationStageError {
    /// The calibration file cannot be used.
    #[error(transparent)]
    Calibration(#[from] crate::model::CalibrationError),
    /// Shared memory set-up.
    #[error(transparent)]
    Setup(#[from] ins_runtime::SetupError),
    /// Waiting for the upstream publisher.
    #[error(transparent)]
    Connect(#[from] ReceiveError),
    /// The wait loop or the handler.
    #[error(transparent)]
    Run(#[from] ins_runtime::RunError),
    /// The checkpoint to resume from cannot be used.
    #[error(transparent)]
    Restore(#[from] ins_runtime::CheckpointError),
}

/// The per-sample work from the command line (also for the in-process composition).
pub fn compensator(cli: &CalibrationCli) -> Result<Compensator, crate::model::CalibrationError> {
    Ok(match &cli.calibration {
        Some(path) => {
            let calibration = Calibration::load(path)?;
            let id = fingerprint(&calibration);
            Compensator::new(calibration, id)
        }
        None => Compensator::identity(),
    })
}

/// Runs the stage; `Ok` at the end of stream or on SIGINT/SIGTERM.
pub fn run(cli: &CalibrationCli) -> Result<RunEnd, CalibrationStageError> {
    let mut compensator = compensator(cli)?;
    let stage = Stage::new(cli.stage.init(StageId::Calibration))?;
    let output = stage.publisher::<CorrectedImuTopic>()?;
    let input = stage.subscriber::<RawImuTopic>()?;
    if let Some(r) = stage.restore::<u64>(STATE_FORMAT)? {
        compensator.restore(r.state);
    }
    let connect_timeout = Duration::from_secs_f64(cli.connect_timeout_s.max(0.0));
    match input.connect(connect_timeout) {
        Ok(()) => {}
        Err(ReceiveError::Interrupted) => return Ok(RunEnd::Terminated),
        Err(e) => {
            stage.set_state(StageState::Failed);
            return Err(e.into());
        }
    }
    tracing::info!(
        calibration_id = compensator.calibration_id(),
        "connected to {}",
        input.service_name()
    );
    stage.set_state(StageState::Ready);
    match stage.wait_for_consumers(&[&output], connect_timeout) {
        Ok(()) => {}
        Err(ReceiveError::Interrupted) => return Ok(RunEnd::Terminated),
        Err(e) => return Err(e.into()),
    }
    let end = stage.run(&[&input], |_wake| {
        let mut unwoken = 0u32;
        while let Some(raw) = input.receive()? {
            if raw.header.is_end_of_stream() {
                output.publish(compensator.end_of_stream(&raw))?;
                return Ok(Flow::Finish);
            }
            stage.note_imu_status(
                raw.status & ins_messages::IMU_GAP_BEFORE != 0,
                raw.status & (ins_messages::IMU_SATURATED | IMU_INVALID) != 0,
            );
            let (out, invalid) = compensator.step(&raw);
            if invalid {
                stage.count_error();
                if compensator.invalid_count() == 1 {
                    tracing::warn!(
                        imu_seq = raw.header.imu_seq,
                        "non-finite IMU sample: published as invalid (further ones are \
                         counted in the heartbeat's errors)"
                    );
                }
            }
            output.publish_without_wake(out)?;
            unwoken += 1;
            if unwoken >= WAKE_EVERY {
                output.wake()?;
                unwoken = 0;
            }
            if raw.header.flags & HEADER_CUT != 0 {
                stage.checkpoint(&input, &raw.header, STATE_FORMAT, &compensator.checkpoint())?;
            }
        }
        if unwoken > 0 {
            output.wake()?;
        }
        Ok(Flow::Continue)
    })?;
    Ok(end)
}

/// Runs the stage and returns the exit status, printing an error on stderr.
pub fn main(cli: CalibrationCli) -> i32 {
    match run(&cli) {
        Ok(_) => 0,
        Err(e) => {
            eprintln!("ins-calibration: {e}");
            1
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::TriadErrors;
    use ins_messages::{HEADER_END_OF_STREAM, HEADER_STREAM_ERROR, Header, IMU_GAP_BEFORE};
    use nalgebra::{Matrix3, Vector3};

    fn raw(seq: u64) -> RawImu {
        RawImu {
            header: Header {
                imu_seq: seq,
                sensor_time_ns: 10_000_000 * seq as i64,
                origin_mono_ns: 99,
                ..Header::default()
            },
            dtheta: [1e-6, -2e-6, 3e-6],
            dv: [0.001, 0.002, 0.098],
            dt: 0.01,
            status: IMU_GAP_BEFORE,
            reserved: 0,
        }
    }

    #[test]
    fn identity_passes_increments_and_header_through() {
        let mut c = Compensator::identity();
        let r = raw(5);
        let (out, invalid) = c.step(&r);
        assert!(!invalid);
        assert_eq!(out.header, r.header);
        assert_eq!((out.dtheta, out.dv, out.dt), (r.dtheta, r.dv, r.dt));
        assert_eq!(out.status, IMU_GAP_BEFORE);
        assert_eq!(out.calibration_id, 0);
    }

    #[test]
    fn accelerometer_bias_is_removed() {
        // A bias of 0.01 m/s² on z over 10 ms is 1e-4 m/s of Δv.
        let accel = TriadErrors {
            bias: Vector3::new(0.0, 0.0, 0.01),
            ..TriadErrors::zero()
        };
        let cal = Calibration::new(accel, TriadErrors::zero(), Matrix3::identity()).unwrap();
        let id = fingerprint(&cal);
        assert_ne!(id, 0);
        assert_eq!(id, fingerprint(&cal.clone()));
        assert_ne!(id, fingerprint(&Calibration::identity()));
        let mut c = Compensator::new(cal, id);
        let (out, _) = c.step(&raw(1));
        assert!((out.dv[2] - (0.098 - 1e-4)).abs() < 1e-15);
        assert_eq!(out.calibration_id, id);
    }

    #[test]
    fn non_finite_sample_is_flagged_and_counted_not_passed_as_nan() {
        let mut c = Compensator::identity();
        let mut r = raw(3);
        r.dv[1] = f64::NAN;
        let (out, invalid) = c.step(&r);
        assert!(invalid);
        assert_eq!(out.status & IMU_INVALID, IMU_INVALID);
        assert!(out.dtheta.iter().chain(&out.dv).all(|x| x.is_finite()));
        assert_eq!(out.header.imu_seq, 3);
        r.dt = f64::INFINITY;
        r.dv[1] = 0.0;
        assert!(c.step(&r).1);
        assert_eq!(c.invalid_count(), 2);
    }

    #[test]
    fn end_of_stream_keeps_the_error_flag() {
        let c = Compensator::identity();
        let mut r = RawImu::default();
        r.header.imu_seq = 17;
        r.header.flags = HEADER_END_OF_STREAM | HEADER_STREAM_ERROR;
        let out = c.end_of_stream(&r);
        assert!(out.header.is_end_of_stream());
        assert_eq!(out.header.flags & HEADER_STREAM_ERROR, HEADER_STREAM_ERROR);
        assert_eq!(out.header.imu_seq, 17);
    }
}
