//! The real server on a loopback port, called with a tonic client.

mod common;

use std::time::Duration;

use common::*;
use offdyn_proto::planner::v1 as pb;
use tonic::Code;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

#[tokio::test]
async fn plan_has_the_right_shapes_and_is_deterministic_for_a_seed() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (server, mut client) = start(config(tmp.path())).await;

    let models = client
        .list_models(pb::ListModelsRequest {})
        .await
        .expect("list")
        .into_inner()
        .models;
    assert_eq!(models.len(), 1);
    let info = &models[0];
    assert_eq!(
        (info.name.as_str(), info.obs_dim, info.act_dim),
        (MODEL, 11, 3)
    );
    assert_eq!(info.preset, "tiny");
    let horizon = info.horizon as usize;
    assert!(horizon > 1);

    let a = client.plan(request(7)).await.expect("plan").into_inner();
    assert_eq!(a.action.len(), ACT_DIM);
    assert_eq!(a.planned_states.len(), horizon * OBS_DIM);
    assert_eq!(a.planned_actions.len(), horizon * ACT_DIM);
    assert_eq!((a.horizon as usize, a.obs_dim, a.act_dim), (horizon, 11, 3));
    assert_eq!(a.kind(), pb::ModelKind::DiffusionPlanner);
    assert_eq!(a.request_id, "req-7");
    assert!(
        a.action
            .iter()
            .chain(&a.planned_states)
            .chain(&a.planned_actions)
            .all(|v| v.is_finite())
    );
    let t = a.timings.expect("timings");
    assert!(t.total_us >= t.inference_us && t.inference_us > 0, "{t:?}");
    // The first action of the plan is the action to take.
    assert_eq!(a.action, a.planned_actions[..ACT_DIM]);

    let b = client.plan(request(7)).await.expect("plan").into_inner();
    assert_eq!(a.planned_states, b.planned_states, "same seed, same plan");
    assert_eq!(a.action, b.action);
    let c = client.plan(request(8)).await.expect("plan").into_inner();
    assert_ne!(
        a.planned_states, c.planned_states,
        "another seed, another plan"
    );

    // No context = the target context [1, 1, 0].
    let mut no_ctx = request(7);
    no_ctx.context = None;
    let d = client.plan(no_ctx).await.expect("plan").into_inner();
    assert_eq!(a.planned_states, d.planned_states);

    server.shutdown().await.expect("clean shutdown");
}

