//! The model of the TUI and [`App::update`], the only place where state changes.
//!
//! `update` takes an [`Event`] (a key, a tick, a finished load or save) and returns the [`Effect`]s the runtime
//! must carry out (load a file, append to the journal, save, quit). Nothing here touches the terminal or the
//! file system, so tests drive it with key events through the real keymap and assert on the annotation.

use crate::annotate::journal::JournalOp;
use crate::annotate::vocab::Vocabularies;
use crate::annotate::{Annotation, History, Track, Workspace};
use crate::keymap::{Action, Key, Keymap, Lookup, Mode};
use crate::session::decimate::MinMaxIndex;
use crate::session::{ChannelRef, Session};
use crate::train::job::JobEvent;
use crate::tui::mark::{Marker, Playback};
use crate::tui::ml::{MlState, RetrainDone, RetrainRequest};
use crate::tui::picker::{PickItem, Picker};
use crate::tui::theme::Theme;
use crate::tui::view;
use crossterm::event::{KeyEvent, MouseEvent, MouseEventKind};
use std::path::PathBuf;
use std::time::Instant;

/// Something that happened: input, time, or a background result.
#[derive(Debug)]
pub enum Event {
    Key(KeyEvent),
    Mouse(MouseEvent),
    Resize(u16, u16),
    /// Timer tick while playback runs (the runtime also sends one right before each key while playing, so a mark
    /// is placed where the cursor is at the key press).
    Tick(Instant),
    LoadProgress {
        session: usize,
        fraction: f64,
    },
    Loaded {
        session: usize,
        result: Result<Box<Opened>, String>,
    },
    /// The first minutes of a long recording, to show while the rest loads (`Loaded` follows). Its annotation
    /// is the saved file, read-only: edits wait for `Loaded`.
    FirstLook {
        session: usize,
        opened: Box<Opened>,
    },
    Saved {
        session: usize,
        generation: u64,
        result: Result<(), String>,
    },
    /// A panic or failure on a background thread, shown in the status bar.
    BackgroundError(String),
    /// Progress or the result of a training job.
    Job(JobEvent<Box<RetrainDone>>),
    /// The auto-retrain debounce timer scheduled after edit number `edits` fired.
    RetrainDue {
        edits: u64,
    },
    /// A frame for the video pane (or why it cannot be shown), from the player thread.
    Frame(crate::video::player::FrameReply<crate::tui::video::PaneImage>),
    /// `Effect::CreateDataset` is done: the manifest written for the folder, or why not.
    /// With the lines of the ELAN and Label Studio files imported on the way.
    DatasetCreated(Result<(crate::session::dataset::Dataset, Vec<String>), String>),
}

/// Work for the runtime.
#[derive(Debug, Clone, PartialEq)]
pub enum Effect {
    Quit,
    /// Load a session (and its annotation and journal) on a background thread.
    Load {
        session: usize,
        path: PathBuf,
    },
    /// Apply the same operation to the session's `Workspace`, which appends it to the edit journal (one small
    /// fsync'd line, synchronous in the runtime so the edit is on disk before the next key is handled).
    Journal {
        session: usize,
        op: JournalOp,
    },
    /// Write the annotation file atomically from the workspace, on the saver thread. Autosaves (`now: false`)
    /// are coalesced over the save delay, so a burst of edits is one write (and one backup); the journal holds
    /// them meanwhile. `now` (Ctrl-s) writes at once. `generation` comes back in `Event::Saved`.
    Save {
        session: usize,
        generation: u64,
        now: bool,
    },
    /// The session's work log (active time, keys, edits) goes into its next save.
    RecordWork {
        session: usize,
        work: crate::annotate::WorkLog,
    },
    /// Start or stop the playback timer.
    SetTicking(bool),
    /// Run a retrain job (see `tui::ml`); its events come back as `Event::Job`.
    StartRetrain(RetrainRequest),
    /// Cancel the running training job.
    CancelJob,
    /// Send `Event::RetrainDue { edits }` after `delay` (the auto-retrain debounce).
    ScheduleRetrain {
        edits: u64,
        delay: std::time::Duration,
    },
    /// Decode a frame for the video pane on the player thread; it comes back as `Event::Frame`.
    RequestFrame(crate::video::player::FrameRequest),
    /// Write `dir/manifest.json` for the recordings under `dir` as `dataset init` does
    /// (`session::dataset_init::init_folder`), make it the dataset models train on, and answer with
    /// `Event::DatasetCreated`.
    CreateDataset {
        dir: PathBuf,
    },
}

/// A session as the loader hands it over.
#[derive(Debug)]
pub struct Opened {
    pub session: Session,
    /// Min/max pyramids per stream and channel (`index[stream][channel]`).
    pub index: Vec<Vec<MinMaxIndex>>,
    pub annotation: Annotation,
    /// The undo history (after a crash: the replayed edits, so they can be undone).
    pub history: History,
    /// Edits replayed from the journal after a crash.
    pub restored: usize,
    /// Read-only tracks: other annotators' files, automatic results.
    pub read_only_tracks: Vec<Track>,
    /// Things to tell the user (journal restored, hash mismatch, ...).
    pub notes: Vec<String>,
    /// The annotation file with its journal; the runtime takes it out and keeps it (the App keeps a mirror of
    /// the annotation and history, so `update` does no I/O). `None` in tests and benchmarks: nothing is stored.
    pub workspace: Option<Workspace>,
}

