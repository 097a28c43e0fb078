//! Every colour of the TUI. Views ask the theme for a style by meaning (`cursor`, `band(i)`); they never name a
//! colour.
//!
//! The palette is Okabe & Ito's colour-blind-safe set ("Color Universal Design", 2002), mapped to the nearest
//! xterm-256 indices so it looks the same in terminals without true colour. With `NO_COLOR` set and non-empty
//! (<https://no-color.org>) there are no colours at all: only bold, reverse, underline and dim.

use ratatui::style::{Color, Modifier, Style};

use crate::figure::palette;

/// Okabe-Ito, xterm-256 approximations: orange, sky blue, bluish green, yellow, blue, vermillion, reddish purple
/// (`figure::palette`, which the figures draw in sRGB).
const OKABE_ITO: [u8; 7] = {
    let mut out = [0; 7];
    let mut i = 0;
    while i < 7 {
        out[i] = palette::OKABE_ITO[i].xterm;
        i += 1;
    }
    out
};
/// Text colour readable on each palette colour (black on the light ones, white on blue and vermillion).
const ON_OKABE_ITO: [u8; 7] = {
    let mut out = [0; 7];
    let mut i = 0;
    while i < 7 {
        out[i] = palette::OKABE_ITO[i].on_xterm;
        i += 1;
    }
    out
};

#[derive(Debug, Clone, PartialEq)]
pub struct Theme {
    /// False under NO_COLOR.
    pub color: bool,
}

impl Default for Theme {
    fn default() -> Self {
        Theme::from_env()
    }
}

impl Theme {
    /// Colours unless `NO_COLOR` is set to a non-empty value.
    pub fn from_env() -> Theme {
        let no_color = std::env::var_os("NO_COLOR").is_some_and(|v| !v.is_empty());
        Theme { color: !no_color }
    }

    pub fn colored() -> Theme {
        Theme { color: true }
    }

    pub fn monochrome() -> Theme {
        Theme { color: false }
    }

    fn pick(&self, colored: Style, plain: Style) -> Style {
        if self.color { colored } else { plain }
    }

    pub fn base(&self) -> Style {
        Style::new()
    }

    /// Line colour of the i-th series of a plot.
    pub fn series(&self, i: usize) -> Style {
        self.pick(
            Style::new().fg(Color::Indexed(OKABE_ITO[i % OKABE_ITO.len()])),
            Style::new(),
        )
    }

    /// Colour band of a segment whose label has index `i` in its vocabulary.
    pub fn band(&self, i: usize) -> Style {
        let k = i % OKABE_ITO.len();
        self.pick(
            Style::new()
                .bg(Color::Indexed(OKABE_ITO[k]))
                .fg(Color::Indexed(ON_OKABE_ITO[k])),
            Style::new().add_modifier(Modifier::REVERSED),
        )
    }

    /// A band of a label outside the track's vocabulary.
    pub fn band_unknown(&self) -> Style {
        self.pick(
            Style::new().bg(Color::Indexed(245)).fg(Color::Indexed(16)),
            Style::new().add_modifier(Modifier::REVERSED | Modifier::ITALIC),
        )
    }

    /// The begin mark of a segment being made, and the open segment of template / playback marking.
    pub fn pending(&self) -> Style {
        self.pick(
            Style::new().fg(Color::Indexed(231)).bg(Color::Indexed(240)),
            Style::new().add_modifier(Modifier::UNDERLINED),
        )
    }

    /// Columns of an automatic track that disagree with its reference: vermillion, bold (reverse + bold
    /// without colour).
    pub fn disagreement(&self) -> Style {
        self.pick(
            Style::new()
                .bg(Color::Indexed(OKABE_ITO[5]))
                .fg(Color::Indexed(231))
                .add_modifier(Modifier::BOLD),
            Style::new().add_modifier(Modifier::REVERSED | Modifier::BOLD),
        )
    }

    /// The cursor column in plots and tracks.
    pub fn cursor(&self) -> Style {
        self.pick(
            Style::new().bg(Color::Indexed(252)).fg(Color::Indexed(16)),
            Style::new().add_modifier(Modifier::REVERSED),
        )
    }

    pub fn axis(&self) -> Style {
        self.pick(
            Style::new().fg(Color::Indexed(245)),
            Style::new().add_modifier(Modifier::DIM),
        )
    }

    pub fn title(&self) -> Style {
        Style::new().add_modifier(Modifier::BOLD)
    }

    pub fn focused_title(&self) -> Style {
        Style::new().add_modifier(Modifier::BOLD | Modifier::UNDERLINED)
    }

    /// Track names in the gutter; the active one stands out.
    pub fn track_name(&self, active: bool, read_only: bool) -> Style {
        match (active, read_only) {
            (true, _) => Style::new().add_modifier(Modifier::BOLD | Modifier::REVERSED),
            (false, true) => self.pick(
                Style::new()
                    .fg(Color::Indexed(245))
                    .add_modifier(Modifier::ITALIC),
                Style::new().add_modifier(Modifier::DIM),
            ),
            (false, false) => Style::new(),
        }
    }

