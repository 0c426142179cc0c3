//! `ins-health`: the health monitor of the INS.
//!
//! [`HealthMonitor`] is the whole logic, a plain struct fed with the samples it watches and
//! the receipt time (CLOCK_MONOTONIC ns, the clock every stage stamps its headers with), and
//! asked for a [`HealthStatus`] at any time with [`HealthMonitor::status`]. It watches
//!
//! - the raw IMU stream, as the calibration stage's heartbeats report it (the monitor does not
//!   read the samples themselves: it would be one more consumer of every sample), or sample by
//!   sample: samples seen, the rate over the last [`RATE_WINDOW`] sample times,
//!   gaps (samples flagged [`IMU_GAP_BEFORE`] count one each; a jump of `imu_seq` counts the
//!   number of missing samples), saturated or invalid samples, and whether it stopped (no
//!   sample for longer than the timeout, wall clock, after the first one and before its end
//!   of stream);
//! - the heartbeats of every stage, per [`StageId`] slot: a stage seen once is stale when its
//!   last heartbeat is older than the limit, unless it reported Finished (or is a tool, which
//!   comes and goes); any stage's
//!   `dropped` counter above zero is a problem;
//! - the end-to-end latency: as the navigation stage's heartbeat reports it (the driver's
//!   publishing of an IMU sample to the navigation's taking of the attitude sample from it,
//!   p50 and p99 over its last 1024 samples), or from solutions (receipt time −
//!   `origin_mono_ns`) over the last [`LATENCY_WINDOW`], against a limit.
//!
//! Level: [`HEALTH_FAULT`] when the IMU stopped (a replay's or a simulation's: a live sensor's
//! stopped stream is [`HEALTH_DEGRADED`], see [`HealthConfig::live`]) or a stage is stale,
//! [`HEALTH_DEGRADED`] for any other problem, else [`HEALTH_OK`]. Gap, status and drop problems are counted since the
//! start, so they stay raised once seen; latency follows the window.
//!
//! Nothing allocates per sample: the windows are fixed-size rings.
//!
//! ```
//! use ins_health::{HealthConfig, HealthMonitor};
//! use ins_messages::{PROBLEM_IMU_STOPPED, RawImu};
//!
//! let mut m = HealthMonitor::new(HealthConfig::default()); // IMU timeout 1 s
//! m.on_imu(&RawImu::default(), 0);
//! assert_eq!(m.status(1_000_000_000).problems & PROBLEM_IMU_STOPPED, 0);
//! assert_ne!(m.status(1_000_000_001).problems & PROBLEM_IMU_STOPPED, 0);
//! ```
//!
//! The stage process is in [`process`].

pub mod process;

use ins_messages::{
    HEADER_END_OF_STREAM, HEALTH_DEGRADED, HEALTH_FAULT, HEALTH_OK, HEALTH_STAGE_SLOTS, Header,
    HealthStatus, Heartbeat, IMU_GAP_BEFORE, IMU_INVALID, IMU_SATURATED, NavSolution,
    PROBLEM_DROPPED, PROBLEM_IMU_GAPS, PROBLEM_IMU_STATUS, PROBLEM_IMU_STOPPED, PROBLEM_LATENCY,
    PROBLEM_STAGE_STALE, RawImu, StageHealth, StageId, StageState,
};

/// IMU sample times kept for the rate estimate.
pub const RATE_WINDOW: usize = 256;
/// Navigation latencies kept for the percentiles.
pub const LATENCY_WINDOW: usize = 1024;

/// Limits of the monitor (all in ns).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HealthConfig {
    /// The IMU stream has stopped when no sample arrived for longer than this.
    pub imu_timeout_ns: u64,
    /// A stage is stale when its last heartbeat is older than this.
    pub stale_after_ns: u64,
    /// End-to-end latency (p99 over the window) above this is a problem; 0 disables the check.
    pub latency_limit_ns: u64,
    /// The source is a live sensor: a stopped stream is degraded, not a fault (its device may
    /// be away or paused; the driver waits for it and the run goes on).
    pub live: bool,
}

impl Default for HealthConfig {
    /// IMU timeout 1 s, stale after 1.5 s, latency limit 50 ms, not live.
    fn default() -> Self {
        HealthConfig {
            imu_timeout_ns: 1_000_000_000,
            stale_after_ns: 1_500_000_000,
            latency_limit_ns: 50_000_000,
            live: false,
        }
    }
}

