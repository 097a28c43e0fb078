//! Annotations inside MCAP files: the layout `surgemark export mcap` adds to a copy of a recording, and how
//! `load_session` reads it back (`docs/annotation-format.md`, "Annotations inside MCAP").
//!
//! For the annotation of annotator `A` on session `S` the file holds:
//! - an attachment `S.A.annotation.json` (media type `application/json`): the annotation file's exact bytes. It
//!   is authoritative when the file is read back.
//! - per track, a channel on topic `/surgemark/annotation/A/<track>` (message encoding `json`, schema
//!   [`SCHEMA_NAME`] in `jsonschema`) with one message per segment, logged at the segment's start:
//!   `{"start": s, "end": s, "start_ns": ns, "end_ns": ns, "label": …, "track": …, "annotator": …}`. The channel
//!   metadata carries the track's kind, vocabulary and read-only flag, so the tracks can be rebuilt from the
//!   topics alone (a file whose attachment was stripped or is unreadable).
//! - a metadata record `surgemark.annotation.A` naming the annotation and the recording it was copied from
//!   (`recording_hash`: SHA-256 of the file that was exported, which the annotation's `session_hash` names).
//!
//! Everything here is pure: building the records from an [`Annotation`] and rebuilding annotations from the
//! records a reader found. Reading and writing files is `session::mcap::annotated` and `session::load`.

use super::model::{Annotation, FORCE_TRACK, SURGEME_TRACK, Segment, Track, TrackKind};
use super::store::{self, LoadCheck};
use super::vocab;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Topics of annotation channels start with this; such channels are never data streams.
pub const TOPIC_PREFIX: &str = "/surgemark/annotation/";
/// Schema name of the annotation channels' JSON messages.
pub const SCHEMA_NAME: &str = "surgemark.AnnotationSegment";
/// Media type of the annotation attachment.
pub const MEDIA_TYPE: &str = "application/json";
/// Metadata records describing an embedded annotation are named this plus the annotator.
pub const METADATA_PREFIX: &str = "surgemark.annotation.";
/// Channel metadata keys of an annotation channel.
pub const KEY_ANNOTATOR: &str = "surgemark.annotator";
pub const KEY_TRACK: &str = "surgemark.track";
pub const KEY_KIND: &str = "surgemark.kind";
pub const KEY_VOCABULARY: &str = "surgemark.vocabulary";
pub const KEY_READ_ONLY: &str = "surgemark.read_only";

/// The JSON Schema of one segment message.
pub const SCHEMA: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "surgemark.AnnotationSegment",
  "description": "One labelled segment [start, end) of a surgemark annotation track, logged at its start time",
  "type": "object",
  "properties": {
    "start": {"type": "number", "description": "segment start, seconds on the recording's clock"},
    "end": {"type": "number", "description": "segment end (exclusive), seconds on the recording's clock"},
    "start_ns": {"type": "integer", "description": "segment start, ns on the recording's clock (exact)"},
    "end_ns": {"type": "integer", "description": "segment end (exclusive), ns on the recording's clock (exact)"},
    "label": {"type": "string"},
    "track": {"type": "string"},
    "annotator": {"type": "string"}
  },
  "required": ["start_ns", "end_ns", "label", "track", "annotator"]
}
"#;

/// An annotation that cannot be written into MCAP.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EmbedError {
    #[error(
        "{path}: track {track:?}: segment {index} starts at {start_ns} ns, before time 0: MCAP log times \
         cannot be negative"
    )]
    NegativeTime {
        path: PathBuf,
        track: String,
        index: usize,
        start_ns: i64,
    },
}

/// The topic of one track's channel.
pub fn topic(annotator: &str, track: &str) -> String {
    format!("{TOPIC_PREFIX}{annotator}/{track}")
}

/// Whether `topic` is an annotation channel's.
pub fn is_annotation_topic(topic: &str) -> bool {
    topic.starts_with(TOPIC_PREFIX)
}

/// Whether an attachment of this name holds an annotation file (`<session>.<annotator>.annotation.json`).
pub fn is_annotation_attachment(name: &str) -> bool {
    name.ends_with(store::SUFFIX)
}

/// The attachment name of an annotation: the name of its file next to the session.
pub fn attachment_name(a: &Annotation) -> String {
    format!("{}.{}{}", a.session_id, a.annotator, store::SUFFIX)
}

