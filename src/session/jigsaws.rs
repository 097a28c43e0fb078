//! JIGSAWS task folders as the dataset ships them (Gao et al. 2014):
//!
//! ```text
//! Suturing/
//!   kinematics/AllGestures/Suturing_B001.txt   76 space-separated columns per frame, 30 Hz
//!   transcriptions/Suturing_B001.txt           `start end Gk` lines, 1-based inclusive frames
//!   meta_file_Suturing.txt                     trial, skill (N/I/E), GRS total, six GRS item scores
//!   video/Suturing_B001_capture1.avi           left endoscope camera (optional; `_capture2` the right)
//! ```
//!
//! Kinematics columns (1-based): master left 1–19, master right 20–38, patient side 39–57 and 58–76; each block
//! is tool-tip position (3), rotation matrix (9), linear velocity (3), angular velocity (3), gripper angle (1).
//!
//! **Which patient-side block is which hand.** The dataset's readme and its paper disagree on whether 39–57 or
//! 58–76 is the right-hand slave. surgemark decides from the data: a slave follows its master (3:1 motion
//! scaling, a fixed frame rotation), so the speed |v| of each master correlates with the speed of the slave it
//! drives and much less with the other one. [`decide_sides`] computes the four correlations (Pearson, on
//! the speed from the velocity columns) and picks the assignment with the larger sum; a task folder is decided
//! on all its trials together ([`SideEvidence::combine`]), and trials that on their own point the other way are
//! reported. The right-hand slave is written as PSM1 and the left as PSM2 (the dVRK convention), the masters
//! as MTMR and MTML.
//!
//! Frames become timestamps by frame k ↦ (k − 1)/30 s. The rotation matrix is read row-major (R11 R12 R13
//! R21 …) and converted to a unit quaternion for `pose.orientation` (x, y, z, w); the nine raw entries stay
//! available in [`Trial::rows`]. Transcriptions are read with [`crate::annotate::jigsaws`]; a transcription that
//! runs past the last kinematics frame is an error for that trial (the transcription belongs to another trial
//! or the kinematics are truncated), so an import skips it and says why.
//!
//! **Videos.** The readme lists `capture1: left`, `capture2: right`; the kinematics were recorded at the video's
//! frame rate, one row per video frame, so frame k of a video (from 0) is shown at the time of kinematics row k.
//! A trial with `video/<Trial>_capture1.avi` and/or `_capture2.avi` gets image streams `left` / `right`
//! ([`video_streams`]); a missing file is no stream. Loading only looks for the files: a video that cannot be
//! decoded, or that is shorter than the kinematics, gives an error for the frames concerned when they are shown.

use crate::annotate::jigsaws::{FrameClock, JigsawsError, Transcription};
use crate::annotate::{Annotation, SURGEME_TRACK, Track, TrackKind};
use crate::session::images::{FrameLoc, FrameRef, ImageSource, ImageStream};
use crate::session::{Arm, Channel, Session, SessionMeta, Skill, Stream, groups};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Frame rate of the JIGSAWS kinematics.
pub const RATE_HZ: f64 = 30.0;
/// Columns per kinematics row.
pub const COLUMNS: usize = 76;
/// Columns per arm block.
pub const BLOCK: usize = 19;
/// Annotator name of the manual transcriptions shipped with JIGSAWS.
pub const ANNOTATOR: &str = "jigsaws";

/// Errors reading JIGSAWS files; each names the file and, where there is one, the line.
#[derive(Debug, thiserror::Error)]
pub enum JigsawsLoadError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: the kinematics file is empty (no frames)")]
    Empty { path: PathBuf },
    #[error("{path}:{line}: expected {COLUMNS} space-separated numbers, found {found}")]
    Columns {
        path: PathBuf,
        line: usize,
        found: usize,
    },
    #[error("{path}:{line}: column {column} is {text:?}, not a number")]
    Number {
        path: PathBuf,
        line: usize,
        column: usize,
        text: String,
    },
    #[error("{path}:{line}: {message}")]
    Meta {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error(
        "{path}: not a JIGSAWS trial name (expected Task_<user letter><trial number>, e.g. Suturing_B001)"
    )]
    TrialName { path: PathBuf },
    #[error(
        "{dir}: no kinematics/AllGestures folder; point at a JIGSAWS task folder such as .../Suturing"
    )]
    NotTaskFolder { dir: PathBuf },
    #[error(transparent)]
    Transcription(#[from] JigsawsError),
}

