//! The real `ins-attitude` binary over shared memory: the test publishes the Navigate command
//! and 60 s of error-free stationary corrected IMU samples, runs the navigation stage logic
//! in-process as the frame-rate feedback, and checks that the solution stays at the site with
//! the initial heading, and that the end of stream propagates and the process exits 0.

use std::process::Command;
use std::time::{Duration, Instant};

use ins_messages::topics::{AttitudeTopic, CorrectedImuTopic, ModeCommandTopic, NavigationTopic};
use ins_messages::{
    CMD_HAS_INITIAL_STATE, CorrectedImu, HEADER_END_OF_STREAM, Header, Mode, ModeCommand, StageId,
};
use ins_navigation::{NavigationOptions, NavigationStage};
use ins_navmath::reference::{Stationary, exact_increments, true_state};
use ins_navmath::rotation::wrap_pi;
use ins_navmath::{Ellipsoid, Euler};
use ins_runtime::{Stage, StageOptions};
use ins_system_tests::{DomainGuard, Proc, unique_domain};

const EXE: &str = env!("CARGO_BIN_EXE_ins-attitude");
const DT: f64 = 0.005;

#[test]
fn stationary_60_s_through_the_binary_stays_at_the_site_and_ends_cleanly() {
    let domain = unique_domain("att");
    let _guard = DomainGuard(domain.clone());
    let traj = Stationary {
        ellipsoid: Ellipsoid::WGS84,
        lat: 0.8,
        lon: 0.2,
        h: 300.0,
        euler: Euler::from_degrees(1.0, 2.0, 237.0),
    };
    let st0 = true_state(&traj, 0.0, &traj.ellipsoid);
    let inc = exact_increments(&traj, 0.0, DT, &traj.ellipsoid);

    // Test side: publishers first (the stage waits for them), then the stage.
    let feeder = Stage::new(StageOptions::new(StageId::Tool, "feeder", domain.clone())).unwrap();
    let imu_out = feeder.publisher::<CorrectedImuTopic>().unwrap();
    let cmd_out = feeder.publisher::<ModeCommandTopic>().unwrap();
    let nav_out = feeder.publisher::<NavigationTopic>().unwrap();
    let att_in = feeder.subscriber::<AttitudeTopic>().unwrap();

    let mut cmd = Command::new(EXE);
    cmd.args(["--domain", domain.as_str(), "--instance", "attitude"]);
    cmd.args(["--feedback-lag", "16"]);
    let mut proc = Proc::spawn("ins-attitude", cmd);
    feeder
        .wait_for_ready(&["attitude"], Duration::from_secs(60))
        .unwrap();
    att_in.connect(Duration::from_secs(30)).unwrap();

    let start = 200u64; // samples before the command's start are buffered and skipped
    cmd_out
        .publish(ModeCommand {
            header: Header {
                imu_seq: start,
                ..Header::default()
            },
            command_id: 1,
            mode: Mode::Navigate as u32,
            flags: CMD_HAS_INITIAL_STATE,
            q_bn: [st0.q_bn.w, st0.q_bn.i, st0.q_bn.j, st0.q_bn.k],
            position: [st0.lat, st0.lon, st0.h],
            vel_enu: [0.0; 3],
            ..ModeCommand::default()
        })
        .unwrap();
    let mut nav = NavigationStage::new(NavigationOptions::default());
    let mut nav_cmd = ModeCommand {
        header: Header {
            imu_seq: start,
            ..Header::default()
        },
        mode: Mode::Navigate as u32,
        flags: CMD_HAS_INITIAL_STATE,
        q_bn: [st0.q_bn.w, st0.q_bn.i, st0.q_bn.j, st0.q_bn.k],
        position: [st0.lat, st0.lon, st0.h],
        ..ModeCommand::default()
    };
    nav_cmd.command_id = 1;
    nav.on_command(&nav_cmd);

    let n = start + 12_000; // 60 s of navigation at 200 Hz
    let mut last = None;
    let mut first_out = None;
    let mut received = 0u64;
    let mut ended = false;
    let mut sent = 0u64;
    let deadline = Instant::now() + Duration::from_secs(120);
    while !ended {
        assert!(Instant::now() < deadline, "no end of stream within 120 s");
        // Feed in chunks, never far ahead of the stage (its buffer and ours stay small).
        let upto = (sent + 256).min(n);
        while sent < upto {
            imu_out
                .publish_without_wake(CorrectedImu {
                    header: Header {
                        imu_seq: sent,
                        sensor_time_ns: (sent as i64 + 1) * 5_000_000,
                        origin_mono_ns: ins_runtime::mono_ns(),
                        ..Header::default()
                    },
                    dtheta: inc.dtheta.into(),
                    dv: inc.dv.into(),
                    dt: DT,
                    ..CorrectedImu::default()
                })
                .unwrap();
            sent += 1;
        }
        if sent == n {
            imu_out
                .publish_without_wake(CorrectedImu {
                    header: Header {
                        imu_seq: n,
                        flags: HEADER_END_OF_STREAM,
                        ..Header::default()
                    },
                    ..CorrectedImu::default()
                })
                .unwrap();
            sent += 1;
        }
        imu_out.wake().unwrap();
        // Answer with the navigation solutions until the stage waits for more input.
        while let Some(a) = att_in.receive_timeout(Duration::from_millis(20)).unwrap() {
            if a.header.is_end_of_stream() {
                assert_eq!(a.header.imu_seq, n);
                ended = true;
                break;
            }
            first_out.get_or_insert(a.header.imu_seq);
            received += 1;
            nav.push_attitude(a);
            nav.process(&mut |sol| {
                nav_out.publish(*sol).unwrap();
                last = Some(*sol);
            })
            .unwrap();
        }
    }
    let (status, _) = proc.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "{status:?}");
    assert_eq!(first_out, Some(start));
    assert_eq!(received, n - start);
    let sol = last.unwrap();
    assert_eq!(sol.header.imu_seq, n - 1);
    let (r_m, r_n) = traj.ellipsoid.radii(traj.lat);
    let north = (sol.lat - traj.lat) * (r_m + traj.h);
    let east = (sol.lon - traj.lon) * (r_n + traj.h) * traj.lat.cos();
    println!(
        "ins-attitude 60 s: {north:.2e} m N, {east:.2e} m E, heading {:.2e}°, samples {received}",
        wrap_pi(sol.euler[2] - 237f64.to_radians()).to_degrees()
    );
    assert!(north.hypot(east) < 0.02, "{north} m N, {east} m E");
    let dpsi = wrap_pi(sol.euler[2] - 237f64.to_radians()).to_degrees();
    assert!(dpsi.abs() < 1e-5, "heading error {dpsi}°");
}
