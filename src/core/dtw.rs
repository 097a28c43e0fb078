//! Multidimensional dynamic time warping (paper 000 §III-A).
//!
//! "DTW sets each entry (i, j) of a matrix D to the distance between datapoints vᵢ, vⱼ, i.e.
//! D[i, j] = √(Σₗ (v_{i,ℓ} − v_{j,ℓ})²) … The matrix D is then traversed through a dynamic
//! programming approach to find the best synchronization by minimizing the sum of distances
//! between all points that are warped onto each other." Each surgeme is aligned to the trial
//! of median duration ([`align_to_median`]).
//!
//! Recurrence (steps (i−1, j−1), (i−1, j), (i, j−1), no step weights):
//! `A(i, j) = c(aᵢ, bⱼ) + min(A(i−1, j−1), A(i−1, j), A(i, j−1))`, `A(−1, −1) = 0`.
//! Two local costs ([`LocalCost`]):
//! * [`LocalCost::Euclidean`] — c = ‖aᵢ − bⱼ‖, distance = A(n−1, m−1) (the paper's);
//! * [`LocalCost::SquaredEuclideanSqrt`] — c = ‖aᵢ − bⱼ‖², distance = √A(n−1, m−1) (the
//!   default of dtaidistance and tslearn). The two give different numbers and may choose
//!   different paths.
//!
//! Sakoe–Chiba band of radius `r`: for equal lengths, cell (i, j) is allowed when |i − j| ≤ r.
//! For n ≠ m the band is widened on the side of the longer sequence by |n − m| so that the end
//! cell is always reachable: allowed when −r − max(0, n − m) ≤ j − i ≤ r + max(0, m − n). This is
//! exactly tslearn's `sakoe_chiba_radius=r` and dtaidistance's `window=r + 1` (dtaidistance
//! counts the diagonal itself: its `window=1` allows only |i − j| = 0 for n = m).
//!
//! Values whose differences overflow when squared (|x| ≳ 1e154) give an infinite distance.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::linalg::{Fused, Matrix, MulAdd, Unfused, has_avx2_fma};

/// What went wrong in a DTW computation.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DtwError {
    #[error("sequence {index} is empty: every sequence needs at least one frame")]
    EmptySequence { index: usize },
    #[error("sequence {index} has no features (0 columns)")]
    NoFeatures { index: usize },
    #[error(
        "sequence {index} has {got} features but sequence 0 has {expected}: align sequences of the same channels"
    )]
    DimensionMismatch {
        index: usize,
        expected: usize,
        got: usize,
    },
    #[error(
        "sequence {index}, frame {row}, feature {col} is not finite (NaN or ±∞): clean or drop it"
    )]
    NonFinite {
        index: usize,
        row: usize,
        col: usize,
    },
    #[error("no sequences given: align at least one")]
    NoSequences,
}

/// The local cost between two frames and how costs add up along the path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum LocalCost {
    /// ‖aᵢ − bⱼ‖ summed along the path (paper 000 §III-A).
    #[default]
    Euclidean,
    /// ‖aᵢ − bⱼ‖² summed along the path, square root of the total (dtaidistance, tslearn).
    SquaredEuclideanSqrt,
}

/// DTW settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Dtw {
    pub cost: LocalCost,
    /// Sakoe–Chiba radius (see the module docs for n ≠ m); `None` = no constraint.
    pub band: Option<usize>,
}

/// A warping path and its distance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Alignment {
    pub distance: f64,
    /// Matched index pairs (i in `a`, j in `b`) from (0, 0) to (n − 1, m − 1), both
    /// non-decreasing, each step advancing i, j or both by one.
    pub path: Vec<(usize, usize)>,
}

