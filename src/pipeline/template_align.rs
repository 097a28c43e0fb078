//! Mapping a trial's surgeme segments onto a task template by global sequence alignment.
//!
//! Paper 000 §III-A assumes every expert trial is a clean sequence of 16 surgemes. Real trials are
//! not (METHODS.md): suturing has a lead-in G1 G5 G8, extra G9/G8 inside throws, and the last G4 never
//! occurs. So each trial's label sequence is aligned to the template by a Needleman-Wunsch dynamic
//! programme where only identical labels may be paired (a G2 never stands in for a G3) and gaps are
//! free: the alignment maximises the number of template surgemes the trial supplies. Ties between
//! equally long alignments (a repeated G2 after a regrasp) are broken by the distance between the
//! segment's relative position in the trial and the template position, with a weight small enough
//! that it can never trade a match away.

use serde::{Deserialize, Serialize};

/// One trial segment as the alignment sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentRef<'a> {
    pub label: &'a str,
    pub start_ns: i64,
    pub end_ns: i64,
}

/// The result of aligning one trial to a template.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TemplateMapping {
    /// For each template position h, the index of the trial segment supplying it, if any.
    pub slots: Vec<Option<usize>>,
    /// Trial segments that map to no template position (extra or out-of-template surgemes).
    pub extra: Vec<usize>,
}

impl TemplateMapping {
    /// Template positions the trial cannot supply.
    pub fn missing(&self) -> Vec<usize> {
        self.slots
            .iter()
            .enumerate()
            .filter(|(_, s)| s.is_none())
            .map(|(h, _)| h)
            .collect()
    }
}

