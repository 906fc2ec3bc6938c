#!/usr/bin/env bash
# Penetration-rate study for docs/penetration.md: the same sample pushed at 0.01, 0.03, 0.1 and
# 0.3 m/s, and the seed-to-seed spread at 0.01, 0.03 and 0.1 m/s (seeds 1-3).
#   bench/rate_study.sh [OUT] [MODEL_JSON]
# Default model: a 0.05 x 0.05 x 0.08 m box to 0.05 m (about 850 particles), small enough that
# the 0.01 m/s runs finish in minutes on one core; the full paper model costs ~100x more.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/rate_study}
mkdir -p "$out"
model=${2:-}
if [[ -z "$model" ]]; then
  model="$out/model.json"
  echo '{"container": {"side_m": 0.05, "height_m": 0.08}, "penetration": {"depth_m": 0.05}, "output": {"vtu": false}}' > "$model"
fi
run() {  # name seed velocity
  local name=$1 seed=$2 v=$3
  [[ -f "$out/$name/summary.json" ]] && return 0
  python3 - "$model" "$seed" "$v" > "$out/$name.json" <<'PY'
import json, sys
cfg = json.load(open(sys.argv[1]))
cfg["seed"] = int(sys.argv[2])
cfg.setdefault("penetration", {})["velocity_m_s"] = float(sys.argv[3])
print(json.dumps(cfg))
PY
  ${CONEDEM:-build/conedem} penetrate --config "$out/$name.json" --out "$out/$name" --cache "$out/cache" --quiet >/dev/null
}
# Two at a time on the two cores; the slow seeds first.
run v0.01_s1 1 0.01 & run v0.01_s2 2 0.01; wait
run v0.01_s3 3 0.01 & run v0.03_s1 1 0.03; wait
run v0.1_s1 1 0.1 & run v0.3_s1 1 0.3; wait
run v0.1_s2 2 0.1 & run v0.1_s3 3 0.1; wait
run v0.03_s2 2 0.03 & run v0.03_s3 3 0.03; wait
python3 - "$out" <<'PY'
import json, os, sys, statistics
out = sys.argv[1]
def load(n):
    return json.load(open(os.path.join(out, n, "summary.json")))
slow = [load("v0.01_s%d" % s) for s in (1, 2, 3)]
depths = [b["depth_m"] for b in slow[0]["binned"]]
def trend(s): return [b["trend_mpa"] for b in s["binned"]]
mean = [statistics.mean(t[k] for t in map(trend, slow)) for k in range(len(depths))]
sd = [statistics.stdev(t[k] for t in map(trend, slow)) for k in range(len(depths))]
print("seed-to-seed at 0.01 m/s (trend, MPa): " + ", ".join("%.3f m: %.3f +- %.3f" % (d, m, s) for d, m, s in zip(depths, mean, sd)))
print()
print("| velocity (m/s) | seed | CI trend at depths (MPa) | max |dev| / seed sd | median inertial number | steps | wall s |")
print("|---|---|---|---|---|---|---|")
for name in ["v0.01_s1", "v0.01_s2", "v0.01_s3", "v0.03_s1", "v0.03_s2", "v0.03_s3", "v0.1_s1", "v0.1_s2", "v0.1_s3", "v0.3_s1"]:
    s = load(name)
    t = trend(s)
    dev = max(abs(a - b) / max(c, 1e-9) for a, b, c in zip(t, mean, sd))
    print("| %s | %s | %s | %.2f | %.2e | %d | %.0f |" % (s["velocity_m_s"], name.split("_s")[1], " / ".join("%.3f" % x for x in t),
          dev, s["inertial_number_median"], s["steps"], s["wall_s"]))
# The criterion for the fast default: the seed-mean profile at a velocity stays within two
# seed-to-seed standard deviations of the 0.01 m/s seed mean at every depth.
print()
print("| velocity (m/s) | seeds | seed-mean CI trend (MPa) | max |mean - slow mean| / slow sd | within 2 sd |")
print("|---|---|---|---|---|")
for v in ("0.01", "0.03", "0.1", "0.3"):
    runs = [load(n) for n in os.listdir(out) if n.startswith("v%s_s" % v) and os.path.isdir(os.path.join(out, n))]
    if not runs: continue
    m = [statistics.mean(trend(r)[k] for r in runs) for k in range(len(depths))]
    dev = max(abs(a - b) / c for a, b, c in zip(m, mean, sd))
    print("| %s | %d | %s | %.2f | %s |" % (v, len(runs), " / ".join("%.3f" % x for x in m), dev, "yes" if dev <= 2 else "no"))
PY
