// The ConeDEM dashboard: runs table, run pages, datasets, and the job form. Hash routes
// (#/jobs, #/jobs/7, #/datasets, #/datasets/2, #/new) keep the server's static part to one
// page. Everything shown comes from the public API.
import { api, ApiError, getToken, setToken } from "./api.js";
import { ciDepthChart } from "./charts.js";
import { buildConfigForm, clearFieldErrors, readConfigForm, showFieldError } from "./config_form.js";
import { fmtBytes, fmtDuration, fmtNumber, fmtTime, h, keyValueTable, progressBar, statusBadge, TERMINAL }
  from "./dom.js";
import { runViews } from "./run_views.js";

const STATUSES = ["queued", "running", "succeeded", "failed", "cancelled", "interrupted"];
const ALL_TYPES = ["settle", "penetration", "shear", "sweep", "calibration", "diagnosis"];
const POLL_MS = 1500;

const viewRoot = document.getElementById("view");

// ------------------------------------------------------------------ view lifecycle
// Each route gets a fresh View; timers and plots of the previous one are torn down so a
// poller never writes into a page that has gone.
class View {
  constructor() {
    this.timers = [];
    this.plots = [];
    this.alive = true;
  }
  track(plot) {
    this.plots.push(plot);
    return plot;
  }
  untrackAll() {
    this.plots.forEach((p) => p.destroy());
    this.plots = [];
  }
  // Calls fn now and then every ms until it returns false or the view goes.
  poll(fn, ms) {
    const tick = async () => {
      if (!this.alive) return;
      let again = true;
      try {
        again = (await fn()) !== false;
        if (this.pollFailed) flash("");
        this.pollFailed = false;
      } catch (e) {
        // Shown to the person, and logged: the browser test fails on any console error.
        console.error("refresh failed:", e);
        flash(e.message, "error");
        this.pollFailed = true;
      }
      if (again && this.alive) this.timers.push(setTimeout(tick, ms));
    };
    tick();
  }
  close() {
    this.alive = false;
    this.timers.forEach(clearTimeout);
    this.untrackAll();
  }
}
let view = new View();

function flash(message, kind = "info") {
  const box = document.getElementById("flash");
  box.className = "flash " + kind;
  box.textContent = message;
  box.hidden = !message;
}

// Datasets by id, for names in the runs table; refreshed when an unknown id shows up.
const datasetNames = new Map();
async function refreshDatasetNames() {
  const page = await api.get("/api/datasets?limit=1000");
  page.items.forEach((d) => datasetNames.set(d.id, d.name));
}
function datasetLink(id) {
  if (id === null || id === undefined) return "–";
  return h("a", { href: "#/datasets/" + id }, datasetNames.get(id) || "dataset " + id);
}

// -------------------------------------------------------------------------- actions
async function cancelJob(id) {
  try {
    const r = await api.postJson("/api/jobs/" + id + "/cancel", {});
    flash(r.cancel_pending ? "job " + id + " is stopping" : "job " + id + " cancelled");
  } catch (e) {
    flash(e.message, "error");
  }
}

async function deleteJob(id) {
  if (!window.confirm("Delete job " + id + " with its files?")) return false;
  try {
    await api.del("/api/jobs/" + id);
    flash("job " + id + " deleted");
    return true;
  } catch (e) {
    flash(e.message, "error");
    return false;
  }
}

function jobButtons(job, afterDelete) {
  const buttons = [];
  if (!TERMINAL.has(job.status))
    buttons.push(h("button", { class: "small", "data-action": "cancel", onclick: () => cancelJob(job.id) }, "cancel"));
  if (job.status !== "running")
    buttons.push(h("button", { class: "small danger", "data-action": "delete",
                               onclick: async () => { if (await deleteJob(job.id)) afterDelete(); } }, "delete"));
  return buttons;
}

// ------------------------------------------------------------------------ runs table
const runFilters = { status: "", type: "", offset: 0, limit: 25 };

