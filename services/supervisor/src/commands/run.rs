//! `ins run` and `ins check`.

use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};

use crate::launch;
use crate::run::{OutputLock, RunOptions, StoredRun, prepare_output, read_plan, read_resume};

/// Examples shown after `ins run --help`.
pub const EXAMPLES: &str = "\
Examples:
  ins run                                   the main job (built-in launch/default.toml)
  ins run --out out/                        ... writing out/solution.csv and out/summary.json
  ins run --imu lasergyro.imu --imu-format psins --out out/
                                            replay a recording (site from its header)
  ins run --imu drive.csv --lat 55.75 --lon 37.62 --height 150 --initial-attitude 0,0,90
                                            navigate from a known attitude, no alignment
  ins run launch/default.toml --set source.duration_s=300 --set site.lat_deg=40
  ins run --realtime                        pace the replay at the sensor rate
  ins run --record run.mcap --out out/      ... recording it (replay: ins replay run.mcap)
  ins run --serial /dev/ttyUSB0 --protocol xsens --baud 921600 --rate-hz 400 --out out/
                                            a live Xsens MTi; ends on Ctrl-C (SIGINT/SIGTERM)
  ins run --udp 0.0.0.0:16000 --protocol xsens --stop-after 600 --out out/
                                            MTData2 frames over UDP, for 10 min of sensor time

Exit status: 0 on success; 1 with a message saying what is wrong (set-up, a fault, an
interruption; an output folder that cannot be created or written, or that another run holds,
is refused before anything starts); 2 bad arguments; 3 the run completed but something was
lost on the way: IMU samples (the solution has gaps), or messages of its recording (missed, or
dropped at record_queue_bytes with record_overflow = \"drop\": the recording cannot replay the
run exactly); the summary says how many and where; 4 the input stopped on an error (the rows
before it are written); 5 an output could not be written (a full disk, a write error on
solution.csv, summary.json, the recording or the state): the run stopped, the message names the
file and the error, and `ins run --resume DIR` continues it once there is space again. A live
run ends on SIGINT/SIGTERM or --stop-after with its outputs written: 0, or 3 when samples were
missing (the sensor's gaps included).";

/// Replay file formats.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ImuFormat {
    /// The project CSV: `t,dthx,dthy,dthz,dvx,dvy,dvz`.
    Csv,
    /// PSINS SIMU `.imu` text.
    Psins,
    /// KF-GINS text (front-right-down).
    Kfgins,
}

impl ImuFormat {
    fn name(self) -> &'static str {
        match self {
            ImuFormat::Csv => "csv",
            ImuFormat::Psins => "psins",
            ImuFormat::Kfgins => "kfgins",
        }
    }
}

/// Options of `ins run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Launch file (default: the built-in launch/default.toml).
    pub launch: Option<PathBuf>,
    /// Continue the run in DIR whose supervisor was killed (SIGKILL, power loss), with the plan
    /// and options that run stored in DIR/state/, from its last persisted checkpoint; the
    /// rows go on in DIR/solution.csv.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["launch", "imu", "lat", "lon", "height", "initial_attitude", "baro", "realtime", "out", "set"])]
    pub resume: Option<PathBuf>,
    /// Replay this IMU file instead of the launch file's source.
    #[arg(long)]
    pub imu: Option<PathBuf>,
    /// Format of --imu (default: from the file name: .csv, .imu, .txt).
    #[arg(long, value_enum, requires = "imu")]
    pub imu_format: Option<ImuFormat>,
    /// Site latitude [deg].
    #[arg(long, allow_hyphen_values = true)]
    pub lat: Option<f64>,
    /// Site longitude [deg].
    #[arg(long, allow_hyphen_values = true)]
    pub lon: Option<f64>,
    /// Site height [m].
    #[arg(long, allow_hyphen_values = true)]
    pub height: Option<f64>,
    /// Skip the alignment: navigate from ROLL,PITCH,HEADING [deg] from the first sample.
    #[arg(long, value_name = "ROLL,PITCH,HEADING", allow_hyphen_values = true)]
    pub initial_attitude: Option<String>,
    /// Initial velocity VE,VN,VU [m/s] with --initial-attitude.
    #[arg(
        long,
        value_name = "VE,VN,VU",
        requires = "initial_attitude",
        allow_hyphen_values = true
    )]
    pub initial_velocity: Option<String>,
    /// Height aiding: CSV `t,h_m`.
    #[arg(long)]
    pub baro: Option<PathBuf>,
    /// Pace the replay at the sensor rate.
    #[arg(long)]
    pub realtime: bool,
    /// Run every stage's logic in this one process, without shared memory (offline replays;
    /// the same solution.csv, byte for byte).
    #[arg(long, conflicts_with = "resume")]
    pub in_process: bool,
    /// Write DIR/solution.csv and DIR/summary.json.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Run in this domain (default: the launch file's `runtime.domain`, `auto`: one per run),
    /// to watch it with `ins status --domain NAME` and the other introspection commands.
    #[arg(long, value_name = "NAME", conflicts_with = "resume")]
    pub domain: Option<String>,
    /// Override any launch-file value, e.g. --set source.duration_s=300.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Live sensor options (`--serial`, `--udp`, `--protocol`, …).
    #[command(flatten)]
    pub live: crate::live::LiveArgs,
    /// Aided navigation options (`--gnss`, `--gnss-outages`, `--lever-arm`, …).
    #[command(flatten)]
    pub aiding: super::aiding_args::AidingArgs,
    /// Record the run to FILE.mcap: its raw inputs (to replay it exactly with `ins replay`)
    /// and channels Foxglove and Lichtblick show (map, pose, plots).
    #[arg(long, value_name = "FILE.mcap", conflicts_with_all = ["resume", "in_process"])]
    pub record: Option<PathBuf>,
}

