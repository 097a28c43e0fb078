#!/usr/bin/env python3
"""Times the Python peers of benches/core_a.rs on identical inputs and writes the ratio table.

Usage (from the repository root, after `cargo bench --bench core_a`):

    env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE python3 scripts/bench/core_a_python.py

It regenerates the benchmark inputs with the same splitmix64 / Box-Muller formulas as
benches/core_a.rs (module `inputs`), times each peer single-threaded and with 2 threads
(threadpoolctl limits BLAS and OpenMP), reads criterion's median estimates from
target/criterion/, and rewrites the core-a section of docs/benchmarks.md.
"""
import json
import os
import platform
import subprocess
import sys
import time
import warnings

import numpy as np
from threadpoolctl import threadpool_limits

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
CRITERION = os.path.join(ROOT, "target", "criterion")
DOC = os.path.join(ROOT, "docs", "benchmarks.md")
BEGIN, END = "<!-- core-a:begin -->", "<!-- core-a:end -->"

# ---------------------------------------------------------------- inputs (= benches/core_a.rs)
GOLDEN = np.uint64(0x9E3779B97F4A7C15)
M1 = np.uint64(0xBF58476D1CE4E5B9)
M2 = np.uint64(0x94D049BB133111EB)


def splitmix(seed, i):
    with np.errstate(over="ignore"):
        z = np.uint64(seed) + (i.astype(np.uint64) + np.uint64(1)) * GOLDEN
        z = (z ^ (z >> np.uint64(30))) * M1
        z = (z ^ (z >> np.uint64(27))) * M2
        return z ^ (z >> np.uint64(31))


def uniform(seed, i):
    return ((splitmix(seed, i) >> np.uint64(11)).astype(np.float64) + 0.5) * (1.0 / 9007199254740992.0)


def normals(seed, n, d):
    i = np.arange(n * d, dtype=np.uint64)
    u1 = uniform(seed, 2 * i)
    u2 = uniform(seed, 2 * i + 1)
    return (np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)).reshape(n, d)


def gmm_data(n, d):
    x = normals(1, n, d)
    rows = np.arange(n)[:, None] % 4
    cols = np.arange(d)[None, :] % 4
    return x + 3.0 * (rows == cols)


def gmm_init(k, d):
    means = np.array([[(2.5 if j % 4 == c % 4 else 0.0) + 0.1 for j in range(d)] for c in range(k)])
    return np.full(k, 1.0 / k), means, np.array([np.eye(d)] * k)


def kmeans_data(n, d):
    x = normals(2, n, d)
    c = (np.arange(n) % 8)[:, None].astype(float)
    j = np.arange(d)[None, :].astype(float)
    return x + 5.0 * np.sin(7.0 * c + 3.0 * j)


def gmr_model(k, d):
    means = np.zeros((k, d))
    covs = []
    for c in range(k):
        means[c, 0] = (c + 0.5) / k
        for j in range(1, d):
            means[c, j] = np.sin(c + j)
        i = np.arange(c * d * d, (c + 1) * d * d, dtype=np.uint64)
        u1, u2 = uniform(5, 2 * i), uniform(5, 2 * i + 1)
        a = (0.3 * np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)).reshape(d, d)
        covs.append(a @ a.T + 0.1 * np.eye(d))
    return np.full(k, 1.0 / k), means, np.array(covs)


# ---------------------------------------------------------------- peers
CLOCK = time.perf_counter


def time_it(fn, repeat, warmup=1):
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeat):
        t = CLOCK()
        fn()
        ts.append(CLOCK() - t)
    return float(np.median(ts))


