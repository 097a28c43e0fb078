//! Reading MCAP files into column streams.
//!
//! The file is read from a byte slice (a memory map). When the file has a summary with chunk indexes, the
//! schemas, channels and chunk positions come from the summary ([`mcap::read::Summary`]); otherwise (no
//! summary, as rosbag2's fast-write preset writes; unchunked files; truncated files) the records are scanned
//! from the start. Work is done in windows of chunks (or ~4 MB runs of unchunked messages): the window's chunks
//! are decompressed and their CRCs checked in parallel, schema and channel records inside them registered in
//! file order, the messages decoded in parallel into per-chunk column batches, and the batches appended to the
//! streams in file order. Memory stays near the size of the decoded columns: batches live for one window, the
//! columns are reserved from the summary's message counts when there is one, and the window's pages of the
//! memory map are released after use.
//!
//! A truncated file keeps every complete message: unchunked messages and uncompressed chunks up to the last
//! complete record; a compressed chunk that is cut off gives back the records of its blocks that decompress before
//! the cut (zstd blocks hold up to 128 KiB). A chunk whose CRC or size does not match, or whose compression is not
//! zstd, lz4 or none, is skipped with a warning; everything else in the file is still read.
//!
//! # Timestamps
//!
//! A message's time (ns) is its `header.stamp` when the message type has one and the stamp is *sane*: not zero,
//! and within ±1 hour of the message's log time (or the log time is 0, i.e. the writer did not set it).
//! Otherwise it is the log time (the publish time when the log time is 0). The 1-hour window accepts any
//! transport or recording latency and every clock offset of machines synchronised by NTP, and rejects stamps
//! from another clock (simulation time starting at 0, an unset stamp, a replayed bag's original stamps) —
//! those would put the message at the wrong place on the recording's time line. Each stream is then checked:
//! messages at time 0 in a stream whose other messages are all more than 1 hour later (a wall-clock recording
//! with unset times) are dropped; a stream whose times go backward (clock jumps,
//! chunks out of order) is stably sorted by time; gaps longer than 100× the median period (and > 1 s) are kept
//! (there is no data there) and reported. Every such case is a warning naming the topic and the size of the jump.
//! Last, a stream more than an hour away from every other stream is dropped as a whole
//! ([`crate::session::timeline`]).

use super::cdr::{ColMap, Columns, DecodeError, Program};
use super::json::{JsonState, check_schema};
use super::ros2msg::parse_schema;
use crate::annotate::embedded::{self, AttachmentBytes, TopicMessages};
use crate::session::images::{
    FrameLoc, FrameRef, ImageKind, ImageSource, ImageStream, MessageEncoding,
};
use crate::session::{Channel, Stream};
use byteorder::{ByteOrder, LittleEndian as LE};
use mcap::records::{self, op};
use rayon::prelude::*;
use sha2::{Digest, Sha256};
use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::sync::Arc;

/// Channel metadata key under which [`super::write`] stores the mapping of generated field paths to the
/// session's original channel names (a JSON object), for streams whose names are not valid ROS field names.
pub const CHANNEL_NAMES_KEY: &str = "surgemark.channel_names";

/// Name of the MCAP metadata record in which [`super::write`] stores what it knows of the session (`id`, `task`,
/// `surgeon`, `skill`, and `simulated = "true"` for simulated sessions).
pub const SESSION_METADATA: &str = "surgemark.session";

/// Name of the MCAP metadata record in which [`super::write`] stores the session's video files (JIGSAWS
/// `video/<Trial>_capture1.avi`): one key per image stream (`left`, `right`) whose value is the video's path
/// (absolute when written by surgemark), and [`VIDEO_TOPIC_KEY`]. Frame k of each video is shown at the time of
/// message k of that topic.
pub const VIDEO_METADATA: &str = "surgemark.video";

/// The key of [`VIDEO_METADATA`] naming the topic whose message times are the video frames' times.
pub const VIDEO_TOPIC_KEY: &str = "kinematics_topic";

/// How far `header.stamp` may be from the log time and still be used (see the module docs).
pub const STAMP_WINDOW_NS: i64 = 3_600 * 1_000_000_000;

const MAGIC: &[u8] = mcap::MAGIC;
/// Unchunked messages are decoded in runs of about this many bytes.
const SEGMENT_BYTES: usize = 4 << 20;
/// A chunk may not declare more than this uncompressed size (a corrupt size must not exhaust memory).
const MAX_CHUNK_BYTES: u64 = 4 << 30;

/// A file that cannot be read as MCAP at all.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ReadError {
    #[error("the file is empty (0 bytes), not an MCAP recording")]
    Empty,
    #[error(
        "not an MCAP file: it starts with {found} instead of the MCAP magic 89 4d 43 41 50 30 0d 0a \
         (\"\\x89MCAP0\\r\\n\")"
    )]
    BadMagic { found: String },
}

/// What reading produced: the streams and the problems met on the way.
#[derive(Debug, Default)]
pub struct ReadOutput {
    pub streams: Vec<Stream>,
    pub warnings: Vec<String>,
    /// The header's profile (`ros2` for rosbag2 files), empty when absent.
    pub profile: String,
    /// Hex SHA-256 of the file's bytes.
    pub content_hash: String,
    /// The file's metadata records, by name (a later record of the same name wins).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Channel records in the file, including those that were skipped (`streams` has the rest), but not the
    /// annotation channels.
    pub channels: usize,
    /// Annotation channels (topics under [`embedded::TOPIC_PREFIX`]) with their raw messages: never streams.
    pub annotation_topics: Vec<TopicMessages>,
    /// Attachments named like annotation files (`*.annotation.json`), in file order.
    pub annotation_attachments: Vec<AttachmentBytes>,
    /// Image topics, indexed (time and place of each frame; no pixels). Their `ImageSource::Mcap`
    /// path is empty: the loader sets it.
    pub images: Vec<ImageStream>,
}

/// A byte source: the file bytes, and the memory map when there is one (to release pages after use).
pub struct Source<'a> {
    pub bytes: &'a [u8],
    pub map: Option<&'a memmap2::Mmap>,
}

enum DecoderKind {
    Cdr(Arc<Program>),
    Json,
    /// An annotation channel: messages are kept as they are (`ChannelDecoder::stream` indexes
    /// `Registry::annotation_topics`).
    Annotation,
    /// An image channel: each message's time and place are indexed (`ChannelDecoder::stream` indexes
    /// `Registry::images`), never decoded here.
    Image(MessageEncoding),
}

struct ChannelDecoder {
    kind: DecoderKind,
    stream: usize,
}

struct SchemaRec {
    name: String,
    encoding: String,
    data: Vec<u8>,
}

/// One stream being filled (also by the ROS 1 bag reader, [`crate::session::rosbag`]).
pub(crate) struct StreamAcc {
    topic: String,
    schema: String,
    names: Vec<String>,
    name_index: HashMap<String, usize>,
    cols: Vec<Vec<f64>>,
    ts: Vec<i64>,
    expected: usize,
    /// Messages seen, including those that failed to decode.
    seen: usize,
    with_stamp: bool,
    stamp_fallbacks: usize,
    decode_errors: usize,
    first_error: Option<String>,
    arrays_truncated: bool,
    columns_capped: bool,
    rename: HashMap<String, String>,
    /// Joint names of a `sensor_msgs/JointState`-like stream (its `string[] name`), the longest list of any
    /// batch: `position[i]` becomes `position <name i>` (and so for `velocity`, `effort`).
    element_names: Option<Vec<String>>,
}

