#!/usr/bin/env python3
"""Skill from the structure of the motion, per gesture, on a local copy of JIGSAWS (Gao et al.,
M2CAI 2014), leave-one-user-out with every hyperparameter chosen by nested leave-one-user-out on
the training users only.

    python3 scripts/skill/gesture_skill.py /path/to/jigsaws [Suturing Knot_Tying ...]

Reads <root>/<Task>/kinematics/AllGestures/*.txt (76 columns, 30 Hz), transcriptions/*.txt
("start end Gk", frames 1-based, inclusive) and meta_file_<Task>.txt (trial, N/I/E, GRS, ...).
Input to the features: the manual gesture transcription and, per patient-side arm, the tool-tip
position (columns 39-41, 58-60) and the gripper angle (57, 76) -- the channels `surgemark table1`
gives its skill model. Prints a table of models × feature sets: pooled accuracy against the
self-proclaimed level, per surgeon, and against GRS-based levels. Commits no data; prints numbers.
"""
import sys
import os
import itertools
import numpy as np
import warnings
warnings.filterwarnings("ignore")
from collections import defaultdict

RATE = 30.0
LEVELS = ["E", "I", "N"]
# GRS-based levels (total of six 1..5 items, 6..30): fixed before looking at any classifier.
GRS_CUTS = (15, 22)  # <=15 novice, 16..22 intermediate, >=23 expert


def grs_level(g):
    return "N" if g <= GRS_CUTS[0] else ("I" if g <= GRS_CUTS[1] else "E")


def load_task(root, task):
    d = os.path.join(root, task)
    meta = {}
    with open(os.path.join(d, f"meta_file_{task}.txt")) as f:
        for line in f:
            p = line.split()
            if len(p) >= 3:
                meta[p[0]] = (p[1], int(p[2]))
    trials = []
    for tid in sorted(meta):
        kf = os.path.join(d, "kinematics", "AllGestures", tid + ".txt")
        tf = os.path.join(d, "transcriptions", tid + ".txt")
        if not (os.path.exists(kf) and os.path.exists(tf)):
            continue
        k = np.loadtxt(kf)
        segs = []
        with open(tf) as f:
            for line in f:
                p = line.split()
                if len(p) >= 3:
                    segs.append((int(p[0]) - 1, int(p[1]) - 1, p[2]))
        segs = [(a, min(b, len(k) - 1), g) for a, b, g in segs if a < len(k)]
        x = np.column_stack([k[:, 38:41], k[:, 57:60], k[:, 56], k[:, 75]])
        trials.append(dict(id=tid, surgeon=tid.split("_")[-1][0], skill=meta[tid][0],
                           grs=meta[tid][1], x=x, segs=segs))
    return trials


def speeds(x):
    """Per frame: speed of each tool tip (m/s) and |jaw angular speed| (rad/s), central differences."""
    v = np.gradient(x, axis=0) * RATE
    return np.column_stack([np.linalg.norm(v[:, 0:3], axis=1), np.linalg.norm(v[:, 3:6], axis=1),
                            np.abs(v[:, 6]), np.abs(v[:, 7])])


IDLE = 0.005  # m/s: both tips slower than 5 mm/s


