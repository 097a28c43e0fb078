//! Bringing annotations made elsewhere into the annotation store: ELAN `.eaf` files and Label Studio
//! JSON exports, imported as the tracks of a session's annotation through the store (lock, journal,
//! atomic write, backup of a replaced version). `surgemark import eaf / labelstudio`, `dataset init`
//! and the TUI's `create_dataset` (through `dataset_init::init_folder`) all go through here. It lives
//! with the datasets because it loads the sessions it annotates.

use crate::annotate::eaf::{self, ImportOptions};
use crate::annotate::labelstudio::{self as ls, Clock};
use crate::annotate::store::{self, OpenOptions, Workspace};
use crate::annotate::vocab::Vocabularies;
use crate::annotate::{Edit, Track};
use crate::session::{Session, load_session};
use anyhow::{Context, bail};
use std::collections::BTreeMap;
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

/// Import a Label Studio JSON export into the annotations (of `annotator`) of the sessions under `dataset`.
/// Everything is checked before anything is written: a malformed file, a task whose session is not in the
/// dataset, a refused region or (without `force`) an existing annotation leaves every file as it was.
pub fn import_labelstudio(
    file: &Path,
    dataset: &Path,
    annotator: &str,
    force: bool,
) -> anyhow::Result<(Vec<Outcome>, Vec<String>)> {
    store::check_annotator(annotator)?;
    let vocabularies = Vocabularies::load_default().context("loading the vocabularies")?;
    let tasks = ls::read(file)?;
    // A session file itself, or the recordings under a folder.
    let files = if dataset.is_file() {
        vec![dataset.to_path_buf()]
    } else {
        crate::session::dataset_init::find_recordings(dataset)?
    };
    let mut by_id: BTreeMap<String, Vec<PathBuf>> = BTreeMap::new();
    for f in files {
        by_id.entry(store::session_id(&f)).or_default().push(f);
    }
    let mut general = Vec::new();
    let mut plans: Vec<(PathBuf, Session, Vec<Track>, Vec<String>)> = Vec::new();
    let mut seen: BTreeMap<String, String> = BTreeMap::new();
    for task in &tasks {
        let place = task.place();
        if task.annotation.is_none() && task.predictions.is_empty() {
            general.push(format!(
                "{}: {place} has no annotation; session {} left as it is",
                file.display(),
                task.session_id
            ));
            general.extend(task.warnings.iter().cloned());
            continue;
        }
        if let Some(first) = seen.insert(task.session_id.clone(), place.clone()) {
            bail!(
                "{}: {place} and {first} are both of session {}; keep one task per session",
                file.display(),
                task.session_id
            );
        }
        let session_path = match by_id.get(&task.session_id).map(Vec::as_slice) {
            Some([p]) => p.clone(),
            Some(many) => bail!(
                "{}: {place}: several sessions under {} have id {} ({}); import with --dataset naming the folder \
                 of one",
                file.display(),
                dataset.display(),
                task.session_id,
                many.iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            None => bail!(
                "{}: {place}: no session {}.mcap under {}",
                file.display(),
                task.session_id,
                dataset.display()
            ),
        };
        let session = load_session(&session_path)?;
        let Some((origin_ns, end_ns)) = session_span(&session) else {
            bail!(
                "{}: the session has no timestamps, so Label Studio times cannot be placed on it",
                session_path.display()
            );
        };
        let mut warnings = task.warnings.clone();
        if let Some(h) = &task.session_hash
            && !h.is_empty()
            && *h != session.meta.content_hash
        {
            warnings.push(format!(
                "{}: {place} was exported from session content hash {} but {} has hash {}: check that the times \
                 line up",
                file.display(),
                h.get(..12).unwrap_or(h),
                session_path.display(),
                session
                    .meta
                    .content_hash
                    .get(..12)
                    .unwrap_or(&session.meta.content_hash)
            ));
        }
        let tracks = ls::tracks_of(
            task,
            file,
            Clock { origin_ns, end_ns },
            Some(&vocabularies),
            &mut warnings,
        )?;
        plans.push((session_path, session, tracks, warnings));
    }
    if !force {
        let existing: Vec<String> = plans
            .iter()
            .filter(|(p, ..)| annotation_exists(p, annotator))
            .map(|(p, ..)| store::annotation_path(p, annotator).display().to_string())
            .collect();
        if !existing.is_empty() {
            bail!(
                "{} annotation(s) of {annotator:?} already exist ({}); the import would replace them: pass --force \
                 to replace them (the old versions are kept in .backups/ next to each), or import with another \
                 --annotator. Nothing was written.",
                existing.len(),
                existing.join(", ")
            );
        }
    }
    let mut outcomes = Vec::with_capacity(plans.len());
    for (path, session, tracks, warnings) in plans {
        outcomes.push(replace_tracks(
            &path,
            &session,
            annotator,
            tracks,
            force,
            &vocabularies,
            warnings,
        )?);
    }
    Ok((outcomes, general))
}

/// ELAN files beside `recording`: `(file, annotator)`.
fn eaf_beside(recording: &Path) -> Vec<(PathBuf, String)> {
    let dir = recording.parent().unwrap_or(Path::new("."));
    let stem = store::session_id(recording);
    let mut out: Vec<(PathBuf, String)> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .filter_map(|e| {
                    let name = e.file_name().to_string_lossy().into_owned();
                    let rest = name.strip_prefix(&stem)?.strip_suffix(".eaf")?;
                    let annotator = match rest {
                        "" => "elan".to_string(),
                        r => r
                            .strip_prefix('.')
                            .filter(|a| !a.contains('.'))?
                            .to_string(),
                    };
                    Some((e.path(), annotator))
                })
                .collect()
        })
        .unwrap_or_default();
    out.sort();
    out
}

