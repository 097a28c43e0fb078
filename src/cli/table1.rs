//! `surgemark table1 DATASET`: paper 000's Table I for the data given. Per task the surgeme
//! generative model is trained on 5 expert trials (the manifest's training experts, or the first 5
//! expert trials by id), once with DTW and once without; one skill HMM per level is trained on the
//! other trials of each level; each reproduction is classified by the maximum log-likelihood. The
//! generative model's own demonstrations are classified by the same HMMs (they are held out of
//! them), and a leave-one-user-out skill accuracy over the task's trials follows.
//!
//! The skill HMMs see each trial from its first surgeme label to its last
//! (`retrain::skill_frames`; a trial without labels, whole), and the duration term's T is that
//! span: the unlabelled start and end are the recorder's time, not the surgeon's. A reproduction
//! is scored the same way, on its task part (`SkillClassifier::classify_reproduction`). It covers
//! the whole recording by default (`--reproduction whole`: two pseudo-surgemes from the experts'
//! own unlabelled frames around lead-in + template + lead-out, which the TUI draws over the
//! recordings); `--reproduction full` leaves the unlabelled frames out (the same task part),
//! `--reproduction template` gives the paper's 16 surgemes only, scored without the duration
//! term. Measured over seeds 1–260 of the simulated paper protocol in README.md (issue #5).
use super::{DEFAULT_GMR_FEATURES, fit_both, gmr_features, load_items};
use crate::pipeline::protocol::HeldOutScheme;
use crate::pipeline::skill::{DurationTerm, SkillParams, SkillScore, SkillTrial};
use crate::session::Skill;
use crate::train::retrain::{TrainItem, gen_trials, gmr_experts, is_force_task, tasks_of};
use crate::train::table1::{Coverage, skill_held_out, skill_trial};
use anyhow::{Context, bail};
use clap::Args;
use serde::Serialize;
use std::ops::ControlFlow;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct Table1Args {
    /// A dataset folder (with manifest.json) or a JIGSAWS task folder.
    pub dataset: PathBuf,
    /// Only this task.
    #[arg(long)]
    pub task: Option<String>,
    /// Skill classifier: `gesture` (per-gesture features of the trial's surgeme track and a
    /// linear SVM, C by nested leave-one-user-out; docs/skill-real.md), `gesture_lda` (the same
    /// features, shrinkage LDA), or one of the per-level HMM variants: default (=
    /// displacement), paper, paper_normalised, speeds, speeds_normalised_log, speeds_lowband,
    /// speeds_lowband_log, tempo, displacement; `all` compares the HMM variants.
    #[arg(long, default_value = "gesture")]
    pub skill: String,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// What the reproduction covers: `whole` (the whole recording: unlabelled start,
    /// lead-in + template + lead-out, unlabelled end), `full` (without the unlabelled start and
    /// end) or `template` (the paper's 16 surgemes only). The skill HMMs score the task part of
    /// `whole` and `full` (first label to last, as they see the trials).
    #[arg(long, value_enum, default_value_t = Coverage::Whole)]
    pub reproduction: Coverage,
    /// Spatial features of the generative model and the skill HMMs, comma-separated arm + group.
    #[arg(long, value_name = "LIST", default_value = DEFAULT_GMR_FEATURES)]
    pub gmr_features: String,
}

/// One Table I row.
#[derive(Debug, Serialize)]
pub struct Table1Row {
    pub task: String,
    pub skill_features: String,
    pub reproduction: Coverage,
    pub dtw: bool,
    /// Per level ln P(O | HMM) + ln p(T | level) (or the HMM's alone without a duration term).
    pub log_likelihoods: Vec<(Skill, f64)>,
    /// Per level the duration part ln p(T | level); empty without a duration term.
    pub duration_log_likelihoods: Vec<(Skill, f64)>,
    pub predicted: Skill,
}

#[derive(Debug, Serialize)]
pub struct LouoLine {
    pub task: String,
    pub skill_features: String,
    /// Every trial classified by HMMs that saw none of its surgeon's trials.
    pub held_out: bool,
    pub accuracy: f64,
    pub correct: usize,
    pub total: usize,
    pub confusion: [[usize; 3]; 3],
}

/// The generative model's own demonstrations (its expert trials, which the skill HMMs never
/// see) classified by the same HMMs: a reproduction can only be as expert-like as what it
/// reproduces, so where they do not read expert, neither should a faithful reproduction.
#[derive(Debug, Serialize)]
pub struct DemonstrationsLine {
    pub task: String,
    pub skill_features: String,
    /// Per demonstration its id and the class it reads as.
    pub predicted: Vec<(String, Skill)>,
    /// How many of them read expert.
    pub expert: usize,
}

fn quiet(_: crate::core::progress::Progress) -> ControlFlow<()> {
    ControlFlow::Continue(())
}

