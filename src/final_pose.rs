//! The final hand pose predicted from the motion observed so far.
//!
//! The GP rollout ([`crate::predict`]) integrates the nominated condition's velocity field
//! from the current pose (SPEC 4); it gives the predicted *trajectory*, but its endpoint drifts:
//! every step's velocity error adds up, and the rollout cannot know where this particular
//! repetition will stop. The *final pose* the service reports comes from this module instead:
//! a per-condition linear regression from what has been observed to where the hand ends.
//!
//! # Method
//! For a condition with training trajectories `j = 1..J` (poses `x_j(k)`, times `t_j(k)`,
//! final pose `x_j(T_j)`):
//! - **Phase**, exactly as the classifier estimates it at run time (SPEC 6):
//!   `phi = mean_i(idx_i / (T_i - 1))` over the closest poses `idx_i` of the other training
//!   trajectories `i != j` (leave one out, so training phases are as noisy as live ones).
//! - **Features** at sample `k`, one block per output:
//!   - position: `[p(k), p(0), v_trans(k), t(k) - t(0)]` (10 numbers);
//!   - rotation: `[log(qbar^-1 q(k)), log(qbar^-1 q(0)), v_rot(k), t(k) - t(0)]`, with `qbar`
//!     the condition's mean final orientation and `log` the rotation vector (radians);
//!
//!   `v` is the backward-difference velocity over [`DEFAULT_LAG_S`] seconds of
//!   [`crate::classify::kinematics`] (the same rule on training data and on a live stream).
//! - **Targets**: the final position `p(T)` and the final rotation vector `log(qbar^-1 q(T))`,
//!   or their offsets from the current pose (`p(T) - p(k)`, `log(qbar^-1 q(T)) - log(qbar^-1
//!   q(k))`), whichever validates better per bin: the offset shrinks towards "the hand stays"
//!   rather than towards the mean final pose, which wins late in the motion.
//! - **Phase bins** `phi_b = b / (B - 1)`, `B =` [`PHASE_BINS`]: bin `b` takes every sample
//!   (a stride of about `T / 200`) whose phase is within `1 / (B - 1)` of `phi_b`, and fits a
//!   ridge regression on standardised features,
//!   `beta = (X^T X + lambda n I)^-1 X^T Y` (`X`, `Y` centred). `lambda` is chosen per bin by
//!   leave-one-*trajectory*-out cross-validation from [`LAMBDAS`], or `intercept only` (the
//!   condition's mean final pose, the prediction that scores about the final-pose spread) when
//!   that validates better. The leave-one-out RMS error is kept as the prediction's
//!   uncertainty ([`FinalPose::position_rmse_m`]).
//!
//!   The model file stores the coefficients ([`FEATURES`] per output), so changing the features
//!   changes the file format.
//! - **Run time**: the two bins around the live phase are evaluated and blended linearly in
//!   phase: two `3 x 10` products per block, no allocation.
//!
//! Why it beats both the mean final pose and the rollout (RESULTS.md): the start pose, the
//! current pose and velocity, the elapsed time and the phase together say how far and in which direction this
//! repetition is heading (for a minimum-jerk reach half way through, the velocity points
//! along `p(T) - p(0)` and the elapsed time sets its length); the regression learns that
//! relation per phase from the condition's own repetitions. What it cannot know (on the
//! synthetic set: the duration, the via point's offset, tracker noise on the velocity) stays
//! in its error, about 2 cm half way through a reach.

use nalgebra::{Quaternion, SMatrix, SVector, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::classify::TrajectoryIndex;
use crate::classify::kinematics::{History, trajectory_velocities};
use crate::geometry::{PackedPose, mean_orientation};

/// Features per output block.
pub const FEATURES: usize = 10;
/// Number of phase bins over `[0, 1]`.
pub const PHASE_BINS: usize = 21;
/// Lag of the backward-difference velocity, seconds.
pub const DEFAULT_LAG_S: f64 = 0.1;
/// Ridge penalties tried (on standardised features, per sample).
pub const LAMBDAS: [f64; 8] = [1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0];
/// Samples per training trajectory used for fitting (at most).
const SAMPLES_PER_TRAJECTORY: usize = 200;

type Mat = SMatrix<f64, FEATURES, FEATURES>;
type Vecf = SVector<f64, FEATURES>;
type Cross = SMatrix<f64, FEATURES, 3>;

/// What has been observed of a stream when the final pose is predicted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observed {
    /// First pose of the stream, `[w, x, y, z, px, py, pz]`.
    pub start: PackedPose,
    /// Latest pose.
    pub current: PackedPose,
    /// Backward-difference velocity of the latest pose over `lag_s` (half-angle rotation
    /// first, then translation; [`crate::classify::kinematics::velocity`]).
    pub velocity: [f64; 6],
    /// Seconds since the first pose.
    pub elapsed_s: f64,
    /// Phase of the nominated condition (SPEC 6).
    pub phase: f64,
}

