//! Copying an MCAP recording and adding an annotation to the copy (`surgemark export mcap`); the layout of what
//! is added is [`crate::annotate::embedded`].
//!
//! The copy is made record by record with the `mcap` crate: every schema, channel (same ids, metadata), message
//! (same channel, sequence, log and publish time, payload bytes), attachment, metadata record and private record
//! (opcode ≥ 0x80) of the input is written to the output in file order, with the input's profile and library. The
//! records that describe the file's layout — chunks, message, chunk, attachment and metadata indexes, statistics,
//! summary offsets, CRCs — are made anew by the writer: the output is chunked when the input is, with the
//! compression of the input's first chunk, but its chunk boundaries are its own. Private records are written
//! outside chunks. Then the annotation is appended: one channel per track with a message per segment, the
//! annotation file's bytes as an attachment, and a metadata record.
//!
//! An input that already carries an annotation of the same annotator (it was exported before) has those records
//! replaced: its annotation channels and their messages, its annotation attachment and its metadata record are
//! not copied. Other annotators' embedded annotations are copied like any other record.
//!
//! The input must be a complete, readable MCAP file: a damaged record (truncation, a bad CRC) is an error naming
//! the file and the record, since the copy could not be faithful. The output is written to a temporary file next
//! to it and renamed into place when complete.

use super::read::next_record;
use crate::annotate::Annotation;
use crate::annotate::embedded::{self, EmbedError};
use crate::annotate::store;
use crate::session::load::hash_bytes;
use mcap::records::{self, MessageHeader, Record, op};
use std::collections::HashSet;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Why an annotated copy could not be made.
#[derive(Debug, thiserror::Error)]
pub enum AnnotatedError {
    #[error("cannot {what} {path}: {source}")]
    Io {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} already exists: pass --force to replace it, or choose another --out")]
    Exists { path: PathBuf },
    #[error(
        "{path}: the output would replace the recording it is copied from; choose another --out"
    )]
    SameFile { path: PathBuf },
    #[error("{path} is empty (0 bytes), not an MCAP recording")]
    Empty { path: PathBuf },
    #[error(
        "{path}: record {index} cannot be read ({source}); only complete, undamaged MCAP files can be copied \
         faithfully"
    )]
    Read {
        path: PathBuf,
        /// 1-based number of the top-level record (records inside a chunk count as their chunk's).
        index: usize,
        #[source]
        source: mcap::McapError,
    },
    #[error(
        "{path}: record {index}: a message on channel {channel} comes before any channel record with that id \
         (not valid MCAP)"
    )]
    UnknownChannel {
        path: PathBuf,
        index: usize,
        channel: u16,
    },
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    #[error(transparent)]
    Embed(#[from] EmbedError),
}

/// The annotation to add.
#[derive(Debug, Clone, Copy)]
pub struct Embed<'a> {
    pub annotation: &'a Annotation,
    /// The annotation file's exact bytes (they become the attachment).
    pub file_bytes: &'a [u8],
    /// The annotation file, for messages.
    pub file: &'a Path,
    /// When the input is a conversion of another recording (a ROS 1 bag written as MCAP): that recording's
    /// file name and content hash, which the metadata record names instead of the input's.
    pub converted_from: Option<(&'a str, &'a str)>,
}

/// What a copy did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CopyReport {
    /// Hex SHA-256 of the input (the `recording_hash` of the metadata record).
    pub recording_hash: String,
    pub schemas: usize,
    pub channels: usize,
    pub messages: u64,
    pub attachments: usize,
    pub metadata: usize,
    pub private_records: usize,
    /// Chunk compression of the output (`zstd`, `lz4`, empty for none); `None` when unchunked.
    pub compression: Option<String>,
    /// Records of an earlier embedded annotation of the same annotator that were not copied.
    pub replaced: Vec<String>,
    /// Records that could not be copied (unknown opcodes below 0x80), described.
    pub skipped: Vec<String>,
    /// Added: annotation channels and their messages.
    pub added_channels: usize,
    pub added_messages: usize,
}