function runsView(v) {
  const select = (name, values) =>
    h("select", { id: "filter-" + name, onchange: (e) => { runFilters[name] = e.target.value; runFilters.offset = 0; refresh(); } },
      h("option", { value: "" }, "all"), values.map((s) => h("option", { value: s, selected: runFilters[name] === s }, s)));
  const body = h("tbody");
  const pager = h("div", { class: "pager" });
  viewRoot.replaceChildren(
    h("div", { class: "toolbar" }, h("h2", {}, "Runs"),
      h("label", {}, "status ", select("status", STATUSES)),
      h("label", {}, "type ", select("type", ALL_TYPES)),
      h("a", { class: "button", href: "#/new" }, "new job")),
    h("table", { class: "grid", id: "runs-table" },
      h("thead", {}, h("tr", {}, ["id", "type", "dataset", "status", "progress", "elapsed", "created", ""].map((c) => h("th", {}, c)))),
      body),
    pager);

  async function refresh() {
    const q = new URLSearchParams({ limit: runFilters.limit, offset: runFilters.offset });
    if (runFilters.status) q.set("status", runFilters.status);
    if (runFilters.type) q.set("type", runFilters.type);
    const page = await api.get("/api/jobs?" + q);
    if (!v.alive) return;
    if (page.items.some((r) => r.dataset_id && !datasetNames.has(r.dataset_id))) await refreshDatasetNames();
    body.replaceChildren(...page.items.map((r) =>
      h("tr", { "data-job": r.id, "data-status": r.status },
        h("td", {}, h("a", { href: "#/jobs/" + r.id }, String(r.id))),
        h("td", {}, r.type),
        h("td", {}, datasetLink(r.dataset_id)),
        h("td", {}, statusBadge(r.status)),
        h("td", {}, progressBar(r.progress)),
        h("td", {}, fmtDuration(r.elapsed_s)),
        h("td", {}, fmtTime(r.created_at)),
        h("td", { class: "actions" }, jobButtons(r, refresh)))));
    if (page.items.length === 0)
      body.replaceChildren(h("tr", {}, h("td", { colspan: 8, class: "muted" }, "no runs" + (runFilters.status || runFilters.type ? " match the filter" : " yet"))));
    const last = Math.min(page.offset + page.limit, page.total);
    pager.replaceChildren(
      h("button", { class: "small", disabled: page.offset === 0,
                    onclick: () => { runFilters.offset = Math.max(0, runFilters.offset - runFilters.limit); refresh(); } }, "newer"),
      h("span", {}, page.total ? `${page.offset + 1}–${last} of ${page.total}` : ""),
      h("button", { class: "small", disabled: last >= page.total,
                    onclick: () => { runFilters.offset += runFilters.limit; refresh(); } }, "older"));
  }
  v.poll(refresh, POLL_MS);
}

// -------------------------------------------------------------------------- run page
// The result without the long arrays the type view plots (profiles, model rows, histories).
const PLOTTED_KEYS = new Set(["profile", "binned", "models", "peaks", "files", "spec", "trend_coeffs", "candidates",
                              "flagged_intervals", "profile_view"]);
function briefResult(result) {
  const out = {};
  for (const [k, v] of Object.entries(result)) {
    if (PLOTTED_KEYS.has(k)) continue;
    if (k === "best" && v && typeof v === "object") {
      out.best_parameters = v.parameters;
      out.best_objective = v.objective;
      continue;
    }
    out[k] = v;
  }
  return out;
}

