//! The gRPC layer: the `offdyn.planner.v1.Planner` service, prost <-> domain conversion,
//! error -> status mapping and the bearer-token interceptor. prost types live only here.

use std::collections::BTreeMap;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Instant;

use offdyn_planner::{
    CandidateRule, ModelInfo, Plan, PlanOptions, PlanRequest, PlannerKind, Sampler, SamplerKind,
    TARGET_CONTEXT, WarmStart,
};
use offdyn_proto::code_name;
use offdyn_proto::planner::v1 as pb;
use tokio_stream::{Stream, StreamExt, wrappers::ReceiverStream};
use tonic::{Code, Request, Response, Status, Streaming};
use tracing::Instrument;

use crate::config::Limits;
use crate::error::PlanError;
use crate::metrics::{Metrics, UNKNOWN_MODEL};
use crate::queue::{ModelQueue, Planned};
use crate::validate::{WarmAsk, validate, validate_sampling};

/// The loaded models by name.
pub type Models = Arc<BTreeMap<String, Arc<ModelQueue>>>;

/// The last plan answered on one PlanStream: what a warm-started request of the same stream
/// starts from.
#[derive(Debug, Clone, Default)]
struct PrevPlan {
    model: String,
    states: Vec<f32>,
    actions: Vec<f32>,
}

/// Implementation of `offdyn.planner.v1.Planner`.
#[derive(Clone)]
pub struct PlannerService {
    models: Models,
    limits: Limits,
    metrics: Metrics,
}

impl PlannerService {
    /// A service over `models`.
    pub fn new(models: Models, limits: Limits, metrics: Metrics) -> Self {
        Self {
            models,
            limits,
            metrics,
        }
    }

    /// Validate, queue and await one plan; records metrics and the request's span. `stream`
    /// is the PlanStream's previous plan (`None` on unary calls, where warm starts are
    /// refused); a successful plan replaces it.
    async fn plan_one(
        &self,
        method: &'static str,
        msg: pb::PlanRequest,
        stream: Option<&mut Option<PrevPlan>>,
    ) -> Result<pb::PlanResponse, Status> {
        let arrived = Instant::now();
        let span = tracing::info_span!(
            "plan",
            method,
            model = %msg.model,
            request_id = %msg.request_id,
            queue_us = tracing::field::Empty,
            batch_size = tracing::field::Empty,
            inference_us = tracing::field::Empty,
            total_us = tracing::field::Empty,
            code = tracing::field::Empty,
        );
        let label = if self.models.contains_key(&msg.model) {
            msg.model.clone()
        } else {
            UNKNOWN_MODEL.to_string()
        };
        let result = self
            .plan_inner(msg, arrived, stream)
            .instrument(span.clone())
            .await;
        let code = match &result {
            Ok(_) => Code::Ok,
            Err(s) => s.code(),
        };
        span.record("code", format!("{code:?}"));
        self.metrics
            .requests
            .with_label_values(&[label.as_str(), method, code_name(code)])
            .inc();
        if let Ok(resp) = &result {
            let t = resp.timings.unwrap_or_default();
            span.record("queue_us", t.queue_us);
            span.record("inference_us", t.inference_us);
            span.record("total_us", t.total_us);
            span.record("batch_size", resp.batch_size);
            self.metrics
                .latency
                .with_label_values(&[&label])
                .observe(arrived.elapsed().as_secs_f64());
            span.in_scope(|| tracing::debug!("planned"));
        } else if let Err(s) = &result {
            span.in_scope(|| tracing::info!(message = %s.message(), "plan refused"));
        }
        result
    }

