//! What a figure shows, as plain data: built from sessions, tracks and reviews by pure functions (no I/O, no
//! drawing), drawn by `figure::draw`. Times are seconds from the session's start.

use super::palette::{self, LabelStyle, Rgb};
use crate::annotate::Track;
use crate::annotate::vocab::{Vocabularies, Vocabulary};
use crate::pipeline::generative::Reproduction;
use crate::session::{ChannelRef, Session};

/// Plots over time with annotation ribbons under them (`surgemark plot`, `evaluate --plot`).
#[derive(Debug, Clone, PartialEq)]
pub struct SessionFigure {
    pub title: String,
    pub width: u32,
    pub height: u32,
    /// The time axis, seconds from the session's start.
    pub t0_s: f64,
    pub t1_s: f64,
    pub x_label: String,
    pub panels: Vec<Panel>,
    pub ribbons: Vec<Ribbon>,
}

/// One plot: channels over time, with GMR bands under them.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    pub title: String,
    pub y_label: String,
    pub lines: Vec<Line>,
    pub bands: Vec<Band>,
}

/// Dash patterns tell the lines of a panel apart without colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dash {
    Solid,
    Dashed,
    Dotted,
    DashDot,
}

impl Dash {
    /// The dash of a panel's `i`-th line.
    pub fn of(i: usize) -> Dash {
        [Dash::Solid, Dash::Dashed, Dash::Dotted, Dash::DashDot][i % 4]
    }

    /// On / off lengths in pixels (empty: solid).
    pub fn pattern(self) -> &'static [f64] {
        match self {
            Dash::Solid => &[],
            Dash::Dashed => &[9.0, 5.0],
            Dash::Dotted => &[2.0, 4.0],
            Dash::DashDot => &[9.0, 4.0, 2.0, 4.0],
        }
    }
}

/// A channel: runs of (time, value) points, split where the data has gaps (NaN).
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    pub name: String,
    pub colour: Rgb,
    pub dash: Dash,
    pub runs: Vec<Vec<(f64, f64)>>,
}

/// A GMR reproduction of one channel: mean ± 1σ and ± 2σ, in runs of consecutive rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    pub name: String,
    /// (time, mean, σ) per row.
    pub runs: Vec<Vec<(f64, f64, f64)>>,
}

/// An annotation track as a row of labelled segments.
#[derive(Debug, Clone, PartialEq)]
pub struct Ribbon {
    pub name: String,
    pub automatic: bool,
    pub segments: Vec<RibbonSegment>,
    /// For an automatic track with a reference: where the two disagree, drawn as a strip under it.
    pub mismatches: Option<Vec<(f64, f64)>>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RibbonSegment {
    pub t0_s: f64,
    pub t1_s: f64,
    pub label: String,
    pub style: LabelStyle,
}

/// A confusion matrix, rows = reference (manual), columns = the other labelling.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfusionFigure {
    pub title: String,
    pub width: u32,
    pub height: u32,
    pub labels: Vec<String>,
    pub counts: Vec<Vec<u64>>,
    pub row_title: String,
    pub column_title: String,
}

impl ConfusionFigure {
    /// Row-normalised fraction of cell (i, j); 0 for an empty row.
    pub fn fraction(&self, i: usize, j: usize) -> f64 {
        let row = &self.counts[i];
        let n: u64 = row.iter().sum();
        if n == 0 {
            0.0
        } else {
            row.get(j).copied().unwrap_or(0) as f64 / n as f64
        }
    }
}

