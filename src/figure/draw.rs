//! Drawing a figure spec with plotters, on any of its backends (SVG into a string, RGB into a buffer). Every
//! position is computed here in pixels (axes, ticks, ribbons, hatches), so the panels and ribbons of a figure
//! share one time axis exactly and the layout is the same in SVG and PNG.

use super::FigureError;
use super::palette::{self, Hatch, Rgb};
use super::spec::{ConfusionFigure, SessionFigure, layout};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

type Area<DB> = DrawingArea<DB, plotters::coord::Shift>;

fn err(e: impl std::fmt::Display) -> FigureError {
    FigureError::Draw(e.to_string())
}

fn rgba(c: Rgb, alpha: f64) -> RGBAColor {
    RGBAColor(c.0, c.1, c.2, alpha)
}

fn stroke(c: Rgb, alpha: f64, width: u32) -> ShapeStyle {
    ShapeStyle {
        color: rgba(c, alpha),
        filled: false,
        stroke_width: width,
    }
}

fn fill(c: Rgb, alpha: f64) -> ShapeStyle {
    ShapeStyle {
        color: rgba(c, alpha),
        filled: true,
        stroke_width: 0,
    }
}

fn text_style(size: f64, c: Rgb, h: HPos, v: VPos) -> TextStyle<'static> {
    // plotters sets a font of size s at s / 1.24 px per em: sizes here are pixels per em.
    FontDesc::new(FontFamily::SansSerif, size * 1.24, FontStyle::Normal)
        .color(&RGBColor(c.0, c.1, c.2))
        .pos(Pos::new(h, v))
}

const AXIS: Rgb = Rgb(0x40, 0x40, 0x40);
const GRID: Rgb = Rgb(0xE2, 0xE2, 0xE2);
/// GMR bands on a white page: the TUI's greys (xterm 239 / 244 lines on a dark terminal) as light fills,
/// the mean dark where the TUI draws it bright.
const BAND2: Rgb = Rgb(0xE6, 0xE6, 0xE6);
const BAND1: Rgb = Rgb(0xC4, 0xC4, 0xC4);
const MEAN: Rgb = Rgb(0x1A, 0x1A, 0x1A);

/// About `target` round tick values covering `[lo, hi]` (1, 2, 5 × 10^k steps).
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo || target == 0 {
        return Vec::new();
    }
    let raw = (hi - lo) / target as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let mut step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let count = |step: f64| (hi / step).floor() - (lo / step).ceil() + 1.0;
    // At least two ticks (three where asked for more), or a panel has no scale: the next smaller
    // 1-2-5 step until it has them.
    let want = target.clamp(2, 3) as f64;
    for _ in 0..12 {
        if count(step) >= want {
            break;
        }
        let m = (step / 10f64.powf(step.log10().floor())).round();
        step *= if m < 4.0 { 0.5 } else { 0.4 };
    }
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    if last - first > 1000 {
        return Vec::new();
    }
    (first..=last).map(|k| k as f64 * step).collect()
}

/// A tick value with as many decimals as the step needs.
fn tick_text(v: f64, ticks: &[f64]) -> String {
    let step = match ticks {
        [a, b, ..] => (b - a).abs(),
        _ => 1.0,
    };
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()).clamp(0.0, 9.0) as usize
    };
    let s = format!("{v:.decimals$}");
    if s.starts_with('-') && s.trim_start_matches(['-', '0', '.']).is_empty() {
        s[1..].to_string()
    } else {
        s
    }
}