/// The result of [`align_to_median`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MedianAlignment {
    /// Index of the reference (the sequence of median length).
    pub reference: usize,
    /// Every sequence warped onto the reference's time axis (reference length × d); the
    /// reference itself is returned unchanged.
    pub warped: Vec<Matrix>,
    /// Warping path of each sequence against the reference (i in the reference, j in it).
    pub paths: Vec<Vec<(usize, usize)>>,
    /// DTW distance of each sequence to the reference (0 for the reference).
    pub distances: Vec<f64>,
}

fn check_seq(index: usize, s: &Matrix, d: Option<usize>) -> Result<(), DtwError> {
    if s.rows() == 0 {
        return Err(DtwError::EmptySequence { index });
    }
    if s.cols() == 0 {
        return Err(DtwError::NoFeatures { index });
    }
    if let Some(d) = d
        && s.cols() != d
    {
        return Err(DtwError::DimensionMismatch {
            index,
            expected: d,
            got: s.cols(),
        });
    }
    if let Some((row, col)) = s.first_non_finite() {
        return Err(DtwError::NonFinite { index, row, col });
    }
    Ok(())
}

/// Allowed column range `[lo, hi]` of row `i` (see the module docs).
#[inline]
fn band_range(i: usize, n: usize, m: usize, band: Option<usize>) -> (usize, usize) {
    match band {
        None => (0, m - 1),
        Some(r) => {
            let below = r + n.saturating_sub(m);
            let above = r + m.saturating_sub(n);
            (i.saturating_sub(below), (i + above).min(m - 1))
        }
    }
}

fn transpose(s: &Matrix) -> Vec<f64> {
    let (m, d) = (s.rows(), s.cols());
    let mut t = vec![0.0; m * d];
    for (j, row) in s.iter_rows().enumerate() {
        for (k, &v) in row.iter().enumerate() {
            t[k * m + j] = v;
        }
    }
    t
}