/// A JIGSAWS trial name split into its parts: `Knot_Tying_C003` → task `Knot_Tying`, user `C`, trial 3.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrialName {
    pub task: String,
    pub user: String,
    pub number: u32,
}

impl TrialName {
    pub fn parse(name: &str) -> Option<TrialName> {
        let (task, rest) = name.rsplit_once('_')?;
        let split = rest.find(|c: char| c.is_ascii_digit())?;
        let (user, number) = rest.split_at(split);
        if task.is_empty() || user.is_empty() || !user.chars().all(|c| c.is_ascii_alphabetic()) {
            return None;
        }
        Some(TrialName {
            task: task.to_string(),
            user: user.to_string(),
            number: number.parse().ok()?,
        })
    }

    /// The task in surgemark's naming: `Knot_Tying` → `knot_tying`.
    pub fn task_id(&self) -> String {
        self.task.to_ascii_lowercase()
    }
}

/// Read a kinematics file: one row of [`COLUMNS`] numbers per frame. Blank lines are ignored.
pub fn read_kinematics(path: &Path) -> Result<Vec<[f64; COLUMNS]>, JigsawsLoadError> {
    let text = std::fs::read_to_string(path).map_err(|source| JigsawsLoadError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_kinematics(&text, path)
}

/// Parse kinematics text; `path` names it in errors.
pub fn parse_kinematics(text: &str, path: &Path) -> Result<Vec<[f64; COLUMNS]>, JigsawsLoadError> {
    let mut rows = Vec::with_capacity(text.len() / 600);
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let mut row = [0.0; COLUMNS];
        let mut n = 0;
        for (c, field) in line.split_whitespace().enumerate() {
            if c < COLUMNS {
                row[c] = field.parse::<f64>().map_err(|_| JigsawsLoadError::Number {
                    path: path.to_path_buf(),
                    line: i + 1,
                    column: c + 1,
                    text: field.to_string(),
                })?;
            }
            n = c + 1;
        }
        if n != COLUMNS {
            return Err(JigsawsLoadError::Columns {
                path: path.to_path_buf(),
                line: i + 1,
                found: n,
            });
        }
        rows.push(row);
    }
    if rows.is_empty() {
        return Err(JigsawsLoadError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok(rows)
}

/// GRS (global rating score) of a trial: total and the six items (respect for tissue, suture/needle handling,
/// time and motion, flow of operation, overall performance, quality of final product).
#[derive(Debug, Clone, PartialEq)]
pub struct MetaRow {
    pub trial: String,
    pub skill: Skill,
    pub grs_total: f64,
    pub grs_items: Vec<f64>,
}

/// Names of the GRS items in the meta file's order.
pub const GRS_ITEMS: [&str; 6] = [
    "grs_respect_for_tissue",
    "grs_suture_needle_handling",
    "grs_time_and_motion",
    "grs_flow_of_operation",
    "grs_overall_performance",
    "grs_quality_of_final_product",
];

/// Read a `meta_file_<Task>.txt`: whitespace-separated (tabs in the release, sometimes several), blank lines
/// ignored; a row needs the trial name and the skill letter, the scores are optional.
pub fn read_meta(path: &Path) -> Result<Vec<MetaRow>, JigsawsLoadError> {
    let text = std::fs::read_to_string(path).map_err(|source| JigsawsLoadError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_meta(&text, path)
}

/// Parse the text of a `meta_file_<Task>.txt`; `path` names it in errors.
pub fn parse_meta(text: &str, path: &Path) -> Result<Vec<MetaRow>, JigsawsLoadError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.is_empty() {
            continue;
        }
        let err = |message: String| JigsawsLoadError::Meta {
            path: path.to_path_buf(),
            line: i + 1,
            message,
        };
        if f.len() < 2 {
            return Err(err(format!(
                "expected `trial skill GRS…`, found {:?}",
                line.trim()
            )));
        }
        let skill = Skill::parse(f[1])
            .ok_or_else(|| err(format!("skill {:?} of {} is not N, I or E", f[1], f[0])))?;
        let mut scores = Vec::new();
        for (k, s) in f[2..].iter().enumerate() {
            scores.push(s.parse::<f64>().map_err(|_| {
                err(format!(
                    "score {} of {} is {s:?}, not a number",
                    k + 1,
                    f[0]
                ))
            })?);
        }
        out.push(MetaRow {
            trial: f[0].to_string(),
            skill,
            grs_total: scores.first().copied().unwrap_or(f64::NAN),
            grs_items: scores.into_iter().skip(1).collect(),
        });
    }
    Ok(out)
}

/// Which patient-side block is the right-hand slave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sides {
    /// Columns 58–76 are the right-hand slave (PSM1), 39–57 the left (PSM2) — the readme's reading.
    RightIsSecond,
    /// Columns 39–57 are the right-hand slave (PSM1), 58–76 the left (PSM2).
    RightIsFirst,
}

