//! Automatic surgeme segmentation (grammar HMM, emission weight by inner CV) on simulated trials of
//! the paper protocol: trained on the 5 expert training trials of a task, scored on its 15
//! evaluation trials (other experts, intermediates, novices).
use std::ops::ControlFlow;
use surgemark::core::metrics::{Aggregation, AgreementConfig, agreement};
use surgemark::pipeline::segmentation::*;
use surgemark::simulate::Task;

use crate::seg_support;
use seg_support::trials;

fn scores(model: &Segmenter, test: &[SegTrial]) -> (f64, f64, f64) {
    let mut tt = Vec::new();
    let mut pp = Vec::new();
    for t in test {
        let p = model.segment(&t.features).expect("segment");
        assert_eq!(p.len(), t.features.rows());
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for (i, l) in t.truth.as_ref().expect("truth").iter().enumerate() {
            if let Some(l) = l {
                a.push(*l);
                b.push(p[i]);
            }
        }
        tt.push(a);
        pp.push(b);
    }
    let trials: Vec<(&[usize], &[usize])> = tt
        .iter()
        .zip(&pp)
        .map(|(a, b)| (a.as_slice(), b.as_slice()))
        .collect();
    let a =
        agreement(&trials, &AgreementConfig::default(), Aggregation::Pooled).expect("agreement");
    (a.accuracy, a.edit, a.f1_at(0.1).expect("f1@10"))
}

#[test]
fn grammar_hmm_segments_simulated_suturing() {
    for seed in [1u64, 3] {
        let (train, test, labels) = trials(seed, Task::Suturing);
        assert_eq!(train.len(), 5);
        assert_eq!(test.len(), 15);
        let model = SegmentationParams::quick()
            .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
            .expect("fit");
        assert_eq!(model.factor, 3, "30 Hz → 10 Hz");
        assert_eq!(
            model.weight_scores.len(),
            SegmentationParams::quick().emission_weights.len()
        );
        let (acc, edit, f1) = scores(&model, &test);
        eprintln!(
            "seed {seed}: weight {} accuracy {acc:.4} edit {edit:.4} F1@10 {f1:.4}; inner CV {:?}",
            model.emission_weight, model.weight_scores
        );
        assert!(acc >= 0.80, "seed {seed}: accuracy {acc}");
        assert!(edit >= 0.80, "seed {seed}: edit {edit}");
        assert!(f1 >= 0.85, "seed {seed}: F1@10 {f1}");
    }
}

/// Seed 314 (found in a sweep of fresh seeds, README issue #5): of its 5 training trials only two
/// show G5 and G8, so their sub-states are fitted on ~10–30 frames of 14 features. With maximum-
/// likelihood covariances no evaluation frame of G5 is decoded as G5, the inner CV falls back to
/// the smallest emission weight and accuracy drops below 80 %; the covariance prior recognises G5
/// and meets the targets.
#[test]
fn the_covariance_prior_recognises_gestures_seen_in_few_training_trials() {
    let (train, test, labels) = trials(314, Task::Suturing);
    let g5 = labels.index("G5").expect("G5");
    let g5_hits = |m: &Segmenter| {
        let (mut hit, mut n) = (0usize, 0usize);
        for t in &test {
            let p = m.segment(&t.features).expect("segment");
            for (a, b) in t.truth.as_ref().expect("truth").iter().zip(&p) {
                if *a == Some(g5) {
                    n += 1;
                    hit += usize::from(*b == g5);
                }
            }
        }
        (hit, n)
    };
    let fit = |kappa: f64| {
        SegmentationParams {
            covariance_prior_frames: kappa,
            ..Default::default()
        }
        .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
        .expect("fit")
    };
    let ml = fit(0.0);
    let map = fit(SegmentationParams::default().covariance_prior_frames);
    let (acc_ml, edit_ml, f1_ml) = scores(&ml, &test);
    let (acc, edit, f1) = scores(&map, &test);
    let (hit_ml, n) = g5_hits(&ml);
    let (hit, _) = g5_hits(&map);
    eprintln!(
        "seed 314: ML weight {} {acc_ml:.4}/{edit_ml:.4}/{f1_ml:.4}, G5 {hit_ml}/{n}; \
         prior weight {} {acc:.4}/{edit:.4}/{f1:.4}, G5 {hit}/{n}",
        ml.emission_weight, map.emission_weight
    );
    assert!(n > 500, "G5 frames in the evaluation trials: {n}");
    assert_eq!(hit_ml, 0);
    assert!(hit * 2 > n, "G5 {hit}/{n}");
    assert!(acc_ml < 0.80, "ML accuracy {acc_ml}");
    assert!(
        acc >= 0.80 && edit >= 0.80 && f1 >= 0.85,
        "{acc} {edit} {f1}"
    );
    assert!(acc > acc_ml && edit > edit_ml && f1 > f1_ml);
}

