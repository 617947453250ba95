//! The registry on disk: a restarted server finds its models and training sets again, skips
//! corrupt and foreign files without failing, and the demo model in `models/` loads.

use std::fs;

use serde_json::json;

use crate::support::{TestServer, quick_options, small_set};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_server_finds_its_models_and_reports_bad_files() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = TestServer::start(dir.path()).await;
    let set = server.upload(&small_set(7, 2, 3)).await;
    let model = server.fit(&set, quick_options()).await;
    let id = model["id"].as_str().expect("id").to_string();
    let samples = &small_set(8, 2, 2).conditions[0].trajectories[0].samples;
    let before = server
        .post_json(
            &format!("/v1/models/{id}/predict"),
            &json!({ "samples": samples }),
        )
        .await
        .json();
    server.stop().await;

    // Damage: a truncated model file of a second model, a foreign JSON file, a leftover of
    // an interrupted write.
    let model_file = fs::read(dir.path().join(format!("{id}.model.json"))).expect("model file");
    fs::write(
        dir.path().join("m-broken.model.json"),
        &model_file[..model_file.len() / 2],
    )
    .expect("write");
    fs::write(dir.path().join("notes.json"), b"{\"hello\": 1}").expect("write");
    fs::write(dir.path().join(".tmp-m-x.model.json-1"), b"partial").expect("write");
    let mut other = serde_json::from_slice::<serde_json::Value>(&model_file).expect("json");
    other["format_version"] = json!(2);
    fs::write(
        dir.path().join("m-future.model.json"),
        serde_json::to_vec(&other).expect("encode"),
    )
    .expect("write");

    let server = TestServer::start(dir.path()).await;
    let again = server.get(&format!("/v1/models/{id}")).await.json();
    assert_eq!(again["status"], "ready");
    assert_eq!(again["conditions"], model["conditions"]);
    assert_eq!(
        server.get(&format!("/v1/training-sets/{set}")).await.status,
        200
    );
    let after = server
        .post_json(
            &format!("/v1/models/{id}/predict"),
            &json!({ "samples": samples }),
        )
        .await
        .json();
    assert_eq!(after["state"], before["state"]);
    assert_eq!(after["events"], before["events"]);

    let ready = server.get("/readyz").await.json();
    let skipped: Vec<&str> = ready["skipped_files"]
        .as_array()
        .expect("skipped")
        .iter()
        .map(|f| f["file"].as_str().expect("file"))
        .collect();
    assert_eq!(skipped.len(), 3, "{ready}");
    for file in ["m-broken.model.json", "m-future.model.json", "notes.json"] {
        assert!(skipped.contains(&file), "{file} not reported: {ready}");
    }
    let future = ready["skipped_files"]
        .as_array()
        .expect("skipped")
        .iter()
        .find(|f| f["file"] == "m-future.model.json")
        .expect("future");
    assert!(
        future["error"]
            .as_str()
            .expect("error")
            .contains("version 2"),
        "{future}"
    );
    // Reported, not served, and left in place; the leftover write is gone.
    assert_eq!(
        server.get("/v1/models").await.json()["items"]
            .as_array()
            .map(Vec::len),
        Some(1)
    );
    assert!(dir.path().join("m-broken.model.json").exists());
    assert!(!dir.path().join(".tmp-m-x.model.json-1").exists());
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_demo_model_in_the_repository_is_ready_to_stream() {
    let demo = concat!(env!("CARGO_MANIFEST_DIR"), "/models");
    let dir = tempfile::tempdir().expect("temp dir");
    for entry in fs::read_dir(demo).expect("models/") {
        let path = entry.expect("entry").path();
        if path.is_file() {
            fs::copy(&path, dir.path().join(path.file_name().expect("name"))).expect("copy");
        }
    }
    let server = TestServer::start(dir.path()).await;
    let ready = server.get("/readyz").await.json();
    assert_eq!(ready["skipped_files"], json!([]), "{ready}");
    let model = server.get("/v1/models/demo").await.json();
    assert_eq!(model["status"], "ready", "{model}");
    // The demo model classifies a fresh synthetic trajectory of one of its conditions.
    let label = model["conditions"][0]["label"]
        .as_str()
        .expect("label")
        .to_string();
    let n = model["conditions"].as_array().map_or(0, Vec::len);
    // The same generator and rate as the demo's training set (models/README.md), new seed.
    let test = handover::dataset::synth::generate(&handover::dataset::synth::SynthOptions {
        seed: 99,
        conditions: n,
        trajectories: 2,
        rate_hz: 240.0,
    });
    let trajectory = &test
        .conditions
        .iter()
        .find(|c| c.label == label)
        .expect("condition")
        .trajectories[0];
    let reply = server
        .post_json(
            "/v1/models/demo/predict",
            &json!({ "samples": trajectory.samples }),
        )
        .await
        .json();
    assert_eq!(
        reply["state"]["answer"],
        label.as_str(),
        "{}",
        reply["state"]
    );
    server.stop().await;
}

/// The one crash window of a fit's end: the model file written (atomically) but the record
/// still saying `fitting`. The restart finds the complete file and serves the model.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fit_whose_record_update_was_lost_is_ready_after_restart() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = TestServer::start(dir.path()).await;
    let set = server.upload(&small_set(11, 2, 3)).await;
    let model = server.fit(&set, quick_options()).await;
    let id = model["id"].as_str().expect("id").to_string();
    server.stop().await;
    let record_path = dir.path().join(format!("{id}.record.json"));
    let mut record: serde_json::Value =
        serde_json::from_slice(&fs::read(&record_path).expect("record")).expect("json");
    record["status"] = json!("fitting");
    fs::write(&record_path, serde_json::to_vec(&record).expect("encode")).expect("write");
    // And a fit killed before its file was written.
    let mut lost = record.clone();
    lost["id"] = json!("m-lost");
    fs::write(
        dir.path().join("m-lost.record.json"),
        serde_json::to_vec(&lost).expect("encode"),
    )
    .expect("write");

    let server = TestServer::start(dir.path()).await;
    assert_eq!(
        server.get(&format!("/v1/models/{id}")).await.json()["status"],
        "ready"
    );
    assert_eq!(
        server.get("/v1/models/m-lost").await.json()["status"],
        "interrupted"
    );
    server.stop().await;
}
