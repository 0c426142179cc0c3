//! What a consumer still gets from a publisher that was SIGKILLed: the samples already in its
//! queue, before and after the dead node is cleaned up. The recovery protocol relies on it
//! (README "Recovery": a successor resumes at its checkpoint, and its consumers drop what they
//! already have).

use std::time::Duration;

use ins_messages::StageState;
use ins_messages::topics::RawImuTopic;
use ins_runtime::{Stage, StageOptions};
use ins_system_tests::{DomainGuard, Proc, probe, unique_domain};

fn exe() -> &'static std::path::Path {
    std::path::Path::new(env!("CARGO_BIN_EXE_ins-probe"))
}

#[test]
fn queued_samples_of_a_killed_publisher_survive_its_clean_up() {
    let domain = unique_domain("deadpub");
    let _guard = DomainGuard(domain.clone());
    let opts = StageOptions::new(ins_messages::StageId::Tool, "reader", domain.clone());
    let stage = Stage::new(opts).unwrap();
    let input = stage.subscriber::<RawImuTopic>().unwrap();
    stage.set_state(StageState::Ready);
    let n = 500u64;
    // The publisher sends its samples, then waits for an instance that never comes.
    let mut publ = Proc::spawn(
        "publisher",
        probe(
            exe(),
            &domain,
            &[
                "publish",
                "--count",
                &n.to_string(),
                "--rate",
                "2000",
                "--wait-ready",
                "reader",
                "--late",
                "nobody",
            ],
        ),
    );
    input.connect(Duration::from_secs(30)).unwrap();
    // Take the first samples while the publisher lives, then leave the rest in the queue.
    let mut got = Vec::new();
    while got.len() < 100 {
        if let Some(s) = input.receive_timeout(Duration::from_secs(30)).unwrap() {
            got.push(s.header.imu_seq);
        }
    }
    publ.wait_line(Duration::from_secs(60), |l| l == "published");
    publ.kill();
    let report = ins_runtime::cleanup::cleanup_dead_nodes(&domain).unwrap();
    assert!(report.removed >= 1, "{report:?}");
    while let Some(s) = input.receive().unwrap() {
        got.push(s.header.imu_seq);
    }
    assert_eq!(got, (0..n).collect::<Vec<_>>());
}
