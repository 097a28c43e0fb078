//! Skill from the structure of the motion: per-gesture features of a trial (how long each
//! gesture takes relative to the task, how often it recurs, how fast and how smoothly each arm
//! moves in it, how active the jaws are, how much of it is idle) and a linear classifier over
//! them, its hyperparameter chosen by leave-one-user-out cross-validation on the training
//! surgeons only.
//!
//! METHODS.md: on the real JIGSAWS release (Gao et al., "JHU-ISI Gesture and Skill Assessment
//! Working Set", M2CAI 2014) global statistics per trial reach at best 61 % leave-one-user-out on
//! suturing; the per-level HMMs over FFT symbols of `pipeline::skill` 63 %, with none of the 10
//! expert trials right. The input here is the trial's *gesture transcription* (the manual one,
//! or any surgeme track) together with the tool-tip positions and jaw angles, so what the model
//! uses is said in its feature names ([`GestureFeatures::names`]), and every classification
//! carries its evidence: the per-level decision values and the features that moved the winner
//! ahead of the runner-up ([`GestureSkillScore::drivers`]). Measured in docs/skill-real.md.
//!
//! Features per trial, for a vocabulary of gestures (those of the training trials, sorted):
//! * `global` — ln T (the task's span), per arm ln of the mean tool-tip speed and of the mean jaw
//!   angular speed, the idle share (frames with every tip below 5 mm/s);
//! * `counts` — ln of the number of segments, per gesture ln(1 + occurrences) (extra G9 / G8,
//!   retried throws);
//! * `share` — per gesture its share of T;
//! * `duration` — per gesture the mean ln duration of one occurrence;
//! * `speed`, `jaw`, `idle` — per gesture and arm ln mean tip speed, ln mean jaw speed, and the
//!   idle share within the gesture;
//! * `relative_speed`, `path`, `smoothness` — per gesture, both tips together: ln of the speed
//!   relative to the trial's own mean speed (tempo normalised per gesture), ln of the path
//!   length per occurrence, and ln(RMS acceleration / mean speed) (a unit-free roughness, 1/s).
//!
//! A gesture the trial never performs has no duration, speed, … : those values are missing and
//! take the training mean ([`Standardizer`]); its share and count are 0.

use serde::{Deserialize, Serialize};

use crate::core::lda::{LdaModel, ShrinkageLda, Standardizer, argmax};
use crate::core::linalg::Matrix;
use crate::core::svm::{LinearSvc, SvmModel};
use crate::pipeline::generative::{AFTER_LABELS, BEFORE_LABELS, Reproduction};
use crate::pipeline::protocol::{TrialInfo, inner_folds};
use crate::pipeline::skill::{ChannelLayout, SkillFeatures, skill_signals};
use crate::session::Skill;

/// Problems fitting or applying the gesture-wise skill classifier.
#[derive(Debug, thiserror::Error)]
pub enum GestureSkillError {
    #[error("no labelled trials for the gesture-wise skill model")]
    NoTrials,
    #[error(
        "the training trials have one skill level only ({0}): a classifier needs trials of at least two levels"
    )]
    OneLevel(Skill),
    #[error("trial {0} has no skill level: only labelled trials train the model")]
    NoLevel(String),
    #[error("trial {0} has no gesture segments inside its frames: give it a surgeme annotation")]
    NoGestures(String),
    #[error("trial {trial} has {got} channels, expected {expected}")]
    Channels {
        trial: String,
        expected: usize,
        got: usize,
    },
    #[error("the hyperparameter grid is empty")]
    EmptyGrid,
    #[error("leave-one-user-out needs the surgeon of every trial; {0} has none")]
    NoSurgeon(String),
    #[error("classifier: {0}")]
    Svm(#[from] crate::core::svm::SvmError),
    #[error("classifier: {0}")]
    Lda(#[from] crate::core::lda::LdaError),
}

/// One gesture of a trial: rows `start..end` of its frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GestureSpan {
    pub label: String,
    pub start: usize,
    pub end: usize,
}

