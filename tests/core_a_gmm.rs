//! GMM by EM against scikit-learn fixtures (the same log-likelihood after every iteration),
//! invariants (proptest), degenerate inputs and one test per invalid parameter.

use std::ops::ControlFlow;

use proptest::prelude::*;
use serde::Deserialize;
use surgemark::core::gmm::{GaussianMixture, GmmError, GmmInit, GmmModel};
use surgemark::core::linalg::Matrix;
use surgemark::core::progress::Progress;

#[derive(Deserialize)]
struct Case {
    name: String,
    x: Vec<Vec<f64>>,
    weights_init: Vec<f64>,
    means_init: Vec<Vec<f64>>,
    covariances_init: Vec<Vec<Vec<f64>>>,
    reg_covar: f64,
    tol: f64,
    max_iter: usize,
    lower_bounds: Vec<f64>,
    n_iter: usize,
    converged: bool,
    weights: Vec<f64>,
    means: Vec<Vec<f64>>,
    covariances: Vec<Vec<Vec<f64>>>,
    query: Vec<Vec<f64>>,
    score_samples: Vec<f64>,
    predict_proba: Vec<Vec<f64>>,
    bic: f64,
    aic: f64,
}

#[derive(Deserialize)]
struct Fixture {
    cases: Vec<Case>,
}

fn m(rows: &[Vec<f64>]) -> Matrix {
    Matrix::from_rows(rows).unwrap()
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * a.abs().max(b.abs()).max(1.0)
}

#[test]
fn matches_sklearn_every_iteration() {
    let fx: Fixture = serde_json::from_str(include_str!("fixtures/core/gmm_sklearn.json")).unwrap();
    assert_eq!(fx.cases.len(), 3);
    for c in &fx.cases {
        let x = m(&c.x);
        let init = GmmInit::Params {
            weights: c.weights_init.clone(),
            means: m(&c.means_init),
            covariances: c.covariances_init.iter().map(|v| m(v)).collect(),
        };
        let mut seen = Vec::new();
        let mut cb = |p: Progress| {
            seen.push(p.value.unwrap());
            ControlFlow::Continue(())
        };
        let model = GaussianMixture::new(c.weights_init.len())
            .reg_covar(c.reg_covar)
            .tol(c.tol)
            .max_iter(c.max_iter)
            .init(init)
            .fit(&x, &mut cb)
            .unwrap();
        let info = model.fit_info().unwrap();
        assert_eq!(info.n_iter, c.n_iter, "{}: n_iter", c.name);
        assert_eq!(info.converged, c.converged, "{}: converged", c.name);
        assert_eq!(seen, info.lower_bounds, "{}: progress values", c.name);
        for (i, (a, b)) in info.lower_bounds.iter().zip(&c.lower_bounds).enumerate() {
            assert!(
                close(*a, *b, 1e-10),
                "{}: iteration {}: {a} vs {b}",
                c.name,
                i + 1
            );
        }
        for (a, b) in model.weights().iter().zip(&c.weights) {
            assert!(close(*a, *b, 1e-8), "{}: weight {a} vs {b}", c.name);
        }
        for (k, row) in c.means.iter().enumerate() {
            for (j, b) in row.iter().enumerate() {
                let a = model.means().get(k, j);
                assert!(close(a, *b, 1e-8), "{}: mean {k},{j}: {a} vs {b}", c.name);
            }
        }
        for (k, cov) in c.covariances.iter().enumerate() {
            for (i, row) in cov.iter().enumerate() {
                for (j, b) in row.iter().enumerate() {
                    let a = model.covariances()[k].get(i, j);
                    assert!(
                        close(a, *b, 1e-8),
                        "{}: cov {k} {i},{j}: {a} vs {b}",
                        c.name
                    );
                }
            }
        }
        let q = m(&c.query);
        let ss = model.score_samples(&q).unwrap();
        for (a, b) in ss.iter().zip(&c.score_samples) {
            assert!(close(*a, *b, 1e-8), "{}: score_samples {a} vs {b}", c.name);
        }
        let pp = model.predict_proba(&q).unwrap();
        for (i, row) in c.predict_proba.iter().enumerate() {
            for (k, b) in row.iter().enumerate() {
                assert!((pp.get(i, k) - b).abs() < 1e-8, "{}: proba", c.name);
            }
        }
        assert!(
            close(model.bic(&x).unwrap(), c.bic, 1e-9),
            "{}: bic",
            c.name
        );
        assert!(
            close(model.aic(&x).unwrap(), c.aic, 1e-9),
            "{}: aic",
            c.name
        );
    }
}

