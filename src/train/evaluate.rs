//! Cross-validation of the models on training items, free of any UI: the held-out scores of
//! `surgemark evaluate` ([`evaluate_segmentation`], [`evaluate_transfer`], [`evaluate_force`])
//! and the held-out automatic tracks of labelled sessions that `surgemark segment` writes and the
//! TUI shows ([`held_out_tracks`]). The folds come from `pipeline::protocol`; every model is
//! fitted through [`cross_val_predict`] on its training indices only, and every score row says
//! whether it is held out.

use crate::annotate::{SURGEME_TRACK, Track, TrackKind};
use crate::core::linalg::Matrix;
use crate::core::progress::Progress;
use crate::pipeline::features::GroupList;
use crate::pipeline::force_states::{
    ArmSeries, ForceStateModel, ForceStateParams, Naming, STATE_NAMES, Smoothing,
};
use crate::pipeline::generative::{GenTrial, GenerativeParams, fit_generative};
use crate::pipeline::labels::{LabelSet, frame_labels};
use crate::pipeline::protocol::{
    Fold, FoldOutput, HeldOutScheme, Protocol, Provenance, TrialInfo, cross_val_predict,
    held_out_folds,
};
use crate::pipeline::review::{Review, ReviewConfig, ReviewTrial, Scores, review};
use crate::pipeline::segmentation::{SegTrial, SegmentationParams};
use crate::session::Skill;
use crate::train::retrain::{
    ModelKind, Report, RetrainError, RetrainParams, TaskModel, TrainItem, auto_tracks,
    fingerprint_items, force_series, is_force_task, seg_trial, surgeme_labels, surgeme_track,
};
use crate::train::store::Fingerprint;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::sync::Arc;

/// The surgeme sequence the DTW-GMR transfer reference follows: the vocabulary's template of the
/// task (lead-in, units, lead-out) or the medoid of the training trials' label sequences,
/// whichever describes the training trials better (`template_fit`, training trials only). Real
/// knot-tying trials tie two loops where the template has one (33 of 36 in JIGSAWS); real
/// suturing trials vary so much that their medoid is a worse reference than the template.
pub fn transfer_template(task: &str, train: &[GenTrial]) -> Option<Vec<String>> {
    use crate::pipeline::template_align::{SegmentRef, medoid_sequence, template_fit};
    let seqs: Vec<Vec<&str>> = train
        .iter()
        .map(|g| g.segments.iter().map(|s| s.0.as_str()).collect())
        .collect();
    let segs: Vec<Vec<SegmentRef<'_>>> = train
        .iter()
        .map(|g| {
            g.segments
                .iter()
                .map(|(l, a, b)| SegmentRef {
                    label: l,
                    start_ns: *a,
                    end_ns: *b,
                })
                .collect()
        })
        .collect();
    let mut candidates: Vec<Vec<String>> = Vec::new();
    if let Ok(t) = crate::train::table1::template_for(task, true) {
        candidates.push(t);
    }
    if let Some(m) = medoid_sequence(&seqs) {
        candidates.push(m);
    }
    let mut best: Option<(f64, Vec<String>)> = None;
    for c in candidates {
        let tpl: Vec<&str> = c.iter().map(String::as_str).collect();
        let fit = template_fit(&tpl, &segs);
        if best.as_ref().is_none_or(|(b, _)| fit > *b) {
            best = Some((fit, c));
        }
    }
    best.map(|(_, c)| c)
}

/// Seconds from an item's session start to `t_ns` (where its review frames start on a figure).
pub(crate) fn start_s(item: &TrainItem, times_ns: &[i64]) -> f64 {
    match (item.session.time_range(), times_ns.first()) {
        (Some((t0, _)), Some(&t)) => (t - t0) as f64 * 1e-9,
        _ => 0.0,
    }
}

pub(crate) fn fit_err(task: &str, e: impl std::fmt::Display) -> RetrainError {
    RetrainError::Fit {
        task: task.to_string(),
        message: e.to_string(),
    }
}

/// Cancel from a report's `Break`.
pub(crate) fn go(c: ControlFlow<()>) -> Result<(), RetrainError> {
    match c {
        ControlFlow::Continue(()) => Ok(()),
        ControlFlow::Break(()) => Err(RetrainError::Cancelled),
    }
}

