//! The command line the supervisor gives each stage: the runtime options of the launch
//! file, the stage's own options from the plan, then the launch file's `args` for the stage.

use crate::launch::{HeadingPlan, LaunchPlan, SourcePlan};

/// The arguments the supervisor gives a stage.
pub fn stage_args(plan: &LaunchPlan, name: &str, active: &[&str]) -> Vec<String> {
    let mut a = common_args(plan, name);
    match name {
        "driver" => driver_args(plan, active, &mut a),
        other => stage_specific_args(plan, other, &mut a),
    }
    launch_file_args(plan, name, &mut a);
    a
}

/// What every stage takes: domain, instance, heartbeat, limits, logging, batching.
fn common_args(plan: &LaunchPlan, name: &str) -> Vec<String> {
    let rt = &plan.runtime;
    let mut a: Vec<String> = vec![
        "--domain".into(),
        rt.domain.clone(),
        "--instance".into(),
        name.into(),
        "--heartbeat-ms".into(),
        rt.heartbeat_ms.to_string(),
        "--lossless-give-up-ms".into(),
        rt.lossless_give_up_ms.to_string(),
        "--log-format".into(),
        match rt.log_format {
            ins_runtime::logging::LogFormat::Human => "human".into(),
            ins_runtime::logging::LogFormat::Json => "json".into(),
        },
    ];
    if rt.mlock {
        a.push("--mlock".into());
    }
    // Stopped by the supervisor once the run is done (see `decide_end`), not on their own.
    a.push("--linger".into());
    // Batches only where there is something to gather: a paced or live stream wakes its
    // consumers after every sample.
    let batch = if plan.source.is_live() || plan.speed.is_some() {
        1
    } else {
        ins_messages::topics::DATA_BATCH
    };
    a.extend(["--batch".into(), batch.to_string()]);
    a
}

/// `--lat --lon --height` of the site.
fn site(plan: &LaunchPlan, a: &mut Vec<String>) {
    let (lat, lon, h) = plan.site;
    a.extend([
        "--lat".into(),
        lat.to_string(),
        "--lon".into(),
        lon.to_string(),
        "--height".into(),
        h.to_string(),
    ]);
}

/// The driver's source, pacing, aiding inputs and the instances it waits for.
fn driver_args(plan: &LaunchPlan, active: &[&str], a: &mut Vec<String>) {
    let rt = &plan.runtime;
    match &plan.source {
        SourcePlan::Sim {
            scenario,
            grade,
            duration_s,
            rate_hz,
            attitude_deg,
            seed,
        } => {
            a.extend(["--sim".into(), scenario.clone()]);
            site(plan, a);
            a.extend([
                "--attitude".into(),
                format!(
                    "{},{},{}",
                    attitude_deg[0], attitude_deg[1], attitude_deg[2]
                ),
                "--duration-s".into(),
                duration_s.to_string(),
                "--rate-hz".into(),
                rate_hz.to_string(),
                "--grade".into(),
                grade.clone(),
                "--seed".into(),
                seed.to_string(),
            ]);
        }
        SourcePlan::Recording { path } => {
            a.extend(["--recording".into(), path.display().to_string()]);
        }
        SourcePlan::Replay {
            path,
            format,
            columns,
        } => {
            a.extend(["--imu".into(), path.display().to_string()]);
            if let Some(f) = format {
                a.extend(["--imu-format".into(), f.clone()]);
            }
            if let Some(c) = columns {
                a.extend(["--imu-columns".into(), c.clone()]);
            }
        }
        SourcePlan::Live(live) => {
            let report = crate::live::report_path(&rt.domain);
            a.extend(crate::live::driver_args(live, &report));
            // A silence the health stage finds is a pause the driver says.
            a.extend([
                "--paused-after-ms".into(),
                plan.mode_plan.imu_stopped_ms.to_string(),
            ]);
        }
    }
    if let Some(b) = &plan.baro {
        a.extend(["--baro".into(), b.display().to_string()]);
    }
    let report = crate::live::error_report_path(&rt.domain);
    a.extend(["--error-report".into(), report.display().to_string()]);
    if let Some(aid) = &plan.aiding {
        match &aid.gnss_sim {
            Some(json) => a.extend(["--gnss-sim".into(), json.clone()]),
            None => a.extend(["--gnss".into(), aid.gnss.display().to_string()]),
        }
        if let Some(f) = &aid.gnss_format {
            a.extend(["--gnss-format".into(), f.clone()]);
        }
        if !aid.outages.is_empty() {
            let list: Vec<String> = aid
                .outages
                .iter()
                .map(|o| format!("{}:{}", o[0], o[1]))
                .collect();
            a.extend(["--gnss-outages".into(), list.join(",")]);
        }
        if aid.time_offset_s != 0.0 {
            a.extend(["--gnss-time-offset-s".into(), aid.time_offset_s.to_string()]);
        }
    }
    if let Some(s) = plan.speed {
        a.extend(["--speed".into(), s.to_string()]);
    }
    a.extend([
        "--checkpoint-s".into(),
        plan.mode_plan.checkpoint_s.to_string(),
    ]);
    let mut ready: Vec<String> = active
        .iter()
        .filter(|s| **s != "driver")
        .map(|s| s.to_string())
        .collect();
    ready.push("supervisor".into());
    a.extend(["--wait-ready".into(), ready.join(",")]);
}

