//! The `/view` page: served with its script and a strict CSP, the trajectory route it replays
//! from, and the page itself driven in headless Chromium (`tests/view/e2e.mjs`, Playwright).
//!
//! The browser test needs Debian's `chromium` and `npm ci --prefix tests/view` (playwright-core);
//! `tests/run` installs both. It saves a screenshot to `target/artifacts/view-replay.png`.

use std::path::Path;

use handover::dataset::synth::{SynthOptions, generate};
use serde_json::{Value, json};

use crate::stream::demo_dir;
use crate::support::TestServer;

const SCREENSHOT: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/target/artifacts/view-replay.png"
);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_and_its_script_are_served_self_contained() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = TestServer::start(dir.path()).await;
    for (path, media) in [("/view", "text/html"), ("/view/view.js", "text/javascript")] {
        let r = server
            .client
            .get(format!("{}{path}", server.base))
            .send()
            .await
            .expect("sent");
        assert_eq!(r.status(), 200, "{path}");
        let header = |name: &str| r.headers()[name].to_str().expect("header").to_string();
        assert!(header("content-type").starts_with(media), "{path}");
        let csp = header("content-security-policy");
        assert!(csp.contains("default-src 'self'"), "{csp}");
        assert!(csp.contains("connect-src 'self'"), "{csp}");
        let body = r.text().await.expect("body");
        // The only absolute URL is the SVG namespace, which is a name, not fetched.
        let rest = body.replace("http://www.w3.org/2000/svg", "");
        assert!(
            !rest.contains("http://") && !rest.contains("https://"),
            "{path} loads nothing from elsewhere"
        );
        if path == "/view" {
            assert!(body.contains(r#"<script src="view/view.js">"#));
        }
    }
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_trajectory_of_a_stored_set_is_served_for_replay() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = TestServer::start(dir.path()).await;
    let doc = generate(&SynthOptions {
        seed: 3,
        conditions: 2,
        trajectories: 2,
        rate_hz: 60.0,
    });
    let set = server.upload(&doc).await;
    // Index 2 is the second condition's first trajectory.
    let r = server
        .get(&format!("/v1/training-sets/{set}/trajectories/2"))
        .await
        .json();
    let expected = &doc.conditions[1].trajectories[0];
    assert_eq!(r["training_set"], set.as_str());
    assert_eq!(r["index"], 2);
    assert_eq!(r["condition"], doc.conditions[1].label.as_str());
    assert_eq!(r["id"], json!(expected.id));
    let samples = r["samples"].as_array().expect("samples");
    assert_eq!(samples.len(), expected.samples.len());
    assert_eq!(samples[0]["t"], json!(expected.samples[0].t));
    for (got, sent) in samples.iter().zip(&expected.samples) {
        for k in 0..3 {
            let g = got["position"][k].as_f64().expect("number");
            assert!((g - sent.position[k]).abs() < 1e-12);
        }
    }
    let p = server
        .get(&format!("/v1/training-sets/{set}/trajectories/4"))
        .await
        .problem(404, "not-found");
    assert!(
        p["detail"]
            .as_str()
            .expect("detail")
            .contains("has 4 trajectories"),
        "{p}"
    );
    let p = server
        .get(&format!("/v1/training-sets/{set}/trajectories/first"))
        .await
        .problem(400, "path");
    assert!(
        p["detail"].as_str().expect("detail").contains("\"first\""),
        "{p}"
    );
    server
        .get("/v1/training-sets/ts-nothing/trajectories/0")
        .await
        .problem(404, "not-found");
    server.stop().await;
}

/// Headless Chromium replays a synthetic trajectory through the page against a live server,
/// waits for the nomination marker, and reports what the page drew; the nominated condition
/// must be the one the server's own classifier (`POST /predict`, same model and trajectory)
/// nominates, and the trajectory's true condition. A second page watches that session and
/// must show the same nomination; then the first page replays the same trajectory from a local
/// file as fast as the session allows.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replay_in_chromium_plots_the_nominated_condition() {
    let dir = demo_dir();
    let server = TestServer::start(dir.path()).await;
    // Fresh trajectories of the demo's generator (the demo model is 240 Hz, 10 conditions).
    let doc = generate(&SynthOptions {
        seed: 777,
        conditions: 10,
        trajectories: 2,
        rate_hz: 240.0,
    });
    let set = server.upload(&doc).await;
    let condition = 1;
    let index = 2 * condition;
    let label = doc.conditions[condition].label.clone();
    let samples = &doc.conditions[condition].trajectories[0].samples;
    let oracle = server
        .post_json("/v1/models/demo/predict", &json!({ "samples": samples }))
        .await
        .json();
    assert_eq!(oracle["state"]["nominated"], label.as_str(), "{oracle}");

    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/view/e2e.mjs");
    let modules = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/view/node_modules");
    assert!(
        Path::new(modules).join("playwright-core").is_dir(),
        "run the suite with `tests/run`, which installs playwright-core and chromium"
    );
    let _ = std::fs::remove_file(SCREENSHOT);
    let local = tempfile::NamedTempFile::new().expect("temp file");
    let one =
        json!({ "conditions": [{ "label": label, "trajectories": [{ "samples": samples }] }] });
    std::fs::write(local.path(), one.to_string()).expect("write local file");
    let output = tokio::process::Command::new("node")
        .arg(script)
        .args(["--url", &server.base])
        .args(["--model", "demo", "--training-set", &set])
        .args(["--index", &index.to_string(), "--speed", "1"])
        .args(["--screenshot", SCREENSHOT])
        .arg("--local-file")
        .arg(local.path())
        .output()
        .await
        .expect("node runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let out: Value = serde_json::from_str(stdout.trim()).expect("the script prints JSON");
    assert_eq!(out["errors"], json!([]), "no script errors: {out}");
    let page = &out["replay"];
    assert_eq!(page["nomination"], label.as_str(), "{page}");
    assert_eq!(page["highlighted"], json!([label]), "{page}");
    assert_eq!(page["final"], label.as_str(), "{page}");
    assert_eq!(page["state"], "nominated", "{page}");
    let status = page["status"].as_str().expect("status");
    assert!(status.starts_with("Replay finished"), "{status}");
    assert!(
        status.contains(&format!("Correct: the recording is {label}")),
        "{status}"
    );
    // Every answered sample is on the observed path; each condition has one point per sample
    // until it is eliminated.
    assert_eq!(page["observed_points"], samples.len(), "{page}");
    let series = page["series"].as_array().expect("series");
    let nominated = series
        .iter()
        .find(|s| s["condition"] == label.as_str())
        .expect("nominated series");
    assert_eq!(nominated["points"], samples.len(), "{page}");
    assert!(
        page["eliminated"].as_u64().expect("count") >= 1,
        "eliminations are marked: {page}"
    );
    for view in ["top", "side"] {
        assert_eq!(page["predicted"][view], true, "{view}: {page}");
        assert_eq!(page["final_pose"][view], true, "{view}: {page}");
    }

    // The watching page joined the same session late and drew the same nomination from the
    // copied frames and samples.
    let watch = &out["watch"];
    assert_eq!(watch["nomination"], label.as_str(), "{watch}");
    assert_eq!(watch["highlighted"], json!([label]), "{watch}");
    assert_eq!(watch["final"], label.as_str(), "{watch}");
    let watched = watch["observed_points"].as_u64().expect("points") as usize;
    assert!(
        watched > 0 && watched <= samples.len(),
        "the watcher saw the samples after it joined: {watch}"
    );
    assert!(
        watch["status"]
            .as_str()
            .expect("status")
            .contains("Session over (the session ended)"),
        "{watch}"
    );

    // The same trajectory from a local file, as fast as allowed: the same answer.
    let local = &out["local"];
    assert_eq!(local["nomination"], label.as_str(), "{local}");
    assert_eq!(local["observed_points"], samples.len(), "{local}");
    assert!(
        local["status"]
            .as_str()
            .expect("status")
            .starts_with("Replay finished"),
        "{local}"
    );
    let png = std::fs::read(SCREENSHOT).expect("screenshot saved");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    server.stop().await;
}
