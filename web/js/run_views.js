// Type-specific parts of the run page. A view is
//   { title, render(container, job, ctx) }
// render() is called on every poll while the job is active and once when it ends; ctx.track(plot)
// hands a plot to the page so it is destroyed when the page goes away, ctx.final tells whether
// the job has ended. Everything comes from the public API:
//   settle:      historyChart of the unbalanced-force ratio and kinetic energy (/curves)
//   penetration: ciDepthChart with the dataset's mean +- sd band, raw samples, binned CI and
//                trend (/profile when finished, /curves while running), and the binned table
//   calibration: objective against evaluation (log) with best so far, parameter traces, the
//                parameter table and the best profile against the field (/iterations, /profile)
//   shear:       shear force against displacement per normal load, peaks with the
//                Mohr-Coulomb line, c and phi (/curves, result)
//   sweep:       CI trend against area ratio per shape and height, the model table (/curves)
//   diagnosis:   the field against the calibrated model and the confirmed candidates, flagged
//                intervals shaded, the gap test, the flagged intervals and the candidate table (result)
import { api } from "./api.js";
import { ciDepthChart, historyChart, xyChart } from "./charts.js";
import { fmtNumber, h } from "./dom.js";

// The measured profile of a job's dataset, cut to the depths the job reached.
const datasetCache = new Map();
async function measuredProfile(job, maxDepth) {
  if (!job.dataset_id) return null;
  if (!datasetCache.has(job.dataset_id)) datasetCache.set(job.dataset_id, await api.get("/api/datasets/" + job.dataset_id));
  const p = datasetCache.get(job.dataset_id).profile;
  const keep = p.depth_m.map((z, k) => k).filter((k) => p.depth_m[k] > 0 && p.depth_m[k] <= maxDepth + 1e-9);
  return {
    depth_m: keep.map((k) => p.depth_m[k]),
    ci_mpa: keep.map((k) => p.ci_mpa[k]),
    sd_mpa: keep.map((k) => (p.sd_mpa ? p.sd_mpa[k] : 0)),
    label: "measured mean",
  };
}

function table(id, columns, rows) {
  return h("table", { class: "grid compact", id },
    h("thead", {}, h("tr", {}, columns.map((c) => h("th", {}, c)))),
    h("tbody", {}, rows.map((r) => h("tr", {}, r.map((v) => h("td", {}, typeof v === "number" ? fmtNumber(v) : v ?? "–"))))));
}

async function settleView(container, job, ctx) {
  const data = await api.get("/api/jobs/" + job.id + "/curves");
  const curve = (data.curves || []).find((c) => c.name === "settle");
  // The file exists (and may be empty) from the first step on; rows arrive as the solver flushes.
  if (!curve || !curve.columns.step || curve.columns.step.length === 0) {
    container.replaceChildren(h("p", { class: "muted" }, "no settle history written yet"));
    return;
  }
  const cols = curve.columns;
  const chart = h("div", { class: "chart", id: "settle-chart" });
  container.replaceChildren(
    h("p", { class: "muted" },
      "Mean unbalanced-force ratio (left, log) and kinetic energy (right, log) against the solver step; " +
      "settling stops when the ratio falls below settle.ratio_target."),
    chart);
  ctx.track(historyChart(chart, {
    x: cols.step,
    xLabel: "step",
    log: true,
    logRight: true,
    yLabel: "unbalanced ratio",
    yRightLabel: "kinetic energy (J)",
    series: [
      { label: "unbalanced ratio", values: cols.unbalanced_ratio },
      { label: "kinetic energy (J)", values: cols.kinetic_energy_j, axis: "right" },
    ],
  }));
}

