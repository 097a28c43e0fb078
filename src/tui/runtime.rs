//! The runtime: takes the terminal over (and always gives it back), runs the threads that feed one channel —
//! input, playback ticks, loaders, the saver — and carries out the [`Effect`]s `App::update` returns.
//!
//! The loop blocks on the channel, handles everything queued, and draws only when the model changed (yazi's
//! loop). Each session's [`Workspace`] (annotation file, journal, backups) lives here, not in the `App`: the
//! `App` keeps a mirror of the annotation and history so `update` stays free of I/O, and every edit it makes is
//! replayed on the workspace through `Effect::Journal`, which appends to the journal with an fsync before the
//! next event is handled. Saves run on the saver thread from `Workspace::save_job` snapshots, newest only.

use crate::annotate::Workspace;
use crate::annotate::journal::JournalOp;
use crate::annotate::store::{SaveJob, Saved};
use crate::train::job::{JobError, JobEvent, JobHandle, JobId, JobOptions, spawn_job};
use crate::tui::app::{App, Effect, Event};
use crate::tui::load::{self, FirstLookFn, LoadFn};
use crate::tui::ml::{RetrainKind, RetrainRequest, TrainerState, run_retrain};
use crate::tui::view;
use crossterm::event::{DisableMouseCapture, EnableMouseCapture};
use std::collections::{BTreeMap, HashMap};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

/// What travels on the runtime's channel: events for the App, and saver results the runtime handles first.
enum Msg {
    App(Event),
    SaveDone {
        session: usize,
        generation: u64,
        result: Result<Saved, String>,
    },
}

/// Playback ticks: 30 per second.
const TICK: Duration = Duration::from_millis(33);

/// Restores the terminal when dropped (normal exit and `?` errors); the panic hook covers panics.
struct TerminalGuard;

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        let _ = crossterm::execute!(std::io::stdout(), DisableMouseCapture);
        ratatui::restore();
    }
}

/// ratatui's panic hook restores the terminal for a panic on any thread. Wrap it: a panic on the UI thread
/// restores and reports as usual; a panic on a background thread (loader, saver, job) is sent to the status bar
/// instead of being printed over the screen, and the UI keeps running (those threads catch their unwinding).
fn install_panic_hook(tx: Sender<Msg>) {
    let ui = thread::current().id();
    let ratatui_hook = std::panic::take_hook();
    let tx = std::sync::Mutex::new(tx);
    std::panic::set_hook(Box::new(move |info| {
        if thread::current().id() == ui {
            let _ = crossterm::execute!(std::io::stdout(), DisableMouseCapture);
            ratatui_hook(info);
        } else {
            let name = thread::current().name().unwrap_or("background").to_string();
            let msg = format!("thread {name} panicked: {info}");
            if let Ok(tx) = tx.lock() {
                let _ = tx.send(Msg::App(Event::BackgroundError(msg)));
            }
        }
    }));
}

/// A terminal event as the App sees it (`None`: ignored, e.g. focus changes and pastes).
fn app_event(ev: std::io::Result<crossterm::event::Event>) -> Option<Event> {
    match ev {
        Ok(crossterm::event::Event::Key(k)) => Some(Event::Key(k)),
        Ok(crossterm::event::Event::Mouse(m)) => Some(Event::Mouse(m)),
        Ok(crossterm::event::Event::Resize(w, h)) => Some(Event::Resize(w, h)),
        Ok(_) => None,
        Err(e) => Some(Event::BackgroundError(format!(
            "terminal input failed: {e}"
        ))),
    }
}

