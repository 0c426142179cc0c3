//! Simulator increments against closed-form truth (ALGORITHMS.md's navigation equations
//! written out for simple motions), segment behaviour, rates, determinism and truth output.

use ins_driver::sensor::{Grade, ImuErrors};
use ins_driver::sim::{SimConfig, SimError, Simulator};
use ins_driver::trajectory::{Script, Segment, Vibration};
use ins_driver::{TruthCsvWriter, TruthRecord};
use ins_navmath::earth::Ellipsoid;
use ins_navmath::reference::{Trajectory, body_rate_and_force};
use ins_navmath::rotation::Euler;
use nalgebra::Vector3;

const U: f64 = 7.292115e-5;

fn config(rate_hz: f64, duration_s: f64) -> SimConfig {
    SimConfig {
        rate_hz,
        duration_s,
        errors: ImuErrors::ideal(),
        seed: 1,
    }
}

fn v(a: [f64; 3]) -> Vector3<f64> {
    Vector3::from(a)
}

#[test]
fn stationary_increments_are_earth_rate_and_gravity() {
    let (lat, h) = (52f64.to_radians(), 250.0);
    let euler = Euler::from_degrees(-3.0, 4.0, 200.0);
    let mut s = Simulator::stationary((lat, 0.5, h), euler, config(400.0, 1.0)).unwrap();
    let g = Ellipsoid::WGS84.normal_gravity(lat, h);
    let c_bn = euler.to_dcm();
    let (imu, truth) = s.next_sample().unwrap();
    let w_n = c_bn * v(imu.dtheta) / imu.dt;
    let f_n = c_bn * v(imu.dv) / imu.dt;
    assert!((w_n - Vector3::new(0.0, U * lat.cos(), U * lat.sin())).norm() < 1e-15);
    assert!((f_n - Vector3::new(0.0, 0.0, g)).norm() < 1e-12);
    assert!((truth.heading.to_degrees() - 200.0).abs() < 1e-9);
    assert_eq!(truth.velocity, [0.0; 3]);
    assert_eq!(s.count(), 399);
}

/// Straight and level due east along a parallel: v^n = [V, 0, 0] constant, so
/// f^n = (2ω_ie^n + ω_en^n) × v^n − g^n and ω_ib^b = C_n^b (ω_ie^n + ω_en^n).
#[test]
fn hold_east_matches_the_navigation_equations() {
    let ell = Ellipsoid::WGS84;
    let (lat, h, speed) = (40f64.to_radians(), 500.0, 30.0);
    let script =
        Script::new(lat, 0.1, h, speed, 90f64.to_radians()).then(Segment::Hold { duration: 5.0 });
    let mut s = Simulator::scripted(script, config(100.0, 5.0)).unwrap();
    let (_, r_n) = ell.radii(lat);
    let w_ie = Vector3::new(0.0, U * lat.cos(), U * lat.sin());
    let w_en = Vector3::new(0.0, speed / (r_n + h), speed * lat.tan() / (r_n + h));
    let vel = Vector3::new(speed, 0.0, 0.0);
    let f_n = (2.0 * w_ie + w_en).cross(&vel) + Vector3::new(0.0, 0.0, ell.normal_gravity(lat, h));
    // Heading 90°, level: body x right = south, y forward = east, z up.
    let c_nb = |x: Vector3<f64>| Vector3::new(-x.y, x.x, x.z);
    let (w_b, f_b) = (c_nb(w_ie + w_en), c_nb(f_n));
    for (imu, truth) in s.by_ref().take(50) {
        assert!(
            (v(imu.dtheta) / imu.dt - w_b).norm() < 1e-14,
            "{:?} vs {w_b}",
            imu.dtheta
        );
        assert!(
            (v(imu.dv) / imu.dt - f_b).norm() < 1e-9,
            "{:?} vs {f_b}",
            imu.dv
        );
        assert!((v(truth.velocity) - vel).norm() < 1e-9);
        assert!((truth.latitude - lat).abs() < 1e-15 && (truth.height - h).abs() < 1e-6);
    }
}

