//! Bad MCAP input: each case gives a known error or warning, and nothing panics.

use proptest::prelude::*;
use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::Path;
use surgemark::session::mcap::write::{joint_state_schema, pose_stamped_schema};
use surgemark::session::mcap::{Compression, Source, WriteOptions, read_mcap, write_session};
use surgemark::session::{Channel, LoadError, Session, Stream, load_session};

const MAGIC: &[u8] = b"\x89MCAP0\r\n";
const T0: u64 = 1_718_000_000_000_000_000;

fn read(bytes: &[u8]) -> surgemark::session::mcap::ReadOutput {
    read_mcap(Source { bytes, map: None }, &mut |_| {}).unwrap()
}

fn warnings_text(out: &surgemark::session::mcap::ReadOutput) -> String {
    out.warnings.join("\n")
}

/// One message per entry, written with the mcap crate: (topic, schema name, schema encoding, schema text,
/// message encoding, log time, data).
struct Msg<'a> {
    topic: &'a str,
    schema: &'a str,
    schema_encoding: &'a str,
    schema_text: &'a str,
    encoding: &'a str,
    log_time: u64,
    data: Vec<u8>,
}

fn mcap_file(msgs: &[Msg<'_>]) -> Vec<u8> {
    let mut buf = Cursor::new(Vec::new());
    {
        let mut w = mcap::WriteOptions::new()
            .profile("ros2")
            .create(&mut buf)
            .unwrap();
        let mut channels: BTreeMap<String, u16> = BTreeMap::new();
        for (i, m) in msgs.iter().enumerate() {
            let id = match channels.get(m.topic) {
                Some(&id) => id,
                None => {
                    let sid = w
                        .add_schema(m.schema, m.schema_encoding, m.schema_text.as_bytes())
                        .unwrap();
                    let id = w
                        .add_channel(sid, m.topic, m.encoding, &BTreeMap::new())
                        .unwrap();
                    channels.insert(m.topic.to_string(), id);
                    id
                }
            };
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: id,
                    sequence: i as u32,
                    log_time: m.log_time,
                    publish_time: m.log_time,
                },
                &m.data,
            )
            .unwrap();
        }
        w.finish().unwrap();
    }
    buf.into_inner()
}

/// Little-endian CDR of a PoseStamped with the given stamp and 7 values.
fn pose_cdr(stamp_ns: u64, v: [f64; 7]) -> Vec<u8> {
    let mut d = vec![0, 1, 0, 0];
    d.extend_from_slice(&((stamp_ns / 1_000_000_000) as i32).to_le_bytes());
    d.extend_from_slice(&((stamp_ns % 1_000_000_000) as u32).to_le_bytes());
    d.extend_from_slice(&5u32.to_le_bytes());
    d.extend_from_slice(b"base\0");
    d.extend_from_slice(&[0; 7]); // pad body offset 17 → 24 (f64 alignment)
    for x in v {
        d.extend_from_slice(&x.to_le_bytes());
    }
    d
}

fn pose(topic: &str, log_time: u64, data: Vec<u8>) -> Msg<'_> {
    Msg {
        topic,
        schema: "geometry_msgs/msg/PoseStamped",
        schema_encoding: "ros2msg",
        schema_text: Box::leak(pose_stamped_schema().into_boxed_str()),
        encoding: "cdr",
        log_time,
        data,
    }
}

fn small_session(n: usize) -> Session {
    let mut s = Session::default();
    for (k, topic) in ["/PSM1/measured_cp", "/PSM2/measured_cp"]
        .iter()
        .enumerate()
    {
        let mut st = Stream::new(*topic, "");
        st.timestamps = (0..n as i64)
            .map(|i| T0 as i64 + i * 5_000_000 + k as i64)
            .collect();
        for name in [
            "pose.position.x",
            "pose.position.y",
            "pose.position.z",
            "pose.orientation.x",
            "pose.orientation.y",
            "pose.orientation.z",
            "pose.orientation.w",
        ] {
            st.channels.push(Channel {
                name: name.into(),
                values: (0..n).map(|i| i as f64 * 0.001 + k as f64).collect(),
            });
        }
        s.streams.push(st);
    }
    s
}

fn written(n: usize, opts: WriteOptions) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("s.mcap");
    write_session(&small_session(n), &p, opts).unwrap();
    std::fs::read(p).unwrap()
}

