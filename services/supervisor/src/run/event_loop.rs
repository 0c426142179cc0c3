//! The supervisor's event loop: one wake-up takes what every input holds and hands it to the
//! part that deals with it, in the order of the protocol (README "Processes and services").

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

use ins_messages::{
    ALIGN_CHECKPOINT, AlignmentState, HEADER_CUT, HEADER_STREAM_ERROR, HealthStatus, Heartbeat,
    Mode, ModeCommand, NavSolution, StageState,
};
use ins_runtime::Flow;

use super::persist::{CutStore, Pod, Snapshot};
use super::ports::Ports;
use crate::accounting::Accounting;
use crate::checkpoints::CheckpointKeeper;
use crate::commander::Commander;
use crate::janitor::Janitor;
use crate::launch::LaunchPlan;
use crate::notify::{Notifier, Observed};
use crate::output::{SolutionWriter, alignment_row, nav_row};
use crate::process::{ChildEvent, Children};
use crate::reactions::{HealthReactions, Reaction};
use crate::recovery_time::RecoveryTimer;
use crate::sequencer::Sequencer;
use crate::summary::{RunRecord, StageRecord};
use crate::traces::Traces;
use crate::truth::TruthKeeper;
use crate::watch::HeartbeatWatch;

/// A run whose stages deliver nothing for this long after the driver ended has stalled.
const STALL_LIMIT: Duration = Duration::from_secs(10);
/// After the data ended, longest wait for the stages to exit on their own.
const FINISH_LIMIT: Duration = Duration::from_secs(5);
/// Period of the progress line on a terminal.
const PROGRESS_PERIOD: Duration = Duration::from_millis(500);
/// With no alignment report for this long after an answer, the answer is published again (a
/// command dropped at a full queue must not stall the alignment).
const ANSWER_AGAIN_AFTER: Duration = Duration::from_secs(1);
/// Period of the supervisor's housekeeping (liveness, exits, restarts, clean-up).
const HOUSEKEEPING_PERIOD: Duration = Duration::from_millis(10);
/// A restarted stage that has not sent its first heartbeat `stale_after_ms` plus this long
/// after its start is taken for dead (its start-up: exec, node, services, restore).
const SUCCESSOR_FIRST_BEAT_GRACE: Duration = Duration::from_secs(2);
/// A successor that is not ready after this long: its predecessor's node is cleaned anyway.
const SUCCESSOR_READY_LIMIT: Duration = Duration::from_secs(10);

type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// How far the alignment has come.
#[derive(Debug, Default)]
struct AlignmentProgress {
    last_checkpoint: Option<AlignmentState>,
    navigate_report: Option<AlignmentState>,
    done: bool,
    /// The last report taken.
    last_seq: Option<u64>,
    /// The answer to every checkpoint report, by its sample, for a restarted alignment that
    /// repeats a report.
    answers: BTreeMap<u64, ModeCommand>,
}

/// Counts of a stage's incarnations that ended without handing them on in a checkpoint.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Carried {
    /// Samples not delivered to it.
    pub lost_hop: u64,
    /// Samples it excluded.
    pub lost_excluded: u64,
    /// Deliveries its publishers gave up.
    pub dropped: u64,
}

/// How far the navigation has come.
#[derive(Debug, Default)]
struct NavigationProgress {
    /// First sample navigated (known once Navigate is commanded).
    start: Option<u64>,
    /// The Navigate command, for a restarted attitude or navigation stage.
    command: Option<ModeCommand>,
    first: Option<NavSolution>,
    last: Option<NavSolution>,
    done: bool,
}

/// The parts of a running supervisor.
pub struct Supervisor<'a> {
    plan: &'a LaunchPlan,
    domain: &'a ins_runtime::Domain,
    commander: Commander<'a>,
    /// The stage processes.
    pub children: Children,
    writer: SolutionWriter,
    sequencer: Sequencer,
    alignment: AlignmentProgress,
    navigation: NavigationProgress,
    truth: TruthKeeper,
    watch: HeartbeatWatch,
    health: HealthReactions,
    keeper: CheckpointKeeper,
    /// The persisted cuts (with an output folder).
    cuts: Option<CutStore>,
    /// Whether the run aligns (else it navigates from sample 0).
    plan_aligns: bool,
    /// The last command published, the mode in force.
    last_command: Option<ModeCommand>,
    /// When the last alignment report came.
    last_report_at: Instant,
    /// When the housekeeping last ran.
    last_housekeeping: Instant,
    janitor: Option<Janitor>,
    accounting: Accounting,
    /// How long the output paused for each death of a stage.
    recovery: RecoveryTimer,
    /// Successors started, by stage: pid, when; their predecessor's node is cleaned once they
    /// are ready.
    successors: BTreeMap<String, (u32, Instant)>,
    /// Counts of dead incarnations not carried by a checkpoint, by stage.
    carried: BTreeMap<String, Carried>,
    /// Stages whose waiting on a full subscriber was reported.
    blocked_reported: BTreeMap<String, bool>,
    /// Consumers of each stage's outputs, for a successor's `--consumers`.
    consumers: BTreeMap<String, Vec<String>>,
    /// The fault that ends the run.
    pub fault: Option<String>,
    stream_error: bool,
    /// The first error writing the outputs.
    pub write_error: Option<String>,
    started: Instant,
    last_data_at: Instant,
    done_at: Option<Instant>,
    progress: Option<Instant>,
    /// Solutions after a bridged gap, and the samples missing before them.
    bridged: (u64, u64),
    /// systemd notifications (with `NOTIFY_SOCKET`).
    notifier: Notifier,
    /// The derived channels of `ins run --record`.
    pub tap: Option<crate::recording::Tap>,
    /// The progress bar on a terminal.
    bar: crate::progress::Progress,
    /// The last sample taken (alignment report or solution).
    last_seq: u64,
    /// When the Navigate command was last published while no solution had come.
    navigate_sent_at: Option<Instant>,
    /// alignment.csv, truth.csv, health.csv (with an output folder).
    traces: Option<Traces>,
}

