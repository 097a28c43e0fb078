//! Actions on the open session: moving around, editing the active track through the annotation history,
//! template and playback marking. Part of [`App::update`]; every edit goes through `annotate::History`, is
//! journalled and saved.

use super::app::{App, Doc, Effect, LabelTarget, follow_cursor, set_window, zoom};
use super::mark::{Marker, Playback, TemplateRun};
use crate::annotate::edit::{boundary_range, nearest_boundary};
use crate::annotate::journal::JournalOp;
use crate::annotate::vocab::Vocabularies;
use crate::annotate::{Edit, Neighbour, Segment, Track, TrackKind};
use crate::keymap::Action;
use crate::session::SessionMeta;

/// Seconds since the session start, for messages.
fn secs(d: &Doc, t: i64) -> String {
    format!("{:.3} s", d.rel_s(t))
}

/// First boundary (segment start or end) after `c`.
pub fn next_boundary(t: &Track, c: i64) -> Option<i64> {
    let i = t.segments.partition_point(|s| s.end_ns <= c);
    t.segments
        .get(i)
        .map(|s| if s.start_ns > c { s.start_ns } else { s.end_ns })
}

/// Last boundary before `c`.
pub fn prev_boundary(t: &Track, c: i64) -> Option<i64> {
    let j = t.segments.partition_point(|s| s.start_ns < c);
    let s = t.segments.get(j.checked_sub(1)?)?;
    Some(if s.end_ns < c { s.end_ns } else { s.start_ns })
}

/// Start of the first segment starting after `c`.
pub fn next_segment(t: &Track, c: i64) -> Option<i64> {
    let i = t.segments.partition_point(|s| s.start_ns <= c);
    t.segments.get(i).map(|s| s.start_ns)
}

/// Start of the last segment starting before `c`.
pub fn prev_segment(t: &Track, c: i64) -> Option<i64> {
    let j = t.segments.partition_point(|s| s.start_ns < c);
    t.segments.get(j.checked_sub(1)?).map(|s| s.start_ns)
}

/// The session's task: from its metadata, else from a JIGSAWS-style id (`Suturing_B001` → `suturing`,
/// `Knot_Tying_E003` → `knot_tying`) when that names the task of a template.
pub fn session_task(meta: &SessionMeta, vocab: &Vocabularies) -> Option<String> {
    if let Some(t) = &meta.task {
        return Some(t.clone());
    }
    let id = meta.id.to_ascii_lowercase().replace(['-', ' '], "_");
    vocab
        .templates()
        .iter()
        .map(|t| t.task.to_ascii_lowercase())
        .filter(|task| id.starts_with(task.as_str()))
        .max_by_key(|task| task.len())
}

impl App {
    /// Column width in ns at the current zoom (at least 1).
    fn column_ns(&self) -> i64 {
        let cols = self.columns() as i64;
        self.doc()
            .map(|d| ((d.view.t1 - d.view.t0) / cols.max(1)).max(1))
            .unwrap_or(1)
    }

    pub(crate) fn move_cursor_to(&mut self, t: i64) {
        let cols = self.columns();
        if let Some(d) = self.doc_mut() {
            d.view.cursor = t.clamp(d.start, d.end - 1);
            follow_cursor(d, cols);
        }
    }

    /// Apply an edit through the history; journal and save it. Returns false (and says why) if refused.
    pub(crate) fn apply_edit(&mut self, edit: Edit, fx: &mut Vec<Effect>) -> bool {
        let Some(i) = self.current else { return false };
        if self.still_loading() {
            return false;
        }
        let Some(d) = self.doc_mut() else {
            return false;
        };
        match d.history.apply(&mut d.annotation, edit.clone()) {
            Ok(()) => {
                fx.push(Effect::Journal {
                    session: i,
                    op: JournalOp::Edit { edit },
                });
                self.changed(fx);
                true
            }
            Err(e) => {
                self.error(e.to_string());
                false
            }
        }
    }

    /// True (and says so) while the current session is a first look at a long recording: the annotation file
    /// opens, with its journal, when the whole recording is in.
    fn still_loading(&mut self) -> bool {
        let Some(f) = self.doc().and_then(|d| d.loading) else {
            return false;
        };
        self.error(format!(
            "still loading ({:.0}%): editing starts when the whole recording is in",
            f * 100.0
        ));
        true
    }

