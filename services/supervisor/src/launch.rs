//! Launch files: what to run and how to sequence it.
//!
//! Read in two steps, as `ripgrep` does with its arguments: a raw serde struct
//! ([`RawLaunch`], `deny_unknown_fields`, so a typo is an error), then [`LaunchPlan`], in which
//! every value is checked and every reference resolved. Every error names the file, the key
//! and the problem. `--set KEY=VALUE` overrides are applied to the TOML tree before both steps,
//! so an override is checked like a line of the file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ins_runtime::config::{ConfigError, RuntimeConfig, parse_toml};
use serde::Deserialize;

/// The launch file used when none is given (`launch/default.toml`, built in).
pub const DEFAULT_LAUNCH: &str = include_str!("../../../launch/default.toml");
/// Name under which the built-in launch file appears in messages.
pub const DEFAULT_LAUNCH_NAME: &str = "launch/default.toml (built in)";

/// The stages of the pipeline, in start order (consumers first, the driver last).
pub const STAGES: [&str; 6] = [
    "health",
    "navigation",
    "attitude",
    "alignment",
    "calibration",
    "driver",
];

/// Stages that run only when the launch file asks for them: `aiding` with an `[aiding]`
/// table (a GNSS source). Their `[stages.NAME]` table is optional (default `exe` `ins-NAME`).
pub const OPTIONAL_STAGES: [&str; 1] = ["aiding"];

/// A launch file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawLaunch {
    /// Shared-memory runtime settings; `domain = "auto"` gives each run its own domain.
    #[serde(default)]
    pub runtime: RuntimeConfig,
    /// The initial position.
    pub site: RawSite,
    /// Where the IMU samples come from.
    pub source: RawSource,
    /// Criteria and timeouts of the mode sequence.
    #[serde(default)]
    pub mode_plan: RawModePlan,
    /// One table per stage: `[stages.driver]`, `[stages.calibration]`, …
    pub stages: BTreeMap<String, RawStage>,
    /// Outputs.
    #[serde(default)]
    pub output: RawOutput,
    /// GNSS/INS aiding (the `ins-aiding` stage): present to run it.
    pub aiding: Option<RawAiding>,
}

/// `[aiding]`: the GNSS source and the filter of the `ins-aiding` stage (README "Aided
/// navigation").
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawAiding {
    /// GNSS fixes: an RTKLIB `.pos` file or NMEA 0183 sentences, or `"sim"` (fixes of the
    /// simulator's truth, `gnss_sim`). Example: `gnss = "gnss.pos"`.
    pub gnss: PathBuf,
    /// The simulated receiver of `gnss = "sim"`: `rate_hz`, `sigma_h_m`, `sigma_v_m`,
    /// `sigma_vel_mps`, `outlier_probability`, `outlier_m`, `seed` (the antenna is
    /// `lever_arm_m`). Example: `gnss_sim = { rate_hz = 10, sigma_h_m = 1.0 }`.
    pub gnss_sim: Option<toml::Table>,
    /// `"rtklib-pos"` or `"nmea"` (default: from the content, then the extension).
    pub gnss_format: Option<String>,
    /// Outages withheld from the filter: `[[start_s, len_s], …]`, seconds from the first fix.
    /// Example: `gnss_outages = [[40, 15], [85, 15]]`.
    #[serde(default)]
    pub gnss_outages: Vec<[f64; 2]>,
    /// Added to the fixes' times to put them on the IMU's time scale [s] (0 when both are GPS
    /// time).
    #[serde(default)]
    pub gnss_time_offset_s: f64,
    /// The GNSS antenna from the IMU, vehicle (body) frame right, forward, up [m].
    #[serde(default)]
    pub lever_arm_m: [f64; 3],
    /// The filter's noise preset: `"navigation"`, `"tactical"` or `"consumer"` (the
    /// simulator's grades; default: the simulator's grade, else `"tactical"`).
    pub grade: Option<String>,
    /// Feedback lag D [samples]: a correction computed at sample k applies at k + D.
    #[serde(default = "default_aiding_lag")]
    pub lag: u64,
    /// Any field of the filter's configuration (`ins_aiding::FilterConfig`, README), over the
    /// preset. Example: `filter = { zupt_sigma = 0.02 }`.
    pub filter: Option<toml::Table>,
    /// The stage's measurement schedule (the fields of `ins_aiding::drive::DriveConfig` but `filter`: ZUPT, NHC, GNSS
    /// velocity). Example: `stage = { nhc = { min_speed = 3.0 } }`.
    pub stage: Option<toml::Table>,
}

fn default_aiding_lag() -> u64 {
    16
}

