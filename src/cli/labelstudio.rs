//! `surgemark export labelstudio DATASET --out DIR [--channels GLOB] [--annotator NAME] [--rate HZ]
//! [--csv-url PREFIX] [--split-by-channels]` and `surgemark import labelstudio EXPORT.json --dataset DIR
//! [--annotator NAME] [--force]`.
//!
//! Export writes `DIR/tasks.json` (a task per session: its CSV, session id, the annotation's manual tracks as an
//! annotation, its automatic tracks as predictions), `DIR/config.xml` (the labelling config: the channels every
//! session has, each with unit and number format) and `DIR/<id>.csv` per session (`time` in seconds from the
//! session's first timestamp, a column per config channel); with `--split-by-channels` one such project per
//! distinct channel set in `DIR/channels-<k>/`. Import reads Label Studio's JSON or JSON-MIN export of such tasks
//! back into `<session>.<annotator>.annotation.json` next to each session, through the annotation store as
//! `import eaf` does. The mapping is in `annotate::labelstudio`.

use super::export_data::{select_channels, table_columns, wide_tables, write_columns};
use super::import_eaf::Outcome;
use super::info::session_files;
use crate::annotate::labelstudio::{self as ls, ConfigChannel, TaskOptions};
use crate::annotate::store::{self, LoadCheck};
use crate::annotate::vocab::Vocabularies;
use crate::annotate::{Track, TrackKind};
pub use crate::session::annotation_import::import_labelstudio;
use crate::session::resample::{Resampler, resample};
use crate::session::units::channel_unit;
use crate::session::{Session, load_session};
use anyhow::{Context, bail};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// File names written into the output folder.
pub const TASKS_FILE: &str = "tasks.json";
pub const CONFIG_FILE: &str = "config.xml";

/// Options of the export.
#[derive(Debug, Clone, Copy, Default)]
pub struct ExportOptions<'a> {
    pub channels: Option<&'a str>,
    /// The annotator whose annotation goes into the tasks (default: the only one a session has).
    pub annotator: Option<&'a str>,
    /// Resample each session onto one time base at this rate (for channels on several time bases).
    pub rate: Option<f64>,
    /// Prefix of the CSV URLs in the tasks (`data.csv = PREFIX<id>.csv`).
    pub csv_url: &'a str,
    /// One project per distinct channel set (`OUT/channels-<k>/`) instead of one of the shared channels.
    pub split_by_channels: bool,
}

/// What an export wrote: one Label Studio project (config, tasks, CSVs) or, with `split_by_channels`, one per
/// distinct channel set.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Exported {
    pub projects: Vec<ExportedProject>,
    /// Channels left out of the one project because some session lacks them (none with `split_by_channels`).
    pub left_out: Vec<String>,
}

/// One project of an export.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportedProject {
    pub dir: PathBuf,
    pub tasks: PathBuf,
    pub config: PathBuf,
    pub csvs: Vec<PathBuf>,
    /// The config's channels (the CSV columns after `time`).
    pub channels: Vec<String>,
    /// Sessions with an annotation in their task, as (session id, annotation file).
    pub annotated: Vec<(String, PathBuf)>,
}

/// A session's samples as the task CSV will hold them: a time base and a column per channel.
struct SessionTable {
    channels: Vec<ConfigChannel>,
    times: Vec<i64>,
    columns: Vec<Vec<f64>>,
}