impl Sides {
    /// First column (0-based) of the right-hand and left-hand slave blocks.
    pub fn slave_blocks(self) -> (usize, usize) {
        match self {
            Sides::RightIsSecond => (3 * BLOCK, 2 * BLOCK),
            Sides::RightIsFirst => (2 * BLOCK, 3 * BLOCK),
        }
    }
}

/// Correlations of master and slave speeds: `corr[m][s]` for master m (0 left, 1 right) and slave block s
/// (0 = columns 39–57, 1 = 58–76).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SideEvidence {
    pub corr: [[f64; 2]; 2],
    pub frames: usize,
}

impl SideEvidence {
    /// Support for "58–76 is the right hand": corr(MR, S2) + corr(ML, S1) − corr(MR, S1) − corr(ML, S2).
    pub fn margin(&self) -> f64 {
        self.corr[1][1] + self.corr[0][0] - self.corr[1][0] - self.corr[0][1]
    }

    pub fn sides(&self) -> Sides {
        if self.margin() >= 0.0 {
            Sides::RightIsSecond
        } else {
            Sides::RightIsFirst
        }
    }

    /// Frame-weighted combination of several trials' evidence.
    pub fn combine(all: &[SideEvidence]) -> Option<SideEvidence> {
        let n: usize = all.iter().map(|e| e.frames).sum();
        if n == 0 {
            return None;
        }
        let mut corr = [[0.0; 2]; 2];
        for e in all {
            for (m, row) in corr.iter_mut().enumerate() {
                for (s, c) in row.iter_mut().enumerate() {
                    *c += e.corr[m][s] * e.frames as f64 / n as f64;
                }
            }
        }
        Some(SideEvidence { corr, frames: n })
    }
}

/// Speed |v| of the block starting at 0-based column `b` (linear velocity at b+12..b+15).
fn speed(rows: &[[f64; COLUMNS]], b: usize) -> Vec<f64> {
    rows.iter()
        .map(|r| (r[b + 12].powi(2) + r[b + 13].powi(2) + r[b + 14].powi(2)).sqrt())
        .collect()
}

fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let pairs: Vec<(f64, f64)> = a
        .iter()
        .zip(b)
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .map(|(&x, &y)| (x, y))
        .collect();
    let n = pairs.len() as f64;
    if n < 3.0 {
        return 0.0;
    }
    let (ma, mb) = pairs
        .iter()
        .fold((0.0, 0.0), |(sa, sb), (x, y)| (sa + x / n, sb + y / n));
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in &pairs {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    if saa <= 0.0 || sbb <= 0.0 {
        0.0
    } else {
        sab / (saa * sbb).sqrt()
    }
}

