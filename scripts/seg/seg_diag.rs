//! Automatic surgeme segmentation (grammar HMM) on the evaluation split of simulated paper-protocol
//! datasets — diagnosis for issue #5's segmentation target: per test session its scores, the manual
//! and the decoded gesture sequences, and the pooled confusion. `TASK=suturing` (default),
//! `WEIGHTS=0.01,0.02` (the inner-CV grid), `SUB=3`, `PSEUDO=0.1`, `KAPPA=5` (covariance prior
//! frames; 0 = maximum likelihood), `SEQ=1` prints the sequences.
//! `cargo run --release --example seg_diag -- DIR...`
use std::ops::ControlFlow;
use std::path::Path;

use surgemark::core::metrics::{Aggregation, AgreementConfig, Tolerance, agreement};
use surgemark::pipeline::labels::runs;
use surgemark::pipeline::protocol::Role;
use surgemark::pipeline::segmentation::{SegTrial, SegmentationParams};
use surgemark::train::retrain::{load_dataset, seg_trial, surgeme_labels};

fn env_list(name: &str) -> Option<Vec<f64>> {
    std::env::var(name)
        .ok()
        .map(|v| v.split(',').map(|x| x.parse().unwrap()).collect())
}

fn main() -> anyhow::Result<()> {
    let task = std::env::var("TASK").unwrap_or_else(|_| "suturing".into());
    let seq = std::env::var("SEQ").is_ok();
    let mut params = SegmentationParams::default();
    if let Some(w) = env_list("WEIGHTS") {
        params.emission_weights = w;
    }
    if let Ok(s) = std::env::var("SUB") {
        params.substates = s.parse()?;
    }
    if let Ok(s) = std::env::var("KAPPA") {
        params.covariance_prior_frames = s.parse()?;
    }
    if let Ok(s) = std::env::var("PSEUDO") {
        params.transition_pseudocount = s.parse()?;
    }
    for dir in std::env::args().skip(1) {
        let loaded = load_dataset(Path::new(&dir), Some(&task), &mut |_, _| ControlFlow::Continue(()))?;
        let items: Vec<_> = loaded.items.iter().filter(|i| i.task == task).collect();
        let labels = surgeme_labels(&items);
        let trials: Vec<(SegTrial, bool)> = items
            .iter()
            .map(|i| Ok((seg_trial(i, &labels)?, i.info.role == Some(Role::Train))))
            .collect::<anyhow::Result<_>>()?;
        let train: Vec<SegTrial> = trials
            .iter()
            .filter(|(t, tr)| *tr && t.truth.is_some())
            .map(|(t, _)| t.clone())
            .collect();
        let model = params.fit(&train, &labels, &mut |_| ControlFlow::Continue(()))?;
        println!(
            "{dir}: weight {} scores {:?}",
            model.emission_weight,
            model
                .weight_scores
                .iter()
                .map(|(w, s)| format!("{w}:{s:.3}"))
                .collect::<Vec<_>>()
        );
        let cfg = AgreementConfig {
            n_classes: Some(labels.len()),
            overlaps: vec![0.1],
            tolerance: Tolerance::Frames(0.0),
            ..Default::default()
        };
        let mut all: Vec<(Vec<usize>, Vec<usize>)> = Vec::new();
        for (t, tr) in &trials {
            if *tr {
                continue;
            }
            let Some(truth) = &t.truth else { continue };
            let pred = model.segment(&t.features)?;
            let (mut tt, mut pp) = (Vec::new(), Vec::new());
            for (a, b) in truth.iter().zip(&pred) {
                if let Some(a) = a {
                    tt.push(*a);
                    pp.push(*b);
                }
            }
            let a = agreement(&[(&tt, &pp)], &cfg, Aggregation::Pooled)?;
            println!(
                "  {:<26} acc {:.3} edit {:.3} f1@10 {:.3} frames {}",
                t.id,
                a.accuracy,
                a.edit,
                a.f1_at(0.1).unwrap_or(0.0),
                tt.len()
            );
            if seq {
                let show = |l: &[usize]| {
                    runs(l)
                        .iter()
                        .map(|(s, e, c)| format!("{}:{}", labels.name(*c), e - s))
                        .collect::<Vec<_>>()
                        .join(" ")
                };
                println!("    truth {}", show(&tt));
                println!("    pred  {}", show(&pp));
            }
            all.push((tt, pp));
        }
        let pairs: Vec<(&[usize], &[usize])> =
            all.iter().map(|(a, b)| (a.as_slice(), b.as_slice())).collect();
        let a = agreement(&pairs, &cfg, Aggregation::Pooled)?;
        println!(
            "  pooled acc {:.4} edit {:.4} f1@10 {:.4}",
            a.accuracy,
            a.edit,
            a.f1_at(0.1).unwrap_or(0.0)
        );
        let k = labels.len();
        print!("  confusion (truth rows, frames):\n       ");
        for j in 0..k {
            print!("{:>6}", labels.name(j));
        }
        println!();
        for i in 0..k {
            print!("  {:>5}", labels.name(i));
            let mut n = vec![0usize; k];
            for (tt, pp) in &all {
                for (a, b) in tt.iter().zip(pp) {
                    if *a == i {
                        n[*b] += 1;
                    }
                }
            }
            for v in n {
                print!("{v:>6}");
            }
            println!();
        }
    }
    Ok(())
}
