//! `train`, `segment`, `evaluate`: the models headless, on a dataset folder (a `manifest.json`
//! with train / evaluation split) or a JIGSAWS task folder. The protocols and the cross-validation
//! are the library's (`pipeline::protocol`, `train::evaluate`, `train::table1`); this module
//! parses arguments and prints.
use super::{BarReport, DEFAULT_GMR_FEATURES, fit_both, gmr_features, load_items, progress_bar};
use crate::annotate::Annotation;
use crate::annotate::{Track, TrackKind};
use crate::pipeline::features::extract;
use crate::pipeline::force_states::STATE_NAMES;
use crate::pipeline::generative::{GenerativeParams, fit_generative};
use crate::pipeline::labels::{LabelSet, segments_from_labels};
use crate::pipeline::protocol::{Protocol, Provenance, TrialInfo, folds};
use crate::pipeline::review::{ReviewConfig, format_review_marked, review, trial_from_tracks};
use crate::pipeline::segmentation::SegmentationParams;
use crate::train::evaluate::{
    HeldOutTracks, MethodResult, evaluate_force, evaluate_segmentation, evaluate_transfer,
    held_out_tracks_of_folds,
};
use crate::train::retrain::{
    self, RetrainMode, RetrainParams, Retrainer, TaskModel, TrainItem, gen_trials, gmr_experts,
    is_force_task, tasks_of,
};
use crate::train::store::{Fingerprint, Fingerprinter, ModelFile, save_model};
use crate::train::table1::{Coverage, skill_trial};
use anyhow::Context;
use clap::Args;
use serde::Serialize;
use std::collections::BTreeMap;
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
    #[arg(long, value_name = "LIST", default_value = DEFAULT_GMR_FEATURES)]
    pub gmr_features: String,
    /// What the saved generative model reproduces (as `surgemark table1 --reproduction`): the
    /// whole recording, lead-in + template + lead-out, or the template only.
    #[arg(long, value_enum, default_value_t = Coverage::Whole)]
    pub reproduction: Coverage,
    /// The segmenter to fit: `quick` (grammar HMM, Gaussian emissions; what the TUI retrains) or
    /// `hybrid` (MLP frame classifier + grammar HMM; seconds to a minute a task).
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
                SegmenterKind::Quick => SegmentationParams::quick(),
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
    #[arg(long, value_name = "LIST", default_value = DEFAULT_GMR_FEATURES)]
    pub gmr_features: String,
    /// Give labelled training sessions the full model's tracks too (in-sample: the model was
    /// trained on them) instead of their held-out tracks (the model of the fold that left their
    /// surgeon out).
    #[arg(long)]
    pub in_sample: bool,
    /// Print one JSON object instead of one line per session.
    #[arg(long)]
    pub json: bool,
    /// The segmenter to fit (as `surgemark train --segmenter`).
    #[arg(long, value_enum, default_value_t = SegmenterKind::Quick)]
    pub segmenter: SegmenterKind,
    /// Complete the sessions of FILE from their taps instead of decoding them freely: FILE is
    /// `{"sessions": {"<id>": [{"time_ns": …, "label": "G3"}, …]}}` on the annotation files'
    /// clock; each tap becomes one segment containing it, the model placing the edges (forced
    /// alignment), held out as the other tracks.
    #[arg(long, value_name = "FILE")]
    pub taps: Option<PathBuf>,
    #[command(flatten)]
    pub sharding: super::shard::ShardArgs,
}

/// The taps file of `segment --taps`.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct TapsFile {
    sessions: BTreeMap<String, Vec<retrain::TimedTap>>,
}