/// Local costs of frame `ai` against frames `lo..=hi` of `b` (stored feature-major in `bt`,
/// `m` frames), written to `out[..=hi − lo]`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn cost_row_impl<M: MulAdd>(
    ai: &[f64],
    bt: &[f64],
    m: usize,
    lo: usize,
    hi: usize,
    sqrt: bool,
    out: &mut [f64],
) {
    let w = hi + 1 - lo;
    let out = &mut out[..w];
    out.fill(0.0);
    for (k, &a) in ai.iter().enumerate() {
        let col = &bt[k * m + lo..k * m + lo + w];
        for (o, &b) in out.iter_mut().zip(col) {
            let t = a - b;
            *o = M::madd(t, t, *o);
        }
    }
    if sqrt {
        for o in out.iter_mut() {
            *o = o.sqrt();
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
fn cost_row_fma(
    ai: &[f64],
    bt: &[f64],
    m: usize,
    lo: usize,
    hi: usize,
    sqrt: bool,
    out: &mut [f64],
) {
    cost_row_impl::<Fused>(ai, bt, m, lo, hi, sqrt, out)
}

#[inline]
#[allow(clippy::too_many_arguments)] // the kernel's inputs; a struct would only rename them
fn cost_row(
    fma: bool,
    ai: &[f64],
    bt: &[f64],
    m: usize,
    lo: usize,
    hi: usize,
    sqrt: bool,
    out: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    if fma {
        // SAFETY: `fma` is true only when the CPU has AVX2 and FMA (`has_avx2_fma`).
        return unsafe { cost_row_fma(ai, bt, m, lo, hi, sqrt, out) };
    }
    let _ = fma;
    cost_row_impl::<Unfused>(ai, bt, m, lo, hi, sqrt, out)
}

/// Local costs along an anti-diagonal: `out[q] = c(a[ia + q], b[m − 1 − (ib + q)])` for
/// q < w, with `at` (d × n) and `brev` (d × m, b reversed) feature-major. Features are summed
/// in order 0..d for each cell, exactly as [`cost_row_impl`] does.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn diag_costs_impl<M: MulAdd>(
    at: &[f64],
    n: usize,
    brev: &[f64],
    m: usize,
    d: usize,
    ia: usize,
    ib: usize,
    w: usize,
    sqrt: bool,
    out: &mut [f64],
) {
    let out = &mut out[..w];
    // 32 cells at a time: eight independent 4-lane accumulator chains hide the FMA latency
    // (a single chain over the d features would wait on each previous FMA).
    const L: usize = 32;
    let full = w / L * L;
    let mut q = 0;
    while q < full {
        let mut acc = [0.0f64; L];
        for f in 0..d {
            let ar = &at[f * n + ia + q..f * n + ia + q + L];
            let br = &brev[f * m + ib + q..f * m + ib + q + L];
            for l in 0..L {
                let t = ar[l] - br[l];
                acc[l] = M::madd(t, t, acc[l]);
            }
        }
        out[q..q + L].copy_from_slice(&acc);
        q += L;
    }
    for (q, o) in out.iter_mut().enumerate().skip(full) {
        let mut acc = 0.0;
        for f in 0..d {
            let t = at[f * n + ia + q] - brev[f * m + ib + q];
            acc = M::madd(t, t, acc);
        }
        *o = acc;
    }
    if sqrt {
        for o in out.iter_mut() {
            *o = o.sqrt();
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
fn diag_costs_fma(
    at: &[f64],
    n: usize,
    brev: &[f64],
    m: usize,
    d: usize,
    ia: usize,
    ib: usize,
    w: usize,
    sqrt: bool,
    out: &mut [f64],
) {
    diag_costs_impl::<Fused>(at, n, brev, m, d, ia, ib, w, sqrt, out)
}

#[inline]
#[allow(clippy::too_many_arguments)]
fn diag_costs(
    fma: bool,
    at: &[f64],
    n: usize,
    brev: &[f64],
    m: usize,
    d: usize,
    ia: usize,
    ib: usize,
    w: usize,
    sqrt: bool,
    out: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    if fma {
        // SAFETY: `fma` is true only when the CPU has AVX2 and FMA (`has_avx2_fma`).
        return unsafe { diag_costs_fma(at, n, brev, m, d, ia, ib, w, sqrt, out) };
    }
    let _ = fma;
    diag_costs_impl::<Unfused>(at, n, brev, m, d, ia, ib, w, sqrt, out)
}

/// Backtrack directions stored by [`Dtw::align`].
const DIR_DIAG: u8 = 0;
const DIR_UP: u8 = 1;
const DIR_LEFT: u8 = 2;

/// Anti-diagonals per strip in [`Dtw::distance`].
const STRIP: usize = 32;
/// Rows per block in [`Dtw::distance`]: a block reads `BLOCK` frames of a and
/// `BLOCK + STRIP` of b (d = 20: 10 KB + 15 KB, inside L1).
const BLOCK: usize = 64;

/// Which instruction set computes the local costs. Every kernel does the same arithmetic per
/// cell (features summed in order 0..d, one fused multiply-add each when the CPU has FMA), so
/// the choice changes the speed, not the result.
#[derive(Clone, Copy, PartialEq, Eq)]
enum CostKernel {
    Plain,
    Avx2Fma,
    Avx512,
}

impl CostKernel {
    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if has_avx2_fma() {
                if std::arch::is_x86_feature_detected!("avx512f") {
                    return CostKernel::Avx512;
                }
                return CostKernel::Avx2Fma;
            }
        }
        CostKernel::Plain
    }
}

/// The inputs of the anti-diagonal cost kernels of [`Dtw::distance`].
struct DiagCosts<'a> {
    at: &'a [f64],
    n: usize,
    brev: &'a [f64],
    m: usize,
    d: usize,
    sqrt: bool,
    kernel: CostKernel,
}

impl DiagCosts<'_> {
    /// `out[q] = c(a[ia + q], brev[ib + q])` for q < w (one anti-diagonal).
    #[inline]
    fn single(&self, ia: usize, ib: usize, w: usize, out: &mut [f64]) {
        let fma = self.kernel != CostKernel::Plain;
        diag_costs(
            fma, self.at, self.n, self.brev, self.m, self.d, ia, ib, w, self.sqrt, out,
        );
    }

    /// Two neighbouring anti-diagonals k and k + 1 over the same rows: `out0[q] = c(a[ia + q],
    /// brev[ib + q])` and `out1[q] = c(a[ia + q], brev[ib − 1 + q])` for q < w (`ib ≥ 1`). The
    /// frames of a are loaded once for both.
    #[inline]
    fn pair(&self, ia: usize, ib: usize, w: usize, out0: &mut [f64], out1: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        if self.kernel == CostKernel::Avx512 {
            assert!(
                ib >= 1 && ia + w <= self.n && ib + w <= self.m,
                "pair kernel bounds"
            );
            assert!(out0.len() >= w && out1.len() >= w, "pair kernel outputs");
            assert!(self.at.len() >= self.n * self.d && self.brev.len() >= self.m * self.d);
            // SAFETY: the CPU has AVX-512F (CostKernel::detect); the asserts above bound every
            // load and store of the kernel.
            return unsafe {
                diag_pair_costs_avx512(
                    self.at, self.n, self.brev, self.m, self.d, ia, ib, w, self.sqrt, out0, out1,
                )
            };
        }
        self.single(ia, ib, w, out0);
        self.single(ia, ib - 1, w, out1);
    }
}

/// AVX-512 version of [`DiagCosts::pair`]: 32 rows × 2 diagonals per step (eight 8-lane
/// accumulators hide the FMA latency), then 8 rows, then a masked tail.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn diag_pair_costs_avx512(
    at: &[f64],
    n: usize,
    brev: &[f64],
    m: usize,
    d: usize,
    ia: usize,
    ib: usize,
    w: usize,
    sqrt: bool,
    out0: &mut [f64],
    out1: &mut [f64],
) {
    use std::arch::x86_64::*;
    let pa = at.as_ptr();
    let pb = brev.as_ptr();
    let (o0, o1) = (out0.as_mut_ptr(), out1.as_mut_ptr());
    let fin = |v: __m512d| if sqrt { _mm512_sqrt_pd(v) } else { v };
    let mut q = 0;
    // SAFETY (all blocks below): rows ia + q .. ia + q + 8 ≤ ia + w ≤ n of `at` and
    // ib − 1 + q .. ib + q + 8 ≤ ib + w ≤ m of `brev` per feature; outputs q + 8 ≤ w.
    unsafe {
        while q + 32 <= w {
            let mut x = [_mm512_setzero_pd(); 4];
            let mut y = [_mm512_setzero_pd(); 4];
            for f in 0..d {
                let ar = pa.add(f * n + ia + q);
                let br = pb.add(f * m + ib + q);
                for l in 0..4 {
                    let av = _mm512_loadu_pd(ar.add(8 * l));
                    let t0 = _mm512_sub_pd(av, _mm512_loadu_pd(br.add(8 * l)));
                    let t1 = _mm512_sub_pd(av, _mm512_loadu_pd(br.add(8 * l).sub(1)));
                    x[l] = _mm512_fmadd_pd(t0, t0, x[l]);
                    y[l] = _mm512_fmadd_pd(t1, t1, y[l]);
                }
            }
            for l in 0..4 {
                _mm512_storeu_pd(o0.add(q + 8 * l), fin(x[l]));
                _mm512_storeu_pd(o1.add(q + 8 * l), fin(y[l]));
            }
            q += 32;
        }
        while q < w {
            let left = w - q;
            let mask: __mmask8 = if left >= 8 { 0xff } else { (1u8 << left) - 1 };
            let mut x = _mm512_setzero_pd();
            let mut y = _mm512_setzero_pd();
            for f in 0..d {
                let ar = pa.add(f * n + ia + q);
                let br = pb.add(f * m + ib + q);
                let av = _mm512_maskz_loadu_pd(mask, ar);
                let t0 = _mm512_sub_pd(av, _mm512_maskz_loadu_pd(mask, br));
                let t1 = _mm512_sub_pd(av, _mm512_maskz_loadu_pd(mask, br.sub(1)));
                x = _mm512_fmadd_pd(t0, t0, x);
                y = _mm512_fmadd_pd(t1, t1, y);
            }
            _mm512_mask_storeu_pd(o0.add(q), mask, fin(x));
            _mm512_mask_storeu_pd(o1.add(q), mask, fin(y));
            q += 8;
        }
    }
}

