//! IPC figures of the runtime on this machine: one-hop latency at a sensor rate, and lossless
//! throughput. Run with `cargo bench -p ins-system-tests --bench ipc`.

use std::path::Path;
use std::time::Duration;

use ins_system_tests::{DomainGuard, Proc, last_json, probe, unique_domain};

const PROBE: &str = env!("CARGO_BIN_EXE_ins-probe");

fn run(domain_tag: &str, count: u64, rate: f64) -> (serde_json::Value, serde_json::Value) {
    let domain = unique_domain(domain_tag);
    let _guard = DomainGuard(domain.clone());
    let exe = Path::new(PROBE);
    let mut sub = Proc::spawn(
        "sub",
        probe(exe, &domain, &["subscribe", "--instance", "sub"]),
    );
    let count_s = count.to_string();
    let rate_s = rate.to_string();
    let mut publ = Proc::spawn(
        "pub",
        probe(
            exe,
            &domain,
            &[
                "publish",
                "--count",
                &count_s,
                "--rate",
                &rate_s,
                "--wait-ready",
                "sub",
            ],
        ),
    );
    let (_, pl) = publ.wait_exit(Duration::from_secs(300));
    let (_, sl) = sub.wait_exit(Duration::from_secs(300));
    (last_json(&pl), last_json(&sl))
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    for rate in [200.0, 1000.0] {
        let n = (rate * 5.0) as u64;
        let (_, s) = run("bench_latency", n, rate);
        println!(
            "one hop at {rate} Hz ({n} samples): p50 {:.1} us, p99 {:.1} us",
            s["latency_p50_ns"].as_f64().unwrap_or(0.0) / 1e3,
            s["latency_p99_ns"].as_f64().unwrap_or(0.0) / 1e3
        );
    }
    let n = 1_000_000;
    let (p, s) = run("bench_throughput", n, 0.0);
    println!(
        "lossless throughput, one hop: {:.0} samples/s ({} received, {} missing)",
        p["rate_per_s"].as_f64().unwrap_or(0.0),
        s["received"],
        s["missing"]
    );
}
