//! Making and checking a dataset from a folder of recordings: `surgemark dataset init` and `dataset check`.
//!
//! - [`find_recordings`]: the `.mcap` and `.bag` files under a folder (hidden folders skipped, 8 levels deep).
//! - [`read_meta`]: a metadata CSV with a header. One column names the session — the first of `session`,
//!   `trial`, `id`, `file`, `stem` (any case) — by its id, the recording's file stem (a value with an extension,
//!   `Suturing_B001.bag`, is taken by its stem). `task`, `surgeon` (or `user`), `skill` (or `skill_level`,
//!   `level`: expert / intermediate / novice or E / I / N) and `grs` (or `grs_total`) are read by name; any other
//!   column is kept as the entry's `metadata`. Two rows for one session or an unknown skill name are errors
//!   naming the file and line.
//! - [`plan`]: the manifest for the recordings, each paired with its annotation files
//!   (`<stem>.<annotator>.annotation.json` beside it), and the rows without a recording and recordings without a
//!   row. The id is the file stem; two recordings with one stem are an error naming both.
//! - [`check`]: every problem of an existing manifest, each naming the manifest and the line of the session.

use super::channel_map::{ChannelMap, MapError, MapErrors};
use super::dataset::{Entry, MANIFEST_FILE, Manifest, relative};
use super::load::is_recording;
use crate::annotate::store;
use crate::session::Skill;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// A problem that stops `dataset init`.
#[derive(Debug, thiserror::Error)]
pub enum InitError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{dir}: no recordings (.mcap or .bag files) in this folder or below; record or convert them there first"
    )]
    NoRecordings { dir: PathBuf },
    #[error("{path}:{line}: {message}")]
    Csv {
        path: PathBuf,
        line: u64,
        message: String,
    },
    #[error("two recordings have the id {id:?}: {a} and {b}; rename one (the id is the file stem)")]
    DuplicateId { id: String, a: PathBuf, b: PathBuf },
    #[error(transparent)]
    ChannelMap(#[from] MapErrors),
    #[error("{path}: {message}")]
    Recording { path: PathBuf, message: String },
}

/// The columns that name the session, in order of preference.
pub const SESSION_COLUMNS: &[&str] = &["session", "trial", "id", "file", "stem"];

/// One row of the metadata CSV.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MetaRow {
    /// 1-based line in the file.
    pub line: u64,
    pub session: String,
    pub task: Option<String>,
    pub surgeon: Option<String>,
    pub skill: Option<Skill>,
    pub scores: BTreeMap<String, f64>,
    pub metadata: BTreeMap<String, String>,
}

/// A metadata CSV read and checked.
#[derive(Debug, Clone, PartialEq)]
pub struct MetaTable {
    pub path: PathBuf,
    /// The column naming the session, as written in the header.
    pub session_column: String,
    pub rows: Vec<MetaRow>,
}

