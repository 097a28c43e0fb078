//! Skill classification (paper 000 §III-D): sliding-window FFT symbols, one categorical HMM per
//! skill level trained by Baum-Welch, a trial (or a GMR reproduction) classified by the maximum
//! forward log-likelihood ln P(O | λ_level).
//!
//! METHODS.md warns that the paper's recipe — spectra of the kinematic channels themselves — is
//! smoothness-sensitive: a smooth GMR reproduction has almost no high-frequency energy and reads
//! like whichever level moves most smoothly, not like an expert. So the input channels are a
//! parameter ([`SkillFeatures`]):
//! * [`SkillFeatures::Channels`] — the paper's: the spatial channels (tool-tip positions, jaw
//!   angles) as they are;
//! * [`SkillFeatures::Speeds`] — the speed profile: per arm the tool-tip speed ‖Δp‖·rate and the
//!   jaw's angular speed |Δθ|·rate (a motion's rhythm: pauses, corrective sub-movements, the
//!   number of speed peaks per gesture), computed from the same channels so a reproduction is
//!   transformed exactly like a trial;
//! * [`SkillFeatures::Displacements`] — the same per arm, but of the net displacement over a
//!   span of about a second each side, ‖p(t + h) − p(t − h)‖ / 2h: how fast the surgeon gets
//!   from one place to the next, without the jitter and corrective submovements inside a reach.
//!   A displacement is linear in the trajectory, so the mean of time-aligned demonstrations (a
//!   GMR reproduction) has the mean of their displacements; path length (the frame-to-frame
//!   speed) is not, and the average of misaligned wiggles is shorter than any of them.
//!
//! and the spectra can be L2-normalised per window (`SpectralConfig::normalize_spectra`: shape,
//! not amplitude) and log-compressed, or — variant `tempo` — reduced to each window's mean speed
//! (how fast the surgeon works, which a GMR reproduction keeps, as opposed to the speed
//! fluctuations that averaging removes); the default, variant `displacement`, is `tempo` of the
//! displacement rates over ±1 s. What each choice does is measured by
//! leave-one-user-out evaluation ([`leave_one_user_out`]) and reported in README.md, not assumed.

use serde::{Deserialize, Serialize};

use crate::core::hmm::{BaumWelch, CategoricalHmm, HmmError};
use crate::core::linalg::Matrix;
use crate::core::progress::{OnProgress, Progress};
use crate::core::spectral::{Magnitude, SpectralConfig, SpectralError, SpectralSymbols};
use crate::pipeline::generative::Reproduction;
use crate::session::Skill;

/// Problems fitting or applying the skill classifier.
#[derive(Debug, thiserror::Error)]
pub enum SkillError {
    #[error("no labelled trials for the skill HMMs")]
    NoTrials,
    #[error("trial {trial} has {got} channels, expected {expected}")]
    Channels {
        trial: String,
        expected: usize,
        got: usize,
    },
    #[error("trial {trial}: {source}")]
    Spectral {
        trial: String,
        source: SpectralError,
    },
    #[error("symbol codebook: {0}")]
    Codebook(SpectralError),
    #[error("{level} HMM: {source}")]
    Hmm { level: Skill, source: HmmError },
    #[error("scoring {trial}: {source}")]
    Score { trial: String, source: HmmError },
    #[error("leave-one-user-out needs the surgeon of every trial; {0} has none")]
    NoSurgeon(String),
    #[error("{trial}: a duration of {seconds} s has no log-normal density")]
    Duration { trial: String, seconds: f64 },
    #[error("cancelled")]
    Cancelled,
}

/// Which signals the spectra are taken of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SkillFeatures {
    /// The spatial channels themselves (paper 000 §III-D).
    Channels,
    /// Tool-tip speed and jaw angular speed per arm (see the module docs).
    Speeds,
    /// Net displacement rates per arm: ‖p(t + h) − p(t − h)‖ / 2h of each tool tip and
    /// |θ(t + h) − θ(t − h)| / 2h of each jaw, with h = `half_span_ms` (at least one frame;
    /// one frame is [`SkillFeatures::Speeds`]).
    Displacements { half_span_ms: u32 },
}

