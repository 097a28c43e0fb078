//! Annotation files: the versioned JSON format (`docs/annotation-format.md`), crash-safe writes, numbered backups,
//! and the [`Workspace`] the TUI edits through (annotation + undo history + edit journal).
//!
//! One file per session and annotator, next to the session: `<session_id>.<annotator>.annotation.json`
//! ([`annotation_path`], [`find_annotations`]). Every write is atomic — temp file in the same folder, write,
//! fsync, rename, fsync of the folder — so a crash at any instant leaves the old or the new file, never a torn one.
//! Before a file is replaced, the old version is kept as `.backups/<file name>.~<generation>~` (the newest
//! `backups` versions are kept, default [`DEFAULT_BACKUPS`]).

use super::edit::{Edit, EditError};
use super::history::History;
use super::journal::{self, Journal, JournalEntry, JournalError, JournalOp};
use super::model::{Annotation, FORCE_TRACK, SURGEME_TRACK, Track, TrackKind};
use super::vocab::{self, Vocabularies};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::fmt::{self, Write as _};
use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// The `format` field of every annotation file.
pub const FORMAT: &str = "surgemark-annotation";
/// The format version this build writes and reads.
pub const VERSION: u64 = 1;
/// How many earlier versions of a file are kept by default.
pub const DEFAULT_BACKUPS: usize = 10;
/// File name suffix of annotation files.
pub const SUFFIX: &str = ".annotation.json";
/// Folder (next to the annotation) holding backups.
pub const BACKUP_DIR: &str = ".backups";

/// Errors of loading and saving annotation files. Each names the file.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("cannot {what} {path}: {source}")]
    Io {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("{path}:{line}:{column}: not a valid annotation file: {message}")]
    Json {
        path: PathBuf,
        line: usize,
        column: usize,
        message: String,
    },
    #[error(
        "{path}: not a surgemark annotation file (its \"format\" is {found:?}, expected {FORMAT:?})"
    )]
    NotAnnotation { path: PathBuf, found: String },
    #[error(
        "{path}: annotation format version {version} is not supported by this surgemark (it reads version \
         {VERSION}); upgrade surgemark"
    )]
    UnknownVersion { path: PathBuf, version: u64 },
    #[error(
        "{path}: track {track:?}: segment {first} [{}, {}) overlaps segment {second} [{}, {}) \
         (segments of one track must not overlap; fix or remove one of them)",
        fmt_t(first_span.0), fmt_t(first_span.1), fmt_t(second_span.0), fmt_t(second_span.1)
    )]
    Overlap {
        path: PathBuf,
        track: String,
        first: usize,
        first_span: (i64, i64),
        second: usize,
        second_span: (i64, i64),
    },
    #[error(
        "{path}: track {track:?}: segment {index} starts at {} but ends at {} (a segment must end after it \
         starts)", fmt_t(*start_ns), fmt_t(*end_ns)
    )]
    EmptySegment {
        path: PathBuf,
        track: String,
        index: usize,
        start_ns: i64,
        end_ns: i64,
    },
    #[error("{path}: track {track:?}: segment {index} has an empty label")]
    EmptyLabel {
        path: PathBuf,
        track: String,
        index: usize,
    },
    #[error("{path}: two tracks are named {name:?}; rename one")]
    DuplicateTrack { path: PathBuf, name: String },
    #[error("{path}: a track has an empty name")]
    EmptyTrackName { path: PathBuf },
    #[error(
        "annotator name {0:?} is not usable in a file name: use letters, digits, '-' and '_' only (e.g. \"jdoe\")"
    )]
    BadAnnotator(String),
    #[error(
        "{path} is open in another surgemark process (its lock {lock} is held); close that one first"
    )]
    Locked { path: PathBuf, lock: PathBuf },
    #[error(transparent)]
    Journal(#[from] JournalError),
}

/// A time as `ns (s)` for messages.
fn fmt_t(ns: i64) -> String {
    format!("{ns} ns = {:.3} s", ns as f64 * 1e-9)
}

/// Non-fatal findings of loading or recovery.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Warning {
    /// The annotation was made for another version of the recording.
    HashMismatch {
        path: PathBuf,
        annotation: String,
        session: String,
    },
    /// A track names a vocabulary that is not defined.
    UnknownVocabulary {
        path: PathBuf,
        track: String,
        vocabulary: String,
    },
    /// Labels not in the track's vocabulary (with how many segments carry each).
    UnknownLabels {
        path: PathBuf,
        track: String,
        vocabulary: String,
        labels: Vec<(String, usize)>,
    },
    /// The journal ended in a torn or corrupt line, which was ignored.
    JournalTail {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    /// The journal did not fit the saved file and was set aside (renamed) instead of replayed.
    JournalRejected {
        path: PathBuf,
        kept_as: PathBuf,
        reason: String,
    },
}

