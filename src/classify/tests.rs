//! The classifier's own code path against `tests/fixtures/mahalanobis.json`, and streams.

use approx::assert_relative_eq;
use serde::Deserialize;

use super::*;
use crate::geometry::Pose;

#[derive(Deserialize)]
struct FixturePose {
    position: [f64; 3],
    orientation: [f64; 4],
}

#[derive(Deserialize)]
struct Params {
    sigma_f: f64,
    length_scale: f64,
    sigma_n: f64,
}

#[derive(Deserialize)]
struct Case {
    query: FixturePose,
    closest: Vec<FixturePose>,
    params: Params,
    #[serde(rename = "min_eigenvalue_of_K")]
    min_eigenvalue_of_k: f64,
    d_mahalanobis: f64,
}

#[derive(Deserialize)]
struct Fixture {
    cases: Vec<Case>,
}

fn packed(p: &FixturePose) -> PackedPose {
    Pose::from_arrays(p.position, p.orientation).packed()
}

#[test]
fn paper_similarity_reproduces_the_mahalanobis_fixture() {
    let fixture: Fixture =
        serde_json::from_str(include_str!("../../tests/fixtures/mahalanobis.json")).unwrap();
    let mut indefinite = 0;
    for case in &fixture.cases {
        // Each closest pose is the only pose of its own training trajectory, so the search must
        // return exactly it and the similarity sees the fixture's inputs.
        let hyper = Hyperparameters {
            sigma_f: case.params.sigma_f,
            length_rot: case.params.length_scale,
            length_pos: case.params.length_scale,
            sigma_n: case.params.sigma_n,
        };
        let condition = ConditionIndex {
            label: "fixture".into(),
            trajectories: case
                .closest
                .iter()
                .map(|c| TrajectoryIndex::new(vec![packed(c)]))
                .collect(),
            kernel: KernelKind::Paper,
            hyper,
        };
        let classifier = Classifier::new(
            vec![condition],
            Similarity::Paper,
            DecisionParams::default(),
        );
        let mut stream = classifier.stream(DecisionParams::default());
        let mut out = Vec::new();
        classifier.update(&mut stream, &packed(&case.query), 0.0, &mut out);
        let d_m = 1.0 / stream.scores()[0];
        if case.min_eigenvalue_of_k < 0.0 {
            // K's near-zero eigenvalues are round-off (~1e-10) and clipping them at 0 before
            // adding sn^2 = 0.0025 amplifies that by 1/sn^2: two correct eigensolvers agree to
            // ~1e-7 here (measured: 4e-8), not to machine precision.
            assert_relative_eq!(d_m, case.d_mahalanobis, max_relative = 1e-6);
            indefinite += 1;
        } else {
            assert_relative_eq!(d_m, case.d_mahalanobis, max_relative = 1e-10);
        }
    }
    assert!(
        indefinite >= 2,
        "the fixture's indefinite cases were not exercised"
    );
}

fn line_condition(label: &str, offset: f64) -> ConditionIndex {
    let traj = |shift: f64| {
        TrajectoryIndex::new(
            (0..50)
                .map(|k| {
                    Pose::from_arrays([k as f64 * 0.01, offset + shift, 0.0], [1.0, 0.0, 0.0, 0.0])
                        .packed()
                })
                .collect(),
        )
    };
    ConditionIndex {
        label: label.into(),
        trajectories: vec![traj(0.0), traj(0.005), traj(-0.005)],
        kernel: KernelKind::Paper,
        hyper: Hyperparameters {
            sigma_f: 1.0,
            length_rot: 0.3,
            length_pos: 0.3,
            sigma_n: 0.05,
        },
    }
}

#[test]
fn a_stream_along_one_condition_nominates_it_and_tracks_the_phase() {
    // Not `paper`: its d_M measures the spread of the distances (equal here by construction),
    // the weakness SPEC 6 records.
    for similarity in [
        Similarity::Nearest,
        Similarity::Softmax { temperature: 0.02 },
    ] {
        let classifier = Classifier::new(
            vec![
                line_condition("a", 0.0),
                line_condition("b", 0.1),
                line_condition("c", -0.1),
            ],
            similarity,
            DecisionParams::default(),
        );
        let mut stream = classifier.stream(DecisionParams::default());
        let mut out = Vec::new();
        let mut nominated = None;
        for k in 0..50 {
            let pose =
                Pose::from_arrays([k as f64 * 0.01, 0.09, 0.0], [1.0, 0.0, 0.0, 0.0]).packed();
            classifier.update(&mut stream, &pose, k as f64 / 100.0, &mut out);
            for d in &out {
                if let Decision::Nominated { condition, .. } = d {
                    nominated = Some((*condition, k));
                }
            }
        }
        let (condition, _) =
            nominated.unwrap_or_else(|| panic!("{} nominated nothing", similarity.name()));
        assert_eq!(
            classifier.conditions()[condition].label,
            "b",
            "{}",
            similarity.name()
        );
        assert_relative_eq!(classifier.phase(&stream, condition), 1.0, epsilon = 1e-12);
        assert_eq!(classifier.horizon(&stream, condition), 0);
        assert_eq!(stream.step(), 50);
    }
}

#[test]
fn update_does_not_allocate_after_the_first_sample() {
    // Capacity of every buffer is fixed after the first sample; checked by comparing pointers.
    let classifier = Classifier::new(
        vec![line_condition("a", 0.0), line_condition("b", 0.1)],
        Similarity::Paper,
        DecisionParams {
            warmup: 1000,
            ..DecisionParams::default()
        },
    );
    let mut stream = classifier.stream(*classifier.defaults());
    let mut out = Vec::with_capacity(8);
    let pose = Pose::identity().packed();
    classifier.update(&mut stream, &pose, 0.0, &mut out);
    let before = (stream.scratch_ptrs(), out.as_ptr());
    for k in 1..100 {
        classifier.update(&mut stream, &pose, k as f64, &mut out);
    }
    assert_eq!(before, (stream.scratch_ptrs(), out.as_ptr()));
}
