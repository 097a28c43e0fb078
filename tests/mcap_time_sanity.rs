//! Session-level time sanity on files from independent writers (`scripts/fixtures/make_mcap_fixtures.py
//! --time-sanity`, expectations in `tests/fixtures/mcap/time_sanity.json`): a stream at time 0 or hours away from
//! every other stream is dropped with a warning naming it, and the warning reaches `surgemark info` and the TUI's
//! status line; a normal recording with a late and a sparse stream gets no warning.

use assert_cmd::Command;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use surgemark::session::{Arm, Group, Session, load_session, load_session_with_progress};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/mcap")
}

fn expected() -> Value {
    let text = std::fs::read_to_string(fixtures().join("time_sanity.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

const JSON_AT_ZERO: &str = "json_robot_description_at_zero.mcap";
const CDR_5H: &str = "mcap_ros2_stream_5h_away.mcap";
const NORMAL: &str = "mcap_ros2_late_and_sparse.mcap";

/// The file loads with the message count of every topic, the time range and the outlier warnings the writer's
/// record gives.
fn check(file: &str) -> Session {
    let all = expected();
    let exp = &all[file];
    let s = load_session(&fixtures().join(file)).unwrap();
    let mut counts: Vec<(String, u64)> = s
        .streams
        .iter()
        .map(|st| (st.topic.clone(), st.len() as u64))
        .collect();
    counts.sort();
    let want: Vec<(String, u64)> = exp["counts"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(t, n)| (t.clone(), n.as_u64().unwrap()))
        .collect();
    assert_eq!(counts, want, "{file}");
    assert_eq!(
        s.time_range(),
        Some((
            exp["start_ns"].as_i64().unwrap(),
            exp["end_ns"].as_i64().unwrap()
        )),
        "{file}"
    );
    let outliers: Vec<&str> = exp["outliers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    // The outlier warnings come first; each names its topic. Nothing else is wrong with these files.
    assert_eq!(
        s.meta.warnings.len(),
        outliers.len(),
        "{file}: {:?}",
        s.meta.warnings
    );
    for (w, topic) in s.meta.warnings.iter().zip(&outliers) {
        assert!(
            w.starts_with(&format!("topic {topic}: its ")),
            "{file}: {w}"
        );
        assert!(w.contains("dropped"), "{file}: {w}");
    }
    s
}

#[test]
fn a_json_robot_description_at_time_zero_is_dropped() {
    let s = check(JSON_AT_ZERO);
    // Before the session-level rule: 1 718 000 000.49 s (from time 0 to the last pose).
    assert!((s.duration_s() - 0.4951).abs() < 1e-9, "{}", s.duration_s());
    assert_eq!(
        s.meta.warnings[0],
        "topic /robot_description: its 1 message is at time 0 (no log time or stamp was set), 477222 h \
         (54.4 years) before the rest of the recording (1717999999.998 s to 1718000000.493 s, 2 streams); it was \
         dropped so that the session's time line is the recording's"
    );
    // The stream stays, with its type and no messages.
    let rd = s.stream("/robot_description").unwrap();
    assert_eq!(rd.schema, "std_msgs.String");
    assert!(rd.is_empty());
}

#[test]
fn a_cdr_stream_five_hours_away_is_dropped() {
    let s = check(CDR_5H);
    // Before: 5 h 3 min + 0.2 s = 18 180.2 s.
    assert!(
        (s.duration_s() - 0.495_000_004).abs() < 1e-9,
        "{}",
        s.duration_s()
    );
    let w = &s.meta.warnings[0];
    assert!(
        w.starts_with(
            "topic /ECM/measured_cp: its 40 messages are from 1718018179.998 s to 1718018180.193 s, 5.05 h \
             after the rest of the recording (1717999999.998 s to 1718000000.493 s, 2 streams)"
        ),
        "{w}"
    );
    // The topic stays visible, without its data: no ECM group, and a resampled export of every channel works.
    let ecm = s.stream("/ECM/measured_cp").unwrap();
    assert!(ecm.is_empty() && ecm.channels.is_empty());
    assert_eq!(ecm.schema, "geometry_msgs/msg/PoseStamped");
    assert!(s.group(Arm::ECM, Group::Position).is_none());
    assert!(s.group(Arm::PSM1, Group::Position).is_some());
    assert_eq!(s.stream("/PSM1/measured_cp").unwrap().len(), 100);
}

#[test]
fn a_late_stream_and_sparse_messages_inside_the_recording_are_kept() {
    let s = check(NORMAL);
    assert!(s.meta.warnings.is_empty(), "{:?}", s.meta.warnings);
    assert!(
        (s.duration_s() - 0.495_000_004).abs() < 1e-9,
        "{}",
        s.duration_s()
    );
    // PSM2 starts 0.3 s late; 3 gripper messages and one robot description lie inside.
    assert_eq!(
        s.stream("/PSM2/measured_cp").unwrap().timestamps[0],
        1_718_000_000_298_300_000
    );
    assert_eq!(s.stream("/MTML/gripper/measured_js").unwrap().len(), 3);
    assert_eq!(s.stream("/robot_description").unwrap().len(), 1);
}

#[test]
fn the_interop_fixtures_get_no_time_warning() {
    // No false positives on the other independent-writer files (their loader test also asserts no warning).
    for file in [
        "rosbags_rosbag2_zstd.mcap",
        "rosbags_rosbag2_none.mcap",
        "rosbags_cdr_be_lz4.mcap",
        "rosbags_unchunked_nosummary.mcap",
        "mcap_unchunked_summary.mcap",
        "mcap_ros2_zstd.mcap",
        "mcap_ros2_lz4.mcap",
        "mcap_ros2_everything_lz4.mcap",
        "foxglove_json_zstd.mcap",
    ] {
        let s = load_session(&fixtures().join(file)).unwrap();
        assert!(s.meta.warnings.is_empty(), "{file}: {:?}", s.meta.warnings);
        assert!(s.duration_s() < 2.0, "{file}: {}", s.duration_s());
    }
}

#[test]
fn surgemark_info_shows_the_recording_duration_and_the_warning() {
    let out = Command::cargo_bin("surgemark")
        .unwrap()
        .arg("info")
        .arg(fixtures().join(JSON_AT_ZERO))
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("duration 0.50 s   200 messages"), "{text}");
    assert!(
        text.contains("  warning: topic /robot_description: its 1 message is at time 0"),
        "{text}"
    );
    let out = Command::cargo_bin("surgemark")
        .unwrap()
        .args(["info", "--json"])
        .arg(fixtures().join(CDR_5H))
        .output()
        .unwrap();
    assert!(out.status.success());
    let info: Value = serde_json::from_slice(&out.stdout).unwrap();
    let info = if info.is_array() { &info[0] } else { &info };
    assert!(
        (info["duration_s"].as_f64().unwrap() - 0.495).abs() < 1e-6,
        "{info}"
    );
    assert!(
        info["warnings"][0]
            .as_str()
            .unwrap()
            .starts_with("topic /ECM/measured_cp: its 40 messages")
    );
}

#[test]
fn a_resampled_export_of_the_session_ignores_the_dropped_stream() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("all.csv");
    let out = Command::cargo_bin("surgemark")
        .unwrap()
        .args(["export", "data", "--rate", "100", "--out"])
        .arg(&csv)
        .arg(fixtures().join(CDR_5H))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    let header = text.lines().next().unwrap();
    assert!(
        header.contains("/PSM1/measured_cp/pose.position.x"),
        "{header}"
    );
    assert!(!header.contains("/ECM/"), "{header}");
}

#[test]
fn the_tui_status_line_names_the_dropped_stream() {
    use surgemark::annotate::vocab::Vocabularies;
    use surgemark::tui::app::{App, Event, MessageKind};
    use surgemark::tui::load::{LoadFn, open};
    // Opening writes the annotation workspace beside the session: work on a copy.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(JSON_AT_ZERO);
    std::fs::copy(fixtures().join(JSON_AT_ZERO), &path).unwrap();
    let loader: LoadFn =
        Arc::new(|p, progress| load_session_with_progress(p, progress).map_err(|e| e.to_string()));
    let vocab = Vocabularies::builtin();
    let opened = open(&path, "tester", &vocab, &loader, &mut |_| {}).unwrap();
    assert!((opened.session.duration_s() - 0.4951).abs() < 1e-9);
    let mut app = App::new(
        surgemark::keymap::Keymap::default_keymap(),
        surgemark::tui::theme::Theme::colored(),
        vocab,
        Default::default(),
        vec![path.clone()],
    );
    app.start();
    app.update(Event::Loaded {
        session: 0,
        result: Ok(Box::new(opened)),
    });
    let msg = app.message.as_ref().unwrap();
    assert!(matches!(msg.kind, MessageKind::Info), "{:?}", msg.kind);
    assert!(
        msg.text
            .starts_with("topic /robot_description: its 1 message is at time 0"),
        "{}",
        msg.text
    );
}
