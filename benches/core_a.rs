//! Benchmarks for core-a (DTW, k-means, GMM, GMR): the rows of issue #3's speed table.
//! `scripts/bench/core_a_python.py` times the Python peers on identical inputs (the same
//! generator, re-implemented there) and writes the ratio table into docs/benchmarks.md.
//!
//! Run: `cargo bench --bench core_a` (each operation at 1 and 2 rayon threads).
//!
//! The machine is shared with other engineers' builds, so wall-clock times of one thread
//! depend on the load. Single-threaded rows are therefore measured in process CPU time
//! ([`ProcessCpuTime`], `CLOCK_PROCESS_CPUTIME_ID`; the peer script uses `time.process_time`),
//! which a loaded machine inflates much less; the 2-thread rows are wall-clock times.

use std::hint::black_box;
use std::time::Duration;

use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{Criterion, criterion_group, criterion_main};
use surgemark::core::dtw::{Dtw, LocalCost};
use surgemark::core::gmm::{GaussianMixture, GmmInit, GmmModel};
use surgemark::core::gmr::Gmr;
use surgemark::core::kmeans::{KMeans, KMeansInit};
use surgemark::core::linalg::Matrix;

/// Deterministic inputs shared with scripts/bench/core_a_python.py.
mod inputs {
    use super::Matrix;

    const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

