//! Model-free actor-critic agents in burn: SAC behaviour policies (trained online in the source
//! environments, then frozen as the "medium" and "expert" data-collection policies), the
//! training loop with resumable checkpoints, and dataset collection.
//!
//! This crate never edits environments or dataset formats: it drives `offdyn-envs` and hands
//! transitions to `offdyn-data`. [`serve`] puts exported offline policies behind the planning
//! service's `Planner` trait.
#![deny(missing_docs)]

pub mod bc;
pub mod bcq;
pub mod collect;
pub mod cql;
pub mod dara;
pub mod error;
pub mod eval;
pub mod io;
mod learner;
pub mod nets;
pub mod offline;
pub mod plot;
pub mod policy;
pub mod replay;
pub mod sac;
pub mod serve;
pub mod soft;
pub mod train;

pub use error::{AgentError, Result};
pub use replay::{Batch, ReplayBuffer};
pub use sac::{Sac, SacConfig, UpdateMetrics};
