//! The mode sequence coarse leveling → fine leveling → gyrocompassing → navigate, decided from
//! the alignment's checkpoint reports on sample time only.

use ins_messages::{
    ALIGN_CONVERGED, ALIGN_DEGRADED, ALIGN_MOTION_DETECTED, ALIGN_REFUSED, AlignmentState, Mode,
};

use crate::launch::{HeadingPlan, ModePlan, PhaseLimits};

/// A mode change, for the log and the summary.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// First IMU sample in the new mode.
    pub imu_seq: u64,
    /// Its sample time [s].
    pub t_s: f64,
    /// Mode left.
    pub from: Mode,
    /// Mode entered.
    pub to: Mode,
    /// Why.
    pub reason: String,
}

/// The sequencer's answer to one checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// Mode to command from the next sample on.
    pub mode: Mode,
    /// Set when the mode changes.
    pub transition: Option<Transition>,
}

/// A sequencer's state as the supervisor's state file keeps it (modes as their wire values).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SequencerState {
    mode: u32,
    motion_restarts: u32,
    timeouts: Vec<u32>,
    transitions: Vec<(u64, f64, u32, u32, String)>,
}

/// Decides the transitions.
#[derive(Debug, Clone)]
pub struct Sequencer {
    plan: ModePlan,
    mode: Mode,
    /// Alignment restarts after motion.
    pub motion_restarts: u32,
    /// Phases that ended on their timeout rather than converged.
    pub timeouts: Vec<Mode>,
    /// Every transition so far.
    pub transitions: Vec<Transition>,
}

impl Sequencer {
    /// Starts in coarse leveling.
    pub fn new(plan: ModePlan) -> Self {
        Sequencer {
            plan,
            mode: Mode::CoarseLeveling,
            motion_restarts: 0,
            timeouts: Vec::new(),
            transitions: Vec::new(),
        }
    }

    /// The mode in force.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The sequencer's state, for the supervisor's state file.
    pub fn state(&self) -> SequencerState {
        SequencerState {
            mode: self.mode as u32,
            motion_restarts: self.motion_restarts,
            timeouts: self.timeouts.iter().map(|m| *m as u32).collect(),
            transitions: self
                .transitions
                .iter()
                .map(|t| {
                    (
                        t.imu_seq,
                        t.t_s,
                        t.from as u32,
                        t.to as u32,
                        t.reason.clone(),
                    )
                })
                .collect(),
        }
    }

    /// Resumes a saved state under `plan`.
    pub fn resume(plan: ModePlan, s: &SequencerState) -> Self {
        let mode = |v: u32| Mode::from_wire(v).unwrap_or(Mode::Idle);
        Sequencer {
            plan,
            mode: mode(s.mode),
            motion_restarts: s.motion_restarts,
            timeouts: s.timeouts.iter().map(|v| mode(*v)).collect(),
            transitions: s
                .transitions
                .iter()
                .map(|(imu_seq, t_s, from, to, reason)| Transition {
                    imu_seq: *imu_seq,
                    t_s: *t_s,
                    from: mode(*from),
                    to: mode(*to),
                    reason: reason.clone(),
                })
                .collect(),
        }
    }

    fn limits(&self, mode: Mode) -> Option<PhaseLimits> {
        match mode {
            Mode::CoarseLeveling => Some(self.plan.coarse),
            Mode::FineLeveling => Some(self.plan.fine),
            Mode::Gyrocompassing => Some(self.plan.gyrocompass),
            Mode::GnssHeading => Some(self.plan.gnss_heading),
            _ => None,
        }
    }

    /// Decides on a checkpoint report.
    pub fn on_checkpoint(&mut self, r: &AlignmentState) -> Decision {
        let next_seq = r.header.imu_seq + 1;
        let t_s = r.header.sensor_time_ns as f64 * 1e-9;
        let (to, reason) = match self.decide(r) {
            Some(x) => x,
            None => {
                return Decision {
                    mode: self.mode,
                    transition: None,
                };
            }
        };
        let tr = Transition {
            imu_seq: next_seq,
            t_s,
            from: self.mode,
            to,
            reason,
        };
        self.mode = to;
        self.transitions.push(tr.clone());
        Decision {
            mode: to,
            transition: Some(tr),
        }
    }

