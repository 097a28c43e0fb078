//! ELAN annotation files (`.eaf`, EAF 3.0): export of an annotation and import of the tiers of any ELAN file.
//!
//! The mapping (also in `docs/annotation-format.md`, "ELAN"):
//!
//! * **Time.** ELAN times are whole milliseconds from the start of the media. surgemark's are ns on the session's
//!   clock, so ELAN time 0 is the session's first timestamp (its *origin*): `ms = round((ns − origin) / 10⁶)`,
//!   `ns = origin + ms · 10⁶`. Boundaries that are not on a whole millisecond are rounded to the nearest one.
//! * **Tiers ↔ tracks.** One tier per track, in track order, with the track's name as `TIER_ID` — except an
//!   automatic (read-only) track, whose tier name ends in `(auto)` (the name gets ` (auto)` appended when it does
//!   not already end so). On import a tier whose name ends in `(auto)` is an automatic track.
//! * **Kinds.** Each tier refers to a `LINGUISTIC_TYPE` named after the track kind and vocabulary
//!   (`surgeme/jigsaws`, `force_state/force_states`, `free`, `free/<vocabulary>`), which refers to a
//!   `CONTROLLED_VOCABULARY` of that vocabulary (the labels with their display names as descriptions). On import a
//!   tier's kind comes from such a linguistic type; failing that the tier names `surgemes` and `force_states` give
//!   the surgeme and force-state kinds, and every other tier is a free track. The vocabulary is the linguistic
//!   type's controlled vocabulary, else the kind's default (`jigsaws`, `force_states`, none for free tracks).
//!
//! Import refuses (with file, line, column, tier and times): malformed XML, a document that is not an ELAN
//! annotation document, unknown or unaligned time slots, annotations that do not end after they start, empty
//! labels, overlapping annotations within a tier, and times outside the session. Labels that are not in the
//! track's vocabulary are warnings naming tier, time and label (as loading an annotation file treats them).

use super::model::{FORCE_TRACK, SURGEME_TRACK, Segment, Track, TrackKind};
use super::vocab::{self, Vocabularies};
use std::collections::{BTreeMap, HashMap};
use std::fmt::{self, Write as _};
use std::path::{Path, PathBuf};

/// `FORMAT` and `VERSION` of the documents written.
pub const EAF_VERSION: &str = "3.0";
/// Tier names ending in this are automatic (read-only) tracks.
pub const AUTO_SUFFIX: &str = "(auto)";
/// Names of the `PROPERTY` elements surgemark writes into the header.
pub const PROP_SESSION_ID: &str = "surgemark.session_id";
pub const PROP_SESSION_HASH: &str = "surgemark.session_hash";
pub const PROP_ANNOTATOR: &str = "surgemark.annotator";
pub const PROP_ORIGIN_NS: &str = "surgemark.time_origin_ns";

const NS_PER_MS: i64 = 1_000_000;

/// A place in an `.eaf` file: 1-based line and column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pos {
    pub line: u32,
    pub column: u32,
}

impl fmt::Display for Pos {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.line, self.column)
    }
}

/// An annotation of a tier, as errors and warnings name it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Place {
    pub tier: String,
    pub annotation_id: String,
    pub pos: Pos,
    pub start_ms: i64,
    pub end_ms: i64,
    pub label: String,
}

impl fmt::Display for Place {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "tier {:?}, annotation {} {:?} [{}, {})",
            self.tier,
            self.annotation_id,
            self.label,
            fmt_ms(self.start_ms),
            fmt_ms(self.end_ms)
        )
    }
}

/// `61000 ms (61.000 s)`.
fn fmt_ms(ms: i64) -> String {
    format!("{ms} ms = {:.3} s", ms as f64 * 1e-3)
}

