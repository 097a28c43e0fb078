//! Force states (paper 001): an unsupervised GMM with K = 4 over per-time-step PSM features
//! x = (p, v, f), clusters named idle / interaction / free motion / thread traction.
//!
//! Paper 001 §II: "At each time step we encode a tuple xᵢ = (pᵢ, vᵢ, fᵢ) … classified in an
//! unsupervised way using GMM and Expectation-Maximization … K = 4 in order to identify four states".
//! The paper's features are [`ForceFeatures::paper`]. What it leaves open, decided here:
//! - the features are z-scored on the training sessions (positions in m, velocities in m/s and
//!   forces in N differ by orders of magnitude);
//! - one arm per row: both PSMs' samples are pooled into one model ([`ArmModel::Pooled`], "same
//!   results hold for PSM2"), or one model per arm ([`ArmModel::PerArm`]);
//! - clusters are named without labels from their statistics ([`name_by_statistics`]): the cluster
//!   with the largest mean force norm is thread traction (≥ 5 N in the paper), of the rest the
//!   fastest is free motion, of the remaining two the one with more force is interaction (tissue
//!   contact ≤ 1 N) and the other idle. Where a manual annotation of the training sessions exists,
//!   the optimal one-to-one (Hungarian) assignment is computed as well, and both are reported;
//! - optional temporal smoothing (not in the paper): a sticky HMM over the K components whose
//!   emissions are the GMM's own ln πₖ 𝒩(x | μₖ, Σₖ), decoded by Viterbi. The paper labels every
//!   200 Hz sample independently, which flickers at the boundaries of states.

use crate::annotate::{Annotation, FORCE_TRACK};
use crate::core::gmm::{GaussianMixture, GmmError, GmmModel};
use crate::core::hmm::{HmmError, LogHmm};
use crate::core::linalg::Matrix;
use crate::core::metrics::{MetricsError, assign_clusters};
use crate::core::progress::OnProgress;
use crate::pipeline::features::{FeatureError, Standardiser, extract};
use crate::pipeline::labels::{LabelSet, frame_labels};
use crate::session::{Arm, Group, Session};
use serde::{Deserialize, Serialize};

/// The four states, in the order of the `force_states` vocabulary.
pub const STATE_NAMES: [&str; 4] = ["idle", "interaction", "free_motion", "thread_traction"];
pub const IDLE: usize = 0;
pub const INTERACTION: usize = 1;
pub const FREE_MOTION: usize = 2;
pub const THREAD_TRACTION: usize = 3;

/// One term of the per-sample feature vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ForceFeature {
    /// Tool-tip position x, y, z (m).
    Position,
    /// Linear velocity vx, vy, vz (m/s).
    Velocity,
    /// Tool-tip force fx, fy, fz (N).
    Force,
    /// ‖v‖ (m/s).
    Speed,
    /// ln(‖v‖ + 1 mm/s): idle (≈ 0) and moving differ by orders of magnitude, not by a fixed step.
    LogSpeed,
    /// ‖f‖ (N).
    ForceNorm,
    /// ln(‖f‖ + 0.05 N): separates sensor noise (~0.02 N), tissue contact (≤ 1 N) and thread
    /// traction (≥ 5 N) on a scale where each is a compact cluster.
    LogForceNorm,
}

impl ForceFeature {
    pub fn width(self) -> usize {
        match self {
            ForceFeature::Position | ForceFeature::Velocity | ForceFeature::Force => 3,
            _ => 1,
        }
    }

    fn push(self, s: &ArmSample, out: &mut Vec<f64>) {
        let norm = |v: &[f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        match self {
            ForceFeature::Position => out.extend_from_slice(&s.p),
            ForceFeature::Velocity => out.extend_from_slice(&s.v),
            ForceFeature::Force => out.extend_from_slice(&s.f),
            ForceFeature::Speed => out.push(norm(&s.v)),
            ForceFeature::LogSpeed => out.push((norm(&s.v) + 1e-3).ln()),
            ForceFeature::ForceNorm => out.push(norm(&s.f)),
            ForceFeature::LogForceNorm => out.push((norm(&s.f) + 0.05).ln()),
        }
    }
}

/// Feature sets.
pub struct ForceFeatures;

impl ForceFeatures {
    /// Paper 001: x = (p, v, f), 9 values.
    pub fn paper() -> Vec<ForceFeature> {
        vec![
            ForceFeature::Position,
            ForceFeature::Velocity,
            ForceFeature::Force,
        ]
    }

