//! k-means against scikit-learn fixtures, degenerate inputs and one test per invalid parameter.

use std::ops::ControlFlow;

use serde::Deserialize;
use surgemark::core::kmeans::{KMeans, KMeansError, KMeansInit, KMeansModel};
use surgemark::core::linalg::Matrix;

#[derive(Deserialize)]
struct Case {
    name: String,
    x: Vec<Vec<f64>>,
    init: Vec<Vec<f64>>,
    tol: f64,
    centres: Vec<Vec<f64>>,
    labels: Vec<usize>,
    inertia: f64,
    n_iter: usize,
}

#[derive(Deserialize)]
struct Fixture {
    cases: Vec<Case>,
}

fn m(rows: &[Vec<f64>]) -> Matrix {
    Matrix::from_rows(rows).unwrap()
}

#[test]
fn matches_sklearn_given_initial_centres() {
    let text = include_str!("fixtures/core/kmeans_sklearn.json");
    let fx: Fixture = serde_json::from_str(text).unwrap();
    assert_eq!(fx.cases.len(), 3);
    for c in &fx.cases {
        let x = m(&c.x);
        let fit = KMeans::new(c.init.len())
            .tol(c.tol)
            .init(KMeansInit::Centres(m(&c.init)))
            .fit_quiet(&x)
            .unwrap();
        assert_eq!(fit.labels, c.labels, "{}: labels", c.name);
        assert_eq!(fit.model.n_iter, c.n_iter, "{}: n_iter", c.name);
        for (i, row) in c.centres.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                let got = fit.model.centres.get(i, j);
                assert!(
                    (got - v).abs() <= 1e-9 * v.abs().max(1.0),
                    "{}: centre {i},{j}: {got} vs {v}",
                    c.name
                );
            }
        }
        let rel = (fit.model.inertia - c.inertia).abs() / c.inertia;
        assert!(
            rel < 1e-9,
            "{}: inertia {} vs {}",
            c.name,
            fit.model.inertia,
            c.inertia
        );
    }
}

fn ring(n: usize) -> Matrix {
    let rows: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            let a = i as f64;
            vec![a.sin() * 3.0 + (i % 3) as f64 * 10.0, a.cos()]
        })
        .collect();
    m(&rows)
}

#[test]
fn restarts_keep_the_lowest_inertia() {
    let x = ring(90);
    let one = KMeans::new(3).n_init(1).seed(5).fit_quiet(&x).unwrap();
    let many = KMeans::new(3).n_init(8).seed(5).fit_quiet(&x).unwrap();
    assert!(many.model.inertia <= one.model.inertia + 1e-12);
}

#[test]
fn duplicated_points_fewer_distinct_than_k() {
    // 10 copies of two points, K = 4: no NaN, every label valid, inertia 0.
    let mut rows = vec![vec![1.0, 2.0]; 10];
    rows.extend(vec![vec![-3.0, 0.5]; 10]);
    let x = m(&rows);
    let fit = KMeans::new(4).seed(1).fit_quiet(&x).unwrap();
    assert!(fit.model.centres.as_slice().iter().all(|v| v.is_finite()));
    assert!(fit.labels.iter().all(|&l| l < 4));
    assert!(fit.model.inertia.abs() < 1e-20);
}

#[test]
fn constant_channel_and_huge_tiny_values() {
    let rows: Vec<Vec<f64>> = (0..50)
        .map(|i| vec![7.0, (i % 5) as f64 * 1e150, (i % 2) as f64 * 1e-150])
        .collect();
    let fit = KMeans::new(5).seed(2).fit_quiet(&m(&rows)).unwrap();
    assert!(fit.model.centres.as_slice().iter().all(|v| v.is_finite()));
    assert!(fit.model.inertia.is_finite());
    for c in 0..5 {
        assert_eq!(fit.model.centres.get(c, 0), 7.0);
    }
}

#[test]
fn k_equals_n_gives_zero_inertia() {
    let x = ring(6);
    let fit = KMeans::new(6).seed(0).fit_quiet(&x).unwrap();
    assert!(fit.model.inertia < 1e-20);
    let mut l = fit.labels.clone();
    l.sort();
    assert_eq!(l, vec![0, 1, 2, 3, 4, 5]);
}

#[test]
fn progress_reports_and_cancel() {
    let x = ring(60);
    let mut seen = 0;
    let mut cb = |p: surgemark::core::progress::Progress| {
        assert_eq!(p.phase, "kmeans");
        assert!(p.value.unwrap().is_finite());
        seen += 1;
        ControlFlow::Continue(())
    };
    KMeans::new(3).n_init(2).fit(&x, &mut cb).unwrap();
    assert!(seen >= 2);
    let mut stop = |_| ControlFlow::Break(());
    assert_eq!(
        KMeans::new(3).fit(&x, &mut stop).unwrap_err(),
        KMeansError::Cancelled
    );
}

#[test]
fn predict_checks_dimensions_and_values() {
    let fit = KMeans::new(2).fit_quiet(&ring(20)).unwrap();
    let bad = Matrix::zeros(3, 5);
    assert!(matches!(
        fit.model.predict(&bad),
        Err(KMeansError::DimensionMismatch {
            expected: 2,
            got: 5
        })
    ));
    let nan = m(&[vec![0.0, f64::NAN]]);
    assert!(matches!(
        fit.model.predict(&nan),
        Err(KMeansError::NonFinite { row: 0, col: 1 })
    ));
    assert_eq!(
        fit.model.predict(&Matrix::zeros(0, 2)).unwrap(),
        Vec::<usize>::new()
    );
}

