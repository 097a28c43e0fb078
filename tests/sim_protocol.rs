//! The protocol sets: the papers' counts and splits, and a written dataset whose manifest, sessions and ground
//! truth load back through the public API.

use std::collections::BTreeMap;
use surgemark::annotate::store::{self, LoadCheck};
use surgemark::session::dataset::{Dataset, Split};
use surgemark::session::load_session;
use surgemark::session::mcap::write::WriteOptions;
use surgemark::session::{Arm, Skill};
use surgemark::simulate::protocol::{self, Protocol, plan, write_dataset};
use surgemark::simulate::{Task, force_track};

#[test]
fn paper_protocol_counts_and_splits() {
    let p = plan(Protocol::Paper, 1);
    let mut count: BTreeMap<(Task, Split, Skill), usize> = BTreeMap::new();
    for x in &p {
        *count
            .entry((x.spec.task, x.split, x.spec.surgeon.skill))
            .or_default() += 1;
    }
    for task in Task::KINEMATIC {
        assert_eq!(
            count[&(task, Split::Train, Skill::Expert)],
            5,
            "{}",
            task.name()
        );
        for skill in Skill::ALL {
            assert_eq!(
                count[&(task, Split::Evaluation, skill)],
                5,
                "{} {skill}",
                task.name()
            );
        }
        assert_eq!(count.get(&(task, Split::Train, Skill::Novice)), None);
    }
    let force = |split| {
        p.iter()
            .filter(|x| x.spec.task == Task::ReconstructiveSuturing && x.split == split)
            .count()
    };
    assert_eq!(force(Split::Train), 30);
    assert_eq!(force(Split::Evaluation), 2);
    assert_eq!(p.len(), 3 * 20 + 32);
    // Ids are unique; evaluation experts are other surgeons than the training experts.
    let ids: std::collections::HashSet<_> = p.iter().map(|x| x.spec.id.as_str()).collect();
    assert_eq!(ids.len(), p.len());
    for x in &p {
        if x.spec.task != Task::ReconstructiveSuturing && x.spec.surgeon.skill == Skill::Expert {
            let train = ["E1", "E2"].contains(&x.spec.surgeon.id.as_str());
            assert_eq!(train, x.split == Split::Train, "{}", x.spec.id);
        }
    }
    // Recordings do not overlap in wall-clock time.
    let mut starts: Vec<i64> = p.iter().map(|x| x.spec.start_ns).collect();
    starts.dedup();
    assert_eq!(starts.len(), p.len());
}

#[test]
fn sample_dataset_writes_and_loads() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = write_dataset(Protocol::Sample, 1, dir.path(), WriteOptions::default()).unwrap();
    assert!(manifest.simulated);
    let g = manifest.generator.as_ref().unwrap();
    assert_eq!((g.seed, g.protocol.as_deref()), (Some(1), Some("sample")));
    assert_eq!(manifest.sessions.len(), 3 * 7 + 3);

    let ds = Dataset::load(dir.path()).unwrap();
    assert_eq!(ds.manifest, manifest);
    assert_eq!(
        ds.tasks(),
        vec![
            "knot_tying",
            "needle_passing",
            "reconstructive_suturing",
            "suturing"
        ]
    );
    assert_eq!(ds.select(Some("suturing"), Some(Split::Train)).count(), 5);
    assert_eq!(
        ds.select(Some("suturing"), Some(Split::Evaluation)).count(),
        2
    );
    // Spot-check one session of each kind: the file loads, the ground truth matches its hash.
    for id in ["suturing_N1_001", "reconstructive_suturing_R3_001"] {
        let e = ds.entry(id).unwrap();
        assert!(e.simulated);
        let s = load_session(&ds.session_path(e)).unwrap();
        // The file alone says what it is: MCAP metadata `surgemark.session`.
        assert!(
            s.meta.simulated,
            "{id}: the MCAP file is not marked simulated"
        );
        assert_eq!(s.meta.task.as_deref(), Some(e.task.as_str()));
        assert_eq!(s.meta.surgeon, e.surgeon);
        assert_eq!(s.meta.skill, e.skill);
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(ds.session_path(e))
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(
                mode & 0o044,
                0o044,
                "{id}: recording not readable by group/others: {mode:o}"
            );
        }
        let gt = ds.ground_truth_path(e).unwrap();
        assert!(
            gt.to_string_lossy()
                .ends_with(&format!("{id}.simulator.annotation.json"))
        );
        let l = store::load(
            &gt,
            &LoadCheck {
                session_hash: Some(&s.meta.content_hash),
                vocabularies: None,
            },
        )
        .unwrap();
        assert!(l.warnings.is_empty(), "{:?}", l.warnings);
        assert_eq!(l.annotation.annotator, "simulator");
        if e.task == "reconstructive_suturing" {
            assert!(l.annotation.track(&force_track(Arm::PSM1)).is_some());
            assert!(l.annotation.track(&force_track(Arm::PSM2)).is_some());
            assert!((s.stream("/PSM1/body/measured_cf").unwrap().rate_hz() - 200.0).abs() < 0.5);
        } else {
            assert_eq!(e.skill, Some(Skill::Novice));
            assert_eq!(e.surgeon.as_deref(), Some("N1"));
        }
    }
    // The sample protocol's surgeons are the paper protocol's surgeons of the same seed.
    assert_eq!(
        protocol::surgeon(1, "E1"),
        plan(Protocol::Paper, 1)[0].spec.surgeon
    );
}