#[tokio::test]
async fn each_bad_input_gets_its_code_and_the_server_keeps_serving() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (server, mut client) = start(config(tmp.path())).await;

    type Edit = fn(&mut pb::PlanRequest);
    let cases: &[(&str, Edit, Code, &str)] = &[
        (
            "short state",
            |r| {
                r.state.pop();
            },
            Code::InvalidArgument,
            "state has 10 values",
        ),
        (
            "long state",
            |r| r.state.push(0.0),
            Code::InvalidArgument,
            "observes 11",
        ),
        (
            "NaN state",
            |r| r.state[3] = f32::NAN,
            Code::InvalidArgument,
            "state[3] is NaN",
        ),
        (
            "Inf state",
            |r| r.state[0] = f32::NEG_INFINITY,
            Code::InvalidArgument,
            "finite",
        ),
        (
            "return out of range",
            |r| r.context.as_mut().map_or((), |c| c.r#return = 3.0),
            Code::InvalidArgument,
            "context.return",
        ),
        (
            "NaN dynamics score",
            |r| {
                r.context
                    .as_mut()
                    .map_or((), |c| c.dynamics_score = f32::NAN)
            },
            Code::InvalidArgument,
            "context.dynamics_score",
        ),
        (
            "zero steps",
            |r| {
                r.overrides
                    .as_mut()
                    .map_or((), |o| o.denoising_steps = Some(0))
            },
            Code::InvalidArgument,
            "denoising_steps is 0",
        ),
        (
            "too many steps",
            |r| {
                r.overrides
                    .as_mut()
                    .map_or((), |o| o.denoising_steps = Some(10_000))
            },
            Code::InvalidArgument,
            "denoising_steps is 10000",
        ),
        (
            "zero candidates",
            |r| r.overrides.as_mut().map_or((), |o| o.candidates = Some(0)),
            Code::InvalidArgument,
            "candidates is 0",
        ),
        (
            "too many candidates",
            |r| {
                r.overrides
                    .as_mut()
                    .map_or((), |o| o.candidates = Some(1_000_000))
            },
            Code::InvalidArgument,
            "candidates",
        ),
        (
            "negative guidance",
            |r| {
                r.overrides
                    .as_mut()
                    .map_or((), |o| o.guidance_weight = Some(-1.0))
            },
            Code::InvalidArgument,
            "guidance_weight",
        ),
        (
            "unknown model",
            |r| r.model = "nope".into(),
            Code::NotFound,
            "no model named `nope`",
        ),
        (
            "empty model",
            |r| r.model.clear(),
            Code::NotFound,
            "loaded: hopper-tiny",
        ),
    ];
    for (what, edit, code, fragment) in cases {
        let mut req = request(1);
        edit(&mut req);
        let status = client.plan(req).await.expect_err(what);
        assert_eq!(status.code(), *code, "{what}: {status:?}");
        assert!(
            status.message().contains(fragment),
            "{what}: `{}` lacks `{fragment}`",
            status.message()
        );
        // Still serving.
        client
            .plan(request(2))
            .await
            .unwrap_or_else(|e| panic!("after {what}: {e:?}"));
    }

    let status = client
        .get_model(pb::GetModelRequest {
            name: "nope".into(),
        })
        .await
        .expect_err("unknown model");
    assert_eq!(status.code(), Code::NotFound);
    let info = client
        .get_model(pb::GetModelRequest { name: MODEL.into() })
        .await
        .expect("known model")
        .into_inner();
    assert_eq!(info.obs_dim, 11);

    // Validation codes are counted by code in /metrics.
    let (_, body) = http_get(server.metrics_addr().expect("admin"), "/metrics").await;
    assert!(
        metric_value(&body, "offdyn_requests_total{code=\"INVALID_ARGUMENT\"") >= 11.0,
        "{body}"
    );
    server.shutdown().await.expect("clean shutdown");
}

#[tokio::test]
async fn concurrent_requests_are_batched_and_each_gets_its_own_answer() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut cfg = config(tmp.path());
    cfg.batch.max_wait = Duration::from_millis(100);
    let (server, mut client) = start(cfg).await;

    // Answers one at a time, for reference.
    const N: u64 = 8;
    let mut alone = Vec::new();
    for seed in 0..N {
        alone.push(client.plan(request(seed)).await.expect("plan").into_inner());
    }
    // The same requests all at once.
    let handles: Vec<_> = (0..N)
        .map(|seed| {
            let mut c = client.clone();
            tokio::spawn(async move { c.plan(request(seed)).await.map(|r| r.into_inner()) })
        })
        .collect();
    let mut max_batch_seen = 0;
    for (seed, h) in handles.into_iter().enumerate() {
        let got = h.await.expect("task").expect("plan");
        let want = &alone[seed];
        assert_eq!(got.request_id, want.request_id);
        let diff = got
            .planned_states
            .iter()
            .zip(&want.planned_states)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(
            diff < 1e-3,
            "seed {seed}: batched plan differs from alone by {diff}"
        );
        max_batch_seen = max_batch_seen.max(got.batch_size);
    }
    assert!(
        max_batch_seen > 1,
        "no request ran in a batch of more than one"
    );

    let (_, body) = http_get(server.metrics_addr().expect("admin"), "/metrics").await;
    let count = metric_value(&body, "offdyn_batch_size_count");
    let sum = metric_value(&body, "offdyn_batch_size_sum");
    assert!(
        sum > count,
        "batch sizes in /metrics never exceeded 1: sum {sum}, count {count}"
    );
    server.shutdown().await.expect("clean shutdown");
}

