//! Exact closest-pose search in one training trajectory (SPEC 6, step 1).
//!
//! The paper takes, for every training trajectory `j`, the pose `c_j` closest to the observed
//! pose by `d_mag` "of an arbitrary time stamp". Brute force is `T` evaluations of `d_mag` per
//! trajectory and sample; at paper scale (150 trajectories x ~440 poses) that is ~66,000
//! `arccos` per sample. [`TrajectoryIndex::closest`] returns the *same* pose with far fewer:
//!
//! - **Tree.** The trajectory is cut into leaves of [`BLOCK`] consecutive poses, and [`FAN`]
//!   consecutive nodes of one level make a node of the next, up to a single root (three levels
//!   for 65-512 poses). Every node has a bounding ball on positions (centre, radius) and one on
//!   orientations (centre quaternion, radius in `d_arc`) over all the poses below it.
//! - **Bounds.** `d_mag = d_arc + |dp|` is a sum of two metrics, so the triangle inequality
//!   gives `max(0, |p - c_p| - r_p) + max(0, d_arc(q, c_q) - r_q)` as a lower bound for every
//!   pose below a node; a node whose bound is above the best distance so far is skipped with
//!   everything below it. A pose is a ball of radius zero, so the same bound screens the poses
//!   of a leaf, and only those that can beat the best are evaluated exactly.
//! - **No `arccos` in a bound.** `d_arc = 2 asin(m / 2)` with `m` the chord, `m^2 = 2 - 2
//!   |<q, q'>|`, and four terms of that series, all positive, are a lower bound of `d_arc`
//!   that is at most 0.3% low ([`arc_bound_from_chord2`]).
//! - **Eight at once.** The balls of a node's children and the poses of a leaf are stored as
//!   structures of `f32` arrays (`Lanes`) and bounded eight at a time without branches,
//!   which the compiler vectorises four lanes to a register. The bounds' round-off in `f32`
//!   (below ~1.4e-6 `(1 + S)`, `S` the largest position coordinate) is covered by comparing
//!   them with the best distance *plus* a slack of `1e-5 (1 + S)` (`Query::threshold`), so a
//!   skip is still a proof.
//! - **Hint first.** The search starts from a caller-supplied hint (the previous sample's
//!   answer, which in a stream is nearly always the answer again): its exact distance is the
//!   first upper bound and its leaf is scanned first. The root's children are then visited in
//!   increasing order of their bound, which tightens the best distance soonest when the hint
//!   is poor.
//!
//! Ties are broken towards the smaller index, exactly as a forward brute-force scan with strict
//! `<` does, and nothing is skipped unless its bound is *strictly* above the best distance, so
//! the result is identical to [`TrajectoryIndex::closest_brute_force`] for any hint and any
//! visiting order. The bounds need unit quaternions (to [`UNIT_TOLERANCE`], as
//! [`crate::geometry::Pose::packed`] gives) and positions within [`MAX_COORDINATE`]; a query or
//! trajectory outside that, or a non-finite query, is searched by brute force. A query
//! allocates nothing.

use crate::geometry::{PackedPose, d_arc_raw, d_mag_packed};

/// Balls bounded at once by [`Lanes::lower_bounds`]: two registers of four `f32`.
const LANES: usize = 8;

/// Poses per leaf.
pub const BLOCK: usize = LANES;

/// Children per node above the leaves.
pub const FAN: usize = LANES;

/// Largest `|1 - |q|^2|` of an orientation the bounds accept (normalised `f64` quaternions are
/// within a few `1e-16`).
pub const UNIT_TOLERANCE: f64 = 1e-13;

/// Largest position coordinate (metres) the bounds accept, far below where squares of `f32`
/// differences overflow.
pub const MAX_COORDINATE: f64 = 1e12;

/// Slack subtracted from the squared chord computed in `f32`, above its round-off (below
/// ~1.1e-6: the rounding of both quaternions to `f32`, of their dot product and of `2 - 2
/// |dot|`), so that the `f32` chord is never above the exact one.
const CHORD2_SLACK: f32 = 4e-6;

/// Slack on a bound per unit of `1 + S` ([`Query::threshold`]), `S` the largest position
/// coordinate of the query and the trajectory: the `f32` bounds exceed exact ones by less than
/// `1.4e-6 S + 9e-7` (positions and centres rounded to `f32`, the chord's series, the sums).
const BOUND_SLACK: f64 = 1e-5;

