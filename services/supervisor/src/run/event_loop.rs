//! The supervisor's event loop: one wake-up takes what every input holds and hands it to the
//! part that deals with it, in the order of the protocol (README "Processes and services").

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use ins_messages::{
    ALIGN_CHECKPOINT, AlignmentState, HEADER_STREAM_ERROR, HealthStatus, Mode, NavSolution,
};
use ins_runtime::Flow;
use ins_runtime::cleanup::cleanup_dead_nodes;

use super::ports::Ports;
use crate::commander::Commander;
use crate::launch::LaunchPlan;
use crate::output::{SolutionWriter, alignment_row, nav_row};
use crate::process::{ChildEvent, Children};
use crate::reactions::{HealthReactions, Reaction};
use crate::sequencer::Sequencer;
use crate::summary::{RunRecord, StageRecord};
use crate::truth::TruthKeeper;
use crate::watch::HeartbeatWatch;

/// A run whose stages deliver nothing for this long after the driver ended has stalled.
const STALL_LIMIT: Duration = Duration::from_secs(10);
/// After the data ended, longest wait for the stages to exit on their own.
const FINISH_LIMIT: Duration = Duration::from_secs(5);
/// Period of the progress line on a terminal.
const PROGRESS_PERIOD: Duration = Duration::from_millis(500);

type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// How far the alignment has come.
#[derive(Debug, Default)]
struct AlignmentProgress {
    last_checkpoint: Option<AlignmentState>,
    navigate_report: Option<AlignmentState>,
    done: bool,
}

/// How far the navigation has come.
#[derive(Debug, Default)]
struct NavigationProgress {
    /// First sample navigated (known once Navigate is commanded).
    start: Option<u64>,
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
    /// The fault that ends the run.
    pub fault: Option<String>,
    stream_error: bool,
    /// The first error writing the outputs.
    pub write_error: Option<String>,
    started: Instant,
    last_data_at: Instant,
    done_at: Option<Instant>,
    progress: Option<Instant>,
}

