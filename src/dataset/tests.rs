use super::*;

fn sample(t: f64) -> SampleDoc {
    SampleDoc {
        t,
        position: [0.1 * t, 0.2, 1.0],
        orientation: [1.0, 0.0, 0.0, 0.0],
    }
}

fn trajectory(id: Option<&str>, n: usize) -> TrajectoryDoc {
    TrajectoryDoc {
        id: id.map(str::to_owned),
        samples: (0..n).map(|k| sample(k as f64 * 0.01)).collect(),
    }
}

fn condition(label: &str) -> ConditionDoc {
    ConditionDoc {
        label: label.to_owned(),
        trajectories: vec![trajectory(None, 5), trajectory(None, 4)],
    }
}

fn good() -> TrainingSetDoc {
    TrainingSetDoc {
        name: Some("test".to_owned()),
        source: None,
        note: None,
        conditions: vec![condition("b-l"), condition("t-r")],
    }
}

fn issues(doc: TrainingSetDoc) -> Vec<ValidationIssue> {
    TrainingSet::from_doc(doc).unwrap_err().issues
}

fn pointers(doc: TrainingSetDoc) -> Vec<String> {
    issues(doc).into_iter().map(|i| i.pointer).collect()
}

fn samples_mut(doc: &mut TrainingSetDoc, c: usize, j: usize) -> &mut Vec<SampleDoc> {
    &mut doc.conditions[c].trajectories[j].samples
}

#[test]
fn a_good_set_validates_and_gets_default_ids() {
    let set = TrainingSet::from_doc(good()).unwrap();
    assert_eq!(set.name, "test");
    assert_eq!(set.conditions[1].trajectories[1].id, "t-r-1");
    assert_eq!(set.total_samples(), 18);
    assert_eq!(set.conditions[0].trajectories[0].t.len(), 5);
}

#[test]
fn try_from_is_from_doc() {
    let set: TrainingSet = good().try_into().unwrap();
    assert_eq!(set, TrainingSet::from_doc(good()).unwrap());
}

#[test]
fn a_set_without_a_name_is_called_unnamed() {
    let mut doc = good();
    doc.name = None;
    assert_eq!(TrainingSet::from_doc(doc).unwrap().name, DEFAULT_NAME);
}

#[test]
fn a_quaternion_far_from_unit_is_rejected_with_its_pointer() {
    let mut doc = good();
    samples_mut(&mut doc, 1, 0)[2].orientation = [0.5, 0.0, 0.0, 0.0];
    let issues = issues(doc);
    assert_eq!(issues.len(), 1);
    assert_eq!(
        issues[0].pointer,
        "/conditions/1/trajectories/0/samples/2/orientation"
    );
    assert!(issues[0].message.contains("0.5"), "{}", issues[0].message);
    assert_eq!(issues[0].line, None);
}

#[test]
fn a_zero_quaternion_is_rejected() {
    let mut doc = good();
    samples_mut(&mut doc, 0, 1)[0].orientation = [0.0; 4];
    assert_eq!(
        pointers(doc),
        ["/conditions/0/trajectories/1/samples/0/orientation"]
    );
}

#[test]
fn a_quaternion_within_the_tolerance_is_normalised_silently() {
    let mut doc = good();
    samples_mut(&mut doc, 0, 0)[1].orientation = [1.0009, 0.0, 0.0, 0.0];
    samples_mut(&mut doc, 0, 0)[2].orientation = [0.0, 0.0, 0.0, 0.9992];
    let set = TrainingSet::from_doc(doc).unwrap();
    for pose in &set.conditions[0].trajectories[0].poses {
        approx::assert_abs_diff_eq!(pose.orientation.quaternion().norm(), 1.0, epsilon = 1e-12);
    }
}

#[test]
fn a_quaternion_just_outside_the_tolerance_is_rejected() {
    let mut doc = good();
    samples_mut(&mut doc, 0, 0)[1].orientation = [1.0011, 0.0, 0.0, 0.0];
    assert_eq!(pointers(doc).len(), 1);
}