    /// splitmix64 of counter `i` in stream `seed`.
    pub fn splitmix(seed: u64, i: u64) -> u64 {
        let mut z = seed.wrapping_add(i.wrapping_add(1).wrapping_mul(GOLDEN));
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in (0, 1).
    pub fn uniform(seed: u64, i: u64) -> f64 {
        ((splitmix(seed, i) >> 11) as f64 + 0.5) * (1.0 / 9_007_199_254_740_992.0)
    }

    /// Standard normal (Box–Muller on two uniforms).
    pub fn normal(seed: u64, i: u64) -> f64 {
        let u1 = uniform(seed, 2 * i);
        let u2 = uniform(seed, 2 * i + 1);
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    pub fn normals(seed: u64, n: usize, d: usize) -> Matrix {
        let v = (0..n * d).map(|i| normal(seed, i as u64)).collect();
        Matrix::new(n, d, v).expect("n × d")
    }

    /// GMM data: 4 clusters, cluster `i % 4` shifted by 3 in the features `j` with `j % 4 == i % 4`.
    pub fn gmm_data(n: usize, d: usize) -> Matrix {
        let mut x = normals(1, n, d);
        for i in 0..n {
            for j in 0..d {
                if j % 4 == i % 4 {
                    let v = x.get(i, j) + 3.0;
                    x.set(i, j, v);
                }
            }
        }
        x
    }

    /// Initial GMM parameters: equal weights, means 2.5 in the cluster's features + 0.1, identity.
    pub fn gmm_init(k: usize, d: usize) -> (Vec<f64>, Matrix, Vec<Matrix>) {
        let mut means = Matrix::zeros(k, d);
        for c in 0..k {
            for j in 0..d {
                means.set(c, j, if j % 4 == c % 4 { 2.5 } else { 0.0 } + 0.1);
            }
        }
        let mut eye = Matrix::zeros(d, d);
        for i in 0..d {
            eye.set(i, i, 1.0);
        }
        (vec![1.0 / k as f64; k], means, vec![eye; k])
    }

    /// k-means data: 8 clusters with centres 5 sin(7c + 3j), plus standard normal noise.
    pub fn kmeans_data(n: usize, d: usize) -> Matrix {
        let mut x = normals(2, n, d);
        for i in 0..n {
            let c = (i % 8) as f64;
            for j in 0..d {
                let v = x.get(i, j) + 5.0 * (7.0 * c + 3.0 * j as f64).sin();
                x.set(i, j, v);
            }
        }
        x
    }

    /// GMR model: K components over (time, 6 outputs); means (k + ½)/K in time and
    /// sin(k + j) elsewhere; covariances A Aᵀ + 0.1 I with A = 0.3 · normal(seed 5).
    pub fn gmr_model(k: usize, d: usize) -> (Vec<f64>, Matrix, Vec<Matrix>) {
        let mut means = Matrix::zeros(k, d);
        let mut covs = Vec::with_capacity(k);
        for c in 0..k {
            means.set(c, 0, (c as f64 + 0.5) / k as f64);
            for j in 1..d {
                means.set(c, j, ((c + j) as f64).sin());
            }
            let a: Vec<f64> = (0..d * d)
                .map(|i| 0.3 * normal(5, (c * d * d + i) as u64))
                .collect();
            let mut cov = Matrix::zeros(d, d);
            for i in 0..d {
                for j in 0..d {
                    let v: f64 = (0..d).map(|l| a[i * d + l] * a[j * d + l]).sum();
                    cov.set(i, j, v + if i == j { 0.1 } else { 0.0 });
                }
            }
            covs.push(cov);
        }
        (vec![1.0 / k as f64; k], means, covs)
    }

    /// GMR queries: q times evenly spaced in [0, 1].
    pub fn gmr_queries(q: usize) -> Matrix {
        Matrix::new(q, 1, (0..q).map(|i| i as f64 / (q - 1) as f64).collect()).expect("q × 1")
    }
}

/// Process CPU time (all threads of the process) as a criterion measurement.
pub struct ProcessCpuTime;

fn process_cpu_now() -> Duration {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid timespec to write into; the clock id is a constant.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_PROCESS_CPUTIME_ID)");
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

static WALL: WallTime = WallTime;

impl Measurement for ProcessCpuTime {
    type Intermediate = Duration;
    type Value = Duration;
    fn start(&self) -> Duration {
        process_cpu_now()
    }
    fn end(&self, i: Duration) -> Duration {
        process_cpu_now().saturating_sub(i)
    }
    fn add(&self, a: &Duration, b: &Duration) -> Duration {
        *a + *b
    }
    fn zero(&self) -> Duration {
        Duration::ZERO
    }
    fn to_f64(&self, v: &Duration) -> f64 {
        v.as_nanos() as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        WALL.formatter()
    }
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
}

fn bench_gmm<T: Measurement>(c: &mut Criterion<T>, threads_list: &[usize]) {
    let (n, d, k) = (100_000, 10, 4);
    let x = inputs::gmm_data(n, d);
    let (w, m, cov) = inputs::gmm_init(k, d);
    let gm = GaussianMixture::new(k)
        .tol(0.0)
        .max_iter(100)
        .init(GmmInit::Params {
            weights: w,
            means: m,
            covariances: cov,
        });
    let mut g = c.benchmark_group("gmm_em_n100k_d10_k4_100it");
    g.sample_size(10).measurement_time(Duration::from_secs(20));
    for &threads in threads_list {
        let p = pool(threads);
        g.bench_function(format!("threads={threads}"), |b| {
            b.iter(|| p.install(|| black_box(gm.fit_quiet(&x).expect("fit"))))
        });
    }
    g.finish();
}

fn bench_kmeans<T: Measurement>(c: &mut Criterion<T>, threads_list: &[usize]) {
    let x = inputs::kmeans_data(100_000, 10);
    let km = KMeans::new(8).n_init(1).seed(0);
    let mut g = c.benchmark_group("kmeans_pp_lloyd_n100k_d10_k8");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    for &threads in threads_list {
        let p = pool(threads);
        g.bench_function(format!("threads={threads}"), |b| {
            b.iter(|| p.install(|| black_box(km.fit_quiet(&x).expect("fit"))))
        });
    }
    g.finish();
}

fn bench_kmeans_given_init<T: Measurement>(c: &mut Criterion<T>, threads_list: &[usize]) {
    // Lloyd only, from the same initial centres as the Python peer (the first 8 rows).
    let x = inputs::kmeans_data(100_000, 10);
    let init = Matrix::new(8, 10, x.as_slice()[..80].to_vec()).expect("8 × 10");
    let km = KMeans::new(8).init(KMeansInit::Centres(init));
    let mut g = c.benchmark_group("kmeans_lloyd_given_init_n100k_d10_k8");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    for &threads in threads_list {
        let p = pool(threads);
        g.bench_function(format!("threads={threads}"), |b| {
            b.iter(|| p.install(|| black_box(km.fit_quiet(&x).expect("fit"))))
        });
    }
    g.finish();
}

fn bench_dtw<T: Measurement>(c: &mut Criterion<T>) {
    let a = inputs::normals(3, 2000, 20);
    let b = inputs::normals(4, 2000, 20);
    let mut g = c.benchmark_group("dtw_n2000_d20_full");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    for (name, cost) in [
        ("euclidean", LocalCost::Euclidean),
        ("sqeuclidean_sqrt", LocalCost::SquaredEuclideanSqrt),
    ] {
        let dtw = Dtw::new(cost);
        g.bench_function(name, |bch| {
            bch.iter(|| black_box(dtw.distance(&a, &b).expect("dtw")))
        });
    }
    g.finish();
    let a = inputs::normals(6, 10_000, 6);
    let b = inputs::normals(7, 10_000, 6);
    let mut g = c.benchmark_group("dtw_n10000_d6_band10pct");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    for (name, cost) in [
        ("euclidean", LocalCost::Euclidean),
        ("sqeuclidean_sqrt", LocalCost::SquaredEuclideanSqrt),
    ] {
        let dtw = Dtw::new(cost).band(1000);
        g.bench_function(name, |bch| {
            bch.iter(|| black_box(dtw.distance(&a, &b).expect("dtw")))
        });
    }
    g.finish();
}

fn bench_gmr<T: Measurement>(c: &mut Criterion<T>, threads_list: &[usize]) {
    let (w, m, cov) = inputs::gmr_model(8, 7);
    let model = GmmModel::from_params(w, m, cov).expect("valid model");
    let q = inputs::gmr_queries(10_000);
    let mut g = c.benchmark_group("gmr_q10k_k8_1to6");
    g.sample_size(20).measurement_time(Duration::from_secs(5));
    for &threads in threads_list {
        let p = pool(threads);
        g.bench_function(format!("threads={threads}"), |b| {
            // Includes building the regression (per-component matrices) from the model.
            b.iter(|| {
                p.install(|| {
                    let gmr = Gmr::on_time(&model).expect("gmr");
                    black_box(gmr.predict(&q).expect("predict"))
                })
            })
        });
    }
    g.finish();
}

fn cpu_1(c: &mut Criterion<ProcessCpuTime>) {
    bench_dtw(c);
    bench_gmm(c, &[1]);
    bench_kmeans(c, &[1]);
    bench_kmeans_given_init(c, &[1]);
    bench_gmr(c, &[1]);
}

fn wall_2(c: &mut Criterion) {
    bench_gmm(c, &[2]);
    bench_kmeans(c, &[2]);
    bench_kmeans_given_init(c, &[2]);
    bench_gmr(c, &[2]);
    bench_gmr_wall_1(c);
}

/// GMR at 1 thread in wall time, beside its 2-thread wall time: the check that the 2-thread
/// path is never slower than one thread (`wall_threads=1`, not in the ratio table).
fn bench_gmr_wall_1(c: &mut Criterion) {
    let (w, m, cov) = inputs::gmr_model(8, 7);
    let model = GmmModel::from_params(w, m, cov).expect("valid model");
    let q = inputs::gmr_queries(10_000);
    let mut g = c.benchmark_group("gmr_q10k_k8_1to6");
    g.sample_size(20).measurement_time(Duration::from_secs(5));
    let p = pool(1);
    g.bench_function("wall_threads=1", |b| {
        b.iter(|| {
            p.install(|| {
                let gmr = Gmr::on_time(&model).expect("gmr");
                black_box(gmr.predict(&q).expect("predict"))
            })
        })
    });
    g.finish();
}

criterion_group! {
    name = single_thread_cpu_time;
    config = Criterion::default().with_measurement(ProcessCpuTime);
    targets = cpu_1
}
criterion_group!(two_threads_wall_time, wall_2);
criterion_main!(single_thread_cpu_time, two_threads_wall_time);