/// Correlate each master's speed with each slave block's speed.
pub fn decide_sides(rows: &[[f64; COLUMNS]]) -> SideEvidence {
    let masters = [speed(rows, 0), speed(rows, BLOCK)];
    let slaves = [speed(rows, 2 * BLOCK), speed(rows, 3 * BLOCK)];
    let mut corr = [[0.0; 2]; 2];
    for m in 0..2 {
        for s in 0..2 {
            corr[m][s] = pearson(&masters[m], &slaves[s]);
        }
    }
    SideEvidence {
        corr,
        frames: rows.len(),
    }
}

/// Rotation matrix (row-major) → unit quaternion, re-orthonormalised (the recorded matrices are not exactly
/// orthonormal).
pub fn rotation_to_quaternion(r: &[f64]) -> UnitQuaternion<f64> {
    let m = Matrix3::new(r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8]);
    if !m.iter().all(|x| x.is_finite()) {
        return UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            f64::NAN,
            f64::NAN,
            f64::NAN,
            f64::NAN,
        ));
    }
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_eps(
        &m,
        1e-12,
        100,
        Rotation3::identity(),
    ))
}

/// The timestamps of `n` frames: frame k (1-based) at (k − 1)/30 s.
pub fn frame_times(n: usize) -> Vec<i64> {
    (0..n)
        .map(|k| (k as f64 * 1e9 / RATE_HZ).round() as i64)
        .collect()
}

/// The session of one trial's kinematics, with dVRK topic names.
pub fn session_from_rows(id: &str, rows: &[[f64; COLUMNS]], sides: Sides) -> Session {
    let ts = frame_times(rows.len());
    let (right, left) = sides.slave_blocks();
    let arms = [
        (Arm::MTML, 0, "gripper"),
        (Arm::MTMR, BLOCK, "gripper"),
        (Arm::PSM1, right, "jaw"),
        (Arm::PSM2, left, "jaw"),
    ];
    let mut streams = Vec::new();
    for (arm, b, jaw) in arms {
        let col = |c: usize| rows.iter().map(|r| r[b + c]).collect::<Vec<f64>>();
        let q: Vec<UnitQuaternion<f64>> = rows
            .iter()
            .map(|r| rotation_to_quaternion(&r[b + 3..b + 12]))
            .collect();
        let qc = |f: fn(&UnitQuaternion<f64>) -> f64| q.iter().map(f).collect::<Vec<f64>>();
        let mk = |topic: String, schema: &str, ch: Vec<(&str, Vec<f64>)>| {
            let mut s = Stream::new(topic, schema);
            s.timestamps = ts.clone();
            s.channels = ch
                .into_iter()
                .map(|(name, values)| Channel {
                    name: name.into(),
                    values,
                })
                .collect();
            s
        };
        streams.push(mk(
            format!("/{arm}/measured_cp"),
            "geometry_msgs/msg/PoseStamped",
            vec![
                ("pose.position.x", col(0)),
                ("pose.position.y", col(1)),
                ("pose.position.z", col(2)),
                ("pose.orientation.x", qc(|q| q.coords.x)),
                ("pose.orientation.y", qc(|q| q.coords.y)),
                ("pose.orientation.z", qc(|q| q.coords.z)),
                ("pose.orientation.w", qc(|q| q.coords.w)),
            ],
        ));
        streams.push(mk(
            format!("/{arm}/measured_cv"),
            "geometry_msgs/msg/TwistStamped",
            vec![
                ("twist.linear.x", col(12)),
                ("twist.linear.y", col(13)),
                ("twist.linear.z", col(14)),
                ("twist.angular.x", col(15)),
                ("twist.angular.y", col(16)),
                ("twist.angular.z", col(17)),
            ],
        ));
        streams.push(mk(
            format!("/{arm}/{jaw}/measured_js"),
            "sensor_msgs/msg/JointState",
            vec![("position[0]", col(18))],
        ));
    }
    let groups = groups::find_groups(&streams);
    Session {
        meta: SessionMeta {
            id: id.to_string(),
            ..Default::default()
        },
        streams,
        groups,
        embedded_annotations: Vec::new(),
        images: Vec::new(),
    }
}

