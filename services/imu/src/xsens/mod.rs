//! Live input from an Xsens MTi: the MTData2 message of the Xsens MT low-level communication
//! protocol, decoded into [`ImuRecord`]s. Pure (no port, no process): the driver feeds it the
//! bytes it reads from a serial port or UDP socket, and tests feed it what [`Encoder`] writes.
//!
//! - **Framing** ([`FrameReader`]): preamble `0xFA`, bus id `0xFF`, message id (`0x36`:
//!   MTData2), length (`0xFF`: a 2-byte big-endian extended length follows), data, checksum
//!   (every byte after the preamble sums to 0 mod 256). Garbage, a bad checksum or an
//!   impossible length is skipped by resynchronizing on the next preamble and counted
//!   ([`Counters`]); a frame split across reads is put together. Other messages are skipped.
//! - **Packets** ([`Mtdata2`]): data identifier (u16 BE), size (u8), big-endian payload.
//!   Required: DeltaQ (`0x8030` group) and DeltaV (`0x4010` group), in float32 or float64
//!   (the identifier's low two bits: 0 float32, 3 float64); the fixed-point formats (1: 12.20,
//!   2: 16.32) are refused by name ([`XsensError::Unsupported`]). Used when present:
//!   PacketCounter (`0x1020`), SampleTimeFine (`0x1060`, 10 kHz ticks), StatusWord (`0xE020`:
//!   the accelerometer and gyro clipping flags, bits 8–13, mark the sample saturated).
//!   Unknown packets are skipped by their size.
//! - **Meaning** ([`Decoder`]): DeltaQ, the orientation increment as a quaternion (scalar
//!   first), becomes the rotation vector exactly, `2·atan2(|v|, q0)·v/|v|`; DeltaV is the
//!   velocity increment. Both are in the sensor frame and mapped to the body frame (x right,
//!   y forward, z up) by the [`Mount`] (default: the sensor's x forward, y left, z up).
//! - **Time and gaps**: the sensor time is the unwrapped SampleTimeFine (u32 wrap-around),
//!   else the configured rate. A PacketCounter jump (u16 wrap-around; without a counter, a
//!   SampleTimeFine step longer than 1.5 intervals of the configured rate) means samples are
//!   missing: they are counted in [`Counters::gaps`], the next record is flagged
//!   [`status::GAP_BEFORE`] and its `seq` jumps by as many: **a record's `seq` numbers the
//!   sensor's samples**, so a missing sample leaves a hole downstream (unlike a replay, where
//!   a skipped line consumes no number). The record's `dt` is its own interval (what its
//!   increments cover); the missing time is the difference of the sensor times less `dt`.
//!
//! ```
//! use ins_imu::xsens::{Decoder, DecoderConfig, Encoder, Format, Mount};
//! use ins_imu::ImuRecord;
//!
//! let mut enc = Encoder::new(Format::Float64, Mount::default(), 400.0);
//! let rec = ImuRecord { seq: 0, t_ns: 2_500_000, dt: 0.0025, dtheta: [1e-5, 2e-5, -3e-5],
//!                       dv: [0.001, 0.002, 0.0245], status: 0 };
//! let bytes = enc.frame(&rec);
//! let mut dec = Decoder::new(DecoderConfig { rate_hz: Some(400.0), mount: Mount::default() });
//! dec.push(&bytes);
//! let got = dec.next_record().unwrap().unwrap();
//! assert!((got.dtheta[2] - rec.dtheta[2]).abs() < 1e-15);
//! assert_eq!(dec.counters().frames, 1);
//! ```
//!
//! [`ImuRecord`]: crate::ImuRecord
//! [`status::GAP_BEFORE`]: crate::status::GAP_BEFORE

mod decoder;
mod encode;
mod frame;
mod mount;
mod packets;

pub use decoder::{Decoder, DecoderConfig, ResumePoint, rotation_vector};
pub use encode::{Encoder, delta_q, frame_of};
pub use frame::{Frame, FrameReader, checksum};
pub use mount::{Mount, MountError};
pub use packets::{Format, Mtdata2};

/// First byte of every frame.
pub const PREAMBLE: u8 = 0xFA;
/// Bus identifier of the master device (every message from an MTi).
pub const BUS_ID: u8 = 0xFF;
/// Message identifier of MTData2.
pub const MID_MTDATA2: u8 = 0x36;
/// The longest data field accepted; a longer length is taken for corruption.
pub const MAX_DATA_LEN: usize = 2048;
/// SampleTimeFine ticks per second.
pub const TICKS_PER_S: u32 = 10_000;

/// Data identifiers (the format bits 0–1 and coordinate bits 2–3 cleared).
pub mod data_id {
    /// PacketCounter, u16.
    pub const PACKET_COUNTER: u16 = 0x1020;
    /// SampleTimeFine, u32, 10 kHz ticks.
    pub const SAMPLE_TIME_FINE: u16 = 0x1060;
    /// DeltaQ: the orientation increment quaternion (q0 scalar first).
    pub const DELTA_Q: u16 = 0x8030;
    /// DeltaV: the velocity increment [m/s].
    pub const DELTA_V: u16 = 0x4010;
    /// StatusWord, u32.
    pub const STATUS_WORD: u16 = 0xE020;
}

/// StatusWord bits 8–13: clipping of the accelerometer (x, y, z) and gyro (x, y, z).
pub const STATUS_CLIP_MASK: u32 = 0x3F00;

/// What the decoder counted (serializable: a live driver's checkpoint keeps it).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Counters {
    /// Valid MTData2 frames decoded into a record.
    pub frames: u64,
    /// Frames with a wrong checksum.
    pub checksum_errors: u64,
    /// Times the decoder lost the frame boundary and searched for the next preamble.
    pub resyncs: u64,
    /// Bytes that were not part of a valid frame.
    pub bytes_skipped: u64,
    /// Samples missing, from PacketCounter (or SampleTimeFine) jumps.
    pub gaps: u64,
    /// Checked MTData2 frames whose content is unusable (packets overrunning the frame, a
    /// wrong size, non-finite values, a repeated counter): no record.
    pub invalid: u64,
    /// Checked frames of other messages (skipped).
    pub other_messages: u64,
}

/// A problem the decoder cannot go on from (the device is configured for an output it does
/// not read).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum XsensError {
    /// A required output in a format this decoder does not read, e.g. fixed point.
    #[error(
        "Xsens MTData2: {what} (data id {id:#06x}) is in {format}, which is not supported: \
         configure the MTi to output it as float32 or float64"
    )]
    Unsupported {
        /// The output (`DeltaQ`, `DeltaV`).
        what: &'static str,
        /// Its data identifier as received.
        id: u16,
        /// The format's name.
        format: &'static str,
    },
    /// A frame lacks a required output.
    #[error(
        "Xsens MTData2 frame {frame} has no {what} ({id:#06x}): configure the MTi to output \
         DeltaQ and DeltaV"
    )]
    Missing {
        /// The output.
        what: &'static str,
        /// Its data identifier.
        id: u16,
        /// The number of the frame (from 1).
        frame: u64,
    },
    /// Neither SampleTimeFine nor a configured rate gives the sample interval.
    #[error(
        "Xsens MTData2: no SampleTimeFine (0x1060) in the data and no rate configured: give \
         the output rate (--rate-hz, source.rate_hz) or enable SampleTimeFine"
    )]
    NoTime,
}
