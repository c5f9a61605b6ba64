//! Compiles `offdyn/planner/v1/planner.proto` with protox (pure Rust; no system `protoc`),
//! generates prost messages and tonic client/server code, and writes the encoded file
//! descriptor set that the server hands to gRPC reflection.

use prost::Message;
use std::path::PathBuf;

const PROTO: &str = "offdyn/planner/v1/planner.proto";

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let manifest_dir = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?);
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    println!("cargo:rerun-if-changed={PROTO}");

    let fds =
        protox::compile([PROTO], [&manifest_dir]).map_err(|e| format!("compiling {PROTO}: {e}"))?;
    std::fs::write(out_dir.join("planner_descriptor.bin"), fds.encode_to_vec())?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .compile_fds(fds)?;
    Ok(())
}
