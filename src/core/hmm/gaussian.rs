//! HMM over continuous features with Gaussian emissions, estimated *supervised* from labelled
//! sequences, decoded by Viterbi in the log domain: the grammar HMM of automatic surgeme
//! segmentation (METHODS.md "Segmentation": per-label emissions + a transition model learned
//! from the annotations, an emission weight on the emission log-likelihoods, optionally a
//! left-to-right chain of sub-states per label for duration modelling).
//!
//! Estimation, for every labelled sequence (frames × features, one label per frame):
//! - each segment (maximal run of one label) of d frames is split over the label's K
//!   sub-states in order, frame i of the segment going to sub-state ⌊i·K/d⌋, so every
//!   segment enters at sub-state 0 and segments shorter than K skip some sub-states;
//! - from each sub-state the frame-to-frame moves are counted: stay, advance to a later
//!   sub-state of the same label, or exit the label (to the next segment's label or, with
//!   `use_end`, to the end of the sequence). P(stay), P(advance), P(exit) are those counts over
//!   the sub-state's frames — the maximum-likelihood frame-level estimate;
//! - where an exit goes is the label grammar G[L][L'] = (n(L→L') + c) / Σ (…), over the other
//!   labels seen in training and the end, with pseudocount c = `transition_pseudocount`
//!   (the smoothing acts on the grammar only, never dilutes the self-loops); a segment never
//!   follows one of the same label, so G[L][L] = 0;
//! - the start distribution over labels is counted the same way (`start_pseudocount`);
//! - each sub-state's emission is a full-covariance Gaussian fitted by maximum likelihood
//!   (covariance divided by n, as scikit-learn) plus `reg_covar`·I on the diagonal — or, with a
//!   covariance prior of κ pseudo-frames of variance τ (`covariance_prior`), the posterior mode
//!   Σ = (S + κτ·I) / (n + κ) + `reg_covar`·I, S the scatter about the sub-state's mean: the
//!   inverse-Wishart MAP estimate with scale κτ·I and ν + d + 2 = κ (Murphy, *Machine Learning: a
//!   Probabilistic Perspective*, 2012, §4.6.3 "MAP estimation", with the mean left at its ML
//!   value), i.e. shrinkage of each sub-state's covariance towards τ·I by κ/(n + κ) (Friedman's
//!   regularised discriminant analysis, 1989). A sub-state seen in a few frames — a gesture
//!   that occurs in only one or two training trials — then gets a broad emission instead of a
//!   near-singular one that rules out every test frame not exactly like its training frames.
//!
//! With one sub-state and no pseudocount, A[L][L'] = n(L→L') / frames(L), exactly the frame
//! transition counts with the end counted as a transition.
//!
//! Decoding maximises `Σ ln a + w · Σ ln b` where w = `emission_weight` (the "acoustic
//! scale"; METHODS.md found ≈ 0.03–0.05 best on JIGSAWS, chosen by cross-validation on the
//! training users). Labels absent from training are never decoded.

use std::ops::ControlFlow;

use serde::{Deserialize, Serialize};

use rayon::prelude::*;

use super::{HmmError, LogHmm, ViterbiPath, forward_log_core, viterbi_core};
use crate::core::gmm::{GaussianMixture, GmmModel};
use crate::core::linalg::{Matrix, cholesky_in_place, forward_substitute};
use crate::core::progress::{OnProgress, Progress};

/// A full-covariance Gaussian N(μ, Σ) kept as μ and the Cholesky factor L of Σ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FullGaussian {
    mean: Vec<f64>,
    /// Row-major lower-triangular L with Σ = L Lᵀ.
    chol: Vec<f64>,
    /// −½ (d ln 2π + ln |Σ|) with ln |Σ| = 2 Σᵢ ln Lᵢᵢ.
    log_norm: f64,
}

impl FullGaussian {
    /// Maximum-likelihood fit to the rows of `x` (at least one), covariance + `reg_covar`·I.
    /// `Err(pivot)` if the regularised covariance is not positive definite.
    pub fn fit(x: &Matrix, reg_covar: f64) -> Result<Self, usize> {
        Self::fit_map(x, reg_covar, 0.0, 1.0)
    }

