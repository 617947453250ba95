//! Training sets end to end: the real recordings in `../shared/data` and the `synth` command.

use std::path::{Path, PathBuf};
use std::process::Command;

use handover::dataset::{LoadError, TrainingSet, load_training_set};

/// The shared folder of real recordings: `HANDOVER_DATA_DIR`, else `../shared/data` beside the
/// repository.
fn data_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("HANDOVER_DATA_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "SKIPPED: no real recordings at {} (set HANDOVER_DATA_DIR)",
            dir.display()
        );
        None
    }
}

#[test]
fn every_real_recording_loads_except_the_kth_set_whose_condition_has_one_trajectory() {
    let Some(dir) = data_dir() else { return };
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "no JSON files in {}", dir.display());
    for path in files {
        let name = path.file_stem().unwrap().to_str().unwrap().to_owned();
        let result = load_training_set(&path);
        if name == "kth-handover-giver-right-hand" {
            let Err(LoadError::Invalid(errors)) = result else {
                panic!("{name}: expected a validation error, got {result:?}");
            };
            assert_eq!(errors.total(), 1, "{errors}");
            assert_eq!(errors.issues[0].pointer, "/conditions/0/trajectories");
            assert!(
                errors.issues[0].message.contains("1 trajectory"),
                "{errors}"
            );
            continue;
        }
        let set = result.unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(set.name, name);
        let summary = set.summary();
        assert!(summary.total_samples > 0);
        for c in &summary.conditions {
            assert!(
                c.median_rate_hz.is_finite() && c.median_rate_hz > 0.0,
                "{name}"
            );
        }
    }
}

#[test]
fn dedup_removes_the_repeated_kinect_rows_of_the_ipromps_recordings() {
    let Some(dir) = data_dir() else { return };
    let mut set = load_training_set(dir.join("ipromps-20171128-human.json")).unwrap();
    let before = set.total_samples();
    let dropped = set.dedup_repeated();
    assert!(dropped > 0, "no repeated rows found");
    assert_eq!(set.total_samples(), before - dropped);
    assert!(
        set.conditions
            .iter()
            .flat_map(|c| &c.trajectories)
            .all(|t| t.len() >= 3)
    );
}

#[test]
fn a_real_recording_survives_a_csv_round_trip() {
    let Some(dir) = data_dir() else { return };
    let set = load_training_set(dir.join("buetepage-right-hand.json")).unwrap();
    let mut csv = Vec::new();
    handover::dataset::write_csv(&set.to_doc(), &mut csv).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("buetepage-right-hand.csv");
    std::fs::write(&path, csv).unwrap();
    let again = load_training_set(&path).unwrap();
    assert_eq!(again, set);
}

fn handover() -> Command {
    Command::new(env!("CARGO_BIN_EXE_handover"))
}

#[test]
fn synth_writes_a_file_that_validates() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("nested/dir/synth.json");
    let status = handover()
        .args([
            "synth",
            "--seed",
            "3",
            "--conditions",
            "4",
            "--trajectories",
            "3",
        ])
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let set: TrainingSet = load_training_set(&out).unwrap();
    assert_eq!(set.conditions.len(), 4);
    assert_eq!(set.conditions[0].label, "b-r");
    assert!(set.conditions.iter().all(|c| c.trajectories.len() == 3));
    assert_eq!(set.name, "synthetic-handovers-seed-3");
}

#[test]
fn synth_writes_csv_by_flag_or_extension_and_the_same_seed_gives_the_same_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let a = tmp.path().join("a.csv");
    let b = tmp.path().join("b.data");
    for (path, extra) in [(&a, None), (&b, Some("--format=csv"))] {
        let mut cmd = handover();
        cmd.args([
            "synth",
            "--seed",
            "9",
            "--conditions",
            "2",
            "--trajectories",
            "2",
        ])
        .arg("--out")
        .arg(path);
        if let Some(flag) = extra {
            cmd.arg(flag);
        }
        assert!(cmd.status().unwrap().success());
    }
    let bytes = std::fs::read(&a).unwrap();
    assert!(bytes.starts_with(b"condition,trajectory,t,x,y,z,qw,qx,qy,qz\n"));
    assert_eq!(bytes, std::fs::read(&b).unwrap());
    let set = load_training_set(&a).unwrap();
    assert_eq!(set.conditions.len(), 2);
}

#[test]
fn synth_rejects_options_that_cannot_give_a_valid_set() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("x.json");
    let output = handover()
        .args(["synth", "--seed", "1", "--trajectories", "1"])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&output.stderr).contains("trajectories"));
    assert!(!out.exists());
}

#[test]
fn synth_help_explains_every_flag() {
    let output = handover().args(["synth", "--help"]).output().unwrap();
    assert!(output.status.success());
    let help = String::from_utf8(output.stdout).unwrap();
    for flag in [
        "--out",
        "--seed",
        "--conditions",
        "--trajectories",
        "--rate",
        "--format",
    ] {
        assert!(help.contains(flag), "{flag} missing from:\n{help}");
    }
    assert!(help.contains("b-r"));
}

#[test]
fn validate_prints_the_summary_of_a_good_file_and_every_issue_of_a_bad_one() {
    let tmp = tempfile::tempdir().unwrap();
    let good = tmp.path().join("good.csv");
    let ok = handover()
        .args([
            "synth",
            "--seed",
            "2",
            "--conditions",
            "2",
            "--trajectories",
            "2",
        ])
        .arg("--out")
        .arg(&good)
        .status()
        .unwrap();
    assert!(ok.success());
    let output = handover()
        .arg("validate")
        .arg(&good)
        .arg("--dedup")
        .output()
        .unwrap();
    assert!(output.status.success());
    let summary: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(summary["conditions"][1]["label"], "b-u");
    assert_eq!(summary["dedup_dropped"], 0);

    let bad = tmp.path().join("bad.csv");
    std::fs::write(
        &bad,
        "condition,trajectory,t,x,y,z,qw,qx,qy,qz\n\
         u,a,0,0,0,0,1,0,0,0\n\
         u,a,0,0,0,0,2,0,0,0\n",
    )
    .unwrap();
    let output = handover().arg("validate").arg(&bad).output().unwrap();
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    for want in ["4 issues", "line 2", "line 3"] {
        assert!(stderr.contains(want), "{want} missing from:\n{stderr}");
    }
}
