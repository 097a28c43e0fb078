//! Simulate → MCAP (the real writer) → load (the real reader) gives back exactly the generated session, and the
//! ground truth saved through the annotation store loads back identical and bound to the file's hash.

use surgemark::annotate::store::{self, LoadCheck};
use surgemark::session::load_session;
use surgemark::session::mcap::write::{WriteOptions, write_session};
use surgemark::simulate::{self, GROUND_TRUTH_ANNOTATOR, Task, TrialSpec, protocol};

fn spec(task: Task, surgeon: &str) -> TrialSpec {
    TrialSpec {
        id: format!("{}_{surgeon}_001", task.name()),
        task,
        surgeon: protocol::surgeon(11, surgeon),
        seed: 11,
        start_ns: 1_709_542_800_000_000_000,
    }
}

#[test]
fn simulated_sessions_round_trip_through_mcap() {
    let dir = tempfile::tempdir().unwrap();
    for (task, who) in [
        (Task::KnotTying, "E1"),
        (Task::Suturing, "N1"),
        (Task::ReconstructiveSuturing, "R1"),
    ] {
        let sim = simulate::simulate(&spec(task, who));
        let path = dir.path().join(format!("{}.mcap", sim.session.meta.id));
        write_session(&sim.session, &path, WriteOptions::default()).unwrap();
        let back = load_session(&path).unwrap();
        assert!(back.meta.warnings.is_empty(), "{:?}", back.meta.warnings);
        assert_eq!(back.streams.len(), sim.session.streams.len());
        for (a, b) in sim.session.streams.iter().zip(&back.streams) {
            assert_eq!(a.topic, b.topic);
            assert_eq!(a.schema, b.schema);
            assert_eq!(a.timestamps, b.timestamps, "{}", a.topic);
            assert_eq!(a.channels.len(), b.channels.len(), "{}", a.topic);
            for (ca, cb) in a.channels.iter().zip(&b.channels) {
                assert_eq!(ca.name, cb.name);
                // Bit-identical values.
                let bits = |c: &surgemark::session::Channel| {
                    c.values.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
                };
                assert_eq!(bits(ca), bits(cb), "{}/{}", a.topic, ca.name);
            }
        }
        assert_eq!(back.groups, sim.session.groups);
        assert!(!back.groups.is_empty());

        // Ground truth through the store, bound to the written file.
        let mut ann = sim.annotation.clone();
        ann.session_hash = back.meta.content_hash.clone();
        let ap = store::annotation_path(&path, GROUND_TRUTH_ANNOTATOR);
        store::save(&ap, &ann, 1, 0, 0).unwrap();
        let loaded = store::load(
            &ap,
            &LoadCheck {
                session_hash: Some(&back.meta.content_hash),
                vocabularies: None,
            },
        )
        .unwrap();
        assert_eq!(loaded.annotation, ann);
        assert!(loaded.warnings.is_empty(), "{:?}", loaded.warnings);
        assert_eq!(store::find_annotations(&path), vec![ap]);
    }
}
