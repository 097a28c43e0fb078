//! Min/max decimation per screen column, so that a recording of any length draws at once.
//!
//! A plot column covers a time interval; drawing the minimum and maximum of the samples in it keeps every spike
//! visible (unlike taking every n-th sample). Scanning the raw samples would cost O(samples) per frame — 8.6 M
//! samples for twelve channels of an hour at 200 Hz — so [`MinMaxIndex`] keeps a pyramid of block minima and
//! maxima (blocks of 32, 64, 128, … samples, about n/16 values in all) and answers the min/max of any index range
//! in O(log n). A frame then costs O(columns · log n) per channel.
//!
//! NaN samples (a message that did not carry the field) are skipped; a column with only NaN is empty.

/// Block size of the lowest pyramid level.
const BASE: usize = 32;

/// Min/max pyramid of one channel's values.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MinMaxIndex {
    /// `levels[k][i]` = (min, max) of samples `[i·BASE·2^k, (i+1)·BASE·2^k)`; (+∞, −∞) when all are NaN.
    levels: Vec<Vec<(f64, f64)>>,
}

fn fold(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    (a.0.min(b.0), a.1.max(b.1))
}

fn scan(values: &[f64]) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for &v in values {
        // Comparisons with NaN are false, so NaN never enters.
        if v < lo {
            lo = v;
        }
        if v > hi {
            hi = v;
        }
    }
    (lo, hi)
}

impl MinMaxIndex {
    /// Build the pyramid (O(n)).
    pub fn build(values: &[f64]) -> MinMaxIndex {
        let mut levels = Vec::new();
        let mut cur: Vec<(f64, f64)> = values.chunks_exact(BASE).map(scan).collect();
        while !cur.is_empty() {
            let next: Vec<(f64, f64)> = cur.chunks_exact(2).map(|p| fold(p[0], p[1])).collect();
            levels.push(cur);
            cur = next;
        }
        MinMaxIndex { levels }
    }

    /// Bytes held by the pyramid.
    pub fn memory_bytes(&self) -> usize {
        self.levels.iter().map(|l| l.len() * 16).sum()
    }

    /// Minimum and maximum of `values[i0..i1]` (NaN skipped); `None` when the range is empty or all NaN.
    /// `values` must be the slice the index was built from.
    pub fn range(&self, values: &[f64], i0: usize, i1: usize) -> Option<(f64, f64)> {
        let i1 = i1.min(values.len());
        if i0 >= i1 {
            return None;
        }
        // Whole blocks [b0, b1) of the base level; the ragged ends are scanned.
        let b0 = i0.div_ceil(BASE);
        let b1 = i1 / BASE;
        let acc = if b0 >= b1 || self.levels.is_empty() {
            scan(&values[i0..i1])
        } else {
            let mut acc = fold(scan(&values[i0..b0 * BASE]), scan(&values[b1 * BASE..i1]));
            // Bottom-up cover of [b0, b1) by aligned blocks, as in a segment tree.
            let (mut a, mut b) = (b0, b1);
            for level in &self.levels {
                if a >= b {
                    break;
                }
                if a % 2 == 1 {
                    acc = fold(acc, level[a]);
                    a += 1;
                }
                if b % 2 == 1 {
                    b -= 1;
                    acc = fold(acc, level[b]);
                }
                // Whatever is left of [a, b) is an even-aligned run; blocks past the last full pair of this level
                // (an odd trailing block) were taken above.
                a /= 2;
                b /= 2;
            }
            acc
        };
        (acc.0 <= acc.1).then_some(acc)
    }
}

/// Value at `t` by linear interpolation between the samples around it (`None` outside the samples or at NaN).
fn interpolate(timestamps: &[i64], values: &[f64], t: i64) -> Option<f64> {
    let i = timestamps.partition_point(|&x| x < t);
    if i < timestamps.len() && timestamps[i] == t {
        let v = values[i];
        return (!v.is_nan()).then_some(v);
    }
    if i == 0 || i >= timestamps.len() {
        return None;
    }
    let (ta, tb) = (timestamps[i - 1], timestamps[i]);
    let (va, vb) = (values[i - 1], values[i]);
    if va.is_nan() || vb.is_nan() || tb <= ta {
        return None;
    }
    Some(va + (vb - va) * ((t - ta) as f64 / (tb - ta) as f64))
}

