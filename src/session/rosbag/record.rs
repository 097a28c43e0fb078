//! The record layer of ROS 1 bag v2.0 files (<http://wiki.ros.org/Bags/Format/2.0>).
//!
//! A bag is the line `#ROSBAG V2.0\n` followed by records. A record is a `uint32` header length, the header, a
//! `uint32` data length and the data. A header is a run of fields, each a `uint32` length and `name=value`
//! (the value is binary: `op` is one byte, `conn` a `uint32`, `time` two `uint32`, seconds then nanoseconds,
//! `index_pos` a `uint64`). Every integer is little-endian.
//!
//! Records by opcode (`op`): bag header (0x03, at byte 13, padded to 4096 bytes), chunk (0x05: `compression`
//! `none`/`bz2`/`lz4`, `size` uncompressed; the data holds connection and message records), index data (0x04,
//! after each chunk), connection (0x07: `conn`, `topic`; the data is a connection header in the same field
//! layout: `topic`, `type`, `md5sum`, `message_definition`, `callerid`, `latching`), message data (0x02: `conn`,
//! `time`; the data is the serialised message) and chunk info (0x06, in the index at the end).

use byteorder::{ByteOrder, LittleEndian as LE};

pub const MAGIC: &[u8] = b"#ROSBAG V2.0\n";

pub const OP_MESSAGE: u8 = 0x02;
pub const OP_BAG_HEADER: u8 = 0x03;
pub const OP_INDEX_DATA: u8 = 0x04;
pub const OP_CHUNK: u8 = 0x05;
pub const OP_CHUNK_INFO: u8 = 0x06;
pub const OP_CONNECTION: u8 = 0x07;

/// One record: its header fields and data, and where the next record starts.
#[derive(Debug, Clone, Copy)]
pub struct Record<'a> {
    pub header: &'a [u8],
    pub data: &'a [u8],
    /// Byte offset (in the buffer) of the record after this one.
    pub end: usize,
}

/// How a record at some offset fails to be whole.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cut {
    /// The buffer ends inside the record's header (or its lengths).
    Header,
    /// The header is whole but the data runs past the end of the buffer; `data_len` is what it declares.
    Data { data_len: u32 },
}

/// The record at `pos` of `buf`: `Ok(None)` at the end of the buffer, `Err(cut)` when it runs past the end.
pub fn next_record(buf: &[u8], pos: usize) -> Result<Option<Record<'_>>, Cut> {
    if pos >= buf.len() {
        return Ok(None);
    }
    let rest = &buf[pos..];
    if rest.len() < 4 {
        return Err(Cut::Header);
    }
    let hlen = LE::read_u32(&rest[0..4]) as usize;
    if hlen > rest.len() - 4 || rest.len() - 4 - hlen < 4 {
        return Err(Cut::Header);
    }
    let header = &rest[4..4 + hlen];
    let dlen = LE::read_u32(&rest[4 + hlen..8 + hlen]);
    let start = 8 + hlen;
    if dlen as usize > rest.len() - start {
        return Err(Cut::Data { data_len: dlen });
    }
    let data = &rest[start..start + dlen as usize];
    Ok(Some(Record {
        header,
        data,
        end: pos + start + dlen as usize,
    }))
}

/// The fields of a header (or connection header), in order. Iteration stops at the first malformed field
/// ([`fields_ok`] tells whether there was one).
pub fn fields(header: &[u8]) -> Fields<'_> {
    Fields { rest: header }
}

pub struct Fields<'a> {
    rest: &'a [u8],
}

impl<'a> Iterator for Fields<'a> {
    type Item = (&'a [u8], &'a [u8]);

    fn next(&mut self) -> Option<Self::Item> {
        if self.rest.len() < 4 {
            return None;
        }
        let len = LE::read_u32(&self.rest[0..4]) as usize;
        if len > self.rest.len() - 4 {
            self.rest = &[];
            return None;
        }
        let field = &self.rest[4..4 + len];
        self.rest = &self.rest[4 + len..];
        let eq = field.iter().position(|&b| b == b'=')?;
        Some((&field[..eq], &field[eq + 1..]))
    }
}

/// Whether every field of `header` is well formed (a length that fits, a `=` in it).
pub fn fields_ok(header: &[u8]) -> bool {
    let mut rest = header;
    while !rest.is_empty() {
        if rest.len() < 4 {
            return false;
        }
        let len = LE::read_u32(&rest[0..4]) as usize;
        if len > rest.len() - 4 || !rest[4..4 + len].contains(&b'=') {
            return false;
        }
        rest = &rest[4 + len..];
    }
    true
}

