//! Multi-process tests of the `ins-driver` binary: it replays fixtures to a subscriber in
//! this test process over real shared memory.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use ins_messages::topics::RawImuTopic;
use ins_messages::{HEADER_END_OF_STREAM, HEADER_STREAM_ERROR, RawImu, StageId, StageState};
use ins_runtime::{Domain, Flow, Stage, StageOptions};
use ins_system_tests::{DomainGuard, Proc, unique_domain};

const LONG: Duration = Duration::from_secs(60);

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../imu/tests/fixtures")
        .join(name)
}

fn driver(domain: &Domain, args: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ins-driver"));
    cmd.args(args).arg("--domain").arg(domain.as_str());
    cmd
}

/// Subscribes to the raw IMU stream as instance `instance`, reports Ready, and collects the
/// samples until the end of stream; returns them and the end-of-stream sample.
fn collect_raw(domain: &Domain, instance: &str, keep: bool) -> (Vec<RawImu>, u64, RawImu) {
    let (samples, count, eos, _) = collect_raw_timed(domain, instance, keep);
    (samples, count, eos)
}

/// [`collect_raw`], also returning the seconds from the first sample to the end of stream.
fn collect_raw_timed(
    domain: &Domain,
    instance: &str,
    keep: bool,
) -> (Vec<RawImu>, u64, RawImu, f64) {
    let stage =
        Stage::new(StageOptions::new(StageId::Tool, instance, domain.clone())).expect("test stage");
    let input = stage.subscriber::<RawImuTopic>().expect("subscriber");
    input.connect(LONG).expect("driver publisher");
    stage.set_state(StageState::Ready);
    let mut samples = Vec::new();
    let mut count = 0u64;
    let mut eos = None;
    let mut first: Option<Instant> = None;
    let deadline = Instant::now() + LONG;
    stage
        .run(&[&input], |_| {
            while let Some(s) = input.receive()? {
                if s.header.is_end_of_stream() {
                    eos = Some(s);
                    return Ok(Flow::Finish);
                }
                first.get_or_insert_with(Instant::now);
                count += 1;
                if keep {
                    samples.push(s);
                }
            }
            if Instant::now() > deadline {
                return Err(format!("no end of stream within {LONG:?} ({count} samples)").into());
            }
            Ok(Flow::Continue)
        })
        .expect("subscriber loop");
    let elapsed = first.map_or(0.0, |t| t.elapsed().as_secs_f64());
    (samples, count, eos.expect("end of stream"), elapsed)
}

/// The data lines of a project CSV fixture before file line `before`: (t, dθ, dv).
fn csv_rows(path: &Path, before: usize) -> Vec<(f64, [f64; 3], [f64; 3])> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut rows = Vec::new();
    let mut header_seen = false;
    for (i, line) in text.lines().enumerate() {
        if i + 1 >= before {
            break;
        }
        if line.starts_with('#') || line.trim().is_empty() {
            continue;
        }
        if !header_seen {
            assert!(line.starts_with("t,dthx,dthy,dthz,dvx,dvy,dvz"), "{line}");
            header_seen = true;
            continue;
        }
        let v: Vec<f64> = line
            .split(',')
            .take(7)
            .map(|f| f.parse().unwrap())
            .collect();
        rows.push((v[0], [v[1], v[2], v[3]], [v[4], v[5], v[6]]));
    }
    rows
}

