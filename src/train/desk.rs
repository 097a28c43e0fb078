//! Training at the desk: the body of the TUI's background jobs (retrain, held-out tracks, GMR
//! reproductions, skill models, the lattices for taps and propagation), UI-free. The TUI's runtime
//! runs [`run_retrain`] on a `train::job` thread with a [`RetrainRequest`] snapshot of the open
//! annotations and shows the [`RetrainDone`]; nothing here touches the App.

use crate::annotate::{Annotation, SURGEME_TRACK, Track, TrackKind};
use crate::pipeline::generative::{Reproduction, SurgemeModel};
use crate::pipeline::gesture_skill::GestureSkillScore;
use crate::pipeline::protocol::{HeldOutScheme, Provenance};
use crate::pipeline::skill::{SkillClassifier, SkillScore};
use crate::session::Skill;
use crate::train::evaluate::{HeldOutTracks, held_out_fingerprint, held_out_tracks};
use crate::train::job::{JobContext, JobError};
use crate::train::retrain::{
    self, Report, RetrainMode, RetrainParams, RetrainReport, Retrainer, SavedState, TrainItem,
};
use crate::train::store::{ModelCache, ModelFile, load_model, save_model};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The track taps are kept in: one-nanosecond segments `[t, t + 1)` labelled with the gesture.
pub const TAP_TRACK: &str = "taps";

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
    /// Score the open sessions that have an automatic track but no lattice yet (opened after the
    /// job that made their track) with the models there are, for taps and propagation; fits nothing.
    Assist,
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
    /// Per task the feature groups its model reads and how its training sessions had them.
    pub features: Vec<(String, Vec<crate::train::store::GroupUse>)>,
    /// Per open session id: the recording scored by the model that made its automatic track
    /// (held out where that track is), for taps and propagation in the UI.
    /// Per session id of the dataset: its surgeon and the fraction of it the annotation labels (the
    /// session list's "what to annotate next").
    pub facts: HashMap<String, SessionFacts>,
    /// With the manual surgeme segments of the request (and no taps): the marks its automatic track
    /// stands for as it is.
    pub assist: HashMap<
        String,
        (
            std::sync::Arc<crate::pipeline::assist::SessionAssist>,
            Marks,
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

/// The manual surgeme segments and the taps of a session.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Marks {
    pub manual: Vec<(i64, i64, String)>,
    pub taps: Vec<(i64, String)>,
}

impl Marks {
    pub fn of(annotation: &crate::annotate::Annotation) -> Marks {
        Marks {
            manual: annotation
                .track(SURGEME_TRACK)
                .map(|t| {
                    t.segments
                        .iter()
                        .map(|s| (s.start_ns, s.end_ns, s.label.clone()))
                        .collect()
                })
                .unwrap_or_default(),
            taps: annotation
                .track(TAP_TRACK)
                .map(|t| {
                    t.segments
                        .iter()
                        .map(|s| (s.start_ns, s.label.clone()))
                        .collect()
                })
                .unwrap_or_default(),
        }
    }
}

/// What the session list shows of a dataset session before it is opened.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SessionFacts {
    pub surgeon: Option<String>,
    /// Fraction of the recording the manual surgeme track labels.
    pub labelled: f64,
}

impl SessionFacts {
    pub fn of(i: &crate::train::retrain::TrainItem) -> SessionFacts {
        let labelled = i
            .truth
            .as_ref()
            .and_then(crate::train::retrain::surgeme_track)
            .map_or(0.0, |t| labelled_fraction(t, i.session.time_range()));
        SessionFacts {
            surgeon: i.info.surgeon.clone(),
            labelled,
        }
    }
}

/// Share of `[start, end]` covered by the track's segments.
pub fn labelled_fraction(t: &Track, range: Option<(i64, i64)>) -> f64 {
    let Some((a, b)) = range.filter(|(a, b)| b > a) else {
        return 0.0;
    };
    let covered: i64 = t
        .segments
        .iter()
        .map(|s| (s.end_ns.min(b) - s.start_ns.max(a)).max(0))
        .sum();
    (covered as f64 / (b - a) as f64).clamp(0.0, 1.0)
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
        let loaded =
            crate::session::dataset::load_dataset(&root, None, &mut |i, n| Report::part(ctx, i, n))
                .map_err(|e| match e {
                    crate::session::dataset::LoadDatasetError::Cancelled => JobError::Cancelled,
                    e => JobError::Failed(e.to_string()),
                })?;
        state.items = Some(retrain::LoadedItems::from(loaded).items);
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
        done.facts.insert(i.info.id.clone(), SessionFacts::of(i));
    }
    if req.kind == RetrainKind::HeldOut {
        overlay_held_out(state, &items, true, ctx, &mut done)?;
        session_assists(state, &items, req, &mut done);
        return Ok(Box::new(done));
    }
    if req.kind == RetrainKind::Assist {
        let _ = Report::stage(ctx, "scoring sessions for taps");
        session_assists(state, &items, req, &mut done);
        return Ok(Box::new(done));
    }
    let mode = match req.kind {
        RetrainKind::HeldOut | RetrainKind::Assist => None,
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
        for t in &report.tasks {
            done.notes.extend(t.skipped.iter().cloned());
        }
        done.report = Some(report);
    }
    ctx.check()?;
    done.features = state
        .retrainer
        .models
        .iter()
        .filter(|(_, m)| !m.groups.is_empty())
        .map(|(t, m)| (t.clone(), m.groups.clone()))
        .collect();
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
        let mut base = Marks::of(annotation);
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
        let novelty = match seg.novelty(&frames.data) {
            Ok(n) => n.map(|n| n.named(seg.feature_name(n.column))),
            Err(e) => {
                done.notes.push(format!("{id}: novelty: {e}"));
                None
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
                            novelty,
                        }),
                        base,
                    ),
                );
            }
            Err(e) => done.notes.push(format!("{id}: taps and propagation: {e}")),
        }
    }
}

/// The parameters of the desk's held-out fold models: the retrainer's, with the segmenter's grids
/// fixed to what the task's model chose ([`Segmenter::chosen_params`](crate::pipeline::segmentation::Segmenter::chosen_params)).
pub fn desk_held_out_params(
    params: &retrain::RetrainParams,
    model: Option<&retrain::TrainedTask>,
) -> retrain::RetrainParams {
    let mut p = params.clone();
    if let Some(m) = model
        && let retrain::TaskModel::Segmenter(seg) = &m.model
    {
        p.segmentation = seg.chosen_params();
    }
    p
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
        // The fold models refit the task model's own choices (weight, penalty, ratio) instead of
        // choosing them again by inner cross-validation in every fold: one fit per fold, which is
        // what makes held-out pre-labels cheap enough to follow every finished trial. The fold's
        // sub-states, transitions and classifier never see its held-out surgeon; the few scalars
        // were chosen over all of them (`evaluate` keeps everything nested).
        let params = desk_held_out_params(&state.retrainer.params, state.retrainer.model(&task));
        let fp = held_out_fingerprint(&its, &params);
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