#[test]
fn a_non_finite_number_is_rejected_with_the_pointer_of_its_component() {
    let mut doc = good();
    samples_mut(&mut doc, 0, 0)[1].position[2] = f64::NAN;
    samples_mut(&mut doc, 0, 0)[3].orientation[1] = f64::INFINITY;
    samples_mut(&mut doc, 1, 1)[3].t = f64::NEG_INFINITY;
    assert_eq!(
        pointers(doc),
        [
            "/conditions/0/trajectories/0/samples/1/position/2",
            "/conditions/0/trajectories/0/samples/3/orientation/1",
            "/conditions/1/trajectories/1/samples/3/t",
        ]
    );
}

#[test]
fn time_that_does_not_increase_is_rejected_naming_the_sample_and_both_times() {
    let mut doc = good();
    samples_mut(&mut doc, 1, 0)[3].t = 0.02;
    let issues = issues(doc);
    assert_eq!(issues.len(), 1);
    assert_eq!(
        issues[0].pointer,
        "/conditions/1/trajectories/0/samples/3/t"
    );
    let message = &issues[0].message;
    assert!(message.contains("sample 3"), "{message}");
    assert!(message.contains("t = 0.02"), "{message}");
    assert!(message.contains("sample 2"), "{message}");
}

#[test]
fn a_trajectory_with_two_samples_is_rejected() {
    let mut doc = good();
    doc.conditions[0].trajectories[1] = trajectory(None, 2);
    let issues = issues(doc);
    assert_eq!(issues.len(), 1);
    assert_eq!(issues[0].pointer, "/conditions/0/trajectories/1/samples");
    assert!(issues[0].message.contains("2 samples"));
}

#[test]
fn a_condition_with_one_trajectory_is_rejected() {
    let mut doc = good();
    doc.conditions[1].trajectories.pop();
    assert_eq!(pointers(doc), ["/conditions/1/trajectories"]);
}

#[test]
fn a_set_without_conditions_is_rejected() {
    let mut doc = good();
    doc.conditions.clear();
    assert_eq!(pointers(doc), ["/conditions"]);
}

#[test]
fn an_empty_label_is_rejected() {
    let mut doc = good();
    doc.conditions[1].label = " ".to_owned();
    assert_eq!(pointers(doc), ["/conditions/1/label"]);
}

#[test]
fn a_repeated_label_is_rejected_naming_the_first_use() {
    let mut doc = good();
    doc.conditions.push(condition("b-l"));
    let issues = issues(doc);
    assert_eq!(issues.len(), 1);
    assert_eq!(issues[0].pointer, "/conditions/2/label");
    assert!(issues[0].message.contains("condition 0"));
}

#[test]
fn a_repeated_trajectory_id_is_rejected() {
    let mut doc = good();
    doc.conditions[0].trajectories = vec![
        trajectory(Some("x"), 3),
        trajectory(Some("y"), 3),
        trajectory(Some("x"), 3),
    ];
    assert_eq!(pointers(doc), ["/conditions/0/trajectories/2/id"]);
}

#[test]
fn an_explicit_id_that_equals_a_default_id_is_a_repeat() {
    let mut doc = good();
    doc.conditions[0].trajectories = vec![trajectory(Some("b-l-1"), 3), trajectory(None, 3)];
    assert_eq!(pointers(doc), ["/conditions/0/trajectories/1/id"]);
}

#[test]
fn an_empty_trajectory_id_is_rejected() {
    let mut doc = good();
    doc.conditions[0].trajectories[0].id = Some(String::new());
    assert_eq!(pointers(doc), ["/conditions/0/trajectories/0/id"]);
}

#[test]
fn ids_may_repeat_across_conditions() {
    let mut doc = good();
    for c in &mut doc.conditions {
        c.trajectories[0].id = Some("same".to_owned());
    }
    assert!(TrainingSet::from_doc(doc).is_ok());
}

#[test]
fn three_bad_samples_give_three_issues_in_one_error() {
    let mut doc = good();
    samples_mut(&mut doc, 0, 0)[4].orientation = [2.0, 0.0, 0.0, 0.0];
    samples_mut(&mut doc, 0, 1)[1].t = -1.0;
    samples_mut(&mut doc, 1, 1)[0].position[0] = f64::NAN;
    let errors = TrainingSet::from_doc(doc).unwrap_err();
    assert_eq!(errors.total(), 3);
    let pointers: Vec<&str> = errors.issues.iter().map(|i| i.pointer.as_str()).collect();
    assert_eq!(
        pointers,
        [
            "/conditions/0/trajectories/0/samples/4/orientation",
            "/conditions/0/trajectories/1/samples/1/t",
            "/conditions/1/trajectories/1/samples/0/position/0",
        ]
    );
    let text = errors.to_string();
    assert!(text.starts_with("invalid training set: 3 issues"), "{text}");
    for p in pointers {
        assert!(text.contains(p), "{text}");
    }
}