    async fn plan_inner(
        &self,
        msg: pb::PlanRequest,
        arrived: Instant,
        stream: Option<&mut Option<PrevPlan>>,
    ) -> Result<pb::PlanResponse, Status> {
        let queue = self.models.get(&msg.model).ok_or_else(|| {
            to_status(PlanError::UnknownModel(format!(
                "no model named `{}` is loaded; loaded: {}",
                msg.model,
                self.models.keys().cloned().collect::<Vec<_>>().join(", ")
            )))
        })?;
        let request_id = msg.request_id.clone();
        let model = msg.model.clone();
        let (request, options, ask) = to_domain(msg)?;
        validate(&request, queue.info(), &self.limits).map_err(to_status)?;
        validate_sampling(&options, ask.as_ref(), queue.info()).map_err(to_status)?;
        let warm = match (ask, &stream) {
            (None, _) => None,
            (Some(_), None) => {
                return Err(Status::invalid_argument(
                    "overrides.warm_start_steps needs PlanStream: the server keeps the previous \
                     plan per stream, and a unary Plan call has none",
                ));
            }
            // The stream's first plan for this model is cold.
            (Some(a), Some(prev)) => {
                prev.as_ref()
                    .filter(|p| p.model == model)
                    .map(|p| WarmStart {
                        states: p.states.clone(),
                        actions: p.actions.clone(),
                        shift: a.shift,
                        noise_steps: a.noise_steps,
                    })
            }
        };
        let deadline = Some(arrived + self.limits.request_timeout);
        let rx = queue
            .submit_with(request, options, warm, deadline)
            .map_err(to_status)?;
        let planned = queue.reply(rx).await.map_err(to_status)?;
        self.metrics
            .queue_time
            .with_label_values(&[&queue.info().name])
            .observe(planned.queue_time.as_secs_f64());
        let response = to_response(planned, queue.info(), request_id, arrived);
        if let Some(prev) = stream {
            *prev = Some(PrevPlan {
                model,
                states: response.planned_states.clone(),
                actions: response.planned_actions.clone(),
            });
        }
        Ok(response)
    }
}

type PlanStreamOut = Pin<Box<dyn Stream<Item = Result<pb::PlanStreamResponse, Status>> + Send>>;

#[tonic::async_trait]
impl pb::planner_server::Planner for PlannerService {
    async fn plan(
        &self,
        request: Request<pb::PlanRequest>,
    ) -> Result<Response<pb::PlanResponse>, Status> {
        self.plan_one("Plan", request.into_inner(), None)
            .await
            .map(Response::new)
    }

    type PlanStreamStream = PlanStreamOut;

