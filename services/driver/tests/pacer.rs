//! Pacing on sample time against a wall clock passed in.

use std::time::{Duration, Instant};

use ins_driver::{Pace, Pacer};

#[test]
fn real_time_and_speed_factor() {
    let start = Instant::now();
    let mut p = Pacer::new(Pace::RealTime).unwrap();
    // The first sample anchors at t = 5 s.
    assert_eq!(p.wait(5_000_000_000, start), Duration::ZERO);
    // 10 ms later in sample time is due 10 ms after the anchor.
    assert_eq!(p.wait(5_010_000_000, start), Duration::from_millis(10));
    assert_eq!(
        p.wait(5_010_000_000, start + Duration::from_millis(4)),
        Duration::from_millis(6)
    );
    // Late: no wait, and the lag is reported.
    let late = start + Duration::from_millis(30);
    assert_eq!(p.wait(5_010_000_000, late), Duration::ZERO);
    assert_eq!(p.lag(5_010_000_000, late), Duration::from_millis(20));

    let mut q = Pacer::new(Pace::Speed(4.0)).unwrap();
    q.wait(0, start);
    assert_eq!(q.wait(1_000_000_000, start), Duration::from_millis(250));
    let mut slow = Pacer::new(Pace::Speed(0.5)).unwrap();
    slow.wait(0, start);
    assert_eq!(slow.wait(1_000_000_000, start), Duration::from_secs(2));
    // After a reset the next sample anchors again.
    slow.reset();
    assert_eq!(
        slow.wait(9_000_000_000, start + Duration::from_secs(100)),
        Duration::ZERO
    );
}

#[test]
fn as_fast_as_possible_never_waits_and_bad_factors_are_refused() {
    let mut p = Pacer::new(Pace::AsFastAsPossible).unwrap();
    let now = Instant::now();
    assert_eq!(p.wait(0, now), Duration::ZERO);
    assert_eq!(p.wait(i64::MAX / 2, now), Duration::ZERO);
    assert_eq!(p.due(0, now), None);
    for f in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(Pacer::new(Pace::Speed(f)).is_err());
    }
}