impl Opened {
    /// Index the channels and start an annotation with the default tracks (for tests, the benchmark and the
    /// loader when there is no annotation file yet).
    pub fn new(session: Session, annotator: &str) -> Opened {
        let index = index_session(&session);
        let annotation = default_annotation(&session, annotator);
        Opened {
            session,
            index,
            annotation,
            history: History::new(),
            restored: 0,
            read_only_tracks: Vec::new(),
            notes: Vec::new(),
            workspace: None,
        }
    }
}

/// Build the min/max pyramids of every channel.
pub fn index_session(session: &Session) -> Vec<Vec<MinMaxIndex>> {
    session
        .streams
        .iter()
        .map(|s| {
            s.channels
                .iter()
                .map(|c| MinMaxIndex::build(&c.values))
                .collect()
        })
        .collect()
}

/// The tracks a new annotation of `session` starts with: the manual surgeme track, and the force-state track
/// when the session has force channels.
pub fn default_tracks(session: &Session) -> Vec<Track> {
    crate::annotate::store::new_annotation_tracks(session.has_force())
}

/// A new annotation with [`default_tracks`].
pub fn default_annotation(session: &Session, annotator: &str) -> Annotation {
    let mut a = Annotation::new(&session.meta.id, &session.meta.content_hash, annotator);
    a.tracks = default_tracks(session);
    a
}

/// Extension point for the pipeline: a GMR reproduction (or any model output) drawn over one channel.
#[derive(Debug, Clone, PartialEq)]
pub struct Overlay {
    pub name: String,
    pub channel: ChannelRef,
    pub t_ns: Vec<i64>,
    pub mean: Vec<f64>,
    /// ±1σ band (empty when absent).
    pub band1_lo: Vec<f64>,
    pub band1_hi: Vec<f64>,
    /// ±2σ band (empty when absent).
    pub band2_lo: Vec<f64>,
    pub band2_hi: Vec<f64>,
}

/// Extension point for the pipeline: a background job shown in the status area.
#[derive(Debug, Clone, PartialEq)]
pub struct JobStatus {
    pub name: String,
    /// 0..1 when known.
    pub fraction: Option<f64>,
    pub detail: String,
}

/// One stacked plot: one or more channels overlaid.
#[derive(Debug, Clone, PartialEq)]
pub struct Plot {
    pub title: String,
    pub channels: Vec<ChannelRef>,
}

/// What the user looks at.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewState {
    /// Visible window `[t0, t1)` in ns.
    pub t0: i64,
    pub t1: i64,
    pub cursor: i64,
    pub plots: Vec<Plot>,
    pub focus: usize,
    /// Index of the active (edited) track in `annotation.tracks`.
    pub active_track: usize,
}

/// How far the annotation file is behind the edits.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SaveState {
    /// Bumped by every change (edit, undo, redo).
    pub generation: u64,
    /// Newest generation the store confirmed.
    pub saved: u64,
    pub error: Option<String>,
}

impl SaveState {
    pub fn is_saved(&self) -> bool {
        self.saved >= self.generation
    }
}

/// An open session with its annotation and view.
#[derive(Debug)]
pub struct Doc {
    pub session: Session,
    pub index: Vec<Vec<MinMaxIndex>>,
    pub annotation: Annotation,
    pub history: History,
    pub read_only_tracks: Vec<Track>,
    pub overlays: Vec<Overlay>,
    pub view: ViewState,
    pub save: SaveState,
    /// Template or free marking in progress.
    pub marker: Option<Marker>,
    pub playback: Option<Playback>,
    /// `Some(fraction loaded)` while this is the first look at a long recording (`Event::FirstLook`): its data
    /// ends early and editing waits for the whole recording.
    pub loading: Option<f64>,
    /// Begin mark of a segment being made with segment_begin / segment_end.
    pub begin_mark: Option<i64>,
    /// Label for the next segment made without a label.
    pub next_label: Option<String>,
    /// Tap mode: gesture keys put taps (`tui::assist`) instead of labelling segments.
    pub tap_mode: bool,
    /// When the last key for this session came (its work log counts the gaps).
    pub last_key: Option<std::time::Instant>,
    /// Start and end of the session (end exclusive), ns.
    pub start: i64,
    pub end: i64,
    /// The session's image streams, shared with the player thread.
    pub images: Vec<std::sync::Arc<crate::session::images::ImageStream>>,
}