/// The metadata record name for `annotator`.
pub fn metadata_name(annotator: &str) -> String {
    format!("{METADATA_PREFIX}{annotator}")
}

fn kind_name(k: TrackKind) -> &'static str {
    match k {
        TrackKind::Surgeme => "surgeme",
        TrackKind::ForceState => "force_state",
        TrackKind::Free => "free",
    }
}

fn parse_kind(s: &str) -> Option<TrackKind> {
    match s {
        "surgeme" => Some(TrackKind::Surgeme),
        "force_state" => Some(TrackKind::ForceState),
        "free" => Some(TrackKind::Free),
        _ => None,
    }
}

/// One message of an annotation channel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlannedMessage {
    pub log_time: u64,
    pub sequence: u32,
    pub data: Vec<u8>,
}

/// One annotation channel to write: topic, channel metadata and its messages in time order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelPlan {
    pub topic: String,
    pub metadata: BTreeMap<String, String>,
    pub messages: Vec<PlannedMessage>,
}

#[derive(Serialize)]
struct SegmentOut<'a> {
    start: f64,
    end: f64,
    start_ns: i64,
    end_ns: i64,
    label: &'a str,
    track: &'a str,
    annotator: &'a str,
}

/// The JSON message of one segment.
pub fn segment_message(annotator: &str, track: &str, s: &Segment) -> Vec<u8> {
    serde_json::to_vec(&SegmentOut {
        start: s.start_ns as f64 * 1e-9,
        end: s.end_ns as f64 * 1e-9,
        start_ns: s.start_ns,
        end_ns: s.end_ns,
        label: &s.label,
        track,
        annotator,
    })
    .expect("a struct of numbers and strings serializes")
}

/// The channels (one per track, in track order) that carry annotation `a`. `path` names the annotation file in
/// errors.
pub fn plan_channels(a: &Annotation, path: &Path) -> Result<Vec<ChannelPlan>, EmbedError> {
    let mut out = Vec::with_capacity(a.tracks.len());
    for t in &a.tracks {
        let mut metadata = BTreeMap::new();
        metadata.insert(KEY_ANNOTATOR.to_string(), a.annotator.clone());
        metadata.insert(KEY_TRACK.to_string(), t.name.clone());
        metadata.insert(KEY_KIND.to_string(), kind_name(t.kind).to_string());
        metadata.insert(KEY_VOCABULARY.to_string(), t.vocabulary.clone());
        metadata.insert(KEY_READ_ONLY.to_string(), t.read_only.to_string());
        let mut messages = Vec::with_capacity(t.segments.len());
        for (i, s) in t.segments.iter().enumerate() {
            let log_time = u64::try_from(s.start_ns).map_err(|_| EmbedError::NegativeTime {
                path: path.to_path_buf(),
                track: t.name.clone(),
                index: i,
                start_ns: s.start_ns,
            })?;
            messages.push(PlannedMessage {
                log_time,
                sequence: i as u32,
                data: segment_message(&a.annotator, &t.name, s),
            });
        }
        out.push(ChannelPlan {
            topic: topic(&a.annotator, &t.name),
            metadata,
            messages,
        });
    }
    Ok(out)
}

/// The metadata record describing annotation `a`, copied from the recording named `recording` whose content
/// hash is `recording_hash`.
pub fn metadata_record(
    a: &Annotation,
    recording: &str,
    recording_hash: &str,
) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("annotator".to_string(), a.annotator.clone());
    m.insert("session_id".to_string(), a.session_id.clone());
    m.insert("session_hash".to_string(), a.session_hash.clone());
    m.insert("recording".to_string(), recording.to_string());
    m.insert("recording_hash".to_string(), recording_hash.to_string());
    m.insert("attachment".to_string(), attachment_name(a));
    m.insert("tracks".to_string(), a.tracks.len().to_string());
    m.insert(
        "generator".to_string(),
        format!("surgemark {}", env!("CARGO_PKG_VERSION")),
    );
    m
}

/// An attachment a reader found whose name marks it as an annotation file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AttachmentBytes {
    pub name: String,
    pub media_type: String,
    pub data: Vec<u8>,
}

