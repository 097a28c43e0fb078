//! What the model saves the annotator, measured held out (issue #28): the correction effort of
//! pre-labels (`evaluate --effort`), tracks completed from seeded taps (`evaluate --taps`), the
//! learning curve over k training trials (`evaluate --learning-curve`) and the calibration of the
//! segment confidences. Free of UI; the folds are `pipeline::protocol`'s and every model is fitted
//! on its fold's training sessions only.

use crate::core::metrics::{Effort, correction_effort};
use crate::pipeline::assist::{Tap, decode_by_exemplars, segment_confidence, segment_scored};
use crate::pipeline::labels::{LabelSet, runs};
use crate::pipeline::protocol::{Fold, Protocol, cross_val_predict};
use crate::pipeline::review::{ReviewConfig, ReviewTrial, Scores, review};
use crate::pipeline::segmentation::{SegTrial, SegmentationParams, label_sequence};
use crate::train::evaluate::{MethodResult, fit_err, go, start_s};
use crate::train::retrain::{Report, RetrainError, TrainItem, seg_trial, surgeme_labels};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::ops::ControlFlow;

/// The correction effort of one method at one tolerance: pooled, per fold (the worst named) and
/// per session.
#[derive(Debug, Clone, Serialize)]
pub struct EffortSummary {
    pub tolerance_s: f64,
    /// Σ cost / Σ scratch over every test session.
    pub fraction: f64,
    pub operations: Effort,
    pub cost: u64,
    pub scratch: u64,
    /// Per fold (per surgeon under leave-one-user-out): Σ cost / Σ scratch of its sessions.
    pub per_fold: Vec<(String, f64)>,
    pub worst_fold: Option<(String, f64)>,
    pub per_session: Vec<(String, f64)>,
}

/// The effort of turning `result`'s held-out labels into the manual tracks, at `tolerance_s`.
pub fn effort_summary(result: &MethodResult, tolerance_s: f64) -> EffortSummary {
    let mut total = Effort::default();
    let mut folds: Vec<(String, Effort)> = Vec::new();
    let mut per_session = Vec::new();
    for (t, s) in result.trials.iter().zip(&result.sessions) {
        let e = correction_effort(&t.reference, &t.other, t.rate_hz, tolerance_s);
        total.add(&e);
        match folds.iter_mut().find(|(f, _)| *f == s.fold) {
            Some((_, fe)) => fe.add(&e),
            None => folds.push((s.fold.clone(), e)),
        }
        if let Some(f) = e.fraction() {
            per_session.push((t.session.clone(), f));
        }
    }
    let per_fold: Vec<(String, f64)> = folds
        .into_iter()
        .filter_map(|(f, e)| e.fraction().map(|x| (f, x)))
        .collect();
    let worst_fold = per_fold.iter().cloned().max_by(|a, b| a.1.total_cmp(&b.1));
    EffortSummary {
        tolerance_s,
        fraction: total.fraction().unwrap_or(0.0),
        operations: total,
        cost: total.cost(),
        scratch: total.scratch(),
        per_fold,
        worst_fold,
        per_session,
    }
}

/// Held-out frame accuracy of the automatic segments whose confidence falls in each bin.
#[derive(Debug, Clone, Serialize)]
pub struct CalibrationBin {
    /// Confidence range [lo, hi) (the posterior margin; the last bin includes 1).
    pub lo: f64,
    pub hi: f64,
    pub segments: u64,
    /// Compared (manually labelled) frames in those segments, and how many the segment's label got
    /// right.
    pub frames: u64,
    pub correct: u64,
    pub accuracy: Option<f64>,
}

/// Bins of segment confidence (posterior margin in [−1, 1]; below 0 is its own bin).
pub const CALIBRATION_EDGES: [f64; 7] = [-1.0, 0.0, 0.2, 0.4, 0.6, 0.8, 1.0];

/// Accumulates the calibration table over trials.
#[derive(Debug, Clone)]
pub struct Calibration {
    bins: Vec<CalibrationBin>,
}