impl Doc {
    pub fn new(o: Opened) -> Doc {
        let (start, end) = o
            .session
            .time_range()
            .or_else(|| {
                // A recording of cameras only: the frames' span.
                let f = o
                    .session
                    .images
                    .iter()
                    .filter_map(|i| i.frames.first())
                    .map(|f| f.time_ns)
                    .min()?;
                let l = o
                    .session
                    .images
                    .iter()
                    .filter_map(|i| i.frames.last())
                    .map(|f| f.time_ns)
                    .max()?;
                Some((f, l))
            })
            .map(|(a, b)| (a, b + 1))
            .unwrap_or((0, 1_000_000_000));
        let plots = default_plots(&o.session);
        let images = o
            .session
            .images
            .iter()
            .cloned()
            .map(std::sync::Arc::new)
            .collect();
        Doc {
            view: ViewState {
                t0: start,
                t1: end,
                cursor: start,
                plots,
                focus: 0,
                active_track: 0,
            },
            session: o.session,
            index: o.index,
            annotation: o.annotation,
            history: o.history,
            read_only_tracks: o.read_only_tracks,
            overlays: Vec::new(),
            save: SaveState::default(),
            marker: None,
            playback: None,
            loading: None,
            begin_mark: None,
            next_label: None,
            tap_mode: false,
            last_key: None,
            start,
            end,
            images,
        }
    }

    /// A new generation of session `i` (this document) to save, with its work log.
    pub(crate) fn push_save(&mut self, i: usize, now: bool, fx: &mut Vec<Effect>) {
        self.save.generation += 1;
        fx.push(Effect::RecordWork {
            session: i,
            work: self.annotation.work,
        });
        fx.push(Effect::Save {
            session: i,
            generation: self.save.generation,
            now,
        });
    }

    pub fn active_track(&self) -> Option<&Track> {
        self.annotation.tracks.get(self.view.active_track)
    }

    /// Time relative to the session start, in seconds.
    pub fn rel_s(&self, t: i64) -> f64 {
        (t - self.start) as f64 * 1e-9
    }
}

/// Carry the view `v` of a first look over to the whole recording `d`: the time window and cursor (clamped),
/// and the plots when every channel they show exists in `d`.
fn keep_view(d: &mut Doc, v: ViewState) {
    let valid = v.plots.iter().flat_map(|p| &p.channels).all(|c| {
        d.session
            .streams
            .get(c.stream)
            .is_some_and(|s| c.channel < s.channels.len())
    });
    if valid && !v.plots.is_empty() {
        d.view.focus = v.focus.min(v.plots.len() - 1);
        d.view.plots = v.plots;
    }
    if v.t0 < v.t1 && v.t0 >= d.start && v.t1 <= d.end {
        d.view.t0 = v.t0;
        d.view.t1 = v.t1;
    }
    d.view.cursor = v.cursor.clamp(d.start, d.end - 1);
    d.view.active_track = v
        .active_track
        .min(d.annotation.tracks.len().saturating_sub(1));
}

/// Up to three plots from the semantic groups (PSM positions, force, ...), else the first channels
/// (`session::groups::default_panels`, as `surgemark plot` draws them).
pub fn default_plots(s: &Session) -> Vec<Plot> {
    crate::session::groups::default_panels(s, 3)
        .into_iter()
        .map(|(title, channels)| Plot { title, channels })
        .collect()
}

/// Loading state of a session in the list.
#[derive(Debug)]
pub enum LoadState {
    NotLoaded,
    Loading { fraction: f64 },
    Ready(Box<Doc>),
    Failed(String),
}

#[derive(Debug)]
pub struct SessionEntry {
    pub path: PathBuf,
    /// File stem until loaded.
    pub name: String,
    pub state: LoadState,
}

/// The main area.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Panel {
    Sessions,
    Annotate,
    // The pipeline adds `Review` (agreement scores) here.
}

/// What a label picker is for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LabelTarget {
    /// Relabel segment `index` of `track`.
    Relabel { track: String, index: usize },
    /// Complete the segment [start, end) made with begin / end marks.
    Pending { track: String, start: i64, end: i64 },
    /// Remember as the label of the next segment.
    Next,
    /// The out-of-template label for the open marker segment.
    TemplateInsert,
}

#[derive(Debug, Clone, PartialEq)]
pub enum PickerPurpose {
    Label {
        target: LabelTarget,
        labels: Vec<String>,
        free: bool,
    },
    Channels {
        sets: Vec<(String, Vec<ChannelRef>)>,
    },
    /// The image streams of the session, in `Doc::images` order.
    VideoStreams,
}

