//! Recovery of the `ins-alignment` process over real shared memory: the stage is SIGKILLed
//! three times (in fine leveling, in gyrocompassing, after the alignment ended) and restarted
//! each time with `--restore` from its latest checkpoint, the way the supervisor does; the
//! reports the test-side supervisor takes must be those of an uninterrupted run, bit for bit,
//! numbered without a gap.

mod common;

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use common::simulate;
use ins_alignment::logic::{AlignmentLogic, Taken};
use ins_alignment::sequencer::Sequencer;
use ins_alignment::{AlignmentConfig, AnyAligner, Site};
use ins_driver::sensor::Grade;
use ins_messages::topics::{
    AlignmentTopic, CheckpointTopic, CorrectedImuTopic, HeartbeatTopic, ModeCommandTopic,
};
use ins_messages::{
    ALIGN_CHECKPOINT, AlignmentState, Checkpoint, CorrectedImu, HEADER_CUT, HEADER_END_OF_STREAM,
    Header, Mode, ModeCommand, StageId, StageState,
};
use ins_navmath::rotation::Euler;
use ins_runtime::{Input, Output, Stage, StageOptions};
use ins_system_tests::{DomainGuard, Proc, unique_domain};

/// The test supervisor's schedule on report time since the first sample.
fn answer(r: &AlignmentState, t0_ns: i64) -> Mode {
    let t = (r.header.sensor_time_ns - t0_ns) as f64 * 1e-9;
    match Mode::from_wire(r.phase).expect("phase") {
        Mode::CoarseLeveling if t >= 10.0 => Mode::FineLeveling,
        Mode::FineLeveling if t >= 20.0 => Mode::Gyrocompassing,
        Mode::Gyrocompassing if t >= 30.0 => Mode::Navigate,
        m => m,
    }
}

/// The report fields the stage computes (not those the runtime fills in when publishing).
fn computed(r: &AlignmentState) -> Vec<u64> {
    let h = &r.header;
    let mut v = vec![
        h.imu_seq,
        h.sensor_time_ns as u64,
        h.origin_mono_ns,
        u64::from(h.flags),
        u64::from(r.phase),
        u64::from(r.flags),
        u64::from(r.reason),
    ];
    v.extend(
        r.q_bn
            .iter()
            .chain(&r.euler)
            .chain(&r.sigma)
            .chain([&r.residual_accel, &r.heading_rate, &r.time_in_phase])
            .map(|x| x.to_bits()),
    );
    v
}

/// The uninterrupted stage, without IPC, answered at once.
fn reference(inputs: &[CorrectedImu], site: Site, t0_ns: i64) -> Vec<AlignmentState> {
    let aligner = AnyAligner::by_name("loop", site, AlignmentConfig::default()).unwrap();
    let mut logic = AlignmentLogic::new(aligner, Sequencer::new(1.0).unwrap());
    logic.command(0, Mode::CoarseLeveling as u32);
    let mut out = Vec::new();
    for s in inputs {
        match logic.take(s).taken {
            Taken::Report(r) => {
                out.push(r);
                if r.flags & ALIGN_CHECKPOINT != 0 {
                    logic.command(r.header.imu_seq + 1, answer(&r, t0_ns) as u32);
                }
            }
            Taken::End(r) => {
                out.push(r);
                break;
            }
            Taken::Skipped | Taken::Excluded { .. } => {}
            Taken::Hold => panic!("the reference never waits"),
        }
    }
    out
}

struct Feeder {
    stage: Stage,
    corrected: Output<CorrectedImuTopic>,
    modes: Output<ModeCommandTopic>,
    reports: Input<AlignmentTopic>,
    beats: Input<HeartbeatTopic>,
    checkpoints: Input<CheckpointTopic>,
    t0_ns: i64,
    command_id: u64,
    taken: Vec<AlignmentState>,
    latest: Option<Checkpoint>,
}

impl Feeder {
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

    /// Takes the reports (duplicates are dropped by the input) and answers the checkpoints;
    /// keeps the stage's latest checkpoint; polls the heartbeats (a restarted stage waits for
    /// this consumer to have polled all its inputs).
    fn pump(&mut self) {
        // A new subscriber gets a publisher's history when the publisher next sends or
        // updates its connections: the mode in force and the resend history.
        self.modes.update_connections();
        self.corrected.update_connections();
        while let Some(r) = self.reports.receive().unwrap() {
            self.taken.push(r);
            if r.flags & ALIGN_CHECKPOINT != 0 {
                let m = answer(&r, self.t0_ns);
                self.send(m, r.header.imu_seq + 1);
            }
        }
        while let Some(c) = self.checkpoints.receive().unwrap() {
            if c.instance_name() == "align" {
                self.latest = Some(c);
            }
        }
        while self.beats.receive().unwrap().is_some() {}
    }

    fn ended(&self) -> bool {
        self.taken
            .last()
            .is_some_and(|r| r.header.is_end_of_stream())
    }

    /// Pumps until the instance `align` with process id `pid` reports `Running`.
    fn wait_running(&mut self, pid: u32) {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            assert!(Instant::now() < deadline, "ins-alignment never ran");
            self.pump();
            if let Some(hb) = self
                .beats
                .receive_timeout(Duration::from_millis(20))
                .unwrap()
                && hb.instance_name() == "align"
                && hb.pid == pid
                && hb.state == StageState::Running as u32
            {
                return;
            }
        }
    }
}

fn spawn(domain: &str, restore: Option<&PathBuf>) -> Proc {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ins-alignment"));
    cmd.args(["--domain", domain, "--instance", "align"])
        .args(["--lat", "45", "--lon", "7", "--height", "250"])
        .args(["--heartbeat-ms", "20", "--checkpoint-s", "1"]);
    if let Some(path) = restore {
        cmd.arg("--restore")
            .arg(path)
            .args(["--consumers", "feeder"]);
    }
    Proc::spawn("ins-alignment", cmd)
}

