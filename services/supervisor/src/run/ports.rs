//! The supervisor's own node and ports, and the start-up handshake on its inputs.

use std::time::{Duration, Instant};

use ins_messages::StageId;
use ins_messages::topics::{
    AlignmentTopic, CheckpointTopic, HealthTopic, HeartbeatTopic, ModeCommandTopic,
    NavigationTopic, TruthTopic,
};
use ins_runtime::{Domain, Input, Output, Stage, StageOptions, Wakeable};

use super::RunFailure;
use crate::launch::LaunchPlan;
use crate::process::{ChildEvent, Children};

/// Longest wait at start-up for the stages' publishers.
const CONNECT_LIMIT: Duration = Duration::from_secs(30);

/// The supervisor's node, its mode publisher and its inputs.
pub struct Ports {
    /// The node (heartbeat, wait loop).
    pub stage: Stage,
    /// `supervisor/mode`.
    pub mode: Output<ModeCommandTopic>,
    /// `alignment/state`.
    pub alignment: Input<AlignmentTopic>,
    /// `navigation/solution`.
    pub navigation: Input<NavigationTopic>,
    /// `truth/state`.
    pub truth: Input<TruthTopic>,
    /// `health/heartbeat`.
    pub heartbeats: Input<HeartbeatTopic>,
    /// `health/status`.
    pub health: Input<HealthTopic>,
    /// `supervisor/checkpoint`.
    pub checkpoints: Input<CheckpointTopic>,
}

impl Ports {
    /// Creates the supervisor's node (the one that cleans up dead nodes) and its ports.
    pub fn open(plan: &LaunchPlan, domain: &Domain) -> Result<Ports, RunFailure> {
        let mut options = StageOptions::new(StageId::Supervisor, "supervisor", domain.clone());
        options.cleans_up = false;
        options.heartbeat_period = Duration::from_millis(plan.runtime.heartbeat_ms);
        options.lossless_give_up = Duration::from_millis(plan.runtime.lossless_give_up_ms);
        let setup = |e: ins_runtime::SetupError| RunFailure::Setup(e.to_string());
        let t0 = std::time::Instant::now();
        let stage = Stage::new(options).map_err(setup)?;
        tracing::debug!(
            elapsed_ms = t0.elapsed().as_secs_f64() * 1e3,
            "supervisor stage"
        );
        let alignment = stage.subscriber::<AlignmentTopic>().map_err(setup)?;
        // A restarted alignment repeats its last checkpoint report, to be answered again.
        alignment.deliver_duplicates(true);
        Ok(Ports {
            // The supervisor never waits on a consumer: a dead stage's full queue of commands
            // would stop it from restarting that very stage. A command a live stage misses is
            // published again (see the event loop).
            mode: stage
                .publisher_with::<ModeCommandTopic>(ins_messages::Delivery::DropAndCount)
                .map_err(setup)?,
            alignment,
            navigation: stage.subscriber::<NavigationTopic>().map_err(setup)?,
            truth: stage.subscriber::<TruthTopic>().map_err(setup)?,
            heartbeats: stage.subscriber::<HeartbeatTopic>().map_err(setup)?,
            health: stage.subscriber::<HealthTopic>().map_err(setup)?,
            checkpoints: stage.subscriber::<CheckpointTopic>().map_err(setup)?,
            stage,
        })
    }

    /// The inputs the wait loop sleeps on.
    pub fn wakeables(&self) -> [&dyn Wakeable; 6] {
        [
            &self.checkpoints,
            &self.alignment,
            &self.navigation,
            &self.truth,
            &self.heartbeats,
            &self.health,
        ]
    }

    /// Waits until the stages' publishers exist and connects to them (the alignment's only
    /// when aligning, the truth only for the simulator), failing early when a stage exits
    /// during start-up.
    pub fn connect(
        &self,
        children: &mut Children,
        aligning: bool,
        simulated: bool,
        stages: usize,
    ) -> Result<(), RunFailure> {
        let deadline = Instant::now() + CONNECT_LIMIT;
        let mut inputs: Vec<&dyn Connect> = Vec::new();
        if aligning {
            inputs.push(&self.alignment);
        }
        inputs.push(&self.navigation);
        inputs.push(&self.health);
        if simulated {
            inputs.push(&self.truth);
        }
        for input in inputs {
            while !input.try_connect(Duration::from_millis(100))? {
                for ev in children.poll(false) {
                    if let ChildEvent::Exited { name, status, .. } = ev {
                        return Err(RunFailure::Setup(format!(
                            "stage {name} exited during start-up ({status})"
                        )));
                    }
                }
                if Instant::now() >= deadline {
                    return Err(RunFailure::Setup(format!(
                        "no publisher on {} within 30 s: a stage did not start",
                        input.name()
                    )));
                }
            }
        }
        // Every stage's checkpoint publisher is connected before any data flows.
        while self.checkpoints.publisher_count() < stages {
            if Instant::now() >= deadline {
                return Err(RunFailure::Setup(format!(
                    "only {} of {stages} stages publish checkpoints within 30 s",
                    self.checkpoints.publisher_count()
                )));
            }
            for ev in children.poll(false) {
                if let ChildEvent::Exited { name, status, .. } = ev {
                    return Err(RunFailure::Setup(format!(
                        "stage {name} exited during start-up ({status})"
                    )));
                }
            }
            // Bounded polling at start-up only: publishers appearing raise no event here.
            std::thread::sleep(Duration::from_millis(5));
        }
        match self.checkpoints.connect(Duration::ZERO) {
            Err(ins_runtime::ReceiveError::Interrupted) => Err(RunFailure::Interrupted),
            Err(e) => Err(RunFailure::Setup(e.to_string())),
            Ok(()) => Ok(()),
        }
    }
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