impl fmt::Display for Warning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Warning::HashMismatch {
                path,
                annotation,
                session,
            } => write!(
                f,
                "{}: made for session content hash {} but the session's hash is {}: the recording changed since \
                 it was annotated; check that the segments still line up",
                path.display(),
                short(annotation),
                short(session)
            ),
            Warning::UnknownVocabulary {
                path,
                track,
                vocabulary,
            } => write!(
                f,
                "{}: track {track:?} uses vocabulary {vocabulary:?}, which is not defined (add it to {})",
                path.display(),
                Vocabularies::user_path().map_or_else(
                    || "the user vocabulary file".into(),
                    |p| p.display().to_string()
                )
            ),
            Warning::UnknownLabels {
                path,
                track,
                vocabulary,
                labels,
            } => {
                let list: Vec<String> = labels.iter().map(|(l, n)| format!("{l:?} ×{n}")).collect();
                write!(
                    f,
                    "{}: track {track:?} has labels not in vocabulary {vocabulary:?}: {}",
                    path.display(),
                    list.join(", ")
                )
            }
            Warning::JournalTail { path, line, reason } => write!(
                f,
                "{}: line {line} and after ignored ({reason}); every edit before it was restored",
                path.display()
            ),
            Warning::JournalRejected {
                path,
                kept_as,
                reason,
            } => write!(
                f,
                "{}: not replayed ({reason}); kept as {}",
                path.display(),
                kept_as.display()
            ),
        }
    }
}

fn short(h: &str) -> &str {
    h.get(..12).unwrap_or(h)
}

/// What to check while loading.
#[derive(Debug, Clone, Copy, Default)]
pub struct LoadCheck<'a> {
    /// The session's content hash; a different hash in the file is a warning.
    pub session_hash: Option<&'a str>,
    /// Labels are checked against these vocabularies (unknown labels are warnings).
    pub vocabularies: Option<&'a Vocabularies>,
}

/// A loaded annotation file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Loaded {
    pub annotation: Annotation,
    /// Save counter of the file (0 for files written by other tools).
    pub generation: u64,
    /// The last journal sequence number the file contains.
    pub journal_seq: u64,
    pub warnings: Vec<Warning>,
}

#[derive(Deserialize)]
struct Header {
    format: Option<String>,
    version: Option<u64>,
}

#[derive(Deserialize)]
struct FileV1 {
    session_id: String,
    session_hash: String,
    annotator: String,
    #[serde(default)]
    generation: u64,
    #[serde(default)]
    journal_seq: u64,
    tracks: Vec<Track>,
    #[serde(default)]
    work: crate::annotate::model::WorkLog,
}

