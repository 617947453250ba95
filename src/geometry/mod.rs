//! 6D pose geometry on unit quaternions and unit dual quaternions (paper section II, eqs. 3-9).
//!
//! Conventions (SPEC 2), stated once for the whole crate:
//! - position `p = [x, y, z]` in metres, world frame;
//! - orientation `q = [w, x, y, z]`, Hamilton unit quaternion, body-to-world;
//! - dual quaternion `dq = q_r + eps/2 q_t q_r` with `q_t = 0 + p`, laid out
//!   `[rw, rx, ry, rz, dw, dx, dy, dz]` (pytransform3d's layout);
//! - relative transform `rel = conj(dq) * dq'`.
//!
//! The algebra is nalgebra's; this module adds the paper's distances ([`d_arc`], eq. 5;
//! [`d_mag`], eq. 8), the tangent-space machinery of eqs. 3-4 ([`tangent_basis`],
//! [`project`], [`tangent`]) and the velocity targets and rollout step of SPEC 4 (in
//! [`motion`]). Hot loops use [`PackedPose`], seven contiguous `f64`s, and the closed form
//! [`d_mag_packed`].

pub mod motion;

use nalgebra::{Matrix4x3, Quaternion, Translation3, UnitDualQuaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

pub use motion::{VelocityTargets, rollout_step, velocity_targets};

/// Below this `|<q, q'>|` the tangent of `q'` seen from `q` is undefined (the two are nearly
/// orthogonal on S^3, i.e. a rotation of nearly 180 degrees apart).
pub const TANGENT_MIN_DOT: f64 = 1e-6;

/// Above this `|<q, q'>|`, `arccos` loses precision and [`d_arc`] switches to the atan2 form.
const ARC_STABLE_DOT: f64 = 0.99;

/// A 6D pose: position in metres and body-to-world orientation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Vector3<f64>,
    pub orientation: UnitQuaternion<f64>,
}

/// A pose packed as `[w, x, y, z, px, py, pz]` for cache-friendly hot loops.
pub type PackedPose = [f64; 7];

impl Pose {
    /// The identity pose: no rotation, at the origin.
    pub fn identity() -> Self {
        Self {
            position: Vector3::zeros(),
            orientation: UnitQuaternion::identity(),
        }
    }

    /// Builds a pose from `[x, y, z]` and an already unit `[w, x, y, z]` quaternion
    /// (renormalised here; validation of the norm happens at the input boundary).
    pub fn from_arrays(position: [f64; 3], orientation: [f64; 4]) -> Self {
        let [w, x, y, z] = orientation;
        Self {
            position: Vector3::from(position),
            orientation: UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
        }
    }

    /// `[x, y, z]`.
    pub fn position_array(&self) -> [f64; 3] {
        self.position.into()
    }

    /// `[w, x, y, z]`.
    pub fn orientation_array(&self) -> [f64; 4] {
        let q = self.orientation.quaternion();
        [q.w, q.i, q.j, q.k]
    }

    /// `[w, x, y, z, px, py, pz]`.
    pub fn packed(&self) -> PackedPose {
        let q = self.orientation.quaternion();
        let p = &self.position;
        [q.w, q.i, q.j, q.k, p.x, p.y, p.z]
    }

    /// Inverse of [`Pose::packed`].
    pub fn from_packed(a: &PackedPose) -> Self {
        Self::from_arrays([a[4], a[5], a[6]], [a[0], a[1], a[2], a[3]])
    }

    /// `dq = q_r + eps/2 q_t q_r` (paper eq. 7).
    pub fn to_dual_quaternion(&self) -> UnitDualQuaternion<f64> {
        UnitDualQuaternion::from_parts(Translation3::from(self.position), self.orientation)
    }

    /// Inverse of [`Pose::to_dual_quaternion`].
    pub fn from_dual_quaternion(dq: &UnitDualQuaternion<f64>) -> Self {
        Self {
            position: dq.translation().vector,
            orientation: dq.rotation(),
        }
    }
}

