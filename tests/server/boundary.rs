//! The network and trust boundary over raw sockets: connection limit and timeouts, `/healthz`
//! under 2,000 hostile connections, `Host` and WebSocket `Origin` checks, CORS preflights, an
//! over-limit `Content-Length`, the token file and the query token.

use std::io::Write as _;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use handover::server::Config;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use crate::support::{TestServer, test_config};

fn addr_of(server: &TestServer) -> SocketAddr {
    server
        .base
        .trim_start_matches("http://")
        .parse()
        .expect("address")
}

/// Sends `request` as is and reads the answer until the server closes (or 5 s pass); returns
/// the status and the raw response.
async fn raw(addr: SocketAddr, request: &str) -> (u16, String) {
    let mut tcp = TcpStream::connect(addr).await.expect("connects");
    tcp.write_all(request.as_bytes()).await.expect("writes");
    let mut buf = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(5), tcp.read_to_end(&mut buf)).await;
    let text = String::from_utf8_lossy(&buf).into_owned();
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    (status, text)
}

/// Whether the server closes `tcp` (EOF or reset) within `limit`.
async fn closed_within(tcp: &mut TcpStream, limit: Duration) -> bool {
    let mut buf = [0u8; 1024];
    let deadline = Instant::now() + limit;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match tokio::time::timeout(left, tcp.read(&mut buf)).await {
            Err(_) => return false,
            Ok(Ok(0) | Err(_)) => return true,
            Ok(Ok(_)) => {}
        }
    }
}

fn upgrade_request(path: &str, host: &str, origin: Option<&str>) -> String {
    let origin = origin.map_or(String::new(), |o| format!("Origin: {o}\r\n"));
    format!(
        "GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: Upgrade\r\nUpgrade: websocket\r\n\
         Sec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n{origin}\
         Connection: close\r\n\r\n"
    )
}

#[tokio::test]
async fn silent_dripping_and_idle_connections_are_cut_off() {
    let dir = tempfile::tempdir().expect("dir");
    let server = TestServer::start_with(Config {
        models_dir: dir.path().to_path_buf(),
        header_read_timeout: Duration::from_secs(1),
        keep_alive_timeout: Duration::from_millis(1500),
        ..test_config()
    })
    .await;
    let addr = addr_of(&server);
    let start = Instant::now();
    let mut silent = TcpStream::connect(addr).await.expect("connects");
    assert!(closed_within(&mut silent, Duration::from_secs(3)).await);
    let waited = start.elapsed();
    assert!(
        waited >= Duration::from_millis(900),
        "closed after {waited:?}"
    );

    // A head dripped one byte every 200 ms never completes.
    let mut drip = TcpStream::connect(addr).await.expect("connects");
    let head = b"GET /healthz HTTP/1.1\r\nHost: localhost\r\nX-Slow: aaaaaaaaaaaaaaaaaaaaaaaaa";
    let start = Instant::now();
    let mut cut = false;
    for byte in head {
        if drip.write_all(&[*byte]).await.is_err() {
            cut = true;
            break;
        }
        let mut buf = [0u8; 256];
        if let Ok(Ok(0) | Err(_)) =
            tokio::time::timeout(Duration::from_millis(200), drip.read(&mut buf)).await
        {
            cut = true;
            break;
        }
    }
    assert!(cut, "a dripped head stayed open {:?}", start.elapsed());
    assert!(
        start.elapsed() < Duration::from_secs(3),
        "{:?}",
        start.elapsed()
    );

    // A kept-alive connection after one answered request.
    let mut idle = TcpStream::connect(addr).await.expect("connects");
    idle.write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n")
        .await
        .expect("writes");
    let mut buf = [0u8; 1024];
    let n = idle.read(&mut buf).await.expect("answer");
    assert!(String::from_utf8_lossy(&buf[..n]).starts_with("HTTP/1.1 200"));
    assert!(closed_within(&mut idle, Duration::from_secs(3)).await);
    server.stop().await;
}

