//! `collect` and `datasets` (`offdyn_lab::datasets`).

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use offdyn_envs::{Registry, variant};
use offdyn_lab::datasets::{self, CollectOptions, Collected};

/// Flags of `offdyn collect`.
#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("what").required(true).args(["source", "target", "all"])))]
pub struct CollectArgs {
    /// Source env (hopper, walker2d, halfcheetah): medium-expert data, medium-policy rollouts
    /// followed by expert rollouts (half each), written to <data-dir>/<env>-medium-expert.hdf5.
    #[arg(long)]
    source: Option<String>,
    /// Target variant (a Table 1 setting such as hopper-foot-friction, a family name such as
    /// hopper-gravity-0.5, or a variant of the --variants file): transitions of the
    /// source-trained expert in the shifted dynamics, written to
    /// <data-dir>/<variant>-target.hdf5.
    #[arg(long)]
    target: Option<String>,
    /// A variants file (JSON, the schema of envs/variants.json, docs/variants.md) whose
    /// variants --target may name, on top of the built-in ones. Loaded and validated in full
    /// before anything is collected or written.
    #[arg(long, value_name = "FILE")]
    variants: Option<PathBuf>,
    /// Every dataset of every Table 1 setting whose env has committed policies: the source
    /// medium-expert sets and all target sets.
    #[arg(long)]
    all: bool,
    #[command(flatten)]
    options: CollectOptions,
}

fn print(c: &Collected) {
    for s in &c.stats {
        if c.source {
            println!(
                "{}: {} transitions, {} episodes, return {:.1} +- {:.1}, normalized {:.1}",
                s.policy,
                s.transitions,
                s.episodes,
                s.return_mean,
                s.return_std,
                s.normalized_score
            );
        } else {
            println!(
                "{} in {}: {} transitions, {} episodes, return {:.1} +- {:.1}, normalized {:.1}",
                s.policy,
                c.variant,
                s.transitions,
                s.episodes,
                s.return_mean,
                s.return_std,
                s.normalized_score
            );
        }
    }
    println!("wrote {}", c.path.display());
}

/// Runs `collect`.
pub fn run_collect(a: CollectArgs) -> anyhow::Result<()> {
    // Every name is resolved (and the variants file validated) before anything is written.
    let registry = Registry::open(a.variants.as_deref())?;
    let target = match &a.target {
        Some(name) => {
            let v = registry.variant(name)?;
            if v.is_source() {
                bail!("--target wants a shifted variant (see Table 1), got source env {name}");
            }
            Some(v)
        }
        None => None,
    };
    if let Some(env) = &a.source {
        variant(env)?;
    }
    std::fs::create_dir_all(&a.options.data_dir)
        .with_context(|| format!("creating {}", a.options.data_dir.display()))?;
    let o = &a.options;
    if let Some(env) = &a.source {
        print(&datasets::collect_source(o, env)?);
    }
    if let Some(v) = &target {
        print(&datasets::collect_target(o, v)?);
    }
    if a.all {
        datasets::collect_all(o, &mut print)?;
    }
    Ok(())
}

/// Flags of `offdyn datasets`.
#[derive(Debug, Args)]
pub struct DatasetsArgs {
    /// Directory searched (recursively) for *.hdf5 files.
    #[arg(long, default_value = "runs/datasets")]
    data_dir: PathBuf,
    /// Print each dataset's hashes instead: the content's (the decoded transitions, equal
    /// across machines and HDF5 versions), the file's (its bytes) and the revision that
    /// collected it, as recorded in a bundle's provenance.
    #[arg(long)]
    hashes: bool,
}

/// Runs `datasets`: a Markdown table of every dataset.
pub fn run_datasets(a: DatasetsArgs) -> anyhow::Result<()> {
    print!("{}", datasets::table(&a.data_dir, a.hashes)?);
    Ok(())
}
