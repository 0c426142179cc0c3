//! A live sensor as the source of a run (`[source] kind = "serial"|"udp"`, `ins run --serial`
//! / `--udp`): the launch-file keys and their checks, the driver's options, and the driver's
//! input report that goes into `summary.json` as `input`.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use ins_driver::xsens::Mount;
use ins_runtime::config::ConfigError;

use crate::launch::{RawSource, SourcePlan};

/// The protocols a live sensor may speak.
pub const PROTOCOLS: [&str; 1] = ["xsens"];

/// Where the bytes come from.
#[derive(Debug, Clone, PartialEq)]
pub enum LivePort {
    /// A serial device at `baud`.
    Serial {
        /// The device (e.g. `/dev/ttyUSB0`).
        path: PathBuf,
        /// Baud rate.
        baud: u32,
    },
    /// UDP datagrams sent to this address.
    Udp {
        /// Address to listen on.
        addr: SocketAddr,
    },
}

/// A checked live source.
#[derive(Debug, Clone, PartialEq)]
pub struct LivePlan {
    /// The port.
    pub port: LivePort,
    /// The protocol (`xsens`).
    pub protocol: String,
    /// The sensor's configured output rate [Hz].
    pub rate_hz: f64,
    /// The mounting as the driver takes it (`FLU`, or `ROLL,PITCH,YAW`).
    pub mount: String,
    /// End after this much sensor time [s].
    pub stop_after_s: Option<f64>,
}

fn invalid(origin: &str, key: &str, reason: impl Into<String>) -> ConfigError {
    ConfigError::invalid(origin, key, reason)
}

/// `source.mount`: an axis string or `[roll, pitch, yaw]` in degrees, as the driver's
/// `--mount` argument.
fn mount_arg(value: Option<&toml::Value>, origin: &str) -> Result<String, ConfigError> {
    let key = "source.mount";
    match value {
        None => Ok("FLU".into()),
        Some(toml::Value::String(s)) => Mount::from_axes(s)
            .map(|_| s.trim().to_ascii_uppercase())
            .map_err(|e| invalid(origin, key, e.to_string())),
        Some(toml::Value::Array(a)) => {
            let v: Vec<f64> = a
                .iter()
                .filter_map(|x| x.as_float().or(x.as_integer().map(|i| i as f64)))
                .collect();
            if v.len() != 3 || a.len() != 3 {
                return Err(invalid(
                    origin,
                    key,
                    "expected [roll, pitch, yaw] in degrees, e.g. [0.0, 0.0, 90.0]",
                ));
            }
            Mount::from_rpy_deg([v[0], v[1], v[2]])
                .map_err(|e| invalid(origin, key, e.to_string()))?;
            Ok(format!("{},{},{}", v[0], v[1], v[2]))
        }
        Some(other) => Err(invalid(
            origin,
            key,
            format!(
                "{other} is neither an axis string (\"FLU\", \"FRD\", …) nor [roll, pitch, yaw]"
            ),
        )),
    }
}

/// Checks `[source]` of kind `serial` or `udp`.
pub fn validate(s: &RawSource, origin: &str, base: &Path) -> Result<SourcePlan, ConfigError> {
    let port = if s.kind == "serial" {
        let path = s.path.as_ref().ok_or_else(|| {
            invalid(
                origin,
                "source.path",
                "a serial source needs the device's path, e.g. \"/dev/ttyUSB0\"",
            )
        })?;
        let path = if path.is_absolute() {
            path.clone()
        } else {
            base.join(path)
        };
        if !path.exists() {
            return Err(invalid(
                origin,
                "source.path",
                format!(
                    "{} does not exist (is the sensor plugged in?)",
                    path.display()
                ),
            ));
        }
        let baud = s.baud.unwrap_or(115_200);
        if !(1200..=4_000_000).contains(&baud) {
            return Err(invalid(
                origin,
                "source.baud",
                format!("{baud} is outside 1200..=4000000"),
            ));
        }
        LivePort::Serial { path, baud }
    } else {
        let text = s.addr.as_deref().ok_or_else(|| {
            invalid(
                origin,
                "source.addr",
                "a udp source needs the address to listen on, e.g. \"0.0.0.0:16000\"",
            )
        })?;
        let addr = text.parse().map_err(|e| {
            invalid(
                origin,
                "source.addr",
                format!("{text:?} is not ADDR:PORT ({e})"),
            )
        })?;
        LivePort::Udp { addr }
    };
    let protocol = s.protocol.clone().unwrap_or_else(|| "xsens".into());
    if !PROTOCOLS.contains(&protocol.as_str()) {
        return Err(invalid(
            origin,
            "source.protocol",
            format!(
                "unknown protocol {protocol:?}: the live protocols are {}",
                PROTOCOLS.join(", ")
            ),
        ));
    }
    if !(s.rate_hz.is_finite() && (1.0..=4000.0).contains(&s.rate_hz)) {
        return Err(invalid(
            origin,
            "source.rate_hz",
            format!("{} is outside 1..=4000", s.rate_hz),
        ));
    }
    if let Some(t) = s.stop_after_s
        && !(t.is_finite() && t > 0.0)
    {
        return Err(invalid(
            origin,
            "source.stop_after_s",
            format!("{t} is not a positive time"),
        ));
    }
    Ok(SourcePlan::Live(LivePlan {
        port,
        protocol,
        rate_hz: s.rate_hz,
        mount: mount_arg(s.mount.as_ref(), origin)?,
        stop_after_s: s.stop_after_s,
    }))
}