/// Settings of the skill classifier.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkillParams {
    pub features: SkillFeatures,
    pub spectral: SpectralConfig,
    pub n_states: usize,
    pub n_iter: usize,
    pub seed: u64,
    /// Dirichlet pseudocount added to every expected emission count in each M step (additive
    /// smoothing, hmmlearn's `emissionprob_prior − 1`): with 5 trials per level a symbol one
    /// level never emitted would otherwise cost ln(1e-6) per window. 0 in files written before.
    #[serde(default)]
    pub emission_pseudocount: f64,
    /// Random starts of Baum-Welch per level; the best training log-likelihood is kept. 1 in
    /// files written before.
    #[serde(default = "one")]
    pub n_init: usize,
    /// HMMs per level, each from its own random start (seeds `seed + 1000·m`), whose
    /// likelihoods are averaged: ln P(O | level) = ln((1/M) Σₘ P(O | λₘ)), by log-sum-exp
    /// (model averaging over Baum-Welch's local maxima; with 5 training trials per level one
    /// start's local maximum decides many labels). 1 in files written before; see
    /// [`SkillParams::variant`] for the default.
    #[serde(default = "one")]
    pub n_models: usize,
    /// Whether the time to completion enters the likelihood beside the symbols (see
    /// [`DurationTerm`]). `None` in files written before.
    #[serde(default)]
    pub duration: DurationTerm,
}

/// A length model beside the HMMs.
///
/// The forward probability P(O₁…O_T | λ) of an HMM without an end state is a distribution over
/// sequences *of a given length T*: it says nothing about T itself, so two levels whose symbols
/// look alike tie even when one of them never produces a recording that short. Time to
/// completion is the most robust skill cue reported for real trainees (METHODS.md names
/// durations; Reiley et al. 2011: novices take about twice as long), so the classifier can
/// model the pair: ln P(O, T | level) = ln P(O | λ_level, T) + ln p(T | level), with T the
/// time to completion in seconds: the span of the trial's surgeme annotation where it has one
/// ([`SkillTrial::task_s`]; for a reproduction its surgemes without the unlabelled ends), else
/// the recording's length. A recording runs on before and after the task for as long as whoever
/// started and stopped it liked (METHODS.md: up to 951 frames after the last label), which is not
/// the surgeon's time; on the simulated paper protocol, seeds 1–40, the span lifts LOUO accuracy
/// from 88.2 to 88.8 % and the smallest knot-tying DTW-GMR margin from 5.6 to 6.8 nats
/// (README.md, issue #5).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DurationTerm {
    /// Symbols only (paper 000 §III-D).
    #[default]
    None,
    /// ln T ~ N(μ_level, σ²) with one σ pooled over the levels (see [`DurationModel`]).
    LogNormal,
}

/// Per-level log-normal durations, ln T ~ N(μ_l, σ²).
///
/// μ_l is the mean of ln T over level l's training trials; σ² is pooled over the levels,
/// Σ_l Σ_{s∈l} (ln T_s − μ_l)² / (N − L) (the within-class variance of linear discriminant
/// analysis: with 5 trials per level a per-level variance would be too noisy to compare), and
/// floored at [`DurationModel::MIN_SD`]². Then
/// ln p(T | l) = −ln T − ln σ − ½ ln 2π − (ln T − μ_l)² / (2σ²).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DurationModel {
    /// μ_l per level, in the order of [`SkillClassifier::levels`].
    pub mean_ln_s: Vec<f64>,
    pub sd_ln: f64,
}

impl DurationModel {
    /// Floor of σ: 10 % trial-to-trial duration spread, less than any surgeon repeats a task with.
    pub const MIN_SD: f64 = 0.1;

    /// Fit from (level index, duration in seconds) pairs; `None` without a positive, finite
    /// duration in every level.
    pub fn fit(n_levels: usize, durations: &[(usize, f64)]) -> Option<DurationModel> {
        let mut sum = vec![0.0; n_levels];
        let mut n = vec![0usize; n_levels];
        for &(l, t) in durations {
            if !(t > 0.0 && t.is_finite()) || l >= n_levels {
                return None;
            }
            sum[l] += t.ln();
            n[l] += 1;
        }
        if n.contains(&0) {
            return None;
        }
        let mean_ln_s: Vec<f64> = sum.iter().zip(&n).map(|(s, &k)| s / k as f64).collect();
        let ss: f64 = durations
            .iter()
            .map(|&(l, t)| (t.ln() - mean_ln_s[l]).powi(2))
            .sum();
        let dof = durations.len().saturating_sub(n_levels);
        let var = if dof > 0 { ss / dof as f64 } else { 0.0 };
        Some(DurationModel {
            mean_ln_s,
            sd_ln: var.sqrt().max(Self::MIN_SD),
        })
    }

