//! The HTTP service (SPEC 8): REST under `/v1` for training sets and models, evaluation and
//! one-shot prediction, health, readiness, metrics and the OpenAPI contract.
//!
//! - [`registry`]: training sets and models in memory, backed by the models directory.
//! - [`fits`]: the bounded fit queue and worker threads (off the async runtime).
//! - [`session`]: one classified stream on a model (predict requests, streaming sessions).
//! - [`stream`]: WebSocket sessions: protocol, session loop, upgrade handler.
//! - [`routes`]: the route table and handlers, one file per resource.
//! - [`auth`]: optional bearer tokens.
//! - [`drain`]: unread request bodies are read before the answer goes out.
//! - [`problem`]: RFC 9457 error bodies.
//! - [`metrics`]: Prometheus counters.
//! - [`view`]: the browser page at `/view`.
//!
//! CPU-heavy request work (evaluation, prediction) runs on the blocking pool, at most
//! [`Config::compute_slots`] at a time; fits run on their own threads.

pub mod auth;
pub mod drain;
pub mod fits;
pub mod metrics;
pub mod problem;
pub mod registry;
pub mod routes;
pub mod view;

use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::Semaphore;

use crate::dataset::Limits;
use fits::FitPool;
use metrics::Metrics;
use registry::Registry;

/// Everything `handover serve` can be told. Each field is a flag and an environment variable
/// (see `handover serve --help`).
#[derive(Debug, Clone)]
pub struct Config {
    /// Address to listen on (`HANDOVER_ADDR`).
    pub addr: SocketAddr,
    /// The registry's directory (`HANDOVER_MODELS_DIR`).
    pub models_dir: PathBuf,
    /// Fits running at once (`HANDOVER_FIT_WORKERS`).
    pub fit_workers: usize,
    /// Fits waiting for a worker before new ones get 429 (`HANDOVER_FIT_QUEUE`).
    pub fit_queue: usize,
    /// Largest request body in bytes (`HANDOVER_MAX_BODY_BYTES`).
    pub max_body_bytes: usize,
    /// Longest a REST request may take (`HANDOVER_REQUEST_TIMEOUT_S`).
    pub request_timeout: Duration,
    /// Evaluations and predictions computed at once (`HANDOVER_COMPUTE_SLOTS`).
    pub compute_slots: usize,
    /// Origins allowed by CORS; empty: no CORS headers (`HANDOVER_CORS_ORIGINS`).
    pub cors_origins: Vec<String>,
    /// Streaming sessions and watchers open at once; more get 503 (`HANDOVER_MAX_SESSIONS`).
    pub max_sessions: usize,
    /// A session without a message for this long is closed (`HANDOVER_SESSION_IDLE_TIMEOUT_S`).
    pub session_idle_timeout: Duration,
    /// Samples between prediction refreshes of a session (`HANDOVER_PREDICTION_REFRESH_STEPS`).
    pub prediction_refresh_steps: usize,
    /// Samples or other messages per second one session may send, 0 for no limit
    /// (`HANDOVER_MAX_MESSAGES_PER_S`).
    pub max_messages_per_s: u32,
    /// Session rollouts computed at once over all sessions; refreshes beyond it are skipped
    /// until a slot frees (`HANDOVER_ROLLOUT_SLOTS`).
    pub rollout_slots: usize,
    /// Bearer tokens; empty: no authentication (`HANDOVER_API_TOKEN`, `HANDOVER_API_TOKEN_FILE`).
    pub api_tokens: Vec<String>,
    /// With tokens: require one for reads and streams too (`HANDOVER_AUTH_READS`).
    pub auth_reads: bool,
    /// Size limits of uploaded training sets.
    pub limits: Limits,
}

impl Config {
    pub const DEFAULT_ADDR: &str = "127.0.0.1:8080";
    pub const DEFAULT_MODELS_DIR: &str = "models";
    pub const DEFAULT_FIT_WORKERS: usize = 1;
    pub const DEFAULT_FIT_QUEUE: usize = 8;
    pub const DEFAULT_MAX_BODY_BYTES: usize = 64 * 1024 * 1024;
    pub const DEFAULT_REQUEST_TIMEOUT_S: f64 = 120.0;
    pub const DEFAULT_COMPUTE_SLOTS: usize = 2;
    pub const DEFAULT_MAX_SESSIONS: usize = 1024;
    pub const DEFAULT_SESSION_IDLE_TIMEOUT_S: f64 = 30.0;
    pub const DEFAULT_PREDICTION_REFRESH_STEPS: usize = 24;
    pub const DEFAULT_MAX_MESSAGES_PER_S: u32 = 1000;
    pub const DEFAULT_ROLLOUT_SLOTS: usize = 1;
}