impl<'a> Supervisor<'a> {
    /// The supervisor of started stages. `navigate`: the Navigate command from sample 0 when
    /// the alignment is skipped (else the run starts with the alignment).
    pub fn new(
        plan: &'a LaunchPlan,
        domain: &'a ins_runtime::Domain,
        commander: Commander<'a>,
        children: Children,
        writer: SolutionWriter,
        keeper: CheckpointKeeper,
        navigate: Option<ModeCommand>,
    ) -> Self {
        let aligning = navigate.is_none();
        let last_command = navigate;
        let now = Instant::now();
        let active: Vec<String> = children.iter().map(|c| c.plan.name.clone()).collect();
        Supervisor {
            plan,
            domain,
            commander,
            children,
            writer,
            sequencer: Sequencer::new(plan.mode_plan.clone()),
            alignment: AlignmentProgress {
                done: !aligning,
                ..AlignmentProgress::default()
            },
            navigation: NavigationProgress {
                start: (!aligning).then_some(0),
                command: navigate,
                ..NavigationProgress::default()
            },
            truth: TruthKeeper::default(),
            watch: HeartbeatWatch::new(Duration::from_millis(plan.runtime.stale_after_ms)),
            health: HealthReactions::default(),
            cuts: plan
                .output_dir
                .as_ref()
                .map(|_| CutStore::new(keeper.dir())),
            keeper,
            plan_aligns: aligning,
            last_command,
            last_report_at: now,
            last_housekeeping: now,
            janitor: Some(Janitor::start(domain)),
            accounting: Accounting::default(),
            recovery: RecoveryTimer::default(),
            successors: BTreeMap::new(),
            carried: BTreeMap::new(),
            blocked_reported: BTreeMap::new(),
            consumers: consumers_of(plan, &active),
            fault: None,
            stream_error: false,
            write_error: None,
            started: now,
            last_data_at: now,
            done_at: None,
            progress: std::io::stderr().is_terminal().then_some(now),
            bridged: (0, 0),
            notifier: Notifier::from_env(Duration::from_millis(plan.runtime.stale_after_ms)),
            tap: None,
            bar: crate::progress::Progress::new(expected_samples(plan), "samples"),
            last_seq: 0,
            navigate_sent_at: None,
            traces: Traces::new(plan.output_dir.as_deref()),
        }
    }

    /// One wake-up of the event loop.
    pub fn step(&mut self, ports: &Ports) -> Result<Flow, BoxError> {
        self.commander.update_connections();
        self.record_commands();
        // Checkpoints first: a stage publishes its checkpoint before the report that follows,
        // so the newest one is kept before anything depends on it.
        while let Some(cp) = ports.checkpoints.receive()? {
            self.keeper.on_checkpoint(&cp);
            if let Some(c) = self.cuts.as_mut() {
                c.on_checkpoint(&cp);
            }
        }
        let mut got_data = false;
        while let Some(r) = ports.alignment.receive()? {
            got_data = true;
            self.last_report_at = Instant::now();
            if self.on_alignment(r) {
                self.take_snapshot(ports, r.header.imu_seq + 1);
            }
        }
        while let Some(n) = ports.navigation.receive()? {
            got_data = true;
            if self.on_navigation(n) {
                self.take_snapshot(ports, n.header.imu_seq + 1);
            }
        }
        while let Some(t) = ports.truth.receive()? {
            self.truth.on_truth(t);
            if let Some(tr) = self.traces.as_mut() {
                tr.on_truth(&t);
            }
        }
        if let Some(s) = self.navigation.start {
            self.truth.locate_start(s);
        }
        while let Some(hb) = ports.heartbeats.receive()? {
            self.on_heartbeat(hb);
        }
        while let Some(hs) = ports.health.receive()? {
            self.on_health(hs);
        }
        if let Some(e) = self.tap.as_ref().and_then(|t| t.failure()) {
            // The recording cannot be written (a full disk): the run stops.
            self.write_error.get_or_insert(e);
        }
        // The rest is housekeeping: a few times in a heartbeat period is enough, and it costs
        // system calls a wake-up per sample would pay for nothing.
        if self.last_housekeeping.elapsed() >= HOUSEKEEPING_PERIOD || self.fault.is_some() {
            self.last_housekeeping = Instant::now();
            self.kill_silent_stages();
            self.poll_children();
            self.restart_due();
            self.answer_again();
            if let Some(j) = self.janitor.as_mut() {
                let removed = j.take_removed();
                if removed > 0 {
                    tracing::info!("removed {removed} dead node(s)");
                }
            }
            self.show_progress();
            self.notify();
        }
        self.persist();
        Ok(self.decide_end(got_data))
    }

