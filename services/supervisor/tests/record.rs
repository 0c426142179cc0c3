//! Recording (`ins run --record`) and exact replay (`ins replay`) over the real processes; the
//! files are read back with the `mcap` crate's own readers.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

use common::*;
use ins_messages::RawImu;
use ins_messages::layout::{Layout, from_bytes};
use ins_system_tests::{DomainGuard, Proc, unique_domain};
use serde_json::Value;

/// Every message of a complete or cut-short file, by topic, in file order, with the error that
/// ended a cut-short one.
fn messages(bytes: &[u8]) -> (BTreeMap<String, Vec<Vec<u8>>>, Option<String>) {
    let mut by_topic: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    let stream = mcap::MessageStream::new(bytes).expect("the file starts as an MCAP file");
    for m in stream {
        match m {
            Ok(m) => by_topic
                .entry(m.channel.topic.clone())
                .or_default()
                .push(m.data.to_vec()),
            Err(e) => return (by_topic, Some(e.to_string())),
        }
    }
    (by_topic, None)
}

fn json(data: &[u8]) -> Value {
    serde_json::from_slice(data).expect("a JSON message")
}

fn keys(v: &Value) -> Vec<String> {
    let mut k: Vec<String> = v.as_object().expect("an object").keys().cloned().collect();
    k.sort();
    k
}

fn sorted(k: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = k.iter().map(|s| s.to_string()).collect();
    v.sort();
    v
}

fn record_and_replay(test: &str, run_args: &[String]) -> (tempfile::TempDir, Vec<u8>) {
    let domain = unique_domain(test);
    let _g = DomainGuard(domain.clone());
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("run.mcap");
    let (first, again) = (dir.path().join("first"), dir.path().join("again"));
    let mut args: Vec<String> = run_args.to_vec();
    args.extend([
        "--out".into(),
        first.display().to_string(),
        "--record".into(),
        rec.display().to_string(),
    ]);
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    run_ok(&domain, &a);
    assert_clean(&domain);
    let replay = [
        "replay",
        &rec.display().to_string(),
        "--out",
        &again.display().to_string(),
    ]
    .map(str::to_string);
    let r: Vec<&str> = replay.iter().map(String::as_str).collect();
    run_ok(&domain, &r);
    assert_clean(&domain);
    let a = std::fs::read(first.join("solution.csv")).unwrap();
    let b = std::fs::read(again.join("solution.csv")).unwrap();
    assert!(
        a == b,
        "the replay's solution.csv differs (kept in {})",
        dir.keep().display()
    );
    let (s1, s2) = (read_summary(&first), read_summary(&again));
    assert_eq!(s1["samples"], s2["samples"]);
    assert_eq!(s1["transitions"], s2["transitions"]);
    let bytes = std::fs::read(&rec).unwrap();
    (dir, bytes)
}

#[test]
fn a_recorded_stationary_run_replays_to_the_identical_solution() {
    let mut args = vec!["run".to_string()];
    args.extend(FAST.iter().map(|s| s.to_string()));
    let (dir, bytes) = record_and_replay("recstat", &args);
    let (msgs, err) = messages(&bytes);
    assert_eq!(err, None);
    let summary = read_summary(&dir.path().join("first"));
    assert_eq!(summary["samples"]["read"], 7500);
    assert_eq!(msgs["ins/v1/imu/raw"].len(), 7500);
    assert_eq!(summary["recording"]["missed"], 0);
    // The recorded payloads are the driver's samples in order, from the first.
    for (k, data) in msgs["ins/v1/imu/raw"].iter().enumerate() {
        let raw: RawImu = from_bytes(data).expect("a RawImu payload");
        assert_eq!(raw.header.imu_seq, k as u64);
        assert_eq!(raw.header.sensor_time_ns, (k as i64 + 1) * 10_000_000);
    }
}

/// Heights along the road scenario's profile (at rest at 150 m, a 15 m climb from 180 to
/// 200 s), 1 Hz.
fn road_heights(path: &Path) -> usize {
    let mut text = String::from("t,h_m\n");
    let mut n = 0;
    for t in 1..=219 {
        let t = t as f64;
        let h = 150.0 + 15.0 * ((t - 180.0) / 20.0).clamp(0.0, 1.0);
        text.push_str(&format!("{t},{h}\n"));
        n += 1;
    }
    std::fs::write(path, text).unwrap();
    n
}