impl StreamAcc {
    /// An empty stream of `topic` whose messages have the schema `schema` (its fixed channels come first).
    pub(crate) fn new(
        topic: &str,
        schema: &str,
        program: Option<&Program>,
        with_stamp: bool,
    ) -> Self {
        let mut acc = StreamAcc {
            topic: topic.to_string(),
            schema: schema.to_string(),
            names: Vec::new(),
            name_index: HashMap::new(),
            cols: Vec::new(),
            ts: Vec::new(),
            expected: 0,
            seen: 0,
            with_stamp,
            stamp_fallbacks: 0,
            decode_errors: 0,
            first_error: None,
            arrays_truncated: false,
            columns_capped: false,
            rename: HashMap::new(),
            element_names: None,
        };
        if let Some(p) = program {
            for n in p.fixed_channel_names() {
                acc.column(n);
            }
        }
        acc
    }

    /// Reserve room for `more` messages (a count from the file's index).
    pub(crate) fn reserve(&mut self, more: usize) {
        self.expected += more;
        let _ = self.ts.try_reserve_exact(self.expected);
        for c in &mut self.cols {
            let _ = c.try_reserve_exact(self.expected);
        }
    }

    pub(crate) fn topic(&self) -> &str {
        &self.topic
    }

    pub(crate) fn schema(&self) -> &str {
        &self.schema
    }

    fn column(&mut self, name: &str) -> usize {
        if let Some(&i) = self.name_index.get(name) {
            return i;
        }
        // The expected count comes from the file: a failed reservation just means growing as needed.
        let mut v = Vec::new();
        let _ = v.try_reserve_exact(self.expected.max(self.ts.len()));
        v.resize(self.ts.len(), f64::NAN);
        self.cols.push(v);
        self.names.push(name.to_string());
        self.name_index
            .insert(name.to_string(), self.cols.len() - 1);
        self.cols.len() - 1
    }

    pub(crate) fn append(&mut self, batch: ChannelBatch) {
        if let BatchState::Cdr(map) = &batch.state
            && let Some(names) = map.element_names()
            && self
                .element_names
                .as_ref()
                .is_none_or(|n| n.len() < names.len())
        {
            self.element_names = Some(names.to_vec());
        }
        let n = batch.ts.len();
        let mut present = vec![false; self.cols.len()];
        for (name, col) in batch.cols.names.iter().zip(batch.cols.cols) {
            let i = self.column(name);
            if i >= present.len() {
                present.resize(i + 1, false);
            }
            present[i] = true;
            self.cols[i].extend_from_slice(&col);
        }
        for (i, p) in present.iter().enumerate() {
            if !p {
                let len = self.ts.len() + n;
                self.cols[i].resize(len, f64::NAN);
            }
        }
        self.ts.extend_from_slice(&batch.ts);
        if let (None, Some((idx, msg))) = (&self.first_error, batch.first_error) {
            self.first_error = Some(format!("message {} {msg}", self.seen + idx));
        }
        self.seen += batch.seen;
        self.stamp_fallbacks += batch.stamp_fallbacks;
        self.decode_errors += batch.errors;
        self.arrays_truncated |= batch.cols.arrays_truncated;
        self.columns_capped |= batch.cols.columns_capped;
    }

    pub(crate) fn finish(mut self, warnings: &mut Vec<String>) -> Stream {
        let topic = self.topic.clone();
        if let Some(joints) = &self.element_names {
            for name in &self.names {
                if let Some(joint) = joint_channel_name(name, joints) {
                    self.rename.entry(name.clone()).or_insert(joint);
                }
            }
        }
        if self.decode_errors > 0 {
            warnings.push(format!(
                "topic {topic}: {} of {} messages could not be decoded and were skipped; first: {}",
                self.decode_errors,
                self.seen,
                self.first_error.as_deref().unwrap_or("?")
            ));
        }
        if self.stamp_fallbacks > 0 && self.with_stamp {
            warnings.push(format!(
                "topic {topic}: header.stamp is zero or more than 1 h from the log time in {} of {} messages; \
                 their log time is used instead",
                self.stamp_fallbacks,
                self.ts.len()
            ));
        }
        if self.arrays_truncated {
            warnings.push(format!(
                "topic {topic}: arrays with more than {} elements: only the first {} elements of each are channels",
                super::cdr::MAX_ARRAY_CHANNELS,
                super::cdr::MAX_ARRAY_CHANNELS
            ));
        }
        if self.columns_capped {
            warnings.push(format!(
                "topic {topic}: more than {} channels; the rest were dropped",
                super::cdr::MAX_COLUMNS
            ));
        }
        fix_time_order(&topic, &mut self.ts, &mut self.cols, warnings);
        let channels = self
            .names
            .into_iter()
            .zip(self.cols)
            .map(|(name, values)| Channel {
                name: self.rename.get(&name).cloned().unwrap_or(name),
                values,
            })
            .collect();
        Stream {
            topic: self.topic,
            schema: self.schema,
            timestamps: self.ts,
            channels,
        }
    }
}

/// `position <joint>` for `position[i]` (and `velocity`, `effort`) when `joints` names element `i` with a usable
/// name (not empty, no whitespace at its ends, not repeated).
fn joint_channel_name(name: &str, joints: &[String]) -> Option<String> {
    let (field, rest) = name.split_once('[')?;
    if !matches!(field, "position" | "velocity" | "effort") {
        return None;
    }
    let i: usize = rest.strip_suffix(']')?.parse().ok()?;
    let joint = joints.get(i)?;
    let usable = !joint.is_empty()
        && joint.trim() == joint
        && joints.iter().filter(|j| *j == joint).count() == 1;
    usable.then(|| format!("{field} {joint}"))
}

/// A message's time from its `header.stamp` (ns, when the type has one) and the record's log time `base` (see
/// the module docs): `(time, the stamp was replaced by the log time)`.
pub(crate) fn message_time(stamp: Option<i64>, base: i64) -> (i64, bool) {
    match stamp {
        // A stamp equal to the log time (also 0 = 0, a recording that starts at time 0) is simply used.
        Some(s) if s == base || s != 0 && (base == 0 || (s - base).abs() <= STAMP_WINDOW_NS) => {
            (s, false)
        }
        Some(_) => (base, true),
        None => (base, false),
    }
}

fn fmt_ns(ns: i64) -> String {
    let s = ns as f64 * 1e-9;
    if s.abs() >= 1.0 {
        format!("{s:.3} s")
    } else {
        format!("{:.3} ms", s * 1e3)
    }
}

