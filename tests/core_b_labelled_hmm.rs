//! Gaussian-emission HMM: log-domain Viterbi and forward against hmmlearn's GaussianHMM,
//! Gaussian densities against scipy, and supervised (labelled) estimation.

use std::ops::ControlFlow;

use serde_json::Value;
use surgemark::core::hmm::{FullGaussian, HmmError, LabelledHmm, LabelledHmmConfig, LogHmm};
use surgemark::core::linalg::Matrix;
use surgemark::core::progress::{Progress, no_progress};

fn fixture(name: &str) -> Value {
    let path = format!("{}/tests/fixtures/core/{name}", env!("CARGO_MANIFEST_DIR"));
    serde_json::from_str(&std::fs::read_to_string(path).expect("fixture")).expect("JSON")
}

fn floats(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(xs) => xs.iter().flat_map(floats).collect(),
        Value::Number(x) => vec![x.as_f64().expect("number")],
        other => panic!("not numeric: {other}"),
    }
}

#[test]
fn gaussian_log_domain_hmm_matches_hmmlearn() {
    let fx = fixture("hmm_gaussian.json");
    let (n, d) = (3, 3);
    let means = floats(&fx["means"]);
    let covars = floats(&fx["covars"]);
    let gaussians: Vec<FullGaussian> = (0..n)
        .map(|s| {
            FullGaussian::from_mean_cov(
                means[s * d..(s + 1) * d].to_vec(),
                covars[s * d * d..(s + 1) * d * d].to_vec(),
            )
            .expect("positive definite")
        })
        .collect();
    let x = floats(&fx["X"]);
    let t_len = x.len() / d;
    let mut e = vec![0.0; t_len * n];
    let mut scratch = vec![0.0; d];
    for t in 0..t_len {
        for s in 0..n {
            e[t * n + s] = gaussians[s].log_pdf(&x[t * d..(t + 1) * d], &mut scratch);
        }
    }
    for (k, (g, w)) in e.iter().zip(floats(&fx["frame_logpdf"])).enumerate() {
        assert!((g - w).abs() < 1e-10, "log pdf {k}: {g} vs {w}");
    }
    for s in 0..n {
        let c = gaussians[s].covariance();
        for (a, b) in c.iter().zip(&covars[s * d * d..(s + 1) * d * d]) {
            assert!((a - b).abs() < 1e-12);
        }
    }
    let hmm = LogHmm::from_probabilities(&floats(&fx["startprob"]), &floats(&fx["transmat"]), None)
        .expect("chain");
    let score = hmm.forward(&e).expect("forward");
    let want = fx["score"].as_f64().expect("score");
    assert!(
        (score - want).abs() < 1e-9 * want.abs(),
        "{score} vs {want}"
    );
    let path = hmm.viterbi(&e).expect("viterbi");
    let want_states: Vec<usize> = floats(&fx["viterbi_states"])
        .iter()
        .map(|&s| s as usize)
        .collect();
    assert_eq!(path.states, want_states);
    let want = fx["viterbi_log_prob"].as_f64().expect("viterbi");
    assert!((path.log_prob - want).abs() < 1e-9 * want.abs());
}

fn matrix(rows: &[Vec<f64>]) -> Matrix {
    Matrix::from_rows(rows).expect("rectangular")
}