/// The gesture-wise model of `--skill gesture` / `gesture_lda`.
fn gesture_params(name: &str) -> Option<crate::pipeline::gesture_skill::GestureSkillParams> {
    use crate::pipeline::gesture_skill::GestureSkillParams;
    match name {
        "gesture" => Some(GestureSkillParams::default()),
        "gesture_lda" => Some(GestureSkillParams::lda()),
        _ => None,
    }
}

/// A row: per level the total, and `[duration part]` where the classifier has a duration term.
fn fmt_row(task: &str, row: &Table1Row) -> String {
    let mut s = format!("{task:<16} {:<7}", if row.dtw { "DTW" } else { "no DTW" });
    for level in Skill::ALL {
        let part = |v: &[(Skill, f64)]| v.iter().find(|(l, _)| *l == level).map(|(_, x)| *x);
        let cell = match (
            part(&row.log_likelihoods),
            part(&row.duration_log_likelihoods),
        ) {
            (Some(v), Some(d)) => format!("{v:.1} [{d:+.1}]"),
            (Some(v), None) => format!("{v:.1}"),
            (None, _) => "—".to_string(),
        };
        s.push_str(&format!(" {cell:>20}"));
    }
    s.push_str(&format!("  {}", row.predicted.name()));
    s
}

pub fn run(a: Table1Args) -> anyhow::Result<()> {
    let groups = gmr_features(&a.gmr_features)?;
    let items = load_items(&a.dataset, a.task.as_deref())?;
    if let Some(params) = gesture_params(&a.skill) {
        return super::table1_gesture::run(&a, &groups, &items, &params);
    }
    let variants: Vec<String> = if a.skill == "all" {
        SkillParams::VARIANTS
            .iter()
            .map(|s| s.to_string())
            .collect()
    } else {
        if SkillParams::variant(&a.skill).is_none() {
            bail!(
                "unknown --skill {}: use one of gesture, gesture_lda, default, {}, all",
                a.skill,
                SkillParams::VARIANTS.join(", ")
            );
        }
        vec![a.skill.clone()]
    };
    let simulated = items.iter().any(|i| i.session.meta.simulated);
    let mut rows = Vec::new();
    let mut louo = Vec::new();
    let mut demos = Vec::new();
    let mut notes = Vec::new();
    for task in tasks_of(&items) {
        let its: Vec<&TrainItem> = items.iter().filter(|i| i.task == task).collect();
        if is_force_task(&its) {
            continue;
        }
        let gmr = gmr_experts(&its);
        if gmr.is_empty() {
            notes.push(format!(
                "{task}: no expert trial with a surgeme annotation, skipped"
            ));
            continue;
        }
        let gmr_ids: Vec<&str> = gmr.iter().map(|i| i.info.id.as_str()).collect();
        let (dtw, plain) = fit_both(&task, &gen_trials(&gmr, &groups)?, a.reproduction)?;
        for l in dtw.report.lines() {
            notes.push(format!("{task}: {l}"));
        }
        let all: Vec<SkillTrial> = its
            .iter()
            .map(|i| skill_trial(i, &groups))
            .collect::<Result<Vec<_>, _>>()?
            .into_iter()
            .flatten()
            .collect();
        let hmm_set: Vec<&SkillTrial> = all
            .iter()
            .filter(|t| !gmr_ids.contains(&t.id.as_str()))
            .collect();
        if hmm_set.is_empty() {
            notes.push(format!(
                "{task}: no trials besides the generative model's for the skill HMMs, skipped"
            ));
            continue;
        }
        let channels = &dtw.reproduction.channels;
        for v in &variants {
            let params = SkillParams::variant(v).expect("checked above");
            let clf = params
                .fit(&hmm_set, channels, &mut quiet)
                .with_context(|| format!("fitting the skill HMMs of {task}"))?;
            for m in [&dtw, &plain] {
                let r = &m.reproduction;
                let mut s: SkillScore = clf
                    .classify_reproduction(r)
                    .with_context(|| format!("classifying the {task} reproduction"))?;
                if a.reproduction == Coverage::Template && !s.duration_log_likelihoods.is_empty() {
                    // Without lead-in and lead-out: its span is not comparable with the trials'.
                    s = s.without_duration();
                    if r.dtw {
                        notes.push(format!(
                            "{task}: skill features {v}: the duration term is left out for a reproduction of {} (without lead-in and lead-out its span is not a trial's)",
                            a.reproduction.describe()
                        ));
                    }
                }
                rows.push(Table1Row {
                    task: task.clone(),
                    skill_features: v.clone(),
                    reproduction: a.reproduction,
                    dtw: r.dtw,
                    log_likelihoods: s.log_likelihoods,
                    duration_log_likelihoods: s.duration_log_likelihoods,
                    predicted: s.predicted,
                });
            }
            let mut predicted = Vec::new();
            for t in all.iter().filter(|t| gmr_ids.contains(&t.id.as_str())) {
                let s = clf
                    .classify_task(&t.id, &t.data, t.rate_hz, t.task_s)
                    .with_context(|| format!("classifying the demonstration {}", t.id))?;
                predicted.push((t.id.clone(), s.predicted));
            }
            demos.push(DemonstrationsLine {
                task: task.clone(),
                skill_features: v.clone(),
                expert: predicted
                    .iter()
                    .filter(|(_, l)| *l == Skill::Expert)
                    .count(),
                predicted,
            });
            let mut surgeons: Vec<Option<&str>> =
                all.iter().map(|t| t.surgeon.as_deref()).collect();
            surgeons.sort();
            surgeons.dedup();
            let mut levels: Vec<Skill> = all.iter().map(|t| t.skill).collect();
            levels.sort();
            levels.dedup();
            if levels.len() < 2 {
                // A documented fallback: with one level every classification is that level, so a
                // held-out accuracy would be 100 % and mean nothing; it is not computed.
                notes.push(format!(
                    "{task}: skill features {v}: every trial is {}: the skill HMMs have one level, every classification is that level, and no leave-one-user-out skill accuracy is computed (it needs trials of two levels or more)",
                    levels.first().map(|l| l.name()).unwrap_or("unlabelled")
                ));
            } else if surgeons.len() >= 2 && surgeons.iter().all(Option::is_some) {
                let (scheme, r) = skill_held_out(&all, channels, &params, &mut quiet)
                    .with_context(|| format!("leave-one-user-out skill evaluation of {task}"))?;
                louo.push(LouoLine {
                    task: task.clone(),
                    skill_features: v.clone(),
                    held_out: scheme == HeldOutScheme::LeaveOneUserOut,
                    accuracy: r.accuracy(),
                    correct: r.correct,
                    total: r.total,
                    confusion: r.confusion,
                });
            }
        }
    }
    if a.json {
        #[derive(Serialize)]
        struct Out<'a> {
            dataset: String,
            simulated: bool,
            /// The spatial features (`--gmr-features`), as "PSM1 position" labels.
            gmr_features: Vec<String>,
            table1: &'a [Table1Row],
            /// The GMR's demonstrations classified by the same HMMs (held out of them).
            demonstrations: &'a [DemonstrationsLine],
            louo: &'a [LouoLine],
            notes: &'a [String],
        }
        let out = Out {
            dataset: a.dataset.display().to_string(),
            simulated,
            gmr_features: groups
                .iter()
                .map(|(arm, g)| format!("{arm} {}", g.name()))
                .collect(),
            table1: &rows,
            demonstrations: &demos,
            louo: &louo,
            notes: &notes,
        };
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    println!(
        "Table I (paper 000) on {}{}",
        a.dataset.display(),
        if simulated {
            " — SIMULATED data (surgemark simulate), not real recordings"
        } else {
            ""
        }
    );
    println!(
        "GMR: 5 expert trials per task, reproduction of {}; skill HMMs: the other trials of each level, first label to last; ln P(the reproduction's task | HMM)",
        a.reproduction.describe()
    );
    for v in &variants {
        println!();
        println!("skill features: {v}");
        if a.reproduction != Coverage::Template
            && SkillParams::variant(v).is_some_and(|p| p.duration == DurationTerm::LogNormal)
        {
            println!(
                "ln P(O | HMM) + ln p(T | level) [the duration part: log-normal task span per level]"
            );
        }
        println!(
            "{:<16} {:<7} {:>20} {:>20} {:>20}  class",
            "task", "model", "expert HMM", "intermed. HMM", "novice HMM"
        );
        for r in rows.iter().filter(|r| &r.skill_features == v) {
            println!("{}", fmt_row(&r.task, r));
        }
        for d in demos.iter().filter(|d| &d.skill_features == v) {
            let others: Vec<String> = d
                .predicted
                .iter()
                .filter(|(_, l)| *l != Skill::Expert)
                .map(|(id, l)| format!("{id} {}", l.name()))
                .collect();
            println!(
                "the GMR's demonstrations under the same HMMs, {}: {} of {} read expert{}",
                d.task,
                d.expert,
                d.predicted.len(),
                if others.is_empty() {
                    String::new()
                } else {
                    format!(" ({})", others.join(", "))
                }
            );
        }
        for l in louo.iter().filter(|l| &l.skill_features == v) {
            println!(
                "leave-one-user-out skill accuracy, {}: {:.1} % ({}/{}); confusion (rows true E/I/N, cols predicted) {:?}",
                l.task,
                100.0 * l.accuracy,
                l.correct,
                l.total,
                l.confusion
            );
        }
    }
    for n in &notes {
        eprintln!("{n}");
    }
    Ok(())
}
