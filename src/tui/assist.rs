//! The model annotates with you, in the TUI (issue #28): tap mode (a gesture's key once inside each
//! gesture; the model places the edges) and corrections that propagate (after a manual edit the
//! automatic track re-decodes with every manual segment and tap clamped). Part of [`App::update`]:
//! the per-session lattices come from the retrain job (`ml::RetrainDone::assist`, scored in the
//! background); here they are only decoded, which takes milliseconds.

use super::app::{App, Effect, LoadState};
use crate::annotate::{Edit, SURGEME_TRACK, Segment, Track, TrackKind};
use crate::pipeline::assist::SessionAssist;
use crate::train::retrain::AUTO_SURGEME_TRACK;
use std::sync::Arc;

pub use crate::train::desk::{Marks, SessionFacts, TAP_TRACK, labelled_fraction};

/// Duration-weighted mean confidence (0..1) of an automatic track, if it has confidences.
pub fn mean_confidence(t: &Track) -> Option<f64> {
    if t.confidence.len() != t.segments.len() || t.segments.is_empty() {
        return None;
    }
    let (mut num, mut den) = (0.0, 0.0);
    for (s, &c) in t.segments.iter().zip(&t.confidence) {
        let w = (s.end_ns - s.start_ns).max(1) as f64;
        num += w * f64::from(c) / 100.0;
        den += w;
    }
    Some(num / den)
}

/// One row of the session list's "what to do next".
#[derive(Debug, Clone, PartialEq)]
pub struct SessionRow {
    /// "manual", "automatic" or "none".
    pub state: &'static str,
    pub labelled: Option<f64>,
    pub confidence: Option<f64>,
    pub surgeon: Option<String>,
    /// Active annotation time so far (the annotation's work log), once the session is loaded.
    pub active_s: Option<f64>,
}

/// A session's lattice and the annotator's marks when it arrived (their automatic track is the
/// job's own; back at these marks, e.g. after undo, that track is restored).
#[derive(Debug, Clone)]
pub struct AssistSession {
    pub assist: Arc<SessionAssist>,
    pub base: Marks,
}

impl App {
    /// What the session list shows for entry `i`.
    pub fn session_row(&self, i: usize) -> SessionRow {
        let e = &self.sessions[i];
        let (id, annotation, range) = match &e.state {
            LoadState::Ready(d) => (
                d.session.meta.id.clone(),
                Some(&d.annotation),
                d.session.time_range(),
            ),
            _ => (e.name.clone(), None, None),
        };
        let facts = self.ml.facts.get(&id);
        let labelled = match annotation.and_then(|a| a.track(SURGEME_TRACK)) {
            Some(t) => Some(labelled_fraction(t, range)),
            None if annotation.is_some() => Some(0.0),
            None => facts.map(|f| f.labelled),
        };
        let auto = self
            .ml
            .auto_tracks
            .get(&id)
            .and_then(|ts| ts.iter().find(|t| t.name == AUTO_SURGEME_TRACK));
        let state = if labelled.is_some_and(|l| l > 0.0) {
            "manual"
        } else if auto.is_some() {
            "automatic"
        } else {
            "none"
        };
        SessionRow {
            state,
            labelled,
            confidence: auto.and_then(mean_confidence),
            surgeon: facts.and_then(|f| f.surgeon.clone()),
            active_s: annotation.map(|a| a.work.active_ms as f64 / 1000.0),
        }
    }

    /// Session entries in the order the list shows them: by name, or most useful to annotate
    /// next (`pipeline::assist::suggestion_order`) when sorted so.
    pub fn session_order(&self) -> Vec<usize> {
        if !self.sessions_by_suggestion {
            return (0..self.sessions.len()).collect();
        }
        self.suggestion_order()
    }

    pub fn suggestion_order(&self) -> Vec<usize> {
        let candidates: Vec<crate::pipeline::assist::Candidate> = (0..self.sessions.len())
            .map(|i| {
                let r = self.session_row(i);
                crate::pipeline::assist::Candidate {
                    id: self.sessions[i].name.clone(),
                    surgeon: r.surgeon,
                    labelled: r.labelled.unwrap_or(0.0),
                    confidence: r.confidence,
                }
            })
            .collect();
        crate::pipeline::assist::suggestion_order(&candidates)
    }

    /// The one session the status line suggests: the most useful to annotate next that has an
    /// automatic track and is not fully labelled.
    pub fn suggested_session(&self) -> Option<usize> {
        self.suggestion_order().into_iter().find(|&i| {
            let r = self.session_row(i);
            r.confidence.is_some() && r.labelled.unwrap_or(0.0) < 0.999
        })
    }

    /// Re-decode the automatic surgeme track of session `i` from its marks (or restore the job's
    /// track when the marks are back where they were). Returns the time it took, for the status.
    pub(crate) fn propagate(&mut self, i: usize) -> Option<std::time::Duration> {
        let started = std::time::Instant::now();
        let e = self.sessions.get(i)?;
        let LoadState::Ready(d) = &e.state else {
            return None;
        };
        let id = d.session.meta.id.clone();
        let a = self.ml.assist.get(&id)?.clone();
        let marks = Marks::of(&d.annotation);
        if marks == a.base {
            self.attach_auto(i);
            return Some(started.elapsed());
        }
        let manual: Vec<(i64, i64, &str)> = marks
            .manual
            .iter()
            .map(|(s, e, l)| (*s, *e, l.as_str()))
            .collect();
        let taps: Vec<(i64, &str)> = marks.taps.iter().map(|(t, l)| (*t, l.as_str())).collect();
        let decoded = match a.assist.redecode(&manual, &taps) {
            Ok(x) => x,
            Err(msg) => {
                self.error(msg);
                return None;
            }
        };
        let mut t = Track::new(AUTO_SURGEME_TRACK, TrackKind::Surgeme, "jigsaws");
        t.read_only = true;
        t.segments = decoded
            .segments
            .into_iter()
            .map(|(s, e, l)| Segment::new(s, e, l))
            .collect();
        t.confidence = decoded.confidence;
        let LoadState::Ready(d) = &mut self.sessions[i].state else {
            return None;
        };
        match d
            .read_only_tracks
            .iter_mut()
            .find(|x| x.name == AUTO_SURGEME_TRACK)
        {
            Some(x) => *x = t,
            None => d.read_only_tracks.insert(0, t),
        }
        self.dirty = true;
        Some(started.elapsed())
    }

