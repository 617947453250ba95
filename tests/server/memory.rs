//! The memory budget of served models: a model file whose declared sizes are over it is
//! refused before anything is built (import answers 413, start-up lists it as not loaded),
//! a fit that could not be served is refused, and the estimate is reported.

use std::fs;
use std::time::{Duration, Instant};

use handover::dataset::synth::{SynthOptions, generate};
use handover::server::Config;
use serde_json::{Value, json};

use crate::process::status_bytes;
use crate::support::{TestServer, test_config};

/// A valid small model exported from a fit, as JSON.
async fn small_model(server: &TestServer) -> Value {
    let set = server
        .upload(&generate(&SynthOptions {
            seed: 5,
            conditions: 2,
            trajectories: 3,
            rate_hz: 30.0,
        }))
        .await;
    let model = server
        .fit(
            &set,
            json!({"fit": {"max_points": 60, "hyper_points": 30}, "calibrate": false}),
        )
        .await;
    assert_eq!(model["status"], "ready", "{model}");
    let id = model["id"].as_str().expect("id");
    server.get(&format!("/v1/models/{id}/export")).await.json()
}

/// `model` with `copies` conditions, each with `points` GP inputs (copies of its first).
fn inflated(model: &Value, copies: usize, points: usize) -> Value {
    let mut big = model.clone();
    let first = model["conditions"][0].clone();
    let input = first["gp"]["inputs"][0].clone();
    let target = first["gp"]["targets"][0].clone();
    let conditions: Vec<Value> = (0..copies)
        .map(|i| {
            let mut c = first.clone();
            c["label"] = json!(format!("c{i}"));
            c["gp"]["inputs"] = json!(vec![input.clone(); points]);
            c["gp"]["targets"] = json!(vec![target.clone(); points]);
            c["gp"]["points_used"] = json!(points);
            c
        })
        .collect();
    big["conditions"] = json!(conditions);
    big
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_import_over_the_budget_is_refused_from_its_sizes_before_anything_is_built() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = TestServer::start_with(Config {
        models_dir: dir.path().to_path_buf(),
        max_model_bytes: 256 << 20,
        max_models_bytes: 512 << 20,
        ..test_config()
    })
    .await;
    let model = small_model(&server).await;
    // 45 conditions of 2,500 inputs: about 13.5 GB of factors if built.
    let bomb = serde_json::to_vec(&inflated(&model, 45, 2_500)).expect("encode");
    let rss_before = status_bytes("self", "VmRSS");
    let start = Instant::now();
    let reply = server
        .call(
            reqwest::Method::POST,
            "/v1/models/import",
            Some(("application/json", bomb)),
        )
        .await;
    let took = start.elapsed();
    assert_eq!(reply.status, 413, "{}", reply.text());
    let detail = reply.json()["detail"].as_str().unwrap_or("").to_string();
    assert!(
        detail.contains(&(256u64 << 20).to_string()) && detail.contains("per-model"),
        "{detail}"
    );
    assert!(took < Duration::from_secs(5), "{took:?}");
    let grown = status_bytes("self", "VmRSS").saturating_sub(rss_before);
    assert!(grown < 300 << 20, "VmRSS grew by {grown} bytes");

    // Two of 4,000 inputs: each about 770 MB, over the per-model limit; one of 2,000 (192 MB)
    // fits, a second of the same size is over the total.
    let one = serde_json::to_vec(&inflated(&model, 1, 2_000)).expect("encode");
    let reply = server
        .call(
            reqwest::Method::POST,
            "/v1/models/import",
            Some(("application/json", one.clone())),
        )
        .await;
    assert_eq!(reply.status, 201, "{}", reply.text());
    let bytes = reply.json()["memory_bytes"].as_u64().expect("memory_bytes");
    assert!(
        (6 * 2000 * 2000 * 8..(6 * 2000 * 2000 * 8) * 11 / 10).contains(&bytes),
        "{bytes}"
    );
    let reply = server
        .call(
            reqwest::Method::POST,
            "/v1/models/import",
            Some(("application/json", one.clone())),
        )
        .await;
    assert_eq!(reply.status, 201, "{}", reply.text());
    let reply = server
        .call(
            reqwest::Method::POST,
            "/v1/models/import",
            Some(("application/json", one)),
        )
        .await;
    assert_eq!(reply.status, 413, "{}", reply.text());
    let detail = reply.json()["detail"].as_str().unwrap_or("").to_string();
    assert!(
        detail.contains("total") && detail.contains(&(512u64 << 20).to_string()),
        "{detail}"
    );
    let metrics = server.get("/metrics").await.text();
    assert!(
        metrics.contains("handover_model_memory_bytes{model=\""),
        "{metrics}"
    );
    let total = metrics
        .lines()
        .find_map(|l| l.strip_prefix("handover_models_memory_bytes "))
        .and_then(|v| v.parse::<u64>().ok())
        .expect("total in /metrics");
    assert!(total >= 2 * bytes, "{total}");
    server.stop().await;

    // At start-up under a smaller budget: the second model is not loaded, with the reason.
    let server = TestServer::start_with(Config {
        models_dir: dir.path().to_path_buf(),
        max_model_bytes: 256 << 20,
        max_models_bytes: 300 << 20,
        ..test_config()
    })
    .await;
    let models = server.get("/v1/models").await.json();
    let items = models["items"].as_array().expect("items");
    let served: Vec<&Value> = items.iter().filter(|m| m["status"] == "ready").collect();
    let big_served = served
        .iter()
        .filter(|m| m["memory_bytes"].as_u64() == Some(bytes))
        .count();
    assert_eq!(big_served, 1, "{models}");
    let failed: Vec<&Value> = items.iter().filter(|m| m["status"] == "failed").collect();
    assert_eq!(failed.len(), 1, "{models}");
    let error = failed[0]["error"].as_str().unwrap_or("");
    assert!(
        error.contains("total limit") && error.contains(&(300u64 << 20).to_string()),
        "{error}"
    );
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fit_that_could_not_be_served_is_refused_with_both_numbers() {
    let dir = tempfile::tempdir().expect("tempdir");
    let server = TestServer::start_with(Config {
        models_dir: dir.path().to_path_buf(),
        max_model_bytes: 4 << 20,
        ..test_config()
    })
    .await;
    let set = server
        .upload(&generate(&SynthOptions {
            seed: 6,
            conditions: 3,
            trajectories: 4,
            rate_hz: 60.0,
        }))
        .await;
    let reply = server
        .post_json(
            "/v1/models",
            &json!({"training_set": set, "options": {"fit": {"max_points": 2000, "sparse": null}}}),
        )
        .await;
    assert_eq!(reply.status, 422, "{}", reply.text());
    let text = reply.text();
    assert!(
        text.contains("max_points") && text.contains(&(4u64 << 20).to_string()),
        "{text}"
    );
    let model = server
        .fit(
            &set,
            json!({"fit": {"max_points": 100, "hyper_points": 40, "sparse": null}, "calibrate": false}),
        )
        .await;
    assert_eq!(model["status"], "ready", "{model}");
    assert!(model["memory_bytes"].as_u64().expect("bytes") > 6 * 100 * 100 * 8);
    server.stop().await;
}

/// Makes a directory read-only (immutable for root, mode 555 otherwise) until dropped.
struct ReadOnly(std::path::PathBuf);

impl ReadOnly {
    fn new(dir: &std::path::Path) -> Self {
        use std::os::unix::fs::PermissionsExt;
        let immutable = std::process::Command::new("chattr")
            .arg("+i")
            .arg(dir)
            .status()
            .is_ok_and(|s| s.success());
        if !immutable {
            fs::set_permissions(dir, fs::Permissions::from_mode(0o555)).expect("chmod");
        }
        Self(dir.to_path_buf())
    }
}

impl Drop for ReadOnly {
    fn drop(&mut self) {
        use std::os::unix::fs::PermissionsExt;
        let _ = std::process::Command::new("chattr")
            .arg("-i")
            .arg(&self.0)
            .status();
        let _ = fs::set_permissions(&self.0, fs::Permissions::from_mode(0o755));
    }
}

#[tokio::test]
async fn start_up_after_a_crash_on_a_read_only_directory_skips_the_leftovers() {
    let dir = tempfile::tempdir().expect("tempdir");
    let sets = dir.path().join("training-sets");
    fs::create_dir_all(&sets).expect("mkdir");
    let demo = concat!(env!("CARGO_MANIFEST_DIR"), "/models/demo.model.json");
    fs::copy(demo, dir.path().join("demo.model.json")).expect("copy");
    fs::write(dir.path().join(".tmp-crashed"), b"{\"half").expect("leftover");
    fs::write(sets.join(".tmp-crashed"), b"{\"half").expect("leftover");
    let _guards = [ReadOnly::new(&sets), ReadOnly::new(dir.path())];
    assert!(
        fs::remove_file(dir.path().join(".tmp-crashed")).is_err(),
        "the directory could not be made read-only"
    );
    let server = TestServer::start(dir.path()).await;
    let model = server.get("/v1/models/demo").await.json();
    assert_eq!(model["status"], "ready", "{model}");
    assert!(dir.path().join(".tmp-crashed").exists());
    server.stop().await;
}
