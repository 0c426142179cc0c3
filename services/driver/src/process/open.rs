//! Opening the input described by the command line: the replay of `--imu` or the simulator
//! (with the scripted drive of `--sim road`), and the bad-line policy.

use super::DriverError;
use super::cli::{DriverCli, FormatArg, GradeArg, OnError, SimKind};
use crate::error::ErrorPolicy;
use crate::replay::ReplayConfig;
use crate::sensor::{Grade, ImuErrors};
use crate::sim::{SimConfig, Simulator};
use crate::source::Source;
use crate::trajectory::{Script, Segment, Vibration};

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
    if let Some(path) = &cli.recording {
        let recorded = crate::recorded::RecordedImu::open(path)?;
        return Ok(Source::Recorded(Box::new(recorded)));
    }
    if let Some(path) = &cli.imu {
        let config = ReplayConfig {
            policy: policy(cli.on_error),
            ..ReplayConfig::default()
        };
        if cli.imu_format == Some(FormatArg::Described) {
            let Some(desc) = &cli.imu_columns else {
                return Err(DriverError::Setup(
                    "--imu-format described needs --imu-columns (the column description)".into(),
                ));
            };
            let replay = ins_imu::Replay::open_described(path, desc, config)?;
            return Ok(Source::Replay(Box::new(replay)));
        }
        return Ok(Source::open_replay(
            path,
            cli.imu_format.and_then(FormatArg::format),
            config,
        )?);
    }
    Ok(Source::from(simulator(cli)?))
}

/// The simulator of the command line (also the truth of `--gnss-sim`).
pub fn simulator(cli: &DriverCli) -> Result<Simulator, DriverError> {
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
    Ok(sim)
}

fn policy(on_error: OnError) -> ErrorPolicy {
    match on_error {
        OnError::Stop => ErrorPolicy::Stop,
        OnError::Skip => ErrorPolicy::SkipAndCount,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn road_script_is_valid() {
        let s = road_script(0.8, 0.2, 100.0, 0.5);
        assert!(s.validate().is_ok());
        assert_eq!(s.duration(), 220.0);
    }
}