impl Dtw {
    pub fn new(cost: LocalCost) -> Self {
        Self { cost, band: None }
    }

    /// Restricts the path to a Sakoe–Chiba band of radius `r`.
    pub fn band(mut self, r: usize) -> Self {
        self.band = Some(r);
        self
    }

    fn finish(&self, total: f64) -> f64 {
        match self.cost {
            LocalCost::Euclidean => total,
            LocalCost::SquaredEuclideanSqrt => total.sqrt(),
        }
    }

    /// DTW distance only, in O(min(n, m)) memory besides feature-major copies of the two
    /// sequences. The accumulated costs are computed one anti-diagonal (i + j = const) at a
    /// time: the cells of an anti-diagonal depend only on the two previous ones, so both the
    /// local costs and the recurrence vectorise. Each cell gets exactly the same arithmetic
    /// as in [`Dtw::align`], so the two agree bit for bit.
    ///
    /// Cache blocking: the local costs of [`STRIP`] consecutive anti-diagonals are computed
    /// first, block of [`BLOCK`] rows by block, into a strip buffer, and the recurrence then
    /// sweeps the strip's diagonals. A block touches `BLOCK` frames of `a` and
    /// `BLOCK + STRIP` frames of `b`, which stay in L1 for all of the strip's diagonals; a
    /// sweep that computed each diagonal's costs on its own would stream both sequences from
    /// L2 once per diagonal (the bound of the previous version, see docs/benchmarks.md).
    pub fn distance(&self, a: &Matrix, b: &Matrix) -> Result<f64, DtwError> {
        check_seq(0, a, None)?;
        check_seq(1, b, Some(a.cols()))?;
        // The recurrence and the band are symmetric in (a, b): index the diagonals by the
        // shorter sequence.
        let (a, b) = if a.rows() <= b.rows() { (a, b) } else { (b, a) };
        let (n, m, d) = (a.rows(), b.rows(), a.cols());
        let at = transpose(a);
        // b reversed and feature-major: brev[f][p] = b[m − 1 − p][f], so that along an
        // anti-diagonal (j = k − i) the frames of b are contiguous in i.
        let mut brev = vec![0.0; m * d];
        for (j, row) in b.iter_rows().enumerate() {
            for (f, &v) in row.iter().enumerate() {
                brev[f * m + (m - 1 - j)] = v;
            }
        }
        let (below, above) = match self.band {
            None => (n + m, n + m),
            Some(r) => (r + n.saturating_sub(m), r + m.saturating_sub(n)),
        };
        // Rows of diagonal k inside the matrix and inside the band −below ≤ j − i ≤ above
        // (j − i = k − 2i); empty when lo > hi (a narrow band skips every other diagonal).
        let rows_of = |k: usize| -> (usize, usize) {
            let lo = (k + 1).saturating_sub(m).max(if k > above {
                (k - above).div_ceil(2)
            } else {
                0
            });
            let hi = (n - 1).min(k).min((k + below) / 2);
            (lo, hi)
        };
        let sqrt = self.cost == LocalCost::Euclidean;
        let kernel = CostKernel::detect();
        let inf = f64::INFINITY;
        let n_diag = n + m - 1;
        // Longest diagonal: the strip buffer holds STRIP diagonals of at most this many cells.
        let stride = (0..n_diag)
            .map(|k| {
                let (lo, hi) = rows_of(k);
                (hi + 1).saturating_sub(lo)
            })
            .max()
            .unwrap_or(1)
            .max(1);
        let mut strip = vec![0.0; STRIP * stride];
        // Diagonals k − 2, k − 1, k; buffer index i + 1 holds row i, index 0 the row −1.
        let mut d2 = vec![inf; n + 2];
        let mut d1 = vec![inf; n + 2];
        let mut d0 = vec![inf; n + 2];
        d2[0] = 0.0; // A(−1, −1) = 0 lies on diagonal −2.
        let cost_ctx = DiagCosts {
            at: &at,
            n,
            brev: &brev,
            m,
            d,
            sqrt,
            kernel,
        };
        for k0 in (0..n_diag).step_by(STRIP) {
            let k1 = (k0 + STRIP).min(n_diag);
            let ranges: Vec<(usize, usize)> = (k0..k1).map(rows_of).collect();
            // Local costs of the strip, BLOCK rows at a time, two diagonals per kernel call.
            let first = ranges.iter().map(|r| r.0).min().unwrap_or(0);
            let last = ranges.iter().map(|r| r.1).max().unwrap_or(0);
            let mut i0 = first;
            while i0 <= last {
                let i1 = (i0 + BLOCK - 1).min(last);
                let mut q = 0;
                while q < k1 - k0 {
                    let k = k0 + q;
                    let clip = |(lo, hi): (usize, usize)| (lo.max(i0), hi.min(i1));
                    let (s0, e0) = clip(ranges[q]);
                    if q + 1 < k1 - k0 {
                        let (s1, e1) = clip(ranges[q + 1]);
                        let (s, e) = (s0.max(s1), e0.min(e1));
                        if s <= e {
                            let (lo0, lo1) = (ranges[q].0, ranges[q + 1].0);
                            let (out0, out1) =
                                strip[q * stride..(q + 2) * stride].split_at_mut(stride);
                            cost_ctx.pair(
                                s,
                                s + m - 1 - k,
                                e + 1 - s,
                                &mut out0[s - lo0..],
                                &mut out1[s - lo1..],
                            );
                            // The cells of either diagonal outside the common rows.
                            for (qq, lo, s_, e_) in [(q, lo0, s0, e0), (q + 1, lo1, s1, e1)] {
                                let kk = k0 + qq;
                                let out = &mut strip[qq * stride..(qq + 1) * stride];
                                if s_ < s {
                                    cost_ctx.single(
                                        s_,
                                        s_ + m - 1 - kk,
                                        s - s_,
                                        &mut out[s_ - lo..],
                                    );
                                }
                                if e_ > e {
                                    cost_ctx.single(
                                        e + 1,
                                        e + 1 + m - 1 - kk,
                                        e_ - e,
                                        &mut out[e + 1 - lo..],
                                    );
                                }
                            }
                            q += 2;
                            continue;
                        }
                    }
                    if s0 <= e0 {
                        let lo = ranges[q].0;
                        let out = &mut strip[q * stride..(q + 1) * stride];
                        cost_ctx.single(s0, s0 + m - 1 - k, e0 + 1 - s0, &mut out[s0 - lo..]);
                    }
                    q += 1;
                }
                i0 += BLOCK;
            }
            // The recurrence over the strip's diagonals.
            for (q, &(lo, hi)) in ranges.iter().enumerate() {
                if lo <= hi {
                    let w = hi + 1 - lo;
                    let cost = &strip[q * stride..q * stride + w];
                    let out = &mut d0[lo + 1..hi + 2];
                    let diag = &d2[lo..hi + 1];
                    let up = &d1[lo..hi + 1];
                    let left = &d1[lo + 1..hi + 2];
                    for ((((o, &c), &x), &y), &z) in
                        out.iter_mut().zip(cost).zip(diag).zip(up).zip(left)
                    {
                        // A(i, j) = c + min(A(i−1, j−1), A(i−1, j), A(i, j−1)).
                        let m1 = if y < x { y } else { x };
                        let m2 = if z < m1 { z } else { m1 };
                        *o = c + m2;
                    }
                    // Sentinels for the next two diagonals' reads just outside this range.
                    d0[lo] = inf;
                    if hi + 2 <= n + 1 {
                        d0[hi + 2] = inf;
                    }
                } else {
                    // An empty diagonal: clear the cells the next diagonals read.
                    for v in &mut d0[hi + 1..=(lo + 1).min(n + 1)] {
                        *v = inf;
                    }
                }
                std::mem::swap(&mut d2, &mut d1);
                std::mem::swap(&mut d1, &mut d0);
            }
        }
        // Cell (n − 1, m − 1) is on the last diagonal, now in d1.
        Ok(self.finish(d1[n]))
    }