/// Drop time-0 outliers, sort a stream that goes backward, report long gaps (see the module docs).
pub(crate) fn fix_time_order(
    topic: &str,
    ts: &mut Vec<i64>,
    cols: &mut [Vec<f64>],
    warnings: &mut Vec<String>,
) {
    if ts.is_empty() {
        return;
    }
    // Messages at time 0 in a recording on the wall clock (an unset log time and stamp) cannot be placed.
    let zeros = ts.iter().filter(|&&t| t == 0).count();
    if zeros > 0 && zeros < ts.len() {
        // Time 0 is an outlier when every other message is more than an hour later (a wall-clock recording);
        // a recording that starts at 0 (simulation time, JIGSAWS frames) has neighbours right after it.
        let first = ts.iter().copied().filter(|&t| t != 0).min().unwrap_or(0);
        if first > STAMP_WINDOW_NS {
            let keep: Vec<bool> = ts.iter().map(|&t| t != 0).collect();
            let mut k = keep.iter();
            ts.retain(|_| *k.next().unwrap_or(&true));
            for c in cols.iter_mut() {
                let mut k = keep.iter();
                c.retain(|_| *k.next().unwrap_or(&true));
            }
            warnings.push(format!(
                "topic {topic}: {zeros} messages have time 0 (no log time, no stamp) in a recording whose \
                 other messages start at {}; they were dropped",
                fmt_ns(first)
            ));
        }
    }
    let mut backward = 0usize;
    let mut worst = 0i64;
    let mut worst_at = 0usize;
    for (i, w) in ts.windows(2).enumerate() {
        if w[1] < w[0] {
            backward += 1;
            if w[0] - w[1] > worst {
                worst = w[0] - w[1];
                worst_at = i + 1;
            }
        }
    }
    if backward > 0 {
        let mut perm: Vec<u32> = (0..ts.len() as u32).collect();
        perm.sort_by_key(|&i| ts[i as usize]);
        let sorted_ts: Vec<i64> = perm.iter().map(|&i| ts[i as usize]).collect();
        *ts = sorted_ts;
        for c in cols.iter_mut() {
            let sorted: Vec<f64> = perm.iter().map(|&i| c[i as usize]).collect();
            *c = sorted;
        }
        warnings.push(format!(
            "topic {topic}: time goes backward {backward} times (largest jump back {} at message {worst_at}); \
             messages were sorted by time",
            fmt_ns(worst)
        ));
    }
    if ts.len() > 2 {
        // Median period from up to 65 536 evenly spaced differences.
        let step = (ts.len() / 65_536).max(1);
        let mut diffs: Vec<i64> = (1..ts.len())
            .step_by(step)
            .map(|i| ts[i] - ts[i - 1])
            .collect();
        let mid = diffs.len() / 2;
        let median = *diffs.select_nth_unstable(mid).1;
        let limit = (median.saturating_mul(100)).max(1_000_000_000);
        let mut gaps = 0usize;
        let mut largest = 0i64;
        let mut at = 0usize;
        for (i, w) in ts.windows(2).enumerate() {
            let d = w[1] - w[0];
            if d > limit {
                gaps += 1;
                if d > largest {
                    largest = d;
                    at = i + 1;
                }
            }
        }
        if gaps > 0 {
            warnings.push(format!(
                "topic {topic}: {gaps} gaps longer than 100× the median period of {} (largest {} before \
                 message {at}); the time line keeps them",
                fmt_ns(median),
                fmt_ns(largest)
            ));
        }
    }
}

/// Registered schemas, channels and their decoders; the streams being filled.
#[derive(Default)]
struct Registry {
    schemas: HashMap<u16, SchemaRec>,
    channel_topics: HashMap<u16, String>,
    /// Decoder per channel id (index), `None` for channels that are skipped.
    decoders: Vec<Option<Arc<ChannelDecoder>>>,
    programs: HashMap<u16, Result<Arc<Program>, String>>,
    streams: Vec<StreamAcc>,
    expected: BTreeMap<u16, u64>,
    warnings: Vec<String>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    annotation_topics: Vec<TopicMessages>,
    annotation_attachments: Vec<AttachmentBytes>,
    images: Vec<ImageAcc>,
}

/// One image stream being indexed.
struct ImageAcc {
    stream: ImageStream,
    stamp_fallbacks: usize,
}

impl Registry {
    fn add_schema(&mut self, id: u16, name: String, encoding: String, data: &[u8]) {
        if id == 0 || self.schemas.contains_key(&id) {
            return;
        }
        self.schemas.insert(
            id,
            SchemaRec {
                name,
                encoding,
                data: data.to_vec(),
            },
        );
    }

    fn program(&mut self, schema_id: u16) -> Result<Arc<Program>, String> {
        if let Some(p) = self.programs.get(&schema_id) {
            return p.clone();
        }
        let rec = &self.schemas[&schema_id];
        let res = std::str::from_utf8(&rec.data)
            .map_err(|e| format!("its schema text is not UTF-8 ({e})"))
            .and_then(|text| {
                parse_schema(&rec.name, text).map_err(|e| {
                    format!("its schema `{}` (ros2msg) cannot be parsed: {e}", rec.name)
                })
            })
            .and_then(|schema| {
                Program::compile(&schema)
                    .map_err(|e| format!("its schema `{}` cannot be decoded: {e}", rec.name))
            })
            .map(Arc::new);
        self.programs.insert(schema_id, res.clone());
        res
    }

    fn add_channel(&mut self, ch: records::Channel) {
        let id = ch.id as usize;
        if self.channel_topics.contains_key(&ch.id) {
            return;
        }
        self.channel_topics.insert(ch.id, ch.topic.clone());
        if self.decoders.len() <= id {
            self.decoders.resize_with(id + 1, || None);
        }
        if embedded::is_annotation_topic(&ch.topic) {
            self.annotation_topics.push(TopicMessages {
                topic: ch.topic,
                metadata: ch.metadata,
                messages: Vec::new(),
            });
            self.decoders[id] = Some(Arc::new(ChannelDecoder {
                kind: DecoderKind::Annotation,
                stream: self.annotation_topics.len() - 1,
            }));
            return;
        }
        let topic = ch.topic.clone();
        let schema = if ch.schema_id == 0 {
            None
        } else {
            match self.schemas.get(&ch.schema_id) {
                Some(s) => Some((s.name.clone(), s.encoding.clone())),
                None => {
                    self.warnings.push(format!(
                        "topic {topic}: channel {} refers to schema {}, which the file does not define; \
                         channel skipped",
                        ch.id, ch.schema_id
                    ));
                    return;
                }
            }
        };
        let (schema_name, schema_enc) = schema.clone().unwrap_or_default();
        if let Some(kind) = ImageKind::of_schema(&schema_name) {
            let encoding = match ch.message_encoding.as_str() {
                "cdr" => MessageEncoding::Cdr,
                "json" => MessageEncoding::Json,
                other => {
                    self.warnings.push(format!(
                        "topic {topic}: image messages in the `{other}` encoding are not supported (cdr or json); channel skipped"
                    ));
                    return;
                }
            };
            let index = match self.images.iter().position(|a| a.stream.name == topic) {
                Some(i) if self.images[i].stream.schema == schema_name => i,
                Some(_) => {
                    self.warnings.push(format!(
                        "topic {topic}: a second channel with another schema (`{schema_name}`); channel {} skipped",
                        ch.id
                    ));
                    return;
                }
                None => {
                    self.images.push(ImageAcc {
                        stream: ImageStream {
                            name: topic.clone(),
                            schema: schema_name.clone(),
                            source: ImageSource::Mcap {
                                path: Default::default(),
                                kind,
                                encoding,
                            },
                            frames: Vec::new(),
                        },
                        stamp_fallbacks: 0,
                    });
                    self.images.len() - 1
                }
            };
            self.decoders[id] = Some(Arc::new(ChannelDecoder {
                kind: DecoderKind::Image(encoding),
                stream: index,
            }));
            return;
        }
        let kind = match (ch.message_encoding.as_str(), schema_enc.as_str()) {
            ("cdr", "ros2msg") => match self.program(ch.schema_id) {
                Ok(p) => DecoderKind::Cdr(p),
                Err(e) => {
                    self.warnings
                        .push(format!("topic {topic}: {e}; channel skipped"));
                    return;
                }
            },
            ("cdr", "ros2idl") => {
                self.warnings.push(format!(
                    "topic {topic}: schema `{schema_name}` is in the ros2idl encoding, which is not supported \
                     (only ros2msg); channel skipped"
                ));
                return;
            }
            ("cdr", "") if schema.is_none() => {
                self.warnings.push(format!(
                    "topic {topic}: cdr messages without a schema cannot be decoded; channel skipped"
                ));
                return;
            }
            ("json", "jsonschema" | "") => {
                if let Some(rec) = self.schemas.get(&ch.schema_id)
                    && let Err(e) = check_schema(&rec.data)
                {
                    self.warnings.push(format!(
                        "topic {topic}: schema `{schema_name}`: {e}; channel skipped"
                    ));
                    return;
                }
                DecoderKind::Json
            }
            (enc, senc) => {
                self.warnings.push(format!(
                    "topic {topic}: message encoding `{enc}` with schema encoding `{senc}` is not supported \
                     (cdr with ros2msg, json with jsonschema); channel skipped"
                ));
                return;
            }
        };
        let with_stamp = match &kind {
            DecoderKind::Cdr(p) => p.has_stamp,
            DecoderKind::Json => true,
            DecoderKind::Annotation | DecoderKind::Image(_) => false,
        };
        let stream = match self.streams.iter().position(|s| s.topic == topic) {
            Some(i) if self.streams[i].schema == schema_name => i,
            Some(_) => {
                self.warnings.push(format!(
                    "topic {topic}: a second channel with another schema (`{schema_name}`); channel {} skipped",
                    ch.id
                ));
                return;
            }
            None => {
                let program = match &kind {
                    DecoderKind::Cdr(p) => Some(p.as_ref()),
                    _ => None,
                };
                let acc = StreamAcc::new(&topic, &schema_name, program, with_stamp);
                self.streams.push(acc);
                self.streams.len() - 1
            }
        };
        let acc = &mut self.streams[stream];
        acc.reserve(self.expected.get(&ch.id).copied().unwrap_or(0) as usize);
        if let Some(map) = ch.metadata.get(CHANNEL_NAMES_KEY) {
            match serde_json::from_str::<HashMap<String, String>>(map) {
                Ok(m) => acc.rename.extend(m),
                Err(e) => self.warnings.push(format!(
                    "topic {topic}: channel metadata `{CHANNEL_NAMES_KEY}` is not a JSON object of strings \
                     ({e}); generated names kept"
                )),
            }
        }
        self.decoders[id] = Some(Arc::new(ChannelDecoder { kind, stream }));
    }
}

