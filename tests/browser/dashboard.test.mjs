// Browser test of the dashboard: Debian's headless Chromium, driven by playwright-core,
// against a real `conedem serve` on a temporary database. It uploads the real Eijkelkamp
// export, checks the dataset page's CI-depth plot and table, submits a small penetration job
// with that dataset through the form (first with a bad value, whose error must appear next to
// its field), waits for it to finish, and checks the run page's plot, its binned table and the
// runs table. No console errors are
// allowed, except the one the deliberate bad submission causes.
//
// Environment: CONEDEM_BINARY (default ../../build/conedem), CHROMIUM (default
// /usr/bin/chromium), CONEDEM_BROWSER_SHOTS (a folder for screenshots; none by default).
import { spawn } from "node:child_process";
import { mkdtempSync, mkdirSync, rmSync, existsSync } from "node:fs";
import { tmpdir } from "node:os";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";
import assert from "node:assert/strict";
import { test } from "node:test";
import { chromium } from "playwright-core";

const here = dirname(fileURLToPath(import.meta.url));
const root = resolve(here, "../..");
const binary = process.env.CONEDEM_BINARY || join(root, "build/conedem");
const chromiumPath = process.env.CHROMIUM || "/usr/bin/chromium";
const exportFile = resolve(root, "../shared/data/eijkelkamp/harper_adams_2026-01-22.txt");
const shots = process.env.CONEDEM_BROWSER_SHOTS || "";

// The job the form submits: a penetration of a ~200-particle bonded box, 20 mm at 0.3 m/s,
// compared with the uploaded export at its 0.01 and 0.02 m depths (seconds to a minute).
const SMALL_JOB = {
  type: "penetration",
  fields: {
    "config.container.side_m": "0.05",
    "config.container.height_m": "0.05",
    "config.particles.radius_min_m": "0.0025",
    "config.particles.radius_max_m": "0.003",
    "config.settle.ratio_target": "0.01",
    "config.penetration.velocity_m_s": "0.3",
    "config.penetration.comparison_step_m": "0.005",
    "config.penetration.depth_m": "0.02",
  },
  unchecked: ["config.output.vtu"],
};

