//! The runtime over real processes and real shared memory.

use std::path::Path;
use std::time::Duration;

use ins_runtime::cleanup::{alive_nodes, cleanup_dead_nodes, leftover_files};
use ins_system_tests::{DomainGuard, Proc, last_json, probe, unique_domain};

const PROBE: &str = env!("CARGO_BIN_EXE_ins-probe");
const LONG: Duration = Duration::from_secs(180);

fn exe() -> &'static Path {
    Path::new(PROBE)
}

/// After every process of a domain exited (or was cleaned up), nothing of it is left in shared
/// memory but iceoryx2's one global management segment of the domain, which the next run
/// reuses.
fn assert_domain_clean(domain: &ins_runtime::Domain) {
    assert_eq!(
        alive_nodes(domain).unwrap(),
        0,
        "live nodes left in {domain}"
    );
    let shm: Vec<_> = leftover_files(domain)
        .into_iter()
        .filter(|p| p.starts_with("/dev/shm"))
        .filter(|p| !p.to_string_lossy().ends_with(".global_mgmt"))
        .collect();
    assert!(shm.is_empty(), "stale shared memory in {domain}: {shm:?}");
}

#[test]
fn lossless_200k_samples_arrive_exactly_once_in_order() {
    let domain = unique_domain("lossless");
    let _guard = DomainGuard(domain.clone());
    let n = 200_000u64;
    let mut sub = Proc::spawn(
        "subscriber",
        probe(exe(), &domain, &["subscribe", "--instance", "sub"]),
    );
    let mut publ = Proc::spawn(
        "publisher",
        probe(
            exe(),
            &domain,
            &[
                "publish",
                "--instance",
                "pub",
                "--count",
                &n.to_string(),
                "--wait-ready",
                "sub",
            ],
        ),
    );
    let (ps, plines) = publ.wait_exit(LONG);
    let (ss, slines) = sub.wait_exit(LONG);
    assert!(ps.success() && ss.success(), "{plines:?} {slines:?}");
    let report = last_json(&slines);
    assert_eq!(report["received"], n);
    assert_eq!(report["first"], 0);
    assert_eq!(report["last"], n - 1);
    assert_eq!(report["in_order"], true);
    assert_eq!(report["duplicates"], 0);
    assert_eq!(report["missing"], 0);
    assert_eq!(report["gaps_counted"], 0);
    assert_eq!(report["end_of_stream"], true);
    assert_eq!(last_json(&plines)["dropped"], 0);
    assert_domain_clean(&domain);
}

#[test]
fn late_subscriber_receives_the_configured_history() {
    use ins_messages::Topic;
    use ins_messages::topics::NavigationTopic;
    // A late subscriber with the usual buffer gets as much of the history as its buffer holds
    // (a restarted stage's subscriber takes the whole history, see the recovery tests).
    let spec = NavigationTopic::SPEC;
    let history = spec.history.min(spec.subscriber_buffer) as u64;
    assert!(history >= 1);
    let domain = unique_domain("history");
    let _guard = DomainGuard(domain.clone());
    let n = history + 50;
    // No subscriber exists while the publisher sends its 50 samples.
    let mut publ = Proc::spawn(
        "publisher",
        probe(
            exe(),
            &domain,
            &[
                "publish",
                "--topic",
                "navigation",
                "--count",
                &n.to_string(),
                "--late",
                "late",
            ],
        ),
    );
    publ.wait_line(LONG, |l| l == "published");
    let mut late = Proc::spawn(
        "late subscriber",
        probe(
            exe(),
            &domain,
            &["subscribe", "--topic", "navigation", "--instance", "late"],
        ),
    );
    let (ps, plines) = publ.wait_exit(LONG);
    let (ss, slines) = late.wait_exit(LONG);
    assert!(ps.success() && ss.success(), "{plines:?} {slines:?}");
    let report = last_json(&slines);
    // Exactly the newest `history` samples, then the end of stream.
    assert_eq!(report["received"], history);
    assert_eq!(report["first"], n - history);
    assert_eq!(report["last"], n - 1);
    assert_eq!(report["end_of_stream"], true);
    assert_domain_clean(&domain);
}

