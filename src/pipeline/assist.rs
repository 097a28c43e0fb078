//! The model annotates with you (issue #28): taps completed by forced alignment, corrections that
//! propagate by constrained Viterbi, per-segment confidence from the posterior margin, and the
//! order in which sessions are worth annotating. Free of UI and I/O: the TUI and the CLI give it a
//! fitted segmenter's [`Lattice`] of one recording and the annotator's marks.
//!
//! A [`Lattice`] is one recording scored once by a fitted segmenter (`Segmenter::lattice`): the
//! weighted emission log-likelihoods `w · ln b_s(x_t)` of every sub-state at the model's rate
//! (10 Hz), the chain's log-transitions with the segment insertion penalty, and the block factor
//! back to the recording's rate. Every operation here is a dynamic programme over it and costs
//! microseconds to milliseconds for a 5-minute trial; scoring the recording (MLP, Gaussians) is the
//! part that takes time, and it is done once per model.
//!
//! - [`Lattice::align_taps`]: one tap per gesture → one segment per tap, in the taps' order, each
//!   containing its tap; the edges are the Viterbi path of the left-to-right model made of the
//!   tapped labels' sub-state chains (forced alignment, as speech recognisers align a known word
//!   sequence: Young et al., *The HTK Book*, "HVite -a"). The chains carry the duration model (each
//!   label's sub-state self-loops) and the emissions carry the evidence.
//! - [`Lattice::decode_constrained`]: Viterbi over the whole grammar with frames clamped: a manual
//!   segment forces its frames to its label and starts a new segment at its edges; a tap forces
//!   its frame. What the model decoded elsewhere follows (a constrained Viterbi).
//! - [`Lattice::label_posteriors`], [`segment_confidence`]: forward–backward (Rabiner 1989,
//!   eq. 27) in the log domain over the same weighted scores; a segment's confidence is the mean
//!   over its frames of p(its label | x) − max over the other labels.

use crate::core::hmm::{log_sum_exp, viterbi_core};
use crate::pipeline::labels::runs;

/// One session's lattice with what maps it to the annotation's clock: the model's labels and the
/// time of every recording frame the lattice scores. What the TUI keeps per open session to
/// complete taps and re-decode after edits without the model itself.
#[derive(Debug, Clone)]
pub struct SessionAssist {
    pub lattice: Lattice,
    pub labels: crate::pipeline::labels::LabelSet,
    /// Time of each recording frame (ns, the annotation files' clock).
    pub times_ns: Vec<i64>,
    /// Where the model comes from ("held out (leave-one-user-out, user B)", ...).
    pub provenance: String,
    /// How far the recording is from that model's training trials (`pipeline::novelty`).
    pub novelty: Option<crate::pipeline::novelty::NamedNovelty>,
}

/// An automatic track as segments with confidences on the annotation clock.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedSegments {
    /// (start ns, end ns, label)
    pub segments: Vec<(i64, i64, String)>,
    /// Per segment, percent (posterior margin, negative as 0).
    pub confidence: Vec<u8>,
}

impl SessionAssist {
    /// The frame at or before `t_ns` (the first frame before the recording starts).
    pub fn frame_at(&self, t_ns: i64) -> usize {
        self.times_ns
            .partition_point(|&t| t <= t_ns)
            .saturating_sub(1)
    }

    /// Frames `[a, b)` of a span `[start, end)` on the clock.
    fn span(&self, start_ns: i64, end_ns: i64) -> (usize, usize) {
        (
            self.times_ns.partition_point(|&t| t < start_ns),
            self.times_ns.partition_point(|&t| t < end_ns),
        )
    }

    /// Clamps from manual segments `(start ns, end ns, label)`; a label the model does not know
    /// clamps nothing (its frames are then overwritten by the caller's manual track anyway).
    pub fn clamps(&self, segments: &[(i64, i64, &str)]) -> Vec<Clamp> {
        segments
            .iter()
            .map(|&(s, e, l)| {
                let (start, end) = self.span(s, e);
                Clamp {
                    start,
                    end,
                    label: self.labels.index(l),
                }
            })
            .filter(|c| c.end > c.start)
            .collect()
    }

    /// Taps on the clock as lattice taps; taps with a label the model does not know are returned
    /// by name in the error.
    pub fn taps(&self, taps: &[(i64, &str)]) -> Result<Vec<Tap>, String> {
        let mut out = Vec::with_capacity(taps.len());
        for &(t, l) in taps {
            let Some(label) = self.labels.index(l) else {
                return Err(format!(
                    "tap {l}: not a label the model learned ({})",
                    self.labels.names.join(", ")
                ));
            };
            out.push(Tap {
                frame: self.frame_at(t),
                label,
            });
        }
        Ok(out)
    }

    fn timed(&self, labels: &[usize], post: &[f64]) -> TimedSegments {
        let n = self.times_ns.len().min(labels.len());
        let period = if n > 1 {
            ((self.times_ns[n - 1] - self.times_ns[0]) / (n as i64 - 1)).max(1)
        } else {
            1
        };
        let conf = segment_confidence(&labels[..n], post, self.lattice.n_labels());
        let mut segments = Vec::with_capacity(conf.len());
        let mut confidence = Vec::with_capacity(conf.len());
        for c in conf {
            let start = self.times_ns[c.start];
            let end = if c.end < n {
                self.times_ns[c.end]
            } else {
                self.times_ns[n - 1] + period
            };
            segments.push((start, end, self.labels.name(c.label).to_string()));
            confidence.push((c.confidence.clamp(0.0, 1.0) * 100.0).round() as u8);
        }
        TimedSegments {
            segments,
            confidence,
        }
    }

