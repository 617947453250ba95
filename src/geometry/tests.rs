//! Geometry against `tests/fixtures/geometry.json` (pytransform3d + numpy) and property tests.

use approx::assert_relative_eq;
use nalgebra::{UnitQuaternion, Vector3};
use proptest::prelude::*;
use serde::Deserialize;

use super::*;

#[derive(Deserialize)]
struct FixturePose {
    position: [f64; 3],
    orientation: [f64; 4],
}

#[derive(Deserialize)]
struct Relative {
    dq: [f64; 8],
    position: [f64; 3],
}

#[derive(Deserialize)]
struct Case {
    a: FixturePose,
    b: FixturePose,
    dq_a: [f64; 8],
    dq_b: [f64; 8],
    product_ab: [f64; 8],
    relative_ab: Relative,
    d_arc: f64,
    d_mag: f64,
    tangent_basis_a: [[f64; 3]; 4],
    v: [f64; 3],
    projection_a_v: [f64; 4],
    tangent_a_b: Option<[f64; 3]>,
}

#[derive(Deserialize)]
struct Fixture {
    cases: Vec<Case>,
}

fn cases() -> Vec<Case> {
    let text = include_str!("../../tests/fixtures/geometry.json");
    serde_json::from_str::<Fixture>(text).unwrap().cases
}

fn pose(p: &FixturePose) -> Pose {
    Pose::from_arrays(p.position, p.orientation)
}

/// Dual quaternions are equal up to the overall sign (both represent the same pose).
fn assert_dq_eq(actual: [f64; 8], expected: [f64; 8], tol: f64) {
    let s = if actual[..4]
        .iter()
        .zip(&expected[..4])
        .map(|(a, b)| a * b)
        .sum::<f64>()
        < 0.0
    {
        -1.0
    } else {
        1.0
    };
    for i in 0..8 {
        assert_relative_eq!(s * actual[i], expected[i], epsilon = tol);
    }
}

#[test]
fn dual_quaternions_match_pytransform3d() {
    for (n, c) in cases().iter().enumerate() {
        let (a, b) = (pose(&c.a), pose(&c.b));
        let (da, db) = (a.to_dual_quaternion(), b.to_dual_quaternion());
        assert_dq_eq(dual_quaternion_array(&da), c.dq_a, 1e-12);
        assert_dq_eq(dual_quaternion_array(&db), c.dq_b, 1e-12);
        assert_dq_eq(dual_quaternion_array(&(da * db)), c.product_ab, 1e-12);
        let rel = relative(&da, &db);
        assert_dq_eq(dual_quaternion_array(&rel), c.relative_ab.dq, 1e-12);
        let back = Pose::from_dual_quaternion(&rel);
        for i in 0..3 {
            assert_relative_eq!(back.position[i], c.relative_ab.position[i], epsilon = 1e-12);
        }
        let _ = n;
    }
}

#[test]
fn distances_match_fixture_in_both_forms() {
    for c in cases() {
        let (a, b) = (pose(&c.a), pose(&c.b));
        assert_relative_eq!(
            d_arc(&a.orientation, &b.orientation),
            c.d_arc,
            epsilon = 1e-9
        );
        assert_relative_eq!(d_mag(&a, &b), c.d_mag, epsilon = 1e-9);
        assert_relative_eq!(
            d_mag_packed(&a.packed(), &b.packed()),
            c.d_mag,
            epsilon = 1e-9
        );
        let dual = d_mag_dual(&a.to_dual_quaternion(), &b.to_dual_quaternion());
        assert_relative_eq!(dual, c.d_mag, epsilon = 1e-9);
    }
}

#[test]
fn tangent_basis_projection_and_tangent_match_fixture() {
    let mut null_tangents = 0;
    for c in cases() {
        let (a, b) = (pose(&c.a), pose(&c.b));
        let basis = tangent_basis(&a.orientation);
        for r in 0..4 {
            for col in 0..3 {
                assert_relative_eq!(basis[(r, col)], c.tangent_basis_a[r][col], epsilon = 1e-12);
            }
        }
        let projected = project(&a.orientation, &Vector3::from(c.v));
        let q = projected.quaternion();
        let got = [q.w, q.i, q.j, q.k];
        for i in 0..4 {
            assert_relative_eq!(got[i], c.projection_a_v[i], epsilon = 1e-12);
        }
        match (tangent(&a.orientation, &b.orientation), c.tangent_a_b) {
            (Some(v), Some(expected)) => {
                for i in 0..3 {
                    assert_relative_eq!(v[i], expected[i], epsilon = 1e-9, max_relative = 1e-9);
                }
            }
            (None, None) => null_tangents += 1,
            (got, expected) => panic!("tangent {got:?}, fixture {expected:?}"),
        }
    }
    assert!(
        null_tangents >= 1,
        "the fixture's orthogonal case was not exercised"
    );
}

