//! `ins run`: starts the stages, sequences the modes, writes the solution and the summary.

use std::collections::{BTreeMap, VecDeque};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use ins_messages::topics::{
    AlignmentTopic, HealthTopic, HeartbeatTopic, ModeCommandTopic, NavigationTopic, TruthTopic,
};
use ins_messages::{
    AlignmentState, CMD_HAS_INITIAL_STATE, HEADER_STREAM_ERROR, HEALTH_FAULT, Header, HealthStatus,
    Heartbeat, Mode, ModeCommand, NavSolution, PROBLEM_IMU_STOPPED, PROBLEM_STAGE_STALE, StageId,
    StageState, TruthSample,
};
use ins_runtime::cleanup::cleanup_dead_nodes;
use ins_runtime::{Domain, Flow, Input, Stage, StageOptions, Wakeable};
use serde_json::json;

use crate::launch::{LaunchPlan, STAGES, SourcePlan};
use crate::output::{Row, SolutionWriter};
use crate::process::{ChildEvent, Supervised, shutdown};
use crate::sequencer::Sequencer;

/// Options of `ins run` beyond the launch file.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Skip the alignment and navigate from this attitude (roll, pitch, heading [deg]).
    pub initial_attitude: Option<[f64; 3]>,
    /// Initial velocity East, North, Up [m/s] with `initial_attitude`.
    pub initial_velocity: [f64; 3],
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
    /// Interrupted by SIGINT/SIGTERM.
    #[error("interrupted; outputs so far were written")]
    Interrupted,
}

/// A run whose stages deliver nothing for this long after the driver ended has stalled.
const STALL_LIMIT: Duration = Duration::from_secs(10);

fn deg(x: f64) -> f64 {
    x.to_degrees()
}

/// What the supervisor remembers of each stage's last heartbeat.
#[derive(Debug, Clone, Copy)]
struct LastBeat {
    hb: Heartbeat,
    /// When it arrived.
    at: Instant,
}

