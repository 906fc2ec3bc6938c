// Plot components on the vendored uPlot (web/vendor/uplot). Each takes plain arrays and a
// container element, and returns the uPlot instance so a caller can update or destroy it.
//
// Components:
//   ciDepthChart   cone index against depth, depth downwards: a measured mean with its
//                  +-sd band, optional simulated profiles, raw samples and a trend line
//                  (dataset pages now; penetration and calibration runs later).
//   historyChart   one or more series against a step/evaluation axis, optionally log-scaled
//                  (settle history; calibration objective against evaluation).
//   xyChart        several (x, y) series on their own grids (shear curves, sweep results).

/* global uPlot */

const COLORS = ["#1f6fb2", "#d2561e", "#2b8a3e", "#7b3fa0", "#b8860b", "#008b8b"];

// Tick labels that stay readable over many decades (uPlot's default rounds 1e-5 to "0").
function tickLabel(v) {
  if (v === null || v === undefined) return "";
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-3 || a >= 1e5)) return v.toExponential(0);
  return String(Number(v.toPrecision(6)));
}
const tickValues = (u, splits) => splits.map(tickLabel);

function sizeOf(el, height) {
  return { width: Math.max(320, Math.floor(el.clientWidth || 640)), height };
}

// Keeps a chart as wide as its container.
function followWidth(el, plot, height) {
  const observer = new ResizeObserver(() => plot.setSize(sizeOf(el, height)));
  observer.observe(el);
  const destroy = plot.destroy.bind(plot);
  plot.destroy = () => {
    observer.disconnect();
    destroy();
  };
  return plot;
}

// Puts series given on their own depth grids onto one sorted grid (uPlot wants aligned
// data); a series has null where it has no value.
function alignOnDepth(seriesList) {
  const depths = new Set();
  for (const s of seriesList) for (const d of s.depth) depths.add(d);
  const grid = Array.from(depths).sort((a, b) => a - b);
  const index = new Map(grid.map((d, k) => [d, k]));
  const columns = seriesList.map((s) => {
    const col = new Array(grid.length).fill(null);
    s.depth.forEach((d, k) => {
      col[index.get(d)] = s.value[k];
    });
    return col;
  });
  return [grid, ...columns];
}

/**
 * Cone index (MPa) against depth (m), depth increasing downwards as penetrometer plots are read.
 * options: {
 *   measured:  {depth_m, ci_mpa, sd_mpa, label}        mean line with a +-sd band
 *   simulated: [{depth_m, ci_mpa, label}]              lines (binned simulated profiles)
 *   samples:   {depth_m, ci_mpa, label}                raw simulated samples, points only
 *   trend:     {depth_m, ci_mpa, label}                OLS trend line, dashed
 *   shade:     [{top_m, bottom_m, color}]              depth intervals shaded across the plot
 *   height:    pixels (default 420)
 * }
 */
export function ciDepthChart(el, options) {
  const height = options.height || 420;
  const parts = [];  // {depth, value, series-config}
  const bands = [];
  if (options.measured) {
    const m = options.measured;
    const sd = m.sd_mpa || m.ci_mpa.map(() => 0);
    const base = parts.length + 1;
    parts.push({ depth: m.depth_m, value: m.ci_mpa,
                 series: { label: m.label || "measured mean", stroke: COLORS[0], width: 2 } });
    parts.push({ depth: m.depth_m, value: m.ci_mpa.map((v, k) => v + sd[k]),
                 series: { label: "mean + sd", stroke: "rgba(31,111,178,0.35)", width: 1 } });
    parts.push({ depth: m.depth_m, value: m.ci_mpa.map((v, k) => Math.max(0, v - sd[k])),
                 series: { label: "mean - sd", stroke: "rgba(31,111,178,0.35)", width: 1 } });
    bands.push({ series: [base + 1, base + 2], fill: "rgba(31,111,178,0.15)" });
  }
  (options.simulated || []).forEach((s, k) => {
    parts.push({ depth: s.depth_m, value: s.ci_mpa,
                 series: { label: s.label || "simulated", stroke: COLORS[(k + 1) % COLORS.length], width: 2 } });
  });
  if (options.samples) {
    parts.push({ depth: options.samples.depth_m, value: options.samples.ci_mpa,
                 series: { label: options.samples.label || "samples", stroke: "rgba(210,86,30,0.6)",
                           paths: () => null, points: { show: true, size: 3, fill: "rgba(210,86,30,0.6)" } } });
  }
  if (options.trend) {
    parts.push({ depth: options.trend.depth_m, value: options.trend.ci_mpa,
                 series: { label: options.trend.label || "trend", stroke: "#333", width: 1.5, dash: [6, 4] } });
  }
  const data = alignOnDepth(parts.map((p) => ({ depth: p.depth, value: p.value })));
  const opts = {
    ...sizeOf(el, height),
    // The independent variable (depth) runs on a vertical scale, increasing downwards.
    scales: { x: { time: false, ori: 1, dir: -1 }, y: { ori: 0, dir: 1 } },
    axes: [
      { scale: "x", side: 3, label: "depth (m)", labelSize: 20, size: 60 },
      { scale: "y", side: 0, label: "cone index (MPa)", labelSize: 20 },
    ],
    series: [{ label: "depth (m)" }, ...parts.map((p) => ({ spanGaps: true, ...p.series }))],
    bands,
    legend: { live: true },
    cursor: { drag: { x: false, y: false } },
  };
  if (options.shade && options.shade.length) {
    // Bands across the plot between two depths (the depth scale is the vertical one).
    opts.hooks = { drawClear: [(u) => {
      const ctx = u.ctx;
      ctx.save();
      for (const band of options.shade) {
        const y0 = u.valToPos(band.top_m, "x", true), y1 = u.valToPos(band.bottom_m, "x", true);
        ctx.fillStyle = band.color || "rgba(210,86,30,0.12)";
        ctx.fillRect(u.bbox.left, Math.min(y0, y1), u.bbox.width, Math.max(2, Math.abs(y1 - y0)));
      }
      ctx.restore();
    }] };
  }
  el.innerHTML = "";
  return followWidth(el, new uPlot(opts, data, el), height);
}