    /// Fit with an inverse-Wishart prior on the covariance worth `prior_frames` = κ frames of
    /// variance `prior_variance` = τ in every feature (uncorrelated): mean = the rows' mean,
    /// Σ = (S + κτ·I) / (n + κ) + `reg_covar`·I with S = Σₜ (xₜ − x̄)(xₜ − x̄)ᵀ (the module
    /// documentation gives the derivation). κ = 0 is [`fit`](Self::fit).
    pub fn fit_map(
        x: &Matrix,
        reg_covar: f64,
        prior_frames: f64,
        prior_variance: f64,
    ) -> Result<Self, usize> {
        let (n, d) = (x.rows(), x.cols());
        let mut mean = vec![0.0; d];
        for row in x.iter_rows() {
            mean.iter_mut().zip(row).for_each(|(m, v)| *m += v);
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut cov = vec![0.0; d * d];
        let mut diff = vec![0.0; d];
        for row in x.iter_rows() {
            diff.iter_mut()
                .zip(row.iter().zip(&mean))
                .for_each(|(z, (v, m))| *z = v - m);
            for i in 0..d {
                for j in 0..=i {
                    cov[i * d + j] += diff[i] * diff[j];
                }
            }
        }
        // Σ = (S + κτ·I) / (n + κ) + reg·I (κ = 0: the ML covariance S / n).
        let denom = n as f64 + prior_frames;
        for i in 0..d {
            for j in 0..=i {
                let v = cov[i * d + j] / denom;
                cov[i * d + j] = v;
                cov[j * d + i] = v;
            }
            cov[i * d + i] += prior_frames * prior_variance / denom + reg_covar;
        }
        Self::from_mean_cov(mean, cov)
    }

    /// From a mean and a row-major covariance (must be positive definite).
    pub fn from_mean_cov(mean: Vec<f64>, mut cov: Vec<f64>) -> Result<Self, usize> {
        let d = mean.len();
        if cov.len() != d * d {
            return Err(0);
        }
        cholesky_in_place(&mut cov, d)?;
        let log_det: f64 = (0..d).map(|i| 2.0 * cov[i * d + i].ln()).sum();
        Ok(Self {
            mean,
            chol: cov,
            log_norm: -0.5 * (d as f64 * (2.0 * std::f64::consts::PI).ln() + log_det),
        })
    }

    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// The same covariance about another mean (of the same length).
    pub fn with_mean(&self, mean: Vec<f64>) -> Self {
        debug_assert_eq!(mean.len(), self.mean.len());
        Self {
            mean,
            chol: self.chol.clone(),
            log_norm: self.log_norm,
        }
    }

    /// The covariance Σ = L Lᵀ (row-major).
    pub fn covariance(&self) -> Vec<f64> {
        let d = self.mean.len();
        let mut c = vec![0.0; d * d];
        for i in 0..d {
            for j in 0..d {
                c[i * d + j] = (0..=i.min(j))
                    .map(|k| self.chol[i * d + k] * self.chol[j * d + k])
                    .sum();
            }
        }
        c
    }

    /// ln N(x; μ, Σ) = log_norm − ½ |L⁻¹(x − μ)|²; `scratch` has length d.
    pub fn log_pdf(&self, x: &[f64], scratch: &mut [f64]) -> f64 {
        let d = self.mean.len();
        scratch
            .iter_mut()
            .zip(x.iter().zip(&self.mean))
            .for_each(|(z, (v, m))| *z = v - m);
        forward_substitute(&self.chol, d, scratch);
        self.log_norm - 0.5 * scratch.iter().map(|z| z * z).sum::<f64>()
    }
}

/// Emission model of each sub-state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Emission {
    /// One full-covariance Gaussian.
    Gaussian,
    /// A full-covariance GMM (core::gmm, EM from k-means, `reg_covar` from the config),
    /// with at most `n_components` components — fewer when a sub-state has fewer frames.
    Mixture {
        n_components: usize,
        max_iter: usize,
        seed: u64,
    },
}

/// Settings of [`LabelledHmm::fit`]. Build with [`LabelledHmmConfig::new`] and the setters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelledHmmConfig {
    n_labels: usize,
    substates: usize,
    transition_pseudocount: f64,
    start_pseudocount: f64,
    emission_weight: f64,
    reg_covar: f64,
    /// κ and τ of the covariance prior of Gaussian emissions (κ = 0: maximum likelihood).
    #[serde(default)]
    covariance_prior_frames: f64,
    #[serde(default = "one")]
    covariance_prior_variance: f64,
    use_end: bool,
    emission: Emission,
}

fn one() -> f64 {
    1.0
}

