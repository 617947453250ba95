//! One Gaussian process per handover condition and output (paper section II-C, SPEC 5).
//!
//! A condition's GP maps a pose `x = (q, p)` to the six velocities
//! `[rot x, rot y, rot z, trans x, trans y, trans z]` (per second, SPEC 4), one independent
//! zero-mean GP per output with its own hyperparameters `(sigma_f, l, sigma_n)`.
//!
//! - [`kernel`]: the covariance functions (paper eq. 10 and two positive definite
//!   alternatives) behind the [`Kernel`] trait, value and gradient in log space.
//! - [`gram`]: pairwise features computed once, Gram matrices built in parallel.
//! - [`cholesky`]: faer's `L L^T` with SPEC 5's jitter rule.
//! - [`lml`]: log marginal likelihood and its gradient (Rasmussen & Williams 2006, eqs.
//!   2.30, 5.8-5.9).
//! - [`lbfgsb`]: the bounded quasi-Newton optimiser used to maximise it.
//! - [`subsample`]: stride and farthest-point subsets for large conditions.
//! - [`fit`]: [`FitOptions`], [`fit_condition`], [`fit_conditions`].
//! - [`model`]: the fitted [`ConditionGp`] and its predictions (Rasmussen & Williams eqs.
//!   2.25-2.26: `mean = k*^T alpha`, `var = k(x, x) - v^T v`, `L v = k*`).
//! - [`sparse`]: the served predictor, VFE (Titsias 2009) or FITC (Snelson 2006) from `m`
//!   inducing poses with the exact GP's hyperparameters: `mean = k_u(x)^T w`,
//!   `var = k(x, x) - k_u(x)^T D k_u(x)`, `O(m^2)` per pose instead of `O(n^2)`.

pub mod cholesky;
mod fastmath;
pub mod fit;
pub mod gram;
pub mod kernel;
pub mod lbfgsb;
pub mod lml;
pub mod model;
pub mod sparse;
pub mod subsample;

pub use fit::{FitOptions, fit_condition, fit_conditions, fit_conditions_until};
pub use kernel::{Hyperparameters, Kernel, KernelKind, kernel_value};
pub use model::{ConditionGp, PredictScratch, Prediction};
pub use sparse::{SparseGp, SparseMethod, SparseOptions};
pub use subsample::Subsample;

use crate::geometry::motion::MotionError;

/// Number of GP outputs: three rotational and three translational velocities.
pub const OUTPUTS: usize = 6;

/// Most inputs one GP may condition on: fitting is `O(n^3)` per output, and 5,000 points
/// already take minutes (BENCHMARKS.md).
pub const MAX_POINTS: usize = 5_000;

/// Why a condition's GP could not be fitted or rebuilt.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GpError {
    /// The Gram matrix did not factor even with the largest jitter of SPEC 5.
    #[error(
        "condition {condition:?}, output {output}: Gram matrix not positive definite \
         (pivot {smallest_pivot:e} with the largest jitter {largest_jitter:e})"
    )]
    NotPositiveDefinite {
        condition: String,
        output: usize,
        smallest_pivot: f64,
        largest_jitter: f64,
    },
    /// Velocity targets could not be computed for a trajectory.
    #[error("condition {condition:?}, trajectory {trajectory:?}: {source}")]
    Targets {
        condition: String,
        trajectory: String,
        #[source]
        source: MotionError,
    },
    /// Too few GP inputs to fit anything.
    #[error("condition {condition:?}: {points} GP inputs, at least 2 are needed")]
    TooFewPoints { condition: String, points: usize },
    /// The fit options make no sense.
    #[error("invalid fit options: {reason}")]
    InvalidOptions { reason: String },
    /// A stored model is inconsistent (sizes, non-finite numbers).
    #[error("stored model {condition:?} is inconsistent: {reason}")]
    InvalidModel { condition: String, reason: String },
    /// The fit or rebuild was cancelled ([`crate::cancel`]).
    #[error("cancelled")]
    Cancelled,
}

impl From<crate::cancel::Cancelled> for GpError {
    fn from(_: crate::cancel::Cancelled) -> Self {
        Self::Cancelled
    }
}

#[cfg(test)]
mod tests;