fn read_taps(path: &Path) -> anyhow::Result<BTreeMap<String, Vec<retrain::TimedTap>>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let f: TapsFile = serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: not a taps file ({{\"sessions\": {{\"<id>\": [{{\"time_ns\": …, \"label\": \"G3\"}}]}}}})",
            path.display()
        )
    })?;
    Ok(f.sessions)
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
    #[arg(long, value_name = "LIST", default_value = DEFAULT_GMR_FEATURES)]
    pub gmr_features: String,
    /// Segmenters to evaluate, comma-separated: `quick` (grammar HMM with Gaussian emissions,
    /// what the TUI retrains), `hybrid` (MLP frame classifier + grammar HMM), or a JSON file of
    /// `SegmentationParams` (reported as method `custom`).
    #[arg(long, value_name = "LIST", default_value = "quick,hybrid")]
    pub segmenters: String,
    /// Also draw figures into DIR: per test session its manual labels and each method's held-out
    /// labels with their disagreements (`<task>-<session>-ribbons`), per method the row-normalised
    /// confusion matrix (`<task>-<method>-confusion`).
    #[arg(long, value_name = "DIR")]
    pub plot: Option<PathBuf>,
    /// File format of the `--plot` figures.
    #[arg(long, value_enum, default_value_t = crate::figure::Format::Svg)]
    pub plot_format: crate::figure::Format,
    /// Also report the correction effort of each method's held-out labels: the edit operations
    /// (relabel 1, missed segment 2, invented segment 1, boundary moved 1) that turn them into the
    /// manual track, as a fraction of annotating from scratch (2 per segment); a boundary off by
    /// more than each of these tolerances (seconds, comma-separated) is moved.
    #[arg(long, value_name = "SECONDS", num_args = 0..=1, default_missing_value = "0.5")]
    pub effort: Option<String>,
    /// Also complete each held-out session from seeded taps (one at a random frame inside each
    /// manual segment) with every segmenter of `--segmenters`, and report the completed tracks'
    /// accuracy and boundary errors beside edges midway between the taps.
    #[arg(long)]
    pub taps: bool,
    /// Seed of the taps and of the learning curve's draws.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also train on k annotated trials of the other folds (seeded draws, `--repeats` each) for
    /// each k of LIST (e.g. 1,3,8) and report accuracy, edit and effort (at 0.5 s) for each k.
    #[arg(long, value_name = "LIST")]
    pub learning_curve: Option<String>,
    /// Draws per fold and k of `--learning-curve`.
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Also report the calibration of the segment confidences: held-out frame accuracy of the
    /// automatic segments per confidence bin.
    #[arg(long)]
    pub calibration: bool,
    /// Move one arm's tool-tip positions of every held-out session by a constant offset before it
    /// is segmented, `ARM:dx,dy,dz` in metres (e.g. `PSM1:0.02,0,0`; repeat the flag for both
    /// arms): how the segmenters fare on a new set-up (another port placement or robot frame).
    /// The training sessions are not moved.
    #[arg(long, value_name = "ARM:DX,DY,DZ", value_parser = crate::train::evaluate::PositionShift::parse)]
    pub shift_positions: Vec<crate::train::evaluate::PositionShift>,
    #[command(flatten)]
    pub sharding: super::shard::ShardArgs,
}

fn parse_list<T: std::str::FromStr>(what: &str, list: &str) -> anyhow::Result<Vec<T>> {
    list.split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<T>()
                .map_err(|_| anyhow::anyhow!("{what}: {s:?} is not a number"))
        })
        .collect()
}

/// What `evaluate --effort / --taps / --learning-curve / --calibration` add, per task and method.
#[derive(Debug, Default, Serialize)]
struct AssistReport {
    #[serde(skip_serializing_if = "Vec::is_empty")]
    effort: Vec<(String, String, crate::train::assist::EffortSummary)>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    taps: Vec<crate::train::assist::TapsResult>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    learning_curve: Vec<(String, String, Vec<crate::train::assist::CurvePoint>)>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    calibration: Vec<(String, String, Vec<crate::train::assist::CalibrationBin>)>,
}

