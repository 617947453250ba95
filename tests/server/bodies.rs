//! Large request bodies: at most `compute_slots` of them are held in memory at once (the
//! server's peak resident memory, VmHWM of `/proc/<pid>/status`, stays bounded while twelve
//! arrive together), and they are parsed off the async workers (`/healthz` answers quickly
//! while they are).

use std::time::{Duration, Instant};

use crate::process::{Process, status_bytes};
use crate::support::small_set;
use bytes::Bytes;

async fn post(server: &Process, path: &str, body: Bytes) -> u16 {
    server
        .client
        .post(format!("{}{path}", server.base))
        .header("content-type", "application/json")
        .body(body)
        .send()
        .await
        .expect("sent")
        .status()
        .as_u16()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn twelve_concurrent_large_bodies_are_not_all_held_in_memory_at_once() {
    let dir = tempfile::tempdir().expect("tmp");
    let server = Process::start(dir.path(), &["--compute-slots", "2"]).await;
    // 40 MB that is read in full before it is refused (a number where an object belongs).
    let size = 40 << 20;
    let mut doc = vec![b' '; size];
    doc[size - 1] = b'1';
    let body = Bytes::from(doc);
    let before = status_bytes(&server.pid().to_string(), "VmHWM");
    let start = Instant::now();
    let statuses = futures_util::future::join_all(
        (0..12).map(|_| post(&server, "/v1/training-sets", body.clone())),
    )
    .await;
    assert!(statuses.iter().all(|&s| s == 400), "{statuses:?}");
    let grown = status_bytes(&server.pid().to_string(), "VmHWM").saturating_sub(before);
    eprintln!(
        "12 x 40 MB bodies: VmHWM grew by {} MB in {:.1} s",
        grown >> 20,
        start.elapsed().as_secs_f64()
    );
    // Two bodies at a time (each buffered once, maybe copied once): well under the 480 MB
    // that twelve held together would take.
    assert!(
        grown < 300 << 20,
        "peak resident memory grew by {} MB for 12 x 40 MB bodies ({:.1} s)",
        grown >> 20,
        start.elapsed().as_secs_f64()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn healthz_stays_fast_while_large_predict_bodies_are_parsed() {
    let dir = tempfile::tempdir().expect("tmp");
    let server = Process::start(dir.path(), &["--compute-slots", "2"]).await;
    let set = serde_json::to_value(small_set(23, 2, 6)).expect("doc");
    let id = server.fitted(&set, crate::support::quick_options()).await;
    // About 30 MB of samples: parsed in full, then refused (more than 20,000 samples).
    let sample = r#"{"t":0.5,"position":[0.1,0.2,0.3],"orientation":[1.0,0.0,0.0,0.0]}"#;
    let count = (30 << 20) / (sample.len() + 1);
    let mut text = String::with_capacity(count * (sample.len() + 1) + 16);
    text.push_str(r#"{"samples":["#);
    for i in 0..count {
        if i > 0 {
            text.push(',');
        }
        text.push_str(sample);
    }
    text.push_str("]}");
    let body = Bytes::from(text);
    let path = format!("/v1/models/{id}/predict");
    let load = futures_util::future::join_all((0..4).map(|_| post(&server, &path, body.clone())));
    let probe = async {
        let mut worst = Duration::ZERO;
        let mut probes = 0;
        let until = Instant::now() + Duration::from_secs(4);
        while Instant::now() < until {
            let start = Instant::now();
            let reply = server
                .client
                .get(format!("{}/healthz", server.base))
                .send()
                .await
                .expect("healthz");
            assert_eq!(reply.status(), 200);
            worst = worst.max(start.elapsed());
            probes += 1;
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        (worst, probes)
    };
    let (statuses, (worst, probes)) = tokio::join!(load, probe);
    assert!(statuses.iter().all(|&s| s == 422), "{statuses:?}");
    eprintln!(
        "4 x 30 MB predict bodies: worst /healthz {} ms over {probes} probes",
        worst.as_millis()
    );
    assert!(
        worst < Duration::from_millis(500),
        "/healthz took up to {} ms over {probes} probes while large bodies were parsed",
        worst.as_millis()
    );
}