#[test]
fn no_annotated_training_is_an_error() {
    let (mut train, _, labels) = trials(2, Task::KnotTying);
    for t in &mut train {
        t.truth = None;
    }
    let e = SegmentationParams::default()
        .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
        .unwrap_err();
    assert!(
        e.to_string().contains("no annotated training trials"),
        "{e}"
    );
}

/// The hybrid segmenter (MLP frame classifier, scaled likelihoods decoded by the grammar HMM)
/// on the simulated paper protocol, emission weight by inner CV.
#[test]
fn hybrid_segmenter_segments_simulated_suturing() {
    let (train, test, labels) = trials(1, Task::Suturing);
    let params = SegmentationParams {
        emission_weights: vec![0.1, 0.3, 1.0],
        ..SegmentationParams::hybrid()
    };
    let model = params
        .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
        .expect("fit");
    let fm = model.frame_model.as_ref().expect("a frame classifier");
    // 14 features + the tip distance and the two tip speeds, at each offset.
    assert_eq!(
        fm.mlp.n_features(),
        (14 + 3) * fm.offsets.len() + usize::from(fm.position)
    );
    assert_eq!(fm.log_prior.len(), labels.len());
    let total: f64 = fm.log_prior.iter().map(|l| l.exp()).sum();
    assert!((total - 1.0).abs() < 1e-9, "priors sum to {total}");
    assert_eq!(model.weight_scores.len(), 3);
    let (acc, edit, f1) = scores(&model, &test);
    eprintln!(
        "hybrid seed 1: weight {} accuracy {acc:.4} edit {edit:.4} F1@10 {f1:.4}; inner CV {:?}",
        model.emission_weight, model.weight_scores
    );
    // Trained on 5 simulated trials, the MLP has little data: 79.1 % accuracy, edit 84.7, F1@10
    // 90.2 on seed 1 with simulator version 2 (89.9 with version 1; the quick model's targets are
    // 80 / 80 / 85; the hybrid is meant for datasets of real size, docs/segmentation.md).
    assert!(acc >= 0.75, "accuracy {acc}");
    assert!(edit >= 0.80, "edit {edit}");
    assert!(f1 >= 0.85, "F1@10 {f1}");
}

#[test]
fn hybrid_parameters_are_checked_and_old_files_load() {
    let (train, _, labels) = trials(2, Task::KnotTying);
    let mut params = SegmentationParams::hybrid();
    params.emission_weights = vec![0.3];
    if let Some(fc) = params.frame_classifier.as_mut() {
        fc.mlp.hidden = 0;
    }
    let e = params
        .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
        .unwrap_err();
    assert!(e.to_string().contains("hidden"), "{e}");
    // Parameters saved before the hybrid model existed have no `frame_classifier`.
    let mut old = serde_json::to_value(SegmentationParams::default()).expect("json");
    old.as_object_mut()
        .expect("object")
        .remove("frame_classifier");
    let back: SegmentationParams = serde_json::from_value(old).expect("old parameters");
    assert_eq!(back, SegmentationParams::default());
    assert!(back.frame_classifier.is_none());
}

#[test]
fn context_rows_stack_clamped_neighbours() {
    use surgemark::core::linalg::Matrix;
    let x = Matrix::new(3, 2, vec![1.0, 10.0, 2.0, 20.0, 3.0, 30.0]).expect("matrix");
    let c = context_rows(&x, &[-1, 0, 2]);
    assert_eq!(c.cols(), 6);
    assert_eq!(c.row(0), &[1.0, 10.0, 1.0, 10.0, 3.0, 30.0]);
    assert_eq!(c.row(1), &[1.0, 10.0, 2.0, 20.0, 3.0, 30.0]);
    assert_eq!(c.row(2), &[2.0, 20.0, 3.0, 30.0, 3.0, 30.0]);
}

