//! The publishing loop: pacing, interleaving of the height aiding, wake-ups of the
//! subscribers, heartbeats and termination, and the end of the run.

use std::time::{Duration, Instant};

use ins_messages::{HEADER_CUT, Header, HeightAiding, StageState};
use ins_runtime::{ReceiveError, Stage, mono_ns};

use super::outputs::Outputs;
use super::recovery::{Cutter, DriverState, STATE_FORMAT};
use super::summary::{Progress, Summary};
use super::wire::{raw_imu, truth_sample};
use super::{DriverCli, DriverError, OnError, setup};
use crate::error::ReplayReport;
use crate::pacer::{Pace, Pacer};
use crate::recorded::{AidingInput, AidingSample};
use crate::source::Source;
use crate::truth::TruthCsvWriter;

/// Samples between checks of the heartbeat, termination and progress when not pacing.
const CHECK_EVERY: u64 = 256;
/// Samples published between wake-ups of the subscribers when not pacing: far fewer than a
/// subscriber buffer (512), so a consumer is always woken before its queue fills.
const WAKE_EVERY: u32 = 64;
/// Longest single sleep of the pacing, so termination and heartbeats stay timely.
const SLEEP_SLICE: Duration = Duration::from_millis(100);

/// How the stream ended without an error.
enum End {
    Done,
    Terminated,
}

/// The state of a run: the inputs, the outputs and where the stream is.
pub(super) struct Driver<'a> {
    stage: &'a Stage,
    outputs: &'a mut Outputs,
    source: Source,
    baro: Option<AidingInput>,
    baro_report: ReplayReport,
    pending_baro: Option<AidingSample>,
    baro_sigma: f64,
    truth_csv: Option<TruthCsvWriter<std::io::BufWriter<std::fs::File>>>,
    pacer: Pacer,
    paced: bool,
    skip: bool,
    next_seq: u64,
    last_t_ns: i64,
    logged_baro_skip: bool,
    cutter: Cutter,
    /// The state to resume from (a restarted driver).
    restored: Option<DriverState>,
    /// The GNSS fixes (`--gnss`).
    gnss: Option<super::gnss::GnssFeed>,
}

impl<'a> Driver<'a> {
    /// A driver of `source` (and `baro`) onto `outputs`, set up as `cli` asks; the pacing is
    /// already validated.
    pub(super) fn new(
        stage: &'a Stage,
        outputs: &'a mut Outputs,
        source: Source,
        baro: Option<AidingInput>,
        truth_csv: Option<TruthCsvWriter<std::io::BufWriter<std::fs::File>>>,
        cli: &DriverCli,
    ) -> Self {
        Driver {
            stage,
            outputs,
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
            cutter: Cutter::new(cli.checkpoint_s),
            restored: None,
            gnss: None,
        }
    }

    /// Takes the GNSS fixes to interleave (`--gnss`).
    pub(super) fn set_gnss(&mut self, gnss: Option<super::gnss::GnssFeed>) {
        self.gnss = gnss;
    }

    /// Publishes the fixes earlier than `t_ns` (all with `None`), and ends the GNSS stream
    /// when they are exhausted (at once without `--gnss`).
    fn publish_gnss_before(&mut self, t_ns: Option<i64>) -> Result<(), DriverError> {
        let Some(feed) = self.gnss.as_mut() else {
            return self.outputs.end_gnss(self.next_seq, self.last_t_ns, false);
        };
        let mut any = false;
        while let Some(fix) = feed.take_before(t_ns, self.next_seq)? {
            self.outputs
                .gnss
                .publish(fix)
                .map_err(|e| setup("GNSS")(&e))?;
            any = true;
        }
        let prev = (self.next_seq > 0).then_some(self.last_t_ns);
        if let Some(mark) = t_ns
            .filter(|_| !any && self.outputs.gnss_open)
            .and_then(|t| feed.mark(t, prev, self.next_seq))
        {
            self.outputs
                .gnss
                .publish(mark)
                .map_err(|e| setup("GNSS")(&e))?;
        }
        if feed.is_exhausted() {
            self.outputs
                .end_gnss(self.next_seq, self.last_t_ns, false)?;
        }
        Ok(())
    }

    /// Reads the fixes a predecessor published up to `t_ns` again, without publishing.
    fn skip_gnss_before(&mut self, t_ns: i64) -> Result<(), DriverError> {
        if let Some(feed) = self.gnss.as_mut() {
            while feed.take_before(Some(t_ns), 0)?.is_some() {}
        }
        Ok(())
    }

