//! The figures of `surgemark evaluate --plot`, from its cross-validated results: per test session one
//! ribbon figure (the manual labels, then each method's held-out labels with a strip where they disagree),
//! and per method one row-normalised confusion matrix.

use super::palette::{self, LabelStyle};
use super::spec::{
    ConfusionFigure, Ribbon, SessionFigure, frame_segments, frame_spans, layout, vocabulary_for,
};
use crate::annotate::vocab::Vocabularies;
use crate::pipeline::review::{NONE_LABEL, disagreements};
use crate::train::evaluate::MethodResult;

/// A figure's file stem: letters, digits, `-`, `_` and `.`; anything else becomes `_`.
pub fn file_stem(parts: &[&str]) -> String {
    parts
        .iter()
        .map(|p| {
            p.chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                        c
                    } else {
                        '_'
                    }
                })
                .collect::<String>()
        })
        .collect::<Vec<_>>()
        .join("-")
}

/// How each class name of a result is drawn: by its position in the vocabulary holding the names;
/// `(none)` (frames the method left unlabelled) and names outside it as unknown labels.
fn styles(r: &MethodResult, v: &Vocabularies) -> (Vec<String>, Vec<LabelStyle>) {
    let names = r
        .review
        .as_ref()
        .map(|x| x.labels.clone())
        .unwrap_or_default();
    let vocab = vocabulary_for(v, &names);
    let styles = names
        .iter()
        .map(|n| {
            if n == NONE_LABEL {
                palette::label_style(None)
            } else {
                palette::label_style(vocab.and_then(|voc| voc.index_of(n)))
            }
        })
        .collect();
    (names, styles)
}

/// One ribbon figure per test session of a task, named `<task>-<session>-ribbons`: the manual labels and,
/// per method, its labels with their disagreements. Results of several tasks give figures for each.
pub fn ribbon_figures(results: &[MethodResult], v: &Vocabularies) -> Vec<(String, SessionFigure)> {
    // (task, session) in first-seen order, with the rows found for it and its time span.
    type Rows = ((String, String), Vec<Ribbon>, f64, f64);
    let mut figs: Vec<Rows> = Vec::new();
    for r in results {
        let (names, st) = styles(r, v);
        let style_of = |c: usize| {
            st.get(c)
                .copied()
                .unwrap_or_else(|| palette::label_style(None))
        };
        for t in &r.trials {
            let key = (r.task.clone(), t.session.clone());
            let end = t.start_s + t.reference.len().max(t.other.len()) as f64 / t.rate_hz.max(1e-9);
            let i = match figs.iter().position(|(k, ..)| *k == key) {
                Some(i) => i,
                None => {
                    figs.push((
                        key,
                        vec![Ribbon {
                            name: "manual".to_string(),
                            automatic: false,
                            segments: frame_segments(
                                &t.reference,
                                t.start_s,
                                t.rate_hz,
                                &names,
                                &style_of,
                            ),
                            mismatches: None,
                        }],
                        t.start_s,
                        end,
                    ));
                    figs.len() - 1
                }
            };
            let (_, rows, t0, t1) = &mut figs[i];
            *t0 = t0.min(t.start_s);
            *t1 = t1.max(end);
            rows.push(Ribbon {
                name: r.method.clone(),
                automatic: true,
                segments: frame_segments(&t.other, t.start_s, t.rate_hz, &names, &style_of),
                mismatches: Some(frame_spans(
                    &disagreements(&t.reference, &t.other),
                    t.start_s,
                    t.rate_hz,
                )),
            });
        }
    }
    figs.into_iter()
        .map(|((task, session), ribbons, t0, t1)| {
            let strips = ribbons.iter().filter(|r| r.mismatches.is_some()).count();
            let fig = SessionFigure {
                title: format!("{session} · {task}: manual and held-out automatic labels"),
                width: 1400,
                height: layout::default_height(0, ribbons.len(), strips),
                t0_s: t0,
                t1_s: if t1 > t0 { t1 } else { t0 + 1.0 },
                x_label: "time (s) from the session start".to_string(),
                panels: Vec::new(),
                ribbons,
            };
            (file_stem(&[&task, &session, "ribbons"]), fig)
        })
        .collect()
}

/// The pooled confusion matrix of a result over the classes that occur, named
/// `<task>-<method>-confusion`; `None` for a result without a review.
pub fn confusion_figure(r: &MethodResult) -> Option<(String, ConfusionFigure)> {
    let rv = r.review.as_ref()?;
    let present: Vec<usize> = rv
        .pooled
        .per_class
        .iter()
        .filter(|c| c.support > 0 || c.predicted > 0)
        .map(|c| c.class)
        .collect();
    let labels: Vec<String> = present
        .iter()
        .map(|&i| rv.labels.get(i).cloned().unwrap_or_else(|| i.to_string()))
        .collect();
    let counts: Vec<Vec<u64>> = present
        .iter()
        .map(|&i| {
            present
                .iter()
                .map(|&j| rv.pooled.confusion.count(i, j))
                .collect()
        })
        .collect();
    let side = (present.len() as u32 * 60 + 170).clamp(420, 1600);
    let fig = ConfusionFigure {
        title: format!(
            "{} · {} · {}: frames of {} sessions",
            r.task,
            r.method,
            r.protocol,
            rv.per_session.len()
        ),
        width: side,
        height: side,
        labels,
        counts,
        row_title: "manual label".to_string(),
        column_title: format!("{} label", r.method),
    };
    Some((file_stem(&[&r.task, &r.method, "confusion"]), fig))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stems_are_safe_file_names() {
        assert_eq!(
            file_stem(&["suturing", "rs 001 PSM1", "ribbons"]),
            "suturing-rs_001_PSM1-ribbons"
        );
        assert_eq!(file_stem(&["a/b", "..x"]), "a_b-..x");
    }
}
