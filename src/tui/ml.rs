//! Models in the TUI (issue #5): background retraining, automatic tracks, accepting automatic segments,
//! disagreements, the review panel and the GMR overlay. Part of [`App::update`]: the state lives in
//! [`MlState`]; the work runs on a `train::job` thread started by the runtime from
//! [`Effect::StartRetrain`], whose events come back as [`Event::Job`].

use super::app::{App, Doc, Effect, LoadState, Overlay};
use crate::annotate::{Annotation, Edit, FORCE_TRACK, SURGEME_TRACK, Segment, Track, TrackKind};
use crate::keymap::Action;
use crate::pipeline::generative::{Reproduction, SurgemeModel};
use crate::pipeline::gesture_skill::GestureSkillScore;
use crate::pipeline::labels::{LabelSet, frame_labels};
use crate::pipeline::protocol::{HeldOutScheme, Provenance};
pub use crate::pipeline::review::disagreement_spans;
use crate::pipeline::review::{ReviewConfig, ReviewTrial, format_review_marked, review};
use crate::pipeline::skill::{SkillClassifier, SkillScore};
use crate::session::Skill;
use crate::train::evaluate::{HeldOutTracks, held_out_fingerprint, held_out_tracks};
use crate::train::job::{JobContext, JobError, JobEvent, JobProgress};
use crate::train::retrain::{
    self, Report, RetrainMode, RetrainParams, RetrainReport, Retrainer, SavedState, TrainItem,
};
use crate::train::store::{ModelCache, ModelFile, load_model, save_model};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Suffix of automatic track names (`surgemes (auto)`, `force_states PSM1 (auto)`).
pub const AUTO_SUFFIX: &str = " (auto)";

/// What a retrain job does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RetrainKind {
    /// At start: load the dataset and the saved models; retrain what is stale only if asked to.
    LoadSaved,
    Quick,
    Full,
    /// After a retrain: the held-out automatic tracks of the labelled training sessions
    /// (`train::evaluate::held_out_tracks`, leave-one-user-out), for the tasks whose saved ones
    /// are stale or missing.
    HeldOut,
}

/// Everything a retrain job needs from the App (a snapshot: the job never touches the App).
#[derive(Debug, Clone, PartialEq)]
pub struct RetrainRequest {
    pub kind: RetrainKind,
    /// The annotator's current annotation of each open session, by session id.
    pub manual: Vec<(String, Annotation)>,
    /// With `LoadSaved`: retrain stale models at once (auto-retrain on).
    pub retrain_stale: bool,
}

/// The result of a retrain job.
#[derive(Debug, Default)]
pub struct RetrainDone {
    pub kind: Option<RetrainKind>,
    pub report: Option<RetrainReport>,
    /// Automatic tracks per session id, for every session of the dataset with a model.
    pub auto: HashMap<String, Vec<Track>>,
    /// Tasks whose saved model is stale or missing (LoadSaved without retraining).
    pub stale: Vec<String>,
    pub notes: Vec<String>,
    /// GMR reproductions (DTW, no-DTW) by task.
    pub reproductions: HashMap<String, Vec<Reproduction>>,
    /// Skill classifications by task.
    pub skill: HashMap<String, SkillView>,
    /// Where each session's automatic tracks in `auto` come from (held out or in-sample).
    pub provenance: HashMap<String, Provenance>,
    /// Tasks whose held-out tracks are not computed yet: a `HeldOut` job follows.
    pub held_out_stale: Vec<String>,
    /// Per task the held-out scheme in use and how many sessions it covers.
    pub held_out: Vec<(String, HeldOutScheme, usize)>,
    /// Per open session id: the recording scored by the model that made its automatic track
    /// (held out where that track is), for taps and propagation in the UI.
    /// Per session id of the dataset: its surgeon and the fraction of it the annotation labels (the
    /// session list's "what to annotate next").
    pub facts: HashMap<String, crate::tui::assist::SessionFacts>,
    /// With the manual surgeme segments of the request (and no taps): the marks its automatic track
    /// stands for as it is.
    pub assist: HashMap<
        String,
        (
            std::sync::Arc<crate::pipeline::assist::SessionAssist>,
            crate::tui::assist::Marks,
        ),
    >,
}

/// What the skill HMMs of a task (paper 000 §III-D: one categorical HMM per level over FFT
/// symbols, maximum log-likelihood) make of its sessions and of its GMR reproductions.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SkillView {
    /// The feature variant (`SkillParams::variant` name).
    pub features: String,
    /// Trials per level of the classifier that scored the reproductions (all labelled trials of the task).
    pub trained: Vec<(Skill, usize)>,
    /// HMMs per level whose likelihoods are averaged (`SkillParams::n_models`).
    pub hmms_per_level: usize,
    /// Per session id: its level from the metadata and its classification. Leave-one-user-out (the
    /// session's surgeon was not in the training trials) when every trial names its surgeon and
    /// there are at least two; else in-sample (`louo` false).
    pub sessions: HashMap<String, (Skill, SkillScore)>,
    pub louo: bool,
    /// Per reproduction: DTW or not, and its classification.
    pub reproductions: Vec<(bool, SkillScore)>,
    /// The gesture-wise model (`pipeline::gesture_skill`, `surgemark table1`'s default) per
    /// session id: its level and the classification with its evidence; leave-one-user-out when
    /// `gesture_louo`, else in-sample.
    pub gesture: HashMap<String, (Skill, GestureSkillScore)>,
    pub gesture_louo: bool,
    /// The gesture-wise model (fitted on all labelled trials) on each reproduction.
    pub gesture_reproductions: Vec<(bool, GestureSkillScore)>,
}

/// The GMR overlay's mode (cycled by `toggle_overlay`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum OverlayMode {
    #[default]
    Off,
    Dtw,
    NoDtw,
}

/// A job the App started and has not seen finish.
#[derive(Debug, Clone, PartialEq)]
pub struct RunningJob {
    pub kind: RetrainKind,
    pub progress: Option<JobProgress>,
    pub cancel_requested: bool,
}

/// Model state of the TUI.
#[derive(Debug, Default)]
pub struct MlState {
    pub auto_retrain: bool,
    /// Quiet time after the last edit before an automatic quick retrain.
    pub retrain_delay: Duration,
    pub review_open: bool,
    pub overlay: OverlayMode,
    pub running: Option<RunningJob>,
    /// A retrain asked for while one runs: started when it ends.
    pub queued: Option<RetrainKind>,
    /// Annotation changes so far (the debounce compares it).
    pub edits: u64,
    /// Latest automatic tracks per session id.
    pub auto_tracks: HashMap<String, Vec<Track>>,
    /// Where each session's automatic tracks come from (the review marks scores by it).
    pub auto_provenance: HashMap<String, Provenance>,
    /// Per task the held-out scheme of its labelled sessions' automatic tracks and their number.
    pub held_out: HashMap<String, (HeldOutScheme, usize)>,
    /// GMR reproductions by task (both variants when available).
    pub reproductions: HashMap<String, Vec<Reproduction>>,
    /// Skill classifications by task (the last retrain's).
    pub skill: HashMap<String, SkillView>,
    /// The review panel's text (refreshed by `update` while the panel is open).
    pub review: Vec<String>,
    /// First line of the review text shown (review mode's list_up / list_down).
    pub review_scroll: usize,
    /// One line about the last finished job.
    pub last_job: Option<(String, bool)>,
    /// Per open session id: its lattice for taps and propagation (`tui::assist`).
    pub assist: HashMap<String, crate::tui::assist::AssistSession>,
    /// Per session id of the dataset: surgeon and labelled fraction (the last job's).
    pub facts: HashMap<String, crate::tui::assist::SessionFacts>,
}

impl MlState {
    pub fn new() -> Self {
        MlState {
            retrain_delay: Duration::from_millis(1500),
            ..Default::default()
        }
    }
}

/// Is this the name of an automatic track?
pub fn is_auto(t: &Track) -> bool {
    t.read_only && t.name.ends_with(AUTO_SUFFIX)
}

