//! Real-world numerics: constant channels, NaN and infinite samples, a gesture seen once, a single
//! training trial. The segmenters (quick and hybrid) fit and decode with a documented fallback or
//! fail with a named error; nothing panics.
use std::ops::ControlFlow;
use surgemark::pipeline::labels::LabelSet;
use surgemark::pipeline::segmentation::*;
use surgemark::simulate::Task;

use crate::seg_support;
use seg_support::trials;

fn quick() -> SegmentationParams {
    SegmentationParams {
        emission_weights: vec![0.05, 0.2],
        ..SegmentationParams::default()
    }
}

fn hybrid() -> SegmentationParams {
    let mut h = SegmentationParams::hybrid();
    h.emission_weights = vec![0.1];
    h.gaussian_ratios = vec![0.0, 1.0];
    if let Some(fc) = h.frame_classifier.as_mut() {
        fc.mlp.max_epochs = 2;
    }
    h
}

fn fit(
    p: &SegmentationParams,
    train: &[SegTrial],
    labels: &LabelSet,
) -> Result<Segmenter, SegmentationError> {
    p.fit(train, labels, &mut |_| ControlFlow::Continue(()))
}

fn set(t: &mut SegTrial, rows: std::ops::Range<usize>, col: usize, v: f64) {
    let d = t.features.cols();
    let data = t.features.as_mut_slice();
    for r in rows {
        data[r * d + col] = v;
    }
}

/// The value of column `col` at `rows` linearly interpolated between the rows just outside them.
fn interpolated(t: &SegTrial, rows: std::ops::Range<usize>, col: usize) -> SegTrial {
    let mut out = t.clone();
    let d = t.features.cols();
    let (a, b) = (rows.start - 1, rows.end);
    let (va, vb) = (t.features.get(a, col), t.features.get(b, col));
    let data = out.features.as_mut_slice();
    for i in rows {
        data[i * d + col] = va + (vb - va) * (i - a) as f64 / (b - a) as f64;
    }
    out
}

#[test]
fn finite_features_interpolates_inside_holds_at_the_ends_and_names_an_empty_column() {
    use surgemark::core::linalg::Matrix;
    let nan = f64::NAN;
    let x = Matrix::new(
        6,
        2,
        vec![
            nan,
            1.0,
            1.0,
            2.0,
            nan,
            f64::INFINITY,
            nan,
            4.0,
            4.0,
            f64::NEG_INFINITY,
            nan,
            6.0,
        ],
    )
    .unwrap();
    let y = finite_features(&x, "t1").expect("finite");
    let col = |j: usize| (0..6).map(|i| y.get(i, j)).collect::<Vec<_>>();
    assert_eq!(col(0), vec![1.0, 1.0, 2.0, 3.0, 4.0, 4.0]);
    assert_eq!(col(1), vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    // All finite: the same matrix, borrowed.
    let z = Matrix::new(2, 1, vec![0.5, 0.25]).unwrap();
    assert!(matches!(
        finite_features(&z, "t").unwrap(),
        std::borrow::Cow::Borrowed(_)
    ));
    let bad = Matrix::new(2, 2, vec![1.0, nan, 2.0, f64::INFINITY]).unwrap();
    let e = finite_features(&bad, "Suturing_B001").unwrap_err();
    assert!(
        matches!(&e, SegmentationError::NoFiniteSample { trial, column: 1 } if trial == "Suturing_B001")
    );
    assert!(e.to_string().contains("Suturing_B001") && e.to_string().contains("column 1"));
}

/// NaN and infinite samples in a trial to segment and in a training trial: both segmenters
/// interpolate them, exactly as if the trial had been interpolated before.
#[test]
fn non_finite_samples_are_interpolated_in_training_and_decoding() {
    let (train, test, labels) = trials(5, Task::Suturing);
    for (name, p) in [("quick", quick()), ("hybrid", hybrid())] {
        let m = fit(&p, &train, &labels).expect("fit");
        let clean = interpolated(&test[0], 10..20, 2);
        for bad_value in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut t = test[0].clone();
            set(&mut t, 10..20, 2, bad_value);
            assert_eq!(
                m.segment(&t.features).expect("segment"),
                m.segment(&clean.features).expect("segment clean"),
                "{name}: {bad_value}"
            );
        }
        let mut tr = train.clone();
        set(&mut tr[0], 10..20, 2, f64::NAN);
        let mut tr_clean = train.clone();
        tr_clean[0] = interpolated(&train[0], 10..20, 2);
        let a = fit(&p, &tr, &labels).expect("fit with NaN");
        let b = fit(&p, &tr_clean, &labels).expect("fit clean");
        assert_eq!(a.emission_weight, b.emission_weight, "{name}");
        for t in &test[..3] {
            assert_eq!(
                a.segment(&t.features).unwrap(),
                b.segment(&t.features).unwrap(),
                "{name}"
            );
        }
        // A column with nothing finite cannot be interpolated: a named error, not a panic.
        let mut t = test[0].clone();
        let n = t.features.rows();
        set(&mut t, 0..n, 4, f64::NAN);
        let e = m.segment(&t.features).unwrap_err();
        assert!(
            matches!(e, SegmentationError::NoFiniteSample { column: 4, .. }),
            "{name}: {e}"
        );
        let mut tr = train.clone();
        let n = tr[1].features.rows();
        set(&mut tr[1], 0..n, 0, f64::NAN);
        let e = fit(&p, &tr, &labels).unwrap_err();
        assert!(e.to_string().contains(&train[1].id), "{name}: {e}");
    }
}

