//! The `ins-driver` process: a thin loop over [`Source`] that publishes
//!
//! - `ins/v1/imu/raw` ([`RawImu`]) for every sample, lossless by default (a full consumer
//!   blocks the driver, which is what a replay wants);
//! - `ins/v1/truth/state` ([`TruthSample`]) for every simulated sample, with the header of its
//!   IMU sample;
//! - `ins/v1/aiding/height` ([`HeightAiding`]) from `--baro`, each measurement published just
//!   before the first IMU sample whose time exceeds it.
//!
//! Start-up follows the protocol of the README: publishers first, then `--wait-ready` (every
//! listed instance must report Ready), then data. A stream with nothing to carry (no truth in
//! a replay, no `--baro`, a height file read to its end) is ended at once, so consumers never
//! wait on it. At the end, on an input error or on SIGINT/SIGTERM every stream still open gets
//! its end-of-stream sample (with [`HEADER_STREAM_ERROR`] after an input error), so
//! downstream stages flush and finish.
//!
//! [`main`] maps the outcome to the exit status (see [`EXIT_STATUS_HELP`]).

use std::io::{BufReader, IsTerminal, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::{Parser, ValueEnum};
use ins_messages::topics::{HeightAidingTopic, RawImuTopic, TruthTopic};
use ins_messages::{
    HEADER_END_OF_STREAM, HEADER_STREAM_ERROR, Header, HeightAiding, IMU_GAP_BEFORE, IMU_INVALID,
    IMU_SATURATED, RawImu, StageId, StageState, TruthSample,
};
use ins_navmath::rotation::Euler;
use ins_runtime::{Output, ReceiveError, Stage, StageArgs, mono_ns};

use crate::baro::{BaroReader, BaroSample};
use crate::error::{ErrorPolicy, ReplayError, ReplayReport};
use crate::pacer::{Pace, Pacer};
use crate::record::{ImuRecord, status};
use crate::replay::{Format, ReplayConfig};
use crate::sensor::{Grade, ImuErrors};
use crate::sim::{SimConfig, SimError, Simulator};
use crate::source::Source;
use crate::trajectory::{Script, Segment, Vibration};
use crate::truth::{TruthCsvWriter, TruthRecord};

/// The exit statuses, as shown by `ins-driver --help`.
pub const EXIT_STATUS_HELP: &str = "\
Exit status:
  0   end of the input or of the simulation, or terminated by SIGINT/SIGTERM
  1   set-up or runtime error (shared memory, consumers not ready, truth file)
  2   bad command-line arguments
  10  an input file cannot be read          11  missing or bad header
  12  malformed line                        13  NaN or infinity
  14  time not increasing                   15  gap (with --on-error stop)
  16  value beyond the sensor range         20  unusable simulation parameters
Input errors are reported as FILE:LINE: PROBLEM; what was published before stays valid and
every stream is ended with an end-of-stream sample flagged as a stream error.

Examples:
  ins-driver --imu lasergyro.imu --wait-ready calibration,health,alignment,ins
  ins-driver --sim stationary --lat 34.2 --height 380 --attitude 0.3,0.8,90.6 \\
             --grade tactical --duration-s 600 --rate-hz 100 --realtime
  ins-driver --imu run.csv --baro baro.csv --on-error skip --speed 10";

/// Samples between checks of the heartbeat, termination and progress when not pacing.
const CHECK_EVERY: u64 = 256;
/// Samples published between wake-ups of the subscribers when not pacing: far fewer than a
/// subscriber buffer (1024), so a consumer is always woken before its queue fills.
const WAKE_EVERY: u32 = 64;
/// Longest single sleep of the pacing, so termination and heartbeats stay timely.
const SLEEP_SLICE: Duration = Duration::from_millis(100);
/// Progress display period on a terminal.
const PROGRESS_PERIOD: Duration = Duration::from_millis(250);

/// File format of `--imu`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum FormatArg {
    /// Project CSV (`t,dthx,dthy,dthz,dvx,dvy,dvz`).
    Csv,
    /// PSINS SIMU `.imu` text.
    Psins,
    /// KF-GINS IMU text (front-right-down).
    Kfgins,
}

impl From<FormatArg> for Format {
    fn from(f: FormatArg) -> Format {
        match f {
            FormatArg::Csv => Format::Csv,
            FormatArg::Psins => Format::Psins,
            FormatArg::Kfgins => Format::KfGins,
        }
    }
}

