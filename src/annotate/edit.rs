//! Editing operations on an [`Annotation`], each a pure value ([`Edit`], serde) so that the journal can store it.
//!
//! Segments of a track stay exclusive: an inserted segment splits or trims whatever it overlaps, boundaries never
//! move past a neighbour, no segment ever becomes empty. Every edit is turned into a [`Change`] — which segments of
//! which track were replaced by which — and a change can be reverted exactly, which is what undo does
//! ([`super::history::History`]). A change touches one contiguous run of segments, so applying and reverting it
//! costs a `Vec::splice` of that run, not a copy of the track.

use super::model::{Annotation, Segment, Track};
use serde::{Deserialize, Serialize};
use std::fmt;

/// Which neighbour to merge with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Neighbour {
    Previous,
    Next,
}

/// One editing operation. Tracks are named, segments are addressed by their index in the track (sorted by time).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub enum Edit {
    /// Insert a segment; the segments it overlaps are trimmed, split or removed.
    Insert { track: String, segment: Segment },
    /// Split the segment covering `at_ns` into `[start, at_ns)` and `[at_ns, end)`, both with its label.
    Split { track: String, at_ns: i64 },
    /// Merge segment `index` with a neighbour; the result spans both (and the gap between them) and keeps the
    /// label of segment `index`.
    Merge {
        track: String,
        index: usize,
        with: Neighbour,
    },
    /// Move the boundary at `at_ns` (a segment start or end) to `to_ns`. A boundary shared by two adjacent
    /// segments moves both; a free edge moves one. The move is clamped so that it never passes a neighbour and
    /// never leaves a segment empty; it is an error only when the boundary cannot move at all.
    MoveBoundary {
        track: String,
        at_ns: i64,
        to_ns: i64,
    },
    /// Set the start of segment `index`; segments the new extent overlaps are trimmed or removed.
    SetStart {
        track: String,
        index: usize,
        start_ns: i64,
    },
    /// Set the end of segment `index`; segments the new extent overlaps are trimmed or removed.
    SetEnd {
        track: String,
        index: usize,
        end_ns: i64,
    },
    /// Delete segment `index` (leaving a gap).
    Delete { track: String, index: usize },
    /// Give segment `index` another label.
    Relabel {
        track: String,
        index: usize,
        label: String,
    },
    /// Replace all segments of a track (e.g. "accept all automatic segments" into the manual track).
    ReplaceSegments {
        track: String,
        segments: Vec<Segment>,
    },
    /// Add a track at the end (its name must be new).
    AddTrack { track: Track },
    /// Remove a track (read-only tracks may be removed: that discards automatic results).
    RemoveTrack { track: String },
    /// Replace every track at once (an import): one edit, so one journal line — a crash leaves the
    /// old annotation or the new one, never half of each. Names must be unique and non-empty.
    ReplaceTracks { tracks: Vec<Track> },
}

impl Edit {
    /// The track the edit is about.
    pub fn track_name(&self) -> &str {
        match self {
            Edit::Insert { track, .. }
            | Edit::Split { track, .. }
            | Edit::Merge { track, .. }
            | Edit::MoveBoundary { track, .. }
            | Edit::SetStart { track, .. }
            | Edit::SetEnd { track, .. }
            | Edit::Delete { track, .. }
            | Edit::Relabel { track, .. }
            | Edit::ReplaceSegments { track, .. }
            | Edit::RemoveTrack { track } => track,
            Edit::AddTrack { track } => &track.name,
            Edit::ReplaceTracks { tracks } => tracks.first().map_or("", |t| t.name.as_str()),
        }
    }