/// Errors of reading or writing `.eaf` files. Each names the file and, when there is one, the place.
#[derive(Debug, thiserror::Error)]
pub enum EafError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{pos}: not well-formed XML: {message}")]
    Xml {
        path: PathBuf,
        pos: Pos,
        message: String,
    },
    #[error("{path}:{pos}: {message}")]
    Invalid {
        path: PathBuf,
        pos: Pos,
        message: String,
    },
    #[error(
        "{path}:{}: {first} overlaps annotation {} {:?} [{}, {}) on line {} (annotations of one tier must not \
         overlap; fix one of them in ELAN)",
        second.pos, second.annotation_id, second.label, fmt_ms(second.start_ms), fmt_ms(second.end_ms),
        second.pos.line
    )]
    Overlap {
        path: PathBuf,
        first: Box<Place>,
        second: Box<Place>,
    },
    #[error(
        "{path}:{}: {place} lies outside the session, which runs from 0 ms to {} (0 = the session's first \
         timestamp); the file belongs to another recording or its times are shifted",
        place.pos, fmt_ms(*session_ms)
    )]
    OutsideSession {
        path: PathBuf,
        place: Box<Place>,
        session_ms: i64,
    },
    #[error(
        "{path}:{}: {place} does not end after it starts (surgemark segments need a positive duration)",
        place.pos
    )]
    EmptySpan { path: PathBuf, place: Box<Place> },
    #[error(
        "track {track:?}: segment {index} {label:?} starts at {start_ns} ns, {} before the session's first \
         timestamp; ELAN times cannot be negative",
        fmt_ms(origin_ns.saturating_sub(*start_ns) / NS_PER_MS)
    )]
    BeforeOrigin {
        track: String,
        index: usize,
        label: String,
        start_ns: i64,
        origin_ns: i64,
    },
    #[error(
        "track {track:?}: segment {index} {label:?} [{start_ns} ns, {end_ns} ns) is shorter than half a \
         millisecond and would vanish at ELAN's 1 ms resolution (lengthen or delete it)"
    )]
    SubMillisecond {
        track: String,
        index: usize,
        label: String,
        start_ns: i64,
        end_ns: i64,
    },
    #[error("track {track:?}: {what} {text:?} contains a control character that XML cannot hold")]
    NotXmlText {
        track: String,
        what: &'static str,
        text: String,
    },
}

/// Non-fatal findings of an import.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum EafWarning {
    /// A label that is not in the track's vocabulary (imported as it is).
    UnknownLabel {
        path: PathBuf,
        place: Place,
        vocabulary: String,
    },
    /// A tier uses a controlled vocabulary that surgemark does not define: its labels are not checked.
    UnknownVocabulary {
        path: PathBuf,
        tier: String,
        pos: Pos,
        vocabulary: String,
    },
    /// The file was exported from another recording (its `surgemark.session_hash` differs).
    OtherSession {
        path: PathBuf,
        exported_from: String,
        session: String,
    },
}

impl fmt::Display for EafWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EafWarning::UnknownLabel {
                path,
                place,
                vocabulary,
            } => write!(
                f,
                "{}:{}: {place}: label {:?} is not in vocabulary {vocabulary:?} (imported as it is)",
                path.display(),
                place.pos,
                place.label
            ),
            EafWarning::UnknownVocabulary {
                path,
                tier,
                pos,
                vocabulary,
            } => write!(
                f,
                "{}:{pos}: tier {tier:?} uses controlled vocabulary {vocabulary:?}, which surgemark does not define; \
                 its labels are not checked (add it to {})",
                path.display(),
                Vocabularies::user_path().map_or_else(
                    || "the user vocabulary file".into(),
                    |p| p.display().to_string()
                )
            ),
            EafWarning::OtherSession {
                path,
                exported_from,
                session,
            } => write!(
                f,
                "{}: exported from session content hash {} but this session's hash is {}: check that the times \
                 line up",
                path.display(),
                exported_from.get(..12).unwrap_or(exported_from),
                session.get(..12).unwrap_or(session)
            ),
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Export

/// A media file to name in the header (`MEDIA_DESCRIPTOR`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Media {
    /// Absolute path of the video.
    pub path: PathBuf,
    /// Path relative to the `.eaf` file (`./Suturing_B001.mp4`), when known.
    pub relative: Option<String>,
}

/// Video file extensions a session's linked video may have, with their MIME types.
pub const VIDEO_TYPES: [(&str, &str); 7] = [
    ("mp4", "video/mp4"),
    ("m4v", "video/mp4"),
    ("mov", "video/quicktime"),
    ("avi", "video/x-msvideo"),
    ("mkv", "video/x-matroska"),
    ("webm", "video/webm"),
    ("mpg", "video/mpeg"),
];

/// MIME type of a video by its extension (`video/*` for others).
pub fn mime_of(path: &Path) -> &'static str {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    VIDEO_TYPES
        .iter()
        .find(|(e, _)| *e == ext)
        .map_or("video/*", |(_, m)| m)
}

/// The video linked to a session: a file next to it named `<session stem>.<video extension>` or
/// `<session stem>_capture1.<video extension>` (the JIGSAWS video name), first found in [`VIDEO_TYPES`] order.
pub fn linked_video(session_path: &Path) -> Option<PathBuf> {
    let stem = session_path.file_stem()?.to_string_lossy().into_owned();
    let dir = match session_path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    for name in [stem.clone(), format!("{stem}_capture1")] {
        for (ext, _) in VIDEO_TYPES {
            for e in [ext.to_string(), ext.to_ascii_uppercase()] {
                let p = dir.join(format!("{name}.{e}"));
                if p.is_file() {
                    return Some(p);
                }
            }
        }
    }
    None
}

