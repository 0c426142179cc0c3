//! The three publishers of the driver and the end of their streams: each stream gets its
//! end-of-stream sample once, flagged as a stream error after a failure.

use ins_messages::topics::{
    Delivery, GnssTopic, HeightAidingTopic, RawImuTopic, Topic, TruthTopic,
};
use ins_messages::{
    GnssFix, HEADER_END_OF_STREAM, HEADER_STREAM_ERROR, Header, HeightAiding, RawImu, TruthSample,
};
use ins_runtime::{Output, Stage, mono_ns};

use super::{DriverError, setup};

/// The publishers, which streams are still open, and what was published besides IMU samples.
pub(super) struct Outputs {
    pub(super) imu: Output<RawImuTopic>,
    pub(super) truth: Output<TruthTopic>,
    pub(super) aiding: Output<HeightAidingTopic>,
    pub(super) gnss: Output<GnssTopic>,
    pub(super) truth_open: bool,
    pub(super) gnss_open: bool,
    aiding_open: bool,
    imu_open: bool,
    pub(super) aiding_count: u64,
    pub(super) truth_count: u64,
}

impl Outputs {
    /// The three publishers of `stage`, every stream open.
    pub(super) fn new(stage: &Stage) -> Result<Self, DriverError> {
        Self::with_imu_delivery(stage, RawImuTopic::SPEC.default_delivery)
    }

    /// The same, the IMU samples delivered as given (drop-and-count for a live sensor).
    pub(super) fn with_imu_delivery(stage: &Stage, imu: Delivery) -> Result<Self, DriverError> {
        Ok(Outputs {
            imu: stage
                .publisher_with::<RawImuTopic>(imu)
                .map_err(|e| setup("publisher")(&e))?,
            truth: stage
                .publisher::<TruthTopic>()
                .map_err(|e| setup("publisher")(&e))?,
            aiding: stage
                .publisher::<HeightAidingTopic>()
                .map_err(|e| setup("publisher")(&e))?,
            gnss: stage
                .publisher::<GnssTopic>()
                .map_err(|e| setup("publisher")(&e))?,
            truth_open: true,
            gnss_open: true,
            aiding_open: true,
            imu_open: true,
            aiding_count: 0,
            truth_count: 0,
        })
    }

    /// Whether the height aiding stream is still open.
    pub(super) fn aiding_open(&self) -> bool {
        self.aiding_open
    }

    /// Takes over whether the height aiding stream is still open (a restarted driver).
    pub(super) fn set_aiding_open(&mut self, open: bool) {
        self.aiding_open = open;
    }

    /// The header of an end-of-stream sample, flagged as a stream error if `error`.
    fn eos_header(next_seq: u64, t_ns: i64, error: bool) -> Header {
        Header {
            imu_seq: next_seq,
            sensor_time_ns: t_ns,
            origin_mono_ns: mono_ns(),
            flags: HEADER_END_OF_STREAM | if error { HEADER_STREAM_ERROR } else { 0 },
            ..Header::default()
        }
    }

    /// Ends the truth stream, if still open.
    pub(super) fn end_truth(
        &mut self,
        next_seq: u64,
        t_ns: i64,
        error: bool,
    ) -> Result<(), DriverError> {
        if std::mem::take(&mut self.truth_open) {
            let sample = TruthSample {
                header: Self::eos_header(next_seq, t_ns, error),
                ..TruthSample::default()
            };
            self.truth.publish(sample).map_err(|e| setup("truth")(&e))?;
        }
        Ok(())
    }

    /// Ends the height aiding stream, if still open.
    pub(super) fn end_aiding(
        &mut self,
        next_seq: u64,
        t_ns: i64,
        error: bool,
    ) -> Result<(), DriverError> {
        if std::mem::take(&mut self.aiding_open) {
            let sample = HeightAiding {
                header: Self::eos_header(next_seq, t_ns, error),
                ..HeightAiding::default()
            };
            self.aiding
                .publish(sample)
                .map_err(|e| setup("height aiding")(&e))?;
        }
        Ok(())
    }

    /// Ends the GNSS stream, if still open.
    pub(super) fn end_gnss(
        &mut self,
        next_seq: u64,
        t_ns: i64,
        error: bool,
    ) -> Result<(), DriverError> {
        if std::mem::take(&mut self.gnss_open) {
            let sample = GnssFix {
                header: Self::eos_header(next_seq, t_ns, error),
                ..GnssFix::default()
            };
            self.gnss.publish(sample).map_err(|e| setup("GNSS")(&e))?;
        }
        Ok(())
    }

    /// Ends every stream still open; the IMU stream last.
    pub(super) fn end_all(
        &mut self,
        next_seq: u64,
        t_ns: i64,
        error: bool,
    ) -> Result<(), DriverError> {
        let a = self.end_aiding(next_seq, t_ns, error);
        let b = self.end_truth(next_seq, t_ns, error);
        let c = self.end_gnss(next_seq, t_ns, error);
        if std::mem::take(&mut self.imu_open) {
            let sample = RawImu {
                header: Self::eos_header(next_seq, t_ns, error),
                ..RawImu::default()
            };
            self.imu.publish(sample).map_err(|e| setup("raw IMU")(&e))?;
        }
        a.and(b).and(c)
    }
}
