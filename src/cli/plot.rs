//! `surgemark plot SESSION --out F.svg|F.png [--channels GLOBS] [--from T --to T] [--annotator A]
//! [--model M]`: the session's channels over time, one panel per channel group, with the manual and
//! automatic tracks as ribbons under them and, given a surgeme GMR model, its reproduction as a band
//! (`docs/figures.md`). The figure is built by `figure::spec` and drawn by `figure`; this module
//! reads the files and checks the arguments.

use crate::annotate::store::{LoadCheck, annotator_of, find_annotations, load};
use crate::annotate::vocab::Vocabularies;
use crate::annotate::{Annotation, SURGEME_TRACK, Track, TrackKind};
use crate::figure::spec::{SessionPlot, TrackRow, layout, session_figure};
use crate::figure::{Format, render_session};
use crate::pipeline::generative::GenerativeModel;
use crate::session::{ChannelRef, Session, load_session};
use crate::train::store::load_model_file;
use anyhow::{Context, bail};
use clap::Args;
use globset::GlobBuilder;
use std::path::{Path, PathBuf};

/// Panels beyond this many are left out (and said so): a figure of more is unreadable.
const MAX_PANELS: usize = 12;

#[derive(Debug, Args)]
pub struct PlotArgs {
    /// The session (an .mcap file).
    pub session: PathBuf,
    /// The figure to write: F.svg or F.png.
    #[arg(long, value_name = "F")]
    pub out: PathBuf,
    /// Globs over full channel names (`topic/name`), comma-separated, as `export data --channels`
    /// (e.g. '/PSM1/measured_cp/pose.position.*,/PSM1/jaw/*'); one panel per channel group.
    /// Default: the TUI's plots (PSM positions, force, ...).
    #[arg(long, value_name = "GLOBS")]
    pub channels: Option<String>,
    /// Start of the time range, seconds from the session's start.
    #[arg(long, value_name = "T")]
    pub from: Option<f64>,
    /// End of the time range, seconds from the session's start.
    #[arg(long, value_name = "T")]
    pub to: Option<f64>,
    /// Only this annotator's manual tracks (default: every annotator's).
    #[arg(long, value_name = "A")]
    pub annotator: Option<String>,
    /// A surgeme GMR model written by `surgemark train` (`<dataset>/.surgemark/models/<task>-surgeme_gmr.json`):
    /// its reproduction (mean ± 1σ, ± 2σ) is drawn over the channels it models.
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,
    /// Width in pixels.
    #[arg(long, default_value_t = 1400)]
    pub width: u32,
    /// Height in pixels (default: room for every panel and ribbon).
    #[arg(long)]
    pub height: Option<u32>,
}

/// The time window in ns on the session's clock from `--from` / `--to` (seconds from its start).
pub fn window(session: &Session, from: Option<f64>, to: Option<f64>) -> anyhow::Result<(i64, i64)> {
    let Some((start, end)) = session.time_range() else {
        bail!("the session has no messages: nothing to plot");
    };
    let duration = (end - start) as f64 * 1e-9;
    let from_s = from.unwrap_or(0.0);
    let to_s = to.unwrap_or(duration);
    for (name, v) in [("--from", from_s), ("--to", to_s)] {
        if !v.is_finite() {
            bail!("{name} {v} is not a number of seconds");
        }
        if v < 0.0 {
            bail!(
                "{name} {v} s is before the session's start (0 s); times are seconds from its start"
            );
        }
        // A microsecond of slack for a `--to` typed from a printed duration.
        if v > duration + 1e-6 {
            bail!("{name} {v} s is past the session's end ({duration:.3} s)");
        }
    }
    if from_s >= to_s {
        bail!("--from {from_s} s must be before --to {to_s} s");
    }
    let ns = |s: f64| start + (s * 1e9).round() as i64;
    Ok((ns(from_s), ns(to_s).min(end).max(ns(from_s) + 1)))
}

