//! Drawing. Every widget borrows the [`App`] and writes into the frame's buffer; nothing here changes state.
//!
//! Screen layout (top to bottom): title line; stacked plots; time axis; one line per track; status bar; hint or
//! message line. A gutter of [`GUTTER`] columns on the left holds y labels and track names, so that plot columns
//! and track columns line up: column `c` of every plot and track covers the same time slice.

pub mod help;
pub mod picker;
pub mod plot;
pub mod review;
pub mod sessions;
pub mod status;
pub mod tracks;
pub mod video;

use crate::tui::app::{App, Doc, LoadState, Panel, Popup};
use ratatui::Frame;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::{Gauge, Widget};

/// Width of the left gutter (y labels, track names), including its separator line.
pub const GUTTER: u16 = 13;

/// Number of plot columns at a terminal width.
pub fn plot_columns(width: u16) -> usize {
    (width.saturating_sub(GUTTER) as usize).max(1)
}

/// The visible time window `[t0, t1)` in ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimeWindow {
    pub t0: i64,
    pub t1: i64,
}

impl TimeWindow {
    /// Column of time `t` among `cols` columns, if visible.
    pub fn column(&self, t: i64, cols: usize) -> Option<usize> {
        if t < self.t0 || t >= self.t1 {
            return None;
        }
        Some((((t - self.t0) as i128 * cols as i128) / (self.t1 - self.t0) as i128) as usize)
    }
}

/// Shorten a label to `width` characters with an ellipsis.
pub fn fit_label(s: &str, width: usize) -> String {
    if s.chars().count() <= width {
        s.to_string()
    } else if width == 0 {
        String::new()
    } else {
        let mut out: String = s.chars().take(width - 1).collect();
        out.push('…');
        out
    }
}

/// Draw the whole screen.
pub fn draw(frame: &mut Frame, app: &App) {
    let area = frame.area();
    render(app, area, frame.buffer_mut());
}

/// Draw the whole screen into a buffer (what [`draw`] does; used by tests and the benchmark).
pub fn render(app: &App, area: Rect, buf: &mut Buffer) {
    if area.height < 4 || area.width < 20 {
        buf.set_stringn(
            area.x,
            area.y,
            "terminal too small",
            area.width as usize,
            app.theme.error(),
        );
        return;
    }
    let title = Rect::new(area.x, area.y, area.width, 1);
    let bottom = area.y + area.height;
    let status = Rect::new(area.x, bottom - 2, area.width, 1);
    let hint = Rect::new(area.x, bottom - 1, area.width, 1);
    let main = Rect::new(area.x, area.y + 1, area.width, area.height - 3);

    status::title_line(app, title, buf);
    match app.panel {
        Panel::Sessions => sessions::SessionList { app }.render(main, buf),
        Panel::Annotate => {
            if let Some(e) = app.current.and_then(|c| app.sessions.get(c)) {
                match &e.state {
                    LoadState::Ready(d) if app.video_shown() => {
                        let (pane, rest) = crate::tui::video::split(main);
                        video::VideoPane { app }.render(pane, buf);
                        annotate_screen(app, d, rest, buf);
                    }
                    LoadState::Ready(d) => annotate_screen(app, d, main, buf),
                    LoadState::Loading { fraction } => loading(app, &e.name, *fraction, main, buf),
                    LoadState::Failed(msg) => {
                        let text = format!("cannot open {}: {msg}", e.path.display());
                        buf.set_stringn(
                            main.x + 1,
                            main.y + 1,
                            text,
                            main.width as usize - 1,
                            app.theme.error(),
                        );
                    }
                    LoadState::NotLoaded => {}
                }
            }
        }
    }
    status::StatusBar { app }.render(status, buf);
    status::HintBar { app }.render(hint, buf);
    match &app.popup {
        Some(Popup::Help { mode, scroll }) => help::Help {
            app,
            mode: *mode,
            scroll: *scroll,
        }
        .render(main, buf),
        Some(Popup::Picker { picker, .. }) => picker::PickerView {
            picker,
            theme: &app.theme,
        }
        .render(main, buf),
        None => {}
    }
}

fn loading(app: &App, name: &str, fraction: f64, area: Rect, buf: &mut Buffer) {
    if area.height < 3 {
        return;
    }
    let w = area.width.saturating_sub(4).min(60);
    let x = area.x + (area.width - w) / 2;
    let y = area.y + area.height / 2 - 1;
    buf.set_stringn(
        x,
        y,
        format!("loading {name} …"),
        w as usize,
        app.theme.title(),
    );
    Gauge::default()
        .gauge_style(app.theme.gauge())
        .ratio(fraction.clamp(0.0, 1.0))
        .render(Rect::new(x, y + 1, w, 1), buf);
}