def gmr_numpy(priors, means, covs, t):
    """Vectorised numpy GMR on input dim 0: mean and moment-matched covariance per query."""
    mu_t = means[:, 0]
    s_tt = covs[:, 0, 0]
    s_st = covs[:, 1:, 0]  # K x 6
    s_ss = covs[:, 1:, 1:]
    a = s_st / s_tt[:, None]  # regression K x 6
    cond = s_ss - a[:, :, None] * s_st[:, None, :]  # K x 6 x 6
    diff = t[:, None] - mu_t[None, :]  # q x K
    logp = np.log(priors)[None, :] - 0.5 * np.log(2 * np.pi * s_tt)[None, :] - 0.5 * diff ** 2 / s_tt[None, :]
    logp -= logp.max(axis=1, keepdims=True)
    beta = np.exp(logp)
    beta /= beta.sum(axis=1, keepdims=True)
    mk = means[None, :, 1:] + diff[:, :, None] * a[None, :, :]  # q x K x 6
    mean = np.einsum("qk,qko->qo", beta, mk)
    dev = mk - mean[:, None, :]
    cov = np.einsum("qk,kab->qab", beta, cond) + np.einsum("qk,qka,qkb->qab", beta, dev, dev)
    return mean, cov


def peers(threads):
    from dtaidistance import dtw_ndim
    from gmr import GMM
    from sklearn.cluster import KMeans
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.mixture import GaussianMixture

    warnings.simplefilter("ignore", ConvergenceWarning)
    global CLOCK
    # One thread: process CPU time (robust to other processes' load), as the Rust side.
    CLOCK = time.process_time if threads == 1 else time.perf_counter
    out = {}
    with threadpool_limits(threads):
        if threads == 1:
            a, b = normals(3, 2000, 20), normals(4, 2000, 20)
            out["dtw_full_sq"] = time_it(lambda: dtw_ndim.distance(a, b, use_c=True), 5)
            out["dtw_full_e"] = time_it(lambda: dtw_ndim.distance(a, b, use_c=True, inner_dist="euclidean"), 5)
            a, b = normals(6, 10000, 6), normals(7, 10000, 6)
            out["dtw_band_sq"] = time_it(lambda: dtw_ndim.distance(a, b, window=1001, use_c=True), 3)
            out["dtw_band_e"] = time_it(lambda: dtw_ndim.distance(a, b, window=1001, use_c=True, inner_dist="euclidean"), 3)
        x = gmm_data(100_000, 10)
        w0, m0, c0 = gmm_init(4, 10)
        p0 = np.array([np.linalg.inv(c) for c in c0])

        def gmm():
            GaussianMixture(4, tol=0.0, max_iter=100, weights_init=w0, means_init=m0, precisions_init=p0,
                            init_params="random_from_data", random_state=0).fit(x)

        out["gmm"] = time_it(gmm, 3 if threads == 1 else 1, warmup=0)
        xk = kmeans_data(100_000, 10)
        km_iters = []

        def km():
            r = KMeans(8, n_init=1, algorithm="lloyd", random_state=0).fit(xk)
            km_iters.append(int(r.n_iter_))

        out["kmeans_pp"] = time_it(km, 7)
        out["kmeans_pp_iters"] = km_iters[-1]
        init = xk[:8].copy()
        km_g = []

        def km_given():
            r = KMeans(8, n_init=1, algorithm="lloyd", init=init).fit(xk)
            km_g.append(int(r.n_iter_))

        out["kmeans_given"] = time_it(km_given, 7)
        out["kmeans_given_iters"] = km_g[-1]
        pr, mu, cv = gmr_model(8, 7)
        t = np.linspace(0.0, 1.0, 10000)
        out["gmr_numpy"] = time_it(lambda: gmr_numpy(pr, mu, cv, t), 20)
        g = GMM(n_components=8, priors=pr, means=mu, covariances=cv)
        out["gmr_pkg_means"] = time_it(lambda: g.predict(np.array([0]), t[:, None]), 10)
        if threads == 1:
            # gmr's mean + covariance is one condition() per query: timed on 1000 queries, scaled.
            def cond_loop():
                for q in t[:1000]:
                    g.condition([0], np.array([q])).to_mvn()

            out["gmr_pkg_cond_1000"] = time_it(cond_loop, 1)
            # Cross-check: the numpy version agrees with gmr.
            m_np, c_np = gmr_numpy(pr, mu, cv, t[:50])
            for i in range(50):
                mvn = g.condition([0], np.array([t[i]])).to_mvn()
                assert np.allclose(mvn.mean, m_np[i], atol=1e-10) and np.allclose(mvn.covariance, c_np[i], atol=1e-10)
    return out