/// Runs a checked launch plan. Returns the summary JSON.
pub fn run(plan: &LaunchPlan, opts: &RunOptions) -> Result<serde_json::Value, RunFailure> {
    let domain = Domain::new(&plan.runtime.domain).map_err(|e| RunFailure::Setup(e.to_string()))?;
    // Dead nodes of an earlier run killed with SIGKILL: removed here, in one place.
    match cleanup_dead_nodes(&domain) {
        Ok(r) if r.removed > 0 => {
            eprintln!("ins: removed {} dead node(s) of an earlier run", r.removed)
        }
        Ok(_) => {}
        Err(e) => tracing::warn!("dead-node clean-up: {e}"),
    }
    let mut options = StageOptions::new(StageId::Supervisor, "supervisor", domain.clone());
    options.cleans_up = true;
    options.heartbeat_period = Duration::from_millis(plan.runtime.heartbeat_ms);
    options.lossless_give_up = Duration::from_millis(plan.runtime.lossless_give_up_ms);
    let stage = Stage::new(options).map_err(|e| RunFailure::Setup(e.to_string()))?;
    let setup = |e: ins_runtime::SetupError| RunFailure::Setup(e.to_string());
    let mode_out = stage.publisher::<ModeCommandTopic>().map_err(setup)?;
    let align_in = stage.subscriber::<AlignmentTopic>().map_err(setup)?;
    let nav_in = stage.subscriber::<NavigationTopic>().map_err(setup)?;
    let truth_in = stage.subscriber::<TruthTopic>().map_err(setup)?;
    let hb_in = stage.subscriber::<HeartbeatTopic>().map_err(setup)?;
    let health_in = stage.subscriber::<HealthTopic>().map_err(setup)?;

    let (lat, lon, h) = plan.site;
    let aligning = opts.initial_attitude.is_none();
    let simulated = matches!(plan.source, SourcePlan::Sim { .. });
    let mut command_id = 0u64;
    let mut publish_mode = |mode: Mode, from_seq: u64, initial: Option<([f64; 4], [f64; 3])>| {
        command_id += 1;
        let mut cmd = ModeCommand {
            header: Header {
                imu_seq: from_seq,
                ..Header::default()
            },
            command_id,
            mode: mode as u32,
            position: [lat.to_radians(), lon.to_radians(), h],
            ..ModeCommand::default()
        };
        if let Some((q, v)) = initial {
            cmd.flags |= CMD_HAS_INITIAL_STATE;
            cmd.q_bn = q;
            cmd.vel_enu = v;
        }
        if let Err(e) = mode_out.publish(cmd) {
            tracing::error!("mode command not published: {e}");
        }
    };
    if let Some(att) = opts.initial_attitude {
        let q = ins_navmath::rotation::Euler::new(
            att[0].to_radians(),
            att[1].to_radians(),
            att[2].to_radians(),
        )
        .to_quat();
        publish_mode(
            Mode::Navigate,
            0,
            Some(([q.w, q.i, q.j, q.k], opts.initial_velocity)),
        );
    } else {
        publish_mode(Mode::CoarseLeveling, 0, None);
    }

    // The stages, consumers first; the driver waits until all of them report ready.
    let active: Vec<&str> = STAGES
        .iter()
        .copied()
        .filter(|s| aligning || *s != "alignment")
        .collect();
    let mut children: Vec<Supervised> = Vec::new();
    for name in &active {
        let sp = plan.stages[*name].clone();
        let args = stage_args(plan, name, &active);
        let mut c = Supervised::new(sp, args);
        tracing::debug!(stage = name, "starting {}", c.command_line());
        c.start().map_err(|e| {
            RunFailure::Setup(format!(
                "cannot start stage {name} ({}): {e}",
                c.command_line()
            ))
        })?;
        children.push(c);
    }

    let connect_deadline = Instant::now() + Duration::from_secs(30);
    let connect = |input: &dyn Connect, children: &mut Vec<Supervised>| -> Result<(), RunFailure> {
        loop {
            if input.try_connect(Duration::from_millis(100))? {
                return Ok(());
            }
            for c in children.iter_mut() {
                for ev in c.poll(false) {
                    if let ChildEvent::Exited { name, status, .. } = ev {
                        return Err(RunFailure::Setup(format!(
                            "stage {name} exited during start-up ({status})"
                        )));
                    }
                }
            }
            if Instant::now() >= connect_deadline {
                return Err(RunFailure::Setup(format!(
                    "no publisher on {} within 30 s: a stage did not start",
                    input.name()
                )));
            }
        }
    };
    let start_result = (|| {
        if aligning {
            connect(&align_in, &mut children)?;
        }
        connect(&nav_in, &mut children)?;
        connect(&health_in, &mut children)?;
        if simulated {
            connect(&truth_in, &mut children)?;
        }
        Ok(())
    })();
    if let Err(e) = start_result {
        shutdown(&mut children, Duration::from_secs(2));
        let _ = cleanup_dead_nodes(&domain);
        return Err(e);
    }
    stage.set_state(StageState::Ready);

    let solution_path = plan.output_dir.as_ref().map(|d| d.join("solution.csv"));
    let mut writer = SolutionWriter::create(solution_path.as_deref())
        .map_err(|e| RunFailure::Setup(format!("cannot write solution.csv: {e}")))?;
    let mut sequencer = Sequencer::new(plan.mode_plan.clone());
    let mut last_checkpoint: Option<AlignmentState> = None;
    let mut navigate_report: Option<AlignmentState> = None;
    let mut nav_start: Option<u64> = if aligning { None } else { Some(0) };
    let mut last_nav: Option<NavSolution> = None;
    let mut first_nav: Option<NavSolution> = None;
    let mut truth: VecDeque<TruthSample> = VecDeque::new();
    let mut truth_at_start: Option<TruthSample> = None;
    let mut last_truth: Option<TruthSample> = None;
    let mut beats: BTreeMap<String, LastBeat> = BTreeMap::new();
    let mut last_health: Option<HealthStatus> = None;
    let mut nav_done = false;
    let mut align_done = !aligning;
    let mut stream_error = false;
    let mut fault: Option<String> = None;
    let mut done_at: Option<Instant> = None;
    let mut write_error: Option<String> = None;
    let progress = std::io::stderr().is_terminal();
    let mut last_progress = Instant::now();
    let started = Instant::now();
    let mut last_data_at = Instant::now();
    let stale_after = Duration::from_millis(plan.runtime.stale_after_ms);

    let inputs: [&dyn Wakeable; 5] = [&align_in, &nav_in, &truth_in, &hb_in, &health_in];
    let end = stage.run(&inputs, |_wake| {
        mode_out.update_connections();
        let mut got_data = false;
        // Alignment reports: rows, and the sequence at checkpoints.
        while let Some(r) = align_in.receive()? {
            got_data = true;
            if r.header.is_end_of_stream() {
                align_done = true;
                stream_error |= r.header.flags & HEADER_STREAM_ERROR != 0;
                if nav_start.is_none() && fault.is_none() {
                    // The data ended during the alignment: no navigation will come.
                    publish_mode(Mode::Idle, r.header.imu_seq, None);
                }
                continue;
            }
            if nav_start.is_some() || fault.is_some() {
                continue;
            }
            if let Err(e) = writer.push(alignment_row(&r, plan.site)) {
                write_error = Some(e.to_string());
            }
            if r.flags & ins_messages::ALIGN_CHECKPOINT != 0 {
                last_checkpoint = Some(r);
                let d = sequencer.on_checkpoint(&r);
                let next = r.header.imu_seq + 1;
                match d.mode {
                    Mode::Navigate => {
                        navigate_report = Some(r);
                        nav_start = Some(next);
                        publish_mode(Mode::Navigate, next, Some((r.q_bn, [0.0; 3])));
                    }
                    Mode::Fault => {
                        let why = d
                            .transition
                            .as_ref()
                            .map(|t| t.reason.clone())
                            .unwrap_or_default();
                        fault = Some(format!("alignment fault: {why}"));
                        publish_mode(Mode::Fault, next, None);
                    }
                    m => publish_mode(m, next, None),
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
        }
        while let Some(n) = nav_in.receive()? {
            got_data = true;
            if n.header.is_end_of_stream() {
                nav_done = true;
                stream_error |= n.header.flags & HEADER_STREAM_ERROR != 0;
                continue;
            }
            if nav_start.is_none_or(|s| n.header.imu_seq < s) {
                continue;
            }
            if first_nav.is_none() {
                first_nav = Some(n);
            }
            if let Err(e) = writer.push(nav_row(&n)) {
                write_error = Some(e.to_string());
            }
            last_nav = Some(n);
        }
        while let Some(t) = truth_in.receive()? {
            if t.header.is_end_of_stream() {
                continue;
            }
            last_truth = Some(t);
            truth.push_back(t);
            if truth.len() > 65_536 {
                truth.pop_front();
            }
        }
        if truth_at_start.is_none()
            && let Some(s) = nav_start
        {
            // The truth of the last aligned sample (the navigation's initial state).
            let want = s.saturating_sub(1);
            truth_at_start = truth.iter().find(|t| t.header.imu_seq == want).copied();
        }
        while let Some(hb) = hb_in.receive()? {
            beats.insert(
                hb.instance_name().to_string(),
                LastBeat {
                    hb,
                    at: Instant::now(),
                },
            );
        }
        // A stage past its start-up whose heartbeat stopped is hung: kill it, so its
        // restart policy applies (the health stage reports the same, but may itself be the
        // one that hangs).
        for c in children.iter() {
            if let (Some(pid), Some(b)) = (c.pid(), beats.get(&c.plan.name))
                && b.hb.pid == pid
                && matches!(
                    StageState::from_wire(b.hb.state),
                    Some(StageState::Ready | StageState::Running)
                )
                && b.at.elapsed() > stale_after
            {
                eprintln!(
                    "ins: stage {} sent no heartbeat for {} ms; killing it",
                    c.plan.name,
                    b.at.elapsed().as_millis()
                );
                c.signal(libc::SIGKILL);
            }
        }
        while let Some(hs) = health_in.receive()? {
            if hs.header.is_end_of_stream() {
                // The final status: its counters cover the whole run.
                last_health = Some(hs);
                continue;
            }
            if hs.level == HEALTH_FAULT
                && hs.problems & PROBLEM_IMU_STOPPED != 0
                && !nav_done
                && fault.is_none()
            {
                fault = Some("health: the IMU stream stopped".into());
                publish_mode(Mode::Fault, hs.header.imu_seq + 1, None);
            }
            if hs.problems & PROBLEM_STAGE_STALE != 0 {
                for (i, sh) in hs.stages.iter().enumerate() {
                    if sh.stale != 0
                        && let Some(id) = StageId::from_wire(i as u16)
                        && let Some(c) = children.iter().find(|c| c.plan.name == id.name())
                        && c.is_running()
                        && sh.state != StageState::Finished as u32
                    {
                        eprintln!(
                            "ins: stage {} is stale (no heartbeat); killing it",
                            id.name()
                        );
                        c.signal(libc::SIGKILL);
                    }
                }
            }
            last_health = Some(hs);
        }
        let run_ending = nav_done || fault.is_some();
        for c in children.iter_mut() {
            for ev in c.poll(run_ending) {
                match ev {
                    ChildEvent::Exited {
                        name,
                        status,
                        success,
                        restart_in,
                    } => {
                        if !success {
                            // Its node is dead: remove its resources before anything waits on it.
                            let _ = cleanup_dead_nodes(&domain);
                        }
                        match restart_in {
                            Some(d) => {
                                eprintln!(
                                    "ins: stage {name} ended ({status}); restarting in {} ms",
                                    d.as_millis()
                                );
                            }
                            None if !success => {
                                eprintln!("ins: stage {name} ended ({status})");
                                if name != "driver" && fault.is_none() && !run_ending {
                                    fault = Some(format!(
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
        if progress && last_progress.elapsed() >= Duration::from_millis(500) {
            last_progress = Instant::now();
            let t = last_nav
                .map(|n| n.header.sensor_time_ns)
                .or(last_checkpoint.map(|r| r.header.sensor_time_ns))
                .unwrap_or(0) as f64
                * 1e-9;
            eprint!(
                "\rins: sample time {:8.1} s  mode {:<16} wall {:6.1} s ",
                t,
                if nav_start.is_some() {
                    "navigate"
                } else {
                    sequencer.mode().name()
                },
                started.elapsed().as_secs_f64()
            );
        }
        let data_done = nav_done || (align_done && nav_start.is_none());
        if got_data {
            last_data_at = Instant::now();
        }
        let driver_gone = children
            .iter()
            .any(|c| c.plan.name == "driver" && !c.is_running() && !c.restart_pending());
        if driver_gone && !data_done && last_data_at.elapsed() > STALL_LIMIT {
            let running: Vec<&str> = children
                .iter()
                .filter(|c| c.is_running())
                .map(|c| c.plan.name.as_str())
                .collect();
            fault = Some(format!(
                "the pipeline made no progress for {} s after the driver ended; still running: {}",
                STALL_LIMIT.as_secs(),
                running.join(", ")
            ));
            return Ok(Flow::Finish);
        }
        if fault.is_some() {
            return Ok(Flow::Finish);
        }
        if data_done {
            let all_exited = children
                .iter()
                .all(|c| !c.is_running() && !c.restart_pending());
            let since = *done_at.get_or_insert_with(Instant::now);
            if all_exited || since.elapsed() > Duration::from_secs(5) {
                return Ok(Flow::Finish);
            }
        }
        Ok(Flow::Continue)
    });
    if progress {
        eprintln!();
    }
    // Drain the last heartbeats (final counters) before stopping the children.
    shutdown(&mut children, Duration::from_secs(3));
    while let Ok(Some(hb)) = hb_in.receive() {
        beats.insert(
            hb.instance_name().to_string(),
            LastBeat {
                hb,
                at: Instant::now(),
            },
        );
    }
    let _ = cleanup_dead_nodes(&domain);
    if let Err(e) = writer.finish() {
        write_error = Some(e.to_string());
    }
    let interrupted = match end {
        Ok(ins_runtime::RunEnd::Terminated) => true,
        Ok(_) => false,
        Err(e) => {
            fault.get_or_insert(format!("supervisor loop failed: {e}"));
            false
        }
    };

    // Summary.
    let align_json = navigate_report.or(last_checkpoint).map(|r| {
        json!({
            "roll_deg": deg(r.euler[0]),
            "pitch_deg": deg(r.euler[1]),
            "heading_deg": deg(r.euler[2]).rem_euclid(360.0),
            "sigma_deg": [deg(r.sigma[0]), deg(r.sigma[1]), deg(r.sigma[2])],
            "at_t_s": r.header.sensor_time_ns as f64 * 1e-9,
            "imu_seq": r.header.imu_seq,
            "completed": navigate_report.is_some(),
        })
    });
    let truth_errors = match (navigate_report, truth_at_start) {
        (Some(r), Some(t)) => Some(json!({
            "roll_err_deg": deg(r.euler[0] - t.euler[0]),
            "pitch_err_deg": deg(r.euler[1] - t.euler[1]),
            "heading_err_deg": deg(wrap_pi(r.euler[2] - t.euler[2])),
        })),
        _ => None,
    };
    let nav_drift = match (last_nav, last_truth) {
        (Some(n), Some(t)) if t.header.imu_seq == n.header.imu_seq => {
            let ell = ins_navmath::earth::Ellipsoid::WGS84;
            let (rm, rn) = ell.radii(t.lat);
            let dn = (n.lat - t.lat) * (rm + t.height);
            let de = wrap_pi(n.lon - t.lon) * (rn + t.height) * t.lat.cos();
            Some(json!({
                "horizontal_m": dn.hypot(de),
                "north_m": dn,
                "east_m": de,
                "height_m": n.height - t.height,
                "velocity_err_mps": [n.vel_enu[0]-t.vel_enu[0], n.vel_enu[1]-t.vel_enu[1], n.vel_enu[2]-t.vel_enu[2]],
                "navigated_s": (n.header.sensor_time_ns - first_nav.map(|f| f.header.sensor_time_ns).unwrap_or(n.header.sensor_time_ns)) as f64 * 1e-9,
            }))
        }
        _ => None,
    };
    let mut stages_json = serde_json::Map::new();
    let mut dropped_total = 0u64;
    for c in &children {
        let hb = beats.get(&c.plan.name).map(|b| b.hb);
        if let Some(hb) = &hb {
            dropped_total += hb.dropped;
        }
        stages_json.insert(
            c.plan.name.clone(),
            json!({
                "exe": c.plan.exe.display().to_string(),
                "exit": c.last_exit,
                "restarts": c.restart_count,
                "received": hb.map(|h| h.received),
                "published": hb.map(|h| h.published),
                "dropped": hb.map(|h| h.dropped),
                "errors": hb.map(|h| h.errors),
                "proc_mean_us": hb.map(|h| h.proc_mean_ns as f64 / 1e3),
                "proc_max_us": hb.map(|h| h.proc_max_ns as f64 / 1e3),
            }),
        );
    }
    // IMU samples the driver published, as counted by the health stage (which reads them all).
    let read = last_health.map(|h| h.imu_samples).unwrap_or(0);
    let processed = last_nav
        .map(|n| n.header.imu_seq + 1)
        .or(last_checkpoint.map(|r| r.header.imu_seq + 1))
        .unwrap_or(0);
    let summary = json!({
        "launch": plan.origin,
        "domain": domain.as_str(),
        "alignment": align_json,
        "alignment_vs_truth": truth_errors,
        "transitions": sequencer.transitions.iter().map(|t| json!({
            "imu_seq": t.imu_seq, "t_s": t.t_s, "from": t.from.name(), "to": t.to.name(), "reason": t.reason,
        })).collect::<Vec<_>>(),
        "navigation": last_nav.map(|n| json!({
            "final_lat_deg": deg(n.lat), "final_lon_deg": deg(n.lon), "final_h_m": n.height,
            "final_vel_enu": n.vel_enu,
        })),
        "navigation_vs_truth": nav_drift,
        "samples": { "read": read, "processed": processed, "dropped": dropped_total },
        "rows": writer.rows(),
        "health": last_health.map(|hs| json!({
            "level": hs.level, "problems": hs.problems, "imu_gaps": hs.imu_gaps,
            "latency_p50_us": hs.latency_p50_ns as f64 / 1e3, "latency_p99_us": hs.latency_p99_ns as f64 / 1e3,
        })),
        "stages": stages_json,
        "wall_s": started.elapsed().as_secs_f64(),
        "fault": fault,
        "input_error": stream_error,
    });
    if let Some(dir) = &plan.output_dir {
        let text = serde_json::to_string_pretty(&summary).unwrap_or_default();
        if let Err(e) = std::fs::write(dir.join("summary.json"), text + "\n") {
            write_error = Some(format!("summary.json: {e}"));
        }
    }
    print_summary(&summary);
    if aligning && navigate_report.is_none() && fault.is_none() && !interrupted {
        eprintln!(
            "ins: warning: the data ended during {} before the alignment completed; nothing was \
             navigated (give more data or shorten the mode plan)",
            sequencer.mode().name()
        );
    }
    if let Some(e) = write_error {
        return Err(RunFailure::Fault(format!("cannot write the outputs: {e}")));
    }
    if interrupted {
        return Err(RunFailure::Interrupted);
    }
    if let Some(f) = fault {
        return Err(RunFailure::Fault(f));
    }
    if let Some(d) = children.iter().find(|c| c.plan.name == "driver")
        && d.last_success == Some(false)
    {
        return Err(RunFailure::Fault(format!(
            "the driver stopped on bad input ({}); the samples before the error were processed",
            d.last_exit.clone().unwrap_or_default()
        )));
    }
    Ok(summary)
}

fn wrap_pi(x: f64) -> f64 {
    let y = (x + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI);
    y - std::f64::consts::PI
}

fn alignment_row(r: &AlignmentState, site: (f64, f64, f64)) -> Row {
    Row {
        imu_seq: r.header.imu_seq,
        t_ns: r.header.sensor_time_ns,
        lat_deg: site.0,
        lon_deg: site.1,
        h_m: site.2,
        vel: [0.0; 3],
        rpy_deg: [deg(r.euler[0]), deg(r.euler[1]), deg(r.euler[2])],
        mode: Mode::from_wire(r.phase).map(Mode::name).unwrap_or("idle"),
    }
}

fn nav_row(n: &NavSolution) -> Row {
    Row {
        imu_seq: n.header.imu_seq,
        t_ns: n.header.sensor_time_ns,
        lat_deg: deg(n.lat),
        lon_deg: deg(n.lon),
        h_m: n.height,
        vel: n.vel_enu,
        rpy_deg: [deg(n.euler[0]), deg(n.euler[1]), deg(n.euler[2])],
        mode: Mode::Navigate.name(),
    }
}

fn print_summary(s: &serde_json::Value) {
    println!("== ins run summary ==");
    if let Some(a) = s.get("alignment").filter(|v| !v.is_null()) {
        println!(
            "alignment: roll {:.4}°  pitch {:.4}°  heading {:.4}°  (1σ {:.4}°/{:.4}°/{:.4}°)",
            a["roll_deg"].as_f64().unwrap_or(f64::NAN),
            a["pitch_deg"].as_f64().unwrap_or(f64::NAN),
            a["heading_deg"].as_f64().unwrap_or(f64::NAN),
            a["sigma_deg"][0].as_f64().unwrap_or(f64::NAN),
            a["sigma_deg"][1].as_f64().unwrap_or(f64::NAN),
            a["sigma_deg"][2].as_f64().unwrap_or(f64::NAN),
        );
    }
    if let Some(e) = s.get("alignment_vs_truth").filter(|v| !v.is_null()) {
        println!(
            "alignment error vs truth: roll {:.5}°  pitch {:.5}°  heading {:.5}°",
            e["roll_err_deg"].as_f64().unwrap_or(f64::NAN),
            e["pitch_err_deg"].as_f64().unwrap_or(f64::NAN),
            e["heading_err_deg"].as_f64().unwrap_or(f64::NAN)
        );
    }
    if let Some(d) = s.get("navigation_vs_truth").filter(|v| !v.is_null()) {
        println!(
            "navigation drift after {:.0} s: horizontal {:.2} m (N {:.2}, E {:.2}), height {:.2} m",
            d["navigated_s"].as_f64().unwrap_or(0.0),
            d["horizontal_m"].as_f64().unwrap_or(f64::NAN),
            d["north_m"].as_f64().unwrap_or(f64::NAN),
            d["east_m"].as_f64().unwrap_or(f64::NAN),
            d["height_m"].as_f64().unwrap_or(f64::NAN)
        );
    }
    if let Some(h) = s.get("health").filter(|v| !v.is_null()) {
        let level = match h["level"].as_u64() {
            Some(0) => "ok",
            Some(1) => "degraded",
            _ => "fault",
        };
        let bits = h["problems"].as_u64().unwrap_or(0) as u32;
        let names: Vec<&str> = [
            (ins_messages::PROBLEM_IMU_STOPPED, "imu stopped"),
            (ins_messages::PROBLEM_STAGE_STALE, "stage stale"),
            (ins_messages::PROBLEM_IMU_GAPS, "imu gaps"),
            (ins_messages::PROBLEM_IMU_STATUS, "imu saturated/invalid"),
            (ins_messages::PROBLEM_DROPPED, "samples dropped"),
            (ins_messages::PROBLEM_LATENCY, "latency above limit"),
        ]
        .iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, n)| *n)
        .collect();
        println!(
            "health: {level}{}; end-to-end latency p50 {:.0} us, p99 {:.0} us",
            if names.is_empty() {
                String::new()
            } else {
                format!(" ({})", names.join(", "))
            },
            h["latency_p50_us"].as_f64().unwrap_or(0.0),
            h["latency_p99_us"].as_f64().unwrap_or(0.0)
        );
    }
    println!(
        "samples: read {}, processed {}, dropped {}; rows {}; wall {:.1} s",
        s["samples"]["read"],
        s["samples"]["processed"],
        s["samples"]["dropped"],
        s["rows"],
        s["wall_s"].as_f64().unwrap_or(0.0)
    );
}

/// The arguments the supervisor gives a stage.
fn stage_args(plan: &LaunchPlan, name: &str, active: &[&str]) -> Vec<String> {
    let rt = &plan.runtime;
    let mut a: Vec<String> = vec![
        "--domain".into(),
        rt.domain.clone(),
        "--instance".into(),
        name.into(),
        "--heartbeat-ms".into(),
        rt.heartbeat_ms.to_string(),
        "--lossless-give-up-ms".into(),
        rt.lossless_give_up_ms.to_string(),
        "--log-format".into(),
        match rt.log_format {
            ins_runtime::logging::LogFormat::Human => "human".into(),
            ins_runtime::logging::LogFormat::Json => "json".into(),
        },
    ];
    let (lat, lon, h) = plan.site;
    let site = |a: &mut Vec<String>| {
        a.extend([
            "--lat".into(),
            lat.to_string(),
            "--lon".into(),
            lon.to_string(),
            "--height".into(),
            h.to_string(),
        ]);
    };
    match name {
        "driver" => {
            match &plan.source {
                SourcePlan::Sim {
                    grade,
                    duration_s,
                    rate_hz,
                    attitude_deg,
                    seed,
                } => {
                    a.extend(["--sim".into(), "stationary".into()]);
                    site(&mut a);
                    a.extend([
                        "--attitude".into(),
                        format!(
                            "{},{},{}",
                            attitude_deg[0], attitude_deg[1], attitude_deg[2]
                        ),
                        "--duration-s".into(),
                        duration_s.to_string(),
                        "--rate-hz".into(),
                        rate_hz.to_string(),
                        "--grade".into(),
                        grade.clone(),
                        "--seed".into(),
                        seed.to_string(),
                    ]);
                }
                SourcePlan::Replay { path, format } => {
                    a.extend(["--imu".into(), path.display().to_string()]);
                    if let Some(f) = format {
                        a.extend(["--imu-format".into(), f.clone()]);
                    }
                }
            }
            if let Some(b) = &plan.baro {
                a.extend(["--baro".into(), b.display().to_string()]);
            }
            if let Some(s) = plan.speed {
                a.extend(["--speed".into(), s.to_string()]);
            }
            let mut ready: Vec<String> = active
                .iter()
                .filter(|s| **s != "driver")
                .map(|s| s.to_string())
                .collect();
            ready.push("supervisor".into());
            a.extend(["--wait-ready".into(), ready.join(",")]);
        }
        "alignment" => {
            site(&mut a);
            a.extend([
                "--checkpoint-s".into(),
                plan.mode_plan.checkpoint_s.to_string(),
            ]);
        }
        "navigation" if plan.baro.is_some() => a.push("--baro".into()),
        "health" => {
            a.extend([
                "--stale-after-ms".into(),
                rt.stale_after_ms.to_string(),
                "--imu-timeout-ms".into(),
                plan.mode_plan.imu_stopped_ms.to_string(),
            ]);
            if plan.speed.is_none() {
                // As fast as possible, samples wait in the queues by design.
                a.extend(["--latency-limit-ms".into(), "0".into()]);
            }
        }
        _ => {}
    }
    a.extend(plan.stages[name].args.iter().cloned());
    a
}

/// An input the start-up connects, for one loop over all of them.
trait Connect {
    fn try_connect(&self, slice: Duration) -> Result<bool, RunFailure>;
    fn name(&self) -> String;
}

impl<T: ins_messages::Topic> Connect for Input<T> {
    fn try_connect(&self, slice: Duration) -> Result<bool, RunFailure> {
        match self.connect(slice) {
            Ok(()) => Ok(true),
            Err(ins_runtime::ReceiveError::NoPublisher { .. }) => Ok(false),
            Err(ins_runtime::ReceiveError::Interrupted) => Err(RunFailure::Interrupted),
            Err(e) => Err(RunFailure::Setup(e.to_string())),
        }
    }
    fn name(&self) -> String {
        self.service_name().to_string()
    }
}

/// The output directory is created if needed.
pub fn prepare_output(dir: &PathBuf) -> Result<(), RunFailure> {
    std::fs::create_dir_all(dir)
        .map_err(|e| RunFailure::Setup(format!("cannot create {}: {e}", dir.display())))
}
