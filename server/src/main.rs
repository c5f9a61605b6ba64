//! `offdyn-server`: serve trained offdyn planners over gRPC. See `--help`.

use anyhow::Context;
use clap::Parser;
use offdyn_server::{Args, ServerConfig, logging, run, shutdown};

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    logging::init(args.log_format, &args.log)?;
    let config = ServerConfig::from_args(&args)?;
    run(config, shutdown::signal())
        .await
        .context("offdyn-server stopped with an error")?;
    Ok(())
}
