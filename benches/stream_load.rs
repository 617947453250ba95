//! Load benchmark of the streaming endpoint `GET /v1/models/{id}/stream` (plain `std::time`,
//! no harness):
//!
//! ```text
//! cargo bench --bench stream_load -- [--sessions 10,20,50,100,200,500] [--seconds 10]
//!     [--warmup 2] [--model paper|demo|FILE.model.json] [--query warmup=1000000] [--watchers 0]
//!     [--max-reply-lag-ms 100] [--reply-every 1] [--json]
//! ```
//!
//! `--reply-every k` asks each session (`settings`) for `probabilities` every k samples (and
//! for samples with an event); latency is then measured on the answered samples, a sample
//! answered by a later reply is not missing, and "replies/s" counts the replies sent.
//!
//! `--json` prints one JSON object per session count on stdout (the table and notes go to
//! stderr): `sessions`, `offered_per_s`, `replies_per_s`, `p50_ms`, `p99_ms`, `max_ms`,
//! `missing`, `server_cpu_us_per_reply`, `server_us_p50`, `server_us_p99`, `lagging`,
//! `closed_overloaded` and the other columns of the table.
//!
//! The real server runs as a child process (`handover serve`, the binary Cargo built for this
//! package) on a free loopback port with a temporary models directory holding one model:
//! - `paper` (default): fitted here with the CLI at the paper's scale, `handover synth --seed 0
//!   --conditions 10 --trajectories 15 --rate 240` then `handover fit --max-points 800`
//!   (10 conditions x 15 trajectories x 404-468 poses; the fit takes 10-30 s);
//! - `demo`: the repository's `models/demo.model.json` (10 conditions x 5 trajectories);
//! - a path to a `*.model.json` file, e.g. one kept from an earlier run.
//!
//! For each session count N, N WebSocket clients (tokio-tungstenite, one task each, on a
//! multi-thread runtime in this process) stream held-out synthetic trajectories (seed 1, 10
//! conditions x 2 trajectories, 240 Hz) in real time, one sample per 1/240 s, looping over the
//! trajectories with `{"type": "reset"}` between them. Sessions start at phases spread evenly
//! over one sample period, as independent sensors would. Ticks use
//! `MissedTickBehavior::Burst`: a client that falls behind sends the missed samples at once,
//! so the offered load stays 240 Hz per session on average even when this process is short
//! of CPU (with `Delay` an overloaded generator would silently offer less). How late the
//! generator sent against its schedule is reported ("send lag").
//!
//! Measured, after `--warmup` seconds that are not measured, for `--seconds`:
//! - latency of every sample sent in the window: from just after the sample's frame is written
//!   to the socket until its `probabilities` reply (matched by order and `step`) is read;
//! - replies/s: `probabilities` replies received in the window per second (all sessions);
//! - `>5ms`: replies slower than the product goal (p99 <= 5 ms); `missing`: samples sent in
//!   the window without a reply 2 s after the window closed (or when the session ended);
//! - server and load-generator CPU from `/proc/PID/stat` (utime + stime), in % of one core
//!   (the machine has 2: 200 % is everything), and the server's thread count at the end;
//! - server CPU per reply: the server's CPU time over the window divided by the replies
//!   received in it (everything the server did: parse, classify, encode, framing, rollouts);
//! - the server's own receive-to-send time, `server_us` of the replies in the window (p50,
//!   p99), `lagging` warnings and sessions closed with 1013 (overloaded);
//! - errors (`error` frames), close frames from the server and failed connects.
//!
//! `--watchers W` opens W watchers (`GET /v1/sessions/{id}/watch`) on every session as soon as
//! its `session` message names it; each reads everything it is sent. The sessions' latency is
//! measured as without them; the watchers' received frames and skipped (`lagged`) frames are
//! reported under the row.
//!
//! `--max-reply-lag-ms` is passed to the server (its default 100 ms; 0 turns the bound off,
//! and with it the warnings, the 1013 closes and the 503 refusals).
//!
//! `--query` is appended to the stream URL: `--query warmup=1000000` holds the decision rules
//! off, so nothing is eliminated or nominated and no rollout runs: every sample searches all
//! conditions (the classifier's worst case) and the run measures the per-sample path alone.
//!
//! Both the generator and the server run on the same machine: the generator's CPU is CPU the
//! server does not get. The server's `warn`/`error` log lines are counted and shown.
//!
//! Run without `--bench` (as `cargo test --all-targets` does) it streams two sessions, each
//! with one watcher, on the demo model for one second, as a quick check that the endpoint
//! answers every sample and the watchers get copies.