    /// A short description for a status bar ("insert G2 on surgemes").
    pub fn describe(&self) -> String {
        match self {
            Edit::Insert { track, segment } => format!("insert {} on {track}", segment.label),
            Edit::Split { track, at_ns } => format!("split {track} at {}", fmt_s(*at_ns)),
            Edit::Merge { track, index, with } => {
                let w = match with {
                    Neighbour::Previous => "previous",
                    Neighbour::Next => "next",
                };
                format!("merge segment {index} of {track} with the {w}")
            }
            Edit::MoveBoundary { track, to_ns, .. } => {
                format!("move boundary on {track} to {}", fmt_s(*to_ns))
            }
            Edit::SetStart { track, index, .. } => {
                format!("set start of segment {index} of {track}")
            }
            Edit::SetEnd { track, index, .. } => format!("set end of segment {index} of {track}"),
            Edit::Delete { track, index } => format!("delete segment {index} of {track}"),
            Edit::Relabel { track, label, .. } => format!("relabel to {label} on {track}"),
            Edit::ReplaceSegments { track, segments } => {
                format!("replace {track} with {} segments", segments.len())
            }
            Edit::AddTrack { track } => format!("add track {}", track.name),
            Edit::RemoveTrack { track } => format!("remove track {track}"),
            Edit::ReplaceTracks { tracks } => format!("replace all tracks by {}", tracks.len()),
        }
    }
}

/// Seconds with millisecond precision, for messages.
fn fmt_s(ns: i64) -> String {
    format!("{:.3} s", ns as f64 * 1e-9)
}

/// Why an edit was refused. The annotation is unchanged after an error.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EditError {
    #[error("there is no track named {0:?}")]
    NoTrack(String),
    #[error(
        "track {0:?} is read-only (automatic results); copy its segments into a manual track to edit them"
    )]
    ReadOnly(String),
    #[error("track {track:?} has no segment {index} (it has {len})")]
    NoSegment {
        track: String,
        index: usize,
        len: usize,
    },
    #[error("no segment of track {track:?} covers {}", fmt_s(*at_ns))]
    NothingAt { track: String, at_ns: i64 },
    #[error("{} is already a boundary of track {track:?}; split inside a segment", fmt_s(*at_ns))]
    AlreadyBoundary { track: String, at_ns: i64 },
    #[error("no segment of track {track:?} starts or ends at {}", fmt_s(*at_ns))]
    NoBoundary { track: String, at_ns: i64 },
    #[error("the boundary at {} on track {track:?} cannot move that way: {reason}", fmt_s(*at_ns))]
    BoundaryStuck {
        track: String,
        at_ns: i64,
        reason: String,
    },
    #[error("a segment must end after it starts: [{start_ns}, {end_ns}) ns is empty or reversed")]
    Empty { start_ns: i64, end_ns: i64 },
    #[error("segment {index} of track {track:?} has no {neighbour} neighbour to merge with")]
    NoNeighbour {
        track: String,
        index: usize,
        neighbour: &'static str,
    },
    #[error("labels must not be empty")]
    EmptyLabel,
    #[error("a track named {0:?} exists already; pick another name")]
    DuplicateTrack(String),
    #[error("track names must not be empty")]
    EmptyTrackName,
    #[error("segments for track {track:?} are invalid at segment {index}: {reason}")]
    BadSegments {
        track: String,
        index: usize,
        reason: &'static str,
    },
}

/// What an edit did, precisely enough to revert it or do it again.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Change {
    /// Segments `at .. at + removed.len()` of track `track` were replaced by `inserted`.
    Splice {
        track: usize,
        at: usize,
        removed: Vec<Segment>,
        inserted: Vec<Segment>,
    },
    /// A track was inserted at `index`.
    TrackAdded { index: usize, track: Track },
    /// The track at `index` was removed.
    TrackRemoved { index: usize, track: Track },
    /// Every track was replaced: `removed` were the tracks before, `inserted` after.
    TracksReplaced {
        removed: Vec<Track>,
        inserted: Vec<Track>,
    },
}

