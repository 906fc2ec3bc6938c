#!/usr/bin/env python3
"""Markdown table from the raw lines written by bench/peers.sh (standard library only).

usage: python3 bench/peers_table.py out/peers/raw.txt
       python3 bench/peers_table.py --conedem-json LOG   (used by peers.sh: the key=value fields of
                                                       ConeDEM's JSON line in LOG, exit 1 if none)

Raw line format (one per run):
    run tool=lammps P=settle N=10000 S=1000 cores=2 rep=1 status=ok loop=1.04 wall=1.7 rss_kb=71234 ...
Lines starting with '# ' are the sitting's header (date, machine, versions) and are printed above the table.
"""
import json
import statistics
import sys

TOOL_ORDER = ["conedem", "lammps", "liggghts"]
PEERS = ("lammps", "liggghts")


def conedem_json(log):
    """Print loop/throughput fields from the last JSON object line of a ConeDEM log."""
    found = None
    with open(log, errors="replace") as f:
        for line in f:
            line = line.strip()
            if not line.startswith("{"):
                continue
            try:
                obj = json.loads(line)
            except ValueError:
                continue
            if isinstance(obj, dict) and "wall_s" in obj:
                found = obj
    if found is None:
        return 1
    try:
        wall = float(found["wall_s"])
    except (TypeError, ValueError):
        return 1
    fields = ["loop=%.6g" % wall]
    for key, name in (("particle_steps_per_s", "self_pss"), ("peak_rss_mb", "self_rss_mb"),
                      ("threads", "threads")):
        if key in found:
            fields.append("%s=%s" % (name, found[key]))
    print(" ".join(fields))
    return 0


def parse(path):
    header, runs = [], []
    with open(path) as f:
        for line in f:
            if line.startswith("# "):
                header.append(line[2:].rstrip("\n"))
            elif line.startswith("run "):
                kv = dict(tok.split("=", 1) for tok in line.split()[1:] if "=" in tok)
                runs.append(kv)
    return header, runs


def starved(run):
    """Other processes used more than 0.15 of a core on average while this run was timed."""
    try:
        return run.get("status") == "ok" and float(run["other_load"]) > 0.15
    except (KeyError, ValueError):
        return False


def fmt_mib(kb):
    return "%.0f" % (kb / 1024.0)


def table(path):
    header, runs = parse(path)
    groups, problems = {}, []
    for r in runs:
        if r["P"] not in problems:
            problems.append(r["P"])
        key = (r["P"], int(r["N"]), int(r["cores"]), r["tool"])
        groups.setdefault(key, []).append(r)

    def order(key):
        p, n, c, tool = key
        t = TOOL_ORDER.index(tool) if tool in TOOL_ORDER else len(TOOL_ORDER)
        return (problems.index(p), n, c, t)

    stats = {}
    for key, rs in groups.items():
        rs.sort(key=lambda r: int(r["rep"]))
        ok = [r for r in rs if r.get("status") == "ok"]
        loops = [float(r["loop"]) for r in ok]
        st = {"reps": " / ".join(("%.3f" % float(r["loop"]) + ("\\*" if starved(r) else ""))
                                 if r.get("status") == "ok" else "fail" for r in rs)}
        if loops:
            med = statistics.median(loops)
            n, steps = key[1], int(rs[0]["S"])
            st["median"] = med
            st["pss"] = n * steps / med if med > 0 else float("nan")
            st["rss"] = statistics.median(float(r["rss_kb"]) for r in ok)
            st["rss_max"] = statistics.median(float(r["rss_max_kb"]) for r in ok)
            st["ranks"] = max(int(r.get("ranks", "1")) for r in ok)
        stats[key] = st

    print("## Peer throughput: ConeDEM vs LAMMPS / LIGGGHTS\n")
    for h in header:
        print("* " + h)
    print()
    print("| problem | N | cores | tool | median loop s | repeats (s) | particle-steps/s | peak RSS MiB | ConeDEM / best peer |")
    print("|---|---|---|---|---|---|---|---|---|")
    for key in sorted(stats, key=order):
        p, n, c, tool = key
        st = stats[key]
        if "median" not in st:
            print("| %s | %d | %d | %s | failed | %s | | | |" % (p, n, c, tool, st["reps"]))
            continue
        rss = fmt_mib(st["rss"])
        if st["ranks"] > 1:
            rss += " (max rank %s)" % fmt_mib(st["rss_max"])
        ratio = ""
        if tool == "conedem":
            peers = [(stats[(p, n, c, t)]["pss"], t) for t in PEERS
                     if "pss" in stats.get((p, n, c, t), {})]
            if peers:
                best, name = max(peers)
                ratio = "%.2f (vs %s)" % (st["pss"] / best, name)
            else:
                ratio = "no peer run"
        print("| %s | %d | %d | %s | %.3f | %s | %.3g | %s | %s |"
              % (p, n, c, tool, st["median"], st["reps"], st["pss"], rss, ratio))
    print()
    if any(starved(r) for r in runs):
        print("\\* other processes used more than 0.15 of a core on average during this repeat (`other_load` in "
              "raw.txt), so its time may be inflated; this matters most where the run used every core.")
        print()
    print("loop s: LAMMPS/LIGGGHTS \"Loop time\" of the timed run, ConeDEM `wall_s`; particle-steps/s = N*S/median loop. "
          "cores: MPI ranks (LAMMPS, LIGGGHTS) or threads (ConeDEM). peak RSS: /usr/bin/time per process, summed over "
          "ranks (largest rank in brackets), median over repeats. ConeDEM / best peer: ratio of particle-steps/s "
          "against the faster of LAMMPS and LIGGGHTS at the same problem, N and cores (> 1: ConeDEM is faster).")
    return 0


def main(argv):
    if len(argv) == 3 and argv[1] == "--conedem-json":
        return conedem_json(argv[2])
    if len(argv) == 2 and not argv[1].startswith("-"):
        return table(argv[1])
    sys.stderr.write(__doc__)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv))