/// The samples of the chosen channels of one session, on one time base.
fn session_table(
    session: &Session,
    session_path: &Path,
    opts: &ExportOptions<'_>,
) -> anyhow::Result<SessionTable> {
    let refs = select_channels(session, opts.channels)
        .with_context(|| format!("{}", session_path.display()))?;
    let channels: Vec<ConfigChannel> = refs
        .iter()
        .map(|c| {
            let st = &session.streams[c.stream];
            ConfigChannel {
                column: st.full_name(&st.channels[c.channel]),
                units: channel_unit(st, &st.channels[c.channel].name).map(str::to_string),
                display_format: String::new(),
            }
        })
        .collect();
    match opts.rate {
        Some(r) => {
            let rs = resample(session, &refs, &Resampler::new(r)).with_context(|| {
                format!("{}: cannot resample at {r} Hz", session_path.display())
            })?;
            Ok(SessionTable {
                channels,
                times: rs.timestamps,
                columns: rs.columns,
            })
        }
        None => {
            let tables = wide_tables(session, &refs);
            if tables.len() > 1 {
                let topics: Vec<&str> = tables
                    .iter()
                    .map(|t| session.streams[t[0].stream].topic.as_str())
                    .collect();
                bail!(
                    "{}: the chosen channels have {} different time bases (first streams: {}); a Label Studio \
                     task has one time column: choose the streams of one time base with --channels, or resample \
                     onto one with --rate HZ",
                    session_path.display(),
                    tables.len(),
                    topics.join(", ")
                );
            }
            Ok(SessionTable {
                channels,
                times: session.streams[refs[0].stream].timestamps.clone(),
                columns: table_columns(session, &refs)
                    .into_iter()
                    .map(<[f64]>::to_vec)
                    .collect(),
            })
        }
    }
}

/// The CSV of one session with the columns `channels` (all of which it has): header `time,<channel>...`, a row
/// per sample time.
fn session_csv(
    table: &SessionTable,
    channels: &[String],
    origin_ns: i64,
) -> anyhow::Result<Vec<u8>> {
    let cols = channels
        .iter()
        .map(|c| {
            let i = table.channels.iter().position(|x| x.column == *c);
            i.map(|i| table.columns[i].as_slice())
                .with_context(|| format!("the session has no channel {c}"))
        })
        .collect::<anyhow::Result<Vec<&[f64]>>>()?;
    let time = |t: i64| ls::csv_seconds(t, origin_ns);
    let mut buf = Vec::new();
    write_columns(
        &mut buf,
        ls::TIME_COLUMN,
        channels,
        &table.times,
        &cols,
        &time,
    )?;
    Ok(buf)
}