# ---------------------------------------------------------------- criterion
def crit(group, bench):
    path = os.path.join(CRITERION, group, bench, "new", "estimates.json")
    try:
        with open(path) as f:
            return json.load(f)["median"]["point_estimate"] * 1e-9
    except FileNotFoundError:
        return None


def fmt(s):
    if s is None:
        return "—"
    if s >= 1:
        return f"{s:.2f} s"
    if s >= 1e-3:
        return f"{s * 1e3:.1f} ms"
    return f"{s * 1e6:.0f} µs"


def ratio(r, p):
    return "—" if r is None or p is None else f"{r / p:.3f}"


def main():
    # `--peers-json FILE` reuses the peer timings printed (last line) by an earlier run, so the
    # table can be refreshed after new criterion runs without re-timing the peers.
    usage = (
        "usage: core_a_python.py [--peers-json FILE]\n"
        "Times the Python peers of benches/core_a.rs (about 3 minutes), reads criterion's medians from\n"
        "target/criterion (run `cargo bench --bench core_a` first) and rewrites the core-a table in\n"
        "docs/benchmarks.md. --peers-json FILE reuses the peer times from the last line of an earlier\n"
        "run's output instead of timing the peers again."
    )
    if len(sys.argv) > 1 and sys.argv[1] in ("-h", "--help"):
        print(usage)
        return
    if len(sys.argv) not in (1, 3) or (len(sys.argv) == 3 and sys.argv[1] != "--peers-json"):
        sys.exit(usage)
    if len(sys.argv) == 3 and sys.argv[1] == "--peers-json":
        with open(sys.argv[2]) as f:
            saved = json.loads(f.read().strip().splitlines()[-1])
        p1, p2 = saved["peers_1"], saved["peers_2"]
        reused = f" Peer times reused from an earlier run of this script (`--peers-json {os.path.basename(sys.argv[2])}`)."
    else:
        reused = ""
        p1 = peers(1)
        p2 = peers(2)
    rows = []
    rows.append(("DTW n = m = 2000, d = 20, full, squared-Euclidean-sqrt cost", "dtaidistance C `dtw_ndim.distance(use_c=True)`",
                 crit("dtw_n2000_d20_full", "sqeuclidean_sqrt"), p1["dtw_full_sq"], None, None, 0.5))
    rows.append(("DTW n = m = 2000, d = 20, full, Euclidean cost (paper)", "dtaidistance C, `inner_dist='euclidean'`",
                 crit("dtw_n2000_d20_full", "euclidean"), p1["dtw_full_e"], None, None, 0.5))
    rows.append(("DTW n = m = 10 000, d = 6, band r = 1000, squared-Euclidean-sqrt", "dtaidistance C, `window=1001`",
                 crit("dtw_n10000_d6_band10pct", "sqeuclidean_sqrt"), p1["dtw_band_sq"], None, None, 0.5))
    rows.append(("DTW n = m = 10 000, d = 6, band r = 1000, Euclidean (paper)", "dtaidistance C, `window=1001, inner_dist='euclidean'`",
                 crit("dtw_n10000_d6_band10pct", "euclidean"), p1["dtw_band_e"], None, None, 0.5))
    rows.append(("GMM EM n = 100 000, d = 10, K = 4, 100 fixed iterations (given initial parameters)", "scikit-learn `GaussianMixture(tol=0, max_iter=100)`",
                 crit("gmm_em_n100k_d10_k4_100it", "threads=1"), p1["gmm"], crit("gmm_em_n100k_d10_k4_100it", "threads=2"), p2["gmm"], 0.2))
    rows.append((f"k-means++ and Lloyd to convergence, n = 100 000, d = 10, K = 8 (sklearn: {p1['kmeans_pp_iters']} iterations)", "scikit-learn `KMeans(n_init=1, algorithm='lloyd')`",
                 crit("kmeans_pp_lloyd_n100k_d10_k8", "threads=1"), p1["kmeans_pp"], crit("kmeans_pp_lloyd_n100k_d10_k8", "threads=2"), p2["kmeans_pp"], 0.5))
    rows.append((f"Lloyd to convergence from the same 8 initial centres (sklearn: {p1['kmeans_given_iters']} iterations)", "scikit-learn `KMeans(init=X[:8], algorithm='lloyd')`",
                 crit("kmeans_lloyd_given_init_n100k_d10_k8", "threads=1"), p1["kmeans_given"], crit("kmeans_lloyd_given_init_n100k_d10_k8", "threads=2"), p2["kmeans_given"], 0.5))
    rows.append(("GMR mean + covariance, 10 000 queries, K = 8, 1 → 6", "vectorised numpy (mean + moment-matched covariance)",
                 crit("gmr_q10k_k8_1to6", "threads=1"), p1["gmr_numpy"], crit("gmr_q10k_k8_1to6", "threads=2"), p2["gmr_numpy"], 0.25))
    rows.append(("GMR (same), against the gmr package's `predict` (means only)", "gmr 2.0 `GMM.predict([0], T)`",
                 crit("gmr_q10k_k8_1to6", "threads=1"), p1["gmr_pkg_means"], crit("gmr_q10k_k8_1to6", "threads=2"), p2["gmr_pkg_means"], 0.25))
    rows.append(("GMR (same), against gmr's `condition(...).to_mvn()` per query (mean + covariance; 1000 queries timed ×10)", "gmr 2.0",
                 crit("gmr_q10k_k8_1to6", "threads=1"), p1["gmr_pkg_cond_1000"] * 10, None, None, 0.25))
    lines = ["| operation | peer | surgemark 1 thread | peer 1 thread | ratio | surgemark 2 threads | peer 2 threads | ratio | target | met |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, peer, r1, q1, r2, q2, target in rows:
        met = "—" if r1 is None else ("yes" if r1 / q1 <= target and (r2 is None or q2 is None or r2 / q2 <= target) else "no")
        lines.append(f"| {name} | {peer} | {fmt(r1)} | {fmt(q1)} | {ratio(r1, q1)} | {fmt(r2)} | {fmt(q2)} | {ratio(r2, q2)} | ≤ {target} | {met} |")
    load = os.getloadavg()
    cpu = subprocess.run(["sh", "-c", "grep -m1 'model name' /proc/cpuinfo | cut -d: -f2"], capture_output=True, text=True).stdout.strip()
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    table = "\n".join(lines)
    gmr_wall_1 = crit("gmr_q10k_k8_1to6", "wall_threads=1")
    gmr_wall_2 = crit("gmr_q10k_k8_1to6", "threads=2")
    gmr_note = ""
    if gmr_wall_1 is not None and gmr_wall_2 is not None:
        gmr_note = (f"\nGMR wall time in the same criterion run: 1 thread {fmt(gmr_wall_1)}, 2 threads {fmt(gmr_wall_2)} "
                    "(the 2-thread path must never be slower than 1 thread).\n")
    section = f"""{BEGIN}
## core-a: DTW, k-means, GMM, GMR

Measured {stamp} on {cpu} ({os.cpu_count()} cores), Python {platform.python_version()}; load average at the end
of the Python run: {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (the machine is shared with other engineers
compiling, so absolute times are noisy; the ratios compare runs made minutes apart).
Single-thread columns are **process CPU time** (criterion with a `CLOCK_PROCESS_CPUTIME_ID` measurement;
`time.process_time` for the peers), which other processes' load inflates far less than wall time; 2-thread
columns are wall time (so they suffer from the load).
surgemark times are criterion medians (`cargo bench --bench core_a`), peer times medians of repeated runs
(`env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE python3 scripts/bench/core_a_python.py`), both on identical inputs
(the splitmix64 generator in `benches/core_a.rs` and the script). Ratio = surgemark / peer (lower is better).{reused}
DTW has one sequence pair, so it is single-threaded on both sides; "2 threads" means rayon's pool with 2 threads
for surgemark and threadpoolctl(2) (BLAS and OpenMP) for the peers.

{table}
{gmr_note}{END}"""
    text = open(DOC).read() if os.path.exists(DOC) else "# Benchmarks\n"
    if BEGIN in text and END in text:
        text = text[: text.index(BEGIN)] + section + text[text.index(END) + len(END):]
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    with open(DOC, "w") as f:
        f.write(text)
    print(table)
    json.dump({"peers_1": p1, "peers_2": p2}, sys.stdout)
    print()


if __name__ == "__main__":
    main()
