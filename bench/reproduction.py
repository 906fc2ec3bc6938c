#!/usr/bin/env python3
"""The paper's five geometry findings from sweep output folders (docs/reproduction.md).

    bench/reproduction.py SWEEP_DIR [SWEEP_DIR ...]

Each SWEEP_DIR is the --out folder of one `conedem sweep` run; models of several runs that
differ only in the seed are paired to give the seed-to-seed spread. Reads each model's
summary.json (binned CI and trend, tip contacts, steps, wall time) and profile.csv (raw
samples, for the fluctuation about the trend) and prints markdown tables.
"""
import csv
import json
import math
import os
import statistics
import sys


def load_models(dirs):
    models = []
    for d in dirs:
        seed = json.load(open(os.path.join(d, "models", sorted(os.listdir(os.path.join(d, "models")))[0],
                                           "summary.json")))["config"]["seed"]
        for name in sorted(os.listdir(os.path.join(d, "models"))):
            path = os.path.join(d, "models", name)
            if not os.path.isfile(os.path.join(path, "summary.json")):
                continue
            s = json.load(open(os.path.join(path, "summary.json")))
            c = s["config"]["container"]
            with open(os.path.join(path, "profile.csv")) as f:
                rows = [r for r in csv.DictReader(f)]
            models.append({
                "name": name, "dir": d, "seed": s["config"]["seed"], "shape": c["shape"],
                "height_m": c["height_m"], "area_ratio": round(s["area_ratio"], 3),
                "height_ratio": s["height_ratio"], "n": s["n_particles"], "porosity": s["porosity"],
                "depths": [b["depth_m"] for b in s["binned"]],
                "trend": [b["trend_mpa"] for b in s["binned"]],
                "binned": [b["ci_mpa"] for b in s["binned"]],
                "coeffs": s["trend_coeffs"],
                "tip_mean": s["mean_tip_contacts"], "tip_max": s["max_tip_contacts"],
                "steps": s["steps"], "wall_s": s["wall_s"],
                "raw_depth": [float(r["depth_m"]) for r in rows],
                "raw_ci": [float(r["ci_mpa"]) for r in rows],
                "raw_tip": [float(r["n_tip_contacts"]) for r in rows],
            })
    return models


def fmt(x, nd=3):
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else ("%.*f" % (nd, x))


def fluctuation(m, windows):
    """sd of the raw CI about the model's trend line within each depth window."""
    out = []
    for lo, hi in windows:
        res = [ci - sum(c * z ** k for k, c in enumerate(m["coeffs"]))
               for z, ci in zip(m["raw_depth"], m["raw_ci"]) if lo < z <= hi]
        out.append(statistics.pstdev(res) if len(res) > 2 else float("nan"))
    return out


