//! Shared by the retrain tests: the simulated sample protocol's trials as in-memory `TrainItem`s
//! with their ground truth (no files), content hashes made from the ids.
use std::sync::Arc;
use surgemark::pipeline::protocol::{Role, TrialInfo};
use surgemark::session::dataset::Split;
use surgemark::simulate::{self, Task, protocol};
use surgemark::train::retrain::TrainItem;

/// The sample protocol's trials of `tasks` for `seed`.
pub fn items(seed: u64, tasks: &[Task]) -> Vec<TrainItem> {
    protocol::plan(protocol::Protocol::Sample, seed)
        .into_iter()
        .filter(|p| tasks.contains(&p.spec.task))
        .map(|p| {
            // Kinematics and ground truth only: the endoscope frames are never looked at here.
            let sim = simulate::simulate_kinematics(&p.spec);
            let mut session = sim.session;
            session.groups = surgemark::session::groups::find_groups(&session.streams);
            session.meta.content_hash = format!("test-{}", session.meta.id);
            TrainItem {
                info: TrialInfo {
                    id: session.meta.id.clone(),
                    surgeon: Some(p.spec.surgeon.id.clone()),
                    role: Some(match p.split {
                        Split::Train => Role::Train,
                        Split::Evaluation => Role::Evaluation,
                    }),
                },
                task: p.spec.task.name().to_string(),
                session: Arc::new(session),
                truth: Some(sim.annotation),
                path: Default::default(),
            }
        })
        .collect()
}