#[test]
fn a_killed_alignment_resumes_from_its_checkpoint_exactly() {
    let domain = unique_domain("alignrec");
    let _guard = DomainGuard(domain.clone());
    let site = Site::from_degrees(45.0, 7.0, 250.0);
    let truth = Euler::from_degrees(1.5, -2.5, 123.0);
    let sim = simulate(Grade::Navigation, 21, site, truth, 35.0);
    let t0_ns = sim.samples[0].t_ns;

    // The corrected stream with the driver's cuts (every second of sample time from the first
    // sample) and its end.
    let mut next_cut = 1;
    let mut inputs: Vec<CorrectedImu> = sim
        .samples
        .iter()
        .map(|s| {
            let since = s.t_ns - t0_ns;
            let cut = since >= next_cut * 1_000_000_000;
            if cut {
                next_cut = since / 1_000_000_000 + 1;
            }
            CorrectedImu {
                header: Header {
                    imu_seq: s.seq,
                    sensor_time_ns: s.t_ns,
                    origin_mono_ns: 7 + s.seq,
                    flags: if cut { HEADER_CUT } else { 0 },
                    ..Header::default()
                },
                dtheta: s.dtheta,
                dv: s.dv,
                dt: s.dt,
                status: s.status as u32,
                ..CorrectedImu::default()
            }
        })
        .collect();
    inputs.push(CorrectedImu {
        header: Header {
            imu_seq: sim.samples.len() as u64,
            sensor_time_ns: sim.samples.last().unwrap().t_ns,
            flags: HEADER_END_OF_STREAM,
            ..Header::default()
        },
        ..CorrectedImu::default()
    });
    assert_eq!(inputs[100].header.flags, HEADER_CUT);
    assert_eq!(inputs[99].header.flags, 0);
    let expected = reference(&inputs, site, t0_ns);

    let stage = Stage::new(StageOptions::new(StageId::Tool, "feeder", domain.clone())).unwrap();
    let mut f = Feeder {
        corrected: stage.publisher().unwrap(),
        modes: stage.publisher().unwrap(),
        reports: stage.subscriber().unwrap(),
        beats: stage.subscriber().unwrap(),
        checkpoints: stage.subscriber().unwrap(),
        stage,
        t0_ns,
        command_id: 0,
        taken: Vec::new(),
        latest: None,
    };
    let mut proc = spawn(domain.as_str(), None);
    f.reports.connect(Duration::from_secs(30)).unwrap();
    f.beats.connect(Duration::from_secs(30)).unwrap();
    f.checkpoints.connect(Duration::from_secs(30)).unwrap();
    f.wait_running(proc.pid());
    f.send(Mode::CoarseLeveling, 0);

    let state_file = std::env::temp_dir().join(format!("{}-align.state", domain.as_str()));
    // Where the stage is killed: in fine leveling once it has caught up with the feeder
    // (40 samples past its last checkpoint), in gyrocompassing wherever it is (usually
    // waiting for the answer to a checkpoint), after the alignment ended once it has
    // checkpointed the last cut.
    let kills = [(1550usize, Some(1545u64)), (2537, None), (3310, None)];
    let mut restores = Vec::new();
    for (i, s) in inputs.iter().enumerate() {
        f.corrected.publish(*s).unwrap();
        f.pump();
        let Some(&(_, caught_up)) = kills.iter().find(|(k, _)| *k == i) else {
            continue;
        };
        let deadline = Instant::now() + Duration::from_secs(30);
        while f.latest.is_none_or(|c| c.header.imu_seq + 300 < i as u64)
            || caught_up.is_some_and(|c| f.taken.last().is_none_or(|r| r.header.imu_seq < c))
        {
            assert!(Instant::now() < deadline, "the stage does not get on");
            f.pump();
            std::thread::sleep(Duration::from_millis(1));
        }
        proc.kill();
        // What the stage published before it died is still delivered; then its node is
        // removed (as the supervisor does before it restarts a stage).
        f.pump();
        let report = ins_runtime::cleanup::cleanup_dead_nodes(&domain).unwrap();
        assert!(report.removed >= 1, "{report:?}");
        let cp = f.latest.unwrap();
        restores.push(cp.header.imu_seq);
        ins_runtime::state_file::write_checkpoint(&state_file, &cp).unwrap();
        proc = spawn(domain.as_str(), Some(&state_file));
        f.wait_running(proc.pid());
    }
    let deadline = Instant::now() + Duration::from_secs(60);
    while !f.ended() {
        assert!(Instant::now() < deadline, "no end-of-stream report");
        f.pump();
        std::thread::sleep(Duration::from_millis(1));
    }
    let (status, _) = proc.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "exit {status:?}");
    let _ = std::fs::remove_file(&state_file);
    println!("restored at {restores:?}");
    assert_eq!(restores.len(), 3);
    assert!(restores.iter().all(|&n| n % 100 == 1), "{restores:?}");

    // The merged stream is the uninterrupted one, and its numbering has no gap.
    assert_eq!(f.taken.len(), expected.len());
    for (j, (got, want)) in f.taken.iter().zip(&expected).enumerate() {
        assert_eq!(
            computed(got),
            computed(want),
            "report {j}:\n{got:?}\n{want:?}"
        );
        assert_eq!(got.header.stream_seq, j as u64, "report {j}");
    }
    assert_eq!(f.stage.lost(), 0);
    let last = f
        .taken
        .iter()
        .rev()
        .find(|r| r.phase == Mode::Gyrocompassing as u32);
    assert!(last.is_some(), "the alignment reached gyrocompassing");
}
