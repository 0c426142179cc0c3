//! `ins bench`: the pipeline's costs measured side by side in one run, on this machine:
//!
//! - (a) replay throughput of the pipeline and of the in-process composition on a simulated
//!   file (15 min at 200 Hz: the alignment, then navigation);
//! - (b) end-to-end latency at 200 Hz real time (the health stage's driver → navigation figure,
//!   measured where it receives the solutions: four hops) against a bare iceoryx2 chain of the
//!   same four hops (processes that only pass the sample on);
//! - (c) the CPU of all processes at 200 Hz real time, aligning and navigating;
//! - (d) throughput and peak memory of the pipeline at 1×, 4× and 16× a data length.
//!
//! Timing belongs here, not in pass/fail tests.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use clap::Args;
use iceoryx2::prelude::*;
use ins_messages::RawImu;
use ins_runtime::Domain;
use serde_json::json;

use super::procs::{cpu_s, rss_kb, stages_of};

/// Options of `ins bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Length of each real-time measurement [s].
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Base length of the scaling runs [samples] (then 4× and 16×).
    #[arg(long, default_value_t = 30_000)]
    pub samples: u64,
    /// Also measure recovery: each stage killed (SIGKILL) once while navigating at 200 Hz real
    /// time; the pause of the navigation output per stage (`recovery_ms`).
    #[arg(long)]
    pub recovery: bool,
}

/// Hidden: one hop of the bare chain (see [`bare_chain`]).
#[derive(Debug, Args)]
pub struct HopArgs {
    /// Domain.
    #[arg(long)]
    pub domain: String,
    /// Index of this hop: 0 the source, `hops` the sink.
    #[arg(long)]
    pub index: u32,
    /// Hops of the chain.
    #[arg(long)]
    pub hops: u32,
    /// Samples the source sends at 200 Hz.
    #[arg(long)]
    pub samples: u64,
}

const SITE: (f64, f64, f64) = (55.75, 37.62, 150.0);
const RATE_HZ: f64 = 200.0;

fn err(what: &str) -> impl Fn(&dyn std::fmt::Display) -> String + '_ {
    move |e| format!("{what}: {e}")
}

/// Writes a simulated navigation-grade recording of `samples` at 200 Hz at rest (project CSV).
fn write_recording(path: &Path, samples: u64) -> Result<(), String> {
    use ins_driver::sensor::{Grade, ImuErrors};
    let config = ins_driver::SimConfig {
        rate_hz: RATE_HZ,
        duration_s: samples as f64 / RATE_HZ,
        errors: ImuErrors::preset(Grade::Navigation, 7),
        seed: 7,
    };
    let euler = ins_navmath::rotation::Euler::new(
        1.5f64.to_radians(),
        (-2.0f64).to_radians(),
        37.0f64.to_radians(),
    );
    let site = (SITE.0.to_radians(), SITE.1.to_radians(), SITE.2);
    let mut sim =
        ins_driver::Simulator::stationary(site, euler, config).map_err(|e| err("simulator")(&e))?;
    let mut w = ins_driver::ImuCsvWriter::create(path).map_err(|e| err("recording")(&e))?;
    while let Some((r, _)) = sim.next_sample() {
        w.write(&r).map_err(|e| err("recording")(&e))?;
    }
    w.finish().map_err(|e| err("recording")(&e))?;
    Ok(())
}

/// What a pipeline run cost.
#[derive(Debug, Clone, Default)]
struct Cost {
    wall_s: f64,
    cpu_s: f64,
    peak_rss_kb: u64,
    summary: serde_json::Value,
}

/// Runs `ins run ARGS` in its own domain, sampling the CPU and memory of all its processes.
fn pipeline(args: &[String], n: u32) -> Result<Cost, String> {
    pipeline_with_kills(args, n, &[])
}

