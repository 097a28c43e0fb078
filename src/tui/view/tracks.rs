//! Annotation tracks as labelled colour bands, column-aligned with the plots above them.

use crate::annotate::Track;
use crate::annotate::vocab::Vocabulary;
use crate::figure::palette::label_hash;
use crate::tui::theme::Theme;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::Widget;

use super::{GUTTER, TimeWindow, fit_label};

pub struct TrackView<'a> {
    pub track: &'a Track,
    pub vocab: Option<&'a Vocabulary>,
    pub window: TimeWindow,
    pub active: bool,
    /// A segment being made (begin mark or open marker segment), drawn as pending: `[start, end)`.
    pub pending: Option<(i64, i64)>,
    /// Spans `[start, end)` where this (automatic) track disagrees with its reference, marked `×` on the band.
    pub disagreements: &'a [(i64, i64)],
    pub theme: &'a Theme,
}

impl Widget for TrackView<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        if area.height == 0 || area.width <= GUTTER {
            return;
        }
        let t = self.theme;
        let name_style = t.track_name(self.active, self.track.read_only);
        let lw = (GUTTER - 1) as usize;
        let name = fit_label(&self.track.name, lw);
        buf.set_stringn(area.x, area.y, format!("{name:<lw$}"), lw, name_style);
        buf[(area.x + GUTTER - 1, area.y)]
            .set_char('│')
            .set_style(t.axis());

        let gx = area.x + GUTTER;
        let w = self.window;
        let cols = (area.width - GUTTER) as usize;
        let span = (w.t1 - w.t0) as i128;
        if span <= 0 {
            return;
        }
        // Column of a time, for t in [t0, t1].
        let col = |x: i64| -> usize {
            (((x - w.t0) as i128 * cols as i128) / span).clamp(0, cols as i128) as usize
        };

        let segs = &self.track.segments;
        let conf = (self.track.confidence.len() == segs.len()).then_some(&self.track.confidence);
        let first = segs.partition_point(|s| s.end_ns <= w.t0);
        for (k, s) in segs[first..]
            .iter()
            .enumerate()
            .take_while(|(_, s)| s.start_ns < w.t1)
        {
            let c0 = col(s.start_ns.max(w.t0));
            // A segment narrower than a column still gets one.
            let c1 = col(s.end_ns.min(w.t1)).max(c0 + 1).min(cols);
            let style = match self.vocab.and_then(|v| v.index_of(&s.label)) {
                Some(i) => t.band(i),
                None if self.vocab.is_none() => t.band(label_hash(&s.label)),
                None => t.band_unknown(),
            };
            for c in c0..c1 {
                buf[(gx + c as u16, area.y)].set_char(' ').set_style(style);
            }
            // "▏G2": a boundary tick, then the label as far as it fits.
            let width = c1 - c0;
            let starts_here = s.start_ns >= w.t0;
            let mut text = String::new();
            if starts_here {
                text.push('▏');
            }
            text.push_str(&s.label);
            // An automatic segment's confidence (posterior margin, %), `?` under 50 %.
            if let Some(c) = conf.and_then(|c| c.get(first + k)) {
                text.push_str(&format!(" {c}%"));
                if *c < 50 {
                    text.push('?');
                }
            }
            if width >= 2 || !starts_here {
                buf.set_stringn(gx + c0 as u16, area.y, &text, width, style);
            } else {
                buf[(gx + c0 as u16, area.y)].set_char('▏').set_style(style);
            }
        }
        // Disagreements with the reference: every column they touch, in the disagreement style, `×` where the
        // band has no label text.
        for &(a, b) in self.disagreements {
            let (a, b) = (a.max(w.t0), b.min(w.t1));
            if a >= b {
                continue;
            }
            let (c0, c1) = (col(a), col(b).max(col(a) + 1).min(cols));
            for c in c0..c1 {
                let cell = &mut buf[(gx + c as u16, area.y)];
                if cell.symbol() == " " {
                    cell.set_char('×');
                }
                cell.set_style(t.disagreement());
            }
        }
        // The segment being made is drawn over what it will replace (inserts are exclusive).
        if let Some((a, b)) = self.pending {
            let (a, b) = (a.max(w.t0), b.min(w.t1));
            if a < b {
                let (c0, c1) = (col(a), col(b).max(col(a) + 1).min(cols));
                for c in c0..c1 {
                    buf[(gx + c as u16, area.y)]
                        .set_char('·')
                        .set_style(t.pending());
                }
            }
        }
    }
}
