//! The driver's [`Source`](ins_driver::Source) over a replay: nominal interval, progress and
//! errors, on the static fixtures of `ins-imu`.

use ins_driver::{ErrorKind, ReplayConfig};

fn fixture(name: &str) -> String {
    format!(
        "{}/../imu/tests/fixtures/{name}",
        env!("CARGO_MANIFEST_DIR")
    )
}

#[test]
fn source_wraps_replay_with_progress() {
    let mut source =
        ins_driver::Source::open_replay(fixture("static.imu"), None, ReplayConfig::default())
            .unwrap();
    assert!((source.nominal_dt() - 0.01).abs() < 1e-15);
    let mut n = 0;
    let mut last_progress = 0.0;
    while let Some(item) = source.next_sample() {
        let (_, truth) = item.unwrap();
        assert!(truth.is_none());
        let p = source.progress().unwrap();
        assert!(p >= last_progress);
        last_progress = p;
        n += 1;
    }
    assert_eq!(n, 300);
    assert_eq!(last_progress, 1.0);
    assert_eq!(source.report().unwrap().published, 300);
    let e = ins_driver::Source::open_replay(fixture("static.dat"), None, ReplayConfig::default())
        .err()
        .unwrap();
    assert_eq!(e.kind(), ErrorKind::Header);
}
