//! Trajectory prediction after nomination: roll the nominated condition's GP out from the
//! current pose (SPEC 4 rollout step, SPEC 6 horizon).
//!
//! `q_k+1 = Pi_qk(v_rot dt)`, `p_k+1 = p_k + v_trans dt` with `v` the GP's predictive mean at
//! the current rolled-out pose and `dt` the condition's median sample period. Each predicted
//! pose carries the predictive standard deviation of the six velocities at the pose it was
//! reached from (latent, i.e. without `sigma_n`).
//!
//! [`predict_into`] is the one prediction the service serves and the evaluation measures:
//! the rollout, then the predicted final hand pose, the condition's final-pose regression on
//! the observed motion ([`crate::final_pose`]) where the model has one, else the rollout's
//! last pose.
//!
//! Cost per step: with the sparse predictor a model fits by default ([`crate::gp::sparse`],
//! `m` inducing poses) the mean takes `m` pose features and `6 m` exponentials, a variance
//! `6 m^2` more multiply-adds; with an exact GP of `n` inputs, `n`, `6 n` and `3 n^2`
//! (triangular solves). At the paper's scale a 250-step rollout with variances every 50
//! steps takes well under a millisecond with `m = 150` (BENCHMARKS.md, `cargo bench --bench
//! sparse_gp -- rollout`).

use serde::{Deserialize, Serialize};

use crate::final_pose::{FinalPose, Observed};
use crate::geometry::{Pose, rollout_step};
use crate::gp::{ConditionGp, PredictScratch, Prediction};
use crate::model::ConditionModel;

/// One predicted pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PredictedPose {
    /// Seconds, on the stream's clock.
    pub t: f64,
    pub position: [f64; 3],
    pub orientation: [f64; 4],
    /// Predictive std of `[rot x, rot y, rot z, trans x, trans y, trans z]` velocity (per second).
    pub velocity_std: [f64; 6],
}

impl PredictedPose {
    pub fn pose(&self) -> Pose {
        Pose::from_arrays(self.position, self.orientation)
    }
}

/// How variances are computed along a rollout: each costs `O(m^2)` (sparse) or `O(n^2)`
/// (exact) per output, so a long horizon may take them every `stride` steps and carry the
/// last value in between.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct StdStride(pub usize);

/// Reusable buffers for [`rollout_into`].
#[derive(Debug, Clone)]
pub struct RolloutScratch {
    gp: PredictScratch,
    prediction: Prediction,
}

impl RolloutScratch {
    pub fn new(gp: &ConditionGp) -> Self {
        Self {
            gp: gp.scratch(),
            prediction: Prediction::default(),
        }
    }
}

/// Rolls `gp` out for `horizon` steps from `start` at time `t0`, appending to `out` (cleared
/// first). With `std_stride = StdStride(k)`, variances are computed at every `k`-th step
/// (`k = 0`: never, std reported as 0). Allocates nothing when `out` has capacity.
pub fn rollout_into(
    gp: &ConditionGp,
    start: &Pose,
    t0: f64,
    horizon: usize,
    std_stride: StdStride,
    scratch: &mut RolloutScratch,
    out: &mut Vec<PredictedPose>,
) {
    out.clear();
    let dt = gp.dt;
    let mut pose = *start;
    let mut std = [0.0; 6];
    for k in 0..horizon {
        let x = pose.packed();
        if std_stride.0 > 0 && k % std_stride.0 == 0 {
            gp.predict_into(&x, &mut scratch.gp, &mut scratch.prediction);
            std = scratch.prediction.variance.map(f64::sqrt);
        } else {
            gp.predict_mean_into(&x, &mut scratch.gp, &mut scratch.prediction.mean);
        }
        pose = rollout_step(&pose, &scratch.prediction.mean, dt);
        out.push(PredictedPose {
            t: t0 + (k + 1) as f64 * dt,
            position: pose.position_array(),
            orientation: pose.orientation_array(),
            velocity_std: std,
        });
    }
}

/// What [`predict_into`] predicts besides the rollout's poses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outlook {
    /// The rollout's last pose (the start pose at `t0`, std 0, for a horizon of 0).
    pub rollout_end: PredictedPose,
    /// The condition's final-pose regression on the observed motion; `None` for a model
    /// without one or without an observation.
    pub regression: Option<FinalPose>,
}

impl Outlook {
    /// The predicted final hand pose: the regression's where there is one, else the
    /// rollout's last pose.
    pub fn final_pose(&self) -> Pose {
        self.regression
            .as_ref()
            .map_or(self.rollout_end.pose(), |f| {
                Pose::from_arrays(f.position, f.orientation)
            })
    }
}

/// The prediction of `condition` from `start` at `t0`: the rollout over `horizon` steps into
/// `out` (as [`rollout_into`]) and the predicted final pose for `observed` (the motion so
/// far, [`crate::final_pose::Observer`]). Allocates nothing when `out` has capacity.
#[allow(clippy::too_many_arguments)]
pub fn predict_into(
    condition: &ConditionModel,
    start: &Pose,
    t0: f64,
    horizon: usize,
    observed: Option<&Observed>,
    std_stride: StdStride,
    scratch: &mut RolloutScratch,
    out: &mut Vec<PredictedPose>,
) -> Outlook {
    rollout_into(&condition.gp, start, t0, horizon, std_stride, scratch, out);
    let rollout_end = out.last().copied().unwrap_or(PredictedPose {
        t: t0,
        position: start.position_array(),
        orientation: start.orientation_array(),
        velocity_std: [0.0; 6],
    });
    Outlook {
        rollout_end,
        regression: observed.and_then(|o| condition.predict_final(o)),
    }
}
