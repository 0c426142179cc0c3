//! The live sensor's link: the port, and what happens when its device goes away.
//!
//! A read that fails (a hang-up, the end of the file, EIO, a socket error) is not bad input:
//! the device is gone (an unplugged USB adapter, the far end of a line closed). The link logs
//! it once, naming the device and the OS error, drops the port and tries to open it again at
//! the same path (a udev symlink names the device that comes back) [`REOPEN_FIRST`] after the
//! loss, then at doubling intervals up to [`REOPEN_MAX`], for as long as the run goes on. A
//! device that is there but sends nothing is a pause (found by the live driver, which knows
//! when the samples stopped). Both are an [`Outage`]: it ends with the first sample after it,
//! and the samples the sensor sent meanwhile are counted as lost (by its PacketCounter, or by
//! the time elapsed at the nominal rate).

use std::io::{ErrorKind, Read};
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::{DriverCli, DriverError};

/// Longest wait in one read (or between two reopen attempts while waiting), so heartbeats
/// and termination stay timely.
pub(super) const READ_TIMEOUT: Duration = Duration::from_millis(20);
/// The first attempt to reopen a lost device comes this long after the loss.
pub const REOPEN_FIRST: Duration = Duration::from_millis(50);
/// The interval between attempts doubles up to this.
pub const REOPEN_MAX: Duration = Duration::from_secs(2);
/// Outages listed one by one in the input report (all are counted).
const OUTAGES_LISTED: usize = 16;

/// Where the bytes come from.
pub(super) enum Port {
    /// A serial port (or a pseudo-terminal).
    Serial(Box<dyn serialport::SerialPort>),
    /// A UDP socket bound to the given address: one frame per datagram, or a byte stream.
    Udp(UdpSocket),
}

/// What one read gave.
enum Got {
    /// Bytes (a UDP datagram may be empty).
    Bytes(usize),
    /// Nothing within the timeout.
    Nothing,
    /// The device is gone.
    Gone(std::io::Error),
}

impl Port {
    fn read(&mut self, buf: &mut [u8]) -> Got {
        let r = match self {
            // A serial read returns only after poll(2) said there are bytes: 0 is the end of
            // the file (a hang-up).
            Port::Serial(p) => match p.read(buf) {
                Ok(0) => Err(std::io::Error::new(
                    ErrorKind::UnexpectedEof,
                    "end of file (hang-up)",
                )),
                r => r,
            },
            Port::Udp(s) => s.recv(buf),
        };
        match r {
            Ok(n) => Got::Bytes(n),
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => {
                Got::Nothing
            }
            Err(e) if e.kind() == ErrorKind::Interrupted => Got::Nothing,
            Err(e) => Got::Gone(e),
        }
    }
}

/// The device of the command line.
#[derive(Debug, Clone)]
pub(super) enum Device {
    /// A serial device at a baud rate.
    Serial(PathBuf, u32),
    /// UDP datagrams to this address.
    Udp(SocketAddr),
}

impl Device {
    pub(super) fn of(cli: &DriverCli) -> Device {
        match &cli.serial {
            Some(path) => Device::Serial(path.clone(), cli.baud),
            None => Device::Udp(cli.udp.expect("a live source")),
        }
    }

    /// The device's name for people: the path, or `UDP ADDR:PORT`.
    pub(super) fn name(&self) -> String {
        match self {
            Device::Serial(path, _) => path.display().to_string(),
            Device::Udp(addr) => format!("UDP {addr}"),
        }
    }

    fn open(&self) -> std::io::Result<Port> {
        match self {
            Device::Serial(path, baud) => {
                let name = path.display().to_string();
                let port = serialport::new(name.as_str(), *baud)
                    .timeout(READ_TIMEOUT)
                    .open()?;
                Ok(Port::Serial(port))
            }
            Device::Udp(addr) => {
                let socket = UdpSocket::bind(addr)?;
                socket.set_read_timeout(Some(READ_TIMEOUT))?;
                Ok(Port::Udp(socket))
            }
        }
    }
}

/// Why the samples stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(super) enum OutageKind {
    /// The device went away (a read failed).
    Lost,
    /// The device was there but sent no sample.
    Paused,
}

/// One outage, as the input report lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(super) struct Outage {
    /// Lost or paused.
    pub kind: OutageKind,
    /// The OS error that ended the link (a lost device).
    pub error: Option<String>,
    /// Sensor time of the last sample before it [s] (none came before: `None`).
    pub after_t_s: Option<f64>,
    /// When it began: wall-clock time [s since the Unix epoch].
    pub at_unix_s: f64,
    /// CLOCK_MONOTONIC [ns] when it began (for its length, also across a driver restart).
    pub began_mono_ns: u64,
    /// How long it lasted [s] (so far, while it lasts).
    pub for_s: f64,
    /// Attempts to reopen the device.
    pub reopen_attempts: u64,
    /// Samples the sensor sent meanwhile (by its counter, or by the time at the nominal
    /// rate): lost.
    pub samples_lost: u64,
    /// Whether it still lasted when the run stopped.
    pub ongoing: bool,
}