#[test]
fn supervised_transitions_are_the_frame_counts() {
    // Sequence A: 0 0 0 1 1; sequence B: 0 1 1 1. One feature.
    let xa = matrix(&[vec![0.0], vec![0.1], vec![-0.1], vec![5.0], vec![5.2]]);
    let xb = matrix(&[vec![0.05], vec![4.9], vec![5.1], vec![5.0]]);
    let labels = vec![vec![0, 0, 0, 1, 1], vec![0, 1, 1, 1]];
    let config = LabelledHmmConfig::new(3)
        .transition_pseudocount(0.0)
        .start_pseudocount(0.0);
    let m = LabelledHmm::fit(
        &config,
        &[xa.clone(), xb.clone()],
        &labels,
        &mut no_progress,
    )
    .expect("fit");
    let a = |i: usize, j: usize| m.chain().log_trans()[i * 3 + j].exp();
    // Label 0: 4 frames, 2 stays, 2 exits (both to 1). Label 1: 5 frames, 3 stays, 2 ends.
    assert!((a(0, 0) - 0.5).abs() < 1e-12);
    assert!((a(0, 1) - 0.5).abs() < 1e-12);
    assert_eq!(a(0, 2), 0.0);
    assert!((a(1, 1) - 0.6).abs() < 1e-12);
    assert_eq!(a(1, 0), 0.0);
    let end = m.chain().log_end().expect("end model");
    assert!((end[1].exp() - 0.4).abs() < 1e-12);
    assert_eq!(end[0], f64::NEG_INFINITY);
    assert_eq!(m.chain().log_start()[0], 0.0);
    assert_eq!(m.chain().log_start()[1], f64::NEG_INFINITY);
    // Label 2 has no frames: never decoded, no emission.
    assert!(!m.label_seen(2) && m.label_seen(0));
    assert!(m.gaussian(2, 0).is_none());
    // Emissions: label 0 has mean of its 4 frames.
    let g0 = m.gaussian(0, 0).expect("label 0");
    assert!((g0.mean()[0] - 0.0125).abs() < 1e-12);
    // Decoding the training sequences returns their labels.
    assert_eq!(m.decode(&xa).expect("decode").labels, labels[0]);
    assert_eq!(m.decode(&xb).expect("decode").labels, labels[1]);
    // Rows of the chain (with the end) sum to one.
    for (s, e) in end.iter().enumerate().take(2) {
        let row: f64 = (0..3).map(|j| a(s, j)).sum::<f64>() + e.exp();
        assert!((row - 1.0).abs() < 1e-12, "row {s} sums to {row}");
    }
}

#[test]
fn pseudocount_smooths_the_grammar_only() {
    let x = matrix(&[
        vec![0.0],
        vec![0.1],
        vec![5.0],
        vec![5.1],
        vec![9.0],
        vec![9.1],
    ]);
    let labels = vec![vec![0, 0, 1, 1, 2, 2]];
    let m = LabelledHmm::fit(
        &LabelledHmmConfig::new(3).transition_pseudocount(1.0),
        &[x],
        &labels,
        &mut no_progress,
    )
    .expect("fit");
    let g = m.grammar();
    // Label 0 → {1: 1 + 1, 2: 0 + 1, end: 0 + 1} / 4.
    assert!((g[1] - 0.5).abs() < 1e-12);
    assert!((g[2] - 0.25).abs() < 1e-12);
    assert!((g[3] - 0.25).abs() < 1e-12);
    assert_eq!(g[0], 0.0, "a label never follows itself");
    // Self-loop stays the frame estimate: 1 stay out of 2 frames.
    assert!((m.chain().log_trans()[0].exp() - 0.5).abs() < 1e-12);
}

/// Three labels in the order 0 → 1 → 2 (with 1 ↔ 2 repeats), 2-D features, noisy.
fn synthetic(seed: u64, n_seq: usize) -> (Vec<Matrix>, Vec<Vec<usize>>) {
    let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
    let mut uniform = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64) / ((1u64 << 53) as f64)
    };
    let means = [[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]];
    let mut xs = Vec::new();
    let mut ls = Vec::new();
    for _ in 0..n_seq {
        let mut order = vec![0usize];
        for _ in 0..3 {
            order.push(1);
            order.push(2);
        }
        let mut rows = Vec::new();
        let mut labels = Vec::new();
        for &l in &order {
            let dur = 15 + (uniform() * 20.0) as usize;
            for _ in 0..dur {
                // Box-Muller noise, sd 1.2: frame-wise classification alone makes mistakes.
                let (u1, u2) = (uniform().max(1e-12), uniform());
                let r = (-2.0 * u1.ln()).sqrt();
                let (n1, n2) = (
                    r * (std::f64::consts::TAU * u2).cos(),
                    r * (std::f64::consts::TAU * u2).sin(),
                );
                rows.push(vec![means[l][0] + 1.2 * n1, means[l][1] + 1.2 * n2]);
                labels.push(l);
            }
        }
        xs.push(matrix(&rows));
        ls.push(labels);
    }
    (xs, ls)
}