/// With the idle and reply spins on, a lone caller's plans and concurrent callers' plans are
/// the same as with them off.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_spins_change_no_answer() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (plain, mut client) = start(config(tmp.path())).await;
    let mut want = Vec::new();
    for seed in 0..4 {
        want.push(client.plan(request(seed)).await.expect("plan").into_inner());
    }
    plain.shutdown().await.expect("clean shutdown");

    let tmp = tempfile::tempdir().expect("tempdir");
    let mut cfg = config(tmp.path());
    cfg.batch.idle_spin = Duration::from_millis(2);
    cfg.batch.reply_spin = Duration::from_secs(5);
    let (server, mut client) = start(cfg).await;
    for (seed, want) in want.iter().enumerate() {
        let got = client
            .plan(request(seed as u64))
            .await
            .expect("plan")
            .into_inner();
        assert_eq!(got.planned_states, want.planned_states, "lone seed {seed}");
    }
    let handles: Vec<_> = (0..4u64)
        .map(|seed| {
            let mut c = client.clone();
            tokio::spawn(async move { c.plan(request(seed)).await.map(|r| r.into_inner()) })
        })
        .collect();
    for (seed, h) in handles.into_iter().enumerate() {
        let got = h.await.expect("task").expect("plan");
        let diff = got
            .planned_states
            .iter()
            .zip(&want[seed].planned_states)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(diff < 1e-3, "concurrent seed {seed}: differs by {diff}");
    }
    server.shutdown().await.expect("clean shutdown");
}

#[tokio::test]
async fn a_full_queue_answers_resource_exhausted_and_a_deadline_drops_the_entry() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut cfg = config(tmp.path());
    cfg.limits.max_concurrent = 1;
    // The first request holds the only permit while its batch waits for company.
    cfg.batch.max_wait = Duration::from_millis(400);
    let (server, client) = start(cfg).await;

    let handles: Vec<_> = (0..4)
        .map(|seed| {
            let mut c = client.clone();
            tokio::spawn(async move { c.plan(request(seed)).await })
        })
        .collect();
    let mut codes = Vec::new();
    for h in handles {
        codes.push(match h.await.expect("task") {
            Ok(_) => Code::Ok,
            Err(s) => {
                if s.code() == Code::ResourceExhausted {
                    assert!(s.message().contains("limit"), "{}", s.message());
                }
                s.code()
            }
        });
    }
    assert_eq!(
        codes.iter().filter(|c| **c == Code::Ok).count(),
        1,
        "{codes:?}"
    );
    assert_eq!(
        codes
            .iter()
            .filter(|c| **c == Code::ResourceExhausted)
            .count(),
        3,
        "{codes:?}"
    );

    // A client deadline shorter than the batch wait: the call fails with DEADLINE_EXCEEDED and
    // the model thread drops the abandoned entry before inference.
    let mut c = client.clone();
    let mut req = tonic::Request::new(request(5));
    req.set_timeout(Duration::from_millis(50));
    let status = c.plan(req).await.expect_err("deadline");
    assert!(
        matches!(status.code(), Code::DeadlineExceeded | Code::Cancelled),
        "{status:?}"
    );
    tokio::time::sleep(Duration::from_millis(600)).await;
    let (_, body) = http_get(server.metrics_addr().expect("admin"), "/metrics").await;
    assert!(
        metric_value(&body, "offdyn_dropped_requests_total") >= 1.0,
        "{body}"
    );

    let mut c = client.clone();
    c.plan(request(6)).await.expect("still serving");
    server.shutdown().await.expect("clean shutdown");
}

