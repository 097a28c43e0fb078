//! What it costs an annotator to turn pre-labels into the manual track (issue #28), counted in edit
//! operations. The segment label sequences are aligned by a weighted Levenshtein distance; then a
//! substitution costs 1 (relabel), a manual segment the pre-labels miss costs 2 (split and label),
//! an invented segment 1 (delete), and a manual boundary whose matched pre-label boundary is off by
//! more than the tolerance costs 1 (move it). Annotating from scratch costs 2 per manual segment
//! (place its edge, give its label). Only the frames the manual track labels are compared (as the
//! frame scores are), so an unlabelled lead-in or gap costs nothing; positions stay those of the
//! recording, so a boundary across a gap is measured in recording time.

use serde::Serialize;

/// The operations of one trial (or their sum over several).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Effort {
    pub substitutions: u64,
    pub missed: u64,
    pub invented: u64,
    pub moves: u64,
    /// Boundaries of the manual track that were matched (the candidates for a move).
    pub matched_boundaries: u64,
    /// Manual segments.
    pub segments: u64,
}

/// Cost of each operation.
pub const COST_SUBSTITUTE: u64 = 1;
pub const COST_MISSED: u64 = 2;
pub const COST_INVENTED: u64 = 1;
pub const COST_MOVE: u64 = 1;
pub const COST_SCRATCH_PER_SEGMENT: u64 = 2;

impl Effort {
    pub fn cost(&self) -> u64 {
        self.substitutions * COST_SUBSTITUTE
            + self.missed * COST_MISSED
            + self.invented * COST_INVENTED
            + self.moves * COST_MOVE
    }

    pub fn scratch(&self) -> u64 {
        self.segments * COST_SCRATCH_PER_SEGMENT
    }

    /// Cost as a fraction of annotating from scratch (0: nothing to correct; above 1: correcting
    /// costs more than starting over). `None` without manual segments.
    pub fn fraction(&self) -> Option<f64> {
        (self.segments > 0).then(|| self.cost() as f64 / self.scratch() as f64)
    }

    pub fn add(&mut self, o: &Effort) {
        self.substitutions += o.substitutions;
        self.missed += o.missed;
        self.invented += o.invented;
        self.moves += o.moves;
        self.matched_boundaries += o.matched_boundaries;
        self.segments += o.segments;
    }
}

/// A label or no label on a compared frame of the pre-labels (`None`: the pre-labels leave it
/// unlabelled, which counts as a label of its own).
type Lab = Option<usize>;