/// Min/max per column of the samples of `values` at `times_s` within `[t0, t1]`, in time order, split into
/// runs at NaN and infinite values: at most `2 × columns` points whatever the recording's length.
pub fn decimate(
    times_s: &[f64],
    values: &[f64],
    t0: f64,
    t1: f64,
    columns: usize,
) -> Vec<Vec<(f64, f64)>> {
    let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
    if t1 <= t0 || columns == 0 {
        return runs;
    }
    let span = t1 - t0;
    let first = times_s.partition_point(|&t| t < t0);
    let mut run: Vec<(f64, f64)> = Vec::new();
    // The open column: its index and (time, value) of its min and max.
    type Column = (usize, (f64, f64), (f64, f64));
    let mut col: Option<Column> = None;
    let flush = |run: &mut Vec<(f64, f64)>, c: Option<Column>| {
        if let Some((_, lo, hi)) = c {
            if lo == hi {
                run.push(lo);
            } else if lo.0 <= hi.0 {
                run.extend([lo, hi]);
            } else {
                run.extend([hi, lo]);
            }
        }
    };
    for (&t, &v) in times_s[first..].iter().zip(values.iter().skip(first)) {
        if t > t1 {
            break;
        }
        if !v.is_finite() || !t.is_finite() {
            flush(&mut run, col.take());
            if !run.is_empty() {
                runs.push(std::mem::take(&mut run));
            }
            continue;
        }
        let c = (((t - t0) / span) * columns as f64) as usize;
        let c = c.min(columns - 1);
        match &mut col {
            Some((k, lo, hi)) if *k == c => {
                if v < lo.1 {
                    *lo = (t, v);
                }
                if v > hi.1 {
                    *hi = (t, v);
                }
            }
            _ => {
                flush(&mut run, col.take());
                col = Some((c, (t, v), (t, v)));
            }
        }
    }
    flush(&mut run, col);
    if !run.is_empty() {
        runs.push(run);
    }
    runs
}

/// Segments of `track` within `[w0, w1]` (ns), clipped to it, as ribbon segments in seconds from `start_ns`.
pub fn track_segments(
    track: &Track,
    vocab: Option<&Vocabulary>,
    start_ns: i64,
    (w0, w1): (i64, i64),
) -> Vec<RibbonSegment> {
    let s = |t: i64| (t - start_ns) as f64 * 1e-9;
    track
        .segments
        .iter()
        .filter(|g| g.end_ns > w0 && g.start_ns < w1)
        .map(|g| RibbonSegment {
            t0_s: s(g.start_ns.max(w0)),
            t1_s: s(g.end_ns.min(w1)),
            label: g.label.clone(),
            style: palette::label_style(palette::label_index(vocab, &g.label)),
        })
        .collect()
}

/// Runs of equal labels of per-frame labels (frame k at `start_s + k / rate_hz`) as ribbon segments; frames
/// without a label are gaps. `style_of` gives a class's style.
pub fn frame_segments(
    labels: &[Option<usize>],
    start_s: f64,
    rate_hz: f64,
    names: &[String],
    style_of: &dyn Fn(usize) -> LabelStyle,
) -> Vec<RibbonSegment> {
    let rate = if rate_hz > 0.0 { rate_hz } else { 1.0 };
    let at = |k: usize| start_s + k as f64 / rate;
    let mut out = Vec::new();
    let mut k = 0;
    while k < labels.len() {
        let Some(c) = labels[k] else {
            k += 1;
            continue;
        };
        let mut e = k + 1;
        while e < labels.len() && labels[e] == Some(c) {
            e += 1;
        }
        out.push(RibbonSegment {
            t0_s: at(k),
            t1_s: at(e),
            label: names.get(c).cloned().unwrap_or_else(|| c.to_string()),
            style: style_of(c),
        });
        k = e;
    }
    out
}

/// Frame ranges `[a, b)` as seconds.
pub fn frame_spans(spans: &[(usize, usize)], start_s: f64, rate_hz: f64) -> Vec<(f64, f64)> {
    let rate = if rate_hz > 0.0 { rate_hz } else { 1.0 };
    spans
        .iter()
        .map(|&(a, b)| (start_s + a as f64 / rate, start_s + b as f64 / rate))
        .collect()
}