/// After an Escape, the events already queued with it: a key's escape sequence that crossterm split into plain
/// keys comes back as that key (see [`escape`]); anything else is passed on unchanged, in order.
fn after_escape(mut send: impl FnMut(Event) -> bool) -> bool {
    use crate::tui::escape::{MAX_SEQUENCE, Sequence, reassemble};
    use crossterm::event::{poll, read};
    let mut keys = Vec::new();
    let mut other = None;
    let outcome = loop {
        match reassemble(&keys) {
            Sequence::Partial
                if keys.len() < MAX_SEQUENCE && poll(Duration::ZERO).unwrap_or(false) =>
            {
                match read() {
                    Ok(crossterm::event::Event::Key(k)) => keys.push(k),
                    ev => {
                        other = app_event(ev);
                        break Sequence::No;
                    }
                }
            }
            Sequence::Partial => break Sequence::No,
            done => break done,
        }
    };
    let rest = match outcome {
        Sequence::Key { key, len } => {
            if !send(Event::Key(key)) {
                return false;
            }
            len
        }
        _ => 0,
    };
    for k in keys.into_iter().skip(rest) {
        if !send(Event::Key(k)) {
            return false;
        }
    }
    other.is_none_or(&mut send)
}

fn spawn_input(tx: Sender<Msg>) {
    let spawned = thread::Builder::new().name("input".into()).spawn(move || {
        let send = |ev: Event| tx.send(Msg::App(ev)).is_ok();
        loop {
            let Some(ev) = app_event(crossterm::event::read()) else {
                continue;
            };
            let escape = matches!(&ev, Event::Key(k) if k.code == crossterm::event::KeyCode::Esc
                && k.modifiers.is_empty());
            if !send(ev) || (escape && !after_escape(send)) {
                return;
            }
        }
    });
    if let Err(e) = spawned {
        eprintln!("cannot start the input thread: {e}");
    }
}

fn spawn_ticker(tx: Sender<Msg>, ticking: Arc<AtomicBool>) -> std::io::Result<()> {
    thread::Builder::new().name("tick".into()).spawn(move || {
        loop {
            thread::sleep(TICK);
            if ticking.load(Ordering::Relaxed)
                && tx.send(Msg::App(Event::Tick(Instant::now()))).is_err()
            {
                return;
            }
        }
    })?;
    Ok(())
}

/// A save request for the saver thread.
struct SaveRequest {
    session: usize,
    generation: u64,
    job: SaveJob,
    /// Write without waiting for more edits (Ctrl-s, and shutdown).
    now: bool,
}

/// The saver: collects save requests for up to `delay` after the first one (a burst of edits becomes one write
/// and one backup), keeps only the newest snapshot per session, and writes them in order. A request with `now`,
/// or the UI closing the channel, writes at once.
fn spawn_saver(
    tx: Sender<Msg>,
    jobs: Receiver<SaveRequest>,
    delay: Duration,
) -> std::io::Result<thread::JoinHandle<()>> {
    thread::Builder::new().name("saver".into()).spawn(move || {
        let mut open = true;
        while open {
            let Ok(first) = jobs.recv() else { return };
            let deadline = Instant::now() + if first.now { Duration::ZERO } else { delay };
            let mut latest: BTreeMap<usize, SaveRequest> = BTreeMap::new();
            let mut urgent = first.now;
            latest.insert(first.session, first);
            while !urgent {
                let left = deadline.saturating_duration_since(Instant::now());
                match jobs.recv_timeout(left) {
                    Ok(r) => {
                        urgent = r.now;
                        latest.insert(r.session, r);
                    }
                    Err(mpsc::RecvTimeoutError::Timeout) => break,
                    Err(mpsc::RecvTimeoutError::Disconnected) => {
                        open = false;
                        break;
                    }
                }
            }
            for (session, r) in latest {
                let result = catch_unwind(AssertUnwindSafe(|| r.job.run()))
                    .map_err(|_| "the save panicked".to_string())
                    .and_then(|res| res.map_err(|e| e.to_string()));
                if tx
                    .send(Msg::SaveDone {
                        session,
                        generation: r.generation,
                        result,
                    })
                    .is_err()
                {
                    return;
                }
            }
        }
    })
}

/// Everything the runtime owns besides the App.
struct Runtime {
    tx: Sender<Msg>,
    /// The dataset's sessions and the retrainer with its caches, shared with job threads.
    trainer: Arc<Mutex<TrainerState>>,
    job: Option<JobHandle>,
    loader: LoadFn,
    first_look: Option<FirstLookFn>,
    ticking: Arc<AtomicBool>,
    saver: Option<Sender<SaveRequest>>,
    workspaces: HashMap<usize, Workspace>,
    /// Decodes the video pane's frames (`video::player`).
    player: Option<crate::video::player::Player>,
    quit: bool,
}

