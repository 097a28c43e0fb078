//! The surgeme generative model of paper 000 (§III-A…C, §IV): expert trials with a manual surgeme
//! track → one smooth whole-trial reproduction with its covariance.
//!
//! 1. Each trial's surgeme segments are mapped onto the task template by sequence alignment
//!    ([`super::template_align`]); a trial that cannot supply template surgeme h is left out of
//!    h's model and [`MappingReport`] says so (real trials have extra, missing and repeated
//!    surgemes — METHODS.md).
//! 2. Per template surgeme h, the instances s₁ₕ … s_Nh (frames × spatial channels) are
//!    standardised on h's own frames, then (§III-A) DTW-aligned to the instance of median
//!    duration and warped onto its time axis (`core::dtw::align_to_median`); without DTW (the
//!    ablation) each instance is linearly resampled to the same number of frames instead
//!    (plain time normalisation). Local time τ ∈ [0, 1] is prepended to every frame.
//! 3. (§III-B) A GMM over [τ, space] is fitted by EM from k-means (K given, or the lowest BIC
//!    over a small range) and mapped back to physical units (x = m + s ⊙ z is affine, so
//!    μ' = m + s ⊙ μ and Σ' = S Σ S with S = diag(1, s) — exact).
//! 4. (§IV) The surgemes' GMMs are placed on one global time axis, surgeme h lasting the median
//!    duration of its instances (`core::concat`, priors averaged), and (§III-C) one GMR pass
//!    conditioned on time gives the whole-trial mean and covariance (`core::gmr`).
//!
//! Each surgeme's model depends only on its own instances and the parameters, so it is cached by
//! a fingerprint of exactly that ([`ModelCache`]): a quick retrain after an edit refits only the
//! surgemes whose data changed.

use std::ops::ControlFlow;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use serde::{Deserialize, Serialize};

use crate::annotate::{Annotation, SURGEME_TRACK, TrackKind};
use crate::core::concat::{ConcatError, PriorWeighting, SurgemePiece, TrialModel, concatenate};
use crate::core::dtw::{Dtw, DtwError, align_to_median, median_length_index};
use crate::core::gmm::{GaussianMixture, GmmError, GmmInit, GmmModel};
use crate::core::gmr::{Gmr, GmrError};
use crate::core::linalg::Matrix;
use crate::core::progress::{OnProgress, Progress};
use crate::pipeline::features::{FeatureError, GroupList, Standardiser, extract, gmr_groups};
use crate::pipeline::template_align::{SegmentRef, align_to_template};
use crate::session::Session;
use crate::train::store::{Fingerprint, Fingerprinter, ModelCache};

/// The trial-level reproduction that the TUI draws and the skill HMMs classify.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reproduction {
    /// Full channel names of the spatial features, e.g. "/PSM1/measured_cp/pose.position.x".
    pub channels: Vec<String>,
    /// Global time axis of the trial-level model, seconds.
    pub time_s: Vec<f64>,
    /// time_s.len() × channels.len(), in the channels' physical units.
    pub mean: Matrix,
    /// Same shape: sqrt of the diagonal of the GMR covariance.
    pub std: Matrix,
    /// labels.len() + 1 surgeme boundaries on time_s (template.len() + 1 when every template
    /// surgeme was supplied by at least one trial).
    pub boundaries_s: Vec<f64>,
    /// Template label of each surgeme.
    pub labels: Vec<String>,
    /// True for DTW-GMR, false for the no-DTW ablation.
    pub dtw: bool,
}

impl Reproduction {
    /// The reproduced task's span in seconds: the durations of its surgemes, less the unlabelled
    /// start and end ([`BEFORE_LABELS`], [`AFTER_LABELS`]) — what a trial's annotation spans.
    pub fn task_span_s(&self) -> f64 {
        self.labels
            .iter()
            .zip(self.boundaries_s.windows(2))
            .filter(|(l, _)| *l != BEFORE_LABELS && *l != AFTER_LABELS)
            .map(|(_, b)| b[1] - b[0])
            .sum()
    }

    /// Sample rate of the time axis (its rows are evenly spaced); 30 Hz for fewer than 2 rows.
    pub fn rate_hz(&self) -> f64 {
        match self.time_s.as_slice() {
            [a, b, ..] if b > a => 1.0 / (b - a),
            _ => 30.0,
        }
    }

    /// The rows of the reproduced task: those from the first surgeme's start to the last one's
    /// end, the unlabelled start and end ([`BEFORE_LABELS`], [`AFTER_LABELS`]) left out — what
    /// the skill HMMs see of a trial (`retrain::skill_frames`). All rows when there is no such
    /// surgeme.
    pub fn task_rows(&self) -> std::ops::Range<usize> {
        let pseudo = |l: &String| l == BEFORE_LABELS || l == AFTER_LABELS;
        let first = self.labels.iter().position(|l| !pseudo(l));
        let last = self.labels.iter().rposition(|l| !pseudo(l));
        let (Some(i), Some(j)) = (first, last) else {
            return 0..self.time_s.len();
        };
        let (Some(&lo), Some(&hi)) = (self.boundaries_s.get(i), self.boundaries_s.get(j + 1))
        else {
            return 0..self.time_s.len();
        };
        let a = self.time_s.partition_point(|&t| t < lo);
        let b = self.time_s.partition_point(|&t| t < hi).max(a);
        a..b
    }

