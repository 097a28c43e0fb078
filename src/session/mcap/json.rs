//! Foxglove-style `json` messages (schema encoding `jsonschema`), flattened like CDR messages.
//!
//! Each message is one JSON object. Numbers and booleans become f64 channels named by their dotted path
//! (`pose.position.x`), array elements `name[i]`; strings and `null` are not channels. The literals `NaN`,
//! `Infinity` and `-Infinity` (which Python's `json.dumps` writes) are accepted as numbers. The message time is
//! `header.stamp` (`{"sec", "nanosec"}` as ROS 2 JSON bridges write it) or the top-level `timestamp`
//! (`{"sec", "nsec"}`, the Foxglove schemas' field); those fields are not channels. Channels appear in the order
//! the first messages contain them; a message that lacks a channel gets NaN.
//!
//! The flattener is a small hand-written tokenizer rather than `serde_json::Value`, so no tree is built per
//! message. The schema (a JSON Schema document) is checked to be valid JSON; messages are flattened from their
//! own content, so fields the schema does not list are kept too.

use super::cdr::{Columns, MAX_ARRAY_CHANNELS};
use std::collections::HashMap;
use std::fmt;

/// Why one JSON message could not be flattened.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JsonError {
    /// Byte offset in the message.
    pub offset: usize,
    pub message: String,
}

impl fmt::Display for JsonError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "invalid JSON at byte {}: {}", self.offset, self.message)
    }
}

/// Check that a `jsonschema` schema is valid JSON (an object); the error names line and column.
pub fn check_schema(data: &[u8]) -> Result<(), String> {
    if data.iter().all(|b| b.is_ascii_whitespace()) {
        return Ok(());
    }
    match serde_json::from_slice::<serde_json::Value>(data) {
        Ok(serde_json::Value::Object(_)) => Ok(()),
        Ok(_) => Err("the JSON schema is not a JSON object".to_string()),
        Err(e) => Err(format!(
            "the JSON schema is not valid JSON: line {} column {}: {e}",
            e.line(),
            e.column()
        )),
    }
}

/// Per-stream state of the flattener: which column each path went to.
#[derive(Debug, Default, Clone)]
pub struct JsonState {
    index: HashMap<String, u32>,
}

/// Time fields found in a message.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
struct Stamp {
    sec: Option<f64>,
    nsec: Option<f64>,
}

struct Parser<'a> {
    s: &'a [u8],
    pos: usize,
    path: String,
    depth: usize,
}

const MAX_DEPTH: usize = 128;

impl JsonState {
    pub fn new() -> Self {
        Self::default()
    }

    /// Flatten one message into the current row of `out` and end the row; returns `header.stamp` /
    /// `timestamp` in ns when present. On error the row is discarded.
    pub fn decode(&mut self, data: &[u8], out: &mut Columns) -> Result<Option<i64>, JsonError> {
        let mut p = Parser {
            s: data,
            pos: 0,
            path: String::new(),
            depth: 0,
        };
        let mut stamp = Stamp::default();
        let res = (|| {
            p.ws();
            if p.peek() != Some(b'{') {
                return Err(p.err("a message must be a JSON object"));
            }
            p.value(self, out, &mut stamp)?;
            p.ws();
            if p.pos != p.s.len() {
                return Err(p.err("unexpected data after the message object"));
            }
            Ok(())
        })();
        match res {
            Ok(()) => {
                out.end_row();
                Ok(match (stamp.sec, stamp.nsec) {
                    (Some(s), Some(n)) if s.is_finite() && n.is_finite() => Some(
                        (s as i64)
                            .saturating_mul(1_000_000_000)
                            .saturating_add(n as i64),
                    ),
                    (Some(s), None) if s.is_finite() => Some((s * 1e9) as i64),
                    _ => None,
                })
            }
            Err(e) => {
                out.abort_row();
                Err(e)
            }
        }
    }

    fn column(&mut self, path: &str, out: &mut Columns) -> u32 {
        if let Some(&c) = self.index.get(path) {
            return c;
        }
        let c = out.add_column(path.to_string());
        self.index.insert(path.to_string(), c);
        c
    }
}

