//! The in-memory annotation model. The on-disk format (versioned JSON) is documented in `docs/annotation-format.md`.

use serde::{Deserialize, Serialize};

/// Conventional name of the manual surgeme track (vocabulary `jigsaws`).
pub const SURGEME_TRACK: &str = "surgemes";
/// Conventional name of the manual force-state track (vocabulary `force_states`).
pub const FORCE_TRACK: &str = "force_states";

/// One labelled interval `[start_ns, end_ns)` on a track. Segments of one track never overlap.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Segment {
    pub start_ns: i64,
    pub end_ns: i64,
    pub label: String,
}

impl Segment {
    pub fn new(start_ns: i64, end_ns: i64, label: impl Into<String>) -> Self {
        Segment {
            start_ns,
            end_ns,
            label: label.into(),
        }
    }

    pub fn duration_ns(&self) -> i64 {
        self.end_ns - self.start_ns
    }

    pub fn contains(&self, t_ns: i64) -> bool {
        self.start_ns <= t_ns && t_ns < self.end_ns
    }
}

/// What a track holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackKind {
    /// Surgemes / gestures (JIGSAWS vocabulary G1…G15).
    Surgeme,
    /// Force states (idle, interaction, free motion, thread traction).
    ForceState,
    /// A free tier with any labels.
    Free,
}

/// A named track of non-overlapping segments sorted by start time.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Track {
    pub name: String,
    pub kind: TrackKind,
    /// Name of the vocabulary its labels come from (`jigsaws`, `force_states`, or a user vocabulary).
    pub vocabulary: String,
    /// Automatic results are read-only in the TUI.
    #[serde(default)]
    pub read_only: bool,
    pub segments: Vec<Segment>,
    /// An automatic track's confidence per segment, in percent: the mean posterior margin over the
    /// segment's frames (p of its label − p of the next most probable label; below 0 as 0,
    /// `pipeline::assist::segment_confidence`). Empty for manual tracks and models without it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub confidence: Vec<u8>,
}

impl Track {
    pub fn new(name: impl Into<String>, kind: TrackKind, vocabulary: impl Into<String>) -> Self {
        Track {
            name: name.into(),
            kind,
            vocabulary: vocabulary.into(),
            read_only: false,
            segments: Vec::new(),
            confidence: Vec::new(),
        }
    }

    /// Index of the segment covering `t_ns`.
    pub fn segment_at(&self, t_ns: i64) -> Option<usize> {
        let i = self.segments.partition_point(|s| s.start_ns <= t_ns);
        (i > 0 && self.segments[i - 1].contains(t_ns)).then(|| i - 1)
    }

    /// Check the invariants: every segment has start < end, sorted, no overlap.
    /// Returns the index of the first offending segment.
    pub fn check(&self) -> Result<(), usize> {
        for (i, s) in self.segments.iter().enumerate() {
            if s.start_ns >= s.end_ns {
                return Err(i);
            }
            if i > 0 && self.segments[i - 1].end_ns > s.start_ns {
                return Err(i);
            }
        }
        Ok(())
    }
}

/// All tracks of one annotator on one session.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Annotation {
    /// Content hash of the session this annotation belongs to (`SessionMeta::content_hash`).
    pub session_hash: String,
    /// Session id, for humans.
    pub session_id: String,
    pub annotator: String,
    pub tracks: Vec<Track>,
    /// What annotating this session has cost so far (the TUI counts it; `work` in the file).
    #[serde(default, skip_serializing_if = "WorkLog::is_empty")]
    pub work: WorkLog,
}

/// Annotation effort as the TUI measured it, so that a lab can measure its own savings: active
/// time (the gaps between consecutive keys of this session, each counted up to 30 s, so that a
/// pause or a coffee is not work), keys pressed, and annotation changes (edits, undo, redo).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct WorkLog {
    pub active_ms: u64,
    pub keystrokes: u64,
    pub edits: u64,
}

impl WorkLog {
    pub fn is_empty(&self) -> bool {
        *self == WorkLog::default()
    }

    /// Longest gap between two keys still counted as work, in ms.
    pub const IDLE_MS: u64 = 30_000;
}

impl Annotation {
    pub fn new(
        session_id: impl Into<String>,
        session_hash: impl Into<String>,
        annotator: impl Into<String>,
    ) -> Self {
        Annotation {
            session_hash: session_hash.into(),
            session_id: session_id.into(),
            annotator: annotator.into(),
            tracks: Vec::new(),
            work: WorkLog::default(),
        }
    }

    pub fn track(&self, name: &str) -> Option<&Track> {
        self.tracks.iter().find(|t| t.name == name)
    }

    pub fn track_mut(&mut self, name: &str) -> Option<&mut Track> {
        self.tracks.iter_mut().find(|t| t.name == name)
    }

    /// The first track of a kind (e.g. the manual surgeme track).
    pub fn track_of_kind(&self, kind: TrackKind) -> Option<&Track> {
        self.tracks.iter().find(|t| t.kind == kind && !t.read_only)
    }
}
