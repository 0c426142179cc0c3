//! `ins-recording`: MCAP recordings of INS runs.
//!
//! A recording (`ins run --record FILE.mcap`) holds
//!
//! - the **raw inputs** of the run, enough to replay it exactly (`ins replay FILE.mcap`): the
//!   `#[repr(C)]` payloads of `ins/v1/imu/raw`, `ins/v1/aiding/height` and
//!   `ins/v1/supervisor/mode`, each channel naming its payload's pinned type name, size and
//!   layout fingerprint, and the run's launch plan in the `ins.run` metadata record;
//! - **derived channels** that Foxglove and Lichtblick show without plug-ins:
//!   `foxglove.LocationFix` (map), `foxglove.PoseInFrame` (3D) and JSON channels of the
//!   solution, the alignment and the health (plots).
//!
//! Its modules: [`channels`] (topics, encodings, the raw channels' layout), [`derived`] (the
//! JSON messages and schemas), [`writer`] ([`Recorder`] and the [`RecordingSink`] thread),
//! [`queue`] (the sink's queue, bounded in bytes) and [`reader`] ([`RecordingInfo`], the layout
//! check, [`RawReader`]).
//!
//! Writing and reading back, without shared memory:
//!
//! ```
//! use std::collections::BTreeMap;
//! use ins_messages::topics::RawImuTopic;
//! use ins_messages::{Header, RawImu, layout::to_bytes};
//! use ins_recording::{Entry, Recorder, RecordingInfo, RawReader, channels, run_metadata};
//!
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("run.mcap");
//! let mut rec = Recorder::create(&path, run_metadata("{}", (45.0, 10.0, 100.0)),
//!                                &channels::input_channels(), (45.0, 10.0, 100.0))?;
//! let sample = RawImu { header: Header { imu_seq: 0, ..Header::default() }, dt: 0.005,
//!                       ..RawImu::default() };
//! rec.write_entry(&Entry::Raw { topic: "ins/v1/imu/raw".into(), t_ns: 5_000_000,
//!                               bytes: to_bytes(&sample) })?;
//! rec.finish()?;
//! let info = RecordingInfo::open(&path)?;
//! let back: Vec<RawImu> = RawReader::<RawImuTopic>::open(&info)?.collect::<Result<_, _>>()?;
//! assert_eq!(back, [sample]);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod channels;
pub mod derived;
pub mod queue;
pub mod reader;
pub mod writer;

use std::collections::BTreeMap;

pub use queue::{DEFAULT_QUEUE_BYTES, EntrySender, Overflow, QueueLimit};
pub use reader::{
    ChannelInfo, LayoutMismatch, RawReader, RecordingError, RecordingInfo, count_messages,
};
pub use writer::{Entry, RecordError, Recorder, RecordingSink, RecordingStats};

