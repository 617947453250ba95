//! The HTTP service (SPEC 8): REST under `/v1` for training sets and models, evaluation and
//! one-shot prediction, health, readiness, metrics and the OpenAPI contract.
//!
//! - [`registry`]: training sets and models in memory, backed by the models directory.
//! - [`fits`]: the bounded fit queue and worker threads (off the async runtime).
//! - [`routes`]: the route table and handlers, one file per resource (the WebSocket upgrades
//!   for streaming sessions and watchers in `routes::stream`; the sessions themselves are
//!   [`crate::session`]).
//! - [`connections`]: the accept loop: connection limit, header-read and keep-alive timeouts.
//! - [`guard`]: `Host` and WebSocket `Origin` checks, 413 for an announced over-limit body.
//! - [`auth`]: optional bearer tokens.
//! - [`drain`]: unread request bodies are read before the answer goes out.
//! - [`problem`]: RFC 9457 error bodies.
//! - [`metrics`]: Prometheus counters.
//! - [`view`]: the browser page at `/view`.
//!
//! CPU-heavy request work (evaluation, prediction) runs on the blocking pool, at most
//! [`Config::compute_slots`] at a time; fits run on their own threads.

pub mod auth;
pub mod config;
pub mod connections;
pub mod drain;
pub mod fits;
pub mod guard;
pub mod metrics;
pub mod problem;
pub mod registry;
pub mod routes;
pub mod view;

use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::Semaphore;

pub use config::Config;
use fits::FitPool;
use metrics::Metrics;
use registry::Registry;

/// What every handler shares.
#[derive(Debug)]
pub struct AppState {
    pub config: Config,
    pub registry: Arc<Registry>,
    pub fits: FitPool,
    pub metrics: Arc<Metrics>,
    /// Permits for CPU-heavy request work, each held until its blocking work has returned.
    pub compute: Arc<Semaphore>,
    /// Permits for reading a large request body (`compute_slots` of them), each held until
    /// the work that reads the body has returned ([`routes::RequestBody`]).
    pub large_bodies: Arc<Semaphore>,
    /// Permits for streaming sessions.
    pub sessions: Arc<Semaphore>,
    /// Permits for session rollouts (`Config::rollout_slots`).
    pub rollouts: Arc<Semaphore>,
    pub auth: auth::Auth,
    /// `Host` values answered ([`Config::allowed_hosts`] resolved against the bound address).
    pub allowed_hosts: guard::AllowedHosts,
    /// Open streaming sessions, for `GET /v1/sessions` and watchers.
    pub live: Arc<crate::session::live::LiveSessions>,
    /// Open and lagging streaming sessions: new ones are refused while over capacity.
    pub capacity: Arc<crate::session::overload::Capacity>,
    /// Turns true at shutdown; open sessions close with 1001.
    pub shutdown: tokio::sync::watch::Sender<bool>,
}

/// Longest shutdown waits for open sessions and watchers to send their 1001 close.
pub const SESSION_CLOSE_WAIT: Duration = Duration::from_secs(5);

impl AppState {
    /// Waits until every session and watcher has ended (each holds a session permit until its
    /// close frame is sent), at most `limit`.
    async fn wait_for_sessions(&self, limit: Duration) {
        let all = u32::try_from(self.config.max_sessions).unwrap_or(u32::MAX);
        let open = self.config.max_sessions - self.sessions.available_permits();
        if open == 0 {
            return;
        }
        tracing::info!(open, "waiting for sessions and watchers to close");
        match tokio::time::timeout(limit, self.sessions.acquire_many(all)).await {
            Ok(_) => tracing::info!("sessions and watchers closed"),
            Err(_) => tracing::warn!(
                open = self.config.max_sessions - self.sessions.available_permits(),
                "sessions or watchers still open after {} s; dropping them",
                limit.as_secs_f64()
            ),
        }
    }
}

/// A server bound to its address, registry loaded, not yet serving.
#[derive(Debug)]
pub struct Server {
    state: Arc<AppState>,
    listener: TcpListener,
    /// `--rosbridge-addr`: the rosbridge endpoint at `/`.
    rosbridge: Option<TcpListener>,
}

impl Server {
    /// Loads the registry and binds the address (port 0 picks a free port).
    pub async fn bind(config: Config) -> io::Result<Self> {
        match connections::raise_open_file_limit() {
            Ok(open_files) => {
                // Each connection or session is one descriptor; the registry and the runtime
                // need a few more.
                let needed = (config.max_connections + config.max_sessions + 256) as u64;
                if open_files < needed {
                    tracing::warn!(
                        open_files,
                        needed,
                        "the open-file limit is below --max-connections + --max-sessions + 256"
                    );
                } else {
                    tracing::info!(open_files, "open-file limit");
                }
            }
            Err(e) => tracing::warn!(error = %e, "cannot read or raise the open-file limit"),
        }
        let dir = config.models_dir.clone();
        let limits = config.limits.limits();
        let budget = config.budget();
        let registry = tokio::task::spawn_blocking(move || Registry::open(dir, &limits, budget))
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
        let rosbridge = match config.rosbridge_addr {
            Some(addr) => Some(TcpListener::bind(addr).await?),
            None => None,
        };
        let mut allowed_hosts =
            guard::AllowedHosts::new(&config.allowed_hosts, listener.local_addr()?)
                .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e))?;
        if let Some(rosbridge) = &rosbridge
            && config.allowed_hosts.is_empty()
        {
            allowed_hosts = allowed_hosts.also_on(rosbridge.local_addr()?);
        }
        let compute = Arc::new(Semaphore::new(config.compute_slots.max(1)));
        let large_bodies = Arc::new(Semaphore::new(config.compute_slots.max(1)));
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
                large_bodies,
                sessions,
                rollouts,
                auth,
                allowed_hosts,
                live: Arc::default(),
                capacity: Arc::default(),
                shutdown,
            }),
            listener,
            rosbridge,
        })
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    /// The `--rosbridge-addr` listener's address, when there is one.
    pub fn rosbridge_addr(&self) -> Option<io::Result<SocketAddr>> {
        self.rosbridge.as_ref().map(TcpListener::local_addr)
    }

    pub fn state(&self) -> &Arc<AppState> {
        &self.state
    }

    /// Serves until `shutdown` completes, then lets in-flight requests finish, waits (at most
    /// [`SESSION_CLOSE_WAIT`]) for open sessions and watchers to close with 1001, and marks
    /// queued and running fits `interrupted`.
    pub async fn run(self, shutdown: impl Future<Output = ()> + Send + 'static) -> io::Result<()> {
        let app = routes::router(self.state.clone());
        let state = self.state.clone();
        // Upgraded connections are not waited for by axum: tell the sessions.
        let shutdown = async move {
            shutdown.await;
            state.shutdown.send_replace(true);
        };
        let rosbridge = self.rosbridge.map(|listener| {
            let app = routes::rosbridge_router(self.state.clone());
            let state = self.state.clone();
            let mut stop = self.state.shutdown.subscribe();
            let stopped = async move {
                let _ = stop.wait_for(|&stop| stop).await;
            };
            tokio::spawn(
                async move { connections::serve(listener, app, &state.config, stopped).await },
            )
        });
        connections::serve(self.listener, app, &self.state.config, shutdown).await?;
        if let Some(rosbridge) = rosbridge {
            rosbridge.await.map_err(io::Error::other)??;
        }
        self.state.wait_for_sessions(SESSION_CLOSE_WAIT).await;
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