#[test]
fn a_recorded_road_run_with_height_aiding_replays_identically_and_the_mcap_reader_finds_every_channel()
 {
    let heights = tempfile::NamedTempFile::new().unwrap();
    let n_heights = road_heights(heights.path());
    let mut args = road_args("", None);
    args.drain(1..3); // the helper's --out: ours comes later
    args.extend(["--baro".into(), heights.path().display().to_string()]);
    let (dir, bytes) = record_and_replay("recroad", &args);
    let first = dir.path().join("first");
    let summary = read_summary(&first);
    let rows = read_csv(&first.join("solution.csv"));
    let aligning = rows.iter().filter(|r| r[10] != "navigate").count();
    assert!(
        aligning > 0 && aligning < rows.len(),
        "{aligning} of {}",
        rows.len()
    );

    // The summary section, as the crate reads it.
    let s = mcap::Summary::read(&bytes)
        .expect("a summary")
        .expect("a finished file has one");
    let stats = s.stats.as_ref().expect("statistics");
    let count_of = |topic: &str| {
        let (id, _) = s
            .channels
            .iter()
            .find(|(_, c)| c.topic == topic)
            .unwrap_or_else(|| panic!("no channel {topic}"));
        stats.channel_message_counts.get(id).copied().unwrap_or(0)
    };
    let read = summary["samples"]["read"].as_u64().unwrap();
    assert_eq!(read, 22_000);
    let rec = &summary["recording"]["messages"];
    let expected: [(&str, u64, &str, &str, &str); 8] = [
        (
            "ins/v1/imu/raw",
            read,
            "ins.repr_c",
            "ins::RawImu/v1",
            "ins.layout",
        ),
        (
            "ins/v1/aiding/height",
            n_heights as u64,
            "ins.repr_c",
            "ins::HeightAiding/v1",
            "ins.layout",
        ),
        (
            "ins/v1/supervisor/mode",
            rec["ins/v1/supervisor/mode"].as_u64().unwrap(),
            "ins.repr_c",
            "ins::ModeCommand/v2",
            "ins.layout",
        ),
        (
            "/ins/location",
            rows.len() as u64,
            "json",
            "foxglove.LocationFix",
            "jsonschema",
        ),
        (
            "/ins/pose",
            rows.len() as u64,
            "json",
            "foxglove.PoseInFrame",
            "jsonschema",
        ),
        (
            "/ins/solution",
            rows.len() as u64,
            "json",
            "ins.Solution",
            "jsonschema",
        ),
        (
            "/ins/alignment",
            aligning as u64,
            "json",
            "ins.Alignment",
            "jsonschema",
        ),
        (
            "/ins/health",
            rec["/ins/health"].as_u64().unwrap(),
            "json",
            "ins.Health",
            "jsonschema",
        ),
    ];
    assert_eq!(s.channels.len(), expected.len());
    let (msgs, err) = messages(&bytes);
    assert_eq!(err, None);
    for (topic, count, encoding, schema, schema_encoding) in expected {
        let c = s.channels.values().find(|c| c.topic == topic).unwrap();
        assert_eq!(c.message_encoding, encoding, "{topic}");
        let sc = c.schema.as_ref().expect("a schema");
        assert_eq!(
            (sc.name.as_str(), sc.encoding.as_str()),
            (schema, schema_encoding)
        );
        assert_eq!(count_of(topic), count, "{topic} in the summary");
        assert_eq!(
            msgs.get(topic).map_or(0, Vec::len) as u64,
            count,
            "{topic} read"
        );
    }
    // Mode commands: at least one per phase; health: at least one status.
    assert!(count_of("ins/v1/supervisor/mode") >= 4);
    assert!(count_of("/ins/health") >= 1);
    // The raw channels name their layout.
    let raw = s
        .channels
        .values()
        .find(|c| c.topic == "ins/v1/imu/raw")
        .unwrap();
    assert_eq!(
        raw.metadata["layout_fingerprint"],
        format!("{:#018x}", <RawImu as Layout>::FINGERPRINT)
    );
    assert_eq!(raw.metadata["size"], size_of::<RawImu>().to_string());
    // The aiding payloads are the file's heights, in order.
    for (k, data) in msgs["ins/v1/aiding/height"].iter().enumerate() {
        let a: ins_messages::HeightAiding = from_bytes(data).unwrap();
        assert_eq!(a.header.sensor_time_ns, (k as i64 + 1) * 1_000_000_000);
        let h = 150.0 + 15.0 * (((k + 1) as f64 - 180.0) / 20.0).clamp(0.0, 1.0);
        assert_eq!(a.height, h);
    }
    foxglove_messages_match_the_published_schemas(&s, &msgs, &rows);
}

