//! Property tests (the reliability suite): arbitrary `Plan` requests and arbitrary bytes on the
//! wire, against one real server on a loopback port serving an untrained Tiny bundle.
//!
//! For every case: the server answers with a status or a well-formed plan (OK exactly when the
//! request is valid; INVALID_ARGUMENT or NOT_FOUND otherwise), nothing in the process panics
//! (a panic hook counts every panic, caught ones included), and a valid request sent at the same
//! moment, which shares a batch with the arbitrary one when both are valid, still gets the plan
//! its seed determines. Case counts are small so the suite stays fast.

mod common;

use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use common::*;
use offdyn_proto::planner::v1 as pb;
use offdyn_server::RunningServer;
use proptest::prelude::*;
use prost::Message;
use prost::bytes::{Buf, BufMut};
use tonic::Code;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::transport::Channel;

/// Seed of the valid request sent alongside every arbitrary one.
const REFERENCE_SEED: u64 = 7;

/// Panics anywhere in this test process since the fixture started.
static PANICS: AtomicUsize = AtomicUsize::new(0);

struct Fixture {
    runtime: tokio::runtime::Runtime,
    channel: Channel,
    /// The plan for `request(REFERENCE_SEED)`, asked alone before any case ran.
    reference: pb::PlanResponse,
    max_steps: u32,
    horizon: usize,
    /// The model's accepted state range (GetModel's state_low / state_high).
    state_bounds: (Vec<f32>, Vec<f32>),
    _server: RunningServer,
    _tmp: tempfile::TempDir,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            PANICS.fetch_add(1, Ordering::SeqCst);
            previous(info);
        }));
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .expect("runtime");
        let tmp = tempfile::tempdir().expect("tempdir");
        let mut cfg = config(tmp.path());
        // A short timer so the arbitrary and the reference request share a batch.
        cfg.batch.max_wait = Duration::from_millis(2);
        cfg.metrics_listen = None;
        let (server, channel, reference, info) = runtime.block_on(async {
            let server = RunningServer::start(cfg).await.expect("server starts");
            let channel = channel(server.grpc_addr()).await;
            let mut client = pb::planner_client::PlannerClient::new(channel.clone());
            let reference = client
                .plan(request(REFERENCE_SEED))
                .await
                .expect("reference plan")
                .into_inner();
            let info = client
                .get_model(pb::GetModelRequest { name: MODEL.into() })
                .await
                .expect("get model")
                .into_inner();
            (server, channel, reference, info)
        });
        Fixture {
            runtime,
            channel,
            reference,
            max_steps: info.max_steps,
            horizon: info.horizon as usize,
            state_bounds: (info.state_low.clone(), info.state_high.clone()),
            _server: server,
            _tmp: tmp,
        }
    })
}

/// Largest absolute difference between two plans' states.
fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// The reference request's answer must be OK and the plan its seed determines.
fn check_reference(f: &Fixture, got: Result<pb::PlanResponse, tonic::Status>) {
    let got = got.expect("the valid request next to an arbitrary one must succeed");
    assert_eq!(got.planned_states.len(), f.reference.planned_states.len());
    let diff = max_diff(&got.planned_states, &f.reference.planned_states);
    assert!(
        diff < 1e-3,
        "reference plan changed by {diff} (batch of {})",
        got.batch_size
    );
}

/// A plan of the right shapes for the test model, every value finite.
fn check_well_formed(f: &Fixture, p: &pb::PlanResponse) {
    for (field, v) in [
        ("action", &p.action),
        ("planned_states", &p.planned_states),
        ("planned_actions", &p.planned_actions),
    ] {
        assert!(
            v.iter().all(|x| x.is_finite()),
            "an OK plan has a non-finite {field}: {v:?}"
        );
    }
    assert_eq!(p.model, MODEL);
    assert_eq!(p.action.len(), ACT_DIM);
    assert_eq!(p.planned_states.len(), f.horizon * OBS_DIM);
    assert_eq!(p.planned_actions.len(), f.horizon * ACT_DIM);
    assert_eq!(
        (p.horizon as usize, p.obs_dim as usize, p.act_dim as usize),
        (f.horizon, OBS_DIM, ACT_DIM)
    );
    assert!(p.batch_size >= 1);
}