/// The messages of one annotation channel as a reader found them.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TopicMessages {
    pub topic: String,
    pub metadata: BTreeMap<String, String>,
    /// `(log_time, data)` in file order.
    pub messages: Vec<(u64, Vec<u8>)>,
}

/// Where an embedded annotation was read from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum EmbeddedSource {
    /// The attachment of this name (the annotation file's bytes).
    Attachment(String),
    /// Rebuilt from the annotation topics (no usable attachment).
    Topics,
}

/// An annotation found inside a session file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EmbeddedAnnotation {
    pub annotation: Annotation,
    pub source: EmbeddedSource,
    /// Content hash of the recording the file was exported from (its `surgemark.annotation.<annotator>`
    /// metadata), when the file says.
    pub recording_hash: Option<String>,
}

impl EmbeddedAnnotation {
    /// "attachment `S.jdoe.annotation.json`" or "topics /surgemark/annotation/jdoe/…", for messages.
    pub fn describe_source(&self) -> String {
        match &self.source {
            EmbeddedSource::Attachment(n) => format!("attachment {n}"),
            EmbeddedSource::Topics => {
                format!("topics {TOPIC_PREFIX}{}/…", self.annotation.annotator)
            }
        }
    }
}

#[derive(Deserialize)]
struct SegmentIn {
    start_ns: Option<i64>,
    end_ns: Option<i64>,
    start: Option<f64>,
    end: Option<f64>,
    label: Option<String>,
    track: Option<String>,
    annotator: Option<String>,
}

fn secs_to_ns(s: f64) -> Option<i64> {
    let ns = (s * 1e9).round();
    (ns.is_finite() && ns.abs() < 9.2e18).then_some(ns as i64)
}

/// A time as `ns (s)` for messages.
pub fn fmt_ns(ns: i64) -> String {
    format!("{ns} ns ({:.3} s)", ns as f64 * 1e-9)
}

/// Default kind and vocabulary of a track known only by name.
fn default_kind(track: &str) -> (TrackKind, &'static str) {
    if track == SURGEME_TRACK {
        (TrackKind::Surgeme, vocab::JIGSAWS)
    } else if track == FORCE_TRACK {
        (TrackKind::ForceState, vocab::FORCE_STATES)
    } else {
        (TrackKind::Free, "")
    }
}

/// Rebuild annotations (one per annotator, sorted by annotator) from annotation channels. Messages that cannot
/// be read, empty segments and segments overlapping an earlier one of their track are skipped with a warning
/// naming `file`, the topic and the log time.
pub fn annotations_from_topics(
    file: &Path,
    topics: &[TopicMessages],
    warnings: &mut Vec<String>,
) -> Vec<Annotation> {
    rebuild(file, topics)
        .into_values()
        .map(|(a, w)| {
            warnings.extend(w);
            a
        })
        .collect()
}

/// A track being rebuilt, the topic it came from.
type Rebuilt = Vec<(Track, String)>;

/// The track `track` of `annotator` in `acc`, added (kind, vocabulary and read-only flag from the channel
/// metadata of `tm` when it is the channel's own track) when new.
fn track_of<'a>(
    acc: &'a mut BTreeMap<String, (Rebuilt, Vec<String>)>,
    tm: &TopicMessages,
    channel_track: &str,
    annotator: &str,
    track: &str,
    file: &Path,
) -> &'a mut Track {
    let (tracks, warnings) = acc.entry(annotator.to_string()).or_default();
    let i = match tracks.iter().position(|(t, _)| t.name == track) {
        Some(i) => i,
        None => {
            let (mut kind, vocabulary) = default_kind(track);
            let mut vocabulary = vocabulary.to_string();
            let mut read_only = false;
            if track == channel_track {
                if let Some(k) = tm.metadata.get(KEY_KIND) {
                    match parse_kind(k) {
                        Some(k) => kind = k,
                        None => warnings.push(format!(
                            "{}: topic {}: channel metadata {KEY_KIND} = {k:?} is not surgeme, force_state or \
                             free; the track is read as {}",
                            file.display(),
                            tm.topic,
                            kind_name(kind)
                        )),
                    }
                }
                if let Some(v) = tm.metadata.get(KEY_VOCABULARY) {
                    vocabulary = v.clone();
                }
                read_only = tm.metadata.get(KEY_READ_ONLY).is_some_and(|v| v == "true");
            }
            let mut t = Track::new(track, kind, vocabulary);
            t.read_only = read_only;
            tracks.push((t, tm.topic.clone()));
            tracks.len() - 1
        }
    };
    &mut tracks[i].0
}

