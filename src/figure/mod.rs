//! Figures of sessions and evaluations (`surgemark plot`, `surgemark evaluate --plot`), drawn with plotters
//! to SVG or PNG (`docs/figures.md`).
//!
//! - [`palette`]: the label and series colours shared with the TUI, and the hatches that keep labels apart in
//!   greyscale.
//! - [`spec`]: what a figure shows, as data, built by pure functions from sessions, tracks, GMR reproductions
//!   and reviews.
//! - `draw`: the layout in pixels, on any plotters backend; [`render_session`] and [`render_confusion`] return
//!   the file's bytes. Text is set in DejaVu Sans, compiled in (`assets/fonts`), so a PNG looks the same on
//!   every machine whatever fonts it has; SVG names the font family and leaves it to the viewer.

pub mod draw;
pub mod evaluation;
pub mod palette;
pub mod spec;

use plotters::prelude::*;
use std::path::Path;

pub use spec::{ConfusionFigure, SessionFigure};

/// The font of every figure (Bitstream Vera licence: `assets/fonts/DejaVuSans-LICENSE.txt`).
const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Largest width or height accepted, in pixels (a PNG buffer is 3 bytes a pixel).
pub const MAX_SIDE: u32 = 10_000;
/// Smallest width or height accepted, in pixels.
pub const MIN_SIDE: u32 = 200;

#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    #[error(
        "{path}: unknown figure format {ext:?}: end the file name in .svg or .png",
        path = .path.display()
    )]
    UnknownFormat {
        path: std::path::PathBuf,
        ext: String,
    },
    #[error("figure size {width}×{height} px: each side must be {MIN_SIDE} to {MAX_SIDE} px")]
    Size { width: u32, height: u32 },
    #[error("the figure does not fit: {0}")]
    TooSmall(String),
    #[error("drawing the figure failed: {0}")]
    Draw(String),
    #[error("encoding the PNG failed: {0}")]
    Png(String),
}

/// File formats of figures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Svg,
    Png,
}

impl Format {
    /// The format a file name asks for by its extension (any case).
    pub fn of_path(path: &Path) -> Result<Format, FigureError> {
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        match ext.as_str() {
            "svg" => Ok(Format::Svg),
            "png" => Ok(Format::Png),
            _ => Err(FigureError::UnknownFormat {
                path: path.to_path_buf(),
                ext,
            }),
        }
    }

    pub fn extension(self) -> &'static str {
        match self {
            Format::Svg => "svg",
            Format::Png => "png",
        }
    }
}

fn check_size(width: u32, height: u32) -> Result<(), FigureError> {
    if !(MIN_SIDE..=MAX_SIDE).contains(&width) || !(MIN_SIDE..=MAX_SIDE).contains(&height) {
        return Err(FigureError::Size { width, height });
    }
    Ok(())
}

/// Register the compiled-in font with plotters, once per process.
fn fonts() -> Result<(), FigureError> {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(FigureError::Draw(
            "the compiled-in font assets/fonts/DejaVuSans.ttf is not a valid font".to_string(),
        ))
    }
}

/// A figure drawn on the SVG and on the bitmap backend (any lifetime of their buffers).
type SvgDrawing<'a> =
    &'a dyn Fn(&DrawingArea<SVGBackend<'_>, plotters::coord::Shift>) -> Result<(), FigureError>;
type BitmapDrawing<'a> =
    &'a dyn Fn(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<(), FigureError>;

/// Draw with `f` on a backend of the format and return the file's bytes. A panic inside the drawing library
/// becomes an error, never an abort of the command.
fn render(
    width: u32,
    height: u32,
    format: Format,
    f: SvgDrawing<'_>,
    g: BitmapDrawing<'_>,
) -> Result<Vec<u8>, FigureError> {
    check_size(width, height)?;
    fonts()?;
    let run = || -> Result<Vec<u8>, FigureError> {
        match format {
            Format::Svg => {
                let mut s = String::new();
                {
                    let root = SVGBackend::with_string(&mut s, (width, height)).into_drawing_area();
                    f(&root)?;
                    root.present()
                        .map_err(|e| FigureError::Draw(e.to_string()))?;
                }
                Ok(s.into_bytes())
            }
            Format::Png => {
                let mut buf = vec![0u8; width as usize * height as usize * 3];
                {
                    let root =
                        BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
                    g(&root)?;
                    root.present()
                        .map_err(|e| FigureError::Draw(e.to_string()))?;
                }
                encode_png(&buf, width, height)
            }
        }
    };
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(run)).unwrap_or_else(|p| {
        let msg = p
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic in the drawing library".to_string());
        Err(FigureError::Draw(msg))
    })
}

/// An RGB buffer as PNG bytes.
pub fn encode_png(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>, FigureError> {
    let mut out = Vec::new();
    {
        let mut e = png::Encoder::new(&mut out, width, height);
        e.set_color(png::ColorType::Rgb);
        e.set_depth(png::BitDepth::Eight);
        let mut w = e
            .write_header()
            .map_err(|e| FigureError::Png(e.to_string()))?;
        w.write_image_data(rgb)
            .map_err(|e| FigureError::Png(e.to_string()))?;
        w.finish().map_err(|e| FigureError::Png(e.to_string()))?;
    }
    Ok(out)
}

/// The bytes of a plots-and-ribbons figure.
pub fn render_session(fig: &SessionFigure, format: Format) -> Result<Vec<u8>, FigureError> {
    render(
        fig.width,
        fig.height,
        format,
        &|root| draw::session(root, fig),
        &|root| draw::session(root, fig),
    )
}

/// The bytes of a confusion-matrix figure.
pub fn render_confusion(fig: &ConfusionFigure, format: Format) -> Result<Vec<u8>, FigureError> {
    render(
        fig.width,
        fig.height,
        format,
        &|root| draw::confusion(root, fig),
        &|root| draw::confusion(root, fig),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_by_extension() {
        assert_eq!(
            Format::of_path(Path::new("a/F.SVG")).ok(),
            Some(Format::Svg)
        );
        assert_eq!(Format::of_path(Path::new("F.png")).ok(), Some(Format::Png));
        let e = Format::of_path(Path::new("F.jpg")).expect_err("jpg");
        assert!(
            e.to_string().contains("F.jpg") && e.to_string().contains(".svg"),
            "{e}"
        );
        assert!(Format::of_path(Path::new("F")).is_err());
    }

    #[test]
    fn sizes_are_bounded() {
        assert!(check_size(800, 600).is_ok());
        assert!(check_size(10, 600).is_err());
        assert!(check_size(800, 100_000).is_err());
    }

    #[test]
    fn a_confusion_matrix_in_svg_and_png() {
        let f = ConfusionFigure {
            title: "t".into(),
            width: 300,
            height: 300,
            labels: vec!["G1".into(), "G2".into()],
            counts: vec![vec![5, 1], vec![0, 3]],
            row_title: "manual".into(),
            column_title: "automatic".into(),
        };
        let svg = String::from_utf8(render_confusion(&f, Format::Svg).expect("svg")).expect("utf8");
        // 5 of 6 frames of row G1: the share written in its cell (plotters puts text on its own line).
        assert!(svg.contains("\n83%\n"), "{svg}");
        let png = render_confusion(&f, Format::Png).expect("png");
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    }
}