/// Whether the server must accept `r` (the rules of `offdyn_server::validate` and the model
/// lookup, restated independently).
fn is_valid(r: &pb::PlanRequest, max_steps: u32, bounds: &(Vec<f32>, Vec<f32>)) -> bool {
    let in_ctx = |v: f32| v.is_finite() && v.abs() <= 1.5;
    let ctx_ok = r.context.as_ref().is_none_or(|c| {
        in_ctx(c.r#return) && in_ctx(c.dynamics_score) && in_ctx(c.inverse_context)
    });
    let o = r.overrides.unwrap_or_default();
    r.model == MODEL
        && r.state.len() == OBS_DIM
        && r.state.iter().all(|v| v.is_finite())
        && r.state
            .iter()
            .zip(bounds.0.iter().zip(&bounds.1))
            .all(|(v, (lo, hi))| lo <= v && v <= hi)
        && ctx_ok
        && o.guidance_weight
            .is_none_or(|w| w.is_finite() && (0.0..=100.0).contains(&w))
        && o.denoising_steps
            .is_none_or(|s| (1..=max_steps).contains(&s))
        && o.candidates.is_none_or(|c| (1..=16).contains(&c))
        && o.sampler.is_none_or(|k| (0..=2).contains(&k))
        && o.ddim_eta
            .is_none_or(|e| o.sampler == Some(2) && e.is_finite() && (0.0..=1.0).contains(&e))
        && o.warm_start_steps.is_none()
        && o.warm_start_shift.is_none()
}

/// Any f32, NaN and the infinities included.
fn any_f32() -> impl Strategy<Value = f32> {
    prop::num::f32::ANY
}

/// Mostly plausible values, sometimes huge finite ones, sometimes anything.
fn value() -> impl Strategy<Value = f32> {
    prop_oneof![
        4 => -5.0f32..5.0,
        1 => prop_oneof![Just(1e38f32), Just(-3e38f32), Just(f32::MAX), 1e6f32..1e30],
        1 => any_f32(),
    ]
}

fn state() -> impl Strategy<Value = Vec<f32>> {
    prop_oneof![
        3 => prop::collection::vec(value(), OBS_DIM),
        1 => prop::collection::vec(value(), 0..2 * OBS_DIM),
    ]
}

fn context() -> impl Strategy<Value = Option<pb::Context>> {
    let v = || prop_oneof![3 => -1.5f32..1.5, 1 => any_f32()];
    prop::option::of((v(), v(), v()).prop_map(|(r, d, i)| pb::Context {
        r#return: r,
        dynamics_score: d,
        inverse_context: i,
    }))
}

fn overrides() -> impl Strategy<Value = Option<pb::Overrides>> {
    let guidance = prop::option::of(prop_oneof![3 => 0.0f32..5.0, 1 => any_f32()]);
    let steps = prop::option::of(prop_oneof![3 => 0u32..12, 1 => any::<u32>()]);
    let candidates = prop::option::of(prop_oneof![3 => 0u32..5, 1 => any::<u32>()]);
    // Sampler: mostly the known values (0 unspecified, 1 DDPM, 2 DDIM), sometimes any i32.
    let sampler = prop::option::of(prop_oneof![4 => 0i32..3, 1 => any::<i32>()]);
    let eta = prop::option::of(prop_oneof![3 => 0.0f32..1.0, 1 => any_f32()]);
    let noise = prop::option::of(prop_oneof![3 => 0.0f32..2.0, 1 => any_f32()]);
    // Candidate rule: mostly the known values (0 unspecified, 1 best, 2 mean), sometimes any.
    let rule = prop::option::of(prop_oneof![4 => 0i32..3, 1 => any::<i32>()]);
    // Warm starts need PlanStream: a unary Plan asking for one is refused.
    let warm = prop_oneof![
        6 => Just((None, None)),
        1 => (prop::option::of(0u32..12), prop::option::of(0u32..20)),
    ];
    prop::option::of(
        (
            guidance,
            steps,
            prop::option::of(any::<u64>()),
            candidates,
            sampler,
            eta,
            warm,
            noise,
            rule,
        )
            .prop_map(
                |(
                    guidance_weight,
                    denoising_steps,
                    seed,
                    candidates,
                    sampler,
                    ddim_eta,
                    warm,
                    noise_scale,
                    candidate_rule,
                )| pb::Overrides {
                    guidance_weight,
                    denoising_steps,
                    seed,
                    candidates,
                    sampler,
                    ddim_eta,
                    warm_start_steps: warm.0,
                    warm_start_shift: warm.1,
                    noise_scale,
                    candidate_rule,
                },
            ),
    )
}

fn plan_request() -> impl Strategy<Value = pb::PlanRequest> {
    let model = prop_oneof![4 => Just(MODEL.to_string()), 1 => "\\PC{0,12}"];
    (model, state(), context(), overrides(), "\\PC{0,16}").prop_map(
        |(model, state, context, overrides, request_id)| pb::PlanRequest {
            model,
            state,
            context,
            overrides,
            request_id,
        },
    )
}

/// Sends the given bytes as the message body and returns the body of the answer as it came.
#[derive(Clone, Copy)]
struct RawCodec;

struct RawEncoder;
struct RawDecoder;

impl Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawEncoder;
    type Decoder = RawDecoder;
    fn encoder(&mut self) -> RawEncoder {
        RawEncoder
    }
    fn decoder(&mut self) -> RawDecoder {
        RawDecoder
    }
}