/// [`annotations_from_topics`] by annotator, each with the warnings about its messages.
fn rebuild(file: &Path, topics: &[TopicMessages]) -> BTreeMap<String, (Annotation, Vec<String>)> {
    let f = file.display();
    let mut acc: BTreeMap<String, (Rebuilt, Vec<String>)> = BTreeMap::new();
    for tm in topics {
        // The topic's own parts: /surgemark/annotation/<annotator>/<track>.
        let rest = tm.topic.strip_prefix(TOPIC_PREFIX).unwrap_or(&tm.topic);
        let (topic_annotator, topic_track) = rest.split_once('/').unwrap_or(("", rest));
        let channel_annotator = tm
            .metadata
            .get(KEY_ANNOTATOR)
            .map(String::as_str)
            .unwrap_or(topic_annotator);
        let channel_track = tm
            .metadata
            .get(KEY_TRACK)
            .map(String::as_str)
            .unwrap_or(topic_track);
        let warn = |acc: &mut BTreeMap<String, (Rebuilt, Vec<String>)>, msg: String| {
            acc.entry(channel_annotator.to_string())
                .or_default()
                .1
                .push(msg);
        };
        for (log_time, data) in &tm.messages {
            let at = format!("{f}: topic {}: message at log time {log_time} ns", tm.topic);
            let m: SegmentIn = match serde_json::from_slice(data) {
                Ok(m) => m,
                Err(e) => {
                    warn(
                        &mut acc,
                        format!("{at}: not a segment message ({e}); it was skipped"),
                    );
                    continue;
                }
            };
            let start = m
                .start_ns
                .or_else(|| m.start.and_then(secs_to_ns))
                .or_else(|| i64::try_from(*log_time).ok());
            let end = m.end_ns.or_else(|| m.end.and_then(secs_to_ns));
            let (Some(start), Some(end)) = (start, end) else {
                warn(
                    &mut acc,
                    format!("{at}: no end time (`end_ns` or `end`); it was skipped"),
                );
                continue;
            };
            let label = m.label.unwrap_or_default();
            if label.is_empty() {
                warn(&mut acc, format!("{at}: no label; it was skipped"));
                continue;
            }
            if start >= end {
                warn(
                    &mut acc,
                    format!(
                        "{at}: the segment ends at {} but starts at {} (a segment must end after it starts); it \
                         was skipped",
                        fmt_ns(end),
                        fmt_ns(start)
                    ),
                );
                continue;
            }
            let annotator = m.annotator.as_deref().unwrap_or(channel_annotator);
            let track = m.track.as_deref().unwrap_or(channel_track);
            if annotator.is_empty() || track.is_empty() {
                warn(
                    &mut acc,
                    format!(
                        "{at}: no annotator or track name (in the message, the channel metadata or the topic); \
                         it was skipped"
                    ),
                );
                continue;
            }
            track_of(&mut acc, tm, channel_track, annotator, track, file)
                .segments
                .push(Segment::new(start, end, label));
        }
        if !channel_annotator.is_empty() && !channel_track.is_empty() {
            // A track without segments is still a track.
            track_of(
                &mut acc,
                tm,
                channel_track,
                channel_annotator,
                channel_track,
                file,
            );
        }
    }
    let mut out = BTreeMap::new();
    for (annotator, (tracks, mut warnings)) in acc {
        if tracks.is_empty() {
            // Only unreadable messages: the warnings still belong to someone.
            out.insert(
                annotator.clone(),
                (Annotation::new("", "", annotator), warnings),
            );
            continue;
        }
        let mut a = Annotation::new("", "", annotator.clone());
        for (mut t, topic) in tracks {
            t.segments.sort_by(|x, y| {
                (x.start_ns, x.end_ns, &x.label).cmp(&(y.start_ns, y.end_ns, &y.label))
            });
            let mut kept: Vec<Segment> = Vec::with_capacity(t.segments.len());
            for s in t.segments {
                match kept.last() {
                    Some(p) if p.end_ns > s.start_ns => warnings.push(format!(
                        "{f}: topic {topic}: the segment {:?} at {}..{} overlaps {:?} at {}..{} (segments of one \
                         track must not overlap); the later one was skipped",
                        s.label,
                        fmt_ns(s.start_ns),
                        fmt_ns(s.end_ns),
                        p.label,
                        fmt_ns(p.start_ns),
                        fmt_ns(p.end_ns)
                    )),
                    _ => kept.push(s),
                }
            }
            t.segments = kept;
            a.tracks.push(t);
        }
        out.insert(annotator, (a, warnings));
    }
    out
}