    /// DTW distance and warping path. Stores one backtrack direction byte per cell inside the
    /// band (n × band width bytes) and two rows of accumulated costs. Among equal predecessors
    /// the diagonal is preferred, then (i − 1, j), then (i, j − 1) (as dtaidistance's
    /// `best_path` and tslearn do).
    pub fn align(&self, a: &Matrix, b: &Matrix) -> Result<Alignment, DtwError> {
        check_seq(0, a, None)?;
        check_seq(1, b, Some(a.cols()))?;
        let (n, m) = (a.rows(), b.rows());
        let bt = transpose(b);
        let sqrt = self.cost == LocalCost::Euclidean;
        let fma = has_avx2_fma();
        let ranges: Vec<(usize, usize)> = (0..n).map(|i| band_range(i, n, m, self.band)).collect();
        let mut offsets = Vec::with_capacity(n + 1);
        offsets.push(0usize);
        for &(lo, hi) in &ranges {
            offsets.push(offsets.last().copied().unwrap_or(0) + hi + 1 - lo);
        }
        // One byte per cell for the backtrack (which predecessor was the minimum), two rows of
        // accumulated costs: 1/8 of the memory of the full cost matrix. The direction is chosen
        // with the backtrack's tie rule on the same three values, so the path is the one a
        // backtrack over the stored matrix would take.
        let inf = f64::INFINITY;
        let mut dirs = vec![DIR_DIAG; offsets[n]];
        // Rows i − 1 and i over all m columns; cells outside a row's band hold +∞.
        let mut prev = vec![inf; m];
        let mut cur = vec![inf; m];
        let mut cost = vec![0.0; m];
        for i in 0..n {
            let (lo, hi) = ranges[i];
            // `cur` held row i − 2: clear its band before writing row i.
            if i >= 2 {
                let (plo, phi) = ranges[i - 2];
                cur[plo..=phi].fill(inf);
            }
            cost_row(fma, a.row(i), &bt, m, lo, hi, sqrt, &mut cost);
            let row_dirs = &mut dirs[offsets[i]..offsets[i + 1]];
            for j in lo..=hi {
                let best = if i == 0 && j == 0 {
                    0.0
                } else {
                    let diag = if i > 0 && j > 0 { prev[j - 1] } else { inf };
                    let up = if i > 0 { prev[j] } else { inf };
                    let left = if j > lo { cur[j - 1] } else { inf };
                    // Among equal predecessors: diagonal, then up, then left.
                    row_dirs[j - lo] = if diag <= up && diag <= left {
                        DIR_DIAG
                    } else if up <= left {
                        DIR_UP
                    } else {
                        DIR_LEFT
                    };
                    diag.min(up).min(left)
                };
                cur[j] = cost[j - lo] + best;
            }
            std::mem::swap(&mut prev, &mut cur);
        }
        let total = prev[m - 1];
        // Backtrack from the end cell.
        let mut path = Vec::with_capacity(n + m);
        let (mut i, mut j) = (n - 1, m - 1);
        path.push((i, j));
        while i > 0 || j > 0 {
            if i == 0 {
                j -= 1;
            } else if j == 0 {
                i -= 1;
            } else {
                match dirs[offsets[i] + j - ranges[i].0] {
                    DIR_DIAG => {
                        i -= 1;
                        j -= 1;
                    }
                    DIR_UP => i -= 1,
                    _ => j -= 1,
                }
            }
            path.push((i, j));
        }
        path.reverse();
        Ok(Alignment {
            distance: self.finish(total),
            path,
        })
    }
}

