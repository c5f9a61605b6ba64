//! Start-up and shutdown: load and warm up every model, then listen; on shutdown set
//! NOT_SERVING, stop accepting, drain in-flight requests, stop the model threads.

use std::collections::BTreeMap;
use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use offdyn_proto::PLANNER_SERVICE_NAME;
use offdyn_proto::planner::v1::planner_server::PlannerServer;
use tokio::sync::{Notify, oneshot};
use tokio::task::JoinHandle;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::server::TcpIncoming;
use tonic_health::ServingStatus;

use crate::config::ServerConfig;
use crate::error::ServerError;
use crate::grpc::{BearerAuth, Models, PlannerService};
use crate::http::{AdminState, router};
use crate::metrics::Metrics;
use crate::queue::ModelQueue;

/// A server that is up: models loaded and warmed, gRPC (and admin HTTP) listening.
pub struct RunningServer {
    grpc_addr: SocketAddr,
    metrics_addr: Option<SocketAddr>,
    shutdown: Option<oneshot::Sender<()>>,
    task: JoinHandle<Result<(), ServerError>>,
}

impl RunningServer {
    /// Load every model of `config`, warm each up, bind the listeners and start serving.
    /// Fails (naming the model and bundle) if any model cannot be loaded or warmed up.
    pub async fn start(config: ServerConfig) -> Result<Self, ServerError> {
        config.validate()?;
        // TLS key material first: a bad certificate fails before any model is loaded.
        let mut builder = tonic::transport::Server::builder()
            .timeout(config.limits.request_timeout)
            .tcp_nodelay(true);
        // No `max_connection_age_grace`: in tonic 0.14 setting it replaces the graceful GOAWAY
        // at `age` by a hard close at `age + grace`. Without it, streams open at `age` finish
        // (bounded at shutdown by the drain grace period).
        if let Some(age) = config.max_connection_age {
            builder = builder.max_connection_age(age);
        }
        if let Some(tls) = &config.tls {
            builder = with_tls(builder, tls)?;
        }
        let metrics = Metrics::new().map_err(|e| ServerError::Config(format!("metrics: {e}")))?;

        // 1. Load and warm up every model on its own thread; nothing listens yet.
        let mut models = BTreeMap::new();
        for source in &config.models {
            let (source, backend, batch, cap, m) = (
                source.clone(),
                config.backend,
                config.batch,
                config.limits.max_concurrent,
                metrics.clone(),
            );
            let queue = tokio::task::spawn_blocking(move || {
                ModelQueue::start(&source.name, &source.dir, backend, batch, cap, m)
            })
            .await
            .map_err(|e| ServerError::Config(format!("model loader task failed: {e}")))??;
            let info = queue.info();
            tracing::info!(
                model = %info.name, env = %info.env, obs_dim = info.obs_dim, act_dim = info.act_dim,
                horizon = info.horizon, preset = %info.preset, backend = %config.backend,
                "model loaded and warmed up"
            );
            models.insert(info.name.clone(), Arc::new(queue));
        }
        let models: Models = Arc::new(models);

        // 2. Health: SERVING only now that every model has planned once.
        let (health, health_service) = tonic_health::server::health_reporter();
        health.set_service_status("", ServingStatus::Serving).await;
        health
            .set_service_status(PLANNER_SERVICE_NAME, ServingStatus::Serving)
            .await;
        let ready = Arc::new(AtomicBool::new(true));

        // 3. Reflection (v1 and v1alpha), over our API and health's.
        let reflection = || {
            tonic_reflection::server::Builder::configure()
                .register_encoded_file_descriptor_set(offdyn_proto::FILE_DESCRIPTOR_SET)
                .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        };
        let reflection_err =
            |e: tonic_reflection::server::Error| ServerError::Config(format!("reflection: {e}"));
        let reflection_v1 = reflection().build_v1().map_err(reflection_err)?;
        let reflection_v1alpha = reflection().build_v1alpha().map_err(reflection_err)?;

        let auth = BearerAuth::new(config.auth_token.as_deref());
        let max_msg = config.limits.max_message_bytes;
        let planner = PlannerServer::new(PlannerService::new(
            Arc::clone(&models),
            config.limits,
            metrics.clone(),
        ))
        .max_decoding_message_size(max_msg)
        .max_encoding_message_size(max_msg);

        // 4. Listen.
        let listener = tokio::net::TcpListener::bind(config.listen)
            .await
            .map_err(|source| ServerError::Bind {
                addr: config.listen,
                source,
            })?;
        let grpc_addr = listener.local_addr()?;
        let incoming = TcpIncoming::from(listener).with_nodelay(Some(true));

        let (admin_shutdown_tx, admin_shutdown_rx) = oneshot::channel::<()>();
        let metrics_addr = match config.metrics_listen {
            None => None,
            Some(addr) => {
                let l = tokio::net::TcpListener::bind(addr)
                    .await
                    .map_err(|source| ServerError::Bind { addr, source })?;
                let bound = l.local_addr()?;
                let app = router(AdminState {
                    metrics: metrics.clone(),
                    ready: Arc::clone(&ready),
                });
                tokio::spawn(async move {
                    let serve = axum::serve(l, app).with_graceful_shutdown(async move {
                        let _ = admin_shutdown_rx.await;
                    });
                    if let Err(e) = serve.await {
                        tracing::error!(error = %e, "admin server failed");
                    }
                });
                Some(bound)
            }
        };

        let (shutdown_tx, shutdown_rx) = oneshot::channel::<()>();
        let drain_started = Arc::new(Notify::new());
        let signal = {
            let (drain_started, ready, health) = (
                Arc::clone(&drain_started),
                Arc::clone(&ready),
                health.clone(),
            );
            async move {
                let _ = shutdown_rx.await;
                ready.store(false, Ordering::SeqCst);
                health
                    .set_service_status("", ServingStatus::NotServing)
                    .await;
                health
                    .set_service_status(PLANNER_SERVICE_NAME, ServingStatus::NotServing)
                    .await;
                tracing::info!("shutting down: NOT_SERVING, draining in-flight requests");
                drain_started.notify_one();
            }
        };
        let grace = config.shutdown_grace;
        let router = builder
            .add_service(health_service)
            .add_service(InterceptedService::new(reflection_v1, auth.clone()))
            .add_service(InterceptedService::new(reflection_v1alpha, auth.clone()))
            .add_service(InterceptedService::new(planner, auth));
        let task = tokio::spawn(async move {
            let serve = router.serve_with_incoming_shutdown(incoming, signal);
            tokio::pin!(serve);
            let result = tokio::select! {
                r = &mut serve => r.map_err(ServerError::from),
                _ = async { drain_started.notified().await; tokio::time::sleep(grace).await } => {
                    tracing::warn!(?grace, "drain grace period elapsed; closing remaining connections");
                    Ok(())
                }
            };
            // In-flight requests are answered; stop the model threads, then the admin server.
            for queue in models.values() {
                let q = Arc::clone(queue);
                if let Err(e) = tokio::task::spawn_blocking(move || q.close()).await {
                    tracing::error!(error = %e, "closing a model queue failed");
                }
            }
            let _ = admin_shutdown_tx.send(());
            tracing::info!("server stopped");
            result
        });
        tracing::info!(%grpc_addr, ?metrics_addr, "serving offdyn.planner.v1.Planner");
        Ok(Self {
            grpc_addr,
            metrics_addr,
            shutdown: Some(shutdown_tx),
            task,
        })
    }

