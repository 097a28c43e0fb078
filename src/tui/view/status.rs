//! Title line, status bar (mode, cursor time, segment under the cursor, annotator, save state, jobs) and the hint
//! bar (the most useful keys of the mode, read from the keymap) or the last message.

use crate::keymap::{Action, Mode};
use crate::tui::app::{App, LoadState, MessageKind, Panel};
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::Widget;

use super::fit_label;

pub fn title_line(app: &App, area: Rect, buf: &mut Buffer) {
    let t = &app.theme;
    let mut s = String::from(" surgemark");
    if let Some(d) = app.doc().filter(|_| app.panel == Panel::Annotate) {
        let m = &d.session.meta;
        s.push_str(&format!(" · {}", m.id));
        if let Some(task) = crate::tui::actions::session_task(m, &app.vocab) {
            s.push_str(&format!(" · {task}"));
        }
        if let Some(skill) = m.skill {
            s.push_str(&format!(" · {skill}"));
        }
        // The skill model's reading of the session: the gesture-wise model (`table1`'s default, the
        // better one on real JIGSAWS: docs/skill-real.md) where it classified the session, else the
        // per-level HMMs. The review panel shows both, with their evidence.
        if let Some(v) = crate::tui::actions::session_task(m, &app.vocab)
            .and_then(|task| app.ml.skill.get(&task))
        {
            if let Some((_, g)) = v.gesture.get(&m.id) {
                s.push_str(&format!(" (gesture SVM: {})", g.predicted.name()));
            } else if let Some((_, score)) = v.sessions.get(&m.id) {
                s.push_str(&format!(" (HMM: {})", score.predicted.name()));
            }
        }
        s.push_str(&format!(
            " · {:.1} s · view {:.1}–{:.1} s",
            d.session.duration_s(),
            d.rel_s(d.view.t0),
            d.rel_s(d.view.t1)
        ));
    } else {
        s.push_str(&format!(" · {} sessions", app.sessions.len()));
    }
    buf.set_stringn(
        area.x,
        area.y,
        fit_label(&s, area.width as usize),
        area.width as usize,
        t.title(),
    );
}

pub struct StatusBar<'a> {
    pub app: &'a App,
}

impl Widget for StatusBar<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.app;
        let t = &app.theme;
        buf.set_style(area, t.status_bar());
        let mode = app.mode();
        let doc = app.doc().filter(|_| app.panel == Panel::Annotate);
        let mut tag = match mode {
            Mode::Template => {
                let m = doc.and_then(|d| d.marker.as_ref());
                match m.and_then(|m| m.template.as_ref().map(|tpl| (m, tpl))) {
                    Some((m, tpl)) => {
                        let next = match m.open_label(None) {
                            Some(l) if m.insert.is_some() => format!("{l} (inserted)"),
                            Some(l) => format!("{l} {}/{}", m.next + 1, tpl.labels.len()),
                            None => "complete".to_string(),
                        };
                        format!(" TEMPLATE {} · {next} ", tpl.name)
                    }
                    None => " TEMPLATE ".to_string(),
                }
            }
            Mode::Playback => {
                let p = doc.and_then(|d| d.playback.as_ref());
                let state = match p {
                    Some(p) if p.playing => format!("▶ {}×", p.speed()),
                    Some(p) => format!("⏸ {}×", p.speed()),
                    None => String::new(),
                };
                format!(
                    " PLAYBACK {state} · react {} ms ",
                    app.config.reaction_ns / 1_000_000
                )
            }
            Mode::Normal if doc.is_some_and(|d| d.tap_mode) => " NORMAL · TAP ".to_string(),
            m => format!(" {} ", m.name().to_uppercase()),
        };
        if !app.pending.is_empty() {
            tag.push_str(&format!("{}… ", crate::keymap::Chord(app.pending.clone())));
        }
        let (mut x, _) = buf.set_stringn(area.x, area.y, &tag, area.width as usize, t.mode());
        let right_edge = area.x + area.width;

        // Right side: save state and jobs.
        let mut right = String::new();
        let mut right_style = t.saved();
        if let Some(d) = doc {
            if let Some(e) = &d.save.error {
                right = format!(" save failed: {e} ");
                right_style = t.error();
            } else if d.save.is_saved() {
                right = " ● saved ".to_string();
            } else {
                right = " ○ saving… ".to_string();
                right_style = t.unsaved();
            }
        }
        for j in &app.jobs {
            match j.fraction {
                Some(f) => right = format!(" {} {:.0}% {}│{right}", j.name, f * 100.0, j.detail),
                None => right = format!(" {} {}│{right}", j.name, j.detail),
            }
        }
        let rw = right.chars().count() as u16;

        let mut left = String::new();
        match (doc, app.current.and_then(|c| app.sessions.get(c))) {
            (Some(d), _) => {
                if let Some(f) = d.loading {
                    left.push_str(&format!(" loading {:.0}% │", f * 100.0));
                }
                left.push_str(&format!(" {:.3} s", d.rel_s(d.view.cursor)));
                if let Some(tr) = d.active_track() {
                    left.push_str(&format!(" │ {}: ", tr.name));
                    match tr.segment_at(d.view.cursor) {
                        Some(i) => {
                            let s = &tr.segments[i];
                            left.push_str(&format!(
                                "{} {:.3}–{:.3} s",
                                app.label_text(&tr.name, &s.label),
                                d.rel_s(s.start_ns),
                                d.rel_s(s.end_ns)
                            ));
                        }
                        None => left.push('—'),
                    }
                }
                if let Some(b) = d.begin_mark {
                    left.push_str(&format!(" │ begin {:.3} s", d.rel_s(b)));
                }
                if let Some(l) = &d.next_label {
                    left.push_str(&format!(" │ next {l}"));
                }
            }
            (None, Some(e)) => {
                if let LoadState::Loading { fraction } = e.state {
                    left.push_str(&format!(" loading {} {:.0}%", e.name, fraction * 100.0));
                }
            }
            (None, None) => {}
        }
        left.push_str(&format!(" │ {}", app.config.annotator));
        let room = right_edge.saturating_sub(x + rw) as usize;
        let (nx, _) = buf.set_stringn(x, area.y, fit_label(&left, room), room, t.status_bar());
        x = nx;
        if rw > 0 && x + rw <= right_edge {
            buf.set_stringn(right_edge - rw, area.y, &right, rw as usize, right_style);
        }
    }
}