#[tokio::test]
async fn shutdown_drains_in_flight_requests_then_stops() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut cfg = config(tmp.path());
    cfg.batch.max_wait = Duration::from_millis(300);
    let (mut server, client) = start(cfg).await;
    let addr = server.grpc_addr();
    let admin = server.metrics_addr().expect("admin");

    let mut health = HealthClient::new(channel(addr).await);
    let status = health
        .check(HealthCheckRequest {
            service: offdyn_proto::PLANNER_SERVICE_NAME.into(),
        })
        .await
        .expect("health")
        .into_inner();
    assert_eq!(status.status(), ServingStatus::Serving);
    assert_eq!(http_get(admin, "/ready").await.0, 200);
    assert_eq!(http_get(admin, "/live").await.0, 200);

    let in_flight = {
        let mut c = client.clone();
        tokio::spawn(async move { c.plan(request(1)).await })
    };
    tokio::time::sleep(Duration::from_millis(50)).await;
    server.trigger_shutdown();
    let answered = in_flight
        .await
        .expect("task")
        .expect("in-flight request answered")
        .into_inner();
    assert_eq!(answered.action.len(), ACT_DIM);
    server.wait().await.expect("clean shutdown");
    assert!(
        pb::planner_client::PlannerClient::connect(format!("http://{addr}"))
            .await
            .is_err()
            || client.clone().plan(request(2)).await.is_err(),
        "server still answers after shutdown"
    );
}

#[tokio::test]
async fn plan_stream_answers_every_step_in_order_and_survives_a_bad_one() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (server, mut client) = start(config(tmp.path())).await;
    let mut bad = request(2);
    bad.state.truncate(3);
    let steps = vec![request(1), bad, request(3)];
    let mut responses = client
        .plan_stream(tokio_stream::iter(steps))
        .await
        .expect("stream")
        .into_inner();
    let mut got = Vec::new();
    while let Some(msg) = responses.message().await.expect("stream message") {
        got.push(msg);
    }
    assert_eq!(got.len(), 3);
    assert_eq!(
        got.iter()
            .map(|r| r.request_id.as_str())
            .collect::<Vec<_>>(),
        ["req-1", "req-2", "req-3"]
    );
    use pb::plan_stream_response::Outcome;
    assert!(matches!(&got[0].outcome, Some(Outcome::Plan(p)) if p.action.len() == ACT_DIM));
    match &got[1].outcome {
        Some(Outcome::Error(e)) => {
            assert_eq!(e.code, Code::InvalidArgument as i32);
            assert!(e.message.contains("state has 3 values"), "{}", e.message);
        }
        other => panic!("expected an error, got {other:?}"),
    }
    // Same seed on the stream and on Plan: same plan.
    let unary = client.plan(request(3)).await.expect("plan").into_inner();
    assert!(
        matches!(&got[2].outcome, Some(Outcome::Plan(p)) if p.planned_states == unary.planned_states)
    );
    server.shutdown().await.expect("clean shutdown");
}

#[tokio::test]
async fn bearer_token_is_required_except_for_health() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut cfg = config(tmp.path());
    cfg.auth_token = Some("s3cret".into());
    let (server, mut client) = start(cfg).await;

    let status = client.plan(request(1)).await.expect_err("no token");
    assert_eq!(status.code(), Code::Unauthenticated);
    assert!(status.message().contains("missing"), "{}", status.message());

    let with = |token: &str| {
        let mut r = tonic::Request::new(request(1));
        r.metadata_mut().insert(
            "authorization",
            format!("Bearer {token}").parse().expect("ascii"),
        );
        r
    };
    let status = client.plan(with("wrong")).await.expect_err("wrong token");
    assert_eq!(status.code(), Code::Unauthenticated);
    client.plan(with("s3cret")).await.expect("right token");

    let mut health = HealthClient::new(channel(server.grpc_addr()).await);
    let resp = health
        .check(HealthCheckRequest {
            service: String::new(),
        })
        .await
        .expect("health needs no token")
        .into_inner();
    assert_eq!(resp.status(), ServingStatus::Serving);
    server.shutdown().await.expect("clean shutdown");
}

