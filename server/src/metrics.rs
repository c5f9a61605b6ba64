//! Prometheus metrics of the service, in one registry served at `/metrics`.
//!
//! Labels never carry client-chosen strings: a request for an unknown model counts under
//! `model="<unknown>"`.

use prometheus::{
    Encoder, HistogramOpts, HistogramVec, IntCounterVec, IntGaugeVec, Opts, Registry, TextEncoder,
};

/// Label used for requests naming a model that is not loaded.
pub const UNKNOWN_MODEL: &str = "<unknown>";

/// All metrics of one server.
#[derive(Clone)]
pub struct Metrics {
    registry: Registry,
    /// `offdyn_requests_total{model, method, code}`.
    pub requests: IntCounterVec,
    /// `offdyn_request_duration_seconds{model}`: arrival to response, successful plans.
    pub latency: HistogramVec,
    /// `offdyn_queue_seconds{model}`: time waiting before the batch started.
    pub queue_time: HistogramVec,
    /// `offdyn_inference_seconds{model}`: one `Planner::plan` call.
    pub inference_time: HistogramVec,
    /// `offdyn_batch_size{model}`: requests per `Planner::plan` call.
    pub batch_size: HistogramVec,
    /// `offdyn_queue_depth{model}`: requests queued and not yet taken by the model thread.
    pub queue_depth: IntGaugeVec,
    /// `offdyn_dropped_requests_total{model, reason}`: entries dropped before inference
    /// (`caller_gone`, `deadline`).
    pub dropped: IntCounterVec,
    /// `offdyn_batch_failures_total{model, cause}`: `Planner::plan` errors and panics (`error`,
    /// `panic`); the batch is retried one request at a time.
    pub batch_failures: IntCounterVec,
}

fn latency_buckets() -> Vec<f64> {
    prometheus::exponential_buckets(50e-6, 2.0, 18).unwrap_or_else(|_| vec![0.001, 0.01, 0.1, 1.0])
}

impl Metrics {
    /// Create and register every metric.
    pub fn new() -> Result<Self, prometheus::Error> {
        let registry = Registry::new();
        let requests = IntCounterVec::new(
            Opts::new(
                "offdyn_requests_total",
                "Plan requests by model, method and gRPC code.",
            ),
            &["model", "method", "code"],
        )?;
        let hist = |name: &str, help: &str, buckets: Vec<f64>| {
            HistogramVec::new(HistogramOpts::new(name, help).buckets(buckets), &["model"])
        };
        let latency = hist(
            "offdyn_request_duration_seconds",
            "Arrival to response of successful plans.",
            latency_buckets(),
        )?;
        let queue_time = hist(
            "offdyn_queue_seconds",
            "Time a request waited before its batch started.",
            latency_buckets(),
        )?;
        let inference_time = hist(
            "offdyn_inference_seconds",
            "Duration of one plan call.",
            latency_buckets(),
        )?;
        let batch_size = hist(
            "offdyn_batch_size",
            "Requests per plan call.",
            vec![1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0],
        )?;
        let queue_depth = IntGaugeVec::new(
            Opts::new(
                "offdyn_queue_depth",
                "Requests queued, not yet taken by the model thread.",
            ),
            &["model"],
        )?;
        let dropped = IntCounterVec::new(
            Opts::new(
                "offdyn_dropped_requests_total",
                "Queued requests dropped before inference (caller gone or deadline passed).",
            ),
            &["model", "reason"],
        )?;
        let batch_failures = IntCounterVec::new(
            Opts::new(
                "offdyn_batch_failures_total",
                "plan calls that failed or panicked (then retried one by one).",
            ),
            &["model", "cause"],
        )?;
        registry.register(Box::new(requests.clone()))?;
        registry.register(Box::new(latency.clone()))?;
        registry.register(Box::new(queue_time.clone()))?;
        registry.register(Box::new(inference_time.clone()))?;
        registry.register(Box::new(batch_size.clone()))?;
        registry.register(Box::new(queue_depth.clone()))?;
        registry.register(Box::new(dropped.clone()))?;
        registry.register(Box::new(batch_failures.clone()))?;
        Ok(Self {
            registry,
            requests,
            latency,
            queue_time,
            inference_time,
            batch_size,
            queue_depth,
            dropped,
            batch_failures,
        })
    }

    /// The Prometheus text exposition of every metric.
    pub fn render(&self) -> String {
        let mut buf = Vec::new();
        if let Err(e) = TextEncoder::new().encode(&self.registry.gather(), &mut buf) {
            tracing::warn!(error = %e, "encoding metrics failed");
        }
        String::from_utf8_lossy(&buf).into_owned()
    }
}
