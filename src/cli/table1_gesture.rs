//! `surgemark table1 --skill gesture` (the default) and `--skill gesture_lda`: paper 000's
//! Table I with the gesture-wise skill model of `pipeline::gesture_skill` in place of the
//! per-level HMMs. The generative model is fitted as for the HMM variants (`table1.rs`); the
//! skill model is trained on the task's other labelled trials (their surgeme tracks and tool-tip
//! / jaw channels, first label to last), and scores each reproduction on its surgemes. The
//! leave-one-user-out accuracy is nested: each fold's C (or α) is chosen by leave-one-user-out
//! over its training surgeons only. Every classification prints its evidence: the decision value
//! per level and the features that put the winner ahead of the runner-up. Where the dataset's
//! manifest has GRS totals (JIGSAWS), they are printed beside the self-proclaimed level, with
//! Spearman's ρ between the model's expert-minus-novice score and the GRS.
use super::fit_both;
use super::table1::Table1Args;
use crate::pipeline::features::GroupList;
use crate::pipeline::gesture_skill::{
    Classifier, GestureSkillParams, GestureSkillScore, GestureTrial, leave_one_user_out,
};
use crate::session::Skill;
use crate::session::dataset::Dataset;
use crate::train::retrain::{TrainItem as Item, gen_trials, gmr_experts as gmr_trials};
use crate::train::retrain::{gesture_trial, is_force_task, tasks_of};
use crate::train::table1::Coverage;
use anyhow::Context;
use serde::Serialize;
use std::collections::HashMap;

#[derive(Debug, Serialize)]
struct Row {
    task: String,
    dtw: bool,
    reproduction: Coverage,
    score: GestureSkillScore,
}

#[derive(Debug, Serialize)]
struct TrialLine {
    id: String,
    surgeon: String,
    level: Skill,
    grs_total: Option<f64>,
    score: GestureSkillScore,
}

#[derive(Debug, Serialize)]
struct Louo {
    task: String,
    accuracy: f64,
    correct: usize,
    total: usize,
    confusion: [[usize; 3]; 3],
    /// Per surgeon: correct, total.
    per_surgeon: Vec<(String, usize, usize)>,
    /// Per outer fold: the surgeon held out, the hyperparameter chosen on the others, its inner
    /// leave-one-user-out accuracy.
    folds: Vec<(String, f64, f64)>,
    /// Spearman's ρ between score(expert) − score(novice) and the GRS total, over the trials
    /// that have one (`None` without GRS).
    spearman_grs: Option<f64>,
    trials: Vec<TrialLine>,
}

#[derive(Debug, Serialize)]
struct Demos {
    task: String,
    predicted: Vec<(String, Skill)>,
    expert: usize,
}

/// Ranks 1…n with ties averaged.
fn ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut r = vec![0.0; v.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
            j += 1;
        }
        let avg = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            r[k] = avg;
        }
        i = j + 1;
    }
    r
}

/// Spearman's rank correlation: Pearson's r of the (tie-averaged) ranks; `None` for fewer than
/// 3 pairs or a constant side.
pub(super) fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    if x.len() != y.len() || x.len() < 3 {
        return None;
    }
    let (rx, ry) = (ranks(x), ranks(y));
    let n = rx.len() as f64;
    let (mx, my) = (rx.iter().sum::<f64>() / n, ry.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in rx.iter().zip(&ry) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx).powi(2);
        syy += (b - my).powi(2);
    }
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}

fn expertness(s: &GestureSkillScore) -> Option<f64> {
    Some(s.score(Skill::Expert)? - s.score(Skill::Novice)?)
}

/// One line of evidence (`GestureSkillScore::evidence`).
pub fn evidence_text(s: &GestureSkillScore) -> String {
    s.evidence()
}

fn grs_totals(dataset: &std::path::Path) -> HashMap<String, f64> {
    Dataset::load(dataset)
        .map(|d| {
            d.entries()
                .iter()
                .filter_map(|e| Some((e.id.clone(), *e.scores.get("grs_total")?)))
                .collect()
        })
        .unwrap_or_default()
}

