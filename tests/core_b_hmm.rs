//! Categorical HMM against hmmlearn fixtures (scripts/fixtures/make_core_b_fixtures.py), plus
//! properties and degenerate inputs.

use std::ops::ControlFlow;

use proptest::prelude::*;
use serde_json::Value;
use surgemark::core::hmm::{BaumWelch, CategoricalHmm, HmmError, LogHmm};
use surgemark::core::progress::{Progress, no_progress};

fn fixture(name: &str) -> Value {
    let path = format!("{}/tests/fixtures/core/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).expect("fixture file exists");
    serde_json::from_str(&text).expect("fixture is valid JSON")
}

fn floats(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(xs) => xs.iter().flat_map(floats).collect(),
        Value::Number(x) => vec![x.as_f64().expect("number")],
        other => panic!("not a number array: {other}"),
    }
}

fn usizes(v: &Value) -> Vec<usize> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_u64().expect("integer") as usize)
        .collect()
}

fn model_from(v: &Value) -> CategoricalHmm {
    CategoricalHmm::new(
        floats(&v["startprob"]),
        floats(&v["transmat"]),
        floats(&v["emissionprob"]),
    )
    .expect("fixture parameters are valid")
}

fn assert_close(got: f64, want: f64, rel: f64, what: &str) {
    let tol = rel * want.abs().max(1.0);
    assert!(
        (got - want).abs() <= tol,
        "{what}: got {got}, want {want} (tolerance {tol})"
    );
}

fn assert_all_close(got: &[f64], want: &[f64], abs: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (k, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() <= abs, "{what}[{k}]: got {g}, want {w}");
    }
}

fn check_against_hmmlearn(name: &str) {
    let fx = fixture(name);
    let seqs: Vec<Vec<usize>> = fx["sequences"]
        .as_array()
        .expect("sequences")
        .iter()
        .map(usizes)
        .collect();
    let init = model_from(&fx["init"]);

    // Forward scores, Viterbi and posteriors under the initial parameters.
    let scores = init.score_many(&seqs).expect("score");
    for (k, (s, w)) in scores.iter().zip(floats(&fx["init_scores"])).enumerate() {
        assert_close(*s, w, 1e-10, &format!("{name} init score of sequence {k}"));
        assert_close(init.score(&seqs[k]).expect("score"), w, 1e-10, "score");
    }
    for (k, v) in fx["init_viterbi"]
        .as_array()
        .expect("viterbi")
        .iter()
        .enumerate()
    {
        let path = init.decode(&seqs[k]).expect("decode");
        assert_eq!(path.states, usizes(&v["states"]), "{name} viterbi path {k}");
        let want = v["log_prob"].as_f64().expect("log_prob");
        assert_close(path.log_prob, want, 1e-10, "viterbi log prob");
        let again = init.path_log_prob(&seqs[k], &path.states).expect("path");
        assert_close(again, want, 1e-10, "path_log_prob of the viterbi path");
    }
    let post = init.predict_proba(&seqs[0]).expect("posterior");
    assert_all_close(
        &post,
        &floats(&fx["init_posterior_seq0"]),
        1e-10,
        "posterior",
    );

    // Baum-Welch: the log-likelihood after every iteration and the final parameters.
    let n_iter = fx["n_iter"].as_u64().expect("n_iter") as usize;
    let mut reported = Vec::new();
    let mut record = |p: Progress| {
        assert_eq!(p.phase, "baum-welch");
        assert_eq!(p.total, Some(n_iter));
        reported.push(p.value.expect("log-likelihood"));
        ControlFlow::Continue(())
    };
    let fit = BaumWelch::new()
        .n_iter(n_iter)
        .tol(None)
        .min_emission_prob(0.0)
        .fit(init.clone(), &seqs, &mut record)
        .expect("fit");
    let history = floats(&fx["history"]);
    assert_eq!(fit.history.len(), history.len());
    assert_eq!(reported, fit.history);
    for (k, (g, w)) in fit.history.iter().zip(&history).enumerate() {
        assert_close(
            *g,
            *w,
            1e-9,
            &format!("{name} log-likelihood at iteration {k}"),
        );
    }
    assert!(!fit.converged);
    let fin = &fx["final"];
    assert_all_close(
        fit.model.startprob(),
        &floats(&fin["startprob"]),
        1e-8,
        "startprob",
    );
    assert_all_close(
        fit.model.transmat(),
        &floats(&fin["transmat"]),
        1e-8,
        "transmat",
    );
    assert_all_close(
        fit.model.emissionprob(),
        &floats(&fin["emissionprob"]),
        1e-8,
        "emissionprob",
    );
    for (k, w) in floats(&fx["final_scores"]).iter().enumerate() {
        let s = fit.model.score(&seqs[k]).expect("score");
        assert_close(s, *w, 1e-8, &format!("{name} final score of sequence {k}"));
    }
}

