//! GMR against the `gmr` package (mean, moment-matched covariance, the paper's Σβ²Σ̂), the
//! closed-form Gaussian conditional (proptest), and errors.

use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use serde::Deserialize;
use surgemark::core::gmm::GmmModel;
use surgemark::core::gmr::{Gmr, GmrError, MixtureCovariance};
use surgemark::core::linalg::Matrix;

#[derive(Deserialize)]
struct Res {
    query: Vec<f64>,
    mean: Vec<f64>,
    covariance: Vec<Vec<f64>>,
    paper_covariance: Vec<Vec<f64>>,
}

#[derive(Deserialize)]
struct Case {
    inputs: Vec<usize>,
    outputs: Vec<usize>,
    results: Vec<Res>,
}

#[derive(Deserialize)]
struct Fixture {
    priors: Vec<f64>,
    means: Vec<Vec<f64>>,
    covariances: Vec<Vec<Vec<f64>>>,
    cases: Vec<Case>,
}

fn m(rows: &[Vec<f64>]) -> Matrix {
    Matrix::from_rows(rows).unwrap()
}

fn fixture_model() -> (Fixture, GmmModel) {
    let fx: Fixture =
        serde_json::from_str(include_str!("fixtures/core/gmr_reference.json")).unwrap();
    let model = GmmModel::from_params(
        fx.priors.clone(),
        m(&fx.means),
        fx.covariances.iter().map(|c| m(c)).collect(),
    )
    .unwrap();
    (fx, model)
}

#[test]
fn matches_the_gmr_package() {
    let (fx, model) = fixture_model();
    assert_eq!(fx.cases.len(), 2);
    for case in &fx.cases {
        let exact = Gmr::with_outputs(&model, &case.inputs, &case.outputs).unwrap();
        let paper = exact
            .clone()
            .mixture_covariance(MixtureCovariance::PaperApproximation);
        let q = m(&case
            .results
            .iter()
            .map(|r| r.query.clone())
            .collect::<Vec<_>>());
        let pe = exact.predict(&q).unwrap();
        let pp = paper.predict(&q).unwrap();
        assert_eq!(pe.len(), case.results.len());
        let dout = case.outputs.len();
        for (i, r) in case.results.iter().enumerate() {
            for o in 0..dout {
                assert!(
                    (pe.means.get(i, o) - r.mean[o]).abs() < 1e-10,
                    "mean q{i} o{o}"
                );
                assert_eq!(pe.means.get(i, o), pp.means.get(i, o));
                for e in 0..dout {
                    let c = pe.covariance(i)[o * dout + e];
                    assert!(
                        (c - r.covariance[o][e]).abs() < 1e-10,
                        "cov q{i} {o},{e}: {c} vs {}",
                        r.covariance[o][e]
                    );
                    let c = pp.covariance(i)[o * dout + e];
                    assert!(
                        (c - r.paper_covariance[o][e]).abs() < 1e-10,
                        "paper cov q{i}"
                    );
                }
            }
        }
    }
    // Time (dimension 0) is the default input.
    let on_time = Gmr::on_time(&model).unwrap();
    assert_eq!(on_time.inputs(), &[0]);
    assert_eq!(on_time.outputs(), &[1, 2, 3]);
}

#[test]
fn exact_covariance_includes_the_spread_of_component_means() {
    // Two components with the same conditional covariance but different means: halfway,
    // the exact covariance adds the spread (Δμ/2)², the paper's formula shrinks it by β².
    let cov = m(&[vec![0.01, 0.0], vec![0.0, 0.04]]);
    let model = GmmModel::from_params(
        vec![0.5, 0.5],
        m(&[vec![0.0, -1.0], vec![1.0, 1.0]]),
        vec![cov.clone(), cov],
    )
    .unwrap();
    let q = m(&[vec![0.5]]);
    let exact = Gmr::on_time(&model).unwrap().predict(&q).unwrap();
    assert!(exact.means.get(0, 0).abs() < 1e-12);
    assert!((exact.covariance(0)[0] - (0.04 + 1.0)).abs() < 1e-12);
    let paper = Gmr::on_time(&model)
        .unwrap()
        .mixture_covariance(MixtureCovariance::PaperApproximation)
        .predict(&q)
        .unwrap();
    assert!((paper.covariance(0)[0] - 0.5 * 0.04).abs() < 1e-12);
    assert!((exact.std_devs(0)[0] - 1.04f64.sqrt()).abs() < 1e-12);
}