impl LabelledHmmConfig {
    /// Labels `0..n_labels`. Defaults: 1 sub-state per label, transition and start
    /// pseudocounts 0.1, emission weight 1, `reg_covar = 1e-6`, no covariance prior, end model
    /// on, Gaussian emissions.
    pub fn new(n_labels: usize) -> Self {
        Self {
            n_labels,
            substates: 1,
            transition_pseudocount: 0.1,
            start_pseudocount: 0.1,
            emission_weight: 1.0,
            reg_covar: 1e-6,
            covariance_prior_frames: 0.0,
            covariance_prior_variance: 1.0,
            use_end: true,
            emission: Emission::Gaussian,
        }
    }
    /// Sub-states per label (a left-to-right chain; K sub-states favour segments ≥ K frames).
    pub fn substates(mut self, k: usize) -> Self {
        self.substates = k;
        self
    }
    /// Pseudocount on every label-to-label (and label-to-end) transition of the grammar.
    pub fn transition_pseudocount(mut self, c: f64) -> Self {
        self.transition_pseudocount = c;
        self
    }
    /// Pseudocount on the start label counts.
    pub fn start_pseudocount(mut self, c: f64) -> Self {
        self.start_pseudocount = c;
        self
    }
    /// Weight w on emission log-likelihoods when decoding and scoring (w = 1: the plain HMM).
    pub fn emission_weight(mut self, w: f64) -> Self {
        self.emission_weight = w;
        self
    }
    /// Added to the diagonal of every fitted covariance.
    pub fn reg_covar(mut self, r: f64) -> Self {
        self.reg_covar = r;
        self
    }
    /// A prior on each Gaussian emission's covariance worth `frames` (κ) frames of variance
    /// `variance` (τ) in every feature: Σ = (S + κτ·I) / (n + κ) + `reg_covar`·I (see the module
    /// documentation). For standardised features τ = 1 is each feature's overall variance.
    /// Gaussian emissions only (a [`Emission::Mixture`] with κ > 0 is rejected).
    pub fn covariance_prior(mut self, frames: f64, variance: f64) -> Self {
        self.covariance_prior_frames = frames;
        self.covariance_prior_variance = variance;
        self
    }
    /// Model the end of a sequence (the last label must be one that can end a sequence).
    pub fn use_end(mut self, on: bool) -> Self {
        self.use_end = on;
        self
    }
    pub fn emission(mut self, e: Emission) -> Self {
        self.emission = e;
        self
    }

    fn check(&self) -> Result<(), HmmError> {
        if self.n_labels == 0 {
            return Err(HmmError::NoStates);
        }
        if self.substates == 0 {
            return Err(HmmError::InvalidParameter {
                name: "substates",
                value: 0.0,
                expected: "at least 1 sub-state per label",
            });
        }
        if self.n_labels.saturating_mul(self.substates) > 1 << 16 {
            return Err(HmmError::InvalidParameter {
                name: "substates",
                value: self.substates as f64,
                expected: "n_labels × substates ≤ 65536 states",
            });
        }
        for (name, v) in [
            ("transition_pseudocount", self.transition_pseudocount),
            ("start_pseudocount", self.start_pseudocount),
            ("reg_covar", self.reg_covar),
            ("covariance_prior_frames", self.covariance_prior_frames),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(HmmError::InvalidParameter {
                    name,
                    value: v,
                    expected: "a finite value ≥ 0",
                });
            }
        }
        if !(self.covariance_prior_variance.is_finite() && self.covariance_prior_variance > 0.0) {
            return Err(HmmError::InvalidParameter {
                name: "covariance_prior_variance",
                value: self.covariance_prior_variance,
                expected: "a finite variance > 0",
            });
        }
        if matches!(self.emission, Emission::Mixture { .. }) && self.covariance_prior_frames > 0.0 {
            return Err(HmmError::InvalidParameter {
                name: "covariance_prior_frames",
                value: self.covariance_prior_frames,
                expected: "0 with mixture emissions (the covariance prior applies to Gaussian emissions)",
            });
        }
        if let Emission::Mixture {
            n_components,
            max_iter,
            ..
        } = self.emission
            && (n_components == 0 || max_iter == 0)
        {
            return Err(HmmError::InvalidParameter {
                name: if n_components == 0 {
                    "n_components"
                } else {
                    "max_iter"
                },
                value: 0.0,
                expected: "at least 1 mixture component and 1 EM iteration",
            });
        }
        check_weight(self.emission_weight)
    }
}