/// Simulated motion.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SimKind {
    /// At rest at the site with the given attitude.
    Stationary,
    /// A scripted drive: 120 s at rest, accelerate, a right turn, a vibrating climb, brake
    /// (see [`road_script`]).
    Road,
}

/// Sensor grade of the simulation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum GradeArg {
    /// Navigation grade (0.01 °/h, 50 µg).
    Navigation,
    /// Tactical grade (1 °/h, 300 µg).
    Tactical,
    /// Consumer MEMS (360 °/h, 5 mg).
    Consumer,
    /// No sensor errors: the exact increments.
    Perfect,
}

/// What to do with bad input lines.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum OnError {
    /// Stop at the first bad line (exit status 10–16).
    Stop,
    /// Skip bad lines, count them and flag the next sample as following a gap.
    Skip,
}

/// Command line of `ins-driver`.
#[derive(Debug, Clone, Parser)]
#[command(
    name = "ins-driver",
    about = "The IMU sample source of the INS: replays a recorded file or simulates an IMU, \
             and publishes raw IMU samples, simulation truth and height aiding",
    after_help = EXIT_STATUS_HELP
)]
pub struct DriverCli {
    /// Stage options.
    #[command(flatten)]
    pub stage: StageArgs,

    /// Replay this recorded IMU file instead of simulating.
    #[arg(long, value_name = "PATH", help_heading = "Replay")]
    pub imu: Option<PathBuf>,
    /// Format of --imu [default: from the extension: .csv, .imu (psins), .txt (kfgins)].
    #[arg(long, value_enum, requires = "imu", help_heading = "Replay")]
    pub imu_format: Option<FormatArg>,
    /// Bad input lines: stop (exit 10–16) or skip and count.
    #[arg(long, value_enum, default_value_t = OnError::Stop, help_heading = "Replay")]
    pub on_error: OnError,

    /// Simulated motion (when no --imu is given).
    #[arg(long, alias = "scenario", value_enum, default_value_t = SimKind::Stationary,
          help_heading = "Simulation")]
    pub sim: SimKind,
    /// Latitude of the site [deg].
    #[arg(
        long,
        default_value_t = 45.0,
        allow_negative_numbers = true,
        help_heading = "Simulation"
    )]
    pub lat: f64,
    /// Longitude of the site [deg].
    #[arg(
        long,
        default_value_t = 10.0,
        allow_negative_numbers = true,
        help_heading = "Simulation"
    )]
    pub lon: f64,
    /// Height of the site above the ellipsoid [m].
    #[arg(
        long,
        default_value_t = 100.0,
        allow_negative_numbers = true,
        help_heading = "Simulation"
    )]
    pub height: f64,
    /// Attitude ROLL,PITCH,HEADING [deg] (road: only the heading is used).
    #[arg(long, value_name = "ROLL,PITCH,HEADING", default_value = "0,0,0",
          value_parser = parse_attitude, allow_hyphen_values = true,
          help_heading = "Simulation")]
    pub attitude: Euler,
    /// Length of the simulation [s] [default: 60 at rest, the script's length for road].
    #[arg(long, help_heading = "Simulation")]
    pub duration_s: Option<f64>,
    /// Sample rate of the simulation [Hz], 50–2000.
    #[arg(long, default_value_t = 100.0, help_heading = "Simulation")]
    pub rate_hz: f64,
    /// Sensor grade of the simulation.
    #[arg(long, value_enum, default_value_t = GradeArg::Navigation, help_heading = "Simulation")]
    pub grade: GradeArg,
    /// Seed of the sensor errors and noise.
    #[arg(long, default_value_t = 1, help_heading = "Simulation")]
    pub seed: u64,
    /// Write the simulation truth to this CSV file.
    #[arg(long, value_name = "PATH", help_heading = "Simulation")]
    pub truth_csv: Option<PathBuf>,

    /// Height aiding CSV (`t,h_m`, `#` comments), published interleaved in time.
    #[arg(long, value_name = "PATH", help_heading = "Aiding")]
    pub baro: Option<PathBuf>,
    /// 1σ of the height aiding [m].
    #[arg(long, default_value_t = 1.0, help_heading = "Aiding")]
    pub baro_sigma_m: f64,

    /// Publish in real time (sample time = wall time) [default: as fast as the consumers
    /// take the samples].
    #[arg(long, conflicts_with = "speed", help_heading = "Pacing")]
    pub realtime: bool,
    /// Publish at this multiple of real time (e.g. 10, or 0.5).
    #[arg(long, value_parser = parse_speed, help_heading = "Pacing")]
    pub speed: Option<f64>,
    /// Instances that must report Ready before the first sample (comma-separated).
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "A,B,C",
        help_heading = "Pacing"
    )]
    pub wait_ready: Vec<String>,
    /// Longest wait for --wait-ready [s].
    #[arg(long, default_value_t = 30.0, help_heading = "Pacing")]
    pub ready_timeout_s: f64,
}

