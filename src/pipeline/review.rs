//! Agreement review: automatic against manual labels, or one annotator against another, per session
//! and over all sessions — both pooled (counts summed over sessions, then scored) and as the mean of
//! the per-session scores; every report says which it shows.
//!
//! Scores come from `core::metrics` (frame accuracy, per-class and macro F1, Cohen's kappa, edit
//! score, F1@{10,25,50}, boundary precision/recall/F1 within a tolerance in seconds, confusion
//! matrix). Frames the reference leaves unlabelled are not scored; frames the reference labels and
//! the other labelling leaves unlabelled count as the class `(none)`, i.e. as disagreements.

use crate::annotate::Track;
use crate::core::metrics::{Aggregation, Agreement, AgreementConfig, MetricsError, Tolerance};
use crate::pipeline::labels::{LabelSet, frame_labels};
use serde::{Deserialize, Serialize};

/// Name of the pseudo-class for frames one labelling leaves unlabelled.
pub const NONE_LABEL: &str = "(none)";

/// One session's two labellings on the same frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReviewTrial {
    pub session: String,
    /// Reference (manual) label per frame.
    pub reference: Vec<Option<usize>>,
    /// The other labelling (automatic, or the second annotator).
    pub other: Vec<Option<usize>>,
    pub rate_hz: f64,
    /// Seconds from the session's start to frame 0 (frame i is at `start_s + i / rate_hz`), where
    /// figures draw the frames (`evaluate --plot`).
    pub start_s: f64,
}

/// Review parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReviewConfig {
    /// Boundary tolerance in seconds.
    pub tolerance_s: f64,
}

impl Default for ReviewConfig {
    fn default() -> Self {
        ReviewConfig { tolerance_s: 1.0 }
    }
}

/// Headline scores as fractions in [0, 1] (the JSON of `surgemark evaluate`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    pub accuracy: f64,
    pub macro_f1: f64,
    pub kappa: f64,
    pub edit: f64,
    pub f1_10: f64,
    pub f1_25: f64,
    pub f1_50: f64,
    pub boundary_precision: f64,
    pub boundary_recall: f64,
    pub boundary_f1: f64,
}

impl Scores {
    pub fn from_agreement(a: &Agreement) -> Scores {
        Scores {
            accuracy: a.accuracy,
            macro_f1: a.macro_f1,
            kappa: a.kappa,
            edit: a.edit,
            f1_10: a.f1_at(0.1).unwrap_or(0.0),
            f1_25: a.f1_at(0.25).unwrap_or(0.0),
            f1_50: a.f1_at(0.5).unwrap_or(0.0),
            boundary_precision: a.boundary.precision,
            boundary_recall: a.boundary.recall,
            boundary_f1: a.boundary.f1,
        }
    }
}

/// The review of a set of sessions.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Review {
    /// Class names (index = class id of the confusion matrix); may end with [`NONE_LABEL`].
    pub labels: Vec<String>,
    pub tolerance_s: f64,
    pub per_session: Vec<(String, Agreement)>,
    /// Counts summed over sessions, then scored.
    pub pooled: Agreement,
    /// Scores per session, averaged with equal weight.
    pub mean_per_session: Agreement,
}

/// Encode both labellings, dropping frames the reference leaves unlabelled.
fn encode(t: &ReviewTrial, none_id: usize) -> (Vec<usize>, Vec<usize>) {
    let n = t.reference.len().min(t.other.len());
    let mut r = Vec::with_capacity(n);
    let mut o = Vec::with_capacity(n);
    for i in 0..n {
        if let Some(a) = t.reference[i] {
            r.push(a);
            o.push(t.other[i].unwrap_or(none_id));
        }
    }
    (r, o)
}