/// The hybrid's product of experts: with a very large Gaussian ratio r and the emission weight
/// divided by it, w/r · (scaled + r · Gaussian) ≈ w · Gaussian, so the hybrid decodes what the
/// quick model decodes with weight w — the Gaussian part is the grammar HMM's own emissions, added
/// state by state.
#[test]
fn a_large_gaussian_ratio_makes_the_hybrid_decode_like_the_quick_model() {
    let (train, test, labels) = trials(1, Task::Suturing);
    let w = 0.1;
    let r = 1e6;
    let quick = SegmentationParams {
        emission_weights: vec![w],
        ..SegmentationParams::quick()
    }
    .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
    .expect("quick fit");
    let mut hp = SegmentationParams::hybrid();
    hp.emission_weights = vec![w / r];
    hp.gaussian_ratios = vec![r];
    // The quick model's own (global) standardisation.
    hp.trial_normalisations = Vec::new();
    if let Some(fc) = hp.frame_classifier.as_mut() {
        fc.mlp.max_epochs = 2;
    }
    let hybrid = hp
        .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
        .expect("hybrid fit");
    assert_eq!(hybrid.gaussian_ratio, r);
    let (mut same, mut n) = (0usize, 0usize);
    for t in &test {
        let a = quick.segment(&t.features).expect("quick");
        let b = hybrid.segment(&t.features).expect("hybrid");
        same += a.iter().zip(&b).filter(|(x, y)| x == y).count();
        n += a.len();
    }
    let agree = same as f64 / n as f64;
    assert!(
        agree > 0.99,
        "the two decodes agree on {agree:.4} of the frames"
    );
    // With ratio 0 (the classifier alone) the decodes differ: the test above is not vacuous.
    hp.gaussian_ratios = vec![0.0];
    hp.emission_weights = vec![0.3];
    let alone = hp
        .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
        .expect("hybrid fit");
    assert_eq!(alone.gaussian_ratio, 0.0);
    let differ = test.iter().any(|t| {
        alone.segment(&t.features).expect("hybrid") != quick.segment(&t.features).expect("quick")
    });
    assert!(
        differ,
        "the classifier alone decodes exactly as the Gaussian HMM"
    );
}

/// Inner cross-validation chooses the Gaussian ratio together with the emission weight, from the
/// candidates given.
#[test]
fn the_inner_cv_chooses_the_gaussian_ratio_from_the_candidates() {
    let (train, _, labels) = trials(2, Task::KnotTying);
    let mut hp = SegmentationParams::hybrid();
    hp.emission_weights = vec![0.1, 0.3];
    hp.gaussian_ratios = vec![0.0, 0.5, 2.0];
    if let Some(fc) = hp.frame_classifier.as_mut() {
        fc.mlp.max_epochs = 3;
    }
    let m = hp
        .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
        .expect("fit");
    assert!(hp.gaussian_ratios.contains(&m.gaussian_ratio));
    assert!(hp.emission_weights.contains(&m.emission_weight));
    // The scores of the chosen ratio's weights, the chosen weight's score the best of them.
    assert_eq!(m.weight_scores.len(), 2);
    let best = m
        .weight_scores
        .iter()
        .map(|&(_, s)| s)
        .fold(f64::NEG_INFINITY, f64::max);
    let chosen = m
        .weight_scores
        .iter()
        .find(|&&(w, _)| w == m.emission_weight)
        .expect("the chosen weight was scored")
        .1;
    assert_eq!(chosen, best);
    // A quick model ignores the ratios (its emissions are the Gaussians).
    let q = SegmentationParams {
        gaussian_ratios: vec![0.0, 2.0],
        emission_weights: vec![0.1],
        ..SegmentationParams::default()
    }
    .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
    .expect("quick fit");
    assert_eq!(q.gaussian_ratio, 0.0);
}