#[test]
fn every_kind_of_problem_is_reported_together() {
    let mut doc = good();
    doc.conditions[0].label = String::new();
    doc.conditions[1].trajectories.pop();
    doc.conditions[1].trajectories[0].samples.truncate(1);
    doc.conditions.push(condition("t-r"));
    let got = pointers(doc);
    assert_eq!(
        got,
        [
            "/conditions/0/label",
            "/conditions/1/trajectories",
            "/conditions/1/trajectories/0/samples",
            "/conditions/2/label",
        ]
    );
}

#[test]
fn limits_exceeded_are_issues_like_any_other() {
    let limits = Limits {
        max_conditions: 1,
        max_trajectories_per_condition: 1,
        max_samples_per_trajectory: 4,
        max_total_samples: 10,
        max_issues: 100,
    };
    let got: Vec<String> = TrainingSet::from_doc_with(good(), &limits)
        .unwrap_err()
        .issues
        .into_iter()
        .map(|i| i.pointer)
        .collect();
    assert_eq!(
        got,
        [
            "/conditions",
            "/conditions",
            "/conditions/0/trajectories",
            "/conditions/0/trajectories/0/samples",
            "/conditions/1/trajectories",
            "/conditions/1/trajectories/0/samples",
        ]
    );
}

#[test]
fn the_default_limits_are_generous() {
    let limits = Limits::default();
    assert_eq!(limits.max_conditions, 64);
    assert_eq!(limits.max_trajectories_per_condition, 1_000);
    assert_eq!(limits.max_samples_per_trajectory, 20_000);
    assert_eq!(limits.max_total_samples, 2_000_000);
}

#[test]
fn issues_beyond_the_limit_are_counted_not_listed() {
    let mut doc = good();
    for s in samples_mut(&mut doc, 0, 0) {
        s.orientation = [0.0; 4];
    }
    let limits = Limits {
        max_issues: 2,
        ..Limits::default()
    };
    let errors = TrainingSet::from_doc_with(doc, &limits).unwrap_err();
    assert_eq!(errors.issues.len(), 2);
    assert_eq!(errors.omitted, 3);
    assert!(errors.to_string().contains("and 3 more"));
}

#[test]
fn orientation_signs_are_made_continuous() {
    let mut doc = good();
    let h = std::f64::consts::FRAC_1_SQRT_2;
    samples_mut(&mut doc, 0, 0)[1].orientation = [-1.0, 0.0, 0.0, 0.0];
    samples_mut(&mut doc, 0, 0)[2].orientation = [-h, -h, 0.0, 0.0];
    let set = TrainingSet::from_doc(doc).unwrap();
    let poses = &set.conditions[0].trajectories[0].poses;
    for w in poses.windows(2) {
        assert!(crate::geometry::quat_dot(&w[0].orientation, &w[1].orientation) >= 0.0);
    }
    approx::assert_abs_diff_eq!(poses[1].orientation.quaternion().w, 1.0);
}

#[test]
fn to_doc_round_trips_a_validated_set() {
    let set = TrainingSet::from_doc(good()).unwrap();
    let again = TrainingSet::from_doc(set.to_doc()).unwrap();
    assert_eq!(set, again);
}

#[test]
fn the_summary_counts_samples_and_gives_the_median_rate() {
    let mut doc = good();
    // One irregular interval must not move the median.
    samples_mut(&mut doc, 0, 0)[4].t = 0.5;
    let summary = TrainingSet::from_doc(doc).unwrap().summary();
    assert_eq!(summary.total_samples, 18);
    assert_eq!(summary.conditions.len(), 2);
    let c = &summary.conditions[0];
    assert_eq!((c.label.as_str(), c.trajectories, c.samples), ("b-l", 2, 9));
    approx::assert_relative_eq!(c.median_rate_hz, 100.0, max_relative = 1e-9);
}

