//! Alignment on the driver's full sensor models (bias, scale, misalignment, Gauss–Markov
//! drift, white noise, quantization): navigation grade within the physics limits plus a noise
//! term (derived in `common`), tactical grade with an honest (larger) 1σ.

mod common;

use common::{limits, simulate, tilt_error};
use ins_alignment::{
    AlignmentConfig, AlignmentOutcome, LoopAligner, Site, run_default_alignment_with,
};
use ins_driver::sensor::Grade;
use ins_navmath::earth::EARTH_RATE;
use ins_navmath::rotation::{Euler, wrap_pi};

fn align(
    samples: Vec<ins_driver::ImuRecord>,
    site: Site,
    cfg: AlignmentConfig,
) -> AlignmentOutcome {
    let mut a = LoopAligner::new(site, cfg);
    run_default_alignment_with(&mut a, samples).unwrap()
}

fn cases() -> Vec<(u64, Site, Euler)> {
    vec![
        (
            1,
            Site::from_degrees(30.0, 10.0, 100.0),
            Euler::from_degrees(1.0, -2.0, 45.0),
        ),
        (
            2,
            Site::from_degrees(-45.0, 150.0, 0.0),
            Euler::from_degrees(-5.0, 3.0, 200.0),
        ),
        (
            3,
            Site::from_degrees(60.0, 20.0, 400.0),
            Euler::from_degrees(0.0, 0.0, 300.0),
        ),
        (
            4,
            Site::from_degrees(5.0, -70.0, 2500.0),
            Euler::from_degrees(8.0, 6.0, 120.0),
        ),
        (
            5,
            Site::from_degrees(34.246048, 108.909664, 380.0),
            Euler::from_degrees(0.3, 0.8, 90.6),
        ),
        (
            6,
            Site::from_degrees(-70.0, 0.0, 0.0),
            Euler::from_degrees(-3.0, -4.0, 10.0),
        ),
    ]
}

#[test]
fn navigation_grade_with_noise_meets_the_limits() {
    let cfg = AlignmentConfig::default();
    println!(
        "{:>5} {:>6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "seed", "lat°", "tilt\"", "limit\"", "noise\"", "head°", "limit°", "noise°", "1σ°"
    );
    let mut worst: (f64, f64) = (0.0, 0.0);
    for (seed, site, truth) in cases() {
        let r = simulate(Grade::Navigation, seed, site, truth, 600.0);
        let out = align(r.samples.clone(), site, cfg);
        assert!(out.motion_at.is_none(), "seed {seed}: motion reported");
        // The default schedule: 10 s coarse, 60 s fine leveling, gyrocompassing to 600 s.
        let lim = limits(&r, &site, &cfg, 60.0, 530.0);
        let est = out.last.euler;
        let tilt = tilt_error(&est, &truth);
        let head = wrap_pi(est.heading - truth.heading).abs();
        let asec = |x: f64| x.to_degrees() * 3600.0;
        println!(
            "{seed:>5} {:>6.1} {:>8.2} {:>8.2} {:>8.2} {:>8.4} {:>8.4} {:>8.4} {:>8.4}",
            site.latitude.to_degrees(),
            asec(tilt),
            asec(lim.tilt()),
            asec(lim.tilt_noise),
            head.to_degrees(),
            lim.heading().to_degrees(),
            lim.heading_noise.to_degrees(),
            out.last.sigma[2].to_degrees()
        );
        worst = (
            worst.0.max(tilt / lim.tilt()),
            worst.1.max(head / lim.heading()),
        );
        assert!(tilt <= lim.tilt(), "seed {seed}: tilt {}\"", asec(tilt));
        assert!(
            head <= lim.heading(),
            "seed {seed}: heading {}° > {}°",
            head.to_degrees(),
            lim.heading().to_degrees()
        );
    }
    println!(
        "worst tilt/limit {:.2}, heading/limit {:.2}",
        worst.0, worst.1
    );
}

#[test]
fn tactical_grade_aligns_with_an_honest_larger_sigma() {
    let site = Site::from_degrees(45.0, 10.0, 100.0);
    let truth = Euler::from_degrees(2.0, -1.0, 70.0);
    let mut worst: f64 = 0.0;
    for seed in 11..=16u64 {
        let tac = simulate(Grade::Tactical, seed, site, truth, 600.0);
        let nav = simulate(Grade::Navigation, seed, site, truth, 600.0);
        let tac_out = align(tac.samples.clone(), site, AlignmentConfig::tactical());
        let nav_out = align(nav.samples, site, AlignmentConfig::default());
        let e = tac_out.last.euler;
        let head = wrap_pi(e.heading - truth.heading).abs();
        let tilt = tilt_error(&e, &truth);
        let s = tac_out.last.sigma;
        let sn = nav_out.last.sigma;
        // The physics: δω_E/(U cos φ) (1 °/h per axis: several degrees at 45°).
        let expected = tac.dw_n.x / (EARTH_RATE * site.latitude.cos());
        println!(
            "seed {seed}: heading error {:.3}° (δω_E/Ω {:.3}°) 1σ {:.3}° (navigation 1σ {:.4}°), tilt {:.1}\" 1σ {:.1}\"",
            head.to_degrees(),
            expected.abs().to_degrees(),
            s[2].to_degrees(),
            sn[2].to_degrees(),
            tilt.to_degrees() * 3600.0,
            s[0].to_degrees() * 3600.0
        );
        assert!(tac_out.motion_at.is_none(), "seed {seed}: motion reported");
        assert!(head <= 3.0 * s[2], "seed {seed}: heading beyond 3σ");
        assert!(
            tilt <= 3.0 * s[0].hypot(s[1]),
            "seed {seed}: tilt beyond 3σ"
        );
        assert!(s[2] > 10.0 * sn[2], "seed {seed}: tactical 1σ not larger");
        assert!(s[0] > sn[0], "seed {seed}: tactical tilt 1σ not larger");
        worst = worst.max(head / s[2]);
    }
    println!("worst heading error / 1σ: {worst:.2}");
}
