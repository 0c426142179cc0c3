//! Reactions to the health stage's status: what the supervisor does about a fault.
//!
//! - The IMU stream stopped while the navigation had not ended: the run goes to mode Fault and
//!   ends with a message (the outputs are kept).
//! - A stage's heartbeat is stale (and it has not finished): it is killed, so that its restart
//!   policy applies.

use ins_messages::{
    HEALTH_FAULT, HealthStatus, PROBLEM_IMU_STOPPED, PROBLEM_STAGE_STALE, StageId, StageState,
};

/// What the supervisor is asked to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Reaction {
    /// End the run in mode Fault from sample `from_seq` on.
    Fault {
        /// Why, for the message and the summary.
        reason: String,
        /// First sample in mode Fault.
        from_seq: u64,
    },
    /// Kill this stage if it still runs as process `pid`: it is stale.
    Kill(StageId, u32),
}

/// Follows the health status and keeps the last one.
#[derive(Debug, Clone, Default)]
pub struct HealthReactions {
    last: Option<HealthStatus>,
}

impl HealthReactions {
    /// The reactions to one status. `navigation_done`: the navigation has ended, so a stopped
    /// IMU stream is the end of the data; `faulted`: the run is already in a fault.
    pub fn on_status(
        &mut self,
        hs: &HealthStatus,
        navigation_done: bool,
        faulted: bool,
    ) -> Vec<Reaction> {
        self.last = Some(*hs);
        if hs.header.is_end_of_stream() {
            // The final status: its counters cover the whole run.
            return Vec::new();
        }
        let mut out = Vec::new();
        if hs.level == HEALTH_FAULT
            && hs.problems & PROBLEM_IMU_STOPPED != 0
            && !navigation_done
            && !faulted
        {
            out.push(Reaction::Fault {
                reason: "health: the IMU stream stopped".into(),
                from_seq: hs.header.imu_seq + 1,
            });
        }
        if hs.problems & PROBLEM_STAGE_STALE != 0 {
            for (i, sh) in hs.stages.iter().enumerate() {
                if sh.stale != 0
                    && sh.state != StageState::Finished as u32
                    && let Some(id) = StageId::from_wire(i as u16)
                {
                    out.push(Reaction::Kill(id, sh.pid));
                }
            }
        }
        out
    }

    /// The last status received.
    pub fn last(&self) -> Option<&HealthStatus> {
        self.last.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ins_messages::{HEADER_END_OF_STREAM, HEALTH_DEGRADED};

    #[test]
    fn a_stopped_imu_faults_the_run_once_and_stale_stages_are_killed() {
        let mut r = HealthReactions::default();
        let mut hs = HealthStatus {
            level: HEALTH_FAULT,
            problems: PROBLEM_IMU_STOPPED | PROBLEM_STAGE_STALE,
            ..HealthStatus::default()
        };
        hs.header.imu_seq = 41;
        hs.stages[StageId::Attitude as usize].stale = 1;
        hs.stages[StageId::Alignment as usize].stale = 1;
        hs.stages[StageId::Alignment as usize].state = StageState::Finished as u32;
        let got = r.on_status(&hs, false, false);
        assert_eq!(
            got,
            vec![
                Reaction::Fault {
                    reason: "health: the IMU stream stopped".into(),
                    from_seq: 42
                },
                Reaction::Kill(StageId::Attitude, 0)
            ]
        );
        // Already faulted, or the navigation ended: no second fault.
        assert_eq!(r.on_status(&hs, false, true).len(), 1);
        assert_eq!(r.on_status(&hs, true, false).len(), 1);
        // The final status is only kept.
        hs.header.flags = HEADER_END_OF_STREAM;
        assert!(r.on_status(&hs, false, false).is_empty());
        assert_eq!(r.last().map(|h| h.header.imu_seq), Some(41));
        let ok = HealthStatus {
            level: HEALTH_DEGRADED,
            ..HealthStatus::default()
        };
        assert!(r.on_status(&ok, false, false).is_empty());
    }
}