/// Everything the link counted, kept in the live driver's checkpoint.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub(super) struct LinkStats {
    /// Times the device was lost.
    pub lost: u64,
    /// Times the samples paused.
    pub paused: u64,
    /// Attempts to reopen a lost device.
    pub reopen_attempts: u64,
    /// Time the device was away [s].
    pub away_s: f64,
    /// Time the samples paused [s].
    pub paused_s: f64,
    /// Samples lost in outages.
    pub samples_lost: u64,
    /// The first outages.
    pub outages: Vec<Outage>,
    /// The outage going on (also the last of `outages` when listed).
    pub current: Option<Outage>,
}

impl LinkStats {
    /// The report's fields (`device_lost`, `reopen_attempts`, `away_s`, `pauses`, `paused_s`,
    /// `samples_lost_in_outages`, `outages`) as of `now_ns` (CLOCK_MONOTONIC).
    pub(super) fn json(&self, device: &str, now_ns: u64) -> serde_json::Value {
        let running = |o: &Outage| (now_ns.saturating_sub(o.began_mono_ns)) as f64 * 1e-9;
        let (mut away, mut paused) = (self.away_s, self.paused_s);
        let mut outages: Vec<Outage> = self.outages.clone();
        if let Some(c) = &self.current {
            let mut c = c.clone();
            c.for_s = running(&c);
            match c.kind {
                OutageKind::Lost => away += c.for_s,
                OutageKind::Paused => paused += c.for_s,
            }
            if outages.len() < OUTAGES_LISTED {
                outages.push(c);
            }
        }
        let list: Vec<serde_json::Value> = outages
            .iter()
            .map(|o| {
                serde_json::json!({
                    "kind": o.kind, "device": device, "error": o.error, "after_t_s": o.after_t_s,
                    "at_unix_s": o.at_unix_s, "for_s": o.for_s, "reopen_attempts": o.reopen_attempts,
                    "samples_lost": o.samples_lost, "ongoing": o.ongoing,
                })
            })
            .collect();
        serde_json::json!({
            "device_lost": self.lost, "reopen_attempts": self.reopen_attempts, "away_s": away,
            "pauses": self.paused, "paused_s": paused,
            "samples_lost_in_outages": self.samples_lost, "outages": list,
        })
    }

    fn begin(&mut self, o: Outage) {
        match o.kind {
            OutageKind::Lost => self.lost += 1,
            OutageKind::Paused => self.paused += 1,
        }
        self.current = Some(o);
    }

    /// Ends the current outage at `now_ns` with `samples_lost`; returns it.
    fn end(&mut self, now_ns: u64, samples_lost: u64, ongoing: bool) -> Option<Outage> {
        let mut o = self.current.take()?;
        o.for_s = now_ns.saturating_sub(o.began_mono_ns) as f64 * 1e-9;
        o.samples_lost = samples_lost;
        o.ongoing = ongoing;
        match o.kind {
            OutageKind::Lost => self.away_s += o.for_s,
            OutageKind::Paused => self.paused_s += o.for_s,
        }
        self.samples_lost += samples_lost;
        if self.outages.len() < OUTAGES_LISTED {
            self.outages.push(o.clone());
        }
        Some(o)
    }
}

/// What [`Link::read`] gave.
pub(super) enum Reading {
    /// Bytes.
    Bytes(usize),
    /// Nothing for now (no bytes within the timeout, or the device is still away).
    Nothing,
    /// The device just went away: what a frame had of it is torn.
    Lost,
}

/// The port of a live sensor, reopened when its device goes away.
pub(super) struct Link {
    device: Device,
    port: Option<Port>,
    /// The next reopen attempt, and the interval after it.
    next_attempt: Instant,
    interval: Duration,
    /// Counted so far (restored from a predecessor's checkpoint).
    pub stats: LinkStats,
}

