//! The live driver: an Xsens MTi read over a serial port or UDP, its MTData2 frames decoded
//! by [`ins_imu::xsens::Decoder`] and published **drop-and-count** (a slow or dead consumer
//! never holds the sensor up; what it misses is counted). The sensor's time becomes
//! `sensor_time_ns`, the host's CLOCK_MONOTONIC time when the frame's last bytes were read
//! `origin_mono_ns`.
//!
//! The run ends on SIGINT/SIGTERM or after `--stop-after-s` of sensor time; every stream then
//! gets its end-of-stream sample so the pipeline flushes. The decoder's counters are written
//! to `--input-report` (JSON) at every checkpoint and at the end.
//!
//! Recovery: a live sensor cannot be read again. A restarted driver continues from its
//! predecessor's checkpoint (the last sample's number, time, PacketCounter, SampleTimeFine
//! and the counters): its first sample is numbered from the sensor's counter (or clock), so
//! the samples that came while no driver ran leave a hole that the supervisor counts as lost,
//! and the decoder counts them as gaps.

use std::io::{ErrorKind, Read};
use std::net::UdpSocket;
use std::path::Path;
use std::time::{Duration, Instant};

use ins_imu::xsens::{Counters, Decoder, DecoderConfig, ResumePoint};
use ins_messages::{HEADER_CUT, StageState};
use ins_runtime::{ReceiveError, Stage, mono_ns};
use serde::{Deserialize, Serialize};

use super::outputs::Outputs;
use super::recovery::Cutter;
use super::summary::Summary;
use super::wire::raw_imu;
use super::{DriverCli, DriverError, setup};

/// Version of [`LiveState`]'s layout (the replay driver's is 1).
const LIVE_STATE_FORMAT: u32 = 101;
/// Longest wait in one read, so heartbeats and termination stay timely.
const READ_TIMEOUT: Duration = Duration::from_millis(20);
/// Period of the input report when no checkpoint comes (no samples).
const REPORT_PERIOD: Duration = Duration::from_secs(1);

/// Where the bytes come from.
pub(super) enum Port {
    /// A serial port (or a pseudo-terminal).
    Serial(Box<dyn serialport::SerialPort>),
    /// A UDP socket bound to the given address: one frame per datagram, or a byte stream.
    Udp(UdpSocket),
}

impl Port {
    /// Opens the port of the command line (before the pipeline is ready, so that the sensor's
    /// bytes wait in the kernel's buffer).
    pub(super) fn open(cli: &DriverCli) -> Result<Port, DriverError> {
        if let Some(path) = &cli.serial {
            let name = path.display().to_string();
            let port = serialport::new(name.as_str(), cli.baud)
                .timeout(READ_TIMEOUT)
                .open()
                .map_err(|e| {
                    DriverError::Setup(format!("cannot open the serial port {name}: {e}"))
                })?;
            return Ok(Port::Serial(port));
        }
        let addr = cli.udp.expect("a live source");
        let socket = UdpSocket::bind(addr)
            .map_err(|e| DriverError::Setup(format!("cannot bind UDP {addr}: {e}")))?;
        socket
            .set_read_timeout(Some(READ_TIMEOUT))
            .map_err(|e| DriverError::Setup(format!("UDP {addr}: {e}")))?;
        Ok(Port::Udp(socket))
    }

    /// Reads what is there (0 after the timeout without data).
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let r = match self {
            Port::Serial(p) => p.read(buf),
            Port::Udp(s) => s.recv(buf),
        };
        match r {
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => Ok(0),
            Err(e) if e.kind() == ErrorKind::Interrupted => Ok(0),
            other => other,
        }
    }
}

/// The live driver's checkpoint: where the stream and the sensor stood.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct LiveState {
    next_seq: u64,
    last_t_ns: i64,
    cutter: Cutter,
    /// The first sample's time (for `--stop-after-s`).
    first_t_ns: Option<i64>,
    /// The last sample's counter and clock, if any sample came.
    last_counter: Option<u16>,
    last_time_fine: Option<u32>,
    sampled: bool,
    counters: Counters,
}

