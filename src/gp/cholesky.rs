//! Cholesky factorisation `K = L L^T` (faer) with SPEC 5's jitter rule.
//!
//! The paper's kernel is not positive definite in general, so a Gram matrix may fail to
//! factor. The rule: try `K`; on failure try `K + j I` with `j = mean(diag K) 10^k` for
//! `k = -10, -9, ..., -2`, and keep the first that succeeds. The jitter actually added is
//! recorded with the model. If even `k = -2` fails, the caller gets a [`JitterFailure`] with
//! the failing pivot, never a NaN model.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{
    LltRegularization, cholesky_in_place, cholesky_in_place_scratch,
};
use faer::{Mat, MatRef, Par};

/// Decades tried by the jitter rule, smallest first.
pub const JITTER_EXPONENTS: std::ops::RangeInclusive<i32> = -10..=-2;

/// A successful factorisation: `L` (lower triangle valid, upper zeroed) and the jitter added.
#[derive(Debug, Clone)]
pub struct JitteredFactor {
    pub l: Mat<f64>,
    /// Absolute jitter `j` added to the diagonal (0 when `K` itself factored).
    pub jitter: f64,
    /// `k` of `j = mean(diag K) 10^k`, `None` when no jitter was needed.
    pub exponent: Option<i32>,
}

/// Even the largest jitter left a non-positive pivot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JitterFailure {
    /// The non-positive pivot `K_ii + j - |L_i,0..i|^2` at which faer stopped, with the
    /// largest jitter added.
    pub smallest_pivot: f64,
    /// Index of that pivot.
    pub index: usize,
    /// The largest jitter tried, `mean(diag K) 10^-2`.
    pub largest_jitter: f64,
}

/// Reusable buffers so that repeated factorisations (every optimiser step) do not allocate.
pub struct CholeskyWorkspace {
    pub l: Mat<f64>,
    mem: MemBuffer,
    n: usize,
}

impl std::fmt::Debug for CholeskyWorkspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CholeskyWorkspace")
            .field("n", &self.l_size())
            .finish_non_exhaustive()
    }
}

impl CholeskyWorkspace {
    fn l_size(&self) -> usize {
        self.n
    }

    pub fn new(n: usize) -> Self {
        let req = cholesky_in_place_scratch::<f64>(n, Par::rayon(0), Default::default());
        Self {
            l: Mat::zeros(n, n),
            mem: MemBuffer::new(req),
            n,
        }
    }

    /// Factors `K + jitter I` into `self.l` (only `K`'s lower triangle is read). On failure
    /// returns the index of the failing pivot.
    pub fn factor(&mut self, k: MatRef<'_, f64>, jitter: f64, par: Par) -> Result<(), usize> {
        assert_eq!(k.nrows(), self.n, "workspace built for another size");
        self.l.copy_from_triangular_lower(k);
        for i in 0..self.n {
            self.l[(i, i)] += jitter;
        }
        let stack = MemStack::new(&mut self.mem);
        cholesky_in_place(
            self.l.as_mut(),
            LltRegularization::default(),
            par,
            stack,
            Default::default(),
        )
        .map(|_| ())
        .map_err(|faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index }| index)
    }

    /// The jitter rule of SPEC 5. On success the factor is in `self.l` (its strict upper
    /// triangle holds stale values: read the lower triangle only) and the absolute jitter and
    /// exponent are returned.
    pub fn factor_with_jitter(
        &mut self,
        k: MatRef<'_, f64>,
        par: Par,
    ) -> Result<(f64, Option<i32>), JitterFailure> {
        if self.factor(k, 0.0, par).is_ok() {
            return Ok((0.0, None));
        }
        let mean_diag = mean_diagonal(k);
        let mut last = (0, 0.0);
        for e in JITTER_EXPONENTS {
            let j = mean_diag * 10f64.powi(e);
            match self.factor(k, j, par) {
                Ok(()) => return Ok((j, Some(e))),
                Err(index) => last = (index, j),
            }
        }
        let (index, largest_jitter) = last;
        Err(JitterFailure {
            smallest_pivot: failing_pivot(k, largest_jitter, index),
            index,
            largest_jitter,
        })
    }
}

