//! DTW against a hand-written dynamic programme (cross-checked with tslearn and dtaidistance
//! by the fixture script), properties (proptest), degenerate inputs and errors.

use proptest::prelude::*;
use serde::Deserialize;
use surgemark::core::dtw::{Dtw, DtwError, LocalCost, align_to_median, median_length_index};
use surgemark::core::linalg::Matrix;

#[derive(Deserialize)]
struct Ref {
    distance: f64,
    path: Vec<(usize, usize)>,
}

#[derive(Deserialize)]
struct Case {
    n: usize,
    m: usize,
    radius: Option<usize>,
    a: Vec<Vec<f64>>,
    b: Vec<Vec<f64>>,
    euclidean: Ref,
    sqeuclidean_sqrt: Ref,
}

#[derive(Deserialize)]
struct Fixture {
    cases: Vec<Case>,
}

fn m(rows: &[Vec<f64>]) -> Matrix {
    Matrix::from_rows(rows).unwrap()
}

fn dtw(cost: LocalCost, r: Option<usize>) -> Dtw {
    Dtw { cost, band: r }
}

#[test]
fn matches_reference_distances_and_paths() {
    let fx: Fixture =
        serde_json::from_str(include_str!("fixtures/core/dtw_reference.json")).unwrap();
    assert_eq!(fx.cases.len(), 8);
    for c in &fx.cases {
        let (a, b) = (m(&c.a), m(&c.b));
        for (cost, r) in [
            (LocalCost::Euclidean, &c.euclidean),
            (LocalCost::SquaredEuclideanSqrt, &c.sqeuclidean_sqrt),
        ] {
            let dt = dtw(cost, c.radius);
            let what = format!("{}×{} r={:?} {:?}", c.n, c.m, c.radius, cost);
            let d = dt.distance(&a, &b).unwrap();
            assert!(
                (d - r.distance).abs() < 1e-10 * r.distance.max(1.0),
                "{what}: {d} vs {}",
                r.distance
            );
            // distance() swaps the arguments internally when b is longer: both orders agree.
            let d2 = dt.distance(&b, &a).unwrap();
            assert!(
                (d2 - r.distance).abs() < 1e-10 * r.distance.max(1.0),
                "{what} swapped"
            );
            let al = dt.align(&a, &b).unwrap();
            assert!(
                (al.distance - r.distance).abs() < 1e-10 * r.distance.max(1.0),
                "{what}: align"
            );
            assert_eq!(al.path, r.path, "{what}: path");
        }
    }
}

#[test]
fn euclidean_and_squared_costs_differ() {
    let a = m(&[vec![0.0], vec![1.0], vec![2.0]]);
    let b = m(&[vec![0.0], vec![3.0]]);
    // Best path (0,0),(1,0),(2,1): costs 0, 1, 1 → Euclidean 2; squared √(0 + 1 + 1) = √2.
    let e = dtw(LocalCost::Euclidean, None).distance(&a, &b).unwrap();
    let s = dtw(LocalCost::SquaredEuclideanSqrt, None)
        .distance(&a, &b)
        .unwrap();
    assert!((e - 2.0).abs() < 1e-12);
    assert!((s - 2f64.sqrt()).abs() < 1e-12);
}

#[test]
fn band_zero_on_equal_lengths_is_the_diagonal() {
    let a = m(&[vec![0.0], vec![5.0], vec![0.0], vec![5.0]]);
    let b = m(&[vec![5.0], vec![0.0], vec![5.0], vec![0.0]]);
    let al = dtw(LocalCost::Euclidean, Some(0)).align(&a, &b).unwrap();
    assert_eq!(al.path, vec![(0, 0), (1, 1), (2, 2), (3, 3)]);
    assert!((al.distance - 20.0).abs() < 1e-12);
    // Unconstrained, the sequences shift by one: far cheaper.
    let free = dtw(LocalCost::Euclidean, None).distance(&a, &b).unwrap();
    assert!(free < 20.0);
}

