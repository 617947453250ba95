//! Training sets: the wire form (SPEC 4), validation into [`TrainingSet`], CSV, and the seeded
//! synthetic generator.
//!
//! JSON form: `{"name", "conditions": [{"label", "trajectories": [{"id", "samples": [{"t",
//! "position", "orientation"}]}]}]}`; CSV form: one row per sample with columns
//! `condition,trajectory,t,x,y,z,qw,qx,qy,qz`.
//!
//! Validation ("parse, don't validate"): a [`TrainingSetDoc`] as it arrives becomes a
//! [`TrainingSet`] whose trajectories have strictly increasing time, unit and sign-continuous
//! quaternions and at least 3 samples, and whose conditions have unique labels and at least 2
//! trajectories. Every violation is reported at once, each with the JSON pointer of the offending
//! field.
//!
//! # Layout
//! - `validate`: the rules, [`Limits`], [`ValidationIssue`] / [`ValidationErrors`].
//! - `load`: [`load_training_set`] (JSON or CSV by extension or content), [`parse_json`],
//!   [`LoadError`].
//! - `csv_form`: [`parse_csv`], [`write_csv`], the CSV line of every sample.
//! - [`synth`]: the seeded synthetic generator of paper-like handovers.

mod csv_form;
mod load;
mod order;
pub mod synth;
mod validate;

#[cfg(test)]
mod tests;

use serde::{Deserialize, Serialize};

use crate::geometry::Pose;

pub use csv_form::{CSV_HEADER, CsvDoc, parse_csv, write_csv};
pub use load::{
    Format, LoadError, json_pointer, load_training_set, load_training_set_with, parse_json,
    read_training_set,
};
pub use order::{id_order, natural_cmp};
pub use validate::{
    DEFAULT_NAME, Limits, MAX_ABS_POSITION_M, MAX_ABS_TIME_S, MAX_NAME_BYTES, MIN_SAMPLES,
    MIN_TIME_STEP_S, MIN_TRAJECTORIES, QUATERNION_NORM_TOLERANCE, SampleIssue, ValidationErrors,
    ValidationIssue, check_name, check_sample,
};

/// One sample as it arrives: `t` in seconds, `position` in metres, `orientation` `[w, x, y, z]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleDoc {
    pub t: f64,
    pub position: [f64; 3],
    pub orientation: [f64; 4],
}

/// One recorded trajectory as it arrives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryDoc {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    pub samples: Vec<SampleDoc>,
}

/// One condition (a handover configuration such as `"b-l"`) as it arrives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConditionDoc {
    pub label: String,
    pub trajectories: Vec<TrajectoryDoc>,
}

/// A training set as it arrives (JSON body or file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingSetDoc {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    pub conditions: Vec<ConditionDoc>,
}

/// A validated trajectory: `t` strictly increasing, orientations unit and sign-continuous.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub id: String,
    pub t: Vec<f64>,
    pub poses: Vec<Pose>,
}

impl Trajectory {
    /// The wire form of this trajectory (id filled in).
    pub fn to_doc(&self) -> TrajectoryDoc {
        TrajectoryDoc {
            id: Some(self.id.clone()),
            samples: self
                .t
                .iter()
                .zip(&self.poses)
                .map(|(&t, pose)| SampleDoc {
                    t,
                    position: pose.position_array(),
                    orientation: pose.orientation_array(),
                })
                .collect(),
        }
    }
}

/// A validated condition with at least 2 trajectories.
#[derive(Debug, Clone, PartialEq)]
pub struct Condition {
    pub label: String,
    pub trajectories: Vec<Trajectory>,
}

/// A validated training set with unique condition labels.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingSet {
    pub name: String,
    pub conditions: Vec<Condition>,
}

impl TrainingSet {
    /// Validates a document with the default [`Limits`], collecting every issue at once.
    pub fn from_doc(doc: TrainingSetDoc) -> Result<Self, ValidationErrors> {
        Self::from_doc_with(doc, &Limits::default())
    }

    /// Validates a document with explicit [`Limits`], collecting every issue at once.
    pub fn from_doc_with(doc: TrainingSetDoc, limits: &Limits) -> Result<Self, ValidationErrors> {
        validate::validate(doc, limits, &validate::NoLines)
    }

    /// The wire form of this set (ids filled in, orientations unit and sign-continuous).
    pub fn to_doc(&self) -> TrainingSetDoc {
        TrainingSetDoc {
            name: Some(self.name.clone()),
            source: None,
            note: None,
            conditions: self
                .conditions
                .iter()
                .map(|c| ConditionDoc {
                    label: c.label.clone(),
                    trajectories: c.trajectories.iter().map(Trajectory::to_doc).collect(),
                })
                .collect(),
        }
    }

    /// Samples in the whole set.
    pub fn total_samples(&self) -> usize {
        self.conditions.iter().map(Condition::samples).sum()
    }

    /// The condition with this label.
    pub fn condition(&self, label: &str) -> Option<&Condition> {
        self.conditions.iter().find(|c| c.label == label)
    }