/// `[rw, rx, ry, rz, dw, dx, dy, dz]` of a unit dual quaternion.
pub fn dual_quaternion_array(dq: &UnitDualQuaternion<f64>) -> [f64; 8] {
    let r = &dq.as_ref().real;
    let d = &dq.as_ref().dual;
    [r.w, r.i, r.j, r.k, d.w, d.i, d.j, d.k]
}

/// `rel = conj(dq_a) * dq_b`: the transform that takes pose `a` to pose `b`.
pub fn relative(
    a: &UnitDualQuaternion<f64>,
    b: &UnitDualQuaternion<f64>,
) -> UnitDualQuaternion<f64> {
    a.conjugate() * b
}

/// 4D dot product `<q, q'>`.
#[inline]
pub fn quat_dot(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.coords.dot(&b.coords)
}

/// Eq. (5): `d_arc(q, q') = arccos(min(1, |<q, q'>|))`, half the rotation angle between the
/// two orientations, in `[0, pi/2]`; invariant under `q -> -q`.
#[inline]
pub fn d_arc(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    let qa = a.quaternion();
    let qb = b.quaternion();
    d_arc_raw([qa.w, qa.i, qa.j, qa.k], [qb.w, qb.i, qb.j, qb.k])
}

/// [`d_arc`] on `[w, x, y, z]` arrays. Near 0 it uses the stable
/// `2 atan2(|q - s q'|, |q + s q'|)` with `s = sign(<q, q'>)` (SPEC 3).
#[inline]
pub fn d_arc_raw(a: [f64; 4], b: [f64; 4]) -> f64 {
    let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
    let abs = dot.abs();
    if abs < ARC_STABLE_DOT {
        return abs.acos();
    }
    let s = dot.signum();
    let mut minus = 0.0;
    let mut plus = 0.0;
    for i in 0..4 {
        let m = a[i] - s * b[i];
        let p = a[i] + s * b[i];
        minus += m * m;
        plus += p * p;
    }
    2.0 * minus.sqrt().atan2(plus.sqrt())
}

/// Eq. (8) in its dual-quaternion form: `d_arc(1, rot(rel)) + |trans(rel)|` with
/// `rel = conj(dq) * dq'`. Reference implementation; hot loops use [`d_mag`].
pub fn d_mag_dual(a: &UnitDualQuaternion<f64>, b: &UnitDualQuaternion<f64>) -> f64 {
    let rel = relative(a, b);
    d_arc(&UnitQuaternion::identity(), &rel.rotation()) + rel.translation().vector.norm()
}

/// Eq. (8) in closed form: `d_arc(q, q') + |p - p'|` (equal to [`d_mag_dual`]: the relative
/// rotation's angle is the angle between `q` and `q'`, and the relative translation is
/// `p' - p` rotated into `a`'s frame, which keeps its norm).
#[inline]
pub fn d_mag(a: &Pose, b: &Pose) -> f64 {
    d_arc(&a.orientation, &b.orientation) + (a.position - b.position).norm()
}

/// [`d_mag`] on packed poses: the form used in every hot loop.
#[inline]
pub fn d_mag_packed(a: &PackedPose, b: &PackedPose) -> f64 {
    let (dx, dy, dz) = (a[4] - b[4], a[5] - b[5], a[6] - b[6]);
    d_arc_raw([a[0], a[1], a[2], a[3]], [b[0], b[1], b[2], b[3]])
        + (dx * dx + dy * dy + dz * dz).sqrt()
}

/// Rotation and translation parts of `d_mag` separately, `(d_arc, |dp|)`, for kernels that
/// weight them with separate length scales.
#[inline]
pub fn d_parts_packed(a: &PackedPose, b: &PackedPose) -> (f64, f64) {
    let (dx, dy, dz) = (a[4] - b[4], a[5] - b[5], a[6] - b[6]);
    (
        d_arc_raw([a[0], a[1], a[2], a[3]], [b[0], b[1], b[2], b[3]]),
        (dx * dx + dy * dy + dz * dz).sqrt(),
    )
}