    /// Physically motivated: velocity and force with their log-scaled norms; no absolute position
    /// (paper 001 §IV: "the use of position information does not allow spatial generalization").
    pub fn engineered() -> Vec<ForceFeature> {
        vec![
            ForceFeature::Velocity,
            ForceFeature::Force,
            ForceFeature::LogSpeed,
            ForceFeature::LogForceNorm,
        ]
    }
}

/// One model for both PSMs, or one per arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmModel {
    Pooled,
    PerArm,
}

/// Temporal smoothing of the frame-wise cluster labels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Smoothing {
    /// The paper: each sample on its own (argmax of the posterior).
    None,
    /// Sticky HMM over the components, Viterbi. The stay probability is `1 − 1/(dwell_s · rate)`:
    /// the expected time spent in a state before leaving it.
    Sticky { dwell_s: f64 },
}

/// Parameters of the force-state model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ForceStateParams {
    pub n_components: usize,
    pub features: Vec<ForceFeature>,
    pub arms: ArmModel,
    pub smoothing: Smoothing,
    /// Fit on every `train_stride`-th sample (200 Hz data are highly redundant; 4 → 50 Hz).
    pub train_stride: usize,
    pub seed: u64,
    /// EM runs from different k-means starts; the one with the highest likelihood is kept.
    /// Thread traction is rare (~2 % of samples), and a run that spends a component on two idle
    /// poses instead has a lower likelihood but is a local maximum EM does not leave: with 2 runs
    /// 14 of seeds 1–300 of the simulated paper protocol fell below 88.32 % (down to 38 %), with
    /// 20 none of them did (README.md, issue #5 section).
    pub n_init: usize,
    pub max_iter: usize,
    pub tol: f64,
    pub reg_covar: f64,
}

impl Default for ForceStateParams {
    fn default() -> Self {
        ForceStateParams {
            n_components: 4,
            features: ForceFeatures::paper(),
            arms: ArmModel::Pooled,
            smoothing: Smoothing::None,
            train_stride: 4,
            seed: 0,
            n_init: 20,
            max_iter: 200,
            tol: 1e-4,
            reg_covar: 1e-4,
        }
    }
}

/// One arm's raw samples of a session.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmSample {
    pub p: [f64; 3],
    pub v: [f64; 3],
    pub f: [f64; 3],
}

/// One PSM of one session, on a uniform time base, with its manual force-state labels if any.
#[derive(Debug, Clone)]
pub struct ArmSeries {
    pub session: String,
    pub arm: Arm,
    pub rate_hz: f64,
    pub times_ns: Vec<i64>,
    pub samples: Vec<ArmSample>,
    /// Manual state per sample (index into [`STATE_NAMES`]), `None` where unlabelled.
    pub truth: Option<Vec<Option<usize>>>,
}

#[derive(Debug, thiserror::Error)]
pub enum ForceStateError {
    #[error("no training samples: give sessions with PSM position, velocity and force")]
    NoData,
    #[error("no training samples for {0}: give sessions with its position, velocity and force")]
    NoArmData(Arm),
    #[error("n_components is {0}: naming the four force states needs exactly 4 components")]
    Components(usize),
    #[error("the feature set is empty: choose at least one of position, velocity, force, ...")]
    NoFeatures,
    #[error("smoothing dwell time must be positive and finite, got {0} s")]
    BadDwell(f64),
    #[error("no model for {0}: the model was trained per arm without it")]
    NoModelForArm(Arm),
    #[error("GMM: {0}")]
    Gmm(#[from] GmmError),
    #[error("cluster assignment: {0}")]
    Metrics(#[from] MetricsError),
    #[error("HMM smoothing: {0}")]
    Hmm(#[from] HmmError),
    #[error("cancelled")]
    Cancelled,
}

/// Mean force norm and speed of a cluster's training samples (hard assignment), in N and m/s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClusterStats {
    pub force_norm: f64,
    pub speed: f64,
    /// Fraction of training samples.
    pub share: f64,
}

/// Cluster → state by the rule in the module documentation. Needs exactly 4 clusters.
pub fn name_by_statistics(stats: &[ClusterStats]) -> Option<Vec<usize>> {
    if stats.len() != 4 {
        return None;
    }
    let mut left: Vec<usize> = (0..4).collect();
    let mut naming = vec![IDLE; 4];
    let mut take = |left: &mut Vec<usize>, key: &dyn Fn(&ClusterStats) -> f64, state: usize| {
        let (pos, &k) = left.iter().enumerate().max_by(|a, b| {
            key(&stats[*a.1])
                .partial_cmp(&key(&stats[*b.1]))
                .unwrap_or(std::cmp::Ordering::Equal)
        })?;
        left.remove(pos);
        naming[k] = state;
        Some(())
    };
    take(&mut left, &|s| s.force_norm, THREAD_TRACTION)?;
    take(&mut left, &|s| s.speed, FREE_MOTION)?;
    take(&mut left, &|s| s.force_norm, INTERACTION)?;
    naming[left[0]] = IDLE;
    Some(naming)
}

/// A fitted model for one arm (or both, pooled).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ArmGmm {
    /// `None` for the pooled model.
    pub arm: Option<Arm>,
    pub standardiser: Standardiser,
    pub gmm: GmmModel,
    pub stats: Vec<ClusterStats>,
    /// Cluster → state from the statistics (no labels used).
    pub naming: Vec<usize>,
    /// Cluster → state by the optimal assignment against the training annotation, when there was one.
    pub hungarian: Option<Vec<usize>>,
}

/// The force-state model.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ForceStateModel {
    pub params: ForceStateParams,
    pub models: Vec<ArmGmm>,
}