#[test]
fn length_one_sequences() {
    let a = m(&[vec![1.0, 2.0]]);
    let b = m(&[vec![1.0, 2.0], vec![4.0, 6.0], vec![1.0, 2.0]]);
    let al = dtw(LocalCost::Euclidean, None).align(&a, &b).unwrap();
    assert_eq!(al.path, vec![(0, 0), (0, 1), (0, 2)]);
    assert!((al.distance - 5.0).abs() < 1e-12);
    assert_eq!(
        dtw(LocalCost::Euclidean, Some(0)).distance(&a, &a).unwrap(),
        0.0
    );
}

#[test]
fn constant_and_huge_values() {
    let a = m(&vec![vec![3.0, 3.0]; 50]);
    let b = m(&vec![vec![3.0, 3.0]; 20]);
    assert_eq!(
        dtw(LocalCost::Euclidean, None).distance(&a, &b).unwrap(),
        0.0
    );
    let big = m(&[vec![1e150], vec![-1e150]]);
    let d = dtw(LocalCost::Euclidean, None)
        .distance(&big, &big)
        .unwrap();
    assert_eq!(d, 0.0);
    let d = dtw(LocalCost::Euclidean, None)
        .distance(&big, &m(&[vec![0.0], vec![0.0]]))
        .unwrap();
    assert!(!d.is_nan());
    let tiny = m(&[vec![1e-300], vec![3e-300]]);
    let d = dtw(LocalCost::SquaredEuclideanSqrt, None)
        .distance(&tiny, &m(&[vec![0.0]]))
        .unwrap();
    assert!(!d.is_nan() && d >= 0.0);
}

#[test]
fn long_sequences_in_a_band() {
    // 20 000 × 20 000 with a narrow band runs in O(n·r) time and O(n) memory.
    let a: Vec<Vec<f64>> = (0..20_000).map(|i| vec![(i as f64 * 0.01).sin()]).collect();
    let b: Vec<Vec<f64>> = (0..20_000)
        .map(|i| vec![(i as f64 * 0.01 + 0.02).sin()])
        .collect();
    let d = dtw(LocalCost::Euclidean, Some(5))
        .distance(&m(&a), &m(&b))
        .unwrap();
    assert!(d.is_finite() && d > 0.0 && d < 20_000.0 * 0.03);
}

#[test]
fn median_alignment_warps_onto_the_reference() {
    // The same shape at three speeds; the median-length one is the reference.
    let shape = |len: usize| -> Matrix {
        let rows: Vec<Vec<f64>> = (0..len)
            .map(|i| {
                let t = i as f64 / (len - 1) as f64;
                vec![(t * 3.0).sin(), t * t]
            })
            .collect();
        m(&rows)
    };
    let seqs = vec![shape(40), shape(25), shape(60)];
    let al = align_to_median(&seqs, &Dtw::new(LocalCost::Euclidean)).unwrap();
    assert_eq!(al.reference, 0);
    assert_eq!(al.warped.len(), 3);
    assert_eq!(al.warped[0], seqs[0]);
    assert_eq!(al.distances[0], 0.0);
    for (k, w) in al.warped.iter().enumerate() {
        assert_eq!(w.rows(), 40, "sequence {k}");
        assert_eq!(w.cols(), 2);
        // Warped frames follow the reference closely.
        for i in 0..40 {
            for j in 0..2 {
                assert!(
                    (w.get(i, j) - seqs[0].get(i, j)).abs() < 0.1,
                    "seq {k} frame {i}"
                );
            }
        }
        let p = &al.paths[k];
        assert_eq!(p.first(), Some(&(0, 0)));
        assert_eq!(p.last(), Some(&(39, seqs[k].rows() - 1)));
    }
}

