//! `ins soak`: the soak harness as a product command. Runs the scenario once cleanly, then
//! again and again with faults at seeded random moments (SIGKILL of a random stage; SIGSTOP of
//! a random stage for 0.5–5 s), compares every faulted run's `solution.csv` with the clean
//! one's, samples every stage's memory and the shared-memory footprint over time, and writes
//! a JSON report. Exit status 0 only when every faulted run gave the identical file, nothing
//! was lost and nothing was left behind.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use clap::{Args, ValueEnum};
use ins_runtime::Domain;
use rand::{Rng, SeedableRng};
use serde_json::json;

use super::procs::{rss_kb, shm_bytes, stages_of};
use super::run::RunArgs;

/// Examples shown after `ins soak --help`.
pub const EXAMPLES: &str = "\
Examples:
  ins soak --runs 3 --report soak.json           the main job, 3 faulted runs
  ins soak --imu lasergyro.imu --set source.speed=20 --duration 24h --seed 7 --report day.json
  ins soak launch/road.toml --faults kill --runs 10 --report kills.json

Exit status: 0 when every faulted run gave the clean run's solution.csv byte for byte, lost
nothing and left nothing behind; 1 otherwise (the report says which run and why).";

/// A fault the harness injects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Fault {
    /// SIGKILL of a random stage.
    Kill,
    /// SIGSTOP of a random stage for a random 0.5–5 s, then SIGCONT.
    Stop,
}

/// Options of `ins soak`.
#[derive(Debug, Args)]
pub struct SoakArgs {
    /// The scenario: the options of `ins run` (launch file, --imu, --set, …; not --out).
    #[command(flatten)]
    pub run: RunArgs,
    /// Faulted runs after the clean one.
    #[arg(long, default_value_t = 3)]
    pub runs: u32,
    /// Instead of a number of runs: start faulted runs until this much time has passed
    /// (e.g. 90s, 30m, 24h).
    #[arg(long, value_parser = parse_duration)]
    pub duration: Option<Duration>,
    /// Faults to inject (comma-separated).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "kill,stop")]
    pub faults: Vec<Fault>,
    /// Faults per run.
    #[arg(long, default_value_t = 2)]
    pub faults_per_run: u32,
    /// Seed of the fault moments, stages and stop lengths.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The JSON report.
    #[arg(long, value_name = "FILE.json")]
    pub report: PathBuf,
    /// Keep the runs' outputs in this folder (default: a temporary one, removed).
    #[arg(long, value_name = "DIR")]
    pub keep: Option<PathBuf>,
}

fn parse_duration(text: &str) -> Result<Duration, String> {
    let t = text.trim();
    let (num, unit) = t.split_at(t.find(|c: char| c.is_alphabetic()).unwrap_or(t.len()));
    let v: f64 = num
        .parse()
        .map_err(|_| format!("{text:?}: give a number with s, m or h (e.g. 24h)"))?;
    let s = match unit {
        "" | "s" => v,
        "m" => v * 60.0,
        "h" => v * 3600.0,
        _ => return Err(format!("{text:?}: unknown unit {unit:?} (s, m or h)")),
    };
    if !(s.is_finite() && s > 0.0) {
        return Err(format!("{text:?} is not a positive duration"));
    }
    Ok(Duration::from_secs_f64(s))
}

/// Memory of one stage over the runs [kB].
#[derive(Debug, Clone, Copy, Default)]
struct Rss {
    first: Option<u64>,
    max: u64,
    last: u64,
}

/// What one run gave.
struct RunResult {
    exit: Option<i32>,
    wall_s: f64,
    solution: Vec<u8>,
    summary: serde_json::Value,
    residue: usize,
    max_shm_bytes: u64,
    faults: Vec<String>,
}

fn signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a stage process of the run this harness started.
    unsafe {
        libc::kill(pid as i32, sig);
    }
}

/// A fault due at a moment of a run.
struct Planned {
    /// After the data began to flow (the run's first persisted cut).
    at: Duration,
    fault: Fault,
    stage_pick: u64,
    stop_for: Duration,
}

