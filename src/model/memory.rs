//! What a served model keeps in memory, estimated from counts alone, and the budget it is
//! admitted against.
//!
//! [`served_bytes`] is the one formula: per condition, the six GP outputs' `n x n` Cholesky
//! factors and `alpha` vectors plus the inputs and targets ([`crate::gp::ConditionGp`]) or,
//! with a sparse predictor of `m` inducing poses, only the inputs and targets and the
//! predictor's `m x m` triangles ([`crate::gp::sparse`]), the
//! training poses and times the model keeps, and the classifier's index of them (poses,
//! times, velocities, the search tree's `f32` lanes; [`crate::classify::TrajectoryIndex`]),
//! and the final-pose bins. The counts come from a model ([`Counts::of_model`]), from a
//! model file's declared sizes without building anything ([`Counts::from_json`]: arrays are
//! counted, not decoded), or from a training set and fit options before a fit
//! ([`Counts::for_fit`]). A change of what a condition keeps changes [`condition_bytes`].

use std::fmt;
use std::mem::size_of;

use serde::Deserialize;
use serde::de::{Deserializer, IgnoredAny, SeqAccess, Visitor};

use super::Model;
use crate::dataset::TrainingSet;
use crate::final_pose::PhaseBin;
use crate::geometry::PackedPose;
use crate::gp::{FitOptions, OUTPUTS};

/// Sizes of one condition that decide its memory.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ConditionCounts {
    /// Inputs the GPs condition on (`n`).
    pub gp_points: usize,
    pub trajectories: usize,
    /// Training poses over all trajectories.
    pub poses: usize,
    pub final_pose_bins: usize,
    /// Inducing poses `m` of the sparse predictor, when the condition serves one.
    pub sparse_inducing: Option<usize>,
}

/// Bytes per GP input beyond the factors: inputs and targets as stored, inputs again as
/// structure of arrays, `sigma_f^2 alpha` per output.
const GP_BYTES_PER_POINT: u64 = 2 * size_of::<PackedPose>() as u64 + 2 * (OUTPUTS * 8) as u64;
/// Bytes per training pose: the model's pose and time, the classifier's copy of both, its
/// velocity (6 x f64), and the search tree's leaf lanes (9 x f32) with about 1/7 of that
/// again for the upper levels.
const BYTES_PER_POSE: u64 = 2 * (size_of::<PackedPose>() as u64 + 8) + 48 + 36 + 6;
/// Bytes per trajectory: ids, vector headers, offsets.
const BYTES_PER_TRAJECTORY: u64 = 256;
/// Bytes per condition besides its arrays: label, hyperparameters, headers.
const BYTES_PER_CONDITION: u64 = 4096;

/// Columns of an `n x n` factor are padded to 64 bytes (8 `f64`).
fn padded(n: u64) -> u64 {
    n.div_ceil(8) * 8
}

/// Bytes per GP input of a condition served by a sparse predictor: inputs and targets as stored.
const STORED_BYTES_PER_POINT: u64 = size_of::<PackedPose>() as u64 + (OUTPUTS * 8) as u64;

/// Bytes of a sparse predictor with `m` inducing poses: the poses and weights as stored and
/// expanded, and two packed `m x m` triangles per output ([`crate::gp::SparseGp`]).
fn sparse_bytes(m: u64) -> u64 {
    let per_pose = 2 * (7 + OUTPUTS as u64) * 8;
    let triangles = 2 * OUTPUTS as u64 * (m * (m + 1) / 2) * 8;
    m.saturating_mul(per_pose).saturating_add(triangles)
}

/// Resident bytes of one served condition.
pub fn condition_bytes(c: &ConditionCounts) -> u64 {
    let n = c.gp_points as u64;
    let gp = match c.sparse_inducing {
        Some(m) => n
            .saturating_mul(STORED_BYTES_PER_POINT)
            .saturating_add(sparse_bytes(m as u64)),
        None => (OUTPUTS as u64 * padded(n))
            .saturating_mul(n * 8)
            .saturating_add(n.saturating_mul(GP_BYTES_PER_POINT)),
    };
    BYTES_PER_CONDITION
        .saturating_add(gp)
        .saturating_add((c.poses as u64).saturating_mul(BYTES_PER_POSE))
        .saturating_add((c.trajectories as u64).saturating_mul(BYTES_PER_TRAJECTORY))
        .saturating_add((c.final_pose_bins as u64).saturating_mul(size_of::<PhaseBin>() as u64))
}