#[test]
fn baum_welch_matches_hmmlearn_small_model_with_length_one_sequence() {
    check_against_hmmlearn("hmm_small.json");
}

#[test]
fn baum_welch_matches_hmmlearn_8_states_32_symbols() {
    check_against_hmmlearn("hmm_medium.json");
}

fn toy_model() -> CategoricalHmm {
    CategoricalHmm::new(
        vec![0.6, 0.4],
        vec![0.7, 0.3, 0.2, 0.8],
        vec![0.5, 0.4, 0.1, 0.0, 0.1, 0.3, 0.5, 0.1],
    )
    .expect("valid")
}

#[test]
fn forward_of_a_hand_computed_example() {
    // P(o = [0, 2]) = Σ_{q0,q1} π b(o0) a b(o1) computed by hand.
    let m = toy_model();
    let p: f64 = 0.6 * 0.5 * (0.7 * 0.1 + 0.3 * 0.5) + 0.4 * 0.1 * (0.2 * 0.1 + 0.8 * 0.5);
    assert_close(m.score(&[0, 2]).expect("score"), p.ln(), 1e-14, "score");
}

#[test]
fn single_step_sequence() {
    let m = toy_model();
    let want = (0.6f64 * 0.5 + 0.4 * 0.1).ln();
    assert_close(m.score(&[0]).expect("score"), want, 1e-14, "score");
    let path = m.decode(&[0]).expect("decode");
    assert_eq!(path.states, vec![0]);
    let post = m.predict_proba(&[0]).expect("posterior");
    assert_close(post[0], 0.30 / 0.34, 1e-14, "posterior");
    let fit = BaumWelch::new()
        .n_iter(3)
        .fit(m, &[vec![0usize]], &mut no_progress)
        .expect("fit on one length-1 sequence");
    assert!(fit.history.iter().all(|h| h.is_finite()));
}

#[test]
fn hundred_thousand_steps_do_not_underflow() {
    let truth = CategoricalHmm::random(4, 6, 11).expect("random");
    let (_, obs) = truth.sample(100_000, 5);
    let score = truth.score(&obs).expect("score");
    assert!(score.is_finite() && score < -50_000.0, "score {score}");
    // ln P per step is between ln(min b) and 0.
    assert!(score / 100_000.0 > (1e-3f64).ln());
    let path = truth.decode(&obs).expect("decode");
    assert!(path.log_prob.is_finite() && path.log_prob <= score);
    let post = truth.predict_proba(&obs).expect("posterior");
    assert!(
        post.iter()
            .all(|p| p.is_finite() && (0.0..=1.0 + 1e-12).contains(p))
    );
    let fit = BaumWelch::new()
        .n_iter(2)
        .tol(None)
        .fit(
            CategoricalHmm::random(4, 6, 1).expect("init"),
            &[obs],
            &mut no_progress,
        )
        .expect("fit");
    assert!(fit.history.iter().all(|h| h.is_finite()));
    assert!(fit.history[1] >= fit.history[0]);
}