    /// The reproduction laid on a session, time-normalised per surgeme: its surgeme h (between
    /// `boundaries_s[h]` and `boundaries_s[h + 1]`) stretched linearly onto the segment of `track`
    /// (the session's surgeme track) that `template_align` maps to template slot h. Returns
    /// (reproduction row, session time in ns) in row order per slot; slots the session does not
    /// supply are left out. What the TUI's GMR overlay and `surgemark plot` draw.
    pub fn rows_on_track(&self, track: &crate::annotate::Track) -> Vec<(usize, i64)> {
        let segs: Vec<SegmentRef> = track
            .segments
            .iter()
            .map(|s| SegmentRef {
                label: &s.label,
                start_ns: s.start_ns,
                end_ns: s.end_ns,
            })
            .collect();
        let template: Vec<&str> = self.labels.iter().map(String::as_str).collect();
        let mapping = align_to_template(&template, &segs);
        let mut rows: Vec<(usize, i64)> = Vec::new();
        for (h, slot) in mapping.slots.iter().enumerate() {
            let (Some(si), Some(b0), Some(b1)) =
                (slot, self.boundaries_s.get(h), self.boundaries_s.get(h + 1))
            else {
                continue;
            };
            let Some(seg) = track.segments.get(*si) else {
                continue;
            };
            let (s0, s1) = (seg.start_ns, seg.end_ns);
            if *b1 <= *b0 {
                continue;
            }
            let last = h + 2 == self.boundaries_s.len();
            for (k, &t) in self.time_s.iter().enumerate() {
                if t >= *b0 && (t < *b1 || (last && t <= *b1)) {
                    let f = (t - b0) / (b1 - b0);
                    rows.push((k, s0 + ((s1 - s0) as f64 * f) as i64));
                }
            }
        }
        rows
    }
}

/// Problems building the generative model; each names the trial or surgeme.
#[derive(Debug, thiserror::Error)]
pub enum GenerativeError {
    #[error("no trials given: the generative model needs expert trials with a surgeme track")]
    NoTrials,
    #[error("the template is empty")]
    EmptyTemplate,
    #[error("trial {trial} has no manual surgeme track")]
    NoSurgemeTrack { trial: String },
    #[error(
        "trial {trial} has {got} channels, trial {first} has {expected}: use the same features"
    )]
    Channels {
        trial: String,
        first: String,
        expected: usize,
        got: usize,
    },
    #[error("no trial supplies any surgeme of the template ({template})")]
    NothingSupplied { template: String },
    #[error("invalid parameter {name}: {message}")]
    Param { name: &'static str, message: String },
    #[error(transparent)]
    Features(#[from] FeatureError),
    #[error("surgeme {position} ({label}): DTW: {source}")]
    Dtw {
        position: usize,
        label: String,
        source: DtwError,
    },
    #[error("surgeme {position} ({label}): GMM: {source}")]
    Gmm {
        position: usize,
        label: String,
        source: GmmError,
    },
    #[error("concatenating the surgeme models: {0}")]
    Concat(#[from] ConcatError),
    #[error("GMR of the trial model: {0}")]
    Gmr(#[from] GmrError),
    #[error("generative-model features of {trial}: {source}")]
    TrialFeatures {
        trial: String,
        source: Box<GenerativeError>,
    },
    #[error("cancelled")]
    Cancelled,
}

/// Pseudo-surgeme of the unlabelled frames before the first labelled segment
/// ([`GenTrial::with_unlabelled_ends`]).
pub const BEFORE_LABELS: &str = "(before the labels)";
/// Pseudo-surgeme of the unlabelled frames after the last labelled segment.
pub const AFTER_LABELS: &str = "(after the labels)";

/// One expert trial as the generative model sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct GenTrial {
    pub id: String,
    pub times_ns: Vec<i64>,
    /// Frames × spatial channels, physical units.
    pub data: Matrix,
    pub channels: Vec<String>,
    /// The manual surgeme segments (label, [start_ns, end_ns)), sorted by start.
    pub segments: Vec<(String, i64, i64)>,
}

impl GenTrial {
    /// Spatial features `groups` of a session and the segments of its manual surgeme track.
    pub fn from_session(
        session: &Session,
        annotation: &Annotation,
        groups: &GroupList,
    ) -> Result<GenTrial, GenerativeError> {
        let frames = extract(session, groups)?;
        let track = annotation
            .track(SURGEME_TRACK)
            .filter(|t| !t.read_only)
            .or(annotation.track_of_kind(TrackKind::Surgeme))
            .ok_or_else(|| GenerativeError::NoSurgemeTrack {
                trial: session.meta.id.clone(),
            })?;
        let mut segments: Vec<(String, i64, i64)> = track
            .segments
            .iter()
            .map(|s| (s.label.clone(), s.start_ns, s.end_ns))
            .collect();
        segments.sort_by_key(|s| s.1);
        Ok(GenTrial {
            id: session.meta.id.clone(),
            times_ns: frames.times_ns,
            data: frames.data,
            channels: frames.names,
            segments,
        })
    }

    /// The same trial with its unlabelled start and end as two more segments, [`BEFORE_LABELS`]
    /// (first frame → first labelled segment) and [`AFTER_LABELS`] (last labelled segment → last
    /// frame), each only when it holds at least 2 frames: a reproduction over
    /// `[BEFORE_LABELS, template…, AFTER_LABELS]` then covers the whole recording, as the skill
    /// HMMs see it (real recordings, too, start and end unlabelled: METHODS.md).
    pub fn with_unlabelled_ends(mut self) -> GenTrial {
        let (Some(&t0), Some(&t1)) = (self.times_ns.first(), self.times_ns.last()) else {
            return self;
        };
        let (Some(first), Some(last)) = (
            self.segments.iter().map(|s| s.1).min(),
            self.segments.iter().map(|s| s.2).max(),
        ) else {
            return self;
        };
        let frames = |a: i64, b: i64| {
            self.times_ns.partition_point(|&t| t < b) - self.times_ns.partition_point(|&t| t < a)
        };
        let before = (frames(t0, first) >= 2).then(|| (BEFORE_LABELS.to_string(), t0, first));
        // One past the last frame, so that `frames_in` includes it.
        let after = (frames(last, t1 + 1) >= 2).then(|| (AFTER_LABELS.to_string(), last, t1 + 1));
        if let Some(b) = before {
            self.segments.insert(0, b);
        }
        self.segments.extend(after);
        self
    }

    /// Sampling rate from the time stamps (0 when fewer than two frames).
    pub fn rate_hz(&self) -> f64 {
        let n = self.times_ns.len();
        if n > 1 && self.times_ns[n - 1] > self.times_ns[0] {
            (n - 1) as f64 / ((self.times_ns[n - 1] - self.times_ns[0]) as f64 * 1e-9)
        } else {
            0.0
        }
    }

    /// Frames with start_ns ≤ t < end_ns.
    fn frames_in(&self, start_ns: i64, end_ns: i64) -> Matrix {
        let a = self.times_ns.partition_point(|&t| t < start_ns);
        let b = self.times_ns.partition_point(|&t| t < end_ns).max(a);
        let d = self.data.cols();
        Matrix::new(b - a, d, self.data.as_slice()[a * d..b * d].to_vec()).expect("rows × d")
    }
}

/// Where EM starts for a surgeme's GMM over [τ, x].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GmmStart {
    /// k-means over the standardised [τ, x] frames (paper 000 §III-B: "an initial estimation,
    /// which is done through k-means clustering"). The files written before this option were
    /// fitted this way, hence the serde default.
    #[default]
    KMeans,
    /// K equal bins of the normalised time τ: component k starts as the frames with
    /// τ ∈ [k/K, (k+1)/K) (the time-based initialisation of Calinon's programming-by-
    /// demonstration toolbox, the paper's ref. [6]). k-means over [τ, x] groups frames by where
    /// a surgeon's hand was as much as by when, and EM stays near that start; time bins give
    /// components that follow the surgeme in time, which is what the regression on τ needs.
    TimeBins,
}

/// How many Gaussian components each surgeme's GMM gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Components {
    Fixed(usize),
    /// The lowest BIC over min..=max (§III-B leaves K open; BIC is the usual choice).
    Bic {
        min: usize,
        max: usize,
    },
}