/// Score `trials` (class ids index into `labels`).
pub fn review(
    trials: &[ReviewTrial],
    labels: &LabelSet,
    config: &ReviewConfig,
) -> Result<Review, MetricsError> {
    let none_id = labels.len();
    let encoded: Vec<(Vec<usize>, Vec<usize>)> =
        trials.iter().map(|t| encode(t, none_id)).collect();
    let uses_none = encoded.iter().any(|(_, o)| o.contains(&none_id));
    let mut names = labels.names.clone();
    if uses_none {
        names.push(NONE_LABEL.to_string());
    }
    let rate = trials
        .iter()
        .map(|t| t.rate_hz)
        .find(|r| *r > 0.0)
        .unwrap_or(30.0);
    let metric_config = |rate_hz: f64| AgreementConfig {
        n_classes: Some(names.len()),
        background: Vec::new(),
        overlaps: vec![0.1, 0.25, 0.5],
        tolerance: Tolerance::Seconds {
            seconds: config.tolerance_s,
            frame_rate: if rate_hz > 0.0 { rate_hz } else { rate },
        },
        trim_boundaries: true,
    };
    let kept: Vec<usize> = (0..trials.len())
        .filter(|&i| !encoded[i].0.is_empty())
        .collect();
    if kept.is_empty() {
        return Err(MetricsError::NoTrials);
    }
    let mut per_session = Vec::new();
    for &i in &kept {
        let (r, o) = &encoded[i];
        let a = crate::core::metrics::agreement(
            &[(r.as_slice(), o.as_slice())],
            &metric_config(trials[i].rate_hz),
            Aggregation::Pooled,
        )?;
        per_session.push((trials[i].session.clone(), a));
    }
    let pairs: Vec<(&[usize], &[usize])> = kept
        .iter()
        .map(|&i| (encoded[i].0.as_slice(), encoded[i].1.as_slice()))
        .collect();
    let pooled =
        crate::core::metrics::agreement(&pairs, &metric_config(rate), Aggregation::Pooled)?;
    let mean_per_session =
        crate::core::metrics::agreement(&pairs, &metric_config(rate), Aggregation::MeanPerTrial)?;
    Ok(Review {
        labels: names,
        tolerance_s: config.tolerance_s,
        per_session,
        pooled,
        mean_per_session,
    })
}

/// A review trial from two tracks of one session sampled at `times_ns` (the session's frames).
pub fn trial_from_tracks(
    session: &str,
    session_start_ns: i64,
    times_ns: &[i64],
    rate_hz: f64,
    reference: &Track,
    other: &Track,
    labels: &LabelSet,
) -> ReviewTrial {
    ReviewTrial {
        session: session.to_string(),
        reference: frame_labels(times_ns, reference, labels),
        other: frame_labels(times_ns, other, labels),
        rate_hz,
        start_s: times_ns
            .first()
            .map_or(0.0, |&t| (t - session_start_ns) as f64 * 1e-9),
    }
}

/// Frame ranges `[start, end)` where the two labellings disagree (reference labelled), for
/// highlighting on the tracks and the jump-to-next-disagreement key.
pub fn disagreements(reference: &[Option<usize>], other: &[Option<usize>]) -> Vec<(usize, usize)> {
    let n = reference.len().min(other.len());
    let mut out = Vec::new();
    let mut start: Option<usize> = None;
    for i in 0..=n {
        let differs = i < n && reference[i].is_some() && reference[i] != other[i];
        match (differs, start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                out.push((s, i));
                start = None;
            }
            _ => {}
        }
    }
    out
}

/// Spans `[start, end)` where `other` disagrees with `reference` (reference labelled, other unlabelled
/// or labelled differently), from the segments' boundaries.
pub fn disagreement_spans(reference: &Track, other: &Track) -> Vec<(i64, i64)> {
    let mut b: Vec<i64> = reference
        .segments
        .iter()
        .chain(&other.segments)
        .flat_map(|s| [s.start_ns, s.end_ns])
        .collect();
    b.sort_unstable();
    b.dedup();
    fn label(t: &Track, x: i64) -> Option<&str> {
        t.segment_at(x).map(|i| t.segments[i].label.as_str())
    }
    let mut out: Vec<(i64, i64)> = Vec::new();
    for w in b.windows(2) {
        let (a, e) = (w[0], w[1]);
        let r = label(reference, a);
        if r.is_some() && r != label(other, a) {
            match out.last_mut() {
                Some(last) if last.1 == a => last.1 = e,
                _ => out.push((a, e)),
            }
        }
    }
    out
}

/// A readable report: headline scores per session and for the whole set, the per-class F1 and the
/// confusion matrix.
pub fn format_review(title: &str, r: &Review) -> String {
    format_review_marked(title, r, &[])
}

