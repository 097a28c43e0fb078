//! Reading ROS 1 bags into column streams, the same streams [`crate::session::mcap::read`] makes of an MCAP.
//!
//! The bag is read from a byte slice (a memory map). An indexed bag (its header's `index_pos` points at the
//! connection and chunk-info records at the end) gives its connections and chunk positions from the index. A bag
//! without a usable index — a recorder that crashed or was killed leaves `index_pos` 0 or the file cut off — is
//! reindexed in memory as `rosbag reindex` does: the records are scanned from the start, connections are taken
//! from the records inside the chunks, and every complete message is kept (an uncompressed chunk cut off keeps
//! its records up to the cut; a cut bz2 or lz4 chunk keeps what decompresses before the cut). That is a warning,
//! not an error.
//!
//! Chunks are decompressed (`none`, `bz2`, `lz4` frames) and decoded in parallel, in windows, and their batches
//! appended in file order, as the MCAP reader does. Each connection's `message_definition` (the root type's text,
//! then each dependency after a `====` line and `MSG: pkg/Type`) is parsed by [`crate::session::mcap::ros2msg`]
//! and compiled for the ROS 1 serialisation ([`Wire::Ros1`]); several connections on one topic with the same type
//! (two publishers, a node restarted) fill one stream. Latched topics are read like the others: their message is
//! at the time it was recorded.
//!
//! Times: a message's time is its `header.stamp` when sane, else the record's receipt `time`, exactly as the
//! MCAP reader uses the log time ([`crate::session::mcap::read`], "Timestamps"). ROS 1 `time` is two `uint32`;
//! stamps are read as `int32` seconds (as ROS 2 has them), which holds until 2038.
//!
//! Image topics (`sensor_msgs/Image`, `CompressedImage`) are not indexed for the video pane yet: they are skipped
//! with a warning.

use super::record::{self, Cut, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION, OP_MESSAGE};
use crate::session::images::ImageKind;
use crate::session::mcap::cdr::{Columns, Program, Wire};
use crate::session::mcap::read::{
    BatchState, ChannelBatch, ReadOutput, Source, StreamAcc, hex_prefix, message_time, read_partial,
};
use crate::session::mcap::ros2msg::parse_schema;
use byteorder::{ByteOrder, LittleEndian as LE};
use rayon::prelude::*;
use sha2::{Digest, Sha256};
use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::sync::Arc;

/// A chunk may not declare more than this uncompressed size (a corrupt size must not exhaust memory).
const MAX_CHUNK_BYTES: u64 = 4 << 30;
/// Connection ids the reader keeps (writers number them from 0).
const MAX_CONNECTIONS: u32 = 1 << 16;
/// Top-level message records outside chunks are decoded in runs of about this many bytes.
const SEGMENT_BYTES: usize = 4 << 20;

/// A file that cannot be read as a ROS 1 bag at all.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum BagError {
    #[error("the file is empty (0 bytes), not a ROS bag")]
    Empty,
    #[error(
        "not a ROS bag: it starts with {found} instead of the line `#ROSBAG V2.0` (23 52 4f 53 42 41 47 20 56 32 2e 30 0a)"
    )]
    BadMagic { found: String },
    #[error(
        "a ROS bag of format version {version}: only version 2.0 (ROS 1 since C Turtle) can be read; convert it \
         with `rosbag fix` or `rosbag migrate`"
    )]
    Version { version: String },
    #[error("the bag header record at byte 13 is cut off or malformed: the file holds no bag")]
    Header,
}

struct Decoder {
    program: Arc<Program>,
    stream: usize,
}

#[derive(Default)]
struct Registry {
    /// Connection ids seen (registered or skipped).
    known: HashMap<u32, String>,
    decoders: Vec<Option<Arc<Decoder>>>,
    programs: HashMap<(String, Vec<u8>), Result<Arc<Program>, String>>,
    streams: Vec<StreamAcc>,
    /// Messages per connection id from the index (to reserve columns).
    expected: HashMap<u32, u64>,
    warnings: Vec<String>,
}

