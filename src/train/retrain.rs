//! Retraining orchestration, free of any UI: the CLI (`surgemark train` / `segment`) and the TUI's
//! retrain job call the same [`Retrainer::retrain`].
//!
//! - Training data: [`TrainItem`]s (a session, its trial metadata and its manual annotation), from a
//!   dataset folder or a JIGSAWS task folder (`session::dataset::load_dataset`); the TUI lays the annotator's own
//!   edits over the dataset's ground truth ([`with_manual_tracks`]).
//! - Per task, one model: force states (paper 001) when the task's annotations have force-state
//!   tracks, else the grammar-HMM segmenter. Each model is fingerprinted (SHA-256 of its training
//!   sessions' content hashes, the annotation tracks it learns from, and its parameters) and saved
//!   as versioned JSON in `<dataset>/.surgemark/models/`.
//! - A quick retrain ([`RetrainMode::Quick`]) skips a task whose fingerprint is unchanged and, for a
//!   changed one, refits only the parts whose training data changed: every sub-state emission of the
//!   segmenter (inner-CV models included) is cached by the content hash of its frames, so moving a
//!   boundary of one G3 segment refits the G3 and the neighbouring gesture's emissions and nothing
//!   else; the force-state GMM is cached by the fingerprint of its data. A full retrain
//!   ([`RetrainMode::Full`]) empties the caches first.
//! - Progress goes through [`Report`] (stage, part h of N, and the core fits' own `Progress` with EM
//!   iteration and log-likelihood); `JobContext` implements it, so a retrain can run as a job.

use crate::annotate::{Annotation, SURGEME_TRACK, Track, TrackKind};
use crate::core::hmm::{HmmError, LabelledHmm, LabelledHmmConfig, StateEmission};
use crate::core::linalg::Matrix;
use crate::core::progress::Progress;
use crate::pipeline::features::{FeatureError, Frames, GroupList, extract, segmentation_groups};
use crate::pipeline::force_states::{
    ArmSeries, ForceStateModel, ForceStateParams, Naming, STATE_NAMES, series_from_session,
};
use crate::pipeline::generative::{GenTrial, GenerativeError};
use crate::pipeline::labels::{LabelSet, segments_from_labels};
use crate::pipeline::protocol::{Role, TrialInfo};
use crate::pipeline::segmentation::{SegTrial, SegmentationParams, Segmenter};
use crate::session::dataset::Split;
use crate::session::{Session, Skill};
use crate::train::job::JobContext;
use crate::train::store::{
    Fingerprint, Fingerprinter, GroupUse, ModelCache, ModelFile, StoreError, load_model, save_model,
};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Where a retrain reports to. Every method returns `Break` to cancel.
pub trait Report {
    /// Enter a stage ("suturing: segmentation").
    fn stage(&mut self, stage: &str) -> ControlFlow<()>;
    /// Part `i` of `n` within the stage (task h of N, fold f of F).
    fn part(&mut self, i: usize, n: usize) -> ControlFlow<()>;
    /// A core fit's report (EM iteration and log-likelihood, ...).
    fn fit(&mut self, p: Progress) -> ControlFlow<()>;
}

impl<T> Report for JobContext<T> {
    fn stage(&mut self, stage: &str) -> ControlFlow<()> {
        JobContext::stage(self, stage.to_string())
    }
    fn part(&mut self, i: usize, n: usize) -> ControlFlow<()> {
        JobContext::part(self, i, n)
    }
    fn fit(&mut self, p: Progress) -> ControlFlow<()> {
        JobContext::fit(self, p)
    }
}

/// A [`Report`] that ignores everything and never cancels.
pub struct Quiet;

impl Report for Quiet {
    fn stage(&mut self, _: &str) -> ControlFlow<()> {
        ControlFlow::Continue(())
    }
    fn part(&mut self, _: usize, _: usize) -> ControlFlow<()> {
        ControlFlow::Continue(())
    }
    fn fit(&mut self, _: Progress) -> ControlFlow<()> {
        ControlFlow::Continue(())
    }
}

/// Errors of loading training data and retraining. Messages name the file or the task.
#[derive(Debug, thiserror::Error)]
pub enum RetrainError {
    #[error("{path}: {message}")]
    Load { path: PathBuf, message: String },
    #[error("no sessions found in {0}")]
    NoSessions(PathBuf),
    #[error("{task}: {message}")]
    Fit { task: String, message: String },
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("cancelled")]
    Cancelled,
}

fn fit_err(task: &str, e: impl std::fmt::Display) -> RetrainError {
    RetrainError::Fit {
        task: task.to_string(),
        message: e.to_string(),
    }
}