#[test]
fn dedup_drops_repeated_rows_and_keeps_the_first_of_each_run() {
    let mut doc = good();
    let samples = samples_mut(&mut doc, 0, 0);
    samples.push(sample(0.05));
    // 0.00, 0.01, 0.02, 0.03, 0.04, 0.05: make 0.01 and 0.02 repeat 0.00, 0.05 repeat 0.04.
    for k in [1, 2] {
        samples[k].position = samples[0].position;
    }
    samples[5].position = samples[4].position;
    let mut set = TrainingSet::from_doc(doc).unwrap();
    assert_eq!(set.dedup_repeated(), 3);
    assert_eq!(set.conditions[0].trajectories[0].t, [0.0, 0.03, 0.04]);
    assert_eq!(set.dedup_repeated(), 0);
}

#[test]
fn dedup_never_leaves_fewer_than_three_samples() {
    let mut doc = good();
    let samples = samples_mut(&mut doc, 0, 1);
    let first = samples[0].position;
    for s in samples.iter_mut() {
        s.position = first;
    }
    let mut set = TrainingSet::from_doc(doc).unwrap();
    assert_eq!(set.dedup_repeated(), 0);
    assert_eq!(set.conditions[0].trajectories[1].len(), 4);
}

#[test]
fn dedup_keeps_samples_that_differ_only_in_orientation() {
    let mut doc = good();
    let samples = samples_mut(&mut doc, 0, 0);
    samples[1].position = samples[0].position;
    samples[1].orientation = [0.0, 1.0, 0.0, 0.0];
    let mut set = TrainingSet::from_doc(doc).unwrap();
    assert_eq!(set.dedup_repeated(), 0);
}

// ---- JSON and CSV ----

#[test]
fn malformed_json_is_reported_with_line_and_column() {
    let err = parse_json(b"{\"conditions\": [\n  {\"label\": 3}]}").unwrap_err();
    match err {
        LoadError::Json {
            line,
            column,
            pointer,
            ..
        } => {
            assert_eq!((line, column), (2, 13));
            assert_eq!(pointer, "/conditions/0/label");
        }
        other => panic!("{other}"),
    }
}

#[test]
fn a_sample_of_the_wrong_shape_in_json_is_reported_with_its_pointer() {
    let text = br#"{"conditions": [{"label": "a", "trajectories": [{"samples": [
        {"t": 0, "position": [0, 0, 0], "orientation": [1, 0, 0, 0]},
        {"t": "soon", "position": [0, 0], "orientation": [1, 0, 0, 0]}]}]}]}"#;
    let err = parse_json(text).unwrap_err();
    assert!(
        err.to_string()
            .contains("(/conditions/0/trajectories/0/samples/1/t)"),
        "{err}"
    );
}

#[test]
fn trailing_characters_after_the_json_document_are_an_error() {
    let mut bytes = serde_json::to_vec(&good()).unwrap();
    bytes.extend_from_slice(b" x");
    assert!(matches!(
        parse_json(&bytes),
        Err(LoadError::Json { line: 1, .. })
    ));
}

#[test]
fn json_input_round_trips_through_serde() {
    let bytes = serde_json::to_vec(&good()).unwrap();
    let set = read_training_set(&bytes, Format::Json, &Limits::default()).unwrap();
    assert_eq!(set, TrainingSet::from_doc(good()).unwrap());
}

fn csv_text(doc: &TrainingSetDoc) -> String {
    let mut out = Vec::new();
    write_csv(doc, &mut out).unwrap();
    String::from_utf8(out).unwrap()
}

#[test]
fn csv_round_trips_a_set() {
    let text = csv_text(&good());
    assert!(text.starts_with("condition,trajectory,t,x,y,z,qw,qx,qy,qz\nb-l,b-l-0,0,"));
    let mut set = parse_csv(text.as_bytes())
        .unwrap()
        .validate(&Limits::default())
        .unwrap();
    set.name = "test".to_owned();
    assert_eq!(set, TrainingSet::from_doc(good()).unwrap());
}

