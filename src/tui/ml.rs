//! Models in the TUI (issue #5): starting and following background retraining, automatic tracks,
//! accepting automatic segments, disagreements, the review panel and the GMR overlay. Part of
//! [`App::update`]: the state lives in [`MlState`]; the work itself is `train::desk::run_retrain`, run
//! on a `train::job` thread started by the runtime from [`Effect::StartRetrain`], whose events come
//! back as [`Event::Job`]. Taps and propagation are `tui::assist`.

use super::app::{App, Doc, Effect, LoadState, Overlay};
use crate::annotate::{Annotation, Edit, FORCE_TRACK, SURGEME_TRACK, Segment, Track, TrackKind};
use crate::keymap::Action;
use crate::pipeline::generative::Reproduction;
use crate::pipeline::labels::{LabelSet, frame_labels};
use crate::pipeline::protocol::{HeldOutScheme, Provenance};
pub use crate::pipeline::review::disagreement_spans;
use crate::pipeline::review::{ReviewConfig, ReviewTrial, format_review_marked, review};
use crate::pipeline::skill::SkillScore;
use crate::session::Skill;
use crate::train::job::{JobError, JobEvent, JobProgress};
use std::collections::HashMap;
use std::time::Duration;

pub use crate::train::desk::{
    RetrainDone, RetrainKind, RetrainRequest, SkillFit, SkillView, TrainerState, run_retrain,
};

/// Suffix of automatic track names (`surgemes (auto)`, `force_states PSM1 (auto)`).
pub const AUTO_SUFFIX: &str = " (auto)";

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
    /// Per task the feature groups its model reads (stored with the model) and how its sessions had them.
    pub features: HashMap<String, Vec<crate::train::store::GroupUse>>,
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
    /// Where `next_unsure` last went: the cursor it left and the rank (least confident = 0) of that
    /// segment; the next press goes one rank up if the cursor is still there.
    pub unsure: Option<(i64, usize)>,
    /// Per open session id: its lattice for taps and propagation (`tui::assist`).
    pub assist: HashMap<String, crate::tui::assist::AssistSession>,
    /// Sessions an `Assist` job was started for since the last retrain (never asked twice: a
    /// session the models cannot score keeps its note).
    pub assist_asked: std::collections::HashSet<String>,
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
    // How held-out tracks are made and what the model reads: inside the first automatic comparison, else
    // above whatever the panel shows.
    let mut held = held_out_lines(app);
    if groups.is_empty() || automatic.is_empty() {
        if !held.is_empty() {
            out.append(&mut held);
            out.push(String::new());
        }
    }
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
            out.extend(held.drain(..).map(|l| format!(" {l}")));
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