/// The track an automatic track is compared with on this session: the annotator's own track of the same
/// name (if it has segments), else another file's read-only track of that name (the ground truth of a
/// simulated dataset, `simulator:surgemes`). Force-state tracks of PSM1 may be called `force_states`.
pub fn reference_for<'a>(d: &'a Doc, auto: &Track) -> Option<&'a Track> {
    let base = auto.name.strip_suffix(AUTO_SUFFIX)?;
    let mut names = vec![base.to_string()];
    if base == format!("{FORCE_TRACK} PSM1") {
        names.push(FORCE_TRACK.to_string());
    }
    if let Some(t) = d
        .annotation
        .tracks
        .iter()
        .find(|t| names.contains(&t.name) && !t.segments.is_empty())
    {
        return Some(t);
    }
    d.read_only_tracks.iter().find(|t| {
        !is_auto(t)
            && !t.segments.is_empty()
            && t.name
                .split_once(':')
                .is_some_and(|(_, n)| names.iter().any(|x| x == n))
    })
}

/// `(auto track, its reference)` pairs of a session.
pub fn pairs(d: &Doc) -> Vec<(&Track, &Track)> {
    d.read_only_tracks
        .iter()
        .filter(|t| is_auto(t))
        .filter_map(|a| reference_for(d, a).map(|r| (a, r)))
        .collect()
}

/// The pair the disagreement keys and the accept keys use: the one whose reference or automatic track
/// has the kind of the active track (the active one itself when it is a reference), else the first.
fn active_pair(d: &Doc) -> Option<(&Track, &Track)> {
    let ps = pairs(d);
    let active = d
        .annotation
        .tracks
        .get(d.view.active_track)
        .map(|t| (t.name.clone(), t.kind));
    if let Some((name, kind)) = active {
        if let Some(p) = ps.iter().find(|(_, r)| r.name == name) {
            return Some(*p);
        }
        if let Some(p) = ps.iter().find(|(a, _)| a.kind == kind) {
            return Some(*p);
        }
    }
    ps.first().copied()
}

/// The editable track automatic segments of `auto` are accepted into: the annotator's track of the
/// same base name (`surgemes`; `force_states` for PSM1 when there is no per-arm track).
fn manual_target(d: &Doc, auto: &Track) -> Option<String> {
    let base = auto.name.strip_suffix(AUTO_SUFFIX)?;
    let editable = |n: &str| {
        d.annotation
            .tracks
            .iter()
            .any(|t| t.name == n && !t.read_only)
    };
    if editable(base) {
        return Some(base.to_string());
    }
    if base == format!("{FORCE_TRACK} PSM1") && editable(FORCE_TRACK) {
        return Some(FORCE_TRACK.to_string());
    }
    None
}

/// Frames at 10 Hz over a session, for scoring two tracks.
fn review_times(d: &Doc) -> Vec<i64> {
    let step = 100_000_000;
    (0..)
        .map(|k| d.start + k * step)
        .take_while(|t| *t < d.end)
        .collect()
}

/// Build the review text: per comparison (automatic vs manual, another annotator vs this one), the
/// scores of every loaded session, pooled and averaged, per-class F1 and the confusion matrix.
pub fn review_text(app: &App) -> Vec<String> {
    let docs: Vec<&Doc> = app
        .sessions
        .iter()
        .filter_map(|e| match &e.state {
            LoadState::Ready(d) => Some(d.as_ref()),
            _ => None,
        })
        .collect();
    // Comparison name → (reference description, trials with their tracks).
    let mut groups: Vec<ComparisonGroup<'_>> = Vec::new();
    let mut automatic: Vec<String> = Vec::new();
    for d in &docs {
        for (a, r) in pairs(d) {
            // The job's own track (held out), not the one re-decoded around the annotator's edits:
            // agreement with clamped frames would be agreement with the annotator.
            let a = app
                .ml
                .auto_tracks
                .get(&d.session.meta.id)
                .and_then(|ts| ts.iter().find(|t| t.name == a.name))
                .unwrap_or(a);
            let key = format!("automatic {} vs {}", a.name, ref_desc(r));
            if !automatic.contains(&key) {
                automatic.push(key.clone());
            }
            push_group(&mut groups, key, d, r, a);
        }
        // Other annotators' files against this annotator's own tracks.
        for o in d.read_only_tracks.iter().filter(|t| !is_auto(t)) {
            let Some((who, name)) = o.name.split_once(':') else {
                continue;
            };
            if who == "auto" || o.segments.is_empty() {
                continue;
            }
            if let Some(mine) = d
                .annotation
                .tracks
                .iter()
                .find(|t| t.name == name && !t.segments.is_empty())
            {
                let key = format!("{who}'s {name} vs {}'s", app.config.annotator);
                push_group(&mut groups, key, d, mine, o);
            }
        }
    }
    let mut out = skill_lines(app);
    if groups.is_empty() {
        out.push("Nothing to compare yet.".to_string());
        out.push(String::new());
        out.push(
            "Automatic tracks appear after a retrain (r quick, R all); other annotators' files are compared"
                .to_string(),
        );
        out.push("with this annotator's tracks once both have segments.".to_string());
        return out;
    }
    let config = ReviewConfig::default();
    for (key, trials) in groups {
        let labels = LabelSet::from_tracks(trials.iter().flat_map(|(_, r, o)| [*r, *o]));
        let rt: Vec<ReviewTrial> = trials
            .iter()
            .map(|(d, r, o)| {
                let times = review_times(d);
                ReviewTrial {
                    session: d.session.meta.id.clone(),
                    reference: frame_labels(&times, r, &labels),
                    other: frame_labels(&times, o, &labels),
                    rate_hz: 10.0,
                    // `review_times` starts at the session's start.
                    start_s: 0.0,
                }
            })
            .collect();
        let n = rt.len();
        out.push(format!(
            "{key} — {n} loaded session{}",
            if n == 1 { "" } else { "s" }
        ));
        out.push(
            " rows: per session · POOLED: counts summed over sessions · MEAN: per-session average · 10 Hz frames"
                .to_string(),
        );
        // Model predictions say per row whether the model saw the session.
        let marks: Vec<&str> = if automatic.contains(&key) {
            out.extend(provenance_lines(app, &trials));
            trials
                .iter()
                .map(|(d, _, _)| {
                    app.ml
                        .auto_provenance
                        .get(&d.session.meta.id)
                        .map_or("in-sample?", Provenance::word)
                })
                .collect()
        } else {
            Vec::new()
        };
        match review(&rt, &labels, &config) {
            Ok(r) => out.extend(
                format_review_marked("", &r, &marks)
                    .lines()
                    .skip(1)
                    .map(|l| format!(" {l}")),
            ),
            Err(e) => out.push(format!(" {e}")),
        }
        if automatic.contains(&key) {
            out.extend(calibration_lines(&trials, &rt));
        }
        out.push(String::new());
    }
    out.extend(gesture_skill_lines(app));
    out
}

/// Whether the automatic segments' confidences are calibrated: the frame accuracy (10 Hz, against
/// the reference) of the segments in each confidence bin, over the loaded sessions, each row marked
/// as the review rows are (held out or in-sample).
fn calibration_lines(trials: &[(&Doc, &Track, &Track)], rt: &[ReviewTrial]) -> Vec<String> {
    use crate::pipeline::assist::Confident;
    use crate::train::assist::Calibration;
    let mut cal = Calibration::default();
    let mut any = false;
    for ((d, _, auto), t) in trials.iter().zip(rt) {
        if auto.confidence.len() != auto.segments.len() || auto.segments.is_empty() {
            continue;
        }
        any = true;
        let times = review_times(d);
        let segs: Vec<Confident> = auto
            .segments
            .iter()
            .zip(&auto.confidence)
            .filter_map(|(s, &c)| {
                let a = times.partition_point(|&x| x < s.start_ns);
                let b = times.partition_point(|&x| x < s.end_ns);
                let label = t.other.get(a).copied().flatten()?;
                Some(Confident {
                    start: a,
                    end: b,
                    label,
                    confidence: f64::from(c) / 100.0 - 1e-9,
                })
            })
            .collect();
        cal.add(&segs, &t.reference);
    }
    if !any {
        return Vec::new();
    }
    let mut out = vec![
        " confidence calibration (accuracy of the automatic segments per confidence bin):"
            .to_string(),
    ];
    let bins: Vec<String> = cal
        .finish()
        .into_iter()
        .filter(|b| b.hi > 0.0)
        .map(|b| {
            format!(
                "{:.0}–{:.0} %: {}",
                100.0 * b.lo.max(0.0),
                100.0 * b.hi,
                b.accuracy.map_or_else(
                    || "–".to_string(),
                    |a| format!("{:.0} % of {} s", 100.0 * a, b.frames / 10)
                )
            )
        })
        .collect();
    out.push(format!("  {}", bins.join(" · ")));
    out
}