#[tokio::test]
async fn reflection_lists_the_services() {
    use tonic_reflection::pb::v1::{
        ServerReflectionRequest, server_reflection_client::ServerReflectionClient,
        server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let (server, _client) = start(config(tmp.path())).await;
    let mut reflection = ServerReflectionClient::new(channel(server.grpc_addr()).await);
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut stream = reflection
        .server_reflection_info(tokio_stream::iter([req]))
        .await
        .expect("reflection")
        .into_inner();
    let resp = stream
        .message()
        .await
        .expect("message")
        .expect("one response");
    let Some(MessageResponse::ListServicesResponse(list)) = resp.message_response else {
        panic!("unexpected reflection response {resp:?}");
    };
    let names: Vec<_> = list.service.into_iter().map(|s| s.name).collect();
    for want in ["offdyn.planner.v1.Planner", "grpc.health.v1.Health"] {
        assert!(names.iter().any(|n| n == want), "{want} not in {names:?}");
    }
    server.shutdown().await.expect("clean shutdown");
}

#[tokio::test]
async fn start_refuses_missing_corrupt_and_mis_shaped_bundles() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let source = |name: &str, dir: std::path::PathBuf| offdyn_server::ModelSource {
        name: name.into(),
        dir,
    };

    let missing = tmp.path().join("does-not-exist");
    let err = offdyn_server::RunningServer::start(offdyn_server::ServerConfig::new(vec![source(
        "m",
        missing.clone(),
    )]))
    .await
    .err()
    .expect("missing bundle refused")
    .to_string();
    assert!(
        err.contains("does-not-exist") && err.contains("`m`"),
        "{err}"
    );

    let corrupt = write_bundle(tmp.path(), "corrupt");
    std::fs::write(corrupt.join("manifest.json"), "{ not json").expect("write");
    let err = offdyn_server::RunningServer::start(offdyn_server::ServerConfig::new(vec![source(
        "c", corrupt,
    )]))
    .await
    .err()
    .expect("corrupt bundle refused")
    .to_string();
    assert!(err.contains("manifest.json"), "{err}");

    // A manifest that disagrees with its weights (obs_dim edited).
    let shaped = write_bundle(tmp.path(), "shaped");
    let path = shaped.join("manifest.json");
    let mut manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("json");
    manifest["obs_dim"] = serde_json::json!(17);
    std::fs::write(&path, manifest.to_string()).expect("write");
    let err = offdyn_server::RunningServer::start(offdyn_server::ServerConfig::new(vec![source(
        "s", shaped,
    )]))
    .await
    .err()
    .expect("mis-shaped bundle refused");
    match &err {
        offdyn_server::ServerError::Model { name, message, .. } => {
            assert_eq!(name, "s");
            assert!(message.contains("17") || message.contains("shape"), "{err}");
        }
        other => panic!("expected a model error, got {other:?}"),
    }
}

/// The message-size limit is the server's `max_message_bytes`: a request larger than it is
/// OUT_OF_RANGE (before it is decoded, so before validation), one below it is validated as
/// usual, and the server goes on serving.
#[tokio::test]
async fn a_request_over_the_message_limit_is_out_of_range() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut cfg = config(tmp.path());
    cfg.limits.max_message_bytes = 64 * 1024;
    let (server, client) = start(cfg).await;
    let mut client = client.max_encoding_message_size(64 << 20);

    let mut big = request(1);
    big.state = vec![0.5; 32 * 1024]; // 128 KiB of floats
    let e = client.plan(big).await.expect_err("too large");
    assert_eq!(e.code(), Code::OutOfRange, "{e:?}");
    assert!(e.message().contains("limit"), "{}", e.message());

    let mut under = request(1);
    under.state = vec![0.5; 8 * 1024]; // 32 KiB: decoded, then refused for its length
    let e = client.plan(under).await.expect_err("wrong length");
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");

    client.plan(request(2)).await.expect("still serving");
    server.shutdown().await.expect("clean shutdown");
}