    /// The alignment waits for an answer but sends nothing: the answer may have been dropped at
    /// a full queue; publish it again (the alignment ignores an answer it does not wait for).
    ///
    /// Likewise the Navigate command until the first solution comes: a stage stopped
    /// (SIGSTOP) during the alignment has its queue of commands filled with the answers it
    /// slept through, and the Navigate published then never reaches it (seen in a soak: a
    /// navigation stage stopped during the gyrocompassing waited for ever).
    fn answer_again(&mut self) {
        if self.fault.is_some() {
            return;
        }
        if let (Some(_), Some(cmd), None) = (
            self.navigation.start,
            self.navigation.command,
            self.navigation.last,
        ) {
            let sent = self.navigate_sent_at.get_or_insert_with(Instant::now);
            if sent.elapsed() >= ANSWER_AGAIN_AFTER {
                *sent = Instant::now();
                self.commander.republish(&cmd);
            }
            return;
        }
        if self.navigation.start.is_some() || self.alignment.done {
            return;
        }
        if self.last_report_at.elapsed() < ANSWER_AGAIN_AFTER {
            return;
        }
        self.last_report_at = Instant::now();
        if let Some(cmd) = self.last_command {
            self.commander.republish(&cmd);
        }
    }

    /// Persists the newest complete cut, about once a second (with an output folder). Not
    /// after a write error: a later cut may count rows the file does not hold.
    fn persist(&mut self) {
        if self.write_error.is_some() {
            return;
        }
        let Some(cuts) = self.cuts.as_mut() else {
            return;
        };
        let aligning = self.plan_aligns;
        let nav_start = self.navigation.start;
        let stages: Vec<String> = self.children.iter().map(|c| c.plan.name.clone()).collect();
        let active = |next: u64| -> Vec<String> {
            stages
                .iter()
                .filter(|s| match s.as_str() {
                    "alignment" => aligning,
                    // It keeps no state of its own (its figures come with the heartbeats).
                    "health" => false,
                    // The aiding stage, too, keeps state only from the Navigate command on.
                    "attitude" | "navigation" | "aiding" => nav_start.is_some_and(|st| next > st),
                    _ => true,
                })
                .cloned()
                .collect()
        };
        let writer = &mut self.writer;
        let solution = self
            .plan
            .output_dir
            .as_ref()
            .map(|d| d.join("solution.csv"));
        let sync = || {
            writer.sync().map_err(|e| match &solution {
                Some(p) => std::io::Error::new(e.kind(), format!("{}: {e}", p.display())),
                None => e,
            })
        };
        if let Err(e) = cuts.maybe_persist(active, sync) {
            self.write_error
                .get_or_insert(format!("persisting the cut: {e}"));
        }
    }

    /// The mode commands issued since the last wake-up, to the recording (if any).
    fn record_commands(&mut self) {
        let issued = self.commander.take_issued();
        if let Some(t) = self.tap.as_mut() {
            for c in &issued {
                t.command(c);
            }
        }
    }

    /// The first error writing `solution.csv`: it ends the run (see [`Self::decide_end`]).
    fn solution_failed(&mut self, e: &std::io::Error) {
        let file = match &self.plan.output_dir {
            Some(d) => d.join("solution.csv").display().to_string(),
            None => "solution.csv".to_string(),
        };
        self.write_error.get_or_insert(format!("{file}: {e}"));
    }

    /// The supervisor's state after the row of cut sample `next_seq − 1`.
    fn take_snapshot(&mut self, ports: &Ports, next_seq: u64) {
        if self.cuts.is_none() || self.write_error.is_some() {
            return;
        }
        let snap = Snapshot {
            next_seq,
            writer: self.writer.state(),
            sequencer: self.sequencer.state(),
            last_checkpoint: self.alignment.last_checkpoint.as_ref().map(Pod::of),
            navigate_report: self.alignment.navigate_report.as_ref().map(Pod::of),
            alignment_done: self.alignment.done,
            alignment_last_seq: self.alignment.last_seq,
            answers: self
                .alignment
                .answers
                .iter()
                .map(|(k, c)| (*k, Pod::of(c)))
                .collect(),
            nav_start: self.navigation.start,
            nav_command: self.navigation.command.as_ref().map(Pod::of),
            nav_first: self.navigation.first.as_ref().map(Pod::of),
            nav_last: self.navigation.last.as_ref().map(Pod::of),
            truth_at_start: self.truth.at_start().map(Pod::of),
            truth_last: self.truth.last().map(Pod::of),
            accounting: self.accounting.clone(),
            carried: self.carried.iter().map(|(k, v)| (k.clone(), *v)).collect(),
            last_command_id: self.commander.last_id(),
            last_command: self.last_command.as_ref().map(Pod::of),
            stream_error: self.stream_error,
            positions: vec![
                (
                    ports.alignment.service_name().to_string(),
                    ports.alignment.position(),
                ),
                (
                    ports.navigation.service_name().to_string(),
                    ports.navigation.position(),
                ),
                (
                    ports.truth.service_name().to_string(),
                    ports.truth.position(),
                ),
            ],
        };
        if let Some(c) = self.cuts.as_mut() {
            c.on_snapshot(snap);
        }
    }