#[test]
fn segmentation_of_new_sequences_beats_framewise_classification() {
    let (train_x, train_l) = synthetic(1, 8);
    let (test_x, test_l) = synthetic(2, 3);
    for k in [1usize, 3] {
        let m = LabelledHmm::fit(
            &LabelledHmmConfig::new(3).substates(k),
            &train_x,
            &train_l,
            &mut no_progress,
        )
        .expect("fit");
        assert_eq!(m.n_states(), 3 * k);
        let (mut correct, mut frame_correct, mut total) = (0, 0, 0);
        for (x, l) in test_x.iter().zip(&test_l) {
            let seg = m.decode(x).expect("decode");
            assert!(seg.log_score.is_finite());
            correct += seg.labels.iter().zip(l).filter(|(a, b)| a == b).count();
            // Frame-wise argmax of the emissions, for comparison.
            let e = m.emission_log_likelihoods(x).expect("emissions");
            let ns = m.n_states();
            for (t, &truth) in l.iter().enumerate() {
                let row = &e[t * ns..(t + 1) * ns];
                let best = (0..ns)
                    .max_by(|&a, &b| row[a].total_cmp(&row[b]))
                    .expect("states");
                frame_correct += usize::from(best / k == truth);
            }
            total += l.len();
        }
        let acc = correct as f64 / total as f64;
        let frame_acc = frame_correct as f64 / total as f64;
        assert!(acc > 0.95, "{k} sub-states: accuracy {acc}");
        assert!(
            acc > frame_acc + 0.05,
            "HMM {acc} vs frame-wise {frame_acc}"
        );
    }
}

#[test]
fn emission_weight_trades_emissions_against_transitions() {
    let (train_x, train_l) = synthetic(3, 6);
    let (test_x, _) = synthetic(4, 1);
    let m = LabelledHmm::fit(
        &LabelledHmmConfig::new(3),
        &train_x,
        &train_l,
        &mut no_progress,
    )
    .expect("fit");
    let e = m.emission_log_likelihoods(&test_x[0]).expect("emissions");
    let count_segments = |labels: &[usize]| 1 + labels.windows(2).filter(|w| w[0] != w[1]).count();
    let heavy = m.decode_emissions(&e, 50.0).expect("decode");
    let light = m.decode_emissions(&e, 0.2).expect("decode");
    // Heavier emissions follow the frames (more segments); lighter ones trust the grammar.
    assert!(count_segments(&heavy.labels) >= count_segments(&light.labels));
    let mut m2 = m.clone();
    m2.set_emission_weight(0.2).expect("weight");
    assert_eq!(m2.decode(&test_x[0]).expect("decode").labels, light.labels);
    assert!(m2.score(&test_x[0]).expect("score") >= light.log_score);
    assert!(matches!(
        m2.set_emission_weight(0.0),
        Err(HmmError::InvalidParameter {
            name: "emission_weight",
            ..
        })
    ));
}

/// The q = 0 log score of a state path: ln π + Σ ln a + w · Σ ln b + ln end.
fn path_score(m: &LabelledHmm, e: &[f64], w: f64, states: &[usize]) -> f64 {
    let ns = m.n_states();
    let c = m.chain();
    let mut s = c.log_start()[states[0]];
    for (t, &st) in states.iter().enumerate() {
        s += w * e[t * ns + st];
        if t > 0 {
            s += c.log_trans()[states[t - 1] * ns + st];
        }
    }
    s + c
        .log_end()
        .map_or(0.0, |end| end[*states.last().expect("a path")])
}

