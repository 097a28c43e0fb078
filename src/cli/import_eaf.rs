//! `surgemark import eaf FILE.eaf --session SESSION [--annotator NAME] [--force]`: the tiers of an ELAN file as
//! the tracks of the session's annotation (`<session>.<annotator>.annotation.json`), written through the
//! annotation store (lock, atomic write, backup of the replaced version).

use crate::annotate::TrackKind;
pub use crate::session::annotation_import::{
    Outcome, annotation_exists, import_eaf, replace_tracks, session_span,
};
use std::fmt::Write as _;
use std::path::Path;

/// The text `surgemark import eaf` prints.
pub fn report(file: &Path, o: &Outcome) -> String {
    let mut r = String::new();
    let n: usize = o.tracks.iter().map(|t| t.segments.len()).sum();
    let _ = writeln!(
        r,
        "imported {} tier(s), {n} segment(s) from {} into {}",
        o.tracks.len(),
        file.display(),
        o.path.display()
    );
    for t in &o.tracks {
        let kind = match t.kind {
            TrackKind::Surgeme => "surgeme",
            TrackKind::ForceState => "force-state",
            TrackKind::Free => "free",
        };
        let _ = writeln!(
            r,
            "  {:?}: {} segment(s), {kind} track{}{}",
            t.name,
            t.segments.len(),
            if t.vocabulary.is_empty() {
                String::new()
            } else {
                format!(", vocabulary {}", t.vocabulary)
            },
            if t.read_only {
                ", automatic (read-only)"
            } else {
                ""
            }
        );
    }
    if let Some(b) = &o.backup {
        let _ = writeln!(r, "the replaced annotation is kept as {}", b.display());
    }
    r
}