/// One training session: what a protocol needs (id, surgeon, split), the task, the recording and
/// its manual annotation.
#[derive(Debug, Clone)]
pub struct TrainItem {
    pub info: TrialInfo,
    pub task: String,
    pub session: Arc<Session>,
    pub truth: Option<Annotation>,
    /// The recording's path (empty for JIGSAWS text trials).
    pub path: PathBuf,
}

/// Training data and what could not be read without stopping.
#[derive(Debug, Default)]
pub struct LoadedItems {
    pub items: Vec<TrainItem>,
    /// Skipped trials, one line each.
    pub notes: Vec<String>,
}

/// The (at most) 5 expert trials with a manual annotation the generative model is trained on
/// (paper 000's Table I protocol): the manifest's training experts, or, when no trial has a
/// split, the first 5 experts by id.
pub fn gmr_experts<'a>(its: &[&'a TrainItem]) -> Vec<&'a TrainItem> {
    let has_truth =
        |i: &&&TrainItem| i.truth.is_some() && i.session.meta.skill == Some(Skill::Expert);
    let mut pool: Vec<&TrainItem> = its
        .iter()
        .filter(has_truth)
        .filter(|i| i.info.role == Some(Role::Train))
        .copied()
        .collect();
    if pool.is_empty() {
        pool = its.iter().filter(has_truth).copied().collect();
        pool.sort_by(|a, b| a.info.id.cmp(&b.info.id));
    }
    pool.truncate(5);
    pool
}

/// Time to completion of a trial, in seconds: the span of its surgeme annotation, from the first
/// label's start to the last label's end (`None` without a surgeme track or labels). Recordings
/// start and end unlabelled for arbitrary lengths (METHODS.md: labels begin up to 239 frames in
/// and end up to 951 frames before the recording does), which is not the surgeon's time.
pub fn task_span_s(item: &TrainItem) -> Option<f64> {
    task_span_ns(item).map(|(a, b)| (b - a) as f64 * 1e-9)
}

/// The surgeme annotation's span on the recording's clock: the first label's start and the
/// last label's end, in ns (`None` without labels or when it is empty).
pub fn task_span_ns(item: &TrainItem) -> Option<(i64, i64)> {
    let track = surgeme_track(item.truth.as_ref()?)?;
    let a = track.segments.iter().map(|s| s.start_ns).min()?;
    let b = track.segments.iter().map(|s| s.end_ns).max()?;
    (b > a).then_some((a, b))
}

/// What the skill HMMs see of a trial: its features `groups` over the task's span
/// ([`task_span_ns`]), or over the whole recording when it has no surgeme labels (or when the
/// span holds fewer than 2 of its frames). The unlabelled start and end are the recorder's time,
/// not the surgeon's: how long someone left the recorder running before and after the task says
/// nothing about skill (METHODS.md: labels start up to 239 frames in and end up to 951 frames
/// before the recording does), and long still tails read as a slower surgeon.
pub fn skill_frames(item: &TrainItem, groups: &GroupList) -> Result<Frames, FeatureError> {
    let frames = extract(&item.session, groups)?;
    Ok(match task_span_ns(item) {
        Some((a, b)) => {
            let task = frames.between(a, b);
            if task.data.rows() >= 2 { task } else { frames }
        }
        None => frames,
    })
}

/// What the gesture-wise skill model sees of a trial: [`skill_frames`] and the surgeme track's
/// segments as rows of those frames, in time order. `None` without a surgeme track (the model
/// needs the gestures).
pub fn gesture_trial(
    item: &TrainItem,
    groups: &GroupList,
) -> Result<Option<(crate::pipeline::gesture_skill::GestureTrial, Vec<String>)>, FeatureError> {
    use crate::pipeline::gesture_skill::{GestureSpan, GestureTrial};
    let Some(track) = item.truth.as_ref().and_then(surgeme_track) else {
        return Ok(None);
    };
    let f = skill_frames(item, groups)?;
    let mut segs: Vec<&crate::annotate::Segment> = track.segments.iter().collect();
    segs.sort_by_key(|s| s.start_ns);
    let segments = segs
        .iter()
        .map(|s| GestureSpan {
            label: s.label.clone(),
            start: f.times_ns.partition_point(|&t| t < s.start_ns),
            end: f.times_ns.partition_point(|&t| t < s.end_ns),
        })
        .filter(|s| s.end > s.start)
        .collect();
    Ok(Some((
        GestureTrial {
            id: item.info.id.clone(),
            surgeon: item.info.surgeon.clone(),
            skill: item.session.meta.skill,
            data: f.data,
            rate_hz: f.rate_hz,
            segments,
        },
        f.names,
    )))
}