/// Align `segments` (sorted by time) to `template` (labels in order).
pub fn align_to_template(template: &[&str], segments: &[SegmentRef<'_>]) -> TemplateMapping {
    let h = template.len();
    let m = segments.len();
    if h == 0 || m == 0 {
        return TemplateMapping {
            slots: vec![None; h],
            extra: (0..m).collect(),
        };
    }
    let t0 = segments.iter().map(|s| s.start_ns).min().unwrap_or(0);
    let t1 = segments.iter().map(|s| s.end_ns).max().unwrap_or(1);
    let span = ((t1 - t0) as f64).max(1.0);
    let seg_pos: Vec<f64> = segments
        .iter()
        .map(|s| ((s.start_ns + s.end_ns) as f64 * 0.5 - t0 as f64) / span)
        .collect();
    let tpl_pos: Vec<f64> = (0..h).map(|i| (i as f64 + 0.5) / h as f64).collect();
    // Each match scores 1 − λ·|Δpos| with Δpos ∈ [0, 1]; λ·min(h, m) < 1 keeps the count of
    // matches the primary objective.
    let lambda = 0.5 / h.max(m) as f64;

    // score[i][j]: best score aligning template[..i] with segments[..j].
    let w = m + 1;
    let mut score = vec![0.0f64; (h + 1) * w];
    // 0 = diagonal (match), 1 = up (template gap: surgeme missing), 2 = left (extra segment).
    let mut from = vec![0u8; (h + 1) * w];
    for i in 1..=h {
        from[i * w] = 1;
    }
    from[1..=m].iter_mut().for_each(|f| *f = 2);
    for i in 1..=h {
        for j in 1..=m {
            let up = score[(i - 1) * w + j];
            let left = score[i * w + j - 1];
            let (mut best, mut dir) = if up >= left { (up, 1u8) } else { (left, 2u8) };
            if template[i - 1] == segments[j - 1].label {
                let d = score[(i - 1) * w + j - 1] + 1.0
                    - lambda * (tpl_pos[i - 1] - seg_pos[j - 1]).abs();
                if d > best {
                    best = d;
                    dir = 0;
                }
            }
            score[i * w + j] = best;
            from[i * w + j] = dir;
        }
    }
    let mut slots = vec![None; h];
    let mut used = vec![false; m];
    let (mut i, mut j) = (h, m);
    while i > 0 || j > 0 {
        match from[i * w + j] {
            0 => {
                slots[i - 1] = Some(j - 1);
                used[j - 1] = true;
                i -= 1;
                j -= 1;
            }
            1 => i -= 1,
            _ => j -= 1,
        }
    }
    TemplateMapping {
        slots,
        extra: (0..m).filter(|&k| !used[k]).collect(),
    }
}

/// The medoid of label sequences under the Levenshtein distance: the sequence whose summed edit
/// distance to all the others is smallest (ties: the earliest). A template read off the data
/// rather than off a task description: on real JIGSAWS knot tying 33 of 36 trials tie two loops
/// (G12 G13 G14 G15 twice), which a one-loop template cannot describe.
pub fn medoid_sequence<S: AsRef<str>>(sequences: &[Vec<S>]) -> Option<Vec<String>> {
    let n = sequences.len();
    let mut best: Option<(usize, usize)> = None;
    for i in 0..n {
        let total: usize = (0..n)
            .filter(|&j| j != i)
            .map(|j| levenshtein(&sequences[i], &sequences[j]))
            .sum();
        if best.is_none_or(|(_, b)| total < b) {
            best = Some((i, total));
        }
    }
    best.map(|(i, _)| {
        sequences[i]
            .iter()
            .map(|s| s.as_ref().to_string())
            .collect()
    })
}

/// How well a template describes trials, from their segments alone: the mean over trials of the
/// alignment's Dice score 2·matched / (|template| + |segments|) (1 when every segment fills a
/// template position and no position is left empty). Used to choose between candidate templates
/// on training trials only.
pub fn template_fit(template: &[&str], trials: &[Vec<SegmentRef<'_>>]) -> f64 {
    if trials.is_empty() {
        return 0.0;
    }
    let total: f64 = trials
        .iter()
        .map(|segs| {
            let m = align_to_template(template, segs);
            let matched = m.slots.iter().filter(|s| s.is_some()).count();
            let denom = template.len() + segs.len();
            if denom == 0 {
                0.0
            } else {
                2.0 * matched as f64 / denom as f64
            }
        })
        .sum();
    total / trials.len() as f64
}

/// Levenshtein distance between two label sequences (unit costs).
pub fn levenshtein<S: AsRef<str>>(a: &[S], b: &[S]) -> usize {
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    let mut cur = vec![0; b.len() + 1];
    for (i, x) in a.iter().enumerate() {
        cur[0] = i + 1;
        for (j, y) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(x.as_ref() != y.as_ref());
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medoid_is_the_most_central_sequence() {
        let seqs = vec![
            vec![
                "G12", "G13", "G14", "G15", "G12", "G13", "G14", "G15", "G11",
            ],
            vec![
                "G1", "G12", "G13", "G14", "G15", "G14", "G12", "G13", "G14", "G15", "G11",
            ],
            vec![
                "G1", "G12", "G13", "G14", "G15", "G14", "G12", "G13", "G14", "G15", "G11",
            ],
            vec!["G13", "G14", "G15", "G11"],
            vec![
                "G1", "G12", "G13", "G14", "G15", "G14", "G12", "G13", "G14", "G15", "G11",
            ],
        ];
        // Summed distances: seqs[0] 2 + 2 + 5 + 2 = 11, seqs[1] 2 + 0 + 7 + 0 = 9 (the medoid;
        // seqs[4] ties it and comes later), seqs[3] 5 + 7 + 7 + 7 = 26.
        assert_eq!(levenshtein(&seqs[1], &seqs[3]), 7);
        assert_eq!(levenshtein(&seqs[0], &seqs[1]), 2);
        assert_eq!(levenshtein(&seqs[3], &seqs[0]), 5);
        assert_eq!(levenshtein::<&str>(&[], &seqs[3]), 4);
        let m = medoid_sequence(&seqs).expect("a medoid");
        assert_eq!(m, seqs[1]);
        assert_eq!(medoid_sequence::<&str>(&[]), None);
        // The two-loop medoid describes the two-loop trials better than a one-loop template.
        let segs: Vec<Vec<SegmentRef<'_>>> = seqs[..3]
            .iter()
            .map(|q| {
                q.iter()
                    .enumerate()
                    .map(|(k, l)| SegmentRef {
                        label: l,
                        start_ns: k as i64 * 10,
                        end_ns: k as i64 * 10 + 10,
                    })
                    .collect()
            })
            .collect();
        let one_loop = ["G1", "G12", "G13", "G14", "G15", "G11"];
        let fit_medoid = template_fit(&m.iter().map(String::as_str).collect::<Vec<_>>(), &segs);
        let fit_one = template_fit(&one_loop, &segs);
        // Trial 0 (9 segments) against the medoid (11): 9 matched → 18/20; the others 1.
        assert!(
            (fit_medoid - (0.9 + 1.0 + 1.0) / 3.0).abs() < 1e-12,
            "{fit_medoid}"
        );
        // Against the one-loop template: 5 of 6 positions (no G1) in trial 0 → 10/15, 6 → 12/17.
        let expect_one = (10.0 / 15.0 + 12.0 / 17.0 + 12.0 / 17.0) / 3.0;
        assert!((fit_one - expect_one).abs() < 1e-12, "{fit_one}");
        assert_eq!(template_fit(&one_loop, &[]), 0.0);
    }

    fn segs<'a>(labels: &[&'a str]) -> Vec<SegmentRef<'a>> {
        labels
            .iter()
            .enumerate()
            .map(|(i, &l)| SegmentRef {
                label: l,
                start_ns: i as i64 * 10,
                end_ns: i as i64 * 10 + 10,
            })
            .collect()
    }

    const THROW: [&str; 4] = ["G2", "G3", "G6", "G4"];

    fn suturing() -> Vec<&'static str> {
        THROW.iter().cycle().take(16).copied().collect()
    }

    #[test]
    fn clean_trial_maps_one_to_one() {
        let tpl = suturing();
        let m = align_to_template(&tpl, &segs(&tpl));
        assert_eq!(m.slots, (0..16).map(Some).collect::<Vec<_>>());
        assert!(m.extra.is_empty());
        assert!(m.missing().is_empty());
    }

    #[test]
    fn real_suturing_shape_lead_in_extras_and_missing_last_g4() {
        // G1 G5 G8 lead-in, an extra G9 inside throw 2, ends G6 → G11 (METHODS.md).
        let trial = [
            "G1", "G5", "G8", "G2", "G3", "G6", "G4", "G2", "G3", "G9", "G6", "G4", "G2", "G3",
            "G6", "G4", "G2", "G3", "G6", "G11",
        ];
        let tpl = suturing();
        let m = align_to_template(&tpl, &segs(&trial));
        assert_eq!(m.missing(), [15]);
        assert_eq!(m.extra, [0, 1, 2, 9, 19]);
        for (h, s) in m.slots.iter().enumerate() {
            if let Some(k) = s {
                assert_eq!(trial[*k], tpl[h]);
            }
        }
    }

    #[test]
    fn repeated_surgeme_maps_once_and_the_rest_is_extra() {
        let tpl = ["G2", "G3", "G6", "G4"];
        let trial = ["G2", "G2", "G3", "G6", "G4"];
        let m = align_to_template(&tpl, &segs(&trial));
        assert_eq!(m.slots.iter().filter(|s| s.is_some()).count(), 4);
        assert_eq!(m.extra.len(), 1);
        assert!(m.extra[0] <= 1);
    }

    #[test]
    fn missing_throw_leaves_holes() {
        let tpl = suturing();
        let trial: Vec<&str> = THROW.iter().cycle().take(12).copied().collect();
        let m = align_to_template(&tpl, &segs(&trial));
        assert_eq!(m.missing().len(), 4);
        assert!(m.extra.is_empty());
    }

    #[test]
    fn empty_inputs() {
        let m = align_to_template(&["G1"], &[]);
        assert_eq!(m.slots, [None]);
        let m = align_to_template(&[], &segs(&["G1"]));
        assert_eq!(m.extra, [0]);
    }
}