/// [`pipeline`], killing (SIGKILL) stage `name` once `at` has passed, for each `(at, name)`.
fn pipeline_with_kills(
    args: &[String],
    n: u32,
    kills: &[(Duration, &str)],
) -> Result<Cost, String> {
    let mut kills: Vec<(Duration, &str)> = kills.to_vec();
    let domain =
        Domain::new(&format!("bn{}_{n}", std::process::id())).map_err(|e| e.to_string())?;
    let out = tempfile::tempdir().map_err(|e| e.to_string())?;
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let started = Instant::now();
    let mut child = Command::new(exe)
        .arg("run")
        .args(args)
        .arg("--out")
        .arg(out.path())
        .arg("--set")
        .arg(format!("runtime.domain=\"{}\"", domain.as_str()))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|e| format!("cannot start ins run: {e}"))?;
    let sup = child.id();
    let mut cpu: std::collections::BTreeMap<u32, f64> = std::collections::BTreeMap::new();
    let mut peak = 0;
    let status = loop {
        if let Some(s) = child.try_wait().map_err(|e| e.to_string())? {
            break s;
        }
        let mut rss = 0;
        for pid in stages_of(&domain).into_iter().map(|(p, _)| p).chain([sup]) {
            if let Some(c) = cpu_s(pid) {
                cpu.insert(pid, c);
            }
            rss += rss_kb(pid).unwrap_or(0);
        }
        peak = peak.max(rss);
        let elapsed = started.elapsed();
        kills.retain(|(at, name)| {
            if elapsed < *at {
                return true;
            }
            let pid = stages_of(&domain).into_iter().find(|(_, i)| i == name);
            if let Some((pid, _)) = pid {
                // SAFETY: kill(2) with a pid of a stage this run started.
                unsafe { libc::kill(pid as i32, libc::SIGKILL) };
            }
            false
        });
        // Sampling period of the measurement.
        std::thread::sleep(Duration::from_millis(20));
    };
    let wall_s = started.elapsed().as_secs_f64();
    if !status.success() {
        return Err(format!("ins run {} failed ({status})", args.join(" ")));
    }
    let summary = std::fs::read_to_string(out.path().join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null);
    Ok(Cost {
        wall_s,
        cpu_s: cpu.values().sum(),
        peak_rss_kb: peak,
        summary,
    })
}