/// Per-trial standardisation of the classifier's input: a trial recorded with another workspace
/// offset and scale (every feature x ↦ a·x + b) gets the same frame posteriors.
#[test]
fn per_trial_standardisation_ignores_a_trials_offset_and_scale() {
    let (train, test, labels) = trials(1, Task::Suturing);
    let mut hp = SegmentationParams::hybrid();
    hp.emission_weights = vec![0.3];
    // The classifier alone: the Gaussian sub-states see the globally standardised frames.
    hp.gaussian_ratios = vec![0.0];
    hp.trial_normalisations = Vec::new();
    // Without the derived tip speeds: a speed |v + b| is not affine in v, so the change below
    // (every feature, velocities included, moved by the same b) would move them.
    hp.distances = Vec::new();
    hp.norms = Vec::new();
    if let Some(fc) = hp.frame_classifier.as_mut() {
        fc.mlp.max_epochs = 2;
        fc.per_trial = true;
    }
    let m = hp
        .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
        .expect("fit");
    let t = &test[0];
    let mut moved = t.features.clone();
    for v in moved.as_mut_slice() {
        *v = 1.7 * *v + 0.05;
    }
    assert_eq!(
        m.segment(&t.features).expect("segment"),
        m.segment(&moved).expect("segment moved")
    );
    // Without it the same change moves the segmentation (the test above is not vacuous).
    if let Some(fc) = hp.frame_classifier.as_mut() {
        fc.per_trial = false;
    }
    let m = hp
        .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
        .expect("fit");
    assert_ne!(
        m.segment(&t.features).expect("segment"),
        m.segment(&moved).expect("segment moved")
    );
}

/// Trial normalisation of the features: centring makes the quick model's segmentation ignore a
/// trial's offset (x ↦ x + b), standardising also its scale (x ↦ a·x + b); without it both move it.
#[test]
fn trial_normalisation_makes_the_segmentation_ignore_a_trials_offset_and_scale() {
    let (train, test, labels) = trials(1, Task::Suturing);
    let fit = |per_trial| {
        SegmentationParams {
            emission_weights: vec![0.1],
            per_trial,
            ..SegmentationParams::default()
        }
        .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
        .expect("fit")
    };
    let t = &test[0];
    let map = |a: f64, b: f64| {
        let mut m = t.features.clone();
        for (i, v) in m.as_mut_slice().iter_mut().enumerate() {
            // A different offset per column: a workspace moved by (b, 2b, 3b, …).
            *v = a * *v + b * (1 + i % t.features.cols()) as f64;
        }
        m
    };
    let shifted = map(1.0, 0.05);
    let scaled = map(1.7, 0.05);
    let centre = fit(TrialNormalisation::Centre);
    assert_eq!(
        centre.segment(&t.features).expect("segment"),
        centre.segment(&shifted).expect("segment shifted")
    );
    let standardise = fit(TrialNormalisation::Standardise);
    let own = standardise.segment(&t.features).expect("segment");
    assert_eq!(own, standardise.segment(&shifted).expect("shifted"));
    assert_eq!(own, standardise.segment(&scaled).expect("scaled"));
    // Not vacuous: the global standardisation alone sees both changes, and centring the scale.
    let none = fit(TrialNormalisation::None);
    let own = none.segment(&t.features).expect("segment");
    assert_ne!(own, none.segment(&shifted).expect("shifted"));
    assert_ne!(own, none.segment(&scaled).expect("scaled"));
    assert_ne!(
        centre.segment(&t.features).expect("segment"),
        centre.segment(&scaled).expect("scaled")
    );
}

/// The hybrid's inner CV chooses the Gaussian sub-states' trial normalisation among its
/// candidates (one classifier per inner fold serves all of them), and the final model is the one
/// fitted with that choice.
#[test]
fn the_inner_cv_chooses_the_trial_normalisation_and_the_final_model_uses_it() {
    let (train, test, labels) = trials(2, Task::KnotTying);
    let mut hp = SegmentationParams::hybrid();
    hp.emission_weights = vec![0.1];
    hp.gaussian_ratios = vec![1.0];
    hp.trial_normalisations = vec![TrialNormalisation::None, TrialNormalisation::Standardise];
    if let Some(fc) = hp.frame_classifier.as_mut() {
        fc.mlp.max_epochs = 3;
    }
    let m = hp
        .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
        .expect("fit");
    assert!(hp.trial_normalisations.contains(&m.params.per_trial));
    assert_eq!(m.weight_scores.len(), 1);
    let fixed = SegmentationParams {
        per_trial: m.params.per_trial,
        trial_normalisations: Vec::new(),
        emission_weights: vec![m.emission_weight],
        gaussian_ratios: vec![m.gaussian_ratio],
        ..hp.clone()
    }
    .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
    .expect("fixed fit");
    for t in &test {
        assert_eq!(
            m.segment(&t.features).expect("segment"),
            fixed.segment(&t.features).expect("segment fixed")
        );
    }
    // The two candidates decode differently here, so the choice matters.
    let other = if m.params.per_trial == TrialNormalisation::None {
        TrialNormalisation::Standardise
    } else {
        TrialNormalisation::None
    };
    let alt = SegmentationParams {
        per_trial: other,
        ..fixed.params.clone()
    }
    .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
    .expect("other fit");
    assert!(
        test.iter()
            .any(|t| alt.segment(&t.features).expect("alt")
                != m.segment(&t.features).expect("segment")),
        "the candidates decode the test trials alike"
    );
}

