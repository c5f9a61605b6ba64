//! Closed-loop evaluation: many episodes of one env variant, each driven step by step through
//! the planning service over its own `PlanStream`, so that the server batches them.
//!
//! Every episode is a tokio task; MuJoCo stepping runs on tokio's blocking pool
//! (`spawn_blocking`), never on the async workers. Episode `e` of seed `s` resets its env with
//! seed `s * 1_000_000 + e` and, unless a noise seed is given, asks for plan noise seeded from
//! that and the step number, so a run is reproducible. An episode whose plans keep failing
//! (after retries and fail-over, see [`crate::grpc::FailoverSession`]) is recorded as failed;
//! the others go on.

mod config;
mod episode;
mod run;
mod summary;
#[cfg(test)]
mod tests;

pub use config::{
    EvalConfig, MAX_EPISODES_PER_SEED, Prepared, check_dims, check_env, check_env_in, prepare,
};
pub use episode::{EpisodeRecord, EpisodeStatus, EvalOutcome, Throughput, run_episodes};
pub use run::{default_out, run_eval};
pub use summary::{
    Counts, EPISODES_FILE, EnvInfo, EpisodeStats, EvalSummary, Failure, SUMMARY_FILE, SeedSummary,
    report, summarize,
};