fn json_error(path: &Path, e: serde_json::Error) -> StoreError {
    StoreError::Json {
        path: path.to_path_buf(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    }
}

/// Parse annotation text; `path` names it in errors and warnings.
pub fn parse(text: &str, path: &Path, check: &LoadCheck<'_>) -> Result<Loaded, StoreError> {
    let header: Header = serde_json::from_str(text).map_err(|e| json_error(path, e))?;
    let format = header.format.unwrap_or_default();
    if format != FORMAT {
        return Err(StoreError::NotAnnotation {
            path: path.to_path_buf(),
            found: format,
        });
    }
    match header.version {
        Some(VERSION) => {}
        other => {
            return Err(StoreError::UnknownVersion {
                path: path.to_path_buf(),
                version: other.unwrap_or(0),
            });
        }
    }
    let file: FileV1 = serde_json::from_str(text).map_err(|e| json_error(path, e))?;
    let mut annotation = Annotation::new(file.session_id, file.session_hash, file.annotator);
    annotation.tracks = file.tracks;
    annotation.work = file.work;
    validate(&mut annotation, path)?;
    let mut warnings = Vec::new();
    if let Some(h) = check.session_hash
        && !annotation.session_hash.is_empty()
        && h != annotation.session_hash
    {
        warnings.push(Warning::HashMismatch {
            path: path.to_path_buf(),
            annotation: annotation.session_hash.clone(),
            session: h.to_string(),
        });
    }
    if let Some(v) = check.vocabularies {
        warnings.extend(label_warnings(&annotation, v, path));
    }
    Ok(Loaded {
        annotation,
        generation: file.generation,
        journal_seq: file.journal_seq,
        warnings,
    })
}

/// Sort each track's segments by start time and check the invariants, with messages naming track, segments
/// (indices as in the file) and times.
fn validate(a: &mut Annotation, path: &Path) -> Result<(), StoreError> {
    let mut names = std::collections::BTreeSet::new();
    for t in &mut a.tracks {
        if t.name.is_empty() {
            return Err(StoreError::EmptyTrackName {
                path: path.to_path_buf(),
            });
        }
        if !names.insert(t.name.clone()) {
            return Err(StoreError::DuplicateTrack {
                path: path.to_path_buf(),
                name: t.name.clone(),
            });
        }
        for (i, s) in t.segments.iter().enumerate() {
            if s.start_ns >= s.end_ns {
                return Err(StoreError::EmptySegment {
                    path: path.to_path_buf(),
                    track: t.name.clone(),
                    index: i,
                    start_ns: s.start_ns,
                    end_ns: s.end_ns,
                });
            }
            if s.label.is_empty() {
                return Err(StoreError::EmptyLabel {
                    path: path.to_path_buf(),
                    track: t.name.clone(),
                    index: i,
                });
            }
        }
        // File order is kept in messages: sort an index permutation, then check neighbours.
        let mut order: Vec<usize> = (0..t.segments.len()).collect();
        order.sort_by_key(|&i| (t.segments[i].start_ns, t.segments[i].end_ns));
        for w in order.windows(2) {
            let (x, y) = (&t.segments[w[0]], &t.segments[w[1]]);
            if x.end_ns > y.start_ns {
                let (first, second) = (w[0].min(w[1]), w[0].max(w[1]));
                let span = |i: usize| (t.segments[i].start_ns, t.segments[i].end_ns);
                return Err(StoreError::Overlap {
                    path: path.to_path_buf(),
                    track: t.name.clone(),
                    first,
                    first_span: span(first),
                    second,
                    second_span: span(second),
                });
            }
        }
        if order.iter().enumerate().any(|(k, &i)| k != i) {
            t.segments = order.iter().map(|&i| t.segments[i].clone()).collect();
        }
    }
    Ok(())
}

/// Warnings for track vocabularies that are not defined and labels not in their track's vocabulary.
pub fn label_warnings(a: &Annotation, v: &Vocabularies, path: &Path) -> Vec<Warning> {
    let mut out = Vec::new();
    for t in &a.tracks {
        if t.vocabulary.is_empty() {
            continue;
        }
        let Some(voc) = v.vocabulary(&t.vocabulary) else {
            out.push(Warning::UnknownVocabulary {
                path: path.to_path_buf(),
                track: t.name.clone(),
                vocabulary: t.vocabulary.clone(),
            });
            continue;
        };
        let mut unknown: BTreeMap<&str, usize> = BTreeMap::new();
        for s in &t.segments {
            if !voc.contains(&s.label) {
                *unknown.entry(&s.label).or_default() += 1;
            }
        }
        if !unknown.is_empty() {
            out.push(Warning::UnknownLabels {
                path: path.to_path_buf(),
                track: t.name.clone(),
                vocabulary: t.vocabulary.clone(),
                labels: unknown
                    .into_iter()
                    .map(|(l, n)| (l.to_string(), n))
                    .collect(),
            });
        }
    }
    out
}

/// Load an annotation file.
pub fn load(path: &Path, check: &LoadCheck<'_>) -> Result<Loaded, StoreError> {
    let text = std::fs::read_to_string(path).map_err(|source| StoreError::Io {
        what: "read",
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text, path, check)
}

fn json_str(s: &str) -> String {
    serde_json::to_string(s).expect("strings always serialize")
}

/// The file text: pretty JSON with one segment per line (diff-friendly).
pub fn to_json(a: &Annotation, generation: u64, journal_seq: u64) -> String {
    let mut o =
        String::with_capacity(256 + 64 * a.tracks.iter().map(|t| t.segments.len()).sum::<usize>());
    // Writing to a String cannot fail.
    let _ = write!(
        o,
        "{{\n  \"format\": {},\n  \"version\": {VERSION},\n  \"session_id\": {},\n  \"session_hash\": {},\n  \
         \"annotator\": {},\n  \"generation\": {generation},\n  \"journal_seq\": {journal_seq},\n  \"tracks\": [",
        json_str(FORMAT),
        json_str(&a.session_id),
        json_str(&a.session_hash),
        json_str(&a.annotator),
    );
    for (ti, t) in a.tracks.iter().enumerate() {
        let kind = serde_json::to_string(&t.kind).expect("track kinds serialize");
        let _ = write!(
            o,
            "{}\n    {{\n      \"name\": {},\n      \"kind\": {kind},\n      \"vocabulary\": {},\n      \
             \"read_only\": {},\n      \"segments\": [",
            if ti > 0 { "," } else { "" },
            json_str(&t.name),
            json_str(&t.vocabulary),
            t.read_only
        );
        for (si, s) in t.segments.iter().enumerate() {
            let _ = write!(
                o,
                "{}\n        {{\"start_ns\": {}, \"end_ns\": {}, \"label\": {}}}",
                if si > 0 { "," } else { "" },
                s.start_ns,
                s.end_ns,
                json_str(&s.label)
            );
        }
        o.push_str(if t.segments.is_empty() {
            "]"
        } else {
            "\n      ]"
        });
        if !t.confidence.is_empty() {
            let c: Vec<String> = t.confidence.iter().map(|c| c.to_string()).collect();
            let _ = write!(o, ",\n      \"confidence\": [{}]", c.join(", "));
        }
        o.push_str("\n    }");
    }
    o.push_str(if a.tracks.is_empty() { "]" } else { "\n  ]" });
    if !a.work.is_empty() {
        let _ = write!(
            o,
            ",\n  \"work\": {{\"active_ms\": {}, \"keystrokes\": {}, \"edits\": {}}}",
            a.work.active_ms, a.work.keystrokes, a.work.edits
        );
    }
    o.push_str("\n}\n");
    o
}

/// fsync a folder so that a rename inside it is durable.
pub fn sync_dir(dir: &Path) -> io::Result<()> {
    File::open(dir)?.sync_all()
}

fn parent(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Write `bytes` to `path` atomically: a temp file in the same folder (`.<name>.<random>.tmp`), write, fsync,
/// rename over `path`, fsync of the folder. Keeps the permissions of an existing file (0644 for a new one).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let dir = parent(path);
    let mut tmp = tempfile::Builder::new()
        .prefix(&format!(".{}.", file_name(path)))
        .suffix(".tmp")
        .tempfile_in(dir)?;
    tmp.write_all(bytes)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(path).map_or(0o644, |m| m.permissions().mode() & 0o7777);
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(mode))?;
    }
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    sync_dir(dir)
}