/// The quick and hybrid models' derived features (tip distance, tip speeds) need the 14 segmentation
/// features; narrower trials are an error naming the column, not a silent zero.
#[test]
fn derived_features_need_the_columns_they_read() {
    let (mut train, _, labels) = trials(1, Task::Suturing);
    for t in &mut train {
        let n = t.features.rows();
        let data: Vec<f64> = (0..n)
            .flat_map(|i| t.features.row(i)[..9].to_vec())
            .collect();
        t.features = surgemark::core::linalg::Matrix::new(n, 9, data).unwrap();
    }
    let e = SegmentationParams::quick()
        .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
        .expect_err("9 columns cannot hold PSM2's position");
    assert_eq!(
        e.to_string(),
        "distances: the 3-vector at column 7 does not fit in the 9 feature columns (it needs columns 7..10)"
    );
    // The generic default reads no derived column and fits.
    SegmentationParams::default()
        .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
        .expect("9 columns fit the default");
}

/// Unsupervised mean adaptation (`adapt_frames`): the inner CV picks one of the candidates or none;
/// an enormous τ decodes exactly as no adaptation, and a small one changes the decode of trials
/// whose tool tips are all moved by 2 cm (another workspace). (It does not recover them: 52.2 →
/// 52.8 % accuracy at τ = 10 frames; nor did it gain on real JIGSAWS, docs/segmentation.md.)
#[test]
fn mean_adaptation_is_a_choice_of_the_inner_cv_and_infinite_tau_changes_nothing() {
    let (train, test, labels) = trials(1, Task::Suturing);
    // The label-bigram decoding adapts (exemplar decoding, for a few trials, does not).
    let base = SegmentationParams {
        emission_weights: vec![0.05],
        exemplar_trials: 0,
        ..SegmentationParams::quick()
    };
    let plain = base
        .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
        .expect("fit");
    assert_eq!(plain.adapt_frames, None);
    // Positions are columns 0–2 and 7–9 (metres).
    let moved: Vec<SegTrial> = test
        .iter()
        .map(|t| {
            let mut t = t.clone();
            let (n, d) = (t.features.rows(), t.features.cols());
            let mut data = t.features.as_slice().to_vec();
            for r in 0..n {
                for c in [0, 1, 2, 7, 8, 9] {
                    data[r * d + c] += 0.02;
                }
            }
            t.features = surgemark::core::linalg::Matrix::new(n, d, data).expect("matrix");
            t
        })
        .collect();
    let mut adapted = plain.clone();
    adapted.adapt_frames = Some(1e15);
    for t in moved.iter().take(3) {
        assert_eq!(
            adapted.segment(&t.features).expect("segment"),
            plain.segment(&t.features).expect("segment"),
            "τ → ∞ is no adaptation"
        );
    }
    adapted.adapt_frames = Some(10.0);
    assert!(
        moved
            .iter()
            .any(|t| adapted.segment(&t.features).expect("segment")
                != plain.segment(&t.features).expect("segment")),
        "τ = 10 frames changes no decode"
    );
    let (acc_plain, ..) = scores(&plain, &moved);
    let (acc_adapted, ..) = scores(&adapted, &moved);
    eprintln!("moved workspace: accuracy {acc_plain:.4} → {acc_adapted:.4} adapted");
    // Chosen by the inner CV: none or a candidate.
    let chosen = SegmentationParams {
        adapt_frames: vec![3.0, 30.0],
        ..base
    }
    .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
    .expect("fit");
    assert!(
        matches!(chosen.adapt_frames, None | Some(3.0) | Some(30.0)),
        "{:?}",
        chosen.adapt_frames
    );
}