#[test]
fn replays_the_static_fixture_exactly_in_order_then_ends_the_stream() {
    let domain = unique_domain("drv_static");
    let _guard = DomainGuard(domain.clone());
    let path = fixture("static.csv");
    let expected = csv_rows(&path, usize::MAX);
    assert_eq!(expected.len(), 300);
    let mut drv = Proc::spawn(
        "ins-driver",
        driver(
            &domain,
            &["--imu", path.to_str().unwrap(), "--wait-ready", "sub"],
        ),
    );
    let (samples, count, eos) = collect_raw(&domain, "sub", true);
    let (status, _) = drv.wait_exit(LONG);
    assert!(status.success(), "driver: {status}");
    assert_eq!(count, expected.len() as u64);
    for (k, (s, (t, dtheta, dv))) in samples.iter().zip(&expected).enumerate() {
        assert_eq!(s.header.imu_seq, k as u64);
        assert_eq!(s.header.stream_seq, k as u64);
        assert_eq!(s.header.sensor_time_ns, (t * 1e9).round() as i64);
        assert_eq!(s.header.stage, StageId::Driver as u16);
        assert!(s.header.origin_mono_ns > 0);
        assert_eq!((&s.dtheta, &s.dv), (dtheta, dv), "sample {k}");
        assert_eq!(s.status, 0);
        if k > 0 {
            // The interval is the time step of the file.
            assert!((s.dt - (t - expected[k - 1].0)).abs() < 1e-9);
        }
    }
    assert_eq!(eos.header.flags, HEADER_END_OF_STREAM);
    assert_eq!(eos.header.imu_seq, expected.len() as u64);
}

/// A child whose stderr is captured; killed and reaped when dropped.
struct Captured {
    child: Option<Child>,
    stderr: Option<std::thread::JoinHandle<String>>,
}

impl Captured {
    fn spawn(mut cmd: Command) -> Self {
        cmd.stdout(Stdio::null()).stderr(Stdio::piped());
        let mut child = cmd.spawn().expect("spawn ins-driver");
        let mut pipe = child.stderr.take().unwrap();
        let stderr = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = pipe.read_to_string(&mut s);
            s
        });
        Captured {
            child: Some(child),
            stderr: Some(stderr),
        }
    }

    fn wait(&mut self, timeout: Duration) -> (ExitStatus, String) {
        let child = self.child.as_mut().unwrap();
        let deadline = Instant::now() + timeout;
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            assert!(Instant::now() < deadline, "ins-driver did not exit");
            // Bounded poll of the exit status.
            std::thread::sleep(Duration::from_millis(5));
        };
        self.child = None;
        (status, self.stderr.take().unwrap().join().unwrap())
    }
}

impl Drop for Captured {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[test]
fn bad_line_exits_with_its_status_after_publishing_the_good_lines() {
    // (fixture, exit status documented in ins_driver::error, broken file line)
    for (name, code) in [("bad_malformed.csv", 12), ("bad_time.csv", 14)] {
        let domain = unique_domain("drv_bad");
        let _guard = DomainGuard(domain.clone());
        let path = fixture(name);
        let good = csv_rows(&path, 20).len() as u64;
        assert_eq!(good, 16, "{name}: lines 4-19 are samples");
        let mut drv = Captured::spawn(driver(
            &domain,
            &["--imu", path.to_str().unwrap(), "--wait-ready", "sub"],
        ));
        let (_, count, eos) = collect_raw(&domain, "sub", false);
        let (status, stderr) = drv.wait(LONG);
        assert_eq!(status.code(), Some(code), "{name}: {stderr}");
        assert!(
            stderr.contains(&format!("{name}:20: ")),
            "{name}: the message names file and line: {stderr}"
        );
        assert_eq!(count, good, "{name}");
        assert_eq!(
            eos.header.flags,
            HEADER_END_OF_STREAM | HEADER_STREAM_ERROR,
            "{name}"
        );
        assert_eq!(eos.header.imu_seq, good);
    }
}

#[test]
fn skip_policy_publishes_the_rest_with_a_gap_flag() {
    let domain = unique_domain("drv_skip");
    let _guard = DomainGuard(domain.clone());
    let path = fixture("bad_malformed.csv");
    let text = std::fs::read_to_string(&path).unwrap();
    let data_lines = text.lines().filter(|l| !l.starts_with('#')).count() - 1;
    assert_eq!(data_lines, 27);
    let mut drv = Captured::spawn(driver(
        &domain,
        &[
            "--imu",
            path.to_str().unwrap(),
            "--on-error",
            "skip",
            "--wait-ready",
            "sub",
        ],
    ));
    let (samples, count, eos) = collect_raw(&domain, "sub", true);
    let (status, stderr) = drv.wait(LONG);
    assert!(status.success(), "{stderr}");
    // Every data line but the broken one.
    assert_eq!(count, data_lines as u64 - 1);
    assert_eq!(eos.header.flags, HEADER_END_OF_STREAM);
    // The sample after the skipped line (file line 21, the 17th sample) is flagged.
    let flagged: Vec<u64> = samples
        .iter()
        .filter(|s| s.status & ins_messages::IMU_GAP_BEFORE != 0)
        .map(|s| s.header.imu_seq)
        .collect();
    assert_eq!(flagged, [16]);
    assert!(
        stderr.contains("malformed line"),
        "report by kind: {stderr}"
    );
}

#[test]
fn missing_file_exits_10_and_still_ends_the_stream() {
    let domain = unique_domain("drv_missing");
    let _guard = DomainGuard(domain.clone());
    let mut drv = Captured::spawn(driver(
        &domain,
        &["--imu", "/nonexistent/run.csv", "--wait-ready", "sub"],
    ));
    let (_, count, eos) = collect_raw(&domain, "sub", false);
    let (status, stderr) = drv.wait(LONG);
    assert_eq!(status.code(), Some(10), "{stderr}");
    assert!(stderr.contains("/nonexistent/run.csv"), "{stderr}");
    assert_eq!(count, 0);
    assert_eq!(eos.header.flags, HEADER_END_OF_STREAM | HEADER_STREAM_ERROR);
}

#[test]
fn wait_ready_timeout_names_the_missing_instances() {
    let domain = unique_domain("drv_notready");
    let _guard = DomainGuard(domain.clone());
    let mut drv = Captured::spawn(driver(
        &domain,
        &[
            "--duration-s",
            "1",
            "--wait-ready",
            "nobody,noone",
            "--ready-timeout-s",
            "0.5",
        ],
    ));
    let (status, stderr) = drv.wait(LONG);
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("nobody, noone"), "{stderr}");
}

