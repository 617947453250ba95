//! The `handover` command line: one subcommand per file, each an `Args` struct (clap derive)
//! with a `run` method. Add a subcommand by adding its file, a variant of [`Command`] and one
//! arm in [`Command::run`].
//!
//! - `synth` ([`synth`]): writes a seeded synthetic training set.
//! - `validate` ([`validate`]): checks a training set file and prints its summary.
//! - `fit` ([`fit`]): fits a model file.
//! - `evaluate` ([`evaluate`]): held-out or cross-validated metrics of SPEC 7.
//! - `serve` ([`serve`]): the HTTP service.
//! - `replay` ([`replay`]): streams a recorded trajectory to a server's WebSocket session.
//! - `health` ([`health`]): probes a server's `/healthz` (container health checks).

pub mod evaluate;
pub mod fit;
pub mod health;
pub mod model_args;
pub mod output;
pub mod replay;
pub mod serve;
pub mod synth;
pub mod validate;

use std::ffi::OsString;
use std::path::PathBuf;

use clap::Parser;

use crate::classify::InvalidParam;
use crate::dataset::synth::SynthError;
use crate::dataset::{LoadError, ValidationErrors};
use crate::evaluate::report::EvaluateError;
use crate::model::ModelError;
use model_args::OptionsError;

/// Early classification and trajectory prediction of human handovers.
#[derive(Debug, Parser)]
#[command(name = "handover", version, about, propagate_version = true)]
pub enum Command {
    /// Generate a seeded synthetic training set of paper-like handovers.
    ///
    /// One condition per grasp and handover orientation ("b-l": bottom grasp, handed over to
    /// the left), each trajectory a minimum-jerk reach with human-like variation and sensor
    /// noise. The file validates like any upload.
    Synth(synth::Args),
    /// Check a training set file (JSON or CSV) and print its summary as JSON.
    ///
    /// Every problem is reported at once, each with its JSON pointer (and line, for CSV).
    Validate(validate::Args),
    /// Fit a model (one GP per condition, classifier index, calibrated thresholds) and write it.
    Fit(fit::Args),
    /// Measure early classification and prediction on labelled test trajectories.
    ///
    /// Fits on --train and replays every --test trajectory sample by sample through the same
    /// streaming classifier the server uses; without --test, cross-validates --train.
    Evaluate(evaluate::Args),
    /// Run the HTTP service: REST API for training sets and models, evaluation, prediction.
    ///
    /// With no flags it listens on 127.0.0.1:8080 with the registry in ./models.
    Serve(serve::Args),
    /// Stream a recorded trajectory to a running server and print the events with latencies.
    ///
    /// Opens a WebSocket session on --model, sends the trajectory's samples at their recorded
    /// pace (or --rate), and prints eliminations, the nomination and predictions as they
    /// arrive, each with the time since the sample that caused it was sent.
    Replay(replay::Args),
    /// Exit 0 when the server at --addr answers GET /healthz with 200 (for health checks).
    Health(health::Args),
}

impl Command {
    /// Runs the parsed subcommand.
    pub fn run(self) -> Result<(), CliError> {
        match self {
            Command::Synth(args) => args.run(),
            Command::Validate(args) => args.run(),
            Command::Fit(args) => args.run(),
            Command::Evaluate(args) => args.run(),
            Command::Serve(args) => args.run(),
            Command::Replay(args) => args.run(),
            Command::Health(args) => args.run(),
        }
    }
}

/// Why a subcommand failed.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error("cannot write {}: {source}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write to standard output: {source}")]
    Output {
        #[source]
        source: std::io::Error,
    },
    #[error("cannot read {}: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}")]
    Usage(String),
    /// `handover health`: exit code 1, as container health checks expect.
    #[error("unhealthy: {0}")]
    Unhealthy(String),
    #[error("server: {source}")]
    Server {
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Options(#[from] OptionsError),
    #[error(transparent)]
    Decision(#[from] InvalidParam),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Evaluate(#[from] EvaluateError),
    #[error(transparent)]
    Synth(#[from] SynthError),
    #[error(transparent)]
    Load(#[from] LoadError),
    #[error(transparent)]
    Invalid(#[from] ValidationErrors),
}

impl CliError {
    /// The process exit code: 2 for bad options (as clap uses), 1 otherwise.
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Synth(_)
            | CliError::Usage(_)
            | CliError::Options(_)
            | CliError::Decision(_) => 2,
            CliError::Read { .. }
            | CliError::Model(_)
            | CliError::Evaluate(_)
            | CliError::Write { .. }
            | CliError::Output { .. }
            | CliError::Server { .. }
            | CliError::Unhealthy(_)
            | CliError::Load(_)
            | CliError::Invalid(_) => 1,
        }
    }
}

/// Parses the process arguments and runs the subcommand. Bad arguments and `--help` exit the
/// process from clap, as usual.
pub fn run() -> Result<(), CliError> {
    Command::parse().run()
}

/// Parses the given arguments (the first is the program name) and runs the subcommand.
pub fn run_from<I, T>(args: I) -> Result<(), CliError>
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    Command::parse_from(args).run()
}
