//! The two halves of the mechanization run as the two stage processes run them: the attitude
//! half takes ω_in^n from the navigation half's state a FIXED `L` samples earlier (README
//! "Frame-rate feedback": the frame rate of the solution of sample k − L, the initial state's
//! for the first L samples). With L = 16 at 200 Hz (80 ms) the limits still hold:
//! road vehicle 30 min < 1 m horizontal, polar flight 30 min < 10 m.
//!
//! Why a lag can matter at all: the frame then rotates with the transport rate of 80 ms ago, a
//! tilt of L·Δt·Δρ. For the road vehicle (|Δv| ≲ 30 m/s) that is ≲ 0.08 s · 30/6.4e6 ≈ 4e-7 rad,
//! whose Schuler response is of order L·Δt·Δv ≈ 2 m for a *slow* velocity change but far
//! less for the minute-scale changes of the trajectory: the test is what shows the margin.
//! The zero-lag composition is also checked to be bit-identical to [`Strapdown`].

mod common;

use std::collections::VecDeque;

use common::{increments, initial};
use ins_navmath::reference::{Increments, PolarFlight, RoadVehicle, Trajectory, true_state};
use ins_navmath::rotation::wrap_pi;
use ins_navmath::{
    AttitudeUpdate, ConingOrder, Ellipsoid, FrameRatePredictor, Mechanization, NavigationUpdate,
    Strapdown, StrapdownConfig, c_ne,
};

const DT: f64 = 0.005;
const N: usize = 360_000; // 30 min at 200 Hz
/// The attitude stage's default lag (its largest).
const LAG: usize = 64;

struct Errors {
    max_horizontal: f64,
    final_horizontal: f64,
    final_heading_deg: f64,
}

/// How the attitude half gets ω_in^n.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Feedback {
    /// Mid-interval frame rate of the current navigation state: what `Strapdown` does.
    ZeroLag,
    /// `frame_rate()` of the navigation state of sample k − L, as it is.
    Plain(usize),
    /// The navigation state of sample k − L, carried forward with the attitude half's own
    /// Δv_sf^n since ([`FrameRatePredictor`]): what `ins-attitude` does.
    Predicted(usize),
}

/// Runs the two halves with the given feedback, baro-aided from the true height when `baro`.
fn run_split<T: Trajectory>(
    traj: &T,
    cfg: StrapdownConfig,
    incs: &[Increments],
    feedback: Feedback,
    baro: bool,
) -> (Errors, NavigationUpdate, AttitudeUpdate) {
    let ell = cfg.ellipsoid;
    let init = initial(traj, &ell, 0.0);
    let mut nav = NavigationUpdate::new(cfg, &init).unwrap();
    let mut att = AttitudeUpdate::new(
        cfg.coning,
        0.0,
        &NavigationUpdate::initial_attitude(&cfg, &init),
    );
    let lag = match feedback {
        Feedback::ZeroLag => 1,
        Feedback::Plain(l) | Feedback::Predicted(l) => l,
    };
    // Navigation states of samples k − lag … k − 1 (the initial state stands for the ones
    // before the start).
    let mut lagged: VecDeque<NavigationUpdate> = VecDeque::with_capacity(lag + 1);
    let initial_nav = nav.clone();
    let mut predictor = FrameRatePredictor::new(lag);
    let mut e = Errors {
        max_horizontal: 0.0,
        final_horizontal: 0.0,
        final_heading_deg: 0.0,
    };
    for (k, inc) in incs.iter().enumerate() {
        if baro {
            nav.aid_height(true_state(traj, nav.time(), &ell).h)
                .unwrap();
        }
        let (src, since) = if k < lag {
            (&initial_nav, k)
        } else {
            (lagged.front().unwrap(), lag - 1)
        };
        let omega = match feedback {
            Feedback::ZeroLag => nav.frame_rate_mid(DT).unwrap(),
            Feedback::Plain(_) => src.frame_rate(),
            Feedback::Predicted(_) => predictor.predict(src, since, DT),
        };
        let dv_sf_n = att.step(inc.dtheta, inc.dv, DT, omega).unwrap();
        predictor.push(dv_sf_n);
        nav.step(dv_sf_n, DT).unwrap();
        lagged.push_back(nav.clone());
        if lagged.len() > lag {
            lagged.pop_front();
        }
        if (k + 1) % 200 == 0 || k + 1 == incs.len() {
            let st = true_state(traj, nav.time(), &ell);
            let d = c_ne(st.lat, st.lon).transpose() * (nav.position_ecef() - st.r_e);
            let hz = d.xy().norm();
            e.max_horizontal = e.max_horizontal.max(hz);
            e.final_horizontal = hz;
            e.final_heading_deg =
                wrap_pi(nav.euler_of(&att.q_bn()).heading - st.euler.heading).to_degrees();
        }
    }
    (e, nav, att)
}