/// The `ins.run` metadata of a recording: the protocol version, this build's version, the run's
/// plan (`plan_json`, as the supervisor stores it) and the site (latitude, longitude [deg],
/// height [m]).
pub fn run_metadata(plan_json: &str, site: (f64, f64, f64)) -> BTreeMap<String, String> {
    BTreeMap::from([
        (
            channels::KEY_PROTOCOL.to_string(),
            ins_messages::PROTOCOL_VERSION.to_string(),
        ),
        (
            channels::KEY_INS_VERSION.to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        ),
        (channels::KEY_PLAN.to_string(), plan_json.to_string()),
        (
            channels::KEY_SITE.to_string(),
            serde_json::json!([site.0, site.1, site.2]).to_string(),
        ),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;
    use ins_messages::layout::to_bytes;
    use ins_messages::topics::{HeightAidingTopic, RawImuTopic};
    use ins_messages::{Header, HeightAiding, RawImu};

    fn raw(k: u64) -> RawImu {
        RawImu {
            header: Header {
                imu_seq: k,
                sensor_time_ns: (k as i64 + 1) * 5_000_000,
                ..Header::default()
            },
            dtheta: [k as f64 * 1e-7, -2e-7, 3e-7],
            dv: [1e-3, 2e-3, 0.049],
            dt: 0.005,
            ..RawImu::default()
        }
    }

    fn entry(s: &RawImu) -> Entry {
        Entry::Raw {
            topic: "ins/v1/imu/raw".into(),
            t_ns: s.header.sensor_time_ns,
            bytes: to_bytes(s),
        }
    }

    fn create(path: &std::path::Path, raw: &[channels::RawChannel]) -> Recorder {
        let site = (45.0, 10.0, 100.0);
        Recorder::create(path, run_metadata("{\"x\":1}", site), raw, site).unwrap()
    }

    #[test]
    fn raw_payloads_come_back_bit_for_bit_and_counts_match() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let mut rec = create(&path, &channels::input_channels());
        let samples: Vec<RawImu> = (0..5000).map(raw).collect();
        for s in &samples {
            rec.write_entry(&entry(s)).unwrap();
        }
        let aid = HeightAiding {
            height: 101.5,
            sigma: 1.0,
            ..HeightAiding::default()
        };
        rec.write_entry(&Entry::Raw {
            topic: "ins/v1/aiding/height".into(),
            t_ns: 0,
            bytes: to_bytes(&aid),
        })
        .unwrap();
        let stats = rec.finish().unwrap();
        assert_eq!(stats.messages["ins/v1/imu/raw"], 5000);
        let info = RecordingInfo::open(&path).unwrap();
        assert_eq!(info.run[channels::KEY_PLAN], "{\"x\":1}");
        info.check_inputs().unwrap();
        let back: Vec<RawImu> = RawReader::<RawImuTopic>::open(&info)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(back, samples);
        let aids: Vec<HeightAiding> = RawReader::<HeightAidingTopic>::open(&info)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(aids, [aid]);
        let counts = count_messages(&path).unwrap();
        assert_eq!(counts["ins/v1/imu/raw"], 5000);
        assert_eq!(counts["ins/v1/supervisor/mode"], 0);
        assert_eq!(counts[channels::LOCATION_TOPIC], 0);
    }

    #[test]
    fn a_file_cut_after_a_flush_reads_up_to_the_flush() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cut.mcap");
        let mut rec = create(&path, &channels::input_channels());
        for k in 0..300 {
            rec.write_entry(&entry(&raw(k))).unwrap();
        }
        // A flush as the recording thread does once a second, then more that a kill loses.
        std::thread::sleep(writer::FLUSH_EVERY);
        assert!(rec.flush_if_due().unwrap());
        let flushed = std::fs::metadata(&path).unwrap().len();
        for k in 300..400 {
            rec.write_entry(&entry(&raw(k))).unwrap();
        }
        drop(rec); // no summary: as if killed
        let bytes = std::fs::read(&path).unwrap();
        // Whatever came after the flush, cut anywhere in it.
        let cut = dir.path().join("cut2.mcap");
        std::fs::write(&cut, &bytes[..flushed as usize + 17]).unwrap();
        let info = RecordingInfo::open(&cut).unwrap();
        let mut reader = RawReader::<RawImuTopic>::open(&info).unwrap();
        let back: Vec<RawImu> = reader.by_ref().collect::<Result<_, _>>().unwrap();
        assert_eq!(back.len(), 300);
        assert_eq!(back[299], raw(299));
        assert!(reader.truncated());
    }

    #[test]
    fn another_layout_is_refused_naming_the_channel_and_both_fingerprints() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("old.mcap");
        let mut chans = channels::input_channels();
        chans[0].fingerprint ^= 0xdead;
        create(&path, &chans).finish().unwrap();
        let info = RecordingInfo::open(&path).unwrap();
        let e = info.check_inputs().unwrap_err().to_string();
        let ours = channels::fingerprint_text(chans[0].fingerprint ^ 0xdead);
        let theirs = channels::fingerprint_text(chans[0].fingerprint);
        assert!(e.contains("ins/v1/imu/raw"), "{e}");
        assert!(e.contains(&ours) && e.contains(&theirs), "{e}");
    }

    #[test]
    fn another_protocol_version_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("v2.mcap");
        let mut meta = run_metadata("{}", (0.0, 0.0, 0.0));
        meta.insert(channels::KEY_PROTOCOL.into(), "2".into());
        Recorder::create(&path, meta, &[], (0.0, 0.0, 0.0))
            .unwrap()
            .finish()
            .unwrap();
        let e = RecordingInfo::open(&path).unwrap_err().to_string();
        assert!(e.contains("protocol version 2"), "{e}");
    }
}
