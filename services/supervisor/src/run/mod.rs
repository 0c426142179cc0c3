//! `ins run`: starts the stages, sequences the modes, writes the solution and the summary.
//!
//! [`run`] follows the protocol of the README ("Processes and services"): the supervisor's
//! ports, the first mode command (history 1, so every stage finds it), the stages (consumers
//! first; the driver waits until all of them are ready), the start-up handshake, then the
//! event loop of [`event_loop::Supervisor`] until the data has ended or a fault, and the
//! summary.

mod event_loop;
mod out_dir;
mod persist;
mod ports;
mod stage_args;

use std::time::Duration;

use ins_messages::{Mode, StageState};
use ins_runtime::Domain;
use ins_runtime::cleanup::cleanup_dead_nodes;

use crate::checkpoints::CheckpointKeeper;
use crate::commander::Commander;
use crate::launch::{LaunchPlan, SourcePlan};
use crate::output::SolutionWriter;
use crate::process::Children;
use crate::summary::{print_summary, summary_json};
pub use event_loop::Carried;
use event_loop::Supervisor;
pub use out_dir::{OutputLock, prepare_output};
pub use persist::{ResumeState, StoredRun, read_plan, read_resume};
use ports::Ports;
pub use stage_args::stage_args;

/// Options of `ins run` beyond the launch file.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Skip the alignment and navigate from this attitude (roll, pitch, heading [deg]).
    pub initial_attitude: Option<[f64; 3]>,
    /// Initial velocity East, North, Up [m/s] with `initial_attitude`.
    pub initial_velocity: [f64; 3],
    /// Everything in this process, without shared memory (`--in-process`).
    pub in_process: bool,
    /// The plan and options as given, stored in `DIR/state/` for `--resume`.
    pub stored: Option<StoredRun>,
    /// Continue the persisted cut of a run whose supervisor was killed.
    pub resume: Option<ResumeState>,
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunFailure {
    /// Setting up the shared memory or a stage failed.
    #[error("{0}")]
    Setup(String),
    /// The run ended in a fault.
    #[error("{0}")]
    Fault(String),
    /// The input stopped on an error (a malformed line, NaN, time going backwards, …): the
    /// rows before it were written; the message names the file, the line, the problem and
    /// how much was not read (exit status 4).
    #[error("the input {0}")]
    Input(String),
    /// Interrupted by SIGINT/SIGTERM.
    #[error("interrupted; outputs so far were written")]
    Interrupted,
    /// An output could not be written (a full disk, a write error) and the run stopped: the
    /// message names the file, the error and how to continue (exit status 5).
    #[error("cannot write the outputs: {0}")]
    Output(String),
    /// The run completed and its solution is whole, but its recording is not: inputs the
    /// recorder missed or dropped at its queue's bound (exit status 3).
    #[error("{0}")]
    RecordingIncomplete(String),
    /// The run completed, but samples were lost on the way (exit status 3).
    #[error(
        "{lost} of {read} IMU samples were lost on the way (see the summary for where); the \
         solution has gaps"
    )]
    Lost {
        /// Samples lost.
        lost: u64,
        /// Samples read.
        read: u64,
    },
}

