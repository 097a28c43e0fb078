//! The video pane: the camera frame nearest the cursor (drawn by ratatui-image from what the player
//! thread prepared), its stream, frame number and time, or why there is no frame.

use crate::tui::app::App;
use crate::tui::video::inner;
use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::widgets::{Block, Borders, Paragraph, Widget, Wrap};

pub struct VideoPane<'a> {
    pub app: &'a App,
}

impl Widget for VideoPane<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        let app = self.app;
        let t = &app.theme;
        let Some(d) = app.doc() else { return };
        let stream = app.video_stream();
        let n = d.images.len();
        let shown = app
            .video
            .shown
            .as_ref()
            .filter(|(k, _)| stream.is_some_and(|s| s.name == k.stream));
        let which = if n > 1 {
            format!("{}/{n} ", app.video.stream.min(n - 1) + 1)
        } else {
            String::new()
        };
        // The frame and time always show: a long stream name gives way (elided in its middle).
        let room = |rest: &str| (area.width as usize).saturating_sub(2 + rest.chars().count());
        let title = match (stream, shown) {
            (Some(s), Some((k, _))) => {
                let at = s.frames.get(k.index).map_or(0.0, |f| d.rel_s(f.time_ns));
                let rest = format!(" · #{} · {at:.2} s ", k.index);
                let name = elide_middle(&s.name, room(&format!(" {which}{rest}")));
                format!(" {which}{name}{rest}")
            }
            (Some(s), None) => {
                let name = elide_middle(&s.name, room(&format!(" {which} ")));
                format!(" {which}{name} ")
            }
            (None, _) => " video ".to_string(),
        };
        let block = Block::default()
            .borders(Borders::ALL)
            .border_style(t.axis())
            .title(title)
            .title_style(t.title());
        block.render(area, buf);
        let inside = inner(area);
        if inside.width == 0 || inside.height == 0 {
            return;
        }
        let text = |msg: String, style, buf: &mut Buffer| {
            Paragraph::new(msg)
                .style(style)
                .wrap(Wrap { trim: true })
                .render(inside, buf);
        };
        if let Some(e) = &app.video.error {
            text(e.clone(), t.error(), buf);
            return;
        }
        match shown {
            Some((_, img)) => {
                let size = img.0.size();
                let x = inside.x + inside.width.saturating_sub(size.width) / 2;
                let y = inside.y + inside.height.saturating_sub(size.height) / 2;
                let at = Rect::new(
                    x,
                    y,
                    size.width.min(inside.width),
                    size.height.min(inside.height),
                );
                ratatui_image::Image::new(&img.0)
                    .allow_clipping(true)
                    .render(at, buf);
            }
            None if stream.is_some() => text("decoding…".into(), t.dim(), buf),
            None => text(
                "no image stream or video in this session (V closes the pane)".into(),
                t.dim(),
                buf,
            ),
        }
    }
}

/// `s` in at most `max` characters: its start and end around a "…" when it is longer.
fn elide_middle(s: &str, max: usize) -> String {
    let n = s.chars().count();
    if n <= max {
        return s.to_string();
    }
    if max < 3 {
        return s.chars().take(max).collect();
    }
    let tail = (max - 1) / 2;
    let head = max - 1 - tail;
    let start: String = s.chars().take(head).collect();
    let end: String = s.chars().skip(n - tail).collect();
    format!("{start}…{end}")
}

#[cfg(test)]
mod tests {
    use super::elide_middle;

    #[test]
    fn long_names_keep_their_start_and_end() {
        assert_eq!(
            elide_middle("/endoscope/left/image_raw/compressed", 99),
            "/endoscope/left/image_raw/compressed"
        );
        let e = elide_middle("/endoscope/left/image_raw/compressed", 21);
        assert_eq!(e, "/endoscope…compressed");
        assert_eq!(e.chars().count(), 21);
        assert_eq!(elide_middle("abcdef", 2), "ab");
        assert_eq!(elide_middle("abcdef", 0), "");
    }
}
