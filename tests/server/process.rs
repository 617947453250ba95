//! A real `handover serve` child process for the tests that kill it or read its `/proc`
//! figures (CPU time, peak memory).

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

/// A `handover serve` process on a free loopback port.
pub struct Process {
    child: Child,
    pub base: String,
    pub client: reqwest::Client,
}

impl Process {
    pub async fn start(dir: &std::path::Path, args: &[&str]) -> Self {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("free port")
            .port();
        let child = Command::new(env!("CARGO_BIN_EXE_handover"))
            .args([
                "serve",
                "--addr",
                &format!("127.0.0.1:{port}"),
                "--log",
                "warn",
            ])
            .arg("--models-dir")
            .arg(dir)
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("server starts");
        let base = format!("http://127.0.0.1:{port}");
        let client = reqwest::Client::new();
        let deadline = Instant::now() + Duration::from_secs(30);
        while client.get(format!("{base}/healthz")).send().await.is_err() {
            assert!(Instant::now() < deadline, "server did not come up");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        Self {
            child,
            base,
            client,
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// CPU seconds the process has used (user + system).
    pub fn cpu_seconds(&self) -> f64 {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.pid())).expect("stat");
        // Fields after the command name, which is in parentheses and may hold spaces.
        let rest = &stat[stat.rfind(')').expect("comm") + 2..];
        let fields: Vec<&str> = rest.split_whitespace().collect();
        // utime and stime are fields 14 and 15 of the line, 12 and 13 after the name.
        let ticks: u64 =
            fields[11].parse::<u64>().expect("utime") + fields[12].parse::<u64>().expect("stime");
        ticks as f64 / clock_ticks_per_second()
    }

    /// Waits until the process has used `seconds` more CPU time than now; false if that
    /// takes longer than `within` (a busy machine slows it, it does not fail it).
    pub async fn computes(&self, seconds: f64, within: Duration) -> bool {
        let before = self.cpu_seconds();
        let deadline = Instant::now() + within;
        while self.cpu_seconds() - before < seconds {
            if Instant::now() > deadline {
                return false;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        true
    }

    /// CPU seconds used over the next `window`.
    pub async fn cpu_over(&self, window: Duration) -> f64 {
        let before = self.cpu_seconds();
        tokio::time::sleep(window).await;
        self.cpu_seconds() - before
    }

    pub async fn post_json(&self, path: &str, body: &Value) -> (u16, Value) {
        let response = self
            .client
            .post(format!("{}{path}", self.base))
            .json(body)
            .send()
            .await
            .expect("sent");
        let status = response.status().as_u16();
        (status, response.json().await.unwrap_or(Value::Null))
    }

    pub async fn get(&self, path: &str) -> (u16, Value) {
        let response = self
            .client
            .get(format!("{}{path}", self.base))
            .send()
            .await
            .expect("sent");
        let status = response.status().as_u16();
        (status, response.json().await.unwrap_or(Value::Null))
    }

    /// Uploads `set` and starts a fit of it with `options`; returns the model's id.
    pub async fn start_fit(&self, set: &Value, options: Value) -> String {
        let (status, created) = self.post_json("/v1/training-sets", set).await;
        assert_eq!(status, 201, "{created}");
        let (status, model) = self
            .post_json(
                "/v1/models",
                &json!({ "training_set": created["id"], "options": options }),
            )
            .await;
        assert_eq!(status, 202, "{model}");
        model["id"].as_str().expect("id").to_string()
    }

    /// A fitted model of `set` with `options`; returns its id.
    pub async fn fitted(&self, set: &Value, options: Value) -> String {
        let id = self.start_fit(set, options).await;
        let deadline = Instant::now() + Duration::from_secs(120);
        loop {
            let (_, model) = self.get(&format!("/v1/models/{id}")).await;
            match model["status"].as_str() {
                Some("ready") => return id,
                Some("queued" | "fitting") => {}
                other => panic!("fit ended {other:?}: {model}"),
            }
            assert!(Instant::now() < deadline, "fit did not finish");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
}

impl Process {
    /// SIGKILL, then reap.
    pub fn kill(mut self) {
        self.child.kill().expect("SIGKILL");
        self.child.wait().expect("reaped");
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `sysconf(_SC_CLK_TCK)`: 100 on every Linux this runs on (`getconf CLK_TCK` says so).
fn clock_ticks_per_second() -> f64 {
    let out = Command::new("getconf").arg("CLK_TCK").output();
    out.ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(100.0)
}

/// A `kB` field of `/proc/{pid}/status` (`pid` "self": this process), in bytes.
pub fn status_bytes(pid: &str, field: &str) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("status");
    let line = status
        .lines()
        .find(|l| l.starts_with(field) && l[field.len()..].starts_with(':'))
        .unwrap_or_else(|| panic!("{field} in /proc/{pid}/status"));
    let kb: u64 = line
        .split_whitespace()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .expect("kB");
    kb * 1024
}