/// `ins run`: the scenario options (shared with `ins soak`) and what only a single run takes.
#[derive(Debug, Args)]
pub struct RunCommand {
    /// The run's options.
    #[command(flatten)]
    pub args: RunArgs,
    /// Also write DIR/report.html and the plots as PNG files at the end (needs --out).
    #[arg(long, requires = "out")]
    pub report: bool,
}

impl RunArgs {
    /// The options as `ins run` takes them (without --out and --resume), for a child run.
    pub fn to_args(&self) -> Vec<String> {
        let mut a = Vec::new();
        let path = |p: &Path| absolute_path(p).display().to_string();
        if let Some(l) = &self.launch {
            a.push(path(l));
        }
        if let Some(i) = &self.imu {
            a.extend(["--imu".into(), path(i)]);
        }
        if let Some(f) = self.imu_format {
            a.extend(["--imu-format".into(), f.name().into()]);
        }
        for (flag, v) in [
            ("--lat", self.lat),
            ("--lon", self.lon),
            ("--height", self.height),
        ] {
            if let Some(v) = v {
                a.extend([flag.into(), v.to_string()]);
            }
        }
        if let Some(v) = &self.initial_attitude {
            a.extend(["--initial-attitude".into(), v.clone()]);
        }
        if let Some(v) = &self.initial_velocity {
            a.extend(["--initial-velocity".into(), v.clone()]);
        }
        if let Some(b) = &self.baro {
            a.extend(["--baro".into(), path(b)]);
        }
        if self.realtime {
            a.push("--realtime".into());
        }
        a.extend(self.aiding.to_args());
        if let (Some(m), None, None) = (&self.live.mount, &self.live.serial, &self.live.udp) {
            a.extend(["--mount".into(), m.clone()]);
        }
        for s in &self.set {
            a.extend(["--set".into(), s.clone()]);
        }
        a
    }
}

fn absolute_path(p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir().unwrap_or_default().join(p)
    }
}

fn triple(text: &str, what: &str) -> Result<[f64; 3], String> {
    let v: Vec<&str> = text.split(',').collect();
    if v.len() != 3 {
        return Err(format!(
            "{what}: expected three comma-separated numbers, got {text:?}"
        ));
    }
    let mut out = [0.0; 3];
    for (o, s) in out.iter_mut().zip(v) {
        *o = s
            .trim()
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("{what}: {s:?} is not a number"))?;
    }
    Ok(out)
}

fn absolute(p: &Path) -> String {
    let abs = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir().unwrap_or_default().join(p)
    };
    // A TOML string: quote and escape.
    toml::Value::String(abs.display().to_string()).to_string()
}

