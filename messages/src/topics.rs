//! The services of the system: one place for their names, payload types and limits.
//!
//! iceoryx2 fixes a service's limits when the first process creates it (pitfall 5 in
//! `IOX2-NOTES.md`), so every stage creates or opens services only through these specs. The
//! limits leave spare subscriber and node slots for tools and for a restarted stage.
//!
//! Names are `ins/v1/<topic>`; the deployment domain is not part of the name but of the
//! iceoryx2 configuration (prefix and root path), see the runtime crate, so two domains never
//! share a single file or shared-memory segment.

use core::fmt::Debug;

use iceoryx2::prelude::ZeroCopySend;

use crate::Stamped;
use crate::layout::Layout;
use crate::{
    AidingCorrection, AlignmentState, AttitudeSample, Checkpoint, CorrectedImu, GnssFix,
    HealthStatus, Heartbeat, HeightAiding, ModeCommand, NavSolution, RawImu, TruthSample,
};

/// How a publisher treats a subscriber whose buffer is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Wait until the subscriber has room (replay: nothing may be lost), bounded by a
    /// give-up timeout after which the delivery to that subscriber is dropped and counted.
    Lossless,
    /// Drop the new sample for that subscriber and count it (a live sensor must not wait).
    DropAndCount,
}

/// How the samples of a service follow each other, for duplicate and loss detection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    /// No order: every sample counts (commands, heartbeats, status).
    None,
    /// `header.imu_seq` increases strictly: a sample at or below the last one taken is a
    /// duplicate (a restarted producer repeating itself) and is dropped by the subscriber.
    ImuSeq,
    /// `header.stream_seq` increases strictly (several samples may share an `imu_seq`).
    StreamSeq,
}

/// Samples a data service keeps for late subscribers: what a restarted consumer needs from
/// its upstream to resume at its checkpoint (README "Recovery").
pub const RESEND_HISTORY: usize = 4096;

/// Items per shared-memory sample on a data service at most ([`TopicSpec::batch`]): a replay
/// at full speed pays one loan, send, receive and release for this many items; a paced or
/// live stream sends one item per sample.
pub const DATA_BATCH: usize = 8;

/// Static description of one service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicSpec {
    /// Topic path below `ins/v<version>/`.
    pub topic: &'static str,
    /// Samples a late-joining subscriber receives from the publisher's history.
    pub history: usize,
    /// Buffer of each subscriber, in samples.
    pub subscriber_buffer: usize,
    /// Largest subscriber buffer, in samples: that of a restarted subscriber, which takes the
    /// whole history at once (at least `history`).
    pub max_subscriber_buffer: usize,
    /// How the samples follow each other.
    pub order: Order,
    /// Publishers allowed at once (a restarted stage may overlap its dead predecessor).
    pub max_publishers: usize,
    /// Subscribers allowed at once.
    pub max_subscribers: usize,
    /// Nodes allowed to open the service at once.
    pub max_nodes: usize,
    /// Delivery a publisher uses unless configured otherwise.
    pub default_delivery: Delivery,
    /// Items one shared-memory sample carries at most (the payload is a slice `[T]`): a
    /// publisher gathers what it publishes between two wake-ups of its subscribers up to this
    /// many. 1 for control services, whose history must be one item each.
    pub batch: usize,
}

impl TopicSpec {
    /// Full service name, e.g. `ins/v1/imu/raw`.
    pub fn service_name(&self) -> String {
        format!("ins/v{}/{}", crate::PROTOCOL_VERSION, self.topic)
    }

    /// Name of the companion event service that wakes the subscribers.
    pub fn event_name(&self) -> String {
        format!("{}/wakeup", self.service_name())
    }
}

/// A service: its payload type and its spec.
pub trait Topic: 'static {
    /// The sample type carried.
    type Payload: ZeroCopySend + Layout + Stamped + Copy + Debug + Default + 'static;
    /// Name and limits.
    const SPEC: TopicSpec;
}

/// A stream of data samples in `imu_seq` order with the resend history.
const fn data_spec(topic: &'static str) -> TopicSpec {
    TopicSpec {
        topic,
        history: RESEND_HISTORY,
        subscriber_buffer: 512,
        max_subscriber_buffer: RESEND_HISTORY,
        order: Order::ImuSeq,
        max_publishers: 2,
        max_subscribers: 8,
        max_nodes: 20,
        default_delivery: Delivery::Lossless,
        batch: DATA_BATCH,
    }
}