    /// After any change of the annotation: a new generation to save.
    fn changed(&mut self, fx: &mut Vec<Effect>) {
        let Some(i) = self.current else { return };
        let Some(d) = self.doc_mut() else { return };
        d.annotation.work.edits += 1;
        d.push_save(i, false, fx);
        self.ml_changed(fx);
    }

    /// The editable track actions apply to: the marker's while marking, else the active one.
    fn edit_track(&mut self) -> Option<String> {
        let d = self.doc()?;
        if let Some(m) = &d.marker {
            return Some(m.track.clone());
        }
        match d.active_track() {
            Some(t) if t.read_only => {
                let msg = format!("track {} is read-only (automatic results)", t.name);
                self.error(msg);
                None
            }
            Some(t) => Some(t.name.clone()),
            None => {
                self.error("there is no track: add a tier with T");
                None
            }
        }
    }

    /// Index of the segment under the cursor on `track`.
    fn segment_at_cursor(&mut self, track: &str) -> Option<usize> {
        let d = self.doc()?;
        let t = d.annotation.track(track)?;
        let found = t.segment_at(d.view.cursor);
        if found.is_none() {
            let msg = format!(
                "no segment of {track} at the cursor ({})",
                secs(d, d.view.cursor)
            );
            self.error(msg);
        }
        found
    }

    /// Resolve a label number (1-based) in the vocabulary of the track being edited.
    fn label_number(&mut self, n: u32) -> Option<String> {
        let track = self.edit_track()?;
        let d = self.doc()?;
        let vocab_name = d.annotation.track(&track)?.vocabulary.clone();
        match self.vocab.vocabulary(&vocab_name) {
            Some(v) => match (n as usize).checked_sub(1).and_then(|i| v.labels.get(i)) {
                Some(l) => Some(l.name.clone()),
                None => {
                    self.error(format!(
                        "{} has {} labels: there is no label {n}",
                        v.display,
                        v.labels.len()
                    ));
                    None
                }
            },
            None => {
                self.error(format!(
                    "track {track} has no vocabulary: pick or type a label with the label picker"
                ));
                None
            }
        }
    }

    /// A label chosen by key or picker, for what it was meant for.
    pub(crate) fn label_chosen(
        &mut self,
        target: LabelTarget,
        label: String,
        fx: &mut Vec<Effect>,
    ) {
        match target {
            LabelTarget::Relabel { track, index } => {
                if self.apply_edit(
                    Edit::Relabel {
                        track: track.clone(),
                        index,
                        label: label.clone(),
                    },
                    fx,
                ) {
                    self.info(format!("relabelled to {}", self.label_text(&track, &label)));
                }
            }
            LabelTarget::Pending { track, start, end } => {
                if self.apply_edit(
                    Edit::Insert {
                        track: track.clone(),
                        segment: Segment::new(start, end, label.clone()),
                    },
                    fx,
                ) {
                    let msg = self.segment_message("added", &track, start, end, &label);
                    if let Some(d) = self.doc_mut() {
                        d.begin_mark = None;
                        d.next_label = Some(label);
                    }
                    self.info(msg);
                }
            }
            LabelTarget::Next => {
                let track = self
                    .doc()
                    .and_then(|d| d.active_track())
                    .map(|t| t.name.clone())
                    .unwrap_or_default();
                let text = self.label_text(&track, &label);
                if let Some(d) = self.doc_mut() {
                    d.next_label = Some(label);
                }
                self.info(format!("next segment: {text}"));
            }
            LabelTarget::TemplateInsert => {
                let track = self
                    .doc()
                    .and_then(|d| d.marker.as_ref())
                    .map(|m| m.track.clone());
                let Some(track) = track else { return };
                let text = self.label_text(&track, &label);
                if let Some(m) = self.doc_mut().and_then(|d| d.marker.as_mut()) {
                    m.insert = Some(label);
                }
                self.info(format!(
                    "the open segment becomes {text} (out of template); the template waits"
                ));
            }
        }
    }

    /// `G2 (Positioning needle)`.
    pub fn label_text(&self, track: &str, label: &str) -> String {
        let display = self
            .doc()
            .and_then(|d| d.annotation.track(track))
            .and_then(|t| self.vocab.vocabulary(&t.vocabulary))
            .and_then(|v| v.label(label))
            .map(|l| l.display.clone());
        match display {
            Some(d) if d != label => format!("{label} ({d})"),
            _ => label.to_string(),
        }
    }

