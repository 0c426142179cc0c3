//! The command line of `ins-driver`: [`DriverCli`], its value enums, the argument parsers
//! and the exit-status help text.

use std::path::PathBuf;

use clap::{Parser, ValueEnum};
use ins_navmath::rotation::Euler;
use ins_runtime::StageArgs;

#[cfg(doc)]
use super::open::road_script;
use crate::pacer::Pace;
use crate::replay::Format;
use ins_imu::xsens::Mount;

/// The exit statuses, as shown by `ins-driver --help`.
pub const EXIT_STATUS_HELP: &str = "\
Exit status:
  0   end of the input or of the simulation, or terminated by SIGINT/SIGTERM
  1   set-up or runtime error (shared memory, consumers not ready, truth file)
  2   bad command-line arguments
  10  an input file cannot be read          11  missing or bad header
  12  malformed line                        13  NaN or infinity
  14  time not increasing                   15  gap (with --on-error stop)
  16  value beyond the sensor range         17  live sensor output not usable
  20  unusable simulation parameters
Input errors are reported as FILE:LINE: PROBLEM; what was published before stays valid and
every stream is ended with an end-of-stream sample flagged as a stream error.

Examples:
  ins-driver --imu lasergyro.imu --wait-ready calibration,health,alignment,ins
  ins-driver --sim stationary --lat 34.2 --height 380 --attitude 0.3,0.8,90.6 \\
             --grade tactical --duration-s 600 --rate-hz 100 --realtime
  ins-driver --imu run.csv --baro baro.csv --on-error skip --speed 10
  ins-driver --serial /dev/ttyUSB0 --baud 921600 --protocol xsens --rate-hz 400 --mount FRD
  ins-driver --udp 0.0.0.0:16000 --protocol xsens --stop-after-s 600 --input-report in.json
A live driver (--serial, --udp) publishes drop-and-count and ends on SIGINT/SIGTERM or after
--stop-after-s of sensor time; a configuration problem of the sensor (no DeltaQ/DeltaV, fixed
point, no time) stops it with status 17 and a message naming the output. A device that goes
away (a hang-up, the end of the file, EIO, a socket error) is not an input error: the driver
logs it, reopens the same path 50 ms later, then at doubling intervals up to 2 s, and goes
on when it is back; the samples missed meanwhile are counted as lost (--input-report).";

/// File format of `--imu`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum FormatArg {
    /// Project CSV (`t,dthx,dthy,dthz,dvx,dvy,dvz`).
    Csv,
    /// PSINS SIMU `.imu` text.
    Psins,
    /// KF-GINS IMU text (front-right-down).
    Kfgins,
    /// Another logger's CSV, its columns, units, time base and mounting given by
    /// `--imu-columns` (JSON of `ins_imu::CsvDescription`; the launch file's
    /// `[source.columns]`).
    Described,
}

impl FormatArg {
    /// The reader's format; `None` for a described CSV (opened with its description).
    pub fn format(self) -> Option<Format> {
        match self {
            FormatArg::Csv => Some(Format::Csv),
            FormatArg::Psins => Some(Format::Psins),
            FormatArg::Kfgins => Some(Format::KfGins),
            FormatArg::Described => None,
        }
    }
}

fn parse_description(text: &str) -> Result<ins_imu::CsvDescription, String> {
    serde_json::from_str(text).map_err(|e| format!("not a column description: {e}"))
}

/// Format of `--gnss`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum GnssFormatArg {
    /// RTKLIB `.pos` solution text.
    RtklibPos,
    /// NMEA 0183 sentences.
    Nmea,
}

impl From<GnssFormatArg> for ins_gnss::GnssFormat {
    fn from(f: GnssFormatArg) -> ins_gnss::GnssFormat {
        match f {
            GnssFormatArg::RtklibPos => ins_gnss::GnssFormat::RtklibPos,
            GnssFormatArg::Nmea => ins_gnss::GnssFormat::Nmea,
        }
    }
}

/// The outages of `--gnss-outages`.
#[derive(Clone, Debug, PartialEq)]
pub struct Outages(pub Vec<super::gnss::Outage>);

fn parse_gnss_sim(text: &str) -> Result<super::gnss_sim::GnssSimConfig, String> {
    serde_json::from_str(text).map_err(|e| format!("not a simulated receiver: {e}"))
}

fn parse_outage_list(text: &str) -> Result<Outages, String> {
    super::gnss::parse_outages(text).map(Outages)
}