/// The gesture-wise skill model's evidence for the open session and the reproductions
/// (`pipeline::gesture_skill`, `surgemark table1`'s default): per level the decision value, the
/// winner's lead and the features that drove it.
pub fn gesture_skill_lines(app: &App) -> Vec<String> {
    let Some(d) = app.doc() else {
        return Vec::new();
    };
    let Some(task) = super::actions::session_task(&d.session.meta, &app.vocab) else {
        return Vec::new();
    };
    let Some(v) = app.ml.skill.get(&task) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    if let Some((_, s)) = v.gesture.get(&d.session.meta.id) {
        out.push(format!(
            " gesture model (linear SVM on per-gesture features, C by nested LOUO): {} ({})",
            s.predicted.name(),
            if v.gesture_louo {
                "leave-one-user-out"
            } else {
                "in-sample: it is a training trial"
            }
        ));
        out.push(format!("   {}", s.evidence()));
    }
    for (dtw, s) in &v.gesture_reproductions {
        out.push(format!(
            " {} reproduction, gesture model: {}",
            if *dtw { "DTW-GMR" } else { "no-DTW GMR" },
            s.predicted.name()
        ));
        out.push(format!("   {}", s.evidence()));
    }
    out
}

/// ln P(O | λ) per level, on one short line; with a duration term, the totals
/// ln P(O | λ) + ln p(T | level) and a second line with T and its part.
fn skill_lls_text(s: &SkillScore) -> Vec<String> {
    let line = |v: &[(Skill, f64)], signed: bool| -> String {
        v.iter()
            .map(|(l, x)| {
                if signed {
                    format!("{} {x:+.1}", l.name())
                } else {
                    format!("{} {x:.1}", l.name())
                }
            })
            .collect::<Vec<_>>()
            .join("  ")
    };
    if s.duration_log_likelihoods.is_empty() {
        vec![format!(
            "   ln P(O | HMM): {}",
            line(&s.log_likelihoods, false)
        )]
    } else {
        vec![
            format!(
                "   ln P(O | HMM) + ln p(T): {}",
                line(&s.log_likelihoods, false)
            ),
            format!(
                "   of which T = {:.1} s, ln p(T): {}",
                s.duration_s,
                line(&s.duration_log_likelihoods, true)
            ),
        ]
    }
}

/// The current session's skill classification: the session itself and its task's reproductions.
pub fn skill_lines(app: &App) -> Vec<String> {
    let Some(d) = app.doc() else {
        return Vec::new();
    };
    let Some(task) = super::actions::session_task(&d.session.meta, &app.vocab) else {
        return Vec::new();
    };
    let Some(v) = app.ml.skill.get(&task) else {
        return Vec::new();
    };
    let trained: Vec<String> = v
        .trained
        .iter()
        .map(|(l, n)| format!("{} {n}", l.name()))
        .collect();
    let mut out = vec![
        match v.hmms_per_level {
            0 | 1 => format!(
                "skill of {task}: one HMM per level, maximum log-likelihood (paper 000 §III-D)"
            ),
            m => format!(
                "skill of {task}: {m} HMMs per level (mean likelihood), max log-likelihood (paper 000 §III-D)"
            ),
        },
        format!(" features {}; trials {}", v.features, trained.join(", ")),
    ];
    if v.trained.len() == 1 {
        // A documented fallback: HMMs of one level classify everything as that level.
        out.push(format!(
            " one skill level only ({}): every classification below is that level by construction, not evidence",
            v.trained[0].0.name()
        ));
    }
    match v.sessions.get(&d.session.meta.id) {
        Some((level, s)) => {
            let gesture = v
                .gesture
                .get(&d.session.meta.id)
                .map(|(_, g)| {
                    format!(
                        "; gesture model: {} by {:.2} (evidence at the end)",
                        g.predicted.name(),
                        g.margin()
                    )
                })
                .unwrap_or_default();
            out.push(format!(
                " this session, labelled {}: {} ({}){gesture}",
                level.name(),
                s.predicted.name(),
                if v.louo {
                    "leave-one-user-out"
                } else {
                    "in-sample: it is a training trial"
                }
            ));
            out.extend(skill_lls_text(s));
        }
        None => {
            out.push(" this session: no skill level in its metadata, not classified".to_string())
        }
    }
    for (dtw, s) in &v.reproductions {
        out.push(format!(
            " {} reproduction: {}",
            if *dtw { "DTW-GMR" } else { "no-DTW GMR" },
            s.predicted.name()
        ));
        out.extend(skill_lls_text(s));
    }
    out.push(String::new());
    out
}

/// What the `scored` column of an automatic comparison means, and whether held-out tracks are
/// still being computed.
fn provenance_lines(app: &App, trials: &[(&Doc, &Track, &Track)]) -> Vec<String> {
    let mut out = Vec::new();
    let mut seen: Vec<String> = Vec::new();
    for (d, _, _) in trials {
        let id = &d.session.meta.id;
        let text = match app.ml.auto_provenance.get(id) {
            Some(p) => p.describe(),
            None => "in-sample? (where it comes from is unknown)".to_string(),
        };
        let line = format!(" scored {id}: {text}");
        if !seen.contains(&line) {
            seen.push(line.clone());
            out.push(line);
        }
    }
    out.truncate(3);
    if trials.len() > 3 {
        out.push(format!(" … and {} more sessions", trials.len() - 3));
    }
    let running = app
        .ml
        .running
        .as_ref()
        .is_some_and(|j| j.kind == RetrainKind::HeldOut);
    if running {
        out.push(
            " held-out predictions are being computed: in-sample rows are replaced when they finish"
                .to_string(),
        );
    }
    out
}

fn ref_desc(r: &Track) -> String {
    if r.read_only {
        format!("{} (another file)", r.name)
    } else {
        format!("manual {}", r.name)
    }
}

/// One comparison: its name and, per trial, the document, the reference and the other track.
type ComparisonGroup<'a> = (String, Vec<(&'a Doc, &'a Track, &'a Track)>);

fn push_group<'a>(
    groups: &mut Vec<ComparisonGroup<'a>>,
    key: String,
    d: &'a Doc,
    r: &'a Track,
    o: &'a Track,
) {
    match groups.iter_mut().find(|(k, _)| *k == key) {
        Some((_, v)) => v.push((d, r, o)),
        None => groups.push((key, vec![(d, r, o)])),
    }
}

impl App {
    /// Carry out a model action.
    pub(crate) fn ml_action(&mut self, a: Action, fx: &mut Vec<Effect>) {
        match a {
            Action::RetrainAll => self.request_retrain(RetrainKind::Full, fx),
            Action::RetrainQuick => self.request_retrain(RetrainKind::Quick, fx),
            Action::CancelJob => match &mut self.ml.running {
                Some(j) => {
                    j.cancel_requested = true;
                    self.ml.queued = None;
                    fx.push(Effect::CancelJob);
                    self.info("cancelling the training job");
                }
                None => self.info("no training job is running"),
            },
            Action::ToggleAutoRetrain => {
                self.ml.auto_retrain = !self.ml.auto_retrain;
                let text = if self.ml.auto_retrain {
                    format!(
                        "auto retrain on: a quick retrain runs {:.1} s after the last edit",
                        self.ml.retrain_delay.as_secs_f64()
                    )
                } else {
                    "auto retrain off".to_string()
                };
                self.info(text);
            }
            Action::ToggleReview => {
                self.ml.review_open = !self.ml.review_open;
                self.refresh_review();
            }
            Action::ToggleOverlay => {
                self.ml.overlay = match self.ml.overlay {
                    OverlayMode::Off => OverlayMode::Dtw,
                    OverlayMode::Dtw => OverlayMode::NoDtw,
                    OverlayMode::NoDtw => OverlayMode::Off,
                };
                let n = self.refresh_overlays();
                let text = match self.ml.overlay {
                    OverlayMode::Off => "GMR overlay off".to_string(),
                    m if n == 0 => format!(
                        "GMR overlay {}: no reproduction for this session's task and plotted channels yet",
                        if m == OverlayMode::Dtw {
                            "DTW"
                        } else {
                            "no-DTW"
                        }
                    ),
                    m => format!(
                        "GMR overlay {}: mean ±1σ ±2σ on {n} channels",
                        if m == OverlayMode::Dtw {
                            "DTW"
                        } else {
                            "no-DTW"
                        }
                    ),
                };
                self.info(text);
            }
            Action::AcceptSegment | Action::AcceptAll => self.accept(a == Action::AcceptAll, fx),
            Action::NextUnsure => self.jump_unsure(),
            Action::NextDisagreement | Action::PrevDisagreement => {
                self.jump_disagreement(a == Action::NextDisagreement)
            }
            _ => {}
        }
    }

