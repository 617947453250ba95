//! Covariance functions on 6D poses.
//!
//! Every kernel here has the form `k(x, x') = sigma_f^2 exp(-(c_u u + c_v v))`, where
//! `(u, v)` are [`Features`] of the pair that do not depend on the hyperparameters and
//! `(c_u, c_v)` are rates that do. Fitting computes the features once per condition and
//! reuses them for all six outputs and every optimiser step.
//!
//! - [`PaperKernel`], paper eq. (10): `sigma_f^2 exp(-d_mag^2 / (2 l^2))` with
//!   `d_mag = d_arc + |dp|` (SPEC 3); `u = d_mag^2`, `c_u = 1 / (2 l^2)`. Not positive
//!   definite in general (SPEC 5; Feragen et al., CVPR 2015).
//! - [`ProductKernel`]: `sigma_f^2 exp(-d_arc^2 / (2 l_r^2) - |dp|^2 / (2 l_p^2))`, the L2
//!   combination of the two parts.
//! - [`ChordalKernel`]: `sigma_f^2 exp(-(1 - <q, q'>^2) / l_r^2 - |dp|^2 / (2 l_p^2))`; the
//!   rotation term is a Gaussian of the chordal distance on the projective space of
//!   quaternions, positive definite by construction.
//!
//! Log hyperparameters are ordered `[ln sigma_f, ln l, ln sigma_n]` for the paper kernel and
//! `[ln sigma_f, ln l_r, ln l_p, ln sigma_n]` for the other two. Kernel values carry no noise
//! term; `sigma_n^2` is added on the diagonal of the noisy Gram matrix only.

use serde::{Deserialize, Serialize};

use crate::geometry::{PackedPose, d_arc_raw};

/// Which covariance function a model uses.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum KernelKind {
    /// Paper eq. (10), `exp(-d_mag^2 / (2 l^2))`.
    Paper,
    /// `exp(-d_arc^2 / (2 l_r^2) - |dp|^2 / (2 l_p^2))`.
    Product,
    /// `exp(-(1 - <q, q'>^2) / l_r^2 - |dp|^2 / (2 l_p^2))`.
    Chordal,
    /// Fit option only: `paper` where its Gram matrices factor within the jitter rule,
    /// else `product`, else `chordal` (always positive definite). Never stored in a fitted model.
    Auto,
}

impl KernelKind {
    /// The name used in files, options and reports.
    pub fn name(self) -> &'static str {
        match self {
            KernelKind::Paper => "paper",
            KernelKind::Product => "product",
            KernelKind::Chordal => "chordal",
            KernelKind::Auto => "auto",
        }
    }
}

/// Hyperparameters of one output's GP. For the paper kernel `length_rot == length_pos`
/// (one length scale, in the mixed unit of `d_mag`: radians of half-angle plus metres).
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct Hyperparameters {
    pub sigma_f: f64,
    pub length_rot: f64,
    pub length_pos: f64,
    pub sigma_n: f64,
}

/// Hyperparameter-free features `(u, v)` of a pose pair.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Features {
    pub u: f64,
    pub v: f64,
}

/// One covariance function: features of a pair, rates from hyperparameters, and the mapping
/// to and from the log-parameter vector used by the optimiser.
pub trait Kernel: Send + Sync {
    /// The tag stored in a fitted model.
    fn kind(&self) -> KernelKind;
    /// Hyperparameter-free features of the pair `(a, b)`.
    fn features(&self, a: &PackedPose, b: &PackedPose) -> Features;
    /// `(c_u, c_v)` such that `k = sigma_f^2 exp(-(c_u u + c_v v))`.
    fn rates(&self, h: &Hyperparameters) -> (f64, f64);
    /// Number of log hyperparameters, `sigma_f` and `sigma_n` included.
    fn n_params(&self) -> usize;
    /// Log-parameter vector of `h` (length [`Kernel::n_params`]).
    fn log_params(&self, h: &Hyperparameters) -> Vec<f64>;
    /// Inverse of [`Kernel::log_params`].
    fn hyper_from_log(&self, theta: &[f64]) -> Hyperparameters;

    /// `k(a, b)` without noise.
    fn value(&self, h: &Hyperparameters, f: Features) -> f64 {
        let (cu, cv) = self.rates(h);
        h.sigma_f * h.sigma_f * (-(cu * f.u + cv * f.v)).exp()
    }