/// The first index `i ≥ from` with `ts[i] ≥ t` (`ts.len()` if none), for sorted `ts`: the same answer as
/// `from + ts[from..].partition_point(|&x| x < t)`. A plain binary search over an hour of samples touches ~20
/// cache lines far apart for every plot column; here the index is first guessed from the mean sampling period
/// (exact for regularly sampled streams), then corrected by galloping from the guess, so a column costs one or
/// two cache lines.
fn seek(ts: &[i64], from: usize, t: i64) -> usize {
    let n = ts.len();
    if from >= n || ts[from] >= t {
        return from.min(n);
    }
    // ts[from] < t here.
    let last = n - 1;
    let guess = if ts[last] > ts[from] && last > from {
        let period = (ts[last] - ts[from]) as f64 / (last - from) as f64;
        let g = from as f64 + ((t - ts[from]) as f64 / period).ceil();
        (g.clamp(from as f64 + 1.0, n as f64)) as usize
    } else {
        n
    };
    // Invariant for the final search: ts[lo] < t, and hi == n or ts[hi] ≥ t.
    let (mut lo, mut hi);
    if guess < n && ts[guess] < t {
        // Too early: gallop forward.
        lo = guess;
        let mut step = 1;
        loop {
            let probe = lo + step;
            if probe >= n {
                hi = n;
                break;
            }
            if ts[probe] >= t {
                hi = probe;
                break;
            }
            lo = probe;
            step *= 2;
        }
    } else {
        // guess == n or ts[guess] ≥ t: gallop backward towards `from` (ts[from] < t).
        hi = guess;
        let mut step = 1;
        loop {
            let probe = hi.saturating_sub(step).max(from);
            if ts[probe] < t {
                lo = probe;
                break;
            }
            hi = probe;
            step *= 2;
        }
    }
    lo + 1 + ts[lo + 1..hi].partition_point(|&x| x < t)
}