#[test]
fn warped_frames_average_the_matched_frames() {
    let r = m(&[vec![0.0], vec![10.0], vec![20.0]]);
    // 0, 9, 11, 20: frames 9 and 11 both match reference frame 1 → averaged to 10.
    let s = m(&[vec![0.0], vec![9.0], vec![11.0], vec![20.0]]);
    let other = m(&[vec![0.0], vec![5.0], vec![9.0], vec![11.0], vec![20.0]]);
    let al = align_to_median(&[r.clone(), s, other], &Dtw::new(LocalCost::Euclidean)).unwrap();
    assert_eq!(al.reference, 1);
    assert_eq!(al.warped[0].rows(), 4);
    let al = align_to_median(
        &[
            r.clone(),
            m(&[vec![0.0], vec![9.0], vec![11.0], vec![20.0]]),
        ],
        &Dtw::new(LocalCost::Euclidean),
    )
    .unwrap();
    assert_eq!(al.reference, 0);
    assert_eq!(al.warped[1].as_slice(), &[0.0, 10.0, 20.0]);
}

#[test]
fn median_index_rule() {
    assert_eq!(median_length_index(&[10, 40, 20, 30]), Some(2));
    assert_eq!(median_length_index(&[5, 5, 5]), Some(1));
    assert_eq!(median_length_index(&[7]), Some(0));
    assert_eq!(median_length_index(&[]), None);
}

#[test]
fn errors() {
    let a = m(&[vec![1.0, 2.0]]);
    let d = Dtw::default();
    assert_eq!(
        d.distance(&Matrix::zeros(0, 2), &a).unwrap_err(),
        DtwError::EmptySequence { index: 0 }
    );
    assert_eq!(
        d.align(&a, &Matrix::zeros(0, 2)).unwrap_err(),
        DtwError::EmptySequence { index: 1 }
    );
    assert_eq!(
        d.distance(&Matrix::zeros(3, 0), &a).unwrap_err(),
        DtwError::NoFeatures { index: 0 }
    );
    assert_eq!(
        d.distance(&a, &m(&[vec![1.0, 2.0, 3.0]])).unwrap_err(),
        DtwError::DimensionMismatch {
            index: 1,
            expected: 2,
            got: 3
        }
    );
    assert_eq!(
        d.distance(&a, &m(&[vec![1.0, f64::NAN]])).unwrap_err(),
        DtwError::NonFinite {
            index: 1,
            row: 0,
            col: 1
        }
    );
    assert_eq!(align_to_median(&[], &d).unwrap_err(), DtwError::NoSequences);
    assert_eq!(
        align_to_median(&[a.clone(), m(&[vec![1.0]])], &d).unwrap_err(),
        DtwError::DimensionMismatch {
            index: 1,
            expected: 2,
            got: 1
        }
    );
    let e = align_to_median(&[a, Matrix::zeros(0, 2)], &d).unwrap_err();
    assert!(e.to_string().contains("sequence 1 is empty"));
}

fn seq() -> impl Strategy<Value = Matrix> {
    (1usize..4).prop_flat_map(|d| {
        prop::collection::vec(prop::collection::vec(-10.0f64..10.0, d), 1..25).prop_map(|r| m(&r))
    })
}

fn pair() -> impl Strategy<Value = (Matrix, Matrix)> {
    (1usize..4).prop_flat_map(|d| {
        let s = prop::collection::vec(prop::collection::vec(-10.0f64..10.0, d), 1..25);
        (s.clone(), s).prop_map(|(a, b)| (m(&a), m(&b)))
    })
}