/// Series coefficients of `2 asin(m / 2) / m` in `m^2` (see [`arc_bound_from_chord2`]).
const ARC_SERIES: [f32; 4] = [1.0, 1.0 / 24.0, 3.0 / 640.0, 5.0 / 7168.0];

/// A lower bound of `d_arc` from the squared chord `m^2 <= 2`: `d_arc = 2 asin(m / 2) = m +
/// m^3/24 + 3 m^5/640 + 5 m^7/7168 + ...`, every term positive, so the first four are a lower
/// bound, at most 0.27% low (at `d_arc = pi/2`) and ~4e-7 relative at `d_arc = 0.5`.
#[inline(always)]
pub fn arc_bound_from_chord2(m2: f32) -> f32 {
    let series = ARC_SERIES[0] + m2 * (ARC_SERIES[1] + m2 * (ARC_SERIES[2] + m2 * ARC_SERIES[3]));
    m2.sqrt() * series
}

/// Is the orientation of `x` within [`UNIT_TOLERANCE`] of unit and its position within
/// [`MAX_COORDINATE`] (false for anything non-finite)?
fn in_bounds(x: &PackedPose) -> bool {
    let n2 = x[0] * x[0] + x[1] * x[1] + x[2] * x[2] + x[3] * x[3];
    (1.0 - n2).abs() <= UNIT_TOLERANCE && x[4..].iter().all(|c| c.abs() <= MAX_COORDINATE)
}

/// `max(x, 0)`, and 0 for NaN (conservative in a lower bound): one `maxps`, unlike
/// [`f32::max`].
#[inline(always)]
fn positive(x: f32) -> f32 {
    if x > 0.0 { x } else { 0.0 }
}

/// `x >= 0` as an `f32` no smaller than `x` (`+inf` above the `f32` range).
fn round_up(x: f64) -> f32 {
    (x * (1.0 + 1e-6)) as f32
}

/// [`LANES`] balls as a structure of `f32` arrays: every pose `x` of ball `i` has `|x_p - p_i|
/// <= r_pos_i` and `d_arc(x_q, q_i) <= r_rot_i`, up to the rounding of the centre to `f32`
/// (covered by [`BOUND_SLACK`]; the radii are rounded up). Unused lanes have an infinite
/// position, so their bound is `+inf`.
#[derive(Debug, Clone, Copy)]
struct Lanes {
    q: [[f32; LANES]; 4],
    p: [[f32; LANES]; 3],
    r_rot: [f32; LANES],
    r_pos: [f32; LANES],
}

impl Lanes {
    const EMPTY: Self = Self {
        q: [[1.0; LANES], [0.0; LANES], [0.0; LANES], [0.0; LANES]],
        p: [[f32::INFINITY; LANES]; 3],
        r_rot: [0.0; LANES],
        r_pos: [0.0; LANES],
    };

    fn set(&mut self, lane: usize, ball: &Ball) {
        for i in 0..4 {
            self.q[i][lane] = ball.q[i] as f32;
        }
        for i in 0..3 {
            self.p[i][lane] = ball.p[i] as f32;
        }
        self.r_rot[lane] = round_up(ball.r_rot);
        self.r_pos[lane] = round_up(ball.r_pos);
    }

    /// A lower bound of `d_mag(query, x)` over the poses `x` of each ball, to within the
    /// query's slack: the position part `max(0, |p - c_p| - r_pos)` plus the rotation part
    /// `max(0, A(m^2) - r_rot)`, `A` the series bound of [`arc_bound_from_chord2`] at the
    /// squared chord to the centre. Without `RADII` the balls are single poses (a leaf) and
    /// the radii are not read. For a finite query no bound is NaN (unused lanes give `+inf`),
    /// so comparing with `<=` misses nothing.
    #[inline(always)]
    fn lower_bounds<const RADII: bool>(&self, query: &Query) -> [f32; LANES] {
        let mut out = [0.0; LANES];
        for (i, o) in out.iter_mut().enumerate() {
            let (dx, dy, dz) = (
                query.p[0][i] - self.p[0][i],
                query.p[1][i] - self.p[1][i],
                query.p[2][i] - self.p[2][i],
            );
            let mut pos = (dx * dx + dy * dy + dz * dz).sqrt();
            // `query.q` is twice the query's quaternion (exactly): this is `2 <q, c>`.
            let dot2 = query.q[0][i] * self.q[0][i]
                + query.q[1][i] * self.q[1][i]
                + query.q[2][i] * self.q[2][i]
                + query.q[3][i] * self.q[3][i];
            let mut rot = arc_bound_from_chord2(positive((2.0 - CHORD2_SLACK) - dot2.abs()));
            if RADII {
                pos = positive(pos - self.r_pos[i]);
                rot = positive(rot - self.r_rot[i]);
            }
            *o = pos + rot;
        }
        out
    }
}

