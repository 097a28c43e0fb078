//! Automatic surgeme segmentation: supervised Gaussian emissions per gesture (a left-to-right chain
//! of sub-states each), the task grammar estimated from the annotations, Viterbi decoding
//! (`core::hmm::LabelledHmm`).
//!
//! What METHODS.md reports working on real JIGSAWS data, and what this follows:
//! - features: tool-tip positions, linear velocities and gripper angles of both PSMs (14 values),
//!   z-scored on the training fold only;
//! - downsampling to 10 Hz (block means) and a chain of sub-states per gesture;
//! - an emission weight (an "acoustic scale" on the emission log-likelihoods, ~0.03–0.05 on real
//!   data) chosen by inner cross-validation on the training users only — never on test scores.
//!
//! Beyond that: each sub-state's covariance is shrunk towards the identity (in standardised
//! units: each feature's variance over the training frames) by a prior worth
//! `covariance_prior_frames` frames (`core::hmm` documents the MAP formula). With 5 training
//! trials a gesture such as G5 or G9 is often seen once or twice, ~10 frames per sub-state at
//! 10 Hz for a 14 × 14 covariance; its ML Gaussian is near-singular and no test frame reaches it,
//! and with such emissions the inner CV falls back to the smallest emission weight (grammar and
//! durations decide almost alone). Measured on simulated paper-protocol data (README, issue #5):
//! κ = 1 frame (the default) against 2 and 5 over seeds 1–340 gave the highest accuracy, the
//! binding target, with edit and F1@10 within a point of the others; every κ in 1…10 lifted the
//! worst seeds well above κ = 0.
//!
//! Real-world fallbacks (tests/pipeline_numerics.rs): non-finite samples (NaN where a message lacked
//! a field, ±∞) are interpolated linearly between their column's nearest finite samples, in
//! training and in decoding alike ([`finite_features`]); a column without any finite sample is
//! [`SegmentationError::NoFiniteSample`] naming the trial. With a single annotated trial there is no
//! inner fold: the middle candidates of the weight and ratio grids are used. Constant channels are
//! standardised to 0 (`Standardiser`), and a gesture seen in a few frames gets the covariance prior.

use crate::annotate::Track;
use crate::core::hmm::{Emission, EmissionFit, HmmError, LabelledHmm, LabelledHmmConfig};
use crate::core::linalg::Matrix;
use crate::core::metrics::{Aggregation, AgreementConfig, Tolerance, agreement};
use crate::core::mlp::{MlpClassifier, MlpError, MlpParams};
use crate::core::progress::{OnProgress, Progress, no_progress};
use crate::pipeline::features::{
    Standardiser, downsample_labels, downsample_rows, upsample_labels,
};
use crate::pipeline::labels::{LabelSet, frame_labels, runs};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::ops::ControlFlow;

/// One trial as the segmenter sees it.
#[derive(Debug, Clone)]
pub struct SegTrial {
    pub id: String,
    pub surgeon: Option<String>,
    pub times_ns: Vec<i64>,
    pub rate_hz: f64,
    /// Raw features (frames × d), not standardised.
    pub features: Matrix,
    /// Manual label per frame (class ids of the model's label set), `None` where unlabelled.
    pub truth: Option<Vec<Option<usize>>>,
}

impl SegTrial {
    pub fn with_track(mut self, track: &Track, labels: &LabelSet) -> Self {
        self.truth = Some(frame_labels(&self.times_ns, track, labels));
        self
    }
}

/// Parameters of the segmenter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegmentationParams {
    /// Frames are averaged in blocks to about this rate (30 Hz → 10 Hz: blocks of 3).
    pub target_rate_hz: f64,
    /// Sub-states per gesture.
    pub substates: usize,
    /// Emission weights tried by the inner cross-validation; a single value skips it.
    pub emission_weights: Vec<f64>,
    pub reg_covar: f64,
    /// κ of the covariance prior of every sub-state's Gaussian (pseudo-frames of unit variance
    /// in standardised units); 0 = maximum likelihood (models saved before it existed).
    #[serde(default)]
    pub covariance_prior_frames: f64,
    pub transition_pseudocount: f64,
    /// The hybrid model: a frame classifier over a window of frames whose scaled likelihoods
    /// replace the Gaussian emissions (`None`: Gaussian emissions, as models saved before it).
    #[serde(default)]
    pub frame_classifier: Option<FrameClassifierParams>,
    /// Hybrid only: ratios r tried by the inner cross-validation (jointly with the emission
    /// weight w) for adding the grammar HMM's own Gaussian sub-state log-likelihoods to the
    /// classifier's scaled likelihoods, w · (ln p(l | x) − ln p(l) + r · ln N(x; μₛ, Σₛ)) — a
    /// product of the two experts (Hinton 2002), each raised to its power. 0 is the classifier
    /// alone; empty means [0].
    #[serde(default)]
    pub gaussian_ratios: Vec<f64>,
    /// Normalise each trial's features by its own statistics before anything else (Gaussian
    /// sub-states and classifier alike): the whole recording is there when it is segmented, so
    /// this uses no label; it removes the per-surgeon offsets of the workspace (centre) and the
    /// per-surgeon speeds and ranges (standardise) that leave-one-user-out has to generalise across.
    /// `None`: the training fold's global standardisation only (models saved before it existed).
    #[serde(default)]
    pub per_trial: TrialNormalisation,
    /// Hybrid only: trial normalisations of the Gaussian sub-states tried by the inner
    /// cross-validation, jointly with w and r (the classifier's input is standardised per trial
    /// after any of them, so one classifier serves all). Empty: `per_trial` alone.
    #[serde(default)]
    pub trial_normalisations: Vec<TrialNormalisation>,
    /// Shortest segment lengths (seconds) tried by the inner cross-validation, jointly with the
    /// other choices: after decoding, every segment shorter than the chosen length is given to the
    /// neighbour whose label explains its frames better ([`merge_short_segments`]). Empty means [0]
    /// (no post-filter).
    #[serde(default)]
    pub min_segment_s: Vec<f64>,
    /// Derived features appended to every trial's raw features before anything else (Gaussian
    /// sub-states and classifier alike), as [`append_derived`]: distances between 3-vectors — with
    /// `segmentation_groups()` (0, 7) is the distance between the two tool tips in metres — and
    /// lengths of 3-vectors ((3, 10): the two tips' speeds). Empty: none.
    #[serde(default)]
    pub distances: Vec<(usize, usize)>,
    #[serde(default)]
    pub norms: Vec<usize>,
    /// Unsupervised adaptation to the recording being segmented: decode, move every Gaussian
    /// sub-state's mean toward the frames decoded into it (MAP with a prior worth τ frames,
    /// [`LabelledHmm::adapt_means`]), decode again. The τ values here are tried by the inner
    /// cross-validation beside no adaptation, after the other choices are made (so the grid stays
    /// a line, not a product). Empty: no adaptation.
    #[serde(default)]
    pub adapt_frames: Vec<f64>,
    /// Segment insertion penalties q tried by the inner cross-validation, jointly with the other
    /// choices: q is added to the decoding's log score at every change of label
    /// ([`LabelledHmm::decode_emissions_with_insertion`]; speech recognition's word insertion
    /// penalty). q > 0 favours more segments. Empty means [0] (models saved before it existed).
    #[serde(default)]
    pub insertion_penalties: Vec<f64>,
    /// Each sub-state's emission: one full-covariance Gaussian (the default; models saved before it
    /// existed) or a GMM (`covariance_prior_frames` must then be 0; `reg_covar` regularises it).
    #[serde(default = "gaussian_emission")]
    pub emission: Emission,
    /// Fitted on at most this many annotated trials, the model decodes with their own label
    /// sequences as the grammar ([`Segmenter::exemplars`]); 0: always the label bigrams (models
    /// saved before it existed). [`quick`](Self::quick) and [`hybrid`](Self::hybrid) use
    /// [`EXEMPLAR_TRIALS`].
    #[serde(default)]
    pub exemplar_trials: usize,
    /// Position 3-vectors (their first column) aligned to the model before a recording is decoded,
    /// so that a constant offset of an arm's positions (another port placement, another set-up,
    /// another lab's robot frame) changes nothing the model decodes. Each recording's positions are
    /// first moved so that their mean is the training trials' mean
    /// ([`Segmenter::position_reference`]), then decoded once, then moved by one hard-EM step of
    /// the translation's likelihood under the decoded sub-states (`Segmenter::alignment_step`),
    /// and decoded again: a constant offset of the input changes neither step. With
    /// `segmentation_groups()` [`TIP_POSITIONS`] are the two tool tips. The model is trained on
    /// the positions as recorded. Empty: positions as recorded (models saved before it existed).
    #[serde(default)]
    pub align_positions: Vec<usize>,
}

fn gaussian_emission() -> Emission {
    Emission::Gaussian
}

/// How a trial's features are normalised by the trial's own statistics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrialNormalisation {
    #[default]
    None,
    /// Subtract the trial's per-feature mean.
    Centre,
    /// Subtract the trial's per-feature mean and divide by its standard deviation.
    Standardise,
}

