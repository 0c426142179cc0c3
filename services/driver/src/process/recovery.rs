//! The driver's part of recovery (README "Recovery"): the cuts it marks, and its checkpoint.
//!
//! The driver decides where the checkpoints of the whole pipeline fall: the first sample of
//! every `--checkpoint-s` interval of sample time, counted from the first sample, gets the
//! header flag [`HEADER_CUT`] (the alignment's protocol checkpoints follow the same rule, so
//! they coincide). After publishing such a sample the driver publishes its own checkpoint:
//! where it is in the stream. A restarted driver reopens the source and reads up to that
//! point again without publishing (a file is read at millions of samples per second, and a
//! simulation is deterministic), so it resumes at exactly the next sample.
//!
//! [`HEADER_CUT`]: ins_messages::HEADER_CUT

use serde::{Deserialize, Serialize};

/// Version of [`DriverState`]'s layout.
pub(super) const STATE_FORMAT: u32 = 1;

/// Marks the cut samples: the first sample with `t − t₀ ≥ k·interval` is cut k (k = 1, 2, …;
/// after a gap the next k is the first multiple beyond that sample). Integer nanoseconds, so
/// the spacing never drifts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Cutter {
    interval_ns: i64,
    origin_ns: Option<i64>,
    next_k: i64,
}

impl Cutter {
    /// Cuts every `interval_s` seconds of sample time.
    pub fn new(interval_s: f64) -> Self {
        Cutter {
            interval_ns: ((interval_s * 1e9).round() as i64).max(1),
            origin_ns: None,
            next_k: 1,
        }
    }

    /// Whether the sample ending at `t_ns` (the next in the stream) is a cut.
    pub fn is_cut(&mut self, t_ns: i64) -> bool {
        let origin = *self.origin_ns.get_or_insert(t_ns);
        let since = t_ns - origin;
        if since >= self.next_k * self.interval_ns {
            self.next_k = since / self.interval_ns + 1;
            true
        } else {
            false
        }
    }
}

/// Where the driver stands after a cut sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(super) struct DriverState {
    /// The next IMU sample to publish (the samples read so far).
    pub next_seq: u64,
    /// Time of the last one [ns].
    pub last_t_ns: i64,
    pub cutter: Cutter,
    pub truth_count: u64,
    pub aiding_count: u64,
    pub truth_open: bool,
    pub aiding_open: bool,
    /// The GNSS feed's counts and whether its stream is open.
    pub gnss: super::gnss::GnssCounts,
    pub gnss_open: bool,
    /// The pacing's anchor (sample time, CLOCK_MONOTONIC), so a successor keeps the schedule.
    pub pace_anchor: Option<(i64, u64)>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuts_fall_on_the_interval_from_the_first_sample_and_skip_after_gaps() {
        let mut c = Cutter::new(1.0);
        // 100 Hz: samples end at 0.01, 0.02, … s; the sample at 1.01 s is the first cut.
        let cuts: Vec<i64> = (1..=305)
            .map(|k| k * 10_000_000)
            .filter(|&t| c.is_cut(t))
            .collect();
        assert_eq!(cuts, vec![1_010_000_000, 2_010_000_000, 3_010_000_000]);
        // A gap over two intervals: one cut, then the grid goes on from the origin.
        assert!(c.is_cut(6_500_000_000));
        assert!(!c.is_cut(6_990_000_000));
        assert!(c.is_cut(7_010_000_000));
    }
}
