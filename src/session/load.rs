//! Loading a recorded session from a file path.
//!
//! `.mcap` files are read with [`crate::session::mcap::read_mcap`] from a memory map, ROS 1 `.bag` files with
//! [`crate::session::rosbag::read_bag`]; the session gets its id
//! (the file stem), source path, content hash (hex SHA-256 of the file's bytes, which annotation files refer to),
//! the semantic channel groups ([`crate::session::groups`]) and every non-fatal problem as a warning. A file whose
//! channels are all skipped (unsupported encodings, such as rosbag2's `wrong_rmw_test` bag) is an error naming the
//! file and each channel's problem, not an empty session.
//!
//! An annotated MCAP (`surgemark export mcap`) also gives its embedded annotations
//! ([`Session::embedded_annotations`], see [`crate::annotate::embedded`]): its annotation topics are not streams,
//! and an unreadable annotation attachment or message is a warning, not an error.
//!
//! A `surgemark.video` metadata record (an imported JIGSAWS trial, see [`super::mcap::read::VIDEO_METADATA`])
//! gives the session's video streams: frame k of each video at the time of message k of the record's
//! `kinematics_topic`. Only the files' existence is checked here; a video file that is missing, or a topic the
//! file does not have, is a warning and no stream.

use super::groups::find_groups;
use super::mcap::read::read_mcap_first;
use super::mcap::{ReadError, Source, read_mcap};
use super::{Session, SessionMeta};
use crate::annotate::embedded;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// A session file that cannot be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Mcap {
        path: PathBuf,
        #[source]
        source: ReadError,
    },
    /// The file has channels but none of them can be decoded (every one was skipped): there is no session.
    #[error("{path}: none of its {channels} channels can be read: {problems}")]
    Unreadable {
        path: PathBuf,
        channels: usize,
        /// The loader's warnings, one per skipped channel, joined by `; `.
        problems: String,
    },
    #[error("{path}: {source}")]
    Bag {
        path: PathBuf,
        #[source]
        source: crate::session::rosbag::BagError,
    },
    #[error(
        "{path}: unknown session format `{extension}`: surgemark loads `.mcap` (ROS 2, Foxglove) and `.bag` \
         (ROS 1) recordings (import JIGSAWS folders with `surgemark import jigsaws`)"
    )]
    UnknownFormat { path: PathBuf, extension: String },
}

/// Load a session from `path` (an `.mcap` file).
pub fn load_session(path: &Path) -> Result<Session, LoadError> {
    load_session_with_progress(path, &mut |_| {})
}

/// Like [`load_session`], reporting the fraction of the file processed (0..=1) to `progress` as it goes.
pub fn load_session_with_progress(
    path: &Path,
    progress: &mut dyn FnMut(f64),
) -> Result<Session, LoadError> {
    let format = check_extension(path)?;
    let map = map_file(path)?;
    let bytes: &[u8] = map.as_deref().unwrap_or(&[]);
    let src = Source {
        bytes,
        map: map.as_ref(),
    };
    let out = match format {
        Format::Mcap => read_mcap(src, progress).map_err(|source| LoadError::Mcap {
            path: path.to_path_buf(),
            source,
        })?,
        Format::Bag => {
            crate::session::rosbag::read_bag(src, progress).map_err(|source| LoadError::Bag {
                path: path.to_path_buf(),
                source,
            })?
        }
    };
    session_from(path, out)
}

/// How much of a long recording [`load_first`] reads for the first look: 2 minutes.
pub const FIRST_LOOK_NS: u64 = 120_000_000_000;

/// The first `window_ns` of the recording at `path` (the chunks that start in it), for a first look while the
/// whole file loads; `None` when that is not quicker than [`load_session`] (no chunk index, or every chunk starts
/// in the window). The session has no content hash (empty) and ends early; use it for display only.
pub fn load_first(path: &Path, window_ns: u64) -> Result<Option<Session>, LoadError> {
    if check_extension(path)? == Format::Bag {
        // A bag is read whole (its chunk index is not used to skip ahead).
        return Ok(None);
    }
    let map = map_file(path)?;
    let bytes: &[u8] = map.as_deref().unwrap_or(&[]);
    let out = read_mcap_first(
        Source {
            bytes,
            map: map.as_ref(),
        },
        window_ns,
        &mut |_| {},
    )
    .map_err(|source| LoadError::Mcap {
        path: path.to_path_buf(),
        source,
    })?;
    out.map(|out| session_from(path, out)).transpose()
}

/// The file extensions of recordings surgemark loads (lower case).
pub const RECORDING_EXTENSIONS: &[&str] = &["mcap", "bag"];

/// Whether `path` names a recording by its extension (`.mcap`, `.bag`, any case): what folder scans collect.
pub fn is_recording(path: &Path) -> bool {
    path.extension().is_some_and(|x| {
        RECORDING_EXTENSIONS
            .iter()
            .any(|e| x.eq_ignore_ascii_case(e))
    })
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Mcap,
    Bag,
}

