//! JIGSAWS task folders with the real release's quirks (tests/fixtures/jigsaws, made by
//! scripts/fixtures/jigsaws_task_folders.py): what loads, what is skipped and why, the side decision, the
//! frame clock, and the import to MCAP + annotations + manifest.

use std::path::{Path, PathBuf};
use surgemark::annotate::SURGEME_TRACK;
use surgemark::annotate::store::{self, LoadCheck};
use surgemark::cli::import::import_jigsaws;
use surgemark::session::dataset::Dataset;
use surgemark::session::jigsaws::{self, COLUMNS, Sides};
use surgemark::session::{Skill, load_session};

fn fixture(task: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/jigsaws")
        .join(task)
}

#[test]
fn suturing_folder_loads_with_each_quirk_reported() {
    let load = jigsaws::load_task(&fixture("Suturing"), None).unwrap();
    let names: Vec<&str> = load.trials.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names, vec!["Suturing_B001", "Suturing_E001"]);
    let reason = |t: &str| {
        load.skipped
            .iter()
            .find(|s| s.trial == t)
            .map(|s| s.reason.clone())
            .unwrap_or_else(|| panic!("{t} not skipped: {:?}", load.skipped))
    };
    assert!(
        reason("Suturing_B002")
            .ends_with("Suturing_B002.txt: the kinematics file is empty (no frames)")
    );
    assert!(
        reason("Suturing_C001")
            .ends_with("Suturing_C001.txt:57: expected 76 space-separated numbers, found 75"),
        "{}",
        reason("Suturing_C001")
    );
    let d = reason("Suturing_D001");
    assert!(
        d.contains("transcriptions/Suturing_D001.txt:2:")
            && d.contains("frame 160")
            && d.contains("150 frames"),
        "{d}"
    );
    assert!(reason("Suturing_F001").contains("listed in the meta file"));
    assert!(reason("Suturing_G001").contains("no kinematics"));
    assert_eq!(load.skipped.len(), 5);

    let b = &load.trials[0];
    assert_eq!(b.rows.len(), 240);
    assert_eq!(b.parsed.user, "B");
    assert_eq!(b.session.meta.surgeon.as_deref(), Some("B"));
    assert_eq!(b.session.meta.task.as_deref(), Some("suturing"));
    // The meta file's tabs (one doubled) are read; E = expert, GRS 25 and six items.
    assert_eq!(b.session.meta.skill, Some(Skill::Expert));
    let m = b.meta.as_ref().unwrap();
    assert_eq!((m.grs_total, m.grs_items.len()), (25.0, 6));
    // Frames at (k − 1)/30 s.
    let ts = &b.session.stream("/PSM1/measured_cp").unwrap().timestamps;
    assert_eq!((ts[0], ts[1], ts[30]), (0, 33_333_333, 1_000_000_000));
    // The transcription: late start (frame 12), early end (frame 221 of 240), the internal gap (121–135),
    // lines with and without the trailing space.
    let a = b.annotation.as_ref().unwrap();
    let t = a.track(SURGEME_TRACK).unwrap();
    let labels: Vec<&str> = t.segments.iter().map(|s| s.label.as_str()).collect();
    assert_eq!(labels, vec!["G1", "G5", "G8", "G2", "G3", "G6", "G11"]);
    let f = |k: i64| ((k - 1) as f64 * 1e9 / 30.0).round() as i64;
    assert_eq!(t.segments[0].start_ns, f(12));
    assert_eq!(t.segments[3].end_ns, f(121));
    assert_eq!(t.segments[4].start_ns, f(136));
    assert_eq!(t.segments[6].end_ns, f(222));
    assert!(b.warnings.iter().any(|w| w.contains("unlabelled gap")));
    assert!(
        b.warnings
            .iter()
            .any(|w| w.contains("labelled from 0.37 s to 7.37 s of 8.00 s")),
        "{:?}",
        b.warnings
    );
    // E001 has no transcription: loaded, not annotated, and said so.
    let e = &load.trials[1];
    assert!(e.annotation.is_none());
    assert!(e.warnings.iter().any(|w| w.contains("no transcription")));
}

#[test]
fn sides_are_decided_from_master_slave_correlation() {
    // Suturing: the right master moves with columns 58–76 (the readme's reading).
    let s = jigsaws::load_task(&fixture("Suturing"), None).unwrap();
    assert_eq!(s.sides, Sides::RightIsSecond);
    let e = s.evidence.unwrap();
    assert!(
        e.corr[1][1] > 0.9 && e.corr[0][0] > 0.9 && e.corr[1][0] < 0.5,
        "{e:?}"
    );
    // Needle_Passing fixture: the right master moves with columns 39–57 — swapped.
    let n = jigsaws::load_task(&fixture("Needle_Passing"), None).unwrap();
    assert_eq!(n.sides, Sides::RightIsFirst);
    let t = &n.trials[0];
    // PSM1 (right hand) now carries columns 39–57.
    let psm1 = t.session.stream("/PSM1/measured_cp").unwrap();
    assert_eq!(
        psm1.channel("pose.position.x").unwrap().values[5],
        t.rows[5][38]
    );
    let psm2 = t.session.stream("/PSM2/jaw/measured_js").unwrap();
    assert_eq!(
        psm2.channel("position[0]").unwrap().values[7],
        t.rows[7][COLUMNS - 1]
    );
    // Forcing the readme's reading keeps the blocks where they are.
    let forced =
        jigsaws::load_task(&fixture("Needle_Passing"), Some(Sides::RightIsSecond)).unwrap();
    let p = forced.trials[0]
        .session
        .stream("/PSM1/measured_cp")
        .unwrap();
    assert_eq!(
        p.channel("pose.position.x").unwrap().values[5],
        t.rows[5][57]
    );
}