/// The recordings under `dir`, sorted.
pub fn find_recordings(dir: &Path) -> Result<Vec<PathBuf>, InitError> {
    fn walk(dir: &Path, depth: usize, out: &mut Vec<PathBuf>) -> Result<(), InitError> {
        let rd = std::fs::read_dir(dir).map_err(|source| InitError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        for e in rd.flatten() {
            let p = e.path();
            if e.file_name().to_string_lossy().starts_with('.') {
                continue;
            }
            if p.is_dir() {
                if depth < 8 {
                    walk(&p, depth + 1, out)?;
                }
            } else if is_recording(&p) {
                out.push(p);
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(dir, 0, &mut out)?;
    out.sort();
    if out.is_empty() {
        return Err(InitError::NoRecordings {
            dir: dir.to_path_buf(),
        });
    }
    Ok(out)
}

/// The annotation files beside `recording` (`<stem>.<annotator>.annotation.json`), sorted.
pub fn annotations_beside(recording: &Path) -> Vec<PathBuf> {
    let dir = recording.parent().unwrap_or(Path::new("."));
    let prefix = format!("{}.", store::session_id(recording));
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .map(|e| e.path())
                .filter(|p| {
                    p.file_name().is_some_and(|n| {
                        let n = n.to_string_lossy();
                        n.strip_prefix(&prefix)
                            .and_then(|r| r.strip_suffix(store::SUFFIX))
                            .is_some_and(|annotator| {
                                !annotator.is_empty() && !annotator.contains('.')
                            })
                    })
                })
                .collect()
        })
        .unwrap_or_default();
    out.sort();
    out
}

/// The session a CSV value names: its stem when it has a recording's extension.
fn session_of_value(v: &str) -> String {
    let v = v.trim();
    let p = Path::new(v);
    let named = p.file_name().map(|n| n.to_string_lossy().into_owned());
    if is_recording(p) {
        return p
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
    }
    named.unwrap_or_else(|| v.to_string())
}

/// Read a metadata CSV (see the module docs).
pub fn read_meta(path: &Path) -> Result<MetaTable, InitError> {
    let csv_err = |line: u64, message: String| InitError::Csv {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut rdr = csv::ReaderBuilder::new()
        .flexible(false)
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| match e.into_kind() {
            csv::ErrorKind::Io(source) => InitError::Io {
                path: path.to_path_buf(),
                source,
            },
            other => csv_err(1, format!("{other:?}")),
        })?;
    let headers: Vec<String> = rdr
        .headers()
        .map_err(|e| csv_err(1, format!("the header cannot be read: {e}")))?
        .iter()
        .map(str::to_string)
        .collect();
    let lower: Vec<String> = headers.iter().map(|h| h.to_ascii_lowercase()).collect();
    let Some(sc) = SESSION_COLUMNS
        .iter()
        .find_map(|c| lower.iter().position(|h| h == c))
    else {
        return Err(csv_err(
            1,
            format!(
                "no column names the session: the header ({}) needs one of {}",
                headers.join(", "),
                SESSION_COLUMNS.join(", ")
            ),
        ));
    };
    let col = |names: &[&str]| {
        names
            .iter()
            .find_map(|n| lower.iter().position(|h| h == n))
            .filter(|&i| i != sc)
    };
    let task = col(&["task"]);
    let surgeon = col(&["surgeon", "user", "surgeon_id"]);
    let skill = col(&["skill", "skill_level", "level"]);
    let grs = col(&["grs", "grs_total"]);
    let known: Vec<usize> = [Some(sc), task, surgeon, skill, grs]
        .into_iter()
        .flatten()
        .collect();
    let mut rows: Vec<MetaRow> = Vec::new();
    let mut seen: HashMap<String, u64> = HashMap::new();
    for rec in rdr.records() {
        let rec = rec.map_err(|e| {
            let line = e.position().map_or(0, |p| p.line());
            csv_err(line, e.to_string())
        })?;
        let line = rec.position().map_or(0, |p| p.line());
        let get = |i: Option<usize>| {
            i.and_then(|i| rec.get(i))
                .filter(|v| !v.is_empty())
                .map(str::to_string)
        };
        let Some(raw) = get(Some(sc)) else {
            return Err(csv_err(
                line,
                format!("the `{}` column is empty", headers[sc]),
            ));
        };
        let session = session_of_value(&raw);
        if let Some(first) = seen.insert(session.clone(), line) {
            return Err(csv_err(
                line,
                format!(
                    "a second row for session {session:?} (the first is line {first}); keep one row per session"
                ),
            ));
        }
        let skill_value = match get(skill) {
            Some(v) => Some(Skill::parse(&v).ok_or_else(|| {
                csv_err(
                    line,
                    format!("unknown skill level {v:?} (expected expert, intermediate or novice, or E, I, N)"),
                )
            })?),
            None => None,
        };
        let mut scores = BTreeMap::new();
        if let Some(v) = get(grs) {
            let x: f64 = v.parse().map_err(|_| {
                csv_err(
                    line,
                    format!(
                        "the GRS {v:?} in column `{}` is not a number",
                        headers[grs.unwrap_or(0)]
                    ),
                )
            })?;
            scores.insert("grs_total".to_string(), x);
        }
        let metadata = headers
            .iter()
            .enumerate()
            .filter(|(i, _)| !known.contains(i))
            .filter_map(|(i, h)| Some((h.clone(), rec.get(i)?.to_string())))
            .filter(|(_, v)| !v.is_empty())
            .collect();
        rows.push(MetaRow {
            line,
            session,
            task: get(task),
            surgeon: get(surgeon),
            skill: skill_value,
            scores,
            metadata,
        });
    }
    Ok(MetaTable {
        path: path.to_path_buf(),
        session_column: headers[sc].clone(),
        rows,
    })
}

/// What `dataset init` will write and report.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub manifest: Manifest,
    /// Rows of the CSV whose session has no recording: (line, session).
    pub rows_without_recording: Vec<(u64, String)>,
    /// Recordings (relative paths) that no CSV row names (empty without a CSV).
    pub recordings_without_row: Vec<PathBuf>,
}

/// The manifest for `recordings` under `dir` (see the module docs). `task` is the task of sessions whose row
/// names none (or without a CSV); without either, the task is the recording's folder name relative to `dir`
/// (`suturing/a.bag` → `suturing`), else `unknown`.
pub fn plan(
    dir: &Path,
    recordings: &[PathBuf],
    meta: Option<&MetaTable>,
    task: Option<&str>,
) -> Result<Plan, InitError> {
    let mut by_id: BTreeMap<String, &PathBuf> = BTreeMap::new();
    for r in recordings {
        let id = store::session_id(r);
        if let Some(a) = by_id.insert(id.clone(), r) {
            return Err(InitError::DuplicateId {
                id,
                a: a.clone(),
                b: r.clone(),
            });
        }
    }
    let rows: HashMap<&str, &MetaRow> = meta
        .map(|m| m.rows.iter().map(|r| (r.session.as_str(), r)).collect())
        .unwrap_or_default();
    let mut manifest = Manifest::new(false, None);
    manifest.generator = Some(super::dataset::Generator {
        name: "surgemark dataset init".to_string(),
        simulator_version: None,
        seed: None,
        protocol: None,
        source: meta.map(|m| m.path.display().to_string()),
    });
    let mut without_row = Vec::new();
    for (id, path) in &by_id {
        let row = rows.get(id.as_str());
        let rel = relative(dir, path);
        if meta.is_some() && row.is_none() {
            without_row.push(rel.clone());
        }
        let folder_task = rel
            .parent()
            .and_then(|p| p.file_name())
            .map(|f| f.to_string_lossy().into_owned());
        let task = row
            .and_then(|r| r.task.clone())
            .or_else(|| task.map(str::to_string))
            .or(folder_task)
            .unwrap_or_else(|| "unknown".to_string());
        manifest.sessions.push(Entry {
            id: id.clone(),
            file: rel,
            annotations: annotations_beside(path)
                .iter()
                .map(|a| relative(dir, a))
                .collect(),
            task,
            surgeon: row.and_then(|r| r.surgeon.clone()),
            skill: row.and_then(|r| r.skill),
            split: None,
            simulated: false,
            scores: row.map(|r| r.scores.clone()).unwrap_or_default(),
            metadata: row.map(|r| r.metadata.clone()).unwrap_or_default(),
        });
    }
    let rows_without_recording = meta
        .map(|m| {
            m.rows
                .iter()
                .filter(|r| !by_id.contains_key(&r.session))
                .map(|r| (r.line, r.session.clone()))
                .collect()
        })
        .unwrap_or_default();
    Ok(Plan {
        manifest,
        rows_without_recording,
        recordings_without_row: without_row,
    })
}

/// `dataset init DIR` without a CSV, a task or a channel map, as the TUI's `create_dataset` runs it: the
/// recordings under `dir` paired with the annotation files beside them, written atomically to
/// `dir/manifest.json` (refused when one exists), and the dataset loaded back, with one line per ELAN or
/// Label Studio file imported on the way (`annotation_import::import_beside`).
pub fn init_folder(dir: &Path) -> Result<(super::dataset::Dataset, Vec<String>), String> {
    let path = dir.join(MANIFEST_FILE);
    if path.exists() {
        return Err(format!("{} exists already", path.display()));
    }
    let recordings = find_recordings(dir).map_err(|e| e.to_string())?;
    // ELAN and Label Studio files beside the recordings become annotations first, as `dataset init`
    // imports them, so that the manifest pairs them.
    let imported =
        super::annotation_import::import_beside(dir, &recordings).map_err(|e| format!("{e:#}"))?;
    let p = plan(dir, &recordings, None, None).map_err(|e| e.to_string())?;
    super::dataset::write_manifest(dir, &p.manifest).map_err(|e| e.to_string())?;
    let ds = super::dataset::Dataset::load(dir).map_err(|e| e.to_string())?;
    Ok((ds, imported))
}

/// Check a channel map against the recordings of a folder (each loaded): every topic it names is in some
/// recording, with its fields. The error lists every problem with its line in the map file.
pub fn check_channel_map(map: &ChannelMap, recordings: &[PathBuf]) -> Result<(), InitError> {
    let mut loaded = Vec::with_capacity(recordings.len());
    for r in recordings {
        let s = super::load_session(r).map_err(|e| InitError::Recording {
            path: r.clone(),
            message: e.to_string(),
        })?;
        loaded.push((r.display().to_string(), s.streams));
    }
    let views: Vec<(String, &[super::Stream])> = loaded
        .iter()
        .map(|(n, s)| (n.clone(), s.as_slice()))
        .collect();
    let problems = map.check_topics(&views);
    if problems.is_empty() {
        Ok(())
    } else {
        Err(InitError::ChannelMap(MapErrors(problems)))
    }
}

/// The summary table `dataset init` prints: one line per session.
pub fn summary_table(m: &Manifest) -> String {
    let head = ["id", "task", "surgeon", "skill", "annotations", "file"];
    let rows: Vec<[String; 6]> = m
        .sessions
        .iter()
        .map(|e| {
            [
                e.id.clone(),
                e.task.clone(),
                e.surgeon.clone().unwrap_or_else(|| "-".into()),
                e.skill.map_or("-".into(), |s| s.name().to_string()),
                e.annotations.len().to_string(),
                e.file.display().to_string(),
            ]
        })
        .collect();
    let mut w = head.map(str::len);
    for r in &rows {
        for (i, c) in r.iter().enumerate() {
            w[i] = w[i].max(c.chars().count());
        }
    }
    let line = |cells: &[String]| -> String {
        let mut s = String::new();
        for (i, c) in cells.iter().enumerate() {
            if i + 1 == cells.len() {
                s.push_str(c);
            } else {
                s.push_str(&format!("{c:<width$}  ", width = w[i]));
            }
        }
        s.trim_end().to_string() + "\n"
    };
    let mut out = line(&head.map(str::to_string));
    for r in &rows {
        out.push_str(&line(r));
    }
    out
}

/// One problem of a manifest: the file, the 1-based line (0 when the whole file), what is wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Finding {
    pub file: PathBuf,
    pub line: usize,
    pub message: String,
}