/// Min and max of a channel in each of `columns` equal time slices of `[t0, t1)`, written into `out` (cleared
/// first). A slice without samples (zoomed in beyond the sampling rate) gets the range of the line between the
/// samples around it, so a plot stays continuous at any zoom.
pub fn decimate_columns(
    timestamps: &[i64],
    values: &[f64],
    index: &MinMaxIndex,
    t0: i64,
    t1: i64,
    columns: usize,
    out: &mut Vec<Option<(f64, f64)>>,
) {
    out.clear();
    if columns == 0 || t1 <= t0 || timestamps.is_empty() {
        out.resize(columns, None);
        return;
    }
    let n = values.len().min(timestamps.len());
    let span = (t1 - t0) as i128;
    let edge = |c: usize| t0 + (span * c as i128 / columns as i128) as i64;
    let ts = &timestamps[..n];
    let mut i_start = ts.partition_point(|&x| x < t0);
    for c in 0..columns {
        let (a, b) = (edge(c), edge(c + 1));
        let i_end = seek(ts, i_start, b);
        let r = if i_end > i_start {
            index.range(&values[..n], i_start, i_end)
        } else {
            match (
                interpolate(&timestamps[..n], &values[..n], a),
                interpolate(&timestamps[..n], &values[..n], b),
            ) {
                (Some(x), Some(y)) => Some((x.min(y), x.max(y))),
                (Some(x), None) | (None, Some(x)) => Some((x, x)),
                (None, None) => None,
            }
        };
        out.push(r);
        i_start = i_end;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(values: &[f64], i0: usize, i1: usize) -> Option<(f64, f64)> {
        let r = scan(&values[i0..i1]);
        (r.0 <= r.1).then_some(r)
    }

    #[test]
    fn seek_equals_partition_point() {
        // Regular, jittered, gapped and duplicated timestamps.
        let mut s = 99u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 33) as i64
        };
        let regular: Vec<i64> = (0..3000).map(|i| 1_000 + i * 5).collect();
        let mut jittered: Vec<i64> = (0..3000).map(|i| i * 50 + rnd() % 40).collect();
        jittered.sort();
        let mut gapped: Vec<i64> = (0..1500).map(|i| i * 3).collect();
        gapped.extend((0..1500).map(|i| 1_000_000 + i * 3));
        let dup: Vec<i64> = (0..3000).map(|i| (i / 7) * 10).collect();
        for ts in [&regular, &jittered, &gapped, &dup, &vec![5i64], &Vec::new()] {
            let hi = ts.last().copied().unwrap_or(0) + 20;
            for _ in 0..3000 {
                let from = if ts.is_empty() {
                    0
                } else {
                    (rnd() as usize) % (ts.len() + 1)
                };
                let t = rnd() % (hi + 40) - 20;
                let want = from + ts[from.min(ts.len())..].partition_point(|&x| x < t);
                assert_eq!(
                    seek(ts, from, t),
                    want.min(ts.len()).max(from.min(ts.len())),
                    "from {from} t {t}"
                );
            }
        }
    }

    #[test]
    fn range_equals_brute_force() {
        let values: Vec<f64> = (0..5000)
            .map(|i| ((i * 7919) % 1013) as f64 - 500.0 + if i % 97 == 0 { f64::NAN } else { 0.0 })
            .collect();
        let idx = MinMaxIndex::build(&values);
        for (i0, i1) in [
            (0, 5000),
            (1, 4999),
            (31, 33),
            (32, 64),
            (0, 1),
            (100, 3900),
            (4990, 5000),
            (7, 7),
        ] {
            assert_eq!(
                idx.range(&values, i0, i1),
                brute(&values, i0, i1),
                "{i0}..{i1}"
            );
        }
        let mut s = 12345u64;
        for _ in 0..2000 {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let a = (s >> 33) as usize % 5001;
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let b = (s >> 33) as usize % 5001;
            let (a, b) = (a.min(b), a.max(b));
            assert_eq!(idx.range(&values, a, b), brute(&values, a, b), "{a}..{b}");
        }
    }

    #[test]
    fn spikes_survive_decimation() {
        let ts: Vec<i64> = (0..100_000).map(|i| i * 5_000_000).collect();
        let mut v = vec![0.0; 100_000];
        v[54_321] = 9.0;
        v[12] = -3.0;
        let idx = MinMaxIndex::build(&v);
        let mut out = Vec::new();
        decimate_columns(&ts, &v, &idx, 0, ts[99_999] + 1, 80, &mut out);
        assert_eq!(out.len(), 80);
        let hi = out.iter().flatten().map(|r| r.1).fold(f64::MIN, f64::max);
        let lo = out.iter().flatten().map(|r| r.0).fold(f64::MAX, f64::min);
        assert_eq!((lo, hi), (-3.0, 9.0));
        assert_eq!(out[54_321 * 80 / 100_000], Some((0.0, 9.0)));
        assert!(idx.memory_bytes() < 100_000 * 8 / 8);
    }

    #[test]
    fn zoomed_in_beyond_samples_interpolates() {
        let ts = vec![0, 1_000_000_000];
        let v = vec![0.0, 10.0];
        let idx = MinMaxIndex::build(&v);
        let mut out = Vec::new();
        decimate_columns(&ts, &v, &idx, 250_000_000, 750_000_000, 2, &mut out);
        assert_eq!(out, vec![Some((2.5, 5.0)), Some((5.0, 7.5))]);
        decimate_columns(&ts, &v, &idx, 2_000_000_000, 3_000_000_000, 3, &mut out);
        assert_eq!(out, vec![None, None, None]);
        decimate_columns(&[], &[], &idx, 0, 10, 3, &mut out);
        assert_eq!(out, vec![None, None, None]);
    }
}