/// A query rounded for [`Lanes::lower_bounds`], with the slack that keeps their bounds safe.
#[derive(Debug, Clone, Copy)]
struct Query {
    /// Twice the orientation and the position, each entry repeated across the lanes.
    q: [[f32; LANES]; 4],
    p: [[f32; LANES]; 3],
    /// `BOUND_SLACK (1 + S)`, `S` the largest position coordinate of the query and the
    /// trajectory.
    slack: f64,
}

impl Query {
    fn new(x: &PackedPose, scale: f64) -> Self {
        let s = x[4..].iter().fold(scale, |m, c| m.max(c.abs()));
        Self {
            q: [0, 1, 2, 3].map(|i| [2.0 * x[i] as f32; LANES]),
            p: [4, 5, 6].map(|i| [x[i] as f32; LANES]),
            slack: BOUND_SLACK * (1.0 + s),
        }
    }

    /// The `f32` threshold above which a bound proves a distance above `best`: `best` plus the
    /// slack, rounded up.
    #[inline(always)]
    fn threshold(&self, best: f64) -> f32 {
        round_up(best + self.slack)
    }
}

/// Bounding balls of a run of poses, in `f64` (rounded into [`Lanes`]).
#[derive(Debug, Clone, Copy)]
struct Ball {
    q: [f64; 4],
    p: [f64; 3],
    r_rot: f64,
    r_pos: f64,
}

impl Ball {
    /// A single pose: radii zero.
    fn point(x: &PackedPose) -> Self {
        Self {
            q: [x[0], x[1], x[2], x[3]],
            p: [x[4], x[5], x[6]],
            r_rot: 0.0,
            r_pos: 0.0,
        }
    }

    /// Bounding balls of `poses` (non-empty): the bounding box's centre for positions, the
    /// normalised mean (sign-aligned to the first) for orientations.
    fn around(poses: &[PackedPose]) -> Self {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        let mut sum = [0.0f64; 4];
        let first = &poses[0];
        for x in poses {
            for a in 0..3 {
                lo[a] = lo[a].min(x[4 + a]);
                hi[a] = hi[a].max(x[4 + a]);
            }
            let dot: f64 = (0..4).map(|i| first[i] * x[i]).sum();
            let s = if dot < 0.0 { -1.0 } else { 1.0 };
            for (acc, v) in sum.iter_mut().zip(x) {
                *acc += s * v;
            }
        }
        let p = [0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a]));
        let norm = sum.iter().map(|v| v * v).sum::<f64>().sqrt();
        // Any centre gives a valid ball; the mean only makes it small. A (nearly) vanishing
        // mean (orientations spread over the whole sphere) falls back to the middle pose's.
        let q = if norm > 1e-6 {
            sum.map(|v| v / norm)
        } else {
            let m = &poses[poses.len() / 2];
            [m[0], m[1], m[2], m[3]]
        };
        let (mut r_rot, mut r_pos) = (0.0f64, 0.0f64);
        for x in poses {
            r_rot = r_rot.max(d_arc_raw(q, [x[0], x[1], x[2], x[3]]));
            let (dx, dy, dz) = (x[4] - p[0], x[5] - p[1], x[6] - p[2]);
            r_pos = r_pos.max((dx * dx + dy * dy + dz * dz).sqrt());
        }
        // Round-off margin so that the bound stays a bound.
        Self {
            q,
            p,
            r_rot: r_rot * (1.0 + 1e-12) + 1e-12,
            r_pos: r_pos * (1.0 + 1e-12) + 1e-12,
        }
    }
}

/// Packs `balls` [`LANES`] to a group.
fn groups(balls: impl Iterator<Item = Ball>) -> Vec<Lanes> {
    let mut out: Vec<Lanes> = Vec::new();
    for (i, ball) in balls.enumerate() {
        if i % LANES == 0 {
            out.push(Lanes::EMPTY);
        }
        if let Some(last) = out.last_mut() {
            last.set(i % LANES, &ball);
        }
    }
    out
}

