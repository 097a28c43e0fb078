//! Datasets: a folder of sessions with a manifest (`manifest.json`) naming each session's file, its
//! annotation file(s), task, surgeon, skill level and split.
//!
//! ```json
//! {
//!   "format": "surgemark-dataset",
//!   "version": 1,
//!   "simulated": true,
//!   "generator": { "name": "surgemark simulate", "simulator_version": "1", "seed": 1, "protocol": "paper" },
//!   "sessions": [
//!     { "id": "suturing_E1_001", "file": "suturing/suturing_E1_001.mcap",
//!       "annotations": ["suturing/suturing_E1_001.simulator.annotation.json"],
//!       "task": "suturing", "surgeon": "E1", "skill": "expert", "split": "train", "simulated": true }
//!   ]
//! }
//! ```
//!
//! The format is documented, with its JSON Schema (`docs/manifest.schema.json`), in docs/datasets.md.
//! `surgemark dataset init` writes manifests for folders of recordings ([`crate::session::dataset_init`]).
//!
//! Paths are relative to the folder holding the manifest, with `/` separators. The first annotation file of
//! an entry is its ground truth (the simulator's, or the manual annotation of an import). `split` is `train` or
//! `evaluation`; it is absent for imports such as JIGSAWS, which are evaluated by cross-validation
//! (leave-one-supertrial-out, leave-one-user-out) rather than a fixed split.

use crate::annotate::Annotation;
use crate::session::channel_map::{ChannelMap, MapErrors};
use crate::session::groups::find_groups_with;
use crate::session::{Session, Skill};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashSet};
use std::io::Write;
use std::ops::ControlFlow;
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

/// File name of the manifest inside a dataset folder.
pub const MANIFEST_FILE: &str = "manifest.json";
/// Value of the manifest's `format` field.
pub const MANIFEST_FORMAT: &str = "surgemark-dataset";
/// The manifest version this code writes and reads.
pub const MANIFEST_VERSION: u32 = 1;

/// Which part of an experiment protocol a session belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    Train,
    Evaluation,
}

impl Split {
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Evaluation => "evaluation",
        }
    }
}

/// Who or what produced a dataset.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Generator {
    /// `surgemark simulate` or `surgemark import jigsaws`.
    pub name: String,
    /// Simulator version (simulated datasets).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub simulator_version: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub protocol: Option<String>,
    /// Where an import came from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
}

/// One session of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    pub id: String,
    /// The recording, relative to the dataset folder.
    pub file: PathBuf,
    /// Annotation files, relative to the dataset folder; the first is the ground truth.
    #[serde(default)]
    pub annotations: Vec<PathBuf>,
    /// `suturing`, `knot_tying`, `needle_passing`, `reconstructive_suturing`, ...
    pub task: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub surgeon: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skill: Option<Skill>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub split: Option<Split>,
    #[serde(default)]
    pub simulated: bool,
    /// Further scores, e.g. JIGSAWS GRS (`grs_total`, `grs_respect_for_tissue`, ...).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub scores: BTreeMap<String, f64>,
    /// Other columns of the metadata CSV (`surgemark dataset init --meta`), by column name, as written.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub metadata: BTreeMap<String, String>,
}

/// The manifest file's content.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub version: u32,
    /// True when any session in the dataset is simulated (then every file says so too); false when absent.
    #[serde(default)]
    pub simulated: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generator: Option<Generator>,
    /// The channel map of the recordings (a TOML file relative to the folder, [`crate::session::channel_map`]);
    /// absent: the built-in dVRK / CRTK names.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub channel_map: Option<PathBuf>,
    pub sessions: Vec<Entry>,
}

impl Manifest {
    pub fn new(simulated: bool, generator: Option<Generator>) -> Self {
        Manifest {
            format: MANIFEST_FORMAT.to_string(),
            version: MANIFEST_VERSION,
            simulated,
            generator,
            channel_map: None,
            sessions: Vec::new(),
        }
    }
}

