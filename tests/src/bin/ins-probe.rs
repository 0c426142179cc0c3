//! `ins-probe`: publishes or subscribes test streams on the INS services of a domain, and
//! prints a JSON report. Used by the multi-process tests and the IPC benchmark; also handy to
//! check by hand that a domain's shared memory works.
//!
//! ```text
//! ins-probe subscribe --domain d1 --instance sub --expect 1000 &
//! ins-probe publish --domain d1 --count 1000 --wait-ready sub
//! ```

use std::time::{Duration, Instant};

use clap::{Parser, Subcommand, ValueEnum};
use ins_messages::topics::{NavigationTopic, RawImuTopic};
use ins_messages::{Delivery, HEADER_END_OF_STREAM, StageId, StageState, Stamped, Topic};
use ins_runtime::{Flow, Stage, StageArgs, mono_ns};
use serde_json::json;

#[derive(Parser)]
#[command(about = "Publish or subscribe test streams on a domain's INS services")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum TopicArg {
    /// `ins/v1/imu/raw`.
    RawImu,
    /// `ins/v1/navigation/solution`.
    Navigation,
}

#[derive(Clone, Copy, ValueEnum)]
enum DeliveryArg {
    Lossless,
    Drop,
}

#[derive(Subcommand)]
enum Command {
    /// Publish `count` samples numbered 0.. (in `imu_seq`), then one end-of-stream sample.
    Publish {
        #[command(flatten)]
        stage: StageArgs,
        #[arg(long, value_enum, default_value = "raw-imu")]
        topic: TopicArg,
        #[arg(long)]
        count: u64,
        /// Samples per second; 0 publishes as fast as the subscribers allow.
        #[arg(long, default_value_t = 0.0)]
        rate: f64,
        #[arg(long, value_enum, default_value = "lossless")]
        delivery: DeliveryArg,
        /// Comma-separated instances that must report ready before the first sample.
        #[arg(long, value_delimiter = ',')]
        wait_ready: Vec<String>,
        /// After publishing, wait for this instance to report ready (a late subscriber),
        /// deliver the history to it, then send the end-of-stream sample.
        #[arg(long)]
        late: Option<String>,
        /// Seconds to wait for ready reports.
        #[arg(long, default_value_t = 30)]
        ready_timeout_s: u64,
    },
    /// Receive until the end-of-stream sample (or `expect` samples) and report.
    Subscribe {
        #[command(flatten)]
        stage: StageArgs,
        #[arg(long, value_enum, default_value = "raw-imu")]
        topic: TopicArg,
        /// Stop after this many samples (besides end of stream).
        #[arg(long)]
        expect: Option<u64>,
        /// Stop reading after this many samples, print `stalled`, and hang until killed.
        #[arg(long)]
        stall_after: Option<u64>,
        /// Give up after this many seconds without completing.
        #[arg(long, default_value_t = 120)]
        timeout_s: u64,
    },
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Publish {
            stage,
            topic,
            count,
            rate,
            delivery,
            wait_ready,
            late,
            ready_timeout_s,
        } => {
            let delivery = match delivery {
                DeliveryArg::Lossless => Delivery::Lossless,
                DeliveryArg::Drop => Delivery::DropAndCount,
            };
            let p = PublishPlan {
                count,
                rate,
                delivery,
                wait_ready,
                late,
                ready_timeout: Duration::from_secs(ready_timeout_s),
            };
            match topic {
                TopicArg::RawImu => publish::<RawImuTopic>(&stage, &p),
                TopicArg::Navigation => publish::<NavigationTopic>(&stage, &p),
            }
        }
        Command::Subscribe {
            stage,
            topic,
            expect,
            stall_after,
            timeout_s,
        } => {
            let p = SubscribePlan {
                expect,
                stall_after,
                timeout: Duration::from_secs(timeout_s),
            };
            match topic {
                TopicArg::RawImu => subscribe::<RawImuTopic>(&stage, &p),
                TopicArg::Navigation => subscribe::<NavigationTopic>(&stage, &p),
            }
        }
    };
    if let Err(e) = result {
        eprintln!("ins-probe: {e}");
        std::process::exit(1);
    }
}

struct PublishPlan {
    count: u64,
    rate: f64,
    delivery: Delivery,
    wait_ready: Vec<String>,
    late: Option<String>,
    ready_timeout: Duration,
}

type BoxError = Box<dyn std::error::Error + Send + Sync>;

