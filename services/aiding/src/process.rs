//! The `ins-aiding` process: wires [`AidingLogic`] to the shared-memory services.
//!
//! Inputs: `ins/v1/navigation/solution` (its main input: checkpoints fall on its cut
//! samples), `ins/v1/imu/corrected`, `ins/v1/aiding/gnss`, `ins/v1/supervisor/mode`. Output:
//! `ins/v1/aiding/correction`. At the end (and at every checkpoint) it writes `--report`
//! (JSON): the updates used and rejected per kind, the longest outage, the final σ.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;
use ins_messages::topics::{
    AidingCorrectionTopic, CorrectedImuTopic, GnssTopic, ModeCommandTopic, NavigationTopic,
};
use ins_messages::{StageId, StageState};
use ins_runtime::{Flow, Input, InputPosition, Output, RunEnd, Stage, StageArgs, Wakeable};

use crate::MeasurementKind;
use crate::stage::{AidingConfig, AidingLogic, Progress};

/// Version of the state format of the aiding stage's checkpoints.
pub const STATE_FORMAT: u32 = 1;

/// Corrected samples held at most ahead of the navigation solutions (they come faster).
const IMU_HIGH_WATER: usize = 16_384;

/// Command line of `ins-aiding`.
#[derive(Debug, Parser)]
#[command(
    name = "ins-aiding",
    about = "GNSS/INS aiding stage: an error-state Kalman filter in closed loop with the \
             attitude and navigation stages",
    after_help = "Publishes ins/v1/aiding/correction: for sample k the filter's correction, \
applied by ins-attitude and ins-navigation after their step of sample k + D (--aiding-lag D \
there, `filter.feedback_lag` here), and the promise that no other correction comes up to k + D. \
Exit status: 0 at the end of the stream or on SIGTERM; 1 set-up or runtime error; 2 bad \
arguments.\n\nExample:\n  ins-aiding --domain run1 --config '{\"filter\": {\"feedback_lag\": 64}}'"
)]
pub struct Cli {
    /// Options common to every stage.
    #[command(flatten)]
    pub stage: StageArgs,
    /// The configuration (JSON of `AidingConfig`: `{"filter": {…}, "stage": {…}}`; missing
    /// keys take their defaults).
    #[arg(long, value_name = "JSON", default_value = "{}")]
    pub config: String,
    /// Write the aiding report (JSON) to this file at every checkpoint and at the end.
    #[arg(long, value_name = "PATH")]
    pub report: Option<PathBuf>,
    /// Longest wait for the upstream publishers at start-up, and of a restarted stage for its
    /// consumers [ms].
    #[arg(long, default_value_t = 30_000)]
    pub connect_timeout_ms: u64,
    /// The checkpoint interval of the run [s] (given by the supervisor; the cuts come with
    /// the solutions).
    #[arg(long, default_value_t = 1.0)]
    pub checkpoint_s: f64,
}

type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// The configuration of `--config`.
pub fn config(cli: &Cli) -> Result<AidingConfig, String> {
    serde_json::from_str(&cli.config).map_err(|e| format!("--config: {e}"))
}

/// The report of the stage (see the module docs).
pub fn report_json(logic: &AidingLogic) -> serde_json::Value {
    let counts = logic.counts();
    let kinds: serde_json::Map<String, serde_json::Value> = match logic.filter() {
        Some(f) => MeasurementKind::ALL
            .iter()
            .map(|k| {
                let c = f.counters().get(*k);
                (
                    format!("{k:?}"),
                    serde_json::json!({
                        "used": c.used,
                        "rejected_gate": c.rejected_gate,
                        "rejected_invalid": c.rejected_invalid,
                        "rejected_numerical": c.rejected_numerical,
                        "mean_nis": if c.used > 0 { c.nis_sum / c.used as f64 } else { 0.0 },
                    }),
                )
            })
            .collect(),
        None => serde_json::Map::new(),
    };
    serde_json::json!({
        "fixes": counts.fixes,
        "corrections": counts.corrections,
        "failed_samples": counts.failed,
        "longest_outage_s": counts.longest_outage_s,
        "longest_outage_from_s": counts.longest_outage_from_s,
        "updates": kinds,
        "final_sigma_enu_m": logic.filter().map(|f| f.filter().sigma_enu()),
        "final_sigma_heading_deg": logic.filter().map(|f| f.filter().heading_sigma().to_degrees()),
    })
}