/// Only `.mcap` and `.bag` files are sessions.
fn check_extension(path: &Path) -> Result<Format, LoadError> {
    let extension = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match extension.as_str() {
        "mcap" => Ok(Format::Mcap),
        "bag" => Ok(Format::Bag),
        _ => Err(LoadError::UnknownFormat {
            path: path.to_path_buf(),
            extension: if extension.is_empty() {
                "(none)".to_string()
            } else {
                format!(".{extension}")
            },
        }),
    }
}

/// A read-only memory map of the file (`None` for an empty file).
fn map_file(path: &Path) -> Result<Option<memmap2::Mmap>, LoadError> {
    let io = |source| LoadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    if len == 0 {
        return Ok(None);
    }
    // SAFETY: the map is read-only. If another process truncates the file while it is mapped, reads of the
    // lost pages raise SIGBUS; recordings are not modified while being analysed, the same assumption every
    // mmap-based MCAP reader makes.
    Ok(Some(unsafe { memmap2::Mmap::map(&file) }.map_err(io)?))
}

/// The session of what was read from `path`: id (the file stem), groups, metadata, warnings.
fn session_from(path: &Path, out: super::mcap::ReadOutput) -> Result<Session, LoadError> {
    if out.streams.is_empty() && out.images.is_empty() && out.channels > 0 {
        return Err(LoadError::Unreadable {
            path: path.to_path_buf(),
            channels: out.channels,
            problems: out.warnings.join("; "),
        });
    }
    let id = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let groups = find_groups(&out.streams);
    let mut meta = SessionMeta {
        id,
        source: path.to_path_buf(),
        content_hash: out.content_hash,
        warnings: out.warnings,
        ..SessionMeta::default()
    };
    if let Some(m) = out.metadata.get(super::mcap::read::SESSION_METADATA) {
        apply_session_metadata(&mut meta, m);
    }
    let mut images = out.images;
    for im in &mut images {
        if let super::images::ImageSource::Mcap { path: p, .. } = &mut im.source {
            *p = path.to_path_buf();
        }
    }
    if let Some(m) = out.metadata.get(super::mcap::read::VIDEO_METADATA) {
        let (videos, warnings) = video_streams(path, m, &out.streams, &images);
        images.extend(videos);
        meta.warnings.extend(warnings);
    }
    let mut session = Session {
        meta,
        streams: out.streams,
        groups,
        embedded_annotations: Vec::new(),
        images,
    };
    if !out.annotation_attachments.is_empty() || !out.annotation_topics.is_empty() {
        let (found, warnings) = embedded::embedded_annotations(
            path,
            &out.annotation_attachments,
            &out.annotation_topics,
            &out.metadata,
            session.span(),
        );
        session.embedded_annotations = found;
        session.meta.warnings.extend(warnings);
    }
    Ok(session)
}

