//! Label Studio time-series tasks: export of annotations as tasks (with the labelling config) and import of
//! Label Studio's JSON export (the quick export of the Export button, which lists predictions by id; a snapshot,
//! with prediction objects when asked) and of its JSON-MIN export (a record per annotation).
//!
//! The mapping (also in `docs/annotation-format.md`, "Label Studio"):
//!
//! * **Time.** Region `start` / `end` are seconds (a JSON number) from the session's first timestamp (its
//!   *origin*), the units of the task CSV's `time` column: `s = (ns − origin) / 10⁹`, `ns = origin + round(s · 10⁹)`.
//!   An f64 holds every ns below 2⁵³ ns (104 days), so an exported region comes back to the nanosecond.
//! * **Controls ↔ tracks.** A manual track's regions carry `from_name` = the track name; the labelling config has a
//!   `TimeSeriesLabels` control of that name (always `surgemes` and `force_states`). Automatic (read-only) tracks
//!   go into the task's `predictions`, one prediction per track with `model_version` `surgemark:<track name>` and
//!   the `from_name` of its kind (`surgemes`, `force_states`, the track name for a free track). On import
//!   `from_name` `surgemes` / `force_states` give the surgeme and force-state tracks (vocabularies `jigsaws`,
//!   `force_states`), any other a free track; predictions with a `surgemark:` model version come back as the
//!   automatic tracks they were, other predictions are ignored (with a warning).
//!
//! Import refuses, naming file, task, annotation, result and times: malformed JSON (line and column), a document
//! that is not a list of tasks, a task without `data.session_id`, results that are not `timeserieslabels`
//! regions with numeric `start` < `end` and exactly one label, instant (point) regions, overlapping regions of one
//! control, and times outside the session. Labels outside the vocabulary are warnings; result types other than
//! `timeserieslabels` (a `choices` or `textarea` added in Label Studio) are skipped with a warning.

use super::model::{FORCE_TRACK, SURGEME_TRACK, Segment, Track, TrackKind};
use super::vocab::{self, Vocabularies};
use serde_json::{Map, Value, json};
use std::fmt::{self, Write as _};
use std::path::{Path, PathBuf};

/// `name` of the `TimeSeries` object the controls label (`to_name` of every result).
pub const TO_NAME: &str = "ts";
/// Key of the task data holding the CSV's URL (`value="$csv"`).
pub const DATA_CSV: &str = "csv";
/// Keys of the task data surgemark writes and reads back.
pub const DATA_SESSION_ID: &str = "session_id";
pub const DATA_SESSION_HASH: &str = "session_hash";
pub const DATA_ORIGIN_NS: &str = "time_origin_ns";
pub const DATA_ANNOTATOR: &str = "annotator";
/// Key of the task data listing the exported tracks (name, kind, vocabulary, read_only), in order, so that an
/// import gives back their kinds, vocabularies, order and the empty ones.
pub const DATA_TRACKS: &str = "tracks";
/// Name of the time column of the task CSVs (seconds from the session's first timestamp).
pub const TIME_COLUMN: &str = "time";
/// `model_version` prefix of the predictions that hold automatic tracks.
pub const MODEL_PREFIX: &str = "surgemark:";
/// The result type of time-series regions.
pub const RESULT_TYPE: &str = "timeserieslabels";

const NS_PER_S: f64 = 1e9;
/// How far a region may end after the session's end: the end is the last timestamp plus the *median* sample
/// interval, and a recording with jittered timestamps can have annotations that end a few µs beyond it (ELAN's
/// import has the same slack by rounding to the millisecond).
pub const END_SLACK_NS: i64 = 1_000_000;

/// ns on the session clock → seconds from the origin.
pub fn to_seconds(ns: i64, origin_ns: i64) -> f64 {
    (i128::from(ns) - i128::from(origin_ns)) as f64 / NS_PER_S
}

/// Seconds from the origin → ns on the session clock (nearest ns, saturating). `None` for NaN / infinities.
pub fn to_ns(s: f64, origin_ns: i64) -> Option<i64> {
    if !s.is_finite() {
        return None;
    }
    let d = (s * NS_PER_S).round();
    if d.abs() > 9.2e18 {
        return None;
    }
    Some(origin_ns.saturating_add(d as i64))
}

/// The exact decimal seconds of a CSV time: `(ns − origin) / 10⁹` with nine decimals (`1.250000000`).
pub fn csv_seconds(ns: i64, origin_ns: i64) -> String {
    let d = i128::from(ns) - i128::from(origin_ns);
    let sign = if d < 0 { "-" } else { "" };
    let a = d.unsigned_abs();
    format!("{sign}{}.{:09}", a / 1_000_000_000, a % 1_000_000_000)
}

/// The `from_name` (control) of a track's regions: its name for a manual track; for an automatic one the
/// control of its kind (`surgemes`, `force_states`), or its name for a free track.
pub fn control_of(t: &Track) -> String {
    if !t.read_only {
        return t.name.clone();
    }
    match t.kind {
        TrackKind::Surgeme => SURGEME_TRACK.to_string(),
        TrackKind::ForceState => FORCE_TRACK.to_string(),
        TrackKind::Free => t.name.clone(),
    }
}

