//! Checkpoints: a stage's whole state after one IMU sample, serialized with bincode into a
//! fixed-size shared-memory payload ([`Checkpoint`]), kept by the supervisor and handed to the
//! stage's successor (README "Recovery").
//!
//! A checkpoint holds the stage's own state (its format is the stage's, versioned by the
//! stage) and the runtime's part: the heartbeat counters, the next `stream_seq` of every
//! output (a successor continues its predecessor's numbering, so consumers tell a duplicate
//! from a loss) and the position of every input (the successor drops what it already
//! covered). bincode's serde path writes `f64` as its bits: a restored stage computes exactly
//! what its predecessor would have.

use std::sync::atomic::Ordering::Relaxed;

use ins_messages::{Checkpoint, Header, StageId};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::error::CheckpointError;
use crate::liveness::Shared;
use crate::ports::InputPosition;

/// The most bytes one decoding may claim ([`decode`], [`from_bytes`]): bincode allocates a
/// string or byte vector at the length its prefix claims before reading it, so a corrupted
/// length (in a file with a valid checksum) would otherwise allocate up to 2^64 bytes and abort
/// the process. A thousand checkpoint payloads ([`ins_messages::CHECKPOINT_BYTES`]): far more
/// than any checkpoint or supervisor state decodes to. The limit does not change the encoding.
pub const DECODE_LIMIT: usize = 16 << 20;

type Config = bincode::config::Configuration<
    bincode::config::LittleEndian,
    bincode::config::Varint,
    bincode::config::Limit<DECODE_LIMIT>,
>;

fn config() -> Config {
    bincode::config::standard().with_limit::<DECODE_LIMIT>()
}

/// The counters a checkpoint carries.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    /// Samples received.
    pub received: u64,
    /// Samples published.
    pub published: u64,
    /// Samples lost on the way to this stage.
    pub lost_hop: u64,
    /// Samples excluded by this stage.
    pub lost_excluded: u64,
    /// Errors.
    pub errors: u64,
    /// Deliveries given up.
    pub undelivered: u64,
    /// Duplicates dropped.
    pub duplicates: u64,
    /// IMU samples flagged as following a gap.
    pub imu_gaps: u64,
    /// IMU samples flagged saturated or invalid.
    pub imu_bad_status: u64,
}

impl Counts {
    pub(crate) fn read(s: &Shared) -> Counts {
        Counts {
            received: s.received.load(Relaxed),
            published: s.published.load(Relaxed),
            lost_hop: s.lost_hop.load(Relaxed),
            lost_excluded: s.lost_excluded.load(Relaxed),
            errors: s.errors.load(Relaxed),
            undelivered: s.undelivered.load(Relaxed),
            duplicates: s.duplicates.load(Relaxed),
            imu_gaps: s.imu_gaps.load(Relaxed),
            imu_bad_status: s.imu_bad_status.load(Relaxed),
        }
    }

    pub(crate) fn write(&self, s: &Shared) {
        s.received.store(self.received, Relaxed);
        s.published.store(self.published, Relaxed);
        s.lost_hop.store(self.lost_hop, Relaxed);
        s.lost_excluded.store(self.lost_excluded, Relaxed);
        s.errors.store(self.errors, Relaxed);
        s.undelivered.store(self.undelivered, Relaxed);
        s.duplicates.store(self.duplicates, Relaxed);
        s.imu_gaps.store(self.imu_gaps, Relaxed);
        s.imu_bad_status.store(self.imu_bad_status, Relaxed);
    }
}

/// The runtime's part of a checkpoint.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RuntimePart {
    /// The counters.
    pub counts: Counts,
    /// Service name and next `stream_seq` of every output.
    pub outputs: Vec<(String, u64)>,
    /// Service name and position of every input.
    pub inputs: Vec<(String, Option<InputPosition>)>,
}

#[derive(Serialize)]
struct EnvelopeRef<'a, S> {
    runtime: &'a RuntimePart,
    state: &'a S,
}

#[derive(Deserialize)]
struct Envelope<S> {
    runtime: RuntimePart,
    state: S,
}

/// A stage's state restored from its predecessor's checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Restored<S> {
    /// The sample to resume at (the first one the checkpoint does not cover).
    pub next_seq: u64,
    /// Sensor time of the last sample covered [ns].
    pub sensor_time_ns: i64,
    /// The stage's own state.
    pub state: S,
}

/// Serializes a checkpoint into its wire sample.
pub fn encode<S: Serialize>(
    stage: StageId,
    instance: &str,
    format: u32,
    next_seq: u64,
    time_ns: i64,
    runtime: &RuntimePart,
    state: &S,
) -> Result<Checkpoint, CheckpointError> {
    let bytes = bincode::serde::encode_to_vec(EnvelopeRef { runtime, state }, config())
        .map_err(|e| CheckpointError::Encode(e.to_string()))?;
    let mut cp = Checkpoint {
        header: Header {
            imu_seq: next_seq,
            sensor_time_ns: time_ns,
            stage: stage as u16,
            ..Header::default()
        },
        format,
        ..Checkpoint::default()
    };
    cp.set_instance(instance);
    if !cp.set_bytes(&bytes) {
        return Err(CheckpointError::TooLarge {
            bytes: bytes.len(),
            max: ins_messages::CHECKPOINT_BYTES,
        });
    }
    Ok(cp)
}