function runView(v, id) {
  const header = h("div", { class: "run-header" });
  const summary = h("div", { id: "run-summary" });
  const typeView = h("div", { class: "type-view" });
  const artifacts = h("div");
  const config = h("pre", { class: "config" });
  viewRoot.replaceChildren(header,
    h("section", {}, h("h3", {}, "Summary"), summary),
    h("section", { id: "type-section" }, h("h3", { id: "type-title" }, ""), typeView),
    h("section", {}, h("h3", {}, "Files"), artifacts),
    h("details", {}, h("summary", {}, "Resolved config"), config));

  let rendered = false;
  v.poll(async () => {
    const job = await api.get("/api/jobs/" + id);
    if (!v.alive) return false;
    const final = TERMINAL.has(job.status);
    header.replaceChildren(
      h("h2", {}, "Job " + job.id + " · " + job.type + " ", statusBadge(job.status)),
      progressBar(job.progress),
      h("p", { class: "message" }, job.message || ""),
      h("p", { class: "muted" },
        `created ${fmtTime(job.created_at)} · started ${fmtTime(job.started_at)} · finished ${fmtTime(job.finished_at)}` +
        ` · elapsed ${fmtDuration(job.elapsed_s)}`, job.dataset_id ? [" · dataset ", datasetLink(job.dataset_id)] : []),
      h("div", { class: "actions" }, jobButtons(job, () => { location.hash = "#/jobs"; })));
    if (job.error) summary.replaceChildren(h("div", { class: "error-box" }, (job.error.field ? job.error.field + ": " : "") + job.error.message));
    else if (job.result) summary.replaceChildren(keyValueTable(briefResult(job.result)));
    else summary.replaceChildren(h("p", { class: "muted" }, "no result yet"));
    artifacts.replaceChildren(job.artifacts.length
      ? h("ul", { class: "files" }, job.artifacts.map((a) =>
          h("li", {}, h("a", { href: a.url }, a.name), " ", h("span", { class: "muted" }, a.media_type + ", " + fmtBytes(a.size_bytes)))))
      : h("p", { class: "muted" }, final ? "no files" : "files are listed when the job has finished"));
    config.textContent = JSON.stringify(job.config, null, 2);

    const tv = runViews[job.type];
    document.getElementById("type-title").textContent = tv ? tv.title : "";
    if (tv && job.status !== "queued" && (!rendered || !final || !rendered.final)) {
      v.untrackAll();
      await tv.render(typeView, job, { track: (p) => v.track(p), final });
      rendered = { final };
    } else if (!tv) {
      typeView.replaceChildren(h("p", { class: "muted" }, "no plots for " + job.type + " jobs yet"));
    }
    return !final;
  }, POLL_MS);
}

// -------------------------------------------------------------------------- datasets
function datasetsView(v) {
  const form = h("form", { id: "upload-form", class: "card" },
    h("h3", {}, "Upload a measured profile"),
    h("p", { class: "muted" }, "CSV (depth_m,ci_mpa[,sd_mpa,n]), JSON, or an Eijkelkamp Penetro Viewer export."),
    h("div", { class: "field" }, h("label", { for: "upload-file" }, "file"),
      h("input", { type: "file", id: "upload-file", name: "file", "data-field": "file" }),
      h("span", { class: "field-error", "data-error-for": "file" })),
    h("div", { class: "field" }, h("label", { for: "upload-name" }, "name"),
      h("input", { type: "text", id: "upload-name", name: "name", placeholder: "the file name", "data-field": "name" }),
      h("span", { class: "field-error", "data-error-for": "name" })),
    h("div", { class: "field" }, h("label", { for: "upload-format" }, "format"),
      h("select", { id: "upload-format", name: "format", "data-field": "format" },
        ["", "csv", "json", "eijkelkamp"].map((f) => h("option", { value: f }, f || "detect"))),
      h("span", { class: "field-error", "data-error-for": "format" })),
    h("button", { type: "submit", id: "upload-submit" }, "upload"),
    h("div", { class: "form-error", id: "upload-error" }));
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    clearFieldErrors(form);
    const file = form.querySelector("#upload-file").files[0];
    if (!file) {
      showFieldError(form, "file", "choose a file");
      return;
    }
    const data = new FormData();
    data.append("file", file, file.name);
    const name = form.querySelector("#upload-name").value.trim();
    if (name) data.append("name", name);
    const format = form.querySelector("#upload-format").value;
    if (format) data.append("format", format);
    try {
      const d = await api.postForm("/api/datasets", data);
      datasetNames.set(d.id, d.name);
      location.hash = "#/datasets/" + d.id;
    } catch (err) {
      if (!showFieldError(form, err.field, err.message)) form.querySelector("#upload-error").textContent = err.message;
    }
  });
  const body = h("tbody");
  viewRoot.replaceChildren(h("h2", {}, "Datasets"), form,
    h("table", { class: "grid", id: "datasets-table" },
      h("thead", {}, h("tr", {}, ["id", "name", "format", "depths", "range (m)", "size", "uploaded"].map((c) => h("th", {}, c)))),
      body));
  v.poll(async () => {
    const page = await api.get("/api/datasets?limit=200");
    if (!v.alive) return false;
    page.items.forEach((d) => datasetNames.set(d.id, d.name));
    body.replaceChildren(...page.items.map((d) => h("tr", { "data-dataset": d.id },
      h("td", {}, h("a", { href: "#/datasets/" + d.id }, String(d.id))),
      h("td", {}, h("a", { href: "#/datasets/" + d.id }, d.name)),
      h("td", {}, d.format), h("td", {}, String(d.n_depths)),
      h("td", {}, fmtNumber(d.depth_min_m) + " – " + fmtNumber(d.depth_max_m)),
      h("td", {}, fmtBytes(d.size_bytes)), h("td", {}, fmtTime(d.created_at)))));
    if (!page.items.length) body.replaceChildren(h("tr", {}, h("td", { colspan: 7, class: "muted" }, "no datasets yet")));
    return false;  // datasets change only through this page; no need to poll
  }, POLL_MS);
}