/// One fold's scores.
#[derive(Debug, Clone, Serialize)]
pub struct FoldResult {
    pub fold: String,
    pub n_train: usize,
    pub n_test: usize,
    /// No test session of the fold is among its training sessions.
    pub held_out: bool,
    pub scores: Scores,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub emission_weight: Option<f64>,
    /// The hybrid segmenter's Gaussian ratio chosen by the fold's inner CV.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gaussian_ratio: Option<f64>,
    /// The hybrid segmenter's trial normalisation of the Gaussian sub-states chosen by the fold's
    /// inner CV.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trial_normalisation: Option<crate::pipeline::segmentation::TrialNormalisation>,
    /// The shortest segment (frames at the segmenter's rate) chosen by the fold's inner CV, when
    /// the segmenter had candidates (`SegmentationParams::min_segment_s`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub min_segment_frames: Option<usize>,
    /// τ of the mean adaptation chosen by the fold's inner CV (`"none"` when it chose none), when
    /// the segmenter had candidates (`SegmentationParams::adapt_frames`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub adapt_frames: Option<AdaptChoice>,
    /// The segment insertion penalty chosen by the fold's inner CV, when the segmenter had
    /// candidates (`SegmentationParams::insertion_penalties`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub insertion_penalty: Option<f64>,
}

/// The inner CV's choice of mean adaptation: `"none"` or τ in frames, in the JSON.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AdaptChoice {
    /// No candidate beat segmenting without adaptation.
    None,
    Tau(f64),
}

impl Serialize for AdaptChoice {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            AdaptChoice::None => s.serialize_str("none"),
            AdaptChoice::Tau(t) => s.serialize_f64(*t),
        }
    }
}

impl<'de> Deserialize<'de> for AdaptChoice {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Repr {
            Tau(f64),
            Name(String),
        }
        match Repr::deserialize(d)? {
            Repr::Tau(t) => Ok(AdaptChoice::Tau(t)),
            Repr::Name(n) if n == "none" => Ok(AdaptChoice::None),
            Repr::Name(n) => Err(serde::de::Error::custom(format!(
                "adapt_frames: {n:?} is neither \"none\" nor a number"
            ))),
        }
    }
}

/// What a fold's inner cross-validation chose (`None`: the method has no such choice).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub(crate) struct FoldChoices {
    pub(crate) emission_weight: Option<f64>,
    pub(crate) gaussian_ratio: Option<f64>,
    pub(crate) trial_normalisation: Option<crate::pipeline::segmentation::TrialNormalisation>,
    pub(crate) min_segment_frames: Option<usize>,
    pub(crate) adapt_frames: Option<AdaptChoice>,
    pub(crate) insertion_penalty: Option<f64>,
}

/// One test session's scores.
#[derive(Debug, Clone, Serialize)]
pub struct SessionResult {
    pub session: String,
    pub fold: String,
    pub held_out: bool,
    pub scores: Scores,
}

/// One method's cross-validated result on a task.
#[derive(Debug, Clone, Serialize)]
pub struct MethodResult {
    pub task: String,
    pub method: String,
    pub protocol: String,
    /// Every score below is of sessions their fold's model did not train on.
    pub held_out: bool,
    /// Counts summed over every test session of every fold, then scored.
    pub pooled: Scores,
    /// Per-session scores averaged.
    pub mean_per_session: Scores,
    pub folds: Vec<FoldResult>,
    pub sessions: Vec<SessionResult>,
    /// Frame scores of each label, pooled over all test sessions.
    pub per_label: Vec<LabelScores>,
    #[serde(skip)]
    pub review: Option<Review>,
    /// The scored trials, in the order of `review.per_session` (`evaluate --plot` draws them).
    #[serde(skip)]
    pub trials: Vec<ReviewTrial>,
    /// Per trial of `trials`, the index of its fold in `folds`.
    #[serde(skip)]
    pub trial_folds: Vec<usize>,
    /// The classes the trials' labels index.
    #[serde(skip)]
    pub labels: LabelSet,
}

/// One label's frame scores.
#[derive(Debug, Clone, Serialize)]
pub struct LabelScores {
    pub label: String,
    /// Frames whose manual label is this one, and frames predicted as it.
    pub support: u64,
    pub predicted: u64,
    pub precision: Option<f64>,
    pub recall: Option<f64>,
    pub f1: Option<f64>,
}

fn per_label(r: &Review) -> Vec<LabelScores> {
    r.pooled
        .per_class
        .iter()
        .filter(|c| c.support > 0 || c.predicted > 0)
        .map(|c| LabelScores {
            label: r
                .labels
                .get(c.class)
                .cloned()
                .unwrap_or_else(|| c.class.to_string()),
            support: c.support,
            predicted: c.predicted,
            precision: c.precision,
            recall: c.recall,
            f1: c.f1,
        })
        .collect()
}