/// Three well separated blobs in 2-D.
fn blobs(n_per: usize) -> Matrix {
    let mut rows = Vec::new();
    for (b, (cx, cy)) in [(0.0, 0.0), (8.0, 0.0), (0.0, 8.0)].into_iter().enumerate() {
        for i in 0..n_per {
            let a = i as f64 * 1.3 + b as f64;
            rows.push(vec![cx + a.sin() * 0.8, cy + (a * 0.7).cos() * 0.5]);
        }
    }
    m(&rows)
}

#[test]
fn kmeans_init_finds_the_blobs() {
    let x = blobs(40);
    let model = GaussianMixture::new(3).seed(4).fit_quiet(&x).unwrap();
    let labels = model.predict(&x).unwrap();
    for b in 0..3 {
        let l = labels[b * 40];
        assert!(labels[b * 40..(b + 1) * 40].iter().all(|&v| v == l));
    }
    for w in model.weights() {
        assert!((w - 1.0 / 3.0).abs() < 1e-6);
    }
    assert!(model.fit_info().unwrap().converged);
}

#[test]
fn random_resp_init_and_n_init_keep_the_best() {
    let x = blobs(30);
    let one = GaussianMixture::new(3)
        .init(GmmInit::RandomResponsibilities)
        .n_init(1)
        .seed(9)
        .fit_quiet(&x)
        .unwrap();
    let many = GaussianMixture::new(3)
        .init(GmmInit::RandomResponsibilities)
        .n_init(5)
        .seed(9)
        .fit_quiet(&x)
        .unwrap();
    let lb = |g: &GmmModel| g.fit_info().unwrap().lower_bound;
    assert!(lb(&many) >= lb(&one));
}

#[test]
fn deterministic_for_a_seed_and_any_thread_count() {
    // 3000 samples span several chunks, so the rayon reduction order matters.
    let rows: Vec<Vec<f64>> = (0..3000)
        .map(|i| {
            let a = i as f64;
            vec![
                (a * 0.37).sin() * 3.0 + (i % 4) as f64 * 2.0,
                (a * 0.11).cos(),
                (a * 0.05).sin(),
            ]
        })
        .collect();
    let x = m(&rows);
    let fit = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                GaussianMixture::new(4)
                    .seed(3)
                    .max_iter(20)
                    .fit_quiet(&x)
                    .unwrap()
            })
    };
    let a = fit(1);
    let b = fit(2);
    let c = fit(2);
    assert_eq!(a, b);
    assert_eq!(b, c);
}

#[test]
fn given_responsibilities_init() {
    let x = blobs(10);
    let mut r = Matrix::zeros(30, 3);
    for i in 0..30 {
        r.set(i, i / 10, 1.0);
    }
    let model = GaussianMixture::new(3)
        .init(GmmInit::Responsibilities(r))
        .fit_quiet(&x)
        .unwrap();
    let labels = model.predict(&x).unwrap();
    assert_eq!(labels[0], 0);
    assert_eq!(labels[10], 1);
    assert_eq!(labels[20], 2);
}

#[test]
fn duplicated_points_give_a_regularised_model() {
    let mut rows = vec![vec![1.0, 2.0]; 20];
    rows.extend(vec![vec![5.0, -1.0]; 20]);
    let x = m(&rows);
    let model = GaussianMixture::new(3).fit_quiet(&x).unwrap();
    for c in model.covariances() {
        assert!(c.as_slice().iter().all(|v| v.is_finite()));
        assert!(c.get(0, 0) >= 1e-6 * 0.999);
    }
    let s = model.score(&x).unwrap();
    assert!(s.is_finite());
}