/// `[site]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSite {
    /// Latitude [deg], −90..90. Example: `lat_deg = 55.75`.
    pub lat_deg: f64,
    /// Longitude [deg], −180..360.
    pub lon_deg: f64,
    /// Height above the ellipsoid [m].
    #[serde(default)]
    pub height_m: f64,
}

/// `[source]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSource {
    /// `"sim"` (the simulator), `"replay"` (a recorded file) or `"recording"` (the raw inputs
    /// of an MCAP recording of a run, as `ins replay` sets it).
    pub kind: String,
    /// Replay: the recording. Relative paths are relative to the launch file.
    pub path: Option<PathBuf>,
    /// Replay: `csv`, `psins` or `kfgins` (default: from the file name).
    pub format: Option<String>,
    /// Simulator: `stationary` (at rest at the site) or `road` (120 s at rest, then a drive:
    /// accelerate, a right turn, a vibrating climb, brake; 220 s in all).
    #[serde(default = "default_scenario")]
    pub scenario: String,
    /// Simulator: `navigation`, `tactical`, `consumer` or `perfect`.
    #[serde(default = "default_grade")]
    pub grade: String,
    /// Simulator: length of the run [s].
    #[serde(default = "default_duration")]
    pub duration_s: f64,
    /// Simulator: sample rate [Hz], 50..2000.
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    /// Simulator: true roll, pitch, heading [deg].
    #[serde(default)]
    pub attitude_deg: [f64; 3],
    /// Simulator: seed of the sensor errors and noise.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Pace the samples at the sensor rate instead of as fast as possible.
    #[serde(default)]
    pub realtime: bool,
    /// Replay at this multiple of real time (overrides `realtime`).
    pub speed: Option<f64>,
    /// Height aiding, CSV `t,h_m`.
    pub baro: Option<PathBuf>,
    /// Live (`serial`): baud rate (default 115200).
    pub baud: Option<u32>,
    /// Live (`udp`): the address to listen on, `"ADDR:PORT"`.
    pub addr: Option<String>,
    /// Live: the sensor's protocol, `"xsens"` (the default).
    pub protocol: Option<String>,
    /// Live: the mounting, `"FLU"` (x forward, y left, z up: the default), `"FRD"`, … or
    /// `[roll, pitch, yaw]` degrees turning the default.
    pub mount: Option<toml::Value>,
    /// Live: end the run after this much sensor time [s].
    pub stop_after_s: Option<f64>,
    /// Replay of another logger's CSV (`format = "described"`): its columns, units, time base
    /// and mounting (`ins_imu::CsvDescription`, README "Replaying your own data"). Example:
    /// `columns = { gps_week = "gps_week", gps_tow = "gps_tow_s", gyro = ["gx", "gy", "gz"],
    /// accel = ["ax", "ay", "az"], kind = "rates", units = { gyro = "deg/s", accel = "g" } }`.
    pub columns: Option<toml::Table>,
}

fn default_scenario() -> String {
    "stationary".into()
}
fn default_grade() -> String {
    "navigation".into()
}
fn default_duration() -> f64 {
    900.0
}
fn default_rate() -> f64 {
    200.0
}
fn default_seed() -> u64 {
    1
}

/// `[mode_plan]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawModePlan {
    /// Sample time between alignment checkpoints [s].
    pub checkpoint_s: f64,
    /// Coarse leveling: `min_s`, `max_s`.
    pub coarse_leveling: RawPhase,
    /// Fine leveling.
    pub fine_leveling: RawPhase,
    /// Gyrocompassing.
    pub gyrocompassing: RawPhase,
    /// What to do when the alignment reports motion: `"restart"` (coarse leveling again) or
    /// `"fault"`.
    pub on_motion: String,
    /// What to do when a phase reaches `max_s` without converging: `"continue"` (go on, flag
    /// it) or `"fault"`.
    pub on_timeout: String,
    /// The health stage reports the IMU stream stopped (said, and waited for) after this
    /// long [ms]; a live sensor's that stops this long has paused (degraded): the run waits.
    pub imu_stopped_ms: u64,
    /// Where the heading comes from: `"gyrocompass"` (coarse → fine leveling →
    /// gyrocompassing), `"gnss"` (coarse leveling → heading from GNSS motion: a unit that
    /// cannot gyrocompass, with `[aiding]`) or `"given"` (coarse leveling, then `heading_deg`).
    pub heading: String,
    /// With `heading = "given"`: the true heading [deg].
    pub heading_deg: Option<f64>,
    /// With `heading = "gnss"`: the phase's limits (`max_s`: no motion by then is a fault).
    pub gnss_heading: RawPhase,
    /// With `heading = "gnss"`: the horizontal GNSS speed from which the course over ground
    /// gives the heading [m/s].
    pub min_speed_mps: f64,
}

