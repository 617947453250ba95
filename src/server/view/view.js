// The /view page: replays a stored trajectory through a streaming session, or watches an open
// session, and draws what the session says. Only the public API is used (see /openapi.yaml):
// REST for models, training sets and sessions; the stream and watch WebSockets for the rest.
"use strict";

const $ = (id) => document.getElementById(id);
const SVG_NS = "http://www.w3.org/2000/svg";
const PALETTE = ["#0b6bcb", "#d9480f", "#2b8a3e", "#ae3ec9", "#c92a2a", "#1098ad",
                 "#e67700", "#5c940d", "#862e9c", "#495057"];
// Samples sent but not yet answered, at most: keeps the replay within the session's buffers.
const MAX_IN_FLIGHT = 500;
// Share of the server's per-session sample rate limit a replay may use, and the burst it may
// send at once (a share of one second's worth): together at most 0.99 of the limit in any
// one-second window, even after the tab was throttled.
const RATE_SHARE = 0.9;
const BURST_SHARE = 0.09;
// After the last answer, how long the replay waits for a late prediction before closing.
const LINGER_MS = 1500;

// ------------------------------------------------------------------ API

const api = {
  token() {
    return $("token").value.trim();
  },
  headers() {
    const t = this.token();
    return t ? { authorization: `Bearer ${t}` } : {};
  },
  async get(path) {
    const r = await fetch(path, { headers: this.headers() });
    if (!r.ok) {
      let detail = r.statusText;
      try { detail = (await r.json()).detail ?? detail; } catch (_) { /* not a problem document */ }
      throw new Error(`${path}: ${r.status} ${detail}`);
    }
    return r.json();
  },
  socket(path) {
    const url = new URL(path, location.href);
    url.protocol = url.protocol === "https:" ? "wss:" : "ws:";
    const t = this.token();
    if (t) url.searchParams.set("access_token", t);
    return new WebSocket(url);
  },
};

// ------------------------------------------------------------------ what a session said

let run = null;       // the session being drawn
let replay = null;    // the replay driving it, if any
let socket = null;

function newRun(conditions, mode) {
  return {
    mode,
    labels: conditions,
    color: new Map(conditions.map((l, i) => [l, PALETTE[i % PALETTE.length]])),
    t0: null,
    lastT: null,
    step: 0,
    series: new Map(conditions.map((l) => [l, []])),   // label -> [[t, p], ...]
    eliminated: new Map(),                              // label -> event
    nominated: null,                                    // event
    revoked: [],                                        // revoked nomination events
    observed: [],                                       // [[x, y, z], ...]
    recorded: replay ? replay.samples.map((s) => s.position) : [],
    prediction: null,
    truth: replay ? replay.condition : null,
  };
}

function clearTrajectory() {
  for (const l of run.labels) run.series.set(l, []);
  run.eliminated.clear();
  run.nominated = null;
  run.revoked = [];
  run.observed = [];
  run.prediction = null;
  run.t0 = null;
  run.lastT = null;
  run.step = 0;
}