/// Errors reading or writing a dataset.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error(
        "cannot read {path}: {source} (a dataset folder holds a manifest.json; `surgemark dataset init DIR` writes one for a folder of recordings; `surgemark simulate --out DIR` and `surgemark import jigsaws TASK_DIR --out DIR` write their own)"
    )]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{line}:{column}: not a valid dataset manifest: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{path}: format is {found:?}, expected {MANIFEST_FORMAT:?}")]
    Format { path: PathBuf, found: String },
    #[error(
        "{path}: manifest version {found} is newer than this surgemark reads ({MANIFEST_VERSION}); update surgemark"
    )]
    Version { path: PathBuf, found: u32 },
    #[error("{path}: {message}")]
    ChannelMap { path: PathBuf, message: String },
    #[error(transparent)]
    ChannelMapFile(#[from] MapErrors),
    #[error("{path}: session {index} ({id:?}): {problem}")]
    Entry {
        path: PathBuf,
        index: usize,
        id: String,
        problem: String,
    },
}

/// A dataset: its folder and manifest.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// The folder holding `manifest.json`; entry paths are relative to it.
    pub root: PathBuf,
    pub manifest: Manifest,
}

impl Dataset {
    /// Load `dir/manifest.json` (or a manifest file given directly) and check it: known format and version,
    /// unique ids, relative paths inside the folder, and every named file present.
    pub fn load(dir: &Path) -> Result<Dataset, DatasetError> {
        let (root, path) = if dir.is_file() {
            (
                dir.parent().unwrap_or(Path::new(".")).to_path_buf(),
                dir.to_path_buf(),
            )
        } else {
            (dir.to_path_buf(), dir.join(MANIFEST_FILE))
        };
        let text = std::fs::read_to_string(&path).map_err(|source| DatasetError::Read {
            path: path.clone(),
            source,
        })?;
        // Check the header first so that a future format gives the version message, not a field error.
        let header: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| parse_error(&path, &e))?;
        let format = header.get("format").and_then(|v| v.as_str()).unwrap_or("");
        if format != MANIFEST_FORMAT {
            return Err(DatasetError::Format {
                path,
                found: format.to_string(),
            });
        }
        if let Some(v) = header.get("version").and_then(|v| v.as_u64())
            && v > MANIFEST_VERSION as u64
        {
            return Err(DatasetError::Version {
                path,
                found: v.min(u32::MAX as u64) as u32,
            });
        }
        let manifest: Manifest = serde_json::from_str(&text).map_err(|e| parse_error(&path, &e))?;
        let ds = Dataset { root, manifest };
        ds.check(&path)?;
        Ok(ds)
    }

    fn check(&self, path: &Path) -> Result<(), DatasetError> {
        if let Some(m) = &self.manifest.channel_map {
            if !is_inside(m) {
                return Err(DatasetError::ChannelMap {
                    path: path.to_path_buf(),
                    message: format!(
                        "channel_map {} must be relative to the dataset folder and stay inside it",
                        m.display()
                    ),
                });
            }
            if !self.root.join(m).is_file() {
                return Err(DatasetError::ChannelMap {
                    path: path.to_path_buf(),
                    message: format!("channel_map {} does not exist", self.root.join(m).display()),
                });
            }
        }
        let mut ids = HashSet::new();
        for (index, e) in self.manifest.sessions.iter().enumerate() {
            let bad = |problem: String| DatasetError::Entry {
                path: path.to_path_buf(),
                index,
                id: e.id.clone(),
                problem,
            };
            if e.id.is_empty() {
                return Err(bad("empty id".into()));
            }
            if !ids.insert(e.id.as_str()) {
                return Err(bad("the same id appears twice; ids must be unique".into()));
            }
            for f in std::iter::once(&e.file).chain(e.annotations.iter()) {
                if !is_inside(f) {
                    return Err(bad(format!(
                        "path {} must be relative to the dataset folder and stay inside it",
                        f.display()
                    )));
                }
                let full = self.root.join(f);
                if !full.is_file() {
                    return Err(bad(format!("file {} does not exist", full.display())));
                }
            }
        }
        Ok(())
    }

    pub fn entries(&self) -> &[Entry] {
        &self.manifest.sessions
    }

    pub fn entry(&self, id: &str) -> Option<&Entry> {
        self.manifest.sessions.iter().find(|e| e.id == id)
    }

    /// Full path of an entry's recording.
    pub fn session_path(&self, e: &Entry) -> PathBuf {
        self.root.join(&e.file)
    }

    /// Full path of an entry's ground-truth annotation (its first annotation file), if it has one.
    pub fn ground_truth_path(&self, e: &Entry) -> Option<PathBuf> {
        e.annotations.first().map(|a| self.root.join(a))
    }

    /// Entries of `task` (any when `None`) in `split` (any when `None`).
    pub fn select<'a>(
        &'a self,
        task: Option<&'a str>,
        split: Option<Split>,
    ) -> impl Iterator<Item = &'a Entry> + 'a {
        self.manifest.sessions.iter().filter(move |e| {
            task.is_none_or(|t| e.task == t) && split.is_none_or(|s| e.split == Some(s))
        })
    }

    /// The tasks present, sorted.
    pub fn tasks(&self) -> Vec<&str> {
        let mut t: Vec<&str> = self
            .manifest
            .sessions
            .iter()
            .map(|e| e.task.as_str())
            .collect();
        t.sort_unstable();
        t.dedup();
        t
    }

    /// The dataset's channel map: the manifest's `channel_map` file read and checked, else the built-in map.
    pub fn channel_map(&self) -> Result<ChannelMap, DatasetError> {
        match &self.manifest.channel_map {
            Some(m) => Ok(ChannelMap::load(&self.root.join(m))?),
            None => Ok(ChannelMap::builtin()),
        }
    }

    /// Write the manifest to `root/manifest.json` (through a temporary file renamed into place).
    pub fn save(&self) -> Result<(), DatasetError> {
        write_manifest(&self.root, &self.manifest)
    }
}