async function penetrationView(container, job, ctx) {
  const depthMax = job.config.penetration.depth_m;
  const measured = await measuredProfile(job, depthMax);
  const chart = h("div", { class: "chart", id: "penetration-chart" });
  const intro = h("p", { class: "muted" },
    "Cone index (cone axial force / projected area) against depth, depth downwards: raw samples, binned means " +
    "and the OLS trend" + (measured ? ", with the measured mean ± one standard deviation." : "."));
  if (job.status === "succeeded") {
    const p = await api.get("/api/jobs/" + job.id + "/profile");
    const rows = p.depth_m.map((z, k) => {
      const row = [z, p.ci_mpa[k], p.trend_mpa[k]];
      if (p.field_mpa) {
        const f = p.field_mpa[k];
        row.push(f, p.field_sd_mpa[k], f ? (100 * (p.trend_mpa[k] - f)) / f : null);
      }
      return row;
    });
    const columns = ["depth (m)", "binned CI (MPa)", "trend (MPa)"];
    if (p.field_mpa) columns.push("field mean (MPa)", "field sd (MPa)", "trend error (%)");
    const r = job.result;
    const facts = h("p", { id: "penetration-facts" },
      `${r.n_particles} particles · porosity ${fmtNumber(r.porosity)} · area ratio ${fmtNumber(r.area_ratio)} · ` +
      `height ratio ${fmtNumber(r.height_ratio)} · ${fmtNumber(r.mean_tip_contacts)} particles on the cone (mean)` +
      (r.mare_pct !== undefined ? ` · eq. 9 error ${fmtNumber(r.mean_error_pct)} % · MARE ${fmtNumber(r.mare_pct)} %` : ""));
    container.replaceChildren(intro, facts, chart,
      h("details", { open: true }, h("summary", {}, "Binned profile"), table("penetration-table", columns, rows)));
    ctx.track(ciDepthChart(chart, {
      measured,
      samples: p.samples ? { ...p.samples, label: "simulated samples" } : undefined,
      simulated: [{ depth_m: p.depth_m, ci_mpa: p.ci_mpa, label: "simulated (binned)" }],
      trend: { depth_m: p.depth_m, ci_mpa: p.trend_mpa, label: "simulated trend" },
    }));
    return;
  }
  // Running: the raw samples written so far.
  const data = await api.get("/api/jobs/" + job.id + "/curves");
  const curve = (data.curves || []).find((c) => c.name === "profile");
  const cols = curve && curve.columns;
  if (!cols || !cols.depth_m || cols.depth_m.length === 0) {
    container.replaceChildren(intro, h("p", { class: "muted" },
      job.status === "running" ? "preparing the sample; the profile appears when the cone moves" : "no profile"));
    if (measured) {
      container.append(chart);
      ctx.track(ciDepthChart(chart, { measured }));
    }
    return;
  }
  container.replaceChildren(intro, chart);
  ctx.track(ciDepthChart(chart, { measured, samples: { depth_m: cols.depth_m, ci_mpa: cols.ci_mpa, label: "simulated samples" } }));
}