impl Default for Calibration {
    fn default() -> Self {
        Calibration {
            bins: CALIBRATION_EDGES
                .windows(2)
                .map(|w| CalibrationBin {
                    lo: w[0],
                    hi: w[1],
                    segments: 0,
                    frames: 0,
                    correct: 0,
                    accuracy: None,
                })
                .collect(),
        }
    }
}

impl Calibration {
    /// Add one trial: its automatic labels, segment confidences (recording frames) and manual
    /// labels.
    pub fn add(
        &mut self,
        segments: &[crate::pipeline::assist::Confident],
        reference: &[Option<usize>],
    ) {
        let last = self.bins.len() - 1;
        for s in segments {
            let b = self
                .bins
                .iter()
                .position(|b| s.confidence < b.hi)
                .unwrap_or(last);
            let bin = &mut self.bins[b];
            bin.segments += 1;
            let end = s.end.min(reference.len());
            for r in reference[s.start.min(end)..end].iter().flatten() {
                bin.frames += 1;
                if *r == s.label {
                    bin.correct += 1;
                }
            }
        }
    }

    pub fn finish(mut self) -> Vec<CalibrationBin> {
        for b in &mut self.bins {
            b.accuracy = (b.frames > 0).then(|| b.correct as f64 / b.frames as f64);
        }
        self.bins
    }
}

/// Calibration of a segmenter's confidences, held out: per fold the segmenter fitted on its
/// training sessions scores its test sessions.
pub fn calibration(
    task: &str,
    items: &[&TrainItem],
    fs: &[Fold],
    params: &SegmentationParams,
    report: &mut dyn Report,
) -> Result<Vec<CalibrationBin>, RetrainError> {
    let labels = surgeme_labels(items);
    let trials = seg_trials(items, &labels)?;
    go(report.stage("confidence calibration"))?;
    let mut cal = Calibration::default();
    let (n, mut k) = (fs.len(), 0);
    let out = cross_val_predict::<_, _, RetrainError>(
        fs,
        |train| {
            k += 1;
            go(report.part(k, n))?;
            fit_fold(task, params, &trials, train, &labels).map(Some)
        },
        |m, i| {
            let t = &trials[i];
            let Some(truth) = &t.truth else {
                return Ok(None);
            };
            let s = segment_scored(m, &t.features).map_err(|e| fit_err(task, e))?;
            Ok(Some((s.segments, truth.clone())))
        },
    )?;
    for fo in out {
        for (_, (segs, truth)) in fo.predictions {
            cal.add(&segs, &truth);
        }
    }
    Ok(cal.finish())
}

/// The segmenter of one fold, fitted on its training indices' annotated trials.
fn fit_fold(
    task: &str,
    params: &SegmentationParams,
    trials: &[SegTrial],
    train: &[usize],
    labels: &LabelSet,
) -> Result<crate::pipeline::segmentation::Segmenter, RetrainError> {
    params
        .fit(&annotated(trials, train), labels, &mut |_| {
            ControlFlow::Continue(())
        })
        .map_err(|e| fit_err(task, e))
}

fn seg_trials(items: &[&TrainItem], labels: &LabelSet) -> Result<Vec<SegTrial>, RetrainError> {
    items.iter().map(|i| seg_trial(i, labels)).collect()
}

fn annotated(trials: &[SegTrial], idx: &[usize]) -> Vec<SegTrial> {
    idx.iter()
        .filter(|&&i| trials[i].truth.is_some())
        .map(|&i| trials[i].clone())
        .collect()
}

/// One tap inside each manual segment of `truth` (labelled runs), at a uniformly drawn frame.
pub fn seeded_taps(truth: &[Option<usize>], rng: &mut impl Rng) -> Vec<Tap> {
    runs(truth)
        .into_iter()
        .filter_map(|(a, b, l)| {
            l.map(|label| Tap {
                frame: rng.gen_range(a..b),
                label,
            })
        })
        .collect()
}

