//! Everything `handover serve` can be told, in one place: each field of [`Config`] is a flag
//! and an environment variable (flags win), with its default, its help text and its value
//! parser; [`Config::default`] is the same definition without the environment. Only the
//! checks that span fields, and reading the token file, come after parsing
//! ([`Config::finish`]).

use std::fmt;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::str::FromStr;
use std::time::Duration;

use clap::FromArgMatches;

use crate::dataset::Limits;

/// A bearer token: never printed (its `Debug` says `<redacted>`).
#[derive(Clone, PartialEq, Eq)]
pub struct Secret(pub String);

impl fmt::Debug for Secret {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("<redacted>")
    }
}

impl FromStr for Secret {
    type Err = std::convert::Infallible;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(Self(s.to_owned()))
    }
}

impl From<&str> for Secret {
    fn from(s: &str) -> Self {
        Self(s.to_owned())
    }
}

/// The service's settings.
#[derive(Debug, Clone, clap::Args)]
pub struct Config {
    /// Address and port to listen on.
    #[arg(long, env = "HANDOVER_ADDR", default_value = Config::DEFAULT_ADDR)]
    pub addr: SocketAddr,
    /// Also serve the rosbridge endpoint (`GET /rosbridge`) at the root path of this address,
    /// where rosbridge clients connect by default (`ws://HOST:9090/`); off by default.
    #[arg(long, env = "HANDOVER_ROSBRIDGE_ADDR")]
    pub rosbridge_addr: Option<SocketAddr>,
    /// Directory of the model registry: model files, their records and uploaded training
    /// sets. Created if missing; every valid model in it is loaded at start-up.
    #[arg(long, env = "HANDOVER_MODELS_DIR", default_value = "models")]
    pub models_dir: PathBuf,
    /// Fits that run at the same time (each uses every core for its GPs).
    #[arg(long, env = "HANDOVER_FIT_WORKERS", default_value = "1", value_parser = at_least_one)]
    pub fit_workers: usize,
    /// Fits that may wait for a worker; beyond that `POST /v1/models` answers 429.
    #[arg(long, env = "HANDOVER_FIT_QUEUE", default_value = "8")]
    pub fit_queue: usize,
    /// Largest request body, bytes; larger ones get 413.
    #[arg(long, env = "HANDOVER_MAX_BODY_BYTES", default_value = "67108864")]
    pub max_body_bytes: usize,
    /// Longest a REST request may take, seconds; slower ones get 408.
    #[arg(
        long = "request-timeout-s",
        env = "HANDOVER_REQUEST_TIMEOUT_S",
        value_name = "SECONDS",
        default_value = "120",
        value_parser = seconds
    )]
    pub request_timeout: Duration,
    /// Evaluations, predictions and imports computed at the same time, and large bodies
    /// (over 256 KiB) read at the same time; others wait their turn.
    #[arg(long, env = "HANDOVER_COMPUTE_SLOTS", default_value = "2", value_parser = at_least_one)]
    pub compute_slots: usize,
    /// Origins allowed to call the API from a browser and to open WebSockets from a page
    /// (comma-separated, e.g. `http://lab.example:3000`); none by default (a page served by
    /// this server itself is always allowed). `*` alone allows every origin.
    #[arg(long, env = "HANDOVER_CORS_ORIGINS", value_delimiter = ',')]
    pub cors_origins: Vec<String>,
    /// Plain-HTTP connections served at once; one more is closed as soon as it is accepted.
    /// Streaming sessions (--max-sessions) come on top once upgraded.
    #[arg(
        long,
        env = "HANDOVER_MAX_CONNECTIONS",
        default_value = "4096",
        value_parser = connection_count
    )]
    pub max_connections: usize,
    /// Longest the server waits for a request head (first request or the next one on a kept-
    /// alive connection), seconds; then the connection is closed.
    #[arg(
        long = "header-read-timeout-s",
        env = "HANDOVER_HEADER_READ_TIMEOUT_S",
        value_name = "SECONDS",
        default_value = "10",
        value_parser = seconds
    )]
    pub header_read_timeout: Duration,
    /// A connection without a request in progress for this long (before its first request
    /// or between two) is closed, seconds.
    #[arg(
        long = "keep-alive-timeout-s",
        env = "HANDOVER_KEEP_ALIVE_TIMEOUT_S",
        value_name = "SECONDS",
        default_value = "5",
        value_parser = seconds
    )]
    pub keep_alive_timeout: Duration,
    /// `Host` values answered (comma-separated `host` or `host:port`; `*` for any); others
    /// get 403. Default: the bound address, `localhost`, `127.0.0.1` and `[::1]`, with or
    /// without the port; any host when bound to 0.0.0.0 or [::].
    #[arg(long, env = "HANDOVER_ALLOWED_HOSTS", value_delimiter = ',')]
    pub allowed_hosts: Vec<String>,
    /// Streaming sessions and watchers open at once; more get 503 before the upgrade.
    #[arg(long, env = "HANDOVER_MAX_SESSIONS", default_value = "1024")]
    pub max_sessions: usize,
    /// A streaming session without a message for this long is closed (code 4408), seconds.
    #[arg(
        long = "session-idle-timeout-s",
        env = "HANDOVER_SESSION_IDLE_TIMEOUT_S",
        value_name = "SECONDS",
        default_value = "30",
        value_parser = seconds
    )]
    pub session_idle_timeout: Duration,
    /// Samples between prediction refreshes of a streaming session after nomination.
    #[arg(
        long,
        env = "HANDOVER_PREDICTION_REFRESH_STEPS",
        default_value = "24",
        value_parser = at_least_one
    )]
    pub prediction_refresh_steps: usize,
    /// Samples (a batch counts its samples) or other messages per second one streaming
    /// session may send (0: no limit); beyond it the session is closed (code 4429).
    #[arg(long, env = "HANDOVER_MAX_MESSAGES_PER_S", default_value = "1000")]
    pub max_messages_per_s: u32,
    /// Reply lag (how much later than the samples' own clock allows a `probabilities` reply
    /// goes out) past which a streaming session gets a `lagging` warning, milliseconds; at
    /// twice this, or still past it 10x this after the warning, the session is closed (code
    /// 1013); 0: no bound. While one in ten open sessions lags, new ones get 503.
    #[arg(
        long = "max-reply-lag-ms",
        env = "HANDOVER_MAX_REPLY_LAG_MS",
        value_name = "MILLISECONDS",
        default_value = "100",
        value_parser = milliseconds
    )]
    pub max_reply_lag: Duration,
    /// Streaming-session rollouts computed at once over all sessions (0 counts as 1); a
    /// refresh that finds none free is skipped until one is (keeps the per-sample replies
    /// fast under load).
    #[arg(long, env = "HANDOVER_ROLLOUT_SLOTS", default_value = "1")]
    pub rollout_slots: usize,
    /// Bearer token required for mutating requests (and, with --auth-reads, for reads and
    /// streams). At least 16 characters. Never logged.
    #[arg(
        long = "api-token",
        env = "HANDOVER_API_TOKEN",
        hide_env_values = true,
        value_name = "API_TOKEN"
    )]
    pub api_tokens: Vec<Secret>,
    /// File of bearer tokens, one per line (blank lines and `#` comments ignored); adds to
    /// --api-token.
    #[arg(long, env = "HANDOVER_API_TOKEN_FILE")]
    pub api_token_file: Option<PathBuf>,
    /// With tokens configured, require one for reads and streams too (health, readiness and
    /// /openapi.yaml stay open).
    #[arg(long, env = "HANDOVER_AUTH_READS")]
    pub auth_reads: bool,
    /// Most memory one served model may keep, bytes (estimated from its sizes before it is
    /// built: six n x n factors per condition, its poses); larger imports get 413, fits 422
    /// or `failed`, and a larger file is not loaded at start-up.
    #[arg(long, env = "HANDOVER_MAX_MODEL_BYTES", default_value_t = Config::DEFAULT_MAX_MODEL_BYTES)]
    pub max_model_bytes: u64,
    /// Most memory all served models together may keep, bytes (same estimate).
    #[arg(long, env = "HANDOVER_MAX_MODELS_BYTES", default_value_t = Config::DEFAULT_MAX_MODELS_BYTES)]
    pub max_models_bytes: u64,
    /// Size limits of uploaded training sets.
    #[command(flatten)]
    pub limits: UploadLimits,
}

