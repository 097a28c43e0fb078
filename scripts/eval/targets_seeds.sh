#!/usr/bin/env bash
# Issue #5's force-state and segmentation targets over many seeds of the SIMULATED paper protocol.
# Usage: scripts/eval/targets_seeds.sh [FIRST [LAST [OUTDIR]]]   (default 1 20 /tmp/surgemark_seeds)
# Needs the release binary (cargo build --release) and python3. Writes OUTDIR/pS (the simulated
# datasets, reused when present) and OUTDIR/evaluate_sS.json (`surgemark evaluate --json`, split
# protocol, pooled over the evaluation sessions), and prints one line per seed and a summary:
# force states (paper GMM and sticky HMM) frame accuracy and kappa — target ≥ 0.8832 — and for each
# surgeme task the grammar HMM's accuracy / edit / F1@10 — targets ≥ 0.80 / 0.80 / 0.85 — with
# every miss named.
set -euo pipefail
first=${1:-1}; last=${2:-20}; out=${3:-/tmp/surgemark_seeds}
bin="$(dirname "$0")/../../target/release/surgemark"
mkdir -p "$out"
for s in $(seq "$first" "$last"); do
  [ -d "$out/p$s" ] || "$bin" simulate --protocol paper --seed "$s" --out "$out/p$s" >/dev/null
  [ -f "$out/evaluate_s$s.json" ] || "$bin" evaluate "$out/p$s" --json >"$out/evaluate_s$s.json" 2>/dev/null
done
python3 - "$out" "$first" "$last" <<'PY'
import json, sys
out, first, last = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
mins, misses, n = {}, [], 0
for s in range(first, last + 1):
    d = json.load(open(f"{out}/evaluate_s{s}.json"))
    n += 1
    line = []
    for r in d["results"]:
        p, key = r["pooled"], (r["task"], r["method"])
        if r["method"].startswith("force_gmm"):
            vals = {"accuracy": p["accuracy"], "kappa": p["kappa"]}
            goal = {"accuracy": 0.8832}
        elif r["method"] == "grammar_hmm":
            vals = {"accuracy": p["accuracy"], "edit": p["edit"], "f1_10": p["f1_10"]}
            goal = {"accuracy": 0.80, "edit": 0.80, "f1_10": 0.85}
        else:
            continue
        for k, v in vals.items():
            m = mins.setdefault((key, k), [v, s, 0.0, 0])
            if v < m[0]:
                m[0], m[1] = v, s
            m[2] += v; m[3] += 1
            if k in goal and v < goal[k]:
                misses.append(f"seed {s} {r['task']} {r['method']} {k} {v:.4f} < {goal[k]}")
        line.append(f"{r['task']} {r['method']} " + "/".join(f"{v:.3f}" for v in vals.values()))
    print(f"seed {s}: " + "; ".join(line))
print(f"over {n} seeds (mean, min at seed):")
for (key, k), (v, s, tot, c) in sorted(mins.items()):
    print(f"  {key[0]} {key[1]} {k}: mean {tot / c:.4f}, min {v:.4f} (seed {s})")
print(f"target misses: {len(misses)}")
for m in misses:
    print("  " + m)
PY