    /// ln p(T | level) for a duration of `t_s` seconds; `None` if `t_s` is not positive.
    pub fn log_density(&self, level: usize, t_s: f64) -> Option<f64> {
        if !(t_s > 0.0 && t_s.is_finite()) {
            return None;
        }
        let z = (t_s.ln() - self.mean_ln_s.get(level)?) / self.sd_ln;
        Some(-t_s.ln() - self.sd_ln.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln() - 0.5 * z * z)
    }
}

/// Duration of `frames` frames at `rate_hz`, in seconds (frames / rate).
fn duration_s(frames: usize, rate_hz: f64) -> f64 {
    frames as f64 / rate_hz
}

fn one() -> usize {
    1
}

impl SkillParams {
    /// The paper's recipe as closely as it is described: spectra of the spatial channels,
    /// linear magnitudes, 16 symbols, 5 hidden states.
    pub fn paper() -> Self {
        SkillParams {
            features: SkillFeatures::Channels,
            spectral: SpectralConfig::default(),
            n_states: 5,
            n_iter: 30,
            seed: 0,
            emission_pseudocount: 0.0,
            n_init: 1,
            n_models: 1,
            duration: DurationTerm::None,
        }
    }

    /// Speed profiles with normalised log spectra (variant `speeds_normalised_log`).
    pub fn speed_profile() -> Self {
        let mut spectral = SpectralConfig {
            normalize_spectra: true,
            magnitude: Magnitude::Log { floor: 1e-3 },
            ..SpectralConfig::default()
        };
        spectral.n_bins = Some(9);
        SkillParams {
            features: SkillFeatures::Speeds,
            spectral,
            ..Self::paper()
        }
    }

    /// Named variants measured in README.md.
    pub fn variant(name: &str) -> Option<Self> {
        let mut p = match name {
            "paper" => Self::paper(),
            "paper_normalised" => {
                let mut p = Self::paper();
                p.spectral.normalize_spectra = true;
                p
            }
            "speeds" => {
                let mut p = Self::paper();
                p.features = SkillFeatures::Speeds;
                p
            }
            "speeds_normalised_log" => Self::speed_profile(),
            // Only the bins below ~4 Hz (window 32 at 30 Hz: bins 0…4 = 0–3.75 Hz): the motion
            // itself, not the tremor / sensor-noise band a smooth reproduction lacks.
            "speeds_lowband" => {
                let mut p = Self::paper();
                p.features = SkillFeatures::Speeds;
                p.spectral.n_bins = Some(5);
                p
            }
            "speeds_lowband_log" => {
                let mut p = Self::paper();
                p.features = SkillFeatures::Speeds;
                p.spectral.n_bins = Some(5);
                p.spectral.magnitude = Magnitude::Log { floor: 1e-3 };
                p
            }
            // Tempo: per window only the Hann-weighted mean speed of each signal (no detrending,
            // bin 0 alone: X₀ = Σₙ w[n] vₙ = (N/2)·v̄ for the periodic Hann window), log-compressed
            // because tempo differences between levels are ratios. An average of aligned
            // demonstrations (a GMR mean) keeps a window's mean speed but not its fluctuations
            // (README: speed p99 −25 %, median speed ×10 on the simulated protocol), so this is
            // the part of the speed profile a reproduction can be judged on. Floor 0.08 = 16 ×
            // 5 mm/s: slower than a resting hand's drift counts as still rather than being
            // stretched by the logarithm. Symbols, states and pseudocount by LOUO accuracy.
            "tempo" => {
                let mut p = Self::paper();
                p.features = SkillFeatures::Speeds;
                p.spectral.detrend = false;
                p.spectral.n_bins = Some(1);
                p.spectral.magnitude = Magnitude::Log { floor: 0.08 };
                p.spectral.n_symbols = 16;
                p.n_states = 3;
                p.emission_pseudocount = 1.0;
                // Leave-one-user-out accuracy over the simulated paper protocol, seeds 1–20
                // (1200 trial classifications): one HMM 56.9–77.8 % by its start seed (77.7 % at
                // 0); M = 10 79.4–80.7 % by base seed (80.4 % at 0). README.md, issue #5 section.
                p.n_models = 10;
                p.duration = DurationTerm::LogNormal;
                p
            }
            // `tempo` of the net displacement over ±1 s instead of the frame-to-frame speed
            // (SkillFeatures::Displacements: what a reach achieves, not the path it wiggles
            // along). The span was compared on the simulated paper protocol, seeds 1–40 (2400
            // leave-one-user-out classifications, README.md, issue #5): half-spans of 1 frame
            // (= tempo) 83.8 %, 4 frames 84.5 %, 8 84.5 %, 16 86.3 %, 32 88.0 %, 64 88.2 % —
            // a plateau from about one second, the length of one reach; 1 s is taken.
            "displacement" | "default" => {
                let mut p = Self::variant("tempo")?;
                p.features = SkillFeatures::Displacements { half_span_ms: 1000 };
                p
            }
            _ => return None,
        };
        p.seed = 0;
        Some(p)
    }