/// A predicted final pose with the leave-one-out error of its estimator at that phase.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FinalPose {
    pub position: [f64; 3],
    pub orientation: [f64; 4],
    /// Leave-one-trajectory-out RMS position error on the training set, metres.
    pub position_rmse_m: f64,
    /// Leave-one-trajectory-out RMS rotation error on the training set, degrees.
    pub rotation_rmse_deg: f64,
}

/// A ridge regression from standardised features to 3 outputs:
/// `y = [x[0..3] if relative] + y_mean + beta^T ((x - x_mean) / x_scale)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ridge {
    pub x_mean: [f64; FEATURES],
    pub x_scale: [f64; FEATURES],
    pub y_mean: [f64; 3],
    /// `beta[o][f]`: coefficient of feature `f` for output `o`.
    pub beta: [[f64; FEATURES]; 3],
    /// The chosen penalty; `None`: intercept only (`beta = 0`).
    pub lambda: Option<f64>,
    /// The regression predicts the offset of the target from the current pose (features
    /// 0-2), added back: `y = x[0..3] + ...`. Chosen by the same cross-validation; it shrinks
    /// towards "the hand stays" instead of towards the mean final pose, which wins late in
    /// the motion.
    #[serde(default)]
    pub relative: bool,
    /// Leave-one-trajectory-out RMS of `|y_hat - y|` at the chosen penalty.
    pub loo_rmse: f64,
    /// Training trajectories with samples in this bin.
    pub trajectories: usize,
}

impl Ridge {
    fn predict(&self, x: &[f64; FEATURES]) -> [f64; 3] {
        let mut y = self.y_mean;
        for (o, yo) in y.iter_mut().enumerate() {
            if self.relative {
                *yo += x[o];
            }
            for f in 0..FEATURES {
                *yo += self.beta[o][f] * (x[f] - self.x_mean[f]) / self.x_scale[f];
            }
        }
        y
    }
}

/// The two regressions of one phase bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhaseBin {
    pub phase: f64,
    pub position: Ridge,
    pub rotation: Ridge,
}

/// Per-condition final-pose estimator (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FinalPoseEstimator {
    /// Lag of the velocity features, seconds.
    pub lag_s: f64,
    /// `qbar`, the mean final orientation `[w, x, y, z]` the rotation vectors are taken from.
    pub reference: [f64; 4],
    /// [`PHASE_BINS`] bins, phases `0, 1 / (B - 1), ..., 1`.
    pub bins: Vec<PhaseBin>,
}

fn quat(a: &PackedPose) -> UnitQuaternion<f64> {
    UnitQuaternion::new_normalize(Quaternion::new(a[0], a[1], a[2], a[3]))
}

/// Rotation vector of `reference^-1 q` (radians, body frame of the reference).
fn log_from(reference: &UnitQuaternion<f64>, q: &UnitQuaternion<f64>) -> [f64; 3] {
    (reference.inverse() * q).scaled_axis().into()
}

fn position_features(
    start: &PackedPose,
    current: &PackedPose,
    v: &[f64; 6],
    elapsed: f64,
) -> [f64; FEATURES] {
    [
        current[4], current[5], current[6], start[4], start[5], start[6], v[3], v[4], v[5], elapsed,
    ]
}

fn rotation_features(
    reference: &UnitQuaternion<f64>,
    start: &PackedPose,
    current: &PackedPose,
    v: &[f64; 6],
    elapsed: f64,
) -> [f64; FEATURES] {
    let c = log_from(reference, &quat(current));
    let s = log_from(reference, &quat(start));
    [
        c[0], c[1], c[2], s[0], s[1], s[2], v[0], v[1], v[2], elapsed,
    ]
}

/// One training row: trajectory, features and target.
#[derive(Debug, Clone, Copy)]
struct Row {
    group: usize,
    x: [f64; FEATURES],
    y: [f64; 3],
}

/// Sufficient statistics of a set of standardised rows.
#[derive(Debug, Clone, Copy)]
struct Stats {
    n: f64,
    sx: Vecf,
    sy: Vector3<f64>,
    sxx: Mat,
    sxy: Cross,
    syy: f64,
}