/// The limits of [`Limits`] that are settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::Args)]
pub struct UploadLimits {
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
}

impl UploadLimits {
    /// The validation limits these set (the others at their defaults).
    pub fn limits(&self) -> Limits {
        Limits {
            max_conditions: self.max_conditions,
            max_trajectories_per_condition: self.max_trajectories_per_condition,
            max_samples_per_trajectory: self.max_samples_per_trajectory,
            max_total_samples: self.max_total_samples,
            ..Limits::default()
        }
    }
}

fn at_least_one(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        Ok(_) => Err("must be at least 1".into()),
        Err(e) => Err(e.to_string()),
    }
}

fn connection_count(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if (1..=1_000_000).contains(&n) => Ok(n),
        Ok(_) => Err("must be between 1 and 1000000".into()),
        Err(e) => Err(e.to_string()),
    }
}

fn milliseconds(s: &str) -> Result<Duration, String> {
    match s.parse::<u64>() {
        Ok(x) if x <= 3_600_000 => Ok(Duration::from_millis(x)),
        Ok(_) => Err("must be at most an hour (3600000)".into()),
        Err(e) => Err(e.to_string()),
    }
}

fn seconds(s: &str) -> Result<Duration, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 && x <= 1e9 => Ok(Duration::from_secs_f64(x)),
        Ok(_) => Err("must be a positive number of seconds".into()),
        Err(e) => Err(e.to_string()),
    }
}

