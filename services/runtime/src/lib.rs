//! The stage runtime: what every INS stage process stands on.
//!
//! - [`Domain`]: isolation of deployments and tests (iceoryx2 prefix and root directory).
//! - [`Stage`]: the node, typed [`Output`]/[`Input`] ports over the services of
//!   `ins-messages`, an event-driven wait loop ([`Stage::run`]) with no busy loop and no fixed
//!   sleeps, heartbeats, and clean shutdown on SIGINT/SIGTERM.
//! - [`checkpoint`], [`state_file`]: a stage's state after a sample, for its successor, and the
//!   crash-safe files the supervisor keeps it in (README "Recovery").
//! - [`cleanup`]: dead-node clean-up in one place (the supervisor).
//! - [`config`]: TOML loading with errors naming file, line and key; the shared
//!   [`config::RuntimeConfig`].
//! - [`logging`]: tracing set-up (`RUST_LOG` filter, human or JSON).
//! - [`StageArgs`]: the command-line options every stage takes.
//!
//! A stage's `main` then reads:
//!
//! ```no_run
//! use clap::Parser;
//! use ins_messages::topics::{CorrectedImuTopic, RawImuTopic};
//! use ins_messages::{CorrectedImu, StageId};
//! use ins_runtime::{Flow, Stage, StageArgs};
//!
//! #[derive(Parser)]
//! struct Cli {
//!     #[command(flatten)]
//!     stage: StageArgs,
//! }
//!
//! fn main() -> Result<(), Box<dyn std::error::Error>> {
//!     let cli = Cli::parse();
//!     let stage = Stage::new(cli.stage.init(StageId::Calibration))?;
//!     let input = stage.subscriber::<RawImuTopic>()?;
//!     let output = stage.publisher::<CorrectedImuTopic>()?;
//!     stage.run(&[&input], |_wake| {
//!         while let Some(raw) = input.receive()? {
//!             let out = CorrectedImu { header: raw.header, dtheta: raw.dtheta, dv: raw.dv,
//!                 dt: raw.dt, status: raw.status, ..Default::default() };
//!             output.publish(out)?;
//!             if raw.header.is_end_of_stream() {
//!                 return Ok(Flow::Finish);
//!             }
//!         }
//!         Ok(Flow::Continue)
//!     })?;
//!     Ok(())
//! }
//! ```

pub mod args;
pub mod checkpoint;
pub mod cleanup;
pub mod clock;
pub mod config;
pub mod domain;
pub mod error;
mod liveness;
pub mod logging;
pub mod memlock;
pub mod ports;
pub mod stage;
pub mod state_file;

pub use args::StageArgs;
pub use checkpoint::Restored;
pub use clock::mono_ns;
pub use domain::Domain;
pub use error::{CheckpointError, PublishError, ReceiveError, RunError, SetupError};
pub use ports::{Input, InputPosition, Output, Published, Wakeable};
pub use stage::{Flow, RunEnd, Stage, StageOptions, Wake};
