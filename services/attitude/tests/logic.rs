//! The attitude stage logic without IPC: buffering until the start sample, the choice of the
//! lagged feedback, end of stream, a start without the samples from the commanded one; and
//! the closed loop attitude → navigation → feedback on error-free stationary data. (Restores
//! from checkpoints: `recovery.rs`.)

use ins_attitude::{AttitudeOptions, AttitudeStage, Progress};
use ins_messages::{
    AttitudeSample, CMD_HAS_INITIAL_STATE, CorrectedImu, HEADER_END_OF_STREAM, Header, Mode,
    ModeCommand, NavSolution,
};
use ins_navigation::{NavigationOptions, NavigationStage};
use ins_navmath::reference::{Stationary, exact_increments, true_state};
use ins_navmath::rotation::wrap_pi;
use ins_navmath::{Ellipsoid, Euler};

const DT: f64 = 0.005;

fn site() -> Stationary {
    Stationary {
        ellipsoid: Ellipsoid::WGS84,
        lat: 0.8,
        lon: 0.2,
        h: 300.0,
        euler: Euler::from_degrees(1.0, 2.0, 237.0),
    }
}

fn command(start: u64) -> ModeCommand {
    let traj = site();
    let st = true_state(&traj, 0.0, &traj.ellipsoid);
    ModeCommand {
        header: Header {
            imu_seq: start,
            ..Header::default()
        },
        command_id: 3,
        mode: Mode::Navigate as u32,
        flags: CMD_HAS_INITIAL_STATE,
        q_bn: [st.q_bn.w, st.q_bn.i, st.q_bn.j, st.q_bn.k],
        position: [st.lat, st.lon, st.h],
        vel_enu: [0.0; 3],
        ..ModeCommand::default()
    }
}

fn imu(k: u64) -> CorrectedImu {
    let traj = site();
    let inc = exact_increments(&traj, 0.0, DT, &traj.ellipsoid);
    CorrectedImu {
        header: Header {
            imu_seq: k,
            sensor_time_ns: (k as i64 + 1) * 5_000_000,
            ..Header::default()
        },
        dtheta: inc.dtheta.into(),
        dv: inc.dv.into(),
        dt: DT,
        ..CorrectedImu::default()
    }
}

fn eos(k: u64) -> CorrectedImu {
    CorrectedImu {
        header: Header {
            imu_seq: k,
            flags: HEADER_END_OF_STREAM,
            ..Header::default()
        },
        ..CorrectedImu::default()
    }
}

fn run(att: &mut AttitudeStage) -> (Vec<AttitudeSample>, Progress) {
    let mut v = Vec::new();
    let p = att.process(&mut |s| v.push(*s)).unwrap();
    (v, p)
}

fn navigate(nav: &mut NavigationStage, samples: &[AttitudeSample]) -> Vec<NavSolution> {
    let mut out = Vec::new();
    for s in samples {
        nav.push_attitude(*s);
    }
    nav.process(&mut |s| out.push(*s)).unwrap();
    out
}

#[test]
fn buffers_until_the_navigate_command_and_starts_exactly_at_its_sample() {
    let mut att = AttitudeStage::new(AttitudeOptions {
        feedback_lag: 16,
        ..AttitudeOptions::default()
    });
    for k in 0..40 {
        att.push_imu(imu(k));
    }
    let (out, p) = run(&mut att);
    assert!(out.is_empty());
    assert_eq!(p, Progress::Waiting);
    // Alignment commands do not start it.
    let mut align = command(0);
    align.mode = Mode::Gyrocompassing as u32;
    att.on_command(&align);
    assert!(run(&mut att).0.is_empty());
    att.on_command(&command(10));
    let (out, p) = run(&mut att);
    // Samples 10 … 25 use the initial state's frame rate; 26 needs the solution of 10.
    let seqs: Vec<u64> = out.iter().map(|s| s.header.imu_seq).collect();
    assert_eq!(seqs, (10..26).collect::<Vec<_>>());
    assert_eq!(
        p,
        Progress::NeedFeedback {
            imu_seq: 26,
            needs: 10
        }
    );
    assert!(out.iter().all(|s| s.mode == Mode::Navigate as u32));
    assert_eq!(out[0].header.sensor_time_ns, imu(10).header.sensor_time_ns);
}

#[test]
fn lag_uses_the_latest_solution_at_or_before_k_minus_l_and_waits_for_it() {
    let lag = 4u64;
    let opts = AttitudeOptions {
        feedback_lag: lag as usize,
        ..AttitudeOptions::default()
    };
    let mut att = AttitudeStage::new(opts);
    let mut nav = NavigationStage::new(NavigationOptions::default());
    att.on_command(&command(0));
    nav.on_command(&command(0));
    for k in 0..12 {
        att.push_imu(imu(k));
    }
    let (first, p) = run(&mut att);
    assert_eq!(first.len(), lag as usize);
    assert_eq!(
        p,
        Progress::NeedFeedback {
            imu_seq: 4,
            needs: 0
        }
    );
    let sols = navigate(&mut nav, &first);
    // Solution 0 releases exactly sample 4 (sample 5 needs solution 1).
    att.on_navigation(&sols[0]);
    let (out, p) = run(&mut att);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].header.imu_seq, 4);
    assert_eq!(
        p,
        Progress::NeedFeedback {
            imu_seq: 5,
            needs: 1
        }
    );

    // A second stage gets, besides, a solution *newer* than k − L with a wild velocity: it
    // must not be used, so both stages give bit-identical samples.
    let mut other = AttitudeStage::new(opts);
    other.on_command(&command(0));
    for k in 0..12 {
        other.push_imu(imu(k));
    }
    let _ = run(&mut other);
    other.on_navigation(&sols[0]);
    att.on_navigation(&sols[1]);
    other.on_navigation(&sols[1]);
    let mut wild = sols[2];
    let mut st = ins_stagekit::state::decode(&wild).unwrap();
    st.v_n = [300.0, -200.0, 0.0];
    ins_stagekit::state::encode(&st, &mut wild);
    other.on_navigation(&wild);
    let (a, _) = run(&mut att);
    let (b, _) = run(&mut other);
    // Sample 4 again for `other`, then 5 for both (needs solution 1, the newest ≤ 1).
    assert_eq!(a[0].header.imu_seq, 5);
    let b5 = b.iter().find(|s| s.header.imu_seq == 5).unwrap();
    assert_eq!(a[0].q_bn, b5.q_bn);
    assert_eq!(a[0].dv_n, b5.dv_n);
}