/// The video streams of a `surgemark.video` record of the file at `path`, and the warnings about the entries that
/// give none. A relative video path is relative to the file's folder. `existing` are the image streams already
/// found: a video with the same name as one of them is not added.
fn video_streams(
    path: &Path,
    m: &std::collections::BTreeMap<String, String>,
    streams: &[super::Stream],
    existing: &[super::images::ImageStream],
) -> (Vec<super::images::ImageStream>, Vec<String>) {
    use super::images::{FrameLoc, FrameRef, ImageSource, ImageStream};
    use super::mcap::read::{VIDEO_METADATA, VIDEO_TOPIC_KEY};
    let cameras: Vec<(&String, &String)> =
        m.iter().filter(|(k, _)| *k != VIDEO_TOPIC_KEY).collect();
    let names = || {
        cameras
            .iter()
            .map(|(k, _)| k.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let Some(topic) = m.get(VIDEO_TOPIC_KEY) else {
        return (
            Vec::new(),
            vec![format!(
                "metadata `{VIDEO_METADATA}` has no `{VIDEO_TOPIC_KEY}`: the videos ({}) have no frame times and \
                 are not shown",
                names()
            )],
        );
    };
    let Some(stream) = streams.iter().find(|s| &s.topic == topic) else {
        return (
            Vec::new(),
            vec![format!(
                "metadata `{VIDEO_METADATA}`: `{VIDEO_TOPIC_KEY}` {topic} is not a topic of the file: the videos \
                 ({}) have no frame times and are not shown",
                names()
            )],
        );
    };
    let dir = path.parent().unwrap_or(Path::new(""));
    let mut out = Vec::new();
    let mut warnings = Vec::new();
    for (name, file) in cameras {
        let video = dir.join(file);
        if existing.iter().any(|im| &im.name == name) {
            warnings.push(format!(
                "metadata `{VIDEO_METADATA}`: the video {name} ({}) has the name of an image topic of the file; \
                 it is not shown",
                video.display()
            ));
        } else if !video.is_file() {
            warnings.push(format!(
                "metadata `{VIDEO_METADATA}`: the {name} video {} is missing; no {name} image stream",
                video.display()
            ));
        } else {
            out.push(ImageStream {
                name: name.clone(),
                schema: super::jigsaws::VIDEO_SCHEMA.to_string(),
                source: ImageSource::Video { path: video },
                frames: stream
                    .timestamps
                    .iter()
                    .enumerate()
                    .map(|(k, &t)| FrameRef {
                        time_ns: t,
                        loc: FrameLoc::VideoFrame(k as u64),
                    })
                    .collect(),
            });
        }
    }
    (out, warnings)
}

/// Task, surgeon, skill and the simulated flag from a `surgemark.session` metadata record. The id stays the file
/// stem (annotation files are named after it); an unknown skill name is a warning.
fn apply_session_metadata(meta: &mut SessionMeta, m: &std::collections::BTreeMap<String, String>) {
    meta.task = m.get("task").filter(|t| !t.is_empty()).cloned();
    meta.surgeon = m.get("surgeon").filter(|t| !t.is_empty()).cloned();
    if let Some(k) = m.get("skill") {
        match crate::session::Skill::parse(k) {
            Some(skill) => meta.skill = Some(skill),
            None => meta.warnings.push(format!(
                "metadata `{}`: unknown skill level `{k}` (expected expert, intermediate or novice)",
                super::mcap::read::SESSION_METADATA
            )),
        }
    }
    meta.simulated = m.get("simulated").is_some_and(|v| v == "true");
}

/// Hex SHA-256 of `bytes`.
pub fn hash_bytes(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// Hex SHA-256 of the file at `path`, read in 1 MiB blocks.
pub fn hash_file(path: &Path) -> std::io::Result<String> {
    use std::io::Read;
    let mut f = std::fs::File::open(path)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(hex::encode(h.finalize()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    #[test]
    fn video_record_problems_are_warnings() {
        let dir = tempfile::tempdir().unwrap();
        let video = dir.path().join("T_B001_capture1.avi");
        std::fs::write(&video, b"only its existence counts here").unwrap();
        let mut stream =
            crate::session::Stream::new("/MTML/measured_cp", "geometry_msgs/msg/PoseStamped");
        stream.timestamps = vec![0, 33_333_333, 66_666_667];
        let streams = vec![stream];
        let file = dir.path().join("T_B001.mcap");
        let record = |pairs: &[(&str, &str)]| -> BTreeMap<String, String> {
            pairs
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect()
        };
        // A relative path is relative to the file's folder; frames are the topic's times.
        let m = record(&[
            ("left", "T_B001_capture1.avi"),
            ("kinematics_topic", "/MTML/measured_cp"),
        ]);
        let (found, warnings) = video_streams(&file, &m, &streams, &[]);
        assert!(warnings.is_empty(), "{warnings:?}");
        assert_eq!(found.len(), 1);
        assert_eq!(
            found[0].source,
            crate::session::images::ImageSource::Video {
                path: video.clone()
            }
        );
        let times: Vec<i64> = found[0].frames.iter().map(|f| f.time_ns).collect();
        assert_eq!(times, vec![0, 33_333_333, 66_666_667]);
        assert_eq!(
            found[0].frames[2].loc,
            crate::session::images::FrameLoc::VideoFrame(2)
        );
        // A name already taken by an image topic.
        let (found2, w) = video_streams(&file, &m, &streams, &found);
        assert!(
            found2.is_empty() && w[0].contains("has the name of an image topic"),
            "{w:?}"
        );
        // No topic key, an unknown topic, a missing file.
        let (f, w) = video_streams(
            &file,
            &record(&[("left", "T_B001_capture1.avi")]),
            &streams,
            &[],
        );
        assert!(f.is_empty());
        assert_eq!(
            w,
            vec![
                "metadata `surgemark.video` has no `kinematics_topic`: the videos (left) have no frame times and \
                 are not shown"
            ]
        );
        let m = record(&[
            ("right", "x.avi"),
            ("kinematics_topic", "/PSM9/measured_cp"),
        ]);
        let (f, w) = video_streams(&file, &m, &streams, &[]);
        assert!(
            f.is_empty() && w[0].contains("/PSM9/measured_cp is not a topic of the file"),
            "{w:?}"
        );
        let m = record(&[
            ("right", "gone.avi"),
            ("kinematics_topic", "/MTML/measured_cp"),
        ]);
        let (f, w) = video_streams(&file, &m, &streams, &[]);
        assert!(f.is_empty());
        assert!(
            w[0].contains("the right video") && w[0].contains("gone.avi is missing"),
            "{w:?}"
        );
    }
}
