//! What the annotator waits for at the desk after finishing a trial (issue #28: "the quick retrain
//! after each finished trial, held-out tracks included, takes ≤ 1 s on a 38-trial task"): the
//! task's quick segmenter refitted on every labelled trial, and the held-out automatic tracks of
//! those trials (leave-one-user-out fold models, each fitted with the task model's own choices,
//! `train::desk::desk_held_out_params`, and decoding its held-out surgeon's trials). The nested
//! variant (every fold choosing its weight and penalty by inner cross-validation again, as the desk
//! did before and as `evaluate` does) is measured beside it.
//!
//! Data: the task folder in `SURGEMARK_BENCH_TASK` (for docs/benchmarks.md a local copy of the real
//! JIGSAWS Suturing folder, never part of the repository) or the simulated `sample_sessions/suturing`.
//!
//! Run: `SURGEMARK_BENCH_TASK=/path/to/Suturing cargo bench --bench desk_retrain`.

use criterion::{Criterion, criterion_group, criterion_main};
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::time::Duration;
use surgemark::session::dataset::load_dataset;
use surgemark::train::desk::desk_held_out_params;
use surgemark::train::evaluate::held_out_tracks;
use surgemark::train::retrain::{
    LoadedItems, Quiet, RetrainMode, RetrainParams, Retrainer, TrainItem,
};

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
    let task = items.first().map(|i| i.task.clone()).expect("a trial");
    let its: Vec<&TrainItem> = items.iter().filter(|i| i.task == task).collect();
    eprintln!("{}: {} trials of {task}", dir.display(), its.len());
    let params = RetrainParams::default();
    let mut fitted = Retrainer::new(None, params.clone());
    fitted
        .retrain(&items, RetrainMode::Full, &mut Quiet)
        .expect("the task model trains");
    let chosen = desk_held_out_params(&params, fitted.model(&task));
    assert_ne!(chosen, params, "the task model's choices are fixed");

    let mut g = c.benchmark_group("desk_retrain");
    g.sample_size(10);
    g.measurement_time(Duration::from_secs(20));
    g.bench_function("task_model", |b| {
        b.iter(|| {
            let mut r = Retrainer::new(None, params.clone());
            r.retrain(&items, RetrainMode::Full, &mut Quiet)
                .expect("trains")
        })
    });
    g.bench_function("held_out_with_the_task_models_choices", |b| {
        b.iter(|| {
            let h = held_out_tracks(&task, &its, &chosen, &mut Quiet).expect("held out");
            assert!(!h.sessions.is_empty());
            h
        })
    });
    g.measurement_time(Duration::from_secs(60));
    g.bench_function("held_out_nested", |b| {
        b.iter(|| held_out_tracks(&task, &its, &params, &mut Quiet).expect("held out"))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