fn with_overrides(seed: u64, edit: impl FnOnce(&mut pb::Overrides)) -> pb::PlanRequest {
    let mut r = request(seed);
    let mut o = r.overrides.take().unwrap_or_default();
    edit(&mut o);
    r.overrides = Some(o);
    r
}

/// Plans `req` twice and checks that both answers plan the same states (a request with a
/// seed is reproducible whatever its sampler options); returns the first.
async fn plan_twice(
    client: &mut pb::planner_client::PlannerClient<tonic::transport::Channel>,
    req: pb::PlanRequest,
    what: &str,
) -> pb::PlanResponse {
    let a = client.plan(req.clone()).await.expect(what).into_inner();
    let b = client.plan(req).await.expect(what).into_inner();
    assert_eq!(
        a.planned_states, b.planned_states,
        "{what} with a seed is reproducible"
    );
    a
}

#[tokio::test]
async fn the_sampler_is_chosen_per_request_and_bad_choices_are_invalid_argument() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (server, mut client) = start(config(tmp.path())).await;
    let ddim = |seed| {
        with_overrides(seed, |o| {
            o.sampler = Some(pb::Sampler::Ddim as i32);
            o.ddim_eta = Some(0.0);
        })
    };
    let cold = client.plan(request(5)).await.expect("plan").into_inner();
    let ddpm = client
        .plan(with_overrides(5, |o| {
            o.sampler = Some(pb::Sampler::Ddpm as i32)
        }))
        .await
        .expect("ddpm")
        .into_inner();
    assert_eq!(
        cold.planned_states, ddpm.planned_states,
        "the bundle's default is DDPM"
    );
    let a = plan_twice(&mut client, ddim(5), "DDIM eta 0").await;
    assert_ne!(
        a.planned_states, ddpm.planned_states,
        "DDIM is another sampler"
    );

    // The noise scale: the model's default is in GetModel (a tiny bundle plans the DDPM
    // process, 1); asking for 1 changes nothing, asking for 0 (every reverse step on its
    // posterior mean) is another plan from the same seed.
    let info = client
        .get_model(pb::GetModelRequest { name: MODEL.into() })
        .await
        .expect("get model")
        .into_inner();
    assert_eq!(info.default_noise_scale, 1.0, "{info:?}");
    let scaled = |n: f32| with_overrides(5, move |o| o.noise_scale = Some(n));
    let one = client
        .plan(scaled(1.0))
        .await
        .expect("scale 1")
        .into_inner();
    assert_eq!(one.planned_states, cold.planned_states, "1 is the default");
    let zero = plan_twice(&mut client, scaled(0.0), "noise scale 0").await;
    assert_ne!(
        zero.planned_states, cold.planned_states,
        "no noise after the initial draw is another plan"
    );

    // The candidate rule: the model's default is in GetModel; the best of 4 by Eq. 4 and the
    // mean of the same 4 are two plans, each reproducible from its seed.
    assert_eq!(
        info.default_candidate_rule,
        pb::CandidateRule::BestDynamicsScore as i32,
        "{info:?}"
    );
    let ruled = |rule: pb::CandidateRule| {
        with_overrides(5, move |o| {
            o.candidates = Some(4);
            o.candidate_rule = Some(rule as i32);
        })
    };
    let best = client
        .plan(ruled(pb::CandidateRule::BestDynamicsScore))
        .await
        .expect("best of 4")
        .into_inner();
    let mean = plan_twice(&mut client, ruled(pb::CandidateRule::Mean), "mean of 4").await;
    assert_ne!(
        mean.planned_states, best.planned_states,
        "the mean of the candidates is not the best of them"
    );

    type Edit = fn(&mut pb::Overrides);
    let cases: &[(Edit, &str)] = &[
        (
            |o| o.candidate_rule = Some(9),
            "overrides.candidate_rule is 9",
        ),
        (
            |o| {
                o.sampler = Some(pb::Sampler::Ddim as i32);
                o.ddim_eta = Some(1.5);
            },
            "ddim_eta is 1.5",
        ),
        (
            |o| {
                o.sampler = Some(pb::Sampler::Ddim as i32);
                o.ddim_eta = Some(f32::NAN);
            },
            "ddim_eta is NaN",
        ),
        (|o| o.sampler = Some(7), "overrides.sampler is 7"),
        (|o| o.noise_scale = Some(-0.5), "noise_scale is -0.5"),
        (
            |o| o.noise_scale = Some(f32::INFINITY),
            "noise_scale is inf",
        ),
        (|o| o.noise_scale = Some(11.0), "within [0, 10]"),
        (|o| o.ddim_eta = Some(0.5), "not SAMPLER_DDIM"),
        (|o| o.warm_start_steps = Some(2), "needs PlanStream"),
        (
            |o| o.warm_start_shift = Some(1),
            "warm_start_steps is unset",
        ),
    ];
    for (edit, want) in cases {
        let status = client
            .plan(with_overrides(5, edit))
            .await
            .expect_err("refused");
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert!(
            status.message().contains(want),
            "`{}` lacks `{want}`",
            status.message()
        );
        // Still serving, and still the same seeded plan.
        let again = client
            .plan(ddim(5))
            .await
            .expect("still serving")
            .into_inner();
        assert_eq!(again.planned_states, a.planned_states);
    }
    server.shutdown().await.expect("clean shutdown");
}