#[test]
fn sigterm_stops_a_realtime_run_with_an_end_of_stream_and_exit_0() {
    let domain = unique_domain("drv_term");
    let _guard = DomainGuard(domain.clone());
    let mut drv = Proc::spawn(
        "ins-driver",
        driver(
            &domain,
            &["--duration-s", "600", "--realtime", "--wait-ready", "sub"],
        ),
    );
    let stage = Stage::new(StageOptions::new(StageId::Tool, "sub", domain.clone())).unwrap();
    let input = stage.subscriber::<RawImuTopic>().unwrap();
    input.connect(LONG).unwrap();
    stage.set_state(StageState::Ready);
    let mut n = 0;
    let deadline = Instant::now() + LONG;
    let mut eos = None;
    while eos.is_none() {
        assert!(Instant::now() < deadline, "no end of stream after SIGTERM");
        // Keep beating: the driver's heartbeat subscriber may join after our Ready beat, and
        // history reaches it only with a later beat.
        stage.heartbeat_if_due();
        if let Some(s) = input.receive_timeout(Duration::from_millis(200)).unwrap() {
            if s.header.is_end_of_stream() {
                eos = Some(s);
            } else {
                n += 1;
                if n == 20 {
                    drv.signal(SIGTERM);
                }
            }
        }
    }
    let (status, _) = drv.wait_exit(LONG);
    assert!(status.success(), "{status}");
    let eos = eos.unwrap();
    assert_eq!(eos.header.flags, HEADER_END_OF_STREAM);
    assert!(eos.header.imu_seq >= 20);
}

/// SIGTERM on Linux.
const SIGTERM: i32 = 15;

