#!/usr/bin/env bash
# Side-by-side throughput of ConeDEM and the peer DEM codes LAMMPS and LIGGGHTS on the
# shared reference problems (settle, dense; see ../shared/bench/README.md), in one sitting.
#
# usage: bench/peers.sh [--quick] [--problems "settle dense"] [--sizes "10000 25000"]
#                       [--steps 1000] [--cores "1 2"] [--repeats 3] [--tools "conedem lammps liggghts"]
#
# Every option can also be given through the environment (flags win):
#   P="settle dense"  N="10000 25000 100000"  S=1000  CORES="1 2"  R=3  TOOLS="conedem lammps liggghts"
#   SHARED_DIR  shared folder (default: <repo>/../shared; only read, never written)
#   OUT_DIR     scratch folder (default: <repo>/out/peers; git-ignored)
#   CONEDEM     ConeDEM binary (default: <repo>/build/conedem); CONEDEM_ARGS: extra arguments for it
#   RUN_TIMEOUT seconds before a single run is killed (default 900)
#   WAIT_IDLE   before each run, wait up to this many seconds for the CPUs to be idle (default 0: off;
#               --wait-idle sets 600), for a machine shared with other work
#   PIN         1 (default): the one-core runs of repeat r all run on core (r - 1) mod nproc (taskset),
#               so the tools of one repeat meet the same core; 0: wherever the scheduler puts them.
#               On a virtual machine the cores need not be equally fast at the same moment
#               (bench/cores.sh), and unpinned runs mix that into the ratios.
# --quick is a smoke run: N=10000, R=1.
#
# Output: raw lines in $OUT_DIR/raw.txt (rewritten each sitting), one log per run in
# $OUT_DIR/logs/, and a markdown table on stdout (also saved as $OUT_DIR/table.md).
# Re-print the table from the raw lines with: python3 bench/peers_table.py out/peers/raw.txt
#
# What is measured:
#   loop s   LAMMPS/LIGGGHTS: the first "Loop time of X" (the timed `run S`; LIGGGHTS' deck has a second
#            `run 0` for its dump). ConeDEM: `wall_s` from its JSON line. Reading the packing is excluded.
#   RSS      every process (each MPI rank) runs under its own /usr/bin/time, and the table shows the sum
#            of the per-rank peaks (the job's footprint, comparable with one multi-threaded process) with
#            the largest single rank in brackets. /usr/bin/time around mpirun alone would report only the
#            largest single process of the tree; that value is kept in raw.txt as proc_rss_kb.
#   cores    MPI ranks for LAMMPS/LIGGGHTS (`mpirun -np C --bind-to core`, 1 core = no mpirun),
#            threads (`--threads C`) for ConeDEM.
#   other_load  CPU time other processes used while a run was going (machine busy time from /proc/stat
#            minus the run's own user+sys), in cores; the table stars repeats above 0.15.
set -euo pipefail

usage() { sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; }

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
SHARED_DIR=${SHARED_DIR:-$REPO/../shared}
OUT_DIR=${OUT_DIR:-$REPO/out/peers}
CONEDEM=${CONEDEM:-$REPO/build/conedem}
CONEDEM_ARGS=${CONEDEM_ARGS:-}
RUN_TIMEOUT=${RUN_TIMEOUT:-900}
WAIT_IDLE=${WAIT_IDLE:-0}
PIN=${PIN:-1}
P=${P:-"settle dense"}
N=${N:-"10000 25000 100000"}
S=${S:-1000}
CORES=${CORES:-"1 2"}
R=${R:-3}
TOOLS=${TOOLS:-"conedem lammps liggghts"}

while [ $# -gt 0 ]; do
  case $1 in
    --quick) N=10000; R=1 ;;
    --problems) P=$2; shift ;;
    --sizes) N=$2; shift ;;
    --steps) S=$2; shift ;;
    --cores) CORES=$2; shift ;;
    --repeats) R=$2; shift ;;
    --tools) TOOLS=$2; shift ;;
    --wait-idle) [ "$WAIT_IDLE" != 0 ] || WAIT_IDLE=600 ;;
    --no-pin) PIN=0 ;;
    -h|--help) usage; exit 0 ;;
    *) echo "peers.sh: unknown argument '$1' (try --help)" >&2; exit 2 ;;
  esac
  shift
done

die() { echo "peers.sh: $*" >&2; exit 1; }
note() { echo "peers.sh: $*" >&2; }

