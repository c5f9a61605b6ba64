//! `collect` and `datasets`.

use clap::Args;

/// Flags of `offdyn collect`.
#[derive(Debug, Args)]
pub struct CollectArgs {}

/// Runs `collect`.
pub fn run_collect(_a: CollectArgs) -> anyhow::Result<()> {
    anyhow::bail!("collect: not implemented yet")
}

/// Flags of `offdyn datasets`.
#[derive(Debug, Args)]
pub struct DatasetsArgs {}

/// Runs `datasets`.
pub fn run_datasets(_a: DatasetsArgs) -> anyhow::Result<()> {
    anyhow::bail!("datasets: not implemented yet")
}
