//! Simulate a short scripted drive with a sensor preset and write the IMU CSV (replayable
//! with `Format::Csv`) and the truth CSV; prints the simulation rate.
//!
//! `cargo run --release -p ins-driver --example simulate -- imu.csv truth.csv [nav|tactical|mems] [seed]`

use std::time::Instant;

use ins_driver::sensor::{Grade, ImuErrors};
use ins_driver::sim::{SimConfig, Simulator};
use ins_driver::trajectory::{Script, Segment, Vibration};
use ins_driver::{ImuCsvWriter, TruthCsvWriter};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [imu_path, truth_path, rest @ ..] = args.as_slice() else {
        return Err("usage: simulate IMU.csv TRUTH.csv [nav|tactical|mems] [seed]".into());
    };
    let grade = match rest.first().map(String::as_str) {
        None | Some("tactical") => Grade::Tactical,
        Some("nav") => Grade::Navigation,
        Some("mems") => Grade::ConsumerMems,
        Some(other) => return Err(format!("unknown grade {other}").into()),
    };
    let seed: u64 = rest.get(1).map_or(Ok(1), |s| s.parse())?;
    let script = Script::new(
        34.246f64.to_radians(),
        108.91f64.to_radians(),
        380.0,
        0.0,
        0.5,
    )
    .then(Segment::Hold { duration: 60.0 })
    .then(Segment::Accelerate {
        duration: 10.0,
        accel: 2.0,
    })
    .then_vibrating(
        Segment::Hold { duration: 30.0 },
        Vibration {
            amplitude: [2e-4, 2e-4, 1e-4],
            freq_hz: 9.0,
        },
    )
    .then(Segment::Turn {
        duration: 30.0,
        rate: 3f64.to_radians(),
    })
    .then(Segment::Climb {
        duration: 30.0,
        height_change: 40.0,
    })
    .then(Segment::Accelerate {
        duration: 10.0,
        accel: -2.0,
    })
    .then(Segment::Hold { duration: 10.0 });
    let config = SimConfig {
        rate_hz: 100.0,
        duration_s: script.duration(),
        errors: ImuErrors::preset(grade, seed),
        seed,
    };
    let sim = Simulator::scripted(script, config)?;
    let mut imu = ImuCsvWriter::create(imu_path)?;
    let mut truth = TruthCsvWriter::create(truth_path)?;
    let start = Instant::now();
    let mut n = 0u64;
    for (sample, t) in sim {
        imu.write(&sample)?;
        truth.write(&t)?;
        n += 1;
    }
    imu.finish()?;
    truth.finish()?;
    let s = start.elapsed().as_secs_f64();
    println!(
        "{n} samples in {s:.2} s = {:.0} samples/s ({grade:?}, seed {seed})",
        n as f64 / s
    );
    Ok(())
}