fn cost() -> impl Strategy<Value = LocalCost> {
    prop_oneof![
        Just(LocalCost::Euclidean),
        Just(LocalCost::SquaredEuclideanSqrt)
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn self_distance_is_zero(a in seq(), c in cost(), r in prop::option::of(0usize..5)) {
        prop_assert_eq!(dtw(c, r).distance(&a, &a).unwrap(), 0.0);
    }

    #[test]
    fn symmetric((a, b) in pair(), c in cost(), r in prop::option::of(0usize..5)) {
        let d = dtw(c, r);
        let x = d.distance(&a, &b).unwrap();
        let y = d.distance(&b, &a).unwrap();
        prop_assert!((x - y).abs() <= 1e-12 * x.max(1.0));
        // The anti-diagonal distance and the row-wise path programme agree bit for bit.
        let p = d.align(&a, &b).unwrap();
        prop_assert_eq!(p.distance, x);
        prop_assert_eq!(d.align(&b, &a).unwrap().distance, x);
    }

    #[test]
    fn full_band_equals_unconstrained((a, b) in pair(), c in cost()) {
        let r = a.rows().max(b.rows());
        let x = dtw(c, None).distance(&a, &b).unwrap();
        let y = dtw(c, Some(r)).distance(&a, &b).unwrap();
        prop_assert_eq!(x, y);
    }

    #[test]
    fn band_never_lowers_the_distance((a, b) in pair(), c in cost(), r in 0usize..4) {
        let x = dtw(c, None).distance(&a, &b).unwrap();
        let y = dtw(c, Some(r)).distance(&a, &b).unwrap();
        prop_assert!(y >= x - 1e-12 * x.max(1.0));
    }

    #[test]
    fn path_is_valid_and_its_cost_is_the_distance((a, b) in pair(), r in prop::option::of(0usize..4)) {
        let al = dtw(LocalCost::Euclidean, r).align(&a, &b).unwrap();
        prop_assert_eq!(al.path[0], (0, 0));
        prop_assert_eq!(*al.path.last().unwrap(), (a.rows() - 1, b.rows() - 1));
        let mut sum = 0.0;
        for w in al.path.windows(2) {
            let (di, dj) = (w[1].0 - w[0].0, w[1].1 - w[0].1);
            prop_assert!(di <= 1 && dj <= 1 && di + dj >= 1);
        }
        for &(i, j) in &al.path {
            sum += a.row(i).iter().zip(b.row(j)).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
        }
        prop_assert!((sum - al.distance).abs() <= 1e-9 * sum.max(1.0));
    }
}

/// Sequences long enough to cross several strips (32 anti-diagonals) and row blocks (64 rows)
/// of the tiled `distance`, with lengths that leave partial blocks and odd tails: the tiled
/// distance must equal the row-wise `align` bit for bit, for both costs, with and without a
/// band (including bands narrow enough to leave every other diagonal empty).
#[test]
fn tiled_distance_equals_rowwise_align_on_long_sequences() {
    // Deterministic pseudo-random frames (an LCG; the values only need to be irregular).
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (state >> 11) as f64 / (1u64 << 53) as f64 * 4.0 - 2.0
    };
    let mut frames = |n: usize, d: usize| {
        let v: Vec<f64> = (0..n * d).map(|_| next()).collect();
        Matrix::new(n, d, v).unwrap()
    };
    let cases = [
        (150, 97, 5),
        (97, 150, 3),
        (200, 200, 20),
        (71, 300, 1),
        (129, 131, 7),
    ];
    let mut checked = 0;
    for (n, mm, d) in cases {
        let a = frames(n, d);
        let b = frames(mm, d);
        for c in [LocalCost::Euclidean, LocalCost::SquaredEuclideanSqrt] {
            for r in [None, Some(0), Some(1), Some(7), Some(40)] {
                let dt = dtw(c, r);
                let x = dt.distance(&a, &b).unwrap();
                let al = dt.align(&a, &b).unwrap();
                assert!(x.is_finite() && x > 0.0, "{n}×{mm}×{d} {c:?} {r:?}: {x}");
                assert_eq!(x, al.distance, "{n}×{mm}×{d} {c:?} {r:?}");
                assert_eq!(
                    dt.distance(&b, &a).unwrap(),
                    x,
                    "{n}×{mm}×{d} {c:?} {r:?} swapped"
                );
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 50);
}
