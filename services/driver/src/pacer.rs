//! Pacing of a source on sample time: as fast as possible, real time, or a speed factor.
//!
//! [`Pacer`] is a pure function of the sample time and a wall-clock instant the caller passes
//! in, so it is tested without sleeping. The first paced sample anchors sample time to the
//! wall clock; sample `t` is then due at `anchor_wall + (t − anchor_t) / speed`. A consumer
//! that falls behind is not caught up by skipping: late samples are due at once.
//!
//! ```
//! use std::time::{Duration, Instant};
//! use ins_driver::{Pace, Pacer};
//!
//! let mut pacer = Pacer::new(Pace::Speed(2.0)).unwrap();
//! let start = Instant::now();
//! assert_eq!(pacer.wait(1_000_000_000, start), Duration::ZERO); // anchors
//! // 1 s of samples later, at twice real time, is due 0.5 s after the anchor:
//! assert_eq!(pacer.wait(2_000_000_000, start), Duration::from_millis(500));
//! // In the process: std::thread::sleep(pacer.wait(sample.t_ns, Instant::now()));
//! ```

use std::time::{Duration, Instant};

use ins_runtime::mono_ns as crate_mono_ns;

/// How fast to deliver samples.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pace {
    /// No waiting: the consumers' back-pressure sets the pace.
    AsFastAsPossible,
    /// Sample time = wall time.
    RealTime,
    /// Sample time runs `factor` times faster than wall time (0.5 = half speed).
    Speed(f64),
}

/// A speed factor that is not a positive finite number.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("speed factor {0} is not a positive finite number")]
pub struct InvalidSpeed(pub f64);

/// Maps sample times to wall-clock due instants (see the module docs).
#[derive(Clone, Debug)]
pub struct Pacer {
    speed: Option<f64>,
    anchor: Option<(i64, Instant)>,
}

impl Pacer {
    /// A pacer; fails on a speed factor that is not positive and finite.
    pub fn new(pace: Pace) -> Result<Self, InvalidSpeed> {
        let speed = match pace {
            Pace::AsFastAsPossible => None,
            Pace::RealTime => Some(1.0),
            Pace::Speed(f) if f.is_finite() && f > 0.0 => Some(f),
            Pace::Speed(f) => return Err(InvalidSpeed(f)),
        };
        Ok(Self {
            speed,
            anchor: None,
        })
    }

    /// Wall-clock instant at which the sample ending at `t_ns` is due, anchoring on the first
    /// call; `None` when not pacing.
    pub fn due(&mut self, t_ns: i64, now: Instant) -> Option<Instant> {
        let speed = self.speed?;
        let (t0, wall0) = *self.anchor.get_or_insert((t_ns, now));
        let ahead_s = (t_ns - t0) as f64 * 1e-9 / speed;
        if ahead_s <= 0.0 {
            return Some(wall0);
        }
        Some(wall0 + Duration::from_secs_f64(ahead_s))
    }

    /// How long to wait at `now` before publishing the sample ending at `t_ns` (zero when
    /// due or late, or when not pacing).
    pub fn wait(&mut self, t_ns: i64, now: Instant) -> Duration {
        self.due(t_ns, now)
            .map_or(Duration::ZERO, |due| due.saturating_duration_since(now))
    }

    /// How far behind schedule the sample ending at `t_ns` is at `now` (zero when on time).
    pub fn lag(&mut self, t_ns: i64, now: Instant) -> Duration {
        self.due(t_ns, now)
            .map_or(Duration::ZERO, |due| now.saturating_duration_since(due))
    }

    /// The anchor as (sample time [ns], CLOCK_MONOTONIC [ns]), to hand to a successor
    /// process (the clock is the same in every process of the machine).
    pub fn anchor_mono(&self) -> Option<(i64, u64)> {
        let (t, wall) = self.anchor?;
        let now = Instant::now();
        let mono = crate_mono_ns();
        let back = now.saturating_duration_since(wall).as_nanos() as u64;
        Some((t, mono.saturating_sub(back)))
    }

    /// Continues with a predecessor's anchor (see [`Pacer::anchor_mono`]): samples already due
    /// go out at once, the rest at the pace.
    pub fn set_anchor_mono(&mut self, anchor: Option<(i64, u64)>) {
        self.anchor = anchor.map(|(t, mono)| {
            let now = Instant::now();
            let ago = crate_mono_ns().saturating_sub(mono);
            (t, now.checked_sub(Duration::from_nanos(ago)).unwrap_or(now))
        });
    }

    /// Forget the anchor, e.g. after a pause: the next sample anchors again.
    pub fn reset(&mut self) {
        self.anchor = None;
    }
}