/// Remove temp files that an interrupted [`write_atomic`] of `path` left behind.
fn remove_stale_temps(path: &Path) {
    let prefix = format!(".{}.", file_name(path));
    let Ok(rd) = std::fs::read_dir(parent(path)) else {
        return;
    };
    for e in rd.flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        if n.starts_with(&prefix) && n.ends_with(".tmp") {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// The backups of an annotation file, oldest first: `(generation, path)`.
pub fn backups(path: &Path) -> Vec<(u64, PathBuf)> {
    let dir = parent(path).join(BACKUP_DIR);
    let prefix = format!("{}.~", file_name(path));
    let mut out: Vec<(u64, PathBuf)> = std::fs::read_dir(&dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            let g = n.strip_prefix(&prefix)?.strip_suffix('~')?.parse().ok()?;
            Some((g, e.path()))
        })
        .collect();
    out.sort();
    out
}

/// Keep the current file (generation `generation`) as a backup and prune to the newest `keep`.
fn rotate_backups(path: &Path, generation: u64, keep: usize) -> Result<(), StoreError> {
    if keep == 0 || !path.exists() {
        return Ok(());
    }
    let dir = parent(path).join(BACKUP_DIR);
    let io = |what, p: &Path| {
        let p = p.to_path_buf();
        move |source| StoreError::Io {
            what,
            path: p,
            source,
        }
    };
    std::fs::create_dir_all(&dir).map_err(io("create backup folder", &dir))?;
    let b = dir.join(format!("{}.~{generation}~", file_name(path)));
    let _ = std::fs::remove_file(&b);
    // A hard link keeps the old inode alive when the rename replaces the file: no copy, and atomic.
    if std::fs::hard_link(path, &b).is_err() {
        std::fs::copy(path, &b).map_err(io("back up", path))?;
    }
    let all = backups(path);
    for (_, p) in all.iter().take(all.len().saturating_sub(keep)) {
        let _ = std::fs::remove_file(p);
    }
    sync_dir(&dir).map_err(io("sync backup folder", &dir))
}

/// Save an annotation file atomically, keeping the replaced version as a backup.
pub fn save(
    path: &Path,
    a: &Annotation,
    generation: u64,
    journal_seq: u64,
    keep_backups: usize,
) -> Result<(), StoreError> {
    if keep_backups > 0 && path.exists() {
        let old_gen = load_generation(path);
        rotate_backups(path, old_gen, keep_backups)?;
    }
    write_atomic(path, to_json(a, generation, journal_seq).as_bytes()).map_err(|source| {
        StoreError::Io {
            what: "write",
            path: path.to_path_buf(),
            source,
        }
    })
}

/// Generation of an existing file (0 when unreadable: it still gets backed up).
fn load_generation(path: &Path) -> u64 {
    #[derive(Deserialize)]
    struct G {
        #[serde(default)]
        generation: u64,
    }
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| serde_json::from_str::<G>(&t).ok())
        .map_or(0, |g| g.generation)
}

