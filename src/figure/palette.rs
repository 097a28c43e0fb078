//! The colours labels and series have everywhere: the TUI (as xterm-256 indices) and the figures (as sRGB).
//!
//! The palette is Okabe & Ito's colour-blind-safe set ("Color Universal Design", 2002). A label's colour is
//! its position in its vocabulary modulo 7 ([`label_index`]); figures use the palette's published sRGB values,
//! the TUI their nearest xterm-256 indices, so a G2 is sky blue in both.
//!
//! Greyscale: several Okabe-Ito colours have nearly the same lightness (orange L* 71 and sky blue L* 70), so
//! colour alone does not tell labels apart on a greyscale print. Figures add a hatch per label
//! ([`hatch_of`]): within each run of 7 labels, colours closer than [`MIN_LIGHTNESS_STEP`] in CIE L* get
//! different hatches, and each run of 7 uses its own three hatches, so the first 21 labels of a vocabulary
//! (JIGSAWS has 15) differ in lightness or hatch pairwise. Labels are also written inside their segments.

/// An sRGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Rgb(pub u8, pub u8, pub u8);

impl Rgb {
    /// `#rrggbb`, upper case (as plotters writes SVG fills).
    pub fn hex(self) -> String {
        format!("#{:02X}{:02X}{:02X}", self.0, self.1, self.2)
    }

    /// CIE L* (0 black … 100 white) of the colour on a D65 display: what a greyscale print keeps.
    pub fn lightness(self) -> f64 {
        fn linear(c: u8) -> f64 {
            let c = f64::from(c) / 255.0;
            if c <= 0.04045 {
                c / 12.92
            } else {
                ((c + 0.055) / 1.055).powf(2.4)
            }
        }
        // Relative luminance (Rec. 709 primaries), then CIE 1976 L*.
        let y = 0.2126 * linear(self.0) + 0.7152 * linear(self.1) + 0.0722 * linear(self.2);
        if y > 216.0 / 24389.0 {
            116.0 * y.cbrt() - 16.0
        } else {
            y * 24389.0 / 27.0
        }
    }

    /// Mix with white: `t = 0` the colour, `t = 1` white.
    pub fn tint(self, t: f64) -> Rgb {
        let t = t.clamp(0.0, 1.0);
        let m = |c: u8| (f64::from(c) + (255.0 - f64::from(c)) * t).round() as u8;
        Rgb(m(self.0), m(self.1), m(self.2))
    }
}

pub const BLACK: Rgb = Rgb(0, 0, 0);
pub const WHITE: Rgb = Rgb(255, 255, 255);

/// One palette colour: its sRGB value and the xterm-256 index the TUI shows, with a text colour readable on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PaletteColour {
    pub name: &'static str,
    pub rgb: Rgb,
    pub xterm: u8,
    /// Text on this colour: black on the light ones, white on blue and vermillion.
    pub on_rgb: Rgb,
    pub on_xterm: u8,
}

const fn colour(name: &'static str, rgb: Rgb, xterm: u8, dark: bool) -> PaletteColour {
    PaletteColour {
        name,
        rgb,
        xterm,
        on_rgb: if dark { WHITE } else { BLACK },
        on_xterm: if dark { 231 } else { 16 },
    }
}

/// Okabe-Ito: orange, sky blue, bluish green, yellow, blue, vermillion, reddish purple.
pub const OKABE_ITO: [PaletteColour; 7] = [
    colour("orange", Rgb(0xE6, 0x9F, 0x00), 214, false),
    colour("sky blue", Rgb(0x56, 0xB4, 0xE9), 74, false),
    colour("bluish green", Rgb(0x00, 0x9E, 0x73), 36, false),
    colour("yellow", Rgb(0xF0, 0xE4, 0x42), 185, false),
    colour("blue", Rgb(0x00, 0x72, 0xB2), 25, true),
    colour("vermillion", Rgb(0xD5, 0x5E, 0x00), 166, true),
    colour("reddish purple", Rgb(0xCC, 0x79, 0xA7), 175, false),
];

/// A label outside its track's vocabulary: mid grey (xterm 245).
pub const UNKNOWN: PaletteColour = colour("grey", Rgb(0x8A, 0x8A, 0x8A), 245, false);

/// Where an automatic track disagrees with its reference: vermillion (the TUI's disagreement style).
pub const DISAGREEMENT: Rgb = OKABE_ITO[5].rgb;

/// Colour of the `i`-th line of a plot (and of the `i`-th label of a vocabulary).
pub fn series(i: usize) -> &'static PaletteColour {
    &OKABE_ITO[i % OKABE_ITO.len()]
}

/// Lightness steps (CIE L*) below which two colours count as alike on a greyscale print.
pub const MIN_LIGHTNESS_STEP: f64 = 10.0;

