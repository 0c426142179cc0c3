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