/// A trial as the gesture-wise model sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct GestureTrial {
    pub id: String,
    pub surgeon: Option<String>,
    pub skill: Option<Skill>,
    /// Frames × the skill channels (tool-tip position triplets and jaw angles), physical units.
    pub data: Matrix,
    pub rate_hz: f64,
    /// The gestures in time order, rows into `data`.
    pub segments: Vec<GestureSpan>,
}

impl GestureTrial {
    /// A GMR reproduction as a trial: its task rows ([`Reproduction::task_rows`]) and its
    /// surgemes on them, the unlabelled start and end left out.
    pub fn from_reproduction(r: &Reproduction) -> GestureTrial {
        let rows = r.task_rows();
        let data = r.mean.row_range(rows.clone());
        let mut segments = Vec::new();
        for (l, b) in r.labels.iter().zip(r.boundaries_s.windows(2)) {
            if l == BEFORE_LABELS || l == AFTER_LABELS {
                continue;
            }
            let a = r.time_s.partition_point(|&t| t < b[0]);
            let e = r.time_s.partition_point(|&t| t < b[1]).max(a);
            let (a, e) = (
                a.clamp(rows.start, rows.end) - rows.start,
                e.clamp(rows.start, rows.end) - rows.start,
            );
            if e > a {
                segments.push(GestureSpan {
                    label: l.clone(),
                    start: a,
                    end: e,
                });
            }
        }
        GestureTrial {
            id: if r.dtw { "DTW-GMR" } else { "GMR (no DTW)" }.to_string(),
            surgeon: None,
            skill: None,
            data,
            rate_hz: r.rate_hz(),
            segments,
        }
    }

    /// The task's span in seconds: the first gesture's start to the last one's end.
    pub fn span_s(&self) -> f64 {
        match (self.segments.first(), self.segments.last()) {
            (Some(a), Some(b)) if b.end > a.start => (b.end - a.start) as f64 / self.rate(),
            _ => 0.0,
        }
    }

    fn rate(&self) -> f64 {
        if self.rate_hz > 0.0 {
            self.rate_hz
        } else {
            30.0
        }
    }

    /// The segments clipped to the frames, empty ones dropped.
    fn valid_segments(&self) -> Vec<&GestureSpan> {
        let n = self.data.rows();
        self.segments
            .iter()
            .filter(|s| s.start < s.end.min(n))
            .collect()
    }
}

/// A family of features (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    Global,
    Counts,
    Share,
    Duration,
    Speed,
    Jaw,
    Idle,
    RelativeSpeed,
    Path,
    Smoothness,
}

impl Family {
    pub const ALL: [Family; 10] = [
        Family::Global,
        Family::Counts,
        Family::Share,
        Family::Duration,
        Family::Speed,
        Family::Jaw,
        Family::Idle,
        Family::RelativeSpeed,
        Family::Path,
        Family::Smoothness,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Family::Global => "global",
            Family::Counts => "counts",
            Family::Share => "share",
            Family::Duration => "duration",
            Family::Speed => "speed",
            Family::Jaw => "jaw",
            Family::Idle => "idle",
            Family::RelativeSpeed => "relative_speed",
            Family::Path => "path",
            Family::Smoothness => "smoothness",
        }
    }
}

/// Both tips slower than this (m/s) is idle.
pub const IDLE_SPEED: f64 = 0.005;

/// The feature map: a vocabulary of gestures, the channel layout and the families.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GestureFeatures {
    pub vocab: Vec<String>,
    pub layout: ChannelLayout,
    pub families: Vec<Family>,
}

/// numpy's `gradient` along rows of one column: one-sided at the ends, central inside.
fn gradient(v: &[f64]) -> Vec<f64> {
    let n = v.len();
    match n {
        0 => Vec::new(),
        1 => vec![0.0],
        _ => (0..n)
            .map(|t| {
                if t == 0 {
                    v[1] - v[0]
                } else if t == n - 1 {
                    v[n - 1] - v[n - 2]
                } else {
                    0.5 * (v[t + 1] - v[t - 1])
                }
            })
            .collect(),
    }
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v {
        s += x;
        n += 1;
    }
    if n == 0 { f64::NAN } else { s / n as f64 }
}