fn parse_attitude(text: &str) -> Result<Euler, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!(
            "expected ROLL,PITCH,HEADING in degrees, got `{text}`"
        ));
    }
    let mut v = [0.0; 3];
    for (slot, part) in v.iter_mut().zip(&parts) {
        *slot = part
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("`{part}` is not a finite number of degrees"))?;
    }
    Ok(Euler::from_degrees(v[0], v[1], v[2]))
}

fn parse_speed(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(f) if f.is_finite() && f > 0.0 => Ok(f),
        _ => Err(format!("`{text}` is not a positive speed factor")),
    }
}

impl DriverCli {
    /// The pacing asked for.
    pub fn pace(&self) -> Pace {
        match (self.realtime, self.speed) {
            (true, _) => Pace::RealTime,
            (false, Some(f)) => Pace::Speed(f),
            (false, None) => Pace::AsFastAsPossible,
        }
    }
}

/// Why the driver stopped early.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    /// Bad input (IMU or height file): `file:line: problem`.
    #[error("{0}")]
    Input(#[from] ReplayError),
    /// The simulation cannot run with these parameters.
    #[error("simulation: {0}")]
    Sim(#[from] SimError),
    /// Shared memory, consumers not ready, the truth file, a failed send.
    #[error("{0}")]
    Setup(String),
}

impl DriverError {
    /// Process exit status (see [`EXIT_STATUS_HELP`]).
    pub fn exit_code(&self) -> i32 {
        match self {
            DriverError::Input(e) => e.exit_code(),
            DriverError::Sim(e) => e.exit_code(),
            DriverError::Setup(_) => 1,
        }
    }
}

fn setup(context: &str) -> impl Fn(&dyn std::fmt::Display) -> DriverError + '_ {
    move |e| DriverError::Setup(format!("{context}: {e}"))
}

/// The scripted drive of `--sim road`, starting at the site on `heading` [rad].
pub fn road_script(lat: f64, lon: f64, h: f64, heading: f64) -> Script {
    Script::new(lat, lon, h, 0.0, heading)
        .then(Segment::Hold { duration: 120.0 })
        .then(Segment::Accelerate {
            duration: 10.0,
            accel: 1.5,
        })
        .then(Segment::Hold { duration: 20.0 })
        .then(Segment::Turn {
            duration: 30.0,
            rate: 3f64.to_radians(),
        })
        .then_vibrating(
            Segment::Climb {
                duration: 20.0,
                height_change: 15.0,
            },
            Vibration {
                amplitude: [2e-4, 2e-4, 1e-4],
                freq_hz: 7.0,
            },
        )
        .then(Segment::Accelerate {
            duration: 10.0,
            accel: -1.5,
        })
        .then(Segment::Hold { duration: 10.0 })
}

/// Opens the replay or builds the simulator described by the command line.
pub fn open_source(cli: &DriverCli) -> Result<Source, DriverError> {
    if let Some(path) = &cli.imu {
        let config = ReplayConfig {
            policy: policy(cli.on_error),
            ..ReplayConfig::default()
        };
        return Ok(Source::open_replay(
            path,
            cli.imu_format.map(Format::from),
            config,
        )?);
    }
    let errors = match cli.grade {
        GradeArg::Perfect => ImuErrors::ideal(),
        GradeArg::Navigation => ImuErrors::preset(Grade::Navigation, cli.seed),
        GradeArg::Tactical => ImuErrors::preset(Grade::Tactical, cli.seed),
        GradeArg::Consumer => ImuErrors::preset(Grade::ConsumerMems, cli.seed),
    };
    let (lat, lon) = (cli.lat.to_radians(), cli.lon.to_radians());
    let sim = match cli.sim {
        SimKind::Stationary => {
            let config = SimConfig {
                rate_hz: cli.rate_hz,
                duration_s: cli.duration_s.unwrap_or(60.0),
                errors,
                seed: cli.seed,
            };
            Simulator::stationary((lat, lon, cli.height), cli.attitude, config)?
        }
        SimKind::Road => {
            let script = road_script(lat, lon, cli.height, cli.attitude.heading);
            let config = SimConfig {
                rate_hz: cli.rate_hz,
                duration_s: cli.duration_s.unwrap_or(script.duration()),
                errors,
                seed: cli.seed,
            };
            Simulator::scripted(script, config)?
        }
    };
    Ok(Source::from(sim))
}

