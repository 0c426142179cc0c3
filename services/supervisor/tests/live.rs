//! A live Xsens MTi without hardware: MTData2 frames written by the encoder from simulated
//! samples into a pseudo-terminal and a UDP socket on the loopback, with garbage, a bad
//! checksum, a dropped frame and a split frame. The summary's `input` counts what the test
//! injected; the navigation over the pty gives the rows of the same samples replayed from a
//! file; the gaps over UDP are bridged, flagged and counted as lost.

mod common;

use std::io::Write;
use std::net::UdpSocket;
use std::os::fd::{FromRawFd, OwnedFd};
use std::path::Path;
use std::time::{Duration, Instant};

use common::*;
use ins_driver::sensor::ImuErrors;
use ins_driver::trajectory::{Script, Segment};
use ins_driver::xsens::{Decoder, DecoderConfig, Encoder, Format, Mount};
use ins_driver::{ImuCsvWriter, ImuRecord, SimConfig, Simulator};
use ins_system_tests::{DomainGuard, Proc, unique_domain};

const SITE: (f64, f64, f64) = (48.0, 11.0, 500.0);
const HEADING_DEG: f64 = 60.0;

/// Error-free increments of a short drive: accelerate, turn right, hold.
fn drive(rate_hz: f64, n: u64) -> Vec<ImuRecord> {
    let (lat, lon, h) = SITE;
    let script = Script::new(
        lat.to_radians(),
        lon.to_radians(),
        h,
        0.0,
        HEADING_DEG.to_radians(),
    )
    .then(Segment::Hold { duration: 2.0 })
    .then(Segment::Accelerate {
        duration: 5.0,
        accel: 1.5,
    })
    .then(Segment::Turn {
        duration: 10.0,
        rate: 4f64.to_radians(),
    })
    .then(Segment::Hold { duration: 60.0 });
    let config = SimConfig {
        rate_hz,
        duration_s: n as f64 / rate_hz,
        errors: ImuErrors::ideal(),
        seed: 1,
    };
    let mut sim = Simulator::scripted(script, config).unwrap();
    let mut v = Vec::new();
    while let Some((r, _)) = sim.next_sample() {
        v.push(r);
    }
    assert_eq!(v.len() as u64, n);
    v
}

fn site_args() -> Vec<String> {
    let (lat, lon, h) = SITE;
    [
        "--lat".to_string(),
        lat.to_string(),
        "--lon".into(),
        lon.to_string(),
        "--height".into(),
        h.to_string(),
        "--initial-attitude".into(),
        format!("0,0,{HEADING_DEG}"),
    ]
    .to_vec()
}

/// Waits until the domain's driver reports Running (the pipeline is ready and it reads).
fn wait_driver_running(domain: &ins_runtime::Domain, timeout: Duration) {
    use ins_messages::topics::HeartbeatTopic;
    let opts =
        ins_runtime::StageOptions::new(ins_messages::StageId::Tool, "test-live", domain.clone());
    let watcher = ins_runtime::Stage::new(opts).unwrap();
    let beats = watcher.subscriber::<HeartbeatTopic>().unwrap();
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Some(hb) = beats.receive_timeout(Duration::from_millis(100)).unwrap()
            && hb.instance_name() == "driver"
            && ins_messages::StageState::from_wire(hb.state)
                == Some(ins_messages::StageState::Running)
        {
            return;
        }
    }
    panic!("the driver never reported Running");
}

/// A pseudo-terminal pair in raw mode: (master, slave path); the slave stays open in the test
/// so that what is written before the driver opens it waits in the terminal's buffer.
fn pty() -> (std::fs::File, OwnedFd, String) {
    let (mut master, mut slave) = (0, 0);
    // SAFETY: openpty writes the two descriptors it opens; no name, termios or size given.
    let rc = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            std::ptr::null_mut(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    assert_eq!(rc, 0, "openpty: {}", std::io::Error::last_os_error());
    // Not inherited by the processes the tests start: a test closes its master to unplug the
    // device, which a copy held by a child would keep.
    for fd in [master, slave] {
        // SAFETY: fcntl on a descriptor openpty just opened.
        let rc = unsafe { libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC) };
        assert_eq!(rc, 0);
    }
    // SAFETY: both descriptors were just opened by openpty and are owned here.
    let (master, slave) = unsafe {
        (
            std::fs::File::from_raw_fd(master),
            OwnedFd::from_raw_fd(slave),
        )
    };
    let mut tio = std::mem::MaybeUninit::<libc::termios>::uninit();
    use std::os::fd::AsRawFd;
    // SAFETY: tcgetattr fills the termios of a valid terminal descriptor; cfmakeraw and
    // tcsetattr take that termios.
    unsafe {
        assert_eq!(libc::tcgetattr(slave.as_raw_fd(), tio.as_mut_ptr()), 0);
        let mut tio = tio.assume_init();
        libc::cfmakeraw(&mut tio);
        assert_eq!(libc::tcsetattr(slave.as_raw_fd(), libc::TCSANOW, &tio), 0);
    }
    let mut buf = [0 as libc::c_char; 128];
    // SAFETY: ttyname_r writes a NUL-terminated name into the buffer of the given length.
    let rc = unsafe { libc::ttyname_r(slave.as_raw_fd(), buf.as_mut_ptr(), buf.len()) };
    assert_eq!(rc, 0);
    // SAFETY: the buffer holds a NUL-terminated string now.
    let name = unsafe { std::ffi::CStr::from_ptr(buf.as_ptr()) }
        .to_string_lossy()
        .into_owned();
    (master, slave, name)
}