impl Change {
    /// Do the change (on the state it was computed for, or the state its revert returned to).
    pub fn apply(&self, a: &mut Annotation) {
        match self {
            Change::Splice {
                track,
                at,
                removed,
                inserted,
            } => {
                a.tracks[*track]
                    .segments
                    .splice(*at..*at + removed.len(), inserted.iter().cloned());
            }
            Change::TrackAdded { index, track } => a.tracks.insert(*index, track.clone()),
            Change::TrackRemoved { index, .. } => {
                a.tracks.remove(*index);
            }
            Change::TracksReplaced { inserted, .. } => a.tracks = inserted.clone(),
        }
    }

    /// Undo the change (on the state right after it was applied).
    pub fn revert(&self, a: &mut Annotation) {
        match self {
            Change::Splice {
                track,
                at,
                removed,
                inserted,
            } => {
                a.tracks[*track]
                    .segments
                    .splice(*at..*at + inserted.len(), removed.iter().cloned());
            }
            Change::TrackAdded { index, .. } => {
                a.tracks.remove(*index);
            }
            Change::TrackRemoved { index, track } => a.tracks.insert(*index, track.clone()),
            Change::TracksReplaced { removed, .. } => a.tracks = removed.clone(),
        }
    }
}

impl fmt::Display for Edit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.describe())
    }
}

fn track_index(a: &Annotation, name: &str) -> Result<usize, EditError> {
    a.tracks
        .iter()
        .position(|t| t.name == name)
        .ok_or_else(|| EditError::NoTrack(name.to_string()))
}

fn writable(a: &Annotation, name: &str) -> Result<usize, EditError> {
    let i = track_index(a, name)?;
    if a.tracks[i].read_only {
        return Err(EditError::ReadOnly(name.to_string()));
    }
    Ok(i)
}

fn segment(t: &Track, index: usize) -> Result<&Segment, EditError> {
    t.segments.get(index).ok_or_else(|| EditError::NoSegment {
        track: t.name.clone(),
        index,
        len: t.segments.len(),
    })
}

fn check_segment(s: &Segment) -> Result<(), EditError> {
    if s.start_ns >= s.end_ns {
        return Err(EditError::Empty {
            start_ns: s.start_ns,
            end_ns: s.end_ns,
        });
    }
    if s.label.is_empty() {
        return Err(EditError::EmptyLabel);
    }
    Ok(())
}

/// The splice that puts `new` into `segs` with segment `skip` (if any) removed first: overlapped segments are
/// trimmed, split or dropped. `skip` must lie inside or next to the overlapped run (true for set start/end).
fn overwrite(segs: &[Segment], track: usize, skip: Option<usize>, new: Segment) -> Change {
    // First index whose end is after new.start; first index whose start is at or after new.end.
    let mut lo = segs.partition_point(|s| s.end_ns <= new.start_ns);
    let mut hi = segs.partition_point(|s| s.start_ns < new.end_ns);
    if let Some(k) = skip {
        lo = lo.min(k);
        hi = hi.max(k + 1);
    }
    let mut inserted = Vec::with_capacity(3);
    for (i, s) in segs.iter().enumerate().take(hi).skip(lo) {
        if Some(i) == skip {
            continue;
        }
        if s.start_ns < new.start_ns {
            inserted.push(Segment::new(
                s.start_ns,
                s.end_ns.min(new.start_ns),
                s.label.clone(),
            ));
        }
    }
    let at_new = inserted.len();
    inserted.push(new.clone());
    for (i, s) in segs.iter().enumerate().take(hi).skip(lo) {
        if Some(i) == skip {
            continue;
        }
        if s.end_ns > new.end_ns {
            inserted.push(Segment::new(
                s.start_ns.max(new.end_ns),
                s.end_ns,
                s.label.clone(),
            ));
        }
    }
    // Pieces before the new segment must all end at or before its start, pieces after start at or after its end;
    // segments entirely before (or after) but inside lo..hi only occur around `skip` and keep their extent.
    debug_assert!(inserted[..at_new].iter().all(|s| s.end_ns <= new.start_ns));
    Change::Splice {
        track,
        at: lo,
        removed: segs[lo..hi].to_vec(),
        inserted,
    }
}

