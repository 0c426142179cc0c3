//! Command-line options every stage process takes, so each `main` is a few lines.

use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use ins_messages::StageId;

use crate::domain::Domain;
use crate::logging::{LogFormat, init_logging};
use crate::stage::StageOptions;

/// Options common to all stages (flatten into the stage's own clap struct).
#[derive(Debug, Clone, Args)]
pub struct StageArgs {
    /// Deployment domain: processes see only services of their own domain.
    #[arg(long, env = crate::domain::DOMAIN_ENV, default_value = "default")]
    pub domain: Domain,
    /// Instance name of this stage (unique in the domain; defaults to the stage's name).
    #[arg(long)]
    pub instance: Option<String>,
    /// Log format on stderr.
    #[arg(long, value_enum, default_value_t = LogFormat::Human)]
    pub log_format: LogFormat,
    /// Heartbeat period in milliseconds (sent by a thread of its own, also while the stage
    /// waits on a full subscriber).
    #[arg(long, default_value_t = crate::stage::DEFAULT_HEARTBEAT_MS)]
    pub heartbeat_ms: u64,
    /// Longest wait, in milliseconds, of a lossless publisher for a full subscriber before it
    /// drops the delivery to that subscriber (and counts it).
    #[arg(long, default_value_t = crate::stage::DEFAULT_GIVE_UP_MS)]
    pub lossless_give_up_ms: u64,
    /// Resume from this state file (a predecessor's checkpoint, written by the supervisor
    /// when it restarts the stage).
    #[arg(long, value_name = "PATH")]
    pub restore: Option<PathBuf>,
    /// Started again after its predecessor died (implied by --restore): the stage takes the
    /// whole resend history of its inputs and, before it publishes, waits for --consumers.
    #[arg(long)]
    pub successor: bool,
    /// For a successor: the instances consuming this stage's outputs; the stage publishes only
    /// once each of them is connected to it (comma-separated).
    #[arg(long, value_name = "A,B,...", value_delimiter = ',')]
    pub consumers: Vec<String>,
    /// Lock all present and future memory (mlockall) before anything else (launch file
    /// `runtime.mlock`); where the system refuses, a warning says which limit to raise.
    #[arg(long)]
    pub mlock: bool,
    /// Once finished, keep the outputs (and their resend history) until SIGTERM/SIGINT instead
    /// of exiting: a consumer restarted near the end of a run still finds what it must take
    /// again. The supervisor starts every stage so and stops them once the run is done.
    #[arg(long)]
    pub linger: bool,
    /// Items one shared-memory sample of a data service carries at most: what the stage
    /// publishes between two wake-ups of its subscribers is gathered up to this many. The
    /// supervisor gives 1 for a paced or live source (one item per sample anyway, and an
    /// eighth of the shared memory, which `runtime.mlock` locks).
    #[arg(long, default_value_t = ins_messages::topics::DATA_BATCH as u64,
          value_parser = clap::value_parser!(u64).range(1..=ins_messages::topics::DATA_BATCH as u64))]
    pub batch: u64,
}

impl StageArgs {
    /// Sets up logging and returns the stage options.
    pub fn init(&self, stage: StageId) -> StageOptions {
        init_logging(self.log_format, "info");
        if self.mlock {
            crate::memlock::lock_all_memory_or_warn();
        }
        let instance = self
            .instance
            .clone()
            .unwrap_or_else(|| stage.name().to_string());
        let mut options = StageOptions::new(stage, &instance, self.domain.clone());
        options.heartbeat_period = Duration::from_millis(self.heartbeat_ms.max(1));
        options.lossless_give_up = Duration::from_millis(self.lossless_give_up_ms);
        options.restore = self.restore.clone();
        options.successor = self.successor || self.restore.is_some();
        options.consumers = self.consumers.clone();
        options.linger = self.linger;
        options.batch = self.batch as usize;
        options
    }
}