#[test]
fn columns_map_to_dvrk_streams() {
    let t = jigsaws::load_trial(
        &fixture("Suturing").join("kinematics/AllGestures/Suturing_E001.txt"),
        None,
        Sides::RightIsSecond,
    )
    .unwrap();
    let s = &t.session;
    let topics: Vec<&str> = s.streams.iter().map(|s| s.topic.as_str()).collect();
    assert_eq!(
        topics,
        vec![
            "/MTML/measured_cp",
            "/MTML/measured_cv",
            "/MTML/gripper/measured_js",
            "/MTMR/measured_cp",
            "/MTMR/measured_cv",
            "/MTMR/gripper/measured_js",
            "/PSM1/measured_cp",
            "/PSM1/measured_cv",
            "/PSM1/jaw/measured_js",
            "/PSM2/measured_cp",
            "/PSM2/measured_cv",
            "/PSM2/jaw/measured_js",
        ]
    );
    let r = &t.rows[10];
    let v = |topic: &str, ch: &str| s.stream(topic).unwrap().channel(ch).unwrap().values[10];
    assert_eq!(v("/MTMR/measured_cp", "pose.position.y"), r[20]);
    assert_eq!(v("/MTMR/measured_cv", "twist.angular.z"), r[19 + 17]);
    assert_eq!(v("/MTML/gripper/measured_js", "position[0]"), r[18]);
    assert_eq!(v("/PSM1/measured_cv", "twist.linear.x"), r[57 + 12]);
    // The quaternion is the rotation matrix's (row-major).
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        v("/PSM2/measured_cp", "pose.orientation.w"),
        v("/PSM2/measured_cp", "pose.orientation.x"),
        v("/PSM2/measured_cp", "pose.orientation.y"),
        v("/PSM2/measured_cp", "pose.orientation.z"),
    ));
    let m = q.to_rotation_matrix();
    for i in 0..3 {
        for j in 0..3 {
            assert!((m[(i, j)] - r[38 + 3 + 3 * i + j]).abs() < 1e-6);
        }
    }
    // Semantic groups are found as for any dVRK recording.
    assert!(
        s.group(
            surgemark::session::Arm::PSM1,
            surgemark::session::Group::Jaw
        )
        .is_some()
    );
}

#[test]
fn import_writes_sessions_annotations_manifest_and_report() {
    let out = tempfile::tempdir().unwrap();
    let report = import_jigsaws(&fixture("Suturing"), out.path(), None).unwrap();
    assert!(report.starts_with("imported 2 trial(s)"), "{report}");
    assert!(
        report.contains("skipped Suturing_C001:") && report.contains(":57: expected 76"),
        "{report}"
    );
    assert!(report.contains("decided from the data"), "{report}");
    assert_eq!(
        std::fs::read_to_string(out.path().join("import_report.txt")).unwrap(),
        report
    );
    let ds = Dataset::load(out.path()).unwrap();
    assert!(!ds.manifest.simulated);
    assert_eq!(ds.entries().len(), 2);
    let e = ds.entry("Suturing_B001").unwrap();
    assert_eq!(
        (e.task.as_str(), e.surgeon.as_deref(), e.skill),
        ("suturing", Some("B"), Some(Skill::Expert))
    );
    assert_eq!(e.scores["grs_total"], 25.0);
    assert_eq!(e.split, None);
    let s = load_session(&ds.session_path(e)).unwrap();
    // The MCAP file itself carries task, surgeon and skill, and is not marked simulated.
    assert_eq!(
        (
            s.meta.task.as_deref(),
            s.meta.surgeon.as_deref(),
            s.meta.skill
        ),
        (Some("suturing"), Some("B"), Some(Skill::Expert))
    );
    assert!(!s.meta.simulated);
    let direct = jigsaws::load_task(&fixture("Suturing"), None).unwrap();
    assert_eq!(s.streams, direct.trials[0].session.streams);
    let l = store::load(
        &ds.ground_truth_path(e).unwrap(),
        &LoadCheck {
            session_hash: Some(&s.meta.content_hash),
            vocabularies: None,
        },
    )
    .unwrap();
    assert!(l.warnings.is_empty());
    assert_eq!(l.annotation.annotator, "jigsaws");
    assert_eq!(l.annotation.tracks[0].segments.len(), 7);
    // The trial without a transcription has no annotation file.
    assert!(ds.entry("Suturing_E001").unwrap().annotations.is_empty());
}

#[test]
fn not_a_task_folder() {
    let e = jigsaws::load_task(&fixture("Suturing").join("transcriptions"), None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no kinematics/AllGestures folder"), "{e}");
}
