// Drives the /view page in headless Chromium for tests/server/view.rs: picks a model, a stored
// training set and a trajectory, replays it, waits for the nomination marker and the end of
// the replay, saves screenshots (at the first prediction, `-nomination.png`, and at the end),
// and prints what the page drew as one JSON object.
//
//   node tests/view/e2e.mjs --url http://127.0.0.1:PORT --model demo --training-set ts-... \
//        --index 2 [--speed 5] [--screenshot out.png] [--chromium /usr/bin/chromium]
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
const errors = [];
try {
  const page = await browser.newPage({ viewport: { width: 1400, height: 1000 } });
  page.on("pageerror", (e) => errors.push(`pageerror: ${e.message}`));
  page.on("console", (m) => { if (m.type() === "error") errors.push(`console: ${m.text()}`); });
  page.setDefaultTimeout(timeout);

  await page.goto(`${opt.url}/view?model=${encodeURIComponent(opt.model)}`);
  await page.waitForSelector(`#model option[value="${opt.model}"]`, { state: "attached" });
  await page.selectOption("#model", opt.model);
  await page.waitForSelector(`#training-set option[value="${opt["training-set"]}"]`, { state: "attached" });
  await page.selectOption("#training-set", opt["training-set"]);
  await page.waitForSelector(`#trajectory option[value="${opt.index}"]`, { state: "attached" });
  await page.selectOption("#trajectory", opt.index);
  await page.selectOption("#speed", opt.speed);
  await page.click("#start");

  await page.waitForSelector("#probabilities g.nomination", { state: "attached" });
  // The first prediction: a picture of the moment the remainder is predicted.
  await page.waitForSelector("#top path.predicted", { state: "attached" });
  mkdirSync(dirname(opt.screenshot), { recursive: true });
  await page.screenshot({ path: opt.screenshot.replace(/\.png$/, "") + "-nomination.png", fullPage: true });
  await page.waitForFunction(() => document.body.dataset.replay === "finished");
  // One more frame so that the last answers are drawn.
  await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));

  const drawn = await page.evaluate(() => {
    const q = (s) => document.querySelector(s);
    const points = (path) => (path?.getAttribute("d")?.match(/[ML]/g) ?? []).length;
    return {
      nomination: q("#probabilities g.nomination")?.dataset.condition ?? null,
      highlighted: [...document.querySelectorAll("#probabilities path.series.nominated")].map((p) => p.dataset.condition),
      series: [...document.querySelectorAll("#probabilities path.series")].map((p) => ({ condition: p.dataset.condition, points: points(p) })),
      eliminated: document.querySelectorAll("#probabilities g.elimination").length,
      state: q("#status").dataset.state,
      status: q("#status").textContent,
      final: q("#final").dataset.condition ?? null,
      observed_points: points(q("#top path.observed")),
      predicted: { top: !!q("#top path.predicted"), side: !!q("#side path.predicted") },
      final_pose: { top: !!q("#top g.final-pose"), side: !!q("#side g.final-pose") },
    };
  });
  await page.screenshot({ path: opt.screenshot, fullPage: true });
  console.log(JSON.stringify({ ...drawn, errors }));
} finally {
  await browser.close();
}