/// Runs a checked launch plan. Returns the summary JSON.
pub fn run(plan: &LaunchPlan, opts: &RunOptions) -> Result<serde_json::Value, RunFailure> {
    let t0 = std::time::Instant::now();
    let mark =
        |what: &str| tracing::debug!(elapsed_ms = t0.elapsed().as_secs_f64() * 1e3, "{what}");
    let unlocked;
    let plan = match plan.runtime.mlock {
        // The supervisor's own memory first; the stages lock theirs (`--mlock`) unless the
        // system refused it here already (the same limits: one warning, not seven).
        true => match ins_runtime::memlock::lock_all_memory() {
            Ok(()) => plan,
            Err(e) => {
                eprintln!("ins: warning: {e}");
                unlocked = LaunchPlan {
                    runtime: ins_runtime::config::RuntimeConfig {
                        mlock: false,
                        ..plan.runtime.clone()
                    },
                    ..plan.clone()
                };
                &unlocked
            }
        },
        false => plan,
    };
    let domain = open_domain(plan)?;
    // So that the run can be watched: `ins status --domain NAME`, `ins echo`, `ins hz`.
    eprintln!("ins: domain {domain}");
    mark("domain");
    let ports = Ports::open(plan, &domain)?;
    let aligning = opts.initial_attitude.is_none();
    let mut commander = Commander::new(&ports.mode, plan.site);
    let resume = match resume_inputs(plan, opts) {
        Ok(r) => r,
        Err(e) => {
            drop(ports);
            remove_domain(&domain);
            return Err(e);
        }
    };
    let navigate = match &resume {
        // The commands in force are published again from the snapshot.
        Some(_) => navigate_command(&mut commander, opts, false),
        None => navigate_command(&mut commander, opts, true),
    };
    mark("ports");
    let report = crate::live::report_path(&plan.runtime.domain);
    if plan.source.is_live() {
        // An earlier run's report of the same domain name is not this run's.
        let _ = std::fs::remove_file(&report);
    }
    let error_report = crate::live::error_report_path(&plan.runtime.domain);
    // An earlier run's report of the same domain name is not this run's.
    let _ = std::fs::remove_file(&error_report);
    let _ = std::fs::remove_file(crate::live::aiding_report_path(&plan.runtime.domain));
    let recording = match crate::recording::start(plan, &domain, opts) {
        Ok(r) => r,
        Err(e) => {
            // Nothing started: the domain goes with the ports.
            drop(ports);
            remove_domain(&domain);
            return Err(e);
        }
    };
    let mut children = start_stages(plan, aligning, resume.as_ref().map(|r| &r.restore))?;
    mark("stages started");
    let simulated = matches!(plan.source, SourcePlan::Sim { .. });
    let stages = children.iter().count();
    let opened = ports
        .connect(&mut children, aligning, simulated, stages)
        .and_then(|()| open_writer(plan, resume.as_ref().map(|r| &r.snapshot.writer)))
        .and_then(|w| {
            let mut k = CheckpointKeeper::new(plan.output_dir.as_deref())
                .map_err(|e| RunFailure::Setup(format!("cannot create the state folder: {e}")))?;
            for cp in resume.iter().flat_map(|r| r.checkpoints.values()) {
                k.on_checkpoint(cp);
            }
            if let (Some(stored), Some(_)) = (&opts.stored, &plan.output_dir) {
                persist::write_plan(k.dir(), stored).map_err(RunFailure::Setup)?;
            }
            Ok((w, k))
        })
        .and_then(|x| {
            // The recorder is connected before the driver may start (it waits for us).
            recording.as_ref().map_or(Ok(()), |r| r.wait_ready())?;
            Ok(x)
        });
    let (writer, keeper) = match opened {
        Ok(x) => x,
        Err(e) => {
            children.shutdown(Duration::from_secs(2));
            drop(ports);
            drop(recording);
            remove_domain(&domain);
            return Err(e);
        }
    };
    ports.stage.set_state(StageState::Ready);
    mark("connected");
    let mut sup = Supervisor::new(plan, &domain, commander, children, writer, keeper, navigate);
    sup.tap = recording.as_ref().and_then(|r| r.tap());
    if let Some(r) = &resume {
        sup.apply(&r.snapshot, &ports);
        eprintln!(
            "ins: resuming at sample {} ({} rows already in solution.csv)",
            r.snapshot.next_seq,
            r.snapshot.writer.rows()
        );
    }
    let mut end = ports
        .stage
        .run(&ports.wakeables(), |_wake| sup.step(&ports));
    if plan.source.is_live() && matches!(end, Ok(ins_runtime::RunEnd::Terminated)) {
        // A live run ends on SIGINT/SIGTERM: the driver ends its streams and the pipeline
        // flushes, so the outputs are complete.
        if let Err(e) = sup.drain_live(&ports) {
            sup.fault
                .get_or_insert(format!("supervisor loop failed: {e}"));
        }
        end = Ok(ins_runtime::RunEnd::Finished);
    }
    mark("data done");
    sup.stop(&ports);
    mark("stages stopped");
    let interrupted = match end {
        Ok(ins_runtime::RunEnd::Terminated) => true,
        Ok(_) => false,
        Err(e) => {
            sup.fault
                .get_or_insert(format!("supervisor loop failed: {e}"));
            false
        }
    };
    let recorded = recording.map(|r| r.finish(sup.tap.take()));
    let mut record = sup.record();
    if plan.source.is_live() {
        record.input = crate::live::take_report(&report);
    }
    if let Some(e) = crate::live::take_report(&error_report) {
        record.input_error = Some(e);
    }
    if plan.aiding.is_some() {
        record.aiding =
            crate::live::take_report(&crate::live::aiding_report_path(&plan.runtime.domain));
    }
    let mut summary = summary_json(&record);
    if let Some(r) = recorded
        && let Err(e) = crate::recording::report(&mut summary, r)
    {
        sup.write_error.get_or_insert(e);
    }
    write_summary(&mut sup, plan, &mut summary);
    print_summary(&summary);
    if aligning && !sup.aligned() && sup.fault.is_none() && !interrupted {
        eprintln!(
            "ins: warning: the data ended during {} before the alignment completed; nothing was \
             navigated (give more data or shorten the mode plan)",
            sup.mode().name()
        );
    }
    let result = outcome(&sup, interrupted, &summary, plan);
    if matches!(
        result,
        Ok(()) | Err(RunFailure::Lost { .. } | RunFailure::RecordingIncomplete(_))
    ) {
        sup.mark_complete();
    }
    drop(sup);
    drop(ports);
    remove_domain(&domain);
    mark("domain removed");
    result.map(|()| summary)
}