#[derive(Debug)]
pub enum Popup {
    /// The help listing the bindings of `mode` (the mode it was opened from).
    Help { mode: Mode, scroll: usize },
    Picker {
        picker: Box<Picker>,
        purpose: PickerPurpose,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageKind {
    Info,
    Error,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Message {
    pub text: String,
    pub kind: MessageKind,
}

/// Settings that come from the command line.
#[derive(Debug, Clone)]
pub struct Config {
    pub annotator: String,
    /// Playback marks are placed this long before the key press (human reaction time).
    pub reaction_ns: i64,
    /// Autosaves wait this long for more edits before writing (the journal has every edit meanwhile).
    pub save_delay: std::time::Duration,
    /// The dataset folder (with `manifest.json`) models are trained on and saved to, if any.
    pub dataset: Option<PathBuf>,
    /// The folder of recordings that was opened, where `create_dataset` writes a manifest when
    /// `dataset` is `None`.
    pub folder: Option<PathBuf>,
    /// Retrain stale models at start without asking.
    pub auto_retrain: bool,
    /// Spatial features of the GMR reproductions and the skill HMMs (`open --gmr-features`).
    pub gmr_features: crate::pipeline::features::GroupList,
    /// How the video pane draws (`open --graphics`).
    pub graphics: crate::tui::video::Graphics,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            annotator: "annotator".into(),
            reaction_ns: 250_000_000,
            save_delay: std::time::Duration::from_millis(1000),
            dataset: None,
            folder: None,
            auto_retrain: false,
            gmr_features: crate::pipeline::features::gmr_groups(),
            graphics: crate::tui::video::Graphics::Auto,
        }
    }
}

/// The whole TUI state.
#[derive(Debug)]
pub struct App {
    pub keymap: Keymap,
    pub theme: Theme,
    pub vocab: Vocabularies,
    pub config: Config,
    pub sessions: Vec<SessionEntry>,
    pub current: Option<usize>,
    pub panel: Panel,
    pub popup: Option<Popup>,
    /// Keys of an unfinished chord.
    pub pending: Vec<Key>,
    pub message: Option<Message>,
    /// Terminal size (columns, rows).
    pub size: (u16, u16),
    /// Selection in the session list.
    pub session_selected: usize,
    /// The session list sorted by "most useful to annotate next" (else by name).
    pub sessions_by_suggestion: bool,
    pub jobs: Vec<JobStatus>,
    /// The last tick's time (playback anchors to it).
    pub last_tick: Option<Instant>,
    /// Set when something changed since the last frame; the runtime clears it after drawing.
    pub dirty: bool,
    /// Models: jobs, automatic tracks, review, GMR overlay (`tui::ml`).
    pub ml: MlState,
    /// The video pane (`tui::video`).
    pub video: crate::tui::video::VideoState,
}

impl App {
    pub fn new(
        keymap: Keymap,
        theme: Theme,
        vocab: Vocabularies,
        config: Config,
        paths: Vec<PathBuf>,
    ) -> App {
        let auto_retrain_at_start = config.auto_retrain;
        let sessions: Vec<SessionEntry> = paths
            .into_iter()
            .map(|path| SessionEntry {
                name: path
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                path,
                state: LoadState::NotLoaded,
            })
            .collect();
        App {
            keymap,
            theme,
            vocab,
            config,
            sessions,
            current: None,
            panel: Panel::Sessions,
            popup: None,
            pending: Vec::new(),
            message: None,
            size: (120, 40),
            session_selected: 0,
            sessions_by_suggestion: false,
            jobs: Vec::new(),
            last_tick: None,
            dirty: true,
            ml: MlState {
                auto_retrain: auto_retrain_at_start,
                ..MlState::new()
            },
            video: Default::default(),
        }
    }

    /// The effects to run at start: with one session, open it right away; with a dataset, reload its models.
    pub fn start(&mut self) -> Vec<Effect> {
        let mut fx = Vec::new();
        if self.config.dataset.is_some() {
            let stale = self.config.auto_retrain;
            self.start_job(crate::tui::ml::RetrainKind::LoadSaved, stale, &mut fx);
        }
        fx.extend(self.start_sessions());
        fx
    }

    fn start_sessions(&mut self) -> Vec<Effect> {
        if self.sessions.len() == 1 {
            self.open_session(0)
        } else {
            if self.sessions.is_empty() {
                self.error(
                    "no sessions found: give .mcap files or folders holding them".to_string(),
                );
            }
            Vec::new()
        }
    }

    /// Open session `i`: show it, and load it if it is not loaded.
    pub fn open_session(&mut self, i: usize) -> Vec<Effect> {
        let mut fx = Vec::new();
        if i >= self.sessions.len() {
            return fx;
        }
        self.stop_playback(&mut fx);
        self.current = Some(i);
        self.panel = Panel::Annotate;
        self.dirty = true;
        let e = &mut self.sessions[i];
        if matches!(e.state, LoadState::NotLoaded | LoadState::Failed(_)) {
            e.state = LoadState::Loading { fraction: 0.0 };
            fx.push(Effect::Load {
                session: i,
                path: e.path.clone(),
            });
        }
        fx
    }

    pub fn doc(&self) -> Option<&Doc> {
        match &self.sessions.get(self.current?)?.state {
            LoadState::Ready(d) => Some(d),
            _ => None,
        }
    }

    pub fn doc_mut(&mut self) -> Option<&mut Doc> {
        match &mut self.sessions.get_mut(self.current?)?.state {
            LoadState::Ready(d) => Some(d),
            _ => None,
        }
    }