    /// Continues from a persisted snapshot (`ins run --resume`): the state, the inputs'
    /// positions, and the commands in force published again.
    pub fn apply(&mut self, s: &Snapshot, ports: &Ports) {
        self.sequencer = Sequencer::resume(self.plan.mode_plan.clone(), &s.sequencer);
        if let Some(t) = self.traces.as_mut() {
            t.resumed();
        }
        self.alignment.last_checkpoint = s.last_checkpoint.as_ref().and_then(Pod::get);
        self.alignment.navigate_report = s.navigate_report.as_ref().and_then(Pod::get);
        self.alignment.done = s.alignment_done;
        self.alignment.last_seq = s.alignment_last_seq;
        self.alignment.answers = s
            .answers
            .iter()
            .filter_map(|(k, p)| Some((*k, p.get()?)))
            .collect();
        self.navigation.start = s.nav_start;
        self.navigation.command = s.nav_command.as_ref().and_then(Pod::get);
        self.navigation.first = s.nav_first.as_ref().and_then(Pod::get);
        self.navigation.last = s.nav_last.as_ref().and_then(Pod::get);
        self.truth.resume(
            s.truth_at_start.as_ref().and_then(Pod::get),
            s.truth_last.as_ref().and_then(Pod::get),
        );
        self.accounting = s.accounting.clone();
        self.carried = s.carried.iter().cloned().collect();
        self.commander.set_last_id(s.last_command_id);
        self.stream_error = s.stream_error;
        for (name, pos) in &s.positions {
            if name == ports.alignment.service_name() {
                ports.alignment.set_position(*pos);
            } else if name == ports.navigation.service_name() {
                ports.navigation.set_position(*pos);
            } else if name == ports.truth.service_name() {
                ports.truth.set_position(*pos);
            }
        }
        self.last_command = s.last_command.as_ref().and_then(Pod::get);
        if let Some(cmd) = self.last_command {
            self.commander.republish(&cmd);
        }
        if let Some(cmd) = self.navigation.command
            && self.last_command.map(|c| c.command_id) != Some(cmd.command_id)
        {
            self.commander.republish(&cmd);
        }
    }

    /// The sample the last persisted cut resumes at, if one was persisted.
    pub fn resumable_from(&self) -> Option<u64> {
        self.cuts.as_ref().and_then(CutStore::persisted)
    }

    /// Marks the persisted state complete, once the run has ended without a fault.
    pub fn mark_complete(&mut self) {
        if let Some(c) = &self.cuts
            && let Err(e) = c.complete()
        {
            self.write_error.get_or_insert(format!("state/: {e}"));
        }
    }

    /// Alignment reports: rows, and the mode sequence at checkpoints.
    fn on_alignment(&mut self, r: AlignmentState) -> bool {
        if self
            .alignment
            .last_seq
            .is_some_and(|l| r.header.imu_seq <= l)
        {
            // A restarted alignment repeating itself: answer a repeated checkpoint again.
            if r.flags & ALIGN_CHECKPOINT != 0
                && let Some(cmd) = self.alignment.answers.get(&r.header.imu_seq)
            {
                self.commander.republish(cmd);
            }
            return false;
        }
        self.alignment.last_seq = Some(r.header.imu_seq);
        self.last_seq = self.last_seq.max(r.header.imu_seq);
        if r.header.is_end_of_stream() {
            self.accounting.end_of_stream(r.header.imu_seq);
            self.alignment.done = true;
            self.stream_error |= r.header.flags & HEADER_STREAM_ERROR != 0;
            if self.navigation.start.is_none() && self.fault.is_none() {
                // The data ended during the alignment: no navigation will come.
                let cmd = self.commander.command(Mode::Idle, r.header.imu_seq, None);
                self.last_command = Some(cmd);
            }
            return false;
        }
        if self.navigation.start.is_some() || self.fault.is_some() {
            return false;
        }
        self.accounting.reflect(r.header.imu_seq);
        let rows = self.writer.rows();
        if let Err(e) = self.writer.push(alignment_row(&r, self.plan.site)) {
            self.solution_failed(&e);
        }
        if let Some(t) = self.tap.as_mut() {
            t.alignment(&r, self.writer.rows() > rows);
        }
        if let Some(t) = self.traces.as_mut() {
            t.on_alignment(&r);
        }
        let cut = r.header.flags & HEADER_CUT != 0;
        if r.flags & ALIGN_CHECKPOINT == 0 {
            return cut;
        }
        self.alignment.last_checkpoint = Some(r);
        let d = self.sequencer.on_checkpoint(&r);
        let next = r.header.imu_seq + 1;
        let answer = match d.mode {
            Mode::Navigate => {
                self.alignment.navigate_report = Some(r);
                self.navigation.start = Some(next);
                let cmd = self
                    .commander
                    .navigate(next, &r, self.plan.mode_plan.heading);
                self.navigation.command = Some(cmd);
                cmd
            }
            Mode::Fault => {
                let why = d
                    .transition
                    .as_ref()
                    .map(|t| t.reason.clone())
                    .unwrap_or_default();
                self.fault = Some(format!("alignment fault: {why}"));
                self.commander.command(Mode::Fault, next, None)
            }
            m => self.commander.command(m, next, None),
        };
        self.alignment.answers.insert(r.header.imu_seq, answer);
        self.last_command = Some(answer);
        if let Some(t) = d.transition {
            self.notifier.on_mode(t.to.name());
            crate::say!(
                "ins: t={:.1} s  {} -> {}: {}",
                t.t_s,
                t.from.name(),
                t.to.name(),
                t.reason
            );
        }
        cut
    }