async function datasetView(v, id) {
  const d = await api.get("/api/datasets/" + id);
  if (!v.alive) return;
  const p = d.profile;
  const meta = d.metadata || {};
  const facts = { format: d.format, depths: d.n_depths, "depth range (m)": fmtNumber(d.depth_min_m) + " – " + fmtNumber(d.depth_max_m),
                  size: fmtBytes(d.size_bytes), uploaded: fmtTime(d.created_at) };
  for (const key of ["probe_count", "cone_type", "cone_area_m2", "cone_angle_deg", "penetration_speed_m_per_s", "software"])
    if (meta[key] !== undefined) facts[key] = meta[key];
  const chart = h("div", { class: "chart tall", id: "dataset-chart" });
  viewRoot.replaceChildren(
    h("h2", {}, "Dataset " + d.id + " · " + d.name),
    keyValueTable(facts),
    h("section", {}, h("h3", {}, "Cone index against depth"),
      h("p", { class: "muted" }, "Measured mean with ± one standard deviation over the probes; depth increases downwards."),
      chart),
    h("details", {}, h("summary", {}, "Profile table"),
      h("table", { class: "grid compact", id: "profile-table" },
        h("thead", {}, h("tr", {}, ["depth (m)", "mean CI (MPa)", "sd (MPa)", "n"].map((c) => h("th", {}, c)))),
        h("tbody", {}, p.depth_m.map((z, k) => h("tr", {}, h("td", {}, fmtNumber(z)), h("td", {}, fmtNumber(p.ci_mpa[k])),
                                                   h("td", {}, fmtNumber(p.sd_mpa[k])), h("td", {}, String(p.n[k]))))))));
  v.track(ciDepthChart(chart, { measured: { depth_m: p.depth_m, ci_mpa: p.ci_mpa, sd_mpa: p.sd_mpa, label: "measured mean" } }));
}