impl Stats {
    fn zero() -> Self {
        Self {
            n: 0.0,
            sx: Vecf::zeros(),
            sy: Vector3::zeros(),
            sxx: Mat::zeros(),
            sxy: Cross::zeros(),
            syy: 0.0,
        }
    }

    fn add(&mut self, x: &Vecf, y: &Vector3<f64>) {
        self.n += 1.0;
        self.sx += x;
        self.sy += y;
        self.sxx += x * x.transpose();
        self.sxy += x * y.transpose();
        self.syy += y.norm_squared();
    }

    fn minus(&self, o: &Self) -> Self {
        Self {
            n: self.n - o.n,
            sx: self.sx - o.sx,
            sy: self.sy - o.sy,
            sxx: self.sxx - o.sxx,
            sxy: self.sxy - o.sxy,
            syy: self.syy - o.syy,
        }
    }

    /// `(x_mean, y_mean, beta)` for penalty `lambda` (`None`: intercept only).
    fn solve(&self, lambda: Option<f64>) -> Option<(Vecf, Vector3<f64>, Cross)> {
        if self.n < 1.0 {
            return None;
        }
        let mx = self.sx / self.n;
        let my = self.sy / self.n;
        let Some(lambda) = lambda else {
            return Some((mx, my, Cross::zeros()));
        };
        let a = self.sxx - mx * self.sx.transpose() + Mat::identity() * (lambda * self.n);
        let b = self.sxy - mx * self.sy.transpose();
        let beta = a.cholesky()?.solve(&b);
        Some((mx, my, beta))
    }
}

/// Fits one bin's ridge regression, absolute or relative to the current pose, whichever
/// validates better; `None` with fewer than 2 trajectories.
fn fit_ridge(rows: &[Row], groups: usize) -> Option<Ridge> {
    let relative: Vec<Row> = rows
        .iter()
        .map(|r| Row {
            y: std::array::from_fn(|o| r.y[o] - r.x[o]),
            ..*r
        })
        .collect();
    match (
        fit_target(rows, groups, false),
        fit_target(&relative, groups, true),
    ) {
        (Some(a), Some(b)) => Some(if b.loo_rmse < a.loo_rmse { b } else { a }),
        (a, b) => a.or(b),
    }
}

/// Ridge regression of `rows` with the penalty chosen by leave-one-trajectory-out.
fn fit_target(rows: &[Row], groups: usize, relative: bool) -> Option<Ridge> {
    let present: Vec<usize> = (0..groups)
        .filter(|g| rows.iter().any(|r| r.group == *g))
        .collect();
    if present.len() < 2 {
        return None;
    }
    let n = rows.len() as f64;
    let mut x_mean = [0.0; FEATURES];
    let mut x_scale = [0.0; FEATURES];
    for f in 0..FEATURES {
        x_mean[f] = rows.iter().map(|r| r.x[f]).sum::<f64>() / n;
        let var = rows
            .iter()
            .map(|r| (r.x[f] - x_mean[f]).powi(2))
            .sum::<f64>()
            / n;
        x_scale[f] = if var.sqrt() > 1e-12 { var.sqrt() } else { 1.0 };
    }
    let standard = |r: &Row| Vecf::from_fn(|f, _| (r.x[f] - x_mean[f]) / x_scale[f]);
    let mut total = Stats::zero();
    let mut by_group = vec![Stats::zero(); groups];
    for r in rows {
        let (x, y) = (standard(r), Vector3::from(r.y));
        total.add(&x, &y);
        by_group[r.group].add(&x, &y);
    }
    // Leave one trajectory out: fit on the others, score the held-out trajectory's rows.
    let candidates = std::iter::once(None).chain(LAMBDAS.iter().map(|l| Some(*l)));
    let mut best: Option<(f64, Option<f64>)> = None;
    for lambda in candidates {
        let mut sq = 0.0;
        let mut ok = true;
        for &g in &present {
            let Some((mx, my, beta)) = total.minus(&by_group[g]).solve(lambda) else {
                ok = false;
                break;
            };
            for r in rows.iter().filter(|r| r.group == g) {
                let pred = my + beta.transpose() * (standard(r) - mx);
                sq += (pred - Vector3::from(r.y)).norm_squared();
            }
        }
        if !ok {
            continue;
        }
        let mse = sq / n;
        if best.is_none_or(|(b, _)| mse < b) {
            best = Some((mse, lambda));
        }
    }
    let (mse, lambda) = best?;
    let (mx, my, beta) = total.solve(lambda)?;
    // Fold the (zero, up to round-off) standardised mean into the intercept.
    let y_mean = my - beta.transpose() * mx;
    Some(Ridge {
        x_mean,
        x_scale,
        y_mean: y_mean.into(),
        beta: std::array::from_fn(|o| std::array::from_fn(|f| beta[(f, o)])),
        lambda,
        relative,
        loo_rmse: mse.sqrt(),
        trajectories: present.len(),
    })
}