fn check_weight(w: f64) -> Result<(), HmmError> {
    if !(w.is_finite() && w > 0.0) {
        return Err(HmmError::InvalidParameter {
            name: "emission_weight",
            value: w,
            expected: "a finite weight > 0 (1 for the plain HMM)",
        });
    }
    Ok(())
}

/// Per-sub-state emission model (public so that a caller can cache fitted emissions by the
/// content of their training frames; see [`LabelledHmm::fit_with`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum StateEmission {
    Gaussian(FullGaussian),
    Mixture(GmmModel),
}

impl StateEmission {
    /// ln p(xₜ) for every row of `x`.
    fn log_pdf_rows(&self, x: &Matrix) -> Vec<f64> {
        match self {
            StateEmission::Gaussian(g) => {
                let mut scratch = vec![0.0; x.cols()];
                x.iter_rows().map(|r| g.log_pdf(r, &mut scratch)).collect()
            }
            StateEmission::Mixture(m) => m
                .score_samples(x)
                .expect("feature count checked against the model before scoring"),
        }
    }
}

/// A decoded sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct Segmentation {
    /// One label per frame.
    pub labels: Vec<usize>,
    /// One state (`label × substates + sub-state`) per frame.
    pub states: Vec<usize>,
    /// `Σ ln a + w Σ ln b` of the decoded path (with the end term when the end is modelled).
    pub log_score: f64,
}

/// The fitted grammar HMM. States are `label * substates + k`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelledHmm {
    n_labels: usize,
    substates: usize,
    n_features: usize,
    emission_weight: f64,
    chain: LogHmm,
    /// Label grammar, row-major n_labels × (n_labels + 1); the last column is the end.
    grammar: Vec<f64>,
    /// `None` for sub-states without training frames (never decoded).
    emissions: Vec<Option<StateEmission>>,
}

/// Fits one sub-state's emission from its frames: `(config, state, frames)`. The default is
/// [`LabelledHmm::fit_emission`]; a cache wraps it (the result must depend only on these inputs).
pub type EmissionFit<'a> =
    &'a mut dyn FnMut(&LabelledHmmConfig, usize, &Matrix) -> Result<StateEmission, HmmError>;

impl LabelledHmm {
    /// Supervised estimation from labelled sequences (see the module documentation).
    /// Reports `Progress { phase: "labelled-hmm", step: state, total: n_states }` as each
    /// emission is fitted; `Break` cancels.
    pub fn fit<L: AsRef<[usize]>>(
        config: &LabelledHmmConfig,
        sequences: &[Matrix],
        labels: &[L],
        on_progress: OnProgress<'_>,
    ) -> Result<Self, HmmError> {
        Self::fit_with(
            config,
            sequences,
            labels,
            &mut Self::fit_emission,
            on_progress,
        )
    }

    /// The emission of sub-state `state` (= label × substates + k) fitted on its frames `xs`
    /// (at least one row): a full-covariance Gaussian (with the configured covariance prior), or
    /// a GMM seeded with `seed + state`.
    pub fn fit_emission(
        config: &LabelledHmmConfig,
        state: usize,
        xs: &Matrix,
    ) -> Result<StateEmission, HmmError> {
        let kk = config.substates.max(1);
        let n_frames = xs.rows();
        let singular = || HmmError::SingularCovariance {
            label: state / kk,
            substate: state % kk,
            frames: n_frames,
        };
        Ok(match config.emission {
            Emission::Gaussian => StateEmission::Gaussian(
                FullGaussian::fit_map(
                    xs,
                    config.reg_covar,
                    config.covariance_prior_frames,
                    config.covariance_prior_variance,
                )
                .map_err(|_| singular())?,
            ),
            Emission::Mixture {
                n_components,
                max_iter,
                seed,
            } => {
                let gmm = GaussianMixture::new(n_components.min(n_frames))
                    .reg_covar(config.reg_covar)
                    .max_iter(max_iter)
                    .seed(seed.wrapping_add(state as u64))
                    .fit_quiet(xs)
                    .map_err(|source| HmmError::Mixture {
                        label: state / kk,
                        substate: state % kk,
                        source,
                    })?;
                StateEmission::Mixture(gmm)
            }
        })
    }