#[test]
fn end_of_stream_is_passed_on_also_before_navigate() {
    let mut att = AttitudeStage::new(AttitudeOptions::default());
    att.push_imu(eos(0));
    let (out, p) = run(&mut att);
    assert_eq!(p, Progress::Finished);
    assert_eq!(out.len(), 1);
    assert!(out[0].header.is_end_of_stream());
    // Samples, then the end, and the supervisor says no navigation will come (the data
    // ended during the alignment): the end is passed on, with nothing navigated. Until it
    // says so, a Navigate command may still come for a buffered sample.
    let mut att = AttitudeStage::new(AttitudeOptions::default());
    for k in 0..5 {
        att.push_imu(imu(k));
    }
    att.push_imu(eos(5));
    let (out, p) = run(&mut att);
    assert!(out.is_empty());
    assert_ne!(p, Progress::Finished);
    let mut idle = command(5);
    idle.mode = Mode::Idle as u32;
    idle.flags = 0;
    att.on_command(&idle);
    let (out, p) = run(&mut att);
    assert_eq!(p, Progress::Finished);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].header.imu_seq, 5);
    assert!(out[0].header.is_end_of_stream());
    // A command before the end: it is still the end, with imu_seq one past the last.
    let mut att = AttitudeStage::new(AttitudeOptions::default());
    att.on_command(&command(0));
    for k in 0..5 {
        att.push_imu(imu(k));
    }
    att.push_imu(eos(5));
    let (out, p) = run(&mut att);
    assert_eq!(p, Progress::Finished);
    assert_eq!(out.len(), 6);
    assert_eq!(out[5].header.imu_seq, 5);
    assert!(out[5].header.is_end_of_stream());
}

#[test]
fn without_the_samples_from_the_start_it_starts_from_the_command_at_the_first_one() {
    // A restarted stage without a checkpoint whose upstream no longer has samples 0 … 5.
    let mut re = AttitudeStage::new(AttitudeOptions::default());
    re.on_command(&command(0));
    for k in 6..12 {
        re.push_imu(imu(k));
    }
    let (out, p) = run(&mut re);
    assert!(out.is_empty());
    assert_eq!(p, Progress::NeedStart { imu_seq: 6 });
    re.start_at_first_sample();
    let (out, p) = run(&mut re);
    // From the command's state at sample 6, with the initial state as the feedback of the
    // first L samples.
    assert_eq!(out.len(), 6);
    assert_eq!(out[0].header.imu_seq, 6);
    assert_eq!(p, Progress::Waiting);
    let q0 = command(0).q_bn;
    for (a, b) in out[0].q_bn.iter().zip(q0.iter()) {
        assert!((a - b).abs() < 1e-6);
    }
    // An invalid sample is skipped, counted as an error and as excluded.
    let mut bad = imu(12);
    bad.status = ins_messages::IMU_INVALID;
    re.push_imu(bad);
    re.push_imu(imu(13));
    let (out, _) = run(&mut re);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].header.imu_seq, 13);
    assert_eq!(re.take_excluded(), 1);
    assert_eq!(re.take_errors(), 1);
}

/// Error-free stationary increments through attitude → navigation with the lagged feedback
/// for 60 s: the site and the heading stay put (physics: nothing moves, nothing errs).
#[test]
fn closed_loop_stationary_60_s_stays_at_the_site() {
    let n = 12_000u64;
    let mut att = AttitudeStage::new(AttitudeOptions::default());
    let mut nav = NavigationStage::new(NavigationOptions::default());
    att.on_command(&command(0));
    nav.on_command(&command(0));
    let mut last = None;
    for k in 0..n {
        att.push_imu(imu(k));
        let (out, _) = run(&mut att);
        for sol in navigate(&mut nav, &out) {
            att.on_navigation(&sol);
            last = Some(sol);
        }
    }
    // Drain what waits for the last feedback.
    loop {
        let (out, _) = run(&mut att);
        if out.is_empty() {
            break;
        }
        for sol in navigate(&mut nav, &out) {
            att.on_navigation(&sol);
            last = Some(sol);
        }
    }
    let sol = last.unwrap();
    assert_eq!(sol.header.imu_seq, n - 1);
    let traj = site();
    let (r_m, r_n) = traj.ellipsoid.radii(traj.lat);
    let north = (sol.lat - traj.lat) * (r_m + traj.h);
    let east = (sol.lon - traj.lon) * (r_n + traj.h) * traj.lat.cos();
    assert!(north.hypot(east) < 0.02, "{north} {east}");
    assert!((sol.height - 300.0).abs() < 1e-6);
    let dpsi = wrap_pi(sol.euler[2] - 237f64.to_radians()).to_degrees();
    assert!(dpsi.abs() < 1e-5, "{dpsi}");
    assert!(nalgebra::Vector3::from(sol.vel_enu).norm() < 1e-4);
}