    fn segment_message(
        &self,
        verb: &str,
        track: &str,
        start: i64,
        end: i64,
        label: &str,
    ) -> String {
        let Some(d) = self.doc() else {
            return String::new();
        };
        format!(
            "{verb} {} on {track}: {}–{}",
            self.label_text(track, label),
            secs(d, start),
            secs(d, end)
        )
    }

    /// Where a label key goes in the current state.
    fn label_target(&mut self) -> Option<LabelTarget> {
        let d = self.doc()?;
        if let Some(m) = &d.marker {
            return Some(if m.template.is_some() {
                LabelTarget::TemplateInsert
            } else {
                LabelTarget::Next
            });
        }
        if d.begin_mark.is_some() {
            return Some(LabelTarget::Next);
        }
        let track = d.active_track()?;
        match track.segment_at(d.view.cursor) {
            Some(index) if !track.read_only => Some(LabelTarget::Relabel {
                track: track.name.clone(),
                index,
            }),
            _ => Some(LabelTarget::Next),
        }
    }

    /// Place a boundary at `t` with the marker (template or free marking).
    fn marker_mark(&mut self, t: i64, fx: &mut Vec<Effect>) {
        let Some(d) = self.doc() else { return };
        let Some(m) = &d.marker else {
            self.error("not marking: t starts template mode, p playback marking");
            return;
        };
        let plan = match m.plan(t, d.next_label.as_deref()) {
            Ok(p) => p,
            Err(e) => {
                self.error(e);
                return;
            }
        };
        let track = m.track.clone();
        if let Some(seg) = plan.segment.clone() {
            let (s, e, l) = (seg.start_ns, seg.end_ns, seg.label.clone());
            if !self.apply_edit(
                Edit::Insert {
                    track: track.clone(),
                    segment: seg,
                },
                fx,
            ) {
                return;
            }
            let msg = self.segment_message("marked", &track, s, e, &l);
            let d = self.doc_mut().expect("checked");
            let len = d.history.undo_len();
            let m = d.marker.as_mut().expect("checked");
            m.commit(plan, len);
            let next = match (m.template.as_ref(), m.template_label()) {
                (Some(tpl), Some(n)) => format!("; next {n} ({}/{})", m.next + 1, tpl.labels.len()),
                (Some(_), None) => "; template complete (Esc leaves)".to_string(),
                (None, _) => String::new(),
            };
            self.info(format!("{msg}{next}"));
        } else {
            let d = self.doc_mut().expect("checked");
            let len = d.history.undo_len();
            let m = d.marker.as_mut().expect("checked");
            m.commit(plan, len);
            let label = m.open_label(d.next_label.as_deref()).map(str::to_string);
            let at = secs(d, t);
            let text = match label {
                Some(l) => format!("start of {} at {at}", self.label_text(&track, &l)),
                None => format!("start at {at}; choose its label (1-9)"),
            };
            self.info(text);
        }
    }

    fn start_template(&mut self) {
        let Some(d) = self.doc() else { return };
        let task = session_task(&d.session.meta, &self.vocab);
        let Some(tpl) = task
            .as_deref()
            .and_then(|t| self.vocab.template_for_task(t))
            .cloned()
        else {
            let names: Vec<&str> = self
                .vocab
                .templates()
                .iter()
                .map(|t| t.task.as_str())
                .collect();
            self.error(format!(
                "session task {} has no template (templates exist for {})",
                task.as_deref().unwrap_or("unknown"),
                names.join(", ")
            ));
            return;
        };
        let track = d
            .annotation
            .tracks
            .iter()
            .position(|t| !t.read_only && t.vocabulary == tpl.vocabulary)
            .or_else(|| {
                d.annotation
                    .tracks
                    .iter()
                    .position(|t| !t.read_only && t.kind == TrackKind::Surgeme)
            });
        let Some(ti) = track else {
            self.error(format!(
                "no editable track uses the {} vocabulary",
                tpl.vocabulary
            ));
            return;
        };
        let labels: Vec<String> = tpl.sequence().into_iter().map(str::to_string).collect();
        let n = labels.len();
        let first = labels.first().cloned().unwrap_or_default();
        let d = self.doc_mut().expect("checked");
        d.view.active_track = ti;
        d.begin_mark = None;
        let name = d.annotation.tracks[ti].name.clone();
        d.marker = Some(Marker::new(
            name,
            Some(TemplateRun {
                name: tpl.name.clone(),
                labels,
            }),
        ));
        self.info(format!(
            "template {}: {n} surgemes; each mark places the next boundary, starting with the start of {first}",
            tpl.name
        ));
    }

