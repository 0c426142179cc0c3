//! The heartbeat watch: the last heartbeat of every stage instance, and which running stage
//! has stopped sending them.
//!
//! The supervisor checks liveness itself as well as through `ins-health`, since the health
//! stage may be the one that hangs.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use ins_messages::{Heartbeat, StageState};

/// A heartbeat and when it arrived.
#[derive(Debug, Clone, Copy)]
pub struct LastBeat {
    /// The heartbeat.
    pub hb: Heartbeat,
    /// When it arrived.
    pub at: Instant,
}

/// The last heartbeat of each instance.
#[derive(Debug, Clone)]
pub struct HeartbeatWatch {
    beats: BTreeMap<String, LastBeat>,
    stale_after: Duration,
}

impl HeartbeatWatch {
    /// A watch that calls a heartbeat older than `stale_after` stale.
    pub fn new(stale_after: Duration) -> Self {
        HeartbeatWatch {
            beats: BTreeMap::new(),
            stale_after,
        }
    }

    /// Records a heartbeat that arrived at `at`.
    pub fn on_beat(&mut self, hb: Heartbeat, at: Instant) {
        self.beats
            .insert(hb.instance_name().to_string(), LastBeat { hb, at });
    }

    /// The last heartbeat of `instance`.
    pub fn last(&self, instance: &str) -> Option<&Heartbeat> {
        self.beats.get(instance).map(|b| &b.hb)
    }

    /// The instance whose heartbeat lists the subscriber port `port` (low 64 bits of its id).
    pub fn owner_of_port(&self, port: u64) -> Option<&str> {
        if port == 0 {
            return None;
        }
        self.beats
            .iter()
            .find(|(_, b)| b.hb.input_ports.contains(&port))
            .map(|(n, _)| n.as_str())
    }

    /// How long the stage `instance`, running as process `pid`, has been silent, if it is past
    /// its start-up (Ready or Running) and silent for longer than the limit at `now`. A
    /// heartbeat of another pid (a predecessor) does not count.
    pub fn silent_for(&self, instance: &str, pid: u32, now: Instant) -> Option<Duration> {
        let b = self.beats.get(instance)?;
        // A process that beat once is judged by its beats, also while it starts (a successor
        // stopped in its restore would otherwise be waited for without end).
        let started = matches!(
            StageState::from_wire(b.hb.state),
            Some(StageState::Starting | StageState::Ready | StageState::Running)
        );
        let silent = now.saturating_duration_since(b.at);
        (b.hb.pid == pid && started && silent > self.stale_after).then_some(silent)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn beat(name: &str, pid: u32, state: StageState) -> Heartbeat {
        let mut hb = Heartbeat {
            pid,
            state: state as u32,
            ..Heartbeat::default()
        };
        hb.set_instance(name);
        hb
    }

    #[test]
    fn only_a_live_stage_of_the_same_pid_goes_stale() {
        let t0 = Instant::now();
        let mut w = HeartbeatWatch::new(Duration::from_millis(100));
        w.on_beat(beat("calibration", 7, StageState::Running), t0);
        w.on_beat(beat("alignment", 8, StageState::Starting), t0);
        w.on_beat(beat("attitude", 9, StageState::Finished), t0);
        let later = t0 + Duration::from_millis(150);
        assert_eq!(
            w.silent_for("calibration", 7, later),
            Some(Duration::from_millis(150))
        );
        assert_eq!(
            w.silent_for("calibration", 7, t0 + Duration::from_millis(50)),
            None
        );
        // A restarted instance (another pid) is not judged by its predecessor's beat.
        assert_eq!(w.silent_for("calibration", 70, later), None);
        // Starting counts: its heartbeat thread beats from the stage's first moments.
        assert_eq!(
            w.silent_for("alignment", 8, later),
            Some(Duration::from_millis(150))
        );
        // A finished stage lingers and is not judged.
        assert_eq!(w.silent_for("attitude", 9, later), None);
        assert_eq!(w.silent_for("navigation", 10, later), None);
        assert_eq!(w.last("calibration").map(|h| h.pid), Some(7));
    }
}