/// Index of the sequence of median length: the lower median of the lengths, ties to the
/// lowest index (for 4 sequences of lengths 10, 20, 30, 40 it is the one of length 20).
pub fn median_length_index(lengths: &[usize]) -> Option<usize> {
    if lengths.is_empty() {
        return None;
    }
    let mut idx: Vec<usize> = (0..lengths.len()).collect();
    idx.sort_by_key(|&i| (lengths[i], i));
    Some(idx[(idx.len() - 1) / 2])
}

/// Warps `s` onto the reference's time axis along `path` (pairs (reference index, s index)):
/// frame i of the result is the mean of the frames of `s` matched to reference frame i.
pub fn warp_onto_reference(s: &Matrix, path: &[(usize, usize)], ref_len: usize) -> Matrix {
    let d = s.cols();
    let mut out = Matrix::zeros(ref_len, d);
    let mut counts = vec![0usize; ref_len];
    for &(i, j) in path {
        if i >= ref_len || j >= s.rows() {
            continue;
        }
        counts[i] += 1;
        let src = s.row(j).to_vec();
        for (o, v) in out.row_mut(i).iter_mut().zip(src) {
            *o += v;
        }
    }
    for (i, &c) in counts.iter().enumerate() {
        if c > 1 {
            let inv = 1.0 / c as f64;
            out.row_mut(i).iter_mut().for_each(|v| *v *= inv);
        }
    }
    out
}

