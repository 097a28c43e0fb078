//! The feature groups a model reads are stored with it: a dataset of poses and jaws only (no `measured_cv`)
//! trains with velocities derived and says so in the model file; a session without a group the model reads is
//! left out of training with a note naming the session and the group, and its automatic track is an error
//! naming both, not a panic.

use std::ops::ControlFlow;
use std::path::Path;
use surgemark::session::dataset::load_dataset;
use surgemark::session::dataset_init::init_folder;
use surgemark::session::mcap::{WriteOptions, write_session};
use surgemark::session::{Arm, Group, load_session};
use surgemark::train::retrain::{
    LoadedItems, Quiet, RetrainMode, RetrainParams, Retrainer, TaskModel, auto_tracks,
};
use surgemark::train::store::{GroupUse, ModelFile, load_model};

/// Three sample suturing trials without velocity topics; the last one also without the PSM2 jaw.
fn poses_and_jaws(dir: &Path) {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_sessions/suturing");
    let ids = ["suturing_E1_001", "suturing_E1_002", "suturing_I1_001"];
    for (k, id) in ids.iter().enumerate() {
        let mut s = load_session(&src.join(format!("{id}.mcap"))).expect("loads");
        s.images.clear();
        s.streams.retain(|st| {
            !st.topic.ends_with("/measured_cv") && !(k == 2 && st.topic == "/PSM2/jaw/measured_js")
        });
        write_session(&s, &dir.join(format!("{id}.mcap")), WriteOptions::default()).expect("write");
        std::fs::copy(
            src.join(format!("{id}.simulator.annotation.json")),
            dir.join(format!("{id}.simulator.annotation.json")),
        )
        .expect("copy");
    }
}

#[test]
fn the_groups_a_model_reads_are_stored_with_it_and_a_missing_group_names_the_session() {
    let dir = tempfile::tempdir().expect("tempdir");
    poses_and_jaws(dir.path());
    init_folder(dir.path()).expect("manifest");
    let items = LoadedItems::from(
        load_dataset(dir.path(), None, &mut |_, _| ControlFlow::Continue(())).expect("loads"),
    )
    .items;
    assert_eq!(items.len(), 3);
    assert!(
        items[0]
            .session
            .group(Arm::PSM1, Group::LinearVelocity)
            .is_none()
    );
    let mut r = Retrainer::new(Some(dir.path().to_path_buf()), RetrainParams::default());
    let report = r
        .retrain(&items, RetrainMode::Full, &mut Quiet)
        .expect("the segmenter trains on poses and jaws");
    let t = &report.tasks[0];
    assert_eq!(t.task, "unknown");
    assert_eq!(t.skipped.len(), 1, "{:?}", t.skipped);
    assert!(
        t.skipped[0].starts_with("suturing_I1_001: left out of training: it has no PSM2 jaw"),
        "{}",
        t.skipped[0]
    );
    let m = r.model("unknown").expect("a model");
    assert_eq!(m.trained_on, vec!["suturing_E1_001", "suturing_E1_002"]);
    let want: Vec<GroupUse> = [
        (Arm::PSM1, Group::Position, 0),
        (Arm::PSM1, Group::LinearVelocity, 2),
        (Arm::PSM1, Group::Jaw, 0),
        (Arm::PSM2, Group::Position, 0),
        (Arm::PSM2, Group::LinearVelocity, 2),
        (Arm::PSM2, Group::Jaw, 0),
    ]
    .into_iter()
    .map(|(arm, group, derived)| GroupUse {
        arm,
        group,
        derived,
        sessions: 2,
    })
    .collect();
    assert_eq!(m.groups, want);
    assert_eq!(
        want[1].describe(),
        "PSM1 linear velocity (derived from positions in 2 of 2 sessions)"
    );
    assert_eq!(want[0].describe(), "PSM1 position");
    // Stored in the model file, and read back with it.
    let file: ModelFile<serde_json::Value> = load_model(dir.path(), "unknown-segmentation")
        .expect("readable")
        .expect("saved");
    assert_eq!(file.groups, want);
    let text = std::fs::read_to_string(
        dir.path()
            .join(".surgemark/models/unknown-segmentation.json"),
    )
    .expect("the model file");
    assert!(
        text.contains("\"linear_velocity\""),
        "groups by name in the file"
    );
    let mut again = Retrainer::new(Some(dir.path().to_path_buf()), RetrainParams::default());
    again.load_saved(&items);
    assert_eq!(again.model("unknown").expect("fresh").groups, want);

    // The session without the PSM2 jaw: its automatic track is an error naming it and the group.
    let TaskModel::Segmenter(_) = &m.model else {
        panic!("a segmenter");
    };
    let e = auto_tracks(&m.model, &items[2].session)
        .expect_err("no PSM2 jaw")
        .to_string();
    assert!(
        e.contains("session suturing_I1_001: no PSM2 jaw channels found"),
        "{e}"
    );
    // The others get their tracks.
    assert!(
        !auto_tracks(&m.model, &items[0].session).expect("a track")[0]
            .segments
            .is_empty()
    );
    // The held-out job leaves it out as the task model does, instead of failing: the two sessions
    // with every group get the track of the model that left them out.
    let its = surgemark::train::retrain::train_items(&items, "unknown");
    let held = surgemark::train::evaluate::held_out_tracks(
        "unknown",
        &its,
        &RetrainParams::default(),
        &mut Quiet,
    )
    .expect("a session without a group does not fail the held-out job");
    let ids: Vec<&str> = held.sessions.keys().map(String::as_str).collect();
    assert_eq!(ids, ["suturing_E1_001", "suturing_E1_002"]);
    for (id, s) in &held.sessions {
        assert_eq!(s.trained_on.len(), 1, "{id}");
        assert!(!s.trained_on.contains(id), "{id} held out");
    }
}