/// Top-level records: (offset, opcode, body range).
fn records(bytes: &[u8]) -> Vec<(usize, u8, std::ops::Range<usize>)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() - 8 {
        let op = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        out.push((pos, op, pos + 9..pos + 9 + len));
        if op == 0x02 {
            break;
        }
        pos += 9 + len;
    }
    out
}

fn record(op: u8, body: &[u8]) -> Vec<u8> {
    let mut r = vec![op];
    r.extend_from_slice(&(body.len() as u64).to_le_bytes());
    r.extend_from_slice(body);
    r
}

fn mstr(s: &str) -> Vec<u8> {
    let mut v = (s.len() as u32).to_le_bytes().to_vec();
    v.extend_from_slice(s.as_bytes());
    v
}

#[test]
fn empty_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("empty.mcap");
    std::fs::write(&p, b"").unwrap();
    let e = load_session(&p).unwrap_err();
    assert!(matches!(e, LoadError::Mcap { .. }));
    assert_eq!(
        e.to_string(),
        format!(
            "{}: the file is empty (0 bytes), not an MCAP recording",
            p.display()
        )
    );
}

#[test]
fn bad_magic() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("text.mcap");
    std::fs::write(&p, b"timestamp,x,y\n1,2,3\n").unwrap();
    let e = load_session(&p).unwrap_err().to_string();
    assert!(
        e.ends_with(
            "not an MCAP file: it starts with 74 69 6d 65 73 74 61 6d instead of the MCAP magic 89 4d 43 41 50 30 \
             0d 0a (\"\\x89MCAP0\\r\\n\")"
        ),
        "{e}"
    );
}

