//! `ins replay FILE.mcap`: reruns a recording's raw inputs through the pipeline.
//!
//! The recording holds the run's launch plan and options (metadata `ins.run`) and the raw
//! payloads the driver published. The replay takes that plan with its source replaced by the
//! recording (the driver's `--recording`): the same stages, mode plan and site, the same
//! samples, hence the same `solution.csv`, byte for byte. A recording of another protocol
//! version or layout is refused before anything starts, naming the channel.

use std::path::{Path, PathBuf};

use clap::Args;
use ins_recording::{RecordingInfo, channels};

use crate::launch;
use crate::run::{RunOptions, StoredRun};

/// Examples shown after `ins replay --help`.
pub const EXAMPLES: &str = "\
Examples:
  ins run --record run.mcap --out first/    record a run
  ins replay run.mcap --out again/          again/solution.csv is first/solution.csv, byte for byte
  ins replay run.mcap --realtime            at the recorded sensor rate

The replay takes the recorded run's launch plan, options and site; the simulator's truth is
not recorded, so its summary has no errors against truth. Exit status as for `ins run`.";

/// Options of `ins replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recording (`ins run --record FILE.mcap`).
    pub recording: PathBuf,
    /// Write DIR/solution.csv and DIR/summary.json.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Pace the replay at the sensor rate (default: as fast as the stages go).
    #[arg(long)]
    pub realtime: bool,
    /// Override a value of the recorded plan, as with `ins run --set` (e.g. the domain).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

fn absolute(p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir().unwrap_or_default().join(p)
    }
}

/// The recorded plan's text with its source made the recording: the recorded overrides
/// applied, the source's file, format, height file and pacing removed (the recording holds
/// the samples and the aiding), the navigation told of the aiding, no output folder or
/// recording of the original run, a domain of its own.
pub fn replay_text(stored: &StoredRun, recording: &Path, realtime: bool) -> Result<String, String> {
    let text = launch::apply_overrides(&stored.text, &stored.origin, &stored.set)
        .map_err(|e| e.to_string())?;
    let mut doc: toml::Table =
        toml::from_str(&text).map_err(|e| format!("{}: {e}", stored.origin))?;
    let table = |doc: &mut toml::Table, key: &str| -> Result<toml::Table, String> {
        match doc.remove(key) {
            None => Ok(toml::Table::new()),
            Some(toml::Value::Table(t)) => Ok(t),
            Some(_) => Err(format!("{}: `{key}` is not a table", stored.origin)),
        }
    };
    let simulated_gnss = doc
        .get("aiding")
        .and_then(|a| a.get("gnss"))
        .and_then(toml::Value::as_str)
        == Some("sim");
    if simulated_gnss {
        // The simulated receiver needs the simulator's truth, which a recording does not hold.
        return Err(format!(
            "{}: the run had simulated GNSS (aiding.gnss = \"sim\"), which the recording does \
             not carry; run it again with `ins run` and the same options instead",
            recording.display()
        ));
    }
    let mut source = table(&mut doc, "source")?;
    let aided = source.contains_key("baro");
    for key in ["path", "format", "baro", "speed", "realtime"] {
        source.remove(key);
    }
    source.insert("kind".into(), "recording".into());
    let path = absolute(recording).display().to_string();
    source.insert("path".into(), path.into());
    source.insert("realtime".into(), realtime.into());
    doc.insert("source".into(), source.into());
    let mut output = table(&mut doc, "output")?;
    output.remove("dir");
    output.remove("record");
    doc.insert("output".into(), output.into());
    let mut runtime = table(&mut doc, "runtime")?;
    runtime.insert("domain".into(), "auto".into());
    doc.insert("runtime".into(), runtime.into());
    if aided {
        // `source.baro` made the navigation take the aiding (see the stage arguments).
        let stages = doc
            .entry("stages")
            .or_insert_with(|| toml::Table::new().into());
        let nav = stages
            .as_table_mut()
            .and_then(|s| s.get_mut("navigation"))
            .and_then(toml::Value::as_table_mut)
            .ok_or_else(|| format!("{}: no [stages.navigation]", stored.origin))?;
        let args = nav
            .entry("args")
            .or_insert_with(|| toml::Value::Array(Vec::new()));
        if let Some(a) = args.as_array_mut()
            && !a.iter().any(|v| v.as_str() == Some("--baro"))
        {
            a.push("--baro".into());
        }
    }
    toml::to_string(&doc).map_err(|e| e.to_string())
}