/// Kind and vocabulary of the track a control's regions make on import.
pub fn kind_of_control(name: &str) -> (TrackKind, &'static str) {
    match name {
        SURGEME_TRACK => (TrackKind::Surgeme, vocab::JIGSAWS),
        FORCE_TRACK => (TrackKind::ForceState, vocab::FORCE_STATES),
        _ => (TrackKind::Free, ""),
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Export

/// What one task needs.
#[derive(Debug, Clone)]
pub struct TaskOptions<'a> {
    pub origin_ns: i64,
    pub session_id: &'a str,
    pub session_hash: &'a str,
    /// The annotator of the annotation exported (empty when there is none).
    pub annotator: &'a str,
    /// The CSV's URL or path as Label Studio will load it.
    pub csv: &'a str,
}

fn result_items(t: &Track, ti: usize, origin_ns: i64, origin: &str) -> Vec<Value> {
    let from = control_of(t);
    t.segments
        .iter()
        .enumerate()
        .map(|(si, s)| {
            json!({
                "id": format!("t{ti}s{si}"),
                "from_name": from,
                "to_name": TO_NAME,
                "type": RESULT_TYPE,
                "origin": origin,
                "value": {
                    "start": to_seconds(s.start_ns, origin_ns),
                    "end": to_seconds(s.end_ns, origin_ns),
                    "instant": false,
                    RESULT_TYPE: [s.label],
                },
            })
        })
        .collect()
}

/// The Label Studio task of a session: `data` (CSV, session id and hash, time origin, annotator), the manual
/// tracks as one annotation and each automatic track as a prediction. `tracks` empty: a task to label.
pub fn to_task(tracks: &[Track], opts: &TaskOptions<'_>) -> Value {
    let mut data = Map::new();
    data.insert(DATA_CSV.into(), json!(opts.csv));
    data.insert(DATA_SESSION_ID.into(), json!(opts.session_id));
    data.insert(DATA_SESSION_HASH.into(), json!(opts.session_hash));
    // As a string: JSON numbers above 2⁵³ lose digits in JavaScript.
    data.insert(DATA_ORIGIN_NS.into(), json!(opts.origin_ns.to_string()));
    if !opts.annotator.is_empty() {
        data.insert(DATA_ANNOTATOR.into(), json!(opts.annotator));
    }
    if !tracks.is_empty() {
        let decl: Vec<Value> = tracks
            .iter()
            .map(|t| {
                json!({
                    "name": t.name,
                    "kind": t.kind,
                    "vocabulary": t.vocabulary,
                    "read_only": t.read_only,
                })
            })
            .collect();
        data.insert(DATA_TRACKS.into(), Value::Array(decl));
    }
    let mut task = Map::new();
    task.insert("data".into(), Value::Object(data));
    let manual: Vec<Value> = tracks
        .iter()
        .enumerate()
        .filter(|(_, t)| !t.read_only)
        .flat_map(|(ti, t)| result_items(t, ti, opts.origin_ns, "manual"))
        .collect();
    if !manual.is_empty() {
        task.insert("annotations".into(), json!([{ "result": manual }]));
    }
    let predictions: Vec<Value> = tracks
        .iter()
        .enumerate()
        .filter(|(_, t)| t.read_only)
        .map(|(ti, t)| {
            json!({
                "model_version": format!("{MODEL_PREFIX}{}", t.name),
                "result": result_items(t, ti, opts.origin_ns, "prediction"),
            })
        })
        .collect();
    if !predictions.is_empty() {
        task.insert("predictions".into(), Value::Array(predictions));
    }
    Value::Object(task)
}

/// A channel of the `TimeSeries` object: the CSV column, its unit when known and the d3 number format of its
/// axis ticks (`displayFormat`; empty: Label Studio's default `.1f`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigChannel {
    pub column: String,
    pub units: Option<String>,
    pub display_format: String,
}

/// The d3 number format of a channel's axis whose values lie in `[min, max]`: enough decimals to tell apart
/// ticks a tenth of the range apart (Label Studio draws about ten ticks per channel; its default `.1f` prints
/// every tick of a channel in m/s, ranging over a few cm/s, as `0.0`). `,.1f` for an empty or constant-zero
/// channel.
pub fn display_format(min: f64, max: f64) -> String {
    let span = if max > min {
        max - min
    } else {
        max.abs().max(min.abs())
    };
    if !span.is_finite() || span <= 0.0 {
        return ",.1f".to_string();
    }
    // Decimals of a tick step of span / 10: 0.004 → 3, 0.4 → 1, 40 → 0.
    let decimals = (-(span / 10.0).log10().floor()).clamp(0.0, 9.0) as usize;
    format!(",.{decimals}f")
}

/// Distinct colours for labels and channels (Label Studio's `background` / `strokeColor`).
const PALETTE: [&str; 10] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf",
];

/// Escape text for an XML attribute (control characters dropped: XML 1.0 cannot hold them).
pub fn xml_attr(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            c if c.is_control() => {}
            c => o.push(c),
        }
    }
    o
}