#[test]
fn missing_file_and_unknown_extension() {
    let e = load_session(Path::new("/nonexistent/dir/x.mcap"))
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("cannot read /nonexistent/dir/x.mcap: "),
        "{e}"
    );
    let e = load_session(Path::new("trial.txt"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown session format `.txt`"), "{e}");
}

#[test]
fn truncated_files_keep_complete_messages() {
    let n = 400;
    let session = small_session(n);
    for opts in [
        WriteOptions {
            compression: Compression::None,
            chunked: false,
            ..WriteOptions::default()
        },
        WriteOptions {
            compression: Compression::Zstd,
            chunked: true,
            ..WriteOptions::default()
        },
        WriteOptions {
            compression: Compression::Lz4,
            chunked: true,
            ..WriteOptions::default()
        },
        WriteOptions {
            compression: Compression::None,
            chunked: true,
            ..WriteOptions::default()
        },
    ] {
        let full = written(n, opts);
        for frac in [0.3, 0.55, 0.8, 0.97] {
            let cut = (full.len() as f64 * frac) as usize;
            let out = read(&full[..cut]);
            let w = warnings_text(&out);
            assert!(
                w.contains("the file is truncated: it ends at byte")
                    && w.contains("every complete message before that was kept")
                    || w.contains("the file is truncated after its data section"),
                "{opts:?} {frac}: {w}"
            );
            let kept: usize = out.streams.iter().map(|s| s.len()).sum();
            assert!(kept <= 2 * n, "{opts:?} {frac}: kept {kept}");
            // Uncompressed data is cut at a byte: every message before the cut survives. A compressed
            // chunk that is cut off gives back only its blocks that decompress (zstd blocks are up to
            // 128 KiB, larger than this whole file), so nothing of it may be left.
            if opts.compression == Compression::None {
                assert!(kept > 0, "{opts:?} {frac}: kept nothing");
            }
            // What was kept is exactly the start of each stream.
            for s in &out.streams {
                let orig = session.stream(&s.topic).unwrap();
                assert_eq!(s.timestamps[..], orig.timestamps[..s.len()]);
                for c in &s.channels {
                    assert_eq!(
                        c.values[..],
                        orig.channel(&c.name).unwrap().values[..s.len()]
                    );
                }
            }
        }
        // Unchunked: every message whose record is complete is kept.
        if !opts.chunked {
            let recs = records(&full);
            let msgs: Vec<_> = recs.iter().filter(|r| r.1 == 0x05).collect();
            let cut = msgs[300].2.end + 4; // inside message 301's record
            let out = read(&full[..cut]);
            let kept: usize = out.streams.iter().map(|s| s.len()).sum();
            assert_eq!(kept, 301);
            assert!(
                warnings_text(&out).contains("inside a message record (that message is lost)"),
                "{}",
                warnings_text(&out)
            );
        }
    }
    // Only the magic left.
    let out = read(MAGIC);
    assert!(out.streams.is_empty());
    assert!(warnings_text(&out).contains("the file is truncated: it ends at byte 8"));
}

#[test]
fn chunk_crc_mismatch_skips_the_chunk() {
    let full = written(
        400,
        WriteOptions {
            compression: Compression::None,
            chunked: true,
            ..WriteOptions::default()
        },
    );
    let chunks: Vec<_> = records(&full).into_iter().filter(|r| r.1 == 0x06).collect();
    assert!(!chunks.is_empty());
    let mut bad = full.clone();
    // Flip a bit in the last byte of the first chunk's records (a float of its last message).
    let at = chunks[0].2.end - 1;
    bad[at] ^= 0x40;
    let out = read(&bad);
    let w = warnings_text(&out);
    assert!(
        w.contains(&format!(
            "chunk at byte {}: CRC mismatch (stored ",
            chunks[0].0
        )) && w.contains("the chunk is corrupt; its messages were skipped"),
        "{w}"
    );
    let good = read(&full);
    let kept: usize = out.streams.iter().map(|s| s.len()).sum();
    let all: usize = good.streams.iter().map(|s| s.len()).sum();
    assert!(kept < all);
    if chunks.len() > 1 {
        assert!(kept > 0);
    }
}

#[test]
fn unsupported_compression() {
    let schema = pose_stamped_schema();
    let mut f = MAGIC.to_vec();
    f.extend(record(0x01, &[mstr("ros2"), mstr("hand")].concat()));
    let mut s = 1u16.to_le_bytes().to_vec();
    s.extend(mstr("geometry_msgs/msg/PoseStamped"));
    s.extend(mstr("ros2msg"));
    s.extend(mstr(&schema));
    f.extend(record(0x03, &s));
    let mut c = 1u16.to_le_bytes().to_vec();
    c.extend(1u16.to_le_bytes());
    c.extend(mstr("/PSM1/measured_cp"));
    c.extend(mstr("cdr"));
    c.extend(0u32.to_le_bytes());
    f.extend(record(0x04, &c));
    let payload = b"BZh91AY&SY not really bzip2".to_vec();
    let mut chunk = Vec::new();
    chunk.extend(T0.to_le_bytes());
    chunk.extend(T0.to_le_bytes());
    chunk.extend(1000u64.to_le_bytes());
    chunk.extend(0u32.to_le_bytes());
    chunk.extend(mstr("bz2"));
    chunk.extend((payload.len() as u64).to_le_bytes());
    chunk.extend(&payload);
    f.extend(record(0x06, &chunk));
    f.extend(record(0x0F, &0u32.to_le_bytes()));
    f.extend(record(0x02, &[0u8; 20]));
    f.extend(MAGIC);
    let out = read(&f);
    assert_eq!(
        out.warnings,
        vec![
            "1 chunks use compression `bz2`, which is not supported (zstd, lz4 or none); their messages were \
             skipped"
                .to_string()
        ]
    );
    assert_eq!(out.streams.len(), 1);
    assert!(out.streams[0].is_empty());
}

#[test]
fn schema_that_does_not_match_its_data() {
    let good = pose_cdr(T0, [1.0; 7]);
    let mut short = good.clone();
    short.truncate(good.len() - 8); // one float64 missing
    let msgs = vec![
        pose("/PSM1/measured_cp", T0, good.clone()),
        pose("/PSM1/measured_cp", T0 + 1, good.clone()),
        pose("/PSM1/measured_cp", T0 + 2, short),
        pose("/PSM1/measured_cp", T0 + 3, good),
    ];
    let out = read(&mcap_file(&msgs));
    assert_eq!(
        out.warnings,
        vec![format!(
            "topic /PSM1/measured_cp: 1 of 4 messages could not be decoded and were skipped; first: message 2 \
             (log time {} ns): message has 76 bytes but its schema needs 56 bytes from byte 28 on: the data \
             does not match the schema",
            T0 + 2
        )]
    );
    assert_eq!(out.streams[0].len(), 3);
}

#[test]
fn strings_are_skipped_and_nan_is_kept() {
    let text = "std_msgs/Header header\nstring label\nfloat64 force\nstring[] notes\nfloat32 f\n===\n\
                MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";
    let mut d = vec![0, 1, 0, 0];
    d.extend(0i32.to_le_bytes());
    d.extend(5u32.to_le_bytes());
    d.extend(1u32.to_le_bytes());
    d.push(0);
    d.extend([0, 0, 0]); // body offset 13 → 16
    d.extend(6u32.to_le_bytes());
    d.extend(b"cut 1\0");
    d.extend([0; 6]); // 26 → 32
    d.extend(f64::NAN.to_le_bytes());
    d.extend(2u32.to_le_bytes());
    d.extend(2u32.to_le_bytes());
    d.extend(b"a\0");
    d.extend([0, 0]);
    d.extend(1u32.to_le_bytes());
    d.push(0);
    d.extend([0, 0, 0]);
    d.extend(f32::NAN.to_le_bytes());
    let json_msg = br#"{"label": "grasp", "force": NaN, "nested": {"name": "x", "v": -Infinity}}"#;
    let msgs = vec![
        Msg {
            topic: "/PSM1/custom",
            schema: "pkg/msg/Custom",
            schema_encoding: "ros2msg",
            schema_text: text,
            encoding: "cdr",
            log_time: T0,
            data: d,
        },
        Msg {
            topic: "/PSM1/json",
            schema: "Custom",
            schema_encoding: "jsonschema",
            schema_text: "{\"type\": \"object\"}",
            encoding: "json",
            log_time: T0,
            data: json_msg.to_vec(),
        },
    ];
    let out = read(&mcap_file(&msgs));
    let c = out
        .streams
        .iter()
        .find(|s| s.topic == "/PSM1/custom")
        .unwrap();
    let names: Vec<&str> = c.channels.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, vec!["force", "f"]);
    assert!(c.channels[0].values[0].is_nan() && c.channels[1].values[0].is_nan());
    // header.stamp 0.000000005 s is far from the log time: the log time is used, with a warning.
    assert_eq!(c.timestamps, vec![T0 as i64]);
    let j = out
        .streams
        .iter()
        .find(|s| s.topic == "/PSM1/json")
        .unwrap();
    let names: Vec<&str> = j.channels.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, vec!["force", "nested.v"]);
    assert!(j.channels[0].values[0].is_nan());
    assert_eq!(j.channels[1].values[0], f64::NEG_INFINITY);
    assert_eq!(
        out.warnings,
        vec![
            "topic /PSM1/custom: header.stamp is zero or more than 1 h from the log time in 1 of 1 messages; \
             their log time is used instead"
                .to_string()
        ]
    );
}

