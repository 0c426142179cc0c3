//! The simulator's truth as the supervisor needs it for the summary: the truth at the start of
//! the navigation (to score the alignment) and the last one (to score the navigation).

use std::collections::VecDeque;

use ins_messages::TruthSample;

/// Truth samples kept to find the one at the navigation's start.
const KEEP: usize = 65_536;

/// Keeps the recent truth samples.
#[derive(Debug, Clone, Default)]
pub struct TruthKeeper {
    recent: VecDeque<TruthSample>,
    at_start: Option<TruthSample>,
    last: Option<TruthSample>,
}

impl TruthKeeper {
    /// Takes one truth sample (end-of-stream samples are ignored).
    pub fn on_truth(&mut self, t: TruthSample) {
        if t.header.is_end_of_stream() {
            return;
        }
        self.last = Some(t);
        self.recent.push_back(t);
        if self.recent.len() > KEEP {
            self.recent.pop_front();
        }
    }

    /// Once the navigation starts at sample `nav_start`, finds the truth of the last aligned
    /// sample (the navigation's initial state) among the kept ones.
    pub fn locate_start(&mut self, nav_start: u64) {
        if self.at_start.is_none() {
            let want = nav_start.saturating_sub(1);
            self.at_start = self
                .recent
                .iter()
                .find(|t| t.header.imu_seq == want)
                .copied();
        }
    }

    /// Continues with a resumed run's truth at the start and last truth.
    pub fn resume(&mut self, at_start: Option<TruthSample>, last: Option<TruthSample>) {
        self.at_start = at_start;
        self.last = last;
    }

    /// The truth at the navigation's start, once found.
    pub fn at_start(&self) -> Option<&TruthSample> {
        self.at_start.as_ref()
    }

    /// The last truth sample.
    pub fn last(&self) -> Option<&TruthSample> {
        self.last.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ins_messages::HEADER_END_OF_STREAM;

    fn truth(seq: u64) -> TruthSample {
        let mut t = TruthSample::default();
        t.header.imu_seq = seq;
        t
    }

    #[test]
    fn finds_the_truth_before_the_start_and_keeps_the_last() {
        let mut k = TruthKeeper::default();
        for s in 0..10 {
            k.on_truth(truth(s));
        }
        let mut eos = truth(10);
        eos.header.flags = HEADER_END_OF_STREAM;
        k.on_truth(eos);
        k.locate_start(6);
        assert_eq!(k.at_start().map(|t| t.header.imu_seq), Some(5));
        assert_eq!(k.last().map(|t| t.header.imu_seq), Some(9));
        // Found once: later calls keep it.
        k.locate_start(8);
        assert_eq!(k.at_start().map(|t| t.header.imu_seq), Some(5));
    }
}