/// Settings of the generative model. Defaults: DTW on, K by BIC over 2..=6, reg_covar 1e-3 (in
/// the surgeme's standardised units), 200 EM iterations, tol 1e-4, EM started from K time bins
/// (`GmmStart::TimeBins`; the paper's k-means start is `GmmStart::KMeans`), seed 0, output at the
/// trials' median rate, priors averaged (paper 000 §IV), instances not centred.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerativeParams {
    pub dtw: bool,
    /// Sakoe–Chiba radius of the alignment (None: unconstrained, as the paper).
    pub dtw_band: Option<usize>,
    pub components: Components,
    pub reg_covar: f64,
    pub max_iter: usize,
    pub tol: f64,
    pub n_init: usize,
    pub seed: u64,
    /// Rate of the reproduction's time axis; None = median rate of the trials.
    pub rate_hz: Option<f64>,
    pub weighting: PriorWeighting,
    /// Remove each aligned instance's own mean (its surgeon's workspace offset) before the GMM
    /// and add the spread of those offsets back to every component's spatial covariance (see
    /// `fit_surgeme`). False in files written before this option existed.
    #[serde(default)]
    pub centre_instances: bool,
    /// EM's start (`GmmStart`); k-means in files written before this option existed.
    #[serde(default)]
    pub start: GmmStart,
}

impl Default for GenerativeParams {
    fn default() -> Self {
        GenerativeParams {
            dtw: true,
            dtw_band: None,
            components: Components::Bic { min: 2, max: 6 },
            reg_covar: 1e-3,
            max_iter: 200,
            tol: 1e-4,
            n_init: 1,
            seed: 0,
            rate_hz: None,
            weighting: PriorWeighting::Average,
            // Off: it brings the GMR speed profile nearer the aligned average (README) but
            // changes no Table I label on seeds 1–5; on by choice (`centre_instances`).
            centre_instances: false,
            // Leave-one-instance-out over the 5 GMR experts of seeds 1–12 of the simulated
            // paper protocol (scripts/skill/skill_kcv.rs, BIC K over 2..=6): held-out
            // ln p(x | τ) per frame −951 against −1605 for the k-means start on seeds 4–12
            // (better in all 27 task-seeds), GMR-mean squared error lower in 35 of 36 task-seeds
            // on seeds 1–12. README.md, issue #5 section.
            start: GmmStart::TimeBins,
        }
    }
}

