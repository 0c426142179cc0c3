//! Cost of the filter's steps: one propagation per IMU sample (Δt = 10 ms) and per decimated
//! step (Δt = 100 ms) with all 21 states and with the 15 of no scale factors, the dense
//! discretization and Van Loan's exact reference for comparison, one update of each kind, and
//! the `AidedFilter` per IMU sample at 100 Hz. A plain `Instant` loop; the updates restore
//! the covariance before each call (its copy is timed and subtracted), so every update works on
//! the same P.
//!
//! Run: `cargo bench -p ins-aiding --bench filter`.

use std::hint::black_box;
use std::time::Instant;

use ins_aiding::dynamics::{discretize, process_noise_density, system_matrix, van_loan};
use ins_aiding::measurement::{
    GnssPosition, GnssQuality, GnssVelocity, HeightFix, Measurement, ZeroRate,
};
use ins_aiding::{AidedFilter, ErrorStateFilter, FilterConfig, ImuNoise, NavPoint};
use ins_navmath::Ellipsoid;
use ins_navmath::reference::{RoadVehicle, true_state};

fn nav_at(traj: &RoadVehicle, t: f64, seq: u64) -> NavPoint {
    let s = true_state(traj, t, &Ellipsoid::WGS84);
    NavPoint {
        t,
        imu_seq: seq,
        dt: 0.01,
        lat: s.lat,
        lon: s.lon,
        h: s.h,
        v_enu: s.v_enu,
        q_bn: s.q_bn,
        f_b: s.f_b,
        omega_b: s.omega_ib_b,
    }
}

/// Mean time per call [ns] of `f` over `n` calls.
fn time(n: u32, mut f: impl FnMut()) -> f64 {
    let t0 = Instant::now();
    for _ in 0..n {
        f();
    }
    t0.elapsed().as_nanos() as f64 / f64::from(n)
}

fn main() {
    let traj = RoadVehicle::standard(Ellipsoid::WGS84, 0.9, 0.2, 150.0, 0.5);
    let nav = nav_at(&traj, 100.0, 10_000);
    let cfg = FilterConfig {
        noise: ImuNoise::tactical(),
        scale_factors: true,
        lever_arm_b: [0.2, 1.0, 1.2],
        ..Default::default()
    };
    for scale_factors in [true, false] {
        let cfg = FilterConfig {
            scale_factors,
            ..cfg
        };
        let states = if scale_factors { 21 } else { 15 };
        println!("-- {states} states");
        let mut f = ErrorStateFilter::new(cfg).expect("config");
        propagation(&mut f, &nav);
        let (pos, vel) = updates(&mut f, &nav);
        driver(&traj, cfg, &pos, &vel);
    }
}

/// One propagation per IMU sample and per decimated step, and Van Loan's reference.
fn propagation(f: &mut ErrorStateFilter, nav: &NavPoint) {
    let at = nav.linearization();
    for (label, dt) in [
        ("per IMU sample (10 ms)", 0.01),
        ("decimated (100 ms)", 0.1),
    ] {
        let ns = time(20_000, || {
            black_box(f.propagate(black_box(&at), dt));
        });
        println!("propagate {label}: {:.1} µs", ns / 1e3);
    }
    let fm = system_matrix(f.model(), &at);
    let q = process_noise_density(&f.config().noise, f.config().scale_factors);
    let p = *f.covariance();
    let ns = time(5_000, || {
        let (phi, qk) = discretize(black_box(&fm), &q, 0.1);
        black_box(phi * p * phi.transpose() + qk);
    });
    println!(
        "  (the dense path it replaced, Φ to 4th order and Φ P Φᵀ in 21 × 21, 100 ms: {:.1} µs)",
        ns / 1e3
    );
    let ns = time(500, || {
        black_box(van_loan(black_box(&fm), &q, 0.1));
    });
    println!(
        "  (Van Loan's exact reference, 42×42 exponential: {:.1} µs)",
        ns / 1e3
    );
}

/// One update of each kind on the same P; returns the GNSS fixes used.
fn updates(f: &mut ErrorStateFilter, nav: &NavPoint) -> (GnssPosition, GnssVelocity) {
    let nav = *nav;
    let (r_m, r_n) = Ellipsoid::WGS84.radii(nav.lat);
    let pos = GnssPosition {
        lat: nav.lat + 0.3 / (r_m + nav.h),
        lon: nav.lon - 0.2 / ((r_n + nav.h) * nav.lat.cos()),
        h: nav.h,
        sigma_enu: [1.0; 3],
        quality: GnssQuality::Fixed,
    };
    let vel = GnssVelocity {
        v_enu: nav.v_enu.into(),
        sigma_enu: [0.05; 3],
        quality: GnssQuality::Fixed,
    };
    // A ZARU consistent with the state (the Earth rate in body axes), so that the gate passes.
    let zaru = ZeroRate {
        omega_b: (nav.c_bn().transpose() * ins_navmath::earth_rate_n(nav.lat)).into(),
        interval: 0.1,
    };
    let base = f.clone();
    let copy = time(200_000, || {
        f.clone_from(black_box(&base));
    });
    for (label, m) in [
        ("GNSS position (3)", Measurement::GnssPosition(pos)),
        ("GNSS velocity (3)", Measurement::GnssVelocity(vel)),
        ("ZUPT (3)", Measurement::ZeroVelocity),
        ("ZARU (3)", Measurement::ZeroRate(zaru)),
        ("NHC (2)", Measurement::NonHolonomic),
        (
            "height (1)",
            Measurement::Height(HeightFix {
                h: nav.h,
                sigma: 2.0,
            }),
        ),
    ] {
        f.clone_from(&base);
        assert!(
            f.update(&nav, &m).accepted(),
            "{label}: the timed update must be used"
        );
        let ns = time(100_000, || {
            f.clone_from(&base);
            black_box(f.update(black_box(&nav), &m));
        });
        println!("update {label}: {:.1} µs", (ns - copy) / 1e3);
    }
    (pos, vel)
}

/// The driver at 100 Hz over 60 s of the drive.
fn driver(traj: &RoadVehicle, cfg: FilterConfig, pos: &GnssPosition, vel: &GnssVelocity) {
    // The driver at 100 Hz: GNSS at 1 Hz, NHC at 10 Hz, D = 64, decimation 1 and 10.
    let navs: Vec<NavPoint> = (1..=6000u64)
        .map(|k| nav_at(traj, k as f64 * 0.01, k))
        .collect();
    for decimation in [1, 10] {
        let cfg = FilterConfig { decimation, ..cfg };
        let mut af = AidedFilter::new(cfg).expect("config");
        let t0 = Instant::now();
        for n in &navs {
            let mut m = Vec::with_capacity(3);
            if n.imu_seq % 100 == 0 {
                m.push(Measurement::GnssPosition(GnssPosition {
                    lat: n.lat,
                    lon: n.lon,
                    h: n.h,
                    ..*pos
                }));
                m.push(Measurement::GnssVelocity(GnssVelocity {
                    v_enu: n.v_enu.into(),
                    ..*vel
                }));
            }
            if n.imu_seq % 10 == 0 {
                m.push(Measurement::NonHolonomic);
            }
            black_box(af.step(n, &m).expect("valid"));
        }
        let ns = t0.elapsed().as_nanos() as f64 / navs.len() as f64;
        println!(
            "AidedFilter::step at 100 Hz (GNSS 1 Hz, NHC 10 Hz, D = 64), decimation {decimation}: {:.1} µs per IMU sample, {:.2} % of one core",
            ns / 1e3,
            ns / 1e7 * 100.0
        );
    }
}
