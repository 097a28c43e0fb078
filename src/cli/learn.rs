//! `train`, `segment`, `evaluate`, `table1`: the models headless, on a dataset folder (a
//! `manifest.json` with train / evaluation split) or a JIGSAWS task folder.
use crate::annotate::Annotation;
use crate::core::progress::Progress;
use crate::pipeline::force_states::Naming;
use crate::pipeline::force_states::{
    ArmSeries, ForceStateModel, ForceStateParams, STATE_NAMES, Smoothing,
};
use crate::pipeline::labels::LabelSet;
use crate::pipeline::protocol::{Fold, Protocol, TrialInfo, folds};
use crate::pipeline::review::{Review, ReviewConfig, ReviewTrial, Scores, format_review, review};
use crate::pipeline::segmentation::{SegTrial, SegmentationParams};
use crate::train::retrain::{
    self, Report, RetrainMode, RetrainParams, Retrainer, TaskModel, TrainItem, force_series,
    is_force_task, seg_trial, surgeme_labels, tasks_of,
};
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
}

#[derive(Debug, Args)]
pub struct SegmentArgs {
    /// A dataset folder (with manifest.json) or a JIGSAWS task folder.
    pub dataset: PathBuf,
    /// Only this task.
    #[arg(long)]
    pub task: Option<String>,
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
}

#[derive(Debug, Args)]
pub struct Table1Args {
    pub dataset: PathBuf,
}

type Item = TrainItem;

/// Load a dataset folder or a JIGSAWS task folder, with a progress bar.
fn load_items(path: &Path, task: Option<&str>) -> anyhow::Result<Vec<Item>> {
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

fn progress_bar(n: u64, what: &str) -> ProgressBar {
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
    #[serde(skip)]
    review: Option<Review>,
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
) -> anyhow::Result<Vec<MethodResult>> {
    let labels = surgeme_labels(items);
    let trials: Vec<SegTrial> = items
        .iter()
        .map(|i| seg_trial(i, &labels))
        .collect::<Result<_, _>>()?;
    let params = SegmentationParams::default();
    let mut review_trials = Vec::new();
    let mut fold_results = Vec::new();
    let bar = progress_bar(fs.len() as u64, "segmentation");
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
        if !fold_trials.is_empty() {
            let r = review(&fold_trials, &labels, config)?;
            fold_results.push(FoldResult {
                fold: f.name.clone(),
                n_train: train.len(),
                n_test: fold_trials.len(),
                scores: Scores::from_agreement(&r.pooled),
                emission_weight: Some(model.emission_weight),
            });
            review_trials.extend(fold_trials);
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    if review_trials.is_empty() {
        return Ok(Vec::new());
    }
    let r = review(&review_trials, &labels, config)?;
    Ok(vec![MethodResult {
        task: task.to_string(),
        method: "grammar_hmm".to_string(),
        protocol: protocol.name().to_string(),
        pooled: Scores::from_agreement(&r.pooled),
        mean_per_session: Scores::from_agreement(&r.mean_per_session),
        folds: fold_results,
        review: Some(r),
    }])
}

pub fn evaluate(a: EvaluateArgs) -> anyhow::Result<()> {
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
            results.extend(evaluate_segmentation(&task, &its, protocol, &fs, &config)?);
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
fn train_all(items: &[Item], root: &Path) -> anyhow::Result<Retrainer> {
    let mut r = Retrainer::new(Some(root.to_path_buf()), RetrainParams::default());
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
    let items = load_items(&a.dataset, a.task.as_deref())?;
    train_all(&items, &model_root(&a.dataset))?;
    Ok(())
}

/// Write each session's automatic labels as a read-only track in `<id>.auto.annotation.json`
/// beside the session's recording (or into the models folder for JIGSAWS input).
pub fn segment(a: SegmentArgs) -> anyhow::Result<()> {
    let items = load_items(&a.dataset, a.task.as_deref())?;
    let root = model_root(&a.dataset);
    let r = train_all(&items, &root)?;
    for i in &items {
        let Some(m) = r.model(&i.task) else { continue };
        let mut ann = Annotation::new(
            i.session.meta.id.clone(),
            i.session.meta.content_hash.clone(),
            "auto",
        );
        ann.tracks = retrain::auto_tracks(&m.model, &i.session)?;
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

pub fn table1(_a: Table1Args) -> anyhow::Result<()> {
    anyhow::bail!(
        "`table1` (surgeme GMR reproduction + skill HMMs) is not built in this version; `surgemark evaluate` covers segmentation and force states"
    )
}