/// A stable seed per session from the run's seed (FNV-1a of the id).
fn session_seed(seed: u64, id: &str) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325 ^ seed;
    for b in id.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    h
}

/// Boundary errors of tracks completed from taps: |start of the completed segment i+1 − start of
/// the manual segment i+1| over the manual tracks' internal boundaries, in seconds.
#[derive(Debug, Clone, Serialize)]
pub struct TapBoundaryErrors {
    pub boundaries: usize,
    pub mean_s: f64,
    pub median_s: f64,
    pub p90_s: f64,
    /// Share of boundaries within 0.5 s (the effort proxy's tolerance).
    pub within_0_5_s: f64,
}

fn boundary_summary(mut errs: Vec<f64>) -> TapBoundaryErrors {
    errs.sort_by(f64::total_cmp);
    let n = errs.len();
    let q = |p: f64| {
        if n == 0 {
            0.0
        } else {
            errs[((p * (n - 1) as f64).round() as usize).min(n - 1)]
        }
    };
    TapBoundaryErrors {
        boundaries: n,
        mean_s: if n == 0 {
            0.0
        } else {
            errs.iter().sum::<f64>() / n as f64
        },
        median_s: q(0.5),
        p90_s: q(0.9),
        within_0_5_s: if n == 0 {
            0.0
        } else {
            errs.iter().filter(|&&e| e <= 0.5).count() as f64 / n as f64
        },
    }
}

/// `evaluate --taps`: tracks completed from seeded taps (one per manual segment), held out.
#[derive(Debug, Clone, Serialize)]
pub struct TapsResult {
    pub task: String,
    pub method: String,
    pub protocol: String,
    pub seed: u64,
    pub pooled: Scores,
    pub boundary_errors: TapBoundaryErrors,
    /// Per fold: accuracy and mean boundary error.
    pub per_fold: Vec<(String, f64, f64)>,
    /// The reference without a model: edges midway between consecutive taps.
    pub midway: Scores,
    pub midway_boundary_errors: TapBoundaryErrors,
}

