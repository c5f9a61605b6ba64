//! Errors of the server crate: startup failures ([`ServerError`]) and per-request failures
//! ([`PlanError`]); the gRPC layer maps the latter to status codes.

use std::path::PathBuf;

/// Why the server could not start or stopped abnormally.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// The configuration is unusable.
    #[error("config: {0}")]
    Config(String),
    /// A model bundle could not be loaded or failed its warm-up plan.
    #[error("model `{name}` ({dir}): {message}")]
    Model {
        /// Model name.
        name: String,
        /// Bundle directory.
        dir: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A listen address could not be bound.
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        /// The address.
        addr: std::net::SocketAddr,
        /// The OS error.
        source: std::io::Error,
    },
    /// TLS could not be set up.
    #[error("tls: {0}")]
    Tls(String),
    /// The gRPC transport failed while serving.
    #[error("grpc transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    /// Other I/O failure.
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// Why one plan request failed. The gRPC layer maps each variant to one status code.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The request is malformed or out of range (INVALID_ARGUMENT).
    #[error("{0}")]
    Invalid(String),
    /// No model of that name is loaded (NOT_FOUND).
    #[error("{0}")]
    UnknownModel(String),
    /// The model's queue is full (RESOURCE_EXHAUSTED).
    #[error("{0}")]
    Overloaded(String),
    /// The request's deadline passed before it ran (DEADLINE_EXCEEDED).
    #[error("{0}")]
    DeadlineExceeded(String),
    /// The server is shutting down or the model thread stopped (UNAVAILABLE).
    #[error("{0}")]
    Unavailable(String),
    /// The model failed or panicked on this request (INTERNAL).
    #[error("{0}")]
    Internal(String),
}
