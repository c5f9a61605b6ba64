//! `train-sac`, `pick-policies`, `eval-policy`.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use offdyn_agents::eval::evaluate;
use offdyn_agents::policy::{POLICY_EVAL_SEED, Policy, pick_policies};
use offdyn_agents::train::{TrainConfig, train};
use offdyn_envs::{EnvModel, variant};

use offdyn_lab::provenance::{command_line, git_revision};

/// Flags of `offdyn train-sac`.
#[derive(Debug, Args)]
pub struct TrainSacArgs {
    /// Source environment: hopper, walker2d or halfcheetah (any variant name works).
    #[arg(long)]
    env: String,
    /// Total environment steps (a resumed run may raise it).
    #[arg(long, default_value_t = 300_000)]
    steps: u64,
    /// Seed of weights, exploration, minibatches and episode resets.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Run directory (config, log.jsonl, checkpoint/, snapshots/, curve.png). An existing
    /// checkpoint there is resumed.
    #[arg(long)]
    run_dir: PathBuf,
    /// Evaluate and snapshot the actor every this many steps.
    #[arg(long, default_value_t = 10_000)]
    eval_every: u64,
    /// Deterministic episodes per evaluation.
    #[arg(long, default_value_t = 5)]
    eval_episodes: usize,
    /// Checkpoint every this many steps.
    #[arg(long, default_value_t = 10_000)]
    checkpoint_every: u64,
    /// Uniform-random warm-up steps before learning.
    #[arg(long, default_value_t = 5_000)]
    warmup: u64,
    /// Leave the replay buffer out of checkpoints (smaller; resume refills it).
    #[arg(long)]
    no_save_replay: bool,
    /// Hide the progress bar (for logs).
    #[arg(long)]
    no_progress: bool,
}

/// Runs `train-sac`.
pub fn run_train(a: TrainSacArgs) -> anyhow::Result<()> {
    let mut config = TrainConfig::new(&a.env, a.steps, a.seed);
    config.eval_every = a.eval_every;
    config.eval_episodes = a.eval_episodes;
    config.checkpoint_every = a.checkpoint_every;
    config.save_replay = !a.no_save_replay;
    config.sac.warmup_steps = a.warmup;
    let bar = if a.no_progress {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(a.steps)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps {per_sec} eta {eta} {msg}",
        )?
        .progress_chars("=> "),
    );
    let _lock = offdyn_lab::lock::lock_run_dir(&a.run_dir)?;
    let summary = train(&a.run_dir, &config, &mut |p| {
        if p.step % 100 == 0 || p.step == p.total {
            bar.set_position(p.step);
            let ret = p.last_return.map_or("-".into(), |r| format!("{r:.0}"));
            let ev = p.last_eval.map_or("-".into(), |r| format!("{r:.0}"));
            bar.set_message(format!("ep return {ret} eval {ev}"));
        }
    })
    .with_context(|| format!("training SAC in {}", a.run_dir.display()))?;
    bar.finish();
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}

/// Flags of `offdyn pick-policies`.
#[derive(Debug, Args)]
pub struct PickArgs {
    /// The SAC run directory to pick from.
    #[arg(long)]
    run_dir: PathBuf,
    /// Where to write `<env>-{medium,expert}.{ckpt,json}`.
    #[arg(long, default_value = "policies")]
    out_dir: PathBuf,
    /// Deterministic episodes measuring each picked policy (seeds 20000..).
    #[arg(long, default_value_t = 10)]
    episodes: usize,
}

/// Runs `pick-policies`.
pub fn run_pick(a: PickArgs) -> anyhow::Result<()> {
    let provs = pick_policies(
        &a.run_dir,
        &a.out_dir,
        a.episodes,
        &git_revision(),
        &command_line(),
    )
    .with_context(|| format!("picking policies from {}", a.run_dir.display()))?;
    for p in provs {
        println!(
            "{:<22} steps {:>7}  return {:>8.1} +- {:>6.1}  normalized {:>6.1}  ({} episodes)",
            p.name,
            p.env_steps,
            p.eval.return_mean,
            p.eval.return_std,
            p.eval.normalized_mean,
            p.eval.episodes
        );
    }
    Ok(())
}

/// Flags of `offdyn eval-policy`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Policy checkpoint, e.g. policies/hopper-expert.ckpt (its .json must sit next to it).
    #[arg(long)]
    policy: PathBuf,
    /// Variant to run it in (default: the env it was trained in).
    #[arg(long)]
    variant: Option<String>,
    /// Episodes.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// First episode seed.
    #[arg(long, default_value_t = POLICY_EVAL_SEED)]
    seed: u64,
}

/// Runs `eval-policy`.
pub fn run_eval(a: EvalArgs) -> anyhow::Result<()> {
    let policy = Policy::load(&a.policy)?;
    let name = a.variant.unwrap_or_else(|| policy.provenance.env.clone());
    let model = Arc::new(EnvModel::new(&variant(&name)?)?);
    let seeds: Vec<u64> = (0..a.episodes as u64).map(|i| a.seed + i).collect();
    let stats = evaluate(policy.actor(), &model, &seeds, 2)?;
    println!(
        "{} in {name}: return {:.1} +- {:.1}, normalized {:.1}, length {:.0} ({} episodes)",
        policy.provenance.name,
        stats.return_mean,
        stats.return_std,
        stats.normalized_mean,
        stats.length_mean,
        stats.episodes
    );
    Ok(())
}