    /// Navigation solutions: rows from the commanded start on; whether it was a cut sample.
    fn on_navigation(&mut self, n: NavSolution) -> bool {
        if n.header.is_end_of_stream() {
            self.accounting.end_of_stream(n.header.imu_seq);
            self.navigation.done = true;
            self.stream_error |= n.header.flags & HEADER_STREAM_ERROR != 0;
            return false;
        }
        if self.navigation.start.is_none_or(|s| n.header.imu_seq < s) {
            return false;
        }
        crate::summary::count_bridged(&mut self.bridged, self.navigation.last.as_ref(), &n);
        self.accounting.reflect(n.header.imu_seq);
        for (stage, ms) in self.recovery.solution(n.header.imu_seq, Instant::now()) {
            crate::say!(
                "ins: stage {stage} recovered: the first new solution came {ms:.1} ms after its end was seen"
            );
        }
        self.last_seq = self.last_seq.max(n.header.imu_seq + 1);
        self.navigation.first.get_or_insert(n);
        let rows = self.writer.rows();
        if let Err(e) = self.writer.push(nav_row(&n)) {
            self.solution_failed(&e);
        }
        if let Some(t) = self.tap.as_mut() {
            t.navigation(&n, self.writer.rows() > rows);
        }
        self.navigation.last = Some(n);
        n.header.flags & HEADER_CUT != 0
    }

    /// A stage past its start-up whose heartbeat stopped, or whose main thread has made no
    /// progress for the stale limit while not waiting on a full subscriber, is hung: kill it,
    /// so its restart policy applies. A stage waiting on a full subscriber (back-pressure) is
    /// not killed; the one it waits on is judged by its own heartbeat.
    fn kill_silent_stages(&mut self) {
        let now = Instant::now();
        let stale_ms = self.plan.runtime.stale_after_ms;
        for c in self.children.iter() {
            let Some(pid) = c.pid() else { continue };
            let never_beat = self.successors.get(&c.plan.name).is_some_and(|(p, at)| {
                *p == pid
                    && self.watch.last(&c.plan.name).is_none_or(|hb| hb.pid != pid)
                    && now.duration_since(*at)
                        > Duration::from_millis(stale_ms) + SUCCESSOR_FIRST_BEAT_GRACE
            });
            if never_beat {
                crate::say!(
                    "ins: restarted stage {} sent no heartbeat since its start; killing it",
                    c.plan.name
                );
                c.signal(libc::SIGKILL);
            } else if let Some(silent) = self.watch.silent_for(&c.plan.name, pid, now) {
                crate::say!(
                    "ins: stage {} sent no heartbeat for {} ms; killing it",
                    c.plan.name,
                    silent.as_millis()
                );
                c.signal(libc::SIGKILL);
            } else if let Some(hb) = self.watch.last(&c.plan.name).filter(|h| h.pid == pid) {
                if hb.unresponsive_ms > stale_ms {
                    crate::say!(
                        "ins: stage {} made no progress for {} ms (not waiting on a consumer); \
                         killing it",
                        c.plan.name,
                        hb.unresponsive_ms
                    );
                    c.signal(libc::SIGKILL);
                }
                let blocked = hb.blocked_ms > stale_ms;
                let reported = self
                    .blocked_reported
                    .entry(c.plan.name.clone())
                    .or_default();
                if blocked && !*reported {
                    crate::say!(
                        "ins: stage {} waits {} ms on {} (back-pressure, not a fault of it)",
                        c.plan.name,
                        hb.blocked_ms,
                        blocked_on(hb, &self.watch)
                    );
                }
                *reported = blocked;
            }
        }
    }

    /// A heartbeat; a restarted stage's first one as Ready lets its predecessor's node go.
    fn on_heartbeat(&mut self, hb: Heartbeat) {
        let name = hb.instance_name().to_string();
        let ready = matches!(
            StageState::from_wire(hb.state),
            Some(StageState::Ready | StageState::Running | StageState::Finished)
        );
        if let Some((pid, _)) = self.successors.get(&name)
            && *pid == hb.pid
            && ready
        {
            self.successors.remove(&name);
            self.clean_up();
        }
        self.watch.on_beat(hb, Instant::now());
    }

    fn clean_up_successor(&self, name: &str, pid: u32) {
        match ins_runtime::cleanup::cleanup_dead_nodes_of(self.domain, &[pid]) {
            Ok(r) if !r.failed.is_empty() => {
                tracing::warn!(stage = %name, "clean-up of a dead successor: {:?}", r.failed)
            }
            Ok(_) => {}
            Err(e) => tracing::warn!(stage = %name, "clean-up of a dead successor: {e}"),
        }
    }

    fn clean_up(&mut self) {
        if let Some(j) = self.janitor.as_mut() {
            j.request();
        }
    }