/// Lines (and dots, as zero-length lines) that hatch the pixel rectangle `[x0, x1] × [y0, y1]`, `spacing`
/// apart, on a grid anchored at the page's origin so neighbouring segments' hatches line up.
pub fn hatch_lines(
    (x0, y0, x1, y1): (i32, i32, i32, i32),
    hatch: Hatch,
    spacing: i32,
) -> Vec<((i32, i32), (i32, i32))> {
    let mut out = Vec::new();
    if x1 <= x0 || y1 <= y0 || spacing <= 0 {
        return out;
    }
    let first = |from: i32| from.div_euclid(spacing) * spacing + spacing;
    let rising = |out: &mut Vec<_>| {
        // x + y = c.
        let mut c = first(x0 + y0);
        while c < x1 + y1 {
            let (a, b) = ((c - y1).max(x0), (c - y0).min(x1));
            if a < b {
                out.push(((a, c - a), (b, c - b)));
            }
            c += spacing;
        }
    };
    let falling = |out: &mut Vec<_>| {
        // y - x = c.
        let mut c = first(y0 - x1);
        while c < y1 - x0 {
            let (a, b) = ((y0 - c).max(x0), (y1 - c).min(x1));
            if a < b {
                out.push(((a, a + c), (b, b + c)));
            }
            c += spacing;
        }
    };
    let horizontal = |out: &mut Vec<_>| {
        let mut y = first(y0);
        while y < y1 {
            out.push(((x0, y), (x1, y)));
            y += spacing;
        }
    };
    let vertical = |out: &mut Vec<_>| {
        let mut x = first(x0);
        while x < x1 {
            out.push(((x, y0), (x, y1)));
            x += spacing;
        }
    };
    match hatch {
        Hatch::None => {}
        Hatch::Rising => rising(&mut out),
        Hatch::Falling => falling(&mut out),
        Hatch::Horizontal => horizontal(&mut out),
        Hatch::Vertical => vertical(&mut out),
        Hatch::Grid => {
            horizontal(&mut out);
            vertical(&mut out);
        }
        Hatch::Cross => {
            rising(&mut out);
            falling(&mut out);
        }
        Hatch::HorizontalRising => {
            horizontal(&mut out);
            rising(&mut out);
        }
        Hatch::Dots => {
            let mut y = first(y0);
            while y < y1 {
                let mut x = first(x0);
                while x < x1 {
                    out.push(((x, y), (x, y)));
                    x += spacing;
                }
                y += spacing;
            }
        }
    }
    out
}

/// Split a pixel polyline into the dashes of `pattern` (on, off, on, off … lengths); solid when empty.
pub fn dash_polyline(points: &[(f64, f64)], pattern: &[f64]) -> Vec<Vec<(f64, f64)>> {
    if pattern.is_empty() || pattern.iter().any(|l| l.is_nan() || *l <= 0.0) {
        return vec![points.to_vec()];
    }
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut k = 0; // index into pattern: even = on
    let mut left = pattern[0];
    let mut cur: Vec<(f64, f64)> = points.first().map(|&p| vec![p]).unwrap_or_default();
    for w in points.windows(2) {
        let (mut a, b) = (w[0], w[1]);
        let mut len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        while len > left {
            let f = left / len;
            let p = (a.0 + (b.0 - a.0) * f, a.1 + (b.1 - a.1) * f);
            if k % 2 == 0 {
                cur.push(p);
                out.push(std::mem::take(&mut cur));
            } else {
                cur = vec![p];
            }
            len -= left;
            a = p;
            k = (k + 1) % pattern.len();
            left = pattern[k];
        }
        left -= len;
        if k % 2 == 0 {
            cur.push(b);
        }
    }
    if k % 2 == 0 && cur.len() > 1 {
        out.push(cur);
    }
    out
}

/// The page: `x0..x1` is the plot area shared by panels and ribbons.
struct TimeAxis {
    t0: f64,
    t1: f64,
    x0: i32,
    x1: i32,
}

impl TimeAxis {
    fn x(&self, t: f64) -> f64 {
        self.x0 as f64 + (t - self.t0) / (self.t1 - self.t0) * (self.x1 - self.x0) as f64
    }
    fn xi(&self, t: f64) -> i32 {
        self.x(t).round().clamp(self.x0 as f64, self.x1 as f64) as i32
    }
}