impl Registry {
    fn program(&mut self, ty: &str, def: &[u8]) -> Result<Arc<Program>, String> {
        let key = (ty.to_string(), def.to_vec());
        if let Some(p) = self.programs.get(&key) {
            return p.clone();
        }
        let res = if def.iter().all(|b| b.is_ascii_whitespace()) {
            Err(format!(
                "its connection header has no message definition for type `{ty}`, so its messages cannot be \
                 decoded"
            ))
        } else {
            std::str::from_utf8(def)
                .map_err(|e| format!("its message definition is not UTF-8 ({e})"))
                .and_then(|text| {
                    parse_schema(ty, text).map_err(|e| {
                        format!("the message definition of `{ty}` in its connection header cannot be parsed: {e}")
                    })
                })
                .and_then(|schema| {
                    Program::compile_for(&schema, Wire::Ros1)
                        .map_err(|e| format!("type `{ty}` cannot be decoded: {e}"))
                })
                .map(Arc::new)
        };
        self.programs.insert(key, res.clone());
        res
    }

    /// Register a connection record (its header and its data, the connection header).
    fn add_connection(&mut self, at: usize, header: &[u8], data: &[u8]) {
        let Some(id) = record::u32_field(header, b"conn") else {
            self.warnings.push(format!(
                "the connection record at byte {at} has no `conn` id; skipped"
            ));
            return;
        };
        if self.known.contains_key(&id) {
            return;
        }
        let text = |name: &[u8]| {
            record::field(data, name)
                .or_else(|| record::field(header, name))
                .map(|v| String::from_utf8_lossy(v).into_owned())
        };
        let topic = text(b"topic").unwrap_or_default();
        self.known.insert(id, topic.clone());
        let Some(ty) = text(b"type") else {
            self.warnings.push(format!(
                "topic {topic}: connection {id} (record at byte {at}) names no message type; skipped"
            ));
            return;
        };
        if id >= MAX_CONNECTIONS {
            self.warnings.push(format!(
                "topic {topic}: connection id {id} is beyond the {MAX_CONNECTIONS} connections read; skipped"
            ));
            return;
        }
        if ImageKind::of_schema(&ty).is_some() {
            self.warnings.push(format!(
                "topic {topic}: image messages ({ty}) in ROS 1 bags are not shown yet; channel skipped"
            ));
            return;
        }
        let def = record::field(data, b"message_definition").unwrap_or_default();
        let program = match self.program(&ty, def) {
            Ok(p) => p,
            Err(e) => {
                self.warnings.push(format!(
                    "topic {topic}: connection {id} (record at byte {at}): {e}; channel skipped"
                ));
                return;
            }
        };
        let stream = match self.streams.iter().position(|s| s.topic() == topic) {
            Some(i) if self.streams[i].schema() == ty => i,
            Some(i) => {
                self.warnings.push(format!(
                    "topic {topic}: connection {id} has type `{ty}`, another connection on the topic `{}`; \
                     connection {id} skipped",
                    self.streams[i].schema()
                ));
                return;
            }
            None => {
                self.streams.push(StreamAcc::new(
                    &topic,
                    &ty,
                    Some(&program),
                    program.has_stamp,
                ));
                self.streams.len() - 1
            }
        };
        self.streams[stream].reserve(self.expected.get(&id).copied().unwrap_or(0) as usize);
        let id = id as usize;
        if self.decoders.len() <= id {
            self.decoders.resize_with(id + 1, || None);
        }
        self.decoders[id] = Some(Arc::new(Decoder { program, stream }));
    }
}

/// A unit of work: a chunk, or a run of message records outside chunks.
#[derive(Clone, Copy)]
enum Job<'a> {
    Chunk {
        offset: usize,
        header: &'a [u8],
        data: &'a [u8],
        /// The file ends inside the chunk's data.
        truncated: bool,
    },
    Plain {
        offset: usize,
        records: &'a [u8],
    },
}

impl Job<'_> {
    /// Where (in the file) the job's bytes end.
    fn end(&self) -> usize {
        match self {
            Job::Chunk {
                offset,
                header,
                data,
                ..
            } => offset + 8 + header.len() + data.len(),
            Job::Plain { offset, records } => offset + records.len(),
        }
    }
}

struct Unpacked<'a> {
    records: Cow<'a, [u8]>,
    offset: usize,
    in_chunk: bool,
    partial: bool,
}

enum UnpackError {
    Compression(String),
    Other(String),
}