BENCH=$SHARED_DIR/bench
[ -f "$BENCH/gen_packing.py" ] || die "no $BENCH/gen_packing.py (set SHARED_DIR)"
for p in $P; do case $p in settle|dense) ;; *) die "unknown problem '$p' (settle, dense)" ;; esac; done
case $PIN in 0|1) ;; *) die "PIN must be 0 or 1, not '$PIN'" ;; esac
for t in $TOOLS; do case $t in conedem|lammps|liggghts) ;; *) die "unknown tool '$t'" ;; esac; done
has_tool() { case " $TOOLS " in *" $1 "*) return 0 ;; *) return 1 ;; esac; }

# ---- packages (Debian 12), installed only when missing
installed() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q 'ok installed'; }
pkgs=(time)
has_tool lammps && pkgs+=(lammps openmpi-bin)
has_tool liggghts && pkgs+=(liggghts openmpi-bin)
missing=()
for pkg in "${pkgs[@]}"; do
  installed "$pkg" || case " ${missing[*]-} " in *" $pkg "*) ;; *) missing+=("$pkg") ;; esac
done
if [ ${#missing[@]} -gt 0 ]; then
  note "installing ${missing[*]}"
  sudo=(); [ "$(id -u)" = 0 ] || sudo=(sudo)
  "${sudo[@]}" apt-get update -qq
  # without recommends: the plain install would also pull in paraview, Qt and ~230 other packages
  "${sudo[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# Open MPI refuses to start as root unless told it is fine (harmless for other users)
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
export OMP_NUM_THREADS=1   # the peers are pure MPI; ConeDEM gets its own value below

skipped=""
if has_tool conedem && [ ! -x "$CONEDEM" ]; then
  skipped="ConeDEM skipped: no executable $CONEDEM (build it first)"
  note "$skipped"
  TOOLS=$(echo " $TOOLS " | sed 's/ conedem / /; s/^ *//; s/ *$//')
fi
[ -n "$TOOLS" ] || die "no tool left to run"

# ---- scratch folder: packings and deck copies (the decks read ../data/<P>_<N>.data and write
#      final_<P>_<N>.txt into their working folder, so each runs in its own copy beside data/)
mkdir -p "$OUT_DIR/data" "$OUT_DIR/logs"
for tool in lammps liggghts; do
  has_tool $tool || continue
  deck=$BENCH/$tool/in.settle
  # shellcheck disable=SC2016  # ${P} and ${N} are the deck's own variables, matched literally
  grep -q 'read_data *\.\./data/\${P}_\${N}\.data' "$deck" || die "$deck no longer reads ../data/\${P}_\${N}.data"
  mkdir -p "$OUT_DIR/$tool"
  install -m 644 "$deck" "$OUT_DIR/$tool/in.settle"
done
for p in $P; do for n in $N; do
  f=$OUT_DIR/data/${p}_$n.data
  if [ ! -s "$f" ] || [ "$BENCH/gen_packing.py" -nt "$f" ]; then
    python3 "$BENCH/gen_packing.py" "$n" "$f.tmp" "$p" 2>/dev/null || die "gen_packing.py failed for $p N=$n"
    mv "$f.tmp" "$f"
  fi
done; done

# ---- header (kept in raw.txt as '# ' lines; the table script prints them)
RAW=$OUT_DIR/raw.txt
pkgver() { dpkg-query -W -f='${Version}' "$1" 2>/dev/null || echo "not installed"; }
cpu=$(lscpu 2>/dev/null | sed -n 's/^Model name: *//p' | head -1)
[ -n "$cpu" ] || cpu=$(sed -n 's/^model name[^:]*: *//p' /proc/cpuinfo | head -1)
mem=$(awk '/^MemTotal/ {printf "%.0f GiB", $2 / 1048576}' /proc/meminfo)
rev=$(git -C "$REPO" rev-parse --short HEAD 2>/dev/null || echo unknown)
# percentage of all CPU time spent outside idle/iowait over one second (from /proc/stat)
cpu_busy() {
  local a b
  a=$(awk '/^cpu / { print $2+$3+$4+$5+$6+$7+$8+$9, $5+$6 }' /proc/stat); sleep 1
  b=$(awk '/^cpu / { print $2+$3+$4+$5+$6+$7+$8+$9, $5+$6 }' /proc/stat)
  echo "$a $b" | awk '{ t = $3 - $1; printf "%d", (t > 0) ? 100 * (t - ($4 - $2)) / t : 0 }'
}
{
  echo "# date: $(date -u '+%Y-%m-%d %H:%M UTC')"
  # GNU nproc honours OMP_NUM_THREADS, which is set to 1 above
  echo "# machine: $cpu, nproc $(env -u OMP_NUM_THREADS nproc), $mem"
  echo "# versions: lammps $(pkgver lammps), liggghts $(pkgver liggghts), openmpi $(pkgver openmpi-bin), conedem $rev"
  echo "# settings: problems '$P', N '$N', S $S, cores '$CORES', repeats $R, tools '$TOOLS', one-core runs pinned: $PIN"
  [ -z "$skipped" ] || echo "# note: $skipped"
  echo "# cpu busy before start: $(cpu_busy)% (1 s sample), load average $(cut -d' ' -f1-3 /proc/loadavg)"
} > "$RAW"
# 2-core timings mean something only on an otherwise idle machine: say so when it is not
busy=$(sed -n 's/^# cpu busy before start: \([0-9]*\)%.*/\1/p' "$RAW")
[ "$busy" -le 10 ] || note "warning: the CPUs were ${busy}% busy before starting; other work will skew the timings"

# Peak RSS per process: each rank runs under its own /usr/bin/time, which writes LOG.rank<R> (Open MPI
# sets OMPI_COMM_WORLD_RANK; a run without mpirun is rank 0). Separate files, because the ranks' stderr
# reaches mpirun's output interleaved byte by byte. The outer /usr/bin/time (around mpirun, or the
# single process) gives the process wall time and the largest single process of the tree.
# shellcheck disable=SC2016  # expanded by sh in each rank, not here
RANK_SH='exec /usr/bin/time -o "$0.rank${OMPI_COMM_WORLD_RANK:-0}" -f "maxrss_kb=%M" "$@"'

# busy CPU time of the whole machine so far, in clock ticks (user nice system irq softirq steal)
machine_busy() { awk '/^cpu / { print $2 + $3 + $4 + $7 + $8 + $9 }' /proc/stat; }
TICK=$(getconf CLK_TCK)

# timed LOG DIR CMD... : run CMD in DIR under both timers, stdout+stderr to LOG, then fold the timer
# files into LOG as PEERS_PROC / PEERS_RANK lines, plus the machine's busy CPU seconds during the run
# (PEERS_MACHINE): what exceeds the run's own user+sys time was other work competing for the cores
timed() {
  local log=$1 dir=$2 rc=0 f b0 b1; shift 2
  rm -f "$log".rank* "$log.proc"
  b0=$(machine_busy)
  (cd "$dir" && timeout "$RUN_TIMEOUT" /usr/bin/time -o "$log.proc" -f "wall=%e maxrss_kb=%M user=%U sys=%S" "$@") > "$log" 2>&1 || rc=$?
  b1=$(machine_busy)
  for f in "$log".rank*; do
    [ -f "$f" ] && echo "PEERS_RANK rank=${f##*.rank} $(grep -m1 '^maxrss_kb=' "$f")" >> "$log" && rm -f "$f"
  done
  [ -f "$log.proc" ] && echo "PEERS_PROC $(grep -m1 '^wall=' "$log.proc")" >> "$log" && rm -f "$log.proc"
  echo "PEERS_MACHINE busy_s=$(awk -v d=$((b1 - b0)) -v t="$TICK" 'BEGIN { printf "%.2f", d / t }')" >> "$log"
  return $rc
}

# pinned_core CORES: the core a run on CORES cores is pinned to in the current repeat ($PIN_CORE), or none
pinned_core() { if [ "$1" = 1 ] && [ "$PIN" = 1 ]; then echo "$PIN_CORE"; else echo none; fi; }
# pin_prefix CORES: the taskset prefix of such a run, else nothing
pin_prefix() { local core; core=$(pinned_core "$1"); [ "$core" = none ] || echo "taskset -c $core"; }

# run_peer TOOL PROBLEM N CORES LOG -> prints "loop=... wall=... rss_kb=... ..." or fails
run_peer() {
  local tool=$1 p=$2 n=$3 c=$4 log=$5 exe=lmp launch
  [ "$tool" = liggghts ] && exe=liggghts
  local cmd=(sh -c "$RANK_SH" "$log" "$exe" -in in.settle -var N "$n" -var S "$S" -var P "$p" -log none)
  # shellcheck disable=SC2207  # the prefix is two words or none
  local pin=($(pin_prefix "$c"))
  if [ "$c" = 1 ]; then launch=("${pin[@]}" "${cmd[@]}"); else launch=(mpirun -np "$c" --bind-to core "${cmd[@]}"); fi
  timed "$log" "$OUT_DIR/$tool" "${launch[@]}" || return 1
  local loop
  loop=$(grep -m1 'Loop time of' "$log" | awk '{print $4}')
  [ -n "$loop" ] || return 1
  echo "loop=$loop $(rss_fields "$log")"
}

# run_conedem PROBLEM N THREADS LOG
run_conedem() {
  local p=$1 n=$2 t=$3 log=$4
  # shellcheck disable=SC2207  # the prefix is two words or none
  local pin=($(pin_prefix "$t"))
  # CONEDEM_ARGS is split on spaces on purpose (extra flags)
  # shellcheck disable=SC2086
  OMP_NUM_THREADS=$t timed "$log" "$REPO" "${pin[@]}" sh -c "$RANK_SH" "$log" \
    "$CONEDEM" bench "$p" --n "$n" --steps "$S" --threads "$t" --json $CONEDEM_ARGS || return 1
  local kv
  kv=$(python3 "$REPO/bench/peers_table.py" --conedem-json "$log") || return 1
  echo "$kv $(rss_fields "$log")"
}

# process wall time, sum / max of the per-rank peak RSS, rank count, the outer timer's RSS for the whole
# tree, and other_load: CPU time that other processes used during the run, per second of wall time,
# in cores (machine busy time minus the run's own user+sys); near 0 on an otherwise idle machine
rss_fields() {
  awk '/^PEERS_RANK/ { v = $3; sub("maxrss_kb=", "", v); s += v; if (v + 0 > m) m = v + 0; r++ }
       /^PEERS_PROC/ { for (i = 2; i <= NF; i++) { split($i, kv, "="); p[kv[1]] = kv[2] } }
       /^PEERS_MACHINE/ { split($2, kv, "="); busy = kv[2] }
       END { other = (p["wall"] > 0) ? (busy - p["user"] - p["sys"]) / p["wall"] : 0
             if (other < 0) other = 0
             printf "wall=%s rss_kb=%d rss_max_kb=%d ranks=%d proc_rss_kb=%s other_load=%.2f",
                    p["wall"], s, m, r, p["maxrss_kb"], other }' "$1"
}

# wait (up to WAIT_IDLE s) until the CPUs are idle: another job on the machine skews 2-core timings most
wait_idle() {
  local waited=0 b
  while b=$(cpu_busy); [ "$b" -gt 10 ]; do
    if [ "$waited" -ge "$WAIT_IDLE" ]; then note "CPUs still ${b}% busy after ${waited} s; running anyway"; return; fi
    sleep 4; waited=$((waited + 5))
  done
}

total=0
for p in $P; do for n in $N; do for c in $CORES; do for tool in $TOOLS; do total=$((total + 1)); done; done; done; done
total=$((total * R))
note "$total runs: problems '$P', N '$N', S $S, cores '$CORES', repeats $R, tools '$TOOLS' -> $OUT_DIR"

# Interleaved: every repeat visits every (problem, N, cores) and runs the tools back to back, so a slow
# spell of the machine hits all tools alike instead of one tool's whole series.
i=0
for rep in $(seq 1 "$R"); do
  PIN_CORE=$(( (rep - 1) % $(env -u OMP_NUM_THREADS nproc) ))  # (GNU nproc honours OMP_NUM_THREADS)
  for p in $P; do for n in $N; do for c in $CORES; do for tool in $TOOLS; do
    i=$((i + 1))
    log=$OUT_DIR/logs/${tool}_${p}_${n}_c${c}_r${rep}.log
    [ "$WAIT_IDLE" = 0 ] || wait_idle
    if [ "$tool" = conedem ]; then
      res=$(run_conedem "$p" "$n" "$c" "$log") && st=ok || st=fail
    else
      res=$(run_peer "$tool" "$p" "$n" "$c" "$log") && st=ok || st=fail
    fi
    [ "$st" = ok ] || res=""
    echo "run tool=$tool P=$p N=$n S=$S cores=$c rep=$rep pinned=$(pinned_core "$c") status=$st $res log=logs/${log##*/}" >> "$RAW"
    if [ "$st" = ok ]; then
      note "[$i/$total] $p N=$n cores=$c $tool: $(echo "$res" | grep -o 'loop=[^ ]*') s"
    else
      note "[$i/$total] $p N=$n cores=$c $tool: FAILED, see $log"
    fi
  done; done; done; done
done

python3 "$REPO/bench/peers_table.py" "$RAW" | tee "$OUT_DIR/table.md"