    /// The bound gRPC address (the real port when the config asked for port 0).
    pub fn grpc_addr(&self) -> SocketAddr {
        self.grpc_addr
    }

    /// The bound admin HTTP address, if the admin server runs.
    pub fn metrics_addr(&self) -> Option<SocketAddr> {
        self.metrics_addr
    }

    /// Begin graceful shutdown without waiting for it (see [`RunningServer::wait`]).
    pub fn trigger_shutdown(&mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
    }

    /// Shut down gracefully and wait until every in-flight request has been answered.
    pub async fn shutdown(mut self) -> Result<(), ServerError> {
        self.trigger_shutdown();
        self.wait().await
    }

    /// Wait until the server has stopped.
    pub async fn wait(self) -> Result<(), ServerError> {
        match self.task.await {
            Ok(r) => r,
            Err(e) => Err(ServerError::Config(format!("server task failed: {e}"))),
        }
    }
}

/// Start the server from `config`, serve until `shutdown` resolves, then shut down gracefully.
pub async fn run(
    config: ServerConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<(), ServerError> {
    let mut server = RunningServer::start(config).await?;
    shutdown.await;
    server.trigger_shutdown();
    server.wait().await
}

#[cfg(feature = "tls")]
fn with_tls(
    builder: tonic::transport::Server,
    tls: &crate::config::TlsPaths,
) -> Result<tonic::transport::Server, ServerError> {
    use tonic::transport::{Identity, ServerTlsConfig};
    let read = |p: &std::path::Path| {
        std::fs::read(p).map_err(|e| ServerError::Tls(format!("{}: {e}", p.display())))
    };
    let identity = Identity::from_pem(read(&tls.cert)?, read(&tls.key)?);
    builder
        .tls_config(ServerTlsConfig::new().identity(identity))
        .map_err(|e| ServerError::Tls(e.to_string()))
}

#[cfg(not(feature = "tls"))]
fn with_tls(
    _builder: tonic::transport::Server,
    tls: &crate::config::TlsPaths,
) -> Result<tonic::transport::Server, ServerError> {
    Err(ServerError::Tls(format!(
        "--tls-cert {} given, but this binary was built without the `tls` feature \
         (cargo build -p offdyn-server --features tls)",
        tls.cert.display()
    )))
}