/// The vocabulary that holds most of `labels` (ties: the first defined), if it holds any.
pub fn vocabulary_for<'a>(v: &'a Vocabularies, labels: &[String]) -> Option<&'a Vocabulary> {
    let mut best: Option<(usize, &Vocabulary)> = None;
    for voc in v.vocabularies() {
        let n = labels.iter().filter(|l| voc.contains(l)).count();
        if n > 0 && best.is_none_or(|(b, _)| n > b) {
            best = Some((n, voc));
        }
    }
    best.map(|(_, voc)| voc)
}

/// The style of `label` on a track of vocabulary `name` (a free tier when `name` is not defined).
pub fn style_in(v: &Vocabularies, name: &str, label: &str) -> LabelStyle {
    palette::label_style(palette::label_index(v.vocabulary(name), label))
}

/// A track to draw as a ribbon.
#[derive(Debug, Clone, Copy)]
pub struct TrackRow<'a> {
    pub name: &'a str,
    pub track: &'a Track,
    /// For an automatic track: the manual track it is compared with (its mismatches are drawn).
    pub reference: Option<&'a Track>,
}

/// Everything `surgemark plot` draws of one session.
pub struct SessionPlot<'a> {
    pub session: &'a Session,
    pub title: String,
    /// (title, channels) per panel.
    pub panels: Vec<(String, Vec<ChannelRef>)>,
    pub manual: Vec<TrackRow<'a>>,
    pub automatic: Vec<TrackRow<'a>>,
    pub vocabularies: &'a Vocabularies,
    /// A GMR reproduction and the session's surgeme track it is laid on.
    pub reproduction: Option<(&'a Reproduction, &'a Track)>,
    /// The time window, ns on the session's clock.
    pub window_ns: (i64, i64),
    pub width: u32,
    pub height: u32,
}

/// Pixels of the figure's parts, shared by the default height and the drawing.
pub mod layout {
    pub const TITLE: u32 = 34;
    pub const PANEL_MIN: u32 = 70;
    pub const PANEL_DEFAULT: u32 = 190;
    pub const RIBBON: u32 = 26;
    pub const STRIP: u32 = 9;
    pub const GAP: u32 = 4;
    pub const X_AXIS: u32 = 46;
    pub const BOTTOM: u32 = 8;
    pub const LEFT: u32 = 150;
    pub const RIGHT: u32 = 24;

    /// Height of the ribbons: rows, mismatch strips and the gaps between.
    pub fn ribbons_height(rows: usize, strips: usize) -> u32 {
        rows as u32 * (RIBBON + GAP) + strips as u32 * (STRIP + GAP)
    }

    /// Height with `panels` panels of the default height.
    pub fn default_height(panels: usize, rows: usize, strips: usize) -> u32 {
        TITLE + panels as u32 * PANEL_DEFAULT + ribbons_height(rows, strips) + X_AXIS + BOTTOM
    }

    /// The least height that still gives each panel [`PANEL_MIN`] pixels.
    pub fn min_height(panels: usize, rows: usize, strips: usize) -> u32 {
        TITLE + panels as u32 * PANEL_MIN + ribbons_height(rows, strips) + X_AXIS + BOTTOM
    }
}