    /// The automatic track given the annotator's marks: with taps, their forced alignment (one
    /// segment per tap) with the manual segments written over it; without, the constrained
    /// Viterbi with every manual segment clamped. Confidences from the posteriors with the same
    /// marks clamped.
    pub fn redecode(
        &self,
        manual: &[(i64, i64, &str)],
        taps: &[(i64, &str)],
    ) -> Result<TimedSegments, String> {
        if self.times_ns.is_empty() || self.lattice.frames() == 0 {
            return Ok(TimedSegments {
                segments: Vec::new(),
                confidence: Vec::new(),
            });
        }
        let clamps = self.clamps(manual);
        let taps = self.taps(taps)?;
        let labels = if taps.is_empty() {
            self.lattice.decode_constrained(&clamps, &[])
        } else {
            let mut l = self.lattice.align_taps(&taps).map_err(|e| e.to_string())?;
            let n = l.len();
            for c in &clamps {
                if let Some(x) = c.label {
                    l[c.start.min(n)..c.end.min(n)].fill(x);
                }
            }
            l
        };
        let post = self
            .lattice
            .upsample_rows(&self.lattice.label_posteriors(&clamps, &taps));
        Ok(self.timed(&labels, &post))
    }
}

/// A tap: the annotator says "this frame is inside a gesture with this label".
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tap {
    /// Frame of the recording (at its own rate).
    pub frame: usize,
    /// Label index in the model's label set.
    pub label: usize,
}

/// A manual segment as a clamp: frames `start..end` (recording rate) carry `label`, or a label the
/// model does not know (`None`: the frames are left to the model, and overwritten afterwards by
/// the caller with the manual label).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Clamp {
    pub start: usize,
    pub end: usize,
    pub label: Option<usize>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AssistError {
    #[error("no taps: tap each gesture once (its label key, anywhere inside it)")]
    NoTaps,
    #[error("{taps} taps in {frames} frames of the model's rate: at most one tap per frame")]
    TooManyTaps { taps: usize, frames: usize },
    #[error("tap at frame {frame} is past the recording's end ({rows} frames)")]
    TapOutside { frame: usize, rows: usize },
    #[error("label {label} is not in the model's {labels} labels")]
    UnknownLabel { label: usize, labels: usize },
    #[error("the recording has no frames")]
    Empty,
}

/// One recording scored by a fitted segmenter, ready for constrained decoding.
#[derive(Debug, Clone)]
pub struct Lattice {
    n_labels: usize,
    substates: usize,
    /// Frames at the model's rate.
    frames: usize,
    /// Recording frames per model frame (block means).
    factor: usize,
    /// Frames of the recording.
    rows: usize,
    /// Weighted emission scores, frames × states (−∞: a state the model never saw).
    em: Vec<f64>,
    log_start: Vec<f64>,
    /// states × states, with the insertion penalty on every move between labels.
    log_trans: Vec<f64>,
}

/// ln of a floor probability for moves the chain forbids, used only when nothing else can satisfy
/// the annotator's marks (a tapped gesture shorter than its chain of sub-states, say).
const FLOOR: f64 = -30.0;

impl Lattice {
    /// `em` is frames × (n_labels · substates), already weighted; `log_trans` states × states.
    pub fn new(
        n_labels: usize,
        substates: usize,
        factor: usize,
        rows: usize,
        em: Vec<f64>,
        log_start: Vec<f64>,
        log_trans: Vec<f64>,
    ) -> Lattice {
        let ns = n_labels * substates;
        let frames = em.len().checked_div(ns).unwrap_or(0);
        debug_assert_eq!(log_trans.len(), ns * ns);
        debug_assert_eq!(log_start.len(), ns);
        Lattice {
            n_labels,
            substates,
            frames,
            factor: factor.max(1),
            rows,
            em,
            log_start,
            log_trans,
        }
    }

    pub fn n_labels(&self) -> usize {
        self.n_labels
    }
    pub fn frames(&self) -> usize {
        self.frames
    }
    pub fn rows(&self) -> usize {
        self.rows
    }
    pub fn factor(&self) -> usize {
        self.factor
    }

    fn ns(&self) -> usize {
        self.n_labels * self.substates
    }

    /// Whether the model has states for `label` (it saw it in training).
    pub fn label_seen(&self, label: usize) -> bool {
        label < self.n_labels
            && (0..self.substates).any(|k| {
                let s = label * self.substates + k;
                (0..self.frames).any(|t| self.em[t * self.ns() + s] > f64::NEG_INFINITY)
            })
    }

    /// The model frame of recording frame `f`.
    fn block(&self, f: usize) -> usize {
        (f / self.factor).min(self.frames.saturating_sub(1))
    }

    /// Labels per model frame back to one per recording frame.
    fn upsample(&self, labels: &[usize]) -> Vec<usize> {
        (0..self.rows)
            .map(|f| labels[(f / self.factor).min(labels.len() - 1)])
            .collect()
    }

    /// Emission score of `label`'s sub-state `k` at model frame `t`; for a label the model never
    /// saw, the frame's worst score of any seen state (the segment is then placed by its
    /// neighbours' evidence alone).
    fn score(&self, t: usize, label: usize, k: usize) -> f64 {
        let ns = self.ns();
        let row = &self.em[t * ns..(t + 1) * ns];
        let v = row[label * self.substates + k];
        if v > f64::NEG_INFINITY {
            return v;
        }
        row.iter()
            .copied()
            .filter(|v| v.is_finite())
            .fold(f64::INFINITY, f64::min)
            .min(0.0)
    }

    /// The moves of one label's chain: within[a][b], exit[a] (to any other label), entry[b].
    fn chain_of(&self, label: usize) -> LabelChain {
        let k = self.substates;
        let ns = self.ns();
        let mut within = vec![FLOOR; k * k];
        let mut exit = vec![FLOOR; k];
        let mut entry = vec![FLOOR; k];
        entry[0] = 0.0;
        let base = label * k;
        let mut any = false;
        for a in 0..k {
            let row = &self.log_trans[(base + a) * ns..(base + a + 1) * ns];
            let mut outside = Vec::new();
            for (j, &v) in row.iter().enumerate() {
                if j / k == label {
                    if v > FLOOR {
                        within[a * k + (j - base)] = v;
                        any = true;
                    }
                } else if v > f64::NEG_INFINITY {
                    outside.push(v);
                }
            }
            if !outside.is_empty() {
                exit[a] = log_sum_exp(&outside).max(FLOOR);
            }
        }
        if !any {
            // A label without trained moves: one sub-state with a mean stay of 10 frames (1 s).
            for a in 0..k {
                within[a * k + a] = 0.9f64.ln();
                exit[a] = 0.1f64.ln();
                entry[a] = if a == 0 { 0.0 } else { FLOOR };
            }
        }
        // Every sub-state may be left (at the floor's cost) so that a segment as short as one
        // frame stays possible when taps demand it.
        for a in 0..k {
            for b in a + 1..k {
                within[a * k + b] = within[a * k + b].max(FLOOR);
            }
        }
        LabelChain {
            within,
            exit,
            entry,
        }
    }