/// Runs `ins run`.
pub fn run(command: RunCommand) -> Result<(), crate::Failure> {
    let RunCommand { args, report } = command;
    if let Some(dir) = &args.resume {
        return resume(dir);
    }
    let mut set = Vec::new();
    let (origin, text, base) = launch::read(args.launch.as_deref()).map_err(|e| e.to_string())?;
    // A launch file that describes its CSV's columns keeps them for another --imu file.
    let described = toml::from_str::<toml::Table>(&text)
        .ok()
        .and_then(|t| t.get("source")?.as_table()?.get("columns").cloned())
        .is_some();
    if let Some(imu) = &args.imu {
        if !imu.is_file() {
            return Err(format!("--imu {}: no such file", imu.display()).into());
        }
        set.push("source.kind=replay".to_string());
        set.push(format!("source.path={}", absolute(imu)));
    }
    if let Some(imu) = args
        .imu
        .as_ref()
        .filter(|_| !described || args.imu_format.is_some())
    {
        let format = args
            .imu_format
            .map(|f| f.name().to_string())
            .or_else(|| {
                ins_driver::Format::detect(imu).map(|f| {
                    match f {
                        ins_driver::Format::Csv => "csv",
                        ins_driver::Format::Psins => "psins",
                        ins_driver::Format::KfGins => "kfgins",
                    }
                    .to_string()
                })
            })
            .ok_or_else(|| {
                format!(
                    "--imu {}: cannot tell the format from the name; give --imu-format",
                    imu.display()
                )
            })?;
        if format == "psins" && args.lat.is_none() && args.lon.is_none() {
            // The PSINS header names the site.
            let replay = ins_driver::Replay::open(
                imu,
                ins_driver::Format::Psins,
                ins_driver::ReplayConfig::default(),
            )
            .map_err(|e| e.to_string())?;
            if let Some(h) = replay.psins_header() {
                set.push(format!("site.lat_deg={}", h.latitude_deg));
                set.push(format!("site.lon_deg={}", h.longitude_deg));
                if args.height.is_none() {
                    set.push(format!("site.height_m={}", h.height_m));
                }
            }
        }
        set.push(format!("source.format=\"{format}\""));
    }
    if let Some(v) = args.lat {
        set.push(format!("site.lat_deg={v}"));
    }
    if let Some(v) = args.lon {
        set.push(format!("site.lon_deg={v}"));
    }
    if let Some(v) = args.height {
        set.push(format!("site.height_m={v}"));
    }
    if let Some(b) = &args.baro {
        set.push(format!("source.baro={}", absolute(b)));
    }
    if args.realtime {
        set.push("source.realtime=true".into());
    }
    if let Some(o) = &args.out {
        set.push(format!("output.dir={}", absolute(o)));
    }
    let live = args.live.serial.is_some() || args.live.udp.is_some();
    match (&args.live.mount, live) {
        (Some(m), false) if described => set.push(super::aiding_args::mounting_override(m)?),
        (Some(_), false) => {
            return Err("--mount for a replay needs a described CSV (a launch file with                         [source] columns, as launch/gnss-drive.toml): the other formats are in                         the body frame already"
                .to_string()
                .into());
        }
        _ => {}
    }
    set.extend(args.live.overrides()?);
    set.extend(args.aiding.overrides()?);
    if let Some(r) = &args.record {
        set.push(format!("output.record={}", absolute(r)));
    }
    if let Some(d) = &args.domain {
        set.push(format!("runtime.domain={}", toml::Value::String(d.clone())));
    }
    set.extend(args.set.iter().cloned());
    let initial_attitude = args
        .initial_attitude
        .as_deref()
        .map(|s| triple(s, "--initial-attitude"))
        .transpose()?;
    let initial_velocity = args
        .initial_velocity
        .as_deref()
        .map(|s| triple(s, "--initial-velocity"))
        .transpose()?
        .unwrap_or([0.0; 3]);
    let plan = launch::load_text(&origin, &text, &base, &set).map_err(|e| e.to_string())?;
    if args.in_process && plan.source.is_live() {
        return Err(
            "--in-process is for offline replays: a live sensor runs in the pipeline"
                .to_string()
                .into(),
        );
    }
    let opts = RunOptions {
        initial_attitude,
        initial_velocity,
        in_process: args.in_process,
        stored: Some(StoredRun {
            origin,
            text,
            base,
            set,
            initial_attitude,
            initial_velocity,
        }),
        resume: None,
    };
    // The folder stays locked until the report is written too.
    let (_lock, result) = start_locked(&plan, &opts);
    if report
        && let Some(dir) = &plan.output_dir
        && dir.join("solution.csv").is_file()
    {
        // Also after a failed run: the plots show what happened until then.
        if let Err(e) = super::report::report(dir) {
            eprintln!("ins: error: {}", e.message);
        }
    }
    result
}