/// Removes the domain's files once no process of it is left (whoever makes a domain removes
/// it: `IOX2-NOTES.md`, 15); a domain other processes still use is left to them.
fn remove_domain(domain: &Domain) {
    let _ = cleanup_dead_nodes(domain);
    match ins_runtime::cleanup::alive_nodes(domain) {
        Ok(0) => {
            if let Err(e) = ins_runtime::cleanup::remove_domain_files(domain) {
                tracing::warn!("removing the files of domain {domain}: {e}");
            }
        }
        Ok(n) => tracing::info!("domain {domain} still has {n} live node(s): its files stay"),
        Err(e) => tracing::warn!("{e}"),
    }
}

/// The run's domain, after removing the dead nodes an earlier run killed with SIGKILL left
/// (here, in one place).
fn open_domain(plan: &LaunchPlan) -> Result<Domain, RunFailure> {
    let domain = Domain::new(&plan.runtime.domain).map_err(|e| RunFailure::Setup(e.to_string()))?;
    match cleanup_dead_nodes(&domain) {
        Ok(r) if r.removed > 0 => {
            eprintln!("ins: removed {} dead node(s) of an earlier run", r.removed)
        }
        Ok(_) => {}
        Err(e) => tracing::warn!("dead-node clean-up: {e}"),
    }
    Ok(domain)
}

/// The first mode command: coarse leveling from sample 0, or Navigate from the given attitude
/// and velocity when the alignment is skipped (returned). With `publish` false (a resumed
/// run) nothing is published: the commands in force come from the snapshot.
fn navigate_command(
    commander: &mut Commander,
    opts: &RunOptions,
    publish: bool,
) -> Option<ins_messages::ModeCommand> {
    let initial = opts.initial_attitude.map(|att| {
        let q = ins_navmath::rotation::Euler::new(
            att[0].to_radians(),
            att[1].to_radians(),
            att[2].to_radians(),
        )
        .to_quat();
        ([q.w, q.i, q.j, q.k], opts.initial_velocity)
    });
    match (initial, publish) {
        (Some(init), true) => Some(commander.command(Mode::Navigate, 0, Some(init))),
        (Some(init), false) => Some(crate::commander::mode_command(
            1,
            Mode::Navigate,
            0,
            (0.0, 0.0, 0.0),
            Some(init),
        )),
        (None, true) => {
            commander.command(Mode::CoarseLeveling, 0, None);
            None
        }
        (None, false) => None,
    }
}

/// What a resumed run starts from: the supervisor's snapshot, the stages' checkpoints, and
/// the extra arguments of each stage's first start.
struct ResumeInputs {
    snapshot: persist::Snapshot,
    checkpoints: std::collections::BTreeMap<String, ins_messages::Checkpoint>,
    restore: std::collections::BTreeMap<String, Vec<String>>,
}

fn resume_inputs(plan: &LaunchPlan, opts: &RunOptions) -> Result<Option<ResumeInputs>, RunFailure> {
    let Some(state) = &opts.resume else {
        return Ok(None);
    };
    let dir = plan
        .output_dir
        .as_ref()
        .ok_or_else(|| RunFailure::Setup("a resumed run needs its output folder".into()))?
        .join("state");
    let snapshot = state
        .snapshot
        .clone()
        .ok_or_else(|| RunFailure::Setup("the state holds no cut to resume from".into()))?;
    let checkpoints =
        persist::cut_checkpoints(state, &dir).map_err(|e| RunFailure::Setup(e.to_string()))?;
    let active: Vec<String> = plan
        .active_stages(opts.initial_attitude.is_none())
        .iter()
        .map(|s| s.to_string())
        .collect();
    let consumers = event_loop::consumers_of(plan, &active);
    let mut restore = std::collections::BTreeMap::new();
    for (name, cp) in &checkpoints {
        let path = dir.join(format!("{name}.restore"));
        ins_runtime::state_file::write_checkpoint(&path, cp)
            .map_err(|e| RunFailure::Setup(e.to_string()))?;
        let mut extra = vec!["--restore".to_string(), path.display().to_string()];
        if let Some(list) = consumers.get(name).filter(|l| !l.is_empty()) {
            extra.extend(["--consumers".to_string(), list.join(",")]);
        }
        restore.insert(name.clone(), extra);
    }
    Ok(Some(ResumeInputs {
        snapshot,
        checkpoints,
        restore,
    }))
}