    pub(crate) fn doc_action(&mut self, a: Action, fx: &mut Vec<Effect>) {
        let cols = self.columns();
        let col = self.column_ns();
        let reaction = self.config.reaction_ns;
        let d = self.doc_mut().expect("doc_action needs an open session");
        let cursor = d.view.cursor;
        let tap_mode = d.tap_mode;
        match a {
            Action::CursorLeft => self.move_cursor_to(cursor - col),
            Action::CursorRight => self.move_cursor_to(cursor + col),
            Action::CursorLeftCoarse => self.move_cursor_to(cursor - 10 * col),
            Action::CursorRightCoarse => self.move_cursor_to(cursor + 10 * col),
            Action::CursorStart => {
                let s = d.start;
                self.move_cursor_to(s);
            }
            Action::CursorEnd => {
                let e = d.end - 1;
                self.move_cursor_to(e);
            }
            Action::ZoomIn => zoom(d, cursor, 0.5, cols),
            Action::ZoomOut => zoom(d, cursor, 2.0, cols),
            Action::ZoomReset => {
                let (s, e) = (d.start, d.end);
                set_window(d, s, e);
            }
            Action::PanLeft | Action::PanRight => {
                let span = d.view.t1 - d.view.t0;
                let shift = if a == Action::PanLeft {
                    -span / 2
                } else {
                    span / 2
                };
                let t0 = d.view.t0 + shift;
                set_window(d, t0, t0 + span);
                d.view.cursor = d.view.cursor.clamp(d.view.t0, d.view.t1 - 1);
            }
            Action::CenterView => {
                let span = d.view.t1 - d.view.t0;
                set_window(d, cursor - span / 2, cursor - span / 2 + span);
            }
            Action::NextBoundary
            | Action::PrevBoundary
            | Action::NextSegment
            | Action::PrevSegment => {
                let Some(t) = d.active_track() else { return };
                let to = match a {
                    Action::NextBoundary => next_boundary(t, cursor),
                    Action::PrevBoundary => prev_boundary(t, cursor),
                    Action::NextSegment => next_segment(t, cursor),
                    _ => prev_segment(t, cursor),
                };
                match to {
                    Some(to) => self.move_cursor_to(to),
                    None => {
                        let msg = format!(
                            "no {} on {}",
                            if matches!(a, Action::NextBoundary | Action::PrevBoundary) {
                                "boundary that way"
                            } else {
                                "segment that way"
                            },
                            t.name
                        );
                        self.info(msg);
                    }
                }
            }
            Action::TrackNext | Action::TrackPrev => {
                let n = d.annotation.tracks.len();
                if n > 0 {
                    let cur = d.view.active_track.min(n - 1);
                    d.view.active_track = if a == Action::TrackNext {
                        (cur + 1) % n
                    } else {
                        (cur + n - 1) % n
                    };
                    d.begin_mark = None;
                    let name = d.annotation.tracks[d.view.active_track].name.clone();
                    self.info(format!("active track: {name}"));
                }
            }
            Action::AddTier => {
                let mut k = 1;
                while d.annotation.track(&format!("tier {k}")).is_some() {
                    k += 1;
                }
                let name = format!("tier {k}");
                let n = d.annotation.tracks.len();
                if self.apply_edit(
                    Edit::AddTrack {
                        track: Track::new(name.clone(), TrackKind::Free, ""),
                    },
                    fx,
                ) {
                    if let Some(d) = self.doc_mut() {
                        d.view.active_track = n;
                    }
                    self.info(format!(
                        "added free tier {name:?} (labels by the picker, l)"
                    ));
                }
            }
            Action::PlotNext | Action::PlotPrev => {
                let n = d.view.plots.len();
                if n > 0 {
                    d.view.focus = if a == Action::PlotNext {
                        (d.view.focus + 1) % n
                    } else {
                        (d.view.focus + n - 1) % n
                    };
                }
            }
            Action::PlotRemove => {
                if d.view.plots.is_empty() {
                    self.error("no plot to remove: c picks channels");
                } else {
                    let p = d.view.plots.remove(d.view.focus);
                    d.view.focus = d.view.focus.min(d.view.plots.len().saturating_sub(1));
                    self.info(format!("removed plot {}", p.title));
                }
            }
            Action::OpenChannelPicker => self.open_channel_picker(),
            Action::OpenLabelPicker => {
                if let Some(t) = self.label_target() {
                    self.open_label_picker(t);
                }
            }
            Action::SegmentBegin => {
                if d.marker.is_some() {
                    self.error("marking is on: Esc leaves it first");
                    return;
                }
                d.begin_mark = Some(cursor);
                let msg = format!(
                    "begin mark at {}; move and press ] to end the segment",
                    secs(d, cursor)
                );
                self.info(msg);
            }
            Action::SegmentEnd => {
                let Some(b) = d.begin_mark else {
                    self.error("no begin mark: press [ at the start of the segment first");
                    return;
                };
                let (s, e) = (b.min(cursor), b.max(cursor));
                if s == e {
                    self.error(
                        "the segment would be empty: move the cursor away from the begin mark",
                    );
                    return;
                }
                let next = d.next_label.clone();
                let Some(track) = self.edit_track() else {
                    return;
                };
                let target = LabelTarget::Pending {
                    track,
                    start: s,
                    end: e,
                };
                match next {
                    Some(l) => self.label_chosen(target, l, fx),
                    None => self.open_label_picker(target),
                }
            }
            Action::Split => {
                let Some(track) = self.edit_track() else {
                    return;
                };
                if self.apply_edit(
                    Edit::Split {
                        track: track.clone(),
                        at_ns: cursor,
                    },
                    fx,
                ) {
                    let at = self.doc().map(|d| secs(d, cursor)).unwrap_or_default();
                    self.info(format!("split {track} at {at}"));
                }
            }
            Action::MergeNext | Action::MergePrev => {
                let Some(track) = self.edit_track() else {
                    return;
                };
                let Some(index) = self.segment_at_cursor(&track) else {
                    return;
                };
                let with = if a == Action::MergeNext {
                    Neighbour::Next
                } else {
                    Neighbour::Previous
                };
                if self.apply_edit(
                    Edit::Merge {
                        track: track.clone(),
                        index,
                        with,
                    },
                    fx,
                ) {
                    self.info(format!(
                        "merged with the {} segment",
                        if with == Neighbour::Next {
                            "next"
                        } else {
                            "previous"
                        }
                    ));
                }
            }
            Action::DeleteSegment => {
                let Some(track) = self.edit_track() else {
                    return;
                };
                let Some(index) = self.segment_at_cursor(&track) else {
                    return;
                };
                let label = self
                    .doc()
                    .and_then(|d| d.annotation.track(&track))
                    .map(|t| t.segments[index].label.clone())
                    .unwrap_or_default();
                if self.apply_edit(
                    Edit::Delete {
                        track: track.clone(),
                        index,
                    },
                    fx,
                ) {
                    self.info(format!("deleted {label} from {track} (u undoes)"));
                }
            }
            Action::BoundaryEarlier
            | Action::BoundaryLater
            | Action::BoundaryEarlierCoarse
            | Action::BoundaryLaterCoarse => {
                let step = match a {
                    Action::BoundaryEarlier => -col,
                    Action::BoundaryLater => col,
                    Action::BoundaryEarlierCoarse => -10 * col,
                    _ => 10 * col,
                };
                let Some(track) = self.edit_track() else {
                    return;
                };
                let d = self.doc().expect("checked");
                let Some(t) = d.annotation.track(&track) else {
                    return;
                };
                let Some(b) = nearest_boundary(t, cursor) else {
                    self.error(format!("{track} has no boundary to move"));
                    return;
                };
                let (lo, hi) = boundary_range(t, b).unwrap_or((b, b));
                let to = (b + step).clamp(lo.max(d.start), hi.min(d.end - 1));
                if to == b {
                    self.error("the boundary cannot move further that way (a neighbour or the session edge is in the way)");
                    return;
                }
                if self.apply_edit(
                    Edit::MoveBoundary {
                        track,
                        at_ns: b,
                        to_ns: to,
                    },
                    fx,
                ) {
                    self.move_cursor_to(to);
                    let msg = self
                        .doc()
                        .map(|d| format!("boundary moved to {}", secs(d, to)))
                        .unwrap_or_default();
                    self.info(msg);
                }
            }
            Action::SetLabel(l) if tap_mode => self.tap(l, fx),
            Action::SetLabelNumber(n) if tap_mode => {
                let label = self
                    .vocab
                    .vocabulary("jigsaws")
                    .and_then(|v| (n as usize).checked_sub(1).and_then(|i| v.labels.get(i)))
                    .map(|l| l.name.clone());
                match label {
                    Some(l) => self.tap(l, fx),
                    None => self.error(format!("the gesture vocabulary has no label {n}")),
                }
            }
            Action::SetLabel(l) => {
                let Some(track) = self.edit_track() else {
                    return;
                };
                let d = self.doc().expect("checked");
                let vocab_name = d
                    .annotation
                    .track(&track)
                    .map(|t| t.vocabulary.clone())
                    .unwrap_or_default();
                if let Some(v) = self.vocab.vocabulary(&vocab_name)
                    && !v.contains(&l)
                {
                    self.error(format!(
                        "{l} is not a label of {} (track {track})",
                        v.display
                    ));
                    return;
                }
                if let Some(t) = self.label_target() {
                    self.label_chosen(t, l, fx);
                }
            }
            Action::SetLabelNumber(n) => {
                let Some(l) = self.label_number(n) else {
                    return;
                };
                if let Some(t) = self.label_target() {
                    self.label_chosen(t, l, fx);
                }
            }
            Action::Undo | Action::Redo => {
                let Some(i) = self.current else { return };
                if self.still_loading() {
                    return;
                }
                let undo = a == Action::Undo;
                let d = self.doc_mut().expect("checked");
                let done = if undo {
                    d.history.undo(&mut d.annotation).map(|e| e.describe())
                } else {
                    d.history.redo(&mut d.annotation).map(|e| e.describe())
                };
                let Some(what) = done else {
                    self.error(if undo {
                        "nothing to undo"
                    } else {
                        "nothing to redo"
                    });
                    return;
                };
                let len = d.history.undo_len();
                if let Some(m) = &mut d.marker {
                    if undo {
                        m.on_undo(len);
                    } else {
                        m.on_redo(len);
                    }
                }
                fx.push(Effect::Journal {
                    session: i,
                    op: if undo {
                        JournalOp::Undo
                    } else {
                        JournalOp::Redo
                    },
                });
                self.changed(fx);
                self.info(format!(
                    "{}: {what}",
                    if undo { "undone" } else { "redone" }
                ));
            }
            Action::TemplateMode => {
                if d.marker.as_ref().is_some_and(|m| m.template.is_some()) {
                    self.info("already in template mode (Esc leaves)");
                } else {
                    self.start_template();
                }
            }
            Action::TemplateMark => self.marker_mark(cursor, fx),
            Action::TemplateSkip => match d.marker.as_mut().filter(|m| m.template.is_some()) {
                Some(m) => match m.skip() {
                    Some(l) => {
                        let next = m
                            .template_label()
                            .map(|n| format!("; next {n}"))
                            .unwrap_or_else(|| "; template complete".into());
                        self.info(format!("skipped {l}{next}"));
                    }
                    None => self.error("the template is complete: nothing to skip"),
                },
                None => self.error("skip works in template marking (t)"),
            },
            Action::TemplateInsert => {
                if d.marker.as_ref().is_some_and(|m| m.template.is_some()) {
                    self.open_label_picker(LabelTarget::TemplateInsert);
                } else {
                    self.error("insert works in template marking (t)");
                }
            }
            Action::PlaybackMode => {
                if d.playback.is_some() {
                    self.info("already in playback (Esc leaves)");
                    return;
                }
                if d.marker.is_none() {
                    let Some(track) = d
                        .active_track()
                        .filter(|t| !t.read_only)
                        .map(|t| t.name.clone())
                    else {
                        self.error("no editable track to mark");
                        return;
                    };
                    d.marker = Some(Marker::new(track, None));
                }
                if cursor >= d.end - 1 {
                    d.view.cursor = d.start;
                }
                d.playback = Some(Playback::new());
                fx.push(Effect::SetTicking(true));
                self.info(format!(
                    "playback at 1×: Enter marks a boundary ({} ms reaction offset), Space pauses, [ ] speed, Esc leaves",
                    reaction / 1_000_000
                ));
            }
            Action::PlaybackToggle => {
                let Some(p) = &mut d.playback else {
                    self.error("not in playback (p starts it)");
                    return;
                };
                if p.playing {
                    p.pause();
                    fx.push(Effect::SetTicking(false));
                    self.info("paused");
                } else {
                    p.resume();
                    fx.push(Effect::SetTicking(true));
                    self.info("playing");
                }
            }
            Action::PlaybackMark => {
                if d.playback.is_none() {
                    self.error("not in playback (p starts it)");
                    return;
                }
                let t = (cursor - reaction).max(d.start);
                self.marker_mark(t, fx);
            }
            Action::SpeedUp | Action::SpeedDown => {
                let now = self.last_tick;
                let d = self.doc_mut().expect("checked");
                let Some(p) = &mut d.playback else {
                    self.error("not in playback (p starts it)");
                    return;
                };
                let s = p.change_speed(if a == Action::SpeedUp { 1 } else { -1 }, now, cursor);
                self.info(format!("speed {s}×"));
            }
            Action::ReactionMore | Action::ReactionLess => {
                let delta = if a == Action::ReactionMore {
                    50_000_000
                } else {
                    -50_000_000
                };
                self.config.reaction_ns = (self.config.reaction_ns + delta).clamp(0, 2_000_000_000);
                self.info(format!(
                    "reaction-time offset {} ms",
                    self.config.reaction_ns / 1_000_000
                ));
            }
            Action::AcceptSegment
            | Action::AcceptAll
            | Action::NextDisagreement
            | Action::PrevDisagreement
            | Action::NextUnsure
            | Action::ToggleOverlay => self.ml_action(a, fx),
            Action::TapMode => self.toggle_tap_mode(),
            Action::TapDelete => self.tap_delete(fx),
            Action::TapEarlier | Action::TapLater => self.tap_move(a == Action::TapLater, fx),
            // Handled by App::act before a document is needed.
            Action::RetrainAll
            | Action::RetrainQuick
            | Action::CancelJob
            | Action::CreateDataset
            | Action::ToggleAutoRetrain
            | Action::ToggleReview
            | Action::ToggleVideo
            | Action::VideoNextStream
            | Action::OpenVideoPicker => {}
            Action::Quit
            | Action::ToggleHelp
            | Action::SaveNow
            | Action::ShowSessions
            | Action::Cancel
            | Action::ListUp
            | Action::ListDown
            | Action::ListAccept
            | Action::SortSessions
            | Action::PickerAcceptOverlay
            | Action::PickerToggle
            | Action::DeleteChar
            | Action::ClearQuery => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track() -> Track {
        let mut t = Track::new("t", TrackKind::Surgeme, "jigsaws");
        t.segments = vec![
            Segment::new(10, 20, "G1"),
            Segment::new(20, 30, "G2"),
            Segment::new(40, 50, "G3"),
        ];
        t
    }

    #[test]
    fn boundary_and_segment_jumps() {
        let t = track();
        assert_eq!(next_boundary(&t, 0), Some(10));
        assert_eq!(next_boundary(&t, 10), Some(20));
        assert_eq!(next_boundary(&t, 25), Some(30));
        assert_eq!(next_boundary(&t, 30), Some(40));
        assert_eq!(next_boundary(&t, 50), None);
        assert_eq!(prev_boundary(&t, 50), Some(40));
        assert_eq!(prev_boundary(&t, 45), Some(40));
        assert_eq!(prev_boundary(&t, 35), Some(30));
        assert_eq!(prev_boundary(&t, 10), None);
        assert_eq!(next_segment(&t, 10), Some(20));
        assert_eq!(next_segment(&t, 35), Some(40));
        assert_eq!(prev_segment(&t, 25), Some(20));
        assert_eq!(prev_segment(&t, 20), Some(10));
        assert_eq!(prev_segment(&t, 5), None);
    }
}