/// Runs `ins run --resume DIR`: the plan and options stored in `DIR/state/`, from its last
/// persisted cut.
fn resume(dir: &Path) -> Result<(), crate::Failure> {
    let state_dir = dir.join("state");
    if !state_dir.is_dir() {
        return Err(format!(
            "--resume {}: no state/ folder there (was the run started with --out {}?)",
            dir.display(),
            dir.display()
        )
        .into());
    }
    let stored = read_plan(&state_dir).map_err(|e| e.to_string())?;
    let state = read_resume(&state_dir).map_err(|e| e.to_string())?;
    if state.complete {
        return Err(format!(
            "--resume {}: the run there completed; nothing to resume",
            dir.display()
        )
        .into());
    }
    let mut set = stored.set.clone();
    set.push(format!("output.dir={}", absolute(dir)));
    let plan = launch::load_text(&stored.origin, &stored.text, &stored.base, &set)
        .map_err(|e| e.to_string())?;
    let opts = RunOptions {
        initial_attitude: stored.initial_attitude,
        initial_velocity: stored.initial_velocity,
        in_process: false,
        stored: None,
        resume: Some(state),
    };
    start(&plan, &opts)
}

/// Runs a checked plan (the pipeline, or in this process) and maps the outcome to a failure.
pub fn start(plan: &crate::launch::LaunchPlan, opts: &RunOptions) -> Result<(), crate::Failure> {
    start_locked(plan, opts).1
}

/// [`start`], returning also the lock on the output folder (held until it is dropped).
fn start_locked(
    plan: &crate::launch::LaunchPlan,
    opts: &RunOptions,
) -> (Option<OutputLock>, Result<(), crate::Failure>) {
    // The launch file's `log_format` for the supervisor too; lines keep a progress bar whole.
    ins_runtime::logging::init_logging_to(
        plan.runtime.log_format,
        "warn",
        crate::progress::LogWriter,
    );
    // A file-size limit (RLIMIT_FSIZE) then fails a write with EFBIG, reported like a full
    // disk, instead of killing the process with SIGXFSZ; the stages inherit it.
    // SAFETY: setting a signal's disposition to "ignore" before any thread relies on it.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    let lock = match plan.output_dir.as_deref().map(prepare_output).transpose() {
        Ok(lock) => lock,
        Err(e) => return (None, Err(e.to_string().into())),
    };
    (lock, run_plan(plan, opts))
}

fn run_plan(plan: &crate::launch::LaunchPlan, opts: &RunOptions) -> Result<(), crate::Failure> {
    if opts.in_process
        && (plan.record.is_some() || matches!(plan.source, launch::SourcePlan::Recording { .. }))
    {
        return Err(crate::Failure::from(
            "--in-process neither records nor replays recordings: run the pipeline (without \
             --in-process)"
                .to_string(),
        ));
    }
    let result = if opts.in_process {
        crate::inprocess::run(plan, opts)
    } else {
        crate::run::run(plan, opts)
    };
    result.map(|_| ()).map_err(|e| {
        let status = match e {
            crate::run::RunFailure::Lost { .. }
            | crate::run::RunFailure::RecordingIncomplete(_) => crate::EXIT_LOST,
            crate::run::RunFailure::Input(_) => crate::EXIT_INPUT,
            crate::run::RunFailure::Output(_) => crate::EXIT_OUTPUT,
            _ => 1,
        };
        crate::Failure {
            status,
            message: e.to_string(),
        }
    })
}

/// Runs `ins check`.
pub fn check(path: &Path, set: &[String]) -> Result<(), String> {
    let plan = launch::load(Some(path), set).map_err(|e| e.to_string())?;
    println!(
        "{}: ok ({} stages, source {}, domain {})",
        plan.origin,
        plan.stages.len(),
        match &plan.source {
            launch::SourcePlan::Sim { .. } => "simulator".to_string(),
            launch::SourcePlan::Replay { path, .. } | launch::SourcePlan::Recording { path } => {
                path.display().to_string()
            }
            launch::SourcePlan::Live(live) => crate::live::describe(live),
        },
        plan.runtime.domain
    );
    Ok(())
}