fn write_report(path: Option<&PathBuf>, logic: &AidingLogic) {
    let Some(path) = path else { return };
    let tmp = path.with_extension("tmp");
    let text = report_json(logic).to_string() + "\n";
    if let Err(e) = std::fs::write(&tmp, text).and_then(|()| std::fs::rename(&tmp, path)) {
        tracing::warn!("writing the aiding report {}: {e}", path.display());
    }
}

/// Runs the stage until the end of its navigation input or a termination signal.
pub fn run(cli: &Cli) -> Result<RunEnd, BoxError> {
    let fresh = AidingLogic::new(config(cli)?)?;
    let stage = Stage::new(cli.stage.init(StageId::Aiding))?;
    let output: Output<AidingCorrectionTopic> = stage.publisher()?;
    let navigation: Input<NavigationTopic> = stage.subscriber()?;
    let imu: Input<CorrectedImuTopic> = stage.subscriber()?;
    let gnss: Input<GnssTopic> = stage.subscriber()?;
    let modes: Input<ModeCommandTopic> = stage.subscriber()?;
    let mut logic = match stage.restore::<AidingLogic>(STATE_FORMAT)? {
        Some(r) => {
            r.state.check_resumes(&fresh)?;
            r.state
        }
        None => fresh,
    };
    // What the predecessor held but had not consumed comes again from the histories.
    if let Some((key, stream_seq)) = logic.imu_resume_position() {
        imu.set_position(Some(InputPosition { key, stream_seq }));
    }
    if let Some(seq) = logic.gnss_resume_position() {
        gnss.set_position(Some(InputPosition {
            key: seq,
            stream_seq: seq,
        }));
    }
    let timeout = Duration::from_millis(cli.connect_timeout_ms);
    navigation.connect(timeout)?;
    imu.connect(timeout)?;
    gnss.connect(timeout)?;
    modes.connect(timeout)?;
    stage.set_state(StageState::Ready);
    stage.wait_for_consumers(&[&output], timeout)?;
    let mut held: VecDeque<()> = VecDeque::new();
    let wakeables: [&dyn Wakeable; 4] = [&navigation, &imu, &gnss, &modes];
    let mut logged_too_large = false;
    let mut imu_held = 0usize;
    let end = stage.run(&wakeables, |_wake| {
        held.clear();
        while let Some(c) = modes.receive()? {
            logic.on_command(&c)?;
        }
        while let Some(f) = gnss.receive()? {
            logic.push_fix(f);
        }
        loop {
            while let Some(s) = navigation.receive()? {
                logic.push_navigation(s);
            }
            while imu_held < IMU_HIGH_WATER {
                let Some(s) = imu.receive()? else { break };
                logic.push_imu(s);
                imu_held += 1;
            }
            let mut publish_error = None;
            let p = logic.process(&mut |c| {
                if publish_error.is_none()
                    && let Err(e) = output.publish_without_wake(*c)
                {
                    publish_error = Some(e);
                }
            })?;
            imu_held = logic.imu_buffered();
            if let Some(e) = publish_error {
                return Err(e.into());
            }
            match p {
                Progress::Cut { input } => {
                    match stage.checkpoint(&navigation, &input, STATE_FORMAT, &logic) {
                        Err(e @ ins_runtime::CheckpointError::TooLarge { .. }) => {
                            if !std::mem::replace(&mut logged_too_large, true) {
                                tracing::warn!("checkpoint skipped: {e} (logged once)");
                            }
                        }
                        other => other?,
                    }
                    write_report(cli.report.as_ref(), &logic);
                }
                Progress::Finished => {
                    output.wake()?;
                    write_report(cli.report.as_ref(), &logic);
                    return Ok(Flow::Finish);
                }
                Progress::Waiting | Progress::NeedGnss { .. } => {
                    output.wake()?;
                    return Ok(Flow::Continue);
                }
            }
        }
    })?;
    Ok(end)
}