use std::collections::VecDeque;
use std::io::Write;
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde::Deserialize;
use tokio::time::MissedTickBehavior;
use tokio_tungstenite::tungstenite::{Message, Utf8Bytes};

use handover::dataset::synth::{SynthOptions, generate};

const BIN: &str = env!("CARGO_BIN_EXE_handover");

/// With `--json`, stdout carries only the JSON rows: the human-readable output goes to stderr.
static JSON: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

macro_rules! say {
    ($($arg:tt)*) => {
        if JSON.load(Ordering::Relaxed) {
            eprintln!($($arg)*)
        } else {
            println!($($arg)*)
        }
    };
}
const RATE_HZ: f64 = 240.0;
/// The product goal: p99 sample-to-reply latency, microseconds.
const GOAL_P99_US: u64 = 5_000;
/// Stands in `pending` for a reset sent (no sample has this step).
const RESET_MARK: usize = usize::MAX;
/// How long replies to the window's samples are waited for after it closes.
const DRAIN: Duration = Duration::from_secs(2);

// ---------------------------------------------------------------------------------------------
// Options

#[derive(Debug, Clone)]
struct Options {
    sessions: Vec<usize>,
    seconds: f64,
    warmup: f64,
    model: String,
    /// Query string of the stream URL (decision-parameter overrides), without `?`.
    query: Option<String>,
    /// Watchers per session.
    watchers: usize,
    /// `--max-reply-lag-ms` of the server (its default when `None`).
    max_reply_lag_ms: Option<u64>,
    /// `reply_every` of every session (1: the default, no settings message).
    reply_every: usize,
    json: bool,
    quick: bool,
}

fn usage() -> ! {
    eprintln!(
        "usage: cargo bench --bench stream_load -- [--sessions 10,20,50,100,200,500] [--seconds 10] \
         [--warmup 2] [--model paper|demo|FILE.model.json] [--query warmup=1000000] [--watchers 0] \
         [--max-reply-lag-ms 100] [--reply-every 1] [--json]"
    );
    std::process::exit(2)
}

fn options() -> Options {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let quick = !args.iter().any(|a| a == "--bench");
    let mut o = Options {
        sessions: vec![10, 20, 50, 100, 200, 500],
        seconds: 10.0,
        warmup: 2.0,
        model: "paper".into(),
        query: None,
        watchers: 0,
        max_reply_lag_ms: None,
        reply_every: 1,
        json: false,
        quick,
    };
    if quick {
        o.sessions = vec![2];
        o.watchers = 1;
        o.seconds = 1.0;
        o.warmup = 0.0;
        o.model = "demo".into();
        return o;
    }
    let mut it = args.into_iter();
    while let Some(a) = it.next() {
        let (flag, inline) = match a.split_once('=') {
            Some((f, v)) => (f.to_string(), Some(v.to_string())),
            None => (a.clone(), None),
        };
        let mut value = || {
            inline
                .clone()
                .or_else(|| it.next())
                .unwrap_or_else(|| usage())
        };
        match flag.as_str() {
            "--bench" => {}
            "--sessions" => {
                o.sessions = value()
                    .split(',')
                    .map(|s| s.trim().parse().unwrap_or_else(|_| usage()))
                    .collect();
                if o.sessions.is_empty() || o.sessions.contains(&0) {
                    usage()
                }
            }
            "--seconds" => o.seconds = value().parse().unwrap_or_else(|_| usage()),
            "--warmup" => o.warmup = value().parse().unwrap_or_else(|_| usage()),
            "--model" => o.model = value(),
            "--query" => o.query = Some(value()),
            "--watchers" => o.watchers = value().parse().unwrap_or_else(|_| usage()),
            "--max-reply-lag-ms" => {
                o.max_reply_lag_ms = Some(value().parse().unwrap_or_else(|_| usage()))
            }
            "--json" => o.json = true,
            "--reply-every" => {
                o.reply_every = value().parse().unwrap_or_else(|_| usage());
                if o.reply_every == 0 {
                    usage()
                }
            }
            _ => usage(),
        }
    }
    if !(o.seconds > 0.0 && o.warmup >= 0.0) {
        usage()
    }
    o
}

// ---------------------------------------------------------------------------------------------
// The server process