    fn on_health(&mut self, hs: HealthStatus) {
        self.notifier.on_health(hs.level);
        if let Some(t) = &self.tap {
            t.health(&hs);
        }
        if let Some(t) = self.traces.as_mut() {
            let beats: Vec<&Heartbeat> = self
                .children
                .iter()
                .filter_map(|c| self.watch.last(&c.plan.name))
                .collect();
            let dropped = beats.iter().map(|b| b.dropped).sum();
            let lost = beats.iter().map(|b| b.lost_hop + b.lost_excluded).sum();
            t.on_health(&hs, dropped, lost);
        }
        let reactions = self
            .health
            .on_status(&hs, self.navigation.done, self.fault.is_some());
        for r in reactions {
            match r {
                Reaction::Warn(text) => crate::say!("ins: warning: {text}"),
                Reaction::Kill(id, pid) => {
                    // Only the process the health stage judged: a successor that has not sent
                    // its first heartbeat yet is not its stale predecessor.
                    if let Some(c) = self.children.get(id.name())
                        && c.pid() == Some(pid)
                    {
                        crate::say!(
                            "ins: stage {} is stale (no heartbeat); killing it",
                            id.name()
                        );
                        c.signal(libc::SIGKILL);
                    }
                }
            }
        }
    }

    /// Exits and restarts of the stages.
    fn poll_children(&mut self) {
        let run_ending = self.navigation.done || self.fault.is_some();
        for ev in self.children.poll(run_ending) {
            match ev {
                ChildEvent::Exited {
                    name,
                    status,
                    success,
                    restart_in,
                } => {
                    self.carry(&name);
                    if let Some((pid, _)) = self.successors.remove(&name)
                        && restart_in.is_some()
                    {
                        // A successor that died before it was ready: its predecessor's node
                        // stays (it holds the producer upstream, see `clean_up`), but its own
                        // goes now, or the next successor finds no free publisher slot.
                        self.clean_up_successor(&name, pid);
                    }
                    // Timed while navigating: before, nothing is waiting for a solution.
                    if let (Some(_), Some(last)) = (restart_in, self.navigation.last) {
                        self.recovery
                            .died(&name, Instant::now(), last.header.imu_seq);
                    }
                    if !success && restart_in.is_none() {
                        // Its node is dead and nothing will take its place: remove it now.
                        // A restarted stage's predecessor stays until the successor is ready,
                        // holding a lossless producer upstream at its full queue, so that the
                        // resend history covers what the successor needs.
                        self.clean_up();
                    }
                    match restart_in {
                        Some(d) => crate::say!(
                            "ins: stage {name} ended ({status}); restarting in {} ms",
                            d.as_millis()
                        ),
                        None if !success => {
                            crate::say!("ins: stage {name} ended ({status})");
                            // A driver's input error ends the run through its error report
                            // (exit 4); any other death not restarted is a fault.
                            let input_error = name == "driver"
                                && status
                                    .strip_prefix("exit ")
                                    .and_then(|c| c.parse::<i32>().ok())
                                    .is_some_and(|c| {
                                        crate::process::DRIVER_INPUT_ERRORS.contains(&c)
                                    });
                            if !input_error && self.fault.is_none() && !run_ending {
                                self.fault = Some(format!(
                                    "stage {name} failed ({status}) and is not restarted"
                                ));
                            }
                        }
                        None => tracing::info!(stage = %name, "stage finished ({status})"),
                    }
                }
                ChildEvent::Restarted { .. } => {}
            }
        }
    }

    /// The systemd notifications due now (see [`crate::notify`]).
    fn notify(&mut self) {
        let all_ready = self.children.iter().all(|c| {
            c.pid().is_none_or(|pid| {
                self.watch.last(&c.plan.name).is_some_and(|hb| {
                    hb.pid == pid
                        && matches!(
                            StageState::from_wire(hb.state),
                            Some(StageState::Ready | StageState::Running | StageState::Finished)
                        )
                })
            })
        });
        let mode = self.mode_name();
        let faulted = self.fault.is_some();
        self.notifier.tick(Observed {
            all_ready,
            mode,
            faulted,
        });
    }