#[test]
fn unseen_symbol_gets_the_floor_not_minus_infinity() {
    // Symbol 3 never occurs in training.
    let train: Vec<Vec<usize>> = (0..5).map(|k| vec![0, 1, 2, 1, 0, (k % 3)]).collect();
    let init = CategoricalHmm::random(2, 4, 3).expect("init");
    let floor = 1e-4;
    let fit = BaumWelch::new()
        .n_iter(30)
        .min_emission_prob(floor)
        .fit(init.clone(), &train, &mut no_progress)
        .expect("fit");
    for i in 0..2 {
        assert!(fit.model.emission(i, 3) >= floor * (1.0 - 1e-12));
    }
    let s = fit.model.score(&[0, 3, 1]).expect("score");
    assert!(s.is_finite());
    // Without the floor the maximum-likelihood update gives the unseen symbol probability 0.
    let ml = BaumWelch::new()
        .n_iter(30)
        .min_emission_prob(0.0)
        .fit(init, &train, &mut no_progress)
        .expect("fit");
    assert_eq!(
        ml.model.score(&[0, 3, 1]).expect("score"),
        f64::NEG_INFINITY
    );
    assert_eq!(
        ml.model.decode(&[0, 3, 1]).expect("decode").log_prob,
        f64::NEG_INFINITY
    );
    assert!(matches!(
        ml.model.predict_proba(&[0, 3, 1]),
        Err(HmmError::ImpossibleSequence { position: 1, .. })
    ));
    assert!(matches!(
        BaumWelch::new()
            .min_emission_prob(0.0)
            .fit(ml.model, &[vec![3usize]], &mut no_progress),
        Err(HmmError::ImpossibleSequence {
            sequence: 0,
            position: 0
        })
    ));
}

#[test]
fn invalid_inputs_are_errors() {
    let m = toy_model();
    assert!(matches!(
        m.score(&[]),
        Err(HmmError::EmptySequence { sequence: 0 })
    ));
    assert!(matches!(
        m.score_many(&[vec![0usize, 1], vec![]]),
        Err(HmmError::EmptySequence { sequence: 1 })
    ));
    assert!(matches!(
        m.score(&[0, 7]),
        Err(HmmError::SymbolOutOfRange {
            position: 1,
            symbol: 7,
            n_symbols: 4,
            ..
        })
    ));
    let none: Vec<Vec<usize>> = Vec::new();
    assert!(matches!(
        BaumWelch::new().fit(m.clone(), &none, &mut no_progress),
        Err(HmmError::NoSequences)
    ));
    assert!(matches!(
        BaumWelch::new()
            .n_iter(0)
            .fit(m.clone(), &[vec![0usize]], &mut no_progress),
        Err(HmmError::InvalidParameter { name: "n_iter", .. })
    ));
    assert!(matches!(
        BaumWelch::new()
            .min_emission_prob(0.3)
            .fit(m.clone(), &[vec![0usize]], &mut no_progress),
        Err(HmmError::InvalidParameter {
            name: "min_emission_prob",
            ..
        })
    ));
    assert!(matches!(
        BaumWelch::new().emission_pseudocount(-1.0).fit(
            m.clone(),
            &[vec![0usize]],
            &mut no_progress
        ),
        Err(HmmError::InvalidParameter {
            name: "emission_pseudocount",
            ..
        })
    ));
    assert!(matches!(
        BaumWelch::new()
            .tol(Some(f64::NAN))
            .fit(m.clone(), &[vec![0usize]], &mut no_progress),
        Err(HmmError::InvalidParameter { name: "tol", .. })
    ));
    assert!(matches!(
        CategoricalHmm::new(vec![0.5, 0.6], vec![1.0, 0.0, 0.0, 1.0], vec![1.0, 1.0]),
        Err(HmmError::NotNormalised {
            what: "startprob",
            ..
        })
    ));
    assert!(matches!(
        CategoricalHmm::new(vec![0.5, 0.5], vec![1.0, 0.0, 0.0], vec![1.0, 1.0]),
        Err(HmmError::Shape {
            what: "transmat",
            ..
        })
    ));
    assert!(matches!(
        CategoricalHmm::new(
            vec![0.5, 0.5],
            vec![1.0, 0.0, 0.0, 1.0],
            vec![f64::NAN, 1.0]
        ),
        Err(HmmError::BadProbability {
            what: "emissionprob",
            ..
        })
    ));
    assert!(matches!(
        CategoricalHmm::new(vec![], vec![], vec![]),
        Err(HmmError::NoStates)
    ));
    assert!(matches!(
        CategoricalHmm::random(2, 0, 1),
        Err(HmmError::NoSymbols)
    ));
    assert!(matches!(
        m.path_log_prob(&[0, 1], &[0, 5]),
        Err(HmmError::StateOutOfRange {
            position: 1,
            state: 5,
            ..
        })
    ));
}