fn s(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

fn site_args(imu: &Path) -> Vec<String> {
    let mut a = s(&["--imu"]);
    a.push(imu.display().to_string());
    a.extend(s(&["--lat", "55.75", "--lon", "37.62", "--height", "150"]));
    a
}

/// The bare chain: `hops` + 1 processes passing a sample on at 200 Hz; the sink's p50 and p99
/// of the latency from the source [µs].
fn bare_chain(hops: u32, seconds: f64) -> Result<(f64, f64), String> {
    let domain = format!("bh{}", std::process::id());
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let samples = (seconds * RATE_HZ) as u64;
    let mut procs = Vec::new();
    // Sink first, source last, so every subscriber exists before data flows.
    for index in (0..=hops).rev() {
        let mut c = Command::new(&exe);
        c.args(["bench-hop", "--domain", &domain])
            .args(["--index", &index.to_string(), "--hops", &hops.to_string()])
            .args(["--samples", &samples.to_string()])
            .stdout(Stdio::piped())
            .stderr(Stdio::null());
        procs.push(c.spawn().map_err(|e| e.to_string())?);
        // Each hop creates its ports before the next starts (bounded).
        std::thread::sleep(Duration::from_millis(100));
    }
    let sink = procs.remove(0);
    let out = sink.wait_with_output().map_err(|e| e.to_string())?;
    for mut p in procs {
        let _ = p.kill();
        let _ = p.wait();
    }
    if let Ok(d) = Domain::new(&domain) {
        let _ = ins_runtime::cleanup::cleanup_dead_nodes(&d);
        let _ = ins_runtime::cleanup::remove_domain_files(&d);
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let mut it = text
        .split_whitespace()
        .map(|v| v.parse::<f64>().unwrap_or(f64::NAN));
    Ok((it.next().unwrap_or(f64::NAN), it.next().unwrap_or(f64::NAN)))
}

/// One hop of the bare chain: plain iceoryx2 publish-subscribe and events, nothing else.
pub fn hop(a: HopArgs) -> Result<(), crate::Failure> {
    let run = || -> Result<(), Box<dyn std::error::Error>> {
        let domain = Domain::new(&a.domain)?;
        let node = NodeBuilder::new()
            .config(&domain.iceoryx_config(false))
            .create::<ipc::Service>()?;
        let topic = |i: u32| -> Result<_, Box<dyn std::error::Error>> {
            let data = node
                .service_builder(&format!("bench/hop/{i}").as_str().try_into()?)
                .publish_subscribe::<RawImu>()
                .subscriber_max_buffer_size(512)
                .open_or_create()?;
            let event = node
                .service_builder(&format!("bench/hop/{i}/wake").as_str().try_into()?)
                .event()
                .open_or_create()?;
            Ok((data, event))
        };
        let input = if a.index > 0 {
            Some(topic(a.index)?)
        } else {
            None
        };
        let output = if a.index < a.hops {
            Some(topic(a.index + 1)?)
        } else {
            None
        };
        let subscriber = match &input {
            Some((d, _)) => Some(d.subscriber_builder().buffer_size(512).create()?),
            None => None,
        };
        let listener = match &input {
            Some((_, e)) => Some(e.listener_builder().create()?),
            None => None,
        };
        let publisher = match &output {
            Some((d, _)) => Some(d.publisher_builder().create()?),
            None => None,
        };
        let notifier = match &output {
            Some((_, e)) => Some(e.notifier_builder().create()?),
            None => None,
        };
        let mut latencies = Vec::new();
        if a.index == 0 {
            // The source, at 200 Hz.
            let start = Instant::now();
            for k in 0..a.samples {
                let due = start + Duration::from_secs_f64(k as f64 / RATE_HZ);
                std::thread::sleep(due.saturating_duration_since(Instant::now()));
                let mut s = RawImu::default();
                s.header.imu_seq = k;
                s.header.origin_mono_ns = ins_runtime::mono_ns();
                if let (Some(p), Some(n)) = (&publisher, &notifier) {
                    p.send_copy(s)?;
                    n.notify()?;
                }
            }
            return Ok(());
        }
        let (Some(sub), Some(lis)) = (&subscriber, &listener) else {
            return Ok(());
        };
        let mut got = 0;
        while got < a.samples {
            let _ = lis.timed_wait(|_| {}, Duration::from_millis(50));
            while let Some(s) = sub.receive()? {
                got += 1;
                let v = *s.payload();
                drop(s);
                match (&publisher, &notifier) {
                    (Some(p), Some(n)) => {
                        p.send_copy(v)?;
                        n.notify()?;
                    }
                    _ => latencies
                        .push(ins_runtime::mono_ns().saturating_sub(v.header.origin_mono_ns)),
                }
            }
        }
        if a.index == a.hops {
            latencies.sort_unstable();
            let pct = |p: f64| {
                latencies
                    [((p * latencies.len() as f64).ceil() as usize).clamp(1, latencies.len()) - 1]
                    as f64
                    / 1e3
            };
            println!("{} {}", pct(0.5), pct(0.99));
        }
        Ok(())
    };
    run().map_err(|e| crate::Failure::from(e.to_string()))
}

/// Runs `ins bench`.
pub fn bench(args: BenchArgs) -> Result<(), crate::Failure> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let progress = |m: &str| {
        if !args.json {
            eprintln!("ins bench: {m}");
        }
    };
    // (a) replay throughput, pipeline and in-process.
    progress("replay throughput (15 min at 200 Hz)…");
    let replay = dir.path().join("replay.csv");
    let n_replay = 180_000u64;
    write_recording(&replay, n_replay)?;
    let base = site_args(&replay);
    let piped = pipeline(&base, 0)?;
    let mut in_args = base.clone();
    in_args.push("--in-process".into());
    let inproc = pipeline(&in_args, 1)?;
    // (b) latency at 200 Hz, and the bare chain of the same four hops.
    progress("latency at 200 Hz…");
    let secs = args.seconds.max(2.0);
    let dur = format!("source.duration_s={secs}");
    let mut live_nav = s(&[
        "--initial-attitude",
        "1.5,-2,37",
        "--realtime",
        "--set",
        &dur,
    ]);
    live_nav.extend(s(&["--set", "source.rate_hz=200"]));
    let nav = pipeline(&live_nav, 2)?;
    let (bare_p50, bare_p99) = bare_chain(4, secs)?;
    // (c) CPU at 200 Hz, aligning and navigating.
    progress("CPU at 200 Hz…");
    let live_align = s(&["--realtime", "--set", &dur, "--set", "source.rate_hz=200"]);
    let align = pipeline(&live_align, 3)?;
    let cpu_percent = |c: &Cost| 100.0 * c.cpu_s / c.wall_s.max(1e-9);
    // (d) cost growth.
    progress("length scaling…");
    let mut scaling = Vec::new();
    for (i, m) in [1u64, 4, 16].into_iter().enumerate() {
        let file = dir.path().join(format!("scale{m}.csv"));
        let n = args.samples * m;
        write_recording(&file, n)?;
        let mut a = site_args(&file);
        a.extend(s(&["--initial-attitude", "1.5,-2,37"]));
        let c = pipeline(&a, 10 + i as u32)?;
        scaling.push(json!({"samples": n, "seconds": c.wall_s, "max_rss_kb": c.peak_rss_kb}));
        let _ = std::fs::remove_file(&file);
    }
    let recovery = if args.recovery {
        progress("recovery: each stage killed once while navigating at 200 Hz…");
        recovery_ms()?
    } else {
        serde_json::Value::Null
    };
    let lat = |c: &Cost, k: &str| c.summary["health"][k].as_f64().unwrap_or(f64::NAN);
    let report = json!({
        "recovery_ms": recovery,
        "replay_samples_per_s": n_replay as f64 / piped.wall_s,
        "in_process_samples_per_s": n_replay as f64 / inproc.wall_s,
        "replay_wall_s": piped.wall_s,
        "in_process_wall_s": inproc.wall_s,
        "replay_cpu_s": piped.cpu_s,
        "latency_p50_us": lat(&nav, "latency_p50_us"),
        "latency_p99_us": lat(&nav, "latency_p99_us"),
        "bare_chain_p50_us": bare_p50,
        "bare_chain_p99_us": bare_p99,
        "cpu_percent_200hz": cpu_percent(&align).max(cpu_percent(&nav)),
        "cpu_percent_200hz_alignment": cpu_percent(&align),
        "cpu_percent_200hz_navigation": cpu_percent(&nav),
        "length_scaling": scaling,
    });
    if args.json {
        println!("{report}");
        return Ok(());
    }
    let f = |k: &str| report[k].as_f64().unwrap_or(f64::NAN);
    println!(
        "ins bench ({} cores)",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    println!("| measure | pipeline | reference |");
    println!("|---|---|---|");
    println!(
        "| replay, 180 000 samples | {:.0} samples/s ({:.2} s, {:.2} s CPU) | in-process {:.0} samples/s ({:.2} s) |",
        f("replay_samples_per_s"),
        f("replay_wall_s"),
        f("replay_cpu_s"),
        f("in_process_samples_per_s"),
        f("in_process_wall_s")
    );
    println!(
        "| latency at 200 Hz, 4 hops | p50 {:.0} µs, p99 {:.0} µs | bare iceoryx2 chain p50 {:.0} µs, p99 {:.0} µs |",
        f("latency_p50_us"),
        f("latency_p99_us"),
        f("bare_chain_p50_us"),
        f("bare_chain_p99_us")
    );
    println!(
        "| CPU at 200 Hz, all processes | aligning {:.1} %, navigating {:.1} % of one core | |",
        f("cpu_percent_200hz_alignment"),
        f("cpu_percent_200hz_navigation")
    );
    for r in report["length_scaling"].as_array().into_iter().flatten() {
        println!(
            "| {} samples | {:.2} s, peak RSS {} kB (all processes) | |",
            r["samples"],
            r["seconds"].as_f64().unwrap_or(f64::NAN),
            r["max_rss_kb"]
        );
    }
    if let Some(r) = report["recovery_ms"].as_object() {
        let parts: Vec<String> = r
            .iter()
            .map(|(k, v)| {
                format!(
                    "{k} {}",
                    v.as_f64().map_or("-".into(), |x| format!("{x:.0} ms"))
                )
            })
            .collect();
        println!(
            "| recovery at 200 Hz (SIGKILL → first new solution) | {} | |",
            parts.join(", ")
        );
    }
    let _: PathBuf = dir.path().to_path_buf();
    Ok(())
}

/// Each stage killed once, 4 s apart, while navigating at 200 Hz real time: the pause of the
/// navigation output for each (from the supervisor's `recovery_ms`, measured from the moment
/// it saw the stage end, plus up to one housekeeping period of 10 ms).
fn recovery_ms() -> Result<serde_json::Value, String> {
    let order = ["navigation", "attitude", "calibration", "driver", "health"];
    let kills: Vec<(Duration, &str)> = order
        .iter()
        .enumerate()
        .map(|(i, n)| (Duration::from_secs(3 + 4 * i as u64), *n))
        .collect();
    let secs = 3.0 + 4.0 * order.len() as f64 + 2.0;
    let mut a = s(&["--initial-attitude", "1.5,-2,37", "--realtime", "--set"]);
    a.push(format!("source.duration_s={secs}"));
    let c = pipeline_with_kills(&a, 20, &kills)?;
    let mut out = serde_json::Map::new();
    for n in order {
        let v = &c.summary["stages"][n]["recovery_ms"];
        out.insert(
            n.into(),
            v.get(0).cloned().unwrap_or(serde_json::Value::Null),
        );
    }
    Ok(serde_json::Value::Object(out))
}