    fn request_retrain(&mut self, kind: RetrainKind, fx: &mut Vec<Effect>) {
        // Held-out predictions of models about to change are not worth waiting for.
        if let Some(j) = &mut self.ml.running
            && j.kind == RetrainKind::HeldOut
            && !j.cancel_requested
        {
            j.cancel_requested = true;
            fx.push(Effect::CancelJob);
        }
        if self.ml.running.is_some() {
            self.ml.queued = Some(match (self.ml.queued, kind) {
                (Some(RetrainKind::Full), _) | (_, RetrainKind::Full) => RetrainKind::Full,
                _ => RetrainKind::Quick,
            });
            self.info("a training job is running; the retrain starts when it ends (K cancels)");
            return;
        }
        self.start_job(kind, false, fx);
    }

    /// Start a retrain job now (the App never runs two at once).
    pub(crate) fn start_job(
        &mut self,
        kind: RetrainKind,
        retrain_stale: bool,
        fx: &mut Vec<Effect>,
    ) {
        let manual: Vec<(String, Annotation)> = self
            .sessions
            .iter()
            .filter_map(|e| match &e.state {
                LoadState::Ready(d) if d.loading.is_none() => {
                    Some((d.session.meta.id.clone(), d.annotation.clone()))
                }
                _ => None,
            })
            .collect();
        self.ml.running = Some(RunningJob {
            kind,
            progress: None,
            cancel_requested: false,
        });
        self.sync_jobs();
        fx.push(Effect::StartRetrain(RetrainRequest {
            kind,
            manual,
            retrain_stale,
        }));
    }

    /// After an annotation change: count it and, with auto retrain on, schedule the debounced retrain.
    pub(crate) fn ml_changed(&mut self, fx: &mut Vec<Effect>) {
        self.ml.edits += 1;
        if let Some(i) = self.current {
            self.propagate(i);
        }
        if self.ml.auto_retrain {
            fx.push(Effect::ScheduleRetrain {
                edits: self.ml.edits,
                delay: self.ml.retrain_delay,
            });
        }
        if self.ml.review_open {
            self.refresh_review();
        }
    }

    /// The debounce timer fired: retrain if no edit came after the one that scheduled it.
    pub(crate) fn on_retrain_due(&mut self, edits: u64, fx: &mut Vec<Effect>) {
        if !self.ml.auto_retrain || edits != self.ml.edits {
            return;
        }
        self.request_retrain(RetrainKind::Quick, fx);
    }

    /// A job event.
    pub(crate) fn on_job(&mut self, ev: JobEvent<Box<RetrainDone>>, fx: &mut Vec<Effect>) {
        self.dirty = true;
        match ev {
            JobEvent::Progress { progress, .. } => {
                if let Some(j) = &mut self.ml.running {
                    j.progress = Some(progress);
                }
            }
            JobEvent::Finished {
                name,
                elapsed,
                outcome,
                ..
            } => {
                let was_held_out = self
                    .ml
                    .running
                    .take()
                    .is_some_and(|j| j.kind == RetrainKind::HeldOut);
                let mut held_out_next = false;
                match outcome {
                    Ok(done) => {
                        held_out_next = !done.held_out_stale.is_empty()
                            && done.kind != Some(RetrainKind::HeldOut);
                        self.apply_done(*done, elapsed);
                    }
                    Err(JobError::Cancelled) => {
                        self.ml.last_job = Some((format!("{name}: cancelled"), false));
                        self.info(if was_held_out {
                            "held-out predictions cancelled; automatic tracks of training sessions stay in-sample"
                        } else {
                            "training cancelled; the previous models stay"
                        });
                    }
                    Err(e) => {
                        let text = format!("{name} failed: {e}");
                        self.ml.last_job = Some((text.clone(), false));
                        self.error(text);
                    }
                }
                // A queued retrain first (its own held-out job follows it), else the held-out
                // predictions of what this retrain changed.
                if let Some(k) = self.ml.queued.take() {
                    self.start_job(k, false, fx);
                } else if held_out_next {
                    self.start_job(RetrainKind::HeldOut, false, fx);
                }
            }
        }
        self.sync_jobs();
    }

    fn apply_done(&mut self, done: RetrainDone, elapsed: Duration) {
        for (task, reps) in done.reproductions {
            self.ml.reproductions.insert(task, reps);
        }
        for (task, v) in done.skill {
            self.ml.skill.insert(task, v);
        }
        for (id, tracks) in done.auto {
            self.ml.auto_tracks.insert(id, tracks);
        }
        for (id, p) in done.provenance {
            self.ml.auto_provenance.insert(id, p);
        }
        for (task, scheme, n) in &done.held_out {
            self.ml.held_out.insert(task.clone(), (*scheme, *n));
        }
        for i in 0..self.sessions.len() {
            self.attach_auto(i);
        }
        self.ml.facts.extend(done.facts);
        for (id, (assist, base)) in done.assist {
            self.ml
                .assist
                .insert(id, crate::tui::assist::AssistSession { assist, base });
        }
        // Sessions with taps or edits since the request get their re-decoded tracks at once.
        for i in 0..self.sessions.len() {
            self.propagate(i);
        }
        let mut text = match (&done.report, done.kind) {
            (_, Some(RetrainKind::HeldOut)) => {
                let parts: Vec<String> = done
                    .held_out
                    .iter()
                    .map(|(task, scheme, n)| format!("{task}: {n} sessions {}", scheme.name()))
                    .collect();
                format!(
                    "held-out automatic tracks ({}) in {:.2} s",
                    if parts.is_empty() {
                        "none".to_string()
                    } else {
                        parts.join(", ")
                    },
                    elapsed.as_secs_f64()
                )
            }
            (Some(r), _) => format!(
                "{}; whole job {:.2} s (with GMR, skill HMMs, automatic tracks)",
                r.summary(),
                elapsed.as_secs_f64()
            ),
            (None, Some(RetrainKind::LoadSaved)) => format!(
                "models loaded from .surgemark/models in {:.2} s",
                elapsed.as_secs_f64()
            ),
            _ => format!("done in {:.2} s", elapsed.as_secs_f64()),
        };
        if !done.stale.is_empty() {
            text.push_str(&format!(
                "; stale or missing: {} — r retrains",
                done.stale.join(", ")
            ));
        }
        for n in done.notes.iter().take(2) {
            text.push_str("; ");
            text.push_str(n);
        }
        self.ml.last_job = Some((text.clone(), true));
        self.info(text);
        self.refresh_review();
        self.refresh_overlays();
    }

    /// Put the latest automatic tracks of session `i` under its manual tracks (replacing older ones).
    pub(crate) fn attach_auto(&mut self, i: usize) {
        let Some(e) = self.sessions.get_mut(i) else {
            return;
        };
        let LoadState::Ready(d) = &mut e.state else {
            return;
        };
        let Some(tracks) = self.ml.auto_tracks.get(&d.session.meta.id) else {
            return;
        };
        d.read_only_tracks.retain(|t| !is_auto(t));
        for (k, t) in tracks.iter().enumerate() {
            d.read_only_tracks.insert(k, t.clone());
        }
    }

    /// The status-bar job line from the running job.
    fn sync_jobs(&mut self) {
        self.jobs.clear();
        if let Some(j) = &self.ml.running {
            let (fraction, detail) = match &j.progress {
                Some(p) => (p.part.map(|(i, n)| i as f64 / n.max(1) as f64), p.summary()),
                None => (None, "starting".to_string()),
            };
            let detail = if j.cancel_requested {
                format!("{detail} · cancelling")
            } else {
                detail
            };
            self.jobs.push(super::app::JobStatus {
                name: match j.kind {
                    RetrainKind::LoadSaved => "models".to_string(),
                    RetrainKind::Quick => "quick retrain".to_string(),
                    RetrainKind::Full => "retrain".to_string(),
                    RetrainKind::HeldOut => "held-out predictions".to_string(),
                },
                fraction,
                detail,
            });
        }
    }

    pub(crate) fn refresh_review(&mut self) {
        if self.ml.review_open {
            self.ml.review = review_text(self);
            self.ml.review_scroll = self
                .ml
                .review_scroll
                .min(self.ml.review.len().saturating_sub(1));
        }
    }