impl Default for RawModePlan {
    fn default() -> Self {
        RawModePlan {
            checkpoint_s: 1.0,
            coarse_leveling: RawPhase {
                min_s: 10.0,
                max_s: 30.0,
            },
            fine_leveling: RawPhase {
                min_s: 60.0,
                max_s: 120.0,
            },
            gyrocompassing: RawPhase {
                min_s: 120.0,
                max_s: 600.0,
            },
            on_motion: "restart".into(),
            on_timeout: "continue".into(),
            imu_stopped_ms: 2000,
            heading: "gyrocompass".into(),
            heading_deg: None,
            gnss_heading: RawPhase {
                min_s: 0.0,
                max_s: 600.0,
            },
            min_speed_mps: 0.5,
        }
    }
}

/// Times of one phase.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawPhase {
    /// Shortest time in the phase [s] (sample time).
    pub min_s: f64,
    /// Longest time in the phase [s]: the timeout.
    pub max_s: f64,
}

/// `[stages.NAME]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawStage {
    /// The executable implementing the stage: a path, or a name looked up next to `ins` and
    /// then in `PATH`. Swap a stage by changing this line.
    pub exe: String,
    /// Extra arguments appended to the ones the supervisor gives.
    #[serde(default)]
    pub args: Vec<String>,
    /// Restart policy.
    #[serde(default)]
    pub restart: RawRestart,
    /// CPU affinity: the CPUs the stage may run on, e.g. `cpus = [1]` (default: any).
    pub cpus: Option<Vec<i64>>,
    /// Real-time priority: SCHED_FIFO at this priority, 1..=99, e.g. `rt_priority = 80`
    /// (default: the normal scheduler).
    pub rt_priority: Option<i64>,
}

/// `restart = { policy = "on-failure", max = 5, window_s = 60, backoff_ms = 10 }` (the
/// default for every stage: a restarted stage resumes from its checkpoint).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawRestart {
    /// `never`, `on-failure` or `always`.
    pub policy: String,
    /// Most restarts within `window_s`.
    pub max: u32,
    /// The window [s] (wall-clock).
    pub window_s: f64,
    /// Wait before the first restart [ms]; doubles with each restart in the window.
    pub backoff_ms: u64,
}

impl Default for RawRestart {
    fn default() -> Self {
        RawRestart {
            policy: "on-failure".into(),
            max: 5,
            window_s: 60.0,
            backoff_ms: 10,
        }
    }
}

/// `[output]`.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawOutput {
    /// Directory for `solution.csv` and `summary.json` (none: no files).
    pub dir: Option<PathBuf>,
    /// Record the run to this MCAP file (`ins run --record`; replay it with `ins replay`).
    pub record: Option<PathBuf>,
    /// Bound of the recorder's queue [bytes] (default 67108864, 64 MiB; at least 1). Example:
    /// `record_queue_bytes = 16777216`.
    pub record_queue_bytes: Option<u64>,
    /// At the queue's bound: `"hold"` (default; the recorder waits for the disk and holds the
    /// lossless driver back: nothing is lost) or `"drop"` (drop and count: the run is never
    /// held, but a recording that dropped cannot replay the run exactly, exit status 3).
    pub record_overflow: Option<String>,
}

/// Restart policy of a stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RestartPolicy {
    /// Never restart.
    Never,
    /// Restart when the stage exits with an error or a signal.
    OnFailure,
    /// Restart whenever the stage exits before the run ends.
    Always,
}

/// A checked stage.
#[derive(Debug, Clone)]
pub struct StagePlan {
    /// Stage name (`driver`, …), also its instance name.
    pub name: String,
    /// Resolved executable.
    pub exe: PathBuf,
    /// Extra arguments.
    pub args: Vec<String>,
    /// Restart policy.
    pub restart: RestartPolicy,
    /// Most restarts in the window.
    pub max_restarts: u32,
    /// Window [s].
    pub window_s: f64,
    /// First backoff [ms].
    pub backoff_ms: u64,
    /// CPU affinity and SCHED_FIFO priority, applied before the stage starts.
    pub realtime: crate::realtime::StageRealtime,
}

/// The IMU source.
#[derive(Debug, Clone, PartialEq)]
pub enum SourcePlan {
    /// The simulator, stationary at the site.
    Sim {
        /// `stationary` or `road`.
        scenario: String,
        /// Preset grade.
        grade: String,
        /// Run length [s].
        duration_s: f64,
        /// Rate [Hz].
        rate_hz: f64,
        /// True roll, pitch, heading [deg].
        attitude_deg: [f64; 3],
        /// Seed.
        seed: u64,
    },
    /// A recording.
    Replay {
        /// The file.
        path: PathBuf,
        /// Its format, if given.
        format: Option<String>,
        /// A described CSV's columns (`format = "described"`), as JSON for the driver.
        columns: Option<String>,
    },
    /// The raw inputs of an MCAP recording of a run (`ins replay`).
    Recording {
        /// The `.mcap` file.
        path: PathBuf,
    },
    /// A live sensor (serial or UDP).
    Live(crate::live::LivePlan),
}