impl GenerativeParams {
    /// The same settings without DTW (the ablation of Table I).
    pub fn without_dtw(&self) -> Self {
        GenerativeParams {
            dtw: false,
            ..self.clone()
        }
    }

    fn check(&self) -> Result<(), GenerativeError> {
        let bad = |name, message: &str| {
            Err(GenerativeError::Param {
                name,
                message: message.to_string(),
            })
        };
        match self.components {
            Components::Fixed(0) => return bad("components", "K must be ≥ 1"),
            Components::Bic { min, max } if min == 0 || max < min => {
                return bad("components", "BIC range needs 1 ≤ min ≤ max");
            }
            _ => {}
        }
        if !self.reg_covar.is_finite() || self.reg_covar <= 0.0 {
            return bad("reg_covar", "must be finite and > 0");
        }
        if self.max_iter == 0 || self.n_init == 0 {
            return bad("max_iter / n_init", "must be ≥ 1");
        }
        if let Some(r) = self.rate_hz
            && (!r.is_finite() || r <= 0.0)
        {
            return bad("rate_hz", "must be finite and > 0");
        }
        Ok(())
    }

    /// The parameters a surgeme's fit depends on (not the output rate or the prior weighting).
    fn fit_key(&self) -> impl Serialize + '_ {
        (
            self.dtw,
            self.dtw_band,
            self.components,
            self.reg_covar,
            self.max_iter,
            self.tol,
            self.n_init,
            self.seed,
            self.centre_instances,
            self.start,
        )
    }
}

/// One template surgeme's model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SurgemeModel {
    /// Position in the template.
    pub position: usize,
    pub label: String,
    /// GMM over [τ ∈ [0, 1], spatial channels in physical units].
    pub gmm: GmmModel,
    /// (K, BIC) of every K tried (one entry for a fixed K).
    pub bic: Vec<(usize, f64)>,
    /// Median duration of the instances, seconds.
    pub duration_s: f64,
    /// The trials that supplied an instance, and the one of median duration (the DTW reference).
    pub trials: Vec<String>,
    pub reference: String,
    /// Mean DTW distance of the instances to the reference (0 without DTW).
    pub mean_dtw_distance: f64,
    pub fingerprint: Fingerprint,
}

/// How one trial mapped onto the template.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialMapping {
    pub trial: String,
    /// Template positions (and labels) this trial cannot supply; it is left out of those models.
    pub missing: Vec<(usize, String)>,
    /// Labels of the trial's segments that map to no template position.
    pub extra: Vec<String>,
    /// Template positions whose instance was too short (< 2 frames) to use.
    pub too_short: Vec<(usize, String)>,
}

/// What the template mapping left out.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MappingReport {
    pub trials: Vec<TrialMapping>,
    /// Template positions no trial supplies: left out of the reproduction.
    pub unsupplied: Vec<(usize, String)>,
}

impl MappingReport {
    /// One line per trial with something missing or extra, and the unsupplied surgemes.
    pub fn lines(&self) -> Vec<String> {
        let mut out = Vec::new();
        for t in &self.trials {
            let mut parts = Vec::new();
            if !t.missing.is_empty() {
                let m: Vec<String> = t.missing.iter().map(|(h, l)| format!("{l}@{h}")).collect();
                parts.push(format!("missing {}", m.join(" ")));
            }
            if !t.too_short.is_empty() {
                let m: Vec<String> = t
                    .too_short
                    .iter()
                    .map(|(h, l)| format!("{l}@{h}"))
                    .collect();
                parts.push(format!("too short {}", m.join(" ")));
            }
            if !t.extra.is_empty() {
                parts.push(format!("extra {}", t.extra.join(" ")));
            }
            if !parts.is_empty() {
                out.push(format!("{}: {}", t.trial, parts.join("; ")));
            }
        }
        if !self.unsupplied.is_empty() {
            let m: Vec<String> = self
                .unsupplied
                .iter()
                .map(|(h, l)| format!("{l}@{h}"))
                .collect();
            out.push(format!(
                "no trial supplies {} (left out of the reproduction)",
                m.join(" ")
            ));
        }
        out
    }
}

/// The fitted generative model of one task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerativeModel {
    pub params: GenerativeParams,
    pub template: Vec<String>,
    pub surgemes: Vec<SurgemeModel>,
    pub trial_model: TrialModel,
    pub reproduction: Reproduction,
    pub report: MappingReport,
    /// Standardisation of the spatial channels over all training frames (used to compare new
    /// trials with the reproduction, e.g. for boundary transfer).
    pub standardiser: Standardiser,
}

/// Instances of one template surgeme: per trial that supplies it, the trial id, its frames and
/// its duration.
#[derive(Debug, Clone, Default)]
pub struct Instances {
    pub trials: Vec<String>,
    pub data: Vec<Matrix>,
    pub durations_s: Vec<f64>,
}