    /// Counts per condition and the median sample rate.
    pub fn summary(&self) -> Summary {
        Summary {
            name: self.name.clone(),
            conditions: self
                .conditions
                .iter()
                .map(|c| ConditionSummary {
                    label: c.label.clone(),
                    trajectories: c.trajectories.len(),
                    samples: c.samples(),
                    median_rate_hz: 1.0 / c.median_period(),
                })
                .collect(),
            total_samples: self.total_samples(),
        }
    }

    /// Drops every sample whose position and orientation are bit-identical to the previous
    /// sample's, keeping the first of each run (the time it was first seen). Real Kinect
    /// recordings repeat rows because the logger ran faster than the sensor (`data/README.md`);
    /// repeated poses give zero velocity targets that the motion never had.
    ///
    /// A trajectory that would keep fewer than [`MIN_SAMPLES`] samples is left as it is.
    /// Returns the number of samples dropped. Opt-in: a fitting option records its use (SPEC 4).
    pub fn dedup_repeated(&mut self) -> usize {
        self.conditions
            .iter_mut()
            .flat_map(|c| c.trajectories.iter_mut())
            .map(Trajectory::dedup_repeated)
            .sum()
    }
}

impl TryFrom<TrainingSetDoc> for TrainingSet {
    type Error = ValidationErrors;

    fn try_from(doc: TrainingSetDoc) -> Result<Self, Self::Error> {
        Self::from_doc(doc)
    }
}

impl Condition {
    /// Samples over all trajectories.
    pub fn samples(&self) -> usize {
        self.trajectories.iter().map(|t| t.poses.len()).sum()
    }

    /// Median sample period in seconds over every interval of every trajectory (SPEC 4: the
    /// rollout's `dt`).
    pub fn median_period(&self) -> f64 {
        let mut dts: Vec<f64> = self
            .trajectories
            .iter()
            .flat_map(|tr| tr.t.windows(2).map(|w| w[1] - w[0]))
            .collect();
        median(&mut dts)
    }
}

impl Trajectory {
    /// Samples (poses) in the trajectory.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// Whether the trajectory has no samples (never true once validated).
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Duration `t_last - t_first` in seconds.
    pub fn duration(&self) -> f64 {
        match (self.t.first(), self.t.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }

    /// The trajectory on a uniform grid `t_0, t_0 + 1/rate, ...` up to its last time stamp:
    /// positions interpolated linearly, orientations by slerp between the two samples around
    /// each grid time (sign-continuous input keeps the short arc). For recordings whose time
    /// stamps are irregular (SPEC 4: an explicit, recorded fitting option).
    pub fn resampled(&self, rate_hz: f64) -> Trajectory {
        let (Some(&t0), Some(&t1)) = (self.t.first(), self.t.last()) else {
            return self.clone();
        };
        let step = 1.0 / rate_hz;
        let count = ((t1 - t0) / step).floor() as usize + 1;
        let mut t = Vec::with_capacity(count);
        let mut poses = Vec::with_capacity(count);
        let mut i = 0;
        for k in 0..count {
            let tau = t0 + k as f64 * step;
            while i + 2 < self.t.len() && self.t[i + 1] <= tau {
                i += 1;
            }
            let (a, b) = (
                &self.poses[i],
                &self.poses[(i + 1).min(self.poses.len() - 1)],
            );
            let span = self.t[(i + 1).min(self.t.len() - 1)] - self.t[i];
            let w = if span > 0.0 {
                ((tau - self.t[i]) / span).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let orientation = a
                .orientation
                .try_slerp(&b.orientation, w, 1e-12)
                .unwrap_or(a.orientation);
            t.push(tau);
            poses.push(Pose {
                position: a.position.lerp(&b.position, w),
                orientation,
            });
        }
        Trajectory {
            id: self.id.clone(),
            t,
            poses,
        }
    }

    /// See [`TrainingSet::dedup_repeated`].
    pub fn dedup_repeated(&mut self) -> usize {
        let mut keep = Vec::with_capacity(self.poses.len());
        for (i, pose) in self.poses.iter().enumerate() {
            let repeated = keep
                .last()
                .is_some_and(|&k: &usize| same_bits(&self.poses[k], pose));
            if !repeated {
                keep.push(i);
            }
        }
        if keep.len() < MIN_SAMPLES || keep.len() == self.poses.len() {
            return 0;
        }
        let dropped = self.poses.len() - keep.len();
        self.t = keep.iter().map(|&i| self.t[i]).collect();
        self.poses = keep.iter().map(|&i| self.poses[i]).collect();
        dropped
    }
}

fn same_bits(a: &Pose, b: &Pose) -> bool {
    a.packed()
        .iter()
        .zip(b.packed().iter())
        .all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Median of a non-empty slice (mean of the middle two for an even length); NaN when empty.
fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// Counts per condition of a [`TrainingSet`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub name: String,
    pub conditions: Vec<ConditionSummary>,
    pub total_samples: usize,
}

/// One condition's counts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConditionSummary {
    pub label: String,
    pub trajectories: usize,
    pub samples: usize,
    /// `1 / median sample period`, in Hz.
    pub median_rate_hz: f64,
}