/// Clears and returns the lane of `mask` with the least bound (the first of equals).
#[inline(always)]
fn take_least(mask: &mut u32, bounds: &[f32; LANES]) -> usize {
    let mut lane = mask.trailing_zeros() as usize;
    let mut rest = *mask & (*mask - 1);
    while rest != 0 {
        let other = rest.trailing_zeros() as usize;
        if bounds[other] < bounds[lane] {
            lane = other;
        }
        rest &= rest - 1;
    }
    *mask &= !(1 << lane);
    lane
}

/// One training trajectory prepared for closest-pose queries.
#[derive(Debug, Clone)]
pub struct TrajectoryIndex {
    poses: Vec<PackedPose>,
    /// The poses again, [`BLOCK`] to a leaf, as balls of radius zero.
    leaves: Vec<Lanes>,
    /// `levels[0][g]`: the balls of leaves `FAN g .. FAN (g + 1)`; `levels[k + 1][g]`: the balls
    /// of the nodes `FAN g .. FAN (g + 1)` of level `k` (node `i` of level `k` being the group
    /// `levels[k][i]`). The last level is the root's single group.
    levels: Vec<Vec<Lanes>>,
    /// Largest position coordinate (for [`Query::threshold`]).
    scale: f64,
    /// Every pose meets the bounds' preconditions ([`in_bounds`]); else brute force.
    bounded: bool,
    /// Time stamps of the poses (seconds).
    times: Vec<f64>,
    /// Lagged velocity of every pose for the kinematic similarity (see
    /// [`TrajectoryIndex::prepare_velocities`]; zeros until then).
    velocities: Vec<[f64; 6]>,
}

/// The closest pose of a trajectory: its index and `d_mag` to the query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Closest {
    pub index: usize,
    pub distance: f64,
}

impl Closest {
    /// Is `(distance, index)` strictly better than `self` in the brute-force order?
    #[inline]
    fn improved_by(&self, distance: f64, index: usize) -> bool {
        distance < self.distance || (distance <= self.distance && index < self.index)
    }
}

impl TrajectoryIndex {
    /// Builds the index; `poses` must be non-empty and sign-continuous.
    pub fn new(poses: Vec<PackedPose>) -> Self {
        assert!(
            !poses.is_empty(),
            "a trajectory index needs at least one pose"
        );
        let leaves = groups(poses.iter().map(Ball::point));
        let mut levels = Vec::new();
        let mut span = BLOCK;
        loop {
            let level = groups(poses.chunks(span).map(Ball::around));
            let root = level.len() == 1;
            levels.push(level);
            if root {
                break;
            }
            span *= FAN;
        }
        let scale = poses
            .iter()
            .flat_map(|x| &x[4..])
            .fold(0.0f64, |m, c| m.max(c.abs()));
        let n = poses.len();
        Self {
            bounded: poses.iter().all(in_bounds),
            scale,
            poses,
            leaves,
            levels,
            times: (0..n).map(|k| k as f64).collect(),
            velocities: vec![[0.0; 6]; n],
        }
    }

    /// An index with the poses' time stamps (`t.len() == poses.len()`, increasing); without
    /// them ([`TrajectoryIndex::new`]) the poses are taken to be one second apart.
    pub fn with_times(poses: Vec<PackedPose>, t: Vec<f64>) -> Self {
        debug_assert_eq!(poses.len(), t.len());
        Self {
            times: t,
            ..Self::new(poses)
        }
    }

    /// Computes each pose's velocity over `lag` seconds ([`super::kinematics`]).
    pub fn prepare_velocities(&mut self, lag: f64) {
        self.velocities = super::kinematics::trajectory_velocities(&self.poses, &self.times, lag);
    }

    /// Time stamps of the poses.
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// Velocities of the poses (zeros before [`TrajectoryIndex::prepare_velocities`]).
    pub fn velocities(&self) -> &[[f64; 6]] {
        &self.velocities
    }

    /// The poses, in time order.
    pub fn poses(&self) -> &[PackedPose] {
        &self.poses
    }