fn unpack(job: Job<'_>) -> Result<Unpacked<'_>, UnpackError> {
    let (offset, header, data, truncated) = match job {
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
            header,
            data,
            truncated,
        } => (offset, header, data, truncated),
    };
    let here = format!("chunk at byte {offset}");
    let compression = record::field(header, b"compression")
        .map(|c| String::from_utf8_lossy(c).into_owned())
        .unwrap_or_default();
    let Some(size) = record::u32_field(header, b"size") else {
        return Err(UnpackError::Other(format!(
            "{here}: its header has no `size` field"
        )));
    };
    let limit = MAX_CHUNK_BYTES.min(((data.len() as u64).saturating_mul(4000)).max(64 << 20));
    if size as u64 > limit {
        return Err(UnpackError::Other(format!(
            "{here}: it declares an implausible uncompressed size of {size} bytes for {} bytes",
            data.len()
        )));
    }
    let cap = size as usize;
    let records: Cow<[u8]> = match compression.as_str() {
        "none" => Cow::Borrowed(data),
        "bz2" if truncated => Cow::Owned(read_partial(bzip2::read::BzDecoder::new(data), cap)),
        "bz2" => {
            let mut out = Vec::with_capacity(cap);
            match bzip2::read::BzDecoder::new(data).read_to_end(&mut out) {
                Ok(_) => Cow::Owned(out),
                Err(e) => {
                    return Err(UnpackError::Other(format!(
                        "{here}: bz2 decompression failed ({e})"
                    )));
                }
            }
        }
        "lz4" if truncated => Cow::Owned(match lz4::Decoder::new(data) {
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
    if !truncated && records.len() != cap {
        return Err(UnpackError::Other(format!(
            "{here}: it decompresses to {} bytes but declares {size}",
            records.len()
        )));
    }
    Ok(Unpacked {
        records,
        offset,
        in_chunk: true,
        partial: truncated,
    })
}

#[derive(Default)]
struct JobResult {
    batches: Vec<ChannelBatch>,
    /// Messages of connections that are not registered (or skipped): id → count.
    skipped: HashMap<u32, usize>,
    problem: Option<String>,
}

/// Register the connection records inside unpacked chunk records (the scan of a bag without an index).
fn register_records(reg: &mut Registry, u: &Unpacked<'_>) {
    let mut pos = 0;
    while let Ok(Some(r)) = record::next_record(&u.records, pos) {
        if record::op(r.header) == Some(OP_CONNECTION) {
            reg.add_connection(u.offset, r.header, r.data);
        }
        pos = r.end;
    }
}

fn decode_job(u: &Unpacked<'_>, decoders: &[Option<Arc<Decoder>>]) -> JobResult {
    let buf: &[u8] = &u.records;
    let mut res = JobResult::default();
    let mut slot_of: Vec<u32> = vec![u32::MAX; decoders.len()];
    let mut pos = 0usize;
    loop {
        let r = match record::next_record(buf, pos) {
            Ok(Some(r)) => r,
            Ok(None) => break,
            Err(_) => {
                if !u.partial {
                    res.problem = Some(if u.in_chunk {
                        format!(
                            "chunk at byte {}: the record at byte {pos} of its data runs past the end of the \
                             chunk; the rest of the chunk was skipped",
                            u.offset
                        )
                    } else {
                        format!(
                            "the record at byte {} runs past the end of its data; the rest was skipped",
                            u.offset + pos
                        )
                    });
                }
                break;
            }
        };
        pos = r.end;
        let (op, conn, time) = record::message_fields(r.header);
        if op != Some(OP_MESSAGE) {
            continue;
        }
        let (Some(conn), Some(time)) = (conn, time) else {
            res.problem = Some(format!(
                "a message record without `conn` or `time` (at byte {} of {}); skipped",
                pos,
                if u.in_chunk {
                    format!("the chunk at byte {}", u.offset)
                } else {
                    "the file".to_string()
                }
            ));
            continue;
        };
        let Some(dec) = decoders.get(conn as usize).and_then(|d| d.as_ref()) else {
            *res.skipped.entry(conn).or_insert(0) += 1;
            continue;
        };
        let slot = match slot_of[conn as usize] {
            u32::MAX => {
                let mut cols = Columns::new();
                let map = dec.program.new_colmap(&mut cols);
                res.batches.push(ChannelBatch {
                    channel: conn as u16,
                    cols,
                    state: BatchState::Cdr(map),
                    ts: Vec::new(),
                    seen: 0,
                    stamp_fallbacks: 0,
                    errors: 0,
                    first_error: None,
                });
                slot_of[conn as usize] = (res.batches.len() - 1) as u32;
                res.batches.len() - 1
            }
            s => s as usize,
        };
        let b = &mut res.batches[slot];
        let index = b.seen;
        b.seen += 1;
        let BatchState::Cdr(map) = &mut b.state else {
            continue;
        };
        match dec.program.decode(r.data, map, &mut b.cols) {
            Ok(d) => {
                let stamp = d.stamp.map(|(s, n)| s as i64 * 1_000_000_000 + n as i64);
                let (t, fallback) = message_time(stamp, time);
                b.stamp_fallbacks += usize::from(fallback);
                b.ts.push(t);
            }
            Err(e) => {
                b.errors += 1;
                if b.first_error.is_none() {
                    b.first_error = Some((index, format!("(receipt time {time} ns): {e}")));
                }
            }
        }
    }
    res
}

/// Where the file is cut, when a scan reached a record that runs past its end.
struct ScanEnd {
    at: usize,
    in_chunk: bool,
}

/// Yields the jobs of a bag by scanning its records (a bag without a usable index).
struct Scan<'a> {
    bytes: &'a [u8],
    pos: usize,
    seg: Option<(usize, usize)>,
    pending: Option<Job<'a>>,
    done: bool,
    cut: Option<ScanEnd>,
}

impl<'a> Scan<'a> {
    fn take_seg(&mut self) -> Option<Job<'a>> {
        self.seg.take().map(|(s, e)| Job::Plain {
            offset: s,
            records: &self.bytes[s..e],
        })
    }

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
            let at = self.pos;
            match record::next_record(bytes, at) {
                Ok(None) => self.done = true,
                Err(cut) => {
                    self.done = true;
                    // A chunk whose header is whole gives what its data holds up to the cut.
                    if let Cut::Data { .. } = cut
                        && let Some(hlen) = bytes.get(at..at + 4).map(LE::read_u32)
                    {
                        let header = &bytes[at + 4..at + 4 + hlen as usize];
                        if record::op(header) == Some(OP_CHUNK) {
                            self.cut = Some(ScanEnd { at, in_chunk: true });
                            let job = Job::Chunk {
                                offset: at,
                                header,
                                data: &bytes[at + 8 + hlen as usize..],
                                truncated: true,
                            };
                            return Some(self.after_seg(job));
                        }
                    }
                    self.cut = Some(ScanEnd {
                        at,
                        in_chunk: false,
                    });
                }
                Ok(Some(r)) => {
                    self.pos = r.end;
                    match record::op(r.header) {
                        Some(OP_CHUNK) => {
                            let job = Job::Chunk {
                                offset: at,
                                header: r.header,
                                data: r.data,
                                truncated: false,
                            };
                            return Some(self.after_seg(job));
                        }
                        Some(OP_MESSAGE) => {
                            let (s, _) = *self.seg.get_or_insert((at, r.end));
                            self.seg = Some((s, r.end));
                            if r.end - s >= SEGMENT_BYTES {
                                return self.take_seg();
                            }
                        }
                        Some(OP_CONNECTION) => reg.add_connection(at, r.header, r.data),
                        _ => {}
                    }
                }
            }
        }
    }
}