#[test]
fn unparseable_schema_names_the_line() {
    let text = "std_msgs/Header header\nfloat64 x\nfloat64[abc y\n===\nMSG: std_msgs/Header\n\
                builtin_interfaces/Time stamp\nstring frame_id\n";
    let msgs = vec![
        Msg {
            topic: "/PSM1/broken",
            schema: "pkg/msg/Broken",
            schema_encoding: "ros2msg",
            schema_text: text,
            encoding: "cdr",
            log_time: T0,
            data: vec![0, 1, 0, 0],
        },
        pose("/PSM1/measured_cp", T0, pose_cdr(T0, [0.5; 7])),
    ];
    let out = read(&mcap_file(&msgs));
    assert_eq!(
        out.warnings,
        vec![
            "topic /PSM1/broken: its schema `pkg/msg/Broken` (ros2msg) cannot be parsed: line 3: array type \
             `float64[abc` has no closing `]` at its end; channel skipped"
                .to_string()
        ]
    );
    // The other channel still loads.
    assert_eq!(out.streams.len(), 1);
    assert_eq!(out.streams[0].channels[6].values, vec![0.5]);
}

#[test]
fn unknown_encodings_are_skipped_by_topic() {
    let msgs = vec![
        Msg {
            topic: "/camera/image",
            schema: "foxglove.RawImage",
            schema_encoding: "protobuf",
            schema_text: "\x0a\x00",
            encoding: "protobuf",
            log_time: T0,
            data: vec![1, 2, 3],
        },
        Msg {
            topic: "/tf_idl",
            schema: "tf2_msgs/msg/TFMessage",
            schema_encoding: "ros2idl",
            schema_text: "module tf2_msgs { };",
            encoding: "cdr",
            log_time: T0,
            data: vec![0, 1, 0, 0],
        },
        Msg {
            topic: "/json_broken_schema",
            schema: "X",
            schema_encoding: "jsonschema",
            schema_text: "{\"type\":\n \"object\",,}",
            encoding: "json",
            log_time: T0,
            data: b"{}".to_vec(),
        },
    ];
    let out = read(&mcap_file(&msgs));
    assert!(out.streams.is_empty());
    assert_eq!(out.warnings.len(), 3, "{:?}", out.warnings);
    assert_eq!(
        out.warnings[0],
        "topic /camera/image: image messages in the `protobuf` encoding are not supported (cdr or json); channel \
         skipped"
    );
    assert_eq!(
        out.warnings[1],
        "topic /tf_idl: schema `tf2_msgs/msg/TFMessage` is in the ros2idl encoding, which is not supported (only \
         ros2msg); channel skipped"
    );
    assert!(
        out.warnings[2].starts_with(
            "topic /json_broken_schema: schema `X`: the JSON schema is not valid JSON: line 2 column"
        ),
        "{}",
        out.warnings[2]
    );
}

