//! Multi-process test of the `ins-health` binary: this test plays a driver (raw IMU samples),
//! a calibration stage (which takes them: its heartbeats tell the monitor how far the stream
//! is) and an alignment stage, hangs and stops them in turn, and reads the health status over
//! real shared memory.

use std::process::Command;
use std::time::{Duration, Instant};

use ins_messages::topics::{HealthTopic, RawImuTopic};
use ins_messages::{
    HEADER_END_OF_STREAM, HEALTH_FAULT, HealthStatus, PROBLEM_IMU_STOPPED, PROBLEM_STAGE_STALE,
    RawImu, StageId, StageState,
};
use ins_runtime::{Input, Output, Stage, StageOptions, mono_ns};
use ins_system_tests::{DomainGuard, Proc, unique_domain};

const LONG: Duration = Duration::from_secs(30);
/// Sample period of the fake IMU (200 Hz).
const PERIOD: Duration = Duration::from_millis(5);

struct FakeDriver {
    stage: Stage,
    output: Output<RawImuTopic>,
    seq: u64,
}

impl FakeDriver {
    fn publish_one(&mut self) {
        let mut s = RawImu::default();
        s.header.imu_seq = self.seq;
        s.header.sensor_time_ns = (self.seq as i64 + 1) * PERIOD.as_nanos() as i64;
        s.header.origin_mono_ns = mono_ns();
        s.dt = PERIOD.as_secs_f64();
        self.output.publish(s).unwrap();
        self.seq += 1;
    }
}

/// The stage that takes the raw IMU stream (its heartbeats carry how far the stream is).
struct FakeCalibration {
    stage: Stage,
    input: Input<RawImuTopic>,
}

impl FakeCalibration {
    fn take(&self) -> bool {
        let mut ended = false;
        while let Some(s) = self.input.receive().unwrap() {
            ended |= s.header.is_end_of_stream();
        }
        if ended {
            self.stage.set_state(StageState::Finished);
        }
        ended
    }
}

/// Runs the fake stages (pacing the IMU at its sample rate) until a health status satisfies
/// `done`, which it returns. `imu`: publish IMU samples; `other`: a stage that stays alive
/// (its main thread makes progress) if given.
fn run_until(
    drv: &mut FakeDriver,
    cal: &FakeCalibration,
    other: Option<&Stage>,
    imu: bool,
    health: &Input<HealthTopic>,
    what: &str,
    done: impl Fn(&HealthStatus) -> bool,
) -> HealthStatus {
    let deadline = Instant::now() + LONG;
    loop {
        assert!(Instant::now() < deadline, "no health status with {what}");
        if imu {
            drv.publish_one();
        }
        drv.stage.heartbeat_if_due();
        cal.take();
        cal.stage.heartbeat_if_due();
        if let Some(c) = other {
            c.heartbeat_if_due();
        }
        while let Some(s) = health.receive().unwrap() {
            if done(&s) {
                return s;
            }
        }
        // Pacing the fake sensor at its sample rate.
        std::thread::sleep(PERIOD);
    }
}

