//! Generic CDR decoder driven by a parsed `ros2msg` schema.
//!
//! A schema is compiled once into a [`Program`]: a flat list of operations per "block" (the root message, and
//! one block per element type of a variable-length sequence of messages). Fixed-size nested messages and fixed
//! arrays are unrolled into the parent block, and runs of primitives of one kind are merged into one operation,
//! so decoding a `PoseStamped` is four operations: the stamp, the `frame_id` string, and 7 × `float64` in one
//! bounds check. Each primitive writes straight into a column slot of the current row ([`Columns`]).
//!
//! Format (OMG CDR as ROS 2's rmw layers write it, "XCDR1"): a 4-byte encapsulation header
//! `[0x00, 0x00|0x01, options, options]` (big / little endian), then the fields in definition order, each
//! primitive aligned to its own size counted from the first byte after the header; strings are a `uint32`
//! length that includes the terminating NUL, then the bytes; sequences (`T[]`, `T[<=N]`) are a `uint32` count
//! then the elements; fixed arrays `T[N]` have no count. Messages without fields carry one `uint8`
//! (`structure_needs_at_least_one_member`, as rosidl generates it).
//!
//! Flattening: numbers and bools become f64 channels named by their dotted path (`pose.position.x`), array
//! elements `name[i]` (`position[0]`, `points[2].x`); strings are read past, not channels; the root's
//! `header.stamp` (`builtin_interfaces/Time`) is returned as the message stamp, not as channels. Arrays longer
//! than [`MAX_ARRAY_CHANNELS`] are flattened up to that many elements (the rest is read past and reported),
//! so an image's `uint8[] data` cannot create a million channels.
//!
//! 64-bit integers become f64 and lose precision above 2^53, as every f64 channel does.

use super::ros2msg::{ArrayKind, BaseType, MsgSchema, Prim};
use byteorder::{BigEndian, ByteOrder, LittleEndian};
use std::fmt;

/// Elements of one array that are flattened to channels; further elements are decoded past.
pub const MAX_ARRAY_CHANNELS: usize = 256;
/// Channels one stream may have; fields beyond are decoded past and reported.
pub const MAX_COLUMNS: usize = 16_384;

const NONE: u32 = u32::MAX;

#[derive(Debug, Clone, Copy)]
enum Op {
    /// `n` consecutive primitives of one kind (no padding between them) into leaves `leaf..leaf + n`.
    Prims { kind: Prim, n: u32, leaf: u32 },
    /// `n` primitives read past (fixed arrays longer than [`MAX_ARRAY_CHANNELS`]).
    SkipPrims { kind: Prim, n: u32 },
    /// The root's `header.stamp`: `int32 sec`, `uint32 nanosec`.
    Stamp,
    /// `n` strings read past.
    Strings { n: u32 },
    /// A sequence of primitives; element `i` goes to column `{seq name}[i]`.
    SeqPrim { kind: Prim, slot: u32 },
    /// A sequence of strings, read past; with `names`, the root's `string[] name`, whose values are kept in the
    /// [`ColMap`] (the longest list seen: messages with fewer joints name a prefix).
    SeqStrings { names: bool },
    /// A sequence of messages decoded with `block`.
    SeqComplex { block: u32, slot: u32 },
    /// `n` messages decoded with `block` without output (fixed arrays beyond [`MAX_ARRAY_CHANNELS`]).
    SkipComplex { block: u32, n: u32 },
}

#[derive(Debug, Clone, Default)]
struct Block {
    ops: Vec<Op>,
    /// Names of this block's leaves relative to the block (`pose.position.x`, `x`, `covariance[3]`).
    leaf_names: Vec<String>,
    /// Names of this block's primitive sequences (`position`).
    pseq_names: Vec<String>,
    /// Names of this block's message sequences (`points`).
    cseq_names: Vec<String>,
}

/// A schema compiled for decoding.
#[derive(Debug, Clone)]
pub struct Program {
    blocks: Vec<Block>,
    /// Whether the root has a `header.stamp` that is returned as the message stamp.
    pub has_stamp: bool,
    /// The wire format the program decodes.
    pub wire: Wire,
    /// Whether the root has a `string[] name` field (`sensor_msgs/JointState`): its values name the elements of
    /// the root's `position`, `velocity` and `effort` sequences ([`ColMap::element_names`]).
    pub has_names: bool,
}