fn unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl Link {
    /// Opens the device of the command line (before the pipeline is ready, so that the
    /// sensor's bytes wait in the kernel's buffer). A device that cannot be opened at the
    /// start is an error, unless `away_ok` (a restarted driver, whose device may have gone
    /// meanwhile): then it is lost from the start and reopened like one.
    pub(super) fn open(cli: &DriverCli, away_ok: bool) -> Result<Link, DriverError> {
        let device = Device::of(cli);
        let mut link = Link {
            port: None,
            next_attempt: Instant::now(),
            interval: REOPEN_FIRST,
            stats: LinkStats::default(),
            device,
        };
        match link.device.open() {
            Ok(port) => link.port = Some(port),
            Err(e) if away_ok => link.lose(&e, None, "opening"),
            Err(e) => {
                return Err(DriverError::Setup(match &link.device {
                    Device::Serial(..) => {
                        format!("cannot open the serial port {}: {e}", link.device.name())
                    }
                    Device::Udp(addr) => format!("cannot bind UDP {addr}: {e}"),
                }));
            }
        }
        Ok(link)
    }

    /// The device's name for people.
    pub(super) fn name(&self) -> String {
        self.device.name()
    }

    /// Whether the device is away (or was, and no sample came since).
    pub(super) fn outage(&self) -> Option<&Outage> {
        self.stats.current.as_ref()
    }

    /// Whether the device is away.
    fn lost(&self) -> bool {
        self.outage().is_some_and(|o| o.kind == OutageKind::Lost)
    }

    /// Takes the statistics of a predecessor (a restarted driver), keeping an outage begun
    /// here.
    pub(super) fn restore(&mut self, stats: LinkStats) {
        let current = self.stats.current.take();
        let lost_here = u64::from(current.is_some());
        self.stats = LinkStats {
            current,
            lost: stats.lost + lost_here,
            ..stats
        };
    }

    /// Reads what is there; while the device is away, waits for the next attempt to reopen
    /// it (at most [`READ_TIMEOUT`]) and makes it. `after_t_s`: the sensor time of the last
    /// sample, for the report of a loss.
    pub(super) fn read(&mut self, buf: &mut [u8], after_t_s: Option<f64>) -> Reading {
        let Some(port) = self.port.as_mut() else {
            self.reopen();
            return Reading::Nothing;
        };
        match port.read(buf) {
            Got::Bytes(n) => Reading::Bytes(n),
            Got::Nothing => Reading::Nothing,
            Got::Gone(e) => {
                self.port = None;
                if self.lost() {
                    // Reopened, and gone again before a sample came: the same outage.
                    tracing::debug!("the sensor {} is gone again: {e}", self.name());
                } else {
                    self.lose(&e, after_t_s, "reading");
                }
                Reading::Lost
            }
        }
    }

    /// The device went away: log it, and begin (or turn a pause into) a loss.
    fn lose(&mut self, e: &std::io::Error, after_t_s: Option<f64>, what: &str) {
        tracing::warn!(
            "the sensor {} is gone ({what} it: {e}); reopening it {} ms after, then at doubling \
             intervals up to {} s; the samples meanwhile are counted as lost",
            self.name(),
            REOPEN_FIRST.as_millis(),
            REOPEN_MAX.as_secs()
        );
        self.port = None;
        self.interval = REOPEN_FIRST;
        self.next_attempt = Instant::now() + REOPEN_FIRST;
        let error = Some(e.to_string());
        match self.stats.current.as_mut() {
            Some(o) => {
                // A pause that ends with the device gone: one outage, lost.
                o.kind = OutageKind::Lost;
                o.error = error;
                self.stats.paused = self.stats.paused.saturating_sub(1);
                self.stats.lost += 1;
            }
            None => self.stats.begin(Outage {
                kind: OutageKind::Lost,
                error,
                after_t_s,
                at_unix_s: unix_s(),
                began_mono_ns: ins_runtime::mono_ns(),
                for_s: 0.0,
                reopen_attempts: 0,
                samples_lost: 0,
                ongoing: true,
            }),
        }
    }

    /// Waits for the next attempt (at most [`READ_TIMEOUT`]), then makes it if due.
    fn reopen(&mut self) {
        let now = Instant::now();
        if now < self.next_attempt {
            std::thread::sleep((self.next_attempt - now).min(READ_TIMEOUT));
            if Instant::now() < self.next_attempt {
                return;
            }
        }
        self.stats.reopen_attempts += 1;
        if let Some(o) = self.stats.current.as_mut() {
            o.reopen_attempts += 1;
        }
        match self.device.open() {
            Ok(port) => {
                let (since, attempts) = self.stats.current.as_ref().map_or((0.0, 0), |o| {
                    let ns = ins_runtime::mono_ns().saturating_sub(o.began_mono_ns);
                    (ns as f64 * 1e-9, o.reopen_attempts)
                });
                tracing::info!(
                    "the sensor {} is open again after {since:.3} s ({attempts} attempts)",
                    self.name()
                );
                self.port = Some(port);
            }
            Err(e) => {
                tracing::debug!("reopening the sensor {}: {e}", self.name());
            }
        }
        self.interval = (self.interval * 2).min(REOPEN_MAX);
        self.next_attempt = Instant::now() + self.interval;
    }

    /// No sample since `since_ns` (CLOCK_MONOTONIC), with the device there: a pause begins
    /// (then).
    pub(super) fn pause(&mut self, since_ns: u64, after_t_s: Option<f64>, limit: Duration) {
        tracing::warn!(
            "no samples from the sensor {} for {} ms: waiting for it (the run goes on, \
             degraded)",
            self.name(),
            limit.as_millis()
        );
        let ago = ins_runtime::mono_ns().saturating_sub(since_ns);
        self.stats.begin(Outage {
            kind: OutageKind::Paused,
            error: None,
            after_t_s,
            at_unix_s: unix_s() - ago as f64 * 1e-9,
            began_mono_ns: since_ns,
            for_s: 0.0,
            reopen_attempts: 0,
            samples_lost: 0,
            ongoing: true,
        });
    }

    /// A sample came after the outage, `samples_lost` after the last one before it.
    pub(super) fn resumed(&mut self, samples_lost: u64) {
        self.interval = REOPEN_FIRST;
        if let Some(o) = self.stats.end(ins_runtime::mono_ns(), samples_lost, false) {
            let what = match o.kind {
                OutageKind::Lost => "back",
                OutageKind::Paused => "sending again",
            };
            tracing::warn!(
                "the sensor {} is {what} after {:.3} s ({} reopen attempts); {samples_lost} \
                 samples lost meanwhile",
                self.name(),
                o.for_s,
                o.reopen_attempts
            );
        }
    }

    /// The run stops during the outage; `samples_lost`: what the sensor sent since its last
    /// sample, by the time at the nominal rate.
    pub(super) fn stopped(&mut self, samples_lost: u64) {
        if let Some(o) = self.stats.end(ins_runtime::mono_ns(), samples_lost, true) {
            tracing::warn!(
                "stopped while the sensor {} was {} ({:.3} s, {} reopen attempts); {samples_lost} \
                 samples counted as lost",
                self.name(),
                match o.kind {
                    OutageKind::Lost => "away",
                    OutageKind::Paused => "silent",
                },
                o.for_s,
                o.reopen_attempts
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_outage_is_counted_and_listed_with_its_length_so_far() {
        let mut s = LinkStats::default();
        s.begin(Outage {
            kind: OutageKind::Lost,
            error: Some("Broken pipe".into()),
            after_t_s: Some(5.0),
            at_unix_s: 1.0,
            began_mono_ns: 1_000_000_000,
            for_s: 0.0,
            reopen_attempts: 3,
            samples_lost: 0,
            ongoing: true,
        });
        let j = s.json("/dev/x", 3_500_000_000);
        assert_eq!(j["device_lost"], 1);
        assert_eq!(j["away_s"], 2.5);
        assert_eq!(j["outages"][0]["ongoing"], true);
        assert_eq!(j["outages"][0]["device"], "/dev/x");
        let o = s.end(4_000_000_000, 300, false).unwrap();
        assert_eq!((o.for_s, o.samples_lost), (3.0, 300));
        let j = s.json("/dev/x", 9_000_000_000);
        assert_eq!(j["away_s"], 3.0);
        assert_eq!(j["samples_lost_in_outages"], 300);
        assert_eq!(j["outages"][0]["kind"], "lost");
        assert_eq!(j["outages"][0]["ongoing"], false);
    }

    #[test]
    fn a_lost_device_is_reopened_at_doubling_intervals() {
        let dir = tempfile::tempdir().unwrap();
        let cli = <DriverCli as clap::Parser>::try_parse_from([
            "ins-driver",
            "--serial",
            dir.path().join("absent").to_str().unwrap(),
        ])
        .unwrap();
        assert!(Link::open(&cli, false).is_err());
        let mut link = Link::open(&cli, true).unwrap();
        assert_eq!(link.outage().map(|o| o.kind), Some(OutageKind::Lost));
        let start = Instant::now();
        let mut buf = [0u8; 16];
        while link.stats.reopen_attempts < 4 {
            assert!(matches!(link.read(&mut buf, None), Reading::Nothing));
        }
        // 50 ms after the loss, then 100, 200 and 400 ms later.
        let took = start.elapsed();
        assert!(took >= Duration::from_millis(750), "{took:?}");
        assert_eq!(link.interval, Duration::from_millis(800));
        assert_eq!(link.outage().unwrap().reopen_attempts, 4);
    }
}