/// The labelling config: a `TimeSeries` named `ts` over `$csv` (time column `time`, seconds) with a `Channel` per
/// column, and a `TimeSeriesLabels` control per entry of `controls` (name, labels with their display names):
/// `surgemes` and `force_states` first.
pub fn config_xml(
    channels: &[ConfigChannel],
    controls: &[(String, Vec<(String, String)>)],
) -> String {
    let mut x = String::from("<View>\n  <Header value=\"$session_id\"/>\n");
    for (name, labels) in controls {
        let _ = writeln!(
            x,
            "  <TimeSeriesLabels name=\"{}\" toName=\"{TO_NAME}\">",
            xml_attr(name)
        );
        for (i, (label, display)) in labels.iter().enumerate() {
            let _ = writeln!(
                x,
                "    <Label value=\"{}\" hint=\"{}\" background=\"{}\"/>",
                xml_attr(label),
                xml_attr(display),
                PALETTE[i % PALETTE.len()]
            );
        }
        x.push_str("  </TimeSeriesLabels>\n");
    }
    let _ = writeln!(
        x,
        "  <TimeSeries name=\"{TO_NAME}\" valueType=\"url\" value=\"${DATA_CSV}\" sep=\",\" \
         timeColumn=\"{TIME_COLUMN}\" timeDisplayFormat=\",.3f\" overviewChannels=\"{}\">",
        channels
            .first()
            .map_or(String::new(), |c| xml_attr(&c.column))
    );
    for (i, c) in channels.iter().enumerate() {
        let _ = write!(
            x,
            "    <Channel column=\"{}\" legend=\"{}\" strokeColor=\"{}\"",
            xml_attr(&c.column),
            xml_attr(&c.column),
            PALETTE[i % PALETTE.len()]
        );
        if let Some(u) = &c.units {
            let _ = write!(x, " units=\"{}\"", xml_attr(u));
        }
        if !c.display_format.is_empty() {
            let _ = write!(x, " displayFormat=\"{}\"", xml_attr(&c.display_format));
        }
        x.push_str("/>\n");
    }
    x.push_str("  </TimeSeries>\n</View>\n");
    x
}

/// The controls of the config for `tracks` (of all tasks): `surgemes` (the `jigsaws` labels), `force_states`,
/// then every other control the tracks use, in order of first use, each with its vocabulary's labels (when it
/// has one) and every label the tracks use that the vocabulary lacks; controls that would have no label are left
/// out.
pub fn controls_for<'a>(
    tracks: impl IntoIterator<Item = &'a Track>,
    vocabularies: &Vocabularies,
) -> Vec<(String, Vec<(String, String)>)> {
    let mut out: Vec<(String, Vec<(String, String)>)> = Vec::new();
    let from_vocab = |name: &str| -> Vec<(String, String)> {
        vocabularies
            .vocabulary(name)
            .map(|v| {
                v.labels
                    .iter()
                    .map(|l| (l.name.clone(), l.display.clone()))
                    .collect()
            })
            .unwrap_or_default()
    };
    out.push((SURGEME_TRACK.into(), from_vocab(vocab::JIGSAWS)));
    out.push((FORCE_TRACK.into(), from_vocab(vocab::FORCE_STATES)));
    for t in tracks {
        let c = control_of(t);
        let i = match out.iter().position(|(n, _)| *n == c) {
            Some(i) => i,
            None => {
                out.push((c, from_vocab(&t.vocabulary)));
                out.len() - 1
            }
        };
        for s in &t.segments {
            if !out[i].1.iter().any(|(l, _)| *l == s.label) {
                out[i].1.push((s.label.clone(), s.label.clone()));
            }
        }
    }
    // A control without labels cannot label anything (Label Studio refuses it); its track still comes back on
    // import through `data.tracks`.
    out.retain(|(n, l)| !l.is_empty() || n == SURGEME_TRACK || n == FORCE_TRACK);
    out
}

// ---------------------------------------------------------------------------------------------------------------
// Import

/// Errors of reading a Label Studio export. Each names the file and the place (line and column, or task,
/// annotation and result).
#[derive(Debug, thiserror::Error)]
pub enum LsError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{path}:{line}:{column}: not valid JSON: {message} (import reads Label Studio's JSON or JSON-MIN export, \
         not its CSV, TSV or other formats)"
    )]
    Json {
        path: PathBuf,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{path}: {place}: {message}")]
    Invalid {
        path: PathBuf,
        place: String,
        message: String,
    },
    #[error(
        "{path}: {first} overlaps {second} (regions of one control must not overlap; fix one of them in Label \
         Studio)"
    )]
    Overlap {
        path: PathBuf,
        first: Box<Region>,
        second: Box<Region>,
    },
    #[error(
        "{path}: {region} lies outside the session, which runs from 0 s to {session_s} s (0 = the session's \
         first timestamp); the task belongs to another recording or its times are shifted"
    )]
    OutsideSession {
        path: PathBuf,
        region: Box<Region>,
        /// The session's end in seconds from its start (at least 3 decimals, up to 9).
        session_s: String,
    },
}

/// A region of a result, as errors and warnings name it.
#[derive(Debug, Clone, PartialEq)]
pub struct Region {
    /// Where it is: `task 1 (id 7, session S), annotation 1 (id 3), result 2 (id "abc")`.
    pub place: String,
    pub control: String,
    pub label: String,
    pub start_s: f64,
    pub end_s: f64,
}