    /// `k` and its gradient with respect to the covariance's log hyperparameters (all but
    /// `ln sigma_n`, whose derivative only touches the diagonal), written into `grad`.
    fn value_and_gradient(&self, h: &Hyperparameters, f: Features, grad: &mut [f64]) -> f64 {
        let (cu, cv) = self.rates(h);
        let k = h.sigma_f * h.sigma_f * (-(cu * f.u + cv * f.v)).exp();
        // d/d ln sigma_f = 2 k; each rate scales as l^-2, so d/d ln l = 2 c u k.
        grad[0] = 2.0 * k;
        grad[1] = 2.0 * cu * f.u * k;
        if self.n_params() == 4 {
            grad[2] = 2.0 * cv * f.v * k;
        }
        k
    }
}

/// Paper eq. (10).
#[derive(Clone, Copy, Debug, Default)]
pub struct PaperKernel;

/// The L2 combination of rotation and translation distances.
#[derive(Clone, Copy, Debug, Default)]
pub struct ProductKernel;

/// Chordal rotation term times a Gaussian in position.
#[derive(Clone, Copy, Debug, Default)]
pub struct ChordalKernel;

#[inline]
fn dp2(a: &PackedPose, b: &PackedPose) -> f64 {
    let (dx, dy, dz) = (a[4] - b[4], a[5] - b[5], a[6] - b[6]);
    dx * dx + dy * dy + dz * dz
}

#[inline]
fn quat_dot(a: &PackedPose, b: &PackedPose) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
}

#[inline]
fn arc(a: &PackedPose, b: &PackedPose) -> f64 {
    d_arc_raw([a[0], a[1], a[2], a[3]], [b[0], b[1], b[2], b[3]])
}

fn four_from_log(theta: &[f64]) -> Hyperparameters {
    Hyperparameters {
        sigma_f: theta[0].exp(),
        length_rot: theta[1].exp(),
        length_pos: theta[2].exp(),
        sigma_n: theta[3].exp(),
    }
}

fn four_to_log(h: &Hyperparameters) -> Vec<f64> {
    vec![
        h.sigma_f.ln(),
        h.length_rot.ln(),
        h.length_pos.ln(),
        h.sigma_n.ln(),
    ]
}

impl Kernel for PaperKernel {
    fn kind(&self) -> KernelKind {
        KernelKind::Paper
    }
    #[inline]
    fn features(&self, a: &PackedPose, b: &PackedPose) -> Features {
        let d = arc(a, b) + dp2(a, b).sqrt();
        Features { u: d * d, v: 0.0 }
    }
    fn rates(&self, h: &Hyperparameters) -> (f64, f64) {
        (0.5 / (h.length_rot * h.length_rot), 0.0)
    }
    fn n_params(&self) -> usize {
        3
    }
    fn log_params(&self, h: &Hyperparameters) -> Vec<f64> {
        vec![h.sigma_f.ln(), h.length_rot.ln(), h.sigma_n.ln()]
    }
    fn hyper_from_log(&self, theta: &[f64]) -> Hyperparameters {
        let l = theta[1].exp();
        Hyperparameters {
            sigma_f: theta[0].exp(),
            length_rot: l,
            length_pos: l,
            sigma_n: theta[2].exp(),
        }
    }
}

impl Kernel for ProductKernel {
    fn kind(&self) -> KernelKind {
        KernelKind::Product
    }
    #[inline]
    fn features(&self, a: &PackedPose, b: &PackedPose) -> Features {
        let d = arc(a, b);
        Features {
            u: d * d,
            v: dp2(a, b),
        }
    }
    fn rates(&self, h: &Hyperparameters) -> (f64, f64) {
        (
            0.5 / (h.length_rot * h.length_rot),
            0.5 / (h.length_pos * h.length_pos),
        )
    }
    fn n_params(&self) -> usize {
        4
    }
    fn log_params(&self, h: &Hyperparameters) -> Vec<f64> {
        four_to_log(h)
    }
    fn hyper_from_log(&self, theta: &[f64]) -> Hyperparameters {
        four_from_log(theta)
    }
}

