//! Agreement between two labelings of the same frames (automatic against manual, or one
//! annotator against another): frame accuracy, per-class and macro F1, Cohen's kappa, the
//! confusion matrix, edit score, segmental F1@k, boundary precision/recall/F1 within a
//! tolerance, and the optimal cluster-to-label assignment for unsupervised labelings.
//!
//! Labels are class ids `0..n_classes` (`&[usize]`, one per frame); [`LabelIndex`] maps label
//! strings to ids. Every score is a fraction in [0, 1] (edit and F1 too, not percentages).
//!
//! Over several trials, [`Aggregation`] says how scores are combined:
//! - [`Aggregation::Pooled`]: counts are summed over all trials, then turned into scores —
//!   frame metrics over all frames together (one confusion matrix), F1@k from the summed
//!   tp/fp/fn (MS-TCN's way), edit as `1 − Σ distances / Σ max segment counts`, boundaries from
//!   summed hits and counts. Segments never run across trials.
//! - [`Aggregation::MeanPerTrial`]: every score is computed per trial and the trial scores
//!   are averaged with equal weight (MS-TCN averages edit this way); per-class F1 averages
//!   over the trials where the class is present.

pub mod assignment;
pub mod boundary;
pub mod effort;
pub mod frame;
pub mod segments;

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

pub use assignment::{ClusterAssignment, assign_clusters, linear_sum_assignment};
pub use boundary::{
    BoundaryCounts, BoundaryScores, Tolerance, boundaries, boundary_counts, boundary_scores,
    match_count,
};
pub use effort::{Effort, correction_effort};
pub use frame::{ClassScores, ConfusionMatrix};
pub use segments::{
    EditCounts, LabelSegment, SegmentCounts, edit_counts, edit_score, f1_at, levenshtein,
    segment_counts, segments,
};

/// What is wrong with the inputs of a metric.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    #[error("the labelings are empty: give at least one frame")]
    Empty,
    #[error(
        "the labelings have different lengths ({truth} true frames, {predicted} predicted): \
         label the same frames in both"
    )]
    LengthMismatch { truth: usize, predicted: usize },
    #[error("{which}, frame {frame}: label {label} is outside 0..{n_classes}")]
    LabelOutOfRange {
        which: &'static str,
        frame: usize,
        label: usize,
        n_classes: usize,
    },
    #[error("confusion matrices of {expected} and {got} classes cannot be added")]
    ClassCount { expected: usize, got: usize },
    #[error("invalid parameter {name} = {value}: expected {expected}")]
    InvalidParameter {
        name: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("{what} has {got} entries but {expected} were expected")]
    Shape {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("cost matrix entry {index} is {value}: every cost must be finite")]
    NonFiniteCost { index: usize, value: f64 },
    #[error("no trials were given: pass at least one pair of labelings")]
    NoTrials,
    #[error("trial {trial}: {source}")]
    InTrial {
        trial: usize,
        source: Box<MetricsError>,
    },
}

pub(crate) fn check_pair(truth: &[usize], predicted: &[usize]) -> Result<(), MetricsError> {
    if truth.len() != predicted.len() {
        return Err(MetricsError::LengthMismatch {
            truth: truth.len(),
            predicted: predicted.len(),
        });
    }
    if truth.is_empty() {
        return Err(MetricsError::Empty);
    }
    Ok(())
}

/// Number of ids: `given` (checked against every label) or the largest label plus one.
pub(crate) fn n_ids(
    which: &'static str,
    labels: &[usize],
    given: Option<usize>,
) -> Result<usize, MetricsError> {
    match given {
        Some(n) => match labels.iter().enumerate().find(|(_, l)| **l >= n) {
            Some((frame, &label)) => Err(MetricsError::LabelOutOfRange {
                which,
                frame,
                label,
                n_classes: n,
            }),
            None => Ok(n),
        },
        None => Ok(labels.iter().max().map_or(1, |m| m + 1)),
    }
}

pub(crate) fn n_classes_of(
    pairs: &[(&[usize], &[usize])],
    given: Option<usize>,
) -> Result<usize, MetricsError> {
    let mut n = given.unwrap_or(1);
    for (trial, (t, p)) in pairs.iter().enumerate() {
        let wrap = |e: MetricsError| {
            if pairs.len() > 1 {
                MetricsError::InTrial {
                    trial,
                    source: Box::new(e),
                }
            } else {
                e
            }
        };
        let nt = n_ids("truth", t, given).map_err(wrap)?;
        let np = n_ids("predicted", p, given).map_err(wrap)?;
        n = n.max(nt).max(np);
    }
    Ok(n)
}

