//! Velocity targets and the rollout step (SPEC 4; paper section II-C: "q_next = Pi_q(v_TS)",
//! "q_t = q_p + q_p_dot").
//!
//! A GP output is the 6-vector `[rot x, rot y, rot z, trans x, trans y, trans z]` in units per
//! second: `v_rot = tangent(q_t, q_t+1) / dt`, `v_trans = (p_t+1 - p_t) / dt`.

use nalgebra::Vector3;

use super::{Pose, project, tangent};

/// Velocity targets of one trajectory: one 6-vector per sample but the last.
#[derive(Debug, Clone, PartialEq)]
pub struct VelocityTargets {
    pub values: Vec<[f64; 6]>,
}

/// Why velocity targets could not be computed at a step.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MotionError {
    #[error("sample {index}: time does not increase (dt = {dt})")]
    NonIncreasingTime { index: usize, dt: f64 },
    #[error("samples {index} and {next}: orientations are 180 degrees apart, no tangent exists", next = index + 1)]
    OrthogonalOrientations { index: usize },
    #[error("trajectory has {len} samples, at least 2 are needed")]
    TooShort { len: usize },
}

/// Computes the 6 velocity targets for every sample but the last. Orientations must already be
/// sign-continuous ([`super::make_continuous`]).
pub fn velocity_targets(t: &[f64], poses: &[Pose]) -> Result<VelocityTargets, MotionError> {
    debug_assert_eq!(t.len(), poses.len());
    if poses.len() < 2 {
        return Err(MotionError::TooShort { len: poses.len() });
    }
    let mut values = Vec::with_capacity(poses.len() - 1);
    for index in 0..poses.len() - 1 {
        let dt = t[index + 1] - t[index];
        if !(dt > 0.0) {
            return Err(MotionError::NonIncreasingTime {
                index: index + 1,
                dt,
            });
        }
        let (a, b) = (&poses[index], &poses[index + 1]);
        let v_rot = tangent(&a.orientation, &b.orientation)
            .ok_or(MotionError::OrthogonalOrientations { index })?
            / dt;
        let v_trans = (b.position - a.position) / dt;
        values.push([v_rot.x, v_rot.y, v_rot.z, v_trans.x, v_trans.y, v_trans.z]);
    }
    Ok(VelocityTargets { values })
}

/// One rollout step: `q_k+1 = Pi_qk(v_rot dt)`, `p_k+1 = p_k + v_trans dt`.
pub fn rollout_step(pose: &Pose, velocity: &[f64; 6], dt: f64) -> Pose {
    let v_rot = Vector3::new(velocity[0], velocity[1], velocity[2]) * dt;
    let v_trans = Vector3::new(velocity[3], velocity[4], velocity[5]) * dt;
    Pose {
        position: pose.position + v_trans,
        orientation: project(&pose.orientation, &v_rot),
    }
}
