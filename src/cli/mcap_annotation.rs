//! `surgemark export mcap SESSION --out FILE [--annotator NAME] [--force]`: a copy of the recording with its
//! annotation inside (attachment, a JSON topic per track, metadata record; `annotate::embedded`,
//! `session::mcap::annotated`), and `surgemark import mcap FILE [--session SESSION] [--annotator NAME] [--force]`:
//! an embedded annotation written out as a normal annotation file, through the annotation store (lock, atomic
//! write, backup of a replaced version).

use super::import_eaf::{Outcome, replace_tracks};
use crate::annotate::embedded::{self, EmbeddedAnnotation, fmt_ns};
use crate::annotate::store::{self, LoadCheck};
use crate::annotate::vocab::Vocabularies;
use crate::session::mcap::annotated::{CopyReport, Embed, export_annotated};
use crate::session::{Session, load_session};
use anyhow::{Context, bail};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What an export did.
#[derive(Debug, Clone)]
pub struct Exported {
    pub annotation: PathBuf,
    pub out: PathBuf,
    pub copy: CopyReport,
    pub tracks: usize,
    pub segments: usize,
    pub warnings: Vec<String>,
}

/// Copy `session_path` to `out` with the annotation of `annotator` (default: the only one next to the session)
/// added. Overlapping segments, segments outside the session and unreadable annotation files are errors naming
/// the annotation file; labels outside a vocabulary, an annotation made for another version of the recording and
/// unsaved edits in a journal are warnings.
pub fn export_mcap(
    session_path: &Path,
    out: &Path,
    annotator: Option<&str>,
    force: bool,
) -> anyhow::Result<Exported> {
    if let Some(a) = annotator {
        store::check_annotator(a)?;
    }
    // Checked before the session is read (which can take a while): the usual mistake.
    if out.exists() && !force {
        bail!(
            "{} already exists: pass --force to replace it, or choose another --out",
            out.display()
        );
    }
    let Some(ann_path) = super::labelstudio::annotation_for(session_path, annotator)? else {
        match annotator {
            Some(a) => bail!(
                "{}: no annotation of {a:?} next to it (expected {})",
                session_path.display(),
                store::annotation_path(session_path, a).display()
            ),
            None => bail!(
                "{}: no annotation next to it (no {}.<annotator>{}); annotate it first with `surgemark open`",
                session_path.display(),
                store::session_id(session_path),
                store::SUFFIX
            ),
        }
    };
    let session = load_session(session_path)?;
    let vocabularies = Vocabularies::load_default().context("loading the vocabularies")?;
    let bytes =
        std::fs::read(&ann_path).with_context(|| format!("cannot read {}", ann_path.display()))?;
    let text = std::str::from_utf8(&bytes)
        .with_context(|| format!("{}: not UTF-8 text", ann_path.display()))?;
    let loaded = store::parse(
        text,
        &ann_path,
        &LoadCheck {
            session_hash: Some(&session.meta.content_hash),
            vocabularies: Some(&vocabularies),
        },
    )?;
    let mut warnings: Vec<String> = loaded.warnings.iter().map(|w| w.to_string()).collect();
    if store::journal_path(&ann_path).exists() {
        warnings.push(format!(
            "{} has a journal of edits not saved yet ({}); they are not in the export: open the session and save \
             first to include them",
            ann_path.display(),
            store::journal_path(&ann_path).display()
        ));
    }
    let a = &loaded.annotation;
    if let Some(span) = session.span() {
        for t in &a.tracks {
            if let Some((i, s)) = embedded::first_outside(t, span) {
                bail!(
                    "{}: track {:?}: segment {i} ({:?}, {}..{}) lies outside the session {} ({}..{})",
                    ann_path.display(),
                    t.name,
                    s.label,
                    fmt_ns(s.start_ns),
                    fmt_ns(s.end_ns),
                    session_path.display(),
                    fmt_ns(span.0),
                    fmt_ns(span.1)
                );
            }
        }
    }
    // A ROS 1 bag is written as MCAP first (its streams, as loaded), then copied with the annotation added.
    let converted = if session_path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("bag"))
    {
        let dir = match out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        let tmp = tempfile::Builder::new()
            .suffix(".mcap")
            .tempfile_in(dir)
            .with_context(|| format!("cannot create a temporary file in {}", dir.display()))?;
        crate::session::mcap::write_session(&session, tmp.path(), Default::default())
            .with_context(|| format!("{}: writing it as MCAP", session_path.display()))?;
        Some(tmp)
    } else {
        None
    };
    let copy = export_annotated(
        converted.as_ref().map_or(session_path, |t| t.path()),
        out,
        &Embed {
            annotation: a,
            file_bytes: &bytes,
            file: &ann_path,
            converted_from: converted.as_ref().map(|_| {
                (
                    session_path
                        .file_name()
                        .and_then(|n| n.to_str())
                        .unwrap_or_default(),
                    session.meta.content_hash.as_str(),
                )
            }),
        },
        force,
    )?;
    Ok(Exported {
        tracks: a.tracks.len(),
        segments: a.tracks.iter().map(|t| t.segments.len()).sum(),
        annotation: ann_path,
        out: out.to_path_buf(),
        copy,
        warnings,
    })
}