/// How the held-out automatic tracks of each task are made, and why: "held out: leave-one-session-out (no
/// surgeons in the manifest)".
pub fn held_out_lines(app: &App) -> Vec<String> {
    let mut out = Vec::new();
    let mut feats: Vec<_> = app.ml.features.iter().collect();
    feats.sort_by(|a, b| a.0.cmp(b.0));
    for (task, groups) in feats {
        let g: Vec<String> = groups.iter().map(|g| g.describe()).collect();
        out.push(format!("model features ({task}): {}", g.join(", ")));
    }
    // This session against the training trials of the model that made its automatic track.
    if let Some(d) = app.doc()
        && let Some(a) = app.ml.assist.get(&d.session.meta.id)
    {
        out.push(match &a.assist.novelty {
            Some(n) => format!(
                "this session ({}): {}{}",
                a.assist.provenance,
                n.describe(),
                if n.far {
                    " — its automatic track may be poor (positions are aligned to the model, other differences are not)"
                } else {
                    ""
                }
            ),
            None => format!(
                "this session ({}): not compared with its model's training trials (fewer than three)",
                a.assist.provenance
            ),
        });
    }
    let mut tasks: Vec<(&String, &(HeldOutScheme, usize))> = app.ml.held_out.iter().collect();
    if tasks.is_empty() {
        return out;
    }
    tasks.sort_by(|a, b| a.0.cmp(b.0));
    let facts: Vec<_> = app.ml.facts.values().collect();
    let named = facts.iter().filter(|f| f.surgeon.is_some()).count();
    let mut surgeons: Vec<&str> = facts.iter().filter_map(|f| f.surgeon.as_deref()).collect();
    surgeons.sort_unstable();
    surgeons.dedup();
    for (task, (scheme, n)) in tasks {
        let why = match scheme {
            HeldOutScheme::LeaveOneUserOut => "no surgeon's trials in its own model".to_string(),
            HeldOutScheme::LeaveOneSessionOut if named == 0 => {
                "no surgeons in manifest".to_string()
            }
            HeldOutScheme::LeaveOneSessionOut if named < facts.len() => format!(
                "{} of {} sessions have no surgeon in the manifest",
                facts.len() - named,
                facts.len()
            ),
            HeldOutScheme::LeaveOneSessionOut => "one surgeon only".to_string(),
            HeldOutScheme::InSample => "fewer than two labelled sessions".to_string(),
        };
        out.push(format!(
            "held out: {} ({why}) — {task}, {n} session{}",
            scheme.name(),
            if *n == 1 { "" } else { "s" }
        ));
    }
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
            Action::CreateDataset => self.create_dataset(fx),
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

    /// The key bound to `action` (in the global or normal keymap), for messages; else its name.
    fn key_for(&self, action: Action) -> String {
        [crate::keymap::Mode::Global, crate::keymap::Mode::Normal]
            .into_iter()
            .flat_map(|m| self.keymap.bindings(m).iter())
            .find(|b| b.action == action)
            .map(|b| b.chord.to_string())
            .unwrap_or_else(|| action.name().to_string())
    }

    /// Ask the runtime to write a manifest for the open folder (when it has none).
    fn create_dataset(&mut self, fx: &mut Vec<Effect>) {
        if let Some(d) = &self.config.dataset {
            let text = format!(
                "{} already has a dataset manifest; {} retrains",
                d.join(crate::session::dataset::MANIFEST_FILE).display(),
                self.key_for(Action::RetrainAll)
            );
            self.info(text);
            return;
        }
        match self.config.folder.clone() {
            Some(dir) => {
                self.info(format!(
                    "writing {} …",
                    dir.join(crate::session::dataset::MANIFEST_FILE).display()
                ));
                fx.push(Effect::CreateDataset { dir });
            }
            None => self.error(
                "no folder to make a dataset of: open a folder of recordings (`surgemark open DIR`)"
                    .to_string(),
            ),
        }
    }

    /// The manifest is written (or not): from now on retraining uses it.
    pub(crate) fn on_dataset_created(
        &mut self,
        r: Result<(crate::session::dataset::Dataset, Vec<String>), String>,
    ) {
        match r {
            Ok((ds, imported)) => {
                let n = ds.manifest.sessions.len();
                let annotated = ds
                    .manifest
                    .sessions
                    .iter()
                    .filter(|e| !e.annotations.is_empty())
                    .count();
                let surgeons = ds
                    .manifest
                    .sessions
                    .iter()
                    .filter(|e| e.surgeon.is_some())
                    .count();
                let held = if surgeons == n {
                    String::new()
                } else {
                    "; no surgeons in the manifest, so held-out tracks leave one session out (`surgemark dataset init DIR --meta FILE.csv --force` adds them)".to_string()
                };
                let files = imported
                    .iter()
                    .filter(|l| l.starts_with("imported "))
                    .count();
                let skipped = imported
                    .iter()
                    .filter(|l| !l.starts_with("imported ") && !l.starts_with("  "))
                    .count();
                let imports = match (files, skipped) {
                    (0, 0) => String::new(),
                    (f, 0) => format!("; imported {f} ELAN / Label Studio file{}", plural(f)),
                    (f, s) => format!(
                        "; imported {f} ELAN / Label Studio file{}, {s} not (`surgemark dataset init` lists why)",
                        plural(f)
                    ),
                };
                let text = format!(
                    "wrote {}: {n} sessions, {annotated} annotated{imports}{held} — {} retrains",
                    ds.root
                        .join(crate::session::dataset::MANIFEST_FILE)
                        .display(),
                    self.key_for(Action::RetrainAll)
                );
                self.config.dataset = Some(ds.root);
                self.info(text);
            }
            Err(e) => self.error(format!("cannot create the dataset: {e}")),
        }
    }

    fn request_retrain(&mut self, kind: RetrainKind, fx: &mut Vec<Effect>) {
        if self.config.dataset.is_none() {
            let text = match &self.config.folder {
                Some(dir) => format!(
                    "no dataset: {} has no manifest.json; {} writes one as `surgemark dataset init` does, then {} retrains",
                    dir.display(),
                    self.key_for(Action::CreateDataset),
                    self.key_for(Action::RetrainAll)
                ),
                None => "no dataset: retraining needs a folder with manifest.json (open a folder of recordings, e.g. `surgemark open sample_sessions`)".to_string(),
            };
            self.error(text);
            return;
        }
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
            .filter(|(id, _)| kind != RetrainKind::Assist || self.wants_assist(id))
            .collect();
        if kind == RetrainKind::Assist {
            self.ml
                .assist_asked
                .extend(manual.iter().map(|(id, _)| id.clone()));
        } else {
            self.ml.assist_asked.clear();
        }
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

    /// Whether session `id` has an automatic track but no lattice, and no `Assist` job was started
    /// for it since the last retrain.
    fn wants_assist(&self, id: &str) -> bool {
        self.ml.auto_tracks.contains_key(id)
            && !self.ml.assist.contains_key(id)
            && !self.ml.assist_asked.contains(id)
    }

    /// Score the loaded sessions that have an automatic track but no lattice (opened after the job
    /// that made the track), when no job runs: taps and propagation then work there too.
    pub(crate) fn request_assist(&mut self, fx: &mut Vec<Effect>) {
        if self.ml.running.is_some() || self.ml.queued.is_some() {
            return;
        }
        let wanted = self.sessions.iter().any(|e| match &e.state {
            LoadState::Ready(d) if d.loading.is_none() => self.wants_assist(&d.session.meta.id),
            _ => false,
        });
        if wanted {
            self.start_job(RetrainKind::Assist, false, fx);
        }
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
                } else {
                    self.request_assist(fx);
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
        for (task, groups) in done.features {
            self.ml.features.insert(task, groups);
        }
        for i in 0..self.sessions.len() {
            self.attach_auto(i);
        }
        self.ml.facts.extend(done.facts);
        let n_assist = done.assist.len();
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
            (None, Some(RetrainKind::Assist)) => format!(
                "scored {} session{} for taps and propagation in {:.2} s",
                n_assist,
                if n_assist == 1 { "" } else { "s" },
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
                    RetrainKind::Assist => "scoring for taps".to_string(),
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

    /// Walk the automatic track's segments from the least confident up: pressed again where the last
    /// press left the cursor, the next in that order; from anywhere else, the least confident of all.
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
        let rank = match self.ml.unsure {
            Some((at, r)) if at == c => (r + 1) % order.len(),
            _ => 0,
        };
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
        let at = self.doc().map_or(t, |d| d.view.cursor);
        self.ml.unsure = Some((at, rank));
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

fn plural(n: usize) -> &'static str {
    if n == 1 { "" } else { "s" }
}