/// The cameras of a JIGSAWS trial: image stream name and video file suffix (the dataset's readme:
/// `capture1: left`, `capture2: right`).
pub const CAMERAS: [(&str, &str); 2] = [("left", "_capture1.avi"), ("right", "_capture2.avi")];

/// Schema name of an image stream read from a video file.
pub const VIDEO_SCHEMA: &str = "video";

/// The image streams of trial `trial`'s videos in `video_dir` ([`CAMERAS`]), one frame per kinematics row at
/// `times` (frame k at `times[k]`). A camera without its file has no stream. Nothing is decoded here.
pub fn video_streams(video_dir: &Path, trial: &str, times: &[i64]) -> Vec<ImageStream> {
    CAMERAS
        .iter()
        .filter_map(|(camera, suffix)| {
            let path = video_dir.join(format!("{trial}{suffix}"));
            path.is_file().then(|| ImageStream {
                name: camera.to_string(),
                schema: VIDEO_SCHEMA.to_string(),
                // Absolute, so an imported session names the file wherever it is opened from.
                source: ImageSource::Video {
                    path: std::path::absolute(&path).unwrap_or(path),
                },
                frames: times
                    .iter()
                    .enumerate()
                    .map(|(k, &t)| FrameRef {
                        time_ns: t,
                        loc: FrameLoc::VideoFrame(k as u64),
                    })
                    .collect(),
            })
        })
        .collect()
}

/// The frame count an AVI file's main header declares (`avih.dwTotalFrames`, the fifth 32-bit
/// word of the header that opens the `hdrl` list: OpenDML AVI 1.02, Microsoft "AVI RIFF File
/// Reference"). `None` when the file is not a RIFF AVI with that header first (a 20 000-byte
/// junk file, an MP4, a truncated file). Reads 64 bytes; no decoder needed.
pub fn avi_frame_count(path: &Path) -> Option<u64> {
    use std::io::Read;
    let mut head = [0u8; 64];
    let mut f = std::fs::File::open(path).ok()?;
    f.read_exact(&mut head).ok()?;
    let tag = |at: usize, want: &[u8; 4]| &head[at..at + 4] == want;
    let header = [
        (0, b"RIFF"),
        (8, b"AVI "),
        (12, b"LIST"),
        (20, b"hdrl"),
        (24, b"avih"),
    ];
    if !header.iter().all(|(at, want)| tag(*at, want)) {
        return None;
    }
    // avih: chunk id (24), size (28), then dwMicroSecPerFrame, dwMaxBytesPerSec,
    // dwPaddingGranularity, dwFlags, dwTotalFrames (48).
    Some(u32::from_le_bytes(head[48..52].try_into().ok()?) as u64)
}

/// The frame size an AVI file's main header declares (`avih.dwWidth`, `avih.dwHeight`: the ninth and tenth
/// 32-bit words of the header, as for [`avi_frame_count`]). `None` when the file is not a RIFF AVI with that
/// header first or declares a zero size. Reads 72 bytes; no decoder needed.
pub fn avi_frame_size(path: &Path) -> Option<(u32, u32)> {
    use std::io::Read;
    avi_frame_count(path)?;
    let mut head = [0u8; 72];
    std::fs::File::open(path).ok()?.read_exact(&mut head).ok()?;
    let word = |at: usize| u32::from_le_bytes([head[at], head[at + 1], head[at + 2], head[at + 3]]);
    let (w, h) = (word(64), word(68));
    (w > 0 && h > 0).then_some((w, h))
}

/// When a trial's video and kinematics cannot be the same recording: the video's declared frame
/// count differs from the kinematics rows by more than 2 s at 30 Hz or 5 % of the rows, whichever
/// is more. (In the 102 trials of the real JIGSAWS release with both, the two counts differ by
/// 0–20 frames, the video always the longer, except Knot_Tying_F005: kinematics 1849 rows, video
/// 1379 frames, and its tool speeds do not follow the video's motion at any lag —
/// docs/segmentation.md.) The transcriptions were made on the videos, so such a trial's labels
/// cannot be placed on its kinematics.
pub fn video_mismatch(rows: usize, video_frames: u64) -> bool {
    let tolerance = (2.0 * RATE_HZ).max(0.05 * rows as f64);
    (video_frames as f64 - rows as f64).abs() > tolerance
}