    /// The keymap mode for the current state.
    pub fn mode(&self) -> Mode {
        match &self.popup {
            Some(Popup::Help { .. }) => return Mode::Help,
            Some(Popup::Picker { .. }) => return Mode::Picker,
            None => {}
        }
        if self.panel == Panel::Sessions {
            return Mode::Sessions;
        }
        if self.ml.review_open && self.doc().is_some() {
            return Mode::Review;
        }
        match self.doc() {
            Some(d) if d.playback.is_some() => Mode::Playback,
            Some(d) if d.marker.as_ref().is_some_and(|m| m.template.is_some()) => Mode::Template,
            _ => Mode::Normal,
        }
    }

    /// Plot columns at the current terminal width.
    pub fn columns(&self) -> usize {
        if self.video_shown() {
            let (_, rest) = crate::tui::video::split(self.main_area());
            return view::plot_columns(rest.width);
        }
        view::plot_columns(self.size.0)
    }

    pub fn info(&mut self, text: impl Into<String>) {
        self.message = Some(Message {
            text: text.into(),
            kind: MessageKind::Info,
        });
    }

    pub fn error(&mut self, text: impl Into<String>) {
        self.message = Some(Message {
            text: text.into(),
            kind: MessageKind::Error,
        });
    }

    /// Handle one event. The only place state changes.
    pub fn update(&mut self, event: Event) -> Vec<Effect> {
        let mut fx = Vec::new();
        match event {
            Event::Key(k) => self.on_key(k, &mut fx),
            Event::Mouse(m) => self.on_mouse(m),
            Event::Resize(w, h) => {
                self.size = (w, h);
                self.dirty = true;
            }
            Event::Tick(now) => self.on_tick(now, &mut fx),
            Event::LoadProgress { session, fraction } => {
                match self.sessions.get_mut(session).map(|e| &mut e.state) {
                    Some(LoadState::Loading { fraction: f }) => *f = fraction,
                    Some(LoadState::Ready(d)) if d.loading.is_some() => d.loading = Some(fraction),
                    _ => return fx,
                }
                self.dirty = true;
            }
            Event::Loaded { session, result } => {
                self.on_loaded(session, result);
                self.request_assist(&mut fx);
            }
            Event::FirstLook { session, opened } => self.on_first_look(session, opened),
            Event::Saved {
                session,
                generation,
                result,
            } => {
                if let Some(SessionEntry {
                    state: LoadState::Ready(d),
                    ..
                }) = self.sessions.get_mut(session)
                {
                    match result {
                        Ok(()) => {
                            d.save.saved = d.save.saved.max(generation);
                            d.save.error = None;
                        }
                        Err(e) => d.save.error = Some(e),
                    }
                    self.dirty = true;
                }
            }
            Event::BackgroundError(e) => self.error(format!("background: {e}")),
            Event::Job(ev) => self.on_job(ev, &mut fx),
            Event::RetrainDue { edits } => self.on_retrain_due(edits, &mut fx),
            Event::DatasetCreated(r) => self.on_dataset_created(r),
            Event::Frame(r) => self.on_frame(r),
        }
        self.want_frame(&mut fx);
        fx
    }

    /// Show the first minutes of a long recording while it loads (only while nothing else is shown).
    fn on_first_look(&mut self, session: usize, opened: Box<Opened>) {
        let Some(entry) = self.sessions.get_mut(session) else {
            return;
        };
        let LoadState::Loading { fraction } = entry.state else {
            return;
        };
        let mut doc = Doc::new(*opened);
        doc.loading = Some(fraction);
        let shown = doc.rel_s(doc.end);
        entry.state = LoadState::Ready(Box::new(doc));
        self.dirty = true;
        if self.current == Some(session) {
            self.info(format!(
                "showing the first {shown:.0} s while the rest loads; editing starts when the whole recording is in"
            ));
        }
    }

    fn on_loaded(&mut self, session: usize, result: Result<Box<Opened>, String>) {
        let Some(entry) = self.sessions.get_mut(session) else {
            return;
        };
        self.dirty = true;
        // The view of a first look carries over (where the user went while the rest loaded).
        let first_view = match &entry.state {
            LoadState::Ready(d) if d.loading.is_some() => Some(d.view.clone()),
            _ => None,
        };
        match result {
            Ok(o) => {
                let notes = o.notes.clone();
                let restored = o.restored;
                entry.name = o.session.meta.id.clone();
                let mut doc = Doc::new(*o);
                if let Some(v) = first_view {
                    keep_view(&mut doc, v);
                }
                if restored > 0 {
                    // The replayed edits are on disk only in the journal until the next save.
                    doc.save.generation = 1;
                }
                entry.state = LoadState::Ready(Box::new(doc));
                self.attach_auto(session);
                self.refresh_overlays();
                self.refresh_review();
                let mut text: Vec<String> = Vec::new();
                if restored > 0 {
                    text.push(format!("restored {restored} edits from the journal (the last session ended without saving)"));
                }
                text.extend(notes);
                if !text.is_empty() && self.current == Some(session) {
                    self.info(text.join("; "));
                }
            }
            Err(e) => {
                let msg = format!("cannot open {}: {e}", entry.path.display());
                entry.state = LoadState::Failed(e);
                self.error(msg);
            }
        }
    }

