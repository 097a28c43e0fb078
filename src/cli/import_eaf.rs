//! `surgemark import eaf FILE.eaf --session SESSION [--annotator NAME] [--force]`: the tiers of an ELAN file as
//! the tracks of the session's annotation (`<session>.<annotator>.annotation.json`), written through the
//! annotation store (lock, atomic write, backup of the replaced version).

use crate::annotate::eaf::{self, ImportOptions};
use crate::annotate::store::{self, OpenOptions, Workspace};
use crate::annotate::vocab::Vocabularies;
use crate::annotate::{Edit, Track, TrackKind};
use crate::session::{Session, load_session};
use anyhow::{Context, bail};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// What an import did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Outcome {
    /// The annotation file written.
    pub path: PathBuf,
    pub tracks: Vec<Track>,
    /// Where the replaced annotation was kept (`--force` over an existing one).
    pub backup: Option<PathBuf>,
    /// Warnings (unknown labels, ...), already formatted.
    pub warnings: Vec<String>,
}

/// First timestamp and end of a session ([`Session::span`]).
pub fn session_span(session: &Session) -> Option<(i64, i64)> {
    session.span()
}

/// Import `file` into the annotation of `annotator` on the session at `session_path`.
pub fn import_eaf(
    file: &Path,
    session_path: &Path,
    annotator: &str,
    force: bool,
) -> anyhow::Result<Outcome> {
    store::check_annotator(annotator)?;
    let vocabularies = Vocabularies::load_default().context("loading the vocabularies")?;
    let session = load_session(session_path)?;
    let Some((origin_ns, end_ns)) = session_span(&session) else {
        bail!(
            "{}: the session has no timestamps, so ELAN times cannot be placed on it",
            session_path.display()
        );
    };
    let imported = eaf::read(
        file,
        &ImportOptions {
            origin_ns,
            end_ns,
            session_hash: Some(&session.meta.content_hash),
            vocabularies: Some(&vocabularies),
        },
    )?;
    let warnings: Vec<String> = imported.warnings.iter().map(|w| w.to_string()).collect();
    replace_tracks(
        session_path,
        &session,
        annotator,
        imported.tracks,
        force,
        &vocabularies,
        warnings,
    )
}

/// Whether the annotation of `annotator` on the session at `session_path` exists (its file or a journal of
/// unsaved edits), i.e. whether an import would need `--force`.
pub fn annotation_exists(session_path: &Path, annotator: &str) -> bool {
    let p = store::annotation_path(session_path, annotator);
    p.exists() || store::journal_path(&p).exists()
}

/// Replace all tracks of the annotation of `annotator` on `session` (at `session_path`) by `tracks`, through the
/// annotation store: the lock, journalled edits, an atomic save and, with `force` over an existing annotation, a
/// backup of the replaced version. Without `force` an existing annotation is an error and nothing is written.
/// `warnings` (already formatted) are passed through to the outcome.
pub fn replace_tracks(
    session_path: &Path,
    session: &Session,
    annotator: &str,
    tracks: Vec<Track>,
    force: bool,
    vocabularies: &Vocabularies,
    mut warnings: Vec<String>,
) -> anyhow::Result<Outcome> {
    store::check_annotator(annotator)?;
    let (mut ws, recovery) = Workspace::open(
        session_path,
        annotator,
        &OpenOptions {
            session_hash: session.meta.content_hash.clone(),
            vocabularies: Some(vocabularies),
            // As the TUI starts a new annotation, so that edits an editor journalled before its first save
            // replay onto the tracks they were made on.
            new_tracks: crate::annotate::store::new_annotation_tracks(session.has_force()),
            ..OpenOptions::default()
        },
    )?;
    let path = ws.path().to_path_buf();
    warnings.extend(recovery.warnings.iter().map(|w| w.to_string()));
    let existing = recovery.existed || recovery.recovered > 0;
    if existing && !force {
        bail!(
            "{} already exists ({} track(s){}); the import would replace it: pass --force to replace it (the \
             old version is kept in {}/), or import with another --annotator",
            path.display(),
            ws.annotation().tracks.len(),
            if recovery.recovered > 0 {
                format!(
                    ", {} unsaved edit(s) restored from its journal",
                    recovery.recovered
                )
            } else {
                String::new()
            },
            path.parent()
                .map_or_else(
                    || PathBuf::from(store::BACKUP_DIR),
                    |p| p.join(store::BACKUP_DIR)
                )
                .display()
        );
    }
    // Edits restored from a journal are saved first, so that the backup made below holds them too.
    if ws.is_dirty() {
        ws.save()?;
    }
    let old_generation = ws.generation();
    // One edit for the whole replacement: the journal gets one line, so a crash before the save
    // below leaves the old annotation (file and journal) or, replayed, the whole import.
    let e = Edit::ReplaceTracks {
        tracks: tracks.clone(),
    };
    let what = e.describe();
    ws.apply(e).map_err(|err| {
        anyhow::Error::new(err).context(format!("{}: cannot {what}", path.display()))
    })?;
    ws.save()?;
    let backup = if existing && path.exists() {
        store::backups(&path)
            .into_iter()
            .find(|(g, _)| *g == old_generation)
            .map(|(_, p)| p)
    } else {
        None
    };
    Ok(Outcome {
        path,
        tracks,
        backup,
        warnings,
    })
}

/// The text `surgemark import eaf` prints.
pub fn report(file: &Path, o: &Outcome) -> String {
    let mut r = String::new();
    let n: usize = o.tracks.iter().map(|t| t.segments.len()).sum();
    let _ = writeln!(
        r,
        "imported {} tier(s), {n} segment(s) from {} into {}",
        o.tracks.len(),
        file.display(),
        o.path.display()
    );
    for t in &o.tracks {
        let kind = match t.kind {
            TrackKind::Surgeme => "surgeme",
            TrackKind::ForceState => "force-state",
            TrackKind::Free => "free",
        };
        let _ = writeln!(
            r,
            "  {:?}: {} segment(s), {kind} track{}{}",
            t.name,
            t.segments.len(),
            if t.vocabulary.is_empty() {
                String::new()
            } else {
                format!(", vocabulary {}", t.vocabulary)
            },
            if t.read_only {
                ", automatic (read-only)"
            } else {
                ""
            }
        );
    }
    if let Some(b) = &o.backup {
        let _ = writeln!(r, "the replaced annotation is kept as {}", b.display());
    }
    r
}