#[test]
fn singletons_k_equals_n() {
    let x = m(&[vec![0.0, 0.0], vec![1.0, 0.0], vec![0.0, 1.0]]);
    let model = GaussianMixture::new(3).fit_quiet(&x).unwrap();
    assert!(model.score(&x).unwrap().is_finite());
}

#[test]
fn constant_channel_is_regularised() {
    let rows: Vec<Vec<f64>> = (0..200)
        .map(|i| vec![(i as f64 * 0.3).sin(), 4.0, (i % 2) as f64])
        .collect();
    let model = GaussianMixture::new(2).fit_quiet(&m(&rows)).unwrap();
    for (k, c) in model.covariances().iter().enumerate() {
        assert!((c.get(1, 1) - 1e-6).abs() < 1e-9, "component {k}");
    }
}

#[test]
fn tiny_values_fit_and_huge_values_error_clearly() {
    let tiny: Vec<Vec<f64>> = (0..50)
        .map(|i| vec![(i as f64).sin() * 1e-150, (i as f64).cos() * 1e-150])
        .collect();
    let model = GaussianMixture::new(2).fit_quiet(&m(&tiny)).unwrap();
    assert!(model.score(&m(&tiny)).unwrap().is_finite());
    // Values ~1e200 overflow when squared: a clear error, never NaN.
    let huge: Vec<Vec<f64>> = (0..50)
        .map(|i| vec![(i as f64).sin() * 1e200, (i as f64).cos() * 1e200])
        .collect();
    match GaussianMixture::new(2).fit_quiet(&m(&huge)) {
        Ok(model) => assert!(model.score(&m(&huge)).unwrap().is_finite()),
        Err(e) => assert!(
            matches!(
                e,
                GmmError::SingularCovariance { .. } | GmmError::NonFiniteLikelihood { .. }
            ),
            "{e}"
        ),
    }
    // Large but representable values work.
    let big: Vec<Vec<f64>> = (0..50)
        .map(|i| vec![(i as f64).sin() * 1e100, (i as f64).cos() * 1e100])
        .collect();
    let model = GaussianMixture::new(2).fit_quiet(&m(&big)).unwrap();
    assert!(model.score(&m(&big)).unwrap().is_finite());
}

#[test]
fn long_sequence_no_underflow() {
    // 100 000 samples, one component: the mean log-likelihood stays finite and exact.
    let rows: Vec<Vec<f64>> = (0..100_000)
        .map(|i| vec![((i % 1000) as f64 - 499.5) / 288.7])
        .collect();
    let model = GaussianMixture::new(1)
        .max_iter(3)
        .fit_quiet(&m(&rows))
        .unwrap();
    let var = model.covariances()[0].get(0, 0);
    assert!((var - 1.0).abs() < 1e-3);
    let expect = -0.5 * (2.0 * std::f64::consts::PI * var).ln() - 0.5 * (var - 1e-6) / var;
    assert!((model.fit_info().unwrap().lower_bound - expect).abs() < 1e-9);
}

#[test]
fn progress_and_cancel() {
    let x = blobs(20);
    let mut n = 0;
    let mut cb = |p: Progress| {
        assert_eq!(p.phase, "gmm em");
        n += 1;
        if n == 3 {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    };
    let err = GaussianMixture::new(3)
        .tol(0.0)
        .fit(&x, &mut cb)
        .unwrap_err();
    assert_eq!(err, GmmError::Cancelled);
    assert_eq!(n, 3);
}

#[test]
fn send_sync_and_serde_round_trip() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<GmmModel>();
    assert_send_sync::<GaussianMixture>();
    let x = blobs(10);
    let model = GaussianMixture::new(2).fit_quiet(&x).unwrap();
    let json = serde_json::to_string(&model).unwrap();
    let back: GmmModel = serde_json::from_str(&json).unwrap();
    assert_eq!(back, model);
    assert_eq!(
        back.score_samples(&x).unwrap(),
        model.score_samples(&x).unwrap()
    );
    // A stored model whose covariance is not positive definite is refused on load.
    let bad = json.replacen(
        "\"covariances\":[{\"rows\":2,\"cols\":2,\"data\":[",
        "\"covariances\":[{\"rows\":2,\"cols\":2,\"data\":[-",
        1,
    );
    assert_ne!(bad, json);
    assert!(serde_json::from_str::<GmmModel>(&bad).is_err());
}