/// The driver's options for a live source, its counters going to `report`.
pub fn driver_args(live: &LivePlan, report: &Path) -> Vec<String> {
    let mut a: Vec<String> = match &live.port {
        LivePort::Serial { path, baud } => vec![
            "--serial".into(),
            path.display().to_string(),
            "--baud".into(),
            baud.to_string(),
        ],
        LivePort::Udp { addr } => vec!["--udp".into(), addr.to_string()],
    };
    a.extend([
        "--protocol".into(),
        live.protocol.clone(),
        "--rate-hz".into(),
        live.rate_hz.to_string(),
        "--mount".into(),
        live.mount.clone(),
        "--input-report".into(),
        report.display().to_string(),
    ]);
    if let Some(t) = live.stop_after_s {
        a.extend(["--stop-after-s".into(), t.to_string()]);
    }
    a
}

/// Where the driver of domain `domain` writes its input report.
pub fn report_path(domain: &str) -> PathBuf {
    std::env::temp_dir().join(format!("ins-{domain}-input.json"))
}

/// Where the driver writes its error report (`ins-driver --error-report`) in a run of `domain`.
pub fn error_report_path(domain: &str) -> PathBuf {
    std::env::temp_dir().join(format!("ins-{domain}-driver-error.json"))
}

/// Where the aiding stage writes its report (`ins-aiding --report`) in a run of `domain`.
pub fn aiding_report_path(domain: &str) -> PathBuf {
    std::env::temp_dir().join(format!("ins-{domain}-aiding.json"))
}

/// The driver's last input report, removed once read (`None`: it wrote none).
pub fn take_report(path: &Path) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(path).ok()?;
    let _ = std::fs::remove_file(path);
    serde_json::from_str(&text).ok()
}

/// The live-sensor options of `ins run`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct LiveArgs {
    /// Read a live sensor on this serial device (or pseudo-terminal).
    #[arg(long, value_name = "PATH", conflicts_with_all = ["imu", "udp", "resume"],
          help_heading = "Live sensor")]
    pub serial: Option<PathBuf>,
    /// Read a live sensor from UDP datagrams sent to this address (one frame per datagram, or
    /// a byte stream).
    #[arg(long, value_name = "ADDR:PORT", conflicts_with_all = ["imu", "resume"],
          help_heading = "Live sensor")]
    pub udp: Option<String>,
    /// The sensor's protocol (required with --serial or --udp): xsens (MTi, MTData2).
    #[arg(long, value_name = "NAME", help_heading = "Live sensor")]
    pub protocol: Option<String>,
    /// Baud rate of --serial [default: 115200].
    #[arg(long, requires = "serial", help_heading = "Live sensor")]
    pub baud: Option<u32>,
    /// The sensor's configured output rate [Hz] (the first sample's interval; without a
    /// PacketCounter, gaps are found against it).
    #[arg(long, help_heading = "Live sensor")]
    pub rate_hz: Option<f64>,
    /// End the run after this much sensor time [s] (else on SIGINT/SIGTERM).
    #[arg(long, value_name = "SECONDS", help_heading = "Live sensor")]
    pub stop_after: Option<f64>,
    /// Mounting: the directions of the sensor's x, y, z (FLU, the default; FRD, RFU, …) or
    /// ROLL,PITCH,YAW [deg] turning the default.
    #[arg(long, allow_hyphen_values = true, help_heading = "Live sensor")]
    pub mount: Option<String>,
}

impl LiveArgs {
    /// The launch-file overrides these options stand for.
    pub fn overrides(&self) -> Result<Vec<String>, String> {
        let mut set = Vec::new();
        let quoted = |s: &str| toml::Value::String(s.to_string()).to_string();
        if let Some(p) = &self.serial {
            let abs = if p.is_absolute() {
                p.clone()
            } else {
                std::env::current_dir().unwrap_or_default().join(p)
            };
            set.push("source.kind=\"serial\"".to_string());
            set.push(format!(
                "source.path={}",
                quoted(&abs.display().to_string())
            ));
        }
        if let Some(a) = &self.udp {
            set.push("source.kind=\"udp\"".to_string());
            set.push(format!("source.addr={}", quoted(a)));
        }
        let live = self.serial.is_some() || self.udp.is_some();
        match (&self.protocol, live) {
            (Some(p), true) => set.push(format!("source.protocol={}", quoted(p))),
            (None, true) => {
                return Err(format!(
                    "--serial and --udp need --protocol ({})",
                    PROTOCOLS.join(", ")
                ));
            }
            (Some(_), false) => return Err("--protocol needs --serial or --udp".into()),
            (None, false) => {}
        }
        if let Some(b) = self.baud {
            set.push(format!("source.baud={b}"));
        }
        if let Some(r) = self.rate_hz {
            set.push(format!("source.rate_hz={r}"));
        }
        if let Some(t) = self.stop_after {
            set.push(format!("source.stop_after_s={t}"));
        }
        if let Some(m) = self.mount.as_ref().filter(|_| live) {
            let parts: Vec<&str> = m.split(',').map(str::trim).collect();
            if parts.len() == 3 {
                set.push(format!("source.mount=[{}]", parts.join(",")));
            } else {
                set.push(format!("source.mount={}", quoted(m)));
            }
        }
        Ok(set)
    }
}