function onFrame(msg) {
  switch (msg.type) {
    case "session":
      run = newRun(msg.conditions, "replay");
      run.session = msg.session_id;
      if (replay) replay.begin(msg);
      setStatus("streaming", `Session ${msg.session_id ?? ""} on ${msg.model}${replay ? `: replaying ${replay.describe()}` : ""}…`);
      break;
    case "watching":
      run = newRun(msg.conditions, "watch");
      run.session = msg.session;
      setStatus("streaming", `Watching session ${msg.session} on ${msg.model} (joined after ${msg.samples} samples)…`);
      break;
    case "sample":
      run.observed.push(msg.position);
      break;
    case "probabilities": {
      if (run.t0 === null) run.t0 = msg.t;
      run.lastT = msg.t;
      run.step = msg.step;
      for (const [label, p] of Object.entries(msg.probabilities)) run.series.get(label)?.push([msg.t, p]);
      if (replay) {
        // Replies come in the order samples were sent: this one answers the next sample.
        const s = replay.samples[replay.answered++];
        if (s) run.observed.push(s.position);
        replay.maybeFinish();
      }
      break;
    }
    case "eliminated":
      // A watcher that joined late gets earlier events first: the time axis starts at the first.
      if (run.t0 === null || msg.t < run.t0) run.t0 = msg.t;
      run.eliminated.set(msg.condition, msg);
      break;
    case "nominated":
      if (run.t0 === null || msg.t < run.t0) run.t0 = msg.t;
      run.nominated = msg;
      setStatus("nominated", nominationText());
      break;
    case "revoked":
      // The nomination is withdrawn: its prediction goes with it; another may come.
      if (run.t0 === null || msg.t < run.t0) run.t0 = msg.t;
      run.revoked.push(msg);
      run.nominated = null;
      run.prediction = null;
      setStatus("streaming", `${msg.condition} revoked at step ${msg.step} (${msg.rule}).`);
      break;
    case "prediction":
      run.prediction = msg;
      showFinal(msg);
      break;
    case "reset":
      clearTrajectory();
      setStatus("streaming", "The session started a new trajectory.");
      break;
    case "settings":
      break;
    case "error":
      setStatus("error", `Session error ${msg.code}${msg.step ? ` at step ${msg.step}` : ""}: ${msg.message}`);
      // Only a local file can hold a bad sample (stored sets were validated on upload); the
      // replay stops rather than draw a path the server did not see.
      if (replay && msg.code === "invalid-sample") {
        stop();
        setStatus("error", `The server refused sample ${msg.step} (${msg.field}): ${msg.message}. Check the file with \`handover validate\`.`);
      }
      break;
    case "lagged":
      setStatus("streaming", `This page fell behind and skipped ${msg.skipped} frames.`);
      break;
    case "closed":
      setStatus(run?.nominated ? "nominated" : "idle", `The server closed the session (${msg.code}: ${msg.reason}).`);
      break;
    default:
      break;
  }
  scheduleDraw();
}

function nominationText() {
  const n = run.nominated;
  const elapsed = (n.t - run.t0).toFixed(2);
  let text = `Nominated ${n.condition} at step ${n.step} (${elapsed} s in, phase ${n.phase.toFixed(2)}) by ${n.rule}.`;
  if (run.truth) text += run.truth === n.condition ? ` Correct: the recording is ${run.truth}.` : ` Wrong: the recording is ${run.truth}.`;
  return text;
}

function setStatus(state, text) {
  const el = $("status");
  el.dataset.state = state;
  el.textContent = text;
}

// ------------------------------------------------------------------ replay

class Replay {
  constructor(trajectory, speed) {
    this.samples = trajectory.samples;
    this.condition = trajectory.condition;
    this.id = trajectory.id;
    this.speed = speed > 0 ? speed : Infinity;
    this.next = 0;
    this.answered = 0;
    this.timer = null;
    this.rate = Infinity;     // samples per second allowed
    this.tokens = Infinity;   // samples that may be sent now
  }
  describe() {
    return `${this.id} (${this.condition}, ${this.samples.length} samples)`;
  }
  begin(hello) {
    if (hello.max_messages_per_s > 0) {
      this.rate = hello.max_messages_per_s * RATE_SHARE;
      this.burst = Math.max(1, Math.floor(hello.max_messages_per_s * BURST_SHARE));
      this.tokens = this.burst;
    }
    this.wallStart = performance.now();
    this.lastPump = this.wallStart;
    this.pump();
  }
  pump() {
    this.timer = null;
    if (!socket || socket.readyState !== WebSocket.OPEN) return;
    const now = performance.now();
    const elapsed = (now - this.wallStart) / 1000;
    // A token bucket: at most `rate` per second, at most `burst` at once.
    if (Number.isFinite(this.rate)) this.tokens = Math.min(this.burst, this.tokens + ((now - this.lastPump) / 1000) * this.rate);
    this.lastPump = now;
    const tDue = this.samples[0].t + elapsed * this.speed;
    let end = this.next;
    while (end < this.samples.length && this.samples[end].t <= tDue && end - this.next < this.tokens
           && end - this.answered < MAX_IN_FLIGHT && end - this.next < 1000) end++;
    this.tokens -= end - this.next;
    if (end > this.next) {
      const batch = this.samples.slice(this.next, end);
      socket.send(JSON.stringify(batch.length === 1 ? batch[0] : { samples: batch }));
      this.next = end;
    }
    if (this.next < this.samples.length) this.timer = setTimeout(() => this.pump(), 4);
  }
  maybeFinish() {
    if (this.answered < this.samples.length) {
      if (!this.timer && this.next < this.samples.length) this.pump();
      return;
    }
    setTimeout(() => {
      if (replay !== this) return;
      stop();
      const verdict = run.nominated ? nominationText() : "No condition was nominated.";
      setStatus(run.nominated ? "nominated" : "done", `Replay finished (${this.samples.length} samples). ${verdict}`);
      document.body.dataset.replay = "finished";
    }, LINGER_MS);
  }
  cancel() {
    if (this.timer) clearTimeout(this.timer);
    this.timer = null;
  }
}