#[test]
fn evaluation_checks_inputs() {
    let model = GaussianMixture::new(2).fit_quiet(&blobs(10)).unwrap();
    assert!(matches!(
        model.score_samples(&Matrix::zeros(2, 3)),
        Err(GmmError::DimensionMismatch {
            expected: 2,
            got: 3
        })
    ));
    assert!(matches!(
        model.predict(&m(&[vec![f64::NAN, 0.0]])),
        Err(GmmError::NonFinite { row: 0, col: 0 })
    ));
    assert_eq!(
        model.score(&Matrix::zeros(0, 2)).unwrap_err(),
        GmmError::NoSamples
    );
    assert!(
        model
            .score_samples(&Matrix::zeros(0, 2))
            .unwrap()
            .is_empty()
    );
    let mut out = vec![0.0; 2];
    model.weighted_log_prob_one(&[0.0, 0.0], &mut out).unwrap();
    let ss = model.score_samples(&m(&[vec![0.0, 0.0]])).unwrap()[0];
    let lse = (out[0].max(out[1]))
        + ((out[0] - out[0].max(out[1])).exp() + (out[1] - out[0].max(out[1])).exp()).ln();
    assert!((lse - ss).abs() < 1e-12);
}

// ---- from_params validation

fn eye(d: usize) -> Matrix {
    let mut e = Matrix::zeros(d, d);
    for i in 0..d {
        e.set(i, i, 1.0);
    }
    e
}

#[test]
fn from_params_rejects_bad_parameters() {
    let means = m(&[vec![0.0, 0.0], vec![1.0, 1.0]]);
    let ok = GmmModel::from_params(vec![0.5, 0.5], means.clone(), vec![eye(2), eye(2)]);
    assert!(ok.is_ok());
    assert!(matches!(
        GmmModel::from_params(vec![0.5, 0.6], means.clone(), vec![eye(2), eye(2)]),
        Err(GmmError::WeightsSum(_))
    ));
    assert!(matches!(
        GmmModel::from_params(vec![1.5, -0.5], means.clone(), vec![eye(2), eye(2)]),
        Err(GmmError::BadWeight { index: 1, .. })
    ));
    assert!(matches!(
        GmmModel::from_params(vec![1.0], means.clone(), vec![eye(2)]),
        Err(GmmError::ParamShape { .. })
    ));
    assert!(matches!(
        GmmModel::from_params(vec![0.5, 0.5], means.clone(), vec![eye(2), eye(3)]),
        Err(GmmError::ParamShape { .. })
    ));
    let not_pd = m(&[vec![1.0, 2.0], vec![2.0, 1.0]]);
    assert_eq!(
        GmmModel::from_params(vec![0.5, 0.5], means.clone(), vec![eye(2), not_pd]).unwrap_err(),
        GmmError::NotPositiveDefinite { component: 1 }
    );
    let asym = m(&[vec![1.0, 0.5], vec![0.0, 1.0]]);
    assert!(GmmModel::from_params(vec![0.5, 0.5], means.clone(), vec![asym, eye(2)]).is_err());
    let nan_mean = m(&[vec![0.0, f64::NAN], vec![1.0, 1.0]]);
    assert_eq!(
        GmmModel::from_params(vec![0.5, 0.5], nan_mean, vec![eye(2), eye(2)]).unwrap_err(),
        GmmError::BadMean { component: 0 }
    );
    assert_eq!(
        GmmModel::from_params(vec![], Matrix::zeros(0, 2), vec![]).unwrap_err(),
        GmmError::NoComponents
    );
}

// ---- one test per invalid fit parameter or input

fn x() -> Matrix {
    blobs(5)
}

#[test]
fn invalid_n_components() {
    assert_eq!(
        GaussianMixture::new(0).fit_quiet(&x()).unwrap_err(),
        GmmError::NoComponents
    );
}

#[test]
fn invalid_n_init() {
    assert_eq!(
        GaussianMixture::new(2)
            .n_init(0)
            .fit_quiet(&x())
            .unwrap_err(),
        GmmError::NoInit
    );
}