/// The serialisation a [`Program`] decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wire {
    /// ROS 2: CDR with its 4-byte encapsulation header, primitives aligned to their size, empty messages one byte.
    Cdr,
    /// ROS 1 (`roscpp` serialisation, as bags store it): little-endian, no header, no alignment, strings a
    /// `uint32` length and the bytes without a NUL, empty messages no bytes. The root's `header.seq` is read past
    /// (a counter, not a signal).
    Ros1,
}

/// A schema that can be parsed but not decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CompileError(pub String);

impl fmt::Display for CompileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Why one message could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DecodeError {
    /// The message ends before the schema's fields do.
    Short {
        /// Message length in bytes (including the 4-byte encapsulation header).
        len: usize,
        /// Offset (in the message) where a field of `need` bytes should start.
        offset: usize,
        need: usize,
    },
    /// The encapsulation header names a representation other than plain CDR.
    Encapsulation { kind: [u8; 2] },
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DecodeError::Short { len, offset, need } => write!(
                f,
                "message has {len} bytes but its schema needs {need} bytes from byte {offset} on: the data does \
                 not match the schema"
            ),
            DecodeError::Encapsulation { kind } if kind == &[0, 0] || kind == &[0, 1] => {
                write!(f, "message is shorter than its 4-byte CDR header")
            }
            DecodeError::Encapsulation { kind } => write!(
                f,
                "CDR encapsulation {:02x}{:02x} is not supported (only plain CDR, 0000 big endian or 0001 \
                 little endian)",
                kind[0], kind[1]
            ),
        }
    }
}

/// Column output of one stream (or one batch of it): one row per message, NaN where a message lacks a field.
#[derive(Debug, Clone, Default)]
pub struct Columns {
    pub names: Vec<String>,
    pub cols: Vec<Vec<f64>>,
    row: Vec<f64>,
    pub nrows: usize,
    /// Some array had more elements than [`MAX_ARRAY_CHANNELS`] (they were not flattened).
    pub arrays_truncated: bool,
    /// The stream reached [`MAX_COLUMNS`] channels; further fields were dropped.
    pub columns_capped: bool,
    /// Rows each new column reserves room for.
    capacity: usize,
}

impl Columns {
    pub fn new() -> Self {
        Self::default()
    }

    /// Columns that reserve room for `rows` rows each (the number of messages expected).
    pub fn with_capacity(rows: usize) -> Self {
        Columns {
            capacity: rows,
            ..Self::default()
        }
    }

    /// Add a column filled with NaN for the rows so far; `NONE` when the column cap is reached.
    pub fn add_column(&mut self, name: String) -> u32 {
        if self.cols.len() >= MAX_COLUMNS {
            self.columns_capped = true;
            return NONE;
        }
        self.names.push(name);
        let mut col = Vec::with_capacity(self.capacity.max(self.nrows));
        col.resize(self.nrows, f64::NAN);
        self.cols.push(col);
        self.row.push(f64::NAN);
        (self.cols.len() - 1) as u32
    }

    /// Set a value of the current row.
    #[inline(always)]
    pub fn set(&mut self, col: u32, v: f64) {
        if let Some(slot) = self.row.get_mut(col as usize) {
            *slot = v;
        }
    }

    /// Commit the current row (NaN where nothing was set) and start a new one.
    #[inline]
    pub fn end_row(&mut self) {
        for (c, v) in self.cols.iter_mut().zip(self.row.iter_mut()) {
            c.push(*v);
            *v = f64::NAN;
        }
        self.nrows += 1;
    }

    /// Drop whatever was set for the current row (the message failed to decode).
    pub fn abort_row(&mut self) {
        self.row.fill(f64::NAN);
    }
}

/// Column assignment of one instance of a block: global column per leaf, and per sequence slot the
/// assignment of each element seen so far.
#[derive(Debug, Clone, Default)]
pub struct ColMap {
    prefix: String,
    leaves: Vec<u32>,
    pseqs: Vec<Vec<u32>>,
    cseqs: Vec<Vec<ColMap>>,
    /// The values of the root's `string[] name` ([`Program::has_names`]): the longest list seen.
    names: Option<Vec<String>>,
}

impl ColMap {
    /// The element names of the root's `position`, `velocity` and `effort` sequences: the values of its
    /// `string[] name` field, the longest list among the messages decoded with this map (`None` when the schema
    /// has no such field or no message was decoded).
    pub fn element_names(&self) -> Option<&[String]> {
        self.names.as_deref()
    }
}

