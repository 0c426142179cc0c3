//! Replay a file and print the mean specific force and rate, the report and the reading rate.
//!
//! `cargo run --release -p ins-imu --example replay_stats -- FILE`

use std::time::Instant;

use ins_imu::{Format, Replay, ReplayConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args().nth(1).ok_or("usage: replay_stats FILE")?;
    let format = Format::detect(&path).ok_or("unknown extension")?;
    let start = Instant::now();
    let mut replay = Replay::open(&path, format, ReplayConfig::default())?;
    let (mut f, mut w, mut n) = ([0.0; 3], [0.0; 3], 0u64);
    let mut result = Ok(());
    for sample in replay.by_ref() {
        match sample {
            Ok(s) => {
                for i in 0..3 {
                    f[i] += s.specific_force()[i];
                    w[i] += s.rate()[i];
                }
                n += 1;
            }
            Err(e) => result = Err(e),
        }
    }
    let elapsed = start.elapsed().as_secs_f64();
    let f = f.map(|x| x / n as f64);
    let w = w.map(|x| x / n as f64);
    let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    println!(
        "{n} samples in {elapsed:.3} s = {:.0} samples/s",
        n as f64 / elapsed
    );
    println!("mean f = {f:?} |f| = {:.6} m/s²", norm(f));
    println!("mean w = {w:?} |w| = {:.6e} rad/s", norm(w));
    println!("{}", replay.report());
    result?;
    Ok(())
}
