//! Training time of the two segmenters per leave-one-user-out fold (issue #15: the quick model the TUI
//! retrains takes ≤ 1 s per fold, the accurate one ≤ 60 s), measured as `surgemark evaluate` runs a fold:
//! fit on the training users (the emission weight by inner leave-one-user-out, the hybrid's network
//! included) and segment the held-out user's trials.
//!
//! Data: the task folder in `SURGEMARK_BENCH_TASK` — for the figures in docs/benchmarks.md a local copy of
//! the real JIGSAWS Suturing folder (never part of the repository) — or, without it, the simulated
//! `sample_sessions/suturing`. The fold is the one that holds out the first surgeon (the largest training
//! set of LOUO when every surgeon has about as many trials); `SURGEMARK_BENCH_FOLD=K` picks fold K.
//!
//! Run: `SURGEMARK_BENCH_TASK=/path/to/Suturing cargo bench --bench segment_fold -- --sample-size 10`;
//! `-- quick` or `-- hybrid` runs one of the two.

use criterion::{Criterion, criterion_group, criterion_main};
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::time::Duration;
use surgemark::pipeline::protocol::{Protocol, TrialInfo, folds};
use surgemark::pipeline::review::ReviewConfig;
use surgemark::pipeline::segmentation::SegmentationParams;
use surgemark::session::dataset::load_dataset;
use surgemark::train::evaluate::evaluate_segmentation;
use surgemark::train::retrain::{LoadedItems, Quiet, TrainItem};

fn task_dir() -> PathBuf {
    std::env::var_os("SURGEMARK_BENCH_TASK")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("sample_sessions/suturing")
        })
}

fn bench(c: &mut Criterion) {
    let dir = task_dir();
    let loaded = load_dataset(&dir, None, &mut |_, _| ControlFlow::Continue(()))
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    let items: Vec<TrainItem> = LoadedItems::from(loaded).items;
    let its: Vec<&TrainItem> = items.iter().collect();
    let task = its.first().map(|i| i.task.clone()).expect("a trial");
    let infos: Vec<TrialInfo> = its.iter().map(|i| i.info.clone()).collect();
    let all = folds(&infos, Protocol::LeaveOneUserOut).expect("LOUO folds");
    let k: usize = std::env::var("SURGEMARK_BENCH_FOLD")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let fold = all.get(k).cloned().expect("fold index in range");
    eprintln!(
        "{}: {} trials; fold {} ({}): {} training, {} test trials",
        dir.display(),
        its.len(),
        k,
        fold.name,
        fold.train.len(),
        fold.test.len()
    );
    let fs = vec![fold];
    let config = ReviewConfig::default();
    let mut g = c.benchmark_group("segment_fold");
    g.sample_size(10);
    for (name, params, time) in [
        ("quick", SegmentationParams::quick(), 10),
        ("hybrid", SegmentationParams::hybrid(), 400),
    ] {
        g.measurement_time(Duration::from_secs(time));
        g.bench_function(name, |b| {
            b.iter(|| {
                let r = evaluate_segmentation(
                    &task,
                    &its,
                    Protocol::LeaveOneUserOut,
                    &fs,
                    &config,
                    name,
                    &params,
                    &[],
                    &mut Quiet,
                )
                .expect("the fold trains");
                assert!(!r.is_empty());
                r
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
