//! ROS 1 bags written by an independent writer (Python `rosbags`, `scripts/fixtures/make_rosbag_fixtures.py`):
//! every decoded value is checked against the formula the script wrote it with.

use std::path::{Path, PathBuf};
use surgemark::session::{Arm, Group, LoadError, Session, Stream, load_session};

const T0: i64 = 1_700_000_000_000_000_000;
const N: usize = 60;
const JOINTS: [&str; 6] = [
    "outer_yaw",
    "outer_pitch",
    "outer_insertion",
    "outer_roll",
    "outer_wrist_pitch",
    "outer_wrist_yaw",
];

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/rosbag")
        .join(name)
}

fn load(name: &str) -> Session {
    load_session(&fixture(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn values<'a>(s: &'a Stream, channel: &str) -> &'a [f64] {
    &s.channel(channel)
        .unwrap_or_else(|| {
            let names: Vec<&str> = s.channels.iter().map(|c| c.name.as_str()).collect();
            panic!("{}: no channel {channel} in {names:?}", s.topic)
        })
        .values
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12
}

/// Every dVRK topic holds messages 0..n of the script's formulas (n = N for a whole bag, fewer for a cut one).
fn check_dvrk(s: &Session, whole: bool) -> usize {
    let cp = s.stream("/PSM1/measured_cp").expect("measured_cp");
    let n = cp.len();
    if whole {
        assert_eq!(n, N);
    }
    assert!(n > 0);
    assert_eq!(cp.schema, "geometry_msgs/PoseStamped");
    let names: Vec<&str> = cp.channels.iter().map(|c| c.name.as_str()).collect();
    // header.seq is a counter, not a channel; frame_id is a string.
    assert_eq!(
        names,
        [
            "pose.position.x",
            "pose.position.y",
            "pose.position.z",
            "pose.orientation.x",
            "pose.orientation.y",
            "pose.orientation.z",
            "pose.orientation.w"
        ]
    );
    for i in 0..n {
        let fi = i as f64;
        // Times are the header stamps (the receipt time is 1 ms later).
        assert_eq!(cp.timestamps[i], T0 + i as i64 * 10_000_000);
        assert_eq!(values(cp, "pose.position.x")[i], 0.001 * fi);
        assert_eq!(values(cp, "pose.position.y")[i], -0.002 * fi);
        assert_eq!(values(cp, "pose.position.z")[i], 0.05 + 0.0005 * fi);
        assert_eq!(values(cp, "pose.orientation.x")[i], 0.0);
        assert!(close(
            values(cp, "pose.orientation.z")[i],
            (0.005 * fi).sin()
        ));
        assert!(close(
            values(cp, "pose.orientation.w")[i],
            (0.005 * fi).cos()
        ));
    }
    // Two connections (a restarted publisher) on one topic make one stream, in time order.
    let cv = s.stream("/PSM1/measured_cv").expect("measured_cv");
    let ncv = cv.len();
    for i in 0..ncv {
        let fi = i as f64;
        assert_eq!(cv.timestamps[i], T0 + i as i64 * 10_000_000);
        assert_eq!(values(cv, "twist.linear.x")[i], 0.1 + 0.01 * fi);
        assert_eq!(values(cv, "twist.linear.y")[i], 0.2);
        assert_eq!(values(cv, "twist.linear.z")[i], -0.3);
        assert_eq!(values(cv, "twist.angular.z")[i], 0.001 * fi);
    }
    // Joint states are named by joint.
    let js = s.stream("/PSM1/measured_js").expect("measured_js");
    let names: Vec<&str> = js.channels.iter().map(|c| c.name.as_str()).collect();
    let mut want: Vec<String> = Vec::new();
    for f in ["position", "velocity", "effort"] {
        want.extend(JOINTS.iter().map(|j| format!("{f} {j}")));
    }
    assert_eq!(names, want);
    for i in 0..js.len() {
        for (j, joint) in JOINTS.iter().enumerate() {
            let (fi, fj) = (i as f64, j as f64);
            assert_eq!(
                values(js, &format!("position {joint}"))[i],
                0.1 * fj + 0.001 * fi
            );
            assert_eq!(values(js, &format!("velocity {joint}"))[i], -0.01 * fj);
            assert_eq!(values(js, &format!("effort {joint}"))[i], 0.5);
        }
    }
    let jaw = s.stream("/PSM1/jaw/measured_js").expect("jaw");
    let names: Vec<&str> = jaw.channels.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["position jaw", "velocity jaw"]);
    for i in 0..jaw.len() {
        assert_eq!(values(jaw, "position jaw")[i], 0.3 + 0.002 * i as f64);
    }
    // The latched topic: one message, at its receipt time (no header).
    let scale = s.stream("/console/teleop/scale").expect("latched topic");
    assert_eq!(scale.timestamps, [T0]);
    assert_eq!(values(scale, "data"), [0.2]);
    // The groups the models use.
    for g in [
        Group::Position,
        Group::Orientation,
        Group::LinearVelocity,
        Group::Jaw,
        Group::JointPosition,
    ] {
        assert!(s.group(Arm::PSM1, g).is_some(), "{g:?}");
    }
    let jp = s.group(Arm::PSM1, Group::JointPosition).expect("joints");
    assert_eq!(jp.channels.len(), 6);
    n
}