    fn decide(&mut self, r: &AlignmentState) -> Option<(Mode, String)> {
        if !matches!(
            self.mode,
            Mode::CoarseLeveling | Mode::FineLeveling | Mode::Gyrocompassing | Mode::GnssHeading
        ) {
            return None;
        }
        if r.flags & ALIGN_MOTION_DETECTED != 0 {
            return Some(if self.plan.restart_on_motion {
                self.motion_restarts += 1;
                (
                    Mode::CoarseLeveling,
                    format!("motion detected (reason {}): alignment restarted", r.reason),
                )
            } else {
                (
                    Mode::Fault,
                    format!("motion detected (reason {})", r.reason),
                )
            });
        }
        if r.flags & ALIGN_REFUSED != 0 {
            return Some((
                Mode::Fault,
                format!(
                    "alignment refused (reason {}): gyrocompassing is impossible here",
                    r.reason
                ),
            ));
        }
        let limits = self.limits(self.mode)?;
        let t = r.time_in_phase;
        let converged = r.flags & ALIGN_CONVERGED != 0;
        if t + 1e-9 < limits.min_s {
            return None;
        }
        let timed_out = t + 1e-9 >= limits.max_s;
        if !converged && !timed_out {
            return None;
        }
        let next = match (self.mode, self.plan.heading) {
            (Mode::CoarseLeveling, HeadingPlan::Gyrocompass) => Mode::FineLeveling,
            (Mode::CoarseLeveling, HeadingPlan::Gnss { .. }) => Mode::GnssHeading,
            (Mode::FineLeveling, _) => Mode::Gyrocompassing,
            _ => Mode::Navigate,
        };
        if self.mode == Mode::GnssHeading && !converged {
            // No heading, nothing to navigate with.
            self.timeouts.push(self.mode);
            return Some((
                Mode::Fault,
                format!(
                    "no GNSS fix faster than the heading threshold within {t:.1} s: the \
                     heading is unknown"
                ),
            ));
        }
        if converged {
            let degraded = if r.flags & ALIGN_DEGRADED != 0 {
                " (degraded)"
            } else {
                ""
            };
            return Some((next, format!("converged after {t:.1} s{degraded}")));
        }
        self.timeouts.push(self.mode);
        if self.plan.fault_on_timeout {
            Some((
                Mode::Fault,
                format!("{} did not converge within {t:.1} s", self.mode.name()),
            ))
        } else {
            Some((
                next,
                format!(
                    "timeout after {t:.1} s without convergence ({} continues as planned)",
                    self.mode.name()
                ),
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ins_messages::Header;

    fn plan() -> ModePlan {
        ModePlan {
            checkpoint_s: 1.0,
            coarse: PhaseLimits {
                min_s: 10.0,
                max_s: 30.0,
            },
            fine: PhaseLimits {
                min_s: 60.0,
                max_s: 120.0,
            },
            gyrocompass: PhaseLimits {
                min_s: 100.0,
                max_s: 200.0,
            },
            restart_on_motion: true,
            fault_on_timeout: false,
            imu_stopped_ms: 1000,
            heading: HeadingPlan::Gyrocompass,
            gnss_heading: PhaseLimits {
                min_s: 0.0,
                max_s: 100.0,
            },
        }
    }

    fn report(seq: u64, t_in_phase: f64, flags: u32) -> AlignmentState {
        AlignmentState {
            header: Header {
                imu_seq: seq,
                sensor_time_ns: seq as i64 * 10_000_000,
                ..Header::default()
            },
            time_in_phase: t_in_phase,
            flags,
            ..AlignmentState::default()
        }
    }

    #[test]
    fn waits_for_min_time_then_switches_on_convergence() {
        let mut s = Sequencer::new(plan());
        assert_eq!(
            s.on_checkpoint(&report(500, 5.0, ALIGN_CONVERGED)).mode,
            Mode::CoarseLeveling
        );
        let d = s.on_checkpoint(&report(1000, 10.0, ALIGN_CONVERGED));
        assert_eq!(d.mode, Mode::FineLeveling);
        assert_eq!(d.transition.unwrap().imu_seq, 1001);
        assert_eq!(
            s.on_checkpoint(&report(2000, 10.0, 0)).mode,
            Mode::FineLeveling
        );
    }

    #[test]
    fn timeout_continues_or_faults() {
        let mut s = Sequencer::new(plan());
        assert_eq!(
            s.on_checkpoint(&report(3000, 30.0, 0)).mode,
            Mode::FineLeveling
        );
        assert_eq!(s.timeouts, vec![Mode::CoarseLeveling]);
        let mut p = plan();
        p.fault_on_timeout = true;
        let mut s = Sequencer::new(p);
        assert_eq!(s.on_checkpoint(&report(3000, 30.0, 0)).mode, Mode::Fault);
    }

    #[test]
    fn full_sequence_reaches_navigate() {
        let mut s = Sequencer::new(plan());
        s.on_checkpoint(&report(1000, 10.0, ALIGN_CONVERGED));
        s.on_checkpoint(&report(7000, 60.0, ALIGN_CONVERGED));
        let d = s.on_checkpoint(&report(17000, 100.0, ALIGN_CONVERGED));
        assert_eq!(d.mode, Mode::Navigate);
        assert_eq!(s.transitions.len(), 3);
        // Nothing more happens once navigating.
        assert_eq!(
            s.on_checkpoint(&report(18000, 1.0, ALIGN_MOTION_DETECTED))
                .mode,
            Mode::Navigate
        );
    }

    #[test]
    fn motion_restarts_the_alignment_and_refusal_faults() {
        let mut s = Sequencer::new(plan());
        s.on_checkpoint(&report(1000, 10.0, ALIGN_CONVERGED));
        let d = s.on_checkpoint(&report(1500, 5.0, ALIGN_MOTION_DETECTED));
        assert_eq!(d.mode, Mode::CoarseLeveling);
        assert_eq!(s.motion_restarts, 1);
        let d = s.on_checkpoint(&report(1600, 1.0, ALIGN_REFUSED));
        assert_eq!(d.mode, Mode::Fault);
    }
}