/// The `handover serve` child; killed when dropped (also on panic).
struct Server {
    child: Child,
    port: u16,
    log: PathBuf,
    _dir: tempfile::TempDir,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Server {
    fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Starts the server on a free port with a models directory holding `model` as
    /// `{id}.model.json`, and waits for `/healthz`.
    fn start(
        model: &Path,
        id: &str,
        max_reply_lag_ms: Option<u64>,
        rt: &tokio::runtime::Runtime,
    ) -> Self {
        let dir = tempfile::tempdir().expect("temporary directory");
        let models = dir.path().join("models");
        std::fs::create_dir_all(&models).expect("create the models directory");
        std::fs::copy(model, models.join(format!("{id}.model.json")))
            .expect("copy the model into the models directory");
        // Port 0 cannot be read back from the child: take a free port and hand it over.
        let port = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .expect("a free port")
            .port();
        let log = dir.path().join("server.log");
        let log_file = std::fs::File::create(&log).expect("create the server log");
        let child = Command::new(BIN)
            .args([
                "serve",
                "--addr",
                &format!("127.0.0.1:{port}"),
                "--models-dir",
            ])
            .arg(&models)
            .args(["--log", "info"])
            .args(
                max_reply_lag_ms
                    .map(|ms| vec!["--max-reply-lag-ms".to_string(), ms.to_string()])
                    .unwrap_or_default(),
            )
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log_file)
            .spawn()
            .expect("start `handover serve`");
        let mut server = Server {
            child,
            port,
            log,
            _dir: dir,
        };
        let url = format!("http://127.0.0.1:{port}/healthz");
        let t0 = Instant::now();
        rt.block_on(async {
            let client = reqwest::Client::new();
            loop {
                if let Ok(r) = client.get(&url).send().await
                    && r.status().is_success()
                {
                    return;
                }
                if let Ok(Some(status)) = server.child.try_wait() {
                    panic!(
                        "the server exited ({status}) before answering /healthz:\n{}",
                        server.log_text()
                    );
                }
                assert!(
                    t0.elapsed() < Duration::from_secs(60),
                    "the server did not answer /healthz within 60 s:\n{}",
                    server.log_text()
                );
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        });
        server
    }

    /// Waits until `/metrics` shows no open session; how long it took, `None` on timeout.
    fn wait_idle(&self, rt: &tokio::runtime::Runtime, limit: Duration) -> Option<Duration> {
        let url = format!("http://127.0.0.1:{}/metrics", self.port);
        let t0 = Instant::now();
        rt.block_on(async {
            let client = reqwest::Client::new();
            while t0.elapsed() < limit {
                if let Ok(r) = client.get(&url).send().await
                    && let Ok(text) = r.text().await
                    && text
                        .lines()
                        .any(|l| l.trim() == "handover_sessions_active 0")
                {
                    return Some(t0.elapsed());
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            None
        })
    }

    fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

/// utime + stime of a process, seconds.
fn cpu_seconds(pid: &str) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // After the command come the fields from 3 (state); utime and stime are 14 and 15.
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / clock_ticks())
}

fn clock_ticks() -> f64 {
    Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(100.0)
}

fn threads(pid: u32) -> Option<usize> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("Threads:"))
        .and_then(|v| v.trim().parse().ok())
}

// ---------------------------------------------------------------------------------------------
// The model and the streamed trajectories

/// The model file to serve and its id.
fn model_file(spec: &str, scratch: &Path) -> (PathBuf, String) {
    match spec {
        "demo" => (
            Path::new(env!("CARGO_MANIFEST_DIR")).join("models/demo.model.json"),
            "demo".into(),
        ),
        "paper" => {
            let train = scratch.join("train.json");
            let out = scratch.join("paper.model.json");
            let run = |args: &[&str]| {
                let t0 = Instant::now();
                let status = Command::new(BIN)
                    .args(args)
                    .stdout(Stdio::null())
                    .status()
                    .expect("run the handover CLI");
                assert!(status.success(), "`handover {}` failed", args.join(" "));
                t0.elapsed()
            };
            let train_s = train.to_str().expect("UTF-8 temporary path");
            let out_s = out.to_str().expect("UTF-8 temporary path");
            run(&[
                "synth",
                "--out",
                train_s,
                "--seed",
                "0",
                "--conditions",
                "10",
                "--trajectories",
                "15",
                "--rate",
                "240",
            ]);
            say!("fitting the paper-scale model (10 conditions x 15 trajectories)...");
            let took = run(&[
                "fit",
                "--train",
                train_s,
                "--out",
                out_s,
                "--max-points",
                "800",
            ]);
            say!("fitted in {:.1} s", took.as_secs_f64());
            (out, "paper".into())
        }
        path => {
            let p = PathBuf::from(path);
            let name = p
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or_else(|| usage());
            let id = name
                .strip_suffix(".model.json")
                .unwrap_or("model")
                .to_string();
            (p, id)
        }
    }
}