#[inline(always)]
fn prim_value<E: ByteOrder>(kind: Prim, b: &[u8]) -> f64 {
    match kind {
        Prim::Float64 => E::read_f64(b),
        Prim::Float32 => E::read_f32(b) as f64,
        Prim::Int32 => E::read_i32(b) as f64,
        Prim::UInt32 => E::read_u32(b) as f64,
        Prim::Int64 => E::read_i64(b) as f64,
        Prim::UInt64 => E::read_u64(b) as f64,
        Prim::Int16 => E::read_i16(b) as f64,
        Prim::UInt16 => E::read_u16(b) as f64,
        Prim::Int8 => b[0] as i8 as f64,
        Prim::UInt8 | Prim::Byte | Prim::Char => b[0] as f64,
        Prim::Bool => {
            if b[0] != 0 {
                1.0
            } else {
                0.0
            }
        }
    }
}

#[inline(always)]
fn align(pos: usize, size: usize) -> usize {
    (pos + size - 1) & !(size - 1)
}

/// `builtin_interfaces/Time stamp`, the field of a header that is the message time.
fn is_stamp(f: &super::ros2msg::Field) -> bool {
    f.name == "stamp"
        && f.array == ArrayKind::Single
        && matches!(&f.base, BaseType::Complex(t) if t == "builtin_interfaces/msg/Time")
}

struct Compiler<'s> {
    schema: &'s MsgSchema,
    blocks: Vec<Block>,
    has_stamp: bool,
    /// Fields and array elements compiled so far (bounded by [`MAX_PROGRAM_SIZE`]).
    size: usize,
    /// Bytes of the channel names they may get (bounded by [`MAX_PROGRAM_NAME_BYTES`]).
    name_bytes: usize,
    wire: Wire,
    has_names: bool,
}

/// Fields and flattened array elements one schema may compile into. Nested fixed-size arrays multiply
/// (`Parameter[6020]` of a type holding `T[256]` of a type holding ...): a 2 KB schema found by the
/// `ros2msg_schema` fuzz target (docs/fuzzing.md) asked for more memory than the fuzzer allows, growing
/// exponentially with the nesting. Real message types stay far below (sensor_msgs/JointState: 4 fields).
pub const MAX_PROGRAM_SIZE: usize = 1 << 17;
/// Bytes of channel names one schema may compile into (deeply nested paths are long).
pub const MAX_PROGRAM_NAME_BYTES: usize = 16 << 20;

