//! A real server on port 0 with a real HTTP client, and every response checked against
//! `openapi.yaml`: its status must be documented for the operation, its media type too, and
//! its body must validate against the documented schema.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use handover::dataset::TrainingSetDoc;
use handover::dataset::synth::{SynthOptions, generate};
use handover::server::{Config, Server};
use reqwest::Method;
use serde_json::{Value, json};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

/// A running server on a models directory.
pub struct TestServer {
    pub base: String,
    /// The models directory.
    #[allow(dead_code)]
    pub dir: PathBuf,
    pub client: reqwest::Client,
    shutdown: Option<oneshot::Sender<()>>,
    handle: Option<Running>,
}

/// Where a test server runs.
enum Running {
    /// A task on the test's runtime.
    Task(JoinHandle<std::io::Result<()>>),
    /// A runtime of its own, dropped as soon as the server returns (as `handover serve`
    /// does), so that whatever the server does not wait for is cut off.
    Thread(std::thread::JoinHandle<std::io::Result<()>>),
}

impl TestServer {
    pub async fn start(dir: &Path) -> Self {
        Self::start_with(Config {
            models_dir: dir.to_path_buf(),
            ..test_config()
        })
        .await
    }

    pub async fn start_with(config: Config) -> Self {
        let dir = config.models_dir.clone();
        let server = Server::bind(config).await.expect("server binds");
        let addr = server.local_addr().expect("bound address");
        let (tx, rx) = oneshot::channel();
        let handle = tokio::spawn(server.run(async {
            let _ = rx.await;
        }));
        Self {
            base: format!("http://{addr}"),
            dir,
            client: reqwest::Client::new(),
            shutdown: Some(tx),
            handle: Some(Running::Task(handle)),
        }
    }

    /// A server on a runtime of its own that is dropped when [`Server::run`] returns.
    #[allow(dead_code)]
    pub async fn start_on_own_runtime(config: Config) -> Self {
        let dir = config.models_dir.clone();
        let (tx, rx) = oneshot::channel::<()>();
        let (bound_tx, bound_rx) = oneshot::channel();
        let thread = std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()?;
            let result = runtime.block_on(async move {
                let server = Server::bind(config).await?;
                let _ = bound_tx.send(server.local_addr()?);
                server
                    .run(async {
                        let _ = rx.await;
                    })
                    .await
            });
            drop(runtime);
            result
        });
        let addr = bound_rx.await.expect("server binds");
        Self {
            base: format!("http://{addr}"),
            dir,
            client: reqwest::Client::new(),
            shutdown: Some(tx),
            handle: Some(Running::Thread(thread)),
        }
    }

    /// Graceful shutdown; returns once the server has stopped.
    pub async fn stop(mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        match self.handle.take() {
            Some(Running::Task(h)) => h.await.expect("server task").expect("server stops cleanly"),
            Some(Running::Thread(h)) => tokio::task::spawn_blocking(move || h.join())
                .await
                .expect("join")
                .expect("server thread")
                .expect("server stops cleanly"),
            None => {}
        }
    }

    /// Sends a request and checks the response against the spec.
    pub async fn call(&self, method: Method, path: &str, body: Option<(&str, Vec<u8>)>) -> Reply {
        let mut request = self
            .client
            .request(method.clone(), format!("{}{path}", self.base));
        if let Some((content_type, bytes)) = body {
            request = request.header("content-type", content_type).body(bytes);
        }
        let response = request.send().await.expect("request sent");
        let status = response.status().as_u16();
        let headers = response.headers().clone();
        let content_type = headers
            .get("content-type")
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
            .to_string();
        let bytes = response.bytes().await.expect("body").to_vec();
        spec().check(method.as_str(), path, status, &content_type, &bytes);
        Reply {
            status,
            headers,
            content_type,
            bytes,
        }
    }

    pub async fn get(&self, path: &str) -> Reply {
        self.call(Method::GET, path, None).await
    }

    pub async fn post_json(&self, path: &str, body: &Value) -> Reply {
        let bytes = serde_json::to_vec(body).expect("encode");
        self.call(Method::POST, path, Some(("application/json", bytes)))
            .await
    }

    pub async fn delete(&self, path: &str) -> Reply {
        self.call(Method::DELETE, path, None).await
    }

    /// Uploads a training set document; returns its id.
    pub async fn upload(&self, doc: &TrainingSetDoc) -> String {
        let reply = self
            .post_json(
                "/v1/training-sets",
                &serde_json::to_value(doc).expect("doc"),
            )
            .await;
        assert_eq!(reply.status, 201, "{}", reply.text());
        reply.json()["id"].as_str().expect("id").to_string()
    }

    /// Starts a fit and waits until it is no longer queued or fitting.
    pub async fn fit(&self, training_set: &str, options: Value) -> Value {
        let reply = self
            .post_json(
                "/v1/models",
                &json!({ "training_set": training_set, "options": options }),
            )
            .await;
        assert_eq!(reply.status, 202, "{}", reply.text());
        let id = reply.json()["id"].as_str().expect("id").to_string();
        self.wait_fitted(&id).await
    }

    pub async fn wait_fitted(&self, id: &str) -> Value {
        let deadline = Instant::now() + Duration::from_secs(300);
        loop {
            let model = self.get(&format!("/v1/models/{id}")).await.json();
            let status = model["status"].as_str().unwrap_or("").to_string();
            if status != "queued" && status != "fitting" {
                return model;
            }
            assert!(Instant::now() < deadline, "fit {id} did not finish");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
}

impl TestServer {
    /// Asserts that a WebSocket upgrade on `path` is refused with `status` before the upgrade.
    pub async fn upgrade_refused(&self, path: &str, status: u16) {
        let url = format!("{}{path}", self.base.replace("http://", "ws://"));
        match tokio_tungstenite::connect_async(url).await {
            Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
                assert_eq!(r.status(), status, "{path}");
            }
            other => panic!("{path}: expected {status}, got {other:?}"),
        }
    }
}

