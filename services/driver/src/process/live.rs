//! The live driver: an Xsens MTi read over a serial port or UDP, its MTData2 frames decoded
//! by [`ins_imu::xsens::Decoder`] and published **drop-and-count** (a slow or dead consumer
//! never holds the sensor up; what it misses is counted). The sensor's time becomes
//! `sensor_time_ns`, the host's CLOCK_MONOTONIC time when the frame's last bytes were read
//! `origin_mono_ns`.
//!
//! The run ends on SIGINT/SIGTERM or after `--stop-after-s` of sensor time; every stream then
//! gets its end-of-stream sample so the pipeline flushes. The decoder's counters and the
//! link's outages are written to `--input-report` (JSON) at every checkpoint, every second
//! without samples, and at the end.
//!
//! A device that goes away (a failed read) is reopened with a backoff ([`super::link`]); one
//! that sends no sample for `--paused-after-ms` has paused. Either way the driver waits, and
//! when samples come again the decoder is told how long the stream was interrupted, so the
//! first one's gap is counted from the sensor's counter (or from the time at the nominal
//! rate) and flagged: the attitude stage bridges it. A run stopped meanwhile ends its streams
//! after the samples the sensor sent since its last one (by the time at the nominal rate), so
//! that they are counted as lost.
//!
//! Recovery: a live sensor cannot be read again. A restarted driver continues from its
//! predecessor's checkpoint (the last sample's number, time, PacketCounter, SampleTimeFine
//! and the counters): its first sample is numbered from the sensor's counter (or clock), so
//! the samples that came while no driver ran leave a hole that the supervisor counts as lost,
//! and the decoder counts them as gaps.

use std::path::Path;
use std::time::{Duration, Instant};

use ins_imu::xsens::{Counters, Decoder, DecoderConfig, ResumePoint};
use ins_messages::{HEADER_CUT, StageState};
use ins_runtime::{ReceiveError, Stage, mono_ns};
use serde::{Deserialize, Serialize};

use super::link::{Link, LinkStats, Reading};
use super::outputs::Outputs;
use super::recovery::Cutter;
use super::summary::Summary;
use super::wire::raw_imu;
use super::{DriverCli, DriverError, setup};

/// Version of [`LiveState`]'s layout (the replay driver's is 1).
const LIVE_STATE_FORMAT: u32 = 102;
/// Period of the input report when no checkpoint comes (no samples).
const REPORT_PERIOD: Duration = Duration::from_secs(1);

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
    /// The lost devices and pauses so far.
    link: LinkStats,
}

/// The input report: the decoder's counters, with the fields of `outages` (an object: the
/// lost devices and pauses) as JSON.
pub fn input_report_json(c: &Counters, outages: &serde_json::Value) -> String {
    let mut report = serde_json::json!({
        "frames": c.frames,
        "checksum_errors": c.checksum_errors,
        "resyncs": c.resyncs,
        "bytes_skipped": c.bytes_skipped,
        "gaps": c.gaps,
        "invalid": c.invalid,
        "other_messages": c.other_messages,
    });
    if let (Some(r), Some(o)) = (report.as_object_mut(), outages.as_object()) {
        r.extend(o.clone());
    }
    report.to_string() + "\n"
}