/// Build the figure of `p`; the second value says what could not be drawn and why (for stderr).
pub fn session_figure(p: &SessionPlot<'_>) -> (SessionFigure, Vec<String>) {
    let mut notes = Vec::new();
    let start_ns = p.session.time_range().map_or(0, |(a, _)| a);
    let (w0, w1) = p.window_ns;
    let s = |t: i64| (t - start_ns) as f64 * 1e-9;
    let (t0, t1) = (s(w0), s(w1));
    let plot_w = p.width.saturating_sub(layout::LEFT + layout::RIGHT).max(1) as usize;
    // The reproduction's rows on the session's clock, once.
    let rows = p.reproduction.map(|(r, track)| (r, r.rows_on_track(track)));
    if let Some((_, rows)) = &rows
        && rows.is_empty()
    {
        notes.push(
            "the model's surgemes do not match the session's surgeme track: no GMR band"
                .to_string(),
        );
    }
    let mut band_drawn = false;
    let mut panels = Vec::new();
    for (title, channels) in &p.panels {
        let mut lines = Vec::new();
        let mut bands = Vec::new();
        let mut units: Vec<&str> = Vec::new();
        for (k, &r) in channels.iter().enumerate() {
            let (Some(st), true) = (
                p.session.streams.get(r.stream),
                p.session
                    .streams
                    .get(r.stream)
                    .is_some_and(|st| r.channel < st.channels.len()),
            ) else {
                continue;
            };
            let ch = &st.channels[r.channel];
            let times: Vec<f64> = st.timestamps.iter().map(|&t| s(t)).collect();
            let c = palette::series(k);
            lines.push(Line {
                name: short_name(&ch.name),
                colour: c.rgb,
                dash: Dash::of(k),
                runs: decimate(&times, &ch.values, t0, t1, plot_w),
            });
            let unit = crate::session::units::channel_unit(st, &ch.name).unwrap_or("");
            if !units.contains(&unit) {
                units.push(unit);
            }
            if let Some((rep, rows)) = &rows
                && let Some(ci) = rep.channels.iter().position(|n| *n == st.full_name(ch))
                && ci < rep.mean.cols()
                && ci < rep.std.cols()
            {
                let mut runs: Vec<Vec<(f64, f64, f64)>> = Vec::new();
                let mut prev: Option<usize> = None;
                for &(row, t) in rows {
                    if row >= rep.mean.rows() || row >= rep.std.rows() || t < w0 || t > w1 {
                        prev = None;
                        continue;
                    }
                    let (m, sd) = (rep.mean.row(row)[ci], rep.std.row(row)[ci]);
                    if !m.is_finite() || !sd.is_finite() {
                        prev = None;
                        continue;
                    }
                    if prev.is_none_or(|q| q + 1 != row) || runs.is_empty() {
                        runs.push(Vec::new());
                    }
                    if let Some(run) = runs.last_mut() {
                        run.push((s(t), m, sd));
                    }
                    prev = Some(row);
                }
                runs.retain(|r| !r.is_empty());
                if !runs.is_empty() {
                    band_drawn = true;
                    bands.push(Band {
                        name: format!(
                            "GMR{} {}",
                            if rep.dtw { "" } else { " no-DTW" },
                            short_name(&ch.name)
                        ),
                        runs,
                    });
                }
            }
        }
        let y_label = match units.as_slice() {
            [u] if !u.is_empty() => u.to_string(),
            _ => String::new(),
        };
        panels.push(Panel {
            title: title.clone(),
            y_label,
            lines,
            bands,
        });
    }
    if let Some((rep, rows)) = &rows
        && !rows.is_empty()
        && !band_drawn
    {
        notes.push(format!(
            "the model reproduces {}, none of which is plotted (or none in the time range): no GMR band",
            rep.channels.join(", ")
        ));
    }
    let mut ribbons = Vec::new();
    for row in p.manual.iter().chain(&p.automatic) {
        let vocab = p.vocabularies.vocabulary(&row.track.vocabulary);
        let mismatches = row.reference.map(|r| {
            crate::pipeline::review::disagreement_spans(r, row.track)
                .into_iter()
                .filter(|&(a, b)| b > w0 && a < w1)
                .map(|(a, b)| (s(a.max(w0)), s(b.min(w1))))
                .collect()
        });
        ribbons.push(Ribbon {
            name: row.name.to_string(),
            automatic: row.track.read_only,
            segments: track_segments(row.track, vocab, start_ns, (w0, w1)),
            mismatches,
        });
    }
    let fig = SessionFigure {
        title: p.title.clone(),
        width: p.width,
        height: p.height,
        t0_s: t0,
        t1_s: t1,
        x_label: "time (s) from the session start".to_string(),
        panels,
        ribbons,
    };
    (fig, notes)
}

