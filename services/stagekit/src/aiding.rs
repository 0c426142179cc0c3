//! What the attitude and navigation stages share of an aided run (`ins-aiding`): the queue of
//! the aiding stage's corrections, the rule that sample k is processed only once no other
//! correction can apply at or before it, and the conversion of the wire corrections.
//!
//! Timing contract (README "Aided navigation"): a correction carried by an
//! [`AidingCorrection`] with `header.imu_seq = a` is removed from the solution of sample a
//! right after that sample's mechanization step and before the sample is published (the
//! navigation part by `ins-navigation`, the attitude part by `ins-attitude`), and its sensor
//! part is compensated from the increments of sample a + 1 on. The aiding stage computes a
//! correction at sample k for a = k + D (D its `--lag`), so nothing can apply before the
//! start s + D, and once it has processed sample k it promises `valid_through = k + D`.

use std::collections::VecDeque;

use ins_messages::{AidingCorrection, CORRECTION_APPLY};
use serde::{Deserialize, Serialize};

/// The corrections received and not yet applied, and how far they are known.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CorrectionQueue {
    /// The aiding stage's lag D [samples].
    lag: u64,
    pending: VecDeque<WireCorrection>,
    valid_through: Option<u64>,
    ended: bool,
    /// The status (σ, flags) of the newest item at or before the last sample handled.
    status: AidingStatus,
}

/// A correction as received, plain data (for the checkpoint).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct WireCorrection {
    /// The sample after whose step it applies.
    pub apply_at: u64,
    /// Whether it carries a correction (else only the status).
    pub apply: bool,
    /// δr, δv, φ, b_g, b_a, s_g, s_a as in the wire type.
    pub values: [[f64; 3]; 7],
    /// The status it carries.
    pub status: AidingStatus,
}

/// The aiding status a solution carries (from the newest correction item).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct AidingStatus {
    /// `AIDING_*` bits.
    pub flags: u32,
    /// Position 1σ East, North, Up [m].
    pub sigma_enu: [f64; 3],
    /// Heading 1σ [rad].
    pub sigma_heading: f64,
    /// Time since the last GNSS measurement used [s].
    pub coasting_s: f64,
}

impl CorrectionQueue {
    /// An empty queue for an aiding stage of lag `lag` D.
    pub fn new(lag: u64) -> Self {
        CorrectionQueue {
            lag,
            ..CorrectionQueue::default()
        }
    }

    /// The status before the first correction (the start's σ's).
    pub fn set_initial(&mut self, status: AidingStatus) {
        self.status = status;
    }

    /// Takes an item of `ins/v1/aiding/correction`; the end of the stream releases every sample.
    pub fn push(&mut self, c: &AidingCorrection) {
        if c.header.is_end_of_stream() {
            self.ended = true;
            return;
        }
        self.valid_through = Some(
            self.valid_through
                .map_or(c.valid_through, |v| v.max(c.valid_through)),
        );
        self.pending.push_back(WireCorrection {
            apply_at: c.header.imu_seq,
            apply: c.flags & CORRECTION_APPLY != 0,
            values: [
                c.dr_enu,
                c.dv_enu,
                c.phi,
                c.gyro_bias,
                c.accel_bias,
                c.gyro_scale,
                c.accel_scale,
            ],
            status: AidingStatus {
                flags: c.status,
                sigma_enu: c.sigma_enu,
                sigma_heading: c.sigma_heading,
                coasting_s: c.coasting_s,
            },
        });
    }

    /// Whether sample `k` of a run navigated from `start` may be processed: no correction but
    /// those received can apply at or before it.
    pub fn ready_for(&self, k: u64, start: u64) -> bool {
        self.ended || k < start + self.lag || self.valid_through.is_some_and(|v| v >= k)
    }

    /// The corrections due at or before sample `k` (a gap may have skipped their sample), in
    /// order; the status of the newest item at or before `k` is kept.
    pub fn take_due(&mut self, k: u64) -> Vec<WireCorrection> {
        let mut due = Vec::new();
        while self.pending.front().is_some_and(|c| c.apply_at <= k) {
            let c = self.pending.pop_front().expect("front");
            self.status = c.status;
            if c.apply {
                due.push(c);
            }
        }
        due
    }

    /// The status for the solution of the last sample handled.
    pub fn status(&self) -> AidingStatus {
        self.status
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ins_messages::{HEADER_END_OF_STREAM, Header};

    fn item(apply_at: u64, valid_through: u64, apply: bool) -> AidingCorrection {
        AidingCorrection {
            header: Header {
                imu_seq: apply_at,
                ..Header::default()
            },
            valid_through,
            flags: if apply { CORRECTION_APPLY } else { 0 },
            dr_enu: [1.0, 2.0, 3.0],
            ..AidingCorrection::default()
        }
    }

    #[test]
    fn samples_wait_for_the_promise_and_corrections_come_due_in_order() {
        let mut q = CorrectionQueue::new(64);
        // Before any item: the first D samples from the start are free.
        assert!(q.ready_for(100 + 63, 100));
        assert!(!q.ready_for(100 + 64, 100));
        q.push(&item(170, 170, true));
        q.push(&item(180, 200, false));
        assert!(q.ready_for(200, 100));
        assert!(!q.ready_for(201, 100));
        assert!(q.take_due(169).is_empty());
        let due = q.take_due(175);
        assert_eq!(due.len(), 1);
        assert_eq!(due[0].values[0], [1.0, 2.0, 3.0]);
        // The status-only item comes due without a correction.
        assert!(q.take_due(180).is_empty());
        q.push(&AidingCorrection {
            header: Header {
                flags: HEADER_END_OF_STREAM,
                ..Header::default()
            },
            ..AidingCorrection::default()
        });
        assert!(q.ready_for(10_000, 100));
    }
}