#[test]
fn make_continuous_flips_to_the_previous_hemisphere() {
    let q = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
    let mut qs = vec![q, UnitQuaternion::new_unchecked(-q.into_inner()), q];
    make_continuous(&mut qs);
    for w in qs.windows(2) {
        assert!(quat_dot(&w[0], &w[1]) > 0.0);
    }
}

#[test]
fn d_arc_is_accurate_near_zero() {
    let a = UnitQuaternion::from_euler_angles(0.4, -0.2, 1.0);
    let tiny = 1e-9;
    let b = a * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 2.0 * tiny);
    // arccos alone would give ~1e-8 or 0 here; the stable form recovers half the angle.
    assert_relative_eq!(d_arc(&a, &b), tiny, max_relative = 1e-6);
}

#[test]
fn velocity_targets_reject_non_increasing_time() {
    let p = Pose::identity();
    let err = velocity_targets(&[0.0, 0.1, 0.1], &[p, p, p]).unwrap_err();
    assert_eq!(
        err,
        motion::MotionError::NonIncreasingTime { index: 2, dt: 0.0 }
    );
}

fn arb_quaternion() -> impl Strategy<Value = UnitQuaternion<f64>> {
    (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0)
        .prop_filter("non-zero", |(w, x, y, z)| {
            w * w + x * x + y * y + z * z > 1e-3
        })
        .prop_map(|(w, x, y, z)| {
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
        })
}

fn arb_pose() -> impl Strategy<Value = Pose> {
    (arb_quaternion(), -2.0f64..2.0, -2.0f64..2.0, -2.0f64..2.0).prop_map(|(q, x, y, z)| Pose {
        position: Vector3::new(x, y, z),
        orientation: q,
    })
}

fn negated(p: &Pose) -> Pose {
    Pose {
        position: p.position,
        orientation: UnitQuaternion::new_unchecked(-p.orientation.into_inner()),
    }
}

proptest! {
    #[test]
    fn d_mag_forms_agree(a in arb_pose(), b in arb_pose()) {
        let dual = d_mag_dual(&a.to_dual_quaternion(), &b.to_dual_quaternion());
        prop_assert!((d_mag(&a, &b) - dual).abs() < 1e-9);
        prop_assert!((d_mag_packed(&a.packed(), &b.packed()) - dual).abs() < 1e-9);
    }

    #[test]
    fn distances_are_invariant_under_quaternion_sign(a in arb_pose(), b in arb_pose()) {
        let d = d_mag(&a, &b);
        prop_assert!((d_mag(&negated(&a), &b) - d).abs() < 1e-12);
        prop_assert!((d_mag(&a, &negated(&b)) - d).abs() < 1e-12);
        prop_assert!((d_mag_dual(&negated(&a).to_dual_quaternion(), &b.to_dual_quaternion()) - d).abs() < 1e-9);
    }

    #[test]
    fn d_arc_is_a_metric_on_rotations(a in arb_quaternion(), b in arb_quaternion(), c in arb_quaternion()) {
        let ab = d_arc(&a, &b);
        prop_assert!((0.0..=std::f64::consts::FRAC_PI_2 + 1e-12).contains(&ab));
        prop_assert!(d_arc(&a, &a) < 1e-12);
        prop_assert!((ab - d_arc(&b, &a)).abs() < 1e-12);
        prop_assert!(d_arc(&a, &c) <= ab + d_arc(&b, &c) + 1e-9);
    }

    #[test]
    fn projection_and_tangent_round_trip(q in arb_quaternion(), x in -3.0f64..3.0, y in -3.0f64..3.0, z in -3.0f64..3.0) {
        let v = Vector3::new(x, y, z);
        let moved = project(&q, &v);
        let back = tangent(&q, &moved).unwrap();
        prop_assert!((back - v).norm() < 1e-9 * (1.0 + v.norm()));
    }

    #[test]
    fn rollout_of_true_velocities_reproduces_the_trajectory(
        start in arb_pose(),
        steps in proptest::collection::vec((-0.2f64..0.2, -0.2f64..0.2, -0.2f64..0.2, -0.05f64..0.05, -0.05f64..0.05, -0.05f64..0.05, 0.002f64..0.02), 2..40),
    ) {
        let mut t = vec![0.0];
        let mut poses = vec![start];
        for (rx, ry, rz, px, py, pz, dt) in steps {
            let last = *poses.last().unwrap();
            let rot = UnitQuaternion::from_scaled_axis(Vector3::new(rx, ry, rz));
            poses.push(Pose { position: last.position + Vector3::new(px, py, pz), orientation: last.orientation * rot });
            t.push(t.last().unwrap() + dt);
        }
        let mut orientations: Vec<_> = poses.iter().map(|p| p.orientation).collect();
        make_continuous(&mut orientations);
        for (p, q) in poses.iter_mut().zip(orientations) { p.orientation = q; }
        let targets = velocity_targets(&t, &poses).unwrap();
        let mut current = poses[0];
        for (k, v) in targets.values.iter().enumerate() {
            current = rollout_step(&current, v, t[k + 1] - t[k]);
            prop_assert!(d_mag(&current, &poses[k + 1]) < 1e-9);
        }
    }
}