impl GestureFeatures {
    /// Names of the features, in the order of [`GestureFeatures::extract`]: `family:gesture:arm`.
    pub fn names(&self) -> Vec<String> {
        let (nt, ns) = (self.layout.triplets.len(), self.layout.scalars.len());
        let mut out = Vec::new();
        for f in &self.families {
            let per = |out: &mut Vec<String>, what: &str, k: usize| {
                for a in 0..k {
                    for g in &self.vocab {
                        out.push(format!("{}:{g}:{what}{}", f.name(), a + 1));
                    }
                }
            };
            match f {
                Family::Global => {
                    out.push("global:ln T".to_string());
                    for a in 0..nt {
                        out.push(format!("global:ln speed tip{}", a + 1));
                    }
                    for a in 0..ns {
                        out.push(format!("global:ln speed jaw{}", a + 1));
                    }
                    out.push("global:idle share".to_string());
                }
                Family::Counts => {
                    out.push("counts:ln segments".to_string());
                    for g in &self.vocab {
                        out.push(format!("counts:{g}"));
                    }
                }
                Family::Speed => per(&mut out, "tip", nt),
                Family::Jaw => per(&mut out, "jaw", ns),
                _ => {
                    for g in &self.vocab {
                        out.push(format!("{}:{g}", f.name()));
                    }
                }
            }
        }
        out
    }

    /// The feature vector of a trial (NaN where a gesture is missing).
    pub fn extract(&self, t: &GestureTrial) -> Result<Vec<f64>, GestureSkillError> {
        let segs = t.valid_segments();
        let (Some(first), Some(last)) = (segs.first(), segs.last()) else {
            return Err(GestureSkillError::NoGestures(t.id.clone()));
        };
        let rate = t.rate();
        let (a, b) = (first.start, last.end.min(t.data.rows()));
        let big_t = (b.saturating_sub(a)).max(1) as f64 / rate;
        // Speeds: central differences (SkillFeatures::Speeds), columns tips then jaws.
        let s = skill_signals(SkillFeatures::Speeds, &self.layout, &t.data, rate);
        let (nt, ns) = (self.layout.triplets.len(), self.layout.scalars.len());
        let tips = |r: usize| -> f64 { (0..nt).map(|k| s.get(r, k)).sum() };
        let idle = |r: usize| -> bool { (0..nt).all(|k| s.get(r, k) < IDLE_SPEED) };
        // ‖a‖² summed over the tips: second numpy gradient of each coordinate.
        let n = t.data.rows();
        let mut acc2 = vec![0.0; n];
        for tri in &self.layout.triplets {
            for &c in tri {
                let col: Vec<f64> = (0..n).map(|r| t.data.get(r, c)).collect();
                let g2 = gradient(&gradient(&col));
                for (r, v) in g2.iter().enumerate() {
                    acc2[r] += (v * rate * rate).powi(2);
                }
            }
        }
        let frames_of = |g: &str| -> (Vec<usize>, Vec<&GestureSpan>) {
            let mine: Vec<&GestureSpan> = segs.iter().copied().filter(|x| x.label == g).collect();
            let fr = mine
                .iter()
                .flat_map(|x| x.start..x.end.min(n))
                .collect::<Vec<usize>>();
            (fr, mine)
        };
        let task = a..b;
        let tip_mean = mean(task.clone().map(tips));
        let mut out = Vec::new();
        for f in &self.families {
            match f {
                Family::Global => {
                    out.push(big_t.ln());
                    for k in 0..nt {
                        out.push(mean(task.clone().map(|r| s.get(r, k))).ln());
                    }
                    for k in 0..ns {
                        out.push((mean(task.clone().map(|r| s.get(r, nt + k))) + 1e-3).ln());
                    }
                    out.push(mean(task.clone().map(|r| f64::from(u8::from(idle(r))))));
                }
                Family::Counts => {
                    out.push((segs.len() as f64).ln());
                    for g in &self.vocab {
                        let c = segs.iter().filter(|x| &x.label == g).count();
                        out.push((c as f64).ln_1p());
                    }
                }
                Family::Speed | Family::Jaw => {
                    let (k0, k) = if *f == Family::Speed {
                        (0, nt)
                    } else {
                        (nt, ns)
                    };
                    let floor = if *f == Family::Speed { 1e-4 } else { 1e-3 };
                    for arm in 0..k {
                        for g in &self.vocab {
                            let (fr, _) = frames_of(g);
                            out.push(if fr.is_empty() {
                                f64::NAN
                            } else {
                                (mean(fr.iter().map(|&r| s.get(r, k0 + arm))) + floor).ln()
                            });
                        }
                    }
                }
                _ => {
                    for g in &self.vocab {
                        let (fr, mine) = frames_of(g);
                        let v = if fr.is_empty() {
                            if *f == Family::Share { 0.0 } else { f64::NAN }
                        } else {
                            let v_mean = mean(fr.iter().map(|&r| tips(r)));
                            match f {
                                Family::Share => fr.len() as f64 / rate / big_t,
                                Family::Duration => mean(
                                    mine.iter()
                                        .map(|x| ((x.end.min(n) - x.start) as f64 / rate).ln()),
                                ),
                                Family::Idle => {
                                    mean(fr.iter().map(|&r| f64::from(u8::from(idle(r)))))
                                }
                                Family::RelativeSpeed => (v_mean / tip_mean + 1e-3).ln(),
                                Family::Path => {
                                    let path: f64 = fr.iter().map(|&r| tips(r)).sum::<f64>() / rate;
                                    (path / mine.len() as f64 + 1e-4).ln()
                                }
                                Family::Smoothness => {
                                    let rms = mean(fr.iter().map(|&r| acc2[r])).sqrt();
                                    (rms / (v_mean + 1e-4)).ln()
                                }
                                _ => unreachable!("handled above"),
                            }
                        };
                        out.push(v);
                    }
                }
            }
        }
        // A log of 0 (a tip that never moves) is missing, not −∞.
        for v in &mut out {
            if !v.is_finite() {
                *v = f64::NAN;
            }
        }
        Ok(out)
    }
}