/// The segment insertion penalty (`insertion_penalties`): a single candidate is used as given, a
/// grid is chosen from by the inner CV, and the penalty moves the decode the way its sign says —
/// a bonus per new segment gives at least as many segments, a cost at most as many.
#[test]
fn insertion_penalty_is_a_choice_of_the_inner_cv_and_trades_segments() {
    let (train, test, labels) = trials(1, Task::Suturing);
    // The quick model without its default grid of penalties.
    assert!(!SegmentationParams::quick().insertion_penalties.is_empty());
    let base = SegmentationParams {
        emission_weights: vec![0.05],
        insertion_penalties: Vec::new(),
        ..SegmentationParams::quick()
    };
    let plain = base
        .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
        .expect("fit");
    assert_eq!(plain.insertion_penalty, 0.0);
    let fixed = SegmentationParams {
        insertion_penalties: vec![2.5],
        ..base.clone()
    }
    .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
    .expect("fit");
    assert_eq!(fixed.insertion_penalty, 2.5, "one candidate: no inner CV");
    let segments = |m: &Segmenter| -> usize {
        test.iter()
            .map(|t| {
                let l = m.segment(&t.features).expect("segment");
                1 + l.windows(2).filter(|w| w[0] != w[1]).count()
            })
            .sum()
    };
    let n_plain = segments(&plain);
    let mut m = plain.clone();
    m.insertion_penalty = 40.0;
    let n_bonus = segments(&m);
    m.insertion_penalty = -40.0;
    let n_cost = segments(&m);
    assert!(
        n_bonus > n_plain,
        "bonus: {n_bonus} segments against {n_plain}"
    );
    assert!(
        n_cost <= n_plain,
        "cost: {n_cost} segments against {n_plain}"
    );
    // Chosen by the inner CV from the grid.
    let chosen = SegmentationParams {
        insertion_penalties: vec![0.0, 2.0, 40.0],
        ..base
    }
    .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
    .expect("fit");
    assert!(
        [0.0, 2.0, 40.0].contains(&chosen.insertion_penalty),
        "{}",
        chosen.insertion_penalty
    );
    // A bonus of 40 per segment fragments the simulated trials: the inner CV does not take it.
    assert_ne!(chosen.insertion_penalty, 40.0);
}

/// The desk's held-out fold models refit a task model's choices without the inner CV: the chosen
/// parameters have one candidate per grid, and refitting them on the model's own training trials
/// gives the same model (same choices, same segmentation) with no inner-CV scores.
#[test]
fn chosen_params_refit_the_models_choices_without_the_inner_cv() {
    let (train, test, labels) = trials(1, Task::Suturing);
    let quiet = &mut |_| ControlFlow::Continue(());
    let model = SegmentationParams::quick()
        .fit(&train, &labels, quiet)
        .expect("fit");
    assert!(!model.weight_scores.is_empty(), "the inner CV chose");
    let p = model.chosen_params();
    assert_eq!(p.emission_weights, vec![model.emission_weight]);
    assert_eq!(p.insertion_penalties, vec![model.insertion_penalty]);
    assert!(p.adapt_frames.is_empty() && p.trial_normalisations.is_empty());
    let again = p.fit(&train, &labels, quiet).expect("refit");
    assert!(again.weight_scores.is_empty(), "no inner CV");
    assert_eq!(again.emission_weight, model.emission_weight);
    assert_eq!(again.insertion_penalty, model.insertion_penalty);
    assert_eq!(again.min_segment_frames, model.min_segment_frames);
    for t in &test {
        assert_eq!(
            again.segment(&t.features).expect("segment"),
            model.segment(&t.features).expect("segment"),
            "{}",
            t.id
        );
    }
}

/// A model fitted on a few trials decodes with the grammar "one of their own label sequences"
/// (every decoded trial's sequence is one of them); with more than `EXEMPLAR_TRIALS` it keeps the
/// label bigrams.
#[test]
fn few_trials_decode_with_their_own_sequences_many_with_bigrams() {
    let (train, test, labels) = trials(1, Task::Suturing);
    assert!(train.len() > 2, "{} trials", train.len());
    let quiet = &mut |_| ControlFlow::Continue(());
    // The simulated set is small: a threshold of 2 trials stands for EXEMPLAR_TRIALS.
    assert_eq!(SegmentationParams::quick().exemplar_trials, EXEMPLAR_TRIALS);
    let params = SegmentationParams {
        exemplar_trials: 2,
        ..SegmentationParams::quick()
    };
    let many = params.fit(&train, &labels, quiet).expect("fit");
    assert!(many.exemplars.is_empty());
    let few = params.fit(&train[..2], &labels, quiet).expect("fit");
    let seqs: Vec<Vec<usize>> = train[..2]
        .iter()
        .map(|t| label_sequence(t.truth.as_deref().expect("annotated")))
        .collect();
    assert!(seqs.iter().all(|s| few.exemplars.contains(s)));
    for t in &test {
        let l = few.segment(&t.features).expect("segment");
        assert_eq!(l.len(), t.features.rows());
        let decoded: Vec<Option<usize>> = l.iter().map(|&x| Some(x)).collect();
        let seq = label_sequence(&decoded);
        assert!(seqs.contains(&seq), "{}: decoded {seq:?}", t.id);
    }
}

