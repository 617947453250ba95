//! The whole life of a model through the API, as a user with curl goes through it.

use handover::dataset::write_csv;
use reqwest::Method;
use serde_json::json;

use crate::support::{TestServer, quick_options, small_set};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn upload_fit_evaluate_predict_export_import_delete() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = TestServer::start(dir.path()).await;

    // Upload the same kind of data as JSON and as CSV.
    let train = small_set(1, 3, 5);
    let set_id = server.upload(&train).await;
    let mut csv = Vec::new();
    write_csv(&small_set(2, 3, 3), &mut csv).expect("csv");
    let reply = server
        .call(
            Method::POST,
            "/v1/training-sets?name=from-csv",
            Some(("text/csv", csv)),
        )
        .await;
    assert_eq!(reply.status, 201, "{}", reply.text());
    let csv_set = reply.json();
    assert_eq!(csv_set["name"], "from-csv");
    assert_eq!(csv_set["trajectories"], 9);
    let location = reply.headers["location"].to_str().expect("location");
    assert_eq!(
        location,
        format!("/v1/training-sets/{}", csv_set["id"].as_str().expect("id"))
    );

    let listed = server.get("/v1/training-sets").await.json();
    assert_eq!(listed["items"].as_array().expect("items").len(), 2);
    let summary = server
        .get(&format!("/v1/training-sets/{set_id}"))
        .await
        .json();
    assert_eq!(summary["trajectories"], 15);
    assert_eq!(
        summary["conditions"].as_array().expect("conditions").len(),
        3
    );
    let samples: usize = train
        .conditions
        .iter()
        .flat_map(|c| &c.trajectories)
        .map(|t| t.samples.len())
        .sum();
    assert_eq!(summary["samples"], samples);

    // Fit: 202 at once, then poll to ready.
    let model = server.fit(&set_id, quick_options()).await;
    assert_eq!(model["status"], "ready", "{model}");
    assert_eq!(model["progress"], 1.0);
    let id = model["id"].as_str().expect("id").to_string();
    assert_eq!(model["training_set"], set_id.as_str());
    let conditions = model["conditions"].as_array().expect("conditions");
    assert_eq!(conditions.len(), 3);
    for c in conditions {
        assert!(["paper", "product", "chordal"].contains(&c["kernel"].as_str().unwrap_or("")));
        assert_eq!(c["points_used"], 200);
        assert_eq!(c["hyperparameters"].as_array().expect("hyper").len(), 6);
    }
    assert!(model["fit_seconds"].as_f64().expect("fit seconds") > 0.0);
    assert!(
        model["calibration"]["cv_accuracy"].as_f64().is_some(),
        "{model}"
    );
    assert_eq!(
        server.get("/v1/models").await.json()["items"][0]["id"],
        id.as_str()
    );

    // Evaluate on held-out trajectories.
    let test = small_set(3, 3, 2);
    let report = server
        .post_json(
            &format!("/v1/models/{id}/evaluate"),
            &serde_json::to_value(&test).expect("doc"),
        )
        .await;
    assert_eq!(report.status, 200, "{}", report.text());
    let report = report.json();
    assert_eq!(report["n_test"], 6);
    assert!(
        report["accuracy"].as_f64().expect("accuracy") >= 5.0 / 6.0,
        "{report}"
    );
    assert!(report.get("baselines").is_none(), "only when asked for");
    // The same with the DTW-1NN baseline on the same trajectories.
    let with_baseline = server
        .post_json(
            &format!("/v1/models/{id}/evaluate?baselines=true"),
            &serde_json::to_value(&test).expect("doc"),
        )
        .await;
    assert_eq!(with_baseline.status, 200, "{}", with_baseline.text());
    let with_baseline = with_baseline.json();
    let dtw = &with_baseline["baselines"]["dtw_1nn"];
    assert_eq!(dtw["n_test"], 6);
    for f in ["0.2", "0.4", "0.6", "0.8", "1.0"] {
        let a = dtw["accuracy_at"][f].as_f64().expect("accuracy at f");
        assert!((0.0..=1.0).contains(&a), "{dtw}");
    }
    // Whole trajectories of well-separated synthetic conditions: DTW-1NN gets them right.
    assert_eq!(dtw["accuracy_at"]["1.0"], 1.0, "{dtw}");
    assert_eq!(with_baseline["accuracy_at"], report["accuracy_at"]);

    // Predict from 70 % of a held-out trajectory of the second condition.
    let samples = &test.conditions[1].trajectories[0].samples;
    let partial = &samples[..samples.len() * 7 / 10];
    let reply = server
        .post_json(
            &format!("/v1/models/{id}/predict"),
            &json!({ "samples": partial }),
        )
        .await;
    assert_eq!(reply.status, 200, "{}", reply.text());
    let predicted = reply.json();
    let label = &test.conditions[1].label;
    assert_eq!(predicted["state"]["step"], partial.len());
    assert_eq!(
        predicted["state"]["nominated"],
        label.as_str(),
        "{}",
        predicted["state"]
    );
    let events = predicted["events"].as_array().expect("events");
    assert!(
        events
            .iter()
            .any(|e| e["type"] == "nominated" && e["condition"] == label.as_str())
    );
    let prediction = &predicted["prediction"];
    assert_eq!(prediction["condition"], label.as_str());
    let horizon = prediction["horizon_steps"].as_u64().expect("horizon") as usize;
    assert_eq!(
        prediction["poses"].as_array().expect("poses").len(),
        horizon
    );
    assert!(horizon > 0, "70 % observed leaves a remainder");
    // The predicted final position is nearer the true one than the hand is now.
    let truth = samples.last().expect("final").position;
    let now = partial.last().expect("last").position;
    let end: Vec<f64> = prediction["final_pose"]["position"]
        .as_array()
        .expect("position")
        .iter()
        .map(|v| v.as_f64().expect("number"))
        .collect();
    let dist = |a: &[f64], b: &[f64; 3]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).powi(2))
            .sum::<f64>()
            .sqrt()
    };
    assert!(
        dist(&end, &truth) < dist(&now, &truth),
        "prediction {end:?} vs now {now:?}, truth {truth:?}"
    );

    // Export, import into a second server, use it there.
    let exported = server.get(&format!("/v1/models/{id}/export")).await;
    assert_eq!(exported.status, 200);
    let other_dir = tempfile::tempdir().expect("temp dir");
    let other = TestServer::start(other_dir.path()).await;
    let reply = other
        .call(
            Method::POST,
            "/v1/models/import?name=copied",
            Some(("application/json", exported.bytes.clone())),
        )
        .await;
    assert_eq!(reply.status, 201, "{}", reply.text());
    let imported = reply.json();
    assert_eq!(imported["status"], "ready");
    assert_eq!(imported["name"], "copied");
    let imported_id = imported["id"].as_str().expect("id").to_string();
    let again = other
        .post_json(
            &format!("/v1/models/{imported_id}/predict"),
            &json!({ "samples": partial }),
        )
        .await
        .json();
    assert_eq!(
        again["state"], predicted["state"],
        "the copy classifies identically"
    );
    assert_eq!(again["prediction"]["final_pose"], prediction["final_pose"]);
    other.stop().await;

    // Delete the model and the training sets.
    assert_eq!(server.delete(&format!("/v1/models/{id}")).await.status, 204);
    server
        .get(&format!("/v1/models/{id}"))
        .await
        .problem(404, "not-found");
    assert!(!dir.path().join(format!("{id}.model.json")).exists());
    assert!(!dir.path().join(format!("{id}.record.json")).exists());
    assert_eq!(
        server
            .delete(&format!("/v1/training-sets/{set_id}"))
            .await
            .status,
        204
    );
    assert_eq!(
        server.get("/v1/training-sets").await.json()["items"]
            .as_array()
            .map(Vec::len),
        Some(1)
    );
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_readiness_metrics_and_the_contract_are_served() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = TestServer::start(dir.path()).await;
    assert_eq!(server.get("/healthz").await.json()["status"], "ok");
    let ready = server.get("/readyz").await.json();
    assert_eq!(ready["status"], "ready");
    let spec = server.get("/openapi.yaml").await;
    assert_eq!(spec.status, 200);
    assert_eq!(
        spec.text(),
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/openapi.yaml"))
            .expect("openapi.yaml")
    );
    server
        .get("/v1/models/nope")
        .await
        .problem(404, "not-found");
    let metrics = server.get("/metrics").await;
    assert!(metrics.content_type.starts_with("text/plain"));
    let text = metrics.text();
    for name in [
        "handover_http_requests_total{method=\"GET\",route=\"/healthz\",status=\"200\"} 1",
        "handover_http_requests_total{method=\"GET\",route=\"/v1/models/{id}\",status=\"404\"} 1",
        "handover_fits_total{outcome=\"started\"} 0",
        "handover_models{status=\"ready\"} 0",
        "handover_sessions_active 0",
    ] {
        assert!(text.contains(name), "{name} missing from\n{text}");
    }
    server.stop().await;
}