impl Compiler<'_> {
    fn push_prims(&mut self, b: usize, kind: Prim, names: impl IntoIterator<Item = String>) {
        let block = &mut self.blocks[b];
        for name in names {
            let leaf = block.leaf_names.len() as u32;
            block.leaf_names.push(name);
            match block.ops.last_mut() {
                Some(Op::Prims {
                    kind: k,
                    n,
                    leaf: first,
                }) if *k == kind && *first + *n == leaf => *n += 1,
                _ => block.ops.push(Op::Prims { kind, n: 1, leaf }),
            }
        }
    }

    fn push_op(&mut self, b: usize, op: Op) {
        let ops = &mut self.blocks[b].ops;
        match (ops.last_mut(), op) {
            (Some(Op::Strings { n }), Op::Strings { n: m }) => *n += m,
            _ => ops.push(op),
        }
    }

    /// Compile the fields of message `type_name` into block `b`, leaves named `prefix` + field path.
    fn compile_message(
        &mut self,
        b: usize,
        type_name: &str,
        prefix: &str,
        depth: usize,
        is_root: bool,
    ) -> Result<(), CompileError> {
        if depth > 64 {
            return Err(CompileError(format!(
                "type `{type_name}` nests more than 64 levels deep"
            )));
        }
        let def = self.schema.def(type_name).ok_or_else(|| {
            CompileError(format!("type `{type_name}` is not defined in the schema"))
        })?;
        if def.fields.is_empty() && self.wire == Wire::Ros1 {
            return Ok(());
        }
        if def.fields.is_empty() {
            self.push_op(
                b,
                Op::SkipPrims {
                    kind: Prim::UInt8,
                    n: 1,
                },
            );
            return Ok(());
        }
        for field in &def.fields {
            let path = format!("{prefix}{}", field.name);
            // The root's `header.stamp` is the message time, not a channel.
            if is_root
                && field.name == "header"
                && field.array == ArrayKind::Single
                && let BaseType::Complex(h) = &field.base
                && let Some(hdef) = self.schema.def(h)
                && hdef.fields.iter().any(is_stamp)
            {
                self.has_stamp = true;
                for hf in &hdef.fields {
                    if is_stamp(hf) {
                        self.push_op(b, Op::Stamp);
                    } else if self.wire == Wire::Ros1
                        && hf.name == "seq"
                        && hf.array == ArrayKind::Single
                        && hf.base == BaseType::Prim(Prim::UInt32)
                    {
                        self.push_op(
                            b,
                            Op::SkipPrims {
                                kind: Prim::UInt32,
                                n: 1,
                            },
                        );
                    } else {
                        self.compile_field(b, hf, &format!("{path}.{}", hf.name), depth)?;
                    }
                }
                continue;
            }
            if is_root
                && field.name == "name"
                && matches!(field.array, ArrayKind::Unbounded | ArrayKind::Bounded(_))
                && matches!(field.base, BaseType::String { .. })
            {
                self.has_names = true;
                self.blocks[b].ops.push(Op::SeqStrings { names: true });
                continue;
            }
            self.compile_field(b, field, &path, depth)?;
        }
        Ok(())
    }

    fn compile_field(
        &mut self,
        b: usize,
        field: &super::ros2msg::Field,
        path: &str,
        depth: usize,
    ) -> Result<(), CompileError> {
        let elements = match field.array {
            ArrayKind::Fixed(n) => n.min(MAX_ARRAY_CHANNELS),
            _ => 1,
        };
        self.size = self.size.saturating_add(elements);
        self.name_bytes = self
            .name_bytes
            .saturating_add(elements.saturating_mul(path.len() + 6));
        if self.size > MAX_PROGRAM_SIZE || self.name_bytes > MAX_PROGRAM_NAME_BYTES {
            return Err(CompileError(format!(
                "the schema flattens into more than {MAX_PROGRAM_SIZE} fields and array elements (at `{path}`: \
                 nested fixed-size arrays multiply); not supported"
            )));
        }
        match (&field.base, field.array) {
            (BaseType::WString { .. }, _) => Err(CompileError(format!(
                "field `{path}` is a wstring, whose CDR layout differs between ROS 2 middlewares; wstring \
                 fields are not supported"
            ))),
            (BaseType::Prim(p), ArrayKind::Single) => {
                self.push_prims(b, *p, [path.to_string()]);
                Ok(())
            }
            (BaseType::Prim(p), ArrayKind::Fixed(n)) => {
                let shown = n.min(MAX_ARRAY_CHANNELS);
                self.push_prims(b, *p, (0..shown).map(|i| format!("{path}[{i}]")));
                if n > shown {
                    self.push_op(
                        b,
                        Op::SkipPrims {
                            kind: *p,
                            n: (n - shown) as u32,
                        },
                    );
                }
                Ok(())
            }
            (BaseType::Prim(p), ArrayKind::Bounded(_) | ArrayKind::Unbounded) => {
                let block = &mut self.blocks[b];
                let slot = block.pseq_names.len() as u32;
                block.pseq_names.push(path.to_string());
                block.ops.push(Op::SeqPrim { kind: *p, slot });
                Ok(())
            }
            (BaseType::String { .. }, ArrayKind::Single) => {
                self.push_op(b, Op::Strings { n: 1 });
                Ok(())
            }
            (BaseType::String { .. }, ArrayKind::Fixed(n)) => {
                if n > 0 {
                    self.push_op(b, Op::Strings { n: n as u32 });
                }
                Ok(())
            }
            (BaseType::String { .. }, _) => {
                self.blocks[b].ops.push(Op::SeqStrings { names: false });
                Ok(())
            }
            (BaseType::Complex(t), ArrayKind::Single) => {
                self.compile_message(b, t, &format!("{path}."), depth + 1, false)
            }
            (BaseType::Complex(t), ArrayKind::Fixed(n)) => {
                let shown = n.min(MAX_ARRAY_CHANNELS);
                for i in 0..shown {
                    self.compile_message(b, t, &format!("{path}[{i}]."), depth + 1, false)?;
                }
                if n > shown {
                    let eb = self.new_block(t, depth)?;
                    self.blocks[b].ops.push(Op::SkipComplex {
                        block: eb,
                        n: (n - shown) as u32,
                    });
                }
                Ok(())
            }
            (BaseType::Complex(t), _) => {
                let eb = self.new_block(t, depth)?;
                let block = &mut self.blocks[b];
                let slot = block.cseq_names.len() as u32;
                block.cseq_names.push(path.to_string());
                block.ops.push(Op::SeqComplex { block: eb, slot });
                Ok(())
            }
        }
    }

    fn new_block(&mut self, type_name: &str, depth: usize) -> Result<u32, CompileError> {
        let idx = self.blocks.len();
        self.blocks.push(Block::default());
        self.compile_message(idx, type_name, "", depth + 1, false)?;
        Ok(idx as u32)
    }
}

