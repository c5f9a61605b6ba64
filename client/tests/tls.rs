//! The client over TLS: a real `offdyn-server` on a loopback port with a self-signed
//! certificate generated at test time; `--tls-ca` (ConnectOptions::tls_ca) trusting it
//! connects and plans, plaintext and bad CA files are clear errors.

mod common;

use std::time::Duration;

use offdyn_client::grpc::{ConnectOptions, Pool};
use offdyn_models::{Preset, write_untrained_bundle};
use offdyn_server::config::TlsPaths;
use offdyn_server::{ModelSource, RunningServer, ServerConfig};

#[tokio::test]
async fn client_connects_and_plans_over_tls_with_its_ca_file() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let bundle = tmp.path().join("bundle");
    write_untrained_bundle(&bundle, "hopper", 11, 3, Preset::Tiny, 0).expect("bundle");
    let ck = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).expect("cert");
    let (cert, key, ca) = (
        tmp.path().join("server.crt"),
        tmp.path().join("server.key"),
        tmp.path().join("ca.pem"),
    );
    std::fs::write(&cert, ck.cert.pem()).expect("write cert");
    std::fs::write(&key, ck.signing_key.serialize_pem()).expect("write key");
    std::fs::write(&ca, ck.cert.pem()).expect("write ca");

    let mut config = ServerConfig::new(vec![ModelSource {
        name: "hop".into(),
        dir: bundle,
    }]);
    config.metrics_listen = None;
    config.tls = Some(TlsPaths { cert, key });
    let server = RunningServer::start(config)
        .await
        .expect("TLS server starts");
    let port = server.grpc_addr().port();

    // host:port means https:// once a CA is given; the certificate names `localhost`.
    let mut opts = ConnectOptions::new(vec![format!("localhost:{port}")]);
    opts.connect_timeout = Duration::from_secs(5);
    opts.tls_ca = Some(ca.clone());
    let pool = Pool::connect(&opts).await.expect("connects over TLS");
    assert!(pool.addr(0).starts_with("https://"), "{}", pool.addr(0));
    let model = pool.get_model("hop").await.expect("GetModel over TLS");
    assert_eq!((model.obs_dim, model.act_dim), (11, 3));
    let plan = pool
        .plan(0, &common::hop_input())
        .await
        .expect("plan over TLS");
    assert_eq!(plan.action.len(), 3);

    // By IP address, with the certificate's name given separately.
    let mut by_ip = opts.clone();
    by_ip.servers = vec![format!("127.0.0.1:{port}")];
    by_ip.tls_domain = Some("localhost".into());
    Pool::connect(&by_ip)
        .await
        .expect("connects by IP with --tls-domain");

    // Plaintext to the TLS port: unreachable, within the connect timeout.
    let mut plain = ConnectOptions::new(vec![format!("http://127.0.0.1:{port}")]);
    plain.connect_timeout = Duration::from_secs(2);
    let err = Pool::connect(&plain)
        .await
        .err()
        .expect("plaintext client must not count the TLS server as reachable")
        .to_string();
    assert!(err.contains(&port.to_string()), "{err}");

    // A CA that did not sign the server's certificate.
    let other = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).expect("cert");
    let other_ca = tmp.path().join("other.pem");
    std::fs::write(&other_ca, other.cert.pem()).expect("write");
    let mut wrong = opts.clone();
    wrong.tls_ca = Some(other_ca);
    wrong.connect_timeout = Duration::from_secs(2);
    assert!(
        Pool::connect(&wrong).await.is_err(),
        "untrusted certificate accepted"
    );

    // Clear errors before connecting: http:// with a CA, a missing CA file, a non-PEM CA.
    let mut mixed = opts.clone();
    mixed.servers = vec![format!("http://localhost:{port}")];
    assert_refused(&mixed, "https://").await;
    let mut missing = opts.clone();
    missing.tls_ca = Some(tmp.path().join("nope.pem"));
    assert_refused(&missing, "nope.pem").await;
    let garbage = tmp.path().join("garbage.pem");
    std::fs::write(&garbage, "hello").expect("write");
    let mut bad = opts.clone();
    bad.tls_ca = Some(garbage);
    assert_refused(&bad, "no PEM certificate").await;

    server.shutdown().await.expect("clean shutdown");
}

/// Asserts that connecting with `opts` fails with an error naming `expect`.
async fn assert_refused(opts: &ConnectOptions, expect: &str) {
    let err = Pool::connect(opts)
        .await
        .err()
        .expect("refused")
        .to_string();
    assert!(err.contains(expect), "{err}");
}