    pub fn status_bar(&self) -> Style {
        self.pick(
            Style::new().bg(Color::Indexed(236)).fg(Color::Indexed(252)),
            Style::new().add_modifier(Modifier::REVERSED),
        )
    }

    /// The mode name at the left of the status bar.
    pub fn mode(&self) -> Style {
        self.pick(
            Style::new()
                .bg(Color::Indexed(74))
                .fg(Color::Indexed(16))
                .add_modifier(Modifier::BOLD),
            Style::new().add_modifier(Modifier::BOLD),
        )
    }

    pub fn saved(&self) -> Style {
        self.pick(
            Style::new().fg(Color::Indexed(36)).bg(Color::Indexed(236)),
            Style::new(),
        )
    }

    pub fn unsaved(&self) -> Style {
        self.pick(
            Style::new().fg(Color::Indexed(214)).bg(Color::Indexed(236)),
            Style::new().add_modifier(Modifier::BOLD),
        )
    }

    pub fn error(&self) -> Style {
        self.pick(
            Style::new()
                .fg(Color::Indexed(166))
                .add_modifier(Modifier::BOLD),
            Style::new().add_modifier(Modifier::BOLD | Modifier::UNDERLINED),
        )
    }

    pub fn message(&self) -> Style {
        Style::new()
    }

    pub fn hint_key(&self) -> Style {
        self.pick(
            Style::new()
                .fg(Color::Indexed(74))
                .add_modifier(Modifier::BOLD),
            Style::new().add_modifier(Modifier::BOLD),
        )
    }

    pub fn hint_text(&self) -> Style {
        self.pick(Style::new().fg(Color::Indexed(245)), Style::new())
    }

    pub fn popup(&self) -> Style {
        Style::new()
    }

    pub fn popup_border(&self) -> Style {
        self.pick(
            Style::new().fg(Color::Indexed(74)),
            Style::new().add_modifier(Modifier::BOLD),
        )
    }

    /// The selected row of a list.
    pub fn selected(&self) -> Style {
        self.pick(
            Style::new()
                .bg(Color::Indexed(238))
                .add_modifier(Modifier::BOLD),
            Style::new().add_modifier(Modifier::REVERSED),
        )
    }

    /// Characters of a list item that match the fuzzy search.
    pub fn matched(&self) -> Style {
        self.pick(
            Style::new()
                .fg(Color::Indexed(214))
                .add_modifier(Modifier::BOLD),
            Style::new().add_modifier(Modifier::UNDERLINED),
        )
    }

    /// A marked (multi-selected) item.
    pub fn marked(&self) -> Style {
        self.pick(
            Style::new().fg(Color::Indexed(36)),
            Style::new().add_modifier(Modifier::BOLD),
        )
    }

    pub fn dim(&self) -> Style {
        self.pick(
            Style::new().fg(Color::Indexed(245)),
            Style::new().add_modifier(Modifier::DIM),
        )
    }

    /// Progress gauge of a load or job.
    pub fn gauge(&self) -> Style {
        self.pick(
            Style::new().fg(Color::Indexed(74)).bg(Color::Indexed(236)),
            Style::new().add_modifier(Modifier::REVERSED),
        )
    }

    /// GMR mean line and its ±1σ / ±2σ bands (filled by the pipeline's overlays).
    pub fn overlay_mean(&self) -> Style {
        self.pick(
            Style::new()
                .fg(Color::Indexed(231))
                .add_modifier(Modifier::BOLD),
            Style::new().add_modifier(Modifier::BOLD),
        )
    }

    pub fn overlay_band(&self, sigma: u8) -> Style {
        let c = if sigma <= 1 { 244 } else { 239 };
        self.pick(
            Style::new().fg(Color::Indexed(c)),
            Style::new().add_modifier(Modifier::DIM),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// NO_COLOR means no colour anywhere, in every style the views can ask for.
    #[test]
    fn monochrome_has_no_colours() {
        let t = Theme::monochrome();
        let mut styles = vec![
            t.base(),
            t.band_unknown(),
            t.pending(),
            t.cursor(),
            t.axis(),
            t.title(),
            t.focused_title(),
            t.status_bar(),
            t.mode(),
            t.saved(),
            t.unsaved(),
            t.error(),
            t.message(),
            t.hint_key(),
            t.hint_text(),
            t.popup(),
            t.popup_border(),
            t.selected(),
            t.matched(),
            t.marked(),
            t.dim(),
            t.gauge(),
            t.overlay_mean(),
            t.overlay_band(1),
            t.overlay_band(2),
        ];
        for i in 0..20 {
            styles.push(t.series(i));
            styles.push(t.band(i));
        }
        for a in [true, false] {
            for r in [true, false] {
                styles.push(t.track_name(a, r));
            }
        }
        for s in styles {
            assert_eq!((s.fg, s.bg), (None, None), "{s:?}");
        }
        assert_ne!(Theme::colored().band(0), Theme::colored().band(1));
    }
}