async function calibrationView(container, job, ctx) {
  const data = await api.get("/api/jobs/" + job.id + "/iterations");
  const items = data.items || [];
  if (items.length === 0) {
    container.replaceChildren(h("p", { class: "muted" },
      job.status === "running" ? "preparing packings; evaluations appear as they finish" : "no evaluations stored"));
    return;
  }
  const ids = Object.keys(items[0].parameters);
  let best = Infinity;
  const bestSoFar = items.map((it) => (best = it.objective !== null && it.objective < best ? it.objective : best))
    .map((v) => (Number.isFinite(v) ? v : null));
  const x = items.map((it) => it.eval_index);
  const objChart = h("div", { class: "chart", id: "objective-chart" });
  const paramChart = h("div", { class: "chart", id: "parameter-chart" });
  const profileChart = h("div", { class: "chart", id: "calibration-profile-chart" });
  const bestItem = items.reduce((a, b) => (b.objective !== null && (a === null || b.objective < a.objective) ? b : a), null);
  const paramRows = ids.map((id) => [id, bestItem ? bestItem.parameters[id] : null,
    Math.min(...items.map((it) => it.parameters[id])), Math.max(...items.map((it) => it.parameters[id]))]);
  const r = job.result || {};
  const replicate = r.replicates && r.replicates.objective_mean !== undefined
    ? ` · replicate seeds: objective ${fmtNumber(r.replicates.objective_mean)} ± ${fmtNumber(r.replicates.objective_sd)}` : "";
  container.replaceChildren(
    h("p", { id: "calibration-facts" }, `${items.length} evaluations stored · best objective ` +
      fmtNumber(bestItem ? bestItem.objective : null) +
      (bestItem && bestItem.metrics && bestItem.metrics.mare_binned_pct !== undefined
        ? ` · MARE ${fmtNumber(bestItem.metrics.mare_binned_pct)} %` : "") + replicate),
    h("h4", {}, "Objective against evaluation (log)"), objChart,
    h("h4", {}, "Parameter traces (each divided by its best value)"), paramChart,
    h("h4", {}, "Best parameters"),
    table("parameter-table", ["parameter", "best", "lowest tried", "highest tried"], paramRows),
    h("h4", {}, "Best profile against the field"), profileChart);
  ctx.track(historyChart(objChart, {
    x, xLabel: "evaluation", log: true, yLabel: "objective",
    series: [{ label: "objective", values: items.map((it) => it.objective) }, { label: "best so far", values: bestSoFar }],
  }));
  ctx.track(historyChart(paramChart, {
    x, xLabel: "evaluation", log: true, yLabel: "value / best",
    series: ids.map((id) => ({ label: id, values: items.map((it) => (bestItem ? it.parameters[id] / bestItem.parameters[id] : null)) })),
  }));
  const sim = bestItem && bestItem.simulated_profile;
  const depthMax = job.config.penetration.depth_m;
  const measured = await measuredProfile(job, depthMax);
  const simulated = [];
  if (sim && sim.depth_m) simulated.push({ depth_m: sim.depth_m, ci_mpa: sim.ci_mpa, label: "best (binned)" });
  ctx.track(ciDepthChart(profileChart, {
    measured,
    simulated,
    trend: sim && sim.trend_mpa ? { depth_m: sim.depth_m, ci_mpa: sim.trend_mpa, label: "best trend" } : undefined,
  }));
}

async function shearView(container, job, ctx) {
  const data = await api.get("/api/jobs/" + job.id + "/curves");
  const curve = (data.curves || []).find((c) => c.name === "curves");
  if (!curve) {
    container.replaceChildren(h("p", { class: "muted" }, job.status === "running" ? "preparing the specimen" : "no curves"));
    return;
  }
  const cols = curve.columns;
  const tags = Object.keys(cols).filter((k) => k.startsWith("displacement_m_")).map((k) => k.slice("displacement_m_".length));
  const series = tags.map((t) => {
    const keep = cols["displacement_m_" + t].map((v, k) => k).filter((k) => cols["displacement_m_" + t][k] !== null);
    return { x: keep.map((k) => cols["displacement_m_" + t][k] * 1000), y: keep.map((k) => cols["shear_force_n_" + t][k]),
             label: "N = " + t.replace("N", " N") };
  });
  const curveChart = h("div", { class: "chart", id: "shear-chart" });
  const parts = [h("h4", {}, "Shear force against displacement"), curveChart];
  const r = job.result;
  let mc = null;
  if (job.status === "succeeded" && r && r.peaks && r.peaks.length) {
    mc = h("div", { class: "chart", id: "mohr-coulomb-chart" });
    parts.push(h("h4", {}, "Peak shear stress against normal stress, Mohr-Coulomb fit"), mc,
      h("p", { id: "shear-facts" }, `c = ${fmtNumber(r.cohesion_kpa)} kPa · φ = ${fmtNumber(r.friction_deg)}° · ` +
        `R² = ${fmtNumber(r.r2)} · ${r.n_particles} particles, ${r.n_bonds} bonds`));
  }
  container.replaceChildren(...parts);
  ctx.track(xyChart(curveChart, { series, xLabel: "displacement (mm)", yLabel: "shear force (N)" }));
  if (mc) {
    const area = r.box_area_m2;
    const sigma = r.peaks.map((p) => p.normal_n / area / 1000);  // the fit uses the servo targets
    const tau = r.peaks.map((p) => p.peak_shear_n / area / 1000);
    const lo = Math.min(0, ...sigma), hi = Math.max(...sigma) * 1.1;
    const tanPhi = Math.tan((r.friction_deg * Math.PI) / 180);
    ctx.track(xyChart(mc, {
      xLabel: "normal stress (kPa)", yLabel: "shear stress (kPa)",
      series: [
        { x: sigma, y: tau, label: "peaks", points: true },
        { x: [lo, hi], y: [r.cohesion_kpa + tanPhi * lo, r.cohesion_kpa + tanPhi * hi], label: "τ = c + σ tan φ", dash: true },
      ],
    }));
  }
}

