//! Samples missing in the stream (a live sensor's lost frames): the attitude stage bridges the
//! gap with the next sample's rate, the navigation flags the solution, and the result stays
//! close to the uninterrupted run, unlike a gap integrated as if no time had passed.

use ins_attitude::{AttitudeOptions, AttitudeStage};
use ins_messages::{
    CMD_HAS_INITIAL_STATE, CorrectedImu, HEADER_GAP_BRIDGED, Header, IMU_GAP_BEFORE, Mode,
    ModeCommand, NAV_GAP_BRIDGED, NAV_INPUT_DEGRADED, NavSolution,
};
use ins_navigation::{NavigationOptions, NavigationStage};
use ins_navmath::Ellipsoid;
use ins_navmath::reference::{RoadVehicle, Trajectory, exact_increments, true_state};

const DT: f64 = 0.005;
const N: u64 = 8000; // 40 s at 200 Hz

/// The standard test drive without its vibration: a smooth motion whose rate the sample after
/// a gap represents well.
fn drive() -> RoadVehicle {
    let mut r = RoadVehicle::standard(Ellipsoid::WGS84, 0.8, 0.2, 300.0, 0.6);
    r.vibration = [vec![], vec![], vec![]];
    r.bumps.clear();
    r
}

fn command(traj: &impl Trajectory) -> ModeCommand {
    let st = true_state(traj, 0.0, &Ellipsoid::WGS84);
    ModeCommand {
        header: Header::default(),
        command_id: 1,
        mode: Mode::Navigate as u32,
        flags: CMD_HAS_INITIAL_STATE,
        q_bn: [st.q_bn.w, st.q_bn.i, st.q_bn.j, st.q_bn.k],
        position: [st.lat, st.lon, st.h],
        vel_enu: st.v_enu.into(),
        ..ModeCommand::default()
    }
}

/// Sample `k` (ending at (k + 1)·DT) numbered `seq`.
fn imu(traj: &impl Trajectory, k: u64, seq: u64, status: u32) -> CorrectedImu {
    let t0 = k as f64 * DT;
    let inc = exact_increments(traj, t0, t0 + DT, &Ellipsoid::WGS84);
    CorrectedImu {
        header: Header {
            imu_seq: seq,
            sensor_time_ns: ((k + 1) as i64) * 5_000_000,
            ..Header::default()
        },
        dtheta: inc.dtheta.into(),
        dv: inc.dv.into(),
        dt: DT,
        status,
        ..CorrectedImu::default()
    }
}

/// Runs attitude → navigation (with the lagged feedback) over `samples`; all solutions.
fn navigate(traj: &impl Trajectory, samples: Vec<CorrectedImu>) -> Vec<NavSolution> {
    let mut att = AttitudeStage::new(AttitudeOptions::default());
    let mut nav = NavigationStage::new(NavigationOptions::default());
    att.on_command(&command(traj));
    nav.on_command(&command(traj));
    let mut all = Vec::new();
    let mut step = |att: &mut AttitudeStage, nav: &mut NavigationStage| -> usize {
        let mut out = Vec::new();
        att.process(&mut |s| out.push(*s)).unwrap();
        for s in &out {
            nav.push_attitude(*s);
        }
        let mut sols = Vec::new();
        nav.process(&mut |s| sols.push(*s)).unwrap();
        for s in &sols {
            att.on_navigation(s);
        }
        all.extend(sols);
        out.len()
    };
    for s in samples {
        att.push_imu(s);
        step(&mut att, &mut nav);
    }
    while step(&mut att, &mut nav) > 0 {}
    all
}

/// Horizontal distance of a solution from the truth at its time [m].
fn error_m(traj: &impl Trajectory, sol: &NavSolution) -> f64 {
    let t = sol.header.sensor_time_ns as f64 * 1e-9;
    let truth = true_state(traj, t, &Ellipsoid::WGS84);
    let (r_m, r_n) = Ellipsoid::WGS84.radii(truth.lat);
    let north = (sol.lat - truth.lat) * (r_m + truth.h);
    let east = (sol.lon - truth.lon) * (r_n + truth.h) * truth.lat.cos();
    north.hypot(east)
}

#[test]
fn a_bridged_gap_keeps_the_solution_on_the_track() {
    let traj = drive();
    // 0.1 s (20 samples) lost after 10 s, at about 20 m/s.
    let lost = 2000..2020u64;
    let whole: Vec<CorrectedImu> = (0..N).map(|k| imu(&traj, k, k, 0)).collect();
    let with_gap: Vec<CorrectedImu> = (0..N)
        .filter(|k| !lost.contains(k))
        .map(|k| imu(&traj, k, k, if k == lost.end { IMU_GAP_BEFORE } else { 0 }))
        .collect();
    // The same samples numbered on without a flag: the gap integrated as no time at all.
    let ignored: Vec<CorrectedImu> = (0..N)
        .filter(|k| !lost.contains(k))
        .enumerate()
        .map(|(i, k)| imu(&traj, k, i as u64, 0))
        .collect();

    let a = navigate(&traj, whole);
    let b = navigate(&traj, with_gap);
    let c = navigate(&traj, ignored);
    assert_eq!(a.len() as u64, N);
    assert_eq!(b.len() as u64, N - 20);
    // The largest horizontal error over the run.
    let worst = |sols: &[NavSolution]| sols.iter().map(|s| error_m(&traj, s)).fold(0.0, f64::max);
    let (ea, eb, ec) = (worst(&a), worst(&b), worst(&c));
    // Uninterrupted: the mechanization's own error (exact increments) is centimetres.
    assert!(ea < 0.05, "{ea}");
    // Bridged: the rate of one sample held over 0.1 s of a smooth drive adds centimetres at
    // most; the ignored gap loses the 2.4 m the vehicle drove meanwhile (and the turn and
    // the acceleration).
    assert!(eb < ea + 0.05, "bridged {eb}");
    assert!(ec > 2.0, "ignored {ec}");
    assert!(ec > 20.0 * eb, "{eb} vs {ec}");

    // The solution after the gap is flagged, the others are not.
    let flagged: Vec<u64> = b
        .iter()
        .filter(|s| s.flags & NAV_GAP_BRIDGED != 0)
        .map(|s| s.header.imu_seq)
        .collect();
    assert_eq!(flagged, [lost.end]);
    let after = b.iter().find(|s| s.header.imu_seq == lost.end).unwrap();
    assert_ne!(after.flags & NAV_INPUT_DEGRADED, 0);
    assert!(c.iter().all(|s| s.flags & NAV_GAP_BRIDGED == 0));
}

#[test]
fn the_bridged_step_covers_the_gap_and_is_flagged() {
    let traj = drive();
    let mut att = AttitudeStage::new(AttitudeOptions::default());
    att.on_command(&command(&traj));
    // Samples 0..5, then 9 (four missing, found by the jump of imu_seq alone).
    for k in (0..5).chain([9]) {
        att.push_imu(imu(&traj, k, k, 0));
    }
    let mut out = Vec::new();
    att.process(&mut |s| out.push(*s)).unwrap();
    assert_eq!(out.len(), 6);
    assert!(
        out[..5]
            .iter()
            .all(|s| s.header.flags & HEADER_GAP_BRIDGED == 0)
    );
    assert_ne!(out[5].header.flags & HEADER_GAP_BRIDGED, 0);
    assert!((out[5].dt - 5.0 * DT).abs() < 1e-12, "{}", out[5].dt);
    let t = att.attitude().unwrap().time();
    assert!((t - 10.0 * DT).abs() < 1e-12, "{t}");
}