#[test]
fn insertion_penalty_adds_q_per_label_change_and_trades_segments() {
    let (train_x, train_l) = synthetic(3, 6);
    let (test_x, _) = synthetic(4, 1);
    let m = LabelledHmm::fit(
        &LabelledHmmConfig::new(3).substates(2),
        &train_x,
        &train_l,
        &mut no_progress,
    )
    .expect("fit");
    let e = m.emission_log_likelihoods(&test_x[0]).expect("emissions");
    let w = 0.3;
    let changes = |labels: &[usize]| labels.windows(2).filter(|p| p[0] != p[1]).count();
    // q = 0 is the plain decoding, path and score.
    let plain = m.decode_emissions(&e, w).expect("decode");
    let zero = m
        .decode_emissions_with_insertion(&e, w, 0.0)
        .expect("decode");
    assert_eq!(zero.states, plain.states);
    assert_eq!(zero.log_score, plain.log_score);
    let mut last_changes = 0;
    for q in [-20.0, -3.0, 0.0, 3.0, 20.0, 200.0] {
        let d = m.decode_emissions_with_insertion(&e, w, q).expect("decode");
        assert_eq!(d.labels, d.states.iter().map(|s| s / 2).collect::<Vec<_>>());
        // The score is the path's plain score plus q per change of label (moves between
        // sub-states of one label are not changes).
        let n = changes(&d.labels);
        let expected = path_score(&m, &e, w, &d.states) + q * n as f64;
        assert!(
            (d.log_score - expected).abs() < 1e-6 * expected.abs().max(1.0),
            "q = {q}: {} against {expected}",
            d.log_score
        );
        // Viterbi is optimal for its own objective: the plain path scores no better under q.
        let plain_under_q =
            path_score(&m, &e, w, &plain.states) + q * changes(&plain.labels) as f64;
        assert!(d.log_score >= plain_under_q - 1e-9, "q = {q}");
        // A larger bonus never gives fewer segments.
        assert!(n >= last_changes, "q = {q}: {n} < {last_changes}");
        last_changes = n;
        if q == -20.0 {
            // The grammar's shortest route through the task (0 → 1 → 2), nothing inserted.
            assert!(n <= changes(&plain.labels));
        }
        if q == 200.0 {
            assert!(n > changes(&plain.labels), "a large bonus inserts segments");
        }
    }
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        assert!(matches!(
            m.decode_emissions_with_insertion(&e, w, bad),
            Err(HmmError::InvalidParameter {
                name: "insertion_penalty",
                ..
            })
        ));
    }
    assert!(matches!(
        m.decode_emissions_with_insertion(&e, 0.0, 1.0),
        Err(HmmError::InvalidParameter {
            name: "emission_weight",
            ..
        })
    ));
}

