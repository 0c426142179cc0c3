//! The in-process composition (`ins run --in-process`): the same stage libraries in one
//! process, without shared memory, for offline replays and as the benchmark's reference.
//!
//! Every stage is built from the very command line the supervisor would give its process
//! ([`stage_args`](crate::run::stage_args)), and the samples go through in the order of the
//! pipeline: driver → calibration → alignment and attitude → navigation → back to attitude
//! (the frame-rate feedback) and to the supervisor's part (mode sequence, rows). The protocol
//! makes the multi-process result independent of timing (checkpoints on sample time, a fixed
//! feedback lag, the baro watermark), so this gives the same `solution.csv`, byte for byte
//! (tested on the fixtures).

use std::io::BufReader;
use std::time::Instant;

use clap::Parser;
use ins_messages::{
    ALIGN_CHECKPOINT, AlignmentState, Header, HeightAiding, Mode, ModeCommand, NavSolution, RawImu,
    TruthSample,
};
use serde_json::Value;

use crate::accounting::Accounting;
use crate::commander::mode_command;
use crate::launch::LaunchPlan;
use crate::output::{SolutionWriter, alignment_row, nav_row};
use crate::run::{RunFailure, RunOptions, stage_args};
use crate::sequencer::Sequencer;
use crate::summary::{RunRecord, print_summary, summary_json};
use crate::truth::TruthKeeper;

type Fallible<T> = Result<T, RunFailure>;

fn fail(what: &str) -> impl Fn(&dyn std::fmt::Display) -> RunFailure + '_ {
    move |e| RunFailure::Setup(format!("{what}: {e}"))
}

/// Parses the command line of stage `name` as its process would.
fn cli<C: Parser>(plan: &LaunchPlan, name: &str, active: &[&str]) -> Fallible<C> {
    let args = stage_args(plan, name, active);
    C::try_parse_from(std::iter::once(format!("ins-{name}")).chain(args))
        .map_err(|e| RunFailure::Setup(format!("stage {name}: {e}")))
}

/// The supervisor's part, as in the event loop: rows, the mode sequence, the accounting.
struct Keeper<'a> {
    plan: &'a LaunchPlan,
    writer: SolutionWriter,
    sequencer: Sequencer,
    accounting: Accounting,
    truth: TruthKeeper,
    commands: u64,
    nav_start: Option<u64>,
    navigate: Option<ModeCommand>,
    last_checkpoint: Option<AlignmentState>,
    navigate_report: Option<AlignmentState>,
    first_nav: Option<NavSolution>,
    last_nav: Option<NavSolution>,
    fault: Option<String>,
    write_error: Option<String>,
    /// Solutions after a bridged gap, and the samples missing before them.
    bridged: (u64, u64),
}

impl Keeper<'_> {
    fn command(
        &mut self,
        mode: Mode,
        from: u64,
        initial: Option<([f64; 4], [f64; 3])>,
    ) -> ModeCommand {
        self.commands += 1;
        mode_command(self.commands, mode, from, self.plan.site, initial)
    }

    /// An alignment report; the command it calls for, if any.
    fn on_alignment(&mut self, r: &AlignmentState) -> Option<ModeCommand> {
        if self.nav_start.is_some() || self.fault.is_some() {
            return None;
        }
        self.accounting.reflect(r.header.imu_seq);
        if let Err(e) = self.writer.push(alignment_row(r, self.plan.site)) {
            self.write_error.get_or_insert(e.to_string());
        }
        if r.flags & ALIGN_CHECKPOINT == 0 {
            return None;
        }
        self.last_checkpoint = Some(*r);
        let d = self.sequencer.on_checkpoint(r);
        let next = r.header.imu_seq + 1;
        if let Some(t) = &d.transition {
            eprintln!(
                "ins: t={:.1} s  {} -> {}: {}",
                t.t_s,
                t.from.name(),
                t.to.name(),
                t.reason
            );
        }
        Some(match d.mode {
            Mode::Navigate => {
                self.navigate_report = Some(*r);
                self.nav_start = Some(next);
                self.commands += 1;
                let c = crate::commander::navigate_command(
                    self.commands,
                    next,
                    self.plan.site,
                    r,
                    self.plan.mode_plan.heading,
                );
                self.navigate = Some(c);
                c
            }
            Mode::Fault => {
                let why = d.transition.map(|t| t.reason).unwrap_or_default();
                self.fault = Some(format!("alignment fault: {why}"));
                self.command(Mode::Fault, next, None)
            }
            m => self.command(m, next, None),
        })
    }

    fn on_navigation(&mut self, n: &NavSolution) {
        if n.header.is_end_of_stream() {
            self.accounting.end_of_stream(n.header.imu_seq);
            return;
        }
        if self.nav_start.is_none_or(|s| n.header.imu_seq < s) {
            return;
        }
        crate::summary::count_bridged(&mut self.bridged, self.last_nav.as_ref(), n);
        self.accounting.reflect(n.header.imu_seq);
        self.first_nav.get_or_insert(*n);
        if let Err(e) = self.writer.push(nav_row(n)) {
            self.write_error.get_or_insert(e.to_string());
        }
        self.last_nav = Some(*n);
    }
}