async function startReplay() {
  const model = $("model").value;
  const set = $("training-set").value;
  const index = $("trajectory").value;
  if (!model || !set || index === "") return;
  stop();
  document.body.dataset.replay = "running";
  try {
    const trajectory = set === LOCAL
      ? localTrajectories[Number(index)]
      : await api.get(`v1/training-sets/${encodeURIComponent(set)}/trajectories/${index}`);
    replay = new Replay(trajectory, Number($("speed").value));
    connect(`v1/models/${encodeURIComponent(model)}/stream`);
  } catch (e) {
    setStatus("error", e.message);
  }
}

function startWatch() {
  const session = $("session").value;
  if (!session) return;
  stop();
  connect(`v1/sessions/${encodeURIComponent(session)}/watch`);
}

function connect(path) {
  const ws = api.socket(path);
  socket = ws;
  let opened = false;
  $("stop").disabled = false;
  ws.onopen = () => { opened = true; };
  ws.onmessage = (e) => {
    if (ws !== socket) return;
    try { onFrame(JSON.parse(e.data)); } catch (err) { setStatus("error", `Bad frame: ${err.message}`); }
  };
  ws.onclose = (e) => {
    if (ws !== socket) return;
    socket = null;
    $("stop").disabled = true;
    if (!opened) {
      // The browser does not say why an upgrade was refused; these are the server's reasons.
      setStatus("error", `Could not open ${path}: unknown id, model not ready, the server at its session limit, or a token needed.`);
      document.body.dataset.replay = "failed";
    } else if (replay && replay.answered < replay.samples.length) {
      setStatus("error", `The session closed before the replay ended (${e.code}${e.reason ? `: ${e.reason}` : ""}).`);
    } else if (!replay) {
      const why = e.reason || (e.code === 1006 ? "connection lost or refused" : `code ${e.code}`);
      setStatus(run?.nominated ? "nominated" : "done", `${run?.nominated ? nominationText() + " " : ""}Session over (${why}).`);
    }
  };
}

function stop() {
  if (replay) replay.cancel();
  replay = null;
  if (socket) {
    const ws = socket;
    socket = null;
    ws.close(1000, "done");
  }
  $("stop").disabled = true;
}

// ------------------------------------------------------------------ drawing

let drawQueued = false;
function scheduleDraw() {
  if (drawQueued) return;
  drawQueued = true;
  requestAnimationFrame(() => {
    drawQueued = false;
    if (run) draw();
  });
}

function el(name, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (parent) parent.appendChild(node);
  return node;
}

function niceStep(span, ticks) {
  const raw = span / Math.max(ticks, 1);
  const mag = 10 ** Math.floor(Math.log10(raw));
  const norm = raw / mag;
  return (norm < 1.5 ? 1 : norm < 3.5 ? 2 : norm < 7.5 ? 5 : 10) * mag;
}

function fmt(v, step) {
  const digits = Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
  const text = v.toFixed(Math.min(digits, 4));
  return Number(text) === 0 ? (0).toFixed(Math.min(digits, 4)) : text;
}

function pathData(points) {
  return points.map(([x, y], i) => `${i ? "L" : "M"}${x.toFixed(1)},${y.toFixed(1)}`).join("");
}