    /// Rebuild the GMR overlays of every loaded session; returns how many channels the current one has.
    pub(crate) fn refresh_overlays(&mut self) -> usize {
        let mode = self.ml.overlay;
        let vocab = self.vocab.clone();
        for e in &mut self.sessions {
            if let LoadState::Ready(d) = &mut e.state {
                d.overlays.retain(|o| !o.name.starts_with("GMR"));
                if mode == OverlayMode::Off {
                    continue;
                }
                let task = super::actions::session_task(&d.session.meta, &vocab);
                let Some(reps) = task.and_then(|t| self.ml.reproductions.get(&t)) else {
                    continue;
                };
                let want_dtw = mode == OverlayMode::Dtw;
                if let Some(r) = reps.iter().find(|r| r.dtw == want_dtw) {
                    let ov = gmr_overlays(d, r);
                    d.overlays.extend(ov);
                }
            }
        }
        self.doc()
            .map(|d| {
                d.overlays
                    .iter()
                    .filter(|o| o.name.starts_with("GMR"))
                    .count()
            })
            .unwrap_or(0)
    }

    fn accept(&mut self, all: bool, fx: &mut Vec<Effect>) {
        let Some(d) = self.doc() else { return };
        let cursor = d.view.cursor;
        // The automatic track of the active track's kind (or the active track itself if automatic).
        let active = d.read_only_tracks.iter().find(|t| {
            is_auto(t)
                && d.annotation
                    .tracks
                    .get(d.view.active_track)
                    .is_some_and(|m| {
                        m.kind == t.kind && manual_target(d, t).as_deref() == Some(&m.name)
                    })
        });
        let auto = active
            .or_else(|| active_pair(d).map(|(a, _)| a))
            .or_else(|| d.read_only_tracks.iter().find(|t| is_auto(t)));
        let Some(auto) = auto else {
            self.error("no automatic track yet: r retrains the models");
            return;
        };
        let Some(target) = manual_target(d, auto) else {
            let msg = format!("no manual track to accept {} into", auto.name);
            self.error(msg);
            return;
        };
        let (edit, msg) = if all {
            let n = auto.segments.len();
            (
                Edit::ReplaceSegments {
                    track: target.clone(),
                    segments: auto.segments.clone(),
                },
                format!("accepted all {n} automatic segments into {target} (u undoes)"),
            )
        } else {
            let Some(i) = auto.segment_at(cursor) else {
                let msg = format!("no automatic segment of {} at the cursor", auto.name);
                self.error(msg);
                return;
            };
            let s: Segment = auto.segments[i].clone();
            let msg = format!(
                "accepted {} {:.3}–{:.3} s into {target} (u undoes)",
                s.label,
                d.rel_s(s.start_ns),
                d.rel_s(s.end_ns)
            );
            (
                Edit::Insert {
                    track: target.clone(),
                    segment: s,
                },
                msg,
            )
        };
        if self.apply_edit(edit, fx) {
            self.info(msg);
        }
    }

    /// Walk the automatic track's segments from the least confident up: from a segment's start, the
    /// next in that order; from anywhere else, the least confident of all.
    fn jump_unsure(&mut self) {
        let Some(d) = self.doc() else { return };
        let track = active_pair(d).map(|(a, _)| a).or_else(|| {
            d.annotation
                .tracks
                .iter()
                .find(|t| is_auto(t) && !t.confidence.is_empty())
        });
        let Some(a) =
            track.filter(|t| t.confidence.len() == t.segments.len() && !t.segments.is_empty())
        else {
            self.error("no automatic track with confidences: r retrains the models");
            return;
        };
        let mut order: Vec<usize> = (0..a.segments.len()).collect();
        order.sort_by_key(|&i| (a.confidence[i], a.segments[i].start_ns));
        let c = d.view.cursor;
        let rank = order
            .iter()
            .position(|&i| a.segments[i].start_ns == c)
            .map_or(0, |r| (r + 1) % order.len());
        let s = &a.segments[order[rank]];
        let msg = format!(
            "least confident {}/{}: {} at {:.2} s, confidence {} % ({})",
            rank + 1,
            order.len(),
            s.label,
            d.rel_s(s.start_ns),
            a.confidence[order[rank]],
            a.name
        );
        let t = s.start_ns;
        self.move_cursor_to(t);
        self.info(msg);
    }

    fn jump_disagreement(&mut self, forward: bool) {
        let Some(d) = self.doc() else { return };
        let Some((a, r)) = active_pair(d) else {
            self.error("no automatic track with a reference to compare: r retrains the models");
            return;
        };
        let spans = disagreement_spans(r, a);
        let c = d.view.cursor;
        let to = if forward {
            spans.iter().find(|s| s.0 > c).map(|s| s.0)
        } else {
            spans.iter().rev().find(|s| s.0 < c).map(|s| s.0)
        };
        let n = spans.len();
        match to {
            Some(t) => {
                let k = spans.iter().position(|s| s.0 == t).unwrap_or(0) + 1;
                let msg = format!("disagreement {k}/{n} of {} with {}", a.name, r.name);
                self.move_cursor_to(t);
                self.info(msg);
            }
            None => {
                let msg = if n == 0 {
                    format!("{} agrees with {} everywhere", a.name, r.name)
                } else {
                    format!(
                        "no {} disagreement ({n} in all)",
                        if forward { "later" } else { "earlier" }
                    )
                };
                self.info(msg);
            }
        }
    }
}

/// GMR overlays of one reproduction on a session: for every reproduction channel the session has, the mean and
/// the ±1σ / ±2σ bands, time-normalised per surgeme — the reproduction's surgeme h (between
/// `boundaries_s[h]` and `boundaries_s[h + 1]`) stretched linearly onto the session segment that
/// `template_align` maps to template slot h of the reference surgeme track. Slots the session does not
/// supply are left out.
pub fn gmr_overlays(d: &Doc, r: &crate::pipeline::generative::Reproduction) -> Vec<Overlay> {
    let Some(track) = d
        .annotation
        .track(SURGEME_TRACK)
        .filter(|t| !t.segments.is_empty())
        .or_else(|| {
            d.read_only_tracks
                .iter()
                .find(|t| !is_auto(t) && t.kind == TrackKind::Surgeme && !t.segments.is_empty())
        })
    else {
        return Vec::new();
    };
    let rows = r.rows_on_track(track);
    if rows.is_empty() {
        return Vec::new();
    }
    let mut out = Vec::new();
    for (ci, name) in r.channels.iter().enumerate() {
        let Some(channel) = find_channel(&d.session, name) else {
            continue;
        };
        if ci >= r.mean.cols() || ci >= r.std.cols() {
            continue;
        }
        let mut o = Overlay {
            name: format!("GMR{} {name}", if r.dtw { "" } else { " no-DTW" }),
            channel,
            t_ns: Vec::with_capacity(rows.len()),
            mean: Vec::with_capacity(rows.len()),
            band1_lo: Vec::new(),
            band1_hi: Vec::new(),
            band2_lo: Vec::new(),
            band2_hi: Vec::new(),
        };
        for &(k, t) in &rows {
            if k >= r.mean.rows() || k >= r.std.rows() {
                continue;
            }
            let m = r.mean.row(k)[ci];
            let s = r.std.row(k)[ci];
            o.t_ns.push(t);
            o.mean.push(m);
            o.band1_lo.push(m - s);
            o.band1_hi.push(m + s);
            o.band2_lo.push(m - 2.0 * s);
            o.band2_hi.push(m + 2.0 * s);
        }
        out.push(o);
    }
    out
}

fn find_channel(s: &crate::session::Session, full: &str) -> Option<crate::session::ChannelRef> {
    for (si, st) in s.streams.iter().enumerate() {
        for (ci, c) in st.channels.iter().enumerate() {
            if st.full_name(c) == full {
                return Some(crate::session::ChannelRef {
                    stream: si,
                    channel: ci,
                });
            }
        }
    }
    None
}

