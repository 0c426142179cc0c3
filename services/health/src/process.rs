//! The `ins-health` process: subscribes to `ins/v1/health/heartbeat` only (the IMU stream's
//! figures come with the calibration stage's heartbeats, the latency with the navigation
//! stage's: the monitor is not one more consumer of every sample), and publishes a
//! [`HealthStatus`] on `ins/v1/health/status` on every heartbeat period of the stage, and a
//! last one flagged end of stream when the raw IMU stream has ended (the calibration stage
//! finished); then it reports Finished and exits 0. It keeps no state a successor would need:
//! the counters it reports are the stages' own.

use std::time::Duration;

use clap::Parser;
use ins_messages::StageId;
use ins_messages::StageState;
use ins_messages::topics::{HealthTopic, HeartbeatTopic};
use ins_runtime::{Flow, ReceiveError, RunEnd, Stage, StageArgs, mono_ns};

use crate::{HealthConfig, HealthMonitor};

/// Command line of `ins-health`.
#[derive(Debug, Clone, Parser)]
#[command(
    name = "ins-health",
    about = "Monitors the INS: IMU stream liveness, gaps and status, stage heartbeats, \
             dropped samples and end-to-end latency; publishes the health status",
    after_help = "Exit status: 0 end of the raw IMU stream or terminated by SIGINT/SIGTERM; \
                  1 set-up or runtime error (shared memory, no raw IMU publisher); 2 bad \
                  arguments.\n\nExample:\n  ins-health --domain run1 --imu-timeout-ms 500 \
                  --latency-limit-ms 20"
)]
pub struct HealthCli {
    /// Stage options (--heartbeat-ms is also the status period).
    #[command(flatten)]
    pub stage: StageArgs,
    /// The IMU stream has stopped after this long without a sample [ms].
    #[arg(long, default_value_t = 1000)]
    pub imu_timeout_ms: u64,
    /// A stage is stale when its last heartbeat is older than this [ms].
    #[arg(long, default_value_t = 1500)]
    pub stale_after_ms: u64,
    /// End-to-end latency limit (p99, driver to navigation) [ms]; 0 disables the check (a
    /// replay as fast as possible queues samples by design).
    #[arg(long, default_value_t = 50.0)]
    pub latency_limit_ms: f64,
    /// Longest wait for the raw IMU publisher [s].
    #[arg(long, default_value_t = 30.0)]
    pub connect_timeout_s: f64,
    /// The source is a live sensor: a stopped IMU stream (its device away, or paused) is
    /// degraded, not a fault; the run waits for it.
    #[arg(long)]
    pub live_source: bool,
}

impl HealthCli {
    /// The monitor limits.
    pub fn config(&self) -> HealthConfig {
        HealthConfig {
            imu_timeout_ns: self.imu_timeout_ms.saturating_mul(1_000_000),
            stale_after_ns: self.stale_after_ms.saturating_mul(1_000_000),
            latency_limit_ns: (self.latency_limit_ms.max(0.0) * 1e6) as u64,
            live: self.live_source,
        }
    }
}

/// Why the stage stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum HealthStageError {
    /// Shared memory set-up.
    #[error(transparent)]
    Setup(#[from] ins_runtime::SetupError),
    /// Waiting for the raw IMU publisher.
    #[error(transparent)]
    Connect(#[from] ReceiveError),
    /// The wait loop or the handler.
    #[error(transparent)]
    Run(#[from] ins_runtime::RunError),
    /// The checkpoint to resume from cannot be used.
    #[error(transparent)]
    Restore(#[from] ins_runtime::CheckpointError),
}

/// Runs the stage; `Ok` at the end of the raw IMU stream or on SIGINT/SIGTERM.
pub fn run(cli: &HealthCli) -> Result<RunEnd, HealthStageError> {
    let mut monitor = HealthMonitor::new(cli.config());
    let stage = Stage::new(cli.stage.init(StageId::Health))?;
    let output = stage.publisher::<HealthTopic>()?;
    let heartbeats = stage.subscriber::<HeartbeatTopic>()?;
    let connect_timeout = Duration::from_secs_f64(cli.connect_timeout_s.max(0.0));
    stage.set_state(StageState::Ready);
    match stage.wait_for_consumers(&[&output], connect_timeout) {
        Ok(()) => {}
        Err(ReceiveError::Interrupted) => return Ok(RunEnd::Terminated),
        Err(e) => return Err(e.into()),
    }
    let period_ns = stage.options().heartbeat_period.as_nanos() as u64;
    let mut last_status_ns = 0u64;
    let end = stage.run(&[&heartbeats], |_wake| {
        let now = mono_ns();
        while let Some(hb) = heartbeats.receive()? {
            monitor.on_heartbeat(&hb, now);
        }
        let now = mono_ns();
        if monitor.imu_ended() {
            output.publish(monitor.end_of_stream_status(now))?;
            return Ok(Flow::Finish);
        }
        if now.saturating_sub(last_status_ns) >= period_ns {
            output.publish(monitor.status(now))?;
            last_status_ns = now;
        }
        Ok(Flow::Continue)
    })?;
    Ok(end)
}

/// Runs the stage and returns the exit status, printing an error on stderr.
pub fn main(cli: HealthCli) -> i32 {
    match run(&cli) {
        Ok(_) => 0,
        Err(e) => {
            eprintln!("ins-health: {e}");
            1
        }
    }
}