/// Replay rate of the PSINS lasergyro recording (184 718 samples) to one subscriber.
/// `cargo test --release -p ins-driver --test process -- --ignored --nocapture`
#[test]
#[ignore = "benchmark: needs ../shared/data beside the repository and prints the rate"]
fn replay_rate_of_the_lasergyro_recording() {
    let data = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/psins-lasergyro/lasergyro.imu"
    ));
    assert!(data.exists(), "{} missing", data.display());
    let domain = unique_domain("drv_bench");
    let _guard = DomainGuard(domain.clone());
    let mut drv = Captured::spawn(driver(
        &domain,
        &["--imu", data.to_str().unwrap(), "--wait-ready", "sub"],
    ));
    let (_, count, eos, elapsed) = collect_raw_timed(&domain, "sub", false);
    let (status, stderr) = drv.wait(LONG);
    assert!(status.success(), "{stderr}");
    assert_eq!(count, 184_718);
    assert_eq!(eos.header.imu_seq, 184_718);
    println!(
        "lasergyro replay: {count} samples in {elapsed:.3} s (first sample to end of stream) \
         = {:.0} samples/s",
        count as f64 / elapsed
    );
    println!("driver: {}", stderr.trim());
}

#[test]
fn height_aiding_is_published_before_the_first_later_imu_sample_then_ended() {
    use ins_messages::topics::{HeightAidingTopic, TruthTopic};
    let domain = unique_domain("drv_baro");
    let _guard = DomainGuard(domain.clone());
    let dir = std::env::temp_dir().join(format!("ins_drv_baro_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let baro = dir.join("baro.csv");
    std::fs::write(
        &baro,
        "# test\nt,h_m\n0.255,100.5\n0.5,101.0\n0.9999,99.0\n",
    )
    .unwrap();
    let mut drv = Proc::spawn(
        "ins-driver",
        driver(
            &domain,
            &[
                "--duration-s",
                "1",
                "--rate-hz",
                "100",
                "--baro",
                baro.to_str().unwrap(),
                "--baro-sigma-m",
                "2.5",
                "--wait-ready",
                "sub",
            ],
        ),
    );
    let stage = Stage::new(StageOptions::new(StageId::Tool, "sub", domain.clone())).unwrap();
    let imu = stage.subscriber::<RawImuTopic>().unwrap();
    let aiding = stage.subscriber::<HeightAidingTopic>().unwrap();
    let truth = stage.subscriber::<TruthTopic>().unwrap();
    for c in [imu.connect(LONG), aiding.connect(LONG), truth.connect(LONG)] {
        c.unwrap();
    }
    stage.set_state(StageState::Ready);
    let (mut heights, mut imu_n, mut truth_n) = (Vec::new(), 0u64, 0u64);
    let (mut ends, deadline) = ([false; 3], Instant::now() + LONG);
    stage
        .run(&[&imu, &aiding, &truth], |_| {
            while let Some(s) = aiding.receive()? {
                if s.header.is_end_of_stream() {
                    ends[0] = true;
                } else {
                    heights.push(s);
                }
            }
            while let Some(s) = truth.receive()? {
                if s.header.is_end_of_stream() {
                    ends[1] = true;
                } else {
                    assert_eq!(s.header.imu_seq, truth_n);
                    truth_n += 1;
                }
            }
            while let Some(s) = imu.receive()? {
                if s.header.is_end_of_stream() {
                    ends[2] = true;
                } else {
                    imu_n += 1;
                }
            }
            if ends.iter().all(|e| *e) {
                return Ok(Flow::Finish);
            }
            if Instant::now() > deadline {
                return Err("streams did not end".into());
            }
            Ok(Flow::Continue)
        })
        .unwrap();
    let (status, _) = drv.wait_exit(LONG);
    assert!(status.success());
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!((imu_n, truth_n), (100, 100));
    // Sample k (from 0) ends at (k + 1) · 10 ms: the first sample later than 0.255 s is the
    // one ending at 0.26 s (k = 25), later than 0.5 s the one at 0.51 s (k = 50), later than
    // 0.9999 s the one at 1.0 s (k = 99).
    let got: Vec<(u64, i64, f64, f64)> = heights
        .iter()
        .map(|h| (h.header.imu_seq, h.header.sensor_time_ns, h.height, h.sigma))
        .collect();
    assert_eq!(
        got,
        [
            (25, 255_000_000, 100.5, 2.5),
            (50, 500_000_000, 101.0, 2.5),
            (99, 999_900_000, 99.0, 2.5)
        ]
    );
}