/// Reads a checkpoint of stage `stage` with state format `format`; `origin` names where it
/// came from, for the errors.
pub fn decode<S: DeserializeOwned>(
    cp: &Checkpoint,
    stage: StageId,
    format: u32,
    origin: &str,
) -> Result<(RuntimePart, Restored<S>), CheckpointError> {
    if cp.header.stage != stage as u16 {
        return Err(CheckpointError::WrongStage {
            origin: origin.to_string(),
            found: StageId::from_wire(cp.header.stage)
                .map(|s| s.name().to_string())
                .unwrap_or_else(|| format!("stage {}", cp.header.stage)),
            expected: stage.name(),
        });
    }
    if cp.format != format {
        return Err(CheckpointError::WrongFormat {
            origin: origin.to_string(),
            found: cp.format,
            expected: format,
        });
    }
    let (env, used): (Envelope<S>, usize) = bincode::serde::decode_from_slice(cp.bytes(), config())
        .map_err(|e| CheckpointError::Decode {
            origin: origin.to_string(),
            reason: e.to_string(),
        })?;
    if used != cp.bytes().len() {
        return Err(CheckpointError::Decode {
            origin: origin.to_string(),
            reason: format!("{} bytes left over", cp.bytes().len() - used),
        });
    }
    Ok((
        env.runtime,
        Restored {
            next_seq: cp.header.imu_seq,
            sensor_time_ns: cp.header.sensor_time_ns,
            state: env.state,
        },
    ))
}

/// Serializes a value with the checkpoints' encoding (for states kept outside a stage).
pub fn to_bytes<S: Serialize>(value: &S) -> Result<Vec<u8>, CheckpointError> {
    bincode::serde::encode_to_vec(value, config())
        .map_err(|e| CheckpointError::Encode(e.to_string()))
}

/// Reads a value written by [`to_bytes`]; `origin` names where it came from.
pub fn from_bytes<S: DeserializeOwned>(bytes: &[u8], origin: &str) -> Result<S, CheckpointError> {
    let (v, used) = bincode::serde::decode_from_slice(bytes, config()).map_err(|e| {
        CheckpointError::Decode {
            origin: origin.to_string(),
            reason: e.to_string(),
        }
    })?;
    if used != bytes.len() {
        return Err(CheckpointError::Decode {
            origin: origin.to_string(),
            reason: format!("{} bytes left over", bytes.len() - used),
        });
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct State {
        q: [f64; 4],
        phase: u8,
        ring: Vec<(u64, f64)>,
    }

    #[test]
    fn round_trip_is_bit_exact_and_checks_stage_and_format() {
        let state = State {
            q: [0.1, -0.0, f64::MIN_POSITIVE, 1.0 / 3.0],
            phase: 2,
            ring: vec![(7, f64::NAN), (8, -1e-300)],
        };
        let runtime = RuntimePart {
            counts: Counts {
                received: 10,
                lost_hop: 1,
                ..Counts::default()
            },
            outputs: vec![("ins/v1/attitude/state".into(), 42)],
            inputs: vec![(
                "ins/v1/imu/corrected".into(),
                Some(InputPosition {
                    key: 41,
                    stream_seq: 41,
                }),
            )],
        };
        let cp = encode(StageId::Attitude, "attitude", 3, 42, 99, &runtime, &state).unwrap();
        assert_eq!(cp.header.imu_seq, 42);
        assert_eq!(cp.instance_name(), "attitude");
        let (rt, back) = decode::<State>(&cp, StageId::Attitude, 3, "test").unwrap();
        assert_eq!(rt, runtime);
        assert_eq!(back.next_seq, 42);
        assert_eq!(back.sensor_time_ns, 99);
        for (a, b) in back.state.q.iter().zip(&state.q) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
        assert!(back.state.ring[0].1.is_nan());
        assert_eq!(back.state.ring[1].1.to_bits(), (-1e-300f64).to_bits());
        assert!(matches!(
            decode::<State>(&cp, StageId::Navigation, 3, "test"),
            Err(CheckpointError::WrongStage { .. })
        ));
        assert!(matches!(
            decode::<State>(&cp, StageId::Attitude, 4, "test"),
            Err(CheckpointError::WrongFormat { .. })
        ));
    }

    #[test]
    fn a_state_too_large_for_the_payload_is_refused() {
        let big = vec![1u8; ins_messages::CHECKPOINT_BYTES];
        let e = encode(
            StageId::Health,
            "health",
            1,
            0,
            0,
            &RuntimePart::default(),
            &big,
        );
        assert!(matches!(e, Err(CheckpointError::TooLarge { .. })), "{e:?}");
    }
}