/// The input report: the decoder's counters as JSON.
pub fn input_report_json(c: &Counters) -> String {
    format!(
        "{{\"frames\":{},\"checksum_errors\":{},\"resyncs\":{},\"bytes_skipped\":{},\"gaps\":{},\
         \"invalid\":{},\"other_messages\":{}}}\n",
        c.frames,
        c.checksum_errors,
        c.resyncs,
        c.bytes_skipped,
        c.gaps,
        c.invalid,
        c.other_messages
    )
}

fn write_report(path: Option<&Path>, c: &Counters) {
    let Some(path) = path else { return };
    let tmp = path.with_extension("tmp");
    let written =
        std::fs::write(&tmp, input_report_json(c)).and_then(|()| std::fs::rename(&tmp, path));
    if let Err(e) = written {
        tracing::warn!("writing the input report {}: {e}", path.display());
    }
}

/// The live stream's state.
struct Live<'a> {
    stage: &'a Stage,
    outputs: &'a mut Outputs,
    decoder: Decoder,
    cutter: Cutter,
    next_seq: u64,
    last_t_ns: i64,
    first_t_ns: Option<i64>,
    stop_after_ns: Option<i64>,
    report: Option<&'a Path>,
}

impl Live<'_> {
    fn state(&self) -> LiveState {
        let point = self.decoder.resume_point();
        LiveState {
            next_seq: self.next_seq,
            last_t_ns: self.last_t_ns,
            cutter: self.cutter,
            first_t_ns: self.first_t_ns,
            last_counter: point.and_then(|p| p.counter),
            last_time_fine: point.and_then(|p| p.time_fine),
            sampled: point.is_some(),
            counters: self.decoder.counters(),
        }
    }

    fn checkpoint(&self) -> Result<(), DriverError> {
        write_report(self.report, &self.decoder.counters());
        self.stage
            .checkpoint_source(
                self.next_seq,
                self.last_t_ns,
                LIVE_STATE_FORMAT,
                &self.state(),
            )
            .map_err(|e| setup("checkpoint")(&e))
    }

    /// Reads, decodes and publishes until the end; `Ok(true)` when terminated by a signal.
    fn stream(&mut self, port: &mut Port) -> Result<bool, DriverError> {
        let mut buf = vec![0u8; 64 * 1024];
        let mut last_report = Instant::now();
        loop {
            self.stage.heartbeat_if_due();
            if self.stage.termination_requested() {
                return Ok(true);
            }
            let n = port
                .read(&mut buf)
                .map_err(|e| DriverError::Setup(format!("reading the sensor: {e}")))?;
            let received_ns = mono_ns();
            if n > 0 {
                self.decoder.push(&buf[..n]);
            }
            while let Some(r) = self.decoder.next_record() {
                let r = r?;
                let mut raw = raw_imu(&r, received_ns);
                let cut = self.cutter.is_cut(r.t_ns);
                if cut {
                    raw.header.flags |= HEADER_CUT;
                }
                self.outputs
                    .imu
                    .publish(raw)
                    .map_err(|e| setup("raw IMU")(&e))?;
                self.next_seq = r.seq + 1;
                self.last_t_ns = r.t_ns;
                let first = *self.first_t_ns.get_or_insert(r.t_ns);
                if cut {
                    self.checkpoint()?;
                    last_report = Instant::now();
                }
                if self.stop_after_ns.is_some_and(|s| r.t_ns - first >= s) {
                    return Ok(false);
                }
            }
            if last_report.elapsed() >= REPORT_PERIOD {
                write_report(self.report, &self.decoder.counters());
                last_report = Instant::now();
            }
        }
    }
}

