//! `handover replay`: streams one recorded trajectory to a running server's WebSocket session
//! at its recorded pace (or `--rate`), and prints the events and predictions as they come back,
//! each with its latency from the sample that caused it.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use clap::Parser;
use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use tokio_tungstenite::tungstenite::Message;

use super::CliError;
use crate::dataset::{SampleDoc, load_training_set};

#[derive(Debug, Parser)]
pub struct Args {
    /// Base URL of the server (http://, ws://, or just host:port).
    #[arg(long, default_value = "http://127.0.0.1:8080")]
    pub url: String,
    /// Id of a ready model.
    #[arg(long)]
    pub model: String,
    /// Training-set file (JSON or CSV) holding the trajectory.
    pub file: PathBuf,
    /// Condition label of the trajectory (default: the file's first condition).
    #[arg(long)]
    pub condition: Option<String>,
    /// Trajectory id, or index within the condition (default: the first).
    #[arg(long)]
    pub trajectory: Option<String>,
    /// Send at this rate (Hz) instead of the recorded time stamps' pace; 0 sends at once.
    #[arg(long)]
    pub rate: Option<f64>,
    /// Print every server message as one JSON line with `latency_ms` added.
    #[arg(long)]
    pub json: bool,
}

fn fail(message: impl Into<String>) -> CliError {
    CliError::Usage(message.into())
}

impl Args {
    fn trajectory(&self) -> Result<(String, Vec<SampleDoc>), CliError> {
        let set = load_training_set(&self.file)?;
        let condition = match &self.condition {
            Some(label) => set.condition(label).ok_or_else(|| {
                fail(format!(
                    "no condition {label:?} in {} (it has {:?})",
                    self.file.display(),
                    set.conditions.iter().map(|c| &c.label).collect::<Vec<_>>()
                ))
            })?,
            None => set
                .conditions
                .first()
                .ok_or_else(|| fail("the file has no conditions"))?,
        };
        let trajectory = match &self.trajectory {
            None => condition.trajectories.first(),
            Some(key) => condition
                .trajectories
                .iter()
                .find(|t| t.id == *key)
                .or_else(|| {
                    key.parse::<usize>()
                        .ok()
                        .and_then(|i| condition.trajectories.get(i))
                }),
        }
        .ok_or_else(|| {
            fail(format!(
                "no trajectory {:?} in condition {:?}",
                self.trajectory, condition.label
            ))
        })?;
        let samples = trajectory
            .t
            .iter()
            .zip(&trajectory.poses)
            .map(|(&t, p)| SampleDoc {
                t,
                position: p.position_array(),
                orientation: p.orientation_array(),
            })
            .collect();
        Ok((condition.label.clone(), samples))
    }

    fn stream_url(&self) -> String {
        let base = self.url.trim_end_matches('/');
        let base = base
            .strip_prefix("http://")
            .map(|rest| format!("ws://{rest}"))
            .or_else(|| {
                base.strip_prefix("https://")
                    .map(|rest| format!("wss://{rest}"))
            })
            .unwrap_or_else(|| {
                if base.contains("://") {
                    base.to_string()
                } else {
                    format!("ws://{base}")
                }
            });
        format!("{base}/v1/models/{}/stream", self.model)
    }

    pub fn run(self) -> Result<(), CliError> {
        if let Some(rate) = self.rate
            && !(rate.is_finite() && rate >= 0.0)
        {
            return Err(fail(format!("--rate {rate}: must be >= 0")));
        }
        let (label, samples) = self.trajectory()?;
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(|source| CliError::Server { source })?;
        runtime.block_on(self.stream(label, samples))
    }