/// The intercept-only regression predicting `y`.
fn constant(y: [f64; 3], rmse: f64, trajectories: usize) -> Ridge {
    Ridge {
        x_mean: [0.0; FEATURES],
        x_scale: [1.0; FEATURES],
        y_mean: y,
        beta: [[0.0; FEATURES]; 3],
        lambda: None,
        relative: false,
        loo_rmse: rmse,
        trajectories,
    }
}

impl FinalPoseEstimator {
    /// Fits the estimator on one condition's training trajectories (packed poses, sign
    /// continuous, and their times). `None` with fewer than 2 trajectories.
    pub fn fit(trajectories: &[Vec<PackedPose>], times: &[Vec<f64>], lag_s: f64) -> Option<Self> {
        let groups = trajectories.len();
        if groups < 2 || times.len() != groups || trajectories.iter().any(|t| t.len() < 2) {
            return None;
        }
        let finals: Vec<UnitQuaternion<f64>> =
            trajectories.iter().map(|t| quat(&t[t.len() - 1])).collect();
        let reference = mean_orientation(finals.iter());
        let indexes: Vec<TrajectoryIndex> = trajectories
            .iter()
            .map(|t| TrajectoryIndex::new(t.clone()))
            .collect();
        let spacing = 1.0 / (PHASE_BINS - 1) as f64;
        let mut position_rows: Vec<Vec<Row>> = vec![Vec::new(); PHASE_BINS];
        let mut rotation_rows: Vec<Vec<Row>> = vec![Vec::new(); PHASE_BINS];
        for (j, (poses, t)) in trajectories.iter().zip(times).enumerate() {
            let velocities = trajectory_velocities(poses, t, lag_s);
            let last = poses[poses.len() - 1];
            let y_position = [last[4], last[5], last[6]];
            let y_rotation = log_from(&reference, &finals[j]);
            let stride = poses.len().div_ceil(SAMPLES_PER_TRAJECTORY).max(1);
            let mut hints = vec![0; groups];
            let mut ks: Vec<usize> = (0..poses.len()).step_by(stride).collect();
            if ks.last() != Some(&(poses.len() - 1)) {
                ks.push(poses.len() - 1);
            }
            for k in ks {
                let mut sum = 0.0;
                for (i, index) in indexes.iter().enumerate() {
                    if i == j {
                        continue;
                    }
                    let c = index.closest(&poses[k], hints[i]);
                    hints[i] = c.index;
                    sum += c.index as f64 / (index.len().max(2) - 1) as f64;
                }
                let phase = sum / (groups - 1) as f64;
                let elapsed = t[k] - t[0];
                let xp = position_features(&poses[0], &poses[k], &velocities[k], elapsed);
                let xr =
                    rotation_features(&reference, &poses[0], &poses[k], &velocities[k], elapsed);
                for b in 0..PHASE_BINS {
                    if (phase - b as f64 * spacing).abs() <= spacing {
                        position_rows[b].push(Row {
                            group: j,
                            x: xp,
                            y: y_position,
                        });
                        rotation_rows[b].push(Row {
                            group: j,
                            x: xr,
                            y: y_rotation,
                        });
                    }
                }
            }
        }
        // Fallback of a bin without enough data: the mean final pose, with the RMS distance
        // of the training final poses to it as its error.
        let mean_of = |ys: &[[f64; 3]]| -> ([f64; 3], f64) {
            let n = ys.len() as f64;
            let m: [f64; 3] = std::array::from_fn(|a| ys.iter().map(|y| y[a]).sum::<f64>() / n);
            let sq = ys
                .iter()
                .map(|y| (0..3).map(|a| (y[a] - m[a]).powi(2)).sum::<f64>())
                .sum::<f64>();
            (m, (sq / n).sqrt())
        };
        let final_positions: Vec<[f64; 3]> = trajectories
            .iter()
            .map(|t| {
                let l = t[t.len() - 1];
                [l[4], l[5], l[6]]
            })
            .collect();
        let final_rotations: Vec<[f64; 3]> =
            finals.iter().map(|q| log_from(&reference, q)).collect();
        let (mean_position, position_rms) = mean_of(&final_positions);
        let (mean_rotation, rotation_rms) = mean_of(&final_rotations);
        let bins = (0..PHASE_BINS)
            .map(|b| PhaseBin {
                phase: b as f64 * spacing,
                position: fit_ridge(&position_rows[b], groups)
                    .unwrap_or_else(|| constant(mean_position, position_rms, 0)),
                rotation: fit_ridge(&rotation_rows[b], groups)
                    .unwrap_or_else(|| constant(mean_rotation, rotation_rms, 0)),
            })
            .collect();
        let r = reference.quaternion();
        Some(Self {
            lag_s,
            reference: [r.w, r.i, r.j, r.k],
            bins,
        })
    }