/// Label Studio exports directly in `dir`: JSON files that are neither annotations nor the manifest and read
/// as a Label Studio export.
fn labelstudio_in(dir: &Path) -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .map(|e| e.path())
                .filter(|p| {
                    let name = p
                        .file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default();
                    name.ends_with(".json")
                        && !name.ends_with(store::SUFFIX)
                        && name != crate::session::dataset::MANIFEST_FILE
                        && crate::annotate::labelstudio::read(p).is_ok_and(|t| !t.is_empty())
                })
                .collect()
        })
        .unwrap_or_default();
    out.sort();
    out
}

/// Import the ELAN files beside each of `recordings` and the Label Studio exports directly in `dir`, never
/// over an existing annotation (those are listed, not replaced). Returns one line per file, for the
/// report of `dataset init` and the TUI's message.
pub fn import_beside(dir: &Path, recordings: &[PathBuf]) -> anyhow::Result<Vec<String>> {
    let mut r = Vec::new();
    for rec in recordings {
        for (eaf, annotator) in eaf_beside(rec) {
            if annotation_exists(rec, &annotator) {
                r.push(format!(
                    "{}: not imported, {} exists",
                    eaf.display(),
                    store::annotation_path(rec, &annotator).display()
                ));
                continue;
            }
            let o = import_eaf(&eaf, rec, &annotator, false)?;
            r.push(format!(
                "imported {} → {} ({} tracks)",
                eaf.display(),
                o.path.display(),
                o.tracks.len()
            ));
            r.extend(o.warnings.iter().map(|w| format!("  warning: {w}")));
        }
    }
    for f in labelstudio_in(dir) {
        match import_labelstudio(&f, dir, "labelstudio", false) {
            Ok((outcomes, warnings)) => {
                r.push(format!(
                    "imported {} → {} annotations",
                    f.display(),
                    outcomes.len()
                ));
                r.extend(warnings.iter().map(|w| format!("  warning: {w}")));
            }
            Err(e) => r.push(format!("{}: not imported: {e:#}", f.display())),
        }
    }
    Ok(r)
}