/// Defaults for tests: an unused port, a short fit queue.
pub fn test_config() -> Config {
    Config {
        addr: "127.0.0.1:0".parse().expect("address"),
        ..Config::default()
    }
}

/// A small synthetic training set that fits in a few seconds.
pub fn small_set(seed: u64, conditions: usize, trajectories: usize) -> TrainingSetDoc {
    generate(&SynthOptions {
        seed,
        conditions,
        trajectories,
        rate_hz: 60.0,
    })
}

/// Fit options that keep test fits quick.
pub fn quick_options() -> Value {
    json!({ "fit": { "max_points": 200, "hyper_points": 100, "starts": 1, "max_iter": 30 } })
}

/// A response.
#[derive(Debug)]
pub struct Reply {
    pub status: u16,
    pub headers: reqwest::header::HeaderMap,
    pub content_type: String,
    pub bytes: Vec<u8>,
}

impl Reply {
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.bytes)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.text()))
    }

    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.bytes).into_owned()
    }

    /// Asserts a problem+json body with this status and type kind; returns it.
    pub fn problem(&self, status: u16, kind: &str) -> Value {
        assert_eq!(self.status, status, "{}", self.text());
        assert!(
            self.content_type.starts_with("application/problem+json"),
            "content type {:?}",
            self.content_type
        );
        let p = self.json();
        assert_eq!(p["status"], status);
        assert_eq!(p["type"], format!("urn:handover:problem:{kind}"), "{p}");
        assert!(
            !p["detail"].as_str().unwrap_or("").is_empty(),
            "no detail: {p}"
        );
        p
    }
}

/// `openapi.yaml`, parsed once.
pub fn spec() -> &'static Spec {
    static SPEC: OnceLock<Spec> = OnceLock::new();
    SPEC.get_or_init(Spec::load)
}

pub struct Spec {
    pub doc: Value,
}

impl Spec {
    fn load() -> Self {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/openapi.yaml"))
            .expect("openapi.yaml");
        let doc: Value = serde_yaml_ng::from_str(&text).expect("openapi.yaml parses");
        Self { doc }
    }

    /// The spec's path template matching a concrete path (query removed).
    pub fn template(&self, path: &str) -> Option<String> {
        let path = path.split('?').next().unwrap_or(path);
        let segments: Vec<&str> = path.split('/').collect();
        let paths = self.doc["paths"].as_object()?;
        let mut best: Option<(usize, &String)> = None;
        for template in paths.keys() {
            let t: Vec<&str> = template.split('/').collect();
            if t.len() != segments.len() {
                continue;
            }
            let mut literal = 0;
            let matches = t.iter().zip(&segments).all(|(a, b)| {
                if a.starts_with('{') {
                    !b.is_empty()
                } else {
                    literal += 1;
                    a == b
                }
            });
            // The most literal template wins (`/v1/models/import` over `/v1/models/{id}`).
            if matches && best.is_none_or(|(n, _)| literal > n) {
                best = Some((literal, template));
            }
        }
        best.map(|(_, t)| t.clone())
    }