#[test]
fn callback_can_cancel() {
    let m = CategoricalHmm::random(3, 4, 2).expect("init");
    let seqs = vec![m.sample(50, 1).1];
    let mut calls = 0;
    let mut stop_at_3 = |p: Progress| {
        calls += 1;
        if p.step == 3 {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    };
    let r = BaumWelch::new().n_iter(10).fit(m, &seqs, &mut stop_at_3);
    assert!(matches!(r, Err(HmmError::Cancelled { completed: 3 })));
    assert_eq!(calls, 3);
}

#[test]
fn tolerance_stops_early_and_says_so() {
    let truth = CategoricalHmm::random(2, 3, 9).expect("truth");
    let seqs: Vec<Vec<usize>> = (0..4).map(|k| truth.sample(200, k).1).collect();
    let fit = BaumWelch::new()
        .n_iter(500)
        .tol(Some(0.05))
        .fit(
            CategoricalHmm::random(2, 3, 1).expect("init"),
            &seqs,
            &mut no_progress,
        )
        .expect("fit");
    assert!(fit.converged, "{:?}", &fit.history[fit.history.len() - 5..]);
    assert!(fit.history.len() < 500);
    let [.., a, b] = fit.history.as_slice() else {
        panic!("at least two iterations")
    };
    assert!(b - a < 0.05);
}

#[test]
fn result_does_not_depend_on_thread_count() {
    let truth = CategoricalHmm::random(5, 7, 4).expect("truth");
    let seqs: Vec<Vec<usize>> = (0..40)
        .map(|k| truth.sample(300 + k as usize, k).1)
        .collect();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        pool.install(|| {
            BaumWelch::new()
                .n_iter(5)
                .tol(None)
                .fit(
                    CategoricalHmm::random(5, 7, 8).expect("init"),
                    &seqs,
                    &mut no_progress,
                )
                .expect("fit")
        })
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one.history, two.history);
    assert_eq!(one.model, two.model);
}

#[test]
fn fitting_recovers_a_well_separated_model() {
    // Two sticky states emitting disjoint symbol pairs: EM should find them again.
    let truth = CategoricalHmm::new(
        vec![0.5, 0.5],
        vec![0.95, 0.05, 0.05, 0.95],
        vec![0.5, 0.5, 0.0, 0.0, 0.0, 0.0, 0.5, 0.5],
    )
    .expect("truth");
    let seqs: Vec<Vec<usize>> = (0..10).map(|k| truth.sample(500, k).1).collect();
    let fit = BaumWelch::new()
        .n_iter(200)
        .fit(
            CategoricalHmm::random(2, 4, 3).expect("init"),
            &seqs,
            &mut no_progress,
        )
        .expect("fit");
    let m = &fit.model;
    // Identify which learned state emits symbols 0/1.
    let a = if m.emission(0, 0) > m.emission(1, 0) {
        0
    } else {
        1
    };
    assert!(m.emission(a, 0) + m.emission(a, 1) > 0.99);
    assert!(m.emission(1 - a, 2) + m.emission(1 - a, 3) > 0.99);
    assert!(
        (m.transition(a, a) - 0.95).abs() < 0.02,
        "{}",
        m.transition(a, a)
    );
    // And decoding a sequence recovers its states.
    let (states, obs) = truth.sample(400, 99);
    let path = m.decode(&obs).expect("decode");
    let agree = path
        .states
        .iter()
        .zip(&states)
        .filter(|(p, s)| (**p == a) == (**s == 0))
        .count();
    assert!(agree as f64 / 400.0 > 0.97, "agreement {agree}/400");
}

