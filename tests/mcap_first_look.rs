//! The first look at a long recording (`read_mcap_first`, `load_first`): only the chunks that start in the first
//! minutes are read, what is read is exactly the start of the whole read, and files where it would not be
//! quicker (every chunk in the window, no chunk index) give `None`.

use surgemark::session::mcap::{
    Compression, Source, WriteOptions, read_mcap, read_mcap_first, write_session,
};
use surgemark::session::{Channel, Session, Stream, load_first};

const T0: i64 = 1_700_000_000_000_000_000;

/// Two PSM pose streams at `hz` for `secs` seconds.
fn session(secs: i64, hz: i64) -> Session {
    let mut s = Session::default();
    let n = (secs * hz) as usize;
    for (k, topic) in ["/PSM1/measured_cp", "/PSM2/measured_cp"]
        .iter()
        .enumerate()
    {
        let mut st = Stream::new(*topic, "");
        st.timestamps = (0..n as i64)
            .map(|i| T0 + i * 1_000_000_000 / hz + k as i64)
            .collect();
        for (c, name) in ["pose.position.x", "pose.position.y", "pose.position.z"]
            .iter()
            .enumerate()
        {
            st.channels.push(Channel {
                name: name.to_string(),
                values: (0..n).map(|i| (i as f64 * 0.01 + c as f64).sin()).collect(),
            });
        }
        for name in [
            "pose.orientation.x",
            "pose.orientation.y",
            "pose.orientation.z",
        ] {
            st.channels.push(Channel {
                name: name.into(),
                values: vec![0.0; n],
            });
        }
        st.channels.push(Channel {
            name: "pose.orientation.w".into(),
            values: vec![1.0; n],
        });
        s.streams.push(st);
    }
    s
}

fn write(s: &Session, opts: WriteOptions) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("Long_T001.mcap");
    write_session(s, &p, opts).unwrap();
    (dir, p)
}

fn uncompressed() -> WriteOptions {
    WriteOptions {
        compression: Compression::None,
        ..WriteOptions::default()
    }
}

#[test]
fn the_first_look_reads_the_first_minutes_and_they_are_the_start_of_the_whole_read() {
    // 10 minutes at 100 Hz, uncompressed: ~20 chunks of 1 MiB.
    let (_dir, p) = write(&session(600, 100), uncompressed());
    let bytes = std::fs::read(&p).unwrap();
    let src = || Source {
        bytes: &bytes,
        map: None,
    };
    let whole = read_mcap(src(), &mut |_| {}).unwrap();
    let first = read_mcap_first(src(), 120_000_000_000, &mut |_| {})
        .unwrap()
        .expect("a long chunked file has a first look");
    assert!(first.content_hash.is_empty(), "no hash of a part");
    assert!(!whole.content_hash.is_empty());
    assert_eq!(first.streams.len(), whole.streams.len());
    for (f, w) in first.streams.iter().zip(&whole.streams) {
        assert_eq!(f.topic, w.topic);
        let n = f.timestamps.len();
        let last = *f.timestamps.last().unwrap();
        assert!(
            last >= T0 + 120_000_000_000,
            "{}: the first look covers at least 2 minutes, ends at {} s",
            f.topic,
            (last - T0) as f64 * 1e-9
        );
        assert!(
            last < T0 + 200_000_000_000,
            "{}: and not much more ({} s)",
            f.topic,
            (last - T0) as f64 * 1e-9
        );
        assert!(n < w.timestamps.len() / 3);
        assert_eq!(f.timestamps[..], w.timestamps[..n]);
        for (fc, wc) in f.channels.iter().zip(&w.channels) {
            assert_eq!(fc.name, wc.name);
            assert_eq!(fc.values[..], wc.values[..n]);
        }
    }
    let s = load_first(&p, 120_000_000_000).unwrap().unwrap();
    assert_eq!(s.meta.id, "Long_T001");
    assert!(s.meta.content_hash.is_empty());
    assert!(
        !s.groups.is_empty(),
        "channel groups are found in the first look too"
    );
}

#[test]
fn no_first_look_when_every_chunk_starts_in_the_window_or_there_is_no_chunk_index() {
    let (_dir, p) = write(&session(600, 100), uncompressed());
    assert!(
        load_first(&p, 3_600_000_000_000).unwrap().is_none(),
        "a window longer than the recording"
    );
    let (_dir2, p2) = write(&session(30, 100), uncompressed());
    assert!(
        load_first(&p2, 120_000_000_000).unwrap().is_none(),
        "one chunk"
    );
    let (_dir3, p3) = write(
        &session(600, 100),
        WriteOptions {
            chunked: false,
            ..uncompressed()
        },
    );
    assert!(
        load_first(&p3, 120_000_000_000).unwrap().is_none(),
        "no chunk index"
    );
    let bad = _dir3.path().join("notes.txt");
    std::fs::write(&bad, "x").unwrap();
    assert!(
        load_first(&bad, 1).is_err(),
        "not an MCAP file: the same error as load_session"
    );
}
