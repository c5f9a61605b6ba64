//! The one error type of this crate.

/// Everything that can stop a client command before or while it runs.
///
/// Per-episode failures during an evaluation are not errors of the command: they are recorded
/// in the episode's JSONL line and counted in the summary (see [`crate::eval`]).
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// A command-line value or config field is unusable.
    #[error("invalid {field}: {message}")]
    Invalid {
        /// The flag or field, e.g. `--server`.
        field: String,
        /// What is wrong with the value and what is expected.
        message: String,
    },
    /// No server given could be reached within the connect timeout.
    #[error("cannot reach any planning server ({details}); is `offdyn-server` running there?")]
    Unreachable {
        /// Per address, why the connection failed.
        details: String,
    },
    /// A server answered a setup call (GetModel) with an error.
    #[error("server {server}: {call} failed: {code}: {message}")]
    Server {
        /// The server address.
        server: String,
        /// The call, e.g. `GetModel(hopper)`.
        call: String,
        /// gRPC status code name.
        code: String,
        /// The server's message.
        message: String,
    },
    /// The environment variant cannot be used with the model.
    #[error("environment {env:?}: {message}")]
    Env {
        /// The variant name.
        env: String,
        /// What is wrong.
        message: String,
    },
    /// Reading or writing an output file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// Drawing a plot failed.
    #[error("plot {path}: {message}")]
    Plot {
        /// The PNG file.
        path: String,
        /// What went wrong.
        message: String,
    },
}

impl ClientError {
    /// An [`ClientError::Invalid`] for `field`.
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        ClientError::Invalid {
            field: field.into(),
            message: message.into(),
        }
    }

    /// An [`ClientError::Io`] for `path`.
    pub fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        ClientError::Io {
            path: path.display().to_string(),
            source,
        }
    }
}