/// Result of decoding one message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decoded {
    /// `header.stamp` as (sec, nanosec), when the schema has one.
    pub stamp: Option<(i32, u32)>,
}

impl Program {
    /// Compile `schema` (its root type) into a program decoding ROS 2 CDR.
    pub fn compile(schema: &MsgSchema) -> Result<Program, CompileError> {
        Self::compile_for(schema, Wire::Cdr)
    }

    /// Compile `schema` (its root type) into a program decoding `wire`.
    pub fn compile_for(schema: &MsgSchema, wire: Wire) -> Result<Program, CompileError> {
        let mut c = Compiler {
            schema,
            blocks: vec![Block::default()],
            has_stamp: false,
            size: 0,
            name_bytes: 0,
            wire,
            has_names: false,
        };
        c.compile_message(0, &schema.root, "", 0, true)?;
        Ok(Program {
            blocks: c.blocks,
            has_stamp: c.has_stamp,
            wire,
            has_names: c.has_names,
        })
    }

    /// Names of the root's fixed channels, in schema order (sequence elements come later, as they are seen).
    pub fn fixed_channel_names(&self) -> &[String] {
        &self.blocks[0].leaf_names
    }

    /// A fresh column assignment for the root, creating the root's fixed columns in `out`.
    pub fn new_colmap(&self, out: &mut Columns) -> ColMap {
        self.instance(0, String::new(), out)
    }

    fn instance(&self, b: usize, prefix: String, out: &mut Columns) -> ColMap {
        let block = &self.blocks[b];
        let leaves = block
            .leaf_names
            .iter()
            .map(|n| out.add_column(format!("{prefix}{n}")))
            .collect();
        ColMap {
            prefix,
            leaves,
            pseqs: vec![Vec::new(); block.pseq_names.len()],
            cseqs: vec![Vec::new(); block.cseq_names.len()],
            names: None,
        }
    }

    /// Decode one message into the current row of `out` and end the row: with its 4-byte encapsulation header
    /// ([`Wire::Cdr`]), or as it is ([`Wire::Ros1`]). On error the row is discarded.
    pub fn decode(
        &self,
        data: &[u8],
        map: &mut ColMap,
        out: &mut Columns,
    ) -> Result<Decoded, DecodeError> {
        if self.wire == Wire::Ros1 {
            let mut pos = 0usize;
            let mut stamp = None;
            return match self.run::<LittleEndian, false>(
                0,
                Some(map),
                data,
                &mut pos,
                out,
                &mut stamp,
            ) {
                Ok(()) => {
                    out.end_row();
                    Ok(Decoded { stamp })
                }
                Err(e) => {
                    out.abort_row();
                    Err(e)
                }
            };
        }
        if data.len() < 4 {
            return Err(DecodeError::Short {
                len: data.len(),
                offset: 0,
                need: 4,
            });
        }
        let body = &data[4..];
        let mut pos = 0usize;
        let mut stamp = None;
        let res = match (data[0], data[1]) {
            (0, 1) => self.run::<LittleEndian, true>(0, Some(map), body, &mut pos, out, &mut stamp),
            (0, 0) => self.run::<BigEndian, true>(0, Some(map), body, &mut pos, out, &mut stamp),
            (a, b) => Err(DecodeError::Encapsulation { kind: [a, b] }),
        };
        match res {
            Ok(()) => {
                out.end_row();
                Ok(Decoded { stamp })
            }
            Err(e) => {
                out.abort_row();
                Err(match e {
                    // Offsets inside the decoder count from after the header; report them in message bytes.
                    DecodeError::Short { offset, need, .. } => DecodeError::Short {
                        len: data.len(),
                        offset: offset + 4,
                        need,
                    },
                    other => other,
                })
            }
        }
    }

    fn child_map(&self, block: u32, prefix: String, out: &mut Columns) -> ColMap {
        self.instance(block as usize, prefix, out)
    }