    /// Number of poses.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// Always false: an index holds at least one pose.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// Exact closest pose to `query`, starting from `hint` (any index; out of range is clamped).
    pub fn closest(&self, query: &PackedPose, hint: usize) -> Closest {
        let hint = hint.min(self.poses.len() - 1);
        let distance = d_mag_packed(query, &self.poses[hint]);
        // A non-finite query, or a query or index outside the bounds' preconditions: brute
        // force defines the answer.
        if !(distance < f64::INFINITY && self.bounded && in_bounds(query)) {
            return self.closest_brute_force(query);
        }
        let mut best = Closest {
            index: hint,
            distance,
        };
        let prepared = Query::new(query, self.scale);
        let first = hint / BLOCK;
        self.scan_leaf(first, hint % BLOCK, query, &prepared, &mut best);
        match self.levels.len() - 1 {
            0 => self.visit_leaves(0, first, query, &prepared, &mut best),
            top => self.visit(top, 0, first, query, &prepared, &mut best),
        }
        best
    }

    /// Visits the children of group `group` of `level >= 1` whose bound can beat `best`, in
    /// increasing order of their bound, skipping leaf `done`.
    fn visit(
        &self,
        level: usize,
        group: usize,
        done: usize,
        query: &PackedPose,
        prepared: &Query,
        best: &mut Closest,
    ) {
        let Some(lanes) = self.levels[level].get(group) else {
            return;
        };
        let bounds = lanes.lower_bounds::<true>(prepared);
        let threshold = prepared.threshold(best.distance);
        let mut mask = 0u32;
        for (lane, &bound) in bounds.iter().enumerate() {
            // `<=`: a pose at exactly the best distance with a smaller index still wins.
            mask |= u32::from(bound <= threshold) << lane;
        }
        while mask != 0 {
            let lane = take_least(&mut mask, &bounds);
            if bounds[lane] > prepared.threshold(best.distance) {
                continue;
            }
            let child = group * FAN + lane;
            if level > 1 {
                self.visit(level - 1, child, done, query, prepared, best);
            } else {
                self.visit_leaves(child, done, query, prepared, best);
            }
        }
    }

    /// Scans the leaves of group `group` of level 0 whose bound can beat `best`, in order,
    /// skipping leaf `done`.
    #[inline(always)]
    fn visit_leaves(
        &self,
        group: usize,
        done: usize,
        query: &PackedPose,
        prepared: &Query,
        best: &mut Closest,
    ) {
        let Some(lanes) = self.levels[0].get(group) else {
            return;
        };
        let bounds = lanes.lower_bounds::<true>(prepared);
        let mut threshold = prepared.threshold(best.distance);
        for (lane, &bound) in bounds.iter().enumerate() {
            let leaf = group * FAN + lane;
            if leaf != done && bound <= threshold {
                self.scan_leaf(leaf, LANES, query, prepared, best);
                threshold = prepared.threshold(best.distance);
            }
        }
    }

    /// Evaluates exactly every pose of leaf `leaf` but lane `skip` whose bound can beat `best`.
    #[inline(always)]
    fn scan_leaf(
        &self,
        leaf: usize,
        skip: usize,
        query: &PackedPose,
        prepared: &Query,
        best: &mut Closest,
    ) {
        let Some(lanes) = self.leaves.get(leaf) else {
            return;
        };
        let bounds = lanes.lower_bounds::<false>(prepared);
        // Most leaves scanned hold no candidate: one vectorised test settles them.
        let threshold = prepared.threshold(best.distance);
        if bounds.iter().all(|&b| b > threshold) {
            return;
        }
        for (lane, &bound) in bounds.iter().enumerate() {
            let index = leaf * BLOCK + lane;
            if lane == skip || bound > prepared.threshold(best.distance) {
                continue;
            }
            let Some(pose) = self.poses.get(index) else {
                break;
            };
            let distance = d_mag_packed(query, pose);
            if best.improved_by(distance, index) {
                *best = Closest { index, distance };
            }
        }
    }