fn io<'p>(
    what: &'static str,
    path: &'p Path,
) -> impl FnOnce(std::io::Error) -> AnnotatedError + 'p {
    move |source| AnnotatedError::Io {
        what,
        path: path.to_path_buf(),
        source,
    }
}

/// The folder of `path` ("." for a bare file name).
fn folder(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// Whether `a` and `b` name the same file (`b` need not exist).
fn same_file(a: &Path, b: &Path) -> bool {
    let Ok(a) = a.canonicalize() else {
        return false;
    };
    let b = match b.canonicalize() {
        Ok(b) => b,
        Err(_) => match (folder(b).canonicalize(), b.file_name()) {
            (Ok(d), Some(n)) => d.join(n),
            _ => return false,
        },
    };
    a == b
}

/// Profile and library of the header, and whether and how the data section is chunked (the first chunk's
/// compression).
struct Layout {
    profile: String,
    library: String,
    compression: Option<String>,
}

fn layout(bytes: &[u8]) -> Layout {
    let mut l = Layout {
        profile: String::new(),
        library: String::new(),
        compression: None,
    };
    let mut pos = mcap::MAGIC.len();
    while let Ok(Some((opcode, body, next))) = next_record(bytes, pos) {
        match opcode {
            op::HEADER => {
                if let Ok(Record::Header(h)) = mcap::parse_record(op::HEADER, body) {
                    l.profile = h.profile;
                    l.library = h.library;
                }
            }
            op::CHUNK => {
                // Chunk: start, end, uncompressed size (u64 each), crc (u32), compression (u32 length + text).
                if let Some(n) = body.get(28..32) {
                    let n = u32::from_le_bytes([n[0], n[1], n[2], n[3]]) as usize;
                    if let Some(c) = body.get(32..32 + n) {
                        l.compression = Some(String::from_utf8_lossy(c).into_owned());
                    }
                }
                break;
            }
            op::DATA_END | op::FOOTER => break,
            _ => {}
        }
        pos = next;
    }
    l
}

/// The annotator an annotation channel belongs to (its metadata, else the topic).
fn channel_annotator(ch: &records::Channel) -> Option<String> {
    if !embedded::is_annotation_topic(&ch.topic) {
        return None;
    }
    if let Some(a) = ch.metadata.get(embedded::KEY_ANNOTATOR) {
        return Some(a.clone());
    }
    let rest = ch.topic.strip_prefix(embedded::TOPIC_PREFIX)?;
    Some(rest.split_once('/').map_or(rest, |(a, _)| a).to_string())
}

struct Copier<'a, W: Write + std::io::Seek> {
    w: mcap::Writer<W>,
    input: &'a Path,
    out: &'a Path,
    annotator: &'a str,
    /// Channels of the replaced annotation: neither they nor their messages are copied.
    dropped: HashSet<u16>,
    /// Channel ids written so far.
    known: HashSet<u16>,
    known_schemas: HashSet<u16>,
    first_log_time: Option<u64>,
    report: CopyReport,
}