/// A `file://` URL of an absolute path, percent-encoding what URLs cannot hold.
pub fn file_url(path: &Path) -> String {
    let s = path.to_string_lossy();
    let mut out = String::from("file://");
    if !s.starts_with('/') {
        out.push('/');
    }
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || b"/-._~:".contains(&b) {
            out.push(b as char);
        } else {
            let _ = write!(out, "%{b:02X}");
        }
    }
    out
}

/// What an export needs besides the tracks.
#[derive(Debug, Clone)]
pub struct ExportOptions<'a> {
    /// ns of ELAN time 0: the session's first timestamp.
    pub origin_ns: i64,
    pub session_id: &'a str,
    pub session_hash: &'a str,
    pub annotator: &'a str,
    pub media: Option<&'a Media>,
    /// Vocabularies the controlled vocabularies are built from.
    pub vocabularies: &'a Vocabularies,
    /// `DATE` of the document (xsd:dateTime); [`now_utc`] when `None`.
    pub date: Option<&'a str>,
}

/// The current time as an xsd:dateTime in UTC (`2026-12-20T19:20:21Z`).
pub fn now_utc() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() as i64);
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// The tier name of a track.
pub fn tier_name(t: &Track) -> String {
    if t.read_only && !t.name.ends_with(AUTO_SUFFIX) {
        format!("{} {AUTO_SUFFIX}", t.name)
    } else {
        t.name.clone()
    }
}

fn kind_name(k: TrackKind) -> &'static str {
    match k {
        TrackKind::Surgeme => "surgeme",
        TrackKind::ForceState => "force_state",
        TrackKind::Free => "free",
    }
}

/// The linguistic type of a track: `surgeme/jigsaws`, `force_state/force_states`, `free`, `free/<vocabulary>`.
pub fn linguistic_type(t: &Track) -> String {
    if t.vocabulary.is_empty() {
        kind_name(t.kind).to_string()
    } else {
        format!("{}/{}", kind_name(t.kind), t.vocabulary)
    }
}

/// Escape text for an XML attribute or element; `None` when it holds a character XML 1.0 cannot represent.
fn esc(s: &str) -> Option<String> {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            '\n' => o.push_str("&#10;"),
            '\r' => o.push_str("&#13;"),
            '\t' => o.push_str("&#9;"),
            c if (c as u32) < 0x20 || c == '\u{FFFE}' || c == '\u{FFFF}' => return None,
            c => o.push(c),
        }
    }
    Some(o)
}

/// Escape text that is known to be printable (built by surgemark, or checked before).
fn esc_ok(s: &str) -> String {
    esc(s).unwrap_or_else(|| s.chars().filter(|c| !c.is_control()).collect())
}

/// ns on the session clock → ms from the origin, rounded to nearest (halves up). `None` before the origin.
fn to_ms(ns: i64, origin_ns: i64) -> Option<i64> {
    let d = i128::from(ns) - i128::from(origin_ns);
    if d < 0 {
        return None;
    }
    i64::try_from((d + i128::from(NS_PER_MS / 2)) / i128::from(NS_PER_MS)).ok()
}