    /// Forced alignment of tapped gestures: one segment per tap, in time order, each containing
    /// its tap (two taps on one recording frame: the later in `taps` wins). Returns one label per
    /// recording frame; frames before the first tapped segment carry its label, frames after the
    /// last carry the last one's.
    pub fn align_taps(&self, taps: &[Tap]) -> Result<Vec<usize>, AssistError> {
        let mut out = vec![0usize; self.rows];
        for (a, b, l) in self.align_tap_segments(taps)? {
            out[a..b].fill(l);
        }
        Ok(out)
    }

    /// As [`align_taps`](Self::align_taps), the segments `(start, end, label)` in recording
    /// frames, one per distinct tap in time order (two tapped segments of one label stay two).
    pub fn align_tap_segments(
        &self,
        taps: &[Tap],
    ) -> Result<Vec<(usize, usize, usize)>, AssistError> {
        let taps = self.check_taps(taps)?;
        let segments = self.align_segments(&taps)?;
        Ok(segments
            .into_iter()
            .zip(&taps)
            .map(|((a, b), t)| (a, b, t.label))
            .collect())
    }

    /// Sorted, deduplicated taps (one per recording frame), checked against the lattice.
    fn check_taps(&self, taps: &[Tap]) -> Result<Vec<Tap>, AssistError> {
        if self.rows == 0 || self.frames == 0 {
            return Err(AssistError::Empty);
        }
        if taps.is_empty() {
            return Err(AssistError::NoTaps);
        }
        let mut sorted: Vec<(usize, Tap)> = taps.iter().copied().enumerate().collect();
        for (_, t) in &sorted {
            if t.frame >= self.rows {
                return Err(AssistError::TapOutside {
                    frame: t.frame,
                    rows: self.rows,
                });
            }
            if t.label >= self.n_labels {
                return Err(AssistError::UnknownLabel {
                    label: t.label,
                    labels: self.n_labels,
                });
            }
        }
        // By frame, and on one frame the later tap last (it replaces the earlier).
        sorted.sort_by_key(|&(i, t)| (t.frame, i));
        let mut out: Vec<Tap> = Vec::with_capacity(sorted.len());
        for (_, t) in sorted {
            match out.last_mut() {
                Some(last) if last.frame == t.frame => *last = t,
                _ => out.push(t),
            }
        }
        if out.len() > self.frames {
            return Err(AssistError::TooManyTaps {
                taps: out.len(),
                frames: self.frames,
            });
        }
        Ok(out)
    }

    /// The segments `[start, end)` in recording frames of sorted, distinct taps.
    fn align_segments(&self, taps: &[Tap]) -> Result<Vec<(usize, usize)>, AssistError> {
        let n = taps.len();
        let t_len = self.frames;
        let k = self.substates;
        // Model frame of each tap, made strictly increasing (two taps in one 0.1 s block: the
        // later moves to the next block; the recording-rate pass below puts the edge back
        // between the two taps).
        let mut d: Vec<usize> = taps.iter().map(|t| self.block(t.frame)).collect();
        for i in 1..n {
            if d[i] <= d[i - 1] {
                d[i] = d[i - 1] + 1;
            }
        }
        if d[n - 1] >= t_len {
            // Push back from the end.
            d[n - 1] = t_len - 1;
            for i in (0..n - 1).rev() {
                if d[i] >= d[i + 1] {
                    d[i] = d[i + 1] - 1;
                }
            }
        }
        let chains: Vec<LabelChain> = taps.iter().map(|t| self.chain_of(t.label)).collect();
        // Segment i may be active at model frame t iff d[i-1] < t < d[i+1].
        let lo = |i: usize| if i == 0 { 0 } else { d[i - 1] + 1 };
        let hi = |i: usize| if i + 1 == n { t_len - 1 } else { d[i + 1] - 1 };
        let width = n * k;
        let mut delta = vec![f64::NEG_INFINITY; width];
        let mut next = vec![f64::NEG_INFINITY; width];
        // Backpointers: the previous (segment, sub-state) index, per frame.
        let mut back = vec![u32::MAX; t_len * width];
        for (a, d) in delta.iter_mut().take(k).enumerate() {
            *d = chains[0].entry[a] + self.score(0, taps[0].label, a);
        }
        // Segments active at t form a window [first, last]: advance it as t grows.
        let mut first = 0usize;
        for t in 1..t_len {
            while first < n && hi(first) < t {
                first += 1;
            }
            next.fill(f64::NEG_INFINITY);
            let bp = &mut back[t * width..(t + 1) * width];
            let mut i = first;
            while i < n && lo(i) <= t {
                if hi(i) >= t {
                    let l = taps[i].label;
                    for b in 0..k {
                        let (best, arg) = best_into(&chains, &delta, i, b, k);
                        if best > f64::NEG_INFINITY {
                            next[i * k + b] = best + self.score(t, l, b);
                            bp[i * k + b] = arg;
                        }
                    }
                }
                i += 1;
            }
            std::mem::swap(&mut delta, &mut next);
        }
        // The path ends in the last segment.
        let (mut state, _) = (0..k)
            .map(|a| ((n - 1) * k + a, delta[(n - 1) * k + a]))
            .fold((usize::MAX, f64::NEG_INFINITY), |m, (s, v)| {
                if v > m.1 { (s, v) } else { m }
            });
        let mut seg_of = vec![0usize; t_len];
        if state == usize::MAX {
            // Unreachable with the floor moves; fall back to edges midway between taps.
            for (t, s) in seg_of.iter_mut().enumerate() {
                *s = d.iter().filter(|&&di| di < t).count().min(n - 1);
            }
        } else {
            for t in (0..t_len).rev() {
                seg_of[t] = state / k;
                if t > 0 {
                    state = back[t * width + state] as usize;
                }
            }
        }
        // Edges at the recording's rate: the start of segment i is the first frame of its first
        // block, moved into (tap i−1, tap i] where the blocks could not separate the taps.
        let mut starts = vec![0usize; n];
        for t in 1..t_len {
            if seg_of[t] != seg_of[t - 1] {
                starts[seg_of[t - 1] + 1..=seg_of[t]].fill(t * self.factor);
            }
        }
        for i in 1..n {
            starts[i] = starts[i].clamp(taps[i - 1].frame + 1, taps[i].frame);
            starts[i] = starts[i].max(starts[i - 1] + 1);
        }
        Ok((0..n)
            .map(|i| {
                let end = if i + 1 < n { starts[i + 1] } else { self.rows };
                (starts[i], end)
            })
            .collect())
    }