    /// As [`fit`](Self::fit), with each sub-state's emission fitted by `fit_emission` (e.g. a
    /// cache keyed by the content of the frames, so a refit after an annotation edit refits
    /// only the labels whose frames changed).
    pub fn fit_with<L: AsRef<[usize]>>(
        config: &LabelledHmmConfig,
        sequences: &[Matrix],
        labels: &[L],
        fit_emission: EmissionFit<'_>,
        on_progress: OnProgress<'_>,
    ) -> Result<Self, HmmError> {
        config.check()?;
        if sequences.is_empty() {
            return Err(HmmError::NoSequences);
        }
        if labels.len() != sequences.len() {
            return Err(HmmError::Shape {
                what: "labels (one label sequence per feature sequence)",
                expected: sequences.len(),
                got: labels.len(),
            });
        }
        let d = sequences[0].cols();
        for (k, (x, l)) in sequences.iter().zip(labels).enumerate() {
            check_features(k, x, d)?;
            let l = l.as_ref();
            if l.len() != x.rows() {
                return Err(HmmError::LabelLength {
                    sequence: k,
                    frames: x.rows(),
                    labels: l.len(),
                });
            }
            if let Some((frame, &label)) =
                l.iter().enumerate().find(|(_, v)| **v >= config.n_labels)
            {
                return Err(HmmError::LabelOutOfRange {
                    sequence: k,
                    frame,
                    label,
                    n_labels: config.n_labels,
                });
            }
        }
        let (nl, kk) = (config.n_labels, config.substates);
        let ns = nl * kk;

        // Sub-state of every frame, and the transition counts.
        let mut frames = vec![0usize; ns];
        let mut stay = vec![0usize; ns];
        let mut advance = vec![0usize; ns * kk]; // [state][target sub-state]
        let mut exits = vec![0usize; ns]; // to another label
        let mut end_exits = vec![0usize; ns]; // to the end of the sequence
        let mut grammar_counts = vec![0usize; nl * (nl + 1)];
        let mut start_counts = vec![0usize; nl];
        let mut state_of: Vec<Vec<usize>> = Vec::with_capacity(sequences.len());
        for l in labels {
            let l = l.as_ref();
            let mut st = Vec::with_capacity(l.len());
            let mut start = 0;
            while start < l.len() {
                let label = l[start];
                let end = l[start..]
                    .iter()
                    .position(|&x| x != label)
                    .map_or(l.len(), |p| start + p);
                let dlen = end - start;
                st.extend((0..dlen).map(|i| label * kk + i * kk / dlen));
                let next = if end < l.len() { l[end] } else { nl };
                grammar_counts[label * (nl + 1) + next] += 1;
                start = end;
            }
            start_counts[l[0]] += 1;
            for t in 0..st.len() {
                let s = st[t];
                frames[s] += 1;
                if t + 1 == st.len() {
                    end_exits[s] += 1;
                } else {
                    let s2 = st[t + 1];
                    if s2 == s {
                        stay[s] += 1;
                    } else if s2 / kk == s / kk {
                        advance[s * kk + s2 % kk] += 1;
                    } else {
                        exits[s] += 1;
                    }
                }
            }
            state_of.push(st);
        }
        let label_present: Vec<bool> = (0..nl)
            .map(|l| (0..kk).any(|k| frames[l * kk + k] > 0))
            .collect();

        // Grammar G[L][·] over the present other labels and (with use_end) the end.
        let c = config.transition_pseudocount;
        let mut grammar = vec![0.0; nl * (nl + 1)];
        for l in (0..nl).filter(|&l| label_present[l]) {
            let dest = |j: usize| {
                if j == nl {
                    config.use_end
                } else {
                    j != l && label_present[j]
                }
            };
            let total: f64 = (0..=nl)
                .filter(|&j| dest(j))
                .map(|j| grammar_counts[l * (nl + 1) + j] as f64 + c)
                .sum();
            if total > 0.0 {
                for j in (0..=nl).filter(|&j| dest(j)) {
                    grammar[l * (nl + 1) + j] =
                        (grammar_counts[l * (nl + 1) + j] as f64 + c) / total;
                }
            }
        }
        let cs = config.start_pseudocount;
        let start_total: f64 = (0..nl)
            .filter(|&l| label_present[l])
            .map(|l| start_counts[l] as f64 + cs)
            .sum();
        let mut log_start = vec![f64::NEG_INFINITY; ns];
        for l in (0..nl).filter(|&l| label_present[l]) {
            log_start[l * kk] = ((start_counts[l] as f64 + cs) / start_total).ln();
        }

        // Frame-level transitions of every sub-state.
        let mut trans = vec![0.0; ns * ns];
        let mut end = vec![0.0; ns];
        for s in 0..ns {
            if frames[s] == 0 {
                continue;
            }
            let (label, k) = (s / kk, s % kk);
            // Moves counted: every frame has one, except that without an end model the last
            // frame of a sequence has none.
            let moves = if config.use_end {
                frames[s]
            } else {
                frames[s] - end_exits[s]
            };
            let (p_stay, p_exit) = if moves == 0 {
                // Only ever seen as the last frame: no evidence, so leave the label.
                (0.0, 1.0)
            } else {
                let exit = exits[s] + if config.use_end { end_exits[s] } else { 0 };
                (stay[s] as f64 / moves as f64, exit as f64 / moves as f64)
            };
            trans[s * ns + s] = p_stay;
            if moves > 0 {
                for k2 in k + 1..kk {
                    trans[s * ns + label * kk + k2] = advance[s * kk + k2] as f64 / moves as f64;
                }
            }
            for l2 in 0..nl {
                trans[s * ns + l2 * kk] += p_exit * grammar[label * (nl + 1) + l2];
            }
            end[s] = p_exit * grammar[label * (nl + 1) + nl];
        }
        let log_trans: Vec<f64> = trans.iter().map(|p| p.ln()).collect();
        let log_end = config.use_end.then(|| end.iter().map(|p| p.ln()).collect());
        let chain = LogHmm::new(log_start, log_trans, log_end)?;

        // Emissions per sub-state from its frames.
        let mut emissions = Vec::with_capacity(ns);
        for (s, &n_frames) in frames.iter().enumerate() {
            if n_frames == 0 {
                emissions.push(None);
            } else {
                let mut data = Vec::with_capacity(n_frames * d);
                for (x, st) in sequences.iter().zip(&state_of) {
                    for (t, _) in st.iter().enumerate().filter(|(_, q)| **q == s) {
                        data.extend_from_slice(x.row(t));
                    }
                }
                let xs = Matrix::new(n_frames, d, data).expect("rows × d values gathered");
                let e = fit_emission(config, s, &xs)?;
                emissions.push(Some(e));
            }
            let report = Progress {
                phase: "labelled-hmm",
                step: s + 1,
                total: Some(ns),
                value: None,
            };
            if let ControlFlow::Break(()) = on_progress(report) {
                return Err(HmmError::Cancelled { completed: s + 1 });
            }
        }
        Ok(Self {
            n_labels: nl,
            substates: kk,
            n_features: d,
            emission_weight: config.emission_weight,
            chain,
            grammar,
            emissions,
        })
    }