    /// Reference: a forward scan over every pose, strict `<`.
    pub fn closest_brute_force(&self, query: &PackedPose) -> Closest {
        let mut best = Closest {
            index: 0,
            distance: f64::INFINITY,
        };
        for (index, p) in self.poses.iter().enumerate() {
            let distance = d_mag_packed(query, p);
            if distance < best.distance {
                best = Closest { index, distance };
            }
        }
        best
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // exact equality is the property under test
mod tests {
    use super::*;
    use crate::dataset::TrainingSet;
    use crate::dataset::synth::{SynthOptions, generate};
    use crate::geometry::Pose;
    use nalgebra::{UnitQuaternion, Vector3};
    use proptest::prelude::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    fn wiggly_trajectory(n: usize, phase: f64) -> Vec<PackedPose> {
        (0..n)
            .map(|k| {
                let s = k as f64 / n as f64;
                Pose {
                    position: Vector3::new(s, (7.0 * s + phase).sin() * 0.2, (3.0 * s).cos() * 0.1),
                    orientation: UnitQuaternion::from_euler_angles(
                        s * 2.0,
                        phase - s,
                        (5.0 * s).sin(),
                    ),
                }
                .packed()
            })
            .collect()
    }

    /// A sign-continuous trajectory of `n` poses that spins several full turns (orientation
    /// balls up to the whole sphere), sits still in stretches (duplicate poses) and is offset
    /// by `offset` metres.
    fn spinning_trajectory(n: usize, turns: f64, offset: f64, hold: usize) -> Vec<PackedPose> {
        let mut orientations: Vec<UnitQuaternion<f64>> = Vec::with_capacity(n);
        let mut positions = Vec::with_capacity(n);
        for k in 0..n {
            // Every `hold` samples the motion stops for `hold` samples.
            let moving = if hold == 0 {
                k
            } else {
                k - (k / (2 * hold)) * hold
            };
            let s = moving as f64 / n as f64;
            orientations.push(UnitQuaternion::from_euler_angles(
                turns * std::f64::consts::TAU * s,
                0.3 * (9.0 * s).sin(),
                turns * 2.0 * s,
            ));
            positions.push(Vector3::new(offset + 0.4 * s, offset - 0.1 * s, offset));
        }
        crate::geometry::make_continuous(&mut orientations);
        positions
            .into_iter()
            .zip(orientations)
            .map(|(position, orientation)| {
                Pose {
                    position,
                    orientation,
                }
                .packed()
            })
            .collect()
    }

    fn pose(p: [f64; 3], rpy: [f64; 3]) -> PackedPose {
        Pose {
            position: Vector3::from(p),
            orientation: UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
        }
        .packed()
    }

    /// `x` moved by up to `size` in position and rotated by up to `size` radians.
    fn perturbed(x: &PackedPose, size: f64, rng: &mut StdRng) -> PackedPose {
        let mut v = || rng.random_range(-size..=size);
        let base = Pose::from_packed(x);
        Pose {
            position: base.position + Vector3::new(v(), v(), v()),
            orientation: UnitQuaternion::from_scaled_axis(Vector3::new(v(), v(), v()))
                * base.orientation,
        }
        .packed()
    }

    fn assert_same(index: &TrajectoryIndex, query: &PackedPose, hint: usize) {
        assert_eq!(
            index.closest(query, hint),
            index.closest_brute_force(query),
            "query {query:?}, hint {hint}"
        );
    }

    proptest! {
        #[test]
        fn closest_equals_brute_force(
            n in 1usize..300, phase in -1.0f64..1.0, hint in 0usize..400,
            x in -0.5f64..1.5, y in -0.5f64..0.5, z in -0.5f64..0.5,
            r in -2.0f64..2.0, pch in -2.0f64..2.0, yaw in -2.0f64..2.0,
        ) {
            let index = TrajectoryIndex::new(wiggly_trajectory(n, phase));
            let query = Pose { position: Vector3::new(x, y, z), orientation: UnitQuaternion::from_euler_angles(r, pch, yaw) }.packed();
            prop_assert_eq!(index.closest(&query, hint), index.closest_brute_force(&query));
        }

        #[test]
        fn closest_equals_brute_force_on_the_trajectory_itself(n in 2usize..200, k in 0usize..200, hint in 0usize..200) {
            let poses = wiggly_trajectory(n, 0.3);
            let query = poses[k % n];
            let index = TrajectoryIndex::new(poses);
            let found = index.closest(&query, hint);
            prop_assert_eq!(found, index.closest_brute_force(&query));
            // Distances are never negative: this is "exactly zero".
            prop_assert!(found.distance <= 0.0);
        }

        /// Queries near a pose (down to 1e-9, inside the `f32` bounds' slack) and far from the
        /// trajectory (up to a few metres and any rotation), any hint, on trajectories that
        /// spin through whole turns, hold still (runs of equal poses), sit far from the origin
        /// and have from 1 to 1100 poses (one, two and three levels above the leaves).
        #[test]
        fn closest_equals_brute_force_near_far_spinning_and_still(
            n in 1usize..1100, turns in 0.0f64..3.0, offset in prop::sample::select(vec![0.0, -3.0, 250.0, 1e5]),
            hold in prop::sample::select(vec![0usize, 1, 7, 20]), seed in any::<u64>(),
            near in prop::sample::select(vec![0.0, 1e-9, 1e-6, 1e-3, 0.05, 0.5, 3.0]),
        ) {
            let index = TrajectoryIndex::new(spinning_trajectory(n, turns, offset, hold));
            let mut rng = StdRng::seed_from_u64(seed);
            for _ in 0..8 {
                let k = rng.random_range(0..n);
                let query = perturbed(&index.poses()[k], near, &mut rng);
                let hint = rng.random_range(0..n + 10);
                prop_assert_eq!(index.closest(&query, hint), index.closest_brute_force(&query));
                // The same orientation with the other sign of the quaternion.
                let mut flipped = query;
                flipped[..4].iter_mut().for_each(|v| *v = -*v);
                prop_assert_eq!(index.closest(&flipped, hint), index.closest_brute_force(&flipped));
            }
        }

        /// The `f32` bounds never exceed the exact distance by the query's slack: pose lanes
        /// against `d_mag`, ball lanes against the closest pose of the ball.
        #[test]
        fn f32_bounds_stay_below_exact_distances(
            seed in any::<u64>(), size in prop::sample::select(vec![0.0, 1e-8, 1e-4, 0.02, 0.5, 2.0]),
            offset in prop::sample::select(vec![0.0, 40.0, 1e4]),
        ) {
            let mut rng = StdRng::seed_from_u64(seed);
            let centre = pose([offset, -offset, 0.5], [rng.random_range(-3.0..3.0), rng.random_range(-1.5..1.5), rng.random_range(-3.0..3.0)]);
            let poses: Vec<PackedPose> = (0..LANES).map(|_| perturbed(&centre, size, &mut rng)).collect();
            let scale = poses.iter().flat_map(|x| &x[4..]).fold(0.0f64, |m, c| m.max(c.abs()));
            let mut points = Lanes::EMPTY;
            let mut balls = Lanes::EMPTY;
            for (lane, x) in poses.iter().enumerate() {
                points.set(lane, &Ball::point(x));
                balls.set(lane, &Ball::around(&poses[..=lane]));
            }
            for _ in 0..16 {
                let base = poses[rng.random_range(0..LANES)];
                let query = perturbed(&base, *[0.0, 1e-7, 1e-3, 0.3, 3.0].get(rng.random_range(0..5)).unwrap_or(&0.0), &mut rng);
                let prepared = Query::new(&query, scale);
                let exact: Vec<f64> = poses.iter().map(|x| d_mag_packed(&query, x)).collect();
                for (lane, &b) in points.lower_bounds::<false>(&prepared).iter().enumerate() {
                    prop_assert!(f64::from(b) <= exact[lane] + prepared.slack, "point lane {lane}: {b} > {}", exact[lane]);
                }
                for (lane, &b) in balls.lower_bounds::<true>(&prepared).iter().enumerate() {
                    let least = exact[..=lane].iter().copied().fold(f64::INFINITY, f64::min);
                    prop_assert!(f64::from(b) <= least + prepared.slack, "ball lane {lane}: {b} > {least}");
                }
            }
        }
    }

    #[test]
    fn ties_go_to_the_smaller_index_like_brute_force() {
        let p = Pose::identity().packed();
        let index = TrajectoryIndex::new(vec![p; 40]);
        assert_eq!(index.closest(&p, 33).index, 0);
        // Equal distances from a query off the trajectory, in every leaf, hint in the last.
        let q = pose([0.1, 0.2, 0.3], [0.2, 0.1, 0.0]);
        for hint in [0, 7, 8, 39, 1000] {
            assert_same(&index, &q, hint);
        }
        // Two runs of equal poses: the first of the nearer run wins.
        let a = pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]);
        let b = pose([0.5, 0.0, 0.0], [0.0, 0.0, 0.0]);
        let poses: Vec<PackedPose> = (0..100).map(|k| if k % 30 < 15 { a } else { b }).collect();
        let index = TrajectoryIndex::new(poses);
        for query in [a, b, pose([0.25, 0.0, 0.0], [0.0, 0.0, 0.0])] {
            for hint in [0, 17, 50, 99] {
                assert_same(&index, &query, hint);
            }
        }
    }