    async fn plan_stream(
        &self,
        request: Request<Streaming<pb::PlanRequest>>,
    ) -> Result<Response<Self::PlanStreamStream>, Status> {
        let mut inbound = request.into_inner();
        // One step at a time, in order: a controller waits for its action before stepping.
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let service = self.clone();
        tokio::spawn(async move {
            let mut prev: Option<PrevPlan> = None;
            loop {
                let msg = match inbound.next().await {
                    None => break,
                    Some(Ok(msg)) => msg,
                    Some(Err(status)) => {
                        let _ = tx.send(Err(status)).await;
                        break;
                    }
                };
                let request_id = msg.request_id.clone();
                let outcome = match service.plan_one("PlanStream", msg, Some(&mut prev)).await {
                    Ok(plan) => pb::plan_stream_response::Outcome::Plan(plan),
                    Err(status) => pb::plan_stream_response::Outcome::Error(pb::PlanError {
                        code: status.code() as i32,
                        message: status.message().to_string(),
                    }),
                };
                let out = pb::PlanStreamResponse {
                    outcome: Some(outcome),
                    request_id,
                };
                if tx.send(Ok(out)).await.is_err() {
                    break; // client went away
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn list_models(
        &self,
        _request: Request<pb::ListModelsRequest>,
    ) -> Result<Response<pb::ListModelsResponse>, Status> {
        let models = self
            .models
            .values()
            .map(|q| to_model_info(q.info(), &self.limits, q.max_batch()))
            .collect();
        Ok(Response::new(pb::ListModelsResponse { models }))
    }

    async fn get_model(
        &self,
        request: Request<pb::GetModelRequest>,
    ) -> Result<Response<pb::ModelInfo>, Status> {
        let name = request.into_inner().name;
        let queue = self.models.get(&name).ok_or_else(|| {
            Status::not_found(format!(
                "no model named `{name}` is loaded; loaded: {}",
                self.models.keys().cloned().collect::<Vec<_>>().join(", ")
            ))
        })?;
        Ok(Response::new(to_model_info(
            queue.info(),
            &self.limits,
            queue.max_batch(),
        )))
    }
}

/// Map a domain error to its gRPC status.
pub fn to_status(e: PlanError) -> Status {
    match e {
        PlanError::Invalid(m) => Status::invalid_argument(m),
        PlanError::UnknownModel(m) => Status::not_found(m),
        PlanError::Overloaded(m) => Status::resource_exhausted(m),
        PlanError::DeadlineExceeded(m) => Status::deadline_exceeded(m),
        PlanError::Unavailable(m) => Status::unavailable(m),
        PlanError::Internal(m) => Status::internal(m),
    }
}

/// prost request -> domain request, sampler options and warm start (defaults filled in;
/// ranges checked later by `validate` and `validate_sampling`). An unknown sampler value, or
/// a field given without the one it qualifies, is INVALID_ARGUMENT here.
fn to_domain(msg: pb::PlanRequest) -> Result<(PlanRequest, PlanOptions, Option<WarmAsk>), Status> {
    let context = msg
        .context
        .map(|c| [c.r#return, c.dynamics_score, c.inverse_context])
        .unwrap_or(TARGET_CONTEXT);
    let o = msg.overrides.unwrap_or_default();
    let sampler = match o.sampler.map(pb::Sampler::try_from) {
        None | Some(Ok(pb::Sampler::Unspecified)) => None,
        Some(Ok(pb::Sampler::Ddpm)) => Some(Sampler::ddpm()),
        Some(Ok(pb::Sampler::Ddim)) => Some(Sampler::ddim(o.ddim_eta.unwrap_or(0.0))),
        Some(Err(_)) => {
            return Err(Status::invalid_argument(format!(
                "overrides.sampler is {}; known values are 0 (SAMPLER_UNSPECIFIED: the model's \
                 default), 1 (SAMPLER_DDPM) and 2 (SAMPLER_DDIM)",
                o.sampler.unwrap_or_default()
            )));
        }
    };
    let candidate_rule = match o.candidate_rule.map(pb::CandidateRule::try_from) {
        None | Some(Ok(pb::CandidateRule::Unspecified)) => None,
        Some(Ok(pb::CandidateRule::BestDynamicsScore)) => Some(CandidateRule::BestDynamicsScore),
        Some(Ok(pb::CandidateRule::Mean)) => Some(CandidateRule::Mean),
        Some(Err(_)) => {
            return Err(Status::invalid_argument(format!(
                "overrides.candidate_rule is {}; known values are 0 (CANDIDATE_RULE_UNSPECIFIED: \
                 the model's default), 1 (CANDIDATE_RULE_BEST_DYNAMICS_SCORE) and 2 \
                 (CANDIDATE_RULE_MEAN)",
                o.candidate_rule.unwrap_or_default()
            )));
        }
    };
    if let Some(eta) = o.ddim_eta
        && !sampler.is_some_and(|s| s.kind == SamplerKind::Ddim)
    {
        return Err(Status::invalid_argument(format!(
            "overrides.ddim_eta is {eta} but overrides.sampler is not SAMPLER_DDIM; eta only \
             applies to DDIM"
        )));
    }
    let warm = match (o.warm_start_steps, o.warm_start_shift) {
        (None, None) => None,
        (None, Some(shift)) => {
            return Err(Status::invalid_argument(format!(
                "overrides.warm_start_shift is {shift} but overrides.warm_start_steps is unset; \
                 the shift only applies to a warm start"
            )));
        }
        (Some(n), shift) => Some(WarmAsk {
            noise_steps: n as usize,
            shift: shift.unwrap_or(1) as usize,
        }),
    };
    let request = PlanRequest {
        state: msg.state,
        context,
        guidance: o.guidance_weight,
        steps: o.denoising_steps.map(|s| s as usize),
        seed: o.seed,
        candidates: o.candidates.map(|c| c as usize),
    };
    let options = PlanOptions {
        sampler,
        noise_scale: o.noise_scale,
        candidate_rule,
    };
    Ok((request, options, warm))
}

fn to_kind(kind: PlannerKind) -> pb::ModelKind {
    match kind {
        PlannerKind::ConditionalDiffusion => pb::ModelKind::DiffusionPlanner,
        PlannerKind::ValueGuidedDiffuser => pb::ModelKind::ValueGuidedDiffuser,
        PlannerKind::Policy => pb::ModelKind::Policy,
    }
}

fn micros(d: std::time::Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}

fn to_response(
    planned: Planned,
    info: &ModelInfo,
    request_id: String,
    arrived: Instant,
) -> pb::PlanResponse {
    let Planned {
        plan:
            Plan {
                action,
                states,
                actions,
                kind,
            },
        batch_size,
        queue_time,
        inference_time,
    } = planned;
    pb::PlanResponse {
        action,
        planned_states: states,
        planned_actions: actions,
        horizon: info.horizon as u32,
        obs_dim: info.obs_dim as u32,
        act_dim: info.act_dim as u32,
        kind: to_kind(kind) as i32,
        model: info.name.clone(),
        timings: Some(pb::Timings {
            queue_us: micros(queue_time),
            inference_us: micros(inference_time),
            total_us: micros(arrived.elapsed()),
        }),
        batch_size: batch_size as u32,
        request_id,
    }
}

fn to_model_info(info: &ModelInfo, limits: &Limits, max_batch: usize) -> pb::ModelInfo {
    pb::ModelInfo {
        name: info.name.clone(),
        kind: to_kind(info.kind) as i32,
        env: info.env.clone(),
        obs_dim: info.obs_dim as u32,
        act_dim: info.act_dim as u32,
        horizon: info.horizon as u32,
        default_steps: info.default_steps as u32,
        max_steps: info.max_steps as u32,
        default_guidance: info.default_guidance,
        default_noise_scale: info.default_noise_scale,
        default_candidate_rule: match info.default_candidate_rule {
            None => pb::CandidateRule::Unspecified,
            Some(CandidateRule::BestDynamicsScore) => pb::CandidateRule::BestDynamicsScore,
            Some(CandidateRule::Mean) => pb::CandidateRule::Mean,
        } as i32,
        preset: info.preset.clone(),
        context_set: info.context_set.clone(),
        provenance_json: info.provenance.to_string(),
        max_candidates: limits.max_candidates as u32,
        max_batch: max_batch as u32,
        state_low: info
            .state_bounds
            .as_ref()
            .map_or_else(Vec::new, |b| b.low.clone()),
        state_high: info
            .state_bounds
            .as_ref()
            .map_or_else(Vec::new, |b| b.high.clone()),
    }
}

/// Checks `authorization: Bearer <token>` when a token is configured; passes everything
/// otherwise. Applied to every service except health.
#[derive(Clone)]
pub struct BearerAuth {
    expected: Option<Arc<str>>,
}

impl BearerAuth {
    /// An interceptor requiring `token`, or none when `None`.
    pub fn new(token: Option<&str>) -> Self {
        Self {
            expected: token.map(|t| Arc::from(format!("Bearer {t}"))),
        }
    }
}

impl tonic::service::Interceptor for BearerAuth {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        let Some(expected) = &self.expected else {
            return Ok(request);
        };
        match request
            .metadata()
            .get("authorization")
            .map(|v| v.as_bytes())
        {
            None => Err(Status::unauthenticated(
                "missing `authorization: Bearer <token>` metadata",
            )),
            Some(got) if constant_time_eq(got, expected.as_bytes()) => Ok(request),
            Some(_) => Err(Status::unauthenticated("bearer token is not valid")),
        }
    }
}

/// Compare without an early exit on the first differing byte.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}