/// Map every trial onto the template (sequence alignment, `template_align`); returns the
/// instances per template position and what each trial could not supply.
pub fn template_instances(
    trials: &[GenTrial],
    template: &[&str],
) -> (Vec<Instances>, MappingReport) {
    let mut per: Vec<Instances> = vec![Instances::default(); template.len()];
    let mut report = MappingReport::default();
    for t in trials {
        let refs: Vec<SegmentRef<'_>> = t
            .segments
            .iter()
            .map(|(l, a, b)| SegmentRef {
                label: l,
                start_ns: *a,
                end_ns: *b,
            })
            .collect();
        let m = align_to_template(template, &refs);
        let mut too_short = Vec::new();
        for (h, slot) in m.slots.iter().enumerate() {
            let Some(k) = slot else { continue };
            let (_, a, b) = &t.segments[*k];
            let x = t.frames_in(*a, *b);
            if x.rows() < 2 {
                too_short.push((h, template[h].to_string()));
                continue;
            }
            per[h].trials.push(t.id.clone());
            per[h].data.push(x);
            per[h].durations_s.push((*b - *a) as f64 * 1e-9);
        }
        report.trials.push(TrialMapping {
            trial: t.id.clone(),
            missing: m
                .missing()
                .into_iter()
                .map(|h| (h, template[h].to_string()))
                .collect(),
            extra: m.extra.iter().map(|&k| t.segments[k].0.clone()).collect(),
            too_short,
        });
    }
    for (h, inst) in per.iter().enumerate() {
        if inst.data.is_empty() {
            report.unsupplied.push((h, template[h].to_string()));
        }
    }
    (per, report)
}

/// Linear interpolation of `x` onto `n` frames spanning the same normalised time [0, 1].
pub fn resample_linear(x: &Matrix, n: usize) -> Matrix {
    let (m, d) = (x.rows(), x.cols());
    let mut out = Matrix::zeros(n, d);
    if m == 0 || n == 0 {
        return out;
    }
    for i in 0..n {
        let pos = if n > 1 {
            i as f64 * (m - 1) as f64 / (n - 1) as f64
        } else {
            0.0
        };
        let j = (pos.floor() as usize).min(m - 1);
        let j1 = (j + 1).min(m - 1);
        let w = pos - j as f64;
        for c in 0..d {
            out.set(i, c, x.get(j, c) * (1.0 - w) + x.get(j1, c) * w);
        }
    }
    out
}

fn fingerprint_surgeme(params: &GenerativeParams, label: &str, inst: &Instances) -> Fingerprint {
    let mut f = Fingerprinter::new("surgeme_gmm");
    f.json(&params.fit_key()).str(label);
    for (id, x) in inst.trials.iter().zip(&inst.data) {
        f.str(id).u64(x.rows() as u64).u64(x.cols() as u64);
        f.f64s(x.as_slice());
    }
    f.f64s(&inst.durations_s);
    f.finish()
}

/// The GMM's data of one surgeme (paper 000 §III-B): every frame i of every aligned instance
/// (each `n_ref` frames after DTW or linear normalisation) as a row [τ, x], τ = i / (n_ref − 1).
pub fn time_space_rows(aligned: &[Matrix], n_ref: usize) -> Matrix {
    let d = aligned.first().map_or(0, Matrix::cols);
    let mut rows = Vec::with_capacity(aligned.len() * n_ref * (d + 1));
    for w in aligned {
        for i in 0..w.rows() {
            rows.push(i as f64 / (n_ref - 1).max(1) as f64);
            rows.extend_from_slice(w.row(i));
        }
    }
    Matrix::new(rows.len() / (d + 1), d + 1, rows).expect("rows × (1 + d)")
}

/// Hard responsibilities of K equal bins of the time column (column 0, τ ∈ [0, 1]):
/// rₙₖ = 1 for k = min(⌊τₙ·K⌋, K − 1) (`GmmStart::TimeBins`). None when a bin holds no frame
/// (a surgeme of fewer frames than K + 1), where the caller falls back to k-means.
fn time_bins(x: &Matrix, k: usize) -> Option<Matrix> {
    let mut r = Matrix::zeros(x.rows(), k);
    let mut filled = vec![false; k];
    for i in 0..x.rows() {
        let b = ((x.get(i, 0).clamp(0.0, 1.0) * k as f64).floor() as usize).min(k - 1);
        r.set(i, b, 1.0);
        filled[b] = true;
    }
    filled.iter().all(|&f| f).then_some(r)
}