/// Session id of a session path: its file stem (`Suturing_B001.mcap` → `Suturing_B001`).
pub fn session_id(session_path: &Path) -> String {
    session_path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Annotator names are used in file names: letters, digits, `-` and `_`.
pub fn check_annotator(name: &str) -> Result<(), StoreError> {
    if name.is_empty()
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(StoreError::BadAnnotator(name.to_string()));
    }
    Ok(())
}

/// `<session folder>/<session_id>.<annotator>.annotation.json`. Characters other than letters, digits, `-`
/// and `_` in the annotator name become `_` (use [`check_annotator`] to refuse them instead).
pub fn annotation_path(session_path: &Path, annotator: &str) -> PathBuf {
    let clean: String = annotator
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    parent(session_path).join(format!("{}.{clean}{SUFFIX}", session_id(session_path)))
}

/// The annotator part of an annotation file name (`S.jdoe.annotation.json` → `jdoe`).
pub fn annotator_of(annotation_path: &Path) -> Option<String> {
    let n = file_name(annotation_path);
    let stem = n.strip_suffix(SUFFIX)?;
    let (_, who) = stem.rsplit_once('.')?;
    (!who.is_empty()).then(|| who.to_string())
}

/// Annotation files of a session (any annotator), sorted by path.
pub fn find_annotations(session_path: &Path) -> Vec<PathBuf> {
    let prefix = format!("{}.", session_id(session_path));
    let mut out: Vec<PathBuf> = std::fs::read_dir(parent(session_path))
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            n.strip_prefix(&prefix)
                .and_then(|r| r.strip_suffix(SUFFIX))
                .is_some_and(|who| !who.is_empty() && !who.contains('.'))
        })
        .map(|e| e.path())
        .collect();
    out.sort();
    out
}

/// The journal of an annotation file: `<annotation>.journal`.
pub fn journal_path(annotation_path: &Path) -> PathBuf {
    let mut p = annotation_path.as_os_str().to_owned();
    p.push(".journal");
    PathBuf::from(p)
}

fn lock_path(annotation_path: &Path) -> PathBuf {
    let mut p = annotation_path.as_os_str().to_owned();
    p.push(".lock");
    PathBuf::from(p)
}

/// The tracks a new annotation starts with: the manual surgeme and force-state tracks.
/// The tracks a new annotation of a recording starts with: the manual surgeme track, the force-state
/// track when the recording has force channels (`Session::has_force`), and the free tiers.
pub fn new_annotation_tracks(has_force: bool) -> Vec<Track> {
    default_tracks()
        .into_iter()
        .filter(|t| {
            t.name == crate::annotate::SURGEME_TRACK
                || (t.name == crate::annotate::FORCE_TRACK && has_force)
                || t.kind == crate::annotate::TrackKind::Free
        })
        .collect()
}

pub fn default_tracks() -> Vec<Track> {
    vec![
        Track::new(SURGEME_TRACK, TrackKind::Surgeme, vocab::JIGSAWS),
        Track::new(FORCE_TRACK, TrackKind::ForceState, vocab::FORCE_STATES),
    ]
}

/// Options of [`Workspace::open`].
#[derive(Debug, Clone)]
pub struct OpenOptions<'a> {
    /// The session's content hash (stored in new files; compared with existing ones).
    pub session_hash: String,
    pub vocabularies: Option<&'a Vocabularies>,
    /// Tracks of a new annotation (default: [`default_tracks`]).
    pub new_tracks: Vec<Track>,
    /// Number of backups kept (default [`DEFAULT_BACKUPS`]; 0 keeps none).
    pub backups: usize,
}

impl Default for OpenOptions<'_> {
    fn default() -> Self {
        OpenOptions {
            session_hash: String::new(),
            vocabularies: None,
            new_tracks: default_tracks(),
            backups: DEFAULT_BACKUPS,
        }
    }
}