#[test]
fn segments_accelerate_turn_climb() {
    let ell = Ellipsoid::WGS84;
    let (lat, h) = (30f64.to_radians(), 100.0);
    let (accel, rate, climb) = (2.0, 6f64.to_radians(), 80.0);
    let script = Script::new(lat, 0.0, h, 0.0, 0.0)
        .then(Segment::Hold { duration: 2.0 })
        .then(Segment::Accelerate {
            duration: 10.0,
            accel,
        })
        .then(Segment::Turn {
            duration: 15.0,
            rate,
        })
        .then(Segment::Climb {
            duration: 20.0,
            height_change: climb,
        });
    let rate_hz = 200.0;
    let sim = Simulator::scripted(script, config(rate_hz, 47.0)).unwrap();
    let samples: Vec<_> = sim.collect();
    let at = |t: f64| &samples[(t * rate_hz) as usize - 1];
    let sum = |t0: f64, t1: f64| {
        let (mut dth, mut dv) = (Vector3::zeros(), Vector3::zeros());
        for (imu, _) in &samples[(t0 * rate_hz) as usize..(t1 * rate_hz) as usize] {
            dth += v(imu.dtheta);
            dv += v(imu.dv);
        }
        (dth, dv)
    };
    // Accelerate north: the forward accelerometer sees a (Coriolis is lateral and vertical).
    let (_, dv) = sum(2.0, 12.0);
    assert!(
        (dv.y / 10.0 - accel).abs() < 1e-5 * accel,
        "{}",
        dv.y / 10.0
    );
    let speed = accel * 10.0;
    assert!((at(12.0).1.velocity[1] - speed).abs() < 1e-4);
    // Turn: heading (clockwise) changes by rate·T, so the up gyro sees −rate·T, plus the
    // vertical navigation-frame rate U sin φ + v_E tan φ/(R+h) (|v_E| ≤ V).
    let h0 = at(12.0).1.heading;
    let h1 = at(27.0).1.heading;
    assert!((h1 - h0 - rate * 15.0).abs() < 1e-9);
    let (dth, _) = sum(12.0, 27.0);
    let frame = U * lat.sin() * 15.0;
    let transport = speed * lat.tan() / ell.radii(lat).1 * 15.0;
    assert!(
        (dth.z + rate * 15.0 - frame).abs() < transport,
        "{}",
        dth.z + rate * 15.0 - frame
    );
    let sp = |r: &TruthRecord| (r.velocity[0].powi(2) + r.velocity[1].powi(2)).sqrt();
    // The flat east/north → lat/lon mapping of the script changes the ground speed by about
    // V·tan φ·Δφ (Δφ ≈ 500 m / R here): under 1e-3 m/s.
    assert!(
        (sp(&at(20.0).1) - speed).abs() < 1e-3,
        "{}",
        sp(&at(20.0).1)
    );
    // Climb: height changes by Δh, vertical speed is zero at both ends, pitch returns to 0,
    // and the mean up specific force is g (± the centripetal V²/R and gravity's height change).
    let (a, b) = (&at(27.0).1, &at(47.0).1);
    assert!((b.height - a.height - climb).abs() < 1e-3);
    assert!(b.velocity[2].abs() < 1e-9 && b.pitch.abs() < 1e-9);
    let mid = &at(37.0).1;
    let expected_pitch = (2.0 * climb / 20.0 / speed).atan();
    assert!(
        (mid.pitch - expected_pitch).abs() < 1e-4,
        "{} vs {expected_pitch}",
        mid.pitch
    );
    // The body is pitched up in the climb: rotate each Δv to ENU with the truth attitude
    // (mid-interval error ω·dt/2 ≈ 1e-4 rad acts on the small horizontal part only).
    let mut up = 0.0;
    for (imu, t) in &samples[(27.0 * rate_hz) as usize..(47.0 * rate_hz) as usize] {
        let c = Euler::new(t.roll, t.pitch, t.heading).to_dcm();
        up += (c * v(imu.dv)).z;
    }
    // Mean up specific force: g − (2U cos φ + V/(R_N+h))·V for flight due east (Eötvös;
    // after the 90° turn the heading is east), since the mean v̇_U over the climb is zero.
    let g_mid = ell.normal_gravity(lat, h + climb / 2.0);
    let (_, r_n) = ell.radii(lat);
    let expected = g_mid - (2.0 * U * lat.cos() + speed / (r_n + h)) * speed;
    assert!(
        (up / 20.0 - expected).abs() < 1e-4,
        "{} vs {expected}",
        up / 20.0
    );
    // Position and velocity are continuous across boundaries.
    for w in samples.windows(2) {
        let (p, q) = (&w[0].1, &w[1].1);
        let dv = v(q.velocity) - v(p.velocity);
        assert!(
            dv.norm() < 3.0 / rate_hz,
            "velocity jump {dv} at {}",
            q.t_ns
        );
    }
}