/// Protocol of a live sensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Protocol {
    /// Xsens MTi, MTData2 messages (DeltaQ, DeltaV; PacketCounter, SampleTimeFine,
    /// StatusWord when present).
    Xsens,
}

fn parse_mount(text: &str) -> Result<Mount, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() == 3 {
        let mut v = [0.0; 3];
        for (slot, p) in v.iter_mut().zip(&parts) {
            *slot = p
                .parse()
                .map_err(|_| format!("`{p}` is not a number of degrees (ROLL,PITCH,YAW)"))?;
        }
        return Mount::from_rpy_deg(v).map_err(|e| e.to_string());
    }
    Mount::from_axes(text).map_err(|e| e.to_string())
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
    after_help = EXIT_STATUS_HELP,
    group(clap::ArgGroup::new("gnss_source").args(["gnss", "gnss_sim"]))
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
    /// The columns of a described CSV (`--imu-format described`), as JSON: `{"gps_week":
    /// "gps_week", "gps_tow": "gps_tow_s", "gyro": [..3], "accel": [..3], "kind": "rates",
    /// "units": {"gyro": "deg/s", "accel": "g"}, "time_offset_s": -0.125, "mounting": [[..]]}`.
    #[arg(long, value_name = "JSON", value_parser = parse_description, help_heading = "Replay")]
    pub imu_columns: Option<ins_imu::CsvDescription>,
    /// Replay the raw IMU samples and height aiding of this MCAP recording (`ins run
    /// --record`) exactly as they were published.
    #[arg(long, value_name = "FILE.mcap", conflicts_with_all = ["imu", "baro"],
          help_heading = "Replay")]
    pub recording: Option<PathBuf>,
    /// On bad input (exit status 10–29) write what is wrong, where, and how much of the input
    /// was not read to this file (JSON), for the supervisor.
    #[arg(long, value_name = "PATH")]
    pub error_report: Option<PathBuf>,
    /// Bad input lines: stop (exit 10–16) or skip and count.
    #[arg(long, value_enum, default_value_t = OnError::Stop, help_heading = "Replay")]
    pub on_error: OnError,

    /// Read a live sensor on this serial port (or pseudo-terminal).
    #[arg(long, value_name = "PATH", conflicts_with_all = ["imu", "udp"], help_heading = "Live")]
    pub serial: Option<PathBuf>,
    /// Read a live sensor from UDP datagrams sent to this address (one frame per datagram,
    /// or a byte stream).
    #[arg(
        long,
        value_name = "ADDR:PORT",
        conflicts_with = "imu",
        help_heading = "Live"
    )]
    pub udp: Option<std::net::SocketAddr>,
    /// Protocol of the live sensor.
    #[arg(long, value_enum, default_value_t = Protocol::Xsens, help_heading = "Live")]
    pub protocol: Protocol,
    /// Baud rate of --serial.
    #[arg(long, default_value_t = 115_200, help_heading = "Live")]
    pub baud: u32,
    /// Mounting of the sensor: the directions of its x, y, z axes (`FLU`: forward, left, up,
    /// the default; `FRD`, `RFU`, …) or ROLL,PITCH,YAW [deg] turning the default.
    #[arg(long, default_value = "FLU", value_parser = parse_mount, allow_hyphen_values = true,
          help_heading = "Live")]
    pub mount: Mount,
    /// End a live run after this much sensor time [s] from its first sample.
    #[arg(long, value_name = "S", help_heading = "Live")]
    pub stop_after_s: Option<f64>,
    /// Write the live decoder's counters and the outages (lost device, pauses; JSON) to this
    /// file, at every checkpoint, every second without samples and at the end.
    #[arg(long, value_name = "PATH", help_heading = "Live")]
    pub input_report: Option<PathBuf>,
    /// A live sensor that sends no sample for longer than this [ms] (its device there) has
    /// paused: the driver says so and waits; the samples it missed are counted when it comes
    /// back.
    #[arg(long, value_name = "MS", default_value_t = 1000, help_heading = "Live")]
    pub paused_after_ms: u64,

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
    /// Sample rate of the simulation [Hz], 50–2000; of a live sensor, its configured output
    /// rate (the first sample's interval; without a PacketCounter, gaps are found against it).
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
    /// GNSS fixes to publish interleaved in time (`ins/v1/aiding/gnss`): an RTKLIB `.pos`
    /// solution file or NMEA 0183 sentences (GGA, RMC, VTG, GST).
    #[arg(long, value_name = "PATH", help_heading = "Aiding")]
    pub gnss: Option<PathBuf>,
    /// Simulated GNSS fixes of the simulator's truth instead of a file: a JSON object with
    /// any of `rate_hz` (1), `sigma_h_m` (1), `sigma_v_m` (1), `sigma_vel_mps` (0.05; 0: no
    /// velocity), `lever_arm_m` ([0,0,0], body right-forward-up), `outlier_probability` (0),
    /// `outlier_m` (30), `seed` (1). Example: `--gnss-sim '{"rate_hz": 10}'`.
    #[arg(long, value_name = "JSON", value_parser = parse_gnss_sim, conflicts_with_all = ["imu", "recording"],
          help_heading = "Aiding")]
    pub gnss_sim: Option<super::gnss_sim::GnssSimConfig>,
    /// Format of --gnss [default: from the content, then the extension].
    #[arg(long, value_enum, requires = "gnss", help_heading = "Aiding")]
    pub gnss_format: Option<GnssFormatArg>,
    /// Withhold the fixes of these outages: START:LEN[,START:LEN…], seconds from the first
    /// fix (for outage tests).
    #[arg(long, value_name = "START:LEN,…", value_parser = parse_outage_list,
          requires = "gnss_source", help_heading = "Aiding")]
    pub gnss_outages: Option<Outages>,
    /// Added to the fixes' times to put them on the IMU's time scale [s] (0 when both are GPS
    /// time, as a described CSV with GPS week and time of week is).
    #[arg(
        long,
        default_value_t = 0.0,
        allow_negative_numbers = true,
        requires = "gnss",
        help_heading = "Aiding"
    )]
    pub gnss_time_offset_s: f64,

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
    /// Checkpoint cadence [s of sample time]: the first sample of every interval (counted
    /// from the first sample) is flagged as a cut, after which every stage publishes its
    /// checkpoint (README "Recovery"); the alignment's protocol checkpoints use the same rule.
    #[arg(long, default_value_t = 1.0, value_parser = parse_checkpoint, help_heading = "Pacing")]
    pub checkpoint_s: f64,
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