    pub const VARIANTS: [&'static str; 8] = [
        "paper",
        "paper_normalised",
        "speeds",
        "speeds_normalised_log",
        "speeds_lowband",
        "speeds_lowband_log",
        "tempo",
        "displacement",
    ];
}

impl Default for SkillParams {
    /// `displacement`: features an average of demonstrations preserves (see
    /// [`SkillParams::variant`]), symbols / states / pseudocount of `tempo` by leave-one-user-out
    /// accuracy on the simulated paper protocol, seeds 1–5, the ensemble size over seeds 1–20,
    /// the displacement span over seeds 1–40 (README.md, issue #5 section).
    fn default() -> Self {
        Self::variant("default").expect("a known variant")
    }
}

/// A trial with a known skill level.
#[derive(Debug, Clone, PartialEq)]
pub struct SkillTrial {
    pub id: String,
    pub surgeon: Option<String>,
    pub skill: Skill,
    /// Frames × spatial channels (the generative model's channels), physical units.
    pub data: Matrix,
    pub rate_hz: f64,
    /// Time to completion in seconds: the surgeme annotation's span (first label's start to the
    /// last label's end), where the trial has one; the duration term uses it instead of the
    /// recording's length (see [`SkillTrial::duration_s`]).
    pub task_s: Option<f64>,
}

impl SkillTrial {
    /// The T of the duration term: the task's span if known, else the recording's length.
    pub fn duration_s(&self) -> f64 {
        self.task_s
            .unwrap_or_else(|| duration_s(self.data.rows(), self.rate_hz))
    }
}

/// Columns of position triplets (…position.x/y/z of one topic) and of the other channels.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChannelLayout {
    pub triplets: Vec<[usize; 3]>,
    pub scalars: Vec<usize>,
}

impl ChannelLayout {
    /// Find `<prefix>.x`, `<prefix>.y`, `<prefix>.z` triplets among full channel names; every
    /// other channel is a scalar (a jaw angle).
    pub fn from_names(names: &[String]) -> ChannelLayout {
        let mut triplets = Vec::new();
        let mut used = vec![false; names.len()];
        for (i, n) in names.iter().enumerate() {
            let Some(prefix) = n.strip_suffix(".x") else {
                continue;
            };
            let find = |s: &str| names.iter().position(|m| *m == format!("{prefix}{s}"));
            if let (Some(y), Some(z)) = (find(".y"), find(".z")) {
                triplets.push([i, y, z]);
                used[i] = true;
                used[y] = true;
                used[z] = true;
            }
        }
        let scalars = (0..names.len()).filter(|&i| !used[i]).collect();
        ChannelLayout { triplets, scalars }
    }

    fn width(&self) -> usize {
        self.triplets.len() + self.scalars.len()
    }
}

/// The signals of [`SkillFeatures`] for frames `x` at `rate_hz`.
pub fn skill_signals(
    features: SkillFeatures,
    layout: &ChannelLayout,
    x: &Matrix,
    rate_hz: f64,
) -> Matrix {
    match features {
        SkillFeatures::Channels => x.clone(),
        SkillFeatures::Speeds => displacement_rates(layout, x, rate_hz, 1),
        SkillFeatures::Displacements { half_span_ms } => {
            let rate = if rate_hz > 0.0 { rate_hz } else { 1.0 };
            let h = (f64::from(half_span_ms) * 1e-3 * rate).round();
            displacement_rates(layout, x, rate_hz, (h as usize).max(1))
        }
    }
}

