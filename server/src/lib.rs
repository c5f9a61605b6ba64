//! The planning service: the `offdyn.planner.v1.Planner` gRPC API over trained model bundles,
//! with dynamic batching, health, reflection, metrics and graceful shutdown.
//!
//! The path of one Plan call: [`grpc`] (convert prost -> domain, look up the model) ->
//! [`validate`] (INVALID_ARGUMENT before anything is queued) -> [`queue`] (take a permit or
//! RESOURCE_EXHAUSTED; one oneshot per request; the model thread packs a batch and runs
//! `Planner::plan`) -> back through [`grpc`] (domain -> prost, timings). [`server`] starts and
//! stops it all: load + warm-up every model, then health SERVING, then listen.
//!
//! Architecture invariant: prost types never leave [`grpc`]; a model is touched only by the
//! thread its [`queue::ModelQueue`] owns; nothing a client sends can panic the server.
//!
//! Start one in-process (tests, benches) with [`RunningServer::start`] on port 0 and read
//! [`RunningServer::grpc_addr`]; the binary `offdyn-server` wraps [`run`].
#![deny(missing_docs)]

pub mod config;
pub mod error;
pub mod grpc;
pub mod http;
pub mod logging;
pub mod metrics;
pub mod queue;
pub mod server;
pub mod shutdown;
pub mod validate;

pub use config::{Args, BatchConfig, Limits, LogFormat, ModelSource, ServerConfig};
pub use error::{PlanError, ServerError};
pub use server::{RunningServer, run};
