//! The robustness of the tuned drive: the README's outage test with each main parameter of
//! [`DriveConfig::consumer_car`] doubled and halved, and each choice switched off, one at a
//! time. Prints one line per variant: mean and worst of the per-outage maxima, the aided RMS
//! (prediction), the gate's rejections and resets.
//!
//! Run: `cargo run --release -p ins-aiding --example gnss_drive_sweep`.

#[path = "../tests/common/drive_data.rs"]
mod drive_data;

use std::error::Error;

use ins_aiding::MeasurementKind;
use ins_aiding::drive::DriveConfig;
use ins_aiding::drive::score::summarize;

type Edit = fn(&mut DriveConfig, f64);
type Switch = fn(&mut DriveConfig);

/// The parameters scaled ×2 and ÷2 (name, edit with the factor).
fn scaled() -> Vec<(&'static str, Edit)> {
    vec![
        ("gyro white noise (tilt and Up)", |c, k| {
            c.filter.noise.angle_random_walk *= k;
            c.filter.noise.vertical_angle_random_walk *= k;
        }),
        ("accelerometer white noise", |c, k| {
            c.filter.noise.velocity_random_walk *= k
        }),
        ("gyro bias instability", |c, k| {
            c.filter.noise.gyro_bias_instability *= k
        }),
        ("accelerometer bias instability", |c, k| {
            c.filter.noise.accel_bias_instability *= k
        }),
        ("initial horizontal accelerometer bias σ", |c, k| {
            c.filter.noise.accel_bias_initial *= k
        }),
        ("NHC σ lateral", |c, k| c.filter.nhc_sigma[0] *= k),
        ("NHC σ vertical", |c, k| c.filter.nhc_sigma[1] *= k),
        ("NHC lever arm", |c, k| {
            for v in c.filter.nhc_lever_arm_b.iter_mut() {
                *v *= k;
            }
        }),
        ("NHC minimum speed", |c, k| c.nhc.min_speed *= k),
        ("GNSS σ (fixed-solution factor)", |c, k| {
            c.filter.quality.fixed *= k
        }),
        ("ZUPT σ", |c, k| c.filter.zupt_sigma *= k),
        ("ZUPT detector thresholds", |c, k| {
            c.zupt.detector.max_force_std *= k;
            c.zupt.detector.max_rate *= k;
        }),
        ("heading speed threshold", |c, k| {
            if let ins_aiding::drive::align::HeadingSource::FromMotion { min_speed } =
                &mut c.alignment.heading
            {
                *min_speed *= k;
            }
        }),
    ]
}

/// The choices switched (name, edit).
fn switched() -> Vec<(&'static str, Switch)> {
    vec![
        ("scale-factor states on", |c| c.filter.scale_factors = true),
        ("Gauss-Markov biases", |c| {
            c.filter.bias_process = ins_aiding::BiasProcess::GaussMarkov
        }),
        ("NHC off", |c| c.nhc.enabled = false),
        ("NHC at the IMU (no lever arm)", |c| {
            c.filter.nhc_lever_arm_b = [0.0; 3]
        }),
        ("ZUPT/ZARU off", |c| c.zupt.enabled = false),
        ("IMU clock offset tracked", |c| c.clock.enabled = true),
        ("GNSS velocity taken as instantaneous", |c| {
            c.gnss_velocity_delay_s = 0.0
        }),
        ("GNSS velocity not used", |c| c.gnss_velocity = false),
        ("one ARW for all axes", |c| {
            c.filter.noise.vertical_angle_random_walk = 0.0
        }),
        ("decimation 1 (propagate every sample)", |c| {
            c.filter.decimation = 1
        }),
        ("feedback lag D = 0", |c| c.filter.feedback_lag = 0),
    ]
}

fn line(drive: &drive_data::Drive, name: &str, c: DriveConfig) {
    let outages = c.outages.clone();
    let (run, _) = drive.run(c);
    let s = summarize(run.fix_errors(), &outages, 1.0);
    let a = run.aiding().expect("navigating");
    let p = a.filter().counters().get(MeasurementKind::GnssPosition);
    let maxima: Vec<String> = s
        .outages
        .iter()
        .map(|o| format!("{:.1}", o.max_error))
        .collect();
    println!(
        "{name:<44} {:>5.2} {:>5.2} {:>6.3} {:>4} {:>3}  [{}]",
        s.mean_max,
        s.worst,
        s.aided_rms_prior,
        p.rejected_gate,
        a.resets(),
        maxima.join(" ")
    );
}

fn main() -> Result<(), Box<dyn Error>> {
    let drive = drive_data::Drive::load();
    let base = DriveConfig::consumer_car_outage_test(drive.span_s());
    println!(
        "{:<44} {:>5} {:>5} {:>6} {:>4} {:>3}  per outage [m]",
        "variant", "mean", "worst", "RMS", "gate", "rst"
    );
    line(&drive, "tuned", base.clone());
    for (name, edit) in scaled() {
        for (k, tag) in [(2.0, "×2"), (0.5, "÷2")] {
            let mut c = base.clone();
            edit(&mut c, k);
            line(&drive, &format!("{name} {tag}"), c);
        }
    }
    for (name, edit) in switched() {
        let mut c = base.clone();
        edit(&mut c);
        line(&drive, name, c);
    }
    Ok(())
}
