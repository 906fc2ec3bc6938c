#!/usr/bin/env bash
# Direct shear study for docs/direct-shear.md: c and phi for the paper's two bond strengths, and
# their sensitivity to bond strength, bond stiffness and ball friction (each x0.5 and x1.5).
#   bench/shear_study.sh [OUT]      (default out/shear_study; needs build/conedem)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/shear_study}
mkdir -p "$out"
bin=${CONEDEM:-build/conedem}
# The documented parameter set: everything at its default except these two (see the doc).
lambda=0.5
mu=0.5
kn=4e10
run() {  # name strength_pa kn_pa_m friction [seed]
  local name=$1 strength=$2 kbar=$3 fric=$4 seed=${5:-1}
  [[ -f "$out/$name/summary.json" ]] && return 0
  cat > "$out/$name.json" <<JSON
{"seed": $seed, "bonds": {"radius_multiplier": $lambda},
 "particles": {"friction": $fric},
 "layers": [{"bottom_depth_m": 10, "bond_tensile_strength_pa": $strength, "bond_shear_strength_pa": $strength,
             "bond_kn_pa_m": $kbar, "bond_ks_pa_m": $kbar}],
 "shear": {"layer": 0}}
JSON
  /usr/bin/time -f "%e" -o "$out/$name.time" "$bin" shear --config "$out/$name.json" --out "$out/$name" --quiet >/dev/null
}
run top_4.27e5 4.27e5 $kn $mu
run bottom_6.4e5 6.4e5 $kn $mu
run strength_x0.5 2.135e5 $kn $mu
run strength_x1.5 6.405e5 $kn $mu
run stiffness_x0.5 4.27e5 2e10 $mu
run stiffness_x1.5 4.27e5 6e10 $mu
run friction_x0.5 4.27e5 $kn 0.25
run friction_x1.5 4.27e5 $kn 0.75
# Seed-to-seed spread of the reference run: how much of the table above is noise.
run top_4.27e5_seed2 4.27e5 $kn $mu 2
run top_4.27e5_seed3 4.27e5 $kn $mu 3
python3 - "$out" <<'PY'
import json, sys, os
out = sys.argv[1]
print("| run | c (kPa) | phi (deg) | R^2 | peaks (N) at 480/615/750/885 N | wall s |")
print("|---|---|---|---|---|---|")
for name in ["top_4.27e5", "bottom_6.4e5", "strength_x0.5", "strength_x1.5", "stiffness_x0.5",
             "stiffness_x1.5", "friction_x0.5", "friction_x1.5", "top_4.27e5_seed2", "top_4.27e5_seed3"]:
    s = json.load(open(os.path.join(out, name, "summary.json")))
    t = open(os.path.join(out, name + ".time")).read().strip()
    peaks = "/".join("%.0f" % p["peak_shear_n"] for p in s["peaks"])
    print("| %s | %.2f | %.2f | %.3f | %s | %s |" % (name, s["cohesion_kpa"], s["friction_deg"], s["r2"], peaks, t))
import statistics
seeds = [json.load(open(os.path.join(out, n, "summary.json"))) for n in ["top_4.27e5", "top_4.27e5_seed2", "top_4.27e5_seed3"]]
c = [x["cohesion_kpa"] for x in seeds]
f = [x["friction_deg"] for x in seeds]
print()
print("seeds 1-3 of top_4.27e5: c = %.2f +- %.2f kPa, phi = %.2f +- %.2f deg (mean +- sd)" %
      (statistics.mean(c), statistics.stdev(c), statistics.mean(f), statistics.stdev(f)))
PY