    /// Forced alignment of the recording to a whole label sequence, with no tap to say where: the
    /// labels in `seq` in order, one segment each (at least one model frame each), over the whole
    /// recording — Viterbi over the left-to-right chain of the sequence's sub-state chains, as
    /// [`align_taps`](Self::align_taps) without the windows. Returns the segments `(start, end,
    /// label)` in recording frames and the path's log score (comparable between sequences: the
    /// same frames, each sequence's own moves).
    pub fn align_sequence(
        &self,
        seq: &[usize],
    ) -> Result<(Vec<(usize, usize, usize)>, f64), AssistError> {
        if self.rows == 0 || self.frames == 0 {
            return Err(AssistError::Empty);
        }
        if seq.is_empty() {
            return Err(AssistError::NoTaps);
        }
        if let Some(&l) = seq.iter().find(|&&l| l >= self.n_labels) {
            return Err(AssistError::UnknownLabel {
                label: l,
                labels: self.n_labels,
            });
        }
        let t_len = self.frames;
        let n = seq.len();
        if n > t_len {
            return Err(AssistError::TooManyTaps {
                taps: n,
                frames: t_len,
            });
        }
        let k = self.substates;
        let chains: Vec<LabelChain> = seq.iter().map(|&l| self.chain_of(l)).collect();
        let width = n * k;
        let mut delta = vec![f64::NEG_INFINITY; width];
        let mut next = vec![f64::NEG_INFINITY; width];
        let mut back = vec![u32::MAX; t_len * width];
        for (a, d) in delta.iter_mut().take(k).enumerate() {
            *d = chains[0].entry[a] + self.score(0, seq[0], a);
        }
        for t in 1..t_len {
            next.fill(f64::NEG_INFINITY);
            let bp = &mut back[t * width..(t + 1) * width];
            // Segment i needs i frames before it and n − 1 − i after it.
            let first = (n + t).saturating_sub(t_len);
            let last = t.min(n - 1);
            for i in first..=last {
                for b in 0..k {
                    let (best, arg) = best_into(&chains, &delta, i, b, k);
                    if best > f64::NEG_INFINITY {
                        next[i * k + b] = best + self.score(t, seq[i], b);
                        bp[i * k + b] = arg;
                    }
                }
            }
            std::mem::swap(&mut delta, &mut next);
        }
        let (mut state, score) = (0..k)
            .map(|a| ((n - 1) * k + a, delta[(n - 1) * k + a]))
            .fold((usize::MAX, f64::NEG_INFINITY), |m, (s, v)| {
                if v > m.1 { (s, v) } else { m }
            });
        if state == usize::MAX {
            return Err(AssistError::Empty);
        }
        let mut seg_of = vec![0usize; t_len];
        for t in (0..t_len).rev() {
            seg_of[t] = state / k;
            if t > 0 {
                state = back[t * width + state] as usize;
            }
        }
        let mut starts = vec![0usize; n];
        for t in 1..t_len {
            if seg_of[t] != seg_of[t - 1] {
                starts[seg_of[t]] = t * self.factor;
            }
        }
        let segs = (0..n)
            .map(|i| {
                let end = if i + 1 < n {
                    starts[i + 1].min(self.rows)
                } else {
                    self.rows
                };
                (starts[i].min(self.rows), end, seq[i])
            })
            .collect();
        Ok((segs, score))
    }

    /// Allowed labels per model frame from the clamps and taps (`None`: any).
    fn masks(&self, clamps: &[Clamp], taps: &[Tap]) -> Vec<Option<Mask>> {
        let mut masks: Vec<Option<Mask>> = vec![None; self.frames];
        let force = |t: usize, l: usize, masks: &mut Vec<Option<Mask>>| {
            masks[t] = Some(Mask::Only(l));
        };
        for c in clamps {
            let Some(l) = c.label.filter(|&l| self.label_seen(l)) else {
                continue;
            };
            if c.end <= c.start || c.start >= self.rows {
                continue;
            }
            let end = c.end.min(self.rows);
            // Model frames whose block lies mostly inside the segment.
            let a = (c.start + self.factor / 2) / self.factor;
            let b = (end + self.factor / 2) / self.factor;
            let b = b.min(self.frames);
            for t in a..b {
                force(t, l, &mut masks);
            }
            // A manual segment starts and ends a segment: the frames beside it are another label
            // (unless another clamp claims them).
            if a > 0 && b > a && masks[a - 1].is_none() {
                masks[a - 1] = Some(Mask::Not(l));
            }
            if b < self.frames && b > a && masks[b].is_none() {
                masks[b] = Some(Mask::Not(l));
            }
        }
        for t in taps {
            if t.frame < self.rows && t.label < self.n_labels && self.label_seen(t.label) {
                force(self.block(t.frame), t.label, &mut masks);
            }
        }
        masks
    }

    /// The emissions with every disallowed label's states at −∞.
    fn masked_em(&self, masks: &[Option<Mask>]) -> Vec<f64> {
        let ns = self.ns();
        let k = self.substates;
        let mut em = self.em.clone();
        for (t, m) in masks.iter().enumerate() {
            let Some(m) = m else { continue };
            for s in 0..ns {
                if !m.allows(s / k) {
                    em[t * ns + s] = f64::NEG_INFINITY;
                }
            }
        }
        em
    }