fn draw_text<DB: DrawingBackend>(
    root: &Area<DB>,
    s: &str,
    (x, y): (i32, i32),
    style: &TextStyle<'_>,
) -> Result<(), FigureError> {
    root.draw(&Text::new(s.to_string(), (x, y), style.clone()))
        .map_err(err)
}

fn text_width<DB: DrawingBackend>(root: &Area<DB>, s: &str, style: &TextStyle<'_>) -> i32 {
    root.estimate_text_size(s, style)
        .map_or(s.chars().count() as i32 * 7, |(w, _)| w as i32)
}

/// `s`, cut with "…" to fit `width` pixels.
fn fit<DB: DrawingBackend>(root: &Area<DB>, s: &str, style: &TextStyle<'_>, width: i32) -> String {
    if text_width(root, s, style) <= width {
        return s.to_string();
    }
    let chars: Vec<char> = s.chars().collect();
    for n in (1..chars.len()).rev() {
        let cut: String = chars[..n].iter().collect::<String>() + "…";
        if text_width(root, &cut, style) <= width {
            return cut;
        }
    }
    "…".to_string()
}

/// Draw the plots-and-ribbons figure on `root` (of the figure's size).
pub fn session<DB: DrawingBackend>(root: &Area<DB>, f: &SessionFigure) -> Result<(), FigureError> {
    root.fill(&WHITE).map_err(err)?;
    let w = f.width as i32;
    let axis = TimeAxis {
        t0: f.t0_s,
        t1: f.t1_s,
        x0: layout::LEFT as i32,
        x1: w - layout::RIGHT as i32,
    };
    if axis.t1 <= axis.t0 || axis.x1 <= axis.x0 + 10 {
        return Err(FigureError::TooSmall(format!(
            "{} px wide: give --width of at least {}",
            f.width,
            layout::LEFT + layout::RIGHT + 100
        )));
    }
    draw_text(
        root,
        &f.title,
        (12, layout::TITLE as i32 / 2),
        &text_style(17.0, palette::BLACK, HPos::Left, VPos::Center),
    )?;
    let strips = f.ribbons.iter().filter(|r| r.mismatches.is_some()).count();
    let ribbons_h = layout::ribbons_height(f.ribbons.len(), strips) as i32;
    let fixed = (layout::TITLE + layout::X_AXIS + layout::BOTTOM) as i32 + ribbons_h;
    let n = f.panels.len() as i32;
    let panel_h = if n > 0 {
        (f.height as i32 - fixed) / n
    } else {
        0
    };
    if n > 0 && panel_h < layout::PANEL_MIN as i32 {
        return Err(FigureError::TooSmall(format!(
            "{} px high for {} panels and {} ribbons: give --height of at least {}",
            f.height,
            n,
            f.ribbons.len(),
            layout::min_height(f.panels.len(), f.ribbons.len(), strips)
        )));
    }
    let ticks = nice_ticks(f.t0_s, f.t1_s, ((axis.x1 - axis.x0) / 90).max(2) as usize);
    let mut y = layout::TITLE as i32;
    for p in &f.panels {
        panel(root, &axis, &ticks, p, y, y + panel_h)?;
        y += panel_h;
    }
    let label = text_style(12.0, palette::BLACK, HPos::Right, VPos::Center);
    let top = y + layout::GAP as i32;
    y = top;
    for r in &f.ribbons {
        let (y0, y1) = (y, y + layout::RIBBON as i32);
        let name = fit(root, &r.name, &label, axis.x0 - 14);
        draw_text(root, &name, (axis.x0 - 8, (y0 + y1) / 2), &label)?;
        root.draw(&Rectangle::new(
            [(axis.x0, y0), (axis.x1, y1)],
            fill(Rgb(0xF4, 0xF4, 0xF4), 1.0),
        ))
        .map_err(err)?;
        for s in &r.segments {
            let (a, b) = (axis.xi(s.t0_s), axis.xi(s.t1_s).max(axis.xi(s.t0_s) + 1));
            root.draw(&Rectangle::new([(a, y0), (b, y1)], fill(s.style.fill, 1.0)))
                .map_err(err)?;
            for (p, q) in hatch_lines((a, y0, b, y1), s.style.hatch, 7) {
                let st = stroke(s.style.ink, 0.45, 1);
                if p == q {
                    root.draw(&Rectangle::new(
                        [p, (q.0 + 1, q.1 + 1)],
                        fill(s.style.ink, 0.5),
                    ))
                    .map_err(err)?;
                } else {
                    root.draw(&PathElement::new(vec![p, q], st)).map_err(err)?;
                }
            }
            // A white boundary between touching segments, so equal-looking neighbours separate.
            root.draw(&PathElement::new(
                vec![(a, y0), (a, y1)],
                stroke(palette::WHITE, 1.0, 1),
            ))
            .map_err(err)?;
            let ts = text_style(11.0, s.style.ink, HPos::Center, VPos::Center);
            let tw = text_width(root, &s.label, &ts);
            if tw + 6 <= b - a {
                // The label on a plain patch of its fill, readable over the hatch.
                let (cx, cy) = ((a + b) / 2, (y0 + y1) / 2);
                root.draw(&Rectangle::new(
                    [(cx - tw / 2 - 2, cy - 7), (cx + tw / 2 + 2, cy + 7)],
                    fill(s.style.fill, 1.0),
                ))
                .map_err(err)?;
                draw_text(root, &s.label, (cx, cy), &ts)?;
            }
        }
        y = y1 + layout::GAP as i32;
        if let Some(m) = &r.mismatches {
            let (s0, s1) = (y, y + layout::STRIP as i32);
            draw_text(
                root,
                "≠ manual",
                (axis.x0 - 8, (s0 + s1) / 2),
                &text_style(10.0, AXIS, HPos::Right, VPos::Center),
            )?;
            root.draw(&Rectangle::new(
                [(axis.x0, s0), (axis.x1, s1)],
                stroke(GRID, 1.0, 1),
            ))
            .map_err(err)?;
            for &(a, b) in m {
                let (a, b) = (axis.xi(a), axis.xi(b).max(axis.xi(a) + 1));
                root.draw(&Rectangle::new(
                    [(a, s0), (b, s1)],
                    fill(palette::DISAGREEMENT, 1.0),
                ))
                .map_err(err)?;
            }
            y = s1 + layout::GAP as i32;
        }
    }
    // The time axis under everything.
    let bottom = y.max(top);
    root.draw(&PathElement::new(
        vec![(axis.x0, bottom), (axis.x1, bottom)],
        stroke(AXIS, 1.0, 1),
    ))
    .map_err(err)?;
    let tick_style = text_style(11.0, AXIS, HPos::Center, VPos::Top);
    for &t in &ticks {
        let x = axis.xi(t);
        root.draw(&PathElement::new(
            vec![(x, bottom), (x, bottom + 5)],
            stroke(AXIS, 1.0, 1),
        ))
        .map_err(err)?;
        draw_text(root, &tick_text(t, &ticks), (x, bottom + 7), &tick_style)?;
    }
    draw_text(
        root,
        &f.x_label,
        ((axis.x0 + axis.x1) / 2, bottom + 25),
        &text_style(12.0, palette::BLACK, HPos::Center, VPos::Top),
    )?;
    Ok(())
}