/// Write `manifest` to `dir/manifest.json` atomically (temporary file, fsync, rename).
pub fn write_manifest(dir: &Path, manifest: &Manifest) -> Result<(), DatasetError> {
    let path = dir.join(MANIFEST_FILE);
    let err = |source| DatasetError::Write {
        path: path.clone(),
        source,
    };
    let mut text =
        serde_json::to_string_pretty(manifest).map_err(|e| err(std::io::Error::other(e)))?;
    text.push('\n');
    let mut tmp = tempfile::NamedTempFile::new_in(dir).map_err(err)?;
    tmp.write_all(text.as_bytes()).map_err(err)?;
    tmp.as_file().sync_all().map_err(err)?;
    tmp.persist(&path).map_err(|e| err(e.error))?;
    Ok(())
}

/// A path relative to the dataset folder, with `/` separators whatever the platform.
pub fn relative(root: &Path, path: &Path) -> PathBuf {
    let rel = path.strip_prefix(root).unwrap_or(path);
    let parts: Vec<String> = rel
        .components()
        .filter_map(|c| match c {
            Component::Normal(s) => Some(s.to_string_lossy().into_owned()),
            _ => None,
        })
        .collect();
    PathBuf::from(parts.join("/"))
}

fn is_inside(p: &Path) -> bool {
    !p.as_os_str().is_empty()
        && p.components()
            .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
}

fn parse_error(path: &Path, e: &serde_json::Error) -> DatasetError {
    DatasetError::Parse {
        path: path.to_path_buf(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    }
}

/// Find the dataset folder of the paths given to `surgemark open` (or any command): a given folder with `manifest.json`, or
/// the nearest ancestor of a given file or folder that has one.
pub fn find_dataset(paths: &[PathBuf]) -> Option<PathBuf> {
    for p in paths {
        let start: &Path = if p.is_dir() {
            p
        } else {
            p.parent().unwrap_or(p)
        };
        let mut cur = Some(start);
        while let Some(dir) = cur {
            if dir.join("manifest.json").is_file() {
                return Some(dir.to_path_buf());
            }
            cur = dir.parent();
        }
    }
    None
}

/// One session of a loaded dataset: its manifest entry's facts, the recording (its groups resolved by the
/// dataset's channel map) and its ground-truth annotation.
#[derive(Debug, Clone)]
pub struct DatasetItem {
    pub id: String,
    pub surgeon: Option<String>,
    pub split: Option<Split>,
    pub task: String,
    pub session: Arc<Session>,
    pub truth: Option<Annotation>,
    /// The recording's path (empty for JIGSAWS text trials).
    pub path: PathBuf,
}

/// The sessions of a dataset and what could not be read without stopping.
#[derive(Debug, Default)]
pub struct LoadedDataset {
    pub items: Vec<DatasetItem>,
    /// Skipped trials and other findings, one line each.
    pub notes: Vec<String>,
}

/// Errors of [`load_dataset`]; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum LoadDatasetError {
    #[error("{path}: {message}")]
    Load { path: PathBuf, message: String },
    #[error("no sessions found in {0}")]
    NoSessions(PathBuf),
    #[error("cancelled")]
    Cancelled,
}

