//! The `ins-alignment` process over real shared memory: a test-side feeder publishes simulated
//! navigation-grade stationary data, a test-side supervisor answers the checkpoints (coarse
//! 10 s → fine 60 s → gyrocompassing until 300 s → navigate), and the final report must meet
//! the limits of `ALGORITHMS.md` plus the noise term derived in `common`.

mod common;

use std::process::Command;
use std::time::{Duration, Instant};

use common::{limits, simulate, tilt_error};
use ins_alignment::{AlignmentConfig, Site};
use ins_driver::sensor::Grade;
use ins_messages::topics::{AlignmentTopic, CorrectedImuTopic, HeartbeatTopic, ModeCommandTopic};
use ins_messages::{
    ALIGN_CHECKPOINT, AlignmentState, CorrectedImu, HEADER_END_OF_STREAM, Header, Mode,
    ModeCommand, StageId, StageState,
};
use ins_navmath::rotation::{Euler, wrap_pi};
use ins_runtime::{Output, Stage, StageOptions};
use ins_system_tests::{DomainGuard, Proc, unique_domain};

/// The test supervisor's schedule on report time since the first sample.
fn answer(r: &AlignmentState, t0_ns: i64) -> Mode {
    let t = (r.header.sensor_time_ns - t0_ns) as f64 * 1e-9;
    match Mode::from_wire(r.phase).expect("phase") {
        Mode::CoarseLeveling if t >= 10.0 => Mode::FineLeveling,
        Mode::FineLeveling if t >= 70.0 => Mode::Gyrocompassing,
        Mode::Gyrocompassing if t >= 300.0 => Mode::Navigate,
        m => m,
    }
}

/// The test side of the protocol: answers every checkpoint by [`answer`].
struct Supervisor {
    modes: Output<ModeCommandTopic>,
    t0_ns: i64,
    command_id: u64,
    /// (checkpoint imu_seq, its phase, the answer).
    checkpoints: Vec<(u64, u32, Mode)>,
    last_aligned: Option<AlignmentState>,
    eos: Option<AlignmentState>,
    reported: u64,
}

impl Supervisor {
    fn send(&mut self, mode: Mode, imu_seq: u64) {
        self.command_id += 1;
        self.modes
            .publish(ModeCommand {
                header: Header {
                    imu_seq,
                    ..Header::default()
                },
                command_id: self.command_id,
                mode: mode as u32,
                ..ModeCommand::default()
            })
            .unwrap();
    }

    fn handle(&mut self, r: AlignmentState) {
        if r.header.is_end_of_stream() {
            self.eos = Some(r);
            return;
        }
        self.reported += 1;
        if r.flags & ALIGN_CHECKPOINT != 0 {
            let m = answer(&r, self.t0_ns);
            self.checkpoints.push((r.header.imu_seq, r.phase, m));
            if m == Mode::Navigate {
                self.last_aligned = Some(r);
            }
            self.send(m, r.header.imu_seq + 1);
        }
    }
}

