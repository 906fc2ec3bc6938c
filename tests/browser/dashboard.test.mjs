// Browser test of the dashboard: Debian's headless Chromium, driven by playwright-core,
// against a real `conedem serve` on a temporary database. It uploads the real Eijkelkamp
// export, checks the dataset page's CI-depth plot and table, submits a small penetration job
// with that dataset through the form (first with a bad value, whose error must appear next to
// its field), waits for it to finish, and checks the run page's plot, its binned table and the
// runs table. No console errors are allowed, except the one the deliberate bad submission
// causes. Environment: see harness.mjs.
import { mkdtempSync, rmSync, existsSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import assert from "node:assert/strict";
import { test } from "node:test";
import { binary, chromiumPath, drawnPixels, exportFile, launchBrowser, shot, startServer, stopServer } from "./harness.mjs";

// The job the form submits: a penetration of a ~800-particle bonded box, 20 mm at 0.3 m/s,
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

test("dashboard: upload the Eijkelkamp export, submit a job, see plots and tables", { timeout: 240000 }, async () => {
  assert.ok(existsSync(binary), "no conedem binary at " + binary + " (build first)");
  assert.ok(existsSync(chromiumPath), "no Chromium at " + chromiumPath + " (scripts/install-deps.sh --test)");
  const dir = mkdtempSync(join(tmpdir(), "conedem-browser-"));
  const server = await startServer(dir);
  const base = "http://127.0.0.1:" + server.port + "/";
  const context = await launchBrowser(dir);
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
    await stopServer(server);
    rmSync(dir, { recursive: true, force: true });
  }
});