    async fn stream(self, label: String, samples: Vec<SampleDoc>) -> Result<(), CliError> {
        let url = self.stream_url();
        let (socket, _) = tokio_tungstenite::connect_async_with_config(&url, None, true)
            .await
            .map_err(|e| fail(format!("cannot open {url}: {e}")))?;
        let (mut sink, mut incoming) = socket.split();
        let n = samples.len();
        let sent: Arc<Mutex<Vec<Option<Instant>>>> = Arc::new(Mutex::new(vec![None; n]));
        let rate = self.rate;
        let sender_sent = sent.clone();
        let sender = tokio::spawn(async move {
            let start = Instant::now();
            let t0 = samples.first().map_or(0.0, |s| s.t);
            for (k, s) in samples.iter().enumerate() {
                let due = match rate {
                    Some(r) if r > 0.0 => Some(k as f64 / r),
                    Some(_) => None,
                    None => Some(s.t - t0),
                };
                if let Some(due) = due {
                    let at = start + Duration::from_secs_f64(due.max(0.0));
                    tokio::time::sleep_until(at.into()).await;
                }
                let text = serde_json::to_string(s).unwrap_or_default();
                if let Ok(mut sent) = sender_sent.lock() {
                    sent[k] = Some(Instant::now());
                }
                if sink.send(Message::Text(text.into())).await.is_err() {
                    break;
                }
            }
            sink
        });

        let latency_ms = |step: usize| -> Option<f64> {
            let sent = sent.lock().ok()?;
            let at = (*sent.get(step.checked_sub(1)?)?)?;
            Some(at.elapsed().as_secs_f64() * 1e3)
        };
        let mut latencies = Vec::with_capacity(n);
        let mut nominated: Option<(String, usize)> = None;
        let mut last_step = 0;
        let mut done_at: Option<Instant> = None;
        loop {
            let wait = match done_at {
                // After the last reply, wait briefly for a prediction still on its way.
                Some(at) => Duration::from_millis(300).saturating_sub(at.elapsed()),
                None => Duration::from_secs(10),
            };
            let message = match tokio::time::timeout(wait, incoming.next()).await {
                Err(_) | Ok(None) => break,
                Ok(Some(Err(e))) => return Err(fail(format!("connection lost: {e}"))),
                Ok(Some(Ok(m))) => m,
            };
            let text = match message {
                Message::Text(t) => t.as_str().to_owned(),
                Message::Close(frame) => {
                    if let Some(f) = frame {
                        eprintln!("server closed the session: {} {}", f.code, f.reason);
                    }
                    break;
                }
                _ => continue,
            };
            let Ok(mut m) = serde_json::from_str::<Value>(&text) else {
                continue;
            };
            let kind = m["type"].as_str().unwrap_or("").to_string();
            let step = m["step"]
                .as_u64()
                .or_else(|| m["from_step"].as_u64())
                .unwrap_or(0) as usize;
            let latency = latency_ms(step);
            if kind == "probabilities" {
                if let Some(l) = latency {
                    latencies.push(l);
                }
                last_step = step;
                if step == n {
                    done_at = Some(Instant::now());
                }
            }
            if self.json {
                if let (Some(l), Some(obj)) = (latency, m.as_object_mut()) {
                    obj.insert("latency_ms".into(), Value::from(l));
                }
                println!("{m}");
                continue;
            }
            let ms = latency.map_or(String::new(), |l| format!(", latency {l:.2} ms"));
            match kind.as_str() {
                "session" => println!(
                    "session on model {} ({} conditions); streaming {n} samples of {label:?}",
                    m["model"].as_str().unwrap_or("?"),
                    m["conditions"].as_array().map_or(0, Vec::len)
                ),
                "eliminated" | "nominated" => {
                    println!(
                        "step {step:>5}  t {:>7.3} s  {kind} {} by {} (phase {:.2}){ms}",
                        m["t"].as_f64().unwrap_or(0.0),
                        m["condition"].as_str().unwrap_or("?"),
                        m["rule"].as_str().unwrap_or("?"),
                        m["phase"].as_f64().unwrap_or(0.0),
                    );
                    if kind == "nominated" {
                        nominated = Some((m["condition"].as_str().unwrap_or("").to_string(), step));
                    }
                }
                "prediction" => println!(
                    "step {step:>5}  prediction for {}: {} steps ({:.2} s) ahead, final position {}{ms}",
                    m["condition"].as_str().unwrap_or("?"),
                    m["horizon_steps"],
                    m["horizon_s"].as_f64().unwrap_or(0.0),
                    m["final_pose"]["position"]
                ),
                "error" => println!(
                    "error {}: {}",
                    m["code"].as_str().unwrap_or("?"),
                    m["message"].as_str().unwrap_or("")
                ),
                _ => {}
            }
        }
        if let Ok(mut sink) = sender.await {
            let _ = sink.close().await;
        }
        if self.json {
            return Ok(());
        }
        latencies.sort_by(f64::total_cmp);
        let pct = |q: f64| {
            latencies
                .get(((latencies.len() as f64 - 1.0) * q).round() as usize)
                .copied()
                .unwrap_or(f64::NAN)
        };
        println!(
            "{last_step} of {n} samples answered; sample-to-reply latency p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
            pct(0.5),
            pct(0.99),
            pct(1.0)
        );
        match nominated {
            Some((c, step)) => println!(
                "nominated {c:?} at {:.0} % of the trajectory ({}; true condition {label:?})",
                100.0 * step as f64 / n as f64,
                if c == label { "correct" } else { "WRONG" }
            ),
            None => println!("no condition nominated (true condition {label:?})"),
        }
        Ok(())
    }
}
