#!/usr/bin/env python3
"""Rows of README.md's per-seed Table I (markdown) from the table1_sS.json files that
table1_seeds.sh writes: python3 scripts/skill/table1_rows.py SEED:DIR [SEED:DIR ...]
Per task the DTW and no-DTW labels with ln P + ln p(T) per level, LOUO accuracy per task, and how
many of the 5 GMR demonstrations read expert. Simulated data only."""
import json, sys
def cell(r):
    ll = dict(r["log_likelihoods"])
    lab = r["predicted"]
    lab = lab if lab == "expert" else f"**{lab}**"
    return f"{lab} ({ll['expert']:.1f} / {ll['intermediate']:.1f} / {ll['novice']:.1f})".replace("-", "−")
for a in sys.argv[1:]:
    s, d = a.split(":")
    j = json.load(open(f"{d}/table1_s{s}.json"))
    cells = []
    for t in ["knot_tying", "needle_passing", "suturing"]:
        rs = [r for r in j["table1"] if r["task"] == t]
        dtw = [r for r in rs if r["dtw"]][0]; nd = [r for r in rs if not r["dtw"]][0]
        cells.append(f"{cell(dtw)}; {cell(nd)}")
    lo = {l["task"]: l for l in j["louo"]}
    louo = " / ".join(f"{100*lo[t]['accuracy']:.0f} %" for t in ["knot_tying", "needle_passing", "suturing"])
    de = {x["task"]: x["expert"] for x in j["demonstrations"]}
    dem = " / ".join(str(de[t]) for t in ["knot_tying", "needle_passing", "suturing"])
    print(f"| {s} | " + " | ".join(cells) + f" | {louo} | {dem} |")
