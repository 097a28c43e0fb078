//! Length checks of MCAP record bodies before they go to the `mcap` crate's parser.
//!
//! The `mcap` crate (0.26, through `binrw`) reserves the length a string, byte array or map declares before it
//! reads it, so a record of a few bytes declaring a 1.9 GB topic name makes it allocate 1.9 GB (found by the
//! `mcap_read` fuzz target, docs/fuzzing.md). [`fields_fit`] walks a record's fields as the MCAP specification
//! lays them out (<https://mcap.dev/spec>, "Records") and refuses any length prefix longer than the bytes that
//! remain, so only records whose every declared length is backed by bytes in the file reach that parser.

use byteorder::{ByteOrder, LittleEndian as LE};
use mcap::records::op;

struct Fields<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Fields<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        let rest = self.b.len() - self.pos;
        if n > rest {
            return Err(format!(
                "{what} needs {n} bytes but the record has {rest} left"
            ));
        }
        let s = &self.b[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn fixed(&mut self, n: usize, what: &str) -> Result<(), String> {
        self.take(n, what).map(|_| ())
    }

    fn u32(&mut self, what: &str) -> Result<u64, String> {
        Ok(LE::read_u32(self.take(4, what)?) as u64)
    }

    fn u64(&mut self, what: &str) -> Result<u64, String> {
        Ok(LE::read_u64(self.take(8, what)?))
    }

    /// A field of `len` bytes whose length was read from the file.
    fn declared(&mut self, len: u64, what: &str) -> Result<&'a [u8], String> {
        let rest = (self.b.len() - self.pos) as u64;
        if len > rest {
            return Err(format!(
                "{what} declares {len} bytes but the record has {rest} left"
            ));
        }
        self.take(len as usize, what)
    }

    /// `uint32` length + bytes (strings and the schema's data).
    fn string(&mut self, what: &str) -> Result<(), String> {
        let n = self.u32(what)?;
        self.declared(n, what).map(|_| ())
    }

    /// `uint64` length + bytes (attachment data, chunk records).
    fn bytes64(&mut self, what: &str) -> Result<(), String> {
        let n = self.u64(what)?;
        self.declared(n, what).map(|_| ())
    }

    /// `Map<string, string>`: `uint32` byte length, then key/value strings that must end exactly there.
    fn string_map(&mut self, what: &str) -> Result<(), String> {
        let n = self.u32(what)?;
        let mut inner = Fields {
            b: self.declared(n, what)?,
            pos: 0,
        };
        while inner.pos < inner.b.len() {
            inner.string(what)?;
            inner.string(what)?;
        }
        Ok(())
    }

    /// An array or map of fixed-size entries behind a `uint32` byte length.
    fn fixed_array(&mut self, entry: usize, what: &str) -> Result<(), String> {
        let n = self.u32(what)?;
        let body = self.declared(n, what)?;
        if body.len() % entry != 0 {
            return Err(format!(
                "{what} is {} bytes, not a whole number of {entry}-byte entries",
                body.len()
            ));
        }
        Ok(())
    }
}

/// Whether every length a record of kind `opcode` declares fits in `body`. Unknown opcodes pass (their bodies
/// are skipped, never parsed).
pub fn fields_fit(opcode: u8, body: &[u8]) -> Result<(), String> {
    let mut f = Fields { b: body, pos: 0 };
    match opcode {
        op::HEADER => {
            f.string("the profile")?;
            f.string("the library")?;
        }
        op::FOOTER => f.fixed(20, "the footer")?,
        op::SCHEMA => {
            f.fixed(2, "the schema id")?;
            f.string("the schema name")?;
            f.string("the schema encoding")?;
            f.string("the schema data")?;
        }
        op::CHANNEL => {
            f.fixed(4, "the channel and schema ids")?;
            f.string("the topic")?;
            f.string("the message encoding")?;
            f.string_map("the channel metadata")?;
        }
        op::MESSAGE => f.fixed(22, "the message header")?,
        op::CHUNK => {
            f.fixed(28, "the chunk header")?;
            f.string("the chunk compression")?;
            f.bytes64("the chunk records")?;
        }
        op::MESSAGE_INDEX => {
            f.fixed(2, "the channel id")?;
            f.fixed_array(16, "the message index")?;
        }
        op::CHUNK_INDEX => {
            f.fixed(32, "the chunk index times and offsets")?;
            f.fixed_array(10, "the message index offsets")?;
            f.fixed(8, "the message index length")?;
            f.string("the chunk compression")?;
            f.fixed(16, "the chunk sizes")?;
        }
        op::ATTACHMENT => {
            f.fixed(16, "the attachment times")?;
            f.string("the attachment name")?;
            f.string("the attachment media type")?;
            f.bytes64("the attachment data")?;
            f.fixed(4, "the attachment CRC")?;
        }
        op::ATTACHMENT_INDEX => {
            f.fixed(40, "the attachment index offsets and times")?;
            f.string("the attachment name")?;
            f.string("the attachment media type")?;
        }
        op::STATISTICS => {
            f.fixed(42, "the statistics counts and times")?;
            f.fixed_array(10, "the channel message counts")?;
        }
        op::METADATA => {
            f.string("the metadata name")?;
            f.string_map("the metadata")?;
        }
        op::METADATA_INDEX => {
            f.fixed(16, "the metadata index offsets")?;
            f.string("the metadata name")?;
        }
        op::SUMMARY_OFFSET => f.fixed(17, "the summary offset")?,
        op::DATA_END => f.fixed(4, "the data end CRC")?,
        _ => {}
    }
    Ok(())
}