    /// Viterbi over the whole grammar with the frames of `clamps` and `taps` forced (a constrained
    /// Viterbi); one label per recording frame. Clamps whose label the model never saw leave their
    /// frames to the model (the caller overwrites them with the manual labels). If the chain cannot
    /// satisfy every mark (segments shorter than a label's chain of sub-states), every move is
    /// allowed at a floor cost and the decoding is repeated.
    pub fn decode_constrained(&self, clamps: &[Clamp], taps: &[Tap]) -> Vec<usize> {
        if self.frames == 0 || self.rows == 0 {
            return Vec::new();
        }
        let masks = self.masks(clamps, taps);
        let em = self.masked_em(&masks);
        let ns = self.ns();
        let path = viterbi_core(
            ns,
            &self.log_start,
            &self.log_trans,
            None,
            self.frames,
            |t| &em[t * ns..(t + 1) * ns],
            1.0,
        );
        let path = if path.log_prob > f64::NEG_INFINITY {
            path
        } else {
            let relaxed: Vec<f64> = self.log_trans.iter().map(|&v| v.max(FLOOR)).collect();
            let start: Vec<f64> = self.log_start.iter().map(|&v| v.max(FLOOR)).collect();
            viterbi_core(
                ns,
                &start,
                &relaxed,
                None,
                self.frames,
                |t| &em[t * ns..(t + 1) * ns],
                1.0,
            )
        };
        let labels: Vec<usize> = path.states.iter().map(|s| s / self.substates).collect();
        let mut out = self.upsample(&labels);
        // At the recording's rate the clamped frames carry their labels exactly.
        for c in clamps {
            if let Some(l) = c.label {
                let end = c.end.min(self.rows);
                if c.start < end {
                    out[c.start..end].fill(l);
                }
            }
        }
        for t in taps {
            if t.frame < out.len() && t.label < self.n_labels && self.label_seen(t.label) {
                out[t.frame] = t.label;
            }
        }
        out
    }

    /// p(label | whole recording) per model frame (frames × n_labels), by forward–backward over
    /// the weighted scores (Rabiner 1989, eq. 27: γₜ(s) ∝ αₜ(s) βₜ(s)), in the log domain, with
    /// the frames of `clamps` and `taps` forced as in [`decode_constrained`](Self::decode_constrained).
    pub fn label_posteriors(&self, clamps: &[Clamp], taps: &[Tap]) -> Vec<f64> {
        let (t_len, ns, k, nl) = (self.frames, self.ns(), self.substates, self.n_labels);
        if t_len == 0 || ns == 0 {
            return Vec::new();
        }
        let masks = self.masks(clamps, taps);
        let em = self.masked_em(&masks);
        // Sparse moves: predecessors of each j and successors of each i.
        let mut preds: Vec<Vec<(usize, f64)>> = vec![Vec::new(); ns];
        let mut succs: Vec<Vec<(usize, f64)>> = vec![Vec::new(); ns];
        for (i, row) in self.log_trans.chunks(ns).enumerate() {
            for (j, &a) in row.iter().enumerate() {
                if a > f64::NEG_INFINITY {
                    preds[j].push((i, a));
                    succs[i].push((j, a));
                }
            }
        }
        let mut alpha = vec![f64::NEG_INFINITY; t_len * ns];
        for s in 0..ns {
            alpha[s] = self.log_start[s] + em[s];
        }
        let mut terms = Vec::with_capacity(ns);
        for t in 1..t_len {
            for j in 0..ns {
                let e = em[t * ns + j];
                if e == f64::NEG_INFINITY {
                    continue;
                }
                terms.clear();
                terms.extend(preds[j].iter().map(|&(i, a)| alpha[(t - 1) * ns + i] + a));
                alpha[t * ns + j] = log_sum_exp(&terms) + e;
            }
        }
        let mut beta = vec![f64::NEG_INFINITY; t_len * ns];
        for s in 0..ns {
            beta[(t_len - 1) * ns + s] = 0.0;
        }
        for t in (0..t_len - 1).rev() {
            for i in 0..ns {
                terms.clear();
                terms.extend(
                    succs[i]
                        .iter()
                        .map(|&(j, a)| a + em[(t + 1) * ns + j] + beta[(t + 1) * ns + j]),
                );
                beta[t * ns + i] = log_sum_exp(&terms);
            }
        }
        let mut out = vec![0.0; t_len * nl];
        let mut per_label = vec![f64::NEG_INFINITY; nl];
        for t in 0..t_len {
            per_label.fill(f64::NEG_INFINITY);
            let mut all = Vec::with_capacity(ns);
            for s in 0..ns {
                let g = alpha[t * ns + s] + beta[t * ns + s];
                all.push(g);
            }
            let z = log_sum_exp(&all);
            if !z.is_finite() {
                continue;
            }
            for l in 0..nl {
                per_label[l] = log_sum_exp(&all[l * k..(l + 1) * k]);
                out[t * nl + l] = (per_label[l] - z).exp();
            }
        }
        out
    }

    /// Frames × n_labels posteriors upsampled to one row per recording frame.
    pub fn upsample_rows(&self, post: &[f64]) -> Vec<f64> {
        let nl = self.n_labels;
        let mut out = Vec::with_capacity(self.rows * nl);
        for f in 0..self.rows {
            let t = (f / self.factor).min(self.frames.saturating_sub(1));
            out.extend_from_slice(&post[t * nl..(t + 1) * nl]);
        }
        out
    }
}

