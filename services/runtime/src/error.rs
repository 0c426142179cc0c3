//! Errors of the runtime, one enum per operation.

/// Creating the stage's node or one of its ports failed.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The iceoryx2 node could not be created.
    #[error("cannot create the iceoryx2 node {node:?} in domain {domain}: {reason}")]
    Node {
        /// Node name.
        node: String,
        /// Domain.
        domain: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// A service could not be created or opened.
    #[error("cannot open service {service} in domain {domain}: {reason}")]
    Service {
        /// Service name.
        service: String,
        /// Domain.
        domain: String,
        /// What went wrong, and what to do.
        reason: String,
    },
    /// A port (publisher, subscriber, notifier, listener) could not be created.
    #[error("cannot create the {port} port on {service}: {reason}")]
    Port {
        /// Kind of port.
        port: &'static str,
        /// Service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// The wait set could not be created or an attachment failed.
    #[error("cannot set up waiting: {0}")]
    WaitSet(String),
}

/// Publishing a sample failed.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    /// No sample could be loaned from the publisher's pool.
    #[error("cannot loan a sample on {service}: {reason}")]
    Loan {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// The sample could not be sent.
    #[error("cannot send on {service}: {reason}")]
    Send {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
}

/// Receiving a sample failed.
#[derive(Debug, thiserror::Error)]
pub enum ReceiveError {
    /// iceoryx2 failed to receive.
    #[error("cannot receive on {service}: {reason}")]
    Receive {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// Waiting for a connection timed out.
    #[error("no publisher on {service} within {timeout_ms} ms")]
    NoPublisher {
        /// Service name.
        service: String,
        /// The timeout.
        timeout_ms: u64,
    },
    /// A termination signal arrived while waiting.
    #[error("interrupted by a termination request")]
    Interrupted,
}

/// The stage's event loop stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Waiting failed inside iceoryx2.
    #[error("waiting failed: {0}")]
    Wait(String),
    /// The stage's own handler reported an error.
    #[error(transparent)]
    Handler(#[from] Box<dyn std::error::Error + Send + Sync>),
}

/// Publishing or restoring a checkpoint failed.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// The serialized state does not fit into the checkpoint payload.
    #[error(
        "the checkpoint is {bytes} bytes, more than the {max} bytes of its payload (a buffer or \
         the feedback lag is too large for a checkpoint)"
    )]
    TooLarge {
        /// Its size.
        bytes: usize,
        /// The payload's capacity.
        max: usize,
    },
    /// The state could not be serialized.
    #[error("cannot serialize the checkpoint: {0}")]
    Encode(String),
    /// The state could not be read back.
    #[error("{origin}: the checkpoint cannot be read: {reason}")]
    Decode {
        /// Where it came from.
        origin: String,
        /// Why.
        reason: String,
    },
    /// The checkpoint is another stage's.
    #[error("{origin}: the checkpoint is of the {found} stage, not of {expected}")]
    WrongStage {
        /// Where it came from.
        origin: String,
        /// Its stage.
        found: String,
        /// The stage reading it.
        expected: &'static str,
    },
    /// The checkpoint's state format is another version's.
    #[error(
        "{origin}: the checkpoint has state format {found}, this build reads format {expected} \
         (written by another version)"
    )]
    WrongFormat {
        /// Where it came from.
        origin: String,
        /// Its format.
        found: u32,
        /// This build's.
        expected: u32,
    },
    /// The state file cannot be used.
    #[error(transparent)]
    File(#[from] crate::state_file::StateFileError),
    /// The checkpoint could not be published.
    #[error("cannot publish the checkpoint: {0}")]
    Publish(String),
}