enum Jobs<'a> {
    Scan(Scan<'a>),
    Indexed(std::vec::IntoIter<Job<'a>>),
}

impl<'a> Jobs<'a> {
    fn next_job(&mut self, reg: &mut Registry) -> Option<Job<'a>> {
        match self {
            Jobs::Scan(s) => s.next_job(reg),
            Jobs::Indexed(it) => it.next(),
        }
    }
}

/// What the index at the end of an indexed bag gives.
struct Index<'a> {
    /// `(record offset, record header, connection header)` of each connection.
    connections: Vec<(usize, &'a [u8], &'a [u8])>,
    chunks: Vec<Job<'a>>,
    expected: HashMap<u32, u64>,
}

/// The index at `index_pos`, when it is consistent with the header's counts and every chunk it lists is whole.
fn read_index(
    bytes: &[u8],
    index_pos: u64,
    conn_count: u32,
    chunk_count: u32,
) -> Result<Index<'_>, String> {
    let mut index = Index {
        connections: Vec::new(),
        chunks: Vec::new(),
        expected: HashMap::new(),
    };
    let mut pos = index_pos as usize;
    let mut chunk_pos = Vec::new();
    loop {
        match record::next_record(bytes, pos) {
            Ok(None) => break,
            Err(_) => {
                return Err(format!(
                    "the index record at byte {pos} runs past the end of the file"
                ));
            }
            Ok(Some(r)) => {
                match record::op(r.header) {
                    Some(OP_CONNECTION) => index.connections.push((pos, r.header, r.data)),
                    Some(OP_CHUNK_INFO) => {
                        let p = record::u64_field(r.header, b"chunk_pos").ok_or_else(|| {
                            format!("the chunk info at byte {pos} has no `chunk_pos`")
                        })?;
                        chunk_pos.push(p);
                        for pair in r.data.chunks_exact(8) {
                            *index.expected.entry(LE::read_u32(&pair[0..4])).or_insert(0) +=
                                LE::read_u32(&pair[4..8]) as u64;
                        }
                    }
                    other => {
                        return Err(format!(
                            "the index holds a record of opcode {} at byte {pos} (only connections and chunk \
                             infos belong there)",
                            other.map_or("(none)".to_string(), |o| format!("{o:#04x}"))
                        ));
                    }
                }
                pos = r.end;
            }
        }
    }
    if index.connections.len() != conn_count as usize || chunk_pos.len() != chunk_count as usize {
        return Err(format!(
            "the index lists {} connections and {} chunks, the bag header {conn_count} and {chunk_count}",
            index.connections.len(),
            chunk_pos.len()
        ));
    }
    chunk_pos.sort_unstable();
    chunk_pos.dedup();
    for p in chunk_pos {
        let at = usize::try_from(p).unwrap_or(usize::MAX);
        match record::next_record(bytes, at) {
            Ok(Some(r))
                if record::op(r.header) == Some(OP_CHUNK) && r.end <= index_pos as usize =>
            {
                index.chunks.push(Job::Chunk {
                    offset: at,
                    header: r.header,
                    data: r.data,
                    truncated: false,
                })
            }
            _ => {
                return Err(format!(
                    "the chunk info for byte {p} does not point at a whole chunk"
                ));
            }
        }
    }
    Ok(index)
}