#[test]
fn uncompressed_bz2_and_lz4_bags_decode_to_the_written_values() {
    for name in ["dvrk_none.bag", "dvrk_bz2.bag", "dvrk_lz4.bag"] {
        let s = load(name);
        assert!(s.meta.warnings.is_empty(), "{name}: {:?}", s.meta.warnings);
        assert_eq!(check_dvrk(&s, true), N, "{name}");
        assert_eq!(s.meta.id, name.trim_end_matches(".bag"));
        assert_eq!(s.meta.content_hash.len(), 64);
        assert_eq!(s.streams.len(), 5, "{name}");
    }
}

#[test]
fn a_cut_bag_is_reindexed_with_a_warning_and_keeps_its_complete_messages() {
    for name in ["truncated_none.bag", "truncated_lz4.bag"] {
        let s = load(name);
        let n = check_dvrk(&s, false);
        assert!(n < N, "{name}: {n}");
        let w = s.meta.warnings.join("\n");
        assert!(
            w.contains("outside its data") && w.contains("reindexed in memory"),
            "{name}: {w}"
        );
        assert!(
            w.contains("the bag is truncated: it ends inside the chunk at byte"),
            "{name}: {w}"
        );
    }
    // An uncompressed chunk cut off keeps its records up to the cut: more than the whole chunks alone.
    let cut = load("truncated_none.bag");
    assert!(cut.stream("/PSM1/measured_cp").expect("cp").len() >= 30);
}

#[test]
fn a_bag_whose_recorder_died_has_no_index_and_is_reindexed() {
    let s = load("unindexed.bag");
    let w = s.meta.warnings.join("\n");
    assert!(w.contains("index_pos 0"), "{w}");
    assert!(!w.contains("truncated"), "{w}");
    // The last open chunk was never written; every written chunk is read.
    let n = check_dvrk(&s, false);
    assert!(n > 0 && n < N);
}

#[test]
fn garbled_and_unknown_types_are_skipped_by_name_and_the_rest_is_read() {
    let s = load("garbled.bag");
    let cp = s.stream("/PSM1/measured_cp").expect("cp");
    assert_eq!(cp.len(), 5);
    assert_eq!(values(cp, "pose.position.y")[4], -0.008);
    let w = &s.meta.warnings;
    let find = |topic: &str| {
        w.iter()
            .find(|m| m.starts_with(&format!("topic {topic}:")))
            .unwrap_or_else(|| panic!("no warning for {topic}: {w:?}"))
            .clone()
    };
    let g = find("/lab/garbled");
    assert!(
        g.contains("message definition of `lab_msgs/Garbled`")
            && g.contains("line 1")
            && g.contains("channel skipped"),
        "{g}"
    );
    let u = find("/lab/unknown");
    assert!(
        u.contains("no message definition for type `lab_msgs/Unknown`"),
        "{u}"
    );
    let short = find("/lab/short");
    assert!(
        short.contains("5 of 5 messages could not be decoded") && short.contains("has 3 bytes"),
        "{short}"
    );
    assert!(s.stream("/lab/garbled").is_none() && s.stream("/lab/unknown").is_none());
}

#[test]
fn bad_files_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let empty = dir.path().join("empty.bag");
    std::fs::write(&empty, b"").expect("write");
    let e = load_session(&empty).unwrap_err();
    assert!(matches!(e, LoadError::Bag { .. }));
    assert!(e.to_string().contains("empty.bag") && e.to_string().contains("empty (0 bytes)"));
    let old = dir.path().join("old.bag");
    std::fs::write(&old, b"#ROSBAG V1.2\nxxxx").expect("write");
    let e = load_session(&old).unwrap_err().to_string();
    assert!(
        e.contains("old.bag") && e.contains("format version 1.2"),
        "{e}"
    );
    let mcap = dir.path().join("not.bag");
    std::fs::write(&mcap, b"\x89MCAP0\r\n").expect("write");
    let e = load_session(&mcap).unwrap_err().to_string();
    assert!(
        e.contains("not a ROS bag") && e.contains("89 4d 43 41"),
        "{e}"
    );
    // Only the magic line and the start of a header.
    let cut = dir.path().join("cut.bag");
    std::fs::write(&cut, b"#ROSBAG V2.0\n\x10\x00").expect("write");
    let e = load_session(&cut).unwrap_err().to_string();
    assert!(e.contains("bag header record at byte 13"), "{e}");
}

#[test]
fn cut_and_corrupted_bags_never_panic() {
    // Every prefix (in steps) and single-byte corruptions of a compressed and of a garbled bag: an error or a
    // session with warnings, never a panic.
    for name in ["dvrk_bz2.bag", "dvrk_lz4.bag", "garbled.bag"] {
        let bytes = std::fs::read(fixture(name)).expect("read fixture");
        let read = |b: &[u8]| {
            let _ = surgemark::session::rosbag::read_bag(
                surgemark::session::mcap::Source {
                    bytes: b,
                    map: None,
                },
                &mut |_| {},
            );
        };
        for len in (0..bytes.len()).step_by(97) {
            read(&bytes[..len]);
        }
        let mut b = bytes.clone();
        for at in (0..bytes.len()).step_by(41) {
            b[at] ^= 0xa5;
            read(&b);
            b[at] = bytes[at];
        }
    }
}
