//! Protocol sets: which trials to simulate, and writing them as a dataset (MCAP + ground-truth annotation file
//! per session + `manifest.json`).
//!
//! `paper` follows the two papers' protocols:
//! - paper 000 §II: per kinematic task, 5 expert trials for training, and 5 new trials of each skill level
//!   (expert, intermediate, novice) for evaluation. Training experts are E1 and E2; the evaluation experts are
//!   two other experts (E3, E4), so an expert model is never scored on the surgeons it was trained on.
//!   Intermediates I1–I3, novices N1–N3.
//! - paper 001: 30 reconstructive-suturing sessions for training and 2 for testing, by expert operators
//!   (R1–R3 train, R4 and R5 test).
//!
//! `sample` is the small set committed under `sample_sessions/` (31 MB with the endoscope frames, written
//! without message indexes by `surgemark simulate`): per task 5 expert trials (train) and one intermediate and
//! one novice trial (evaluation), and 3 force sessions (2 train, 1 evaluation).

use super::surgeon::Surgeon;
use super::{GROUND_TRUTH_ANNOTATOR, SIMULATOR_VERSION, Task, TrialSpec, rng_for, simulate};
use crate::annotate::store;
use crate::session::Skill;
use crate::session::dataset::{self, DatasetError, Entry, Generator, Manifest, Split};
use crate::session::mcap::write::{WriteOptions, write_session};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Which set to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    Paper,
    Sample,
}

impl Protocol {
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Paper => "paper",
            Protocol::Sample => "sample",
        }
    }
}

/// Errors writing a simulated dataset; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    #[error("cannot create folder {path}: {source}")]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write session {path}: {message}")]
    Session { path: PathBuf, message: String },
    #[error("cannot read back {path} to hash it: {source}")]
    Hash {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write ground truth {path}: {source}")]
    Annotation {
        path: PathBuf,
        #[source]
        source: store::StoreError,
    },
    #[error(transparent)]
    Manifest(#[from] DatasetError),
}

/// One session to simulate, with its place in the protocol.
#[derive(Debug, Clone, PartialEq)]
pub struct Planned {
    pub spec: TrialSpec,
    pub split: Split,
}

/// The simulated surgeons of a dataset seed. Styles are drawn per surgeon id, so the same id is the same person
/// in every protocol of one seed.
pub fn surgeon(seed: u64, id: &str) -> Surgeon {
    let skill = match id.as_bytes().first() {
        Some(b'I') => Skill::Intermediate,
        Some(b'N') => Skill::Novice,
        _ => Skill::Expert,
    };
    Surgeon::draw(&mut rng_for(seed, &format!("surgeon/{id}")), id, skill)
}

/// 2024-03-04 09:00 UTC: the simulated recordings are dated from here, half an hour apart.
const FIRST_START_NS: i64 = 1_709_542_800_000_000_000;

/// The sessions of `protocol` for `seed`, in manifest order.
pub fn plan(protocol: Protocol, seed: u64) -> Vec<Planned> {
    let mut out: Vec<(Task, &str, Split)> = Vec::new();
    for task in Task::KINEMATIC {
        let (train, eval): (&[&str], &[&str]) = match protocol {
            Protocol::Paper => (
                &["E1", "E2", "E1", "E2", "E1"],
                &[
                    "E3", "E4", "E3", "E4", "E3", "I1", "I2", "I3", "I1", "I2", "N1", "N2", "N3",
                    "N1", "N2",
                ],
            ),
            Protocol::Sample => (&["E1", "E2", "E1", "E2", "E1"], &["I1", "N1"]),
        };
        out.extend(train.iter().map(|s| (task, *s, Split::Train)));
        out.extend(eval.iter().map(|s| (task, *s, Split::Evaluation)));
    }
    let force: Vec<(&str, Split)> = match protocol {
        Protocol::Paper => (0..30)
            .map(|i| (["R1", "R2", "R3"][i % 3], Split::Train))
            .chain([("R4", Split::Evaluation), ("R5", Split::Evaluation)])
            .collect(),
        Protocol::Sample => vec![
            ("R1", Split::Train),
            ("R2", Split::Train),
            ("R3", Split::Evaluation),
        ],
    };
    out.extend(
        force
            .into_iter()
            .map(|(s, split)| (Task::ReconstructiveSuturing, s, split)),
    );

    let mut count: BTreeMap<(Task, &str), u32> = BTreeMap::new();
    out.into_iter()
        .enumerate()
        .map(|(i, (task, sid, split))| {
            let n = count.entry((task, sid)).or_insert(0);
            *n += 1;
            Planned {
                spec: TrialSpec {
                    id: format!("{}_{sid}_{:03}", task.name(), n),
                    task,
                    surgeon: surgeon(seed, sid),
                    seed,
                    start_ns: FIRST_START_NS + i as i64 * 1_800_000_000_000,
                },
                split,
            }
        })
        .collect()
}

/// Simulate `protocol` for `seed` into `out`: `out/<task>/<id>.mcap`, the ground truth next to each as
/// `<id>.simulator.annotation.json`, and `out/manifest.json`. Sessions are generated and written in parallel.
pub fn write_dataset(
    protocol: Protocol,
    seed: u64,
    out: &Path,
    opts: WriteOptions,
) -> Result<Manifest, SimulateError> {
    let planned = plan(protocol, seed);
    let entries: Vec<Entry> = planned
        .par_iter()
        .map(|p| write_one(p, out, opts))
        .collect::<Result<_, _>>()?;
    let mut manifest = Manifest::new(
        true,
        Some(Generator {
            name: "surgemark simulate".into(),
            simulator_version: Some(SIMULATOR_VERSION.into()),
            seed: Some(seed),
            protocol: Some(protocol.name().into()),
            source: None,
        }),
    );
    manifest.sessions = entries;
    dataset::write_manifest(out, &manifest)?;
    Ok(manifest)
}

fn write_one(p: &Planned, out: &Path, opts: WriteOptions) -> Result<Entry, SimulateError> {
    let dir = out.join(p.spec.task.name());
    std::fs::create_dir_all(&dir).map_err(|source| SimulateError::CreateDir {
        path: dir.clone(),
        source,
    })?;
    let mut sim = simulate(&p.spec);
    let path = dir.join(format!("{}.mcap", p.spec.id));
    write_session(&sim.session, &path, opts).map_err(|e| SimulateError::Session {
        path: path.clone(),
        message: format!("{e:#}"),
    })?;
    let bytes = std::fs::read(&path).map_err(|source| SimulateError::Hash {
        path: path.clone(),
        source,
    })?;
    sim.annotation.session_hash = crate::session::load::hash_bytes(&bytes);
    let ann_path = store::annotation_path(&path, GROUND_TRUTH_ANNOTATOR);
    store::save(&ann_path, &sim.annotation, 1, 0, 0).map_err(|source| {
        SimulateError::Annotation {
            path: ann_path.clone(),
            source,
        }
    })?;
    Ok(Entry {
        id: p.spec.id.clone(),
        file: dataset::relative(out, &path),
        annotations: vec![dataset::relative(out, &ann_path)],
        task: p.spec.task.name().to_string(),
        surgeon: Some(p.spec.surgeon.id.clone()),
        skill: Some(p.spec.surgeon.skill),
        split: Some(p.split),
        simulated: true,
        scores: BTreeMap::new(),
        metadata: BTreeMap::new(),
    })
}