fn policy(on_error: OnError) -> ErrorPolicy {
    match on_error {
        OnError::Stop => ErrorPolicy::Stop,
        OnError::Skip => ErrorPolicy::SkipAndCount,
    }
}

/// The wire status flags of a record's [`status`] bits.
pub fn wire_status(record_status: u64) -> u32 {
    let mut flags = 0;
    if record_status & status::SATURATED != 0 {
        flags |= IMU_SATURATED;
    }
    if record_status & status::INVALID != 0 {
        flags |= IMU_INVALID;
    }
    if record_status & status::GAP_BEFORE != 0 {
        flags |= IMU_GAP_BEFORE;
    }
    flags
}

/// The wire sample of a record; `origin_mono_ns` is the publish time.
pub fn raw_imu(record: &ImuRecord, origin_mono_ns: u64) -> RawImu {
    RawImu {
        header: Header {
            imu_seq: record.seq,
            sensor_time_ns: record.t_ns,
            origin_mono_ns,
            ..Header::default()
        },
        dtheta: record.dtheta,
        dv: record.dv,
        dt: record.dt,
        status: wire_status(record.status),
        reserved: 0,
    }
}

/// The wire truth of a simulated sample, with the header of its IMU sample.
pub fn truth_sample(truth: &TruthRecord, header: Header) -> TruthSample {
    let euler = Euler::new(truth.roll, truth.pitch, truth.heading);
    let q = euler.to_quat();
    TruthSample {
        header,
        lat: truth.latitude,
        lon: truth.longitude,
        height: truth.height,
        vel_enu: truth.velocity,
        q_bn: [q.w, q.i, q.j, q.k],
        euler: [truth.roll, truth.pitch, truth.heading],
    }
}

/// What a finished run did (for the final report line).
#[derive(Debug, Clone, Default)]
pub struct Summary {
    /// IMU samples published.
    pub imu: u64,
    /// Truth samples published.
    pub truth: u64,
    /// Height aiding samples published.
    pub aiding: u64,
    /// Deliveries dropped (a lossless consumer gave up on, or drop-and-count).
    pub dropped: u64,
    /// Stopped by SIGINT/SIGTERM.
    pub terminated: bool,
    /// Seconds from the first sample to the end.
    pub elapsed_s: f64,
    /// The replay report (problems by kind), for a replay.
    pub replay: Option<ReplayReport>,
    /// The height file's report, with `--baro`.
    pub baro: Option<ReplayReport>,
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.replay {
            Some(r) => write!(f, "{r}")?,
            None => write!(f, "{} samples published, no problems", self.imu)?,
        }
        write!(
            f,
            "; {:.3} s, {:.0} samples/s",
            self.elapsed_s,
            self.imu as f64 / self.elapsed_s.max(1e-9)
        )?;
        if self.truth > 0 {
            write!(f, "; {} truth samples", self.truth)?;
        }
        if let Some(b) = &self.baro {
            write!(f, "; height aiding: {b}")?;
        }
        if self.dropped > 0 {
            write!(f, "; {} deliveries dropped", self.dropped)?;
        }
        if self.terminated {
            write!(f, "; terminated")?;
        }
        Ok(())
    }
}

/// Runs the driver and returns its exit status, printing the final report (and any error)
/// on stderr. This is the whole of `main`.
pub fn main(cli: DriverCli) -> i32 {
    let (summary, result) = run(&cli);
    if let Some(s) = &summary {
        eprintln!("ins-driver: {s}");
    }
    match result {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("ins-driver: error: {e}");
            e.exit_code()
        }
    }
}