/// What [`Workspace::open`] found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recovery {
    /// Journal operations replayed on top of the saved file (edits made after the last save).
    pub recovered: usize,
    /// Whether the annotation file existed.
    pub existed: bool,
    pub warnings: Vec<Warning>,
}

/// Why an edit through the workspace failed.
#[derive(Debug, thiserror::Error)]
pub enum WorkspaceError {
    /// The edit was refused; nothing changed.
    #[error(transparent)]
    Edit(#[from] EditError),
    /// The edit was applied in memory but could not be journalled: save soon (saving resets the journal).
    #[error("the edit is applied but not safe on disk yet ({0}); save to make it safe")]
    Journal(#[from] JournalError),
}

/// An annotation being edited: the annotation, its undo history, and its file with journal and backups.
/// `Send`, so it can move to another thread; a save can also run elsewhere via [`Workspace::save_job`].
#[derive(Debug)]
pub struct Workspace {
    path: PathBuf,
    annotation: Annotation,
    history: History,
    journal: Journal,
    /// False after a failed append: later entries would be replayed on the wrong state, so journalling stops
    /// until the next save.
    journal_ok: bool,
    /// Generation of the file on disk (0: none yet).
    generation: u64,
    /// Generation handed to the newest save job.
    allocated_generation: u64,
    /// Last journal sequence number the file on disk contains.
    saved_seq: u64,
    /// Last sequence number recorded.
    seq: u64,
    backups: usize,
    lock: Option<File>,
}

/// A save to run on any thread: [`SaveJob::run`], then [`Workspace::finish_save`] with the result.
/// Run jobs in the order they were made (one saver thread), or an older snapshot could overwrite a newer one.
#[derive(Debug, Clone)]
pub struct SaveJob {
    pub path: PathBuf,
    pub annotation: Annotation,
    pub generation: u64,
    pub journal_seq: u64,
    pub backups: usize,
}

/// A finished save.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Saved {
    pub generation: u64,
    pub journal_seq: u64,
}

impl SaveJob {
    /// Write the file (atomic, with backup rotation).
    pub fn run(&self) -> Result<Saved, StoreError> {
        save(
            &self.path,
            &self.annotation,
            self.generation,
            self.journal_seq,
            self.backups,
        )?;
        Ok(Saved {
            generation: self.generation,
            journal_seq: self.journal_seq,
        })
    }
}

/// Take the exclusive lock `<path>.lock`. The lock file is unlinked (while held) when the workspace closes, so
/// after locking we check that the path still names the locked file, and retry when it does not (another process
/// closed and unlinked it between our open and our flock).
fn take_lock(path: &Path) -> Result<Option<File>, StoreError> {
    let lp = lock_path(path);
    for _ in 0..100 {
        let f = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lp)
            .map_err(|source| StoreError::Io {
                what: "create lock file",
                path: lp.clone(),
                source,
            })?;
        #[cfg(unix)]
        {
            use std::os::fd::AsRawFd;
            use std::os::unix::fs::MetadataExt;
            // SAFETY: flock on a valid, owned descriptor; the lock is released when the file is closed.
            let r = unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
            if r != 0 {
                return Err(StoreError::Locked {
                    path: path.to_path_buf(),
                    lock: lp,
                });
            }
            let same = match (f.metadata(), std::fs::metadata(&lp)) {
                (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
                _ => false,
            };
            if !same {
                continue;
            }
        }
        return Ok(Some(f));
    }
    Err(StoreError::Locked {
        path: path.to_path_buf(),
        lock: lp,
    })
}

impl Workspace {
    /// Open (or start) the annotation of `annotator` on the session at `session_path`, replaying the journal
    /// left by a crash. See [`Self::open_path`].
    pub fn open(
        session_path: &Path,
        annotator: &str,
        opts: &OpenOptions<'_>,
    ) -> Result<(Workspace, Recovery), StoreError> {
        check_annotator(annotator)?;
        let path = annotation_path(session_path, annotator);
        Self::open_path(&path, &session_id(session_path), annotator, opts)
    }