/// The records a decoder gives for `bytes`.
fn decode(bytes: &[u8], rate_hz: f64) -> Vec<ImuRecord> {
    let mut dec = Decoder::new(DecoderConfig {
        rate_hz: Some(rate_hz),
        mount: Mount::default(),
    });
    dec.push(bytes);
    let mut out = Vec::new();
    while let Some(r) = dec.next_record() {
        out.push(r.unwrap());
    }
    out
}

fn rows(path: &Path) -> Vec<Vec<String>> {
    read_csv(path)
}

/// The rows of two solution files agree: the same times and modes, and the numbers to their
/// last printed digit (the live interval comes from the sensor clock, the replay's from the
/// printed times, which may differ in the last bit).
fn assert_same_rows(live: &[Vec<String>], replay: &[Vec<String>]) {
    assert_eq!(live.len(), replay.len(), "row counts");
    let identical = live
        .iter()
        .zip(replay)
        .filter(|(a, b)| a[..11] == b[..11])
        .count();
    eprintln!("{identical} of {} rows identical to the digit", live.len());
    let tol = [0.0, 2e-9, 2e-9, 2e-4, 2e-4, 2e-4, 2e-4, 2e-6, 2e-6, 2e-6];
    for (a, b) in live.iter().zip(replay) {
        assert_eq!(a[0], b[0], "times");
        assert_eq!(a[10], b[10], "modes");
        for i in 1..10 {
            let (x, y): (f64, f64) = (a[i].parse().unwrap(), b[i].parse().unwrap());
            assert!(
                (x - y).abs() <= tol[i],
                "column {i} at t = {}: {x} vs {y}",
                a[0]
            );
        }
    }
}