#[test]
fn csv_rows_are_grouped_by_condition_then_trajectory_in_order_of_first_appearance() {
    let text = "condition,trajectory,t,x,y,z,qw,qx,qy,qz\n\
                u,a,0,0,0,0,1,0,0,0\n\
                v,c,0,0,0,0,1,0,0,0\n\
                u,b,0,0,0,0,1,0,0,0\n\
                u,a,1,0,0,0,1,0,0,0\n\
                v,c,1,0,0,0,1,0,0,0\n";
    let csv = parse_csv(text.as_bytes()).unwrap();
    let doc = &csv.doc;
    assert_eq!(doc.conditions.len(), 2);
    assert_eq!(doc.conditions[0].label, "u");
    let ids: Vec<_> = doc.conditions[0]
        .trajectories
        .iter()
        .map(|t| t.id.clone().unwrap())
        .collect();
    assert_eq!(ids, ["a", "b"]);
    assert_eq!(doc.conditions[0].trajectories[0].samples.len(), 2);
    assert_eq!(csv.line_of_sample(0, 0, 1), Some(5));
    assert_eq!(csv.line_of_sample(1, 0, 1), Some(6));
}

#[test]
#[allow(clippy::float_cmp)] // small integers parse exactly
fn csv_columns_may_come_in_any_order() {
    let text = "t,condition,trajectory,qw,qx,qy,qz,x,y,z\n0.5,u,a,1,0,0,0,1,2,3\n";
    let doc = parse_csv(text.as_bytes()).unwrap().doc;
    let s = &doc.conditions[0].trajectories[0].samples[0];
    assert_eq!(s.position, [1.0, 2.0, 3.0]);
    assert_eq!(s.orientation, [1.0, 0.0, 0.0, 0.0]);
    approx::assert_abs_diff_eq!(s.t, 0.5);
}

#[test]
fn a_csv_cell_that_is_not_a_number_names_its_line_and_column() {
    let text = "condition,trajectory,t,x,y,z,qw,qx,qy,qz\n\
                u,a,0,0,0,0,1,0,0,0\n\
                u,a,1,0,zero,0,1,0,0,0\n";
    match parse_csv(text.as_bytes()).unwrap_err() {
        LoadError::Csv {
            line,
            column,
            message,
        } => {
            assert_eq!(line, Some(3));
            assert_eq!(column.as_deref(), Some("y"));
            assert!(message.contains("zero"));
        }
        other => panic!("{other}"),
    }
}

#[test]
fn a_csv_row_with_too_few_fields_names_its_line() {
    let text = "condition,trajectory,t,x,y,z,qw,qx,qy,qz\nu,a,0,0,0,0,1,0,0,0\nu,a,1,0\n";
    let err = parse_csv(text.as_bytes()).unwrap_err();
    assert!(matches!(err, LoadError::Csv { line: Some(3), .. }), "{err}");
    assert!(err.to_string().contains("line 3"), "{err}");
}

#[test]
fn a_csv_header_without_a_column_is_rejected() {
    let text = "condition,trajectory,t,x,y,qw,qx,qy,qz\n";
    let err = parse_csv(text.as_bytes()).unwrap_err();
    match err {
        LoadError::Csv { line, column, .. } => {
            assert_eq!(line, Some(1));
            assert_eq!(column.as_deref(), Some("z"));
        }
        other => panic!("{other}"),
    }
}

#[test]
fn a_csv_header_with_an_unknown_column_is_rejected() {
    let text = "condition,trajectory,t,x,y,z,qw,qx,qy,qz,extra\n";
    let err = parse_csv(text.as_bytes()).unwrap_err();
    assert!(err.to_string().contains("extra"), "{err}");
}

#[test]
fn validation_issues_from_csv_name_the_line() {
    let mut doc = good();
    samples_mut(&mut doc, 0, 1)[2].orientation = [0.0, 0.0, 3.0, 0.0];
    samples_mut(&mut doc, 1, 0)[1].t = 0.0;
    let text = csv_text(&doc);
    let errors = parse_csv(text.as_bytes())
        .unwrap()
        .validate(&Limits::default())
        .unwrap_err();
    // Header is line 1; condition 0 has 5 + 4 rows (lines 2-10), so trajectory 1 starts at
    // line 7 and its sample 2 is line 9; condition 1 starts at line 11, its sample 1 is line 12.
    let lines: Vec<_> = errors.issues.iter().map(|i| i.line).collect();
    assert_eq!(lines, [Some(9), Some(12)]);
    assert_eq!(
        errors.issues[0].pointer,
        "/conditions/0/trajectories/1/samples/2/orientation"
    );
    assert!(errors.to_string().contains("line 9"));
}