    pub fn n_labels(&self) -> usize {
        self.n_labels
    }
    pub fn substates(&self) -> usize {
        self.substates
    }
    pub fn n_states(&self) -> usize {
        self.n_labels * self.substates
    }
    pub fn n_features(&self) -> usize {
        self.n_features
    }
    pub fn emission_weight(&self) -> f64 {
        self.emission_weight
    }
    /// Changes the emission weight (e.g. while choosing it by cross-validation).
    pub fn set_emission_weight(&mut self, w: f64) -> Result<(), HmmError> {
        check_weight(w)?;
        self.emission_weight = w;
        Ok(())
    }
    /// The Markov chain over states (log start, transitions, end).
    pub fn chain(&self) -> &LogHmm {
        &self.chain
    }
    /// Label grammar `G[L][L']`, row-major n_labels × (n_labels + 1), last column = end.
    pub fn grammar(&self) -> &[f64] {
        &self.grammar
    }
    /// Whether `label` had training frames (labels without are never decoded).
    pub fn label_seen(&self, label: usize) -> bool {
        label < self.n_labels
            && (0..self.substates).any(|k| self.emissions[label * self.substates + k].is_some())
    }
    /// The Gaussian of a sub-state, if it had training frames and Gaussian emissions.
    pub fn gaussian(&self, label: usize, substate: usize) -> Option<&FullGaussian> {
        match self.emissions.get(label * self.substates + substate)? {
            Some(StateEmission::Gaussian(g)) => Some(g),
            _ => None,
        }
    }
    /// The GMM of a sub-state, if it had training frames and mixture emissions.
    pub fn mixture(&self, label: usize, substate: usize) -> Option<&GmmModel> {
        match self.emissions.get(label * self.substates + substate)? {
            Some(StateEmission::Mixture(m)) => Some(m),
            _ => None,
        }
    }