/// A short description for `ins check`.
pub fn describe(live: &LivePlan) -> String {
    match &live.port {
        LivePort::Serial { path, baud } => {
            format!(
                "{} on serial {} at {baud} baud",
                live.protocol,
                path.display()
            )
        }
        LivePort::Udp { addr } => format!("{} on UDP {addr}", live.protocol),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn source(text: &str) -> RawSource {
        toml::from_str(text).unwrap()
    }

    #[test]
    fn a_udp_source_with_angles_becomes_the_driver_options() {
        let s = source(
            "kind = \"udp\"\naddr = \"127.0.0.1:16000\"\nprotocol = \"xsens\"\nrate_hz = 400\n\
             mount = [0, 0.5, 90]\nstop_after_s = 60",
        );
        let SourcePlan::Live(live) = validate(&s, "t.toml", Path::new("/")).unwrap() else {
            panic!("not live");
        };
        assert_eq!(
            live.port,
            LivePort::Udp {
                addr: "127.0.0.1:16000".parse().unwrap()
            }
        );
        let a = driver_args(&live, Path::new("/tmp/r.json"));
        for pair in [
            ["--udp", "127.0.0.1:16000"],
            ["--protocol", "xsens"],
            ["--rate-hz", "400"],
            ["--mount", "0,0.5,90"],
            ["--input-report", "/tmp/r.json"],
            ["--stop-after-s", "60"],
        ] {
            assert!(a.windows(2).any(|w| w == pair), "{pair:?} in {a:?}");
        }
    }

    #[test]
    fn bad_live_sources_name_the_key() {
        for (text, key) in [
            ("kind = \"serial\"", "source.path"),
            (
                "kind = \"serial\"\npath = \"/dev/null\"\nbaud = 100",
                "source.baud",
            ),
            ("kind = \"udp\"", "source.addr"),
            ("kind = \"udp\"\naddr = \"x:1\"", "source.addr"),
            (
                "kind = \"udp\"\naddr = \"1.2.3.4:5\"\nprotocol = \"nmea\"",
                "source.protocol",
            ),
            (
                "kind = \"udp\"\naddr = \"1.2.3.4:5\"\nmount = \"XYZ\"",
                "source.mount",
            ),
            (
                "kind = \"udp\"\naddr = \"1.2.3.4:5\"\nmount = [1, 2]",
                "source.mount",
            ),
            (
                "kind = \"udp\"\naddr = \"1.2.3.4:5\"\nmount = 3",
                "source.mount",
            ),
            (
                "kind = \"udp\"\naddr = \"1.2.3.4:5\"\nrate_hz = 0",
                "source.rate_hz",
            ),
            (
                "kind = \"udp\"\naddr = \"1.2.3.4:5\"\nstop_after_s = -1",
                "source.stop_after_s",
            ),
        ] {
            let e = validate(&source(text), "t.toml", Path::new("/")).unwrap_err();
            assert_eq!(e.key, key, "{text}: {e}");
        }
    }

    #[test]
    fn command_line_options_become_overrides() {
        let a = LiveArgs {
            serial: Some("/dev/ttyUSB0".into()),
            protocol: Some("xsens".into()),
            baud: Some(921_600),
            mount: Some("FRD".into()),
            ..LiveArgs::default()
        };
        let set = a.overrides().unwrap();
        assert!(
            set.contains(&"source.kind=\"serial\"".to_string()),
            "{set:?}"
        );
        assert!(
            set.contains(&"source.path=\"/dev/ttyUSB0\"".to_string()),
            "{set:?}"
        );
        assert!(set.contains(&"source.baud=921600".to_string()), "{set:?}");
        assert!(set.contains(&"source.mount=\"FRD\"".to_string()), "{set:?}");
        let angles = LiveArgs {
            udp: Some("0.0.0.0:1".into()),
            protocol: Some("xsens".into()),
            mount: Some("0, -2.5, 90".into()),
            ..LiveArgs::default()
        };
        assert!(
            angles
                .overrides()
                .unwrap()
                .contains(&"source.mount=[0,-2.5,90]".to_string())
        );
        let no_protocol = LiveArgs {
            udp: Some("0.0.0.0:1".into()),
            ..LiveArgs::default()
        };
        assert!(no_protocol.overrides().unwrap_err().contains("--protocol"));
    }
}