impl MethodResult {
    /// Per session row of `review`, "held out" or "in-sample" (`format_review_marked`).
    pub fn marks(&self) -> Vec<&'static str> {
        self.sessions
            .iter()
            .map(|s| if s.held_out { "held out" } else { "in-sample" })
            .collect()
    }
}

/// One method's cross-validation: the scores of each fold and every test trial, pooled at the end.
pub(crate) struct FoldScores<'a> {
    labels: &'a LabelSet,
    config: &'a ReviewConfig,
    folds: Vec<FoldResult>,
    trials: Vec<ReviewTrial>,
    /// Per trial: its fold and whether the fold holds it out.
    rows: Vec<(String, bool)>,
    trial_folds: Vec<usize>,
}

impl<'a> FoldScores<'a> {
    pub(crate) fn new(labels: &'a LabelSet, config: &'a ReviewConfig) -> Self {
        FoldScores {
            labels,
            config,
            folds: Vec::new(),
            trials: Vec::new(),
            rows: Vec::new(),
            trial_folds: Vec::new(),
        }
    }

    /// Score a fold's test trials (nothing for a fold without any).
    fn add(
        &mut self,
        fold: &Fold,
        n_train: usize,
        trials: Vec<ReviewTrial>,
        choices: FoldChoices,
    ) -> Result<(), RetrainError> {
        self.add_named(&fold.name, fold.is_held_out(), n_train, trials, choices)
    }

    /// [`FoldScores::add`] of a fold known by its name and whether it holds its tests out (a
    /// fold of another shard, `train::shard`).
    pub(crate) fn add_named(
        &mut self,
        name: &str,
        held_out: bool,
        n_train: usize,
        trials: Vec<ReviewTrial>,
        choices: FoldChoices,
    ) -> Result<(), RetrainError> {
        if trials.is_empty() {
            return Ok(());
        }
        let r = review(&trials, self.labels, self.config).map_err(|e| fit_err(name, e))?;
        self.folds.push(FoldResult {
            fold: name.to_string(),
            n_train,
            n_test: trials.len(),
            held_out,
            scores: Scores::from_agreement(&r.pooled),
            emission_weight: choices.emission_weight,
            gaussian_ratio: choices.gaussian_ratio,
            trial_normalisation: choices.trial_normalisation,
            min_segment_frames: choices.min_segment_frames,
            adapt_frames: choices.adapt_frames,
            insertion_penalty: choices.insertion_penalty,
        });
        self.rows
            .extend(trials.iter().map(|_| (name.to_string(), held_out)));
        let k = self.folds.len() - 1;
        self.trial_folds.extend(trials.iter().map(|_| k));
        self.trials.extend(trials);
        Ok(())
    }

    /// The method's result over all folds' test trials (none if no fold had any).
    pub(crate) fn finish(
        self,
        task: &str,
        method: &str,
        protocol: Protocol,
    ) -> Result<Option<MethodResult>, RetrainError> {
        if self.trials.is_empty() {
            return Ok(None);
        }
        let r = review(&self.trials, self.labels, self.config).map_err(|e| fit_err(task, e))?;
        let sessions = r
            .per_session
            .iter()
            .zip(&self.rows)
            .map(|((session, a), (fold, held_out))| SessionResult {
                session: session.clone(),
                fold: fold.clone(),
                held_out: *held_out,
                scores: Scores::from_agreement(a),
            })
            .collect();
        Ok(Some(MethodResult {
            task: task.to_string(),
            method: method.to_string(),
            protocol: protocol.name().to_string(),
            held_out: self.rows.iter().all(|(_, h)| *h),
            pooled: Scores::from_agreement(&r.pooled),
            mean_per_session: Scores::from_agreement(&r.mean_per_session),
            folds: self.folds,
            sessions,
            per_label: per_label(&r),
            review: Some(r),
            trials: self.trials,
            trial_folds: self.trial_folds,
            labels: self.labels.clone(),
        }))
    }
}

/// Force-state methods compared by `evaluate`: the paper's (every sample on its own) and with the
/// sticky-HMM smoothing.
pub fn force_methods() -> Vec<(&'static str, Smoothing)> {
    vec![
        ("force_gmm_paper", Smoothing::None),
        ("force_gmm_paper_sticky", Smoothing::Sticky { dwell_s: 2.0 }),
    ]
}