/// The frame classifier of the hybrid segmenter: an MLP over the standardised features of the
/// frames at `offsets` (in frames of the downsampled rate, clamped at the ends of the trial).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameClassifierParams {
    pub offsets: Vec<i32>,
    /// Each feature is first averaged over ±`smooth` frames (0: raw), so that the stacked
    /// neighbours summarise their stretch instead of sampling one noisy frame.
    #[serde(default)]
    pub smooth: usize,
    /// Append the frame's position in the recording, t / T in [0, 1]: where a suturing throw
    /// sits in the trial tells which throw it is (the recording is whole when it is segmented).
    #[serde(default)]
    pub position: bool,
    /// Standardise each trial's frames by its own per-feature mean and standard deviation before
    /// the window is stacked (the recording is whole when it is segmented, so this uses no label and
    /// nothing of another trial): removes each surgeon's workspace offset and pace, the variation
    /// that leave-one-user-out has to generalise across (docs/segmentation.md has the measurement).
    #[serde(default)]
    pub per_trial: bool,
    /// Derived inputs appended to every frame before the per-trial standardisation and the window:
    /// the Euclidean distance between the 3-vectors at columns (a, a+3) and (b, b+3) — with
    /// `segmentation_groups()` (0, 7) is the distance between the two tool tips — and the length of
    /// the 3-vector at each column of `norms` ((3, 10): the two tips' speeds). Computed on the
    /// training fold's standardised features. Empty: none (models saved before they existed).
    #[serde(default)]
    pub distances: Vec<(usize, usize)>,
    #[serde(default)]
    pub norms: Vec<usize>,
    pub mlp: MlpParams,
    /// Classifiers in the ensemble: `members` MLPs on the same frames with the seeds `mlp.seed`,
    /// `mlp.seed + 1`, …, whose class probabilities are averaged (Dietterich 2000, "Ensemble
    /// methods in machine learning": averaging networks that differ only in their random start
    /// lowers the variance of their posteriors). The members are trained in parallel. 0 or 1:
    /// one classifier (models saved before it existed).
    #[serde(default = "one")]
    pub members: usize,
}

fn one() -> usize {
    1
}

impl Default for FrameClassifierParams {
    fn default() -> Self {
        FrameClassifierParams {
            // ±8 s around the frame at 10 Hz, denser near it, each a ±0.3 s mean; and the
            // position in the recording. On real JIGSAWS suturing (LOUO, pooled) these widened
            // the ±2 s window of single frames from 80.0 to 81.1 % accuracy; per-trial
            // standardisation then gave 82.0 (knot tying 77.3 → 78.5; docs/segmentation.md).
            offsets: vec![
                -80, -60, -40, -30, -20, -12, -6, -3, 0, 3, 6, 12, 20, 30, 40, 60, 80,
            ],
            smooth: 3,
            position: true,
            per_trial: true,
            distances: Vec::new(),
            norms: Vec::new(),
            mlp: MlpParams {
                hidden: 128,
                max_epochs: 20,
                ..MlpParams::default()
            },
            members: 1,
        }
    }
}

/// The derived features of the quick and hybrid segmenters on `features::segmentation_groups()`
/// (PSM1 position at columns 0–2, linear velocity 3–5, PSM2 position 7–9, linear velocity 10–12):
/// the distance between the two tool tips and each tip's speed, in metres and m/s. Tried on real
/// JIGSAWS (LOUO, pooled, docs/segmentation.md): they lifted every score of both models on both
/// development tasks — hybrid suturing 85.1 → 85.7 % accuracy, edit 89.7 → 89.8, knot tying 82.9 →
/// 83.8 %, edit 86.6 → 87.7; quick suturing 79.4 → 80.8 %, knot tying 82.6 → 83.8 %.
pub const TIP_DISTANCE: (usize, usize) = (0, 7);
pub const TIP_SPEEDS: [usize; 2] = [3, 10];
/// The two tool tips' positions on `features::segmentation_groups()` (PSM1 at columns 0–2, PSM2
/// at 7–9), which the quick and hybrid segmenters align to the model before decoding
/// ([`SegmentationParams::align_positions`]). On real JIGSAWS (LOUO, pooled, docs/results.md) a
/// 2 cm offset of PSM1 took the hybrid from 85.7 to 82.2 % on suturing and from 84.5 to 63.8 % on
/// knot tying (quick: 82.6 → 51.7, 84.7 → 50.5); aligned, it changes nothing, for a cost of
/// 0.2 / 0.9 points of the hybrid's accuracy on the unmoved trials (quick: +0.1 / −2.4).
pub const TIP_POSITIONS: [usize; 2] = [0, 7];

/// Segment insertion penalties q (log score added per change of label,
/// [`LabelledHmm::decode_emissions_with_insertion`]) the quick and hybrid segmenters' inner CV
/// chooses from. On real JIGSAWS the decoded sequences lose segments far more often than they
/// gain them (default hybrid, suturing: 52 deletions, 10 insertions, 12 substitutions over the 38
/// trials); with q chosen by the inner LOUO (4–6 in most folds, docs/segmentation.md) the hybrid's
/// edit rose from 89.8 to 91.2 on suturing and from 89.2 to 91.7 on knot tying.
pub const HYBRID_INSERTION_PENALTIES: [f64; 8] = [0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0];
pub const QUICK_INSERTION_PENALTIES: [f64; 7] = [0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0];

impl SegmentationParams {
    /// The quick segmenter (what the TUI retrains and `--segmenter quick` fits): the grammar HMM
    /// with Gaussian sub-states of [`SegmentationParams::default`], on the segmentation features
    /// plus the tool-tip distance and speeds ([`TIP_DISTANCE`], [`TIP_SPEEDS`]). Needs trials whose
    /// features are `features::segmentation_groups()`.
    ///
    /// The segment insertion penalty q is chosen by the inner CV together with the emission weight
    /// ([`QUICK_INSERTION_PENALTIES`]; the weight grid reaches down to 0.005, since with q > 0
    /// lower weights win): real transcriptions lose segments far more often than they gain them.
    pub fn quick() -> Self {
        SegmentationParams {
            distances: vec![TIP_DISTANCE],
            norms: TIP_SPEEDS.to_vec(),
            emission_weights: vec![0.005, 0.01, 0.02, 0.03, 0.05, 0.1, 0.2, 0.5, 1.0],
            insertion_penalties: QUICK_INSERTION_PENALTIES.to_vec(),
            exemplar_trials: EXEMPLAR_TRIALS,
            align_positions: TIP_POSITIONS.to_vec(),
            ..SegmentationParams::default()
        }
    }

    /// The hybrid MLP / grammar-HMM segmenter (the accurate model: seconds per fold): the
    /// classifier's scaled likelihoods times the Gaussian sub-states' likelihoods to the power r,
    /// the weight w and the ratio r chosen together by inner leave-one-user-out. On real JIGSAWS
    /// (LOUO, pooled) adding the Gaussian part lifted suturing from 82.0 to 85.1 % accuracy and
    /// knot tying from 78.5 to 82.5 % (docs/segmentation.md); the segment insertion penalty
    /// ([`HYBRID_INSERTION_PENALTIES`]) lifted the edit score from 89.8 to 91.2 (suturing) and from
    /// 89.2 to 91.7 (knot tying).
    pub fn hybrid() -> Self {
        SegmentationParams {
            frame_classifier: Some(FrameClassifierParams::default()),
            // With the insertion penalty the inner CV moves to lower weights (0.01–0.05 on real
            // JIGSAWS) and one knot-tying fold to r = 4, so the grids reach down to w = 0.005 and
            // up to r = 8: no fold of either development task chose an edge of any grid.
            emission_weights: vec![
                0.005, 0.0075, 0.01, 0.015, 0.02, 0.03, 0.05, 0.1, 0.2, 0.3, 0.5,
            ],
            gaussian_ratios: vec![0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0],
            insertion_penalties: HYBRID_INSERTION_PENALTIES.to_vec(),
            // Choosing the Gaussian sub-states' trial normalisation by inner CV as well (none,
            // centre, standardise) lowered both development tasks on real JIGSAWS (suturing
            // 85.1 → 84.6 % accuracy, edit 89.7 → 88.8; knot tying edit 86.6 → 84.7;
            // docs/segmentation.md): three more candidates fit the inner folds' noise.
            trial_normalisations: Vec::new(),
            distances: vec![TIP_DISTANCE],
            norms: TIP_SPEEDS.to_vec(),
            exemplar_trials: EXEMPLAR_TRIALS,
            align_positions: TIP_POSITIONS.to_vec(),
            ..SegmentationParams::default()
        }
    }
}

/// The fitted frame classifier with the label priors of its training frames.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FrameModel {
    pub offsets: Vec<i32>,
    #[serde(default)]
    pub smooth: usize,
    #[serde(default)]
    pub position: bool,
    #[serde(default)]
    pub per_trial: bool,
    #[serde(default)]
    pub distances: Vec<(usize, usize)>,
    #[serde(default)]
    pub norms: Vec<usize>,
    pub mlp: MlpClassifier,
    /// The ensemble's other members (`FrameClassifierParams::members` − 1; empty: `mlp` alone).
    #[serde(default)]
    pub members: Vec<MlpClassifier>,
    /// ln p(label) over the training frames (the divisor of the scaled likelihood).
    pub log_prior: Vec<f64>,
}

impl FrameModel {
    /// ln p(label | window) per frame (frames × labels, row-major): the mean of the members'
    /// probabilities, ln (1/K Σₖ pₖ), by log-sum-exp.
    fn predict_log_proba(&self, x: &Matrix) -> Result<Vec<f64>, MlpError> {
        let mut lp = self.mlp.predict_log_proba(x)?;
        if self.members.is_empty() {
            return Ok(lp);
        }
        let others: Vec<Vec<f64>> = self
            .members
            .iter()
            .map(|m| m.predict_log_proba(x))
            .collect::<Result<_, _>>()?;
        let ln_k = ((others.len() + 1) as f64).ln();
        for (i, v) in lp.iter_mut().enumerate() {
            let m = others.iter().map(|o| o[i]).fold(*v, f64::max);
            if m == f64::NEG_INFINITY {
                continue;
            }
            let sum = (*v - m).exp() + others.iter().map(|o| (o[i] - m).exp()).sum::<f64>();
            *v = m + sum.ln() - ln_k;
        }
        Ok(lp)
    }
}

