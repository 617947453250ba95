//! Bearer tokens: writes need one when tokens are configured; reads and streams too with
//! `auth_reads`; probes stay open; refusals are 401 problem+json and change nothing.

use futures_util::StreamExt;
use handover::server::Config;
use reqwest::Method;
use serde_json::json;

use crate::support::{TestServer, small_set, test_config};

const TOKEN: &str = "test-token-0123456789";

async fn server(dir: &std::path::Path, reads: bool) -> TestServer {
    std::fs::copy(
        concat!(env!("CARGO_MANIFEST_DIR"), "/models/demo.model.json"),
        dir.join("demo.model.json"),
    )
    .expect("copy demo");
    TestServer::start_with(Config {
        models_dir: dir.to_path_buf(),
        api_tokens: vec![TOKEN.into()],
        auth_reads: reads,
        ..test_config()
    })
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn writes_need_a_valid_token() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = server(dir.path(), false).await;
    let doc = serde_json::to_vec(&small_set(1, 2, 2)).expect("doc");
    let upload = |auth: Option<&'static str>| {
        let mut r = server
            .client
            .post(format!("{}/v1/training-sets", server.base))
            .header("content-type", "application/json")
            .body(doc.clone());
        if let Some(a) = auth {
            r = r.header("authorization", a);
        }
        r.send()
    };
    for auth in [
        None,
        Some("Bearer wrong-token-0123456789"),
        Some("Basic abc"),
    ] {
        let r = upload(auth).await.expect("sent");
        assert_eq!(r.status(), 401, "{auth:?}");
        assert_eq!(
            r.headers()["www-authenticate"].to_str().expect("header"),
            "Bearer realm=\"handover\""
        );
        let p: serde_json::Value = r.json().await.expect("problem");
        assert_eq!(p["type"], "urn:handover:problem:unauthorized");
    }
    // Refused requests stored nothing; reads are open.
    let listed = server.get("/v1/training-sets").await;
    assert_eq!(listed.json()["items"], json!([]));
    assert_eq!(server.get("/v1/models/demo").await.status, 200);
    // The spec documents the 401.
    let r = server.call(Method::DELETE, "/v1/models/demo", None).await;
    r.problem(401, "unauthorized");
    let r = upload(Some("Bearer test-token-0123456789"))
        .await
        .expect("sent");
    assert_eq!(r.status(), 201);
    let r = upload(Some("bearer test-token-0123456789"))
        .await
        .expect("sent");
    assert_eq!(r.status(), 201, "the scheme is case-insensitive");
    server.stop().await;
}

/// A refusal is sent before the body is needed; the server still reads the body, so that the
/// client is not reset mid-upload and receives its 401 (an 8 MiB body makes the race certain).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_large_upload_still_gets_its_401() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = server(dir.path(), false).await;
    let body = vec![b' '; 8 << 20];
    for attempt in 0..5 {
        let r = reqwest::Client::new()
            .post(format!("{}/v1/training-sets", server.base))
            .header("content-type", "application/json")
            .body(body.clone())
            .send()
            .await
            .unwrap_or_else(|e| panic!("attempt {attempt}: the 401 was lost: {e:?}"));
        assert_eq!(r.status(), 401, "attempt {attempt}");
    }
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_auth_reads_everything_but_probes_needs_a_token() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = server(dir.path(), true).await;
    for open in [
        "/healthz",
        "/readyz",
        "/openapi.yaml",
        "/view",
        "/view/view.js",
    ] {
        assert_eq!(server.get(open).await.status, 200, "{open}");
    }
    for closed in [
        "/v1/models",
        "/v1/models/demo",
        "/v1/training-sets",
        "/v1/sessions",
        "/v1/sessions/s1/watch",
        "/metrics",
    ] {
        server.get(closed).await.problem(401, "unauthorized");
    }
    let r = server
        .client
        .get(format!("{}/v1/models/demo", server.base))
        .bearer_auth(TOKEN)
        .send()
        .await
        .expect("sent");
    assert_eq!(r.status(), 200);

    // Streams: refused before the upgrade without a token; a header or ?access_token= works,
    // and the token does not reach the decision-parameter parser.
    let ws = server.base.replace("http://", "ws://");
    server.upgrade_refused("/v1/models/demo/stream", 401).await;
    let url = format!("{ws}/v1/models/demo/stream?theta_nom=0.95&access_token={TOKEN}");
    let (mut socket, _) = tokio_tungstenite::connect_async(url)
        .await
        .expect("connect");
    let hello = socket.next().await.expect("message").expect("ok");
    let hello: serde_json::Value =
        serde_json::from_str(hello.to_text().expect("text")).expect("json");
    assert_eq!(hello["decision"]["theta_nom"], 0.95);
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut request = format!("{ws}/v1/models/demo/stream")
        .into_client_request()
        .expect("request");
    request.headers_mut().insert(
        "authorization",
        format!("Bearer {TOKEN}").parse().expect("header"),
    );
    let (mut socket, _) = tokio_tungstenite::connect_async(request)
        .await
        .expect("connect");
    assert!(socket.next().await.is_some());
    server.stop().await;
}
