//! The shared car drive with the README's outage test: prints the table (per outage its
//! start and largest horizontal error; their mean and worst; the aided RMS; the heading
//! alignment; the run time).
//!
//! Run: `cargo run --release -p ins-aiding --example gnss_drive`.

#[path = "../tests/common/drive_data.rs"]
mod drive_data;

use std::error::Error;

use ins_aiding::MeasurementKind;
use ins_aiding::drive::DriveConfig;
use ins_aiding::drive::score::summarize;

fn main() -> Result<(), Box<dyn Error>> {
    let drive = drive_data::Drive::load();
    let config = DriveConfig::consumer_car_outage_test(drive.span_s());
    let outages = config.outages.clone();
    let (run, wall) = drive.run(config);
    let start = run.start().ok_or("never aligned")?;
    let first = run.first_fix_ns().ok_or("no fix")?;
    let s = summarize(run.fix_errors(), &outages, 1.0);
    println!("outage  start [s]  fixes  max error [m]  at [s]  end error [m]");
    for o in &s.outages {
        println!(
            "{:>6}  {:>9.1}  {:>5}  {:>13.2}  {:>6.2}  {:>13.2}",
            o.index + 1,
            o.start_s,
            o.fixes,
            o.max_error,
            o.at_s,
            o.end_error
        );
    }
    println!(
        "mean of the maxima {:.2} m, worst {:.2} m",
        s.mean_max, s.worst
    );
    println!(
        "aided horizontal RMS over {} fixes: prediction {:.3} m, stage output {:.3} m, after the update {:.3} m",
        s.aided_fixes, s.aided_rms_prior, s.aided_rms_stage, s.aided_rms_posterior
    );
    println!(
        "heading alignment at {:.2} s after the first fix (speed {:.2} m/s): heading {:.2}°, σ {:.2}°; leveling over {:.1} s: roll {:.3}°, pitch {:.3}°",
        (start.fix_t_ns - first) as f64 * 1e-9,
        start.fix_speed,
        ins_navmath::Euler::from_quat(&start.q_bn)
            .heading
            .to_degrees(),
        start.sigma.heading.to_degrees(),
        start.leveling.rest_s,
        start.leveling.roll.to_degrees(),
        start.leveling.pitch.to_degrees()
    );
    if let Some(a) = run.aiding() {
        let c = a.filter().counters();
        for k in MeasurementKind::ALL {
            let k_c = c.get(k);
            if k_c.used + k_c.rejected_gate > 0 {
                println!(
                    "  {k:?}: used {}, gated {}, mean NIS {:.2}",
                    k_c.used,
                    k_c.rejected_gate,
                    k_c.nis_sum / k_c.used.max(1) as f64
                );
            }
        }
    }
    if let Ok(path) = std::env::var("GNSS_DRIVE_DUMP") {
        use std::io::Write;
        let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
        writeln!(out, "t_rel,outage,stage,prior,posterior")?;
        for e in run.fix_errors() {
            writeln!(
                out,
                "{:.3},{},{:.4},{:.4},{:.4}",
                e.t_rel_s,
                e.outage.map_or(-1, |o| o as i64),
                e.stage,
                e.prior,
                e.posterior
            )?;
        }
    }
    let n = drive.imu.len() as f64;
    println!(
        "run time {:.3} s for {} samples ({:.2} µs per sample), of which the aiding stage {:.3} s ({:.2} µs per sample)",
        wall.as_secs_f64(),
        drive.imu.len(),
        wall.as_secs_f64() * 1e6 / n,
        run.aiding_time().as_secs_f64(),
        run.aiding_time().as_secs_f64() * 1e6 / n
    );
    Ok(())
}
