//! Numerical health of P over a long run: 4 h of 10 Hz propagation along the road drive with
//! GNSS at 1 Hz and the NHC at 10 Hz, all 21 states active. P must stay exactly symmetric,
//! positive definite (Cholesky every step; the eigenvalues of the correlation matrix, which
//! are scale free, every 10 minutes) and bounded by what the measurements and the process
//! model allow.

use ins_aiding::dynamics::process_noise_density;
use ins_aiding::measurement::{GnssPosition, GnssQuality, GnssVelocity, Measurement};
use ins_aiding::{ErrorStateFilter, FilterConfig, ImuNoise, NavPoint, state};
use ins_navmath::reference::true_state;
use nalgebra::{Cholesky, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::sim::{ELL, normal3, road_vehicle};

const HOURS: f64 = 4.0;
const STEP: f64 = 0.1;

fn long_run(noise: ImuNoise, name: &str) {
    let cfg = FilterConfig {
        noise,
        scale_factors: true,
        lever_arm_b: [0.2, 1.0, 1.2],
        gate_probability: 0.9999,
        ..Default::default()
    };
    let mut f = ErrorStateFilter::new(cfg).expect("config");
    let sigma0: Vec<f64> = (0..state::N).map(|i| f.sigma(i)).collect();
    let qc = process_noise_density(&cfg.noise, true);
    let traj = road_vehicle();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let n = (HOURS * 3600.0 / STEP).round() as u64;
    let (mut min_corr_eig, mut max_eig) = (f64::MAX, 0.0f64);
    for k in 1..=n {
        let t = k as f64 * STEP;
        let s = true_state(&traj, t, &ELL);
        let nav = NavPoint {
            t,
            imu_seq: k,
            dt: STEP,
            lat: s.lat,
            lon: s.lon,
            h: s.h,
            v_enu: s.v_enu,
            q_bn: s.q_bn,
            f_b: s.f_b,
            omega_b: s.omega_ib_b,
        };
        f.propagate(&nav.linearization(), STEP);
        if k % 10 == 0 {
            // Innovations drawn from R (what a consistent measurement gives at x = 0); P's
            // evolution does not depend on them, the gate would only skip updates.
            let d = normal3(&mut rng, [1.0; 3]);
            let (r_m, r_n) = ELL.radii(s.lat);
            let pos = GnssPosition {
                lat: s.lat + d.y / (r_m + s.h),
                lon: s.lon + d.x / ((r_n + s.h) * s.lat.cos()),
                h: s.h + d.z,
                sigma_enu: [1.0; 3],
                quality: GnssQuality::Fixed,
            };
            let lever = Vector3::from(cfg.lever_arm_b);
            let v = s.v_enu + s.c_bn * s.omega_ib_b.cross(&lever) + normal3(&mut rng, [0.05; 3]);
            let vel = GnssVelocity {
                v_enu: v.into(),
                sigma_enu: [0.05; 3],
                quality: GnssQuality::Fixed,
            };
            f.update(&nav, &Measurement::GnssPosition(pos));
            f.update(&nav, &Measurement::GnssVelocity(vel));
        }
        f.update(&nav, &Measurement::NonHolonomic);
        f.take_correction();
        let p = f.covariance();
        assert_eq!(*p, p.transpose(), "{name}: not symmetric at step {k}");
        assert!(
            Cholesky::new(*p).is_some(),
            "{name}: not positive definite at step {k}"
        );
        if k % 6000 == 0 {
            let d = p.map_diagonal(|x| 1.0 / x.sqrt());
            let corr =
                nalgebra::Matrix::from_diagonal(&d) * p * nalgebra::Matrix::from_diagonal(&d);
            let eig = corr.symmetric_eigenvalues();
            min_corr_eig = min_corr_eig.min(eig.min());
            max_eig = max_eig.max(p.symmetric_eigenvalues().max());
            assert!(
                eig.min() > 0.0,
                "{name}: correlation eigenvalue {} at {t} s",
                eig.min()
            );
            for (i, s0) in sigma0.iter().enumerate() {
                let s = f.sigma(i);
                // Bounded by the process model alone: a sensor state can be no less certain
                // than unobserved since the start, σ0² + q t (random walk of density q;
                // scale factors are constants, q = 0).
                let bound = (s0 * s0 + qc[i] * t).sqrt();
                assert!(
                    s <= bound * 1.0001,
                    "{name}: state {i} σ {s} > {bound} at {t} s"
                );
            }
            let [e, nn, u] = f.sigma_enu();
            assert!(
                e.max(nn).max(u) < 1.0,
                "{name}: position σ above the GNSS σ at {t} s"
            );
        }
    }
    eprintln!(
        "{name}: {HOURS} h at {} Hz: P symmetric and positive definite throughout; smallest correlation eigenvalue {min_corr_eig:.2e}, largest eigenvalue of P {max_eig:.2e}; final σ: position {:?} m, heading {:.3e} rad",
        1.0 / STEP,
        f.sigma_enu(),
        f.heading_sigma()
    );
}

#[test]
fn covariance_stays_symmetric_positive_definite_and_bounded_for_hours() {
    std::thread::scope(|s| {
        s.spawn(|| long_run(ImuNoise::navigation(), "navigation"));
        long_run(ImuNoise::consumer_mems(), "consumer MEMS");
    });
}
