// Drives the /view page in headless Chromium for tests/server/view.rs, and prints what the
// pages drew as one JSON object:
// - `replay`: one page picks a model, a stored training set and a trajectory, replays it,
//   waits for the nomination marker and the end of the replay, and saves screenshots (at the
//   first prediction, `-nomination.png`, and at the end);
// - `watch`: meanwhile a second page finds that session in the list and watches it;
// - `local`: with --local-file, the first page then replays trajectory 0 of that file as fast
//   as the session allows.
//
//   node tests/view/e2e.mjs --url http://127.0.0.1:PORT --model demo --training-set ts-... \
//        --index 2 [--speed 1] [--local-file set.json] [--screenshot out.png] [--chromium PATH]
import { mkdirSync } from "node:fs";
import { dirname } from "node:path";
import { parseArgs } from "node:util";
import { chromium } from "playwright-core";

const { values: opt } = parseArgs({
  options: {
    url: { type: "string" },
    model: { type: "string" },
    "training-set": { type: "string" },
    index: { type: "string" },
    speed: { type: "string", default: "5" },
    screenshot: { type: "string", default: "view-replay.png" },
    "local-file": { type: "string" },
    chromium: { type: "string", default: process.env.CHROMIUM ?? "/usr/bin/chromium" },
    timeout: { type: "string", default: "60000" },
  },
});
for (const required of ["url", "model", "training-set", "index"]) {
  if (!opt[required]) throw new Error(`--${required} is required`);
}
const timeout = Number(opt.timeout);

// Flags for a closed network: no background connections, no first-run work.
const browser = await chromium.launch({
  executablePath: opt.chromium,
  headless: true,
  args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"],
});
// Two animation frames, so that the last answers are drawn.
const settle = (p) => p.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));

// What the page drew.
const drawn = (p) => p.evaluate(() => {
  const q = (s) => document.querySelector(s);
  const points = (path) => (path?.getAttribute("d")?.match(/[ML]/g) ?? []).length;
  return {
    nomination: q("#probabilities g.nomination")?.dataset.condition ?? null,
    highlighted: [...document.querySelectorAll("#probabilities path.series.nominated")].map((x) => x.dataset.condition),
    series: [...document.querySelectorAll("#probabilities path.series")].map((x) => ({ condition: x.dataset.condition, points: points(x) })),
    eliminated: document.querySelectorAll("#probabilities g.elimination").length,
    state: q("#status").dataset.state,
    status: q("#status").textContent,
    final: q("#final").dataset.condition ?? null,
    observed_points: points(q("#top path.observed")),
    predicted: { top: !!q("#top path.predicted"), side: !!q("#side path.predicted") },
    final_pose: { top: !!q("#top g.final-pose"), side: !!q("#side g.final-pose") },
  };
});

const errors = [];
try {
  const page = await browser.newPage({ viewport: { width: 1400, height: 1000 } });

  const watcher = await browser.newPage({ viewport: { width: 1400, height: 1000 } });
  for (const [name, p] of [["replay", page], ["watch", watcher]]) {
    p.on("pageerror", (e) => errors.push(`${name} pageerror: ${e.message}`));
    p.on("console", (m) => { if (m.type() === "error") errors.push(`${name} console: ${m.text()}`); });
    p.setDefaultTimeout(timeout);
  }
  const open = async (p) => {
    await p.goto(`${opt.url}/view?model=${encodeURIComponent(opt.model)}`);
    await p.waitForSelector(`#model option[value="${opt.model}"]`, { state: "attached" });
    await p.selectOption("#model", opt.model);
  };
  await open(page);
  await open(watcher);
  await watcher.selectOption("#mode", "watch");

  await page.waitForSelector(`#training-set option[value="${opt["training-set"]}"]`, { state: "attached" });
  await page.selectOption("#training-set", opt["training-set"]);
  await page.waitForSelector(`#trajectory option[value="${opt.index}"]`, { state: "attached" });
  await page.selectOption("#trajectory", opt.index);
  await page.selectOption("#speed", opt.speed);
  await page.click("#start");

  // The watcher finds the replay's session in the list and joins it.
  const joined = (async () => {
    for (;;) {
      await watcher.click("#refresh");
      const id = await watcher.evaluate(() => document.querySelector("#session option")?.value ?? "");
      if (id) {
        await watcher.selectOption("#session", id);
        await watcher.click("#watch");
        return id;
      }
      await watcher.waitForTimeout(50);
    }
  })();

  await page.waitForSelector("#probabilities g.nomination", { state: "attached" });
  // The first prediction: a picture of the moment the remainder is predicted.
  await page.waitForSelector("#top path.predicted", { state: "attached" });
  mkdirSync(dirname(opt.screenshot), { recursive: true });
  await page.screenshot({ path: opt.screenshot.replace(/\.png$/, "") + "-nomination.png", fullPage: true });
  await page.waitForFunction(() => document.body.dataset.replay === "finished");
  const session = await joined;
  await watcher.waitForSelector("#probabilities g.nomination", { state: "attached" });
  await watcher.waitForFunction(() => /Session over/.test(document.querySelector("#status").textContent));
  await settle(page);
  await settle(watcher);
  const replay = await drawn(page);
  const watch = { session, ...(await drawn(watcher)) };
  await page.screenshot({ path: opt.screenshot, fullPage: true });
  await watcher.screenshot({ path: opt.screenshot.replace(/\.png$/, "") + "-watch.png", fullPage: true });

  let local = null;
  if (opt["local-file"]) {
    await page.setInputFiles("#file", opt["local-file"]);
    await page.waitForSelector('#trajectory option[value="0"]', { state: "attached" });
    await page.selectOption("#training-set", "local-file");
    await page.selectOption("#trajectory", "0");
    await page.selectOption("#speed", "0");
    await page.click("#start");
    await page.waitForFunction(() => document.body.dataset.replay === "finished");
    await settle(page);
    local = await drawn(page);
  }
  console.log(JSON.stringify({ replay, watch, local, errors }));
} finally {
  await browser.close();
}
