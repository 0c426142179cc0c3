//! Seeing what a run did and does: the introspection commands against a live run (which still
//! gives the identical solution), the report on the fixtures, and the progress bar.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::*;
use ins_system_tests::{DomainGuard, Proc, unique_domain};

/// `ins <tool> ... --domain D --json`, bounded; its stdout lines.
fn tool(domain: &ins_runtime::Domain, args: &[&str]) -> Vec<String> {
    let mut cmd = Command::new(INS);
    cmd.args(args).args(["--domain", domain.as_str(), "--json"]);
    let mut p = Proc::spawn("ins tool", cmd);
    let (status, lines) = p.wait_exit(Duration::from_secs(60));
    assert!(
        status.success(),
        "ins {args:?} failed ({status}): {lines:?}"
    );
    lines
}

fn json_lines(lines: &[String]) -> Vec<serde_json::Value> {
    lines
        .iter()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect()
}

#[test]
fn introspection_of_a_live_run_leaves_its_solution_identical() {
    let domain = unique_domain("watch");
    let _g = DomainGuard(domain.clone());
    let watched = tempfile::tempdir().unwrap();
    // 100 Hz in real time for 12 s, navigating from a known attitude.
    let mut run = paced_run(&domain, watched.path(), 12, &[]);
    wait_for_navigation(&domain, 1.0, Duration::from_secs(30));

    let topics = json_lines(&tool(&domain, &["topics"]));
    let raw = topics
        .iter()
        .find(|t| t["service"] == "ins/v1/imu/raw")
        .expect("imu/raw listed");
    assert_eq!(raw["payload"], "ins::RawImu/v1");
    assert_eq!(raw["publishers"][0], "driver");
    assert!(
        raw["subscribers"]
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s == "calibration")
    );
    assert!(
        topics
            .iter()
            .any(|t| t["service"] == "ins/v1/health/heartbeat")
    );

    let status = json_lines(&tool(&domain, &["status"]));
    let s = &status[0];
    assert_eq!(s["domain"], domain.as_str());
    assert_eq!(s["mode"], "navigate");
    assert_eq!(s["lost"], 0);
    for stage in [
        "driver",
        "calibration",
        "attitude",
        "navigation",
        "health",
        "supervisor",
    ] {
        let st = s["stages"]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["instance"] == stage)
            .unwrap_or_else(|| panic!("{stage} missing in {s}"));
        assert_eq!(st["state"], "running", "{st}");
        // Beats every 100 ms: none is older than a few periods.
        assert!(st["heartbeat_age_ms"].as_f64().unwrap() < 1000.0, "{st}");
    }

    // With the prefix or without it.
    let echo = json_lines(&tool(
        &domain,
        &["echo", "ins/v1/navigation/solution", "--count", "5"],
    ));
    assert_eq!(echo.len(), 5);
    let seqs: Vec<u64> = echo
        .iter()
        .map(|e| e["header"]["imu_seq"].as_u64().unwrap())
        .collect();
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "{seqs:?}");
    for e in &echo {
        assert_eq!(e["header"]["stage"], "navigation");
        assert_eq!(e["mode"], "navigate");
        // The default site, 55.75° N, in radians; parked: within a metre (1.6e-7 rad).
        assert!(
            (e["lat"].as_f64().unwrap() - 55.75f64.to_radians()).abs() < 1.6e-7,
            "{e}"
        );
    }

    let hz = json_lines(&tool(&domain, &["hz", "imu/raw", "--count", "2"]));
    assert_eq!(hz.len(), 2);
    for line in &hz {
        let rate = line["rate_hz"].as_f64().unwrap();
        assert!((rate - 100.0).abs() < 2.0, "{line}");
        assert_eq!(line["topic"], "ins/v1/imu/raw");
    }

    let (st, _) = run.wait_exit(LONG);
    assert!(st.success(), "the watched run failed: {st}");

    // The same run unwatched, at full speed: the same bytes.
    let plain = tempfile::tempdir().unwrap();
    let plain_s = plain.path().display().to_string();
    let domain2 = unique_domain("unwatched");
    let _g2 = DomainGuard(domain2.clone());
    run_ok(
        &domain2,
        &[
            "run",
            "--out",
            &plain_s,
            "--initial-attitude",
            "1.5,-2,37",
            "--set",
            "source.duration_s=12",
            "--set",
            "source.rate_hz=100",
        ],
    );
    let a = std::fs::read(watched.path().join("solution.csv")).unwrap();
    let b = std::fs::read(plain.path().join("solution.csv")).unwrap();
    assert!(a.len() > 1000);
    assert!(a == b, "a watched run gave another solution.csv");
    let summary = read_summary(watched.path());
    assert_eq!(summary["samples"]["dropped"], 0, "{summary}");
    assert_clean(&domain);
}

