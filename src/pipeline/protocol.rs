//! Evaluation protocols: which trials train and which test, per fold.
//!
//! - `Split`: the dataset manifest's train / evaluation split (the papers' protocol sets).
//! - `LeaveOneUserOut` (LOUO): one fold per surgeon, tested on all of that surgeon's trials and
//!   trained on everyone else's. METHODS.md: skill and segmentation models must be judged on
//!   surgeons they have not seen, or they learn who, not how.
//! - `LeaveOneSupertrialOut` (LOSO): JIGSAWS' other standard protocol, one fold per trial index
//!   (`Suturing_B003` is supertrial 3 of user B).
//!
//! As in scikit-learn's `model_selection`, splitters ([`folds`], [`inner_folds`],
//! [`held_out_folds`]) yield indices only, and [`cross_val_predict`] hands an estimator nothing but
//! its training indices: no model knows which fold it is in. Every score a caller derives from
//! these predictions carries a [`Provenance`] (held out or in-sample), which the CLI and the TUI
//! print per row. docs/protocols.md describes the module.

use serde::{Deserialize, Serialize};
use std::fmt;

/// Train / evaluation role of a trial in a dataset manifest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    Train,
    Evaluation,
}

/// What a protocol needs to know about one trial.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrialInfo {
    pub id: String,
    pub surgeon: Option<String>,
    pub role: Option<Role>,
}

impl TrialInfo {
    /// JIGSAWS supertrial number: the digits at the end of the id (`Suturing_B003` → 3).
    pub fn supertrial(&self) -> Option<u32> {
        let digits: String = self
            .id
            .chars()
            .rev()
            .take_while(|c| c.is_ascii_digit())
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        digits.parse().ok()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// The manifest's train / evaluation split.
    Split,
    /// One fold per surgeon.
    #[value(name = "louo")]
    LeaveOneUserOut,
    /// One fold per supertrial (JIGSAWS trial index).
    #[value(name = "loso")]
    LeaveOneSupertrialOut,
}

impl Protocol {
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Split => "split",
            Protocol::LeaveOneUserOut => "louo",
            Protocol::LeaveOneSupertrialOut => "loso",
        }
    }
}

impl fmt::Display for Protocol {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One fold: indices into the trial list.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fold {
    /// "split", "user B", "supertrial 3", "session Suturing_B001".
    pub name: String,
    pub train: Vec<usize>,
    pub test: Vec<usize>,
}

impl Fold {
    /// Is every test trial outside the training set (the fold's scores are held out)?
    pub fn is_held_out(&self) -> bool {
        self.test.iter().all(|i| !self.train.contains(i))
    }

    /// Does the training set hold none of the test trials' surgeons (trials without a surgeon
    /// count as their own)? True for every leave-one-user-out fold.
    pub fn is_user_disjoint(&self, trials: &[TrialInfo]) -> bool {
        let key = |i: usize| trials[i].surgeon.as_deref().unwrap_or(&trials[i].id);
        self.is_held_out()
            && self
                .test
                .iter()
                .all(|&t| self.train.iter().all(|&r| key(r) != key(t)))
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProtocolError {
    #[error(
        "protocol `split` needs a manifest that names each session's split; no trial has one — use --protocol louo or loso"
    )]
    NoSplit,
    #[error(
        "the split has no {0} trials: the manifest must name at least one train and one evaluation session"
    )]
    EmptyRole(&'static str),
    #[error("protocol `louo` needs the surgeon of every trial; {0} has none")]
    NoSurgeon(String),
    #[error("protocol `louo` needs at least two surgeons, found {0}")]
    OneSurgeon(usize),
    #[error("protocol `loso` needs a trial number at the end of every id; {0} has none")]
    NoSupertrial(String),
    #[error("protocol `loso` needs at least two supertrials, found {0}")]
    OneSupertrial(usize),
}

