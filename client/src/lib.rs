//! The client: closed-loop episodes through the planning service, the mass sweep and the load
//! test.
//!
//! The client drives MuJoCo target environments through `offdyn.planner.v1.Planner` as a
//! remote controller would: it resets an env, sends each state (with a context) to the
//! server, executes the planned action(s) and repeats.
//!
//! Map: [`grpc`] (connections to one or more servers, `GetModel`, `Plan`, `PlanStream`
//! sessions with retry and fail-over; the only module that sees prost types) -> [`eval`]
//! (many concurrent episodes, per-episode JSONL, `summary.json`) -> [`sweep`] (the paper's
//! Section V-D mass sweep, with [`context::SweepSchedule`] and [`plot`]) ; [`load`] (synthetic
//! controllers, latency percentiles, counts by status code); [`bench`] (env steps/s at several
//! concurrency levels); [`stats`] and [`output`] support them. The binary `offdyn-client` is a
//! thin clap layer over these.
//!
//! Architecture invariant: env stepping never runs on the async workers (it goes through
//! `spawn_blocking`); a failing episode never stops the others; the client connects only to
//! the addresses it is given.
#![deny(missing_docs)]

pub mod bench;
pub mod context;
pub mod error;
pub mod eval;
pub mod grpc;
pub mod load;
pub mod output;
pub mod plot;
pub mod stats;
pub mod sweep;

pub use context::{Context, SweepSchedule};
pub use error::ClientError;
pub use eval::{EpisodeRecord, EpisodeStatus, EvalConfig, EvalSummary, prepare, run_eval};
pub use grpc::{ConnectOptions, Overrides, Pool, RemoteModel, RetryPolicy};
pub use load::{LoadConfig, LoadMode, LoadReport, Stop, run_load};
pub use sweep::{SweepConfig, SweepModel, SweepResult, run_sweep};