fn fit_force(
    task: &str,
    params: &ForceStateParams,
    train: &[&Vec<ArmSeries>],
    report: &mut dyn Report,
) -> Result<ForceStateModel, RetrainError> {
    let all: Vec<ArmSeries> = train.iter().flat_map(|v| v.iter().cloned()).collect();
    params
        .fit(&all, &mut |p| report.fit(p))
        .map_err(|e| match e {
            crate::pipeline::force_states::ForceStateError::Cancelled => RetrainError::Cancelled,
            e => fit_err(task, format!("fitting the force-state GMM: {e}")),
        })
}

/// `surgemark evaluate` of a force-state task: per fold the GMM fitted on the training sessions'
/// series, each method's states of the test sessions against their manual labels.
pub fn evaluate_force(
    task: &str,
    items: &[&TrainItem],
    protocol: Protocol,
    fs: &[Fold],
    config: &ReviewConfig,
    report: &mut dyn Report,
) -> Result<Vec<MethodResult>, RetrainError> {
    let series = force_series(items)?;
    let labels = LabelSet::new(STATE_NAMES);
    let methods = force_methods();
    let params = ForceStateParams::default();
    go(report.stage("force states"))?;
    let n = fs.len();
    let mut k = 0;
    let out = cross_val_predict::<_, _, RetrainError>(
        fs,
        |train| {
            k += 1;
            go(report.part(k, n))?;
            let train: Vec<&Vec<ArmSeries>> = train.iter().map(|&i| &series[i]).collect();
            fit_force(task, &params, &train, &mut *report).map(Some)
        },
        |model, i| {
            // Per method, the test session's arms with a manual force-state track.
            let mut per_method = Vec::with_capacity(methods.len());
            for (_, smoothing) in &methods {
                let mut arms = Vec::new();
                for s in &series[i] {
                    let Some(truth) = &s.truth else { continue };
                    let pred = model
                        .states(s, Naming::Statistics, *smoothing)
                        .map_err(|e| fit_err(task, e))?;
                    arms.push(ReviewTrial {
                        session: format!("{} {}", s.session, s.arm),
                        reference: truth.clone(),
                        other: pred.into_iter().map(Some).collect(),
                        rate_hz: s.rate_hz,
                        start_s: start_s(items[i], &s.times_ns),
                    });
                }
                per_method.push(arms);
            }
            Ok(Some(per_method))
        },
    )?;
    let mut results = Vec::new();
    for (mi, (name, _)) in methods.iter().enumerate() {
        let mut scores = FoldScores::new(&labels, config);
        for fo in &out {
            let f = &fs[fo.fold];
            let trials: Vec<ReviewTrial> = fo
                .predictions
                .iter()
                .flat_map(|(_, per_method)| per_method[mi].iter().cloned())
                .collect();
            scores.add(f, f.train.len(), trials, FoldChoices::default())?;
        }
        results.extend(scores.finish(task, name, protocol)?);
    }
    Ok(results)
}

/// A constant offset added to one arm's tool-tip positions of every held-out session before it is
/// segmented (`evaluate --shift-positions`): what another port placement or another set-up does to
/// a recording. The training sessions are left as they are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionShift {
    pub arm: crate::session::Arm,
    /// Metres along the x, y and z of the arm's own frame.
    pub by_m: [f64; 3],
}

impl PositionShift {
    /// `ARM:dx,dy,dz` (metres), e.g. `PSM1:0.02,0,0`.
    pub fn parse(s: &str) -> Result<PositionShift, String> {
        let (arm, v) = s
            .split_once(':')
            .ok_or_else(|| format!("{s:?}: expected ARM:dx,dy,dz in metres, e.g. PSM1:0.02,0,0"))?;
        let arm = crate::session::Arm::parse(arm.trim()).ok_or_else(|| {
            format!("{s:?}: unknown arm {arm:?} (PSM1, PSM2, PSM3, MTML, MTMR, ECM)")
        })?;
        let v: Vec<f64> = v
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("{s:?}: {e}"))?;
        let by_m: [f64; 3] = v
            .try_into()
            .map_err(|_| format!("{s:?}: expected three offsets dx,dy,dz"))?;
        if by_m.iter().any(|x| !x.is_finite()) {
            return Err(format!("{s:?}: offsets must be finite"));
        }
        Ok(PositionShift { arm, by_m })
    }
}

/// `x` (the frames of `segmentation_groups()`) with every shift added to its arm's position columns.
pub fn shifted_positions(x: &Matrix, shifts: &[PositionShift]) -> Result<Matrix, String> {
    let groups = crate::pipeline::features::segmentation_groups();
    let mut out = x.clone();
    for s in shifts {
        let col = crate::pipeline::features::group_column(
            &groups,
            s.arm,
            crate::session::Group::Position,
        )
        .ok_or_else(|| format!("{} has no position among the segmentation features", s.arm))?;
        for t in 0..out.rows() {
            for (k, d) in s.by_m.iter().enumerate() {
                out.set(t, col + k, out.get(t, col + k) + d);
            }
        }
    }
    Ok(out)
}