impl Default for Config {
    fn default() -> Self {
        Self {
            addr: SocketAddr::from(([127, 0, 0, 1], 8080)),
            models_dir: PathBuf::from(Self::DEFAULT_MODELS_DIR),
            fit_workers: Self::DEFAULT_FIT_WORKERS,
            fit_queue: Self::DEFAULT_FIT_QUEUE,
            max_body_bytes: Self::DEFAULT_MAX_BODY_BYTES,
            request_timeout: Duration::from_secs_f64(Self::DEFAULT_REQUEST_TIMEOUT_S),
            compute_slots: Self::DEFAULT_COMPUTE_SLOTS,
            cors_origins: Vec::new(),
            max_sessions: Self::DEFAULT_MAX_SESSIONS,
            session_idle_timeout: Duration::from_secs_f64(Self::DEFAULT_SESSION_IDLE_TIMEOUT_S),
            prediction_refresh_steps: Self::DEFAULT_PREDICTION_REFRESH_STEPS,
            max_messages_per_s: Self::DEFAULT_MAX_MESSAGES_PER_S,
            rollout_slots: Self::DEFAULT_ROLLOUT_SLOTS,
            api_tokens: Vec::new(),
            auth_reads: false,
            limits: Limits::default(),
        }
    }
}

/// What every handler shares.
#[derive(Debug)]
pub struct AppState {
    pub config: Config,
    pub registry: Arc<Registry>,
    pub fits: FitPool,
    pub metrics: Arc<Metrics>,
    pub compute: Semaphore,
    /// Permits for streaming sessions.
    pub sessions: Arc<Semaphore>,
    /// Permits for session rollouts (`Config::rollout_slots`).
    pub rollouts: Arc<Semaphore>,
    pub auth: auth::Auth,
    /// Open streaming sessions, for `GET /v1/sessions` and watchers.
    pub live: Arc<crate::session::live::LiveSessions>,
    /// Turns true at shutdown; open sessions close with 1001.
    pub shutdown: tokio::sync::watch::Sender<bool>,
}

/// A server bound to its address, registry loaded, not yet serving.
#[derive(Debug)]
pub struct Server {
    state: Arc<AppState>,
    listener: TcpListener,
}

impl Server {
    /// Loads the registry and binds the address (port 0 picks a free port).
    pub async fn bind(config: Config) -> io::Result<Self> {
        let dir = config.models_dir.clone();
        let limits = config.limits;
        let registry = tokio::task::spawn_blocking(move || Registry::open(dir, &limits))
            .await
            .map_err(io::Error::other)??;
        for skipped in registry.skipped() {
            tracing::warn!(file = %skipped.file, error = %skipped.error, "not loaded");
        }
        let registry = Arc::new(registry);
        let metrics = Arc::new(Metrics::default());
        let fits = FitPool::start(
            config.fit_workers,
            config.fit_queue,
            registry.clone(),
            metrics.clone(),
        );
        let listener = TcpListener::bind(config.addr).await?;
        let compute = Semaphore::new(config.compute_slots.max(1));
        let sessions = Arc::new(Semaphore::new(config.max_sessions));
        let rollouts = Arc::new(Semaphore::new(config.rollout_slots.max(1)));
        let (shutdown, _) = tokio::sync::watch::channel(false);
        let auth = auth::Auth::new(&config.api_tokens, config.auth_reads);
        Ok(Self {
            state: Arc::new(AppState {
                config,
                registry,
                fits,
                metrics,
                compute,
                sessions,
                rollouts,
                auth,
                live: Arc::default(),
                shutdown,
            }),
            listener,
        })
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    pub fn state(&self) -> &Arc<AppState> {
        &self.state
    }

    /// Serves until `shutdown` completes, then lets in-flight requests finish and marks
    /// queued and running fits `interrupted`.
    pub async fn run(self, shutdown: impl Future<Output = ()> + Send + 'static) -> io::Result<()> {
        let app = routes::router(self.state.clone());
        let state = self.state.clone();
        // Upgraded connections are not waited for by axum: tell the sessions.
        let shutdown = async move {
            shutdown.await;
            state.shutdown.send_replace(true);
        };
        // Small frames at 240 Hz: Nagle's algorithm would hold replies back.
        let listener = axum::serve::ListenerExt::tap_io(self.listener, |tcp| {
            if let Err(e) = tcp.set_nodelay(true) {
                tracing::debug!(error = %e, "cannot set TCP_NODELAY");
            }
        });
        axum::serve(
            listener,
            app.into_make_service_with_connect_info::<SocketAddr>(),
        )
        .with_graceful_shutdown(shutdown)
        .await?;
        let registry = self.state.registry.clone();
        let marked = tokio::task::spawn_blocking(move || registry.close())
            .await
            .map_err(io::Error::other)?;
        if !marked.is_empty() {
            tracing::info!(models = ?marked, "fits marked interrupted");
        }
        tracing::info!("stopped");
        Ok(())
    }
}

/// Completes on SIGINT (Ctrl-C) or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        if tokio::signal::ctrl_c().await.is_err() {
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = terminate => {},
    }
    tracing::info!("shutdown signal received; finishing in-flight requests");
}