/// The folds of `protocol` over `trials`. Folds come in a stable order (sorted by group key).
pub fn folds(trials: &[TrialInfo], protocol: Protocol) -> Result<Vec<Fold>, ProtocolError> {
    match protocol {
        Protocol::Split => {
            if trials.iter().all(|t| t.role.is_none()) {
                return Err(ProtocolError::NoSplit);
            }
            let train: Vec<usize> = (0..trials.len())
                .filter(|&i| trials[i].role == Some(Role::Train))
                .collect();
            let test: Vec<usize> = (0..trials.len())
                .filter(|&i| trials[i].role == Some(Role::Evaluation))
                .collect();
            if train.is_empty() {
                return Err(ProtocolError::EmptyRole("train"));
            }
            if test.is_empty() {
                return Err(ProtocolError::EmptyRole("evaluation"));
            }
            Ok(vec![Fold {
                name: "split".to_string(),
                train,
                test,
            }])
        }
        Protocol::LeaveOneUserOut => {
            let mut keys = Vec::with_capacity(trials.len());
            for t in trials {
                keys.push(
                    t.surgeon
                        .clone()
                        .ok_or_else(|| ProtocolError::NoSurgeon(t.id.clone()))?,
                );
            }
            let groups = group_folds(&keys, |k| format!("user {k}"));
            if groups.len() < 2 {
                return Err(ProtocolError::OneSurgeon(groups.len()));
            }
            Ok(groups)
        }
        Protocol::LeaveOneSupertrialOut => {
            let mut keys = Vec::with_capacity(trials.len());
            for t in trials {
                keys.push(
                    t.supertrial()
                        .ok_or_else(|| ProtocolError::NoSupertrial(t.id.clone()))?,
                );
            }
            let groups = group_folds(&keys, |k| format!("supertrial {k}"));
            if groups.len() < 2 {
                return Err(ProtocolError::OneSupertrial(groups.len()));
            }
            Ok(groups)
        }
    }
}

fn group_folds<K: Ord + Clone>(keys: &[K], name: impl Fn(&K) -> String) -> Vec<Fold> {
    let mut uniq: Vec<K> = keys.to_vec();
    uniq.sort();
    uniq.dedup();
    uniq.iter()
        .map(|k| Fold {
            name: name(k),
            train: (0..keys.len()).filter(|&i| keys[i] != *k).collect(),
            test: (0..keys.len()).filter(|&i| keys[i] == *k).collect(),
        })
        .collect()
}

/// Inner leave-one-user-out folds over a subset of trials (the training fold), for choosing
/// hyper-parameters on training users only. Falls back to leave-one-trial-out when the subset has
/// fewer than two surgeons. Indices are into `trials`.
pub fn inner_folds(trials: &[TrialInfo], subset: &[usize]) -> Vec<Fold> {
    let keys: Vec<String> = subset
        .iter()
        .map(|&i| {
            trials[i]
                .surgeon
                .clone()
                .unwrap_or_else(|| trials[i].id.clone())
        })
        .collect();
    let mut uniq = keys.clone();
    uniq.sort();
    uniq.dedup();
    let keys: Vec<String> = if uniq.len() >= 2 {
        keys
    } else {
        subset.iter().map(|&i| trials[i].id.clone()).collect()
    };
    group_folds(&keys, |k| format!("inner {k}"))
        .into_iter()
        .map(|f| Fold {
            name: f.name,
            train: f.train.iter().map(|&j| subset[j]).collect(),
            test: f.test.iter().map(|&j| subset[j]).collect(),
        })
        .collect()
}

/// How the held-out predictions of a set of trials are made ([`held_out_folds`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeldOutScheme {
    /// Each trial predicted by a model that saw none of its surgeon's trials.
    LeaveOneUserOut,
    /// Each trial predicted by a model fitted on all the other trials (surgeons are unknown, or
    /// there is only one): the surgeon may be in the training set.
    LeaveOneSessionOut,
    /// Fewer than two trials: no model can leave one out; predictions are in-sample.
    InSample,
}

impl HeldOutScheme {
    pub fn name(self) -> &'static str {
        match self {
            HeldOutScheme::LeaveOneUserOut => "leave-one-user-out",
            HeldOutScheme::LeaveOneSessionOut => "leave-one-session-out",
            HeldOutScheme::InSample => "in-sample",
        }
    }
}

/// The folds of held-out predictions over `trials`: leave-one-user-out when every trial names its
/// surgeon and there are at least two; else leave-one-session-out (one fold per trial) when there
/// are at least two trials; else none ([`HeldOutScheme::InSample`]). METHODS.md: a model judged on
/// surgeons it has seen learns who, not how, so user-disjoint folds come first.
pub fn held_out_folds(trials: &[TrialInfo]) -> (HeldOutScheme, Vec<Fold>) {
    if let Ok(f) = folds(trials, Protocol::LeaveOneUserOut) {
        return (HeldOutScheme::LeaveOneUserOut, f);
    }
    if trials.len() < 2 {
        return (HeldOutScheme::InSample, Vec::new());
    }
    let keys: Vec<usize> = (0..trials.len()).collect();
    let f = group_folds(&keys, |&i| format!("session {}", trials[i].id));
    (HeldOutScheme::LeaveOneSessionOut, f)
}