/// Maps label names to dense ids `0..len` (in order of first appearance, or sorted).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LabelIndex {
    names: Vec<String>,
    ids: HashMap<String, usize>,
}

impl LabelIndex {
    pub fn new() -> Self {
        Self::default()
    }

    /// All names occurring in the labelings, sorted (scikit-learn's class order).
    pub fn sorted<S: AsRef<str>>(labelings: &[&[S]]) -> Self {
        let mut names: Vec<String> = labelings
            .iter()
            .flat_map(|l| l.iter().map(|s| s.as_ref().to_string()))
            .collect();
        names.sort();
        names.dedup();
        let ids = names
            .iter()
            .enumerate()
            .map(|(i, n)| (n.clone(), i))
            .collect();
        Self { names, ids }
    }

    /// The id of `name`, adding it if new.
    pub fn id(&mut self, name: &str) -> usize {
        if let Some(&i) = self.ids.get(name) {
            return i;
        }
        self.names.push(name.to_string());
        self.ids.insert(name.to_string(), self.names.len() - 1);
        self.names.len() - 1
    }

    /// The id of `name` if known.
    pub fn get(&self, name: &str) -> Option<usize> {
        self.ids.get(name).copied()
    }

    /// Ids of a labelling of names, adding new names.
    pub fn encode<S: AsRef<str>>(&mut self, labels: &[S]) -> Vec<usize> {
        labels.iter().map(|s| self.id(s.as_ref())).collect()
    }

    pub fn name(&self, id: usize) -> Option<&str> {
        self.names.get(id).map(String::as_str)
    }
    pub fn names(&self) -> &[String] {
        &self.names
    }
    pub fn len(&self) -> usize {
        self.names.len()
    }
    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }
}

/// How scores over several trials are combined (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Aggregation {
    Pooled,
    MeanPerTrial,
}

/// What to compute. Defaults: classes from the data, no background, overlaps 0.1 / 0.25 /
/// 0.5, boundaries trimmed and matched exactly (`Tolerance::Frames(0.0)`); for recordings
/// set a tolerance in seconds, e.g. `Tolerance::Seconds { seconds: 0.5, frame_rate: 30.0 }`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgreementConfig {
    /// Number of classes; `None` = largest label seen plus one.
    pub n_classes: Option<usize>,
    /// Labels left out of the segmental metrics (edit, F1@k) — e.g. "unlabelled". Frame
    /// metrics and boundaries keep them.
    pub background: Vec<usize>,
    /// IoU thresholds for segmental F1.
    pub overlaps: Vec<f64>,
    pub tolerance: Tolerance,
    /// Leave out the boundaries at the first and last frame (mir_eval `trim=True`).
    pub trim_boundaries: bool,
}

impl Default for AgreementConfig {
    fn default() -> Self {
        Self {
            n_classes: None,
            background: Vec::new(),
            overlaps: vec![0.1, 0.25, 0.5],
            tolerance: Tolerance::Frames(0.0),
            trim_boundaries: true,
        }
    }
}

/// All agreement scores for one trial or a set of trials.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Agreement {
    pub aggregation: Aggregation,
    pub n_trials: usize,
    pub n_frames: u64,
    pub accuracy: f64,
    pub macro_f1: f64,
    pub kappa: f64,
    /// Per class; in `MeanPerTrial`, f1/precision/recall are means over the trials where the
    /// class is present, support and predicted are totals.
    pub per_class: Vec<ClassScores>,
    /// Summed over trials in both aggregations (counts).
    pub confusion: ConfusionMatrix,
    pub edit: f64,
    /// `(overlap, F1)` for every configured overlap.
    pub f1_at: Vec<(f64, f64)>,
    pub boundary: BoundaryScores,
}

impl Agreement {
    /// F1 at a configured overlap (e.g. 0.1 for F1@10).
    pub fn f1_at(&self, overlap: f64) -> Option<f64> {
        self.f1_at
            .iter()
            .find(|(o, _)| (o - overlap).abs() < 1e-12)
            .map(|(_, f)| *f)
    }
}

/// Counts of one trial, from which both aggregations are built.
struct TrialCounts {
    confusion: ConfusionMatrix,
    edit: EditCounts,
    segments: Vec<SegmentCounts>,
    boundary: BoundaryCounts,
}

fn trial_counts(
    truth: &[usize],
    predicted: &[usize],
    n_classes: usize,
    config: &AgreementConfig,
) -> Result<TrialCounts, MetricsError> {
    Ok(TrialCounts {
        confusion: ConfusionMatrix::new(truth, predicted, Some(n_classes))?,
        edit: edit_counts(truth, predicted, &config.background)?,
        segments: config
            .overlaps
            .iter()
            .map(|&o| segment_counts(truth, predicted, o, &config.background))
            .collect::<Result<_, _>>()?,
        boundary: boundary_counts(truth, predicted, config.tolerance, config.trim_boundaries)?,
    })
}