    fn resolve<'a>(&'a self, value: &'a Value) -> &'a Value {
        match value.get("$ref").and_then(Value::as_str) {
            Some(r) => self
                .doc
                .pointer(r.trim_start_matches('#'))
                .unwrap_or_else(|| panic!("dangling $ref {r}")),
            None => value,
        }
    }

    /// Panics unless the response is what the spec documents for the operation.
    pub fn check(&self, method: &str, path: &str, status: u16, content_type: &str, body: &[u8]) {
        let Some(template) = self.template(path) else {
            // Unknown routes are tested to answer 404 problem+json; nothing to look up.
            assert_eq!(status, 404, "{method} {path}: not in openapi.yaml");
            return;
        };
        let operation = &self.doc["paths"][&template][method.to_ascii_lowercase()];
        if operation.is_null() {
            assert_eq!(status, 405, "{method} {template}: not in openapi.yaml");
            return;
        }
        let responses = &operation["responses"];
        let documented = responses
            .get(status.to_string())
            .or_else(|| responses.get("default"))
            .unwrap_or_else(|| {
                panic!(
                    "{method} {template} answered {status}, not documented: {}",
                    String::from_utf8_lossy(body)
                )
            });
        let documented = self.resolve(documented);
        let Some(content) = documented.get("content").and_then(Value::as_object) else {
            assert!(
                body.is_empty(),
                "{method} {template} {status}: body where none is documented"
            );
            return;
        };
        let media = content_type
            .split(';')
            .next()
            .unwrap_or("")
            .trim()
            .to_string();
        let (key, entry) = content
            .iter()
            .find(|(k, _)| **k == media)
            .unwrap_or_else(|| {
                panic!(
                    "{method} {template} {status}: media type {media:?} not documented (has {:?})",
                    content.keys().collect::<Vec<_>>()
                )
            });
        if !key.contains("json") || entry.get("schema").is_none() {
            return;
        }
        let instance: Value = serde_json::from_slice(body)
            .unwrap_or_else(|e| panic!("{method} {template} {status}: body is not JSON ({e})"));
        let pointer = self.schema_pointer(&template, method, status, key, responses);
        let mut root = self.doc.clone();
        // A URI fragment: braces of path templates are percent-encoded.
        let fragment = pointer.replace('{', "%7B").replace('}', "%7D");
        root["$ref"] = json!(format!("#{fragment}"));
        let validator = jsonschema::options()
            .with_draft(jsonschema::Draft::Draft202012)
            .build(&root)
            .unwrap_or_else(|e| panic!("schema at {pointer} does not compile: {e}"));
        let errors: Vec<String> = validator
            .iter_errors(&instance)
            .map(|e| format!("{} at {}", e, e.instance_path()))
            .collect();
        assert!(
            errors.is_empty(),
            "{method} {template} {status} does not match openapi.yaml:\n{}\nbody: {}",
            errors.join("\n"),
            truncate(&instance.to_string())
        );
    }

    fn schema_pointer(
        &self,
        template: &str,
        method: &str,
        status: u16,
        media: &str,
        responses: &Value,
    ) -> String {
        let escape = |s: &str| s.replace('~', "~0").replace('/', "~1");
        let key = if responses.get(status.to_string()).is_some() {
            status.to_string()
        } else {
            "default".to_string()
        };
        let response = &responses[&key];
        let base = match response.get("$ref").and_then(Value::as_str) {
            Some(r) => r.trim_start_matches('#').to_string(),
            None => format!(
                "/paths/{}/{}/responses/{key}",
                escape(template),
                method.to_ascii_lowercase()
            ),
        };
        format!("{base}/content/{}/schema", escape(media))
    }
}

fn truncate(s: &str) -> String {
    if s.len() > 2000 {
        format!("{}...", &s[..2000])
    } else {
        s.to_string()
    }
}