impl Config {
    /// Also the default of `handover health --addr`.
    pub const DEFAULT_ADDR: &str = "127.0.0.1:8080";
    /// 2 GiB: one condition at the largest `max_points` (5,000: 1.2 GB of factors) or about
    /// 65 at the default 800 (31 MB each).
    pub const DEFAULT_MAX_MODEL_BYTES: u64 = 2 << 30;
    /// 8 GiB.
    pub const DEFAULT_MAX_MODELS_BYTES: u64 = 8 << 30;

    /// The memory budget of served models.
    pub fn budget(&self) -> crate::model::memory::Budget {
        crate::model::memory::Budget {
            per_model: self.max_model_bytes,
            total: self.max_models_bytes,
        }
    }

    /// Reads the token file into [`Config::api_tokens`] and checks what spans fields: every
    /// token is long enough (without echoing it), `--auth-reads` has tokens to require.
    pub fn finish(mut self) -> Result<Self, String> {
        if let Some(path) = self.api_token_file.take() {
            let tokens = crate::server::auth::read_token_file(&path)
                .map_err(|e| format!("--api-token-file {}: {e}", path.display()))?;
            if tokens.is_empty() {
                // An empty file must not quietly turn authentication off.
                return Err(format!(
                    "--api-token-file {}: the file has no token (only blank lines or # comments)",
                    path.display()
                ));
            }
            self.api_tokens.extend(tokens.into_iter().map(Secret));
        }
        let min = crate::server::auth::MIN_TOKEN_LEN;
        if let Some(short) = self.api_tokens.iter().position(|t| t.0.len() < min) {
            return Err(format!(
                "API token {} of {} is shorter than {min} characters",
                short + 1,
                self.api_tokens.len(),
            ));
        }
        if let Some(bad) = self
            .cors_origins
            .iter()
            .find(|o| axum::http::HeaderValue::from_str(o).is_err() || o.trim().is_empty())
        {
            return Err(format!("--cors-origins: {bad:?} is not an origin"));
        }
        if self.cors_origins.len() > 1 && self.cors_origins.iter().any(|o| o == "*") {
            return Err(
                "--cors-origins: `*` allows every origin and cannot be combined with others".into(),
            );
        }
        if self.auth_reads && self.api_tokens.is_empty() {
            return Err("--auth-reads needs --api-token or --api-token-file".into());
        }
        Ok(self)
    }
}