/// Fit one surgeme's GMM (steps 2 and 3 of the module docs).
fn fit_surgeme(
    params: &GenerativeParams,
    position: usize,
    label: &str,
    inst: &Instances,
    fingerprint: Fingerprint,
    on_progress: OnProgress<'_>,
) -> Result<SurgemeModel, GenerativeError> {
    let st = Standardiser::fit(inst.data.iter());
    let z: Vec<Matrix> = inst.data.iter().map(|x| st.transform(x)).collect();
    let lengths: Vec<usize> = z.iter().map(Matrix::rows).collect();
    let reference = median_length_index(&lengths).expect("at least one instance");
    let n_ref = lengths[reference];
    let (aligned, mean_dist) = if params.dtw {
        let dtw = Dtw {
            band: params.dtw_band,
            ..Dtw::default()
        };
        let al = align_to_median(&z, &dtw).map_err(|source| GenerativeError::Dtw {
            position,
            label: label.to_string(),
            source,
        })?;
        let mean = al.distances.iter().sum::<f64>() / al.distances.len() as f64;
        (al.warped, mean)
    } else {
        (z.iter().map(|x| resample_linear(x, n_ref)).collect(), 0.0)
    };
    let d = st.dims();
    // Per-instance centring: with x_i(τ) = o_i + m(τ) + ε (o_i the surgeon's workspace offset), a
    // GMM over [τ, x] of the raw instances partly clusters by who rather than when, and the GMR
    // mean then drifts between surgeons' offsets as the τ-responsibilities change — speed where
    // every demonstration holds still (README: median GMR speed 3–4 mm/s against 0.2–0.8 mm/s
    // for the aligned average). Fit on x_i − o_i + ō instead, and add Σ_o = cov(o_i) to every
    // component's spatial block: the GMR mean keeps ō, the covariance keeps the offset spread
    // (Σ_o does not depend on τ, so the regression slopes Σ_xτ Σ_ττ⁻¹ are unchanged).
    let (aligned, offset_cov) = if params.centre_instances && aligned.len() > 1 {
        let offsets: Vec<Vec<f64>> = aligned
            .iter()
            .map(|w| {
                let mut o = vec![0.0; d];
                for r in w.iter_rows() {
                    o.iter_mut().zip(r).for_each(|(a, v)| *a += v);
                }
                o.iter_mut().for_each(|a| *a /= w.rows().max(1) as f64);
                o
            })
            .collect();
        let n_inst = offsets.len() as f64;
        let mean_o: Vec<f64> = (0..d)
            .map(|c| offsets.iter().map(|o| o[c]).sum::<f64>() / n_inst)
            .collect();
        let mut cov = Matrix::zeros(d, d);
        for o in &offsets {
            for i in 0..d {
                for j in 0..d {
                    let v = cov.get(i, j) + (o[i] - mean_o[i]) * (o[j] - mean_o[j]) / n_inst;
                    cov.set(i, j, v);
                }
            }
        }
        let centred: Vec<Matrix> = aligned
            .iter()
            .zip(&offsets)
            .map(|(w, o)| {
                let mut m = w.clone();
                for i in 0..m.rows() {
                    for (c, v) in m.row_mut(i).iter_mut().enumerate() {
                        *v += mean_o[c] - o[c];
                    }
                }
                m
            })
            .collect();
        (centred, Some(cov))
    } else {
        (aligned, None)
    };
    let x = time_space_rows(&aligned, n_ref);
    let ks: Vec<usize> = match params.components {
        Components::Fixed(k) => vec![k],
        Components::Bic { min, max } => (min..=max).collect(),
    };
    let gmm_err = |source| GenerativeError::Gmm {
        position,
        label: label.to_string(),
        source,
    };
    // A K larger than the frames allow is skipped (unless it is the only choice).
    let fit_ks: Vec<usize> = ks
        .iter()
        .copied()
        .filter(|&k| k <= x.rows() || ks.len() == 1)
        .collect();
    // The K candidates are independent fits (each from its own time-bin start, seeded): fitted in
    // parallel (rayon, nested in the EM's own chunk parallelism; one K is too small a fit to keep
    // both cores busy, measured in docs/benchmarks.md), then compared in K order, so the BIC choice
    // is the one the sequential loop made. The fits on this thread report progress and see a
    // cancel; the others stop at their next EM iteration once this thread has seen one.
    let stop = AtomicBool::new(false);
    let next = AtomicUsize::new(0);
    let slots: Vec<Mutex<Option<Result<GmmModel, GmmError>>>> =
        fit_ks.iter().map(|_| Mutex::new(None)).collect();
    let fit_k = |k: usize, pass: OnProgress<'_>| -> Result<GmmModel, GmmError> {
        let mut gm = GaussianMixture::new(k)
            .reg_covar(params.reg_covar)
            .max_iter(params.max_iter)
            .tol(params.tol)
            .n_init(params.n_init)
            .seed(params.seed);
        if params.start == GmmStart::TimeBins
            && let Some(r) = time_bins(&x, k)
        {
            gm = gm.init(GmmInit::Responsibilities(r));
        }
        gm.fit(&x, pass)
    };
    let take = || {
        let i = next.fetch_add(1, Ordering::Relaxed);
        (i < fit_ks.len()).then_some(i)
    };
    let stopped = || stop.load(Ordering::Relaxed);
    rayon::in_place_scope(|s| {
        for _ in 1..fit_ks.len().min(rayon::current_num_threads()) {
            s.spawn(|_| {
                while let Some(i) = take() {
                    let mut pass = |_: Progress| {
                        if stopped() {
                            ControlFlow::Break(())
                        } else {
                            ControlFlow::Continue(())
                        }
                    };
                    let r = fit_k(fit_ks[i], &mut pass);
                    *slots[i].lock().expect("not poisoned") = Some(r);
                }
            });
        }
        while let Some(i) = take() {
            let mut pass = |p: Progress| {
                if on_progress(p).is_break() {
                    stop.store(true, Ordering::Relaxed);
                }
                if stopped() {
                    ControlFlow::Break(())
                } else {
                    ControlFlow::Continue(())
                }
            };
            let r = fit_k(fit_ks[i], &mut pass);
            *slots[i].lock().expect("not poisoned") = Some(r);
        }
    });
    if stopped() {
        return Err(GenerativeError::Cancelled);
    }
    let mut best: Option<(GmmModel, f64)> = None;
    let mut bic = Vec::new();
    for (slot, &k) in slots.into_iter().zip(&fit_ks) {
        let model = slot
            .into_inner()
            .expect("not poisoned")
            .expect("every K was fitted")
            .map_err(gmm_err)?;
        let b = model.bic(&x).map_err(gmm_err)?;
        bic.push((k, b));
        if best.as_ref().is_none_or(|(_, bb)| b < *bb) {
            best = Some((model, b));
        }
    }
    let (model, _) = best.ok_or(GenerativeError::Param {
        name: "components",
        message: format!("no K in {ks:?} fits {} frames", x.rows()),
    })?;
    // Back to physical units: x = m + s ⊙ z on the spatial dims, time unchanged.
    let mut scale = vec![1.0];
    scale.extend_from_slice(&st.std);
    let mut shift = vec![0.0];
    shift.extend_from_slice(&st.mean);
    let k = model.n_components();
    let mut means = model.means().clone();
    for c in 0..k {
        for (j, v) in means.row_mut(c).iter_mut().enumerate() {
            *v = shift[j] + scale[j] * *v;
        }
    }
    let covs: Vec<Matrix> = model
        .covariances()
        .iter()
        .map(|c| {
            let mut o = c.clone();
            for i in 0..d + 1 {
                for j in 0..d + 1 {
                    let off = match (&offset_cov, i, j) {
                        (Some(oc), 1.., 1..) => oc.get(i - 1, j - 1),
                        _ => 0.0,
                    };
                    o.set(i, j, (scale[i] * scale[j]) * (c.get(i, j) + off));
                }
            }
            o
        })
        .collect();
    let gmm = GmmModel::from_params(model.weights().to_vec(), means, covs).map_err(gmm_err)?;
    let duration_s = crate::core::concat::median(&inst.durations_s).unwrap_or(1.0);
    Ok(SurgemeModel {
        position,
        label: label.to_string(),
        gmm,
        bic,
        duration_s,
        trials: inst.trials.clone(),
        reference: inst.trials[reference].clone(),
        mean_dtw_distance: mean_dist,
        fingerprint,
    })
}

