//! Gram matrices: pairwise [`Features`] computed once, and `K_y = K + sigma_n^2 I` assembled
//! from them for any hyperparameters.
//!
//! Rows are filled in parallel with rayon; only the lower triangle is computed and mirrored
//! (`K` is symmetric). Storage is faer's column-major [`Mat`], so a row of the lower triangle
//! is column `j` from the diagonal down: each rayon task owns one column.

use faer::Mat;
use rayon::prelude::*;

use super::kernel::{Features, Hyperparameters, Kernel};
use crate::geometry::PackedPose;

/// Pairwise features `(u_ij, v_ij)` of a point set, full symmetric `n x n`, column-major.
#[derive(Debug, Clone)]
pub struct PairFeatures {
    pub n: usize,
    pub u: Vec<f64>,
    /// Empty when the kernel has no second feature (paper kernel).
    pub v: Vec<f64>,
}

impl PairFeatures {
    /// Computes the features of every pair once (parallel over columns).
    pub fn new(kernel: &dyn Kernel, xs: &[PackedPose]) -> Self {
        let n = xs.len();
        let two = kernel.n_params() == 4;
        let mut u = vec![0.0; n * n];
        let mut v = if two { vec![0.0; n * n] } else { Vec::new() };
        let fill = |j: usize, col_u: &mut [f64], col_v: Option<&mut [f64]>| {
            let mut col_v = col_v;
            for i in j..n {
                let f = kernel.features(&xs[i], &xs[j]);
                col_u[i] = f.u;
                if let Some(cv) = col_v.as_deref_mut() {
                    cv[i] = f.v;
                }
            }
        };
        if two {
            u.par_chunks_mut(n.max(1))
                .zip(v.par_chunks_mut(n.max(1)))
                .enumerate()
                .for_each(|(j, (cu, cv))| fill(j, cu, Some(cv)));
        } else {
            u.par_chunks_mut(n.max(1))
                .enumerate()
                .for_each(|(j, cu)| fill(j, cu, None));
        }
        mirror(&mut u, n);
        if two {
            mirror(&mut v, n);
        }
        Self { n, u, v }
    }

    #[inline]
    pub fn get(&self, i: usize, j: usize) -> Features {
        let idx = j * self.n + i;
        Features {
            u: self.u[idx],
            v: if self.v.is_empty() { 0.0 } else { self.v[idx] },
        }
    }
}

/// Copies the lower triangle of a column-major `n x n` buffer into the upper one.
fn mirror(a: &mut [f64], n: usize) {
    for j in 0..n {
        for i in j + 1..n {
            a[i * n + j] = a[j * n + i];
        }
    }
}

/// Writes the lower triangle (diagonal included) of `K + diag_add I` into `out`, where
/// `K_ij = sigma_f^2 exp(-(c_u u_ij + c_v v_ij))`. The strict upper triangle is not touched.
pub fn fill_gram_lower(
    kernel: &dyn Kernel,
    h: &Hyperparameters,
    feats: &PairFeatures,
    diag_add: f64,
    out: &mut Mat<f64>,
) {
    let (cu, cv) = kernel.rates(h);
    let sf2 = h.sigma_f * h.sigma_f;
    let n = feats.n;
    assert_eq!(out.nrows(), n, "Gram buffer of the wrong size");
    for j in 0..n {
        let c = out.col_as_slice_mut(j);
        let base = j * n;
        let uu = &feats.u[base..base + n];
        if feats.v.is_empty() {
            for i in j..n {
                c[i] = sf2 * (-cu * uu[i]).exp();
            }
        } else {
            let vv = &feats.v[base..base + n];
            for i in j..n {
                c[i] = sf2 * (-(cu * uu[i] + cv * vv[i])).exp();
            }
        }
        c[j] += diag_add;
    }
}

/// The full symmetric Gram matrix `K + diag_add I` of `xs`, built in parallel (rayon over
/// columns of the lower triangle, then mirrored).
pub fn gram_matrix(
    kernel: &dyn Kernel,
    h: &Hyperparameters,
    xs: &[PackedPose],
    diag_add: f64,
) -> Mat<f64> {
    let n = xs.len();
    let mut k = Mat::<f64>::zeros(n, n);
    if n == 0 {
        return k;
    }
    let mut cols: Vec<Vec<f64>> = (0..n)
        .into_par_iter()
        .map(|j| {
            (j..n)
                .map(|i| kernel.value(h, kernel.features(&xs[i], &xs[j])))
                .collect()
        })
        .collect();
    for (j, col) in cols.iter_mut().enumerate() {
        for (off, value) in col.iter().enumerate() {
            let i = j + off;
            k[(i, j)] = *value;
            k[(j, i)] = *value;
        }
        k[(j, j)] += diag_add;
    }
    k
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::kernel::{KernelKind, kernel_for, kernel_value};

    fn poses(n: usize) -> Vec<PackedPose> {
        (0..n)
            .map(|i| {
                let a = 0.05 * i as f64;
                let (s, c) = (0.5 * a).sin_cos();
                [c, s * 0.6, s * 0.8, 0.0, 0.1 * a, -0.05 * a, 0.02 * a * a]
            })
            .collect()
    }

    #[test]
    fn gram_from_features_equals_direct_gram() {
        let xs = poses(17);
        let h = Hyperparameters {
            sigma_f: 0.8,
            length_rot: 0.3,
            length_pos: 0.2,
            sigma_n: 0.05,
        };
        for kind in [KernelKind::Paper, KernelKind::Product, KernelKind::Chordal] {
            let kernel = kernel_for(kind).unwrap();
            let feats = PairFeatures::new(kernel, &xs);
            let direct = gram_matrix(kernel, &h, &xs, 0.0025);
            let mut lower = Mat::<f64>::zeros(17, 17);
            fill_gram_lower(kernel, &h, &feats, 0.0025, &mut lower);
            for j in 0..17 {
                for i in j..17 {
                    assert!((lower[(i, j)] - direct[(i, j)]).abs() < 1e-15);
                    assert!((direct[(j, i)] - direct[(i, j)]).abs() < 1e-300);
                }
                let off = if j > 0 { j - 1 } else { 1 };
                let expected = kernel_value(kind, &h, &xs[off], &xs[j]);
                assert!((direct[(off, j)] - expected).abs() < 1e-15);
            }
        }
    }
}