/// `mean(diag K)`.
pub fn mean_diagonal(k: MatRef<'_, f64>) -> f64 {
    let n = k.nrows();
    if n == 0 {
        return 0.0;
    }
    (0..n).map(|i| k[(i, i)]).sum::<f64>() / n as f64
}

/// Cholesky of `K` (lower triangle read) with the jitter rule; returns an owned factor with
/// a clean upper triangle.
pub fn cholesky_with_jitter(k: MatRef<'_, f64>, par: Par) -> Result<JitteredFactor, JitterFailure> {
    let mut ws = CholeskyWorkspace::new(k.nrows());
    let (jitter, exponent) = ws.factor_with_jitter(k, par)?;
    let mut l = ws.l;
    zero_upper(&mut l);
    Ok(JitteredFactor {
        l,
        jitter,
        exponent,
    })
}

/// Sets the strict upper triangle to zero.
pub fn zero_upper(l: &mut Mat<f64>) {
    let n = l.nrows();
    for j in 1..n {
        for i in 0..j {
            l[(i, j)] = 0.0;
        }
    }
}

/// The pivot at `index` of `K + jitter I`: the leading `index x index` block factors (faer
/// stopped later), so `pivot = K_ii + jitter - |w|^2` with `L_00 w = K_0..i,i`.
fn failing_pivot(k: MatRef<'_, f64>, jitter: f64, index: usize) -> f64 {
    let head = k.submatrix(0, 0, index, index);
    let mut ws = CholeskyWorkspace::new(index);
    if ws.factor(head, jitter, Par::Seq).is_err() {
        return f64::NAN;
    }
    let mut w = Mat::<f64>::from_fn(index, 1, |r, _| k[(index, r)]);
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(
        ws.l.as_ref(),
        w.as_mut(),
        Par::Seq,
    );
    let w2: f64 = (0..index).map(|r| w[(r, 0)] * w[(r, 0)]).sum();
    k[(index, index)] + jitter - w2
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn positive_definite_matrix_needs_no_jitter() {
        let k = Mat::<f64>::from_fn(3, 3, |i, j| if i == j { 2.0 } else { 0.5 });
        let f = cholesky_with_jitter(k.as_ref(), Par::Seq).unwrap();
        assert_eq!(f.exponent, None);
        assert!(f.jitter.abs() < f64::MIN_POSITIVE);
        let rebuilt = &f.l * f.l.transpose();
        for i in 0..3 {
            for j in 0..3 {
                assert!((rebuilt[(i, j)] - k[(i, j)]).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn slightly_indefinite_matrix_gets_the_smallest_sufficient_jitter() {
        // Eigenvalues 2 and -3e-6 (mean diagonal ~1): 1e-6 x 1 is not enough, 1e-5 is.
        let (a, b) = (2.0, -3e-6);
        let k = Mat::<f64>::from_fn(2, 2, |i, j| match (i, j) {
            (0, 0) | (1, 1) => 0.5 * (a + b),
            _ => 0.5 * (a - b),
        });
        let f = cholesky_with_jitter(k.as_ref(), Par::Seq).unwrap();
        assert_eq!(f.exponent, Some(-5));
        assert!(f.jitter > 0.0);
    }

    #[test]
    fn hopeless_matrix_reports_the_failing_pivot() {
        // Eigenvalues 1 and -1: no jitter up to 1e-2 x mean diag can fix it.
        let k = Mat::<f64>::from_fn(2, 2, |i, j| if i == j { 0.0 } else { 1.0 });
        let k = &k + Mat::<f64>::identity(2, 2) * 1e-3;
        let e = cholesky_with_jitter(k.as_ref(), Par::Seq).unwrap_err();
        assert_eq!(e.index, 1);
        assert!(e.smallest_pivot < 0.0);
        // pivot = (1e-3 + j) - 1 / (1e-3 + j) with j = 1e-5.
        let d = 1e-3 + 1e-5;
        assert!((e.smallest_pivot - (d - 1.0 / d)).abs() < 1e-9 * (1.0 / d));
        assert!((e.largest_jitter - 1e-5).abs() < 1e-18);
    }
}