/// The stages' logic.
struct Stages {
    calibration: ins_calibration::process::Compensator,
    alignment: Option<ins_alignment::logic::AlignmentLogic>,
    attitude: ins_attitude::AttitudeStage,
    navigation: ins_navigation::NavigationStage,
    aiding: Option<ins_aiding::stage::AidingLogic>,
}

impl Stages {
    /// A mode command to the stages that take it.
    fn command(&mut self, c: &ModeCommand) {
        if let Some(a) = self.alignment.as_mut() {
            a.command(c.header.imu_seq, c.mode);
        }
        self.attitude.on_command(c);
        self.navigation.on_command(c);
        if let Some(a) = self.aiding.as_mut() {
            // Checked when the plan was: a refused start is a fault of the run.
            if let Err(e) = a.on_command(c) {
                tracing::error!("aiding: {e}");
            }
        }
    }

    /// A GNSS fix (or their end), published before the IMU sample `header.imu_seq`.
    fn fix(&mut self, f: &ins_messages::GnssFix) {
        if let Some(a) = self.alignment.as_mut() {
            a.on_fix(f);
        }
        if let Some(a) = self.aiding.as_mut() {
            a.push_fix(*f);
        }
    }

    /// Runs the aiding stage on what it has; its corrections go to attitude and navigation.
    fn aid(&mut self) -> Fallible<bool> {
        let Some(a) = self.aiding.as_mut() else {
            return Ok(false);
        };
        let mut items = Vec::new();
        loop {
            let p = a
                .process(&mut |c| items.push(*c))
                .map_err(|e| RunFailure::Fault(e.to_string()))?;
            if !matches!(p, ins_aiding::stage::Progress::Cut { .. }) {
                break;
            }
        }
        for c in &items {
            self.attitude.on_correction(c);
            self.navigation.on_correction(c);
        }
        Ok(!items.is_empty())
    }

    /// Runs attitude and navigation until neither can go on with what they have.
    fn pump(&mut self, keeper: &mut Keeper) -> Fallible<()> {
        let err = |e: &dyn std::fmt::Display| RunFailure::Fault(e.to_string());
        loop {
            let mut att_out = Vec::new();
            loop {
                let p = self
                    .attitude
                    .process(&mut |a| att_out.push(*a))
                    .map_err(|e| err(&e))?;
                if !matches!(p, ins_attitude::stage::Progress::Cut { .. }) {
                    break;
                }
            }
            for a in att_out.iter() {
                self.navigation.push_attitude(*a);
            }
            let mut sols = Vec::new();
            loop {
                let p = self
                    .navigation
                    .process(&mut |s| sols.push(*s))
                    .map_err(|e| err(&e))?;
                if !matches!(p, ins_navigation::stage::Progress::Cut { .. }) {
                    break;
                }
            }
            for s in sols.iter() {
                self.attitude.on_navigation(s);
                keeper.on_navigation(s);
                if let Some(a) = self.aiding.as_mut() {
                    a.push_navigation(*s);
                }
            }
            let aided = self.aid()?;
            if att_out.is_empty() && sols.is_empty() && !aided {
                return Ok(());
            }
        }
    }