/// Which linear classifier sits on the standardised features.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Classifier {
    /// One-vs-rest linear SVM, squared hinge, L2 (scikit-learn's `LinearSVC`); the grid is C.
    LinearSvm,
    /// Shrinkage LDA (scikit-learn's `LinearDiscriminantAnalysis(solver="lsqr")`); the grid is α.
    Lda,
}

/// Settings of the gesture-wise skill model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GestureSkillParams {
    pub classifier: Classifier,
    pub families: Vec<Family>,
    /// Candidate hyperparameters (C or α), chosen by leave-one-user-out over the training
    /// surgeons; ties go to the first.
    pub grid: Vec<f64>,
}

impl Default for GestureSkillParams {
    /// Linear SVM over every family, C from 0.003, 0.01, 0.03, 0.1 (docs/skill-real.md: the
    /// prototype's grid, scripts/skill/gesture_skill.py).
    fn default() -> Self {
        GestureSkillParams {
            classifier: Classifier::LinearSvm,
            families: Family::ALL.to_vec(),
            grid: vec![0.003, 0.01, 0.03, 0.1],
        }
    }
}

impl GestureSkillParams {
    /// Shrinkage LDA over every family, α from 0.1 … 0.9.
    pub fn lda() -> Self {
        GestureSkillParams {
            classifier: Classifier::Lda,
            families: Family::ALL.to_vec(),
            grid: vec![0.1, 0.3, 0.5, 0.7, 0.9],
        }
    }
}

/// The fitted linear model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinearModel {
    Svm(SvmModel),
    Lda(LdaModel),
}

impl LinearModel {
    fn decision(&self, z: &[f64]) -> Result<Vec<f64>, GestureSkillError> {
        Ok(match self {
            LinearModel::Svm(m) => m.decision_function(z)?,
            LinearModel::Lda(m) => m.decision_function(z)?,
        })
    }

    fn coef(&self) -> &Matrix {
        match self {
            LinearModel::Svm(m) => &m.coef,
            LinearModel::Lda(m) => &m.coef,
        }
    }
}