/// The runtime's side of retraining: the dataset's sessions (loaded once) and the [`Retrainer`] with its caches,
/// shared with the job threads.
#[derive(Debug)]
pub struct TrainerState {
    pub dataset: Option<PathBuf>,
    pub annotator: String,
    pub vocab: crate::annotate::vocab::Vocabularies,
    pub retrainer: Retrainer,
    /// Spatial features of the GMR reproductions and the skill HMMs (`open --gmr-features`;
    /// default `features::gmr_groups`). Part of both models' fingerprints.
    pub gmr_features: crate::pipeline::features::GroupList,
    /// The dataset's sessions with their ground truth, loaded by the first job.
    pub items: Option<Vec<TrainItem>>,
    /// Per-surgeme GMR parts of the DTW and the no-DTW generative model.
    pub gmr_cache: [ModelCache<SurgemeModel>; 2],
    /// Fingerprint of the generative models' training data per task, and their reproductions.
    pub reproductions: HashMap<String, (crate::train::Fingerprint, Vec<Reproduction>)>,
    /// Skill classifiers per task with the fingerprint of their trials (sessions and levels: the
    /// annotation plays no part, so edits never refit them; a full retrain does).
    pub skill: HashMap<String, (crate::train::Fingerprint, SkillFit)>,
    /// Held-out automatic tracks per task with their fingerprint
    /// (`train::evaluate::held_out_fingerprint`).
    pub held_out: HashMap<String, (crate::train::Fingerprint, HeldOutTracks)>,
    /// A full retrain ran: the next held-out job refits instead of reading saved files.
    pub held_out_refit: bool,
}

/// The fitted skill models of a task: the classifier on all labelled trials, and the sessions'
/// leave-one-user-out (or in-sample) classifications. Saved as `<task>-tui_skill.json` (not `surgemark train`'s
/// `<task>-skill_hmm.json`, which holds a bare classifier).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct SkillFit {
    pub classifier: SkillClassifier,
    pub channels: Vec<String>,
    pub sessions: HashMap<String, (Skill, SkillScore)>,
    pub louo: bool,
}

impl TrainerState {
    pub fn new(
        dataset: Option<PathBuf>,
        annotator: &str,
        vocab: crate::annotate::vocab::Vocabularies,
    ) -> Self {
        TrainerState {
            retrainer: Retrainer::new(dataset.clone(), RetrainParams::default()),
            dataset,
            annotator: annotator.to_string(),
            vocab,
            gmr_features: crate::pipeline::features::gmr_groups(),
            items: None,
            gmr_cache: [ModelCache::new(), ModelCache::new()],
            reproductions: HashMap::new(),
            skill: HashMap::new(),
            held_out: HashMap::new(),
            held_out_refit: false,
        }
    }
}

/// Fit (or take from the caches) the DTW and no-DTW generative models (paper 000) of every task with a
/// template, on its expert training trials with a manual surgeme track; returns the reproductions by task.
/// A full retrain (`full`) starts from nothing: no cached parts, no saved reproductions. Otherwise a
/// saved `<task>-tui_reproductions.json` (the reproductions only; `surgemark train` writes whole
/// generative models to `<task>-surgeme_gmr.json`) with the same fingerprint is used as it is.
fn fit_reproductions(
    state: &mut TrainerState,
    items: &[TrainItem],
    full: bool,
    ctx: &mut JobContext<Box<RetrainDone>>,
    notes: &mut Vec<String>,
) -> Result<HashMap<String, Vec<Reproduction>>, JobError> {
    use crate::pipeline::generative::{
        AFTER_LABELS, BEFORE_LABELS, GenTrial, GenerativeParams, fit_generative,
    };
    let groups = state.gmr_features.clone();
    if full {
        state.gmr_cache = [ModelCache::new(), ModelCache::new()];
        state.reproductions.clear();
    }
    let mut out = HashMap::new();
    for task in retrain::tasks_of(items) {
        let Some(tpl) = state.vocab.template_for_task(&task) else {
            continue;
        };
        // The whole recording, as `surgemark table1` reproduces it (`Coverage::Whole`): the
        // unlabelled start, lead-in + template + lead-out, the unlabelled end (the skill HMMs
        // score its task part, as they see the trials). The overlay shows the slots this
        // session's surgeme track supplies.
        let template: Vec<String> = std::iter::once(BEFORE_LABELS)
            .chain(tpl.full_sequence())
            .chain(std::iter::once(AFTER_LABELS))
            .map(str::to_string)
            .collect();
        let experts: Vec<&TrainItem> = retrain::train_items(items, &task)
            .into_iter()
            .filter(|i| i.session.meta.skill == Some(crate::session::Skill::Expert))
            .filter(|i| {
                i.truth
                    .as_ref()
                    .and_then(retrain::surgeme_track)
                    .is_some_and(|t| !t.segments.is_empty())
            })
            .collect();
        if experts.is_empty() {
            continue;
        }
        let fp = retrain::fingerprint_items(
            retrain::ModelKind::Segmentation,
            &(
                "generative",
                &template,
                GenerativeParams::default(),
                &groups,
            ),
            &experts,
            TrackKind::Surgeme,
        );
        if let Some((f, reps)) = state.reproductions.get(&task)
            && *f == fp
        {
            out.insert(task.clone(), reps.clone());
            continue;
        }
        let name = format!("{task}-tui_reproductions");
        if !full
            && let Some(root) = &state.dataset
            && let Some(reps) = load_saved::<Vec<Reproduction>>(root, &name, &fp, notes)
        {
            state.reproductions.insert(task.clone(), (fp, reps.clone()));
            out.insert(task, reps);
            continue;
        }
        let _ = Report::stage(ctx, &format!("{task}: surgeme GMR"));
        let mut trials = Vec::new();
        for i in &experts {
            let truth = i.truth.as_ref().expect("filtered above");
            match GenTrial::from_session(&i.session, truth, &groups) {
                Ok(t) => trials.push(t.with_unlabelled_ends()),
                Err(e) => notes.push(format!("{}: {e}", i.info.id)),
            }
        }
        let tpl_refs: Vec<&str> = template.iter().map(String::as_str).collect();
        let mut reps = Vec::new();
        for (k, params) in [
            GenerativeParams::default(),
            GenerativeParams::default().without_dtw(),
        ]
        .into_iter()
        .enumerate()
        {
            let _ = Report::part(ctx, k + 1, 2);
            let cache = &mut state.gmr_cache[k];
            match fit_generative(&trials, &tpl_refs, &params, Some(cache), &mut |p| {
                ctx.fit(p)
            }) {
                Ok(m) => reps.push(m.reproduction),
                Err(crate::pipeline::generative::GenerativeError::Cancelled) => {
                    return Err(JobError::Cancelled);
                }
                Err(e) => notes.push(format!("{task} GMR: {e}")),
            }
        }
        if let Some(root) = &state.dataset {
            let ids = experts.iter().map(|i| i.info.id.clone()).collect();
            let file = ModelFile::new(
                "tui_reproductions",
                fp.clone(),
                &GenerativeParams::default(),
                ids,
                &reps,
            );
            if let Err(e) = save_model(root, &name, &file) {
                notes.push(format!("{task} GMR not saved: {e}"));
            }
        }
        state.reproductions.insert(task.clone(), (fp, reps.clone()));
        out.insert(task, reps);
    }
    Ok(out)
}

/// A saved model of this fingerprint, if there is one; a file that cannot be read is a note.
fn load_saved<M: serde::de::DeserializeOwned>(
    root: &Path,
    name: &str,
    fp: &crate::train::Fingerprint,
    notes: &mut Vec<String>,
) -> Option<M> {
    match load_model::<M>(root, name) {
        Ok(Some(f)) if f.fingerprint == *fp => Some(f.model),
        Ok(_) => None,
        Err(e) => {
            notes.push(format!("{name}: {e}"));
            None
        }
    }
}