/// A fixed-capacity ring of the last `N` values.
#[derive(Debug, Clone)]
struct Ring<T: Copy + Default, const N: usize> {
    values: [T; N],
    len: usize,
    next: usize,
}

impl<T: Copy + Default, const N: usize> Ring<T, N> {
    fn new() -> Self {
        Ring {
            values: [T::default(); N],
            len: 0,
            next: 0,
        }
    }

    fn push(&mut self, v: T) {
        self.values[self.next] = v;
        self.next = (self.next + 1) % N;
        self.len = (self.len + 1).min(N);
    }

    /// Oldest and newest values.
    fn ends(&self) -> Option<(T, T)> {
        if self.len == 0 {
            return None;
        }
        let newest = self.values[(self.next + N - 1) % N];
        let oldest = self.values[(self.next + N - self.len) % N];
        Some((oldest, newest))
    }

    fn as_slice(&self) -> &[T] {
        // Order does not matter to the callers (percentiles).
        &self.values[..self.len]
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    health: StageHealth,
    /// Publish time of the newest heartbeat seen.
    last_beat_ns: u64,
    /// How long its main thread had made no progress then [ns].
    unresponsive_ns: u64,
    /// Whether it was waiting on a full subscriber then.
    blocked: bool,
    /// When it was first seen running, as this process (a restarted stage starts again).
    running_since_ns: u64,
}

/// The health logic (see the crate docs).
#[derive(Debug, Clone)]
pub struct HealthMonitor {
    config: HealthConfig,
    last_imu: Header,
    imu_samples: u64,
    imu_gaps: u64,
    imu_bad_status: u64,
    next_imu_seq: Option<u64>,
    last_imu_receipt_ns: u64,
    imu_ended: bool,
    times: Ring<i64, RATE_WINDOW>,
    /// The `imu_seq` with each time of `times`, when fed by heartbeats.
    seqs: Ring<u64, RATE_WINDOW>,
    /// Whether the rate comes from heartbeats (`seqs`) rather than every sample.
    progress_rate: bool,
    /// The navigation stage's own latency percentiles, when it reports them.
    reported_latency: Option<(u64, u64)>,
    latencies: Ring<u64, LATENCY_WINDOW>,
    scratch: Vec<u64>,
    stages: [Slot; HEALTH_STAGE_SLOTS],
}

impl HealthMonitor {
    /// A monitor that has seen nothing.
    pub fn new(config: HealthConfig) -> Self {
        HealthMonitor {
            config,
            last_imu: Header::default(),
            imu_samples: 0,
            imu_gaps: 0,
            imu_bad_status: 0,
            next_imu_seq: None,
            last_imu_receipt_ns: 0,
            imu_ended: false,
            times: Ring::new(),
            seqs: Ring::new(),
            progress_rate: false,
            reported_latency: None,
            latencies: Ring::new(),
            scratch: Vec::with_capacity(LATENCY_WINDOW),
            stages: [Slot::default(); HEALTH_STAGE_SLOTS],
        }
    }

    /// The limits in use.
    pub fn config(&self) -> &HealthConfig {
        &self.config
    }

    /// Whether the IMU stream's end-of-stream sample was seen.
    pub fn imu_ended(&self) -> bool {
        self.imu_ended
    }

    /// A raw IMU sample (or its end of stream) received at `now_ns`.
    pub fn on_imu(&mut self, sample: &RawImu, now_ns: u64) {
        let h = &sample.header;
        if h.is_end_of_stream() {
            self.imu_ended = true;
            return;
        }
        self.imu_samples += 1;
        self.last_imu_receipt_ns = now_ns;
        self.last_imu = *h;
        match self.next_imu_seq {
            Some(expected) if h.imu_seq > expected => self.imu_gaps += h.imu_seq - expected,
            _ if sample.status & IMU_GAP_BEFORE != 0 => self.imu_gaps += 1,
            _ => {}
        }
        // A lower number is a restarted source: count on from it.
        self.next_imu_seq = Some(h.imu_seq + 1);
        if sample.status & (IMU_SATURATED | IMU_INVALID) != 0 {
            self.imu_bad_status += 1;
        }
        self.times.push(h.sensor_time_ns);
    }

