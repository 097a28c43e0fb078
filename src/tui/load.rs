//! Finding session files and opening one (session, channel index, annotation workspace with journal recovery,
//! other annotators' tracks, annotations embedded in the file) — the work of the loader thread.

use crate::annotate::store::{self, LoadCheck, OpenOptions};
use crate::annotate::vocab::Vocabularies;
use crate::annotate::{Track, Workspace};
use crate::session::Session;
use crate::tui::app::{Opened, default_tracks, index_session};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Reads a session file, reporting the fraction done. The real one is `session::load`; tests pass their own.
pub type LoadFn = Arc<dyn Fn(&Path, &mut dyn FnMut(f64)) -> Result<Session, String> + Send + Sync>;

/// Reads the first minutes of a long recording, or `None` when the whole file loads as quickly
/// (`session::load_first`).
pub type FirstLookFn = Arc<dyn Fn(&Path) -> Option<Session> + Send + Sync>;

/// What a first look shows: the session read so far, and the annotator's saved annotation read-only (the file
/// is opened for editing, with its lock and journal, by [`open`] once the whole recording is in). Without a
/// saved file, the default tracks.
pub fn first_look(path: &Path, annotator: &str, vocab: &Vocabularies, session: Session) -> Opened {
    let mut o = Opened::new(session, annotator);
    let file = store::annotation_path(path, annotator);
    if file.exists() {
        let check = LoadCheck {
            session_hash: None,
            vocabularies: Some(vocab),
        };
        match store::load(&file, &check) {
            Ok(l) => o.annotation = l.annotation,
            Err(e) => o.notes.push(format!("{}: {e}", file.display())),
        }
    }
    o
}

/// Why the paths given to `surgemark open` name no sessions.
#[derive(Debug, thiserror::Error)]
pub enum DiscoverError {
    #[error("{0}: no such file or folder")]
    Missing(PathBuf),
    #[error("cannot read folder {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Session files under `paths`: files as given, folders searched (four levels deep, hidden folders skipped)
/// for `.mcap` files, sorted, without duplicates.
pub fn discover(paths: &[PathBuf]) -> Result<Vec<PathBuf>, DiscoverError> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_file() {
            out.push(p.clone());
        } else if p.is_dir() {
            let mut found = Vec::new();
            walk(p, 0, &mut found)?;
            found.sort();
            out.extend(found);
        } else {
            return Err(DiscoverError::Missing(p.clone()));
        }
    }
    let mut seen = std::collections::HashSet::new();
    out.retain(|p| seen.insert(p.canonicalize().unwrap_or_else(|_| p.clone())));
    Ok(out)
}

fn walk(dir: &Path, depth: usize, out: &mut Vec<PathBuf>) -> Result<(), DiscoverError> {
    let rd = std::fs::read_dir(dir).map_err(|source| DiscoverError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    for e in rd.flatten() {
        let p = e.path();
        let hidden = e.file_name().to_string_lossy().starts_with('.');
        if p.is_dir() {
            if depth < 4 && !hidden {
                walk(&p, depth + 1, out)?;
            }
        } else if crate::session::load::is_recording(&p) {
            out.push(p);
        }
    }
    Ok(())
}

/// Open a session for annotation: read it, index its channels, open (or start) the annotator's annotation with
/// journal recovery, and load the other annotators' files as read-only tracks.
pub fn open(
    path: &Path,
    annotator: &str,
    vocab: &Vocabularies,
    load: &LoadFn,
    progress: &mut dyn FnMut(f64),
) -> Result<Opened, String> {
    let session = load(path, progress)?;
    let index = index_session(&session);
    let mut notes: Vec<String> = Vec::new();
    // An annotation embedded in the file (`surgemark export mcap`) is used when no file next to the session holds
    // that annotator's annotation: the own one as the start of a new annotation (saved next to the session, never
    // into the MCAP), the others as read-only tracks.
    let own_file = store::annotation_path(path, annotator);
    let mut new_tracks = default_tracks(&session);
    if !own_file.exists()
        && let Some(e) = session
            .embedded_annotations
            .iter()
            .find(|e| e.annotation.annotator == annotator)
    {
        new_tracks = e.annotation.tracks.clone();
        notes.push(format!(
            "tracks from the annotation embedded in the file ({}); saving writes {}",
            e.describe_source(),
            own_file.display()
        ));
        notes.extend(
            store::label_warnings(&e.annotation, vocab, path)
                .iter()
                .map(|w| w.to_string()),
        );
    }
    let opts = OpenOptions {
        session_hash: session.meta.content_hash.clone(),
        vocabularies: Some(vocab),
        new_tracks,
        ..OpenOptions::default()
    };
    let (ws, recovery) = Workspace::open(path, annotator, &opts).map_err(|e| e.to_string())?;
    notes.splice(0..0, recovery.warnings.iter().map(|w| w.to_string()));
    notes.extend(session.meta.warnings.iter().take(3).cloned());
    let mut read_only_tracks: Vec<Track> = Vec::new();
    let files = store::find_annotations(path);
    for p in &files {
        if p == ws.path() {
            continue;
        }
        let who = store::annotator_of(p).unwrap_or_default();
        let check = LoadCheck {
            session_hash: Some(&session.meta.content_hash),
            vocabularies: Some(vocab),
        };
        match store::load(p, &check) {
            Ok(l) => {
                for mut t in l.annotation.tracks {
                    t.name = format!("{who}:{}", t.name);
                    t.read_only = true;
                    read_only_tracks.push(t);
                }
            }
            Err(e) => notes.push(format!("skipped {}: {e}", p.display())),
        }
    }
    for e in &session.embedded_annotations {
        let who = &e.annotation.annotator;
        if who == annotator
            || files
                .iter()
                .any(|p| store::annotator_of(p).as_deref() == Some(who.as_str()))
        {
            continue;
        }
        for t in &e.annotation.tracks {
            let mut t = t.clone();
            t.name = format!("{who}:{}", t.name);
            t.read_only = true;
            read_only_tracks.push(t);
        }
    }
    Ok(Opened {
        index,
        annotation: ws.annotation().clone(),
        history: ws.history().clone(),
        restored: recovery.recovered,
        read_only_tracks,
        notes,
        session,
        workspace: Some(ws),
    })
}