def trial_features(t, vocab):
    """Named feature families of one trial (dict family -> vector)."""
    x, segs = t["x"], t["segs"]
    a, b = segs[0][0], segs[-1][1]
    T = (b - a + 1) / RATE
    s = speeds(x)
    task = slice(a, b + 1)
    f = {}
    # Global statistics (METHODS.md: at best 61 % with these alone).
    f["global"] = np.array([np.log(T), np.log(s[task, 0].mean()), np.log(s[task, 1].mean()),
                            np.log(s[task, 2].mean() + 1e-3), np.log(s[task, 3].mean() + 1e-3),
                            np.mean((s[task, 0] < IDLE) & (s[task, 1] < IDLE))])
    # Sequence structure: number of segments, extra gestures.
    n = len(segs)
    counts = np.array([sum(1 for sg in segs if sg[2] == g) for g in vocab], float)
    f["counts"] = np.concatenate([[np.log(n)], np.log1p(counts)])
    # Per gesture: share of the task time, mean log duration, per-arm speed, jaw activity, idle.
    frac, lndur, sp1, sp2, jw1, jw2, idle = ([] for _ in range(7))
    for g in vocab:
        mine = [(p, q) for p, q, h in segs if h == g]
        if not mine:
            frac.append(0.0)
            for L in (lndur, sp1, sp2, jw1, jw2, idle):
                L.append(np.nan)
            continue
        fr = np.concatenate([np.arange(p, q + 1) for p, q in mine])
        frac.append(len(fr) / RATE / T)
        lndur.append(np.mean([np.log((q - p + 1) / RATE) for p, q in mine]))
        sp1.append(np.log(s[fr, 0].mean() + 1e-4))
        sp2.append(np.log(s[fr, 1].mean() + 1e-4))
        jw1.append(np.log(s[fr, 2].mean() + 1e-3))
        jw2.append(np.log(s[fr, 3].mean() + 1e-3))
        idle.append(np.mean((s[fr, 0] < IDLE) & (s[fr, 1] < IDLE)))
    f["frac"] = np.array(frac)
    f["dur"] = np.array(lndur)
    f["speed"] = np.array(sp1 + sp2)
    f["jaw"] = np.array(jw1 + jw2)
    f["idle"] = np.array(idle)
    # Normalised per gesture: speed relative to the trial's own mean speed (how the surgeon's
    # tempo is distributed over the phases), path length per occurrence, and smoothness as the
    # RMS acceleration over the mean speed (both tips; units 1/s).
    acc = np.gradient(np.gradient(x[:, :6], axis=0), axis=0) * RATE * RATE
    am = np.column_stack([np.linalg.norm(acc[:, 0:3], axis=1), np.linalg.norm(acc[:, 3:6], axis=1)])
    vt = s[task, 0:2].sum(axis=1).mean()
    rel, path, jerk = [], [], []
    for g in vocab:
        mine = [(p, q) for p, q, h in segs if h == g]
        if not mine:
            rel.append(np.nan); path.append(np.nan); jerk.append(np.nan)
            continue
        fr = np.concatenate([np.arange(p, q + 1) for p, q in mine])
        v = s[fr, 0:2].sum(axis=1)
        rel.append(np.log(v.mean() / vt + 1e-3))
        path.append(np.log(v.sum() / RATE / len(mine) + 1e-4))
        jerk.append(np.log(np.sqrt((am[fr] ** 2).sum(axis=1).mean()) / (v.mean() + 1e-4)))
    f["relspeed"] = np.array(rel)
    f["path"] = np.array(path)
    f["smooth"] = np.array(jerk)
    return f


def design(trials, vocab, families):
    X = []
    for t in trials:
        f = t["_f"]
        X.append(np.concatenate([f[k] for k in families]))
    return np.array(X, float)


# ---------------------------------------------------------------- models (numpy + scikit-learn)
from sklearn.discriminant_analysis import LinearDiscriminantAnalysis
from sklearn.linear_model import LogisticRegression, Ridge
from sklearn.neighbors import KNeighborsClassifier
from sklearn.svm import LinearSVC
from sklearn.neighbors import NearestCentroid


class Prep:
    """Impute a gesture never seen in a trial by the training mean, standardise on training."""

    def fit(self, X):
        self.mu = np.nanmean(X, axis=0)
        self.mu = np.where(np.isnan(self.mu), 0.0, self.mu)
        Xi = np.where(np.isnan(X), self.mu, X)
        self.sd = Xi.std(axis=0)
        self.sd = np.where(self.sd < 1e-9, 1.0, self.sd)
        return self

    def __call__(self, X):
        return (np.where(np.isnan(X), self.mu, X) - self.mu) / self.sd