impl<W: Write + std::io::Seek> Copier<'_, W> {
    fn write_err(&self) -> impl FnOnce(mcap::McapError) -> AnnotatedError + '_ {
        move |source| AnnotatedError::Write {
            path: self.out.to_path_buf(),
            source,
        }
    }

    /// Copy one record (top-level, or from inside a chunk); `index` numbers the top-level record.
    fn copy(&mut self, rec: Record<'_>, index: usize) -> Result<(), AnnotatedError> {
        match rec {
            Record::Schema { header, data } => {
                self.w
                    .add_schema_with_id(header.id, &header.name, &header.encoding, &data)
                    .map_err(self.write_err())?;
                if self.known_schemas.insert(header.id) {
                    self.report.schemas += 1;
                }
            }
            Record::Channel(ch) => {
                if channel_annotator(&ch).as_deref() == Some(self.annotator) {
                    if self.dropped.insert(ch.id) {
                        self.report
                            .replaced
                            .push(format!("channel {} ({})", ch.id, ch.topic));
                    }
                    return Ok(());
                }
                self.w
                    .add_channel_with_id(
                        ch.id,
                        ch.schema_id,
                        &ch.topic,
                        &ch.message_encoding,
                        &ch.metadata,
                    )
                    .map_err(self.write_err())?;
                if self.known.insert(ch.id) {
                    self.report.channels += 1;
                }
            }
            Record::Message { header, data } => {
                if self.dropped.contains(&header.channel_id) {
                    return Ok(());
                }
                if !self.known.contains(&header.channel_id) {
                    return Err(AnnotatedError::UnknownChannel {
                        path: self.input.to_path_buf(),
                        index,
                        channel: header.channel_id,
                    });
                }
                self.first_log_time = Some(
                    self.first_log_time
                        .map_or(header.log_time, |t| t.min(header.log_time)),
                );
                self.w
                    .write_to_known_channel(&header, &data)
                    .map_err(self.write_err())?;
                self.report.messages += 1;
            }
            Record::Attachment { header, data, .. } => {
                if embedded::is_annotation_attachment(&header.name)
                    && store::annotator_of(Path::new(&header.name)).as_deref()
                        == Some(self.annotator)
                {
                    self.report
                        .replaced
                        .push(format!("attachment {}", header.name));
                    return Ok(());
                }
                self.w
                    .attach(&mcap::Attachment {
                        log_time: header.log_time,
                        create_time: header.create_time,
                        name: header.name,
                        media_type: header.media_type,
                        data,
                    })
                    .map_err(self.write_err())?;
                self.report.attachments += 1;
            }
            Record::Metadata(m) => {
                if m.name == embedded::metadata_name(self.annotator) {
                    self.report.replaced.push(format!("metadata {}", m.name));
                    return Ok(());
                }
                self.w.write_metadata(&m).map_err(self.write_err())?;
                self.report.metadata += 1;
            }
            Record::Unknown { opcode, data } if opcode >= 0x80 => {
                self.w
                    .write_private_record(opcode, &data, Default::default())
                    .map_err(self.write_err())?;
                self.report.private_records += 1;
            }
            Record::Unknown { opcode, data } => self.report.skipped.push(format!(
                "record {index}: opcode 0x{opcode:02x} ({} bytes) is not defined by the MCAP version this \
                 surgemark reads",
                data.len()
            )),
            // Layout records (header, chunk, indexes, statistics, summary offsets, data end, footer) are made anew.
            _ => {}
        }
        Ok(())
    }

    /// Append the annotation: channels and messages, the attachment, the metadata record.
    fn add(&mut self, embed: &Embed<'_>, recording: &str) -> Result<(), AnnotatedError> {
        let a = embed.annotation;
        let plans = embedded::plan_channels(a, embed.file)?;
        let schema = self
            .w
            .add_schema(
                embedded::SCHEMA_NAME,
                "jsonschema",
                embedded::SCHEMA.as_bytes(),
            )
            .map_err(self.write_err())?;
        for p in plans {
            let id = self
                .w
                .add_channel(schema, &p.topic, "json", &p.metadata)
                .map_err(self.write_err())?;
            self.report.added_channels += 1;
            for m in &p.messages {
                let header = MessageHeader {
                    channel_id: id,
                    sequence: m.sequence,
                    log_time: m.log_time,
                    publish_time: m.log_time,
                };
                self.w
                    .write_to_known_channel(&header, &m.data)
                    .map_err(self.write_err())?;
                self.report.added_messages += 1;
            }
        }
        // Times of the attachment: the recording's first message (deterministic output: exporting the same
        // inputs twice gives the same file); creation time unknown (0, as the MCAP spec says).
        let t = self.first_log_time.unwrap_or(0);
        self.w
            .attach(&mcap::Attachment {
                log_time: t,
                create_time: 0,
                name: embedded::attachment_name(a),
                media_type: embedded::MEDIA_TYPE.to_string(),
                data: std::borrow::Cow::Borrowed(embed.file_bytes),
            })
            .map_err(self.write_err())?;
        self.w
            .write_metadata(&records::Metadata {
                name: embedded::metadata_name(&a.annotator),
                metadata: embedded::metadata_record(a, recording, &self.report.recording_hash),
            })
            .map_err(self.write_err())?;
        Ok(())
    }
}

