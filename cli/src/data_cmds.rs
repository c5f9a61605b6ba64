//! `collect` and `datasets`.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use offdyn_agents::collect::{CollectConfig, TARGET_TRANSITIONS, collect};
use offdyn_agents::policy::Policy;
use offdyn_data::{read_hdf5, summary, write_hdf5};
use offdyn_envs::{EnvKind, Registry, Variant, normalized_score, table1_names, variant};

use offdyn_lab::provenance::git_revision;

/// Transitions of the paper's source datasets (D4RL medium-expert, about 2M).
const PAPER_SOURCE_SIZE: usize = 2_000_000;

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
    /// Transitions (default: 200000 for source, 10000 for target).
    #[arg(long)]
    size: Option<usize>,
    /// Source datasets at the paper's size (2,000,000 transitions, as D4RL's medium-expert).
    #[arg(long, conflicts_with = "size")]
    paper_size: bool,
    /// Directory of the committed policies (<env>-{medium,expert}.{ckpt,json}).
    #[arg(long, default_value = "policies")]
    policies_dir: PathBuf,
    /// Output directory of the HDF5 files.
    #[arg(long, default_value = "runs/datasets")]
    data_dir: PathBuf,
    /// Seed of the episode resets (same seed, same bytes).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Episodes stepped together (part of the determinism contract: keep it fixed).
    #[arg(long, default_value_t = 10)]
    n_envs: usize,
    /// Threads stepping the environments (does not change the data).
    #[arg(long, default_value_t = 1)]
    threads: usize,
}

fn load_policy(dir: &Path, env: &str, level: &str) -> anyhow::Result<Policy> {
    let p = dir.join(format!("{env}-{level}.ckpt"));
    Policy::load(&p).with_context(|| format!("loading policy {}", p.display()))
}

fn cfg(a: &CollectArgs) -> CollectConfig {
    CollectConfig {
        seed: a.seed,
        n_envs: a.n_envs,
        threads: a.threads,
        revision: git_revision(),
    }
}

fn collect_source(a: &CollectArgs, env: &str) -> anyhow::Result<PathBuf> {
    let v = variant(env)?;
    if !v.is_source() {
        bail!("--source wants a source env (hopper, walker2d, halfcheetah), got {env}");
    }
    let size = if a.paper_size {
        PAPER_SOURCE_SIZE
    } else {
        a.size.unwrap_or(200_000)
    };
    let medium = load_policy(&a.policies_dir, env, "medium")?;
    let expert = load_policy(&a.policies_dir, env, "expert")?;
    let half = size / 2;
    let (ds, stats) = collect(
        &v,
        &[(&medium, half), (&expert, size - half)],
        "source-medium-expert",
        &cfg(a),
    )?;
    let out = a.data_dir.join(format!("{env}-medium-expert.hdf5"));
    write_hdf5(&ds, &out).with_context(|| format!("writing {}", out.display()))?;
    for s in stats {
        println!(
            "{}: {} transitions, {} episodes, return {:.1} +- {:.1}, normalized {:.1}",
            s.policy, s.transitions, s.episodes, s.return_mean, s.return_std, s.normalized_score
        );
    }
    println!("wrote {}", out.display());
    Ok(out)
}