/// Runs over the compared frames: (first frame, one past the last frame, label), in recording
/// frame indices.
fn runs_over(frames: &[usize], labels: &[Lab]) -> Vec<(usize, usize, Lab)> {
    let mut out: Vec<(usize, usize, Lab)> = Vec::new();
    for (&f, &l) in frames.iter().zip(labels) {
        match out.last_mut() {
            Some(r) if r.2 == l => r.1 = f + 1,
            _ => out.push((f, f + 1, l)),
        }
    }
    out
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Op {
    /// Reference segment i with predicted segment j (same label or a substitution).
    Pair(usize, usize),
    /// Reference segment i is missing.
    Missed(usize),
    /// Predicted segment j is not in the reference.
    Invented(usize),
}

/// The correction effort of one trial: `reference` and `predicted` give one label per recording
/// frame (`None` where unlabelled); `rate_hz` is the frames' rate and a boundary more than
/// `tolerance_s` off is moved.
pub fn correction_effort(
    reference: &[Option<usize>],
    predicted: &[Option<usize>],
    rate_hz: f64,
    tolerance_s: f64,
) -> Effort {
    let n = reference.len().min(predicted.len());
    let frames: Vec<usize> = (0..n).filter(|&f| reference[f].is_some()).collect();
    let r_lab: Vec<Lab> = frames.iter().map(|&f| reference[f]).collect();
    let p_lab: Vec<Lab> = frames.iter().map(|&f| predicted[f]).collect();
    let rs = runs_over(&frames, &r_lab);
    let ps = runs_over(&frames, &p_lab);
    let (nr, np) = (rs.len(), ps.len());
    let mut effort = Effort {
        segments: nr as u64,
        ..Effort::default()
    };
    if nr == 0 {
        return effort;
    }
    // Weighted Levenshtein: d[i][j] over the first i reference and j predicted segments.
    let w = np + 1;
    let mut d = vec![0u64; (nr + 1) * w];
    for i in 0..=nr {
        d[i * w] = i as u64 * COST_MISSED;
    }
    for (j, v) in d.iter_mut().take(np + 1).enumerate() {
        *v = j as u64 * COST_INVENTED;
    }
    for i in 1..=nr {
        for j in 1..=np {
            let sub = if rs[i - 1].2 == ps[j - 1].2 {
                0
            } else {
                COST_SUBSTITUTE
            };
            d[i * w + j] = (d[(i - 1) * w + j - 1] + sub)
                .min(d[(i - 1) * w + j] + COST_MISSED)
                .min(d[i * w + j - 1] + COST_INVENTED);
        }
    }
    // Back-trace (pairs preferred on ties, then misses).
    let mut ops = Vec::with_capacity(nr + np);
    let (mut i, mut j) = (nr, np);
    while i > 0 || j > 0 {
        if i > 0 && j > 0 {
            let sub = if rs[i - 1].2 == ps[j - 1].2 {
                0
            } else {
                COST_SUBSTITUTE
            };
            if d[i * w + j] == d[(i - 1) * w + j - 1] + sub {
                ops.push(Op::Pair(i - 1, j - 1));
                i -= 1;
                j -= 1;
                continue;
            }
        }
        if i > 0 && d[i * w + j] == d[(i - 1) * w + j] + COST_MISSED {
            ops.push(Op::Missed(i - 1));
            i -= 1;
        } else {
            ops.push(Op::Invented(j - 1));
            j -= 1;
        }
    }
    ops.reverse();
    let mut pair_of = vec![None; nr];
    for op in &ops {
        match *op {
            Op::Pair(a, b) => {
                pair_of[a] = Some(b);
                if rs[a].2 != ps[b].2 {
                    effort.substitutions += 1;
                }
            }
            Op::Missed(_) => effort.missed += 1,
            Op::Invented(_) => effort.invented += 1,
        }
    }
    // Each boundary between reference segments a and a + 1, both paired: the predicted edge is
    // the start of a + 1's partner when the partners are neighbours, else the nearer of the first
    // partner's end and the second's start (the invented segments between are deleted into one
    // side).
    let tol_frames = tolerance_s * rate_hz;
    for a in 0..nr.saturating_sub(1) {
        let (Some(p), Some(q)) = (pair_of[a], pair_of[a + 1]) else {
            continue;
        };
        effort.matched_boundaries += 1;
        let truth = rs[a + 1].0 as f64;
        let off = if q == p + 1 {
            (ps[q].0 as f64 - truth).abs()
        } else {
            (ps[p].1 as f64 - truth)
                .abs()
                .min((ps[q].0 as f64 - truth).abs())
        };
        if off > tol_frames {
            effort.moves += 1;
        }
    }
    effort
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: &[usize]) -> Vec<Option<usize>> {
        v.iter().map(|&x| Some(x)).collect()
    }

    #[test]
    fn identical_tracks_cost_nothing_and_scratch_is_two_per_segment() {
        let r = s(&[0, 0, 1, 1, 2, 2]);
        let e = correction_effort(&r, &r, 1.0, 0.5);
        assert_eq!(e.cost(), 0);
        assert_eq!(e.scratch(), 6);
        assert_eq!(e.fraction(), Some(0.0));
        assert_eq!(e.matched_boundaries, 2);
    }

    #[test]
    fn each_operation_costs_what_the_issue_says() {
        // A relabel.
        let r = s(&[0, 0, 1, 1, 2, 2]);
        let e = correction_effort(&r, &s(&[0, 0, 3, 3, 2, 2]), 1.0, 0.5);
        assert_eq!((e.substitutions, e.cost()), (1, 1));
        // A missed segment: 2.
        let e = correction_effort(&r, &s(&[0, 0, 0, 2, 2, 2]), 1.0, 0.5);
        assert_eq!((e.missed, e.cost()), (1, 2), "{e:?}");
        // An invented segment: 1 (deleted into the side whose edge is right, so no move).
        let e = correction_effort(&r, &s(&[0, 0, 1, 4, 2, 2]), 1.0, 0.5);
        assert_eq!((e.invented, e.moves, e.cost()), (1, 0, 1), "{e:?}");
        // A boundary off by one frame at 1 Hz with a 0.5 s tolerance is moved, within 2 s not.
        let p = s(&[0, 0, 0, 1, 2, 2]);
        assert_eq!(correction_effort(&r, &p, 1.0, 0.5).moves, 1);
        assert_eq!(correction_effort(&r, &p, 1.0, 2.0).moves, 0);
    }

    #[test]
    fn unlabelled_reference_frames_are_not_compared() {
        let r = vec![None, None, Some(0), Some(0), None, Some(1), Some(1)];
        let p = s(&[1, 1, 0, 0, 0, 1, 1]);
        let e = correction_effort(&r, &p, 1.0, 0.5);
        assert_eq!(e.cost(), 0, "{e:?}");
        assert_eq!(e.segments, 2);
        // Unlabelled pre-labels on labelled frames are a segment of their own to relabel.
        let p = vec![Some(0), Some(0), Some(0), Some(0), None, None, None];
        let e = correction_effort(&r, &p, 1.0, 0.5);
        assert_eq!(e.substitutions, 1);
    }
}