def make(kind, h):
    if kind == "centroid":
        return NearestCentroid(shrink_threshold=h if h > 0 else None)
    if kind == "lda":
        return LinearDiscriminantAnalysis(solver="lsqr", shrinkage=h)
    if kind == "logreg":
        return LogisticRegression(C=h, max_iter=5000)
    if kind == "knn":
        return KNeighborsClassifier(n_neighbors=h)
    if kind == "svm":
        return LinearSVC(C=h, max_iter=20000)
    if kind == "ordinal":
        return OrdinalRidge(h)
    raise ValueError(kind)


class OrdinalRidge:
    """Ridge regression of the level as E=2, I=1, N=0, rounded to the nearest level."""

    def __init__(self, alpha):
        self.m = Ridge(alpha=alpha)

    def fit(self, X, y):
        self.m.fit(X, np.array([2 - LEVELS.index(v) for v in y], float))
        return self

    def predict(self, X):
        r = np.clip(np.rint(self.m.predict(X)), 0, 2).astype(int)
        return np.array([LEVELS[2 - v] for v in r])


GRIDS = {
    "centroid": [0.0, 0.2, 0.5, 1.0],
    "lda": [0.1, 0.3, 0.5, 0.7, 0.9],
    "knn": [1, 3, 5, 7],
    "svm": [0.003, 0.01, 0.03, 0.1],
}
if "--slow" in sys.argv:
    GRIDS["logreg"] = [0.01, 0.03, 0.1, 0.3, 1.0]
    GRIDS["ordinal"] = [1.0, 10.0, 30.0, 100.0]


def fit_predict(kind, h, Xtr, ytr, Xte):
    p = Prep().fit(Xtr)
    m = make(kind, h).fit(p(Xtr), ytr)
    return m.predict(p(Xte))


def louo(trials, X, y, predict):
    """Outer leave-one-user-out: predict(train_idx, test_idx) -> labels."""
    users = sorted(set(t["surgeon"] for t in trials))
    pred = np.empty(len(trials), dtype=object)
    for u in users:
        te = np.array([i for i, t in enumerate(trials) if t["surgeon"] == u])
        tr = np.array([i for i, t in enumerate(trials) if t["surgeon"] != u])
        pred[te] = predict(tr, te)
    return pred


def nested(trials, X, y, kind, grid, fams_choices=None):
    """Outer LOUO; inside each fold the hyperparameter (and feature families, if given) chosen by
    LOUO over the training users only (ties: the first in grid order)."""
    def predict(tr, te):
        sub = [trials[i] for i in tr]
        best, best_acc = None, -1
        for fams in (fams_choices or [None]):
            Xf = X if fams is None else X[fams]
            for h in grid:
                p = louo(sub, Xf[tr], y[tr],
                         lambda a, b: fit_predict(kind, h, Xf[tr][a], y[tr][a], Xf[tr][b]))
                acc = np.mean(p == y[tr])
                if acc > best_acc + 1e-12:
                    best, best_acc = (fams, h), acc
        fams, h = best
        Xf = X if fams is None else X[fams]
        return fit_predict(kind, h, Xf[tr], y[tr], Xf[te])
    return louo(trials, X, y, predict)


def report(name, trials, pred, y):
    users = sorted(set(t["surgeon"] for t in trials))
    grs = np.array([grs_level(t["grs"]) for t in trials])
    per = " ".join(f"{u}:{sum(1 for i, t in enumerate(trials) if t['surgeon'] == u and pred[i] == y[i])}/"
                   f"{sum(1 for t in trials if t['surgeon'] == u)}" for u in users)
    print(f"{name:<44} {100*np.mean(pred == y):5.1f} %  vs GRS {100*np.mean(pred == grs):5.1f} %  {per}")
    return np.mean(pred == y)