#[test]
fn degenerate_and_invalid_inputs() {
    // One frame, one label, constant feature: regularised, decodes, no NaN.
    let x = matrix(&[vec![1.0, 1.0]]);
    let m = LabelledHmm::fit(
        &LabelledHmmConfig::new(2),
        std::slice::from_ref(&x),
        &[vec![1]],
        &mut no_progress,
    )
    .expect("single frame");
    let seg = m.decode(&x).expect("decode");
    assert_eq!(seg.labels, vec![1]);
    assert!(seg.log_score.is_finite());
    // A constant channel over many frames.
    let xc = matrix(&vec![vec![2.0, 0.5]; 50]);
    let m = LabelledHmm::fit(
        &LabelledHmmConfig::new(1),
        std::slice::from_ref(&xc),
        &[vec![0; 50]],
        &mut no_progress,
    )
    .expect("constant");
    assert!(m.score(&xc).expect("score").is_finite());
    // Errors.
    let cfg = LabelledHmmConfig::new(2);
    let none: Vec<Vec<usize>> = Vec::new();
    assert!(matches!(
        LabelledHmm::fit(&cfg, &[], &none, &mut no_progress),
        Err(HmmError::NoSequences)
    ));
    assert!(matches!(
        LabelledHmm::fit(
            &cfg,
            std::slice::from_ref(&x),
            &[vec![0, 1]],
            &mut no_progress
        ),
        Err(HmmError::LabelLength {
            sequence: 0,
            frames: 1,
            labels: 2
        })
    ));
    assert!(matches!(
        LabelledHmm::fit(&cfg, std::slice::from_ref(&x), &[vec![2]], &mut no_progress),
        Err(HmmError::LabelOutOfRange {
            label: 2,
            n_labels: 2,
            ..
        })
    ));
    let bad = matrix(&[vec![1.0, f64::NAN]]);
    assert!(matches!(
        LabelledHmm::fit(
            &cfg,
            std::slice::from_ref(&bad),
            &[vec![0]],
            &mut no_progress
        ),
        Err(HmmError::NonFiniteFeature {
            sequence: 0,
            frame: 0,
            column: 1
        })
    ));
    let three = matrix(&[vec![1.0, 2.0, 3.0]]);
    assert!(matches!(
        LabelledHmm::fit(
            &cfg,
            &[x.clone(), three.clone()],
            &[vec![0], vec![0]],
            &mut no_progress
        ),
        Err(HmmError::Dimension {
            sequence: 1,
            expected: 2,
            got: 3
        })
    ));
    let m = LabelledHmm::fit(&cfg, std::slice::from_ref(&x), &[vec![0]], &mut no_progress)
        .expect("fit");
    assert!(matches!(m.decode(&three), Err(HmmError::Dimension { .. })));
    assert!(matches!(
        m.decode(&bad),
        Err(HmmError::NonFiniteFeature { .. })
    ));
    assert!(matches!(
        m.decode(&Matrix::zeros(0, 2)),
        Err(HmmError::EmptySequence { .. })
    ));
    for cfg in [
        LabelledHmmConfig::new(2).substates(0),
        LabelledHmmConfig::new(2).emission_weight(-1.0),
        LabelledHmmConfig::new(2).transition_pseudocount(f64::NAN),
        LabelledHmmConfig::new(2).reg_covar(-1.0),
    ] {
        assert!(matches!(
            LabelledHmm::fit(&cfg, std::slice::from_ref(&x), &[vec![0]], &mut no_progress),
            Err(HmmError::InvalidParameter { .. })
        ));
    }
    assert!(matches!(
        LabelledHmm::fit(
            &LabelledHmmConfig::new(0),
            std::slice::from_ref(&x),
            &[vec![0]],
            &mut no_progress
        ),
        Err(HmmError::NoStates)
    ));
    // Zero regularisation on a constant channel: a clear error, not NaN.
    assert!(matches!(
        LabelledHmm::fit(
            &LabelledHmmConfig::new(1).reg_covar(0.0),
            &[xc],
            &[vec![0; 50]],
            &mut no_progress
        ),
        Err(HmmError::SingularCovariance {
            label: 0,
            substate: 0,
            frames: 50
        })
    ));
}

#[test]
fn sub_states_split_segments_in_order_and_fitting_can_be_cancelled() {
    // One segment of 6 frames over 3 sub-states: frames 0-1, 2-3, 4-5.
    let x = matrix(&[
        vec![0.0],
        vec![0.0],
        vec![1.0],
        vec![1.0],
        vec![2.0],
        vec![2.0],
    ]);
    let m = LabelledHmm::fit(
        &LabelledHmmConfig::new(1).substates(3),
        std::slice::from_ref(&x),
        &[vec![0; 6]],
        &mut no_progress,
    )
    .expect("fit");
    for k in 0..3 {
        assert!((m.gaussian(0, k).expect("sub-state").mean()[0] - k as f64).abs() < 1e-12);
    }
    let seg = m.decode(&x).expect("decode");
    assert_eq!(seg.states, vec![0, 0, 1, 1, 2, 2]);
    let mut calls = 0;
    let mut cancel = |_: Progress| {
        calls += 1;
        ControlFlow::Break(())
    };
    assert!(matches!(
        LabelledHmm::fit(
            &LabelledHmmConfig::new(1).substates(3),
            &[x],
            &[vec![0; 6]],
            &mut cancel
        ),
        Err(HmmError::Cancelled { completed: 1 })
    ));
    assert_eq!(calls, 1);
}