impl std::fmt::Display for Finding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}: {}", self.file.display(), self.line, self.message)
    }
}

/// Line (1-based) of the `"id"` key of each session object, in order: the i-th `"id":` after `"sessions"`.
fn id_lines(text: &str) -> Vec<usize> {
    let Some(start) = text.find("\"sessions\"") else {
        return Vec::new();
    };
    let mut out = Vec::new();
    let mut from = start;
    while let Some(k) = text[from..].find("\"id\"") {
        let at = from + k;
        let rest = text[at + 4..].trim_start();
        if rest.starts_with(':') {
            out.push(text[..at].matches('\n').count() + 1);
        }
        from = at + 4;
    }
    out
}

/// Every problem of the manifest in `dir` (or the manifest file given): an unreadable or malformed file,
/// missing recordings and annotation files, paths outside the folder, duplicate ids, unknown skill names,
/// sessions without annotations. Empty when the manifest is fine.
pub fn check(dir: &Path) -> Vec<Finding> {
    let (root, path) = if dir.is_file() {
        (
            dir.parent().unwrap_or(Path::new(".")).to_path_buf(),
            dir.to_path_buf(),
        )
    } else {
        (dir.to_path_buf(), dir.join(MANIFEST_FILE))
    };
    let finding = |line: usize, message: String| Finding {
        file: path.clone(),
        line,
        message,
    };
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) => {
            return vec![finding(
                0,
                format!(
                    "cannot read the manifest ({e}); `surgemark dataset init {}` writes one",
                    root.display()
                ),
            )];
        }
    };
    let value: serde_json::Value = match serde_json::from_str(&text) {
        Ok(v) => v,
        Err(e) => return vec![finding(e.line(), format!("not valid JSON: {e}"))],
    };
    let mut out = Vec::new();
    if value.get("format").and_then(|v| v.as_str()) != Some(super::dataset::MANIFEST_FORMAT) {
        out.push(finding(
            1,
            format!("`format` must be {:?}", super::dataset::MANIFEST_FORMAT),
        ));
    }
    let Some(sessions) = value.get("sessions").and_then(|v| v.as_array()) else {
        out.push(finding(1, "no `sessions` array".to_string()));
        return out;
    };
    let lines = id_lines(&text);
    out.extend(check_manifest_channel_map(&root, &value, sessions));
    let mut ids: HashMap<String, usize> = HashMap::new();
    for (i, e) in sessions.iter().enumerate() {
        let line = lines.get(i).copied().unwrap_or(0);
        let id = e.get("id").and_then(|v| v.as_str()).unwrap_or("");
        let name = if id.is_empty() {
            format!("session {i}")
        } else {
            format!("session {id:?}")
        };
        if id.is_empty() {
            out.push(finding(line, format!("{name} has no `id`")));
        } else if let Some(first) = ids.insert(id.to_string(), line) {
            out.push(finding(
                line,
                format!("{name}: the id appears twice (first at line {first}); ids must be unique"),
            ));
        }
        let mut files: Vec<(&str, String)> = Vec::new();
        match e.get("file").and_then(|v| v.as_str()) {
            Some(f) => files.push(("recording", f.to_string())),
            None => out.push(finding(line, format!("{name} has no `file`"))),
        }
        let annotations: Vec<String> = e
            .get("annotations")
            .and_then(|v| v.as_array())
            .map(|a| {
                a.iter()
                    .filter_map(|x| x.as_str().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default();
        if annotations.is_empty() {
            out.push(finding(
                line,
                format!("{name} has no annotations (annotate it with `surgemark open`, then run `dataset init` again)"),
            ));
        }
        files.extend(annotations.into_iter().map(|a| ("annotation", a)));
        for (what, f) in files {
            let p = Path::new(&f);
            if p.is_absolute()
                || p.components()
                    .any(|c| matches!(c, std::path::Component::ParentDir))
            {
                out.push(finding(
                    line,
                    format!("{name}: {what} path {f} must be relative to the dataset folder and stay inside it"),
                ));
            } else if !root.join(p).is_file() {
                out.push(finding(
                    line,
                    format!(
                        "{name}: {what} file {} does not exist",
                        root.join(p).display()
                    ),
                ));
            }
        }
        if let Some(s) = e.get("skill")
            && !s.is_null()
        {
            let known = s
                .as_str()
                .is_some_and(|k| Skill::ALL.iter().any(|x| x.name() == k));
            if !known {
                out.push(finding(
                    line,
                    format!("{name}: unknown skill {s} (expected \"expert\", \"intermediate\" or \"novice\")"),
                ));
            }
        }
    }
    if out.is_empty()
        && let Err(e) = super::dataset::Dataset::load(&path)
    {
        out.push(finding(0, e.to_string()));
    }
    out
}

/// The findings of a manifest's `channel_map`: the map file's own problems (bad TOML, unknown arm or group, bad
/// field syntax) and topics no recording of the manifest has, each naming the map file and its line.
fn check_manifest_channel_map(
    root: &Path,
    manifest: &serde_json::Value,
    sessions: &[serde_json::Value],
) -> Vec<Finding> {
    let Some(rel) = manifest.get("channel_map").and_then(|v| v.as_str()) else {
        return Vec::new();
    };
    let path = root.join(rel);
    let to_finding = |e: MapError| Finding {
        file: e.file,
        line: e.line.unwrap_or(0),
        message: e.message,
    };
    let map = match ChannelMap::load(&path) {
        Ok(m) => m,
        Err(MapErrors(es)) => return es.into_iter().map(to_finding).collect(),
    };
    let recordings: Vec<PathBuf> = sessions
        .iter()
        .filter_map(|e| e.get("file").and_then(|v| v.as_str()))
        .map(|f| root.join(f))
        .filter(|p| p.is_file())
        .collect();
    match check_channel_map(&map, &recordings) {
        Ok(()) => Vec::new(),
        Err(InitError::ChannelMap(MapErrors(es))) => es.into_iter().map(to_finding).collect(),
        Err(e) => vec![Finding {
            file: path,
            line: 0,
            message: format!("cannot check the channel map against the recordings: {e}"),
        }],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn session_values_are_taken_by_stem() {
        assert_eq!(session_of_value("Suturing_B001.bag"), "Suturing_B001");
        assert_eq!(session_of_value("x/Suturing_B001.mcap"), "Suturing_B001");
        assert_eq!(session_of_value(" Suturing_B001 "), "Suturing_B001");
    }

    #[test]
    fn id_lines_count_from_one() {
        let text = "{\n \"sessions\": [\n  {\"id\": \"a\"},\n  {\n   \"id\" : \"b\"}\n ]\n}";
        assert_eq!(id_lines(text), vec![3, 5]);
    }
}
