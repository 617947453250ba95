//! `handover validate`: loads a training set, reports every issue or prints its summary.

use std::io::Write;
use std::path::PathBuf;

use super::CliError;
use crate::dataset::{Summary, load_training_set};

/// Options of `handover validate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Training set to check: JSON or CSV, by extension or content.
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// Also drop samples that repeat the previous sample's pose exactly, and report how many.
    #[arg(long)]
    pub dedup: bool,
}

impl Args {
    /// Prints the summary as JSON on stdout; every validation issue goes into the error.
    pub fn run(self) -> Result<(), CliError> {
        let mut set = load_training_set(&self.file)?;
        let dropped = self.dedup.then(|| set.dedup_repeated());
        let report = Report {
            summary: set.summary(),
            dedup_dropped: dropped,
        };
        let mut out = std::io::stdout().lock();
        let written = serde_json::to_writer_pretty(&mut out, &report)
            .map_err(std::io::Error::from)
            .and_then(|()| writeln!(out));
        match written {
            // A reader that stopped reading (`| head`) is not a failure.
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
            Err(source) => Err(CliError::Output { source }),
            Ok(()) => Ok(()),
        }
    }
}

/// The summary, plus how many samples `--dedup` dropped.
#[derive(Debug, serde::Serialize)]
struct Report {
    #[serde(flatten)]
    summary: Summary,
    #[serde(skip_serializing_if = "Option::is_none")]
    dedup_dropped: Option<usize>,
}