impl<'a> Supervisor<'a> {
    /// The supervisor of started stages. `aligning`: the run starts with the alignment (else
    /// it navigates from sample 0).
    pub fn new(
        plan: &'a LaunchPlan,
        domain: &'a ins_runtime::Domain,
        commander: Commander<'a>,
        children: Children,
        writer: SolutionWriter,
        aligning: bool,
    ) -> Self {
        let now = Instant::now();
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
                ..NavigationProgress::default()
            },
            truth: TruthKeeper::default(),
            watch: HeartbeatWatch::new(Duration::from_millis(plan.runtime.stale_after_ms)),
            health: HealthReactions::default(),
            fault: None,
            stream_error: false,
            write_error: None,
            started: now,
            last_data_at: now,
            done_at: None,
            progress: std::io::stderr().is_terminal().then_some(now),
        }
    }

    /// One wake-up of the event loop.
    pub fn step(&mut self, ports: &Ports) -> Result<Flow, BoxError> {
        self.commander.update_connections();
        let mut got_data = false;
        while let Some(r) = ports.alignment.receive()? {
            got_data = true;
            self.on_alignment(r);
        }
        while let Some(n) = ports.navigation.receive()? {
            got_data = true;
            self.on_navigation(n);
        }
        while let Some(t) = ports.truth.receive()? {
            self.truth.on_truth(t);
        }
        if let Some(s) = self.navigation.start {
            self.truth.locate_start(s);
        }
        while let Some(hb) = ports.heartbeats.receive()? {
            self.watch.on_beat(hb, Instant::now());
        }
        self.kill_silent_stages();
        while let Some(hs) = ports.health.receive()? {
            self.on_health(hs);
        }
        self.poll_children();
        self.show_progress();
        Ok(self.decide_end(got_data))
    }

    /// Alignment reports: rows, and the mode sequence at checkpoints.
    fn on_alignment(&mut self, r: AlignmentState) {
        if r.header.is_end_of_stream() {
            self.alignment.done = true;
            self.stream_error |= r.header.flags & HEADER_STREAM_ERROR != 0;
            if self.navigation.start.is_none() && self.fault.is_none() {
                // The data ended during the alignment: no navigation will come.
                self.commander.command(Mode::Idle, r.header.imu_seq, None);
            }
            return;
        }
        if self.navigation.start.is_some() || self.fault.is_some() {
            return;
        }
        if let Err(e) = self.writer.push(alignment_row(&r, self.plan.site)) {
            self.write_error = Some(e.to_string());
        }
        if r.flags & ALIGN_CHECKPOINT == 0 {
            return;
        }
        self.alignment.last_checkpoint = Some(r);
        let d = self.sequencer.on_checkpoint(&r);
        let next = r.header.imu_seq + 1;
        match d.mode {
            Mode::Navigate => {
                self.alignment.navigate_report = Some(r);
                self.navigation.start = Some(next);
                self.commander
                    .command(Mode::Navigate, next, Some((r.q_bn, [0.0; 3])));
            }
            Mode::Fault => {
                let why = d
                    .transition
                    .as_ref()
                    .map(|t| t.reason.clone())
                    .unwrap_or_default();
                self.fault = Some(format!("alignment fault: {why}"));
                self.commander.command(Mode::Fault, next, None);
            }
            m => self.commander.command(m, next, None),
        }
        if let Some(t) = d.transition {
            eprintln!(
                "ins: t={:.1} s  {} -> {}: {}",
                t.t_s,
                t.from.name(),
                t.to.name(),
                t.reason
            );
        }
    }

    /// Navigation solutions: rows from the commanded start on.
    fn on_navigation(&mut self, n: NavSolution) {
        if n.header.is_end_of_stream() {
            self.navigation.done = true;
            self.stream_error |= n.header.flags & HEADER_STREAM_ERROR != 0;
            return;
        }
        if self.navigation.start.is_none_or(|s| n.header.imu_seq < s) {
            return;
        }
        self.navigation.first.get_or_insert(n);
        if let Err(e) = self.writer.push(nav_row(&n)) {
            self.write_error = Some(e.to_string());
        }
        self.navigation.last = Some(n);
    }

    /// A stage past its start-up whose heartbeat stopped is hung: kill it, so its restart
    /// policy applies.
    fn kill_silent_stages(&self) {
        let now = Instant::now();
        for c in self.children.iter() {
            if let Some(pid) = c.pid()
                && let Some(silent) = self.watch.silent_for(&c.plan.name, pid, now)
            {
                eprintln!(
                    "ins: stage {} sent no heartbeat for {} ms; killing it",
                    c.plan.name,
                    silent.as_millis()
                );
                c.signal(libc::SIGKILL);
            }
        }
    }

    fn on_health(&mut self, hs: HealthStatus) {
        let reactions = self
            .health
            .on_status(&hs, self.navigation.done, self.fault.is_some());
        for r in reactions {
            match r {
                Reaction::Fault { reason, from_seq } => {
                    self.fault = Some(reason);
                    self.commander.command(Mode::Fault, from_seq, None);
                }
                Reaction::Kill(id) => {
                    if let Some(c) = self.children.get(id.name())
                        && c.is_running()
                    {
                        eprintln!(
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
                    if !success {
                        // Its node is dead: remove its resources before anything waits on it.
                        let _ = cleanup_dead_nodes(self.domain);
                    }
                    match restart_in {
                        Some(d) => eprintln!(
                            "ins: stage {name} ended ({status}); restarting in {} ms",
                            d.as_millis()
                        ),
                        None if !success => {
                            eprintln!("ins: stage {name} ended ({status})");
                            if name != "driver" && self.fault.is_none() && !run_ending {
                                self.fault = Some(format!(
                                    "stage {name} failed ({status}) and is not restarted"
                                ));
                            }
                        }
                        None => tracing::info!(stage = %name, "stage finished ({status})"),
                    }
                }
                ChildEvent::Restarted { name, pid } => {
                    eprintln!("ins: stage {name} restarted (pid {pid})");
                }
            }
        }
    }

    fn show_progress(&mut self) {
        let Some(last) = self.progress else {
            return;
        };
        if last.elapsed() < PROGRESS_PERIOD {
            return;
        }
        self.progress = Some(Instant::now());
        let t = self
            .navigation
            .last
            .map(|n| n.header.sensor_time_ns)
            .or(self
                .alignment
                .last_checkpoint
                .map(|r| r.header.sensor_time_ns))
            .unwrap_or(0) as f64
            * 1e-9;
        eprint!(
            "\rins: sample time {:8.1} s  mode {:<16} wall {:6.1} s ",
            t,
            if self.navigation.start.is_some() {
                "navigate"
            } else {
                self.sequencer.mode().name()
            },
            self.started.elapsed().as_secs_f64()
        );
    }

    /// Whether the run is over: the data has ended and the stages have exited, a fault, or a
    /// pipeline that stalled after the driver ended.
    fn decide_end(&mut self, got_data: bool) -> Flow {
        let data_done =
            self.navigation.done || (self.alignment.done && self.navigation.start.is_none());
        if got_data {
            self.last_data_at = Instant::now();
        }
        let driver_gone = self
            .children
            .get("driver")
            .is_some_and(|c| !c.is_running() && !c.restart_pending());
        if driver_gone && !data_done && self.last_data_at.elapsed() > STALL_LIMIT {
            self.fault = Some(format!(
                "the pipeline made no progress for {} s after the driver ended; still running: {}",
                STALL_LIMIT.as_secs(),
                self.children.running().join(", ")
            ));
            return Flow::Finish;
        }
        if self.fault.is_some() {
            return Flow::Finish;
        }
        if data_done {
            let since = *self.done_at.get_or_insert_with(Instant::now);
            if self.children.all_exited() || since.elapsed() > FINISH_LIMIT {
                return Flow::Finish;
            }
        }
        Flow::Continue
    }

    /// After the loop: ends the progress line, stops and reaps the stages, takes their last
    /// heartbeats (final counters), cleans up and flushes the solution.
    pub fn stop(&mut self, ports: &Ports) {
        if self.progress.is_some() {
            eprintln!();
        }
        self.children.shutdown(Duration::from_secs(3));
        while let Ok(Some(hb)) = ports.heartbeats.receive() {
            self.watch.on_beat(hb, Instant::now());
        }
        let _ = cleanup_dead_nodes(self.domain);
        if let Err(e) = self.writer.finish() {
            self.write_error = Some(e.to_string());
        }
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
                    heartbeat: self.watch.last(&c.plan.name).copied(),
                })
                .collect(),
            health: self.health.last().copied(),
            rows: self.writer.rows(),
            wall_s: self.started.elapsed().as_secs_f64(),
            fault: self.fault.clone(),
            input_error: self.stream_error,
        }
    }
}