/// Where a prediction (and any score of it) comes from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Provenance {
    /// Predicted by the model of a fold that left this trial out (`fold`: "user B").
    HeldOut { scheme: HeldOutScheme, fold: String },
    /// Predicted by a model whose training set did not contain this trial at all (an evaluation
    /// session, an unlabelled one).
    NotTrainedOn,
    /// Predicted by a model trained on this very trial: its scores flatter the model.
    InSample,
}

impl Provenance {
    /// The provenance of a prediction by a model trained on `trained_on` (ids).
    pub fn of_model(id: &str, trained_on: &[String]) -> Provenance {
        if trained_on.iter().any(|t| t == id) {
            Provenance::InSample
        } else {
            Provenance::NotTrainedOn
        }
    }

    pub fn is_held_out(&self) -> bool {
        !matches!(self, Provenance::InSample)
    }

    /// The fold's name, for held-out predictions.
    pub fn fold(&self) -> Option<&str> {
        match self {
            Provenance::HeldOut { fold, .. } => Some(fold),
            _ => None,
        }
    }

    /// One word: "held out" or "in-sample".
    pub fn word(&self) -> &'static str {
        if self.is_held_out() {
            "held out"
        } else {
            "in-sample"
        }
    }

    /// "held out (leave-one-user-out, user B)", "held out (not a training session)", "in-sample".
    pub fn describe(&self) -> String {
        match self {
            Provenance::HeldOut { scheme, fold } => format!("held out ({}, {fold})", scheme.name()),
            Provenance::NotTrainedOn => "held out (not a training session)".to_string(),
            Provenance::InSample => "in-sample (a training session)".to_string(),
        }
    }
}

/// One shard of a run split over `count` processes (`--shard K/N`, K from 1): the units of work
/// (folds of `evaluate`, groups of sessions of `segment`) are numbered in a stable order and unit
/// `u` belongs to shard `u mod N + 1`, so the shards partition the units whatever machine runs
/// them, and a merge of all N gives back the unsharded run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Shard {
    /// 1-based.
    pub index: usize,
    pub count: usize,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ShardError {
    #[error("shard {0:?} is not K/N (e.g. 2/8: the second of eight shards)")]
    Syntax(String),
    #[error("shard {0:?}: K and N must be whole numbers, as in 2/8")]
    NotANumber(String),
    #[error("shard {index}/{count}: N must be at least 1")]
    NoShards { index: usize, count: usize },
    #[error("shard {index}/{count}: K counts from 1 to N ({count})")]
    OutOfRange { index: usize, count: usize },
}

impl Shard {
    /// The whole run as one shard.
    pub const ALL: Shard = Shard { index: 1, count: 1 };

    pub fn new(index: usize, count: usize) -> Result<Shard, ShardError> {
        if count == 0 {
            return Err(ShardError::NoShards { index, count });
        }
        if index == 0 || index > count {
            return Err(ShardError::OutOfRange { index, count });
        }
        Ok(Shard { index, count })
    }

    /// Does unit `u` (0-based, in the run's stable order) belong to this shard?
    pub fn owns(&self, unit: usize) -> bool {
        unit % self.count == self.index - 1
    }
}