#[test]
fn pty_with_garbage_a_bad_frame_and_a_split_frame_navigates_as_the_replay_of_its_samples() {
    let rate = 100.0;
    let n = 2001u64; // 20 s after the first sample: --stop-after 20 ends on the last
    let recs = drive(rate, n);
    let mut enc =
        Encoder::new(Format::Float32, Mount::default(), rate).with_origin(4_000_000_000, 65_000);
    let frames: Vec<Vec<u8>> = recs.iter().map(|r| enc.frame(r)).collect();
    let garbage: Vec<u8> = vec![0x55, 0xFA, 0x00, 0x13, 0xFA, 0xFF, 0x36, 0xF0, 0x01, 0x02];
    let mut corrupted = frames[200].clone();
    corrupted[30] ^= 0x08;

    let domain = unique_domain("livepty");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let (mut master, _slave, path) = pty();
    let out_s = out.path().display().to_string();
    let mut args: Vec<String> = [
        "run",
        "--serial",
        &path,
        "--protocol",
        "xsens",
        "--baud",
        "921600",
        "--rate-hz",
        "100",
        "--stop-after",
        "20",
        "--out",
        &out_s,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.extend(site_args());
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut p = Proc::spawn("ins", ins(&domain, &args));
    wait_driver_running(&domain, Duration::from_secs(60));
    let mut stream = Vec::new();
    for (k, f) in frames.iter().enumerate() {
        let mut piece = Vec::new();
        match k {
            100 => piece.extend_from_slice(&garbage),
            // A corrupted copy before the real frame: nothing is lost.
            200 => piece.extend_from_slice(&corrupted),
            _ => {}
        }
        piece.extend_from_slice(f);
        if k == 300 {
            // Split across two writes (and reads).
            let (a, b) = piece.split_at(17);
            master.write_all(a).unwrap();
            master.flush().unwrap();
            std::thread::sleep(Duration::from_millis(30));
            master.write_all(b).unwrap();
        } else {
            master.write_all(&piece).unwrap();
        }
        stream.extend(piece);
        if k % 4 == 0 {
            // About 400 frames/s: four times the sensor's rate.
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    let (status, lines) = p.wait_exit(LONG);
    assert!(status.success(), "ins failed ({status}): {lines:?}");
    let summary = read_summary(out.path());
    let input = &summary["input"];
    assert_eq!(input["frames"], n, "{summary}");
    // The garbage holds a false frame start (FA FF 36, length 240) whose checksum fails too.
    assert_eq!(input["checksum_errors"], 2, "{input}");
    assert_eq!(input["resyncs"], 2, "{input}");
    assert_eq!(
        input["bytes_skipped"],
        (garbage.len() + corrupted.len()) as u64,
        "{input}"
    );
    assert_eq!(input["gaps"], 0, "{input}");
    assert_eq!(summary["samples"]["lost"], 0, "{summary}");
    assert_eq!(summary["samples"]["read"], n, "{summary}");
    assert_clean(&domain);

    // The same samples (decoded from the same bytes) replayed from a file.
    let decoded = decode(&stream, rate);
    assert_eq!(decoded.len() as u64, n);
    let csv = out.path().join("samples.csv");
    let mut w = ImuCsvWriter::create(&csv).unwrap();
    for r in &decoded {
        w.write(r).unwrap();
    }
    w.finish().unwrap();
    let domain2 = unique_domain("livereplay");
    let _g2 = DomainGuard(domain2.clone());
    let out2 = tempfile::tempdir().unwrap();
    let (csv_s, out2_s) = (csv.display().to_string(), out2.path().display().to_string());
    let mut args: Vec<String> = ["run", "--imu", &csv_s, "--out", &out2_s]
        .iter()
        .map(|s| s.to_string())
        .collect();
    args.extend(site_args());
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    run_ok(&domain2, &args);

    let live = rows(&out.path().join("solution.csv"));
    let replay = rows(&out2.path().join("solution.csv"));
    assert!(
        live.iter().all(|r| r.len() == 12 && r[11] == "ok"),
        "{:?}",
        live[0]
    );
    assert_same_rows(&live, &replay);
    // It navigated: 7.5 m/s after the acceleration, a 40° turn.
    let last = live.last().unwrap();
    let speed = (last[4].parse::<f64>().unwrap()).hypot(last[5].parse::<f64>().unwrap());
    assert!((speed - 7.5).abs() < 0.01, "{speed}");
    let heading: f64 = last[9].parse().unwrap();
    assert!((heading - (HEADING_DEG + 40.0)).abs() < 0.01, "{heading}");
}

/// A UDP port free on the loopback now.
/// A run on live UDP input, its driver streaming: the frames of `n` samples at `rate` Hz of a
/// road drive for the test to send, the run's domain, output folder and address.
struct LiveUdp {
    frames: Vec<Vec<u8>>,
    domain: ins_runtime::Domain,
    _guard: DomainGuard,
    out: tempfile::TempDir,
    addr: String,
    p: Proc,
}

impl LiveUdp {
    fn start(name: &str, rate: f64, n: u64) -> LiveUdp {
        let recs = drive(rate, n);
        let mut enc = Encoder::new(Format::Float32, Mount::default(), rate);
        let frames: Vec<Vec<u8>> = recs.iter().map(|r| enc.frame(r)).collect();
        let domain = unique_domain(name);
        let guard = DomainGuard(domain.clone());
        let out = tempfile::tempdir().unwrap();
        let addr = format!("127.0.0.1:{}", free_udp_port());
        let out_s = out.path().display().to_string();
        let rate_s = format!("{rate}");
        let mut args: Vec<String> = [
            "run",
            "--udp",
            &addr,
            "--protocol",
            "xsens",
            "--rate-hz",
            &rate_s,
            "--out",
            &out_s,
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        args.extend(site_args());
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let p = Proc::spawn("ins", ins(&domain, &args));
        wait_driver_running(&domain, Duration::from_secs(60));
        LiveUdp {
            frames,
            domain,
            _guard: guard,
            out,
            addr,
            p,
        }
    }
}

fn free_udp_port() -> u16 {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.local_addr().unwrap().port()
}

#[test]
fn udp_gaps_are_counted_bridged_flagged_and_lost_and_sigint_ends_the_run() {
    let rate = 200.0;
    let n = 1600u64;
    let recs = drive(rate, n);
    let mut enc = Encoder::new(Format::Float64, Mount::default(), rate);
    let frames: Vec<Vec<u8>> = recs.iter().map(|r| enc.frame(r)).collect();
    let garbage = vec![0xFA, 0x01, 0x02, 0x03, 0x04];
    let (bad_at, dropped_at, split_at) = (500usize, 800usize, 1000usize);
    let mut bad = frames[bad_at].clone();
    bad[12] ^= 0x01;

    let domain = unique_domain("liveudp");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let port = free_udp_port();
    let addr = format!("127.0.0.1:{port}");
    let out_s = out.path().display().to_string();
    let mut args: Vec<String> = [
        "run",
        "--udp",
        &addr,
        "--protocol",
        "xsens",
        "--rate-hz",
        "200",
        "--out",
        &out_s,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.extend(site_args());
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut p = Proc::spawn("ins", ins(&domain, &args));
    wait_driver_running(&domain, Duration::from_secs(60));
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    for (k, f) in frames.iter().enumerate() {
        match k {
            300 => {
                tx.send_to(&garbage, &addr).unwrap();
                tx.send_to(f, &addr).unwrap();
            }
            k if k == bad_at => {
                tx.send_to(&bad, &addr).unwrap();
            }
            k if k == dropped_at => {}
            k if k == split_at => {
                tx.send_to(&f[..20], &addr).unwrap();
                tx.send_to(&f[20..], &addr).unwrap();
            }
            _ => {
                tx.send_to(f, &addr).unwrap();
            }
        }
        // About 400 frames/s, twice the sensor's rate: a queue of 512 samples then covers
        // a consumer held up for a second on a busy machine.
        std::thread::sleep(Duration::from_micros(2500));
    }
    // Let the last frames through, then stop the run as a user would.
    std::thread::sleep(Duration::from_millis(300));
    p.signal(libc::SIGINT);
    let (status, lines) = p.wait_exit(LONG);
    // Two samples never came: the run completed, lost them, and says so (status 3).
    assert_eq!(status.code(), Some(3), "{lines:?}");
    let summary = read_summary(out.path());
    let input = &summary["input"];
    assert_eq!(input["frames"], n - 2, "{summary}");
    assert_eq!(input["checksum_errors"], 1, "{input}");
    assert_eq!(input["resyncs"], 2, "{input}");
    assert_eq!(
        input["bytes_skipped"],
        (garbage.len() + bad.len()) as u64,
        "{input}"
    );
    assert_eq!(input["gaps"], 2, "{input}");
    assert_eq!(summary["samples"]["lost"], 2, "{summary}");
    assert_eq!(summary["samples"]["read"], n, "{summary}");
    let holes = summary["samples"]["holes"].to_string();
    assert!(
        holes.contains(&format!("{bad_at}")) && holes.contains(&format!("{dropped_at}")),
        "{holes}"
    );
    assert_eq!(summary["gaps_bridged"]["solutions"], 2, "{summary}");
    assert_eq!(summary["gaps_bridged"]["samples"], 2, "{summary}");
    let sol = rows(&out.path().join("solution.csv"));
    let flagged: Vec<&str> = sol
        .iter()
        .filter(|r| r[11] != "ok")
        .map(|r| r[0].as_str())
        .collect();
    assert_eq!(flagged.len(), 2, "{flagged:?}");
    assert!(
        sol.iter()
            .filter(|r| r[11] != "ok")
            .all(|r| r[11] == "gap_bridged|input_degraded")
    );
    // The rows go on to the last sample.
    let last = sol.last().unwrap();
    let t_end: f64 = last[0].parse().unwrap();
    assert!((t_end - n as f64 / rate).abs() < 1e-6, "{t_end}");
    assert_clean(&domain);
}

/// CPU time (user + system) of a process so far [s].
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    // Fields 14 and 15 (utime, stime) are the 12th and 13th after the name.
    let ticks: f64 = f.get(11..13).map_or(0.0, |v| {
        v.iter().filter_map(|x| x.parse::<f64>().ok()).sum()
    });
    // SAFETY: sysconf has no preconditions.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

/// The figures of the closing note: a 400 Hz MTi over UDP in real time for 30 s:
/// the CPU of every process over 20 s of steady state, and the latency from a frame's arrival
/// to its navigation solution. `cargo test --release -p ins-supervisor --test live -- --ignored
/// --nocapture`.
#[test]
#[ignore = "a 30 s measurement"]
fn measure_400_hz_live_input() {
    let rate = 400.0;
    let n = 12_000u64;
    let LiveUdp {
        frames,
        domain,
        _guard,
        out,
        addr,
        mut p,
    } = LiveUdp::start("live400", rate, n);
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let start = Instant::now();
    let mut pids: Vec<(u32, String)> = Vec::new();
    let mut first: Vec<f64> = Vec::new();
    let mut window = (Instant::now(), Instant::now());
    for (k, f) in frames.iter().enumerate() {
        let due = start + Duration::from_secs_f64(k as f64 / rate);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        tx.send_to(f, &addr).unwrap();
        if k == 2000 {
            pids = ins_system_tests::processes_in_domain(&domain)
                .into_iter()
                .map(|(pid, a)| (pid, a[0].rsplit('/').next().unwrap().to_string()))
                .collect();
            pids.push((p.pid(), "ins".into()));
            first = pids.iter().map(|(pid, _)| cpu_s(*pid)).collect();
            window.0 = Instant::now();
        }
        if k == 10_000 {
            window.1 = Instant::now();
            let wall = window.1.duration_since(window.0).as_secs_f64();
            let mut total = 0.0;
            for ((pid, name), c0) in pids.iter().zip(&first) {
                let pct = (cpu_s(*pid) - c0) / wall * 100.0;
                total += pct;
                println!("cpu {name:<16} {pct:5.1} % of a core");
            }
            println!("cpu total            {total:5.1} % of a core (over {wall:.1} s at 400 Hz)");
        }
    }
    std::thread::sleep(Duration::from_millis(200));
    p.signal(libc::SIGINT);
    let (status, lines) = p.wait_exit(LONG);
    assert!(status.success(), "{lines:?}");
    let summary = read_summary(out.path());
    println!(
        "latency frame arrival -> navigation solution: p50 {} us, p99 {} us; input {}",
        summary["health"]["latency_p50_us"], summary["health"]["latency_p99_us"], summary["input"]
    );
    assert_eq!(summary["input"]["frames"], n);
}

#[test]
fn a_killed_live_driver_is_restarted_and_what_came_meanwhile_is_lost_and_counted() {
    let rate = 200.0;
    let n = 1600u64;
    let LiveUdp {
        frames,
        domain,
        _guard,
        out,
        addr,
        mut p,
    } = LiveUdp::start("livekill", rate, n);
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let start = Instant::now();
    for (k, f) in frames.iter().enumerate() {
        // Real time: the sensor does not wait for a driver.
        let due = start + Duration::from_secs_f64(k as f64 / rate);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        // While no driver listens the datagrams are dropped (an error is possible too).
        let _ = tx.send_to(f, &addr);
        if k == 500 {
            let pid = stage_pid(&domain, "driver").expect("a driver");
            // SAFETY: kill(2) on the driver of this test's domain.
            unsafe {
                libc::kill(pid as i32, libc::SIGKILL);
            }
        }
    }
    std::thread::sleep(Duration::from_millis(300));
    p.signal(libc::SIGINT);
    let (status, lines) = p.wait_exit(LONG);
    assert_eq!(status.code(), Some(3), "{lines:?}");
    let summary = read_summary(out.path());
    assert!(
        summary["stages"]["driver"]["restarts"].as_u64().unwrap() >= 1,
        "{summary}"
    );
    let samples = &summary["samples"];
    // The successor numbers its samples by the sensor's counter: the last one is n − 1.
    assert_eq!(samples["read"], n, "{summary}");
    let lost = samples["lost"].as_u64().unwrap();
    assert!(lost > 0, "{summary}");
    assert_eq!(
        samples["processed"].as_u64().unwrap() + lost,
        n,
        "{summary}"
    );
    // The decoder's gaps count the samples since the predecessor's checkpoint: at least the
    // ones nobody published.
    assert!(
        summary["input"]["gaps"].as_u64().unwrap() >= lost,
        "{summary}"
    );
    assert!(
        summary["gaps_bridged"]["solutions"].as_u64().unwrap() >= 1,
        "{summary}"
    );
    assert_clean(&domain);
}

#[test]
fn a_stopped_consumer_never_holds_the_sensor_up() {
    let rate = 200.0;
    let n = 2000u64;
    let LiveUdp {
        frames,
        domain,
        _guard,
        out,
        addr,
        mut p,
    } = LiveUdp::start("livestop", rate, n);
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let start = Instant::now();
    let mut stopped = None;
    for (k, f) in frames.iter().enumerate() {
        let due = start + Duration::from_secs_f64(k as f64 / rate);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        tx.send_to(f, &addr).unwrap();
        if k == 400 {
            // The calibration stage, the driver's consumer, stops (its queue of 512 fills in
            // 2.6 s); the supervisor finds it stale and restarts it.
            let pid = stage_pid(&domain, "calibration").expect("calibration");
            // SAFETY: kill(2) on a stage of this test's domain.
            unsafe {
                libc::kill(pid as i32, libc::SIGSTOP);
            }
            stopped = Some(pid);
        }
    }
    std::thread::sleep(Duration::from_millis(300));
    p.signal(libc::SIGINT);
    let (status, lines) = p.wait_exit(LONG);
    if let Some(pid) = stopped {
        // SAFETY: as above (it may be gone: killed by the supervisor).
        unsafe {
            libc::kill(pid as i32, libc::SIGCONT);
        }
    }
    let summary = read_summary(out.path());
    // The driver read every frame in time. The restarted consumer takes what it missed from
    // the driver's resend history; only if its restart took longer than its queue lasts
    // (a loaded machine) are deliveries to it dropped: then counted, attributed to it, and
    // the exit status says so — never a silent hole.
    let lost = summary["samples"]["lost"].as_u64().unwrap();
    if lost == 0 {
        assert!(status.success(), "{lines:?}");
    } else {
        assert_eq!(status.code(), Some(3), "{lines:?}");
        assert_eq!(
            summary["stages"]["calibration"]["lost"]["total"].as_u64(),
            Some(lost),
            "{summary}"
        );
    }
    assert_eq!(summary["input"]["frames"], n, "{summary}");
    assert_eq!(summary["input"]["gaps"], 0, "{summary}");
    assert!(
        summary["stages"]["calibration"]["restarts"]
            .as_u64()
            .unwrap()
            >= 1,
        "{summary}"
    );
    assert_eq!(summary["samples"]["read"], n, "{summary}");
    assert_clean(&domain);
}

/// The driver's input report of the run in `domain` (`ins-driver --input-report`), once it
/// satisfies `pred`: polled (bounded) while the run goes on.
fn wait_report(
    domain: &ins_runtime::Domain,
    timeout: Duration,
    what: &str,
    pred: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let path = std::env::temp_dir().join(format!("ins-{}-input.json", domain.as_str()));
    let deadline = Instant::now() + timeout;
    let mut last = serde_json::Value::Null;
    while Instant::now() < deadline {
        if let Some(r) = std::fs::read_to_string(&path)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        {
            if pred(&r) {
                return r;
            }
            last = r;
        }
        // Bounded poll of a file the driver rewrites every second and at every checkpoint.
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("the input report never showed {what} within {timeout:?}: {last}");
}

/// Writes `frames` into the pty's master at about four times a 100 Hz sensor's rate.
fn feed(master: &mut std::fs::File, frames: &[Vec<u8>]) {
    for (k, f) in frames.iter().enumerate() {
        master.write_all(f).unwrap();
        if k % 4 == 3 {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    master.flush().unwrap();
}

/// `ins run` on the serial device `path` (a 100 Hz MTi), with `extra` options.
fn start_serial(domain: &ins_runtime::Domain, path: &str, out: &Path, extra: &[&str]) -> Proc {
    let out_s = out.display().to_string();
    let mut args: Vec<String> = [
        "run",
        "--serial",
        path,
        "--protocol",
        "xsens",
        "--baud",
        "921600",
        "--rate-hz",
        "100",
        "--out",
        &out_s,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.extend(extra.iter().map(|s| s.to_string()));
    args.extend(site_args());
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let p = Proc::spawn("ins", ins(domain, &args));
    wait_driver_running(domain, Duration::from_secs(60));
    p
}

/// Points the symlink `link` at `target` at once (as udev names a device that came back).
fn point(link: &Path, target: &str) {
    let tmp = link.with_extension("new");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp).unwrap();
    std::fs::rename(&tmp, link).unwrap();
}

#[test]
fn a_lost_serial_device_is_reopened_at_its_path_and_the_run_goes_on_counting_the_losses() {
    let rate = 100.0;
    let n = 1500u64;
    let (before, after) = (600usize, 800usize); // 200 samples sent while unplugged
    let recs = drive(rate, n);
    let mut enc = Encoder::new(Format::Float32, Mount::default(), rate);
    let frames: Vec<Vec<u8>> = recs.iter().map(|r| enc.frame(r)).collect();
    let domain = unique_domain("livelost");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let dev = tempfile::tempdir().unwrap();
    let link = dev.path().join("ttyMTi");
    let (mut master, slave, name) = pty();
    point(&link, &name);
    let mut p = start_serial(&domain, link.to_str().unwrap(), out.path(), &[]);
    feed(&mut master, &frames[..before]);
    wait_report(&domain, Duration::from_secs(30), "the first frames", |r| {
        r["frames"] == before as u64
    });
    // Unplugged: the far end of the line closes.
    drop(master);
    drop(slave);
    let lost_at = Instant::now();
    let r = wait_report(&domain, Duration::from_secs(10), "the loss", |r| {
        r["device_lost"] == 1 && r["reopen_attempts"].as_u64() >= Some(4)
    });
    assert_eq!(r["outages"][0]["ongoing"], true, "{r}");
    // Plugged in again: a new device under the same name.
    let (mut master, _slave, name) = pty();
    point(&link, &name);
    let back_at = Instant::now();
    feed(&mut master, &frames[after..]);
    let expected = (before + frames.len() - after) as u64;
    let r = wait_report(&domain, Duration::from_secs(30), "every frame", |r| {
        r["frames"] == expected
    });
    let away = back_at.duration_since(lost_at).as_secs_f64();
    let outage_s = r["outages"][0]["for_s"].as_f64().unwrap();
    eprintln!(
        "device away {away:.3} s in the test; outage to the first sample {outage_s:.3} s \
         (reopened {:.3} s after the device came back); {r}",
        outage_s - away
    );
    p.signal(libc::SIGTERM);
    let (status, lines) = p.wait_exit(LONG);
    // Samples were lost on the way: status 3, not an input error.
    assert_eq!(status.code(), Some(3), "{lines:?}");
    let summary = read_summary(out.path());
    let input = &summary["input"];
    let missed = (after - before) as u64;
    assert_eq!(input["device_lost"], 1, "{input}");
    assert_eq!(input["pauses"], 0, "{input}");
    assert_eq!(input["gaps"], missed, "{input}");
    let outage = &input["outages"][0];
    assert_eq!(outage["kind"], "lost", "{outage}");
    assert!(
        outage["error"].as_str().is_some_and(|e| !e.is_empty()),
        "{outage}"
    );
    assert_eq!(outage["samples_lost"], missed, "{outage}");
    assert_eq!(outage["ongoing"], false, "{outage}");
    assert!(outage["reopen_attempts"].as_u64().unwrap() >= 4, "{outage}");
    assert!((outage["after_t_s"].as_f64().unwrap() - before as f64 / rate).abs() < 1e-6);
    // The reopen attempts come at most 2 s apart.
    assert!(outage_s < away + 2.0 + 1.0, "{outage}");
    assert_eq!(summary["samples"]["lost"], missed, "{summary}");
    assert_eq!(summary["samples"]["read"], n, "{summary}");
    assert_eq!(summary["gaps_bridged"]["solutions"], 1, "{summary}");
    assert_eq!(summary["gaps_bridged"]["samples"], missed, "{summary}");
    assert!(
        lines
            .iter()
            .any(|l| l.contains("was lost") && l.contains("ttyMTi")),
        "{lines:?}"
    );
    // The navigation covers the time after: the gap bridged, then every sample to the last.
    let sol = rows(&out.path().join("solution.csv"));
    let flagged: Vec<&Vec<String>> = sol.iter().filter(|r| r[11] != "ok").collect();
    assert_eq!(flagged.len(), 1, "{flagged:?}");
    assert_eq!(flagged[0][11], "gap_bridged|input_degraded");
    let t_end: f64 = sol.last().unwrap()[0].parse().unwrap();
    assert!((t_end - n as f64 / rate).abs() < 1e-6, "{t_end}");
    // The health went degraded while the device was away, never to a fault.
    let health = rows(&out.path().join("health.csv"));
    assert!(health.iter().any(|r| r[9] == "degraded"), "{health:?}");
    assert!(health.iter().all(|r| r[9] != "fault"), "{health:?}");
    assert_clean(&domain);
}

#[test]
fn a_run_stopped_while_its_device_is_away_exits_3_and_says_how_long_it_was_away() {
    let rate = 100.0;
    let recs = drive(rate, 300);
    let mut enc = Encoder::new(Format::Float32, Mount::default(), rate);
    let frames: Vec<Vec<u8>> = recs.iter().map(|r| enc.frame(r)).collect();
    let domain = unique_domain("liveaway");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let (mut master, slave, name) = pty();
    let mut p = start_serial(&domain, &name, out.path(), &[]);
    feed(&mut master, &frames);
    wait_report(&domain, Duration::from_secs(30), "the frames", |r| {
        r["frames"] == 300
    });
    drop(master);
    drop(slave);
    wait_report(&domain, Duration::from_secs(10), "the loss", |r| {
        r["device_lost"] == 1 && r["reopen_attempts"].as_u64() >= Some(2)
    });
    p.signal(libc::SIGTERM);
    let (status, lines) = p.wait_exit(LONG);
    assert_eq!(status.code(), Some(3), "{lines:?}");
    let summary = read_summary(out.path());
    let outage = &summary["input"]["outages"][0];
    assert_eq!(outage["ongoing"], true, "{outage}");
    assert!(outage["for_s"].as_f64().unwrap() > 0.1, "{outage}");
    // What the sensor sent since its last sample, at its rate: lost.
    let missed = outage["samples_lost"].as_u64().unwrap();
    assert!(missed >= 10, "{outage}");
    assert_eq!(summary["samples"]["lost"], missed, "{summary}");
    assert_eq!(summary["samples"]["read"], 300 + missed, "{summary}");
    assert!(summary["input_error"].is_null(), "{summary}");
    assert!(
        lines.iter().any(|l| l.contains("until the run stopped")),
        "{lines:?}"
    );
    assert_clean(&domain);
}

#[test]
fn a_live_stream_that_pauses_is_waited_for_degraded_and_the_run_ends_normally() {
    use ins_messages::topics::HealthTopic;
    use ins_messages::{HEALTH_DEGRADED, HEALTH_FAULT, HEALTH_OK, PROBLEM_IMU_STOPPED};
    let rate = 100.0;
    let n = 1201u64; // --stop-after 12 ends on the last
    let at = 500usize;
    let recs = drive(rate, n);
    let mut enc = Encoder::new(Format::Float32, Mount::default(), rate);
    let frames: Vec<Vec<u8>> = recs.iter().map(|r| enc.frame(r)).collect();
    let domain = unique_domain("livepause");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let (mut master, _slave, name) = pty();
    let mut p = start_serial(&domain, &name, out.path(), &["--stop-after", "12"]);
    let opts =
        ins_runtime::StageOptions::new(ins_messages::StageId::Tool, "test-health", domain.clone());
    let watcher = ins_runtime::Stage::new(opts).unwrap();
    let health = watcher.subscriber::<HealthTopic>().unwrap();
    health.connect(Duration::from_secs(30)).unwrap();
    feed(&mut master, &frames[..at]);
    wait_report(&domain, Duration::from_secs(30), "the first frames", |r| {
        r["frames"] == at as u64
    });
    // The sensor sends nothing for 5 s (the launch file's imu_stopped_ms is 2 s).
    let pause = Instant::now() + Duration::from_secs(5);
    let mut levels = Vec::new();
    while Instant::now() < pause {
        if let Some(hs) = health.receive_timeout(Duration::from_millis(100)).unwrap() {
            levels.push((hs.level, hs.problems));
        }
    }
    assert!(
        levels
            .iter()
            .any(|(l, p)| *l == HEALTH_DEGRADED && p & PROBLEM_IMU_STOPPED != 0),
        "{levels:?}"
    );
    assert!(levels.iter().all(|(l, _)| *l != HEALTH_FAULT), "{levels:?}");
    let r = wait_report(&domain, Duration::from_secs(5), "the pause", |r| {
        r["pauses"] == 1
    });
    assert_eq!(r["outages"][0]["kind"], "paused", "{r}");
    feed(&mut master, &frames[at..]);
    // Samples flow again: the health recovers.
    let deadline = Instant::now() + Duration::from_secs(10);
    let recovered = loop {
        assert!(Instant::now() < deadline, "no ok status after the pause");
        match health.receive_timeout(Duration::from_millis(100)).unwrap() {
            Some(hs) if hs.problems & PROBLEM_IMU_STOPPED == 0 => break hs,
            _ => {}
        }
    };
    assert_eq!(recovered.level, HEALTH_OK, "{:#x}", recovered.problems);
    drop(health);
    drop(watcher);
    let (status, lines) = p.wait_exit(LONG);
    assert!(status.success(), "ins failed ({status}): {lines:?}");
    let summary = read_summary(out.path());
    let input = &summary["input"];
    assert_eq!(
        (input["pauses"].as_u64(), input["device_lost"].as_u64()),
        (Some(1), Some(0))
    );
    let outage = &input["outages"][0];
    assert!(outage["for_s"].as_f64().unwrap() >= 4.9, "{outage}");
    assert_eq!(outage["samples_lost"], 0, "{outage}");
    assert_eq!(outage["ongoing"], false, "{outage}");
    assert_eq!(summary["samples"]["lost"], 0, "{summary}");
    assert_eq!(summary["samples"]["read"], n, "{summary}");
    let sol = rows(&out.path().join("solution.csv"));
    assert!(sol.iter().all(|r| r[11] == "ok"), "{:?}", sol[0]);
    let t_end: f64 = sol.last().unwrap()[0].parse().unwrap();
    assert!((t_end - n as f64 / rate).abs() < 1e-6, "{t_end}");
    assert_clean(&domain);
}