/// `surgemark evaluate` of a surgeme task with the grammar-HMM segmenter: per fold the segmenter
/// fitted on the training sessions with a manual surgeme track (its emission weight by inner
/// cross-validation on those alone), scored on the labelled test sessions.
#[allow(clippy::too_many_arguments)] // the method (name, parameters) beside the fold set and config
pub fn evaluate_segmentation(
    task: &str,
    items: &[&TrainItem],
    protocol: Protocol,
    fs: &[Fold],
    config: &ReviewConfig,
    method: &str,
    params: &SegmentationParams,
    shifts: &[PositionShift],
    report: &mut dyn Report,
) -> Result<Vec<MethodResult>, RetrainError> {
    let labels = surgeme_labels(items);
    let trials: Vec<SegTrial> = items
        .iter()
        .map(|i| seg_trial(i, &labels))
        .collect::<Result<_, _>>()?;
    go(report.stage(method))?;
    let n = fs.len();
    let mut k = 0;
    let out = cross_val_predict::<_, _, RetrainError>(
        fs,
        |train| {
            k += 1;
            go(report.part(k, n))?;
            let train: Vec<SegTrial> = train
                .iter()
                .filter(|&&i| trials[i].truth.is_some())
                .map(|&i| trials[i].clone())
                .collect();
            let model = params
                .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
                .map_err(|e| fit_err(task, format!("fitting the segmenter, fold {k}: {e}")))?;
            Ok(Some((model, train.len())))
        },
        |(model, _), i| {
            let t = &trials[i];
            let Some(truth) = &t.truth else {
                return Ok(None);
            };
            let pred = if shifts.is_empty() {
                model.segment(&t.features)
            } else {
                let x = shifted_positions(&t.features, shifts).map_err(|e| fit_err(task, e))?;
                model.segment(&x)
            }
            .map_err(|e| fit_err(task, e))?;
            Ok(Some(ReviewTrial {
                session: t.id.clone(),
                reference: truth.clone(),
                other: pred.into_iter().map(Some).collect(),
                rate_hz: t.rate_hz,
                start_s: start_s(items[i], &t.times_ns),
            }))
        },
    )?;
    let mut scores = FoldScores::new(&labels, config);
    for fo in out {
        let (model, n_train) = fo.model;
        let trials = fo.predictions.into_iter().map(|(_, t)| t).collect();
        let ratio = model.frame_model.is_some().then_some(model.gaussian_ratio);
        let norm = model
            .frame_model
            .is_some()
            .then_some(model.params.per_trial);
        scores.add(
            &fs[fo.fold],
            n_train,
            trials,
            FoldChoices {
                emission_weight: Some(model.emission_weight),
                gaussian_ratio: ratio,
                trial_normalisation: norm,
                min_segment_frames: (!model.params.min_segment_s.is_empty())
                    .then_some(model.min_segment_frames),
                adapt_frames: (!model.params.adapt_frames.is_empty()).then_some(
                    model
                        .adapt_frames
                        .map_or(AdaptChoice::None, AdaptChoice::Tau),
                ),
                insertion_penalty: (!model.params.insertion_penalties.is_empty())
                    .then_some(model.insertion_penalty),
            },
        )?;
    }
    Ok(scores.finish(task, method, protocol)?.into_iter().collect())
}

/// Label names sorted G1 < G2 < … < G10 (prefix, then the number).
fn sorted_label_names(labels: &LabelSet) -> Vec<String> {
    let mut sorted = labels.names.clone();
    sorted.sort_by_key(|n| {
        let d: String = n.chars().filter(|c| c.is_ascii_digit()).collect();
        (
            n.chars()
                .take_while(|c| !c.is_ascii_digit())
                .collect::<String>(),
            d.parse::<u64>().unwrap_or(0),
        )
    });
    sorted
}