/// Agreement of `(truth, predicted)` labelings over one or more trials.
pub fn agreement(
    trials: &[(&[usize], &[usize])],
    config: &AgreementConfig,
    aggregation: Aggregation,
) -> Result<Agreement, MetricsError> {
    if trials.is_empty() {
        return Err(MetricsError::NoTrials);
    }
    for &o in &config.overlaps {
        if !(o > 0.0 && o <= 1.0) {
            return Err(MetricsError::InvalidParameter {
                name: "overlap",
                value: o,
                expected: "IoU thresholds in (0, 1]",
            });
        }
    }
    let n_classes = n_classes_of(trials, config.n_classes)?;
    let counts: Vec<TrialCounts> = trials
        .iter()
        .enumerate()
        .map(|(trial, (t, p))| {
            trial_counts(t, p, n_classes, config).map_err(|e| MetricsError::InTrial {
                trial,
                source: Box::new(e),
            })
        })
        .collect::<Result<_, _>>()?;
    let mut confusion = ConfusionMatrix::zeros(n_classes);
    for c in &counts {
        confusion.add(&c.confusion)?;
    }
    let n_frames = confusion.total();
    let result = match aggregation {
        Aggregation::Pooled => {
            let mut edit = EditCounts::default();
            let mut seg = vec![SegmentCounts::default(); config.overlaps.len()];
            let mut bnd = BoundaryCounts::default();
            for c in &counts {
                edit.distance += c.edit.distance;
                edit.max_segments += c.edit.max_segments;
                for (s, cs) in seg.iter_mut().zip(&c.segments) {
                    s.add(cs);
                }
                bnd.add(&c.boundary);
            }
            Agreement {
                aggregation,
                n_trials: trials.len(),
                n_frames,
                accuracy: confusion.accuracy(),
                macro_f1: confusion.macro_f1(),
                kappa: confusion.cohen_kappa(),
                per_class: confusion.per_class(),
                edit: edit.score(),
                f1_at: config
                    .overlaps
                    .iter()
                    .zip(&seg)
                    .map(|(&o, s)| (o, s.f1()))
                    .collect(),
                boundary: bnd.scores(),
                confusion,
            }
        }
        Aggregation::MeanPerTrial => {
            let k = counts.len() as f64;
            let mean = |f: &dyn Fn(&TrialCounts) -> f64| counts.iter().map(f).sum::<f64>() / k;
            let per_trial_classes: Vec<Vec<ClassScores>> =
                counts.iter().map(|c| c.confusion.per_class()).collect();
            let per_class = (0..n_classes)
                .map(|class| {
                    let present: Vec<&ClassScores> = per_trial_classes
                        .iter()
                        .map(|v| &v[class])
                        .filter(|s| s.f1.is_some())
                        .collect();
                    let avg = |g: &dyn Fn(&ClassScores) -> Option<f64>| {
                        (!present.is_empty()).then(|| {
                            present.iter().filter_map(|s| g(s)).sum::<f64>() / present.len() as f64
                        })
                    };
                    ClassScores {
                        class,
                        support: per_trial_classes.iter().map(|v| v[class].support).sum(),
                        predicted: per_trial_classes.iter().map(|v| v[class].predicted).sum(),
                        precision: avg(&|s| s.precision),
                        recall: avg(&|s| s.recall),
                        f1: avg(&|s| s.f1),
                    }
                })
                .collect();
            let boundary = {
                let scores: Vec<BoundaryScores> =
                    counts.iter().map(|c| c.boundary.scores()).collect();
                BoundaryScores {
                    precision: scores.iter().map(|s| s.precision).sum::<f64>() / k,
                    recall: scores.iter().map(|s| s.recall).sum::<f64>() / k,
                    f1: scores.iter().map(|s| s.f1).sum::<f64>() / k,
                }
            };
            Agreement {
                aggregation,
                n_trials: trials.len(),
                n_frames,
                accuracy: mean(&|c| c.confusion.accuracy()),
                macro_f1: mean(&|c| c.confusion.macro_f1()),
                kappa: mean(&|c| c.confusion.cohen_kappa()),
                per_class,
                edit: mean(&|c| c.edit.score()),
                f1_at: config
                    .overlaps
                    .iter()
                    .enumerate()
                    .map(|(i, &o)| (o, mean(&|c| c.segments[i].f1())))
                    .collect(),
                boundary,
                confusion,
            }
        }
    };
    Ok(result)
}