#[test]
fn bad_json_message_and_unsupported_cdr_encapsulation() {
    let mut plcdr = pose_cdr(T0, [1.0; 7]);
    plcdr[1] = 3; // PL_CDR_LE
    let msgs = vec![
        Msg {
            topic: "/j",
            schema: "J",
            schema_encoding: "jsonschema",
            schema_text: "{}",
            encoding: "json",
            log_time: T0,
            data: br#"{"a": 1, "b": }"#.to_vec(),
        },
        pose("/PSM1/measured_cp", T0, plcdr),
    ];
    let out = read(&mcap_file(&msgs));
    let w = warnings_text(&out);
    assert!(
        w.contains(&format!(
            "topic /j: 1 of 1 messages could not be decoded and were skipped; first: message 0 (log time {T0} ns): \
             invalid JSON at byte 14: expected a JSON value"
        )),
        "{w}"
    );
    assert!(
        w.contains(
            "CDR encapsulation 0003 is not supported (only plain CDR, 0000 big endian or 0001 little endian)"
        ),
        "{w}"
    );
}

#[test]
fn clock_jumps_are_sorted_and_reported() {
    let p = 5_000_000u64;
    let mut msgs = Vec::new();
    // 0..100 regular; then the clock jumps back 194 ms for 10 messages; then a 60 s gap.
    for i in 0..100u64 {
        let t = T0 + i * p;
        msgs.push(pose("/PSM1/measured_cp", t, pose_cdr(t, [i as f64; 7])));
    }
    for i in 0..10u64 {
        let t = T0 + 100 * p - 200_000_000 + 1_000_000 + i * p;
        msgs.push(pose(
            "/PSM1/measured_cp",
            t,
            pose_cdr(t, [1000.0 + i as f64; 7]),
        ));
    }
    let t = T0 + 60_000_000_000;
    msgs.push(pose("/PSM1/measured_cp", t, pose_cdr(t, [-1.0; 7])));
    let out = read(&mcap_file(&msgs));
    let s = &out.streams[0];
    assert!(s.timestamps.windows(2).all(|w| w[0] <= w[1]), "sorted");
    assert_eq!(s.len(), 111);
    // Values travel with their timestamps.
    let x = &s.channels[0].values;
    let first_jumped = s
        .timestamps
        .iter()
        .position(|&t| t == (T0 + 100 * p - 199_000_000) as i64)
        .unwrap();
    assert_eq!(x[first_jumped], 1000.0);
    assert_eq!(*x.last().unwrap(), -1.0);
    assert_eq!(
        out.warnings,
        vec![
            "topic /PSM1/measured_cp: time goes backward 1 times (largest jump back 194.000 ms at message 100); \
             messages were sorted by time"
                .to_string(),
            "topic /PSM1/measured_cp: 1 gaps longer than 100× the median period of 5.000 ms (largest 59.505 s \
             before message 110); the time line keeps them"
                .to_string()
        ]
    );
}