    /// The name of the mode in force, as in `solution.csv` (`fault` after a fault).
    fn mode_name(&self) -> &'static str {
        if self.fault.is_some() {
            Mode::Fault.name()
        } else if self.navigation.start.is_some() {
            Mode::Navigate.name()
        } else {
            self.sequencer.mode().name()
        }
    }

    fn show_progress(&mut self) {
        let Some(last) = self.progress else {
            return;
        };
        if last.elapsed() < PROGRESS_PERIOD / 5 {
            return;
        }
        self.progress = Some(Instant::now());
        self.bar.set(self.last_seq);
        self.bar.message(self.mode_name());
    }

    /// Whether the run is over: the data has ended and the stages have exited, a fault, or a
    /// pipeline that stalled after the driver ended.
    fn decide_end(&mut self, got_data: bool) -> Flow {
        let late: Vec<String> = self
            .successors
            .iter()
            .filter(|(_, (_, at))| at.elapsed() > SUCCESSOR_READY_LIMIT)
            .map(|(n, _)| n.clone())
            .collect();
        for n in late {
            tracing::warn!(stage = %n, "restarted stage not ready in time: cleaning up anyway");
            self.successors.remove(&n);
            self.clean_up();
        }
        let data_done =
            self.navigation.done || (self.alignment.done && self.navigation.start.is_none());
        if got_data {
            self.last_data_at = Instant::now();
        }
        let driver_gone = self
            .children
            .get("driver")
            .is_some_and(|c| self.finished(c));
        if driver_gone && !data_done && self.last_data_at.elapsed() > STALL_LIMIT {
            self.fault = Some(format!(
                "the pipeline made no progress for {} s after the driver ended; still running: {}",
                STALL_LIMIT.as_secs(),
                self.children.running().join(", ")
            ));
            return Flow::Finish;
        }
        if self.fault.is_some() || self.write_error.is_some() {
            // A fault, or an output that cannot be written (a full disk): the run stops here,
            // resumable from its last persisted cut.
            return Flow::Finish;
        }
        if data_done {
            let since = *self.done_at.get_or_insert_with(Instant::now);
            // Every stage finishes (its heartbeat says so, sent at once) and lingers with its
            // outputs until `stop` ends it, so that a consumer restarted at the very end still
            // finds its upstream; bounded. A heartbeat wakes this loop.
            self.poll_children();
            if self.all_finished() || since.elapsed() > FINISH_LIMIT {
                return Flow::Finish;
            }
        }
        Flow::Continue
    }

    /// Whether every stage has ended or finished (and lingers), none about to restart.
    fn all_finished(&self) -> bool {
        self.children.iter().all(|c| self.finished(c))
    }

    /// Whether a stage has ended, or finished and lingers with its outputs (its current
    /// process's heartbeat says so), and is not about to restart.
    fn finished(&self, c: &crate::process::Supervised) -> bool {
        !c.restart_pending()
            && c.pid().is_none_or(|pid| {
                self.watch.last(&c.plan.name).is_some_and(|hb| {
                    hb.pid == pid && StageState::from_wire(hb.state) == Some(StageState::Finished)
                })
            })
    }

    /// After the loop: ends the progress line, stops and reaps the stages, takes their last
    /// heartbeats (final counters), cleans up and flushes the solution.
    pub fn stop(&mut self, ports: &Ports) {
        // The last mode (a fault found at the end) before STOPPING=1.
        self.notify();
        self.notifier.stopping();
        self.bar.finish();
        self.children.shutdown(Duration::from_secs(3));
        while let Ok(Some(hb)) = ports.heartbeats.receive() {
            self.watch.on_beat(hb, Instant::now());
        }
        if let Some(j) = self.janitor.take() {
            j.finish();
        }
        let _ = ins_runtime::cleanup::cleanup_dead_nodes(self.domain);
        self.record_commands();
        let rows = self.writer.rows();
        if let Err(e) = self.writer.finish() {
            self.solution_failed(&e);
        }
        if let Some(t) = self.tap.as_mut() {
            t.finished(self.writer.rows() > rows);
        }
        if let Some(t) = self.traces.as_mut() {
            t.finish();
        }
    }

    /// After SIGINT/SIGTERM in a live run: stops the driver (it ends its streams) and goes on
    /// until the pipeline has flushed them, or a fault or stall ends the run.
    pub fn drain_live(&mut self, ports: &Ports) -> Result<(), BoxError> {
        eprintln!("ins: stopping the live input; flushing the pipeline");
        if let Some(d) = self.children.get("driver") {
            d.signal(libc::SIGTERM);
        }
        // The driver has ended: a stall is judged from now.
        self.last_data_at = Instant::now();
        let until = Instant::now() + STALL_LIMIT;
        while Instant::now() < until {
            if self.step(ports)? == Flow::Finish {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        self.fault.get_or_insert(format!(
            "the pipeline did not flush within {} s after the live input stopped",
            STALL_LIMIT.as_secs()
        ));
        Ok(())
    }

    /// Whether the alignment completed (Navigate was commanded on its report).
    pub fn aligned(&self) -> bool {
        self.alignment.navigate_report.is_some()
    }

    /// The mode in force.
    pub fn mode(&self) -> Mode {
        self.sequencer.mode()
    }

    /// What the run produced, for the summary.
    pub fn record(&self) -> RunRecord<'_> {
        RunRecord {
            launch: &self.plan.origin,
            domain: self.domain.as_str(),
            navigate_report: self.alignment.navigate_report,
            last_checkpoint: self.alignment.last_checkpoint,
            truth_at_start: self.truth.at_start().copied(),
            last_truth: self.truth.last().copied(),
            first_nav: self.navigation.first,
            last_nav: self.navigation.last,
            transitions: &self.sequencer.transitions,
            stages: self
                .children
                .iter()
                .map(|c| StageRecord {
                    name: c.plan.name.clone(),
                    exe: c.plan.exe.display().to_string(),
                    exit: c.last_exit.clone(),
                    restarts: c.restart_count,
                    recovery_ms: self.recovery.of(&c.plan.name).to_vec(),
                    heartbeat: self.watch.last(&c.plan.name).copied(),
                    carried: self.carried.get(&c.plan.name).copied().unwrap_or_default(),
                })
                .collect(),
            health: self.health.last().copied(),
            rows: self.writer.rows(),
            wall_s: self.started.elapsed().as_secs_f64(),
            fault: self.fault.clone(),
            // The driver's error report replaces this (see `run`); without one (a swapped
            // driver) the flag of the end-of-stream sample is all there is.
            input_error: self
                .stream_error
                .then(|| serde_json::json!({"message": "a stream ended on an input error"})),
            read: self.accounting.read(),
            reflected: self.accounting.reflected(),
            lost: self.accounting.lost(),
            holes: self.accounting.holes(),
            checkpoints: self.keeper.received(),
            input: None,
            aiding: None,
            bridged: self.bridged,
        }
    }

    /// Restarts the stages whose backoff is over, each from its latest checkpoint.
    fn restart_due(&mut self) {
        for name in self.children.due_restarts() {
            let mut extra = vec!["--successor".to_string()];
            // Not ahead of any consumer's own checkpoint (see the checkpoint keeper).
            let limit = self
                .consumers
                .get(&name)
                .into_iter()
                .flatten()
                .filter(|c| *c != "supervisor")
                .filter_map(|c| self.keeper.latest(c).map(|cp| cp.header.imu_seq))
                .min();
            match self.keeper.restore_file(&name, limit) {
                Ok(Some(path)) => extra.extend(["--restore".into(), path.display().to_string()]),
                Ok(None) => {}
                Err(e) => crate::say!(
                    "ins: stage {name}: cannot hand on its checkpoint ({e}); it starts afresh"
                ),
            }
            if let Some(list) = self.consumers.get(&name).filter(|l| !l.is_empty()) {
                extra.extend(["--consumers".into(), list.join(",")]);
            }
            let Some(c) = self.children.get_mut(&name) else {
                continue;
            };
            if let Some(ev) = c.restart(&extra) {
                if let ChildEvent::Restarted { pid, .. } = ev {
                    crate::say!("ins: stage {name} restarted (pid {pid})");
                    self.successors.insert(name.clone(), (pid, Instant::now()));
                }
                // A restarted attitude or navigation stage needs the Navigate command even if
                // later commands replaced it in the history.
                if matches!(name.as_str(), "attitude" | "navigation")
                    && let Some(cmd) = self.navigation.command
                {
                    self.commander.republish(&cmd);
                }
            } else {
                self.clean_up();
                if self.fault.is_none() {
                    self.fault = Some(format!("stage {name} could not be restarted"));
                }
            }
        }
    }

    /// When a stage exits: the counts of the incarnation that ended, unless its successor will
    /// take them over from a checkpoint.
    fn carry(&mut self, name: &str) {
        let Some(hb) = self.watch.last(name).copied() else {
            return;
        };
        let from_checkpoint = self.keeper.latest(name).is_some();
        if from_checkpoint {
            return;
        }
        let c = self.carried.entry(name.to_string()).or_default();
        c.lost_hop += hb.lost_hop;
        c.lost_excluded += hb.lost_excluded;
        c.dropped += hb.dropped;
    }
}