/// Fit (or take from the cache) the skill HMMs of every task with labelled kinematic trials, each
/// seen from its first label to its last (`retrain::skill_frames`), and classify its sessions and
/// the task part of its reproductions (paper 000 §III-D; `SkillParams::default()`).
fn fit_skill(
    state: &mut TrainerState,
    items: &[TrainItem],
    reproductions: &HashMap<String, Vec<Reproduction>>,
    full: bool,
    ctx: &mut JobContext<Box<RetrainDone>>,
    notes: &mut Vec<String>,
) -> Result<HashMap<String, SkillView>, JobError> {
    use crate::pipeline::skill::{SkillParams, SkillTrial};
    let params = SkillParams::default();
    let groups = state.gmr_features.clone();
    let features = "default (as `surgemark table1`)".to_string();
    let mut out = HashMap::new();
    for task in retrain::tasks_of(items) {
        let its: Vec<&TrainItem> = items
            .iter()
            .filter(|i| i.task == task && i.session.meta.skill.is_some())
            .collect();
        if its.is_empty() || retrain::is_force_task(&its) {
            continue;
        }
        let mut f = crate::train::store::Fingerprinter::new("skill");
        f.json(&params);
        f.json(&groups);
        for i in &its {
            f.str(&i.info.id).str(&i.session.meta.content_hash);
            f.str(i.session.meta.skill.map(|s| s.name()).unwrap_or(""));
            f.str(i.info.surgeon.as_deref().unwrap_or(""));
            // The HMMs see the annotation's span and its length is the duration term's T: an
            // edit that moves the first or the last boundary changes the fit.
            f.json(&retrain::task_span_ns(i));
        }
        let fp = f.finish();
        let name = format!("{task}-tui_skill");
        let cached = if full {
            None
        } else {
            state
                .skill
                .get(&task)
                .filter(|(f, _)| *f == fp)
                .map(|(_, s)| s.clone())
                .or_else(|| {
                    let root = state.dataset.as_ref()?;
                    load_saved::<SkillFit>(root, &name, &fp, notes)
                })
        };
        let fit = match cached {
            Some(s) => s,
            None => {
                let _ = Report::stage(ctx, &format!("{task}: skill HMMs"));
                let mut trials = Vec::new();
                let mut channels = Vec::new();
                for i in &its {
                    match retrain::skill_frames(i, &groups) {
                        Ok(x) => {
                            channels = x.names.clone();
                            trials.push(SkillTrial {
                                id: i.info.id.clone(),
                                surgeon: i.info.surgeon.clone(),
                                skill: i.session.meta.skill.expect("filtered above"),
                                data: x.data,
                                rate_hz: x.rate_hz,
                                task_s: retrain::task_span_s(i),
                            });
                        }
                        Err(e) => notes.push(format!("{}: skill features: {e}", i.info.id)),
                    }
                }
                if trials.is_empty() {
                    continue;
                }
                let refs: Vec<&SkillTrial> = trials.iter().collect();
                let cancel = |e: crate::pipeline::skill::SkillError| match e {
                    crate::pipeline::skill::SkillError::Cancelled => JobError::Cancelled,
                    e => JobError::Failed(format!("{task} skill HMMs: {e}")),
                };
                let classifier = params
                    .fit(&refs, &channels, &mut |p| ctx.fit(p))
                    .map_err(cancel)?;
                let mut users: Vec<&str> =
                    trials.iter().filter_map(|t| t.surgeon.as_deref()).collect();
                users.sort_unstable();
                users.dedup();
                let louo = trials.iter().all(|t| t.surgeon.is_some()) && users.len() >= 2;
                let mut sessions = HashMap::new();
                if louo {
                    let (_, r) = crate::train::table1::skill_held_out(
                        &trials,
                        &channels,
                        &params,
                        &mut |p| ctx.fit(p),
                    )
                    .map_err(cancel)?;
                    for (id, level, s) in r.trials {
                        sessions.insert(id, (level, s));
                    }
                } else {
                    for t in &trials {
                        if let Ok(s) = classifier.classify_task(&t.id, &t.data, t.rate_hz, t.task_s)
                        {
                            sessions.insert(t.id.clone(), (t.skill, s));
                        }
                    }
                }
                let fit = SkillFit {
                    classifier,
                    channels,
                    sessions,
                    louo,
                };
                if let Some(root) = &state.dataset {
                    let ids = trials.iter().map(|t| t.id.clone()).collect();
                    let file = ModelFile::new("tui_skill", fp.clone(), &params, ids, &fit);
                    if let Err(e) = save_model(root, &name, &file) {
                        notes.push(format!("{task} skill HMMs not saved: {e}"));
                    }
                }
                fit
            }
        };
        state.skill.insert(task.clone(), (fp, fit.clone()));
        let mut view = SkillView {
            features: features.clone(),
            trained: fit
                .classifier
                .levels
                .iter()
                .copied()
                .zip(fit.classifier.n_trials.iter().copied())
                .collect(),
            hmms_per_level: 1 + fit.classifier.more_hmms.first().map_or(0, Vec::len),
            sessions: fit.sessions.clone(),
            louo: fit.louo,
            reproductions: Vec::new(),
            ..SkillView::default()
        };
        gesture_skill_view(
            &its,
            &groups,
            &fit.channels,
            reproductions.get(&task).map(Vec::as_slice).unwrap_or(&[]),
            &mut view,
            notes,
        );
        for r in reproductions.get(&task).into_iter().flatten() {
            if r.channels != fit.channels {
                notes.push(format!(
                    "{task}: the reproduction's channels differ from the skill HMMs'; not classified"
                ));
                continue;
            }
            match fit.classifier.classify_reproduction(r) {
                Ok(s) => view.reproductions.push((r.dtw, s)),
                Err(e) => notes.push(format!("{task} reproduction skill: {e}")),
            }
        }
        out.insert(task, view);
    }
    Ok(out)
}

/// The gesture-wise skill model of a task (`pipeline::gesture_skill`, as `surgemark table1`
/// runs it) into `view`: the sessions leave-one-user-out (C by leave-one-user-out on the other
/// surgeons), the reproductions under the model fitted on all of them. It reads the manual
/// surgeme tracks and costs milliseconds, so it is refitted every time rather than cached with
/// the HMMs (whose fingerprint ignores the annotation).
fn gesture_skill_view(
    its: &[&TrainItem],
    groups: &crate::pipeline::features::GroupList,
    channels: &[String],
    reproductions: &[Reproduction],
    view: &mut SkillView,
    notes: &mut Vec<String>,
) {
    use crate::pipeline::gesture_skill::{GestureSkillParams, GestureTrial, leave_one_user_out};
    let params = GestureSkillParams::default();
    let mut trials = Vec::new();
    for i in its {
        match retrain::gesture_trial(i, groups) {
            Ok(Some((t, names))) if names == channels && !t.segments.is_empty() => trials.push(t),
            Ok(_) => {}
            Err(e) => notes.push(format!("{}: gesture skill features: {e}", i.info.id)),
        }
    }
    let mut users: Vec<&str> = trials.iter().filter_map(|t| t.surgeon.as_deref()).collect();
    users.sort_unstable();
    users.dedup();
    if trials.iter().all(|t| t.surgeon.is_some()) && users.len() >= 2 {
        match leave_one_user_out(&trials, channels, &params) {
            Ok(r) => {
                for (id, _, level, s) in r.trials {
                    view.gesture.insert(id, (level, s));
                }
                view.gesture_louo = true;
            }
            Err(e) => notes.push(format!("gesture-wise skill model, leave-one-user-out: {e}")),
        }
    }
    let refs: Vec<&GestureTrial> = trials.iter().collect();
    let model = match params.fit(&refs, channels) {
        Ok(m) => m,
        Err(e) => {
            notes.push(format!("gesture-wise skill model: {e}"));
            return;
        }
    };
    if !view.gesture_louo {
        for t in &trials {
            if let (Some(level), Ok(s)) = (t.skill, model.classify(t)) {
                view.gesture.insert(t.id.clone(), (level, s));
            }
        }
    }
    for r in reproductions.iter().filter(|r| r.channels == channels) {
        match model.classify(&GestureTrial::from_reproduction(r)) {
            Ok(s) => view.gesture_reproductions.push((r.dtw, s)),
            Err(e) => notes.push(format!("reproduction, gesture-wise skill: {e}")),
        }
    }
}

/// The annotator's annotation of an item: the open session's (from the request), else its file next to the
/// recording when there is one.
fn manual_of(item: &TrainItem, annotator: &str, req: &RetrainRequest) -> Option<Annotation> {
    if let Some((_, a)) = req.manual.iter().find(|(id, _)| *id == item.info.id) {
        return Some(a.clone());
    }
    if item.path.as_os_str().is_empty() {
        return None;
    }
    let p = crate::annotate::store::annotation_path(&item.path, annotator);
    if !p.exists() {
        return None;
    }
    crate::annotate::store::load(&p, &Default::default())
        .ok()
        .map(|l| l.annotation)
}