/// Load a dataset folder (with `manifest.json`) or a JIGSAWS task folder (with `kinematics/`), optionally one
/// task only. Each recording's groups come from the dataset's channel map (the built-in names without one).
/// `on_item(i, n)` after each session; `Break` cancels.
pub fn load_dataset(
    path: &Path,
    task: Option<&str>,
    on_item: &mut dyn FnMut(usize, usize) -> ControlFlow<()>,
) -> Result<LoadedDataset, LoadDatasetError> {
    let mut out = LoadedDataset::default();
    if path.join("kinematics").is_dir() {
        let load =
            crate::session::jigsaws::load_task(path, None).map_err(|e| LoadDatasetError::Load {
                path: path.to_path_buf(),
                message: format!("loading the JIGSAWS task folder: {e}"),
            })?;
        for s in &load.skipped {
            out.notes.push(format!("skipped {}: {}", s.trial, s.reason));
        }
        let n = load.trials.len();
        for (k, t) in load.trials.into_iter().enumerate() {
            let task_id = t.parsed.task_id();
            if task.is_some_and(|x| x != task_id) {
                continue;
            }
            let mut session = t.session;
            if session.groups.is_empty() {
                session.groups = crate::session::groups::find_groups(&session.streams);
            }
            if !non_finite_check(&session, &t.name, &mut out.notes) {
                continue;
            }
            out.items.push(DatasetItem {
                id: t.name.clone(),
                surgeon: Some(t.parsed.user.clone()),
                split: None,
                task: task_id,
                path: session.meta.source.clone(),
                session: Arc::new(session),
                truth: t.annotation,
            });
            if on_item(k + 1, n).is_break() {
                return Err(LoadDatasetError::Cancelled);
            }
        }
    } else {
        let ds = Dataset::load(path).map_err(|e| LoadDatasetError::Load {
            path: path.to_path_buf(),
            message: format!("loading the dataset: {e}"),
        })?;
        let map = ds.channel_map().map_err(|e| LoadDatasetError::Load {
            path: path.to_path_buf(),
            message: format!("loading the dataset's channel map: {e}"),
        })?;
        let entries: Vec<_> = ds.select(task, None).collect();
        let n = entries.len();
        for (k, e) in entries.into_iter().enumerate() {
            let sp = ds.session_path(e);
            let mut session =
                crate::session::load_session(&sp).map_err(|err| LoadDatasetError::Load {
                    path: sp.clone(),
                    message: err.to_string(),
                })?;
            if ds.manifest.channel_map.is_some() || session.groups.is_empty() {
                session.groups = find_groups_with(&session.streams, &map);
            }
            // The manifest's skill level and simulated flag where the recording has none.
            if session.meta.skill.is_none() {
                session.meta.skill = e.skill;
            }
            session.meta.simulated |= e.simulated || ds.manifest.simulated;
            if !non_finite_check(&session, &e.id, &mut out.notes) {
                continue;
            }
            let truth = match ds.ground_truth_path(e) {
                Some(p) => Some(
                    crate::annotate::store::load(&p, &Default::default())
                        .map_err(|err| LoadDatasetError::Load {
                            path: p.clone(),
                            message: err.to_string(),
                        })?
                        .annotation,
                ),
                None => None,
            };
            out.items.push(DatasetItem {
                id: e.id.clone(),
                surgeon: e.surgeon.clone(),
                split: e.split,
                task: e.task.clone(),
                session: Arc::new(session),
                truth,
                path: sp,
            });
            if on_item(k + 1, n).is_break() {
                return Err(LoadDatasetError::Cancelled);
            }
        }
    }
    if out.items.is_empty() {
        return Err(LoadDatasetError::NoSessions(path.to_path_buf()));
    }
    Ok(out)
}