impl SourcePlan {
    /// Whether the source is a live sensor.
    pub fn is_live(&self) -> bool {
        matches!(self, SourcePlan::Live(_))
    }
}

/// Phase limits in sample time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhaseLimits {
    /// Shortest [s].
    pub min_s: f64,
    /// Longest [s].
    pub max_s: f64,
}

/// The checked mode plan.
#[derive(Debug, Clone, PartialEq)]
pub struct ModePlan {
    /// Checkpoint spacing [s].
    pub checkpoint_s: f64,
    /// Coarse leveling.
    pub coarse: PhaseLimits,
    /// Fine leveling.
    pub fine: PhaseLimits,
    /// Gyrocompassing.
    pub gyrocompass: PhaseLimits,
    /// Restart the alignment on motion (else fault).
    pub restart_on_motion: bool,
    /// Fault on a phase timeout (else continue).
    pub fault_on_timeout: bool,
    /// IMU stopped limit [ms].
    pub imu_stopped_ms: u64,
    /// Where the heading comes from.
    pub heading: HeadingPlan,
    /// The heading from GNSS motion.
    pub gnss_heading: PhaseLimits,
}

/// Where the alignment's heading comes from (`mode_plan.heading`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HeadingPlan {
    /// Gyrocompassing (a unit whose gyros sense the Earth rate).
    Gyrocompass,
    /// The course over ground of the moving vehicle, from this GNSS speed on [m/s].
    Gnss {
        /// Horizontal speed threshold [m/s].
        min_speed_mps: f64,
    },
    /// A heading given by the user [deg], after coarse leveling.
    Given {
        /// True heading [deg].
        heading_deg: f64,
    },
}

/// The aiding stage's plan.
#[derive(Debug, Clone, PartialEq)]
pub struct AidingPlan {
    /// The GNSS file (`sim` with `gnss_sim`).
    pub gnss: PathBuf,
    /// The simulated receiver, as JSON for `ins-driver --gnss-sim`.
    pub gnss_sim: Option<String>,
    /// Its format, if given (`rtklib-pos`, `nmea`).
    pub gnss_format: Option<String>,
    /// Outages (start, length) [s] from the first fix.
    pub outages: Vec<[f64; 2]>,
    /// Added to the fixes' times [s].
    pub time_offset_s: f64,
    /// Antenna from the IMU, body RFU [m].
    pub lever_arm_m: [f64; 3],
    /// The filter's noise preset.
    pub grade: String,
    /// Feedback lag D [samples].
    pub lag: u64,
    /// The stage's whole configuration (the filter's preset, lever arm and `filter`
    /// overrides; the stage's schedule), as JSON for `ins-aiding --config`.
    pub config_json: String,
}

/// A checked launch file.
#[derive(Debug, Clone)]
pub struct LaunchPlan {
    /// Where it came from.
    pub origin: String,
    /// Runtime settings; `domain` resolved (never `auto`).
    pub runtime: RuntimeConfig,
    /// Site: latitude, longitude [deg], height [m].
    pub site: (f64, f64, f64),
    /// Source.
    pub source: SourcePlan,
    /// Real-time pacing factor (None: as fast as possible).
    pub speed: Option<f64>,
    /// Height aiding file.
    pub baro: Option<PathBuf>,
    /// Mode plan.
    pub mode_plan: ModePlan,
    /// Stages by name.
    pub stages: BTreeMap<String, StagePlan>,
    /// Output directory.
    pub output_dir: Option<PathBuf>,
    /// MCAP file to record the run to.
    pub record: Option<PathBuf>,
    /// GNSS/INS aiding (`[aiding]`).
    pub aiding: Option<AidingPlan>,
    /// The recorder's queue: its bound and what happens at it.
    pub record_queue: ins_recording::QueueLimit,
}

impl LaunchPlan {
    /// The stages of a run, in start order (consumers first): the alignment only when
    /// `aligning`, the aiding stage only with `[aiding]`.
    pub fn active_stages(&self, aligning: bool) -> Vec<&'static str> {
        let mut v = vec!["health"];
        if self.aiding.is_some() {
            v.push("aiding");
        }
        v.extend(
            STAGES
                .iter()
                .copied()
                .filter(|s| *s != "health" && (aligning || *s != "alignment")),
        );
        v
    }
}