#[test]
fn a_condition_level_issue_from_csv_names_the_conditions_first_line() {
    let text = "condition,trajectory,t,x,y,z,qw,qx,qy,qz\n\
                u,a,0,0,0,0,1,0,0,0\n\
                u,a,1,0,0,0,1,0,0,0\n\
                u,a,2,0,0,0,1,0,0,0\n";
    let errors = parse_csv(text.as_bytes())
        .unwrap()
        .validate(&Limits::default())
        .unwrap_err();
    assert_eq!(errors.issues.len(), 1);
    assert_eq!(errors.issues[0].pointer, "/conditions/0/trajectories");
    assert_eq!(errors.issues[0].line, Some(2));
}

#[test]
fn an_empty_trajectory_cell_means_no_id() {
    let text = "condition,trajectory,t,x,y,z,qw,qx,qy,qz\n\
                u,,0,0,0,0,1,0,0,0\n";
    let doc = parse_csv(text.as_bytes()).unwrap().doc;
    assert_eq!(doc.conditions[0].trajectories[0].id, None);
}

#[test]
fn the_format_is_picked_by_extension_then_by_content() {
    use std::path::Path;
    assert_eq!(Format::detect(Some(Path::new("a.CSV")), b"{"), Format::Csv);
    assert_eq!(
        Format::detect(Some(Path::new("a.json")), b"condition"),
        Format::Json
    );
    assert_eq!(
        Format::detect(
            Some(Path::new("upload")),
            b"\xEF\xBB\xBF \n{\"conditions\": []}"
        ),
        Format::Json
    );
    assert_eq!(Format::detect(None, b"condition,trajectory"), Format::Csv);
}

#[test]
fn a_loaded_file_without_a_name_is_named_after_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut doc = good();
    doc.name = None;
    let json = dir.path().join("my-set.json");
    std::fs::write(&json, serde_json::to_vec(&doc).unwrap()).unwrap();
    assert_eq!(load_training_set(&json).unwrap().name, "my-set");
    let csv = dir.path().join("other");
    std::fs::write(&csv, csv_text(&doc)).unwrap();
    let set = load_training_set(&csv).unwrap();
    assert_eq!(set.name, "other");
    assert_eq!(set.conditions.len(), 2);
}

#[test]
fn a_missing_file_is_an_io_error_naming_the_path() {
    let err = load_training_set("/nonexistent/set.json").unwrap_err();
    assert!(matches!(err, LoadError::Io { .. }));
    assert!(err.to_string().contains("/nonexistent/set.json"));
}

#[test]
fn a_nan_cell_in_csv_is_a_validation_issue_naming_its_line() {
    let text = "condition,trajectory,t,x,y,z,qw,qx,qy,qz\n\
                u,a,0,0,0,0,1,0,0,0\n\
                u,a,1,NaN,0,0,1,0,0,0\n\
                u,a,2,0,0,0,1,0,0,0\n\
                u,b,0,0,0,0,1,0,0,0\n\
                u,b,1,0,0,0,1,0,0,0\n\
                u,b,2,0,0,0,1,0,0,0\n";
    let errors = parse_csv(text.as_bytes())
        .unwrap()
        .validate(&Limits::default())
        .unwrap_err();
    assert_eq!(errors.issues.len(), 1);
    assert_eq!(errors.issues[0].line, Some(3));
    assert_eq!(
        errors.issues[0].pointer,
        "/conditions/0/trajectories/0/samples/1/position/0"
    );
}

// ---- properties ----

mod properties {
    use super::*;
    use proptest::prelude::*;

    fn arb_number() -> impl Strategy<Value = f64> {
        prop_oneof![
            8 => -2.0..2.0f64,
            1 => Just(f64::NAN),
            1 => Just(0.0),
        ]
    }

    fn arb_sample() -> impl Strategy<Value = SampleDoc> {
        (
            arb_number(),
            [arb_number(), arb_number(), arb_number()],
            [arb_number(), arb_number(), arb_number(), arb_number()],
        )
            .prop_map(|(t, position, orientation)| SampleDoc {
                t,
                position,
                orientation,
            })
    }