impl Parser<'_> {
    fn err(&self, message: &str) -> JsonError {
        JsonError {
            offset: self.pos,
            message: message.to_string(),
        }
    }

    fn peek(&self) -> Option<u8> {
        self.s.get(self.pos).copied()
    }

    fn ws(&mut self) {
        while let Some(b' ' | b'\t' | b'\n' | b'\r') = self.peek() {
            self.pos += 1;
        }
    }

    fn expect(&mut self, c: u8) -> Result<(), JsonError> {
        self.ws();
        if self.peek() == Some(c) {
            self.pos += 1;
            Ok(())
        } else {
            Err(self.err(&format!("expected `{}`", c as char)))
        }
    }

    fn literal(&mut self, word: &[u8]) -> bool {
        if self.s[self.pos..].starts_with(word) {
            self.pos += word.len();
            true
        } else {
            false
        }
    }

    /// Parse a string; returns its content when it has no escapes (keys), else the decoded text.
    fn string(&mut self) -> Result<String, JsonError> {
        self.expect(b'"')?;
        let start = self.pos;
        let mut out: Option<Vec<u8>> = None;
        loop {
            match self.peek() {
                None => return Err(self.err("unterminated string")),
                Some(b'"') => {
                    let raw = &self.s[start..self.pos];
                    self.pos += 1;
                    let bytes = match out {
                        Some(v) => v,
                        None => raw.to_vec(),
                    };
                    return String::from_utf8(bytes).map_err(|_| self.err("string is not UTF-8"));
                }
                Some(b'\\') => {
                    let buf = out.get_or_insert_with(|| self.s[start..self.pos].to_vec());
                    let esc = self.s.get(self.pos + 1).copied();
                    self.pos += 2;
                    match esc {
                        Some(b'"') => buf.push(b'"'),
                        Some(b'\\') => buf.push(b'\\'),
                        Some(b'/') => buf.push(b'/'),
                        Some(b'b') => buf.push(8),
                        Some(b'f') => buf.push(12),
                        Some(b'n') => buf.push(b'\n'),
                        Some(b'r') => buf.push(b'\r'),
                        Some(b't') => buf.push(b'\t'),
                        Some(b'u') => {
                            let hex = self
                                .s
                                .get(self.pos..self.pos + 4)
                                .and_then(|h| std::str::from_utf8(h).ok())
                                .and_then(|h| u32::from_str_radix(h, 16).ok())
                                .ok_or_else(|| self.err("bad \\u escape"))?;
                            self.pos += 4;
                            let c = char::from_u32(hex).unwrap_or('\u{fffd}');
                            let mut tmp = [0u8; 4];
                            buf.extend_from_slice(c.encode_utf8(&mut tmp).as_bytes());
                        }
                        _ => return Err(self.err("bad escape in string")),
                    }
                }
                Some(c) => {
                    if let Some(buf) = out.as_mut() {
                        buf.push(c);
                    }
                    self.pos += 1;
                }
            }
        }
    }

    fn number(&mut self) -> Result<f64, JsonError> {
        let start = self.pos;
        if self.literal(b"NaN") {
            return Ok(f64::NAN);
        }
        if self.literal(b"Infinity") {
            return Ok(f64::INFINITY);
        }
        if self.literal(b"-Infinity") {
            return Ok(f64::NEG_INFINITY);
        }
        while let Some(b'0'..=b'9' | b'-' | b'+' | b'.' | b'e' | b'E') = self.peek() {
            self.pos += 1;
        }
        std::str::from_utf8(&self.s[start..self.pos])
            .ok()
            .and_then(|t| t.parse::<f64>().ok())
            .ok_or_else(|| JsonError {
                offset: start,
                message: "expected a JSON value".to_string(),
            })
    }

    fn emit(&mut self, state: &mut JsonState, out: &mut Columns, stamp: &mut Stamp, v: f64) {
        match self.path.as_str() {
            "header.stamp.sec" | "timestamp.sec" => stamp.sec = Some(v),
            "header.stamp.nanosec"
            | "header.stamp.nsec"
            | "timestamp.nsec"
            | "timestamp.nanosec" => stamp.nsec = Some(v),
            path => {
                let c = state.column(path, out);
                out.set(c, v);
            }
        }
    }

    fn value(
        &mut self,
        state: &mut JsonState,
        out: &mut Columns,
        stamp: &mut Stamp,
    ) -> Result<(), JsonError> {
        self.ws();
        match self.peek() {
            Some(b'{') => {
                self.depth += 1;
                if self.depth > MAX_DEPTH {
                    return Err(self.err("nested more than 128 levels deep"));
                }
                self.pos += 1;
                self.ws();
                if self.peek() == Some(b'}') {
                    self.pos += 1;
                    self.depth -= 1;
                    return Ok(());
                }
                loop {
                    let key = self.string()?;
                    self.expect(b':')?;
                    let base = self.path.len();
                    if base > 0 {
                        self.path.push('.');
                    }
                    self.path.push_str(&key);
                    self.value(state, out, stamp)?;
                    self.path.truncate(base);
                    self.ws();
                    match self.peek() {
                        Some(b',') => {
                            self.pos += 1;
                        }
                        Some(b'}') => {
                            self.pos += 1;
                            break;
                        }
                        _ => return Err(self.err("expected `,` or `}` in object")),
                    }
                }
                self.depth -= 1;
                Ok(())
            }
            Some(b'[') => {
                self.depth += 1;
                if self.depth > MAX_DEPTH {
                    return Err(self.err("nested more than 128 levels deep"));
                }
                self.pos += 1;
                self.ws();
                if self.peek() == Some(b']') {
                    self.pos += 1;
                    self.depth -= 1;
                    return Ok(());
                }
                let mut i = 0usize;
                loop {
                    let base = self.path.len();
                    if i < MAX_ARRAY_CHANNELS {
                        self.path.push_str(&format!("[{i}]"));
                        self.value(state, out, stamp)?;
                    } else {
                        out.arrays_truncated = true;
                        // Parse past without output: a path no emit can match.
                        let saved = std::mem::take(&mut self.path);
                        let mut sink = Columns::new();
                        let mut sink_state = JsonState::new();
                        let mut sink_stamp = Stamp::default();
                        self.value(&mut sink_state, &mut sink, &mut sink_stamp)?;
                        self.path = saved;
                    }
                    self.path.truncate(base);
                    i += 1;
                    self.ws();
                    match self.peek() {
                        Some(b',') => {
                            self.pos += 1;
                        }
                        Some(b']') => {
                            self.pos += 1;
                            break;
                        }
                        _ => return Err(self.err("expected `,` or `]` in array")),
                    }
                }
                self.depth -= 1;
                Ok(())
            }
            Some(b'"') => {
                self.string()?;
                Ok(())
            }
            Some(b't') if self.literal(b"true") => {
                self.emit(state, out, stamp, 1.0);
                Ok(())
            }
            Some(b'f') if self.literal(b"false") => {
                self.emit(state, out, stamp, 0.0);
                Ok(())
            }
            Some(b'n') if self.literal(b"null") => Ok(()),
            Some(_) => {
                let v = self.number()?;
                self.emit(state, out, stamp, v);
                Ok(())
            }
            None => Err(self.err("unexpected end of message")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Replay finding (docs/fuzzing.md, `json_decode`): seconds so large that sec × 10⁹ saturates made adding
    /// the nanoseconds overflow (a panic with overflow checks, a wrapped negative time without).
    #[test]
    fn a_stamp_beyond_the_i64_range_saturates_instead_of_overflowing() {
        let mut st = JsonState::new();
        let mut out = Columns::new();
        let msg = br#"{"header": {"stamp": {"sec": 0718000000000, "nsec": 395}}}"#;
        assert_eq!(st.decode(msg, &mut out).unwrap(), Some(i64::MAX));
    }

    #[test]
    fn flattens_nested_objects_arrays_and_stamp() {
        let mut st = JsonState::new();
        let mut out = Columns::new();
        let msg = br#"{"header": {"stamp": {"sec": 3, "nanosec": 250}, "frame_id": "base"},
                       "pose": {"position": {"x": 1.5, "y": -2e-3, "z": NaN}}, "ok": true,
                       "q": [1, 2, {"a": 3}], "s": "text \"quoted\" \u00e9", "n": null}"#;
        let t = st.decode(msg, &mut out).unwrap();
        assert_eq!(t, Some(3_000_000_250));
        assert_eq!(
            out.names,
            vec![
                "pose.position.x",
                "pose.position.y",
                "pose.position.z",
                "ok",
                "q[0]",
                "q[1]",
                "q[2].a"
            ]
        );
        assert_eq!(out.cols[0], vec![1.5]);
        assert_eq!(out.cols[1], vec![-2e-3]);
        assert!(out.cols[2][0].is_nan());
        assert_eq!(out.cols[3], vec![1.0]);
        assert_eq!(out.cols[6], vec![3.0]);
        // A second message lacking fields gets NaN there.
        st.decode(
            br#"{"ok": false, "timestamp": {"sec": 1, "nsec": 2}}"#,
            &mut out,
        )
        .unwrap();
        assert!(out.cols[0][1].is_nan());
        assert_eq!(out.cols[3][1], 0.0);
    }

    #[test]
    fn errors_name_the_offset() {
        let mut st = JsonState::new();
        let mut out = Columns::new();
        let e = st.decode(br#"{"a": 1,, }"#, &mut out).unwrap_err();
        assert_eq!(e.offset, 8);
        let e = st.decode(b"[1]", &mut out).unwrap_err();
        assert!(e.message.contains("object"));
        assert_eq!(out.nrows, 0);
        assert!(
            check_schema(b"{\"type\": \n\"object\",}")
                .unwrap_err()
                .contains("line 2")
        );
    }
}
