//! End-to-end accounting: every IMU sample the driver read is reflected in the output the
//! supervisor receives (an alignment report before the navigation starts, a navigation
//! solution after), or it is lost. Continuity is checked on `imu_seq`, which every derived
//! sample carries, so a restarted stage cannot hide a gap (`IOX2-NOTES.md`, 14).

/// The continuity of the reflected samples.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Accounting {
    next: u64,
    reflected: u64,
    missing: u64,
    /// The first holes, as (first, last) sample numbers.
    holes: Vec<(u64, u64)>,
    /// Samples the driver read, from an end of stream.
    read: Option<u64>,
}

/// Holes listed in the summary at most.
const HOLES_LISTED: usize = 16;

impl Accounting {
    /// Sample `seq` is reflected in the output (samples arrive in increasing order).
    pub fn reflect(&mut self, seq: u64) {
        if seq < self.next {
            return;
        }
        if seq > self.next {
            self.missing += seq - self.next;
            if self.holes.len() < HOLES_LISTED {
                self.holes.push((self.next, seq - 1));
            }
        }
        self.next = seq + 1;
        self.reflected += 1;
    }

    /// An end of stream says the driver read `read` samples (its `imu_seq`).
    pub fn end_of_stream(&mut self, read: u64) {
        self.read = Some(self.read.map_or(read, |r| r.max(read)));
    }

    /// Samples read: from the end of stream, else as far as the output reached.
    pub fn read(&self) -> u64 {
        self.read.unwrap_or(self.next).max(self.next)
    }

    /// Samples reflected in the output.
    pub fn reflected(&self) -> u64 {
        self.reflected
    }

    /// Samples lost: holes, and the samples read after the last one reflected.
    pub fn lost(&self) -> u64 {
        self.missing + (self.read() - self.next)
    }

    /// The first holes (first, last), and the tail not reflected if any.
    pub fn holes(&self) -> Vec<(u64, u64)> {
        let mut h = self.holes.clone();
        if self.read() > self.next {
            h.push((self.next, self.read() - 1));
        }
        h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holes_and_a_missing_tail_are_lost() {
        let mut a = Accounting::default();
        for s in (0..10).chain(13..20) {
            a.reflect(s);
        }
        a.reflect(15); // a repeat does not count
        assert_eq!(a.reflected(), 17);
        assert_eq!(a.lost(), 3);
        a.end_of_stream(25);
        assert_eq!(a.read(), 25);
        assert_eq!(a.lost(), 8);
        assert_eq!(a.holes(), vec![(10, 12), (20, 24)]);
        let mut whole = Accounting::default();
        for s in 0..100 {
            whole.reflect(s);
        }
        whole.end_of_stream(100);
        assert_eq!((whole.lost(), whole.read()), (0, 100));
    }
}
