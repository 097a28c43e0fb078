//! The test session shared by the exchange-format tests (ELAN, Label Studio): 20 s of one 100 Hz twist stream.

use assert_cmd::Command;
use std::path::{Path, PathBuf};
use surgemark::annotate::Segment;
use surgemark::session::mcap::write::{WriteOptions, write_session};
use surgemark::session::{Channel, Session, Stream, load_session};

/// First timestamp of the test session (time 0 of the exported files).
pub const T0: i64 = 1_700_000_000_000_000_000;
pub const MS: i64 = 1_000_000;
/// The test session: 2001 samples every 10 ms, so it ends at 20 000 ms + one 10 ms sample.
pub const SESSION_END_MS: i64 = 20_010;

/// A fixture of `tests/fixtures/<dir>/`.
pub fn fixture(dir: &str, name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(dir)
        .join(name)
}

pub fn bin() -> Command {
    Command::cargo_bin("surgemark").unwrap()
}

/// `t` ms after the session's first timestamp, in ns.
pub fn ms(t: i64) -> i64 {
    T0 + t * MS
}

pub fn seg(a: i64, b: i64, label: &str) -> Segment {
    Segment::new(ms(a), ms(b), label)
}

/// Sample `i` of channel `k` of the test session.
pub fn value(i: i64, k: usize) -> f64 {
    (i as f64 * 0.01 + k as f64).sin()
}

/// The test session written as MCAP into `dir`, and as loaded back.
pub fn session_in(dir: &Path, name: &str) -> (PathBuf, Session) {
    let mut st = Stream::new("/PSM1/measured_cv", "");
    st.timestamps = (0..2001).map(|i| T0 + i * 10 * MS).collect();
    st.channels = ["twist.linear.x", "twist.linear.y", "twist.linear.z"]
        .iter()
        .enumerate()
        .map(|(k, n)| Channel {
            name: n.to_string(),
            values: (0..2001).map(|i| value(i, k)).collect(),
        })
        .collect();
    let mut s = Session::default();
    s.streams.push(st);
    let path = dir.join(format!("{name}.mcap"));
    write_session(&s, &path, WriteOptions::default()).unwrap();
    let loaded = load_session(&path).unwrap();
    (path, loaded)
}