    /// The raw IMU stream as the stage that takes it (calibration) reports it in its heartbeat:
    /// how far it is (`header.imu_seq`, the sample time), the gaps (flagged, and samples missing
    /// on the way to it) and the flagged samples; its end once it has finished. The same counts
    /// as [`HealthMonitor::on_imu`] for every sample, at the heartbeat's rate.
    pub fn on_imu_progress(&mut self, hb: &Heartbeat, now_ns: u64) {
        let h = hb.header;
        let finished = hb.state == StageState::Finished as u32;
        if hb.received == 0 {
            return;
        }
        let seen = if finished { h.imu_seq } else { h.imu_seq + 1 };
        if seen > self.imu_samples || self.imu_samples == 0 {
            self.last_imu_receipt_ns = now_ns;
            self.times.push(h.sensor_time_ns);
            self.seqs.push(h.imu_seq);
        }
        self.imu_samples = self.imu_samples.max(seen);
        self.last_imu = Header {
            imu_seq: h.imu_seq.saturating_sub(u64::from(finished)),
            ..h
        };
        self.imu_gaps = self.imu_gaps.max(hb.imu_gaps + hb.lost_hop);
        self.imu_bad_status = self.imu_bad_status.max(hb.imu_bad_status);
        self.imu_ended |= finished;
        self.progress_rate = true;
    }

    /// A heartbeat received at `now_ns`; its age counts from its publish time. The IMU stream's
    /// figures come with the calibration stage's ([`HealthMonitor::on_imu_progress`]), the
    /// end-to-end latency with the navigation stage's.
    pub fn on_heartbeat(&mut self, hb: &Heartbeat, now_ns: u64) {
        match StageId::from_wire(hb.header.stage) {
            Some(StageId::Calibration) => self.on_imu_progress(hb, now_ns),
            Some(StageId::Navigation) if hb.latency_p99_ns > 0 => {
                self.reported_latency = Some((hb.latency_p50_ns, hb.latency_p99_ns));
            }
            _ => {}
        }
        let Some(slot) = self.stages.get_mut(usize::from(hb.header.stage)) else {
            return;
        };
        let beat_ns = if hb.header.publish_mono_ns > 0 {
            hb.header.publish_mono_ns
        } else {
            now_ns
        };
        // History may deliver older beats after newer ones; keep the newest.
        if slot.health.seen != 0 && beat_ns < slot.last_beat_ns {
            return;
        }
        let running = hb.state == StageState::Running as u32;
        if running && (slot.health.state != StageState::Running as u32 || slot.health.pid != hb.pid)
        {
            slot.running_since_ns = now_ns;
        }
        slot.last_beat_ns = beat_ns;
        slot.unresponsive_ns = hb.unresponsive_ms.saturating_mul(1_000_000);
        slot.blocked = hb.blocked_ms > 0;
        let s = &mut slot.health;
        s.seen = 1;
        s.state = hb.state;
        s.pid = hb.pid;
        s.proc_mean_ns = hb.proc_mean_ns;
        s.proc_max_ns = hb.proc_max_ns;
        // Deliveries given up and samples lost at the stage.
        s.dropped = hb.dropped + hb.lost_hop + hb.lost_excluded;
        s.errors = hb.errors;
    }

    /// A navigation solution received at `now_ns`.
    pub fn on_navigation(&mut self, solution: &NavSolution, now_ns: u64) {
        let h = &solution.header;
        if h.is_end_of_stream() || h.origin_mono_ns == 0 {
            return;
        }
        self.latencies.push(now_ns.saturating_sub(h.origin_mono_ns));
    }