/// Runs `ins replay`.
pub fn replay(args: ReplayArgs) -> Result<(), crate::Failure> {
    ins_runtime::logging::init_logging(ins_runtime::logging::LogFormat::Human, "warn");
    let info = RecordingInfo::open(&args.recording).map_err(|e| e.to_string())?;
    info.check_inputs().map_err(|e| e.to_string())?;
    let plan_json = info.run.get(channels::KEY_PLAN).ok_or_else(|| {
        format!(
            "recording {}: its metadata holds no plan",
            args.recording.display()
        )
    })?;
    let stored: StoredRun = serde_json::from_str(plan_json).map_err(|e| {
        format!(
            "recording {}: the recorded plan cannot be read: {e}",
            args.recording.display()
        )
    })?;
    let text = replay_text(&stored, &args.recording, args.realtime)?;
    let mut set = args.set.clone();
    if let Some(o) = &args.out {
        let dir = toml::Value::String(absolute(o).display().to_string());
        set.push(format!("output.dir={dir}"));
    }
    let origin = format!(
        "{} (recorded in {})",
        stored.origin,
        args.recording.display()
    );
    let plan = launch::load_text(&origin, &text, &stored.base, &set).map_err(|e| e.to_string())?;
    let opts = RunOptions {
        initial_attitude: stored.initial_attitude,
        initial_velocity: stored.initial_velocity,
        in_process: false,
        stored: Some(StoredRun {
            origin,
            text,
            base: stored.base.clone(),
            set,
            initial_attitude: stored.initial_attitude,
            initial_velocity: stored.initial_velocity,
        }),
        resume: None,
    };
    crate::commands::run::start(&plan, &opts)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stored(text: &str, set: &[&str]) -> StoredRun {
        StoredRun {
            origin: "test.toml".into(),
            text: text.into(),
            base: PathBuf::from("/"),
            set: set.iter().map(|s| s.to_string()).collect(),
            initial_attitude: None,
            initial_velocity: [0.0; 3],
        }
    }

    #[test]
    fn the_source_becomes_the_recording_and_the_aiding_goes_to_the_navigation() {
        let s = stored(
            launch::DEFAULT_LAUNCH,
            &[
                "source.baro=\"/gone/heights.csv\"",
                "output.dir=\"/old\"",
                "output.record=\"/old/run.mcap\"",
                "source.speed=4",
            ],
        );
        let text = replay_text(&s, Path::new("/tmp/x.mcap"), false).unwrap();
        let doc: toml::Table = toml::from_str(&text).unwrap();
        let source = doc["source"].as_table().unwrap();
        assert_eq!(source["kind"].as_str(), Some("recording"));
        assert_eq!(source["path"].as_str(), Some("/tmp/x.mcap"));
        assert!(!source.contains_key("baro") && !source.contains_key("speed"));
        assert!(doc["output"].as_table().unwrap().is_empty());
        assert_eq!(doc["runtime"]["domain"].as_str(), Some("auto"));
        let nav_args = doc["stages"]["navigation"]["args"].as_array().unwrap();
        assert_eq!(nav_args.len(), 1);
        assert_eq!(nav_args[0].as_str(), Some("--baro"));
        // The recorded mode plan and site stay.
        assert_eq!(doc["site"]["lat_deg"].as_float(), Some(55.75));
        assert_eq!(
            doc["mode_plan"]["gyrocompassing"]["min_s"].as_float(),
            Some(480.0)
        );
    }

    /// Overrides that make every stage's executable one that exists here.
    fn with_exes(extra: &[&str]) -> Vec<String> {
        let mut v: Vec<String> = launch::STAGES
            .iter()
            .map(|s| format!("stages.{s}.exe=\"/bin/sh\""))
            .collect();
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    }

    #[test]
    fn output_record_is_a_path_of_the_launch_file() {
        let base = Path::new("/srv/runs");
        let plan = launch::load_text(
            "x.toml",
            launch::DEFAULT_LAUNCH,
            base,
            &with_exes(&["output.record=\"day1.mcap\""]),
        )
        .unwrap();
        assert_eq!(
            plan.record.as_deref(),
            Some(Path::new("/srv/runs/day1.mcap"))
        );
        let bad = launch::load_text(
            "x.toml",
            launch::DEFAULT_LAUNCH,
            base,
            &with_exes(&[
                "source.kind=\"recording\"",
                "source.path=\"/nowhere/r.mcap\"",
            ]),
        )
        .unwrap_err()
        .to_string();
        assert!(
            bad.contains("source.path") && bad.contains("/nowhere/r.mcap"),
            "{bad}"
        );
    }

    #[test]
    fn an_unaided_run_gives_the_navigation_no_aiding() {
        let s = stored(launch::DEFAULT_LAUNCH, &["source.duration_s=60"]);
        let text = replay_text(&s, Path::new("/tmp/x.mcap"), true).unwrap();
        let doc: toml::Table = toml::from_str(&text).unwrap();
        assert!(doc["stages"]["navigation"].get("args").is_none());
        assert_eq!(doc["source"]["realtime"].as_bool(), Some(true));
        assert_eq!(doc["source"]["duration_s"].as_integer(), Some(60));
    }
}