    /// A copy whose Gaussian sub-states have their means moved toward the frames of `x` that
    /// `states` assigns to them: the MAP estimate of a Gaussian mean under a conjugate normal
    /// prior centred on the trained mean and worth `prior_frames` = τ frames (Gauvain & Lee 1994,
    /// "Maximum a posteriori estimation for multivariate Gaussian mixture observations of Markov
    /// chains", IEEE TSAP 2(2), eq. 12 with hard assignments): μ̂ₛ = (τ μₛ + Σ_{t: sₜ = s} xₜ) /
    /// (τ + nₛ). Covariances, mixtures and sub-states without frames are kept; τ → ∞ leaves the
    /// model unchanged. Used for unsupervised adaptation to a test recording (decode, adapt,
    /// decode again), as speaker adaptation is in speech recognition.
    pub fn adapt_means(
        &self,
        x: &Matrix,
        states: &[usize],
        prior_frames: f64,
    ) -> Result<LabelledHmm, HmmError> {
        check_features(0, x, self.n_features)?;
        let (d, ns) = (self.n_features, self.n_states());
        if states.len() != x.rows() {
            return Err(HmmError::Shape {
                what: "the decoded path",
                expected: x.rows(),
                got: states.len(),
            });
        }
        if let Some((position, &state)) = states.iter().enumerate().find(|(_, s)| **s >= ns) {
            return Err(HmmError::StateOutOfRange {
                position,
                state,
                n_states: ns,
            });
        }
        let mut sums = vec![0.0; ns * d];
        let mut counts = vec![0usize; ns];
        for (row, &s) in x.iter_rows().zip(states) {
            counts[s] += 1;
            sums[s * d..(s + 1) * d]
                .iter_mut()
                .zip(row)
                .for_each(|(a, v)| *a += v);
        }
        let mut out = self.clone();
        let tau = prior_frames.max(0.0);
        for (s, e) in out.emissions.iter_mut().enumerate() {
            let n = counts[s] as f64;
            if let Some(StateEmission::Gaussian(g)) = e
                && n > 0.0
                && tau.is_finite()
            {
                let mean = g
                    .mean()
                    .iter()
                    .zip(&sums[s * d..(s + 1) * d])
                    .map(|(m, sum)| (tau * m + sum) / (tau + n))
                    .collect();
                *g = g.with_mean(mean);
            }
        }
        Ok(out)
    }

    /// Unweighted emission log-likelihoods `ln p(xₜ | state)`, row-major T × n_states
    /// (`-∞` for states without training data). Compute once, then decode with several
    /// weights through [`LabelledHmm::decode_emissions`].
    pub fn emission_log_likelihoods(&self, x: &Matrix) -> Result<Vec<f64>, HmmError> {
        check_features(0, x, self.n_features)?;
        let ns = self.n_states();
        // One column per state, in parallel over states.
        let columns: Vec<Option<Vec<f64>>> = self
            .emissions
            .par_iter()
            .map(|e| e.as_ref().map(|e| e.log_pdf_rows(x)))
            .collect();
        let mut out = vec![f64::NEG_INFINITY; x.rows() * ns];
        for (s, col) in columns.iter().enumerate() {
            if let Some(col) = col {
                for (t, v) in col.iter().enumerate() {
                    out[t * ns + s] = *v;
                }
            }
        }
        Ok(out)
    }

    /// Viterbi decoding of one sequence into one label per frame.
    pub fn decode(&self, x: &Matrix) -> Result<Segmentation, HmmError> {
        let e = self.emission_log_likelihoods(x)?;
        self.decode_emissions(&e, self.emission_weight)
    }

    /// Viterbi decoding from precomputed emission log-likelihoods (T × n_states) with
    /// emission weight `weight`.
    pub fn decode_emissions(
        &self,
        log_emission: &[f64],
        weight: f64,
    ) -> Result<Segmentation, HmmError> {
        check_weight(weight)?;
        let ns = self.n_states();
        let t_len = check_emission_shape(log_emission, ns)?;
        Ok(self.viterbi_segmentation(log_emission, weight, self.chain.log_trans(), t_len))
    }