/// Composite Simpson over [t0, t1] with n steps, split at `split` (independent quadrature).
fn simpson<T: Trajectory>(
    traj: &T,
    t0: f64,
    t1: f64,
    split: Option<f64>,
    n: usize,
) -> (Vector3<f64>, Vector3<f64>) {
    let ell = Ellipsoid::WGS84;
    let pieces = match split {
        Some(b) if b > t0 && b < t1 => vec![(t0, b), (b, t1)],
        _ => vec![(t0, t1)],
    };
    let (mut a, mut c) = (Vector3::zeros(), Vector3::zeros());
    for (p, q) in pieces {
        let hstep = (q - p) / n as f64;
        for i in 0..=n {
            let wgt = if i == 0 || i == n {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            // Evaluate the end points just inside the piece, on its own side of a kink.
            let t = (p + i as f64 * hstep).clamp(p + 1e-12, q - 1e-12);
            let (w, f) = body_rate_and_force(traj, t, &ell);
            a += w * wgt * hstep / 3.0;
            c += f * wgt * hstep / 3.0;
        }
    }
    (a, c)
}

/// Vibrating segments whose boundary falls inside a sample: the increments equal an
/// independent fine quadrature of the closed-form rates, split at the boundary.
#[test]
fn vibrating_increments_are_exact_across_boundaries() {
    let build = || {
        Script::new(50f64.to_radians(), 0.2, 10.0, 15.0, 1.0)
            .then_vibrating(
                Segment::Turn {
                    duration: 1.0025,
                    rate: 0.2,
                },
                Vibration {
                    amplitude: [2e-3, 1e-3, 5e-4],
                    freq_hz: 12.0,
                },
            )
            .then_vibrating(
                Segment::Accelerate {
                    duration: 1.0,
                    accel: 3.0,
                },
                Vibration {
                    amplitude: [1e-3, 2e-3, 1e-3],
                    freq_hz: 17.0,
                },
            )
    };
    let s = Simulator::scripted(build(), config(100.0, 2.0)).unwrap();
    let traj = build();
    let dt = 0.01;
    let boundary = 1.0025;
    for k in [1u64, 50, 100, 101, 102, 150] {
        let (t0, t1) = ((k - 1) as f64 * dt, k as f64 * dt);
        let (dth, dv, _) = s.exact_sample(k);
        let (a, c) = simpson(&traj, t0, t1, Some(boundary), 256);
        assert!(
            (v(dth) - a).norm() < 1e-14,
            "k {k}: Δθ {} off",
            (v(dth) - a).norm()
        );
        assert!(
            (v(dv) - c).norm() < 1e-11,
            "k {k}: Δv {} off",
            (v(dv) - c).norm()
        );
    }
    // The sample across the boundary has a real kink: ignoring it would be visibly wrong.
    let (a, _) = simpson(&traj, 1.0, 1.01, None, 8);
    let (dth, _, _) = s.exact_sample(101);
    assert!((v(dth) - a).norm() > 1e-9);
}

#[test]
fn rates_from_50_to_2000_hz() {
    for rate in [50.0, 2000.0] {
        let mut s =
            Simulator::stationary((0.5, 0.5, 0.0), Euler::default(), config(rate, 2.0)).unwrap();
        assert_eq!(s.len(), (2.0 * rate) as u64);
        let last = s.by_ref().last().unwrap().0;
        assert_eq!(last.t_ns, 2_000_000_000);
        assert!((last.dt - 1.0 / rate).abs() < 1e-15);
    }
    for rate in [49.0, 2001.0, f64::NAN] {
        let e = Simulator::stationary((0.5, 0.5, 0.0), Euler::default(), config(rate, 2.0))
            .err()
            .unwrap();
        assert!(matches!(e, SimError::Rate(_)));
        assert_eq!(e.exit_code(), 20);
    }
    let bad = Script::new(0.5, 0.0, 0.0, 5.0, 0.0).then(Segment::Accelerate {
        duration: 10.0,
        accel: -1.0,
    });
    assert!(matches!(
        Simulator::scripted(bad, config(100.0, 1.0)),
        Err(SimError::Trajectory(_))
    ));
}

#[test]
fn deterministic_from_the_seed() {
    let run = |seed: u64| {
        let cfg = SimConfig {
            rate_hz: 100.0,
            duration_s: 1.0,
            errors: ImuErrors::preset(Grade::Tactical, seed),
            seed,
        };
        Simulator::stationary((0.7, 0.1, 10.0), Euler::default(), cfg)
            .unwrap()
            .map(|x| x.0)
            .collect::<Vec<_>>()
    };
    assert_eq!(run(5), run(5));
    assert_ne!(run(5), run(6));
}

#[test]
fn truth_csv_has_one_line_per_sample() {
    let sim = Simulator::stationary(
        (0.7, 0.1, 10.0),
        Euler::from_degrees(0.0, 0.0, 45.0),
        config(50.0, 1.0),
    )
    .unwrap();
    let mut w = TruthCsvWriter::new(Vec::new()).unwrap();
    for (_, truth) in sim {
        w.write(&truth).unwrap();
    }
    let text = String::from_utf8(w.finish().unwrap()).unwrap();
    let lines: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(lines.len(), 51);
    assert_eq!(lines[0], ins_driver::truth::TRUTH_CSV_HEADER);
    let last: Vec<f64> = lines[50].split(',').map(|x| x.parse().unwrap()).collect();
    assert_eq!(last.len(), 17);
    assert_eq!(last[0], 49.0);
    assert!((last[1] - 1.0).abs() < 1e-12);
    assert!((last[2] - 0.7f64.to_degrees()).abs() < 1e-9);
    assert!((last[10] - 45.0).abs() < 1e-9);
}

/// On a rate table turning at ω about body axis a, ω_ib^b = ω a + C_n^b(t) ω_ie^n; over whole
/// turns the Earth-rate part perpendicular to a averages out, leaving ω + a·ω_ie^b(0) along a.
#[test]
fn rate_table_turns_at_the_table_rate() {
    let lat = 35f64.to_radians();
    let initial = Euler::from_degrees(0.0, 0.0, 20.0);
    let rate = 30f64.to_radians();
    let table = ins_driver::trajectory::RateTable {
        lat,
        lon: 1.0,
        h: 50.0,
        initial,
        axis: [0.0, 0.0, 1.0],
        rate,
    };
    let turns_s = 360.0 / 30.0 * 2.0; // two full turns
    let sim = Simulator::rate_table(table, config(200.0, turns_s)).unwrap();
    let mut sum = Vector3::zeros();
    let mut last = None;
    for (imu, truth) in sim {
        sum += v(imu.dtheta);
        last = Some(truth);
    }
    let w_ie_b0 = initial.to_dcm().transpose() * Vector3::new(0.0, U * lat.cos(), U * lat.sin());
    let expected_z = (rate + w_ie_b0.z) * turns_s;
    assert!(
        (sum.z - expected_z).abs() < 1e-12 * expected_z,
        "{} vs {expected_z}",
        sum.z
    );
    assert!(sum.x.abs() < 1e-9 && sum.y.abs() < 1e-9, "{sum}");
    // After two whole turns (counter-clockwise about up) the heading is back to 20°.
    let h = last.unwrap().heading.to_degrees();
    assert!((h - 20.0).abs() < 1e-6, "{h}");
}