/// Fit the generative model of one task from expert trials (see the module docs).
///
/// `template` is the labels in order (for the paper's model `Template::sequence()`; with
/// `full_sequence()` the lead-in and lead-out are modelled too). `cache` (optional) supplies and
/// keeps per-surgeme models. Progress: phase "surgeme" with step h of N for each template
/// surgeme, then the GMM's "gmm em" iterations with their mean log-likelihood.
pub fn fit_generative(
    trials: &[GenTrial],
    template: &[&str],
    params: &GenerativeParams,
    mut cache: Option<&mut ModelCache<SurgemeModel>>,
    on_progress: OnProgress<'_>,
) -> Result<GenerativeModel, GenerativeError> {
    params.check()?;
    let first = trials.first().ok_or(GenerativeError::NoTrials)?;
    if template.is_empty() {
        return Err(GenerativeError::EmptyTemplate);
    }
    for t in trials {
        if t.data.cols() != first.data.cols() {
            return Err(GenerativeError::Channels {
                trial: t.id.clone(),
                first: first.id.clone(),
                expected: first.data.cols(),
                got: t.data.cols(),
            });
        }
    }
    let (instances, report) = template_instances(trials, template);
    let n = template.len();
    let mut surgemes = Vec::new();
    for (h, inst) in instances.iter().enumerate() {
        if on_progress(Progress {
            phase: "surgeme",
            step: h + 1,
            total: Some(n),
            value: None,
        })
        .is_break()
        {
            return Err(GenerativeError::Cancelled);
        }
        if inst.data.is_empty() {
            continue;
        }
        let fp = fingerprint_surgeme(params, template[h], inst);
        let mut fit = || fit_surgeme(params, h, template[h], inst, fp.clone(), &mut *on_progress);
        let model = match cache.as_deref_mut() {
            Some(c) => {
                let mut m = (*c.get_or_fit(&fp, fit)?).clone();
                // The same data at another template position is the same model.
                m.position = h;
                m
            }
            None => fit()?,
        };
        surgemes.push(model);
    }
    if surgemes.is_empty() {
        return Err(GenerativeError::NothingSupplied {
            template: template.join(" "),
        });
    }
    let pieces: Vec<SurgemePiece<'_>> = surgemes
        .iter()
        .map(|s| SurgemePiece::normalised(&s.gmm, s.duration_s))
        .collect();
    let trial_model = concatenate(&pieces, 0, params.weighting)?;
    let rate = params.rate_hz.unwrap_or_else(|| {
        let rates: Vec<f64> = trials
            .iter()
            .map(GenTrial::rate_hz)
            .filter(|r| *r > 0.0)
            .collect();
        crate::core::concat::median(&rates).unwrap_or(30.0)
    });
    let total = trial_model.total_duration();
    let n_t = (total * rate).floor() as usize + 1;
    let time_s: Vec<f64> = (0..n_t).map(|i| (i as f64 / rate).min(total)).collect();
    let q = Matrix::new(n_t, 1, time_s.clone()).expect("n × 1");
    let pred = Gmr::on_time(&trial_model.model)?.predict(&q)?;
    let d = first.data.cols();
    let mut std = Matrix::zeros(n_t, d);
    for i in 0..n_t {
        std.row_mut(i).copy_from_slice(&pred.std_devs(i));
    }
    let mut boundaries_s = trial_model.offsets.clone();
    boundaries_s.push(total);
    let reproduction = Reproduction {
        channels: first.channels.clone(),
        time_s,
        mean: pred.means,
        std,
        boundaries_s,
        labels: surgemes.iter().map(|s| s.label.clone()).collect(),
        dtw: params.dtw,
    };
    Ok(GenerativeModel {
        params: params.clone(),
        template: template.iter().map(|s| s.to_string()).collect(),
        surgemes,
        trial_model,
        reproduction,
        report,
        standardiser: Standardiser::fit(trials.iter().map(|t| &t.data)),
    })
}