/// Non-finite samples (NaN, ±∞) in the channels of the session's recognised groups (the arms' poses,
/// velocities, jaws, forces: what the models read). A documented fallback, not an error: the models
/// interpolate such samples between their neighbours (`pipeline::features::extract`), and one note per
/// session says how many there were and where the first was. A channel without any finite sample
/// cannot be filled: the trial is skipped with a note naming the channel, and the others train.
/// Returns whether the trial is kept.
pub fn non_finite_check(session: &Session, id: &str, notes: &mut Vec<String>) -> bool {
    let mut count = 0usize;
    let mut channels = 0usize;
    let mut first: Option<(String, usize)> = None;
    let mut seen = std::collections::HashSet::new();
    for g in &session.groups {
        for &r in &g.channels {
            if !seen.insert((r.stream, r.channel)) {
                continue;
            }
            let (stream, ch) = session.channel(r);
            let bad: Vec<usize> = (0..ch.values.len())
                .filter(|&i| !ch.values[i].is_finite())
                .collect();
            if bad.is_empty() {
                continue;
            }
            if bad.len() == ch.values.len() {
                notes.push(format!(
                    "skipped {id}: {} has no finite sample (every one of its {} values is NaN or infinite)",
                    stream.full_name(ch),
                    ch.values.len()
                ));
                return false;
            }
            count += bad.len();
            channels += 1;
            if first.is_none() {
                first = Some((stream.full_name(ch), bad[0]));
            }
        }
    }
    if let Some((name, at)) = first {
        notes.push(format!(
            "{id}: {count} non-finite sample{} (NaN or infinite) in {channels} channel{}, the first in {name} at sample {at}; the models interpolate them between the neighbouring samples",
            if count == 1 { "" } else { "s" },
            if channels == 1 { "" } else { "s" },
        ));
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(id: &str, file: &str) -> Entry {
        Entry {
            id: id.into(),
            file: file.into(),
            annotations: vec![],
            task: "suturing".into(),
            surgeon: Some("E1".into()),
            skill: Some(Skill::Expert),
            split: Some(Split::Train),
            simulated: true,
            scores: BTreeMap::new(),
            metadata: BTreeMap::new(),
        }
    }

    #[test]
    fn round_trip_and_checks() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.mcap"), b"x").unwrap();
        let mut m = Manifest::new(true, None);
        m.sessions.push(entry("a", "a.mcap"));
        write_manifest(dir.path(), &m).unwrap();
        let ds = Dataset::load(dir.path()).unwrap();
        assert_eq!(ds.manifest, m);
        assert_eq!(ds.select(Some("suturing"), Some(Split::Train)).count(), 1);
        assert_eq!(ds.select(None, Some(Split::Evaluation)).count(), 0);
        assert_eq!(ds.tasks(), vec!["suturing"]);

        m.sessions.push(entry("b", "missing.mcap"));
        write_manifest(dir.path(), &m).unwrap();
        let e = Dataset::load(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("session 1 (\"b\")")
                && e.contains("missing.mcap")
                && e.contains("does not exist"),
            "{e}"
        );

        m.sessions[1] = entry("a", "a.mcap");
        write_manifest(dir.path(), &m).unwrap();
        let e = Dataset::load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("twice"), "{e}");

        m.sessions[1] = entry("c", "../a.mcap");
        write_manifest(dir.path(), &m).unwrap();
        let e = Dataset::load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("stay inside"), "{e}");
    }

    #[test]
    fn bad_manifests_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(MANIFEST_FILE);
        std::fs::write(
            &p,
            "{\"format\": \"surgemark-dataset\", \"version\": 1,\n \"simulated\": tru }",
        )
        .unwrap();
        let e = Dataset::load(dir.path()).unwrap_err().to_string();
        assert!(e.contains("manifest.json:2:"), "{e}");
        std::fs::write(&p, r#"{"format": "other", "version": 1}"#).unwrap();
        assert!(
            Dataset::load(dir.path())
                .unwrap_err()
                .to_string()
                .contains("\"other\"")
        );
        std::fs::write(
            &p,
            r#"{"format": "surgemark-dataset", "version": 9, "simulated": false, "sessions": []}"#,
        )
        .unwrap();
        assert!(
            Dataset::load(dir.path())
                .unwrap_err()
                .to_string()
                .contains("version 9")
        );
        let e = Dataset::load(&dir.path().join("nope"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope") && e.contains("manifest.json"), "{e}");
    }

    #[test]
    fn relative_paths_use_forward_slashes() {
        let r = relative(
            Path::new("/data/set"),
            Path::new("/data/set/suturing/a.mcap"),
        );
        assert_eq!(r, PathBuf::from("suturing/a.mcap"));
    }
}