    fn arb_doc() -> impl Strategy<Value = TrainingSetDoc> {
        let trajectory = (
            prop::option::of("[a-c]{0,2}"),
            prop::collection::vec(arb_sample(), 0..5),
        )
            .prop_map(|(id, samples)| TrajectoryDoc { id, samples });
        let condition = ("[a-c]{0,2}", prop::collection::vec(trajectory, 0..4)).prop_map(
            |(label, trajectories)| ConditionDoc {
                label,
                trajectories,
            },
        );
        prop::collection::vec(condition, 0..4).prop_map(|conditions| TrainingSetDoc {
            name: None,
            source: None,
            note: None,
            conditions,
        })
    }

    /// A valid set: unit quaternions, increasing time, enough of everything.
    fn arb_valid_doc() -> impl Strategy<Value = TrainingSetDoc> {
        let sample = (
            prop::array::uniform3(-2.0..2.0f64),
            prop::array::uniform4(-1.0..1.0f64),
            0.001..1.0f64,
        );
        let trajectory = prop::collection::vec(sample, 3..6).prop_map(|raw| {
            let mut t = 0.0;
            let samples = raw
                .into_iter()
                .map(|(position, q, dt)| {
                    t += dt;
                    let q = if q.iter().map(|v| v * v).sum::<f64>() < 1e-6 {
                        [1.0, 0.0, 0.0, 0.0]
                    } else {
                        Pose::from_arrays([0.0; 3], q).orientation_array()
                    };
                    SampleDoc {
                        t,
                        position,
                        orientation: q,
                    }
                })
                .collect();
            TrajectoryDoc { id: None, samples }
        });
        prop::collection::vec(prop::collection::vec(trajectory, 2..4), 1..4).prop_map(
            |conditions| TrainingSetDoc {
                name: None,
                source: None,
                note: None,
                conditions: conditions
                    .into_iter()
                    .enumerate()
                    .map(|(c, trajectories)| ConditionDoc {
                        label: format!("c{c}"),
                        trajectories,
                    })
                    .collect(),
            },
        )
    }

    proptest! {
        #[test]
        fn every_issue_points_into_the_document(doc in arb_doc()) {
            let value = serde_json::to_value(&doc).unwrap();
            if let Err(errors) = TrainingSet::from_doc(doc) {
                prop_assert!(!errors.issues.is_empty());
                for issue in &errors.issues {
                    // A defaulted id is absent from the document; its trajectory is not.
                    let parent = issue.pointer.rsplit_once('/').map_or("", |(p, _)| p);
                    prop_assert!(
                        value.pointer(&issue.pointer).is_some() || value.pointer(parent).is_some(),
                        "{} does not resolve", issue.pointer
                    );
                }
            }
        }

        #[test]
        fn valid_sets_survive_a_csv_round_trip(doc in arb_valid_doc()) {
            let set = TrainingSet::from_doc(doc.clone()).unwrap();
            let mut bytes = Vec::new();
            write_csv(&doc, &mut bytes).unwrap();
            let mut again = parse_csv(&bytes).unwrap().validate(&Limits::default()).unwrap();
            again.name = set.name.clone();
            prop_assert_eq!(again, set);
        }
    }
}

#[test]
fn resampling_puts_samples_on_a_uniform_grid_and_interpolates_between_neighbours() {
    use nalgebra::{UnitQuaternion, Vector3};
    // Irregular stamps, constant velocity 1 m/s in x and 1 rad/s about z.
    let stamps = [0.0, 0.004, 0.031, 0.05, 0.0501, 0.09, 0.1];
    let traj = Trajectory {
        id: "a".into(),
        t: stamps.to_vec(),
        poses: stamps
            .iter()
            .map(|&t| Pose {
                position: Vector3::new(t, 0.0, 0.0),
                orientation: UnitQuaternion::from_euler_angles(0.0, 0.0, t),
            })
            .collect(),
    };
    let r = traj.resampled(50.0);
    assert_eq!(r.t.len(), 6);
    for (k, (t, p)) in r.t.iter().zip(&r.poses).enumerate() {
        approx::assert_relative_eq!(*t, 0.02 * k as f64, epsilon = 1e-12);
        approx::assert_relative_eq!(p.position.x, *t, epsilon = 1e-12);
        approx::assert_relative_eq!(p.orientation.angle(), *t, epsilon = 1e-9);
    }
}