/// Runs the live driver on `port` (the stage and its publishers are up).
pub(super) fn run(
    stage: &Stage,
    outputs: &mut Outputs,
    mut port: Port,
    cli: &DriverCli,
) -> (Option<Summary>, Result<(), DriverError>) {
    let config = DecoderConfig {
        rate_hz: Some(cli.rate_hz),
        mount: cli.mount,
    };
    let restored = match stage.restore::<LiveState>(LIVE_STATE_FORMAT) {
        Ok(r) => r.map(|r| r.state),
        Err(e) => return (None, Err(DriverError::Setup(e.to_string()))),
    };
    let names: Vec<&str> = cli.wait_ready.iter().map(String::as_str).collect();
    let timeout = Duration::from_secs_f64(cli.ready_timeout_s.max(0.0));
    let ready = if stage.is_successor() {
        stage.wait_for_consumers(&[&outputs.imu, &outputs.truth, &outputs.aiding], timeout)
    } else {
        stage.wait_for_ready(&names, timeout)
    };
    let decoder = match &restored {
        Some(s) if s.sampled => Decoder::resume(
            config,
            &ResumePoint {
                seq: s.next_seq - 1,
                t_ns: s.last_t_ns,
                counter: s.last_counter,
                time_fine: s.last_time_fine,
                counters: s.counters,
            },
        ),
        _ => Decoder::new(config),
    };
    let mut live = Live {
        stage,
        outputs,
        decoder,
        cutter: restored
            .as_ref()
            .map_or(Cutter::new(cli.checkpoint_s), |s| s.cutter),
        next_seq: restored.as_ref().map_or(0, |s| s.next_seq),
        last_t_ns: restored.as_ref().map_or(0, |s| s.last_t_ns),
        first_t_ns: restored.as_ref().and_then(|s| s.first_t_ns),
        stop_after_ns: cli.stop_after_s.map(|s| (s * 1e9).round() as i64),
        report: cli.input_report.as_deref(),
    };
    let start = Instant::now();
    let result = match ready {
        Ok(()) => begin(&mut live, restored.is_some()).and_then(|()| live.stream(&mut port)),
        Err(ReceiveError::Interrupted) => Ok(true),
        Err(e) => Err(DriverError::Setup(format!("waiting for consumers: {e}"))),
    };
    // Bytes still held at the end are input not read, not skipped: they are not counted.
    let counters = live.decoder.counters();
    write_report(live.report, &counters);
    let failed = result.is_err();
    let ended = live.outputs.end_all(live.next_seq, live.last_t_ns, failed);
    let terminated = matches!(result, Ok(true));
    stage.set_state(match (&result, terminated) {
        (Err(_), _) => StageState::Failed,
        (Ok(_), true) => StageState::Stopping,
        (Ok(_), false) => StageState::Finished,
    });
    tracing::info!(
        frames = counters.frames,
        checksum_errors = counters.checksum_errors,
        resyncs = counters.resyncs,
        bytes_skipped = counters.bytes_skipped,
        gaps = counters.gaps,
        invalid = counters.invalid,
        "live input"
    );
    let summary = Summary {
        imu: counters.frames,
        dropped: stage.dropped(),
        terminated,
        elapsed_s: start.elapsed().as_secs_f64(),
        ..Summary::default()
    };
    (Some(summary), result.map(|_| ()).and(ended))
}

/// Before the first sample: the truth and aiding streams (which a live run has not) end, and a
/// first checkpoint is published so that a successor always finds one.
fn begin(live: &mut Live<'_>, restored: bool) -> Result<(), DriverError> {
    if restored {
        // The predecessor ended them.
        live.outputs.truth_open = false;
        live.outputs.set_aiding_open(false);
    } else {
        live.outputs.end_truth(0, 0, false)?;
        live.outputs.end_aiding(0, 0, false)?;
        live.checkpoint()?;
    }
    live.stage.set_state(StageState::Running);
    Ok(())
}