#[tokio::test]
async fn connections_beyond_the_limit_are_closed_and_the_server_recovers() {
    let dir = tempfile::tempdir().expect("dir");
    let server = TestServer::start_with(Config {
        models_dir: dir.path().to_path_buf(),
        max_connections: 8,
        ..test_config()
    })
    .await;
    let addr = addr_of(&server);
    let mut held = Vec::new();
    for _ in 0..8 {
        held.push(TcpStream::connect(addr).await.expect("connects"));
    }
    // Let the server accept them all.
    tokio::time::sleep(Duration::from_millis(200)).await;
    let mut extra = TcpStream::connect(addr).await.expect("connects");
    assert!(closed_within(&mut extra, Duration::from_secs(1)).await);
    drop(held);
    tokio::time::sleep(Duration::from_millis(200)).await;
    let (status, _) = raw(
        addr,
        "GET /healthz HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
    )
    .await;
    assert_eq!(status, 200);
    server.stop().await;
}

#[tokio::test]
async fn healthz_stays_fast_with_2000_hostile_connections_open() {
    let dir = tempfile::tempdir().expect("dir");
    let server = TestServer::start(dir.path()).await;
    let addr = addr_of(&server);
    let mut hostile = Vec::with_capacity(2000);
    for i in 0..2000 {
        let mut tcp = TcpStream::connect(addr).await.expect("connects");
        if i % 2 == 1 {
            tcp.write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\nX-Drip: a")
                .await
                .expect("writes");
        }
        hostile.push(tcp);
    }
    // Keep dripping on half of them while /healthz is measured.
    let mut worst = Duration::ZERO;
    let mut latencies = Vec::new();
    for round in 0..20 {
        for tcp in hostile.iter_mut().skip(1).step_by(2).take(100) {
            let _ = tcp.write_all(b"a").await;
        }
        let start = Instant::now();
        let (status, _) = raw(
            addr,
            "GET /healthz HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
        )
        .await;
        let took = start.elapsed();
        assert_eq!(status, 200, "round {round}");
        latencies.push(took);
        worst = worst.max(took);
    }
    latencies.sort();
    eprintln!(
        "/healthz with 2000 hostile connections: median {:?}, worst {worst:?}",
        latencies[latencies.len() / 2]
    );
    assert!(worst < Duration::from_millis(50), "worst {worst:?}");
    drop(hostile);
    server.stop().await;
}

#[tokio::test]
async fn foreign_hosts_and_cross_site_websocket_origins_get_403() {
    let dir = tempfile::tempdir().expect("dir");
    let server = TestServer::start(dir.path()).await;
    let addr = addr_of(&server);
    let port = addr.port();
    let (status, text) = raw(
        addr,
        "DELETE /v1/models/x HTTP/1.1\r\nHost: attacker.example:8080\r\nConnection: close\r\n\r\n",
    )
    .await;
    assert_eq!(status, 403, "{text}");
    assert!(text.contains("urn:handover:problem:forbidden"), "{text}");
    for host in [
        format!("localhost:{port}"),
        format!("127.0.0.1:{port}"),
        "[::1]".into(),
    ] {
        let (status, text) = raw(
            addr,
            &format!("DELETE /v1/models/x HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"),
        )
        .await;
        assert_eq!(status, 404, "{host}: {text}");
    }
    let host = format!("localhost:{port}");
    let watch = "/v1/sessions/none/watch";
    for origin in ["http://evil.example", "null", "http://localhost:1"] {
        let (status, text) = raw(addr, &upgrade_request(watch, &host, Some(origin))).await;
        assert_eq!(status, 403, "{origin}: {text}");
    }
    // Same origin and no Origin (not a browser) reach the route: 404 for an unknown session.
    for origin in [Some(format!("http://{host}")), None] {
        let (status, text) = raw(addr, &upgrade_request(watch, &host, origin.as_deref())).await;
        assert_eq!(status, 404, "{origin:?}: {text}");
    }
    server.stop().await;

    // A wildcard bind answers any Host unless --allowed-hosts is given.
    let open = TestServer::start_with(Config {
        addr: "0.0.0.0:0".parse().expect("address"),
        models_dir: dir.path().to_path_buf(),
        ..test_config()
    })
    .await;
    let any = SocketAddr::from(([127, 0, 0, 1], addr_of(&open).port()));
    let (status, _) = raw(
        any,
        "GET /healthz HTTP/1.1\r\nHost: lab-gpu.local\r\nConnection: close\r\n\r\n",
    )
    .await;
    assert_eq!(status, 200);
    open.stop().await;
    let listed = TestServer::start_with(Config {
        addr: "0.0.0.0:0".parse().expect("address"),
        allowed_hosts: vec!["lab-gpu.local".into()],
        models_dir: dir.path().to_path_buf(),
        ..test_config()
    })
    .await;
    let any = SocketAddr::from(([127, 0, 0, 1], addr_of(&listed).port()));
    for (host, expected) in [("lab-gpu.local:9", 200), ("other.local", 403)] {
        let (status, _) = raw(
            any,
            &format!("GET /healthz HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"),
        )
        .await;
        assert_eq!(status, expected, "{host}");
    }
    listed.stop().await;
}