impl Runtime {
    fn effects(&mut self, app: &mut App, fx: Vec<Effect>) {
        let mut queue = fx;
        while !queue.is_empty() {
            let mut more = Vec::new();
            for e in queue {
                more.extend(self.effect(app, e));
            }
            queue = more;
        }
    }

    /// Carry out one effect; returns effects of the events it fed back.
    fn effect(&mut self, app: &mut App, e: Effect) -> Vec<Effect> {
        match e {
            Effect::Quit => self.quit = true,
            Effect::RecordWork { session, work } => {
                if let Some(ws) = self.workspaces.get_mut(&session) {
                    ws.set_work(work);
                }
            }
            Effect::SetTicking(on) => self.ticking.store(on, Ordering::Relaxed),
            Effect::Load { session, path } => self.spawn_load(app, session, path),
            Effect::StartRetrain(req) => {
                if let Err(e) = self.spawn_retrain(req) {
                    return app.update(Event::Job(JobEvent::Finished {
                        id: JobId(0),
                        name: "retrain".into(),
                        elapsed: Duration::ZERO,
                        outcome: Err(JobError::Failed(format!("cannot start a job thread: {e}"))),
                    }));
                }
            }
            Effect::CreateDataset { dir } => {
                // A folder scan and one small atomic write: quick enough for the UI thread. No job runs
                // without a dataset, so the trainer state is free.
                let r = crate::session::dataset_init::init_folder(&dir);
                if r.is_ok() {
                    match self.trainer.lock() {
                        Ok(mut s) => {
                            s.dataset = Some(dir.clone());
                            s.items = None;
                        }
                        Err(p) => {
                            let mut s = p.into_inner();
                            s.dataset = Some(dir.clone());
                            s.items = None;
                        }
                    }
                }
                return app.update(Event::DatasetCreated(r));
            }
            Effect::RequestFrame(r) => match &self.player {
                Some(p) => {
                    if !p.request(r) {
                        app.video.error = Some("the video thread has stopped".into());
                    }
                }
                None => app.video.error = Some("the video thread could not start".into()),
            },
            Effect::CancelJob => {
                if let Some(j) = &self.job {
                    j.cancel();
                }
            }
            Effect::ScheduleRetrain { edits, delay } => {
                let tx = self.tx.clone();
                let spawned =
                    thread::Builder::new()
                        .name("retrain-timer".into())
                        .spawn(move || {
                            thread::sleep(delay);
                            let _ = tx.send(Msg::App(Event::RetrainDue { edits }));
                        });
                if let Err(e) = spawned {
                    return app.update(Event::BackgroundError(format!(
                        "cannot start the retrain timer: {e}"
                    )));
                }
            }
            Effect::Journal { session, op } => {
                if let Some(ws) = self.workspaces.get_mut(&session) {
                    let r = match op {
                        JournalOp::Edit { edit } => ws.apply(edit),
                        JournalOp::Undo => ws.undo().map(|_| ()),
                        JournalOp::Redo => ws.redo().map(|_| ()),
                    };
                    if let Err(e) = r {
                        return app
                            .update(Event::BackgroundError(format!("annotation store: {e}")));
                    }
                }
            }
            Effect::Save {
                session,
                generation,
                now,
            } => match (self.workspaces.get_mut(&session), &self.saver) {
                (Some(ws), Some(saver)) => {
                    let job = ws.save_job();
                    let request = SaveRequest {
                        session,
                        generation,
                        job,
                        now,
                    };
                    if saver.send(request).is_err() {
                        return app.update(Event::Saved {
                            session,
                            generation,
                            result: Err(
                                "the saver thread stopped; the journal still holds every edit"
                                    .into(),
                            ),
                        });
                    }
                }
                // Nothing to store (a session without a workspace): nothing is lost either.
                _ => {
                    return app.update(Event::Saved {
                        session,
                        generation,
                        result: Ok(()),
                    });
                }
            },
        }
        Vec::new()
    }