/// Per triplet ‖x_b − x_a‖ · rate / (b − a) and per scalar |x_b − x_a| · rate / (b − a), with
/// a = t − h, b = t + h clipped to the recording (one-sided at the ends): for h = 1 the central
/// difference of the speed, for larger h the net displacement rate over 2h frames.
fn displacement_rates(layout: &ChannelLayout, x: &Matrix, rate_hz: f64, h: usize) -> Matrix {
    let n = x.rows();
    let w = layout.width();
    let mut out = Matrix::zeros(n, w);
    if n < 2 {
        return out;
    }
    let rate = if rate_hz > 0.0 { rate_hz } else { 1.0 };
    for t in 0..n {
        let (a, b) = (t.saturating_sub(h), (t + h).min(n - 1));
        let f = rate / (b - a) as f64;
        let row = out.row_mut(t);
        for (k, tri) in layout.triplets.iter().enumerate() {
            let s: f64 = tri
                .iter()
                .map(|&c| (x.get(b, c) - x.get(a, c)).powi(2))
                .sum();
            row[k] = s.sqrt() * f;
        }
        for (k, &c) in layout.scalars.iter().enumerate() {
            row[layout.triplets.len() + k] = (x.get(b, c) - x.get(a, c)).abs() * f;
        }
    }
    out
}

/// One classification: ln P(O | λ) under each level's HMM, and the winner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkillScore {
    /// Per level the total: ln P(O | λ) plus, with [`DurationTerm::LogNormal`], ln p(T | level).
    pub log_likelihoods: Vec<(Skill, f64)>,
    /// Per level ln p(T | level), the duration's part of `log_likelihoods`; empty without a
    /// duration term (and in files written before).
    #[serde(default)]
    pub duration_log_likelihoods: Vec<(Skill, f64)>,
    /// T in seconds: the task's span where the caller gave one ([`SkillClassifier::classify_task`]),
    /// else the recording's length (frames / rate); 0 in files written before.
    #[serde(default)]
    pub duration_s: f64,
    pub predicted: Skill,
    /// Number of symbols (windows) scored.
    pub n_windows: usize,
}

impl SkillScore {
    /// The total ln P(O | λ_level) (+ ln p(T | level) with a duration term).
    pub fn log_likelihood(&self, level: Skill) -> Option<f64> {
        self.log_likelihoods
            .iter()
            .find(|(l, _)| *l == level)
            .map(|(_, v)| *v)
    }

    /// The classification by the symbols alone: ln P(O | λ_level) per level and its winner (the
    /// same score when there is no duration part). For a sequence whose length is not a
    /// recording's — a reproduction of part of a trial — p(T | level) would compare unlike with
    /// like.
    pub fn without_duration(&self) -> SkillScore {
        let log_likelihoods: Vec<(Skill, f64)> = self
            .log_likelihoods
            .iter()
            .map(|&(l, _)| (l, self.hmm_log_likelihood(l).unwrap_or(f64::NEG_INFINITY)))
            .collect();
        let predicted = log_likelihoods
            .iter()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(self.predicted, |(l, _)| *l);
        SkillScore {
            log_likelihoods,
            duration_log_likelihoods: Vec::new(),
            duration_s: self.duration_s,
            predicted,
            n_windows: self.n_windows,
        }
    }

    /// ln P(O | λ_level) alone: the total less the duration part.
    pub fn hmm_log_likelihood(&self, level: Skill) -> Option<f64> {
        let d = self
            .duration_log_likelihoods
            .iter()
            .find(|(l, _)| *l == level)
            .map_or(0.0, |(_, v)| *v);
        self.log_likelihood(level).map(|v| v - d)
    }
}

/// Symbols + one categorical HMM per level present in the training trials.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkillClassifier {
    pub params: SkillParams,
    pub layout: ChannelLayout,
    pub symbols: SpectralSymbols,
    pub levels: Vec<Skill>,
    pub hmms: Vec<CategoricalHmm>,
    /// Training trials per level.
    pub n_trials: Vec<usize>,
    /// Per level, the ensemble's other HMMs (`SkillParams::n_models` − 1 of them; `hmms` holds
    /// the first). Empty in files written before.
    #[serde(default)]
    pub more_hmms: Vec<Vec<CategoricalHmm>>,
    /// The duration model of [`DurationTerm::LogNormal`]; `None` without one (and in files
    /// written before).
    #[serde(default)]
    pub durations: Option<DurationModel>,
}

