// placeholder until the GP module lands
use crate::geometry::{PackedPose, d_mag_packed};
use serde::{Deserialize, Serialize};
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum KernelKind {
    Paper,
    Product,
    Chordal,
    Auto,
}
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct Hyperparameters {
    pub sigma_f: f64,
    pub length_rot: f64,
    pub length_pos: f64,
    pub sigma_n: f64,
}
pub fn kernel_value(_kind: KernelKind, h: &Hyperparameters, a: &PackedPose, b: &PackedPose) -> f64 {
    let d = d_mag_packed(a, b);
    h.sigma_f * h.sigma_f * (-d * d / (2.0 * h.length_rot * h.length_rot)).exp()
}