/// `evaluate --taps`: per fold the segmenter fitted on the training sessions completes each test
/// session's seeded taps by forced alignment (`Lattice::align_taps`).
#[allow(clippy::too_many_arguments)] // the method beside the folds, the review and the seed
pub fn evaluate_taps(
    task: &str,
    items: &[&TrainItem],
    protocol: Protocol,
    fs: &[Fold],
    config: &ReviewConfig,
    method: &str,
    params: &SegmentationParams,
    seed: u64,
    report: &mut dyn Report,
) -> Result<Option<TapsResult>, RetrainError> {
    let labels = surgeme_labels(items);
    let trials = seg_trials(items, &labels)?;
    go(report.stage(&format!("{method}: taps")))?;
    let (n, mut k) = (fs.len(), 0);
    type Pred = (ReviewTrial, ReviewTrial, Vec<f64>, Vec<f64>);
    let out = cross_val_predict::<_, _, RetrainError>(
        fs,
        |train| {
            k += 1;
            go(report.part(k, n))?;
            fit_fold(task, params, &trials, train, &labels).map(Some)
        },
        |m, i| -> Result<Option<Pred>, RetrainError> {
            let t = &trials[i];
            let Some(truth) = &t.truth else {
                return Ok(None);
            };
            let mut rng = ChaCha8Rng::seed_from_u64(session_seed(seed, &t.id));
            let taps = seeded_taps(truth, &mut rng);
            if taps.is_empty() {
                return Ok(None);
            }
            let lattice = m.lattice(&t.features).map_err(|e| fit_err(task, e))?;
            let segs = lattice
                .align_tap_segments(&taps)
                .map_err(|e| fit_err(task, format!("{}: {e}", t.id)))?;
            let mut pred = vec![None; t.features.rows()];
            for &(a, b, l) in &segs {
                pred[a..b].fill(Some(l));
            }
            // Midway edges between consecutive taps.
            let mut mid = vec![None; t.features.rows()];
            let mut sorted = taps.clone();
            sorted.sort_by_key(|t| t.frame);
            for (j, tp) in sorted.iter().enumerate() {
                let a = if j == 0 {
                    0
                } else {
                    (sorted[j - 1].frame + tp.frame).div_ceil(2)
                };
                let b = sorted
                    .get(j + 1)
                    .map_or(mid.len(), |n| (tp.frame + n.frame).div_ceil(2));
                mid[a..b].fill(Some(tp.label));
            }
            let manual: Vec<(usize, usize)> = runs(truth)
                .into_iter()
                .filter(|r| r.2.is_some())
                .map(|r| (r.0, r.1))
                .collect();
            let mid_segs: Vec<usize> = (1..sorted.len())
                .map(|j| (sorted[j - 1].frame + sorted[j].frame).div_ceil(2))
                .collect();
            let mut errs = Vec::new();
            let mut mid_errs = Vec::new();
            if segs.len() == manual.len() {
                for j in 1..manual.len() {
                    errs.push((segs[j].0 as f64 - manual[j].0 as f64).abs() / t.rate_hz);
                    mid_errs.push((mid_segs[j - 1] as f64 - manual[j].0 as f64).abs() / t.rate_hz);
                }
            }
            let row = |other: Vec<Option<usize>>| ReviewTrial {
                session: t.id.clone(),
                reference: truth.clone(),
                other,
                rate_hz: t.rate_hz,
                start_s: start_s(items[i], &t.times_ns),
            };
            Ok(Some((row(pred), row(mid), errs, mid_errs)))
        },
    )?;
    let mut tapped = Vec::new();
    let mut midway = Vec::new();
    let mut errs = Vec::new();
    let mut mid_errs = Vec::new();
    let mut per_fold = Vec::new();
    for fo in out {
        let mut fold_trials = Vec::new();
        let mut fold_errs = Vec::new();
        for (_, (a, b, e, me)) in fo.predictions {
            fold_trials.push(a.clone());
            tapped.push(a);
            midway.push(b);
            fold_errs.extend(e.iter().copied());
            errs.extend(e);
            mid_errs.extend(me);
        }
        if !fold_trials.is_empty() {
            let r = review(&fold_trials, &labels, config).map_err(|e| fit_err(task, e))?;
            let mean = if fold_errs.is_empty() {
                0.0
            } else {
                fold_errs.iter().sum::<f64>() / fold_errs.len() as f64
            };
            per_fold.push((fs[fo.fold].name.clone(), r.pooled.accuracy, mean));
        }
    }
    if tapped.is_empty() {
        return Ok(None);
    }
    let r = review(&tapped, &labels, config).map_err(|e| fit_err(task, e))?;
    let rm = review(&midway, &labels, config).map_err(|e| fit_err(task, e))?;
    Ok(Some(TapsResult {
        task: task.to_string(),
        method: method.to_string(),
        protocol: protocol.name().to_string(),
        seed,
        pooled: Scores::from_agreement(&r.pooled),
        boundary_errors: boundary_summary(errs),
        per_fold,
        midway: Scores::from_agreement(&rm.pooled),
        midway_boundary_errors: boundary_summary(mid_errs),
    }))
}

/// One point of the learning curve: models trained on `k` annotated trials of the other folds.
#[derive(Debug, Clone, Serialize)]
pub struct CurvePoint {
    pub k: usize,
    pub repeats: usize,
    /// Pooled over every fold and repeat.
    pub accuracy: f64,
    pub edit: f64,
    pub effort: f64,
    /// The fold with the largest effort (summed over its repeats).
    pub worst_fold: Option<(String, f64)>,
    /// Folds whose training set had fewer than k annotated trials (all of them were used).
    pub short_folds: usize,
    /// The grammar the models decoded with (`exemplars` with at most
    /// `pipeline::segmentation::EXEMPLAR_TRIALS` training trials, else `bigrams`).
    pub grammar: &'static str,
    /// The same models decoding with the other grammar, for comparison.
    pub other: Option<GrammarPoint>,
}