#[test]
fn models_are_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<CategoricalHmm>();
    check::<BaumWelch>();
    check::<LogHmm>();
}

#[test]
fn sticky_log_hmm_smooths_isolated_flips() {
    // Frame-wise evidence favours state 1 at a single frame; a sticky chain overrides it.
    let mut e = Vec::new();
    for t in 0..20 {
        if t == 10 {
            e.extend([-2.0, -1.0])
        } else {
            e.extend([-1.0, -3.0])
        }
    }
    let hmm = LogHmm::sticky(2, 0.99).expect("sticky");
    let path = hmm.viterbi(&e).expect("viterbi");
    assert!(path.states.iter().all(|&s| s == 0));
    let loose = LogHmm::sticky(2, 0.5).expect("loose");
    assert_eq!(loose.viterbi(&e).expect("viterbi").states[10], 1);
    // Forward sums over all paths, so it bounds the best path from above.
    assert!(hmm.forward(&e).expect("forward") > path.log_prob);
    let lp = loose.viterbi(&e).expect("viterbi").log_prob;
    assert!(loose.forward(&e).expect("forward") > lp);
    assert!(matches!(
        hmm.viterbi(&[]),
        Err(HmmError::EmptySequence { .. })
    ));
    assert!(matches!(
        hmm.viterbi(&[0.0, 1.0, 2.0]),
        Err(HmmError::Shape { .. })
    ));
    assert!(matches!(
        hmm.viterbi(&[0.0, f64::NAN]),
        Err(HmmError::BadProbability { .. })
    ));
    assert!(matches!(
        LogHmm::sticky(2, 0.0),
        Err(HmmError::InvalidParameter { .. })
    ));
}

/// A random tiny model from proptest-drawn weights.
fn tiny_model(n: usize, m: usize, w: &[f64]) -> CategoricalHmm {
    let mut it = w.iter().cycle().copied();
    let mut rows = |rows: usize, cols: usize| {
        let mut v: Vec<f64> = (0..rows * cols)
            .map(|_| it.next().expect("cycle"))
            .collect();
        for r in v.chunks_mut(cols) {
            let s: f64 = r.iter().sum();
            r.iter_mut().for_each(|x| *x /= s);
        }
        v
    };
    let start = rows(1, n);
    let trans = rows(n, n);
    let emit = rows(n, m);
    CategoricalHmm::new(start, trans, emit).expect("valid")
}

