#!/usr/bin/env bash
# Table I and leave-one-user-out skill accuracy over many seeds of the SIMULATED paper protocol.
# Usage: scripts/skill/table1_seeds.sh [FIRST [LAST [OUTDIR [TABLE1 OPTIONS…]]]]   (default 1 20 /tmp/surgemark_seeds)
# Needs the release binary (cargo build --release) and python3. Writes OUTDIR/pS (the simulated
# datasets, reused when present) and OUTDIR/table1_sS.json, and prints one line per seed:
#   seed, DTW-GMR reproductions read expert (of 3 tasks), no-DTW read expert, LOUO correct / total,
#   and each reproduction that did not read expert with its margin ln P(expert) − max(other levels)
#   and how many of the GMR's own 5 demonstrations read expert under the same HMMs.
set -euo pipefail
first=${1:-1}; last=${2:-20}; out=${3:-/tmp/surgemark_seeds}
shift $(( $# < 3 ? $# : 3 ))
bin="$(dirname "$0")/../../target/release/surgemark"
mkdir -p "$out"
for s in $(seq "$first" "$last"); do
  [ -d "$out/p$s" ] || "$bin" simulate --protocol paper --seed "$s" --out "$out/p$s" >/dev/null
  "$bin" table1 "$out/p$s" --json "$@" >"$out/table1_s$s.json" 2>/dev/null
done
python3 - "$out" "$first" "$last" <<'PY'
import json, sys
out, first, last = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
tot = [0, 0, 0, 0, 0]
by_demos = {}
for s in range(first, last + 1):
    d = json.load(open(f"{out}/table1_s{s}.json"))
    dtw = nodtw = 0
    misses = []
    demos = {x["task"]: x["expert"] for x in d.get("demonstrations", [])}
    for r in d["table1"]:
        ll = dict(r["log_likelihoods"])
        margin = ll["expert"] - max(v for k, v in ll.items() if k != "expert")
        if r["dtw"] and r["task"] in demos:
            by_demos.setdefault(demos[r["task"]], [0, 0])[0] += r["predicted"] == "expert"
            by_demos[demos[r["task"]]][1] += 1
        if r["predicted"] == "expert":
            dtw += r["dtw"]
            nodtw += not r["dtw"]
        else:
            k = demos.get(r["task"])
            misses.append(f"{r['task']} {'DTW' if r['dtw'] else 'no DTW'} {margin:+.1f}"
                          + ("" if k is None else f" (demonstrations read expert: {k} of 5)"))
    c = sum(x["correct"] for x in d["louo"])
    t = sum(x["total"] for x in d["louo"])
    tasks = len({r["task"] for r in d["table1"]})
    for i, v in enumerate([dtw, nodtw, tasks, c, t]):
        tot[i] += v
    print(f"seed {s}: DTW {dtw}/{tasks}, no DTW {nodtw}/{tasks}, LOUO {c}/{t}  {'; '.join(misses)}")
for k in sorted(by_demos):
    e, n = by_demos[k]
    print(f"task-seeds whose GMR demonstrations read expert {k} of 5: DTW-GMR reads expert in {e} of {n}")
print(f"all: DTW {tot[0]}/{tot[2]}, no DTW {tot[1]}/{tot[2]}, LOUO {tot[3]}/{tot[4]} = {100 * tot[3] / max(tot[4], 1):.1f} %")
PY