/// Next record at `pos` in `buf`: `Ok(Some((opcode, body, next_pos)))`, `Ok(None)` at the end, `Err(pos)` when
/// the record at `pos` is cut off.
pub(crate) type RecordAt<'a> = (u8, &'a [u8], usize);

pub(crate) fn next_record(buf: &[u8], pos: usize) -> Result<Option<RecordAt<'_>>, usize> {
    if pos >= buf.len() {
        return Ok(None);
    }
    if buf.len() - pos < 9 {
        return Err(pos);
    }
    let opcode = buf[pos];
    let len = LE::read_u64(&buf[pos + 1..pos + 9]);
    let start = pos + 9;
    if len > (buf.len() - start) as u64 {
        return Err(pos);
    }
    let end = start + len as usize;
    Ok(Some((opcode, &buf[start..end], end)))
}

/// A unit of work: a chunk, or a run of unchunked message records.
#[derive(Clone, Copy)]
enum Job<'a> {
    Chunk {
        offset: usize,
        body: &'a [u8],
        truncated: bool,
    },
    Plain {
        offset: usize,
        records: &'a [u8],
    },
}

impl Job<'_> {
    fn end(&self) -> usize {
        match self {
            Job::Chunk { offset, body, .. } => offset + 9 + body.len(),
            Job::Plain { offset, records } => offset + records.len(),
        }
    }
    fn start(&self) -> usize {
        match self {
            Job::Chunk { offset, .. } | Job::Plain { offset, .. } => *offset,
        }
    }
}

/// Records of one job, decompressed.
struct Unpacked<'a> {
    records: Cow<'a, [u8]>,
    /// Where (in the file) the job starts, for messages.
    offset: usize,
    in_chunk: bool,
    /// The chunk was cut off: its records may end mid-record.
    partial: bool,
}

enum UnpackError {
    Compression(String),
    Other(String),
}

pub(crate) fn read_partial(mut r: impl Read, cap: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(cap.min(64 << 20));
    let mut buf = vec![0u8; 64 << 10];
    while let Ok(n) = r.read(&mut buf) {
        if n == 0 {
            break;
        }
        out.extend_from_slice(&buf[..n]);
    }
    out
}

fn unpack<'a>(job: Job<'a>) -> Result<Unpacked<'a>, UnpackError> {
    let (offset, body, truncated) = match job {
        Job::Plain { offset, records } => {
            return Ok(Unpacked {
                records: Cow::Borrowed(records),
                offset,
                in_chunk: false,
                partial: false,
            });
        }
        Job::Chunk {
            offset,
            body,
            truncated,
        } => (offset, body, truncated),
    };
    let here = format!("chunk at byte {offset}");
    let cut = || UnpackError::Other(format!("{here}: its header is cut off"));
    if body.len() < 32 {
        return Err(cut());
    }
    let usize_ = LE::read_u64(&body[16..24]);
    let crc = LE::read_u32(&body[24..28]);
    let clen = LE::read_u32(&body[28..32]) as usize;
    if body.len() < 32 + clen {
        return Err(cut());
    }
    let compression = String::from_utf8_lossy(&body[32..32 + clen]).into_owned();
    let p = 32 + clen;
    if body.len() < p + 8 && !truncated {
        return Err(cut());
    }
    let (data, partial) = if body.len() >= p + 8 {
        let rlen = LE::read_u64(&body[p..p + 8]);
        let avail = &body[p + 8..];
        if rlen > avail.len() as u64 {
            if !truncated {
                return Err(UnpackError::Other(format!(
                    "{here}: its records length ({rlen} bytes) exceeds the chunk"
                )));
            }
            (avail, true)
        } else {
            (&avail[..rlen as usize], truncated)
        }
    } else {
        return Err(cut());
    };
    let limit = MAX_CHUNK_BYTES.min(((data.len() as u64).saturating_mul(4000)).max(64 << 20));
    if usize_ > limit {
        return Err(UnpackError::Other(format!(
            "{here}: it declares an implausible uncompressed size of {usize_} bytes for {} compressed bytes",
            data.len()
        )));
    }
    let cap = usize_ as usize;
    let records: Cow<[u8]> = match compression.as_str() {
        "" => Cow::Borrowed(data),
        "zstd" if partial => Cow::Owned(match zstd::stream::read::Decoder::with_buffer(data) {
            Ok(d) => read_partial(d, cap),
            Err(_) => Vec::new(),
        }),
        // One-shot decompression into a buffer of the declared size (handles several frames too).
        "zstd" => match zstd::bulk::decompress(data, cap) {
            Ok(out) => Cow::Owned(out),
            Err(e) => {
                return Err(UnpackError::Other(format!(
                    "{here}: zstd decompression failed ({e})"
                )));
            }
        },
        "lz4" if partial => Cow::Owned(match lz4::Decoder::new(data) {
            Ok(d) => read_partial(d, cap),
            Err(_) => Vec::new(),
        }),
        "lz4" => {
            let mut out = Vec::with_capacity(cap);
            match lz4::Decoder::new(data).and_then(|mut d| d.read_to_end(&mut out)) {
                Ok(_) => Cow::Owned(out),
                Err(e) => {
                    return Err(UnpackError::Other(format!(
                        "{here}: lz4 decompression failed ({e})"
                    )));
                }
            }
        }
        other => return Err(UnpackError::Compression(other.to_string())),
    };
    if !partial {
        if records.len() as u64 != usize_ {
            return Err(UnpackError::Other(format!(
                "{here}: it decompresses to {} bytes but declares {usize_}",
                records.len()
            )));
        }
        if crc != 0 {
            let computed = crc32fast::hash(&records);
            if computed != crc {
                return Err(UnpackError::Other(format!(
                    "{here}: CRC mismatch (stored {crc:08x}, computed {computed:08x}): the chunk is corrupt"
                )));
            }
        }
    }
    Ok(Unpacked {
        records,
        offset,
        in_chunk: true,
        partial,
    })
}