/**
 * Series against a common x (steps, evaluations).
 * options: { x: [..], xLabel, series: [{label, values, axis: "left"|"right"}], log: bool,
 *            logRight: bool, yLabel, yRightLabel, height }
 * Non-positive values are dropped on log axes (log of 0 is undefined).
 */
export function historyChart(el, options) {
  const height = options.height || 320;
  const hasRight = options.series.some((s) => s.axis === "right");
  const clean = (values, log) => values.map((v) => (v === null || (log && !(v > 0)) ? null : v));
  const data = [options.x];
  const series = [{ label: options.xLabel || "x" }];
  options.series.forEach((s, k) => {
    const right = s.axis === "right";
    data.push(clean(s.values, right ? options.logRight : options.log));
    series.push({ label: s.label, stroke: COLORS[k % COLORS.length], width: 1.5, scale: right ? "y2" : "y",
                  spanGaps: true });
  });
  const scales = { x: { time: false }, y: { distr: options.log ? 3 : 1 } };
  const axes = [
    { scale: "x", label: options.xLabel || "x", labelSize: 20 },
    { scale: "y", label: options.yLabel || "", labelSize: 20, size: 70, values: tickValues },
  ];
  if (hasRight) {
    scales.y2 = { distr: options.logRight ? 3 : 1 };
    axes.push({ scale: "y2", side: 1, label: options.yRightLabel || "", labelSize: 20, size: 70,
                grid: { show: false }, values: tickValues });
  }
  const opts = { ...sizeOf(el, height), scales, axes, series, legend: { live: true } };
  el.innerHTML = "";
  return followWidth(el, new uPlot(opts, data, el), height);
}

/**
 * Several (x, y) series on their own x grids, put on one sorted grid (shear curves of each
 * load, CI against area ratio per shape and height, the Mohr-Coulomb line through the peaks).
 * options: { series: [{x, y, label, points: bool (markers only), dash: bool}], xLabel, yLabel,
 *            logY: bool, height }
 */
export function xyChart(el, options) {
  const height = options.height || 340;
  const data = alignOnDepth(options.series.map((s) => ({ depth: s.x, value: s.y })));
  const series = [{ label: options.xLabel || "x" }];
  options.series.forEach((s, k) => {
    const color = s.color || COLORS[k % COLORS.length];
    const cfg = { label: s.label, stroke: color, width: 1.5, spanGaps: true };
    if (s.points) Object.assign(cfg, { paths: () => null, points: { show: true, size: 7, fill: color } });
    if (s.dash) cfg.dash = [6, 4];
    series.push(cfg);
  });
  const opts = {
    ...sizeOf(el, height),
    scales: { x: { time: false }, y: { distr: options.logY ? 3 : 1 } },
    axes: [
      { scale: "x", label: options.xLabel || "x", labelSize: 20, values: tickValues },
      { scale: "y", label: options.yLabel || "", labelSize: 20, size: 70, values: tickValues },
    ],
    series,
    legend: { live: true },
  };
  el.innerHTML = "";
  return followWidth(el, new uPlot(opts, data, el), height);
}
