// Browser test of the run pages of the other job types: a small shear test, a sweep of two
// models and a calibration of three evaluations, submitted through the API against a real
// `conedem serve` (two workers), and a gap diagnosis stored by `conedem diagnose` (on its
// closed-form stand-in, seconds) in the same database, then opened in headless Chromium. Each page must draw its
// plots (pixels counted on every canvas) and tables with the numbers of the job's result, and
// no console error may occur. Environment: see harness.mjs.
import { execFileSync } from "node:child_process";
import { mkdtempSync, rmSync, existsSync, writeFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import assert from "node:assert/strict";
import { test } from "node:test";
import { binary, chromiumPath, drawnPixels, launchBrowser, shot, startServer, stopServer, waitForJob } from "./harness.mjs";

const SMALL_PARTICLES = { radius_min_m: 0.0025, radius_max_m: 0.003 };
const TINY_PENETRATION = {
  seed: 3,
  container: { shape: "box", side_m: 0.05, height_m: 0.05 },
  particles: SMALL_PARTICLES,
  settle: { ratio_target: 0.01 },
  penetration: { velocity_m_s: 0.3, comparison_step_m: 0.005, depth_m: 0.02 },
  output: { vtu: false },
};
const JOBS = {
  shear: {
    type: "shear",
    config: {
      seed: 2, particles: SMALL_PARTICLES, settle: { ratio_target: 0.01 }, output: { vtu: false },
      shear: { box_side_m: 0.032, box_height_m: 0.026, normal_loads_n: [100, 250], shear_distance_m: 0.002,
               shear_velocity_m_s: 0.05, max_consolidation_steps: 60000 },
    },
  },
  sweep: {
    type: "sweep",
    config: { ...TINY_PENETRATION, sweep: { shapes: ["box", "cylinder"], area_ratios: [12.5], heights_m: [0.05], parallel: 1 } },
  },
  calibration: {
    type: "calibration",
    config: {
      ...TINY_PENETRATION,
      calibration: {
        parameters: [{ name: "bond_strength", layer: 0, lower: 2e5, upper: 2e6, log: true, start: 5e5 }],
        global: null, local: { algorithm: "LN_SBPLX", max_evals: 3, initial_step: 0.2 }, max_evals: 3, replicates: 0,
      },
    },
  },
};

async function post(base, path, body, type = "application/json") {
  const r = await fetch(base + path, { method: "POST", headers: { "Content-Type": type }, body });
  const json = await r.json();
  assert.ok(r.status === 201 || r.status === 202, path + ": " + r.status + " " + JSON.stringify(json));
  return json;
}

test("run pages of shear, sweep and calibration jobs draw their plots and tables", { timeout: 420000 }, async () => {
  assert.ok(existsSync(binary), "no conedem binary at " + binary + " (build first)");
  assert.ok(existsSync(chromiumPath), "no Chromium at " + chromiumPath + " (scripts/install-deps.sh --test)");
  const dir = mkdtempSync(join(tmpdir(), "conedem-views-"));
  // Run 1: a diagnosis of a profile with a stiff layer at 0.06-0.10 m, stored before the server starts.
  const depths = Array.from({ length: 15 }, (_, k) => 0.01 * (k + 1));
  writeFileSync(join(dir, "field.csv"), "depth_m,ci_mpa,sd_mpa,n\n" + depths.map((z, k) =>
    [z.toFixed(2), (8 * z + (z > 0.055 && z < 0.105 ? 0.8 : 0) + 0.01 * Math.sin(7 * k)).toFixed(4), "0.05", "16"].join(",")).join("\n") + "\n");
  writeFileSync(join(dir, "case.json"), JSON.stringify({
    container: { side_m: 0.1, height_m: 0.25 }, penetration: { depth_m: 0.15 },
    calibration: { parameters: [{ name: "bond_strength", lower: 1e5, upper: 2e6, log: true }],
                   global: null, local: { algorithm: "LN_SBPLX", max_evals: 30 }, max_evals: 30, replicates: 3 } }));
  execFileSync(binary, ["diagnose", "--config", join(dir, "case.json"), "--data", join(dir, "field.csv"), "--db",
                        join(dir, "conedem.db"), "--out", join(dir, "diagnosis"), "--model", "surrogate", "--quiet"]);
  const server = await startServer(dir, ["--workers", "2"]);
  const base = "http://127.0.0.1:" + server.port + "/";
  const context = await launchBrowser(dir);
  const consoleErrors = [];
  try {
    const dataset = await post(base, "api/datasets?format=csv&name=tiny",
      "depth_m,ci_mpa,sd_mpa,n\n0.005,0.05,0.02,3\n0.01,0.3,0.05,3\n0.015,0.5,0.1,3\n0.02,0.9,0.1,3\n", "text/csv");
    const ids = {};
    for (const [name, job] of Object.entries(JOBS)) {
      const body = { type: job.type, config: job.config };
      if (job.type === "calibration") body.dataset_id = dataset.id;
      ids[name] = (await post(base, "api/jobs", JSON.stringify(body))).id;
    }
    const done = {};
    for (const [name, id] of Object.entries(ids)) {
      done[name] = await waitForJob(base, id, 300000);
      assert.equal(done[name].status, "succeeded", name + ": " + JSON.stringify(done[name].error));
    }

    const page = context.pages()[0] || (await context.newPage());
    page.setDefaultTimeout(30000);
    page.on("console", (msg) => { if (msg.type() === "error") consoleErrors.push(msg.text()); });
    page.on("pageerror", (err) => consoleErrors.push("page error: " + err.message));
    const drawn = async (selector, what) => {
      await page.waitForSelector(selector + " canvas");
      assert.ok(await drawnPixels(page, selector + " canvas") > 2000, what + " is blank");
    };

    // Shear: the force-displacement curves, the Mohr-Coulomb plot, c and phi as in the result.
    await page.goto(base + "#/jobs/" + ids.shear);
    await drawn("#shear-chart", "the shear curves");
    await drawn("#mohr-coulomb-chart", "the Mohr-Coulomb plot");
    assert.match(await page.textContent("#shear-chart"), /N = 100 N/);
    const facts = await page.textContent("#shear-facts");
    const r = done.shear.result;
    assert.match(facts, new RegExp("c = " + String(Number(r.cohesion_kpa.toPrecision(4))).replace(".", "\\.")));
    await shot(page, "shear");

    // Sweep: CI against area ratio per shape and height, one table row per model.
    await page.goto(base + "#/jobs/" + ids.sweep);
    await drawn("#sweep-chart", "the sweep plot");
    await page.waitForFunction(() => document.querySelectorAll("#sweep-table tbody tr").length === 2);
    const legend = await page.textContent("#sweep-chart");
    assert.match(legend, /box, H = 0\.05 m/);
    assert.match(legend, /cylinder, H = 0\.05 m/);
    await shot(page, "sweep");

    // Calibration: objective history, parameter traces, the parameter table, the best profile.
    await page.goto(base + "#/jobs/" + ids.calibration);
    await drawn("#objective-chart", "the objective history");
    await drawn("#parameter-chart", "the parameter traces");
    await drawn("#calibration-profile-chart", "the best profile");
    const table = await page.textContent("#parameter-table");
    assert.match(table, /bond_strength\[0\]/);
    const items = (await (await fetch(base + "api/jobs/" + ids.calibration + "/iterations")).json()).items;
    assert.match(await page.textContent("#calibration-facts"), new RegExp("^" + items.length + " evaluations stored"));
    await shot(page, "calibration");

    // Diagnosis: the field against the base model and the confirmed candidates, the tables.
    await page.goto(base + "#/jobs/1");
    await drawn("#diagnosis-chart", "the diagnosis plot");
    assert.match(await page.textContent("#diagnosis-verdict"), /compacted_layer/);
    await page.waitForFunction(() => document.querySelectorAll("#candidate-table tbody tr").length === 6);
    await page.waitForSelector("#flagged-table tbody tr");
    // The named effect passed the check on the replicate packings; the table says so.
    assert.match(await page.textContent("#candidate-table"), /stays ahead/);
    assert.match(await page.textContent("#diagnosis-chart"), /with compacted_layer/);
    await shot(page, "diagnosis");

    assert.deepEqual(consoleErrors, [], "console errors:\n" + consoleErrors.join("\n"));
  } finally {
    await context.close();
    await stopServer(server);
    rmSync(dir, { recursive: true, force: true });
  }
});
