//! Bad input: each gets a problem+json naming the cause, and nothing stored before is lost or
//! changed.

use std::fs;

use handover::server::Config;
use reqwest::Method;
use serde_json::{Value, json};

use crate::support::{TestServer, quick_options, small_set, test_config};

/// Every file under the models directory with its bytes, to show nothing changed.
fn snapshot(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in fs::read_dir(&d).expect("list") {
            let p = e.expect("entry").path();
            if p.is_dir() {
                stack.push(p);
            } else {
                files.push((p.display().to_string(), fs::read(&p).expect("read")));
            }
        }
    }
    files.sort();
    files
}

fn pointers(problem: &Value) -> Vec<String> {
    problem["errors"]
        .as_array()
        .map(|e| {
            e.iter()
                .map(|x| x["pointer"].as_str().unwrap_or("").to_string())
                .collect()
        })
        .unwrap_or_default()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_training_sets_are_refused_with_the_offending_field() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = TestServer::start(dir.path()).await;
    let good = small_set(1, 2, 3);
    let kept = server.upload(&good).await;
    let before = snapshot(dir.path());
    let doc = serde_json::to_value(&good).expect("doc");

    // Malformed JSON.
    let p = server
        .call(
            Method::POST,
            "/v1/training-sets",
            Some(("application/json", b"{\"conditions\": [".to_vec())),
        )
        .await
        .problem(400, "malformed-json");
    assert!(
        p["detail"].as_str().expect("detail").contains("line 1"),
        "{p}"
    );

    // JSON of the wrong shape names the field.
    let mut wrong = doc.clone();
    wrong["conditions"][0]["trajectories"][1]["samples"][2]["t"] = json!("soon");
    let p = server
        .post_json("/v1/training-sets", &wrong)
        .await
        .problem(400, "malformed-json");
    assert_eq!(pointers(&p), ["/conditions/0/trajectories/1/samples/2/t"]);

    // Wrong content type.
    server
        .call(
            Method::POST,
            "/v1/training-sets",
            Some(("text/plain", serde_json::to_vec(&doc).expect("encode"))),
        )
        .await
        .problem(415, "unsupported-media-type");
    server
        .call(Method::POST, "/v1/training-sets", None)
        .await
        .problem(415, "unsupported-media-type");

    // A non-unit quaternion and a time going backwards, reported together.
    let mut bad = doc.clone();
    bad["conditions"][0]["trajectories"][1]["samples"][2]["orientation"] =
        json!([2.0, 0.0, 0.0, 0.0]);
    let t4 = bad["conditions"][1]["trajectories"][0]["samples"][4]["t"].clone();
    bad["conditions"][1]["trajectories"][0]["samples"][5]["t"] = t4;
    let p = server
        .post_json("/v1/training-sets", &bad)
        .await
        .problem(422, "validation");
    assert_eq!(
        pointers(&p),
        [
            "/conditions/0/trajectories/1/samples/2/orientation",
            "/conditions/1/trajectories/0/samples/5/t"
        ],
        "{p}"
    );

    // NaN (only CSV can carry it) names the line.
    let mut csv = Vec::new();
    handover::dataset::write_csv(&good, &mut csv).expect("csv");
    let text = String::from_utf8(csv).expect("utf-8");
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    let mut cells: Vec<String> = lines[3].split(',').map(str::to_owned).collect();
    let qw = handover::dataset::CSV_HEADER
        .iter()
        .position(|h| *h == "qw")
        .expect("qw column");
    cells[qw] = "NaN".into();
    lines[3] = cells.join(",");
    let p = server
        .call(
            Method::POST,
            "/v1/training-sets",
            Some(("text/csv", (lines.join("\n") + "\n").into_bytes())),
        )
        .await
        .problem(422, "validation");
    assert_eq!(p["errors"][0]["line"], 4, "{p}");
    assert!(
        p["errors"][0]["pointer"]
            .as_str()
            .expect("pointer")
            .ends_with("/orientation/0"),
        "{p}"
    );

    // A condition with one trajectory; duplicate labels.
    let mut one = doc.clone();
    let first = one["conditions"][0]["trajectories"][0].clone();
    one["conditions"][0]["trajectories"] = json!([first]);
    let p = server
        .post_json("/v1/training-sets", &one)
        .await
        .problem(422, "validation");
    assert_eq!(pointers(&p), ["/conditions/0/trajectories"], "{p}");
    let mut dup = doc.clone();
    dup["conditions"][1]["label"] = dup["conditions"][0]["label"].clone();
    let p = server
        .post_json("/v1/training-sets", &dup)
        .await
        .problem(422, "validation");
    assert_eq!(pointers(&p), ["/conditions/1/label"], "{p}");

    // Unknown ids.
    server
        .get("/v1/training-sets/ts-0000")
        .await
        .problem(404, "not-found");
    server
        .delete("/v1/training-sets/ts-0000")
        .await
        .problem(404, "not-found");
    server
        .get("/v1/training-sets/..%2F..%2Fetc")
        .await
        .problem(404, "not-found");

    // Nothing stored was lost or changed.
    assert_eq!(snapshot(dir.path()), before);
    let listed = server.get("/v1/training-sets").await.json();
    assert_eq!(listed["items"].as_array().map(Vec::len), Some(1));
    assert_eq!(listed["items"][0]["id"], kept.as_str());
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_model_requests_are_refused() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = TestServer::start(dir.path()).await;
    let set = server.upload(&small_set(4, 2, 3)).await;
    let model = server.fit(&set, quick_options()).await;
    let id = model["id"].as_str().expect("id").to_string();
    let before = snapshot(dir.path());

    // Fit requests.
    let p = server
        .post_json("/v1/models", &json!({ "training_set": "ts-none" }))
        .await
        .problem(422, "validation");
    assert_eq!(pointers(&p), ["/training_set"]);
    let p = server
        .post_json(
            "/v1/models",
            &json!({ "training_set": set, "options": { "decision": { "theta_nom": 2.0 } } }),
        )
        .await
        .problem(422, "validation");
    assert_eq!(pointers(&p), ["/options/decision/theta_nom"]);
    let p = server
        .post_json(
            "/v1/models",
            &json!({ "training_set": set, "options": { "fit": { "kernal": "paper" } } }),
        )
        .await
        .problem(400, "malformed-json");
    assert!(
        p["detail"].as_str().expect("detail").contains("kernal"),
        "{p}"
    );

    // Predict: bad samples name the sample and field; time must increase.
    let samples = json!([
        { "t": 0.0, "position": [0.1, 0.2, 0.9], "orientation": [1.0, 0.0, 0.0, 0.0] },
        { "t": 0.0, "position": [0.1, 0.2, 0.9], "orientation": [1.0, 0.0, 0.0, 0.0] },
        { "t": 0.1, "position": [0.1, 0.2, 0.9], "orientation": [0.5, 0.0, 0.0, 0.0] }
    ]);
    let p = server
        .post_json(
            &format!("/v1/models/{id}/predict"),
            &json!({ "samples": samples }),
        )
        .await
        .problem(422, "validation");
    assert_eq!(
        pointers(&p),
        ["/samples/1/t", "/samples/2/orientation"],
        "{p}"
    );
    let p = server
        .post_json(
            &format!("/v1/models/{id}/predict"),
            &json!({ "samples": [] }),
        )
        .await
        .problem(422, "validation");
    assert_eq!(pointers(&p), ["/samples"]);
    let p = server
        .post_json(
            &format!("/v1/models/{id}/predict"),
            &json!({ "samples": samples, "decision": { "window": 0 } }),
        )
        .await
        .problem(422, "validation");
    assert_eq!(pointers(&p), ["/decision/window"]);

    // Evaluate with a label the model does not know.
    let mut test = serde_json::to_value(small_set(5, 2, 2)).expect("doc");
    test["conditions"][1]["label"] = json!("x-y");
    let p = server
        .post_json(&format!("/v1/models/{id}/evaluate"), &test)
        .await
        .problem(422, "validation");
    assert_eq!(pointers(&p), ["/conditions/1/label"]);
    server
        .post_json(&format!("/v1/models/{id}/evaluate?theta_nom=7"), &test)
        .await
        .problem(422, "validation");

    // Import: not a model, another format version.
    server
        .post_json(
            "/v1/models/import",
            &json!({ "format_version": 1, "conditions": 3 }),
        )
        .await
        .problem(400, "invalid-model");
    let mut exported = server.get(&format!("/v1/models/{id}/export")).await.json();
    exported["format_version"] = json!(99);
    let p = server
        .post_json("/v1/models/import", &exported)
        .await
        .problem(422, "validation");
    assert_eq!(pointers(&p), ["/format_version"]);

    // Unknown ids.
    for path in [
        "/v1/models/m-none".to_string(),
        "/v1/models/m-none/export".to_string(),
    ] {
        server.get(&path).await.problem(404, "not-found");
    }
    server
        .delete("/v1/models/m-none")
        .await
        .problem(404, "not-found");
    server
        .post_json("/v1/models/m-none/predict", &json!({ "samples": samples }))
        .await
        .problem(404, "not-found");

    assert_eq!(snapshot(dir.path()), before);
    assert_eq!(
        server.get(&format!("/v1/models/{id}")).await.json()["status"],
        "ready"
    );
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oversized_bodies_get_413() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = TestServer::start_with(Config {
        models_dir: dir.path().to_path_buf(),
        max_body_bytes: 10_000,
        ..test_config()
    })
    .await;
    let big = serde_json::to_value(small_set(1, 2, 2)).expect("doc");
    let p = server
        .post_json("/v1/training-sets", &big)
        .await
        .problem(413, "too-large");
    assert!(
        p["detail"].as_str().expect("detail").contains("10000"),
        "{p}"
    );
    assert_eq!(
        server.get("/v1/training-sets").await.json()["items"],
        json!([])
    );
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_fit_queue_gets_429_and_stops_cleanly() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = TestServer::start_with(Config {
        models_dir: dir.path().to_path_buf(),
        fit_workers: 1,
        fit_queue: 1,
        ..test_config()
    })
    .await;
    // Slow enough that the first is still running when the third arrives.
    let set = server.upload(&small_set(6, 3, 6)).await;
    let slow =
        json!({ "training_set": set, "options": { "fit": { "max_points": 1500, "starts": 3 } } });
    let mut statuses = Vec::new();
    for _ in 0..3 {
        let reply = server.post_json("/v1/models", &slow).await;
        statuses.push(reply.status);
        if reply.status == 429 {
            reply.problem(429, "fit-queue-full");
        }
        // Give the worker time to take the first job off the queue.
        tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    }
    assert_eq!(statuses, [202, 202, 429]);
    let models = server.get("/v1/models").await.json();
    assert_eq!(
        models["items"].as_array().map(Vec::len),
        Some(2),
        "the refused fit left nothing"
    );
    let ids: Vec<String> = models["items"]
        .as_array()
        .expect("items")
        .iter()
        .map(|m| m["id"].as_str().expect("id").to_string())
        .collect();
    // Shutting down marks both interrupted, on disk too.
    server.stop().await;
    let restarted = TestServer::start(dir.path()).await;
    for id in &ids {
        let m = restarted.get(&format!("/v1/models/{id}")).await.json();
        assert_eq!(m["status"], "interrupted", "{m}");
        assert!(m["error"].as_str().is_some());
    }
    restarted.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn upload_size_limits_are_configurable_and_named() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = TestServer::start_with(Config {
        models_dir: dir.path().to_path_buf(),
        limits: handover::server::config::UploadLimits {
            max_samples_per_trajectory: 100,
            max_trajectories_per_condition: 2,
            ..test_config().limits
        },
        ..test_config()
    })
    .await;
    let p = server
        .post_json(
            "/v1/training-sets",
            &serde_json::to_value(small_set(1, 1, 3)).expect("doc"),
        )
        .await
        .problem(422, "validation");
    let details: Vec<&str> = p["errors"]
        .as_array()
        .expect("errors")
        .iter()
        .map(|e| e["detail"].as_str().expect("detail"))
        .collect();
    assert!(
        details
            .iter()
            .any(|d| d.contains("more than the limit of 100")),
        "{p}"
    );
    assert!(details.iter().any(|d| d.contains("limit of 2")), "{p}");
    assert_eq!(
        server.get("/v1/training-sets").await.json()["items"],
        json!([])
    );
    server.stop().await;
}