impl fmt::Display for Region {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: {:?} region {:?} [{} s, {} s)",
            self.place, self.control, self.label, self.start_s, self.end_s
        )
    }
}

/// Non-fatal findings of an import, already formatted with file and place.
pub type LsWarning = String;

/// One result list to turn into tracks: the chosen annotation of a task or one of its predictions.
#[derive(Debug, Clone)]
pub struct ResultSet {
    /// `task 1 (id 7, session S), annotation 1 (id 3)`.
    pub place: String,
    /// `Some(track name)` for a surgemark prediction (an automatic track); `None` for the annotation.
    pub auto_track: Option<String>,
    pub results: Vec<Value>,
}

/// Which of Label Studio's JSON exports a file is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExportFormat {
    /// `JSON`: a list of tasks with `data`, `annotations` and `predictions` (the quick export of the Export
    /// button lists predictions by id, a snapshot as objects when asked to).
    Json,
    /// `JSON_MIN`: a record per annotation with the data keys and each control's regions at the top level; no
    /// predictions, no cancelled annotations.
    JsonMin,
}

/// A task of the export, before its session is known.
#[derive(Debug, Clone)]
pub struct Task {
    /// 1-based position in the file.
    pub index: usize,
    /// Label Studio's task id, when present.
    pub id: Option<i64>,
    pub session_id: String,
    pub session_hash: Option<String>,
    /// The tracks the export declared in `data.tracks` (without segments), in order.
    pub declared: Vec<Track>,
    /// The annotation imported (`None`: the task has no annotation that was not cancelled).
    pub annotation: Option<ResultSet>,
    pub predictions: Vec<ResultSet>,
    /// Predictions the export lists by id only (the quick export); they are not imported.
    pub prediction_ids: Vec<i64>,
    pub format: ExportFormat,
    pub warnings: Vec<LsWarning>,
}

impl Task {
    /// `task 1 (id 7, session S)`.
    pub fn place(&self) -> String {
        task_place(self.index, self.id, Some(&self.session_id))
    }
}

fn task_place(index: usize, id: Option<i64>, session: Option<&str>) -> String {
    let mut s = format!("task {index}");
    match (id, session) {
        (Some(id), Some(sid)) => {
            let _ = write!(s, " (id {id}, session {sid})");
        }
        (Some(id), None) => {
            let _ = write!(s, " (id {id})");
        }
        (None, Some(sid)) => {
            let _ = write!(s, " (session {sid})");
        }
        (None, None) => {}
    }
    s
}

fn describe(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "a list",
        Value::Object(_) => "an object",
    }
}

/// Keys of a JSON-MIN record that describe its annotation, not the task's data.
const MIN_ANNOTATION_KEYS: [&str; 6] = [
    "annotation_id",
    "annotator",
    "created_at",
    "updated_at",
    "lead_time",
    "agreement",
];

/// A record of Label Studio's JSON-MIN export: the task's data keys, `id` and the annotation's keys at the top
/// level, no `data`.
fn is_min_record(v: &Value) -> bool {
    v.as_object().is_some_and(|o| {
        !o.contains_key("data")
            && (o.contains_key(DATA_SESSION_ID) || o.contains_key("annotation_id"))
    })
}

/// A JSON-MIN value holding a control's regions: a list of `{start, end, instant, timeserieslabels}`.
fn is_min_regions(v: &Value) -> bool {
    v.as_array().is_some_and(|a| {
        !a.is_empty()
            && a.iter().all(|r| {
                r.get(RESULT_TYPE).is_some() || (r.get("start").is_some() && r.get("end").is_some())
            })
    })
}

/// JSON-MIN records (one per annotation, `{<data keys>, id, <control>: [regions], annotation_id, annotator, ...}`)
/// → tasks of the JSON export: the records of one task `id` become its annotations, in order, each control's
/// regions `timeserieslabels` results with that `from_name`. JSON-MIN leaves out cancelled annotations,
/// predictions and region ids.
fn from_json_min(records: Vec<Value>, path: &Path) -> Result<Vec<Value>, LsError> {
    // (task id, data, annotations)
    type MinTask = (Option<i64>, Map<String, Value>, Vec<Value>);
    let mut tasks: Vec<MinTask> = Vec::new();
    for (i, r) in records.into_iter().enumerate() {
        let Value::Object(r) = r else {
            return Err(LsError::Invalid {
                path: path.to_path_buf(),
                place: format!("record {}", i + 1),
                message: format!(
                    "is {}, not a task record (the other records are of Label Studio's JSON-MIN export)",
                    describe(&r)
                ),
            });
        };
        let id = r.get("id").and_then(Value::as_i64);
        let mut data = Map::new();
        let mut annotation = Map::new();
        let mut result = Vec::new();
        for (k, v) in r {
            if k == "id" {
                continue;
            }
            if MIN_ANNOTATION_KEYS.contains(&k.as_str()) {
                annotation.insert(k, v);
            } else if k != DATA_TRACKS && is_min_regions(&v) {
                let Value::Array(regions) = v else {
                    continue;
                };
                for region in regions {
                    result.push(json!({
                        "from_name": k,
                        "to_name": TO_NAME,
                        "type": RESULT_TYPE,
                        "value": region,
                    }));
                }
            } else {
                data.insert(k, v);
            }
        }
        let annotation =
            (!result.is_empty() || annotation.contains_key("annotation_id")).then(|| {
                json!({
                    "id": annotation.get("annotation_id").cloned().unwrap_or(Value::Null),
                    "completed_by": annotation.get("annotator").cloned().unwrap_or(Value::Null),
                    "result": result,
                })
            });
        match tasks.iter_mut().find(|t| id.is_some() && t.0 == id) {
            Some(t) => t.2.extend(annotation),
            None => tasks.push((id, data, annotation.into_iter().collect())),
        }
    }
    Ok(tasks
        .into_iter()
        .map(|(id, data, mut annotations)| {
            // JSON-MIN lists a task's annotations newest first; the JSON export (and the import's choice of
            // the last one) oldest first. Ids grow as annotations are made.
            annotations.sort_by_key(|a| a.get("id").and_then(Value::as_i64).unwrap_or(i64::MIN));
            json!({ "id": id, "data": data, "annotations": annotations })
        })
        .collect())
}

