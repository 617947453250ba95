//! `handover serve`: the HTTP service on the models directory.

use clap::Parser;

use super::CliError;
use crate::server::{Config, Server, shutdown_signal};

/// Every setting is a flag and an environment variable; flags win ([`Config`]).
#[derive(Debug, Parser)]
pub struct Args {
    #[command(flatten)]
    pub config: Config,
    /// Log filter (tracing's EnvFilter syntax), e.g. `info` or `handover=debug`.
    #[arg(long, env = "HANDOVER_LOG", default_value = "info")]
    pub log: String,
}

impl Args {
    /// The settings, token file read and checked.
    pub fn config(&self) -> Result<Config, CliError> {
        self.config.clone().finish().map_err(CliError::Usage)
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
            tracing::info!(?config, "configuration");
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
            if let Some(rosbridge) = server.rosbridge_addr() {
                let rosbridge = rosbridge.map_err(|source| CliError::Server { source })?;
                tracing::info!(%rosbridge, "rosbridge listening");
            }
            server
                .run(shutdown_signal())
                .await
                .map_err(|source| CliError::Server { source })
        })
    }
}
