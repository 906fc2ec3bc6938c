// Shared parts of the browser tests: a real `conedem serve` on a temporary database and an
// ephemeral loopback port, Debian's headless Chromium through playwright-core, pixel counts
// of plot canvases, optional screenshots, and bounded polling of the API.
//
// Environment: CONEDEM_BINARY (default ../../build/conedem), CHROMIUM (default
// /usr/bin/chromium), CONEDEM_BROWSER_SHOTS (a folder for screenshots; none by default).
import { spawn } from "node:child_process";
import { mkdirSync } from "node:fs";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";

const here = dirname(fileURLToPath(import.meta.url));
export const root = resolve(here, "../..");
export const binary = process.env.CONEDEM_BINARY || join(root, "build/conedem");
export const chromiumPath = process.env.CHROMIUM || "/usr/bin/chromium";
export const exportFile = resolve(root, "data/eijkelkamp/harper_adams_2026-01-22.txt");
const shots = process.env.CONEDEM_BROWSER_SHOTS || "";

export function startServer(dir, extraArgs = []) {
  return new Promise((resolvePort, reject) => {
    const child = spawn(binary, ["serve", "--port", "0", "--db", join(dir, "conedem.db"), "--data-dir",
                                 join(dir, "runs"), "--quiet", ...extraArgs], { stdio: ["ignore", "pipe", "pipe"] });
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

export async function stopServer(server) {
  server.child.kill("SIGTERM");
  await new Promise((r) => {
    const t = setTimeout(() => { server.child.kill("SIGKILL"); r(); }, 10000);
    server.child.on("exit", () => { clearTimeout(t); r(); });
  });
}

export function launchBrowser(dir) {
  return chromium.launchPersistentContext(join(dir, "profile"), {
    executablePath: chromiumPath,
    headless: true,
    args: ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync"],
    viewport: { width: 1280, height: 900 },
  });
}

// Pixels drawn on a uPlot canvas: a plot that failed to draw is blank.
export async function drawnPixels(page, selector) {
  return page.$eval(selector, (canvas) => {
    const ctx = canvas.getContext("2d");
    const { data } = ctx.getImageData(0, 0, canvas.width, canvas.height);
    let n = 0;
    for (let k = 3; k < data.length; k += 4) if (data[k] !== 0) n++;
    return n;
  });
}

export async function shot(page, name) {
  if (!shots) return;
  mkdirSync(shots, { recursive: true });
  await page.screenshot({ path: join(shots, name + ".png"), fullPage: true });
}

// Polls GET /api/jobs/{id} until it has ended; throws after timeoutMs.
export async function waitForJob(base, id, timeoutMs) {
  const deadline = Date.now() + timeoutMs;
  for (;;) {
    const job = await (await fetch(base + "api/jobs/" + id)).json();
    if (["succeeded", "failed", "cancelled"].includes(job.status)) return job;
    if (Date.now() > deadline) throw new Error("job " + id + " still " + job.status + " after " + timeoutMs + " ms");
    await new Promise((r) => setTimeout(r, 500));
  }
}