    /// Resumes where a predecessor stopped: the source is read up to that point again when
    /// streaming starts, without publishing.
    pub(super) fn resume_from(&mut self, state: DriverState) {
        self.restored = Some(state);
    }

    /// The checkpoint state now.
    fn state(&self) -> DriverState {
        DriverState {
            next_seq: self.next_seq,
            last_t_ns: self.last_t_ns,
            cutter: self.cutter,
            truth_count: self.outputs.truth_count,
            aiding_count: self.outputs.aiding_count,
            truth_open: self.outputs.truth_open,
            aiding_open: self.outputs.aiding_open(),
            gnss: self.gnss.as_ref().map(|g| g.counts).unwrap_or_default(),
            gnss_open: self.outputs.gnss_open,
            pace_anchor: self.pacer.anchor_mono(),
        }
    }

    fn checkpoint(&self) -> Result<(), DriverError> {
        self.stage
            .checkpoint_source(self.next_seq, self.last_t_ns, STATE_FORMAT, &self.state())
            .map_err(|e| setup("checkpoint")(&e))
    }

    /// Reads the source (and the height file) up to where the predecessor stopped, writing
    /// the truth file again, without publishing.
    fn fast_forward(&mut self, state: DriverState) -> Result<(), DriverError> {
        for k in 0..state.next_seq {
            if k.is_multiple_of(CHECK_EVERY) {
                self.stage.tick();
            }
            let Some(item) = self.source.next_sample() else {
                return Err(DriverError::Setup(format!(
                    "the checkpoint is at sample {} but the source ends at {k}",
                    state.next_seq
                )));
            };
            let (record, truth) = item?;
            while self.pending_baro.is_some_and(|b| b.t_ns < record.t_ns) {
                self.pending_baro = self.pull_baro()?;
            }
            self.skip_gnss_before(record.t_ns)?;
            if let (Some(w), Some(t)) = (self.truth_csv.as_mut(), truth) {
                w.write(&t)
                    .map_err(|e| setup("writing the truth file")(&e))?;
            }
        }
        self.next_seq = state.next_seq;
        self.last_t_ns = state.last_t_ns;
        self.cutter = state.cutter;
        self.outputs.truth_count = state.truth_count;
        self.outputs.aiding_count = state.aiding_count;
        self.outputs.truth_open = state.truth_open;
        self.outputs.set_aiding_open(state.aiding_open);
        self.outputs.gnss_open = state.gnss_open;
        if let Some(g) = self.gnss.as_mut() {
            g.counts = state.gnss;
        }
        self.pacer.set_anchor_mono(state.pace_anchor);
        tracing::info!(
            next_seq = self.next_seq,
            "resumed at sample {}",
            self.next_seq
        );
        Ok(())
    }

    /// Streams (once the consumers are ready), ends the streams, and reports.
    pub(super) fn finish(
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
        // After bad input the streams end (what was published stays valid); after a failure
        // of the shared memory they stay open: a restarted driver continues them.
        let ended = match &result {
            Err(DriverError::Setup(_)) => Ok(()),
            _ => self.outputs.end_all(self.next_seq, self.last_t_ns, failed),
        };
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
        if self.stage.state() == StageState::Finished {
            // The streams and their resend history stay for a consumer restarted now.
            self.stage.linger();
        }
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
    fn pull_baro(&mut self) -> Result<Option<AidingSample>, DriverError> {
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
                sigma: b.sigma.unwrap_or(self.baro_sigma),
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
        self.pending_baro = self.pull_baro()?;
        if let Some(state) = self.restored.take() {
            self.fast_forward(state)?;
        } else {
            // Streams with nothing to carry end now, so no consumer waits on them.
            if matches!(self.source, Source::Replay(_)) {
                self.outputs.end_truth(0, 0, false)?;
            }
            if self.pending_baro.is_none() {
                self.outputs.end_aiding(0, 0, false)?;
            }
            if self.gnss.as_ref().is_none_or(|g| g.is_exhausted()) {
                self.outputs.end_gnss(0, 0, false)?;
            }
            // A successor always finds a checkpoint, even of nothing published yet.
            self.checkpoint()?;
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
            self.publish_gnss_before(Some(record.t_ns))?;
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
            let mut raw = raw_imu(&record, mono_ns());
            let cut = self.cutter.is_cut(record.t_ns);
            if cut {
                raw.header.flags |= HEADER_CUT;
            }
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
            if cut {
                self.checkpoint()?;
            }
        }
        self.wake(&mut unwoken, &mut truth_unwoken)?;
        self.publish_baro_before(None)?;
        self.publish_gnss_before(None)?;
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