def markov_predict(trials, tr, te, alpha=0.5):
    """Per-level first-order Markov chain over the gesture sequence (additive smoothing alpha)."""
    vocab = sorted({g for t in trials for _, _, g in t["segs"]}) + ["<s>", "</s>"]
    ix = {g: i for i, g in enumerate(vocab)}
    M = {}
    for lv in LEVELS:
        c = np.full((len(vocab), len(vocab)), alpha)
        for i in tr:
            if trials[i]["skill"] != lv:
                continue
            seq = ["<s>"] + [g for _, _, g in trials[i]["segs"]] + ["</s>"]
            for a, b in zip(seq, seq[1:]):
                c[ix[a], ix[b]] += 1
        M[lv] = np.log(c / c.sum(axis=1, keepdims=True))
    out = []
    for i in te:
        seq = ["<s>"] + [g for _, _, g in trials[i]["segs"]] + ["</s>"]
        ll = {lv: sum(M[lv][ix[a], ix[b]] for a, b in zip(seq, seq[1:])) for lv in LEVELS}
        out.append(max(ll, key=ll.get))
    return np.array(out)


def main():
    root = sys.argv[1]
    tasks = [a for a in sys.argv[2:] if not a.startswith("--")] or ["Suturing", "Knot_Tying"]
    FAMS = ["global", "counts", "frac", "dur", "speed", "jaw", "idle", "relspeed", "path", "smooth"]
    for task in tasks:
        trials = load_task(root, task)
        vocab = sorted({g for t in trials for _, _, g in t["segs"]})
        for t in trials:
            t["_f"] = trial_features(t, vocab)
        y = np.array([t["skill"] for t in trials])
        print(f"\n== {task}: {len(trials)} trials, levels "
              f"{ {l: int(sum(y == l)) for l in LEVELS} }, gestures {vocab}")
        print(f"majority {100*max(np.mean(y == l) for l in LEVELS):.1f} %; self-proclaimed = GRS level for "
              f"{sum(1 for t in trials if grs_level(t['grs']) == t['skill'])}/{len(trials)}")
        widths = {k: len(trials[0]["_f"][k]) for k in FAMS}
        col = {}
        o = 0
        for k in FAMS:
            col[k] = np.arange(o, o + widths[k])
            o += widths[k]
        X = design(trials, vocab, FAMS)
        # Markov chain over gesture sequences (a per-level 'HMM' whose states are the gestures).
        report("markov chain of gestures (alpha 0.5)", trials,
               louo(trials, X, y, lambda tr, te: markov_predict(trials, tr, te)), y)
        sets = {
            "global": ["global"],
            "global+counts": ["global", "counts"],
            "frac+dur": ["frac", "dur"],
            "speed+jaw": ["speed", "jaw"],
            "frac+dur+speed": ["frac", "dur", "speed"],
            "relspeed+path+smooth": ["relspeed", "path", "smooth"],
            "global+relspeed+path+smooth": ["global", "relspeed", "path", "smooth"],
            "all": FAMS,
        }
        results = {}
        for sname, fams in (sets.items() if "--select-only" not in sys.argv else []):
            cols = np.concatenate([col[k] for k in fams])
            for kind, grid in GRIDS.items():
                pred = nested(trials, X[:, cols], y, kind, grid)
                results[(sname, kind)] = report(f"{kind:<9} {sname}", trials, pred, y)
        if "--select" in sys.argv or "--select-only" in sys.argv:
            # Feature families also chosen inside (nested): every set above is a candidate.
            for kind in ["svm", "lda", "centroid", "knn"]:
                choices = [np.concatenate([col[k] for k in f]) for f in sets.values()]
                pred = nested(trials, X, y, kind, GRIDS[kind],
                              fams_choices=[(slice(None), c) for c in choices])
                report(f"{kind:<9} families by inner LOUO", trials, pred, y)


if __name__ == "__main__":
    main()