/// Rows of `x` stacked at `offsets` around every frame (clamped at the ends): T × (d · |offsets|).
pub fn context_rows(x: &Matrix, offsets: &[i32]) -> Matrix {
    let (n, d) = (x.rows(), x.cols());
    let mut data = Vec::with_capacity(n * d * offsets.len());
    for t in 0..n {
        for &o in offsets {
            let j = (t as i64 + o as i64).clamp(0, n as i64 - 1) as usize;
            data.extend_from_slice(x.row(j));
        }
    }
    Matrix::new(n, d * offsets.len(), data).expect("n rows of d·|offsets| values")
}

/// A trial's features with every non-finite sample (NaN where a message lacked the field, ±∞ from
/// a broken writer) replaced by linear interpolation in row order between the nearest finite
/// samples of its column, or the nearest one at the ends. Borrowed when all are finite; a column
/// without any finite sample is an error naming the trial and column.
pub fn finite_features<'a>(
    x: &'a Matrix,
    trial: &str,
) -> Result<Cow<'a, Matrix>, SegmentationError> {
    if x.as_slice().iter().all(|v| v.is_finite()) {
        return Ok(Cow::Borrowed(x));
    }
    let (n, d) = (x.rows(), x.cols());
    let mut data = x.as_slice().to_vec();
    for j in 0..d {
        let finite: Vec<usize> = (0..n).filter(|&i| data[i * d + j].is_finite()).collect();
        let (Some(&first), Some(&last)) = (finite.first(), finite.last()) else {
            return Err(SegmentationError::NoFiniteSample {
                trial: trial.to_string(),
                column: j,
            });
        };
        for i in 0..first {
            data[i * d + j] = data[first * d + j];
        }
        for i in last + 1..n {
            data[i * d + j] = data[last * d + j];
        }
        for w in finite.windows(2) {
            let (a, b) = (w[0], w[1]);
            let (va, vb) = (data[a * d + j], data[b * d + j]);
            for i in a + 1..b {
                let f = (i - a) as f64 / (b - a) as f64;
                data[i * d + j] = va + (vb - va) * f;
            }
        }
    }
    Ok(Cow::Owned(
        Matrix::new(n, d, data).expect("the same n × d values"),
    ))
}

/// A trial's features normalised by its own statistics as `how` says.
fn trial_features(x: &Matrix, how: TrialNormalisation) -> Cow<'_, Matrix> {
    match how {
        TrialNormalisation::None => Cow::Borrowed(x),
        TrialNormalisation::Standardise => {
            Cow::Owned(Standardiser::fit(std::iter::once(x)).transform(x))
        }
        TrialNormalisation::Centre => {
            let (n, d) = (x.rows(), x.cols());
            let mut mean = vec![0.0; d];
            for t in 0..n {
                for (m, v) in mean.iter_mut().zip(x.row(t)) {
                    *m += v / n as f64;
                }
            }
            let mut data = Vec::with_capacity(n * d);
            for t in 0..n {
                data.extend(x.row(t).iter().zip(&mean).map(|(v, m)| v - m));
            }
            Cow::Owned(Matrix::new(n, d, data).expect("n × d values"))
        }
    }
}

/// `x` with derived columns appended: per frame the Euclidean distance between the 3-vectors at
/// columns (a, a+3) and (b, b+3) of each pair of `distances`, then the length of the 3-vector at
/// each column of `norms` (columns beyond `x`'s count as 0).
pub fn append_derived(x: &Matrix, distances: &[(usize, usize)], norms: &[usize]) -> Matrix {
    let (n, d) = (x.rows(), x.cols());
    let len3 = |f: &dyn Fn(usize) -> f64| (0..3).map(|k| f(k) * f(k)).sum::<f64>().sqrt();
    let mut data = Vec::with_capacity(n * (d + distances.len() + norms.len()));
    for t in 0..n {
        let r = x.row(t);
        let at = |j: usize| r.get(j).copied().unwrap_or(0.0);
        data.extend_from_slice(r);
        for &(a, b) in distances {
            data.push(len3(&|k| at(a + k) - at(b + k)));
        }
        for &a in norms {
            data.push(len3(&|k| at(a + k)));
        }
    }
    Matrix::new(n, d + distances.len() + norms.len(), data).expect("n rows of the new width")
}

/// A trial's features as every part of the model sees them: the derived columns of
/// `SegmentationParams::distances` / `norms` appended to the raw features, then the trial
/// normalisation.
fn model_features<'a>(x: &'a Matrix, p: &SegmentationParams) -> Cow<'a, Matrix> {
    if p.distances.is_empty() && p.norms.is_empty() {
        return trial_features(x, p.per_trial);
    }
    let d = append_derived(x, &p.distances, &p.norms);
    Cow::Owned(trial_features(&d, p.per_trial).into_owned())
}

/// The columns of the 3-vectors starting at `starts`, those below `d`.
fn position_columns(starts: &[usize], d: usize) -> Vec<usize> {
    starts
        .iter()
        .flat_map(|&a| a..a + 3)
        .filter(|&j| j < d)
        .collect()
}

/// A sub-state's Gaussian mean and the diagonal of its covariance.
type StateMoments = (Vec<f64>, Vec<f64>);

/// Add `by` to every row of column `j`.
fn shift_column(x: &mut Matrix, j: usize, by: f64) {
    for t in 0..x.rows() {
        x.set(t, j, x.get(t, j) + by);
    }
}

/// Mean of column `j` over the rows of `x` (0 for no rows).
fn column_mean(x: &Matrix, j: usize) -> f64 {
    (0..x.rows()).map(|t| x.get(t, j)).sum::<f64>() / x.rows().max(1) as f64
}

/// Moving average of every column over ±`h` rows (the window shrinks at the ends).
pub fn moving_average(x: &Matrix, h: usize) -> Matrix {
    if h == 0 || x.rows() == 0 {
        return x.clone();
    }
    let (n, d) = (x.rows(), x.cols());
    // Prefix sums per column: mean over [a, b) = (S[b] − S[a]) / (b − a).
    let mut prefix = vec![0.0; (n + 1) * d];
    for t in 0..n {
        for j in 0..d {
            prefix[(t + 1) * d + j] = prefix[t * d + j] + x.get(t, j);
        }
    }
    let mut data = Vec::with_capacity(n * d);
    for t in 0..n {
        let (a, b) = (t.saturating_sub(h), (t + h + 1).min(n));
        for j in 0..d {
            data.push((prefix[b * d + j] - prefix[a * d + j]) / (b - a) as f64);
        }
    }
    Matrix::new(n, d, data).expect("n × d values")
}

/// The frame classifier's input for a standardised, downsampled trial: smoothed, stacked at the
/// offsets, with the relative position appended when asked for.
#[allow(clippy::too_many_arguments)] // the input recipe's parts, as FrameModel stores them
fn classifier_input(
    x: &Matrix,
    offsets: &[i32],
    smooth: usize,
    position: bool,
    per_trial: bool,
    distances: &[(usize, usize)],
    norms: &[usize],
) -> Matrix {
    let derived;
    let x = if distances.is_empty() && norms.is_empty() {
        x
    } else {
        derived = append_derived(x, distances, norms);
        &derived
    };
    let own;
    let x = if per_trial {
        own = Standardiser::fit(std::iter::once(x)).transform(x);
        &own
    } else {
        x
    };
    let c = context_rows(&moving_average(x, smooth), offsets);
    if !position {
        return c;
    }
    let (n, w) = (c.rows(), c.cols());
    let mut data = Vec::with_capacity(n * (w + 1));
    for t in 0..n {
        data.extend_from_slice(c.row(t));
        data.push(if n > 1 {
            t as f64 / (n - 1) as f64
        } else {
            0.0
        });
    }
    Matrix::new(n, w + 1, data).expect("n × (w + 1) values")
}

