#!/usr/bin/env python3
"""Summary of table1_seeds.sh's JSON over seeds FIRST..LAST (each seed's file taken from the first
DIR that has it): per-task LOUO accuracy, the three smallest margins ln P(expert) - max(other)
per task and model with their seeds and the median, how often DTW and no DTW score identically
(the same symbol sequence), and a histogram of how many GMR demonstrations read expert.
python3 scripts/skill/table1_summary.py FIRST LAST DIR [DIR ...]"""
import json, sys, glob
first, last = int(sys.argv[1]), int(sys.argv[2]); dirs = sys.argv[3:]
lo = {}; mg = {}; eq = 0; n = 0; dem = {}
for s in range(first, last + 1):
    f = [d for d in dirs if glob.glob(f"{d}/table1_s{s}.json")][0]
    j = json.load(open(f"{f}/table1_s{s}.json"))
    for l in j["louo"]:
        a = lo.setdefault(l["task"], [0, 0]); a[0] += l["correct"]; a[1] += l["total"]
    rows = {}
    for r in j["table1"]:
        ll = dict(r["log_likelihoods"]); m = ll["expert"] - max(v for k, v in ll.items() if k != "expert")
        mg.setdefault((r["task"], r["dtw"]), []).append((m, s))
        rows.setdefault(r["task"], {})[r["dtw"]] = r["log_likelihoods"]
    for t, v in rows.items():
        n += 1; eq += v[True] == v[False]
    for x in j["demonstrations"]:
        dem[x["expert"]] = dem.get(x["expert"], 0) + 1
for t, (c, tot) in sorted(lo.items()): print(f"LOUO {t}: {100*c/tot:.1f} % ({c}/{tot})")
for k, v in sorted(mg.items()):
    v.sort(); print(k, "min margins", [(round(m, 1), s) for m, s in v[:3]], "median", round(v[len(v)//2][0], 1))
print("identical DTW/no-DTW scores", eq, "of", n, "; demonstrations expert histogram", sorted(dem.items()))
