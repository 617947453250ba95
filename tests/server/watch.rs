//! Watching a session: `GET /v1/sessions` lists open sessions; a watcher on
//! `/v1/sessions/{id}/watch` gets every frame the session's client gets, in order, plus the
//! accepted samples, and is closed when the session ends.

use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use handover::server::Config;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;

use crate::stream::{Socket, connect, demo_dir, next_json, send, trajectory, until};
use crate::support::{TestServer, test_config};

async fn watch(server: &TestServer, id: &str) -> Socket {
    let url = format!(
        "{}/v1/sessions/{id}/watch",
        server.base.replace("http://", "ws://")
    );
    tokio_tungstenite::connect_async(url)
        .await
        .expect("connect watcher")
        .0
}

/// The close frame that ends `socket`, skipping text frames.
async fn close_code(socket: &mut Socket) -> (CloseCode, String) {
    loop {
        let m = tokio::time::timeout(Duration::from_secs(10), socket.next())
            .await
            .expect("closed within 10 s");
        match m {
            Some(Ok(Message::Close(Some(f)))) => return (f.code, f.reason.to_string()),
            Some(Ok(Message::Text(_) | Message::Ping(_) | Message::Pong(_))) => continue,
            other => panic!("expected a close frame, got {other:?}"),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_watcher_gets_every_frame_of_the_session_and_its_samples() {
    let dir = demo_dir();
    let server = TestServer::start(dir.path()).await;
    assert_eq!(server.get("/v1/sessions").await.json()["items"], json!([]));

    let mut session = connect(&server, "").await;
    let hello = next_json(&mut session).await;
    let id = hello["session_id"]
        .as_str()
        .expect("session id")
        .to_string();
    assert_eq!(hello["max_messages_per_s"], 1000);
    let listed = server.get("/v1/sessions").await.json();
    assert_eq!(listed["items"][0]["id"], id.as_str());
    assert_eq!(listed["items"][0]["model"], "demo");
    assert_eq!(listed["items"][0]["watchers"], 0);

    let mut watcher = watch(&server, &id).await;
    let watching = next_json(&mut watcher).await;
    assert_eq!(watching["type"], "watching");
    assert_eq!(watching["session"], id.as_str());
    assert_eq!(watching["model"], "demo");
    assert_eq!(watching["conditions"], hello["conditions"]);
    assert_eq!(watching["decision"], hello["decision"]);
    assert_eq!(watching["samples"], 0);
    assert_eq!(
        server.get("/v1/sessions").await.json()["items"][0]["watchers"],
        1
    );
    assert!(
        server
            .get("/metrics")
            .await
            .text()
            .contains("handover_watchers_active 1")
    );

    let (label, samples) = trajectory(1);
    for chunk in samples.chunks(50) {
        send(&mut session, &json!({ "samples": chunk })).await;
    }
    // Everything the client gets up to its reset acknowledgement (a late prediction included).
    let mut seen = 0;
    let mut client_frames = Vec::new();
    while seen < samples.len() {
        let m = next_json(&mut session).await;
        seen += usize::from(m["type"] == "probabilities");
        client_frames.push(m);
    }
    // A watcher joining now gets this trajectory's events so far and its latest prediction.
    let mut late = watch(&server, &id).await;
    let watching = next_json(&mut late).await;
    assert_eq!(watching["samples"], samples.len());
    let events: Vec<&Value> = client_frames
        .iter()
        .filter(|m| m["type"] == "eliminated" || m["type"] == "nominated")
        .collect();
    assert!(events.len() >= 2, "eliminations and a nomination");
    for event in events {
        assert_eq!(&next_json(&mut late).await, event);
    }
    let prediction = next_json(&mut late).await;
    assert_eq!(prediction["type"], "prediction", "{prediction}");
    assert_eq!(prediction["condition"], label.as_str());
    drop(late);

    send(&mut session, &json!({ "type": "reset" })).await;
    let (ack, late) = until(&mut session, "reset").await;
    client_frames.extend(late);
    client_frames.push(ack);
    assert!(
        client_frames
            .iter()
            .any(|m| m["type"] == "nominated" && m["condition"] == label.as_str()),
        "the session nominates {label}"
    );

    let (_, watched) = until(&mut watcher, "reset").await;
    let (observed, copied): (Vec<Value>, Vec<Value>) =
        watched.into_iter().partition(|m| m["type"] == "sample");
    assert_eq!(
        copied,
        client_frames[..client_frames.len() - 1],
        "the watcher sees the client's frames, in order"
    );
    assert_eq!(observed.len(), samples.len());
    for (k, (m, s)) in observed.iter().zip(&samples).enumerate() {
        assert_eq!(m["step"], k + 1);
        assert_eq!(m["t"], json!(s.t));
        assert_eq!(m["position"], json!(s.position));
        assert_eq!(m["orientation"], json!(s.orientation));
    }
    assert_eq!(
        server.get("/v1/sessions").await.json()["items"][0]["samples"],
        samples.len()
    );

    // The session ends: the watcher is closed, the list is empty again.
    session.close(None).await.expect("close");
    let (code, reason) = close_code(&mut watcher).await;
    assert_eq!(code, CloseCode::Normal);
    assert_eq!(reason, "the session ended");
    for _ in 0..50 {
        if server.get("/v1/sessions").await.json()["items"] == json!([]) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(server.get("/v1/sessions").await.json()["items"], json!([]));
    server
        .get(&format!("/v1/sessions/{id}/watch"))
        .await
        .problem(404, "not-found");
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_watcher_learns_why_the_server_closed_the_session() {
    let dir = demo_dir();
    let server = TestServer::start_with(Config {
        models_dir: dir.path().to_path_buf(),
        session_idle_timeout: Duration::from_millis(2000),
        max_sessions: 2,
        ..test_config()
    })
    .await;
    let mut session = connect(&server, "").await;
    let id = next_json(&mut session).await["session_id"]
        .as_str()
        .expect("id")
        .to_string();
    // Not a WebSocket request: 426, and the session is untouched.
    server
        .get(&format!("/v1/sessions/{id}/watch"))
        .await
        .problem(426, "websocket-required");
    let mut watcher = watch(&server, &id).await;
    assert_eq!(next_json(&mut watcher).await["type"], "watching");
    // Watchers count against --max-sessions: the session and this watcher hold both slots.
    server
        .upgrade_refused(&format!("/v1/sessions/{id}/watch"), 503)
        .await;
    // Text from a watcher is ignored, not an error.
    watcher
        .send(Message::Text("hello".into()))
        .await
        .expect("send");
    let closed = next_json(&mut watcher).await;
    assert_eq!(closed["type"], "closed", "{closed}");
    assert_eq!(closed["code"], 4408);
    assert!(
        closed["reason"]
            .as_str()
            .expect("reason")
            .starts_with("no message for"),
        "{closed}"
    );
    assert_eq!(close_code(&mut watcher).await.0, CloseCode::Normal);
    server.stop().await;
}

/// Shutdown waits for open sessions and watchers: both get 1001 before the server returns, on
/// a runtime that is dropped right after (as `handover serve`'s is), and shutdown takes far
/// less than the bound of 5 s.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_closes_sessions_and_watchers_with_1001_before_returning() {
    let dir = demo_dir();
    let server = TestServer::start_on_own_runtime(Config {
        models_dir: dir.path().to_path_buf(),
        ..test_config()
    })
    .await;
    let mut session = connect(&server, "").await;
    let hello = next_json(&mut session).await;
    let id = hello["session_id"]
        .as_str()
        .expect("session id")
        .to_string();
    let (_, samples) = trajectory(1);
    send(&mut session, &json!({ "samples": samples[..20] })).await;
    let mut watcher = watch(&server, &id).await;
    assert_eq!(next_json(&mut watcher).await["type"], "watching");

    let started = std::time::Instant::now();
    server.stop().await;
    let took = started.elapsed();
    assert!(took < Duration::from_secs(4), "shutdown took {took:?}");
    for socket in [&mut session, &mut watcher] {
        let (code, reason) = close_code(socket).await;
        assert_eq!(code, CloseCode::Away, "{reason}");
        assert_eq!(reason, "server shutting down");
    }
}
