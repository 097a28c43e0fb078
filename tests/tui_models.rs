//! Models in the TUI: keys through the real default keymap into `App::update`, retrain jobs run for real on
//! `train::job` threads (simulated knot-tying trials, seed 1) with their events fed back as `Event::Job`.

use crate::sim_items;
use crate::tui_support;

use ratatui::Terminal;
use ratatui::backend::TestBackend;
use ratatui::buffer::Buffer;
use ratatui::style::Modifier;
use std::sync::mpsc;
use surgemark::annotate::vocab::Vocabularies;
use surgemark::annotate::{SURGEME_TRACK, Track};
use surgemark::keymap::Keymap;
use surgemark::pipeline::protocol::{HeldOutScheme, Provenance, Role};
use surgemark::simulate::Task;
use surgemark::train::job::{JobError, JobEvent, JobOptions, spawn_job};
use surgemark::train::retrain::{AUTO_SURGEME_TRACK, RetrainReport, TrainItem};
use surgemark::tui::app::{App, Config, Effect, Event, MessageKind, Opened};
use surgemark::tui::ml::{
    RetrainDone, RetrainKind, RetrainRequest, TrainerState, disagreement_spans, run_retrain,
};
use surgemark::tui::theme::Theme;
use surgemark::tui::view;
use tui_support::press;

/// Simulated knot-tying trials of the sample protocol with their ground truth.
fn items() -> Vec<TrainItem> {
    sim_items::items(1, &[Task::KnotTying])
}

struct Fixture {
    app: App,
    state: TrainerState,
    _dir: tempfile::TempDir,
}

/// An App showing the first training trial (its ground truth as the read-only `simulator:surgemes` track,
/// the manual track empty) and a trainer holding all trials, saving models to a temporary dataset folder.
fn fixture(w: u16, h: u16) -> Fixture {
    fixture_with(w, h, 1)
}

/// As [`fixture`], with `extra` more training trials in the session list (not loaded).
fn fixture_with(w: u16, h: u16, sessions: usize) -> Fixture {
    let dir = tempfile::tempdir().expect("tempdir");
    let its = items();
    let trains: Vec<&TrainItem> = its
        .iter()
        .filter(|i| i.info.role == Some(Role::Train))
        .take(sessions)
        .collect();
    assert_eq!(trains.len(), sessions, "enough training trials");
    let train = trains[0];
    let config = Config {
        annotator: "tester".into(),
        dataset: Some(dir.path().to_path_buf()),
        ..Config::default()
    };
    let mut app = App::new(
        Keymap::default_keymap(),
        Theme::colored(),
        Vocabularies::builtin(),
        config,
        trains
            .iter()
            .map(|t| format!("{}.mcap", t.info.id).into())
            .collect(),
    );
    app.update(Event::Resize(w, h));
    let fx = app.start();
    if sessions > 1 {
        // A list of sessions opens none by itself; show the first (its loading is fed below).
        app.open_session(0);
    }
    // With a dataset, the saved models are reloaded first.
    assert!(
        matches!(
            fx.first(),
            Some(Effect::StartRetrain(RetrainRequest {
                kind: RetrainKind::LoadSaved,
                ..
            }))
        ),
        "{fx:?}"
    );
    let mut opened = Opened::new((*train.session).clone(), "tester");
    let mut gt = train
        .truth
        .as_ref()
        .and_then(|a| a.track(SURGEME_TRACK))
        .expect("ground truth")
        .clone();
    gt.name = format!("simulator:{SURGEME_TRACK}");
    gt.read_only = true;
    opened.read_only_tracks.push(gt);
    app.update(Event::Loaded {
        session: 0,
        result: Ok(Box::new(opened)),
    });
    let mut state = TrainerState::new(
        Some(dir.path().to_path_buf()),
        "tester",
        Vocabularies::builtin(),
    );
    state.items = Some(its);
    let mut f = Fixture {
        app,
        state,
        _dir: dir,
    };
    // Finish the start-up job (nothing saved yet: models missing).
    let req = match fx.into_iter().next() {
        Some(Effect::StartRetrain(r)) => r,
        _ => unreachable!(),
    };
    let (report, _) = run_job(&mut f, req);
    assert!(report.is_none());
    assert!(
        message(&f.app).contains("stale or missing"),
        "{}",
        message(&f.app)
    );
    f
}