/// `B(q) = [q*i, q*j, q*k]`: a 4x3 basis of the tangent space of S^3 at `q`, columns
/// orthonormal and orthogonal to `q`, each column laid out `[w, x, y, z]` (paper eq. 4, after
/// Feiten et al. 2011).
pub fn tangent_basis(q: &UnitQuaternion<f64>) -> Matrix4x3<f64> {
    let q = q.quaternion();
    let cols = [
        q * Quaternion::new(0.0, 1.0, 0.0, 0.0),
        q * Quaternion::new(0.0, 0.0, 1.0, 0.0),
        q * Quaternion::new(0.0, 0.0, 0.0, 1.0),
    ];
    Matrix4x3::from_fn(|r, c| wxyz(&cols[c])[r])
}

/// Eq. (4): central projection `Pi_q(v) = normalize(q + B(q) v)` of a tangent vector back
/// onto S^3 (`v` in the tangent space at `q`, unitless: a velocity times a time step).
pub fn project(q: &UnitQuaternion<f64>, v: &Vector3<f64>) -> UnitQuaternion<f64> {
    let qq = q.quaternion();
    // q + B(q) v = q + q * (0, v) = q * (1, v): one product, no basis needed.
    let moved = qq * Quaternion::new(1.0, v.x, v.y, v.z);
    UnitQuaternion::from_quaternion(moved)
}

/// Inverse of [`project`]: the tangent of `q'` seen from `q`, `v = B(q)^T q' / <q, q'>`, with
/// `q'` first brought onto `q`'s hemisphere. `None` when the two are (nearly) orthogonal,
/// where the central projection cannot reach.
pub fn tangent(q: &UnitQuaternion<f64>, q2: &UnitQuaternion<f64>) -> Option<Vector3<f64>> {
    let dot = quat_dot(q, q2);
    if dot.abs() < TANGENT_MIN_DOT {
        return None;
    }
    // B(q)^T q' = vector part of conj(q) * q' (the columns of B are q*i, q*j, q*k); the sign
    // flip that puts q' on q's hemisphere cancels in the ratio.
    let rel = q.quaternion().conjugate() * q2.quaternion();
    Some(Vector3::new(rel.i, rel.j, rel.k) / dot)
}

/// Makes quaternion signs continuous along a trajectory: `<q_t, q_t-1> >= 0` (SPEC 2).
pub fn make_continuous(orientations: &mut [UnitQuaternion<f64>]) {
    for t in 1..orientations.len() {
        if quat_dot(&orientations[t - 1], &orientations[t]) < 0.0 {
            orientations[t] = UnitQuaternion::new_unchecked(-orientations[t].into_inner());
        }
    }
}

fn wxyz(q: &Quaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// The chordal L2 mean of unit quaternions (signs brought onto the first one's hemisphere;
/// adequate for the small spreads of one condition); the identity for none, or for a sum
/// that cancels to zero.
pub fn mean_orientation<'a>(
    qs: impl Iterator<Item = &'a UnitQuaternion<f64>>,
) -> UnitQuaternion<f64> {
    let mut sum = nalgebra::Vector4::zeros();
    let mut reference: Option<nalgebra::Vector4<f64>> = None;
    for q in qs {
        let r = *reference.get_or_insert(q.coords);
        let s = if r.dot(&q.coords) < 0.0 { -1.0 } else { 1.0 };
        sum += q.coords * s;
    }
    if sum.norm() == 0.0 {
        return UnitQuaternion::identity();
    }
    UnitQuaternion::from_quaternion(Quaternion::from(sum))
}

#[cfg(test)]
mod tests;