/// The body of a retrain job (run by the runtime on a `train::job` thread).
pub fn run_retrain(
    state: &mut TrainerState,
    req: &RetrainRequest,
    ctx: &mut JobContext<Box<RetrainDone>>,
) -> Result<Box<RetrainDone>, JobError> {
    let Some(root) = state.dataset.clone() else {
        return Err(JobError::Failed(
            "no dataset: retraining needs a folder with manifest.json (open the dataset folder, e.g. `surgemark open sample_sessions`)"
                .to_string(),
        ));
    };
    if state.items.is_none() {
        let _ = Report::stage(ctx, "loading sessions");
        let loaded = retrain::load_dataset(&root, None, &mut |i, n| Report::part(ctx, i, n))
            .map_err(|e| match e {
                retrain::RetrainError::Cancelled => JobError::Cancelled,
                e => JobError::Failed(e.to_string()),
            })?;
        state.items = Some(loaded.items);
    }
    let base = state.items.as_ref().expect("loaded above");
    // The annotator's edits over the dataset's ground truth.
    let items: Vec<TrainItem> = base
        .iter()
        .map(|i| {
            let mut i = i.clone();
            if let Some(m) = manual_of(&i, &state.annotator, req) {
                i.truth = Some(retrain::with_manual_tracks(i.truth.as_ref(), &m));
            }
            i
        })
        .collect();
    let mut done = RetrainDone {
        kind: Some(req.kind),
        ..Default::default()
    };
    for i in &items {
        done.facts.insert(
            i.info.id.clone(),
            crate::tui::assist::SessionFacts::of(i),
        );
    }
    if req.kind == RetrainKind::HeldOut {
        overlay_held_out(state, &items, true, ctx, &mut done)?;
        session_assists(state, &items, req, &mut done);
        return Ok(Box::new(done));
    }
    let mode = match req.kind {
        RetrainKind::HeldOut => None,
        RetrainKind::Full => Some(RetrainMode::Full),
        RetrainKind::Quick => Some(RetrainMode::Quick),
        RetrainKind::LoadSaved => {
            let _ = Report::stage(ctx, "loading models");
            for (task, s) in state.retrainer.load_saved(&items) {
                match s {
                    SavedState::Fresh => {}
                    SavedState::Error(e) => {
                        done.notes.push(e);
                        done.stale.push(task);
                    }
                    _ => done.stale.push(task),
                }
            }
            (req.retrain_stale && !done.stale.is_empty()).then_some(RetrainMode::Quick)
        }
    };
    if let Some(mode) = mode {
        let report = state
            .retrainer
            .retrain(&items, mode, ctx)
            .map_err(|e| match e {
                retrain::RetrainError::Cancelled => JobError::Cancelled,
                e => JobError::Failed(e.to_string()),
            })?;
        done.stale.clear();
        done.report = Some(report);
    }
    ctx.check()?;
    let mut notes = Vec::new();
    let full = req.kind == RetrainKind::Full;
    done.reproductions = fit_reproductions(state, &items, full, ctx, &mut notes)?;
    done.skill = fit_skill(state, &items, &done.reproductions, full, ctx, &mut notes)?;
    done.notes.extend(notes);
    let _ = Report::stage(ctx, "automatic tracks");
    let n = items.len();
    for (k, i) in items.iter().enumerate() {
        if Report::part(ctx, k + 1, n).is_break() {
            return Err(JobError::Cancelled);
        }
        let Some(m) = state.retrainer.model(&i.task) else {
            continue;
        };
        match retrain::auto_tracks(&m.model, &i.session) {
            Ok(t) => {
                done.auto.insert(i.info.id.clone(), t);
                done.provenance.insert(
                    i.info.id.clone(),
                    Provenance::of_model(&i.info.id, &m.trained_on),
                );
            }
            Err(e) => done.notes.push(format!("{}: {e}", i.info.id)),
        }
    }
    if full {
        state.held_out.clear();
        state.held_out_refit = true;
    }
    overlay_held_out(state, &items, false, ctx, &mut done)?;
    session_assists(state, &items, req, &mut done);
    Ok(Box::new(done))
}

/// Score each open session once with the segmenter that made its automatic track (its fold's model
/// where the track is held out, else the task model) for taps and propagation in the UI.
fn session_assists(
    state: &TrainerState,
    items: &[TrainItem],
    req: &RetrainRequest,
    done: &mut RetrainDone,
) {
    use crate::pipeline::assist::SessionAssist;
    use crate::pipeline::features::{extract, segmentation_groups};
    use crate::train::retrain::TaskModel;
    for (id, annotation) in &req.manual {
        let mut base = crate::tui::assist::Marks::of(annotation);
        base.taps.clear();
        let Some(item) = items.iter().find(|i| i.info.id == *id) else {
            continue;
        };
        let Some(m) = state.retrainer.model(&item.task) else {
            continue;
        };
        let TaskModel::Segmenter(full) = &m.model else {
            continue;
        };
        let held = state.held_out.get(&item.task).and_then(|(_, h)| {
            let s = h.sessions.get(id)?;
            Some((h.models.get(s.model?)?, s.provenance.describe()))
        });
        let (seg, provenance) = match held {
            Some(x) => x,
            None => (
                full.as_ref(),
                Provenance::of_model(id, &m.trained_on).describe(),
            ),
        };
        let frames = match extract(&item.session, &segmentation_groups()) {
            Ok(f) => f,
            Err(e) => {
                done.notes.push(format!("{id}: taps and propagation: {e}"));
                continue;
            }
        };
        match seg.lattice(&frames.data) {
            Ok(lattice) => {
                done.assist.insert(
                    id.clone(),
                    (
                        std::sync::Arc::new(SessionAssist {
                            lattice,
                            labels: seg.labels.clone(),
                            times_ns: frames.times_ns,
                            provenance,
                        }),
                        base,
                    ),
                );
            }
            Err(e) => done.notes.push(format!("{id}: taps and propagation: {e}")),
        }
    }
}

/// Put the held-out automatic tracks of every task with a model over `done.auto` (sessions the
/// task model trained on get the tracks of the fold's model that left their surgeon out). Tracks
/// of an unchanged task come from memory or from `<task>-tui_held_out.json`; with `compute`, the
/// others are fitted (`train::evaluate::held_out_tracks`) and saved, else their tasks go to
/// `done.held_out_stale` for a `HeldOut` job.
fn overlay_held_out(
    state: &mut TrainerState,
    items: &[TrainItem],
    compute: bool,
    ctx: &mut JobContext<Box<RetrainDone>>,
    done: &mut RetrainDone,
) -> Result<(), JobError> {
    let refit = compute && std::mem::take(&mut state.held_out_refit);
    for task in retrain::tasks_of(items) {
        if state.retrainer.model(&task).is_none() {
            continue;
        }
        let its = retrain::train_items(items, &task);
        let fp = held_out_fingerprint(&its, &state.retrainer.params);
        let name = format!("{task}-tui_held_out");
        let mut found = state
            .held_out
            .get(&task)
            .filter(|(f, _)| *f == fp)
            .map(|(_, h)| h.clone());
        if found.is_none()
            && !refit
            && let Some(root) = &state.dataset
        {
            found = load_saved::<HeldOutTracks>(root, &name, &fp, &mut done.notes);
        }
        let h = match found {
            Some(h) => h,
            None if compute => {
                let params = state.retrainer.params.clone();
                let h = held_out_tracks(&task, &its, &params, ctx).map_err(|e| match e {
                    retrain::RetrainError::Cancelled => JobError::Cancelled,
                    e => JobError::Failed(format!("held-out predictions of {task}: {e}")),
                })?;
                if let Some(root) = &state.dataset {
                    let ids = its.iter().map(|i| i.info.id.clone()).collect();
                    let file = ModelFile::new("tui_held_out", fp.clone(), &params, ids, &h);
                    if let Err(e) = save_model(root, &name, &file) {
                        done.notes
                            .push(format!("{task} held-out tracks not saved: {e}"));
                    }
                }
                h
            }
            None => {
                done.held_out_stale.push(task);
                continue;
            }
        };
        for (id, s) in &h.sessions {
            done.auto.insert(id.clone(), s.tracks.clone());
            done.provenance.insert(id.clone(), s.provenance.clone());
        }
        done.held_out
            .push((task.clone(), h.scheme, h.sessions.len()));
        state.held_out.insert(task, (fp, h));
    }
    Ok(())
}

/// Find the dataset folder of the paths given to `surgemark open`: a given folder with `manifest.json`, or
/// the nearest ancestor of a given file or folder that has one.
pub fn find_dataset(paths: &[PathBuf]) -> Option<PathBuf> {
    for p in paths {
        let start: &Path = if p.is_dir() {
            p
        } else {
            p.parent().unwrap_or(p)
        };
        let mut cur = Some(start);
        while let Some(dir) = cur {
            if dir.join("manifest.json").is_file() {
                return Some(dir.to_path_buf());
            }
            cur = dir.parent();
        }
    }
    None
}
