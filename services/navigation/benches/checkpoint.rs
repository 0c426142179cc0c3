//! Cost of a checkpoint of the navigation stage (the largest: its state plus the last 64
//! solutions for re-publication) against the cost of the samples it covers: a plain `Instant`
//! loop. Run: `cargo bench -p ins-navigation --bench checkpoint`.
//!
//! Prints the time per checkpoint (state capture + bincode), its size, the time per sample of
//! the stage's own processing, and the checkpoint cost spread over the samples of one
//! `checkpoint_s` = 1 s at 200 Hz.

use std::hint::black_box;
use std::time::Instant;

use ins_messages::{AttitudeSample, CMD_HAS_INITIAL_STATE, Header, Mode, ModeCommand};
use ins_navigation::{NavigationOptions, NavigationStage};

const RATE_HZ: f64 = 200.0;

fn sample(seq: u64) -> AttitudeSample {
    let dt = 1.0 / RATE_HZ;
    AttitudeSample {
        header: Header {
            imu_seq: seq,
            sensor_time_ns: ((seq + 1) as f64 * dt * 1e9) as i64,
            ..Header::default()
        },
        q_bn: [1.0, 0.0, 0.0, 0.0],
        // Level and at rest, close to cancelling gravity: a realistic state, not a trivial one.
        dv_n: [1e-6, -2e-6, 9.8153 * dt],
        dt,
        mode: Mode::Navigate as u32,
        reserved: 0,
    }
}

fn main() {
    let mut st = NavigationStage::new(NavigationOptions::default());
    st.on_command(&ModeCommand {
        header: Header::default(),
        command_id: 1,
        mode: Mode::Navigate as u32,
        flags: CMD_HAS_INITIAL_STATE,
        q_bn: [1.0, 0.0, 0.0, 0.0],
        position: [55.75f64.to_radians(), 37.62f64.to_radians(), 150.0],
        vel_enu: [0.0; 3],
        ..ModeCommand::default()
    });
    let samples = 400_000u64;
    let mut out = 0u64;
    let t0 = Instant::now();
    for k in 0..samples {
        st.push_attitude(sample(k));
        st.process(&mut |s| out = out.wrapping_add(black_box(s.header.imu_seq)))
            .expect("navigation");
    }
    let per_sample_ns = t0.elapsed().as_secs_f64() * 1e9 / samples as f64;
    let reps = 20_000;
    let mut bytes = 0usize;
    let t1 = Instant::now();
    for _ in 0..reps {
        let b = ins_runtime::checkpoint::to_bytes(black_box(&st.checkpoint())).expect("encode");
        bytes = b.len();
        black_box(b);
    }
    let per_cp_ns = t1.elapsed().as_secs_f64() * 1e9 / reps as f64;
    println!("navigation stage, {samples} samples at {RATE_HZ} Hz ({out} checksum)");
    println!("  processing per sample:            {per_sample_ns:9.0} ns");
    println!("  checkpoint (capture + bincode):   {per_cp_ns:9.0} ns, {bytes} bytes");
    println!(
        "  checkpoint per sample, 1 s cadence: {:9.1} ns ({:.2} % of the processing)",
        per_cp_ns / RATE_HZ,
        100.0 * per_cp_ns / RATE_HZ / per_sample_ns
    );
}