/// Issue #5 part 5, second method: DTW-align each test trial to the DTW-GMR reproduction of the
/// fold's expert training trials (lead-in, template and lead-out surgemes; all annotated training
/// trials when the fold has no expert) and transfer its surgeme boundaries.
pub fn evaluate_transfer(
    task: &str,
    items: &[&TrainItem],
    protocol: Protocol,
    fs: &[Fold],
    config: &ReviewConfig,
    groups: &GroupList,
    report: &mut dyn Report,
) -> Result<Vec<MethodResult>, RetrainError> {
    fn track_of(i: &TrainItem) -> Option<&Track> {
        i.truth.as_ref().and_then(|a| {
            a.track(SURGEME_TRACK)
                .or(a.track_of_kind(TrackKind::Surgeme))
                .filter(|t| !t.segments.is_empty())
        })
    }
    let mut labels = LabelSet::default();
    for i in items {
        if let Some(t) = track_of(i) {
            for s in &t.segments {
                labels.insert(&s.label);
            }
        }
    }
    let labels = LabelSet::new(sorted_label_names(&labels));
    let gts: Vec<Option<GenTrial>> = items
        .iter()
        .map(|i| match (&i.truth, track_of(i)) {
            (Some(a), Some(_)) => GenTrial::from_session(&i.session, a, groups)
                .map(Some)
                .map_err(|e| {
                    fit_err(
                        task,
                        format!("generative-model features of {}: {e}", i.info.id),
                    )
                }),
            _ => Ok(None),
        })
        .collect::<Result<_, _>>()?;
    go(report.stage("dtw-gmr transfer"))?;
    let n = fs.len();
    let mut k = 0;
    let out = cross_val_predict::<_, _, RetrainError>(
        fs,
        |train| {
            k += 1;
            go(report.part(k, n))?;
            let annotated: Vec<usize> = train
                .iter()
                .copied()
                .filter(|&i| gts[i].is_some())
                .collect();
            let experts: Vec<usize> = annotated
                .iter()
                .copied()
                .filter(|&i| items[i].session.meta.skill == Some(Skill::Expert))
                .collect();
            let use_idx = if experts.is_empty() {
                annotated
            } else {
                experts
            };
            let train: Vec<GenTrial> = use_idx.iter().filter_map(|&i| gts[i].clone()).collect();
            if train.is_empty() {
                return Ok(None);
            }
            let Some(template) = transfer_template(task, &train) else {
                return Ok(None);
            };
            let tpl: Vec<&str> = template.iter().map(String::as_str).collect();
            let model = fit_generative(
                &train,
                &tpl,
                &GenerativeParams::default(),
                None,
                &mut |_| ControlFlow::Continue(()),
            )
            .map_err(|e| {
                fit_err(
                    task,
                    format!("fitting the DTW-GMR reference, fold {k}: {e}"),
                )
            })?;
            let map: Vec<Option<usize>> = model
                .reproduction
                .labels
                .iter()
                .map(|l| labels.index(l))
                .collect();
            Ok(Some((model, map, train.len())))
        },
        |(model, map, _), i| {
            let (Some(g), Some(track)) = (&gts[i], track_of(items[i])) else {
                return Ok(None);
            };
            let reference = frame_labels(&g.times_ns, track, &labels);
            let pred = model
                .transfer_labels(&g.data)
                .map_err(|e| fit_err(task, e))?;
            Ok(Some(ReviewTrial {
                session: items[i].info.id.clone(),
                reference,
                other: pred
                    .iter()
                    .map(|&h| map.get(h).copied().flatten())
                    .collect(),
                rate_hz: g.rate_hz(),
                start_s: start_s(items[i], &g.times_ns),
            }))
        },
    )?;
    let mut scores = FoldScores::new(&labels, config);
    for fo in out {
        let (_, _, n_train) = fo.model;
        let trials = fo.predictions.into_iter().map(|(_, t)| t).collect();
        scores.add(&fs[fo.fold], n_train, trials, FoldChoices::default())?;
    }
    Ok(scores
        .finish(task, "dtw-gmr-transfer", protocol)?
        .into_iter()
        .collect())
}

/// The held-out automatic tracks of one task's training sessions ([`held_out_tracks`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct HeldOutTracks {
    pub task: String,
    pub scheme: HeldOutScheme,
    /// Per session id the tracks of the fold's model that left it out, with where they come from
    /// and the ids that model was trained on.
    pub sessions: BTreeMap<String, HeldOutSession>,
    /// The folds' segmenters (`HeldOutSession::model` indexes them), so that the TUI can decode a
    /// session again with the model that left it out (taps, propagation). Empty for force states
    /// and files saved before they were kept.
    #[serde(default)]
    pub models: Vec<crate::pipeline::segmentation::Segmenter>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct HeldOutSession {
    pub provenance: Provenance,
    pub trained_on: Vec<String>,
    pub tracks: Vec<Track>,
    /// Index of its fold's segmenter in `HeldOutTracks::models`.
    #[serde(default)]
    pub model: Option<usize>,
}