/// Reads a launch file (or the built-in default with `path = None`), applies `--set`
/// overrides, and checks it.
pub fn load(path: Option<&Path>, overrides: &[String]) -> Result<LaunchPlan, ConfigError> {
    let (origin, text, base) = read(path)?;
    load_text(&origin, &text, &base, overrides)
}

/// A launch file's name (for messages), text and folder (`None`: the built-in one).
pub fn read(path: Option<&Path>) -> Result<(String, String, PathBuf), ConfigError> {
    Ok(match path {
        Some(p) => {
            let text = std::fs::read_to_string(p).map_err(|e| ConfigError {
                file: p.display().to_string(),
                line: None,
                key: String::new(),
                reason: format!("cannot read: {e}"),
            })?;
            let base = p.parent().map(Path::to_path_buf).unwrap_or_default();
            (p.display().to_string(), text, base)
        }
        None => (
            DEFAULT_LAUNCH_NAME.to_string(),
            DEFAULT_LAUNCH.to_string(),
            std::env::current_dir().unwrap_or_default(),
        ),
    })
}

/// Loads a launch plan from its text, with overrides; `origin` names it, relative paths are
/// resolved against `base`.
pub fn load_text(
    origin: &str,
    text: &str,
    base: &Path,
    overrides: &[String],
) -> Result<LaunchPlan, ConfigError> {
    let rewritten = apply_overrides(text, origin, overrides)?;
    let raw: RawLaunch = parse_toml(&rewritten, origin).map_err(|e| {
        if overrides.is_empty() {
            return e;
        }
        // With overrides the text parsed is rewritten (`toml::to_string` orders it anew), so
        // its line numbers are not the file's: the line is the file's own when the file alone
        // has the same problem, else there is none (the key still names the place).
        let line = parse_toml::<RawLaunch>(text, origin)
            .err()
            .filter(|alone| alone.key == e.key && alone.reason == e.reason)
            .and_then(|alone| alone.line);
        ConfigError { line, ..e }
    })?;
    validate(raw, origin, base)
}