/// The best way into sub-state `b` of segment `i` of a left-to-right chain of segments, from the
/// scores `delta` of the frame before (segment-major, `k` sub-states each): a move within segment
/// i, or the exit of segment i − 1 and the entry of i. Returns the score and the state it came
/// from (`u32::MAX` with −∞ when there is none).
fn best_into(chains: &[LabelChain], delta: &[f64], i: usize, b: usize, k: usize) -> (f64, u32) {
    let c = &chains[i];
    let mut best = f64::NEG_INFINITY;
    let mut arg = u32::MAX;
    for a in 0..k {
        let v = delta[i * k + a] + c.within[a * k + b];
        if v > best {
            best = v;
            arg = (i * k + a) as u32;
        }
    }
    if i > 0 {
        let p = &chains[i - 1];
        for a in 0..k {
            let v = delta[(i - 1) * k + a] + p.exit[a] + c.entry[b];
            if v > best {
                best = v;
                arg = ((i - 1) * k + a) as u32;
            }
        }
    }
    (best, arg)
}

/// The moves of one label's chain of sub-states in a forced alignment.
#[derive(Debug, Clone)]
struct LabelChain {
    /// within[a · k + b] = ln P(sub-state b next | sub-state a).
    within: Vec<f64>,
    /// ln P(leave the label | sub-state a).
    exit: Vec<f64>,
    /// ln P(enter at sub-state b | the label is entered).
    entry: Vec<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mask {
    Only(usize),
    Not(usize),
}

impl Mask {
    fn allows(self, l: usize) -> bool {
        match self {
            Mask::Only(x) => l == x,
            Mask::Not(x) => l != x,
        }
    }
}

/// A recording segmented with confidences: one label per recording frame and its segments.
#[derive(Debug, Clone, PartialEq)]
pub struct Scored {
    pub labels: Vec<usize>,
    pub segments: Vec<Confident>,
}

/// Segment a recording and give each segment its confidence, from one scoring of the recording.
/// Without the mean adaptation and the shortest-segment filter (the defaults) the labels are
/// exactly [`Segmenter::segment`]'s (the same Viterbi over the same weighted scores); with them,
/// `segment` gives the labels and the lattice the confidences.
pub fn segment_scored(
    model: &crate::pipeline::segmentation::Segmenter,
    features: &crate::core::linalg::Matrix,
) -> Result<Scored, crate::pipeline::segmentation::SegmentationError> {
    if features.rows() == 0 {
        return Ok(Scored {
            labels: Vec::new(),
            segments: Vec::new(),
        });
    }
    let lattice = model.lattice(features)?;
    let labels = if model.adapt_frames.is_none()
        && model.min_segment_frames <= 1
        && model.exemplars.is_empty()
    {
        lattice.decode_constrained(&[], &[])
    } else {
        model.segment(features)?
    };
    let post = lattice.upsample_rows(&lattice.label_posteriors(&[], &[]));
    let segments = segment_confidence(&labels, &post, lattice.n_labels());
    Ok(Scored { labels, segments })
}

/// Decoding with a grammar of exemplars: the recording aligned to each label sequence in
/// `exemplars` ([`Lattice::align_sequence`]; the annotated trials' own sequences, say) and the
/// best-scoring alignment kept — Viterbi over the finite grammar "one of these sequences" instead of
/// the learned label bigrams, for models trained on a few trials, whose bigrams let a decoding loop
/// or skip throws that no trial shows. Sequences with a label the model never saw are skipped.
/// Returns one label per recording frame and the index of the exemplar used (`None` when none
/// applies).
pub fn decode_by_exemplars(
    lattice: &Lattice,
    exemplars: &[Vec<usize>],
) -> Option<(Vec<usize>, usize)> {
    let mut best: Option<(f64, usize, Vec<(usize, usize, usize)>)> = None;
    for (e, seq) in exemplars.iter().enumerate() {
        if seq.is_empty() || !seq.iter().all(|&l| lattice.label_seen(l)) {
            continue;
        }
        if let Ok((segs, score)) = lattice.align_sequence(seq)
            && best.as_ref().is_none_or(|b| score > b.0)
        {
            best = Some((score, e, segs));
        }
    }
    let (_, e, segs) = best?;
    let mut out = vec![0usize; lattice.rows()];
    for (a, b, l) in segs {
        out[a..b].fill(l);
    }
    Some((out, e))
}

/// One decoded segment with its confidence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Confident {
    /// Frames `start..end` of the labels it was computed from.
    pub start: usize,
    pub end: usize,
    pub label: usize,
    /// Mean over the segment's frames of p(label) − max over the other labels of p(other), in
    /// [−1, 1] (1: the model is certain; below 0: another label is more probable on average).
    pub confidence: f64,
}

/// The segments of `labels` (one per frame) with their posterior margins from `post` (frames ×
/// n_labels, the same frames).
pub fn segment_confidence(labels: &[usize], post: &[f64], n_labels: usize) -> Vec<Confident> {
    runs(labels)
        .into_iter()
        .map(|(a, b, l)| {
            let mut sum = 0.0;
            for t in a..b {
                let row = &post[t * n_labels..(t + 1) * n_labels];
                let p = row.get(l).copied().unwrap_or(0.0);
                let other = row
                    .iter()
                    .enumerate()
                    .filter(|&(j, _)| j != l)
                    .map(|(_, &v)| v)
                    .fold(0.0, f64::max);
                sum += p - other;
            }
            Confident {
                start: a,
                end: b,
                label: l,
                confidence: sum / (b - a).max(1) as f64,
            }
        })
        .collect()
}

/// Index of the least confident segment that starts after `after` (a start frame), wrapping
/// around to the start; `None` without segments. Ties go to the earliest.
pub fn next_least_confident(segments: &[Confident], after: Option<usize>) -> Option<usize> {
    if segments.is_empty() {
        return None;
    }
    let order = |i: &usize| (ordered(segments[*i].confidence), segments[*i].start);
    let later: Vec<usize> = (0..segments.len())
        .filter(|&i| after.is_none_or(|a| segments[i].start > a))
        .collect();
    let pool = if later.is_empty() {
        (0..segments.len()).collect()
    } else {
        later
    };
    pool.into_iter().min_by_key(order)
}

/// f64 as a totally ordered key (NaN last).
fn ordered(x: f64) -> i64 {
    if x.is_nan() {
        i64::MAX
    } else {
        (x * 1e9).round() as i64
    }
}

