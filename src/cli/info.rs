//! `surgemark info PATH...`: what is in each session — streams, channels, rates, duration, message counts,
//! the annotation files next to it and the annotations embedded in it (`surgemark export mcap`; one counts when
//! no file next to the session holds that annotator's annotation), warnings — and, when a dataset manifest lists
//! it, its task, surgeon, skill, split and whether it is simulated.

use crate::annotate::store::{self, LoadCheck};
use crate::session::dataset::{self, Dataset, Entry};
use crate::session::{Session, load_session};
use anyhow::bail;
use clap::Args;
use serde::Serialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
#[command(
    after_help = "Folders are searched (recursively) for .mcap and .bag files. With --json the output is one JSON \
array with an object per session: path, id, duration_s, message_count, streams (topic, schema, message_count, \
rate_hz, channels), groups, annotations (path, annotator, tracks; `embedded` says where inside the session file an \
embedded annotation is), dataset entry fields when a manifest.json \
lists the session, and warnings."
)]
pub struct InfoArgs {
    /// Session files or folders.
    #[arg(required = true)]
    pub paths: Vec<PathBuf>,
    /// Print a JSON array of sessions.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
pub struct StreamInfo {
    pub topic: String,
    pub schema: String,
    pub message_count: usize,
    pub rate_hz: f64,
    pub channels: Vec<String>,
}

/// An image stream: frames, rate and its frame size (from the container or the first frame's header:
/// `video::frame_size`; only compressed video decodes a frame).
#[derive(Debug, Serialize)]
pub struct ImageInfo {
    pub topic: String,
    pub schema: String,
    pub frames: usize,
    pub rate_hz: f64,
    pub width: Option<u32>,
    pub height: Option<u32>,
    /// Why the frame size could not be read.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

#[derive(Debug, Serialize)]
pub struct TrackInfo {
    pub name: String,
    pub kind: String,
    pub segments: usize,
}

#[derive(Debug, Serialize)]
pub struct AnnotationInfo {
    /// The annotation file, or the session file for an annotation embedded in it.
    pub path: PathBuf,
    /// Where inside the session file an embedded annotation is (`attachment <name>` or `topics …`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub embedded: Option<String>,
    pub annotator: Option<String>,
    pub tracks: Vec<TrackInfo>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

#[derive(Debug, Serialize)]
pub struct SessionInfo {
    pub path: PathBuf,
    pub id: String,
    pub duration_s: f64,
    pub start_ns: Option<i64>,
    pub end_ns: Option<i64>,
    pub message_count: usize,
    pub content_hash: String,
    pub streams: Vec<StreamInfo>,
    /// Image streams (endoscope cameras).
    pub images: Vec<ImageInfo>,
    pub groups: Vec<String>,
    pub annotations: Vec<AnnotationInfo>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub dataset: Option<Entry>,
    /// Task, surgeon and skill from the file's own `surgemark.session` metadata, when it has them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub task: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub surgeon: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub skill: Option<crate::session::Skill>,
    /// The file says it was made by surgemark's simulator.
    pub simulated: bool,
    pub warnings: Vec<String>,
}

/// Session files under `paths`: files as given, folders searched recursively for `.mcap` and `.bag`, sorted.
pub fn session_files(paths: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut found = Vec::new();
            walk(p, &mut found)?;
            found.sort();
            if found.is_empty() {
                bail!(
                    "{}: no .mcap or .bag session files in this folder",
                    p.display()
                );
            }
            out.extend(found);
        } else if p.exists() {
            out.push(p.clone());
        } else {
            bail!("{}: no such file or folder", p.display());
        }
    }
    Ok(out)
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> anyhow::Result<()> {
    let rd = std::fs::read_dir(dir)
        .map_err(|e| anyhow::anyhow!("cannot read folder {}: {e}", dir.display()))?;
    for e in rd.flatten() {
        let p = e.path();
        let name = e.file_name();
        if name.to_string_lossy().starts_with('.') {
            continue;
        }
        if p.is_dir() {
            walk(&p, out)?;
        } else if crate::session::load::is_recording(&p) {
            out.push(p);
        }
    }
    Ok(())
}

/// Dataset manifests found in a session's folder or its parent, cached per folder.
#[derive(Default)]
pub struct Manifests {
    cache: HashMap<PathBuf, Option<Dataset>>,
}

impl Manifests {
    /// The dataset entry of `session` if a manifest in its folder or the folder above lists it.
    pub fn entry_for(&mut self, session: &Path) -> Option<Entry> {
        let abs = std::fs::canonicalize(session).ok()?;
        let mut dir = abs.parent();
        for _ in 0..2 {
            let d = dir?;
            let ds = self.cache.entry(d.to_path_buf()).or_insert_with(|| {
                d.join(dataset::MANIFEST_FILE)
                    .is_file()
                    .then(|| Dataset::load(d).ok())
                    .flatten()
            });
            if let Some(ds) = ds
                && let Some(e) = ds.entries().iter().find(|e| {
                    std::fs::canonicalize(ds.session_path(e)).ok().as_deref() == Some(abs.as_path())
                })
            {
                return Some(e.clone());
            }
            dir = d.parent();
        }
        None
    }
}

/// Describe one loaded session.
pub fn describe(path: &Path, s: &Session, entry: Option<Entry>) -> SessionInfo {
    let range = s.time_range();
    let files = store::find_annotations(path);
    let mut annotations: Vec<AnnotationInfo> = files
        .iter()
        .cloned()
        .map(|p| {
            let annotator = store::annotator_of(&p);
            match store::load(
                &p,
                &LoadCheck {
                    session_hash: Some(&s.meta.content_hash),
                    vocabularies: None,
                },
            ) {
                Ok(l) => AnnotationInfo {
                    tracks: track_infos(&l.annotation.tracks),
                    warnings: l.warnings.iter().map(|w| w.to_string()).collect(),
                    error: None,
                    path: p,
                    embedded: None,
                    annotator,
                },
                Err(e) => AnnotationInfo {
                    path: p,
                    embedded: None,
                    annotator,
                    tracks: vec![],
                    warnings: vec![],
                    error: Some(e.to_string()),
                },
            }
        })
        .collect();
    // An embedded annotation counts when no file next to the session holds that annotator's annotation.
    for e in &s.embedded_annotations {
        let who = &e.annotation.annotator;
        if files
            .iter()
            .any(|p| store::annotator_of(p).as_deref() == Some(who.as_str()))
        {
            continue;
        }
        annotations.push(AnnotationInfo {
            path: path.to_path_buf(),
            embedded: Some(e.describe_source()),
            annotator: Some(who.clone()),
            tracks: track_infos(&e.annotation.tracks),
            warnings: vec![],
            error: None,
        });
    }
    SessionInfo {
        path: path.to_path_buf(),
        id: s.meta.id.clone(),
        duration_s: s.duration_s(),
        start_ns: range.map(|r| r.0),
        end_ns: range.map(|r| r.1),
        message_count: s.message_count(),
        content_hash: s.meta.content_hash.clone(),
        streams: s
            .streams
            .iter()
            .map(|st| StreamInfo {
                topic: st.topic.clone(),
                schema: st.schema.clone(),
                message_count: st.len(),
                rate_hz: st.rate_hz(),
                channels: st.channels.iter().map(|c| c.name.clone()).collect(),
            })
            .collect(),
        images: image_infos(s),
        groups: s.groups.iter().map(|g| g.label()).collect(),
        annotations,
        dataset: entry,
        task: s.meta.task.clone(),
        surgeon: s.meta.surgeon.clone(),
        skill: s.meta.skill,
        simulated: s.meta.simulated,
        warnings: s.meta.warnings.clone(),
    }
}

fn image_infos(s: &Session) -> Vec<ImageInfo> {
    let origin = crate::video::origin_ns(s);
    s.images
        .iter()
        .map(|im| {
            let mut src = crate::video::FrameSource::new(match &im.source {
                crate::session::images::ImageSource::Mcap { path, .. }
                | crate::session::images::ImageSource::Video { path } => path,
            });
            let first = if im.frames.is_empty() {
                Err("no frames".to_string())
            } else {
                crate::video::frame_size(im, &mut src, origin).map_err(|e| e.to_string())
            };
            ImageInfo {
                topic: im.name.clone(),
                schema: im.schema.clone(),
                frames: im.frames.len(),
                rate_hz: im.rate_hz(),
                width: first.as_ref().ok().map(|f| f.0),
                height: first.as_ref().ok().map(|f| f.1),
                error: first.err(),
            }
        })
        .collect()
}

fn track_infos(tracks: &[crate::annotate::Track]) -> Vec<TrackInfo> {
    tracks
        .iter()
        .map(|t| TrackInfo {
            name: t.name.clone(),
            kind: serde_json::to_value(t.kind)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_default(),
            segments: t.segments.len(),
        })
        .collect()
}

fn print_text(i: &SessionInfo) {
    println!("{}", i.path.display());
    let short = i.content_hash.get(..12).unwrap_or(&i.content_hash);
    println!(
        "  id {}   duration {:.2} s   {} messages   sha256 {short}…",
        i.id, i.duration_s, i.message_count
    );
    if let Some(e) = &i.dataset {
        let mut parts = vec![format!("task {}", e.task)];
        if let Some(s) = &e.surgeon {
            parts.push(format!("surgeon {s}"));
        }
        if let Some(s) = e.skill {
            parts.push(format!("skill {s}"));
        }
        if let Some(s) = e.split {
            parts.push(format!("split {}", s.name()));
        }
        if e.simulated {
            parts.push("SIMULATED".into());
        }
        println!("  {}", parts.join("   "));
    } else if i.task.is_some() || i.simulated {
        let mut parts = Vec::new();
        if let Some(t) = &i.task {
            parts.push(format!("task {t}"));
        }
        if let Some(s) = &i.surgeon {
            parts.push(format!("surgeon {s}"));
        }
        if let Some(s) = i.skill {
            parts.push(format!("skill {s}"));
        }
        if i.simulated {
            parts.push("SIMULATED".into());
        }
        println!("  {}   (from the file's metadata)", parts.join("   "));
    }
    println!("  streams:");
    let w = i.streams.iter().map(|s| s.topic.len()).max().unwrap_or(0);
    for s in &i.streams {
        println!(
            "    {:w$}  {:>8} msgs  {:>7.2} Hz  {}  [{}]",
            s.topic,
            s.message_count,
            s.rate_hz,
            if s.schema.is_empty() { "?" } else { &s.schema },
            s.channels.join(", ")
        );
    }
    if !i.images.is_empty() {
        println!("  image streams:");
        let w = i.images.iter().map(|s| s.topic.len()).max().unwrap_or(0);
        for im in &i.images {
            let size = match (im.width, im.height, &im.error) {
                (Some(w), Some(h), _) => format!("{w}×{h}"),
                (_, _, Some(e)) => format!("no frame size: {e}"),
                _ => "?".to_string(),
            };
            println!(
                "    {:w$}  {:>8} frames  {:>7.2} Hz  {}  {size}",
                im.topic, im.frames, im.rate_hz, im.schema
            );
        }
    }
    if !i.groups.is_empty() {
        println!("  groups: {}", i.groups.join(", "));
    }
    if i.annotations.is_empty() {
        println!("  annotations: none");
    } else {
        println!("  annotations:");
        for a in &i.annotations {
            let name = match &a.embedded {
                Some(src) => format!("embedded {src} ({})", a.annotator.as_deref().unwrap_or("?")),
                None => a
                    .path
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
            };
            match &a.error {
                Some(e) => println!("    {name}: cannot load: {e}"),
                None => {
                    let tracks: Vec<String> = a
                        .tracks
                        .iter()
                        .map(|t| format!("{} ({} segments)", t.name, t.segments))
                        .collect();
                    println!("    {name}: {}", tracks.join(", "));
                }
            }
            for w in &a.warnings {
                println!("      warning: {w}");
            }
        }
    }
    for w in &i.warnings {
        println!("  warning: {w}");
    }
}

pub fn run(args: InfoArgs) -> anyhow::Result<()> {
    let files = session_files(&args.paths)?;
    let mut manifests = Manifests::default();
    let mut infos = Vec::new();
    let mut failed = Vec::new();
    for f in &files {
        match load_session(f) {
            Ok(s) => {
                let entry = manifests.entry_for(f);
                let info = describe(f, &s, entry);
                if !args.json {
                    print_text(&info);
                }
                infos.push(info);
            }
            Err(e) => {
                eprintln!("error: {e}");
                failed.push(f.display().to_string());
            }
        }
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&infos)?);
    }
    if !failed.is_empty() {
        bail!(
            "{} of {} sessions could not be loaded: {}",
            failed.len(),
            files.len(),
            failed.join(", ")
        );
    }
    Ok(())
}