/// The generative model's view of trials that have a manual annotation (`gmr_experts`), with
/// the spatial features `groups`; an error names the trial.
pub fn gen_trials(
    items: &[&TrainItem],
    groups: &GroupList,
) -> Result<Vec<GenTrial>, GenerativeError> {
    items
        .iter()
        .map(|i| {
            let truth = i
                .truth
                .as_ref()
                .ok_or_else(|| GenerativeError::NoSurgemeTrack {
                    trial: i.info.id.clone(),
                })?;
            GenTrial::from_session(&i.session, truth, groups).map_err(|e| {
                GenerativeError::TrialFeatures {
                    trial: i.info.id.clone(),
                    source: Box::new(e),
                }
            })
        })
        .collect()
}

impl From<crate::session::dataset::DatasetItem> for TrainItem {
    fn from(i: crate::session::dataset::DatasetItem) -> Self {
        TrainItem {
            info: TrialInfo {
                id: i.id,
                surgeon: i.surgeon,
                role: i.split.map(|s| match s {
                    Split::Train => Role::Train,
                    Split::Evaluation => Role::Evaluation,
                }),
            },
            task: i.task,
            session: i.session,
            truth: i.truth,
            path: i.path,
        }
    }
}

impl From<crate::session::dataset::LoadedDataset> for LoadedItems {
    fn from(d: crate::session::dataset::LoadedDataset) -> Self {
        LoadedItems {
            items: d.items.into_iter().map(TrainItem::from).collect(),
            notes: d.notes,
        }
    }
}

impl From<crate::session::dataset::LoadDatasetError> for RetrainError {
    fn from(e: crate::session::dataset::LoadDatasetError) -> Self {
        use crate::session::dataset::LoadDatasetError as L;
        match e {
            L::Load { path, message } => RetrainError::Load { path, message },
            L::NoSessions(p) => RetrainError::NoSessions(p),
            L::Cancelled => RetrainError::Cancelled,
        }
    }
}

/// Lay an annotator's manual tracks over the ground truth: every editable track of `manual` with
/// at least one segment replaces the ground-truth track of the same name (or is added). Tracks the
/// annotator has not touched keep the dataset's annotation.
pub fn with_manual_tracks(truth: Option<&Annotation>, manual: &Annotation) -> Annotation {
    let mut out = truth.cloned().unwrap_or_else(|| {
        let mut a = manual.clone();
        a.tracks.clear();
        a
    });
    for t in manual
        .tracks
        .iter()
        .filter(|t| !t.read_only && !t.segments.is_empty())
    {
        match out.tracks.iter_mut().find(|o| o.name == t.name) {
            Some(o) => *o = t.clone(),
            None => out.tracks.push(t.clone()),
        }
    }
    out
}

/// The sorted task names of `items`.
pub fn tasks_of(items: &[TrainItem]) -> Vec<String> {
    let mut t: Vec<String> = items.iter().map(|i| i.task.clone()).collect();
    t.sort();
    t.dedup();
    t
}

/// The training sessions of a task: its `train` split when the manifest has one, else all.
pub fn train_items<'a>(items: &'a [TrainItem], task: &str) -> Vec<&'a TrainItem> {
    let its: Vec<&TrainItem> = items.iter().filter(|i| i.task == task).collect();
    if its.iter().any(|i| i.info.role == Some(Role::Train)) {
        its.into_iter()
            .filter(|i| i.info.role == Some(Role::Train))
            .collect()
    } else {
        its
    }
}

/// The manual surgeme track of an annotation (by name, else the first editable surgeme track).
pub fn surgeme_track(a: &Annotation) -> Option<&Track> {
    a.track(SURGEME_TRACK)
        .or(a.track_of_kind(TrackKind::Surgeme))
}

/// Is this a force-state task (some annotation has a non-empty force-state track)?
pub fn is_force_task(items: &[&TrainItem]) -> bool {
    items.iter().any(|i| {
        i.truth.as_ref().is_some_and(|a| {
            a.tracks
                .iter()
                .any(|t| t.kind == TrackKind::ForceState && !t.segments.is_empty())
        })
    })
}

/// What a task's model is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    ForceStates,
    Segmentation,
}

impl ModelKind {
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::ForceStates => "force_states",
            ModelKind::Segmentation => "segmentation",
        }
    }
}

/// A task's fitted model.
#[derive(Debug, Clone)]
pub enum TaskModel {
    ForceStates(Arc<ForceStateModel>),
    Segmenter(Arc<Segmenter>),
}

impl TaskModel {
    pub fn kind(&self) -> ModelKind {
        match self {
            TaskModel::ForceStates(_) => ModelKind::ForceStates,
            TaskModel::Segmenter(_) => ModelKind::Segmentation,
        }
    }
}

/// A task's model with what it was trained on.
#[derive(Debug, Clone)]
pub struct TrainedTask {
    pub task: String,
    pub model: TaskModel,
    pub fingerprint: Fingerprint,
    pub trained_on: Vec<String>,
    /// The feature groups it reads and how its training sessions had them (stored in its model file).
    pub groups: Vec<GroupUse>,
}