#[test]
fn labelled_hmm_is_send_sync_and_serialisable() {
    fn check<T: Send + Sync>() {}
    check::<LabelledHmm>();
    let (x, l) = synthetic(5, 2);
    let m = LabelledHmm::fit(
        &LabelledHmmConfig::new(3).substates(2),
        &x,
        &l,
        &mut no_progress,
    )
    .expect("fit");
    let json = serde_json::to_string(&m).expect("serialise");
    let back: LabelledHmm = serde_json::from_str(&json).expect("deserialise");
    assert_eq!(
        back.decode(&x[0]).expect("decode"),
        m.decode(&x[0]).expect("decode")
    );
}

#[test]
fn gmm_emissions_decode_and_shrink_to_the_data() {
    use surgemark::core::hmm::Emission;
    let (train_x, train_l) = synthetic(6, 6);
    let (test_x, test_l) = synthetic(7, 2);
    let config = LabelledHmmConfig::new(3)
        .substates(2)
        .reg_covar(1e-3)
        .emission(Emission::Mixture {
            n_components: 2,
            max_iter: 50,
            seed: 1,
        });
    let m = LabelledHmm::fit(&config, &train_x, &train_l, &mut no_progress).expect("fit");
    assert_eq!(m.mixture(1, 0).expect("GMM").n_components(), 2);
    assert!(m.gaussian(1, 0).is_none());
    let (mut ok, mut total) = (0, 0);
    for (x, l) in test_x.iter().zip(&test_l) {
        let seg = m.decode(x).expect("decode");
        ok += seg.labels.iter().zip(l).filter(|(a, b)| a == b).count();
        total += l.len();
    }
    assert!(ok as f64 / total as f64 > 0.95, "{ok}/{total}");
    // A label with a single frame gets a one-component mixture.
    let x = matrix(&[vec![0.0], vec![0.2], vec![0.1], vec![7.0]]);
    let one = LabelledHmm::fit(
        &LabelledHmmConfig::new(2).emission(Emission::Mixture {
            n_components: 3,
            max_iter: 20,
            seed: 0,
        }),
        &[x],
        &[vec![0, 0, 0, 1]],
        &mut no_progress,
    )
    .expect("fit");
    assert_eq!(one.mixture(1, 0).expect("GMM").n_components(), 1);
    assert!(matches!(
        LabelledHmm::fit(
            &LabelledHmmConfig::new(2).emission(Emission::Mixture {
                n_components: 0,
                max_iter: 20,
                seed: 0
            }),
            &train_x,
            &train_l,
            &mut no_progress,
        ),
        Err(HmmError::InvalidParameter {
            name: "n_components",
            ..
        })
    ));
}