/// Answers decided before the body is read (unknown route, wrong media type, unknown model,
/// size limit) reach a client that is still uploading: the server reads the rest of the body
/// (up to the body limit again) instead of resetting the connection. Multi-MiB bodies make the
/// race certain.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn early_answers_reach_a_client_still_uploading() {
    let dir = tempfile::tempdir().expect("temp dir");
    let limit = 6 << 20;
    let server = TestServer::start_with(Config {
        models_dir: dir.path().to_path_buf(),
        max_body_bytes: limit,
        ..test_config()
    })
    .await;
    for (path, content_type, size, status) in [
        ("/v1/nothing-here", "application/json", limit - 1000, 404),
        ("/v1/training-sets", "text/plain", limit - 1000, 415),
        (
            "/v1/models/unknown/evaluate",
            "application/json",
            limit - 1000,
            404,
        ),
        (
            "/v1/training-sets",
            "application/json",
            limit + (2 << 20),
            413,
        ),
    ] {
        let body = vec![b' '; size];
        for attempt in 0..3 {
            let r = reqwest::Client::new()
                .post(format!("{}{path}", server.base))
                .header("content-type", content_type)
                .body(body.clone())
                .send()
                .await
                .unwrap_or_else(|e| panic!("{path} attempt {attempt}: answer lost: {e:?}"));
            assert_eq!(r.status(), status, "{path} {content_type}");
        }
    }
    server.stop().await;
}