/// Fingerprint of [`held_out_tracks`] for a task's training items: the task model's fingerprint
/// (its kind, parameters, sessions and the tracks it learns from) under another tag.
pub fn held_out_fingerprint(its: &[&TrainItem], params: &RetrainParams) -> Fingerprint {
    if is_force_task(its) {
        fingerprint_items(
            ModelKind::ForceStates,
            &("held out", &params.force),
            its,
            TrackKind::ForceState,
        )
    } else {
        fingerprint_items(
            ModelKind::Segmentation,
            &("held out", &params.segmentation),
            its,
            TrackKind::Surgeme,
        )
    }
}

/// The sessions a task's model learns from: for the segmenter those with a manual surgeme track
/// (the others are never seen), for the force-state GMM (unsupervised) all of them.
fn learned_from(its: &[&TrainItem], force: bool) -> Vec<usize> {
    (0..its.len())
        .filter(|&i| {
            force
                || its[i]
                    .truth
                    .as_ref()
                    .and_then(surgeme_track)
                    .is_some_and(|t| !t.segments.is_empty())
        })
        .collect()
}

/// One fold's model (with the ids it was trained on) and its test sessions' tracks.
type HeldOutFold = FoldOutput<(TaskModel, Vec<String>), Vec<Track>>;

/// Held-out automatic tracks of a task's training sessions (`its`, as `retrain::train_items`
/// gives them): the sessions the task model learns from are split by `protocol::held_out_folds`
/// (leave-one-user-out; leave-one-session-out without surgeons or with one; none for a single
/// session), each fold's model (the task model's kind and parameters) is fitted on the other
/// folds' sessions and gives the automatic tracks of its test sessions. Sessions the task model
/// never learns from are not in the result: the task model's own tracks are held out for them.
pub fn held_out_tracks(
    task: &str,
    its: &[&TrainItem],
    params: &RetrainParams,
    report: &mut dyn Report,
) -> Result<HeldOutTracks, RetrainError> {
    held_out_tracks_with_taps(task, its, params, &BTreeMap::new(), report)
}

/// As [`held_out_tracks`], with the sessions of `taps` (by id) completed from their taps by the
/// fold's segmenter (`retrain::surgeme_auto_track`) instead of decoded freely.
pub fn held_out_tracks_with_taps(
    task: &str,
    its: &[&TrainItem],
    params: &RetrainParams,
    taps: &BTreeMap<String, Vec<crate::train::retrain::TimedTap>>,
    report: &mut dyn Report,
) -> Result<HeldOutTracks, RetrainError> {
    held_out_tracks_of_folds(task, its, params, taps, &|_| true, report)
}

/// The folds [`held_out_tracks`] fits for a task's training sessions, in its order: per fold its
/// name and the ids of the sessions it predicts (`segment --shard` gives each fold to one shard).
pub fn held_out_groups(its: &[&TrainItem]) -> Vec<(String, Vec<String>)> {
    let learned = learned_from(its, is_force_task(its));
    let infos: Vec<TrialInfo> = learned.iter().map(|&i| its[i].info.clone()).collect();
    let (_, folds) = held_out_folds(&infos);
    folds
        .into_iter()
        .map(|f| {
            let ids = f
                .test
                .iter()
                .filter(|i| !f.train.contains(i))
                .map(|&i| infos[i].id.clone())
                .collect();
            (f.name, ids)
        })
        .collect()
}