/// A new set-up: one arm's tool-tip positions, or both each its own way, moved by a constant 2 cm
/// (another port placement or robot frame). The quick and hybrid segmenters align the positions
/// to the model before decoding (`SegmentationParams::align_positions`), so every frame's label
/// stays as it was; without the alignment the same move changes them. The moved trial's novelty
/// is higher and names a position.
#[test]
fn a_constant_arm_offset_of_2_cm_changes_nothing_the_segmenters_decode() {
    let (train, test, labels) = trials(1, Task::Suturing);
    let quiet = &mut |_| ControlFlow::Continue(());
    // (first column, offset in metres): PSM1 at columns 0–2, PSM2 at 7–9.
    let moves: [&[(usize, [f64; 3])]; 3] = [
        &[(0, [0.02, 0.0, 0.0])],
        &[(7, [0.0, -0.02, 0.0])],
        &[(0, [0.0, 0.0, 0.02]), (7, [-0.014, 0.014, 0.0])],
    ];
    let moved = |x: &surgemark::core::linalg::Matrix, m: &[(usize, [f64; 3])]| {
        let mut y = x.clone();
        for &(c, by) in m {
            for t in 0..y.rows() {
                for (k, b) in by.iter().enumerate() {
                    y.set(t, c + k, y.get(t, c + k) + b);
                }
            }
        }
        y
    };
    let mut hybrid = SegmentationParams::hybrid();
    hybrid.emission_weights = vec![0.05];
    hybrid.gaussian_ratios = vec![1.0];
    hybrid.insertion_penalties = vec![2.0];
    if let Some(fc) = hybrid.frame_classifier.as_mut() {
        fc.mlp.max_epochs = 2;
    }
    assert_eq!(SegmentationParams::quick().align_positions, TIP_POSITIONS);
    assert_eq!(hybrid.align_positions, TIP_POSITIONS);
    for (name, params) in [("quick", SegmentationParams::quick()), ("hybrid", hybrid)] {
        let m = params.fit(&train, &labels, quiet).expect("fit");
        assert_eq!(m.position_reference.len(), 6, "{name}");
        for t in &test[..4] {
            let base = m.segment(&t.features).expect("segment");
            for mv in moves {
                let x = moved(&t.features, mv);
                assert_eq!(
                    base,
                    m.segment(&x).expect("segment"),
                    "{name} {}: {mv:?}",
                    t.id
                );
            }
        }
    }
    // Without the alignment the model reads the positions as recorded, and the move costs labels.
    let raw = SegmentationParams {
        align_positions: Vec::new(),
        ..SegmentationParams::quick()
    }
    .fit(&train, &labels, quiet)
    .expect("fit");
    assert!(raw.position_reference.is_empty());
    let changed: usize = test
        .iter()
        .map(|t| {
            let a = raw.segment(&t.features).expect("segment");
            let b = raw.segment(&moved(&t.features, moves[0])).expect("segment");
            a.iter().zip(&b).filter(|(x, y)| x != y).count()
        })
        .sum();
    let frames: usize = test.iter().map(|t| t.features.rows()).sum();
    assert!(
        changed * 20 > frames,
        "{changed} of {frames} frames changed without the alignment"
    );
    // The novelty sees the new set-up that the decoding ignores.
    let m = SegmentationParams::quick()
        .fit(&train, &labels, quiet)
        .expect("fit");
    let t = &test[0];
    let before = m.novelty(&t.features).expect("novelty").expect("spread");
    let after = m
        .novelty(&moved(&t.features, moves[0]))
        .expect("novelty")
        .expect("spread");
    assert!(after.z > before.z + 1.0, "{before:?} → {after:?}");
    let name = m.feature_name(after.column);
    assert!(
        name.contains("PSM1 position") || name.contains("tool-tip distance"),
        "{name}"
    );
}