/// The value of field `name` in `header`.
pub fn field<'a>(header: &'a [u8], name: &[u8]) -> Option<&'a [u8]> {
    fields(header).find(|(n, _)| *n == name).map(|(_, v)| v)
}

/// The record's opcode (`op` field, one byte).
pub fn op(header: &[u8]) -> Option<u8> {
    match field(header, b"op") {
        Some([o]) => Some(*o),
        _ => None,
    }
}

pub fn u32_field(header: &[u8], name: &[u8]) -> Option<u32> {
    field(header, name)
        .filter(|v| v.len() == 4)
        .map(LE::read_u32)
}

pub fn u64_field(header: &[u8], name: &[u8]) -> Option<u64> {
    field(header, name)
        .filter(|v| v.len() == 8)
        .map(LE::read_u64)
}

/// A `time` field (`uint32` seconds, `uint32` nanoseconds) in ns.
pub fn time_field(header: &[u8], name: &[u8]) -> Option<i64> {
    field(header, name)
        .filter(|v| v.len() == 8)
        .map(|v| LE::read_u32(&v[0..4]) as i64 * 1_000_000_000 + LE::read_u32(&v[4..8]) as i64)
}

/// `op`, `conn` and `time` of a message data record, read in one pass over its header (the hot path).
pub fn message_fields(header: &[u8]) -> (Option<u8>, Option<u32>, Option<i64>) {
    let (mut o, mut c, mut t) = (None, None, None);
    for (name, v) in fields(header) {
        match (name, v.len()) {
            (b"op", 1) => o = Some(v[0]),
            (b"conn", 4) => c = Some(LE::read_u32(v)),
            (b"time", 8) => {
                t = Some(
                    LE::read_u32(&v[0..4]) as i64 * 1_000_000_000 + LE::read_u32(&v[4..8]) as i64,
                )
            }
            _ => {}
        }
    }
    (o, c, t)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A record with the given header fields and data, as a writer lays it out.
    pub(crate) fn record(fields: &[(&str, &[u8])], data: &[u8]) -> Vec<u8> {
        let mut header = Vec::new();
        for (name, value) in fields {
            header.extend_from_slice(&((name.len() + 1 + value.len()) as u32).to_le_bytes());
            header.extend_from_slice(name.as_bytes());
            header.push(b'=');
            header.extend_from_slice(value);
        }
        let mut out = (header.len() as u32).to_le_bytes().to_vec();
        out.extend_from_slice(&header);
        out.extend_from_slice(&(data.len() as u32).to_le_bytes());
        out.extend_from_slice(data);
        out
    }

    #[test]
    fn reads_records_and_fields() {
        let mut time = 7u32.to_le_bytes().to_vec();
        time.extend_from_slice(&250u32.to_le_bytes());
        let a = record(
            &[
                ("op", &[OP_MESSAGE]),
                ("conn", &3u32.to_le_bytes()),
                ("time", &time),
            ],
            b"abc",
        );
        let mut buf = a.clone();
        buf.extend_from_slice(&record(&[("op", &[OP_INDEX_DATA])], b""));
        let r = next_record(&buf, 0).unwrap().unwrap();
        assert_eq!(r.data, b"abc");
        assert_eq!(r.end, a.len());
        assert_eq!(
            message_fields(r.header),
            (Some(OP_MESSAGE), Some(3), Some(7_000_000_250))
        );
        assert_eq!(time_field(r.header, b"time"), Some(7_000_000_250));
        assert_eq!(u32_field(r.header, b"conn"), Some(3));
        assert_eq!(u64_field(r.header, b"conn"), None);
        assert!(fields_ok(r.header));
        let r2 = next_record(&buf, r.end).unwrap().unwrap();
        assert_eq!(op(r2.header), Some(OP_INDEX_DATA));
        assert!(next_record(&buf, r2.end).unwrap().is_none());
        // Cut inside the data, inside the header.
        assert_eq!(
            next_record(&a[..a.len() - 1], 0).unwrap_err(),
            Cut::Data { data_len: 3 }
        );
        assert_eq!(next_record(&a[..6], 0).unwrap_err(), Cut::Header);
        // A field without `=`, a field longer than the header.
        assert!(!fields_ok(&[1, 0, 0, 0, b'x']));
        assert!(!fields_ok(&[9, 0, 0, 0, b'x']));
    }
}