/// Channels matching the comma-separated globs, each glob matching at least one, grouped into panels:
/// the channels of one stream and field (`pose.position.x`, `.y`, `.z` → `pose.position`), titled by
/// their semantic group where they make one (`PSM1 position`).
pub fn channel_panels(
    session: &Session,
    globs: &str,
) -> anyhow::Result<Vec<(String, Vec<ChannelRef>)>> {
    let mut chosen: Vec<ChannelRef> = Vec::new();
    let all: Vec<(ChannelRef, String)> = session
        .streams
        .iter()
        .enumerate()
        .flat_map(|(si, s)| {
            s.channels.iter().enumerate().map(move |(ci, c)| {
                (
                    ChannelRef {
                        stream: si,
                        channel: ci,
                    },
                    s.full_name(c),
                )
            })
        })
        .collect();
    let pats: Vec<&str> = globs
        .split(',')
        .map(str::trim)
        .filter(|p| !p.is_empty())
        .collect();
    if pats.is_empty() {
        bail!("--channels {globs:?} names no glob");
    }
    for pat in pats {
        // `*` must not stop at `/` for topic paths like /PSM1/jaw/measured_js (as `export data`).
        let g = GlobBuilder::new(pat)
            .literal_separator(false)
            .build()
            .with_context(|| format!("--channels: {pat:?} is not a valid glob"))?
            .compile_matcher();
        let before = chosen.len();
        for (r, name) in &all {
            if g.is_match(name) && !chosen.contains(r) {
                chosen.push(*r);
            }
        }
        if chosen.len() == before && !all.iter().any(|(_, n)| g.is_match(n)) {
            // One channel of each stream says best what there is.
            let some: Vec<&str> = all
                .iter()
                .filter(|(r, _)| r.channel == 0)
                .take(8)
                .map(|(_, n)| n.as_str())
                .collect();
            bail!(
                "--channels: {pat:?} matches no channel of {}; its channels include {}{} (see `surgemark info`)",
                session.meta.id,
                some.join(", "),
                if all.len() > some.len() { ", …" } else { "" }
            );
        }
    }
    let field = |r: &ChannelRef| {
        let st = &session.streams[r.stream];
        let n = &st.channels[r.channel].name;
        let cut = n.rfind(['.', '[']).unwrap_or(n.len());
        (r.stream, n[..cut].to_string())
    };
    let mut out: Vec<((usize, String), Vec<ChannelRef>)> = Vec::new();
    for r in chosen {
        let k = field(&r);
        match out.iter_mut().find(|(key, _)| *key == k) {
            Some((_, v)) => v.push(r),
            None => out.push((k, vec![r])),
        }
    }
    Ok(out
        .into_iter()
        .map(|((si, f), chans)| {
            let title = session
                .groups
                .iter()
                .find(|g| g.channels == chans)
                .map(|g| g.label())
                .unwrap_or_else(|| {
                    let topic = &session.streams[si].topic;
                    if f.is_empty() {
                        topic.clone()
                    } else {
                        format!("{topic}/{f}")
                    }
                });
            (title, chans)
        })
        .collect())
}

/// The annotation files beside the session, loaded (warnings to stderr).
fn annotations(
    session_path: &Path,
    session: &Session,
    v: &Vocabularies,
) -> anyhow::Result<Vec<Annotation>> {
    let mut out = Vec::new();
    for path in find_annotations(session_path) {
        let check = LoadCheck {
            session_hash: Some(&session.meta.content_hash),
            vocabularies: Some(v),
        };
        let loaded = load(&path, &check)?;
        for w in &loaded.warnings {
            eprintln!("warning: {w}");
        }
        let mut a = loaded.annotation;
        if let Some(who) = annotator_of(&path) {
            a.annotator = who;
        }
        out.push(a);
    }
    Ok(out)
}

/// The manual track an automatic one is compared with: the one of its name less " (auto)", else the
/// first of its kind.
fn reference_of<'a>(auto: &Track, manual: &[(&'a Track, &'a str)]) -> Option<&'a Track> {
    let base = auto.name.trim_end_matches(" (auto)");
    manual
        .iter()
        .find(|(t, _)| t.name == base)
        .or_else(|| manual.iter().find(|(t, _)| t.kind == auto.kind))
        .map(|(t, _)| *t)
}