/// An internal error (here: the training sets directory replaced by a file, so the upload
/// cannot be stored) tells the client nothing of the cause, only that it is internal and the
/// request id, which the response also carries in `x-request-id`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_internal_error_names_the_request_id_and_not_its_cause() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = TestServer::start(dir.path()).await;
    let sets = dir.path().join("training-sets");
    std::fs::remove_dir_all(&sets).expect("remove");
    std::fs::write(&sets, b"not a directory").expect("write");
    let doc = serde_json::to_value(small_set(1, 2, 2)).expect("encode");
    let reply = server.post_json("/v1/training-sets", &doc).await;
    let problem = reply.problem(500, "internal");
    let id = reply
        .headers
        .get("x-request-id")
        .and_then(|v| v.to_str().ok())
        .expect("request id")
        .to_string();
    assert_eq!(
        problem["detail"],
        format!("internal error; request id {id}"),
        "{problem}"
    );
    assert!(!reply.text().contains("training-sets"), "{}", reply.text());
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn extreme_finite_inputs_and_overlong_labels_are_refused_before_anything_is_fitted() {
    let dir = tempfile::tempdir().expect("tmp");
    let server = TestServer::start(dir.path()).await;
    let good = serde_json::to_value(small_set(31, 2, 3)).expect("doc");
    let samples = |doc: &Value, c: usize, t: usize| -> Vec<Value> {
        doc["conditions"][c]["trajectories"][t]["samples"]
            .as_array()
            .expect("samples")
            .clone()
    };
    // A position of 1e308 m, a time of -1e308 s, two samples 5e-324 s apart, a label of 1 MB.
    let mut bad = good.clone();
    bad["conditions"][0]["trajectories"][1]["samples"][2]["position"][1] = json!(1e308);
    bad["conditions"][0]["trajectories"][0]["samples"][0]["t"] = json!(-1e308);
    let t1 = samples(&bad, 1, 0)[1]["t"].as_f64().expect("t");
    bad["conditions"][1]["trajectories"][0]["samples"][2]["t"] = json!(t1 + 5e-324);
    bad["conditions"][1]["label"] = json!("l".repeat(1 << 20));
    let reply = server.post_json("/v1/training-sets", &bad).await;
    let p = reply.problem(422, "validation");
    let listed = pointers(&p);
    for pointer in [
        "/conditions/0/trajectories/1/samples/2/position/1",
        "/conditions/0/trajectories/0/samples/0/t",
        "/conditions/1/trajectories/0/samples/2/t",
        "/conditions/1/label",
    ] {
        assert!(
            listed.iter().any(|l| l == pointer),
            "{pointer} not in {listed:?}"
        );
    }
    assert_eq!(
        server.get("/v1/training-sets").await.json()["items"],
        json!([])
    );

    // The same samples to a ready model's predict: refused by sample, nothing served.
    let set = server.upload(&small_set(31, 2, 3)).await;
    let model = server.fit(&set, quick_options()).await;
    assert_eq!(model["status"], "ready", "{model}");
    let mut trajectory = samples(&good, 0, 0);
    trajectory[3]["position"][0] = json!(-1e308);
    trajectory[5]["t"] = json!(trajectory[4]["t"].as_f64().expect("t") + 5e-324);
    let reply = server
        .post_json(
            &format!("/v1/models/{}/predict", model["id"].as_str().expect("id")),
            &json!({ "samples": trajectory }),
        )
        .await;
    let listed = pointers(&reply.problem(422, "validation"));
    assert!(
        listed.iter().any(|l| l.starts_with("/samples/3/position")),
        "{listed:?}"
    );
    assert!(
        listed.iter().any(|l| l.starts_with("/samples/5/t")),
        "{listed:?}"
    );
    server.stop().await;
}