/// A fitted gesture-wise skill model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GestureSkillModel {
    pub params: GestureSkillParams,
    pub features: GestureFeatures,
    pub scaler: Standardizer,
    /// The levels of the training trials (in `Skill::ALL` order); the model's classes.
    pub levels: Vec<Skill>,
    pub n_trials: Vec<usize>,
    pub model: LinearModel,
    /// The hyperparameter chosen and its inner leave-one-user-out accuracy (NaN when there were
    /// too few surgeons to cross-validate and the first was taken).
    pub chosen: f64,
    pub inner_accuracy: f64,
}

/// One classification with its evidence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GestureSkillScore {
    /// Per level the decision value (SVM margin wᵀz + b, or the LDA discriminant ln π p(z | level)
    /// up to a common term).
    pub scores: Vec<(Skill, f64)>,
    pub predicted: Skill,
    /// The features that put the winner ahead of the runner-up: (name, standardised value z,
    /// contribution (w_win − w_runner-up) · z), the largest contributions first, at most
    /// [`GestureSkillScore::N_DRIVERS`].
    pub drivers: Vec<(String, f64, f64)>,
    pub span_s: f64,
    pub n_segments: usize,
}

impl GestureSkillScore {
    pub const N_DRIVERS: usize = 3;

    pub fn score(&self, level: Skill) -> Option<f64> {
        self.scores
            .iter()
            .find(|(l, _)| *l == level)
            .map(|(_, v)| *v)
    }

    /// One line: per level the decision value, the class and its lead, the drivers with their
    /// standardised values and contributions.
    pub fn evidence(&self) -> String {
        let scores: Vec<String> = self
            .scores
            .iter()
            .map(|(l, v)| format!("{} {v:+.2}", l.name()))
            .collect();
        let drivers: Vec<String> = self
            .drivers
            .iter()
            .map(|(n, z, c)| format!("{n} (z {z:+.1}) {c:+.2}"))
            .collect();
        format!(
            "{}; → {} by {:.2}; drivers: {}",
            scores.join("  "),
            self.predicted.name(),
            self.margin(),
            drivers.join(", ")
        )
    }

    /// The winner's lead over the runner-up (0 with one level).
    pub fn margin(&self) -> f64 {
        let mut v: Vec<f64> = self.scores.iter().map(|(_, x)| *x).collect();
        v.sort_by(|a, b| b.total_cmp(a));
        match v.as_slice() {
            [a, b, ..] => a - b,
            _ => 0.0,
        }
    }
}

fn fit_at(
    classifier: Classifier,
    h: f64,
    x: &Matrix,
    y: &[usize],
    n_classes: usize,
) -> Result<LinearModel, GestureSkillError> {
    Ok(match classifier {
        Classifier::LinearSvm => LinearModel::Svm(LinearSvc::new(h).fit(x, y, n_classes)?),
        Classifier::Lda => LinearModel::Lda(ShrinkageLda::new(h).fit(x, y, n_classes)?),
    })
}

/// Feature rows of `trials` (NaN = missing).
fn design(f: &GestureFeatures, trials: &[&GestureTrial]) -> Result<Matrix, GestureSkillError> {
    let rows: Vec<Vec<f64>> = trials
        .iter()
        .map(|t| f.extract(t))
        .collect::<Result<_, _>>()?;
    Ok(Matrix::from_rows(&rows).expect("every row has the feature map's width"))
}