/// Every plot is in the page (inline SVG with drawn lines) and as a decodable PNG of the
/// figure's size.
fn assert_report(dir: &Path) {
    let html = std::fs::read_to_string(dir.join("report.html")).unwrap();
    assert!(html.starts_with("<!DOCTYPE html>"));
    // Self-contained: nothing loaded from elsewhere (the SVG namespace is a name, not a load).
    for bad in ["<script", "<link", "src=", "@import", "url("] {
        assert!(!html.contains(bad), "report.html holds {bad:?}");
    }
    for (name, panels) in [
        ("alignment", 3),
        ("navigation", 2),
        ("track", 1),
        ("health", 3),
    ] {
        let start = html
            .find(&format!("<section id=\"{name}\">"))
            .unwrap_or_else(|| panic!("no {name} section"));
        let section = &html[start..start + html[start..].find("</section>").unwrap()];
        assert!(section.contains("<svg"), "{name}: no SVG");
        assert!(
            section.matches("<polyline").count() + section.matches("<path").count() >= panels,
            "{name}: no lines drawn"
        );
        let file = std::fs::File::open(dir.join(format!("{name}.png"))).unwrap();
        let mut reader = png::Decoder::new(std::io::BufReader::new(file))
            .read_info()
            .unwrap_or_else(|e| panic!("{name}.png does not decode: {e}"));
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (1000, 300 * panels as u32));
        // Not blank: more than one colour.
        assert!(buf.iter().any(|&b| b != buf[0]), "{name}.png is blank");
    }
}

#[test]
fn report_on_the_fixtures_holds_every_plot() {
    // A recorded file (no truth: drift from the start) ...
    let domain = unique_domain("report");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let out_s = out.path().display().to_string();
    let imu = fixture("static.csv").display().to_string();
    let mut args = static_fixture_run(&imu);
    args.extend(["--initial-attitude", "2,-1,30", "--out", &out_s, "--report"]);
    run_ok(&domain, &args);
    assert_report(out.path());
    assert!(!out.path().join("truth.csv").exists());
    let html = std::fs::read_to_string(out.path().join("report.html")).unwrap();
    assert!(html.contains("drift from the first navigated row"));

    // ... and a simulated alignment with its truth, reported afterwards by `ins report`.
    let sim = tempfile::tempdir().unwrap();
    let sim_s = sim.path().display().to_string();
    let mut args = vec!["run", "--out", &sim_s];
    args.extend_from_slice(FAST);
    run_ok(&domain, &args);
    let truth = read_csv(&sim.path().join("truth.csv"));
    let rows = read_csv(&sim.path().join("solution.csv"));
    // The truth's rows fall on the solution's samples (which add the last sample's row).
    assert!(truth.len() + 1 >= rows.len() && truth.len() <= rows.len() && truth.len() > 700);
    assert!(truth.iter().zip(&rows).all(|(a, b)| a[0] == b[0]));
    let phases: std::collections::BTreeSet<String> = read_csv(&sim.path().join("alignment.csv"))
        .into_iter()
        .map(|r| r[1].clone())
        .collect();
    assert_eq!(phases.len(), 3, "{phases:?}");
    let o = Command::new(INS).args(["report", &sim_s]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_report(sim.path());
    let html = std::fs::read_to_string(sim.path().join("report.html")).unwrap();
    assert!(html.contains("against the simulator"));

    // A folder without a run is refused by name.
    let empty = tempfile::tempdir().unwrap();
    let o = Command::new(INS)
        .args(["report", &empty.path().display().to_string()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("solution.csv: not found"));
}

#[test]
fn no_progress_bar_without_a_terminal_and_one_under_a_pty() {
    let domain = unique_domain("bar");
    let _g = DomainGuard(domain.clone());
    let mut args = vec!["run".to_string()];
    args.extend(FAST.iter().map(|s| s.to_string()));
    let o = ins(
        &domain,
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
    )
    .output()
    .unwrap();
    assert!(o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !err.contains('\r') && !err.contains("ETA") && !err.contains("\u{1b}["),
        "{err}"
    );
    assert!(err.contains(&format!("ins: domain {}", domain.as_str())));

    // Under a pseudo-terminal (util-linux `script`), where there is one.
    if Command::new("script").arg("--version").output().is_err() {
        eprintln!("no `script` here: the terminal case is not tested");
        return;
    }
    let log = tempfile::NamedTempFile::new().unwrap();
    let cmd = format!(
        "{INS} run --set runtime.domain=\"{}\" {}",
        domain.as_str(),
        FAST.join(" ")
    );
    let o = Command::new("script")
        .args(["-qec", &cmd, &log.path().display().to_string()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let typed = String::from_utf8_lossy(&std::fs::read(log.path()).unwrap()).to_string();
    assert!(
        typed.contains("samples") && typed.contains("ETA"),
        "{typed}"
    );
    // The transitions are printed whole, above the bar.
    assert!(typed.contains("coarse_leveling -> fine_leveling"));
}