/// Samples a run will read, when known in advance (a simulation); a replay's bar counts
/// without an end.
fn expected_samples(plan: &LaunchPlan) -> Option<u64> {
    match &plan.source {
        crate::launch::SourcePlan::Sim {
            duration_s,
            rate_hz,
            ..
        } => Some((duration_s * rate_hz).round().max(1.0) as u64),
        _ => None,
    }
}

/// Who a stage waits on: the instance whose heartbeat lists the subscriber port, and the
/// service.
fn blocked_on(hb: &Heartbeat, watch: &HeartbeatWatch) -> String {
    let service = ins_messages::topics::topic_of_number(hb.blocked_topic)
        .map(|t| t.service_name())
        .unwrap_or_else(|| "a service".into());
    match watch.owner_of_port(hb.blocked_receiver) {
        Some(who) => format!("{who} ({service})"),
        None => format!("a subscriber of {service}"),
    }
}

/// The consumers of each stage's outputs (the supervisor consumes every stage's checkpoints).
pub(super) fn consumers_of(plan: &LaunchPlan, active: &[String]) -> BTreeMap<String, Vec<String>> {
    let has = |s: &str| active.iter().any(|a| a == s);
    let list = |names: &[&str]| -> Vec<String> {
        names
            .iter()
            .filter(|n| **n == "supervisor" || has(n))
            .map(|n| n.to_string())
            .collect()
    };
    let mut m = BTreeMap::new();
    let baro = plan.baro.is_some();
    let mut driver = vec!["calibration", "supervisor"];
    if baro {
        driver.push("navigation");
    }
    if plan.aiding.is_some() {
        // The GNSS fixes: the aiding stage, and the alignment for the heading.
        driver.extend(["aiding", "alignment"]);
    }
    m.insert("driver".into(), list(&driver));
    m.insert(
        "calibration".into(),
        list(&["alignment", "attitude", "aiding", "supervisor"]),
    );
    m.insert("alignment".into(), list(&["supervisor"]));
    m.insert("attitude".into(), list(&["navigation", "supervisor"]));
    m.insert(
        "navigation".into(),
        list(&["attitude", "aiding", "supervisor"]),
    );
    m.insert(
        "aiding".into(),
        list(&["attitude", "navigation", "supervisor"]),
    );
    m.insert("health".into(), list(&["supervisor"]));
    m
}
