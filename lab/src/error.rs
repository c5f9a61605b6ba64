//! The library's error type.

use std::fmt::Display;

/// An error of the experiments library: what was being done, and why it failed (its
/// [`std::error::Error::source`] chain). [`LabError::chain`] renders all of it on one line.
#[derive(Debug, thiserror::Error)]
pub enum LabError {
    /// A refusal or failure described by its message (an invalid grid, a run that cannot
    /// run, a directory another process holds).
    #[error("{0}")]
    Message(String),
    /// `context` failed because of `source`.
    #[error("{context}")]
    Context {
        /// What was being done (`cannot read grid experiments/x.json`).
        context: String,
        /// Why it failed.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
    /// A file-system error.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// A JSON encoding or decoding error.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// Writing a page.
    #[error(transparent)]
    Fmt(#[from] std::fmt::Error),
    /// An env or variant error.
    #[error(transparent)]
    Env(#[from] offdyn_envs::EnvError),
    /// A training or bundle error.
    #[error(transparent)]
    Model(#[from] offdyn_models::ModelError),
    /// An offline baseline's error.
    #[error(transparent)]
    Agent(#[from] offdyn_agents::AgentError),
    /// A dataset error.
    #[error(transparent)]
    Data(#[from] offdyn_data::DataError),
    /// An evaluation client's error.
    #[error(transparent)]
    Client(#[from] offdyn_client::ClientError),
    /// The in-process planning server's error.
    #[error(transparent)]
    Server(#[from] offdyn_server::ServerError),
}

impl LabError {
    /// An error with this message.
    pub fn msg(m: impl Display) -> LabError {
        LabError::Message(m.to_string())
    }

    /// The error and its sources, joined with `": "` (`training: Algorithm 1: dataset x:
    /// ...`).
    pub fn chain(&self) -> String {
        let mut out = self.to_string();
        let mut cur: Option<&(dyn std::error::Error + 'static)> = std::error::Error::source(self);
        while let Some(e) = cur {
            out.push_str(": ");
            out.push_str(&e.to_string());
            cur = e.source();
        }
        out
    }
}

/// The library's result type.
pub type Result<T, E = LabError> = std::result::Result<T, E>;

/// Adds what was being done to an error.
pub(crate) trait Context<T> {
    /// Wraps the error in `context`.
    fn context<C: Display>(self, context: C) -> Result<T>;
    /// Wraps the error in the context `f` makes.
    fn with_context<C: Display, F: FnOnce() -> C>(self, f: F) -> Result<T>;
}

impl<T, E: std::error::Error + Send + Sync + 'static> Context<T> for std::result::Result<T, E> {
    fn context<C: Display>(self, context: C) -> Result<T> {
        self.map_err(|e| LabError::Context {
            context: context.to_string(),
            source: Box::new(e),
        })
    }

    fn with_context<C: Display, F: FnOnce() -> C>(self, f: F) -> Result<T> {
        self.map_err(|e| LabError::Context {
            context: f().to_string(),
            source: Box::new(e),
        })
    }
}

/// Returns early with a [`LabError::Message`] formatted from the arguments.
macro_rules! bail {
    ($($arg:tt)*) => {
        return Err($crate::error::LabError::Message(format!($($arg)*)).into())
    };
}
pub(crate) use bail;