/// The live stream's state.
struct Live<'a> {
    stage: &'a Stage,
    outputs: &'a mut Outputs,
    link: Link,
    decoder: Decoder,
    cutter: Cutter,
    next_seq: u64,
    last_t_ns: i64,
    first_t_ns: Option<i64>,
    stop_after_ns: Option<i64>,
    report: Option<&'a Path>,
    last_report: Instant,
    /// The sensor's nominal rate [Hz].
    rate_hz: f64,
    /// No sample for longer than this (the device there) is a pause.
    paused_after: Duration,
    /// CLOCK_MONOTONIC [ns] of the read that gave the last sample.
    last_sample_ns: Option<u64>,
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
            link: self.link.stats.clone(),
        }
    }

    fn write_report(&mut self) {
        self.last_report = Instant::now();
        let Some(path) = self.report else { return };
        let outages = self.link.stats.json(&self.link.name(), mono_ns());
        let text = input_report_json(&self.decoder.counters(), &outages);
        let tmp = path.with_extension("tmp");
        let written = std::fs::write(&tmp, text).and_then(|()| std::fs::rename(&tmp, path));
        if let Err(e) = written {
            tracing::warn!("writing the input report {}: {e}", path.display());
        }
    }

    fn checkpoint(&mut self) -> Result<(), DriverError> {
        self.write_report();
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
    fn stream(&mut self) -> Result<bool, DriverError> {
        let mut buf = vec![0u8; 64 * 1024];
        loop {
            self.stage.heartbeat_if_due();
            if self.stage.termination_requested() {
                self.stop_in_outage();
                return Ok(true);
            }
            let after_t_s = self.first_t_ns.map(|_| self.last_t_ns as f64 * 1e-9);
            let read = self.link.read(&mut buf, after_t_s);
            let received_ns = mono_ns();
            match read {
                Reading::Bytes(n) => {
                    if self.link.outage().is_some()
                        && let Some(t) = self.last_sample_ns
                    {
                        self.decoder.interrupted(received_ns.saturating_sub(t));
                    }
                    self.decoder.push(&buf[..n]);
                }
                // What a frame had of the device that went is not continued by the next.
                Reading::Lost => self.decoder.finish(),
                Reading::Nothing => {}
            }
            if self.publish_records(received_ns)? {
                return Ok(false);
            }
            self.watch_silence(received_ns);
            if self.last_report.elapsed() >= REPORT_PERIOD {
                self.write_report();
            }
        }
    }

    /// Publishes the records decoded so far; `Ok(true)` once `--stop-after-s` is reached.
    fn publish_records(&mut self, received_ns: u64) -> Result<bool, DriverError> {
        while let Some(r) = self.decoder.next_record() {
            let r = r?;
            if self.link.outage().is_some() {
                self.link.resumed(r.seq.saturating_sub(self.next_seq));
            }
            self.last_sample_ns = Some(received_ns);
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
            }
            if self.stop_after_ns.is_some_and(|s| r.t_ns - first >= s) {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// No sample for longer than `--paused-after-ms` with the device there: a pause.
    fn watch_silence(&mut self, now_ns: u64) {
        if self.link.outage().is_some() {
            return;
        }
        if let Some(t) = self.last_sample_ns
            && now_ns.saturating_sub(t) > self.paused_after.as_nanos() as u64
        {
            let after_t_s = Some(self.last_t_ns as f64 * 1e-9);
            self.link.pause(t, after_t_s, self.paused_after);
        }
    }

    /// Stopped during an outage: the samples the sensor sent since its last one (by the time
    /// at the nominal rate) are lost; the streams end after them, so the run counts them.
    fn stop_in_outage(&mut self) {
        if self.link.outage().is_none() {
            return;
        }
        let missed = match self.last_sample_ns {
            Some(t) => (mono_ns().saturating_sub(t) as f64 * 1e-9 * self.rate_hz).floor() as u64,
            None => 0,
        };
        self.next_seq += missed;
        self.last_t_ns += (missed as f64 / self.rate_hz * 1e9).round() as i64;
        self.link.stopped(missed);
    }
}

/// Runs the live driver on `link` (the stage and its publishers are up).
pub(super) fn run(
    stage: &Stage,
    outputs: &mut Outputs,
    link: Link,
    cli: &DriverCli,
) -> (Option<Summary>, Result<(), DriverError>) {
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
    let mut live = Live::new(stage, outputs, link, cli, restored.as_ref());
    let start = Instant::now();
    let result = match ready {
        Ok(()) => begin(&mut live, restored.is_some()).and_then(|()| live.stream()),
        Err(ReceiveError::Interrupted) => Ok(true),
        Err(e) => Err(DriverError::Setup(format!("waiting for consumers: {e}"))),
    };
    // Bytes still held at the end are input not read, not skipped: they are not counted.
    let counters = live.decoder.counters();
    live.write_report();
    let failed = result.is_err();
    let ended = live.outputs.end_all(live.next_seq, live.last_t_ns, failed);
    let terminated = matches!(result, Ok(true));
    stage.set_state(match (&result, terminated) {
        (Err(_), _) => StageState::Failed,
        (Ok(_), true) => StageState::Stopping,
        (Ok(_), false) => StageState::Finished,
    });
    let link = &live.link.stats;
    tracing::info!(
        frames = counters.frames,
        checksum_errors = counters.checksum_errors,
        resyncs = counters.resyncs,
        bytes_skipped = counters.bytes_skipped,
        gaps = counters.gaps,
        invalid = counters.invalid,
        device_lost = link.lost,
        pauses = link.paused,
        samples_lost_in_outages = link.samples_lost,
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

impl<'a> Live<'a> {
    /// The stream's state at the start: afresh, or where a predecessor's checkpoint stood.
    fn new(
        stage: &'a Stage,
        outputs: &'a mut Outputs,
        mut link: Link,
        cli: &'a DriverCli,
        restored: Option<&LiveState>,
    ) -> Self {
        let config = DecoderConfig {
            rate_hz: Some(cli.rate_hz),
            mount: cli.mount,
        };
        let decoder = match restored {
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
        if let Some(s) = restored {
            link.restore(s.link.clone());
        }
        Live {
            stage,
            outputs,
            link,
            decoder,
            cutter: restored.map_or(Cutter::new(cli.checkpoint_s), |s| s.cutter),
            next_seq: restored.map_or(0, |s| s.next_seq),
            last_t_ns: restored.map_or(0, |s| s.last_t_ns),
            first_t_ns: restored.and_then(|s| s.first_t_ns),
            stop_after_ns: cli.stop_after_s.map(|s| (s * 1e9).round() as i64),
            report: cli.input_report.as_deref(),
            last_report: Instant::now(),
            rate_hz: cli.rate_hz,
            paused_after: Duration::from_millis(cli.paused_after_ms),
            last_sample_ns: None,
        }
    }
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