/// Runs `ins run` once in `domain` writing to `out`, injecting `plan`.
fn one_run(
    run_args: &[String],
    domain: &Domain,
    out: &Path,
    mut plan: Vec<Planned>,
    rss: &mut BTreeMap<String, Rss>,
) -> Result<RunResult, String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut cmd = Command::new(exe);
    cmd.arg("run")
        .args(run_args)
        .arg("--out")
        .arg(out)
        .arg("--set")
        .arg(format!("runtime.domain=\"{}\"", domain.as_str()))
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    if let Ok(log) = std::fs::File::create(out.join("ins.log")) {
        // The run's messages, for the report's reader.
        cmd.stderr(log);
    }
    let started = Instant::now();
    let mut child: Child = cmd
        .spawn()
        .map_err(|e| format!("cannot start ins run: {e}"))?;
    let mut stopped: Vec<(u32, Instant)> = Vec::new();
    let mut faults = Vec::new();
    let mut max_shm = 0;
    let mut last_sample = Instant::now() - Duration::from_secs(1);
    let mut flowing: Option<Instant> = None;
    plan.sort_by_key(|p| p.at);
    let mut plan = std::collections::VecDeque::from(plan);
    let status = loop {
        if let Some(s) = child.try_wait().map_err(|e| e.to_string())? {
            break s;
        }
        let now = Instant::now();
        stopped.retain(|(pid, until)| {
            if now >= *until {
                signal(*pid, libc::SIGCONT);
                false
            } else {
                true
            }
        });
        // The data flows once the first cut is persisted: faults are timed from there, so
        // that a slow start-up (a loaded machine) never puts one into the start-up.
        if flowing.is_none() && out.join("state").join("resume.state").exists() {
            flowing = Some(now);
        }
        if plan
            .front()
            .is_some_and(|p| flowing.is_some_and(|f| now >= f + p.at))
        {
            let p = plan.pop_front().expect("checked");
            let stages = stages_of(domain);
            if !stages.is_empty() {
                let (pid, name) = &stages[(p.stage_pick % stages.len() as u64) as usize];
                match p.fault {
                    Fault::Kill => {
                        signal(*pid, libc::SIGKILL);
                        faults.push(format!("kill {name} at {:.2} s", p.at.as_secs_f64()));
                    }
                    Fault::Stop => {
                        signal(*pid, libc::SIGSTOP);
                        stopped.push((*pid, now + p.stop_for));
                        faults.push(format!(
                            "stop {name} at {:.2} s for {:.2} s",
                            p.at.as_secs_f64(),
                            p.stop_for.as_secs_f64()
                        ));
                    }
                }
            }
        }
        if last_sample.elapsed() >= Duration::from_millis(200) {
            last_sample = Instant::now();
            for (pid, name) in stages_of(domain) {
                if let Some(kb) = rss_kb(pid) {
                    let r = rss.entry(name).or_default();
                    r.first.get_or_insert(kb);
                    r.max = r.max.max(kb);
                    r.last = kb;
                }
            }
            max_shm = max_shm.max(shm_bytes(domain));
        }
        // Bounded polling of the child and the clock: the harness watches, it is not timed.
        std::thread::sleep(Duration::from_millis(10));
    };
    for (pid, _) in stopped {
        signal(pid, libc::SIGCONT);
    }
    let solution = std::fs::read(out.join("solution.csv")).unwrap_or_default();
    let summary = std::fs::read_to_string(out.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null);
    Ok(RunResult {
        exit: status.code(),
        wall_s: started.elapsed().as_secs_f64(),
        solution,
        summary,
        residue: ins_runtime::cleanup::leftover_files(domain).len(),
        max_shm_bytes: max_shm,
        faults,
    })
}

/// The largest horizontal distance between the rows of two solutions at the same time [m].
fn max_position_diff_m(a: &[u8], b: &[u8]) -> f64 {
    let rows = |t: &[u8]| -> Vec<(f64, f64, f64)> {
        String::from_utf8_lossy(t)
            .lines()
            .skip(1)
            .filter_map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                Some((
                    f.first()?.parse().ok()?,
                    f.get(1)?.parse().ok()?,
                    f.get(2)?.parse().ok()?,
                ))
            })
            .collect()
    };
    let (ra, rb) = (rows(a), rows(b));
    let r_earth = 6_378_137.0;
    let mut max: f64 = 0.0;
    for (x, y) in ra.iter().zip(&rb) {
        let dn = (x.1 - y.1).to_radians() * r_earth;
        let de = (x.2 - y.2).to_radians() * r_earth * x.1.to_radians().cos();
        max = max.max(dn.hypot(de));
    }
    if ra.len() != rb.len() {
        return f64::INFINITY;
    }
    max
}