/// The name under which an attachment's annotation is reported: `file[attachment name]`.
pub fn attachment_path(file: &Path, name: &str) -> PathBuf {
    let mut p = file.as_os_str().to_owned();
    p.push(format!("[attachment {name}]"));
    PathBuf::from(p)
}

/// The annotations embedded in `file`: each annotation attachment (authoritative), and for annotators without a
/// usable attachment the tracks rebuilt from their topics. Session id and hash of rebuilt annotations come from
/// the metadata record (else the file stem and nothing). Problems are warnings naming `file`: an attachment that
/// is not a valid annotation file, topics that disagree with their attachment, an annotation made for another
/// recording than the one the file was copied from, segments outside `span` (the session's first and end time).
pub fn embedded_annotations(
    file: &Path,
    attachments: &[AttachmentBytes],
    topics: &[TopicMessages],
    metadata: &BTreeMap<String, BTreeMap<String, String>>,
    span: Option<(i64, i64)>,
) -> (Vec<EmbeddedAnnotation>, Vec<String>) {
    let f = file.display();
    let mut warnings = Vec::new();
    let mut out: Vec<EmbeddedAnnotation> = Vec::new();
    let recording_hash = |annotator: &str| {
        metadata
            .get(&metadata_name(annotator))
            .and_then(|m| m.get("recording_hash"))
            .filter(|h| !h.is_empty())
            .cloned()
    };
    for att in attachments {
        let at = attachment_path(file, &att.name);
        let text = match std::str::from_utf8(&att.data) {
            Ok(t) => t,
            Err(e) => {
                warnings.push(format!(
                    "{}: not UTF-8 text ({e}); the attachment was ignored",
                    at.display()
                ));
                continue;
            }
        };
        match store::parse(text, &at, &LoadCheck::default()) {
            Ok(l) => {
                let a = l.annotation;
                if let Some(prev) = out.iter().find(|e| e.annotation.annotator == a.annotator) {
                    warnings.push(format!(
                        "{}: a second annotation of {:?} (the first is {}); it was ignored",
                        at.display(),
                        a.annotator,
                        prev.describe_source()
                    ));
                    continue;
                }
                out.push(EmbeddedAnnotation {
                    recording_hash: recording_hash(&a.annotator),
                    annotation: a,
                    source: EmbeddedSource::Attachment(att.name.clone()),
                });
            }
            Err(e) => warnings.push(format!("{e}; the attachment was ignored")),
        }
    }
    for (annotator, (mut a, topic_warnings)) in rebuild(file, topics) {
        if let Some(e) = out.iter().find(|e| e.annotation.annotator == annotator) {
            // The attachment is authoritative; the topics are a view of it for other tools.
            let same = e.annotation.tracks.len() == a.tracks.len()
                && e.annotation
                    .tracks
                    .iter()
                    .all(|t| a.track(&t.name).is_some_and(|u| u.segments == t.segments));
            if !same {
                warnings.push(format!(
                    "{f}: the topics {TOPIC_PREFIX}{annotator}/… disagree with {}; the attachment is used",
                    e.describe_source()
                ));
            }
            continue;
        }
        warnings.extend(topic_warnings);
        if a.tracks.is_empty() {
            continue;
        }
        let meta = metadata.get(&metadata_name(&annotator));
        let stem = file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        a.session_id = meta
            .and_then(|m| m.get("session_id"))
            .cloned()
            .unwrap_or(stem);
        a.session_hash = meta
            .and_then(|m| m.get("session_hash"))
            .cloned()
            .unwrap_or_default();
        out.push(EmbeddedAnnotation {
            recording_hash: recording_hash(&annotator),
            annotation: a,
            source: EmbeddedSource::Topics,
        });
    }
    for e in &out {
        let a = &e.annotation;
        let src = e.describe_source();
        if let Some(h) = &e.recording_hash
            && !a.session_hash.is_empty()
            && *h != a.session_hash
        {
            warnings.push(format!(
                "{f}: {src}: the annotation was made for session content hash {} but the file was copied from a \
                 recording with hash {}; check that the segments still line up",
                short(&a.session_hash),
                short(h)
            ));
        }
        if let Some((lo, hi)) = span {
            for t in &a.tracks {
                if let Some((i, s)) = first_outside(t, (lo, hi)) {
                    warnings.push(format!(
                        "{f}: {src}: track {:?}: segment {i} ({:?}, {}..{}) lies outside the session ({}..{})",
                        t.name,
                        s.label,
                        fmt_ns(s.start_ns),
                        fmt_ns(s.end_ns),
                        fmt_ns(lo),
                        fmt_ns(hi)
                    ));
                }
            }
        }
    }
    (out, warnings)
}