/// A fill pattern drawn over a segment's colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Hatch {
    None,
    /// Lines rising to the right.
    Rising,
    /// Lines falling to the right.
    Falling,
    Horizontal,
    Vertical,
    Grid,
    Cross,
    Dots,
    /// Horizontal and rising lines.
    HorizontalRising,
}

/// Per colour index, which of its run's three hatches a label gets: a 3-colouring of the colours closer than
/// [`MIN_LIGHTNESS_STEP`] (orange–sky blue–reddish purple, bluish green–vermillion–reddish purple,
/// blue–vermillion; `lightness_pairs_are_told_apart` checks it).
const HATCH_SLOT: [usize; 7] = [1, 2, 1, 0, 0, 2, 0];
/// The three hatches of each run of 7 labels; no hatch appears in two runs.
const HATCH_RUNS: [[Hatch; 3]; 3] = [
    [Hatch::None, Hatch::Rising, Hatch::Falling],
    [Hatch::Horizontal, Hatch::Vertical, Hatch::Grid],
    [Hatch::Cross, Hatch::Dots, Hatch::HorizontalRising],
];

/// The hatch of the label with colour index `i` (labels past the 21st repeat the first run's).
pub fn hatch_of(i: usize) -> Hatch {
    let run = (i / OKABE_ITO.len()) % HATCH_RUNS.len();
    HATCH_RUNS[run][HATCH_SLOT[i % OKABE_ITO.len()]]
}

/// How a segment of a label is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LabelStyle {
    pub fill: Rgb,
    /// Text and hatch lines on the fill.
    pub ink: Rgb,
    pub hatch: Hatch,
    /// The label is not in its track's vocabulary.
    pub unknown: bool,
}

/// The style of colour index `i` (`None`: a label outside the vocabulary).
pub fn label_style(i: Option<usize>) -> LabelStyle {
    match i {
        Some(i) => {
            let c = series(i);
            LabelStyle {
                fill: c.rgb,
                ink: c.on_rgb,
                hatch: hatch_of(i),
                unknown: false,
            }
        }
        None => LabelStyle {
            fill: UNKNOWN.rgb,
            ink: UNKNOWN.on_rgb,
            hatch: Hatch::Cross,
            unknown: true,
        },
    }
}

/// The colour index of `label`: its position in `vocab`; without a vocabulary (free tiers) a stable hash of
/// the name; `None` for a label the vocabulary does not have.
pub fn label_index(
    vocab: Option<&crate::annotate::vocab::Vocabulary>,
    label: &str,
) -> Option<usize> {
    match vocab {
        Some(v) => v.index_of(label),
        None => Some(label_hash(label)),
    }
}

/// A stable colour index for labels of free tiers (no vocabulary to number them).
pub fn label_hash(s: &str) -> usize {
    s.bytes()
        .fold(0usize, |h, b| h.wrapping_mul(31).wrapping_add(b as usize))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lightness_of_black_white_and_grey() {
        assert!(BLACK.lightness().abs() < 1e-9);
        assert!((WHITE.lightness() - 100.0).abs() < 1e-6);
        // sRGB 119 is close to L* 50.
        assert!((Rgb(119, 119, 119).lightness() - 50.0).abs() < 0.5);
        assert_eq!(OKABE_ITO[4].rgb.hex(), "#0072B2");
    }

    /// Every pair among the first 21 labels of a vocabulary is told apart on a greyscale print: by at least
    /// `MIN_LIGHTNESS_STEP` of lightness or by its hatch. Adjacent labels (G1, G2) always differ in hatch
    /// or lightness too.
    #[test]
    fn lightness_pairs_are_told_apart() {
        let n = OKABE_ITO.len() * HATCH_RUNS.len();
        for i in 0..n {
            for j in i + 1..n {
                let (a, b) = (label_style(Some(i)), label_style(Some(j)));
                let dl = (a.fill.lightness() - b.fill.lightness()).abs();
                assert!(
                    dl >= MIN_LIGHTNESS_STEP || a.hatch != b.hatch,
                    "labels {i} and {j}: ΔL* {dl:.1} and both {:?}",
                    a.hatch
                );
            }
        }
        // The palette itself has close pairs: the hatches are needed.
        let l: Vec<f64> = OKABE_ITO.iter().map(|c| c.rgb.lightness()).collect();
        assert!((l[0] - l[1]).abs() < 2.0, "{l:?}");
        // Text is readable on each fill: at least 40 L* apart.
        for c in OKABE_ITO.iter().chain([&UNKNOWN]) {
            let d = (c.rgb.lightness() - c.on_rgb.lightness()).abs();
            assert!(d >= 40.0, "{} text contrast {d:.1}", c.name);
        }
    }

    #[test]
    fn unknown_labels_and_free_tiers() {
        assert!(label_style(None).unknown);
        assert_eq!(label_index(None, "x"), Some(label_hash("x")));
        assert_eq!(label_hash("G1"), label_hash("G1"));
    }
}