impl Encoder for RawEncoder {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(&mut self, item: Vec<u8>, dst: &mut EncodeBuf<'_>) -> Result<(), tonic::Status> {
        dst.put_slice(&item);
        Ok(())
    }
}

impl Decoder for RawDecoder {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, tonic::Status> {
        let mut out = vec![0; src.remaining()];
        src.copy_to_slice(&mut out);
        Ok(Some(out))
    }
}

/// `Plan` with `body` as the (undecoded) request message.
async fn raw_plan(channel: Channel, body: Vec<u8>) -> Result<Vec<u8>, tonic::Status> {
    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready()
        .await
        .map_err(|e| tonic::Status::unavailable(e.to_string()))?;
    let path =
        tonic::codegen::http::uri::PathAndQuery::from_static("/offdyn.planner.v1.Planner/Plan");
    grpc.unary(tonic::Request::new(body), path, RawCodec)
        .await
        .map(tonic::Response::into_inner)
}

/// Arbitrary bytes, or a valid request's encoding with a few bytes flipped or cut.
fn wire_bytes() -> impl Strategy<Value = Vec<u8>> {
    let mangled = (
        plan_request(),
        prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..4),
        any::<prop::sample::Index>(),
    )
        .prop_map(|(r, flips, cut)| {
            let mut bytes = r.encode_to_vec();
            if !bytes.is_empty() {
                for (at, x) in flips {
                    let i = at.index(bytes.len());
                    bytes[i] ^= x;
                }
                bytes.truncate(cut.index(bytes.len() + 1));
            }
            bytes
        });
    prop_oneof![
        1 => prop::collection::vec(any::<u8>(), 0..256),
        2 => mangled,
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_requests_get_a_status_or_a_plan_and_never_disturb_others(r in plan_request()) {
        let f = fixture();
        let valid = is_valid(&r, f.max_steps, &f.state_bounds);
        let (got, reference) = f.runtime.block_on(async {
            let mut a = pb::planner_client::PlannerClient::new(f.channel.clone());
            let mut b = a.clone();
            tokio::join!(
                async move { a.plan(r).await.map(tonic::Response::into_inner) },
                async move { b.plan(request(REFERENCE_SEED)).await.map(tonic::Response::into_inner) },
            )
        });
        match &got {
            Ok(plan) => {
                prop_assert!(valid, "an invalid request was answered with a plan");
                check_well_formed(f, plan);
            }
            Err(s) => {
                prop_assert!(!valid, "a valid request was refused: {s:?}");
                prop_assert!(
                    matches!(s.code(), Code::InvalidArgument | Code::NotFound),
                    "unexpected status {s:?}"
                );
                prop_assert!(!s.message().is_empty(), "a refusal must say why");
            }
        }
        check_reference(f, reference);
        prop_assert_eq!(PANICS.load(Ordering::SeqCst), 0, "something panicked");
    }

    #[test]
    fn arbitrary_bytes_on_the_wire_get_a_status_or_a_plan(body in wire_bytes()) {
        let f = fixture();
        let decoded = pb::PlanRequest::decode(body.as_slice()).ok();
        let (got, reference) = f.runtime.block_on(async {
            let mut b = pb::planner_client::PlannerClient::new(f.channel.clone());
            tokio::join!(
                raw_plan(f.channel.clone(), body),
                async move { b.plan(request(REFERENCE_SEED)).await.map(tonic::Response::into_inner) },
            )
        });
        match (&decoded, &got) {
            // Bytes that are not a PlanRequest: tonic's decoder refuses them (INTERNAL with
            // prost's reason); they never reach our service.
            (None, Err(s)) => prop_assert!(
                s.code() == Code::Internal && s.message().contains("decode"),
                "undecodable body got {s:?}"
            ),
            (None, Ok(_)) => prop_assert!(false, "undecodable body answered with a plan"),
            (Some(r), Ok(bytes)) => {
                prop_assert!(is_valid(r, f.max_steps, &f.state_bounds), "invalid request answered with a plan");
                let plan = pb::PlanResponse::decode(bytes.as_slice());
                prop_assert!(plan.is_ok(), "reply is not a PlanResponse: {plan:?}");
                if let Ok(plan) = plan {
                    check_well_formed(f, &plan);
                }
            }
            (Some(r), Err(s)) => {
                prop_assert!(!is_valid(r, f.max_steps, &f.state_bounds), "valid request refused: {s:?}");
                prop_assert!(
                    matches!(s.code(), Code::InvalidArgument | Code::NotFound),
                    "unexpected status {s:?}"
                );
            }
        }
        check_reference(f, reference);
        prop_assert_eq!(PANICS.load(Ordering::SeqCst), 0, "something panicked");
    }
}