/// Resident bytes of a served model with these conditions (the sum of [`condition_bytes`]).
pub fn served_bytes(conditions: &[ConditionCounts]) -> u64 {
    conditions
        .iter()
        .fold(0u64, |sum, c| sum.saturating_add(condition_bytes(c)))
}

/// The counts of every condition of a model.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Counts(pub Vec<ConditionCounts>);

impl Counts {
    pub fn bytes(&self) -> u64 {
        served_bytes(&self.0)
    }

    pub fn of_model(model: &Model) -> Self {
        Self(
            model
                .conditions
                .iter()
                .map(|c| ConditionCounts {
                    gp_points: c.gp.inputs().len(),
                    trajectories: c.trajectories.len(),
                    poses: c.trajectories.iter().map(Vec::len).sum(),
                    final_pose_bins: c.final_pose.as_ref().map_or(0, |e| e.bins.len()),
                    sparse_inducing: c.gp.sparse().map(|s| s.inducing()),
                })
                .collect(),
        )
    }

    /// The sizes a model file declares, read without decoding its numbers or building any
    /// matrix (memory: one small record per condition).
    pub fn from_json(bytes: &[u8]) -> Result<Self, serde_json::Error> {
        let file: FileShape = serde_json::from_slice(bytes)?;
        Ok(Self(file.conditions.0))
    }

    /// The most a fit of `set` with `fit` options can keep: `min(max_points, samples)` GP
    /// inputs per condition (`max_points` when resampling, which may add samples).
    pub fn for_fit(set: &TrainingSet, fit: &FitOptions) -> Self {
        let max = fit.max_points.unwrap_or(usize::MAX);
        Self(
            set.conditions
                .iter()
                .map(|c| {
                    let poses: usize = c.trajectories.iter().map(|t| t.poses.len()).sum();
                    ConditionCounts {
                        gp_points: if fit.resample_hz.is_some() {
                            max.min(crate::gp::MAX_POINTS)
                        } else {
                            max.min(poses)
                        },
                        trajectories: c.trajectories.len(),
                        poses,
                        final_pose_bins: crate::final_pose::PHASE_BINS,
                        sparse_inducing: fit.sparse.as_ref().map(|o| o.inducing.min(poses)),
                    }
                })
                .collect(),
        )
    }
}

/// The memory budget of served models: per model and over all of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Budget {
    pub per_model: u64,
    pub total: u64,
}

impl Budget {
    pub const UNLIMITED: Self = Self {
        per_model: u64::MAX,
        total: u64::MAX,
    };
}

/// A model that does not fit the budget, with the numbers.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OverBudget {
    #[error(
        "the model would keep about {needed} bytes in memory, more than the per-model limit of {limit} bytes (HANDOVER_MAX_MODEL_BYTES)"
    )]
    PerModel { needed: u64, limit: u64 },
    #[error(
        "the model would keep about {needed} bytes in memory; with {in_use} bytes held by the models served, that is more than the total limit of {limit} bytes (HANDOVER_MAX_MODELS_BYTES)"
    )]
    Total {
        needed: u64,
        in_use: u64,
        limit: u64,
    },
}

impl Budget {
    /// Whether a model of `needed` bytes may join models holding `in_use` bytes.
    pub fn admits(&self, needed: u64, in_use: u64) -> Result<(), OverBudget> {
        if needed > self.per_model {
            return Err(OverBudget::PerModel {
                needed,
                limit: self.per_model,
            });
        }
        if in_use.saturating_add(needed) > self.total {
            return Err(OverBudget::Total {
                needed,
                in_use,
                limit: self.total,
            });
        }
        Ok(())
    }
}

// Shapes of a model file that read only the sizes (unknown fields are skipped).

#[derive(Deserialize)]
struct FileShape {
    conditions: ConditionShapes,
}

struct ConditionShapes(Vec<ConditionCounts>);

#[derive(Deserialize)]
struct ConditionShape {
    gp: GpShape,
    trajectories: Nested,
    #[serde(default)]
    final_pose: Option<FinalPoseShape>,
}

#[derive(Deserialize)]
struct GpShape {
    inputs: Count,
    #[serde(default)]
    sparse: Option<SparseShape>,
}

#[derive(Deserialize)]
struct SparseShape {
    inducing: Count,
}

#[derive(Deserialize)]
struct FinalPoseShape {
    bins: Count,
}

/// Length of an array whose elements are skipped.
struct Count(usize);

