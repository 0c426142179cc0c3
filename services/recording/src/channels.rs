//! The channels of a recording: their topics, encodings and schemas.
//!
//! Two kinds:
//!
//! - **Raw inputs** (what a replay needs): the `#[repr(C)]` payloads of a service exactly as
//!   they crossed the shared memory, topic = the service name (`ins/v1/imu/raw`). The channel's
//!   metadata carries the payload's pinned type name, its size and its layout fingerprint
//!   ([`ins_messages::layout`]), so a build of another layout refuses the channel by name
//!   instead of misreading it.
//! - **Derived** (to look at a run in Foxglove or Lichtblick without plug-ins): JSON messages,
//!   one per row of `solution.csv`, on `foxglove.LocationFix` (map), `foxglove.PoseInFrame`
//!   (3D), and plain JSON channels for the plot panel (alignment, solution, health).

use std::collections::BTreeMap;

use iceoryx2::prelude::ZeroCopySend;
use ins_messages::Topic;
use ins_messages::layout::Layout;

/// Message encoding of the raw channels: the payload's bytes in the `#[repr(C)]` layout of
/// this build (little-endian on the machines it runs on).
pub const RAW_ENCODING: &str = "ins.repr_c";
/// Schema encoding of the raw channels: a JSON object naming the type, its size and its
/// layout fingerprint.
pub const RAW_SCHEMA_ENCODING: &str = "ins.layout";
/// Message encoding of the derived channels.
pub const JSON_ENCODING: &str = "json";
/// Schema encoding of the derived channels.
pub const JSON_SCHEMA_ENCODING: &str = "jsonschema";

/// Name of the metadata record that describes the run (its plan, versions).
pub const RUN_METADATA: &str = "ins.run";
/// Key of [`RUN_METADATA`]: the wire protocol version (`ins/v<N>/…`).
pub const KEY_PROTOCOL: &str = "protocol_version";
/// Key of [`RUN_METADATA`]: the recorded run's launch plan and options (JSON).
pub const KEY_PLAN: &str = "plan";
/// Key of [`RUN_METADATA`]: the version of `ins` that recorded it.
pub const KEY_INS_VERSION: &str = "ins_version";
/// Key of [`RUN_METADATA`]: the site latitude, longitude [deg], height [m] (JSON array).
pub const KEY_SITE: &str = "site";

/// Keys of a raw channel's metadata.
pub const META_TYPE_NAME: &str = "type_name";
/// The layout fingerprint, `0x` and 16 hex digits.
pub const META_FINGERPRINT: &str = "layout_fingerprint";
/// The payload size in bytes.
pub const META_SIZE: &str = "size";
/// The wire protocol version.
pub const META_PROTOCOL: &str = "protocol_version";

/// Derived channel: `foxglove.LocationFix`, one per row.
pub const LOCATION_TOPIC: &str = "/ins/location";
/// Derived channel: `foxglove.PoseInFrame` in the site's local East-North-Up frame.
pub const POSE_TOPIC: &str = "/ins/pose";
/// Derived channel: the row of `solution.csv` as JSON (every mode).
pub const SOLUTION_TOPIC: &str = "/ins/solution";
/// Derived channel: the alignment report of each row during the alignment.
pub const ALIGNMENT_TOPIC: &str = "/ins/alignment";
/// Derived channel: every health status the supervisor received.
pub const HEALTH_TOPIC: &str = "/ins/health";

/// Schema name of [`SOLUTION_TOPIC`].
pub const SOLUTION_SCHEMA: &str = "ins.Solution";
/// Schema name of [`ALIGNMENT_TOPIC`].
pub const ALIGNMENT_SCHEMA: &str = "ins.Alignment";
/// Schema name of [`HEALTH_TOPIC`].
pub const HEALTH_SCHEMA: &str = "ins.Health";
/// Schema name of [`LOCATION_TOPIC`].
pub const LOCATION_SCHEMA: &str = "foxglove.LocationFix";
/// Schema name of [`POSE_TOPIC`].
pub const POSE_SCHEMA: &str = "foxglove.PoseInFrame";

/// The frame of [`POSE_TOPIC`]: East-North-Up axes at the site, origin at the site.
pub const SITE_FRAME: &str = "site_enu";

/// A raw channel: a service and the layout of its payload in this build.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawChannel {
    /// The service name, also the channel's topic (`ins/v1/imu/raw`).
    pub topic: String,
    /// The payload's pinned type name (`ins::RawImu/v1`).
    pub type_name: &'static str,
    /// The payload's layout fingerprint.
    pub fingerprint: u64,
    /// The payload's size in bytes.
    pub size: usize,
}

impl RawChannel {
    /// The raw channel of topic `T` as this build lays it out.
    pub fn of<T: Topic>() -> RawChannel {
        RawChannel {
            topic: T::SPEC.service_name(),
            // SAFETY: `type_name` only returns the name pinned by the `wire_type!` macro; the
            // unsafety of the trait concerns implementing it, not asking for the name.
            type_name: unsafe { <T::Payload as ZeroCopySend>::type_name() },
            fingerprint: <T::Payload as Layout>::FINGERPRINT,
            size: size_of::<T::Payload>(),
        }
    }

    /// The channel's metadata as written into the recording.
    pub fn metadata(&self) -> BTreeMap<String, String> {
        BTreeMap::from([
            (META_TYPE_NAME.to_string(), self.type_name.to_string()),
            (
                META_FINGERPRINT.to_string(),
                fingerprint_text(self.fingerprint),
            ),
            (META_SIZE.to_string(), self.size.to_string()),
            (
                META_PROTOCOL.to_string(),
                ins_messages::PROTOCOL_VERSION.to_string(),
            ),
        ])
    }

    /// The schema data: a JSON description of the payload.
    pub fn schema(&self) -> Vec<u8> {
        serde_json::json!({
            "type_name": self.type_name,
            "size": self.size,
            "layout_fingerprint": fingerprint_text(self.fingerprint),
            "layout": "#[repr(C)] struct of the ins-messages crate, little-endian",
        })
        .to_string()
        .into_bytes()
    }
}

/// A fingerprint as written: `0x` and 16 hex digits.
pub fn fingerprint_text(f: u64) -> String {
    format!("{f:#018x}")
}

/// The inputs a replay needs, in this build's layout: the raw IMU samples, the height aiding,
/// the mode commands.
pub fn input_channels() -> Vec<RawChannel> {
    use ins_messages::topics::{HeightAidingTopic, ModeCommandTopic, RawImuTopic};
    vec![
        RawChannel::of::<RawImuTopic>(),
        RawChannel::of::<HeightAidingTopic>(),
        RawChannel::of::<ModeCommandTopic>(),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_channels_name_their_pinned_types_and_fingerprints() {
        let ch = input_channels();
        assert_eq!(ch[0].topic, "ins/v1/imu/raw");
        assert_eq!(ch[0].type_name, "ins::RawImu/v1");
        assert_eq!(ch[0].size, size_of::<ins_messages::RawImu>());
        assert_eq!(ch[0].size, 112);
        assert_eq!(
            ch[0].fingerprint,
            <ins_messages::RawImu as Layout>::FINGERPRINT
        );
        assert_eq!(ch[1].type_name, "ins::HeightAiding/v1");
        assert_eq!(ch[2].topic, "ins/v1/supervisor/mode");
        let m = ch[0].metadata();
        assert_eq!(m[META_FINGERPRINT].len(), 18);
        assert!(m[META_FINGERPRINT].starts_with("0x"));
    }
}