/// One loaded trial.
#[derive(Debug, Clone)]
pub struct Trial {
    pub name: String,
    pub parsed: TrialName,
    /// The raw kinematics rows (all 76 columns, rotation matrices included).
    pub rows: Vec<[f64; COLUMNS]>,
    pub session: Session,
    /// The manual surgeme annotation from `transcriptions/`, when the trial has one.
    pub annotation: Option<Annotation>,
    pub meta: Option<MetaRow>,
    /// This trial's own side evidence (the folder's decision may differ).
    pub evidence: SideEvidence,
    pub warnings: Vec<String>,
}

/// A trial that could not be loaded, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skipped {
    pub trial: String,
    pub reason: String,
}

/// A loaded task folder.
#[derive(Debug, Clone)]
pub struct TaskLoad {
    pub dir: PathBuf,
    pub trials: Vec<Trial>,
    pub skipped: Vec<Skipped>,
    /// The folder's side decision and the evidence it rests on (None when no trial loaded).
    pub evidence: Option<SideEvidence>,
    pub sides: Sides,
    pub warnings: Vec<String>,
}

/// Load one trial from its kinematics file (and its transcription, when given) with the given sides.
pub fn load_trial(
    kinematics: &Path,
    transcription: Option<&Path>,
    sides: Sides,
) -> Result<Trial, JigsawsLoadError> {
    let name = kinematics
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let parsed = TrialName::parse(&name).ok_or_else(|| JigsawsLoadError::TrialName {
        path: kinematics.to_path_buf(),
    })?;
    let rows = read_kinematics(kinematics)?;
    let evidence = decide_sides(&rows);
    let mut session = session_from_rows(&name, &rows, sides);
    session.meta.task = Some(parsed.task_id());
    session.meta.surgeon = Some(parsed.user.clone());
    session.meta.source = kinematics.to_path_buf();
    let mut warnings = Vec::new();
    let annotation = match transcription {
        Some(p) => {
            let t = Transcription::read(p)?;
            t.check_frames(rows.len(), p)?;
            let mut track = Track::new(SURGEME_TRACK, TrackKind::Surgeme, "jigsaws");
            track.segments = t.to_segments(FrameClock::Rate(RATE_HZ), p)?;
            if let (Some(first), Some(last)) = (track.segments.first(), track.segments.last()) {
                let end = frame_times(rows.len() + 1)[rows.len()];
                if first.start_ns > 0 || last.end_ns < end {
                    warnings.push(format!(
                        "labelled from {:.2} s to {:.2} s of {:.2} s (the rest is unlabelled)",
                        first.start_ns as f64 * 1e-9,
                        last.end_ns as f64 * 1e-9,
                        end as f64 * 1e-9
                    ));
                }
                let gaps = track
                    .segments
                    .windows(2)
                    .filter(|w| w[1].start_ns > w[0].end_ns)
                    .count();
                if gaps > 0 {
                    warnings.push(format!("{gaps} unlabelled gap(s) between segments"));
                }
            }
            let mut a = Annotation::new(name.clone(), String::new(), ANNOTATOR);
            a.tracks.push(track);
            Some(a)
        }
        None => None,
    };
    Ok(Trial {
        name,
        parsed,
        rows,
        session,
        annotation,
        meta: None,
        evidence,
        warnings,
    })
}

/// Trial names in a folder: the stems of its `.txt` files.
fn stems(dir: &Path) -> BTreeMap<String, PathBuf> {
    let mut out = BTreeMap::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            let p = e.path();
            if p.extension().is_some_and(|x| x == "txt")
                && p.is_file()
                && let Some(s) = p.file_stem()
            {
                out.insert(s.to_string_lossy().into_owned(), p);
            }
        }
    }
    out
}