#[test]
fn invalid_max_iter() {
    assert_eq!(
        GaussianMixture::new(2)
            .max_iter(0)
            .fit_quiet(&x())
            .unwrap_err(),
        GmmError::NoIterations
    );
}

#[test]
fn invalid_tol() {
    assert!(matches!(
        GaussianMixture::new(2)
            .tol(-1.0)
            .fit_quiet(&x())
            .unwrap_err(),
        GmmError::BadTol(_)
    ));
    assert!(matches!(
        GaussianMixture::new(2)
            .tol(f64::NAN)
            .fit_quiet(&x())
            .unwrap_err(),
        GmmError::BadTol(_)
    ));
}

#[test]
fn invalid_reg_covar() {
    assert!(matches!(
        GaussianMixture::new(2)
            .reg_covar(-1e-6)
            .fit_quiet(&x())
            .unwrap_err(),
        GmmError::BadRegCovar(_)
    ));
}

#[test]
fn empty_data() {
    assert_eq!(
        GaussianMixture::new(1)
            .fit_quiet(&Matrix::zeros(0, 2))
            .unwrap_err(),
        GmmError::NoSamples
    );
    assert_eq!(
        GaussianMixture::new(1)
            .fit_quiet(&Matrix::zeros(2, 0))
            .unwrap_err(),
        GmmError::NoFeatures
    );
}

#[test]
fn more_components_than_samples() {
    let err = GaussianMixture::new(20).fit_quiet(&x()).unwrap_err();
    assert_eq!(
        err,
        GmmError::TooFewSamples {
            n_components: 20,
            n_samples: 15
        }
    );
    assert!(err.to_string().contains("lower n_components"));
}

#[test]
fn non_finite_data() {
    let x = m(&[vec![0.0, 1.0], vec![0.0, f64::NEG_INFINITY]]);
    assert_eq!(
        GaussianMixture::new(1).fit_quiet(&x).unwrap_err(),
        GmmError::NonFinite { row: 1, col: 1 }
    );
}

#[test]
fn init_params_of_wrong_dimension() {
    let init = GmmInit::Params {
        weights: vec![0.5, 0.5],
        means: Matrix::zeros(2, 3),
        covariances: vec![eye(3), eye(3)],
    };
    assert!(matches!(
        GaussianMixture::new(2)
            .init(init)
            .fit_quiet(&x())
            .unwrap_err(),
        GmmError::DimensionMismatch {
            expected: 2,
            got: 3
        }
    ));
}

#[test]
fn init_params_of_wrong_count() {
    let init = GmmInit::Params {
        weights: vec![1.0],
        means: Matrix::zeros(1, 2),
        covariances: vec![eye(2)],
    };
    assert!(matches!(
        GaussianMixture::new(2)
            .init(init)
            .fit_quiet(&x())
            .unwrap_err(),
        GmmError::ParamShape { .. }
    ));
}

#[test]
fn init_responsibilities_of_wrong_shape() {
    let init = GmmInit::Responsibilities(Matrix::zeros(3, 2));
    assert!(matches!(
        GaussianMixture::new(2)
            .init(init)
            .fit_quiet(&x())
            .unwrap_err(),
        GmmError::RespShape { .. }
    ));
}

// ---- EM never lowers the log-likelihood

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn em_never_lowers_the_log_likelihood(
        seed in 0u64..1000,
        k in 1usize..4,
        pts in prop::collection::vec(prop::collection::vec(-5.0f64..5.0, 2), 12..60),
    ) {
        let x = m(&pts);
        let model = GaussianMixture::new(k).seed(seed).tol(0.0).max_iter(25).fit_quiet(&x).unwrap();
        let lbs = &model.fit_info().unwrap().lower_bounds;
        for w in lbs.windows(2) {
            // Exact EM never lowers the likelihood; with `reg_covar` added to every covariance the M-step is not
            // the exact maximiser, so tiny drops are possible (one of ~3e-9 was seen with seed 672, k = 3). A real
            // bug (a wrong responsibility or weight) drops by orders of magnitude more.
            prop_assert!(w[1] >= w[0] - 1e-7 * w[0].abs().max(1.0), "{} then {}", w[0], w[1]);
        }
    }
}