async function sweepView(container, job, ctx) {
  const data = await api.get("/api/jobs/" + job.id + "/curves");
  const curve = (data.curves || []).find((c) => c.name === "sweep");
  if (!curve || !curve.columns.area_ratio || curve.columns.area_ratio.length === 0) {
    container.replaceChildren(h("p", { class: "muted" }, job.status === "running"
      ? "models are running; sweep.csv is written when all have finished (progress above)" : "no sweep table"));
    return;
  }
  const c = curve.columns;
  const n = c.area_ratio.length;
  // The deepest depth every model reached: the paper compares CI at 0.15 m.
  const depthKey = ["ci_trend_015_mpa", "ci_trend_010_mpa", "ci_trend_005_mpa"].find((k) => c[k] && c[k].every((v) => v !== null));
  const groups = new Map();
  // The shape is text, which the CSV columns carry as null: it comes from the result rows.
  const rows = ((job.result && job.result.models) || []).slice(0, n);
  rows.forEach((m, k) => {
    const label = m.shape + ", H = " + fmtNumber(m.height_m) + " m";
    if (!groups.has(label)) groups.set(label, { x: [], y: [], label, points: false });
    const g = groups.get(label);
    g.x.push(c.area_ratio[k]);
    g.y.push(depthKey ? c[depthKey][k] : null);
  });
  for (const g of groups.values()) {
    const order = g.x.map((v, k) => k).sort((a, b) => g.x[a] - g.x[b]);
    g.x = order.map((k) => g.x[k]);
    g.y = order.map((k) => g.y[k]);
  }
  const chart = h("div", { class: "chart", id: "sweep-chart" });
  const depthText = { ci_trend_015_mpa: "0.15 m", ci_trend_010_mpa: "0.10 m", ci_trend_005_mpa: "0.05 m" }[depthKey] || "";
  container.replaceChildren(
    h("p", { class: "muted" }, "CI trend at " + (depthText || "depth") + " against the area ratio, one line per shape and height."),
    chart,
    table("sweep-table", ["shape", "area ratio", "height (m)", "height ratio", "particles", "porosity", "CI 0.05 m", "CI 0.10 m",
                          "CI 0.15 m", "tip contacts", "MARE (%)", "wall (s)"],
      rows.map((m, k) => [m.shape, c.area_ratio[k], c.height_m[k], c.height_ratio[k], c.n_particles[k], c.porosity[k],
        c.ci_trend_005_mpa[k], c.ci_trend_010_mpa[k], c.ci_trend_015_mpa[k], c.mean_tip_contacts[k], c.mare_pct[k], c.wall_s[k]])));
  ctx.track(xyChart(chart, { series: Array.from(groups.values()), xLabel: "area ratio", yLabel: "cone index (MPa)" }));
}

