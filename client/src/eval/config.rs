//! What an evaluation runs: its configuration, the env variant checked against the model, and the
//! prepared run.

use std::path::Path;
use std::path::PathBuf;
use std::sync::Arc;

use offdyn_envs::EnvModel;
use offdyn_envs::Variant;
use serde::Deserialize;
use serde::Serialize;

use crate::ClientError;
use crate::context::Context;
use crate::grpc::Overrides;
use crate::grpc::Pool;
use crate::grpc::RemoteModel;
use crate::grpc::RetryPolicy;

/// Largest number of episodes per seed (reset seeds are `seed * 1_000_000 + episode`).
pub const MAX_EPISODES_PER_SEED: usize = 1_000_000;

/// What to evaluate and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    /// Model name on the server.
    pub model: String,
    /// Env variant name (see `offdyn_envs::variant`).
    pub env: String,
    /// Episodes per seed.
    pub episodes_per_seed: usize,
    /// Seeds; every seed runs `episodes_per_seed` episodes.
    pub seeds: Vec<u64>,
    /// Episodes running at once.
    pub concurrency: usize,
    /// Actions executed per plan (1 = replan every step).
    pub actions_per_plan: usize,
    /// Steps after which an episode is cut (the env's own limit is 1000).
    pub max_steps: usize,
    /// Context sent with every plan; the server's target context when `None`.
    pub context: Option<Context>,
    /// Sampling overrides sent with every plan (a fixed noise seed replaces the per-step one).
    pub overrides: Overrides,
    /// Retries and backoff.
    pub retry: RetryPolicy,
    /// A user's variants file (`envs/variants.json`'s schema) in which `env` may be defined;
    /// only the built-in variants when `None`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variants: Option<PathBuf>,
}

impl EvalConfig {
    /// Defaults: 1 episode of seed 0, concurrency 1, one action per plan, 1000 steps.
    pub fn new(model: &str, env: &str) -> Self {
        EvalConfig {
            model: model.to_string(),
            env: env.to_string(),
            episodes_per_seed: 1,
            seeds: vec![0],
            concurrency: 1,
            actions_per_plan: 1,
            max_steps: offdyn_envs::MAX_EPISODE_STEPS,
            context: None,
            overrides: Overrides::default(),
            retry: RetryPolicy::default(),
            variants: None,
        }
    }

    /// Check every field, naming the flag of a bad one.
    pub fn validate(&self) -> Result<(), ClientError> {
        let bad = |f: &str, m: String| Err(ClientError::invalid(f, m));
        if self.model.is_empty() {
            return bad("--model", "must not be empty".into());
        }
        if self.episodes_per_seed == 0 || self.episodes_per_seed >= MAX_EPISODES_PER_SEED {
            return bad(
                "--episodes",
                format!(
                    "{} must be in 1..{MAX_EPISODES_PER_SEED}",
                    self.episodes_per_seed
                ),
            );
        }
        if self.seeds.is_empty() {
            return bad("--seeds", "give at least one seed".into());
        }
        let mut seen = std::collections::BTreeSet::new();
        if let Some(s) = self.seeds.iter().find(|s| !seen.insert(**s)) {
            return bad("--seeds", format!("seed {s} is given twice"));
        }
        if self.concurrency == 0 || self.concurrency > 4096 {
            return bad(
                "--concurrency",
                format!("{} must be in 1..=4096", self.concurrency),
            );
        }
        if self.actions_per_plan == 0 {
            return bad("--actions-per-plan", "must be at least 1".into());
        }
        if self.max_steps == 0 {
            return bad("--max-steps", "must be at least 1".into());
        }
        Ok(())
    }

    /// Total episodes: seeds x episodes per seed.
    pub fn total_episodes(&self) -> usize {
        self.seeds.len() * self.episodes_per_seed
    }
}

/// The built-in env variant named `name`, or a clear error listing the valid names.
pub fn check_env(name: &str) -> Result<Variant, ClientError> {
    check_env_in(name, None)
}

/// The env variant named `name`, among the built-ins and the variants of the file `variants`
/// when given (loaded and validated in full), or a clear error naming the file, the variant
/// and the field.
pub fn check_env_in(name: &str, variants: Option<&Path>) -> Result<Variant, ClientError> {
    offdyn_envs::variant_in(name, variants).map_err(|e| ClientError::Env {
        env: name.to_string(),
        message: e.to_string(),
    })
}

/// Refuse a model whose state or action size differs from the env's.
pub fn check_dims(variant: &Variant, model: &RemoteModel) -> Result<(), ClientError> {
    let (obs, act) = (variant.kind.obs_dim(), variant.kind.act_dim());
    if model.obs_dim != obs || model.act_dim != act {
        return Err(ClientError::Env {
            env: variant.name.clone(),
            message: format!(
                "the env has {obs}-dim states and {act}-dim actions ({}), but model `{}` (trained for {}) \
                 takes {}-dim states and gives {}-dim actions; pick a model for a {} env",
                variant.kind.gym_id(),
                model.name,
                model.env,
                model.obs_dim,
                model.act_dim,
                variant.kind
            ),
        });
    }
    if model.env != variant.name {
        tracing::info!(model = %model.name, trained_for = %model.env, env = %variant.name,
            "evaluating a model on a variant other than the one it was trained for");
    }
    Ok(())
}

/// Everything checked before the first episode starts.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// The env variant.
    pub variant: Variant,
    /// Its compiled model, shared by every episode.
    pub env_model: Arc<EnvModel>,
    /// The served model.
    pub model: RemoteModel,
}

/// Check the env, ask the servers for the model and check their dims agree; compile the env.
pub async fn prepare(pool: &Pool, config: &EvalConfig) -> Result<Prepared, ClientError> {
    config.validate()?;
    let variant = check_env_in(&config.env, config.variants.as_deref())?;
    let model = pool.get_model(&config.model).await?;
    check_dims(&variant, &model)?;
    if config.overrides.warm_start_steps.is_some() && config.actions_per_plan >= model.horizon {
        return Err(ClientError::invalid(
            "--actions-per-plan",
            format!(
                "{} leaves nothing of model `{}`'s {}-step plan to warm-start from; use fewer \
                 than {} with --warm-start-steps",
                config.actions_per_plan, model.name, model.horizon, model.horizon
            ),
        ));
    }
    let v = variant.clone();
    let env_model = tokio::task::spawn_blocking(move || EnvModel::new(&v))
        .await
        .map_err(|e| ClientError::Env {
            env: config.env.clone(),
            message: format!("building the env failed: {e}"),
        })?
        .map_err(|e| ClientError::Env {
            env: config.env.clone(),
            message: e.to_string(),
        })?;
    Ok(Prepared {
        variant,
        env_model: Arc::new(env_model),
        model,
    })
}
