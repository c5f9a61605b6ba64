//! The client across the server's max connection age. A sweep plans over `PlanStream`s for
//! minutes and asks for its models again between points: the server's GOAWAY at the age limit
//! lets the open streams finish, the connection closes as the last one ends, and the
//! `GetModel` sent right then meets the closing connection. It must be tried again on the
//! reconnected channel rather than fail the sweep.

mod common;

use std::time::Duration;

use offdyn_client::grpc::{ConnectOptions, FailoverSession, Pool, RetryPolicy};
use offdyn_models::{Preset, write_untrained_bundle};
use offdyn_server::{ModelSource, RunningServer, ServerConfig};

#[tokio::test]
async fn get_model_answers_after_the_server_closed_the_connection_for_its_age() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let bundle = tmp.path().join("bundle");
    write_untrained_bundle(&bundle, "hopper", 11, 3, Preset::Tiny, 0).expect("bundle");
    let mut config = ServerConfig::new(vec![ModelSource {
        name: "hop".into(),
        dir: bundle,
    }]);
    config.metrics_listen = None;
    config.max_connection_age = Some(Duration::from_millis(300));
    let server = RunningServer::start(config).await.expect("server starts");
    let pool = Pool::connect(&ConnectOptions::new(vec![format!(
        "http://{}",
        server.grpc_addr()
    )]))
    .await
    .expect("connects");
    pool.get_model("hop")
        .await
        .expect("GetModel on a new connection");
    let input = common::hop_input();
    for round in 0..5 {
        // A stream open across the age limit, as an evaluation's episodes are, then ended.
        let mut session = FailoverSession::new(pool.clone(), 0, RetryPolicy::default());
        session
            .plan(&input)
            .await
            .expect("plan before the age limit");
        tokio::time::sleep(Duration::from_millis(500)).await;
        session
            .plan(&input)
            .await
            .expect("plan across the age limit");
        drop(session);
        let model = pool
            .get_model("hop")
            .await
            .unwrap_or_else(|e| panic!("GetModel after the age limit (round {round}): {e}"));
        assert_eq!((model.obs_dim, model.act_dim), (11, 3));
    }
    let missing = pool.get_model("nope").await.expect_err("unknown model");
    assert!(missing.to_string().contains("NOT_FOUND"), "{missing}");
    server.shutdown().await.expect("clean shutdown");
}
