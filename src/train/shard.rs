//! Runs split over machines (`evaluate --shard K/N`, `segment --shard K/N`) and the merge that
//! gives back exactly the unsharded run.
//!
//! A unit of work is what one model fit serves, so that no fold is fitted twice:
//! - `evaluate`: one fold of one task ([`evaluation_units`]); a shard runs every method on the
//!   folds it owns and keeps, per method, each fold's test trials ([`MethodPart`]). The merge
//!   scores the folds of all shards in the unsharded order ([`merge_method`]), which is what
//!   `train::evaluate` does after its own loop over the folds: the same numbers, bit for bit.
//! - `segment`: the sessions one held-out fold predicts, or one session that no fold holds out
//!   ([`SegmentPlan`]). Every shard fits the full task models (they are the same on every shard)
//!   and the held-out folds it owns.
//!
//! Units are numbered in a stable order and dealt round-robin (`protocol::Shard::owns`).

use crate::pipeline::labels::LabelSet;
use crate::pipeline::protocol::{Fold, Protocol, Shard};
use crate::pipeline::review::{ReviewConfig, ReviewTrial};
use crate::train::evaluate::{FoldChoices, FoldScores, MethodResult, held_out_groups};
use crate::train::retrain::{RetrainError, TrainItem, tasks_of, train_items};
use crate::train::store::{Fingerprint, Fingerprinter};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The folds of one task a shard owns, given the number of units (folds) of the tasks before it.
pub fn owned_folds(shard: Shard, first_unit: usize, folds: &[Fold]) -> Vec<Fold> {
    folds
        .iter()
        .enumerate()
        .filter(|(k, _)| shard.owns(first_unit + k))
        .map(|(_, f)| f.clone())
        .collect()
}

/// One fold's share of a method's cross-validation: what scoring it needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FoldPart {
    pub fold: String,
    pub held_out: bool,
    pub n_train: usize,
    pub(crate) choices: FoldChoices,
    pub trials: Vec<ReviewTrial>,
}

/// A method's cross-validation on some of a task's folds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodPart {
    pub task: String,
    pub method: String,
    pub protocol: Protocol,
    pub labels: LabelSet,
    pub folds: Vec<FoldPart>,
}

fn protocol_named(name: &str) -> Option<Protocol> {
    [
        Protocol::Split,
        Protocol::LeaveOneUserOut,
        Protocol::LeaveOneSupertrialOut,
    ]
    .into_iter()
    .find(|p| p.name() == name)
}

impl MethodPart {
    /// The folds of a (partial) result, with their test trials.
    pub fn of(r: &MethodResult) -> Result<MethodPart, RetrainError> {
        let protocol = protocol_named(&r.protocol).ok_or_else(|| RetrainError::Fit {
            task: r.task.clone(),
            message: format!("unknown protocol {:?}", r.protocol),
        })?;
        let mut folds: Vec<FoldPart> = r
            .folds
            .iter()
            .map(|f| FoldPart {
                fold: f.fold.clone(),
                held_out: f.held_out,
                n_train: f.n_train,
                choices: FoldChoices {
                    emission_weight: f.emission_weight,
                    gaussian_ratio: f.gaussian_ratio,
                    trial_normalisation: f.trial_normalisation,
                    min_segment_frames: f.min_segment_frames,
                    adapt_frames: f.adapt_frames,
                    insertion_penalty: f.insertion_penalty,
                },
                trials: Vec::new(),
            })
            .collect();
        for (t, &k) in r.trials.iter().zip(&r.trial_folds) {
            if let Some(f) = folds.get_mut(k) {
                f.trials.push(t.clone());
            }
        }
        Ok(MethodPart {
            task: r.task.clone(),
            method: r.method.clone(),
            protocol,
            labels: r.labels.clone(),
            folds,
        })
    }
}

#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error("{task} · {method}: fold {fold:?} comes from more than one shard")]
    DuplicateFold {
        task: String,
        method: String,
        fold: String,
    },
    #[error("{task} · {method}: fold {fold:?} is not a fold of the task ({known})")]
    UnknownFold {
        task: String,
        method: String,
        fold: String,
        known: String,
    },
    #[error("{task} · {method}: the shards disagree on the {what}")]
    Disagree {
        task: String,
        method: String,
        what: &'static str,
    },
    #[error(transparent)]
    Score(#[from] RetrainError),
}

