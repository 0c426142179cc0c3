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
    AlignmentState, AttitudeSample, CorrectedImu, HealthStatus, Heartbeat, HeightAiding,
    ModeCommand, NavSolution, RawImu, TruthSample,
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

/// Static description of one service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicSpec {
    /// Topic path below `ins/v<version>/`.
    pub topic: &'static str,
    /// Samples a late-joining subscriber receives from the publisher's history.
    pub history: usize,
    /// Buffer of each subscriber, in samples.
    pub subscriber_buffer: usize,
    /// Publishers allowed at once (a restarted stage may overlap its dead predecessor).
    pub max_publishers: usize,
    /// Subscribers allowed at once.
    pub max_subscribers: usize,
    /// Nodes allowed to open the service at once.
    pub max_nodes: usize,
    /// Delivery a publisher uses unless configured otherwise.
    pub default_delivery: Delivery,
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
pub trait Topic {
    /// The sample type carried.
    type Payload: ZeroCopySend + Layout + Stamped + Copy + Debug + Default + 'static;
    /// Name and limits.
    const SPEC: TopicSpec;
}

const fn data_spec(topic: &'static str, history: usize) -> TopicSpec {
    TopicSpec {
        topic,
        history,
        subscriber_buffer: 1024,
        max_publishers: 2,
        max_subscribers: 12,
        max_nodes: 24,
        default_delivery: Delivery::Lossless,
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
    RawImuTopic: RawImu = data_spec("imu/raw", 0);
    /// Compensated IMU increments from calibration.
    CorrectedImuTopic: CorrectedImu = data_spec("imu/corrected", 0);
    /// Alignment state reports.
    AlignmentTopic: AlignmentState = data_spec("alignment/state", 1);
    /// Attitude samples.
    AttitudeTopic: AttitudeSample = data_spec("attitude/state", 1);
    /// Navigation solutions; the history of one lets a restarted stage resume from its last
    /// published state.
    NavigationTopic: NavSolution = data_spec("navigation/solution", 1);
    /// Height aiding.
    HeightAidingTopic: HeightAiding = data_spec("aiding/height", 0);
    /// Truth of simulated samples.
    TruthTopic: TruthSample = data_spec("truth/state", 0);
    /// Mode commands; the history of one gives a (re)started stage the mode in force.
    ModeCommandTopic: ModeCommand = TopicSpec {
        subscriber_buffer: 16,
        ..data_spec("supervisor/mode", 1)
    };
    /// Heartbeats of all stages.
    HeartbeatTopic: Heartbeat = TopicSpec {
        topic: "health/heartbeat",
        history: 16,
        subscriber_buffer: 256,
        max_publishers: 16,
        max_subscribers: 12,
        max_nodes: 24,
        default_delivery: Delivery::DropAndCount,
    };
    /// Health status from the health stage.
    HealthTopic: HealthStatus = TopicSpec {
        subscriber_buffer: 64,
        default_delivery: Delivery::DropAndCount,
        ..data_spec("health/status", 1)
    };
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
    fn history_fits_the_subscriber_buffer() {
        for s in ALL_TOPICS {
            assert!(s.history <= s.subscriber_buffer, "{}", s.topic);
        }
    }
}
