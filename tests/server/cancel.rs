//! Work that nobody waits for any more stops: an evaluation or import dropped by its timeout
//! or by its client, and a fit whose model is deleted. Measured on the real `handover serve` process,
//! by the CPU time it spends afterwards (`/proc/<pid>/stat`, utime + stime).

use std::io::Write as _;
use std::net::TcpStream;
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use crate::process::Process;
use crate::support::{quick_options, small_set};

/// A test set whose evaluation with the DTW-1NN baseline takes the server many CPU seconds.
fn slow_test_set() -> Value {
    serde_json::to_value(small_set(21, 2, 40)).expect("doc")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn timed_out_evaluations_and_hung_up_clients_stop_their_work() {
    let dir = tempfile::tempdir().expect("tmp");
    let server = Process::start(
        dir.path(),
        &["--compute-slots", "1", "--request-timeout-s", "2"],
    )
    .await;
    let set = serde_json::to_value(small_set(20, 2, 12)).expect("doc");
    let id = server.fitted(&set, quick_options()).await;
    let test = slow_test_set();
    let path = format!("/v1/models/{id}/evaluate?baselines=true");

    // Six at once, each longer than the timeout: every one gets 408.
    let start = Instant::now();
    let replies = futures_util::future::join_all((0..6).map(|_| server.post_json(&path, &test)));
    for (status, body) in replies.await {
        assert_eq!(status, 408, "{body}");
    }
    assert!(start.elapsed() < Duration::from_secs(10));
    // Within a second of the last 408 the work has stopped: the server is idle.
    tokio::time::sleep(Duration::from_secs(1)).await;
    let spent = server.cpu_over(Duration::from_secs(3)).await;
    eprintln!("after six 408s: {spent:.2} CPU-s in 3 s");
    assert!(
        spent < 0.5,
        "the server spent {spent:.2} CPU-s in the 3 s after every request had timed out"
    );

    // A client that hangs up mid-evaluation stops it too.
    let body = serde_json::to_vec(&test).expect("encode");
    let addr = server.base.trim_start_matches("http://").to_string();
    let mut tcp = TcpStream::connect(&addr).expect("connect");
    write!(
        tcp,
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\n\
         Content-Length: {}\r\n\r\n",
        body.len()
    )
    .expect("head");
    tcp.write_all(&body).expect("body");
    assert!(
        server.computes(0.2, Duration::from_secs(10)).await,
        "the evaluation did not start"
    );
    drop(tcp);
    tokio::time::sleep(Duration::from_secs(1)).await;
    let spent = server.cpu_over(Duration::from_secs(2)).await;
    eprintln!("after the client hung up: {spent:.2} CPU-s in 2 s");
    assert!(
        spent < 0.4,
        "the server spent {spent:.2} CPU-s in the 2 s after its client hung up"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn deleting_a_running_fit_stops_it_within_a_second_and_leaves_nothing() {
    let dir = tempfile::tempdir().expect("tmp");
    let server = Process::start(dir.path(), &[]).await;
    let set = serde_json::to_value(small_set(22, 3, 16)).expect("doc");
    // Long enough to be still running when deleted (tens of seconds here).
    let options =
        json!({ "fit": { "max_points": 1500, "hyper_points": 500, "starts": 4, "max_iter": 300 } });
    let id = server.start_fit(&set, options).await;
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let (_, model) = server.get(&format!("/v1/models/{id}")).await;
        if model["status"] == "fitting" {
            break;
        }
        assert_eq!(model["status"], "queued", "{model}");
        assert!(Instant::now() < deadline, "the fit did not start");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(
        server.computes(0.2, Duration::from_secs(10)).await,
        "the fit is not computing"
    );
    let (_, model) = server.get(&format!("/v1/models/{id}")).await;
    assert_eq!(model["status"], "fitting", "{model}");

    let deleted = server
        .client
        .delete(format!("{}/v1/models/{id}", server.base))
        .send()
        .await
        .expect("sent");
    assert_eq!(deleted.status().as_u16(), 204);
    let at = Instant::now();
    loop {
        let metrics = server
            .client
            .get(format!("{}/metrics", server.base))
            .send()
            .await
            .expect("sent")
            .text()
            .await
            .expect("text");
        if metrics.lines().any(|l| l == "handover_fits_running 0") {
            eprintln!(
                "fit stopped {} ms after the delete",
                at.elapsed().as_millis()
            );
            break;
        }
        assert!(
            at.elapsed() < Duration::from_secs(1),
            "the fit still runs 1 s after its model was deleted"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let spent = server.cpu_over(Duration::from_secs(2)).await;
    assert!(spent < 0.3, "{spent:.2} CPU-s after the fit stopped");
    // Nothing of it is left or comes back.
    let (status, _) = server.get(&format!("/v1/models/{id}")).await;
    assert_eq!(status, 404);
    let (_, list) = server.get("/v1/models").await;
    assert_eq!(list["items"], json!([]), "{list}");
    let left: Vec<String> = std::fs::read_dir(dir.path())
        .expect("dir")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|name| name.contains(&id))
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_timed_out_import_stops_rebuilding_the_model() {
    let dir = tempfile::tempdir().expect("tmp");
    let server = Process::start(
        dir.path(),
        &["--compute-slots", "1", "--request-timeout-s", "2"],
    )
    .await;
    let set = serde_json::to_value(small_set(24, 2, 3)).expect("doc");
    let id = server
        .fitted(
            &set,
            json!({"fit": {"max_points": 60, "hyper_points": 30}, "calibrate": false}),
        )
        .await;
    let (status, model) = server.get(&format!("/v1/models/{id}/export")).await;
    assert_eq!(status, 200);
    // Six conditions of 2,000 GP inputs: six factorisations of 2,000 x 2,000 each, about 4
    // CPU seconds to rebuild on a quiet machine, twice the timeout (with three the rebuild
    // could end with the timeout, and the model be stored as the 408 went out).
    let first = model["conditions"][0].clone();
    let input = first["gp"]["inputs"][0].clone();
    let target = first["gp"]["targets"][0].clone();
    let mut big = model.clone();
    big["conditions"] = json!(
        (0..6)
            .map(|i| {
                let mut c = first.clone();
                c["label"] = json!(format!("c{i}"));
                c["gp"]["inputs"] = json!(vec![input.clone(); 2000]);
                c["gp"]["targets"] = json!(vec![target.clone(); 2000]);
                c["gp"]["points_used"] = json!(2000);
                c
            })
            .collect::<Vec<_>>()
    );
    let (status, body) = server.post_json("/v1/models/import", &big).await;
    assert_eq!(status, 408, "{body}");
    tokio::time::sleep(Duration::from_secs(1)).await;
    let spent = server.cpu_over(Duration::from_secs(2)).await;
    eprintln!("after the import timed out: {spent:.2} CPU-s in 2 s");
    assert!(
        spent < 0.3,
        "the server spent {spent:.2} CPU-s in the 2 s after the import had timed out"
    );
    // Nothing of it was stored.
    let (_, list) = server.get("/v1/models").await;
    assert_eq!(list["items"].as_array().map(Vec::len), Some(1), "{list}");
}