fn message(app: &App) -> String {
    app.message
        .as_ref()
        .map(|m| m.text.clone())
        .unwrap_or_default()
}

/// Run a retrain job on a real job thread, feeding its events to the App as the runtime does, and then the
/// held-out job the App starts after it (if any). Returns the first job's report and its number of progress
/// events.
fn run_job(f: &mut Fixture, req: RetrainRequest) -> (Option<RetrainReport>, usize) {
    let (report, progress, mut fx) = run_one_job(f, req);
    while let Some(next) = fx.iter().find_map(|e| match e {
        Effect::StartRetrain(r) => Some(r.clone()),
        _ => None,
    }) {
        assert_eq!(
            next.kind,
            RetrainKind::HeldOut,
            "only a held-out job follows"
        );
        fx = run_one_job(f, next).2;
    }
    (report, progress)
}

/// Run one job as `run_job` does; also returns the effects of its final event.
fn run_one_job(
    f: &mut Fixture,
    req: RetrainRequest,
) -> (Option<RetrainReport>, usize, Vec<Effect>) {
    let (tx, rx) = mpsc::channel();
    let state = std::mem::replace(
        &mut f.state,
        TrainerState::new(None, "tester", Vocabularies::builtin()),
    );
    let (stx, srx) = mpsc::channel();
    let handle = spawn_job(
        "retrain",
        JobOptions::default(),
        move |ev| {
            let _ = tx.send(ev);
        },
        move |ctx| {
            let mut state = state;
            let r = run_retrain(&mut state, &req, ctx);
            let _ = stx.send(state);
            r
        },
    )
    .expect("job thread");
    let mut progress = 0;
    let mut report = None;
    let mut fx = Vec::new();
    for ev in rx {
        let last = matches!(ev, JobEvent::Finished { .. });
        if let JobEvent::Finished {
            outcome: Ok(done), ..
        } = &ev
        {
            report = done.report.clone();
        } else if !last {
            progress += 1;
        }
        fx = f.app.update(Event::Job(ev));
        if !last {
            assert!(!f.app.jobs.is_empty(), "the status bar shows the job");
        }
        if last {
            break;
        }
    }
    handle.join();
    f.state = srx.recv().expect("state back");
    let follows = fx.iter().any(|e| matches!(e, Effect::StartRetrain(_)));
    assert_eq!(
        f.app.jobs.is_empty(),
        !follows,
        "a started job is on the status bar"
    );
    (report, progress, fx)
}

fn start_request(fx: Vec<Effect>) -> RetrainRequest {
    fx.into_iter()
        .find_map(|e| match e {
            Effect::StartRetrain(r) => Some(r),
            _ => None,
        })
        .expect("a StartRetrain effect")
}

fn doc_track<'a>(app: &'a App, name: &str) -> &'a Track {
    let d = app.doc().expect("doc");
    d.annotation
        .tracks
        .iter()
        .chain(&d.read_only_tracks)
        .find(|t| t.name == name)
        .unwrap_or_else(|| panic!("no track {name}"))
}

