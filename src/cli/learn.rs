//! `train`, `segment`, `evaluate`, `table1`: the models headless, on a dataset folder (a
//! `manifest.json` with train / evaluation split) or a JIGSAWS task folder.
use crate::annotate::Annotation;
use crate::annotate::{SURGEME_TRACK, Track, TrackKind};
use crate::core::progress::Progress;
use crate::pipeline::features::extract;
use crate::pipeline::force_states::Naming;
use crate::pipeline::force_states::{
    ArmSeries, ForceStateModel, ForceStateParams, STATE_NAMES, Smoothing,
};
use crate::pipeline::generative::{GenTrial, GenerativeParams, fit_generative};
use crate::pipeline::labels::{LabelSet, segments_from_labels};
use crate::pipeline::protocol::{Fold, Protocol, TrialInfo, folds};
use crate::pipeline::review::{Review, ReviewConfig, ReviewTrial, Scores, format_review, review};
use crate::pipeline::segmentation::{SegTrial, SegmentationParams};
use crate::train::retrain::{
    self, Report, RetrainMode, RetrainParams, Retrainer, TaskModel, TrainItem, force_series,
    is_force_task, seg_trial, surgeme_labels, tasks_of,
};
use crate::train::store::{Fingerprint, Fingerprinter, ModelFile, save_model};
use anyhow::Context;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// A dataset folder (with manifest.json) or a JIGSAWS task folder.
    pub dataset: PathBuf,
    /// Only this task (e.g. suturing, reconstructive_suturing).
    #[arg(long)]
    pub task: Option<String>,
    /// Spatial features of the surgeme generative model and the skill HMMs, comma-separated
    /// arm + group (paper 000 used 83 variables; e.g. add "PSM1 orientation, MTML position").
    #[arg(long, value_name = "LIST", default_value = super::table1::DEFAULT_GMR_FEATURES)]
    pub gmr_features: String,
    /// What the saved generative model reproduces (as `surgemark table1 --reproduction`): the
    /// whole recording, lead-in + template + lead-out, or the template only.
    #[arg(long, value_enum, default_value_t = super::table1::Coverage::Whole)]
    pub reproduction: super::table1::Coverage,
    /// The segmenter to fit: `quick` (grammar HMM, Gaussian emissions; what the TUI retrains) or
    /// `hybrid` (MLP frame classifier + grammar HMM: more accurate, seconds to a minute a task).
    #[arg(long, value_enum, default_value_t = SegmenterKind::Quick)]
    pub segmenter: SegmenterKind,
}

/// The two segmenters of `train` and `segment`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SegmenterKind {
    Quick,
    Hybrid,
}

impl SegmenterKind {
    fn params(self) -> RetrainParams {
        RetrainParams {
            segmentation: match self {
                SegmenterKind::Quick => SegmentationParams::default(),
                SegmenterKind::Hybrid => SegmentationParams::hybrid(),
            },
            ..RetrainParams::default()
        }
    }
}

#[derive(Debug, Args)]
pub struct SegmentArgs {
    /// A dataset folder (with manifest.json) or a JIGSAWS task folder.
    pub dataset: PathBuf,
    /// Only this task.
    #[arg(long)]
    pub task: Option<String>,
    /// Spatial features of the DTW-GMR reference the `dtw-gmr-transfer` method aligns to,
    /// comma-separated arm + group (as `surgemark train --gmr-features`).
    #[arg(long, value_name = "LIST", default_value = super::table1::DEFAULT_GMR_FEATURES)]
    pub gmr_features: String,
    /// The segmenter to fit (as `surgemark train --segmenter`).
    #[arg(long, value_enum, default_value_t = SegmenterKind::Quick)]
    pub segmenter: SegmenterKind,
}