/// Load a task folder. Sides are decided from the data of all trials that load (see the module docs) unless
/// `sides` forces them. Trials that cannot be loaded are listed in `skipped` with the reason. A trial's videos in
/// `video/` become its session's image streams ([`video_streams`]).
pub fn load_task(dir: &Path, sides: Option<Sides>) -> Result<TaskLoad, JigsawsLoadError> {
    load_task_with(dir, sides, false)
}

/// [`load_task`], and what to do with an annotated trial whose video does not match its kinematics
/// ([`video_mismatch`]): skip it, named with both frame counts (`keep_mismatched` false, what
/// `import jigsaws` does), or load it with a warning.
pub fn load_task_with(
    dir: &Path,
    sides: Option<Sides>,
    keep_mismatched: bool,
) -> Result<TaskLoad, JigsawsLoadError> {
    let kin_dir = dir.join("kinematics").join("AllGestures");
    if !kin_dir.is_dir() {
        return Err(JigsawsLoadError::NotTaskFolder {
            dir: dir.to_path_buf(),
        });
    }
    let kin = stems(&kin_dir);
    let tra = stems(&dir.join("transcriptions"));
    let mut warnings = Vec::new();
    let mut skipped = Vec::new();
    // The meta file: meta_file_<Task>.txt (any meta_file_*.txt in the folder).
    let mut meta: BTreeMap<String, MetaRow> = BTreeMap::new();
    let meta_path = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            p.file_name().is_some_and(|n| {
                n.to_string_lossy().starts_with("meta_file_")
                    && n.to_string_lossy().ends_with(".txt")
            })
        });
    match &meta_path {
        Some(p) => {
            for row in read_meta(p)? {
                meta.insert(row.trial.clone(), row);
            }
        }
        None => warnings.push(format!(
            "{}: no meta_file_<Task>.txt; skill levels and GRS scores are unknown",
            dir.display()
        )),
    }
    for t in meta.keys() {
        if !kin.contains_key(t) {
            skipped.push(Skipped {
                trial: t.clone(),
                reason: format!(
                    "listed in the meta file but {} has no {t}.txt",
                    kin_dir.display()
                ),
            });
        }
    }
    for t in tra.keys() {
        if !kin.contains_key(t) {
            skipped.push(Skipped {
                trial: t.clone(),
                reason: format!(
                    "has a transcription but no kinematics file in {}",
                    kin_dir.display()
                ),
            });
        }
    }
    // First pass with the readme's reading; the decision only relabels the slave blocks afterwards.
    let mut trials = Vec::new();
    for (name, path) in &kin {
        match load_trial(
            path,
            tra.get(name).map(|p| p.as_path()),
            Sides::RightIsSecond,
        ) {
            Ok(mut t) => {
                // A transcription timed on a video that is not this recording's.
                let mismatch = CAMERAS.iter().find_map(|(_, suffix)| {
                    let video = dir.join("video").join(format!("{name}{suffix}"));
                    let frames = avi_frame_count(&video)?;
                    video_mismatch(t.rows.len(), frames).then_some((video, frames))
                });
                if let (Some((video, frames)), Some(_)) = (&mismatch, &t.annotation) {
                    let what = format!(
                        "its kinematics have {} rows but {} declares {frames} frames: the transcription, \
                         made on the video, cannot be placed on these kinematics",
                        t.rows.len(),
                        video.display()
                    );
                    if !keep_mismatched {
                        skipped.push(Skipped {
                            trial: name.clone(),
                            reason: format!("{what} (--keep-mismatched imports it anyway)"),
                        });
                        continue;
                    }
                    t.warnings.push(what);
                }
                if !tra.contains_key(name) {
                    t.warnings.push("no transcription: not annotated".into());
                }
                t.meta = meta.get(name).cloned();
                match &t.meta {
                    Some(m) => t.session.meta.skill = Some(m.skill),
                    None => t
                        .warnings
                        .push("not in the meta file: skill unknown".into()),
                }
                trials.push(t);
            }
            Err(e) => skipped.push(Skipped {
                trial: name.clone(),
                reason: e.to_string(),
            }),
        }
    }
    let evidence = SideEvidence::combine(&trials.iter().map(|t| t.evidence).collect::<Vec<_>>());
    let decided = sides.unwrap_or_else(|| evidence.map_or(Sides::RightIsSecond, |e| e.sides()));
    for t in &mut trials {
        if decided != Sides::RightIsSecond {
            let mut s = session_from_rows(&t.name, &t.rows, decided);
            s.meta = t.session.meta.clone();
            t.session = s;
        }
        t.session.images = video_streams(&dir.join("video"), &t.name, &frame_times(t.rows.len()));
        if sides.is_none() && t.evidence.sides() != decided {
            t.warnings.push(format!(
                "on its own this trial's master/slave speed correlations point to the other slave assignment \
                 (margin {:.2}); the folder's decision was used",
                t.evidence.margin()
            ));
        }
    }
    Ok(TaskLoad {
        dir: dir.to_path_buf(),
        trials,
        skipped,
        evidence,
        sides: decided,
        warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn avi_header_gives_frame_count_and_size() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("a.avi");
        let mut h = vec![0u8; 72];
        h[0..4].copy_from_slice(b"RIFF");
        h[8..12].copy_from_slice(b"AVI ");
        h[12..16].copy_from_slice(b"LIST");
        h[20..24].copy_from_slice(b"hdrl");
        h[24..28].copy_from_slice(b"avih");
        h[48..52].copy_from_slice(&1379u32.to_le_bytes());
        h[64..68].copy_from_slice(&640u32.to_le_bytes());
        h[68..72].copy_from_slice(&480u32.to_le_bytes());
        std::fs::write(&path, &h).expect("write");
        assert_eq!(avi_frame_count(&path), Some(1379));
        assert_eq!(avi_frame_size(&path), Some((640, 480)));
        // A zero size, a short file and a file that is not an AVI have none.
        h[64..68].copy_from_slice(&0u32.to_le_bytes());
        std::fs::write(&path, &h).expect("write");
        assert_eq!(avi_frame_size(&path), None);
        std::fs::write(&path, &h[..60]).expect("write");
        assert_eq!(avi_frame_size(&path), None);
        std::fs::write(&path, vec![7u8; 200]).expect("write");
        assert_eq!(avi_frame_size(&path), None);
    }

    #[test]
    fn trial_names() {
        let t = TrialName::parse("Knot_Tying_C003").unwrap();
        assert_eq!(
            (t.task.as_str(), t.user.as_str(), t.number),
            ("Knot_Tying", "C", 3)
        );
        assert_eq!(t.task_id(), "knot_tying");
        assert!(TrialName::parse("Suturing").is_none());
        assert!(TrialName::parse("Suturing_001").is_none());
    }

    #[test]
    fn rotation_matrix_to_quaternion() {
        let q = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        let m = q.to_rotation_matrix();
        let r: Vec<f64> = (0..3)
            .flat_map(|i| (0..3).map(move |j| (i, j)))
            .map(|(i, j)| m[(i, j)])
            .collect();
        let back = rotation_to_quaternion(&r);
        assert!(back.angle_to(&q) < 1e-9);
    }

    #[test]
    fn wrong_column_count_names_line() {
        let row = vec!["0.5"; COLUMNS].join(" ");
        let text = format!("{row}\n{row}\n{}\n", vec!["0.5"; 75].join(" "));
        let e = parse_kinematics(&text, Path::new("k.txt"))
            .unwrap_err()
            .to_string();
        assert_eq!(e, "k.txt:3: expected 76 space-separated numbers, found 75");
        let bad = format!("{row}\n{} x\n", vec!["1"; 75].join(" "));
        let e = parse_kinematics(&bad, Path::new("k.txt"))
            .unwrap_err()
            .to_string();
        assert_eq!(e, "k.txt:2: column 76 is \"x\", not a number");
        let e = parse_kinematics("\n\n", Path::new("k.txt"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("empty"), "{e}");
    }
}