    /// The health at `now_ns`.
    pub fn status(&mut self, now_ns: u64) -> HealthStatus {
        let mut problems = 0;
        // The stream has stopped when no sample came for the timeout while the driver is alive
        // and not held back: a driver waiting on a full consumer (back-pressure) or a silent or
        // hung one (found stale below, and restarted by the supervisor) is not a stopped sensor.
        let driver = &self.stages[StageId::Driver as usize];
        let driver_free = driver.health.seen == 0
            || (now_ns.saturating_sub(driver.last_beat_ns) <= self.config.stale_after_ns
                && driver.unresponsive_ns <= self.config.stale_after_ns
                && !driver.blocked
                // A restarted driver waiting for its consumers is not streaming yet.
                && driver.health.state == StageState::Running as u32);
        // Silence counts from the last sample, or from when a (restarted) driver began to run.
        let quiet_since = self.last_imu_receipt_ns.max(driver.running_since_ns);
        if self.imu_samples > 0
            && !self.imu_ended
            && driver_free
            && now_ns.saturating_sub(quiet_since) > self.config.imu_timeout_ns
        {
            problems |= PROBLEM_IMU_STOPPED;
        }
        let mut stages = [StageHealth::default(); HEALTH_STAGE_SLOTS];
        for (i, (out, slot)) in stages.iter_mut().zip(&self.stages).enumerate() {
            *out = slot.health;
            if slot.health.seen == 0 {
                continue;
            }
            let age = now_ns.saturating_sub(slot.last_beat_ns);
            out.heartbeat_age_ns = age;
            // A tool (`ins status`, `ins echo`, a test's watcher) comes and goes: one that
            // quit is not a stage that died.
            let finished =
                slot.health.state == StageState::Finished as u32 || i == StageId::Tool as usize;
            // Silent, or beating while its main thread makes no progress (not back-pressure:
            // a stage waiting on a full subscriber is not unresponsive).
            let hung = slot.unresponsive_ns > self.config.stale_after_ns;
            if (age > self.config.stale_after_ns || hung) && !finished {
                out.stale = 1;
                problems |= PROBLEM_STAGE_STALE;
            }
            if slot.health.dropped > 0 {
                problems |= PROBLEM_DROPPED;
            }
        }
        if self.imu_gaps > 0 {
            problems |= PROBLEM_IMU_GAPS;
        }
        if self.imu_bad_status > 0 {
            problems |= PROBLEM_IMU_STATUS;
        }
        let (p50, p99) = self.latency_percentiles();
        if self.config.latency_limit_ns > 0 && p99 > self.config.latency_limit_ns {
            problems |= PROBLEM_LATENCY;
        }
        // A live sensor's stream that stopped (its device away or paused) is waited for.
        let fatal = match self.config.live {
            false => PROBLEM_IMU_STOPPED | PROBLEM_STAGE_STALE,
            true => PROBLEM_STAGE_STALE,
        };
        let level = if problems & fatal != 0 {
            HEALTH_FAULT
        } else if problems != 0 {
            HEALTH_DEGRADED
        } else {
            HEALTH_OK
        };
        HealthStatus {
            header: Header {
                imu_seq: self.last_imu.imu_seq,
                sensor_time_ns: self.last_imu.sensor_time_ns,
                origin_mono_ns: self.last_imu.origin_mono_ns,
                ..Header::default()
            },
            level,
            problems,
            imu_rate_hz: self.imu_rate_hz(),
            imu_samples: self.imu_samples,
            imu_gaps: self.imu_gaps,
            imu_bad_status: self.imu_bad_status,
            latency_p50_ns: p50,
            latency_p99_ns: p99,
            stages,
        }
    }

    /// The last status, flagged end of stream (`imu_seq` one past the last IMU sample).
    pub fn end_of_stream_status(&mut self, now_ns: u64) -> HealthStatus {
        let mut s = self.status(now_ns);
        s.header.flags = HEADER_END_OF_STREAM;
        if self.imu_samples > 0 {
            s.header.imu_seq += 1;
        }
        s
    }

    /// Sample rate from the sample times of the window [Hz]; 0 with fewer than two samples.
    fn imu_rate_hz(&self) -> f64 {
        if self.progress_rate {
            return match (self.times.ends(), self.seqs.ends()) {
                (Some((t0, t1)), Some((s0, s1))) if t1 > t0 && s1 > s0 => {
                    (s1 - s0) as f64 / ((t1 - t0) as f64 * 1e-9)
                }
                _ => 0.0,
            };
        }
        match self.times.ends() {
            Some((oldest, newest)) if self.times.len >= 2 && newest > oldest => {
                (self.times.len - 1) as f64 / ((newest - oldest) as f64 * 1e-9)
            }
            _ => 0.0,
        }
    }

