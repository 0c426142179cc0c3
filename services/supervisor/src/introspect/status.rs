//! `ins status`: the mode, the stages, their heartbeat ages, drops and losses, from the
//! heartbeats, the health stage's status and the supervisor's mode commands.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use clap::Args;
use ins_messages::topics::{HealthTopic, HeartbeatTopic, ModeCommandTopic};
use ins_messages::{HealthStatus, Heartbeat, Mode, ModeCommand};
use serde_json::{Value, json};

use super::decode::{ToJson, state_name};
use super::{Tool, ToolArgs, emit, nap};
use crate::Failure;

/// Options of `ins status`.
#[derive(Debug, Args)]
pub struct StatusArgs {
    /// How long to listen for heartbeats [ms] (every stage beats every `heartbeat_ms`).
    #[arg(long, value_name = "MS", default_value_t = 500)]
    pub listen_ms: u64,
    #[command(flatten)]
    pub tool: ToolArgs,
}

/// What `ins status` heard.
#[derive(Debug, Default)]
struct Heard {
    beats: BTreeMap<String, (Heartbeat, u64)>,
    health: Option<HealthStatus>,
    mode: Option<ModeCommand>,
}

/// Runs `ins status`.
pub fn status(args: StatusArgs) -> Result<(), Failure> {
    let tool = Tool::open(&args.tool, "status")?;
    let heard = listen(
        &tool,
        Duration::from_millis(args.listen_ms.clamp(1, 60_000)),
    )?;
    let v = compose(&heard, tool.domain.as_str(), ins_runtime::mono_ns());
    if args.tool.json {
        emit(&v, true);
    } else {
        print_human(&v);
    }
    Ok(())
}

fn listen(tool: &Tool, window: Duration) -> Result<Heard, String> {
    let (hb_data, hb_event) = tool.open_topic::<HeartbeatTopic>()?;
    let hb = tool.subscriber::<HeartbeatTopic>(&hb_data, "status")?;
    let listener = hb_event
        .listener_builder()
        .create()
        .map_err(|e| format!("wake-up listener: {e:?}"))?;
    // The health stage and the supervisor's mode: their history of one holds the one in force.
    let health = match tool.try_open::<HealthTopic>()? {
        Some((d, _)) => Some((tool.subscriber::<HealthTopic>(&d, "status")?, d)),
        None => None,
    };
    let mode = match tool.try_open::<ModeCommandTopic>()? {
        Some((d, _)) => Some((tool.subscriber::<ModeCommandTopic>(&d, "status")?, d)),
        None => None,
    };
    let mut heard = Heard::default();
    let start = Instant::now();
    loop {
        while let Some(s) = hb.receive().map_err(|e| format!("receive: {e:?}"))? {
            for b in s.payload().iter().copied() {
                heard
                    .beats
                    .insert(b.instance_name().to_string(), (b, b.header.publish_mono_ns));
            }
        }
        if let Some((sub, _)) = &health {
            while let Some(s) = sub.receive().map_err(|e| format!("receive: {e:?}"))? {
                heard.health = s.payload().last().copied().or(heard.health);
            }
        }
        if let Some((sub, _)) = &mode {
            while let Some(s) = sub.receive().map_err(|e| format!("receive: {e:?}"))? {
                heard.mode = s.payload().last().copied().or(heard.mode);
            }
        }
        let elapsed = start.elapsed();
        if elapsed >= window || !nap(&listener, (window - elapsed).min(Duration::from_millis(50))) {
            return Ok(heard);
        }
    }
}

