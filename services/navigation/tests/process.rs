//! The real `ins-navigation` binary over shared memory with `--baro`: the test publishes the
//! Navigate command, height aiding (20 Hz, the true height) and attitude samples that it
//! computes itself from 60 s of error-free stationary increments with the navmath attitude
//! half, taking ω_in^n from the binary's solutions with a fixed lag of 16 samples. The
//! solution must stay at the site with the initial heading, be height-aided, and the end of
//! stream must propagate with exit status 0.

use std::collections::VecDeque;
use std::process::Command;
use std::time::{Duration, Instant};

use ins_messages::topics::{AttitudeTopic, HeightAidingTopic, ModeCommandTopic, NavigationTopic};
use ins_messages::{
    AttitudeSample, CMD_HAS_INITIAL_STATE, HEADER_END_OF_STREAM, Header, HeightAiding, Mode,
    ModeCommand, NAV_HEIGHT_AIDED, StageId,
};
use ins_navmath::reference::{Stationary, exact_increments, true_state};
use ins_navmath::rotation::wrap_pi;
use ins_navmath::{
    AttitudeUpdate, ConingOrder, Ellipsoid, Euler, FrameRatePredictor, InitialState,
    NavigationUpdate, StrapdownConfig,
};
use ins_runtime::{Stage, StageOptions};
use ins_system_tests::{DomainGuard, Proc, unique_domain};

const EXE: &str = env!("CARGO_BIN_EXE_ins-navigation");
const DT: f64 = 0.005;
const LAG: u64 = 16;