    #[test]
    fn quaternion_signs_need_not_be_continuous() {
        // Every third pose with the other sign of its quaternion: the same orientations.
        let mut poses = spinning_trajectory(300, 1.5, 0.0, 5);
        for x in poses.iter_mut().step_by(3) {
            x[..4].iter_mut().for_each(|v| *v = -*v);
        }
        let index = TrajectoryIndex::new(poses);
        let mut rng = StdRng::seed_from_u64(11);
        for _ in 0..300 {
            let k = rng.random_range(0..300);
            let query = perturbed(&index.poses()[k], 0.2, &mut rng);
            assert_same(&index, &query, rng.random_range(0..300));
        }
    }

    #[test]
    fn tree_shapes_around_level_boundaries() {
        for n in [1, 2, 7, 8, 9, 63, 64, 65, 511, 512, 513, 4097] {
            let index = TrajectoryIndex::new(wiggly_trajectory(n, 0.2));
            assert_eq!(index.leaves.len(), n.div_ceil(BLOCK));
            assert_eq!(index.levels.last().map(Vec::len), Some(1));
            let mut rng = StdRng::seed_from_u64(n as u64);
            for _ in 0..50 {
                let k = rng.random_range(0..n);
                let query = perturbed(&index.poses()[k], 0.1, &mut rng);
                assert_same(&index, &query, rng.random_range(0..n));
                assert_same(&index, &query, k);
            }
        }
    }

