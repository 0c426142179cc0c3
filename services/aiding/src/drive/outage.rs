//! GNSS outages: fixes withheld over intervals counted from the first fix.
//!
//! An outage [s, s + length) withholds every fix whose time of validity, in seconds after the
//! first fix of the file, is at or after its start and before its end (a fix exactly at the
//! start is withheld, one exactly at the end is used).

use serde::{Deserialize, Serialize};

/// One outage, seconds from the first fix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Outage {
    /// Start \[s\] after the first fix.
    pub start_s: f64,
    /// Length \[s\].
    pub length_s: f64,
}

impl Outage {
    /// Whether a fix `t_rel_s` seconds after the first fix is withheld by this outage.
    pub fn withholds(&self, t_rel_s: f64) -> bool {
        t_rel_s >= self.start_s && t_rel_s < self.start_s + self.length_s
    }

    /// End \[s\] after the first fix.
    pub fn end_s(&self) -> f64 {
        self.start_s + self.length_s
    }
}

/// The index of the outage in `outages` that withholds a fix `t_rel_s` after the first.
pub fn withheld_by(outages: &[Outage], t_rel_s: f64) -> Option<usize> {
    outages.iter().position(|o| o.withholds(t_rel_s))
}

/// The usual test (the shared drive's README): outages of `length_s` starting `first_s`
/// after the first fix and every `period_s` after, each ending at least `margin_s` before the
/// end of the data (`span_s` seconds after the first fix). For the drive: 15 s every 45 s
/// from 40 s, until 30 s before the end: 11 outages.
pub fn periodic(
    first_s: f64,
    length_s: f64,
    period_s: f64,
    span_s: f64,
    margin_s: f64,
) -> Vec<Outage> {
    let mut v = Vec::new();
    let mut start = first_s;
    while period_s > 0.0 && start + length_s <= span_s - margin_s {
        v.push(Outage {
            start_s: start,
            length_s,
        });
        start += period_s;
    }
    v
}

/// The README's schedule for a data set spanning `span_s` seconds after its first fix.
pub fn standard(span_s: f64) -> Vec<Outage> {
    periodic(40.0, 15.0, 45.0, span_s, 30.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_drive_schedule_has_eleven_outages_and_half_open_bounds() {
        // The drive's fixes span 549 s after the first; the IMU ends 552 s after it.
        for span in [549.0, 552.0] {
            let o = standard(span);
            assert_eq!(o.len(), 11);
            assert_eq!(o[0].start_s, 40.0);
            assert_eq!(o[10].start_s, 490.0);
        }
        let o = standard(549.0);
        assert_eq!(withheld_by(&o, 40.0), Some(0));
        assert_eq!(withheld_by(&o, 54.999), Some(0));
        assert_eq!(withheld_by(&o, 55.0), None);
        assert_eq!(withheld_by(&o, 39.999), None);
        assert_eq!(withheld_by(&o, 85.0), Some(1));
    }
}
