//! The session list: every session found in the paths given, with its state and, once loaded, its metadata.

use crate::tui::app::{App, LoadState};
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::Widget;

use super::fit_label;

pub struct SessionList<'a> {
    pub app: &'a App,
}

impl Widget for SessionList<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.app;
        let t = &app.theme;
        if area.height < 2 {
            return;
        }
        let w = area.width as usize;
        let title = match app.suggested_session() {
            Some(i) => format!(
                "sessions (Enter opens, j/k or arrows move, s sorts{}) · next: {}",
                if app.sessions_by_suggestion {
                    ": most useful first"
                } else {
                    ""
                },
                app.sessions[i].name
            ),
            None => "sessions (Enter opens, j/k or arrows move, s sorts)".to_string(),
        };
        buf.set_stringn(area.x + 1, area.y, &title, w - 1, t.title());
        if app.sessions.is_empty() {
            buf.set_stringn(
                area.x + 1,
                area.y + 2,
                "no sessions: run surgemark open with .mcap files or folders",
                w - 1,
                t.error(),
            );
            return;
        }
        let rows = area.height as usize - 1;
        let order = app.session_order();
        let pos = order
            .iter()
            .position(|&i| i == app.session_selected)
            .unwrap_or(0);
        let first = pos.saturating_sub(rows.saturating_sub(1));
        for (row, &i) in order.iter().skip(first).take(rows).enumerate() {
            let e = &app.sessions[i];
            let state = match &e.state {
                LoadState::NotLoaded => String::new(),
                LoadState::Loading { fraction } => format!("loading {:.0}%", fraction * 100.0),
                LoadState::Ready(d) if d.loading.is_some() => format!(
                    "loading {:.0}% (first {:.0} s shown)",
                    d.loading.unwrap_or(0.0) * 100.0,
                    d.session.duration_s()
                ),
                LoadState::Ready(d) => {
                    let m = &d.session.meta;
                    let n: usize = d.annotation.tracks.iter().map(|t| t.segments.len()).sum();
                    format!(
                        "{} {} {:.1} s, {n} segments",
                        m.task.as_deref().unwrap_or("-"),
                        m.skill.map(|s| s.name()).unwrap_or("-"),
                        d.session.duration_s()
                    )
                }
                LoadState::Failed(msg) => format!("failed: {msg}"),
            };
            let current = if app.current == Some(i) { "▸" } else { " " };
            // What to do next: manual / automatic / none, the labelled share, the model's
            // confidence on it.
            let r = app.session_row(i);
            let next = format!(
                "{:<9} {:>4} {:>5} {:>6}",
                r.state,
                r.labelled
                    .map_or("-".to_string(), |l| format!("{:.0}%", 100.0 * l)),
                r.confidence
                    .map_or("-".to_string(), |c| format!("c{:.0}%", 100.0 * c)),
                r.active_s.map_or("-".to_string(), |s| format!(
                    "{}:{:02}",
                    (s / 60.0) as u64,
                    (s % 60.0) as u64
                )),
            );
            let line = format!("{current} {:<32} {next}  {state}", fit_label(&e.name, 32));
            let style = if i == app.session_selected {
                t.selected()
            } else {
                t.base()
            };
            let style = if matches!(e.state, LoadState::Failed(_)) {
                style.patch(t.error())
            } else {
                style
            };
            buf.set_stringn(
                area.x,
                area.y + 1 + row as u16,
                format!("{:<w$}", fit_label(&line, w)),
                w,
                style,
            );
        }
    }
}
