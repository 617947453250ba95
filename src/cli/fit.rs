//! `handover fit`: fits a model on a training set and writes it as JSON.

use std::path::PathBuf;

use super::CliError;
use super::model_args::ModelArgs;
use super::output::write_atomic;
use crate::dataset::load_training_set;
use crate::model::Model;

/// Options of `handover fit`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Training set (JSON or CSV).
    #[arg(long, value_name = "FILE")]
    pub train: PathBuf,
    /// Model file to write (replaced atomically).
    #[arg(long, value_name = "MODEL.json")]
    pub out: PathBuf,
    /// Model name (default: the training set's name).
    #[arg(long)]
    pub name: Option<String>,
    #[command(flatten)]
    pub model: ModelArgs,
}

impl Args {
    pub fn run(self) -> Result<(), CliError> {
        let options = self.model.options()?;
        let mut set = load_training_set(&self.train)?;
        if options.fit.dedup {
            set.dedup_repeated();
        }
        let name = self.name.clone().unwrap_or_else(|| set.name.clone());
        let bar = super::output::progress_bar(1000, "fitting");
        let model = Model::fit(&set, &name, options, &super::output::fit_progress(&bar))?;
        bar.finish_and_clear();
        let mut bytes = serde_json::to_vec(&model).map_err(|e| CliError::Write {
            path: self.out.clone(),
            source: e.into(),
        })?;
        bytes.push(b'\n');
        write_atomic(&self.out, &bytes).map_err(|source| CliError::Write {
            path: self.out.clone(),
            source,
        })?;
        eprintln!(
            "wrote {}: {} conditions, kernels {:?}, fitted in {:.1} s{}",
            self.out.display(),
            model.conditions.len(),
            model
                .conditions
                .iter()
                .map(|c| c.gp.kernel.name())
                .collect::<Vec<_>>(),
            model.fit_seconds,
            match &model.calibration {
                Some(c) => format!(
                    "; similarity {}; calibrated on {} held-out trajectories: accuracy {:.3}, mean nomination {:.3}, precision bound {} (defaults: {:.3}, {:.3})",
                    model.options.similarity.name(),
                    c.trajectories,
                    c.cv_accuracy,
                    c.cv_mean_nomination_fraction,
                    c.scores
                        .as_ref()
                        .map_or("-".into(), |s| format!("{:.3}", s.precision_lower_bound)),
                    c.default_cv_accuracy,
                    c.default_cv_mean_nomination_fraction
                ),
                None => String::new(),
            }
        );
        Ok(())
    }
}