#[test]
fn positions_beyond_a_kilometre_are_rejected_naming_the_axis() {
    let mut doc = good();
    samples_mut(&mut doc, 0, 1)[2].position = [0.0, 1e308, -1000.5];
    let issues = issues(doc);
    let pointers: Vec<&str> = issues.iter().map(|i| i.pointer.as_str()).collect();
    assert_eq!(
        pointers,
        [
            "/conditions/0/trajectories/1/samples/2/position/1",
            "/conditions/0/trajectories/1/samples/2/position/2",
        ]
    );
    assert!(
        issues[0].message.contains("1000 m"),
        "{}",
        issues[0].message
    );
    // A kilometre itself is still a position.
    let mut doc = good();
    samples_mut(&mut doc, 0, 1)[2].position = [1000.0, -1000.0, 0.0];
    assert!(TrainingSet::from_doc(doc).is_ok());
}

#[test]
fn times_outside_the_span_or_closer_than_a_microsecond_are_rejected() {
    let mut doc = good();
    // Far in the past, then two samples 5e-324 s apart.
    samples_mut(&mut doc, 0, 0)[0].t = -1e308;
    let samples = samples_mut(&mut doc, 1, 0);
    samples[2].t = samples[1].t + 5e-324;
    let issues = issues(doc);
    assert_eq!(issues.len(), 2, "{issues:?}");
    assert_eq!(
        issues[0].pointer,
        "/conditions/0/trajectories/0/samples/0/t"
    );
    assert!(issues[0].message.contains("span"), "{}", issues[0].message);
    assert_eq!(
        issues[1].pointer,
        "/conditions/1/trajectories/0/samples/2/t"
    );
    assert!(
        issues[1].message.contains("strictly increasing") || issues[1].message.contains("1 us"),
        "{}",
        issues[1].message
    );
    // 0.5 us apart is too close; 1 us apart, at Unix-time magnitudes, is fine.
    let mut doc = good();
    let samples = samples_mut(&mut doc, 1, 1);
    samples[1].t = samples[0].t + 0.5e-6;
    assert_eq!(pointers(doc), ["/conditions/1/trajectories/1/samples/1/t"]);
    let mut doc = good();
    for (k, s) in samples_mut(&mut doc, 1, 1).iter_mut().enumerate() {
        s.t = 1.8e9 + k as f64 * 1e-6;
    }
    assert!(TrainingSet::from_doc(doc).is_ok());
}

#[test]
fn long_labels_and_ids_with_control_characters_are_rejected() {
    let mut doc = good();
    doc.conditions[0].label = "x".repeat(MAX_NAME_BYTES + 1);
    doc.conditions[1].trajectories[0].id = Some("a\u{7}b".to_owned());
    let issues = issues(doc);
    assert_eq!(issues.len(), 2, "{issues:?}");
    assert_eq!(issues[0].pointer, "/conditions/0/label");
    assert!(
        issues[0].message.contains("201 bytes"),
        "{}",
        issues[0].message
    );
    assert_eq!(issues[1].pointer, "/conditions/1/trajectories/0/id");
    assert!(
        issues[1].message.contains("control"),
        "{}",
        issues[1].message
    );
    let mut doc = good();
    doc.conditions[0].label = "é".repeat(MAX_NAME_BYTES / 2);
    assert!(TrainingSet::from_doc(doc).is_ok());
}

#[test]
fn a_streamed_sample_gets_the_same_range_checks() {
    let far = SampleDoc {
        t: 1.0,
        position: [0.0, 0.0, 2e3],
        orientation: [1.0, 0.0, 0.0, 0.0],
    };
    let issues = check_sample(&far, Some(1.0 - 1e-7)).unwrap_err();
    let fields: Vec<&str> = issues.iter().map(|i| i.field.as_str()).collect();
    assert_eq!(fields, ["t", "position/2"]);
    assert!(issues[0].message.contains("1 us"), "{}", issues[0].message);
    let near = SampleDoc {
        position: [0.3, 0.0, 1.0],
        ..far
    };
    assert!(check_sample(&near, Some(1.0 - 1e-6)).is_ok());
}