fn feature_row(features: &[ForceFeature], s: &ArmSample, out: &mut Vec<f64>) {
    out.clear();
    for f in features {
        f.push(s, out);
    }
}

/// The feature matrix of a series (rows = samples) with every `stride`-th sample.
pub fn feature_matrix(features: &[ForceFeature], series: &ArmSeries, stride: usize) -> Matrix {
    let d: usize = features.iter().map(|f| f.width()).sum();
    let stride = stride.max(1);
    let n = series.samples.len().div_ceil(stride);
    let mut data = Vec::with_capacity(n * d);
    let mut row = Vec::with_capacity(d);
    for s in series.samples.iter().step_by(stride) {
        feature_row(features, s, &mut row);
        data.extend_from_slice(&row);
    }
    Matrix::new(n, d, data).expect("n rows of d values each")
}

fn norm3(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

impl ForceStateParams {
    fn check(&self) -> Result<(), ForceStateError> {
        if self.n_components != 4 {
            return Err(ForceStateError::Components(self.n_components));
        }
        if self.features.is_empty() {
            return Err(ForceStateError::NoFeatures);
        }
        if let Smoothing::Sticky { dwell_s } = self.smoothing
            && !(dwell_s > 0.0 && dwell_s.is_finite())
        {
            return Err(ForceStateError::BadDwell(dwell_s));
        }
        Ok(())
    }

    /// Fit on training series (unlabelled use; labels only for the Hungarian report).
    /// Progress: one "force states" stage per arm model, with the GMM's EM iterations.
    pub fn fit(
        &self,
        train: &[ArmSeries],
        on_progress: OnProgress<'_>,
    ) -> Result<ForceStateModel, ForceStateError> {
        self.check()?;
        if train.iter().all(|s| s.samples.is_empty()) {
            return Err(ForceStateError::NoData);
        }
        let groups: Vec<Option<Arm>> = match self.arms {
            ArmModel::Pooled => vec![None],
            ArmModel::PerArm => {
                let mut arms: Vec<Arm> = train.iter().map(|s| s.arm).collect();
                arms.sort();
                arms.dedup();
                arms.into_iter().map(Some).collect()
            }
        };
        let mut models = Vec::new();
        for arm in groups {
            let series: Vec<&ArmSeries> = train
                .iter()
                .filter(|s| arm.is_none_or(|a| s.arm == a) && !s.samples.is_empty())
                .collect();
            if series.is_empty() {
                return Err(match arm {
                    Some(a) => ForceStateError::NoArmData(a),
                    None => ForceStateError::NoData,
                });
            }
            models.push(self.fit_group(arm, &series, on_progress)?);
        }
        Ok(ForceStateModel {
            params: self.clone(),
            models,
        })
    }

    fn fit_group(
        &self,
        arm: Option<Arm>,
        series: &[&ArmSeries],
        on_progress: OnProgress<'_>,
    ) -> Result<ArmGmm, ForceStateError> {
        let mats: Vec<Matrix> = series
            .iter()
            .map(|s| feature_matrix(&self.features, s, self.train_stride))
            .collect();
        let standardiser = Standardiser::fit(mats.iter());
        let d = standardiser.dims();
        let total: usize = mats.iter().map(|m| m.rows()).sum();
        let mut data = Vec::with_capacity(total * d);
        for m in &mats {
            data.extend_from_slice(standardiser.transform(m).as_slice());
        }
        let x = Matrix::new(total, d, data).expect("stacked rows");
        if x.rows() < self.n_components {
            return Err(ForceStateError::NoData);
        }
        let gmm = GaussianMixture::new(self.n_components)
            .seed(self.seed)
            .n_init(self.n_init)
            .max_iter(self.max_iter)
            .tol(self.tol)
            .reg_covar(self.reg_covar)
            .fit(&x, on_progress)
            .map_err(|e| match e {
                GmmError::Cancelled => ForceStateError::Cancelled,
                e => ForceStateError::Gmm(e),
            })?;
        let labels = gmm.predict(&x)?;
        // Statistics in physical units over the same (strided) samples.
        let k = self.n_components;
        let mut f_sum = vec![0.0; k];
        let mut v_sum = vec![0.0; k];
        let mut count = vec![0usize; k];
        let mut labelled_clusters = Vec::new();
        let mut labelled_truth = Vec::new();
        let mut i = 0;
        for s in series {
            for (j, sample) in s
                .samples
                .iter()
                .enumerate()
                .step_by(self.train_stride.max(1))
            {
                let c = labels[i];
                f_sum[c] += norm3(&sample.f);
                v_sum[c] += norm3(&sample.v);
                count[c] += 1;
                if let Some(Some(t)) = s.truth.as_ref().and_then(|t| t.get(j)) {
                    labelled_clusters.push(c);
                    labelled_truth.push(*t);
                }
                i += 1;
            }
        }
        let stats: Vec<ClusterStats> = (0..k)
            .map(|c| ClusterStats {
                force_norm: f_sum[c] / count[c].max(1) as f64,
                speed: v_sum[c] / count[c].max(1) as f64,
                share: count[c] as f64 / total.max(1) as f64,
            })
            .collect();
        let naming = name_by_statistics(&stats).ok_or(ForceStateError::Components(k))?;
        // Optimal one-to-one cluster → state map against the training annotation (paper 001 compares
        // with manual annotation; this is the assignment that agrees with it most).
        let hungarian = if labelled_truth.is_empty() {
            None
        } else {
            let a = assign_clusters(
                &labelled_clusters,
                &labelled_truth,
                Some(k),
                Some(STATE_NAMES.len()),
            )?;
            Some(
                a.mapping
                    .iter()
                    .enumerate()
                    .map(|(c, m)| m.unwrap_or(naming[c]))
                    .collect(),
            )
        };
        Ok(ArmGmm {
            arm,
            standardiser,
            gmm,
            stats,
            naming,
            hungarian,
        })
    }
}

/// How cluster ids become state names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Naming {
    /// From the clusters' force and speed statistics (no labels).
    Statistics,
    /// The Hungarian assignment against the training annotation.
    Hungarian,
}