impl SkillParams {
    /// Fit the codebook on all training trials' windows, then `n_models` HMMs per level. Progress: the
    /// k-means iterations, then phase "baum-welch" per level with the total log-likelihood.
    pub fn fit(
        &self,
        trials: &[&SkillTrial],
        channels: &[String],
        on_progress: OnProgress<'_>,
    ) -> Result<SkillClassifier, SkillError> {
        if trials.is_empty() {
            return Err(SkillError::NoTrials);
        }
        for t in trials {
            if t.data.cols() != channels.len() {
                return Err(SkillError::Channels {
                    trial: t.id.clone(),
                    expected: channels.len(),
                    got: t.data.cols(),
                });
            }
        }
        let layout = ChannelLayout::from_names(channels);
        let signals: Vec<Matrix> = trials
            .iter()
            .map(|t| skill_signals(self.features, &layout, &t.data, t.rate_hz))
            .collect();
        let mut cancelled = false;
        let mut pass = |p: Progress| {
            let r = on_progress(p);
            cancelled |= r.is_break();
            r
        };
        let symbols = match SpectralSymbols::fit(&self.spectral, &signals, &mut pass) {
            Ok(s) => s,
            Err(_) if cancelled => return Err(SkillError::Cancelled),
            Err(e) => return Err(SkillError::Codebook(e)),
        };
        let seqs = symbols
            .transform_many(&signals)
            .map_err(SkillError::Codebook)?;
        let mut levels = Vec::new();
        let mut hmms = Vec::new();
        let mut n_trials = Vec::new();
        let mut more_hmms = Vec::new();
        for level in Skill::ALL {
            let mine: Vec<&[usize]> = trials
                .iter()
                .zip(&seqs)
                .filter(|(t, _)| t.skill == level)
                .map(|(_, s)| s.as_slice())
                .collect();
            if mine.is_empty() {
                continue;
            }
            let hmm_err = |source| SkillError::Hmm { level, source };
            // `n_init` random starts (seeds seed, seed + 1, …); the model with the highest
            // total training log-likelihood Σ ln P(Oₛ | λ) is kept (Baum-Welch finds a local
            // maximum only).
            let mut best: Option<(CategoricalHmm, f64)> = None;
            for r in 0..self.n_init.max(1) {
                let init = CategoricalHmm::random(
                    self.n_states,
                    symbols.n_symbols(),
                    self.seed.wrapping_add(r as u64),
                )
                .map_err(hmm_err)?;
                let fit = match BaumWelch::new()
                    .n_iter(self.n_iter)
                    .emission_pseudocount(self.emission_pseudocount)
                    .fit(init, &mine, &mut pass)
                {
                    Ok(f) => f,
                    Err(_) if cancelled => return Err(SkillError::Cancelled),
                    Err(e) => return Err(hmm_err(e)),
                };
                let mut ll = 0.0;
                for o in &mine {
                    ll += fit.model.score(o).map_err(hmm_err)?;
                }
                if best.as_ref().is_none_or(|(_, b)| ll > *b) {
                    best = Some((fit.model, ll));
                }
            }
            let (model, _) = best.expect("at least one start");
            // The ensemble's other members: one Baum-Welch run each, from seeds seed + 1000·m.
            let mut more = Vec::new();
            for m in 1..self.n_models.max(1) {
                let init = CategoricalHmm::random(
                    self.n_states,
                    symbols.n_symbols(),
                    self.seed.wrapping_add(1000 * m as u64),
                )
                .map_err(hmm_err)?;
                match BaumWelch::new()
                    .n_iter(self.n_iter)
                    .emission_pseudocount(self.emission_pseudocount)
                    .fit(init, &mine, &mut pass)
                {
                    Ok(f) => more.push(f.model),
                    Err(_) if cancelled => return Err(SkillError::Cancelled),
                    Err(e) => return Err(hmm_err(e)),
                }
            }
            more_hmms.push(more);
            levels.push(level);
            hmms.push(model);
            n_trials.push(mine.len());
        }
        let durations = match self.duration {
            DurationTerm::None => None,
            DurationTerm::LogNormal => {
                let d: Vec<(usize, f64)> = trials
                    .iter()
                    .filter_map(|t| {
                        let l = levels.iter().position(|&l| l == t.skill)?;
                        Some((l, t.duration_s()))
                    })
                    .collect();
                DurationModel::fit(levels.len(), &d)
            }
        };
        Ok(SkillClassifier {
            params: self.clone(),
            layout,
            symbols,
            levels,
            hmms,
            n_trials,
            more_hmms,
            durations,
        })
    }
}

impl SkillClassifier {
    /// Classify frames × the training channels at `rate_hz` (a trial or a reproduction's mean).
    pub fn classify(&self, id: &str, x: &Matrix, rate_hz: f64) -> Result<SkillScore, SkillError> {
        self.classify_task(id, x, rate_hz, None)
    }