function draw() {
  drawProbabilities();
  drawPath($("top"), 0, 1, "x", "y");
  drawPath($("side"), 0, 2, "x", "z");
  drawLegend();
}

function drawProbabilities() {
  const svg = $("probabilities");
  svg.replaceChildren();
  const W = 720, H = 300, L = 44, R = 14, T = 12, B = 30;
  const recorded = run.recorded.length && replay ? replay.samples[replay.samples.length - 1].t - replay.samples[0].t : 0;
  const span = Math.max(recorded, run.lastT !== null ? run.lastT - run.t0 : 0, 0.5);
  const xs = (t) => L + ((t - (run.t0 ?? 0)) / span) * (W - L - R);
  const ys = (p) => T + (1 - p) * (H - T - B);
  const grid = el("g", { class: "grid" }, svg);
  const ticks = el("g", { class: "tick" }, svg);
  for (const p of [0, 0.25, 0.5, 0.75, 1]) {
    el("line", { x1: L, x2: W - R, y1: ys(p), y2: ys(p) }, grid);
    el("text", { x: L - 6, y: ys(p) + 4, "text-anchor": "end" }, ticks).textContent = p.toFixed(2);
  }
  const step = niceStep(span, 8);
  for (let s = 0; s <= span + 1e-9; s += step) {
    const x = L + (s / span) * (W - L - R);
    el("line", { x1: x, x2: x, y1: T, y2: H - B }, grid);
    el("text", { x, y: H - B + 16, "text-anchor": "middle" }, ticks).textContent = fmt(s, step);
  }
  el("text", { x: W - R, y: H - 2, "text-anchor": "end", class: "axis" }, ticks).textContent = "seconds since the first sample";
  if (run.t0 === null) return;
  const nominated = run.nominated?.condition;
  for (const label of run.labels) {
    const points = run.series.get(label);
    if (!points.length) continue;
    const g = el("g", { class: "condition", "data-condition": label }, svg);
    const isNominated = label === nominated;
    el("path", {
      class: `series${isNominated ? " nominated" : ""}${run.eliminated.has(label) ? " eliminated" : ""}`,
      "data-condition": label,
      d: pathData(points.map(([t, p]) => [xs(t), ys(p)])),
      fill: "none",
      stroke: run.color.get(label),
      "stroke-width": isNominated ? 3 : 1.5,
      "stroke-opacity": run.eliminated.has(label) ? 0.45 : 1,
    }, g);
    const gone = run.eliminated.get(label);
    if (gone) {
      const [, p] = points[points.length - 1];
      const x = xs(gone.t), y = ys(p);
      const mark = el("g", { class: "elimination", "data-condition": label, "data-step": gone.step }, g);
      el("path", { d: `M${x - 4},${y - 4}L${x + 4},${y + 4}M${x - 4},${y + 4}L${x + 4},${y - 4}`, stroke: run.color.get(label), "stroke-width": 2 }, mark);
      el("title", {}, mark).textContent = `${label} eliminated at step ${gone.step} by ${gone.rule}`;
    }
  }
  for (const r of run.revoked) {
    const x = xs(r.t);
    const g = el("g", { class: "revocation", "data-condition": r.condition, "data-step": r.step }, svg);
    el("line", { x1: x, x2: x, y1: T, y2: H - B, stroke: run.color.get(r.condition), "stroke-width": 1, "stroke-dasharray": "1 3" }, g);
    el("title", {}, g).textContent = `${r.condition} revoked at step ${r.step} (${r.rule})`;
  }
  if (run.nominated) {
    const n = run.nominated;
    const x = xs(n.t);
    const g = el("g", { class: "nomination", "data-condition": n.condition, "data-step": n.step }, svg);
    el("line", { x1: x, x2: x, y1: T, y2: H - B, stroke: run.color.get(n.condition), "stroke-width": 2, "stroke-dasharray": "5 3" }, g);
    const right = x > W / 2;
    el("text", { x: right ? x - 6 : x + 6, y: T + 14, "text-anchor": right ? "end" : "start", fill: run.color.get(n.condition), "font-weight": "600" }, g)
      .textContent = `${n.condition} nominated (${n.rule}, phase ${n.phase.toFixed(2)})`;
  }
}

