//! `handover synth`: writes a seeded synthetic training set ([`crate::dataset::synth`]).

use std::path::PathBuf;

use super::CliError;
use super::output::write_atomic;
use crate::dataset::synth::{LABELS, SynthOptions, generate};
use crate::dataset::{Format, TrainingSet, write_csv};

/// Options of `handover synth`.
#[derive(Debug, clap::Args)]
#[command(
    after_help = "Conditions, in order: b-r b-u b-l t-r t-d t-l a-d a-l r-u r-d \
    (grasp bottom/top/from above/reversed - handover right/down/left/up)."
)]
pub struct Args {
    /// File to write. Parent folders are created; the file is replaced atomically.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Seed of the random stream; the same seed and options give a byte-identical file.
    #[arg(long, value_name = "N")]
    pub seed: u64,
    /// How many conditions to generate (1-10), taken in the order listed below.
    #[arg(long, default_value_t = LABELS.len(), value_name = "N")]
    pub conditions: usize,
    /// Trajectories per condition (at least 2).
    #[arg(long, default_value_t = 20, value_name = "N")]
    pub trajectories: usize,
    /// Sample rate in Hz; each trajectory has 404-468 samples at this rate.
    #[arg(long, default_value_t = 240.0, value_name = "HZ")]
    pub rate: f64,
    /// Output format. Default: from the extension of --out (.csv is CSV), else JSON.
    #[arg(long, value_enum, value_name = "FORMAT")]
    pub format: Option<OutputFormat>,
}

/// The two wire forms of a training set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OutputFormat {
    /// The JSON form (`{"name", "conditions": [...]}`), one line.
    Json,
    /// One row per sample: condition,trajectory,t,x,y,z,qw,qx,qy,qz.
    Csv,
}

impl Args {
    /// Generates, validates and writes the set; prints a one-line summary to stderr.
    pub fn run(self) -> Result<(), CliError> {
        let options = SynthOptions {
            seed: self.seed,
            conditions: self.conditions,
            trajectories: self.trajectories,
            rate_hz: self.rate,
        };
        options.check()?;
        let doc = generate(&options);
        // The generator's output must pass the same rules as any upload.
        let summary = TrainingSet::from_doc(doc.clone())?.summary();

        let format = match self.format {
            Some(OutputFormat::Json) => Format::Json,
            Some(OutputFormat::Csv) => Format::Csv,
            None => Format::from_extension(&self.out).unwrap_or(Format::Json),
        };
        let write_error = |source| CliError::Write {
            path: self.out.clone(),
            source,
        };
        let bytes = match format {
            Format::Json => {
                let mut bytes = serde_json::to_vec(&doc).map_err(|e| write_error(e.into()))?;
                bytes.push(b'\n');
                bytes
            }
            Format::Csv => {
                let mut bytes = Vec::new();
                write_csv(&doc, &mut bytes).map_err(write_error)?;
                bytes
            }
        };
        write_atomic(&self.out, &bytes).map_err(write_error)?;
        eprintln!(
            "wrote {}: {} conditions x {} trajectories, {} samples",
            self.out.display(),
            summary.conditions.len(),
            options.trajectories,
            summary.total_samples
        );
        Ok(())
    }
}
