#!/usr/bin/env python3
"""Statistics of the real JIGSAWS release that surgemark's simulator is calibrated against.

Reads a local copy of JIGSAWS (Gao et al., "JHU-ISI Gesture and Skill Assessment Working Set", M2CAI 2014)
built as ../shared/realdata/README.md describes and prints, per task, numbers only (no data rows) as JSON:

  python3 scripts/calibrate/calibrate_sim.py /work/realdata/jigsaws > tests/fixtures/calibration/jigsaws_stats.json

The same statistics are computed from simulated sessions by `surgemark::session::simulate::calibration`
(Rust), with the same definitions; keep the two in step (docs/simulator-calibration.md lists them):

- A trial is used when it has kinematics, a transcription and a meta row; its level is the self-proclaimed
  one (meta column 2), its surgeon the letter in its name.
- Transcription lines "start end Gk" are 1-based inclusive kinematics frames at 30 Hz: a gesture lasts
  (end - start + 1) / 30 s. The first labelled frame is the smallest start, the unlabelled tail is
  rows - largest end, an internal gap is start_{i+1} - end_i - 1 > 0 frames between consecutive segments.
- Tool-tip speed: |p_k - p_{k-1}| * 30 (m/s, reported in mm/s) over the labelled frames, from the patient-side
  positions; PSM1 is the right tool, columns 39-41 (in the data the block 39-57 is the right arm, whatever the
  dataset readme says: METHODS.md), PSM2 the left tool, columns 58-60; jaw angles are columns 57 and 76 (rad).
  Per trial: mean speed, fraction of frames slower than 5 mm/s ("still"), mean, 5th and 95th percentile of
  the jaw angle. Per level: median and quartiles of the per-trial values.
- Variance components of a per-trial value x (trial-level ANOVA, levels > surgeons > trials, unweighted):
  m_s the mean of surgeon s's trials, M_L the mean of level L's surgeon means, G the mean of the M_L;
  between_level = sum_L (M_L - G)^2 / (n_levels - 1); between_surgeon_within_level = sum_s (m_s - M_L(s))^2 /
  (n_surgeons - n_levels); within_surgeon = sum_t (x_t - m_s(t))^2 / (n_trials - n_surgeons); ratio =
  between_surgeon_within_level / between_level.

Quantiles are numpy's default (linear interpolation between order statistics), as the Rust side computes them.
"""

import json
import math
import os
import sys

import numpy as np

RATE = 30.0
TASKS = ["Suturing", "Knot_Tying", "Needle_Passing"]
LEVELS = ["E", "I", "N"]
STILL_M_S = 0.005
# 0-based column of x of each tool's position, and of its jaw angle.
TOOLS = {"PSM1": (38, 56), "PSM2": (57, 75)}


def quartiles(values):
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return None
    q25, med, q75 = np.quantile(v, [0.25, 0.5, 0.75])
    return {"n": int(v.size), "median": float(med), "q25": float(q25), "q75": float(q75)}


def spread(values):
    v = np.asarray(values, dtype=float)
    return {
        "n": int(v.size),
        "min": float(v.min()),
        "median": float(np.median(v)),
        "max": float(v.max()),
    }


def components(trials, key):
    """Variance components of trials[i][key] (see the module docstring)."""
    by_surgeon = {}
    for t in trials:
        by_surgeon.setdefault((t["level"], t["surgeon"]), []).append(t[key])
    m_s = {s: float(np.mean(v)) for s, v in by_surgeon.items()}
    levels = sorted({lv for lv, _ in m_s})
    m_l = {lv: float(np.mean([m for (l2, _), m in m_s.items() if l2 == lv])) for lv in levels}
    g = float(np.mean(list(m_l.values())))
    between_level = sum((m - g) ** 2 for m in m_l.values()) / (len(levels) - 1)
    between_surgeon = sum((m - m_l[s[0]]) ** 2 for s, m in m_s.items()) / (len(m_s) - len(levels))
    within = sum(
        (x - m_s[s]) ** 2 for s, v in by_surgeon.items() for x in v
    ) / (len(trials) - len(m_s))
    return {
        "level_means": m_l,
        "surgeons": len(m_s),
        "between_level": between_level,
        "between_surgeon_within_level": between_surgeon,
        "within_surgeon": within,
        "ratio": between_surgeon / between_level if between_level > 0 else None,
    }


def read_meta(path):
    meta = {}
    with open(path) as f:
        for line in f:
            parts = line.split()
            if len(parts) >= 2:
                meta[parts[0]] = parts[1]
    return meta


def read_transcription(path):
    segs = []
    with open(path) as f:
        for line in f:
            parts = line.split()
            if len(parts) >= 3:
                segs.append((int(parts[0]), int(parts[1]), parts[2]))
    segs.sort()
    return segs


