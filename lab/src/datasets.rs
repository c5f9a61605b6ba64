//! The datasets an experiment trains on: collecting them with the committed behaviour
//! policies (`offdyn collect`), and the table of what a data directory holds
//! (`offdyn datasets`).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use offdyn_agents::collect::{CollectConfig, SegmentStats, TARGET_TRANSITIONS, collect};
use offdyn_agents::policy::Policy;
use offdyn_data::{read_hdf5, summary, write_hdf5};
use offdyn_envs::{EnvKind, Variant, normalized_score, table1_names, variant};

use crate::error::{Context as _, Result, bail};
use crate::provenance::git_revision;

/// Source datasets at the paper's size (D4RL's medium-expert).
pub const PAPER_SOURCE_SIZE: usize = 2_000_000;

/// How datasets are collected (the flags of `offdyn collect` after what to collect).
#[derive(Debug, Clone)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct CollectOptions {
    /// Transitions (default: 200000 for source, 10000 for target).
    #[cfg_attr(feature = "clap", arg(long))]
    pub size: Option<usize>,
    /// Source datasets at the paper's size (2,000,000 transitions, as D4RL's medium-expert).
    #[cfg_attr(feature = "clap", arg(long, conflicts_with = "size"))]
    pub paper_size: bool,
    /// Directory of the committed policies (<env>-{medium,expert}.{ckpt,json}).
    #[cfg_attr(feature = "clap", arg(long, default_value = "policies"))]
    pub policies_dir: PathBuf,
    /// Output directory of the HDF5 files.
    #[cfg_attr(feature = "clap", arg(long, default_value = "runs/datasets"))]
    pub data_dir: PathBuf,
    /// Seed of the episode resets (same seed, same bytes).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 0))]
    pub seed: u64,
    /// Episodes stepped together (part of the determinism contract: keep it fixed).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 10))]
    pub n_envs: usize,
    /// Threads stepping the environments (does not change the data).
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 1))]
    pub threads: usize,
}

/// One dataset written.
#[derive(Debug, Clone)]
pub struct Collected {
    /// The HDF5 file.
    pub path: PathBuf,
    /// The variant it was collected in.
    pub variant: String,
    /// Whether it is a source (medium-expert) dataset.
    pub source: bool,
    /// What each behaviour policy contributed.
    pub stats: Vec<SegmentStats>,
}

fn load_policy(dir: &Path, env: &str, level: &str) -> Result<Policy> {
    let p = dir.join(format!("{env}-{level}.ckpt"));
    Policy::load(&p).with_context(|| format!("loading policy {}", p.display()))
}

fn cfg(a: &CollectOptions) -> CollectConfig {
    CollectConfig {
        seed: a.seed,
        n_envs: a.n_envs,
        threads: a.threads,
        revision: git_revision(),
    }
}

/// The medium-expert dataset of source env `env`: medium-policy rollouts followed by expert
/// rollouts (half each), written to `<data-dir>/<env>-medium-expert.hdf5`.
pub fn collect_source(a: &CollectOptions, env: &str) -> Result<Collected> {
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
    Ok(Collected {
        path: out,
        variant: v.name,
        source: true,
        stats,
    })
}

/// The target dataset of variant `v`: the source-trained expert in the shifted dynamics,
/// written to `<data-dir>/<variant>-target.hdf5`.
pub fn collect_target(a: &CollectOptions, v: &Variant) -> Result<Collected> {
    let size = a.size.unwrap_or(TARGET_TRANSITIONS);
    let env = v.kind.name();
    let expert = load_policy(&a.policies_dir, env, "expert")?;
    let (ds, stats) = collect(v, &[(&expert, size)], "target", &cfg(a))?;
    let out = a.data_dir.join(format!("{}-target.hdf5", v.name));
    write_hdf5(&ds, &out).with_context(|| format!("writing {}", out.display()))?;
    Ok(Collected {
        path: out,
        variant: v.name.clone(),
        source: false,
        stats,
    })
}

/// Every dataset of every Table 1 setting whose env has committed policies (the source
/// medium-expert sets, then all target sets), each handed to `done` once written.
pub fn collect_all(a: &CollectOptions, done: &mut dyn FnMut(&Collected)) -> Result<()> {
    let have = |kind: EnvKind| {
        ["medium", "expert"].iter().all(|l| {
            a.policies_dir
                .join(format!("{}-{l}.ckpt", kind.name()))
                .is_file()
        })
    };
    let mut n = 0;
    for kind in EnvKind::ALL {
        if have(kind) {
            done(&collect_source(a, kind.name())?);
            n += 1;
        } else {
            tracing::warn!(env = kind.name(), "no committed policies: skipped");
        }
    }
    for name in table1_names() {
        let v = variant(name)?;
        if have(v.kind) {
            done(&collect_target(a, &v)?);
            n += 1;
        }
    }
    if n == 0 {
        bail!("no env has policies under {}", a.policies_dir.display());
    }
    Ok(())
}

fn hdf5_files(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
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

/// A Markdown table of every dataset under `data_dir` (searched recursively): returns and the
/// normalized score over its complete episodes, or with `hashes` each one's content and file
/// SHA-256 and the revision that collected it.
pub fn table(data_dir: &Path, hashes: bool) -> Result<String> {
    let mut files = Vec::new();
    hdf5_files(data_dir, &mut files)?;
    files.sort();
    let mut w = String::new();
    if hashes {
        writeln!(
            w,
            "| dataset | content sha256 | file sha256 | collected at revision |"
        )?;
        writeln!(w, "|---|---|---|---|")?;
        for f in files {
            let ds = read_hdf5(&f).with_context(|| format!("reading {}", f.display()))?;
            let rel = f.strip_prefix(data_dir).unwrap_or(&f);
            writeln!(
                w,
                "| {} | {} | {} | {} |",
                rel.display(),
                ds.content_sha256(),
                offdyn_models::bundle::sha256_file(&f)?,
                ds.metadata
                    .get("revision")
                    .and_then(|v| v.as_str())
                    .unwrap_or("-")
            )?;
        }
        return Ok(w);
    }
    writeln!(
        w,
        "| dataset | env | kind | transitions | complete episodes | return mean | return std | normalized | policies |"
    )?;
    writeln!(w, "|---|---|---|---:|---:|---:|---:|---:|---|")?;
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
        let rel = f.strip_prefix(data_dir).unwrap_or(&f);
        writeln!(
            w,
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
        )?;
    }
    Ok(w)
}