    /// Run a retrain on a `train::job` thread; the trainer state is locked for the job's duration (the App
    /// starts one job at a time).
    fn spawn_retrain(&mut self, req: RetrainRequest) -> std::io::Result<()> {
        let tx = self.tx.clone();
        let trainer = Arc::clone(&self.trainer);
        let name = match req.kind {
            RetrainKind::LoadSaved => "models",
            RetrainKind::Quick => "quick-retrain",
            RetrainKind::Full => "retrain",
            RetrainKind::HeldOut => "held-out",
            RetrainKind::Assist => "scoring",
        };
        let handle = spawn_job(
            name,
            JobOptions::default(),
            move |ev| {
                let _ = tx.send(Msg::App(Event::Job(ev)));
            },
            move |ctx| {
                let mut state = match trainer.lock() {
                    Ok(s) => s,
                    // A panic in an earlier job: its caches may be half-updated; start afresh.
                    Err(poisoned) => {
                        let mut s = poisoned.into_inner();
                        let (d, a, v) = (s.dataset.clone(), s.annotator.clone(), s.vocab.clone());
                        let g = s.gmr_features.clone();
                        *s = TrainerState::new(d, &a, v);
                        s.gmr_features = g;
                        s
                    }
                };
                run_retrain(&mut state, &req, ctx)
            },
        )?;
        self.job = Some(handle);
        Ok(())
    }

    fn spawn_load(&mut self, app: &App, session: usize, path: PathBuf) {
        let tx = self.tx.clone();
        let loader = self.loader.clone();
        let first = self.first_look.clone();
        let vocab = app.vocab.clone();
        let annotator = app.config.annotator.clone();
        let spawned = thread::Builder::new()
            .name(format!("load-{session}"))
            .spawn(move || {
                let mut last = Instant::now();
                let ptx = tx.clone();
                let mut progress = move |f: f64| {
                    // At most 20 progress messages a second.
                    if last.elapsed() >= Duration::from_millis(50) {
                        last = Instant::now();
                        let _ = ptx.send(Msg::App(Event::LoadProgress {
                            session,
                            fraction: f,
                        }));
                    }
                };
                if let Some(first) = &first {
                    // A first look at a long recording while the rest loads; its errors are the full load's.
                    let look = catch_unwind(AssertUnwindSafe(|| {
                        first(&path).map(|s| load::first_look(&path, &annotator, &vocab, s))
                    }));
                    if let Ok(Some(o)) = look {
                        let _ = tx.send(Msg::App(Event::FirstLook {
                            session,
                            opened: Box::new(o),
                        }));
                    }
                }
                let result = catch_unwind(AssertUnwindSafe(|| {
                    load::open(&path, &annotator, &vocab, &loader, &mut progress)
                }))
                .unwrap_or_else(|_| Err("the loader panicked (see the message above)".to_string()))
                .map(Box::new);
                let _ = tx.send(Msg::App(Event::Loaded { session, result }));
            });
        if let Err(e) = spawned {
            let _ = self.tx.send(Msg::App(Event::Loaded {
                session,
                result: Err(format!("cannot start a loader thread: {e}")),
            }));
        }
    }

    /// Handle one message: runtime bookkeeping first, then the App.
    fn handle(&mut self, app: &mut App, msg: Msg) {
        let event = match msg {
            Msg::SaveDone {
                session,
                generation,
                result,
            } => {
                let result = match (result, self.workspaces.get_mut(&session)) {
                    (Ok(saved), Some(ws)) => ws.finish_save(saved).map_err(|e| e.to_string()),
                    (Ok(_), None) => Ok(()),
                    (Err(e), _) => Err(e),
                };
                Event::Saved {
                    session,
                    generation,
                    result,
                }
            }
            Msg::App(Event::Loaded { session, result }) => {
                let result = result.map(|mut o| {
                    if let Some(ws) = o.workspace.take() {
                        self.workspaces.insert(session, ws);
                    }
                    o
                });
                Event::Loaded { session, result }
            }
            Msg::App(e) => e,
        };
        // A key while playing: bring the cursor to this instant first, so a mark lands where the key was hit.
        if matches!(event, Event::Key(_))
            && app
                .doc()
                .and_then(|d| d.playback.as_ref())
                .is_some_and(|p| p.playing)
        {
            let fx = app.update(Event::Tick(Instant::now()));
            self.effects(app, fx);
        }
        let fx = app.update(event);
        self.effects(app, fx);
    }

