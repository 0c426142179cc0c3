//! Decode rate of the Xsens MTData2 decoder on this machine: frames of a turning, accelerating
//! body (PacketCounter, SampleTimeFine, DeltaQ, DeltaV, StatusWord; float32, as an MTi sends
//! them) written by the encoder, then decoded from 4 KiB reads.
//!
//!     cargo run --release -p ins-imu --example xsens_rate [FRAMES]

use std::time::Instant;

use ins_imu::ImuRecord;
use ins_imu::xsens::{Decoder, DecoderConfig, Encoder, Format, Mount};

fn main() {
    let n: u64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(400_000);
    let rate = 400.0;
    let mut enc = Encoder::new(Format::Float32, Mount::default(), rate);
    let mut bytes = Vec::new();
    for k in 0..n {
        let t = k as f64 / rate;
        let r = ImuRecord {
            seq: k,
            t_ns: 0,
            dt: 1.0 / rate,
            dtheta: [1e-4 * t.sin(), 2e-4, -1e-4 * t.cos()],
            dv: [1e-3, 2e-3 * t.sin(), 0.0245],
            status: 0,
        };
        bytes.extend(enc.frame(&r));
    }
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let mut dec = Decoder::new(DecoderConfig {
            rate_hz: Some(rate),
            mount: Mount::default(),
        });
        let start = Instant::now();
        let mut got = 0u64;
        let mut check = 0.0;
        for piece in bytes.chunks(4096) {
            dec.push(piece);
            while let Some(r) = dec.next_record() {
                let r = r.expect("valid frames");
                check += r.dtheta[0];
                got += 1;
            }
        }
        let s = start.elapsed().as_secs_f64();
        assert_eq!(got, n, "{check}");
        best = best.min(s);
    }
    println!(
        "{n} frames of {} bytes: {:.2} M frames/s, {:.0} MB/s, {:.0} ns per frame \
         ({:.0}x a 400 Hz MTi)",
        bytes.len() as u64 / n,
        n as f64 / best / 1e6,
        bytes.len() as f64 / best / 1e6,
        best / n as f64 * 1e9,
        n as f64 / best / 400.0
    );
}
