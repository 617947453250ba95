//! `handover evaluate`: fits (or reads) a model, replays labelled test trajectories sample by
//! sample through the streaming classifier, and reports SPEC 7's metrics.

use std::io::Write;
use std::path::PathBuf;

use super::CliError;
use super::model_args::ModelArgs;
use crate::dataset::{TrainingSet, load_training_set};
use crate::evaluate::folds::{DEFAULT_TRAIN_FRACTION, Split};
use crate::evaluate::report::{Report, cross_validate, evaluate, test_indices};
use crate::model::Model;

/// Options of `handover evaluate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Training set (JSON or CSV). Without --test: split by --split and evaluated on the
    /// held-out part.
    #[arg(long, value_name = "FILE", required_unless_present = "model")]
    pub train: Option<PathBuf>,
    /// Labelled test set; every label must be a condition of the model.
    #[arg(long, value_name = "FILE")]
    pub test: Option<PathBuf>,
    /// Evaluate this fitted model instead of fitting one on --train.
    #[arg(long, value_name = "MODEL.json", requires = "test")]
    pub model: Option<PathBuf>,
    /// How --train is split when there is no --test: `folds` (seeded k-fold cross-validation
    /// by trajectory, stratified by condition) or `ordered` (per condition the first
    /// --train-fraction of the trajectories in id order train, the rest test: later
    /// recordings, the split that looks like unseen data).
    #[arg(long, value_enum, default_value_t = SplitArg::Folds, value_name = "HOW")]
    pub split: SplitArg,
    /// Folds of `--split folds`.
    #[arg(long, default_value_t = 5, value_name = "K")]
    pub folds: usize,
    /// Seed of the fold assignment.
    #[arg(long, default_value_t = 7, value_name = "N")]
    pub seed: u64,
    /// Training share of each condition under `--split ordered` (rounded, at least one
    /// trajectory trains and one tests).
    #[arg(long, default_value_t = DEFAULT_TRAIN_FRACTION, value_name = "F")]
    pub train_fraction: f64,
    /// Also run the DTW-1NN baseline (open-end DTW of the observed prefix, d_mag over
    /// positions and orientations) on the same split.
    #[arg(long)]
    pub baselines: bool,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub model_args: ModelArgs,
}