/// Runs `ins soak`.
pub fn soak(args: SoakArgs) -> Result<(), crate::Failure> {
    if args.run.out.is_some() || args.run.resume.is_some() {
        return Err(
            "ins soak manages the outputs of its runs: give --keep DIR, not --out or --resume"
                .to_string()
                .into(),
        );
    }
    if args.faults.is_empty() {
        return Err("--faults: give kill, stop or both".to_string().into());
    }
    let run_args = args.run.to_args();
    let tmp = tempfile::Builder::new()
        .prefix("ins-soak-")
        .tempdir()
        .map_err(|e| format!("cannot create a temporary folder: {e}"))?;
    let base = args
        .keep
        .clone()
        .unwrap_or_else(|| tmp.path().to_path_buf());
    std::fs::create_dir_all(&base).map_err(|e| format!("{}: {e}", base.display()))?;
    let terminal = std::io::stderr().is_terminal();
    let domain_of = |i: u32| {
        Domain::new(&format!("sk{}_{i}", std::process::id())).expect("a valid domain name")
    };
    let mut rss = BTreeMap::new();
    eprintln!("ins soak: clean run…");
    let clean = one_run(
        &run_args,
        &domain_of(0),
        &base.join("clean"),
        Vec::new(),
        &mut rss,
    )?;
    if clean.exit != Some(0) {
        return Err(format!(
            "the clean run failed (exit {:?}); see {}",
            clean.exit,
            base.join("clean").display()
        )
        .into());
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
    let mut bar = crate::progress::Progress::new(
        args.duration.is_none().then_some(u64::from(args.runs)),
        "runs",
    );
    // Faults fall while the data flows, timed from its start in each run: a stage that dies
    // during start-up ends the run as a set-up failure (README "Recovery"). The summary's
    // wall time is that of the data.
    let data_s = clean.summary["wall_s"]
        .as_f64()
        .unwrap_or(clean.wall_s)
        .clamp(0.0, clean.wall_s);
    let started = Instant::now();
    let mut results = Vec::new();
    let mut i = 0u32;
    loop {
        let more = match args.duration {
            Some(d) => started.elapsed() < d,
            None => i < args.runs,
        };
        if !more {
            break;
        }
        i += 1;
        let plan = (0..args.faults_per_run)
            .map(|_| Planned {
                at: Duration::from_secs_f64(data_s * rng.random_range(0.1..0.85)),
                fault: args.faults[rng.random_range(0..args.faults.len())],
                stage_pick: rng.random(),
                stop_for: Duration::from_secs_f64(rng.random_range(0.5..5.0)),
            })
            .collect();
        let r = one_run(
            &run_args,
            &domain_of(i),
            &base.join(format!("run-{i}")),
            plan,
            &mut rss,
        )?;
        let identical = r.exit == Some(0) && r.solution == clean.solution;
        let line = format!(
            "ins soak: run {i}: {} ({}; {:.1} s)",
            if identical { "identical" } else { "DIFFERENT" },
            r.faults.join(", "),
            r.wall_s
        );
        if terminal || !identical {
            crate::say!("{line}");
        }
        bar.inc();
        bar.message(if identical {
            "last run identical"
        } else {
            "last run DIFFERENT"
        });
        results.push(r);
    }
    bar.finish();
    let restarts: u64 = results
        .iter()
        .filter_map(|r| r.summary["stages"].as_object())
        .flat_map(|m| m.values())
        .filter_map(|s| s["restarts"].as_u64())
        .sum();
    let samples_lost: u64 = results
        .iter()
        .map(|r| r.summary["samples"]["lost"].as_u64().unwrap_or(0))
        .sum();
    let identical = results
        .iter()
        .filter(|r| r.exit == Some(0) && r.solution == clean.solution)
        .count();
    let max_diff = results
        .iter()
        .map(|r| max_position_diff_m(&r.solution, &clean.solution))
        .fold(0.0, f64::max);
    let residue: usize = results.iter().map(|r| r.residue).sum::<usize>() + clean.residue;
    let faults: usize = results.iter().map(|r| r.faults.len()).sum();
    let passed = identical == results.len() && samples_lost == 0 && residue == 0;
    let report = json!({
        "runs": results.len(),
        "faults_injected": faults,
        "restarts": restarts,
        "samples_lost": samples_lost,
        "identical_runs": identical,
        "max_position_diff_m": if max_diff.is_finite() { json!(max_diff) } else { json!(null) },
        "rss_kb": rss.iter().map(|(k, r)| (k.clone(), json!({
            "first": r.first, "max": r.max, "last": r.last,
        }))).collect::<serde_json::Map<_, _>>(),
        "shm_residue_files": residue,
        "max_shm_bytes": results.iter().map(|r| r.max_shm_bytes).max().unwrap_or(clean.max_shm_bytes),
        "clean_wall_s": clean.wall_s,
        "seed": args.seed,
        "passed": passed,
        "details": results.iter().enumerate().map(|(n, r)| json!({
            "run": n + 1, "exit": r.exit, "wall_s": r.wall_s, "faults": r.faults,
            "identical": r.exit == Some(0) && r.solution == clean.solution,
            "lost": r.summary["samples"]["lost"],
        })).collect::<Vec<_>>(),
    });
    let text = serde_json::to_string_pretty(&report).unwrap_or_default() + "\n";
    std::fs::write(&args.report, text)
        .map_err(|e| format!("cannot write {}: {e}", args.report.display()))?;
    println!(
        "ins soak: {} faulted run(s), {faults} fault(s), {restarts} restart(s); {identical} identical, \
         {samples_lost} sample(s) lost, {residue} file(s) left behind, max position difference {:.3} m: {}",
        results.len(),
        if max_diff.is_finite() {
            max_diff
        } else {
            f64::NAN
        },
        if passed { "passed" } else { "FAILED" }
    );
    if passed {
        Ok(())
    } else {
        Err(format!("the soak failed; see {}", args.report.display()).into())
    }
}