fn panel<DB: DrawingBackend>(
    root: &Area<DB>,
    axis: &TimeAxis,
    ticks: &[f64],
    p: &super::spec::Panel,
    top: i32,
    bottom: i32,
) -> Result<(), FigureError> {
    // Caption row, then the plot with a little air under it.
    let (y0, y1) = (top + 22, bottom - 6);
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for l in &p.lines {
        for &(_, v) in l.runs.iter().flatten() {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    for b in &p.bands {
        for &(_, m, s) in b.runs.iter().flatten() {
            lo = lo.min(m - 2.0 * s);
            hi = hi.max(m + 2.0 * s);
        }
    }
    if lo.is_nan() || hi.is_nan() || lo > hi {
        (lo, hi) = (-1.0, 1.0);
    } else if hi - lo < 1e-12 * hi.abs().max(1.0) {
        let pad = (hi.abs() * 0.1).max(1e-9);
        (lo, hi) = (lo - pad, hi + pad);
    } else {
        let pad = (hi - lo) * 0.05;
        (lo, hi) = (lo - pad, hi + pad);
    }
    let py = |v: f64| y1 as f64 - (v - lo) / (hi - lo) * (y1 - y0) as f64;
    root.draw(&Rectangle::new(
        [(axis.x0, y0), (axis.x1, y1)],
        stroke(AXIS, 1.0, 1),
    ))
    .map_err(err)?;
    for &t in ticks {
        let x = axis.xi(t);
        root.draw(&PathElement::new(
            vec![(x, y0 + 1), (x, y1 - 1)],
            stroke(GRID, 1.0, 1),
        ))
        .map_err(err)?;
    }
    let yt = nice_ticks(lo, hi, ((y1 - y0) / 40).max(2) as usize);
    let ys = text_style(11.0, AXIS, HPos::Right, VPos::Center);
    for &v in &yt {
        let y = py(v).round() as i32;
        root.draw(&PathElement::new(
            vec![(axis.x0 + 1, y), (axis.x1 - 1, y)],
            stroke(GRID, 1.0, 1),
        ))
        .map_err(err)?;
        root.draw(&PathElement::new(
            vec![(axis.x0 - 4, y), (axis.x0, y)],
            stroke(AXIS, 1.0, 1),
        ))
        .map_err(err)?;
        draw_text(root, &tick_text(v, &yt), (axis.x0 - 6, y), &ys)?;
    }
    if !p.y_label.is_empty() {
        let s = text_style(12.0, palette::BLACK, HPos::Center, VPos::Center);
        let s = TextStyle {
            font: s.font.transform(FontTransform::Rotate270),
            ..s
        };
        draw_text(root, &p.y_label, (axis.x0 - 64, (y0 + y1) / 2), &s)?;
    }
    let px = |p: &(f64, f64)| (axis.x(p.0), py(p.1));
    let pi = |p: (f64, f64)| (p.0.round() as i32, p.1.round() as i32);
    for b in &p.bands {
        for run in &b.runs {
            for (k, colour) in [(2.0, BAND2), (1.0, BAND1)] {
                let mut poly: Vec<(i32, i32)> = run
                    .iter()
                    .map(|&(t, m, s)| pi(px(&(t, m + k * s))))
                    .collect();
                poly.extend(run.iter().rev().map(|&(t, m, s)| pi(px(&(t, m - k * s)))));
                root.draw(&Polygon::new(poly, fill(colour, 1.0)))
                    .map_err(err)?;
            }
        }
    }
    for l in &p.lines {
        for run in &l.runs {
            let pts: Vec<(f64, f64)> = run.iter().map(px).collect();
            for piece in dash_polyline(&pts, l.dash.pattern()) {
                let v: Vec<(i32, i32)> = piece.into_iter().map(pi).collect();
                root.draw(&PathElement::new(v, stroke(l.colour, 1.0, 2)))
                    .map_err(err)?;
            }
        }
    }
    for b in &p.bands {
        for run in &b.runs {
            let v: Vec<(i32, i32)> = run.iter().map(|&(t, m, _)| pi(px(&(t, m)))).collect();
            root.draw(&PathElement::new(v, stroke(MEAN, 1.0, 2)))
                .map_err(err)?;
        }
    }
    // Caption: title, then a legend entry per line (its dash in its colour) and one for the bands.
    let ts = text_style(13.0, palette::BLACK, HPos::Left, VPos::Center);
    let cy = top + 11;
    draw_text(root, &p.title, (axis.x0, cy), &ts)?;
    let mut x = axis.x0 + text_width(root, &p.title, &ts) + 18;
    let ls = text_style(11.0, palette::BLACK, HPos::Left, VPos::Center);
    for l in &p.lines {
        for piece in dash_polyline(
            &[(x as f64, cy as f64), (x as f64 + 26.0, cy as f64)],
            l.dash.pattern(),
        ) {
            let v: Vec<(i32, i32)> = piece.into_iter().map(pi).collect();
            root.draw(&PathElement::new(v, stroke(l.colour, 1.0, 2)))
                .map_err(err)?;
        }
        draw_text(root, &l.name, (x + 30, cy), &ls)?;
        x += 30 + text_width(root, &l.name, &ls) + 14;
    }
    if let Some(b) = p.bands.first() {
        root.draw(&Rectangle::new(
            [(x, cy - 6), (x + 26, cy + 6)],
            fill(BAND2, 1.0),
        ))
        .map_err(err)?;
        root.draw(&Rectangle::new(
            [(x, cy - 3), (x + 26, cy + 3)],
            fill(BAND1, 1.0),
        ))
        .map_err(err)?;
        root.draw(&PathElement::new(
            vec![(x, cy), (x + 26, cy)],
            stroke(MEAN, 1.0, 2),
        ))
        .map_err(err)?;
        let name = b.name.split(' ').next().unwrap_or("GMR");
        draw_text(root, &format!("{name} mean ±1σ ±2σ"), (x + 30, cy), &ls)?;
    }
    Ok(())
}

/// Draw a row-normalised confusion matrix: cell shade = share of the row (white 0 → blue 1, so lightness
/// falls with the share in greyscale too), the percentage and the count written in each non-empty cell.
pub fn confusion<DB: DrawingBackend>(
    root: &Area<DB>,
    f: &ConfusionFigure,
) -> Result<(), FigureError> {
    root.fill(&WHITE).map_err(err)?;
    let n = f.labels.len() as i32;
    draw_text(
        root,
        &f.title,
        (12, 18),
        &text_style(16.0, palette::BLACK, HPos::Left, VPos::Center),
    )?;
    if n == 0 {
        return Ok(());
    }
    let (left, top, right, bottom) = (110, 80, 30, 40);
    let side = ((f.width as i32 - left - right).min(f.height as i32 - top - bottom)) / n;
    if side < 16 {
        return Err(FigureError::TooSmall(format!(
            "{}×{} px for a {n}×{n} confusion matrix: give at least {} px a side",
            f.width,
            f.height,
            left + right + 16 * n
        )));
    }
    let x = |j: i32| left + j * side;
    let y = |i: i32| top + i * side;
    let label = text_style(12.0, palette::BLACK, HPos::Right, VPos::Center);
    let col_label = text_style(12.0, palette::BLACK, HPos::Center, VPos::Bottom);
    let big = (side / 4).clamp(9, 16) as f64;
    for (i, name) in f.labels.iter().enumerate() {
        let i = i as i32;
        draw_text(root, name, (left - 6, y(i) + side / 2), &label)?;
        draw_text(root, name, (x(i) + side / 2, top - 4), &col_label)?;
    }
    for i in 0..n {
        for j in 0..n {
            let (iu, ju) = (i as usize, j as usize);
            let share = f.fraction(iu, ju);
            let count = f.counts[iu].get(ju).copied().unwrap_or(0);
            let c = palette::OKABE_ITO[4].rgb.tint(1.0 - share);
            root.draw(&Rectangle::new(
                [(x(j), y(i)), (x(j + 1), y(i + 1))],
                fill(c, 1.0),
            ))
            .map_err(err)?;
            root.draw(&Rectangle::new(
                [(x(j), y(i)), (x(j + 1), y(i + 1))],
                stroke(if i == j { palette::BLACK } else { GRID }, 1.0, 1),
            ))
            .map_err(err)?;
            if count == 0 {
                continue;
            }
            let ink = if c.lightness() < 55.0 {
                palette::WHITE
            } else {
                palette::BLACK
            };
            let (cx, cy) = (x(j) + side / 2, y(i) + side / 2);
            let pct = format!("{:.0}%", 100.0 * share);
            if side >= 40 {
                draw_text(
                    root,
                    &pct,
                    (cx, cy - (big as i32) / 2),
                    &text_style(big, ink, HPos::Center, VPos::Center),
                )?;
                draw_text(
                    root,
                    &count.to_string(),
                    (cx, cy + (big as i32) / 2 + 2),
                    &text_style((big * 0.75).max(8.0), ink, HPos::Center, VPos::Center),
                )?;
            } else {
                draw_text(
                    root,
                    &pct,
                    (cx, cy),
                    &text_style(big, ink, HPos::Center, VPos::Center),
                )?;
            }
        }
    }
    draw_text(
        root,
        &f.column_title,
        (left + n * side / 2, top - 24),
        &text_style(13.0, palette::BLACK, HPos::Center, VPos::Bottom),
    )?;
    let s = text_style(13.0, palette::BLACK, HPos::Center, VPos::Center);
    let s = TextStyle {
        font: s.font.transform(FontTransform::Rotate270),
        ..s
    };
    draw_text(root, &f.row_title, (16, top + n * side / 2), &s)?;
    draw_text(
        root,
        "rows sum to 100%; the count of frames under each share",
        (left, top + n * side + 18),
        &text_style(11.0, AXIS, HPos::Left, VPos::Center),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(nice_ticks(0.0, 10.0, 5), [0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        let t = nice_ticks(2.0, 5.0, 6);
        assert_eq!(t.first(), Some(&2.0));
        assert_eq!(t.last(), Some(&5.0));
        assert!(nice_ticks(1.0, 1.0, 5).is_empty());
        assert!(nice_ticks(f64::NAN, 1.0, 5).is_empty());
        assert_eq!(tick_text(0.5, &[0.0, 0.5]), "0.5");
        assert_eq!(tick_text(-0.0, &[0.0, 0.5]), "0.0");
    }

    #[test]
    fn hatches_stay_inside_their_rectangle() {
        for h in [
            Hatch::Rising,
            Hatch::Falling,
            Hatch::Horizontal,
            Hatch::Vertical,
            Hatch::Grid,
            Hatch::Cross,
            Hatch::Dots,
            Hatch::HorizontalRising,
        ] {
            let lines = hatch_lines((10, 20, 60, 40), h, 7);
            assert!(!lines.is_empty(), "{h:?}");
            for (a, b) in lines {
                for p in [a, b] {
                    assert!(
                        (10..=60).contains(&p.0) && (20..=40).contains(&p.1),
                        "{h:?} {p:?}"
                    );
                }
            }
        }
        assert!(hatch_lines((10, 20, 60, 40), Hatch::None, 7).is_empty());
        assert!(hatch_lines((10, 20, 10, 40), Hatch::Rising, 7).is_empty());
    }

    #[test]
    fn dashes_cover_about_their_share_of_the_line() {
        let line = [(0.0, 0.0), (100.0, 0.0)];
        assert_eq!(dash_polyline(&line, &[]).len(), 1);
        let d = dash_polyline(&line, &[10.0, 10.0]);
        assert_eq!(d.len(), 5);
        let on: f64 = d.iter().map(|p| p[p.len() - 1].0 - p[0].0).sum();
        assert!((on - 50.0).abs() < 1e-9, "{on}");
        assert!(dash_polyline(&[], &[1.0, 1.0]).is_empty());
    }
}