/// Read a Label Studio JSON export (`[task, ...]`).
pub fn read(path: &Path) -> Result<Vec<Task>, LsError> {
    let bytes = std::fs::read(path).map_err(|source| LsError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let text = String::from_utf8_lossy(&bytes);
    parse(&text, path)
}

/// Parse the text of a Label Studio JSON export; `path` names it in errors.
pub fn parse(text: &str, path: &Path) -> Result<Vec<Task>, LsError> {
    let doc: Value = serde_json::from_str(text).map_err(|e| LsError::Json {
        path: path.to_path_buf(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    })?;
    let invalid = |place: String, message: String| LsError::Invalid {
        path: path.to_path_buf(),
        place,
        message,
    };
    let mut format = ExportFormat::Json;
    let tasks = match doc {
        Value::Array(a) if a.iter().any(is_min_record) => {
            format = ExportFormat::JsonMin;
            from_json_min(a, path)?
        }
        Value::Array(a) => a,
        // A single task (Label Studio's export of one task, or a hand-made file).
        Value::Object(o) if o.contains_key("data") => vec![Value::Object(o)],
        other => {
            return Err(invalid(
                "the document".into(),
                format!(
                    "is {}, not a list of tasks (export the project from Label Studio as JSON)",
                    describe(&other)
                ),
            ));
        }
    };
    let mut out = Vec::with_capacity(tasks.len());
    for (i, t) in tasks.into_iter().enumerate() {
        let index = i + 1;
        let Value::Object(mut t) = t else {
            return Err(invalid(
                task_place(index, None, None),
                format!("is {}, not a task object", describe(&t)),
            ));
        };
        let id = t.get("id").and_then(Value::as_i64);
        let data = t.get("data").and_then(Value::as_object);
        let session_id = data
            .and_then(|d| d.get(DATA_SESSION_ID))
            .and_then(Value::as_str)
            .filter(|s| !s.is_empty())
            .map(str::to_string);
        let Some(session_id) = session_id else {
            return Err(invalid(
                task_place(index, id, None),
                format!(
                    "has no data.{DATA_SESSION_ID} (the session the task was exported from); tasks made by \
                     `surgemark export labelstudio` carry it"
                ),
            ));
        };
        let session_hash = data
            .and_then(|d| d.get(DATA_SESSION_HASH))
            .and_then(Value::as_str)
            .map(str::to_string);
        let tp = task_place(index, id, Some(&session_id));
        let mut declared: Vec<Track> = Vec::new();
        if let Some(d) = data
            .and_then(|d| d.get(DATA_TRACKS))
            .filter(|d| !d.is_null())
        {
            #[derive(serde::Deserialize)]
            struct Decl {
                name: String,
                kind: TrackKind,
                #[serde(default)]
                vocabulary: String,
                #[serde(default)]
                read_only: bool,
            }
            let decls: Vec<Decl> = serde_json::from_value(d.clone()).map_err(|e| {
                invalid(
                    tp.clone(),
                    format!(
                        "data.{DATA_TRACKS} is not a list of tracks {{name, kind, vocabulary, read_only}}: {e}"
                    ),
                )
            })?;
            for d in decls {
                if declared.iter().any(|t| t.name == d.name) {
                    return Err(invalid(
                        tp.clone(),
                        format!("data.{DATA_TRACKS} lists track {:?} twice", d.name),
                    ));
                }
                let mut t = Track::new(d.name, d.kind, d.vocabulary);
                t.read_only = d.read_only;
                declared.push(t);
            }
        }
        let mut warnings = Vec::new();
        let list = |t: &mut Map<String, Value>, key: &str| -> Result<Vec<Value>, LsError> {
            match t.remove(key) {
                None | Some(Value::Null) => Ok(Vec::new()),
                Some(Value::Array(a)) => Ok(a),
                Some(other) => Err(invalid(
                    tp.clone(),
                    format!("{key} is {}, not a list", describe(&other)),
                )),
            }
        };
        let results_of = |a: &mut Map<String, Value>, place: &str| -> Result<Vec<Value>, LsError> {
            match a.remove("result") {
                None | Some(Value::Null) => Ok(Vec::new()),
                Some(Value::Array(r)) => Ok(r),
                Some(other) => Err(invalid(
                    place.to_string(),
                    format!("result is {}, not a list", describe(&other)),
                )),
            }
        };
        // Annotations: the last one that was not cancelled (Label Studio lists them oldest first).
        let mut chosen: Option<ResultSet> = None;
        let mut others = Vec::new();
        for (ai, a) in list(&mut t, "annotations")?.into_iter().enumerate() {
            let Value::Object(mut a) = a else {
                return Err(invalid(
                    format!("{tp}, annotation {}", ai + 1),
                    format!("is {}, not an annotation object", describe(&a)),
                ));
            };
            let place = match a.get("id").and_then(Value::as_i64) {
                Some(aid) => format!("{tp}, annotation {} (id {aid})", ai + 1),
                None => format!("{tp}, annotation {}", ai + 1),
            };
            if a.get("was_cancelled").and_then(Value::as_bool) == Some(true) {
                warnings.push(format!(
                    "{}: {place} was cancelled (skipped) in Label Studio; not imported",
                    path.display()
                ));
                continue;
            }
            let results = results_of(&mut a, &place)?;
            if let Some(prev) = chosen.replace(ResultSet {
                place,
                auto_track: None,
                results,
            }) {
                others.push(prev.place);
            }
        }
        if let (Some(c), false) = (&chosen, others.is_empty()) {
            warnings.push(format!(
                "{}: {tp} has {} annotations; imported the last, {}, not {}",
                path.display(),
                others.len() + 1,
                c.place.rsplit(", ").next().unwrap_or(""),
                others
                    .iter()
                    .map(|p| p.rsplit(", ").next().unwrap_or("").to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
        let mut predictions = Vec::new();
        let mut prediction_ids = Vec::new();
        for (pi, p) in list(&mut t, "predictions")?.into_iter().enumerate() {
            // The quick export (`GET /api/projects/{id}/export`, the Export button) lists predictions by id.
            if let Some(pid) = p.as_i64() {
                prediction_ids.push(pid);
                continue;
            }
            let Value::Object(mut p) = p else {
                return Err(invalid(
                    format!("{tp}, prediction {}", pi + 1),
                    format!("is {}, not a prediction object", describe(&p)),
                ));
            };
            let place = format!("{tp}, prediction {}", pi + 1);
            let mv = p
                .get("model_version")
                .and_then(Value::as_str)
                .unwrap_or("")
                .to_string();
            match mv.strip_prefix(MODEL_PREFIX).filter(|n| !n.trim().is_empty()) {
                Some(name) => predictions.push(ResultSet {
                    place: format!("{place} ({mv})"),
                    auto_track: Some(name.to_string()),
                    results: results_of(&mut p, &place)?,
                }),
                None => warnings.push(format!(
                    "{}: {place} (model version {mv:?}) is not one of surgemark's automatic tracks; ignored \
                     (accept its regions into an annotation in Label Studio to import them)",
                    path.display()
                )),
            }
        }
        if !prediction_ids.is_empty() {
            warnings.push(format!(
                "{}: {tp}: {} listed by id only ({}), as Label Studio's quick export (the Export button) writes \
                 them; skipped: the annotation is what is imported (a snapshot export, Export → Create New \
                 Snapshot, carries the predictions themselves)",
                path.display(),
                if prediction_ids.len() == 1 {
                    "prediction".to_string()
                } else {
                    format!("{} predictions", prediction_ids.len())
                },
                prediction_ids
                    .iter()
                    .map(i64::to_string)
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
        out.push(Task {
            index,
            id,
            session_id,
            session_hash,
            declared,
            annotation: chosen,
            predictions,
            prediction_ids,
            format,
            warnings,
        });
    }
    Ok(out)
}

/// The session a task is placed on: its first timestamp and its end (ns).
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    pub origin_ns: i64,
    pub end_ns: i64,
}

/// The tracks of a task on its session: those the export declared in `data.tracks` (in that order, empty when
/// no region is theirs), else `surgemes` and `force_states`; then the annotation's other controls in order of
/// first use, then the automatic tracks of its predictions not declared. A control's regions go to the manual
/// track of its name, a surgemark prediction's to the automatic track it names. Warnings (unknown labels,
/// skipped results) are appended to `warnings`.
pub fn tracks_of(
    task: &Task,
    path: &Path,
    clock: Clock,
    vocabularies: Option<&Vocabularies>,
    warnings: &mut Vec<LsWarning>,
) -> Result<Vec<Track>, LsError> {
    let mut tracks = if task.declared.is_empty() {
        vec![
            Track::new(SURGEME_TRACK, TrackKind::Surgeme, vocab::JIGSAWS),
            Track::new(FORCE_TRACK, TrackKind::ForceState, vocab::FORCE_STATES),
        ]
    } else {
        task.declared.clone()
    };
    if let Some(a) = &task.annotation {
        for (name, regions) in regions_by_control(a, path, warnings)? {
            let i = match tracks.iter().position(|t| t.name == name && !t.read_only) {
                Some(i) => i,
                None => {
                    if tracks.iter().any(|t| t.name == name) {
                        return Err(LsError::Invalid {
                            path: path.to_path_buf(),
                            place: a.place.clone(),
                            message: format!(
                                "has regions of control {name:?}, which data.{DATA_TRACKS} declares an automatic \
                                 track"
                            ),
                        });
                    }
                    let (kind, v) = kind_of_control(&name);
                    tracks.push(Track::new(name.clone(), kind, v));
                    tracks.len() - 1
                }
            };
            tracks[i].segments =
                check_regions(&regions, path, clock, &tracks[i], vocabularies, warnings)?;
        }
    }
    let mut filled: Vec<String> = Vec::new();
    for p in &task.predictions {
        let name = p.auto_track.clone().unwrap_or_default();
        let mut groups = regions_by_control(p, path, warnings)?;
        if groups.len() > 1 {
            return Err(LsError::Invalid {
                path: path.to_path_buf(),
                place: p.place.clone(),
                message: format!(
                    "holds regions of {} controls ({}); a surgemark prediction holds one track",
                    groups.len(),
                    groups
                        .iter()
                        .map(|(n, _)| n.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            });
        }
        if filled.contains(&name) || tracks.iter().any(|t| t.name == name && !t.read_only) {
            return Err(LsError::Invalid {
                path: path.to_path_buf(),
                place: p.place.clone(),
                message: format!(
                    "names automatic track {name:?}, which the annotation or another prediction also has"
                ),
            });
        }
        filled.push(name.clone());
        let (control, regions) = groups.pop().unwrap_or_default();
        let i = match tracks.iter().position(|t| t.name == name) {
            Some(i) => i,
            None => {
                let (kind, v) = kind_of_control(&control);
                let mut t = Track::new(name, kind, v);
                t.read_only = true;
                tracks.push(t);
                tracks.len() - 1
            }
        };
        tracks[i].segments =
            check_regions(&regions, path, clock, &tracks[i], vocabularies, warnings)?;
    }
    // Automatic tracks whose predictions the export lists by id only, or leaves out (JSON-MIN), are not in it:
    // leave them out rather than import them empty.
    if !task.prediction_ids.is_empty() || task.format == ExportFormat::JsonMin {
        let missing: Vec<String> = tracks
            .iter()
            .filter(|t| t.read_only && !filled.contains(&t.name))
            .map(|t| format!("{:?}", t.name))
            .collect();
        if !missing.is_empty() {
            warnings.push(format!(
                "{}: {}: automatic track(s) {} left out: {}",
                path.display(),
                task.place(),
                missing.join(", "),
                match task.format {
                    ExportFormat::JsonMin => "a JSON-MIN export has no predictions",
                    ExportFormat::Json => "this export lists their predictions by id only",
                }
            ));
            tracks.retain(|t| !t.read_only || filled.contains(&t.name));
        }
    }
    Ok(tracks)
}

/// The `timeserieslabels` regions of a result set, grouped by control in order of first use.
fn regions_by_control(
    set: &ResultSet,
    path: &Path,
    warnings: &mut Vec<LsWarning>,
) -> Result<Vec<(String, Vec<Region>)>, LsError> {
    let mut groups: Vec<(String, Vec<Region>)> = Vec::new();
    for (ri, r) in set.results.iter().enumerate() {
        let rid = r.get("id").and_then(Value::as_str);
        let place = match rid {
            Some(id) => format!("{}, result {} (id {id:?})", set.place, ri + 1),
            None => format!("{}, result {}", set.place, ri + 1),
        };
        let invalid = |message: String| LsError::Invalid {
            path: path.to_path_buf(),
            place: place.clone(),
            message,
        };
        let Some(r) = r.as_object() else {
            return Err(invalid(format!("is {}, not a result object", describe(r))));
        };
        let ty = r.get("type").and_then(Value::as_str).unwrap_or("");
        if ty != RESULT_TYPE {
            warnings.push(format!(
                "{}: {place}: a result of type {ty:?}, not {RESULT_TYPE:?} regions; skipped",
                path.display()
            ));
            continue;
        }
        let control = r
            .get("from_name")
            .and_then(Value::as_str)
            .filter(|s| !s.trim().is_empty())
            .ok_or_else(|| invalid("has no from_name (the control it was labelled with)".into()))?
            .to_string();
        let value = r
            .get("value")
            .and_then(Value::as_object)
            .ok_or_else(|| invalid("has no value object".into()))?;
        if value.get("instant").and_then(Value::as_bool) == Some(true) {
            return Err(invalid(format!(
                "{control:?}: an instant (point) region; surgemark segments are intervals: drag it into a \
                 region in Label Studio"
            )));
        }
        let num = |k: &str| -> Result<f64, LsError> {
            match value.get(k) {
                Some(v) => v.as_f64().ok_or_else(|| {
                    invalid(format!(
                        "{control:?}: value.{k} is {} {v}, not a number of seconds (the task's time column is \
                         seconds from the session's first timestamp)",
                        describe(v)
                    ))
                }),
                None => Err(invalid(format!("{control:?}: value has no {k}"))),
            }
        };
        let (start_s, end_s) = (num("start")?, num("end")?);
        let labels = value
            .get(RESULT_TYPE)
            .and_then(Value::as_array)
            .ok_or_else(|| invalid(format!("{control:?}: value has no {RESULT_TYPE} list")))?;
        let labels: Vec<&str> = labels.iter().filter_map(Value::as_str).collect();
        let label = match labels.as_slice() {
            [l] if !l.trim().is_empty() => l.trim().to_string(),
            [] | [_] => {
                return Err(invalid(format!(
                    "{control:?} region [{start_s} s, {end_s} s) has no label"
                )));
            }
            many => {
                return Err(invalid(format!(
                    "{control:?} region [{start_s} s, {end_s} s) has {} labels ({}); a surgemark segment has \
                     one",
                    many.len(),
                    many.join(", ")
                )));
            }
        };
        // JSON numbers are finite: no NaN to compare.
        if end_s <= start_s {
            return Err(invalid(format!(
                "{control:?} region {label:?} [{start_s} s, {end_s} s) does not end after it starts"
            )));
        }
        let region = Region {
            place,
            control: control.clone(),
            label,
            start_s,
            end_s,
        };
        match groups.iter_mut().find(|(n, _)| *n == control) {
            Some((_, v)) => v.push(region),
            None => groups.push((control, vec![region])),
        }
    }
    Ok(groups)
}

/// Regions of one control → the segments of `track`: times on the session, inside it, no overlaps; labels
/// checked against the track's vocabulary.
fn check_regions(
    regions: &[Region],
    path: &Path,
    clock: Clock,
    track: &Track,
    vocabularies: Option<&Vocabularies>,
    warnings: &mut Vec<LsWarning>,
) -> Result<Vec<Segment>, LsError> {
    let session_s = {
        let mut t = csv_seconds(clock.end_ns, clock.origin_ns);
        while t.ends_with('0') && t.len() > t.find('.').map_or(0, |d| d + 4) {
            t.pop();
        }
        t
    };
    let mut placed: Vec<(i64, i64, &Region)> = Vec::with_capacity(regions.len());
    for r in regions {
        let outside = || LsError::OutsideSession {
            path: path.to_path_buf(),
            region: Box::new(r.clone()),
            session_s: session_s.clone(),
        };
        let (Some(a), Some(b)) = (
            to_ns(r.start_s, clock.origin_ns),
            to_ns(r.end_s, clock.origin_ns),
        ) else {
            return Err(outside());
        };
        if a < clock.origin_ns || b > clock.end_ns.saturating_add(END_SLACK_NS) {
            return Err(outside());
        }
        placed.push((a, b, r));
    }
    placed.sort_by_key(|p| (p.0, p.1));
    if let Some(w) = placed.windows(2).find(|w| w[0].1 > w[1].0) {
        return Err(LsError::Overlap {
            path: path.to_path_buf(),
            first: Box::new(w[0].2.clone()),
            second: Box::new(w[1].2.clone()),
        });
    }
    if let Some(vs) = vocabularies
        && !track.vocabulary.is_empty()
        && let Some(v) = vs.vocabulary(&track.vocabulary)
    {
        for (_, _, r) in placed.iter().filter(|p| !v.contains(&p.2.label)) {
            warnings.push(format!(
                "{}: {r}: label {:?} is not in vocabulary {:?} (imported as it is)",
                path.display(),
                r.label,
                track.vocabulary
            ));
        }
    }
    Ok(placed
        .into_iter()
        .map(|(a, b, r)| Segment::new(a, b, r.label.clone()))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times() {
        let o = 1_700_000_000_000_000_000;
        assert_eq!(to_seconds(o + 1_500_000_000, o), 1.5);
        assert_eq!(to_ns(1.5, o), Some(o + 1_500_000_000));
        assert_eq!(to_ns(f64::NAN, o), None);
        assert_eq!(to_ns(1e300, o), None);
        assert_eq!(csv_seconds(o + 10_000_000, o), "0.010000000");
        assert_eq!(csv_seconds(o + 12_345_678_901, o), "12.345678901");
        for d in [1i64, 333_333_333, 7_654_321_987_654, 86_400_000_000_123] {
            assert_eq!(to_ns(to_seconds(o + d, o), o), Some(o + d), "{d}");
        }
        assert_eq!(xml_attr("a<\"b\"&\u{7}"), "a&lt;&quot;b&quot;&amp;");
    }

    #[test]
    fn display_formats_resolve_a_tenth_of_the_range() {
        // A position over 4 cm: ticks every 5 mm need 3 decimals (2 print 0.03 twice).
        assert_eq!(display_format(0.0, 0.04), ",.3f");
        assert_eq!(display_format(-0.012, 0.008), ",.3f");
        assert_eq!(display_format(0.0, 1.0), ",.1f");
        assert_eq!(display_format(0.0, 0.9), ",.2f");
        assert_eq!(display_format(-20.0, 180.0), ",.0f");
        assert_eq!(display_format(1e-6, 6e-6), ",.7f");
        // A constant channel: by its magnitude.
        assert_eq!(display_format(0.05, 0.05), ",.3f");
        assert_eq!(display_format(0.0, 0.0), ",.1f");
        assert_eq!(display_format(f64::INFINITY, f64::NEG_INFINITY), ",.1f");
        assert_eq!(display_format(0.0, 1e-30), ",.9f");
    }
}