pub(super) fn run(
    a: &Table1Args,
    groups: &GroupList,
    items: &[Item],
    params: &GestureSkillParams,
) -> anyhow::Result<()> {
    let simulated = items.iter().any(|i| i.session.meta.simulated);
    let grs = grs_totals(&a.dataset);
    let (mut rows, mut louo, mut demos, mut notes) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for task in tasks_of(items) {
        let its: Vec<&Item> = items.iter().filter(|i| i.task == task).collect();
        if is_force_task(&its) {
            continue;
        }
        let gmr = gmr_trials(&its);
        if gmr.is_empty() {
            notes.push(format!(
                "{task}: no expert trial with a surgeme annotation, skipped"
            ));
            continue;
        }
        let gmr_ids: Vec<&str> = gmr.iter().map(|i| i.info.id.as_str()).collect();
        let (dtw, plain) = fit_both(&task, &gen_trials(&gmr, groups)?, a.reproduction)?;
        let channels = dtw.reproduction.channels.clone();
        let mut all: Vec<GestureTrial> = Vec::new();
        for i in its.iter().filter(|i| i.session.meta.skill.is_some()) {
            match gesture_trial(i, groups).with_context(|| format!("skill features of {}", i.info.id))? {
                Some((t, names)) if names == channels && !t.segments.is_empty() => all.push(t),
                Some(_) => notes.push(format!(
                    "{}: no gesture inside its frames or other channels than the reproduction's, left out of the skill model",
                    i.info.id
                )),
                None => notes.push(format!(
                    "{}: no surgeme track, left out of the gesture-wise skill model",
                    i.info.id
                )),
            }
        }
        let set: Vec<&GestureTrial> = all
            .iter()
            .filter(|t| !gmr_ids.contains(&t.id.as_str()))
            .collect();
        let model = match params.fit(&set, &channels) {
            Ok(m) => m,
            Err(e) => {
                notes.push(format!("{task}: gesture-wise skill model: {e}; skipped"));
                continue;
            }
        };
        notes.push(format!(
            "{task}: skill model on {} trials ({}), {} = {} by leave-one-user-out over their surgeons ({:.1} %)",
            set.len(),
            model
                .levels
                .iter()
                .zip(&model.n_trials)
                .map(|(l, n)| format!("{n} {}", l.name()))
                .collect::<Vec<_>>()
                .join(", "),
            hyper_name(params.classifier),
            model.chosen,
            100.0 * model.inner_accuracy
        ));
        for m in [&dtw, &plain] {
            let t = GestureTrial::from_reproduction(&m.reproduction);
            let score = model
                .classify(&t)
                .with_context(|| format!("classifying the {task} reproduction"))?;
            rows.push(Row {
                task: task.clone(),
                dtw: m.reproduction.dtw,
                reproduction: a.reproduction,
                score,
            });
        }
        let mut predicted = Vec::new();
        for t in all.iter().filter(|t| gmr_ids.contains(&t.id.as_str())) {
            let s = model
                .classify(t)
                .with_context(|| format!("classifying the demonstration {}", t.id))?;
            predicted.push((t.id.clone(), s.predicted));
        }
        demos.push(Demos {
            task: task.clone(),
            expert: predicted
                .iter()
                .filter(|(_, l)| *l == Skill::Expert)
                .count(),
            predicted,
        });
        if all.iter().all(|t| t.surgeon.is_some()) && all.len() > 1 {
            match leave_one_user_out(&all, &channels, params) {
                Ok(r) => {
                    let trials: Vec<TrialLine> = r
                        .trials
                        .iter()
                        .map(|(id, u, level, s)| TrialLine {
                            id: id.clone(),
                            surgeon: u.clone(),
                            level: *level,
                            grs_total: grs.get(id).copied(),
                            score: s.clone(),
                        })
                        .collect();
                    let (xs, ys): (Vec<f64>, Vec<f64>) = trials
                        .iter()
                        .filter_map(|t| Some((expertness(&t.score)?, t.grs_total?)))
                        .unzip();
                    louo.push(Louo {
                        task: task.clone(),
                        accuracy: r.accuracy(),
                        correct: r.correct,
                        total: r.total,
                        confusion: r.confusion,
                        per_surgeon: r.per_surgeon(),
                        folds: r.folds.clone(),
                        spearman_grs: spearman(&xs, &ys),
                        trials,
                    });
                }
                Err(e) => notes.push(format!("{task}: leave-one-user-out: {e}")),
            }
        }
    }
    let name = a.skill.clone();
    if a.json {
        #[derive(Serialize)]
        struct Out<'a> {
            dataset: String,
            simulated: bool,
            skill: String,
            params: &'a GestureSkillParams,
            gmr_features: Vec<String>,
            table1: &'a [Row],
            demonstrations: &'a [Demos],
            louo: &'a [Louo],
            notes: &'a [String],
        }
        let out = Out {
            dataset: a.dataset.display().to_string(),
            simulated,
            skill: name,
            params,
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
        "GMR: 5 expert trials per task, reproduction of {}; skill model `{name}`: per-gesture features of the surgeme track (durations, counts, speeds, jaw, idle, smoothness) and a {} on the other trials, {} by leave-one-user-out over their surgeons; decision value per level",
        a.reproduction.describe(),
        match params.classifier {
            Classifier::LinearSvm => "linear SVM (one-vs-rest, squared hinge)",
            Classifier::Lda => "shrinkage LDA",
        },
        hyper_name(params.classifier)
    );
    println!("{:<16} {:<7} evidence", "task", "model");
    for r in &rows {
        println!(
            "{:<16} {:<7} {}",
            r.task,
            if r.dtw { "DTW" } else { "no DTW" },
            evidence_text(&r.score)
        );
    }
    for d in &demos {
        let others: Vec<String> = d
            .predicted
            .iter()
            .filter(|(_, l)| *l != Skill::Expert)
            .map(|(id, l)| format!("{id} {}", l.name()))
            .collect();
        println!(
            "the GMR's demonstrations under the same model, {}: {} of {} read expert{}",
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
    for l in &louo {
        println!();
        println!(
            "leave-one-user-out skill accuracy (nested), {}: {:.1} % ({}/{}); confusion (rows true E/I/N, cols predicted) {:?}",
            l.task,
            100.0 * l.accuracy,
            l.correct,
            l.total,
            l.confusion
        );
        let per: Vec<String> = l
            .per_surgeon
            .iter()
            .map(|(u, c, n)| format!("{u} {c}/{n}"))
            .collect();
        println!("  per surgeon: {}", per.join("  "));
        let folds: Vec<String> = l
            .folds
            .iter()
            .map(|(u, h, acc)| format!("{u} {h} ({:.0} %)", 100.0 * acc))
            .collect();
        println!(
            "  {} chosen without the surgeon (inner accuracy): {}",
            hyper_name(params.classifier),
            folds.join("  ")
        );
        if let Some(rho) = l.spearman_grs {
            println!(
                "  Spearman ρ(score expert − score novice, GRS total) = {rho:+.2} over {} trials",
                l.trials.iter().filter(|t| t.grs_total.is_some()).count()
            );
        }
        for t in &l.trials {
            println!(
                "  {:<20} {:<12} GRS {:>4}  {}",
                t.id,
                t.level.name(),
                t.grs_total.map_or("—".to_string(), |g| format!("{g:.0}")),
                evidence_text(&t.score)
            );
        }
    }
    for n in &notes {
        eprintln!("{n}");
    }
    Ok(())
}

fn hyper_name(c: Classifier) -> &'static str {
    match c {
        Classifier::LinearSvm => "C",
        Classifier::Lda => "shrinkage",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_known_answers() {
        // Monotone: ρ = 1; reversed: −1; with ties averaged: x ranks 1, 2.5, 2.5, 4.
        assert_eq!(spearman(&[1.0, 2.0, 3.0], &[10.0, 20.0, 90.0]), Some(1.0));
        assert_eq!(spearman(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]), Some(-1.0));
        let r = spearman(&[1.0, 2.0, 2.0, 3.0], &[1.0, 2.0, 3.0, 4.0]).expect("ρ");
        // Pearson of (1, 2.5, 2.5, 4) and (1, 2, 3, 4): 4.5 / √(4.5 · 5).
        assert!((r - 4.5 / (4.5f64 * 5.0).sqrt()).abs() < 1e-12, "{r}");
        assert_eq!(spearman(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]), None);
        assert_eq!(spearman(&[1.0, 2.0], &[1.0, 2.0]), None);
    }
}
