#!/usr/bin/env python3
"""Identifiability of bond parameters from a cone-index profile (docs/calibration.md, 9.1).

Runs `conedem penetrate` on a small two-layer model at the true parameters and with each
parameter stepped down and up (central differences in ln p), on S packing seeds each, and
estimates from the binned profiles:

  * the sensitivity columns J_k = d CI(z_k) / d ln p (seed means, MPa per unit ln p);
  * the seed-to-seed spread s_k of CI(z_k) (pooled over all cases);
  * the linearised standard errors of ln p for a fit of all parameters together to a target
    averaged over S_fit packings: Cov = (J^T W J)^-1 with W = diag(S_fit / s_k^2), and the
    correlations between the parameters.

A standard error of 0.1 in ln p means a fit recovers p to about 10 % (one sigma). The
finite differences are themselves noisy (their seed means carry s_k / sqrt(S)), so the output
is an order-of-magnitude estimate of the packings a recovery needs, not a precise figure.

usage: bench/identifiability.py [--conedem BIN] [--seeds S] [--out DIR] [--depth M]
"""
import argparse
import copy
import csv
import json
import math
import os
import subprocess
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# The calibration tests' tiny model: top 0.015 m weak bonds (shared with tests/unit/test_calibration.cpp).
MODEL_FILE = os.path.join(REPO, "examples", "tiny_two_layer_model.json")

# parameter -> (factor of the step, how to apply a factor f to the model)
def scale_strength(layer):
    def apply(m, f):
        m["layers"][layer]["bond_tensile_strength_pa"] *= f
        m["layers"][layer]["bond_shear_strength_pa"] *= f
    return apply


def scale_stiffness(m, f):
    for layer in m["layers"]:
        layer["bond_kn_pa_m"] *= f
        layer["bond_ks_pa_m"] *= f


PARAMETERS = [
    ("bond_strength[0]", 1.5, scale_strength(0)),
    ("bond_strength[1]", 1.2, scale_strength(1)),
    ("bond_stiffness", 2.0, scale_stiffness),
]


def run_case(conedem, out, name, model, seed):
    folder = os.path.join(out, f"{name}_seed{seed}")
    binned = os.path.join(folder, "profile_binned.csv")
    if not os.path.exists(binned):
        os.makedirs(folder, exist_ok=True)
        config = copy.deepcopy(model)
        config["seed"] = seed
        with open(os.path.join(folder, "config.json"), "w") as f:
            json.dump(config, f)
        subprocess.run([conedem, "penetrate", "--config", os.path.join(folder, "config.json"), "--out", folder,
                        "--cache", os.path.join(out, "sample_cache"), "--quiet"], check=True,
                       stdout=subprocess.DEVNULL)
    with open(binned) as f:
        rows = list(csv.DictReader(f))
    return [float(r["depth_m"]) for r in rows], [float(r["ci_mpa"]) for r in rows]


def solve_inverse(a):
    """Inverse of a small symmetric positive matrix (Gauss-Jordan)."""
    n = len(a)
    m = [row[:] + [1.0 if i == j else 0.0 for j in range(n)] for i, row in enumerate(a)]
    for c in range(n):
        p = max(range(c, n), key=lambda r: abs(m[r][c]))
        m[c], m[p] = m[p], m[c]
        piv = m[c][c]
        m[c] = [v / piv for v in m[c]]
        for r in range(n):
            if r != c:
                f = m[r][c]
                m[r] = [v - f * w for v, w in zip(m[r], m[c])]
    return [row[n:] for row in m]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--conedem", default=os.path.join(REPO, "build", "conedem"))
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--out", default=os.path.join(REPO, "out", "identifiability"))
    ap.add_argument("--depth", type=float, default=0.04)
    args = ap.parse_args()
    if args.seeds < 2:
        sys.exit("--seeds must be >= 2 (the spread needs two packings)")
    with open(MODEL_FILE) as f:
        model = json.load(f)
    model["penetration"]["depth_m"] = args.depth
    seeds = list(range(1, args.seeds + 1))

    cases = {"truth": model}
    for name, step, apply in PARAMETERS:
        for sign, f in (("down", 1.0 / step), ("up", step)):
            m = copy.deepcopy(model)
            apply(m, f)
            cases[f"{name}_{sign}"] = m
    profiles = {}
    depths = None
    for case, m in cases.items():
        profiles[case] = []
        for s in seeds:
            depths, ci = run_case(args.conedem, args.out, case.replace("[", "").replace("]", ""), m, s)
            profiles[case].append(ci)
            print(f"  ran {case} seed {s}", file=sys.stderr)
    n = len(depths)

    def mean(rows):
        return [sum(r[k] for r in rows) / len(rows) for k in range(n)]

    def variance(rows):
        mu = mean(rows)
        return [sum((r[k] - mu[k]) ** 2 for r in rows) / (len(rows) - 1) for k in range(n)]

    # Floored so that a depth where every packing reads the same (e.g. no contact yet) does not
    # get an infinite weight.
    spread = [max(1e-3, math.sqrt(sum(variance(p)[k] for p in profiles.values()) / len(profiles))) for k in range(n)]
    columns = []
    for name, step, _ in PARAMETERS:
        up, down = mean(profiles[f"{name}_up"]), mean(profiles[f"{name}_down"])
        columns.append([(up[k] - down[k]) / (2.0 * math.log(step)) for k in range(n)])
    truth = mean(profiles["truth"])

    print(f"model: tiny two-layer box, {len(seeds)} packing seeds per case, depths {depths[0]}-{depths[-1]} m")
    print("| depth (m) | CI at the truth (MPa) | seed spread (MPa) | " +
          " | ".join(f"dCI/dln {name}" for name, _, _ in PARAMETERS) + " |")
    print("|---" * (3 + len(PARAMETERS)) + "|")
    for k in range(n):
        print(f"| {depths[k]:.3f} | {truth[k]:.3f} | {spread[k]:.3f} | " +
              " | ".join(f"{c[k]:+.3f}" for c in columns) + " |")
    summed = sum(truth)
    for (name, step, _), c in zip(PARAMETERS, columns):
        print(f"{name}: summed profile changes by {100 * sum(c) * math.log(step) / summed:+.1f} % per step x{step}")
    dot = lambda a, b: sum(x * y / (s * s) for x, y, s in zip(a, b, spread))
    print("weighted cosines between the columns: " + ", ".join(
        f"{PARAMETERS[a][0]} / {PARAMETERS[b][0]} {dot(columns[a], columns[b]) / math.sqrt(dot(columns[a], columns[a]) * dot(columns[b], columns[b])):+.2f}"
        for a in range(len(columns)) for b in range(a + 1, len(columns))))
    print("| packings per evaluation | " + " | ".join(f"s.e. of ln {name}" for name, _, _ in PARAMETERS) + " |")
    print("|---" * (1 + len(PARAMETERS)) + "|")
    for s_fit in (1, 4, 16, 64, 256):
        fisher = [[s_fit * dot(a, b) for b in columns] for a in columns]
        cov = solve_inverse(fisher)
        print(f"| {s_fit} | " + " | ".join(f"{math.sqrt(cov[i][i]):.3f}" for i in range(len(columns))) + " |")


if __name__ == "__main__":
    main()
