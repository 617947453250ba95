//! Crash safety: the real server process killed with SIGKILL while fitting and around a model
//! write, then restarted on the same models directory. No partial or corrupt model file is
//! ever loaded, the fit that was running is reported `interrupted`, and every model that was
//! ready is intact (it classifies exactly as before).

use std::time::{Duration, Instant};

use serde_json::{Value, json};

use crate::process::Process;
use crate::support::{TestServer, quick_options, small_set};

async fn post(base: &str, path: &str, body: &Value) -> Value {
    reqwest::Client::new()
        .post(format!("{base}{path}"))
        .json(body)
        .send()
        .await
        .expect("sent")
        .json()
        .await
        .expect("json")
}

async fn get(base: &str, path: &str) -> Value {
    reqwest::get(format!("{base}{path}"))
        .await
        .expect("sent")
        .json()
        .await
        .expect("json")
}

async fn status(base: &str, id: &str) -> String {
    get(base, &format!("/v1/models/{id}")).await["status"]
        .as_str()
        .unwrap_or("")
        .to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_during_fits_and_writes_loses_nothing_ready() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = Process::start(dir.path(), &[]).await;
    let set = post(
        &server.base,
        "/v1/training-sets",
        &serde_json::to_value(small_set(9, 3, 5)).expect("doc"),
    )
    .await;
    let set = set["id"].as_str().expect("set id").to_string();
    let ready = post(
        &server.base,
        "/v1/models",
        &json!({ "training_set": set, "options": quick_options() }),
    )
    .await;
    let ready = ready["id"].as_str().expect("id").to_string();
    let deadline = Instant::now() + Duration::from_secs(120);
    while status(&server.base, &ready).await != "ready" {
        assert!(Instant::now() < deadline, "fit did not finish");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let probe = json!({ "samples": small_set(10, 3, 2).conditions[2].trajectories[0].samples });
    let before = post(&server.base, &format!("/v1/models/{ready}/predict"), &probe).await;

    // 1. Killed while a slow fit runs.
    let slow = post(
        &server.base,
        "/v1/models",
        &json!({ "training_set": set, "options": { "fit": { "max_points": 1500 } } }),
    )
    .await;
    let slow = slow["id"].as_str().expect("id").to_string();
    while status(&server.base, &slow).await != "fitting" {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    server.kill();
    assert!(!dir.path().join(format!("{slow}.model.json")).exists());

    // 2. Killed at spread-out moments of quick fits, so some kills land near the model write.
    let mut killed_fits = vec![slow.clone()];
    for delay_ms in [50u64, 400, 900, 1500, 2500] {
        let server = Process::start(dir.path(), &[]).await;
        let fit = post(
            &server.base,
            "/v1/models",
            &json!({ "training_set": set, "options": quick_options() }),
        )
        .await;
        killed_fits.push(fit["id"].as_str().expect("id").to_string());
        tokio::time::sleep(Duration::from_millis(delay_ms)).await;
        server.kill();
    }

    // Restarted: every model file loads, ready models are intact, the rest interrupted.
    let server = TestServer::start(dir.path()).await;
    let readyz = server.get("/readyz").await.json();
    assert_eq!(readyz["skipped_files"], json!([]), "{readyz}");
    assert_eq!(
        server.get(&format!("/v1/models/{ready}")).await.json()["status"],
        "ready"
    );
    let after = server
        .post_json(&format!("/v1/models/{ready}/predict"), &probe)
        .await
        .json();
    assert_eq!(
        after, before,
        "the ready model classifies exactly as before"
    );
    let m = server.get(&format!("/v1/models/{slow}")).await.json();
    assert_eq!(m["status"], "interrupted", "{m}");
    for id in &killed_fits {
        let m = server.get(&format!("/v1/models/{id}")).await.json();
        let s = m["status"].as_str().expect("status");
        assert!(s == "interrupted" || s == "ready", "{id}: {m}");
        assert_eq!(
            dir.path().join(format!("{id}.model.json")).exists(),
            s == "ready",
            "{id}: a model file exists exactly when the model is ready"
        );
    }
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .expect("list")
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(".tmp-"))
        .collect();
    assert!(
        leftovers.is_empty(),
        "temporary files are cleaned at start-up"
    );
    server.stop().await;
}