impl GenerativeModel {
    /// Segmentation by boundary transfer (issue #5 part 5): DTW-align a new trial's frames (the
    /// model's channels, physical units) to the reproduction's mean, both standardised with the
    /// training frames' statistics, and give each trial frame the surgeme of the reference frame
    /// it is matched to (the first one, when the path matches several). Returns, per frame, the
    /// index into `reproduction.labels`.
    pub fn transfer_labels(&self, data: &Matrix) -> Result<Vec<usize>, GenerativeError> {
        let r = &self.reproduction;
        if data.cols() != r.channels.len() {
            return Err(GenerativeError::Channels {
                trial: "the trial to segment".to_string(),
                first: "the model".to_string(),
                expected: r.channels.len(),
                got: data.cols(),
            });
        }
        if data.rows() == 0 {
            return Ok(Vec::new());
        }
        let reference = self.standardiser.transform(&r.mean);
        let x = self.standardiser.transform(data);
        let dtw = Dtw {
            band: self.params.dtw_band,
            ..Dtw::default()
        };
        let al = dtw
            .align(&reference, &x)
            .map_err(|source| GenerativeError::Dtw {
                position: 0,
                label: "whole trial".to_string(),
                source,
            })?;
        let b = &r.boundaries_s;
        let ref_label: Vec<usize> = r
            .time_s
            .iter()
            .map(|&t| {
                let h = b.partition_point(|&x| x <= t);
                h.saturating_sub(1).min(r.labels.len() - 1)
            })
            .collect();
        let mut out = vec![usize::MAX; data.rows()];
        for &(i, j) in &al.path {
            if out[j] == usize::MAX {
                out[j] = ref_label[i];
            }
        }
        Ok(out)
    }
}

/// Default spatial features of the generative model (both PSM tool tips and jaws).
pub fn default_groups() -> GroupList {
    gmr_groups()
}

/// A progress callback that never cancels (for tests and simple callers).
pub fn quiet(_: Progress) -> ControlFlow<()> {
    ControlFlow::Continue(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reproductions_task_span_leaves_out_the_unlabelled_ends() {
        // Rows every 0.5 s over 0 … 21 s.
        let r = |labels: &[&str], b: &[f64]| Reproduction {
            channels: vec!["x".into()],
            time_s: (0..42).map(|i| i as f64 * 0.5).collect(),
            mean: Matrix::zeros(42, 1),
            std: Matrix::zeros(42, 1),
            boundaries_s: b.to_vec(),
            labels: labels.iter().map(|s| s.to_string()).collect(),
            dtw: true,
        };
        let whole = r(
            &[BEFORE_LABELS, "G1", "G12", AFTER_LABELS],
            &[0.0, 2.5, 4.0, 9.5, 21.0],
        );
        assert!((whole.task_span_s() - 7.0).abs() < 1e-12);
        let labelled = r(&["G1", "G12"], &[0.0, 1.5, 7.0]);
        assert!((labelled.task_span_s() - 7.0).abs() < 1e-12);
        // The task's rows: t in [2.5, 9.5) s, i.e. rows 5 … 18; all rows without the ends, and
        // all rows when nothing but the unlabelled ends is left.
        assert_eq!(whole.task_rows(), 5..19);
        assert_eq!(labelled.task_rows(), 0..14);
        assert_eq!(r(&["G1"], &[0.0, 21.0]).task_rows(), 0..42);
        assert_eq!(r(&[BEFORE_LABELS], &[0.0, 21.0]).task_rows(), 0..42);
    }

    #[test]
    fn resample_linear_keeps_the_ends_and_interpolates() {
        let x = Matrix::from_rows(&[[0.0], [1.0], [4.0]]).expect("rows");
        let r = resample_linear(&x, 5);
        let v: Vec<f64> = (0..5).map(|i| r.get(i, 0)).collect();
        assert_eq!(v, [0.0, 0.5, 1.0, 2.5, 4.0]);
    }

    #[test]
    fn time_bins_split_tau_into_equal_bins_and_refuse_an_empty_one() {
        // τ = 0, 0.2, …, 1 (6 frames) into K = 3 bins [0, ⅓), [⅓, ⅔), [⅔, 1].
        let x =
            Matrix::new(6, 2, (0..6).flat_map(|i| [i as f64 / 5.0, 7.0]).collect()).expect("rows");
        let r = time_bins(&x, 3).expect("every bin has a frame");
        let bins: Vec<usize> = (0..6)
            .map(|i| (0..3).find(|&k| r.get(i, k) == 1.0).expect("one bin"))
            .collect();
        assert_eq!(bins, [0, 0, 1, 1, 2, 2]);
        assert!((0..6).all(|i| r.row(i).iter().sum::<f64>() == 1.0));
        // 3 frames into 4 bins leaves one empty: no time-binned start (k-means instead).
        let short = Matrix::new(3, 1, vec![0.0, 0.5, 1.0]).expect("rows");
        assert!(time_bins(&short, 4).is_none());
    }
}