    fn on_mouse(&mut self, m: MouseEvent) {
        if self.popup.is_some() || self.panel != Panel::Annotate {
            return;
        }
        let cols = self.columns();
        let Some(d) = self.doc_mut() else { return };
        let x = m.column.saturating_sub(view::GUTTER) as usize;
        if (m.column as usize) < view::GUTTER as usize || x >= cols {
            return;
        }
        let span = (d.view.t1 - d.view.t0) as i128;
        let t = d.view.t0 + (span * x as i128 / cols as i128) as i64;
        match m.kind {
            MouseEventKind::Down(_) => d.view.cursor = t,
            MouseEventKind::ScrollUp => zoom(d, t, 0.5, cols),
            MouseEventKind::ScrollDown => zoom(d, t, 2.0, cols),
            _ => return,
        }
        self.dirty = true;
    }

    fn on_key(&mut self, ev: KeyEvent, fx: &mut Vec<Effect>) {
        let Some(key) = Key::from_event(&ev) else {
            return;
        };
        self.dirty = true;
        if self.panel == Panel::Annotate
            && let Some(d) = self.doc_mut()
        {
            let now = std::time::Instant::now();
            let w = &mut d.annotation.work;
            w.keystrokes += 1;
            if let Some(last) = d.last_key {
                let gap = now.duration_since(last).as_millis() as u64;
                if gap <= crate::annotate::WorkLog::IDLE_MS {
                    w.active_ms += gap;
                }
            }
            d.last_key = Some(now);
        }
        let mode = self.mode();
        let mut keys = std::mem::take(&mut self.pending);
        keys.push(key);
        let action = match self.keymap.lookup(mode, &keys) {
            Lookup::Action(a) => a.clone(),
            Lookup::Prefix => {
                self.pending = keys;
                return;
            }
            Lookup::Unbound => {
                if let (Mode::Picker, 1, Some(c)) = (mode, keys.len(), key.text_char()) {
                    if let Some(Popup::Picker { picker, .. }) = &mut self.popup {
                        picker.push_char(c);
                    }
                    return;
                }
                let chord = crate::keymap::Chord(keys).to_string();
                self.error(format!(
                    "{chord} is not bound in {} mode (? lists the keys)",
                    mode.name()
                ));
                return;
            }
        };
        self.message = None;
        self.act(action, fx);
    }

    /// Carry out one action (public so that tests and the pipeline can act without keys).
    pub fn act(&mut self, action: Action, fx: &mut Vec<Effect>) {
        self.dirty = true;
        match action {
            Action::Quit => {
                self.stop_playback(fx);
                // The work log since the last save goes with a last save of each session that has
                // been annotated (looking at a session and quitting writes no file).
                for (i, e) in self.sessions.iter_mut().enumerate() {
                    if let LoadState::Ready(d) = &mut e.state
                        && d.loading.is_none()
                        && d.annotation.work.edits > 0
                    {
                        d.push_save(i, true, fx);
                    }
                }
                fx.push(Effect::Quit);
            }
            Action::ToggleHelp => {
                if matches!(self.popup, Some(Popup::Help { .. })) {
                    self.popup = None;
                } else {
                    let mode = self.mode();
                    self.popup = Some(Popup::Help { mode, scroll: 0 });
                }
            }
            Action::SaveNow => self.save_now(fx),
            Action::ShowSessions => {
                self.stop_playback(fx);
                self.popup = None;
                self.panel = Panel::Sessions;
                if let Some(c) = self.current {
                    self.session_selected = c;
                }
            }
            Action::Cancel => self.cancel(fx),
            Action::ListUp | Action::ListDown | Action::ListAccept | Action::SortSessions => {
                self.list_action(action, fx)
            }
            Action::PickerAcceptOverlay => self.picker_accept(true, fx),
            Action::PickerToggle => {
                if let Some(Popup::Picker { picker, .. }) = &mut self.popup {
                    picker.toggle();
                }
            }
            Action::DeleteChar => {
                if let Some(Popup::Picker { picker, .. }) = &mut self.popup {
                    picker.delete_char();
                }
            }
            Action::ClearQuery => {
                if let Some(Popup::Picker { picker, .. }) = &mut self.popup {
                    picker.clear_query();
                }
            }
            Action::RetrainAll
            | Action::RetrainQuick
            | Action::CancelJob
            | Action::CreateDataset
            | Action::ToggleAutoRetrain
            | Action::ToggleReview => self.ml_action(action, fx),
            Action::ToggleVideo => self.toggle_video(),
            Action::VideoNextStream => self.next_video_stream(),
            Action::OpenVideoPicker => self.open_video_picker(),
            a => {
                if self.doc().is_none() {
                    let loading = self
                        .current
                        .and_then(|c| self.sessions.get(c))
                        .is_some_and(|e| matches!(e.state, LoadState::Loading { .. }));
                    self.error(if loading {
                        "the session is still loading".to_string()
                    } else {
                        "open a session first (S lists them)".to_string()
                    });
                    return;
                }
                self.doc_action(a, fx);
            }
        }
    }