#[test]
fn zero_stamps_and_zero_log_times() {
    let p = 5_000_000u64;
    let mut msgs = Vec::new();
    for i in 0..20u64 {
        let t = T0 + i * p;
        // Every 5th message has no stamp (0): its log time is used.
        let stamp = if i % 5 == 0 { 0 } else { t - 1_000 };
        msgs.push(pose("/PSM1/measured_cp", t, pose_cdr(stamp, [i as f64; 7])));
        // A writer that leaves log time 0: the stamps are used.
        msgs.push(pose("/PSM2/measured_cp", 0, pose_cdr(t, [i as f64; 7])));
    }
    let out = read(&mcap_file(&msgs));
    let s1 = out
        .streams
        .iter()
        .find(|s| s.topic == "/PSM1/measured_cp")
        .unwrap();
    for (i, &t) in s1.timestamps.iter().enumerate() {
        let log = (T0 + i as u64 * p) as i64;
        assert_eq!(t, if i % 5 == 0 { log } else { log - 1_000 });
    }
    let s2 = out
        .streams
        .iter()
        .find(|s| s.topic == "/PSM2/measured_cp")
        .unwrap();
    assert_eq!(s2.timestamps[3], (T0 + 3 * p) as i64);
    assert_eq!(
        out.warnings,
        vec![
            "topic /PSM1/measured_cp: header.stamp is zero or more than 1 h from the log time in 4 of 20 \
             messages; their log time is used instead"
                .to_string()
        ]
    );
}

#[test]
fn time_zero_messages_in_a_wall_clock_recording_are_dropped() {
    // A JointState-like schema without header: only the log time; two messages have log time 0 and
    // publish time 0.
    let text = "float64 v\n";
    let mut msgs = Vec::new();
    for i in 0..10u64 {
        let t = if i == 4 || i == 7 {
            0
        } else {
            T0 + i * 1_000_000
        };
        let mut d = vec![0, 1, 0, 0];
        d.extend((i as f64).to_le_bytes());
        msgs.push(Msg {
            topic: "/x",
            schema: "pkg/msg/V",
            schema_encoding: "ros2msg",
            schema_text: text,
            encoding: "cdr",
            log_time: t,
            data: d,
        });
    }
    let out = read(&mcap_file(&msgs));
    let s = &out.streams[0];
    assert_eq!(s.len(), 8);
    assert_eq!(
        s.channels[0].values,
        vec![0.0, 1.0, 2.0, 3.0, 5.0, 6.0, 8.0, 9.0]
    );
    assert!(
        out.warnings[0].starts_with(
            "topic /x: 2 messages have time 0 (no log time, no stamp) in a recording whose other messages start at"
        ),
        "{:?}",
        out.warnings
    );
}

#[test]
fn undefined_schema_and_channel() {
    // A channel that refers to schema 9, and messages on channel 7 that no record defines.
    let mut f = MAGIC.to_vec();
    f.extend(record(0x01, &[mstr("ros2"), mstr("hand")].concat()));
    let mut c = 1u16.to_le_bytes().to_vec();
    c.extend(9u16.to_le_bytes());
    c.extend(mstr("/orphan"));
    c.extend(mstr("cdr"));
    c.extend(0u32.to_le_bytes());
    f.extend(record(0x04, &c));
    for ch in [1u16, 7, 7] {
        let mut m = ch.to_le_bytes().to_vec();
        m.extend(0u32.to_le_bytes());
        m.extend(T0.to_le_bytes());
        m.extend(T0.to_le_bytes());
        m.extend([0, 1, 0, 0]);
        f.extend(record(0x05, &m));
    }
    f.extend(record(0x0F, &0u32.to_le_bytes()));
    f.extend(record(0x02, &[0u8; 20]));
    f.extend(MAGIC);
    let out = read(&f);
    assert_eq!(
        out.warnings,
        vec![
            "topic /orphan: channel 1 refers to schema 9, which the file does not define; channel skipped"
                .to_string(),
            "2 messages refer to channel 7, which the file does not define; skipped".to_string()
        ]
    );
}

