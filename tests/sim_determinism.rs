//! The simulator is deterministic for a seed: the same seed gives the same sessions, ground truth and MCAP
//! bytes; another seed gives other data.

use surgemark::session::mcap::write::{WriteOptions, write_session};
use surgemark::simulate::{self, Task, TrialSpec, protocol};

fn spec(seed: u64, task: Task, surgeon: &str) -> TrialSpec {
    TrialSpec {
        id: format!("{}_{surgeon}_001", task.name()),
        task,
        surgeon: protocol::surgeon(seed, surgeon),
        seed,
        start_ns: 1_709_542_800_000_000_000,
    }
}

#[test]
fn same_seed_same_data_and_bytes() {
    let dir = tempfile::tempdir().unwrap();
    for (task, who) in [
        (Task::NeedlePassing, "I1"),
        (Task::ReconstructiveSuturing, "R2"),
    ] {
        let a = simulate::simulate(&spec(5, task, who));
        let b = simulate::simulate(&spec(5, task, who));
        assert_eq!(a, b);
        let pa = dir.path().join("a.mcap");
        let pb = dir.path().join("b.mcap");
        write_session(&a.session, &pa, WriteOptions::default()).unwrap();
        write_session(&b.session, &pb, WriteOptions::default()).unwrap();
        assert_eq!(std::fs::read(&pa).unwrap(), std::fs::read(&pb).unwrap());
    }
}

#[test]
fn other_seed_other_data() {
    let a = simulate::simulate(&spec(5, Task::Suturing, "E1"));
    let b = simulate::simulate(&spec(6, Task::Suturing, "E1"));
    assert_ne!(a.session.streams, b.session.streams);
    assert_ne!(
        a.annotation.tracks[0].segments,
        b.annotation.tracks[0].segments
    );
    // And a surgeon of one seed is not the same person under another seed.
    assert_ne!(protocol::surgeon(5, "E1"), protocol::surgeon(6, "E1"));
}

#[test]
fn protocol_plans_are_deterministic() {
    let a = protocol::plan(protocol::Protocol::Paper, 3);
    let b = protocol::plan(protocol::Protocol::Paper, 3);
    assert_eq!(a, b);
}