fn publish<T: Topic>(args: &StageArgs, p: &PublishPlan) -> Result<(), BoxError> {
    let stage = Stage::new(args.init(StageId::Tool))?;
    let output = stage.publisher_with::<T>(p.delivery)?;
    let names: Vec<&str> = p.wait_ready.iter().map(String::as_str).collect();
    stage.wait_for_ready(&names, p.ready_timeout)?;
    stage.set_state(StageState::Running);
    let start = Instant::now();
    let period = if p.rate > 0.0 {
        Some(Duration::from_secs_f64(1.0 / p.rate))
    } else {
        None
    };
    for seq in 0..p.count {
        if let Some(period) = period {
            // Pacing a sensor-rate stream: sleep until this sample's due time.
            let due = start + period * seq as u32;
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        let mut sample = T::Payload::default();
        let h = sample.header_mut();
        h.imu_seq = seq;
        h.sensor_time_ns = (seq as i64) * 5_000_000;
        h.origin_mono_ns = mono_ns();
        output.publish(sample)?;
        if seq % 1024 == 0 {
            stage.heartbeat_if_due();
            if stage.termination_requested() {
                return Err("terminated".into());
            }
        }
    }
    let elapsed = start.elapsed().as_secs_f64();
    println!("published");
    if let Some(late) = &p.late {
        stage.wait_for_ready(&[late.as_str()], p.ready_timeout)?;
        output.update_connections();
    }
    let mut eos = T::Payload::default();
    eos.header_mut().imu_seq = p.count;
    eos.header_mut().flags = HEADER_END_OF_STREAM;
    output.publish(eos)?;
    stage.set_state(StageState::Finished);
    println!(
        "{}",
        json!({
            "published": p.count,
            "elapsed_s": elapsed,
            "rate_per_s": p.count as f64 / elapsed.max(1e-9),
            "dropped": stage.dropped(),
        })
    );
    Ok(())
}

struct SubscribePlan {
    expect: Option<u64>,
    stall_after: Option<u64>,
    timeout: Duration,
}

fn subscribe<T: Topic>(args: &StageArgs, p: &SubscribePlan) -> Result<(), BoxError> {
    let stage = Stage::new(args.init(StageId::Tool))?;
    let input = stage.subscriber::<T>()?;
    input.connect(p.timeout)?;
    stage.set_state(StageState::Ready);

    let mut seqs: Vec<u64> = Vec::new();
    let mut latencies: Vec<u64> = Vec::new();
    let mut eos = false;
    let start = Instant::now();
    let end = stage.run(&[&input], |_| {
        while let Some(s) = input.receive()? {
            let h = *s.header();
            if h.flags & HEADER_END_OF_STREAM != 0 {
                eos = true;
                return Ok(Flow::Finish);
            }
            latencies.push(mono_ns().saturating_sub(h.publish_mono_ns));
            seqs.push(h.imu_seq);
            if p.stall_after == Some(seqs.len() as u64) {
                println!("stalled");
                // Hang without reading, as a crashed or wedged consumer would, until killed.
                loop {
                    std::thread::sleep(Duration::from_secs(1));
                }
            }
            if p.expect == Some(seqs.len() as u64) {
                return Ok(Flow::Finish);
            }
        }
        if start.elapsed() > p.timeout {
            return Err(format!("timed out after {} samples", seqs.len()).into());
        }
        Ok(Flow::Continue)
    })?;

    let mut in_order = true;
    let mut duplicates = 0u64;
    let mut missing = 0u64;
    for w in seqs.windows(2) {
        if w[1] <= w[0] {
            in_order = false;
            if w[1] == w[0] {
                duplicates += 1;
            }
        } else {
            missing += w[1] - w[0] - 1;
        }
    }
    latencies.sort_unstable();
    let pct = |q: f64| -> u64 {
        if latencies.is_empty() {
            0
        } else {
            latencies[((latencies.len() - 1) as f64 * q).round() as usize]
        }
    };
    println!(
        "{}",
        json!({
            "received": seqs.len(),
            "first": seqs.first(),
            "last": seqs.last(),
            "in_order": in_order,
            "duplicates": duplicates,
            "missing": missing,
            "end_of_stream": eos,
            "terminated": end == ins_runtime::RunEnd::Terminated,
            "gaps_counted": stage.dropped(),
            "latency_p50_ns": pct(0.5),
            "latency_p99_ns": pct(0.99),
        })
    );
    Ok(())
}
