//! Options shared by `fit` and `evaluate`: how a model is fitted and how it classifies.

use crate::classify::calibrate::{DEFAULT_TARGET_PRECISION, Method as CalibrationMethod};
use crate::classify::{DecisionOverrides, DecisionParams, InvalidParam, Similarity};
use crate::gp::{FitOptions, KernelKind, SparseMethod, SparseOptions, Subsample};
use crate::model::ModelOptions;

/// Fitting and classification options (defaults: those of [`ModelOptions::default`]).
#[derive(Debug, Clone, clap::Args)]
pub struct ModelArgs {
    /// GP covariance function: paper (eq. 10), product, chordal, or auto (paper where its Gram
    /// matrices factor within the jitter rule, else product, else chordal).
    #[arg(long, value_enum, default_value_t = KernelArg::Auto, value_name = "K")]
    pub kernel: KernelArg,
    /// Similarity that turns closest-pose distances into probabilities (auto: chosen among
    /// kinematic, dtw, nearest and softmax by the calibration's cross-validation; about four
    /// times the calibration time).
    #[arg(long, value_enum, default_value_t = SimilarityArg::Kinematic, value_name = "S")]
    pub similarity: SimilarityArg,
    /// Temperature of the softmax and dtw similarities (in d_mag units).
    #[arg(long, default_value_t = 0.05, value_name = "T")]
    pub temperature: f64,
    /// Kinematic similarity: seconds of velocity difference that weigh as much as one unit of
    /// d_mag.
    #[arg(long, default_value_t = 1.0, value_name = "S")]
    pub velocity_weight: f64,
    /// Kinematic similarity: time span of the velocity's backward difference, seconds.
    #[arg(long, default_value_t = 0.1, value_name = "S")]
    pub velocity_lag: f64,
    /// Largest number of GP inputs per condition (0: all of them).
    #[arg(long, value_name = "N")]
    pub max_points: Option<usize>,
    /// How the --max-points subset is chosen.
    #[arg(long, value_enum, default_value_t = SubsampleArg::Stride)]
    pub subsample: SubsampleArg,
    /// Inputs the hyperparameters are optimised on (0: all of the model's inputs).
    #[arg(long, value_name = "N")]
    pub hyper_points: Option<usize>,
    /// Drop samples that repeat the previous sample's pose exactly before fitting.
    #[arg(long)]
    pub dedup: bool,
    /// Resample trajectories to this uniform rate (Hz) before computing the GP's velocity
    /// targets (recordings with irregular time stamps).
    #[arg(long, value_name = "HZ")]
    pub resample: Option<f64>,
    /// Inducing poses of the sparse predictor each condition serves (0: predict with the
    /// exact GP on the --max-points inputs).
    #[arg(long, value_name = "M")]
    pub sparse_inducing: Option<usize>,
    /// Sparse approximation: vfe (Titsias 2009) or fitc (Snelson 2006).
    #[arg(long, value_enum, default_value_t = SparseMethodArg::Vfe)]
    pub sparse_method: SparseMethodArg,
    /// Keep the decision thresholds given (or the built-in defaults) instead of choosing them
    /// by cross-validation on the training set (--calibration-method).
    #[arg(long)]
    pub no_calibrate: bool,
    /// Calibration picks the earliest setting whose Wilson lower bound (one-sided 95 %) of
    /// nomination precision reaches this; if none does, the one with the highest bound.
    #[arg(long, default_value_t = DEFAULT_TARGET_PRECISION, value_name = "P")]
    pub target_precision: f64,
    /// How calibration holds out trajectories and chooses: halves-bound-plateau (each
    /// condition's earlier and later half in id order held out in turn; earliest setting whose
    /// Wilson bound, over it and its grid neighbours, meets --target-precision), halves-accuracy,
    /// leave-one-out (most accurate, then earliest), or 5 blocks in id order (blocked-accuracy,
    /// blocked-bound, blocked-bound-plateau).
    #[arg(long, value_enum, default_value_t = MethodArg::HalvesBoundPlateau, value_name = "M")]
    pub calibration_method: MethodArg,
    #[command(flatten)]
    pub decision: DecisionArgs,
}

/// Decision-rule thresholds (SPEC 6); each overrides the model's value.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct DecisionArgs {
    /// Samples before any rule may fire.
    #[arg(long, value_name = "N")]
    pub warmup: Option<usize>,
    /// Absolute elimination threshold on p_n.
    #[arg(long, value_name = "P")]
    pub theta_elim: Option<f64>,
    /// Window elimination ratio against the best window sum.
    #[arg(long, value_name = "R")]
    pub rho_elim: Option<f64>,
    /// Absolute nomination threshold on max p_n.
    #[arg(long, value_name = "P")]
    pub theta_nom: Option<f64>,
    /// Window nomination ratio of the best to the second-best window sum.
    #[arg(long, value_name = "R")]
    pub rho_nom: Option<f64>,
    /// Window length m in samples.
    #[arg(long, value_name = "N")]
    pub window: Option<usize>,
    /// Exponent on the similarity before normalising (1: the paper's eq. 12).
    #[arg(long, value_name = "S")]
    pub sharpness: Option<f64>,
    /// Revoke a nomination when its probability stays below this for a window (0: never,
    /// the paper's final nominations).
    #[arg(long, value_name = "P")]
    pub revoke_below: Option<f64>,
}