#[test]
fn implausible_chunk_size_is_skipped() {
    let mut f = MAGIC.to_vec();
    let mut chunk = Vec::new();
    chunk.extend(T0.to_le_bytes());
    chunk.extend(T0.to_le_bytes());
    chunk.extend((1u64 << 60).to_le_bytes());
    chunk.extend(0u32.to_le_bytes());
    chunk.extend(mstr("zstd"));
    chunk.extend(4u64.to_le_bytes());
    chunk.extend([1, 2, 3, 4]);
    f.extend(record(0x06, &chunk));
    f.extend(record(0x0F, &0u32.to_le_bytes()));
    let out = read(&f);
    assert!(
        out.warnings[0].starts_with(
            "chunk at byte 8: it declares an implausible uncompressed size of 1152921504606846976 bytes"
        ),
        "{:?}",
        out.warnings
    );
}

#[test]
fn joint_state_with_missing_elements_gets_nan() {
    let schema: &'static str = Box::leak(joint_state_schema().into_boxed_str());
    let js = |n: usize, t: u64| {
        let mut d = vec![0, 1, 0, 0];
        d.extend(((t / 1_000_000_000) as i32).to_le_bytes());
        d.extend(((t % 1_000_000_000) as u32).to_le_bytes());
        d.extend(1u32.to_le_bytes());
        d.push(0);
        d.extend([0, 0, 0]);
        d.extend(0u32.to_le_bytes()); // no names
        d.extend((n as u32).to_le_bytes()); // body offset 20..24: the elements start aligned
        for i in 0..n {
            d.extend((i as f64 + 0.5).to_le_bytes());
        }
        d.extend(0u32.to_le_bytes());
        d.extend(0u32.to_le_bytes());
        Msg {
            topic: "/PSM1/measured_js",
            schema: "sensor_msgs/msg/JointState",
            schema_encoding: "ros2msg",
            schema_text: schema,
            encoding: "cdr",
            log_time: t,
            data: d,
        }
    };
    let out = read(&mcap_file(&[js(2, T0), js(3, T0 + 1), js(1, T0 + 2)]));
    assert!(out.warnings.is_empty(), "{:?}", out.warnings);
    let s = &out.streams[0];
    let p2 = &s.channel("position[2]").unwrap().values;
    assert!(p2[0].is_nan() && p2[1] == 2.5 && p2[2].is_nan());
    assert_eq!(s.channel("position[0]").unwrap().values, vec![0.5; 3]);
}

fn mutate(base: &[u8], edits: &[(usize, u8)], cut: Option<usize>) -> Vec<u8> {
    let mut b = base.to_vec();
    for &(at, v) in edits {
        if !b.is_empty() {
            let i = at % b.len();
            b[i] ^= v;
        }
    }
    if let Some(c) = cut {
        b.truncate(c % (b.len() + 1));
    }
    b
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, .. ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(tail in proptest::collection::vec(any::<u8>(), 0..2048)) {
        let mut b = MAGIC.to_vec();
        b.extend(tail);
        let _ = read_mcap(Source { bytes: &b, map: None }, &mut |_| {});
    }

    #[test]
    fn mutated_files_never_panic(
        which in 0usize..3,
        edits in proptest::collection::vec((any::<usize>(), 1u8..=255), 0..6),
        cut in proptest::option::of(any::<usize>()),
    ) {
        thread_local! {
            static BASES: Vec<Vec<u8>> = vec![
                written(30, WriteOptions { compression: Compression::None, chunked: true, ..WriteOptions::default()  }),
                written(30, WriteOptions { compression: Compression::Zstd, chunked: true, ..WriteOptions::default()  }),
                written(30, WriteOptions { compression: Compression::None, chunked: false, ..WriteOptions::default()  }),
            ];
        }
        let b = BASES.with(|bases| mutate(&bases[which], &edits, cut));
        let _ = read_mcap(Source { bytes: &b, map: None }, &mut |_| {});
    }
}