    /// Viterbi over the chain's start and end with the given transition log-probabilities (the
    /// chain's own, or with an insertion penalty on the label changes); shapes already checked.
    fn viterbi_segmentation(
        &self,
        log_emission: &[f64],
        weight: f64,
        log_trans: &[f64],
        t_len: usize,
    ) -> Segmentation {
        let ns = self.n_states();
        let ViterbiPath { log_prob, states } = viterbi_core(
            ns,
            self.chain.log_start(),
            log_trans,
            self.chain.log_end(),
            t_len,
            |t| &log_emission[t * ns..(t + 1) * ns],
            weight,
        );
        Segmentation {
            labels: states.iter().map(|s| s / self.substates).collect(),
            states,
            log_score: log_prob,
        }
    }

    /// Viterbi as [`decode_emissions`](Self::decode_emissions), with `insertion` added to the log
    /// score of every move between two labels: maximises `Σ ln a + w · Σ ln b + q · (segments − 1)`.
    /// This is the word insertion penalty of speech recognition (Young et al., *The HTK Book*,
    /// chapter "Decoding with HVite": `HVite -p`, tuned beside the grammar scale `-s` on held-out
    /// data): q > 0 makes a new segment cheaper against the emission evidence (fewer deletions of
    /// short gestures), q < 0 dearer (fewer insertions). The moves inside a label (stay, advance to
    /// the next sub-state) are untouched, and so are the start and the end. q = 0 is
    /// `decode_emissions` exactly.
    pub fn decode_emissions_with_insertion(
        &self,
        log_emission: &[f64],
        weight: f64,
        insertion: f64,
    ) -> Result<Segmentation, HmmError> {
        if !insertion.is_finite() {
            return Err(HmmError::InvalidParameter {
                name: "insertion_penalty",
                value: insertion,
                expected: "a finite log-score added per label change",
            });
        }
        if insertion == 0.0 {
            return self.decode_emissions(log_emission, weight);
        }
        check_weight(weight)?;
        let ns = self.n_states();
        let t_len = check_emission_shape(log_emission, ns)?;
        let k = self.substates;
        let mut log_trans = self.chain.log_trans().to_vec();
        for i in 0..ns {
            for j in (0..ns).filter(|&j| j / k != i / k) {
                let a = &mut log_trans[i * ns + j];
                if *a > f64::NEG_INFINITY {
                    *a += insertion;
                }
            }
        }
        Ok(self.viterbi_segmentation(log_emission, weight, &log_trans, t_len))
    }

    /// Forward log-score `ln Σ_paths Π a · Π b^w` (the log-likelihood when w = 1).
    pub fn score(&self, x: &Matrix) -> Result<f64, HmmError> {
        let e = self.emission_log_likelihoods(x)?;
        let ns = self.n_states();
        Ok(forward_log_core(
            ns,
            self.chain.log_start(),
            self.chain.log_trans(),
            self.chain.log_end(),
            x.rows(),
            |t| &e[t * ns..(t + 1) * ns],
            self.emission_weight,
        ))
    }
}

fn check_emission_shape(log_emission: &[f64], ns: usize) -> Result<usize, HmmError> {
    if log_emission.is_empty() {
        return Err(HmmError::EmptySequence { sequence: 0 });
    }
    if !log_emission.len().is_multiple_of(ns) {
        return Err(HmmError::Shape {
            what: "log_emission (T × n_states)",
            expected: (log_emission.len() / ns + 1) * ns,
            got: log_emission.len(),
        });
    }
    if let Some((index, &value)) = log_emission
        .iter()
        .enumerate()
        .find(|(_, v)| v.is_nan() || **v == f64::INFINITY)
    {
        return Err(HmmError::BadProbability {
            what: "log_emission",
            index,
            value,
        });
    }
    Ok(log_emission.len() / ns)
}

fn check_features(sequence: usize, x: &Matrix, d: usize) -> Result<(), HmmError> {
    if x.rows() == 0 {
        return Err(HmmError::EmptySequence { sequence });
    }
    if x.cols() != d {
        return Err(HmmError::Dimension {
            sequence,
            expected: d,
            got: x.cols(),
        });
    }
    if d == 0 {
        return Err(HmmError::Dimension {
            sequence,
            expected: 1,
            got: 0,
        });
    }
    if let Some((frame, column)) = x.first_non_finite() {
        return Err(HmmError::NonFiniteFeature {
            sequence,
            frame,
            column,
        });
    }
    Ok(())
}