impl Args {
    pub fn run(self) -> Result<(), CliError> {
        let options = self.model_args.options()?;
        let load = |path: &PathBuf| -> Result<TrainingSet, CliError> {
            let mut set = load_training_set(path)?;
            if options.fit.dedup {
                set.dedup_repeated();
            }
            Ok(set)
        };
        let report = match (&self.model, &self.train, &self.test) {
            (Some(path), _, Some(test)) => {
                let bytes = std::fs::read(path).map_err(|source| CliError::Read {
                    path: path.clone(),
                    source,
                })?;
                let mut model = Model::from_json(&bytes)?;
                // A model read from disk was not fitted here.
                model.fit_seconds = 0.0;
                let params = model
                    .options
                    .decision
                    .with(&self.model_args.decision.overrides())?;
                evaluate(&model, &load(test)?, params, self.baselines)?
            }
            (None, Some(train), Some(test)) => {
                let train = load(train)?;
                let test = load(test)?;
                // Unknown labels are an error before the (long) fit, not after.
                let known: Vec<String> = train.conditions.iter().map(|c| c.label.clone()).collect();
                test_indices(&known, &test)?;
                let bar = super::output::progress_bar(1000, "fitting");
                let model = Model::fit(
                    &train,
                    &train.name,
                    options,
                    &super::output::fit_progress(&bar),
                )?;
                bar.finish_and_clear();
                evaluate(&model, &test, model.options.decision, self.baselines)?
            }
            (None, Some(train), None) => {
                let how = match self.split {
                    SplitArg::Folds => Split::Folds {
                        folds: self.folds,
                        seed: self.seed,
                    },
                    SplitArg::Ordered => {
                        if !(self.train_fraction > 0.0 && self.train_fraction < 1.0) {
                            return Err(CliError::Usage(format!(
                                "--train-fraction {} must be in (0, 1)",
                                self.train_fraction
                            )));
                        }
                        Split::Ordered {
                            train_fraction: self.train_fraction,
                        }
                    }
                };
                let set = load(train)?;
                let parts = match how {
                    Split::Folds { folds, .. } => folds,
                    Split::Ordered { .. } => 1,
                };
                let bar = super::output::progress_bar(parts as u64, "evaluating held-out parts");
                let report = cross_validate(&set, &options, how, self.baselines, &|part, _| {
                    bar.set_position(part as u64);
                })?;
                bar.finish_and_clear();
                report
            }
            _ => {
                return Err(CliError::Usage(
                    "evaluate needs --train, or --model with --test".into(),
                ));
            }
        };
        let mut out = std::io::stdout().lock();
        let written = if self.json {
            serde_json::to_writer_pretty(&mut out, &report)
                .map_err(std::io::Error::from)
                .and_then(|()| writeln!(out))
        } else {
            out.write_all(table(&report).as_bytes())
        };
        match written {
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
            Err(source) => Err(CliError::Output { source }),
            Ok(()) => Ok(()),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SplitArg {
    Folds,
    Ordered,
}

/// The report as a readable table.
pub fn table(r: &Report) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let opt =
        |v: Option<f64>, digits: usize| v.map_or("-".to_string(), |v| format!("{v:.digits$}"));
    let s_ = &r.settings;
    let _ = writeln!(
        s,
        "similarity {}  kernel {}  calibrated {}{}",
        s_.similarity.name(),
        s_.kernel.join(","),
        s_.calibrated,
        match (s_.folds, s_.train_fraction) {
            (Some(k), _) => format!(
                "  {k}-fold cross-validation (seed {})",
                s_.seed.unwrap_or(0)
            ),
            (None, Some(f)) => format!("  time-ordered split, first {:.0} % train", 100.0 * f),
            (None, None) => String::new(),
        }
    );
    let t = &s_.thresholds;
    let _ = writeln!(
        s,
        "thresholds  warmup {}  window {}  theta_elim {}  rho_elim {}  theta_nom {}  rho_nom {}  sharpness {}",
        t.warmup, t.window, t.theta_elim, t.rho_elim, t.theta_nom, t.rho_nom, t.sharpness
    );
    let _ = writeln!(
        s,
        "test trajectories {}  accuracy {:.3}  mean nomination {:.1} %  nominated {:.1} %  precision {:.3}",
        r.n_test,
        r.accuracy,
        100.0 * r.mean_nomination_fraction,
        100.0 * r.nominated_fraction,
        r.nomination_precision
    );
    let _ = write!(s, "accuracy at observed fraction:");
    for (f, a) in &r.accuracy_at {
        let _ = write!(s, "  {f}: {a:.3}");
    }
    let _ = writeln!(s);
    if let Some(b) = &r.baselines {
        let _ = write!(s, "DTW-1NN baseline, same split:");
        for (f, a) in &b.dtw_1nn.accuracy_at {
            let _ = write!(s, "  {f}: {a:.3}");
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(
        s,
        "velocity RMSE (d_mag) {}  final position error {} m  final rotation error {} deg  (training spread {:.3} m, {:.1} deg)",
        opt(r.velocity_rmse_dmag, 4),
        opt(r.final_position_error_m, 3),
        opt(r.final_rotation_error_deg, 1),
        r.final_pose_spread.position_m,
        r.final_pose_spread.rotation_deg
    );
    let _ = writeln!(
        s,
        "GP rollout endpoint: position error {} m, rotation error {} deg; if the hand stood still {} m",
        opt(r.rollout_final_position_error_m, 3),
        opt(r.rollout_final_rotation_error_deg, 1),
        opt(r.stand_still_position_error_m, 3)
    );
    let _ = write!(s, "final position error refreshed at:");
    for (f, e) in &r.final_position_error_at {
        let _ = write!(s, "  {f}: {}", opt(*e, 3));
    }
    let _ = write!(s, "  (rollout:");
    for (f, e) in &r.rollout_final_position_error_at {
        let _ = write!(s, " {f}: {}", opt(*e, 3));
    }
    let _ = writeln!(s, ")");
    let _ = writeln!(
        s,
        "fit {:.1} s  classify per sample: median {:.1} us, p99 {:.1} us",
        r.fit_seconds, r.classify_us_per_sample.median, r.classify_us_per_sample.p99
    );
    let _ = writeln!(
        s,
        "{:<24} {:>5} {:>9} {:>12}",
        "condition", "n", "accuracy", "nomination"
    );
    for c in &r.per_condition {
        let _ = writeln!(
            s,
            "{:<24} {:>5} {:>9.3} {:>10.1} %",
            c.label,
            c.n,
            c.accuracy,
            100.0 * c.mean_nomination_fraction
        );
    }
    s
}