/// The first segment (index, segment) of `t` that does not lie within `span`.
pub fn first_outside(t: &Track, span: (i64, i64)) -> Option<(usize, &Segment)> {
    t.segments
        .iter()
        .enumerate()
        .find(|(_, s)| s.start_ns < span.0 || s.end_ns > span.1)
}

fn short(h: &str) -> &str {
    h.get(..12).unwrap_or(h)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn annotation() -> Annotation {
        let mut a = Annotation::new("S", "abc", "jdoe");
        let mut t = Track::new(SURGEME_TRACK, TrackKind::Surgeme, vocab::JIGSAWS);
        t.segments = vec![
            Segment::new(1_000_000_000, 2_500_000_000, "G1"),
            Segment::new(3_000_000_000, 4_000_000_000, "G5"),
        ];
        let mut f = Track::new("notes", TrackKind::Free, "");
        f.read_only = true;
        f.segments = vec![Segment::new(1_500_000_000, 1_600_000_000, "needle drop")];
        a.tracks = vec![
            t,
            f,
            Track::new(FORCE_TRACK, TrackKind::ForceState, "force_states"),
        ];
        a
    }

    fn as_topics(plans: &[ChannelPlan]) -> Vec<TopicMessages> {
        plans
            .iter()
            .map(|p| TopicMessages {
                topic: p.topic.clone(),
                metadata: p.metadata.clone(),
                messages: p
                    .messages
                    .iter()
                    .map(|m| (m.log_time, m.data.clone()))
                    .collect(),
            })
            .collect()
    }

    #[test]
    fn one_channel_per_track_one_message_per_segment_at_its_start() {
        let a = annotation();
        let plans = plan_channels(&a, Path::new("S.jdoe.annotation.json")).unwrap();
        assert_eq!(plans.len(), 3);
        assert_eq!(plans[0].topic, "/surgemark/annotation/jdoe/surgemes");
        assert_eq!(plans[0].messages.len(), 2);
        assert_eq!(plans[0].messages[1].log_time, 3_000_000_000);
        let v: serde_json::Value = serde_json::from_slice(&plans[0].messages[0].data).unwrap();
        assert_eq!(v["label"], "G1");
        assert_eq!(v["start_ns"], 1_000_000_000i64);
        assert_eq!(v["end_ns"], 2_500_000_000i64);
        assert_eq!(v["end"], 2.5);
        assert_eq!(v["track"], "surgemes");
        assert_eq!(v["annotator"], "jdoe");
        assert_eq!(plans[1].metadata[KEY_READ_ONLY], "true");
        assert!(plans[2].messages.is_empty());
        serde_json::from_str::<serde_json::Value>(SCHEMA).unwrap();
    }

    #[test]
    fn topics_rebuild_the_tracks() {
        let a = annotation();
        let plans = plan_channels(&a, Path::new("x")).unwrap();
        let mut w = Vec::new();
        let back = annotations_from_topics(Path::new("f.mcap"), &as_topics(&plans), &mut w);
        assert!(w.is_empty(), "{w:?}");
        assert_eq!(back.len(), 1);
        assert_eq!(back[0].annotator, "jdoe");
        assert_eq!(back[0].tracks, a.tracks);
    }

    #[test]
    fn negative_times_are_refused() {
        let mut a = annotation();
        a.tracks[0].segments[0].start_ns = -5;
        let e = plan_channels(&a, Path::new("S.jdoe.annotation.json")).unwrap_err();
        assert!(e.to_string().contains("S.jdoe.annotation.json"), "{e}");
        assert!(e.to_string().contains("segment 0"), "{e}");
    }

    #[test]
    fn bad_topic_messages_are_warnings_naming_topic_and_log_time() {
        let topics = vec![TopicMessages {
            topic: "/surgemark/annotation/bob/surgemes".into(),
            metadata: BTreeMap::new(),
            messages: vec![
                (10, b"{not json".to_vec()),
                (
                    20,
                    br#"{"start_ns": 20, "end_ns": 30, "label": "G2"}"#.to_vec(),
                ),
                (
                    25,
                    br#"{"start_ns": 25, "end_ns": 40, "label": "G3"}"#.to_vec(),
                ),
                (50, br#"{"start_ns": 50, "label": "G4"}"#.to_vec()),
                (
                    60,
                    br#"{"start": 6e-8, "end": 7e-8, "label": "G5"}"#.to_vec(),
                ),
            ],
        }];
        let mut w = Vec::new();
        let back = annotations_from_topics(Path::new("f.mcap"), &topics, &mut w);
        assert_eq!(w.len(), 3, "{w:#?}");
        assert!(w[0].contains(
            "f.mcap: topic /surgemark/annotation/bob/surgemes: message at log time 10 ns"
        ));
        assert!(w[1].contains("log time 50 ns") && w[1].contains("no end"));
        assert!(w[2].contains("overlaps"), "{}", w[2]);
        let t = back[0].track("surgemes").unwrap();
        assert_eq!(t.kind, TrackKind::Surgeme);
        assert_eq!(
            t.segments,
            vec![Segment::new(20, 30, "G2"), Segment::new(60, 70, "G5")]
        );
    }

    #[test]
    fn the_attachment_wins_and_bad_attachments_are_warnings() {
        let a = annotation();
        let text = store::to_json(&a, 1, 0);
        let good = AttachmentBytes {
            name: attachment_name(&a),
            media_type: MEDIA_TYPE.into(),
            data: text.into_bytes(),
        };
        let bad = AttachmentBytes {
            name: "S.eve.annotation.json".into(),
            media_type: MEDIA_TYPE.into(),
            data: b"{\"format\": ".to_vec(),
        };
        let mut other = annotation();
        other.tracks[0].segments.pop();
        let topics = as_topics(&plan_channels(&other, Path::new("x")).unwrap());
        let mut meta = BTreeMap::new();
        meta.insert(metadata_name("jdoe"), metadata_record(&a, "S.mcap", "abc"));
        let (found, w) = embedded_annotations(
            Path::new("S.annotated.mcap"),
            &[good, bad],
            &topics,
            &meta,
            Some((0, 10_000_000_000)),
        );
        assert_eq!(found.len(), 1);
        assert_eq!(found[0].annotation, a);
        assert_eq!(found[0].recording_hash.as_deref(), Some("abc"));
        assert_eq!(w.len(), 2, "{w:#?}");
        assert!(
            w[0].starts_with("S.annotated.mcap[attachment S.eve.annotation.json]:"),
            "{}",
            w[0]
        );
        assert!(w[1].contains("disagree"), "{}", w[1]);
    }

    #[test]
    fn another_recording_and_outside_the_session_are_warnings() {
        let a = annotation();
        let topics = as_topics(&plan_channels(&a, Path::new("x")).unwrap());
        let mut meta = BTreeMap::new();
        meta.insert(metadata_name("jdoe"), metadata_record(&a, "S.mcap", "fff"));
        let (found, w) = embedded_annotations(
            Path::new("S.annotated.mcap"),
            &[],
            &topics,
            &meta,
            Some((2_000_000_000, 10_000_000_000)),
        );
        assert_eq!(found[0].source, EmbeddedSource::Topics);
        assert_eq!(found[0].annotation.session_hash, "abc");
        assert_eq!(found[0].annotation.session_id, "S");
        assert_eq!(w.len(), 3, "{w:#?}");
        assert!(w[0].contains("copied from a recording with hash fff"));
        assert!(w[1].contains("track \"surgemes\": segment 0"));
        assert!(w[2].contains("track \"notes\": segment 0"));
    }
}