/// Decoded messages of one channel within one job.
pub(crate) struct ChannelBatch {
    pub(crate) channel: u16,
    pub(crate) cols: Columns,
    pub(crate) state: BatchState,
    pub(crate) ts: Vec<i64>,
    pub(crate) seen: usize,
    pub(crate) stamp_fallbacks: usize,
    pub(crate) errors: usize,
    pub(crate) first_error: Option<(usize, String)>,
}

pub(crate) enum BatchState {
    Cdr(ColMap),
    Json(JsonState),
}

#[derive(Default)]
struct JobResult {
    batches: Vec<ChannelBatch>,
    /// Messages whose channel is not registered (or is skipped): channel id → count.
    skipped: HashMap<u16, usize>,
    problem: Option<String>,
    /// Messages of annotation channels: `(annotation topic index, log time, data)`.
    annotation_messages: Vec<(usize, u64, Vec<u8>)>,
    /// Frames of image channels: `(image stream index, frame, the stamp was replaced by the log time)`.
    image_frames: Vec<(usize, FrameRef, bool)>,
}

/// The decompressed records of the chunk whose record starts at byte `offset` of `bytes` (fetching an
/// indexed image frame). A chunk cut off by the end of the file gives the records it has.
pub(crate) fn chunk_records(bytes: &[u8], offset: usize) -> Result<Vec<u8>, String> {
    let job = match next_record(bytes, offset) {
        Ok(Some((op::CHUNK, body, _))) => Job::Chunk {
            offset,
            body,
            truncated: false,
        },
        Err(_) if bytes.get(offset) == Some(&op::CHUNK) && bytes.len() > offset + 9 => Job::Chunk {
            offset,
            body: &bytes[offset + 9..],
            truncated: true,
        },
        _ => {
            return Err(format!(
                "there is no chunk record at byte {offset} of the file"
            ));
        }
    };
    match unpack(job) {
        Ok(u) => Ok(u.records.into_owned()),
        Err(UnpackError::Compression(c)) => Err(format!(
            "chunk at byte {offset}: compression `{c}` is not supported (zstd, lz4 or none)"
        )),
        Err(UnpackError::Other(m)) => Err(m),
    }
}

/// Decode the messages of one unpacked job.
fn decode_job(unpacked: &Unpacked<'_>, decoders: &[Option<Arc<ChannelDecoder>>]) -> JobResult {
    let buf: &[u8] = &unpacked.records;
    let mut res = JobResult::default();
    // Batch index per channel id (u32::MAX: none yet).
    let mut slot_of: Vec<u32> = vec![u32::MAX; decoders.len()];
    // Messages per channel, counted first so each batch allocates its columns once.
    let mut counts: Vec<u32> = vec![0; decoders.len()];
    let mut p = 0usize;
    while let Ok(Some((opcode, body, next))) = next_record(buf, p) {
        p = next;
        if opcode == op::MESSAGE
            && body.len() >= 2
            && let Some(c) = counts.get_mut(LE::read_u16(&body[0..2]) as usize)
        {
            *c += 1;
        }
    }
    let mut pos = 0usize;
    loop {
        let record_at = pos;
        let (opcode, body, next) = match next_record(buf, pos) {
            Ok(Some(r)) => r,
            Ok(None) => break,
            Err(at) => {
                let where_ = if unpacked.in_chunk {
                    format!(
                        "chunk at byte {}: record at byte {at} of the chunk",
                        unpacked.offset
                    )
                } else {
                    format!("record at byte {}", unpacked.offset + at)
                };
                if !unpacked.partial {
                    res.problem = Some(format!(
                        "{where_} runs past the end of its data; the rest was skipped"
                    ));
                }
                break;
            }
        };
        pos = next;
        if opcode != op::MESSAGE {
            continue;
        }
        if body.len() < 22 {
            res.problem = Some(format!(
                "a message record of {} bytes is shorter than its 22-byte header",
                body.len()
            ));
            continue;
        }
        let channel = LE::read_u16(&body[0..2]);
        let log_time = LE::read_u64(&body[6..14]);
        let publish_time = LE::read_u64(&body[14..22]);
        let data = &body[22..];
        let Some(dec) = decoders.get(channel as usize).and_then(|d| d.as_ref()) else {
            *res.skipped.entry(channel).or_insert(0) += 1;
            continue;
        };
        if let DecoderKind::Annotation = dec.kind {
            res.annotation_messages
                .push((dec.stream, log_time, data.to_vec()));
            continue;
        }
        if let DecoderKind::Image(encoding) = dec.kind {
            // The data follows the record's opcode and length (9 bytes) and the message header (22).
            let at = record_at + 9 + 22;
            let len = data.len().min(u32::MAX as usize) as u32;
            let loc = if unpacked.in_chunk {
                FrameLoc::Chunk {
                    chunk: unpacked.offset as u64,
                    offset: at.min(u32::MAX as usize) as u32,
                    len,
                }
            } else {
                FrameLoc::File {
                    offset: (unpacked.offset + at) as u64,
                    len,
                }
            };
            let base = if log_time != 0 {
                log_time
            } else {
                publish_time
            };
            let base = base.min(i64::MAX as u64) as i64;
            let (time_ns, fallback) = match crate::session::images::stamp_ns(data, encoding) {
                Some(s)
                    if s == base
                        || s != 0 && (base == 0 || (s - base).abs() <= STAMP_WINDOW_NS) =>
                {
                    (s, false)
                }
                Some(_) => (base, true),
                None => (base, false),
            };
            res.image_frames
                .push((dec.stream, FrameRef { time_ns, loc }, fallback));
            continue;
        }
        // A decoder exists only for ids below `decoders.len()`, the length of `slot_of`.
        let slot = match slot_of[channel as usize] {
            u32::MAX => {
                let expected = counts[channel as usize] as usize;
                let mut cols = Columns::with_capacity(expected);
                let state = match &dec.kind {
                    DecoderKind::Cdr(p) => BatchState::Cdr(p.new_colmap(&mut cols)),
                    DecoderKind::Json | DecoderKind::Annotation | DecoderKind::Image(_) => {
                        BatchState::Json(JsonState::new())
                    }
                };
                res.batches.push(ChannelBatch {
                    channel,
                    cols,
                    state,
                    ts: Vec::with_capacity(expected),
                    seen: 0,
                    stamp_fallbacks: 0,
                    errors: 0,
                    first_error: None,
                });
                slot_of[channel as usize] = (res.batches.len() - 1) as u32;
                res.batches.len() - 1
            }
            s => s as usize,
        };
        let b = &mut res.batches[slot];
        let index = b.seen;
        b.seen += 1;
        let stamp: Result<Option<i64>, String> = match (&dec.kind, &mut b.state) {
            (DecoderKind::Cdr(p), BatchState::Cdr(map)) => p
                .decode(data, map, &mut b.cols)
                .map(|d| d.stamp.map(|(s, n)| s as i64 * 1_000_000_000 + n as i64))
                .map_err(|e: DecodeError| e.to_string()),
            (DecoderKind::Json, BatchState::Json(st)) => {
                st.decode(data, &mut b.cols).map_err(|e| e.to_string())
            }
            _ => Err("internal: decoder and batch state disagree".to_string()),
        };
        let base = if log_time != 0 {
            log_time
        } else {
            publish_time
        };
        let base = base.min(i64::MAX as u64) as i64;
        match stamp {
            Ok(stamp) => {
                let (t, fallback) = message_time(stamp, base);
                b.stamp_fallbacks += usize::from(fallback);
                b.ts.push(t);
            }
            Err(e) => {
                b.errors += 1;
                if b.first_error.is_none() {
                    b.first_error = Some((index, format!("(log time {log_time} ns): {e}")));
                }
            }
        }
    }
    res
}

