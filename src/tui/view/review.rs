//! The review panel: agreement scores of automatic against manual tracks and of other annotators against this
//! one (text prepared by `tui::ml::review_text` in `update`), in place of the plots.

use crate::tui::app::App;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::{Block, Borders, Widget};

use super::fit_label;

pub struct ReviewPanel<'a> {
    pub app: &'a App,
}

impl Widget for ReviewPanel<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        if area.height < 3 || area.width < 10 {
            return;
        }
        let t = &self.app.theme;
        let ml = &self.app.ml;
        let (h, n) = ((area.height - 2) as usize, ml.review.len());
        let first = ml.review_scroll.min(n.saturating_sub(1));
        let title = if n > h {
            format!(
                " review · lines {}–{} of {n} · j/k scroll · boundary tolerance 1 s · v closes ",
                first + 1,
                (first + h).min(n)
            )
        } else {
            " review · boundary tolerance 1 s · v closes ".to_string()
        };
        let block = Block::default()
            .borders(Borders::ALL)
            .border_style(t.axis())
            .title(title)
            .title_style(t.title());
        let inner = block.inner(area);
        block.render(area, buf);
        let w = inner.width as usize;
        for (k, line) in ml
            .review
            .iter()
            .skip(first)
            .take(inner.height as usize)
            .enumerate()
        {
            let style = if line.contains(" vs ") && !line.starts_with(' ') {
                t.title()
            } else {
                t.base()
            };
            buf.set_stringn(inner.x, inner.y + k as u16, fit_label(line, w), w, style);
        }
    }
}