def trial_stats(name, level, rows, segs):
    n = rows.shape[0]
    first = segs[0][0]
    last = max(e for _, e, _ in segs)
    gaps = [b[0] - a[1] - 1 for a, b in zip(segs, segs[1:])]
    labels = [g for _, _, g in segs]
    t = {
        "name": name,
        "surgeon": name.rsplit("_", 1)[1][0],
        "level": level,
        "rows": n,
        "recording_s": n / RATE,
        "labelled_s": (last - first + 1) / RATE,
        "log_labelled_s": math.log((last - first + 1) / RATE),
        "first_labelled_frame": first,
        "tail_frames": n - last,
        "max_gap_frames": max([0] + gaps),
        "segments": len(segs),
        "labels": labels,
        "durations": [(g, (e - s + 1) / RATE) for s, e, g in segs],
    }
    # Labelled frames, 0-based rows, clipped to the recording.
    lo, hi = first - 1, min(last, n)
    for tool, (px, jaw) in TOOLS.items():
        p = rows[lo:hi, px : px + 3]
        speed = np.linalg.norm(np.diff(p, axis=0), axis=1) * RATE
        j = rows[lo:hi, jaw]
        t[f"speed_{tool}"] = float(speed.mean()) * 1e3
        t[f"still_{tool}"] = float((speed < STILL_M_S).mean())
        t[f"jaw_mean_{tool}"] = float(j.mean())
        t[f"jaw_p05_{tool}"] = float(np.quantile(j, 0.05))
        t[f"jaw_p95_{tool}"] = float(np.quantile(j, 0.95))
    return t


def sequence_stats(trials, task):
    out = {
        "segments_per_trial": spread([t["segments"] for t in trials]),
        "ends_G6_G11": float(np.mean([t["labels"][-2:] == ["G6", "G11"] for t in trials])),
        "ends_G11": float(np.mean([t["labels"][-1] == "G11" for t in trials])),
        "starts_G1": float(np.mean([t["labels"][0] == "G1" for t in trials])),
    }
    if task != "Knot_Tying":
        out["trials_with_G9"] = float(np.mean(["G9" in t["labels"] for t in trials]))
        out["G8_per_trial"] = float(np.mean([t["labels"].count("G8") for t in trials]))
        out["G4_per_trial"] = float(np.mean([t["labels"].count("G4") for t in trials]))
    else:
        out["G13_per_trial"] = float(np.mean([t["labels"].count("G13") for t in trials]))
        out["G15_per_trial"] = float(np.mean([t["labels"].count("G15") for t in trials]))
    return out


def task_stats(root, task):
    tdir = os.path.join(root, task)
    meta = read_meta(os.path.join(tdir, f"meta_file_{task}.txt"))
    kin = os.path.join(tdir, "kinematics", "AllGestures")
    trn = os.path.join(tdir, "transcriptions")
    trials, skipped = [], []
    for name in sorted(meta):
        kp, tp = os.path.join(kin, name + ".txt"), os.path.join(trn, name + ".txt")
        if not (os.path.isfile(kp) and os.path.isfile(tp)) or os.path.getsize(kp) == 0:
            skipped.append(name)
            continue
        rows = np.loadtxt(kp, ndmin=2)
        segs = read_transcription(tp)
        trials.append(trial_stats(name, meta[name], rows, segs))

    by_level = {lv: [t for t in trials if t["level"] == lv] for lv in LEVELS}
    gestures = sorted({g for t in trials for g, _ in t["durations"]}, key=lambda g: int(g[1:]))
    out = {
        "trials": len(trials),
        "skipped": skipped,
        "trials_per_level": {lv: len(v) for lv, v in by_level.items()},
        "surgeons_per_level": {lv: len({t["surgeon"] for t in v}) for lv, v in by_level.items()},
        "gesture_duration_s": {
            g: {
                lv: quartiles([d for t in v for g2, d in t["durations"] if g2 == g])
                for lv, v in by_level.items()
            }
            for g in gestures
        },
        "per_level": {
            key: {lv: quartiles([t[key] for t in v]) for lv, v in by_level.items()}
            for key in ["recording_s", "labelled_s", "segments"]
            + [f"{k}_{tool}" for tool in TOOLS for k in ["speed", "still", "jaw_mean", "jaw_p05", "jaw_p95"]]
        },
        "variance": {
            key: components(trials, key)
            for key in ["log_labelled_s", "speed_PSM1", "speed_PSM2"]
        },
        "labelling": {
            "first_labelled_frame": spread([t["first_labelled_frame"] for t in trials]),
            "tail_frames": spread([t["tail_frames"] for t in trials]),
            "max_gap_frames": spread([t["max_gap_frames"] for t in trials]),
            "trials_with_gap_over_30_frames": sum(t["max_gap_frames"] > 30 for t in trials),
        },
        "sequence": sequence_stats(trials, task),
    }
    return out


def rounded(x):
    """Floats to 6 significant digits: the fixture stays readable and its numbers are far finer than any
    tolerance the test states."""
    if isinstance(x, float):
        return float(f"{x:.6g}")
    if isinstance(x, dict):
        return {k: rounded(v) for k, v in x.items()}
    if isinstance(x, list):
        return [rounded(v) for v in x]
    return x


def main():
    if len(sys.argv) != 2:
        sys.exit("usage: calibrate_sim.py JIGSAWS_DIR   (a local copy; see ../shared/realdata/README.md)")
    root = sys.argv[1]
    result = {
        "source": "JIGSAWS (Gao et al., M2CAI 2014), local copy; numbers only",
        "command": "python3 scripts/calibrate/calibrate_sim.py /work/realdata/jigsaws",
        "definitions": "scripts/calibrate/calibrate_sim.py docstring; docs/simulator-calibration.md",
        "tasks": {task: task_stats(root, task) for task in TASKS},
    }
    json.dump(rounded(result), sys.stdout, indent=1, sort_keys=False)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