#[test]
fn far_queries_and_batches() {
    let (_, model) = fixture_model();
    let g = Gmr::on_time(&model).unwrap();
    // Far outside the data the nearest component takes over; no NaN.
    let p = g.predict(&m(&[vec![-50.0], vec![60.0]])).unwrap();
    assert!(p.means.as_slice().iter().all(|v| v.is_finite()));
    // Queries so far that every density underflows: a clear error.
    let err = g.predict(&m(&[vec![0.5], vec![1e300]])).unwrap_err();
    assert_eq!(err, GmrError::QueryOutOfRange { row: 1 });
    // Empty batch.
    assert!(g.predict(&Matrix::zeros(0, 1)).unwrap().is_empty());
    // A large batch (several parallel chunks) equals the same queries one by one.
    let qs: Vec<Vec<f64>> = (0..2000).map(|i| vec![i as f64 / 1999.0]).collect();
    let all = g.predict(&m(&qs)).unwrap();
    for i in [0, 511, 512, 1999] {
        let one = g.predict(&m(&[qs[i].clone()])).unwrap();
        assert_eq!(one.means.row(0), all.means.row(i));
        assert_eq!(one.covariance(0), all.covariance(i));
    }
}

#[test]
fn errors() {
    let (_, model) = fixture_model();
    assert_eq!(Gmr::new(&model, &[]).unwrap_err(), GmrError::NoInputs);
    assert_eq!(
        Gmr::new(&model, &[0, 1, 2, 3]).unwrap_err(),
        GmrError::NoOutputs { n_features: 4 }
    );
    assert_eq!(
        Gmr::new(&model, &[7]).unwrap_err(),
        GmrError::DimOutOfRange {
            dim: 7,
            n_features: 4
        }
    );
    assert_eq!(
        Gmr::with_outputs(&model, &[0], &[1, 1]).unwrap_err(),
        GmrError::DuplicateDim { dim: 1 }
    );
    let g = Gmr::on_time(&model).unwrap();
    assert_eq!(
        g.predict(&Matrix::zeros(2, 2)).unwrap_err(),
        GmrError::QueryDimension {
            expected: 1,
            got: 2
        }
    );
    assert_eq!(
        g.predict(&m(&[vec![0.0], vec![f64::NAN]])).unwrap_err(),
        GmrError::NonFiniteQuery { row: 1, col: 0 }
    );
}

#[test]
fn send_sync_serde() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<Gmr>();
    let (_, model) = fixture_model();
    let g = Gmr::on_time(&model).unwrap();
    let back: Gmr = serde_json::from_str(&serde_json::to_string(&g).unwrap()).unwrap();
    let q = m(&[vec![0.3]]);
    assert_eq!(back.predict(&q).unwrap(), g.predict(&q).unwrap());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn one_gaussian_is_the_closed_form_conditional(
        a in prop::collection::vec(-1.0f64..1.0, 9),
        mu in prop::collection::vec(-3.0f64..3.0, 3),
        t in -5.0f64..5.0,
    ) {
        let am = DMatrix::from_row_slice(3, 3, &a);
        let cov = &am * am.transpose() + DMatrix::identity(3, 3) * 0.1;
        let rows: Vec<Vec<f64>> = (0..3).map(|i| (0..3).map(|j| cov[(i, j)]).collect()).collect();
        let model = GmmModel::from_params(vec![1.0], m(std::slice::from_ref(&mu)), vec![m(&rows)]).unwrap();
        let p = Gmr::on_time(&model).unwrap().predict(&m(&[vec![t]])).unwrap();
        let s_tt = cov[(0, 0)];
        let s_st = DVector::from_vec(vec![cov[(1, 0)], cov[(2, 0)]]);
        let s_ss = cov.view((1, 1), (2, 2)).into_owned();
        let mean = DVector::from_vec(vec![mu[1], mu[2]]) + &s_st * ((t - mu[0]) / s_tt);
        let cc = s_ss - &s_st * s_st.transpose() / s_tt;
        for o in 0..2 {
            prop_assert!((p.means.get(0, o) - mean[o]).abs() < 1e-9);
            for e in 0..2 {
                prop_assert!((p.covariance(0)[o * 2 + e] - cc[(o, e)]).abs() < 1e-9);
            }
        }
    }
}

#[test]
fn parallel_chunks_equal_one_thread_and_locate_the_bad_query() {
    // 9001 queries: one chunk on one thread, 2048-query chunks (the last partial) on two.
    let (_, model) = fixture_model();
    let g = Gmr::on_time(&model).unwrap();
    let mut qs: Vec<Vec<f64>> = (0..9001).map(|i| vec![i as f64 / 9000.0]).collect();
    let on = |threads: usize, qs: &[Vec<f64>]| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| g.predict(&m(qs)))
    };
    let (one, two) = (on(1, &qs).unwrap(), on(2, &qs).unwrap());
    assert_eq!(one, two);
    for i in [0, 2047, 2048, 9000] {
        let single = g.predict(&m(&[qs[i].clone()])).unwrap();
        assert_eq!(single.means.row(0), two.means.row(i));
        assert_eq!(single.covariance(0), two.covariance(i));
    }
    // A query whose densities all underflow, in the third chunk: its row on both paths.
    qs[4500] = vec![1e300];
    for threads in [1, 2] {
        assert_eq!(
            on(threads, &qs).unwrap_err(),
            GmrError::QueryOutOfRange { row: 4500 }
        );
    }
}