/// Position std per predicted step, accumulated from the per-step translational velocity std
/// (world frame) as if the steps' errors were independent.
function positionStd(prediction) {
  let v = [0, 0, 0];
  return prediction.poses.map((pose) => {
    v = v.map((acc, k) => acc + (pose.velocity_std[3 + k] * prediction.dt) ** 2);
    return v.map(Math.sqrt);
  });
}

function drawPath(svg, a, b, nameA, nameB) {
  svg.replaceChildren();
  const W = 420, H = 340, M = 36;
  const pred = run.prediction;
  const std = pred ? positionStd(pred) : [];
  const pts = [...run.recorded, ...run.observed];
  if (pred) {
    pred.poses.forEach((p, i) => {
      const s = std[i];
      pts.push([p.position[0] - 2 * s[0], p.position[1] - 2 * s[1], p.position[2] - 2 * s[2]]);
      pts.push([p.position[0] + 2 * s[0], p.position[1] + 2 * s[1], p.position[2] + 2 * s[2]]);
    });
    pts.push(pred.final_pose.position);
  }
  if (!pts.length) {
    el("text", { x: W / 2, y: H / 2, "text-anchor": "middle", class: "axis" }, svg).textContent = "no samples yet";
    return;
  }
  let lo = [Infinity, Infinity], hi = [-Infinity, -Infinity];
  for (const p of pts) {
    lo = [Math.min(lo[0], p[a]), Math.min(lo[1], p[b])];
    hi = [Math.max(hi[0], p[a]), Math.max(hi[1], p[b])];
  }
  // One scale for both axes, so that shapes and distances are true.
  const span = Math.max(hi[0] - lo[0], hi[1] - lo[1], 0.05) * 1.1;
  const mid = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2];
  const k = Math.min(W - 2 * M, H - 2 * M) / span;
  const px = (p) => [W / 2 + (p[a] - mid[0]) * k, H / 2 - (p[b] - mid[1]) * k];
  const grid = el("g", { class: "grid" }, svg);
  const ticks = el("g", { class: "tick" }, svg);
  const step = niceStep(span, 5);
  for (let v = Math.ceil((mid[0] - (W / 2) / k) / step) * step; v <= mid[0] + (W / 2) / k; v += step) {
    const x = W / 2 + (v - mid[0]) * k;
    el("line", { x1: x, x2: x, y1: 0, y2: H - 18 }, grid);
    el("text", { x, y: H - 4, "text-anchor": "middle" }, ticks).textContent = fmt(v, step);
  }
  for (let v = Math.ceil((mid[1] - (H / 2) / k) / step) * step; v <= mid[1] + (H / 2) / k; v += step) {
    const y = H / 2 - (v - mid[1]) * k;
    el("line", { x1: 30, x2: W, y1: y, y2: y }, grid);
    el("text", { x: 27, y: y + 4, "text-anchor": "end" }, ticks).textContent = fmt(v, step);
  }
  el("text", { x: W - 4, y: 14, "text-anchor": "end", class: "axis" }, ticks).textContent = `${nameA} →, ${nameB} ↑`;
  if (run.recorded.length) {
    el("path", { class: "recorded", d: pathData(run.recorded.map(px)), fill: "none", stroke: "#adb5bd", "stroke-width": 1, "stroke-dasharray": "2 3" }, svg);
  }
  const colour = run.nominated ? run.color.get(run.nominated.condition) : "#0b6bcb";
  if (pred && pred.poses.length) {
    const upper = pred.poses.map((p, i) => px(p.position.map((v, j) => v + 2 * std[i][j])));
    const lower = pred.poses.map((p, i) => px(p.position.map((v, j) => v - 2 * std[i][j])));
    // The band is drawn per projected axis: a box around each predicted point, joined.
    for (let i = 0; i < pred.poses.length; i += Math.max(1, Math.floor(pred.poses.length / 60))) {
      const [x0, y1] = lower[i], [x1, y0] = upper[i];
      el("rect", { class: "band", x: Math.min(x0, x1), y: Math.min(y0, y1), width: Math.abs(x1 - x0), height: Math.abs(y1 - y0), fill: colour, "fill-opacity": 0.08 }, svg);
    }
    const from = run.observed.length ? [px(run.observed[run.observed.length - 1])] : [];
    el("path", { class: "predicted", d: pathData([...from, ...pred.poses.map((p) => px(p.position))]), fill: "none", stroke: colour, "stroke-width": 2, "stroke-dasharray": "6 4" }, svg);
  }
  if (run.observed.length) {
    el("path", { class: "observed", d: pathData(run.observed.map(px)), fill: "none", stroke: "#1d2228", "stroke-width": 2 }, svg);
    const [x, y] = px(run.observed[run.observed.length - 1]);
    el("circle", { class: "current", cx: x, cy: y, r: 4, fill: "#1d2228" }, svg);
  }
  if (pred) {
    const f = pred.final_pose;
    const [x, y] = px(f.position);
    const g = el("g", { class: "final-pose" }, svg);
    // The hand's axes at the predicted final pose, projected (x red, y green, z blue; 5 cm).
    const R = rotation(f.orientation);
    ["#e03131", "#2f9e44", "#1971c2"].forEach((c, axis) => {
      const tip = px(f.position.map((v, j) => v + 0.05 * R[j][axis]));
      el("line", { x1: x, y1: y, x2: tip[0], y2: tip[1], stroke: c, "stroke-width": 2 }, g);
    });
    el("circle", { cx: x, cy: y, r: 5, fill: "none", stroke: colour, "stroke-width": 2 }, g);
  }
}