fn parse_checkpoint(text: &str) -> Result<f64, String> {
    let v: f64 = text.parse().map_err(|e| format!("{e}"))?;
    if v.is_finite() && (1e-3..=3600.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "{text} is not a checkpoint interval between 0.001 and 3600 s"
        ))
    }
}

fn parse_speed(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(f) if f.is_finite() && f > 0.0 => Ok(f),
        _ => Err(format!("`{text}` is not a positive speed factor")),
    }
}

impl DriverCli {
    /// Whether the source is a live sensor (`--serial` or `--udp`).
    pub fn is_live(&self) -> bool {
        self.serial.is_some() || self.udp.is_some()
    }

    /// The pacing asked for.
    pub fn pace(&self) -> Pace {
        match (self.realtime, self.speed) {
            (true, _) => Pace::RealTime,
            (false, Some(f)) => Pace::Speed(f),
            (false, None) => Pace::AsFastAsPossible,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn live_options_parse_and_conflict_with_a_replay() {
        let cli = DriverCli::try_parse_from([
            "ins-driver",
            "--udp",
            "127.0.0.1:16000",
            "--mount",
            "FRD",
            "--stop-after-s",
            "5",
        ])
        .unwrap();
        assert!(cli.is_live());
        assert_eq!(cli.mount, Mount::from_axes("FRD").unwrap());
        assert_eq!(cli.protocol, Protocol::Xsens);
        let turned = DriverCli::try_parse_from([
            "ins-driver",
            "--serial",
            "/dev/ttyUSB0",
            "--mount",
            "0,0,-90",
        ])
        .unwrap();
        assert_eq!(
            turned.mount,
            Mount::from_rpy_deg([0.0, 0.0, -90.0]).unwrap()
        );
        assert_eq!(turned.baud, 115_200);
        for bad in [
            &["ins-driver", "--udp", "nowhere"][..],
            &["ins-driver", "--serial", "/dev/x", "--mount", "FRU"],
            &["ins-driver", "--serial", "/dev/x", "--imu", "a.csv"],
            &["ins-driver", "--serial", "/dev/x", "--udp", "127.0.0.1:1"],
            &["ins-driver", "--udp", "127.0.0.1:1", "--protocol", "nmea"],
        ] {
            assert!(DriverCli::try_parse_from(bad).is_err(), "{bad:?}");
        }
        assert!(!DriverCli::try_parse_from(["ins-driver"]).unwrap().is_live());
    }
}