    /// Classify a GMR reproduction as a trial is seen (`retrain::skill_frames` cuts a trial to its
    /// labels): its task part ([`Reproduction::task_rows`], without the unlabelled start and
    /// end) at its rate, with the task's span ([`Reproduction::task_span_s`]) as the duration
    /// term's T.
    pub fn classify_reproduction(&self, r: &Reproduction) -> Result<SkillScore, SkillError> {
        self.classify_task(
            "reproduction",
            &r.mean.row_range(r.task_rows()),
            r.rate_hz(),
            Some(r.task_span_s()),
        )
    }

    /// [`SkillClassifier::classify`] with the task's span `task_s` (seconds) as the duration
    /// term's T instead of the recording's length (`None`: the length).
    pub fn classify_task(
        &self,
        id: &str,
        x: &Matrix,
        rate_hz: f64,
        task_s: Option<f64>,
    ) -> Result<SkillScore, SkillError> {
        let t_s = task_s.unwrap_or_else(|| duration_s(x.rows(), rate_hz));
        let s = skill_signals(self.params.features, &self.layout, x, rate_hz);
        let seq = self
            .symbols
            .transform(&s)
            .map_err(|source| SkillError::Spectral {
                trial: id.to_string(),
                source,
            })?;
        let mut lls = Vec::new();
        let score = |hmm: &CategoricalHmm| {
            hmm.score(&seq).map_err(|source| SkillError::Score {
                trial: id.to_string(),
                source,
            })
        };
        for (i, (level, hmm)) in self.levels.iter().zip(&self.hmms).enumerate() {
            let mut members = vec![score(hmm)?];
            for h in self.more_hmms.get(i).map(Vec::as_slice).unwrap_or(&[]) {
                members.push(score(h)?);
            }
            // ln((1/M) Σₘ P(O | λₘ)) = max + ln((1/M) Σₘ exp(llₘ − max)), never leaving logs.
            let top = members.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let ll = if top.is_finite() {
                let mean =
                    members.iter().map(|v| (v - top).exp()).sum::<f64>() / members.len() as f64;
                top + mean.ln()
            } else {
                top
            };
            lls.push((*level, ll));
        }
        // ln P(O, T | level) = ln P(O | λ_level) + ln p(T | level) (see [`DurationTerm`]).
        let mut duration_lls = Vec::new();
        if let Some(d) = &self.durations {
            for (i, (level, ll)) in lls.iter_mut().enumerate() {
                if let Some(v) = d.log_density(i, t_s) {
                    *ll += v;
                    duration_lls.push((*level, v));
                }
            }
            if duration_lls.len() != lls.len() {
                return Err(SkillError::Duration {
                    trial: id.to_string(),
                    seconds: t_s,
                });
            }
        }
        let predicted = lls
            .iter()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(l, _)| *l)
            .unwrap_or(Skill::Expert);
        Ok(SkillScore {
            log_likelihoods: lls,
            duration_log_likelihoods: duration_lls,
            duration_s: t_s,
            predicted,
            n_windows: seq.len(),
        })
    }
}

/// Leave-one-user-out evaluation of a classifier setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LouoResult {
    /// Per trial: id, true level, classification.
    pub trials: Vec<(String, Skill, SkillScore)>,
    pub correct: usize,
    pub total: usize,
    /// Rows true level, columns predicted level (expert, intermediate, novice).
    pub confusion: [[usize; 3]; 3],
}

impl LouoResult {
    pub fn accuracy(&self) -> f64 {
        if self.total == 0 {
            0.0
        } else {
            self.correct as f64 / self.total as f64
        }
    }
}

fn level_index(s: Skill) -> usize {
    match s {
        Skill::Expert => 0,
        Skill::Intermediate => 1,
        Skill::Novice => 2,
    }
}