    /// Nearest-rank p50 and p99 of the latency window; zeros when empty.
    fn latency_percentiles(&mut self) -> (u64, u64) {
        if let Some(l) = self.reported_latency {
            return l;
        }
        let n = self.latencies.len;
        if n == 0 {
            return (0, 0);
        }
        self.scratch.clear();
        self.scratch.extend_from_slice(self.latencies.as_slice());
        let rank = |p: f64| ((p * n as f64).ceil() as usize).clamp(1, n) - 1;
        let p50 = *self.scratch.select_nth_unstable(rank(0.50)).1;
        let p99 = *self.scratch.select_nth_unstable(rank(0.99)).1;
        (p50, p99)
    }
}

/// The slot of a stage in [`HealthStatus::stages`].
pub fn slot(stage: StageId) -> usize {
    stage as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn imu(seq: u64, t_ns: i64, status: u32) -> RawImu {
        RawImu {
            header: Header {
                imu_seq: seq,
                sensor_time_ns: t_ns,
                ..Header::default()
            },
            status,
            ..RawImu::default()
        }
    }

    fn beat(stage: StageId, publish_ns: u64, state: StageState) -> Heartbeat {
        let mut hb = Heartbeat {
            state: state as u32,
            pid: 4242,
            ..Heartbeat::default()
        };
        hb.header.stage = stage as u16;
        hb.header.publish_mono_ns = publish_ns;
        hb
    }

    fn config() -> HealthConfig {
        HealthConfig {
            imu_timeout_ns: 1000 * MS,
            stale_after_ns: 1500 * MS,
            latency_limit_ns: 10 * MS,
            live: false,
        }
    }

    #[test]
    fn nothing_seen_is_ok() {
        let mut m = HealthMonitor::new(config());
        let s = m.status(10_000 * MS);
        assert_eq!((s.level, s.problems), (HEALTH_OK, 0));
        assert_eq!(s.imu_rate_hz, 0.0);
    }

    #[test]
    fn stage_becomes_stale_exactly_after_the_limit() {
        let mut m = HealthMonitor::new(config());
        let t0 = 5_000 * MS;
        m.on_heartbeat(&beat(StageId::Calibration, t0, StageState::Running), t0 + 1);
        let s = m.status(t0 + 1500 * MS);
        let cal = s.stages[slot(StageId::Calibration)];
        assert_eq!((cal.seen, cal.stale, cal.pid), (1, 0, 4242));
        assert_eq!(cal.heartbeat_age_ns, 1500 * MS);
        assert_eq!(s.problems & PROBLEM_STAGE_STALE, 0);
        let s = m.status(t0 + 1500 * MS + 1);
        assert_eq!(s.stages[slot(StageId::Calibration)].stale, 1);
        assert_ne!(s.problems & PROBLEM_STAGE_STALE, 0);
        assert_eq!(s.level, HEALTH_FAULT);
        // Unseen stages are never stale.
        assert_eq!(s.stages[slot(StageId::Navigation)].seen, 0);
        assert_eq!(s.stages[slot(StageId::Navigation)].stale, 0);
        // A new beat makes it fresh again; an older beat (history) does not move it back.
        m.on_heartbeat(
            &beat(StageId::Calibration, t0 + 2000 * MS, StageState::Running),
            0,
        );
        m.on_heartbeat(
            &beat(StageId::Calibration, t0 + 100 * MS, StageState::Running),
            0,
        );
        let s = m.status(t0 + 2100 * MS);
        assert_eq!(
            s.stages[slot(StageId::Calibration)].heartbeat_age_ns,
            100 * MS
        );
        assert_eq!(s.level, HEALTH_OK);
    }

    #[test]
    fn finished_stage_is_not_stale() {
        let mut m = HealthMonitor::new(config());
        m.on_heartbeat(&beat(StageId::Driver, MS, StageState::Finished), MS);
        let s = m.status(100_000 * MS);
        assert_eq!(s.stages[slot(StageId::Driver)].stale, 0);
        assert_eq!(s.level, HEALTH_OK);
        // Nor a tool that quit.
        m.on_heartbeat(&beat(StageId::Tool, MS, StageState::Running), MS);
        let s = m.status(100_000 * MS);
        assert_eq!(s.stages[slot(StageId::Tool)].stale, 0);
        assert_eq!(s.level, HEALTH_OK);
    }

    #[test]
    fn imu_stops_after_the_timeout_but_not_after_its_end() {
        let mut m = HealthMonitor::new(config());
        // Before the first sample, silence is not a stop.
        assert_eq!(m.status(100_000 * MS).problems, 0);
        m.on_imu(&imu(0, 10 * MS as i64, 0), 200 * MS);
        assert_eq!(m.status(1200 * MS).problems & PROBLEM_IMU_STOPPED, 0);
        let s = m.status(1200 * MS + 1);
        assert_ne!(s.problems & PROBLEM_IMU_STOPPED, 0);
        assert_eq!(s.level, HEALTH_FAULT);
        let mut eos = imu(1, 0, 0);
        eos.header.flags = HEADER_END_OF_STREAM;
        m.on_imu(&eos, 1300 * MS);
        assert!(m.imu_ended());
        let s = m.end_of_stream_status(5000 * MS);
        assert_eq!(s.problems & PROBLEM_IMU_STOPPED, 0);
        assert!(s.header.is_end_of_stream());
        assert_eq!(s.header.imu_seq, 1);
        assert_eq!(s.imu_samples, 1);
    }

    #[test]
    fn a_live_stream_that_stops_is_degraded_and_recovers_when_samples_flow_again() {
        let mut m = HealthMonitor::new(HealthConfig {
            live: true,
            ..config()
        });
        let mut driver = beat(StageId::Driver, 0, StageState::Running);
        m.on_heartbeat(&driver, 0);
        m.on_imu(&imu(0, 10 * MS as i64, 0), 200 * MS);
        driver.header.publish_mono_ns = 1300 * MS;
        m.on_heartbeat(&driver, 1300 * MS);
        let s = m.status(1300 * MS);
        assert_ne!(s.problems & PROBLEM_IMU_STOPPED, 0);
        assert_eq!(s.level, HEALTH_DEGRADED);
        // Samples again (no gap: the sensor paused): ok.
        m.on_imu(&imu(1, 20 * MS as i64, 0), 1400 * MS);
        let s = m.status(1400 * MS);
        assert_eq!((s.level, s.problems), (HEALTH_OK, 0));
        // A stale stage is still a fault.
        let s = m.status(5000 * MS);
        assert_eq!(s.level, HEALTH_FAULT);
    }

    #[test]
    fn a_sequence_jump_counts_the_missing_samples() {
        let mut m = HealthMonitor::new(config());
        for seq in [0, 1, 2, 7, 8] {
            m.on_imu(&imu(seq, seq as i64 * 10 * MS as i64, 0), 0);
        }
        let s = m.status(0);
        assert_eq!(s.imu_gaps, 4); // 3, 4, 5, 6
        assert_ne!(s.problems & PROBLEM_IMU_GAPS, 0);
        assert_eq!(s.level, HEALTH_DEGRADED);
        // A flagged sample without a jump counts one; a flagged jump is not counted twice.
        m.on_imu(&imu(9, 90 * MS as i64, IMU_GAP_BEFORE), 0);
        m.on_imu(&imu(12, 120 * MS as i64, IMU_GAP_BEFORE), 0);
        assert_eq!(m.status(0).imu_gaps, 4 + 1 + 2);
        assert_eq!(m.status(0).header.imu_seq, 12);
    }

    #[test]
    fn saturated_and_invalid_samples_are_counted() {
        let mut m = HealthMonitor::new(config());
        m.on_imu(&imu(0, 1, IMU_SATURATED), 0);
        m.on_imu(&imu(1, 2, 0), 0);
        m.on_imu(&imu(2, 3, IMU_INVALID | IMU_SATURATED), 0);
        let s = m.status(0);
        assert_eq!(s.imu_bad_status, 2);
        assert_eq!(s.problems, PROBLEM_IMU_STATUS);
        assert_eq!(s.level, HEALTH_DEGRADED);
    }

    #[test]
    fn rate_follows_the_sample_times_of_the_last_window() {
        let mut m = HealthMonitor::new(config());
        // 1000 samples at 100 Hz, then a window's worth at 200 Hz.
        let mut t: i64 = 0;
        for seq in 0..1000u64 {
            t += 10_000_000;
            m.on_imu(&imu(seq, t, 0), 0);
        }
        assert!((m.status(0).imu_rate_hz - 100.0).abs() < 1e-9);
        for seq in 1000..1000 + RATE_WINDOW as u64 {
            t += 5_000_000;
            m.on_imu(&imu(seq, t, 0), 0);
        }
        assert!((m.status(0).imu_rate_hz - 200.0).abs() < 1e-9);
    }

    #[test]
    fn dropped_in_any_heartbeat_is_a_problem() {
        let mut m = HealthMonitor::new(config());
        let mut hb = beat(StageId::Attitude, MS, StageState::Running);
        hb.dropped = 3;
        m.on_heartbeat(&hb, MS);
        let s = m.status(2 * MS);
        assert_eq!(s.problems, PROBLEM_DROPPED);
        assert_eq!(s.stages[slot(StageId::Attitude)].dropped, 3);
    }

    #[test]
    fn the_imu_stream_from_the_calibration_stage_heartbeats() {
        let mut m = HealthMonitor::new(config());
        let cal = |seq: u64, t_ms: i64, state: StageState, gaps: u64, hop: u64| {
            let mut hb = beat(StageId::Calibration, 0, state);
            hb.header.imu_seq = seq;
            hb.header.sensor_time_ns = t_ms * MS as i64;
            hb.received = seq + 1;
            hb.imu_gaps = gaps;
            hb.lost_hop = hop;
            hb.imu_bad_status = 1;
            hb
        };
        // 200 Hz: 20 samples per 100 ms of sample time.
        m.on_heartbeat(&cal(99, 500, StageState::Running, 0, 0), 100 * MS);
        m.on_heartbeat(&cal(119, 600, StageState::Running, 2, 1), 200 * MS);
        let s = m.status(300 * MS);
        assert_eq!(s.imu_samples, 120);
        assert!((s.imu_rate_hz - 200.0).abs() < 1e-9, "{}", s.imu_rate_hz);
        assert_eq!((s.imu_gaps, s.imu_bad_status), (3, 1));
        // No progress for the timeout: stopped.
        assert_eq!(m.status(1200 * MS).problems & PROBLEM_IMU_STOPPED, 0);
        assert_ne!(m.status(1200 * MS + 1).problems & PROBLEM_IMU_STOPPED, 0);
        // The stage finished: the stream ended at its end-of-stream sample (one past the last).
        m.on_heartbeat(&cal(200, 1000, StageState::Finished, 2, 1), 1300 * MS);
        assert!(m.imu_ended());
        let s = m.end_of_stream_status(9000 * MS);
        assert_eq!((s.imu_samples, s.header.imu_seq), (200, 200));
        assert_eq!(s.problems & PROBLEM_IMU_STOPPED, 0);
        // The navigation stage's latency percentiles.
        let mut nav = beat(StageId::Navigation, 0, StageState::Running);
        nav.latency_p50_ns = 2 * MS;
        nav.latency_p99_ns = 30 * MS;
        m.on_heartbeat(&nav, 0);
        let s = m.status(9000 * MS);
        assert_eq!((s.latency_p50_ns, s.latency_p99_ns), (2 * MS, 30 * MS));
        assert_ne!(s.problems & PROBLEM_LATENCY, 0);
    }

    #[test]
    fn latency_percentiles_over_the_window() {
        let mut m = HealthMonitor::new(config());
        // Latencies 1..=100 ms: nearest-rank p50 = 50 ms, p99 = 99 ms.
        for i in 1..=100u64 {
            let mut nav = NavSolution::default();
            nav.header.origin_mono_ns = 1_000 * MS;
            m.on_navigation(&nav, 1_000 * MS + i * MS);
        }
        let s = m.status(2_000 * MS);
        assert_eq!(s.latency_p50_ns, 50 * MS);
        assert_eq!(s.latency_p99_ns, 99 * MS);
        assert_ne!(s.problems & PROBLEM_LATENCY, 0);
        // The window forgets: a full window of 1 ms latencies clears the problem.
        for _ in 0..LATENCY_WINDOW {
            let mut nav = NavSolution::default();
            nav.header.origin_mono_ns = 3_000 * MS;
            m.on_navigation(&nav, 3_001 * MS);
        }
        let s = m.status(4_000 * MS);
        assert_eq!((s.latency_p50_ns, s.latency_p99_ns), (MS, MS));
        assert_eq!(s.problems, 0);
    }
}