/// A constant channel (a sensor that never moved), a gesture annotated in one trial only, and a
/// single annotated trial: each fits and decodes into valid labels.
#[test]
fn constant_channels_a_gesture_seen_once_and_a_single_trial_fit() {
    let (train, test, labels) = trials(5, Task::Suturing);
    for (name, p) in [("quick", quick()), ("hybrid", hybrid())] {
        let mut tr = train.clone();
        for t in &mut tr {
            let n = t.features.rows();
            set(t, 0..n, 3, 0.25);
        }
        let m = fit(&p, &tr, &labels).expect("constant channel");
        let seg = m.segment(&test[0].features).expect("segment");
        assert_eq!(seg.len(), test[0].features.rows());
        assert!(seg.iter().all(|&l| l < labels.len()), "{name}");

        // The most frequent label of trial 0 kept only on 6 frames of it and nowhere else.
        let truth0 = train[0].truth.clone().unwrap();
        let mut counts = vec![0usize; labels.len()];
        for l in truth0.iter().flatten() {
            counts[*l] += 1;
        }
        let rare = (0..labels.len()).max_by_key(|&l| counts[l]).unwrap();
        let mut tr = train.clone();
        let mut kept = 0;
        for (k, t) in tr.iter_mut().enumerate() {
            for l in t.truth.as_mut().unwrap().iter_mut() {
                if *l == Some(rare) {
                    if k == 0 && kept < 6 {
                        kept += 1;
                    } else {
                        *l = None;
                    }
                }
            }
        }
        assert_eq!(kept, 6);
        let m = fit(&p, &tr, &labels).expect("a gesture seen once");
        assert!(
            m.segment(&test[0].features)
                .expect("segment")
                .iter()
                .all(|&l| l < labels.len())
        );

        // One annotated trial: no inner fold, the middle candidates of the grids.
        let one = vec![train[0].clone()];
        let m = fit(&p, &one, &labels).expect("one trial");
        assert_eq!(
            m.emission_weight,
            p.emission_weights[p.emission_weights.len() / 2],
            "{name}"
        );
        if p.frame_classifier.is_some() {
            assert_eq!(
                m.gaussian_ratio,
                p.gaussian_ratios[p.gaussian_ratios.len() / 2]
            );
        }
        let seg = m.segment(&test[0].features).expect("segment");
        assert_eq!(seg.len(), test[0].features.rows());
        // A two-frame recording segments too.
        let d = test[0].features.cols();
        let short = surgemark::core::linalg::Matrix::new(
            2,
            d,
            test[0].features.as_slice()[..2 * d].to_vec(),
        )
        .unwrap();
        assert_eq!(m.segment(&short).expect("two frames").len(), 2);
    }
}

mod props {
    use proptest::prelude::*;
    use surgemark::core::linalg::Matrix;
    use surgemark::pipeline::segmentation::{SegmentationError, finite_features};

    /// A sample: finite, NaN, +∞ or −∞.
    fn sample() -> impl Strategy<Value = f64> {
        prop_oneof![
            6 => -1e6f64..1e6,
            2 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NEG_INFINITY),
        ]
    }

    proptest! {
        /// Whatever the pattern of broken samples: finite samples are kept, every other one lies
        /// between its column's nearest finite neighbours, and a column with none is an error.
        #[test]
        fn finite_features_keeps_finite_samples_and_fills_between_neighbours(
            (n, d, values) in (1usize..40, 1usize..5).prop_flat_map(|(n, d)| {
                (Just(n), Just(d), proptest::collection::vec(sample(), n * d))
            })
        ) {
            let x = Matrix::new(n, d, values.clone()).unwrap();
            let empty = (0..d).find(|&j| (0..n).all(|i| !x.get(i, j).is_finite()));
            match finite_features(&x, "p") {
                Err(SegmentationError::NoFiniteSample { column, .. }) => {
                    prop_assert_eq!(Some(column), empty);
                }
                Err(e) => prop_assert!(false, "unexpected error {e}"),
                Ok(y) => {
                    prop_assert!(empty.is_none());
                    for j in 0..d {
                        for i in 0..n {
                            let v = y.get(i, j);
                            prop_assert!(v.is_finite());
                            if x.get(i, j).is_finite() {
                                prop_assert_eq!(v.to_bits(), x.get(i, j).to_bits());
                                continue;
                            }
                            let before = (0..i).rev().map(|k| x.get(k, j)).find(|v| v.is_finite());
                            let after = (i + 1..n).map(|k| x.get(k, j)).find(|v| v.is_finite());
                            let (lo, hi) = match (before, after) {
                                (Some(a), Some(b)) => (a.min(b), a.max(b)),
                                (Some(a), None) | (None, Some(a)) => (a, a),
                                (None, None) => unreachable!("the column has a finite sample"),
                            };
                            prop_assert!(v >= lo - 1e-9 * lo.abs().max(1.0) && v <= hi + 1e-9 * hi.abs().max(1.0));
                        }
                    }
                }
            }
        }
    }
}