/// Runs the driver: returns what was published (once the stage is up) and the outcome.
pub fn run(cli: &DriverCli) -> (Option<Summary>, Result<(), DriverError>) {
    if let Err(e) = Pacer::new(cli.pace()) {
        return (None, Err(DriverError::Setup(e.to_string())));
    }
    // Open the inputs first: an input error is reported even if the shared memory is broken,
    // but the streams are still ended below so that consumers finish.
    let source = open_source(cli);
    let baro = cli.baro.as_ref().map(BaroReader::open).transpose();
    let truth_csv = match cli
        .truth_csv
        .as_ref()
        .map(TruthCsvWriter::create)
        .transpose()
    {
        Ok(w) => w,
        Err(e) => {
            let path = cli.truth_csv.as_ref().map(|p| p.display().to_string());
            return (
                None,
                Err(DriverError::Setup(format!(
                    "cannot create the truth file {}: {e}",
                    path.unwrap_or_default()
                ))),
            );
        }
    };
    let stage = match Stage::new(cli.stage.init(StageId::Driver)) {
        Ok(s) => s,
        Err(e) => {
            let err = source.err().or(baro.err().map(DriverError::from));
            return (None, Err(err.unwrap_or(DriverError::Setup(e.to_string()))));
        }
    };
    let mut outputs = match Outputs::new(&stage) {
        Ok(o) => o,
        Err(e) => return (None, Err(e)),
    };
    stage.set_state(StageState::Ready);

    let names: Vec<&str> = cli.wait_ready.iter().map(String::as_str).collect();
    let timeout = Duration::from_secs_f64(cli.ready_timeout_s.max(0.0));
    let input_error = match (source, baro) {
        (Err(e), _) => Some(e),
        (_, Err(e)) => Some(e.into()),
        (Ok(source), Ok(baro)) => {
            let ready = stage.wait_for_ready(&names, timeout);
            let mut driver = Driver {
                stage: &stage,
                outputs: &mut outputs,
                source,
                baro,
                baro_report: ReplayReport::default(),
                pending_baro: None,
                baro_sigma: cli.baro_sigma_m,
                truth_csv,
                pacer: Pacer::new(cli.pace()).expect("validated above"),
                paced: cli.pace() != Pace::AsFastAsPossible,
                skip: cli.on_error == OnError::Skip,
                next_seq: 0,
                last_t_ns: 0,
                logged_baro_skip: false,
            };
            return driver.finish(ready);
        }
    };
    // An input could not be opened: let the consumers come (so they see the end), then end
    // every stream as failed.
    let _ = stage.wait_for_ready(&names, timeout);
    let e = input_error.expect("an input error");
    if let Err(end) = outputs.end_all(0, 0, true) {
        tracing::error!("ending the streams: {end}");
    }
    stage.set_state(StageState::Failed);
    let summary = Summary {
        dropped: stage.dropped(),
        ..Summary::default()
    };
    (Some(summary), Err(e))
}

struct Outputs {
    imu: Output<RawImuTopic>,
    truth: Output<TruthTopic>,
    aiding: Output<HeightAidingTopic>,
    truth_open: bool,
    aiding_open: bool,
    imu_open: bool,
    aiding_count: u64,
    truth_count: u64,
}

impl Outputs {
    fn new(stage: &Stage) -> Result<Self, DriverError> {
        Ok(Outputs {
            imu: stage
                .publisher::<RawImuTopic>()
                .map_err(|e| setup("publisher")(&e))?,
            truth: stage
                .publisher::<TruthTopic>()
                .map_err(|e| setup("publisher")(&e))?,
            aiding: stage
                .publisher::<HeightAidingTopic>()
                .map_err(|e| setup("publisher")(&e))?,
            truth_open: true,
            aiding_open: true,
            imu_open: true,
            aiding_count: 0,
            truth_count: 0,
        })
    }

    fn eos_header(next_seq: u64, t_ns: i64, error: bool) -> Header {
        Header {
            imu_seq: next_seq,
            sensor_time_ns: t_ns,
            origin_mono_ns: mono_ns(),
            flags: HEADER_END_OF_STREAM | if error { HEADER_STREAM_ERROR } else { 0 },
            ..Header::default()
        }
    }

    fn end_truth(&mut self, next_seq: u64, t_ns: i64, error: bool) -> Result<(), DriverError> {
        if std::mem::take(&mut self.truth_open) {
            let sample = TruthSample {
                header: Self::eos_header(next_seq, t_ns, error),
                ..TruthSample::default()
            };
            self.truth.publish(sample).map_err(|e| setup("truth")(&e))?;
        }
        Ok(())
    }