fn brute_force(m: &CategoricalHmm, obs: &[usize]) -> (f64, f64) {
    let n = m.n_states();
    let t = obs.len();
    let mut total = 0.0f64;
    let mut best = f64::NEG_INFINITY;
    for code in 0..n.pow(t as u32) {
        let path: Vec<usize> = (0..t).map(|k| (code / n.pow(k as u32)) % n).collect();
        let lp = m.path_log_prob(obs, &path).expect("path");
        total += lp.exp();
        best = best.max(lp);
    }
    (total.ln(), best)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn forward_and_viterbi_equal_brute_force(
        n in 2usize..=3,
        m in 2usize..=4,
        w in proptest::collection::vec(0.05f64..1.0, 40),
        obs in proptest::collection::vec(0usize..4, 1..=5),
    ) {
        let model = tiny_model(n, m, &w);
        let obs: Vec<usize> = obs.into_iter().map(|o| o % m).collect();
        let (fwd, best) = brute_force(&model, &obs);
        let score = model.score(&obs).expect("score");
        prop_assert!((score - fwd).abs() < 1e-10, "forward {} vs brute force {}", score, fwd);
        let path = model.decode(&obs).expect("decode");
        prop_assert!((path.log_prob - best).abs() < 1e-10);
        let post = model.predict_proba(&obs).expect("posterior");
        for row in post.chunks(n) {
            prop_assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-10);
        }
    }

    #[test]
    fn viterbi_beats_random_paths(
        seed in 0u64..1000,
        paths in proptest::collection::vec(proptest::collection::vec(0usize..3, 30), 10),
    ) {
        let model = CategoricalHmm::random(3, 5, seed).expect("random");
        let (_, obs) = model.sample(30, seed + 1);
        let best = model.decode(&obs).expect("decode");
        for p in &paths {
            prop_assert!(model.path_log_prob(&obs, p).expect("path") <= best.log_prob + 1e-12);
        }
    }

    #[test]
    fn baum_welch_never_lowers_the_likelihood(
        seed in 0u64..1000,
        n in 1usize..=4,
        lens in proptest::collection::vec(1usize..60, 1..5),
    ) {
        let truth = CategoricalHmm::random(3, 4, seed).expect("truth");
        let seqs: Vec<Vec<usize>> =
            lens.iter().enumerate().map(|(k, &l)| truth.sample(l, seed * 7 + k as u64).1).collect();
        let fit = BaumWelch::new()
            .n_iter(15)
            .tol(None)
            .min_emission_prob(0.0)
            .fit(CategoricalHmm::random(n, 4, seed + 3).expect("init"), &seqs, &mut no_progress)
            .expect("fit");
        for w in fit.history.windows(2) {
            prop_assert!(w[1] >= w[0] - 1e-9 * w[0].abs().max(1.0), "{:?}", fit.history);
        }
    }
}

/// Viterbi skips impossible moves (ln a = −∞) when it takes the max over predecessors: on sparse
/// chains with an end model, its score is the best of all N^T paths found by enumeration, and the
/// path it returns has that score.
#[test]
fn viterbi_on_sparse_chains_is_the_best_of_all_paths() {
    let mut state = 0x9E37_79B9_7F4A_7C15_u64;
    let mut uniform = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let (n, t_len) = (4usize, 6usize);
    for model in 0..40 {
        // About half the moves impossible; the self-loops and the moves out of state 0 possible.
        let mut log_trans = vec![f64::NEG_INFINITY; n * n];
        for i in 0..n {
            for j in 0..n {
                if i == j || i == 0 || uniform() < 0.5 {
                    log_trans[i * n + j] = (0.05 + uniform()).ln();
                }
            }
        }
        let log_start: Vec<f64> = (0..n)
            .map(|i| {
                if i == 0 || uniform() < 0.5 {
                    (0.1 + uniform()).ln()
                } else {
                    f64::NEG_INFINITY
                }
            })
            .collect();
        let log_end: Vec<f64> = (0..n)
            .map(|i| {
                if i == n - 1 || uniform() < 0.5 {
                    (0.1 + uniform()).ln()
                } else {
                    f64::NEG_INFINITY
                }
            })
            .collect();
        let e: Vec<f64> = (0..t_len * n).map(|_| -3.0 * uniform()).collect();
        let hmm = LogHmm::new(log_start.clone(), log_trans.clone(), Some(log_end.clone()))
            .expect("model");
        let score = |p: &[usize]| {
            let mut s = log_start[p[0]] + e[p[0]];
            for t in 1..t_len {
                s += log_trans[p[t - 1] * n + p[t]] + e[t * n + p[t]];
            }
            s + log_end[p[t_len - 1]]
        };
        let mut best = f64::NEG_INFINITY;
        for code in 0..n.pow(t_len as u32) {
            let p: Vec<usize> = (0..t_len).map(|t| code / n.pow(t as u32) % n).collect();
            best = best.max(score(&p));
        }
        let v = hmm.viterbi(&e).expect("viterbi");
        assert!(best.is_finite(), "model {model}: some path is possible");
        assert!(
            (v.log_prob - best).abs() < 1e-9,
            "model {model}: {} against {best}",
            v.log_prob
        );
        assert!((score(&v.states) - best).abs() < 1e-9, "model {model}");
    }
}
