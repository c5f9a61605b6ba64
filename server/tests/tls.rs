//! gRPC over TLS on a loopback port, with a self-signed certificate generated at test time:
//! a client that trusts it plans and checks health; a plaintext client and a client that
//! trusts another certificate get no answer; the bearer token still applies over TLS (health
//! exempt). Needs the `tls` feature (on by default).
#![cfg(feature = "tls")]

mod common;

use std::path::Path;

use common::*;
use offdyn_proto::planner::v1 as pb;
use offdyn_server::RunningServer;
use offdyn_server::config::TlsPaths;
use tonic::Code;
use tonic::transport::{Certificate, Channel, ClientTlsConfig};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

/// A self-signed certificate for `localhost` and 127.0.0.1: (certificate PEM, key PEM).
fn self_signed() -> (String, String) {
    let ck = rcgen::generate_simple_self_signed(vec!["localhost".to_string(), "127.0.0.1".into()])
        .expect("generate a certificate");
    (ck.cert.pem(), ck.signing_key.serialize_pem())
}

/// Write the PEMs under `dir` and return the server's TLS paths.
fn write_pems(dir: &Path, cert: &str, key: &str) -> TlsPaths {
    let (c, k) = (dir.join("server.crt"), dir.join("server.key"));
    std::fs::write(&c, cert).expect("write cert");
    std::fs::write(&k, key).expect("write key");
    TlsPaths { cert: c, key: k }
}

/// A TLS channel to `port` trusting `ca_pem`, for server name `localhost`.
async fn tls_channel(port: u16, ca_pem: &str) -> Result<Channel, tonic::transport::Error> {
    let tls = ClientTlsConfig::new()
        .ca_certificate(Certificate::from_pem(ca_pem))
        .domain_name("localhost");
    Channel::from_shared(format!("https://127.0.0.1:{port}"))
        .expect("uri")
        .tls_config(tls)?
        .connect()
        .await
}

#[tokio::test]
async fn tls_client_plans_and_plaintext_or_untrusting_clients_do_not() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (cert, key) = self_signed();
    let mut cfg = config(tmp.path());
    cfg.tls = Some(write_pems(tmp.path(), &cert, &key));
    cfg.auth_token = Some("s3cret".into());
    let server = RunningServer::start(cfg).await.expect("TLS server starts");
    let port = server.grpc_addr().port();

    let channel = tls_channel(port, &cert).await.expect("TLS connects");
    let mut client = pb::planner_client::PlannerClient::new(channel.clone());

    // Over TLS the token still applies: none is UNAUTHENTICATED, health answers without one.
    let status = client.plan(request(3)).await.expect_err("no token");
    assert_eq!(status.code(), Code::Unauthenticated, "{status:?}");
    let health = HealthClient::new(channel.clone())
        .check(HealthCheckRequest {
            service: offdyn_proto::PLANNER_SERVICE_NAME.into(),
        })
        .await
        .expect("health over TLS needs no token")
        .into_inner();
    assert_eq!(health.status(), ServingStatus::Serving);

    let mut with_token = tonic::Request::new(request(3));
    with_token
        .metadata_mut()
        .insert("authorization", "Bearer s3cret".parse().expect("ascii"));
    let plan = client
        .plan(with_token)
        .await
        .expect("plan over TLS")
        .into_inner();
    assert_eq!(plan.action.len(), ACT_DIM);
    assert_eq!(plan.planned_states.len(), plan.horizon as usize * OBS_DIM);

    // Plaintext HTTP/2 to the TLS port: no gRPC answer.
    let plain = async {
        let ch = Channel::from_shared(format!("http://127.0.0.1:{port}"))
            .expect("uri")
            .connect()
            .await?;
        let r = HealthClient::new(ch)
            .check(HealthCheckRequest::default())
            .await;
        Ok::<_, tonic::transport::Error>(r)
    };
    match tokio::time::timeout(std::time::Duration::from_secs(10), plain).await {
        Err(_) | Ok(Err(_)) | Ok(Ok(Err(_))) => {}
        Ok(Ok(Ok(r))) => panic!("plaintext client got an answer from the TLS port: {r:?}"),
    }

    // A client that trusts another certificate refuses the server's.
    let (other, _) = self_signed();
    match tls_channel(port, &other).await {
        Err(_) => {}
        Ok(ch) => {
            let r = HealthClient::new(ch)
                .check(HealthCheckRequest::default())
                .await;
            assert!(r.is_err(), "untrusted certificate accepted: {r:?}");
        }
    }

    server.shutdown().await.expect("clean shutdown");
}

#[tokio::test]
async fn unreadable_or_invalid_key_material_is_refused_at_start() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut cfg = config(tmp.path());
    cfg.tls = Some(TlsPaths {
        cert: tmp.path().join("missing.crt"),
        key: tmp.path().join("missing.key"),
    });
    let err = RunningServer::start(cfg)
        .await
        .err()
        .expect("missing cert refused")
        .to_string();
    assert!(err.contains("missing.crt"), "{err}");

    let mut cfg = config(tmp.path());
    cfg.tls = Some(write_pems(tmp.path(), "not a certificate", "not a key"));
    assert!(
        RunningServer::start(cfg).await.is_err(),
        "garbage PEM must be refused at start"
    );
}
