//! Retraining speed on the sample set (sample_sessions/: three kinematic tasks and the force set; simulated
//! data) and the TUI's frame time while a retrain runs.
//!
//! - `retrain/everything`: what the TUI's retrain key runs (`tui::ml::run_retrain`, kind Full) on sessions
//!   already in memory: force-state GMM, three segmenters (inner CV included), the DTW and no-DTW surgeme GMR
//!   models of each templated task, and the automatic tracks of all 24 sessions; models saved to a temporary
//!   folder. Loading the 24 recordings is timed once and printed (the TUI loads them once per run).
//! - `frame/idle` and `frame/during_retrain`: one full frame (120×40, a suturing session with its automatic
//!   track and disagreement highlighting) with nothing else running, and while a thread retrains in a loop.
//!
//! Run: `cargo bench --bench retrain -- --sample-size 10`; with `SURGEMARK_BENCH_FOREGROUND=1` the
//! retrain job runs at normal priority on rayon's global pool instead of the niced job pool.

use criterion::{Criterion, criterion_group, criterion_main};
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;
use surgemark::annotate::vocab::Vocabularies;
use surgemark::keymap::Keymap;
use surgemark::session::dataset::load_dataset;
use surgemark::train::job::{JobOptions, spawn_job};
use surgemark::train::retrain::{LoadedItems, Quiet, TrainItem};
use surgemark::tui::app::{App, Config, Event, Opened};
use surgemark::tui::ml::{RetrainDone, RetrainKind, RetrainRequest, TrainerState, run_retrain};
use surgemark::tui::theme::Theme;
use surgemark::tui::view;

fn sample_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("sample_sessions")
}

fn load_items() -> Vec<TrainItem> {
    let t = Instant::now();
    let loaded = load_dataset(&sample_dir(), None, &mut |_, _| {
        std::ops::ControlFlow::Continue(())
    })
    .expect("sample_sessions loads");
    eprintln!(
        "loading the {} sample sessions: {:.3} s (once per TUI run)",
        loaded.items.len(),
        t.elapsed().as_secs_f64()
    );
    LoadedItems::from(loaded).items
}

/// One full retrain as the TUI runs it, on a job thread; returns the automatic tracks.
fn retrain_once(items: &[TrainItem], root: &std::path::Path) -> Box<RetrainDone> {
    let mut state = TrainerState::new(Some(root.to_path_buf()), "bench", Vocabularies::builtin());
    state.items = Some(items.to_vec());
    let (tx, rx) = std::sync::mpsc::channel();
    // SURGEMARK_BENCH_FOREGROUND=1: the job at the UI's priority on the global pool (the A/B of the
    // niced job pool).
    let options = JobOptions {
        background_priority: std::env::var_os("SURGEMARK_BENCH_FOREGROUND").is_none(),
        ..JobOptions::default()
    };
    let h = spawn_job(
        "retrain",
        options,
        move |ev| {
            if let surgemark::train::JobEvent::Finished { outcome, .. } = ev {
                let _ = tx.send(outcome);
            }
        },
        move |ctx| {
            let req = RetrainRequest {
                kind: RetrainKind::Full,
                manual: Vec::new(),
                retrain_stale: false,
            };
            run_retrain(&mut state, &req, ctx)
        },
    )
    .expect("job thread");
    let out = rx.recv().expect("one result").expect("retrain succeeds");
    h.join();
    out
}

fn frame_app(items: &[TrainItem], done: &RetrainDone) -> App {
    let item = items
        .iter()
        .find(|i| i.task == "suturing")
        .expect("a suturing session");
    let mut app = App::new(
        Keymap::default_keymap(),
        Theme::colored(),
        Vocabularies::builtin(),
        Config::default(),
        vec![item.path.clone()],
    );
    app.update(Event::Resize(120, 40));
    app.start();
    let mut o = Opened::new((*item.session).clone(), "bench");
    if let Some(gt) = item.truth.as_ref().and_then(|a| a.track("surgemes")) {
        let mut gt = gt.clone();
        gt.name = "simulator:surgemes".into();
        gt.read_only = true;
        o.read_only_tracks.push(gt);
    }
    if let Some(t) = done.auto.get(&item.info.id) {
        for (k, t) in t.iter().enumerate() {
            o.read_only_tracks.insert(k, t.clone());
        }
    }
    app.update(Event::Loaded {
        session: 0,
        result: Ok(Box::new(o)),
    });
    app
}

fn bench(c: &mut Criterion) {
    let items = load_items();
    let dir = tempfile::tempdir().expect("tempdir");
    let done = retrain_once(&items, dir.path());
    let _ = Quiet;

    let mut g = c.benchmark_group("retrain");
    g.bench_function("everything", |b| {
        b.iter(|| retrain_once(&items, dir.path()))
    });
    g.finish();

    let app = frame_app(&items, &done);
    let mut term = Terminal::new(TestBackend::new(120, 40)).expect("terminal");
    let mut g = c.benchmark_group("frame");
    g.bench_function("idle", |b| {
        b.iter(|| term.draw(|f| view::draw(f, &app)).expect("draw").area)
    });
    // A retrain loop on another thread while frames are drawn.
    let stop = Arc::new(AtomicBool::new(false));
    let runs = Arc::new(AtomicUsize::new(0));
    let worker = {
        let (stop, runs) = (Arc::clone(&stop), Arc::clone(&runs));
        let items = items.clone();
        let root = dir.path().to_path_buf();
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                retrain_once(&items, &root);
                runs.fetch_add(1, Ordering::Relaxed);
            }
        })
    };
    g.bench_function("during_retrain", |b| {
        b.iter(|| term.draw(|f| view::draw(f, &app)).expect("draw").area)
    });
    stop.store(true, Ordering::Relaxed);
    let _ = worker.join();
    eprintln!(
        "retrains completed while drawing: {}",
        runs.load(Ordering::Relaxed)
    );
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