/// As [`format_review`], with a last column `scored` saying per session row how its score was
/// obtained (`marks[i]` for `r.per_session[i]`: "held out", "in-sample"); the POOLED and MEAN rows
/// get the common word, or "mixed". Without marks, no column.
pub fn format_review_marked(title: &str, r: &Review, marks: &[&str]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "{title}");
    let marked = !marks.is_empty();
    let _ = write!(
        s,
        "{:<28} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7}",
        "session", "acc", "F1mac", "kappa", "edit", "F1@10", "F1@25", "F1@50", "bndF1"
    );
    if marked {
        let _ = write!(s, "  scored");
    }
    let _ = writeln!(s);
    let row = |s: &mut String, name: &str, a: &Agreement, mark: Option<&str>| {
        let x = Scores::from_agreement(a);
        let _ = write!(
            s,
            "{:<28} {:>7.3} {:>7.3} {:>7.3} {:>7.3} {:>7.3} {:>7.3} {:>7.3} {:>7.3}",
            name, x.accuracy, x.macro_f1, x.kappa, x.edit, x.f1_10, x.f1_25, x.f1_50, x.boundary_f1
        );
        if let Some(m) = mark {
            let _ = write!(s, "  {m}");
        }
        let _ = writeln!(s);
    };
    for (i, (name, a)) in r.per_session.iter().enumerate() {
        let mark = marked.then(|| marks.get(i).copied().unwrap_or("?"));
        row(&mut s, name, a, mark);
    }
    let common = marked.then(|| match marks.first() {
        Some(m) if marks.iter().all(|x| x == m) && marks.len() >= r.per_session.len() => *m,
        _ => "mixed",
    });
    row(&mut s, "POOLED (counts summed)", &r.pooled, common);
    row(&mut s, "MEAN per session", &r.mean_per_session, common);
    let _ = writeln!(
        s,
        "boundary tolerance {:.2} s; edit and F1 as fractions",
        r.tolerance_s
    );
    let _ = writeln!(s, "per-class F1 (pooled):");
    for c in &r.pooled.per_class {
        if c.support > 0 || c.predicted > 0 {
            let _ = writeln!(
                s,
                "  {:<16} F1 {:>6} support {:>7} predicted {:>7}",
                r.labels.get(c.class).map(String::as_str).unwrap_or("?"),
                c.f1.map_or("-".to_string(), |f| format!("{f:.3}")),
                c.support,
                c.predicted
            );
        }
    }
    let _ = writeln!(s, "confusion (rows = reference, columns = other):");
    let present: Vec<usize> = r
        .pooled
        .per_class
        .iter()
        .filter(|c| c.support > 0 || c.predicted > 0)
        .map(|c| c.class)
        .collect();
    let _ = write!(s, "  {:<16}", "");
    for &j in &present {
        let _ = write!(s, " {:>8}", short_name(&r.labels, j));
    }
    let _ = writeln!(s);
    for &i in &present {
        let _ = write!(s, "  {:<16}", short_name(&r.labels, i));
        for &j in &present {
            let _ = write!(s, " {:>8}", r.pooled.confusion.count(i, j));
        }
        let _ = writeln!(s);
    }
    s
}

fn short_name(labels: &[String], i: usize) -> String {
    let n = labels.get(i).map(String::as_str).unwrap_or("?");
    n.chars().take(8).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disagreement_ranges() {
        let r = [Some(0), Some(0), Some(1), Some(1), None, Some(2)];
        let o = [Some(0), Some(1), Some(1), Some(0), Some(0), None];
        assert_eq!(disagreements(&r, &o), [(1, 2), (3, 4), (5, 6)]);
    }

    #[test]
    fn identical_labellings_score_one_and_gaps_count_as_none() {
        let labels = LabelSet::new(["a", "b"]);
        let seq: Vec<Option<usize>> = (0..60).map(|i| Some(usize::from(i >= 30))).collect();
        let t = ReviewTrial {
            session: "s".into(),
            reference: seq.clone(),
            other: seq.clone(),
            rate_hz: 30.0,
            start_s: 0.0,
        };
        let r = review(&[t], &labels, &ReviewConfig::default()).expect("review");
        assert_eq!(r.pooled.accuracy, 1.0);
        assert_eq!(r.pooled.edit, 1.0);
        assert_eq!(r.labels, ["a", "b"]);
        let mut other = seq.clone();
        other[0..15].iter_mut().for_each(|x| *x = None);
        let t = ReviewTrial {
            session: "s".into(),
            reference: seq,
            other,
            rate_hz: 30.0,
            start_s: 0.0,
        };
        let r = review(&[t], &labels, &ReviewConfig::default()).expect("review");
        assert!((r.pooled.accuracy - 0.75).abs() < 1e-12);
        assert_eq!(r.labels.last().map(String::as_str), Some(NONE_LABEL));
        let text = format_review("t", &r);
        assert!(text.contains("POOLED"), "{text}");
        assert!(!text.contains("scored"), "{text}");
        let marked = format_review_marked("t", &r, &["held out"]);
        let lines: Vec<&str> = marked.lines().collect();
        assert!(lines[1].ends_with("  scored"), "{marked}");
        assert!(
            lines[2].starts_with("s ") && lines[2].ends_with("  held out"),
            "{marked}"
        );
        assert!(lines[3].starts_with("POOLED") && lines[3].ends_with("  held out"));
        // Without the column the rows are the same up to it.
        assert_eq!(text.lines().nth(2), lines[2].strip_suffix("  held out"));
    }
}