impl GestureSkillParams {
    /// Fit on labelled trials with the skill channels `channels`: the vocabulary from their
    /// gestures, the hyperparameter by leave-one-user-out over their surgeons (leave-one-trial-out
    /// with fewer than two surgeons), then the classifier on all of them.
    pub fn fit(
        &self,
        trials: &[&GestureTrial],
        channels: &[String],
    ) -> Result<GestureSkillModel, GestureSkillError> {
        if self.grid.is_empty() {
            return Err(GestureSkillError::EmptyGrid);
        }
        if trials.is_empty() {
            return Err(GestureSkillError::NoTrials);
        }
        for t in trials {
            if t.skill.is_none() {
                return Err(GestureSkillError::NoLevel(t.id.clone()));
            }
            if t.data.cols() != channels.len() {
                return Err(GestureSkillError::Channels {
                    trial: t.id.clone(),
                    expected: channels.len(),
                    got: t.data.cols(),
                });
            }
        }
        let levels: Vec<Skill> = Skill::ALL
            .into_iter()
            .filter(|l| trials.iter().any(|t| t.skill == Some(*l)))
            .collect();
        if levels.len() < 2 {
            return Err(GestureSkillError::OneLevel(levels[0]));
        }
        let mut vocab: Vec<String> = trials
            .iter()
            .flat_map(|t| t.valid_segments().into_iter().map(|s| s.label.clone()))
            .collect();
        vocab.sort();
        vocab.dedup();
        let features = GestureFeatures {
            vocab,
            layout: ChannelLayout::from_names(channels),
            families: self.families.clone(),
        };
        let x = design(&features, trials)?;
        let y: Vec<usize> = trials
            .iter()
            .map(|t| {
                levels
                    .iter()
                    .position(|l| Some(*l) == t.skill)
                    .expect("levels come from the trials")
            })
            .collect();
        let infos: Vec<TrialInfo> = trials
            .iter()
            .map(|t| TrialInfo {
                id: t.id.clone(),
                surgeon: t.surgeon.clone(),
                role: None,
            })
            .collect();
        let all: Vec<usize> = (0..trials.len()).collect();
        // Inner cross-validation: the standardisation and the classifier are refitted on each
        // inner training part, exactly as the outer fit below is done.
        let (mut chosen, mut inner_accuracy) = (self.grid[0], f64::NAN);
        let inner = inner_folds(&infos, &all);
        if inner.len() >= 2 {
            let mut best = -1.0;
            for &h in &self.grid {
                let mut correct = 0usize;
                for f in &inner {
                    let ytr: Vec<usize> = f.train.iter().map(|&i| y[i]).collect();
                    let mut present: Vec<usize> = ytr.clone();
                    present.sort_unstable();
                    present.dedup();
                    if present.len() < 2 {
                        continue;
                    }
                    // Classes the inner training part lacks are left out of its fit.
                    let remap: Vec<Option<usize>> = (0..levels.len())
                        .map(|k| present.iter().position(|&p| p == k))
                        .collect();
                    let ytr: Vec<usize> = ytr.iter().map(|&k| remap[k].expect("present")).collect();
                    let xtr = Matrix::from_rows(
                        &f.train
                            .iter()
                            .map(|&i| x.row(i).to_vec())
                            .collect::<Vec<_>>(),
                    )
                    .expect("same width");
                    let sc = Standardizer::fit(&xtr);
                    let m = fit_at(
                        self.classifier,
                        h,
                        &sc.transform_rows(&xtr),
                        &ytr,
                        present.len(),
                    )?;
                    for &i in &f.test {
                        let d = m.decision(&sc.transform(x.row(i)))?;
                        if present[argmax(&d)] == y[i] {
                            correct += 1;
                        }
                    }
                }
                let acc = correct as f64 / trials.len() as f64;
                if acc > best + 1e-12 {
                    best = acc;
                    chosen = h;
                }
            }
            inner_accuracy = best;
        }
        let scaler = Standardizer::fit(&x);
        let model = fit_at(
            self.classifier,
            chosen,
            &scaler.transform_rows(&x),
            &y,
            levels.len(),
        )?;
        let n_trials = (0..levels.len())
            .map(|k| y.iter().filter(|&&v| v == k).count())
            .collect();
        Ok(GestureSkillModel {
            params: self.clone(),
            features,
            scaler,
            levels,
            n_trials,
            model,
            chosen,
            inner_accuracy,
        })
    }
}