/// The `.eaf` text of `tracks`.
pub fn to_eaf(tracks: &[Track], opts: &ExportOptions<'_>) -> Result<String, EafError> {
    // Check and convert first, so nothing is written for a track that cannot be.
    let mut ms: Vec<Vec<(i64, i64)>> = Vec::with_capacity(tracks.len());
    for t in tracks {
        let bad = |what, text: &str| EafError::NotXmlText {
            track: t.name.clone(),
            what,
            text: text.to_string(),
        };
        if esc(&t.name).is_none() {
            return Err(bad("the track name", &t.name));
        }
        let mut v = Vec::with_capacity(t.segments.len());
        for (index, s) in t.segments.iter().enumerate() {
            if esc(&s.label).is_none() {
                return Err(bad("the label", &s.label));
            }
            let (Some(a), Some(b)) = (
                to_ms(s.start_ns, opts.origin_ns),
                to_ms(s.end_ns, opts.origin_ns),
            ) else {
                return Err(EafError::BeforeOrigin {
                    track: t.name.clone(),
                    index,
                    label: s.label.clone(),
                    start_ns: s.start_ns,
                    origin_ns: opts.origin_ns,
                });
            };
            if b <= a {
                return Err(EafError::SubMillisecond {
                    track: t.name.clone(),
                    index,
                    label: s.label.clone(),
                    start_ns: s.start_ns,
                    end_ns: s.end_ns,
                });
            }
            v.push((a, b));
        }
        ms.push(v);
    }

    // Time slots: two per annotation, numbered in time order (ties in document order).
    let mut slots: Vec<(i64, usize, usize, usize)> = Vec::new(); // (ms, track, segment, 0 start / 1 end)
    for (ti, v) in ms.iter().enumerate() {
        for (si, &(a, b)) in v.iter().enumerate() {
            slots.push((a, ti, si, 0));
            slots.push((b, ti, si, 1));
        }
    }
    slots.sort();
    let mut slot_id: HashMap<(usize, usize, usize), usize> = HashMap::with_capacity(slots.len());
    for (i, &(_, ti, si, which)) in slots.iter().enumerate() {
        slot_id.insert((ti, si, which), i + 1);
    }
    let n_annotations: usize = ms.iter().map(Vec::len).sum();

    let mut o = String::with_capacity(1024 + 200 * n_annotations);
    let date = opts.date.map_or_else(now_utc, str::to_string);
    o.push_str("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    let _ = writeln!(
        o,
        "<ANNOTATION_DOCUMENT AUTHOR=\"{}\" DATE=\"{}\" FORMAT=\"{EAF_VERSION}\" VERSION=\"{EAF_VERSION}\" \
         xmlns:xsi=\"http://www.w3.org/2001/XMLSchema-instance\" \
         xsi:noNamespaceSchemaLocation=\"http://www.mpi.nl/tools/elan/EAFv3.0.xsd\">",
        esc_ok(opts.annotator),
        esc_ok(&date)
    );
    o.push_str("    <HEADER MEDIA_FILE=\"\" TIME_UNITS=\"milliseconds\">\n");
    if let Some(m) = opts.media {
        let _ = write!(
            o,
            "        <MEDIA_DESCRIPTOR MEDIA_URL=\"{}\" MIME_TYPE=\"{}\"",
            esc_ok(&file_url(&m.path)),
            mime_of(&m.path)
        );
        if let Some(r) = &m.relative {
            let _ = write!(o, " RELATIVE_MEDIA_URL=\"{}\"", esc_ok(r));
        }
        o.push_str("/>\n");
    }
    for (k, v) in [
        (PROP_SESSION_ID, opts.session_id.to_string()),
        (PROP_SESSION_HASH, opts.session_hash.to_string()),
        (PROP_ANNOTATOR, opts.annotator.to_string()),
        (PROP_ORIGIN_NS, opts.origin_ns.to_string()),
        ("lastUsedAnnotationId", n_annotations.to_string()),
    ] {
        let _ = writeln!(
            o,
            "        <PROPERTY NAME=\"{k}\">{}</PROPERTY>",
            esc_ok(&v)
        );
    }
    o.push_str("    </HEADER>\n");
    if slots.is_empty() {
        o.push_str("    <TIME_ORDER/>\n");
    } else {
        o.push_str("    <TIME_ORDER>\n");
        for (i, &(t, ..)) in slots.iter().enumerate() {
            let _ = writeln!(
                o,
                "        <TIME_SLOT TIME_SLOT_ID=\"ts{}\" TIME_VALUE=\"{t}\"/>",
                i + 1
            );
        }
        o.push_str("    </TIME_ORDER>\n");
    }

    let mut aid = 0usize;
    for (ti, t) in tracks.iter().enumerate() {
        let annotator = if t.read_only {
            "surgemark (automatic)"
        } else {
            opts.annotator
        };
        let vocab = opts.vocabularies.vocabulary(&t.vocabulary);
        let _ = write!(
            o,
            "    <TIER ANNOTATOR=\"{}\" LINGUISTIC_TYPE_REF=\"{}\" TIER_ID=\"{}\"",
            esc_ok(annotator),
            esc_ok(&linguistic_type(t)),
            esc_ok(&tier_name(t))
        );
        if t.segments.is_empty() {
            o.push_str("/>\n");
            continue;
        }
        o.push_str(">\n");
        for (si, s) in t.segments.iter().enumerate() {
            aid += 1;
            let cve = vocab
                .and_then(|v| v.index_of(&s.label))
                .map(|_| format!(" CVE_REF=\"{}\"", cve_id(&t.vocabulary, &s.label)))
                .unwrap_or_default();
            let _ = write!(
                o,
                "        <ANNOTATION>\n            <ALIGNABLE_ANNOTATION ANNOTATION_ID=\"a{aid}\"{cve} \
                 TIME_SLOT_REF1=\"ts{}\" TIME_SLOT_REF2=\"ts{}\">\n                <ANNOTATION_VALUE>{}\
                 </ANNOTATION_VALUE>\n            </ALIGNABLE_ANNOTATION>\n        </ANNOTATION>\n",
                slot_id[&(ti, si, 0)],
                slot_id[&(ti, si, 1)],
                esc_ok(&s.label)
            );
        }
        o.push_str("    </TIER>\n");
    }

    // Linguistic types, and the vocabularies they refer to, in order of first use.
    let mut types: Vec<(String, &str)> = Vec::new(); // (linguistic type, controlled vocabulary)
    for t in tracks {
        let lt = linguistic_type(t);
        if !types.iter().any(|(n, _)| *n == lt) {
            types.push((lt, t.vocabulary.as_str()));
        }
    }
    if !types.iter().any(|(n, _)| n == "free") {
        // A type for tiers added in ELAN.
        types.push(("free".to_string(), ""));
    }
    let mut cvs: Vec<&str> = Vec::new();
    for (lt, cv) in &types {
        let _ = write!(
            o,
            "    <LINGUISTIC_TYPE GRAPHIC_REFERENCES=\"false\" LINGUISTIC_TYPE_ID=\"{}\" TIME_ALIGNABLE=\"true\"",
            esc_ok(lt)
        );
        if !cv.is_empty() {
            let _ = write!(o, " CONTROLLED_VOCABULARY_REF=\"{}\"", esc_ok(cv));
            if !cvs.contains(cv) {
                cvs.push(cv);
            }
        }
        o.push_str("/>\n");
    }
    o.push_str(
        "    <LANGUAGE LANG_DEF=\"http://cdb.iso.org/lg/CDB-00138502-001\" LANG_ID=\"eng\" \
         LANG_LABEL=\"English (eng)\"/>\n",
    );
    for cv in cvs {
        let _ = writeln!(o, "    <CONTROLLED_VOCABULARY CV_ID=\"{}\">", esc_ok(cv));
        // Labels: the vocabulary's, else (a vocabulary surgemark does not define) the labels the tracks use.
        let mut labels: Vec<(String, String)> = Vec::new();
        let description = match opts.vocabularies.vocabulary(cv) {
            Some(v) => {
                labels.extend(v.labels.iter().map(|l| (l.name.clone(), l.display.clone())));
                format!("{} ({})", v.display, v.source)
            }
            None => {
                for t in tracks.iter().filter(|t| t.vocabulary == cv) {
                    for s in &t.segments {
                        if !labels.iter().any(|(n, _)| *n == s.label) {
                            labels.push((s.label.clone(), String::new()));
                        }
                    }
                }
                format!("labels used in surgemark vocabulary {cv:?}")
            }
        };
        let _ = writeln!(
            o,
            "        <DESCRIPTION LANG_REF=\"eng\">{}</DESCRIPTION>",
            esc_ok(&description)
        );
        for (name, display) in labels {
            let _ = write!(
                o,
                "        <CV_ENTRY_ML CVE_ID=\"{}\">\n            <CVE_VALUE",
                esc_ok(&cve_id(cv, &name))
            );
            if !display.is_empty() {
                let _ = write!(o, " DESCRIPTION=\"{}\"", esc_ok(&display));
            }
            let _ = write!(
                o,
                " LANG_REF=\"eng\">{}</CVE_VALUE>\n        </CV_ENTRY_ML>\n",
                esc_ok(&name)
            );
        }
        o.push_str("    </CONTROLLED_VOCABULARY>\n");
    }
    o.push_str("</ANNOTATION_DOCUMENT>\n");
    Ok(o)
}