fn print_assist(r: &AssistReport) {
    for (task, method, e) in &r.effort {
        println!(
            "{task} · {method} · effort at {} s: {:.3} of scratch ({} of {} operations: {} relabels, {} missed, {} invented, {} moves of {} matched boundaries){}",
            e.tolerance_s,
            e.fraction,
            e.cost,
            e.scratch,
            e.operations.substitutions,
            e.operations.missed,
            e.operations.invented,
            e.operations.moves,
            e.operations.matched_boundaries,
            e.worst_fold
                .as_ref()
                .map(|(f, x)| format!("; worst {f}: {x:.3}"))
                .unwrap_or_default()
        );
        let folds: Vec<String> = e
            .per_fold
            .iter()
            .map(|(f, x)| format!("{f} {x:.3}"))
            .collect();
        println!("  per fold: {}", folds.join(", "));
    }
    for t in &r.taps {
        let b = &t.boundary_errors;
        let m = &t.midway_boundary_errors;
        println!(
            "{} · {} · taps (seed {}, {}): accuracy {:.1} %, edit {:.1}, boundary error mean {:.3} s, median {:.3} s, p90 {:.3} s, {:.1} % within 0.5 s ({} boundaries); midway between taps: {:.1} %, mean {:.3} s, median {:.3} s",
            t.task,
            t.method,
            t.seed,
            t.protocol,
            100.0 * t.pooled.accuracy,
            100.0 * t.pooled.edit,
            b.mean_s,
            b.median_s,
            b.p90_s,
            100.0 * b.within_0_5_s,
            b.boundaries,
            100.0 * t.midway.accuracy,
            m.mean_s,
            m.median_s
        );
        let folds: Vec<String> = t
            .per_fold
            .iter()
            .map(|(f, a, e)| format!("{f} {:.1} % / {e:.2} s", 100.0 * a))
            .collect();
        println!("  per fold: {}", folds.join(", "));
    }
    for (task, method, pts) in &r.learning_curve {
        for p in pts {
            println!(
                "{task} · {method} · {} training trials ({} draws per fold): accuracy {:.1} %, edit {:.1}, effort {:.3}{}{}",
                p.k,
                p.repeats,
                100.0 * p.accuracy,
                100.0 * p.edit,
                p.effort,
                p.worst_fold
                    .as_ref()
                    .map(|(f, x)| format!("; worst {f}: {x:.3}"))
                    .unwrap_or_default(),
                if p.short_folds > 0 {
                    format!(" ({} folds had fewer trials)", p.short_folds)
                } else {
                    String::new()
                }
            );
            if let Some(x) = &p.other {
                println!(
                    "    (decoded with the {} grammar; with the {}: accuracy {:.1} %, edit {:.1}, effort {:.3}{})",
                    p.grammar,
                    x.grammar,
                    100.0 * x.accuracy,
                    100.0 * x.edit,
                    x.effort,
                    x.worst_fold
                        .as_ref()
                        .map(|(f, v)| format!("; worst {f}: {v:.3}"))
                        .unwrap_or_default()
                );
            }
        }
    }
    for (task, method, bins) in &r.calibration {
        println!("{task} · {method} · confidence calibration (held out):");
        for b in bins {
            println!(
                "  [{:+.1}, {:+.1}): {:>4} segments, {:>6} frames, accuracy {}",
                b.lo,
                b.hi,
                b.segments,
                b.frames,
                b.accuracy
                    .map(|a| format!("{:.1} %", 100.0 * a))
                    .unwrap_or_else(|| "–".into())
            );
        }
    }
}

/// `evaluate --plot DIR`: the ribbon figures and confusion matrices of `results`.
fn write_evaluation_figures(
    dir: &Path,
    results: &[MethodResult],
    format: crate::figure::Format,
) -> anyhow::Result<()> {
    use crate::figure::evaluation::{confusion_figure, ribbon_figures};
    use crate::figure::{render_confusion, render_session};
    let v = crate::annotate::vocab::Vocabularies::load_default()
        .unwrap_or_else(|_| crate::annotate::vocab::Vocabularies::builtin());
    let ext = format.extension();
    let mut n = 0;
    for (stem, fig) in ribbon_figures(results, &v) {
        let path = dir.join(format!("{stem}.{ext}"));
        let bytes =
            render_session(&fig, format).with_context(|| format!("drawing {}", path.display()))?;
        super::plot::write_figure(&path, &bytes)?;
        n += 1;
    }
    for (stem, fig) in results.iter().filter_map(confusion_figure) {
        let path = dir.join(format!("{stem}.{ext}"));
        let bytes = render_confusion(&fig, format)
            .with_context(|| format!("drawing {}", path.display()))?;
        super::plot::write_figure(&path, &bytes)?;
        n += 1;
    }
    eprintln!("{n} figures written to {}", dir.display());
    Ok(())
}