def main(dirs):
    models = load_models(dirs)
    if not models:
        sys.exit("no finished models in " + ", ".join(dirs))
    depths = models[0]["depths"]
    deep = len(depths) - 1
    print("## Models (%d runs)\n" % len(models))
    print("| model | seed | particles | porosity | area ratio | height ratio | CI trend at %s m (MPa) | "
          "tip contacts mean / max | steps | wall (s) |" % " / ".join("%.3g" % z for z in depths))
    print("|---|---|---|---|---|---|---|---|---|---|")
    for m in models:
        print("| %s | %d | %d | %.3f | %.3g | %.2f | %s | %.1f / %d | %d | %.0f |" % (
            m["name"], m["seed"], m["n"], m["porosity"], m["area_ratio"], m["height_ratio"],
            " / ".join(fmt(t) for t in m["trend"]), m["tip_mean"], m["tip_max"], m["steps"], m["wall_s"]))

    # Seed-to-seed spread: models present with more than one seed.
    by_name = {}
    for m in models:
        by_name.setdefault(m["name"], []).append(m)
    diffs = []
    for name, ms in by_name.items():
        if len(ms) >= 2:
            vals = [x["trend"][deep] for x in ms]
            diffs.append(statistics.stdev(vals) / statistics.mean(vals))
    seed_cv = statistics.mean(diffs) if diffs else float("nan")
    print("\nSeed-to-seed spread of the CI trend at %.3g m: mean coefficient of variation %.1f %% over %d models "
          "with two or more seeds.\n" % (depths[deep], 100 * seed_cv, len(diffs)))

    def mean_over_seeds(shape, ar, h):
        ms = [m for m in models if m["shape"] == shape and abs(m["area_ratio"] - ar) < 1e-6 and abs(m["height_m"] - h) < 1e-9]
        if not ms:
            return None
        return [statistics.mean(m["trend"][k] for m in ms) for k in range(len(depths))], len(ms)

    heights = sorted({m["height_m"] for m in models})
    ars = sorted({m["area_ratio"] for m in models})
    shapes = sorted({m["shape"] for m in models})
    # (1) area ratio and (2) shape, at the height that has the full grid.
    h_grid = max(heights, key=lambda h: len({(m["shape"], m["area_ratio"]) for m in models if m["height_m"] == h}))
    print("## (1) area ratio and (2) shape, height %.3g m: seed-mean CI trend (MPa)\n" % h_grid)
    print("| area ratio | " + " | ".join("%s at %s m" % (s, "/".join("%.3g" % z for z in depths)) for s in shapes) +
          " | cylinder / box at %.3g m |" % depths[deep])
    print("|---|" + "---|" * (len(shapes) + 1))
    for ar in ars:
        cells = []
        at_deep = {}
        for shape in shapes:
            r = mean_over_seeds(shape, ar, h_grid)
            if r is None:
                cells.append("–")
                continue
            at_deep[shape] = r[0][deep]
            cells.append(" / ".join(fmt(v) for v in r[0]) + " (%d seeds)" % r[1])
        ratio = at_deep["cylinder"] / at_deep["box"] if "cylinder" in at_deep and "box" in at_deep else None
        print("| %g | %s | %s |" % (ar, " | ".join(cells), fmt(ratio, 2)))
    for shape in shapes:
        pts = [(ar, mean_over_seeds(shape, ar, h_grid)) for ar in ars]
        pts = [(ar, r[0][deep]) for ar, r in pts if r]
        if len(pts) >= 2:
            x = [math.log(a) for a, _ in pts]
            y = [v for _, v in pts]
            mx, my = statistics.mean(x), statistics.mean(y)
            slope = sum((a - mx) * (b - my) for a, b in zip(x, y)) / sum((a - mx) ** 2 for a in x)
            print("\n%s: CI at %.3g m from area ratio %g to %g: %s -> %s MPa (%+.0f %%), slope %.3f MPa per ln(area ratio)"
                  % (shape, depths[deep], pts[0][0], pts[-1][0], fmt(pts[0][1]), fmt(pts[-1][1]),
                     100 * (pts[-1][1] / pts[0][1] - 1), slope))
    # Shape pairs per seed.
    ratios = []
    for m in models:
        if m["shape"] != "cylinder":
            continue
        for b in models:
            if b["shape"] == "box" and b["seed"] == m["seed"] and abs(b["area_ratio"] - m["area_ratio"]) < 1e-6 \
                    and abs(b["height_m"] - m["height_m"]) < 1e-9:
                ratios.append((m["area_ratio"], m["seed"], statistics.mean(m["trend"]) / statistics.mean(b["trend"])))
    if ratios:
        print("\nCylinder / box, mean trend over the depths, per seed: " +
              ", ".join("AR %g seed %d: %.2f" % r for r in ratios) +
              "; %d of %d below 1" % (sum(1 for r in ratios if r[2] < 1), len(ratios)))

    # (3) height ratio.
    print("\n## (3) height ratio\n")
    for shape in shapes:
        for ar in ars:
            rows = [(h, mean_over_seeds(shape, ar, h)) for h in heights]
            rows = [(h, r) for h, r in rows if r]
            if len(rows) < 3:
                continue
            print("| height (m) | height ratio | CI trend at %s m (MPa) | seeds |" % " / ".join("%.3g" % z for z in depths))
            print("|---|---|---|---|")
            for h, r in rows:
                hr = h / models[0]["depths"][-1]
                print("| %.3g | %.2f | %s | %d |" % (h, hr, " / ".join(fmt(v) for v in r[0]), r[1]))
            vals = [r[0][deep] for _, r in rows]
            print("\n%s, area ratio %g: CI at %.3g m over the heights %.3f-%.3f MPa, coefficient of variation %.1f %% "
                  "(seed-to-seed %.1f %%)\n" % (shape, ar, depths[deep], min(vals), max(vals),
                                                  100 * statistics.pstdev(vals) / statistics.mean(vals), 100 * seed_cv))

    # (4) tip contacts, (5) fluctuation with depth.
    print("## (4) particles touching the cone\n")
    embedded = []
    for m in models:
        embedded += [t for z, t in zip(m["raw_depth"], m["raw_tip"]) if z > 0.0138]
    print("Over all models, samples with the cone fully embedded (tip deeper than the cone height, 13.8 mm): "
          "mean %.1f, median %.0f, 90th percentile %.0f, max %.0f particles on the cone.\n" % (
              statistics.mean(embedded), statistics.median(embedded),
              sorted(embedded)[int(0.9 * (len(embedded) - 1))], max(embedded)))
    print("## (5) fluctuation about the trend against depth\n")
    top = models[0]["depths"][-1]
    windows = [(0.0, top / 3), (top / 3, 2 * top / 3), (2 * top / 3, top)]
    fl = [fluctuation(m, windows) for m in models]
    means = [statistics.mean(f[k] for f in fl if not math.isnan(f[k])) for k in range(3)]
    grows = sum(1 for f in fl if f[2] > f[0])
    print("sd of the raw CI about each model's trend, depth windows %s m: mean over models %s MPa; "
          "deepest window above the shallowest in %d of %d models.\n" % (
              ", ".join("%.3g-%.3g" % w for w in windows), " / ".join(fmt(v) for v in means), grows, len(fl)))


if __name__ == "__main__":
    main(sys.argv[1:])