#[test]
fn reports_a_stale_stage_then_a_stopped_imu_then_ends_with_the_stream() {
    let domain = unique_domain("health");
    let _guard = DomainGuard(domain.clone());
    let stage = |id: StageId, name: &str| {
        let mut o = StageOptions::new(id, name, domain.clone());
        o.heartbeat_period = Duration::from_millis(50);
        Stage::new(o).unwrap()
    };
    let drv_stage = stage(StageId::Driver, "fakedriver");
    let output = drv_stage.publisher::<RawImuTopic>().unwrap();
    let mut drv = FakeDriver {
        stage: drv_stage,
        output,
        seq: 0,
    };
    let cal_stage = stage(StageId::Calibration, "fakecal");
    let cal = FakeCalibration {
        input: cal_stage.subscriber::<RawImuTopic>().unwrap(),
        stage: cal_stage,
    };
    cal.input.connect(LONG).unwrap();
    cal.stage.set_state(StageState::Running);
    let align = stage(StageId::Alignment, "fakealign");
    align.set_state(StageState::Running);
    let monitor = Stage::new(StageOptions::new(StageId::Tool, "mon", domain.clone())).unwrap();
    let health: Input<HealthTopic> = monitor.subscriber::<HealthTopic>().unwrap();

    let (imu_timeout_ms, stale_after_ms) = (300u64, 500u64);
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ins-health"));
    cmd.arg("--domain")
        .arg(domain.as_str())
        .args(["--heartbeat-ms", "50"])
        .args(["--imu-timeout-ms", &imu_timeout_ms.to_string()])
        .args(["--stale-after-ms", &stale_after_ms.to_string()]);
    let mut proc = Proc::spawn("ins-health", cmd);
    drv.stage
        .wait_for_ready(&["health"], LONG)
        .expect("health ready");
    drv.stage.set_state(StageState::Running);
    health.connect(LONG).expect("health publisher");

    // Everything alive: the stages seen and fresh, samples counted, no fault.
    let s = run_until(
        &mut drv,
        &cal,
        Some(&align),
        true,
        &health,
        "all stages seen",
        |s| {
            let d = s.stages[StageId::Driver as usize];
            let a = s.stages[StageId::Alignment as usize];
            d.seen == 1 && a.seen == 1 && s.imu_samples >= 40 && s.imu_rate_hz > 0.0
        },
    );
    assert_eq!(s.problems & (PROBLEM_IMU_STOPPED | PROBLEM_STAGE_STALE), 0);
    assert_ne!(s.level, HEALTH_FAULT);
    // The rate comes from the sample times, 5 ms apart.
    assert!((s.imu_rate_hz - 200.0).abs() < 1e-6, "{}", s.imu_rate_hz);

    // The alignment stage hangs: its heartbeat thread still beats, but its main thread makes
    // no more progress (nothing calls into it): stale, the IMU still flows.
    let silent_at = Instant::now();
    let s = run_until(&mut drv, &cal, None, true, &health, "a stale stage", |s| {
        s.problems & PROBLEM_STAGE_STALE != 0
    });
    assert!(silent_at.elapsed() >= Duration::from_millis(stale_after_ms));
    assert_eq!(s.stages[StageId::Alignment as usize].stale, 1);
    assert_eq!(s.stages[StageId::Driver as usize].stale, 0);
    assert!(s.stages[StageId::Alignment as usize].heartbeat_age_ns < stale_after_ms * 1_000_000);
    assert_eq!(s.problems & PROBLEM_IMU_STOPPED, 0);
    assert_eq!(s.level, HEALTH_FAULT);
    // Gone altogether: its heartbeats stop, and it stays stale.
    drop(align);
    let gone_at = Instant::now();
    let s = run_until(&mut drv, &cal, None, true, &health, "a silent stage", |s| {
        s.stages[StageId::Alignment as usize].heartbeat_age_ns > stale_after_ms * 1_000_000
    });
    // (Its last heartbeat went out at most one period before it was dropped.)
    assert!(gone_at.elapsed() + Duration::from_millis(50) >= Duration::from_millis(stale_after_ms));
    assert_eq!(s.stages[StageId::Alignment as usize].stale, 1);

    // The driver keeps beating but stops publishing samples: the IMU has stopped.
    let published = drv.seq;
    let stopped_at = Instant::now();
    let s = run_until(
        &mut drv,
        &cal,
        None,
        false,
        &health,
        "the IMU stopped",
        |s| s.problems & PROBLEM_IMU_STOPPED != 0,
    );
    assert!(stopped_at.elapsed() >= Duration::from_millis(imu_timeout_ms));
    assert_eq!(s.imu_samples, published);
    assert_eq!(s.header.imu_seq, published - 1);
    assert_eq!(s.stages[StageId::Driver as usize].stale, 0);
    assert_eq!(s.level, HEALTH_FAULT);

    // End of stream: the calibration takes it and finishes; a last status flagged end of
    // stream, and the stage exits 0.
    let mut eos = RawImu::default();
    eos.header.imu_seq = published;
    eos.header.flags = HEADER_END_OF_STREAM;
    drv.output.publish(eos).unwrap();
    let s = run_until(&mut drv, &cal, None, false, &health, "end of stream", |s| {
        s.header.is_end_of_stream()
    });
    assert_eq!(s.header.imu_seq, published);
    assert_eq!(s.imu_samples, published);
    assert_eq!(s.problems & PROBLEM_IMU_STOPPED, 0);
    let (status, _) = proc.wait_exit(LONG);
    assert!(status.success(), "{status}");
}