/// A service without order or resend history, with history `history`.
const fn control_spec(topic: &'static str, history: usize, buffer: usize) -> TopicSpec {
    TopicSpec {
        topic,
        history,
        subscriber_buffer: buffer,
        max_subscriber_buffer: buffer,
        order: Order::None,
        max_publishers: 2,
        max_subscribers: 8,
        max_nodes: 20,
        default_delivery: Delivery::Lossless,
        batch: 1,
    }
}

macro_rules! topics {
    ($( $(#[$m:meta])* $name:ident : $payload:ty = $spec:expr; )*) => {
        $(
            $(#[$m])*
            #[derive(Debug, Clone, Copy)]
            pub struct $name;
            impl Topic for $name {
                type Payload = $payload;
                const SPEC: TopicSpec = $spec;
            }
        )*
        /// Specs of every service, for tools and for clean-up.
        pub const ALL_TOPICS: &[TopicSpec] = &[$(<$name as Topic>::SPEC),*];
    };
}

topics! {
    /// Raw IMU increments from the driver.
    RawImuTopic: RawImu = data_spec("imu/raw");
    /// Compensated IMU increments from calibration.
    CorrectedImuTopic: CorrectedImu = data_spec("imu/corrected");
    /// Alignment state reports.
    AlignmentTopic: AlignmentState = data_spec("alignment/state");
    /// Attitude samples.
    AttitudeTopic: AttitudeSample = data_spec("attitude/state");
    /// Navigation solutions (also the attitude stage's frame-rate feedback).
    NavigationTopic: NavSolution = data_spec("navigation/solution");
    /// Height aiding; several measurements may fall on one IMU sample.
    HeightAidingTopic: HeightAiding = TopicSpec {
        order: Order::StreamSeq,
        ..data_spec("aiding/height")
    };
    /// GNSS fixes, interleaved in time with the IMU samples; several may fall on one sample.
    GnssTopic: GnssFix = TopicSpec {
        order: Order::StreamSeq,
        ..data_spec("aiding/gnss")
    };
    /// The aiding filter's corrections and promises (`valid_through`) to attitude and
    /// navigation.
    AidingCorrectionTopic: AidingCorrection = TopicSpec {
        order: Order::StreamSeq,
        ..data_spec("aiding/correction")
    };
    /// Truth of simulated samples.
    TruthTopic: TruthSample = data_spec("truth/state");
    /// Mode commands; the history of one gives a (re)started stage the mode in force.
    ModeCommandTopic: ModeCommand = control_spec("supervisor/mode", 1, 64);
    /// Heartbeats of all stages.
    HeartbeatTopic: Heartbeat = TopicSpec {
        max_publishers: 16,
        max_subscribers: 12,
        max_nodes: 24,
        default_delivery: Delivery::DropAndCount,
        ..control_spec("health/heartbeat", 16, 256)
    };
    /// Health status from the health stage.
    HealthTopic: HealthStatus = TopicSpec {
        default_delivery: Delivery::DropAndCount,
        ..control_spec("health/status", 1, 64)
    };
    /// Checkpoints of the stages' state, kept by the supervisor.
    CheckpointTopic: Checkpoint = TopicSpec {
        max_publishers: 16,
        max_subscribers: 4,
        max_nodes: 24,
        ..control_spec("supervisor/checkpoint", 0, 32)
    };
}

/// The index of a service in [`ALL_TOPICS`] plus one (0 is "none"), as in
/// [`crate::Heartbeat::blocked_topic`].
pub fn topic_number(service_name: &str) -> u32 {
    ALL_TOPICS
        .iter()
        .position(|s| s.service_name() == service_name)
        .map_or(0, |i| i as u32 + 1)
}

/// The service of a [`topic_number`].
pub fn topic_of_number(n: u32) -> Option<&'static TopicSpec> {
    (n as usize).checked_sub(1).and_then(|i| ALL_TOPICS.get(i))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_versioned() {
        let names: Vec<String> = ALL_TOPICS.iter().map(|s| s.service_name()).collect();
        for (i, a) in names.iter().enumerate() {
            assert!(a.starts_with("ins/v1/"), "{a}");
            assert!(!names[i + 1..].contains(a), "duplicate service name {a}");
        }
    }

    #[test]
    fn history_fits_the_largest_subscriber_buffer() {
        for s in ALL_TOPICS {
            assert!(s.history <= s.max_subscriber_buffer, "{}", s.topic);
            assert!(
                s.subscriber_buffer <= s.max_subscriber_buffer,
                "{}",
                s.topic
            );
        }
    }

    #[test]
    fn topic_numbers_round_trip() {
        for s in ALL_TOPICS {
            let n = topic_number(&s.service_name());
            assert_eq!(topic_of_number(n), Some(s));
        }
        assert_eq!(topic_number("nothing"), 0);
        assert_eq!(topic_of_number(0), None);
    }
}
