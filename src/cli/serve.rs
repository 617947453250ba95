//! `handover serve`: the HTTP service on the models directory.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;

use super::CliError;
use crate::dataset::Limits;
use crate::server::{Config, Server, shutdown_signal};

/// Every setting is a flag and an environment variable; flags win.
#[derive(Debug, Parser)]
pub struct Args {
    /// Address and port to listen on.
    #[arg(long, env = "HANDOVER_ADDR", default_value = Config::DEFAULT_ADDR)]
    pub addr: SocketAddr,
    /// Directory of the model registry: model files, their records and uploaded training
    /// sets. Created if missing; every valid model in it is loaded at start-up.
    #[arg(long, env = "HANDOVER_MODELS_DIR", default_value = Config::DEFAULT_MODELS_DIR)]
    pub models_dir: PathBuf,
    /// Fits that run at the same time (each uses every core for its GPs).
    #[arg(long, env = "HANDOVER_FIT_WORKERS", default_value_t = Config::DEFAULT_FIT_WORKERS)]
    pub fit_workers: usize,
    /// Fits that may wait for a worker; beyond that `POST /v1/models` answers 429.
    #[arg(long, env = "HANDOVER_FIT_QUEUE", default_value_t = Config::DEFAULT_FIT_QUEUE)]
    pub fit_queue: usize,
    /// Largest request body, bytes; larger ones get 413.
    #[arg(long, env = "HANDOVER_MAX_BODY_BYTES", default_value_t = Config::DEFAULT_MAX_BODY_BYTES)]
    pub max_body_bytes: usize,
    /// Longest a REST request may take, seconds; slower ones get 408.
    #[arg(long, env = "HANDOVER_REQUEST_TIMEOUT_S", default_value_t = Config::DEFAULT_REQUEST_TIMEOUT_S)]
    pub request_timeout_s: f64,
    /// Evaluations and predictions computed at the same time; others wait their turn.
    #[arg(long, env = "HANDOVER_COMPUTE_SLOTS", default_value_t = Config::DEFAULT_COMPUTE_SLOTS)]
    pub compute_slots: usize,
    /// Origins allowed to call the API from a browser (comma-separated); none by default.
    #[arg(long, env = "HANDOVER_CORS_ORIGINS", value_delimiter = ',')]
    pub cors_origins: Vec<String>,
    /// Streaming sessions and watchers open at once; more get 503 before the upgrade.
    #[arg(long, env = "HANDOVER_MAX_SESSIONS", default_value_t = Config::DEFAULT_MAX_SESSIONS)]
    pub max_sessions: usize,
    /// A streaming session without a message for this long is closed (code 4408), seconds.
    #[arg(long, env = "HANDOVER_SESSION_IDLE_TIMEOUT_S", default_value_t = Config::DEFAULT_SESSION_IDLE_TIMEOUT_S)]
    pub session_idle_timeout_s: f64,
    /// Samples between prediction refreshes of a streaming session after nomination.
    #[arg(long, env = "HANDOVER_PREDICTION_REFRESH_STEPS", default_value_t = Config::DEFAULT_PREDICTION_REFRESH_STEPS)]
    pub prediction_refresh_steps: usize,
    /// Samples (a batch counts its samples) or other messages per second one streaming
    /// session may send (0: no limit); beyond it the
    /// session is closed (code 4429).
    #[arg(long, env = "HANDOVER_MAX_MESSAGES_PER_S", default_value_t = Config::DEFAULT_MAX_MESSAGES_PER_S)]
    pub max_messages_per_s: u32,
    /// Streaming-session rollouts computed at once over all sessions; a refresh that finds
    /// none free is skipped until one is (keeps the per-sample replies fast under load).
    #[arg(long, env = "HANDOVER_ROLLOUT_SLOTS", default_value_t = Config::DEFAULT_ROLLOUT_SLOTS)]
    pub rollout_slots: usize,
    /// Most conditions in an uploaded training set (more: 422).
    #[arg(long, env = "HANDOVER_MAX_CONDITIONS", default_value_t = Limits::DEFAULT_MAX_CONDITIONS)]
    pub max_conditions: usize,
    /// Most trajectories in one condition of an uploaded set (more: 422).
    #[arg(long, env = "HANDOVER_MAX_TRAJECTORIES_PER_CONDITION", default_value_t = Limits::DEFAULT_MAX_TRAJECTORIES_PER_CONDITION)]
    pub max_trajectories_per_condition: usize,
    /// Most samples in one trajectory of an uploaded set (more: 422).
    #[arg(long, env = "HANDOVER_MAX_SAMPLES_PER_TRAJECTORY", default_value_t = Limits::DEFAULT_MAX_SAMPLES_PER_TRAJECTORY)]
    pub max_samples_per_trajectory: usize,
    /// Most samples in a whole uploaded set (more: 422).
    #[arg(long, env = "HANDOVER_MAX_TOTAL_SAMPLES", default_value_t = Limits::DEFAULT_MAX_TOTAL_SAMPLES)]
    pub max_total_samples: usize,
    /// Bearer token required for mutating requests (and, with --auth-reads, for reads and
    /// streams). At least 16 characters. Never logged.
    #[arg(long, env = "HANDOVER_API_TOKEN", hide_env_values = true)]
    pub api_token: Option<String>,
    /// File of bearer tokens, one per line (blank lines and `#` comments ignored); adds to
    /// --api-token.
    #[arg(long, env = "HANDOVER_API_TOKEN_FILE")]
    pub api_token_file: Option<PathBuf>,
    /// With tokens configured, require one for reads and streams too (health, readiness and
    /// /openapi.yaml stay open).
    #[arg(long, env = "HANDOVER_AUTH_READS")]
    pub auth_reads: bool,
    /// Log filter (tracing's EnvFilter syntax), e.g. `info` or `handover=debug`.
    #[arg(long, env = "HANDOVER_LOG", default_value = "info")]
    pub log: String,
}

