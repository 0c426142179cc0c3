//! A stage built from another version of the wire types is refused, never misread.

use ins_messages::topics::RawImuTopic;
use ins_messages::{Delivery, NavSolution, RawImu, StageId, Topic, TopicSpec, wire_type};
use ins_runtime::{Domain, SetupError, Stage, StageOptions};

// The derive names the trait unqualified.
use iceoryx2::prelude::ZeroCopySend;

wire_type! {
    /// `RawImu` as an older build might have had it: the same pinned name, size and
    /// alignment, but `dv` and `dtheta` swapped. iceoryx2's own check accepts this type.
    pub struct SwappedRawImu as "ins::RawImu/v1" {
        /// header
        pub header: ins_messages::Header,
        /// swapped
        pub dv: [f64; 3],
        /// swapped
        pub dtheta: [f64; 3],
        /// dt
        pub dt: f64,
        /// status
        pub status: u32,
        /// reserved
        pub reserved: u32,
    }
}
impl ins_messages::Stamped for SwappedRawImu {
    fn header(&self) -> &ins_messages::Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut ins_messages::Header {
        &mut self.header
    }
}

struct SwappedTopic;
impl Topic for SwappedTopic {
    type Payload = SwappedRawImu;
    const SPEC: TopicSpec = RawImuTopic::SPEC;
}

struct WrongTypeTopic;
impl Topic for WrongTypeTopic {
    type Payload = NavSolution;
    const SPEC: TopicSpec = RawImuTopic::SPEC;
}

fn domain(tag: &str) -> Domain {
    Domain::new(&format!("m{}_{tag}", std::process::id())).unwrap()
}

fn stage(d: &Domain, name: &str) -> Stage {
    Stage::new(StageOptions::new(StageId::Tool, name, d.clone())).unwrap()
}

#[test]
fn swapped_fields_are_refused_by_the_layout_fingerprint() {
    assert_eq!(size_of::<SwappedRawImu>(), size_of::<RawImu>());
    let d = domain("swap");
    let a = stage(&d, "current");
    let _publisher = a.publisher::<RawImuTopic>().unwrap();
    let b = stage(&d, "old_build");
    let err = b
        .subscriber::<SwappedTopic>()
        .err()
        .expect("must be refused");
    let text = err.to_string();
    assert!(matches!(err, SetupError::Service { .. }), "{text}");
    assert!(text.contains("ins/v1/imu/raw"), "{text}");
    assert!(text.contains("another payload layout"), "{text}");
    drop((a, b, _publisher));
    ins_runtime::cleanup::remove_domain_files(&d).unwrap();
}

#[test]
fn another_payload_type_is_refused() {
    let d = domain("type");
    let a = stage(&d, "current");
    let _sub = a.subscriber::<RawImuTopic>().unwrap();
    let b = stage(&d, "wrong");
    let err = b
        .publisher_with::<WrongTypeTopic>(Delivery::Lossless)
        .err()
        .expect("must be refused");
    let text = err.to_string();
    assert!(text.contains("ins/v1/imu/raw"), "{text}");
    assert!(text.contains("another payload type"), "{text}");
    drop((a, b, _sub));
    ins_runtime::cleanup::remove_domain_files(&d).unwrap();
}