impl Default for Config {
    /// The flags' defaults, whatever the environment says.
    fn default() -> Self {
        let command = clap::Command::new("handover").no_binary_name(true);
        let command = <Config as clap::Args>::augment_args(command).mut_args(|a| a.env(None));
        let parsed = command
            .try_get_matches_from(std::iter::empty::<&str>())
            .and_then(|m| Config::from_arg_matches(&m));
        match parsed {
            Ok(config) => config,
            // Unreachable: the defaults above are valid (a unit test parses them).
            Err(e) => panic!("the default settings do not parse: {e}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_documented_ones_and_ignore_the_environment() {
        let c = Config::default();
        assert_eq!(c.addr, "127.0.0.1:8080".parse().expect("address"));
        assert_eq!(c.models_dir, PathBuf::from("models"));
        assert_eq!((c.fit_workers, c.fit_queue), (1, 8));
        assert_eq!(c.max_body_bytes, 64 * 1024 * 1024);
        assert_eq!(c.request_timeout, Duration::from_secs(120));
        assert_eq!(c.compute_slots, 2);
        assert!(c.cors_origins.is_empty() && c.allowed_hosts.is_empty());
        assert_eq!(c.max_sessions, 1024);
        assert_eq!(c.max_connections, 4096);
        assert_eq!(c.header_read_timeout, Duration::from_secs(10));
        assert_eq!(c.keep_alive_timeout, Duration::from_secs(5));
        assert_eq!(c.session_idle_timeout, Duration::from_secs(30));
        assert_eq!(c.prediction_refresh_steps, 24);
        assert_eq!(c.max_messages_per_s, 1000);
        assert_eq!(c.max_reply_lag, Duration::from_millis(100));
        assert_eq!(c.rollout_slots, 1);
        assert!(c.api_tokens.is_empty() && c.api_token_file.is_none() && !c.auth_reads);
        assert_eq!(c.limits.limits(), Limits::default());
        assert_eq!((c.max_model_bytes, c.max_models_bytes), (2 << 30, 8 << 30));
    }

    #[test]
    fn minimums_are_checked_by_the_parsers_and_tokens_never_printed() {
        #[derive(Debug, clap::Parser)]
        struct Cli {
            #[command(flatten)]
            config: Config,
        }
        let parse = |args: &[&str]| {
            <Cli as clap::Parser>::try_parse_from(
                std::iter::once("serve").chain(args.iter().copied()),
            )
        };
        for flag in [
            "--fit-workers",
            "--compute-slots",
            "--prediction-refresh-steps",
        ] {
            let e = parse(&[flag, "0"]).expect_err(flag).to_string();
            assert!(e.contains("must be at least 1"), "{e}");
        }
        for flag in [
            "--request-timeout-s",
            "--session-idle-timeout-s",
            "--header-read-timeout-s",
            "--keep-alive-timeout-s",
        ] {
            for bad in ["0", "-1", "NaN", "inf"] {
                let arg = format!("{flag}={bad}");
                let e = parse(&[&arg]).expect_err(bad).to_string();
                assert!(
                    e.contains("positive number of seconds"),
                    "{flag} {bad}: {e}"
                );
            }
        }
        let cli = parse(&[
            "--api-token",
            "a-secret-of-some-length",
            "--request-timeout-s",
            "1.5",
        ])
        .expect("parses");
        assert_eq!(cli.config.request_timeout, Duration::from_millis(1500));
        let printed = format!("{:?}", cli.config);
        assert!(!printed.contains("a-secret"), "{printed}");
        assert!(printed.contains("<redacted>"), "{printed}");
        let short = cli.config.clone();
        let short = Config {
            api_tokens: vec!["short".into()],
            ..short
        };
        let e = short.finish().expect_err("short token");
        assert!(
            e.contains("shorter than 16") && !e.contains("short\""),
            "{e}"
        );
    }
}