/// The summary section of a file that ends with a footer and the magic: each record's lengths checked with
/// [`fields_fit`] before `mcap::read::Summary::read` may parse it. `Ok(())` when there is no summary section.
pub fn summary_fits(bytes: &[u8], magic_len: usize) -> Result<(), String> {
    // Footer record: opcode, u64 length (20), summary_start u64, summary_offset_start u64, crc u32; then magic.
    const FOOTER: usize = 1 + 8 + 20;
    if bytes.len() < magic_len + FOOTER + magic_len {
        return Ok(());
    }
    let at = bytes.len() - magic_len - FOOTER;
    let footer = &bytes[at..at + FOOTER];
    if footer[0] != op::FOOTER {
        return Ok(());
    }
    let start = LE::read_u64(&footer[9..17]);
    if start == 0 {
        return Ok(());
    }
    if start < magic_len as u64 || start > at as u64 {
        return Err(format!(
            "the footer puts the summary section at byte {start}, outside the file's {} bytes of records",
            at
        ));
    }
    let mut pos = start as usize;
    while pos < at {
        if at - pos < 9 {
            return Err(format!("a summary record at byte {pos} is cut off"));
        }
        let opcode = bytes[pos];
        let len = LE::read_u64(&bytes[pos + 1..pos + 9]);
        if len > (at - pos - 9) as u64 {
            return Err(format!(
                "the summary record at byte {pos} declares {len} bytes, past the footer"
            ));
        }
        let body = &bytes[pos + 9..pos + 9 + len as usize];
        fields_fit(opcode, body).map_err(|e| format!("summary record at byte {pos}: {e}"))?;
        pos += 9 + len as usize;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn string(s: &str) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s.as_bytes());
        v
    }

    fn channel(topic_len_override: Option<u32>) -> Vec<u8> {
        let mut b = vec![1, 0, 1, 0];
        let mut topic = string("/PSM1/measured_cp");
        if let Some(n) = topic_len_override {
            topic[..4].copy_from_slice(&n.to_le_bytes());
        }
        b.extend(topic);
        b.extend(string("cdr"));
        let mut map = string("k");
        map.extend(string("v"));
        b.extend((map.len() as u32).to_le_bytes());
        b.extend(map);
        b
    }

    #[test]
    fn a_well_formed_channel_fits() {
        assert_eq!(fields_fit(op::CHANNEL, &channel(None)), Ok(()));
    }

    #[test]
    fn a_topic_longer_than_the_record_is_refused_with_its_field_named() {
        let e = fields_fit(op::CHANNEL, &channel(Some(1_937_055_853))).unwrap_err();
        assert!(e.contains("the topic declares 1937055853 bytes"), "{e}");
    }

    #[test]
    fn a_map_entry_running_past_the_map_is_refused() {
        let mut b = string("meta");
        let mut map = string("key");
        map.extend(string("value"));
        // The map says it is shorter than its entries.
        b.extend(((map.len() - 2) as u32).to_le_bytes());
        b.extend(map);
        let e = fields_fit(op::METADATA, &b).unwrap_err();
        assert!(e.contains("the metadata"), "{e}");
    }

    #[test]
    fn a_statistics_map_of_partial_entries_is_refused() {
        let mut b = vec![0u8; 42];
        b.extend(7u32.to_le_bytes());
        b.extend([0u8; 7]);
        assert!(
            fields_fit(op::STATISTICS, &b)
                .unwrap_err()
                .contains("10-byte entries")
        );
    }
}