/// Compute what `edit` does to `a` without changing it.
pub fn plan(a: &Annotation, edit: &Edit) -> Result<Change, EditError> {
    match edit {
        Edit::Insert { track, segment } => {
            let ti = writable(a, track)?;
            check_segment(segment)?;
            Ok(overwrite(&a.tracks[ti].segments, ti, None, segment.clone()))
        }
        Edit::Split { track, at_ns } => {
            let ti = writable(a, track)?;
            let t = &a.tracks[ti];
            let i = t.segment_at(*at_ns).ok_or_else(|| EditError::NothingAt {
                track: track.clone(),
                at_ns: *at_ns,
            })?;
            let s = &t.segments[i];
            if s.start_ns == *at_ns {
                return Err(EditError::AlreadyBoundary {
                    track: track.clone(),
                    at_ns: *at_ns,
                });
            }
            Ok(Change::Splice {
                track: ti,
                at: i,
                removed: vec![s.clone()],
                inserted: vec![
                    Segment::new(s.start_ns, *at_ns, s.label.clone()),
                    Segment::new(*at_ns, s.end_ns, s.label.clone()),
                ],
            })
        }
        Edit::Merge { track, index, with } => {
            let ti = writable(a, track)?;
            let t = &a.tracks[ti];
            let s = segment(t, *index)?;
            let (first, neighbour) = match with {
                Neighbour::Previous => (index.checked_sub(1), "previous"),
                Neighbour::Next => ((index + 1 < t.segments.len()).then_some(*index), "next"),
            };
            let first = first.ok_or(EditError::NoNeighbour {
                track: track.clone(),
                index: *index,
                neighbour,
            })?;
            let (x, y) = (&t.segments[first], &t.segments[first + 1]);
            Ok(Change::Splice {
                track: ti,
                at: first,
                removed: vec![x.clone(), y.clone()],
                inserted: vec![Segment::new(x.start_ns, y.end_ns, s.label.clone())],
            })
        }
        Edit::MoveBoundary {
            track,
            at_ns,
            to_ns,
        } => {
            let ti = writable(a, track)?;
            let segs = &a.tracks[ti].segments;
            // Segment ending at at_ns (left) and segment starting at at_ns (right); at most one of each.
            let r = segs.partition_point(|s| s.start_ns < *at_ns);
            let right = (r < segs.len() && segs[r].start_ns == *at_ns).then_some(r);
            let left = (r > 0 && segs[r - 1].end_ns == *at_ns).then(|| r - 1);
            if left.is_none() && right.is_none() {
                return Err(EditError::NoBoundary {
                    track: track.clone(),
                    at_ns: *at_ns,
                });
            }
            // Allowed range for the new position.
            let min = match (left, right) {
                (Some(l), _) => segs[l].start_ns + 1,
                (None, Some(ri)) => {
                    if ri > 0 {
                        segs[ri - 1].end_ns
                    } else {
                        i64::MIN
                    }
                }
                (None, None) => unreachable!("checked above"),
            };
            let max = match (left, right) {
                (_, Some(ri)) => segs[ri].end_ns - 1,
                (Some(l), None) => segs.get(l + 1).map_or(i64::MAX, |n| n.start_ns),
                (None, None) => unreachable!("checked above"),
            };
            let to = (*to_ns).clamp(min, max);
            if to == *at_ns {
                let reason = if *to_ns == *at_ns {
                    "it is already there".to_string()
                } else if *to_ns > *at_ns {
                    if right.is_some() {
                        "the segment after it would become empty".to_string()
                    } else {
                        "it touches the next segment".to_string()
                    }
                } else if left.is_some() {
                    "the segment before it would become empty".to_string()
                } else {
                    "it touches the previous segment".to_string()
                };
                return Err(EditError::BoundaryStuck {
                    track: track.clone(),
                    at_ns: *at_ns,
                    reason,
                });
            }
            let at = left.unwrap_or(r);
            let end = right.map_or(r, |ri| ri + 1);
            let removed = segs[at..end].to_vec();
            let mut inserted = removed.clone();
            if left.is_some() {
                inserted[0].end_ns = to;
            }
            if right.is_some() {
                let k = inserted.len() - 1;
                inserted[k].start_ns = to;
            }
            Ok(Change::Splice {
                track: ti,
                at,
                removed,
                inserted,
            })
        }
        Edit::SetStart {
            track,
            index,
            start_ns,
        } => {
            let ti = writable(a, track)?;
            let s = segment(&a.tracks[ti], *index)?;
            let new = Segment::new(*start_ns, s.end_ns, s.label.clone());
            check_segment(&new)?;
            Ok(overwrite(&a.tracks[ti].segments, ti, Some(*index), new))
        }
        Edit::SetEnd {
            track,
            index,
            end_ns,
        } => {
            let ti = writable(a, track)?;
            let s = segment(&a.tracks[ti], *index)?;
            let new = Segment::new(s.start_ns, *end_ns, s.label.clone());
            check_segment(&new)?;
            Ok(overwrite(&a.tracks[ti].segments, ti, Some(*index), new))
        }
        Edit::Delete { track, index } => {
            let ti = writable(a, track)?;
            let s = segment(&a.tracks[ti], *index)?;
            Ok(Change::Splice {
                track: ti,
                at: *index,
                removed: vec![s.clone()],
                inserted: Vec::new(),
            })
        }
        Edit::Relabel {
            track,
            index,
            label,
        } => {
            let ti = writable(a, track)?;
            let s = segment(&a.tracks[ti], *index)?;
            if label.is_empty() {
                return Err(EditError::EmptyLabel);
            }
            Ok(Change::Splice {
                track: ti,
                at: *index,
                removed: vec![s.clone()],
                inserted: vec![Segment::new(s.start_ns, s.end_ns, label.clone())],
            })
        }
        Edit::ReplaceSegments { track, segments } => {
            let ti = writable(a, track)?;
            validate_segments(track, segments)?;
            Ok(Change::Splice {
                track: ti,
                at: 0,
                removed: a.tracks[ti].segments.clone(),
                inserted: segments.clone(),
            })
        }
        Edit::AddTrack { track } => {
            if track.name.is_empty() {
                return Err(EditError::EmptyTrackName);
            }
            if a.track(&track.name).is_some() {
                return Err(EditError::DuplicateTrack(track.name.clone()));
            }
            validate_segments(&track.name, &track.segments)?;
            Ok(Change::TrackAdded {
                index: a.tracks.len(),
                track: track.clone(),
            })
        }
        Edit::RemoveTrack { track } => {
            let index = track_index(a, track)?;
            Ok(Change::TrackRemoved {
                index,
                track: a.tracks[index].clone(),
            })
        }
        Edit::ReplaceTracks { tracks } => {
            for (k, t) in tracks.iter().enumerate() {
                if t.name.is_empty() {
                    return Err(EditError::EmptyTrackName);
                }
                if tracks[..k].iter().any(|o| o.name == t.name) {
                    return Err(EditError::DuplicateTrack(t.name.clone()));
                }
                validate_segments(&t.name, &t.segments)?;
            }
            Ok(Change::TracksReplaced {
                removed: a.tracks.clone(),
                inserted: tracks.clone(),
            })
        }
    }
}