impl std::str::FromStr for Shard {
    type Err = ShardError;
    fn from_str(s: &str) -> Result<Shard, ShardError> {
        let (k, n) = s
            .trim()
            .split_once('/')
            .ok_or_else(|| ShardError::Syntax(s.to_string()))?;
        let num = |x: &str| {
            x.trim()
                .parse::<usize>()
                .map_err(|_| ShardError::NotANumber(s.to_string()))
        };
        Shard::new(num(k)?, num(n)?)
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// The predictions of one fold's model: the model and, per test trial it predicted, its index
/// and the prediction.
#[derive(Debug, Clone)]
pub struct FoldOutput<M, P> {
    /// Index into the folds given to [`cross_val_predict`].
    pub fold: usize,
    pub model: M,
    pub predictions: Vec<(usize, P)>,
}

/// scikit-learn's `cross_val_predict`: for each fold, `fit` a model on the fold's training indices
/// (and nothing else: no model knows its fold or its test trials), then `predict` each test index
/// with it. `fit` returns `None` to skip a fold (no usable training trial), `predict` `None` to
/// skip a trial (nothing to predict or score). Test indices that are also training indices are
/// not predicted, so every prediction returned is held out. The first error stops the loop.
pub fn cross_val_predict<M, P, E>(
    folds: &[Fold],
    mut fit: impl FnMut(&[usize]) -> Result<Option<M>, E>,
    mut predict: impl FnMut(&M, usize) -> Result<Option<P>, E>,
) -> Result<Vec<FoldOutput<M, P>>, E> {
    let mut out = Vec::with_capacity(folds.len());
    for (k, f) in folds.iter().enumerate() {
        let Some(model) = fit(&f.train)? else {
            continue;
        };
        let mut predictions = Vec::with_capacity(f.test.len());
        for &i in f.test.iter().filter(|i| !f.train.contains(i)) {
            if let Some(p) = predict(&model, i)? {
                predictions.push((i, p));
            }
        }
        out.push(FoldOutput {
            fold: k,
            model,
            predictions,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(id: &str, s: &str, role: Option<Role>) -> TrialInfo {
        TrialInfo {
            id: id.to_string(),
            surgeon: Some(s.to_string()),
            role,
        }
    }

    #[test]
    fn shards_parse_and_partition_the_units() {
        let s: Shard = "2/3".parse().expect("2/3");
        assert_eq!(s, Shard { index: 2, count: 3 });
        assert_eq!(s.to_string(), "2/3");
        let owned: Vec<usize> = (0..8).filter(|&u| s.owns(u)).collect();
        assert_eq!(owned, vec![1, 4, 7]);
        for u in 0..20 {
            let owners = (1..=3)
                .filter(|&k| Shard::new(k, 3).expect("k").owns(u))
                .count();
            assert_eq!(owners, 1, "unit {u}");
        }
        assert!(Shard::ALL.owns(5));
        assert_eq!(
            "0/3".parse::<Shard>(),
            Err(ShardError::OutOfRange { index: 0, count: 3 })
        );
        assert_eq!(
            "4/3".parse::<Shard>(),
            Err(ShardError::OutOfRange { index: 4, count: 3 })
        );
        assert_eq!(
            "1/0".parse::<Shard>(),
            Err(ShardError::NoShards { index: 1, count: 0 })
        );
        assert_eq!("x".parse::<Shard>(), Err(ShardError::Syntax("x".into())));
        assert_eq!(
            "a/3".parse::<Shard>(),
            Err(ShardError::NotANumber("a/3".into()))
        );
    }

    #[test]
    fn louo_and_loso_partition_the_trials() {
        let trials = [
            t("Suturing_B001", "B", None),
            t("Suturing_B002", "B", None),
            t("Suturing_C001", "C", None),
            t("Suturing_D002", "D", None),
        ];
        let f = folds(&trials, Protocol::LeaveOneUserOut).expect("louo");
        assert_eq!(f.len(), 3);
        assert_eq!(f[0].name, "user B");
        assert_eq!(f[0].test, [0, 1]);
        assert_eq!(f[0].train, [2, 3]);
        let f = folds(&trials, Protocol::LeaveOneSupertrialOut).expect("loso");
        assert_eq!(f.len(), 2);
        assert_eq!(f[0].test, [0, 2]);
        assert_eq!(f[1].test, [1, 3]);
        for fold in &f {
            let mut all: Vec<usize> = fold.train.iter().chain(&fold.test).copied().collect();
            all.sort();
            assert_eq!(all, [0, 1, 2, 3]);
        }
    }

    #[test]
    fn split_needs_both_roles() {
        let trials = [
            t("a1", "A", Some(Role::Train)),
            t("b1", "B", Some(Role::Evaluation)),
        ];
        let f = folds(&trials, Protocol::Split).expect("split");
        assert_eq!((f[0].train.clone(), f[0].test.clone()), (vec![0], vec![1]));
        let only_train = [t("a1", "A", Some(Role::Train))];
        assert_eq!(
            folds(&only_train, Protocol::Split),
            Err(ProtocolError::EmptyRole("evaluation"))
        );
        let none = [t("a1", "A", None)];
        assert_eq!(folds(&none, Protocol::Split), Err(ProtocolError::NoSplit));
    }

    #[test]
    fn louo_errors_name_the_trial() {
        let trials = [TrialInfo {
            id: "x".into(),
            surgeon: None,
            role: None,
        }];
        let e = folds(&trials, Protocol::LeaveOneUserOut).unwrap_err();
        assert!(e.to_string().contains("x has none"));
    }

    #[test]
    fn inner_folds_stay_inside_the_subset() {
        let trials = [
            t("a1", "A", None),
            t("b1", "B", None),
            t("c1", "C", None),
            t("c2", "C", None),
        ];
        let f = inner_folds(&trials, &[0, 2, 3]);
        assert_eq!(f.len(), 2);
        assert_eq!(f[1].test, [2, 3]);
        assert_eq!(f[1].train, [0]);
        let single = inner_folds(&trials, &[2, 3]);
        assert_eq!(single.len(), 2, "one surgeon: leave one trial out");
    }

    /// 8 surgeons B..I with 5, 4, 5, 3, 5, 5, 5, 5 trials (a JIGSAWS-like task).
    fn jigsaws_like() -> Vec<TrialInfo> {
        let mut v = Vec::new();
        for (u, n) in ["B", "C", "D", "E", "F", "G", "H", "I"]
            .iter()
            .zip([5, 4, 5, 3, 5, 5, 5, 5])
        {
            for k in 1..=n {
                v.push(t(&format!("Suturing_{u}00{k}"), u, None));
            }
        }
        v
    }

    #[test]
    fn every_outer_protocol_partitions_the_trials_into_disjoint_test_sets() {
        let trials = jigsaws_like();
        let n = trials.len();
        for (p, n_folds) in [
            (Protocol::LeaveOneUserOut, 8),
            (Protocol::LeaveOneSupertrialOut, 5),
        ] {
            let fs = folds(&trials, p).expect("folds");
            assert_eq!(fs.len(), n_folds, "{p}");
            let mut tested = vec![0usize; n];
            for f in &fs {
                assert!(f.is_held_out(), "{p} {}", f.name);
                let mut all: Vec<usize> = f.train.iter().chain(&f.test).copied().collect();
                all.sort();
                assert_eq!(all, (0..n).collect::<Vec<_>>(), "{p} {}", f.name);
                for &i in &f.test {
                    tested[i] += 1;
                }
            }
            assert_eq!(tested, vec![1; n], "{p}: each trial tested exactly once");
        }
        let louo = folds(&trials, Protocol::LeaveOneUserOut).expect("louo");
        assert!(louo.iter().all(|f| f.is_user_disjoint(&trials)));
        // LOSO tests supertrial 1 of every surgeon while their other trials train: held out,
        // but not user-disjoint.
        let loso = folds(&trials, Protocol::LeaveOneSupertrialOut).expect("loso");
        assert!(loso.iter().all(|f| !f.is_user_disjoint(&trials)));
    }

    #[test]
    fn inner_folds_of_every_outer_fold_stay_inside_its_training_users() {
        let trials = jigsaws_like();
        for outer in folds(&trials, Protocol::LeaveOneUserOut).expect("louo") {
            let test_user = trials[outer.test[0]].surgeon.clone();
            let inner = inner_folds(&trials, &outer.train);
            assert_eq!(
                inner.len(),
                7,
                "{}: one inner fold per training user",
                outer.name
            );
            let mut tested = Vec::new();
            for f in &inner {
                assert!(f.is_user_disjoint(&trials), "{}", f.name);
                for &i in f.train.iter().chain(&f.test) {
                    assert!(
                        outer.train.contains(&i),
                        "{} leaves the training fold",
                        f.name
                    );
                    assert_ne!(trials[i].surgeon, test_user, "{}", f.name);
                }
                tested.extend(f.test.iter().copied());
            }
            tested.sort();
            assert_eq!(tested, outer.train, "{}", outer.name);
        }
    }

    #[test]
    fn held_out_predictions_never_use_the_test_surgeon() {
        let trials = jigsaws_like();
        let (scheme, fs) = held_out_folds(&trials);
        assert_eq!(scheme, HeldOutScheme::LeaveOneUserOut);
        // The "model" is the list of ids it was fitted on; each prediction returns it.
        let mut fitted = 0;
        let out = cross_val_predict(
            &fs,
            |train| {
                fitted += 1;
                Ok::<_, ()>(Some(
                    train
                        .iter()
                        .map(|&i| trials[i].id.clone())
                        .collect::<Vec<_>>(),
                ))
            },
            |model, i| Ok(Some((i, model.clone()))),
        )
        .expect("no error");
        assert_eq!(fitted, 8);
        let mut predicted: Vec<usize> = Vec::new();
        for fo in &out {
            for (i, (j, trained_on)) in &fo.predictions {
                assert_eq!(i, j);
                let surgeon = trials[*i].surgeon.as_deref().expect("surgeon");
                assert_eq!(fs[fo.fold].name, format!("user {surgeon}"));
                assert!(!trained_on.is_empty());
                for id in trained_on {
                    let other = trials.iter().find(|t| &t.id == id).expect("a trial");
                    assert_ne!(other.surgeon.as_deref(), Some(surgeon), "{id} trains {i}");
                }
                assert_eq!(trained_on.len(), trials.len() - fs[fo.fold].test.len());
                predicted.push(*i);
            }
        }
        predicted.sort();
        assert_eq!(predicted, (0..trials.len()).collect::<Vec<_>>());
    }

    #[test]
    fn cross_val_predict_skips_folds_and_trials_and_never_predicts_a_training_trial() {
        let folds = vec![
            Fold {
                name: "a".into(),
                train: vec![1, 2],
                test: vec![0, 1],
            },
            Fold {
                name: "b".into(),
                train: vec![0],
                test: vec![2],
            },
            Fold {
                name: "c".into(),
                train: vec![],
                test: vec![3],
            },
        ];
        let out = cross_val_predict(
            &folds,
            |train| Ok::<_, String>((!train.is_empty()).then(|| train.to_vec())),
            |m, i| Ok((i != 2).then_some(m.len())),
        )
        .expect("ok");
        assert_eq!(out.len(), 2, "fold c has no training trial");
        assert_eq!(out[0].fold, 0);
        assert_eq!(
            out[0].predictions,
            [(0, 2)],
            "1 is a training trial of fold a"
        );
        assert!(
            out[1].predictions.is_empty(),
            "trial 2 is skipped by predict"
        );
        let err = cross_val_predict(
            &folds,
            |_| Err::<Option<()>, _>("boom".to_string()),
            |_, _| Ok(Some(())),
        );
        assert_eq!(err.unwrap_err(), "boom");
    }

    #[test]
    fn held_out_folds_fall_back_to_one_session_out_and_to_in_sample() {
        let no_surgeon = |id: &str| TrialInfo {
            id: id.into(),
            surgeon: None,
            role: None,
        };
        let (s, f) = held_out_folds(&[no_surgeon("x1"), no_surgeon("x2"), no_surgeon("x3")]);
        assert_eq!(s, HeldOutScheme::LeaveOneSessionOut);
        assert_eq!(f.len(), 3);
        assert_eq!(f[1].name, "session x2");
        assert_eq!(
            (f[1].train.clone(), f[1].test.clone()),
            (vec![0, 2], vec![1])
        );
        let one_surgeon = [t("a1", "A", None), t("a2", "A", None)];
        let (s, f) = held_out_folds(&one_surgeon);
        assert_eq!(s, HeldOutScheme::LeaveOneSessionOut);
        assert_eq!(f.len(), 2);
        let (s, f) = held_out_folds(&[t("a1", "A", None)]);
        assert_eq!((s, f.len()), (HeldOutScheme::InSample, 0));
    }

    #[test]
    fn provenance_words() {
        let ids = vec!["a".to_string()];
        assert_eq!(Provenance::of_model("a", &ids), Provenance::InSample);
        assert_eq!(Provenance::of_model("b", &ids), Provenance::NotTrainedOn);
        assert!(!Provenance::InSample.is_held_out());
        let h = Provenance::HeldOut {
            scheme: HeldOutScheme::LeaveOneUserOut,
            fold: "user B".into(),
        };
        assert!(h.is_held_out());
        assert_eq!(h.word(), "held out");
        assert_eq!(h.fold(), Some("user B"));
        assert_eq!(h.describe(), "held out (leave-one-user-out, user B)");
        assert_eq!(Provenance::InSample.word(), "in-sample");
        let j = serde_json::to_value(&h).expect("json");
        assert_eq!(j["kind"], "held_out");
        assert_eq!(j["scheme"], "leave_one_user_out");
    }
}
