//! Shared set-up of the integration tests: real Tiny bundles in a tempdir, a real server on a
//! loopback port, a tonic client, and a minimal HTTP GET for the admin server.

#![allow(dead_code)]

use std::net::SocketAddr;
use std::path::Path;

use offdyn_planner::Preset;
use offdyn_proto::planner::v1 as pb;
use offdyn_server::{ModelSource, RunningServer, ServerConfig};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tonic::transport::Channel;

/// Hopper's dims (Gymnasium v4).
pub const OBS_DIM: usize = 11;
/// Hopper's action dim.
pub const ACT_DIM: usize = 3;
/// Model name used by the tests.
pub const MODEL: &str = "hopper-tiny";

/// Write an untrained Tiny bundle for hopper under `root/name`.
pub fn write_bundle(root: &Path, name: &str) -> std::path::PathBuf {
    let dir = root.join(name);
    offdyn_planner::bundle::write_untrained_bundle(
        &dir,
        "hopper",
        OBS_DIM,
        ACT_DIM,
        Preset::Tiny,
        3,
    )
    .expect("write tiny bundle");
    dir
}

/// A config serving one Tiny hopper bundle as [`MODEL`], on loopback port 0.
pub fn config(root: &Path) -> ServerConfig {
    let dir = write_bundle(root, "bundle");
    ServerConfig::new(vec![ModelSource {
        name: MODEL.into(),
        dir,
    }])
}

/// Start a server and connect a client to it.
pub async fn start(
    config: ServerConfig,
) -> (RunningServer, pb::planner_client::PlannerClient<Channel>) {
    let server = RunningServer::start(config).await.expect("server starts");
    let client = client(server.grpc_addr()).await;
    (server, client)
}

/// A client for `addr`.
pub async fn client(addr: SocketAddr) -> pb::planner_client::PlannerClient<Channel> {
    pb::planner_client::PlannerClient::connect(format!("http://{addr}"))
        .await
        .expect("client connects")
}

/// A raw channel to `addr` (for the health and reflection clients).
pub async fn channel(addr: SocketAddr) -> Channel {
    Channel::from_shared(format!("http://{addr}"))
        .expect("uri")
        .connect()
        .await
        .expect("channel connects")
}

/// A good request for [`MODEL`] with `seed`.
pub fn request(seed: u64) -> pb::PlanRequest {
    pb::PlanRequest {
        model: MODEL.into(),
        state: (0..OBS_DIM).map(|i| 0.1 * i as f32 - 0.3).collect(),
        context: Some(pb::Context {
            r#return: 1.0,
            dynamics_score: 1.0,
            inverse_context: 0.0,
        }),
        overrides: Some(pb::Overrides {
            seed: Some(seed),
            ..Default::default()
        }),
        request_id: format!("req-{seed}"),
    }
}

/// `GET path` on the admin server; returns (status code, body).
pub async fn http_get(addr: SocketAddr, path: &str) -> (u16, String) {
    let mut stream = tokio::net::TcpStream::connect(addr)
        .await
        .expect("connect admin");
    let req = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    stream.write_all(req.as_bytes()).await.expect("write");
    let mut buf = String::new();
    stream.read_to_string(&mut buf).await.expect("read");
    let status = buf
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .expect("status line");
    let body = buf
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    (status, body)
}

/// Sum of the samples of `metric` (a line prefix, labels included) in a Prometheus text body.
pub fn metric_value(body: &str, metric: &str) -> f64 {
    body.lines()
        .filter(|l| l.starts_with(metric))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}