#[test]
fn supervised_alignment_over_shared_memory_meets_the_limits() {
    let domain = unique_domain("alignproc");
    let _guard = DomainGuard(domain.clone());
    let site = Site::from_degrees(45.0, 7.0, 250.0);
    let truth = Euler::from_degrees(1.5, -2.5, 123.0);
    let duration = 305.0;
    let sim = simulate(Grade::Navigation, 21, site, truth, duration);

    let stage = Stage::new(StageOptions::new(StageId::Tool, "feeder", domain.clone())).unwrap();
    let corrected = stage.publisher::<CorrectedImuTopic>().unwrap();
    let modes = stage.publisher::<ModeCommandTopic>().unwrap();
    let reports = stage.subscriber::<AlignmentTopic>().unwrap();
    let beats = stage.subscriber::<HeartbeatTopic>().unwrap();

    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ins-alignment"));
    cmd.args(["--domain", domain.as_str(), "--instance", "align"])
        .args(["--lat", "45", "--lon", "7", "--height", "250"])
        .args(["--heartbeat-ms", "50", "--checkpoint-s", "1"]);
    let mut proc = Proc::spawn("ins-alignment", cmd);

    // Handshake: the stage reports Ready once connected to both inputs (and Running right
    // after: the heartbeat thread may report either first).
    reports.connect(Duration::from_secs(30)).unwrap();
    beats.connect(Duration::from_secs(30)).unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        assert!(
            Instant::now() < deadline,
            "ins-alignment never reported ready"
        );
        if let Some(hb) = beats.receive_timeout(Duration::from_millis(100)).unwrap()
            && hb.instance_name() == "align"
            && matches!(
                StageState::from_wire(hb.state),
                Some(StageState::Ready | StageState::Running)
            )
        {
            break;
        }
    }

    let t0_ns = sim.samples[0].t_ns;
    let n = sim.samples.len() as u64;
    let mut sup = Supervisor {
        modes,
        t0_ns,
        command_id: 0,
        checkpoints: Vec::new(),
        last_aligned: None,
        eos: None,
        reported: 0,
    };
    sup.send(Mode::CoarseLeveling, 0);
    for s in &sim.samples {
        corrected
            .publish(CorrectedImu {
                header: Header {
                    imu_seq: s.seq,
                    sensor_time_ns: s.t_ns,
                    origin_mono_ns: ins_runtime::mono_ns(),
                    ..Header::default()
                },
                dtheta: s.dtheta,
                dv: s.dv,
                dt: s.dt,
                status: s.status as u32,
                ..CorrectedImu::default()
            })
            .unwrap();
        while let Some(r) = reports.receive().unwrap() {
            sup.handle(r);
        }
    }
    corrected
        .publish(CorrectedImu {
            header: Header {
                imu_seq: n,
                sensor_time_ns: sim.samples.last().unwrap().t_ns,
                flags: HEADER_END_OF_STREAM,
                ..Header::default()
            },
            ..CorrectedImu::default()
        })
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(60);
    while sup.eos.is_none() {
        assert!(Instant::now() < deadline, "no end-of-stream report");
        if let Some(r) = reports.receive_timeout(Duration::from_millis(100)).unwrap() {
            sup.handle(r);
        }
    }
    let (status, _) = proc.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "exit {status:?}");

    // Every sample up to the Navigate checkpoint was reported, checkpoints every 100 samples.
    let Supervisor {
        checkpoints,
        last_aligned,
        eos,
        reported,
        ..
    } = sup;
    let last = last_aligned.expect("no navigate checkpoint");
    assert_eq!(reported, last.header.imu_seq + 1);
    assert_eq!(checkpoints.len(), 300);
    for (j, (seq, _, _)) in checkpoints.iter().enumerate() {
        assert_eq!(*seq, (j as u64 + 1) * 100);
    }
    // The phases follow the answers exactly at the samples after the checkpoints.
    let switches: Vec<(u64, u32)> = checkpoints
        .windows(2)
        .filter(|w| w[0].1 != w[1].1)
        .map(|w| (w[0].0, w[1].1))
        .collect();
    assert_eq!(
        switches,
        vec![
            (1000, Mode::FineLeveling as u32),
            (7000, Mode::Gyrocompassing as u32)
        ]
    );
    let eos = eos.unwrap();
    assert_eq!(eos.header.imu_seq, n);
    assert_eq!(eos.euler, last.euler, "the final report carries the result");

    let est = Euler::new(last.euler[0], last.euler[1], last.euler[2]);
    let lim = limits(&sim, &site, &AlignmentConfig::default(), 60.0, 230.0);
    let tilt = tilt_error(&est, &truth);
    let head = wrap_pi(est.heading - truth.heading).abs();
    println!(
        "tilt {:.2}\" (limit {:.2}\", noise {:.2}\"), heading {:.4}° (limit {:.4}°, noise {:.4}°), 1σ {:.4}°",
        tilt.to_degrees() * 3600.0,
        lim.tilt().to_degrees() * 3600.0,
        lim.tilt_noise.to_degrees() * 3600.0,
        head.to_degrees(),
        lim.heading().to_degrees(),
        lim.heading_noise.to_degrees(),
        last.sigma[2].to_degrees()
    );
    assert!(tilt <= lim.tilt());
    assert!(head <= lim.heading());
}

#[test]
fn bad_arguments_exit_2_and_a_missing_upstream_exits_1() {
    let exe = env!("CARGO_BIN_EXE_ins-alignment");
    let domain = unique_domain("alignargs");
    let _guard = DomainGuard(domain.clone());
    for bad in [
        vec!["--lat", "95"],
        vec!["--lat", "45", "--aligner", "nonsense"],
        vec!["--lat", "45", "--checkpoint-s", "0"],
        vec!["--lat", "45", "--grade", "consumer"],
    ] {
        let out = Command::new(exe)
            .args(&bad)
            .args(["--domain", domain.as_str()])
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{bad:?}");
    }
    // No calibration stage publishes: the connect times out with a message naming the input.
    let mut cmd = Command::new(exe);
    cmd.args(["--domain", domain.as_str(), "--lat", "-30"])
        .args(["--connect-timeout-s", "0.3"])
        .stderr(std::process::Stdio::piped());
    let out = cmd.output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("imu/corrected"), "{err}");
}