/// Rotation matrix of a unit quaternion [w, x, y, z] (body to world).
function rotation([w, x, y, z]) {
  return [
    [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
  ];
}

function drawLegend() {
  const legend = $("legend");
  legend.replaceChildren();
  for (const label of run.labels) {
    const span = document.createElement("span");
    span.dataset.condition = label;
    span.dataset.eliminated = String(run.eliminated.has(label));
    const swatch = document.createElement("i");
    swatch.style.background = run.color.get(label);
    const series = run.series.get(label);
    const p = series.length ? series[series.length - 1][1] : null;
    span.append(swatch, `${label}${p !== null && !run.eliminated.has(label) ? ` ${p.toFixed(2)}` : ""}`);
    legend.append(span);
  }
}

function showFinal(pred) {
  const rows = $("final-rows");
  rows.replaceChildren();
  const f = pred.final_pose;
  const add = (name, value) => {
    const tr = document.createElement("tr");
    const th = document.createElement("th");
    const td = document.createElement("td");
    th.textContent = name;
    td.textContent = value;
    tr.append(th, td);
    rows.append(tr);
  };
  add("condition", pred.condition);
  add("at", `t = ${f.t.toFixed(3)} s (${pred.horizon_s.toFixed(2)} s ahead, phase now ${pred.phase.toFixed(2)})`);
  add("position (m)", f.position.map((v) => v.toFixed(3)).join(", "));
  add("orientation [w, x, y, z]", f.orientation.map((v) => v.toFixed(3)).join(", "));
  add("from", pred.final_pose_source === "regression"
    ? `final-pose regression (LOO RMSE ${pred.final_position_rmse_m?.toFixed(3) ?? "?"} m, ${pred.final_rotation_rmse_deg?.toFixed(1) ?? "?"}°)`
    : "the rollout's last pose");
  add("rollout", `${pred.horizon_steps} steps of ${(pred.dt * 1000).toFixed(1)} ms from step ${pred.from_step}`);
  $("final").dataset.condition = pred.condition;
}

// ------------------------------------------------------------------ pickers

function option(select, value, text) {
  const o = document.createElement("option");
  o.value = value;
  o.textContent = text;
  select.append(o);
}

let trainingSets = [];
// A training-set JSON file (SPEC 4 form) read in the browser: its trajectories, flattened.
const LOCAL = "local-file";
let localTrajectories = [];
let localName = null;

async function readLocalFile(file) {
  const doc = JSON.parse(await file.text());
  if (!Array.isArray(doc?.conditions)) throw new Error(`${file.name}: not a training-set document (no "conditions" list)`);
  localTrajectories = doc.conditions.flatMap((c, ci) => (c.trajectories ?? []).map((tr, k) => {
    if (!Array.isArray(tr.samples) || !tr.samples.length) throw new Error(`${file.name}: /conditions/${ci}/trajectories/${k} has no samples`);
    return { condition: c.label, id: tr.id ?? `${c.label}-${k + 1}`, samples: tr.samples, k };
  }));
  localName = file.name;
  showTrainingSets();
  $("training-set").value = LOCAL;
  listTrajectories();
}

async function loadModels() {
  const models = (await api.get("v1/models")).items.filter((m) => m.status === "ready");
  const select = $("model");
  const keep = select.value || new URLSearchParams(location.search).get("model");
  select.replaceChildren();
  for (const m of models) option(select, m.id, `${m.name} (${m.id}, ${m.conditions.length} conditions)`);
  if (keep && models.some((m) => m.id === keep)) select.value = keep;
  select.models = models;
  setStatus("idle", models.length ? "Pick a trajectory to replay, or an open session to watch." : "No ready model: fit or import one first.");
}

async function loadTrainingSets() {
  trainingSets = (await api.get("v1/training-sets")).items;
  showTrainingSets();
  const select = $("training-set");
  const model = ($("model").models ?? []).find((m) => m.id === $("model").value);
  if (model?.training_set && trainingSets.some((s) => s.id === model.training_set)) select.value = model.training_set;
  listTrajectories();
}

function showTrainingSets() {
  const select = $("training-set");
  const keep = select.value;
  select.replaceChildren();
  for (const s of trainingSets) option(select, s.id, `${s.name} (${s.id}, ${s.trajectories} trajectories)`);
  if (localName) option(select, LOCAL, `file ${localName} (${localTrajectories.length} trajectories)`);
  if ([...select.options].some((o) => o.value === keep)) select.value = keep;
}

function listTrajectories() {
  const select = $("trajectory");
  select.replaceChildren();
  if ($("training-set").value === LOCAL) {
    localTrajectories.forEach((tr, i) => option(select, i, `${tr.condition} #${tr.k + 1}`));
    return;
  }
  const set = trainingSets.find((s) => s.id === $("training-set").value);
  if (!set) return;
  let index = 0;
  for (const c of set.conditions) {
    for (let k = 0; k < c.trajectories; k++) option(select, index++, `${c.label} #${k + 1}`);
  }
}

async function loadSessions() {
  const sessions = (await api.get("v1/sessions")).items;
  const select = $("session");
  select.replaceChildren();
  for (const s of sessions) option(select, s.id, `${s.id} on ${s.model} (${s.samples} samples, since ${s.opened_at})`);
  if (!sessions.length) option(select, "", "no open session");
}

function showMode() {
  const watch = $("mode").value === "watch";
  $("replay-controls").hidden = watch;
  $("watch-controls").hidden = !watch;
  if (watch) loadSessions().catch((e) => setStatus("error", e.message));
}

async function reload() {
  try {
    await loadModels();
    await loadTrainingSets();
    if ($("mode").value === "watch") await loadSessions();
  } catch (e) {
    setStatus("error", e.message);
  }
}

$("token").value = sessionStorage.getItem("handover-token") ?? "";
$("token").addEventListener("change", () => {
  sessionStorage.setItem("handover-token", api.token());
  reload();
});
$("model").addEventListener("change", () => loadTrainingSets().catch((e) => setStatus("error", e.message)));
$("training-set").addEventListener("change", listTrajectories);
$("file").addEventListener("change", (e) => {
  const file = e.target.files?.[0];
  if (file) readLocalFile(file).catch((err) => setStatus("error", err.message));
});
$("mode").addEventListener("change", showMode);
$("start").addEventListener("click", startReplay);
$("watch").addEventListener("click", startWatch);
$("refresh").addEventListener("click", () => loadSessions().catch((e) => setStatus("error", e.message)));
$("stop").addEventListener("click", () => {
  stop();
  setStatus("idle", "Stopped.");
});
reload();