function startServer(dir) {
  return new Promise((resolvePort, reject) => {
    const child = spawn(binary, ["serve", "--port", "0", "--db", join(dir, "conedem.db"), "--data-dir",
                                 join(dir, "runs"), "--quiet"], { stdio: ["ignore", "pipe", "pipe"] });
    let output = "";
    const timer = setTimeout(() => reject(new Error("server did not start:\n" + output)), 30000);
    const onData = (chunk) => {
      output += chunk;
      const m = output.match(/listening on http:\/\/127\.0\.0\.1:(\d+)\//);
      if (m) {
        clearTimeout(timer);
        resolvePort({ child, port: Number(m[1]), output: () => output });
      }
    };
    child.stdout.on("data", onData);
    child.stderr.on("data", onData);
    child.on("exit", (code) => {
      clearTimeout(timer);
      reject(new Error("server exited with " + code + ":\n" + output));
    });
  });
}

// Pixels drawn on a uPlot canvas: a plot that failed to draw is blank.
async function drawnPixels(page, selector) {
  return page.$eval(selector, (canvas) => {
    const ctx = canvas.getContext("2d");
    const { data } = ctx.getImageData(0, 0, canvas.width, canvas.height);
    let n = 0;
    for (let k = 3; k < data.length; k += 4) if (data[k] !== 0) n++;
    return n;
  });
}

async function shot(page, name) {
  if (!shots) return;
  mkdirSync(shots, { recursive: true });
  await page.screenshot({ path: join(shots, name + ".png"), fullPage: true });
}

test("dashboard: upload the Eijkelkamp export, submit a job, see plots and tables", { timeout: 240000 }, async () => {
  assert.ok(existsSync(binary), "no conedem binary at " + binary + " (build first)");
  assert.ok(existsSync(chromiumPath), "no Chromium at " + chromiumPath + " (scripts/install-deps.sh --test)");
  const dir = mkdtempSync(join(tmpdir(), "conedem-browser-"));
  const server = await startServer(dir);
  const base = "http://127.0.0.1:" + server.port + "/";
  const context = await chromium.launchPersistentContext(join(dir, "profile"), {
    executablePath: chromiumPath,
    headless: true,
    args: ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync"],
    viewport: { width: 1280, height: 900 },
  });
  const consoleErrors = [];
  let expectRejection = false;
  try {
    const page = context.pages()[0] || (await context.newPage());
    page.setDefaultTimeout(30000);
    page.on("console", (msg) => {
      if (msg.type() !== "error") return;
      // The browser logs every 4xx fetch; only the deliberate bad submission may cause one.
      if (expectRejection && /status of 400/.test(msg.text())) return;
      consoleErrors.push(msg.text());
    });
    page.on("pageerror", (err) => consoleErrors.push("page error: " + err.message));

    // Runs table first: empty, but rendered.
    await page.goto(base);
    await page.waitForSelector("#runs-table tbody tr");
    await page.waitForSelector("#health.ok");

    // Upload the real export through the form.
    await page.goto(base + "#/datasets");
    await page.setInputFiles("#upload-file", exportFile);
    await page.fill("#upload-name", "Harper Adams 2026-01-22");
    await page.click("#upload-submit");
    await page.waitForURL(/#\/datasets\/\d+$/);
    await page.waitForSelector("#dataset-chart canvas");
    await page.waitForFunction(() => document.querySelectorAll("#profile-table tbody tr").length > 50);
    assert.ok(await drawnPixels(page, "#dataset-chart canvas") > 2000, "the CI-depth plot is blank");
    const legend = await page.textContent("#dataset-chart");
    assert.match(legend, /measured mean/);
    await shot(page, "dataset");

    // The job form, pre-filled with the server's defaults.
    await page.goto(base + "#/new");
    const side = '[data-field="config.container.side_m"]';
    await page.waitForSelector(side);
    assert.equal(await page.inputValue(side), "0.12", "the form is not pre-filled with /api/defaults");
    await page.selectOption("#job-type", SMALL_JOB.type);
    await page.waitForSelector(`#config-form[data-loaded-type="${SMALL_JOB.type}"] ${side}`);

    // A bad value: the server's error appears next to that field, and nothing is queued.
    await page.fill(side, "-1");
    expectRejection = true;
    await page.click("#job-submit");
    const slot = '[data-error-for="config.container.side_m"]';
    await page.waitForFunction((s) => (document.querySelector(s)?.textContent || "").length > 0, slot);
    assert.match(await page.textContent(slot), /must be/);
    expectRejection = false;
    await shot(page, "form-error");

    // A good one: the small job, then its page until it has finished.
    // Sections other than container and particles start folded, as a person would find them.
    await page.$$eval("#config-form details", (sections) => sections.forEach((d) => { d.open = true; }));
    for (const [field, value] of Object.entries(SMALL_JOB.fields)) await page.fill(`[data-field="${field}"]`, value);
    for (const field of SMALL_JOB.unchecked) await page.uncheck(`[data-field="${field}"]`);
    const datasetValue = await page.$eval("#job-dataset",
      (select) => Array.from(select.options).find((o) => /Harper Adams/.test(o.textContent)).value);
    await page.selectOption("#job-dataset", datasetValue);
    await page.click("#job-submit");
    await page.waitForURL(/#\/jobs\/\d+$/);
    const jobId = Number(page.url().match(/#\/jobs\/(\d+)$/)[1]);
    await page.waitForSelector('.run-header .badge[data-status="succeeded"]', { timeout: 180000 });
    await page.waitForSelector("#penetration-chart canvas");
    assert.ok(await drawnPixels(page, "#penetration-chart canvas") > 2000, "the CI-depth plot is blank");
    const chartText = await page.textContent("#penetration-chart");
    assert.match(chartText, /measured mean/);
    assert.match(chartText, /simulated trend/);
    // The binned table: one row per measured depth within the push (0.01 and 0.02 m).
    await page.waitForFunction(() => document.querySelectorAll("#penetration-table tbody tr").length === 2);
    assert.match(await page.textContent("#penetration-table"), /field mean/);
    const summary = await page.textContent("#run-summary");
    assert.match(summary, /n_particles/);
    assert.match(summary, /mare_pct/);
    await page.waitForSelector('a[href$="/artifacts/profile_binned.csv"]');
    await shot(page, "run");

    // The runs table shows it finished, with a full progress bar.
    await page.goto(base + "#/jobs");
    const row = `#runs-table tr[data-job="${jobId}"][data-status="succeeded"]`;
    await page.waitForSelector(row);
    assert.match(await page.textContent(row), /100 %/);
    await shot(page, "runs");

    assert.deepEqual(consoleErrors, [], "console errors:\n" + consoleErrors.join("\n"));
  } finally {
    await context.close();
    server.child.kill("SIGTERM");
    await new Promise((r) => {
      const t = setTimeout(() => { server.child.kill("SIGKILL"); r(); }, 10000);
      server.child.on("exit", () => { clearTimeout(t); r(); });
    });
    rmSync(dir, { recursive: true, force: true });
  }
});