    fn end_aiding(&mut self, next_seq: u64, t_ns: i64, error: bool) -> Result<(), DriverError> {
        if std::mem::take(&mut self.aiding_open) {
            let sample = HeightAiding {
                header: Self::eos_header(next_seq, t_ns, error),
                ..HeightAiding::default()
            };
            self.aiding
                .publish(sample)
                .map_err(|e| setup("height aiding")(&e))?;
        }
        Ok(())
    }

    /// Ends every stream still open; the IMU stream last.
    fn end_all(&mut self, next_seq: u64, t_ns: i64, error: bool) -> Result<(), DriverError> {
        let a = self.end_aiding(next_seq, t_ns, error);
        let b = self.end_truth(next_seq, t_ns, error);
        if std::mem::take(&mut self.imu_open) {
            let sample = RawImu {
                header: Self::eos_header(next_seq, t_ns, error),
                ..RawImu::default()
            };
            self.imu.publish(sample).map_err(|e| setup("raw IMU")(&e))?;
        }
        a.and(b)
    }
}

enum End {
    Done,
    Terminated,
}

struct Driver<'a> {
    stage: &'a Stage,
    outputs: &'a mut Outputs,
    source: Source,
    baro: Option<BaroReader<BufReader<std::fs::File>>>,
    baro_report: ReplayReport,
    pending_baro: Option<BaroSample>,
    baro_sigma: f64,
    truth_csv: Option<TruthCsvWriter<std::io::BufWriter<std::fs::File>>>,
    pacer: Pacer,
    paced: bool,
    skip: bool,
    next_seq: u64,
    last_t_ns: i64,
    logged_baro_skip: bool,
}