impl ForceStateModel {
    fn model_for(&self, arm: Arm) -> Result<&ArmGmm, ForceStateError> {
        self.models
            .iter()
            .find(|m| m.arm.is_none() || m.arm == Some(arm))
            .ok_or(ForceStateError::NoModelForArm(arm))
    }

    /// Per-sample cluster ids of a series (argmax, or the sticky HMM's Viterbi path).
    pub fn clusters(&self, series: &ArmSeries) -> Result<Vec<usize>, ForceStateError> {
        self.clusters_with(series, self.params.smoothing)
    }

    /// As [`clusters`](Self::clusters) with another smoothing (to measure its gain on one model).
    pub fn clusters_with(
        &self,
        series: &ArmSeries,
        smoothing: Smoothing,
    ) -> Result<Vec<usize>, ForceStateError> {
        let m = self.model_for(series.arm)?;
        let k = m.gmm.n_components();
        let n = series.samples.len();
        if n == 0 {
            return Ok(Vec::new());
        }
        let mut log_em = vec![0.0; n * k];
        let mut row = Vec::new();
        for (t, s) in series.samples.iter().enumerate() {
            feature_row(&self.params.features, s, &mut row);
            m.standardiser.transform_row(&mut row);
            m.gmm
                .weighted_log_prob_one(&row, &mut log_em[t * k..(t + 1) * k])?;
        }
        match smoothing {
            Smoothing::None => Ok(log_em
                .chunks(k)
                .map(|r| {
                    let mut best = 0;
                    for j in 1..k {
                        if r[j] > r[best] {
                            best = j;
                        }
                    }
                    best
                })
                .collect()),
            Smoothing::Sticky { dwell_s } => {
                let rate = if series.rate_hz > 0.0 {
                    series.rate_hz
                } else {
                    200.0
                };
                let stay = (1.0 - 1.0 / (dwell_s * rate).max(1.0 + 1e-9)).clamp(1e-6, 1.0 - 1e-12);
                let hmm = LogHmm::sticky(k, stay)?;
                Ok(hmm.viterbi(&log_em)?.states)
            }
        }
    }