    /// Open the annotation file at `path` (created on the first save when missing). Takes an exclusive lock
    /// (`<path>.lock`), removes temp files an interrupted save left, loads the file, and replays the journal
    /// entries newer than the file. A journal that does not fit the file is renamed aside with a warning.
    pub fn open_path(
        path: &Path,
        session_id: &str,
        annotator: &str,
        opts: &OpenOptions<'_>,
    ) -> Result<(Workspace, Recovery), StoreError> {
        let lock = take_lock(path)?;
        remove_stale_temps(path);
        let jpath = journal_path(path);
        remove_stale_temps(&jpath);
        let existed = path.exists();
        let (mut annotation, generation, saved_seq, mut warnings) = if existed {
            let l = load(
                path,
                &LoadCheck {
                    session_hash: (!opts.session_hash.is_empty())
                        .then_some(opts.session_hash.as_str()),
                    vocabularies: opts.vocabularies,
                },
            )?;
            (l.annotation, l.generation, l.journal_seq, l.warnings)
        } else {
            let mut a = Annotation::new(session_id, opts.session_hash.clone(), annotator);
            a.tracks = opts.new_tracks.clone();
            (a, 0, 0, Vec::new())
        };

        let contents = journal::read(&jpath)?;
        let mut history = History::new();
        let mut replayed: Vec<JournalEntry> = Vec::new();
        let mut seq = saved_seq;
        let newer: Vec<&JournalEntry> = contents
            .entries
            .iter()
            .filter(|e| e.seq > saved_seq)
            .collect();
        let misfit = if let Some(e) = newer.iter().find(|e| e.base > generation) {
            Some(format!(
                "entry {} was recorded on top of file generation {} but the file on disk is generation {generation} \
                 (an older file was put back?)",
                e.seq, e.base
            ))
        } else if let Some(first) = newer.first().filter(|e| e.seq != saved_seq + 1) {
            Some(format!(
                "the file holds operations up to {saved_seq} but the journal continues at {}; operations in \
                 between are missing",
                first.seq
            ))
        } else {
            newer
                .windows(2)
                .find(|w| w[1].seq != w[0].seq + 1)
                .map(|w| format!("sequence jumps from {} to {}", w[0].seq, w[1].seq))
        };
        if let Some(reason) = misfit {
            let kept_as = set_aside(&jpath)?;
            warnings.push(Warning::JournalRejected {
                path: jpath.clone(),
                kept_as,
                reason,
            });
        } else {
            if let Some((line, reason)) = &contents.stopped_at {
                warnings.push(Warning::JournalTail {
                    path: jpath.clone(),
                    line: *line,
                    reason: reason.clone(),
                });
            }
            for e in newer {
                let ok = match &e.op {
                    JournalOp::Edit { edit } => {
                        history.apply(&mut annotation, edit.clone()).is_ok()
                    }
                    JournalOp::Undo => history.undo(&mut annotation).is_some(),
                    JournalOp::Redo => history.redo(&mut annotation).is_some(),
                };
                if !ok {
                    warnings.push(Warning::JournalTail {
                        path: jpath.clone(),
                        line: 0,
                        reason: format!("operation {} does not apply to the restored state", e.seq),
                    });
                    break;
                }
                seq = e.seq;
                replayed.push(e.clone());
            }
        }
        // Rewrite the journal to exactly what was replayed: drops a torn tail and entries already saved.
        let journal = Journal::create(&jpath, &replayed)?;
        let recovered = replayed.len();
        Ok((
            Workspace {
                path: path.to_path_buf(),
                annotation,
                history,
                journal,
                journal_ok: true,
                generation,
                allocated_generation: generation,
                saved_seq,
                seq,
                backups: opts.backups,
                lock,
            },
            Recovery {
                recovered,
                existed,
                warnings,
            },
        ))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn journal_path(&self) -> &Path {
        self.journal.path()
    }

    pub fn annotation(&self) -> &Annotation {
        &self.annotation
    }

    pub fn history(&self) -> &History {
        &self.history
    }

    /// Generation of the file on disk (0 before the first save).
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Sequence number of the last recorded operation.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Whether there are operations the saved file does not contain.
    pub fn is_dirty(&self) -> bool {
        self.seq > self.saved_seq
    }

    fn record(&mut self, op: JournalOp) -> Result<(), JournalError> {
        self.seq += 1;
        if !self.journal_ok {
            return Ok(());
        }
        let entry = JournalEntry {
            seq: self.seq,
            base: self.generation,
            op,
        };
        self.journal
            .append(&entry)
            .inspect_err(|_| self.journal_ok = false)
    }

    /// Apply an edit and journal it (fsynced before this returns).
    pub fn apply(&mut self, edit: Edit) -> Result<(), WorkspaceError> {
        self.history.apply(&mut self.annotation, edit.clone())?;
        self.record(JournalOp::Edit { edit })?;
        Ok(())
    }

    /// Undo the last edit and journal it; returns the undone edit, `None` when there was nothing to undo.
    pub fn undo(&mut self) -> Result<Option<Edit>, WorkspaceError> {
        let Some(e) = self.history.undo(&mut self.annotation).cloned() else {
            return Ok(None);
        };
        self.record(JournalOp::Undo)?;
        Ok(Some(e))
    }

    /// Redo the last undone edit and journal it.
    pub fn redo(&mut self) -> Result<Option<Edit>, WorkspaceError> {
        let Some(e) = self.history.redo(&mut self.annotation).cloned() else {
            return Ok(None);
        };
        self.record(JournalOp::Redo)?;
        Ok(Some(e))
    }

    /// A snapshot of the current state to save on another thread.
    /// The work log the next save writes (the TUI's count of active time, keys and edits; it is not
    /// an edit, so it is neither journalled nor undone).
    pub fn set_work(&mut self, work: crate::annotate::WorkLog) {
        self.annotation.work = work;
    }

    pub fn save_job(&mut self) -> SaveJob {
        self.allocated_generation += 1;
        SaveJob {
            path: self.path.clone(),
            annotation: self.annotation.clone(),
            generation: self.allocated_generation,
            journal_seq: self.seq,
            backups: self.backups,
        }
    }

    /// Take note of a finished save: drop the journal entries the file now holds.
    pub fn finish_save(&mut self, saved: Saved) -> Result<(), StoreError> {
        if saved.generation <= self.generation {
            return Ok(());
        }
        self.generation = saved.generation;
        self.saved_seq = saved.journal_seq;
        if !self.journal_ok {
            // Entries after the failed append were never written; the journal restarts empty after this save,
            // and operations recorded while the save ran are only in memory until the next save.
            self.journal = Journal::create(self.journal.path(), &[])?;
            self.journal_ok = self.saved_seq == self.seq;
            return Ok(());
        }
        self.journal.compact(saved.journal_seq)?;
        Ok(())
    }

    /// Save now on this thread (atomic write, backup rotation, journal compaction).
    pub fn save(&mut self) -> Result<Saved, StoreError> {
        let job = self.save_job();
        let saved = job.run()?;
        self.finish_save(saved)?;
        Ok(saved)
    }
}

impl Drop for Workspace {
    /// A clean close leaves only the annotation file: an empty journal and the lock file are removed (the lock
    /// file while still held, see [`take_lock`]). A journal with unsaved operations stays for the next open.
    fn drop(&mut self) {
        if self.journal_ok && self.journal.pending_len() == 0 && !self.is_dirty() {
            let _ = std::fs::remove_file(self.journal.path());
        }
        if self.lock.is_some() {
            let _ = std::fs::remove_file(lock_path(&self.path));
        }
    }
}

fn set_aside(jpath: &Path) -> Result<PathBuf, StoreError> {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let mut p = jpath.as_os_str().to_owned();
    p.push(format!(".rejected-{secs}"));
    let kept = PathBuf::from(p);
    std::fs::rename(jpath, &kept).map_err(|source| StoreError::Io {
        what: "set aside journal",
        path: jpath.to_path_buf(),
        source,
    })?;
    Ok(kept)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn workspace_is_send() {
        fn send<T: Send>() {}
        send::<Workspace>();
        send::<SaveJob>();
    }

    #[test]
    fn paths() {
        let p = annotation_path(Path::new("/d/Suturing_B001.mcap"), "jdoe");
        assert_eq!(p, Path::new("/d/Suturing_B001.jdoe.annotation.json"));
        assert_eq!(annotator_of(&p).as_deref(), Some("jdoe"));
        assert_eq!(
            journal_path(&p),
            Path::new("/d/Suturing_B001.jdoe.annotation.json.journal")
        );
        assert_eq!(
            annotation_path(Path::new("x.mcap"), "a b/c"),
            Path::new("./x.a_b_c.annotation.json")
        );
        assert!(check_annotator("a.b").is_err());
        assert!(check_annotator("ground_truth").is_ok());
    }

    #[test]
    fn json_layout_parses_back() {
        let mut a = Annotation::new("S", "h", "me");
        a.tracks = default_tracks();
        a.tracks[0]
            .segments
            .push(super::super::model::Segment::new(0, 5, "G1"));
        let t = to_json(&a, 3, 9);
        let l = parse(&t, Path::new("x"), &LoadCheck::default()).unwrap();
        assert_eq!(l.annotation, a);
        assert_eq!((l.generation, l.journal_seq), (3, 9));
        let empty = Annotation::new("S", "h", "me");
        let l = parse(
            &to_json(&empty, 0, 0),
            Path::new("x"),
            &LoadCheck::default(),
        )
        .unwrap();
        assert_eq!(l.annotation, empty);
        assert!(t.contains("\n        {\"start_ns\": 0, \"end_ns\": 5, \"label\": \"G1\"}\n"));
    }
}
