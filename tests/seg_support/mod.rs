//! Simulated paper-protocol trials as the segmenter sees them, shared by the segmentation tests.

use surgemark::pipeline::features::{extract, segmentation_groups};
use surgemark::pipeline::labels::LabelSet;
use surgemark::pipeline::segmentation::SegTrial;
use surgemark::session::dataset::Split;
use surgemark::simulate::{self, Task, protocol};

/// The training and evaluation trials of `task` (seed `seed`) with their manual surgeme labels.
pub fn trials(seed: u64, task: Task) -> (Vec<SegTrial>, Vec<SegTrial>, LabelSet) {
    let plan = protocol::plan(protocol::Protocol::Paper, seed);
    let mut sims = Vec::new();
    for p in plan.iter().filter(|p| p.spec.task == task) {
        // Kinematics and ground truth only: the endoscope frames are never looked at here.
        let sim = simulate::simulate_kinematics(&p.spec);
        sims.push((p.split, p.spec.surgeon.id.clone(), sim));
    }
    let labels = LabelSet::from_tracks(sims.iter().map(|s| &s.2.annotation.tracks[0]));
    let (mut train, mut test) = (Vec::new(), Vec::new());
    for (split, surgeon, sim) in sims {
        let mut session = sim.session;
        session.groups = surgemark::session::groups::find_groups(&session.streams);
        let f = extract(&session, &segmentation_groups()).expect("features");
        assert_eq!(f.data.cols(), 14);
        let t = SegTrial {
            id: session.meta.id.clone(),
            surgeon: Some(surgeon),
            times_ns: f.times_ns,
            rate_hz: f.rate_hz,
            features: f.data,
            truth: None,
        }
        .with_track(&sim.annotation.tracks[0], &labels);
        if split == Split::Train {
            train.push(t)
        } else {
            test.push(t)
        }
    }
    (train, test, labels)
}