    #[allow(clippy::too_many_arguments)]
    fn run<E: ByteOrder, const ALIGN: bool>(
        &self,
        b: usize,
        mut map: Option<&mut ColMap>,
        buf: &[u8],
        pos: &mut usize,
        out: &mut Columns,
        stamp: &mut Option<(i32, u32)>,
    ) -> Result<(), DecodeError> {
        let short = |offset: usize, need: usize| DecodeError::Short {
            len: buf.len(),
            offset,
            need,
        };
        for op in &self.blocks[b].ops {
            match *op {
                Op::Prims { kind, n, leaf } => {
                    let size = kind.size();
                    let start = align_if::<ALIGN>(*pos, size);
                    let total = size * n as usize;
                    let bytes = buf
                        .get(start..start + total)
                        .ok_or_else(|| short(start, total))?;
                    if let Some(m) = map.as_deref_mut() {
                        let cols = &m.leaves[leaf as usize..(leaf + n) as usize];
                        for (chunk, &col) in bytes.chunks_exact(size).zip(cols) {
                            out.set(col, prim_value::<E>(kind, chunk));
                        }
                    }
                    *pos = start + total;
                }
                Op::SkipPrims { kind, n } => {
                    let size = kind.size();
                    let start = align_if::<ALIGN>(*pos, size);
                    let total = size * n as usize;
                    if start + total > buf.len() {
                        return Err(short(start, total));
                    }
                    *pos = start + total;
                }
                Op::Stamp => {
                    let start = align_if::<ALIGN>(*pos, 4);
                    let bytes = buf.get(start..start + 8).ok_or_else(|| short(start, 8))?;
                    *stamp = Some((E::read_i32(&bytes[0..4]), E::read_u32(&bytes[4..8])));
                    *pos = start + 8;
                }
                Op::Strings { n } => {
                    for _ in 0..n {
                        skip_string::<E, ALIGN>(buf, pos)?;
                    }
                }
                Op::SeqStrings { names } => {
                    let count = read_count::<E, ALIGN>(buf, pos)?;
                    let keep = names
                        && map
                            .as_deref()
                            .is_some_and(|m| m.names.as_ref().is_none_or(|n| n.len() < count));
                    let mut kept = Vec::new();
                    for _ in 0..count {
                        let start = *pos;
                        skip_string::<E, ALIGN>(buf, pos)?;
                        if keep {
                            // The length field precedes the bytes (aligned to 4 in CDR); CDR counts a NUL.
                            let text_start = align_if::<ALIGN>(start, 4) + 4;
                            let text = &buf[text_start..*pos];
                            let text = text.strip_suffix(&[0]).unwrap_or(text);
                            kept.push(String::from_utf8_lossy(text).into_owned());
                        }
                    }
                    if keep && let Some(m) = map.as_deref_mut() {
                        m.names = Some(kept);
                    }
                }
                Op::SeqPrim { kind, slot } => {
                    let count = read_count::<E, ALIGN>(buf, pos)?;
                    let size = kind.size();
                    let start = if count > 0 {
                        align_if::<ALIGN>(*pos, size)
                    } else {
                        *pos
                    };
                    let total = size * count;
                    let bytes = buf
                        .get(start..start + total)
                        .ok_or_else(|| short(start, total))?;
                    if let Some(m) = map.as_deref_mut() {
                        let shown = count.min(MAX_ARRAY_CHANNELS);
                        if count > shown {
                            out.arrays_truncated = true;
                        }
                        let cols = &mut m.pseqs[slot as usize];
                        while cols.len() < shown {
                            let name = format!(
                                "{}{}[{}]",
                                m.prefix,
                                self.blocks[b].pseq_names[slot as usize],
                                cols.len()
                            );
                            cols.push(out.add_column(name));
                        }
                        for (chunk, &col) in bytes.chunks_exact(size).zip(cols.iter()) {
                            out.set(col, prim_value::<E>(kind, chunk));
                        }
                    }
                    *pos = start + total;
                }
                Op::SeqComplex { block, slot } => {
                    let count = read_count::<E, ALIGN>(buf, pos)?;
                    match map.as_deref_mut() {
                        Some(m) => {
                            let shown = count.min(MAX_ARRAY_CHANNELS);
                            if count > shown {
                                out.arrays_truncated = true;
                            }
                            while m.cseqs[slot as usize].len() < shown {
                                let i = m.cseqs[slot as usize].len();
                                let prefix = format!(
                                    "{}{}[{}].",
                                    m.prefix, self.blocks[b].cseq_names[slot as usize], i
                                );
                                let child = self.child_map(block, prefix, out);
                                m.cseqs[slot as usize].push(child);
                            }
                            for i in 0..count {
                                let child = m.cseqs[slot as usize].get_mut(i);
                                self.run::<E, ALIGN>(block as usize, child, buf, pos, out, stamp)?;
                            }
                        }
                        None => {
                            for _ in 0..count {
                                self.run::<E, ALIGN>(block as usize, None, buf, pos, out, stamp)?;
                            }
                        }
                    }
                }
                Op::SkipComplex { block, n } => {
                    for _ in 0..n {
                        self.run::<E, ALIGN>(block as usize, None, buf, pos, out, stamp)?;
                    }
                }
            }
        }
        Ok(())
    }
}