/// The actions worth a hint now, in order of importance: the mode's, with the model keys first
/// while a job runs or when the open session has automatic tracks, and retrain early when there is
/// a dataset to train on but no models yet.
fn hints(app: &App, mode: Mode) -> Vec<Action> {
    use Action::*;
    let base = hint_actions(mode);
    if !matches!(mode, Mode::Normal | Mode::Global) {
        return base.to_vec();
    }
    let has_auto = app
        .doc()
        .is_some_and(|d| d.read_only_tracks.iter().any(crate::tui::ml::is_auto));
    let (first, rest) = base.split_at(2.min(base.len()));
    let mut out = first.to_vec();
    if app.ml.running.is_some() {
        out.push(CancelJob);
    }
    if has_auto {
        out.extend([NextDisagreement, AcceptSegment, ToggleReview, RetrainQuick]);
        out.extend_from_slice(rest);
        out.push(ToggleOverlay);
    } else if app.config.dataset.is_some() {
        // A dataset to train on and no models yet.
        out.push(RetrainAll);
        out.extend_from_slice(rest);
    } else {
        out.extend_from_slice(rest);
    }
    out
}

/// The actions worth a hint in each mode, in order of importance.
fn hint_actions(mode: Mode) -> &'static [Action] {
    use Action::*;
    match mode {
        Mode::Normal | Mode::Global => &[
            ToggleHelp,
            Quit,
            SegmentBegin,
            SegmentEnd,
            Split,
            MergeNext,
            DeleteSegment,
            OpenLabelPicker,
            Undo,
            TemplateMode,
            PlaybackMode,
            OpenChannelPicker,
            ZoomIn,
            ZoomOut,
        ],
        Mode::Template => &[
            TemplateMark,
            TemplateSkip,
            TemplateInsert,
            Undo,
            Cancel,
            PlaybackMode,
            ToggleHelp,
        ],
        Mode::Playback => &[
            PlaybackMark,
            PlaybackToggle,
            SpeedUp,
            SpeedDown,
            ReactionMore,
            ReactionLess,
            Cancel,
        ],
        Mode::Picker => &[
            ListAccept,
            PickerToggle,
            PickerAcceptOverlay,
            ListDown,
            ListUp,
            Cancel,
        ],
        Mode::Help => &[ListDown, ListUp, ToggleHelp],
        Mode::Sessions => &[ListAccept, ListDown, ListUp, SortSessions, ToggleHelp, Quit],
        Mode::Review => &[
            ListDown,
            ListUp,
            ToggleReview,
            NextDisagreement,
            PrevDisagreement,
            AcceptSegment,
            ToggleHelp,
        ],
    }
}

pub struct HintBar<'a> {
    pub app: &'a App,
}

impl Widget for HintBar<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.app;
        let t = &app.theme;
        if let Some(m) = &app.message {
            let style = match m.kind {
                MessageKind::Info => t.message(),
                MessageKind::Error => t.error(),
            };
            buf.set_stringn(
                area.x,
                area.y,
                fit_label(&format!(" {}", m.text), area.width as usize),
                area.width as usize,
                style,
            );
            return;
        }
        let mode = app.mode();
        let mut x = area.x + 1;
        let end = area.x + area.width;
        for a in hints(app, mode) {
            let Some(chord) = app.keymap.chord_for(mode, &a) else {
                continue;
            };
            let k = chord.to_string();
            let h = a.hint();
            let need = (k.chars().count() + 1 + h.chars().count() + 2) as u16;
            if x + need > end {
                break;
            }
            let (nx, _) = buf.set_stringn(x, area.y, &k, (end - x) as usize, t.hint_key());
            let (nx, _) =
                buf.set_stringn(nx + 1, area.y, h, (end - nx - 1) as usize, t.hint_text());
            x = nx + 2;
        }
    }
}