/// The last path component names an axis well (`pose.position.x` → `x`; `position[2]` stays).
fn short_name(name: &str) -> String {
    name.rsplit('.').next().unwrap_or(name).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimate_keeps_extremes_and_splits_at_gaps() {
        let t: Vec<f64> = (0..1000).map(|i| i as f64 * 0.01).collect();
        let mut v: Vec<f64> = t.iter().map(|x| (x * 3.0).sin()).collect();
        v[500] = f64::NAN;
        let runs = decimate(&t, &v, 0.0, 9.99, 50);
        assert_eq!(runs.len(), 2);
        let n: usize = runs.iter().map(Vec::len).sum();
        assert!(n <= 2 * 50 + 2, "{n}");
        let max = runs.iter().flatten().map(|p| p.1).fold(f64::MIN, f64::max);
        let true_max = v
            .iter()
            .copied()
            .filter(|x| x.is_finite())
            .fold(f64::MIN, f64::max);
        assert_eq!(max, true_max);
        for run in &runs {
            assert!(run.windows(2).all(|w| w[0].0 <= w[1].0), "time order");
        }
        // A window keeps only what is in it.
        let runs = decimate(&t, &v, 2.0, 3.0, 10);
        assert!(runs.iter().flatten().all(|p| (2.0..=3.0).contains(&p.0)));
        assert!(decimate(&t, &v, 3.0, 3.0, 10).is_empty());
        assert!(decimate(&[], &[], 0.0, 1.0, 10).is_empty());
    }

    #[test]
    fn frame_runs_become_segments() {
        let names = vec!["a".to_string(), "b".to_string()];
        let l = [Some(0), Some(0), None, Some(1), Some(1), Some(0)];
        let segs = frame_segments(&l, 1.0, 2.0, &names, &|c| palette::label_style(Some(c)));
        let got: Vec<(f64, f64, &str)> = segs
            .iter()
            .map(|s| (s.t0_s, s.t1_s, s.label.as_str()))
            .collect();
        assert_eq!(got, [(1.0, 2.0, "a"), (2.5, 3.5, "b"), (3.5, 4.0, "a")]);
        assert_eq!(frame_spans(&[(1, 3)], 1.0, 2.0), [(1.5, 2.5)]);
    }

    /// A session of one 10 s channel at 10 Hz, a manual track G1 [2, 5) G2 [5, 8), and a reproduction of
    /// that channel over G1 G2: the band covers the two segments, a panel per group, a ribbon per track
    /// with the auto track's mismatches, and everything clipped to the window.
    #[test]
    fn session_figure_lays_the_band_on_the_track_and_clips_to_the_window() {
        use crate::annotate::{Segment, TrackKind};
        use crate::core::linalg::Matrix;
        use crate::session::{Channel, Stream};
        let s0 = 1_000_000_000_000i64;
        let mut st = Stream::new("/PSM1/measured_cp", "geometry_msgs/msg/PoseStamped");
        st.timestamps = (0..=100).map(|k| s0 + k * 100_000_000).collect();
        st.channels.push(Channel {
            name: "pose.position.x".into(),
            values: (0..=100).map(|k| k as f64 * 0.01).collect(),
        });
        let session = Session {
            meta: Default::default(),
            streams: vec![st],
            groups: Vec::new(),
            ..Session::default()
        };
        let sec = |x: f64| s0 + (x * 1e9) as i64;
        let mut manual = Track::new("surgemes", TrackKind::Surgeme, "jigsaws");
        manual.segments = vec![
            Segment::new(sec(2.0), sec(5.0), "G1"),
            Segment::new(sec(5.0), sec(8.0), "G2"),
        ];
        let mut auto = Track::new("surgemes (auto)", TrackKind::Surgeme, "jigsaws");
        auto.read_only = true;
        auto.segments = vec![
            Segment::new(sec(2.0), sec(6.0), "G1"),
            Segment::new(sec(6.0), sec(8.0), "G2"),
        ];
        let n = 11;
        let rep = Reproduction {
            channels: vec!["/PSM1/measured_cp/pose.position.x".into()],
            time_s: (0..n).map(|k| k as f64 * 0.1).collect(),
            mean: Matrix::new(n, 1, (0..n).map(|k| k as f64).collect()).expect("shape"),
            std: Matrix::new(n, 1, vec![0.5; n]).expect("shape"),
            boundaries_s: vec![0.0, 0.5, 1.0],
            labels: vec!["G1".into(), "G2".into()],
            dtw: true,
        };
        let v = Vocabularies::builtin();
        let plot = |window_ns| SessionPlot {
            session: &session,
            title: "t".into(),
            panels: vec![(
                "PSM1 position".into(),
                vec![ChannelRef {
                    stream: 0,
                    channel: 0,
                }],
            )],
            manual: vec![TrackRow {
                name: "surgemes",
                track: &manual,
                reference: None,
            }],
            automatic: vec![TrackRow {
                name: "surgemes (auto)",
                track: &auto,
                reference: Some(&manual),
            }],
            vocabularies: &v,
            reproduction: Some((&rep, &manual)),
            window_ns,
            width: 1000,
            height: 600,
        };
        let (f, notes) = session_figure(&plot((s0, sec(10.0))));
        assert!(notes.is_empty(), "{notes:?}");
        assert_eq!(f.panels.len(), 1);
        assert_eq!(f.panels[0].y_label, "m");
        let band = &f.panels[0].bands[0];
        let pts: Vec<&(f64, f64, f64)> = band.runs.iter().flatten().collect();
        assert!((pts[0].0 - 2.0).abs() < 1e-6, "{pts:?}");
        assert!(pts.iter().all(|p| (2.0..=8.0).contains(&p.0) && p.2 == 0.5));
        assert_eq!(f.ribbons.len(), 2);
        assert_eq!(f.ribbons[1].mismatches, Some(vec![(5.0, 6.0)]));
        let jig = v.vocabulary("jigsaws").expect("jigsaws");
        assert_eq!(
            f.ribbons[0].segments[1].style.fill,
            palette::series(jig.index_of("G2").expect("G2")).rgb
        );
        // A window from 3 s to 5.5 s: segments and lines clipped to it.
        let (f, _) = session_figure(&plot((sec(3.0), sec(5.5))));
        assert_eq!((f.t0_s, f.t1_s), (3.0, 5.5));
        let segs: Vec<(f64, f64)> = f.ribbons[0]
            .segments
            .iter()
            .map(|s| (s.t0_s, s.t1_s))
            .collect();
        assert_eq!(segs, [(3.0, 5.0), (5.0, 5.5)]);
        assert!(
            f.panels[0].lines[0]
                .runs
                .iter()
                .flatten()
                .all(|p| (3.0..=5.5).contains(&p.0))
        );
        // A reproduction of another channel: no band, and a note saying why.
        let mut other = rep.clone();
        other.channels = vec!["/PSM2/measured_cp/pose.position.x".into()];
        let mut p = plot((s0, sec(10.0)));
        p.reproduction = Some((&other, &manual));
        let (f, notes) = session_figure(&p);
        assert!(f.panels[0].bands.is_empty());
        assert!(
            notes[0].contains("/PSM2/measured_cp/pose.position.x"),
            "{notes:?}"
        );
    }

    #[test]
    fn confusion_rows_are_normalised() {
        let f = ConfusionFigure {
            title: String::new(),
            width: 100,
            height: 100,
            labels: vec!["a".into(), "b".into()],
            counts: vec![vec![3, 1], vec![0, 0]],
            row_title: String::new(),
            column_title: String::new(),
        };
        assert_eq!(f.fraction(0, 0), 0.75);
        assert_eq!(f.fraction(1, 1), 0.0);
    }
}