// -------------------------------------------------------------------------- job form
async function newJobView(v) {
  const [types, datasets] = await Promise.all([api.get("/api/job-types"), api.get("/api/datasets?limit=1000")]);
  if (!v.alive) return;
  datasets.items.forEach((d) => datasetNames.set(d.id, d.name));
  const typeSelect = h("select", { id: "job-type", "data-field": "type" },
    types.types.map((t) => h("option", { value: t.type }, t.type)));
  const datasetSelect = h("select", { id: "job-dataset", "data-field": "dataset_id" },
    h("option", { value: "" }, "none"),
    datasets.items.map((d) => h("option", { value: d.id }, d.id + " · " + d.name)));
  const configBox = h("div", { id: "config-form" });
  const formError = h("div", { class: "form-error", id: "job-error" });
  const form = h("form", { id: "job-form", class: "card" },
    h("h2", {}, "New job"),
    h("div", { class: "field" }, h("label", { for: "job-type" }, "type"), typeSelect,
      h("span", { class: "field-error", "data-error-for": "type" })),
    h("div", { class: "field" }, h("label", { for: "job-dataset" }, "dataset"), datasetSelect,
      h("span", { class: "field-error", "data-error-for": "dataset_id" })),
    h("p", { class: "muted" }, "The scenario below is the server's resolved default (SI units); change what you need."),
    h("div", {}, h("span", { class: "field-error", "data-error-for": "config" })),
    configBox,
    h("div", { class: "form-buttons" },
      h("button", { type: "submit", id: "job-submit" }, "submit"),
      h("button", { type: "button", class: "secondary", onclick: () => loadDefaults(true) }, "reset to defaults")),
    formError);
  viewRoot.replaceChildren(form);

  // data-loaded-type tells (a person's script or the browser test) which type's defaults
  // the form holds; a change event for the type already shown keeps what was typed.
  async function loadDefaults(force) {
    const type = typeSelect.value;
    if (!force && configBox.dataset.loadedType === type) return;
    delete configBox.dataset.loadedType;
    const d = await api.get("/api/defaults?type=" + encodeURIComponent(type));
    if (typeSelect.value !== type) return;  // changed again meanwhile
    buildConfigForm(configBox, d.config);
    clearFieldErrors(form);
    configBox.dataset.loadedType = type;
  }
  typeSelect.addEventListener("change", () => loadDefaults(false));
  await loadDefaults(true);

  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    clearFieldErrors(form);
    formError.textContent = "";
    const body = { type: typeSelect.value, config: readConfigForm(configBox) };
    if (datasetSelect.value) body.dataset_id = Number(datasetSelect.value);
    try {
      const r = await api.postJson("/api/jobs", body);
      location.hash = "#/jobs/" + r.id;
    } catch (err) {
      const placed = err instanceof ApiError && showFieldError(form, err.field, err.message);
      formError.textContent = placed ? "the server rejected " + err.field + " (see the field)" : err.message;
    }
  });
}

// ---------------------------------------------------------------------------- router
const routes = [
  [/^#?\/?$/, runsView],
  [/^#\/jobs\/?$/, runsView],
  [/^#\/jobs\/(\d+)$/, runView],
  [/^#\/datasets\/?$/, datasetsView],
  [/^#\/datasets\/(\d+)$/, datasetView],
  [/^#\/new$/, newJobView],
];

async function route() {
  view.close();
  view = new View();
  flash("");
  const hash = location.hash || "#/jobs";
  document.querySelectorAll("nav a").forEach((a) => a.classList.toggle("active", hash.startsWith(a.getAttribute("href"))));
  for (const [pattern, render] of routes) {
    const m = hash.match(pattern);
    if (!m) continue;
    try {
      await render(view, ...m.slice(1).map(Number));
    } catch (e) {
      console.error("page failed:", e);
      viewRoot.replaceChildren(h("div", { class: "error-box" }, e.message));
    }
    return;
  }
  viewRoot.replaceChildren(h("div", { class: "error-box" }, "no such page: " + hash));
}

// ---------------------------------------------------------------------- header parts
function setupToken() {
  const input = document.getElementById("token");
  input.value = getToken();
  input.addEventListener("change", () => setToken(input.value.trim()));
}

async function showHealth() {
  const el = document.getElementById("health");
  try {
    const [health, version] = await Promise.all([api.get("/api/health"), api.get("/api/version")]);
    el.textContent = `v${version.version} · ${health.busy_workers}/${health.workers} workers busy · ${health.queued} queued`;
    el.className = "health ok";
  } catch (e) {
    el.textContent = "server unreachable";
    el.className = "health down";
  }
  setTimeout(showHealth, 5000);
}

setupToken();
showHealth();
window.addEventListener("hashchange", route);
route();