impl GestureSkillModel {
    /// Classify a trial (or a reproduction as [`GestureTrial::from_reproduction`] gives it).
    pub fn classify(&self, t: &GestureTrial) -> Result<GestureSkillScore, GestureSkillError> {
        let want = self.features.layout.triplets.len() * 3 + self.features.layout.scalars.len();
        if t.data.cols() != want {
            return Err(GestureSkillError::Channels {
                trial: t.id.clone(),
                expected: want,
                got: t.data.cols(),
            });
        }
        let z = self.scaler.transform(&self.features.extract(t)?);
        let d = self.model.decision(&z)?;
        let win = argmax(&d);
        let mut drivers = Vec::new();
        if d.len() >= 2 {
            let runner = (0..d.len())
                .filter(|&k| k != win)
                .max_by(|&a, &b| d[a].total_cmp(&d[b]))
                .expect("two classes or more");
            let c = self.model.coef();
            let names = self.features.names();
            let mut contrib: Vec<(String, f64, f64)> = z
                .iter()
                .enumerate()
                .map(|(j, &v)| (names[j].clone(), v, (c.get(win, j) - c.get(runner, j)) * v))
                .collect();
            contrib.sort_by(|a, b| b.2.total_cmp(&a.2));
            contrib.truncate(GestureSkillScore::N_DRIVERS);
            drivers = contrib;
        }
        Ok(GestureSkillScore {
            scores: self.levels.iter().copied().zip(d).collect(),
            predicted: self.levels[win],
            drivers,
            span_s: t.span_s(),
            n_segments: t.valid_segments().len(),
        })
    }
}

/// Leave-one-user-out evaluation of the gesture-wise model, nested: each outer fold's
/// hyperparameter is chosen inside [`GestureSkillParams::fit`] on its training surgeons only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GestureLouo {
    /// Per trial: id, surgeon, true level, classification.
    pub trials: Vec<(String, String, Skill, GestureSkillScore)>,
    /// Per outer fold: the surgeon, the hyperparameter chosen and its inner accuracy.
    pub folds: Vec<(String, f64, f64)>,
    pub correct: usize,
    pub total: usize,
    /// Rows true level, columns predicted level (expert, intermediate, novice).
    pub confusion: [[usize; 3]; 3],
}

impl GestureLouo {
    pub fn accuracy(&self) -> f64 {
        if self.total == 0 {
            0.0
        } else {
            self.correct as f64 / self.total as f64
        }
    }

    /// Per surgeon (in fold order): correct and total.
    pub fn per_surgeon(&self) -> Vec<(String, usize, usize)> {
        let mut out: Vec<(String, usize, usize)> = Vec::new();
        for (_, u, level, s) in &self.trials {
            let hit = usize::from(s.predicted == *level);
            match out.iter_mut().find(|(v, _, _)| v == u) {
                Some(e) => {
                    e.1 += hit;
                    e.2 += 1;
                }
                None => out.push((u.clone(), hit, 1)),
            }
        }
        out
    }
}

fn level_index(s: Skill) -> usize {
    match s {
        Skill::Expert => 0,
        Skill::Intermediate => 1,
        Skill::Novice => 2,
    }
}

/// For each surgeon, fit on every other surgeon's trials (hyperparameter by inner
/// leave-one-user-out on those) and classify this surgeon's trials. A fold whose training
/// trials hold one level only is an error ([`GestureSkillError::OneLevel`]).
pub fn leave_one_user_out(
    trials: &[GestureTrial],
    channels: &[String],
    params: &GestureSkillParams,
) -> Result<GestureLouo, GestureSkillError> {
    let mut users: Vec<String> = Vec::new();
    for t in trials {
        let u = t
            .surgeon
            .clone()
            .ok_or_else(|| GestureSkillError::NoSurgeon(t.id.clone()))?;
        if !users.contains(&u) {
            users.push(u);
        }
    }
    users.sort();
    let mut out = GestureLouo {
        trials: Vec::new(),
        folds: Vec::new(),
        correct: 0,
        total: 0,
        confusion: [[0; 3]; 3],
    };
    for u in users {
        let train: Vec<&GestureTrial> = trials
            .iter()
            .filter(|t| t.surgeon.as_deref() != Some(u.as_str()))
            .collect();
        if train.is_empty() {
            continue;
        }
        let m = params.fit(&train, channels)?;
        out.folds.push((u.clone(), m.chosen, m.inner_accuracy));
        for t in trials
            .iter()
            .filter(|t| t.surgeon.as_deref() == Some(u.as_str()))
        {
            let Some(level) = t.skill else {
                return Err(GestureSkillError::NoLevel(t.id.clone()));
            };
            let s = m.classify(t)?;
            out.total += 1;
            if s.predicted == level {
                out.correct += 1;
            }
            out.confusion[level_index(level)][level_index(s.predicted)] += 1;
            out.trials.push((t.id.clone(), u.clone(), level, s));
        }
    }
    Ok(out)
}