    /// The predicted final pose. Allocates nothing.
    pub fn predict(&self, observed: &Observed) -> FinalPose {
        let reference = quat(&[
            self.reference[0],
            self.reference[1],
            self.reference[2],
            self.reference[3],
            0.0,
            0.0,
            0.0,
        ]);
        let last = self.bins.len().saturating_sub(1);
        let at = observed.phase.clamp(0.0, 1.0) * last as f64;
        let b0 = (at.floor() as usize).min(last);
        let b1 = (b0 + 1).min(last);
        let w = if b1 == b0 { 0.0 } else { at - b0 as f64 };
        let o = observed;
        let xp = position_features(&o.start, &o.current, &o.velocity, o.elapsed_s);
        let xr = rotation_features(&reference, &o.start, &o.current, &o.velocity, o.elapsed_s);
        let blend = |a: [f64; 3], b: [f64; 3]| -> [f64; 3] {
            std::array::from_fn(|i| (1.0 - w) * a[i] + w * b[i])
        };
        let (lo, hi) = (&self.bins[b0], &self.bins[b1]);
        let position = blend(lo.position.predict(&xp), hi.position.predict(&xp));
        let rotation = blend(lo.rotation.predict(&xr), hi.rotation.predict(&xr));
        let q = reference * UnitQuaternion::from_scaled_axis(Vector3::from(rotation));
        let q = q.quaternion();
        FinalPose {
            position,
            orientation: [q.w, q.i, q.j, q.k],
            position_rmse_m: (1.0 - w) * lo.position.loo_rmse + w * hi.position.loo_rmse,
            rotation_rmse_deg: ((1.0 - w) * lo.rotation.loo_rmse + w * hi.rotation.loo_rmse)
                .to_degrees(),
        }
    }
}

/// What a live stream keeps for [`Observed`]: its first pose and time and a ring of recent
/// samples for the velocity. Allocates only in [`Observer::new`].
#[derive(Debug, Clone)]
pub struct Observer {
    lag_s: f64,
    start: Option<(PackedPose, f64)>,
    last: Option<(PackedPose, f64)>,
    velocity: [f64; 6],
    history: History,
}

impl Observer {
    pub fn new(lag_s: f64) -> Self {
        Self {
            lag_s,
            start: None,
            last: None,
            velocity: [0.0; 6],
            history: History::default(),
        }
    }

    /// Records one sample of the stream.
    pub fn push(&mut self, pose: &PackedPose, t: f64) {
        self.start.get_or_insert((*pose, t));
        self.last = Some((*pose, t));
        self.velocity = self.history.push(pose, t, self.lag_s);
    }

    /// Starts a new trajectory.
    pub fn reset(&mut self) {
        self.start = None;
        self.last = None;
        self.velocity = [0.0; 6];
        self.history.clear();
    }

    /// The observation at `phase`; `None` before the first sample.
    pub fn observed(&self, phase: f64) -> Option<Observed> {
        let ((start, t0), (current, t)) = (self.start?, self.last?);
        Some(Observed {
            start,
            current,
            velocity: self.velocity,
            elapsed_s: t - t0,
            phase,
        })
    }
}

/// The observation after sample `k` of a recorded trajectory, as an [`Observer`] fed samples
/// `0..=k` gives it (`velocities` from [`trajectory_velocities`] with the same lag).
pub fn observed_at(
    poses: &[PackedPose],
    t: &[f64],
    velocities: &[[f64; 6]],
    k: usize,
    phase: f64,
) -> Observed {
    Observed {
        start: poses[0],
        current: poses[k],
        velocity: velocities[k],
        elapsed_s: t[k] - t[0],
        phase,
    }
}

#[cfg(test)]
mod tests;