/// Read every stream of a ROS 1 bag. `progress` receives the fraction of the file processed (0..=1).
pub fn read_bag(src: Source<'_>, progress: &mut dyn FnMut(f64)) -> Result<ReadOutput, BagError> {
    let bytes = src.bytes;
    if bytes.is_empty() {
        return Err(BagError::Empty);
    }
    if !bytes.starts_with(record::MAGIC) {
        if let Some(rest) = bytes.strip_prefix(b"#ROSBAG V") {
            let line = rest.split(|&b| b == b'\n').next().unwrap_or_default();
            return Err(BagError::Version {
                version: String::from_utf8_lossy(&line[..line.len().min(16)]).into_owned(),
            });
        }
        return Err(BagError::BadMagic {
            found: hex_prefix(bytes),
        });
    }
    let start = record::MAGIC.len();
    let header = match record::next_record(bytes, start) {
        Ok(Some(r)) if record::op(r.header) == Some(record::OP_BAG_HEADER) => r,
        _ => return Err(BagError::Header),
    };
    let data_start = header.end;
    let index_pos = record::u64_field(header.header, b"index_pos").unwrap_or(0);
    let conn_count = record::u32_field(header.header, b"conn_count").unwrap_or(0);
    let chunk_count = record::u32_field(header.header, b"chunk_count").unwrap_or(0);
    let mut reg = Registry::default();
    let scan = || {
        Jobs::Scan(Scan {
            bytes,
            pos: data_start,
            seg: None,
            pending: None,
            done: false,
            cut: None,
        })
    };
    let reindexed = |why: String| {
        format!(
            "{why}; the bag was reindexed in memory by scanning its chunks, as `rosbag reindex` does (run \
             `rosbag reindex` to fix the file)"
        )
    };
    let mut jobs = if index_pos == 0 {
        reg.warnings.push(reindexed(
            "the bag has no index (index_pos 0: the recorder did not close it, it crashed or was killed)"
                .to_string(),
        ));
        scan()
    } else if index_pos < data_start as u64 || index_pos >= bytes.len() as u64 {
        reg.warnings.push(reindexed(format!(
            "the bag's index should start at byte {index_pos}, which is outside its data (the file has {} \
             bytes: it was cut off)",
            bytes.len()
        )));
        scan()
    } else {
        match read_index(bytes, index_pos, conn_count, chunk_count) {
            Ok(index) => {
                reg.expected = index.expected;
                for (at, h, d) in index.connections {
                    reg.add_connection(at, h, d);
                }
                Jobs::Indexed(index.chunks.into_iter())
            }
            Err(e) => {
                reg.warnings
                    .push(reindexed(format!("the bag's index cannot be used: {e}")));
                scan()
            }
        }
    };
    let from_chunks = matches!(jobs, Jobs::Scan(_));

    let window = (rayon::current_num_threads() * 4).max(4);
    let mut hasher = Sha256::new();
    let mut hashed = 0usize;
    let mut unsupported: BTreeMap<String, usize> = BTreeMap::new();
    let mut skipped: BTreeMap<u32, usize> = BTreeMap::new();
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
        let end = batch.iter().map(|j| j.end()).max().unwrap_or(0);
        let to_hash = &bytes[hashed.min(end)..end.max(hashed)];
        let results: Vec<Result<JobResult, UnpackError>> = if from_chunks {
            let unpacked: Vec<Result<Unpacked<'_>, UnpackError>> =
                batch.par_iter().map(|j| unpack(*j)).collect();
            for u in unpacked.iter().flatten() {
                if u.in_chunk {
                    register_records(&mut reg, u);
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
        for r in results {
            match r {
                Ok(r) => {
                    if let Some(p) = r.problem {
                        reg.warnings.push(p);
                    }
                    for (c, n) in r.skipped {
                        *skipped.entry(c).or_insert(0) += n;
                    }
                    for b in r.batches {
                        if let Some(dec) =
                            reg.decoders.get(b.channel as usize).and_then(|d| d.clone())
                        {
                            reg.streams[dec.stream].append(b);
                        }
                    }
                }
                Err(UnpackError::Compression(name)) => *unsupported.entry(name).or_insert(0) += 1,
                Err(UnpackError::Other(msg)) => reg
                    .warnings
                    .push(format!("{msg}; its messages were skipped")),
            }
        }
        progress((end as f64 / bytes.len() as f64).min(1.0));
    }
    hasher.update(&bytes[hashed.min(bytes.len())..]);
    let mut out = ReadOutput {
        profile: "ros1".to_string(),
        content_hash: hex::encode(hasher.finalize()),
        ..ReadOutput::default()
    };
    if let Jobs::Scan(scan) = &jobs
        && let Some(cut) = &scan.cut
    {
        reg.warnings.push(format!(
            "the bag is truncated: it ends inside the {} at byte {} ({} bytes in all); every complete message \
             before that was kept",
            if cut.in_chunk { "chunk" } else { "record" },
            cut.at,
            bytes.len()
        ));
    }
    for (name, n) in unsupported {
        reg.warnings.push(format!(
            "{n} chunks use compression `{name}`, which is not supported (none, bz2 or lz4); their messages \
             were skipped"
        ));
    }
    for (c, n) in skipped {
        if !reg.known.contains_key(&c) {
            reg.warnings.push(format!(
                "{n} messages refer to connection {c}, which the bag does not define; skipped"
            ));
        }
    }
    out.channels = reg.known.len();
    let Registry {
        streams, warnings, ..
    } = reg;
    out.warnings = warnings;
    for acc in streams {
        let s = acc.finish(&mut out.warnings);
        out.streams.push(s);
    }
    let outliers = crate::session::timeline::drop_outlier_streams(&mut out.streams);
    out.warnings.splice(0..0, outliers);
    progress(1.0);
    Ok(out)
}