/// Plots, time axis and tracks of an open session.
fn annotate_screen(app: &App, d: &Doc, area: Rect, buf: &mut Buffer) {
    let t = &app.theme;
    let window = TimeWindow {
        t0: d.view.t0,
        t1: d.view.t1,
    };
    let cols = plot_columns(area.width);
    let n_tracks = d.annotation.tracks.len() + d.read_only_tracks.len();
    let max_tracks = ((area.height as usize).saturating_sub(4) / 2).max(1);
    let shown_tracks = n_tracks.min(max_tracks);
    let plots_h = area.height.saturating_sub(1 + shown_tracks as u16);

    // Stacked plots: equal heights, at least 3 rows each; the focused plot is always among those shown.
    let np = d.view.plots.len();
    let fit = ((plots_h / 3) as usize).max(1).min(np.max(1));
    let first = if np == 0 {
        0
    } else {
        d.view.focus.saturating_sub(fit - 1).min(np - fit.min(np))
    };
    let mut y = area.y;
    if app.ml.review_open {
        review::ReviewPanel { app }.render(Rect::new(area.x, area.y, area.width, plots_h), buf);
    } else if np == 0 {
        if plots_h > 0 {
            buf.set_stringn(
                area.x + GUTTER,
                area.y + plots_h / 2,
                "no channels plotted: c picks channels or groups",
                cols,
                t.dim(),
            );
        }
    } else {
        let shown = fit.min(np - first);
        let each = plots_h / shown as u16;
        for (k, p) in d.view.plots.iter().enumerate().skip(first).take(shown) {
            let h = if k == first + shown - 1 {
                area.y + plots_h - y
            } else {
                each
            };
            plot::PlotView {
                session: &d.session,
                index: &d.index,
                plot: p,
                overlays: &d.overlays,
                window,
                focused: k == d.view.focus && np > 1,
                theme: t,
            }
            .render(Rect::new(area.x, y, area.width, h), buf);
            y += h;
        }
    }
    let axis_y = area.y + plots_h;
    time_axis(
        d,
        window,
        Rect::new(area.x, axis_y, area.width, 1),
        buf,
        app,
    );

    // Tracks: manual ones, then read-only ones.
    let marker_track = d.marker.as_ref().map(|m| m.track.as_str());
    let mut ty = axis_y + 1;
    let all = d
        .annotation
        .tracks
        .iter()
        .enumerate()
        .map(|(i, tr)| (Some(i), tr));
    let ro = d.read_only_tracks.iter().map(|tr| (None, tr));
    let pairs = crate::tui::ml::pairs(d);
    for (i, tr) in all.chain(ro).take(shown_tracks) {
        let spans = pairs
            .iter()
            .find(|(a, _)| std::ptr::eq(*a, tr))
            .map(|(a, r)| crate::tui::ml::disagreement_spans(r, a))
            .unwrap_or_default();
        let active = i == Some(d.view.active_track);
        let pending = if marker_track == Some(tr.name.as_str()) {
            d.marker
                .as_ref()
                .and_then(|m| m.open_start)
                .map(|s| (s.min(d.view.cursor), s.max(d.view.cursor)))
        } else if active {
            d.begin_mark
                .map(|b| (b.min(d.view.cursor), b.max(d.view.cursor)))
        } else {
            None
        };
        tracks::TrackView {
            track: tr,
            vocab: app.vocab.vocabulary(&tr.vocabulary),
            window,
            active,
            pending,
            disagreements: &spans,
            theme: t,
        }
        .render(Rect::new(area.x, ty, area.width, 1), buf);
        ty += 1;
    }

    // The cursor: one column through plots and tracks.
    if let Some(c) = window.column(d.view.cursor, cols) {
        let x = area.x + GUTTER + c as u16;
        for row in area.y..ty {
            if row == axis_y {
                continue;
            }
            buf[(x, row)].set_style(t.cursor());
        }
        axis_marker(buf, x, axis_y, '▲', t.cursor());
    }
    if let Some(c) = d.begin_mark.and_then(|b| window.column(b, cols)) {
        axis_marker(buf, area.x + GUTTER + c as u16, axis_y, '[', t.pending());
    }
}

/// Mark a column on the time axis; a tick label under it keeps its text and only takes the style.
fn axis_marker(buf: &mut Buffer, x: u16, y: u16, mark: char, style: ratatui::style::Style) {
    let cell = &mut buf[(x, y)];
    if cell.symbol() == "─" {
        cell.set_char(mark);
    }
    cell.set_style(style);
}

/// Tick labels in seconds from the session start, at 1-2-5 steps at least ten columns apart.
fn time_axis(d: &Doc, w: TimeWindow, area: Rect, buf: &mut Buffer, app: &App) {
    let t = &app.theme;
    let cols = plot_columns(area.width);
    buf.set_stringn(
        area.x,
        area.y,
        format!("{:>w$}", "time s", w = (GUTTER - 1) as usize),
        (GUTTER - 1) as usize,
        t.axis(),
    );
    buf[(area.x + GUTTER - 1, area.y)]
        .set_char('┼')
        .set_style(t.axis());
    for c in 0..cols {
        buf[(area.x + GUTTER + c as u16, area.y)]
            .set_char('─')
            .set_style(t.axis());
    }
    let span_s = (w.t1 - w.t0) as f64 * 1e-9;
    if span_s <= 0.0 {
        return;
    }
    let raw = span_s / (cols as f64 / 10.0).max(1.0);
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    let t0 = d.rel_s(w.t0);
    let mut k = (t0 / step).ceil();
    let mut last_end = 0usize;
    loop {
        let ts = k * step;
        if ts >= t0 + span_s {
            break;
        }
        let c = ((ts - t0) / span_s * cols as f64) as usize;
        let label = format!("┴{ts:.decimals$}");
        if c >= last_end && c + label.chars().count() <= cols {
            buf.set_stringn(
                area.x + GUTTER + c as u16,
                area.y,
                &label,
                cols - c,
                t.axis(),
            );
            last_end = c + label.chars().count() + 1;
        }
        k += 1.0;
    }
}

/// A rectangle of `pw` % × `ph` % of `area`, centred.
pub fn centered(area: Rect, pw: u16, ph: u16) -> Rect {
    let w = (area.width as u32 * pw as u32 / 100) as u16;
    let h = (area.height as u32 * ph as u32 / 100) as u16;
    Rect::new(
        area.x + (area.width - w) / 2,
        area.y + (area.height - h) / 2,
        w.max(1),
        h.max(1),
    )
}