/// For each surgeon, fit on every other surgeon's trials and classify this surgeon's trials
/// (METHODS.md: never evaluate skill only on held-out trials of surgeons seen in training).
pub fn leave_one_user_out(
    trials: &[SkillTrial],
    channels: &[String],
    params: &SkillParams,
    on_progress: OnProgress<'_>,
) -> Result<LouoResult, SkillError> {
    let mut users: Vec<&str> = Vec::new();
    for t in trials {
        let u = t
            .surgeon
            .as_deref()
            .ok_or_else(|| SkillError::NoSurgeon(t.id.clone()))?;
        if !users.contains(&u) {
            users.push(u);
        }
    }
    let mut out = LouoResult {
        trials: Vec::new(),
        correct: 0,
        total: 0,
        confusion: [[0; 3]; 3],
    };
    for u in users {
        let train: Vec<&SkillTrial> = trials
            .iter()
            .filter(|t| t.surgeon.as_deref() != Some(u))
            .collect();
        if train.is_empty() {
            continue;
        }
        let clf = params.fit(&train, channels, &mut *on_progress)?;
        for t in trials.iter().filter(|t| t.surgeon.as_deref() == Some(u)) {
            let s = clf.classify_task(&t.id, &t.data, t.rate_hz, t.task_s)?;
            out.total += 1;
            if s.predicted == t.skill {
                out.correct += 1;
            }
            out.confusion[level_index(t.skill)][level_index(s.predicted)] += 1;
            out.trials.push((t.id.clone(), t.skill, s));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn duration_model_pools_the_variance_floors_it_and_is_a_density_over_seconds() {
        // Level 0: e¹, e³ (mean ln 2); level 1: e⁴, e⁴, e⁴ (mean 4). Pooled: (1 + 1 + 0) / (5 − 2).
        let e = f64::exp;
        let d = DurationModel::fit(
            2,
            &[
                (0, e(1.0)),
                (0, e(3.0)),
                (1, e(4.0)),
                (1, e(4.0)),
                (1, e(4.0)),
            ],
        )
        .expect("fit");
        assert!((d.mean_ln_s[0] - 2.0).abs() < 1e-12 && (d.mean_ln_s[1] - 4.0).abs() < 1e-12);
        assert!((d.sd_ln - (2.0f64 / 3.0).sqrt()).abs() < 1e-12);
        // At T = e^μ: ln p = −μ − ln σ − ½ ln 2π.
        let at = d.log_density(1, e(4.0)).expect("density");
        let want = -4.0 - d.sd_ln.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
        assert!((at - want).abs() < 1e-12);
        // ∫ p(T) dT = 1 over seconds (the −ln T Jacobian included): trapezoid on a log grid.
        let (mut area, n) = (0.0, 40_000);
        let (lo, hi) = (-6.0f64, 12.0f64);
        let h = (hi - lo) / n as f64;
        for i in 0..=n {
            let u = lo + h * i as f64;
            let w = if i == 0 || i == n { 0.5 } else { 1.0 };
            // dT = T du
            area += w * h * (d.log_density(0, e(u)).expect("density") + u).exp();
        }
        assert!((area - 1.0).abs() < 1e-6, "{area}");
        assert!(d.log_density(0, 0.0).is_none() && d.log_density(0, f64::NAN).is_none());
        assert!(d.log_density(2, 1.0).is_none(), "no such level");
        // Identical durations: σ is the floor, not 0.
        let f = DurationModel::fit(2, &[(0, 10.0), (0, 10.0), (1, 20.0), (1, 20.0)]).expect("fit");
        assert_eq!(f.sd_ln, DurationModel::MIN_SD);
        // One trial per level: no within-level degree of freedom, the floor again.
        let g = DurationModel::fit(2, &[(0, 10.0), (1, 20.0)]).expect("fit");
        assert_eq!(g.sd_ln, DurationModel::MIN_SD);
        // A level without trials, or a duration that is not positive: no model.
        assert!(DurationModel::fit(2, &[(0, 10.0)]).is_none());
        assert!(DurationModel::fit(1, &[(0, 0.0)]).is_none());
        assert!(DurationModel::fit(1, &[(0, f64::INFINITY)]).is_none());
    }

    #[test]
    fn layout_finds_position_triplets_and_jaws() {
        let names: Vec<String> = [
            "/PSM1/measured_cp/pose.position.x",
            "/PSM1/measured_cp/pose.position.y",
            "/PSM1/measured_cp/pose.position.z",
            "/PSM1/jaw/measured_js/position[0]",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let l = ChannelLayout::from_names(&names);
        assert_eq!(l.triplets, [[0, 1, 2]]);
        assert_eq!(l.scalars, [3]);
        // A straight line at 3 · 0.1 m/s… speed is the norm of the velocity.
        let x = Matrix::from_rows(&[
            [0.0, 0.0, 0.0, 0.0],
            [0.3, 0.4, 0.0, 0.1],
            [0.6, 0.8, 0.0, 0.0],
        ])
        .expect("rows");
        let s = skill_signals(SkillFeatures::Speeds, &l, &x, 10.0);
        for t in 0..3 {
            assert!((s.get(t, 0) - 5.0).abs() < 1e-12);
        }
        assert!((s.get(0, 1) - 1.0).abs() < 1e-12);
        assert!(s.get(1, 1).abs() < 1e-12);
    }
}