/// A session opened after the retrain that made its automatic track has no lattice yet: loading it
/// starts a scoring job (no fit) for that session alone, and taps and propagation work there too.
#[test]
fn a_session_opened_after_the_retrain_is_scored_for_taps_without_a_refit() {
    let mut f = fixture_with(120, 40, 2);
    let req = start_request(press(&mut f.app, "r"));
    assert_eq!(req.kind, RetrainKind::Quick);
    assert_eq!(
        req.manual.len(),
        1,
        "only the loaded session goes with the job"
    );
    let (report, _) = run_job(&mut f, req);
    assert!(report.is_some());
    let items = items();
    let second = items
        .iter()
        .filter(|i| i.info.role == Some(Role::Train))
        .nth(1)
        .expect("a second training trial");
    let id = second.info.id.clone();
    assert!(
        f.app.ml.auto_tracks.contains_key(&id),
        "the job made its track"
    );
    assert!(!f.app.ml.assist.contains_key(&id), "but could not score it");

    let fx = f.app.update(Event::Loaded {
        session: 1,
        result: Ok(Box::new(Opened::new((*second.session).clone(), "tester"))),
    });
    let req = start_request(fx);
    assert_eq!(req.kind, RetrainKind::Assist);
    let ids: Vec<&str> = req.manual.iter().map(|(i, _)| i.as_str()).collect();
    assert_eq!(ids, vec![id.as_str()], "only the session without a lattice");
    let (report, _, fx) = run_one_job(&mut f, req);
    assert!(report.is_none(), "nothing was fitted");
    assert!(
        !fx.iter().any(|e| matches!(e, Effect::StartRetrain(_))),
        "no job follows: {fx:?}"
    );
    let assist = f.app.ml.assist.get(&id).expect("the session's lattice");
    assert!(assist.assist.lattice.rows() > 100);
    assert_eq!(assist.assist.lattice.rows(), assist.assist.times_ns.len());
    assert!(
        message(&f.app).contains("scored 1 session for taps"),
        "{}",
        message(&f.app)
    );
    // Loading it again asks for nothing more.
    let fx = f.app.update(Event::Loaded {
        session: 1,
        result: Ok(Box::new(Opened::new((*second.session).clone(), "tester"))),
    });
    assert!(
        !fx.iter().any(|e| matches!(e, Effect::StartRetrain(_))),
        "{fx:?}"
    );
}

#[test]
fn retrain_accept_undo_disagreements_and_quick_retrain_refits_only_changed_parts() {
    let mut f = fixture(120, 40);
    // R: retrain everything in the background; the automatic track appears read-only under the manual ones.
    let req = start_request(press(&mut f.app, "R"));
    assert_eq!(req.kind, RetrainKind::Full);
    assert_eq!(
        req.manual.len(),
        1,
        "the open session's annotation goes along"
    );
    let (report, progress, fx) = run_one_job(&mut f, req);
    let full = report.expect("a report");
    assert!(progress >= 2, "progress events: {progress}");
    let all = full.parts_fitted();
    assert!(all > 20, "{full:?}");
    assert!(
        message(&f.app).contains("tasks refitted"),
        "{}",
        message(&f.app)
    );
    // The held-out predictions follow (after_a_retrain_the_review_panel_marks_held_out_scores).
    run_job(&mut f, start_request(fx));
    let auto = doc_track(&f.app, AUTO_SURGEME_TRACK).clone();
    assert!(auto.read_only);
    assert!(auto.segments.len() >= 3);
    {
        let d = f.app.doc().expect("doc");
        assert_eq!(
            d.read_only_tracks[0].name, AUTO_SURGEME_TRACK,
            "first under the manual tracks"
        );
    }

    // d: the next disagreement with the reference (the ground truth: the manual track is empty).
    let gt = doc_track(&f.app, &format!("simulator:{SURGEME_TRACK}")).clone();
    let spans = disagreement_spans(&gt, &auto);
    assert!(!spans.is_empty(), "a trained model disagrees somewhere");
    press(&mut f.app, "<Home>");
    let start = f.app.doc().expect("doc").view.cursor;
    press(&mut f.app, "d");
    let first = spans.iter().find(|s| s.0 > start).expect("a span").0;
    assert_eq!(f.app.doc().expect("doc").view.cursor, first);
    assert!(
        message(&f.app).contains("disagreement 1/"),
        "{}",
        message(&f.app)
    );
    if spans.len() > 1 {
        press(&mut f.app, "d");
        assert_eq!(f.app.doc().expect("doc").view.cursor, spans[1].0);
        press(&mut f.app, "D");
        assert_eq!(f.app.doc().expect("doc").view.cursor, first);
    }

    // Every automatic segment has a confidence; g u walks them from the least confident up.
    assert_eq!(auto.confidence.len(), auto.segments.len());
    assert!(auto.confidence.iter().all(|&c| c <= 100));
    let mut order: Vec<usize> = (0..auto.segments.len()).collect();
    order.sort_by_key(|&i| (auto.confidence[i], auto.segments[i].start_ns));
    press(&mut f.app, "<Home>");
    press(&mut f.app, "g u");
    assert_eq!(
        f.app.doc().expect("doc").view.cursor,
        auto.segments[order[0]].start_ns
    );
    assert!(
        message(&f.app).contains(&format!("least confident 1/{}", order.len())),
        "{}",
        message(&f.app)
    );
    press(&mut f.app, "g u");
    assert_eq!(
        f.app.doc().expect("doc").view.cursor,
        auto.segments[order[1 % order.len()]].start_ns
    );

    // a: accept the automatic segment under the cursor into the manual track, journalled; u undoes it.
    let mid = auto.segments[auto.segments.len() / 2].clone();
    f.app.doc_mut().expect("doc").view.cursor = mid.start_ns + (mid.end_ns - mid.start_ns) / 2;
    let fx = press(&mut f.app, "a");
    assert!(
        fx.iter().any(|e| matches!(e, Effect::Journal { .. })),
        "{fx:?}"
    );
    let manual = doc_track(&f.app, SURGEME_TRACK);
    assert_eq!(manual.segments.len(), 1);
    assert_eq!(manual.segments[0], mid);
    press(&mut f.app, "u");
    assert!(doc_track(&f.app, SURGEME_TRACK).segments.is_empty());

    // A: accept all; then the manual track (now the automatic segmentation) replaces the ground truth of this
    // training trial, and a quick retrain refits only the parts whose frames changed.
    press(&mut f.app, "A");
    assert_eq!(doc_track(&f.app, SURGEME_TRACK).segments, auto.segments);
    let req = start_request(press(&mut f.app, "r"));
    assert_eq!(req.kind, RetrainKind::Quick);
    let (report, _) = run_job(&mut f, req);
    let quick = report.expect("a report");
    let t = &quick.tasks[0];
    assert!(t.refitted);
    assert!(
        t.parts_fitted > 0 && t.parts_fitted < all,
        "quick retrain fitted {} of {all}",
        t.parts_fitted
    );
    assert!(t.parts_reused > 0);
    eprintln!("full retrain: {all} parts; quick after accept-all: {t:?}");

    // Nothing changed since: a quick retrain refits nothing.
    let req = start_request(press(&mut f.app, "r"));
    let (report, _) = run_job(&mut f, req);
    assert_eq!(report.expect("report").parts_fitted(), 0);
}