/// Parameters of everything a retrain fits (the segmenter: the quick one,
/// [`SegmentationParams::quick`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RetrainParams {
    pub force: ForceStateParams,
    pub segmentation: SegmentationParams,
}

impl Default for RetrainParams {
    fn default() -> Self {
        RetrainParams {
            force: ForceStateParams::default(),
            segmentation: SegmentationParams::quick(),
        }
    }
}

/// Retrain everything, or only what changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RetrainMode {
    /// Empty the caches and refit every task.
    Full,
    /// Skip unchanged tasks; refit only the parts whose training data changed.
    Quick,
}

/// What a retrain did for one task.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskReport {
    pub task: String,
    pub kind: ModelKind,
    /// False when a quick retrain found the fingerprint unchanged and kept the model.
    pub refitted: bool,
    /// Cached parts reused and parts fitted (sub-state emissions of the segmenter, the GMM of the
    /// force-state model).
    pub parts_reused: usize,
    pub parts_fitted: usize,
    pub saved_to: Option<PathBuf>,
    /// One line for humans.
    pub summary: String,
    /// Training sessions left out, one line each naming the session and the feature group it lacks.
    pub skipped: Vec<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RetrainReport {
    pub tasks: Vec<TaskReport>,
    pub elapsed: Duration,
}

impl RetrainReport {
    /// Parts fitted over all tasks (the cache misses).
    pub fn parts_fitted(&self) -> usize {
        self.tasks.iter().map(|t| t.parts_fitted).sum()
    }
    pub fn parts_reused(&self) -> usize {
        self.tasks.iter().map(|t| t.parts_reused).sum()
    }
    /// "3 tasks refitted (41 parts fitted, 12 reused) in 0.35 s".
    pub fn summary(&self) -> String {
        let refit = self.tasks.iter().filter(|t| t.refitted).count();
        format!(
            "{refit} of {} tasks refitted ({} parts fitted, {} reused) in {:.2} s",
            self.tasks.len(),
            self.parts_fitted(),
            self.parts_reused(),
            self.elapsed.as_secs_f64()
        )
    }
}

/// Fingerprint of a task's model: its kind and parameters, and for every training session its id,
/// its content hash and the annotation tracks the model learns from (`track_kind`).
pub fn fingerprint_items(
    kind: ModelKind,
    params: &impl Serialize,
    items: &[&TrainItem],
    track_kind: TrackKind,
) -> Fingerprint {
    let mut f = Fingerprinter::new(kind.name());
    f.json(params);
    for i in items {
        f.str(&i.info.id).str(&i.session.meta.content_hash);
        if let Some(a) = &i.truth {
            for t in a.tracks.iter().filter(|t| t.kind == track_kind) {
                f.str(&t.name);
                for s in &t.segments {
                    f.i64s(&[s.start_ns, s.end_ns]).str(&s.label);
                }
            }
        }
    }
    f.finish()
}

/// Model file name of a task's model.
pub fn model_name(task: &str, kind: ModelKind) -> String {
    format!("{task}-{}", kind.name())
}

/// The force-state series of items (with their manual labels).
pub fn force_series(items: &[&TrainItem]) -> Result<Vec<Vec<ArmSeries>>, RetrainError> {
    items
        .iter()
        .map(|i| {
            series_from_session(&i.session, i.truth.as_ref())
                .map_err(|e| fit_err(&i.task, format!("force features of {}: {e}", i.info.id)))
        })
        .collect()
}

/// The labels of the items' surgeme tracks, sorted as G1 < G2 < … < G10 (name prefix, then number).
pub fn surgeme_labels(items: &[&TrainItem]) -> LabelSet {
    let mut names: Vec<String> = Vec::new();
    for i in items {
        if let Some(t) = i.truth.as_ref().and_then(surgeme_track) {
            for s in &t.segments {
                if !names.contains(&s.label) {
                    names.push(s.label.clone());
                }
            }
        }
    }
    names.sort_by_key(|n| {
        let d: String = n.chars().filter(|c| c.is_ascii_digit()).collect();
        (
            n.chars()
                .take_while(|c| !c.is_ascii_digit())
                .collect::<String>(),
            d.parse::<u64>().unwrap_or(0),
            n.clone(),
        )
    });
    LabelSet::new(names)
}