impl Args {
    pub fn config(&self) -> Result<Config, CliError> {
        if !(self.request_timeout_s.is_finite() && self.request_timeout_s > 0.0) {
            return Err(CliError::Usage(format!(
                "--request-timeout-s {}: must be a positive number of seconds",
                self.request_timeout_s
            )));
        }
        if !(self.session_idle_timeout_s.is_finite() && self.session_idle_timeout_s > 0.0) {
            return Err(CliError::Usage(format!(
                "--session-idle-timeout-s {}: must be a positive number of seconds",
                self.session_idle_timeout_s
            )));
        }
        if self.fit_workers == 0 || self.compute_slots == 0 || self.prediction_refresh_steps == 0 {
            return Err(CliError::Usage(
                "--fit-workers, --compute-slots and --prediction-refresh-steps must be at least 1"
                    .into(),
            ));
        }
        let mut api_tokens: Vec<String> = self.api_token.iter().cloned().collect();
        if let Some(path) = &self.api_token_file {
            api_tokens.extend(
                crate::server::auth::read_token_file(path).map_err(|source| CliError::Read {
                    path: path.clone(),
                    source,
                })?,
            );
        }
        if let Some(short) = api_tokens
            .iter()
            .position(|t| t.len() < crate::server::auth::MIN_TOKEN_LEN)
        {
            return Err(CliError::Usage(format!(
                "API token {} of {} is shorter than {} characters",
                short + 1,
                api_tokens.len(),
                crate::server::auth::MIN_TOKEN_LEN
            )));
        }
        if self.auth_reads && api_tokens.is_empty() {
            return Err(CliError::Usage(
                "--auth-reads needs --api-token or --api-token-file".into(),
            ));
        }
        Ok(Config {
            addr: self.addr,
            models_dir: self.models_dir.clone(),
            fit_workers: self.fit_workers,
            fit_queue: self.fit_queue,
            max_body_bytes: self.max_body_bytes,
            request_timeout: Duration::from_secs_f64(self.request_timeout_s),
            compute_slots: self.compute_slots,
            cors_origins: self.cors_origins.clone(),
            max_sessions: self.max_sessions,
            session_idle_timeout: Duration::from_secs_f64(self.session_idle_timeout_s),
            prediction_refresh_steps: self.prediction_refresh_steps,
            max_messages_per_s: self.max_messages_per_s,
            rollout_slots: self.rollout_slots.max(1),
            api_tokens,
            auth_reads: self.auth_reads,
            limits: Limits {
                max_conditions: self.max_conditions,
                max_trajectories_per_condition: self.max_trajectories_per_condition,
                max_samples_per_trajectory: self.max_samples_per_trajectory,
                max_total_samples: self.max_total_samples,
                ..Limits::default()
            },
        })
    }

    pub fn run(self) -> Result<(), CliError> {
        let config = self.config()?;
        let filter = tracing_subscriber::EnvFilter::try_new(&self.log)
            .map_err(|e| CliError::Usage(format!("--log {:?}: {e}", self.log)))?;
        // A second initialisation (tests running the CLI in-process) keeps the first.
        let _ = tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .with_writer(std::io::stderr)
            .try_init();
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()
            .map_err(|source| CliError::Server { source })?;
        runtime.block_on(async move {
            tracing::info!(
                addr = %config.addr,
                models_dir = %config.models_dir.display(),
                fit_workers = config.fit_workers,
                fit_queue = config.fit_queue,
                max_body_bytes = config.max_body_bytes,
                request_timeout_s = config.request_timeout.as_secs_f64(),
                compute_slots = config.compute_slots,
                cors_origins = ?config.cors_origins,
                max_sessions = config.max_sessions,
                session_idle_timeout_s = config.session_idle_timeout.as_secs_f64(),
                prediction_refresh_steps = config.prediction_refresh_steps,
                max_messages_per_s = config.max_messages_per_s,
                rollout_slots = config.rollout_slots,
                api_tokens = config.api_tokens.len(),
                auth_reads = config.auth_reads,
                limits = ?config.limits,
                "configuration"
            );
            let server = Server::bind(config)
                .await
                .map_err(|source| CliError::Server { source })?;
            let addr = server
                .local_addr()
                .map_err(|source| CliError::Server { source })?;
            let registry = &server.state().registry;
            tracing::info!(
                %addr,
                models = registry.models().len(),
                training_sets = registry.training_sets().len(),
                skipped_files = registry.skipped().len(),
                "listening"
            );
            server
                .run(shutdown_signal())
                .await
                .map_err(|source| CliError::Server { source })
        })
    }
}