    /// Before exit: let queued saves finish, then save whatever they did not cover, on this thread.
    fn shutdown(
        &mut self,
        saver: Option<thread::JoinHandle<()>>,
        rx: &Receiver<Msg>,
        app: &mut App,
    ) -> Vec<String> {
        self.saver = None;
        if let Some(j) = &self.job {
            j.cancel();
        }
        if let Some(h) = saver {
            let _ = h.join();
        }
        while let Ok(m) = rx.try_recv() {
            if let Msg::SaveDone { .. } = m {
                self.handle(app, m);
            }
        }
        let mut errors = Vec::new();
        for ws in self.workspaces.values_mut() {
            if ws.is_dirty()
                && let Err(e) = ws.save()
            {
                errors.push(format!(
                    "{}: {e} (the journal keeps the edits for the next start)",
                    ws.path().display()
                ));
            }
        }
        errors
    }
}

/// Run the TUI until the user quits. The keymap must already be valid: this takes the terminal over.
pub fn run(mut app: App, loader: LoadFn, first_look: Option<FirstLookFn>) -> anyhow::Result<()> {
    let (tx, rx) = mpsc::channel::<Msg>();
    let (save_tx, save_rx) = mpsc::channel();
    let ticking = Arc::new(AtomicBool::new(false));
    let saver = spawn_saver(tx.clone(), save_rx, app.config.save_delay)?;
    spawn_ticker(tx.clone(), ticking.clone())?;

    let mut terminal = ratatui::try_init()?;
    let guard = TerminalGuard;
    install_panic_hook(tx.clone());
    let _ = crossterm::execute!(std::io::stdout(), EnableMouseCapture);
    // The graphics query reads the terminal's answer from stdin: before the input thread starts.
    let picker = crate::tui::video::picker(app.config.graphics);
    let frames_tx = tx.clone();
    let player = crate::video::player::Player::spawn(
        move |img, size| crate::tui::video::render(&picker, img, size),
        move |r| {
            let _ = frames_tx.send(Msg::App(Event::Frame(r)));
        },
    )
    .ok();
    spawn_input(tx.clone());

    let mut state = TrainerState::new(
        app.config.dataset.clone(),
        &app.config.annotator,
        app.vocab.clone(),
    );
    state.gmr_features = app.config.gmr_features.clone();
    let trainer = Arc::new(Mutex::new(state));
    let mut rt = Runtime {
        tx,
        trainer,
        job: None,
        loader,
        first_look,
        ticking,
        saver: Some(save_tx),
        workspaces: HashMap::new(),
        player,
        quit: false,
    };
    let size = terminal.size()?;
    app.update(Event::Resize(size.width, size.height));
    let fx = app.start();
    rt.effects(&mut app, fx);

    let result: anyhow::Result<()> = (|| {
        while !rt.quit {
            if app.dirty {
                terminal.draw(|f| view::draw(f, &app))?;
                app.dirty = false;
            }
            let Ok(msg) = rx.recv() else { break };
            rt.handle(&mut app, msg);
            while !rt.quit {
                let Ok(msg) = rx.try_recv() else { break };
                rt.handle(&mut app, msg);
            }
        }
        Ok(())
    })();
    let errors = rt.shutdown(Some(saver), &rx, &mut app);
    drop(guard);
    for e in &errors {
        eprintln!("error: {e}");
    }
    result?;
    if !errors.is_empty() {
        anyhow::bail!("some annotations could not be saved on exit");
    }
    Ok(())
}