/// A session as the "what to annotate next" order sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub id: String,
    pub surgeon: Option<String>,
    /// Fraction of the recording with manual labels (0..1).
    pub labelled: f64,
    /// Mean segment confidence of its automatic track (`None`: no automatic track yet).
    pub confidence: Option<f64>,
}

/// Sessions in the order most useful to annotate next: sessions not yet fully annotated, least
/// confident first, taking surgeons in turn (the least confident session of each surgeon not yet
/// picked, before a second of any), which spreads the annotator's effort over the variation the
/// model has to learn (uncertainty sampling with diversity: Settles, *Active Learning Literature
/// Survey*, 2009, §3.1 and §5.1). Sessions without an automatic track come after those with one,
/// then fully annotated ones, each group by id. Returns indices into `sessions`.
pub fn suggestion_order(sessions: &[Candidate]) -> Vec<usize> {
    let done = |c: &Candidate| c.labelled >= 0.999;
    let mut scored: Vec<usize> = (0..sessions.len())
        .filter(|&i| !done(&sessions[i]) && sessions[i].confidence.is_some())
        .collect();
    scored.sort_by_key(|&i| {
        (
            ordered(sessions[i].confidence.unwrap_or(0.0)),
            sessions[i].id.clone(),
        )
    });
    let mut out = Vec::with_capacity(sessions.len());
    let mut taken = vec![false; scored.len()];
    while out.len() < scored.len() {
        let mut seen: Vec<Option<&str>> = Vec::new();
        for (p, &i) in scored.iter().enumerate() {
            if taken[p] {
                continue;
            }
            let s = sessions[i].surgeon.as_deref();
            if s.is_some() && seen.contains(&s) {
                continue;
            }
            seen.push(s);
            taken[p] = true;
            out.push(i);
        }
    }
    let mut rest: Vec<usize> = (0..sessions.len())
        .filter(|&i| !done(&sessions[i]) && sessions[i].confidence.is_none())
        .collect();
    rest.sort_by(|&a, &b| sessions[a].id.cmp(&sessions[b].id));
    out.extend(rest);
    let mut full: Vec<usize> = (0..sessions.len())
        .filter(|&i| done(&sessions[i]))
        .collect();
    full.sort_by(|&a, &b| sessions[a].id.cmp(&sessions[b].id));
    out.extend(full);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A lattice of 2 labels × 1 sub-state, stay ln 0.9 / switch ln 0.1, from per-frame scores.
    fn lattice(scores: &[[f64; 2]], factor: usize) -> Lattice {
        let em: Vec<f64> = scores.iter().flat_map(|r| r.iter().copied()).collect();
        let (s, m) = (0.9f64.ln(), 0.1f64.ln());
        Lattice::new(
            2,
            1,
            factor,
            scores.len() * factor,
            em,
            vec![0.5f64.ln(); 2],
            vec![s, m, m, s],
        )
    }

    #[test]
    fn taps_give_one_segment_each_in_order_containing_the_tap() {
        // Evidence: label 0 on frames 0..4, label 1 on 4..10.
        let sc: Vec<[f64; 2]> = (0..10)
            .map(|t| if t < 4 { [0.0, -3.0] } else { [-3.0, 0.0] })
            .collect();
        let l = lattice(&sc, 1);
        let out = l
            .align_taps(&[Tap { frame: 1, label: 0 }, Tap { frame: 7, label: 1 }])
            .unwrap();
        assert_eq!(out, [0, 0, 0, 0, 1, 1, 1, 1, 1, 1]);
        // Taps against the evidence still get their segments: the tapped label 0 at frame 8
        // forces a third segment around it.
        let out = l
            .align_taps(&[
                Tap { frame: 1, label: 0 },
                Tap { frame: 5, label: 1 },
                Tap { frame: 8, label: 0 },
            ])
            .unwrap();
        assert_eq!(out[1], 0);
        assert_eq!(out[5], 1);
        assert_eq!(out[8], 0);
        let segs = runs(&out);
        assert_eq!(segs.len(), 3, "{out:?}");
    }

    #[test]
    fn a_sequence_aligns_in_order_and_the_best_exemplar_wins() {
        // Evidence: label 0 on 0..3, 1 on 3..7, 0 on 7..10.
        let sc: Vec<[f64; 2]> = (0..10)
            .map(|t| {
                if (3..7).contains(&t) {
                    [-3.0, 0.0]
                } else {
                    [0.0, -3.0]
                }
            })
            .collect();
        let l = lattice(&sc, 1);
        let (segs, score) = l.align_sequence(&[0, 1, 0]).unwrap();
        assert_eq!(segs, [(0, 3, 0), (3, 7, 1), (7, 10, 0)]);
        // One segment per label even against the evidence, each at least one frame.
        let (segs1, score1) = l.align_sequence(&[1]).unwrap();
        assert_eq!(segs1, [(0, 10, 1)]);
        assert!(score1 < score);
        let (segs5, _) = l.align_sequence(&[0, 1, 0, 1, 0]).unwrap();
        assert_eq!(segs5.len(), 5);
        assert!(segs5.iter().all(|&(a, b, _)| b > a), "{segs5:?}");
        assert_eq!((segs5[0].0, segs5[4].1), (0, 10));
        // Of the exemplars, the one the evidence supports; a sequence with an unseen label or
        // more segments than frames is skipped.
        let ex = vec![vec![1], vec![0, 1, 0], vec![0, 1]];
        let (labels, which) = decode_by_exemplars(&l, &ex).unwrap();
        assert_eq!(which, 1);
        assert_eq!(labels, [0, 0, 0, 1, 1, 1, 1, 0, 0, 0]);
        assert!(decode_by_exemplars(&l, &[vec![5]]).is_none());
        assert!(decode_by_exemplars(&l, &[vec![0; 11]]).is_none());
        assert!(l.align_sequence(&[]).is_err());
        // At a block factor of 3 the edges are on block boundaries and the segments cover every
        // recording frame.
        let l3 = lattice(&sc, 3);
        let (segs, _) = l3.align_sequence(&[0, 1, 0]).unwrap();
        assert_eq!(segs, [(0, 9, 0), (9, 21, 1), (21, 30, 0)]);
    }

    #[test]
    fn same_label_twice_is_two_segments_and_bad_taps_are_errors() {
        let sc = vec![[0.0, -1.0]; 8];
        let l = lattice(&sc, 1);
        let out = l
            .align_taps(&[Tap { frame: 1, label: 0 }, Tap { frame: 6, label: 0 }])
            .unwrap();
        assert!(out.iter().all(|&x| x == 0));
        assert_eq!(l.align_taps(&[]), Err(AssistError::NoTaps));
        assert_eq!(
            l.align_taps(&[Tap { frame: 8, label: 0 }]),
            Err(AssistError::TapOutside { frame: 8, rows: 8 })
        );
        assert_eq!(
            l.align_taps(&[Tap { frame: 2, label: 5 }]),
            Err(AssistError::UnknownLabel {
                label: 5,
                labels: 2
            })
        );
        // The later of two taps on one frame replaces the earlier.
        let out = l
            .align_taps(&[Tap { frame: 3, label: 0 }, Tap { frame: 3, label: 1 }])
            .unwrap();
        assert!(out.iter().all(|&x| x == 1));
    }

    #[test]
    fn taps_in_one_block_are_split_at_the_recording_rate() {
        // Factor 3: recording frames 3,4 are one model frame; taps there give two segments with
        // the edge between them.
        let sc = vec![[0.0, 0.0]; 4];
        let l = lattice(&sc, 3);
        let out = l
            .align_taps(&[Tap { frame: 3, label: 0 }, Tap { frame: 4, label: 1 }])
            .unwrap();
        assert_eq!(out.len(), 12);
        assert_eq!(out[3], 0);
        assert_eq!(out[4], 1);
        assert_eq!(runs(&out).len(), 2);
    }

    #[test]
    fn a_clamp_moves_the_neighbouring_decoding() {
        // Weak evidence for 1 on frames 3..6 inside 0s; a clamp of label 1 on 2..7 extends it.
        let sc: Vec<[f64; 2]> = (0..10)
            .map(|t| {
                if (3..6).contains(&t) {
                    [-2.0, 0.0]
                } else {
                    [0.0, -2.0]
                }
            })
            .collect();
        let l = lattice(&sc, 1);
        let free = l.decode_constrained(&[], &[]);
        assert_eq!(free, [0, 0, 0, 1, 1, 1, 0, 0, 0, 0]);
        let c = l.decode_constrained(
            &[Clamp {
                start: 2,
                end: 7,
                label: Some(1),
            }],
            &[],
        );
        assert_eq!(c, [0, 0, 1, 1, 1, 1, 1, 0, 0, 0]);
        // A clamp of label 0 over the 1s removes them, and since a manual segment starts and ends
        // where it says, the frames just outside it take another label; a tap forces one frame.
        let c = l.decode_constrained(
            &[Clamp {
                start: 3,
                end: 6,
                label: Some(0),
            }],
            &[],
        );
        assert_eq!(c, [0, 0, 1, 0, 0, 0, 1, 0, 0, 0]);
        let c = l.decode_constrained(&[], &[Tap { frame: 8, label: 1 }]);
        assert_eq!(c[8], 1);
    }

    #[test]
    fn posteriors_sum_to_one_and_confidence_follows_the_evidence() {
        let sc: Vec<[f64; 2]> = (0..12)
            .map(|t| match t {
                0..=4 => [0.0, -6.0],
                5..=6 => [-0.1, 0.0],
                _ => [-6.0, 0.0],
            })
            .collect();
        let l = lattice(&sc, 1);
        let post = l.label_posteriors(&[], &[]);
        for t in 0..12 {
            let s = post[2 * t] + post[2 * t + 1];
            assert!((s - 1.0).abs() < 1e-9, "frame {t}: {s}");
        }
        // Matches enumeration of all 2^12 paths for one frame's posterior.
        let (s, m) = (0.9f64.ln(), 0.1f64.ln());
        let mut z = Vec::new();
        let mut z0 = Vec::new();
        for path in 0u32..(1 << 12) {
            let st = |t: usize| ((path >> t) & 1) as usize;
            let mut v = 0.5f64.ln() + sc[0][st(0)];
            for t in 1..12 {
                v += if st(t) == st(t - 1) { s } else { m } + sc[t][st(t)];
            }
            z.push(v);
            if st(5) == 0 {
                z0.push(v);
            }
        }
        let p5 = (log_sum_exp(&z0) - log_sum_exp(&z)).exp();
        assert!((post[10] - p5).abs() < 1e-9, "{} vs {p5}", post[10]);
        let labels = l.decode_constrained(&[], &[]);
        let conf = segment_confidence(&labels, &post, 2);
        assert_eq!(conf.len(), 2);
        assert!(conf.iter().all(|c| c.confidence > 0.5), "{conf:?}");
        // A segment on weak evidence is less confident than one on strong evidence.
        let weak = segment_confidence(&[0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1], &post, 2);
        assert!(weak[1].confidence < conf[1].confidence + 1e-12);
        assert_eq!(
            next_least_confident(&conf, None),
            Some(if conf[0].confidence <= conf[1].confidence {
                0
            } else {
                1
            })
        );
    }

    #[test]
    fn suggestions_take_the_least_confident_of_each_surgeon_in_turn() {
        let c = |id: &str, s: &str, lab: f64, conf: Option<f64>| Candidate {
            id: id.into(),
            surgeon: Some(s.into()),
            labelled: lab,
            confidence: conf,
        };
        let sessions = vec![
            c("B1", "B", 0.0, Some(0.2)),
            c("B2", "B", 0.0, Some(0.1)),
            c("C1", "C", 0.0, Some(0.5)),
            c("C2", "C", 1.0, Some(0.0)),
            c("D1", "D", 0.0, None),
            c("E1", "E", 0.3, Some(0.9)),
        ];
        let order: Vec<&str> = suggestion_order(&sessions)
            .into_iter()
            .map(|i| sessions[i].id.as_str())
            .collect();
        assert_eq!(order, ["B2", "C1", "E1", "B1", "D1", "C2"]);
    }
}