    /// The time a tap made now stands for: the cursor, or one reaction time before it while
    /// playback runs.
    fn tap_time(&self) -> Option<i64> {
        let d = self.doc()?;
        Some(match &d.playback {
            Some(p) if p.playing => (d.view.cursor - self.config.reaction_ns).max(d.start),
            _ => d.view.cursor,
        })
    }

    /// The taps track's segments after `f`, as one edit (a new track the first time).
    fn edit_taps(&mut self, f: impl FnOnce(&mut Vec<Segment>), fx: &mut Vec<Effect>) -> bool {
        let Some(d) = self.doc() else { return false };
        let edit = match d.annotation.track(TAP_TRACK) {
            Some(t) => {
                let mut segs = t.segments.clone();
                f(&mut segs);
                segs.sort_by_key(|s| s.start_ns);
                Edit::ReplaceSegments {
                    track: TAP_TRACK.to_string(),
                    segments: segs,
                }
            }
            None => {
                let mut t = Track::new(TAP_TRACK, TrackKind::Free, "jigsaws");
                f(&mut t.segments);
                Edit::AddTrack { track: t }
            }
        };
        self.apply_edit(edit, fx)
    }

    /// A gesture key in tap mode: a tap at the cursor (a tap already there is relabelled).
    pub(crate) fn tap(&mut self, label: String, fx: &mut Vec<Effect>) {
        let Some(t) = self.tap_time() else { return };
        let l = label.clone();
        if self.edit_taps(
            move |segs| {
                segs.retain(|s| s.start_ns != t);
                segs.push(Segment::new(t, t + 1, l));
            },
            fx,
        ) {
            let at = self.doc().map(|d| d.rel_s(t)).unwrap_or(0.0);
            let n = self
                .doc()
                .and_then(|d| d.annotation.track(TAP_TRACK))
                .map_or(0, |t| t.segments.len());
            let how = if self
                .doc()
                .is_some_and(|d| self.ml.assist.contains_key(&d.session.meta.id))
            {
                "the model places the edges"
            } else {
                "edges follow once a model has scored this session (r retrains)"
            };
            self.info(format!("tap {label} at {at:.2} s ({n} taps; {how})"));
        }
    }

    /// Index of the tap nearest the cursor.
    fn nearest_tap(&self) -> Option<(usize, i64)> {
        let d = self.doc()?;
        let c = d.view.cursor;
        let t = d.annotation.track(TAP_TRACK)?;
        t.segments
            .iter()
            .enumerate()
            .min_by_key(|(_, s)| (s.start_ns - c).abs())
            .map(|(i, s)| (i, s.start_ns))
    }

    pub(crate) fn tap_delete(&mut self, fx: &mut Vec<Effect>) {
        let Some((k, t)) = self.nearest_tap() else {
            self.error("no taps to delete");
            return;
        };
        if self.edit_taps(
            move |segs| {
                segs.remove(k);
            },
            fx,
        ) {
            let at = self.doc().map(|d| d.rel_s(t)).unwrap_or(0.0);
            self.info(format!("tap at {at:.2} s deleted (u undoes)"));
        }
    }

    /// Move the tap nearest the cursor by one plot column (later if `later`), and the cursor with it.
    pub(crate) fn tap_move(&mut self, later: bool, fx: &mut Vec<Effect>) {
        let Some((_, t)) = self.nearest_tap() else {
            self.error("no taps to move");
            return;
        };
        let Some(d) = self.doc() else { return };
        let step = ((d.view.t1 - d.view.t0) / self.columns().max(1) as i64).max(1);
        let to = (if later { t + step } else { t - step }).clamp(d.start, d.end - 2);
        if self.edit_taps(
            move |segs| {
                segs.retain(|s| s.start_ns != to);
                if let Some(s) = segs.iter_mut().find(|s| s.start_ns == t) {
                    *s = Segment::new(to, to + 1, s.label.clone());
                }
            },
            fx,
        ) {
            if let Some(d) = self.doc_mut() {
                d.view.cursor = to;
            }
            let at = self.doc().map(|d| d.rel_s(to)).unwrap_or(0.0);
            self.info(format!("tap moved to {at:.2} s"));
        }
    }

    pub(crate) fn toggle_tap_mode(&mut self) {
        let has = {
            let Some(d) = self.doc() else { return };
            self.ml.assist.contains_key(&d.session.meta.id)
        };
        let Some(d) = self.doc_mut() else { return };
        d.tap_mode = !d.tap_mode;
        let on = d.tap_mode;
        self.info(if !on {
            "tap mode off: gesture keys label segments again".to_string()
        } else if has {
            "tap mode: press a gesture's key once anywhere inside each gesture; the model places the edges (g x deletes the nearest tap, { } move it)".to_string()
        } else {
            "tap mode: taps are kept; edges follow once a model has scored this session (r retrains)".to_string()
        });
    }
}