/// One round: a publisher feeds two subscribers losslessly; one of them wedges and is killed
/// with SIGKILL. The publisher must finish, the healthy subscriber must get everything, and the
/// dead node must be cleaned up.
fn killed_subscriber_round(domain: &ins_runtime::Domain) {
    let n = 20_000u64;
    let mut good = Proc::spawn(
        "good subscriber",
        probe(exe(), domain, &["subscribe", "--instance", "good"]),
    );
    let mut bad = Proc::spawn(
        "wedged subscriber",
        probe(
            exe(),
            domain,
            &["subscribe", "--instance", "bad", "--stall-after", "100"],
        ),
    );
    let mut publ = Proc::spawn(
        "publisher",
        probe(
            exe(),
            domain,
            &[
                "publish",
                "--count",
                &n.to_string(),
                "--wait-ready",
                "good,bad",
                "--lossless-give-up-ms",
                "1000",
            ],
        ),
    );
    bad.wait_line(LONG, |l| l == "stalled");
    let status = bad.kill();
    assert!(!status.success());

    let (ps, plines) = publ.wait_exit(LONG);
    assert!(ps.success(), "publisher failed: {plines:?}");
    let (gs, glines) = good.wait_exit(LONG);
    assert!(gs.success(), "{glines:?}");
    let report = last_json(&glines);
    assert_eq!(report["received"], n);
    assert_eq!(report["in_order"], true);
    assert_eq!(report["missing"], 0);
    // The publisher gave up deliveries to the dead subscriber only.
    assert!(last_json(&plines)["dropped"].as_u64().unwrap() > 0);

    let cleaned = cleanup_dead_nodes(domain).unwrap();
    assert!(cleaned.removed >= 1, "{cleaned:?}");
    assert!(cleaned.failed.is_empty(), "{cleaned:?}");
    assert_domain_clean(domain);
}

#[test]
fn sigkilled_subscriber_does_not_stop_the_publisher_and_next_run_passes() {
    let domain = unique_domain("sigkill");
    let _guard = DomainGuard(domain.clone());
    // The second round runs in the same domain right after the first, on whatever the killed
    // process left behind.
    killed_subscriber_round(&domain);
    killed_subscriber_round(&domain);
}

#[test]
fn two_domains_at_the_same_time_do_not_interfere() {
    let a = unique_domain("parallel_a");
    let b = unique_domain("parallel_b");
    let _ga = DomainGuard(a.clone());
    let _gb = DomainGuard(b.clone());
    let (na, nb) = (30_000u64, 17_000u64);
    // Same instance names in both domains: only the domain separates them.
    let mut sa = Proc::spawn(
        "sub a",
        probe(exe(), &a, &["subscribe", "--instance", "sub"]),
    );
    let mut sb = Proc::spawn(
        "sub b",
        probe(exe(), &b, &["subscribe", "--instance", "sub"]),
    );
    let pub_args = |n: u64| {
        vec![
            "publish".to_string(),
            "--instance".into(),
            "pub".into(),
            "--count".into(),
            n.to_string(),
            "--wait-ready".into(),
            "sub".into(),
        ]
    };
    let args_a = pub_args(na);
    let args_b = pub_args(nb);
    let mut pa = Proc::spawn("pub a", probe(exe(), &a, &strs(&args_a)));
    let mut pb = Proc::spawn("pub b", probe(exe(), &b, &strs(&args_b)));
    for (p, s, n) in [(&mut pa, &mut sa, na), (&mut pb, &mut sb, nb)] {
        let (ps, pl) = p.wait_exit(LONG);
        let (ss, sl) = s.wait_exit(LONG);
        assert!(ps.success() && ss.success(), "{pl:?} {sl:?}");
        let r = last_json(&sl);
        assert_eq!(r["received"], n);
        assert_eq!(r["last"], n - 1);
        assert_eq!(r["missing"], 0);
        assert_eq!(r["in_order"], true);
    }
    assert_domain_clean(&a);
    assert_domain_clean(&b);
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}