#[inline(always)]
fn align_if<const ALIGN: bool>(pos: usize, size: usize) -> usize {
    if ALIGN { align(pos, size) } else { pos }
}

#[inline]
fn read_count<E: ByteOrder, const ALIGN: bool>(
    buf: &[u8],
    pos: &mut usize,
) -> Result<usize, DecodeError> {
    let start = align_if::<ALIGN>(*pos, 4);
    let bytes = buf.get(start..start + 4).ok_or(DecodeError::Short {
        len: buf.len(),
        offset: start,
        need: 4,
    })?;
    let count = E::read_u32(bytes) as usize;
    *pos = start + 4;
    // Every element takes at least one byte: a larger count cannot be right and must not drive a long loop.
    if count > buf.len() - *pos {
        return Err(DecodeError::Short {
            len: buf.len(),
            offset: *pos,
            need: count,
        });
    }
    Ok(count)
}

#[inline]
fn skip_string<E: ByteOrder, const ALIGN: bool>(
    buf: &[u8],
    pos: &mut usize,
) -> Result<(), DecodeError> {
    let len = read_count::<E, ALIGN>(buf, pos)?;
    *pos += len;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::ros2msg::parse_schema;
    use super::*;

    fn le(parts: &[&[u8]]) -> Vec<u8> {
        let mut v = vec![0, 1, 0, 0];
        for p in parts {
            v.extend_from_slice(p);
        }
        v
    }

    #[test]
    fn decodes_nested_arrays_and_alignment() {
        let text = "uint8 a\nfloat64 b\nstring s\nint16[2] c\nfloat32[] d\nP[] pts\n===\nMSG: pkg/P\nfloat64 x\nbool ok\n";
        let schema = parse_schema("pkg/msg/T", text).unwrap();
        let prog = Program::compile(&schema).unwrap();
        let mut out = Columns::new();
        let mut map = prog.new_colmap(&mut out);
        assert_eq!(out.names, vec!["a", "b", "c[0]", "c[1]"]);
        let mut msg = le(&[&[7], &[0; 7], &2.5f64.to_le_bytes()]);
        // string "hi\0" at offset 16 (body)
        msg.extend_from_slice(&3u32.to_le_bytes());
        msg.extend_from_slice(b"hi\0");
        // int16 at body offset 23 → align to 24
        msg.push(0);
        msg.extend_from_slice(&(-3i16).to_le_bytes());
        msg.extend_from_slice(&4i16.to_le_bytes());
        // float32[] count at 28
        msg.extend_from_slice(&2u32.to_le_bytes());
        msg.extend_from_slice(&1.5f32.to_le_bytes());
        msg.extend_from_slice(&(-0.25f32).to_le_bytes());
        // P[] count at 40, first P at 44 → x aligned to 48
        msg.extend_from_slice(&1u32.to_le_bytes());
        msg.extend_from_slice(&[0; 4]);
        msg.extend_from_slice(&9.0f64.to_le_bytes());
        msg.push(1);
        let d = prog.decode(&msg, &mut map, &mut out).unwrap();
        assert_eq!(d.stamp, None);
        assert_eq!(
            out.names,
            vec![
                "a",
                "b",
                "c[0]",
                "c[1]",
                "d[0]",
                "d[1]",
                "pts[0].x",
                "pts[0].ok"
            ]
        );
        let row: Vec<f64> = out.cols.iter().map(|c| c[0]).collect();
        assert_eq!(row, vec![7.0, 2.5, -3.0, 4.0, 1.5, -0.25, 9.0, 1.0]);
    }

    #[test]
    fn big_endian_and_stamp() {
        let text = "std_msgs/Header header\nfloat64 v\n===\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";
        let schema = parse_schema("pkg/msg/S", text).unwrap();
        let prog = Program::compile(&schema).unwrap();
        assert!(prog.has_stamp);
        let mut out = Columns::new();
        let mut map = prog.new_colmap(&mut out);
        assert_eq!(out.names, vec!["v"]);
        let mut msg = vec![0, 0, 0, 0];
        msg.extend_from_slice(&12i32.to_be_bytes());
        msg.extend_from_slice(&34u32.to_be_bytes());
        msg.extend_from_slice(&1u32.to_be_bytes());
        msg.push(0);
        msg.extend_from_slice(&[0; 3]);
        msg.extend_from_slice(&(-7.5f64).to_be_bytes());
        let d = prog.decode(&msg, &mut map, &mut out).unwrap();
        assert_eq!(d.stamp, Some((12, 34)));
        assert_eq!(out.cols[0], vec![-7.5]);
    }

    #[test]
    fn ros1_wire_has_no_header_alignment_or_nul_and_skips_header_seq() {
        let text = "Header header\nuint8 a\nfloat64 b\nstring[] name\nfloat64[] position\nE e\n\
                    ================================================================================\n\
                    MSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n\
                    ================================================================================\n\
                    MSG: pkg/E\n";
        let schema = parse_schema("pkg/T", text).unwrap();
        let prog = Program::compile_for(&schema, Wire::Ros1).unwrap();
        assert!(prog.has_stamp && prog.has_names);
        let mut out = Columns::new();
        let mut map = prog.new_colmap(&mut out);
        assert_eq!(out.names, vec!["a", "b"]);
        let mut msg = Vec::new();
        msg.extend_from_slice(&41u32.to_le_bytes()); // seq: read past
        msg.extend_from_slice(&5u32.to_le_bytes());
        msg.extend_from_slice(&6u32.to_le_bytes());
        msg.extend_from_slice(&1u32.to_le_bytes());
        msg.push(b'w'); // frame_id "w", no NUL
        msg.push(3); // a, then b unaligned at byte 18
        msg.extend_from_slice(&2.5f64.to_le_bytes());
        msg.extend_from_slice(&2u32.to_le_bytes());
        for n in ["jaw", "x"] {
            msg.extend_from_slice(&(n.len() as u32).to_le_bytes());
            msg.extend_from_slice(n.as_bytes());
        }
        msg.extend_from_slice(&2u32.to_le_bytes());
        msg.extend_from_slice(&0.5f64.to_le_bytes());
        msg.extend_from_slice(&(-1.0f64).to_le_bytes());
        // The empty message `E` takes no byte in ROS 1.
        let d = prog.decode(&msg, &mut map, &mut out).unwrap();
        assert_eq!(d.stamp, Some((5, 6)));
        assert_eq!(out.names, vec!["a", "b", "position[0]", "position[1]"]);
        let row: Vec<f64> = out.cols.iter().map(|c| c[0]).collect();
        assert_eq!(row, vec![3.0, 2.5, 0.5, -1.0]);
        assert_eq!(
            map.element_names(),
            Some(&["jaw".to_string(), "x".to_string()][..])
        );
        // One byte short.
        let e = prog
            .decode(&msg[..msg.len() - 1], &mut map, &mut out)
            .unwrap_err();
        assert!(matches!(e, DecodeError::Short { .. }), "{e}");
        assert_eq!(out.nrows, 1);
    }

    #[test]
    fn cdr_joint_names_are_kept_without_their_nul() {
        let text = "string[] name\nfloat64[] position\n";
        let schema = parse_schema("sensor_msgs/msg/JointState", text).unwrap();
        let prog = Program::compile(&schema).unwrap();
        let mut out = Columns::new();
        let mut map = prog.new_colmap(&mut out);
        let mut body: Vec<&[u8]> = Vec::new();
        let count = 1u32.to_le_bytes();
        let len = 4u32.to_le_bytes();
        let n = 1u32.to_le_bytes();
        let v = 0.25f64.to_le_bytes();
        // count at 0, length at 4, "jaw\0" at 8, position count at 12, the float64 at 16 (aligned).
        body.extend([&count[..], &len[..], b"jaw\0", &n[..], &v[..]]);
        prog.decode(&le(&body), &mut map, &mut out).unwrap();
        assert_eq!(map.element_names(), Some(&["jaw".to_string()][..]));
        assert_eq!(out.cols[0], vec![0.25]);
    }

    #[test]
    fn short_message_is_an_error_and_leaves_no_row() {
        let schema = parse_schema("pkg/msg/T", "float64 a\nfloat64 b\n").unwrap();
        let prog = Program::compile(&schema).unwrap();
        let mut out = Columns::new();
        let mut map = prog.new_colmap(&mut out);
        let msg = le(&[&1.0f64.to_le_bytes()]);
        let e = prog.decode(&msg, &mut map, &mut out).unwrap_err();
        assert_eq!(
            e,
            DecodeError::Short {
                len: 12,
                offset: 4,
                need: 16
            }
        );
        assert_eq!(out.nrows, 0);
        let e = prog
            .decode(&[0, 2, 0, 0, 1], &mut map, &mut out)
            .unwrap_err();
        assert!(e.to_string().contains("0002 is not supported"), "{e}");
    }
}
