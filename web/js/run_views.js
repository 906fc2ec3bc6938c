// Type-specific parts of the run page. A view is
//   { title, render(container, job, ctx) }
// render() is called on every poll while the job is active and once when it ends; ctx.track(plot)
// hands a plot to the page so it is destroyed when the page goes away, ctx.final tells whether
// the job has ended. Planned views, on the same components:
//   penetration: ciDepthChart with measured (dataset) band, simulated samples and trend (/profile)
//   calibration: historyChart of objective vs evaluation (log), parameter table (/iterations)
//   shear:       historyChart of force vs displacement per normal load, Mohr-Coulomb line (/curves)
//   sweep:       one ciDepthChart per model, error table
import { api } from "./api.js";
import { historyChart } from "./charts.js";
import { h } from "./dom.js";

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

export const runViews = {
  settle: { title: "Settle history", render: settleView },
};