/// Length of an array of arrays, and the sum of their lengths.
struct Nested {
    outer: usize,
    inner: usize,
}

impl<'de> Deserialize<'de> for Count {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Count;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("an array")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Count, A::Error> {
                let mut n = 0;
                while seq.next_element::<IgnoredAny>()?.is_some() {
                    n += 1;
                }
                Ok(Count(n))
            }
        }
        d.deserialize_seq(V)
    }
}

impl<'de> Deserialize<'de> for Nested {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Nested;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("an array of arrays")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Nested, A::Error> {
                let (mut outer, mut inner) = (0, 0);
                while let Some(Count(n)) = seq.next_element::<Count>()? {
                    outer += 1;
                    inner += n;
                }
                Ok(Nested { outer, inner })
            }
        }
        d.deserialize_seq(V)
    }
}

impl<'de> Deserialize<'de> for ConditionShapes {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = ConditionShapes;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("an array of conditions")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
                let mut out = Vec::new();
                while let Some(c) = seq.next_element::<ConditionShape>()? {
                    out.push(ConditionCounts {
                        gp_points: c.gp.inputs.0,
                        trajectories: c.trajectories.outer,
                        poses: c.trajectories.inner,
                        final_pose_bins: c.final_pose.map_or(0, |f| f.bins.0),
                        sparse_inducing: c.gp.sparse.map(|s| s.inducing.0),
                    });
                }
                Ok(ConditionShapes(out))
            }
        }
        d.deserialize_seq(V)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn six_factors_dominate_and_the_formula_counts_them() {
        let c = ConditionCounts {
            gp_points: 5_000,
            ..Default::default()
        };
        // 6 x 5000 x 5000 x 8 = 1.2 GB: the cost that makes the budget necessary.
        assert!(condition_bytes(&c) >= 1_200_000_000);
        assert!(condition_bytes(&c) < 1_210_000_000);
        assert_eq!(served_bytes(&[c, c]), 2 * condition_bytes(&c));
    }

    #[test]
    fn a_file_is_sized_without_decoding_its_numbers() {
        let file = br#"{"format_version":1,"name":"x","conditions":[
            {"label":"a","gp":{"inputs":[[1,0,0,0,0,0,0],[1,0,0,0,0,0,"junk"]]},
             "trajectories":[[[1],[2],[3]],[[4]]],"final_pose":{"bins":[{},{}]}},
            {"label":"b","gp":{"inputs":[]},"trajectories":[]}]}"#;
        let counts = Counts::from_json(file).expect("sizes");
        assert_eq!(
            counts.0,
            vec![
                ConditionCounts {
                    gp_points: 2,
                    trajectories: 2,
                    poses: 4,
                    final_pose_bins: 2,
                    sparse_inducing: None,
                },
                ConditionCounts::default()
            ]
        );
    }

    #[test]
    fn a_sparse_condition_keeps_its_m_by_m_triangles_not_the_n_by_n_factors() {
        let exact = ConditionCounts {
            gp_points: 6_500,
            poses: 6_500,
            trajectories: 15,
            final_pose_bins: 10,
            sparse_inducing: None,
        };
        let sparse = ConditionCounts {
            sparse_inducing: Some(150),
            ..exact
        };
        // 6 x 6500^2 x 8 = 2 GB exact; the sparse predictor is 2 x 6 x 150 x 151 / 2 x 8 bytes.
        assert!(condition_bytes(&exact) > 2_000_000_000);
        assert!(
            condition_bytes(&sparse) < 10_000_000,
            "{}",
            condition_bytes(&sparse)
        );
        let file = br#"{"conditions":[{"gp":{"inputs":[[1],[2],[3]],
            "sparse":{"inducing":[[1],[2]],"weights":[]}},"trajectories":[[[1]]]}]}"#;
        let counts = Counts::from_json(file).expect("sizes");
        assert_eq!(counts.0[0].sparse_inducing, Some(2));
    }

    #[test]
    fn the_budget_names_both_numbers() {
        let budget = Budget {
            per_model: 100,
            total: 150,
        };
        assert!(budget.admits(100, 50).is_ok());
        let e = budget.admits(101, 0).unwrap_err().to_string();
        assert!(e.contains("101") && e.contains("100"), "{e}");
        let e = budget.admits(60, 100).unwrap_err().to_string();
        assert!(
            e.contains("60") && e.contains("150") && e.contains("100"),
            "{e}"
        );
    }
}