/// Aligns every sequence to the one of median length (paper 000 §III-A: "each sᵢₕ is aligned
/// to s_h^med, where s_h^med denote the h-th surgeme with the median time among the N trials").
/// Each sequence is warped onto the reference's time axis: for every reference frame, the
/// frames of the sequence that the DTW path matches to it are averaged (a reference frame
/// matched to one frame takes it as it is). All sequences must have the same features.
/// Sequences are aligned in parallel.
pub fn align_to_median(sequences: &[Matrix], dtw: &Dtw) -> Result<MedianAlignment, DtwError> {
    let first = sequences.first().ok_or(DtwError::NoSequences)?;
    for (i, s) in sequences.iter().enumerate() {
        check_seq(i, s, Some(first.cols()))?;
    }
    let lengths: Vec<usize> = sequences.iter().map(Matrix::rows).collect();
    let reference = median_length_index(&lengths).expect("sequences are not empty");
    let r = &sequences[reference];
    type Warped = (Matrix, Vec<(usize, usize)>, f64);
    let results: Vec<Result<Warped, DtwError>> = sequences
        .par_iter()
        .enumerate()
        .map(|(k, s)| {
            if k == reference {
                let path = (0..r.rows()).map(|i| (i, i)).collect();
                return Ok((r.clone(), path, 0.0));
            }
            let al = dtw.align(r, s)?;
            let w = warp_onto_reference(s, &al.path, r.rows());
            Ok((w, al.path, al.distance))
        })
        .collect();
    let mut warped = Vec::with_capacity(sequences.len());
    let mut paths = Vec::with_capacity(sequences.len());
    let mut distances = Vec::with_capacity(sequences.len());
    for res in results {
        let (w, p, d) = res?;
        warped.push(w);
        paths.push(p);
        distances.push(d);
    }
    Ok(MedianAlignment {
        reference,
        warped,
        paths,
        distances,
    })
}