#[tokio::test]
async fn listed_cors_origins_may_open_websockets_and_star_allows_all() {
    let dir = tempfile::tempdir().expect("dir");
    let config = Config {
        models_dir: dir.path().to_path_buf(),
        cors_origins: vec!["http://lab.example:3000".into()],
        ..test_config()
    }
    .finish()
    .expect("valid");
    let server = TestServer::start_with(config).await;
    let addr = addr_of(&server);
    let watch = "/v1/sessions/none/watch";
    let (status, _) = raw(
        addr,
        &upgrade_request(watch, "localhost", Some("http://lab.example:3000")),
    )
    .await;
    assert_eq!(status, 404);
    let (status, _) = raw(
        addr,
        &upgrade_request(watch, "localhost", Some("http://lab.example:3001")),
    )
    .await;
    assert_eq!(status, 403);
    server.stop().await;

    let star = Config {
        models_dir: dir.path().to_path_buf(),
        cors_origins: vec!["*".into()],
        ..test_config()
    }
    .finish()
    .expect("`*` alone is valid");
    let server = TestServer::start_with(star).await;
    let addr = addr_of(&server);
    let (status, text) = raw(
        addr,
        "OPTIONS /v1/models HTTP/1.1\r\nHost: localhost\r\nOrigin: http://any.example\r\n\
         Access-Control-Request-Method: POST\r\nConnection: close\r\n\r\n",
    )
    .await;
    assert_eq!(status, 200, "{text}");
    assert!(
        text.to_ascii_lowercase()
            .contains("access-control-allow-origin: *"),
        "{text}"
    );
    let (status, _) = raw(
        addr,
        &upgrade_request(watch, "localhost", Some("http://any.example")),
    )
    .await;
    assert_eq!(status, 404);
    server.stop().await;

    let mixed = Config {
        cors_origins: vec!["*".into(), "http://a.example".into()],
        ..test_config()
    }
    .finish()
    .expect_err("`*` with others");
    assert!(mixed.contains("--cors-origins"), "{mixed}");
}

#[tokio::test]
async fn preflights_need_no_token_even_with_auth_reads() {
    let dir = tempfile::tempdir().expect("dir");
    let config = Config {
        models_dir: dir.path().to_path_buf(),
        cors_origins: vec!["http://lab.example".into()],
        api_tokens: vec!["a-token-of-enough-length".into()],
        auth_reads: true,
        ..test_config()
    }
    .finish()
    .expect("valid");
    let server = TestServer::start_with(config).await;
    let (status, text) = raw(
        addr_of(&server),
        "OPTIONS /v1/models HTTP/1.1\r\nHost: localhost\r\nOrigin: http://lab.example\r\n\
         Access-Control-Request-Method: GET\r\nAccess-Control-Request-Headers: authorization\r\n\
         Connection: close\r\n\r\n",
    )
    .await;
    assert_eq!(status, 200, "{text}");
    assert!(
        text.to_ascii_lowercase()
            .contains("access-control-allow-origin: http://lab.example"),
        "{text}"
    );
    server.stop().await;
}