#[derive(Debug, Args)]
pub struct EvaluateArgs {
    /// A dataset folder (with manifest.json) or a JIGSAWS task folder.
    pub dataset: PathBuf,
    /// Print one JSON object instead of tables.
    #[arg(long)]
    pub json: bool,
    /// Evaluation protocol (default: `split` when the manifest has one, else `louo`).
    #[arg(long, value_enum)]
    pub protocol: Option<Protocol>,
    /// Only this task.
    #[arg(long)]
    pub task: Option<String>,
    /// Boundary tolerance in seconds.
    #[arg(long, default_value_t = 1.0)]
    pub tolerance: f64,
    /// Spatial features of the DTW-GMR reference the `dtw-gmr-transfer` method aligns to,
    /// comma-separated arm + group (as `surgemark train --gmr-features`).
    #[arg(long, value_name = "LIST", default_value = super::table1::DEFAULT_GMR_FEATURES)]
    pub gmr_features: String,
    /// Segmenters to evaluate, comma-separated: `quick` (grammar HMM with Gaussian emissions,
    /// what the TUI retrains), `hybrid` (MLP frame classifier + grammar HMM), or a JSON file of
    /// `SegmentationParams` (reported as method `custom`).
    #[arg(long, value_name = "LIST", default_value = "quick,hybrid")]
    pub segmenters: String,
}

/// The segmenters `evaluate --segmenters` names: (method name, parameters).
fn parse_segmenters(list: &str) -> anyhow::Result<Vec<(String, SegmentationParams)>> {
    let mut out = Vec::new();
    for item in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        match item {
            "quick" | "grammar_hmm" => {
                out.push(("grammar_hmm".to_string(), SegmentationParams::default()))
            }
            "hybrid" => out.push(("hybrid".to_string(), SegmentationParams::hybrid())),
            path => {
                let text = std::fs::read_to_string(path).with_context(|| {
                    format!("--segmenters: {path:?} is not quick, hybrid or a readable JSON file")
                })?;
                let params: SegmentationParams = serde_json::from_str(&text)
                    .with_context(|| format!("{path}: not segmentation parameters"))?;
                out.push(("custom".to_string(), params));
            }
        }
    }
    Ok(out)
}

pub use super::table1::Table1Args;

pub(super) type Item = TrainItem;

/// Load a dataset folder or a JIGSAWS task folder, with a progress bar.
pub(super) fn load_items(path: &Path, task: Option<&str>) -> anyhow::Result<Vec<Item>> {
    let bar = progress_bar(0, "loading");
    let loaded = retrain::load_dataset(path, task, &mut |i, n| {
        bar.set_length(n as u64);
        bar.set_position(i as u64);
        ControlFlow::Continue(())
    })
    .with_context(|| {
        format!(
            "no sessions loaded from {}{}",
            path.display(),
            task.map(|t| format!(" for task {t}")).unwrap_or_default()
        )
    })?;
    bar.finish_and_clear();
    for n in &loaded.notes {
        eprintln!("{n}");
    }
    Ok(loaded.items)
}

/// A retrain's progress on a stderr progress bar.
struct BarReport<'a>(&'a ProgressBar);

impl Report for BarReport<'_> {
    fn stage(&mut self, stage: &str) -> ControlFlow<()> {
        self.0.set_message(stage.to_string());
        ControlFlow::Continue(())
    }
    fn part(&mut self, i: usize, n: usize) -> ControlFlow<()> {
        self.0.set_length(n as u64);
        self.0.set_position(i.saturating_sub(1) as u64);
        ControlFlow::Continue(())
    }
    fn fit(&mut self, p: Progress) -> ControlFlow<()> {
        let _ = p;
        ControlFlow::Continue(())
    }
}

pub(super) fn progress_bar(n: u64, what: &str) -> ProgressBar {
    let b = ProgressBar::new(n);
    if let Ok(s) = ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed}") {
        b.set_style(s.progress_chars("=> "));
    }
    b.set_message(what.to_string());
    b
}

/// Force-state methods compared by `evaluate`: the paper's (every sample on its own) and with the
/// sticky-HMM smoothing.
fn force_methods() -> Vec<(&'static str, Smoothing)> {
    vec![
        ("force_gmm_paper", Smoothing::None),
        ("force_gmm_paper_sticky", Smoothing::Sticky { dwell_s: 2.0 }),
    ]
}

fn fit_force(train: &[&Vec<ArmSeries>], bar: &ProgressBar) -> anyhow::Result<ForceStateModel> {
    let all: Vec<ArmSeries> = train.iter().flat_map(|v| v.iter().cloned()).collect();
    let params = ForceStateParams::default();
    bar.set_message("force gmm");
    let model = params
        .fit(&all, &mut |p| {
            bar.set_message(format!("em {} {:.3}", p.step, p.value.unwrap_or(0.0)));
            ControlFlow::Continue(())
        })
        .context("fitting the force-state GMM")?;
    Ok(model)
}