/// The covariance prior: `FullGaussian::fit_map` is the mode of the inverse-Wishart posterior
/// (scipy's `invwishart.mode`, fixture from scripts/fixtures/make_core_b_fixtures.py) plus
/// `reg_covar`·I, with scipy's log-densities under it — also with fewer frames than features,
/// where the ML covariance is singular. κ = 0 is the ML fit.
#[test]
fn covariance_prior_is_the_inverse_wishart_mode() {
    let fx = fixture("gaussian_map.json");
    for (c, case) in fx["cases"].as_array().expect("cases").iter().enumerate() {
        let rows: Vec<Vec<f64>> = case["x"]
            .as_array()
            .expect("rows")
            .iter()
            .map(floats)
            .collect();
        let x = matrix(&rows);
        let d = x.cols();
        let g = FullGaussian::fit_map(
            &x,
            case["reg_covar"].as_f64().expect("reg"),
            case["prior_frames"].as_f64().expect("kappa"),
            case["prior_variance"].as_f64().expect("tau"),
        )
        .expect("positive definite");
        for (a, b) in g.mean().iter().zip(floats(&case["mean"])) {
            assert!((a - b).abs() < 1e-12, "case {c}: mean {a} vs {b}");
        }
        for (a, b) in g.covariance().iter().zip(floats(&case["covariance"])) {
            assert!((a - b).abs() < 1e-12, "case {c}: covariance {a} vs {b}");
        }
        let pts = floats(&case["points"]);
        let mut scratch = vec![0.0; d];
        for (p, want) in pts.chunks(d).zip(floats(&case["logpdf"])) {
            let got = g.log_pdf(p, &mut scratch);
            assert!(
                (got - want).abs() < 1e-10,
                "case {c}: log pdf {got} vs {want}"
            );
        }
        // No prior: the ML covariance (singular for case 2, 2 frames of 4 features, but for reg);
        // τ does not matter then.
        let ml = FullGaussian::fit(&x, 1e-3).expect("regularised");
        let ml0 = FullGaussian::fit_map(&x, 1e-3, 0.0, 5.0).expect("regularised");
        assert_eq!(ml, ml0);
        if x.rows() < d {
            // The prior keeps the covariance well away from singular: every variance ≥ κτ/(n+κ).
            let kt =
                case["prior_frames"].as_f64().unwrap() * case["prior_variance"].as_f64().unwrap();
            let floor = kt / (x.rows() as f64 + case["prior_frames"].as_f64().unwrap());
            let cov = g.covariance();
            assert!((0..d).all(|i| cov[i * d + i] >= floor), "{cov:?}");
        }
    }
}

/// A label seen in few, nearly identical frames: without the prior its Gaussian is a spike that
/// a new instance a little off its training frames cannot reach, so the decoder gives those
/// frames to the broad neighbour; with the prior the label is recognised. The settings are
/// checked: κ ≥ 0, τ > 0, and no prior with mixture emissions.
#[test]
fn covariance_prior_lets_a_rarely_seen_label_be_decoded() {
    use surgemark::core::hmm::Emission;
    // Label 0: broad, 2-D N(0, 1)-ish; label 1: only 6 frames, at (3, 3) ± 0.001.
    let mut rows = Vec::new();
    let mut labels = Vec::new();
    for t in 0..60 {
        let a = ((t * 37 % 17) as f64 - 8.0) / 8.0;
        let b = ((t * 53 % 19) as f64 - 9.0) / 9.0;
        rows.push(vec![a, b]);
        labels.push(0);
    }
    for t in 0..6 {
        rows.push(vec![3.0 + 0.001 * t as f64, 3.0 - 0.001 * t as f64]);
        labels.push(1);
    }
    for t in 0..60 {
        rows.push(vec![
            ((t * 29 % 13) as f64 - 6.0) / 6.0,
            ((t * 31 % 11) as f64 - 5.0) / 5.0,
        ]);
        labels.push(0);
    }
    let train = matrix(&rows);
    // A new instance of label 1 at (2.6, 3.3) for 6 frames between label-0 frames.
    let mut test_rows: Vec<Vec<f64>> = (0..10).map(|t| vec![0.1 * t as f64 - 0.5, 0.0]).collect();
    test_rows.extend((0..6).map(|_| vec![2.6, 3.3]));
    test_rows.extend((0..10).map(|t| vec![0.0, 0.05 * t as f64]));
    let test = matrix(&test_rows);
    let decode = |kappa: f64| {
        let cfg = LabelledHmmConfig::new(2)
            .reg_covar(1e-6)
            .covariance_prior(kappa, 1.0)
            .use_end(false);
        let m = LabelledHmm::fit(
            &cfg,
            std::slice::from_ref(&train),
            &[labels.clone()],
            &mut no_progress,
        )
        .expect("fit");
        m.decode(&test).expect("decode").labels
    };
    let ml = decode(0.0);
    let map = decode(5.0);
    assert!(ml[10..16].iter().all(|&l| l == 0), "ML: {ml:?}");
    assert_eq!(&map[10..16], &[1; 6], "with the prior: {map:?}");
    assert!(
        map[..10].iter().chain(&map[16..]).all(|&l| l == 0),
        "{map:?}"
    );
    // Settings.
    let one = || std::slice::from_ref(&train);
    for (cfg, name) in [
        (
            LabelledHmmConfig::new(2).covariance_prior(-1.0, 1.0),
            "covariance_prior_frames",
        ),
        (
            LabelledHmmConfig::new(2).covariance_prior(f64::NAN, 1.0),
            "covariance_prior_frames",
        ),
        (
            LabelledHmmConfig::new(2).covariance_prior(5.0, 0.0),
            "covariance_prior_variance",
        ),
        (
            LabelledHmmConfig::new(2)
                .covariance_prior(5.0, 1.0)
                .emission(Emission::Mixture {
                    n_components: 2,
                    max_iter: 10,
                    seed: 0,
                }),
            "covariance_prior_frames",
        ),
    ] {
        match LabelledHmm::fit(&cfg, one(), &[labels.clone()], &mut no_progress) {
            Err(HmmError::InvalidParameter { name: n, .. }) => assert_eq!(n, name),
            other => panic!("{name}: {other:?}"),
        }
    }
}