/// The text `surgemark export mcap` prints.
pub fn export_report(session_path: &Path, e: &Exported) -> String {
    let mut r = String::new();
    let c = &e.copy;
    let how = if session_path
        .extension()
        .is_some_and(|x| x.eq_ignore_ascii_case("bag"))
    {
        "written as MCAP (its streams as loaded)"
    } else {
        "copied unchanged"
    };
    let _ = writeln!(
        r,
        "wrote {}: {} {how} ({} messages on {} channels, {} schemas, {} attachments, {} metadata \
         records{}; {}) plus {} as an attachment and {} annotation topic(s) with {} segment message(s)",
        e.out.display(),
        session_path.display(),
        c.messages,
        c.channels,
        c.schemas,
        c.attachments,
        c.metadata,
        if c.private_records > 0 {
            format!(", {} private records", c.private_records)
        } else {
            String::new()
        },
        match c.compression.as_deref() {
            None => "unchunked".to_string(),
            Some("") => "chunked, uncompressed".to_string(),
            Some(z) => format!("chunked, {z}"),
        },
        e.annotation.display(),
        c.added_channels,
        c.added_messages
    );
    if !c.replaced.is_empty() {
        let _ = writeln!(
            r,
            "replaced the earlier embedded annotation of the same annotator: {}",
            c.replaced.join(", ")
        );
    }
    for s in &c.skipped {
        let _ = writeln!(r, "not copied: {s}");
    }
    r
}

/// The embedded annotation of `annotator` in `session` (default: the only one), or an error naming `file`.
fn choose<'a>(
    file: &Path,
    session: &'a Session,
    annotator: Option<&str>,
) -> anyhow::Result<&'a EmbeddedAnnotation> {
    let all = &session.embedded_annotations;
    if all.is_empty() {
        bail!(
            "{}: no embedded annotation (no attachment *{} and no {}… topics that can be read); it is made by \
             `surgemark export mcap`",
            file.display(),
            store::SUFFIX,
            embedded::TOPIC_PREFIX
        );
    }
    let names = || {
        all.iter()
            .map(|e| e.annotation.annotator.clone())
            .collect::<Vec<_>>()
            .join(", ")
    };
    match annotator {
        Some(a) => all
            .iter()
            .find(|e| e.annotation.annotator == a)
            .with_context(|| {
                format!(
                    "{}: no embedded annotation of {a:?} (it has: {})",
                    file.display(),
                    names()
                )
            }),
        None if all.len() == 1 => Ok(&all[0]),
        None => bail!(
            "{}: {} embedded annotations ({}); choose one with --annotator NAME",
            file.display(),
            all.len(),
            names()
        ),
    }
}

