//! Reactions to the health stage's status: what the supervisor does about a fault.
//!
//! - The IMU stream stopped while the navigation had not ended: said once, and waited for. A
//!   replay's or simulation's stream stops only when the pipeline holds it back (a stage being
//!   restarted, a stopped consumer), which the stale watch and the lossless give-up end (seen in
//!   soaks: a consumer stopped for longer than the IMU timeout, killed and restarted, faulted
//!   the run although it recovered exactly). A live sensor's health stage (`--live-source`)
//!   reports a stopped stream as degraded, and the run waits for the device.
//! - A stage's heartbeat is stale (and it has not finished): it is killed, so that its restart
//!   policy applies.

use ins_messages::{
    HEALTH_FAULT, HealthStatus, PROBLEM_IMU_STOPPED, PROBLEM_STAGE_STALE, StageId, StageState,
};

/// What the supervisor is asked to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Reaction {
    /// Kill this stage if it still runs as process `pid`: it is stale.
    Kill(StageId, u32),
    /// Say this (a warning): nothing to do.
    Warn(String),
}

/// Follows the health status and keeps the last one.
#[derive(Debug, Clone, Default)]
pub struct HealthReactions {
    last: Option<HealthStatus>,
    /// The stopped stream was reported (until it flows again).
    reported_stop: bool,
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
            && !self.reported_stop
        {
            // A replay's or simulation's stream stops only when the pipeline holds it back: a
            // stage being restarted, a stopped or slow consumer. The stale watch and the
            // lossless give-up end those; the run waits for them (said once).
            self.reported_stop = true;
            out.push(Reaction::Warn(format!(
                "the IMU stream stopped after sample {} (a stage recovering or holding it \
                 back): waiting",
                hs.header.imu_seq
            )));
        }
        if hs.problems & PROBLEM_IMU_STOPPED == 0 {
            self.reported_stop = false;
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
    fn a_stopped_imu_is_said_once_and_stale_stages_are_killed() {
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
                Reaction::Warn(
                    "the IMU stream stopped after sample 41 (a stage recovering or holding it \
                     back): waiting"
                        .into()
                ),
                Reaction::Kill(StageId::Attitude, 0)
            ]
        );
        // Said once: the kill only.
        assert_eq!(r.on_status(&hs, false, false).len(), 1);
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