fn validate_segments(track: &str, segments: &[Segment]) -> Result<(), EditError> {
    for (i, s) in segments.iter().enumerate() {
        let reason = if s.start_ns >= s.end_ns {
            Some("it does not end after it starts")
        } else if s.label.is_empty() {
            Some("its label is empty")
        } else if i > 0 && segments[i - 1].end_ns > s.start_ns {
            Some("it starts before the previous segment ends (overlap or unsorted)")
        } else {
            None
        };
        if let Some(reason) = reason {
            return Err(EditError::BadSegments {
                track: track.to_string(),
                index: i,
                reason,
            });
        }
    }
    Ok(())
}

/// Apply an edit; returns the change (whose [`Change::revert`] undoes it). On error nothing changes.
pub fn apply(a: &mut Annotation, edit: &Edit) -> Result<Change, EditError> {
    let change = plan(a, edit)?;
    change.apply(a);
    Ok(change)
}

/// The range a boundary at `at_ns` may move to on a track (what [`Edit::MoveBoundary`] clamps to), or `None`
/// when there is no boundary there. The TUI uses it to tell whether a move key can do anything.
pub fn boundary_range(t: &Track, at_ns: i64) -> Option<(i64, i64)> {
    let segs = &t.segments;
    let r = segs.partition_point(|s| s.start_ns < at_ns);
    let right = (r < segs.len() && segs[r].start_ns == at_ns).then_some(r);
    let left = (r > 0 && segs[r - 1].end_ns == at_ns).then(|| r - 1);
    let min = match (left, right) {
        (Some(l), _) => segs[l].start_ns + 1,
        (None, Some(ri)) if ri > 0 => segs[ri - 1].end_ns,
        (None, Some(_)) => i64::MIN,
        (None, None) => return None,
    };
    let max = match (left, right) {
        (_, Some(ri)) => segs[ri].end_ns - 1,
        (Some(l), None) => segs.get(l + 1).map_or(i64::MAX, |n| n.start_ns),
        (None, None) => return None,
    };
    Some((min, max))
}