impl Driver<'_> {
    /// Streams (once the consumers are ready), ends the streams, and reports.
    fn finish(
        &mut self,
        ready: Result<(), ReceiveError>,
    ) -> (Option<Summary>, Result<(), DriverError>) {
        let start = Instant::now();
        let result = match ready {
            Ok(()) => self.stream(),
            Err(ReceiveError::Interrupted) => Ok(End::Terminated),
            Err(e) => Err(DriverError::Setup(format!("waiting for consumers: {e}"))),
        };
        let elapsed_s = start.elapsed().as_secs_f64();
        let failed = result.is_err();
        let ended = self.outputs.end_all(self.next_seq, self.last_t_ns, failed);
        if let Some(w) = self.truth_csv.take()
            && let Err(e) = w.finish()
            && !failed
        {
            tracing::error!("writing the truth file: {e}");
        }
        let terminated = matches!(result, Ok(End::Terminated));
        self.stage.set_state(match (&result, terminated) {
            (Err(_), _) => StageState::Failed,
            (Ok(_), true) => StageState::Stopping,
            (Ok(_), false) => StageState::Finished,
        });
        let summary = Summary {
            imu: self.next_seq,
            truth: self.outputs.truth_count,
            aiding: self.outputs.aiding_count,
            dropped: self.stage.dropped(),
            terminated,
            elapsed_s,
            replay: self.source.report().cloned(),
            baro: self.baro.as_ref().map(|_| {
                let mut r = self.baro_report.clone();
                r.published = self.outputs.aiding_count;
                r
            }),
        };
        let result = result.map(|_| ()).and(ended);
        (Some(summary), result)
    }

    /// The next height measurement, skipping (and counting) bad lines under the skip policy.
    fn pull_baro(&mut self) -> Result<Option<BaroSample>, DriverError> {
        let Some(reader) = self.baro.as_mut() else {
            return Ok(None);
        };
        loop {
            match reader.next_sample() {
                None => return Ok(None),
                Some(Ok(s)) => return Ok(Some(s)),
                Some(Err(e)) if self.skip && e.kind().skippable() => {
                    if !std::mem::replace(&mut self.logged_baro_skip, true) {
                        tracing::warn!("skipping bad height aiding lines; first: {e}");
                    }
                    self.baro_report.record(&e);
                }
                Some(Err(e)) => return Err(e.into()),
            }
        }
    }

    /// Publishes the pending height measurements earlier than `t_ns` (all with `None`), and
    /// ends the aiding stream when the file is exhausted.
    fn publish_baro_before(&mut self, t_ns: Option<i64>) -> Result<(), DriverError> {
        while let Some(b) = self.pending_baro {
            if t_ns.is_some_and(|t| b.t_ns >= t) {
                return Ok(());
            }
            let sample = HeightAiding {
                header: Header {
                    imu_seq: self.next_seq,
                    sensor_time_ns: b.t_ns,
                    origin_mono_ns: mono_ns(),
                    ..Header::default()
                },
                height: b.height_m,
                sigma: self.baro_sigma,
            };
            self.outputs
                .aiding
                .publish(sample)
                .map_err(|e| setup("height aiding")(&e))?;
            self.outputs.aiding_count += 1;
            self.pending_baro = self.pull_baro()?;
            if self.pending_baro.is_none() {
                self.outputs.end_aiding(self.next_seq, b.t_ns, false)?;
            }
        }
        Ok(())
    }

    fn stream(&mut self) -> Result<End, DriverError> {
        let paced = self.paced;
        // Streams with nothing to carry end now, so no consumer waits on them.
        if matches!(self.source, Source::Replay(_)) {
            self.outputs.end_truth(0, 0, false)?;
        }
        self.pending_baro = self.pull_baro()?;
        if self.pending_baro.is_none() {
            self.outputs.end_aiding(0, 0, false)?;
        }
        self.stage.set_state(StageState::Running);
        let mut progress = Progress::new();
        let wake_every = if paced { 1 } else { WAKE_EVERY };
        let mut unwoken = 0u32;
        let mut truth_unwoken = false;
        let mut k: u64 = 0;
        loop {
            if paced || k.is_multiple_of(CHECK_EVERY) {
                self.stage.heartbeat_if_due();
                if self.stage.termination_requested() {
                    return Ok(End::Terminated);
                }
                progress.update(self.source.progress(), k);
            }
            k += 1;
            let Some(item) = self.source.next_sample() else {
                break;
            };
            let (record, truth) = item?;
            self.publish_baro_before(Some(record.t_ns))?;
            if paced {
                let mut wait = self.pacer.wait(record.t_ns, Instant::now());
                while !wait.is_zero() {
                    if unwoken > 0 {
                        self.wake(&mut unwoken, &mut truth_unwoken)?;
                    }
                    std::thread::sleep(wait.min(SLEEP_SLICE));
                    self.stage.heartbeat_if_due();
                    if self.stage.termination_requested() {
                        return Ok(End::Terminated);
                    }
                    wait = self.pacer.wait(record.t_ns, Instant::now());
                }
            }
            let raw = raw_imu(&record, mono_ns());
            self.outputs
                .imu
                .publish_without_wake(raw)
                .map_err(|e| setup("raw IMU")(&e))?;
            if let Some(t) = truth {
                if self.outputs.truth_open {
                    self.outputs
                        .truth
                        .publish_without_wake(truth_sample(&t, raw.header))
                        .map_err(|e| setup("truth")(&e))?;
                    self.outputs.truth_count += 1;
                    truth_unwoken = true;
                }
                if let Some(w) = self.truth_csv.as_mut() {
                    w.write(&t)
                        .map_err(|e| setup("writing the truth file")(&e))?;
                }
            }
            self.next_seq = record.seq + 1;
            self.last_t_ns = record.t_ns;
            unwoken += 1;
            if unwoken >= wake_every {
                self.wake(&mut unwoken, &mut truth_unwoken)?;
            }
        }
        self.wake(&mut unwoken, &mut truth_unwoken)?;
        self.publish_baro_before(None)?;
        progress.done(k.saturating_sub(1));
        Ok(End::Done)
    }

    fn wake(&self, unwoken: &mut u32, truth_unwoken: &mut bool) -> Result<(), DriverError> {
        self.outputs.imu.wake().map_err(|e| setup("raw IMU")(&e))?;
        if std::mem::take(truth_unwoken) {
            self.outputs.truth.wake().map_err(|e| setup("truth")(&e))?;
        }
        *unwoken = 0;
        Ok(())
    }
}

/// Progress on stderr, only when it is a terminal, at most every [`PROGRESS_PERIOD`].
struct Progress {
    enabled: bool,
    last: Instant,
    last_count: u64,
    shown: bool,
}