/// The annotation file of a session to export: `--annotator`'s, else the only one.
pub(crate) fn annotation_for(
    session_path: &Path,
    annotator: Option<&str>,
) -> anyhow::Result<Option<PathBuf>> {
    if let Some(a) = annotator {
        let p = store::annotation_path(session_path, a);
        return Ok(p.is_file().then_some(p));
    }
    let found = store::find_annotations(session_path);
    match found.len() {
        0 => Ok(None),
        1 => Ok(found.into_iter().next()),
        _ => bail!(
            "{}: {} annotations ({}); choose one with --annotator NAME",
            session_path.display(),
            found.len(),
            found
                .iter()
                .filter_map(|p| store::annotator_of(p))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// A session read for the export.
struct Prepared {
    id: String,
    origin_ns: i64,
    session_hash: String,
    table: SessionTable,
    tracks: Vec<Track>,
    annotator: String,
    annotation_file: Option<PathBuf>,
}

/// Name of the sub-folder of the project of the `k`th distinct channel set (from 1) with `split_by_channels`.
pub fn channel_set_dir(k: usize) -> String {
    format!("channels-{k}")
}

/// Export the sessions under `dataset` (a folder, searched recursively, or one session file) into `out`.
///
/// Label Studio's time-series view fails for a task whose CSV lacks a channel of the config (the page stays
/// blank), so a project's config lists only channels every one of its sessions has: by default one project in
/// `out` with the channels all sessions share (the others are in `Exported::left_out`); with
/// `split_by_channels` one project per distinct channel set in `out/channels-<k>/`, each with all its channels.
pub fn export_labelstudio(
    dataset: &Path,
    out: &Path,
    opts: &ExportOptions<'_>,
) -> anyhow::Result<Exported> {
    if let Some(r) = opts.rate
        && !(r.is_finite() && r > 0.0)
    {
        bail!("--rate {r}: give a positive rate in Hz, e.g. --rate 30");
    }
    if let Some(a) = opts.annotator {
        store::check_annotator(a)?;
    }
    let vocabularies = Vocabularies::load_default().unwrap_or_else(|_| Vocabularies::builtin());
    let files = session_files(&[dataset.to_path_buf()])?;
    let mut prepared: Vec<Prepared> = Vec::new();
    let mut ids: BTreeMap<String, PathBuf> = BTreeMap::new();
    for path in &files {
        let id = store::session_id(path);
        if let Some(first) = ids.insert(id.clone(), path.clone()) {
            bail!(
                "{} and {} have the same session id {id:?}; Label Studio tasks name sessions by id: export them \
                 separately",
                first.display(),
                path.display()
            );
        }
        let session = load_session(path)?;
        let Some((origin_ns, _)) = session.time_range() else {
            bail!(
                "{}: the session has no timestamps, so there is no time 0 for Label Studio",
                path.display()
            );
        };
        let table = session_table(&session, path, opts)?;
        let (tracks, annotator, annotation_file) = match annotation_for(path, opts.annotator)? {
            Some(ap) => {
                let loaded = store::load(
                    &ap,
                    &LoadCheck {
                        session_hash: None,
                        vocabularies: Some(&vocabularies),
                    },
                )?;
                for w in &loaded.warnings {
                    eprintln!("warning: {w}");
                }
                (
                    loaded.annotation.tracks,
                    loaded.annotation.annotator,
                    Some(ap),
                )
            }
            None => (Vec::new(), String::new(), None),
        };
        for t in &tracks {
            if let Some(s) = t.segments.iter().find(|s| s.start_ns < origin_ns) {
                bail!(
                    "{}: track {:?}: segment {:?} starts at {} ns, before the session's first timestamp {} ns; \
                     Label Studio times are seconds from it and cannot be negative",
                    path.display(),
                    t.name,
                    s.label,
                    s.start_ns,
                    origin_ns
                );
            }
        }
        prepared.push(Prepared {
            id,
            origin_ns,
            session_hash: session.meta.content_hash.clone(),
            table,
            tracks,
            annotator,
            annotation_file,
        });
    }
    let names = |p: &Prepared| -> Vec<String> {
        p.table.channels.iter().map(|c| c.column.clone()).collect()
    };
    // (channels of the project, its sessions)
    let mut groups: Vec<(Vec<String>, Vec<usize>)> = Vec::new();
    let mut left_out: Vec<String> = Vec::new();
    if opts.split_by_channels {
        for (i, p) in prepared.iter().enumerate() {
            let mut key = names(p);
            key.sort();
            match groups.iter_mut().find(|(c, _)| {
                let mut k = c.clone();
                k.sort();
                k == key
            }) {
                Some(g) => g.1.push(i),
                None => groups.push((names(p), vec![i])),
            }
        }
    } else if let Some(first) = prepared.first() {
        let shared: Vec<String> = names(first)
            .into_iter()
            .filter(|c| {
                prepared
                    .iter()
                    .all(|p| p.table.channels.iter().any(|x| x.column == *c))
            })
            .collect();
        for p in &prepared {
            for c in names(p) {
                if !shared.contains(&c) && !left_out.contains(&c) {
                    left_out.push(c);
                }
            }
        }
        if shared.is_empty() {
            bail!(
                "the {} sessions under {} have no channel in common, and a Label Studio project shows only \
                 channels every task's CSV has: export one project per channel set with --split-by-channels, or \
                 choose channels with --channels",
                prepared.len(),
                dataset.display()
            );
        }
        groups.push((shared, (0..prepared.len()).collect()));
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut projects = Vec::with_capacity(groups.len());
    for (k, (channels, members)) in groups.iter().enumerate() {
        let (dir, url_prefix) = if opts.split_by_channels {
            let sub = channel_set_dir(k + 1);
            (out.join(&sub), format!("{}{sub}/", opts.csv_url))
        } else {
            (out.to_path_buf(), opts.csv_url.to_string())
        };
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let config_channels: Vec<ConfigChannel> = channels
            .iter()
            .map(|c| {
                let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
                let mut units = None;
                for p in members.iter().map(|&i| &prepared[i]) {
                    if let Some(j) = p.table.channels.iter().position(|x| x.column == *c) {
                        units = units.or_else(|| p.table.channels[j].units.clone());
                        for v in p.table.columns[j].iter().filter(|v| v.is_finite()) {
                            lo = lo.min(*v);
                            hi = hi.max(*v);
                        }
                    }
                }
                ConfigChannel {
                    column: c.clone(),
                    units,
                    display_format: ls::display_format(lo, hi),
                }
            })
            .collect();
        let mut tasks = Vec::with_capacity(members.len());
        let mut csvs = Vec::with_capacity(members.len());
        let mut annotated = Vec::new();
        let mut all_tracks: Vec<&Track> = Vec::new();
        for p in members.iter().map(|&i| &prepared[i]) {
            let csv = session_csv(&p.table, channels, p.origin_ns)
                .with_context(|| format!("session {}", p.id))?;
            let csv_path = dir.join(format!("{}.csv", p.id));
            store::write_atomic(&csv_path, &csv)
                .with_context(|| format!("cannot write {}", csv_path.display()))?;
            csvs.push(csv_path);
            if let Some(a) = &p.annotation_file {
                annotated.push((p.id.clone(), a.clone()));
            }
            let csv_url = format!("{url_prefix}{}.csv", p.id);
            tasks.push(ls::to_task(
                &p.tracks,
                &TaskOptions {
                    origin_ns: p.origin_ns,
                    session_id: &p.id,
                    session_hash: &p.session_hash,
                    annotator: &p.annotator,
                    csv: &csv_url,
                },
            ));
            all_tracks.extend(&p.tracks);
        }
        let config = ls::config_xml(
            &config_channels,
            &ls::controls_for(all_tracks, &vocabularies),
        );
        let config_path = dir.join(CONFIG_FILE);
        store::write_atomic(&config_path, config.as_bytes())
            .with_context(|| format!("cannot write {}", config_path.display()))?;
        let mut text =
            serde_json::to_string_pretty(&tasks).context("cannot serialise the tasks")?;
        text.push('\n');
        let tasks_path = dir.join(TASKS_FILE);
        store::write_atomic(&tasks_path, text.as_bytes())
            .with_context(|| format!("cannot write {}", tasks_path.display()))?;
        projects.push(ExportedProject {
            dir,
            tasks: tasks_path,
            config: config_path,
            csvs,
            channels: channels.clone(),
            annotated,
        });
    }
    Ok(Exported { projects, left_out })
}

/// The text `surgemark import labelstudio` prints.
pub fn import_report(file: &Path, outcomes: &[Outcome]) -> String {
    let mut r = String::new();
    let n: usize = outcomes
        .iter()
        .flat_map(|o| &o.tracks)
        .map(|t| t.segments.len())
        .sum();
    let _ = writeln!(
        r,
        "imported {} task(s), {n} segment(s) from {}",
        outcomes.len(),
        file.display()
    );
    for o in outcomes {
        let _ = writeln!(r, "{}:", o.path.display());
        for t in &o.tracks {
            let kind = match t.kind {
                TrackKind::Surgeme => "surgeme",
                TrackKind::ForceState => "force-state",
                TrackKind::Free => "free",
            };
            let _ = writeln!(
                r,
                "  {:?}: {} segment(s), {kind} track{}",
                t.name,
                t.segments.len(),
                if t.read_only {
                    ", automatic (read-only)"
                } else {
                    ""
                }
            );
        }
        if let Some(b) = &o.backup {
            let _ = writeln!(r, "  the replaced annotation is kept as {}", b.display());
        }
    }
    r
}

/// `export labelstudio`: export and print what was written.
pub fn run_export(dataset: &Path, out: &Path, opts: &ExportOptions<'_>) -> anyhow::Result<()> {
    let e = export_labelstudio(dataset, out, opts)?;
    print!("{}", export_report(&e));
    Ok(())
}

/// The text `surgemark export labelstudio` prints.
pub fn export_report(e: &Exported) -> String {
    let mut r = String::new();
    for p in &e.projects {
        let _ = writeln!(
            r,
            "wrote {} task(s) ({} with an annotation) to {}, the labelling config ({} channel(s)) to {} and {} \
             CSV file(s)",
            p.csvs.len(),
            p.annotated.len(),
            p.tasks.display(),
            p.channels.len(),
            p.config.display(),
            p.csvs.len()
        );
    }
    if !e.left_out.is_empty() {
        let _ = writeln!(
            r,
            "left out {} channel(s) that not every session has (Label Studio shows a blank page for a task \
             whose CSV lacks a config channel): {}; export one project per channel set with \
             --split-by-channels to label them",
            e.left_out.len(),
            if e.left_out.len() > 6 {
                format!("{}, …", e.left_out[..6].join(", "))
            } else {
                e.left_out.join(", ")
            }
        );
    }
    r
}
