//! WebSocket sessions with a real client (tokio-tungstenite) against a real server, on the
//! demo model of `models/`.

use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use handover::dataset::SampleDoc;
use handover::dataset::synth::{SynthOptions, generate};
use handover::server::Config;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;

use crate::support::{TestServer, test_config};

pub(crate) type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A models directory holding a copy of the demo model.
pub(crate) fn demo_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::copy(
        concat!(env!("CARGO_MANIFEST_DIR"), "/models/demo.model.json"),
        dir.path().join("demo.model.json"),
    )
    .expect("copy demo");
    dir
}

/// A fresh trajectory of the demo's generator (240 Hz) for `condition` (index).
pub(crate) fn trajectory(condition: usize) -> (String, Vec<SampleDoc>) {
    let set = generate(&SynthOptions {
        seed: 4242,
        conditions: 10,
        trajectories: 1,
        rate_hz: 240.0,
    });
    let c = &set.conditions[condition];
    (c.label.clone(), c.trajectories[0].samples.clone())
}

pub(crate) async fn connect(server: &TestServer, query: &str) -> Socket {
    let url = format!(
        "{}/v1/models/demo/stream{query}",
        server.base.replace("http://", "ws://")
    );
    let (socket, _) = tokio_tungstenite::connect_async(url)
        .await
        .expect("connect");
    socket
}

pub(crate) async fn next_json(socket: &mut Socket) -> Value {
    loop {
        let message = tokio::time::timeout(Duration::from_secs(10), socket.next())
            .await
            .expect("a message within 10 s")
            .expect("open")
            .expect("message");
        match message {
            Message::Text(t) => return serde_json::from_str(t.as_str()).expect("JSON"),
            Message::Ping(_) | Message::Pong(_) => continue,
            other => panic!("unexpected {other:?}"),
        }
    }
}

pub(crate) async fn send(socket: &mut Socket, value: &Value) {
    socket
        .send(Message::Text(value.to_string().into()))
        .await
        .expect("send");
}