impl Progress {
    fn new() -> Self {
        Progress {
            enabled: std::io::stderr().is_terminal(),
            last: Instant::now(),
            last_count: 0,
            shown: false,
        }
    }

    fn update(&mut self, fraction: Option<f64>, count: u64) {
        if !self.enabled || self.last.elapsed() < PROGRESS_PERIOD {
            return;
        }
        let dt = self.last.elapsed().as_secs_f64();
        let rate = (count - self.last_count) as f64 / dt;
        let pct = fraction.map_or(String::new(), |f| format!("{:5.1} % ", f * 100.0));
        let mut err = std::io::stderr().lock();
        let _ = write!(err, "\r{pct}{count} samples, {rate:.0} samples/s   ");
        let _ = err.flush();
        self.last = Instant::now();
        self.last_count = count;
        self.shown = true;
    }

    fn done(&mut self, _count: u64) {
        if self.shown {
            eprintln!();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_bits_map_to_wire_flags() {
        assert_eq!(wire_status(0), 0);
        assert_eq!(wire_status(status::SATURATED), IMU_SATURATED);
        assert_eq!(wire_status(status::INVALID), IMU_INVALID);
        assert_eq!(wire_status(status::GAP_BEFORE), IMU_GAP_BEFORE);
        assert_eq!(
            wire_status(status::SATURATED | status::GAP_BEFORE),
            IMU_SATURATED | IMU_GAP_BEFORE
        );
    }

    #[test]
    fn raw_sample_carries_sequence_time_and_increments() {
        let r = ImuRecord {
            seq: 7,
            t_ns: 1_230_000_000,
            dt: 0.01,
            dtheta: [1e-6, 2e-6, 3e-6],
            dv: [0.01, 0.02, 0.098],
            status: status::GAP_BEFORE,
        };
        let raw = raw_imu(&r, 42);
        assert_eq!(raw.header.imu_seq, 7);
        assert_eq!(raw.header.sensor_time_ns, 1_230_000_000);
        assert_eq!(raw.header.origin_mono_ns, 42);
        assert_eq!((raw.dtheta, raw.dv, raw.dt), (r.dtheta, r.dv, r.dt));
        assert_eq!(raw.status, IMU_GAP_BEFORE);
    }

    #[test]
    fn truth_quaternion_rotates_body_forward_to_the_heading() {
        // Level, heading 90° (east): the body forward axis y points east.
        let t = TruthRecord {
            heading: 90f64.to_radians(),
            ..TruthRecord::default()
        };
        let s = truth_sample(&t, Header::default());
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            s.q_bn[0], s.q_bn[1], s.q_bn[2], s.q_bn[3],
        ));
        let fwd = q * nalgebra::Vector3::new(0.0, 1.0, 0.0);
        assert!(
            (fwd - nalgebra::Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12,
            "{fwd}"
        );
    }

    #[test]
    fn cli_parses_and_validates() {
        let cli = DriverCli::try_parse_from([
            "ins-driver",
            "--attitude",
            "2,-1,30",
            "--wait-ready",
            "a,b",
            "--speed",
            "2.5",
        ])
        .unwrap();
        assert!((cli.attitude.pitch - (-1f64).to_radians()).abs() < 1e-15);
        assert_eq!(cli.wait_ready, ["a", "b"]);
        assert_eq!(cli.pace(), Pace::Speed(2.5));
        assert!(DriverCli::try_parse_from(["ins-driver", "--speed", "0"]).is_err());
        assert!(DriverCli::try_parse_from(["ins-driver", "--attitude", "1,2"]).is_err());
        assert!(DriverCli::try_parse_from(["ins-driver", "--realtime", "--speed", "2"]).is_err());
        let neg = DriverCli::try_parse_from(["ins-driver", "--attitude", "-1.5,-2,37"]).unwrap();
        assert!((neg.attitude.roll - (-1.5f64).to_radians()).abs() < 1e-15);
        let south = DriverCli::try_parse_from(["ins-driver", "--lat", "-33.9"]).unwrap();
        assert_eq!(south.lat, -33.9);
        let road = DriverCli::try_parse_from(["ins-driver", "--scenario", "road"]).unwrap();
        assert_eq!(road.sim, SimKind::Road);
    }

    #[test]
    fn road_script_is_valid() {
        let s = road_script(0.8, 0.2, 100.0, 0.5);
        assert!(s.validate().is_ok());
        assert_eq!(s.duration(), 220.0);
    }
}