    #[test]
    fn queries_outside_the_bounds_preconditions_match_brute_force() {
        let index = TrajectoryIndex::new(wiggly_trajectory(100, 0.0));
        let good = pose([0.5, 0.0, 0.0], [0.1, 0.2, 0.3]);
        let mut not_unit = good;
        not_unit[..4].iter_mut().for_each(|v| *v *= 1.001);
        let mut far = good;
        far[4] = 1e13;
        let mut nan = good;
        nan[5] = f64::NAN;
        let mut inf = good;
        inf[6] = f64::INFINITY;
        for query in [not_unit, far, nan, inf] {
            for hint in [0, 50, 99] {
                assert_same(&index, &query, hint);
            }
        }
        assert_eq!(
            index.closest(&nan, 3),
            Closest {
                index: 0,
                distance: f64::INFINITY
            }
        );
        // An index whose poses are not unit is searched by brute force.
        let mut poses = wiggly_trajectory(100, 0.0);
        poses[40][..4].iter_mut().for_each(|v| *v *= 1.01);
        let index = TrajectoryIndex::new(poses);
        assert!(!index.bounded);
        assert_same(&index, &good, 10);
    }

    /// The synthetic set streamed as a classifier does: every sample of held-out trajectories
    /// (another seed) against every training trajectory, the previous answer as the hint.
    #[test]
    fn synthetic_streams_match_brute_force_at_every_sample() {
        let set = |seed, trajectories| {
            TrainingSet::from_doc(generate(&SynthOptions {
                seed,
                conditions: 3,
                trajectories,
                rate_hz: 240.0,
            }))
            .unwrap()
        };
        let training = set(0, 2);
        let indexes: Vec<TrajectoryIndex> = training
            .conditions
            .iter()
            .flat_map(|c| &c.trajectories)
            .map(|t| TrajectoryIndex::new(t.poses.iter().map(Pose::packed).collect()))
            .collect();
        let held = set(5, 2);
        for stream in held.conditions.iter().flat_map(|c| &c.trajectories) {
            let mut hints = vec![0; indexes.len()];
            for p in &stream.poses {
                let query = p.packed();
                for (index, hint) in indexes.iter().zip(&mut hints) {
                    let found = index.closest(&query, *hint);
                    assert_eq!(found, index.closest_brute_force(&query));
                    *hint = found.index;
                }
            }
        }
    }

    #[test]
    fn arc_series_is_a_tight_lower_bound() {
        for k in 0..=2000 {
            let angle = std::f64::consts::FRAC_PI_2 * k as f64 / 2000.0;
            let m2 = 2.0 - 2.0 * angle.cos();
            let bound = f64::from(arc_bound_from_chord2(m2 as f32));
            assert!(bound <= angle + 1e-6, "{angle}: {bound}");
            assert!(bound >= angle * (1.0 - 0.0028) - 1e-6, "{angle}: {bound}");
        }
    }
}
