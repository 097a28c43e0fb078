//! Paper 000's Table I protocol, free of any UI: the surgeme generative model of a task's expert
//! demonstrations (with and without DTW, over the template, lead-in + template + lead-out, or the
//! whole recording), the skill trials the HMMs see, and their held-out classification
//! (`pipeline::protocol`). `surgemark table1`, `surgemark train` and the TUI call these.

use crate::annotate::vocab::{VocabError, Vocabularies};
use crate::core::progress::OnProgress;
use crate::pipeline::features::{FeatureError, GroupList};
use crate::pipeline::generative::{
    AFTER_LABELS, BEFORE_LABELS, GenTrial, GenerativeError, GenerativeModel, GenerativeParams,
    fit_generative,
};
use crate::pipeline::protocol::{HeldOutScheme, TrialInfo, cross_val_predict, held_out_folds};
use crate::pipeline::skill::{LouoResult, SkillError, SkillParams, SkillTrial};
use crate::session::Skill;
use crate::train::retrain::{TrainItem, skill_frames, task_span_s};
use serde::Serialize;

/// The part of a trial the Table I reproduction covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Coverage {
    /// Lead-in, the task template and lead-out (`Template::full_sequence`).
    Full,
    /// The task template only (`Template::sequence`; the paper's 16 suturing surgemes).
    Template,
    /// The whole recording: the unlabelled frames before and after the labels as two more
    /// pseudo-surgemes around lead-in + template + lead-out (`GenTrial::with_unlabelled_ends`).
    Whole,
}

impl Coverage {
    /// What the reproduction covers, in words.
    pub fn describe(self) -> &'static str {
        match self {
            Coverage::Full => "lead-in + template + lead-out",
            Coverage::Template => "the template only",
            Coverage::Whole => "the whole recording (unlabelled start and end included)",
        }
    }
}

/// Errors of the Table I pieces; each names the task or the trial.
#[derive(Debug, thiserror::Error)]
pub enum Table1Error {
    #[error("loading the vocabularies: {0}")]
    Vocabulary(#[from] VocabError),
    #[error("no template for task {0} in the vocabularies (add one to vocabularies.toml)")]
    NoTemplate(String),
    #[error("fitting the {what} model of {task}: {source}")]
    Generative {
        task: String,
        what: &'static str,
        source: GenerativeError,
    },
    #[error("skill features of {trial}: {source}")]
    SkillFeatures { trial: String, source: FeatureError },
    #[error("skill HMMs: {0}")]
    Skill(#[from] SkillError),
}

/// The task's template sequence (data/vocabularies.toml, merged with the user file); with
/// `full`, lead-in and lead-out included.
pub fn template_for(task: &str, full: bool) -> Result<Vec<String>, Table1Error> {
    let v = Vocabularies::load_default()?;
    let t = v
        .template_for_task(task)
        .ok_or_else(|| Table1Error::NoTemplate(task.to_string()))?;
    let seq = if full {
        t.full_sequence()
    } else {
        t.sequence()
    };
    Ok(seq.into_iter().map(str::to_string).collect())
}

/// Fit both variants (DTW, no DTW) of the generative model of a task over the template, the full
/// sequence or the whole recording. `on_progress` sees both fits' reports in turn.
pub fn fit_both_over(
    task: &str,
    trials: &[GenTrial],
    coverage: Coverage,
    on_progress: OnProgress<'_>,
) -> Result<(GenerativeModel, GenerativeModel), Table1Error> {
    let mut template = template_for(task, coverage != Coverage::Template)?;
    let whole: Vec<GenTrial>;
    let trials = if coverage == Coverage::Whole {
        template.insert(0, BEFORE_LABELS.to_string());
        template.push(AFTER_LABELS.to_string());
        whole = trials
            .iter()
            .map(|t| t.clone().with_unlabelled_ends())
            .collect();
        &whole[..]
    } else {
        trials
    };
    let tpl: Vec<&str> = template.iter().map(String::as_str).collect();
    let params = GenerativeParams::default();
    let err = |what| {
        move |source| Table1Error::Generative {
            task: task.to_string(),
            what,
            source,
        }
    };
    let dtw =
        fit_generative(trials, &tpl, &params, None, &mut *on_progress).map_err(err("DTW-GMR"))?;
    let plain = fit_generative(trials, &tpl, &params.without_dtw(), None, &mut *on_progress)
        .map_err(err("no-DTW GMR"))?;
    Ok((dtw, plain))
}

/// What the skill HMMs see of an item with a skill level (`None` without one): its features
/// `groups` from the first label to the last (`retrain::skill_frames`) and that span's length.
pub fn skill_trial(i: &TrainItem, groups: &GroupList) -> Result<Option<SkillTrial>, Table1Error> {
    let Some(skill) = i.session.meta.skill else {
        return Ok(None);
    };
    let f = skill_frames(i, groups).map_err(|source| Table1Error::SkillFeatures {
        trial: i.info.id.clone(),
        source,
    })?;
    Ok(Some(SkillTrial {
        id: i.info.id.clone(),
        surgeon: i.info.surgeon.clone(),
        skill,
        data: f.data,
        rate_hz: f.rate_hz,
        task_s: task_span_s(i),
    }))
}

fn level_index(s: Skill) -> usize {
    match s {
        Skill::Expert => 0,
        Skill::Intermediate => 1,
        Skill::Novice => 2,
    }
}

/// Held-out skill classification of `trials` over the folds of `protocol::held_out_folds`: each
/// trial classified by HMMs fitted on the other folds' trials (leave-one-user-out when every trial
/// names its surgeon and there are two or more). Returns the scheme and the result; with
/// [`HeldOutScheme::InSample`] (fewer than two trials) nothing is classified.
pub fn skill_held_out(
    trials: &[SkillTrial],
    channels: &[String],
    params: &SkillParams,
    on_progress: OnProgress<'_>,
) -> Result<(HeldOutScheme, LouoResult), SkillError> {
    let infos: Vec<TrialInfo> = trials
        .iter()
        .map(|t| TrialInfo {
            id: t.id.clone(),
            surgeon: t.surgeon.clone(),
            role: None,
        })
        .collect();
    let (scheme, folds) = held_out_folds(&infos);
    let mut out = LouoResult {
        trials: Vec::new(),
        correct: 0,
        total: 0,
        confusion: [[0; 3]; 3],
    };
    let predicted = cross_val_predict::<_, _, SkillError>(
        &folds,
        |train| {
            let train: Vec<&SkillTrial> = train.iter().map(|&i| &trials[i]).collect();
            if train.is_empty() {
                return Ok(None);
            }
            params.fit(&train, channels, &mut *on_progress).map(Some)
        },
        |clf, i| {
            let t = &trials[i];
            clf.classify_task(&t.id, &t.data, t.rate_hz, t.task_s)
                .map(Some)
        },
    )?;
    for (i, s) in predicted.into_iter().flat_map(|f| f.predictions) {
        let t = &trials[i];
        out.total += 1;
        if s.predicted == t.skill {
            out.correct += 1;
        }
        out.confusion[level_index(t.skill)][level_index(s.predicted)] += 1;
        out.trials.push((t.id.clone(), t.skill, s));
    }
    Ok((scheme, out))
}