#[derive(Debug, Serialize)]
struct FoldResult {
    fold: String,
    n_train: usize,
    n_test: usize,
    scores: Scores,
    #[serde(skip_serializing_if = "Option::is_none")]
    emission_weight: Option<f64>,
}

#[derive(Debug, Serialize)]
struct MethodResult {
    task: String,
    method: String,
    protocol: String,
    /// Counts summed over every test session of every fold, then scored.
    pooled: Scores,
    /// Per-session scores averaged.
    mean_per_session: Scores,
    folds: Vec<FoldResult>,
    /// Frame scores of each label, pooled over all test sessions.
    per_label: Vec<LabelScores>,
    #[serde(skip)]
    review: Option<Review>,
}

#[derive(Debug, Serialize)]
struct LabelScores {
    label: String,
    /// Frames whose manual label is this one, and frames predicted as it.
    support: u64,
    predicted: u64,
    precision: Option<f64>,
    recall: Option<f64>,
    f1: Option<f64>,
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

fn evaluate_force(
    task: &str,
    items: &[&Item],
    protocol: Protocol,
    fs: &[Fold],
    config: &ReviewConfig,
) -> anyhow::Result<Vec<MethodResult>> {
    let series = force_series(items)?;
    let labels = LabelSet::new(STATE_NAMES);
    let methods = force_methods();
    let mut trials: Vec<Vec<ReviewTrial>> = vec![Vec::new(); methods.len()];
    let mut fold_results: Vec<Vec<FoldResult>> = (0..methods.len()).map(|_| Vec::new()).collect();
    let bar = progress_bar(fs.len() as u64, "force states");
    for f in fs {
        let train: Vec<&Vec<ArmSeries>> = f.train.iter().map(|&i| &series[i]).collect();
        let model = fit_force(&train, &bar)?;
        for (mi, (_, smoothing)) in methods.iter().enumerate() {
            let mut fold_trials = Vec::new();
            for &i in &f.test {
                for s in &series[i] {
                    let Some(truth) = &s.truth else { continue };
                    let pred = model.states(s, Naming::Statistics, *smoothing)?;
                    fold_trials.push(ReviewTrial {
                        session: format!("{} {}", s.session, s.arm),
                        reference: truth.clone(),
                        other: pred.into_iter().map(Some).collect(),
                        rate_hz: s.rate_hz,
                    });
                }
            }
            if fold_trials.is_empty() {
                continue;
            }
            let r = review(&fold_trials, &labels, config)?;
            fold_results[mi].push(FoldResult {
                fold: f.name.clone(),
                n_train: f.train.len(),
                n_test: f.test.len(),
                scores: Scores::from_agreement(&r.pooled),
                emission_weight: None,
            });
            trials[mi].extend(fold_trials);
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let mut out = Vec::new();
    for (mi, (name, _)) in methods.iter().enumerate() {
        if trials[mi].is_empty() {
            continue;
        }
        let r = review(&trials[mi], &labels, config)?;
        out.push(MethodResult {
            task: task.to_string(),
            method: name.to_string(),
            protocol: protocol.name().to_string(),
            pooled: Scores::from_agreement(&r.pooled),
            mean_per_session: Scores::from_agreement(&r.mean_per_session),
            folds: std::mem::take(&mut fold_results[mi]),
            per_label: per_label(&r),
            review: Some(r),
        });
    }
    Ok(out)
}

fn evaluate_segmentation(
    task: &str,
    items: &[&Item],
    protocol: Protocol,
    fs: &[Fold],
    config: &ReviewConfig,
    method: &str,
    params: &SegmentationParams,
) -> anyhow::Result<Vec<MethodResult>> {
    let labels = surgeme_labels(items);
    let trials: Vec<SegTrial> = items
        .iter()
        .map(|i| seg_trial(i, &labels))
        .collect::<Result<_, _>>()?;
    let mut folds = FoldScores::new(&labels, config);
    let bar = progress_bar(fs.len() as u64, method);
    for f in fs {
        let train: Vec<SegTrial> = f
            .train
            .iter()
            .filter(|&&i| trials[i].truth.is_some())
            .map(|&i| trials[i].clone())
            .collect();
        let model = params
            .fit(&train, &labels, &mut |_| ControlFlow::Continue(()))
            .with_context(|| format!("fitting the segmenter for {task}, fold {}", f.name))?;
        let mut fold_trials = Vec::new();
        for &i in &f.test {
            let t = &trials[i];
            let Some(truth) = &t.truth else { continue };
            let pred = model.segment(&t.features)?;
            fold_trials.push(ReviewTrial {
                session: t.id.clone(),
                reference: truth.clone(),
                other: pred.into_iter().map(Some).collect(),
                rate_hz: t.rate_hz,
            });
        }
        folds.add(
            &f.name,
            train.len(),
            fold_trials,
            Some(model.emission_weight),
        )?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    folds.finish(task, method, protocol)
}

/// One method's cross-validation: the scores of each fold and every test trial, pooled at the end.
struct FoldScores<'a> {
    labels: &'a LabelSet,
    config: &'a ReviewConfig,
    folds: Vec<FoldResult>,
    trials: Vec<ReviewTrial>,
}

impl<'a> FoldScores<'a> {
    fn new(labels: &'a LabelSet, config: &'a ReviewConfig) -> Self {
        FoldScores {
            labels,
            config,
            folds: Vec::new(),
            trials: Vec::new(),
        }
    }

    /// Score a fold's test trials (nothing for a fold without any).
    fn add(
        &mut self,
        fold: &str,
        n_train: usize,
        trials: Vec<ReviewTrial>,
        emission_weight: Option<f64>,
    ) -> anyhow::Result<()> {
        if trials.is_empty() {
            return Ok(());
        }
        let r = review(&trials, self.labels, self.config)?;
        self.folds.push(FoldResult {
            fold: fold.to_string(),
            n_train,
            n_test: trials.len(),
            scores: Scores::from_agreement(&r.pooled),
            emission_weight,
        });
        self.trials.extend(trials);
        Ok(())
    }

    /// The method's result over all folds' test trials (none if no fold had any).
    fn finish(
        self,
        task: &str,
        method: &str,
        protocol: Protocol,
    ) -> anyhow::Result<Vec<MethodResult>> {
        if self.trials.is_empty() {
            return Ok(Vec::new());
        }
        let r = review(&self.trials, self.labels, self.config)?;
        Ok(vec![MethodResult {
            task: task.to_string(),
            method: method.to_string(),
            protocol: protocol.name().to_string(),
            pooled: Scores::from_agreement(&r.pooled),
            mean_per_session: Scores::from_agreement(&r.mean_per_session),
            folds: self.folds,
            per_label: per_label(&r),
            review: Some(r),
        }])
    }
}

/// Issue #5 part 5, second method: DTW-align each test trial to the DTW-GMR reproduction of the
/// fold's expert training trials (lead-in, template and lead-out surgemes) and transfer its
/// surgeme boundaries.
fn evaluate_transfer(
    task: &str,
    items: &[&Item],
    protocol: Protocol,
    fs: &[Fold],
    config: &ReviewConfig,
    groups: &crate::pipeline::features::GroupList,
) -> anyhow::Result<Vec<MethodResult>> {
    fn track_of(i: &Item) -> Option<&Track> {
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
                .with_context(|| format!("generative-model features of {}", i.info.id)),
            _ => Ok(None),
        })
        .collect::<anyhow::Result<_>>()?;
    let mut folds = FoldScores::new(&labels, config);
    let bar = progress_bar(fs.len() as u64, "dtw-gmr transfer");
    for f in fs {
        let annotated: Vec<usize> = f
            .train
            .iter()
            .copied()
            .filter(|&i| gts[i].is_some())
            .collect();
        let experts: Vec<usize> = annotated
            .iter()
            .copied()
            .filter(|&i| items[i].session.meta.skill == Some(crate::session::Skill::Expert))
            .collect();
        let use_idx = if experts.is_empty() {
            annotated
        } else {
            experts
        };
        let train: Vec<GenTrial> = use_idx.iter().filter_map(|&i| gts[i].clone()).collect();
        if train.is_empty() {
            continue;
        }
        let Some(template) = transfer_template(task, &train)? else {
            continue;
        };
        let tpl: Vec<&str> = template.iter().map(String::as_str).collect();
        let model = fit_generative(
            &train,
            &tpl,
            &GenerativeParams::default(),
            None,
            &mut |_| ControlFlow::Continue(()),
        )
        .with_context(|| format!("fitting the DTW-GMR reference of {task}, fold {}", f.name))?;
        let map: Vec<Option<usize>> = model
            .reproduction
            .labels
            .iter()
            .map(|l| labels.index(l))
            .collect();
        let mut fold_trials = Vec::new();
        for &i in &f.test {
            let (Some(g), Some(track)) = (&gts[i], track_of(items[i])) else {
                continue;
            };
            let reference = crate::pipeline::labels::frame_labels(&g.times_ns, track, &labels);
            let pred = model.transfer_labels(&g.data)?;
            fold_trials.push(ReviewTrial {
                session: items[i].info.id.clone(),
                reference,
                other: pred
                    .iter()
                    .map(|&h| map.get(h).copied().flatten())
                    .collect(),
                rate_hz: g.rate_hz(),
            });
        }
        folds.add(&f.name, train.len(), fold_trials, None)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    folds.finish(task, "dtw-gmr-transfer", protocol)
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

pub fn evaluate(a: EvaluateArgs) -> anyhow::Result<()> {
    let groups = super::table1::gmr_features(&a.gmr_features)?;
    let segmenters = parse_segmenters(&a.segmenters)?;
    let items = load_items(&a.dataset, a.task.as_deref())?;
    let config = ReviewConfig {
        tolerance_s: a.tolerance,
    };
    let mut results = Vec::new();
    for task in tasks_of(&items) {
        let its: Vec<&Item> = items.iter().filter(|i| i.task == task).collect();
        let infos: Vec<TrialInfo> = its.iter().map(|i| i.info.clone()).collect();
        let protocol = a
            .protocol
            .unwrap_or(if infos.iter().any(|i| i.role.is_some()) {
                Protocol::Split
            } else {
                Protocol::LeaveOneUserOut
            });
        let fs = folds(&infos, protocol).with_context(|| format!("task {task}"))?;
        if is_force_task(&its) {
            results.extend(evaluate_force(&task, &its, protocol, &fs, &config)?);
        } else {
            for (method, params) in &segmenters {
                results.extend(evaluate_segmentation(
                    &task, &its, protocol, &fs, &config, method, params,
                )?);
            }
            results.extend(evaluate_transfer(
                &task, &its, protocol, &fs, &config, &groups,
            )?);
        }
    }
    if a.json {
        #[derive(Serialize)]
        struct Out<'a> {
            dataset: String,
            tolerance_s: f64,
            results: &'a [MethodResult],
        }
        let out = Out {
            dataset: a.dataset.display().to_string(),
            tolerance_s: a.tolerance,
            results: &results,
        };
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        for r in &results {
            if let Some(rv) = &r.review {
                println!(
                    "{}",
                    format_review(
                        &format!("{} · {} · protocol {}", r.task, r.method, r.protocol),
                        rv
                    )
                );
            }
        }
    }
    Ok(())
}

fn model_root(dataset: &Path) -> PathBuf {
    if dataset.is_file() {
        dataset
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."))
    } else {
        dataset.to_path_buf()
    }
}

/// Fit and save every task's model through `train::retrain` (the same code the TUI runs).
fn train_all(items: &[Item], root: &Path, kind: SegmenterKind) -> anyhow::Result<Retrainer> {
    let mut r = Retrainer::new(Some(root.to_path_buf()), kind.params());
    let bar = progress_bar(1, "training");
    let report = r.retrain(items, RetrainMode::Full, &mut BarReport(&bar))?;
    bar.finish_and_clear();
    for t in &report.tasks {
        match &t.saved_to {
            Some(p) => eprintln!("{} — saved to {}", t.summary, p.display()),
            None => eprintln!("{}", t.summary),
        }
        if let Some(TaskModel::ForceStates(m)) = r.model(&t.task).map(|m| &m.model) {
            for a in &m.models {
                for (c, s) in a.stats.iter().enumerate() {
                    eprintln!(
                        "  cluster {c}: {:<16} mean |f| {:.3} N, mean |v| {:.4} m/s, {:.1} % of samples",
                        STATE_NAMES[a.naming[c]],
                        s.force_norm,
                        s.speed,
                        100.0 * s.share
                    );
                }
            }
        }
    }
    eprintln!("{}", report.summary());
    Ok(r)
}

pub fn train(a: TrainArgs) -> anyhow::Result<()> {
    let groups = super::table1::gmr_features(&a.gmr_features)?;
    let items = load_items(&a.dataset, a.task.as_deref())?;
    let root = model_root(&a.dataset);
    let r = train_all(&items, &root, a.segmenter)?;
    for task in tasks_of(&items) {
        if let Some(TaskModel::Segmenter(_)) = r.model(&task).map(|m| &m.model) {
            train_generative_and_skill(&items, &task, &root, &groups, a.reproduction)?;
        }
    }
    Ok(())
}

/// Fingerprint of the training items (ids, recordings, surgeme tracks) and parameters.
fn fingerprint_gen(kind: &str, params: &impl Serialize, items: &[&Item]) -> Fingerprint {
    let mut f = Fingerprinter::new(kind);
    f.json(params);
    for i in items {
        f.str(&i.info.id).str(&i.session.meta.content_hash);
        if let Some(t) = i.truth.as_ref().and_then(retrain::surgeme_track) {
            for s in &t.segments {
                f.i64s(&[s.start_ns, s.end_ns]).str(&s.label);
            }
        }
    }
    f.finish()
}

/// `train`'s share of paper 000: the surgeme generative model (DTW-GMR and the no-DTW ablation)
/// of the task's 5 training experts and the skill HMMs of its other trials with a known level.
fn train_generative_and_skill(
    items: &[Item],
    task: &str,
    dataset: &Path,
    groups: &crate::pipeline::features::GroupList,
    coverage: super::table1::Coverage,
) -> anyhow::Result<()> {
    use crate::pipeline::skill::SkillParams;
    let its: Vec<&Item> = items.iter().filter(|i| i.task == task).collect();
    let gmr = super::table1::gmr_trials(&its);
    if gmr.is_empty() {
        eprintln!("{task}: no expert trial with a surgeme annotation: no generative model");
        return Ok(());
    }
    let ids: Vec<String> = gmr.iter().map(|i| i.info.id.clone()).collect();
    let (dtw, plain) =
        super::table1::fit_both_over(task, &super::table1::gen_trials(&gmr, groups)?, coverage)?;
    for l in dtw.report.lines() {
        eprintln!("{task}: {l}");
    }
    for (name, m) in [("surgeme_gmr", &dtw), ("surgeme_gmr_nodtw", &plain)] {
        let fp = fingerprint_gen(name, &(&m.params, groups, coverage), &gmr);
        let file = ModelFile::new(
            "surgeme_gmr",
            fp,
            &(&m.params, groups, coverage),
            ids.clone(),
            m.clone(),
        );
        let path = save_model(dataset, &format!("{task}-{name}"), &file)?;
        eprintln!(
            "{task}: {} of {} ({} surgemes, {:.1} s) saved to {}",
            if m.params.dtw {
                "DTW-GMR"
            } else {
                "no-DTW GMR"
            },
            coverage.describe(),
            m.surgemes.len(),
            m.trial_model.total_duration(),
            path.display()
        );
    }
    let others: Vec<&Item> = its
        .iter()
        .copied()
        .filter(|i| i.session.meta.skill.is_some() && !ids.contains(&i.info.id))
        .collect();
    let trials: Vec<crate::pipeline::skill::SkillTrial> = others
        .iter()
        .map(|i| super::table1::skill_trial(i, groups))
        .collect::<anyhow::Result<Vec<_>>>()?
        .into_iter()
        .flatten()
        .collect();
    if trials.is_empty() {
        eprintln!(
            "{task}: no trials with a skill level besides the generative model's: no skill HMMs"
        );
        return Ok(());
    }
    let params = SkillParams::default();
    let refs: Vec<&crate::pipeline::skill::SkillTrial> = trials.iter().collect();
    let clf = params
        .fit(&refs, &dtw.reproduction.channels, &mut |_| {
            ControlFlow::Continue(())
        })
        .with_context(|| format!("fitting the skill HMMs of {task}"))?;
    // The trials are seen from their first label to their last (`retrain::skill_frames`); the
    // tag keeps files of whole-recording HMMs (before session 8) from matching.
    let fp = fingerprint_gen("skill_hmm", &(&params, groups, "task span"), &others);
    let oids = others.iter().map(|i| i.info.id.clone()).collect();
    let file = ModelFile::new("skill_hmm", fp, &params, oids, clf.clone());
    let path = save_model(dataset, &format!("{task}-skill_hmm"), &file)?;
    eprintln!(
        "{task}: skill HMMs ({}) saved to {}",
        clf.levels
            .iter()
            .zip(&clf.n_trials)
            .map(|(l, n)| format!("{} {n} trials", l.name()))
            .collect::<Vec<_>>()
            .join(", "),
        path.display()
    );
    Ok(())
}

/// The surgeme sequence the DTW-GMR transfer reference follows: the vocabulary's template of the
/// task (lead-in, units, lead-out) or the medoid of the training trials' label sequences,
/// whichever describes the training trials better (`template_fit`, training trials only). Real
/// knot-tying trials tie two loops where the template has one (33 of 36 in JIGSAWS); real
/// suturing trials vary so much that their medoid is a worse reference than the template.
fn transfer_template(task: &str, train: &[GenTrial]) -> anyhow::Result<Option<Vec<String>>> {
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
    if let Ok(t) = super::table1::template_for(task, true) {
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
    Ok(best.map(|(_, c)| c))
}

/// The DTW-GMR reference for boundary transfer: the surgemes of `transfer_template` of the
/// task's expert training trials.
fn fit_transfer_model(
    items: &[Item],
    task: &str,
    groups: &crate::pipeline::features::GroupList,
) -> anyhow::Result<Option<crate::pipeline::generative::GenerativeModel>> {
    let its = retrain::train_items(items, task);
    let gmr = super::table1::gmr_trials(&its);
    if gmr.is_empty() {
        return Ok(None);
    }
    let trials = super::table1::gen_trials(&gmr, groups)?;
    let Some(template) = transfer_template(task, &trials)? else {
        return Ok(None);
    };
    let tpl: Vec<&str> = template.iter().map(String::as_str).collect();
    let m = fit_generative(
        &trials,
        &tpl,
        &GenerativeParams::default(),
        None,
        &mut |_| ControlFlow::Continue(()),
    )
    .with_context(|| format!("fitting the DTW-GMR transfer reference of {task}"))?;
    Ok(Some(m))
}

/// Write each session's automatic labels as a read-only track in `<id>.auto.annotation.json`
/// beside the session's recording (or into the models folder for JIGSAWS input).
pub fn segment(a: SegmentArgs) -> anyhow::Result<()> {
    let groups = super::table1::gmr_features(&a.gmr_features)?;
    let items = load_items(&a.dataset, a.task.as_deref())?;
    let root = model_root(&a.dataset);
    let r = train_all(&items, &root, a.segmenter)?;
    let mut transfer = std::collections::BTreeMap::new();
    for task in tasks_of(&items) {
        if let Some(TaskModel::Segmenter(_)) = r.model(&task).map(|m| &m.model) {
            transfer.insert(task.clone(), fit_transfer_model(&items, &task, &groups)?);
        }
    }
    for i in &items {
        let Some(m) = r.model(&i.task) else { continue };
        let mut ann = Annotation::new(
            i.session.meta.id.clone(),
            i.session.meta.content_hash.clone(),
            "auto",
        );
        ann.tracks = retrain::auto_tracks(&m.model, &i.session)?;
        if let Some(Some(g)) = transfer.get(&i.task) {
            let f = extract(&i.session, &groups)?;
            let names = LabelSet::new(g.reproduction.labels.clone());
            let pred: Vec<Option<usize>> =
                g.transfer_labels(&f.data)?.into_iter().map(Some).collect();
            let mut t = Track::new("surgemes (dtw-gmr transfer)", TrackKind::Surgeme, "jigsaws");
            t.read_only = true;
            t.segments = segments_from_labels(&f.times_ns, &pred, &names);
            ann.tracks.push(t);
        }
        let path = if i.session.meta.source.as_os_str().is_empty() {
            crate::train::store::models_dir(&root)
                .join(format!("{}.auto.annotation.json", i.info.id))
        } else {
            crate::annotate::store::annotation_path(&i.session.meta.source, "auto")
        };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        crate::annotate::store::save(&path, &ann, 1, 0, 0)
            .with_context(|| format!("writing {}", path.display()))?;
        let n: usize = ann.tracks.iter().map(|t| t.segments.len()).sum();
        println!("{}: {n} automatic segments → {}", i.info.id, path.display());
    }
    Ok(())
}

pub fn table1(a: Table1Args) -> anyhow::Result<()> {
    super::table1::run(a)
}
