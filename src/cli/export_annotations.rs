//! `surgemark export annotations FILE --format jigsaws|csv|json|eaf [--out FILE] [--rate HZ] [--track NAME]
//! [--session SESSION] [--media VIDEO]`.

use super::export::AnnotationFormat;
use crate::annotate::eaf::{self, ExportOptions, Media};
use crate::annotate::jigsaws::{FrameClock, Transcription};
use crate::annotate::store::{self, LoadCheck, Loaded};
use crate::annotate::vocab::Vocabularies;
use crate::annotate::{TrackKind, segments_csv};
use crate::session::load_session;
use anyhow::{Context, bail};
use std::path::{Path, PathBuf};

/// Options of the formats that need them.
#[derive(Debug, Clone, Copy, Default)]
pub struct Options<'a> {
    /// JIGSAWS: frame rate in Hz.
    pub rate: f64,
    /// JIGSAWS: the track to write (default: the manual surgeme track).
    pub track: Option<&'a str>,
    /// eaf: the session (default: found next to the annotation file).
    pub session: Option<&'a Path>,
    /// eaf: the video to name (default: the session's linked video, when there is one).
    pub media: Option<&'a Path>,
}

/// The session of an annotation file: `<dir>/<session_id>.mcap`, the session id taken from the file name
/// (`<session_id>.<annotator>.annotation.json`), else from the file's `session_id` field.
pub fn session_of(annotation_path: &Path, loaded: &Loaded) -> Option<PathBuf> {
    let dir = match annotation_path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let name = annotation_path.file_name()?.to_string_lossy().into_owned();
    let from_name = name
        .strip_suffix(store::SUFFIX)
        .and_then(|s| s.rsplit_once('.'))
        .map(|(id, _)| id.to_string());
    [from_name, Some(loaded.annotation.session_id.clone())]
        .into_iter()
        .flatten()
        .filter(|id| !id.is_empty())
        .flat_map(|id| {
            crate::session::load::RECORDING_EXTENSIONS
                .iter()
                .map(move |ext| dir.join(format!("{id}.{ext}")))
        })
        .find(|p| p.is_file())
}

/// The exported text of an annotation file. `out` is where it will be written (eaf: relative media path).
pub fn export(
    path: &Path,
    format: AnnotationFormat,
    out: Option<&Path>,
    opts: &Options<'_>,
) -> anyhow::Result<String> {
    let vocabularies = Vocabularies::load_default().ok();
    let loaded = store::load(
        path,
        &LoadCheck {
            session_hash: None,
            vocabularies: vocabularies.as_ref(),
        },
    )?;
    for w in &loaded.warnings {
        eprintln!("warning: {w}");
    }
    let a = &loaded.annotation;
    Ok(match format {
        AnnotationFormat::Json => store::to_json(a, loaded.generation, loaded.journal_seq),
        AnnotationFormat::Csv => segments_csv::to_csv(a),
        AnnotationFormat::Eaf => {
            let vocabularies = vocabularies.unwrap_or_else(Vocabularies::builtin);
            export_eaf(path, &loaded, out, opts, &vocabularies)?
        }
        AnnotationFormat::Jigsaws => {
            let track = opts.track;
            let t = match track {
                Some(name) => a.track(name),
                None => a.track_of_kind(TrackKind::Surgeme),
            };
            let Some(t) = t else {
                let names: Vec<&str> = a.tracks.iter().map(|t| t.name.as_str()).collect();
                bail!(
                    "{}: no {} to write as a JIGSAWS transcription (tracks: {}); pick one with --track",
                    path.display(),
                    track.map_or_else(
                        || "manual surgeme track".to_string(),
                        |n| format!("track {n:?}")
                    ),
                    if names.is_empty() {
                        "none".to_string()
                    } else {
                        names.join(", ")
                    }
                );
            };
            Transcription::from_segments(&t.segments, FrameClock::Rate(opts.rate), None)
                .with_context(|| format!("{}: track {:?}", path.display(), t.name))?
                .write()
        }
    })
}

fn export_eaf(
    path: &Path,
    loaded: &Loaded,
    out: Option<&Path>,
    opts: &Options<'_>,
    vocabularies: &Vocabularies,
) -> anyhow::Result<String> {
    let session_path = match opts.session {
        Some(s) => s.to_path_buf(),
        None => session_of(path, loaded).with_context(|| {
            format!(
                "{}: no session {}.mcap or .bag next to it; name the session with --session (its first timestamp \
                 becomes ELAN time 0)",
                path.display(),
                loaded.annotation.session_id
            )
        })?,
    };
    let session = load_session(&session_path)?;
    let Some((origin_ns, _)) = session.time_range() else {
        bail!(
            "{}: the session has no timestamps, so there is no time 0 for ELAN",
            session_path.display()
        );
    };
    let a = &loaded.annotation;
    if !a.session_hash.is_empty() && a.session_hash != session.meta.content_hash {
        eprintln!(
            "warning: {}: made for session content hash {} but {} has hash {}: check that the segments line up",
            path.display(),
            a.session_hash.get(..12).unwrap_or(&a.session_hash),
            session_path.display(),
            session
                .meta
                .content_hash
                .get(..12)
                .unwrap_or(&session.meta.content_hash)
        );
    }
    let video = match opts.media {
        Some(m) => {
            if !m.is_file() {
                bail!("--media {}: no such file", m.display());
            }
            Some(m.to_path_buf())
        }
        None => eaf::linked_video(&session_path),
    };
    let media = video.map(|v| {
        let abs = std::fs::canonicalize(&v).unwrap_or(v);
        let out_dir = out
            .and_then(|o| {
                std::fs::canonicalize(o.parent().filter(|p| !p.as_os_str().is_empty())?).ok()
            })
            .or_else(|| std::env::current_dir().ok());
        let relative = match (abs.parent(), out_dir, abs.file_name()) {
            (Some(vd), Some(od), Some(name)) if vd == od => {
                Some(format!("./{}", name.to_string_lossy()))
            }
            _ => None,
        };
        Media {
            path: abs,
            relative,
        }
    });
    let id = if a.session_id.is_empty() {
        session.meta.id.clone()
    } else {
        a.session_id.clone()
    };
    eaf::to_eaf(
        &a.tracks,
        &ExportOptions {
            origin_ns,
            session_id: &id,
            // The session whose first timestamp is time 0, which an import compares with its own.
            session_hash: &session.meta.content_hash,
            annotator: &a.annotator,
            media: media.as_ref(),
            vocabularies,
            date: None,
        },
    )
    .with_context(|| format!("{}: cannot be written as ELAN", path.display()))
}

pub fn run(
    path: &Path,
    format: AnnotationFormat,
    out: Option<&Path>,
    opts: &Options<'_>,
) -> anyhow::Result<()> {
    let text = export(path, format, out, opts)?;
    match out {
        Some(o) => store::write_atomic(o, text.as_bytes())
            .with_context(|| format!("cannot write {}", o.display())),
        None => {
            use std::io::Write;
            std::io::stdout()
                .write_all(text.as_bytes())
                .context("cannot write to standard output")
        }
    }
}
