//! Under a flood of prediction requests and streaming batches the server keeps answering
//! `/healthz` quickly: CPU work runs off the async workers and is bounded.

use std::time::{Duration, Instant};

use futures_util::SinkExt;
use handover::dataset::synth::{SynthOptions, generate};
use handover::server::Config;
use serde_json::json;
use tokio_tungstenite::tungstenite::Message;

use crate::support::{TestServer, test_config};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn healthz_stays_responsive_during_a_flood() {
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::copy(
        concat!(env!("CARGO_MANIFEST_DIR"), "/models/demo.model.json"),
        dir.path().join("demo.model.json"),
    )
    .expect("copy demo");
    let server = TestServer::start_with(Config {
        models_dir: dir.path().to_path_buf(),
        max_messages_per_s: 0,
        ..test_config()
    })
    .await;
    let set = generate(&SynthOptions {
        seed: 77,
        conditions: 10,
        trajectories: 2,
        rate_hz: 240.0,
    });
    let samples = set.conditions[4].trajectories[0].samples.clone();
    let stop = Instant::now() + Duration::from_secs(3);

    let mut flood = Vec::new();
    for _ in 0..12 {
        let client = server.client.clone();
        let url = format!("{}/v1/models/demo/predict", server.base);
        let body = json!({ "samples": samples }).to_string();
        flood.push(tokio::spawn(async move {
            let mut n = 0;
            while Instant::now() < stop {
                let r = client
                    .post(&url)
                    .header("content-type", "application/json")
                    .body(body.clone())
                    .send()
                    .await;
                if r.is_ok() {
                    n += 1;
                }
            }
            n
        }));
    }
    for _ in 0..4 {
        let url = format!(
            "{}/v1/models/demo/stream",
            server.base.replace("http://", "ws://")
        );
        let batch = json!({ "samples": samples }).to_string();
        flood.push(tokio::spawn(async move {
            let (mut socket, _) = tokio_tungstenite::connect_async(url)
                .await
                .expect("connect");
            let mut n = 0;
            while Instant::now() < stop {
                // This client never reads its replies: backpressure stops its sends, so
                // each send is bounded by the flood's end.
                let left = stop.saturating_duration_since(Instant::now());
                let reset = json!({ "type": "reset" }).to_string();
                let sent = tokio::time::timeout(left, async {
                    socket.send(Message::Text(reset.into())).await?;
                    socket.send(Message::Text(batch.clone().into())).await
                })
                .await;
                if !matches!(sent, Ok(Ok(()))) {
                    break;
                }
                n += 1;
            }
            n
        }));
    }

    let mut worst = Duration::ZERO;
    let mut probes = 0;
    while Instant::now() < stop {
        let start = Instant::now();
        let r = server
            .client
            .get(format!("{}/healthz", server.base))
            .send()
            .await
            .expect("healthz answered");
        assert_eq!(r.status(), 200);
        worst = worst.max(start.elapsed());
        probes += 1;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let mut sent = 0;
    for f in flood {
        sent += f.await.expect("flood task");
    }
    eprintln!(
        "slowest /healthz {worst:?} over {probes} probes; flood: {sent} requests and batches"
    );
    assert!(sent > 20, "the flood ran ({sent} requests and batches)");
    assert!(probes >= 10);
    assert!(
        worst < Duration::from_millis(500),
        "slowest /healthz during the flood: {worst:?}"
    );
    server.stop().await;
}