/// Held-out trajectories, each sample already a JSON text frame.
fn trajectories() -> Vec<Vec<Utf8Bytes>> {
    let doc = generate(&SynthOptions {
        seed: 1,
        conditions: 10,
        trajectories: 2,
        rate_hz: RATE_HZ,
    });
    doc.conditions
        .iter()
        .flat_map(|c| &c.trajectories)
        .map(|tr| {
            tr.samples
                .iter()
                .map(|s| Utf8Bytes::from(serde_json::to_string(s).expect("a sample serialises")))
                .collect()
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// One session

/// What one client saw.
#[derive(Debug, Default)]
struct SessionStats {
    /// Latencies of the window's samples, microseconds.
    latency_us: Vec<u64>,
    /// How late samples of the window were sent against their schedule, microseconds.
    send_lag_us: Vec<u64>,
    sent_in_window: usize,
    replies_in_window: usize,
    /// `server_us` of the window's replies.
    server_us: Vec<u64>,
    /// `lagging` warnings received.
    lagging: usize,
    missing: usize,
    mismatched: usize,
    errors: usize,
    predictions: usize,
    events: usize,
    /// The server's close frame, or how the connection ended early.
    closed: Option<String>,
    connect_failed: Option<String>,
}

#[derive(Deserialize)]
struct Reply<'a> {
    #[serde(rename = "type", borrow)]
    kind: &'a str,
    step: Option<usize>,
    #[serde(borrow)]
    session_id: Option<&'a str>,
    server_us: Option<u64>,
}

/// What the watchers of one load level saw, over all sessions.
#[derive(Debug, Default)]
struct WatchStats {
    connected: AtomicU64,
    failed: AtomicU64,
    /// Frames received in the measured window.
    frames_in_window: AtomicU64,
    /// Frames the server skipped for lagging watchers (`lagged` messages).
    skipped: AtomicU64,
    /// Watchers closed by the server with 1000 when their session ended.
    closed_normally: AtomicU64,
}

#[derive(Deserialize)]
struct Lagged {
    skipped: Option<u64>,
}

/// One watcher: reads everything until the server closes it.
async fn watcher(url: String, window: (Instant, Instant), stats: Arc<WatchStats>) {
    let Ok((mut ws, _)) = tokio_tungstenite::connect_async_with_config(url, None, true).await
    else {
        stats.failed.fetch_add(1, Ordering::Relaxed);
        return;
    };
    stats.connected.fetch_add(1, Ordering::Relaxed);
    while let Some(Ok(message)) = ws.next().await {
        match message {
            Message::Text(t) => {
                let now = Instant::now();
                if now >= window.0 && now < window.1 {
                    stats.frames_in_window.fetch_add(1, Ordering::Relaxed);
                }
                if t.as_str().starts_with(r#"{"type":"lagged""#)
                    && let Ok(l) = serde_json::from_str::<Lagged>(t.as_str())
                {
                    stats
                        .skipped
                        .fetch_add(l.skipped.unwrap_or(0), Ordering::Relaxed);
                }
            }
            Message::Close(frame) => {
                if frame.is_some_and(|f| u16::from(f.code) == 1000) {
                    stats.closed_normally.fetch_add(1, Ordering::Relaxed);
                }
                break;
            }
            _ => {}
        }
    }
}

struct Plan {
    url: String,
    trajectories: Arc<Vec<Vec<Utf8Bytes>>>,
    /// First tick of every session; each adds its phase.
    start: Instant,
    window: (Instant, Instant),
    /// `ws://host:port`, for the watch URLs.
    base: String,
    reply_every: usize,
    watchers: usize,
    watch_stats: Arc<WatchStats>,
    watch_tasks: Mutex<Vec<tokio::task::JoinHandle<()>>>,
}

/// With `reply_every` k, the samples after the last multiple of k get no reply of their own
/// (unless they cause an event): they are not waited for once sending stops.
fn trim_unanswered(pending: &mut VecDeque<(usize, Instant, bool)>, reply_every: usize) {
    while let Some(&(step, _, _)) = pending.back()
        && step != RESET_MARK
        && step % reply_every != 0
    {
        pending.pop_back();
    }
}

async fn session(plan: Arc<Plan>, index: usize, n: usize) -> SessionStats {
    let mut stats = SessionStats::default();
    let connected =
        tokio_tungstenite::connect_async_with_config(plan.url.as_str(), None, true).await;
    let mut ws = match connected {
        Ok((ws, _)) => ws,
        Err(e) => {
            stats.connect_failed = Some(e.to_string());
            return stats;
        }
    };
    if plan.reply_every > 1 {
        let settings = format!(
            r#"{{"type":"settings","reply_every":{}}}"#,
            plan.reply_every
        );
        if ws.send(Message::text(settings)).await.is_err() {
            stats.closed = Some("send failed".into());
            return stats;
        }
    }
    let period = Duration::from_secs_f64(1.0 / RATE_HZ);
    let phase = period.mul_f64(index as f64 / n as f64);
    let (window_start, window_end) = plan.window;
    let mut ticker = tokio::time::interval_at((plan.start + phase).into(), period);
    ticker.set_missed_tick_behavior(MissedTickBehavior::Burst);
    let trajectories = &plan.trajectories;
    let mut traj = index % trajectories.len();
    let mut next = 0usize;
    let mut step = 0usize;
    // Samples awaiting their reply: step, when sent, whether in the window.
    let mut pending: VecDeque<(usize, Instant, bool)> = VecDeque::new();
    let mut sending = true;
    let drain_end = tokio::time::Instant::from(window_end + DRAIN);
    loop {
        tokio::select! {
            scheduled = ticker.tick(), if sending => {
                let scheduled: Instant = scheduled.into();
                if scheduled >= window_end {
                    sending = false;
                    trim_unanswered(&mut pending, plan.reply_every);
                    if pending.is_empty() {
                        break;
                    }
                    continue;
                }
                if next == trajectories[traj].len() {
                    traj = (traj + 1) % trajectories.len();
                    next = 0;
                    step = 0;
                    if ws.send(Message::text(r#"{"type":"reset"}"#)).await.is_err() {
                        stats.closed.get_or_insert_with(|| "send failed".into());
                        break;
                    }
                    // The reset's acknowledgement covers the old trajectory's unanswered
                    // samples (with --reply-every).
                    pending.push_back((RESET_MARK, Instant::now(), false));
                }
                let frame = trajectories[traj][next].clone();
                next += 1;
                if ws.send(Message::Text(frame)).await.is_err() {
                    stats.closed.get_or_insert_with(|| "send failed".into());
                    break;
                }
                let sent = Instant::now();
                step += 1;
                let measured = scheduled >= window_start;
                if measured {
                    stats.sent_in_window += 1;
                    stats.send_lag_us.push(sent.saturating_duration_since(scheduled).as_micros() as u64);
                }
                pending.push_back((step, sent, measured));
            }
            message = ws.next() => {
                let now = Instant::now();
                let text = match message {
                    Some(Ok(Message::Text(t))) => t,
                    Some(Ok(Message::Close(frame))) => {
                        stats.closed = Some(match frame {
                            Some(f) => format!("close {} {}", u16::from(f.code), f.reason),
                            None => "close without a frame".into(),
                        });
                        break;
                    }
                    Some(Ok(_)) => continue,
                    Some(Err(e)) => {
                        stats.closed = Some(format!("error: {e}"));
                        break;
                    }
                    None => {
                        stats.closed = Some("connection ended".into());
                        break;
                    }
                };
                let Ok(reply) = serde_json::from_str::<Reply>(text.as_str()) else {
                    stats.errors += 1;
                    continue;
                };
                match reply.kind {
                    "probabilities" => {
                        // Samples before this step were answered by it (--reply-every).
                        while let (Some(&(s, _, _)), Some(step)) = (pending.front(), reply.step)
                            && s < step
                        {
                            pending.pop_front();
                        }
                        let Some((expected, sent, measured)) = pending.pop_front() else {
                            stats.mismatched += 1;
                            continue;
                        };
                        if reply.step != Some(expected) {
                            stats.mismatched += 1;
                        }
                        if measured {
                            stats.latency_us.push(now.duration_since(sent).as_micros() as u64);
                            stats.server_us.extend(reply.server_us);
                        }
                        if now >= window_start && now < window_end {
                            stats.replies_in_window += 1;
                        }
                    }
                    "error" => {
                        stats.errors += 1;
                        // A refused sample gets an error with its step instead of a reply.
                        if reply.step.is_some() {
                            pending.pop_front();
                        }
                    }
                    "prediction" => stats.predictions += 1,
                    "reset" => {
                        while let Some((s, _, _)) = pending.pop_front() {
                            if s == RESET_MARK {
                                break;
                            }
                        }
                    }
                    "session" => {
                        if let Some(id) = reply.session_id {
                            let url = format!("{}/v1/sessions/{id}/watch", plan.base);
                            let mut tasks = plan.watch_tasks.lock().unwrap_or_else(|e| e.into_inner());
                            for _ in 0..plan.watchers {
                                tasks.push(tokio::spawn(watcher(url.clone(), plan.window, plan.watch_stats.clone())));
                            }
                        }
                    }
                    "nominated" | "eliminated" => stats.events += 1,
                    "lagging" => stats.lagging += 1,
                    _ => {}
                }
                if !sending && pending.is_empty() {
                    break;
                }
            }
            _ = tokio::time::sleep_until(drain_end), if !sending => break,
        }
    }
    stats.missing = pending.iter().filter(|p| p.2).count();
    if stats.closed.is_none() {
        let _ = ws.close(None).await;
    }
    stats
}

// ---------------------------------------------------------------------------------------------
// One load level

#[derive(Debug)]
struct Level {
    sessions: usize,
    connected: usize,
    offered_per_s: f64,
    replies_per_s: f64,
    p50_us: u64,
    p99_us: u64,
    max_us: u64,
    over_goal: usize,
    measured: usize,
    missing: usize,
    mismatched: usize,
    errors: usize,
    predictions_per_s: f64,
    closes: Vec<String>,
    connect_failures: Vec<String>,
    send_lag_p99_us: u64,
    server_us_p50: u64,
    server_us_p99: u64,
    lagging: usize,
    closed_overloaded: usize,
    /// Server CPU time over the window per reply received in it, microseconds.
    server_cpu_us_per_reply: Option<f64>,
    server_cpu: Option<f64>,
    client_cpu: Option<f64>,
    server_threads: Option<usize>,
    watchers: usize,
    watchers_connected: u64,
    watchers_failed: u64,
    watcher_frames_per_s: f64,
    watcher_skipped: u64,
    watchers_closed_normally: u64,
}

fn quantile(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn run_level(
    rt: &tokio::runtime::Runtime,
    server: &Server,
    id: &str,
    trajectories: &Arc<Vec<Vec<Utf8Bytes>>>,
    n: usize,
    o: &Options,
) -> Level {
    // Connecting 500 clients takes a moment: leave time for it before the first tick.
    let setup = Duration::from_millis(500 + 4 * n as u64);
    let start = Instant::now() + setup;
    let window_start = start + Duration::from_secs_f64(o.warmup);
    let window_end = window_start + Duration::from_secs_f64(o.seconds);
    let plan = Arc::new(Plan {
        url: format!(
            "ws://127.0.0.1:{}/v1/models/{id}/stream{}",
            server.port,
            o.query.as_ref().map_or(String::new(), |q| format!("?{q}"))
        ),
        trajectories: trajectories.clone(),
        start,
        window: (window_start, window_end),
        base: format!("ws://127.0.0.1:{}", server.port),
        reply_every: o.reply_every,
        watchers: o.watchers,
        watch_stats: Arc::default(),
        watch_tasks: Mutex::default(),
    });
    let server_pid = server.pid().to_string();
    let results = rt.block_on(async {
        let tasks: Vec<_> = (0..n)
            .map(|i| tokio::spawn(session(plan.clone(), i, n)))
            .collect();
        // CPU over the measured window only.
        tokio::time::sleep_until(window_start.into()).await;
        let before = (cpu_seconds(&server_pid), cpu_seconds("self"));
        tokio::time::sleep_until(window_end.into()).await;
        let after = (cpu_seconds(&server_pid), cpu_seconds("self"));
        let threads = threads(server.pid());
        let mut all = Vec::with_capacity(n);
        for t in tasks {
            all.push(t.await.expect("session task"));
        }
        // Watchers end when their sessions do.
        let watch_tasks =
            std::mem::take(&mut *plan.watch_tasks.lock().unwrap_or_else(|e| e.into_inner()));
        for t in watch_tasks {
            let _ = tokio::time::timeout(Duration::from_secs(10), t).await;
        }
        (all, before, after, threads)
    });
    let (stats, before, after, server_threads) = results;
    let pct = |b: Option<f64>, a: Option<f64>| Some(100.0 * (a? - b?) / o.seconds);
    let mut latency: Vec<u64> = stats
        .iter()
        .flat_map(|s| s.latency_us.iter().copied())
        .collect();
    latency.sort_unstable();
    let mut lag: Vec<u64> = stats
        .iter()
        .flat_map(|s| s.send_lag_us.iter().copied())
        .collect();
    lag.sort_unstable();
    let sum = |f: fn(&SessionStats) -> usize| stats.iter().map(f).sum::<usize>();
    let mut server_us: Vec<u64> = stats
        .iter()
        .flat_map(|s| s.server_us.iter().copied())
        .collect();
    server_us.sort_unstable();
    let replies = sum(|s| s.replies_in_window);
    let server_cpu_us_per_reply = match (before.0, after.0) {
        (Some(b), Some(a)) if replies > 0 => Some((a - b) * 1e6 / replies as f64),
        _ => None,
    };
    Level {
        sessions: n,
        connected: stats.iter().filter(|s| s.connect_failed.is_none()).count(),
        offered_per_s: sum(|s| s.sent_in_window) as f64 / o.seconds,
        replies_per_s: sum(|s| s.replies_in_window) as f64 / o.seconds,
        p50_us: quantile(&latency, 0.5),
        p99_us: quantile(&latency, 0.99),
        max_us: latency.last().copied().unwrap_or(0),
        over_goal: latency.iter().filter(|&&l| l > GOAL_P99_US).count(),
        measured: latency.len(),
        missing: sum(|s| s.missing),
        mismatched: sum(|s| s.mismatched),
        errors: sum(|s| s.errors),
        predictions_per_s: sum(|s| s.predictions) as f64 / (o.seconds + o.warmup),
        closes: stats.iter().filter_map(|s| s.closed.clone()).collect(),
        connect_failures: stats
            .iter()
            .filter_map(|s| s.connect_failed.clone())
            .collect(),
        send_lag_p99_us: quantile(&lag, 0.99),
        server_us_p50: quantile(&server_us, 0.5),
        server_us_p99: quantile(&server_us, 0.99),
        lagging: sum(|s| s.lagging),
        closed_overloaded: stats
            .iter()
            .filter(|s| {
                s.closed
                    .as_deref()
                    .is_some_and(|c| c.starts_with("close 1013"))
            })
            .count(),
        server_cpu_us_per_reply,
        server_cpu: pct(before.0, after.0),
        client_cpu: pct(before.1, after.1),
        server_threads,
        watchers: o.watchers,
        watchers_connected: plan.watch_stats.connected.load(Ordering::Relaxed),
        watchers_failed: plan.watch_stats.failed.load(Ordering::Relaxed),
        watcher_frames_per_s: plan.watch_stats.frames_in_window.load(Ordering::Relaxed) as f64
            / o.seconds,
        watcher_skipped: plan.watch_stats.skipped.load(Ordering::Relaxed),
        watchers_closed_normally: plan.watch_stats.closed_normally.load(Ordering::Relaxed),
    }
}

fn ms(us: u64) -> f64 {
    us as f64 / 1000.0
}

/// One `--json` row.
fn json_row(l: &Level, o: &Options) -> serde_json::Value {
    serde_json::json!({
        "sessions": l.sessions,
        "connected": l.connected,
        "offered_per_s": l.offered_per_s,
        "replies_per_s": l.replies_per_s,
        "p50_ms": ms(l.p50_us),
        "p99_ms": ms(l.p99_us),
        "max_ms": ms(l.max_us),
        "over_5ms": l.over_goal,
        "measured": l.measured,
        "missing": l.missing,
        "errors": l.errors + l.mismatched,
        "server_cpu_us_per_reply": l.server_cpu_us_per_reply,
        "server_us_p50": l.server_us_p50,
        "server_us_p99": l.server_us_p99,
        "lagging": l.lagging,
        "closed_overloaded": l.closed_overloaded,
        "closed": l.closes.len(),
        "send_lag_p99_ms": ms(l.send_lag_p99_us),
        "predictions_per_s": l.predictions_per_s,
        "server_cpu_pct": l.server_cpu,
        "generator_cpu_pct": l.client_cpu,
        "server_threads": l.server_threads,
        "watchers": l.watchers,
        "model": o.model,
        "query": o.query,
    })
}

fn print_level(l: &Level) {
    let cpu = |c: Option<f64>| c.map_or("-".to_string(), |c| format!("{c:.0}%"));
    say!(
        "| {:>5} | {:>8.0} | {:>8.0} | {:>6.2} | {:>6.2} | {:>7.1} | {:>7} ({:.2}%) | {:>7} | {:>6} | {:>6.2} | {:>6.0} | {:>5} | {:>5} | {:>4} | {:>6} | {:>6} | {} / {} |",
        l.sessions,
        l.offered_per_s,
        l.replies_per_s,
        ms(l.p50_us),
        ms(l.p99_us),
        ms(l.max_us),
        l.over_goal,
        100.0 * l.over_goal as f64 / l.measured.max(1) as f64,
        l.missing,
        l.errors + l.mismatched,
        ms(l.send_lag_p99_us),
        l.predictions_per_s,
        cpu(l.server_cpu),
        cpu(l.client_cpu),
        l.server_threads.map_or("-".into(), |t| t.to_string()),
        l.server_cpu_us_per_reply
            .map_or("-".into(), |c| format!("{c:.1}")),
        l.server_us_p99,
        l.lagging,
        l.closed_overloaded,
    );
    if l.watchers > 0 {
        say!(
            "  watchers: {} per session, {} connected, {} failed; {:.0} frames/s received, {} skipped (lagged); {} closed with 1000 when their session ended",
            l.watchers,
            l.watchers_connected,
            l.watchers_failed,
            l.watcher_frames_per_s,
            l.watcher_skipped,
            l.watchers_closed_normally
        );
    }
    if l.connected < l.sessions {
        let first = l.connect_failures.first().cloned().unwrap_or_default();
        say!(
            "  {} of {} sessions failed to connect (first: {first})",
            l.sessions - l.connected,
            l.sessions
        );
    }
    if !l.closes.is_empty() {
        let mut kinds: Vec<(String, usize)> = Vec::new();
        for c in &l.closes {
            match kinds.iter_mut().find(|(k, _)| k == c) {
                Some((_, n)) => *n += 1,
                None => kinds.push((c.clone(), 1)),
            }
        }
        say!("  sessions ended by the server or the transport: {kinds:?}");
    }
    let _ = std::io::stdout().flush();
}

/// The server's log lines at `WARN` or `ERROR`.
fn log_problems(server: &Server) -> Vec<String> {
    server
        .log_text()
        .lines()
        .filter(|l| l.contains("WARN") || l.contains("ERROR"))
        .map(str::to_owned)
        .collect()
}

fn main() {
    let o = options();
    JSON.store(o.json, Ordering::Relaxed);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("tokio runtime");
    let scratch = tempfile::tempdir().expect("temporary directory");
    let (model, id) = model_file(&o.model, scratch.path());
    let server = Server::start(&model, &id, o.max_reply_lag_ms, &rt);
    let trajectories = Arc::new(trajectories());

    if o.quick {
        let l = run_level(&rt, &server, &id, &trajectories, o.sessions[0], &o);
        assert_eq!(l.connected, l.sessions, "sessions connect: {l:?}");
        assert!(l.measured > 100, "replies arrive: {l:?}");
        assert_eq!(
            l.missing + l.errors + l.mismatched,
            0,
            "every sample answered: {l:?}"
        );
        assert!(
            l.closes.is_empty(),
            "no session closed by the server: {l:?}"
        );
        // Each watcher gets at least a sample and a probabilities frame per reply.
        assert_eq!(l.watchers_connected, 2, "watchers connect: {l:?}");
        assert!(
            l.watcher_frames_per_s * o.seconds >= 2.0 * l.measured as f64,
            "watchers get copies: {l:?}"
        );
        assert_eq!(
            l.watchers_closed_normally, 2,
            "watchers are closed with 1000: {l:?}"
        );
        say!(
            "stream_load quick check: {} sessions, {} replies, p99 {:.2} ms (run with --bench to measure)",
            l.sessions,
            l.measured,
            ms(l.p99_us)
        );
        return;
    }

    let samples: usize = trajectories.iter().map(Vec::len).sum();
    say!(
        "model {id} ({}); {} held-out trajectories ({samples} samples) looped at {RATE_HZ} Hz per session; \
         warm-up {} s, window {} s; server pid {}",
        model.display(),
        trajectories.len(),
        o.warmup,
        o.seconds,
        server.pid()
    );
    say!(
        "| sessions | offered/s | replies/s | p50 ms | p99 ms | max ms | >5ms | missing | errors | send lag p99 ms | predictions/s | server CPU | generator CPU | server threads | server CPU us/reply | server_us p99 | lagging / 1013 |"
    );
    say!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut levels = Vec::new();
    for &n in &o.sessions {
        let l = run_level(&rt, &server, &id, &trajectories, n, &o);
        print_level(&l);
        if o.json {
            println!("{}", json_row(&l, &o));
            let _ = std::io::stdout().flush();
        }
        levels.push(l);
        // The server works through what it had read before it sees a session close: wait for
        // every session of this level to end before the next one starts.
        match server.wait_idle(&rt, Duration::from_secs(120)) {
            Some(t) if t > Duration::from_secs(2) => say!(
                "  the server took {:.1} s after the window to end this level's sessions",
                t.as_secs_f64()
            ),
            Some(_) => {}
            None => say!("  sessions still open on the server 120 s after the window"),
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    let best = levels
        .iter()
        .filter(|l| {
            l.connected == l.sessions
                && l.p99_us <= GOAL_P99_US
                && l.missing == 0
                && l.closes.is_empty()
        })
        .map(|l| l.sessions)
        .max();
    match best {
        Some(n) => say!(
            "largest session count meeting p99 <= {} ms with every sample answered: {n}",
            ms(GOAL_P99_US)
        ),
        None => say!(
            "no session count met p99 <= {} ms with every sample answered",
            ms(GOAL_P99_US)
        ),
    }
    let problems = log_problems(&server);
    say!("server log: {} WARN/ERROR lines", problems.len());
    for line in problems.iter().take(10) {
        say!("  {line}");
    }
}