/// Just over the limit (the body drained after the answer), far over it (never read), and
/// 100 GB: the client sends a few bytes and stalls, and the 413 comes within 1 s all the same.
#[tokio::test]
async fn an_announced_over_limit_body_gets_413_at_once_without_being_sent() {
    let dir = tempfile::tempdir().expect("dir");
    let server = TestServer::start(dir.path()).await;
    let limit = test_config().max_body_bytes as u64;
    for announced in [limit + 1, limit + limit / 2, 3 * limit, 100_000_000_000] {
        let mut tcp = TcpStream::connect(addr_of(&server))
            .await
            .expect("connects");
        let head = format!(
            "POST /v1/training-sets HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\n\
             Content-Length: {announced}\r\n\r\n{{\"name\":"
        );
        tcp.write_all(head.as_bytes()).await.expect("writes");
        let start = Instant::now();
        let mut buf = vec![0u8; 4096];
        let n = tokio::time::timeout(Duration::from_secs(1), tcp.read(&mut buf))
            .await
            .unwrap_or_else(|_| panic!("an answer within 1 s for Content-Length {announced}"))
            .expect("reads");
        let text = String::from_utf8_lossy(&buf[..n]);
        assert!(text.starts_with("HTTP/1.1 413"), "{announced}: {text}");
        assert!(start.elapsed() < Duration::from_secs(1));
    }
    server.stop().await;
}

#[tokio::test]
async fn an_empty_or_comments_only_token_file_is_refused_at_start() {
    let dir = tempfile::tempdir().expect("dir");
    for content in ["", "\n\n", "# tokens for the lab\n   \n# none yet\n"] {
        let path = dir.path().join("tokens");
        std::fs::File::create(&path)
            .and_then(|mut f| f.write_all(content.as_bytes()))
            .expect("writes");
        let e = Config {
            api_token_file: Some(path),
            ..test_config()
        }
        .finish()
        .expect_err("no token");
        assert!(
            e.contains("--api-token-file") && e.contains("no token"),
            "{e}"
        );
    }
}

#[tokio::test]
async fn the_query_token_is_percent_decoded() {
    let dir = tempfile::tempdir().expect("dir");
    let token = "lab+token/with=odd&chars";
    let config = Config {
        models_dir: dir.path().to_path_buf(),
        api_tokens: vec![token.into()],
        auth_reads: true,
        ..test_config()
    }
    .finish()
    .expect("valid");
    let server = TestServer::start_with(config).await;
    let addr = addr_of(&server);
    let encoded = "lab%2Btoken%2Fwith%3Dodd%26chars";
    let (status, text) = raw(
        addr,
        &upgrade_request(
            &format!("/v1/sessions/none/watch?access_token={encoded}"),
            "localhost",
            None,
        ),
    )
    .await;
    assert_eq!(status, 404, "{text}");
    let (status, _) = raw(
        addr,
        &upgrade_request(
            "/v1/sessions/none/watch?access_token=wrong-token-of-length",
            "localhost",
            None,
        ),
    )
    .await;
    assert_eq!(status, 401);
    server.stop().await;
}

#[tokio::test]
async fn model_names_follow_the_rule_of_labels() {
    let dir = tempfile::tempdir().expect("dir");
    let server = TestServer::start(dir.path()).await;
    let set = server.upload(&crate::support::small_set(3, 2, 3)).await;
    for bad in ["   ".to_string(), "\u{7}bell".into(), "é".repeat(101)] {
        let p = server
            .post_json(
                "/v1/models",
                &serde_json::json!({
                    "training_set": set,
                    "name": bad,
                    "options": crate::support::quick_options(),
                }),
            )
            .await
            .problem(422, "validation");
        assert!(p.to_string().contains("/name"), "{bad:?}: {p}");
    }
    // Nothing was queued.
    let models = server.get("/v1/models").await.json();
    assert_eq!(
        models["items"].as_array().map(Vec::len),
        Some(0),
        "{models}"
    );
    server.stop().await;
}