impl DecisionArgs {
    pub fn overrides(&self) -> DecisionOverrides {
        DecisionOverrides {
            warmup: self.warmup,
            theta_elim: self.theta_elim,
            rho_elim: self.rho_elim,
            theta_nom: self.theta_nom,
            rho_nom: self.rho_nom,
            window: self.window,
            sharpness: self.sharpness,
            revoke_below: self.revoke_below,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.overrides() == DecisionOverrides::default()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum KernelArg {
    Paper,
    Product,
    Chordal,
    Auto,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SimilarityArg {
    /// SPEC 6 steps 1-4: Mahalanobis distance over the closest poses (paper eq. 12).
    Paper,
    /// 1 / the smallest closest-pose distance.
    Nearest,
    /// exp(-smallest distance / T), normalised.
    Softmax,
    /// exp(-open-end DTW cost per sample / T), normalised.
    Dtw,
    /// 1 / min over trajectories of (closest-pose distance + weight x velocity difference).
    Kinematic,
    /// kinematic, dtw, nearest or softmax, chosen per model by cross-validation.
    Auto,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MethodArg {
    LeaveOneOut,
    BlockedAccuracy,
    BlockedBound,
    BlockedBoundPlateau,
    HalvesAccuracy,
    HalvesBoundPlateau,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SparseMethodArg {
    Vfe,
    Fitc,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SubsampleArg {
    Stride,
    FarthestPoint,
}

/// Why the options do not make a model.
#[derive(Debug, thiserror::Error)]
pub enum OptionsError {
    #[error(transparent)]
    Decision(#[from] InvalidParam),
    #[error("--temperature {0}: must be finite and > 0")]
    Temperature(f64),
    #[error("--target-precision {0}: must be in (0, 1]")]
    TargetPrecision(f64),
    #[error("{0} {1}: must be finite and >= 0 (lag: > 0)")]
    Positive(&'static str, f64),
}

impl ModelArgs {
    /// The model options these arguments describe. Thresholds given explicitly are the
    /// starting point of calibration (which may replace them) unless `--no-calibrate`.
    pub fn options(&self) -> Result<ModelOptions, OptionsError> {
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return Err(OptionsError::Temperature(self.temperature));
        }
        if !(self.velocity_weight.is_finite() && self.velocity_weight >= 0.0) {
            return Err(OptionsError::Positive(
                "--velocity-weight",
                self.velocity_weight,
            ));
        }
        if !(self.velocity_lag.is_finite() && self.velocity_lag > 0.0) {
            return Err(OptionsError::Positive("--velocity-lag", self.velocity_lag));
        }
        let defaults = ModelOptions::default();
        let zero_is_all = |v: Option<usize>, default: Option<usize>| match v {
            Some(0) => None,
            Some(n) => Some(n),
            None => default,
        };
        let fit = FitOptions {
            kernel: match self.kernel {
                KernelArg::Paper => KernelKind::Paper,
                KernelArg::Product => KernelKind::Product,
                KernelArg::Chordal => KernelKind::Chordal,
                KernelArg::Auto => KernelKind::Auto,
            },
            max_points: zero_is_all(self.max_points, defaults.fit.max_points),
            subsample: match self.subsample {
                SubsampleArg::Stride => Subsample::Stride,
                SubsampleArg::FarthestPoint => Subsample::FarthestPoint,
            },
            hyper_points: zero_is_all(self.hyper_points, defaults.fit.hyper_points),
            dedup: self.dedup,
            resample_hz: self.resample,
            sparse: match (self.sparse_inducing, defaults.fit.sparse) {
                (Some(0), _) | (_, None) => None,
                (inducing, Some(d)) => Some(SparseOptions {
                    method: match self.sparse_method {
                        SparseMethodArg::Vfe => SparseMethod::Vfe,
                        SparseMethodArg::Fitc => SparseMethod::Fitc,
                    },
                    inducing: inducing.unwrap_or(d.inducing),
                    ..d
                }),
            },
            ..defaults.fit
        };
        let t = self.temperature;
        let similarity = match self.similarity {
            SimilarityArg::Paper => Similarity::Paper,
            SimilarityArg::Nearest => Similarity::Nearest,
            SimilarityArg::Softmax => Similarity::Softmax { temperature: t },
            SimilarityArg::Dtw => Similarity::Dtw { temperature: t },
            SimilarityArg::Kinematic => Similarity::Kinematic {
                weight_s: self.velocity_weight,
                lag_s: self.velocity_lag,
            },
            SimilarityArg::Auto => Similarity::Auto,
        };
        if !(self.target_precision > 0.0 && self.target_precision <= 1.0) {
            return Err(OptionsError::TargetPrecision(self.target_precision));
        }
        let decision = DecisionParams::default().with(&self.decision.overrides())?;
        Ok(ModelOptions {
            fit,
            similarity,
            decision,
            calibrate: !self.no_calibrate,
            target_precision: self.target_precision,
            calibration_method: match self.calibration_method {
                MethodArg::LeaveOneOut => CalibrationMethod::LeaveOneOut,
                MethodArg::BlockedAccuracy => CalibrationMethod::BlockedAccuracy,
                MethodArg::BlockedBound => CalibrationMethod::BlockedBound,
                MethodArg::BlockedBoundPlateau => CalibrationMethod::BlockedBoundPlateau,
                MethodArg::HalvesAccuracy => CalibrationMethod::HalvesAccuracy,
                MethodArg::HalvesBoundPlateau => CalibrationMethod::HalvesBoundPlateau,
            },
        })
    }
}