/// As [`held_out_tracks_with_taps`], fitting only the folds whose name `keep` accepts: the
/// sessions of the other folds are left out of the result.
pub fn held_out_tracks_of_folds(
    task: &str,
    its: &[&TrainItem],
    params: &RetrainParams,
    taps: &BTreeMap<String, Vec<crate::train::retrain::TimedTap>>,
    keep: &dyn Fn(&str) -> bool,
    report: &mut dyn Report,
) -> Result<HeldOutTracks, RetrainError> {
    let force = is_force_task(its);
    let mut learned = learned_from(its, force);
    if !force {
        // As the task model: a session without every group the segmenter reads is left out (its
        // automatic track is the task model's, which says what it lacks), not a failed job.
        let refs: Vec<&TrainItem> = learned.iter().map(|&i| its[i]).collect();
        let (kept, _, _) = crate::train::retrain::usable_items(
            &refs,
            &crate::pipeline::features::segmentation_groups(),
        );
        learned.retain(|&i| kept.iter().any(|k| std::ptr::eq(*k, its[i])));
    }
    let infos: Vec<TrialInfo> = learned.iter().map(|&i| its[i].info.clone()).collect();
    let (scheme, folds) = held_out_folds(&infos);
    let folds: Vec<Fold> = folds.into_iter().filter(|f| keep(&f.name)).collect();
    let mut out = HeldOutTracks {
        task: task.to_string(),
        scheme,
        sessions: BTreeMap::new(),
        models: Vec::new(),
    };
    if folds.is_empty() {
        return Ok(out);
    }
    let sub: Vec<&TrainItem> = learned.iter().map(|&i| its[i]).collect();
    let n = folds.len();
    let mut k = 0;
    go(report.stage(&format!("{task}: held-out predictions ({})", scheme.name())))?;
    let labels = surgeme_labels(&sub);
    let seg_trials: Vec<SegTrial> = if force {
        Vec::new()
    } else {
        sub.iter()
            .map(|i| seg_trial(i, &labels))
            .collect::<Result<_, _>>()?
    };
    let series = if force {
        force_series(&sub)?
    } else {
        Vec::new()
    };
    let fitted: Vec<HeldOutFold> = cross_val_predict(
        &folds,
        |train| {
            k += 1;
            go(report.part(k, n))?;
            let ids: Vec<String> = train.iter().map(|&i| sub[i].info.id.clone()).collect();
            let model = if force {
                let tr: Vec<&Vec<ArmSeries>> = train.iter().map(|&i| &series[i]).collect();
                TaskModel::ForceStates(Arc::new(fit_force(task, &params.force, &tr, report)?))
            } else {
                let tr: Vec<SegTrial> = train.iter().map(|&i| seg_trials[i].clone()).collect();
                let m = params
                    .segmentation
                    .fit(&tr, &labels, &mut |p: Progress| report.fit(p))
                    .map_err(|e| match e {
                        crate::pipeline::segmentation::SegmentationError::Cancelled => {
                            RetrainError::Cancelled
                        }
                        e => fit_err(
                            task,
                            format!("fitting the held-out segmenter, fold {k}: {e}"),
                        ),
                    })?;
                TaskModel::Segmenter(Arc::new(m))
            };
            Ok(Some((model, ids)))
        },
        |(model, _), i| match (model, taps.get(&sub[i].info.id)) {
            (TaskModel::Segmenter(m), Some(t)) => {
                Ok(Some(vec![crate::train::retrain::surgeme_auto_track(
                    m,
                    &sub[i].session,
                    Some(t),
                )?]))
            }
            _ => auto_tracks(model, &sub[i].session).map(Some),
        },
    )?;
    for fo in fitted {
        let (model, trained_on) = fo.model;
        let index = match model {
            TaskModel::Segmenter(m) => {
                out.models.push((*m).clone());
                Some(out.models.len() - 1)
            }
            TaskModel::ForceStates(_) => None,
        };
        for (i, tracks) in fo.predictions {
            out.sessions.insert(
                sub[i].info.id.clone(),
                HeldOutSession {
                    provenance: Provenance::HeldOut {
                        scheme,
                        fold: folds[fo.fold].name.clone(),
                    },
                    trained_on: trained_on.clone(),
                    tracks,
                    model: index,
                },
            );
        }
    }
    Ok(out)
}

#[cfg(test)]
mod shift_tests {
    use super::*;
    use crate::session::Arm;

    #[test]
    fn position_shifts_parse_and_move_only_their_arm() {
        let s = PositionShift::parse("PSM2:0.02, 0,-0.01").unwrap();
        assert_eq!(
            s,
            PositionShift {
                arm: Arm::PSM2,
                by_m: [0.02, 0.0, -0.01]
            }
        );
        for bad in [
            "PSM1",
            "PSM9:0,0,0",
            "PSM1:0,0",
            "PSM1:0,0,x",
            "PSM1:0,0,inf",
        ] {
            let e = PositionShift::parse(bad).unwrap_err();
            assert!(e.contains(bad), "{bad}: {e}");
        }
        // 14 columns of `segmentation_groups()`: PSM1 position 0–2, velocity 3–5, jaw 6, PSM2 7–13.
        let x = Matrix::new(2, 14, (0..28).map(|v| v as f64).collect()).unwrap();
        let y = shifted_positions(&x, &[s]).unwrap();
        for t in 0..2 {
            for j in 0..14 {
                let want = x.get(t, j)
                    + if (7..10).contains(&j) {
                        s.by_m[j - 7]
                    } else {
                        0.0
                    };
                assert_eq!(y.get(t, j), want, "row {t} column {j}");
            }
        }
        let e = shifted_positions(
            &x,
            &[PositionShift {
                arm: Arm::ECM,
                by_m: [0.0; 3],
            }],
        )
        .unwrap_err();
        assert!(e.contains("ECM"), "{e}");
    }
}
