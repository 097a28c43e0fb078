//! MCAP files written by independent writers (rosbags' rosbag2 writer and serialize_cdr, mcap-ros2-support, the
//! mcap package's JSON writer) load with every value equal to what the writer was given.
//! Fixtures and expected values: `scripts/fixtures/make_mcap_fixtures.py`.

use serde_json::Value;
use std::path::{Path, PathBuf};
use surgemark::session::{Arm, Group, Session, load_session};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/mcap")
}

fn expected() -> Value {
    let text = std::fs::read_to_string(fixtures().join("expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn value(v: &Value) -> f64 {
    match v.as_str().unwrap() {
        "NaN" => f64::NAN,
        "inf" => f64::INFINITY,
        "-inf" => f64::NEG_INFINITY,
        s => s.parse().unwrap(),
    }
}

/// Every topic, schema, timestamp, channel name and value of `file` matches the writer's record of it.
fn check(file: &str) -> Session {
    let all = expected();
    let exp = all[file]
        .as_object()
        .unwrap_or_else(|| panic!("{file} not in expected.json"));
    let session = load_session(&fixtures().join(file)).unwrap();
    assert!(
        session.meta.warnings.is_empty(),
        "{file}: {:?}",
        session.meta.warnings
    );
    let mut topics: Vec<&str> = session.streams.iter().map(|s| s.topic.as_str()).collect();
    topics.sort();
    let mut want: Vec<&str> = exp.keys().map(String::as_str).collect();
    want.sort();
    assert_eq!(topics, want, "{file}");
    let mut checked = 0usize;
    for (topic, e) in exp {
        let s = session.stream(topic).unwrap();
        assert_eq!(s.schema, e["schema"].as_str().unwrap(), "{file} {topic}");
        let ts: Vec<i64> = e["timestamps"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t.as_i64().unwrap())
            .collect();
        assert_eq!(s.timestamps, ts, "{file} {topic}");
        let chans = e["channels"].as_object().unwrap();
        let mut names: Vec<&str> = s.channels.iter().map(|c| c.name.as_str()).collect();
        names.sort();
        let mut want: Vec<&str> = chans.keys().map(String::as_str).collect();
        want.sort();
        assert_eq!(names, want, "{file} {topic}");
        for (name, values) in chans {
            let got = &s.channel(name).unwrap().values;
            let values = values.as_array().unwrap();
            assert_eq!(got.len(), values.len());
            for (i, (g, w)) in got.iter().zip(values).enumerate() {
                let w = value(w);
                assert!(
                    g.to_bits() == w.to_bits() || (g.is_nan() && w.is_nan()),
                    "{file} {topic}/{name}[{i}]: got {g}, want {w}"
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 1000, "{file}: only {checked} values");
    session
}

#[test]
fn rosbags_rosbag2_writer_zstd() {
    let s = check("rosbags_rosbag2_zstd.mcap");
    for (arm, group) in [
        (Arm::PSM1, Group::Position),
        (Arm::PSM1, Group::Orientation),
        (Arm::PSM1, Group::LinearVelocity),
        (Arm::PSM1, Group::Force),
        (Arm::PSM1, Group::Torque),
        (Arm::PSM1, Group::Jaw),
        (Arm::PSM1, Group::JointPosition),
        (Arm::MTML, Group::Jaw),
    ] {
        assert!(s.group(arm, group).is_some(), "{arm} {group:?}");
    }
    assert_eq!(
        s.group(Arm::MTML, Group::JointPosition)
            .unwrap()
            .channels
            .len(),
        7
    );
}

#[test]
fn rosbags_rosbag2_writer_uncompressed_transform_stamped() {
    let s = check("rosbags_rosbag2_none.mcap");
    // dVRK before 2.2: measured_cp is a TransformStamped, still the arm's position and orientation.
    let pos = s.group(Arm::MTMR, Group::Position).unwrap();
    let (st, ch) = s.channel(pos.channels[0]);
    assert_eq!(st.schema, "geometry_msgs/msg/TransformStamped");
    assert_eq!(ch.name, "transform.translation.x");
    assert_eq!(
        s.group(Arm::PSM2, Group::Orientation)
            .unwrap()
            .channels
            .len(),
        4
    );
}

#[test]
fn rosbags_big_endian_cdr_lz4_with_nan_and_short_joint_states() {
    let s = check("rosbags_cdr_be_lz4.mcap");
    let js = s.stream("/PSM3/measured_js").unwrap();
    // Channels are named by joint (the messages carry names); the sixth joint is the PSM's wrist yaw.
    let p5 = &js.channel("position outer_wrist_yaw").unwrap().values;
    assert!(
        p5.iter().any(|v| v.is_nan()),
        "messages with 5 joints give NaN"
    );
    assert!(p5.iter().any(|v| !v.is_nan()));
    let x = &s
        .stream("/PSM3/measured_cp")
        .unwrap()
        .channel("pose.position.x")
        .unwrap()
        .values;
    assert!(x.iter().any(|v| v.is_nan()));
}

#[test]
fn unchunked_without_summary_or_index() {
    check("rosbags_unchunked_nosummary.mcap");
}

#[test]
fn unchunked_with_summary() {
    check("mcap_unchunked_summary.mcap");
}

#[test]
fn mcap_ros2_writer_zstd_many_chunks() {
    let s = check("mcap_ros2_zstd.mcap");
    assert_eq!(s.streams.len(), 18);
    // sha256sum tests/fixtures/mcap/mcap_ros2_zstd.mcap
    assert_eq!(
        s.meta.content_hash,
        "346063966ed90f191ca82ea87895d359427a687f33738cd19c24d1a7f7523ab4"
    );
    assert_eq!(s.meta.id, "mcap_ros2_zstd");
}

#[test]
fn mcap_ros2_writer_lz4() {
    check("mcap_ros2_lz4.mcap");
}

#[test]
fn every_field_kind_constants_defaults_strings_skipped() {
    let s = check("mcap_ros2_everything_lz4.mcap");
    let st = s.stream("/PSM1/instrument/state").unwrap();
    // Strings (note, short_note, tags, header.frame_id) are not channels; constants are not data.
    for c in &st.channels {
        assert!(
            !c.name.contains("note") && !c.name.contains("tags") && !c.name.contains("frame_id"),
            "{}",
            c.name
        );
        assert!(!c.name.contains("MODE"), "{}", c.name);
    }
    let f64s = &st.channel("f64").unwrap().values;
    assert!(f64s[0].is_nan());
    assert_eq!(f64s[10], f64::INFINITY);
    assert_eq!(f64s[20], f64::NEG_INFINITY);
    assert_eq!(
        st.channel("u64").unwrap().values[3],
        (1u64 << 52) as f64 + 3.0
    );
    assert!(st.channel("samples[2].v.z").is_some());
    assert!(st.channel("pair[1].valid").is_some());
}

#[test]
fn foxglove_json_with_jsonschema() {
    let s = check("foxglove_json_zstd.mcap");
    let f = s.stream("/PSM2/force_state").unwrap();
    assert!(f.channel("state").is_none(), "strings are not channels");
    assert!(
        f.channel("timestamp.sec").is_none(),
        "the Foxglove timestamp is the time"
    );
    assert!(s.group(Arm::PSM2, Group::Position).is_some());
}