/// Applies `KEY=VALUE` overrides (dotted keys; the value is TOML, or a bare string) to the
/// text of a launch file, returning the new text.
pub fn apply_overrides(
    text: &str,
    origin: &str,
    overrides: &[String],
) -> Result<String, ConfigError> {
    if overrides.is_empty() {
        return Ok(text.to_string());
    }
    let mut doc: toml::Table = parse_toml(text, origin)?;
    for o in overrides {
        let (key, value) = o.split_once('=').ok_or_else(|| {
            ConfigError::invalid("--set", o, "expected KEY=VALUE, e.g. site.lat_deg=45.0")
        })?;
        let key = key.trim();
        let value = parse_value(value.trim());
        let parts: Vec<&str> = key.split('.').collect();
        if parts.iter().any(|p| p.is_empty()) {
            return Err(ConfigError::invalid("--set", key, "empty key component"));
        }
        let mut table = &mut doc;
        for p in &parts[..parts.len() - 1] {
            let entry = table
                .entry(p.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            table = entry.as_table_mut().ok_or_else(|| {
                ConfigError::invalid("--set", key, format!("`{p}` is not a table"))
            })?;
        }
        table.insert(parts[parts.len() - 1].to_string(), value);
    }
    toml::to_string(&doc).map_err(|e| ConfigError::invalid("--set", "", e.to_string()))
}

fn parse_value(v: &str) -> toml::Value {
    // A TOML value (number, bool, array, quoted string), else the text as a string.
    match toml::from_str::<toml::Table>(&format!("v = {v}")) {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or_else(|| toml::Value::String(v.into())),
        Err(_) => toml::Value::String(v.to_string()),
    }
}

/// `path` (already resolved) if it is an existing file; else an error naming `key`.
fn existing_file(origin: &str, key: &str, path: &Path) -> Result<PathBuf, ConfigError> {
    if path.is_file() {
        Ok(path.to_path_buf())
    } else {
        Err(ConfigError::invalid(
            origin,
            key,
            format!("{} does not exist or is not a file", path.display()),
        ))
    }
}

fn check_range(origin: &str, key: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if !(v.is_finite() && v >= lo && v <= hi) {
        return Err(ConfigError::invalid(
            origin,
            key,
            format!("{v} is outside {lo}..={hi}"),
        ));
    }
    Ok(())
}

fn validate(raw: RawLaunch, origin: &str, base: &Path) -> Result<LaunchPlan, ConfigError> {
    let mut runtime = raw.runtime.clone();
    if runtime.domain == "auto" {
        runtime.domain = format!("run{}", std::process::id());
    }
    runtime.validate(origin)?;
    validate_site(&raw.site, origin)?;
    let resolve = |p: &Path| resolve_path(p, base);
    let source = validate_source(&raw.source, origin, base)?;
    let (speed, baro) = validate_pace_and_aiding(&raw.source, origin, base)?;
    let mode_plan = validate_mode_plan(&raw.mode_plan, origin)?;
    let aiding = match &raw.aiding {
        Some(a) => Some(crate::launch_aiding::validate(
            a,
            &raw.source,
            &raw.mode_plan,
            origin,
            base,
        )?),
        None => None,
    };
    crate::launch_aiding::check_heading(&mode_plan, aiding.as_ref(), &raw, origin)?;
    let stages = validate_stages(&raw.stages, origin, base, aiding.is_some())?;
    let record_queue = validate_record_queue(&raw.output, origin)?;
    Ok(LaunchPlan {
        origin: origin.to_string(),
        runtime,
        site: (raw.site.lat_deg, raw.site.lon_deg, raw.site.height_m),
        source,
        speed,
        baro,
        mode_plan,
        stages,
        output_dir: raw.output.dir.map(|d| resolve(&d)),
        record: raw.output.record.map(|d| resolve(&d)),
        aiding,
        record_queue,
    })
}

/// `output.record_queue_bytes` and `output.record_overflow`.
fn validate_record_queue(
    o: &RawOutput,
    origin: &str,
) -> Result<ins_recording::QueueLimit, ConfigError> {
    use ins_recording::{DEFAULT_QUEUE_BYTES, Overflow, QueueLimit};
    let bytes = o.record_queue_bytes.unwrap_or(DEFAULT_QUEUE_BYTES);
    if bytes == 0 {
        return Err(ConfigError::invalid(
            origin,
            "output.record_queue_bytes",
            "0 bytes: the queue needs at least 1 (an entry is always taken into an empty queue)",
        ));
    }
    let overflow = match o.record_overflow.as_deref() {
        None | Some("hold") => Overflow::Hold,
        Some("drop") => Overflow::Drop,
        Some(other) => {
            return Err(ConfigError::invalid(
                origin,
                "output.record_overflow",
                format!("unknown value {other:?}: use \"hold\" or \"drop\""),
            ));
        }
    };
    Ok(QueueLimit { bytes, overflow })
}

/// A path of the launch file: absolute, or relative to the launch file's folder.
fn resolve_path(p: &Path, base: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}

fn validate_site(site: &RawSite, origin: &str) -> Result<(), ConfigError> {
    check_range(origin, "site.lat_deg", site.lat_deg, -90.0, 90.0)?;
    check_range(origin, "site.lon_deg", site.lon_deg, -180.0, 360.0)?;
    check_range(origin, "site.height_m", site.height_m, -1000.0, 100_000.0)?;

    Ok(())
}

fn validate_source(s: &RawSource, origin: &str, base: &Path) -> Result<SourcePlan, ConfigError> {
    let resolve = |p: &Path| resolve_path(p, base);
    let source = match s.kind.as_str() {
        "sim" => {
            if !["stationary", "road"].contains(&s.scenario.as_str()) {
                return Err(ConfigError::invalid(
                    origin,
                    "source.scenario",
                    format!("unknown scenario {:?}: use stationary or road", s.scenario),
                ));
            }
            if !["navigation", "tactical", "consumer", "perfect"].contains(&s.grade.as_str()) {
                return Err(ConfigError::invalid(
                    origin,
                    "source.grade",
                    format!(
                        "unknown grade {:?}: use navigation, tactical, consumer or perfect",
                        s.grade
                    ),
                ));
            }
            check_range(origin, "source.duration_s", s.duration_s, 1.0, 86_400.0)?;
            check_range(origin, "source.rate_hz", s.rate_hz, 50.0, 2000.0)?;
            check_range(
                origin,
                "source.attitude_deg[0]",
                s.attitude_deg[0],
                -180.0,
                180.0,
            )?;
            check_range(
                origin,
                "source.attitude_deg[1]",
                s.attitude_deg[1],
                -90.0,
                90.0,
            )?;
            check_range(
                origin,
                "source.attitude_deg[2]",
                s.attitude_deg[2],
                -360.0,
                360.0,
            )?;
            SourcePlan::Sim {
                scenario: s.scenario.clone(),
                grade: s.grade.clone(),
                duration_s: s.duration_s,
                rate_hz: s.rate_hz,
                attitude_deg: s.attitude_deg,
                seed: s.seed,
            }
        }
        "replay" => {
            let path = s.path.as_ref().ok_or_else(|| {
                ConfigError::invalid(origin, "source.path", "a replay needs the recording's path")
            })?;
            let format = match (&s.format, &s.columns) {
                (None, Some(_)) => Some("described".to_string()),
                (f, _) => f.clone(),
            };
            if let Some(f) = &format
                && !["csv", "psins", "kfgins", "described"].contains(&f.as_str())
            {
                return Err(ConfigError::invalid(
                    origin,
                    "source.format",
                    format!("unknown format {f:?}: use csv, psins, kfgins or described"),
                ));
            }
            let columns = crate::launch_aiding::columns_json(s, format.as_deref(), origin)?;
            let path = existing_file(origin, "source.path", &resolve(path))?;
            SourcePlan::Replay {
                path,
                format,
                columns,
            }
        }
        "recording" => {
            let path = s.path.as_ref().ok_or_else(|| {
                ConfigError::invalid(origin, "source.path", "a recording needs its .mcap file")
            })?;
            let path = existing_file(origin, "source.path", &resolve(path))?;
            SourcePlan::Recording { path }
        }
        "serial" | "udp" => crate::live::validate(s, origin, base)?,
        other => {
            return Err(ConfigError::invalid(
                origin,
                "source.kind",
                format!(
                    "unknown source kind {other:?}: use \"sim\", \"replay\", \"recording\", \"serial\" \
                     or \"udp\""
                ),
            ));
        }
    };
    Ok(source)
}

/// `source.speed`/`source.realtime` as the replay speed (None: as fast as possible), and
/// `source.baro`.
type PaceAndAiding = (Option<f64>, Option<PathBuf>);

fn validate_pace_and_aiding(
    s: &RawSource,
    origin: &str,
    base: &Path,
) -> Result<PaceAndAiding, ConfigError> {
    let resolve = |p: &Path| resolve_path(p, base);
    let speed = match (s.speed, s.realtime) {
        (Some(f), _) => {
            check_range(origin, "source.speed", f, 1e-3, 1e4)?;
            Some(f)
        }
        (None, true) => Some(1.0),
        (None, false) => None,
    };
    let baro = match &s.baro {
        Some(b) => Some(existing_file(origin, "source.baro", &resolve(b))?),
        None => None,
    };

    Ok((speed, baro))
}

fn validate_mode_plan(mp: &RawModePlan, origin: &str) -> Result<ModePlan, ConfigError> {
    check_range(
        origin,
        "mode_plan.checkpoint_s",
        mp.checkpoint_s,
        0.01,
        60.0,
    )?;
    let phase = |key: &str, p: RawPhase| -> Result<PhaseLimits, ConfigError> {
        check_range(
            origin,
            &format!("mode_plan.{key}.min_s"),
            p.min_s,
            0.0,
            86_400.0,
        )?;
        check_range(
            origin,
            &format!("mode_plan.{key}.max_s"),
            p.max_s,
            0.0,
            86_400.0,
        )?;
        if p.max_s < p.min_s {
            return Err(ConfigError::invalid(
                origin,
                &format!("mode_plan.{key}.max_s"),
                format!("{} is less than min_s ({})", p.max_s, p.min_s),
            ));
        }
        Ok(PhaseLimits {
            min_s: p.min_s,
            max_s: p.max_s,
        })
    };
    let restart_on_motion = match mp.on_motion.as_str() {
        "restart" => true,
        "fault" => false,
        o => {
            return Err(ConfigError::invalid(
                origin,
                "mode_plan.on_motion",
                format!("unknown action {o:?}: use \"restart\" or \"fault\""),
            ));
        }
    };
    let fault_on_timeout = match mp.on_timeout.as_str() {
        "continue" => false,
        "fault" => true,
        o => {
            return Err(ConfigError::invalid(
                origin,
                "mode_plan.on_timeout",
                format!("unknown action {o:?}: use \"continue\" or \"fault\""),
            ));
        }
    };
    let mode_plan = ModePlan {
        checkpoint_s: mp.checkpoint_s,
        coarse: phase("coarse_leveling", mp.coarse_leveling)?,
        fine: phase("fine_leveling", mp.fine_leveling)?,
        gyrocompass: phase("gyrocompassing", mp.gyrocompassing)?,
        restart_on_motion,
        fault_on_timeout,
        imu_stopped_ms: mp.imu_stopped_ms,
        heading: crate::launch_aiding::heading_plan(mp, origin)?,
        gnss_heading: phase("gnss_heading", mp.gnss_heading)?,
    };

    Ok(mode_plan)
}

fn validate_stages(
    raw: &BTreeMap<String, RawStage>,
    origin: &str,
    base: &Path,
    aided: bool,
) -> Result<BTreeMap<String, StagePlan>, ConfigError> {
    let mut stages = BTreeMap::new();
    for name in raw.keys() {
        if !STAGES.contains(&name.as_str()) && !OPTIONAL_STAGES.contains(&name.as_str()) {
            return Err(ConfigError::invalid(
                origin,
                &format!("stages.{name}"),
                format!(
                    "unknown stage; the stages are {}, {}",
                    STAGES.join(", "),
                    OPTIONAL_STAGES.join(", ")
                ),
            ));
        }
    }
    let default_aiding = RawStage {
        exe: "ins-aiding".into(),
        args: Vec::new(),
        restart: RawRestart::default(),
        cpus: None,
        rt_priority: None,
    };
    let optional = OPTIONAL_STAGES.iter().filter(|_| aided);
    for name in STAGES.iter().chain(optional) {
        let name = *name;
        let st = match raw.get(name) {
            Some(st) => st,
            None if name == "aiding" => &default_aiding,
            None => {
                return Err(ConfigError::invalid(
                    origin,
                    &format!("stages.{name}"),
                    "missing: every stage needs its table with `exe`",
                ));
            }
        };
        let key = |k: &str| format!("stages.{name}.{k}");
        let exe = resolve_exe(&st.exe, base).ok_or_else(|| {
            ConfigError::invalid(
                origin,
                &key("exe"),
                format!(
                    "{:?} not found (looked next to ins, relative to the launch file, and in PATH)",
                    st.exe
                ),
            )
        })?;
        let restart = match st.restart.policy.as_str() {
            "never" => RestartPolicy::Never,
            "on-failure" => RestartPolicy::OnFailure,
            "always" => RestartPolicy::Always,
            o => {
                return Err(ConfigError::invalid(
                    origin,
                    &key("restart.policy"),
                    format!("unknown policy {o:?}: use never, on-failure or always"),
                ));
            }
        };
        check_range(
            origin,
            &key("restart.window_s"),
            st.restart.window_s,
            0.1,
            86_400.0,
        )?;
        if st.restart.max > 100 {
            return Err(ConfigError::invalid(
                origin,
                &key("restart.max"),
                format!("{} is more than 100", st.restart.max),
            ));
        }
        stages.insert(
            name.to_string(),
            StagePlan {
                name: name.to_string(),
                exe,
                args: st.args.clone(),
                restart,
                max_restarts: st.restart.max,
                window_s: st.restart.window_s,
                backoff_ms: st.restart.backoff_ms,
                realtime: validate_realtime(st, origin, name)?,
            },
        );
    }

    Ok(stages)
}

/// `stages.NAME.cpus` and `stages.NAME.rt_priority`. Whether this machine has those CPUs or
/// allows the priority is the run's matter (a warning): the file may be for another machine.
fn validate_realtime(
    st: &RawStage,
    origin: &str,
    name: &str,
) -> Result<crate::realtime::StageRealtime, ConfigError> {
    use crate::realtime::{MAX_CPUS, RT_PRIORITY_MAX, StageRealtime};
    let mut cpus = Vec::new();
    if let Some(list) = &st.cpus {
        let key = format!("stages.{name}.cpus");
        if list.is_empty() {
            return Err(ConfigError::invalid(
                origin,
                &key,
                "empty: name at least one CPU, or leave the key out for any CPU",
            ));
        }
        for (i, &c) in list.iter().enumerate() {
            if !(0..MAX_CPUS as i64).contains(&c) {
                return Err(ConfigError::invalid(
                    origin,
                    &format!("{key}[{i}]"),
                    format!("CPU {c} is outside 0..={}", MAX_CPUS - 1),
                ));
            }
            if cpus.contains(&(c as usize)) {
                return Err(ConfigError::invalid(
                    origin,
                    &format!("{key}[{i}]"),
                    format!("CPU {c} is named twice"),
                ));
            }
            cpus.push(c as usize);
        }
    }
    let rt_priority = match st.rt_priority {
        Some(p) if !(1..=RT_PRIORITY_MAX).contains(&p) => {
            return Err(ConfigError::invalid(
                origin,
                &format!("stages.{name}.rt_priority"),
                format!("{p} is outside 1..={RT_PRIORITY_MAX} (SCHED_FIFO priorities)"),
            ));
        }
        p => p.map(|p| p as i32),
    };
    Ok(StageRealtime { cpus, rt_priority })
}

/// Finds an executable: a path (absolute or relative to the launch file), else a name next to
/// the running `ins`, else in `PATH`.
pub fn resolve_exe(exe: &str, base: &Path) -> Option<PathBuf> {
    let is_file = |p: &Path| p.is_file();
    if exe.contains('/') {
        let p = Path::new(exe);
        let p = if p.is_absolute() {
            p.to_path_buf()
        } else {
            base.join(p)
        };
        return is_file(&p).then_some(p);
    }
    if let Ok(me) = std::env::current_exe()
        && let Some(dir) = me.parent()
    {
        let p = dir.join(exe);
        if is_file(&p) {
            return Some(p);
        }
    }
    std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|d| d.join(exe))
            .find(|p| is_file(p))
    })
}