#[test]
fn model_is_send_sync_and_serde() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<KMeansModel>();
    assert_send_sync::<KMeans>();
    let fit = KMeans::new(2).fit_quiet(&ring(20)).unwrap();
    let json = serde_json::to_string(&fit.model).unwrap();
    let back: KMeansModel = serde_json::from_str(&json).unwrap();
    assert_eq!(back, fit.model);
}

// ---- one test per invalid parameter or input

#[test]
fn invalid_n_clusters() {
    assert_eq!(
        KMeans::new(0).fit_quiet(&ring(5)).unwrap_err(),
        KMeansError::NoClusters
    );
}

#[test]
fn invalid_n_init() {
    assert_eq!(
        KMeans::new(2).n_init(0).fit_quiet(&ring(5)).unwrap_err(),
        KMeansError::NoInit
    );
}

#[test]
fn invalid_max_iter() {
    assert_eq!(
        KMeans::new(2).max_iter(0).fit_quiet(&ring(5)).unwrap_err(),
        KMeansError::NoIterations
    );
}

#[test]
fn invalid_tol() {
    for t in [-1.0, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            KMeans::new(2).tol(t).fit_quiet(&ring(5)).unwrap_err(),
            KMeansError::BadTol(_)
        ));
    }
}

#[test]
fn empty_data() {
    assert_eq!(
        KMeans::new(1).fit_quiet(&Matrix::zeros(0, 3)).unwrap_err(),
        KMeansError::NoSamples
    );
    assert_eq!(
        KMeans::new(1).fit_quiet(&Matrix::zeros(3, 0)).unwrap_err(),
        KMeansError::NoFeatures
    );
}

#[test]
fn more_clusters_than_samples() {
    let err = KMeans::new(6).fit_quiet(&ring(5)).unwrap_err();
    assert_eq!(
        err,
        KMeansError::TooFewSamples {
            n_clusters: 6,
            n_samples: 5
        }
    );
    assert!(err.to_string().contains("lower n_clusters"));
}

#[test]
fn non_finite_data() {
    let x = m(&[vec![0.0, 1.0], vec![f64::INFINITY, 0.0]]);
    assert_eq!(
        KMeans::new(1).fit_quiet(&x).unwrap_err(),
        KMeansError::NonFinite { row: 1, col: 0 }
    );
}

#[test]
fn wrong_init_shape() {
    let init = KMeansInit::Centres(Matrix::zeros(2, 3));
    assert!(matches!(
        KMeans::new(2).init(init).fit_quiet(&ring(5)).unwrap_err(),
        KMeansError::InitShape { .. }
    ));
}

#[test]
fn non_finite_init() {
    let init = KMeansInit::Centres(m(&[vec![0.0, 0.0], vec![f64::NAN, 0.0]]));
    assert_eq!(
        KMeans::new(2).init(init).fit_quiet(&ring(5)).unwrap_err(),
        KMeansError::InitNonFinite { row: 1, col: 0 }
    );
}

/// Rows of `n × d` pseudo-random values around `c` centres (deterministic).
fn scattered(n: usize, d: usize, c: usize) -> Matrix {
    let v = (0..n * d)
        .map(|i| {
            let (r, j) = (i / d, i % d);
            let u =
                ((i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11) as f64 / (1u64 << 53) as f64;
            (u - 0.5) + 4.0 * ((r % c) as f64 * 1.7 + j as f64).sin()
        })
        .collect();
    Matrix::new(n, d, v).unwrap()
}

#[test]
fn labels_are_the_nearest_centre_for_sizes_off_the_simd_blocks() {
    // n not a multiple of the 8-row blocks (and smaller than one block), K above, below and
    // between the 8-centre tiles: every label is the closest centre by brute force, the
    // inertia is the sum of those distances, and predict agrees with the fit.
    for (n, d, k) in [
        (5, 1, 5),
        (13, 3, 11),
        (37, 2, 16),
        (1029, 5, 9),
        (2051, 4, 3),
        (9, 7, 1),
    ] {
        let x = scattered(n, d, k.max(2));
        let fit = KMeans::new(k).n_init(2).seed(3).fit_quiet(&x).unwrap();
        let c = &fit.model.centres;
        let mut inertia = 0.0;
        for (i, row) in x.iter_rows().enumerate() {
            let dist = |q: usize| -> f64 {
                row.iter()
                    .zip(c.row(q))
                    .map(|(a, b)| (a - b) * (a - b))
                    .sum()
            };
            let best = (0..k).map(dist).fold(f64::INFINITY, f64::min);
            let got = dist(fit.labels[i]);
            assert!(
                got <= best * (1.0 + 1e-12) + 1e-300,
                "n={n} k={k} row {i}: {got} vs {best}"
            );
            inertia += best;
        }
        assert!(
            (fit.model.inertia - inertia).abs() <= 1e-9 * inertia.max(1e-300),
            "n={n} k={k}: inertia {} vs {inertia}",
            fit.model.inertia
        );
        let (labels, dists) = fit.model.predict_with_distances(&x).unwrap();
        assert_eq!(labels, fit.labels, "n={n} k={k}");
        assert_eq!(dists.len(), n);
    }
}

#[test]
fn same_result_on_one_and_two_threads() {
    // 3 chunks of 1024 rows and a partial one: the reductions are in chunk order.
    let x = scattered(3500, 6, 8);
    let fit = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| KMeans::new(8).n_init(2).seed(1).fit_quiet(&x).unwrap())
    };
    let (a, b) = (fit(1), fit(2));
    assert_eq!(a.labels, b.labels);
    assert_eq!(a.model, b.model);
}