/// A segmentation trial of an item (features; the manual labels when it has a surgeme track).
pub fn seg_trial(i: &TrainItem, labels: &LabelSet) -> Result<SegTrial, RetrainError> {
    let frames = extract(&i.session, &segmentation_groups()).map_err(|e| {
        fit_err(
            &i.task,
            format!("segmentation features of {}: {e}", i.info.id),
        )
    })?;
    let trial = SegTrial {
        id: i.info.id.clone(),
        surgeon: i.info.surgeon.clone(),
        times_ns: frames.times_ns,
        rate_hz: frames.rate_hz,
        features: frames.data,
        truth: None,
    };
    Ok(match i.truth.as_ref().and_then(surgeme_track) {
        Some(t) if !t.segments.is_empty() => trial.with_track(t, labels),
        _ => trial,
    })
}

/// Which of `items` have every feature group of `groups` (read, or a linear velocity derived from positions,
/// as `features::extract` does), how the kept ones had each group, and one line per item left out naming the
/// session and the first group it lacks.
pub fn usable_items<'a>(
    items: &[&'a TrainItem],
    groups: &GroupList,
) -> (Vec<&'a TrainItem>, Vec<GroupUse>, Vec<String>) {
    let mut kept = Vec::new();
    let mut skipped = Vec::new();
    let mut uses: Vec<GroupUse> = groups
        .iter()
        .map(|&(arm, group)| GroupUse {
            arm,
            group,
            derived: 0,
            sessions: 0,
        })
        .collect();
    'items: for i in items {
        let mut derived = Vec::new();
        for (k, &(arm, group)) in groups.iter().enumerate() {
            if i.session.group(arm, group).is_some() {
                continue;
            }
            if group == crate::session::Group::LinearVelocity
                && crate::session::derive::derived_linear_velocity(&i.session, arm).is_some()
            {
                derived.push(k);
                continue;
            }
            skipped.push(format!(
                "{}: left out of training: it has no {arm} {} (the model reads {}; a channel map names a lab's own topics, docs/datasets.md)",
                i.info.id,
                group.name(),
                groups
                    .iter()
                    .map(|(a, g)| format!("{a} {}", g.name()))
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
            continue 'items;
        }
        for u in &mut uses {
            u.sessions += 1;
        }
        for k in derived {
            uses[k].derived += 1;
        }
        kept.push(*i);
    }
    (kept, uses, skipped)
}

/// Cache key of one sub-state emission: the emission settings (not the emission weight, which
/// only scales scores), the state index (a GMM's seed depends on it) and the frames, bit for bit.
fn emission_key(config: &LabelledHmmConfig, state: usize, xs: &Matrix) -> Fingerprint {
    let mut cfg = serde_json::to_value(config).unwrap_or(serde_json::Value::Null);
    if let Some(o) = cfg.as_object_mut() {
        o.remove("emission_weight");
    }
    let mut f = Fingerprinter::new("labelled-hmm emission");
    f.json(&cfg)
        .u64(state as u64)
        .u64(xs.rows() as u64)
        .u64(xs.cols() as u64)
        .f64s(xs.as_slice());
    f.finish()
}

/// Fits and keeps the models of a dataset; holds the part caches between retrains.
#[derive(Debug)]
pub struct Retrainer {
    /// Models are saved to `<root>/.surgemark/models/` (none when `None`).
    pub root: Option<PathBuf>,
    pub params: RetrainParams,
    /// The current model of each task.
    pub models: BTreeMap<String, TrainedTask>,
    force_cache: ModelCache<ForceStateModel>,
    emission_cache: ModelCache<StateEmission>,
}

/// A saved model's state against the current training data.
#[derive(Debug, Clone)]
pub enum SavedState {
    /// Loaded, fingerprint matches.
    Fresh,
    /// Loaded but trained on other data or parameters: retrain.
    Stale,
    Missing,
    /// Unreadable (message names the file).
    Error(String),
}

impl Retrainer {
    pub fn new(root: Option<PathBuf>, params: RetrainParams) -> Self {
        Retrainer {
            root,
            params,
            models: BTreeMap::new(),
            force_cache: ModelCache::new(),
            emission_cache: ModelCache::new(),
        }
    }

    /// The model of a task, if trained.
    pub fn model(&self, task: &str) -> Option<&TrainedTask> {
        self.models.get(task)
    }

    fn kind_and_fingerprint(&self, its: &[&TrainItem]) -> (ModelKind, Fingerprint) {
        if is_force_task(its) {
            (
                ModelKind::ForceStates,
                fingerprint_items(
                    ModelKind::ForceStates,
                    &self.params.force,
                    its,
                    TrackKind::ForceState,
                ),
            )
        } else {
            (
                ModelKind::Segmentation,
                fingerprint_items(
                    ModelKind::Segmentation,
                    &self.params.segmentation,
                    its,
                    TrackKind::Surgeme,
                ),
            )
        }
    }

    /// Reload the saved models of every task of `items` from `<root>/.surgemark/models/`. Fresh
    /// ones (fingerprint equal to what they would be trained on now) become the current models.
    pub fn load_saved(&mut self, items: &[TrainItem]) -> Vec<(String, SavedState)> {
        let Some(root) = self.root.clone() else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for task in tasks_of(items) {
            let its = train_items(items, &task);
            let (kind, fp) = self.kind_and_fingerprint(&its);
            let name = model_name(&task, kind);
            // The saved file of this task's model kind, as a TaskModel; fresh if its fingerprint matches.
            let loaded = match kind {
                ModelKind::ForceStates => load_model::<ForceStateModel>(&root, &name).map(|f| {
                    f.map(|f| {
                        (
                            f.fingerprint,
                            (f.trained_on, f.groups),
                            TaskModel::ForceStates(Arc::new(f.model)),
                        )
                    })
                }),
                ModelKind::Segmentation => load_model::<Segmenter>(&root, &name).map(|f| {
                    f.map(|f| {
                        (
                            f.fingerprint,
                            (f.trained_on, f.groups),
                            TaskModel::Segmenter(Arc::new(f.model)),
                        )
                    })
                }),
            };
            let state = match loaded {
                Ok(Some((saved, (trained_on, groups), model))) if saved == fp => {
                    self.models.insert(
                        task.clone(),
                        TrainedTask {
                            task: task.clone(),
                            model,
                            fingerprint: fp,
                            trained_on,
                            groups,
                        },
                    );
                    SavedState::Fresh
                }
                Ok(Some(_)) => SavedState::Stale,
                Ok(None) => SavedState::Missing,
                Err(e) => SavedState::Error(e.to_string()),
            };
            out.push((task, state));
        }
        out
    }

    /// Are all tasks' current models fitted on exactly these items (nothing to retrain)?
    pub fn is_current(&self, items: &[TrainItem]) -> bool {
        tasks_of(items).iter().all(|task| {
            let its = train_items(items, task);
            let (_, fp) = self.kind_and_fingerprint(&its);
            self.models.get(task).is_some_and(|m| m.fingerprint == fp)
        })
    }

    /// Fit the models of every task of `items` (see the module documentation for `mode`), save
    /// them when a root is set, and keep them as the current models.
    pub fn retrain(
        &mut self,
        items: &[TrainItem],
        mode: RetrainMode,
        report: &mut dyn Report,
    ) -> Result<RetrainReport, RetrainError> {
        let start = Instant::now();
        if mode == RetrainMode::Full {
            self.force_cache = ModelCache::new();
            self.emission_cache = ModelCache::new();
        }
        let tasks = tasks_of(items);
        let mut out = Vec::new();
        let mut used_force: Vec<Fingerprint> = Vec::new();
        let mut used_emissions: Vec<Fingerprint> = Vec::new();
        for (ti, task) in tasks.iter().enumerate() {
            let its = train_items(items, task);
            let (kind, fp) = self.kind_and_fingerprint(&its);
            if report.stage(&format!("{task}: {}", kind.name())).is_break()
                || report.part(ti + 1, tasks.len()).is_break()
            {
                return Err(RetrainError::Cancelled);
            }
            if mode == RetrainMode::Quick
                && let Some(m) = self.models.get(task)
                && m.fingerprint == fp
            {
                if kind == ModelKind::ForceStates {
                    used_force.push(fp.clone());
                } else {
                    // Keep the parts of an unchanged model for the next edit of this task.
                    used_emissions.extend(self.emission_cache.entries().map(|(k, _)| k.clone()));
                }
                out.push(TaskReport {
                    task: task.clone(),
                    kind,
                    refitted: false,
                    parts_reused: 0,
                    parts_fitted: 0,
                    saved_to: None,
                    summary: format!("{task}: unchanged"),
                    skipped: Vec::new(),
                });
                continue;
            }
            let mut ids: Vec<String> = its.iter().map(|i| i.info.id.clone()).collect();
            let mut groups = Vec::new();
            let mut skipped = Vec::new();
            let (model, reused, fitted, summary) = match kind {
                ModelKind::ForceStates => {
                    let series = force_series(&its)?;
                    let all: Vec<ArmSeries> = series.into_iter().flatten().collect();
                    let params = self.params.force.clone();
                    self.force_cache.reset_counts();
                    let m = self.force_cache.get_or_fit(&fp, || {
                        params
                            .fit(&all, &mut |p| report.fit(p))
                            .map_err(|e| match e {
                                crate::pipeline::force_states::ForceStateError::Cancelled => {
                                    RetrainError::Cancelled
                                }
                                e => fit_err(task, format!("fitting the force-state GMM: {e}")),
                            })
                    })?;
                    used_force.push(fp.clone());
                    let (h, miss) = self.force_cache.counts();
                    let summary = format!("{task}: force-state GMM, K = {}", m.params.n_components);
                    (TaskModel::ForceStates(m), h, miss, summary)
                }
                ModelKind::Segmentation => {
                    // Only the sessions with every group the segmenter reads; the others are named.
                    let (its, uses, left_out) = usable_items(&its, &segmentation_groups());
                    if its.is_empty() {
                        return Err(fit_err(
                            task,
                            format!(
                                "no training session has every feature group the segmenter reads: {}",
                                left_out.join("; ")
                            ),
                        ));
                    }
                    ids = its.iter().map(|i| i.info.id.clone()).collect();
                    groups = uses;
                    skipped = left_out;
                    let labels = surgeme_labels(&its);
                    let trials: Vec<SegTrial> = its
                        .iter()
                        .map(|i| seg_trial(i, &labels))
                        .collect::<Result<_, _>>()?;
                    let params = self.params.segmentation.clone();
                    let cache = &mut self.emission_cache;
                    cache.reset_counts();
                    let used = &mut used_emissions;
                    let mut fit_emission = |config: &LabelledHmmConfig,
                                            state: usize,
                                            xs: &Matrix|
                     -> Result<StateEmission, HmmError> {
                        let key = emission_key(config, state, xs);
                        let e = cache
                            .get_or_fit(&key, || LabelledHmm::fit_emission(config, state, xs))?;
                        used.push(key);
                        Ok((*e).clone())
                    };
                    let m = params
                        .fit_with(&trials, &labels, &mut fit_emission, &mut |p| report.fit(p))
                        .map_err(|e| match e {
                            crate::pipeline::segmentation::SegmentationError::Cancelled => {
                                RetrainError::Cancelled
                            }
                            e => fit_err(task, format!("fitting the segmenter: {e}")),
                        })?;
                    let (h, miss) = self.emission_cache.counts();
                    let summary = format!(
                        "{task}: segmenter, {} labels, emission weight {}, insertion penalty {} \
                         (inner CV)",
                        m.labels.len(),
                        m.emission_weight,
                        m.insertion_penalty
                    );
                    (TaskModel::Segmenter(Arc::new(m)), h, miss, summary)
                }
            };
            let saved_to = match &self.root {
                Some(root) => Some(save_task_model(
                    root,
                    task,
                    &fp,
                    &self.params,
                    &ids,
                    &groups,
                    &model,
                )?),
                None => None,
            };
            self.models.insert(
                task.clone(),
                TrainedTask {
                    task: task.clone(),
                    model,
                    fingerprint: fp,
                    trained_on: ids,
                    groups,
                },
            );
            out.push(TaskReport {
                task: task.clone(),
                kind,
                refitted: true,
                parts_reused: reused,
                parts_fitted: fitted,
                saved_to,
                summary,
                skipped,
            });
        }
        // Keep only the parts the current models were built from (memory stays bounded).
        used_emissions.sort();
        used_emissions.dedup();
        self.emission_cache.retain(&used_emissions);
        self.force_cache.retain(&used_force);
        Ok(RetrainReport {
            tasks: out,
            elapsed: start.elapsed(),
        })
    }
}

fn save_task_model(
    root: &Path,
    task: &str,
    fp: &Fingerprint,
    params: &RetrainParams,
    ids: &[String],
    groups: &[GroupUse],
    model: &TaskModel,
) -> Result<PathBuf, RetrainError> {
    let name = model_name(task, model.kind());
    Ok(match model {
        TaskModel::ForceStates(m) => {
            let file = ModelFile::new(
                "force_states",
                fp.clone(),
                &params.force,
                ids.to_vec(),
                m.as_ref(),
            );
            save_model(root, &name, &file)?
        }
        TaskModel::Segmenter(m) => {
            let mut file = ModelFile::new(
                "segmentation",
                fp.clone(),
                &params.segmentation,
                ids.to_vec(),
                m.as_ref(),
            );
            file.groups = groups.to_vec();
            save_model(root, &name, &file)?
        }
    })
}

/// The automatic tracks a model gives a session: one read-only force-state track per PSM
/// (`force_states PSM1 (auto)`), or one surgeme track (`surgemes (auto)`).
pub fn auto_tracks(model: &TaskModel, session: &Session) -> Result<Vec<Track>, RetrainError> {
    let id = &session.meta.id;
    let mut out = Vec::new();
    match model {
        TaskModel::ForceStates(m) => {
            let series =
                series_from_session(session, None).map_err(|e| fit_err(id, e.to_string()))?;
            for s in series {
                let states = m
                    .states(&s, Naming::Statistics, m.params.smoothing)
                    .map_err(|e| fit_err(id, e.to_string()))?;
                let labels: Vec<Option<usize>> = states.into_iter().map(Some).collect();
                let mut t = Track::new(
                    format!("force_states {} (auto)", s.arm),
                    TrackKind::ForceState,
                    "force_states",
                );
                t.read_only = true;
                t.segments =
                    segments_from_labels(&s.times_ns, &labels, &LabelSet::new(STATE_NAMES));
                out.push(t);
            }
        }
        TaskModel::Segmenter(m) => out.push(surgeme_auto_track(m, session, None)?),
    }
    Ok(out)
}

/// Taps on a session's clock: `time_ns` inside a gesture labelled `label` (`segment --taps`, the
/// TUI's tap mode).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TimedTap {
    pub time_ns: i64,
    pub label: String,
}