/// The segmenters `evaluate --segmenters` names: (method name, parameters).
fn parse_segmenters(list: &str) -> anyhow::Result<Vec<(String, SegmentationParams)>> {
    let mut out = Vec::new();
    for item in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        match item {
            "quick" | "grammar_hmm" => {
                out.push(("grammar_hmm".to_string(), SegmentationParams::quick()))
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

pub fn evaluate(a: EvaluateArgs) -> anyhow::Result<()> {
    if a.sharding.merge {
        let m = super::shard::merge_evaluation(&a)?;
        return report_evaluation(
            &a,
            &m.dataset,
            m.tolerance_s,
            m.results,
            AssistReport::default(),
        );
    }
    let groups = gmr_features(&a.gmr_features)?;
    let segmenters = parse_segmenters(&a.segmenters)?;
    let items = load_items(&a.dataset, a.task.as_deref())?;
    let mut sharded = super::shard::EvaluateShard::start(&a, &items, &segmenters)?;
    let config = ReviewConfig {
        tolerance_s: a.tolerance,
    };
    if let Some(l) = &a.effort {
        // Checked before any work; used by `report_evaluation`.
        parse_list::<f64>("--effort", l)?;
    }
    let curve_ks: Vec<usize> = match &a.learning_curve {
        Some(l) => parse_list("--learning-curve", l)?,
        None => Vec::new(),
    };
    let mut assist = AssistReport::default();
    let mut results: Vec<MethodResult> = Vec::new();
    for task in tasks_of(&items) {
        let its: Vec<&TrainItem> = items.iter().filter(|i| i.task == task).collect();
        let infos: Vec<TrialInfo> = its.iter().map(|i| i.info.clone()).collect();
        let protocol = a
            .protocol
            .unwrap_or(if infos.iter().any(|i| i.role.is_some()) {
                Protocol::Split
            } else {
                Protocol::LeaveOneUserOut
            });
        let fs = folds(&infos, protocol).with_context(|| format!("task {task}"))?;
        let fs = match &mut sharded {
            Some(sh) => {
                let methods: Vec<String> = if is_force_task(&its) {
                    crate::train::evaluate::force_methods()
                        .iter()
                        .map(|(m, _)| m.to_string())
                        .collect()
                } else {
                    let mut m: Vec<String> = segmenters.iter().map(|(m, _)| m.clone()).collect();
                    m.push("dtw-gmr-transfer".into());
                    m
                };
                sh.take_folds(&task, &fs, methods)
            }
            None => fs,
        };
        let bar = progress_bar(fs.len() as u64, "evaluating");
        let mut report = BarReport(&bar);
        if is_force_task(&its) {
            results.extend(
                evaluate_force(&task, &its, protocol, &fs, &config, &mut report)
                    .with_context(|| format!("evaluating the force states of {task}"))?,
            );
        } else {
            for (method, params) in &segmenters {
                results.extend(
                    evaluate_segmentation(
                        &task,
                        &its,
                        protocol,
                        &fs,
                        &config,
                        method,
                        params,
                        &a.shift_positions,
                        &mut report,
                    )
                    .with_context(|| format!("evaluating the {method} segmenter of {task}"))?,
                );
                use crate::train::assist as ta;
                if a.taps
                    && let Some(t) = ta::evaluate_taps(
                        &task,
                        &its,
                        protocol,
                        &fs,
                        &config,
                        method,
                        params,
                        a.seed,
                        &mut report,
                    )
                    .with_context(|| format!("completing taps with the {method} segmenter"))?
                {
                    assist.taps.push(t);
                }
                if !curve_ks.is_empty() {
                    let pts = ta::learning_curve(
                        &task,
                        &its,
                        &fs,
                        &config,
                        params,
                        &curve_ks,
                        a.repeats,
                        a.seed,
                        0.5,
                        &mut report,
                    )
                    .with_context(|| format!("learning curve of the {method} segmenter"))?;
                    assist
                        .learning_curve
                        .push((task.clone(), method.clone(), pts));
                }
                if a.calibration {
                    let bins = ta::calibration(&task, &its, &fs, params, &mut report)
                        .with_context(|| format!("calibration of the {method} segmenter"))?;
                    assist
                        .calibration
                        .push((task.clone(), method.clone(), bins));
                }
            }
            results.extend(
                evaluate_transfer(&task, &its, protocol, &fs, &config, &groups, &mut report)
                    .with_context(|| format!("evaluating the DTW-GMR transfer of {task}"))?,
            );
        }
        bar.finish_and_clear();
    }
    if let Some(sh) = sharded {
        return sh.write(&results);
    }
    report_evaluation(
        &a,
        &a.dataset.display().to_string(),
        a.tolerance,
        results,
        assist,
    )
}

/// The figures (`--plot`), the effort (`--effort`) and the printed report of `evaluate`, of one
/// run or of merged shards.
fn report_evaluation(
    a: &EvaluateArgs,
    dataset: &str,
    tolerance_s: f64,
    results: Vec<MethodResult>,
    mut assist: AssistReport,
) -> anyhow::Result<()> {
    let effort_tols: Vec<f64> = match &a.effort {
        Some(l) => parse_list("--effort", l)?,
        None => Vec::new(),
    };
    if let Some(dir) = &a.plot {
        write_evaluation_figures(dir, &results, a.plot_format)?;
    }
    for r in &results {
        for &tol in &effort_tols {
            assist.effort.push((
                r.task.clone(),
                r.method.clone(),
                crate::train::assist::effort_summary(r, tol),
            ));
        }
    }
    if a.json {
        #[derive(Serialize)]
        struct Out<'a> {
            dataset: String,
            tolerance_s: f64,
            results: &'a [MethodResult],
            #[serde(flatten)]
            assist: &'a AssistReport,
        }
        let out = Out {
            dataset: dataset.to_string(),
            tolerance_s,
            results: &results,
            assist: &assist,
        };
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        for r in &results {
            if let Some(rv) = &r.review {
                println!(
                    "{}",
                    format_review_marked(
                        &format!("{} · {} · protocol {}", r.task, r.method, r.protocol),
                        rv,
                        &r.marks(),
                    )
                );
            }
        }
        print_assist(&assist);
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
fn train_all(items: &[TrainItem], root: &Path, kind: SegmenterKind) -> anyhow::Result<Retrainer> {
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
    let groups = gmr_features(&a.gmr_features)?;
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
fn fingerprint_gen(kind: &str, params: &impl Serialize, items: &[&TrainItem]) -> Fingerprint {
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
    items: &[TrainItem],
    task: &str,
    dataset: &Path,
    groups: &crate::pipeline::features::GroupList,
    coverage: Coverage,
) -> anyhow::Result<()> {
    use crate::pipeline::skill::SkillParams;
    let its: Vec<&TrainItem> = items.iter().filter(|i| i.task == task).collect();
    let gmr = gmr_experts(&its);
    if gmr.is_empty() {
        eprintln!("{task}: no expert trial with a surgeme annotation: no generative model");
        return Ok(());
    }
    let ids: Vec<String> = gmr.iter().map(|i| i.info.id.clone()).collect();
    let (dtw, plain) = fit_both(task, &gen_trials(&gmr, groups)?, coverage)?;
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
    let others: Vec<&TrainItem> = its
        .iter()
        .copied()
        .filter(|i| i.session.meta.skill.is_some() && !ids.contains(&i.info.id))
        .collect();
    let trials: Vec<crate::pipeline::skill::SkillTrial> = others
        .iter()
        .map(|i| skill_trial(i, groups))
        .collect::<Result<Vec<_>, _>>()?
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

/// The DTW-GMR reference for boundary transfer: lead-in, template and lead-out surgemes of the
/// task's expert training trials, with their ids.
fn fit_transfer_model(
    items: &[TrainItem],
    task: &str,
    groups: &crate::pipeline::features::GroupList,
) -> anyhow::Result<Option<(crate::pipeline::generative::GenerativeModel, Vec<String>)>> {
    let its = retrain::train_items(items, task);
    let gmr = gmr_experts(&its);
    if gmr.is_empty() {
        return Ok(None);
    }
    let trials = gen_trials(&gmr, groups)?;
    let Some(template) = crate::train::evaluate::transfer_template(task, &trials) else {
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
    Ok(Some((m, gmr.iter().map(|i| i.info.id.clone()).collect())))
}

/// One automatic track `segment` wrote: where it comes from and, when the session has a manual
/// track of the same kind, its frame accuracy against it.
#[derive(Debug, Serialize, serde::Deserialize)]
pub(super) struct SegmentedTrack {
    track: String,
    segments: usize,
    held_out: bool,
    /// "held out (leave-one-user-out, user B)", "in-sample (a training session)", ...
    provenance: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    fold: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    accuracy: Option<f64>,
}

#[derive(Debug, Serialize, serde::Deserialize)]
pub(super) struct SegmentedSession {
    pub(super) session: String,
    task: String,
    path: String,
    tracks: Vec<SegmentedTrack>,
    /// How far the session is from the trials of the segmenter that made its surgeme track
    /// (`pipeline::novelty`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    novelty: Option<crate::pipeline::novelty::NamedNovelty>,
}

/// The manual track an automatic one is scored against: `surgemes` for the surgeme tracks, the
/// arm's force-state track (`force_states PSM1`, or `force_states` for PSM1) for force states.
fn manual_reference<'a>(truth: &'a Annotation, auto: &Track) -> Option<&'a Track> {
    let found = match auto.kind {
        TrackKind::ForceState => {
            let base = auto.name.trim_end_matches(" (auto)");
            truth.track(base).or_else(|| {
                (base.ends_with("PSM1"))
                    .then(|| truth.track(crate::annotate::FORCE_TRACK))
                    .flatten()
            })
        }
        _ => retrain::surgeme_track(truth),
    };
    found.filter(|t| !t.segments.is_empty() && !t.read_only)
}

/// Frame accuracy of `auto` against `reference` at 10 Hz over the reference's labelled span.
fn accuracy_against(id: &str, reference: &Track, auto: &Track) -> anyhow::Result<Option<f64>> {
    let (Some(first), Some(last)) = (reference.segments.first(), reference.segments.last()) else {
        return Ok(None);
    };
    let step = 100_000_000;
    let times: Vec<i64> = (0..)
        .map(|k| first.start_ns + k * step)
        .take_while(|t| *t < last.end_ns)
        .collect();
    let labels = LabelSet::from_tracks([reference, auto]);
    let t = trial_from_tracks(id, first.start_ns, &times, 10.0, reference, auto, &labels);
    let r = review(&[t], &labels, &ReviewConfig::default())
        .with_context(|| format!("scoring the automatic track of {id}"))?;
    Ok(Some(r.pooled.accuracy))
}

/// Write each session's automatic labels as read-only tracks in `<id>.auto.annotation.json`
/// beside the session's recording (or into the models folder for JIGSAWS input). A labelled
/// training session gets the tracks of the model that left it out (`train::evaluate::
/// held_out_tracks`: its surgeon's fold), unless `--in-sample`; every line says which, with the
/// accuracy against the session's manual track where it has one.
pub fn segment(a: SegmentArgs) -> anyhow::Result<()> {
    if a.sharding.merge {
        let (dataset, rows) = super::shard::merge_segment(&a)?;
        if !a.json {
            rows.iter().for_each(print_segmented);
        }
        return print_segment_json(&a, &dataset, &rows);
    }
    let groups = gmr_features(&a.gmr_features)?;
    let items = load_items(&a.dataset, a.task.as_deref())?;
    let root = model_root(&a.dataset);
    let r = train_all(&items, &root, a.segmenter)?;
    let mut transfer = BTreeMap::new();
    let mut held_out: BTreeMap<String, HeldOutTracks> = BTreeMap::new();
    let params = a.segmenter.params();
    let taps = match &a.taps {
        Some(p) => read_taps(p)?,
        None => BTreeMap::new(),
    };
    let unknown: Vec<&String> = taps
        .keys()
        .filter(|id| !items.iter().any(|i| &i.info.id == *id))
        .collect();
    if !unknown.is_empty() {
        anyhow::bail!(
            "{}: sessions not in the dataset: {}",
            a.taps.as_deref().unwrap_or(Path::new("")).display(),
            unknown
                .iter()
                .map(|s| s.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let sharded = super::shard::SegmentShard::start(&a, &items, &|t| r.model(t).is_some(), &taps)?;
    for task in tasks_of(&items) {
        if sharded
            .as_ref()
            .is_some_and(|sh| !sh.owns_task(&items, &task))
        {
            continue;
        }
        if let Some(TaskModel::Segmenter(_)) = r.model(&task).map(|m| &m.model) {
            transfer.insert(task.clone(), fit_transfer_model(&items, &task, &groups)?);
        }
        if !a.in_sample && r.model(&task).is_some() {
            let its = retrain::train_items(&items, &task);
            let bar = progress_bar(1, "held out");
            let keep = |fold: &str| sharded.as_ref().is_none_or(|sh| sh.owns_fold(&task, fold));
            let h =
                held_out_tracks_of_folds(&task, &its, &params, &taps, &keep, &mut BarReport(&bar))
                    .with_context(|| format!("held-out predictions of {task}"))?;
            bar.finish_and_clear();
            held_out.insert(task, h);
        }
    }
    let mut rows = Vec::new();
    for (k, i) in items.iter().enumerate() {
        if sharded.as_ref().is_some_and(|sh| !sh.owns_item(k)) {
            continue;
        }
        let Some(m) = r.model(&i.task) else { continue };
        let mut ann = Annotation::new(
            i.session.meta.id.clone(),
            i.session.meta.content_hash.clone(),
            "auto",
        );
        let held = held_out
            .get(&i.task)
            .and_then(|h| h.sessions.get(&i.info.id));
        let mut provenance = Vec::new();
        let segmenter = match (held.and_then(|h| h.model), held_out.get(&i.task), &m.model) {
            (Some(k), Some(h), _) => h.models.get(k),
            (None, _, TaskModel::Segmenter(s)) if held.is_none() => Some(s.as_ref()),
            _ => None,
        };
        let novelty = match segmenter {
            Some(s) => retrain::session_novelty(s, &i.session)?,
            None => None,
        };
        match held {
            Some(h) => {
                ann.tracks = h.tracks.clone();
                provenance.extend(h.tracks.iter().map(|_| h.provenance.clone()));
            }
            None => {
                ann.tracks = match (&m.model, taps.get(&i.info.id)) {
                    (TaskModel::Segmenter(s), Some(t)) => {
                        vec![retrain::surgeme_auto_track(s, &i.session, Some(t))?]
                    }
                    (model, _) => retrain::auto_tracks(model, &i.session)?,
                };
                let p = Provenance::of_model(&i.info.id, &m.trained_on);
                provenance.extend(ann.tracks.iter().map(|_| p.clone()));
            }
        }
        if let Some(Some((g, experts))) = transfer.get(&i.task) {
            let f = extract(&i.session, &groups)?;
            let names = LabelSet::new(g.reproduction.labels.clone());
            let pred: Vec<Option<usize>> =
                g.transfer_labels(&f.data)?.into_iter().map(Some).collect();
            let mut t = Track::new("surgemes (dtw-gmr transfer)", TrackKind::Surgeme, "jigsaws");
            t.read_only = true;
            t.segments = segments_from_labels(&f.times_ns, &pred, &names);
            ann.tracks.push(t);
            provenance.push(Provenance::of_model(&i.info.id, experts));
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
        let mut tracks = Vec::new();
        for (t, p) in ann.tracks.iter().zip(&provenance) {
            let accuracy = match i.truth.as_ref().and_then(|tr| manual_reference(tr, t)) {
                Some(reference) => accuracy_against(&i.info.id, reference, t)?,
                None => None,
            };
            tracks.push(SegmentedTrack {
                track: t.name.clone(),
                segments: t.segments.len(),
                held_out: p.is_held_out(),
                provenance: p.describe(),
                fold: p.fold().map(str::to_string),
                accuracy,
            });
        }
        let row = SegmentedSession {
            session: i.info.id.clone(),
            task: i.task.clone(),
            path: path.display().to_string(),
            tracks,
            novelty,
        };
        if !a.json && sharded.is_none() {
            print_segmented(&row);
        }
        rows.push((k, row));
    }
    if let Some(sh) = sharded {
        return sh.write(rows);
    }
    let rows: Vec<SegmentedSession> = rows.into_iter().map(|(_, r)| r).collect();
    print_segment_json(&a, &a.dataset.display().to_string(), &rows)
}

/// `segment`'s lines of one session.
fn print_segmented(row: &SegmentedSession) {
    let n: usize = row.tracks.iter().map(|t| t.segments).sum();
    println!("{}: {n} automatic segments → {}", row.session, row.path);
    for t in &row.tracks {
        println!(
            "  {}: {} segments, {}{}",
            t.track,
            t.segments,
            t.provenance,
            t.accuracy
                .map(|x| format!(", accuracy {x:.3} against the manual track"))
                .unwrap_or_default()
        );
    }
    if let Some(n) = &row.novelty {
        println!("  {}", n.describe());
    }
}

/// `segment --json`'s object (nothing without `--json`).
fn print_segment_json(
    a: &SegmentArgs,
    dataset: &str,
    rows: &[SegmentedSession],
) -> anyhow::Result<()> {
    if a.json {
        #[derive(Serialize)]
        struct Out<'a> {
            dataset: String,
            sessions: &'a [SegmentedSession],
        }
        let out = Out {
            dataset: dataset.to_string(),
            sessions: rows,
        };
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    Ok(())
}
