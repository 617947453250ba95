//! Per-condition similarity of the observed pose to the closest training poses (SPEC 6,
//! steps 2-4), turned into probabilities over the active conditions.
//!
//! - [`Similarity::Paper`]: the paper's inverse Mahalanobis distance (Definition 1, eq. 12):
//!   `d_M = sqrt(d^T K+^-1 d)` with `d_j = d_mag(x, c_j)`, `K_ij = k_n(c_i, c_j)` and
//!   `K+ = V diag(max(lambda, 0) + sn^2) V^T`; `p_n = d_M,n^-1 / sum_i d_M,i^-1`.
//! - [`Similarity::Nearest`]: `p_n ~ 1 / min_j d_j`, the inverse distance to the condition's
//!   single closest training pose.
//! - [`Similarity::Softmax`]: `p_n ~ exp(-min_j d_j / temperature)`, a softmax over the nearest
//!   distances.
//! - [`Similarity::Auto`]: one of `kinematic`, `dtw`, `nearest`, `softmax`, chosen per model
//!   by blocked cross-validation ([`crate::classify::calibrate`]); a fitted model stores the
//!   one chosen.
//! - [`Similarity::Dtw`]: `p_n ~ exp(-c_n / temperature)` with `c_n` the smallest open-end
//!   dynamic-time-warping cost per sample of the observed prefix against the condition's
//!   training trajectories (streaming DTW-1NN; each stream keeps one cost column per training
//!   pose, so it costs `8 x total training poses` bytes per stream and every pose each sample).
//!
//! The Mahalanobis form needs the closest poses' Gram matrix per condition and sample: `K` is
//! only `J x J` (J = trajectories per condition), so it is factored in place with a small
//! Cholesky in caller scratch; only when `K` is indefinite (the `d_mag` kernel is not positive
//! definite in general) does the eigen-clip path run, which allocates.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::geometry::PackedPose;
use crate::gp::{Hyperparameters, KernelKind, kernel_value};

/// Which similarity turns closest-pose distances into probabilities.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Similarity {
    Paper,
    Nearest,
    Softmax {
        temperature: f64,
    },
    Dtw {
        temperature: f64,
    },
    /// Nearest with the velocity: `p_n ~ 1 / min_j (d_j + weight_s |w - w_j|)`, `w` the
    /// observed pose's velocity over the last `lag_s` seconds and `w_j` the training velocity
    /// at the closest pose `c_j`, computed the same way (see [`crate::classify::kinematics`]).
    Kinematic {
        weight_s: f64,
        lag_s: f64,
    },
    /// Chosen per model by calibration among [`crate::classify::calibrate::AUTO_CANDIDATES`];
    /// a classifier given `auto` itself (a model fitted without calibration) uses the
    /// kinematic default.
    Auto,
}

impl Similarity {
    /// The kinematic similarity with its default weight and lag.
    pub const KINEMATIC_DEFAULT: Similarity = Similarity::Kinematic {
        weight_s: 1.0,
        lag_s: 0.1,
    };

    pub fn name(&self) -> &'static str {
        match self {
            Similarity::Paper => "paper",
            Similarity::Nearest => "nearest",
            Similarity::Softmax { .. } => "softmax",
            Similarity::Dtw { .. } => "dtw",
            Similarity::Kinematic { .. } => "kinematic",
            Similarity::Auto => "auto",
        }
    }

    /// The similarity a classifier runs: `auto` unresolved by calibration is the kinematic
    /// default.
    pub fn resolved(self) -> Self {
        match self {
            Similarity::Auto => Self::KINEMATIC_DEFAULT,
            s => s,
        }
    }
}

/// Reusable buffers for [`mahalanobis`]: `J x J` Gram and its factor, one `J` vector.
#[derive(Debug, Clone, Default)]
pub struct MahalanobisScratch {
    /// The Gram matrix, kept so that each factorisation starts from a fresh copy.
    gram: Vec<f64>,
    k: Vec<f64>,
    y: Vec<f64>,
}

/// Relative size of the PSD probe added before factoring `K` itself (see [`mahalanobis`]).
const PSD_PROBE: f64 = 1e-12;