/// The status as one JSON object; `now_ns` on CLOCK_MONOTONIC, the clock of the headers.
fn compose(heard: &Heard, domain: &str, now_ns: u64) -> Value {
    let stages: Vec<Value> = heard
        .beats
        .iter()
        .map(|(name, (b, at))| {
            json!({
                "instance": name,
                "pid": b.pid,
                "state": state_name(b.state),
                "heartbeat_age_ms": now_ns.saturating_sub(*at) as f64 * 1e-6,
                "imu_seq": b.header.imu_seq,
                "received": b.received,
                "published": b.published,
                "dropped": b.dropped,
                "lost": b.lost_hop + b.lost_excluded,
                "errors": b.errors,
                "blocked_ms": b.blocked_ms,
                "latency_p50_us": b.latency_p50_ns as f64 * 1e-3,
                "latency_p99_us": b.latency_p99_ns as f64 * 1e-3,
            })
        })
        .collect();
    let mode = heard
        .mode
        .and_then(|m| Mode::from_wire(m.mode))
        .map(|m| m.name());
    json!({
        "domain": domain,
        "mode": mode,
        "mode_from_sample": heard.mode.map(|m| m.header.imu_seq),
        "health": heard.health.map(|h| {
            let v = h.to_json();
            json!({
                "level": v["level"],
                "problems": v["problems"],
                "imu_rate_hz": v["imu_rate_hz"],
                "imu_samples": v["imu_samples"],
                "imu_gaps": v["imu_gaps"],
            })
        }),
        "dropped": heard.beats.values().map(|(b, _)| b.dropped).sum::<u64>(),
        "lost": heard.beats.values().map(|(b, _)| b.lost_hop + b.lost_excluded).sum::<u64>(),
        "stages": stages,
    })
}

fn print_human(v: &Value) {
    println!(
        "domain {}  mode {}  health {}  imu {:.1} Hz  dropped {}  lost {}",
        v["domain"].as_str().unwrap_or("?"),
        v["mode"].as_str().unwrap_or("-"),
        v["health"]["level"].as_str().unwrap_or("-"),
        v["health"]["imu_rate_hz"].as_f64().unwrap_or(0.0),
        v["dropped"],
        v["lost"]
    );
    println!(
        "{:<14} {:>8} {:<9} {:>9} {:>10} {:>8} {:>6} {:>11}",
        "stage", "pid", "state", "age ms", "imu_seq", "dropped", "lost", "p50 lat us"
    );
    for s in v["stages"].as_array().into_iter().flatten() {
        println!(
            "{:<14} {:>8} {:<9} {:>9.0} {:>10} {:>8} {:>6} {:>11.0}",
            s["instance"].as_str().unwrap_or("?"),
            s["pid"].as_u64().unwrap_or(0),
            s["state"].as_str().unwrap_or("?"),
            s["heartbeat_age_ms"].as_f64().unwrap_or(0.0),
            s["imu_seq"].as_u64().unwrap_or(0),
            s["dropped"].as_u64().unwrap_or(0),
            s["lost"].as_u64().unwrap_or(0),
            s["latency_p50_us"].as_f64().unwrap_or(0.0)
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_sums_drops_and_losses_and_ages_beats() {
        let mut heard = Heard::default();
        for (name, dropped, hop, pid) in [("driver", 2u64, 0u64, 10u32), ("navigation", 0, 5, 11)] {
            let mut b = Heartbeat::default();
            b.set_instance(name);
            b.pid = pid;
            b.dropped = dropped;
            b.lost_hop = hop;
            b.header.publish_mono_ns = 1_000_000_000;
            heard.beats.insert(name.into(), (b, 1_000_000_000));
        }
        heard.mode = Some(ModeCommand {
            mode: Mode::Gyrocompassing as u32,
            ..Default::default()
        });
        let v = compose(&heard, "x", 1_250_000_000);
        assert_eq!(v["mode"], "gyrocompassing");
        assert_eq!(v["dropped"], 2);
        assert_eq!(v["lost"], 5);
        assert_eq!(v["stages"][0]["instance"], "driver");
        assert!((v["stages"][1]["heartbeat_age_ms"].as_f64().unwrap() - 250.0).abs() < 1e-9);
    }
}