#[test]
fn corrupt_summary_falls_back_to_a_linear_scan() {
    let full = written(
        200,
        WriteOptions {
            compression: Compression::Zstd,
            chunked: true,
            ..WriteOptions::default()
        },
    );
    let footer = &full[full.len() - 8 - 20..full.len() - 8];
    let summary_start = u64::from_le_bytes(footer[0..8].try_into().unwrap()) as usize;
    assert!(summary_start > 0);
    let mut bad = full.clone();
    bad[summary_start + 12] ^= 0xff;
    let out = read(&bad);
    assert_eq!(out.warnings.len(), 1, "{:?}", out.warnings);
    assert!(
        out.warnings[0].starts_with("the summary section cannot be read (")
            && out.warnings[0].ends_with("); the file was scanned from the start instead"),
        "{}",
        out.warnings[0]
    );
    let good = read(&full);
    assert_eq!(out.streams, good.streams);
    assert_eq!(out.streams.iter().map(|s| s.len()).sum::<usize>(), 400);
}

#[test]
fn progress_is_reported_up_to_one() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("p.mcap");
    std::fs::write(&p, written(100, WriteOptions::default())).unwrap();
    let mut seen = Vec::new();
    let s = surgemark::session::load_session_with_progress(&p, &mut |f| seen.push(f)).unwrap();
    assert_eq!(s.message_count(), 200);
    assert_eq!(seen.first(), Some(&0.0));
    assert_eq!(seen.last(), Some(&1.0));
    assert!(seen.windows(2).all(|w| w[0] <= w[1]), "{seen:?}");
}

#[test]
fn summary_without_channel_records_reads_them_from_the_chunks() {
    let mut buf = Cursor::new(Vec::new());
    {
        let mut w = mcap::WriteOptions::new()
            .profile("ros2")
            .repeat_channels(false)
            .repeat_schemas(false)
            .create(&mut buf)
            .unwrap();
        let text = pose_stamped_schema();
        let sid = w
            .add_schema("geometry_msgs/msg/PoseStamped", "ros2msg", text.as_bytes())
            .unwrap();
        let id = w
            .add_channel(sid, "/PSM1/measured_cp", "cdr", &BTreeMap::new())
            .unwrap();
        for i in 0..50u64 {
            let t = T0 + i * 5_000_000;
            let header = mcap::records::MessageHeader {
                channel_id: id,
                sequence: i as u32,
                log_time: t,
                publish_time: t,
            };
            w.write_to_known_channel(&header, &pose_cdr(t, [i as f64; 7]))
                .unwrap();
        }
        w.finish().unwrap();
    }
    let out = read(&buf.into_inner());
    assert!(out.warnings.is_empty(), "{:?}", out.warnings);
    assert_eq!(out.streams[0].len(), 50);
    assert_eq!(out.streams[0].channels[6].values[49], 49.0);
}

/// Fuzz finding (docs/fuzzing.md, `mcap_read`): a channel record inside a chunk whose metadata map length says
/// 1 937 055 853 bytes made the `mcap` crate's parser reserve 1.9 GB for it. The record is now refused before
/// it is parsed, with the field named, and the rest of the file is read.
#[test]
fn a_channel_record_declaring_metadata_longer_than_itself_is_skipped_with_the_field_named() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/regressions/mcap_read/channel_metadata_length_1937055853.mcap");
    let bytes = std::fs::read(&path).unwrap();
    let out = read(&bytes);
    assert!(
        out.warnings.iter().any(
            |w| w.contains("the channel metadata declares 1937055853 bytes but the record has")
        ),
        "{:#?}",
        out.warnings
    );
}

/// Fuzz finding (docs/fuzzing.md, `ros2msg_schema`): a 2.4 KB schema whose fixed-size arrays of nested types
/// (`Parameter[6020]` of types holding further fixed arrays) multiply made the CDR compiler build millions of
/// channel names. Compiling it is now an error naming the limit and the field.
#[test]
fn a_schema_whose_nested_fixed_arrays_multiply_is_refused_by_the_compiler() {
    use surgemark::session::mcap::cdr::Program;
    use surgemark::session::mcap::ros2msg::parse_schema;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/regressions/ros2msg_schema/nested_fixed_arrays_multiply.txt");
    let text = std::fs::read_to_string(&path).unwrap();
    let (root, body) = text.split_once('\n').unwrap();
    let schema = parse_schema(root, body).expect("the schema itself parses");
    let Err(e) = Program::compile(&schema) else {
        panic!("compiling it is refused")
    };
    assert!(
        e.0.contains("the schema flattens into more than")
            && e.0.contains("nested fixed-size arrays"),
        "{e}"
    );
}