    /// A corrected sample through the alignment (commands answered at once) and the attitude.
    fn corrected(&mut self, s: &ins_messages::CorrectedImu, keeper: &mut Keeper) -> Fallible<()> {
        use ins_alignment::logic::Taken;
        if let Some(a) = self.alignment.as_mut() {
            let out = a.take(s);
            let report = match out.taken {
                Taken::Report(r) => Some(r),
                Taken::End(r) => {
                    keeper.accounting.end_of_stream(r.header.imu_seq);
                    if keeper.nav_start.is_none() && keeper.fault.is_none() {
                        // The data ended during the alignment: no navigation will come.
                        let c = keeper.command(Mode::Idle, r.header.imu_seq, None);
                        self.attitude.on_command(&c);
                        self.navigation.on_command(&c);
                    }
                    None
                }
                Taken::Hold => {
                    return Err(RunFailure::Fault(format!(
                        "the alignment holds sample {} in the in-process composition",
                        s.header.imu_seq
                    )));
                }
                Taken::Skipped | Taken::Excluded { .. } => None,
            };
            if let Some(r) = report
                && let Some(c) = keeper.on_alignment(&r)
            {
                self.command(&c);
            }
        }
        while !self.attitude.can_accept_imu() {
            self.pump(keeper)?;
        }
        self.attitude.push_imu(*s);
        if let Some(a) = self.aiding.as_mut() {
            a.push_imu(*s);
        }
        self.pump(keeper)
    }
}

/// Runs a checked launch plan in one process. Returns the summary JSON.
pub fn run(plan: &LaunchPlan, opts: &RunOptions) -> Result<Value, RunFailure> {
    let started = Instant::now();
    let aligning = opts.initial_attitude.is_none();
    let active: Vec<&str> = plan.active_stages(aligning);
    let driver: ins_driver::process::DriverCli = cli(plan, "driver", &active)?;
    let calibration: ins_calibration::process::CalibrationCli = cli(plan, "calibration", &active)?;
    let attitude: ins_attitude::process::Cli = cli(plan, "attitude", &active)?;
    let navigation: ins_navigation::process::Cli = cli(plan, "navigation", &active)?;
    let mut stages = Stages {
        calibration: ins_calibration::process::compensator(&calibration)
            .map_err(|e| fail("calibration")(&e))?,
        alignment: if aligning {
            let a: ins_alignment::process::Cli = cli(plan, "alignment", &active)?;
            Some(ins_alignment::process::fresh_logic(&a).map_err(|e| fail("alignment")(&e))?)
        } else {
            None
        },
        attitude: ins_attitude::AttitudeStage::new(ins_attitude::process::options(&attitude)),
        navigation: ins_navigation::NavigationStage::new(
            ins_navigation::process::options(&navigation).map_err(|e| fail("navigation")(&e))?,
        ),
        aiding: match plan.aiding.is_some() {
            true => {
                let a: ins_aiding::process::Cli = cli(plan, "aiding", &active)?;
                let config = ins_aiding::process::config(&a).map_err(|e| fail("aiding")(&e))?;
                Some(ins_aiding::stage::AidingLogic::new(config).map_err(|e| fail("aiding")(&e))?)
            }
            false => None,
        },
    };
    let path = plan.output_dir.as_ref().map(|d| d.join("solution.csv"));
    let mut keeper = Keeper {
        plan,
        writer: SolutionWriter::create_columns(path.as_deref(), false, plan.aiding.is_some())
            .map_err(|e| fail("solution.csv")(&e))?,
        sequencer: Sequencer::new(plan.mode_plan.clone()),
        accounting: Accounting::default(),
        truth: TruthKeeper::default(),
        commands: 0,
        nav_start: (!aligning).then_some(0),
        navigate: None,
        last_checkpoint: None,
        navigate_report: None,
        first_nav: None,
        last_nav: None,
        fault: None,
        write_error: None,
        bridged: (0, 0),
    };
    // The first command.
    let first = match opts.initial_attitude {
        Some(att) => {
            let q = ins_navmath::rotation::Euler::new(
                att[0].to_radians(),
                att[1].to_radians(),
                att[2].to_radians(),
            )
            .to_quat();
            let c = keeper.command(
                Mode::Navigate,
                0,
                Some(([q.w, q.i, q.j, q.k], opts.initial_velocity)),
            );
            keeper.navigate = Some(c);
            c
        }
        None => keeper.command(Mode::CoarseLeveling, 0, None),
    };
    stages.command(&first);
    let stream_error = stream(&driver, &mut stages, &mut keeper)?;
    if let Err(e) = keeper.writer.finish() {
        keeper.write_error.get_or_insert(e.to_string());
    }
    let record = RunRecord {
        launch: &plan.origin,
        domain: "in-process",
        navigate_report: keeper.navigate_report,
        last_checkpoint: keeper.last_checkpoint,
        truth_at_start: keeper.truth.at_start().copied(),
        last_truth: keeper.truth.last().copied(),
        first_nav: keeper.first_nav,
        last_nav: keeper.last_nav,
        transitions: &keeper.sequencer.transitions,
        stages: Vec::new(),
        health: None,
        rows: keeper.writer.rows(),
        wall_s: started.elapsed().as_secs_f64(),
        fault: keeper.fault.clone(),
        input_error: stream_error,
        read: keeper.accounting.read(),
        reflected: keeper.accounting.reflected(),
        lost: keeper.accounting.lost(),
        holes: keeper.accounting.holes(),
        checkpoints: 0,
        input: None,
        aiding: stages.aiding.as_ref().map(ins_aiding::process::report_json),
        bridged: keeper.bridged,
    };
    let summary = summary_json(&record);
    if let Some(dir) = &plan.output_dir {
        let text = serde_json::to_string_pretty(&summary).unwrap_or_default();
        if let Err(e) = std::fs::write(dir.join("summary.json"), text + "\n") {
            keeper
                .write_error
                .get_or_insert(format!("summary.json: {e}"));
        }
    }
    print_summary(&summary);
    if let Some(e) = keeper.write_error {
        return Err(RunFailure::Output(format!(
            "{e}; run it again once there is space (an --in-process run keeps no state to resume)"
        )));
    }
    if let Some(f) = keeper.fault {
        return Err(RunFailure::Fault(f));
    }
    if let Some(e) = summary.get("input_error").filter(|v| !v.is_null()) {
        return Err(RunFailure::Input(crate::summary::input_error_line(e)));
    }
    Ok(summary)
}