pub fn run(a: PlotArgs) -> anyhow::Result<()> {
    let format = Format::of_path(&a.out)?;
    let session =
        load_session(&a.session).with_context(|| format!("loading {}", a.session.display()))?;
    let window = window(&session, a.from, a.to)?;
    let mut panels = match a.channels.as_deref() {
        Some(g) => channel_panels(&session, g)?,
        None => crate::session::groups::default_panels(&session, 3),
    };
    if panels.len() > MAX_PANELS {
        let left: Vec<String> = panels[MAX_PANELS..]
            .iter()
            .map(|(t, _)| t.clone())
            .collect();
        eprintln!(
            "{} panels: drawing the first {MAX_PANELS}, leaving out {} (choose with --channels)",
            panels.len(),
            left.join(", ")
        );
        panels.truncate(MAX_PANELS);
    }
    let vocabularies = Vocabularies::load_default().unwrap_or_else(|e| {
        eprintln!("warning: {e}; using the built-in vocabularies");
        Vocabularies::builtin()
    });
    let anns = annotations(&a.session, &session, &vocabularies)?;
    if let Some(who) = &a.annotator
        && !anns.iter().any(|x| &x.annotator == who)
    {
        let have: Vec<&str> = anns.iter().map(|x| x.annotator.as_str()).collect();
        bail!(
            "--annotator {who}: {} has no annotation by {who} (it has {})",
            a.session.display(),
            if have.is_empty() {
                "none".to_string()
            } else {
                have.join(", ")
            }
        );
    }
    let manual: Vec<(&Track, &str)> = anns
        .iter()
        .filter(|x| a.annotator.as_ref().is_none_or(|w| &x.annotator == w))
        .flat_map(|x| x.tracks.iter().map(move |t| (t, x.annotator.as_str())))
        .filter(|(t, _)| !t.read_only && !t.segments.is_empty())
        .collect();
    let automatic: Vec<&Track> = anns
        .iter()
        .flat_map(|x| &x.tracks)
        .filter(|t| t.read_only && !t.segments.is_empty())
        .collect();
    if manual.is_empty() && automatic.is_empty() {
        eprintln!(
            "{}: no annotation with segments beside it: no ribbons",
            a.session.display()
        );
    }
    let manual_names: Vec<String> = manual
        .iter()
        .map(|(t, who)| format!("{} · {who}", t.name))
        .collect();
    let model = match &a.model {
        Some(p) => Some(
            load_model_file::<GenerativeModel>(p, Some("surgeme_gmr"))
                .with_context(|| format!("--model {}", p.display()))?,
        ),
        None => {
            eprintln!(
                "no --model: no GMR band (give a <task>-surgeme_gmr.json that `surgemark train` wrote)"
            );
            None
        }
    };
    let surgeme_track = manual
        .iter()
        .map(|(t, _)| *t)
        .find(|t| t.name == SURGEME_TRACK)
        .or_else(|| {
            manual
                .iter()
                .map(|(t, _)| *t)
                .find(|t| t.kind == TrackKind::Surgeme)
        })
        .or_else(|| {
            let t = automatic
                .iter()
                .copied()
                .find(|t| t.kind == TrackKind::Surgeme);
            if t.is_some() && model.is_some() {
                eprintln!("no manual surgeme track: the GMR band follows the automatic one");
            }
            t
        });
    let reproduction = match (&model, surgeme_track) {
        (Some(m), Some(t)) => Some((&m.model.reproduction, t)),
        (Some(_), None) => {
            eprintln!("no surgeme track to lay the GMR reproduction on: no band");
            None
        }
        _ => None,
    };
    let strips = automatic
        .iter()
        .filter(|t| reference_of(t, &manual).is_some())
        .count();
    let rows = manual.len() + automatic.len();
    let height = a
        .height
        .unwrap_or_else(|| layout::default_height(panels.len(), rows, strips));
    let plot = SessionPlot {
        session: &session,
        title: format!(
            "{}{}",
            session.meta.id,
            if session.meta.simulated {
                " (simulated)"
            } else {
                ""
            }
        ),
        panels,
        manual: manual
            .iter()
            .zip(&manual_names)
            .map(|((t, _), name)| TrackRow {
                name,
                track: t,
                reference: None,
            })
            .collect(),
        automatic: automatic
            .iter()
            .map(|t| TrackRow {
                name: &t.name,
                track: t,
                reference: reference_of(t, &manual),
            })
            .collect(),
        vocabularies: &vocabularies,
        reproduction,
        window_ns: window,
        width: a.width,
        height,
    };
    let (fig, notes) = session_figure(&plot);
    for n in notes {
        eprintln!("{n}");
    }
    let bytes =
        render_session(&fig, format).with_context(|| format!("drawing {}", a.out.display()))?;
    write_figure(&a.out, &bytes)?;
    eprintln!(
        "{}: {} panels, {} ribbons, {:.3}–{:.3} s",
        a.out.display(),
        fig.panels.len(),
        fig.ribbons.len(),
        fig.t0_s,
        fig.t1_s
    );
    Ok(())
}

/// Write a figure atomically (a crash leaves the old file or the new one).
pub fn write_figure(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    crate::annotate::store::write_atomic(path, bytes)
        .with_context(|| format!("writing {}", path.display()))
}