async function diagnosisView(container, job, ctx) {
  const r = job.result;
  if (job.status !== "succeeded" || !r) {
    container.replaceChildren(h("p", { class: "muted" }, job.status === "running"
      ? "calibrating the base model, then screening and confirming the candidate effects (progress above)" : "no report"));
    return;
  }
  const p = r.profile;
  const depth = p.map((row) => row.depth_m);
  const v = r.verdict;
  const verdictText = v.kind === "effect" ? "the gap is explained by " + v.effect
    : v.kind === "class" ? "one of " + v.effects.join(", ") + " (this profile cannot tell them apart)"
    : "no effect: " + (v.reason || "no significant gap");
  const g = r.gap_test;
  const chart = h("div", { class: "chart", id: "diagnosis-chart" });
  const simulated = [{ depth_m: depth, ci_mpa: p.map((row) => row.sim_mpa), label: "calibrated base model" }];
  for (const c of r.candidates)
    if (c.confirmed && c.simulated_mpa) simulated.push({ depth_m: depth, ci_mpa: c.simulated_mpa, label: "with " + c.effect });
  // The flagged intervals shaded, half a depth step beyond their end depths (red: the field
  // below the model, blue: above).
  const step = depth.length > 1 ? depth[1] - depth[0] : 0.01;
  const shade = r.flagged_intervals.map((f) => ({ top_m: f.top_m - step / 2, bottom_m: f.bottom_m + step / 2,
    color: f.sign > 0 ? "rgba(31,111,178,0.12)" : "rgba(210,86,30,0.14)" }));
  container.replaceChildren(
    h("p", { id: "diagnosis-verdict", class: "verdict" }, "Verdict: " + verdictText),
    h("p", { class: "muted" }, `gap test: whitened chi-square ${fmtNumber(g.q_whitened)} on ${g.dof} degrees of freedom` +
      (g.dof_smooth ? ` (p = ${fmtNumber(g.p_omnibus)}), smooth part ${fmtNumber(g.q_smooth)} on ${g.dof_smooth} ` +
        `(p = ${fmtNumber(g.p_smooth)}), combined` : "") +
      ` p = ${fmtNumber(g.p_value)} (${g.significant ? "significant" : "within the noise"} at ${g.alpha}` +
      // F tests where the model's spread is estimated from the replicates (docs/diagnosis.md, step 3)
      (typeof g.noise_dof === "number" ? `; F tests, noise estimated with ${fmtNumber(g.noise_dof)} dof` : "") + "); " +
      `neighbouring depths correlated with rho = ${fmtNumber(g.rho)}` +
      (g.field_rho_source ? ` (field ${fmtNumber(g.field_rho)}, ${g.field_rho_source}; replicates ${fmtNumber(g.replicate_rho)})` : "")),
    chart,
    h("h4", {}, "Flagged intervals"),
    r.flagged_intervals.length
      ? table("flagged-table", ["top (m)", "bottom (m)", "field vs model", "size (MPa)", "size (%)", "depths"],
          r.flagged_intervals.map((f) => [f.top_m, f.bottom_m, f.sign > 0 ? "above" : "below", f.size_mpa, f.size_pct, f.depths]))
      : h("p", { class: "muted" }, "none"),
    h("h4", {}, "Candidates"),
    table("candidate-table", ["effect", "screen rank", "confirmed", "parameters", "shrink (%)", "MARE after (%)",
                              "gap explained", "ΔBIC", "held-out error (base)", "ΔBIC, fresh packings", "counts",
                              "like the base"],
      r.candidates.map((c) => [c.effect, c.screen_rank, c.confirmed ? "yes" : "no",
        Object.entries(c.params || {}).map(([k, x]) => k + " = " + fmtNumber(x)).join(", ") || "–",
        c.shrink_pct, c.mare_after_pct, c.explained_fraction, c.delta_bic,
        c.held_out_error !== undefined ? fmtNumber(c.held_out_error) + " (" + fmtNumber(c.held_out_error_base) + ")"
                                       : fmtNumber(c.screen.held_out_error),
        c.fresh ? fmtNumber(c.fresh.delta_bic) + (c.fresh.stays_ahead ? " (stays ahead)" : " (falls behind)") : "–",
        c.counts ? "yes" : "no", c.absorbed_by_base ? "indistinguishable" : ""])));
  ctx.track(ciDepthChart(chart, {
    measured: { depth_m: depth, ci_mpa: p.map((row) => row.field_mpa), sd_mpa: p.map((row) => row.field_sd_mpa), label: "measured mean" },
    simulated,
    shade,
  }));
}

export const runViews = {
  settle: { title: "Settle history", render: settleView },
  penetration: { title: "Cone index profile", render: penetrationView },
  calibration: { title: "Calibration", render: calibrationView },
  shear: { title: "Direct shear", render: shearView },
  sweep: { title: "Geometry sweep", render: sweepView },
  diagnosis: { title: "Gap diagnosis", render: diagnosisView },
};