    fn list_action(&mut self, action: Action, fx: &mut Vec<Effect>) {
        match &mut self.popup {
            Some(Popup::Help { scroll, .. }) => match action {
                Action::ListUp => *scroll = scroll.saturating_sub(1),
                Action::ListDown => *scroll += 1,
                _ => self.popup = None,
            },
            Some(Popup::Picker { picker, .. }) => match action {
                Action::ListUp => picker.up(),
                Action::ListDown => picker.down(),
                _ => self.picker_accept(false, fx),
            },
            None if self.panel == Panel::Annotate && self.ml.review_open => match action {
                Action::ListUp => self.ml.review_scroll = self.ml.review_scroll.saturating_sub(1),
                Action::ListDown => {
                    let max = self.ml.review.len().saturating_sub(1);
                    self.ml.review_scroll = (self.ml.review_scroll + 1).min(max);
                }
                _ => {}
            },
            None if self.panel == Panel::Sessions => {
                let n = self.sessions.len();
                let order = self.session_order();
                let pos = order
                    .iter()
                    .position(|&i| i == self.session_selected)
                    .unwrap_or(0);
                match action {
                    Action::ListUp if n > 0 => self.session_selected = order[(pos + n - 1) % n],
                    Action::ListDown if n > 0 => self.session_selected = order[(pos + 1) % n],
                    Action::SortSessions => {
                        self.sessions_by_suggestion = !self.sessions_by_suggestion;
                        if self.sessions_by_suggestion
                            && let Some(&first) = self.session_order().first()
                        {
                            self.session_selected = first;
                        }
                    }
                    Action::ListAccept => {
                        let i = self.session_selected;
                        fx.extend(self.open_session(i));
                    }
                    _ => {}
                }
            }
            None => {}
        }
    }

    fn cancel(&mut self, fx: &mut Vec<Effect>) {
        if self.popup.take().is_some() {
            return;
        }
        if self.panel == Panel::Sessions {
            if self.doc().is_some() {
                self.panel = Panel::Annotate;
            }
            return;
        }
        if self.ml.review_open {
            self.ml.review_open = false;
            return;
        }
        let Some(d) = self.doc_mut() else { return };
        if d.playback.is_some() {
            self.stop_playback(fx);
            self.info("left playback marking");
        } else if d.marker.is_some() {
            d.marker = None;
            self.info("left template mode");
        } else if d.begin_mark.take().is_some() {
            self.info("begin mark dropped");
        } else if d.next_label.take().is_some() {
            self.info("next label cleared");
        }
    }

    /// Stop playback (the marker stays, so template marking continues where it was).
    pub(crate) fn stop_playback(&mut self, fx: &mut Vec<Effect>) {
        if let Some(d) = self.doc_mut()
            && let Some(p) = d.playback.take()
        {
            if p.playing {
                fx.push(Effect::SetTicking(false));
            }
            if d.marker.as_ref().is_some_and(|m| m.template.is_none()) {
                d.marker = None;
            }
        }
    }

    fn save_now(&mut self, fx: &mut Vec<Effect>) {
        let Some(i) = self.current else { return };
        let Some(d) = self.doc_mut() else { return };
        d.push_save(i, true, fx);
        self.info("saving");
    }

    fn on_tick(&mut self, now: Instant, fx: &mut Vec<Effect>) {
        self.last_tick = Some(now);
        let cols = self.columns();
        let Some(d) = self.doc_mut() else { return };
        let Some(p) = &mut d.playback else { return };
        if !p.playing {
            return;
        }
        let t = p.position(now, d.view.cursor);
        if t >= d.end - 1 {
            d.view.cursor = d.end - 1;
            p.pause();
            fx.push(Effect::SetTicking(false));
            self.info("playback reached the end of the session");
        } else {
            d.view.cursor = t;
        }
        let d = self.doc_mut().expect("checked above");
        follow_cursor(d, cols);
        self.dirty = true;
    }

    /// Open the label picker for a target.
    pub(crate) fn open_label_picker(&mut self, target: LabelTarget) {
        let Some(d) = self.doc() else { return };
        let Some(track) = d.active_track() else {
            self.error("there is no track to label: add one with T");
            return;
        };
        let vocab = self.vocab.vocabulary(&track.vocabulary);
        let (labels, items): (Vec<String>, Vec<PickItem>) = match vocab {
            Some(v) => v
                .labels
                .iter()
                .map(|l| {
                    (
                        l.name.clone(),
                        PickItem::new(l.name.clone(), l.display.clone()),
                    )
                })
                .unzip(),
            None => {
                // A free tier: offer the labels it already uses; a new one is typed.
                let mut used: Vec<String> =
                    track.segments.iter().map(|s| s.label.clone()).collect();
                used.sort();
                used.dedup();
                used.iter()
                    .map(|l| (l.clone(), PickItem::new(l.clone(), "")))
                    .unzip()
            }
        };
        let free = vocab.is_none();
        let title = match &target {
            LabelTarget::Relabel { .. } => "relabel segment",
            LabelTarget::Pending { .. } => "label of the new segment",
            LabelTarget::Next => "label of the next segment",
            LabelTarget::TemplateInsert => "out-of-template surgeme",
        };
        let title = if free {
            format!("{title} (type a new label)")
        } else {
            title.to_string()
        };
        self.popup = Some(Popup::Picker {
            picker: Box::new(Picker::new(title, items, false)),
            purpose: PickerPurpose::Label {
                target,
                labels,
                free,
            },
        });
    }