#[test]
fn baro_aided_stationary_60_s_through_the_binary() {
    let domain = unique_domain("nav");
    let _guard = DomainGuard(domain.clone());
    let traj = Stationary {
        ellipsoid: Ellipsoid::WGS84,
        lat: -0.6,
        lon: 2.6,
        h: 300.0,
        euler: Euler::from_degrees(-1.0, 0.5, 75.0),
    };
    let ell = traj.ellipsoid;
    let st0 = true_state(&traj, 0.0, &ell);
    let inc = exact_increments(&traj, 0.0, DT, &ell);

    let feeder = Stage::new(StageOptions::new(StageId::Tool, "feeder", domain.clone())).unwrap();
    let att_out = feeder.publisher::<AttitudeTopic>().unwrap();
    let cmd_out = feeder.publisher::<ModeCommandTopic>().unwrap();
    let aid_out = feeder.publisher::<HeightAidingTopic>().unwrap();
    let nav_in = feeder.subscriber::<NavigationTopic>().unwrap();
    let mut cmd = Command::new(EXE);
    cmd.args([
        "--domain",
        domain.as_str(),
        "--instance",
        "navigation",
        "--baro",
    ]);
    let mut proc = Proc::spawn("ins-navigation", cmd);
    feeder
        .wait_for_ready(&["navigation"], Duration::from_secs(60))
        .unwrap();
    nav_in.connect(Duration::from_secs(30)).unwrap();
    cmd_out
        .publish(ModeCommand {
            header: Header::default(),
            command_id: 1,
            mode: Mode::Navigate as u32,
            flags: CMD_HAS_INITIAL_STATE,
            q_bn: [st0.q_bn.w, st0.q_bn.i, st0.q_bn.j, st0.q_bn.k],
            position: [st0.lat, st0.lon, st0.h],
            vel_enu: [0.0; 3],
            ..ModeCommand::default()
        })
        .unwrap();

    // The attitude half on the test side, fed back from the binary with the fixed lag.
    let cfg = StrapdownConfig {
        coning: ConingOrder::ThreeSample,
        ..Default::default()
    };
    let init = InitialState {
        t: 0.0,
        lat: st0.lat,
        lon: st0.lon,
        h: st0.h,
        v_enu: st0.v_enu,
        q_bn: st0.q_bn,
        wander_angle: 0.0,
    };
    let initial_nav = NavigationUpdate::new(cfg, &init).unwrap();
    let mut att = AttitudeUpdate::new(
        cfg.coning,
        0.0,
        &NavigationUpdate::initial_attitude(&cfg, &init),
    );
    let mut predictor = FrameRatePredictor::new(LAG as usize);
    let mut feedback: VecDeque<NavigationUpdate> = VecDeque::new();

    let n = 12_000u64;
    let mut k = 0u64;
    let mut last = None;
    let mut aided = 0u64;
    let mut ended = false;
    let deadline = Instant::now() + Duration::from_secs(120);
    while !ended {
        assert!(Instant::now() < deadline, "no end of stream within 120 s");
        // Publish every attitude sample the feedback allows.
        while k < n && (k < LAG || !feedback.is_empty()) {
            let (src, since) = if k < LAG {
                (&initial_nav, k as usize)
            } else {
                (feedback.front().unwrap(), (LAG - 1) as usize)
            };
            let omega = predictor.predict(src, since, DT);
            let dv = att.step(inc.dtheta, inc.dv, DT, omega).unwrap();
            predictor.push(dv);
            if k >= LAG {
                feedback.pop_front();
            }
            let t_ns = (k as i64 + 1) * 5_000_000;
            if k.is_multiple_of(10) {
                // Aiding interleaved in time: at the sample's time, before the sample.
                aid_out
                    .publish(HeightAiding {
                        header: Header {
                            imu_seq: k,
                            sensor_time_ns: t_ns,
                            ..Header::default()
                        },
                        height: 300.0,
                        sigma: 1.0,
                    })
                    .unwrap();
            }
            let q = att.q_bn();
            att_out
                .publish(AttitudeSample {
                    header: Header {
                        imu_seq: k,
                        sensor_time_ns: t_ns,
                        ..Header::default()
                    },
                    q_bn: [q.w, q.i, q.j, q.k],
                    dv_n: dv.into(),
                    dt: DT,
                    mode: Mode::Navigate as u32,
                    reserved: 0,
                })
                .unwrap();
            k += 1;
            if k == n {
                let end = Header {
                    imu_seq: n,
                    flags: HEADER_END_OF_STREAM,
                    ..Header::default()
                };
                aid_out
                    .publish(HeightAiding {
                        header: end,
                        ..HeightAiding::default()
                    })
                    .unwrap();
                att_out
                    .publish(AttitudeSample {
                        header: end,
                        ..AttitudeSample::default()
                    })
                    .unwrap();
            }
        }
        if let Some(sol) = nav_in.receive_timeout(Duration::from_millis(100)).unwrap() {
            if sol.header.is_end_of_stream() {
                assert_eq!(sol.header.imu_seq, n);
                ended = true;
                continue;
            }
            if sol.flags & NAV_HEIGHT_AIDED != 0 {
                aided += 1;
            }
            let st = ins_stagekit::state::decode(&sol).expect("state in the solution");
            feedback.push_back(NavigationUpdate::from_state(cfg, st));
            last = Some(sol);
        }
    }
    let (status, _) = proc.wait_exit(Duration::from_secs(30));
    assert!(status.success(), "{status:?}");
    let sol = last.unwrap();
    assert_eq!(sol.header.imu_seq, n - 1);
    // Aided from the first sample on (the aiding at t_0 is applied before it).
    assert_eq!(aided, n);
    let (r_m, r_n) = ell.radii(traj.lat);
    let north = (sol.lat - traj.lat) * (r_m + traj.h);
    let east = (sol.lon - traj.lon) * (r_n + traj.h) * traj.lat.cos();
    println!(
        "ins-navigation 60 s: {north:.2e} m N, {east:.2e} m E, height {:.6} m, heading {:.2e}°, aided {aided}",
        sol.height,
        wrap_pi(sol.euler[2] - 75f64.to_radians()).to_degrees()
    );
    assert!(north.hypot(east) < 0.02, "{north} m N, {east} m E");
    assert!((sol.height - 300.0).abs() < 0.01, "{}", sol.height);
    let dpsi = wrap_pi(sol.euler[2] - 75f64.to_radians()).to_degrees();
    assert!(dpsi.abs() < 1e-5, "heading error {dpsi}°");
}