/// Write the embedded annotation of `annotator` (default: the only one) in the MCAP `file` as the annotation of
/// the same annotator on `session_path` (default: `file` itself), through the annotation store: an existing
/// annotation is replaced only with `force`, and then kept as a backup. Segments outside the session are an
/// error; labels outside a vocabulary and a session that is not the recording the file was copied from are
/// warnings. Returns the outcome and the warnings of loading `file`.
pub fn import_mcap(
    file: &Path,
    session_path: Option<&Path>,
    annotator: Option<&str>,
    force: bool,
) -> anyhow::Result<(Outcome, Vec<String>)> {
    let source = load_session(file)?;
    // Only the load warnings about embedded annotations matter here (the data streams are not imported).
    let load_warnings: Vec<String> = source
        .meta
        .warnings
        .iter()
        .filter(|w| w.contains("attachment ") || w.contains(embedded::TOPIC_PREFIX))
        .cloned()
        .collect();
    let chosen = choose(file, &source, annotator)?.clone();
    let who = chosen.annotation.annotator.clone();
    store::check_annotator(&who).with_context(|| {
        format!(
            "{}: {}: the annotator name cannot name an annotation file",
            file.display(),
            chosen.describe_source()
        )
    })?;
    let (target_path, target) = match session_path {
        Some(p) if !same(p, file) => (p.to_path_buf(), load_session(p)?),
        _ => (file.to_path_buf(), source),
    };
    let mut warnings = Vec::new();
    let at = format!("{}: {}", file.display(), chosen.describe_source());
    if target_path != file
        && let Some(h) = &chosen.recording_hash
        && *h != target.meta.content_hash
    {
        warnings.push(format!(
            "{at}: the file was copied from a recording with content hash {} but {} has hash {}: check that the \
             segments line up",
            h.get(..12).unwrap_or(h),
            target_path.display(),
            target
                .meta
                .content_hash
                .get(..12)
                .unwrap_or(&target.meta.content_hash)
        ));
    }
    let Some(span) = target.span() else {
        bail!(
            "{}: the session has no timestamps, so the segments cannot be placed on it",
            target_path.display()
        );
    };
    for t in &chosen.annotation.tracks {
        if let Some((i, s)) = embedded::first_outside(t, span) {
            bail!(
                "{at}: track {:?}: segment {i} ({:?}, {}..{}) lies outside the session {} ({}..{}); nothing was \
                 written",
                t.name,
                s.label,
                fmt_ns(s.start_ns),
                fmt_ns(s.end_ns),
                target_path.display(),
                fmt_ns(span.0),
                fmt_ns(span.1)
            );
        }
    }
    let vocabularies = Vocabularies::load_default().context("loading the vocabularies")?;
    warnings.extend(
        store::label_warnings(&chosen.annotation, &vocabularies, Path::new(&at))
            .iter()
            .map(|w| w.to_string()),
    );
    let outcome = replace_tracks(
        &target_path,
        &target,
        &who,
        chosen.annotation.tracks,
        force,
        &vocabularies,
        warnings,
    )?;
    Ok((outcome, load_warnings))
}

fn same(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

/// The text `surgemark import mcap` prints.
pub fn import_report(file: &Path, o: &Outcome) -> String {
    let mut r = String::new();
    let n: usize = o.tracks.iter().map(|t| t.segments.len()).sum();
    let _ = writeln!(
        r,
        "imported {} track(s), {n} segment(s) from {} into {}",
        o.tracks.len(),
        file.display(),
        o.path.display()
    );
    for t in &o.tracks {
        let _ = writeln!(r, "  {:?}: {} segment(s)", t.name, t.segments.len());
    }
    if let Some(b) = &o.backup {
        let _ = writeln!(r, "the replaced annotation is kept as {}", b.display());
    }
    r
}