impl Kernel for ChordalKernel {
    fn kind(&self) -> KernelKind {
        KernelKind::Chordal
    }
    #[inline]
    fn features(&self, a: &PackedPose, b: &PackedPose) -> Features {
        let c = quat_dot(a, b);
        Features {
            u: (1.0 - c * c).max(0.0),
            v: dp2(a, b),
        }
    }
    fn rates(&self, h: &Hyperparameters) -> (f64, f64) {
        (
            1.0 / (h.length_rot * h.length_rot),
            0.5 / (h.length_pos * h.length_pos),
        )
    }
    fn n_params(&self) -> usize {
        4
    }
    fn log_params(&self, h: &Hyperparameters) -> Vec<f64> {
        four_to_log(h)
    }
    fn hyper_from_log(&self, theta: &[f64]) -> Hyperparameters {
        four_from_log(theta)
    }
}

/// The kernel object behind a concrete [`KernelKind`]; `None` for [`KernelKind::Auto`],
/// which is a fitting strategy, not a covariance function.
pub fn kernel_for(kind: KernelKind) -> Option<&'static dyn Kernel> {
    match kind {
        KernelKind::Paper => Some(&PaperKernel),
        KernelKind::Product => Some(&ProductKernel),
        KernelKind::Chordal => Some(&ChordalKernel),
        KernelKind::Auto => None,
    }
}

/// `k(a, b)` without the noise term. [`KernelKind::Auto`] is evaluated as `paper`.
pub fn kernel_value(kind: KernelKind, h: &Hyperparameters, a: &PackedPose, b: &PackedPose) -> f64 {
    let kernel = kernel_for(kind).unwrap_or(&PaperKernel);
    kernel.value(h, kernel.features(a, b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::d_mag_packed;
    use approx::assert_relative_eq;

    const A: PackedPose = [0.9, 0.3, -0.2, 0.24, 0.1, 0.2, 0.3];
    const B: PackedPose = [0.7, 0.5, -0.1, 0.5, 0.3, -0.1, 0.25];

    fn norm(mut p: PackedPose) -> PackedPose {
        let n = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2] + p[3] * p[3]).sqrt();
        for x in &mut p[..4] {
            *x /= n;
        }
        p
    }

    fn hyper() -> Hyperparameters {
        Hyperparameters {
            sigma_f: 0.7,
            length_rot: 0.4,
            length_pos: 0.25,
            sigma_n: 0.1,
        }
    }

    #[test]
    fn paper_kernel_is_the_gaussian_of_d_mag() {
        let (a, b) = (norm(A), norm(B));
        let h = Hyperparameters {
            length_pos: 0.4,
            ..hyper()
        };
        let d = d_mag_packed(&a, &b);
        let expected = 0.49 * (-d * d / (2.0 * 0.16)).exp();
        assert_relative_eq!(
            kernel_value(KernelKind::Paper, &h, &a, &b),
            expected,
            max_relative = 1e-14
        );
        assert_relative_eq!(kernel_value(KernelKind::Paper, &h, &a, &a), 0.49);
    }

    #[test]
    fn kernels_are_invariant_under_quaternion_sign() {
        let (a, b) = (norm(A), norm(B));
        let mut nb = b;
        for x in &mut nb[..4] {
            *x = -*x;
        }
        for kind in [KernelKind::Paper, KernelKind::Product, KernelKind::Chordal] {
            let k1 = kernel_value(kind, &hyper(), &a, &b);
            let k2 = kernel_value(kind, &hyper(), &a, &nb);
            assert_relative_eq!(k1, k2, max_relative = 1e-12);
        }
    }

    #[test]
    fn gradients_match_finite_differences_in_log_space() {
        let (a, b) = (norm(A), norm(B));
        for kind in [KernelKind::Paper, KernelKind::Product, KernelKind::Chordal] {
            let kernel = kernel_for(kind).unwrap();
            let theta = kernel.log_params(&hyper());
            let f = kernel.features(&a, &b);
            let mut grad = [0.0; 3];
            kernel.value_and_gradient(&kernel.hyper_from_log(&theta), f, &mut grad);
            for p in 0..kernel.n_params() - 1 {
                let eps = 1e-6;
                let mut hi = theta.clone();
                let mut lo = theta.clone();
                hi[p] += eps;
                lo[p] -= eps;
                let fd = (kernel.value(&kernel.hyper_from_log(&hi), f)
                    - kernel.value(&kernel.hyper_from_log(&lo), f))
                    / (2.0 * eps);
                assert_relative_eq!(grad[p], fd, max_relative = 1e-7, epsilon = 1e-12);
            }
        }
    }
}
