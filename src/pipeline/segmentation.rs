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

use crate::annotate::Track;
use crate::core::hmm::{EmissionFit, HmmError, LabelledHmm, LabelledHmmConfig};
use crate::core::linalg::Matrix;
use crate::core::metrics::{Aggregation, AgreementConfig, Tolerance, agreement};
use crate::core::progress::{OnProgress, Progress};
use crate::pipeline::features::{
    Standardiser, downsample_labels, downsample_rows, upsample_labels,
};
use crate::pipeline::labels::{LabelSet, frame_labels, runs};
use serde::{Deserialize, Serialize};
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
    #[error("scoring: {0}")]
    Metrics(#[from] crate::core::metrics::MetricsError),
    #[error("cancelled")]
    Cancelled,
}

/// A fitted segmenter.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Segmenter {
    pub params: SegmentationParams,
    pub labels: LabelSet,
    pub standardiser: Standardiser,
    pub factor: usize,
    pub hmm: LabelledHmm,
    /// The emission weight in use and the inner-CV score (mean of accuracy, edit, F1@10) of each
    /// candidate, when it was chosen by cross-validation.
    pub emission_weight: f64,
    pub weight_scores: Vec<(f64, f64)>,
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
        .use_end(false);
    let xs: Vec<Matrix> = pieces.iter().map(|p| p.0.clone()).collect();
    let ls: Vec<&[usize]> = pieces.iter().map(|p| p.1.as_slice()).collect();
    LabelledHmm::fit_with(&config, &xs, &ls, fit_emission, on_progress).map_err(|e| match e {
        HmmError::Cancelled { .. } => SegmentationError::Cancelled,
        e => SegmentationError::Hmm(e),
    })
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
        let factor = block_factor(annotated[0].rate_hz, self.target_rate_hz);
        let mut weight = self.emission_weights.first().copied().unwrap_or(1.0);
        let mut weight_scores = Vec::new();
        if self.emission_weights.len() > 1 {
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
            let mut preds: Vec<Vec<Vec<usize>>> = vec![Vec::new(); self.emission_weights.len()];
            let mut truths: Vec<&[Option<usize>]> = Vec::new();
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
                let model = self.fit_fixed(&tr, labels, factor, 1.0, fit_emission, &mut |_| {
                    ControlFlow::Continue(())
                })?;
                for t in &te {
                    truths.push(t.truth.as_deref().expect("annotated"));
                }
                let ems: Vec<(Vec<f64>, usize)> = te
                    .iter()
                    .map(|t| model.emissions(&t.features))
                    .collect::<Result<_, _>>()?;
                for (wi, &w) in self.emission_weights.iter().enumerate() {
                    for (t, (em, n_ds)) in te.iter().zip(&ems) {
                        let _ = n_ds;
                        let seg = model.hmm.decode_emissions(em, w)?.labels;
                        preds[wi].push(upsample_labels(&seg, factor, t.features.rows()));
                    }
                }
            }
            let mut best = f64::NEG_INFINITY;
            for (wi, &w) in self.emission_weights.iter().enumerate() {
                let s = quick_score(&truths, &preds[wi])?;
                weight_scores.push((w, s));
                if s > best {
                    best = s;
                    weight = w;
                }
            }
        }
        let mut model = self.fit_fixed(
            &annotated,
            labels,
            factor,
            weight,
            fit_emission,
            on_progress,
        )?;
        model.weight_scores = weight_scores;
        Ok(model)
    }

    fn fit_fixed(
        &self,
        train: &[&SegTrial],
        labels: &LabelSet,
        factor: usize,
        weight: f64,
        fit_emission: EmissionFit<'_>,
        on_progress: OnProgress<'_>,
    ) -> Result<Segmenter, SegmentationError> {
        let standardiser = Standardiser::fit(train.iter().map(|t| &t.features));
        let mut pieces = Vec::new();
        for t in train {
            let x = standardiser.transform(&t.features);
            pieces.extend(labelled_pieces(
                &x,
                t.truth.as_deref().expect("annotated"),
                factor,
            ));
        }
        if pieces.is_empty() {
            return Err(SegmentationError::NoTraining);
        }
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
            emission_weight: weight,
            weight_scores: Vec::new(),
        })
    }
}

impl Segmenter {
    /// Standardised, downsampled emission log-likelihoods of a trial and their frame count.
    fn emissions(&self, features: &Matrix) -> Result<(Vec<f64>, usize), SegmentationError> {
        if features.cols() != self.standardiser.dims() {
            return Err(SegmentationError::Dimension(
                String::new(),
                features.cols(),
                self.standardiser.dims(),
            ));
        }
        let x = downsample_rows(&self.standardiser.transform(features), self.factor);
        let em = self.hmm.emission_log_likelihoods(&x)?;
        Ok((em, x.rows()))
    }

    /// One label per frame of `features` (at the trial's own rate).
    pub fn segment(&self, features: &Matrix) -> Result<Vec<usize>, SegmentationError> {
        if features.rows() == 0 {
            return Ok(Vec::new());
        }
        let (em, n) = self.emissions(features)?;
        let _ = n;
        let seg = self.hmm.decode_emissions(&em, self.emission_weight)?.labels;
        Ok(upsample_labels(&seg, self.factor, features.rows()))
    }
}