/// Reads until a message of `kind` arrives; returns it and what came before.
pub(crate) async fn until(socket: &mut Socket, kind: &str) -> (Value, Vec<Value>) {
    let mut before = Vec::new();
    loop {
        let m = next_json(socket).await;
        if m["type"] == kind {
            return (m, before);
        }
        before.push(m);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_trajectory_streams_to_a_nomination_and_predictions() {
    let dir = demo_dir();
    let server = TestServer::start(dir.path()).await;
    let mut socket = connect(&server, "").await;
    let hello = next_json(&mut socket).await;
    assert_eq!(hello["type"], "session");
    assert_eq!(hello["model"], "demo");
    assert_eq!(hello["conditions"].as_array().map(Vec::len), Some(10));

    // b-u (index 1): this test is about the protocol; accuracy on the hard pairs (b-r / t-r
    // are 4 cm and 35 degrees apart at the end) is measured in tests/end_to_end.rs.
    let (label, samples) = trajectory(1);
    // Half one by one, the rest in batches of 40.
    let half = samples.len() / 2;
    for s in &samples[..half] {
        send(&mut socket, &serde_json::to_value(s).expect("sample")).await;
    }
    for chunk in samples[half..].chunks(40) {
        send(&mut socket, &json!({ "samples": chunk })).await;
    }
    let mut probabilities = Vec::new();
    let mut nominated = Vec::new();
    let mut predictions = Vec::new();
    while probabilities.len() < samples.len() {
        let m = next_json(&mut socket).await;
        match m["type"].as_str().expect("type") {
            "probabilities" => probabilities.push(m),
            "nominated" => nominated.push(m),
            "eliminated" => {}
            "prediction" => predictions.push(m),
            other => panic!("unexpected {other}: {m}"),
        }
    }
    // Exactly one probabilities message per sample, in order.
    for (k, p) in probabilities.iter().enumerate() {
        assert_eq!(p["step"], k + 1);
        assert_eq!(p["t"], json!(samples[k].t));
    }
    assert_eq!(
        nominated.len(),
        1,
        "{nominated:?} last: {}",
        probabilities[probabilities.len() - 1]
    );
    assert_eq!(nominated[0]["condition"], label.as_str());
    let step = nominated[0]["step"].as_u64().expect("step") as usize;
    assert!(step < samples.len(), "nominated before the end");
    // Predictions: at nomination and refreshed; the rest may still be on the way.
    while predictions.len() < 2 {
        let (p, _) = until(&mut socket, "prediction").await;
        predictions.push(p);
    }
    assert_eq!(predictions[0]["from_step"], step);
    for p in &predictions {
        assert_eq!(p["condition"], label.as_str());
        let poses = p["poses"].as_array().expect("poses");
        assert_eq!(
            poses.len(),
            p["horizon_steps"].as_u64().expect("horizon") as usize
        );
        assert_eq!(
            p["final_pose"]["position"].as_array().map(Vec::len),
            Some(3)
        );
    }
    assert!(predictions[1]["from_step"].as_u64() > predictions[0]["from_step"].as_u64());

    // Reset starts over on the same model.
    send(&mut socket, &json!({ "type": "reset" })).await;
    let (ack, _) = until(&mut socket, "reset").await;
    assert!(ack["decision"]["theta_nom"].is_number());
    send(
        &mut socket,
        &serde_json::to_value(&samples[0]).expect("sample"),
    )
    .await;
    let (first, _) = until(&mut socket, "probabilities").await;
    assert_eq!(first["step"], 1);
    socket.close(None).await.expect("close");
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_messages_get_error_frames_and_the_session_goes_on() {
    let dir = demo_dir();
    let server = TestServer::start(dir.path()).await;
    let mut socket = connect(&server, "?theta_nom=0.95").await;
    let hello = next_json(&mut socket).await;
    assert_eq!(
        hello["decision"]["theta_nom"], 0.95,
        "query overrides apply"
    );
    let (_, samples) = trajectory(0);
    send(
        &mut socket,
        &serde_json::to_value(&samples[0]).expect("sample"),
    )
    .await;
    assert_eq!(next_json(&mut socket).await["step"], 1);

    let mut backwards = serde_json::to_value(&samples[1]).expect("sample");
    backwards["t"] = json!(samples[0].t - 0.1);
    let mut not_unit = serde_json::to_value(&samples[1]).expect("sample");
    not_unit["orientation"] = json!([0.5, 0.0, 0.0, 0.0]);
    let cases: Vec<(String, &str, Option<&str>)> = vec![
        (
            "{\"t\": 0.1, \"position\": [".into(),
            "malformed-json",
            None,
        ),
        (
            r#"{"t": NaN, "position": [0, 0, 1], "orientation": [1, 0, 0, 0]}"#.into(),
            "malformed-json",
            None,
        ),
        (not_unit.to_string(), "invalid-sample", Some("orientation")),
        (backwards.to_string(), "invalid-sample", Some("t")),
        (r#"{"type": "teleport"}"#.into(), "unknown-type", None),
        (
            r#"{"type": "settings", "decision": {"theta_nom": 0.5}}"#.into(),
            "settings-too-late",
            None,
        ),
    ];
    for (text, code, field) in &cases {
        socket
            .send(Message::Text(text.clone().into()))
            .await
            .expect("send");
        let e = next_json(&mut socket).await;
        assert_eq!(e["type"], "error", "{text}: {e}");
        assert_eq!(e["code"], *code, "{text}: {e}");
        assert!(!e["message"].as_str().unwrap_or("").is_empty());
        if let Some(field) = field {
            assert_eq!(e["field"], *field, "{e}");
            assert_eq!(e["step"], 2, "the step the sample would have had");
        }
    }
    // The session goes on where it was.
    send(
        &mut socket,
        &serde_json::to_value(&samples[1]).expect("sample"),
    )
    .await;
    let p = next_json(&mut socket).await;
    assert_eq!(
        (p["type"].as_str(), p["step"].as_u64()),
        (Some("probabilities"), Some(2))
    );

    // A binary frame is a protocol violation: closed with 1003.
    socket
        .send(Message::Binary(vec![1, 2, 3].into()))
        .await
        .expect("send");
    let closed = next_close(&mut socket).await;
    assert_eq!(closed, Some(CloseCode::Unsupported));
    server.stop().await;
}

async fn next_close(socket: &mut Socket) -> Option<CloseCode> {
    loop {
        match tokio::time::timeout(Duration::from_secs(10), socket.next())
            .await
            .expect("close within 10 s")
        {
            Some(Ok(Message::Close(frame))) => return frame.map(|f| f.code),
            Some(Ok(_)) => continue,
            Some(Err(_)) | None => return None,
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_models_idle_sessions_limits_and_hang_ups() {
    let dir = demo_dir();
    let server = TestServer::start_with(Config {
        models_dir: dir.path().to_path_buf(),
        session_idle_timeout: Duration::from_millis(300),
        max_sessions: 1,
        ..test_config()
    })
    .await;
    // 404 before the upgrade.
    server.upgrade_refused("/v1/models/nope/stream", 404).await;
    // A plain GET (no upgrade) is told what the route is.
    server
        .get("/v1/models/demo/stream")
        .await
        .problem(426, "websocket-required");

    // Idle: closed with 4408.
    let mut socket = connect(&server, "").await;
    assert_eq!(next_json(&mut socket).await["type"], "session");
    // The only session slot is taken: a second gets 503.
    server.upgrade_refused("/v1/models/demo/stream", 503).await;
    assert_eq!(next_close(&mut socket).await, Some(CloseCode::from(4408)));
    drop(socket);

    // Hanging up mid-stream leaves the server healthy and the slot free again.
    let mut socket = connect(&server, "").await;
    next_json(&mut socket).await;
    let (_, samples) = trajectory(1);
    for s in &samples[..30] {
        send(&mut socket, &serde_json::to_value(s).expect("sample")).await;
    }
    drop(socket);
    let mut freed = false;
    for _ in 0..50 {
        let metrics = server.get("/metrics").await.text();
        if metrics.contains("handover_sessions_active 0") {
            freed = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(freed, "the session ended");
    assert_eq!(server.get("/healthz").await.status, 200);
    let mut socket = connect(&server, "").await;
    assert_eq!(next_json(&mut socket).await["type"], "session");
    socket.close(None).await.expect("close");
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_replay_client_prints_the_nomination_with_latencies() {
    let dir = demo_dir();
    let server = TestServer::start(dir.path()).await;
    let file = dir.path().join("test.json");
    let set = generate(&SynthOptions {
        seed: 4242,
        conditions: 10,
        trajectories: 2,
        rate_hz: 240.0,
    });
    std::fs::write(&file, serde_json::to_vec(&set).expect("encode")).expect("write");
    let output = tokio::process::Command::new(env!("CARGO_BIN_EXE_handover"))
        .args([
            "replay",
            "--url",
            &server.base,
            "--model",
            "demo",
            "--condition",
            "b-u",
        ])
        .arg(&file)
        .args(["--rate", "0"])
        .output()
        .await
        .expect("run replay");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let samples = set.conditions[1].trajectories[0].samples.len();
    assert!(
        stdout.contains(&format!("{samples} of {samples} samples answered")),
        "{stdout}"
    );
    assert!(stdout.contains("nominated b-u by"), "{stdout}");
    assert!(stdout.contains("prediction for b-u"), "{stdout}");
    assert!(
        stdout.contains("(correct; true condition \"b-u\")"),
        "{stdout}"
    );
    assert!(stdout.contains("latency p50"), "{stdout}");
    server.stop().await;
}

/// `examples/stream.py` runs against a real server and reports the nomination. It imports the
/// Python client from `clients/python/src` (through `PYTHONPATH`, so the package need not be
/// installed; its dependencies `httpx` and `websockets` must be, as `tests/run` does).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_python_example_streams_a_trajectory() {
    let dir = demo_dir();
    let server = TestServer::start(dir.path()).await;
    let output = tokio::process::Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/stream.py"))
        .env(
            "PYTHONPATH",
            concat!(env!("CARGO_MANIFEST_DIR"), "/clients/python/src"),
        )
        .args(["--url", &server.base])
        .args(["--model", "demo", "--condition", "1"])
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/train.json"))
        .output()
        .await
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(stdout.contains("session s1 on demo"), "{stdout}");
    assert!(stdout.contains("nominated b-u"), "{stdout}");
    assert!(stdout.contains("prediction"), "{stdout}");
    assert!(
        stdout.contains("nominated b-u after 425 samples; true condition: b-u"),
        "{stdout}"
    );
    server.stop().await;
}

/// `handover health`, the container health check: 0 against a live server, 1 once it stopped.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_health_command_tells_a_live_server_from_a_stopped_one() {
    let dir = tempfile::tempdir().expect("temp dir");
    let server = TestServer::start(dir.path()).await;
    let addr = server.base.trim_start_matches("http://").to_string();
    let health = |addr: String| async move {
        tokio::process::Command::new(env!("CARGO_BIN_EXE_handover"))
            .args(["health", "--addr", &addr])
            .output()
            .await
            .expect("run health")
            .status
            .code()
    };
    assert_eq!(health(addr.clone()).await, Some(0));
    server.stop().await;
    assert_eq!(health(addr).await, Some(1));
}

/// A client that sends but never reads: once the server's buffers to it are full, its session
/// waits on a write; after the idle timeout the server drops the connection and frees the slot.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_never_reads_is_disconnected_after_the_idle_timeout() {
    let dir = demo_dir();
    let server = TestServer::start_with(Config {
        models_dir: dir.path().to_path_buf(),
        session_idle_timeout: Duration::from_secs(1),
        max_messages_per_s: 0,
        ..test_config()
    })
    .await;
    let mut socket = connect(&server, "").await;
    let (_, samples) = trajectory(1);
    // Batches of the trajectory again and again, replies never read; the sends stall once the
    // server stops reading, so they run in their own task.
    let flood = tokio::spawn(async move {
        for _ in 0..400 {
            if socket
                .send(Message::Text(
                    json!({ "samples": samples }).to_string().into(),
                ))
                .await
                .is_err()
            {
                break;
            }
        }
        socket
    });
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    let mut seen_open = false;
    loop {
        let open = server.get("/v1/sessions").await.json()["items"]
            .as_array()
            .map_or(0, Vec::len);
        seen_open |= open == 1;
        if seen_open && open == 0 {
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the session of a client that never reads is still open after 30 s"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    flood.abort();
    server.stop().await;
}

/// The samples of `a` up to `split` of its length, then those of `b` from `split` on, with
/// `b`'s times moved to follow on: a hand that changes its mind.
pub(crate) fn change_of_mind(a: &[SampleDoc], b: &[SampleDoc], split: f64) -> Vec<SampleDoc> {
    let (ka, kb) = (
        (a.len() as f64 * split) as usize,
        (b.len() as f64 * split) as usize,
    );
    let mut out = a[..ka].to_vec();
    let shift = out.last().map_or(0.0, |s| s.t) + (b[1].t - b[0].t) - b[kb].t;
    out.extend(b[kb..].iter().map(|s| SampleDoc {
        t: s.t + shift,
        ..s.clone()
    }));
    out
}

#[tokio::test]
async fn a_revoked_nomination_is_sent_cleared_and_may_be_made_again() {
    let dir = demo_dir();
    let server = TestServer::start_with(Config {
        models_dir: dir.path().to_path_buf(),
        ..test_config()
    })
    .await;
    let (_, a) = trajectory(1);
    let (_, b) = trajectory(6);
    let samples = change_of_mind(&a, &b, 0.5);
    let mut socket = connect(
        &server,
        "?revoke_below=0.3&warmup=5&window=5&theta_nom=0.6&rho_nom=2&theta_elim=0&rho_elim=0",
    )
    .await;
    let (hello, _) = until(&mut socket, "session").await;
    assert_eq!(hello["decision"]["revoke_below"], 0.3);
    let mut frames = Vec::new();
    for s in &samples {
        send(&mut socket, &serde_json::to_value(s).expect("sample")).await;
        loop {
            let m = next_json(&mut socket).await;
            let done = m["type"] == "probabilities";
            frames.push(m);
            if done {
                break;
            }
        }
    }
    // Events of the last sample come after its probabilities: one more message may be due.
    send(&mut socket, &json!({"type": "reset"})).await;
    let (_, tail) = until(&mut socket, "reset").await;
    frames.extend(tail);
    let events: Vec<&Value> = frames
        .iter()
        .filter(|m| m["type"] == "nominated" || m["type"] == "revoked")
        .collect();
    let revoked = events
        .iter()
        .position(|m| m["type"] == "revoked")
        .unwrap_or_else(|| panic!("no revocation in {events:?}"));
    assert!(revoked > 0 && events[revoked - 1]["type"] == "nominated");
    let (nominated, revocation) = (events[revoked - 1], events[revoked]);
    assert_eq!(revocation["condition"], nominated["condition"]);
    assert_eq!(revocation["rule"], "revocation");
    assert!(revocation["step"].as_u64().unwrap() > nominated["step"].as_u64().unwrap());
    assert!(revocation["t"].as_f64().unwrap() > nominated["t"].as_f64().unwrap());
    // After the revocation no prediction of the revoked nomination is sent, and the next
    // probabilities frame shows the session undecided again until a new nomination.
    let at = frames
        .iter()
        .position(|m| m["type"] == "revoked")
        .expect("revoked frame");
    let renominated = frames[at..].iter().position(|m| m["type"] == "nominated");
    let until_next = renominated.map_or(frames.len(), |k| at + k);
    assert!(
        frames[at..until_next]
            .iter()
            .all(|m| m["type"] != "prediction"),
        "a prediction after the revocation, before any new nomination"
    );
    // The rules run again after the revocation: the session nominates again, later.
    let again = renominated
        .map(|k| &frames[at + k])
        .expect("nominated again");
    assert!(again["step"].as_u64().unwrap() > revocation["step"].as_u64().unwrap());
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_message_over_1_mib_is_answered_with_close_1009() {
    let dir = demo_dir();
    let server = TestServer::start(dir.path()).await;
    let over = "x".repeat((1 << 20) + 10);

    // A session: the close frame 1009 arrives, not a dropped connection.
    let mut socket = connect(&server, "").await;
    let hello = next_json(&mut socket).await;
    assert_eq!(hello["type"], "session");
    assert_eq!(hello["max_message_bytes"], 1 << 20);
    let _ = socket.send(Message::Text(over.clone().into())).await;
    assert_eq!(next_close(&mut socket).await, Some(CloseCode::Size));

    // A watcher of a session, the same.
    let mut session = connect(&server, "").await;
    next_json(&mut session).await;
    let listed = server.get("/v1/sessions").await.json();
    let id = listed["items"][0]["id"].as_str().expect("id").to_string();
    let url = format!(
        "{}/v1/sessions/{id}/watch",
        server.base.replace("http://", "ws://")
    );
    let (mut watcher, _) = tokio_tungstenite::connect_async(url)
        .await
        .expect("connect watcher");
    assert_eq!(next_json(&mut watcher).await["type"], "watching");
    let _ = watcher.send(Message::Text(over.into())).await;
    assert_eq!(next_close(&mut watcher).await, Some(CloseCode::Size));

    // Messages up to the limit are still read (and answered as JSON errors).
    let at_limit = format!("\"{}\"", "y".repeat((1 << 20) - 2));
    session
        .send(Message::Text(at_limit.into()))
        .await
        .expect("send");
    assert_eq!(next_json(&mut session).await["type"], "error");
    session.close(None).await.expect("close");
    server.stop().await;
}

/// A deliberately overloaded session: batches of 1000 samples 1 us apart, sent as fast as the
/// socket takes them, are a stream the server cannot serve in real time. Every reply carries
/// its server time; past the bound (1 s here) the session is warned with `lagging`, new
/// sessions meanwhile get 503 `overloaded` with `Retry-After`, and past twice the bound the
/// session is closed with 1013 instead of being served later; then new sessions are let in.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_overloaded_session_is_warned_then_closed_with_1013_and_new_ones_wait() {
    let dir = demo_dir();
    let server = TestServer::start_with(Config {
        models_dir: dir.path().to_path_buf(),
        max_reply_lag: Duration::from_millis(1000),
        max_messages_per_s: 0,
        ..test_config()
    })
    .await;
    // Nothing decided (no rollouts): only classification is measured.
    let socket = connect(&server, "?warmup=1000000").await;
    let (mut sink, mut stream) = socket.split();
    let (_, samples) = trajectory(1);
    let first = samples[0].clone();
    let writer = tokio::spawn(async move {
        let mut k = 0u64;
        loop {
            let batch: Vec<SampleDoc> = (0..1000)
                .map(|_| {
                    k += 1;
                    SampleDoc {
                        t: k as f64 * 1e-6,
                        ..first.clone()
                    }
                })
                .collect();
            let text = json!({ "samples": batch }).to_string();
            if sink.send(Message::Text(text.into())).await.is_err() {
                return k;
            }
        }
    });
    let deadline = tokio::time::Instant::now() + Duration::from_secs(120);
    let (mut replies, mut server_us_seen, mut lagging, mut refused) = (0u64, 0u64, None, None);
    let close = loop {
        let message = tokio::time::timeout_at(deadline, stream.next())
            .await
            .expect("the session is closed within 120 s");
        let text = match message {
            Some(Ok(Message::Text(t))) => t,
            Some(Ok(Message::Close(frame))) => break frame,
            Some(Ok(_)) => continue,
            other => panic!("the connection ended without a close frame: {other:?}"),
        };
        if text.as_str().starts_with(r#"{"type":"probabilities""#) {
            replies += 1;
            // Parse a few: they carry the server's receive-to-send time.
            if replies % 997 == 1 {
                let m: Value = serde_json::from_str(text.as_str()).expect("JSON");
                assert!(m["server_us"].is_u64(), "{m}");
                server_us_seen += 1;
            }
            continue;
        }
        let m: Value = serde_json::from_str(text.as_str()).expect("JSON");
        match m["type"].as_str() {
            Some("session") => {}
            Some("lagging") if lagging.is_none() => {
                // The session is over its bound until it is closed at twice it: meanwhile the
                // server is over capacity.
                let url = format!(
                    "{}/v1/models/demo/stream",
                    server.base.replace("http://", "ws://")
                );
                refused = Some(match tokio_tungstenite::connect_async(url).await {
                    Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
                        let retry = r.headers().get("retry-after").cloned();
                        let body: Value =
                            serde_json::from_slice(r.body().as_deref().unwrap_or_default())
                                .expect("a problem document");
                        (r.status().as_u16(), retry, body)
                    }
                    other => panic!("a new session during overload: {other:?}"),
                });
                lagging = Some(m);
            }
            // A lag that dipped under the bound and rose again is warned about again.
            Some("lagging") => {}
            _ => panic!("unexpected {m}"),
        }
    };
    let lagging = lagging.expect("a lagging warning before the close");
    assert!(
        lagging["lag_ms"].as_f64().expect("lag_ms") > 1000.0,
        "{lagging}"
    );
    assert_eq!(lagging["max_lag_ms"], 1000.0);
    assert_eq!(lagging["close_lag_ms"], 2000.0);
    let (status, retry, body) = refused.expect("a refused session");
    assert_eq!(status, 503, "{body}");
    assert_eq!(body["type"], "urn:handover:problem:overloaded", "{body}");
    assert_eq!(retry.as_ref().and_then(|v| v.to_str().ok()), Some("1"));
    let close = close.expect("a close frame");
    assert_eq!(close.code, CloseCode::from(1013), "{}", close.reason);
    assert!(replies > 1000 && server_us_seen > 0, "{replies} replies");
    let sent = writer.await.expect("writer");
    assert!(replies < sent, "closed before serving all {sent} samples");
    // The overloaded session is gone: new sessions are let in again.
    let mut socket = connect(&server, "").await;
    assert_eq!(next_json(&mut socket).await["type"], "session");
    socket.close(None).await.expect("close");
    server.stop().await;
}
