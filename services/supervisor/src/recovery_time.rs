//! How long the navigation output paused for each death of a stage: from the moment the
//! supervisor saw the stage end to the first navigation solution beyond the last one before
//! it (the first sample the restarted pipeline adds), for deaths while navigating. Reported in
//! the log and in the summary (`stages.NAME.recovery_ms`).

use std::collections::BTreeMap;
use std::time::Instant;

/// Deaths waiting for new output, and the recovery times measured, by stage.
#[derive(Debug, Default)]
pub struct RecoveryTimer {
    /// Stage → (when its end was seen, the last navigated sample then).
    pending: BTreeMap<String, (Instant, u64)>,
    done: BTreeMap<String, Vec<f64>>,
}

impl RecoveryTimer {
    /// A stage ended and will be restarted; `last_seq` is the last solution written.
    pub fn died(&mut self, stage: &str, at: Instant, last_seq: u64) {
        // A second death before the first recovered counts from the first.
        self.pending
            .entry(stage.to_string())
            .or_insert((at, last_seq));
    }

    /// A navigation solution of sample `seq` arrived at `at`: the stages it is new for have
    /// recovered; returns them with their recovery time [ms].
    pub fn solution(&mut self, seq: u64, at: Instant) -> Vec<(String, f64)> {
        let mut recovered = Vec::new();
        self.pending.retain(|stage, (died, last)| {
            if seq <= *last {
                return true;
            }
            let ms = at.saturating_duration_since(*died).as_secs_f64() * 1e3;
            recovered.push((stage.clone(), ms));
            false
        });
        for (stage, ms) in &recovered {
            self.done.entry(stage.clone()).or_default().push(*ms);
        }
        recovered
    }

    /// The recovery times measured for a stage [ms], in order.
    pub fn of(&self, stage: &str) -> &[f64] {
        self.done.get(stage).map_or(&[], |v| v.as_slice())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_recovery_ends_with_the_first_new_sample_only() {
        let t0 = Instant::now();
        let mut r = RecoveryTimer::default();
        r.died("navigation", t0, 100);
        // Republished solutions up to the last one before the death do not end it.
        assert!(r.solution(99, t0 + Duration::from_millis(5)).is_empty());
        assert!(r.solution(100, t0 + Duration::from_millis(6)).is_empty());
        let got = r.solution(101, t0 + Duration::from_millis(40));
        assert_eq!(got.len(), 1);
        assert!((got[0].1 - 40.0).abs() < 1e-9);
        assert_eq!(r.of("navigation").len(), 1);
        assert!(r.solution(102, t0 + Duration::from_millis(45)).is_empty());
    }
}