/// The options of the stages other than the driver.
fn stage_specific_args(plan: &LaunchPlan, name: &str, a: &mut Vec<String>) {
    let rt = &plan.runtime;
    match name {
        "alignment" => {
            site(plan, a);
            a.extend([
                "--checkpoint-s".into(),
                plan.mode_plan.checkpoint_s.to_string(),
            ]);
            if let (HeadingPlan::Gnss { .. }, Some(aid)) = (plan.mode_plan.heading, &plan.aiding) {
                a.extend([
                    "--aligner".into(),
                    "gnss".into(),
                    "--gnss-config".into(),
                    aid.config_json.clone(),
                ]);
            }
        }
        "attitude" | "navigation" => {
            if name == "navigation" && plan.baro.is_some() {
                a.push("--baro".into());
            }
            if let Some(aid) = &plan.aiding {
                // The filter's frame: corrections need no wander angle.
                a.extend([
                    "--aiding-lag".into(),
                    aid.lag.to_string(),
                    "--mechanization".into(),
                    "local-level".into(),
                ]);
            }
        }
        "aiding" => {
            if let Some(aid) = &plan.aiding {
                a.extend([
                    "--config".into(),
                    aid.config_json.clone(),
                    "--checkpoint-s".into(),
                    plan.mode_plan.checkpoint_s.to_string(),
                ]);
                let report = crate::live::aiding_report_path(&rt.domain);
                a.extend(["--report".into(), report.display().to_string()]);
            }
        }
        "health" => {
            a.extend([
                "--stale-after-ms".into(),
                rt.stale_after_ms.to_string(),
                "--imu-timeout-ms".into(),
                plan.mode_plan.imu_stopped_ms.to_string(),
            ]);
            if plan.speed.is_none() && !plan.source.is_live() {
                // As fast as possible, samples wait in the queues by design.
                a.extend(["--latency-limit-ms".into(), "0".into()]);
            }
            if plan.source.is_live() {
                // A live sensor that stops is waited for (degraded), not a fault.
                a.push("--live-source".into());
            }
        }
        _ => {}
    }
}

/// The launch file's own `args` of the stage, after the supervisor's.
fn launch_file_args(plan: &LaunchPlan, name: &str, a: &mut Vec<String>) {
    let own = plan.stages[name].args.iter().cloned();
    if name == "alignment" && matches!(plan.mode_plan.heading, HeadingPlan::Gnss { .. }) {
        // heading = "gnss" is the GNSS aligner's: an `--aligner` of the launch file (the
        // default file's "loop") gives way to it.
        let mut skip = false;
        a.extend(own.filter(|x| {
            let drop = skip || x == "--aligner" || x.starts_with("--aligner=");
            skip = x == "--aligner";
            !drop
        }));
    } else {
        a.extend(own);
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::stage_args;
    use crate::launch::{DEFAULT_LAUNCH, LaunchPlan, load_text};

    const STAGES: [&str; 6] = [
        "driver",
        "calibration",
        "alignment",
        "attitude",
        "navigation",
        "health",
    ];

    /// The built-in launch file with `extra` overrides (the stages' executables need not
    /// exist for their command lines).
    fn load(extra: &[&str]) -> LaunchPlan {
        let mut set: Vec<String> = STAGES
            .iter()
            .map(|s| format!("stages.{s}.exe=\"/bin/sh\""))
            .collect();
        set.extend(extra.iter().map(|s| s.to_string()));
        load_text("x.toml", DEFAULT_LAUNCH, Path::new("/"), &set).unwrap()
    }

    /// The value given with `flag`.
    fn value<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
        let i = args.iter().position(|a| a == flag)?;
        args.get(i + 1).map(String::as_str)
    }

    #[test]
    fn every_stage_lingers_and_batches_only_an_unpaced_replay() {
        let full = load(&[]);
        let paced = load(&["source.realtime=true"]);
        for name in STAGES {
            let a = stage_args(&full, name, &[]);
            assert!(a.iter().any(|x| x == "--linger"), "{name}: {a:?}");
            let want = ins_messages::topics::DATA_BATCH.to_string();
            assert_eq!(value(&a, "--batch"), Some(want.as_str()), "{name}");
            let a = stage_args(&paced, name, &[]);
            assert_eq!(value(&a, "--batch"), Some("1"), "{name} paced");
        }
    }
}