/// Register schema and channel records found in (unpacked) records.
fn register_records(reg: &mut Registry, buf: &[u8]) {
    let mut pos = 0;
    while let Ok(Some((opcode, body, next))) = next_record(buf, pos) {
        pos = next;
        match opcode {
            op::SCHEMA | op::CHANNEL => register_one(reg, opcode, body),
            _ => {}
        }
    }
}

fn register_one(reg: &mut Registry, opcode: u8, body: &[u8]) {
    let parsed = super::guard::fields_fit(opcode, body)
        .map_err(|e| e.to_string())
        .and_then(|()| mcap::read::parse_record(opcode, body).map_err(|e| e.to_string()));
    match parsed {
        Ok(records::Record::Schema { header, data }) => {
            reg.add_schema(header.id, header.name, header.encoding, &data)
        }
        Ok(records::Record::Channel(ch)) => reg.add_channel(ch),
        Ok(_) => {}
        Err(e) => reg.warnings.push(format!(
            "a {} record cannot be parsed ({e}); skipped",
            if opcode == op::SCHEMA {
                "schema"
            } else {
                "channel"
            }
        )),
    }
}

/// Yields the jobs of a file by scanning its records from the start.
struct LinearScan<'a> {
    bytes: &'a [u8],
    pos: usize,
    /// Start and end of the run of unchunked messages being collected.
    seg: Option<(usize, usize)>,
    /// A chunk found while a run was open: it follows the run.
    pending: Option<Job<'a>>,
    done: bool,
    /// A data end or footer record was reached.
    clean_end: bool,
    /// The file ends inside a message record at this offset.
    lost_message_at: Option<usize>,
    /// The file ends inside a record at this offset.
    cut_at: Option<usize>,
}

impl<'a> LinearScan<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        LinearScan {
            bytes,
            pos: MAGIC.len(),
            seg: None,
            pending: None,
            done: false,
            clean_end: false,
            lost_message_at: None,
            cut_at: None,
        }
    }

    fn take_seg(&mut self) -> Option<Job<'a>> {
        self.seg.take().map(|(s, e)| Job::Plain {
            offset: s,
            records: &self.bytes[s..e],
        })
    }

    /// Emit `job` after the open run of messages, if any.
    fn after_seg(&mut self, job: Job<'a>) -> Job<'a> {
        match self.take_seg() {
            Some(seg) => {
                self.pending = Some(job);
                seg
            }
            None => job,
        }
    }

    fn next_job(&mut self, reg: &mut Registry) -> Option<Job<'a>> {
        if let Some(job) = self.pending.take() {
            return Some(job);
        }
        let bytes = self.bytes;
        loop {
            if self.done {
                return self.take_seg();
            }
            match next_record(bytes, self.pos) {
                Ok(None) => self.done = true,
                Err(at) => {
                    self.done = true;
                    self.cut_at = Some(at);
                    match bytes.get(at) {
                        Some(&op::CHUNK) if at + 9 <= bytes.len() => {
                            let job = Job::Chunk {
                                offset: at,
                                body: &bytes[at + 9..],
                                truncated: true,
                            };
                            return Some(self.after_seg(job));
                        }
                        Some(&op::MESSAGE) => self.lost_message_at = Some(at),
                        _ => {}
                    }
                }
                Ok(Some((opcode, body, next))) => {
                    let at = self.pos;
                    self.pos = next;
                    match opcode {
                        op::MESSAGE => {
                            let (s, _) = *self.seg.get_or_insert((at, next));
                            self.seg = Some((s, next));
                            if next - s >= SEGMENT_BYTES {
                                return self.take_seg();
                            }
                        }
                        op::CHUNK => {
                            let job = Job::Chunk {
                                offset: at,
                                body,
                                truncated: false,
                            };
                            return Some(self.after_seg(job));
                        }
                        op::SCHEMA | op::CHANNEL => register_one(reg, opcode, body),
                        op::METADATA => read_metadata(reg, at, body),
                        op::ATTACHMENT => read_attachment(reg, at, body),
                        op::DATA_END | op::FOOTER => {
                            self.done = true;
                            self.clean_end = true;
                        }
                        _ => {}
                    }
                }
            }
        }
    }
}

enum Jobs<'a> {
    Linear(LinearScan<'a>),
    Indexed(std::vec::IntoIter<Job<'a>>),
}

impl<'a> Jobs<'a> {
    fn next_job(&mut self, reg: &mut Registry) -> Option<Job<'a>> {
        match self {
            Jobs::Linear(scan) => scan.next_job(reg),
            Jobs::Indexed(it) => it.next(),
        }
    }
}

pub(crate) fn hex_prefix(bytes: &[u8]) -> String {
    let shown: Vec<String> = bytes.iter().take(8).map(|b| format!("{b:02x}")).collect();
    if shown.is_empty() {
        "nothing".to_string()
    } else {
        shown.join(" ")
    }
}

/// Keep a metadata record; a malformed one is a warning, not an error.
fn read_metadata(reg: &mut Registry, at: usize, body: &[u8]) {
    let parsed = super::guard::fields_fit(op::METADATA, body)
        .map_err(|e| e.to_string())
        .and_then(|()| mcap::read::parse_record(op::METADATA, body).map_err(|e| e.to_string()));
    match parsed {
        Ok(records::Record::Metadata(m)) => {
            reg.metadata.insert(m.name, m.metadata);
        }
        Ok(_) => {}
        Err(e) => reg.warnings.push(format!(
            "the metadata record at byte {at} cannot be read ({e}); it was ignored"
        )),
    }
}