/// Starts the stages, consumers first (the alignment only when aligning); the driver waits
/// until all of them report ready.
fn start_stages(
    plan: &LaunchPlan,
    aligning: bool,
    restore: Option<&std::collections::BTreeMap<String, Vec<String>>>,
) -> Result<Children, RunFailure> {
    let active: Vec<&str> = plan.active_stages(aligning);
    let stages = active
        .iter()
        .map(|name| {
            let first = restore
                .and_then(|r| r.get(*name))
                .cloned()
                .unwrap_or_default();
            (
                plan.stages[*name].clone(),
                stage_args(plan, name, &active),
                first,
            )
        })
        .collect();
    Children::start(stages).map_err(RunFailure::Setup)
}

fn open_writer(
    plan: &LaunchPlan,
    resume: Option<&crate::output::WriterState>,
) -> Result<SolutionWriter, RunFailure> {
    let path = plan.output_dir.as_ref().map(|d| d.join("solution.csv"));
    match resume {
        Some(state) => SolutionWriter::resume(path.as_deref(), state),
        None => SolutionWriter::create_columns(
            path.as_deref(),
            plan.source.is_live(),
            plan.aiding.is_some(),
        ),
    }
    .map_err(|e| RunFailure::Setup(format!("cannot write solution.csv: {e}")))
}

/// Writes `summary.json` (with the output error that stopped the run, if any); an error
/// writing it is the run's output error.
fn write_summary(sup: &mut Supervisor, plan: &LaunchPlan, summary: &mut serde_json::Value) {
    if let (Some(e), Some(obj)) = (&sup.write_error, summary.as_object_mut()) {
        obj.insert("output_error".into(), e.clone().into());
    }
    if let Some(dir) = &plan.output_dir {
        let text = serde_json::to_string_pretty(summary).unwrap_or_default();
        let path = dir.join("summary.json");
        if let Err(e) = write_durably(&path, text + "\n") {
            sup.write_error
                .get_or_insert(format!("{}: {e}", path.display()));
        }
    }
}

/// Writes `path` and makes it durable: a full disk shows as an error here, not later.
fn write_durably(path: &std::path::Path, text: String) -> std::io::Result<()> {
    use std::io::Write;
    let mut f = std::fs::File::create(path)?;
    f.write_all(text.as_bytes())?;
    f.sync_data()
}

/// The message of a run stopped by an output error: what failed, and how to continue it.
fn output_failure(e: &str, plan: &LaunchPlan, resumable_from: Option<u64>) -> RunFailure {
    let next = match (&plan.output_dir, resumable_from) {
        (Some(dir), Some(seq)) => format!(
            "the run stopped; once there is space again, `ins run --resume {}` continues it \
             from sample {seq}",
            dir.display()
        ),
        (Some(_), None) => "the run stopped before a cut was persisted: run it again".into(),
        (None, _) => "the run stopped (without --out it cannot be resumed: run it again)".into(),
    };
    RunFailure::Output(format!("{e}; {next}"))
}

/// Why a recording is not the whole run (inputs missed or dropped), if it is not.
fn recording_incomplete(summary: &serde_json::Value) -> Option<String> {
    let rec = summary.get("recording")?;
    let missed = rec["missed"].as_u64().unwrap_or(0);
    let dropped = rec["dropped"].as_u64().unwrap_or(0);
    if missed == 0 && dropped == 0 {
        return None;
    }
    Some(format!(
        "the recording {} is incomplete ({missed} input sample(s) missed, {dropped} message(s) \
         dropped at its queue's bound): it cannot replay this run exactly; the solution itself \
         is complete (see summary.json, recording)",
        rec["file"].as_str().unwrap_or("")
    ))
}

/// The run's result once the summary is out.
fn outcome(
    sup: &Supervisor,
    interrupted: bool,
    summary: &serde_json::Value,
    plan: &LaunchPlan,
) -> Result<(), RunFailure> {
    if let Some(e) = &sup.write_error {
        return Err(output_failure(e, plan, sup.resumable_from()));
    }
    if interrupted {
        return Err(RunFailure::Interrupted);
    }
    if let Some(f) = &sup.fault {
        return Err(RunFailure::Fault(f.clone()));
    }
    if let Some(e) = summary.get("input_error").filter(|v| !v.is_null()) {
        return Err(RunFailure::Input(crate::summary::input_error_line(e)));
    }
    let lost = summary["samples"]["lost"].as_u64().unwrap_or(0);
    if lost > 0 {
        return Err(RunFailure::Lost {
            lost,
            read: summary["samples"]["read"].as_u64().unwrap_or(0),
        });
    }
    if let Some(why) = recording_incomplete(summary) {
        return Err(RunFailure::RecordingIncomplete(why));
    }
    Ok(())
}
