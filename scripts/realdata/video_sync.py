#!/usr/bin/env python3
"""Check that each JIGSAWS trial's kinematics and video are the same recording.

Reads a local copy of the release (never committed) and prints, per trial with a capture1 video: the video's
frame count (decoded), the kinematics rows, the last labelled frame of the transcription, the correlation at lag 0
between the video's motion (mean absolute difference of consecutive 64x48 grey frames) and the summed tool-tip
speeds of the two slave arms (columns 39-41 and 58-60, differenced), both smoothed over 15 frames, and the best
correlation within +-300 frames with its lag (kinematics frame = video frame + lag).

    python3 scripts/realdata/video_sync.py ../realdata/jigsaws Suturing Knot_Tying Needle_Passing

Needs numpy and ffmpeg. docs/segmentation.md quotes its output (Knot_Tying_F005: 1379 video frames, 1849 rows).
"""
import glob
import os
import subprocess
import sys

import numpy as np


def video_motion(path, w=64, h=48):
    raw = subprocess.run(["ffmpeg", "-v", "error", "-i", path, "-vf", f"scale={w}:{h},format=gray",
                          "-f", "rawvideo", "-"], capture_output=True, check=True).stdout
    v = np.frombuffer(raw, np.uint8).reshape(-1, h, w).astype(float)
    return np.r_[0.0, np.abs(np.diff(v, axis=0)).mean(axis=(1, 2))]


def tip_speed(path):
    x = np.loadtxt(path)
    s = sum(np.linalg.norm(np.diff(x[:, c:c + 3], axis=0), axis=1) for c in (38, 57))
    return np.r_[0.0, s]


def z(a):
    a = np.convolve(a, np.ones(15) / 15, "same")
    return (a - a.mean()) / a.std()


def main():
    root, tasks = sys.argv[1], sys.argv[2:] or ["Suturing", "Knot_Tying", "Needle_Passing"]
    print("task trial video_frames kinematics_rows last_labelled corr_lag0 best_corr best_lag")
    for task in tasks:
        for kp in sorted(glob.glob(f"{root}/{task}/kinematics/AllGestures/*.txt")):
            trial = os.path.basename(kp)[:-4]
            vp = f"{root}/{task}/video/{trial}_capture1.avi"
            tp = f"{root}/{task}/transcriptions/{trial}.txt"
            if not (os.path.exists(vp) and os.path.exists(tp)):
                print(task, trial, "no video or no transcription")
                continue
            m, k = z(video_motion(vp)), z(tip_speed(kp))
            res = []
            for lag in range(-300, 301, 5):
                i0, i1 = max(0, -lag), min(len(m), len(k) - lag)
                if i1 - i0 >= 300:
                    res.append((np.corrcoef(m[i0:i1], k[i0 + lag:i1 + lag])[0, 1], lag))
            c0 = next(c for c, lag in res if lag == 0)
            cb, lb = max(res)
            words = open(tp).read().split()
            last = int(words[-2]) if len(words) >= 2 else 0
            print(task, trial, len(m), len(k), last, f"{c0:.3f}", f"{cb:.3f}", lb, flush=True)


if __name__ == "__main__":
    main()
