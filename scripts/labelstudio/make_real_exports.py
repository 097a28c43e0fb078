#!/usr/bin/env python3
"""Make the Label Studio fixtures of tests/annotate_labelstudio.rs with the real application.

    python3 scripts/labelstudio/make_real_exports.py --surgemark target/debug/surgemark \
        [--venv /tmp/lsvenv] [--work /tmp/ls_real] [--port 8089] [--out tests/fixtures/labelstudio/real]

What it does, as a lab would with the Label Studio UI, but through the REST API:

1. Installs Label Studio 1.23.2 from pip into the venv (`sentry-sdk<3`) unless it is there.
2. Copies four sample sessions (SESSIONS) with their simulator annotations into WORK/dataset, marks the track
   "force_states PSM2" of reconstructive_suturing_R1_001 automatic (read-only, so it is exported as a prediction),
   and runs `surgemark export labelstudio WORK/dataset --out WORK/export --csv-url /data/local-files/?d=export/`.
3. Starts Label Studio on localhost (local-file serving rooted at WORK, `--enable-legacy-api-token`), creates a
   project with the exported config.xml, a local-files storage of WORK/export, and imports tasks.json.
4. Edits, as an annotator would (EDITS, also written to OUT/edits.json):
   suturing_E1_001      its annotation: region 2 relabelled G5 → G4, region 4 moved (start +0.25 s, end −0.25 s),
                        a force_states region "idle" [0.5 s, 2.0 s) added;
   suturing_N1_001      a second annotation: the first one's regions without its last;
   knot_tying_I1_001    a second annotation, cancelled (skipped);
   reconstructive_suturing_R1_001 untouched (annotation + one prediction).
5. Exports the project: the quick export (`GET /api/projects/{id}/export?exportType=JSON`, what the Export button
   gives: predictions as ids), JSON-MIN (`exportType=JSON_MIN`: one record per annotation, no predictions), CSV
   (`exportType=CSV`, which import refuses) and two snapshots (`POST /api/projects/{id}/exports`, then their
   download): one with the defaults (predictions as ids too) and one with
   `serialization_options.predictions.only_id = false` (full prediction objects).
6. Stops the server.

OUT receives config.xml and tasks.json (what Label Studio was given), export_quick.json, export_snapshot.json,
export_snapshot_ids.json, export_min.json, export.csv, edits.json and versions.json (Label Studio's /api/version). The exports are Label
Studio's bytes unchanged; they hold dates and lead times, so a rerun differs in those.
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from lsserver import LabelStudio  # noqa: E402

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
SESSIONS = [
    "suturing/suturing_E1_001",
    "suturing/suturing_N1_001",
    "knot_tying/knot_tying_I1_001",
    "reconstructive_suturing/reconstructive_suturing_R1_001",
]
AUTOMATIC = ("reconstructive_suturing_R1_001", "force_states PSM2")
EDITS = {
    "suturing_E1_001": {"relabel": {"index": 1, "label": "G4"},
                        "move": {"index": 3, "start": 0.25, "end": -0.25},
                        "add": {"from_name": "force_states", "label": "idle", "start": 0.5, "end": 2.0}},
    "suturing_N1_001": {"second_annotation_without_last_region": True},
    "knot_tying_I1_001": {"cancelled_second_annotation": True},
}


def prepare(work, surgemark):
    ds = os.path.join(work, "dataset")
    shutil.rmtree(ds, ignore_errors=True)
    os.makedirs(ds)
    for s in SESSIONS:
        for ext in (".mcap", ".simulator.annotation.json"):
            shutil.copy(os.path.join(REPO, "sample_sessions", s + ext), ds)
    ap = os.path.join(ds, AUTOMATIC[0] + ".simulator.annotation.json")
    a = json.load(open(ap))
    [t for t in a["tracks"] if t["name"] == AUTOMATIC[1]][0]["read_only"] = True
    json.dump(a, open(ap, "w"), indent=2)
    exp = os.path.join(work, "export")
    shutil.rmtree(exp, ignore_errors=True)
    r = subprocess.run([surgemark, "export", "labelstudio", ds, "--out", exp, "--csv-url",
                        "/data/local-files/?d=export/"], check=True, capture_output=True, text=True)
    print(r.stdout + r.stderr, end="")
    return exp


def surgemes_of(result, from_name="surgemes"):
    return sorted([r for r in result if r["from_name"] == from_name], key=lambda r: r["value"]["start"])


def region(from_name, label, start, end, rid):
    return {"id": rid, "from_name": from_name, "to_name": "ts", "type": "timeserieslabels", "origin": "manual",
            "value": {"start": start, "end": end, "instant": False, "timeserieslabels": [label]}}


def edit(ls, project):
    by_session = {t["data"]["session_id"]: t for t in ls.tasks(project)}
    # suturing_E1_001: relabel, move, add in its annotation.
    t = by_session["suturing_E1_001"]
    ann = t["annotations"][0]
    e = EDITS["suturing_E1_001"]
    result = ann["result"]
    regs = surgemes_of(result)
    regs[e["relabel"]["index"]]["value"]["timeserieslabels"] = [e["relabel"]["label"]]
    mv = regs[e["move"]["index"]]["value"]
    mv["start"] += e["move"]["start"]
    mv["end"] += e["move"]["end"]
    a = e["add"]
    result.append(region(a["from_name"], a["label"], a["start"], a["end"], "added0001"))
    ls.api("PATCH", f"/api/annotations/{ann['id']}", {"result": result})
    # suturing_N1_001: a second annotation without the last surgeme region.
    t = by_session["suturing_N1_001"]
    first = t["annotations"][0]["result"]
    last = surgemes_of(first)[-1]
    second = [r for r in first if r is not last]
    ls.api("POST", f"/api/tasks/{t['id']}/annotations", {"result": second})
    # knot_tying_I1_001: a cancelled (skipped) second annotation.
    t = by_session["knot_tying_I1_001"]
    ls.api("POST", f"/api/tasks/{t['id']}/annotations", {"result": [], "was_cancelled": True})


def export_all(ls, project, out):
    files = {
        "export_quick.json": f"/api/projects/{project}/export?exportType=JSON",
        "export_min.json": f"/api/projects/{project}/export?exportType=JSON_MIN",
        "export.csv": f"/api/projects/{project}/export?exportType=CSV",
    }
    for name, path in files.items():
        open(os.path.join(out, name), "wb").write(ls.raw("GET", path))
    # Snapshots: as created with the defaults (predictions as ids, like the quick export), and with the
    # predictions themselves (the "predictions" option of Export → Create New Snapshot).
    snapshots = {
        "export_snapshot_ids.json": {"title": "surgemark fixtures, defaults"},
        "export_snapshot.json": {"title": "surgemark fixtures, with predictions",
                                 "serialization_options": {"predictions": {"only_id": False}}},
    }
    for name, body in snapshots.items():
        snap = ls.api("POST", f"/api/projects/{project}/exports", body)
        for _ in range(120):
            s = ls.api("GET", f"/api/projects/{project}/exports/{snap['id']}")
            if s["status"] == "completed":
                break
            if s["status"] == "failed":
                raise RuntimeError(f"snapshot export failed: {s}")
            time.sleep(1)
        else:
            raise RuntimeError("snapshot export did not complete in 120 s")
        data = ls.raw("GET", f"/api/projects/{project}/exports/{snap['id']}/download?exportType=JSON")
        open(os.path.join(out, name), "wb").write(data)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--surgemark", required=True, help="the surgemark binary")
    ap.add_argument("--venv", default="/tmp/lsvenv")
    ap.add_argument("--work", default="/tmp/ls_real")
    ap.add_argument("--port", type=int, default=8089)
    ap.add_argument("--out", default=os.path.join(REPO, "tests", "fixtures", "labelstudio", "real"))
    args = ap.parse_args()
    work = os.path.abspath(args.work)
    os.makedirs(work, exist_ok=True)
    os.makedirs(args.out, exist_ok=True)
    exp = prepare(work, os.path.abspath(args.surgemark))
    config = open(os.path.join(exp, "config.xml")).read()
    tasks = json.load(open(os.path.join(exp, "tasks.json")))
    shutil.copy(os.path.join(exp, "config.xml"), args.out)
    shutil.copy(os.path.join(exp, "tasks.json"), args.out)
    json.dump(EDITS, open(os.path.join(args.out, "edits.json"), "w"), indent=2)
    with LabelStudio(args.venv, work, args.port) as ls:
        project = ls.create_project("surgemark fixtures", config)
        ls.add_local_storage(project, exp)
        r = ls.import_tasks(project, tasks)
        print(f"project {project}: imported {r.get('task_count')} tasks, {r.get('annotation_count')} "
              f"annotations, {r.get('prediction_count')} predictions")
        edit(ls, project)
        export_all(ls, project, args.out)
        json.dump(ls.api("GET", "/api/version"), open(os.path.join(args.out, "versions.json"), "w"), indent=2)
    for name in sorted(os.listdir(args.out)):
        print(f"{os.path.join(args.out, name)}: {os.path.getsize(os.path.join(args.out, name))} bytes")


if __name__ == "__main__":
    main()