/// Copy the MCAP file `input` to `out` with `embed` added (see the module docs). An existing `out` is replaced
/// only with `force`; `out` may not be `input`.
pub fn export_annotated(
    input: &Path,
    out: &Path,
    embed: &Embed<'_>,
    force: bool,
) -> Result<CopyReport, AnnotatedError> {
    if same_file(input, out) {
        return Err(AnnotatedError::SameFile {
            path: out.to_path_buf(),
        });
    }
    if out.exists() && !force {
        return Err(AnnotatedError::Exists {
            path: out.to_path_buf(),
        });
    }
    let file = std::fs::File::open(input).map_err(io("read", input))?;
    let len = file.metadata().map_err(io("read", input))?.len();
    if len == 0 {
        return Err(AnnotatedError::Empty {
            path: input.to_path_buf(),
        });
    }
    // SAFETY: a read-only map of a recording that is not modified while it is copied (as in `session::load`).
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(io("read", input))?;
    let bytes: &[u8] = &map;
    let read_err = |index: usize| {
        move |source| AnnotatedError::Read {
            path: input.to_path_buf(),
            index,
            source,
        }
    };
    let reader = mcap::read::LinearReader::new(bytes).map_err(read_err(0))?;
    let l = layout(bytes);
    let compression = match l.compression.as_deref() {
        Some("zstd") => Some(mcap::Compression::Zstd),
        Some("lz4") => Some(mcap::Compression::Lz4),
        _ => None,
    };
    let tmp = tempfile::Builder::new()
        .prefix(&format!(
            ".{}.",
            out.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        ))
        .suffix(".tmp")
        .tempfile_in(folder(out))
        .map_err(io("create a temporary file next to", out))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(0o644))
            .map_err(io("write", out))?;
    }
    let sink = BufWriter::new(tmp.as_file().try_clone().map_err(io("write", out))?);
    let opts = mcap::WriteOptions::new()
        .profile(l.profile)
        .library(l.library)
        .use_chunks(l.compression.is_some())
        .compression(compression);
    let w = opts.create(sink).map_err(|source| AnnotatedError::Write {
        path: out.to_path_buf(),
        source,
    })?;
    let mut c = Copier {
        w,
        input,
        out,
        annotator: &embed.annotation.annotator,
        dropped: HashSet::new(),
        known: HashSet::new(),
        known_schemas: HashSet::new(),
        first_log_time: None,
        report: CopyReport {
            recording_hash: hash_bytes(bytes),
            compression: l.compression.clone(),
            ..CopyReport::default()
        },
    };
    for (i, rec) in reader.enumerate() {
        let index = i + 1;
        match rec.map_err(read_err(index))? {
            Record::Chunk { header, data } => {
                let inner = mcap::read::ChunkReader::new(header, &data).map_err(read_err(index))?;
                for r in inner {
                    c.copy(r.map_err(read_err(index))?, index)?;
                }
            }
            Record::Footer(_) => break,
            rec => c.copy(rec, index)?,
        }
    }
    let recording = match embed.converted_from {
        Some((name, hash)) => {
            c.report.recording_hash = hash.to_string();
            name.to_string()
        }
        None => input
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
    };
    c.add(embed, &recording)?;
    c.w.finish().map_err(|source| AnnotatedError::Write {
        path: out.to_path_buf(),
        source,
    })?;
    let report = std::mem::take(&mut c.report);
    let mut sink = c.w.into_inner();
    sink.flush().map_err(io("write", out))?;
    drop(sink);
    tmp.as_file().sync_all().map_err(io("write", out))?;
    tmp.persist(out).map_err(|e| AnnotatedError::Io {
        what: "rename the temporary file to",
        path: out.to_path_buf(),
        source: e.error,
    })?;
    let _ = store::sync_dir(folder(out));
    Ok(report)
}