/// `d_M = sqrt(d^T K+^-1 d)` for the distances `d` to the closest poses `closest`.
///
/// `K+ = K + sn^2 I` when `K` is positive semi-definite, detected by factoring
/// `K + 1e-12 mean(diag K) I`; otherwise the eigenvalues are clipped at 0 before `sn^2` is added
/// (exact to that probe's size, ~1e-12 relative).
pub fn mahalanobis(
    d: &[f64],
    closest: &[PackedPose],
    kernel: KernelKind,
    hyper: &Hyperparameters,
    scratch: &mut MahalanobisScratch,
) -> f64 {
    let j = d.len();
    debug_assert_eq!(closest.len(), j);
    let sn2 = hyper.sigma_n * hyper.sigma_n;
    scratch.gram.resize(j * j, 0.0);
    scratch.k.resize(j * j, 0.0);
    scratch.y.resize(j, 0.0);
    let gram = &mut scratch.gram;
    let mut mean_diag = 0.0;
    for a in 0..j {
        for b in 0..=a {
            let v = kernel_value(kernel, hyper, &closest[a], &closest[b]);
            gram[a * j + b] = v;
            gram[b * j + a] = v;
        }
        mean_diag += gram[a * j + a];
    }
    mean_diag /= j as f64;
    let probe = PSD_PROBE * mean_diag.max(f64::MIN_POSITIVE);
    // The PSD probe and the real factorisation each factor a fresh copy of K.
    let k = &mut scratch.k;
    k.copy_from_slice(gram);
    if cholesky_in_place(k, j, probe).is_ok() {
        k.copy_from_slice(gram);
        if cholesky_in_place(k, j, sn2).is_ok() {
            return quad_form_with_factor(k, j, d, &mut scratch.y).sqrt();
        }
    }
    eigen_clipped_quad_form(gram, j, d, sn2).sqrt()
}

#[derive(Debug)]
struct NotPositiveDefinite;

/// Lower Cholesky factor of `K + shift I` in place (row-major, lower triangle). For the tiny
/// `J x J` matrices of the classifier this beats any general routine and allocates nothing.
fn cholesky_in_place(k: &mut [f64], n: usize, shift: f64) -> Result<(), NotPositiveDefinite> {
    for i in 0..n {
        k[i * n + i] += shift;
    }
    for c in 0..n {
        let mut diag = k[c * n + c];
        for m in 0..c {
            diag -= k[c * n + m] * k[c * n + m];
        }
        if diag.is_nan() || diag <= 0.0 {
            return Err(NotPositiveDefinite);
        }
        let l = diag.sqrt();
        k[c * n + c] = l;
        for r in c + 1..n {
            let mut v = k[r * n + c];
            for m in 0..c {
                v -= k[r * n + m] * k[c * n + m];
            }
            k[r * n + c] = v / l;
        }
    }
    Ok(())
}

/// `d^T (L L^T)^-1 d = |L^-1 d|^2` by forward substitution.
fn quad_form_with_factor(l: &[f64], n: usize, d: &[f64], y: &mut [f64]) -> f64 {
    let mut sum = 0.0;
    for r in 0..n {
        let mut v = d[r];
        for m in 0..r {
            v -= l[r * n + m] * y[m];
        }
        y[r] = v / l[r * n + r];
        sum += y[r] * y[r];
    }
    sum
}

/// `d^T V diag(1 / (max(lambda, 0) + sn^2)) V^T d`; the rare, allocating path.
fn eigen_clipped_quad_form(k: &[f64], n: usize, d: &[f64], sn2: f64) -> f64 {
    let m = DMatrix::from_row_slice(n, n, k);
    let eig = m.symmetric_eigen();
    let mut sum = 0.0;
    for (i, &lambda) in eig.eigenvalues.iter().enumerate() {
        let proj: f64 = (0..n).map(|r| eig.eigenvectors[(r, i)] * d[r]).sum();
        sum += proj * proj / (lambda.max(0.0) + sn2);
    }
    sum
}

/// Normalises non-negative scores over the active conditions into probabilities in place. A
/// score of `+inf` (a distance of exactly zero) takes all the mass, shared among such ties.
pub fn normalise(scores: &mut [f64], active: &[bool]) {
    let infinite = (0..scores.len())
        .filter(|&i| active[i] && scores[i].is_infinite())
        .count();
    if infinite > 0 {
        for (i, s) in scores.iter_mut().enumerate() {
            *s = if active[i] && s.is_infinite() {
                1.0 / infinite as f64
            } else {
                0.0
            };
        }
        return;
    }
    let total: f64 = (0..scores.len())
        .filter(|&i| active[i])
        .map(|i| scores[i])
        .sum();
    for (i, s) in scores.iter_mut().enumerate() {
        *s = if !active[i] {
            0.0
        } else if total > 0.0 {
            *s / total
        } else {
            1.0 / active.iter().filter(|a| **a).count() as f64
        };
    }
}