    pub(crate) fn open_channel_picker(&mut self) {
        let Some(d) = self.doc() else { return };
        let s = &d.session;
        let mut sets: Vec<(String, Vec<ChannelRef>)> = Vec::new();
        let mut items = Vec::new();
        for g in &s.groups {
            items.push(PickItem::new(
                g.label(),
                format!("group, {} channels", g.channels.len()),
            ));
            sets.push((g.label(), g.channels.clone()));
        }
        for (si, st) in s.streams.iter().enumerate() {
            for (ci, c) in st.channels.iter().enumerate() {
                let full = st.full_name(c);
                items.push(PickItem::new(full.clone(), ""));
                sets.push((
                    full,
                    vec![ChannelRef {
                        stream: si,
                        channel: ci,
                    }],
                ));
            }
        }
        self.popup = Some(Popup::Picker {
            picker: Box::new(Picker::new(
                "channels (Tab marks several, Enter: new plot, C-o: add to focused plot)",
                items,
                true,
            )),
            purpose: PickerPurpose::Channels { sets },
        });
    }

    fn picker_accept(&mut self, overlay: bool, fx: &mut Vec<Effect>) {
        let Some(Popup::Picker { picker, purpose }) = self.popup.take() else {
            return;
        };
        match purpose {
            PickerPurpose::Channels { sets } => {
                let chosen = picker.chosen();
                let Some(d) = self.doc_mut() else { return };
                if chosen.is_empty() {
                    return;
                }
                let mut channels: Vec<ChannelRef> = Vec::new();
                let mut names = Vec::new();
                for i in chosen {
                    let (name, ch) = &sets[i];
                    names.push(name.clone());
                    for c in ch {
                        if !channels.contains(c) {
                            channels.push(*c);
                        }
                    }
                }
                if overlay && !d.view.plots.is_empty() {
                    let p = &mut d.view.plots[d.view.focus];
                    for c in channels {
                        if !p.channels.contains(&c) {
                            p.channels.push(c);
                        }
                    }
                    p.title = format!("{} + {}", p.title, names.join(", "));
                } else {
                    d.view.plots.push(Plot {
                        title: names.join(", "),
                        channels,
                    });
                    d.view.focus = d.view.plots.len() - 1;
                }
            }
            PickerPurpose::VideoStreams => match picker.selected_item() {
                Some(i) => self.show_video_stream(i),
                None => self.error(format!("no image stream matches {:?}", picker.query)),
            },
            PickerPurpose::Label {
                target,
                labels,
                free,
            } => {
                let label = match picker.selected_item() {
                    Some(i) => labels[i].clone(),
                    None if free && !picker.query.trim().is_empty() => {
                        picker.query.trim().to_string()
                    }
                    None => {
                        self.error(format!("no label matches {:?}", picker.query));
                        return;
                    }
                };
                self.label_chosen(target, label, fx);
            }
        }
    }
}

/// Zoom by `factor` (0.5 = in) keeping time `at` at the same screen position.
pub(crate) fn zoom(d: &mut Doc, at: i64, factor: f64, cols: usize) {
    let span = (d.view.t1 - d.view.t0) as f64;
    // At least one ns per column; at most the whole session.
    let new_span = (span * factor).clamp(cols as f64, (d.end - d.start) as f64);
    let frac = ((at - d.view.t0) as f64 / span).clamp(0.0, 1.0);
    let t0 = at - (new_span * frac) as i64;
    set_window(d, t0, t0 + new_span as i64);
}

/// Set the visible window, clamped into the session.
pub(crate) fn set_window(d: &mut Doc, t0: i64, t1: i64) {
    let span = (t1 - t0).clamp(1, d.end - d.start);
    let t0 = t0.clamp(d.start, d.end - span);
    d.view.t0 = t0;
    d.view.t1 = t0 + span;
}

/// Scroll so that the cursor is visible (by half screens, so the view does not crawl).
pub(crate) fn follow_cursor(d: &mut Doc, _cols: usize) {
    let span = d.view.t1 - d.view.t0;
    let c = d.view.cursor;
    if c < d.view.t0 || c >= d.view.t1 {
        set_window(d, c - span / 2, c - span / 2 + span);
    }
    // Playback runs forward: flip the page before the cursor reaches the edge.
    if d.playback.as_ref().is_some_and(|p| p.playing) && c > d.view.t0 + span / 10 * 9 {
        set_window(d, c - span / 10, c - span / 10 + span);
    }
}