fn collect_target(a: &CollectArgs, v: &Variant) -> anyhow::Result<PathBuf> {
    let size = a.size.unwrap_or(TARGET_TRANSITIONS);
    let env = v.kind.name();
    let expert = load_policy(&a.policies_dir, env, "expert")?;
    let (ds, stats) = collect(v, &[(&expert, size)], "target", &cfg(a))?;
    let out = a.data_dir.join(format!("{}-target.hdf5", v.name));
    write_hdf5(&ds, &out).with_context(|| format!("writing {}", out.display()))?;
    for s in stats {
        println!(
            "{} in {}: {} transitions, {} episodes, return {:.1} +- {:.1}, normalized {:.1}",
            s.policy,
            v.name,
            s.transitions,
            s.episodes,
            s.return_mean,
            s.return_std,
            s.normalized_score
        );
    }
    println!("wrote {}", out.display());
    Ok(out)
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
    std::fs::create_dir_all(&a.data_dir)
        .with_context(|| format!("creating {}", a.data_dir.display()))?;
    if let Some(env) = &a.source {
        collect_source(&a, env)?;
    }
    if let Some(v) = &target {
        collect_target(&a, v)?;
    }
    if a.all {
        let have = |kind: EnvKind| {
            ["medium", "expert"].iter().all(|l| {
                a.policies_dir
                    .join(format!("{}-{l}.ckpt", kind.name()))
                    .is_file()
            })
        };
        let mut done = 0;
        for kind in EnvKind::ALL {
            if have(kind) {
                collect_source(&a, kind.name())?;
                done += 1;
            } else {
                tracing::warn!(env = kind.name(), "no committed policies: skipped");
            }
        }
        for name in table1_names() {
            let v = variant(name)?;
            if have(v.kind) {
                collect_target(&a, &v)?;
                done += 1;
            }
        }
        if done == 0 {
            bail!("no env has policies under {}", a.policies_dir.display());
        }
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

fn hdf5_files(dir: &Path, out: &mut Vec<PathBuf>) -> anyhow::Result<()> {
    for e in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let p = e?.path();
        if p.is_dir() {
            hdf5_files(&p, out)?;
        } else if p.extension().is_some_and(|x| x == "hdf5" || x == "h5") {
            out.push(p);
        }
    }
    Ok(())
}

/// The env of a dataset: its metadata's `env`, else the file name's prefix (D4RL names such as
/// `hopper-medium-expert-v2.hdf5`).
fn env_of(meta: &serde_json::Value, path: &Path) -> Option<EnvKind> {
    let name = meta
        .get("env")
        .and_then(|v| v.as_str())
        .map(str::to_string)
        .or_else(|| path.file_name().map(|f| f.to_string_lossy().to_lowercase()))?;
    EnvKind::ALL
        .into_iter()
        .find(|k| name.starts_with(k.name()))
}

/// Runs `datasets`: a Markdown table of every dataset.
pub fn run_datasets(a: DatasetsArgs) -> anyhow::Result<()> {
    let mut files = Vec::new();
    hdf5_files(&a.data_dir, &mut files)?;
    files.sort();
    if a.hashes {
        println!("| dataset | content sha256 | file sha256 | collected at revision |");
        println!("|---|---|---|---|");
        for f in files {
            let ds = read_hdf5(&f).with_context(|| format!("reading {}", f.display()))?;
            let rel = f.strip_prefix(&a.data_dir).unwrap_or(&f);
            println!(
                "| {} | {} | {} | {} |",
                rel.display(),
                ds.content_sha256(),
                offdyn_models::bundle::sha256_file(&f)?,
                ds.metadata
                    .get("revision")
                    .and_then(|v| v.as_str())
                    .unwrap_or("-")
            );
        }
        return Ok(());
    }
    println!(
        "| dataset | env | kind | transitions | complete episodes | return mean | return std | normalized | policies |"
    );
    println!("|---|---|---|---:|---:|---:|---:|---:|---|");
    for f in files {
        let ds = read_hdf5(&f).with_context(|| format!("reading {}", f.display()))?;
        let s = summary(&ds);
        let kind = env_of(&ds.metadata, &f);
        let norm = kind.map_or("-".into(), |k| {
            format!("{:.1}", normalized_score(k, s.complete_return_mean))
        });
        let policies: Vec<String> = ds
            .metadata
            .get("segments")
            .and_then(|v| v.as_array())
            .map(|segs| {
                segs.iter()
                    .filter_map(|s| s.get("policy").and_then(|p| p.as_str()).map(String::from))
                    .collect()
            })
            .unwrap_or_default();
        let rel = f.strip_prefix(&a.data_dir).unwrap_or(&f);
        println!(
            "| {} | {} | {} | {} | {} | {:.1} | {:.1} | {} | {} |",
            rel.display(),
            kind.map_or("?", |k| k.name()),
            ds.metadata
                .get("kind")
                .and_then(|v| v.as_str())
                .unwrap_or("-"),
            s.transitions,
            s.complete_episodes,
            s.complete_return_mean,
            s.complete_return_std,
            norm,
            if policies.is_empty() {
                "-".into()
            } else {
                policies.join(" + ")
            }
        );
    }
    Ok(())
}