/// How far `session` is from the trials the segmenter `m` learned from, with the feature named
/// (`pipeline::novelty`); `None` when the model keeps no summary of its trials or the session has
/// no frames.
pub fn session_novelty(
    m: &Segmenter,
    session: &Session,
) -> Result<Option<crate::pipeline::novelty::NamedNovelty>, RetrainError> {
    let id = &session.meta.id;
    let frames = extract(session, &segmentation_groups())
        .map_err(|e| fit_err(id, format!("segmentation features: {e}")))?;
    let n = m
        .novelty(&frames.data)
        .map_err(|e| fit_err(id, format!("novelty: {e}")))?;
    Ok(n.map(|n| n.named(m.feature_name(n.column))))
}

/// The automatic surgeme track of a session with each segment's confidence: the segmenter's
/// decoding, or with `taps` the forced alignment of the tapped gestures (one segment per tap,
/// `pipeline::assist::Lattice::align_taps`), whose confidences are the posteriors with the taps
/// clamped.
pub fn surgeme_auto_track(
    m: &Segmenter,
    session: &Session,
    taps: Option<&[TimedTap]>,
) -> Result<Track, RetrainError> {
    use crate::pipeline::assist::{Tap, segment_confidence, segment_scored};
    let id = &session.meta.id;
    let frames = extract(session, &segmentation_groups())
        .map_err(|e| fit_err(id, format!("segmentation features: {e}")))?;
    let mut t = Track::new(AUTO_SURGEME_TRACK, TrackKind::Surgeme, "jigsaws");
    t.read_only = true;
    if frames.times_ns.is_empty() {
        return Ok(t);
    }
    let (labels, confidence): (Vec<usize>, Vec<f64>) = match taps {
        Some(taps) if !taps.is_empty() => {
            let mut tp = Vec::with_capacity(taps.len());
            for x in taps {
                let label = m.labels.index(&x.label).ok_or_else(|| {
                    fit_err(
                        id,
                        format!(
                            "tap at {} ns: label {:?} is not one the model learned ({})",
                            x.time_ns,
                            x.label,
                            m.labels.names.join(", ")
                        ),
                    )
                })?;
                let frame = frames
                    .times_ns
                    .partition_point(|&t| t <= x.time_ns)
                    .saturating_sub(1);
                tp.push(Tap { frame, label });
            }
            let lattice = m.lattice(&frames.data).map_err(|e| fit_err(id, e))?;
            let segs = lattice
                .align_tap_segments(&tp)
                .map_err(|e| fit_err(id, format!("taps: {e}")))?;
            let mut labels = vec![0usize; frames.times_ns.len()];
            for &(a, b, l) in &segs {
                labels[a..b].fill(l);
            }
            let post = lattice.upsample_rows(&lattice.label_posteriors(&[], &tp));
            let conf = segment_confidence(&labels, &post, lattice.n_labels());
            (labels, conf.iter().map(|c| c.confidence).collect())
        }
        _ => {
            let s = segment_scored(m, &frames.data).map_err(|e| fit_err(id, e))?;
            let c = s.segments.iter().map(|c| c.confidence).collect();
            (s.labels, c)
        }
    };
    let pred: Vec<Option<usize>> = labels.into_iter().map(Some).collect();
    t.segments = segments_from_labels(&frames.times_ns, &pred, &m.labels);
    if t.segments.len() == confidence.len() {
        t.confidence = confidence
            .iter()
            .map(|c| (c.clamp(0.0, 1.0) * 100.0).round() as u8)
            .collect();
    }
    Ok(t)
}

/// Name of the automatic surgeme track.
pub const AUTO_SURGEME_TRACK: &str = "surgemes (auto)";

/// Automatic tracks of each session by id, from the current models (sessions of tasks without a
/// model are left out; a failure is reported per session).
pub fn auto_tracks_for(
    retrainer: &Retrainer,
    sessions: &[(&str, &str, &Session)],
) -> HashMap<String, Result<Vec<Track>, String>> {
    let mut out = HashMap::new();
    for (id, task, s) in sessions {
        if let Some(m) = retrainer.model(task) {
            out.insert(
                id.to_string(),
                auto_tracks(&m.model, s).map_err(|e| e.to_string()),
            );
        }
    }
    out
}
