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

use serde::{Deserialize, Serialize};

use crate::geometry::Pose;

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