/// Keep an attachment named like an annotation file (`*.annotation.json`); others are not read. A malformed one
/// is a warning.
fn read_attachment(reg: &mut Registry, at: usize, body: &[u8]) {
    // The name is read before the record is parsed (which checks the CRC over all of the data): a video
    // attachment is not touched.
    let name = body
        .get(16..20)
        .map(|b| LE::read_u32(b) as usize)
        .and_then(|n| body.get(20..20usize.checked_add(n)?))
        .map(String::from_utf8_lossy);
    if !name.is_some_and(|n| embedded::is_annotation_attachment(&n)) {
        return;
    }
    match mcap::read::parse_record(op::ATTACHMENT, body) {
        Ok(records::Record::Attachment { header, data, .. }) => {
            reg.annotation_attachments.push(AttachmentBytes {
                name: header.name,
                media_type: header.media_type,
                data: data.into_owned(),
            })
        }
        Ok(_) => {}
        Err(e) => reg.warnings.push(format!(
            "the attachment record at byte {at} cannot be read ({e}); it was ignored"
        )),
    }
}

/// Attachments between the records of the data section, found by walking its top-level records (chunks are
/// skipped by their length, so only their headers are touched). For files read through the chunk index.
fn scan_attachments(reg: &mut Registry, bytes: &[u8]) {
    let mut pos = MAGIC.len();
    while let Ok(Some((opcode, body, next))) = next_record(bytes, pos) {
        match opcode {
            op::ATTACHMENT => read_attachment(reg, pos, body),
            op::DATA_END | op::FOOTER => break,
            _ => {}
        }
        pos = next;
    }
}

/// Chunk jobs from the summary's chunk indexes, when they are all consistent with the file.
fn indexed_jobs<'a>(
    bytes: &'a [u8],
    summary: &mcap::read::Summary,
    until: Option<u64>,
) -> Result<Vec<Job<'a>>, String> {
    let mut idx: Vec<&records::ChunkIndex> = summary
        .chunk_indexes
        .iter()
        .filter(|c| until.is_none_or(|u| c.message_start_time <= u))
        .collect();
    idx.sort_by_key(|c| c.chunk_start_offset);
    let mut jobs = Vec::with_capacity(idx.len());
    for c in idx {
        let start = c.chunk_start_offset as usize;
        let end = c
            .chunk_start_offset
            .checked_add(c.chunk_length)
            .filter(|&e| e <= bytes.len() as u64)
            .ok_or_else(|| format!("chunk index points past the end of the file (byte {start})"))?
            as usize;
        if end < start + 9 || bytes[start] != op::CHUNK {
            return Err(format!(
                "chunk index does not point at a chunk (byte {start})"
            ));
        }
        let len = LE::read_u64(&bytes[start + 1..start + 9]) as usize;
        if start + 9 + len != end {
            return Err(format!(
                "chunk index length disagrees with the chunk at byte {start}"
            ));
        }
        jobs.push(Job::Chunk {
            offset: start,
            body: &bytes[start + 9..end],
            truncated: false,
        });
    }
    Ok(jobs)
}

/// Read every stream of an MCAP file. `progress` receives the fraction of the file processed (0..=1).
pub fn read_mcap(src: Source<'_>, progress: &mut dyn FnMut(f64)) -> Result<ReadOutput, ReadError> {
    read_inner(src, None, progress).map(Option::unwrap_or_default)
}

/// Read only the chunks that start within `window_ns` of the file's first message: a quick first look at a long
/// recording while the whole file loads. `None` when that would not be quicker than [`read_mcap`]: the file has
/// no usable chunk index (a linear scan cannot skip ahead), or every chunk starts in the window. The output has
/// no content hash (`content_hash` is empty), and its streams end where the last chunk read ends.
pub fn read_mcap_first(
    src: Source<'_>,
    window_ns: u64,
    progress: &mut dyn FnMut(f64),
) -> Result<Option<ReadOutput>, ReadError> {
    read_inner(src, Some(window_ns), progress)
}