/// The driver's part: the source's samples, the height aiding interleaved (each measurement
/// just before the first IMU sample later than it), the cuts; then the end of the streams.
/// Returns the input error the stream stopped on (the driver's error report), if any.
fn stream(
    cli: &ins_driver::process::DriverCli,
    stages: &mut Stages,
    keeper: &mut Keeper,
) -> Fallible<Option<Value>> {
    let mut source = ins_driver::process::open_source(cli).map_err(|e| fail("driver")(&e))?;
    let mut baro = match &cli.baro {
        Some(p) => Some(ins_driver::baro::BaroReader::open(p).map_err(|e| fail("driver")(&e))?),
        None => None,
    };
    let skip = cli.on_error == ins_driver::process::OnError::Skip;
    let pull = |baro: &mut Option<ins_driver::baro::BaroReader<BufReader<std::fs::File>>>| -> Fallible<Option<ins_driver::baro::BaroSample>> {
        let Some(r) = baro.as_mut() else { return Ok(None) };
        loop {
            match r.next_sample() {
                None => return Ok(None),
                Some(Ok(s)) => return Ok(Some(s)),
                Some(Err(e)) if skip && e.kind().skippable() => {}
                Some(Err(e)) => return Err(RunFailure::Fault(e.to_string())),
            }
        }
    };
    let aiding = |t_ns: i64, height: f64, next_seq: u64, eos: bool| HeightAiding {
        header: Header {
            imu_seq: next_seq,
            sensor_time_ns: t_ns,
            flags: if eos {
                ins_messages::HEADER_END_OF_STREAM
            } else {
                0
            },
            ..Header::default()
        },
        height,
        sigma: cli.baro_sigma_m,
    };
    let mut pending = pull(&mut baro)?;
    if pending.is_none() {
        stages.navigation.push_aiding(aiding(0, 0.0, 0, true));
    }
    let mut gnss = ins_driver::process::open_gnss(cli).map_err(|e| match e {
        ins_driver::process::DriverError::Setup(m) => RunFailure::Setup(m),
        e => RunFailure::Input(e.to_string()),
    })?;
    let gnss_end = |seq: u64, t: i64| ins_messages::GnssFix {
        header: Header {
            imu_seq: seq,
            sensor_time_ns: t,
            flags: ins_messages::HEADER_END_OF_STREAM,
            ..Header::default()
        },
        ..ins_messages::GnssFix::default()
    };
    // Open until its end is handed over; without --gnss (or with no fixes) at once.
    let mut gnss_open = true;
    if gnss.as_ref().is_none_or(|g| g.is_exhausted()) {
        stages.fix(&gnss_end(0, 0));
        gnss_open = false;
    }
    let mut cutter = ins_driver::process::Cutter::new(cli.checkpoint_s);
    let (mut next_seq, mut last_t) = (0u64, 0i64);
    let mut error = None;
    while let Some(item) = source.next_sample() {
        let (record, truth) = match item {
            Ok(x) => x,
            Err(e) => {
                let e = ins_driver::process::DriverError::Input(e);
                error = Some(
                    ins_driver::process::error_report_json(&e, next_seq)
                        .unwrap_or_else(|| serde_json::json!({ "message": e.to_string() })),
                );
                break;
            }
        };
        while let Some(b) = pending.filter(|b| b.t_ns < record.t_ns) {
            stages
                .navigation
                .push_aiding(aiding(b.t_ns, b.height_m, next_seq, false));
            pending = pull(&mut baro)?;
            if pending.is_none() {
                stages
                    .navigation
                    .push_aiding(aiding(b.t_ns, 0.0, next_seq, true));
            }
        }
        if let Some(feed) = gnss.as_mut().filter(|_| gnss_open) {
            let mut any = false;
            loop {
                match feed.take_before(Some(record.t_ns), next_seq) {
                    Ok(Some(f)) => {
                        stages.fix(&f);
                        any = true;
                    }
                    Ok(None) => {
                        let prev = (next_seq > 0).then_some(last_t);
                        if let Some(mark) = feed.mark(record.t_ns, prev, next_seq).filter(|_| !any)
                        {
                            stages.fix(&mark);
                        }
                        if feed.is_exhausted() {
                            // As the driver: the end as soon as the fixes are exhausted.
                            stages.fix(&gnss_end(next_seq, last_t));
                            gnss_open = false;
                        }
                        break;
                    }
                    Err(e) => {
                        let e = ins_driver::process::DriverError::Gnss(e);
                        error = Some(
                            ins_driver::process::error_report_json(&e, next_seq)
                                .unwrap_or_else(|| serde_json::json!({ "message": e.to_string() })),
                        );
                        break;
                    }
                }
            }
            if error.is_some() {
                break;
            }
        }
        let mut raw: RawImu = ins_driver::process::raw_imu(&record, 0);
        if cutter.is_cut(record.t_ns) {
            raw.header.flags |= ins_messages::HEADER_CUT;
        }
        if let Some(t) = truth {
            let ts: TruthSample = ins_driver::process::truth_sample(&t, raw.header);
            keeper.truth.on_truth(ts);
            if let Some(s) = keeper.nav_start {
                keeper.truth.locate_start(s);
            }
        }
        let (corrected, _) = stages.calibration.step(&raw);
        stages.corrected(&corrected, keeper)?;
        if let Some(s) = keeper.nav_start {
            keeper.truth.locate_start(s);
        }
        next_seq = record.seq + 1;
        last_t = record.t_ns;
    }
    while let Some(b) = pending {
        stages
            .navigation
            .push_aiding(aiding(b.t_ns, b.height_m, next_seq, false));
        pending = pull(&mut baro)?;
        if pending.is_none() {
            stages
                .navigation
                .push_aiding(aiding(b.t_ns, 0.0, next_seq, true));
        }
    }
    if let Some(feed) = gnss.as_mut().filter(|_| gnss_open) {
        while let Ok(Some(f)) = feed.take_before(None, next_seq) {
            stages.fix(&f);
        }
        stages.fix(&gnss_end(next_seq, last_t));
    }
    let eos = RawImu {
        header: Header {
            imu_seq: next_seq,
            sensor_time_ns: last_t,
            flags: ins_messages::HEADER_END_OF_STREAM
                | if error.is_some() {
                    ins_messages::HEADER_STREAM_ERROR
                } else {
                    0
                },
            ..Header::default()
        },
        ..RawImu::default()
    };
    let corrected = stages.calibration.end_of_stream(&eos);
    stages.corrected(&corrected, keeper)?;
    stages.pump(keeper)?;
    Ok(error)
}