#[tokio::test]
async fn plan_stream_warm_starts_from_its_previous_plan() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (server, mut client) = start(config(tmp.path())).await;
    let warm = |seed, steps, shift: Option<u32>| {
        with_overrides(seed, |o| {
            o.warm_start_steps = Some(steps);
            o.warm_start_shift = shift;
        })
    };
    // Cold first plan (nothing to warm-start from yet), then a zero-noise warm start (the
    // previous plan shifted one row), a bad shift (the stream goes on), and a re-noised one.
    let steps = vec![
        warm(1, 0, None),
        warm(2, 0, Some(1)),
        warm(3, 2, Some(64)),
        warm(4, 3, Some(2)),
    ];
    let mut responses = client
        .plan_stream(tokio_stream::iter(steps))
        .await
        .expect("stream")
        .into_inner();
    use pb::plan_stream_response::Outcome;
    let mut plans = Vec::new();
    let mut errors = Vec::new();
    while let Some(msg) = responses.message().await.expect("stream message") {
        match msg.outcome {
            Some(Outcome::Plan(p)) => plans.push(p),
            Some(Outcome::Error(e)) => errors.push(e),
            None => panic!("empty outcome"),
        }
    }
    assert_eq!((plans.len(), errors.len()), (3, 1));
    assert_eq!(errors[0].code, Code::InvalidArgument as i32);
    assert!(
        errors[0].message.contains("warm_start_shift is 64"),
        "{}",
        errors[0].message
    );

    // The first plan of a stream is cold: the same as a unary plan with its seed.
    let unary = client.plan(request(1)).await.expect("plan").into_inner();
    assert_eq!(plans[0].planned_states, unary.planned_states);
    // Zero noise steps: rows 1.. are the previous plan's rows 2.. (the last row repeated).
    let h = plans[0].horizon as usize;
    let (prev, got) = (&plans[0], &plans[1]);
    for t in 1..h {
        let src = (t + 1).min(h - 1);
        for j in 0..OBS_DIM {
            let (x, y) = (
                got.planned_states[t * OBS_DIM + j],
                prev.planned_states[src * OBS_DIM + j],
            );
            assert!((x - y).abs() < 1e-4, "row {t} col {j}: {x} vs {y}");
        }
    }
    // Re-noised and denoised: a new plan, unlike the cold plan of the same seed.
    let cold4 = client.plan(request(4)).await.expect("plan").into_inner();
    assert_ne!(plans[2].planned_states, cold4.planned_states);
    assert_ne!(plans[2].planned_states, plans[1].planned_states);
    server.shutdown().await.expect("clean shutdown");
}
