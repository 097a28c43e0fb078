//! Force states (paper 001) on simulated dVRK sessions of the paper protocol: frame accuracy against
//! the simulator's ground truth must reach the paper's 88.32 % on the evaluation sessions, for more
//! than one seed. Reduced for a debug test: 10 of the 30 training sessions, every 16th sample.
use std::ops::ControlFlow;
use surgemark::core::metrics::{Aggregation, AgreementConfig, agreement};
use surgemark::pipeline::force_states::*;
use surgemark::session::dataset::Split;
use surgemark::simulate::{self, Task, protocol};

fn force_data(seed: u64, n_train: usize) -> (Vec<ArmSeries>, Vec<ArmSeries>) {
    let plan = protocol::plan(protocol::Protocol::Paper, seed);
    let mut train = Vec::new();
    let mut test = Vec::new();
    let mut n = 0;
    for p in plan
        .iter()
        .filter(|p| p.spec.task == Task::ReconstructiveSuturing)
    {
        if p.split == Split::Train {
            n += 1;
            if n > n_train {
                continue;
            }
        }
        // Kinematics and ground truth only: the endoscope frames are never looked at here.
        let sim = simulate::simulate_kinematics(&p.spec);
        let mut session = sim.session;
        session.groups = surgemark::session::groups::find_groups(&session.streams);
        let s = series_from_session(&session, Some(&sim.annotation)).expect("series");
        assert_eq!(s.len(), 2, "PSM1 and PSM2");
        if p.split == Split::Train {
            train.extend(s)
        } else {
            test.extend(s)
        }
    }
    (train, test)
}

fn score(
    model: &ForceStateModel,
    test: &[ArmSeries],
    naming: Naming,
    sm: Smoothing,
) -> (f64, f64, Vec<Option<f64>>) {
    let mut t_all = Vec::new();
    let mut p_all = Vec::new();
    for s in test {
        let p = model.states(s, naming, sm).expect("states");
        let (mut tt, mut pp) = (Vec::new(), Vec::new());
        for (i, t) in s.truth.as_ref().expect("truth").iter().enumerate() {
            if let Some(t) = t {
                tt.push(*t);
                pp.push(p[i]);
            }
        }
        t_all.push(tt);
        p_all.push(pp);
    }
    let trials: Vec<(&[usize], &[usize])> = t_all
        .iter()
        .zip(&p_all)
        .map(|(a, b)| (a.as_slice(), b.as_slice()))
        .collect();
    let cfg = AgreementConfig {
        n_classes: Some(4),
        ..Default::default()
    };
    let a = agreement(&trials, &cfg, Aggregation::Pooled).expect("agreement");
    (
        a.accuracy,
        a.kappa,
        a.per_class.iter().map(|c| c.f1).collect(),
    )
}

/// The statistics of the cluster named thread traction.
fn traction(m: &ArmGmm) -> &ClusterStats {
    let k = m
        .naming
        .iter()
        .position(|&s| s == THREAD_TRACTION)
        .expect("a traction cluster");
    &m.stats[k]
}

#[test]
fn paper_features_reach_88_32_percent_on_two_seeds() {
    for seed in [1u64, 4] {
        let (train, test) = force_data(seed, 10);
        let params = ForceStateParams {
            train_stride: 16,
            n_init: 1,
            ..Default::default()
        };
        let model = params
            .fit(&train, &mut |_| ControlFlow::Continue(()))
            .expect("fit");
        assert_eq!(model.models.len(), 1, "pooled");
        let m = &model.models[0];
        // Names from statistics: traction has the largest force, idle the lowest speed.
        assert!(traction(m).force_norm > 3.0, "{:?}", m.stats);
        let (acc, kappa, f1) = score(&model, &test, Naming::Statistics, Smoothing::None);
        let (acc_s, _, _) = score(
            &model,
            &test,
            Naming::Statistics,
            Smoothing::Sticky { dwell_s: 2.0 },
        );
        eprintln!("seed {seed}: accuracy {acc:.4} (sticky {acc_s:.4}) kappa {kappa:.3} F1 {f1:?}");
        assert!(acc >= 0.8832, "seed {seed}: accuracy {acc}");
        assert!(kappa > 0.75, "seed {seed}: kappa {kappa}");
        assert!(
            acc_s >= acc - 0.002,
            "smoothing must not hurt: {acc_s} vs {acc}"
        );
        // Every state is found with some F1.
        assert!(f1.iter().all(|f| f.is_some_and(|f| f > 0.3)), "{f1:?}");
    }
}

#[test]
fn fit_is_cancellable_and_checks_parameters() {
    let (train, _) = force_data(2, 2);
    let params = ForceStateParams {
        train_stride: 8,
        ..Default::default()
    };
    let mut calls = 0;
    let r = params.fit(&train, &mut |_| {
        calls += 1;
        if calls > 2 {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    });
    assert!(matches!(r, Err(ForceStateError::Cancelled)), "{r:?}");
    let bad = ForceStateParams {
        n_components: 3,
        ..Default::default()
    };
    let e = bad
        .fit(&train, &mut |_| ControlFlow::Continue(()))
        .unwrap_err();
    assert!(e.to_string().contains("exactly 4"), "{e}");
    let bad = ForceStateParams {
        smoothing: Smoothing::Sticky { dwell_s: 0.0 },
        ..Default::default()
    };
    assert!(bad.fit(&train, &mut |_| ControlFlow::Continue(())).is_err());
    let e = params
        .fit(&[], &mut |_| ControlFlow::Continue(()))
        .unwrap_err();
    assert!(e.to_string().contains("no training samples"), "{e}");
}

/// Thread traction is rare (~2 % of samples): EM from few k-means starts can settle on a local
/// maximum that splits idle by pose and merges traction into interaction. Of more starts the most
/// likely model is kept, and on seed 127 (where 2 starts of the full protocol fell to 38 %) it is
/// the one with a traction cluster.
#[test]
fn more_em_starts_keep_the_rare_traction_cluster() {
    // The full protocol's 30 training sessions at the default stride: the reduced set of the test
    // above does not fall into that maximum.
    let (train, test) = force_data(127, 30);
    let fit = |n_init: usize| {
        ForceStateParams {
            n_init,
            ..Default::default()
        }
        .fit(&train, &mut |_| ControlFlow::Continue(()))
        .expect("fit")
    };
    let few = fit(2);
    let many = fit(ForceStateParams::default().n_init);
    let bound = |m: &ForceStateModel| m.models[0].gmm.fit_info().expect("fitted").lower_bound;
    // The first starts of the longer run are the shorter run's (one seeded RNG).
    assert!(bound(&many) >= bound(&few));
    let (acc_few, _, _) = score(&few, &test, Naming::Statistics, Smoothing::None);
    let (acc, kappa, _) = score(&many, &test, Naming::Statistics, Smoothing::None);
    let m = &many.models[0];
    eprintln!(
        "seed 127: 2 starts {acc_few:.4}, default {acc:.4}; {:?}",
        m.stats
    );
    assert!(traction(m).force_norm > 3.0, "{:?}", m.stats);
    assert!(
        acc >= 0.8832 && kappa > 0.75,
        "accuracy {acc}, kappa {kappa}"
    );
}