/// MAP adaptation of the means (Gauvain & Lee 1994): μ̂ = (τ μ + Σ xₜ) / (τ + n) over the frames a
/// path assigns to each sub-state; covariances, unseen states and τ = ∞ leave the model alone.
#[test]
fn adapted_means_are_the_map_estimate_of_the_decoded_frames() {
    let xa = matrix(&[vec![0.0], vec![0.2], vec![-0.2], vec![5.0], vec![5.2]]);
    let labels = vec![vec![0, 0, 0, 1, 1]];
    let config = LabelledHmmConfig::new(3);
    let m = LabelledHmm::fit(
        &config,
        std::slice::from_ref(&xa),
        &labels,
        &mut no_progress,
    )
    .expect("fit");
    let (m0, m1) = (
        m.gaussian(0, 0).expect("0").mean()[0],
        m.gaussian(1, 0).expect("1").mean()[0],
    );
    assert!(m0.abs() < 1e-12 && (m1 - 5.1).abs() < 1e-12);
    // A test recording shifted by +1: four frames decoded as 0, two as 1.
    let x = matrix(&[
        vec![1.0],
        vec![1.2],
        vec![0.8],
        vec![1.0],
        vec![6.0],
        vec![6.2],
    ]);
    let path = [0, 0, 0, 0, 1, 1];
    let a = m.adapt_means(&x, &path, 4.0).expect("adapt");
    // Label 0: (4 · 0 + 4.0) / (4 + 4) = 0.5; label 1: (4 · 5.1 + 12.2) / 6.
    assert!((a.gaussian(0, 0).unwrap().mean()[0] - 0.5).abs() < 1e-12);
    let want1 = (4.0 * 5.1 + 12.2) / 6.0;
    assert!((a.gaussian(1, 0).unwrap().mean()[0] - want1).abs() < 1e-12);
    assert_eq!(
        a.gaussian(0, 0).unwrap().covariance(),
        m.gaussian(0, 0).unwrap().covariance()
    );
    assert!(a.gaussian(2, 0).is_none());
    assert_eq!(a.chain(), m.chain());
    // The adapted model scores the shifted frames higher than the trained one.
    assert!(a.score(&x).expect("score") > m.score(&x).expect("score"));
    // τ = ∞: unchanged; τ = 0: the decoded frames' own means.
    assert_eq!(m.adapt_means(&x, &path, f64::INFINITY).expect("adapt"), m);
    let own = m.adapt_means(&x, &path, 0.0).expect("adapt");
    assert!((own.gaussian(0, 0).unwrap().mean()[0] - 1.0).abs() < 1e-12);
    // A path of the wrong length or with a state outside the model is an error.
    assert!(matches!(
        m.adapt_means(&x, &path[..5], 4.0),
        Err(HmmError::Shape { .. })
    ));
    assert!(matches!(
        m.adapt_means(&x, &[0, 0, 0, 0, 1, 9], 4.0),
        Err(HmmError::StateOutOfRange { state: 9, .. })
    ));
}