    /// Per-sample state ids (index into [`STATE_NAMES`]).
    pub fn states(
        &self,
        series: &ArmSeries,
        naming: Naming,
        smoothing: Smoothing,
    ) -> Result<Vec<usize>, ForceStateError> {
        let m = self.model_for(series.arm)?;
        let map = match naming {
            Naming::Statistics => &m.naming,
            Naming::Hungarian => m.hungarian.as_ref().unwrap_or(&m.naming),
        };
        Ok(self
            .clusters_with(series, smoothing)?
            .into_iter()
            .map(|c| map[c])
            .collect())
    }
}

/// The force-state track of an arm: `force_states PSM1` (the simulator writes one per arm), else
/// for PSM1 the single `force_states` track a manual annotation starts with (paper 001 shows PSM1).
pub fn track_name_for(annotation: &Annotation, arm: Arm) -> Option<&str> {
    let per_arm = format!("{FORCE_TRACK} {arm}");
    if let Some(t) = annotation.track(&per_arm) {
        return Some(t.name.as_str());
    }
    (arm == Arm::PSM1)
        .then(|| annotation.track(FORCE_TRACK).map(|t| t.name.as_str()))
        .flatten()
}

/// The PSM series of a session (the arms that have position, velocity and force), with their
/// manual labels where `annotation` has a force-state track for the arm.
pub fn series_from_session(
    session: &Session,
    annotation: Option<&Annotation>,
) -> Result<Vec<ArmSeries>, FeatureError> {
    let states = LabelSet::new(STATE_NAMES);
    let mut out = Vec::new();
    for arm in [Arm::PSM1, Arm::PSM2, Arm::PSM3] {
        let has = |g| session.group(arm, g).is_some();
        if !(has(Group::Position) && has(Group::LinearVelocity) && has(Group::Force)) {
            continue;
        }
        let frames = extract(
            session,
            &[
                (arm, Group::Position),
                (arm, Group::LinearVelocity),
                (arm, Group::Force),
            ],
        )?;
        let samples = frames
            .data
            .iter_rows()
            .map(|r| ArmSample {
                p: [r[0], r[1], r[2]],
                v: [r[3], r[4], r[5]],
                f: [r[6], r[7], r[8]],
            })
            .collect();
        let truth = annotation.and_then(|a| {
            let name = track_name_for(a, arm)?;
            let t = a.track(name)?;
            (!t.segments.is_empty()).then(|| frame_labels(&frames.times_ns, t, &states))
        });
        out.push(ArmSeries {
            session: session.meta.id.clone(),
            arm,
            rate_hz: frames.rate_hz,
            times_ns: frames.times_ns,
            samples,
            truth,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn naming_rule_orders_by_force_then_speed() {
        let stats = [
            ClusterStats {
                force_norm: 0.3,
                speed: 0.005,
                share: 0.2,
            }, // interaction
            ClusterStats {
                force_norm: 6.0,
                speed: 0.01,
                share: 0.1,
            }, // traction
            ClusterStats {
                force_norm: 0.02,
                speed: 0.0005,
                share: 0.3,
            }, // idle
            ClusterStats {
                force_norm: 0.05,
                speed: 0.04,
                share: 0.4,
            }, // free motion
        ];
        assert_eq!(
            name_by_statistics(&stats).expect("4 clusters"),
            [INTERACTION, THREAD_TRACTION, IDLE, FREE_MOTION]
        );
        assert!(name_by_statistics(&stats[..3]).is_none());
    }
}