/// One method's result over the parts of all shards: the folds scored in the order of `folds`
/// (the task's folds, as the unsharded run has them), pooled as `train::evaluate` pools them.
/// `None` when no fold had a scored trial (as the unsharded run, which then has no result).
pub fn merge_method(
    parts: &[&MethodPart],
    folds: &[String],
    config: &ReviewConfig,
) -> Result<Option<MethodResult>, MergeError> {
    let Some(first) = parts.first() else {
        return Ok(None);
    };
    let (task, method) = (first.task.clone(), first.method.clone());
    let disagree = |what| MergeError::Disagree {
        task: task.clone(),
        method: method.clone(),
        what,
    };
    for p in parts {
        if p.task != task || p.method != method {
            return Err(disagree("task or method"));
        }
        if p.labels != first.labels {
            return Err(disagree("labels"));
        }
        if p.protocol != first.protocol {
            return Err(disagree("protocol"));
        }
    }
    let mut by_fold: BTreeMap<usize, &FoldPart> = BTreeMap::new();
    for p in parts {
        for f in &p.folds {
            let Some(k) = folds.iter().position(|n| *n == f.fold) else {
                return Err(MergeError::UnknownFold {
                    task,
                    method,
                    fold: f.fold.clone(),
                    known: folds.join(", "),
                });
            };
            if by_fold.insert(k, f).is_some() {
                return Err(MergeError::DuplicateFold {
                    task,
                    method,
                    fold: f.fold.clone(),
                });
            }
        }
    }
    let mut scores = FoldScores::new(&first.labels, config);
    for f in by_fold.values() {
        scores.add_named(&f.fold, f.held_out, f.n_train, f.trials.clone(), f.choices)?;
    }
    Ok(scores.finish(&task, &method, first.protocol)?)
}

/// Fingerprint of what a sharded run reads: the sessions (ids, tasks, recordings, annotations),
/// so that a merge refuses shards of different data.
pub fn dataset_fingerprint(items: &[TrainItem]) -> Fingerprint {
    let mut f = Fingerprinter::new("shard dataset");
    for i in items {
        f.str(&i.info.id)
            .str(&i.task)
            .str(&i.session.meta.content_hash)
            .json(&i.info.surgeon)
            .json(&i.info.role);
        match &i.truth {
            Some(a) => f.json(&a.tracks),
            None => f.str("no annotation"),
        };
    }
    f.finish()
}

/// Which shard writes which session of `segment`: the sessions a held-out fold predicts are one
/// unit (that fold is fitted once, by the shard owning it), every other session with a model is
/// a unit of its own. Units are numbered by their first session in the items' order.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct SegmentPlan {
    /// Per item: its unit (`None`: no model for its task, `segment` writes nothing for it).
    pub unit_of_item: Vec<Option<usize>>,
    /// (task, held-out fold) → unit.
    pub fold_units: BTreeMap<(String, String), usize>,
    pub units: usize,
}

impl SegmentPlan {
    /// `held_out`: the training sessions get held-out tracks (not `--in-sample`); `modelled`:
    /// whether a task has a model.
    pub fn new(items: &[TrainItem], held_out: bool, modelled: &dyn Fn(&str) -> bool) -> Self {
        let mut fold_of: BTreeMap<(String, String), String> = BTreeMap::new();
        if held_out {
            for task in tasks_of(items) {
                if !modelled(&task) {
                    continue;
                }
                for (fold, ids) in held_out_groups(&train_items(items, &task)) {
                    for id in ids {
                        fold_of.insert((task.clone(), id), fold.clone());
                    }
                }
            }
        }
        let mut plan = SegmentPlan::default();
        let mut single: BTreeMap<(String, String), usize> = BTreeMap::new();
        for i in items {
            if !modelled(&i.task) {
                plan.unit_of_item.push(None);
                continue;
            }
            let key = (i.task.clone(), i.info.id.clone());
            let (map, key) = match fold_of.get(&key) {
                Some(fold) => (&mut plan.fold_units, (i.task.clone(), fold.clone())),
                None => (&mut single, key),
            };
            let next = plan.units;
            let u = *map.entry(key).or_insert(next);
            if u == next {
                plan.units += 1;
            }
            plan.unit_of_item.push(Some(u));
        }
        plan
    }

    pub fn owns_item(&self, shard: Shard, item: usize) -> bool {
        self.unit_of_item
            .get(item)
            .copied()
            .flatten()
            .is_some_and(|u| shard.owns(u))
    }

    /// Does the shard fit the held-out fold `fold` of `task`?
    pub fn owns_fold(&self, shard: Shard, task: &str, fold: &str) -> bool {
        self.fold_units
            .get(&(task.to_string(), fold.to_string()))
            .is_some_and(|&u| shard.owns(u))
    }
}