/// `CVE_ID` of a label: `<vocabulary>-<label>` with characters other than letters, digits, `-`, `_` and `.`
/// replaced by `_` (an XML ID must be a name).
fn cve_id(vocabulary: &str, label: &str) -> String {
    let raw = format!("cve-{vocabulary}-{label}");
    raw.chars()
        .map(|c| {
            if c.is_alphanumeric() || c == '-' || c == '_' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------------------------
// Import

/// The session an import goes into.
#[derive(Debug, Clone, Copy)]
pub struct ImportOptions<'a> {
    /// ns of ELAN time 0: the session's first timestamp.
    pub origin_ns: i64,
    /// End of the session in ns (its last timestamp plus one sample interval); later times are refused.
    pub end_ns: i64,
    /// The session's content hash, compared with the file's `surgemark.session_hash` when it has one.
    pub session_hash: Option<&'a str>,
    /// Labels are checked against these.
    pub vocabularies: Option<&'a Vocabularies>,
}

/// An imported `.eaf` file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Imported {
    /// One track per tier, in document order.
    pub tracks: Vec<Track>,
    /// `MEDIA_URL`s of the header's media descriptors.
    pub media: Vec<String>,
    /// The header's `PROPERTY` elements (name, text).
    pub properties: Vec<(String, String)>,
    pub warnings: Vec<EafWarning>,
}

/// Read and import an `.eaf` file.
pub fn read(path: &Path, opts: &ImportOptions<'_>) -> Result<Imported, EafError> {
    let bytes = std::fs::read(path).map_err(|source| EafError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let text = match String::from_utf8(bytes) {
        Ok(t) => t,
        Err(e) => {
            let valid = &e.as_bytes()[..e.utf8_error().valid_up_to()];
            let line = valid.iter().filter(|&&b| b == b'\n').count() + 1;
            let column = valid.iter().rev().take_while(|&&b| b != b'\n').count() + 1;
            return Err(EafError::Xml {
                path: path.to_path_buf(),
                pos: Pos {
                    line: line as u32,
                    column: column as u32,
                },
                message: "not UTF-8 text (ELAN writes UTF-8)".into(),
            });
        }
    };
    parse(&text, path, opts)
}

/// Line and column of byte `offset` of `text`.
fn pos_at(text: &str, offset: usize) -> Pos {
    let mut offset = offset.min(text.len());
    while !text.is_char_boundary(offset) {
        offset -= 1;
    }
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    Pos {
        line: line as u32,
        column: column as u32,
    }
}

/// Line and column just after the last character of `text`.
fn end_pos(text: &str) -> Pos {
    pos_at(text, text.len())
}

/// The child elements of `n` named `name`.
fn children<'a, 'i>(n: roxmltree::Node<'a, 'i>, name: &str) -> Vec<roxmltree::Node<'a, 'i>> {
    n.children()
        .filter(|c| c.is_element() && c.tag_name().name() == name)
        .collect()
}

struct Raw<'a> {
    id: String,
    pos: Pos,
    span: Result<(i64, i64), String>,
    label: String,
    node: roxmltree::Node<'a, 'a>,
}

/// Import `.eaf` text; `path` names it in errors and warnings.
pub fn parse(text: &str, path: &Path, opts: &ImportOptions<'_>) -> Result<Imported, EafError> {
    // ELAN files have no DTD; refusing one also refuses entity-expansion bombs.
    let doc = roxmltree::Document::parse_with_options(text, roxmltree::ParsingOptions::default())
        .map_err(|e| {
        let (pos, message) = match e {
            // These carry no position: the place is the end of the file.
            roxmltree::Error::UnclosedRootNode | roxmltree::Error::UnexpectedEndOfStream => (
                end_pos(text),
                format!("{e} (the file ends here: is it truncated?)"),
            ),
            roxmltree::Error::DtdDetected => (
                pos_at(text, text.find("<!DOCTYPE").unwrap_or(0)),
                format!("{e} (ELAN files have no DTD; surgemark does not read one)"),
            ),
            _ => {
                let p = e.pos();
                (
                    Pos {
                        line: p.row,
                        column: p.col,
                    },
                    e.to_string(),
                )
            }
        };
        EafError::Xml {
            path: path.to_path_buf(),
            pos,
            message,
        }
    })?;
    let pos_of = |n: roxmltree::Node<'_, '_>| {
        let p = doc.text_pos_at(n.range().start);
        Pos {
            line: p.row,
            column: p.col,
        }
    };
    let invalid = |n: roxmltree::Node<'_, '_>, message: String| EafError::Invalid {
        path: path.to_path_buf(),
        pos: pos_of(n),
        message,
    };
    let root = doc.root_element();
    if root.tag_name().name() != "ANNOTATION_DOCUMENT" {
        return Err(invalid(
            root,
            format!(
                "not an ELAN annotation document: the root element is <{}>, expected <ANNOTATION_DOCUMENT>",
                root.tag_name().name()
            ),
        ));
    }
    let attr = |n: roxmltree::Node<'_, '_>, a: &str| -> Result<String, EafError> {
        n.attribute(a)
            .map(str::to_string)
            .ok_or_else(|| invalid(n, format!("<{}> has no {a} attribute", n.tag_name().name())))
    };

    let mut media = Vec::new();
    let mut properties = Vec::new();
    for h in children(root, "HEADER") {
        if let Some(u) = h.attribute("TIME_UNITS")
            && u != "milliseconds"
        {
            return Err(invalid(
                h,
                format!(
                    "TIME_UNITS is {u:?}; surgemark reads files in milliseconds (as ELAN writes them)"
                ),
            ));
        }
        for m in children(h, "MEDIA_DESCRIPTOR") {
            if let Some(u) = m.attribute("MEDIA_URL") {
                media.push(u.to_string());
            }
        }
        for p in children(h, "PROPERTY") {
            properties.push((
                p.attribute("NAME").unwrap_or_default().to_string(),
                p.text().unwrap_or_default().to_string(),
            ));
        }
    }

    // Time slots.
    let mut slots: HashMap<String, Option<i64>> = HashMap::new();
    let mut slot_node: HashMap<String, roxmltree::Node<'_, '_>> = HashMap::new();
    for to in children(root, "TIME_ORDER") {
        for s in children(to, "TIME_SLOT") {
            let id = attr(s, "TIME_SLOT_ID")?;
            let value = match s.attribute("TIME_VALUE") {
                None => None,
                Some(v) => Some(v.trim().parse::<i64>().map_err(|_| {
                    invalid(
                        s,
                        format!(
                            "time slot {id}: TIME_VALUE {v:?} is not a whole number of milliseconds"
                        ),
                    )
                })?),
            };
            if slots.insert(id.clone(), value).is_some() {
                return Err(invalid(s, format!("time slot {id} is defined twice")));
            }
            slot_node.insert(id, s);
        }
    }

    // Linguistic types → (kind, controlled vocabulary).
    let mut types: HashMap<String, (Option<TrackKind>, Option<String>)> = HashMap::new();
    for lt in children(root, "LINGUISTIC_TYPE") {
        let id = attr(lt, "LINGUISTIC_TYPE_ID")?;
        let kind = match id.split('/').next().unwrap_or_default() {
            "surgeme" => Some(TrackKind::Surgeme),
            "force_state" => Some(TrackKind::ForceState),
            "free" => Some(TrackKind::Free),
            _ => None,
        };
        let cv = lt
            .attribute("CONTROLLED_VOCABULARY_REF")
            .filter(|c| !c.is_empty())
            .map(str::to_string);
        types.insert(id, (kind, cv));
    }

    // Every annotation by id (for REF_ANNOTATION), with its times where it has them.
    let tiers = children(root, "TIER");
    let mut by_id: HashMap<String, roxmltree::Node<'_, '_>> = HashMap::new();
    for t in &tiers {
        for a in children(*t, "ANNOTATION") {
            for inner in a.children().filter(roxmltree::Node::is_element) {
                if let Some(id) = inner.attribute("ANNOTATION_ID") {
                    by_id.insert(id.to_string(), inner);
                }
            }
        }
    }
    let slot_ms = |n: roxmltree::Node<'_, '_>, a: &str| -> Result<i64, String> {
        let id = n
            .attribute(a)
            .ok_or_else(|| format!("has no {a} attribute"))?;
        match slots.get(id) {
            None => Err(format!(
                "refers to time slot {id:?}, which TIME_ORDER does not define"
            )),
            Some(None) => Err(format!(
                "refers to time slot {id:?}, which has no time value (an unaligned slot): align the \
                 annotation in ELAN first"
            )),
            Some(Some(v)) => Ok(*v),
        }
    };
    // Times of an annotation: its own slots, or (REF_ANNOTATION) those of the annotation it refers to.
    let span_of = |n: roxmltree::Node<'_, '_>| -> Result<(i64, i64), String> {
        let mut cur = n;
        for _ in 0..64 {
            match cur.tag_name().name() {
                "ALIGNABLE_ANNOTATION" => {
                    return Ok((
                        slot_ms(cur, "TIME_SLOT_REF1")?,
                        slot_ms(cur, "TIME_SLOT_REF2")?,
                    ));
                }
                "REF_ANNOTATION" => {
                    let r = cur
                        .attribute("ANNOTATION_REF")
                        .ok_or_else(|| "has no ANNOTATION_REF attribute".to_string())?;
                    cur = *by_id.get(r).ok_or_else(|| {
                        format!("refers to annotation {r:?}, which the file does not define")
                    })?;
                }
                other => return Err(format!("is a <{other}>, not an annotation")),
            }
        }
        Err("is part of a chain of references more than 64 long (or a cycle)".into())
    };

    let session_ms = {
        let d = i128::from(opts.end_ns) - i128::from(opts.origin_ns);
        i64::try_from((d.max(0) + i128::from(NS_PER_MS) - 1) / i128::from(NS_PER_MS))
            .unwrap_or(i64::MAX)
    };

    let mut warnings = Vec::new();
    if let (Some(h), Some((_, from))) = (
        opts.session_hash,
        properties.iter().find(|(k, _)| k == PROP_SESSION_HASH),
    ) && !from.is_empty()
        && !h.is_empty()
        && from != h
    {
        warnings.push(EafWarning::OtherSession {
            path: path.to_path_buf(),
            exported_from: from.clone(),
            session: h.to_string(),
        });
    }

    let mut tracks: Vec<Track> = Vec::new();
    let mut seen: BTreeMap<String, Pos> = BTreeMap::new();
    for tier in tiers {
        let name = attr(tier, "TIER_ID")?;
        let tpos = pos_of(tier);
        if name.trim().is_empty() {
            return Err(invalid(tier, "a tier has an empty TIER_ID".into()));
        }
        if let Some(first) = seen.insert(name.clone(), tpos) {
            return Err(invalid(
                tier,
                format!(
                    "two tiers are named {name:?} (the first on line {}); rename one",
                    first.line
                ),
            ));
        }
        let (lt_kind, lt_cv) = tier
            .attribute("LINGUISTIC_TYPE_REF")
            .and_then(|lt| types.get(lt))
            .cloned()
            .unwrap_or((None, None));
        let kind = lt_kind.unwrap_or(match name.as_str() {
            SURGEME_TRACK => TrackKind::Surgeme,
            FORCE_TRACK => TrackKind::ForceState,
            _ => TrackKind::Free,
        });
        let vocabulary = lt_cv.unwrap_or_else(|| {
            match kind {
                TrackKind::Surgeme => vocab::JIGSAWS,
                TrackKind::ForceState => vocab::FORCE_STATES,
                TrackKind::Free => "",
            }
            .to_string()
        });
        let mut track = Track::new(name.clone(), kind, vocabulary.clone());
        track.read_only = name.ends_with(AUTO_SUFFIX);

        let mut raws: Vec<Raw<'_>> = Vec::new();
        for a in children(tier, "ANNOTATION") {
            for inner in a.children().filter(roxmltree::Node::is_element) {
                let label = inner
                    .children()
                    .find(|c| c.is_element() && c.tag_name().name() == "ANNOTATION_VALUE")
                    .and_then(|v| v.text())
                    .unwrap_or_default()
                    .trim()
                    .to_string();
                raws.push(Raw {
                    id: inner.attribute("ANNOTATION_ID").unwrap_or("?").to_string(),
                    pos: pos_of(inner),
                    span: span_of(inner),
                    label,
                    node: inner,
                });
            }
        }
        let mut placed: Vec<Place> = Vec::with_capacity(raws.len());
        for r in raws {
            let (start_ms, end_ms) = r
                .span
                .map_err(|m| invalid(r.node, format!("tier {name:?}: annotation {} {m}", r.id)))?;
            let place = Place {
                tier: name.clone(),
                annotation_id: r.id,
                pos: r.pos,
                start_ms,
                end_ms,
                label: r.label,
            };
            if place.label.is_empty() {
                return Err(invalid(
                    r.node,
                    format!(
                        "{place} has an empty label (surgemark segments need one; fill it in or delete it)"
                    ),
                ));
            }
            if end_ms <= start_ms {
                return Err(EafError::EmptySpan {
                    path: path.to_path_buf(),
                    place: Box::new(place),
                });
            }
            if start_ms < 0 || end_ms > session_ms {
                return Err(EafError::OutsideSession {
                    path: path.to_path_buf(),
                    place: Box::new(place),
                    session_ms,
                });
            }
            placed.push(place);
        }
        placed.sort_by_key(|p| (p.start_ms, p.end_ms));
        if let Some(w) = placed.windows(2).find(|w| w[0].end_ms > w[1].start_ms) {
            // Name them in file order.
            let (first, second) = if w[0].pos.line <= w[1].pos.line {
                (w[0].clone(), w[1].clone())
            } else {
                (w[1].clone(), w[0].clone())
            };
            return Err(EafError::Overlap {
                path: path.to_path_buf(),
                first: Box::new(first),
                second: Box::new(second),
            });
        }
        // Labels against the vocabulary.
        if let Some(vs) = opts.vocabularies
            && !vocabulary.is_empty()
        {
            match vs.vocabulary(&vocabulary) {
                Some(v) => {
                    for p in placed.iter().filter(|p| !v.contains(&p.label)) {
                        warnings.push(EafWarning::UnknownLabel {
                            path: path.to_path_buf(),
                            place: p.clone(),
                            vocabulary: vocabulary.clone(),
                        });
                    }
                }
                None => warnings.push(EafWarning::UnknownVocabulary {
                    path: path.to_path_buf(),
                    tier: name.clone(),
                    pos: tpos,
                    vocabulary: vocabulary.clone(),
                }),
            }
        }
        track.segments = placed
            .into_iter()
            .map(|p| {
                Segment::new(
                    opts.origin_ns
                        .saturating_add(p.start_ms.saturating_mul(NS_PER_MS)),
                    opts.origin_ns
                        .saturating_add(p.end_ms.saturating_mul(NS_PER_MS)),
                    p.label,
                )
            })
            .collect();
        tracks.push(track);
    }
    Ok(Imported {
        tracks,
        media,
        properties,
        warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates_and_urls() {
        let d = now_utc();
        assert_eq!(d.len(), 20, "{d}");
        assert!(d.starts_with("20") && d.ends_with('Z'));
        assert_eq!(
            file_url(Path::new("/data/my trial#1.mp4")),
            "file:///data/my%20trial%231.mp4"
        );
        assert_eq!(to_ms(1_500_000, 1_000_000), Some(1));
        assert_eq!(to_ms(1_499_999, 1_000_000), Some(0));
        assert_eq!(to_ms(999_999, 1_000_000), None);
        assert_eq!(
            esc("a<b&\"c\"\n"),
            Some("a&lt;b&amp;&quot;c&quot;&#10;".into())
        );
        assert_eq!(esc("bell\u{7}"), None);
    }
}