impl Default for SegmentationParams {
    fn default() -> Self {
        SegmentationParams {
            target_rate_hz: 10.0,
            substates: 3,
            emission_weights: vec![0.01, 0.02, 0.03, 0.05, 0.1, 0.2, 0.5, 1.0],
            reg_covar: 1e-3,
            covariance_prior_frames: 1.0,
            transition_pseudocount: 0.1,
            frame_classifier: None,
            gaussian_ratios: Vec::new(),
            per_trial: TrialNormalisation::None,
            trial_normalisations: Vec::new(),
            min_segment_s: Vec::new(),
            distances: Vec::new(),
            norms: Vec::new(),
            adapt_frames: Vec::new(),
            insertion_penalties: Vec::new(),
            emission: Emission::Gaussian,
            exemplar_trials: 0,
            align_positions: Vec::new(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SegmentationError {
    #[error("no annotated training trials: the segmenter learns from manual surgeme annotations")]
    NoTraining,
    #[error("trial {0} has {1} feature columns, the model has {2}")]
    Dimension(String, usize, usize),
    #[error("HMM: {0}")]
    Hmm(#[from] HmmError),
    #[error("frame classifier: {0}")]
    Mlp(#[from] MlpError),
    #[error("scoring: {0}")]
    Metrics(#[from] crate::core::metrics::MetricsError),
    #[error("cancelled")]
    Cancelled,
    #[error(
        "trial {trial:?}: feature column {column} has no finite sample (every value NaN or infinite)"
    )]
    NoFiniteSample { trial: String, column: usize },
    #[error(
        "{what}: the 3-vector at column {column} does not fit in the {width} feature columns (it needs columns {column}..{})",
        column + 3
    )]
    DerivedColumn {
        what: &'static str,
        column: usize,
        width: usize,
    },
}

/// A fitted segmenter.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Segmenter {
    pub params: SegmentationParams,
    pub labels: LabelSet,
    pub standardiser: Standardiser,
    pub factor: usize,
    pub hmm: LabelledHmm,
    /// The hybrid model's frame classifier; `None`: the HMM's own Gaussian emissions.
    #[serde(default)]
    pub frame_model: Option<FrameModel>,
    /// The emission weight in use and the inner-CV score (mean of accuracy, edit, F1@10) of each
    /// candidate, when it was chosen by cross-validation.
    pub emission_weight: f64,
    pub weight_scores: Vec<(f64, f64)>,
    /// The ratio r of the Gaussian log-likelihoods in the hybrid's emissions (0: none; models
    /// saved before it existed).
    #[serde(default)]
    pub gaussian_ratio: f64,
    /// Segments shorter than this many frames of the downsampled rate are merged into a neighbour
    /// after decoding (0: none; models saved before it existed).
    #[serde(default)]
    pub min_segment_frames: usize,
    /// τ of the unsupervised mean adaptation to each segmented recording (`None`: none; models
    /// saved before it existed).
    #[serde(default)]
    pub adapt_frames: Option<f64>,
    /// The segment insertion penalty q in use (0: none; models saved before it existed).
    #[serde(default)]
    pub insertion_penalty: f64,
    /// With few annotated trials (≤ [`EXEMPLAR_TRIALS`]): their label sequences, and
    /// [`segment`](Self::segment) decodes with the grammar "one of these sequences"
    /// (`pipeline::assist::decode_by_exemplars`) instead of the label bigrams. Empty: bigrams
    /// (more trials, and models saved before it existed).
    #[serde(default)]
    pub exemplars: Vec<Vec<usize>>,
    /// The training trials' per-trial summaries of the model's input features, against which a
    /// recording is scored for how far it is from them ([`novelty`](Self::novelty)). `None`:
    /// fewer than three training trials, or models saved before it existed.
    #[serde(default)]
    pub spread: Option<crate::pipeline::novelty::TrialSpread>,
    /// Per column of `params.align_positions`' 3-vectors: the mean over the training trials of
    /// each trial's mean position, where the alignment starts a recording from. Empty:
    /// no alignment (models saved before it existed).
    #[serde(default)]
    pub position_reference: Vec<f64>,
}

/// Models fitted on at most this many annotated trials decode with their trials' own label
/// sequences as the grammar ([`Segmenter::exemplars`]). Chosen on the real development tasks
/// (JIGSAWS Suturing and Knot_Tying, leave-one-user-out learning curves, docs/assist.md): with 1, 3
/// and 8 trials the exemplar grammar lowered the correction effort on both tasks (suturing 0.619 →
/// 0.439, 0.360 → 0.302, 0.270 → 0.267; knot tying 0.539 → 0.369, 0.445 → 0.314, 0.291 → 0.253),
/// with all other surgeons' trials (31–33) it raised it on both (0.216 → 0.237, 0.193 → 0.209).
pub const EXEMPLAR_TRIALS: usize = 8;

/// The label sequence of a trial's labels: its labelled runs in order, a label repeated across an
/// unlabelled gap kept once (a decoding cannot tell the two apart).
pub fn label_sequence(truth: &[Option<usize>]) -> Vec<usize> {
    let mut seq: Vec<usize> = crate::pipeline::labels::runs(truth)
        .into_iter()
        .filter_map(|r| r.2)
        .collect();
    seq.dedup();
    seq
}

fn block_factor(rate_hz: f64, target: f64) -> usize {
    if rate_hz > 0.0 && target > 0.0 {
        ((rate_hz / target).round() as usize).max(1)
    } else {
        1
    }
}

/// Labelled runs of a trial after downsampling: (features, labels) pieces without unlabelled
/// frames (real transcriptions have gaps and unlabelled starts and ends).
fn labelled_pieces(
    x: &Matrix,
    truth: &[Option<usize>],
    factor: usize,
) -> Vec<(Matrix, Vec<usize>)> {
    let xd = downsample_rows(x, factor);
    let ld = downsample_labels(truth, factor);
    let mut out = Vec::new();
    let is_some: Vec<bool> = ld.iter().map(|l| l.is_some()).collect();
    for (a, b, some) in runs(&is_some) {
        if !some || b - a < 2 {
            continue;
        }
        let d = xd.cols();
        let mut data = Vec::with_capacity((b - a) * d);
        for i in a..b {
            data.extend_from_slice(xd.row(i));
        }
        let m = Matrix::new(b - a, d, data).expect("rows of d values");
        let l: Vec<usize> = ld[a..b].iter().map(|l| l.expect("labelled run")).collect();
        out.push((m, l));
    }
    out
}

fn fit_hmm(
    params: &SegmentationParams,
    n_labels: usize,
    weight: f64,
    pieces: &[(Matrix, Vec<usize>)],
    fit_emission: EmissionFit<'_>,
    on_progress: OnProgress<'_>,
) -> Result<LabelledHmm, SegmentationError> {
    let config = LabelledHmmConfig::new(n_labels)
        .substates(params.substates)
        .emission_weight(weight)
        .reg_covar(params.reg_covar)
        // Standardised features: τ = 1 is each feature's variance over the training frames.
        .covariance_prior(params.covariance_prior_frames, 1.0)
        .transition_pseudocount(params.transition_pseudocount)
        .emission(params.emission)
        .use_end(false);
    let xs: Vec<Matrix> = pieces.iter().map(|p| p.0.clone()).collect();
    let ls: Vec<&[usize]> = pieces.iter().map(|p| p.1.as_slice()).collect();
    LabelledHmm::fit_with(&config, &xs, &ls, fit_emission, on_progress).map_err(|e| match e {
        HmmError::Cancelled { .. } => SegmentationError::Cancelled,
        e => SegmentationError::Hmm(e),
    })
}

/// Give every segment of `labels` shorter than `min` frames to a neighbour, shortest first: to the
/// neighbour whose label explains the segment's frames better, Σₜ maxₛ ln e[t, s] over the label's
/// sub-states s of the (unweighted) emission log-likelihoods `em` (T × n_labels · substates); a
/// segment at an end goes to its one neighbour. Runs that become adjacent with one label merge. A
/// post-filter against the one- and two-frame insertions of a frame-wise emission model (edit score);
/// `min` ≤ 1 changes nothing.
pub fn merge_short_segments(labels: &mut [usize], em: &[f64], substates: usize, min: usize) {
    if min <= 1 || labels.is_empty() {
        return;
    }
    let t_len = labels.len();
    let ns = em.len() / t_len.max(1);
    let fit = |l: usize, a: usize, b: usize| -> f64 {
        (a..b)
            .map(|t| {
                (0..substates)
                    .filter_map(|k| em.get(t * ns + l * substates + k))
                    .fold(f64::NEG_INFINITY, |m, &v| m.max(v))
            })
            .map(|v| if v.is_finite() { v } else { -1e300 })
            .sum()
    };
    loop {
        // Runs (start, end, label); the shortest one under `min`, the earliest on a tie.
        let mut runs: Vec<(usize, usize, usize)> = Vec::new();
        for (t, &l) in labels.iter().enumerate() {
            match runs.last_mut() {
                Some(r) if r.2 == l => r.1 = t + 1,
                _ => runs.push((t, t + 1, l)),
            }
        }
        if runs.len() < 2 {
            return;
        }
        let Some(i) = (0..runs.len())
            .filter(|&i| runs[i].1 - runs[i].0 < min)
            .min_by_key(|&i| (runs[i].1 - runs[i].0, i))
        else {
            return;
        };
        let (a, b, _) = runs[i];
        let to = match (
            i.checked_sub(1).map(|j| runs[j].2),
            runs.get(i + 1).map(|r| r.2),
        ) {
            (Some(p), Some(n)) if p == n => p,
            (Some(p), Some(n)) => {
                if fit(n, a, b) > fit(p, a, b) {
                    n
                } else {
                    p
                }
            }
            (Some(p), None) => p,
            (None, Some(n)) => n,
            (None, None) => return,
        };
        labels[a..b].fill(to);
    }
}

/// Mean of accuracy, edit and F1@10 (the three headline scores) over the labelled frames.
fn quick_score(truth: &[&[Option<usize>]], pred: &[Vec<usize>]) -> Result<f64, SegmentationError> {
    let mut pairs_t = Vec::new();
    let mut pairs_p = Vec::new();
    for (t, p) in truth.iter().zip(pred) {
        let mut tt = Vec::new();
        let mut pp = Vec::new();
        for (a, b) in t.iter().zip(p) {
            if let Some(a) = a {
                tt.push(*a);
                pp.push(*b);
            }
        }
        if !tt.is_empty() {
            pairs_t.push(tt);
            pairs_p.push(pp);
        }
    }
    if pairs_t.is_empty() {
        return Ok(0.0);
    }
    let trials: Vec<(&[usize], &[usize])> = pairs_t
        .iter()
        .zip(&pairs_p)
        .map(|(a, b)| (a.as_slice(), b.as_slice()))
        .collect();
    let cfg = AgreementConfig {
        overlaps: vec![0.1],
        tolerance: Tolerance::Frames(0.0),
        ..Default::default()
    };
    let a = agreement(&trials, &cfg, Aggregation::Pooled)?;
    Ok((a.accuracy + a.edit + a.f1_at(0.1).unwrap_or(0.0)) / 3.0)
}

impl SegmentationParams {
    /// Fit on annotated trials. With several emission weights, each is scored by inner
    /// leave-one-user-out cross-validation on these trials (leave-one-trial-out with one surgeon),
    /// and the best is used for the final model fitted on all of them.
    pub fn fit(
        &self,
        train: &[SegTrial],
        labels: &LabelSet,
        on_progress: OnProgress<'_>,
    ) -> Result<Segmenter, SegmentationError> {
        self.fit_with(train, labels, &mut LabelledHmm::fit_emission, on_progress)
    }

    /// As [`fit`](Self::fit), with every sub-state emission (of the inner-CV models and of the
    /// final one) fitted through `fit_emission` — `train::retrain` passes a cache keyed by the
    /// content of each sub-state's frames, so a quick retrain after an edit refits only the
    /// gestures whose frames changed.
    pub fn fit_with(
        &self,
        train: &[SegTrial],
        labels: &LabelSet,
        fit_emission: EmissionFit<'_>,
        on_progress: OnProgress<'_>,
    ) -> Result<Segmenter, SegmentationError> {
        let annotated: Vec<&SegTrial> = train.iter().filter(|t| t.truth.is_some()).collect();
        if annotated.is_empty() || labels.is_empty() {
            return Err(SegmentationError::NoTraining);
        }
        // Missing or broken samples (NaN, ±∞) are interpolated (`finite_features`).
        let cleaned: Vec<Option<SegTrial>> = annotated
            .iter()
            .map(|t| {
                Ok(match finite_features(&t.features, &t.id)? {
                    Cow::Borrowed(_) => None,
                    Cow::Owned(features) => Some(SegTrial {
                        features,
                        ..(*t).clone()
                    }),
                })
            })
            .collect::<Result<_, SegmentationError>>()?;
        let annotated: Vec<&SegTrial> = annotated
            .iter()
            .zip(&cleaned)
            .map(|(t, c)| c.as_ref().unwrap_or(t))
            .collect();
        let d = annotated[0].features.cols();
        for t in &annotated {
            if t.features.cols() != d {
                return Err(SegmentationError::Dimension(
                    t.id.clone(),
                    t.features.cols(),
                    d,
                ));
            }
        }
        // Derived features read 3-vectors of the raw features: each must fit in them.
        let fc = self.frame_classifier.as_ref();
        let model_d = d + self.distances.len() + self.norms.len();
        let pairs =
            |ds: &[(usize, usize)]| ds.iter().flat_map(|&(a, b)| [a, b]).collect::<Vec<_>>();
        let reads = [
            (d, pairs(&self.distances), "distances"),
            (d, self.norms.clone(), "norms"),
            (
                model_d,
                fc.map(|f| pairs(&f.distances)).unwrap_or_default(),
                "frame_classifier.distances",
            ),
            (
                model_d,
                fc.map(|f| f.norms.clone()).unwrap_or_default(),
                "frame_classifier.norms",
            ),
        ];
        for (width, starts, what) in reads {
            if let Some(&a) = starts.iter().find(|&&a| a + 3 > width) {
                return Err(SegmentationError::DerivedColumn {
                    what,
                    column: a,
                    width,
                });
            }
        }
        let factor = block_factor(annotated[0].rate_hz, self.target_rate_hz);
        let mut weight = self.emission_weights.first().copied().unwrap_or(1.0);
        let mut weight_scores = Vec::new();
        let mut gaussian_ratio = self.gaussian_ratios.first().copied().unwrap_or(0.0);
        let mut per_trial = self.per_trial;
        // The normalisations the inner CV compares; the classifier is fitted once per inner fold
        // and shared (its input is standardised per trial after any of them).
        let norms: Vec<TrialNormalisation> = match &self.frame_classifier {
            Some(fc) if fc.per_trial && !self.trial_normalisations.is_empty() => {
                self.trial_normalisations.clone()
            }
            _ => vec![self.per_trial],
        };
        // Shortest segments in frames of the downsampled rate.
        let rate = annotated[0].rate_hz / factor as f64;
        let mins: Vec<usize> = if self.min_segment_s.is_empty() {
            vec![0]
        } else {
            self.min_segment_s
                .iter()
                .map(|&m| (m.max(0.0) * rate).round() as usize)
                .collect()
        };
        // Without an inner CV: the middle candidate (the only one, or as for the other grids).
        let mut min_frames = mins[mins.len() / 2];
        let pens: Vec<f64> = if self.insertion_penalties.is_empty() {
            vec![0.0]
        } else {
            self.insertion_penalties.clone()
        };
        let mut insertion = pens[pens.len() / 2];
        let choices = self.emission_weights.len() > 1
            || pens.len() > 1
            || self.gaussian_ratios.len() > 1
            || norms.len() > 1
            || mins.len() > 1
            || !self.adapt_frames.is_empty();
        let mut adapt = None;
        if choices && annotated.len() < 2 {
            // One annotated trial (the first one annotated in the TUI, say): no fold to
            // cross-validate on, so the middle candidates of the grids are used.
            let mid = |v: &[f64], d: f64| v.get(v.len() / 2).copied().unwrap_or(d);
            weight = mid(&self.emission_weights, 1.0);
            if self.frame_classifier.is_some() {
                gaussian_ratio = mid(&self.gaussian_ratios, 0.0);
            }
        } else if choices {
            // Inner folds by surgeon (or by trial).
            let keys: Vec<String> = annotated
                .iter()
                .map(|t| t.surgeon.clone().unwrap_or_else(|| t.id.clone()))
                .collect();
            let mut uniq = keys.clone();
            uniq.sort();
            uniq.dedup();
            let keys: Vec<String> = if uniq.len() >= 2 {
                keys
            } else {
                annotated.iter().map(|t| t.id.clone()).collect()
            };
            let mut groups = keys.clone();
            groups.sort();
            groups.dedup();
            let ratios: Vec<f64> =
                if self.frame_classifier.is_some() && !self.gaussian_ratios.is_empty() {
                    self.gaussian_ratios.clone()
                } else {
                    vec![0.0]
                };
            let nw = self.emission_weights.len();
            let nr = ratios.len();
            let nm = mins.len();
            let nq = pens.len();
            // preds[(((ni · nr + ri) · nq + qi) · nm + mi) · nw + wi]: the inner-CV labels of
            // normalisation ni, ratio ri, insertion penalty qi, shortest segment mi and weight wi.
            let at = |ni: usize, ri: usize, qi: usize, mi: usize, wi: usize| {
                (((ni * nr + ri) * nq + qi) * nm + mi) * nw + wi
            };
            let mut preds: Vec<Vec<Vec<usize>>> = vec![Vec::new(); norms.len() * nr * nq * nm * nw];
            let mut truths: Vec<&[Option<usize>]> = Vec::new();
            // With adaptation candidates: each inner model's HMM and its test trials' emission
            // parts, to try the τ values once the other choices are made.
            let mut kept: Vec<InnerModel> = Vec::new();
            let n_folds = groups.len();
            for (fi, g) in groups.iter().enumerate() {
                if on_progress(Progress {
                    phase: "inner cv",
                    step: fi + 1,
                    total: Some(n_folds),
                    value: None,
                })
                .is_break()
                {
                    return Err(SegmentationError::Cancelled);
                }
                let tr: Vec<&SegTrial> = (0..annotated.len())
                    .filter(|&i| keys[i] != *g)
                    .map(|i| annotated[i])
                    .collect();
                let te: Vec<&SegTrial> = (0..annotated.len())
                    .filter(|&i| keys[i] == *g)
                    .map(|i| annotated[i])
                    .collect();
                for t in &te {
                    truths.push(t.truth.as_deref().expect("annotated"));
                }
                let mut shared: Option<FrameModel> = None;
                for (ni, &norm) in norms.iter().enumerate() {
                    let p = SegmentationParams {
                        per_trial: norm,
                        ..self.clone()
                    };
                    let model = p.fit_fixed(
                        &tr,
                        labels,
                        factor,
                        1.0,
                        shared.take(),
                        fit_emission,
                        &mut |_| ControlFlow::Continue(()),
                    )?;
                    let parts: Vec<EmissionParts> = te
                        .iter()
                        .map(|t| model.emission_parts(&t.features))
                        .collect::<Result<_, _>>()?;
                    // Every (weight, penalty) candidate decodes the same emissions: in parallel
                    // on the rayon pool, the results kept in candidate order.
                    let combos: Vec<(usize, usize)> = (0..nw)
                        .flat_map(|wi| (0..nq).map(move |qi| (wi, qi)))
                        .collect();
                    let k = model.hmm.substates();
                    for (ri, &r) in ratios.iter().enumerate() {
                        for (t, part) in te.iter().zip(parts.iter()) {
                            let em = part.combine(r);
                            let rows = t.features.rows();
                            let decoded: Vec<Result<Vec<Vec<usize>>, SegmentationError>> = combos
                                .par_iter()
                                .map(|&(wi, qi)| {
                                    let w = self.emission_weights[wi];
                                    let d = model
                                        .hmm
                                        .decode_emissions_with_insertion(&em, w, pens[qi])?
                                        .labels;
                                    Ok(mins
                                        .iter()
                                        .map(|&m| {
                                            let mut seg = d.clone();
                                            merge_short_segments(&mut seg, &em, k, m);
                                            upsample_labels(&seg, factor, rows)
                                        })
                                        .collect())
                                })
                                .collect();
                            for (&(wi, qi), labels) in combos.iter().zip(decoded) {
                                for (mi, l) in labels?.into_iter().enumerate() {
                                    preds[at(ni, ri, qi, mi, wi)].push(l);
                                }
                            }
                        }
                    }
                    if !self.adapt_frames.is_empty() {
                        let rows = te.iter().map(|t| t.features.rows());
                        kept.push((ni, model.hmm.clone(), rows.zip(parts).collect()));
                    }
                    shared = model.frame_model;
                }
            }
            let mut best = f64::NEG_INFINITY;
            for (ni, &norm) in norms.iter().enumerate() {
                for (ri, &r) in ratios.iter().enumerate() {
                    for (qi, &q) in pens.iter().enumerate() {
                        for (mi, &m) in mins.iter().enumerate() {
                            let mut scores = Vec::with_capacity(nw);
                            for (wi, &w) in self.emission_weights.iter().enumerate() {
                                let p = &preds[at(ni, ri, qi, mi, wi)];
                                scores.push((w, quick_score(&truths, p)?));
                            }
                            for &(w, s) in &scores {
                                if s > best {
                                    best = s;
                                    weight = w;
                                    gaussian_ratio = r;
                                    per_trial = norm;
                                    min_frames = m;
                                    insertion = q;
                                    weight_scores = scores.clone();
                                }
                            }
                        }
                    }
                }
            }
            // The adaptation's τ, given the choices above (a τ must beat no adaptation).
            let chosen_ni = norms.iter().position(|&n| n == per_trial).unwrap_or(0);
            for &tau in &self.adapt_frames {
                let mut pred = Vec::with_capacity(truths.len());
                for (ni, hmm, parts) in &kept {
                    if *ni != chosen_ni {
                        continue;
                    }
                    for (rows, part) in parts {
                        let r = if self.frame_classifier.is_some() {
                            gaussian_ratio
                        } else {
                            0.0
                        };
                        let choice = Decoding {
                            ratio: r,
                            weight,
                            adapt: Some(tau),
                            min_frames,
                            insertion,
                        };
                        let seg = decode_parts(hmm, part, &choice)?;
                        pred.push(upsample_labels(&seg, factor, *rows));
                    }
                }
                let s = quick_score(&truths, &pred)?;
                if s > best {
                    best = s;
                    adapt = Some(tau);
                }
            }
        }
        let chosen = SegmentationParams {
            per_trial,
            ..self.clone()
        };
        let mut model = chosen.fit_fixed(
            &annotated,
            labels,
            factor,
            weight,
            None,
            fit_emission,
            on_progress,
        )?;
        model.weight_scores = weight_scores;
        model.min_segment_frames = min_frames;
        model.adapt_frames = adapt;
        model.insertion_penalty = insertion;
        if annotated.len() <= self.exemplar_trials {
            let mut ex: Vec<Vec<usize>> = annotated
                .iter()
                .filter_map(|t| t.truth.as_deref().map(label_sequence))
                .filter(|s| !s.is_empty())
                .collect();
            ex.sort();
            ex.dedup();
            model.exemplars = ex;
        }
        if model.frame_model.is_some() {
            model.gaussian_ratio = gaussian_ratio;
        }
        Ok(model)
    }

    #[allow(clippy::too_many_arguments)] // the trials, the fixed choices, a classifier to reuse, the callbacks
    fn fit_fixed(
        &self,
        train: &[&SegTrial],
        labels: &LabelSet,
        factor: usize,
        weight: f64,
        frame_model: Option<FrameModel>,
        fit_emission: EmissionFit<'_>,
        on_progress: OnProgress<'_>,
    ) -> Result<Segmenter, SegmentationError> {
        let raw: Vec<Cow<'_, Matrix>> = train
            .iter()
            .map(|t| model_features(&t.features, self))
            .collect();
        let standardiser = Standardiser::fit(raw.iter().map(|x| x.as_ref()));
        let spread = crate::pipeline::novelty::TrialSpread::fit(raw.iter().map(|x| x.as_ref()));
        let position_reference = position_columns(&self.align_positions, standardiser.dims())
            .into_iter()
            .map(|j| {
                let means: Vec<f64> = raw.iter().map(|x| column_mean(x, j)).collect();
                means.iter().sum::<f64>() / means.len().max(1) as f64
            })
            .collect();
        let xs: Vec<Matrix> = raw.iter().map(|x| standardiser.transform(x)).collect();
        drop(raw);
        let mut pieces = Vec::new();
        for (t, x) in train.iter().zip(&xs) {
            pieces.extend(labelled_pieces(
                x,
                t.truth.as_deref().expect("annotated"),
                factor,
            ));
        }
        if pieces.is_empty() {
            return Err(SegmentationError::NoTraining);
        }
        let frame_model = match (&self.frame_classifier, frame_model) {
            (None, _) => None,
            // A classifier fitted on these trials under another trial normalisation: its input
            // is standardised per trial, which undoes any of them.
            (Some(fc), Some(fm)) if fc.per_trial => Some(fm),
            (Some(fc), _) => Some(fit_frame_model(
                fc,
                train,
                &xs,
                factor,
                labels.len(),
                on_progress,
            )?),
        };
        let hmm = fit_hmm(
            self,
            labels.len(),
            weight,
            &pieces,
            fit_emission,
            on_progress,
        )?;
        Ok(Segmenter {
            params: self.clone(),
            labels: labels.clone(),
            standardiser,
            factor,
            hmm,
            frame_model,
            emission_weight: weight,
            weight_scores: Vec::new(),
            gaussian_ratio: 0.0,
            min_segment_frames: 0,
            adapt_frames: None,
            insertion_penalty: 0.0,
            exemplars: Vec::new(),
            spread,
            position_reference,
        })
    }
}

/// Train the frame classifier on the labelled frames of `train` (standardised, downsampled,
/// stacked at the offsets over the whole trial so that the context crosses unlabelled frames).
fn fit_frame_model(
    fc: &FrameClassifierParams,
    train: &[&SegTrial],
    standardised: &[Matrix],
    factor: usize,
    n_labels: usize,
    on_progress: OnProgress<'_>,
) -> Result<FrameModel, SegmentationError> {
    let mut data = Vec::new();
    let mut y = Vec::new();
    let mut width = 0;
    for (t, x) in train.iter().zip(standardised) {
        let xd = downsample_rows(x, factor);
        let ld = downsample_labels(t.truth.as_deref().expect("annotated"), factor);
        let cx = classifier_input(
            &xd,
            &fc.offsets,
            fc.smooth,
            fc.position,
            fc.per_trial,
            &fc.distances,
            &fc.norms,
        );
        width = cx.cols();
        for (i, l) in ld.iter().enumerate() {
            if let Some(l) = l {
                data.extend_from_slice(cx.row(i));
                y.push(*l);
            }
        }
    }
    if y.is_empty() {
        return Err(SegmentationError::NoTraining);
    }
    let x = Matrix::new(y.len(), width, data).expect("labelled rows gathered");
    let mut counts = vec![0usize; n_labels];
    for &l in &y {
        counts[l] += 1;
    }
    // Unseen labels get a pseudo-frame so the divisor stays finite (their states are never
    // decoded anyway).
    let total = y.len() as f64 + n_labels as f64 * 0.5;
    let log_prior = counts
        .iter()
        .map(|&c| ((c as f64 + 0.5) / total).ln())
        .collect();
    let to_err = |e| match e {
        MlpError::Cancelled => SegmentationError::Cancelled,
        e => SegmentationError::Mlp(e),
    };
    // The first member reports progress (and can be cancelled) on this thread; the others train
    // beside it on the rayon pool, each with its own seed.
    let others = (1..fc.members.max(1) as u64)
        .map(|k| MlpParams {
            seed: fc.mlp.seed.wrapping_add(k),
            ..fc.mlp.clone()
        })
        .collect::<Vec<_>>();
    let trained = std::sync::Mutex::new(Vec::with_capacity(others.len()));
    let mlp = rayon::in_place_scope(|s| {
        for (k, p) in others.iter().enumerate() {
            let (x, y, trained) = (&x, &y, &trained);
            s.spawn(move |_| {
                let m = p.fit(x, y, n_labels, None, &mut no_progress);
                trained.lock().expect("no panic while held").push((k, m));
            });
        }
        fc.mlp.fit(&x, &y, n_labels, None, on_progress)
    });
    let mlp = mlp.map_err(to_err)?;
    let mut trained = trained.into_inner().expect("no panic while held");
    trained.sort_by_key(|(k, _)| *k);
    let members = trained
        .into_iter()
        .map(|(_, m)| m)
        .collect::<Result<Vec<_>, _>>()
        .map_err(to_err)?;
    Ok(FrameModel {
        offsets: fc.offsets.clone(),
        smooth: fc.smooth,
        position: fc.position,
        per_trial: fc.per_trial,
        distances: fc.distances.clone(),
        norms: fc.norms.clone(),
        mlp,
        members,
        log_prior,
    })
}

/// A trial's emission log-likelihoods per downsampled frame and state (frames × states, row-major)
/// from the Gaussian sub-states and from the hybrid's classifier.
struct EmissionParts {
    scaled: Option<Vec<f64>>,
    gaussian: Option<Vec<f64>>,
    frames: usize,
    /// The standardised, downsampled features the Gaussian part scores (for adaptation).
    x: Matrix,
}

impl EmissionParts {
    /// The emissions decoded with ratio `r` of Gaussian log-likelihood: the Gaussian alone for the
    /// quick model, scaled + r · Gaussian for the hybrid (−∞ stays −∞: a state either part never
    /// saw is never decoded).
    fn combine(&self, r: f64) -> Vec<f64> {
        match (&self.scaled, &self.gaussian) {
            (Some(s), Some(g)) if r != 0.0 => s
                .iter()
                .zip(g)
                .map(|(&a, &b)| {
                    if a == f64::NEG_INFINITY || b == f64::NEG_INFINITY {
                        f64::NEG_INFINITY
                    } else {
                        a + r * b
                    }
                })
                .collect(),
            (Some(s), _) => s.clone(),
            (None, Some(g)) => g.clone(),
            (None, None) => Vec::new(),
        }
    }
}

/// An inner-CV model kept for the adaptation's choice: its trial normalisation's index, its HMM,
/// and each test trial's frame count and emission parts.
type InnerModel = (usize, LabelledHmm, Vec<(usize, EmissionParts)>);

/// One label per downsampled frame of a trial from its emission parts: ratio `r`, weight `w`, the
/// optional adaptation of the Gaussian means (τ: decode, [`LabelledHmm::adapt_means`], recompute
/// the Gaussian part, decode again) and the shortest-segment filter.
/// The decoding choices of a fitted segmenter (or of one inner-CV candidate).
struct Decoding {
    ratio: f64,
    weight: f64,
    adapt: Option<f64>,
    min_frames: usize,
    insertion: f64,
}

fn decode_parts(
    hmm: &LabelledHmm,
    parts: &EmissionParts,
    choice: &Decoding,
) -> Result<Vec<usize>, SegmentationError> {
    let &Decoding {
        ratio: r,
        weight: w,
        adapt,
        min_frames,
        insertion: q,
    } = choice;
    let mut em = parts.combine(r);
    let mut seg = hmm.decode_emissions_with_insertion(&em, w, q)?;
    let gaussian_used = parts.scaled.is_none() || r != 0.0;
    if let (Some(tau), Some(_), true) = (adapt, &parts.gaussian, gaussian_used)
        && parts.frames > 0
    {
        let adapted = hmm.adapt_means(&parts.x, &seg.states, tau)?;
        let again = EmissionParts {
            scaled: parts.scaled.clone(),
            gaussian: Some(adapted.emission_log_likelihoods(&parts.x)?),
            frames: parts.frames,
            x: Matrix::zeros(0, 0),
        };
        em = again.combine(r);
        seg = adapted.decode_emissions_with_insertion(&em, w, q)?;
    }
    let mut labels = seg.labels;
    merge_short_segments(&mut labels, &em, hmm.substates(), min_frames);
    Ok(labels)
}

impl Segmenter {
    /// The two emission sources of a trial, standardised and downsampled: the Gaussian sub-state
    /// log-likelihoods and (hybrid) the classifier's scaled likelihoods.
    fn emission_parts(&self, features: &Matrix) -> Result<EmissionParts, SegmentationError> {
        // The standardiser covers the raw features and the derived ones appended to them.
        let derived = self.params.distances.len() + self.params.norms.len();
        if features.cols() + derived != self.standardiser.dims() {
            return Err(SegmentationError::Dimension(
                String::new(),
                features.cols(),
                self.standardiser.dims() - derived.min(self.standardiser.dims()),
            ));
        }
        let features = finite_features(features, "")?;
        let cols = position_columns(&self.params.align_positions, features.cols());
        if cols.is_empty() || self.position_reference.len() != cols.len() || features.rows() == 0 {
            return self.parts_of(&features);
        }
        // The positions aligned to the model (`align`): from the training trials' mean, then one
        // step toward the translation the model's own decoding of the trial explains best.
        let mut x = features.into_owned();
        for (&j, &reference) in cols.iter().zip(&self.position_reference) {
            let by = reference - column_mean(&x, j);
            shift_column(&mut x, j, by);
        }
        let start = self.parts_of(&x)?;
        let path = self
            .hmm
            .decode_emissions_with_insertion(
                &start.combine(self.gaussian_ratio),
                self.emission_weight,
                self.insertion_penalty,
            )?
            .states;
        for (j, by) in self.alignment_step(&start.x, &path, &cols) {
            shift_column(&mut x, j, by);
        }
        self.parts_of(&x)
    }

    /// [`emission_parts`](Self::emission_parts) of features as they are.
    fn parts_of(&self, features: &Matrix) -> Result<EmissionParts, SegmentationError> {
        let x = self.model_input(features);
        let scaled = match &self.frame_model {
            None => None,
            Some(fm) => Some(self.scaled_likelihoods(fm, &x)?),
        };
        // The Gaussian part is needed by the quick model and by a hybrid that mixes it in.
        let gaussian = if scaled.is_none()
            || self.gaussian_ratio != 0.0
            || self.params.gaussian_ratios.iter().any(|&r| r != 0.0)
        {
            Some(self.hmm.emission_log_likelihoods(&x)?)
        } else {
            None
        };
        Ok(EmissionParts {
            scaled,
            gaussian,
            frames: x.rows(),
            x,
        })
    }

    /// One hard-EM step of the positions' translation (`SegmentationParams::align_positions`):
    /// with the decoded sub-state path sₜ fixed, the maximum-likelihood shift of column j under
    /// the sub-states' Gaussians, per axis, δⱼ = Σₜ (xₜⱼ − μ_{sₜ,j}) / σ²_{sₜ,jj} / Σₜ 1 / σ²_{sₜ,jj}
    /// (standardised units: the precision-weighted mean residual; Gauvain & Lee 1994's mean
    /// adaptation with one shift shared by every state and no prior). Returns the raw-unit moves
    /// −δⱼ · stdⱼ of `cols`.
    fn alignment_step(&self, input: &Matrix, path: &[usize], cols: &[usize]) -> Vec<(usize, f64)> {
        let kk = self.hmm.substates();
        // Per sub-state on the path: its mean and the diagonal of its covariance.
        let mut moments: std::collections::HashMap<usize, Option<StateMoments>> =
            std::collections::HashMap::new();
        for &s in path {
            moments.entry(s).or_insert_with(|| {
                self.hmm.gaussian(s / kk, s % kk).map(|g| {
                    let (c, d) = (g.covariance(), g.mean().len());
                    (g.mean().to_vec(), (0..d).map(|j| c[j * d + j]).collect())
                })
            });
        }
        let mut out = Vec::new();
        for &j in cols {
            let (mut num, mut den) = (0.0, 0.0);
            for (t, s) in path.iter().enumerate() {
                if let Some(Some((mean, var))) = moments.get(s) {
                    num += (input.get(t, j) - mean[j]) / var[j];
                    den += 1.0 / var[j];
                }
            }
            if den > 0.0 && num.is_finite() {
                out.push((j, -num / den * self.standardiser.std[j]));
            }
        }
        out
    }

    /// A trial's raw features as the Gaussian sub-states and the classifier see them: derived
    /// columns, trial normalisation, the training fold's standardisation, downsampled.
    fn model_input(&self, features: &Matrix) -> Matrix {
        downsample_rows(
            &self
                .standardiser
                .transform(&model_features(features, &self.params)),
            self.factor,
        )
    }

    /// Hybrid emissions (Bourlard & Morgan 1994, ch. 7): ln p(xₜ | label) = ln p(label | xₜ) −
    /// ln p(label) + const, the same for every sub-state of a label; `-∞` for sub-states the
    /// grammar HMM never saw (so they are never decoded, as with Gaussian emissions).
    fn scaled_likelihoods(
        &self,
        fm: &FrameModel,
        x: &Matrix,
    ) -> Result<Vec<f64>, SegmentationError> {
        let lp = fm.predict_log_proba(&classifier_input(
            x,
            &fm.offsets,
            fm.smooth,
            fm.position,
            fm.per_trial,
            &fm.distances,
            &fm.norms,
        ))?;
        let nl = fm.log_prior.len();
        let kk = self.hmm.substates();
        let ns = self.hmm.n_states();
        let seen: Vec<bool> = (0..ns)
            .map(|s| {
                self.hmm.gaussian(s / kk, s % kk).is_some()
                    || self.hmm.mixture(s / kk, s % kk).is_some()
            })
            .collect();
        let mut out = vec![f64::NEG_INFINITY; x.rows() * ns];
        for t in 0..x.rows() {
            for s in (0..ns).filter(|&s| seen[s]) {
                let l = s / kk;
                out[t * ns + s] = lp[t * nl + l] - fm.log_prior[l];
            }
        }
        Ok(out)
    }

    /// The recording scored once for the annotator's assistance (`pipeline::assist`): the weighted
    /// emissions `w · (scaled + r · Gaussian)` of every sub-state at the model's rate and the
    /// chain's transitions with the segment insertion penalty, exactly what [`segment`](Self::segment)
    /// decodes (without the mean adaptation and the shortest-segment filter, which the inner CV
    /// leaves off by default).
    pub fn lattice(
        &self,
        features: &Matrix,
    ) -> Result<crate::pipeline::assist::Lattice, SegmentationError> {
        let parts = self.emission_parts(features)?;
        let w = self.emission_weight;
        let em: Vec<f64> = parts
            .combine(self.gaussian_ratio)
            .into_iter()
            .map(|e| crate::core::hmm::weighted(e, w))
            .collect();
        let ns = self.hmm.n_states();
        let k = self.hmm.substates();
        let mut log_trans = self.hmm.chain().log_trans().to_vec();
        let q = self.insertion_penalty;
        if q != 0.0 {
            for i in 0..ns {
                for j in (0..ns).filter(|&j| j / k != i / k) {
                    let a = &mut log_trans[i * ns + j];
                    if *a > f64::NEG_INFINITY {
                        *a += q;
                    }
                }
            }
        }
        Ok(crate::pipeline::assist::Lattice::new(
            self.hmm.n_labels(),
            k,
            self.factor,
            features.rows(),
            em,
            self.hmm.chain().log_start().to_vec(),
            log_trans,
        ))
    }

    /// Parameters that fit this model's own choices again without the inner cross-validation:
    /// every grid is the single value this model chose (emission weight, Gaussian ratio,
    /// insertion penalty, shortest segment, trial normalisation). The desk's held-out fold models
    /// use them (`train::desk`): each fold is then one fit instead of one per inner fold plus the
    /// decodes of every candidate. A chosen mean adaptation cannot be fixed this way (the inner CV
    /// compares it with none), so its τ grid stays and is chosen again.
    pub fn chosen_params(&self) -> SegmentationParams {
        let mut p = self.params.clone();
        p.emission_weights = vec![self.emission_weight];
        if p.frame_classifier.is_some() {
            p.gaussian_ratios = vec![self.gaussian_ratio];
        }
        p.insertion_penalties = vec![self.insertion_penalty];
        // `params.per_trial` is already the chosen normalisation.
        p.trial_normalisations = Vec::new();
        p.min_segment_s = if self.min_segment_frames == 0 {
            Vec::new()
        } else {
            vec![self.min_segment_frames as f64 / p.target_rate_hz]
        };
        if self.adapt_frames.is_none() {
            p.adapt_frames = Vec::new();
        }
        p
    }

    /// How far the recording `features` (raw, as [`segment`](Self::segment) takes them) is from
    /// the trials this model was fitted on, in the model's input features before the positions
    /// are aligned (`pipeline::novelty`): an arm offset that the alignment makes harmless is
    /// still reported, since it says the set-up differs. `None` when the model keeps no
    /// summary of its trials.
    pub fn novelty(
        &self,
        features: &Matrix,
    ) -> Result<Option<crate::pipeline::novelty::Novelty>, SegmentationError> {
        let Some(spread) = &self.spread else {
            return Ok(None);
        };
        let f = finite_features(features, "")?;
        Ok(spread.novelty(&model_features(f.as_ref(), &self.params)))
    }

    /// What column `j` of the model's input features is, for a person: on
    /// `features::segmentation_groups()` "PSM1 position y", "PSM2 jaw", "PSM1–PSM2 tool-tip
    /// distance", "PSM1 speed"; "feature j" past them.
    pub fn feature_name(&self, j: usize) -> String {
        let mut names: Vec<String> = Vec::new();
        for (arm, group) in crate::pipeline::features::segmentation_groups() {
            match group {
                crate::session::Group::Jaw => names.push(format!("{arm} jaw")),
                g => names.extend(["x", "y", "z"].map(|a| format!("{arm} {} {a}", g.name()))),
            }
        }
        let arm_of = |c: usize| {
            names
                .get(c)
                .and_then(|n| n.split(' ').next())
                .unwrap_or("?")
                .to_string()
        };
        let derived = self.params.distances.len() + self.params.norms.len();
        let raw = self.standardiser.dims().saturating_sub(derived);
        if j < raw {
            return names.get(j).cloned().unwrap_or(format!("feature {j}"));
        }
        let k = j - raw;
        if let Some(&(a, b)) = self.params.distances.get(k) {
            return format!("{}–{} tool-tip distance", arm_of(a), arm_of(b));
        }
        match self.params.norms.get(k - self.params.distances.len()) {
            Some(&a) => format!("{} speed", arm_of(a)),
            None => format!("feature {j}"),
        }
    }

    /// One label per frame of `features` (at the trial's own rate): with [`exemplars`](Self::exemplars)
    /// the best alignment to one of them, else the label-bigram decoding
    /// ([`segment_bigrams`](Self::segment_bigrams)).
    pub fn segment(&self, features: &Matrix) -> Result<Vec<usize>, SegmentationError> {
        if features.rows() > 0 && !self.exemplars.is_empty() {
            let lattice = self.lattice(features)?;
            if let Some((labels, _)) =
                crate::pipeline::assist::decode_by_exemplars(&lattice, &self.exemplars)
            {
                return Ok(labels);
            }
        }
        self.segment_bigrams(features)
    }

    /// One label per frame of `features` by the grammar HMM's label bigrams, whatever the
    /// exemplars.
    pub fn segment_bigrams(&self, features: &Matrix) -> Result<Vec<usize>, SegmentationError> {
        if features.rows() == 0 {
            return Ok(Vec::new());
        }
        let parts = self.emission_parts(features)?;
        let choice = Decoding {
            ratio: self.gaussian_ratio,
            weight: self.emission_weight,
            adapt: self.adapt_frames,
            min_frames: self.min_segment_frames,
            insertion: self.insertion_penalty,
        };
        let seg = decode_parts(&self.hmm, &parts, &choice)?;
        Ok(upsample_labels(&seg, self.factor, features.rows()))
    }
}

#[cfg(test)]
mod merge_tests {
    use super::merge_short_segments;

    /// Emissions for 2 labels × 1 sub-state where label `l` fits frame t by `fit[t][l]`.
    fn em(fit: &[[f64; 2]]) -> Vec<f64> {
        fit.iter().flat_map(|r| r.iter().copied()).collect()
    }

    #[test]
    fn short_segments_go_to_the_neighbour_that_fits_them_better() {
        // 0 0 0 1 0 0 0: the lone 1 between two 0 runs joins them.
        let mut l = vec![0, 0, 0, 1, 0, 0, 0];
        merge_short_segments(&mut l, &em(&[[0.0, -1.0]; 7]), 1, 2);
        assert_eq!(l, [0; 7]);
        // 0 0 0 2 1 1 1 with three labels: frame 3 fits label 1 better than label 0.
        let mut l = vec![0, 0, 0, 2, 1, 1, 1];
        let e: Vec<f64> = (0..7)
            .flat_map(|t| {
                if t == 3 {
                    [-5.0, -1.0, 0.0]
                } else {
                    [0.0, 0.0, 0.0]
                }
            })
            .collect();
        merge_short_segments(&mut l, &e, 1, 2);
        assert_eq!(l, [0, 0, 0, 1, 1, 1, 1]);
        // A short run at the start joins its one neighbour; runs of at least `min` stay.
        let mut l = vec![1, 0, 0, 0, 1, 1];
        merge_short_segments(&mut l, &em(&[[0.0, 0.0]; 6]), 1, 2);
        assert_eq!(l, [0, 0, 0, 0, 1, 1]);
        // min ≤ 1 changes nothing; one run is left alone.
        let mut l = vec![0, 1, 0];
        merge_short_segments(&mut l, &em(&[[0.0, 0.0]; 3]), 1, 1);
        assert_eq!(l, [0, 1, 0]);
        let mut l = vec![1, 1];
        merge_short_segments(&mut l, &em(&[[0.0, 0.0]; 2]), 1, 5);
        assert_eq!(l, [1, 1]);
        // Shortest first: 0 0 0 0 1 2 2 0 0 0 0 (min 3): the lone 1 goes to the 2s (it fits them), then the
        // two 2s+1 (3 frames) stay.
        let mut l = vec![0, 0, 0, 0, 1, 2, 2, 0, 0, 0, 0];
        let e: Vec<f64> = (0..11)
            .flat_map(|t| {
                if t == 4 {
                    [-3.0, -3.0, 0.0]
                } else {
                    [0.0, 0.0, 0.0]
                }
            })
            .collect();
        merge_short_segments(&mut l, &e, 1, 3);
        assert_eq!(l, [0, 0, 0, 0, 2, 2, 2, 0, 0, 0, 0]);
    }
}

#[cfg(test)]
mod input_tests {
    use super::classifier_input;
    use crate::core::linalg::Matrix;

    #[test]
    fn derived_inputs_are_the_tip_distance_and_speeds() {
        // Two frames of 14 features laid out as segmentation_groups(): PSM1 position (0..3), linear
        // velocity (3..6), jaw (6), PSM2 position (7..10), velocity (10..13), jaw (13).
        let mut a = vec![0.0; 14];
        a[..3].copy_from_slice(&[1.0, 2.0, 2.0]);
        a[3..6].copy_from_slice(&[3.0, 4.0, 0.0]);
        a[7..10].copy_from_slice(&[1.0, 2.0, 5.0]);
        let mut b = a.clone();
        b[10..13].copy_from_slice(&[0.0, 0.0, -2.0]);
        let x = Matrix::new(2, 14, [a, b].concat()).unwrap();
        let c = classifier_input(&x, &[0], 0, false, false, &[(0, 7)], &[3, 10]);
        assert_eq!((c.rows(), c.cols()), (2, 17));
        assert_eq!(&c.row(0)[14..], &[3.0, 5.0, 0.0]);
        assert_eq!(&c.row(1)[14..], &[3.0, 5.0, 2.0]);
        // Without derived inputs the frame is the features as they are.
        let plain = classifier_input(&x, &[0], 0, false, false, &[], &[]);
        assert_eq!(plain.cols(), 14);
        assert_eq!(plain.row(1), x.row(1));
    }

    /// The ensemble's posterior is the mean of its members' probabilities, ln (1/K Σₖ pₖ); the
    /// members differ (their seeds do), and one member is that member alone.
    #[test]
    fn an_ensemble_averages_its_members_probabilities() {
        use super::{FrameModel, MlpParams};
        use crate::core::progress::no_progress;
        // Two overlapping classes in 2-D.
        let (mut data, mut y) = (Vec::new(), Vec::new());
        let mut state = 7u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for i in 0..200 {
            let c = i % 2;
            data.extend([c as f64 + next() * 1.5, next() - c as f64 * 0.5]);
            y.push(c);
        }
        let x = Matrix::new(200, 2, data).unwrap();
        let fit = |seed| {
            MlpParams {
                hidden: 8,
                max_epochs: 5,
                seed,
                ..MlpParams::default()
            }
            .fit(&x, &y, 2, None, &mut no_progress)
            .unwrap()
        };
        let (a, b) = (fit(0), fit(1));
        let (pa, pb) = (
            a.predict_log_proba(&x).unwrap(),
            b.predict_log_proba(&x).unwrap(),
        );
        assert_ne!(pa, pb, "members with other seeds are other networks");
        let model = |members| FrameModel {
            offsets: vec![0],
            smooth: 0,
            position: false,
            per_trial: false,
            distances: Vec::new(),
            norms: Vec::new(),
            mlp: a.clone(),
            members,
            log_prior: vec![0.5f64.ln(); 2],
        };
        assert_eq!(model(Vec::new()).predict_log_proba(&x).unwrap(), pa);
        let both = model(vec![b.clone()]).predict_log_proba(&x).unwrap();
        for i in 0..pa.len() {
            let want = ((pa[i].exp() + pb[i].exp()) / 2.0).ln();
            assert!((both[i] - want).abs() < 1e-12, "{i}: {} vs {want}", both[i]);
        }
        // Each frame's averaged probabilities still sum to 1.
        for t in 0..200 {
            let s: f64 = both[2 * t..2 * t + 2].iter().map(|v| v.exp()).sum();
            assert!((s - 1.0).abs() < 1e-12);
        }
    }
}