/// The boundary (segment start or end) of a track nearest to `t_ns`, if the track has segments.
pub fn nearest_boundary(t: &Track, t_ns: i64) -> Option<i64> {
    let segs = &t.segments;
    let i = segs.partition_point(|s| s.end_ns < t_ns);
    // Candidates: edges of the segments around position i.
    let mut best: Option<i64> = None;
    for s in segs.iter().skip(i.saturating_sub(1)).take(3) {
        for b in [s.start_ns, s.end_ns] {
            if best.is_none_or(|x| (b - t_ns).unsigned_abs() < (x - t_ns).unsigned_abs()) {
                best = Some(b);
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::annotate::model::TrackKind;

    fn ann(segs: &[(i64, i64, &str)]) -> Annotation {
        let mut a = Annotation::new("s", "h", "me");
        let mut t = Track::new("surgemes", TrackKind::Surgeme, "jigsaws");
        t.segments = segs
            .iter()
            .map(|&(s, e, l)| Segment::new(s, e, l))
            .collect();
        a.tracks.push(t);
        a
    }

    fn segs(a: &Annotation) -> Vec<(i64, i64, String)> {
        a.tracks[0]
            .segments
            .iter()
            .map(|s| (s.start_ns, s.end_ns, s.label.clone()))
            .collect()
    }

    fn s(v: &[(i64, i64, &str)]) -> Vec<(i64, i64, String)> {
        v.iter().map(|&(a, b, l)| (a, b, l.to_string())).collect()
    }

    fn ins(a: &mut Annotation, st: i64, en: i64, l: &str) -> Result<Change, EditError> {
        apply(
            a,
            &Edit::Insert {
                track: "surgemes".into(),
                segment: Segment::new(st, en, l),
            },
        )
    }

    #[test]
    fn insert_splits_and_trims() {
        let mut a = ann(&[(0, 10, "A"), (10, 20, "B"), (20, 30, "C")]);
        ins(&mut a, 5, 25, "X").unwrap();
        assert_eq!(segs(&a), s(&[(0, 5, "A"), (5, 25, "X"), (25, 30, "C")]));
        let mut a = ann(&[(0, 30, "A")]);
        let c = ins(&mut a, 10, 20, "X").unwrap();
        assert_eq!(segs(&a), s(&[(0, 10, "A"), (10, 20, "X"), (20, 30, "A")]));
        c.revert(&mut a);
        assert_eq!(segs(&a), s(&[(0, 30, "A")]));
        let mut a = ann(&[(0, 10, "A"), (40, 50, "B")]);
        ins(&mut a, 20, 30, "X").unwrap();
        assert_eq!(segs(&a), s(&[(0, 10, "A"), (20, 30, "X"), (40, 50, "B")]));
        ins(&mut a, 0, 50, "Y").unwrap();
        assert_eq!(segs(&a), s(&[(0, 50, "Y")]));
        assert_eq!(
            ins(&mut a, 5, 5, "Z").unwrap_err(),
            EditError::Empty {
                start_ns: 5,
                end_ns: 5
            }
        );
    }

    #[test]
    fn split_and_merge() {
        let mut a = ann(&[(0, 10, "A"), (12, 20, "B")]);
        let e = |at| Edit::Split {
            track: "surgemes".into(),
            at_ns: at,
        };
        apply(&mut a, &e(4)).unwrap();
        assert_eq!(segs(&a), s(&[(0, 4, "A"), (4, 10, "A"), (12, 20, "B")]));
        assert!(matches!(
            apply(&mut a, &e(4)),
            Err(EditError::AlreadyBoundary { .. })
        ));
        assert!(matches!(
            apply(&mut a, &e(11)),
            Err(EditError::NothingAt { .. })
        ));
        let m = |i, w| Edit::Merge {
            track: "surgemes".into(),
            index: i,
            with: w,
        };
        apply(&mut a, &m(2, Neighbour::Previous)).unwrap();
        assert_eq!(segs(&a), s(&[(0, 4, "A"), (4, 20, "B")]));
        assert!(matches!(
            apply(&mut a, &m(1, Neighbour::Next)),
            Err(EditError::NoNeighbour { .. })
        ));
        apply(&mut a, &m(0, Neighbour::Next)).unwrap();
        assert_eq!(segs(&a), s(&[(0, 20, "A")]));
    }

    #[test]
    fn move_boundary_shared_and_free() {
        let mut a = ann(&[(0, 10, "A"), (10, 20, "B"), (25, 30, "C")]);
        let mv = |at, to| Edit::MoveBoundary {
            track: "surgemes".into(),
            at_ns: at,
            to_ns: to,
        };
        apply(&mut a, &mv(10, 13)).unwrap();
        assert_eq!(segs(&a), s(&[(0, 13, "A"), (13, 20, "B"), (25, 30, "C")]));
        // Clamped: never past the neighbour's far edge, never empty.
        apply(&mut a, &mv(13, 100)).unwrap();
        assert_eq!(segs(&a), s(&[(0, 19, "A"), (19, 20, "B"), (25, 30, "C")]));
        let e = apply(&mut a, &mv(19, 100)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "the boundary at 0.000 s on track \"surgemes\" cannot move that way: the segment after it would become empty"
        );
        // Free end moves up to the next segment's start.
        apply(&mut a, &mv(20, 40)).unwrap();
        assert_eq!(segs(&a), s(&[(0, 19, "A"), (19, 25, "B"), (25, 30, "C")]));
        // Free start of the first segment moves anywhere before its end.
        apply(&mut a, &mv(0, -50)).unwrap();
        assert_eq!(segs(&a)[0], (-50, 19, "A".to_string()));
        assert!(matches!(
            apply(&mut a, &mv(7, 8)),
            Err(EditError::NoBoundary { .. })
        ));
        assert_eq!(boundary_range(&a.tracks[0], 19), Some((-49, 24)));
        assert_eq!(nearest_boundary(&a.tracks[0], 23), Some(25));
    }

    #[test]
    fn set_start_end_trim_neighbours() {
        let mut a = ann(&[(0, 10, "A"), (10, 20, "B"), (20, 30, "C")]);
        apply(
            &mut a,
            &Edit::SetEnd {
                track: "surgemes".into(),
                index: 0,
                end_ns: 25,
            },
        )
        .unwrap();
        assert_eq!(segs(&a), s(&[(0, 25, "A"), (25, 30, "C")]));
        apply(
            &mut a,
            &Edit::SetStart {
                track: "surgemes".into(),
                index: 1,
                start_ns: 27,
            },
        )
        .unwrap();
        assert_eq!(segs(&a), s(&[(0, 25, "A"), (27, 30, "C")]));
        let e = apply(
            &mut a,
            &Edit::SetStart {
                track: "surgemes".into(),
                index: 1,
                start_ns: 30,
            },
        )
        .unwrap_err();
        assert!(matches!(e, EditError::Empty { .. }));
    }

    #[test]
    fn read_only_refuses() {
        let mut a = ann(&[(0, 10, "A")]);
        a.tracks[0].read_only = true;
        let e = ins(&mut a, 0, 5, "X").unwrap_err();
        assert_eq!(
            e.to_string(),
            "track \"surgemes\" is read-only (automatic results); copy its segments into a manual track to edit them"
        );
        // Removing a read-only track is allowed (discarding automatic results).
        apply(
            &mut a,
            &Edit::RemoveTrack {
                track: "surgemes".into(),
            },
        )
        .unwrap();
        assert!(a.tracks.is_empty());
    }

    #[test]
    fn replace_validates() {
        let mut a = ann(&[(0, 10, "A")]);
        let e = apply(
            &mut a,
            &Edit::ReplaceSegments {
                track: "surgemes".into(),
                segments: vec![Segment::new(0, 10, "A"), Segment::new(5, 15, "B")],
            },
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "segments for track \"surgemes\" are invalid at segment 1: it starts before the previous segment ends (overlap or unsorted)"
        );
    }

    #[test]
    fn replace_tracks_is_one_change_that_reverts_and_validates() {
        let mut a = ann(&[(0, 10, "A"), (10, 20, "B")]);
        let before = a.clone();
        let mut f = Track::new("force_states", TrackKind::ForceState, "force_states");
        f.segments.push(Segment::new(3, 9, "idle"));
        let mut s = Track::new("surgemes", TrackKind::Surgeme, "jigsaws");
        s.segments.push(Segment::new(1, 2, "G1"));
        let e = Edit::ReplaceTracks {
            tracks: vec![s.clone(), f.clone()],
        };
        let c = apply(&mut a, &e).unwrap();
        assert_eq!(a.tracks, vec![s.clone(), f.clone()]);
        c.revert(&mut a);
        assert_eq!(a, before);
        c.apply(&mut a);
        assert_eq!(a.tracks.len(), 2);
        // One journal line: the edit serialises whole.
        let j = serde_json::to_string(&e).unwrap();
        assert!(j.starts_with(r#"{"op":"replace_tracks","tracks":["#), "{j}");
        assert_eq!(serde_json::from_str::<Edit>(&j).unwrap(), e);
        let mut a = before.clone();
        let dup = apply(
            &mut a,
            &Edit::ReplaceTracks {
                tracks: vec![f.clone(), f.clone()],
            },
        )
        .unwrap_err();
        assert_eq!(dup, EditError::DuplicateTrack("force_states".into()));
        let mut bad = s.clone();
        bad.segments.push(Segment::new(0, 5, "G2"));
        assert!(matches!(
            apply(&mut a, &Edit::ReplaceTracks { tracks: vec![bad] }),
            Err(EditError::BadSegments { index: 1, .. })
        ));
        assert_eq!(a, before, "a refused edit changes nothing");
    }

    #[test]
    fn edits_serialize_with_an_op_tag() {
        let e = Edit::Relabel {
            track: "surgemes".into(),
            index: 3,
            label: "G2".into(),
        };
        let j = serde_json::to_string(&e).unwrap();
        assert_eq!(
            j,
            r#"{"op":"relabel","track":"surgemes","index":3,"label":"G2"}"#
        );
        assert_eq!(serde_json::from_str::<Edit>(&j).unwrap(), e);
    }
}