#[test]
fn auto_retrain_is_debounced_and_failed_or_cancelled_jobs_are_messages() {
    let mut f = fixture(120, 40);
    // Ctrl-a turns auto retrain on; an edit schedules a retrain; only the newest schedule starts it.
    press(&mut f.app, "<C-a>");
    assert!(f.app.ml.auto_retrain);
    press(&mut f.app, "2");
    tui_support::cursor_at(&mut f.app, 5.0);
    press(&mut f.app, "[");
    tui_support::cursor_at(&mut f.app, 8.0);
    let fx = press(&mut f.app, "]");
    let edits = fx
        .iter()
        .find_map(|e| match e {
            Effect::ScheduleRetrain { edits, .. } => Some(*edits),
            _ => None,
        })
        .expect("an edit schedules a retrain");
    tui_support::cursor_at(&mut f.app, 6.5);
    let fx = press(&mut f.app, "s");
    assert!(
        fx.iter()
            .any(|e| matches!(e, Effect::ScheduleRetrain { .. }))
    );
    assert!(
        f.app.update(Event::RetrainDue { edits }).is_empty(),
        "a later edit came"
    );
    let fx = f.app.update(Event::RetrainDue { edits: edits + 1 });
    assert_eq!(start_request(fx).kind, RetrainKind::Quick);
    // While it runs, another retrain key queues; K cancels.
    let fx = press(&mut f.app, "R");
    assert!(!fx.iter().any(|e| matches!(e, Effect::StartRetrain(_))));
    let fx = press(&mut f.app, "K");
    assert_eq!(fx, vec![Effect::CancelJob]);
    let (tx, rx) = mpsc::channel();
    let h = spawn_job(
        "quick-retrain",
        JobOptions::default(),
        move |ev| {
            let _ = tx.send(ev);
        },
        |ctx: &mut surgemark::train::JobContext<Box<RetrainDone>>| {
            for _ in 0..1000 {
                ctx.check()?;
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            Ok(Box::default())
        },
    )
    .expect("job");
    h.cancel();
    for ev in rx {
        let last = matches!(ev, JobEvent::Finished { .. });
        f.app.update(Event::Job(ev));
        if last {
            break;
        }
    }
    h.join();
    assert!(message(&f.app).contains("cancelled"), "{}", message(&f.app));
    assert!(f.app.ml.running.is_none());
    // A panicking job is an error in the status area; the App keeps working.
    let fx = press(&mut f.app, "r");
    let _ = start_request(fx);
    let (tx, rx) = mpsc::channel();
    let h = spawn_job(
        "quick-retrain",
        JobOptions::default(),
        move |ev| {
            let _ = tx.send(ev);
        },
        |_ctx: &mut surgemark::train::JobContext<Box<RetrainDone>>| -> Result<Box<RetrainDone>, JobError> {
            panic!("boom in a fit")
        },
    )
    .expect("job");
    for ev in rx {
        let last = matches!(ev, JobEvent::Finished { .. });
        f.app.update(Event::Job(ev));
        if last {
            break;
        }
    }
    h.join();
    assert_eq!(
        f.app.message.as_ref().map(|m| m.kind),
        Some(MessageKind::Error)
    );
    assert!(
        message(&f.app).contains("boom in a fit"),
        "{}",
        message(&f.app)
    );
    press(&mut f.app, "<Right>");
    assert!(f.app.doc().is_some());
}

fn draw(app: &App) -> Buffer {
    let mut term = Terminal::new(TestBackend::new(app.size.0, app.size.1)).expect("terminal");
    term.draw(|fr| view::draw(fr, app)).expect("draw");
    term.backend().buffer().clone()
}

fn screen(app: &App) -> String {
    let buf = draw(app);
    let mut out = String::new();
    for y in 0..buf.area.height {
        let mut line = String::new();
        for x in 0..buf.area.width {
            line.push_str(buf[(x, y)].symbol());
        }
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}

#[test]
fn snapshots_of_disagreement_highlighting_and_the_review_panel() {
    for (w, h) in [(80u16, 24u16), (120, 40)] {
        let mut f = fixture(w, h);
        let req = start_request(press(&mut f.app, "R"));
        run_job(&mut f, req);
        f.app.message = None;
        let tracks = screen(&f.app);
        // Disagreements are marked on the automatic track's row: the disagreement style on every column
        // they touch, `×` where the band shows no label text there (a snapshot shows no style, and at
        // 80 columns label text can cover every disagreement).
        let buf = draw(&f.app);
        let row = tracks
            .lines()
            .position(|l| l.starts_with("surgemes (a"))
            .expect("the automatic track's row") as u16;
        let style = Theme::colored().disagreement();
        let cells: Vec<(bool, &str)> = (0..w)
            .map(|x| {
                let c = &buf[(x, row)];
                let marked = Some(c.bg) == style.bg
                    && Some(c.fg) == style.fg
                    && c.modifier.contains(Modifier::BOLD);
                (marked, c.symbol())
            })
            .collect();
        assert!(
            cells.iter().any(|c| c.0),
            "disagreements are marked:\n{tracks}"
        );
        assert!(
            cells
                .iter()
                .all(|&(marked, sym)| if marked { sym != " " } else { sym != "×" }),
            "× on the marked cells without label text, and only there:\n{tracks}"
        );
        insta::assert_snapshot!(format!("tracks_disagreement_{w}x{h}"), tracks);
        press(&mut f.app, "v");
        assert!(f.app.ml.review_open);
        let review = screen(&f.app);
        assert!(review.contains("POOLED"), "{review}");
        insta::assert_snapshot!(format!("review_panel_{w}x{h}"), review);
        press(&mut f.app, "v");
    }
}

/// After a retrain the review panel starts with the skill HMMs' classification of the open session
/// (leave-one-user-out: the fixture's trials name their surgeons) and of both reproductions, with
/// the three log-likelihoods; the title line shows the session's HMM label; j/k scroll the panel in
/// review mode and Esc closes it; the hint bar puts the model keys first once automatic tracks exist.
#[test]
fn skill_classification_in_the_review_panel_which_scrolls() {
    let mut f = fixture(120, 40);
    f.app.message = None;
    let before = screen(&f.app);
    let hint = before.lines().last().unwrap_or_default().to_string();
    assert!(hint.contains("R retrain"), "retrain hinted: {hint}");
    let req = start_request(press(&mut f.app, "R"));
    run_job(&mut f, req);
    f.app.message = None;
    let id = f.app.doc().expect("doc").session.meta.id.clone();
    let v = f
        .app
        .ml
        .skill
        .get("knot_tying")
        .expect("skill view of the task")
        .clone();
    assert!(v.louo, "trials name their surgeons: leave-one-user-out");
    let (level, s) = v.sessions.get(&id).expect("the open session is classified");
    assert_eq!(*level, surgemark::session::Skill::Expert);
    assert_eq!(s.log_likelihoods.len(), 3, "one HMM per level");
    assert!(
        s.log_likelihoods
            .iter()
            .all(|(_, l)| l.is_finite() && *l < 0.0)
    );
    let dtw: Vec<bool> = v.reproductions.iter().map(|(d, _)| *d).collect();
    assert_eq!(dtw, [true, false], "both reproductions classified");
    let screen_now = screen(&f.app);
    let title = screen_now.lines().next().unwrap_or_default();
    // The title gives the gesture-wise model's reading (`table1`'s default) where it classified
    // the session, as here; the HMMs' is in the review panel.
    let (_, g) = v
        .gesture
        .get(&id)
        .expect("the gesture model classified the open session");
    assert!(
        title.contains(&format!("(gesture SVM: {})", g.predicted.name())),
        "{title}"
    );
    assert!(!title.contains("(HMM:"), "{title}");
    let hint = screen_now.lines().last().unwrap_or_default().to_string();
    assert!(hint.contains("d next diff"), "model keys hinted: {hint}");

    // At 80×24 the panel shows fewer lines than the review has.
    f.app.update(Event::Resize(80, 24));
    press(&mut f.app, "v");
    assert_eq!(f.app.mode(), surgemark::keymap::Mode::Review);
    let review = screen(&f.app);
    assert!(review.contains("skill of knot_tying"), "{review}");
    assert!(
        review.contains(&format!(
            "this session, labelled expert: {} (leave-one-user-out)",
            s.predicted.name()
        )),
        "{review}"
    );
    assert!(
        review.contains("ln P(O | HMM) + ln p(T): expert -"),
        "{review}"
    );
    assert!(review.contains("of which T = "), "{review}");
    assert!(review.contains("DTW-GMR reproduction:"), "{review}");
    assert!(review.contains("no-DTW GMR reproduction:"), "{review}");
    let n = f.app.ml.review.len();
    assert!(n > 24, "more lines than the panel shows: {n}");
    assert!(review.contains("lines 1–"), "{review}");
    press(&mut f.app, "j");
    press(&mut f.app, "j");
    assert_eq!(f.app.ml.review_scroll, 2);
    let scrolled = screen(&f.app);
    assert!(scrolled.contains("lines 3–"), "{scrolled}");
    assert!(
        !scrolled.contains("skill of knot_tying"),
        "first line scrolled away"
    );
    press(&mut f.app, "k");
    assert_eq!(f.app.ml.review_scroll, 1);
    for _ in 0..(n + 5) {
        press(&mut f.app, "j");
    }
    assert_eq!(
        f.app.ml.review_scroll,
        n - 1,
        "scrolling stops at the last line"
    );
    press(&mut f.app, "<Esc>");
    assert!(!f.app.ml.review_open);
    assert_eq!(f.app.mode(), surgemark::keymap::Mode::Normal);
}

/// The GMR reproductions and the skill HMMs are saved beside the other models and reloaded by the
/// next start's LoadSaved job without fitting (no "surgeme GMR" or "skill HMMs" stage); a full
/// retrain fits them again.
#[test]
fn reproductions_and_skill_models_persist_and_reload_without_fitting() {
    let f = fixture(80, 24);
    let dir = f._dir.path().to_path_buf();
    for name in [
        "knot_tying-tui_reproductions.json",
        "knot_tying-tui_skill.json",
    ] {
        let p = dir.join(".surgemark").join("models").join(name);
        assert!(p.is_file(), "{} saved", p.display());
    }
    let run_with = |kind: RetrainKind, groups: surgemark::pipeline::features::GroupList| {
        let mut state = TrainerState::new(Some(dir.clone()), "tester", Vocabularies::builtin());
        state.items = f.state.items.clone();
        state.gmr_features = groups;
        let (tx, rx) = mpsc::channel();
        let h = spawn_job(
            "retrain",
            JobOptions {
                min_progress_interval: std::time::Duration::ZERO,
                ..JobOptions::default()
            },
            move |ev| {
                let _ = tx.send(ev);
            },
            move |ctx| {
                let req = RetrainRequest {
                    kind,
                    manual: Vec::new(),
                    retrain_stale: false,
                };
                run_retrain(&mut state, &req, ctx)
            },
        )
        .expect("job");
        let mut stages = Vec::new();
        let done = loop {
            match rx.recv().expect("events") {
                JobEvent::Progress { progress, .. } => stages.push(progress.stage.clone()),
                JobEvent::Finished { outcome, .. } => break outcome.expect("retrain ok"),
            }
        };
        h.join();
        (done, stages)
    };
    let run = |kind: RetrainKind| run_with(kind, surgemark::pipeline::features::gmr_groups());
    let (again, stages) = run(RetrainKind::LoadSaved);
    assert!(
        !stages
            .iter()
            .any(|s| s.contains("surgeme GMR") || s.contains("skill HMMs")),
        "{stages:?}"
    );
    let reps = &f.app.ml.reproductions["knot_tying"];
    assert_eq!(&again.reproductions["knot_tying"], reps);
    assert_eq!(again.skill["knot_tying"], f.app.ml.skill["knot_tying"]);
    let (full, stages) = run(RetrainKind::Full);
    assert!(
        stages.iter().any(|s| s.contains("knot_tying: surgeme GMR")),
        "{stages:?}"
    );
    assert!(
        stages.iter().any(|s| s.contains("knot_tying: skill HMMs")),
        "{stages:?}"
    );
    assert_eq!(
        &full.reproductions["knot_tying"], reps,
        "same data, same fit"
    );
    // Other spatial features (`open --gmr-features`): the saved files' fingerprints do not match,
    // so loading refits, and reproductions and skill HMMs use only those channels.
    use surgemark::session::{Arm, Group};
    let (other, stages) = run_with(
        RetrainKind::LoadSaved,
        vec![(Arm::PSM1, Group::Position), (Arm::PSM2, Group::Position)],
    );
    assert!(
        stages.iter().any(|s| s.contains("knot_tying: surgeme GMR"))
            && stages.iter().any(|s| s.contains("knot_tying: skill HMMs")),
        "{stages:?}"
    );
    let r = &other.reproductions["knot_tying"][0];
    assert_eq!(r.channels.len(), 6, "{:?}", r.channels);
    assert!(
        r.channels.iter().all(|c| c.contains("position")),
        "{:?}",
        r.channels
    );
    assert_eq!(reps[0].channels.len(), 8, "{:?}", reps[0].channels);
    assert_eq!(other.skill["knot_tying"].reproductions.len(), 2);
}

/// After `R` the open training session's automatic track first comes from the model trained on it
/// (marked in-sample in the review panel), then the App starts the held-out job: the track is replaced
/// by the prediction of the fold's model that left the session's surgeon out, and the panel marks the
/// score held out. The held-out tracks are saved, and a quick retrain with nothing changed reuses them.
#[test]
fn after_a_retrain_the_review_panel_marks_held_out_scores() {
    let mut f = fixture(120, 40);
    let id = f.app.doc().expect("doc").session.meta.id.clone();
    let items = f.state.items.clone().expect("items");
    let surgeon = items
        .iter()
        .find(|i| i.info.id == id)
        .and_then(|i| i.info.surgeon.clone())
        .expect("the session's surgeon");
    let req = start_request(press(&mut f.app, "R"));
    let (_, _, fx) = run_one_job(&mut f, req);
    let next = start_request(fx);
    assert_eq!(next.kind, RetrainKind::HeldOut);
    assert_eq!(
        f.app.ml.auto_provenance.get(&id),
        Some(&Provenance::InSample)
    );
    press(&mut f.app, "v");
    let row = |app: &App| -> String {
        app.ml
            .review
            .iter()
            .find(|l| l.trim_start().starts_with(&id))
            .cloned()
            .unwrap_or_else(|| panic!("a row of {id}: {:?}", app.ml.review))
    };
    assert!(row(&f.app).ends_with("  in-sample"), "{}", row(&f.app));
    assert!(
        f.app
            .ml
            .review
            .iter()
            .any(|l| l.contains("held-out predictions are being computed")),
        "{:?}",
        f.app.ml.review
    );
    assert!(
        screen(&f.app).contains("held-out predictions"),
        "the status bar names the job"
    );

    let (_, progress, fx) = run_one_job(&mut f, next);
    assert!(fx.is_empty(), "nothing follows a held-out job: {fx:?}");
    assert!(progress >= 1, "the held-out job reports progress");
    let want = Provenance::HeldOut {
        scheme: HeldOutScheme::LeaveOneUserOut,
        fold: format!("user {surgeon}"),
    };
    assert_eq!(f.app.ml.auto_provenance.get(&id), Some(&want));
    assert!(
        message(&f.app).contains("held-out automatic tracks (knot_tying:"),
        "{}",
        message(&f.app)
    );
    // The model behind the track never saw the surgeon's trials.
    let s = f.state.held_out["knot_tying"].1.sessions[&id].clone();
    assert!(!s.trained_on.is_empty());
    for t in &s.trained_on {
        let other = items.iter().find(|i| &i.info.id == t).expect("a trial");
        assert_ne!(other.info.surgeon.as_deref(), Some(surgeon.as_str()), "{t}");
    }
    let shown = doc_track(&f.app, AUTO_SURGEME_TRACK);
    assert_eq!(
        shown.segments, s.tracks[0].segments,
        "the held-out track is shown"
    );
    // The in-sample and the held-out model may segment this simulated session alike (they do since the
    // segmenters use the tool-tip distance and speeds); what tells the tracks apart is where they come
    // from: the held-out one's model excludes the surgeon (above) and its provenance says so (below).
    let r = row(&f.app);
    assert!(r.ends_with("  held out"), "{r}");
    assert!(
        f.app.ml.review.iter().any(|l| l.contains(&format!(
            "scored {id}: held out (leave-one-user-out, user {surgeon})"
        ))),
        "{:?}",
        f.app.ml.review
    );
    let pooled = f
        .app
        .ml
        .review
        .iter()
        .find(|l| l.trim_start().starts_with("POOLED"))
        .expect("pooled row");
    assert!(pooled.ends_with("  held out"), "{pooled}");
    // How far the session is from the trials of the model that left its surgeon out: a simulated
    // session of the same set-up is like them; with fewer than three of them the panel says so.
    let novelty = f
        .app
        .ml
        .review
        .iter()
        .find(|l| l.trim_start().starts_with("this session ("))
        .unwrap_or_else(|| panic!("a novelty line: {:?}", f.app.ml.review));
    let head = format!("this session (held out (leave-one-user-out, user {surgeon})): ");
    let expected = if s.trained_on.len() >= 3 {
        "like its training trials (largest z "
    } else {
        "not compared with its model's training trials (fewer than three)"
    };
    assert!(
        novelty
            .trim_start()
            .starts_with(&format!("{head}{expected}")),
        "{} trials: {novelty}",
        s.trained_on.len()
    );
    let saved = f
        ._dir
        .path()
        .join(".surgemark/models/knot_tying-tui_held_out.json");
    assert!(saved.is_file(), "{} saved", saved.display());

    // Nothing changed: a quick retrain keeps the held-out tracks and starts no held-out job.
    press(&mut f.app, "v");
    let req = start_request(press(&mut f.app, "r"));
    let (_, _, fx) = run_one_job(&mut f, req);
    assert!(fx.is_empty(), "{fx:?}");
    assert_eq!(f.app.ml.auto_provenance.get(&id), Some(&want));
    assert_eq!(
        doc_track(&f.app, AUTO_SURGEME_TRACK).segments,
        s.tracks[0].segments
    );
}