#[test]
fn zero_lag_composition_is_strapdown_bit_for_bit() {
    let ell = Ellipsoid::WGS84;
    let traj = RoadVehicle::standard(ell, 0.9, 0.2, 100.0, 0.4);
    let incs = increments(&traj, &ell, 0.0, DT, 4000);
    for mech in [Mechanization::WanderAzimuth, Mechanization::LocalLevel] {
        let cfg = StrapdownConfig {
            mechanization: mech,
            coning: ConingOrder::ThreeSample,
            ..Default::default()
        };
        let (_, nav, att) = run_split(&traj, cfg, &incs, Feedback::ZeroLag, true);
        let mut sd = Strapdown::new(cfg, &initial(&traj, &ell, 0.0)).unwrap();
        for inc in &incs {
            sd.aid_height(true_state(&traj, sd.time(), &ell).h).unwrap();
            sd.step(inc.dtheta, inc.dv, DT).unwrap();
        }
        assert_eq!(&sd.navigation_state(), nav.state(), "{mech:?}");
        assert_eq!(&sd.attitude_state(), att.state(), "{mech:?}");
    }
}

#[test]
fn states_are_plain_f64_data() {
    use ins_navmath::{AttitudeState, NavigationState};
    assert_eq!(size_of::<AttitudeState>(), 8 * AttitudeState::WORDS);
    assert_eq!(size_of::<NavigationState>(), 8 * NavigationState::WORDS);
    assert_eq!(align_of::<AttitudeState>(), 8);
    assert_eq!(align_of::<NavigationState>(), 8);
    let s = NavigationState {
        t: 1.0,
        q_en: [2.0, 3.0, 4.0, 5.0],
        v_n: [6.0, 7.0, 8.0],
        h: 9.0,
        prev_dv_n: [10.0, 11.0, 12.0],
        vert_accel_corr: 13.0,
        h_aid: 14.0,
        t_aid: f64::NEG_INFINITY,
        h_hold: 16.0,
        height_held: 1.0,
    };
    assert_eq!(NavigationState::from_words(&s.to_words()), s);
}

#[test]
fn road_vehicle_with_feedback_lag_64_stays_below_1_m() {
    let ell = Ellipsoid::WGS84;
    let traj = RoadVehicle::standard(
        ell,
        55.75f64.to_radians(),
        37.6f64.to_radians(),
        250.0,
        0.35,
    );
    let incs = increments(&traj, &ell, 0.0, DT, N);
    for mech in [Mechanization::WanderAzimuth, Mechanization::LocalLevel] {
        let cfg = StrapdownConfig {
            mechanization: mech,
            coning: ConingOrder::ThreeSample,
            ..Default::default()
        };
        let (plain, _, _) = run_split(&traj, cfg, &incs, Feedback::Plain(LAG), true);
        let (e, nav, _) = run_split(&traj, cfg, &incs, Feedback::Predicted(LAG), true);
        println!(
            "road lag {LAG} {mech:?}: predicted: max horizontal {:.3} m, final {:.3} m, heading {:.2e}°; plain lag: max horizontal {:.3} m",
            e.max_horizontal, e.final_horizontal, e.final_heading_deg, plain.max_horizontal
        );
        assert!(e.max_horizontal < 1.0, "{}", e.max_horizontal);
        assert_eq!(nav.height_mode(), ins_navmath::HeightMode::Aided);
    }
}

#[test]
fn polar_flight_with_feedback_lag_64_stays_below_10_m() {
    let ell = Ellipsoid::WGS84;
    for (lon_deg, north, baro) in [(30.0f64, true, true), (-123.0, false, false)] {
        let traj = PolarFlight {
            ellipsoid: ell,
            lon0: lon_deg.to_radians(),
            h: 10_000.0,
            speed_at_pole: 250.0,
            t_pole: 900.0,
            north,
        };
        let incs = increments(&traj, &ell, 0.0, DT, N);
        let cfg = StrapdownConfig {
            coning: ConingOrder::ThreeSample,
            ..Default::default()
        };
        let (plain, _, _) = run_split(&traj, cfg, &incs, Feedback::Plain(LAG), baro);
        let (e, _, _) = run_split(&traj, cfg, &incs, Feedback::Predicted(LAG), baro);
        println!(
            "polar lag {LAG} north={north}: predicted: max horizontal {:.3} m, final {:.3} m, heading {:.2e}°; plain lag: max horizontal {:.3} m",
            e.max_horizontal, e.final_horizontal, e.final_heading_deg, plain.max_horizontal
        );
        assert!(e.max_horizontal < 10.0, "{}", e.max_horizontal);
    }
}