/// The required fields of Foxglove's published JSON schemas (foxglove.LocationFix,
/// foxglove.PoseInFrame), the messages' fields, and their values against solution.csv.
fn foxglove_messages_match_the_published_schemas(
    s: &mcap::Summary,
    msgs: &BTreeMap<String, Vec<Vec<u8>>>,
    rows: &[Vec<String>],
) {
    let fix_fields = [
        "timestamp",
        "frame_id",
        "latitude",
        "longitude",
        "altitude",
        "position_covariance",
        "position_covariance_type",
    ];
    let schema_of = |topic: &str| {
        let c = s.channels.values().find(|c| c.topic == topic).unwrap();
        json(&c.schema.as_ref().unwrap().data)
    };
    let fix_schema = schema_of("/ins/location");
    assert_eq!(fix_schema["title"], "foxglove.LocationFix");
    let mut required: Vec<&str> = fix_schema["required"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    required.sort();
    assert_eq!(sorted(&required), sorted(&fix_fields));
    let pose_schema = schema_of("/ins/pose");
    assert_eq!(pose_schema["title"], "foxglove.PoseInFrame");
    assert_eq!(
        pose_schema["required"],
        serde_json::json!(["timestamp", "frame_id", "pose"])
    );
    for (k, (fix, pose)) in msgs["/ins/location"]
        .iter()
        .zip(&msgs["/ins/pose"])
        .enumerate()
    {
        let (fix, pose) = (json(fix), json(pose));
        let row = &rows[k];
        assert_eq!(keys(&fix), sorted(&fix_fields));
        assert_eq!(keys(&fix["timestamp"]), sorted(&["sec", "nsec"]));
        let t = fix["timestamp"]["sec"].as_u64().unwrap() as f64
            + fix["timestamp"]["nsec"].as_u64().unwrap() as f64 * 1e-9;
        let num = |i: usize| row[i].parse::<f64>().unwrap();
        assert!((t - num(0)).abs() < 1e-6, "row {k}: t {t} vs {}", row[0]);
        assert_eq!(fix["position_covariance"].as_array().unwrap().len(), 9);
        assert!(fix["position_covariance_type"].is_u64());
        assert!(fix["frame_id"].is_string());
        // solution.csv has 9 decimals of a degree.
        assert!((fix["latitude"].as_f64().unwrap() - num(1)).abs() < 1e-9);
        assert!((fix["longitude"].as_f64().unwrap() - num(2)).abs() < 1e-9);
        assert!((fix["altitude"].as_f64().unwrap() - num(3)).abs() < 1e-4);

        assert_eq!(keys(&pose), sorted(&["timestamp", "frame_id", "pose"]));
        assert_eq!(keys(&pose["pose"]), sorted(&["position", "orientation"]));
        assert_eq!(keys(&pose["pose"]["position"]), sorted(&["x", "y", "z"]));
        let q = &pose["pose"]["orientation"];
        assert_eq!(keys(q), sorted(&["x", "y", "z", "w"]));
        let [w, x, y, z] = ["w", "x", "y", "z"].map(|c| q[c].as_f64().unwrap());
        assert!(((w * w + x * x + y * y + z * z) - 1.0).abs() < 1e-9);
        // The body's forward axis (y, right-forward-up) rotated into ENU gives the heading.
        let fe = 2.0 * (x * y - w * z);
        let fn_ = 1.0 - 2.0 * (x * x + z * z);
        let heading = fe.atan2(fn_).to_degrees().rem_euclid(360.0);
        let d = (heading - num(9) + 540.0).rem_euclid(360.0) - 180.0;
        assert!(d.abs() < 1e-5, "row {k}: heading {heading} vs {}", row[9]);
    }
}

#[test]
fn a_killed_recording_is_readable_up_to_its_last_flush_and_replays_that_far() {
    let domain = unique_domain("reckill");
    let _g = DomainGuard(domain.clone());
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("killed.mcap");
    let first = dir.path().join("first");
    let rec_s = rec.display().to_string();
    let mut p = paced_run(&domain, &first, 30, &["--record", &rec_s]);
    wait_for_navigation(&domain, 4.0, Duration::from_secs(60));
    // Beyond a flush (once a second) after 4 s.
    std::thread::sleep(Duration::from_millis(1500));
    p.kill();
    wait_stages_gone(&domain, Duration::from_secs(30));
    let bytes = std::fs::read(&rec).unwrap();
    // No summary: the crate's reader, summary-less, on the raw bytes.
    assert!(mcap::Summary::read(&bytes).is_err() || mcap::Summary::read(&bytes).unwrap().is_none());
    let (msgs, err) = messages(&bytes);
    assert!(err.is_some(), "a killed file ends without its footer");
    let imu = &msgs["ins/v1/imu/raw"];
    // At 100 Hz, 4 s in plus 1.5 s, flushed at most a second (and a bit) before the kill.
    assert!(imu.len() >= 400, "only {} samples readable", imu.len());
    for (k, data) in imu.iter().enumerate() {
        let raw: RawImu = from_bytes(data).unwrap();
        assert_eq!(raw.header.imu_seq, k as u64);
    }
    assert!(!msgs["/ins/location"].is_empty());
    // The replay reruns what the file holds: its rows are the killed run's.
    let again = dir.path().join("again");
    let mut r = Proc::spawn(
        "ins replay",
        ins(
            &domain,
            &["replay", &rec_s, "--out", &again.display().to_string()],
        ),
    );
    let (status, lines) = r.wait_exit(LONG);
    assert!(status.success(), "replay failed ({status}): {lines:?}");
    let summary = read_summary(&again);
    assert_eq!(summary["samples"]["read"], imu.len());
    let killed = std::fs::read_to_string(first.join("solution.csv")).unwrap();
    let replayed = std::fs::read_to_string(again.join("solution.csv")).unwrap();
    let k: Vec<&str> = killed
        .split_inclusive('\n')
        .filter(|l| l.ends_with('\n'))
        .collect();
    let r: Vec<&str> = replayed.lines().collect();
    // The replay's last row is its last sample's (off the grid); compare the grid rows.
    let n = k.len().min(r.len() - 1);
    // Rows every 0.1 s: more than 3 s of the run in common.
    assert!(n > 30, "{n} rows in common");
    for i in 0..n {
        assert_eq!(k[i].trim_end(), r[i], "row {i}");
    }
    assert_clean(&domain);
}

#[test]
fn a_recording_of_another_layout_is_refused_by_name() {
    let domain = unique_domain("reclayout");
    let _g = DomainGuard(domain.clone());
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("run.mcap");
    run_ok(
        &domain,
        &[
            "run",
            "--initial-attitude",
            "1.5,-2,37",
            "--set",
            "source.duration_s=5",
            "--record",
            &rec.display().to_string(),
        ],
    );
    // The same recording, its IMU channel claiming another layout.
    let bytes = std::fs::read(&rec).unwrap();
    let info = ins_recording::RecordingInfo::open(&rec).unwrap();
    let bad = dir.path().join("other-layout.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(&bad).unwrap(),
    ))
    .unwrap();
    w.write_metadata(&mcap::records::Metadata {
        name: "ins.run".into(),
        metadata: info.run.clone(),
    })
    .unwrap();
    let foreign = "0x0123456789abcdef";
    let mut changed = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let mut m = m.unwrap();
        if m.channel.topic == "ins/v1/imu/raw" {
            let c = changed.entry(m.channel.id).or_insert_with(|| {
                let mut c = (*m.channel).clone();
                c.metadata
                    .insert("layout_fingerprint".into(), foreign.to_string());
                std::sync::Arc::new(c)
            });
            m.channel = c.clone();
        }
        w.write(&m).unwrap();
    }
    w.finish().unwrap();
    drop(w);
    let o = ins(&domain, &["replay", &bad.display().to_string()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    let ours = format!("{:#018x}", <RawImu as Layout>::FINGERPRINT);
    for part in ["ins/v1/imu/raw", foreign, &ours, "ins::RawImu/v1"] {
        assert!(stderr.contains(part), "{part} not in: {stderr}");
    }
    // Refused before anything started.
    assert_clean(&domain);
}

#[test]
fn a_recording_loses_nothing_when_the_driver_is_killed_and_restarted() {
    let domain = unique_domain("recrestart");
    let _g = DomainGuard(domain.clone());
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("run.mcap");
    let (first, again) = (dir.path().join("first"), dir.path().join("again"));
    let first_s = first.display().to_string();
    let mut args = road_args(&first_s, Some("10"));
    args.extend(["--record".into(), rec.display().to_string()]);
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut p = Proc::spawn("ins", ins(&domain, &a));
    // During the navigation: the restarted driver re-reads up to its checkpoint and repeats
    // what its consumers may not have taken; the recorder takes each sample once.
    signal_at(
        &domain,
        "driver",
        150.0,
        libc::SIGKILL,
        Duration::from_secs(120),
    );
    let (status, lines) = p.wait_exit(LONG);
    assert!(status.success(), "ins failed ({status}): {lines:?}");
    let summary = read_summary(&first);
    assert!(summary["stages"]["driver"]["restarts"].as_u64().unwrap() >= 1);
    assert_eq!(summary["recording"]["missed"], 0, "{summary}");
    assert_eq!(summary["recording"]["messages"]["ins/v1/imu/raw"], 22_000);
    run_ok(
        &domain,
        &[
            "replay",
            &rec.display().to_string(),
            "--out",
            &again.display().to_string(),
        ],
    );
    let a = std::fs::read(first.join("solution.csv")).unwrap();
    let b = std::fs::read(again.join("solution.csv")).unwrap();
    assert!(
        a == b,
        "the replay differs (kept in {})",
        dir.keep().display()
    );
    assert_clean(&domain);
}