/// Scores of one grammar's decoding at one point of the learning curve.
#[derive(Debug, Clone, Serialize)]
pub struct GrammarPoint {
    pub grammar: &'static str,
    pub accuracy: f64,
    pub edit: f64,
    pub effort: f64,
    pub worst_fold: Option<(String, f64)>,
}

/// Per-fold effort, the pooled fraction and the worst fold.
#[derive(Default)]
struct FoldEfforts(Vec<(String, Effort)>);

impl FoldEfforts {
    fn add(&mut self, fold: &str, e: &Effort) {
        match self.0.iter_mut().find(|(f, _)| f == fold) {
            Some((_, fe)) => fe.add(e),
            None => self.0.push((fold.to_string(), *e)),
        }
    }
    fn pooled(&self) -> f64 {
        let mut total = Effort::default();
        for (_, e) in &self.0 {
            total.add(e);
        }
        total.fraction().unwrap_or(0.0)
    }
    fn worst(&self) -> Option<(String, f64)> {
        self.0
            .iter()
            .filter_map(|(f, e)| e.fraction().map(|x| (f.clone(), x)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
    }
}

/// `evaluate --learning-curve`: for each k, per fold and repeat, k annotated training trials drawn
/// (seeded) from the fold's training sessions; the model fitted on them labels the fold's test
/// sessions; accuracy, edit and effort (at `effort_tolerance_s`) pooled.
#[allow(clippy::too_many_arguments)] // the method beside the folds, the curve and the seed
pub fn learning_curve(
    task: &str,
    items: &[&TrainItem],
    fs: &[Fold],
    config: &ReviewConfig,
    params: &SegmentationParams,
    ks: &[usize],
    repeats: usize,
    seed: u64,
    effort_tolerance_s: f64,
    report: &mut dyn Report,
) -> Result<Vec<CurvePoint>, RetrainError> {
    let labels = surgeme_labels(items);
    let trials = seg_trials(items, &labels)?;
    let mut out = Vec::new();
    for &k in ks {
        go(report.stage(&format!("learning curve: {k} trials")))?;
        let mut all: Vec<ReviewTrial> = Vec::new();
        let mut all_ex: Vec<ReviewTrial> = Vec::new();
        let mut per_fold = FoldEfforts::default();
        let mut per_fold_ex = FoldEfforts::default();
        let mut short = 0;
        let mut grammar = "bigrams";
        let n = fs.len() * repeats.max(1);
        let mut step = 0;
        for rep in 0..repeats.max(1) {
            for (fi, fold) in fs.iter().enumerate() {
                step += 1;
                go(report.part(step, n))?;
                let mut pool: Vec<usize> = fold
                    .train
                    .iter()
                    .copied()
                    .filter(|&i| trials[i].truth.is_some())
                    .collect();
                if pool.is_empty() {
                    continue;
                }
                let mut rng = ChaCha8Rng::seed_from_u64(
                    seed ^ ((k as u64) << 32) ^ ((rep as u64) << 16) ^ fi as u64,
                );
                pool.shuffle(&mut rng);
                if pool.len() < k {
                    short += 1;
                }
                pool.truncate(k.max(1));
                let tr = annotated(&trials, &pool);
                let m = params
                    .fit(&tr, &labels, &mut |_| ControlFlow::Continue(()))
                    .map_err(|e| fit_err(task, format!("{k} trials, fold {}: {e}", fold.name)))?;
                let mut exemplars: Vec<Vec<usize>> = tr
                    .iter()
                    .filter_map(|t| t.truth.as_deref().map(label_sequence))
                    .collect();
                exemplars.sort();
                exemplars.dedup();
                grammar = if m.exemplars.is_empty() {
                    "bigrams"
                } else {
                    "exemplars"
                };
                for &i in &fold.test {
                    let t = &trials[i];
                    let Some(truth) = &t.truth else { continue };
                    let pred = m.segment(&t.features).map_err(|e| fit_err(task, e))?;
                    let row = |pred: Vec<usize>| ReviewTrial {
                        session: t.id.clone(),
                        reference: truth.clone(),
                        other: pred.into_iter().map(Some).collect(),
                        rate_hz: t.rate_hz,
                        start_s: start_s(items[i], &t.times_ns),
                    };
                    let effort = |trial: &ReviewTrial| {
                        correction_effort(
                            &trial.reference,
                            &trial.other,
                            trial.rate_hz,
                            effort_tolerance_s,
                        )
                    };
                    // The other grammar: bigrams where the model uses exemplars, else these.
                    let ex = if m.exemplars.is_empty() {
                        let lattice = m.lattice(&t.features).map_err(|e| fit_err(task, e))?;
                        decode_by_exemplars(&lattice, &exemplars)
                            .map(|(l, _)| l)
                            .unwrap_or_else(|| pred.clone())
                    } else {
                        m.segment_bigrams(&t.features)
                            .map_err(|e| fit_err(task, e))?
                    };
                    let trial = row(pred);
                    per_fold.add(&fold.name, &effort(&trial));
                    all.push(trial);
                    let trial = row(ex);
                    per_fold_ex.add(&fold.name, &effort(&trial));
                    all_ex.push(trial);
                }
            }
        }
        if all.is_empty() {
            continue;
        }
        let r = review(&all, &labels, config).map_err(|e| fit_err(task, e))?;
        let rx = review(&all_ex, &labels, config).map_err(|e| fit_err(task, e))?;
        out.push(CurvePoint {
            k,
            repeats: repeats.max(1),
            accuracy: r.pooled.accuracy,
            edit: r.pooled.edit,
            effort: per_fold.pooled(),
            worst_fold: per_fold.worst(),
            short_folds: short / repeats.max(1),
            grammar,
            other: Some(GrammarPoint {
                grammar: if grammar == "exemplars" {
                    "bigrams"
                } else {
                    "exemplars"
                },
                accuracy: rx.pooled.accuracy,
                edit: rx.pooled.edit,
                effort: per_fold_ex.pooled(),
                worst_fold: per_fold_ex.worst(),
            }),
        });
    }
    Ok(out)
}

/// The confidence of each segment of an automatic track from labels and label posteriors (for
/// callers that decoded with constraints).
pub fn confidences_percent(labels: &[usize], post: &[f64], n_labels: usize) -> Vec<u8> {
    segment_confidence(labels, post, n_labels)
        .iter()
        .map(|c| (c.confidence.clamp(0.0, 1.0) * 100.0).round() as u8)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeded_taps_fall_inside_each_manual_segment_and_reproduce() {
        let truth: Vec<Option<usize>> = [None, None]
            .into_iter()
            .chain([Some(0); 5])
            .chain([Some(1); 3])
            .chain([None])
            .chain([Some(0); 4])
            .collect();
        let taps = seeded_taps(&truth, &mut ChaCha8Rng::seed_from_u64(3));
        assert_eq!(taps.len(), 3);
        assert!((2..7).contains(&taps[0].frame) && taps[0].label == 0);
        assert!((7..10).contains(&taps[1].frame) && taps[1].label == 1);
        assert!((11..15).contains(&taps[2].frame) && taps[2].label == 0);
        assert_eq!(taps, seeded_taps(&truth, &mut ChaCha8Rng::seed_from_u64(3)));
    }

    #[test]
    fn boundary_summary_quantiles() {
        let s = boundary_summary(vec![0.1, 0.2, 0.3, 1.0]);
        assert_eq!(s.boundaries, 4);
        assert!((s.mean_s - 0.4).abs() < 1e-12);
        assert!((s.within_0_5_s - 0.75).abs() < 1e-12);
        assert_eq!(s.p90_s, 1.0);
    }
}
