//! Real bags from an independent writer: the MCAP test bags of ros2/rosbag2 (written by rosbag2's mcap storage
//! plugin with libmcap, and by the Go mcap tools), copied unmodified into `tests/fixtures/rosbag2/` with their
//! `metadata.yaml` (see `PROVENANCE.md` there).
//!
//! Every bag loads through `load_session` without a panic. Each is checked against its `metadata.yaml` (topics,
//! types, message counts, summed over the files of a split bag) and, file by file, against what the `mcap` crate
//! reads from it on its own (topics, schema names, the messages of each channel and their log times). The
//! deliberately broken bag (`wrong_rmw_test`, message encoding `wrong_format`) is an error naming the file and
//! the encoding.

use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use surgemark::session::{LoadError, Session, load_session};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/rosbag2")
}

/// Every file under `dir` whose name ends with `suffix`, sorted, relative to `dir`.
fn files_under(dir: &Path, suffix: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                todo.push(p);
            } else if p.to_string_lossy().ends_with(suffix) {
                out.push(p.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

fn bags() -> Vec<PathBuf> {
    files_under(&root(), ".mcap")
}

const BROKEN: &str = "rosbag2_tests/resources/mcap/wrong_rmw_test/wrong_rmw_test_0.mcap";

#[derive(Deserialize)]
struct MetadataFile {
    rosbag2_bagfile_information: BagInfo,
}

#[derive(Deserialize)]
struct BagInfo {
    storage_identifier: String,
    message_count: u64,
    relative_file_paths: Vec<String>,
    topics_with_message_count: Vec<TopicCount>,
}

#[derive(Deserialize)]
struct TopicCount {
    message_count: u64,
    topic_metadata: TopicMetadata,
}

#[derive(Deserialize)]
struct TopicMetadata {
    name: String,
    #[serde(rename = "type")]
    type_: String,
    serialization_format: String,
}

fn metadata(dir: &Path) -> BagInfo {
    let path = root().join(dir).join("metadata.yaml");
    let text = std::fs::read_to_string(&path).unwrap();
    serde_norway::from_str::<MetadataFile>(&text)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .rosbag2_bagfile_information
}

/// Topic → (schema, message count) of a loaded session.
fn topic_counts(s: &Session) -> BTreeMap<String, (String, u64)> {
    s.streams
        .iter()
        .map(|st| (st.topic.clone(), (st.schema.clone(), st.len() as u64)))
        .collect()
}

/// What the `mcap` crate reads from a file on its own: topic → (schema name, message count, min and max log
/// time).
fn mcap_crate_view(path: &Path) -> BTreeMap<String, (String, u64, u64, u64)> {
    let bytes = std::fs::read(path).unwrap();
    let mut out: BTreeMap<String, (String, u64, u64, u64)> = BTreeMap::new();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    for ch in summary.channels.values() {
        let schema = ch
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default();
        out.insert(ch.topic.clone(), (schema, 0, u64::MAX, 0));
    }
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let e = out.get_mut(&m.channel.topic).unwrap();
        e.1 += 1;
        e.2 = e.2.min(m.log_time);
        e.3 = e.3.max(m.log_time);
    }
    out
}

#[test]
fn every_bag_is_copied_with_its_provenance() {
    let provenance = std::fs::read_to_string(root().join("PROVENANCE.md")).unwrap();
    assert!(provenance.contains("25304dd36e51cc0fbccf148fded2dd4ba5ccba35"));
    let bags = bags();
    assert_eq!(bags.len(), 20, "{bags:?}");
    let mut listed = bags.clone();
    listed.extend(files_under(&root(), "metadata.yaml"));
    listed.push(PathBuf::from("LICENSE"));
    assert_eq!(listed.len(), 20 + 10 + 1);
    for rel in listed {
        let bytes = std::fs::read(root().join(&rel)).unwrap();
        let row = format!(
            "| `{}` | {} | `{}` |",
            rel.display(),
            bytes.len(),
            surgemark::session::load::hash_bytes(&bytes)
        );
        assert!(provenance.contains(&row), "PROVENANCE.md lacks {row}");
    }
}

#[test]
fn every_bag_loads_and_only_the_broken_one_is_an_error() {
    let mut loaded = 0;
    for rel in bags() {
        let path = root().join(&rel);
        match load_session(&path) {
            Ok(s) => {
                assert_ne!(rel, Path::new(BROKEN));
                assert!(!s.streams.is_empty(), "{}", rel.display());
                loaded += 1;
            }
            Err(e) => assert_eq!(rel, Path::new(BROKEN), "{}: {e}", rel.display()),
        }
    }
    assert_eq!(loaded, 19);
}

#[test]
fn the_wrong_rmw_bag_is_an_error_naming_the_file_and_the_encoding() {
    let path = root().join(BROKEN);
    let err = load_session(&path).unwrap_err();
    assert!(matches!(err, LoadError::Unreadable { .. }), "{err:?}");
    let text = err.to_string();
    assert_eq!(
        text,
        format!(
            "{}: none of its 2 channels can be read: topic /test_topic: message encoding `wrong_format` with \
             schema encoding `ros2msg` is not supported (cdr with ros2msg, json with jsonschema); channel \
             skipped; topic /array_topic: message encoding `wrong_format` with schema encoding `ros2msg` is not \
             supported (cdr with ros2msg, json with jsonschema); channel skipped",
            path.display()
        )
    );
}

#[test]
fn every_bag_matches_its_metadata_yaml() {
    let dirs: Vec<PathBuf> = files_under(&root(), "metadata.yaml")
        .into_iter()
        .map(|p| p.parent().unwrap().to_path_buf())
        .collect();
    assert_eq!(dirs.len(), 10);
    let mut checked_topics = 0;
    let mut checked_messages = 0;
    for dir in dirs {
        let info = metadata(&dir);
        assert_eq!(info.storage_identifier, "mcap");
        let broken = info
            .topics_with_message_count
            .iter()
            .any(|t| t.topic_metadata.serialization_format != "cdr");
        // Topic → (type, count) summed over the bag's files (wbag is split into 5).
        let mut got: BTreeMap<String, (String, u64)> = BTreeMap::new();
        for file in &info.relative_file_paths {
            let path = root().join(&dir).join(file);
            match load_session(&path) {
                Ok(s) => {
                    assert!(!broken, "{}", path.display());
                    for (topic, (schema, n)) in topic_counts(&s) {
                        let e = got.entry(topic).or_insert((schema.clone(), 0));
                        assert_eq!(e.0, schema);
                        e.1 += n;
                    }
                }
                Err(e) => {
                    assert!(broken, "{}: {e}", path.display());
                    assert!(e.to_string().contains("`wrong_format`"), "{e}");
                }
            }
        }
        if broken {
            continue;
        }
        let want: BTreeMap<String, (String, u64)> = info
            .topics_with_message_count
            .iter()
            .map(|t| {
                (
                    t.topic_metadata.name.clone(),
                    (t.topic_metadata.type_.clone(), t.message_count),
                )
            })
            .collect();
        assert_eq!(got, want, "{}", dir.display());
        let total: u64 = got.values().map(|v| v.1).sum();
        assert_eq!(total, info.message_count, "{}", dir.display());
        checked_topics += want.len();
        checked_messages += total;
    }
    // 9 bags with a metadata.yaml load (wrong_rmw_test does not): their 27 topics and 6 566 messages.
    assert_eq!((checked_topics, checked_messages), (27, 6566));
}

#[test]
fn every_bag_matches_what_the_mcap_crate_reads() {
    let mut files = 0;
    for rel in bags() {
        if rel == Path::new(BROKEN) {
            continue;
        }
        let path = root().join(&rel);
        let s = load_session(&path).unwrap();
        let view = mcap_crate_view(&path);
        let want: BTreeMap<String, (String, u64)> = view
            .iter()
            .map(|(t, v)| (t.clone(), (v.0.clone(), v.1)))
            .collect();
        assert_eq!(topic_counts(&s), want, "{}", rel.display());
        // None of these message types has a header.stamp, so each message's time is its log time.
        for st in &s.streams {
            let (_, n, lo, hi) = view[&st.topic];
            if n > 0 {
                assert_eq!(
                    (
                        st.timestamps[0] as u64,
                        *st.timestamps.last().unwrap() as u64
                    ),
                    (lo, hi),
                    "{} {}",
                    rel.display(),
                    st.topic
                );
            }
        }
        files += 1;
    }
    assert_eq!(files, 19);
}

/// Topic, type, message count.
type TopicRow = (&'static str, &'static str, u64);

#[test]
fn bags_without_metadata_yaml_match_their_summary() {
    // rosbag2_cpp's bags and the reindex test's split bag ship without a metadata.yaml: their MCAP summary
    // statistics (written by libmcap / the Go writer) are the reference.
    let cases: [(&str, &[TopicRow]); 4] = [
        (
            "rosbag2_cpp/test/rosbag2_cpp/bags/only_services.mcap",
            &[(
                "/add_two_ints/_service_event",
                "example_interfaces/srv/AddTwoInts_Event",
                12,
            )],
        ),
        (
            "rosbag2_cpp/test/rosbag2_cpp/bags/only_topics.mcap",
            &[
                (
                    "/events/write_split",
                    "rosbag2_interfaces/msg/WriteSplitEvent",
                    0,
                ),
                ("/parameter_events", "rcl_interfaces/msg/ParameterEvent", 7),
                ("/rosout", "rcl_interfaces/msg/Log", 0),
            ],
        ),
        (
            "rosbag2_cpp/test/rosbag2_cpp/bags/topics_and_services.mcap",
            &[
                (
                    "/add_two_ints/_service_event",
                    "example_interfaces/srv/AddTwoInts_Event",
                    6,
                ),
                (
                    "/add_two_ints2/_service_event",
                    "example_interfaces/srv/AddTwoInts_Event",
                    0,
                ),
                (
                    "/events/write_split",
                    "rosbag2_interfaces/msg/WriteSplitEvent",
                    0,
                ),
                ("/parameter_events", "rcl_interfaces/msg/ParameterEvent", 7),
                ("/rosout", "rcl_interfaces/msg/Log", 0),
            ],
        ),
        (
            "rosbag2_py/test/resources/mcap/reindex_test_bags/multiple_files/multiple_files_1.mcap",
            &[("/chatter", "std_msgs/msg/String", 1324)],
        ),
    ];
    for (rel, want) in cases {
        let path = root().join(rel);
        let s = load_session(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let stats = summary.stats.unwrap();
        let want: BTreeMap<String, (String, u64)> = want
            .iter()
            .map(|(t, ty, n)| (t.to_string(), (ty.to_string(), *n)))
            .collect();
        assert_eq!(topic_counts(&s), want, "{rel}");
        assert_eq!(s.message_count() as u64, stats.message_count, "{rel}");
        let (lo, hi) = s.time_range().unwrap();
        assert_eq!(
            (lo as u64, hi as u64),
            (stats.message_start_time, stats.message_end_time),
            "{rel}"
        );
    }
}

#[test]
fn no_loadable_bag_gets_a_warning() {
    // Real recordings, some starting at time 0 (rewriter_b) and some at 1000 ns (wbag): no time rule fires, and
    // every channel (service events, repeated type sections, empty messages) is decoded.
    for rel in bags() {
        if rel == Path::new(BROKEN) {
            continue;
        }
        let s = load_session(&root().join(&rel)).unwrap();
        assert!(
            s.meta.warnings.is_empty(),
            "{}: {:?}",
            rel.display(),
            s.meta.warnings
        );
    }
}

fn values(s: &Session, topic: &str, channel: &str) -> Vec<f64> {
    s.stream(topic)
        .unwrap_or_else(|| panic!("no {topic}"))
        .channel(channel)
        .unwrap_or_else(|| panic!("no {topic}/{channel}"))
        .values
        .clone()
}

#[test]
fn decoded_values_match_an_independent_decoder() {
    // The values Python's rosbags deserialises from the same messages (with types built from the schema text).
    let s = load_session(&root().join("rosbag2_tests/resources/mcap/cdr_test/cdr_test_0.mcap"))
        .unwrap();
    assert_eq!(values(&s, "/test_topic", "int32_value"), [123.0; 3]);
    assert_eq!(values(&s, "/test_topic", "bool_value"), [0.0; 3]);
    assert_eq!(values(&s, "/array_topic", "bool_values[0]"), [1.0; 4]);
    assert_eq!(values(&s, "/array_topic", "bool_values[1]"), [0.0; 4]);
    assert_eq!(
        values(&s, "/array_topic", "float32_values_default[2]"),
        [-1.125; 4]
    );
    assert_eq!(
        values(&s, "/array_topic", "int8_values_default[1]"),
        [127.0; 4]
    );
    assert_eq!(
        values(&s, "/array_topic", "int8_values_default[2]"),
        [-128.0; 4]
    );
    assert_eq!(
        values(&s, "/array_topic", "defaults_values[0].float64_value"),
        [1.125; 4]
    );
    // The last field, after strings and nested arrays: a misaligned decoder reads garbage here.
    assert_eq!(values(&s, "/array_topic", "alignment_check"), [0.0; 4]);
    let s =
        load_session(&root().join("rosbag2_py/test/resources/mcap/convert_a/rewriter_a_0.mcap"))
            .unwrap();
    assert_eq!(values(&s, "b_basictypes", "uint8_value"), [100.0; 50]);
}

#[test]
fn service_events_recorded_with_the_srv_text_decode_request_and_response() {
    // Regression: rosbag2 stores the `.srv` text (`int64 a / int64 b / --- / int64 sum`) as the schema of
    // `example_interfaces/srv/AddTwoInts_Event`; the parser rejected the `---` line and the topic was skipped.
    let s =
        load_session(&root().join("rosbag2_cpp/test/rosbag2_cpp/bags/only_services.mcap")).unwrap();
    assert!(s.meta.warnings.is_empty(), "{:?}", s.meta.warnings);
    let topic = "/add_two_ints/_service_event";
    // Request received (1) then response sent (2), six calls: a = 1…6, b = 3, sum = a + b.
    let event: Vec<f64> = (0..12).map(|i| (1 + i % 2) as f64).collect();
    assert_eq!(values(&s, topic, "info.event_type"), event);
    let seq: Vec<f64> = (0..12).map(|i| (1 + i / 2) as f64).collect();
    assert_eq!(values(&s, topic, "info.sequence_number"), seq);
    let a = values(&s, topic, "request[0].a");
    let b = values(&s, topic, "request[0].b");
    let sum = values(&s, topic, "response[0].sum");
    for call in 0..6 {
        let (req, resp) = (2 * call, 2 * call + 1);
        assert_eq!((a[req], b[req]), ((call + 1) as f64, 3.0), "call {call}");
        assert_eq!(sum[resp], (call + 4) as f64, "call {call}");
        assert!(a[resp].is_nan() && sum[req].is_nan(), "call {call}");
    }
    // The request of each call is stamped on the client's machine: info.stamp is within the log time's second.
    let secs = values(&s, topic, "info.stamp.sec");
    assert_eq!(secs[0], 1_697_521_953.0);
}

#[test]
fn repeated_type_sections_are_accepted() {
    // Regression: talker.mcap's ParameterEvent schema repeats the `rcl_interfaces/Parameter` section three times,
    // word for word; the parser compared the sections with their line numbers, called them different and
    // skipped /parameter_events.
    let s =
        load_session(&root().join("rosbag2_py/test/resources/mcap/talker/talker.mcap")).unwrap();
    assert!(s.meta.warnings.is_empty(), "{:?}", s.meta.warnings);
    let pe = s.stream("/parameter_events").unwrap();
    assert_eq!(pe.schema, "rcl_interfaces/msg/ParameterEvent");
    assert_eq!(pe.len(), 0);
}

#[test]
fn cut_or_corrupted_bags_do_not_panic() {
    use surgemark::session::mcap::{Source, read_mcap};
    let mut cases = 0;
    for rel in bags() {
        let bytes = std::fs::read(root().join(&rel)).unwrap();
        let n = bytes.len();
        let full = read_mcap(
            Source {
                bytes: &bytes,
                map: None,
            },
            &mut |_| {},
        )
        .unwrap();
        let count = |out: &surgemark::session::mcap::ReadOutput| -> usize {
            out.streams.iter().map(|s| s.len()).sum()
        };
        // Cut inside the header, the data, the summary and the footer.
        for cut in [9, 40, n / 4, n / 2, 3 * n / 4, n - 40, n - 1] {
            let out = read_mcap(
                Source {
                    bytes: &bytes[..cut],
                    map: None,
                },
                &mut |_| {},
            );
            if let Ok(out) = out {
                assert!(
                    out.warnings.iter().any(|w| w.contains("truncated")),
                    "{} cut at {cut}: {:?}",
                    rel.display(),
                    out.warnings
                );
                if cut == n - 1 {
                    // Only the footer's magic is lost: the scan from the start still reads every message.
                    assert_eq!(count(&out), count(&full), "{}", rel.display());
                }
            }
            cases += 1;
        }
        // Flip a byte every n/16 bytes, one position at a time: whatever it hits, reading returns.
        for k in 1..16 {
            let mut b = bytes.clone();
            b[k * n / 16] ^= 0xa5;
            let _ = read_mcap(
                Source {
                    bytes: &b,
                    map: None,
                },
                &mut |_| {},
            );
            cases += 1;
        }
    }
    assert_eq!(cases, 20 * (7 + 15));
}