/// [`read_mcap`] (`first: None`, always `Some`) or [`read_mcap_first`].
fn read_inner(
    src: Source<'_>,
    first: Option<u64>,
    progress: &mut dyn FnMut(f64),
) -> Result<Option<ReadOutput>, ReadError> {
    let bytes = src.bytes;
    if bytes.is_empty() {
        return Err(ReadError::Empty);
    }
    if !bytes.starts_with(MAGIC) {
        return Err(ReadError::BadMagic {
            found: hex_prefix(bytes),
        });
    }
    let mut reg = Registry::default();
    let mut out = ReadOutput::default();
    if let Ok(Some((op::HEADER, body, _))) = next_record(bytes, MAGIC.len())
        && super::guard::fields_fit(op::HEADER, body).is_ok()
        && let Ok(records::Record::Header(h)) = mcap::read::parse_record(op::HEADER, body)
    {
        out.profile = h.profile;
    }
    let ends_with_magic = bytes.len() >= 2 * MAGIC.len() && bytes.ends_with(MAGIC);
    let summary = if ends_with_magic {
        match super::guard::summary_fits(bytes, MAGIC.len())
            .map_err(|e| e.to_string())
            .and_then(|()| mcap::read::Summary::read(bytes).map_err(|e| e.to_string()))
        {
            Ok(s) => s,
            Err(e) => {
                reg.warnings.push(format!(
                    "the summary section cannot be read ({e}); the file was scanned from the start instead"
                ));
                None
            }
        }
    } else {
        None
    };
    let mut jobs = Jobs::Linear(LinearScan::new(bytes));
    // Whether schema and channel records inside chunks must be read: not when a summary lists every channel.
    let mut register_from_chunks = true;
    if let Some(summary) = &summary {
        if let Some(stats) = &summary.stats {
            // The counts only size allocations; a corrupt count must not ask for more than the file could hold
            // (a message record takes at least 31 bytes; allow 16× compression).
            let cap = (bytes.len() as u64 / 31).saturating_mul(16);
            reg.expected = stats
                .channel_message_counts
                .iter()
                .map(|(&k, &v)| (k, v.min(cap)))
                .collect();
        }
        if !summary.chunk_indexes.is_empty() {
            let until = first.map(|w| {
                summary
                    .chunk_indexes
                    .iter()
                    .map(|c| c.message_start_time)
                    .min()
                    .unwrap_or(0)
                    .saturating_add(w)
            });
            match indexed_jobs(bytes, summary, until) {
                Ok(list) => {
                    if first.is_some() {
                        let total = summary.chunk_indexes.len();
                        if list.len() >= total {
                            return Ok(None);
                        }
                        // Reserve for the part read, not the whole file.
                        for v in reg.expected.values_mut() {
                            *v = (*v as u128 * (list.len() as u128 + 1) / total as u128) as u64;
                        }
                    }
                    let mut schemas: Vec<_> = summary.schemas.values().collect();
                    schemas.sort_by_key(|s| s.id);
                    for s in schemas {
                        reg.add_schema(s.id, s.name.clone(), s.encoding.clone(), &s.data);
                    }
                    let mut channels: Vec<_> = summary.channels.values().collect();
                    channels.sort_by_key(|c| c.id);
                    for c in channels {
                        reg.add_channel(records::Channel {
                            id: c.id,
                            schema_id: c.schema.as_ref().map(|s| s.id).unwrap_or(0),
                            topic: c.topic.clone(),
                            message_encoding: c.message_encoding.clone(),
                            metadata: c.metadata.clone(),
                        });
                    }
                    jobs = Jobs::Indexed(list.into_iter());
                    // Metadata records sit outside chunks; the summary's metadata indexes point at them.
                    for mi in &summary.metadata_indexes {
                        let at = mi.offset as usize;
                        match next_record(bytes, at) {
                            Ok(Some((op::METADATA, body, _))) => read_metadata(&mut reg, at, body),
                            _ => reg.warnings.push(format!(
                                "the metadata index `{}` points at byte {at}, where there is no metadata \
                                 record; it was ignored",
                                mi.name
                            )),
                        }
                    }
                    register_from_chunks = summary.channels.is_empty()
                        || summary
                            .stats
                            .as_ref()
                            .is_some_and(|s| s.channel_count as usize != summary.channels.len());
                }
                Err(e) => reg.warnings.push(format!(
                    "the summary's {e}; the file was scanned from the start instead"
                )),
            }
        }
    }
    if first.is_some() && matches!(jobs, Jobs::Linear(_)) {
        return Ok(None);
    }

    let window = (rayon::current_num_threads() * 4).max(4);
    // The content hash is computed window by window while the window's pages are resident anyway.
    let mut hasher = Sha256::new();
    let mut hashed = 0usize;
    let mut unsupported: BTreeMap<String, usize> = BTreeMap::new();
    let mut skipped: BTreeMap<u16, usize> = BTreeMap::new();
    let mut released = 0usize;
    progress(0.0);
    loop {
        let mut batch: Vec<Job<'_>> = Vec::with_capacity(window);
        while batch.len() < window {
            match jobs.next_job(&mut reg) {
                Some(j) => batch.push(j),
                None => break,
            }
        }
        if batch.is_empty() {
            break;
        }
        let end = batch.last().map(|j| j.end()).unwrap_or(0);
        let to_hash = if first.is_some() {
            &[][..]
        } else {
            &bytes[hashed.min(end)..end]
        };
        let results: Vec<Result<JobResult, UnpackError>> = if register_from_chunks {
            // Schema and channel records inside chunks must be registered, in file order, before the
            // messages are decoded: decompress all, register, then decode.
            let unpacked: Vec<Result<Unpacked<'_>, UnpackError>> =
                batch.par_iter().map(|j| unpack(*j)).collect();
            for u in unpacked.iter().flatten() {
                if u.in_chunk {
                    register_records(&mut reg, &u.records);
                }
            }
            let decoders = &reg.decoders;
            let ((), results) = rayon::join(
                || hasher.update(to_hash),
                || {
                    unpacked
                        .into_par_iter()
                        .map(|u| u.map(|u| decode_job(&u, decoders)))
                        .collect()
                },
            );
            results
        } else {
            // Every channel is known: each task decodes its chunk right after decompressing it, while the
            // data is still in the core's cache.
            let decoders = &reg.decoders;
            let ((), results) = rayon::join(
                || hasher.update(to_hash),
                || {
                    batch
                        .par_iter()
                        .map(|j| unpack(*j).map(|u| decode_job(&u, decoders)))
                        .collect()
                },
            );
            results
        };
        hashed = hashed.max(end);
        let mut ok = Vec::with_capacity(results.len());
        for r in results {
            match r {
                Ok(r) => ok.push(r),
                Err(UnpackError::Compression(name)) => *unsupported.entry(name).or_insert(0) += 1,
                Err(UnpackError::Other(msg)) => reg
                    .warnings
                    .push(format!("{msg}; its messages were skipped")),
            }
        }
        let results = ok;
        for r in results {
            if let Some(p) = r.problem {
                reg.warnings.push(p);
            }
            for (ch, n) in r.skipped {
                *skipped.entry(ch).or_insert(0) += n;
            }
            for b in r.batches {
                if let Some(dec) = reg.decoders.get(b.channel as usize).and_then(|d| d.clone()) {
                    reg.streams[dec.stream].append(b);
                }
            }
            for (i, frame, fallback) in r.image_frames {
                let acc = &mut reg.images[i];
                acc.stamp_fallbacks += usize::from(fallback);
                acc.stream.frames.push(frame);
            }
            for (i, log_time, data) in r.annotation_messages {
                reg.annotation_topics[i].messages.push((log_time, data));
            }
        }
        let start = batch.first().map(|j| j.start()).unwrap_or(0);
        if let Some(map) = src.map
            && end > released.max(start)
        {
            // SAFETY: the map is a read-only, shared (MAP_SHARED) mapping of the file. MADV_DONTNEED only
            // drops its resident pages; their contents stay what the file holds and are faulted back in if
            // touched again, so slices into the range stay valid. This releases the memory of the window
            // just decoded (its decompressed data and batches were dropped above).
            let from = released.max(start);
            unsafe {
                let _ = map.unchecked_advise_range(
                    memmap2::UncheckedAdvice::DontNeed,
                    from,
                    end - from,
                );
            }
            released = end;
        }
        progress((end as f64 / bytes.len() as f64).min(1.0));
    }
    if first.is_none() {
        hasher.update(&bytes[hashed.min(bytes.len())..]);
        out.content_hash = hex::encode(hasher.finalize());
    }
    if let Jobs::Linear(scan) = &jobs {
        if scan.clean_end && !ends_with_magic {
            reg.warnings.push(
                "the file is truncated after its data section (the summary or footer is missing); every message \
                 was read"
                    .to_string(),
            );
        }
        if !scan.clean_end {
            let at = scan.cut_at.unwrap_or(bytes.len());
            let what = if scan.lost_message_at.is_some() {
                "inside a message record (that message is lost)".to_string()
            } else if scan.cut_at.is_some() && at + 9 <= bytes.len() && bytes[at] == op::CHUNK {
                "inside a chunk (its complete messages were kept)".to_string()
            } else if scan.cut_at.is_some() {
                "inside a record".to_string()
            } else {
                "without a data-end record or footer".to_string()
            };
            reg.warnings.push(format!(
                "the file is truncated: it ends at byte {} {what}; every complete message before that was kept",
                at
            ));
        }
    }
    for (name, n) in unsupported {
        reg.warnings.push(format!(
            "{n} chunks use compression `{name}`, which is not supported (zstd, lz4 or none); their messages \
             were skipped"
        ));
    }
    for (ch, n) in skipped {
        if !reg.channel_topics.contains_key(&ch) {
            reg.warnings.push(format!(
                "{n} messages refer to channel {ch}, which the file does not define; skipped"
            ));
        }
    }
    if let Jobs::Indexed(_) = &jobs {
        scan_attachments(&mut reg, bytes);
    }
    out.channels = reg.channel_topics.len() - reg.annotation_topics.len();
    let Registry {
        streams,
        warnings,
        metadata,
        annotation_topics,
        annotation_attachments,
        images,
        ..
    } = reg;
    for mut acc in images {
        let name = acc.stream.name.clone();
        if acc.stamp_fallbacks > 0 {
            out.warnings.push(format!(
                    "topic {name}: the image timestamp is zero or more than 1 h from the log time in {} of {} messages; their log time is used instead",
                    acc.stamp_fallbacks,
                    acc.stream.frames.len()
            ));
        }
        // Frames in time order (a stable sort keeps file order for equal times).
        acc.stream.frames.sort_by_key(|f| f.time_ns);
        out.images.push(acc.stream);
    }
    out.warnings.splice(0..0, warnings);
    out.metadata = metadata;
    out.annotation_topics = annotation_topics;
    out.annotation_attachments = annotation_attachments;
    for acc in streams {
        let s = acc.finish(&mut out.warnings);
        out.streams.push(s);
    }
    // A stream hours away from the rest changes the session's whole time line: its warnings come first (the
    // TUI shows the first few warnings when a session opens).
    let outliers = crate::session::timeline::drop_outlier_streams(&mut out.streams);
    out.warnings.splice(0..0, outliers);
    progress(1.0);
    Ok(Some(out))
}
